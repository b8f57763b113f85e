//! The one test helper: start carina on a fresh data directory (and a fresh PostgreSQL database when the
//! backend is PostgreSQL) and talk to it over HTTP.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::time::Duration;

pub mod processes;
pub mod s3_server;
pub mod tus;

use carina::app::{Application, Role};
use carina::config::Config;
use serde_json::{json, Value};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// Runs each named async test once per backend: `mod <name> { sqlite, postgres }`. The PostgreSQL run needs
/// `CARINA_TEST_DATABASE_URL` (CI sets it); without it the run says so and passes.
#[macro_export]
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {
        $(
            mod $name {
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn sqlite() {
                    super::$name($crate::common::Backend::Sqlite).await
                }
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn postgres() {
                    if $crate::common::postgres_url().is_none() {
                        eprintln!("CARINA_TEST_DATABASE_URL is not set: PostgreSQL run skipped");
                        return;
                    }
                    super::$name($crate::common::Backend::Postgres).await
                }
            }
        )*
    };
}

/// The PostgreSQL server the tests run on too; none skips those runs, except under CI, where every test must
/// have run on both backends.
pub fn postgres_url() -> Option<String> {
    let url = std::env::var("CARINA_TEST_DATABASE_URL")
        .ok()
        .filter(|s| !s.is_empty());
    assert!(
        url.is_some() || std::env::var_os("CI").is_none_or(|v| v.is_empty()),
        "CI is set but CARINA_TEST_DATABASE_URL is not: under CI the PostgreSQL runs are not skipped"
    );
    url
}

/// A PostgreSQL database of its own for one test, dropped afterwards.
pub struct TestDatabase {
    pub url: String,
    admin_url: String,
    name: String,
}

impl TestDatabase {
    /// A fresh database for PostgreSQL runs; SQLite runs keep theirs in the test's data directory.
    pub async fn for_backend(backend: Backend) -> Option<Self> {
        match backend {
            Backend::Sqlite => None,
            Backend::Postgres => Some(Self::create().await),
        }
    }

    pub async fn create() -> Self {
        let admin_url = postgres_url().expect("CARINA_TEST_DATABASE_URL");
        let name = format!("carina_test_{}", uuid::Uuid::new_v4().simple());
        sqlx::any::install_default_drivers();
        let mut admin = <sqlx::AnyConnection as sqlx::Connection>::connect(&admin_url)
            .await
            .expect("connect to CARINA_TEST_DATABASE_URL");
        sqlx::raw_sql(&format!("CREATE DATABASE {name}"))
            .execute(&mut admin)
            .await
            .expect("create test database");
        let mut url = url::Url::parse(&admin_url).expect("CARINA_TEST_DATABASE_URL is a URL");
        url.set_path(&name);
        Self {
            url: url.to_string(),
            admin_url,
            name,
        }
    }
}

impl Drop for TestDatabase {
    fn drop(&mut self) {
        let admin_url = self.admin_url.clone();
        let name = self.name.clone();
        // Drop runs inside the test's runtime, which cannot be blocked on; a thread with its own runtime can.
        let _ = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async {
                if let Ok(mut admin) =
                    <sqlx::AnyConnection as sqlx::Connection>::connect(&admin_url).await
                {
                    let _ = sqlx::raw_sql(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                        .execute(&mut admin)
                        .await;
                }
            });
        })
        .join();
    }
}

/// Configuration for a test server: loopback, a free port, short leases so that recovery is quick.
pub fn test_config(data_dir: &Path, database_url: Option<&str>) -> Config {
    Config {
        data_dir: data_dir.to_path_buf(),
        database_url: database_url.unwrap_or_default().to_owned(),
        bind: "127.0.0.1:0".parse().unwrap(),
        workers: 2,
        lease_seconds: 2.0,
        heartbeat_seconds: 0.2,
        poll_seconds: 0.1,
        fsync: false,
        ..Config::default()
    }
}

pub struct TestApp {
    pub base: String,
    /// Acts as the administrator [`ADMIN`], with the read-write API token `token`.
    pub client: reqwest::Client,
    pub token: String,
    pub data_dir: tempfile::TempDir,
    pub backend: Backend,
    /// The app's accounts, to make people and tokens as `carina user add` and `carina token add` do.
    pub accounts: std::sync::Arc<dyn carina::store::AccountStore>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
    _database: Option<TestDatabase>,
}

/// The administrator every test app has; `TestApp::client` acts as them with a read-write API token.
pub const ADMIN: &str = "tester";

/// Makes a person who logs in with API tokens only, and issues them one: the token's secret.
pub async fn bearer_for(
    accounts: &dyn carina::store::AccountStore,
    name: &str,
    is_admin: bool,
    can_write: bool,
    projects: Option<Vec<carina::domain::ProjectId>>,
) -> String {
    let user_name = carina::domain::UserName::parse(name).unwrap();
    if accounts.credentials(&user_name).await.unwrap().is_none() {
        accounts
            .create_user(carina::store::accounts::NewUser {
                name: user_name,
                // No password hashes to this: the person has API tokens only.
                password_hash: "!".into(),
                is_admin,
                created_by: carina::domain::UserName::parse(ADMIN).unwrap(),
            })
            .await
            .unwrap();
    }
    let token_name = format!("test {}", uuid::Uuid::new_v4());
    let expires = chrono::Utc::now().timestamp_millis() + 86_400_000;
    let (secret, _) = carina::services::accounts::issue_token(
        accounts,
        name,
        &token_name,
        can_write,
        projects,
        expires,
    )
    .await
    .unwrap();
    secret
}

/// An HTTP client that sends this API token with every request.
pub fn client_with_token(secret: &str) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        format!("Bearer {secret}").parse().unwrap(),
    );
    reqwest::Client::builder()
        .default_headers(headers)
        .build()
        .unwrap()
}

pub async fn spawn_app(backend: Backend) -> TestApp {
    spawn_app_with(backend, |_| {}).await
}

pub async fn spawn_app_with(backend: Backend, adjust: impl FnOnce(&mut Config)) -> TestApp {
    let data_dir = tempfile::tempdir().unwrap();
    let database = TestDatabase::for_backend(backend).await;
    let mut config = test_config(data_dir.path(), database.as_ref().map(|d| d.url.as_str()));
    adjust(&mut config);
    let app = Application::build(config, Role::Server)
        .await
        .expect("server starts");
    let addr = app.local_addr().unwrap();
    let accounts = app.state().accounts.clone();
    let token = bearer_for(accounts.as_ref(), ADMIN, true, true, None).await;
    let client = client_with_token(&token);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(app.run_until(async {
        let _ = stopped.await;
    }));
    TestApp {
        base: format!("http://{addr}"),
        client,
        token,
        data_dir,
        backend,
        accounts,
        stop: Some(stop),
        server: Some(server),
        _database: database,
    }
}

impl TestApp {
    /// A client acting as `name` (made on first use) with a new token: how the tests play other people.
    pub async fn client_as(
        &self,
        name: &str,
        can_write: bool,
        projects: Option<Vec<carina::domain::ProjectId>>,
    ) -> reqwest::Client {
        client_with_token(
            &bearer_for(self.accounts.as_ref(), name, false, can_write, projects).await,
        )
    }

    /// A client acting as the administrator `name` (made on first use): for tests about who did what.
    pub async fn client_as_admin(&self, name: &str) -> reqwest::Client {
        client_with_token(&bearer_for(self.accounts.as_ref(), name, true, true, None).await)
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Asks for a job's cancellation.
    pub async fn cancel(&self, job: &str) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/api/v1/jobs/{job}/cancel")))
            .send()
            .await
            .unwrap()
    }

    pub async fn post_json(&self, path: &str, body: Value) -> reqwest::Response {
        self.client
            .post(self.url(path))
            .json(&body)
            .send()
            .await
            .unwrap()
    }

    /// POST `body` to `path`, expecting `status` and a body of type `T`.
    pub async fn post_as<T: serde::de::DeserializeOwned>(
        &self,
        path: &str,
        body: Value,
        status: u16,
    ) -> T {
        read_as(self.post_json(path, body).await, status).await
    }

    /// POST raw bytes with this content type.
    pub async fn post_raw(
        &self,
        path: &str,
        content_type: &str,
        body: impl Into<reqwest::Body>,
    ) -> reqwest::Response {
        self.client
            .post(self.url(path))
            .header("content-type", content_type)
            .body(body)
            .send()
            .await
            .unwrap()
    }

    pub async fn delete(&self, path: &str) -> reqwest::Response {
        self.client.delete(self.url(path)).send().await.unwrap()
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.unwrap()
    }

    /// GET `path`, expecting 200 and a body of type `T`.
    pub async fn get_as<T: serde::de::DeserializeOwned>(&self, path: &str) -> T {
        read_as(self.get(path).await, 200).await
    }

    pub async fn get_json(&self, path: &str) -> Value {
        let response = self.get(path).await;
        assert!(
            response.status().is_success(),
            "GET {path}: {}",
            response.status()
        );
        response.json().await.unwrap()
    }

    /// Creates project → subject → session and returns the session's id.
    pub async fn session(&self) -> String {
        let name = format!("Project {}", uuid::Uuid::new_v4());
        let project: carina::api::bodies::Project = self
            .post_as("/api/v1/projects", json!({ "name": name }), 201)
            .await;
        let subject: carina::api::bodies::Subject = self
            .post_as(
                &format!("/api/v1/projects/{}/subjects", project.id),
                json!({ "label": "S-001" }),
                201,
            )
            .await;
        let session: carina::api::bodies::Session = self
            .post_as(
                &format!("/api/v1/subjects/{}/sessions", subject.id),
                json!({ "label": "bronchoscopy-1", "acquired_on": "2026-11-30" }),
                201,
            )
            .await;
        assert_eq!(
            session.acquired_on.map(|d| d.to_string()).as_deref(),
            Some("2026-11-30")
        );
        session.id.to_string()
    }

    pub async fn upload(
        &self,
        session: &str,
        kind: &str,
        file_name: &str,
        bytes: Vec<u8>,
    ) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/api/v1/sessions/{session}/assets")))
            .query(&[("kind", kind), ("file_name", file_name)])
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .unwrap()
    }

    /// Uploads `chunks` as one stream of unknown length (no Content-Length); an `Err` chunk breaks it off.
    pub async fn upload_stream(
        &self,
        session: &str,
        kind: &str,
        file_name: &str,
        chunks: Vec<Result<Vec<u8>, std::io::Error>>,
    ) -> reqwest::Result<reqwest::Response> {
        self.client
            .post(self.url(&format!("/api/v1/sessions/{session}/assets")))
            .query(&[("kind", kind), ("file_name", file_name)])
            .header("content-type", "application/octet-stream")
            .body(reqwest::Body::wrap_stream(futures::stream::iter(chunks)))
            .send()
            .await
    }

    /// The assets of a session, `query` (such as `?kind=report`) and all.
    pub async fn assets(&self, session: &str, query: &str) -> Vec<carina::api::bodies::Asset> {
        let listing: carina::api::Listing<carina::api::bodies::Asset> = self
            .get_as(&format!("/api/v1/sessions/{session}/assets{query}"))
            .await;
        listing.items
    }

    /// Uploads the sample `relative` of `../shared/data` under its own name as `kind`, expecting it stored.
    pub async fn upload_shared(
        &self,
        session: &str,
        kind: &str,
        relative: &str,
    ) -> carina::api::bodies::Asset {
        let name = relative.rsplit('/').next().unwrap_or(relative);
        read_as(
            self.upload(session, kind, name, shared(relative)).await,
            201,
        )
        .await
    }

    pub async fn upload_ok(
        &self,
        session: &str,
        file_name: &str,
        bytes: Vec<u8>,
    ) -> carina::api::bodies::Asset {
        read_as(self.upload(session, "other", file_name, bytes).await, 201).await
    }

    /// Polls a job until `done` holds for it, for at most `timeout`.
    pub async fn wait_job(
        &self,
        job: &str,
        timeout: Duration,
        done: impl Fn(&Value) -> bool,
    ) -> Value {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let record = self.get_json(&format!("/api/v1/jobs/{job}")).await;
            if done(&record) {
                return record;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "job never reached the state: {record}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    pub fn blob_files(&self) -> Vec<PathBuf> {
        files_under(&self.data_dir.path().join("blobs"))
            .into_iter()
            .filter(|p| !p.ends_with("carina-blob-store"))
            .collect()
    }

    pub async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(server) = self.server.take() {
            server.await.unwrap().unwrap();
        }
    }
}

impl Drop for TestApp {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Runs the `carina` binary with `args`: its exit code, standard output and standard error.
pub fn run_carina(args: &[&std::ffi::OsStr]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_carina"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            if entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                stack.push(entry.path());
            } else {
                out.push(entry.path());
            }
        }
    }
    out
}

/// Reproducible pseudo-random bytes (xorshift64*), so uploads are not trivially compressible or aligned.
pub fn test_bytes(len: usize, seed: u64) -> Vec<u8> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut out = Vec::with_capacity(len + 8);
    while out.len() < len {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        out.extend_from_slice(&state.wrapping_mul(0x2545_F491_4F6C_DD1D).to_le_bytes());
    }
    out.truncate(len);
    out
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

/// The response is a problem document of `status` and `code`, read as [`carina::api::Problem`].
pub async fn assert_problem(
    response: reqwest::Response,
    status: u16,
    code: &str,
) -> carina::api::Problem {
    assert_eq!(response.status().as_u16(), status, "status");
    let content_type = response
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_owned();
    assert_eq!(content_type, "application/problem+json");
    let text = response.text().await.unwrap();
    let body: carina::api::Problem = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("not a problem document ({e}): {text}"));
    assert_eq!(body.code, code, "{text}");
    assert_eq!(body.status, status);
    assert!(body.problem_type.ends_with(code), "{text}");
    assert!(!body.detail.is_empty());
    body
}

/// The response is a 422 `invalid_field` problem naming `field`.
pub async fn assert_invalid(response: reqwest::Response, field: &str) {
    let problem = assert_problem(response, 422, "invalid_field").await;
    assert_eq!(problem.field.as_deref(), Some(field), "{problem:?}");
}

/// Reads a successful response of `status` as `T`, naming the body when it does not fit.
pub async fn read_as<T: serde::de::DeserializeOwned>(
    response: reqwest::Response,
    status: u16,
) -> T {
    let got = response.status().as_u16();
    let text = response.text().await.unwrap();
    assert_eq!(got, status, "status, with the body {text}");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("unexpected body ({e}): {text}"))
}

/// Samples of `../shared/data` the tests upload (see its README).
pub const SMALL_CT: &str = "ct/totalseg_example_ct_sm.nii.gz";
pub const NDI_LOG: &str = "em/ndi/NDIdata_snakeravenTest_2_2_21.csv";
pub const PLUS_PROBE_LOG: &str = "em/plus/SlidingProbeTrackingData.igs.mha";
pub const PLUS_BUFFER_LOG: &str = "em/plus/SyntheticTrackerBuffer20.igs.mha";
pub const OPENCV_CALIBRATION: &str = "calib/opencv_realsense_gen2_calibration.yml";

pub fn shared(relative: &str) -> Vec<u8> {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(relative);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A field generator → CT placement 5 mm and 4° off `truth`, as a user would start the centre-line fit from (a
/// previous registration, the generator's known place by the table), and its 4 × 4 rows as `fg_to_ct` takes them.
pub fn placement_off(
    truth: &nalgebra::Isometry3<f64>,
) -> (nalgebra::Isometry3<f64>, Vec<Vec<f64>>) {
    let start = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(3.0, -3.0, 2.8),
        nalgebra::UnitQuaternion::from_euler_angles(0.04, -0.03, 0.05),
    ) * truth;
    let rows = (0..4)
        .map(|r| (0..4).map(|c| start.to_homogeneous()[(r, c)]).collect())
        .collect();
    (start, rows)
}

/// Makes an administrator and a read-write API token with the real `carina user add` and `carina token add`
/// against this data directory and database, as a lab would before its first script: a client using it.
pub fn cli_admin_client(data_dir: &Path, database_url: Option<&str>) -> reqwest::Client {
    let run = |args: &[&str]| {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_carina"));
        command
            .args(args)
            .env("CARINA_DATA_DIR", data_dir)
            .env("CARINA_LOG_FILTER", "warn")
            .env_remove("CARINA_CONFIG")
            .env_remove("CARINA_DATABASE_URL");
        if let Some(url) = database_url {
            command.env("CARINA_DATABASE_URL", url);
        }
        let out = command.output().unwrap();
        assert!(
            out.status.success(),
            "carina {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    run(&["user", "add", ADMIN, "--admin"]);
    let printed = run(&["token", "add", ADMIN, "tests", "--write"]);
    let secret = printed
        .lines()
        .find(|line| line.starts_with("carina_"))
        .unwrap_or_else(|| panic!("no token in {printed:?}"));
    client_with_token(secret)
}

/// A project `name` with one subject and one session, made straight in the store as `by`: the project's and
/// the session's ids.
pub async fn store_session(
    store: &dyn carina::store::MetadataStore,
    name: &str,
    by: &carina::domain::UserName,
) -> (carina::domain::ProjectId, carina::domain::SessionId) {
    use carina::domain::{Description, Label, Name};
    use carina::store::{NewProject, NewSession, NewSubject};
    let project = store
        .create_project(NewProject {
            name: Name::parse(name).unwrap(),
            description: Description::default(),
            created_by: by.clone(),
            owner: None,
        })
        .await
        .unwrap();
    let subject = store
        .create_subject(NewSubject {
            project_id: project.id,
            label: Label::parse("S-1").unwrap(),
            description: Description::default(),
            created_by: by.clone(),
        })
        .await
        .unwrap();
    let session = store
        .create_session(NewSession {
            subject_id: subject.id,
            label: Label::parse("1").unwrap(),
            acquired_on: None,
            description: Description::default(),
            created_by: by.clone(),
        })
        .await
        .unwrap();
    (project.id, session.id)
}

/// A project with one subject and one session, made over HTTP on a server at `base`: the session's id.
/// The JSON a GET of `url` answers.
pub async fn read_json<T: serde::de::DeserializeOwned>(client: &reqwest::Client, url: String) -> T {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

/// Submits a verification of `asset` throttled to 1 MiB/s, so that it runs long enough to be interrupted.
pub async fn submit_verify(
    client: &reqwest::Client,
    base: &str,
    session: &str,
    asset: &Value,
) -> Value {
    client
        .post(format!("{base}/api/v1/jobs"))
        .json(&json!({
            "session_id": session, "kind": carina::jobs::kinds::VERIFY_ASSETS, "inputs": [asset["id"]],
            "parameters": { "max_bytes_per_second": 1_048_576 }
        }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// The stored bytes of `asset`, read through the server at `base`.
pub async fn asset_bytes(client: &reqwest::Client, base: &str, asset: &str) -> bytes::Bytes {
    let answer = client
        .get(format!("{base}/api/v1/assets/{asset}/content"))
        .send()
        .await
        .unwrap();
    assert_eq!(answer.status(), 200, "the content of asset {asset}");
    answer.bytes().await.unwrap()
}

pub async fn session_over_http(client: &reqwest::Client, base: &str) -> String {
    let id = |v: Value| v["id"].as_str().unwrap().to_owned();
    let p = id(client
        .post(format!("{base}/api/v1/projects"))
        .json(&json!({"name": "Crash"}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap());
    let s = id(client
        .post(format!("{base}/api/v1/projects/{p}/subjects"))
        .json(&json!({"label": "S"}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap());
    id(client
        .post(format!("{base}/api/v1/subjects/{s}/sessions"))
        .json(&json!({"label": "1"}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap())
}

/// A video that ffmpeg makes from one of its own sources (`-f lavfi` and `args`), as an MP4 file's bytes.
pub fn lavfi_video(args: &[&str]) -> Vec<u8> {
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
