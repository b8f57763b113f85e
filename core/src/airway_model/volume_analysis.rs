//! Stages 1–4 on one volume: mask, skeleton, mesh and control points, each with its report.

use serde::Serialize;
use serde_json::json;

use crate::mesh::{lumen_field, taubin, MeshTopology, TriangleMesh};
use crate::segmentation::{
    self, MaskLabels, SegmentationError, SegmentationOptions, SegmentationReport,
};
use crate::shape_model::control_points::{self, ControlPoints, RingOptions};
use crate::skeleton::{self, AirwaySkeleton, PruningOptions, SkeletonReport};
use crate::volume::VoxelMask;
use crate::CtVolume;

#[derive(Debug, Clone, Copy, Default)]
pub struct AirwayOptions {
    pub segmentation: SegmentationOptions,
    pub pruning: PruningOptions,
    pub smoothing: taubin::TaubinOptions,
    pub rings: RingOptions,
}

#[derive(Debug, thiserror::Error)]
pub enum AirwayError {
    #[error("segmentation: {0}")]
    Segmentation(SegmentationError),
    #[error("skeleton: nothing is left after thinning the mask")]
    EmptySkeleton,
    #[error(
        "skeleton: the airway does not divide (one branch, no bifurcation); a model needs the tree"
    )]
    NoBifurcation,
    #[error("{0}")]
    Model(String),
}

// Not `#[from]`: that would also make it the error's source, and a report of the chain would say it twice.
impl From<SegmentationError> for AirwayError {
    fn from(e: SegmentationError) -> Self {
        Self::Segmentation(e)
    }
}

/// What the airway stages start from.
pub enum AirwayInput<'a> {
    Ct(&'a CtVolume),
    /// A ready-made airway mask, and which of its voxels are airway.
    Mask(&'a CtVolume, MaskLabels<'a>),
}

#[derive(Debug, Clone, Serialize)]
pub struct MeshReport {
    #[serde(flatten)]
    pub topology: MeshTopology,
    pub area_mm2: f64,
    pub volume_ml: f64,
    pub choices: Vec<String>,
}

pub struct AirwayAnalysis {
    pub mask: VoxelMask,
    pub segmentation: SegmentationReport,
    pub skeleton: AirwaySkeleton,
    pub skeleton_report: SkeletonReport,
    pub mesh: TriangleMesh,
    pub mesh_report: MeshReport,
    pub control_points: ControlPoints,
}

pub fn analyse(
    input: AirwayInput<'_>,
    options: &AirwayOptions,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<AirwayAnalysis, AirwayError> {
    progress("segmentation", 0.0);
    let (mask, segmentation, ct) = match input {
        AirwayInput::Ct(ct) => {
            let (m, r) = segmentation::segment_airway(ct, &options.segmentation)?;
            (m, r, Some(ct))
        }
        AirwayInput::Mask(labels, which) => {
            let (m, r) = segmentation::clean_mask(labels, which)?;
            (m, r, None)
        }
    };
    progress("skeleton", 0.25);
    let (skeleton, skeleton_report) =
        skeleton::skeletonize(&mask, &options.pruning).ok_or(AirwayError::EmptySkeleton)?;
    progress("mesh", 0.5);
    let (field, source) = match (ct, segmentation.air_level_hu) {
        (Some(ct), Some(air)) => (
            lumen_field::from_ct(ct, &mask, air),
            "the CT normalised locally between the air level and the tissue beside the edge (sub-voxel)",
        ),
        _ => (
            lumen_field::from_mask(&mask),
            "the mask blurred with a Gaussian of 0.7 voxel",
        ),
    };
    let mut mesh = field.surface(&mask.grid);
    taubin::smooth(&mut mesh, &options.smoothing);
    let topology = mesh.topology();
    let mesh_report = MeshReport {
        area_mm2: mesh.area(),
        volume_ml: mesh.signed_volume() / 1000.0,
        choices: vec![
            format!("marching cubes at level 0.5 of {source}, ambiguous faces resolved one way (watertight)"),
            format!(
                "Taubin λ|μ smoothing, {} iterations, λ = {}, μ = {} (no shrinkage); not decimated",
                options.smoothing.iterations, options.smoothing.lambda, options.smoothing.mu
            ),
        ],
        topology,
    };
    progress("control points", 0.75);
    let branches: Vec<(usize, Vec<f64>)> = skeleton
        .branches
        .iter()
        .map(|b| {
            let span = control_points::stable_span(b.generation, b.children.is_empty());
            (
                b.id,
                control_points::ring_fractions(b.length_mm, options.rings.spacing_mm, span),
            )
        })
        .collect();
    let control_points =
        control_points::control_points(&skeleton, &mesh, &branches, &options.rings);
    progress("done", 1.0);
    Ok(AirwayAnalysis {
        mask,
        segmentation,
        skeleton,
        skeleton_report,
        mesh,
        mesh_report,
        control_points,
    })
}

impl AirwayAnalysis {
    /// `report.json` of `carina airway`.
    pub fn report(&self) -> serde_json::Value {
        json!({
            "segmentation": self.segmentation,
            "skeleton": self.skeleton_report,
            "mesh": self.mesh_report,
            "control_points": {
                "points": self.control_points.points.len(),
                "rays_missed": self.control_points.missed,
                "choices": [
                    "at samples about 4 mm apart along each branch (not in its first fifth, where the plane cuts \
                     the junction's bulge, nor near a terminal tip), a ring of 12 rays in the plane across the \
                     centre line, cast to the mesh",
                    "the angular reference carried by parallel transport from the trachea, where it starts as the \
                     patient's anterior",
                    "each ring recentred twice on its own centroid (the voxel centre line sits up to half a voxel \
                     off); a ray meeting no surface within 3 radii + 3 mm puts its point at the branch radius and \
                     is counted in rays_missed",
                ],
            },
        })
    }
}
