//! Problem documents for bad requests, the operations endpoints, and shutdown.

use std::time::Duration;

use crate::common::{assert_invalid, assert_problem, spawn_app, Backend};
use serde_json::json;

crate::on_both_backends! {
    bad_requests_get_problem_documents, operations_endpoints_answer,
    shutdown_is_not_held_up_by_open_event_streams
}

async fn bad_requests_get_problem_documents(backend: Backend) {
    let app = spawn_app(backend).await;
    let malformed = app
        .post_raw("/api/v1/projects", "application/json", "{\"name\": ")
        .await;
    assert_problem(malformed, 400, "malformed_json").await;

    let wrong_type = app
        .post_raw("/api/v1/projects", "text/plain", "{\"name\": \"x\"}")
        .await;
    assert_problem(wrong_type, 415, "unsupported_media_type").await;

    let typo = app
        .post_json("/api/v1/projects", json!({ "nmae": "x" }))
        .await;
    assert_problem(typo, 422, "invalid_field").await;

    let blank = app
        .post_json("/api/v1/projects", json!({ "name": "   " }))
        .await;
    assert_invalid(blank, "name").await;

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
    assert_invalid(not_an_id, "session_id").await;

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
    assert_invalid(bad_kind, "kind").await;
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
    assert!(
        app.assets(&session, "").await.is_empty(),
        "nothing half-stored"
    );
}

async fn operations_endpoints_answer(backend: Backend) {
    let app = spawn_app(backend).await;
    assert_eq!(app.get_json("/healthz").await["status"], "ok");
    // Found by fuzzing: the probes answered other methods with an empty 405.
    let posted = app.post_raw("/readyz", "application/json", "{}").await;
    assert_problem(posted, 405, "method_not_allowed").await;
    // Pages are read, never written.
    for path in ["/", "/index.html", "/no-such-page"] {
        let posted = app.post_raw(path, "application/json", "{}").await;
        assert_eq!(posted.headers()["allow"], "GET, HEAD");
        assert_problem(posted, 405, "method_not_allowed").await;
    }
    let page = app
        .client
        .head(app.url("/index.html"))
        .send()
        .await
        .unwrap();
    assert_eq!(page.status(), 200);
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
    assert!(metrics.contains("carina_decoded_assets_bytes"), "{metrics}");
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
    let on_disk = crate::static_digest::static_digest(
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

async fn shutdown_is_not_held_up_by_open_event_streams(backend: Backend) {
    let app = spawn_app(backend).await;
    let stream = app.get("/api/v1/events/jobs").await;
    assert_eq!(stream.status(), 200);
    tokio::time::timeout(Duration::from_secs(10), app.stop())
        .await
        .expect("the server stops while a client holds an event stream open");
    drop(stream);
}
