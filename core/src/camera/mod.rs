//! The bronchoscope camera: intrinsics, lens distortion and where it sits relative to the EM sensor.

mod calibration;
mod opencv_storage;

pub use calibration::{CameraCalibration, LensModel};
pub use opencv_storage::{read_calibration, read_calibration_bytes, sniff, write_calibration_yaml};
