//! The scalar field whose 0.5 level is the lumen surface, on the box around a mask.
//!
//! From CT, the field is the CT itself normalised locally between the airway's air level and the tissue beside
//! each boundary voxel, so that 0.5 is the half-height edge that the segmentation used and the surface falls
//! between voxels where the partial volume puts it (sub-voxel), whether the wall or the lung lies behind it.
//! The mask decides which side of 0.5 each voxel is on, so the surface has the mask's topology. From a mask
//! alone the field is the mask, lightly blurred.

use nalgebra::Vector3;

use super::{marching_cubes::surface, TriangleMesh};
use crate::volume::neighbourhood::for_26_neighbours;
use crate::volume::{BitVolume, CtVolume, MaskRuns, VoxelGrid, VoxelMask, Voxels};

/// The field on a box of the grid: box voxel `(i, j, k)` is grid voxel `offset + (i, j, k)`. Only the voxels on
/// either side of the mask's boundary carry a value of their own; the others are 0 inside and 1 outside.
#[derive(Debug, Clone)]
pub struct LumenField {
    pub dims: [usize; 3],
    pub offset: [usize; 3],
    /// The box's inside voxels with one layer of outside around it.
    inside: BitVolume,
    /// Grid indices of the boundary voxels, ascending, and their values.
    boundary: Vec<usize>,
    values: Vec<f32>,
}

impl LumenField {
    /// The field at box voxel `(i, j, k)`; infinite off the box.
    pub fn at(&self, grid: &VoxelGrid, i: isize, j: isize, k: isize) -> f32 {
        let c = [i, j, k];
        if (0..3).any(|a| c[a] < 0 || c[a] >= self.dims[a] as isize) {
            return f32::INFINITY;
        }
        let n = grid.index([0, 1, 2].map(|a| self.offset[a] + c[a] as usize));
        match self.boundary.binary_search(&n) {
            Ok(slot) => self.values[slot],
            Err(_)
                if self.inside.get(
                    (j + 1) as usize + (self.dims[1] + 2) * (k + 1) as usize,
                    (i + 1) as usize,
                ) =>
            {
                0.0
            }
            Err(_) => 1.0,
        }
    }

    /// The 0.5 iso-surface in world coordinates.
    pub fn surface(&self, grid: &VoxelGrid) -> TriangleMesh {
        let offset = Vector3::new(
            self.offset[0] as f64,
            self.offset[1] as f64,
            self.offset[2] as f64,
        );
        surface(
            &self.inside,
            0.5,
            |i, j, k| self.at(grid, i, j, k),
            |q| grid.voxel_to_world(q + offset).into(),
        )
    }
}

fn padded_box(mask: &VoxelMask, runs: &MaskRuns, pad: usize) -> ([usize; 3], [usize; 3]) {
    let (lo, hi) = runs.bounding_box().unwrap_or(([0; 3], [0; 3]));
    let dims = mask.grid.dims;
    let lo = lo.map(|x| x.saturating_sub(pad));
    let hi = [0, 1, 2].map(|a| (hi[a] + pad).min(dims[a] - 1));
    (lo, [0, 1, 2].map(|a| hi[a] - lo[a] + 1))
}

/// The voxels with a face neighbour on the other side of the mask, ascending: the only ones a surface edge
/// can end at.
fn boundary_voxels(mask: &VoxelMask, runs: &MaskRuns) -> Vec<usize> {
    let (mut both, outer) = runs.face_boundary(mask);
    both.extend(outer);
    both.sort_unstable();
    both
}

/// The locally normalised CT around `mask`.
pub fn from_ct(ct: &CtVolume, mask: &VoxelMask, air_level: f32) -> LumenField {
    match ct.voxels() {
        Voxels::I16(v) => from_ct_values(|n| f32::from(v[n]), mask, air_level),
        Voxels::F32(v) => from_ct_values(|n| v[n], mask, air_level),
    }
}

fn from_ct_values(value: impl Fn(usize) -> f32, mask: &VoxelMask, air_level: f32) -> LumenField {
    let grid = &mask.grid;
    let runs = MaskRuns::of(mask);
    let (offset, dims) = padded_box(mask, &runs, 2);
    let boundary = boundary_voxels(mask, &runs);
    let values = boundary
        .iter()
        .map(|&n| {
            let inside = mask.inside[n];
            let mut tissue = value(n);
            for_26_neighbours(grid.dims, n, |m| {
                if !mask.inside[m] {
                    tissue = tissue.max(value(m));
                }
            });
            let tissue = tissue.clamp(air_level + 150.0, 100.0);
            let g = (value(n) - air_level) / (tissue - air_level);
            if inside {
                g.min(0.49)
            } else {
                g.max(0.51)
            }
        })
        .collect();
    LumenField {
        dims,
        offset,
        inside: BitVolume::of_box(&runs, offset, dims),
        boundary,
        values,
    }
}

/// The mask (0 inside, 1 outside) blurred with a Gaussian of σ = 0.7 voxel, so that marching cubes places the
/// surface between the voxels rather than on a staircase of half-voxel steps. The blur is taken at the
/// boundary voxels only, one axis after the other as a separable filter would.
pub fn from_mask(mask: &VoxelMask) -> LumenField {
    let grid = &mask.grid;
    let runs = MaskRuns::of(mask);
    let (offset, dims) = padded_box(mask, &runs, 3);
    let sigma = 0.7f32;
    let kernel: Vec<f32> = {
        let w: Vec<f32> = (-2i32..=2)
            .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let sum: f32 = w.iter().sum();
        w.iter().map(|x| x / sum).collect()
    };
    let g = grid.dims;
    // Outside the grid the field is outside (1), as the padding says.
    let outside = |i: i64, j: i64, k: i64| -> f32 {
        if i < 0 || j < 0 || k < 0 || i >= g[0] as i64 || j >= g[1] as i64 || k >= g[2] as i64 {
            1.0
        } else if mask.inside[grid.index([i as usize, j as usize, k as usize])] {
            0.0
        } else {
            1.0
        }
    };
    let boundary = boundary_voxels(mask, &runs);
    let values = boundary
        .iter()
        .map(|&n| {
            let [i, j, k] = grid.coords(n).map(|x| x as i64);
            let mut along_y = [0f32; 5];
            for (dz, slot) in along_y.iter_mut().enumerate() {
                let mut along_x = [0f32; 5];
                for (dy, sx) in along_x.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for (dx, w) in kernel.iter().enumerate() {
                        acc += w * outside(i + dx as i64 - 2, j + dy as i64 - 2, k + dz as i64 - 2);
                    }
                    *sx = acc;
                }
                let mut acc = 0.0;
                for (dy, w) in kernel.iter().enumerate() {
                    acc += w * along_x[dy];
                }
                *slot = acc;
            }
            let mut v = 0.0;
            for (dz, w) in kernel.iter().enumerate() {
                v += w * along_y[dz];
            }
            if mask.inside[n] {
                v.min(0.49)
            } else {
                v.max(0.51)
            }
        })
        .collect();
    LumenField {
        dims,
        offset,
        inside: BitVolume::of_box(&runs, offset, dims),
        boundary,
        values,
    }
}
