//! What the viewer reads from assets: CT slices, EM samples at video times, video frames and fields.

use crate::common::{
    assert_invalid, assert_problem, spawn_app, test_bytes, Backend, OPENCV_CALIBRATION,
    PLUS_BUFFER_LOG, SMALL_CT,
};
use serde_json::{json, Value};

crate::on_both_backends! {
    ct_slices_are_served_as_windowed_png, tracking_samples_are_served_and_resampled,
    videos_are_probed_on_upload_and_served_frame_by_frame
}

async fn ct_slices_are_served_as_windowed_png(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let ct = app.upload_shared(&session, "ct_volume", SMALL_CT).await;
    let id = &ct.id.to_string();
    let response = app
        .get(&format!(
            "/api/v1/assets/{id}/slice.png?plane=axial&index=15&window=soft_tissue"
        ))
        .await;
    assert_eq!(response.status(), 200);
    assert_eq!(response.headers()["content-type"], "image/png");
    assert_eq!(response.headers()["x-slice-count"], "30");
    let png = image::load_from_memory(&response.bytes().await.unwrap())
        .unwrap()
        .to_luma8();
    assert_eq!(png.dimensions(), (122, 101));
    // Voxel (60, 50, 15) is −17 HU; the volume's i and j run to the patient's right and front, so the viewer
    // shows it mirrored: column 121 − 60, row 100 − 50. Soft tissue window: (−17 + 160) / 400 · 255 = 91.
    assert_eq!(png.get_pixel(61, 50).0[0], 91);
    let coronal = app
        .get(&format!(
            "/api/v1/assets/{id}/slice.png?plane=coronal&window=lung"
        ))
        .await;
    let coronal = image::load_from_memory(&coronal.bytes().await.unwrap()).unwrap();
    assert_eq!((coronal.width(), coronal.height()), (122, 30));
    let through = app
        .get(&format!("/api/v1/assets/{id}/slice.png?world=0,0,139.3"))
        .await;
    assert_eq!(
        through.headers()["x-slice-index"],
        "15",
        "z = 94.3 + 3 · 15"
    );

    let bad_plane = app
        .get(&format!("/api/v1/assets/{id}/slice.png?plane=oblique"))
        .await;
    assert_invalid(bad_plane, "plane").await;
    let outside = app
        .get(&format!("/api/v1/assets/{id}/slice.png?index=30"))
        .await;
    assert_invalid(outside, "index").await;
    let other = app
        .upload_ok(&session, "notes.txt", b"hello".to_vec())
        .await;
    let not_ct = app
        .get(&format!("/api/v1/assets/{}/slice.png", other.id))
        .await;
    assert_problem(not_ct, 409, "not_a_volume").await;
}

async fn tracking_samples_are_served_and_resampled(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let log = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    let id = &log.id.to_string();
    let all = app.get_json(&format!("/api/v1/assets/{id}/samples")).await;
    assert_eq!(all["resampled"], false);
    let tool = &all["tools"][0];
    assert_eq!(tool["samples"].as_array().unwrap().len(), 20);
    assert_eq!(tool["samples"][1]["position"], json!([10.0, 20.0, 31.0]));
    // Frames at 1.25 s lie halfway between the samples at 1.0 s (z 30) and 1.5 s (z 31).
    let at = app
        .get_json(&format!(
            "/api/v1/assets/{id}/samples?at=1.25,0.2&max_gap=0.6"
        ))
        .await;
    let frames = at["tools"][0]["samples"].as_array().unwrap();
    assert_eq!(frames[0]["position"], json!([10.0, 20.0, 30.5]));
    assert!(
        frames[1]["position"].is_null(),
        "before the first sample: marked, not filled"
    );
    let shifted = app
        .get_json(&format!(
            "/api/v1/assets/{id}/samples?frames=2&fps=2&clock_offset=1.0"
        ))
        .await;
    assert_eq!(shifted["tools"][0]["samples"][1]["t"], 0.5);
    assert_eq!(
        shifted["tools"][0]["samples"][1]["position"],
        json!([10.0, 20.0, 31.0])
    );
    let bad = app
        .get(&format!("/api/v1/assets/{id}/samples?at=soon"))
        .await;
    assert_problem(bad, 422, "invalid_field").await;
}

async fn videos_are_probed_on_upload_and_served_frame_by_frame(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let clip = crate::common::lavfi_video(&[
        "-i",
        "testsrc2=size=720x576:rate=25",
        "-frames:v",
        "20",
        "-c:v",
        "libx264",
        "-flags",
        "+ildct+ilme",
        "-x264-params",
        "tff=1",
        "-pix_fmt",
        "yuv420p",
    ]);
    let video = app
        .upload(&session, "video", "bronchoscopy.mp4", clip)
        .await;
    assert_eq!(video.status(), 201);
    let video: Value = video.json().await.unwrap();
    let summary = &video["metadata"]["format"];
    assert_eq!(
        (summary["width"].as_u64(), summary["height"].as_u64()),
        (Some(720), Some(576))
    );
    assert_eq!(summary["frames"], 20);
    assert_eq!(summary["interlaced"], true);
    let id = video["id"].as_str().unwrap();

    let frame = app.get(&format!("/api/v1/assets/{id}/frames/7")).await;
    assert_eq!(frame.status(), 200);
    assert_eq!(frame.headers()["x-frame-time"], "0.28");
    let picture = image::load_from_memory(&frame.bytes().await.unwrap()).unwrap();
    assert_eq!((picture.width(), picture.height()), (720, 576));
    let field = app
        .get(&format!(
            "/api/v1/assets/{id}/frames/7?mode=top_field&format=jpeg"
        ))
        .await;
    assert_eq!(field.headers()["content-type"], "image/jpeg");

    let calibration = app
        .upload_shared(&session, "camera_calibration", OPENCV_CALIBRATION)
        .await;
    let undistorted = app
        .get(&format!(
            "/api/v1/assets/{id}/frames/7?mode=undistorted&calibration={}",
            calibration.id
        ))
        .await;
    assert_eq!(undistorted.status(), 200);
    let log = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    // The log's clock starts at 1.0 s; with the offset, frame n (n / 25 s) is looked up at 1 + n / 25.
    let aligned = app
        .get_json(&format!(
            "/api/v1/assets/{}/samples?video={id}&clock_offset=1.0&max_gap=0.6",
            log.id
        ))
        .await;
    let frames = aligned["tools"][0]["samples"].as_array().unwrap();
    assert_eq!(frames.len(), 20, "one pose per video frame");
    assert_eq!(frames[0]["position"], json!([10.0, 20.0, 30.0]));
    let z = frames[5]["position"][2].as_f64().unwrap();
    assert!(
        (z - 30.4).abs() < 1e-9,
        "frame 5 at 1.2 s lies 40 % of the way from z 30 to z 31: {z}"
    );
    let past_end = app.get(&format!("/api/v1/assets/{id}/frames/20")).await;
    assert_invalid(past_end, "n").await;
    let no_calibration = app
        .get(&format!("/api/v1/assets/{id}/frames/1?mode=undistorted"))
        .await;
    assert_problem(no_calibration, 422, "invalid_field").await;

    let broken = app
        .upload(&session, "video", "broken.mp4", test_bytes(20_000, 5))
        .await;
    let problem = assert_problem(broken, 422, "unreadable_file").await;
    assert!(problem.detail.starts_with("broken.mp4: "), "{problem:?}");
    assert_eq!(app.assets(&session, "?kind=video").await.len(), 1);
}
