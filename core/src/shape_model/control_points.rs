//! Stage 4 of the airway model: surface control points, as section 2.1 of the paper describes them. At samples
//! along each branch, the plane perpendicular to the centre line cuts the mesh in a ring; K rays in that plane at
//! equal angles give K surface points. The angular reference is carried by parallel transport from the trachea
//! (where it starts as the patient's anterior direction), along each branch and on into its children, so that
//! point k of a ring faces the same way in every phase.

use nalgebra::{Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::mesh::triangle_grid::TriangleGrid;
use crate::mesh::TriangleMesh;
use crate::skeleton::centre_line::CentreLine;
use crate::skeleton::AirwaySkeleton;
use rayon::prelude::*;

#[derive(Debug, Clone, Copy)]
pub struct RingOptions {
    pub points_per_ring: usize,
    /// Samples along a branch about this far apart, mm.
    pub spacing_mm: f64,
}

impl Default for RingOptions {
    fn default() -> Self {
        Self {
            points_per_ring: 12,
            spacing_mm: 4.0,
        }
    }
}

/// What a control point is: on the centre line, or point `k` of a ring.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointLabel {
    /// The branch in the skeleton it was taken from.
    pub branch: usize,
    /// Where along the branch, 0 at its proximal node and 1 at its distal one.
    pub fraction: f64,
    /// `None` on the centre line; `Some(k)` for ring point k.
    pub ring: Option<u16>,
}

#[derive(Debug, Clone, Default)]
pub struct ControlPoints {
    pub points: Vec<Point3<f64>>,
    pub labels: Vec<PointLabel>,
    /// Ring rays that met no surface within reach (their point is put at the branch radius instead).
    pub missed: usize,
}

/// The fractions along a branch of `length` mm where rings go: about `spacing` apart, between fractions `lo`
/// and `hi`.
pub fn ring_fractions(length: f64, spacing: f64, (lo, hi): (f64, f64)) -> Vec<f64> {
    let n = (((hi - lo) * length / spacing.max(0.1)).round() as usize).max(1);
    (0..n)
        .map(|i| lo + (hi - lo) * (i as f64 + 0.5) / n as f64)
        .collect()
}

/// Where along a branch rings are stable from phase to phase: not in the first fifth, where the plane cuts the
/// bulge of the junction the branch leaves (measured: 0.5 mm of scatter there against 0.12 mm elsewhere on the
/// phantom), nor at a terminal branch's tip, which is where thinning stopped. The trachea is the other way up:
/// its upper end is where the scan stops, its lower end the carina.
pub fn stable_span(generation: u32, terminal: bool) -> (f64, f64) {
    match (generation, terminal) {
        (0, _) => (0.0, 0.85),
        (_, true) => (0.2, 0.7),
        _ => (0.2, 0.9),
    }
}

/// Control points for `branches` (each with its ring fractions), in that order; every branch's parent must come
/// before it so the angular reference can pass down.
pub fn control_points(
    skeleton: &AirwaySkeleton,
    mesh: &TriangleMesh,
    branches: &[(usize, Vec<f64>)],
    options: &RingOptions,
) -> ControlPoints {
    let index = TriangleGrid::new(mesh, 2.0);
    let lines: Vec<CentreLine> = skeleton.branches.iter().map(CentreLine::of).collect();
    // The reference direction at each branch's proximal and distal ends, by parallel transport.
    let mut start_ref = vec![None::<Vector3<f64>>; lines.len()];
    let mut end_ref = vec![None::<Vector3<f64>>; lines.len()];
    let mut order: Vec<usize> = (0..skeleton.branches.len()).collect();
    order.sort_by_key(|&b| skeleton.branches[b].generation);
    let h = |line: &CentreLine, s: f64| line.radius(s).max(2.0);
    for &b in &order {
        let line = &lines[b];
        let t0 = line.tangent(0.0, h(line, 0.0));
        let incoming = skeleton.branches[b].parent.and_then(|p| {
            end_ref[p].map(|r| {
                (
                    r,
                    lines[p].tangent(lines[p].length(), h(&lines[p], lines[p].length())),
                )
            })
        });
        let r0 = match incoming {
            Some((r, tp)) => transport(&r, &tp, &t0),
            // The trachea: the patient's anterior (−y in LPS), in the plane across the airway.
            None => orthogonal(&-Vector3::y(), &t0),
        };
        start_ref[b] = Some(r0);
        end_ref[b] = Some(carry(line, &r0, 1.0));
    }
    // Branch by branch in parallel, then joined in the branches' order.
    let per_branch: Vec<ControlPoints> = branches
        .par_iter()
        .map(|(b, fractions)| {
            let mut out = ControlPoints::default();
            let line = &lines[*b];
            let r0 =
                start_ref[*b].unwrap_or_else(|| orthogonal(&Vector3::x(), &line.tangent(0.0, 2.0)));
            for &f in fractions {
                let s = f * line.length();
                let t = line.tangent(s, h(line, s));
                let e1 = carry(line, &r0, f);
                let e2 = t.cross(&e1);
                let radius = line.radius(s);
                let reach = 3.0 * radius + 3.0;
                let cast = |c: &Vector3<f64>| -> (Vec<Point3<f64>>, usize) {
                    let origin = Point3::from(*c);
                    let mut missed = 0;
                    let ring = (0..options.points_per_ring)
                        .map(|k| {
                            let a = 2.0 * std::f64::consts::PI * k as f64
                                / options.points_per_ring as f64;
                            let dir = e1 * a.cos() + e2 * a.sin();
                            match index.ray_hit(&origin, &dir, reach) {
                                Some((d, _)) => origin + dir * d,
                                None => {
                                    missed += 1;
                                    origin + dir * radius
                                }
                            }
                        })
                        .collect();
                    (ring, missed)
                };
                // The voxel centre line is up to half a voxel off; the ring's own centroid (in its plane) is not.
                // Recentre twice and cast from there.
                let mut c = line.point(s);
                let (mut ring, mut missed) = cast(&c);
                for _ in 0..2 {
                    if missed > 0 {
                        break;
                    }
                    let centroid =
                        ring.iter().map(|p| p.coords).sum::<Vector3<f64>>() / ring.len() as f64;
                    let shift = centroid - c;
                    c += shift - t * shift.dot(&t);
                    (ring, missed) = cast(&c);
                }
                out.missed += missed;
                out.points.push(Point3::from(c));
                out.labels.push(PointLabel {
                    branch: *b,
                    fraction: f,
                    ring: None,
                });
                for (k, p) in ring.into_iter().enumerate() {
                    out.points.push(p);
                    out.labels.push(PointLabel {
                        branch: *b,
                        fraction: f,
                        ring: Some(k as u16),
                    });
                }
            }
            out
        })
        .collect();
    let mut out = ControlPoints::default();
    for part in per_branch {
        out.missed += part.missed;
        out.points.extend(part.points);
        out.labels.extend(part.labels);
    }
    out
}

/// `v` made perpendicular to unit `t` (or some perpendicular when `v` is along it), unit length.
fn orthogonal(v: &Vector3<f64>, t: &Vector3<f64>) -> Vector3<f64> {
    (v - t * v.dot(t))
        .try_normalize(1e-9)
        .or_else(|| t.cross(&Vector3::x()).try_normalize(1e-9))
        .unwrap_or_else(|| t.cross(&Vector3::y()).normalize())
}

/// Parallel transport of reference `r` across a change of tangent from `from` to `to`: the smallest rotation
/// taking one to the other.
fn transport(r: &Vector3<f64>, from: &Vector3<f64>, to: &Vector3<f64>) -> Vector3<f64> {
    let axis = from.cross(to);
    let sin = axis.norm();
    if sin < 1e-12 {
        return orthogonal(r, to);
    }
    let angle = sin.atan2(from.dot(to));
    let rot = Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(axis / sin), angle);
    orthogonal(&(rot * r), to)
}

/// The reference `r0` at the branch start carried to fraction `f`, in steps of about a millimetre.
fn carry(line: &CentreLine, r0: &Vector3<f64>, f: f64) -> Vector3<f64> {
    let target = f * line.length();
    let steps = (target.ceil() as usize).max(1);
    let h = |s: f64| line.radius(s).max(2.0);
    let mut r = orthogonal(r0, &line.tangent(0.0, h(0.0)));
    let mut t = line.tangent(0.0, h(0.0));
    for i in 1..=steps {
        let s = target * i as f64 / steps as f64;
        let next = line.tangent(s, h(s));
        r = transport(&r, &t, &next);
        t = next;
    }
    r
}
