//! `track`: camera tracking end to end on a demo phantom (video field in, pose out: the registration's modes
//! b–e and the Condensation filter, both fusions and the EM-only smoother), in fields per second of wall time
//! with the time of each stage; and the filter's step alone at 100, 1 000 and 10 000 particles.

use std::path::Path;
use std::time::Instant;

use nalgebra::{DMatrix, DVector};

pub fn track(dir: &Path, frames: usize) -> anyhow::Result<()> {
    use carina_core::airway_model::{self, PhaseInput, PipelineOptions};
    use carina_core::localisation::{
        default_camera_dynamics, track_camera_within, track_registration, AirwayLumen,
        Condensation, Fusion, LumenOptions, Measurement, SmootherOptions, TrackingOptions,
    };
    use carina_core::model_files::{FiducialRegistration, ShapeModelFile, VersionedJson};
    use carina_core::phantom::{self, Options, Preset};
    use carina_core::progress::Progress;
    use carina_core::registration::{
        register_video, FieldOrder, RegistrationInputs, RegistrationOptions,
    };
    let work = tempfile::Builder::new()
        .prefix("carina-bench-track-")
        .tempdir_in(dir)?;
    let frames = frames.max(20);
    eprintln!("track: the demo phantom, {frames} frames, and its motion model");
    let options = Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    let manifest = phantom::generate(33, Preset::Demo, work.path(), &options, &Progress::none())?;
    let at = |p: &str| work.path().join(p);
    let paths: Vec<_> = manifest.ct_phases.iter().map(|c| at(&c.path)).collect();
    let phases = paths.iter().map(|p| PhaseInput::file(p)).collect();
    let output = airway_model::run(phases, &PipelineOptions::default(), &Progress::none())?;
    let model = work.path().join("model");
    carina_core::model_files::output_files::write_to_folder(&model, &output.files())?;
    let shape_model = ShapeModelFile::read(&model.join("shape_model.json"))?;
    let deformation = carina_core::model_files::DeformationFile::decode(
        "deformation.bin",
        &std::fs::read(model.join("deformation.bin"))?,
        &shape_model.deformation,
    )?;
    let mut log = carina_core::em::read_tracking_log(&at(&manifest.em.tip))?;
    log.tools
        .extend(carina_core::em::read_tracking_log(&at(&manifest.em.reference))?.tools);
    let calibration = carina_core::camera::read_calibration(&at(&manifest.calibration.camera))?;
    let fiducials = FiducialRegistration::read(&at(&manifest.calibration.registration))?;
    let video = at(&manifest.video.path);
    let times = carina_core::video::frame_times(&video)?;
    let inputs = RegistrationInputs {
        calibration: &calibration,
        fg_to_ct: fiducials.register()?.from_to,
        log: &log,
        tip_tool: &manifest.em.tip_tool,
        reference_tool: Some(&manifest.em.reference_tool),
        clock_offset_s: carina_core::em::starting_together(&log, &times),
        shape_model: &shape_model,
        deformation: &deformation,
        frame_times: &times,
        field_order: FieldOrder::TopFirst,
    };
    let first = 40.min(frames - 10);
    let registration_options = RegistrationOptions {
        frames: first..frames,
        ..Default::default()
    };
    let size = (manifest.video.width as u32, manifest.video.height as u32);
    eprintln!("track: frames {first}..{frames}, every field");
    let started = Instant::now();
    let mut stream = carina_core::video::frame_stream(&video, &times, first, frames, size)?;
    let mut registration = register_video(
        &inputs,
        &mut stream,
        &registration_options,
        &Progress::none(),
    )?;
    let registration_s = started.elapsed().as_secs_f64();
    let dynamics = default_camera_dynamics(0.02);
    let started = Instant::now();
    let track = track_registration(
        &mut registration,
        &dynamics,
        &TrackingOptions::default(),
        &SmootherOptions::default(),
        None,
    )?;
    let tracking_s = started.elapsed().as_secs_f64();
    // The lumen option (mode f_lumen) apart: filling the model's wall once, then its own filter run.
    let started = Instant::now();
    let lumen = AirwayLumen::along(&registration, &deformation, &LumenOptions::default())
        .ok_or_else(|| anyhow::anyhow!("no field has an EM pose"))?;
    let lumen_build_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    track_camera_within(
        &registration,
        &dynamics,
        &TrackingOptions::default(),
        Some(&lumen),
    )?;
    let lumen_filter_s = started.elapsed().as_secs_f64();
    // The same registration without the turn between fields read from the video, for what that reading costs.
    let started = Instant::now();
    let mut stream = carina_core::video::frame_stream(&video, &times, first, frames, size)?;
    register_video(
        &inputs,
        &mut stream,
        &RegistrationOptions {
            image_turn: None,
            ..registration_options.clone()
        },
        &Progress::none(),
    )?;
    let unturned_s = started.elapsed().as_secs_f64();
    // And without the lens's place searched at each roll, for what that search costs.
    let started = Instant::now();
    let mut stream = carina_core::video::frame_stream(&video, &times, first, frames, size)?;
    let mut at_tip = registration_options.clone();
    at_tip.roll.lateral_mm = 0.0;
    register_video(&inputs, &mut stream, &at_tip, &Progress::none())?;
    let at_tip_s = started.elapsed().as_secs_f64();
    let fields = registration.fields.len().max(1) as f64;
    let roll_ms: f64 = registration.fields.iter().map(|f| f.roll_ms).sum();
    let refine_ms: f64 = registration.fields.iter().map(|f| f.refine_ms).sum();
    // The filter's step alone: two 5-DoF measurements a step, as the tracker weighs them.
    let mut steps = Vec::new();
    for particles in [100usize, 1000, 10_000] {
        let start = DVector::from_vec(vec![10.0, -20.0, 130.0, 0.0, 0.0]);
        let spread = DVector::from_vec(vec![1.0, 1.0, 1.0, 0.02, 0.02]);
        let mut filter = Condensation::new(dynamics.clone(), particles, &start, &spread, 7);
        let measurement = |offset: f64, sd: f64| Measurement {
            components: vec![0, 1, 2, 3, 4],
            value: &start + DVector::from_element(5, offset * 0.01),
            covariance: DMatrix::from_diagonal(&DVector::from_vec(vec![
                sd * sd,
                sd * sd,
                sd * sd,
                1e-5,
                1e-5,
            ])),
        };
        let n = if particles >= 10_000 { 50 } else { 300 };
        let started = Instant::now();
        for k in 0..n {
            let z = [measurement(k as f64, 0.6), measurement(k as f64, 0.3)];
            filter.step(&z, Fusion::Sum)?;
        }
        let ms = 1e3 * started.elapsed().as_secs_f64() / n as f64;
        steps.push(serde_json::json!({"particles": particles, "ms_per_step": ms}));
    }
    let total_s = registration_s + tracking_s;
    let report = serde_json::json!({
        "bench": "track",
        "threads": rayon::current_num_threads(),
        "fields": registration.fields.len(),
        "fields_per_s": fields / total_s,
        "wall_ms_per_field": {
            "registration": registration_s * 1e3 / fields,
            "tracking": tracking_s * 1e3 / fields,
            "total": total_s * 1e3 / fields,
            "registration without the turn between fields": unturned_s * 1e3 / fields,
            "registration without the lens's place searched": at_tip_s * 1e3 / fields,
        },
        "one_core_ms_per_field": {
            "shading_and_roll": roll_ms / fields,
            "refinement": refine_ms / fields,
            "filter (one fusion)": track.ms_per_field,
        },
        "lumen": {
            "levels": lumen.levels().len(),
            "voxel_mm": lumen.voxel_mm(),
            "build_s": lumen_build_s,
            "filter_ms_per_field (one core)": lumen_filter_s * 1e3 / fields,
        },
        "particles": TrackingOptions::default().particles,
        "filter_step": steps,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
