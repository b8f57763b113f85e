//! `report.json` of the motion model (format `carina-model-report`): the shape model's measures, the
//! correspondence, the RBF basis and each phase's airway report.

use serde::{Deserialize, Serialize};

use super::{AirwayReport, VersionedJson};
use crate::deformation::rbf::Kernel;
use crate::shape_model::correspondence::DroppedBranch;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelReport {
    pub phases: usize,
    pub reference_phase: usize,
    /// Control points per phase.
    pub points: usize,
    pub modes: Vec<ModeShare>,
    /// C(m), m = 1, 2, …: the cumulative share of the variance.
    pub compactness: Vec<f64>,
    /// G(measures_modes) on the control points, mm (none with fewer than three phases).
    pub generalisation_mm: Option<f64>,
    /// G on the surfaces: the reference mesh deformed to each left-out phase against that phase's own mesh.
    pub generalisation_surface_mm: Option<f64>,
    /// S(measures_modes) on the control points, mm.
    pub specificity_mm: Option<f64>,
    pub specificity_surface_mm: Option<f64>,
    /// How many modes the measures use.
    pub measures_modes: usize,
    /// Each phase's shape coefficients.
    pub training_b: Vec<Vec<f64>>,
    pub correspondence: CorrespondenceReport,
    pub rbf: RbfReport,
    /// What was done and why, in words.
    pub choices: Vec<String>,
    /// Each phase's airway report, in the phases' order.
    #[serde(default)]
    pub phase_reports: Vec<AirwayReport>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModeShare {
    pub variance: f64,
    /// Share of the total variance.
    pub explained: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CorrespondenceReport {
    pub branches_matched: usize,
    pub junctions_passed: usize,
    pub branches_dropped: usize,
    pub dropped: Vec<DroppedBranch>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RbfReport {
    pub kernel: Kernel,
    pub centres: usize,
    /// Triangles of the reference mesh that turn over at ±3 σ of each mode.
    pub folds: Vec<Fold>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fold {
    pub mode: usize,
    pub b_sd: f64,
    pub folded_triangles: usize,
}

impl VersionedJson for ModelReport {
    const FORMAT: &'static str = "carina-model-report";
    const VERSION: u32 = 1;
}
