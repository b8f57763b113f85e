//! Several machines on one catalogue: two `carina serve` and two `carina worker` processes, each with a data
//! directory of its own (nothing shared on disk), on the same database and the same S3 bucket (moto, a real S3
//! server). A file stored through one server is read back through the other byte for byte; a worker killed with
//! SIGKILL mid-job leaves its job to the other, which finishes it once; a server killed mid-upload leaves
//! nothing half-stored, and a resumable upload it was receiving is finished through the other server.

mod common;

use std::time::Duration;

use common::processes::CarinaProcess;
use common::s3_server::S3Server;
use common::tus::{streamed_body, TusUpload};
use common::{read_json, submit_verify, test_bytes, Backend, TestDatabase};
use serde_json::Value;

on_both_backends!(servers_and_workers_share_the_catalogue_and_the_bucket);

/// Waits until `done` says the job is where the test wants it, at most `seconds`.
async fn job_until(
    client: &reqwest::Client,
    base: &str,
    id: &str,
    seconds: u64,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(seconds);
    loop {
        let job = read_json::<Value>(client, format!("{base}/api/v1/jobs/{id}")).await;
        if done(&job) {
            return job;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "gave up waiting: {job}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The process id of the worker that started `attempt` of the job, from its log ("attempt N started on
/// carina@<host>:<pid>:<instance>:worker-<n>").
async fn pid_of_attempt(client: &reqwest::Client, base: &str, id: &str, attempt: i64) -> u32 {
    let log = read_json::<Value>(client, format!("{base}/api/v1/jobs/{id}/log")).await;
    let line = log
        .as_array()
        .unwrap()
        .iter()
        .find(|l| {
            l["attempt"] == attempt
                && l["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("started on"))
        })
        .unwrap_or_else(|| panic!("no start of attempt {attempt}: {log}"));
    let owner = line["message"]
        .as_str()
        .unwrap()
        .rsplit(' ')
        .next()
        .unwrap();
    owner.split(':').nth(1).unwrap().parse().unwrap()
}

async fn servers_and_workers_share_the_catalogue_and_the_bucket(backend: Backend) {
    let Some(s3) = S3Server::start().await else {
        return;
    };
    let shared = tempfile::tempdir().unwrap();
    let db = TestDatabase::for_backend(backend).await;
    // On SQLite the "machines" share the database file; on PostgreSQL its server.
    let url = match &db {
        Some(db) => db.url.clone(),
        None => format!(
            "sqlite://{}?mode=rwc",
            shared.path().join("carina.db").display()
        ),
    };
    let machines: Vec<tempfile::TempDir> = (0..5).map(|_| tempfile::tempdir().unwrap()).collect();
    let client = common::cli_admin_client(machines[0].path(), Some(&url));
    let mut env = s3.carina_env();
    // The servers run no jobs of their own, so that the two workers are the only ones that can.
    let serve = |dir: &std::path::Path, env: &[(&str, String)]| {
        let mut env = env.to_vec();
        env.push(("CARINA_SERVE_JOBS", "false".into()));
        CarinaProcess::start("serve", dir, Some(&url), &env)
    };
    let a = serve(machines[0].path(), &env);
    let b = serve(machines[1].path(), &env);
    env.push(("CARINA_WORKERS", "1".into()));
    let mut workers = vec![
        CarinaProcess::start("worker", machines[2].path(), Some(&url), &env),
        CarinaProcess::start("worker", machines[3].path(), Some(&url), &env),
    ];
    let session = common::session_over_http(&client, &a.base).await;

    // Stored through one server, read through the other.
    let content = test_bytes(3 * 1024 * 1024, 21);
    let asset: Value = client
        .post(format!(
            "{}/api/v1/sessions/{session}/assets?kind=other&file_name=shared.bin",
            a.base
        ))
        .header("content-type", "application/octet-stream")
        .body(content.clone())
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let asset_id = asset["id"].as_str().unwrap().to_owned();
    let read = common::asset_bytes(&client, &b.base, &asset_id).await;
    assert!(
        read.as_ref() == content.as_slice(),
        "byte for byte through the other server"
    );
    let in_bucket = s3.objects("sha256/").await;
    assert!(
        in_bucket.iter().any(
            |(key, size)| key.ends_with(asset["sha256"].as_str().unwrap())
                && *size == content.len() as u64
        ),
        "the blob is in the bucket under its hash: {in_bucket:?}"
    );

    // A video is probed on its way in from a staged copy (ffprobe seeks in a file), and its frames are decoded on
    // another machine from a copy fetched once into that machine's scratch folder.
    let clip = common::lavfi_video(&[
        "-i",
        "testsrc2=size=320x240:rate=25",
        "-frames:v",
        "10",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
    ]);
    let video: Value = client
        .post(format!(
            "{}/api/v1/sessions/{session}/assets?kind=video&file_name=clip.mp4",
            b.base
        ))
        .header("content-type", "application/octet-stream")
        .body(clip)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(video["metadata"]["format"]["frames"], 10, "{video}");
    let frame = client
        .get(format!(
            "{}/api/v1/assets/{}/frames/3",
            a.base,
            video["id"].as_str().unwrap()
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(frame.status(), 200);
    let png = frame.bytes().await.unwrap();
    assert!(
        png.starts_with(b"\x89PNG") || png.starts_with(&[0xff, 0xd8]),
        "an image"
    );
    // The machine's scratch folder holds a folder per live process, each with its own copies.
    let copies: Vec<_> = common::files_under(&machines[0].path().join("scratch"))
        .into_iter()
        .filter(|f| f.parent().and_then(|p| p.file_name()) == Some("blobs".as_ref()))
        .collect();
    assert_eq!(
        copies.len(),
        1,
        "one copy of the video on the machine that decoded it: {copies:?}"
    );

    // A worker killed mid-job: the other takes the job over once its lease runs out, and finishes it once.
    let job = submit_verify(&client, &b.base, &session, &asset).await;
    let job_id = job["id"].as_str().unwrap().to_owned();
    job_until(&client, &a.base, &job_id, 30, |j| {
        j["state"] == "running" && j["progress"].as_f64().unwrap_or(0.0) > 0.1
    })
    .await;
    let first = pid_of_attempt(&client, &a.base, &job_id, 1).await;
    let index = workers
        .iter()
        .position(|w| w.pid() == first)
        .unwrap_or_else(|| panic!("attempt 1 ran on neither worker (pid {first})"));
    let survivor = workers.remove(1 - index);
    workers.remove(0).kill_9();
    let done = job_until(&client, &b.base, &job_id, 60, |j| {
        j["state"] != "running" && j["state"] != "queued"
    })
    .await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempt"], 2, "{done}");
    assert_eq!(done["result"]["all_intact"], true, "{done}");
    assert_eq!(
        pid_of_attempt(&client, &b.base, &job_id, 2).await,
        survivor.pid(),
        "the surviving worker finished it"
    );
    let reports = read_json::<Value>(
        &client,
        format!("{}/api/v1/sessions/{session}/assets?kind=report", a.base),
    )
    .await;
    assert_eq!(
        reports["items"].as_array().unwrap().len(),
        1,
        "one result: {reports}"
    );

    // A resumable upload whose server dies mid-request goes on through the other server.
    let file: Vec<u8> = (0..8u64)
        .flat_map(|i| test_bytes(1024 * 1024, 300 + i))
        .collect();
    let tus = TusUpload::create(
        &client,
        &a.base,
        &session,
        file.len(),
        "filename cmVzdW1lZC5iaW4=,kind b3RoZXI=",
    )
    .await;
    let acknowledged = 2 * 1024 * 1024;
    let first_part = tus
        .patch(&a.base, 0, file[..acknowledged].to_vec().into())
        .await
        .unwrap();
    assert_eq!(first_part.status(), 204);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let pending = tokio::spawn(tus.patch(&a.base, acknowledged, streamed_body(rx)));
    for mib in 2..5 {
        tx.send(Ok(file[mib * 1024 * 1024..(mib + 1) * 1024 * 1024].to_vec()))
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;

    // Meanwhile a plain upload streams into the same server, which dies with both requests open.
    let (plain_tx, plain_rx) = tokio::sync::mpsc::channel(4);
    let plain = tokio::spawn(
        client
            .post(format!(
                "{}/api/v1/sessions/{session}/assets?kind=other&file_name=half.bin",
                a.base
            ))
            .header("content-type", "application/octet-stream")
            .body(streamed_body(plain_rx))
            .send(),
    );
    for i in 0..12 {
        plain_tx
            .send(Ok(test_bytes(1024 * 1024, 400 + i)))
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    a.kill_9();
    drop(tx);
    drop(plain_tx);
    let _ = pending.await;
    let _ = plain.await;

    let at = tus.offset(&b.base).await;
    assert!(
        (acknowledged..=5 * 1024 * 1024).contains(&at),
        "offset after the crash: {at}"
    );
    let last = tus
        .patch(&b.base, at, file[at..].to_vec().into())
        .await
        .unwrap();
    assert_eq!(last.status(), 204, "{:?}", last.text().await);
    let resumed_id = last.headers()["carina-asset-id"]
        .to_str()
        .unwrap()
        .to_owned();
    let resumed = common::asset_bytes(&client, &b.base, &resumed_id).await;
    assert!(
        resumed.as_ref() == file.as_slice(),
        "the resumed file byte for byte"
    );

    // Nothing half-stored: the session holds the two files, the video and the report, each blob in the bucket is one of
    // theirs, and no part of the finished resumable upload is left.
    let assets = read_json::<Value>(
        &client,
        format!("{}/api/v1/sessions/{session}/assets", b.base),
    )
    .await;
    let mut names: Vec<&str> = assets["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["file_name"].as_str().unwrap())
        .collect();
    names.sort();
    assert_eq!(names.len(), 4, "{assets}");
    assert!(
        names.contains(&"shared.bin") && names.contains(&"resumed.bin"),
        "{names:?}"
    );
    let hashes: Vec<&str> = assets["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["sha256"].as_str().unwrap())
        .collect();
    for (key, _) in s3.objects("sha256/").await {
        assert!(
            hashes.iter().any(|h| key.ends_with(h)),
            "a blob no asset refers to: {key}"
        );
    }
    let parts = s3.objects("uploads/").await;
    assert!(parts.is_empty(), "parts left: {parts:?}");
    // The upload cut off mid-stream was a multipart upload S3 never completed: not an object at all.
    let staged = s3.objects("staging/").await;
    assert!(staged.is_empty(), "staged objects left: {staged:?}");
    drop(survivor);
    drop(b);
}
