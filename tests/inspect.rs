//! `carina inspect` on the real samples in ../shared/data: one JSON object and exit 0, or the problem and exit 2.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn sample(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(relative)
}

fn inspect(path: &std::path::Path) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_carina"))
        .arg("inspect")
        .arg(path)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn a_nifti_ct_is_summarised() {
    let (code, stdout, _) = inspect(&sample("ct/totalseg_example_ct_sm.nii.gz"));
    assert_eq!(code, 0);
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["kind"], "ct_volume");
    assert_eq!(summary["format"], "nifti-1");
    assert_eq!(summary["dims"], serde_json::json!([122, 101, 30]));
    assert_eq!(summary["spacing"], serde_json::json!([3.0, 3.0, 3.0]));
    assert_eq!(
        summary["direction"],
        serde_json::json!([-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0])
    );
    assert_eq!(summary["hu_range"], serde_json::json!([-1100.0, 1207.0]));
    assert_eq!(summary["warnings"].as_array().unwrap().len(), 1);
}

#[test]
fn what_cannot_be_read_exits_2_naming_the_file() {
    let missing = sample("ct/no-such-file.nii");
    let (code, stdout, stderr) = inspect(&missing);
    assert_eq!(code, 2);
    assert!(stdout.is_empty());
    assert!(stderr.contains("no-such-file.nii"), "{stderr}");
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("notes.txt");
    std::fs::write(&junk, "not a volume").unwrap();
    let (code, _, stderr) = inspect(&junk);
    assert_eq!(code, 2);
    assert!(
        stderr.contains("notes.txt") && stderr.contains("no NDI header row"),
        "{stderr}"
    );
    let binary = dir.path().join("blob.bin");
    std::fs::write(&binary, [0xffu8, 0xfe, 0x00, 0x81, 0x92]).unwrap();
    let (code, _, stderr) = inspect(&binary);
    assert_eq!(code, 2);
    assert!(
        stderr.contains("blob.bin") && stderr.contains("not a file carina reads"),
        "{stderr}"
    );
}

#[test]
fn every_tracking_sample_is_summarised() {
    for (name, tools) in [
        ("em/ndi/NDIdata_snakeravenTest_2_2_21.csv", 4),
        ("em/plus/NwirePhantomFreehandCropped.igs.mha", 4),
        ("em/plus/Prostate10_tracker.igs.mha", 1),
        ("em/plus/SlidingProbeTrackingData.igs.mha", 3),
        ("em/plus/SyntheticTrackerBuffer20.igs.mha", 1),
        (
            "em/plus/WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha",
            3,
        ),
    ] {
        let (code, stdout, stderr) = inspect(&sample(name));
        assert_eq!(code, 0, "{name}: {stderr}");
        let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(summary["kind"], "tracking_log", "{name}");
        assert_eq!(summary["tools"].as_array().unwrap().len(), tools, "{name}");
        assert!(
            summary["time_range"][0].as_f64().unwrap()
                <= summary["time_range"][1].as_f64().unwrap()
        );
    }
    let (_, stdout, _) = inspect(&sample("em/ndi/NDIdata_snakeravenTest_2_2_21.csv"));
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        summary["tools"][0],
        serde_json::json!({"name": "sensor a", "samples": 158, "valid": 156, "dof": 6})
    );
}

#[test]
fn the_opencv_calibration_is_summarised() {
    let (code, stdout, stderr) = inspect(&sample("calib/opencv_realsense_gen2_calibration.yml"));
    assert_eq!(code, 0, "{stderr}");
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["kind"], "camera_calibration");
    assert_eq!(summary["model"], "pinhole_radial_tangential");
    assert_eq!(summary["image_size"], serde_json::json!([640, 480]));
    assert_eq!(summary["fx"], 683.748_133_231_960_1);
    assert_eq!(summary["distortion"].as_array().unwrap().len(), 5);
}

#[test]
fn dicom_series_and_files_are_summarised() {
    let (code, stdout, stderr) = inspect(&sample("ct/totalseg_example_ct_dicom"));
    assert_eq!(code, 0, "{stderr}");
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["format"], "dicom");
    assert_eq!(summary["dims"], serde_json::json!([512, 512, 20]));
    assert_eq!(
        summary["origin"],
        serde_json::json!([-249.51171875, -437.51171875, -804.5])
    );
    assert_eq!(summary["hu_range"], serde_json::json!([-1024.0, 1839.0]));
    for single in [
        "ct/single/pydicom_CT_small.dcm",
        "ct/single/pydicom-data_eCT_Supplemental.dcm",
    ] {
        let (code, stdout, stderr) = inspect(&sample(single));
        assert_eq!(code, 0, "{single}: {stderr}");
        let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(summary["kind"], "ct_volume", "{single}");
    }
}

#[test]
fn a_video_is_summarised() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scope.avi");
    let status = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc2=size=352x288:rate=25",
            "-frames:v",
            "12",
            "-c:v",
            "mjpeg",
        ])
        .arg(&path)
        .status()
        .unwrap();
    assert!(status.success());
    let (code, stdout, stderr) = inspect(&path);
    assert_eq!(code, 0, "{stderr}");
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["kind"], "video");
    assert_eq!(summary["codec"], "mjpeg");
    assert_eq!(summary["frames"], 12);
    assert_eq!(summary["width"], 352);
    assert_eq!(summary["fps"], 25.0);
    assert_eq!(summary["interlaced"], false);
}

#[test]
fn a_folder_of_frames_is_a_video() {
    let dir = tempfile::tempdir().unwrap();
    for n in 0..5 {
        let status = Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-f",
                "lavfi",
                "-i",
                "testsrc2=size=160x120",
                "-frames:v",
                "1",
            ])
            .arg(dir.path().join(format!("frame{n}.jpg")))
            .status()
            .unwrap();
        assert!(status.success());
    }
    let (code, stdout, stderr) = inspect(dir.path());
    assert_eq!(code, 0, "{stderr}");
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["kind"], "video");
    assert_eq!(summary["format"], "image-sequence-folder");
    assert_eq!(summary["frames"], 5);
    assert_eq!(summary["codec"], "jpeg");
    assert_eq!(summary["fps_assumed"], true);
}
