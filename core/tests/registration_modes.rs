//! The per-field registration of the paper's Fig. 2, modes (b)–(e), on demo phantoms against their exact truth:
//! the phantom's video, EM logs, calibration and fiducials, and a motion model built from its CT phases by the
//! airway pipeline, as `carina register` runs them.

use carina_core::evaluation::{field_errors, summarise, ModeSummary, PhantomTruth};
use carina_core::model_files::{parse_poses_csv, pose_rows, write_poses_csv};
use carina_core::registration::{
    register_breathing_path, register_path, target_error_rms, CentreLines, IcpOptions, Mode,
    RegistrationError, RegistrationOptions,
};

mod common;

use common::case;

fn mode<'a>(summary: &'a [ModeSummary], name: &str) -> &'a ModeSummary {
    summary.iter().find(|m| m.mode == name).unwrap()
}

#[test]
fn every_mode_improves_on_the_one_before_against_the_truth() {
    let seeds = common::seeds("CARINA_REGISTRATION_SEEDS", &[1, 12]);
    let cases: Vec<_> = seeds.iter().map(|&s| (s, case(s, 200))).collect();
    for (seed, case) in &cases {
        let seed = *seed;
        let inputs = case.inputs(&case.calibration, &case.manifest.em.tip_tool);
        let options = RegistrationOptions {
            frames: 40..200,
            ..Default::default()
        };
        let registration = case.register(&inputs, &options).unwrap();
        assert_eq!(registration.fields.len(), 2 * 160);
        let truth = PhantomTruth::read(&case.folder, &case.shape_model).unwrap();
        let errors = field_errors(&registration, &truth, &case.deformation);
        assert_eq!(
            errors.len(),
            4 * registration.fields.len()
                - 4 * registration
                    .fields
                    .iter()
                    .filter(|f| f.poses[0].pose.is_none())
                    .count()
        );
        let summary = summarise(&registration, &errors);
        for m in &summary {
            eprintln!("seed {seed}: {m:?}");
        }
        let (b, c, d, e) = (
            mode(&summary, "b"),
            mode(&summary, "c"),
            mode(&summary, "d"),
            mode(&summary, "e"),
        );
        // The breathing airway: b's camera drifts against the anatomy, c's follows it.
        assert!(
            b.position_rmse_airway_mm > c.position_rmse_airway_mm + 0.3,
            "seed {seed}: b {:.2} mm, c {:.2} mm relative to the airway",
            b.position_rmse_airway_mm,
            c.position_rmse_airway_mm
        );
        assert!(
            c.inside_lumen_fraction >= 0.99,
            "seed {seed}: c inside {:.3}",
            c.inside_lumen_fraction
        );
        // The roll, from the image, where it can tell it; with it the lens (off the coil's axis) is put on its side.
        let roll = d.roll_rmse_observable_deg.unwrap();
        assert!(
            d.roll_observable_fields >= 20,
            "seed {seed}: {} fields",
            d.roll_observable_fields
        );
        assert!(roll <= 10.0, "seed {seed}: roll RMS {roll:.1}°");
        assert!(
            d.roll_rmse_deg <= 5.0,
            "seed {seed}: roll RMS {:.1}° over every undamaged field",
            d.roll_rmse_deg
        );
        // No field takes the mirror of its roll: a bronchus seen down its lumen looks alike half a turn round,
        // and a faint field after a long gap (the distortion burst) once took the mirror peak (seed 3, frame 175).
        for error in errors
            .iter()
            .filter(|e| e.mode == "d" && !e.damaged && !e.em_flagged)
        {
            assert!(
                error.roll_deg.abs() < 90.0,
                "seed {seed}: frame {} {} roll {:.0}° off",
                error.frame,
                error.field,
                error.roll_deg
            );
        }
        assert!(d.position_rmse_mm < c.position_rmse_mm, "seed {seed}");
        // The 6-DoF refinement: closer to the airway than the EM sensor, the view axis no worse.
        assert!(
            e.position_rmse_airway_mm < c.position_rmse_airway_mm,
            "seed {seed}: e {:.2} mm, c {:.2} mm",
            e.position_rmse_airway_mm,
            c.position_rmse_airway_mm
        );
        assert!(
            e.direction_rmse_deg <= c.direction_rmse_deg + 0.15,
            "seed {seed}"
        );
        // Every damaged field in the range is refused by the image.
        for f in &registration.fields {
            let damaged = truth
                .fields
                .iter()
                .any(|t| t.frame == f.frame && t.field == f.field && t.damage.is_some());
            if damaged {
                assert!(
                    f.quality.and_then(|q| q.refusal).is_some(),
                    "seed {seed}: damaged frame {} accepted",
                    f.frame
                );
            }
        }
        // From the first frame: the fields before the first whose image tells the roll are refined from the roll
        // carried back to them, not from the tracker's own (arbitrary) one turned afterwards, which turned the
        // refinement's correction of the EM tip with it (1.8 mm from the airway against the tip's 1.4 on seed 1).
        let (from_start, first_told) = case.register_from_start(&inputs);
        let before: Vec<(usize, &str)> = from_start.fields[..first_told]
            .iter()
            .map(|f| (f.frame, f.field.name()))
            .collect();
        let early = field_errors(&from_start, &truth, &case.deformation);
        let rms = |mode: &str| {
            let e: Vec<f64> = early
                .iter()
                .filter(|e| e.mode == mode && !e.damaged && !e.em_flagged)
                .filter(|e| before.contains(&(e.frame, e.field.as_str())))
                .map(|e| e.position_airway_mm)
                .collect();
            (
                (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt(),
                e.len(),
            )
        };
        let ((c_early, n), (d_early, _), (e_early, _)) = (rms("c"), rms("d"), rms("e"));
        eprintln!(
            "seed {seed}: {n} fields before the first told roll: c {c_early:.2}, d {d_early:.2}, e {e_early:.2} mm"
        );
        assert!(
            n >= 10,
            "seed {seed}: {n} fields before the first told roll"
        );
        assert!(
            e_early < d_early && e_early < c_early,
            "seed {seed}: before the first told roll e {e_early:.2} mm, d {d_early:.2}, c {c_early:.2}"
        );
        // poses.csv reads back: one row per field and mode.
        let text = write_poses_csv(&pose_rows(&registration));
        let rows = parse_poses_csv("poses.csv", &text).unwrap();
        assert_eq!(rows.len(), 4 * registration.fields.len());
        assert!(rows
            .iter()
            .all(|r| r.mode == Mode::parse(r.mode.name()).unwrap()));
    }
    // EM ↔ CT from the fiducials, at the model's points.
    for (seed, case) in &cases {
        let truth = case.fiducials.true_fg_to_ct().unwrap();
        let targets = case.shape_model.mean_points();
        let fiducial = target_error_rms(
            &case.fiducials.register().unwrap().from_to,
            &truth,
            &targets,
        );
        eprintln!("seed {seed}: fiducial TRE {fiducial:.2} mm");
        assert!(
            fiducial <= 1.0,
            "seed {seed}: fiducial TRE {fiducial:.2} mm"
        );
    }
    // A model of another subject, whose CT put its airway elsewhere in the scanner: the tracked tip lies outside
    // it. (The check is geometric: the phantom's seeds grow the same tree to within a millimetre or two where a
    // recording runs, and another seed's model may rightly fit.)
    let one = &cases[0].1;
    let mut elsewhere = one.deformation.clone();
    for v in &mut elsewhere.vertices {
        v[0] += 25.0;
    }
    let mut inputs = one.inputs(&one.calibration, &one.manifest.em.tip_tool);
    inputs.deformation = &elsewhere;
    let options = RegistrationOptions {
        up_to: Mode::Breathing,
        ..Default::default()
    };
    let e = one.register(&inputs, &options).unwrap_err();
    assert!(matches!(e, RegistrationError::ModelMismatch { .. }), "{e}");
    assert!(e.to_string().contains("another subject"), "{e}");
}

#[test]
fn bad_inputs_are_refused_before_any_frame_is_registered() {
    let case = case(3, 60);
    let options = RegistrationOptions {
        frames: 0..60,
        every: 10,
        up_to: Mode::Roll,
        ..Default::default()
    };
    // A calibration without the hand-eye transform.
    let mut bare = case.calibration.clone();
    bare.sensor_to_camera = None;
    let inputs = case.inputs(&bare, &case.manifest.em.tip_tool);
    let e = case.register(&inputs, &options).unwrap_err();
    assert!(matches!(e, RegistrationError::NoHandEye), "{e}");
    assert!(e.to_string().contains("sensor_to_camera"), "{e}");
    // An EM log without the tip tool.
    let inputs = case.inputs(&case.calibration, "Tip 6DOF s/n:OTHER");
    let e = case.register(&inputs, &options).unwrap_err();
    assert!(matches!(e, RegistrationError::NoTipTool { .. }), "{e}");
    assert!(e.to_string().contains("Tip 5DOF s/n:CARINA-T"), "{e}");
    // A recording whose clock does not meet the video's.
    let mut inputs = case.inputs(&case.calibration, &case.manifest.em.tip_tool);
    inputs.clock_offset_s += 3600.0;
    let e = case.register(&inputs, &options).unwrap_err();
    assert!(matches!(e, RegistrationError::NoOverlap { .. }), "{e}");
    // The right inputs register.
    let inputs = case.inputs(&case.calibration, &case.manifest.em.tip_tool);
    assert_eq!(case.register(&inputs, &options).unwrap().fields.len(), 12);
}

/// Without fiducials: a whole recording's tracked path (the demo phantom's, down five generations and back) fitted
/// to the model's centre lines.
#[test]
fn the_tracked_path_finds_the_airway_without_fiducials() {
    // The tracked path fitted to the model's centre lines (ICP), each sample to the lines of the airway at its
    // instant's b₁ (from the reference sensor), from a start 8 mm and 6° off.
    for (seed, case) in [(1u64, case(1, 600)), (12, case(12, 600))] {
        let case = &case;
        let truth = case.fiducials.true_fg_to_ct().unwrap();
        let tip = case.log.find_tool(&case.manifest.em.tip_tool).unwrap();
        let path: Vec<_> = tip
            .samples
            .iter()
            .filter(|s| s.is_valid() && s.error.is_some_and(|e| e < 2.0))
            .step_by(4)
            .map(|s| (s.time, nalgebra::Point3::from(s.position), s.axis()))
            .collect();
        let reference: Vec<_> = case
            .log
            .find_tool(&case.manifest.em.reference_tool)
            .unwrap()
            .samples
            .iter()
            .filter(|s| s.is_valid())
            .map(|s| (s.time, nalgebra::Point3::from(s.position)))
            .collect();
        let start = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(5.0, -4.0, 4.5),
            nalgebra::UnitQuaternion::from_euler_angles(0.06, -0.05, 0.07),
        ) * truth;
        let options = IcpOptions::default();
        let fit = register_breathing_path(&path, &reference, &case.shape_model, &start, &options)
            .unwrap();
        let targets = case.shape_model.mean_points();
        let tre = target_error_rms(&fit.fg_to_ct, &truth, &targets);
        let before = target_error_rms(&start, &truth, &targets);
        // Against the mean shape alone the breath is left in the pairs.
        let plain: Vec<_> = path.iter().map(|s| (s.1, s.2)).collect();
        let lines = CentreLines::of_shape_model(&case.shape_model);
        let rigid = register_path(&plain, &lines, &start, &options).unwrap();
        let rigid_tre = target_error_rms(&rigid.fg_to_ct, &truth, &targets);
        eprintln!(
            "seed {seed}: centre-line ICP TRE {tre:.2} mm (from {before:.2} mm; {rigid_tre:.2} mm against the mean shape), residual {:.2} mm, {} iterations",
            fit.residual_rms_mm, fit.iterations
        );
        assert!(
            tre <= 3.0,
            "seed {seed}: ICP TRE {tre:.2} mm from {before:.2} mm"
        );
        assert!(
            tre < rigid_tre,
            "seed {seed}: {tre:.2} mm, {rigid_tre:.2} mm without the breath"
        );
    }
}

/// A recording registered and tracked in pools of 1, 2 and 8 threads gives the same poses, bit for bit: what a
/// job in the server (a worker's share of the cores), the command line on a laptop and a many-core machine
/// compute agrees. Seed 33's frames 40–50 hold views whose roll carrier has more points than one thread's share
/// of eight: a splat split by the pool's size would keep other points there, and the poses would differ from
/// frame 45 on.
#[test]
fn a_recording_registers_and_tracks_alike_on_any_number_of_cores() {
    use carina_core::localisation::{default_camera_dynamics, track_camera, TrackingOptions};
    let case = case(33, 50);
    let inputs = case.inputs(&case.calibration, &case.manifest.em.tip_tool);
    let options = RegistrationOptions {
        frames: 40..50,
        ..Default::default()
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut registration = case.register(&inputs, &options).unwrap();
            let dynamics = default_camera_dynamics(0.02);
            let mut track =
                track_camera(&registration, &dynamics, &TrackingOptions::default()).unwrap();
            // Only the timings may differ.
            registration.ms_per_field = 0.0;
            for f in &mut registration.fields {
                (f.roll_ms, f.refine_ms) = (0.0, 0.0);
            }
            track.ms_per_field = 0.0;
            (registration, track)
        })
    };
    let (registration, track) = run(1);
    assert_eq!(registration.fields.len(), 20);
    assert!(registration
        .fields
        .iter()
        .any(|f| f.pose(Mode::Refined).and_then(|p| p.pose).is_some()));
    for threads in [2, 8] {
        let (other_registration, other_track) = run(threads);
        for (a, b) in registration.fields.iter().zip(&other_registration.fields) {
            assert_eq!(a, b, "{threads} threads: frame {} {:?}", a.frame, a.field);
        }
        assert_eq!(other_registration, registration, "{threads} threads");
        assert_eq!(other_track.fields, track.fields, "{threads} threads");
    }
}
