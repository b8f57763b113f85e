//! Drives carina's whole HTTP surface with one fuzzed request at a time: a credential (none, an
//! administrator's token, a viewer's read-only one, or a made-up one), a method, a route of the API with ids
//! that exist or do not, a query string, headers (content types, dispositions, ranges, preconditions, host and
//! origin) and a body (JSON-shaped or raw bytes). Every parser of what a client sends sits on that path: query
//! strings, JSON bodies, path ids, `Content-Disposition` (carina's multipart-style file names), `Range`,
//! `If-Match`, `Host`, `Origin` and `Authorization`.
//!
//! What must hold for every input: no 500 (a panic is caught and answered 500, so it counts too), and every
//! refusal is a problem document whose `code` is one carina documents.

use std::sync::OnceLock;

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use libfuzzer_sys::arbitrary::{self, Arbitrary};
use tower::ServiceExt;

/// The records a request may name by a real id, and the credentials it may bring, made once.
struct Known {
    router: axum::Router,
    /// An administrator's write token and a viewer's read-only one (the viewer of the known project).
    admin: String,
    viewer: String,
    viewer_id: String,
    runtime: tokio::runtime::Runtime,
    project: String,
    subject: String,
    session: String,
    asset: String,
    job: String,
    _data: tempfile::TempDir,
}

fn known() -> &'static Known {
    static KNOWN: OnceLock<Known> = OnceLock::new();
    KNOWN.get_or_init(|| {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let data = tempfile::tempdir().unwrap();
        let mut config = carina::config::Config::default();
        config.data_dir = data.path().to_path_buf();
        config.database_url = String::new();
        config.bind = "127.0.0.1:0".parse().unwrap();
        config.workers = 1;
        config.fsync = false;
        let (router, state) = runtime.block_on(async {
            let app = carina::app::Application::build(config, carina::app::Role::Server)
                .await
                .unwrap();
            (carina::api::router(app.state().clone()), app.state().clone())
        });
        let token = |name: &str, admin: bool, write: bool| {
            runtime.block_on(async {
                let by = carina::domain::UserName::parse("fuzz").unwrap();
                let user = state
                    .accounts
                    .create_user(carina::store::accounts::NewUser {
                        name: carina::domain::UserName::parse(name).unwrap(),
                        password_hash: "!".into(),
                        is_admin: admin,
                        created_by: by,
                    })
                    .await
                    .unwrap();
                let far = chrono::Utc::now().timestamp_millis() + 86_400_000 * 365;
                let (secret, _) = carina::services::accounts::issue_token(
                    state.accounts.as_ref(),
                    name,
                    "fuzz",
                    write,
                    None,
                    far,
                )
                .await
                .unwrap();
                (secret, user.id.to_string())
            })
        };
        let (admin, _) = token("fuzz-admin", true, true);
        let (viewer, viewer_id) = token("fuzz-viewer", false, false);
        let call = |method: Method, path: String, content_type: &str, body: Vec<u8>| {
            let request = Request::builder()
                .method(method)
                .uri(path)
                .header("host", "localhost")
                .header("authorization", format!("Bearer {admin}"))
                .header("content-type", content_type)
                .body(Body::from(body))
                .unwrap();
            let response = runtime.block_on(router.clone().oneshot(request)).unwrap();
            let bytes = runtime
                .block_on(axum::body::to_bytes(response.into_body(), usize::MAX))
                .unwrap();
            let value: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            value["id"].as_str().unwrap().to_owned()
        };
        let json = |v: serde_json::Value| v.to_string().into_bytes();
        let project = call(
            Method::POST,
            "/api/v1/projects".into(),
            "application/json",
            json(serde_json::json!({ "name": "fuzz" })),
        );
        let subject = call(
            Method::POST,
            format!("/api/v1/projects/{project}/subjects"),
            "application/json",
            json(serde_json::json!({ "label": "F-01" })),
        );
        let session = call(
            Method::POST,
            format!("/api/v1/subjects/{subject}/sessions"),
            "application/json",
            json(serde_json::json!({ "label": "one" })),
        );
        let asset = call(
            Method::POST,
            format!("/api/v1/sessions/{session}/assets?kind=other&file_name=a.bin"),
            "application/octet-stream",
            vec![7; 1000],
        );
        let job = call(
            Method::POST,
            "/api/v1/jobs".into(),
            "application/json",
            json(serde_json::json!({
                "session_id": session, "kind": "verify-assets", "inputs": [asset]
            })),
        );
        let grant = Request::builder()
            .method(Method::PUT)
            .uri(format!("/api/v1/projects/{project}/members/{viewer_id}"))
            .header("host", "localhost")
            .header("authorization", format!("Bearer {admin}"))
            .header("content-type", "application/json")
            .body(Body::from(r#"{"role":"viewer"}"#))
            .unwrap();
        let granted = runtime.block_on(router.clone().oneshot(grant)).unwrap();
        assert_eq!(granted.status(), StatusCode::OK);
        Known {
            router,
            admin,
            viewer,
            viewer_id,
            runtime,
            project,
            subject,
            session,
            asset,
            job,
            _data: data,
        }
    })
}

const METHODS: [Method; 6] = [
    Method::GET,
    Method::POST,
    Method::PATCH,
    Method::DELETE,
    Method::PUT,
    Method::HEAD,
];

/// The API's routes; `{project}` and the like take a known id or the fuzzed text.
const ROUTES: [&str; 36] = [
    "/api/v1/login",
    "/api/v1/me",
    "/api/v1/me/tokens",
    "/api/v1/me/tokens/{text}",
    "/api/v1/users",
    "/api/v1/users/{user}",
    "/api/v1/projects/{project}/members/{user}",
    "/api/v1/projects",
    "/api/v1/projects/{project}",
    "/api/v1/projects/{project}/audit",
    "/api/v1/projects/{project}/subjects",
    "/api/v1/subjects/{subject}",
    "/api/v1/subjects/{subject}/sessions",
    "/api/v1/sessions/{session}",
    "/api/v1/sessions/{session}/assets",
    "/api/v1/assets/{asset}",
    "/api/v1/assets/{asset}/audit",
    "/api/v1/assets/{asset}/content",
    "/api/v1/assets/{asset}/slice.png",
    "/api/v1/assets/{asset}/samples",
    "/api/v1/assets/{asset}/frames/{text}",
    "/api/v1/job-kinds",
    "/api/v1/jobs",
    "/api/v1/jobs/{job}",
    "/api/v1/jobs/{job}/cancel",
    "/api/v1/jobs/{job}/log",
    "/api/v1/jobs/{job}/poses",
    "/api/v1/jobs/{job}/render.png",
    "/api/v1/openapi.json",
    "/api/v1/{text}",
    "/healthz",
    "/readyz",
    "/metrics",
    "/{text}",
    "/api/v1/projects/{text}",
    "/api/v1/events/jobs",
];

const HEADERS: [&str; 14] = [
    "content-type",
    "content-disposition",
    "range",
    "if-range",
    "if-match",
    "if-none-match",
    "host",
    "origin",
    "sec-fetch-site",
    "authorization",
    "cookie",
    "expect",
    "accept",
    "content-length",
];

#[derive(Arbitrary, Debug)]
pub enum Payload {
    Empty,
    Raw(Vec<u8>),
    /// A JSON object of fuzzed keys and values, so that inputs get past the syntax check.
    Object(Vec<(String, Value)>),
}

#[derive(Arbitrary, Debug)]
pub enum Value {
    Null,
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
    List(Vec<String>),
    Nested(Vec<(String, String)>),
}

impl Value {
    fn json(&self) -> serde_json::Value {
        use serde_json::json;
        match self {
            Value::Null => json!(null),
            Value::Bool(b) => json!(b),
            Value::Int(i) => json!(i),
            Value::Float(f) => serde_json::Number::from_f64(*f)
                .map(serde_json::Value::Number)
                .unwrap_or(json!(null)),
            Value::Text(t) => json!(t),
            Value::List(l) => json!(l),
            Value::Nested(pairs) => serde_json::Value::Object(
                pairs.iter().map(|(k, v)| (k.clone(), json!(v))).collect(),
            ),
        }
    }
}

#[derive(Arbitrary, Debug)]
pub struct Exchange {
    method: u8,
    /// None, the administrator's token, the viewer's read-only token, or a made-up one.
    credential: u8,
    route: u8,
    /// Use the fuzzed text instead of the known id.
    foreign_id: bool,
    text: String,
    query: String,
    headers: Vec<(u8, String)>,
    body: Payload,
}

/// Sends one request; panics (a finding) when carina answers 500 or a refusal that is not a documented problem.
pub fn exchange(input: &Exchange) {
    let known = known();
    let text = percent(&input.text);
    let id = |real: &str| -> String {
        if input.foreign_id {
            text.clone()
        } else {
            real.to_owned()
        }
    };
    let path = ROUTES[input.route as usize % ROUTES.len()]
        .replace("{project}", &id(&known.project))
        .replace("{subject}", &id(&known.subject))
        .replace("{session}", &id(&known.session))
        .replace("{asset}", &id(&known.asset))
        .replace("{job}", &id(&known.job))
        .replace("{user}", &id(&known.viewer_id))
        .replace("{text}", &text);
    let uri = if input.query.is_empty() {
        path
    } else {
        format!("{path}?{}", query(&input.query))
    };
    let method = METHODS[input.method as usize % METHODS.len()].clone();
    let mut builder = Request::builder().method(method.clone()).uri(&uri);
    let mut has_host = false;
    for (name, value) in input.headers.iter().take(8) {
        let name = HEADERS[*name as usize % HEADERS.len()];
        if name == "content-length" {
            // hyper frames the body itself; a declared length that disagrees is hyper's to refuse.
            continue;
        }
        has_host |= name == "host";
        builder = builder.header(name, value.as_str());
    }
    if !has_host {
        builder = builder.header("host", "localhost");
    }
    let bearer = match input.credential % 4 {
        0 => None,
        1 => Some(known.admin.as_str()),
        2 => Some(known.viewer.as_str()),
        _ => Some("carina_made-up"),
    };
    if let Some(secret) = bearer {
        builder = builder.header("authorization", format!("Bearer {secret}"));
    }
    let body = match &input.body {
        Payload::Empty => Vec::new(),
        Payload::Raw(bytes) => bytes.clone(),
        Payload::Object(pairs) => serde_json::Value::Object(
            pairs.iter().map(|(k, v)| (k.clone(), v.json())).collect(),
        )
        .to_string()
        .into_bytes(),
    };
    // A header value or a URI the HTTP layer itself would refuse never reaches carina.
    let Ok(request) = builder.body(Body::from(body)) else {
        return;
    };
    let response = known
        .runtime
        .block_on(known.router.clone().oneshot(request))
        .unwrap();
    let status = response.status();
    assert_ne!(
        status,
        StatusCode::INTERNAL_SERVER_ERROR,
        "{method} {uri}: 500"
    );
    if status.is_client_error() || status.is_server_error() {
        let content_type = response
            .headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_owned();
        let bytes = known
            .runtime
            .block_on(axum::body::to_bytes(response.into_body(), 1 << 20))
            .unwrap();
        if method == Method::HEAD {
            return;
        }
        assert_eq!(
            content_type, "application/problem+json",
            "{method} {uri}: {status} without a problem document"
        );
        let problem: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let code = problem["code"].as_str().unwrap_or("");
        assert!(
            carina::api::Code::ALL.iter().any(|c| c.as_str() == code),
            "{method} {uri}: undocumented code {code:?}"
        );
        assert_eq!(problem["status"], status.as_u16());
    }
}

/// Text as a path segment: what a client could put there.
fn percent(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars().take(200) {
        match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '.' | '_' | '~' => out.push(c),
            other => {
                let mut buf = [0u8; 4];
                for b in other.encode_utf8(&mut buf).bytes() {
                    out.push_str(&format!("%{b:02X}"));
                }
            }
        }
    }
    out
}

/// Text as a query string: `=` and `&` kept so that it has parameters, the rest encoded.
fn query(text: &str) -> String {
    text.split('&')
        .map(|pair| {
            pair.split('=')
                .map(percent)
                .collect::<Vec<_>>()
                .join("=")
        })
        .collect::<Vec<_>>()
        .join("&")
}
