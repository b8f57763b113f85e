//! `carina track`: a bronchoscopy video registered as `carina register` does (modes b–e) and the camera followed
//! by Condensation (mode f, beside the product of the densities and the EM-only smoother), with a progress bar;
//! `poses.csv` (each field's pose, spread and measurements used), `modes.csv`, `report.json` and the figures
//! written into a folder, and against a phantom's truth `field_errors.csv` and each mode's recovery from faults.

use std::path::PathBuf;

use anyhow::Context;
use carina_core::evaluation::{distance_figure, error_figure, field_errors};
use carina_core::localisation::{
    default_camera_dynamics, track_registration, AirwayLumen, Fusion, LumenOptions,
    SmootherOptions, TrackingOptions,
};
use carina_core::model_files::output_files::write_to_folder;
use carina_core::model_files::{tracking_files, DynamicsFile, TrackerSettings, TrackingReport};
use carina_core::registration::{FieldOrder, Mode};

use super::register::{prepare, Prepared};

/// What `carina track` is asked.
pub struct TrackArgs {
    pub recording: super::RecordingArgs,
    pub dynamics: Option<PathBuf>,
    pub particles: usize,
    pub seed: u64,
    pub fusion: String,
    pub lumen: bool,
}

/// The time between the video's successive fields, s.
fn field_interval(prepared: &Prepared) -> f64 {
    let times = &prepared.times;
    let frame = if times.len() > 1 {
        (times[times.len() - 1] - times[0]) / (times.len() - 1) as f64
    } else {
        0.04
    };
    let order = FieldOrder::of_probe(&prepared.info.field_order, prepared.info.interlaced);
    frame / order.fields(frame).len() as f64
}

pub fn track(args: &TrackArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let fusion = Fusion::parse(&args.fusion)
        .with_context(|| format!("--fusion {:?} is not sum or product", args.fusion))?;
    if args.particles == 0 {
        anyhow::bail!("--particles 0: the filter needs at least one particle");
    }
    let prepared = prepare(&args.recording)?;
    let interval = field_interval(&prepared);
    // The dynamics are read and checked before any frame is registered.
    let (dynamics, source) = match &args.dynamics {
        Some(path) => {
            let name = path.display().to_string();
            let model = DynamicsFile::read(path)?.camera_model(&name)?;
            let steps = interval * args.recording.every.max(1) as f64 / model.time_step_s;
            if (interval / model.time_step_s - 1.0).abs() > 0.02
                && (steps.round() < 1.0 || (steps / steps.round() - 1.0).abs() > 0.02)
            {
                anyhow::bail!(
                    "{name}: the dynamics step {} s; this video's fields are {interval:.4} s apart (train them at the video's field rate)",
                    model.time_step_s
                );
            }
            (model, name)
        }
        None => (
            default_camera_dynamics(interval),
            "constant velocity (built in)".to_owned(),
        ),
    };
    let (mut registration, stages) = prepared.register(Mode::Refined, args.recording.every)?;
    let options = TrackingOptions {
        particles: args.particles,
        seed: args.seed,
        fusion,
        ..Default::default()
    };
    let lumen = if args.lumen {
        let lumen = AirwayLumen::along(
            &registration,
            &prepared.deformation,
            &LumenOptions::default(),
        )
        .context("--lumen: no field has an EM pose to place the airway's box about")?;
        eprintln!(
            "lumen: the model's wall filled at {} levels of b1, {:.2} mm voxels",
            lumen.levels().len(),
            lumen.voxel_mm()
        );
        Some(lumen)
    } else {
        None
    };
    let track = track_registration(
        &mut registration,
        &dynamics,
        &options,
        &SmootherOptions::default(),
        lumen.as_ref(),
    )
    .context("tracking")?;
    let truth = prepared.truth()?;
    let errors = truth.as_ref().map_or_else(Vec::new, |truth| {
        field_errors(&registration, truth, &prepared.deformation)
    });
    let report = TrackingReport::of(
        &prepared.inputs.video.display().to_string(),
        &registration,
        &track,
        prepared.em_to_ct.clone(),
        TrackerSettings {
            dynamics: source,
            particles: args.particles,
            seed: args.seed,
            fusion: fusion.name().to_owned(),
            lumen: args.lumen,
        },
        started,
        &errors,
    );
    let mut figures = vec![(
        "distance.svg".to_owned(),
        distance_figure(&registration, truth.as_ref(), &errors),
    )];
    if !errors.is_empty() {
        figures.push((
            "errors.svg".to_owned(),
            error_figure(
                &registration,
                &errors,
                &[
                    Mode::Breathing,
                    Mode::Refined,
                    Mode::EmSmoothed,
                    Mode::Fused,
                ],
            ),
        ));
    }
    let out = &args.recording.out;
    write_to_folder(
        out,
        &tracking_files(&track, &registration, &report, &errors, figures),
    )?;
    eprintln!("{stages}");
    println!(
        "tracked {} fields of {} frames ({} ms a field, wall; the filter {:.1} ms) into {} in {:.1} s",
        report.fields,
        report.frames,
        report.ms_per_field.round(),
        report.track.filter_ms_per_field,
        out.display(),
        started.elapsed().as_secs_f64()
    );
    println!(
        "  dynamics: {}; {} particles, densities {}; {} restarts",
        report.tracker.dynamics, args.particles, report.tracker.fusion, report.track.restarts
    );
    for m in &report.modes {
        println!(
            "  ({}) {:<64} position {:.2} mm, airway {:.2} mm, direction {:.2}°, roll {:.1}°, inside lumen {:.1} %",
            m.mode,
            m.description,
            m.position_rmse_mm,
            m.position_rmse_airway_mm,
            m.direction_rmse_deg,
            m.roll_rmse_deg,
            100.0 * m.inside_lumen_fraction
        );
    }
    Ok(())
}
