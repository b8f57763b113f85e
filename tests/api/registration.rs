//! `register-video` over HTTP: a short phantom's video, EM logs, calibration and fiducials, and a motion model
//! built from its CT phases, uploaded as a session's assets; the job's poses paged from the database and the
//! virtual view rendered at them; bad inputs refused, or failed with nothing stored.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common::{assert_invalid, assert_problem, read_as, spawn_app, Backend, TestApp};
use carina::api::bodies::Job;
use serde_json::{json, Value};

crate::on_both_backends! { a_video_is_registered_and_its_poses_and_views_are_served }
crate::on_both_backends! { a_video_is_tracked_and_its_poses_served_with_their_spread }

/// A demo phantom of `frames` frames and its motion model's files, made once per test.
fn phantom_with_model(
    dir: &Path,
    frames: usize,
) -> (carina_core::model_files::PhantomManifest, PathBuf) {
    use carina_core::airway_model::{self, PhaseInput, PipelineOptions};
    let options = carina_core::phantom::Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    let progress = carina_core::progress::Progress::none();
    let manifest = carina_core::phantom::generate(
        2,
        carina_core::phantom::Preset::Demo,
        dir,
        &options,
        &progress,
    )
    .unwrap();
    let paths: Vec<PathBuf> = manifest
        .ct_phases
        .iter()
        .map(|c| dir.join(&c.path))
        .collect();
    let phases = paths.iter().map(|p| PhaseInput::file(p)).collect();
    let output = airway_model::run(phases, &PipelineOptions::default(), &progress).unwrap();
    let model = dir.join("model");
    carina_core::model_files::output_files::write_to_folder(&model, &output.files()).unwrap();
    (manifest, model)
}

/// The job's record once it has finished (succeeded, failed or cancelled), waiting up to `seconds`.
async fn finished(app: &TestApp, id: &str, seconds: u64) -> Value {
    app.wait_job(id, Duration::from_secs(seconds), |j| {
        j["state"] != "queued" && j["state"] != "running"
    })
    .await
}

async fn upload(app: &TestApp, session: &str, kind: &str, path: &Path) -> String {
    let name = path.file_name().unwrap().to_str().unwrap();
    let asset: carina::api::bodies::Asset = read_as(
        app.upload(session, kind, name, std::fs::read(path).unwrap())
            .await,
        201,
    )
    .await;
    asset.id.to_string()
}

async fn submit(
    app: &TestApp,
    session: &str,
    inputs: &[String],
    parameters: Value,
) -> reqwest::Response {
    submit_kind(
        app,
        session,
        carina::jobs::kinds::REGISTER_VIDEO,
        inputs,
        parameters,
    )
    .await
}

async fn submit_kind(
    app: &TestApp,
    session: &str,
    kind: &str,
    inputs: &[String],
    parameters: Value,
) -> reqwest::Response {
    app.post_json(
        "/api/v1/jobs",
        json!({"session_id": session, "kind": kind, "inputs": inputs, "parameters": parameters}),
    )
    .await
}

/// The phantom's files as a session's assets: video, calibration, both EM logs, fiducials, shape model.
async fn upload_session(
    app: &TestApp,
    session: &str,
    dir: &Path,
    manifest: &carina_core::model_files::PhantomManifest,
    model: &Path,
) -> Vec<String> {
    let at = |p: &str| dir.join(p);
    vec![
        upload(app, session, "video", &at(&manifest.video.path)).await,
        upload(
            app,
            session,
            "camera_calibration",
            &at(&manifest.calibration.camera),
        )
        .await,
        upload(app, session, "tracking_log", &at(&manifest.em.tip)).await,
        upload(app, session, "tracking_log", &at(&manifest.em.reference)).await,
        upload(
            app,
            session,
            "other",
            &at(&manifest.calibration.registration),
        )
        .await,
        upload(app, session, "shape_model", &model.join("shape_model.json")).await,
        upload(app, session, "shape_model", &model.join("deformation.bin")).await,
    ]
}

async fn a_video_is_tracked_and_its_poses_served_with_their_spread(backend: Backend) {
    use carina_core::model_files::VersionedJson;
    let dir = tempfile::tempdir().unwrap();
    let (manifest, model) = tokio::task::block_in_place(|| phantom_with_model(dir.path(), 12));
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let all = upload_session(&app, &session, dir.path(), &manifest, &model).await;
    let track = carina::jobs::kinds::TRACK_VIDEO;
    // Bad tracker parameters are refused when submitted.
    assert_invalid(
        submit_kind(&app, &session, track, &all, json!({"fusion": "max"})).await,
        "parameters.fusion",
    )
    .await;
    assert_invalid(
        submit_kind(&app, &session, track, &all, json!({"particles": 0})).await,
        "parameters.particles",
    )
    .await;
    assert_invalid(
        submit_kind(&app, &session, track, &all, json!({"lumen": "yes"})).await,
        "parameters.lumen",
    )
    .await;
    // Dynamics of another dimension: the job fails naming the file, before a frame is registered, and stores
    // nothing.
    let two = carina_core::dynamics::Ar2Model::new(
        0.02,
        nalgebra::DMatrix::identity(2, 2) * 1.9,
        nalgebra::DMatrix::identity(2, 2) * -0.91,
        nalgebra::DVector::zeros(2),
        nalgebra::DMatrix::identity(2, 2) * 0.1,
    );
    let flat = carina_core::model_files::DynamicsFile::of_model(
        &two,
        vec!["a".into(), "b".into()],
        carina_core::model_files::TrainingSummary {
            sources: vec!["made up".into()],
            steps: 100,
        },
        None,
    );
    let path = dir.path().join("flat-dynamics.json");
    std::fs::write(&path, flat.to_json()).unwrap();
    let dynamics = upload(&app, &session, "other", &path).await;
    let mut with_flat = all.clone();
    with_flat.push(dynamics);
    let failed: Job = read_as(
        submit_kind(&app, &session, track, &with_flat, json!({})).await,
        202,
    )
    .await;
    let record = finished(&app, &failed.id.to_string(), 120).await;
    assert_eq!(record["state"], "failed", "{record}");
    let error = record["error"].as_str().unwrap();
    assert!(
        error.contains("flat-dynamics.json") && error.contains("2 components"),
        "{error}"
    );
    // Every field of the twelve frames tracked with the built-in dynamics, the lumen option too; with a CT, whose
    // planes the recording shows.
    let ct = upload(
        &app,
        &session,
        "ct_volume",
        &dir.path().join(&manifest.ct_phases[0].path),
    )
    .await;
    let mut with_ct = all.clone();
    with_ct.push(ct);
    let job: Job = read_as(
        submit_kind(
            &app,
            &session,
            track,
            &with_ct,
            json!({"particles": 500, "lumen": true}),
        )
        .await,
        202,
    )
    .await;
    let id = job.id.to_string();
    // While it runs, the job streams its recording (the job's log names the port as it opens it).
    watch_live_stream(&app, &id).await;
    let record = finished(&app, &id, 600).await;
    assert_eq!(record["state"], "succeeded", "{record}");
    assert_eq!(record["result"]["fields"], 24, "{record}");
    assert!(record["live_port"].is_null(), "{record}");
    let fused = app
        .get_json(&format!("/api/v1/jobs/{id}/poses?mode=f&to=12"))
        .await;
    let fused = fused["poses"].as_array().unwrap();
    assert!(fused.len() >= 20, "{}", fused.len());
    for p in fused {
        let spread = &p["spread"];
        assert!(spread["position_mm"].as_f64().unwrap() >= 0.0, "{p}");
        assert!(
            spread["measurements_used"]
                .as_str()
                .unwrap()
                .starts_with("em="),
            "{p}"
        );
    }
    // The registration's modes sit beside it, without a spread.
    let refined = app
        .get_json(&format!("/api/v1/jobs/{id}/poses?mode=e&to=12"))
        .await;
    let refined = refined["poses"].as_array().unwrap();
    assert_eq!(refined.len(), 24);
    assert!(refined.iter().all(|p| p["spread"].is_null()));
    let within = app
        .get_json(&format!("/api/v1/jobs/{id}/poses?mode=f_lumen&to=12"))
        .await;
    assert!(within["poses"].as_array().unwrap().len() >= 20, "{within}");
    // The virtual view at the tracked pose.
    let view = app
        .get(&format!("/api/v1/jobs/{id}/render.png?frame=6"))
        .await;
    assert_eq!(view.status().as_u16(), 200);
    let names: Vec<String> = app
        .assets(&session, "")
        .await
        .into_iter()
        .filter(|a| a.produced_by_job.map(|j| j.to_string()) == Some(id.clone()))
        .map(|a| a.file_name.to_string())
        .collect();
    for name in [
        "poses.csv",
        "modes.csv",
        "report.json",
        "distance.svg",
        "recording.rrd",
    ] {
        assert!(names.contains(&name.to_owned()), "{name} not in {names:?}");
    }
    // The Rerun recording is one Rerun 0.36.3 reads: `rerun rrd verify` from pip's rerun-sdk, where the test
    // command has installed it (RERUN_BIN).
    let recording = app
        .assets(&session, "")
        .await
        .into_iter()
        .find(|a| {
            a.produced_by_job.map(|j| j.to_string()) == Some(id.clone())
                && a.file_name.as_str() == "recording.rrd"
        })
        .unwrap();
    let bytes = app
        .get(&format!("/api/v1/assets/{}/content", recording.id))
        .await
        .bytes()
        .await
        .unwrap();
    assert!(
        bytes.starts_with(b"RRF"),
        "not a Rerun file: {:?}",
        &bytes[..8.min(bytes.len())]
    );
    // The job's own route serves the same file, for the web viewer.
    let served = app
        .get(&format!("/api/v1/jobs/{id}/recording.rrd"))
        .await
        .bytes()
        .await
        .unwrap();
    assert!(served == bytes, "recording.rrd is the stored recording");
    if let Ok(rerun) = std::env::var("RERUN_BIN") {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("recording.rrd");
        std::fs::write(&path, &bytes).unwrap();
        let verified = rerun_command(&rerun, &["rrd", "verify"], &[&path]);
        assert!(
            verified.status.success(),
            "rerun rrd verify: {}",
            said(&verified)
        );
        // What it holds: each kind of thing the recording shows, on the field timeline.
        let stats = rerun_command(&rerun, &["rrd", "print", "--verbose"], &[&path]);
        let printed = said(&stats);
        for entity in [
            "/world/airway",
            "/world/camera",
            "/world/camera/image/video",
            "/world/particles",
            "/world/trajectory",
            "/world/camera/virtual",
            "/ct/axial",
            "/ct/sagittal/camera",
            "/tracker/position_spread_mm",
            "/registration/similarity",
        ] {
            assert!(printed.contains(entity), "{entity} not in the recording");
        }
    }
    // Reviewers label its fields.
    crate::review::reviewers_label_the_fields(&app, &session, &id).await;
    app.stop().await;
}

fn rerun_command(rerun: &str, args: &[&str], paths: &[&std::path::Path]) -> std::process::Output {
    std::process::Command::new(rerun)
        .args(args)
        .args(paths)
        .output()
        .expect("RERUN_BIN runs")
}

fn said(output: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Waits for the job to say which port it streams its recording on, and reads the stream as the web viewer
/// does (gRPC-web: `ReadMessages` of Rerun's message proxy) while the job runs: the job's record names the
/// port, the stream carries the recording (its id is the job's), and a page of another origin may not read it.
async fn watch_live_stream(app: &TestApp, id: &str) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(600);
    let port = loop {
        let log = app.get_json(&format!("/api/v1/jobs/{id}/log")).await;
        let line = log.as_array().unwrap().iter().find_map(|l| {
            let m = l["message"].as_str()?;
            m.split_once("rerun+http://HOST:")
                .and_then(|(_, rest)| rest.split_once('/'))
                .map(|(port, _)| port.parse::<u16>().unwrap())
        });
        if let Some(port) = line {
            break port;
        }
        let job = app.get_json(&format!("/api/v1/jobs/{id}")).await;
        assert!(
            ["queued", "running"].contains(&job["state"].as_str().unwrap()),
            "the job ended without streaming: {job}"
        );
        assert!(std::time::Instant::now() < deadline, "no live stream");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    };
    let client = reqwest::Client::new();
    let read = format!(
        "http://127.0.0.1:{port}/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
    );
    let own = app.base.trim_end_matches('/').to_owned();
    let mut stream = client
        .post(&read)
        .header("content-type", "application/grpc-web+proto")
        .header("x-grpc-web", "1")
        .header("origin", &own)
        // An empty ReadMessagesRequest, in gRPC's framing: not compressed, 0 bytes long.
        .body(vec![0u8; 5])
        .send()
        .await
        .expect("the live stream answers");
    assert_eq!(stream.status().as_u16(), 200);
    assert_eq!(
        stream.headers()["access-control-allow-origin"]
            .to_str()
            .unwrap(),
        own,
        "carina's own pages may read it"
    );
    let mut seen = Vec::new();
    while !seen.windows(id.len()).any(|w| w == id.as_bytes()) {
        let chunk = tokio::time::timeout(std::time::Duration::from_secs(120), stream.chunk())
            .await
            .expect("the stream goes on")
            .expect("the stream reads");
        let Some(chunk) = chunk else {
            panic!("the stream ended before it named the recording {id}")
        };
        seen.extend_from_slice(&chunk);
    }
    // The heartbeat tells the job's record the port, until the job ends.
    loop {
        let job = app.get_json(&format!("/api/v1/jobs/{id}")).await;
        if job["live_port"] == json!(port) {
            break;
        }
        assert!(
            job["state"] == "running" && std::time::Instant::now() < deadline,
            "{job}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    // Another site's page is not let read it: its preflight is not allowed its origin.
    let foreign = client
        .request(reqwest::Method::OPTIONS, &read)
        .header("origin", "http://evil.example")
        .header("access-control-request-method", "POST")
        .header("access-control-request-headers", "content-type,x-grpc-web")
        .send()
        .await
        .unwrap();
    assert!(
        foreign
            .headers()
            .get("access-control-allow-origin")
            .is_none(),
        "{:?}",
        foreign.headers()
    );
}

async fn a_video_is_registered_and_its_poses_and_views_are_served(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let (manifest, model) = tokio::task::block_in_place(|| phantom_with_model(dir.path(), 12));
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let all = upload_session(&app, &session, dir.path(), &manifest, &model).await;
    let calibration = all[1].clone();
    // A video without its calibration is refused when submitted, and so are unknown or bad parameters.
    let without: Vec<String> = all.iter().filter(|a| **a != calibration).cloned().collect();
    assert_invalid(submit(&app, &session, &without, json!({})).await, "inputs").await;
    assert_invalid(
        submit(&app, &session, &all, json!({"mode": "f"})).await,
        "parameters.mode",
    )
    .await;
    assert_invalid(
        submit(&app, &session, &all, json!({"frames": "9..3"})).await,
        "parameters.frames",
    )
    .await;
    assert_invalid(
        submit(&app, &session, &all, json!({"speed": 2})).await,
        "parameters",
    )
    .await;

    // An EM log without the tip tool: the job fails, naming the tools it has, and stores nothing.
    let failed: Job = read_as(
        submit(
            &app,
            &session,
            &all,
            json!({"tip_tool": "Tip 5DOF s/n:NONE", "every": 6}),
        )
        .await,
        202,
    )
    .await;
    let record = finished(&app, &failed.id.to_string(), 120).await;
    assert_eq!(record["state"], "failed", "{record}");
    let error = record["error"].as_str().unwrap();
    assert!(
        error.contains("Tip 5DOF s/n:NONE") && error.contains("CARINA-T"),
        "{error}"
    );
    let produced = app
        .assets(&session, "")
        .await
        .into_iter()
        .filter(|a| a.produced_by_job.map(|j| j.to_string()) == Some(failed.id.to_string()))
        .count();
    assert_eq!(produced, 0);
    assert_problem(
        app.get(&format!("/api/v1/jobs/{}/poses", failed.id)).await,
        409,
        "job_not_finished",
    )
    .await;

    // The registration of frames 0 and 6, every mode.
    let job: Job = read_as(submit(&app, &session, &all, json!({"every": 6})).await, 202).await;
    let id = job.id.to_string();
    let record = finished(&app, &id, 600).await;
    assert_eq!(record["state"], "succeeded", "{record}");
    assert_eq!(record["result"]["fields"], 4, "{record}");
    let page = app.get_json(&format!("/api/v1/jobs/{id}/poses")).await;
    let poses = page["poses"].as_array().unwrap();
    assert_eq!(poses.len(), 16, "{page}");
    assert_eq!(poses[0]["frame"], 0);
    assert_eq!(poses[0]["field"], "top");
    assert!(poses
        .iter()
        .all(|p| p["position"].is_array() && p["quaternion"].is_array()));
    let refined = app
        .get_json(&format!("/api/v1/jobs/{id}/poses?from=6&to=7&mode=e"))
        .await;
    let refined = refined["poses"].as_array().unwrap();
    assert_eq!(refined.len(), 2);
    assert!(refined.iter().all(|p| p["mode"] == "e" && p["frame"] == 6));
    assert_invalid(
        app.get(&format!("/api/v1/jobs/{id}/poses?from=5&to=2"))
            .await,
        "to",
    )
    .await;
    assert_invalid(
        app.get(&format!("/api/v1/jobs/{id}/poses?mode=x")).await,
        "mode",
    )
    .await;
    // The files of the run are the session's too.
    let names: Vec<String> = app
        .assets(&session, "")
        .await
        .into_iter()
        .filter(|a| a.produced_by_job.map(|j| j.to_string()) == Some(id.clone()))
        .map(|a| a.file_name.to_string())
        .collect();
    assert!(names.contains(&"poses.csv".to_owned()) && names.contains(&"report.json".to_owned()));

    check_views(&app, &id, &failed.id.to_string()).await;
    app.stop().await;
}

/// The virtual view at a stored pose, and turned by a roll override: another picture of the same size.
async fn check_views(app: &TestApp, id: &str, failed: &str) {
    let view = |query: &str| {
        let path = format!("/api/v1/jobs/{id}/render.png?{query}");
        async move { app.get(&path).await }
    };
    let straight = view("frame=6").await;
    assert_eq!(straight.status().as_u16(), 200);
    let straight = image::load_from_memory(&straight.bytes().await.unwrap()).unwrap();
    assert_eq!(straight.width(), 256);
    let turned = view("frame=6&roll=40&field=bottom").await;
    assert_eq!(turned.status().as_u16(), 200);
    let turned = image::load_from_memory(&turned.bytes().await.unwrap()).unwrap();
    assert_eq!(
        (turned.width(), turned.height()),
        (straight.width(), straight.height())
    );
    assert_ne!(turned.to_luma8().into_raw(), straight.to_luma8().into_raw());
    // The lit wall fills much of the view.
    let lit = straight.to_luma8().pixels().filter(|p| p.0[0] > 20).count();
    assert!(
        lit * 4 > (straight.width() * straight.height()) as usize,
        "{lit} lit pixels"
    );
    assert_problem(view("frame=3").await, 404, "no_pose").await;
    assert_invalid(view("frame=6&width=4").await, "width").await;
    assert_invalid(view("frame=6&roll=NaN").await, "roll").await;
    assert_problem(
        app.get(&format!("/api/v1/jobs/{failed}/render.png?frame=0"))
            .await,
        409,
        "job_not_finished",
    )
    .await;
}

/// EM ↔ CT without fiducials: the tip's tracked path fitted to the model's centre lines from a placement given as
/// a parameter, 5 mm and 4° off the truth. The fiducials, where listed, measure the fit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_video_is_registered_by_the_centre_lines_without_fiducials() {
    use carina_core::model_files::VersionedJson;
    let dir = tempfile::tempdir().unwrap();
    let (manifest, model) = tokio::task::block_in_place(|| phantom_with_model(dir.path(), 200));
    let app = spawn_app(Backend::Sqlite).await;
    let session = app.session().await;
    let all = upload_session(&app, &session, dir.path(), &manifest, &model).await;
    let fiducials = all[4].clone();
    let without: Vec<String> = all.iter().filter(|a| **a != fiducials).cloned().collect();
    let truth = carina_core::model_files::FiducialRegistration::read(
        &dir.path().join(&manifest.calibration.registration),
    )
    .unwrap()
    .true_fg_to_ct()
    .unwrap();
    let (start, rows) = crate::common::placement_off(&truth);
    // Without fiducials and without a placement, or with a placement that is not rigid or not a 4 × 4 matrix:
    // refused when submitted, naming what to give.
    let problem = assert_problem(
        submit(&app, &session, &without, json!({})).await,
        422,
        "invalid_field",
    )
    .await;
    assert!(
        problem.field.as_deref() == Some("inputs")
            && problem.detail.contains("fiducials")
            && problem.detail.contains("centre_lines_from"),
        "{problem:?}"
    );
    for bad in [
        json!([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        json!("identity"),
    ] {
        assert_invalid(
            submit(&app, &session, &without, json!({"centre_lines_from": bad})).await,
            "parameters.centre_lines_from",
        )
        .await;
    }
    let targets = carina_core::model_files::ShapeModelFile::read(&model.join("shape_model.json"))
        .unwrap()
        .mean_points();
    let before = carina_core::registration::target_error_rms(&start, &truth, &targets);
    for (inputs, measured) in [(&without, false), (&all, true)] {
        let job: Job = read_as(
            submit(
                &app,
                &session,
                inputs,
                json!({"centre_lines_from": rows, "mode": "c", "every": 40}),
            )
            .await,
            202,
        )
        .await;
        let record = finished(&app, &job.id.to_string(), 600).await;
        assert_eq!(record["state"], "succeeded", "{record}");
        let em_to_ct = &record["result"]["em_to_ct"];
        assert_eq!(em_to_ct["method"], "centre_lines", "{record}");
        assert!(
            em_to_ct["residual_rms_mm"].as_f64().unwrap() < 3.0,
            "{record}"
        );
        match em_to_ct["tre_rms_mm"].as_f64() {
            None => assert!(!measured, "{record}"),
            Some(tre) => {
                assert!(measured, "{record}");
                eprintln!("centre-line job: TRE {tre:.2} mm from {before:.2} mm");
                // As in tests/track_cli.rs: 8 s along nearly collinear bronchi leave the fit ill-posed; it
                // must still come closer than it started.
                assert!(
                    tre < 0.8 * before,
                    "centre-line TRE {tre:.2} mm from {before:.2} mm"
                );
            }
        }
        assert_eq!(record["result"]["fields"], 10, "{record}");
    }
    app.stop().await;
}
