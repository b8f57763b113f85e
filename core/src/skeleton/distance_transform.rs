//! Exact Euclidean distance transform in millimetres on anisotropic voxels (Felzenszwalb & Huttenlocher 2012:
//! a lower envelope of parabolas along each axis in turn, each axis weighted by its spacing), linear in the
//! number of voxels.

use crate::volume::VoxelMask;

/// Squared distances on the box around a mask (with one voxel of outside around it), indexed by grid voxel.
#[derive(Debug, Clone)]
pub struct DepthMap {
    lo: [usize; 3],
    dims: [usize; 3],
    grid_dims: [usize; 3],
    values: Vec<f32>,
}

impl DepthMap {
    /// Squared distance (mm²) of grid voxel `n`; 0 outside the mask's box.
    pub fn at(&self, n: usize) -> f32 {
        let [nx, ny, _] = self.grid_dims;
        let c = [n % nx, (n / nx) % ny, n / (nx * ny)];
        let mut b = [0usize; 3];
        for a in 0..3 {
            if c[a] < self.lo[a] || c[a] >= self.lo[a] + self.dims[a] {
                return 0.0;
            }
            b[a] = c[a] - self.lo[a];
        }
        self.values[b[0] + self.dims[0] * (b[1] + self.dims[1] * b[2])]
    }
}

/// Squared distance, mm², from each voxel centre of `mask` to the nearest voxel outside it, computed on the
/// mask's box only (an airway fills a few per cent of a chest CT).
pub fn squared_distance_to_outside(mask: &VoxelMask) -> DepthMap {
    let g = &mask.grid;
    let grid_dims = g.dims;
    let Some((lo, hi)) = mask.bounding_box() else {
        return DepthMap {
            lo: [0; 3],
            dims: [0; 3],
            grid_dims,
            values: Vec::new(),
        };
    };
    let lo = lo.map(|x| x.saturating_sub(1));
    let hi = [0, 1, 2].map(|a| (hi[a] + 1).min(grid_dims[a] - 1));
    let dims = [0, 1, 2].map(|a| hi[a] - lo[a] + 1);
    let spacing = g.spacing;
    let big = f64::from(f32::MAX) / 4.0;
    let mut d: Vec<f64> = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let inside = mask.inside[g.index([lo[0] + i, lo[1] + j, lo[2] + k])];
                d.push(if inside { big } else { 0.0 });
            }
        }
    }
    let strides = [1, dims[0], dims[0] * dims[1]];
    let longest = dims.iter().copied().max().unwrap_or(0);
    let mut f = vec![0f64; longest];
    let mut out = vec![0f64; longest];
    let mut v = vec![0usize; longest];
    let mut z = vec![0f64; longest + 1];
    for axis in 0..3 {
        let n = dims[axis];
        let s2 = spacing[axis] * spacing[axis];
        let (a, b) = match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        for u in 0..dims[a] {
            for w in 0..dims[b] {
                let base = u * strides[a] + w * strides[b];
                let mut any = false;
                for q in 0..n {
                    f[q] = d[base + q * strides[axis]];
                    any |= f[q] != 0.0;
                }
                // A line all outside stays all zero: most of an airway's box.
                if !any {
                    continue;
                }
                envelope(&f[..n], s2, big, &mut v, &mut z, &mut out[..n]);
                for q in 0..n {
                    d[base + q * strides[axis]] = out[q];
                }
            }
        }
    }
    DepthMap {
        lo,
        dims,
        grid_dims,
        values: d.into_iter().map(|x| x.min(big) as f32).collect(),
    }
}

/// One axis: out[p] = min_q (s2·(p − q)² + f[q]).
fn envelope(f: &[f64], s2: f64, big: f64, v: &mut [usize], z: &mut [f64], out: &mut [f64]) {
    let n = f.len();
    // Only finite samples make parabolas; a line with none stays as it is.
    let mut k: isize = -1;
    for q in 0..n {
        if f[q] >= big {
            continue;
        }
        loop {
            if k < 0 {
                k = 0;
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            let p = v[k as usize];
            let s = ((f[q] + s2 * (q * q) as f64) - (f[p] + s2 * (p * p) as f64))
                / (2.0 * s2 * (q as f64 - p as f64));
            if s <= z[k as usize] {
                k -= 1;
                continue;
            }
            k += 1;
            v[k as usize] = q;
            z[k as usize] = s;
            z[k as usize + 1] = f64::INFINITY;
            break;
        }
    }
    if k < 0 {
        out.copy_from_slice(f);
        return;
    }
    let mut j = 0usize;
    for (p, o) in out.iter_mut().enumerate() {
        while z[j + 1] < p as f64 {
            j += 1;
        }
        let q = v[j];
        *o = s2 * ((p as f64 - q as f64).powi(2)) + f[q];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelGrid;
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn matches_brute_force_on_anisotropic_voxels() {
        let grid = VoxelGrid {
            dims: [9, 7, 5],
            spacing: Vector3::new(0.7, 1.1, 2.5),
            origin: Vector3::zeros(),
            direction: Matrix3::identity(),
        };
        let mut mask = VoxelMask::empty(grid.clone());
        for n in 0..mask.inside.len() {
            let [i, j, k] = grid.coords(n);
            mask.inside[n] = (i * 7 + j * 3 + k * 5) % 11 != 0;
        }
        let d = squared_distance_to_outside(&mask);
        for n in 0..mask.inside.len() {
            let got = d.at(n);
            let brute = (0..mask.inside.len())
                .filter(|&m| !mask.inside[m])
                .map(|m| (grid.position(n) - grid.position(m)).norm_squared())
                .fold(f64::INFINITY, f64::min);
            assert!(
                (f64::from(got) - brute).abs() < 1e-3,
                "voxel {n}: {got} vs {brute}"
            );
        }
    }
}
