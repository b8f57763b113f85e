//! `report.json` of one volume's airway stages (format `carina-airway-report`): what segmentation, the skeleton,
//! the mesh and the control points found and chose, and how long each took.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::VersionedJson;
use crate::airway_model::volume_analysis::MeshReport;
use crate::segmentation::SegmentationReport;
use crate::skeleton::SkeletonReport;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AirwayReport {
    /// What the volume was: a path, or an asset's file name.
    pub source: PhaseSource,
    pub segmentation: SegmentationReport,
    pub skeleton: SkeletonReport,
    pub mesh: MeshReport,
    pub control_points: ControlPointsReport,
    /// Seconds per stage (`segmentation`, `skeleton`, `mesh`, `control points`).
    pub timings_s: BTreeMap<String, f64>,
}

/// Where a phase's volume came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseSource {
    /// The file's path (command line) or name (asset).
    pub name: String,
    /// The asset's id, when the volume was one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub asset: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ControlPointsReport {
    pub points: usize,
    pub rays_missed: usize,
    pub choices: Vec<String>,
}

impl VersionedJson for AirwayReport {
    const FORMAT: &'static str = "carina-airway-report";
    const VERSION: u32 = 1;
}
