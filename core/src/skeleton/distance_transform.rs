//! Exact Euclidean distance transform in millimetres on anisotropic voxels (Felzenszwalb & Huttenlocher 2012:
//! a lower envelope of parabolas along each axis in turn, each axis weighted by its spacing), linear in the
//! number of inside voxels and the lines through them.

use crate::volume::{MaskRuns, VoxelMask};

/// Squared distances (mm²) of the inside voxels of a mask, by grid index.
#[derive(Debug, Clone, Default)]
pub struct DepthMap {
    /// Grid indices of the inside voxels, ascending.
    indices: Vec<usize>,
    values: Vec<f32>,
}

impl DepthMap {
    /// Squared distance (mm²) of grid voxel `n`; 0 outside the mask.
    pub fn at(&self, n: usize) -> f32 {
        self.indices
            .binary_search(&n)
            .map_or(0.0, |slot| self.values[slot])
    }
}

/// A stable order of `keys` (each below `buckets`) by counting sort.
fn stable_order(keys: &[u32], buckets: usize) -> Vec<u32> {
    let mut start = vec![0u32; buckets + 1];
    for &k in keys {
        start[k as usize + 1] += 1;
    }
    for b in 0..buckets {
        start[b + 1] += start[b];
    }
    let mut order = vec![0u32; keys.len()];
    for (e, &k) in keys.iter().enumerate() {
        order[start[k as usize] as usize] = e as u32;
        start[k as usize] += 1;
    }
    order
}

/// Squared distance, mm², from each voxel centre of `mask` to the nearest voxel outside it. Works on the mask's
/// runs: along x a run's distances are its ends'; along y and z each line of inside voxels is solved on the
/// stretch from the voxel before its first to the voxel after its last, because an outside voxel beyond those
/// two is never nearer than they are. The cost follows the airway, not its box.
pub fn squared_distance_to_outside(mask: &VoxelMask) -> DepthMap {
    let runs = MaskRuns::of(mask);
    let [nx, ny, nz] = runs.dims;
    let spacing = mask.grid.spacing;
    let big = f64::from(f32::MAX) / 4.0;
    let indices = runs.indices();
    let count = indices.len();
    let mut d = Vec::with_capacity(count);
    let (mut ii, mut jj, mut kk) = (
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
    );
    let sx2 = spacing[0] * spacing[0];
    for r in &runs.runs {
        let (j, k) = runs.row_coords(r.row);
        for i in r.start..r.end {
            let left = (r.start > 0).then(|| i - (r.start - 1));
            let right = (r.end < nx).then(|| r.end - i);
            let near = match (left, right) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
            d.push(near.map_or(big, |q| sx2 * (q as f64).powi(2)));
            ii.push(i as u32);
            jj.push(j as u32);
            kk.push(k as u32);
        }
    }
    let longest = nx.max(ny).max(nz);
    let mut f = vec![0f64; longest];
    let mut out = vec![0f64; longest];
    let mut v = vec![0usize; longest];
    let mut z = vec![0f64; longest + 1];
    // Along y, lines (k, i) in j order; along z, lines (j, i) in k order.
    for axis in [1usize, 2] {
        let (keys, buckets, pos, n): (Vec<u32>, usize, &[u32], usize) = if axis == 1 {
            let keys = (0..count).map(|e| kk[e] * nx as u32 + ii[e]).collect();
            (keys, nx * nz, &jj, ny)
        } else {
            let keys = (0..count).map(|e| jj[e] * nx as u32 + ii[e]).collect();
            (keys, nx * ny, &kk, nz)
        };
        let order = stable_order(&keys, buckets);
        let s2 = spacing[axis] * spacing[axis];
        for line in order.chunk_by(|&a, &b| keys[a as usize] == keys[b as usize]) {
            let first = pos[line[0] as usize] as usize;
            let last = pos[line[line.len() - 1] as usize] as usize;
            let lo = first.saturating_sub(1);
            let hi = (last + 1).min(n - 1);
            let len = hi - lo + 1;
            f[..len].fill(0.0);
            for &e in line {
                f[pos[e as usize] as usize - lo] = d[e as usize];
            }
            envelope(&f[..len], s2, big, &mut v, &mut z, &mut out[..len]);
            for &e in line {
                d[e as usize] = out[pos[e as usize] as usize - lo];
            }
        }
    }
    DepthMap {
        indices,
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
