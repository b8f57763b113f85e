//! What every fuzz target checks beyond "does not panic": a reader that says yes must hand back a value whose
//! invariants hold, so that the stages after it can trust it.

use carina_core::error::ReadLimits;
use carina_core::formats::VolumeFile;
use carina_core::em::TrackingLog;
use carina_core::FormatError;

/// Small enough that libFuzzer's 2 GB RSS limit is never the reason a run stops.
pub fn limits() -> ReadLimits {
    ReadLimits {
        max_voxels: 1 << 24,
        max_decompressed_bytes: 256 << 20,
    }
}

pub fn check_volume(result: Result<VolumeFile, FormatError>) {
    let Ok(file) = result else {
        return;
    };
    let volume = &file.volume;
    let [nx, ny, nz] = volume.dims();
    assert_eq!(volume.voxels().len(), nx * ny * nz);
    assert!(volume.voxel_count() as u64 <= limits().max_voxels);
    assert!(volume.spacing().iter().all(|s| s.is_finite() && *s > 0.0));
    assert!(volume.origin().iter().all(|o| o.is_finite()));
    let _ = volume.value_range();
    let corner = volume.voxel_to_world(nalgebra::Vector3::new(nx as f64, ny as f64, nz as f64));
    let back = volume.world_to_voxel(corner);
    assert!(back.iter().all(|v| v.is_finite()));
}

pub fn check_log(result: Result<TrackingLog, FormatError>) {
    let Ok(log) = result else {
        return;
    };
    for tool in &log.tools {
        assert!(tool.samples.windows(2).all(|w| w[0].time <= w[1].time));
        for sample in &tool.samples {
            assert!(sample.time.is_finite());
            if sample.is_valid() {
                assert!(sample.position.iter().all(|p| p.is_finite()));
                assert!((sample.rotation.norm() - 1.0).abs() < 1e-6);
            }
        }
    }
    let _ = log.time_range();
}
