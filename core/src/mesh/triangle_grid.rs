//! A uniform grid of cells over a mesh, each listing the triangles whose bounding box meets it: the spatial
//! index behind ray casts (control-point rings) and nearest-surface queries (mesh distances). Airway meshes are
//! thin tubes spread through a box, so a grid with cells about two triangle sizes across keeps a query to a few
//! dozen triangles.

use nalgebra::{Point3, Vector3};

use super::TriangleMesh;
use crate::par_chunks;

pub struct TriangleGrid<'a> {
    mesh: &'a TriangleMesh,
    origin: Point3<f64>,
    cell: f64,
    dims: [usize; 3],
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl<'a> TriangleGrid<'a> {
    pub fn new(mesh: &'a TriangleMesh, cell: f64) -> Self {
        let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
        let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
        for p in &mesh.vertices {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        if mesh.vertices.is_empty() {
            lo = Point3::origin();
            hi = Point3::origin();
        }
        let cell = cell.max(1e-3);
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell).floor() as usize + 1).min(1 << 10));
        let index =
            |a: usize, x: f64| (((x - lo[a]) / cell).floor().max(0.0) as usize).min(dims[a] - 1);
        let range = |t: usize| {
            let [a, b, c] = mesh.triangle(t);
            let l = a.inf(&b).inf(&c);
            let h = a.sup(&b).sup(&c);
            [0, 1, 2].map(|ax| (index(ax, l[ax]), index(ax, h[ax])))
        };
        let total = dims.iter().product::<usize>();
        let mut counts = vec![0u32; total + 1];
        let flat = |i: usize, j: usize, k: usize| i + dims[0] * (j + dims[1] * k);
        for t in 0..mesh.triangles.len() {
            let r = range(t);
            for k in r[2].0..=r[2].1 {
                for j in r[1].0..=r[1].1 {
                    for i in r[0].0..=r[0].1 {
                        counts[flat(i, j, k) + 1] += 1;
                    }
                }
            }
        }
        for c in 1..counts.len() {
            counts[c] += counts[c - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[total] as usize];
        for t in 0..mesh.triangles.len() {
            let r = range(t);
            for k in r[2].0..=r[2].1 {
                for j in r[1].0..=r[1].1 {
                    for i in r[0].0..=r[0].1 {
                        let c = flat(i, j, k);
                        items[fill[c] as usize] = t as u32;
                        fill[c] += 1;
                    }
                }
            }
        }
        Self {
            mesh,
            origin: lo,
            cell,
            dims,
            starts: counts,
            items,
        }
    }

    /// The triangles listed in the cells overlapping the box `[lo, hi]` (with repeats).
    fn candidates(&self, lo: &Point3<f64>, hi: &Point3<f64>, out: &mut Vec<u32>) {
        out.clear();
        let idx = |a: usize, x: f64| ((x - self.origin[a]) / self.cell).floor();
        let mut r = [(0usize, 0usize); 3];
        for a in 0..3 {
            let (l, h) = (idx(a, lo[a]), idx(a, hi[a]));
            if h < 0.0 || l >= self.dims[a] as f64 {
                return;
            }
            r[a] = (l.max(0.0) as usize, (h as usize).min(self.dims[a] - 1));
        }
        for k in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    let c = i + self.dims[0] * (j + self.dims[1] * k);
                    out.extend_from_slice(
                        &self.items[self.starts[c] as usize..self.starts[c + 1] as usize],
                    );
                }
            }
        }
        // A triangle listed in several of these cells comes back once per cell: both callers only take a
        // minimum, and a repeat costs less than sorting the list away.
    }

    /// The first surface crossing of the ray `origin + t·dir` (dir unit) for `t` in `(0, max_t]`: `t` and the
    /// triangle.
    pub fn ray_hit(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        max_t: f64,
    ) -> Option<(f64, u32)> {
        let mut best: Option<(f64, u32)> = None;
        let mut cand = Vec::new();
        // Walk the ray in pieces a cell long, stopping at the first piece with a hit.
        let steps = (max_t / self.cell).ceil().max(1.0) as usize;
        for s in 0..steps {
            let (t0, t1) = (
                s as f64 * self.cell,
                ((s + 1) as f64 * self.cell).min(max_t),
            );
            let (a, b) = (origin + dir * t0, origin + dir * t1);
            self.candidates(&a.inf(&b), &a.sup(&b), &mut cand);
            for &t in &cand {
                if let Some(h) = ray_triangle(origin, dir, &self.mesh.triangle(t as usize)) {
                    if h > 1e-9 && h <= max_t && best.is_none_or(|(b, _)| h < b) {
                        best = Some((h, t));
                    }
                }
            }
            if let Some((h, _)) = best {
                if h <= t1 {
                    break;
                }
            }
        }
        best
    }

    /// The nearest point of the surface to `p` within `reach`: distance and point.
    pub fn nearest(&self, p: &Point3<f64>, reach: f64) -> Option<(f64, Point3<f64>)> {
        let mut cand = Vec::new();
        // Most queries are a fraction of a millimetre from the surface: start with a box about one cell wide.
        let mut r = (0.5 * self.cell).min(reach);
        loop {
            self.candidates(
                &(p - Vector3::repeat(r)),
                &(p + Vector3::repeat(r)),
                &mut cand,
            );
            let best = cand
                .iter()
                .map(|&t| {
                    let q = closest_on_triangle(p, &self.mesh.triangle(t as usize));
                    ((q - p).norm(), q)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            // A hit within r is exact: anything nearer would lie in the searched box.
            if let Some((d, q)) = best {
                if d <= r {
                    return Some((d, q));
                }
            }
            if r >= reach {
                return best.filter(|(d, _)| *d <= reach);
            }
            r = (r * 2.0).min(reach);
        }
    }
}

/// Möller–Trumbore: the ray parameter of the hit, if the ray meets the triangle.
fn ray_triangle(o: &Point3<f64>, d: &Vector3<f64>, tri: &[Point3<f64>; 3]) -> Option<f64> {
    let e1 = tri[1] - tri[0];
    let e2 = tri[2] - tri[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-14 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - tri[0];
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = d.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some(e2.dot(&q) * inv)
}

/// The point of a triangle nearest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_on_triangle(p: &Point3<f64>, tri: &[Point3<f64>; 3]) -> Point3<f64> {
    let [a, b, c] = *tri;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Mean and largest distance from every `step`-th vertex of `from` to the surface of `to` (one direction), mm.
pub fn vertex_distances(
    from: &TriangleMesh,
    to: &TriangleGrid<'_>,
    reach: f64,
    step: usize,
) -> (f64, f64) {
    let picked: Vec<&Point3<f64>> = from.vertices.iter().step_by(step.max(1)).collect();
    let parts = par_chunks::map_chunks(&picked, 1, 1024, |_, chunk| {
        chunk.iter().fold((0.0, 0.0f64), |(sum, worst), v| {
            let d = to.nearest(v, reach).map_or(reach, |(d, _)| d);
            (sum + d, worst.max(d))
        })
    });
    let sum: f64 = parts.iter().map(|p| p.0).sum();
    let worst = parts.iter().map(|p| p.1).fold(0.0, f64::max);
    (sum / picked.len().max(1) as f64, worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::marching_cubes::marching_cubes;

    #[test]
    fn rays_and_nearest_points_on_a_sphere() {
        let n = 24;
        let (c, r) = (11.5, 8.0);
        let values: Vec<f32> = (0..n * n * n)
            .map(|m| {
                let (i, j, k) = (m % n, (m / n) % n, m / (n * n));
                (Vector3::new(i as f64 - c, j as f64 - c, k as f64 - c).norm() - r) as f32
            })
            .collect();
        let mesh = marching_cubes(&values, [n; 3], 0.0, Point3::from);
        let grid = TriangleGrid::new(&mesh, 2.0);
        let centre = Point3::from(Vector3::repeat(c));
        for k in 0..20 {
            let a = k as f64 * 0.7;
            let dir = Vector3::new(a.cos() * 0.6, a.sin() * 0.6, 0.8).normalize();
            let (t, _) = grid
                .ray_hit(&centre, &dir, 20.0)
                .expect("a ray from inside meets the sphere");
            assert!((t - r).abs() < 0.1, "{t}");
            let outside = centre + dir * 12.0;
            let (d, _) = grid.nearest(&outside, 10.0).unwrap();
            assert!((d - 4.0).abs() < 0.1, "{d}");
        }
        assert!(grid.ray_hit(&centre, &Vector3::x(), 5.0).is_none());
    }
}
