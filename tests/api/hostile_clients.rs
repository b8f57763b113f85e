//! What a black-box probe of the running server tried, as an attacker's page and as a clumsy client would:
//! each reproduction, and what carina now answers.

use std::time::Duration;

use crate::common::{
    assert_invalid, assert_problem, read_as, spawn_app, spawn_app_with, test_bytes, Backend,
    PLUS_BUFFER_LOG, SMALL_CT,
};
use carina::api::bodies::{Asset, Job};
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

crate::on_both_backends! {
    other_sites_pages_cannot_write, rebound_host_names_are_not_answered,
    a_jobs_inputs_are_never_forgotten, what_carina_measured_is_read_only,
    oversize_uploads_are_refused_before_the_body, slow_clients_are_cut_off,
    non_finite_numbers_are_refused_by_name, answers_carry_security_headers,
    names_show_as_they_are, error_documents_name_what_is_wrong, two_editors_do_not_lose_an_edit
}

fn port_of(app: &crate::common::TestApp) -> u16 {
    url::Url::parse(&app.base).unwrap().port().unwrap()
}

async fn upload_from(
    app: &crate::common::TestApp,
    session: &str,
    headers: &[(&str, &str)],
) -> reqwest::Response {
    let mut request = app
        .client
        .post(app.url(&format!(
            "/api/v1/sessions/{session}/assets?kind=other&file_name=x.bin"
        )))
        .body(vec![1u8, 2, 3]);
    for (name, value) in headers {
        request = request.header(*name, *value);
    }
    request.send().await.unwrap()
}

async fn other_sites_pages_cannot_write(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let own = format!("http://127.0.0.1:{}", port_of(&app));

    // A form or a no-cors fetch from another site: refused, whatever it sends.
    let foreign = upload_from(
        &app,
        &session,
        &[
            ("origin", "http://evil.example"),
            ("content-type", "application/octet-stream"),
        ],
    )
    .await;
    let problem = assert_problem(foreign, 403, "cross_origin_request").await;
    assert_eq!(problem.field.as_deref(), Some("origin"));
    let opaque = upload_from(
        &app,
        &session,
        &[
            ("origin", "null"),
            ("content-type", "application/octet-stream"),
        ],
    )
    .await;
    assert_problem(opaque, 403, "cross_origin_request").await;
    let fetch_metadata = upload_from(
        &app,
        &session,
        &[
            ("sec-fetch-site", "cross-site"),
            ("content-type", "application/octet-stream"),
        ],
    )
    .await;
    assert_problem(fetch_metadata, 403, "cross_origin_request").await;
    // The types a page may post anywhere without asking are not taken for uploads, even from carina's own page.
    for content_type in [
        "text/plain",
        "text/plain; charset=utf-8",
        "application/x-www-form-urlencoded",
    ] {
        let simple = upload_from(
            &app,
            &session,
            &[("origin", &own), ("content-type", content_type)],
        )
        .await;
        let problem = assert_problem(simple, 415, "unsupported_media_type").await;
        assert_eq!(problem.field.as_deref(), Some("content-type"));
    }
    let undeclared = upload_from(&app, &session, &[]).await;
    assert_problem(undeclared, 415, "unsupported_media_type").await;
    assert!(app.assets(&session, "").await.is_empty(), "nothing stored");

    // carina's own page, and a script with no page at all, may.
    let page = upload_from(
        &app,
        &session,
        &[
            ("origin", &own),
            ("sec-fetch-site", "same-origin"),
            ("content-type", "application/octet-stream"),
        ],
    )
    .await;
    assert_eq!(page.status(), 201);
    let script = upload_from(&app, &session, &[("content-type", "text/csv")]).await;
    assert_eq!(script.status(), 201);

    // A cancellation posted by another site's form is refused; reads are not affected.
    let a = app
        .upload_ok(&session, "a.bin", test_bytes(64 * 1024, 1))
        .await;
    let job: Job = app
        .post_as(
            "/api/v1/jobs",
            json!({ "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS,
                    "inputs": [a.id.to_string()], "parameters": { "max_bytes_per_second": 1024 } }),
            202,
        )
        .await;
    let form = app
        .client
        .post(app.url(&format!("/api/v1/jobs/{}/cancel", job.id)))
        .header("origin", "http://evil.example")
        .header("content-type", "application/x-www-form-urlencoded")
        .body("")
        .send()
        .await
        .unwrap();
    assert_problem(form, 403, "cross_origin_request").await;
    let record = app.get_json(&format!("/api/v1/jobs/{}", job.id)).await;
    assert_ne!(record["state"], "cancelled", "{record}");
    let read = app
        .client
        .get(app.url("/api/v1/projects"))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(read.status(), 200);
    assert_eq!(app.cancel(&job.id.to_string()).await.status(), 202);
}

async fn rebound_host_names_are_not_answered(backend: Backend) {
    let app = spawn_app(backend).await;
    let port = port_of(&app);
    let with_host = |host: String| {
        app.client
            .get(app.url("/api/v1/projects"))
            .header("host", host)
            .send()
    };
    let rebound = with_host(format!("evil.example:{port}")).await.unwrap();
    let problem = assert_problem(rebound, 421, "host_not_allowed").await;
    assert!(!problem.detail.contains("evil"), "the name is not echoed");
    for allowed in [
        format!("localhost:{port}"),
        format!("LOCALHOST.:{port}"),
        format!("127.0.0.1:{port}"),
        format!("[::1]:{port}"),
    ] {
        assert_eq!(
            with_host(allowed.clone()).await.unwrap().status(),
            200,
            "{allowed}"
        );
    }
    // Pages too, not only the API.
    let page = app
        .client
        .get(app.url("/"))
        .header("host", "evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(page.status(), 421);
    // The probes a container platform calls by address still answer.
    let probe = app
        .client
        .get(app.url("/healthz"))
        .header("host", "10.1.2.3:8080")
        .send()
        .await
        .unwrap();
    assert_eq!(probe.status(), 200);

    let lab = spawn_app_with(backend, |c| {
        c.allowed_hosts = vec!["carina.lab.example".into()];
        c.allowed_origins = vec!["https://carina.lab.example".into()];
    })
    .await;
    let named = lab
        .client
        .get(lab.url("/api/v1/projects"))
        .header("host", "carina.lab.example")
        .send()
        .await
        .unwrap();
    assert_eq!(named.status(), 200);
    let loopback = lab
        .client
        .get(lab.url("/api/v1/projects"))
        .send()
        .await
        .unwrap();
    assert_eq!(loopback.status(), 421, "only the listed names");
    let proxied = lab
        .client
        .post(lab.url("/api/v1/projects"))
        .header("host", "carina.lab.example")
        .header("origin", "https://carina.lab.example")
        .json(&json!({ "name": "Behind the proxy" }))
        .send()
        .await
        .unwrap();
    assert_eq!(proxied.status(), 201);
}

async fn a_jobs_inputs_are_never_forgotten(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let input = app
        .upload_ok(&session, "input.bin", test_bytes(64 * 1024, 3))
        .await;
    let id = input.id.to_string();
    let job: Job = app
        .post_as(
            "/api/v1/jobs",
            json!({ "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS,
                    "inputs": [id], "parameters": { "max_bytes_per_second": 32 * 1024 } }),
            202,
        )
        .await;
    let job_id = job.id.to_string();
    app.wait_job(&job_id, Duration::from_secs(20), |j| {
        j["state"] == "running"
    })
    .await;
    let refused = app.delete(&format!("/api/v1/assets/{id}")).await;
    let problem = assert_problem(refused, 409, "in_use").await;
    assert!(problem.detail.contains(&job_id), "{problem:?}");
    let done = app
        .wait_job(&job_id, Duration::from_secs(30), |j| {
            j["state"] == "succeeded"
        })
        .await;
    assert_eq!(done["input_asset_ids"], json!([id]));

    let deleted = app
        .client_as_admin("curator-1")
        .await
        .delete(app.url(&format!("/api/v1/assets/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(deleted.status(), 204);
    let record = app.get_json(&format!("/api/v1/jobs/{job_id}")).await;
    assert_eq!(
        record["input_asset_ids"],
        json!([id]),
        "the job still names it"
    );
    let gone = app.get(&format!("/api/v1/assets/{id}")).await;
    let problem = assert_problem(gone, 410, "deleted").await;
    assert!(problem.detail.contains("curator-1"), "{problem:?}");
    let content = app.get(&format!("/api/v1/assets/{id}/content")).await;
    assert_problem(content, 410, "deleted").await;
    assert!(
        app.assets(&session, "?kind=other").await.is_empty(),
        "a deleted input is not listed"
    );
    let again = app.delete(&format!("/api/v1/assets/{id}")).await;
    assert_problem(again, 410, "deleted").await;
    let reuse = app
        .post_json(
            "/api/v1/jobs",
            json!({ "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS, "inputs": [id] }),
        )
        .await;
    assert_problem(reuse, 410, "deleted").await;

    // An asset no job used goes entirely.
    let unused = app
        .upload_ok(&session, "unused.bin", test_bytes(100, 4))
        .await;
    let path = format!("/api/v1/assets/{}", unused.id);
    assert_eq!(app.delete(&path).await.status(), 204);
    assert_problem(app.get(&path).await, 404, "not_found").await;
}

async fn what_carina_measured_is_read_only(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let log = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    let format = log.metadata["format"].clone();
    assert!(format.is_object(), "the reader's summary: {}", log.metadata);
    let path = format!("/api/v1/assets/{}", log.id);
    let patch = |metadata: Value| {
        app.client
            .patch(app.url(&path))
            .json(&json!({ "metadata": metadata }))
            .send()
    };
    let overwrite = patch(json!({ "format": { "kind": "made up" }, "note": "x" }))
        .await
        .unwrap();
    assert_invalid(overwrite, "metadata.format").await;
    let renamed = patch(json!({ "client_file_name": "other.mha" }))
        .await
        .unwrap();
    assert_invalid(renamed, "metadata.client_file_name").await;
    let kept: Asset = read_as(
        patch(json!({ "note": "phantom run 2" })).await.unwrap(),
        200,
    )
    .await;
    assert_eq!(
        kept.metadata["format"], format,
        "an update keeps the summary"
    );
    assert_eq!(kept.metadata["note"], "phantom run 2");
    let same: Asset = read_as(
        patch(json!({ "format": format, "note": "again" }))
            .await
            .unwrap(),
        200,
    )
    .await;
    assert_eq!(
        same.metadata["note"], "again",
        "sending the summary back unchanged is fine"
    );
}

/// Sends `head` on a raw connection and reads what comes back within `wait`.
async fn raw_exchange(app: &crate::common::TestApp, head: &str, wait: Duration) -> String {
    let mut socket = tokio::net::TcpStream::connect(("127.0.0.1", port_of(app)))
        .await
        .unwrap();
    socket.write_all(head.as_bytes()).await.unwrap();
    let mut answer = vec![0u8; 4096];
    let n = tokio::time::timeout(wait, socket.read(&mut answer))
        .await
        .map(|r| r.unwrap_or(0))
        .unwrap_or(0);
    String::from_utf8_lossy(&answer[..n]).into_owned()
}

async fn oversize_uploads_are_refused_before_the_body(backend: Backend) {
    let app = spawn_app_with(backend, |c| c.max_upload_bytes = 1024 * 1024).await;
    let session = app.session().await;
    let port = port_of(&app);
    let token = &app.token;
    // 70 GiB declared, a client waiting for the go-ahead: the answer is the refusal, not `100 Continue`.
    let answer = raw_exchange(
        &app,
        &format!(
            "POST /api/v1/sessions/{session}/assets?kind=video&file_name=big.mp4 HTTP/1.1\r\n\
             Host: 127.0.0.1:{port}\r\nContent-Type: application/octet-stream\r\n\
             Authorization: Bearer {token}\r\nContent-Length: 75161927680\r\nExpect: 100-continue\r\n\r\n"
        ),
        Duration::from_secs(5),
    )
    .await;
    assert!(answer.starts_with("HTTP/1.1 413"), "{answer:?}");
    assert!(!answer.contains("100 Continue"), "{answer:?}");
    assert!(
        answer.contains("content-length"),
        "the field is named: {answer:?}"
    );
    // Without the go-ahead asked for, still refused from the length before a byte is read.
    let answer = raw_exchange(
        &app,
        &format!(
            "POST /api/v1/sessions/{session}/assets?kind=video&file_name=big.mp4 HTTP/1.1\r\n\
             Host: 127.0.0.1:{port}\r\nContent-Type: application/octet-stream\r\n\
             Authorization: Bearer {token}\r\nContent-Length: 2000000\r\n\r\n"
        ),
        Duration::from_secs(5),
    )
    .await;
    assert!(answer.starts_with("HTTP/1.1 413"), "{answer:?}");
    let staged = crate::common::files_under(&app.data_dir.path().join("blobs"))
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("staging") && p.is_file())
        .count();
    assert_eq!(staged, 0, "nothing staged");
    assert!(app.assets(&session, "").await.is_empty());
}

async fn slow_clients_are_cut_off(backend: Backend) {
    let app = spawn_app_with(backend, |c| {
        c.header_read_timeout_seconds = 1.0;
        c.body_idle_timeout_seconds = 1.0;
        c.max_connections = 3;
    })
    .await;
    let port = port_of(&app);
    // Headers a line every 400 ms never finish inside the second they have.
    let mut slow = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    let started = std::time::Instant::now();
    slow.write_all(b"GET /api/v1/projects HTTP/1.1\r\n")
        .await
        .unwrap();
    let mut closed = false;
    for i in 0..20 {
        tokio::time::sleep(Duration::from_millis(400)).await;
        if slow
            .write_all(format!("X-Slow-{i}: 1\r\n").as_bytes())
            .await
            .is_err()
        {
            closed = true;
            break;
        }
        let mut buf = [0u8; 512];
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(1), slow.read(&mut buf)).await
        {
            if n == 0 || buf.starts_with(b"HTTP/1.1 408") {
                closed = true;
                break;
            }
        }
    }
    assert!(closed, "a trickle of headers is cut off");
    assert!(
        started.elapsed() < Duration::from_secs(4),
        "{:?}",
        started.elapsed()
    );

    // Three idle connections fill the limit; they are closed once idle for the timeout, and a real client
    // is then served.
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(
            tokio::net::TcpStream::connect(("127.0.0.1", port))
                .await
                .unwrap(),
        );
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let started = std::time::Instant::now();
    let served = app
        .client
        .get(app.url("/api/v1/projects"))
        .send()
        .await
        .unwrap();
    assert_eq!(served.status(), 200);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
    for mut socket in idle {
        let mut buf = [0u8; 16];
        let n = tokio::time::timeout(Duration::from_secs(3), socket.read(&mut buf))
            .await
            .expect("an idle connection is closed")
            .unwrap_or(0);
        assert_eq!(n, 0);
    }

    // A body that stops arriving: the upload is dropped and nothing is stored.
    let session = app.session().await;
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Vec<u8>, std::io::Error>>(2);
    tx.send(Ok(vec![7u8; 1000])).await.unwrap();
    let stalled = app
        .client
        .post(app.url(&format!(
            "/api/v1/sessions/{session}/assets?kind=other&file_name=s.bin"
        )))
        .header("content-type", "application/octet-stream")
        .body(reqwest::Body::wrap_stream(futures::stream::unfold(
            rx,
            |mut rx| async move { rx.recv().await.map(|item| (item, rx)) },
        )))
        .send();
    let response = tokio::time::timeout(Duration::from_secs(10), stalled)
        .await
        .expect("a stalled upload is answered or cut off");
    if let Ok(response) = response {
        assert_problem(response, 400, "upload_interrupted").await;
    }
    drop(tx);
    assert!(
        app.assets(&session, "").await.is_empty(),
        "nothing half-stored"
    );
}

async fn non_finite_numbers_are_refused_by_name(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    let ct = app.upload_shared(&session, "ct_volume", SMALL_CT).await;
    for (query, field) in [
        ("world=nan,nan,nan", "world"),
        ("world=inf,0,0", "world"),
        ("center=nan&width=400", "center"),
        ("center=40&width=inf", "width"),
        ("center=40&width=-1", "width"),
    ] {
        let slice = app
            .get(&format!("/api/v1/assets/{}/slice.png?{query}", ct.id))
            .await;
        assert_invalid(slice, field).await;
    }
    let log = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    for (query, field) in [
        ("at=1&clock_offset=nan", "clock_offset"),
        ("at=1&max_gap=nan", "max_gap"),
        ("at=1&max_gap=inf", "max_gap"),
        ("at=nan", "at"),
        ("frames=2&fps=inf", "at"),
    ] {
        let samples = app
            .get(&format!("/api/v1/assets/{}/samples?{query}", log.id))
            .await;
        assert_invalid(samples, field).await;
    }
}

async fn answers_carry_security_headers(backend: Backend) {
    let app = spawn_app(backend).await;
    let page = app.get("/").await;
    let headers = page.headers();
    assert_eq!(headers["x-content-type-options"], "nosniff");
    assert_eq!(headers["x-frame-options"], "DENY");
    let policy = headers["content-security-policy"].to_str().unwrap();
    assert!(policy.contains("frame-ancestors 'none'"), "{policy}");
    assert!(policy.contains("script-src 'self'"), "{policy}");
    assert!(!policy.contains("unsafe-inline"), "{policy}");
    let problem = app.get("/api/v1/nothing-here").await;
    assert_eq!(problem.headers()["x-content-type-options"], "nosniff");

    // A file uploaded as a web page downloads as bytes, as an attachment, in a sandbox.
    let session = app.session().await;
    let html: Asset = read_as(
        app.post_raw(
            &format!("/api/v1/sessions/{session}/assets?kind=other&file_name=notes.html"),
            "text/html",
            "<script>alert(1)</script>",
        )
        .await,
        201,
    )
    .await;
    let download = app
        .get(&format!("/api/v1/assets/{}/content", html.id))
        .await;
    let headers = download.headers();
    assert_eq!(headers["content-type"], "application/octet-stream");
    assert_eq!(headers["x-content-type-options"], "nosniff");
    assert!(headers["content-disposition"]
        .to_str()
        .unwrap()
        .starts_with("attachment"));
    assert!(headers["content-security-policy"]
        .to_str()
        .unwrap()
        .contains("sandbox"));
}

async fn names_show_as_they_are(backend: Backend) {
    let app = spawn_app(backend).await;
    let session = app.session().await;
    // "exe.txt" on screen, an .exe in fact.
    let spoofed = app
        .upload(&session, "other", "report\u{202E}txt.exe", vec![1, 2, 3])
        .await;
    assert_invalid(spoofed, "file_name").await;
    // A quoted name keeps its quotes and what follows them.
    let quoted: Asset = read_as(
        app.client
            .post(app.url(&format!("/api/v1/sessions/{session}/assets?kind=other")))
            .header("content-type", "application/octet-stream")
            .header(
                "content-disposition",
                r#"attachment; filename="run \"2\"; left.csv""#,
            )
            .body(vec![4u8])
            .send()
            .await
            .unwrap(),
        201,
    )
    .await;
    assert_eq!(quoted.file_name.as_str(), r#"run "2"; left.csv"#);
    // One name however it was typed.
    let composed = app
        .post_json("/api/v1/projects", json!({ "name": "Caf\u{e9} study" }))
        .await;
    assert_eq!(composed.status(), 201);
    let decomposed = app
        .post_json("/api/v1/projects", json!({ "name": "Cafe\u{301} study" }))
        .await;
    assert_problem(decomposed, 409, "conflict").await;
    let bidi = app
        .post_json("/api/v1/projects", json!({ "name": "Study \u{2067}A" }))
        .await;
    assert_invalid(bidi, "name").await;
    // A long bad id is not echoed in full.
    let long = app
        .get(&format!("/api/v1/assets/{}", "x".repeat(5000)))
        .await;
    let problem = assert_problem(long, 422, "invalid_field").await;
    assert!(problem.detail.len() < 300, "{}", problem.detail.len());
}

async fn error_documents_name_what_is_wrong(backend: Backend) {
    let app = spawn_app(backend).await;
    let post = |body: &'static str| app.post_raw("/api/v1/projects", "application/json", body);
    assert_invalid(post(r#"{"name": 5}"#).await, "name").await;
    assert_invalid(post("{}").await, "name").await;
    assert_invalid(post(r#"{"nmae": "x"}"#).await, "nmae").await;
    assert_problem(
        post(r#"{"name": "x"} trailing"#).await,
        400,
        "malformed_json",
    )
    .await;
    let session = app.session().await;
    let asset = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    let nested = app
        .client
        .patch(app.url(&format!("/api/v1/assets/{}", asset.id)))
        .json(&json!({ "metadata": 5 }))
        .send()
        .await
        .unwrap();
    assert_invalid(nested, "metadata").await;

    // Every wrong limit is the same answer, naming the parameter.
    for limit in ["-1", "0", "501", "many"] {
        let page = app.get(&format!("/api/v1/projects?limit={limit}")).await;
        assert_invalid(page, "limit").await;
    }
    // A cursor carina did not give is refused, not answered with an empty page.
    for cursor in ["garbage", "01938A6E-0000-7000-8000-000000000000"] {
        let page = app.get(&format!("/api/v1/projects?cursor={cursor}")).await;
        assert_invalid(page, "cursor").await;
    }
    for name in ["a", "b", "c"] {
        app.post_json("/api/v1/projects", json!({ "name": name }))
            .await;
    }
    let first = app.get_json("/api/v1/projects?limit=2").await;
    let cursor = first["next_cursor"].as_str().unwrap().to_owned();
    let second = app
        .get_json(&format!("/api/v1/projects?limit=2&cursor={cursor}"))
        .await;
    let all = app.get_json("/api/v1/projects?limit=500").await;
    let ids = |page: &Value| -> Vec<String> {
        page["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["id"].as_str().unwrap().to_owned())
            .collect()
    };
    assert_eq!(
        [ids(&first), ids(&second)].concat(),
        ids(&all)[..4].to_vec(),
        "a real cursor still pages"
    );

    // A long bad id is quoted short.
    let long = "x".repeat(5000);
    let problem = assert_problem(
        app.get(&format!("/api/v1/projects/{long}")).await,
        422,
        "invalid_field",
    )
    .await;
    assert!(problem.detail.len() < 200, "{}", problem.detail);

    // A broken video is named by its file name, never by where carina staged it.
    let video = app
        .upload(&session, "video", "scope.mp4", test_bytes(4096, 3))
        .await;
    let problem = assert_problem(video, 422, "unreadable_file").await;
    let root = app.data_dir.path().to_string_lossy().into_owned();
    assert!(
        problem.detail.contains("scope.mp4")
            && !problem.detail.contains(&root)
            && !problem.detail.contains("staging"),
        "{}",
        problem.detail
    );
}

async fn two_editors_do_not_lose_an_edit(backend: Backend) {
    let app = spawn_app(backend).await;
    let created = app
        .post_json("/api/v1/projects", json!({ "name": "Versions" }))
        .await;
    assert_eq!(created.status().as_u16(), 201);
    assert_eq!(created.headers()["etag"], "\"v1\"");
    let project: Value = created.json().await.unwrap();
    let path = format!("/api/v1/projects/{}", project["id"].as_str().unwrap());
    let read = app.get(&path).await;
    let tag = read.headers()["etag"].to_str().unwrap().to_owned();
    assert_eq!(tag, "\"v1\"");
    let edit = |description: &'static str, tag: Option<&str>| {
        let mut request = app
            .client
            .patch(app.url(&path))
            .json(&json!({ "description": description }));
        if let Some(tag) = tag {
            request = request.header("if-match", tag);
        }
        request.send()
    };
    // Both read version 1; the first edit lands, the second is refused with the version it would overwrite.
    let first = edit("first", Some(&tag)).await.unwrap();
    assert_eq!(first.headers()["etag"], "\"v2\"");
    let second = edit("second", Some(&tag)).await.unwrap();
    assert_eq!(
        second.headers()["etag"],
        "\"v2\"",
        "412 names the current version"
    );
    let problem = assert_problem(second, 412, "precondition_failed").await;
    assert_eq!(problem.field.as_deref(), Some("if-match"));
    let now: Value = app.get_json(&path).await;
    assert_eq!(now["description"], "first", "the first edit is kept");
    assert_eq!(now["version"], 2);
    // Redone against the current version it lands; `*` and no If-Match apply to any version.
    let redone = edit("second", Some("\"v2\"")).await.unwrap();
    assert_eq!(redone.status().as_u16(), 200);
    assert_eq!(
        edit("third", Some("*")).await.unwrap().headers()["etag"],
        "\"v4\""
    );
    assert_eq!(
        edit("fourth", None).await.unwrap().headers()["etag"],
        "\"v5\""
    );
    assert_invalid(edit("x", Some("v5")).await.unwrap(), "if-match").await;

    // A delete against an old version is refused too, and the record stays.
    let stale = app
        .client
        .delete(app.url(&path))
        .header("if-match", "\"v4\"")
        .send()
        .await
        .unwrap();
    assert_problem(stale, 412, "precondition_failed").await;
    assert_eq!(app.get(&path).await.status().as_u16(), 200);

    // Subjects, sessions and assets carry versions the same way, lists included.
    let session = app.session().await;
    let asset = app
        .upload_shared(&session, "tracking_log", PLUS_BUFFER_LOG)
        .await;
    assert_eq!(asset.version, 1);
    let asset_path = format!("/api/v1/assets/{}", asset.id);
    let patch = |tag: &'static str| {
        app.client
            .patch(app.url(&asset_path))
            .header("if-match", tag)
            .json(&json!({ "metadata": { "note": tag } }))
            .send()
    };
    assert_eq!(patch("\"v1\"").await.unwrap().status().as_u16(), 200);
    assert_problem(patch("\"v1\"").await.unwrap(), 412, "precondition_failed").await;
    let listed = app.assets(&session, "").await;
    assert_eq!(listed[0].version, 2);
    let session_path = format!("/api/v1/sessions/{session}");
    let session_read = app.get(&session_path).await;
    assert_eq!(session_read.headers()["etag"], "\"v1\"");
    let gone = app
        .client
        .delete(app.url(&asset_path))
        .header("if-match", "\"v1\"")
        .send()
        .await
        .unwrap();
    assert_problem(gone, 412, "precondition_failed").await;
    let deleted = app
        .client
        .delete(app.url(&asset_path))
        .header("if-match", "\"v2\"")
        .send()
        .await
        .unwrap();
    assert_eq!(deleted.status().as_u16(), 204);
}
