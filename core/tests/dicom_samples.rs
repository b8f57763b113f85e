//! The DICOM reader against real series and files in `../shared/data/ct/`.

use std::path::PathBuf;

use carina_core::error::ReadLimits;
use carina_core::formats::dicom;
use nalgebra::{Matrix3, Vector3};

fn sample(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct")
        .join(relative)
}

#[test]
fn jpeg_2000_series_without_a_series_uid() {
    let f =
        dicom::read_series(&sample("totalseg_example_ct_dicom"), &ReadLimits::default()).unwrap();
    let v = &f.volume;
    assert_eq!(f.format, "dicom");
    assert_eq!(v.dims(), [512, 512, 20]);
    assert_eq!(v.spacing(), [0.9765625, 0.9765625, 2.0]);
    // Ordered along the normal (+z), not by file name or InstanceNumber: the first slice is the lowest.
    assert_eq!(v.origin(), [-249.51171875, -437.51171875, -804.5]);
    assert_eq!(v.direction(), Matrix3::identity());
    assert_eq!(v.value_range(), (-1024.0, 1839.0));
    assert_eq!(v.value(0, 0, 0), Some(-1024.0));
    assert_eq!(v.value(256, 256, 10), Some(-47.0));
    assert_eq!(v.value(300, 100, 19), Some(-994.0));
    let said = f.warnings.join("\n");
    assert!(said.contains("SeriesInstanceUID is empty"), "{said}");
    assert!(
        said.contains("slices overlap: thickness 3 mm, spacing 2.000 mm"),
        "{said}"
    );
    let top = v.voxel_to_world(Vector3::new(0.0, 0.0, 19.0));
    assert!((top.z - -766.5).abs() < 1e-9);
}

#[test]
fn the_same_series_from_a_zip() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let zip_path = dir.path().join("series.zip");
    let mut zip = zip::ZipWriter::new(std::fs::File::create(&zip_path).unwrap());
    let options = zip::write::SimpleFileOptions::default();
    let mut files: Vec<_> = std::fs::read_dir(sample("totalseg_example_ct_dicom"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    files.sort();
    files.reverse();
    for f in &files {
        zip.start_file(
            format!("export/{}", f.file_name().unwrap().to_str().unwrap()),
            options,
        )
        .unwrap();
        zip.write_all(&std::fs::read(f).unwrap()).unwrap();
    }
    zip.start_file("export/README.txt", options).unwrap();
    zip.write_all(b"exported by a workstation").unwrap();
    zip.finish().unwrap();
    let from_zip = dicom::read_series(&zip_path, &ReadLimits::default()).unwrap();
    let from_folder =
        dicom::read_series(&sample("totalseg_example_ct_dicom"), &ReadLimits::default()).unwrap();
    assert_eq!(from_zip.volume, from_folder.volume);
    assert!(
        from_zip
            .warnings
            .iter()
            .any(|w| w.contains("1 file(s) are not DICOM")),
        "{:?}",
        from_zip.warnings
    );
}

#[test]
fn a_single_slice_is_a_degenerate_series() {
    let f = dicom::read_series(
        &sample("single/pydicom_CT_small.dcm"),
        &ReadLimits::default(),
    )
    .unwrap();
    assert_eq!(f.volume.dims(), [128, 128, 1]);
    assert_eq!(f.volume.spacing(), [0.661468, 0.661468, 5.0]);
    assert_eq!(f.volume.value_range(), (128.0 - 1024.0, 2191.0 - 1024.0));
    assert_eq!(f.volume.origin(), [-158.135803, -179.035797, -75.699997]);
}

#[test]
fn enhanced_multi_frame_ct_takes_its_geometry_from_functional_groups() {
    let f = dicom::read_series(
        &sample("single/pydicom-data_eCT_Supplemental.dcm"),
        &ReadLimits::default(),
    )
    .unwrap();
    let v = &f.volume;
    assert_eq!(v.dims(), [512, 512, 2]);
    assert_eq!(v.spacing(), [0.388672, 0.388672, 10.0]);
    // Rows run towards −x, so the slice normal (row × column) points to −z: the slices are stacked from
    // z = −149 down to −159, and frame 2 of the file comes first.
    assert_eq!(
        v.direction().column(0).into_owned(),
        Vector3::new(-1.0, 0.0, 0.0)
    );
    assert_eq!(
        v.direction().column(2).into_owned(),
        Vector3::new(0.0, 0.0, -1.0)
    );
    assert_eq!(v.origin(), [99.5, -301.5, -149.0]);
    assert_eq!(v.voxel_to_world(Vector3::new(0.0, 0.0, 1.0)).z, -159.0);
    assert_eq!(v.value(256, 256, 0), Some(1022.0 - 1024.0));
    assert_eq!(v.value(256, 256, 1), Some(1105.0 - 1024.0));
}

#[test]
fn non_dicom_input_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("notes.txt"), "hello").unwrap();
    let err = dicom::read_series(dir.path(), &ReadLimits::default()).unwrap_err();
    assert!(err.problem.contains("no DICOM files"), "{err}");
}

/// The real series is JPEG 2000 (lossless). `fixtures/totalseg_j2k_slice_by_gdcm.u16le.gz` is one of its files
/// decoded by another decoder, GDCM 3 (python-gdcm from PyPI, `ImageReader` then `Image.GetBuffer`): its stored
/// values, little-endian u16, 512 × 512. carina's decoding must give exactly those values, rescaled (slope 1,
/// intercept −1024).
#[test]
fn jpeg_2000_decodes_to_what_another_decoder_gives() {
    use std::io::Read;
    let file = sample(
        "totalseg_example_ct_dicom/CT.1.3.12.2.1107.5.1.4.60064.30000022120808113428000016573",
    );
    let fixture = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/totalseg_j2k_slice_by_gdcm.u16le.gz");
    let mut raw = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(fixture).unwrap())
        .read_to_end(&mut raw)
        .unwrap();
    let theirs: Vec<f32> = raw
        .chunks_exact(2)
        .map(|b| f32::from(u16::from_le_bytes([b[0], b[1]])) - 1024.0)
        .collect();
    let ours = dicom::read_series(&file, &ReadLimits::default())
        .unwrap()
        .volume;
    assert_eq!(ours.dims(), [512, 512, 1]);
    let differing = (0..512 * 512)
        .filter(|&n| ours.value(n % 512, n / 512, 0) != Some(theirs[n]))
        .count();
    assert_eq!(differing, 0, "voxels that differ from GDCM's decoding");
    // Not a flat image: the check compares real anatomy.
    let (lo, hi) = ours.value_range();
    assert!(lo <= -1000.0 && hi >= 1000.0, "{lo}..{hi}");
}

/// `fixtures/ct_small_jpeg_lossless.dcm` is the pydicom CT sample transcoded by GDCM 3 (python-gdcm from PyPI,
/// `ImageChangeTransferSyntax` to JPEG Lossless, Non-Hierarchical, First-Order Prediction, 1.2.840.10008.1.2.4.70):
/// decoding it must give exactly the uncompressed original's HU.
#[test]
fn jpeg_lossless_decodes_to_the_uncompressed_values() {
    let fixture = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/ct_small_jpeg_lossless.dcm");
    let original = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct/single/pydicom_CT_small.dcm");
    let limits = carina_core::error::ReadLimits::default();
    let compressed = carina_core::formats::dicom::read_series(&fixture, &limits).unwrap();
    let plain = carina_core::formats::dicom::read_series(&original, &limits).unwrap();
    assert_eq!(compressed.volume.dims(), [128, 128, 1]);
    assert_eq!(compressed.volume.voxels(), plain.volume.voxels());
    assert!(compressed.volume.geometry_difference(&plain.volume) < 1e-9);
}
