//! An indexed triangle mesh and the checks that say whether it bounds a solid: every edge shared by exactly two
//! triangles in opposite directions (watertight, consistently oriented), every vertex's triangles one fan
//! (manifold).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Point3<f64>>,
    /// Counter-clockwise seen from outside: normals point out of the solid.
    pub triangles: Vec<[u32; 3]>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MeshTopology {
    pub vertices: usize,
    pub triangles: usize,
    /// Every edge has exactly two triangles, which traverse it in opposite directions.
    pub watertight: bool,
    /// Watertight and every vertex's triangles form a single fan.
    pub manifold: bool,
    pub boundary_edges: usize,
    /// Edges with more than two triangles, or two traversing it the same way.
    pub bad_edges: usize,
    pub non_manifold_vertices: usize,
    pub components: usize,
    pub euler_characteristic: i64,
}

impl TriangleMesh {
    pub fn triangle(&self, t: usize) -> [Point3<f64>; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Area-weighted (unnormalised ×2) normal of triangle `t`.
    pub fn triangle_normal(&self, t: usize) -> Vector3<f64> {
        let [a, b, c] = self.triangle(t);
        (b - a).cross(&(c - a))
    }

    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| 0.5 * self.triangle_normal(t).norm())
            .sum()
    }

    /// Enclosed volume (divergence theorem), mm³: positive when the normals point out.
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle(t);
                a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
            })
            .sum()
    }

    /// Per-vertex normals: the area-weighted mean of the triangles around each vertex, unit length.
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut n = vec![Vector3::zeros(); self.vertices.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let f = self.triangle_normal(t);
            for &i in tri {
                n[i as usize] += f;
            }
        }
        n.iter()
            .map(|v| v.try_normalize(1e-20).unwrap_or_else(Vector3::z))
            .collect()
    }

    /// Each vertex's neighbours along edges, as one table: vertex v's are `list[start[v]..start[v + 1]]`,
    /// ascending.
    pub fn vertex_neighbour_table(&self) -> (Vec<usize>, Vec<u32>) {
        let n = self.vertices.len();
        let mut start = vec![0usize; n + 1];
        for tri in &self.triangles {
            for &v in tri {
                start[v as usize + 1] += 2;
            }
        }
        for v in 0..n {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut list = vec![0u32; start[n]];
        for tri in &self.triangles {
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                list[fill[a as usize]] = b;
                fill[a as usize] += 1;
                list[fill[b as usize]] = a;
                fill[b as usize] += 1;
            }
        }
        // Sort and deduplicate each vertex's stretch, packing the table as it goes.
        let mut out_start = vec![0usize; n + 1];
        let mut w = 0;
        for v in 0..n {
            let (a, b) = (start[v], start[v + 1]);
            list[a..b].sort_unstable();
            let mut last = None;
            for r in a..b {
                if last != Some(list[r]) {
                    last = Some(list[r]);
                    list[w] = list[r];
                    w += 1;
                }
            }
            out_start[v + 1] = w;
        }
        list.truncate(w);
        (out_start, list)
    }

    /// Triangles whose normal turned by more than 90° from the same triangle in `reference` (a mesh with the
    /// same triangles, before a deformation): folded or inverted.
    pub fn folded_against(&self, reference: &TriangleMesh) -> usize {
        (0..self.triangles.len().min(reference.triangles.len()))
            .filter(|&t| self.triangle_normal(t).dot(&reference.triangle_normal(t)) <= 0.0)
            .count()
    }

    pub fn topology(&self) -> MeshTopology {
        type Corner = dyn Fn(&[u32; 3], usize) -> (u32, u32);
        use rayon::prelude::*;
        let n = self.vertices.len();
        // Per vertex, as tables in one array each: the ends of the directed edges leaving it, the starts of those
        // arriving at it, and the triangles it is a corner of. Everything below then looks at one vertex at a
        // time, in parallel.
        // `entries(triangle, corner)` gives (vertex, value); a value of u32::MAX stands for the triangle's index.
        let table = |entries: &Corner| {
            let mut start = vec![0usize; n + 1];
            for tri in &self.triangles {
                for e in 0..3 {
                    start[entries(tri, e).0 as usize + 1] += 1;
                }
            }
            for v in 0..n {
                start[v + 1] += start[v];
            }
            let mut fill = start.clone();
            let mut list = vec![0u32; start[n]];
            for (t, tri) in self.triangles.iter().enumerate() {
                for e in 0..3 {
                    let (at, value) = entries(tri, e);
                    let value = if value == u32::MAX { t as u32 } else { value };
                    list[fill[at as usize]] = value;
                    fill[at as usize] += 1;
                }
            }
            (start, list)
        };
        let (out_start, mut outgoing) = table(&|tri, e| (tri[e], tri[(e + 1) % 3]));
        let (in_start, mut incoming) = table(&|tri, e| (tri[(e + 1) % 3], tri[e]));
        let (around_start, around) = table(&|tri, e| (tri[e], u32::MAX));
        let sort_each = |start: &[usize], list: &mut [u32]| {
            let mut pieces = Vec::with_capacity(n);
            let mut rest = list;
            for v in 0..n {
                let (piece, after) = rest.split_at_mut(start[v + 1] - start[v]);
                pieces.push(piece);
                rest = after;
            }
            pieces.into_par_iter().for_each(|p| p.sort_unstable());
        };
        sort_each(&out_start, &mut outgoing);
        sort_each(&in_start, &mut incoming);
        // Each directed edge (a, b) once, with how many triangles traverse it and how many traverse (b, a).
        let (edges, bad, boundary) = (0..n)
            .into_par_iter()
            .map(|a| {
                let out = &outgoing[out_start[a]..out_start[a + 1]];
                let inc = &incoming[in_start[a]..in_start[a + 1]];
                let (mut edges, mut bad, mut boundary) = (0usize, 0usize, 0usize);
                for run in out.chunk_by(|x, y| x == y) {
                    let b = run[0];
                    let back = inc.partition_point(|&x| x <= b) - inc.partition_point(|&x| x < b);
                    if (a as u32) < b || back == 0 {
                        edges += 1;
                    }
                    if run.len() > 1 {
                        bad += 1;
                    } else if back == 0 {
                        boundary += 1;
                    }
                }
                (edges, bad, boundary)
            })
            .reduce(|| (0, 0, 0), |x, y| (x.0 + y.0, x.1 + y.1, x.2 + y.2));
        // A vertex is manifold when walking from triangle to triangle around it, across shared edges, visits
        // all of its triangles: one fan.
        let non_manifold: usize = (0..n)
            .into_par_iter()
            .map(|v| {
                let tris = &around[around_start[v]..around_start[v + 1]];
                if tris.len() < 2 {
                    return usize::from(tris.len() == 1);
                }
                // The edge leaving v in each triangle, and the edge arriving at it.
                let next_of = |t: u32| {
                    let tri = self.triangles[t as usize];
                    let k = tri.iter().position(|&x| x as usize == v).unwrap_or(0);
                    (tri[(k + 1) % 3], tri[(k + 2) % 3])
                };
                let mut seen = 1;
                let start = tris[0];
                let mut current = start;
                loop {
                    let (_, prev) = next_of(current);
                    // The triangle that leaves v towards `prev` follows this one around v.
                    let following = tris
                        .iter()
                        .copied()
                        .find(|&u| u != current && next_of(u).0 == prev);
                    match following {
                        Some(u) if u == start => break,
                        Some(u) if seen < tris.len() => {
                            seen += 1;
                            current = u;
                        }
                        _ => break,
                    }
                }
                usize::from(seen != tris.len())
            })
            .sum();
        let components = self.components();
        let used = (0..n)
            .filter(|&v| around_start[v + 1] > around_start[v])
            .count();
        let watertight = boundary == 0 && bad == 0;
        MeshTopology {
            vertices: self.vertices.len(),
            triangles: self.triangles.len(),
            watertight,
            manifold: watertight && non_manifold == 0,
            boundary_edges: boundary,
            bad_edges: bad,
            non_manifold_vertices: non_manifold,
            components,
            euler_characteristic: used as i64 - edges as i64 + self.triangles.len() as i64,
        }
    }

    /// Number of pieces connected through shared vertices.
    pub fn components(&self) -> usize {
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                parent[x as usize] = parent[parent[x as usize] as usize];
                x = parent[x as usize];
            }
            x
        }
        for tri in &self.triangles {
            let r0 = find(&mut parent, tri[0]);
            for &v in &tri[1..] {
                let r = find(&mut parent, v);
                parent[r as usize] = r0;
            }
        }
        let mut used = vec![false; self.vertices.len()];
        for tri in &self.triangles {
            for &v in tri {
                used[v as usize] = true;
            }
        }
        (0..self.vertices.len() as u32)
            .filter(|&v| used[v as usize] && find(&mut parent, v) == v)
            .count()
    }
}
