//! The phantom airway as a solid: each branch a capsule (a cylinder with rounded ends) around its centerline,
//! its wall a thicker capsule, its artery a capsule beside it. Deformed by moving the centerline nodes with the
//! breathing field at that instant (the lumen keeps its radius), so that the CT phases, the video and the ground
//! truth all see one airway. A uniform grid of cells lists the capsules near each cell.

use nalgebra::{Point3, Vector3};

use super::airway_tree::AirwayTree;
use super::breathing::BreathingField;

#[derive(Debug, Clone)]
pub struct Capsule {
    pub branch: usize,
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub radius: f64,
    pub wall: f64,
    pub vessel_a: Point3<f64>,
    pub vessel_b: Point3<f64>,
    pub vessel_radius: f64,
}

/// A unit vector perpendicular to `v`.
pub fn perpendicular(v: &Vector3<f64>) -> Vector3<f64> {
    let a = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    v.cross(&a).normalize()
}

/// Distance from `x` to the segment `a`–`b`, and where along it (0 at a, 1 at b) the nearest point is.
pub fn segment_distance(x: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> (f64, f64) {
    let ab = b - a;
    let t = ((x - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    ((x - (a + ab * t)).norm(), t)
}

/// What is at a point: signed distances (negative inside) to the lumen, the outer wall and the nearest artery.
#[derive(Debug, Clone, Copy)]
pub struct Probe {
    pub lumen: f64,
    pub wall: f64,
    pub vessel: f64,
    /// The branch whose lumen is nearest, and where along it.
    pub branch: usize,
    pub along: f64,
}

#[derive(Debug, Clone)]
pub struct AirwayGeometry {
    pub capsules: Vec<Capsule>,
    origin: Point3<f64>,
    cell: f64,
    dims: [usize; 3],
    cells: Vec<Vec<u32>>,
    /// Beyond this, a probe only says "far".
    reach: f64,
}

impl AirwayGeometry {
    /// The airway at breathing coefficient `b1`.
    pub fn at(tree: &AirwayTree, field: &BreathingField, b1: f64) -> Self {
        let node = |p: &Point3<f64>| p + field.displacement(p, b1);
        let capsules: Vec<Capsule> = tree
            .branches
            .iter()
            .map(|br| {
                let (a, b) = (node(&br.start), node(&br.end));
                let offset = br.vessel_side * (br.radius + br.wall + br.vessel_radius + 0.8);
                // The artery starts a little along the branch, so that it does not cross the parent's lumen.
                let start = a + (b - a) * 0.15;
                Capsule {
                    branch: br.id,
                    a,
                    b,
                    radius: br.radius,
                    wall: br.wall,
                    vessel_a: start + offset,
                    vessel_b: b + offset,
                    vessel_radius: br.vessel_radius,
                }
            })
            .collect();
        Self::index(capsules, 4.0)
    }

    fn index(capsules: Vec<Capsule>, reach: f64) -> Self {
        let cell = 4.0;
        let mut lo = Point3::new(f64::MAX, f64::MAX, f64::MAX);
        let mut hi = Point3::new(f64::MIN, f64::MIN, f64::MIN);
        let extent = |c: &Capsule| c.radius + c.wall + 2.0 * c.vessel_radius + 1.0 + reach;
        for c in &capsules {
            let e = extent(c);
            for p in [c.a, c.b, c.vessel_a, c.vessel_b] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - e);
                    hi[k] = hi[k].max(p[k] + e);
                }
            }
        }
        let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / cell).ceil() as usize).max(1));
        let mut cells = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        for (n, c) in capsules.iter().enumerate() {
            let e = extent(c);
            let mut clo = [0usize; 3];
            let mut chi = [0usize; 3];
            for k in 0..3 {
                let (mn, mx) = [c.a[k], c.b[k], c.vessel_a[k], c.vessel_b[k]]
                    .iter()
                    .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
                clo[k] = (((mn - e - lo[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1);
                chi[k] = (((mx + e - lo[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1);
            }
            // Only the cells the capsule (or its artery) can reach, not its whole bounding box.
            let half_diagonal = cell * 3f64.sqrt() / 2.0;
            for i in clo[0]..=chi[0] {
                for j in clo[1]..=chi[1] {
                    for k in clo[2]..=chi[2] {
                        let centre = lo
                            + Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * cell;
                        let near_airway =
                            segment_distance(&centre, &c.a, &c.b).0 <= e + half_diagonal;
                        let near_vessel = segment_distance(&centre, &c.vessel_a, &c.vessel_b).0
                            <= e + half_diagonal;
                        if near_airway || near_vessel {
                            cells[(k * dims[1] + j) * dims[0] + i].push(n as u32);
                        }
                    }
                }
            }
        }
        Self {
            capsules,
            origin: lo,
            cell,
            dims,
            cells,
            reach,
        }
    }

    fn near(&self, x: &Point3<f64>) -> &[u32] {
        let mut idx = [0usize; 3];
        for k in 0..3 {
            let f = (x[k] - self.origin[k]) / self.cell;
            if f < 0.0 || f >= self.dims[k] as f64 {
                return &[];
            }
            idx[k] = f as usize;
        }
        &self.cells[(idx[2] * self.dims[1] + idx[1]) * self.dims[0] + idx[0]]
    }

    pub fn probe(&self, x: &Point3<f64>) -> Probe {
        let far = self.reach + 1.0;
        let mut probe = Probe {
            lumen: far,
            wall: far,
            vessel: far,
            branch: usize::MAX,
            along: 0.0,
        };
        for &n in self.near(x) {
            let c = &self.capsules[n as usize];
            let (d, t) = segment_distance(x, &c.a, &c.b);
            if d - c.radius < probe.lumen {
                probe.lumen = d - c.radius;
                probe.branch = c.branch;
                probe.along = t;
            }
            probe.wall = probe.wall.min(d - c.radius - c.wall);
            if c.vessel_radius > 0.0 {
                let (dv, _) = segment_distance(x, &c.vessel_a, &c.vessel_b);
                probe.vessel = probe.vessel.min(dv - c.vessel_radius);
            }
        }
        probe
    }

    /// Signed distance to the lumen surface (negative inside the air), exact near the airway.
    pub fn lumen_distance(&self, x: &Point3<f64>) -> f64 {
        self.probe(x).lumen
    }

    /// The lumen's wall within a cube of half-side `half_mm` around `centre`, meshed by marching cubes on the exact
    /// distance sampled every `spacing_mm` (closed where the lumen leaves the cube): the true surface the
    /// renderer and the registration are measured against.
    pub fn wall_mesh_near(
        &self,
        centre: &Point3<f64>,
        half_mm: f64,
        spacing_mm: f64,
    ) -> crate::mesh::TriangleMesh {
        use rayon::prelude::*;
        let side = (2.0 * half_mm / spacing_mm).round().max(1.0) as usize + 1;
        let dims = [side; 3];
        let lo = centre - Vector3::repeat(half_mm);
        let mut values = vec![0f32; side * side * side];
        values.par_iter_mut().enumerate().for_each(|(n, v)| {
            let (i, j, k) = (n % side, (n / side) % side, n / (side * side));
            let p = lo + Vector3::new(i as f64, j as f64, k as f64) * spacing_mm;
            *v = self.lumen_distance(&p) as f32;
        });
        crate::mesh::marching_cubes::marching_cubes(&values, dims, 0.0, |c| lo + c * spacing_mm)
    }
}
