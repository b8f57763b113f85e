//! `manifest.json` of a generated phantom (format `carina-phantom-manifest`): where each of its files lies,
//! relative to the manifest's folder, and the facts of the run (seed, preset, video size, EM noise).

use serde::{Deserialize, Serialize};

use super::VersionedJson;
use crate::phantom::bronchoscope_render::Damage;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhantomManifest {
    pub seed: u64,
    /// `demo` or `paper`.
    pub preset: String,
    pub ct_phases: Vec<CtPhaseEntry>,
    pub video: VideoEntry,
    pub em: EmEntry,
    pub calibration: CalibrationEntry,
    pub ground_truth: GroundTruthEntry,
    /// The airway tree's centre lines and bifurcations, reference state.
    pub tree: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CtPhaseEntry {
    /// The NIfTI file.
    pub path: String,
    /// The breathing phase, 0 to 1 (0: end of exhalation).
    pub phase: f64,
    /// The breathing mode's coefficient at this phase.
    pub b1: f64,
    /// The same volume as a DICOM series folder, when written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dicom: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoEntry {
    pub path: String,
    pub fps: f64,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    /// The field order and spacing, in words.
    pub interlaced: String,
    /// The folder of lossless PNG frames, when written.
    pub png_frames: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmEntry {
    /// The logs' format (`ndi-track-csv`).
    pub format: String,
    /// The 5-DoF sensor at the bronchoscope's tip.
    pub tip: String,
    /// The 6-DoF reference sensor on the chest.
    pub reference: String,
    /// Both tools in one PLUS sequence.
    pub plus_sequence: String,
    pub rate_hz: f64,
    pub tip_tool: String,
    pub reference_tool: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationEntry {
    /// The camera's intrinsics and distortion (OpenCV YAML), and the sensor-to-camera transform.
    pub camera: String,
    /// The EM field generator to CT transform and the fiducials it was found from.
    pub registration: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthEntry {
    /// Every video field's true pose, phase and damage (CSV).
    pub frames: String,
    /// Each CT phase's true surface and bifurcations.
    pub phases: String,
    /// The breathing field and cycle.
    pub breathing: String,
    pub em_position_rms_mm: f64,
    pub em_axis_rms_deg: f64,
    /// The interval of the EM distortion burst, seconds on the video's clock.
    pub em_distortion_burst_s: [f64; 2],
    pub damaged_frames: Vec<DamagedFrame>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DamagedFrame {
    pub frame: usize,
    pub damage: Damage,
}

impl VersionedJson for PhantomManifest {
    const FORMAT: &'static str = "carina-phantom-manifest";
    const VERSION: u32 = 1;
}

impl PhantomManifest {
    /// The manifest of the phantom in `folder`.
    pub fn read_from(folder: &std::path::Path) -> Result<Self, crate::FormatError> {
        Self::read(&folder.join("manifest.json"))
    }
}
