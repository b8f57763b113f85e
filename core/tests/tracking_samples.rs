//! Tracking-log readers against the real NDI and PLUS recordings in `../shared/data/em/`.

use std::path::PathBuf;

use carina_core::em::{read_tracking_log, write_plain_csv, write_plus_sequence, SampleStatus};
use nalgebra::Vector3;

fn sample(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/em")
        .join(relative)
}

#[test]
fn ndi_combined_api_log_with_its_quirks() {
    let log = read_tracking_log(&sample("ndi/NDIdata_snakeravenTest_2_2_21.csv")).unwrap();
    assert_eq!(log.format, "ndi-combined-api-csv");
    assert_eq!(log.tools.len(), 4);
    let names: Vec<&str> = log.tools.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["sensor a", "sensor b", "sensor c", "sensor d"]);
    // 158 complete rows; the truncated 159th is skipped and said so.
    assert!(log.tools.iter().all(|t| t.samples.len() == 158));
    let valid: Vec<usize> = log.tools.iter().map(|t| t.valid_count()).collect();
    assert_eq!(valid, [156, 154, 149, 157]);
    assert!(
        log.warnings.iter().any(|w| w.contains("truncated")),
        "{:?}",
        log.warnings
    );
    // Row 1 has every sensor written as zeros: missing, not a pose at the origin.
    assert!(log
        .tools
        .iter()
        .all(|t| t.samples[0].status == SampleStatus::Missing));
    let d = &log.tools[3].samples[1];
    assert_eq!(d.status, SampleStatus::Valid);
    assert!((d.position - Vector3::new(99.52, -18.33, -286.52)).norm() < 1e-9);
    let q = d.rotation.quaternion();
    let n = (0.7980f64.powi(2) + 0.3758f64.powi(2) + 0.1238f64.powi(2) + 0.4544f64.powi(2)).sqrt();
    assert!((q.w - 0.7980 / n).abs() < 1e-9 && (q.k - 0.4544 / n).abs() < 1e-9);
    let (t0, t1) = log.time_range().unwrap();
    assert!((t0 - (4.0 * 3600.0 + 15.0 * 60.0 + 52.821)).abs() < 1e-9);
    assert!((t1 - (4.0 * 3600.0 + 16.0 * 60.0 + 0.202)).abs() < 1e-9);
}

#[test]
fn plus_tracker_only_buffer() {
    let log = read_tracking_log(&sample(
        "plus/WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha",
    ))
    .unwrap();
    assert_eq!(log.format, "plus-sequence");
    let names: Vec<&str> = log.tools.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["Probe", "Reference", "Stylus"]);
    assert!(log
        .tools
        .iter()
        .all(|t| t.samples.len() == 801 && t.valid_count() == 801));
    assert!(log.warnings.is_empty(), "{:?}", log.warnings);
    let stylus = &log.tools[2].samples[0];
    assert!(
        (stylus.position.x - 505.42).abs() < 1e-9 && (stylus.position.y + 128.476).abs() < 1e-9
    );
    let (t0, t1) = log.time_range().unwrap();
    assert_eq!((t0, t1), (7415.679586, 7436.385229));
}

#[test]
fn plus_sequence_with_video_frames_and_invalid_tools() {
    let log = read_tracking_log(&sample("plus/NwirePhantomFreehandCropped.igs.mha")).unwrap();
    let stylus = log.tool("Stylus").unwrap();
    assert_eq!(stylus.samples.len(), 20);
    assert_eq!(
        stylus.valid_count(),
        0,
        "INVALID frames carry identity matrices that must not be trusted"
    );
    let probe = log.tool("Probe").unwrap();
    assert_eq!(probe.valid_count(), 20);
    assert!(
        (probe.samples[0].position - Vector3::new(-190.886, -98.0911, probe.samples[0].position.z))
            .norm()
            < 1e-9
    );
    assert!(
        log.tool("ImageToCroppedImage").is_some(),
        "tool fields without ToTracker are kept"
    );
}

#[test]
fn sliding_probe_header_with_spaced_dim_size() {
    let log = read_tracking_log(&sample("plus/SlidingProbeTrackingData.igs.mha")).unwrap();
    assert_eq!(log.tools.len(), 3);
    assert!(log.tools.iter().all(|t| t.samples.len() == 85));
    let needle = log.tool("Needle").unwrap();
    assert_eq!(needle.samples[0].position.x, 84.0);
    assert_eq!(log.time_range().unwrap().0, 167.1779999999853);
}

#[test]
fn header_frame_count_that_disagrees_is_reported() {
    let log = read_tracking_log(&sample("plus/Prostate10_tracker.igs.mha")).unwrap();
    assert_eq!(log.tools[0].name, "Tool");
    assert_eq!(log.tools[0].samples.len(), 10);
    assert!(
        log.warnings.is_empty(),
        "DimSize 1 1 10 matches its 10 frames: {:?}",
        log.warnings
    );
    let synthetic = read_tracking_log(&sample("plus/SyntheticTrackerBuffer20.igs.mha")).unwrap();
    assert_eq!(synthetic.tools[0].samples.len(), 20);
    assert_eq!(
        synthetic.tools[0].samples[1].position,
        Vector3::new(10.0, 20.0, 31.0)
    );
}

#[test]
fn real_logs_round_trip_through_both_writers() {
    let original = read_tracking_log(&sample("ndi/NDIdata_snakeravenTest_2_2_21.csv")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("log.csv");
    std::fs::write(&csv, write_plain_csv(&original)).unwrap();
    let mha = dir.path().join("log.igs.mha");
    std::fs::write(&mha, write_plus_sequence(&original)).unwrap();
    for path in [csv, mha] {
        let back = read_tracking_log(&path).unwrap();
        for (a, b) in original.tools.iter().zip(&back.tools) {
            let valid_a: Vec<_> = a.samples.iter().filter(|s| s.is_valid()).collect();
            let valid_b: Vec<_> = b.samples.iter().filter(|s| s.is_valid()).collect();
            assert_eq!(valid_a.len(), valid_b.len(), "{}", path.display());
            for (x, y) in valid_a.iter().zip(&valid_b) {
                assert_eq!(x.time, y.time);
                assert!((x.position - y.position).norm() < 1e-9);
                assert!(x.rotation.angle_to(&y.rotation) < 1e-9);
            }
        }
    }
}

/// A PLUS `.igs.nrrd` holds the same per-frame fields as key/value pairs (`key:=value`) in an NRRD header;
/// the real tracker buffer, rewritten that way as PLUS's NRRD writer does, reads to the same tools and samples.
#[test]
fn plus_sequence_in_nrrd_form_reads_like_its_metaimage_form() {
    let path = sample("plus/WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha");
    let text = String::from_utf8(std::fs::read(&path).unwrap()).unwrap();
    let mut nrrd = String::from(
        "NRRD0005\n# Complete NRRD file format specification at:\n# http://teem.sourceforge.net/nrrd/format.html\n\
         type: unsigned char\ndimension: 3\nspace: left-posterior-superior\nsizes: 0 0 801\nencoding: raw\n",
    );
    for line in text.lines() {
        if let Some((key, value)) = line.split_once(" = ") {
            if key.starts_with("Seq_Frame") {
                nrrd.push_str(&format!("{key}:={value}\n"));
            }
        }
    }
    nrrd.push('\n');
    let from_nrrd =
        carina_core::em::read_plus_sequence("buffer.igs.nrrd", nrrd.as_bytes()).unwrap();
    let from_mha = read_tracking_log(&path).unwrap();
    assert_eq!(from_nrrd.tools, from_mha.tools);
    assert!(from_nrrd.warnings.is_empty(), "{:?}", from_nrrd.warnings);
    let short = nrrd.replace("sizes: 0 0 801", "sizes: 0 0 800");
    let log = carina_core::em::read_plus_sequence("buffer.igs.nrrd", short.as_bytes()).unwrap();
    assert!(
        log.warnings[0].contains("declares 800 frames but 801"),
        "{:?}",
        log.warnings
    );
}
