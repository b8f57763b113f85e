//! `carina airway` and `carina model`: the airway pipeline ([`carina_core::airway_model::run`]) on files, with a
//! progress bar, its outputs written into a folder.

use std::path::{Path, PathBuf};

use carina_core::airway_model::{self, ModelOptions, PhaseInput, PipelineOptions};
use carina_core::model_files::output_files::write_to_folder;
use carina_core::progress::Progress;
use carina_core::segmentation::MaskLabels;

use super::progress_bar::TerminalProgress;

/// `--seed x,y,z`: three numbers or a clear error.
pub fn seed_point(seed: &Option<Vec<f64>>) -> anyhow::Result<Option<[f64; 3]>> {
    seed.as_ref()
        .map(|v| {
            <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
                anyhow::anyhow!(
                    "--seed takes three numbers, x,y,z in LPS mm; got {}",
                    v.len()
                )
            })
        })
        .transpose()
}

fn run_pipeline(
    paths: &[PathBuf],
    options: &PipelineOptions<'_>,
    out: &Path,
) -> anyhow::Result<airway_model::PipelineOutput> {
    let bar = TerminalProgress::new(28);
    let output = airway_model::run(
        paths.iter().map(|p| PhaseInput::file(p)).collect(),
        options,
        &Progress::new(&bar),
    );
    bar.finish();
    let output = output?;
    write_to_folder(out, &output.files())?;
    Ok(output)
}

/// Stages 1–4 on one CT, or on a ready-made mask (`mask`: which of its voxels are airway).
pub fn airway(
    path: &Path,
    mask: Option<MaskLabels<'_>>,
    out: &Path,
    seed: Option<[f64; 3]>,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let mut options = PipelineOptions {
        mask,
        ..Default::default()
    };
    options.airway.segmentation.seed_at = seed;
    let output = run_pipeline(&[path.to_owned()], &options, out)?;
    let r = &output.phases[0].report;
    println!(
        "airway: {:.1} ml, {} branches, {} bifurcations, {:.0} mm of centre line, mesh {} triangles ({}); written to {} in {:.1} s",
        r.segmentation.volume_ml,
        r.skeleton.branches,
        r.skeleton.bifurcations.len(),
        r.skeleton.total_length_mm,
        r.mesh.topology.triangles,
        if r.mesh.topology.watertight { "watertight" } else { "NOT watertight" },
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The motion model over two or more CT phases of one subject.
pub fn model(
    paths: &[PathBuf],
    out: &Path,
    reference: usize,
    seed: Option<[f64; 3]>,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    if paths.len() < 2 {
        anyhow::bail!("a motion model needs two CT phases or more");
    }
    let mut options = PipelineOptions {
        model: ModelOptions {
            reference,
            ..Default::default()
        },
        ..Default::default()
    };
    options.airway.segmentation.seed_at = seed;
    let output = run_pipeline(paths, &options, out)?;
    let Some(built) = &output.model else {
        anyhow::bail!("no model was built");
    };
    let r = &built.report;
    println!(
        "model: {} phases, {} points, first mode {:.1} % of the variance, generalisation {:.2} mm, {} branches matched, {} dropped; written to {} in {:.1} s",
        r.phases,
        r.points,
        100.0 * r.modes.first().map_or(0.0, |m| m.explained),
        r.generalisation_mm.unwrap_or(f64::NAN),
        r.correspondence.branches_matched,
        r.correspondence.branches_dropped,
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
