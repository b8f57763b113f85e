//! Uploads and downloads: byte-exact, deduplicated, ranged, bounded, checked by kind, and nothing half-stored.

use std::time::Duration;

use crate::common::{
    assert_problem, read_as, sha256_hex, shared, spawn_app, spawn_app_with, test_bytes, Backend,
    NDI_LOG, OPENCV_CALIBRATION, PLUS_PROBE_LOG, SMALL_CT,
};
use carina::api::bodies::Asset;
use serde_json::json;

crate::on_both_backends! {
    upload_and_download_are_byte_exact_and_deduplicated, range_requests_and_etags_follow_rfc_9110,
    oversized_uploads_get_413_and_leave_nothing, file_names_with_dot_dot_are_stored_safely,
    a_client_that_breaks_off_an_upload_leaves_nothing, uploads_of_known_kinds_are_read_and_summarised,
    unreadable_uploads_are_refused_and_leave_nothing, the_server_collects_unreferenced_blobs_on_its_schedule
}

/// The server deletes, every half second here, the blobs no asset refers to any more; a deleted file uploaded
/// again keeps its content.
async fn the_server_collects_unreferenced_blobs_on_its_schedule(backend: Backend) {
    let app = spawn_app_with(backend, |c| {
        c.gc_interval_hours = 0.5 / 3600.0;
        c.gc_grace_hours = 0.0;
    })
    .await;
    let session = app.session().await;
    let kept = app
        .upload_ok(&session, "kept.bin", test_bytes(4096, 1))
        .await;
    let gone = app
        .upload_ok(&session, "gone.bin", test_bytes(4096, 2))
        .await;
    let blob = |a: &Asset| {
        let hex = a.sha256.as_str().to_owned();
        app.data_dir
            .path()
            .join("blobs")
            .join("sha256")
            .join(&hex[..2])
            .join(&hex)
    };
    assert!(blob(&kept).exists() && blob(&gone).exists());
    let deleted = app.delete(&format!("/api/v1/assets/{}", gone.id)).await;
    assert!(deleted.status().is_success(), "{}", deleted.status());
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while blob(&gone).exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "the blob of a deleted asset is still there"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(blob(&kept).exists(), "a blob an asset refers to is kept");
    // Uploaded again, the same content is stored again and served whole.
    let again = app
        .upload_ok(&session, "again.bin", test_bytes(4096, 2))
        .await;
    assert_eq!(again.sha256, gone.sha256);
    let served = app
        .get(&format!("/api/v1/assets/{}/content", again.id))
        .await
        .bytes()
        .await
        .unwrap();
    assert!(served.as_ref() == test_bytes(4096, 2).as_slice());
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        blob(&again).exists(),
        "a blob an asset refers to again is kept"
    );
}

async fn upload_and_download_are_byte_exact_and_deduplicated(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let bytes = test_bytes(3 * 1024 * 1024 + 17, 7);
    let dr_lee = app.client_as_admin("dr.lee").await;
    let response = dr_lee
        .post(app.url(&format!("/api/v1/sessions/{session}/assets")))
        .query(&[("kind", "other")])
        .header("content-type", "application/gzip")
        .header(
            "content-disposition",
            "attachment; filename=\"thorax phase 1.nii.gz\"",
        )
        .body(bytes.clone())
        .send()
        .await
        .unwrap();
    let asset: Asset = read_as(response, 201).await;
    assert_eq!(asset.file_name, "thorax phase 1.nii.gz");
    assert_eq!(asset.kind, "other");
    assert_eq!(asset.media_type, "application/gzip");
    assert_eq!(asset.size_bytes, bytes.len() as u64);
    assert_eq!(asset.sha256, sha256_hex(&bytes).as_str());
    assert_eq!(asset.created_by, "dr.lee");

    let download = app
        .get(&format!("/api/v1/assets/{}/content", asset.id))
        .await;
    assert_eq!(download.status(), 200);
    assert_eq!(download.headers()["content-type"], "application/gzip");
    assert_eq!(
        download.headers()["content-length"],
        bytes.len().to_string().as_str()
    );
    assert_eq!(download.bytes().await.unwrap().as_ref(), bytes.as_slice());

    let again = app.upload_ok(&session, "copy.nii.gz", bytes.clone()).await;
    assert_ne!(again.id, asset.id);
    assert_eq!(again.sha256, asset.sha256);
    assert_eq!(
        app.blob_files().len(),
        1,
        "identical content is stored once"
    );

    let report = app
        .upload(&session, "report", "summary.json", b"{}".to_vec())
        .await;
    assert_eq!(report.status(), 201);
    assert_eq!(app.assets(&session, "?kind=other").await.len(), 2);
    assert_eq!(app.assets(&session, "?kind=report").await.len(), 1);
    assert_eq!(app.assets(&session, "").await.len(), 3);

    let empty = app.upload_ok(&session, "empty.txt", Vec::new()).await;
    assert_eq!(empty.size_bytes, 0);
    let body = app
        .get(&format!("/api/v1/assets/{}/content", empty.id))
        .await
        .bytes()
        .await
        .unwrap();
    assert!(body.is_empty());
}

async fn range_requests_and_etags_follow_rfc_9110(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let bytes = test_bytes(10_000, 3);
    let asset = app.upload_ok(&session, "log.csv", bytes.clone()).await;
    let path = app.url(&format!("/api/v1/assets/{}/content", asset.id));
    let etag = format!("\"{}\"", sha256_hex(&bytes));

    let get_range = |range: &'static str| app.client.get(&path).header("range", range).send();
    let part = get_range("bytes=100-199").await.unwrap();
    assert_eq!(part.status(), 206);
    assert_eq!(part.headers()["content-range"], "bytes 100-199/10000");
    assert_eq!(part.headers()["etag"], etag.as_str());
    assert_eq!(part.bytes().await.unwrap().as_ref(), &bytes[100..200]);

    let tail = get_range("bytes=-10").await.unwrap();
    assert_eq!(tail.status(), 206);
    assert_eq!(tail.bytes().await.unwrap().as_ref(), &bytes[9990..]);

    let open = get_range("bytes=9000-").await.unwrap();
    assert_eq!(open.headers()["content-range"], "bytes 9000-9999/10000");
    assert_eq!(open.bytes().await.unwrap().len(), 1000);

    let outside = get_range("bytes=10000-").await.unwrap();
    assert_eq!(outside.headers()["content-range"], "bytes */10000");
    assert_problem(outside, 416, "range_not_satisfiable").await;

    let cached = app
        .client
        .get(&path)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(cached.status(), 304);

    let stale = app
        .client
        .get(&path)
        .header("range", "bytes=0-9")
        .header("if-range", "\"something-else\"")
        .send()
        .await
        .unwrap();
    assert_eq!(
        stale.status(),
        200,
        "If-Range that does not match gives the whole file"
    );
    assert_eq!(stale.bytes().await.unwrap().len(), 10_000);

    let head = app.client.head(&path).send().await.unwrap();
    assert_eq!(head.status(), 200);
    assert_eq!(head.headers()["content-length"], "10000");
    assert_eq!(head.headers()["accept-ranges"], "bytes");
}

async fn oversized_uploads_get_413_and_leave_nothing(backend: Backend) {
    let app = spawn_app_with(backend, |c| c.max_upload_bytes = 64 * 1024).await;
    let session = app.session().await;
    let declared = app
        .upload(&session, "other", "big.bin", test_bytes(100_000, 1))
        .await;
    assert_problem(declared, 413, "payload_too_large").await;

    // Without Content-Length the limit is enforced while streaming.
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..10).map(|i| Ok(test_bytes(16 * 1024, i))).collect();
    let streamed = app
        .upload_stream(&session, "other", "stream.bin", chunks)
        .await
        .unwrap();
    assert_problem(streamed, 413, "payload_too_large").await;

    let fits = app
        .upload(&session, "other", "fits.bin", test_bytes(64 * 1024, 2))
        .await;
    assert_eq!(fits.status(), 201);
    assert_eq!(app.assets(&session, "").await.len(), 1);
    assert_eq!(
        app.blob_files().len(),
        1,
        "only the upload that fit is stored"
    );
}

async fn file_names_with_dot_dot_are_stored_safely(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let asset = app
        .upload_ok(&session, "../../../etc/passwd", b"root:x:0:0".to_vec())
        .await;
    assert_eq!(asset.file_name, "passwd");
    assert_eq!(asset.metadata["client_file_name"], "../../../etc/passwd");
    let files = app.blob_files();
    assert_eq!(files.len(), 1);
    assert!(files[0].starts_with(app.data_dir.path()), "{files:?}");
    assert!(files[0].ends_with(sha256_hex(b"root:x:0:0")), "{files:?}");
    let download = app
        .get(&format!("/api/v1/assets/{}/content", asset.id))
        .await;
    let disposition = download.headers()["content-disposition"]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(disposition.contains("filename=\"passwd\""), "{disposition}");
    assert!(!disposition.contains(".."), "{disposition}");

    let windows = app
        .upload_ok(&session, "C:\\scans\\..\\CT\u{7}1.dcm", vec![0; 10])
        .await;
    assert_eq!(windows.file_name, "CT1.dcm");
    let hopeless = app.upload(&session, "other", "../..", vec![0; 10]).await;
    assert_problem(hopeless, 422, "invalid_field").await;
}

async fn a_client_that_breaks_off_an_upload_leaves_nothing(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let mut chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..12).map(|i| Ok(test_bytes(1024 * 1024, i))).collect();
    chunks.push(Err(std::io::Error::other("the client's disk went away")));
    let sent = app
        .upload_stream(&session, "video", "broken.mp4", chunks)
        .await;
    assert!(sent.is_err() || !sent.unwrap().status().is_success());
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while !app.blob_files().is_empty() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "left behind: {:?}",
            app.blob_files()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(app.assets(&session, "").await.is_empty());
}

async fn uploads_of_known_kinds_are_read_and_summarised(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    // Named .bin on purpose: the format is recognised by content, not by name.
    // Read by its content: the name says nothing.
    let ct: Asset = read_as(
        app.upload(&session, "ct_volume", "phase1.bin", shared(SMALL_CT))
            .await,
        201,
    )
    .await;
    assert_eq!(ct.metadata["format"]["format"], "nifti-1");
    assert_eq!(ct.metadata["format"]["dims"], json!([122, 101, 30]));
    let log = app.upload_shared(&session, "tracking_log", NDI_LOG).await;
    assert_eq!(log.metadata["format"]["tools"].as_array().unwrap().len(), 4);
    let plus = app
        .upload_shared(&session, "tracking_log", PLUS_PROBE_LOG)
        .await;
    assert_eq!(plus.metadata["format"]["format"], "plus-sequence");
    let calibration = app
        .upload_shared(&session, "camera_calibration", OPENCV_CALIBRATION)
        .await;
    assert_eq!(
        calibration.metadata["format"]["image_size"],
        json!([640, 480])
    );
}

async fn unreadable_uploads_are_refused_and_leave_nothing(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let garbage = app
        .upload(&session, "ct_volume", "scan.nii", test_bytes(5000, 3))
        .await;
    let problem = assert_problem(garbage, 422, "unreadable_file").await;
    assert!(problem.detail.starts_with("scan.nii: "), "{problem:?}");
    let truncated = shared(SMALL_CT);
    let cut = app
        .upload(
            &session,
            "ct_volume",
            "cut.nii.gz",
            truncated[..truncated.len() / 2].to_vec(),
        )
        .await;
    assert_problem(cut, 422, "unreadable_file").await;
    let wrong_kind = app
        .upload(&session, "tracking_log", "scan.nii.gz", shared(SMALL_CT))
        .await;
    assert_problem(wrong_kind, 422, "unreadable_file").await;
    assert!(app.assets(&session, "").await.is_empty(), "nothing stored");
    assert!(
        app.blob_files().is_empty(),
        "no blob left: {:?}",
        app.blob_files()
    );
}
