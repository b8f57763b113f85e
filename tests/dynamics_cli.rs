//! `carina dynamics train` as a user runs it: on the ground truth of demo phantoms of three seeds, 200 frames each
//! (two to train on, one held out; the first hundred frames run down the trachea in one sagittal plane, so that
//! shorter runs leave a component that never moves), and on files that are not trajectories.

use std::path::{Path, PathBuf};

use carina_core::model_files::DynamicsFile;
use carina_core::phantom::{self, Options, Preset};
use carina_core::progress::Progress;

mod common;

use common::run_carina as carina;

/// A demo phantom of `frames` frames: its manifest.
fn phantom(dir: &Path, seed: u64, frames: usize) -> PathBuf {
    let out = dir.join(format!("seed-{seed}"));
    let options = Options {
        max_frames: Some(frames),
        ..Default::default()
    };
    phantom::generate(seed, Preset::Demo, &out, &options, &Progress::none()).unwrap();
    out.join("manifest.json")
}

#[test]
fn dynamics_are_learned_from_phantom_trajectories_and_bad_sequences_refused() {
    let dir = tempfile::tempdir().unwrap();
    let manifests: Vec<PathBuf> = [1, 2, 3].map(|s| phantom(dir.path(), s, 200)).into();
    let out = dir.path().join("learned").join("dynamics.json");
    let (code, stdout, err) = carina(&[
        "dynamics".as_ref(),
        "train".as_ref(),
        manifests[0].as_os_str(),
        manifests[1].as_os_str(),
        "--held-out".as_ref(),
        manifests[2].as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("view_up_rad"), "{stdout}");
    let file = DynamicsFile::read(&out).unwrap();
    let model = file.model("dynamics.json").unwrap();
    assert_eq!(model.dimension(), 5);
    // Two fields a frame, each its own instant.
    assert!(
        (file.time_step_s - 0.02).abs() < 1e-3,
        "{}",
        file.time_step_s
    );
    assert_eq!(file.training.sources.len(), 2);
    // 400 fields a sequence, so at most 398 steps each.
    assert!(
        file.training.steps > 600 && file.training.steps <= 796,
        "{}",
        file.training.steps
    );
    let held = file.held_out.as_ref().unwrap();
    assert!(held.steps > 300 && held.log_likelihood_per_step.is_finite());
    // A camera that moves smoothly: the learned dynamics predict the held-out fields better than standing still
    // (A₁ = I, A₂ = 0) with the same noise.
    let truth = carina_core::model_files::read_field_truth(
        &manifests[2]
            .parent()
            .unwrap()
            .join("ground_truth/frames.csv"),
    )
    .unwrap();
    let trajectory = carina_core::dynamics::Trajectory {
        source: "seed 3".into(),
        poses: truth.iter().map(|f| (f.time_s, f.camera_to_ct)).collect(),
    };
    let runs = trajectory.runs(file.time_step_s);
    let still = carina_core::dynamics::Ar2Model::new(
        file.time_step_s,
        nalgebra::DMatrix::identity(5, 5),
        nalgebra::DMatrix::zeros(5, 5),
        nalgebra::DVector::zeros(5),
        model.b.clone(),
    );
    let learned = model.log_likelihood(&runs).unwrap().per_step();
    let standing = still.log_likelihood(&runs).unwrap().per_step();
    assert!(learned > standing, "{learned} against {standing}");

    // Not a trajectory: refused, naming the file, and nothing written.
    let junk = dir.path().join("junk.csv");
    std::fs::write(&junk, "a,b,c\n1,2,3\n").unwrap();
    let elsewhere = dir.path().join("refused").join("dynamics.json");
    let (code, _, err) = carina(&[
        "dynamics".as_ref(),
        "train".as_ref(),
        manifests[0].as_os_str(),
        junk.as_os_str(),
        "--out".as_ref(),
        elsewhere.as_os_str(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("junk.csv") && err.contains("neither"), "{err}");
    assert!(!elsewhere.exists());
    // A registration's poses without the mode asked for.
    let poses = dir.path().join("poses.csv");
    std::fs::write(
        &poses,
        format!(
            "{}\n",
            carina_core::model_files::write_poses_csv(&[]).trim_end()
        ),
    )
    .unwrap();
    let (code, _, err) = carina(&[
        "dynamics".as_ref(),
        "train".as_ref(),
        poses.as_os_str(),
        "--out".as_ref(),
        elsewhere.as_os_str(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("poses.csv") && err.contains("mode e"), "{err}");
    let (code, _, err) = carina(&[
        "dynamics".as_ref(),
        "train".as_ref(),
        manifests[0].as_os_str(),
        "--mode".as_ref(),
        "z".as_ref(),
        "--out".as_ref(),
        elsewhere.as_os_str(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--mode"), "{err}");
    assert!(!elsewhere.exists());
}
