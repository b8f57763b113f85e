//! Crash safety: `kill -9` the real `carina serve` mid-job and mid-upload, start it again, and check that
//! nothing is lost, duplicated or left behind — on SQLite and on PostgreSQL.

mod common;

use std::time::Duration;

use common::processes::CarinaProcess;
use common::tus::{streamed_body, TusUpload};
use common::{files_under, read_json, submit_verify, test_bytes, Backend, TestDatabase};
use serde_json::{json, Value};

fn start(data_dir: &std::path::Path, database_url: Option<&str>) -> CarinaProcess {
    CarinaProcess::start("serve", data_dir, database_url, &[])
}

fn start_as(role: &str, data_dir: &std::path::Path, database_url: Option<&str>) -> CarinaProcess {
    CarinaProcess::start(role, data_dir, database_url, &[])
}

async fn job(client: &reqwest::Client, base: &str, id: &str) -> Value {
    read_json(client, format!("{base}/api/v1/jobs/{id}")).await
}

on_both_backends!(
    a_separate_worker_process_shares_the_queue,
    a_job_killed_mid_run_completes_once_on_restart,
    an_upload_killed_halfway_leaves_nothing,
    a_resumable_upload_killed_mid_request_resumes_from_what_was_synced
);

async fn a_job_killed_mid_run_completes_once_on_restart(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = db.as_ref().map(|d| d.url.as_str());
    let client = common::cli_admin_client(dir.path(), url);
    let server = start(dir.path(), url);
    let base = server.base.clone();
    let session = common::session_over_http(&client, &base).await;
    let asset: Value = client
        .post(format!(
            "{base}/api/v1/sessions/{session}/assets?kind=other&file_name=big.bin"
        ))
        .header("content-type", "application/octet-stream")
        .body(test_bytes(3 * 1024 * 1024, 4))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let submitted = submit_verify(&client, &base, &session, &asset).await;
    let id = submitted["id"].as_str().unwrap().to_owned();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
    loop {
        let j = job(&client, &base, &id).await;
        if j["state"] == "running" && j["progress"].as_f64().unwrap() > 0.1 {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "never ran: {j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    server.kill_9();

    let server = start(dir.path(), url);
    let base = server.base.clone();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let done = loop {
        let j = job(&client, &base, &id).await;
        if j["state"] != "running" && j["state"] != "queued" {
            break j;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "never finished after restart: {j}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempt"], 2);
    assert_eq!(done["result_asset_ids"].as_array().unwrap().len(), 1);
    assert_eq!(done["result"]["all_intact"], true);
    let assets: Value = client
        .get(format!(
            "{base}/api/v1/sessions/{session}/assets?kind=report"
        ))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        assets["items"].as_array().unwrap().len(),
        1,
        "exactly one result"
    );
    let log: Value = client
        .get(format!("{base}/api/v1/jobs/{id}/log"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let attempts: Vec<i64> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["attempt"].as_i64().unwrap())
        .collect();
    assert!(attempts.contains(&1) && attempts.contains(&2), "{log}");
    drop(server);
}

async fn an_upload_killed_halfway_leaves_nothing(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = db.as_ref().map(|d| d.url.as_str());
    let client = common::cli_admin_client(dir.path(), url);
    let server = start(dir.path(), url);
    let base = server.base.clone();
    let session = common::session_over_http(&client, &base).await;

    // Sends 12 MiB, then holds the connection open as a slow client would.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let body = streamed_body(rx);
    let upload = tokio::spawn({
        let client = client.clone();
        let url = format!("{base}/api/v1/sessions/{session}/assets?kind=video&file_name=half.mp4");
        async move {
            client
                .post(url)
                .header("content-type", "application/octet-stream")
                .body(body)
                .send()
                .await
        }
    });
    for i in 0..12 {
        tx.send(Ok(test_bytes(1024 * 1024, i))).await.unwrap();
    }
    let staging = dir.path().join("blobs").join("staging");
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while files_under(&staging).is_empty() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the upload never reached the blob store"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.kill_9();
    drop(tx);
    let _ = upload.await;
    assert!(
        !files_under(&staging).is_empty(),
        "the crash left a partial upload to sweep"
    );

    let server = start(dir.path(), url);
    let base = server.base.clone();
    let assets: Value = client
        .get(format!("{base}/api/v1/sessions/{session}/assets"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(assets["items"].as_array().unwrap().is_empty(), "{assets}");
    let left: Vec<_> = files_under(&dir.path().join("blobs"))
        .into_iter()
        .filter(|p| !p.ends_with("carina-blob-store"))
        .collect();
    assert!(left.is_empty(), "orphans after restart: {left:?}");
    drop(server);
}

/// A tus upload whose server is killed while a PATCH streams in: after the restart, HEAD answers an offset
/// whose bytes are all on disk (at least what was acknowledged before, at most what was sent), the client goes on
/// from it, and the asset is the file byte for byte, once.
async fn a_resumable_upload_killed_mid_request_resumes_from_what_was_synced(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = db.as_ref().map(|d| d.url.as_str());
    let client = common::cli_admin_client(dir.path(), url);
    let server = start(dir.path(), url);
    let base = server.base.clone();
    let session = common::session_over_http(&client, &base).await;
    let file: Vec<u8> = (0..8u64)
        .flat_map(|i| test_bytes(1024 * 1024, 100 + i))
        .collect();
    let tus = TusUpload::create(
        &client,
        &base,
        &session,
        file.len(),
        "filename cnVuLmJpbg==,kind b3RoZXI=",
    )
    .await;
    let acknowledged = 2 * 1024 * 1024;
    assert_eq!(
        tus.patch(&base, 0, file[..acknowledged].to_vec().into())
            .await
            .unwrap()
            .status(),
        204
    );

    // Three more MiB stream in, and the server dies with the request open.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let pending = tokio::spawn(tus.patch(&base, acknowledged, streamed_body(rx)));
    for mib in 2..5 {
        tx.send(Ok(file[mib * 1024 * 1024..(mib + 1) * 1024 * 1024].to_vec()))
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.kill_9();
    drop(tx);
    let _ = pending.await;

    let server = start(dir.path(), url);
    let base = server.base.clone();
    let at = tus.offset(&base).await;
    assert!(
        (acknowledged..=5 * 1024 * 1024).contains(&at),
        "offset after the crash: {at}"
    );
    let last = tus
        .patch(&base, at, file[at..].to_vec().into())
        .await
        .unwrap();
    assert_eq!(last.status(), 204);
    let asset = last.headers()["carina-asset-id"]
        .to_str()
        .unwrap()
        .to_owned();
    let content = common::asset_bytes(&client, &base, &asset).await;
    assert!(
        content.as_ref() == file.as_slice(),
        "the file byte for byte"
    );
    let assets: Value =
        read_json(&client, format!("{base}/api/v1/sessions/{session}/assets")).await;
    assert_eq!(assets["items"].as_array().unwrap().len(), 1, "one asset");
    drop(server);
}

async fn a_separate_worker_process_shares_the_queue(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = db.as_ref().map(|d| d.url.as_str());
    let client = common::cli_admin_client(dir.path(), url);
    let server = start(dir.path(), url);
    let worker = start_as("worker", dir.path(), url);
    let base = server.base.clone();
    let session = common::session_over_http(&client, &base).await;
    let asset: Value = client
        .post(format!(
            "{base}/api/v1/sessions/{session}/assets?kind=other&file_name=a.bin"
        ))
        .header("content-type", "application/octet-stream")
        .body(test_bytes(1024 * 1024, 8))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let mut ids = Vec::new();
    for _ in 0..4 {
        let job = submit_verify(&client, &base, &session, &asset).await;
        ids.push(job["id"].as_str().unwrap().to_owned());
    }
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let mut owners = std::collections::HashSet::new();
    for id in &ids {
        loop {
            let j = job(&client, &base, id).await;
            if j["state"] == "succeeded" {
                break;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "never finished: {j}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let log: Value = client
            .get(format!("{base}/api/v1/jobs/{id}/log"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let first = log[0]["message"].as_str().unwrap().to_owned();
        // "attempt 1 started on carina@<host>:<pid>:<instance>:worker-<n>": the process that ran it.
        let owner = first.rsplit(' ').next().unwrap();
        owners.insert(owner.split(':').nth(1).unwrap().to_owned());
    }
    assert_eq!(
        owners.len(),
        2,
        "both the server and the worker process ran jobs: {owners:?}"
    );
    drop(worker);
    drop(server);
}

on_both_backends!(labels_survive_a_kill_mid_edit);

/// A succeeded tracking job with a fused pose for each top field of `frames` frames, made in the store before
/// the server starts (its worker must not run it): what reviewers label.
async fn tracked_job(
    data_dir: &std::path::Path,
    database_url: Option<&str>,
    frames: usize,
) -> (String, String) {
    use carina::domain::{JobKind, UserName};
    use carina::store::{Finish, JobQueue, NewJob, RegisteredPose};
    use carina_core::registration::{FieldParity, Mode};
    let config = carina::config::Config {
        data_dir: data_dir.to_path_buf(),
        database_url: database_url.unwrap_or_default().to_owned(),
        ..carina::config::Config::default()
    };
    let (store, _) = carina::app::open_stores(&config).await.unwrap();
    let by = UserName::parse(common::ADMIN).unwrap();
    let (project, session) = common::store_session(store.as_ref(), "Reviewed", &by).await;
    let job = store
        .submit(NewJob {
            session_id: session,
            kind: JobKind::parse(carina::jobs::kinds::TRACK_VIDEO).unwrap(),
            parameters: json!({}),
            inputs: Vec::new(),
            created_by: by,
            max_attempts: 1,
        })
        .await
        .unwrap();
    let (lease, _) = store.claim("crash-test", 60_000).await.unwrap().unwrap();
    let poses = (0..frames)
        .map(|frame| RegisteredPose {
            frame,
            field: FieldParity::Top,
            time_s: frame as f64 * 0.04,
            mode: Mode::Fused,
            camera_to_ct: Some(nalgebra::Isometry3::identity()),
            roll_deg: frame as f64,
            similarity: None,
            quality: None,
            status: "registered".into(),
            refusal: None,
            b1: 0.0,
            spread: None,
        })
        .collect();
    let finished = store
        .finish(
            &lease,
            Finish::Succeeded {
                result: json!({}),
                outputs: Vec::new(),
                poses,
            },
        )
        .await
        .unwrap();
    assert!(finished);
    store.close().await;
    (project.to_string(), job.id.to_string())
}

/// A reviewer labels field after field while the server is killed with SIGKILL: every label it was told was
/// saved is there after the restart, each field's versions run 1, 2, 3… without a gap, and the audit log holds
/// one entry per version.
async fn labels_survive_a_kill_mid_edit(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    let url = db.as_ref().map(|d| d.url.as_str());
    let client = common::cli_admin_client(dir.path(), url);
    let frames = 20;
    let (project, job) = tracked_job(dir.path(), url, frames).await;
    let server = start(dir.path(), url);
    let base = server.base.clone();
    let acknowledged = std::sync::Arc::new(std::sync::Mutex::new(vec![0i64; frames]));
    let editor = {
        let (client, base, job, acknowledged) = (
            client.clone(),
            base.clone(),
            job.clone(),
            acknowledged.clone(),
        );
        tokio::spawn(async move {
            for round in 0.. {
                for frame in 0..frames {
                    let seen = acknowledged.lock().unwrap()[frame];
                    let body = if round % 2 == 0 {
                        json!({ "mode": "f", "verdict": "correct", "roll_deg": round as f64 })
                    } else {
                        json!({ "mode": "f", "verdict": "reject", "reasons": ["blur"] })
                    };
                    let request = client
                        .put(format!("{base}/api/v1/jobs/{job}/labels/{frame}/top"))
                        .json(&body);
                    let request = if seen == 0 {
                        request.header("if-none-match", "*")
                    } else {
                        request.header("if-match", format!("\"v{seen}\""))
                    };
                    let Ok(response) = request.send().await else {
                        return;
                    };
                    if response.status() != 200 {
                        return;
                    }
                    let Ok(label) = response.json::<Value>().await else {
                        return;
                    };
                    acknowledged.lock().unwrap()[frame] = label["version"].as_i64().unwrap();
                }
            }
        })
    };
    // Let it run a while, then kill the server under it.
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while acknowledged.lock().unwrap().iter().sum::<i64>() < 60 {
        assert!(
            std::time::Instant::now() < deadline,
            "the reviewer got nowhere"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.kill_9();
    let _ = editor.await;
    let saved = acknowledged.lock().unwrap().clone();

    let server = start(dir.path(), url);
    let base = server.base.clone();
    let labels: Vec<Value> = read_json(&client, format!("{base}/api/v1/jobs/{job}/labels")).await;
    let mut versions_total = 0;
    for (frame, &acknowledged) in saved.iter().enumerate() {
        let current = labels
            .iter()
            .find(|l| l["frame"] == frame)
            .map_or(0, |l| l["version"].as_i64().unwrap());
        // One more than acknowledged is a save whose answer the kill cut off; fewer would be a loss.
        assert!(
            current == acknowledged || current == acknowledged + 1,
            "frame {frame}: {current} stored, {acknowledged} acknowledged"
        );
        let history: Vec<Value> = read_json(
            &client,
            format!("{base}/api/v1/jobs/{job}/labels/{frame}/top/history"),
        )
        .await;
        let versions: Vec<i64> = history
            .iter()
            .map(|l| l["version"].as_i64().unwrap())
            .collect();
        assert_eq!(versions, (1..=current).collect::<Vec<_>>(), "frame {frame}");
        versions_total += current;
    }
    let audit: Value = read_json(
        &client,
        format!("{base}/api/v1/projects/{project}/audit?limit=500"),
    )
    .await;
    let logged = audit["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["entity"] == "frame_label")
        .count() as i64;
    assert_eq!(logged, versions_total, "one audit entry per version");
    drop(server);
}
