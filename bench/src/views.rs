//! `views`: the virtual view at a registration job's stored poses through the real server
//! (`GET /api/v1/jobs/{id}/render.png`), as the review's axial-rotation correction calls it while a reviewer
//! drags: a demo phantom and its motion model uploaded, a `register-video` job run in mode c, then requests at
//! random stored fields and rolls on one kept-alive connection, timed end to end (deformation to the field's b₁,
//! the refit, the cast, shading and the PNG).

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context};
use serde_json::json;

use crate::support::*;

pub fn views(dir: &Path, requests: usize, width: usize) -> anyhow::Result<()> {
    use carina_core::airway_model::{self, PhaseInput, PipelineOptions};
    use carina_core::phantom::{self, Options, Preset};
    use carina_core::progress::Progress;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-views-")
        .tempdir_in(dir)?;
    eprintln!("views: the demo phantom (40 frames) and its motion model");
    let options = Options {
        max_frames: Some(40),
        ..Default::default()
    };
    let manifest = phantom::generate(31, Preset::Demo, work.path(), &options, &Progress::none())?;
    let at = |p: &str| work.path().join(p);
    let paths: Vec<_> = manifest.ct_phases.iter().map(|c| at(&c.path)).collect();
    let phases = paths.iter().map(|p| PhaseInput::file(p)).collect();
    let model = airway_model::run(phases, &PipelineOptions::default(), &Progress::none())?;
    let model_dir = work.path().join("model");
    carina_core::model_files::output_files::write_to_folder(&model_dir, &model.files())?;
    let triangles = model
        .model
        .as_ref()
        .map_or(0, |m| m.shape_model.deformation.triangles);

    let (mut child, api) = start_server(&work.path().join("data"), &[])?;
    let outcome = (|| -> anyhow::Result<serde_json::Value> {
        let session = api.session()?;
        let inputs = [
            ("video", at(&manifest.video.path)),
            ("camera_calibration", at(&manifest.calibration.camera)),
            ("tracking_log", at(&manifest.em.tip)),
            ("tracking_log", at(&manifest.em.reference)),
            ("other", at(&manifest.calibration.registration)),
            ("shape_model", model_dir.join("shape_model.json")),
            ("shape_model", model_dir.join("deformation.bin")),
        ]
        .iter()
        .map(|(kind, path)| api.upload(&session, kind, path))
        .collect::<anyhow::Result<Vec<String>>>()?;
        let job = api.post(
            "/api/v1/jobs",
            &json!({"session_id": session, "kind": "register-video", "inputs": inputs,
                    "parameters": {"mode": "c"}}),
        )?;
        let id = job["id"].as_str().context("no job id")?.to_owned();
        let started = Instant::now();
        loop {
            let record = api.get(&format!("/api/v1/jobs/{id}"))?;
            match record["state"].as_str() {
                Some("succeeded") => break,
                Some("queued" | "running") => {}
                _ => bail!("the registration job ended as {record}"),
            }
            if started.elapsed().as_secs() > 600 {
                bail!("the registration job did not finish in 10 minutes");
            }
            std::thread::sleep(std::time::Duration::from_millis(250));
        }
        let page = api.get(&format!("/api/v1/jobs/{id}/poses?mode=c"))?;
        let fields: Vec<(i64, String)> = page["poses"]
            .as_array()
            .context("no poses")?
            .iter()
            .filter(|p| p["position"].is_array())
            .map(|p| {
                (
                    p["frame"].as_i64().unwrap_or(0),
                    p["field"].as_str().unwrap_or("top").to_owned(),
                )
            })
            .collect();
        if fields.is_empty() {
            bail!("the job stored no pose");
        }
        let host = api.base.trim_start_matches("http://").to_owned();
        let mut stream = std::net::TcpStream::connect(&host)?;
        stream.set_nodelay(true)?;
        let path = |(frame, field): &(i64, String), roll: f64| {
            format!("/api/v1/jobs/{id}/render.png?frame={frame}&field={field}&mode=c&roll={roll:.1}&width={width}")
        };
        let started = Instant::now();
        http_get(&mut stream, &api, &path(&fields[0], 0.0))?;
        let first = started.elapsed().as_secs_f64();
        // A reviewer's drag (the same field at one roll after another, ten of them, then the next field), and
        // jumps (a random field each time: the airway deformed anew for every request).
        let mut seed: u64 = 2718;
        let mut bytes = 0usize;
        let mut time = |jump: bool| -> anyhow::Result<(f64, f64)> {
            let mut latencies = Vec::with_capacity(requests);
            for n in 0..requests {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let pick = if jump { (seed >> 40) as usize } else { n / 10 };
                let roll = ((seed >> 33) % 3600) as f64 / 10.0 - 180.0;
                let started = Instant::now();
                bytes += http_get(&mut stream, &api, &path(&fields[pick % fields.len()], roll))?;
                latencies.push(started.elapsed().as_secs_f64());
            }
            Ok(median_ms(latencies))
        };
        let (median, p99) = time(false)?;
        let (jump_median, jump_p99) = time(true)?;
        Ok(json!({
            "benchmark": "views",
            "mesh_triangles": triangles,
            "fields": fields.len(),
            "image": [width, (width as f64 * manifest.video.height as f64 / manifest.video.width.max(1) as f64).round()],
            "requests": requests,
            "first_request_ms (model decoded and indexed)": first * 1e3,
            "drag (ten rolls a field)": {"median_ms": median, "p99_ms": p99},
            "jump (a random field each request)": {"median_ms": jump_median, "p99_ms": jump_p99},
            "mean_png_bytes": bytes / (2 * requests).max(1),
            "p99_target_ms": 50,
            "meets_target": p99 < 50.0,
        }))
    })();
    let _ = child.kill();
    let _ = child.wait();
    println!("{}", serde_json::to_string_pretty(&outcome?)?);
    Ok(())
}
