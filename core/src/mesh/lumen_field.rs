//! The scalar field whose 0.5 level is the lumen surface, on the box around a mask.
//!
//! From CT, the field is the CT itself normalised locally between the airway's air level and the tissue beside
//! each boundary voxel, so that 0.5 is the half-height edge that the segmentation used and the surface falls
//! between voxels where the partial volume puts it (sub-voxel), whether the wall or the lung lies behind it.
//! The mask decides which side of 0.5 each voxel is on, so the surface has the mask's topology. From a mask
//! alone the field is the mask, lightly blurred.

use nalgebra::Vector3;

use super::{marching_cubes::marching_cubes, TriangleMesh};
use crate::segmentation::morphology::{for_26_neighbours, for_face_neighbours};
use crate::volume::{CtVolume, VoxelGrid, VoxelMask};

/// Values on a box of the grid: voxel `(i, j, k)` of the box is voxel `offset + (i, j, k)` of the grid.
#[derive(Debug, Clone)]
pub struct LumenField {
    pub values: Vec<f32>,
    pub dims: [usize; 3],
    pub offset: [usize; 3],
}

impl LumenField {
    /// The 0.5 iso-surface in world coordinates.
    pub fn surface(&self, grid: &VoxelGrid) -> TriangleMesh {
        let offset = Vector3::new(
            self.offset[0] as f64,
            self.offset[1] as f64,
            self.offset[2] as f64,
        );
        marching_cubes(&self.values, self.dims, 0.5, |q| {
            grid.voxel_to_world(q + offset).into()
        })
    }
}

fn padded_box(mask: &VoxelMask, pad: usize) -> ([usize; 3], [usize; 3]) {
    let (lo, hi) = mask.bounding_box().unwrap_or(([0; 3], [0; 3]));
    let dims = mask.grid.dims;
    let lo = lo.map(|x| x.saturating_sub(pad));
    let hi = [0, 1, 2].map(|a| (hi[a] + pad).min(dims[a] - 1));
    (lo, [0, 1, 2].map(|a| hi[a] - lo[a] + 1))
}

/// The locally normalised CT around `mask`.
pub fn from_ct(ct: &CtVolume, mask: &VoxelMask, air_level: f32) -> LumenField {
    let grid = &mask.grid;
    let (offset, dims) = padded_box(mask, 2);
    let value = |n: usize| ct.voxels().get(n).unwrap_or(f32::MAX);
    let mut values = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let n = grid.index([offset[0] + i, offset[1] + j, offset[2] + k]);
                let inside = mask.inside[n];
                let mut boundary = false;
                for_face_neighbours(grid.dims, n, |m| boundary |= mask.inside[m] != inside);
                if !boundary {
                    values.push(if inside { 0.0 } else { 1.0 });
                    continue;
                }
                let mut tissue = value(n);
                for_26_neighbours(grid.dims, n, |m| {
                    if !mask.inside[m] {
                        tissue = tissue.max(value(m));
                    }
                });
                let tissue = tissue.clamp(air_level + 150.0, 100.0);
                let g = (value(n) - air_level) / (tissue - air_level);
                values.push(if inside { g.min(0.49) } else { g.max(0.51) });
            }
        }
    }
    LumenField {
        values,
        dims,
        offset,
    }
}

/// The mask (0 inside, 1 outside) blurred with a Gaussian of σ = 0.7 voxel, so that marching cubes places the
/// surface between the voxels rather than on a staircase of half-voxel steps.
pub fn from_mask(mask: &VoxelMask) -> LumenField {
    let grid = &mask.grid;
    let (offset, dims) = padded_box(mask, 3);
    let mut values: Vec<f32> = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let n = grid.index([offset[0] + i, offset[1] + j, offset[2] + k]);
                values.push(if mask.inside[n] { 0.0 } else { 1.0 });
            }
        }
    }
    let sigma = 0.7f32;
    let kernel: Vec<f32> = {
        let w: Vec<f32> = (-2i32..=2)
            .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
            .collect();
        let sum: f32 = w.iter().sum();
        w.iter().map(|x| x / sum).collect()
    };
    let strides = [1, dims[0], dims[0] * dims[1]];
    for axis in 0..3 {
        let mut out = values.clone();
        for (n, o) in out.iter_mut().enumerate() {
            let c = [
                n % dims[0],
                (n / dims[0]) % dims[1],
                n / (dims[0] * dims[1]),
            ];
            let mut acc = 0.0;
            for (t, w) in kernel.iter().enumerate() {
                let x = c[axis] as i64 + t as i64 - 2;
                // Beyond the box the field is outside (1), as the padding says.
                acc += w * if x < 0 || x >= dims[axis] as i64 {
                    1.0
                } else {
                    values[(n as i64 + (x - c[axis] as i64) * strides[axis] as i64) as usize]
                };
            }
            *o = acc;
        }
        values = out;
    }
    // The mask decides the side, as from CT.
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let n = grid.index([offset[0] + i, offset[1] + j, offset[2] + k]);
                let b = i + dims[0] * (j + dims[1] * k);
                values[b] = if mask.inside[n] {
                    values[b].min(0.49)
                } else {
                    values[b].max(0.51)
                };
            }
        }
    }
    LumenField {
        values,
        dims,
        offset,
    }
}
