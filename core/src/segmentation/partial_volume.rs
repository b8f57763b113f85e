//! The lumen's edge at half height. Region growing stops below soft tissue to stay out of the lung, so it misses
//! the boundary voxels that are mostly air but mixed with wall. A voxel next to the region joins it when it is
//! darker than halfway between the airway's air and the brightest tissue around it: the half-maximum edge of a
//! blurred step, which is where the true surface lies. Next to lung rather than wall the halfway level is close
//! to air, so this one-voxel step cannot leak.

use crate::volume::neighbourhood::for_26_neighbours;
use crate::volume::{CtVolume, VoxelMask, Voxels};

/// Adds to `mask` those of `candidates` (outside voxels with a face on it, each once, with their HU) that lie
/// within the half-height edge; returns them.
pub fn add_half_height_edge(
    mask: &mut VoxelMask,
    volume: &CtVolume,
    air_level: f32,
    candidates: &[(usize, f32)],
) -> Vec<usize> {
    match volume.voxels() {
        Voxels::I16(v) => edge_on(mask, |n| f32::from(v[n]), air_level, candidates),
        Voxels::F32(v) => edge_on(mask, |n| v[n], air_level, candidates),
    }
}

fn edge_on(
    mask: &mut VoxelMask,
    value: impl Fn(usize) -> f32,
    air_level: f32,
    candidates: &[(usize, f32)],
) -> Vec<usize> {
    let dims = mask.grid.dims;
    // The decision reads the mask as it was, so the order does not matter.
    let mut added = Vec::new();
    // Tissue is taken no brighter than soft tissue, so a voxel above this can never be edge: most candidates
    // are wall, and need no look around.
    const SOFT_TISSUE_HU: f32 = 100.0;
    let never = 0.5 * (air_level + SOFT_TISSUE_HU);
    for &(m, hu) in candidates {
        if hu >= never {
            continue;
        }
        let mut tissue = f32::MIN;
        for_26_neighbours(dims, m, |q| {
            if !mask.inside[q] {
                tissue = tissue.max(value(q));
            }
        });
        // Bone or contrast next to the airway would raise the level past what a wall gives; soft tissue is enough.
        let tissue = tissue.max(hu).min(SOFT_TISSUE_HU);
        if hu < 0.5 * (air_level + tissue) {
            added.push(m);
        }
    }
    for &m in &added {
        mask.inside[m] = true;
    }
    added
}
