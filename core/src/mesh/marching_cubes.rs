//! Marching cubes (Lorensen & Cline 1987) with one fixed rule for ambiguous faces, so that the surface is
//! watertight and manifold by construction.
//!
//! The case table is derived here rather than typed in: for each of the 256 corner configurations, each cube
//! face contributes the segments that cut its inside corners off, where a face with two diagonally opposite
//! inside corners always separates them (the inside is treated as 6-connected, as the region growing grows
//! it). Two cubes sharing a face therefore agree on the segments across it, which is what the classic 15-case
//! table gets wrong and what leaves holes. The segments of a cube chain into closed loops; each loop is
//! fanned into triangles and oriented so that its normal points from the inside corners to the outside ones.
//! One vertex per cut grid edge, shared by the four cubes around it. Written here rather than taken from a
//! crate because the crates at hand either use the ambiguous table or return unshared triangle soup.

use std::sync::OnceLock;

use nalgebra::{Point3, Vector3};

use super::TriangleMesh;
use crate::volume::BitVolume;

/// Corner `c` of the unit cube sits at `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`.
fn corner(c: usize) -> [usize; 3] {
    [c & 1, (c >> 1) & 1, (c >> 2) & 1]
}

/// The 12 cube edges as corner pairs, the lower corner first: 4 along x, then 4 along y, then 4 along z.
const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

fn edge_between(a: usize, b: usize) -> usize {
    let (a, b) = (a.min(b), a.max(b));
    EDGES
        .iter()
        .position(|&e| e == (a, b))
        .expect("corners of one edge")
}

/// Triangles per configuration, as cube-edge triples.
type CaseTable = Vec<Vec<[u8; 3]>>;

fn build_table() -> CaseTable {
    // The 6 faces as corner cycles (around the face).
    let faces: [[usize; 4]; 6] = [
        [0, 2, 6, 4],
        [1, 3, 7, 5],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 1, 3, 2],
        [4, 5, 7, 6],
    ];
    (0..256usize)
        .map(|config| {
            let inside = |c: usize| config >> c & 1 == 1;
            // Segments on each face: pairs of cut edges.
            let mut links: Vec<(usize, usize)> = Vec::new();
            for face in &faces {
                let ins: Vec<bool> = face.iter().map(|&c| inside(c)).collect();
                let count = ins.iter().filter(|&&b| b).count();
                let side = |k: usize| edge_between(face[k], face[(k + 1) % 4]);
                match count {
                    1 | 3 => {
                        // Cut off the odd corner out.
                        let odd = (0..4)
                            .find(|&k| ins[k] == (count == 1))
                            .expect("one corner differs");
                        links.push((side((odd + 3) % 4), side(odd)));
                    }
                    2 => {
                        let k = (0..4).find(|&k| ins[k]).expect("two inside");
                        if ins[(k + 2) % 4] {
                            // Diagonal: separate each inside corner.
                            for c in [k, (k + 2) % 4] {
                                links.push((side((c + 3) % 4), side(c)));
                            }
                        } else {
                            // Adjacent inside corners: one segment across the face.
                            let cut: Vec<usize> = (0..4)
                                .filter(|&s| ins[s] != ins[(s + 1) % 4])
                                .map(side)
                                .collect();
                            links.push((cut[0], cut[1]));
                        }
                    }
                    _ => {}
                }
            }
            // Chain the segments into loops: every cut edge lies on exactly two segments.
            let mut used = vec![false; links.len()];
            let mut triangles = Vec::new();
            for first in 0..links.len() {
                if used[first] {
                    continue;
                }
                used[first] = true;
                let mut ring = vec![links[first].0, links[first].1];
                loop {
                    let tail = *ring.last().expect("non-empty");
                    let next = (0..links.len())
                        .find(|&s| !used[s] && (links[s].0 == tail || links[s].1 == tail));
                    let Some(s) = next else { break };
                    used[s] = true;
                    let other = if links[s].0 == tail {
                        links[s].1
                    } else {
                        links[s].0
                    };
                    if other == ring[0] {
                        break;
                    }
                    ring.push(other);
                }
                // Orientation: the loop's normal (Newell) against the inside → outside direction of its edges.
                let mid = |e: usize| {
                    let (a, b) = EDGES[e];
                    let (pa, pb) = (corner(a), corner(b));
                    Vector3::new(
                        (pa[0] + pb[0]) as f64 / 2.0,
                        (pa[1] + pb[1]) as f64 / 2.0,
                        (pa[2] + pb[2]) as f64 / 2.0,
                    )
                };
                let mut normal = Vector3::zeros();
                for k in 0..ring.len() {
                    normal += mid(ring[k]).cross(&mid(ring[(k + 1) % ring.len()]));
                }
                let mut outward = Vector3::zeros();
                for &e in &ring {
                    let (a, b) = EDGES[e];
                    let (pa, pb) = (corner(a), corner(b));
                    let d = Vector3::new(
                        pb[0] as f64 - pa[0] as f64,
                        pb[1] as f64 - pa[1] as f64,
                        pb[2] as f64 - pa[2] as f64,
                    );
                    outward += if inside(a) { d } else { -d };
                }
                if normal.dot(&outward) < 0.0 {
                    ring.reverse();
                }
                for k in 1..ring.len() - 1 {
                    triangles.push([ring[0] as u8, ring[k] as u8, ring[k + 1] as u8]);
                }
            }
            triangles
        })
        .collect()
}

fn table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(build_table)
}

/// The iso-surface `value = iso` of a scalar field on a `dims` grid (i fastest), inside being `value < iso`.
/// Points outside the grid count as outside, so the surface is closed. `to_world` maps continuous voxel
/// coordinates to positions.
pub fn marching_cubes(
    values: &[f32],
    dims: [usize; 3],
    iso: f32,
    to_world: impl Fn(Vector3<f64>) -> Point3<f64>,
) -> TriangleMesh {
    let [nx, ny, nz] = dims;
    assert_eq!(values.len(), nx * ny * nz, "field size");
    let mut inside = BitVolume::new([nx + 2, ny + 2, nz + 2]);
    for k in 0..nz {
        for j in 0..ny {
            let row = (j + 1) + (ny + 2) * (k + 1);
            for i in 0..nx {
                if values[i + nx * (j + ny * k)] < iso {
                    inside.set(row, i + 1, true);
                }
            }
        }
    }
    let at = |i: isize, j: isize, k: isize| -> f32 {
        if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
            f32::INFINITY
        } else {
            values[i as usize + nx * (j as usize + ny * k as usize)]
        }
    };
    surface(&inside, iso, at, to_world)
}

/// The same surface from its inside voxels and a field read only where the surface cuts an edge: `inside`
/// covers the grid with one layer of outside around it (voxel (i, j, k) of the grid is (i + 1, j + 1, k + 1)
/// of `inside`) and must agree with `at(i, j, k) < iso`; `at` is infinite where the field has no value. Only the
/// cubes with corners on both sides are visited, found 64 at a time from the bit rows.
pub fn surface(
    inside: &BitVolume,
    iso: f32,
    at: impl Fn(isize, isize, isize) -> f32,
    to_world: impl Fn(Vector3<f64>) -> Point3<f64>,
) -> TriangleMesh {
    let table = table();
    let [px, py, pz] = inside.dims;
    let mut mesh = TriangleMesh::default();
    if px < 2 || py < 2 || pz < 2 {
        return mesh;
    }
    // Cubes run from −1 to n−1 on each axis (the padding); grid points likewise. Vertex caches are indexed by
    // the lower grid point of each edge, shifted by one for the padding: per axis, (n + 1) slots.
    let (cx, cy) = (px - 1, py - 1);
    let slot = |i: isize, j: isize| (i + 1) as usize + cx * (j + 1) as usize;
    const NONE: u32 = u32::MAX;
    // x- and y-edges on the lower and upper planes of the current cube layer, and z-edges between them, with
    // the slots each has filled (cleared by list, not by sweeping the plane).
    let mut x_lo = vec![NONE; cx * cy];
    let mut y_lo = vec![NONE; cx * cy];
    let mut x_hi = vec![NONE; cx * cy];
    let mut y_hi = vec![NONE; cx * cy];
    let mut z_mid = vec![NONE; cx * cy];
    let mut filled: [Vec<usize>; 5] = Default::default();
    let vertex = |mesh: &mut TriangleMesh, p: [isize; 3], axis: usize, va: f32, vb: f32| -> u32 {
        // Next to the padding the field has no value to interpolate to: put the surface halfway.
        let t = if va.is_finite() && vb.is_finite() {
            f64::from((iso - va) / (vb - va))
        } else {
            0.5
        }
        // Never on a grid point: two cut edges meeting there would give one position two vertices.
        .clamp(1e-3, 1.0 - 1e-3);
        let mut q = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        q[axis] += t;
        mesh.vertices.push(to_world(q));
        (mesh.vertices.len() - 1) as u32
    };
    let words = inside.row_words(0).len();
    let mut any = vec![0u64; words];
    let mut all = vec![0u64; words];
    for ck in 0..pz - 1 {
        let k = ck as isize - 1;
        // Filled slots: 0 x_lo, 1 y_lo, 2 x_hi, 3 y_hi, 4 z_mid.
        for (cache, list) in [(&mut x_hi, 2), (&mut y_hi, 3), (&mut z_mid, 4)] {
            for s in filled[list].drain(..) {
                cache[s] = NONE;
            }
        }
        for cj in 0..py - 1 {
            let j = cj as isize - 1;
            let rows = [
                cj + py * ck,
                cj + 1 + py * ck,
                cj + py * (ck + 1),
                cj + 1 + py * (ck + 1),
            ];
            for w in 0..words {
                let r: [u64; 4] = rows.map(|row| inside.row_words(row)[w]);
                any[w] = r[0] | r[1] | r[2] | r[3];
                all[w] = r[0] & r[1] & r[2] & r[3];
            }
            for w in 0..words {
                // Corner x and x + 1 of each cube: the next bit, carried over from the next word.
                let next = |v: &[u64], fill: u64| {
                    (v[w] >> 1) | (v.get(w + 1).copied().unwrap_or(fill) << 63)
                };
                let mut mixed = (any[w] | next(&any, 0)) & !(all[w] & next(&all, 0));
                while mixed != 0 {
                    let cxi = w * 64 + mixed.trailing_zeros() as usize;
                    mixed &= mixed - 1;
                    if cxi + 1 >= px {
                        break;
                    }
                    let i = cxi as isize - 1;
                    let mut config = 0usize;
                    for c in 0..8 {
                        let [a, b, d] = corner(c);
                        if inside.get(rows[b + 2 * d], cxi + a) {
                            config |= 1 << c;
                        }
                    }
                    let mut ids = [NONE; 12];
                    for tri in &table[config] {
                        for &e in tri {
                            let e = e as usize;
                            if ids[e] != NONE {
                                continue;
                            }
                            let (a, b) = EDGES[e];
                            let (pa, pb) = (corner(a), corner(b));
                            let p = [i + pa[0] as isize, j + pa[1] as isize, k + pa[2] as isize];
                            let axis = e / 4;
                            let s = slot(p[0], p[1]);
                            let (cache, list) = match (axis, pa[2]) {
                                (0, 0) => (&mut x_lo, 0),
                                (0, _) => (&mut x_hi, 2),
                                (1, 0) => (&mut y_lo, 1),
                                (1, _) => (&mut y_hi, 3),
                                _ => (&mut z_mid, 4),
                            };
                            if cache[s] == NONE {
                                let q =
                                    [i + pb[0] as isize, j + pb[1] as isize, k + pb[2] as isize];
                                let (va, vb) = (at(p[0], p[1], p[2]), at(q[0], q[1], q[2]));
                                cache[s] = vertex(&mut mesh, p, axis, va, vb);
                                filled[list].push(s);
                            }
                            ids[e] = cache[s];
                        }
                        mesh.triangles.push([
                            ids[tri[0] as usize],
                            ids[tri[1] as usize],
                            ids[tri[2] as usize],
                        ]);
                    }
                }
            }
        }
        std::mem::swap(&mut x_lo, &mut x_hi);
        std::mem::swap(&mut y_lo, &mut y_hi);
        filled.swap(0, 2);
        filled.swap(1, 3);
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_configuration_closes_up_with_its_neighbours() {
        // Each cut edge appears in exactly one loop of its cube, and the loops' triangles use only cut edges.
        for (config, tris) in table().iter().enumerate() {
            let cut: Vec<usize> = (0..12)
                .filter(|&e| (config >> EDGES[e].0 & 1) != (config >> EDGES[e].1 & 1))
                .collect();
            let mut used: Vec<usize> = tris.iter().flatten().map(|&e| e as usize).collect();
            used.sort_unstable();
            used.dedup();
            assert_eq!(used, cut, "configuration {config:08b}");
        }
    }

    #[test]
    fn a_sphere_is_closed_manifold_and_accurate() {
        let n = 24;
        let r = 8.3;
        let c = 11.7;
        let values: Vec<f32> = (0..n * n * n)
            .map(|m| {
                let (i, j, k) = (m % n, (m / n) % n, m / (n * n));
                let d = Vector3::new(i as f64 - c, j as f64 - c, k as f64 - c).norm();
                (d - r) as f32
            })
            .collect();
        let mesh = marching_cubes(&values, [n; 3], 0.0, Point3::from);
        let topo = mesh.topology();
        assert!(topo.watertight && topo.manifold, "{topo:?}");
        assert_eq!(topo.components, 1);
        assert_eq!(topo.euler_characteristic, 2);
        let worst = mesh
            .vertices
            .iter()
            .map(|p| ((p.coords - Vector3::repeat(c)).norm() - r).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.05, "vertex off the sphere by {worst}");
        let volume = mesh.signed_volume();
        let truth = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((volume / truth - 1.0).abs() < 0.02, "{volume} vs {truth}");
    }

    #[test]
    fn noisy_fields_and_the_grid_border_still_give_a_closed_surface() {
        // A random field exercises every ambiguous face; an inside region touching the border is closed by the
        // padding.
        let n = 14;
        let mut state = 12345u64;
        let values: Vec<f32> = (0..n * n * n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect();
        let mesh = marching_cubes(&values, [n; 3], 0.0, Point3::from);
        let topo = mesh.topology();
        assert!(topo.watertight && topo.manifold, "{topo:?}");
        assert!(mesh.signed_volume() > 0.0);
    }
}
