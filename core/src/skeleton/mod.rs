//! Stage 2 of the airway model: the centre lines of the airway mask as a tree of branches.
//!
//! [`thinning`] reduces the mask to one-voxel curves with its topology; [`tree_graph`] turns the curves into the
//! rooted tree with radii (from the [`distance_transform`]), spurs pruned and generations counted.

pub mod centre_line;
pub mod distance_transform;
pub mod thinning;
pub mod tree_graph;

pub use tree_graph::{AirwaySkeleton, Bifurcation, PruningOptions, SkeletonBranch, SkeletonReport};

use crate::volume::VoxelMask;

/// Thins `mask` and builds its tree; `None` when nothing is left to thin.
pub fn skeletonize(
    mask: &VoxelMask,
    pruning: &PruningOptions,
) -> Option<(AirwaySkeleton, SkeletonReport)> {
    let depth = distance_transform::squared_distance_to_outside(mask);
    let voxels = thinning::thin(mask, &depth);
    let (skeleton, mut report) = tree_graph::build(mask, &voxels, &depth, pruning)?;
    report.choices.insert(
        0,
        "directional topology-preserving thinning (Lee et al. 1994: six sub-iterations; simple points by \
         26/6 topological numbers), re-checked in order of distance to the outside in mm"
            .into(),
    );
    Some((skeleton, report))
}
