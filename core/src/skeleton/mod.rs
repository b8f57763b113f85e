//! Stage 2 of the airway model: the centre lines of the airway mask as a tree of branches.
//!
//! [`thinning`] reduces the mask to one-voxel curves with its topology; [`tree_graph`] turns the curves into the
//! rooted tree with radii (from the [`distance_transform`]), spurs pruned and generations counted.

pub mod centre_line;
pub mod cubic_voxels;
pub mod distance_transform;
pub mod thinning;
pub mod tree_graph;

pub use tree_graph::{AirwaySkeleton, Bifurcation, PruningOptions, SkeletonBranch, SkeletonReport};

use crate::progress::{Progress, Stopped};
use crate::volume::VoxelMask;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SkeletonError {
    #[error("nothing is left after thinning the mask")]
    Empty,
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

/// Thins `mask` and builds its tree; [`SkeletonError::Empty`] when nothing is left to thin. Voxels more than 20 % longer on one
/// axis than another are first resampled to cubes of the smallest spacing (trilinear on the mask, blurred, cut at 0.5), on
/// the mask's box only: thinning counts neighbours, not millimetres, and thick slices leave staircases that it
/// turns into spurs (measured on the phantom at 1 × 1 × 2 mm: 77 branches for 63 before).
pub fn skeletonize(
    mask: &VoxelMask,
    pruning: &PruningOptions,
    progress: &Progress<'_>,
) -> Result<(AirwaySkeleton, SkeletonReport), SkeletonError> {
    let s = mask.grid.spacing;
    let anisotropic = s.max() > 1.2 * s.min();
    let iso;
    let work = if anisotropic {
        progress.enter("resampling to cubes", 0.0)?;
        iso = cubic_voxels::resample(mask).ok_or(SkeletonError::Empty)?;
        &iso
    } else {
        mask
    };
    progress.enter("distance transform", 0.1)?;
    let depth = distance_transform::squared_distance_to_outside(work);
    progress.enter("thinning", 0.2)?;
    let voxels = thinning::thin(work, &depth, progress)?;
    progress.enter("tree", 0.8)?;
    let (skeleton, mut report) =
        tree_graph::build(work, &voxels, &depth, pruning).ok_or(SkeletonError::Empty)?;
    report.choices.insert(
        0,
        "directional topology-preserving thinning (Lee et al. 1994: six sub-iterations; simple points by \
         26/6 topological numbers), re-checked in order of distance to the outside in mm"
            .into(),
    );
    if anisotropic {
        report.choices.insert(
            0,
            format!(
                "voxels of {:.2} × {:.2} × {:.2} mm resampled to {:.2} mm cubes (trilinear, blurred, cut at 0.5) on the \
                 mask's box before thinning",
                s.x,
                s.y,
                s.z,
                s.min()
            ),
        );
    }
    Ok((skeleton, report))
}
