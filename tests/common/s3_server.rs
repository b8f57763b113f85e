//! A real S3-compatible server for the scale-out tests: moto in server mode (PyPI's `moto[server]`, which
//! `tests/run.sh` installs), on a free loopback port, with one bucket. Its wire protocol is S3's, so carina
//! reaches it through object_store's `aws` client exactly as it would reach AWS, MinIO or Ceph.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub const BUCKET: &str = "carina-lab";
pub const PREFIX: &str = "blobs";

pub struct S3Server {
    child: Child,
    pub endpoint: String,
}

/// moto's `moto_server`: `CARINA_TEST_MOTO`, else the one on the path.
fn moto_server() -> Option<String> {
    if let Some(path) = std::env::var("CARINA_TEST_MOTO")
        .ok()
        .filter(|s| !s.is_empty())
    {
        return Some(path);
    }
    Command::new("moto_server")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()
        .filter(|s| s.success())
        .map(|_| "moto_server".to_owned())
}

impl S3Server {
    /// The server, up and holding an empty bucket; `None` where moto is not installed, except under CI, where
    /// these tests must run.
    pub async fn start() -> Option<Self> {
        let Some(program) = moto_server() else {
            assert!(
                std::env::var_os("CI").is_none_or(|v| v.is_empty()),
                "CI is set but moto_server is not installed (CARINA_TEST_MOTO): the S3 tests must run"
            );
            eprintln!("moto_server is not installed (CARINA_TEST_MOTO): S3 run skipped");
            return None;
        };
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new(program)
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("moto_server starts");
        let server = Self {
            child,
            endpoint: format!("http://127.0.0.1:{port}"),
        };
        let client = reqwest::Client::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        loop {
            // moto takes requests without signatures, so the test reads the bucket with plain HTTP.
            if let Ok(r) = client
                .put(format!("{}/{BUCKET}", server.endpoint))
                .send()
                .await
            {
                assert!(
                    r.status().is_success(),
                    "creating the bucket: {}",
                    r.status()
                );
                break;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "moto_server never answered"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        Some(server)
    }

    /// What a carina process needs to keep its blobs in the bucket.
    pub fn carina_env(&self) -> Vec<(&'static str, String)> {
        vec![
            ("CARINA_BLOB_URL", format!("s3://{BUCKET}/{PREFIX}")),
            ("CARINA_S3_ENDPOINT", self.endpoint.clone()),
            ("CARINA_S3_ALLOW_HTTP", "true".into()),
            ("CARINA_S3_REGION", "us-east-1".into()),
            ("AWS_ACCESS_KEY_ID", "carina-test".into()),
            ("AWS_SECRET_ACCESS_KEY", "carina-test".into()),
        ]
    }

    /// The keys of every object under `<PREFIX>/<under>`, with their sizes.
    pub async fn objects(&self, under: &str) -> Vec<(String, u64)> {
        let mut out = Vec::new();
        let mut token: Option<String> = None;
        loop {
            let mut url = format!(
                "{}/{BUCKET}?list-type=2&prefix={PREFIX}/{under}",
                self.endpoint
            );
            if let Some(t) = &token {
                url.push_str(&format!(
                    "&continuation-token={}",
                    url::form_urlencoded::byte_serialize(t.as_bytes()).collect::<String>()
                ));
            }
            let xml = reqwest::get(url).await.unwrap().text().await.unwrap();
            for entry in xml.split("<Contents>").skip(1) {
                out.push((
                    between(entry, "<Key>", "</Key>").to_owned(),
                    between(entry, "<Size>", "</Size>").parse().unwrap(),
                ));
            }
            match xml.contains("<IsTruncated>true</IsTruncated>") {
                true => {
                    token = Some(
                        between(&xml, "<NextContinuationToken>", "</NextContinuationToken>")
                            .to_owned(),
                    )
                }
                false => return out,
            }
        }
    }
}

fn between<'a>(text: &'a str, open: &str, close: &str) -> &'a str {
    let start = text.find(open).map(|i| i + open.len()).unwrap_or(0);
    let end = text[start..].find(close).map_or(text.len(), |i| start + i);
    &text[start..end]
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
