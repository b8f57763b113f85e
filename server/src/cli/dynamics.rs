//! `carina dynamics train`: the camera's AR(2) dynamics learned from trajectories (a phantom's ground truth, or a
//! registration's poses in one mode), written as `dynamics.json`.

use std::path::Path;

use anyhow::Context;
use carina_core::dynamics::{train_camera_dynamics, Trajectory};
use carina_core::model_files::output_files::write_to_folder;
use carina_core::model_files::{
    read_field_truth, read_poses_csv, PhantomManifest, VersionedJson, FIELD_TRUTH_HEADER,
};
use carina_core::registration::Mode;

/// Trains on `sequences`, measures on `held_out`, and writes the file `out`.
pub fn train(
    sequences: &[std::path::PathBuf],
    held_out: &[std::path::PathBuf],
    mode: &str,
    out: &Path,
) -> anyhow::Result<()> {
    let mode = Mode::parse(mode).with_context(|| {
        format!("--mode {mode:?}: give b, c, d or e (the poses of a registration to learn from)")
    })?;
    let read = |paths: &[std::path::PathBuf]| -> anyhow::Result<Vec<Trajectory>> {
        paths.iter().map(|p| trajectory(p, mode)).collect()
    };
    let (training, held) = (read(sequences)?, read(held_out)?);
    let file = train_camera_dynamics(&training, &held).context("the dynamics cannot be learned")?;
    let name = out
        .file_name()
        .and_then(|n| n.to_str())
        .with_context(|| format!("--out {}: not a file name", out.display()))?;
    let folder = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    write_to_folder(folder, &[file.output(name)])?;
    println!(
        "{}: AR(2) over {} steps of {:.4} s from {} sequence(s){}",
        out.display(),
        file.training.steps,
        file.time_step_s,
        file.training.sources.len(),
        file.held_out.as_ref().map_or(String::new(), |h| format!(
            "; held out: {:.3} nats a step over {} steps",
            h.log_likelihood_per_step, h.steps
        ))
    );
    for o in &file.oscillators {
        println!(
            "  {:<16} {:>7.3} Hz, damped {:>7.3}/s",
            o.component, o.frequency_hz, o.damping_per_s
        );
    }
    Ok(())
}

/// `SEED` or `SEED:PRESET`: the true camera trajectory of the phantom `carina phantom --seed SEED` would make,
/// computed without rendering it.
fn phantom_trajectory(text: &str) -> anyhow::Result<Trajectory> {
    let (seed, preset) = text.split_once(':').unwrap_or((text, "demo"));
    let seed: u64 = seed.trim().parse().with_context(|| {
        format!(
            "phantom:{text}: {seed:?} is not a seed (write phantom:SEED or phantom:SEED:PRESET)"
        )
    })?;
    let preset = carina_core::phantom::Preset::parse(preset.trim()).with_context(|| {
        format!("phantom:{text}: {preset:?} is not a phantom preset (demo or paper)")
    })?;
    Ok(Trajectory {
        source: format!("phantom seed {seed} ({})", preset.name()),
        poses: carina_core::phantom::camera_trajectory(seed, preset, None),
    })
}

/// The camera's trajectory in the file at `path` (or `phantom:SEED`, a phantom's truth without its files): a phantom's `manifest.json` (its ground truth), a ground-truth
/// `frames.csv`, or a registration's `poses.csv` (the fields of `mode` that have a pose).
fn trajectory(path: &Path, mode: Mode) -> anyhow::Result<Trajectory> {
    let source = path.display().to_string();
    if let Some(phantom) = source.strip_prefix("phantom:") {
        return phantom_trajectory(phantom);
    }
    // The first line says which kind of file it is; the reader then reads it whole.
    let mut first_line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(
            std::fs::File::open(path).with_context(|| format!("{source}: cannot be read"))?,
        ),
        &mut first_line,
    )
    .with_context(|| format!("{source}: cannot be read"))?;
    let first_line = first_line.trim();
    let truth = if first_line.starts_with('{') {
        let manifest = PhantomManifest::read(path)?;
        let folder = path.parent().unwrap_or(Path::new("."));
        Some(folder.join(&manifest.ground_truth.frames))
    } else {
        (first_line == FIELD_TRUTH_HEADER).then(|| path.to_owned())
    };
    let mut poses: Vec<(f64, nalgebra::Isometry3<f64>)> = if let Some(truth) = truth {
        read_field_truth(&truth)?
            .into_iter()
            .map(|f| (f.time_s, f.camera_to_ct))
            .collect()
    } else if first_line.starts_with("frame,field,time_s,mode,") {
        read_poses_csv(path)?
            .into_iter()
            .filter(|p| p.mode == mode && p.status != "no_tracker")
            .filter_map(|p| p.camera_to_ct.map(|pose| (p.time_s, pose)))
            .collect()
    } else {
        anyhow::bail!(
            "{source}: neither a phantom's manifest.json, a ground-truth frames.csv nor a registration's poses.csv"
        );
    };
    if poses.len() < 3 {
        anyhow::bail!(
            "{source}: {} camera pose(s){}; a trajectory needs at least three",
            poses.len(),
            if first_line.starts_with("frame,field,time_s,mode,") {
                format!(" in mode {}", mode.name())
            } else {
                String::new()
            }
        );
    }
    poses.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(Trajectory { source, poses })
}
