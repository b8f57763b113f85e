//! The HTTP API, end to end, against a real server on 127.0.0.1:0 — on SQLite and on PostgreSQL.

mod common;
#[path = "../server/static_digest.rs"]
mod static_digest;

use std::time::Duration;

use common::{assert_problem, sha256_hex, spawn_app, spawn_app_with, test_bytes, Backend};
use serde_json::{json, Value};

on_both_backends!(
    lab_records_can_be_created_listed_changed_and_deleted,
    upload_and_download_are_byte_exact_and_deduplicated,
    range_requests_and_etags_follow_rfc_9110,
    oversized_uploads_get_413_and_leave_nothing,
    bad_requests_get_problem_documents,
    file_names_with_dot_dot_are_stored_safely,
    a_job_reports_progress_and_finishes_with_a_result,
    a_running_job_can_be_cancelled,
    jobs_are_checked_when_submitted,
    the_event_stream_follows_a_job_to_its_end,
    verification_finds_a_damaged_blob,
    operations_endpoints_answer,
    a_client_that_breaks_off_an_upload_leaves_nothing,
    shutdown_is_not_held_up_by_open_event_streams,
    uploads_of_known_kinds_are_read_and_summarised,
    unreadable_uploads_are_refused_and_leave_nothing,
    ct_slices_are_served_as_windowed_png,
    tracking_samples_are_served_and_resampled,
    videos_are_probed_on_upload_and_served_frame_by_frame,
);

async fn lab_records_can_be_created_listed_changed_and_deleted(backend: Backend) {
    let app = spawn_app(backend).await;
    let mut ids = Vec::new();
    for name in ["Phantom study", "Clinical pilot", "Teaching set"] {
        let response = app
            .post_json("/api/v1/projects", json!({ "name": name }))
            .await;
        assert_eq!(response.status(), 201);
        let project: Value = response.json().await.unwrap();
        assert_eq!(project["name"], name);
        ids.push(project["id"].as_str().unwrap().to_owned());
    }
    let duplicate = app
        .post_json("/api/v1/projects", json!({ "name": "Phantom study" }))
        .await;
    assert_problem(duplicate, 409, "conflict").await;

    let first = app.get_json("/api/v1/projects?limit=2").await;
    assert_eq!(first["items"].as_array().unwrap().len(), 2);
    let cursor = first["next_cursor"].as_str().expect("a second page");
    let second = app
        .get_json(&format!("/api/v1/projects?limit=2&cursor={cursor}"))
        .await;
    assert_eq!(second["items"].as_array().unwrap().len(), 1);
    assert!(second["next_cursor"].is_null());
    let listed: Vec<&str> = first["items"]
        .as_array()
        .unwrap()
        .iter()
        .chain(second["items"].as_array().unwrap())
        .map(|p| p["id"].as_str().unwrap())
        .collect();
    assert_eq!(listed, ids.iter().map(String::as_str).collect::<Vec<_>>());

    let patched: Value = app
        .client
        .patch(app.url(&format!("/api/v1/projects/{}", ids[0])))
        .json(&json!({ "description": "Silicone airway, six CT phases" }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(patched["description"], "Silicone airway, six CT phases");
    assert_eq!(patched["name"], "Phantom study");

    let subject: Value = app
        .post_json(
            &format!("/api/v1/projects/{}/subjects", ids[0]),
            json!({ "label": "PH-01" }),
        )
        .await
        .json()
        .await
        .unwrap();
    let subject_id = subject["id"].as_str().unwrap();
    let session = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "2026-11-30", "acquired_on": "2026-11-30" }),
        )
        .await;
    assert_eq!(session.status(), 201);
    let session: Value = session.json().await.unwrap();
    assert_eq!(session["project_id"], ids[0].as_str());
    let session_id = session["id"].as_str().unwrap();

    let cleared: Value = app
        .client
        .patch(app.url(&format!("/api/v1/sessions/{session_id}")))
        .json(&json!({ "acquired_on": null }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(cleared["acquired_on"].is_null());
    assert_eq!(cleared["label"], "2026-11-30");

    let bad_date = app
        .post_json(
            &format!("/api/v1/subjects/{subject_id}/sessions"),
            json!({ "label": "x", "acquired_on": "30/11/2026" }),
        )
        .await;
    let problem = assert_problem(bad_date, 422, "invalid_field").await;
    assert_eq!(problem["field"], "acquired_on");

    let refused = app
        .client
        .delete(app.url(&format!("/api/v1/projects/{}", ids[0])))
        .send()
        .await
        .unwrap();
    assert_problem(refused, 409, "conflict").await;
    let deleted = app
        .client
        .delete(app.url(&format!("/api/v1/projects/{}?cascade=true", ids[0])))
        .send()
        .await
        .unwrap();
    assert_eq!(deleted.status(), 204);
    assert_problem(
        app.get(&format!("/api/v1/sessions/{session_id}")).await,
        404,
        "not_found",
    )
    .await;
    assert_problem(
        app.get(&format!("/api/v1/subjects/{subject_id}")).await,
        404,
        "not_found",
    )
    .await;
}

async fn upload_and_download_are_byte_exact_and_deduplicated(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let bytes = test_bytes(3 * 1024 * 1024 + 17, 7);
    let response = app
        .client
        .post(app.url(&format!("/api/v1/sessions/{session}/assets")))
        .query(&[("kind", "other")])
        .header("content-type", "application/gzip")
        .header(
            "content-disposition",
            "attachment; filename=\"thorax phase 1.nii.gz\"",
        )
        .header("x-carina-user", "dr.lee")
        .body(bytes.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 201);
    let asset: Value = response.json().await.unwrap();
    assert_eq!(asset["file_name"], "thorax phase 1.nii.gz");
    assert_eq!(asset["kind"], "other");
    assert_eq!(asset["media_type"], "application/gzip");
    assert_eq!(asset["size_bytes"], bytes.len());
    assert_eq!(asset["sha256"], sha256_hex(&bytes));
    assert_eq!(asset["created_by"], "dr.lee");

    let download = app
        .get(&format!(
            "/api/v1/assets/{}/content",
            asset["id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(download.status(), 200);
    assert_eq!(download.headers()["content-type"], "application/gzip");
    assert_eq!(
        download.headers()["content-length"],
        bytes.len().to_string().as_str()
    );
    assert_eq!(download.bytes().await.unwrap().as_ref(), bytes.as_slice());

    let again = app.upload_ok(&session, "copy.nii.gz", bytes.clone()).await;
    assert_ne!(again["id"], asset["id"]);
    assert_eq!(again["sha256"], asset["sha256"]);
    assert_eq!(
        app.blob_files().len(),
        1,
        "identical content is stored once"
    );

    let report = app
        .upload(&session, "report", "summary.json", b"{}".to_vec())
        .await;
    assert_eq!(report.status(), 201);
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets?kind=other"))
        .await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 2);
    let reports = app
        .get_json(&format!("/api/v1/sessions/{session}/assets?kind=report"))
        .await;
    assert_eq!(reports["items"].as_array().unwrap().len(), 1);
    let all = app
        .get_json(&format!("/api/v1/sessions/{session}/assets"))
        .await;
    assert_eq!(all["items"].as_array().unwrap().len(), 3);

    let empty = app.upload_ok(&session, "empty.txt", Vec::new()).await;
    assert_eq!(empty["size_bytes"], 0);
    let body = app
        .get(&format!(
            "/api/v1/assets/{}/content",
            empty["id"].as_str().unwrap()
        ))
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
    let path = app.url(&format!(
        "/api/v1/assets/{}/content",
        asset["id"].as_str().unwrap()
    ));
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
        .client
        .post(app.url(&format!("/api/v1/sessions/{session}/assets")))
        .query(&[("kind", "other"), ("file_name", "stream.bin")])
        .body(reqwest::Body::wrap_stream(futures::stream::iter(chunks)))
        .send()
        .await
        .unwrap();
    assert_problem(streamed, 413, "payload_too_large").await;

    let fits = app
        .upload(&session, "other", "fits.bin", test_bytes(64 * 1024, 2))
        .await;
    assert_eq!(fits.status(), 201);
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets"))
        .await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 1);
    assert_eq!(
        app.blob_files().len(),
        1,
        "only the upload that fit is stored"
    );
}

async fn bad_requests_get_problem_documents(backend: Backend) {
    let app = spawn_app(backend).await;
    let malformed = app
        .client
        .post(app.url("/api/v1/projects"))
        .header("content-type", "application/json")
        .body("{\"name\": ")
        .send()
        .await
        .unwrap();
    assert_problem(malformed, 400, "malformed_json").await;

    let wrong_type = app
        .client
        .post(app.url("/api/v1/projects"))
        .header("content-type", "text/plain")
        .body("{\"name\": \"x\"}")
        .send()
        .await
        .unwrap();
    assert_problem(wrong_type, 415, "unsupported_media_type").await;

    let typo = app
        .post_json("/api/v1/projects", json!({ "nmae": "x" }))
        .await;
    assert_problem(typo, 422, "invalid_field").await;

    let blank = app
        .post_json("/api/v1/projects", json!({ "name": "   " }))
        .await;
    let problem = assert_problem(blank, 422, "invalid_field").await;
    assert_eq!(problem["field"], "name");

    let unknown = app
        .get("/api/v1/projects/01938a6e-0000-7000-8000-000000000000")
        .await;
    assert_problem(unknown, 404, "not_found").await;
    let unknown_asset = app
        .get("/api/v1/assets/01938a6e-0000-7000-8000-000000000000/content")
        .await;
    assert_problem(unknown_asset, 404, "not_found").await;
    let unknown_job = app
        .get("/api/v1/jobs/01938a6e-0000-7000-8000-000000000000")
        .await;
    assert_problem(unknown_job, 404, "not_found").await;

    let not_an_id = app.get("/api/v1/sessions/42").await;
    let problem = assert_problem(not_an_id, 422, "invalid_field").await;
    assert_eq!(problem["field"], "session_id");

    assert_problem(
        app.get("/api/v1/no-such-thing").await,
        404,
        "route_not_found",
    )
    .await;
    let wrong_method = app
        .client
        .put(app.url("/api/v1/projects"))
        .send()
        .await
        .unwrap();
    assert_problem(wrong_method, 405, "method_not_allowed").await;

    let session = app.session().await;
    let bad_kind = app.upload(&session, "ct", "a.nii", vec![1, 2, 3]).await;
    let problem = assert_problem(bad_kind, 422, "invalid_field").await;
    assert_eq!(problem["field"], "kind");
    let no_name = app
        .client
        .post(app.url(&format!("/api/v1/sessions/{session}/assets?kind=other")))
        .body(vec![1u8, 2, 3])
        .send()
        .await
        .unwrap();
    assert_problem(no_name, 422, "invalid_field").await;
    let form = app
        .client
        .post(app.url(&format!(
            "/api/v1/sessions/{session}/assets?kind=other&file_name=a"
        )))
        .header("content-type", "multipart/form-data; boundary=x")
        .body("--x--")
        .send()
        .await
        .unwrap();
    assert_problem(form, 415, "unsupported_media_type").await;
    let bad_limit = app.get("/api/v1/projects?limit=0").await;
    assert_problem(bad_limit, 422, "invalid_field").await;
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets"))
        .await;
    assert!(
        listed["items"].as_array().unwrap().is_empty(),
        "nothing half-stored"
    );
}

async fn file_names_with_dot_dot_are_stored_safely(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let asset = app
        .upload_ok(&session, "../../../etc/passwd", b"root:x:0:0".to_vec())
        .await;
    assert_eq!(asset["file_name"], "passwd");
    assert_eq!(asset["metadata"]["client_file_name"], "../../../etc/passwd");
    let files = app.blob_files();
    assert_eq!(files.len(), 1);
    assert!(files[0].starts_with(app.data_dir.path()), "{files:?}");
    assert!(files[0].ends_with(sha256_hex(b"root:x:0:0")), "{files:?}");
    let download = app
        .get(&format!(
            "/api/v1/assets/{}/content",
            asset["id"].as_str().unwrap()
        ))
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
    assert_eq!(windows["file_name"], "CT1.dcm");
    let hopeless = app.upload(&session, "other", "../..", vec![0; 10]).await;
    assert_problem(hopeless, 422, "invalid_field").await;
}

async fn submit_verify(
    app: &common::TestApp,
    session: &str,
    inputs: &[&str],
    parameters: Value,
) -> reqwest::Response {
    app.post_json(
        "/api/v1/jobs",
        json!({ "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS, "inputs": inputs, "parameters": parameters }),
    )
    .await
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
    let ids = [a["id"].as_str().unwrap(), b["id"].as_str().unwrap()];
    // 2 MiB at 1.5 MiB/s: long enough to be seen running part-way.
    let response = submit_verify(
        &app,
        &session,
        &ids,
        json!({ "max_bytes_per_second": 1_572_864 }),
    )
    .await;
    assert_eq!(response.status(), 202);
    let job: Value = response.json().await.unwrap();
    assert_eq!(job["state"], "queued");
    assert_eq!(job["input_asset_ids"], json!(ids));
    let id = job["id"].as_str().unwrap();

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

    let done = app
        .wait_job(id, Duration::from_secs(20), |j| j["state"] == "succeeded")
        .await;
    assert_eq!(done["progress"], 1.0);
    assert_eq!(done["result"]["all_intact"], true);
    assert_eq!(done["result"]["verified"], 2);
    assert!(done["finished_at"].is_string() && done["started_at"].is_string());
    let results = done["result_asset_ids"].as_array().unwrap();
    assert_eq!(results.len(), 1);
    let report_asset = app
        .get_json(&format!("/api/v1/assets/{}", results[0].as_str().unwrap()))
        .await;
    assert_eq!(report_asset["kind"], "report");
    assert_eq!(report_asset["produced_by_job"], id);
    let report: Value = app
        .get(&format!(
            "/api/v1/assets/{}/content",
            results[0].as_str().unwrap()
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(report["assets"][1]["actual_sha256"], b["sha256"]);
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
    let a = app
        .upload_ok(&session, "a.bin", test_bytes(1024 * 1024, 5))
        .await;
    let job: Value = submit_verify(
        &app,
        &session,
        &[a["id"].as_str().unwrap()],
        json!({ "max_bytes_per_second": 65536 }),
    )
    .await
    .json()
    .await
    .unwrap();
    let id = job["id"].as_str().unwrap();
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
    assert!(problem["detail"]
        .as_str()
        .unwrap()
        .contains(carina::jobs::kinds::VERIFY_ASSETS));
    let no_inputs = submit_verify(&app, &session, &[], json!({})).await;
    assert_eq!(
        assert_problem(no_inputs, 422, "invalid_field").await["field"],
        "inputs"
    );
    let bad_parameter = submit_verify(
        &app,
        &session,
        &[mine["id"].as_str().unwrap()],
        json!({ "speed": 3 }),
    )
    .await;
    assert_problem(bad_parameter, 422, "invalid_field").await;
    let cross = submit_verify(
        &app,
        &session,
        &[foreign["id"].as_str().unwrap()],
        json!({}),
    )
    .await;
    assert_problem(cross, 409, "conflict").await;
    let missing = submit_verify(
        &app,
        &session,
        &["01938a6e-0000-7000-8000-000000000000"],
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
    let a = app
        .upload_ok(&session, "a.bin", test_bytes(512 * 1024, 9))
        .await;
    let job: Value = submit_verify(
        &app,
        &session,
        &[a["id"].as_str().unwrap()],
        json!({ "max_bytes_per_second": 524288 }),
    )
    .await
    .json()
    .await
    .unwrap();
    let id = job["id"].as_str().unwrap();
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
    let job: Value = submit_verify(&app, &session, &[asset["id"].as_str().unwrap()], json!({}))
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

async fn operations_endpoints_answer(backend: Backend) {
    let app = spawn_app(backend).await;
    assert_eq!(app.get_json("/healthz").await["status"], "ok");
    let ready = app.get_json("/readyz").await;
    assert_eq!(ready["database"], "ok");
    assert_eq!(ready["blob_store"], "ok");
    app.get("/api/v1/projects").await;
    let metrics = app.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains(
            "carina_http_requests_total{method=\"GET\",route=\"/api/v1/projects\",status=\"200\"}"
        ),
        "{metrics}"
    );
    assert!(metrics.contains("carina_queue_depth"), "{metrics}");
    assert!(
        metrics.contains("carina_jobs{state=\"running\"}"),
        "{metrics}"
    );
    let doc = app.get_json("/api/v1/openapi.json").await;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"));
    for path in [
        "/api/v1/projects",
        "/api/v1/sessions/{id}/assets",
        "/api/v1/assets/{id}/content",
        "/api/v1/jobs/{id}/events",
    ] {
        assert!(
            doc["paths"].get(path).is_some(),
            "{path} missing from the OpenAPI document"
        );
    }
    let page = app.get("/").await;
    assert_eq!(page.status(), 200);
    // The binary serves the pages as they are on disk now: a change under static/ (the web step's three.js
    // added after a first build, say) rebuilt it.
    let on_disk = static_digest::static_digest(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static"),
    );
    assert_eq!(page.headers()["x-carina-pages"], on_disk.as_str());
    assert!(page.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let docs = app.get("/api.html").await;
    assert_eq!(docs.status(), 200);
    assert_problem(app.get("/../Cargo.toml").await, 404, "not_found").await;
}

async fn a_client_that_breaks_off_an_upload_leaves_nothing(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let mut chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..12).map(|i| Ok(test_bytes(1024 * 1024, i))).collect();
    chunks.push(Err(std::io::Error::other("the client's disk went away")));
    let sent = app
        .client
        .post(app.url(&format!("/api/v1/sessions/{session}/assets")))
        .query(&[("kind", "video"), ("file_name", "broken.mp4")])
        .body(reqwest::Body::wrap_stream(futures::stream::iter(chunks)))
        .send()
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
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets"))
        .await;
    assert!(listed["items"].as_array().unwrap().is_empty());
}

async fn shutdown_is_not_held_up_by_open_event_streams(backend: Backend) {
    let app = spawn_app(backend).await;
    let stream = app.get("/api/v1/events/jobs").await;
    assert_eq!(stream.status(), 200);
    tokio::time::timeout(Duration::from_secs(10), app.stop())
        .await
        .expect("the server stops while a client holds an event stream open");
    drop(stream);
}

fn shared(relative: &str) -> Vec<u8> {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(relative);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

async fn uploads_of_known_kinds_are_read_and_summarised(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    // Named .bin on purpose: the format is recognised by content, not by name.
    let ct = app
        .upload(
            &session,
            "ct_volume",
            "phase1.bin",
            shared("ct/totalseg_example_ct_sm.nii.gz"),
        )
        .await;
    assert_eq!(ct.status(), 201);
    let ct: Value = ct.json().await.unwrap();
    assert_eq!(ct["metadata"]["format"]["format"], "nifti-1");
    assert_eq!(ct["metadata"]["format"]["dims"], json!([122, 101, 30]));
    let log = app
        .upload(
            &session,
            "tracking_log",
            "aurora.csv",
            shared("em/ndi/NDIdata_snakeravenTest_2_2_21.csv"),
        )
        .await;
    assert_eq!(log.status(), 201);
    let log: Value = log.json().await.unwrap();
    assert_eq!(
        log["metadata"]["format"]["tools"].as_array().unwrap().len(),
        4
    );
    let plus = app
        .upload(
            &session,
            "tracking_log",
            "buffer.mha",
            shared("em/plus/SlidingProbeTrackingData.igs.mha"),
        )
        .await;
    assert_eq!(plus.status(), 201);
    let calibration = app
        .upload(
            &session,
            "camera_calibration",
            "scope.yml",
            shared("calib/opencv_realsense_gen2_calibration.yml"),
        )
        .await;
    assert_eq!(calibration.status(), 201);
    let calibration: Value = calibration.json().await.unwrap();
    assert_eq!(
        calibration["metadata"]["format"]["image_size"],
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
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .starts_with("scan.nii: "),
        "{problem}"
    );
    let truncated = shared("ct/totalseg_example_ct_sm.nii.gz");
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
        .upload(
            &session,
            "tracking_log",
            "scan.nii.gz",
            shared("ct/totalseg_example_ct_sm.nii.gz"),
        )
        .await;
    assert_problem(wrong_kind, 422, "unreadable_file").await;
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets"))
        .await;
    assert!(
        listed["items"].as_array().unwrap().is_empty(),
        "nothing stored: {listed}"
    );
    assert!(
        app.blob_files().is_empty(),
        "no blob left: {:?}",
        app.blob_files()
    );
}

async fn ct_slices_are_served_as_windowed_png(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let ct: Value = app
        .upload(
            &session,
            "ct_volume",
            "abdomen.nii.gz",
            shared("ct/totalseg_example_ct_sm.nii.gz"),
        )
        .await
        .json()
        .await
        .unwrap();
    let id = ct["id"].as_str().unwrap();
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
    assert_eq!(
        assert_problem(bad_plane, 422, "invalid_field").await["field"],
        "plane"
    );
    let outside = app
        .get(&format!("/api/v1/assets/{id}/slice.png?index=30"))
        .await;
    assert_eq!(
        assert_problem(outside, 422, "invalid_field").await["field"],
        "index"
    );
    let other = app
        .upload_ok(&session, "notes.txt", b"hello".to_vec())
        .await;
    let not_ct = app
        .get(&format!(
            "/api/v1/assets/{}/slice.png",
            other["id"].as_str().unwrap()
        ))
        .await;
    assert_problem(not_ct, 409, "not_a_volume").await;
}

async fn tracking_samples_are_served_and_resampled(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let log: Value = app
        .upload(
            &session,
            "tracking_log",
            "buffer.mha",
            shared("em/plus/SyntheticTrackerBuffer20.igs.mha"),
        )
        .await
        .json()
        .await
        .unwrap();
    let id = log["id"].as_str().unwrap();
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

fn make_video(args: &[&str]) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("clip.mp4");
    let status = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi"])
        .args(args)
        .arg(&path)
        .status()
        .expect("ffmpeg runs (apt-get install ffmpeg)");
    assert!(status.success());
    std::fs::read(path).unwrap()
}

async fn videos_are_probed_on_upload_and_served_frame_by_frame(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let clip = make_video(&[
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
        .upload(
            &session,
            "camera_calibration",
            "scope.yml",
            shared("calib/opencv_realsense_gen2_calibration.yml"),
        )
        .await;
    let calibration: Value = calibration.json().await.unwrap();
    let undistorted = app
        .get(&format!(
            "/api/v1/assets/{id}/frames/7?mode=undistorted&calibration={}",
            calibration["id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(undistorted.status(), 200);
    let log: Value = app
        .upload(
            &session,
            "tracking_log",
            "tip.mha",
            shared("em/plus/SyntheticTrackerBuffer20.igs.mha"),
        )
        .await
        .json()
        .await
        .unwrap();
    // The log's clock starts at 1.0 s; with the offset, frame n (n / 25 s) is looked up at 1 + n / 25.
    let aligned = app
        .get_json(&format!(
            "/api/v1/assets/{}/samples?video={id}&clock_offset=1.0&max_gap=0.6",
            log["id"].as_str().unwrap()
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
    assert_eq!(
        assert_problem(past_end, 422, "invalid_field").await["field"],
        "n"
    );
    let no_calibration = app
        .get(&format!("/api/v1/assets/{id}/frames/1?mode=undistorted"))
        .await;
    assert_problem(no_calibration, 422, "invalid_field").await;

    let broken = app
        .upload(&session, "video", "broken.mp4", test_bytes(20_000, 5))
        .await;
    let problem = assert_problem(broken, 422, "unreadable_file").await;
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .starts_with("broken.mp4: "),
        "{problem}"
    );
    let listed = app
        .get_json(&format!("/api/v1/sessions/{session}/assets?kind=video"))
        .await;
    assert_eq!(listed["items"].as_array().unwrap().len(), 1);
}
