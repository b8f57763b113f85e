//! `upload`: a large streaming upload through the carina server against `cp` of the same file on the same disk,
//! with the server's peak resident memory.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use serde_json::json;

use crate::support::*;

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
    let (mut child, api) = start_server(
        &data_dir,
        &[("CARINA_MAX_UPLOAD_BYTES", (size * 2).to_string())],
    )?;
    let session = api.session()?;
    let rss_before = peak_rss_bytes(child.id()).unwrap_or(0);

    let started = Instant::now();
    // curl -T streams the file from disk; --data-binary would read it into curl's memory first.
    let asset = api.upload_returning(&session, "other", &source)?;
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
