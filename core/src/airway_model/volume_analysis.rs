//! Stages 1–4 on one volume: mask, skeleton, mesh and control points, each with its report.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::mesh::{lumen_field, taubin, MeshTopology, TriangleMesh};
use crate::model_files::airway_report::{AirwayReport, ControlPointsReport, PhaseSource};
use crate::progress::{Progress, Stopped};
use crate::segmentation::{
    self, MaskLabels, SegmentationError, SegmentationOptions, SegmentationReport,
};
use crate::shape_model::control_points::{self, ControlPoints, RingOptions};
use crate::skeleton::{self, AirwaySkeleton, PruningOptions, SkeletonError, SkeletonReport};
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
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

impl From<SkeletonError> for AirwayError {
    fn from(e: SkeletonError) -> Self {
        match e {
            SkeletonError::Empty => Self::EmptySkeleton,
            SkeletonError::Stopped(s) => Self::Stopped(s),
        }
    }
}

// Not `#[from]`: that would also make it the error's source, and a report of the chain would say it twice.
impl From<SegmentationError> for AirwayError {
    fn from(e: SegmentationError) -> Self {
        match e {
            SegmentationError::Stopped(s) => Self::Stopped(s),
            e => Self::Segmentation(e),
        }
    }
}

/// What the airway stages start from.
pub enum AirwayInput<'a> {
    Ct(&'a CtVolume),
    /// A ready-made airway mask, and which of its voxels are airway.
    Mask(&'a CtVolume, MaskLabels<'a>),
}

#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// Seconds each stage took.
    pub timings_s: BTreeMap<String, f64>,
}

pub fn analyse(
    input: AirwayInput<'_>,
    options: &AirwayOptions,
    progress: &Progress<'_>,
) -> Result<AirwayAnalysis, AirwayError> {
    let mut timings_s = BTreeMap::new();
    let mut clock = std::time::Instant::now();
    let mut lap = |stage: &str| {
        timings_s.insert(stage.to_owned(), clock.elapsed().as_secs_f64());
        clock = std::time::Instant::now();
    };
    progress.enter("segmentation", 0.0)?;
    let segmentation_progress = progress.part(0.0, 0.25).named("segmentation: ");
    let (mask, segmentation, ct) = match input {
        AirwayInput::Ct(ct) => {
            let (m, r) =
                segmentation::segment_airway(ct, &options.segmentation, &segmentation_progress)?;
            (m, r, Some(ct))
        }
        AirwayInput::Mask(labels, which) => {
            let (m, r) = segmentation::clean_mask(labels, which, &segmentation_progress)?;
            (m, r, None)
        }
    };
    lap("segmentation");
    progress.enter("skeleton", 0.25)?;
    let (skeleton, skeleton_report) = skeleton::skeletonize(
        &mask,
        &options.pruning,
        &progress.part(0.25, 0.5).named("skeleton: "),
    )?;
    lap("skeleton");
    progress.enter("mesh", 0.5)?;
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
    progress.enter("mesh: marching cubes", 0.6)?;
    let mut mesh = field.surface(&mask.grid);
    progress.enter("mesh: smoothing", 0.7)?;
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
    lap("mesh");
    progress.enter("control points", 0.75)?;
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
    lap("control points");
    progress.check()?;
    progress.report("done", 1.0);
    Ok(AirwayAnalysis {
        mask,
        segmentation,
        skeleton,
        skeleton_report,
        mesh,
        mesh_report,
        control_points,
        timings_s,
    })
}

impl AirwayAnalysis {
    /// `report.json` of the airway stages on this volume.
    pub fn report(&self, source: PhaseSource) -> AirwayReport {
        AirwayReport {
            source,
            segmentation: self.segmentation.clone(),
            skeleton: self.skeleton_report.clone(),
            mesh: self.mesh_report.clone(),
            control_points: ControlPointsReport {
                points: self.control_points.points.len(),
                rays_missed: self.control_points.missed,
                choices: [
                    "at samples about 4 mm apart along each branch (not in its first fifth, where the plane cuts \
                     the junction's bulge, nor near a terminal tip), a ring of 12 rays in the plane across the \
                     centre line, cast to the mesh",
                    "the angular reference carried by parallel transport from the trachea, where it starts as the \
                     patient's anterior",
                    "each ring recentred twice on its own centroid (the voxel centre line sits up to half a voxel \
                     off); a ray meeting no surface within 3 radii + 3 mm puts its point at the branch radius and \
                     is counted in rays_missed",
                ]
                .map(String::from)
                .to_vec(),
            },
            timings_s: self.timings_s.clone(),
        }
    }
}
