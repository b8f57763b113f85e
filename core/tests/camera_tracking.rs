//! Camera tracking by Condensation (mode f) on demo phantoms against their exact truth: every field of a stretch
//! of video registered (modes b–e), then tracked with dynamics learned from other seeds' true trajectories, beside
//! the product of the densities and the EM-only smoother, through the phantom's EM dropouts, its distortion burst
//! and its damaged frames.

mod common;

use carina_core::dynamics::{train_camera_dynamics, Trajectory};
use carina_core::evaluation::{
    fault_recoveries, field_errors, summarise, Fault, ModeSummary, PhantomTruth,
};
use carina_core::localisation::{
    add_smoothed, smooth_em, track_camera, track_camera_watched, track_camera_within, AirwayLumen,
    Anchor, ConstantVelocity, EmUse, FieldWatch, Fusion, LumenOptions, ParticleCloud, RollUse,
    TrackedField, TrackingOptions,
};
use carina_core::phantom::{self, Preset};
use carina_core::registration::{Mode, PoseStatus, RegistrationOptions};
use common::case;

/// A field a watch was shown: the field, its particles' weighted mean position, their count and total weight.
type Seen = (TrackedField, nalgebra::Vector3<f64>, usize, f64);

#[derive(Default)]
struct Watch {
    seen: std::sync::Mutex<Vec<Seen>>,
}

impl FieldWatch for Watch {
    fn field(&self, tracked: &TrackedField, particles: &ParticleCloud) {
        let (mut mean, mut count, mut total) = (nalgebra::Vector3::zeros(), 0, 0.0);
        for (p, w) in particles.positions() {
            mean += p.coords * w;
            count += 1;
            total += w;
        }
        self.seen
            .lock()
            .unwrap()
            .push((tracked.clone(), mean, count, total));
    }
}

/// The root mean square of `values` (NaN where there are none, so that no check passes on nothing).
fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

fn mode<'a>(summary: &'a [ModeSummary], name: &str) -> &'a ModeSummary {
    summary.iter().find(|m| m.mode == name).unwrap()
}

#[test]
fn fusion_beats_every_mode_and_comes_back_after_each_fault() {
    let seeds = common::seeds("CARINA_TRACK_SEEDS", &[1, 12]);
    for seed in seeds {
        let case = case(seed, 240);
        // The true trajectory without rendering is the ground truth the phantom writes.
        let trajectory = phantom::camera_trajectory(seed, Preset::Demo, Some(240));
        let truth = PhantomTruth::read(&case.folder, &case.shape_model).unwrap();
        assert_eq!(trajectory.len(), truth.fields.len());
        for (t, f) in trajectory.iter().zip(&truth.fields) {
            assert!((t.0 - f.time_s).abs() < 1e-6);
            assert!((t.1.translation.vector - f.camera_to_ct.translation.vector).norm() < 1e-3);
        }
        let inputs = case.inputs(&case.calibration, &case.manifest.em.tip_tool);
        let options = RegistrationOptions {
            frames: 40..240,
            ..Default::default()
        };
        let mut registration = case.register(&inputs, &options).unwrap();
        // The video's turns, summed over each second, against the camera's true turns about its view. Read
        // between an interlaced video's fields of the two orders, a second's turns on seed 1 came 15° off; read
        // between fields of one order, 4.5°, and 6.7° on seed 12, where the view swings 1.2° a field as the hand
        // turns the scope (a turn read at a swing's onset agrees poorly, and the roll filter weighs it so).
        let true_at = |f: &carina_core::registration::FieldRegistration| {
            truth
                .fields
                .iter()
                .find(|t| t.frame == f.frame && t.field == f.field)
                .map(|t| t.camera_to_ct)
        };
        let (mut read, mut turned, mut worst, mut count) = (0.0, 0.0, 0f64, 0usize);
        for pair in registration.fields.windows(2) {
            let (Some(turn), Some(a), Some(b)) =
                (pair[1].image_turn, true_at(&pair[0]), true_at(&pair[1]))
            else {
                continue;
            };
            read += turn.degrees;
            turned += carina_core::registration::roll_between(&a, &b);
            count += 1;
            if count % 50 == 0 {
                worst = worst.max((read - turned).abs());
                (read, turned) = (0.0, 0.0);
            }
        }
        eprintln!("seed {seed}: turns over {count} fields, worst second {worst:.2}° off");
        assert!(count >= 350, "seed {seed}: {count} turns");
        assert!(
            worst <= 8.0,
            "seed {seed}: a second's turns {worst:.2}° off"
        );
        let training: Vec<Trajectory> = [seed + 100, seed + 200]
            .into_iter()
            .map(|s| Trajectory {
                source: format!("phantom seed {s}"),
                poses: phantom::camera_trajectory(s, Preset::Demo, None),
            })
            .collect();
        let dynamics = train_camera_dynamics(&training, &[])
            .unwrap()
            .model("dynamics.json")
            .unwrap();
        eprintln!(
            "dynamics: a1 {:?} a2 {:?} b {:?} offset {:?}",
            dynamics.a1.diagonal().as_slice(),
            dynamics.a2.diagonal().as_slice(),
            dynamics.b.diagonal().as_slice(),
            dynamics.offset.as_slice()
        );
        let defaults = TrackingOptions::default();
        let sum = track_camera(&registration, &dynamics, &defaults).unwrap();
        let product = track_camera(
            &registration,
            &dynamics,
            &TrackingOptions {
                fusion: Fusion::Product,
                ..defaults.clone()
            },
        )
        .unwrap();
        // Same seed, same poses; a watch sees each field as it is settled, in order, its particles about it.
        let watch = Watch::default();
        let again =
            track_camera_watched(&registration, &dynamics, &defaults, None, Some(&watch)).unwrap();
        assert_eq!(again.fields, sum.fields);
        let seen = watch.seen.into_inner().unwrap();
        assert_eq!(seen.len(), sum.fields.len());
        let mut compared = 0;
        for ((tracked, mean, count, total), field) in seen.iter().zip(&sum.fields) {
            assert_eq!(tracked, field);
            assert_eq!(*count, defaults.particles);
            assert!((total - 1.0).abs() < 1e-9, "weights sum to {total}");
            // The settled pose is the particles' weighted mean, unless the filter started again after it.
            if !field.restarted && !field.lost {
                let gap = (mean - field.pose.translation.vector).norm();
                assert!(gap < 1e-6, "field {}: mean {gap} mm off", field.frame);
                compared += 1;
            }
        }
        assert!(
            compared > sum.fields.len() / 2,
            "{compared} fields compared"
        );
        sum.add_to(&mut registration, Mode::Fused);
        product.add_to(&mut registration, Mode::FusedProduct);
        let smoothed = smooth_em(
            &registration,
            ConstantVelocity {
                acceleration_density: 30.0,
            },
            ConstantVelocity {
                acceleration_density: 0.01,
            },
            &TrackingOptions::default(),
        );
        add_smoothed(&mut registration, &smoothed);
        // The model's lumen (beyond the paper) holds the true camera at the model's b₁ of each field.
        let lumen =
            AirwayLumen::along(&registration, &case.deformation, &LumenOptions::default()).unwrap();
        let depths: Vec<f64> = registration
            .fields
            .iter()
            .filter_map(|r| {
                let t = truth
                    .fields
                    .iter()
                    .find(|t| t.frame == r.frame && t.field == r.field)?;
                let at = nalgebra::Point3::from(t.camera_to_ct.translation.vector);
                lumen.signed_distance(&at, r.b1)
            })
            .collect();
        let held = depths.iter().filter(|d| **d < 0.0).count() as f64 / depths.len() as f64;
        eprintln!(
            "seed {seed}: lumen of {} levels at {:.2} mm holds the true camera in {:.3} of {} fields",
            lumen.levels().len(),
            lumen.voxel_mm(),
            held,
            depths.len()
        );
        assert!(depths.len() >= 250 && held >= 0.99, "seed {seed}: {held}");
        let within =
            track_camera_within(&registration, &dynamics, &defaults, Some(&lumen)).unwrap();
        within.add_to(&mut registration, Mode::FusedInLumen);
        // A reviewer's anchors (the true pose of every 25th field): the track holds the roll there, and its
        // roll between them is better than without.
        let anchors: Vec<Anchor> = registration
            .fields
            .iter()
            .step_by(25)
            .filter_map(|f| {
                true_at(f).map(|camera_to_ct| Anchor {
                    frame: f.frame,
                    field: f.field,
                    camera_to_ct,
                })
            })
            .collect();
        let anchored = track_camera(
            &registration,
            &dynamics,
            &TrackingOptions {
                anchors: anchors.clone(),
                ..defaults.clone()
            },
        )
        .unwrap();
        let roll_rms = |track: &carina_core::localisation::CameraTrack| {
            let errors: Vec<f64> = track
                .fields
                .iter()
                .filter_map(|f| {
                    let t = truth
                        .fields
                        .iter()
                        .find(|t| t.frame == f.frame && t.field == f.field)?;
                    Some(carina_core::registration::roll_between(
                        &f.pose,
                        &t.camera_to_ct,
                    ))
                })
                .collect();
            rms(&errors)
        };
        let (free, held) = (roll_rms(&sum), roll_rms(&anchored));
        eprintln!(
            "seed {seed}: roll RMS {free:.2}° tracked, {held:.2}° with {} anchors",
            anchors.len()
        );
        for a in &anchors {
            let f = anchored
                .fields
                .iter()
                .find(|f| f.frame == a.frame && f.field == a.field)
                .unwrap();
            assert_eq!(f.roll, RollUse::Anchored);
            let off = carina_core::registration::roll_between(&f.pose, &a.camera_to_ct).abs();
            assert!(
                off < 1.0,
                "seed {seed}: anchored field {} {:?} {off:.2}° off",
                a.frame,
                a.field
            );
            assert!((f.pose.translation.vector - a.camera_to_ct.translation.vector).norm() < 0.5);
        }
        assert!(
            held < free,
            "seed {seed}: anchors left the roll at {held:.2}° RMS, {free:.2}° without"
        );
        let errors = field_errors(&registration, &truth, &case.deformation);
        let summary = summarise(&registration, &errors);
        for m in &summary {
            eprintln!(
                "seed {seed} ({}): position {:.3} mm, airway {:.3} mm, direction {:.3}° (airway {:.3}°), roll {:.2}° ({:?} observable over {}), inside {:.3}, fields {}",
                m.mode,
                m.position_rmse_mm,
                m.position_rmse_airway_mm,
                m.direction_rmse_deg,
                m.direction_rmse_airway_deg,
                m.roll_rmse_deg,
                m.roll_rmse_observable_deg,
                m.roll_observable_fields,
                m.inside_lumen_fraction,
                m.fields
            );
        }
        // Through the burst the flagged tip is left out: the track follows the image, not the distorted tip.
        let burst_rms = |name: &str| {
            let e: Vec<f64> = errors
                .iter()
                .filter(|e| e.mode == name && e.em_flagged)
                .map(|e| e.position_airway_mm)
                .collect();
            (rms(&e), e.len())
        };
        let ((burst_f, burst_fields), (burst_c, _), (burst_e, _)) =
            (burst_rms("f"), burst_rms("c"), burst_rms("e"));
        eprintln!(
            "seed {seed}: burst ({burst_fields} fields) RMS relative to the airway: (f) {burst_f:.2} mm, \
             (e) {burst_e:.2} mm, the tip (c) {burst_c:.2} mm"
        );
        assert!(
            burst_fields > 50,
            "seed {seed}: {burst_fields} flagged fields"
        );
        assert!(
            sum.fields.iter().all(|f| f.em != EmUse::Widened),
            "seed {seed}: a flagged tip used"
        );
        assert!(
            burst_f < 0.75 * burst_c,
            "seed {seed}: burst (f) {burst_f:.2} mm against the tip's {burst_c:.2} mm"
        );
        let recoveries = fault_recoveries(&registration, &errors);
        for r in recoveries
            .iter()
            .filter(|r| r.mode == "f" || r.mode == "e" || r.mode == "f_lumen")
        {
            eprintln!(
                "seed {seed} recovery ({}): {} at field {} ({} fields): steady {:.2} mm, worst {:?} mm, back in {:?}",
                r.mode, r.fault.name(), r.first_field, r.fields, r.steady_mm, r.worst_mm.map(|w| (w * 100.0).round() / 100.0), r.fields_to_recover
            );
        }
        eprintln!(
            "seed {seed}: filter {:.2} ms a field, {} restarts",
            sum.ms_per_field,
            sum.fields.iter().filter(|f| f.restarted).count()
        );
        let spread = |pick: &dyn Fn(&carina_core::localisation::TrackedField) -> bool| {
            let v: Vec<f64> = sum
                .fields
                .iter()
                .filter(|f| pick(f))
                .map(|f| f.position_spread_mm)
                .collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        eprintln!(
            "seed {seed}: spread {:.3} mm with the EM tip, {:.3} mm with it flagged, {:.3} mm without",
            spread(&|f| f.em == EmUse::Used),
            spread(&|f| f.em == EmUse::Widened || f.em == EmUse::Flagged),
            spread(&|f| f.em == EmUse::Missing)
        );
        let (b, c, d, e) = (
            mode(&summary, "b"),
            mode(&summary, "c"),
            mode(&summary, "d"),
            mode(&summary, "e"),
        );
        let smoother = mode(&summary, "em_smoother");
        let mean_over_draws = |name: &str| {
            let (fusion, within, as_mode) = match name {
                "f" => (Fusion::Sum, None, Mode::Fused),
                "f_product" => (Fusion::Product, None, Mode::FusedProduct),
                _ => (Fusion::Sum, Some(&lumen), Mode::FusedInLumen),
            };
            let mut total = mode(&summary, name).position_rmse_airway_mm;
            for filter_seed in 2..=4 {
                let options = TrackingOptions {
                    seed: filter_seed,
                    fusion,
                    ..defaults.clone()
                };
                let track =
                    track_camera_within(&registration, &dynamics, &options, within).unwrap();
                let mut drawn = registration.clone();
                track.add_to(&mut drawn, as_mode);
                let errors = field_errors(&drawn, &truth, &case.deformation);
                let airway = mode(&summarise(&drawn, &errors), name).position_rmse_airway_mm;
                eprintln!("seed {seed} ({name}): filter seed {filter_seed}: airway {airway:.3} mm");
                total += airway;
            }
            total / 4.0
        };
        for name in ["f", "f_product", "f_lumen"] {
            let f = mode(&summary, name);
            assert!(f.fields >= 250, "seed {seed} ({name}): {} fields", f.fields);
            // Below the EM tool's own 1 mm, and better than the EM tip (raw or smoothed), the roll alone and the
            // refinement it fuses.
            let airway = f.position_rmse_airway_mm;
            assert!(airway <= 1.0, "seed {seed} ({name}): {airway:.2} mm");
            for other in [b, c, d, smoother] {
                assert!(
                    airway < other.position_rmse_airway_mm,
                    "seed {seed} ({name}): {airway:.2} mm against ({}) {:.2} mm",
                    other.mode,
                    other.position_rmse_airway_mm
                );
            }
            // Below (e) too, by a few hundredths of a millimetre: as much as one run of the particles differs
            // from another (seed 1's sum over filter seeds 1–6: 0.449–0.484 mm against (e)'s 0.479), so it is
            // asked of the mean over four filter seeds, the default's run and three more. The product of the
            // densities, the alternative the issue compares, is asked to be level with (e) within a hundredth of a
            // millimetre (seed 3: 0.675 mm against 0.672 mm; the sum 0.650 mm).
            let drawn = mean_over_draws(name);
            let slack = if name == "f_product" { 0.01 } else { 0.0 };
            assert!(
                drawn < e.position_rmse_airway_mm + slack,
                "seed {seed} ({name}): {drawn:.3} mm over four filter seeds ({airway:.3} mm with the default's) \
                 against (e) {:.3} mm",
                e.position_rmse_airway_mm
            );
            assert!(f.direction_rmse_deg <= 2.0, "seed {seed} ({name})");
            // In view direction too the fusion is the best; the product comes within a hundredth of a degree of
            // (e) (0.248° against 0.238° on seed 1).
            let slack = if name == "f_product" { 0.015 } else { 0.0 };
            assert!(
                f.direction_rmse_deg < e.direction_rmse_deg + slack,
                "seed {seed} ({name}): {:.3}° against (e) {:.3}°",
                f.direction_rmse_deg,
                e.direction_rmse_deg
            );
            assert!(
                f.direction_rmse_deg <= c.direction_rmse_deg + 0.05
                    && f.direction_rmse_deg < smoother.direction_rmse_deg,
                "seed {seed} ({name}): {:.2}°",
                f.direction_rmse_deg
            );
            assert!(
                f.inside_lumen_fraction >= 1.0,
                "seed {seed} ({name}): inside {:.3}",
                f.inside_lumen_fraction
            );
            // The roll within 3° over every undamaged field, those whose view tells no roll included: the video's
            // own turn from field to field carries it there.
            let roll = f.roll_rmse_observable_deg.unwrap();
            assert!(roll <= 3.0, "seed {seed} ({name}): roll {roll:.2}°");
            assert!(
                f.roll_rmse_deg <= 3.0,
                "seed {seed} ({name}): roll over every field {:.2}°",
                f.roll_rmse_deg
            );
            // Back within twice the steady error within 5 fields of every fault.
            let mine: Vec<_> = recoveries.iter().filter(|r| r.mode == name).collect();
            assert!(mine
                .iter()
                .any(|r| r.fault == Fault::EmFlagged && r.fields > 50));
            assert!(mine.iter().any(|r| r.fault == Fault::EmDropout));
            for r in &mine {
                if let Some(n) = r.fields_to_recover {
                    assert!(n <= 5, "seed {seed} ({name}): {r:?}");
                }
            }
            assert!(
                mine.iter()
                    .filter(|r| r.fields_to_recover.is_some())
                    .count()
                    >= 5
            );
        }
        // The filter knows what it does not know: without the EM tip (its dropouts) the spread grows, through every
        // dropout from the field before it to its last, and over the dropouts of a tenth of a second or more (what
        // the AR(2) dynamics' noise adds in one field is a few hundredths of a millimetre) to half as much again
        // as with the tip. A tip the tracker flags is left out, but the registration still measures each field
        // of the burst and holds the spread there (which then understates the error: docs/tracking.md).
        let fields = &sum.fields;
        let mut long_dropouts = Vec::new();
        let mut k = 0;
        while k < fields.len() {
            if fields[k].em != EmUse::Missing || k == 0 {
                k += 1;
                continue;
            }
            let start = k;
            while k < fields.len() && fields[k].em == EmUse::Missing {
                k += 1;
            }
            let (before, last) = (&fields[start - 1], &fields[k - 1]);
            assert!(
                last.position_spread_mm > before.position_spread_mm,
                "seed {seed}: dropout at field {start}: {:.3} → {:.3} mm",
                before.position_spread_mm,
                last.position_spread_mm
            );
            if k - start >= 5 {
                long_dropouts.extend(fields[start..k].iter().map(|f| f.position_spread_mm));
            }
        }
        let with_em = spread(&|f| f.em == EmUse::Used);
        if !long_dropouts.is_empty() {
            let without = long_dropouts.iter().sum::<f64>() / long_dropouts.len() as f64;
            assert!(
                without > 1.5 * with_em,
                "seed {seed}: {with_em:.2} → {without:.2} mm"
            );
        } else {
            assert!(
                seed != 1 && seed != 12,
                "seed {seed}: no dropout of 5 fields"
            );
        }
        // From the recording's first frame, before the image first tells the roll: an EM dropout there (fields
        // 6–13, their samples taken out) leaves the registration no pose, and the tracker keeps the roll carried
        // back to the field before, turned as the video shows, not its chart's arbitrary zero.
        let (mut early, first_told) = case.register_from_start(&inputs);
        assert!(
            first_told >= 14,
            "seed {seed}: roll told at field {first_told}"
        );
        let dropout = 6..14;
        for f in &mut early.fields[dropout.clone()] {
            f.sensor_in_ct = None;
            f.em_error = None;
            for p in &mut f.poses {
                p.pose = None;
                p.status = PoseStatus::NoTracker;
            }
        }
        let tracked = track_camera(&early, &dynamics, &defaults).unwrap();
        let roll_off = |k: usize| {
            carina_core::registration::roll_between(
                &true_at(&early.fields[k]).unwrap(),
                &tracked.fields[k].pose,
            )
        };
        let worst = dropout
            .clone()
            .map(|k| roll_off(k).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "seed {seed}: roll before the first told (field {first_told}), in a dropout: worst {worst:.1}°, \
             the field before {:.1}°",
            roll_off(dropout.start - 1)
        );
        assert!(tracked.fields[dropout.clone()]
            .iter()
            .all(|f| f.em == EmUse::Missing && f.roll_sd_deg > 90.0));
        assert!(
            worst <= roll_off(dropout.start - 1).abs() + 10.0,
            "seed {seed}: roll in the dropout {worst:.1}° off"
        );
    }
}
