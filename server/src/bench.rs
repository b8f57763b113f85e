//! `carina bench`: the foundation's benchmarks, run against the real binary and store.
//! - `upload`: a large streaming upload through `carina serve` against `cp` of the same file on the same disk,
//!   with the server's peak resident memory.
//! - `queue`: job claim + complete throughput on a backend with several worker threads.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::domain::{Description, JobKind, Label, Name, ProjectId, SessionId, SubjectId, UserName};
use crate::store::{Finish, JobQueue, MetadataStore, NewJob, NewProject, NewSession, NewSubject};

fn bar(len: u64, what: &str) -> ProgressBar {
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
fn peak_rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn write_test_file(path: &Path, size: u64) -> anyhow::Result<()> {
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

fn drop_page_cache_hint(path: &Path) {
    // Reading the source once puts both runs on equal footing: each reads it from the page cache.
    let _ = Command::new("cat").arg(path).stdout(Stdio::null()).status();
}

pub fn upload(dir: &Path, size_mib: u64) -> anyhow::Result<()> {
    let size = size_mib * 1024 * 1024;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-")
        .tempdir_in(dir)?;
    let source = work.path().join("source.bin");
    write_test_file(&source, size)?;
    drop_page_cache_hint(&source);

    let copy_target = work.path().join("copy.bin");
    let started = Instant::now();
    let status = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "cp '{}' '{}' && sync '{}'",
            source.display(),
            copy_target.display(),
            copy_target.display()
        ))
        .status()
        .context("cp")?;
    if !status.success() {
        bail!("cp failed");
    }
    let cp_seconds = started.elapsed().as_secs_f64();
    std::fs::remove_file(&copy_target)?;

    let data_dir = work.path().join("data");
    let exe = std::env::current_exe()?;
    let mut child = Command::new(exe)
        .arg("serve")
        .env("CARINA_DATA_DIR", &data_dir)
        .env("CARINA_BIND", "127.0.0.1:0")
        .env("CARINA_LOG_FILTER", "warn")
        .env("CARINA_MAX_UPLOAD_BYTES", (size * 2).to_string())
        .stdout(Stdio::piped())
        .spawn()
        .context("start carina serve")?;
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().context("stdout")?),
        &mut line,
    )?;
    let base = line
        .trim()
        .strip_prefix("carina listening on ")
        .context("carina serve did not print its address")?
        .trim_end_matches('/')
        .to_owned();
    let curl = |args: &[&str]| -> anyhow::Result<serde_json::Value> {
        let out = Command::new("curl")
            .args(["-sS", "--fail-with-body"])
            .args(args)
            .output()
            .context("curl")?;
        if !out.status.success() {
            bail!("curl {args:?}: {}", String::from_utf8_lossy(&out.stdout));
        }
        Ok(serde_json::from_slice(&out.stdout)?)
    };
    let json_post = |path: &str, body: serde_json::Value| {
        curl(&[
            "-X",
            "POST",
            "-H",
            "content-type: application/json",
            "-d",
            &body.to_string(),
            &format!("{base}{path}"),
        ])
    };
    let id = |v: serde_json::Value| v["id"].as_str().unwrap_or_default().to_owned();
    let project = id(json_post("/api/v1/projects", json!({ "name": "bench" }))?);
    let subject = id(json_post(
        &format!("/api/v1/projects/{project}/subjects"),
        json!({ "label": "b" }),
    )?);
    let session = id(json_post(
        &format!("/api/v1/subjects/{subject}/sessions"),
        json!({ "label": "b" }),
    )?);
    let rss_before = peak_rss_bytes(child.id()).unwrap_or(0);

    let started = Instant::now();
    let url = format!("{base}/api/v1/sessions/{session}/assets?kind=other&file_name=source.bin");
    // -T streams the file from disk; --data-binary would read it into curl's memory first.
    let asset = curl(&[
        "-X",
        "POST",
        "-T",
        &source.display().to_string(),
        "-H",
        "content-type: application/octet-stream",
        &url,
    ])?;
    let upload_seconds = started.elapsed().as_secs_f64();
    let peak = peak_rss_bytes(child.id()).unwrap_or(0);
    let _ = child.kill();
    let _ = child.wait();
    if asset["size_bytes"].as_u64() != Some(size) {
        bail!(
            "the upload stored {:?} bytes, not {size}",
            asset["size_bytes"]
        );
    }
    let mib = size as f64 / (1024.0 * 1024.0);
    let report = json!({
        "benchmark": "upload",
        "bytes": size,
        "cp_seconds": cp_seconds,
        "cp_mib_per_s": mib / cp_seconds,
        "upload_seconds": upload_seconds,
        "upload_mib_per_s": mib / upload_seconds,
        "upload_vs_cp": cp_seconds / upload_seconds,
        "server_peak_rss_mib_before_upload": rss_before as f64 / (1024.0 * 1024.0),
        "server_peak_rss_mib": peak as f64 / (1024.0 * 1024.0),
        "peak_rss_target_mib": 150,
        "meets_target": peak < 150 * 1024 * 1024,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

pub async fn queue(
    config: &crate::config::Config,
    jobs: u64,
    threads: usize,
) -> anyhow::Result<()> {
    let (store, _) = crate::app::open_stores(config).await?;
    let name = format!("bench {}", uuid::Uuid::now_v7());
    let project = store
        .create_project(NewProject {
            name: Name::parse(&name)?,
            description: Description::default(),
        })
        .await?;
    let subject = store
        .create_subject(NewSubject {
            project_id: ProjectId::parse(&project.id)?,
            label: Label::parse("bench")?,
            description: Description::default(),
        })
        .await?;
    let session = store
        .create_session(NewSession {
            subject_id: SubjectId::parse(&subject.id)?,
            label: Label::parse("bench")?,
            acquired_on: None,
            description: Description::default(),
        })
        .await?;
    let session_id = SessionId::parse(&session.id)?;
    let progress = bar(jobs, "submit");
    let started = Instant::now();
    for _ in 0..jobs {
        store
            .submit(NewJob {
                session_id,
                kind: JobKind::parse("bench-noop")?,
                parameters: json!({}),
                inputs: vec![],
                created_by: UserName::anonymous(),
                max_attempts: 1,
            })
            .await?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    let submit_seconds = started.elapsed().as_secs_f64();

    let done = Arc::new(AtomicU64::new(0));
    let runtime = tokio::runtime::Handle::current();
    let started = Instant::now();
    let workers: Vec<_> = (0..threads)
        .map(|w| {
            let store = store.clone();
            let done = done.clone();
            let runtime = runtime.clone();
            std::thread::spawn(move || -> anyhow::Result<()> {
                let owner = format!("bench-{w}");
                while let Some((lease, _)) = runtime.block_on(store.claim(&owner, 60_000))? {
                    let finished = runtime.block_on(store.finish(
                        &lease,
                        Finish::Succeeded {
                            result: json!({}),
                            outputs: vec![],
                        },
                    ))?;
                    if !finished {
                        bail!("a lease was lost during the benchmark");
                    }
                    done.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            })
        })
        .collect();
    for worker in workers {
        worker
            .join()
            .map_err(|_| anyhow::anyhow!("worker panicked"))??;
    }
    let run_seconds = started.elapsed().as_secs_f64();
    let completed = done.load(Ordering::Relaxed);
    store
        .delete_project(ProjectId::parse(&project.id)?, true)
        .await?;
    let report = json!({
        "benchmark": "queue",
        "backend": store.backend().name(),
        "threads": threads,
        "jobs": completed,
        "submit_per_s": jobs as f64 / submit_seconds,
        "claim_complete_seconds": run_seconds,
        "claim_complete_per_s": completed as f64 / run_seconds,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

pub fn default_dir() -> PathBuf {
    std::env::temp_dir()
}
