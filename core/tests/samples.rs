//! The readers against real files from scanners and tools, in `../shared/data/` beside the repository.

use std::path::PathBuf;

use carina_core::error::ReadLimits;
use carina_core::formats::{metaimage, nifti};
use nalgebra::{Matrix3, Vector3};

fn sample(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(relative)
}

#[test]
fn totalsegmentator_nifti_has_the_geometry_and_values_of_the_scan() {
    let f = nifti::read(
        &sample("ct/totalseg_example_ct_sm.nii.gz"),
        &nifti::NiftiOptions::default(),
    )
    .unwrap();
    let v = &f.volume;
    assert_eq!(f.format, "nifti-1");
    assert_eq!(v.dims(), [122, 101, 30]);
    assert_eq!(v.spacing(), [3.0, 3.0, 3.0]);
    // The sform is RAS (x = 3i − 177.956…); in LPS the first two axes turn round.
    let origin = v.origin();
    assert!(
        (origin[0] - 177.956_329_345_703_12).abs() < 1e-9,
        "{origin:?}"
    );
    assert!(
        (origin[1] + 11.319_000_244_140_625).abs() < 1e-9,
        "{origin:?}"
    );
    assert!((origin[2] - 94.301_757_812_5).abs() < 1e-9, "{origin:?}");
    assert_eq!(
        v.direction(),
        Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0))
    );
    assert_eq!(v.value_range(), (-1100.0, 1207.0));
    assert_eq!(v.value(0, 0, 0), Some(-1024.0));
    assert_eq!(v.value(60, 50, 15), Some(-17.0));
    assert!(
        f.warnings.iter().any(|w| w.contains("millimetres assumed")),
        "{:?}",
        f.warnings
    );
}

#[test]
fn the_real_scan_survives_every_writer() {
    let original = nifti::read(
        &sample("ct/totalseg_example_ct_sm.nii.gz"),
        &nifti::NiftiOptions::default(),
    )
    .unwrap()
    .volume;
    let dir = tempfile::tempdir().unwrap();
    let nii = dir.path().join("scan.nii");
    nifti::write(&nii, &original).unwrap();
    let back = nifti::read(&nii, &nifti::NiftiOptions::default())
        .unwrap()
        .volume;
    assert!(back.geometry_difference(&original) < 1e-4);
    assert_eq!(back.voxels(), original.voxels());
    for (name, compress) in [("scan.mha", true), ("scan.mhd", false)] {
        let path = dir.path().join(name);
        metaimage::write(&path, &original, metaimage::WriteOptions { compress }).unwrap();
        let back = metaimage::read(&path, &ReadLimits::default())
            .unwrap()
            .volume;
        assert!(back.geometry_difference(&original) < 1e-4, "{name}");
        assert_eq!(back.voxels(), original.voxels(), "{name}");
    }
}

#[test]
fn opencv_yaml_calibration_from_a_realsense() {
    let c = carina_core::camera::read_calibration(&sample(
        "calib/opencv_realsense_gen2_calibration.yml",
    ))
    .unwrap();
    assert_eq!(c.image_size, [640, 480]);
    // The numbers exactly as the file spells them.
    let n = |text: &str| text.parse::<f64>().unwrap();
    assert_eq!(c.fx, n("6.8374813323196008e+02"));
    assert_eq!(c.fy, n("6.8940294300500489e+02"));
    assert_eq!(c.cx, n("3.4214317740853750e+02"));
    assert_eq!(c.cy, n("2.2770108016270896e+02"));
    let distortion = [
        "-1.1730826671839624e-01",
        "1.0390064823439828e-01",
        "2.3019203068105266e-02",
        "2.7513086600674847e-03",
        "-1.5404120998729764e+00",
    ];
    assert_eq!(c.lens.coefficients(), distortion.map(n).to_vec());
    assert_eq!(c.lens.name(), "pinhole_radial_tangential");
    assert!(c.sensor_to_camera.is_none());
}

#[test]
fn analyze_style_pairs_and_detached_data_files_are_followed() {
    let original = nifti::read(
        &sample("ct/totalseg_example_ct_sm.nii.gz"),
        &nifti::NiftiOptions::default(),
    )
    .unwrap()
    .volume;
    let dir = tempfile::tempdir().unwrap();
    // A .hdr/.img pair: the single-file bytes split at vox_offset, with the magic changed to "ni1".
    let bytes = nifti::encode(&original);
    let mut header = bytes[..348].to_vec();
    header[344..348].copy_from_slice(b"ni1\0");
    header[108..112].copy_from_slice(&0f32.to_le_bytes());
    std::fs::write(dir.path().join("pair.hdr"), &header).unwrap();
    std::fs::write(dir.path().join("pair.img"), &bytes[352..]).unwrap();
    let pair = nifti::read(
        &dir.path().join("pair.hdr"),
        &nifti::NiftiOptions::default(),
    )
    .unwrap();
    assert_eq!(pair.volume.voxels(), original.voxels());
    assert!(pair.volume.geometry_difference(&original) < 1e-4);
    std::fs::remove_file(dir.path().join("pair.img")).unwrap();
    let err = nifti::read(
        &dir.path().join("pair.hdr"),
        &nifti::NiftiOptions::default(),
    )
    .unwrap_err();
    assert!(err.problem.contains(".img"), "{err}");

    // A detached NRRD header beside its raw data.
    let raw: Vec<u8> = [1i16, -2, 3, -4, 5, -6, 7, -8]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(dir.path().join("ct.raw"), &raw).unwrap();
    std::fs::write(
        dir.path().join("ct.nhdr"),
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nspace: left-posterior-superior\n\
         space directions: (0.5,0,0) (0,0.5,0) (0,0,1.25)\nspace origin: (1,2,3)\nencoding: raw\n\
         endian: little\ndata file: ct.raw\n",
    )
    .unwrap();
    let nrrd =
        carina_core::formats::nrrd::read(&dir.path().join("ct.nhdr"), &ReadLimits::default())
            .unwrap();
    assert_eq!(nrrd.volume.value(1, 1, 1), Some(-8.0));
    assert_eq!(nrrd.volume.spacing(), [0.5, 0.5, 1.25]);
    assert_eq!(nrrd.volume.origin(), [1.0, 2.0, 3.0]);
}
