//! Neighbourhoods of a voxel on a grid (x fastest): the face (6) and the full (26) neighbours, the two
//! connectivities that segmentation, thinning, the tree graph and the mesh share.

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
    if i > 0 && j > 0 && k > 0 && i + 1 < nx && j + 1 < ny && k + 1 < nz {
        // Off the grid's outer layer (nearly always): no bounds to check, same order as below.
        let plane = nx * ny;
        let first = n - plane - nx - 1;
        for dk in 0..3 {
            for dj in 0..3 {
                let row = first + dk * plane + dj * nx;
                for di in 0..3 {
                    if dk != 1 || dj != 1 || di != 1 {
                        f(row + di);
                    }
                }
            }
        }
        return;
    }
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
