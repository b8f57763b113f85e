//! What the benchmarks share: progress bars, a process's peak memory, medians, a synthetic CT, a bare HTTP GET.

use std::path::Path;
use std::process::{Command, Stdio};

use anyhow::bail;
use indicatif::{ProgressBar, ProgressStyle};

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {bytes}/{total_bytes} {bytes_per_sec}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

/// Peak resident set size of a process, from /proc (Linux).
pub fn peak_rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

pub fn write_test_file(path: &Path, size: u64) -> anyhow::Result<()> {
    use std::io::Write;
    let mut file = std::io::BufWriter::with_capacity(8 << 20, std::fs::File::create(path)?);
    let progress = bar(size, "generate");
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut block = vec![0u8; 1 << 20];
    let mut written = 0;
    while written < size {
        for chunk in block.chunks_exact_mut(8) {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            chunk.copy_from_slice(&state.to_le_bytes());
        }
        let n = (size - written).min(block.len() as u64) as usize;
        file.write_all(&block[..n])?;
        written += n as u64;
        progress.set_position(written);
    }
    file.flush()?;
    file.get_ref().sync_all()?;
    progress.finish_and_clear();
    Ok(())
}

pub fn drop_page_cache_hint(path: &Path) {
    // Reading the source once puts both runs on equal footing: each reads it from the page cache.
    let _ = Command::new("cat").arg(path).stdout(Stdio::null()).status();
}

pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

pub fn median_ms(mut samples: Vec<f64>) -> (f64, f64) {
    samples.sort_by(f64::total_cmp);
    (
        percentile(&samples, 50.0) * 1e3,
        percentile(&samples, 99.0) * 1e3,
    )
}

/// A CT-like volume: air outside a body ellipse, soft tissue with texture inside, deterministic.
pub fn synthetic_ct(nx: usize, ny: usize, nz: usize) -> anyhow::Result<carina_core::CtVolume> {
    let mut values = Vec::with_capacity(nx * ny * nz);
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    for _k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let (x, y) = (
                    (i as f64 / nx as f64 - 0.5) * 2.0,
                    (j as f64 / ny as f64 - 0.5) * 2.0,
                );
                let inside = x * x / 0.8 + y * y / 0.5 < 1.0;
                let noise = (state % 41) as i16 - 20;
                values.push(if inside { 40 + noise } else { -1000 + noise });
            }
        }
    }
    Ok(carina_core::CtVolume::new(
        [nx, ny, nz],
        [0.7, 0.7, 1.0],
        [-179.0, -179.0, -400.0],
        nalgebra::Matrix3::identity(),
        carina_core::Voxels::I16(values),
    )?)
}

/// One HTTP/1.1 GET on a kept-alive connection, as the API's administrator; returns the body length.
pub fn http_get(stream: &mut std::net::TcpStream, api: &Api, path: &str) -> anyhow::Result<usize> {
    use std::io::{BufRead, Read, Write};
    let host = api.base.trim_start_matches("http://");
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {}\r\n\r\n",
        api.token
    )?;
    let mut reader = std::io::BufReader::new(stream.try_clone()?);
    let mut status = String::new();
    reader.read_line(&mut status)?;
    if !status.contains(" 200 ") {
        bail!("GET {path}: {}", status.trim());
    }
    let mut length = 0usize;
    loop {
        let mut line = String::new();
        reader.read_line(&mut line)?;
        if line == "\r\n" || line.is_empty() {
            break;
        }
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            length = v.trim().parse()?;
        }
    }
    let mut body = vec![0u8; length];
    reader.read_exact(&mut body)?;
    Ok(length)
}

/// An administrator and their API token in the store at `data_dir`, made before the server starts: what the
/// benchmarks call the API as.
fn admin_token(data_dir: &Path) -> anyhow::Result<String> {
    let config = carina::config::Config {
        data_dir: data_dir.to_path_buf(),
        ..carina::config::Config::default()
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (store, _) = carina::app::open_stores(&config).await?;
        let by = carina::domain::UserName::parse("carina-bench")?;
        carina::services::accounts::add_user(
            store.as_ref(),
            "bench",
            &carina::services::accounts::random_text(),
            true,
            &by,
        )
        .await?;
        let now_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_millis() as i64;
        let year = now_ms + 365 * 86_400_000;
        let (secret, _) = carina::services::accounts::issue_token(
            store.as_ref(),
            "bench",
            "bench",
            true,
            None,
            year,
        )
        .await?;
        store.close().await;
        Ok(secret)
    })
}

/// Starts the carina server (this binary's hidden `serve`) on a free port with its data in `data_dir` and
/// `extra` settings; returns the process and the API, as an administrator.
pub fn start_server(
    data_dir: &Path,
    extra: &[(&str, String)],
) -> anyhow::Result<(std::process::Child, Api)> {
    use anyhow::Context;
    std::fs::create_dir_all(data_dir)?;
    let token = admin_token(data_dir)?;
    let mut child = Command::new(std::env::current_exe()?)
        .arg("serve")
        .env("CARINA_DATA_DIR", data_dir)
        .env("CARINA_BIND", "127.0.0.1:0")
        .env("CARINA_LOG_FILTER", "warn")
        .envs(extra.iter().map(|(k, v)| (k, v)))
        .stdout(Stdio::piped())
        .spawn()
        .context("start the carina server")?;
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().context("stdout")?),
        &mut line,
    )?;
    let base = line
        .trim()
        .strip_prefix("carina listening on ")
        .context("the carina server did not print its address")?
        .trim_end_matches('/')
        .to_owned();
    Ok((child, Api { base, token }))
}

/// The carina API over curl, for the benchmarks that drive a whole workflow.
pub struct Api {
    pub base: String,
    /// An administrator's API token.
    pub token: String,
}

impl Api {
    fn curl(&self, args: &[&str]) -> anyhow::Result<serde_json::Value> {
        use anyhow::Context;
        let out = Command::new("curl")
            .args(["-sS", "--fail-with-body"])
            .args(["-H", &format!("authorization: Bearer {}", self.token)])
            .args(args)
            .output()
            .context("curl")?;
        if !out.status.success() {
            bail!("curl {args:?}: {}", String::from_utf8_lossy(&out.stdout));
        }
        Ok(serde_json::from_slice(&out.stdout)?)
    }

    pub fn get(&self, path: &str) -> anyhow::Result<serde_json::Value> {
        self.curl(&[&format!("{}{path}", self.base)])
    }

    pub fn post(&self, path: &str, body: &serde_json::Value) -> anyhow::Result<serde_json::Value> {
        self.curl(&[
            "-X",
            "POST",
            "-H",
            "content-type: application/json",
            "-d",
            &body.to_string(),
            &format!("{}{path}", self.base),
        ])
    }

    /// A project, subject and session to upload into; the session's id.
    pub fn session(&self) -> anyhow::Result<String> {
        let id = |v: serde_json::Value| v["id"].as_str().unwrap_or_default().to_owned();
        let project = id(self.post("/api/v1/projects", &serde_json::json!({"name": "bench"}))?);
        let subject = id(self.post(
            &format!("/api/v1/projects/{project}/subjects"),
            &serde_json::json!({"label": "b"}),
        )?);
        Ok(id(self.post(
            &format!("/api/v1/subjects/{subject}/sessions"),
            &serde_json::json!({"label": "b"}),
        )?))
    }

    /// Streams the file from disk as an asset of `kind`; the asset's id.
    pub fn upload(&self, session: &str, kind: &str, path: &Path) -> anyhow::Result<String> {
        let asset = self.upload_returning(session, kind, path)?;
        Ok(asset["id"].as_str().unwrap_or_default().to_owned())
    }

    /// The same, returning the stored asset.
    pub fn upload_returning(
        &self,
        session: &str,
        kind: &str,
        path: &Path,
    ) -> anyhow::Result<serde_json::Value> {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
        self.curl(&[
            "-X",
            "POST",
            "-T",
            &path.display().to_string(),
            "-H",
            "content-type: application/octet-stream",
            &format!(
                "{}/api/v1/sessions/{session}/assets?kind={kind}&file_name={name}",
                self.base
            ),
        ])
    }
}
