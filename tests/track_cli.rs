//! `carina track` as a user runs it: a demo phantom's motion model built by `carina model`, dynamics learned by
//! `carina dynamics train` from the true trajectories of two other seeds (computed without rendering them), and a
//! stretch of the video tracked and measured against the truth; bad dynamics and a log that misses the video are
//! refused before anything is written.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

use carina_core::dynamics::Ar2Model;
use carina_core::model_files::{
    read_track_csv, DynamicsFile, TrackingReport, TrainingSummary, VersionedJson,
};
use carina_core::phantom::{self, Options, Preset};
use carina_core::progress::Progress;

mod common;

use common::run_carina as carina;

#[test]
fn a_video_is_tracked_with_learned_dynamics_and_bad_inputs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("phantom");
    let options = Options {
        max_frames: Some(200),
        ..Default::default()
    };
    let manifest =
        phantom::generate(2, Preset::Demo, &folder, &options, &Progress::none()).unwrap();
    let cts: Vec<PathBuf> = manifest
        .ct_phases
        .iter()
        .map(|c| folder.join(&c.path))
        .collect();
    let model = dir.path().join("model");
    let mut model_args: Vec<&OsStr> = vec!["model".as_ref()];
    model_args.extend(cts.iter().map(|p| p.as_os_str()));
    model_args.extend(["--out".as_ref(), model.as_os_str()]);
    let (code, _, err) = carina(&model_args);
    assert_eq!(code, 0, "{err}");
    let dynamics = dir.path().join("dynamics.json");
    let (code, stdout, err) = carina(&[
        "dynamics".as_ref(),
        "train".as_ref(),
        "phantom:21".as_ref(),
        "phantom:22".as_ref(),
        "--out".as_ref(),
        dynamics.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("from 2 sequence(s)"), "{stdout}");
    let manifest_path = folder.join("manifest.json");
    let track = |out: &Path, extra: &[&OsStr]| {
        let mut a: Vec<&OsStr> = vec![
            "track".as_ref(),
            "--manifest".as_ref(),
            manifest_path.as_os_str(),
            "--model".as_ref(),
            model.as_os_str(),
            "--frames".as_ref(),
            "60..160".as_ref(),
            "--particles".as_ref(),
            "2000".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ];
        a.extend_from_slice(extra);
        carina(&a)
    };
    let out = dir.path().join("track");
    let (code, stdout, err) = track(&out, &["--dynamics".as_ref(), dynamics.as_os_str()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains("tracked 200 fields of 100 frames"),
        "{stdout}"
    );
    let fields = read_track_csv(&out.join("poses.csv")).unwrap();
    // Every field from the first with a measurement on (an EM dropout may open the stretch).
    assert!(
        fields.len() >= 190 && fields.len() <= 200,
        "{}",
        fields.len()
    );
    assert_eq!(fields.last().map(|f| f.frame), Some(159));
    assert!(fields.iter().all(|f| f.position_spread_mm.is_finite()));
    let report = TrackingReport::read(&out.join("report.json")).unwrap();
    assert_eq!(report.tracker.particles, 2000);
    assert!(report.tracker.dynamics.ends_with("dynamics.json"));
    let mode = |name: &str| report.modes.iter().find(|m| m.mode == name).unwrap();
    let (c, f) = (mode("c"), mode("f"));
    assert!(mode("f_product").fields > 0 && mode("em_smoother").fields > 0);
    assert!(
        f.position_rmse_airway_mm <= 1.0 && f.position_rmse_airway_mm < c.position_rmse_airway_mm,
        "f {:.2} mm, c {:.2} mm",
        f.position_rmse_airway_mm,
        c.position_rmse_airway_mm
    );
    assert!(!report.recoveries.is_empty());
    for figure in ["distance.svg", "errors.svg"] {
        let svg = std::fs::read_to_string(out.join(figure)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("fused"), "{figure}");
    }
    assert!(std::fs::read_to_string(out.join("modes.csv"))
        .unwrap()
        .contains(",f_product,"));
    // Same seed, same poses.
    let again = dir.path().join("again");
    let (code, _, err) = track(&again, &["--dynamics".as_ref(), dynamics.as_os_str()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        std::fs::read(out.join("poses.csv")).unwrap(),
        std::fs::read(again.join("poses.csv")).unwrap()
    );
    // Without fiducials: EM ↔ CT by the tracked path against the model's centre lines, from a placement 5 mm
    // and 4° off the true one; and the lumen option, reported as its own mode.
    let truth = carina_core::model_files::FiducialRegistration::read(
        &folder.join(&manifest.calibration.registration),
    )
    .unwrap()
    .true_fg_to_ct()
    .unwrap();
    let (start, rows) = common::placement_off(&truth);
    let placement = dir.path().join("placement.json");
    std::fs::write(
        &placement,
        serde_json::json!({ "fg_to_ct": rows }).to_string(),
    )
    .unwrap();
    let icp = dir.path().join("icp");
    let (code, _, err) = track(
        &icp,
        &[
            "--centre-lines-from".as_ref(),
            placement.as_os_str(),
            "--lumen".as_ref(),
        ],
    );
    assert_eq!(code, 0, "{err}");
    let report = TrackingReport::read(&icp.join("report.json")).unwrap();
    assert_eq!(report.em_to_ct.method, "centre_lines");
    let tre = report.em_to_ct.tre_rms_mm.unwrap();
    let shape_model =
        carina_core::model_files::ShapeModelFile::read(&model.join("shape_model.json")).unwrap();
    let before =
        carina_core::registration::target_error_rms(&start, &truth, &shape_model.mean_points());
    // 8 s down the trachea and one main bronchus, nearly collinear, leave the fit ill-posed (the 3 mm of the
    // issue hold over whole recordings: core/tests/registration_modes.rs); it must still come closer.
    assert!(
        tre < 0.8 * before && tre <= 6.0,
        "centre-line ICP TRE {tre:.2} mm from {before:.2} mm"
    );
    assert!(report.tracker.lumen);
    let of = |name: &str| report.modes.iter().find(|m| m.mode == name).unwrap();
    let (c, fused, within) = (of("c"), of("f"), of("f_lumen"));
    eprintln!(
        "centre lines: TRE {tre:.2} mm from {before:.2} mm; relative to the airway c {:.2}, f {:.2}, f_lumen {:.2} mm, inside the lumen c {:.3}, f {:.3}, f_lumen {:.3}",
        c.position_rmse_airway_mm,
        fused.position_rmse_airway_mm,
        within.position_rmse_airway_mm,
        c.inside_lumen_fraction,
        fused.inside_lumen_fraction,
        within.inside_lumen_fraction
    );
    assert!(
        within.position_rmse_airway_mm < c.position_rmse_airway_mm,
        "f_lumen {:.2} mm, c {:.2} mm",
        within.position_rmse_airway_mm,
        c.position_rmse_airway_mm
    );
    // A placement that is not rigid is refused, naming the file.
    std::fs::write(
        &placement,
        serde_json::json!({ "fg_to_ct": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] })
            .to_string(),
    )
    .unwrap();
    let refused = dir.path().join("refused");
    let (code, _, err) = track(
        &refused,
        &["--centre-lines-from".as_ref(), placement.as_os_str()],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("placement.json") && err.contains("rigid"),
        "{err}"
    );
    assert!(!refused.exists());
    // Dynamics of another dimension: refused, naming the file, before a frame is registered.
    let two = Ar2Model::new(
        0.02,
        nalgebra::DMatrix::identity(2, 2) * 1.9,
        nalgebra::DMatrix::identity(2, 2) * -0.91,
        nalgebra::DVector::zeros(2),
        nalgebra::DMatrix::identity(2, 2) * 0.1,
    );
    let flat = DynamicsFile::of_model(
        &two,
        vec!["a".into(), "b".into()],
        TrainingSummary {
            sources: vec!["made up".into()],
            steps: 100,
        },
        None,
    );
    let bad = dir.path().join("flat.json");
    std::fs::write(&bad, flat.to_json()).unwrap();
    let refused = dir.path().join("refused");
    let (code, _, err) = track(&refused, &["--dynamics".as_ref(), bad.as_os_str()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("flat.json") && err.contains("2 components"),
        "{err}"
    );
    assert!(!refused.exists());
    // A log whose clock misses the video's.
    let (code, _, err) = track(&refused, &["--clock-offset".as_ref(), "-5000".as_ref()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("clock offset"), "{err}");
    assert!(!refused.exists());
}
