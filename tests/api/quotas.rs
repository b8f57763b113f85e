//! Quotas and the render rate limit over HTTP: a project's and a person's stored bytes held to their quotas
//! (uploads, resumable uploads at creation and at their last byte), refusals storing nothing; and the virtual
//! view's per-person rate, answered 429 with `Retry-After` past its burst.

use crate::common::{assert_problem, spawn_app_with, test_bytes, Backend};

crate::on_both_backends! { storage_and_renders_are_held_to_their_limits }

async fn storage_and_renders_are_held_to_their_limits(backend: Backend) {
    let app = spawn_app_with(backend, |c| {
        c.project_quota_bytes = 10_000;
        c.user_quota_bytes = 15_000;
        c.render_requests_per_second = 1.0;
    })
    .await;
    let session = app.session().await;
    let first = app.upload_ok(&session, "a.bin", test_bytes(6_000, 1)).await;
    let over = app
        .upload(&session, "other", "b.bin", test_bytes(6_000, 2))
        .await;
    let problem = assert_problem(over, 413, "quota_exceeded").await;
    assert!(
        problem.detail.contains("project's quota is 10000 bytes"),
        "{problem:?}"
    );
    app.upload_ok(&session, "c.bin", test_bytes(4_000, 3)).await;
    assert_eq!(
        app.assets(&session, "").await.len(),
        2,
        "the refused file is not stored"
    );

    // A second project of the same person: the project has room, the person has 5 000 bytes left.
    let elsewhere = app.session().await;
    app.upload_ok(&elsewhere, "d.bin", test_bytes(5_000, 4))
        .await;
    let mine = app
        .upload(&elsewhere, "other", "e.bin", test_bytes(10, 5))
        .await;
    let problem = assert_problem(mine, 413, "quota_exceeded").await;
    assert!(
        problem.detail.starts_with("your quota is 15000 bytes"),
        "{problem:?}"
    );

    // A resumable upload is refused at its last byte like any file.
    let created = app
        .client
        .post(app.url(&format!("/api/v1/sessions/{elsewhere}/uploads")))
        .header("tus-resumable", "1.0.0")
        .header("upload-length", "100")
        .header("upload-metadata", "filename Zi5iaW4=,kind b3RoZXI=")
        .send()
        .await
        .unwrap();
    let location = created.headers()["location"].to_str().unwrap().to_owned();
    let last = app
        .client
        .patch(app.url(&location))
        .header("tus-resumable", "1.0.0")
        .header("upload-offset", "0")
        .header("content-type", "application/offset+octet-stream")
        .body(vec![0u8; 100])
        .send()
        .await
        .unwrap();
    assert_problem(last, 413, "quota_exceeded").await;

    // Renders: a burst of two, then one a second (asked of a job that is no registration: the limit comes first).
    let job: serde_json::Value = app
        .post_as(
            "/api/v1/jobs",
            serde_json::json!({ "session_id": session, "kind": "verify-assets", "inputs": [first.id] }),
            202,
        )
        .await;
    let job = job["id"].as_str().unwrap().to_owned();
    let path = format!("/api/v1/jobs/{job}/render.png?frame=0");
    let render = || app.get(&path);
    assert_eq!(render().await.status(), 409);
    assert_eq!(render().await.status(), 409);
    let limited = render().await;
    assert_eq!(limited.headers()["retry-after"], "1");
    assert_problem(limited, 429, "rate_limited").await;
    // Someone else is not held back by it.
    let other = app.client_as_admin("another.admin").await;
    let theirs = other.get(app.url(&path)).send().await.unwrap();
    assert_eq!(theirs.status(), 409, "a bucket of their own");
    app.stop().await;
}
