//! A bounding-volume hierarchy over a triangle mesh, for casting the rays of virtual bronchoscopy.
//!
//! Built once on the reference mesh by the surface-area heuristic over 16 bins of the triangles' centroids along the
//! widest axis (leaves of up to four), stored depth first so that a node's left child follows it, with each
//! triangle's corner and edges copied in leaf order so that a leaf's triangles are read from one stretch of memory. Deforming the mesh to a
//! new b moves every vertex a little and changes no triangle, so the hierarchy is kept and only its boxes are
//! recomputed ([`SurfaceIndex::refit`], children before parents): linear in the triangles, about a tenth of a build.
//! Written here rather than taken from a crate because the crates at hand either cannot refit without rebuilding
//! or work in f32 only, and depth must hold to a hundredth of a millimetre.

use nalgebra::{Point3, Vector3};

use crate::mesh::TriangleMesh;

const LEAF_TRIANGLES: usize = 4;

#[derive(Debug, Clone, Copy)]
pub(super) struct Node {
    pub(super) lo: [f64; 3],
    pub(super) hi: [f64; 3],
    /// Leaves: the first of `count` triangles in `order`. Interior nodes: the right child (the left is next).
    pub(super) first_or_right: u32,
    /// 0 for interior nodes.
    pub(super) count: u32,
}

/// Where a ray meets the surface: its distance along the (unit) ray, the triangle and the barycentric weights
/// of the triangle's second and third corners.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub distance: f64,
    pub triangle: usize,
    pub u: f64,
    pub v: f64,
    /// The triangle's position in the index's order, where what is stored per triangle is read from.
    pub(super) slot: usize,
}

#[derive(Debug, Clone)]
pub struct SurfaceIndex {
    pub(super) nodes: Vec<Node>,
    /// Triangle indices, each leaf's a contiguous run.
    pub(super) order: Vec<u32>,
    /// In the same order: each triangle's first corner and its two edges from it.
    pub(super) corners: Vec<[Vector3<f64>; 3]>,
}

fn corner_and_edges(mesh: &TriangleMesh, t: usize) -> [Vector3<f64>; 3] {
    let [a, b, c] = mesh.triangle(t);
    [a.coords, b - a, c - a]
}

fn half_area((lo, hi): ([f64; 3], [f64; 3])) -> f64 {
    let d = [0, 1, 2].map(|k| (hi[k] - lo[k]).max(0.0));
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

const BINS: usize = 16;

fn bounds_of(mesh: &TriangleMesh, t: usize) -> ([f64; 3], [f64; 3]) {
    let [a, b, c] = mesh.triangle(t);
    let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
    let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
    (lo, hi)
}

fn union(a: ([f64; 3], [f64; 3]), b: ([f64; 3], [f64; 3])) -> ([f64; 3], [f64; 3]) {
    (
        [0, 1, 2].map(|k| a.0[k].min(b.0[k])),
        [0, 1, 2].map(|k| a.1[k].max(b.1[k])),
    )
}

const EMPTY: ([f64; 3], [f64; 3]) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);

impl SurfaceIndex {
    pub fn build(mesh: &TriangleMesh) -> Self {
        let mut order: Vec<u32> = (0..mesh.triangles.len() as u32).collect();
        let centroids: Vec<[f64; 3]> = (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0)
            })
            .collect();
        let mut index = Self {
            nodes: Vec::with_capacity(2 * mesh.triangles.len() / LEAF_TRIANGLES + 1),
            order: Vec::new(),
            corners: Vec::new(),
        };
        if !order.is_empty() {
            let count = order.len();
            index.split(mesh, &centroids, &mut order, 0, count);
        }
        index.corners = order
            .iter()
            .map(|&t| corner_and_edges(mesh, t as usize))
            .collect();
        index.order = order;
        index
    }

    /// Adds the node over `order[first..first + count]` and its subtree; returns its index.
    fn split(
        &mut self,
        mesh: &TriangleMesh,
        centroids: &[[f64; 3]],
        order: &mut [u32],
        first: usize,
        count: usize,
    ) -> usize {
        let here = self.nodes.len();
        let run = &mut order[first..first + count];
        let (lo, hi) = run
            .iter()
            .fold(EMPTY, |acc, &t| union(acc, bounds_of(mesh, t as usize)));
        self.nodes.push(Node {
            lo,
            hi,
            first_or_right: first as u32,
            count: count as u32,
        });
        if count <= LEAF_TRIANGLES {
            return here;
        }
        let (clo, chi) = run.iter().fold(EMPTY, |acc, &t| {
            let c = centroids[t as usize];
            union(acc, (c, c))
        });
        let axis = (0..3)
            .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
            .unwrap_or(0);
        let extent = chi[axis] - clo[axis];
        let bin_of = |t: u32| {
            let x = (centroids[t as usize][axis] - clo[axis]) / extent * BINS as f64;
            (x as usize).min(BINS - 1)
        };
        // The surface-area heuristic: the split between bins that minimises the boxes' areas weighted by their
        // triangles; the median when the centroids coincide or the best split leaves a side empty.
        let mut half = count / 2;
        if extent > 0.0 {
            let mut bins = [(EMPTY, 0usize); BINS];
            for &t in run.iter() {
                let b = &mut bins[bin_of(t)];
                b.0 = union(b.0, bounds_of(mesh, t as usize));
                b.1 += 1;
            }
            let mut right = [(0.0f64, 0usize); BINS];
            let mut acc = (EMPTY, 0usize);
            for b in (1..BINS).rev() {
                acc = (union(acc.0, bins[b].0), acc.1 + bins[b].1);
                right[b] = (half_area(acc.0), acc.1);
            }
            let mut left = (EMPTY, 0usize);
            let mut best = (f64::INFINITY, 0usize);
            for b in 1..BINS {
                left = (union(left.0, bins[b - 1].0), left.1 + bins[b - 1].1);
                let cost = half_area(left.0) * left.1 as f64 + right[b].0 * right[b].1 as f64;
                if left.1 > 0 && right[b].1 > 0 && cost < best.0 {
                    best = (cost, b);
                }
            }
            if best.1 > 0 {
                // Triangles of the bins below the split first.
                let mut k = 0;
                for n in 0..run.len() {
                    if bin_of(run[n]) < best.1 {
                        run.swap(n, k);
                        k += 1;
                    }
                }
                half = k;
            }
        }
        if half == 0 || half == count || extent <= 0.0 {
            half = count / 2;
            run.select_nth_unstable_by(half, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
        }
        self.split(mesh, centroids, order, first, half);
        let right = self.split(mesh, centroids, order, first + half, count - half);
        self.nodes[here].first_or_right = right as u32;
        self.nodes[here].count = 0;
        here
    }

    /// Recomputes every box for `mesh`, which must have the triangles the index was built on (the vertices may
    /// have moved).
    pub fn refit(&mut self, mesh: &TriangleMesh) {
        for (corners, &t) in self.corners.iter_mut().zip(&self.order) {
            *corners = corner_and_edges(mesh, t as usize);
        }
        for n in (0..self.nodes.len()).rev() {
            let node = self.nodes[n];
            let (lo, hi) = if node.count > 0 {
                let run = &self.order
                    [node.first_or_right as usize..(node.first_or_right + node.count) as usize];
                run.iter()
                    .fold(EMPTY, |acc, &t| union(acc, bounds_of(mesh, t as usize)))
            } else {
                let (l, r) = (
                    &self.nodes[n + 1],
                    &self.nodes[node.first_or_right as usize],
                );
                union((l.lo, l.hi), (r.lo, r.hi))
            };
            self.nodes[n].lo = lo;
            self.nodes[n].hi = hi;
        }
    }

    /// The nearest hit of the ray `origin + t · direction` (unit direction) with `0 < t < reach`.
    pub fn cast(&self, origin: &Point3<f64>, direction: &Vector3<f64>, reach: f64) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let inverse = direction.map(|d| 1.0 / d);
        let mut best: Option<Hit> = None;
        let mut nearest = reach;
        // Median splits keep the depth near log2(triangles / 4); each level leaves at most one node waiting.
        let mut stack = [0u32; 128];
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let node = &self.nodes[stack[depth] as usize];
            if node.count > 0 {
                let first = node.first_or_right as usize;
                for k in first..first + node.count as usize {
                    if let Some((d, u, v)) = intersect(&self.corners[k], origin, direction) {
                        if d < nearest {
                            nearest = d;
                            best = Some(Hit {
                                distance: d,
                                triangle: self.order[k] as usize,
                                u,
                                v,
                                slot: k,
                            });
                        }
                    }
                }
                continue;
            }
            let left = stack[depth] as usize + 1;
            let right = node.first_or_right as usize;
            let dl = self.entry(left, origin, &inverse, nearest);
            let dr = self.entry(right, origin, &inverse, nearest);
            // Nearer child on top of the stack, so that it is opened first and shortens the far one's reach.
            let mut push = |n: usize| {
                if depth < stack.len() {
                    stack[depth] = n as u32;
                    depth += 1;
                }
            };
            match (dl, dr) {
                (Some(a), Some(b)) if a <= b => {
                    push(right);
                    push(left);
                }
                (Some(_), Some(_)) => {
                    push(left);
                    push(right);
                }
                (Some(_), None) => push(left),
                (None, Some(_)) => push(right),
                (None, None) => {}
            }
        }
        best
    }

    /// Where the ray enters node `n`'s box, if before `reach`.
    fn entry(
        &self,
        n: usize,
        origin: &Point3<f64>,
        inverse: &Vector3<f64>,
        reach: f64,
    ) -> Option<f64> {
        let node = &self.nodes[n];
        let (mut near, mut far) = (0.0f64, reach);
        for k in 0..3 {
            let a = (node.lo[k] - origin[k]) * inverse[k];
            let b = (node.hi[k] - origin[k]) * inverse[k];
            let (a, b) = if a <= b { (a, b) } else { (b, a) };
            near = near.max(a);
            far = far.min(b);
            if near > far {
                return None;
            }
        }
        Some(near)
    }
}

/// Möller–Trumbore on a triangle's corner `a` and edges `e1`, `e2`: the distance along the ray and the
/// barycentric (u, v) of the hit, either face.
fn intersect(
    [a, e1, e2]: &[Vector3<f64>; 3],
    origin: &Point3<f64>,
    direction: &Vector3<f64>,
) -> Option<(f64, f64, f64)> {
    let p = direction.cross(e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-14 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin.coords - a;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = direction.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let d = e2.dot(&q) * inv;
    (d > 1e-9).then_some((d, u, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sphere of 40 × 20 quads, radius `r` about the origin.
    fn sphere(r: f64) -> TriangleMesh {
        let (nu, nv) = (40usize, 20usize);
        let mut mesh = TriangleMesh::default();
        for j in 0..=nv {
            for i in 0..nu {
                let (theta, phi) = (
                    std::f64::consts::PI * j as f64 / nv as f64,
                    2.0 * std::f64::consts::PI * i as f64 / nu as f64,
                );
                mesh.vertices.push(Point3::new(
                    r * theta.sin() * phi.cos(),
                    r * theta.sin() * phi.sin(),
                    r * theta.cos(),
                ));
            }
        }
        for j in 0..nv {
            for i in 0..nu {
                let at = |j: usize, i: usize| (j * nu + i % nu) as u32;
                mesh.triangles
                    .push([at(j, i), at(j + 1, i), at(j + 1, i + 1)]);
                mesh.triangles
                    .push([at(j, i), at(j + 1, i + 1), at(j, i + 1)]);
            }
        }
        mesh
    }

    /// Every triangle tried, for comparison.
    fn brute(mesh: &TriangleMesh, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, usize)> {
        (0..mesh.triangles.len())
            .filter_map(|t| {
                intersect(&corner_and_edges(mesh, t), o, d).map(|(dist, _, _)| (dist, t))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    #[test]
    fn the_hierarchy_finds_the_nearest_triangle_as_trying_every_one_does_and_after_a_refit() {
        let mut mesh = sphere(10.0);
        let mut index = SurfaceIndex::build(&mesh);
        let mut state = 5u64;
        let mut random = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for round in 0..2 {
            for _ in 0..500 {
                let o = Point3::new(random() * 8.0, random() * 8.0, random() * 8.0);
                let d = Vector3::new(random(), random(), random()).normalize();
                let got = index.cast(&o, &d, 100.0).map(|h| (h.distance, h.triangle));
                let want = brute(&mesh, &o, &d);
                match (got, want) {
                    (Some(g), Some(w)) => assert!((g.0 - w.0).abs() < 1e-12, "{g:?} {w:?}"),
                    (g, w) => assert_eq!(g.is_some(), w.is_some(), "round {round}: {g:?} {w:?}"),
                }
            }
            // Squash the sphere into an ellipsoid: the same triangles, moved vertices.
            for p in &mut mesh.vertices {
                p.z *= 0.6;
                p.x += 0.1 * p.y;
            }
            index.refit(&mesh);
        }
        // Rays from outside that miss, and a reach shorter than the surface.
        let o = Point3::new(0.0, 0.0, 50.0);
        assert!(index.cast(&o, &Vector3::z(), 100.0).is_none());
        assert!(index.cast(&o, &-Vector3::z(), 10.0).is_none());
        assert!(index.cast(&o, &-Vector3::z(), 100.0).is_some());
    }
}
