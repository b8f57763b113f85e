//! Stage 2 of the airway model: the centre lines of the airway mask as a tree of branches.
//!
//! [`thinning`] reduces the mask to one-voxel curves with its topology; [`tree_graph`] turns the curves into the
//! rooted tree with radii (from the [`distance_transform`]), spurs pruned and generations counted.

pub mod centre_line;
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
        iso = isotropic(mask).ok_or(SkeletonError::Empty)?;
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

/// The mask on cubic voxels of its smallest spacing, over its box (plus a voxel), same origin convention.
fn isotropic(mask: &VoxelMask) -> Option<VoxelMask> {
    use crate::volume::VoxelGrid;
    use nalgebra::Vector3;
    let g = &mask.grid;
    let (lo, hi) = mask.bounding_box()?;
    let lo = lo.map(|x| x.saturating_sub(1));
    let hi = [0, 1, 2].map(|a| (hi[a] + 1).min(g.dims[a] - 1));
    let h = g.spacing.min();
    let extent = Vector3::from_fn(|a, _| (hi[a] - lo[a]) as f64 * g.spacing[a]);
    let dims = [0, 1, 2].map(|a| (extent[a] / h).floor() as usize + 1);
    let origin = g.voxel_to_world(Vector3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64));
    let grid = VoxelGrid {
        dims,
        spacing: Vector3::repeat(h),
        origin,
        direction: g.direction,
    };
    let at = |i: usize, j: usize, k: usize| -> f64 {
        let i = i.min(g.dims[0] - 1);
        let j = j.min(g.dims[1] - 1);
        let k = k.min(g.dims[2] - 1);
        f64::from(u8::from(mask.inside[g.index([i, j, k])]))
    };
    let mut field = vec![0f32; grid.len()];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                // Continuous index in the original grid.
                let q = Vector3::new(i as f64, j as f64, k as f64) * h;
                let c = Vector3::from_fn(|a, _| lo[a] as f64 + q[a] / g.spacing[a]);
                let b = c.map(|x| x.floor());
                let f = c - b;
                let (bi, bj, bk) = (b.x as usize, b.y as usize, b.z as usize);
                let mut v = 0.0;
                for (dk, wk) in [(0, 1.0 - f.z), (1, f.z)] {
                    for (dj, wj) in [(0, 1.0 - f.y), (1, f.y)] {
                        for (di, wi) in [(0, 1.0 - f.x), (1, f.x)] {
                            let w = wi * wj * wk;
                            if w > 0.0 {
                                v += w * at(bi + di, bj + dj, bk + dk);
                            }
                        }
                    }
                }
                field[grid.index([i, j, k])] = v as f32;
            }
        }
    }
    // Trilinear interpolation of a thick-slice mask still steps at every slice; a light blur ([1 2 1]/4 twice
    // per axis, σ ≈ 1 voxel) rounds the steps off before the cut.
    let strides = [1usize, dims[0], dims[0] * dims[1]];
    for axis in 0..3 {
        for _ in 0..2 {
            let src = field.clone();
            for (n, out) in field.iter_mut().enumerate() {
                let c = [
                    n % dims[0],
                    (n / dims[0]) % dims[1],
                    n / (dims[0] * dims[1]),
                ][axis];
                let before = if c > 0 { src[n - strides[axis]] } else { 0.0 };
                let after = if c + 1 < dims[axis] {
                    src[n + strides[axis]]
                } else {
                    0.0
                };
                *out = 0.25 * before + 0.5 * src[n] + 0.25 * after;
            }
        }
    }
    let mut out = VoxelMask::empty(grid);
    for (inside, &v) in out.inside.iter_mut().zip(&field) {
        *inside = v >= 0.5;
    }
    Some(out)
}
