//! Binary clean-up on masks: the largest connected piece, and filling enclosed cavities (background not
//! connected to the outside, as noise leaves inside a lumen).

use crate::volume::VoxelMask;

/// Calls `f` for each existing face neighbour of voxel `n`.
#[inline]
pub fn for_face_neighbours(dims: [usize; 3], n: usize, mut f: impl FnMut(usize)) {
    let [nx, ny, nz] = dims;
    let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
    if i > 0 {
        f(n - 1);
    }
    if i + 1 < nx {
        f(n + 1);
    }
    if j > 0 {
        f(n - nx);
    }
    if j + 1 < ny {
        f(n + nx);
    }
    if k > 0 {
        f(n - nx * ny);
    }
    if k + 1 < nz {
        f(n + nx * ny);
    }
}

/// Calls `f` for each existing voxel of the 26-neighbourhood of `n`.
#[inline]
pub fn for_26_neighbours(dims: [usize; 3], n: usize, mut f: impl FnMut(usize)) {
    let [nx, ny, nz] = dims;
    let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
    for dk in -1i64..=1 {
        let kk = k as i64 + dk;
        if kk < 0 || kk >= nz as i64 {
            continue;
        }
        for dj in -1i64..=1 {
            let jj = j as i64 + dj;
            if jj < 0 || jj >= ny as i64 {
                continue;
            }
            for di in -1i64..=1 {
                let ii = i as i64 + di;
                if ii < 0 || ii >= nx as i64 || (di == 0 && dj == 0 && dk == 0) {
                    continue;
                }
                f(ii as usize + nx * (jj as usize + ny * kk as usize));
            }
        }
    }
}

/// Keeps only the largest 6-connected piece; returns how many voxels were dropped.
pub fn keep_largest_component(mask: &mut VoxelMask) -> usize {
    let dims = mask.grid.dims;
    let mut label = vec![0u32; mask.inside.len()];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..mask.inside.len() {
        if !mask.inside[start] || label[start] != 0 {
            continue;
        }
        let id = sizes.len() as u32;
        let mut size = 0;
        label[start] = id;
        stack.push(start);
        while let Some(n) = stack.pop() {
            size += 1;
            for_face_neighbours(dims, n, |m| {
                if mask.inside[m] && label[m] == 0 {
                    label[m] = id;
                    stack.push(m);
                }
            });
        }
        sizes.push(size);
    }
    let Some((best, _)) = sizes.iter().enumerate().skip(1).max_by_key(|(_, &s)| s) else {
        return 0;
    };
    let mut dropped = 0;
    for (inside, &l) in mask.inside.iter_mut().zip(&label) {
        if *inside && l as usize != best {
            *inside = false;
            dropped += 1;
        }
    }
    dropped
}

/// Fills background pieces that do not reach the outside of the mask's bounding box (grown by one voxel);
/// returns how many voxels were filled. Works on a byte copy of the box with a shell of outside around it, so
/// that the flood needs no bounds checks.
pub fn fill_cavities(mask: &mut VoxelMask) -> usize {
    let Some((lo, hi)) = mask.bounding_box() else {
        return 0;
    };
    let g = mask.grid.clone();
    // The box plus one voxel each side, plus the shell: two more.
    let lo = lo.map(|x| x as i64 - 2);
    let hi = hi.map(|x| x as i64 + 2);
    let d = [0, 1, 2].map(|a| (hi[a] - lo[a] + 1) as usize);
    let (sy, sz) = (d[0], d[0] * d[1]);
    const BACKGROUND: u8 = 0;
    const INSIDE: u8 = 1;
    const REACHED: u8 = 2;
    let mut cells = vec![BACKGROUND; d[0] * d[1] * d[2]];
    for k in 0..d[2] {
        let gk = lo[2] + k as i64;
        for j in 0..d[1] {
            let gj = lo[1] + j as i64;
            for i in 0..d[0] {
                let gi = lo[0] + i as i64;
                let on_grid = [gi, gj, gk]
                    .iter()
                    .zip(&g.dims)
                    .all(|(&x, &n)| x >= 0 && x < n as i64);
                if on_grid && mask.inside[g.index([gi as usize, gj as usize, gk as usize])] {
                    cells[i + sy * j + sz * k] = INSIDE;
                }
            }
        }
    }
    // The shell is outside and connected: flood from one of its corners, staying off the shell's far side.
    let mut stack = vec![0usize];
    cells[0] = REACHED;
    while let Some(n) = stack.pop() {
        let (i, j, k) = (n % d[0], (n / d[0]) % d[1], n / sz);
        let mut visit = |m: usize| {
            if cells[m] == BACKGROUND {
                cells[m] = REACHED;
                stack.push(m);
            }
        };
        if i > 0 {
            visit(n - 1);
        }
        if i + 1 < d[0] {
            visit(n + 1);
        }
        if j > 0 {
            visit(n - sy);
        }
        if j + 1 < d[1] {
            visit(n + sy);
        }
        if k > 0 {
            visit(n - sz);
        }
        if k + 1 < d[2] {
            visit(n + sz);
        }
    }
    let mut filled = 0;
    for (n, &c) in cells.iter().enumerate() {
        if c == BACKGROUND {
            let (i, j, k) = (n % d[0], (n / d[0]) % d[1], n / sz);
            let at = [lo[0] + i as i64, lo[1] + j as i64, lo[2] + k as i64].map(|x| x as usize);
            mask.inside[g.index(at)] = true;
            filled += 1;
        }
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelGrid;
    use nalgebra::{Matrix3, Vector3};

    fn grid(n: usize) -> VoxelGrid {
        VoxelGrid {
            dims: [n; 3],
            spacing: Vector3::repeat(1.0),
            origin: Vector3::zeros(),
            direction: Matrix3::identity(),
        }
    }

    #[test]
    fn a_hollow_cube_is_filled_and_a_stray_voxel_dropped() {
        let g = grid(9);
        let mut m = VoxelMask::empty(g.clone());
        for k in 1..6 {
            for j in 1..6 {
                for i in 1..6 {
                    let shell = [i, j, k].iter().any(|&x| x == 1 || x == 5);
                    m.inside[g.index([i, j, k])] = shell;
                }
            }
        }
        m.inside[g.index([8, 8, 8])] = true;
        assert_eq!(keep_largest_component(&mut m), 1);
        assert_eq!(fill_cavities(&mut m), 27);
        assert_eq!(m.count(), 125);
    }
}
