//! `verify-assets`: re-reads stored assets and checks that their content still has the size and SHA-256
//! recorded at upload. A scrub for silent corruption of the blob store; it can be throttled so that a large
//! scrub does not starve the server's disks.

use std::io::Read;
use std::time::{Duration, Instant};

use bytes::Bytes;
use serde_json::{json, Value};
use sha2::{Digest, Sha256 as Sha256Hasher};

use super::{JobContext, JobError, JobHandler};
use crate::domain::{AssetKind, Invalid, Sha256};
use crate::store::Asset;

pub struct VerifyAssets;

const CHUNK: usize = 1024 * 1024;

fn rate_limit(parameters: &Value) -> Result<Option<f64>, Invalid> {
    match parameters.get("max_bytes_per_second") {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_f64() {
            Some(rate) if rate >= 1024.0 && rate.is_finite() => Ok(Some(rate)),
            _ => Err(Invalid::new(
                "parameters.max_bytes_per_second",
                "must be a number of at least 1024",
            )),
        },
    }
}

impl JobHandler for VerifyAssets {
    fn kind(&self) -> &'static str {
        super::kinds::VERIFY_ASSETS
    }

    fn description(&self) -> &'static str {
        "Re-reads the input assets and checks their size and SHA-256 against what was recorded at upload; \
         optional parameter max_bytes_per_second throttles the reads."
    }

    fn validate(&self, parameters: &Value, inputs: &[Asset]) -> Result<(), Invalid> {
        if !parameters.is_object() {
            return Err(Invalid::new("parameters", "must be a JSON object"));
        }
        if let Some(unknown) = parameters
            .as_object()
            .and_then(|o| o.keys().find(|k| *k != "max_bytes_per_second"))
        {
            return Err(Invalid::new(
                "parameters",
                format!("unknown parameter {unknown:?}"),
            ));
        }
        rate_limit(parameters)?;
        if inputs.is_empty() {
            return Err(Invalid::new("inputs", "list at least one asset to verify"));
        }
        Ok(())
    }

    fn run(&self, ctx: &mut JobContext) -> Result<Value, JobError> {
        let rate = rate_limit(&ctx.job.parameters).map_err(JobError::failed)?;
        let total: u64 = ctx.inputs.iter().map(|a| a.size_bytes).sum();
        let started = Instant::now();
        let mut done: u64 = 0;
        let mut reports = Vec::new();
        let inputs = ctx.inputs.clone();
        for (index, asset) in inputs.iter().enumerate() {
            ctx.set_stage(format!(
                "verifying {} ({}/{})",
                asset.file_name,
                index + 1,
                inputs.len()
            ));
            let report = verify_one(ctx, asset, |bytes| {
                done += bytes;
                ctx.set_progress(if total == 0 {
                    1.0
                } else {
                    done as f64 / total as f64
                });
                if let Some(rate) = rate {
                    let due = Duration::from_secs_f64(done as f64 / rate);
                    if let Some(wait) = due.checked_sub(started.elapsed()) {
                        ctx.pause(wait)?;
                    }
                }
                ctx.checkpoint()
            })?;
            let ok = report["ok"].as_bool() == Some(true);
            ctx.log(
                if ok { "info" } else { "error" },
                format!(
                    "{} {}: {}",
                    asset.id,
                    asset.file_name,
                    if ok {
                        "intact"
                    } else {
                        report["problem"].as_str().unwrap_or("damaged")
                    }
                ),
            );
            reports.push(report);
        }
        let damaged = reports.iter().filter(|r| r["ok"] != json!(true)).count();
        let summary = json!({
            "verified": reports.len(),
            "damaged": damaged,
            "all_intact": damaged == 0,
            "bytes_read": done,
            "assets": reports,
        });
        ctx.set_stage("writing report");
        let body = serde_json::to_vec_pretty(&summary).map_err(JobError::failed)?;
        ctx.add_output(
            AssetKind::Report,
            "verify-assets-report.json",
            "application/json",
            Bytes::from(body),
            json!({ "job_kind": super::kinds::VERIFY_ASSETS, "all_intact": damaged == 0 }),
        )?;
        Ok(json!({ "verified": reports.len(), "damaged": damaged, "all_intact": damaged == 0 }))
    }
}

fn verify_one(
    ctx: &JobContext,
    asset: &Asset,
    mut on_chunk: impl FnMut(u64) -> Result<(), JobError>,
) -> Result<Value, JobError> {
    let expected = asset.sha256.clone();
    let mut report = json!({
        "asset_id": asset.id,
        "file_name": asset.file_name,
        "expected_size": asset.size_bytes,
        "expected_sha256": asset.sha256,
    });
    let mut reader = match ctx.open_blob(&expected) {
        Ok(r) => r,
        Err(JobError::Failed(problem)) => {
            report["ok"] = json!(false);
            report["problem"] = json!(format!("{problem:#}"));
            return Ok(report);
        }
        Err(e) => return Err(e),
    };
    let mut hasher = Sha256Hasher::new();
    let mut size: u64 = 0;
    let mut buf = vec![0u8; CHUNK];
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) => {
                report["ok"] = json!(false);
                report["problem"] = json!(format!("read failed after {size} bytes: {e}"));
                return Ok(report);
            }
        };
        hasher.update(&buf[..n]);
        size += n as u64;
        on_chunk(n as u64)?;
    }
    let actual = Sha256::from_digest(&hasher.finalize());
    report["actual_size"] = json!(size);
    report["actual_sha256"] = json!(actual.as_str());
    let ok = size == asset.size_bytes && actual == expected;
    report["ok"] = json!(ok);
    if !ok {
        report["problem"] = json!(format!(
            "content differs from upload: {size} bytes with sha256 {actual}, expected {} bytes with sha256 {expected}",
            asset.size_bytes
        ));
    }
    Ok(report)
}
