//! Every input the fuzz targets (`core/fuzz/`) found to crash or exhaust memory, kept here so that the bug
//! stays fixed. Each file is named `<target>-<what libFuzzer called it>`; each must now give a clear error or a
//! value whose invariants hold, the same checks the fuzz targets make.

use std::path::PathBuf;

// As carina's binaries do, so that the DICOM findings replay as errors rather than gigabyte reservations.
#[global_allocator]
static ALLOCATOR: carina_core::allocation_cap::CappedAllocator =
    carina_core::allocation_cap::CappedAllocator;

use carina_core::em::{self, TrackingLog};
use carina_core::error::ReadLimits;
use carina_core::formats::{dicom, metaimage, nifti, nrrd, VolumeFile};
use carina_core::FormatError;

fn limits() -> ReadLimits {
    ReadLimits {
        max_voxels: 1 << 24,
        max_decompressed_bytes: 256 << 20,
    }
}

fn check_volume(name: &str, result: Result<VolumeFile, FormatError>) {
    match result {
        Err(e) => assert!(!e.problem.is_empty(), "{name}"),
        Ok(file) => {
            let [nx, ny, nz] = file.volume.dims();
            assert_eq!(file.volume.voxels().len(), nx * ny * nz, "{name}");
        }
    }
}

fn check_log(name: &str, result: Result<TrackingLog, FormatError>) {
    let Ok(log) = result else {
        return;
    };
    for tool in &log.tools {
        assert!(
            tool.samples.windows(2).all(|w| w[0].time <= w[1].time),
            "{name}: {} out of time order",
            tool.name
        );
        for s in tool.samples.iter().filter(|s| s.is_valid()) {
            assert!(s.position.iter().all(|p| p.is_finite()), "{name}");
            assert!(
                (s.rotation.norm() - 1.0).abs() < 1e-6,
                "{name}: {:?}",
                s.rotation
            );
        }
    }
}

#[test]
fn every_recorded_fuzz_finding_is_handled() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let data = std::fs::read(&path).unwrap();
        let (target, _) = name.split_once('-').unwrap();
        let text = std::str::from_utf8(&data).ok();
        match target {
            "nifti" => check_volume(
                &name,
                nifti::read_bytes(
                    &name,
                    &data,
                    &nifti::NiftiOptions {
                        limits: limits(),
                        ..Default::default()
                    },
                ),
            ),
            "metaimage" => check_volume(&name, metaimage::read_bytes(&name, &data, &limits())),
            "nrrd" => check_volume(&name, nrrd::read_bytes(&name, &data, &limits())),
            "dicom" => check_volume(
                &name,
                dicom::read_series_bytes(&name, data.clone(), &limits()),
            ),
            "plus_sequence" => check_log(&name, em::read_plus_sequence(&name, &data)),
            "ndi_csv" => check_log(&name, em::read_ndi_csv(&name, text.unwrap_or(""))),
            "plain_csv" => check_log(&name, em::read_plain_csv(&name, text.unwrap_or(""))),
            "camera_calibration" => {
                let _ = carina_core::camera::read_calibration_bytes(&name, &data);
            }
            other => panic!("{name}: unknown target {other}"),
        }
        seen += 1;
    }
    assert!(seen > 0, "no findings recorded in {}", dir.display());
    // Several findings are files of a kilobyte that once reserved gigabytes: none may now.
    // Linux reports the peak in /proc; where it cannot be read the check cannot be made, and says so.
    let status = std::fs::read_to_string("/proc/self/status")
        .expect("/proc/self/status holds the process's peak memory (VmHWM)");
    let peak_kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("a VmHWM line in /proc/self/status");
    assert!(
        peak_kb < 512 * 1024,
        "replaying the findings peaked at {peak_kb} kB"
    );
}
