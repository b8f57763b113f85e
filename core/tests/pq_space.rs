//! pq-space from the phantom's video (H.264, interlaced, through its wide-angle lens) against the exact wall of
//! the phantom at each field's true pose and breathing phase.

use carina_core::model_files::{read_field_truth, FieldTruth, PhantomManifest};
use carina_core::phantom::{self, airway_geometry::AirwayGeometry, bronchoscope_render, Options};
use carina_core::progress::Progress;
use carina_core::registration::{
    pq_from_video, FieldParity, PqField, SensorResponse, ShadingModel, VideoField,
};
use nalgebra::Vector3;

struct Seeded {
    _dir: tempfile::TempDir,
    root: std::path::PathBuf,
    seed: u64,
    manifest: PhantomManifest,
}

fn phantom_of(seed: u64, frames: usize) -> Seeded {
    let dir = tempfile::tempdir().unwrap();
    let options = Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    let manifest = phantom::generate(
        seed,
        phantom::Preset::Demo,
        dir.path(),
        &options,
        &Progress::none(),
    )
    .unwrap();
    Seeded {
        root: dir.path().to_path_buf(),
        _dir: dir,
        seed,
        manifest,
    }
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
        let at = |p: &str| phantom.root.join(p);
        let manifest = &phantom.manifest;
        let calibration =
            carina_core::camera::read_calibration(&at(&manifest.calibration.camera)).unwrap();
        let truth = read_field_truth(&at(&manifest.ground_truth.frames)).unwrap();
        assert_eq!(truth.len(), 32);
        let video = at(&manifest.video.path);
        let times = carina_core::video::frame_times(&video).unwrap();
        let spec = phantom::Spec::of(phantom::Preset::Demo);
        let tree = phantom::airway_tree(phantom.seed, &spec);
        let breathing = phantom::breathing_field(&tree);
        let mut all = Vec::new();
        let mut damaged = 0;
        for row in &truth {
            let frame = carina_core::video::frame_rgb(&video, &times, row.frame, None).unwrap();
            let field = VideoField::from_frame(
                &frame,
                row.field,
                &calibration,
                120,
                &SensorResponse::default(),
            );
            let shaded = pq_from_video(&field, &ShadingModel::default());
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
            let pq = shaded.pq;
            let geometry = AirwayGeometry::at(&tree, &breathing, row.b1);
            let mut errors = normal_errors(&pq, &field, row, &geometry, 0.5);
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
