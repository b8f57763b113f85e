#![no_main]
//! OpenCV FileStorage YAML and JSON calibrations.
use carina_core_fuzz::*;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(calibration) = carina_core::camera::read_calibration_bytes("fuzz.yml", data) {
        let _ = calibration.project(nalgebra::Point3::new(1.0, 2.0, 10.0));
        let _ = calibration.horizontal_fov_degrees();
    }
});
