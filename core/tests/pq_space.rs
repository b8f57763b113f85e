//! pq-space from the phantom's video (H.264, interlaced, through its wide-angle lens) against the exact wall of
//! the phantom at each field's true pose and breathing phase.

use carina_core::model_files::{read_field_truth, FieldTruth, PhantomManifest};
use carina_core::phantom::{self, airway_geometry::AirwayGeometry, bronchoscope_render, Options};
use carina_core::progress::Progress;
use carina_core::registration::similarity::all_measures;
use carina_core::registration::{
    FieldParity, FieldPyramid, PqField, SensorResponse, ShadingModel, VideoField,
};
use carina_core::render::{LensLight, RenderScene};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A generated demo phantom and what the registration reads of it.
struct Seeded {
    _dir: tempfile::TempDir,
    calibration: carina_core::camera::CameraCalibration,
    truth: Vec<FieldTruth>,
    video: std::path::PathBuf,
    times: Vec<f64>,
    tree: phantom::airway_tree::AirwayTree,
    breathing: phantom::breathing::BreathingField,
}

fn phantom_of(seed: u64, frames: usize) -> Seeded {
    let dir = tempfile::tempdir().unwrap();
    let options = Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    let manifest: PhantomManifest = phantom::generate(
        seed,
        phantom::Preset::Demo,
        dir.path(),
        &options,
        &Progress::none(),
    )
    .unwrap();
    let at = |p: &str| dir.path().join(p);
    let video = at(&manifest.video.path);
    let tree = phantom::airway_tree(seed, &phantom::Spec::of(phantom::Preset::Demo));
    Seeded {
        calibration: carina_core::camera::read_calibration(&at(&manifest.calibration.camera))
            .unwrap(),
        truth: read_field_truth(&at(&manifest.ground_truth.frames)).unwrap(),
        times: carina_core::video::frame_times(&video).unwrap(),
        video,
        breathing: phantom::breathing_field(&tree),
        tree,
        _dir: dir,
    }
}

impl Seeded {
    fn frame(&self, row: &FieldTruth) -> image::RgbImage {
        carina_core::video::frame_rgb(&self.video, &self.times, row.frame, None).unwrap()
    }

    /// The field of `row` at the given widths, coarse first.
    fn pyramid(&self, row: &FieldTruth, widths: &[usize]) -> FieldPyramid {
        FieldPyramid::from_frame(
            &self.frame(row),
            row.field,
            &self.calibration,
            widths,
            &SensorResponse::default(),
            &ShadingModel::default(),
        )
    }

    fn geometry(&self, row: &FieldTruth) -> AirwayGeometry {
        AirwayGeometry::at(&self.tree, &self.breathing, row.b1)
    }

    /// The true phase's wall around the camera, meshed from the phantom's exact lumen distance.
    fn true_wall(&self, row: &FieldTruth) -> RenderScene {
        RenderScene::new(self.geometry(row).wall_mesh_near(&eye_of(row), 36.0, 0.6))
    }

    /// How far the camera is from the end of its branch (the next bifurcation), mm.
    fn to_bifurcation(&self, row: &FieldTruth) -> f64 {
        (self.tree.branches[row.branch].end - eye_of(row)).norm()
    }
}

fn eye_of(row: &FieldTruth) -> nalgebra::Point3<f64> {
    nalgebra::Point3::from(row.camera_to_ct.translation.vector)
}

/// The angle, in degrees, between each weighted pixel's video normal and the phantom's true wall normal.
fn normal_errors(
    pq: &PqField,
    field: &VideoField,
    truth: &FieldTruth,
    geometry: &AirwayGeometry,
    least_weight: f32,
) -> Vec<f64> {
    let pose = truth.camera_to_ct;
    let eye = nalgebra::Point3::from(pose.translation.vector);
    let candidates = bronchoscope_render::visible_capsules(geometry, &eye);
    let mut errors = Vec::new();
    for k in 0..pq.weight.len() {
        if pq.weight[k] < least_weight {
            continue;
        }
        let ray = field.camera.ray(k % pq.width, k / pq.width).normalize();
        let Some(hit) =
            bronchoscope_render::wall_hit(geometry, &candidates, &eye, &(pose.rotation * ray))
        else {
            continue;
        };
        let facing: Vector3<f64> = pose.rotation.inverse() * -hit.outward;
        errors.push(
            pq.normal(k)
                .dot(&facing)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees(),
        );
    }
    errors
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

#[test]
fn video_pq_agrees_with_the_true_wall_and_damaged_fields_are_refused() {
    for seed in [5u64, 23] {
        let phantom = phantom_of(seed, 16);
        let truth = &phantom.truth;
        assert_eq!(truth.len(), 32);
        let mut all = Vec::new();
        let mut damaged = 0;
        for row in truth {
            let pyramid = phantom.pyramid(row, &[120]);
            let (field, shaded) = pyramid.finest().unwrap();
            let q = shaded.quality;
            eprintln!(
                "seed {seed} frame {} {} {:?}: saturated {:.3} specular {:.3} sharpness {:.4} weighted {:.2} score {:.2} refusal {:?}",
                row.frame, row.field.name(), row.damage, q.saturated, q.specular, q.sharpness, q.weighted, q.score, q.refusal
            );
            // Every damaged field is refused, and no undamaged one.
            assert_eq!(
                q.refusal.is_some(),
                row.damage.is_some(),
                "seed {seed} frame {} {}: {:?} refused for {:?}",
                row.frame,
                row.field.name(),
                row.damage,
                q.refusal
            );
            if row.damage.is_some() {
                damaged += 1;
                continue;
            }
            let pq = &shaded.pq;
            let mut errors = normal_errors(pq, field, row, &phantom.geometry(row), 0.5);
            let m = median(&mut errors);
            assert!(m <= 15.0, "seed {seed} frame {}: median {m:.1}°", row.frame);
            eprintln!(
                "seed {seed} frame {} {}: {} weighted pixels, median {m:.1}°, mean weight {:.2}",
                row.frame,
                row.field.name(),
                errors.len(),
                pq.mean_weight()
            );
            assert!(row.field != FieldParity::Whole);
            all.extend(errors);
        }
        assert!(damaged >= 4, "seed {seed}: {damaged} damaged fields seen");
        let m = median(&mut all);
        eprintln!("seed {seed}: median {m:.1}° over {} pixels", all.len());
        assert!(m <= 15.0, "seed {seed}: median angle {m:.1}°");
    }
}

#[test]
fn the_true_pose_is_where_the_render_agrees_with_the_video_best() {
    let phantom = phantom_of(31, 100);
    let truth = &phantom.truth;
    let measures = all_measures();
    let mut checked = 0;
    for row in truth.iter().filter(|r| r.damage.is_none()).step_by(14) {
        let pyramid = phantom.pyramid(row, &[120]);
        let level = pyramid.search_levels()[0];
        let (field, observed) = (level.observed.video, level.observed);
        let scene = phantom.true_wall(row);
        let score = |pose: &Isometry3<f64>| {
            let render = scene.render(&field.camera, pose, &LensLight::default(), 200.0);
            measures
                .iter()
                .map(|m| m.score(&observed, &render))
                .collect::<Vec<_>>()
        };
        let at_truth = score(&row.camera_to_ct);
        // Two millimetres along each camera axis, five degrees about each.
        let mut moved = Vec::new();
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            for sign in [-1.0, 1.0] {
                let shift = Translation3::from(row.camera_to_ct.rotation * (axis * 2.0 * sign));
                moved.push(shift * row.camera_to_ct);
                let turn = UnitQuaternion::from_scaled_axis(axis * (5f64.to_radians() * sign));
                moved
                    .push(row.camera_to_ct * Isometry3::from_parts(Translation3::identity(), turn));
            }
        }
        let nearby: Vec<Vec<f64>> = moved.iter().map(score).collect();
        let to_bifurcation = phantom.to_bifurcation(row);
        eprintln!(
            "frame {} {}, {to_bifurcation:.1} mm before the bifurcation: {} at the true pose, {} 2 mm or 5° away",
            row.frame,
            row.field.name(),
            measures
                .iter()
                .zip(&at_truth)
                .map(|(m, s)| format!("{} {s:.4}", m.name()))
                .collect::<Vec<_>>()
                .join(", "),
            nearby
                .iter()
                .map(|s| format!("{:+.4}", s[0] - at_truth[0]))
                .collect::<Vec<_>>()
                .join(" ")
        );
        // pq-space sees every shift across the view and every tilt of it. Down a straight tube a roll or a step
        // along the axis changes no normal, so those are seen only once the bifurcation ahead breaks the
        // symmetry: the roll from 30 mm before it.
        for (n, s) in nearby.iter().enumerate() {
            let (axis, is_turn) = (n / 4, n % 2 == 1);
            let along_view = axis == 2;
            if along_view && (!is_turn || to_bifurcation > 30.0) {
                continue;
            }
            assert!(
                s[0] < at_truth[0],
                "frame {}: the true pose scores {:.4}, perturbation {n} {:.4}",
                row.frame,
                at_truth[0],
                s[0]
            );
        }
        checked += 1;
    }
    assert!(checked >= 3);
}

#[test]
fn the_roll_is_recovered_from_the_image_once_the_bifurcation_is_in_view() {
    use carina_core::registration::similarity::PqAgreement;
    use carina_core::registration::{recover_roll, rolled, wrap_degrees, RollSearch};
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let mut errors = Vec::new();
    for seed in [31u64, 8] {
        let phantom = phantom_of(seed, 100);
        let truth = &phantom.truth;
        let near: Vec<&FieldTruth> = truth
            .iter()
            .filter(|r| r.damage.is_none() && phantom.to_bifurcation(r) < 30.0)
            .collect();
        for row in near.iter().step_by(near.len().div_ceil(5).max(1)) {
            let pyramid = phantom.pyramid(row, &[60, 120]);
            let levels = pyramid.search_levels();
            let scene = phantom.true_wall(row);
            // The EM sensor's pose: position and view direction true, the roll anything.
            let offset: f64 = rng.random_range(-180.0..180.0);
            let start = rolled(&row.camera_to_ct, offset);
            let found = recover_roll(
                &scene,
                &start,
                &levels,
                &PqAgreement,
                &RollSearch::default(),
            );
            let error = wrap_degrees(found.roll_deg + offset);
            eprintln!(
                "seed {seed} frame {} {}: turned by {offset:.1}°, recovered {:.1}° ({error:+.1}°), pq {:.4}, {} renders",
                row.frame,
                row.field.name(),
                found.roll_deg,
                found.similarity,
                found.renders
            );
            errors.push(error);
        }
    }
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    eprintln!("roll error RMS {rms:.2}° over {} fields", errors.len());
    assert!(errors.len() >= 6);
    assert!(rms <= 5.0, "roll RMS {rms:.2}°");
}

#[test]
fn the_six_dof_search_brings_a_disturbed_pose_back_towards_the_truth() {
    use carina_core::registration::similarity::PqAgreement;
    use carina_core::registration::{refine_pose, PoseSearch};
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let phantom = phantom_of(31, 100);
    let truth = &phantom.truth;
    let (mut before, mut after) = ((0.0, 0.0), (0.0, 0.0));
    let mut fields = 0;
    for row in truth
        .iter()
        .filter(|r| r.damage.is_none())
        .skip(60)
        .step_by(24)
    {
        let pyramid = phantom.pyramid(row, &[60, 120]);
        let levels = pyramid.search_levels();
        let scene = phantom.true_wall(row);
        // The EM sensor's error: 2 mm across the view, 4° of tilt.
        let across = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        )
        .normalize()
            * 2.0;
        let tilt = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        )
        .normalize()
            * 4f64.to_radians();
        let start = row.camera_to_ct
            * Isometry3::from_parts(
                Translation3::from(across),
                UnitQuaternion::from_scaled_axis(tilt),
            );
        let found = refine_pose(
            &scene,
            &start,
            &levels,
            &PqAgreement,
            &PoseSearch::default(),
        );
        let errors = |pose: &Isometry3<f64>| {
            let shift = pose.translation.vector - row.camera_to_ct.translation.vector;
            let view = row.camera_to_ct.rotation * Vector3::z();
            let lateral = (shift - view * shift.dot(&view)).norm();
            let direction = (pose.rotation * Vector3::z()).angle(&view).to_degrees();
            (lateral, direction)
        };
        let (b, a) = (errors(&start), errors(&found.pose));
        eprintln!(
            "frame {} {}: across the view {:.2} → {:.2} mm, view direction {:.2} → {:.2}°, pq {:.4}, {} renders",
            row.frame, row.field.name(), b.0, a.0, b.1, a.1, found.similarity, found.renders
        );
        before = (before.0 + b.0, before.1 + b.1);
        after = (after.0 + a.0, after.1 + a.1);
        fields += 1;
    }
    assert!(fields >= 3);
    let n = fields as f64;
    eprintln!(
        "mean over {fields} fields: across {:.2} → {:.2} mm, direction {:.2} → {:.2}°",
        before.0 / n,
        after.0 / n,
        before.1 / n,
        after.1 / n
    );
    assert!(after.0 < 0.6 * before.0 && after.1 < 0.6 * before.1);
}

#[test]
fn the_pq_linearisation_has_the_slope_of_the_score() {
    use carina_core::registration::pose_search::moved;
    use carina_core::registration::similarity::{PqAgreement, Similarity};
    let phantom = phantom_of(31, 100);
    let mut fields = 0;
    for row in phantom
        .truth
        .iter()
        .filter(|r| r.damage.is_none())
        .skip(40)
        .step_by(31)
        .take(3)
    {
        let pyramid = phantom.pyramid(row, &[120]);
        let levels = pyramid.search_levels();
        let level = &levels[0];
        let scene = phantom.true_wall(row);
        let render_at =
            |pose: &Isometry3<f64>| scene.render(&level.camera, pose, &LensLight::default(), 200.0);
        // Away from the truth, where the score has a slope worth comparing.
        let pose = moved(&row.camera_to_ct, &[0.8, -0.6, 0.5, 1.5, -1.0, 3.0]);
        let linear = PqAgreement
            .linearise(&level.observed, &render_at(&pose), &level.camera)
            .unwrap();
        // The score's own slope by central differences of renders, 0.3 mm and 0.3° each way, against the
        // linearisation's (its turns per radian, the differences' per degree).
        let h = 0.3;
        let mut analytic = Vec::new();
        let mut differences = Vec::new();
        for axis in 0..5 {
            let mut step = [0.0; 6];
            step[axis] = h;
            let ahead = PqAgreement.score(&level.observed, &render_at(&moved(&pose, &step)));
            step[axis] = -h;
            let behind = PqAgreement.score(&level.observed, &render_at(&moved(&pose, &step)));
            let per_unit = if axis < 3 { 1.0 } else { 1f64.to_radians() };
            analytic.push(linear.gradient[axis] * per_unit);
            differences.push((behind - ahead) / (2.0 * h));
        }
        let dot: f64 = analytic.iter().zip(&differences).map(|(a, d)| a * d).sum();
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let cosine = dot / (norm(&analytic) * norm(&differences));
        let ratio = norm(&analytic) / norm(&differences);
        eprintln!(
            "frame {} {}: linearised {analytic:?}, differences {differences:?}: cosine {cosine:.3}, size ratio {ratio:.2}",
            row.frame,
            row.field.name()
        );
        assert!(cosine > 0.9, "cosine {cosine}");
        assert!((0.6..1.6).contains(&ratio), "ratio {ratio}");
        assert!(
            (linear.score() - PqAgreement.score(&level.observed, &render_at(&pose))).abs() < 1e-9
        );
        fields += 1;
    }
    assert_eq!(fields, 3);
}
