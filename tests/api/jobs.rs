//! Jobs: submitted and checked, followed by progress and events, cancelled, and what verification finds.

use std::time::Duration;

use crate::common::{assert_invalid, assert_problem, read_as, spawn_app, test_bytes, Backend};
use carina::api::bodies::{Asset, Job};
use serde_json::{json, Value};

crate::on_both_backends! {
    a_job_reports_progress_and_finishes_with_a_result, a_running_job_can_be_cancelled,
    jobs_are_checked_when_submitted, the_event_stream_follows_a_job_to_its_end,
    verification_finds_a_damaged_blob
}

async fn submit_verify(
    app: &crate::common::TestApp,
    session: &str,
    inputs: &[String],
    parameters: Value,
) -> reqwest::Response {
    app.post_json(
        "/api/v1/jobs",
        json!({ "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS, "inputs": inputs, "parameters": parameters }),
    )
    .await
}

/// A verify-assets job over one new upload of `bytes`, read at `rate` bytes a second; its id.
async fn throttled_job(
    app: &crate::common::TestApp,
    session: &str,
    bytes: Vec<u8>,
    rate: u64,
) -> String {
    let a = app.upload_ok(session, "a.bin", bytes).await;
    let inputs = [a.id.to_string()];
    let job: Job = read_as(
        submit_verify(
            app,
            session,
            &inputs,
            json!({ "max_bytes_per_second": rate }),
        )
        .await,
        202,
    )
    .await;
    job.id.to_string()
}

async fn a_job_reports_progress_and_finishes_with_a_result(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let a = app
        .upload_ok(&session, "a.bin", test_bytes(1024 * 1024, 1))
        .await;
    let b = app
        .upload_ok(&session, "b.bin", test_bytes(1024 * 1024, 2))
        .await;
    let ids = [a.id.to_string(), b.id.to_string()];
    // 2 MiB at 1.5 MiB/s: long enough to be seen running part-way.
    let response = submit_verify(
        &app,
        &session,
        &ids,
        json!({ "max_bytes_per_second": 1_572_864 }),
    )
    .await;
    let job: Job = read_as(response, 202).await;
    // The job as submitted, even where an idle worker claims it at once.
    assert_eq!(job.state, "queued");
    assert_eq!(job.kind, carina::jobs::kinds::VERIFY_ASSETS);
    assert_eq!(job.input_asset_ids, [a.id, b.id]);
    assert!(job.result_asset_ids.is_empty() && !job.cancel_requested);
    let id = &job.id.to_string();

    let midway = app
        .wait_job(id, Duration::from_secs(10), |j| {
            j["state"] == "running" && j["progress"].as_f64().unwrap() > 0.05
        })
        .await;
    assert!(midway["progress"].as_f64().unwrap() < 1.0);
    assert!(
        midway["stage"].as_str().unwrap().starts_with("verifying"),
        "{midway}"
    );
    assert_eq!(midway["attempt"], 1);

    let done: Job = serde_json::from_value(
        app.wait_job(id, Duration::from_secs(20), |j| j["state"] == "succeeded")
            .await,
    )
    .unwrap();
    assert_eq!(done.progress, 1.0);
    let result = done.result.expect("a result");
    assert_eq!(result["all_intact"], true);
    assert_eq!(result["verified"], 2);
    assert!(done.finished_at.is_some() && done.started_at.is_some());
    assert_eq!(done.result_asset_ids.len(), 1);
    let report_asset: Asset = app
        .get_as(&format!("/api/v1/assets/{}", done.result_asset_ids[0]))
        .await;
    assert_eq!(report_asset.kind, "report");
    assert_eq!(report_asset.produced_by_job, Some(job.id));
    let report: Value = app
        .get(&format!(
            "/api/v1/assets/{}/content",
            done.result_asset_ids[0]
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(report["assets"][1]["actual_sha256"], b.sha256.as_str());
    assert_eq!(report["bytes_read"], 2 * 1024 * 1024);

    let log: Value = app.get_json(&format!("/api/v1/jobs/{id}/log")).await;
    let lines: Vec<&str> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["message"].as_str().unwrap())
        .collect();
    assert!(lines[0].starts_with("attempt 1 started"), "{lines:?}");
    assert!(
        lines.iter().any(|l| l.contains("a.bin: intact")),
        "{lines:?}"
    );
    let after = log[1]["seq"].as_i64().unwrap();
    let rest: Value = app
        .get_json(&format!("/api/v1/jobs/{id}/log?after={after}"))
        .await;
    assert_eq!(rest.as_array().unwrap().len(), lines.len() - 2);

    let by_session = app
        .get_json(&format!(
            "/api/v1/jobs?session_id={session}&state=succeeded"
        ))
        .await;
    assert_eq!(by_session["items"].as_array().unwrap().len(), 1);
    let none_running = app.get_json("/api/v1/jobs?state=running").await;
    assert!(none_running["items"].as_array().unwrap().is_empty());
}

async fn a_running_job_can_be_cancelled(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let id = &throttled_job(&app, &session, test_bytes(1024 * 1024, 5), 65536).await;
    app.wait_job(id, Duration::from_secs(10), |j| j["state"] == "running")
        .await;
    let cancel = app.cancel(id).await;
    assert_eq!(cancel.status(), 202);
    let cancelled = app
        .wait_job(id, Duration::from_secs(10), |j| j["state"] == "cancelled")
        .await;
    assert!(cancelled["progress"].as_f64().unwrap() < 1.0);
    assert!(cancelled["result_asset_ids"].as_array().unwrap().is_empty());
    let again = app.cancel(id).await;
    assert_eq!(
        again.status(),
        200,
        "cancelling a finished job changes nothing"
    );
    let log = app.get_json(&format!("/api/v1/jobs/{id}/log")).await;
    assert!(
        log.as_array()
            .unwrap()
            .iter()
            .any(|l| l["message"] == "cancelled on request"),
        "{log}"
    );
}

async fn jobs_are_checked_when_submitted(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let other_session = app.session().await;
    let foreign = app.upload_ok(&other_session, "x.bin", vec![1, 2, 3]).await;
    let mine = app.upload_ok(&session, "y.bin", vec![4, 5, 6]).await;

    let unknown_kind = app
        .post_json(
            "/api/v1/jobs",
            json!({ "session_id": session, "kind": "build-everything" }),
        )
        .await;
    let problem = assert_problem(unknown_kind, 422, "invalid_field").await;
    assert!(problem.detail.contains(carina::jobs::kinds::VERIFY_ASSETS));
    let no_inputs = submit_verify(&app, &session, &[], json!({})).await;
    assert_invalid(no_inputs, "inputs").await;
    let bad_parameter = submit_verify(
        &app,
        &session,
        &[mine.id.to_string()],
        json!({ "speed": 3 }),
    )
    .await;
    assert_problem(bad_parameter, 422, "invalid_field").await;
    let cross = submit_verify(&app, &session, &[foreign.id.to_string()], json!({})).await;
    assert_problem(cross, 409, "conflict").await;
    let missing = submit_verify(
        &app,
        &session,
        &["01938a6e-0000-7000-8000-000000000000".to_owned()],
        json!({}),
    )
    .await;
    assert_problem(missing, 404, "not_found").await;
    let jobs = app.get_json("/api/v1/jobs").await;
    assert!(
        jobs["items"].as_array().unwrap().is_empty(),
        "no job was stored: {jobs}"
    );
    let kinds = app.get_json("/api/v1/job-kinds").await;
    assert!(kinds
        .as_array()
        .unwrap()
        .iter()
        .any(|k| k["kind"] == carina::jobs::kinds::VERIFY_ASSETS));
}

async fn the_event_stream_follows_a_job_to_its_end(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let id = &throttled_job(&app, &session, test_bytes(512 * 1024, 9), 524288).await;
    let response = app.get(&format!("/api/v1/jobs/{id}/events")).await;
    assert_eq!(response.headers()["content-type"], "text/event-stream");
    let text = tokio::time::timeout(Duration::from_secs(20), response.text())
        .await
        .expect("the stream ends when the job does")
        .unwrap();
    let events: Vec<Value> = text
        .lines()
        .filter_map(|l| l.strip_prefix("data: "))
        .map(|d| serde_json::from_str(d).unwrap())
        .collect();
    assert!(events.len() >= 2, "{text}");
    assert_eq!(events.last().unwrap()["state"], "succeeded");
    let progress: Vec<f64> = events
        .iter()
        .map(|e| e["progress"].as_f64().unwrap())
        .collect();
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");
}

async fn verification_finds_a_damaged_blob(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let bytes = test_bytes(200_000, 11);
    let asset = app.upload_ok(&session, "scan.bin", bytes).await;
    let blob = app.blob_files().pop().unwrap();
    let mut damaged = std::fs::read(&blob).unwrap();
    damaged[1234] ^= 0x40;
    std::fs::write(&blob, damaged).unwrap();
    let job: Value = submit_verify(&app, &session, &[asset.id.to_string()], json!({}))
        .await
        .json()
        .await
        .unwrap();
    let done = app
        .wait_job(job["id"].as_str().unwrap(), Duration::from_secs(10), |j| {
            j["state"] == "succeeded"
        })
        .await;
    assert_eq!(done["result"]["all_intact"], false);
    assert_eq!(done["result"]["damaged"], 1);
}
