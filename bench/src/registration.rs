//! `register`: pq-space registration of single video fields on the demo phantom, stage by stage: the field taken
//! out of its frame and undistorted (two pyramid levels), shape from shading, the roll's recovery, the 6-DoF
//! refinement, with the renders each needs. The mesh is the true phase's wall around the camera, meshed from
//! the phantom's exact lumen distance at 0.6 mm, so that the timing is the registration's and not a model's
//! error.

use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

pub fn register(dir: &Path, fields: usize) -> anyhow::Result<()> {
    use carina_core::model_files::read_field_truth;
    use carina_core::phantom::{self, airway_geometry::AirwayGeometry, Options, Preset, Spec};
    use carina_core::progress::Progress;
    use carina_core::registration::similarity::PqAgreement;
    use carina_core::registration::{
        recover_roll, refine_pose, rolled, wrap_degrees, FieldPyramid, PoseSearch, PyramidLayout,
        RegistrationOptions, RollSearch, SensorResponse, ShadingModel,
    };
    use carina_core::render::RenderScene;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-register-")
        .tempdir_in(dir)?;
    eprintln!("register: the demo phantom, 100 frames");
    let options = Options {
        max_frames: Some(100),
        ..Default::default()
    };
    let manifest = phantom::generate(31, Preset::Demo, work.path(), &options, &Progress::none())?;
    let at = |p: &str| work.path().join(p);
    let calibration = carina_core::camera::read_calibration(&at(&manifest.calibration.camera))?;
    let truth = read_field_truth(&at(&manifest.ground_truth.frames))?;
    let video = at(&manifest.video.path);
    let times = carina_core::video::frame_times(&video)?;
    let tree = phantom::airway_tree(31, &Spec::of(Preset::Demo));
    let breathing = phantom::breathing_field(&tree);
    let chosen: Vec<_> = truth
        .iter()
        .filter(|r| r.damage.is_none() && r.frame >= 40)
        .step_by(7)
        .take(fields.max(1))
        .collect();
    let mut rows = Vec::new();
    let mut totals = [0.0f64; 4];
    let mut renders = [0usize; 2];
    let mut roll_at_tip = 0.0f64;
    let mut roll_on_finest = 0.0f64;
    for row in &chosen {
        let frame = carina_core::video::frame_rgb(&video, &times, row.frame, None)?;
        let geometry = AirwayGeometry::at(&tree, &breathing, row.b1);
        let eye = nalgebra::Point3::from(row.camera_to_ct.translation.vector);
        let wall = geometry.wall_mesh_near(&eye, 36.0, 0.6);
        // As the registration renders it.
        let scene =
            RenderScene::new(wall.simplified(RegistrationOptions::default().mesh_tolerance_mm));
        // Laid out once a video and field order, as the registration does.
        let layout = PyramidLayout::new(&frame, row.field, &calibration, &[60, 120]);
        let started = Instant::now();
        let pyramid = FieldPyramid::from_layout(
            &layout,
            &frame,
            &calibration,
            &SensorResponse::default(),
            &ShadingModel::default(),
        );
        let field_s = started.elapsed().as_secs_f64();
        let levels = pyramid.search_levels();
        // The EM sensor's pose: 2 mm and 4° off, its roll unknown.
        let start = rolled(
            &(row.camera_to_ct
                * Isometry3::from_parts(
                    Translation3::new(1.4, -1.4, 0.0),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.05, 0.04, 0.0)),
                )),
            90.0,
        );
        // The roll as searched by default, and as searched otherwise for what each choice costs.
        let timed_roll = |search: RollSearch| {
            let started = Instant::now();
            let found = recover_roll(&scene, &start, &levels, &PqAgreement, &search);
            (found, started.elapsed().as_secs_f64())
        };
        let (roll, roll_s) = timed_roll(RollSearch::default());
        // The lens held at the tip's place.
        let (at_tip, at_tip_s) = timed_roll(RollSearch {
            lateral_mm: 0.0,
            ..RollSearch::default()
        });
        roll_at_tip += at_tip_s;
        // Refined on the working level from a render of its own.
        let (on_finest, on_finest_s) = timed_roll(RollSearch {
            refine_finest: true,
            ..RollSearch::default()
        });
        roll_on_finest += on_finest_s;
        let started = Instant::now();
        let pose = refine_pose(
            &scene,
            &roll.pose,
            &levels,
            &PqAgreement,
            &PoseSearch::default(),
        );
        let refine_s = started.elapsed().as_secs_f64();
        let stages = [field_s, roll_s, refine_s, field_s + roll_s + refine_s];
        for (t, s) in totals.iter_mut().zip(stages) {
            *t += s;
        }
        renders[0] += roll.renders;
        renders[1] += pose.renders;
        let shift = pose.pose.translation.vector - row.camera_to_ct.translation.vector;
        let view = row.camera_to_ct.rotation * Vector3::z();
        rows.push(serde_json::json!({
            "frame": row.frame,
            "field": row.field.name(),
            "triangles": wall.triangles.len(),
            "triangles_rendered": scene.mesh().triangles.len(),
            "ms": {
                "field_and_shading": field_s * 1e3, "roll": roll_s * 1e3,
                "refine": refine_s * 1e3, "total": stages[3] * 1e3,
            },
            "renders": {"roll": roll.renders, "refine": pose.renders},
            "roll_error_deg": wrap_degrees(roll.roll_deg + 90.0),
            "roll_at_the_tip's_place": {
                "ms": at_tip_s * 1e3, "error_deg": wrap_degrees(at_tip.roll_deg + 90.0),
            },
            "roll_refined_on_the_working_level": {
                "ms": on_finest_s * 1e3, "error_deg": wrap_degrees(on_finest.roll_deg + 90.0),
            },
            "lateral_error_mm": (shift - view * shift.dot(&view)).norm(),
            "direction_error_deg": (pose.pose.rotation * Vector3::z()).angle(&view).to_degrees(),
        }));
    }
    let n = chosen.len().max(1) as f64;
    let report = serde_json::json!({
        "bench": "register",
        "working_image": [fine_size(&calibration, 120), fine_size(&calibration, 60)],
        "threads": rayon::current_num_threads(),
        "mean_ms": {
            "field_and_shading": totals[0] / n * 1e3, "roll": totals[1] / n * 1e3,
            "refine": totals[2] / n * 1e3, "total": totals[3] / n * 1e3,
            "roll at the tip's place": roll_at_tip / n * 1e3,
            "roll refined on the working level": roll_on_finest / n * 1e3,
        },
        "mean_renders": {"roll": renders[0] as f64 / n, "refine": renders[1] as f64 / n},
        "fields": rows,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn fine_size(calibration: &carina_core::camera::CameraCalibration, width: usize) -> [usize; 2] {
    let [w, h] = calibration.image_size;
    [
        width,
        (width as f64 * f64::from(h) / f64::from(w.max(1))).round() as usize,
    ]
}
