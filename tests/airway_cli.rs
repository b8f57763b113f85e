//! `carina airway` and `carina model` as a user runs them: on CT phases of the demo phantom written as NIfTI,
//! on a ready-made mask, and on a real CT that is not a chest.

use std::path::{Path, PathBuf};

use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
use serde_json::Value;

mod common;

use common::run_carina as carina;

/// Phase `n` of the demo phantom (seed 5), written as NIfTI.
fn ct_phase_file(dir: &Path, n: usize) -> PathBuf {
    let spec = Spec::of(Preset::Demo);
    let tree = phantom::airway_tree(5, &spec);
    let field = phantom::breathing_field(&tree);
    let grid = phantom::ct_grid(&tree, &spec);
    let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[n]);
    let geometry = AirwayGeometry::at(&tree, &field, b1);
    let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 77 + n as u64);
    let path = dir.join(format!("ct-{n}.nii.gz"));
    carina_core::formats::nifti::write(&path, &ct).unwrap();
    path
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

#[test]
fn airway_and_model_commands_write_what_the_issue_names() {
    let dir = tempfile::tempdir().unwrap();
    let phases: Vec<PathBuf> = (0..3).map(|n| ct_phase_file(dir.path(), n)).collect();

    // One CT: stages 1–4.
    let out = dir.path().join("airway");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        phases[0].as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    for name in [
        "mask.nii.gz",
        "skeleton.json",
        "skeleton.vtp",
        "mesh.stl",
        "mesh.ply",
        "mesh.obj",
        "mesh.vtp",
    ] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let report = json(&out.join("report.json"));
    let seg = &report["segmentation"];
    assert!(seg["volume_ml"].as_f64().unwrap() > 5.0, "{seg}");
    assert!(seg["leaks_undone"].is_u64());
    let skel = &report["skeleton"];
    assert!(skel["branches"].as_u64().unwrap() >= 40, "{skel}");
    let bif = skel["bifurcations"].as_array().unwrap();
    assert!(bif.len() >= 20);
    assert!(bif.iter().all(|b| b["id"].is_u64()
        && b["position"].as_array().is_some_and(|p| p.len() == 3)
        && b["generation"].is_u64()));
    assert!(skel["total_length_mm"].as_f64().unwrap() > 100.0);
    let mesh = &report["mesh"];
    assert!(
        mesh["vertices"].as_u64().unwrap() > 1000 && mesh["triangles"].as_u64().unwrap() > 2000
    );
    assert_eq!(mesh["watertight"], true);

    // The trachea it found, given back as a seed by hand: the same airway.
    let p = &seg["trachea"]["position_mm"];
    let at = format!("{},{},{}", p[0], p[1], p[2]);
    let seeded = dir.path().join("seeded");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        phases[0].as_os_str(),
        "--seed".as_ref(),
        at.as_ref(),
        "--out".as_ref(),
        seeded.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    let by_hand = json(&seeded.join("report.json"));
    assert!(by_hand["segmentation"]["trachea"].is_null());
    let seeded_ml = by_hand["segmentation"]["volume_ml"].as_f64().unwrap();
    assert!(
        (seeded_ml / seg["volume_ml"].as_f64().unwrap() - 1.0).abs() < 0.02,
        "{seeded_ml}"
    );

    // The mask it wrote, given back as a ready-made mask.
    let again = dir.path().join("from-mask");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        "--mask".as_ref(),
        out.join("mask.nii.gz").as_os_str(),
        "--out".as_ref(),
        again.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    let from_mask = json(&again.join("report.json"));
    assert_eq!(from_mask["segmentation"]["method"], "ready_made_mask");
    assert_eq!(from_mask["segmentation"]["voxels"], seg["voxels"]);
    assert_eq!(from_mask["mesh"]["watertight"], true);

    // The same mask inside a label map of several structures (the airway 3, a slab of "lung" 7 beside it, as a
    // segmentation tool writes them): refused with the labels named, taken with --label.
    let written = carina_core::formats::nifti::read(&out.join("mask.nii.gz"), &Default::default())
        .unwrap()
        .volume;
    let mut labels: Vec<i16> = (0..written.voxels().len())
        .map(|n| {
            if written.voxels().get(n) == Some(1.0) {
                3
            } else {
                0
            }
        })
        .collect();
    let slab = written.dims()[0] * written.dims()[1];
    for label in labels.iter_mut().take(slab).filter(|l| **l == 0) {
        *label = 7;
    }
    let label_map = dir.path().join("labels.nii.gz");
    carina_core::formats::nifti::write(
        &label_map,
        &carina_core::volume::VoxelGrid::of(&written).volume(carina_core::Voxels::I16(labels)),
    )
    .unwrap();
    let refused = dir.path().join("refused");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        "--mask".as_ref(),
        label_map.as_os_str(),
        "--out".as_ref(),
        refused.as_os_str(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("several labels") && err.contains("7 (") && err.contains("3 ("),
        "{err}"
    );
    assert!(!refused.exists(), "nothing is written for a refused mask");
    let labelled = dir.path().join("labelled");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        "--mask".as_ref(),
        label_map.as_os_str(),
        "--label".as_ref(),
        "3".as_ref(),
        "--out".as_ref(),
        labelled.as_os_str(),
    ]);
    assert_eq!(code, 0, "{err}");
    let from_labels = json(&labelled.join("report.json"));
    assert_eq!(from_labels["segmentation"]["voxels"], seg["voxels"]);

    // Three phases: the model.
    let model = dir.path().join("model");
    let mut args: Vec<&std::ffi::OsStr> = vec!["model".as_ref()];
    args.extend(phases.iter().map(|p| p.as_os_str()));
    args.extend(["--out".as_ref(), model.as_os_str()]);
    let (code, _, err) = carina(&args);
    assert_eq!(code, 0, "{err}");
    assert!(model.join("shape_model.json").is_file() && model.join("deformation.bin").is_file());
    let report = json(&model.join("report.json"));
    let modes = report["modes"].as_array().unwrap();
    assert!(!modes.is_empty());
    assert!(modes[0]["explained"].as_f64().unwrap() > 0.9, "{report}");
    assert!(modes.iter().all(|m| m["variance"].is_f64()));
    for key in ["compactness", "generalisation_mm", "specificity_mm"] {
        assert!(!report[key].is_null(), "{key} missing");
    }
    assert!(
        report["correspondence"]["branches_matched"]
            .as_u64()
            .unwrap()
            >= 40
    );
    assert!(report["correspondence"]["branches_dropped"].is_u64());
}

#[test]
fn a_ct_that_is_not_a_chest_stops_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let ct = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct/totalseg_example_ct_sm.nii.gz");
    let out = dir.path().join("airway");
    let (code, _, err) = carina(&[
        "airway".as_ref(),
        ct.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("no trachea found") && err.contains("lung"),
        "{err}"
    );
    // Nothing half-written.
    assert!(!out.join("report.json").exists());
}
