//! The airway's lumen as the tracker asks of it (beyond the paper): how far a point of the CT lies inside or
//! outside the model's wall at the breathing b₁ of an instant, so that particles the model puts outside the
//! airway can be weighted down. A bronchoscope cannot be outside the wall it looks at; a particle there is one
//! the measurements have not yet ruled out.
//!
//! The wall (the reference mesh deformed to b₁, as the registration deforms it) is filled at a few levels of b₁
//! across the recording, over the box the EM tip visits: each column of voxels along z counts the wall's
//! crossings by the side they face, so that an open end of the mesh (a bronchus cut off by the scan) spoils no
//! more than its own columns. Each level's signed distance is the exact Euclidean distance transform of its
//! inside and of its outside; between voxels and between levels it is interpolated linearly. A grid rather than
//! a nearest-triangle query per particle: a particle in the trachea is some 8 mm from the nearest wall, and a
//! search that far costs thousands of triangles, 5 000 times a field.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::mesh::TriangleMesh;
use crate::model_files::DeformationFile;
use crate::registration::video_registration::{AirwayAtBreath, Mode, VideoRegistration};
use crate::skeleton::distance_transform::squared_distance_to_outside;
use crate::volume::{VoxelGrid, VoxelMask};

/// How the lumen is sampled and how hard it weighs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LumenOptions {
    /// The grid's voxel, mm (coarsened where the box would hold more than `max_voxels`).
    pub cell_mm: f64,
    /// How far round the EM tip's path the box reaches, mm.
    pub margin_mm: f64,
    /// The most the wall may move between two levels of b₁, mm (fewer levels where it moves less).
    pub level_step_mm: f64,
    pub max_levels: usize,
    pub max_voxels: usize,
    /// A particle this far outside the wall has its weight lowered by e^(−½); further, as a Gaussian.
    pub sd_mm: f64,
    /// The least a particle's weight is multiplied by: where the camera truly is outside the model (a branch the
    /// segmentation missed), every particle is outside and none is favoured for being nearer the wall.
    pub floor: f64,
}

impl Default for LumenOptions {
    fn default() -> Self {
        Self {
            cell_mm: 0.75,
            margin_mm: 12.0,
            level_step_mm: 0.4,
            max_levels: 12,
            max_voxels: 3_000_000,
            sd_mm: 0.5,
            floor: 0.05,
        }
    }
}

/// The model's lumen over a box at several levels of b₁.
#[derive(Debug, Clone)]
pub struct AirwayLumen {
    grid: VoxelGrid,
    /// b₁ ascending, and the signed distance (mm, negative inside) at each voxel.
    levels: Vec<(f64, Vec<f32>)>,
    options: LumenOptions,
}

impl AirwayLumen {
    /// The lumen of `deformation` over the box from `low` to `high` (mm, CT LPS), for b₁ from `b1.0` to `b1.1`.
    pub fn build(
        deformation: &DeformationFile,
        low: Point3<f64>,
        high: Point3<f64>,
        b1: (f64, f64),
        options: &LumenOptions,
    ) -> Self {
        let extent = (high - low).map(|e| e.max(0.0));
        let mut cell = options.cell_mm.max(0.05);
        let count = |cell: f64| {
            extent
                .iter()
                .map(|e| (e / cell).ceil() as usize + 1)
                .product::<usize>()
        };
        if count(cell) > options.max_voxels.max(1) {
            cell *= (count(cell) as f64 / options.max_voxels.max(1) as f64).cbrt() * 1.01;
        }
        let dims = [0, 1, 2].map(|a| (extent[a] / cell).ceil() as usize + 1);
        let grid = VoxelGrid {
            dims,
            spacing: Vector3::repeat(cell),
            origin: low.coords,
            direction: nalgebra::Matrix3::identity(),
        };
        let airway = AirwayAtBreath::new(deformation);
        let (lo, hi) = (b1.0.min(b1.1), b1.0.max(b1.1));
        // The wall's largest motion per unit b₁ sets how many levels keep the step between two under the limit.
        let moves = deformation.modes.first().map_or(0.0, |m| {
            m.iter()
                .map(|v| f64::from(v[0].hypot(v[1]).hypot(v[2])))
                .fold(0.0, f64::max)
        });
        let levels = if hi - lo < 1e-12 {
            1
        } else {
            (((hi - lo) * moves / options.level_step_mm.max(1e-6)).ceil() as usize + 1)
                .clamp(2, options.max_levels.max(2))
        };
        let at: Vec<f64> = (0..levels)
            .map(|k| {
                if levels == 1 {
                    lo
                } else {
                    lo + (hi - lo) * k as f64 / (levels - 1) as f64
                }
            })
            .collect();
        let triangles = &deformation.triangles;
        let levels = at
            .par_iter()
            .map(|&b| {
                let mesh = TriangleMesh {
                    vertices: airway.vertices(Some(b)),
                    triangles: triangles.clone(),
                };
                (b, signed_distance(&filled(&mesh, &grid)))
            })
            .collect();
        Self {
            grid,
            levels,
            options: *options,
        }
    }

    /// The lumen about a registration's path: the box round its fields' EM cameras (mode c) and the b₁ they
    /// span. `None` where no field has an EM pose.
    pub fn along(
        registration: &VideoRegistration,
        deformation: &DeformationFile,
        options: &LumenOptions,
    ) -> Option<Self> {
        let mut low = Vector3::repeat(f64::INFINITY);
        let mut high = Vector3::repeat(f64::NEG_INFINITY);
        let (mut b_lo, mut b_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for field in &registration.fields {
            let Some(pose) = field.pose(Mode::Breathing).and_then(|p| p.pose) else {
                continue;
            };
            low = low.inf(&pose.translation.vector);
            high = high.sup(&pose.translation.vector);
            b_lo = b_lo.min(field.b1);
            b_hi = b_hi.max(field.b1);
        }
        if !b_lo.is_finite() {
            return None;
        }
        let margin = Vector3::repeat(options.margin_mm);
        Some(Self::build(
            deformation,
            Point3::from(low - margin),
            Point3::from(high + margin),
            (b_lo, b_hi),
            options,
        ))
    }

    pub fn options(&self) -> &LumenOptions {
        &self.options
    }

    /// The levels of b₁ the wall was filled at.
    pub fn levels(&self) -> Vec<f64> {
        self.levels.iter().map(|l| l.0).collect()
    }

    pub fn voxel_mm(&self) -> f64 {
        self.grid.spacing.x
    }

    /// The signed distance (mm, negative inside) of `x` from the wall at `b1`; `None` outside the box. Beyond the
    /// levels' range, the nearest level's.
    pub fn signed_distance(&self, x: &Point3<f64>, b1: f64) -> Option<f64> {
        let u = (x.coords - self.grid.origin) / self.grid.spacing.x;
        let [nx, ny, nz] = self.grid.dims;
        let mut base = [0usize; 3];
        let mut frac = [0f64; 3];
        for a in 0..3 {
            let n = [nx, ny, nz][a];
            if !(u[a] >= 0.0 && u[a] <= (n - 1) as f64) || n < 2 {
                return None;
            }
            let f = u[a].floor().min((n - 2) as f64);
            base[a] = f as usize;
            frac[a] = u[a] - f;
        }
        let at = |values: &[f32]| {
            let mut sum = 0.0;
            for corner in 0..8 {
                let mut w = 1.0;
                let mut ijk = base;
                for a in 0..3 {
                    if corner >> a & 1 == 1 {
                        ijk[a] += 1;
                        w *= frac[a];
                    } else {
                        w *= 1.0 - frac[a];
                    }
                }
                sum += w * f64::from(values[self.grid.index(ijk)]);
            }
            sum
        };
        let k = self.levels.partition_point(|l| l.0 < b1);
        Some(match k {
            0 => at(&self.levels[0].1),
            k if k == self.levels.len() => at(&self.levels[k - 1].1),
            k => {
                let (b0, v0) = &self.levels[k - 1];
                let (b1_, v1) = &self.levels[k];
                let t = ((b1 - b0) / (b1_ - b0).max(1e-12)).clamp(0.0, 1.0);
                at(v0) * (1.0 - t) + at(v1) * t
            }
        })
    }

    /// The log of the factor a particle at `x` is weighted by: 0 inside the wall (and outside the box), a
    /// Gaussian fall past it, no lower than the floor's.
    pub fn log_weight(&self, x: &Point3<f64>, b1: f64) -> f64 {
        match self.signed_distance(x, b1) {
            Some(s) if s > 0.0 => {
                let z = s / self.options.sd_mm.max(1e-9);
                (-0.5 * z * z).max(self.options.floor.max(1e-300).ln())
            }
            _ => 0.0,
        }
    }
}

/// The voxels of `grid` inside the closed `mesh` (its normals out): along each column in z, the wall's crossings
/// in order, one facing down entering and one facing up leaving.
fn filled(mesh: &TriangleMesh, grid: &VoxelGrid) -> VoxelMask {
    let [nx, ny, nz] = grid.dims;
    let h = grid.spacing.x;
    let origin = grid.origin;
    // Column centres a hair off the voxel centres' lattice, so that no column runs exactly through a vertex or an
    // edge shared by two triangles (which would count the crossing twice or not at all).
    let (ex, ey) = (h * 1.37e-6, h * 2.91e-6);
    let mut crossings: Vec<Vec<(f64, i8)>> = vec![Vec::new(); nx * ny];
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.triangle(t);
        let lo = a.coords.inf(&b.coords).inf(&c.coords);
        let hi = a.coords.sup(&b.coords).sup(&c.coords);
        let i0 = ((lo.x - origin.x - ex) / h).ceil().max(0.0) as usize;
        let j0 = ((lo.y - origin.y - ey) / h).ceil().max(0.0) as usize;
        let i1 = ((hi.x - origin.x - ex) / h).floor();
        let j1 = ((hi.y - origin.y - ey) / h).floor();
        if i1 < 0.0 || j1 < 0.0 {
            continue;
        }
        let (i1, j1) = ((i1 as usize).min(nx - 1), (j1 as usize).min(ny - 1));
        let normal_z = (b - a).cross(&(c - a)).z;
        if normal_z == 0.0 {
            continue;
        }
        let side: i8 = if normal_z < 0.0 { 1 } else { -1 };
        for j in j0..=j1 {
            let y = origin.y + j as f64 * h + ey;
            for i in i0..=i1 {
                let x = origin.x + i as f64 * h + ex;
                // Barycentric weights of (x, y) in the triangle's projection.
                let edge = |p: &Point3<f64>, q: &Point3<f64>| {
                    (q.x - p.x) * (y - p.y) - (q.y - p.y) * (x - p.x)
                };
                let (wa, wb, wc) = (edge(&b, &c), edge(&c, &a), edge(&a, &b));
                let inside =
                    (wa > 0.0 && wb > 0.0 && wc > 0.0) || (wa < 0.0 && wb < 0.0 && wc < 0.0);
                if !inside {
                    continue;
                }
                let total = wa + wb + wc;
                let z = (wa * a.z + wb * b.z + wc * c.z) / total;
                crossings[j * nx + i].push((z, side));
            }
        }
    }
    let mut mask = VoxelMask::empty(grid.clone());
    for (column, list) in crossings.iter_mut().enumerate() {
        if list.is_empty() {
            continue;
        }
        list.sort_by(|p, q| p.0.total_cmp(&q.0));
        let (i, j) = (column % nx, column / nx);
        let mut depth = 0i32;
        let mut next = 0;
        for k in 0..nz {
            let z = origin.z + k as f64 * h;
            while next < list.len() && list[next].0 < z {
                depth += i32::from(list[next].1);
                next += 1;
            }
            if depth > 0 {
                mask.inside[grid.index([i, j, k])] = true;
            }
        }
    }
    mask
}

/// The signed distance (mm, negative inside) from each voxel's centre to the wall, half a voxel short of the
/// centre of the nearest voxel of the other side.
fn signed_distance(inside: &VoxelMask) -> Vec<f32> {
    let half = inside.grid.spacing.x / 2.0;
    let outside = VoxelMask {
        grid: inside.grid.clone(),
        inside: inside.inside.iter().map(|v| !v).collect(),
    };
    let (deep, away) = rayon::join(
        || squared_distance_to_outside(inside),
        || squared_distance_to_outside(&outside),
    );
    // Where one side is empty the other's distance is unbounded: a far figure, not infinity, to interpolate.
    const FAR: f64 = 1e3;
    (0..inside.inside.len())
        .map(|n| {
            if inside.inside[n] {
                let d = f64::from(deep.at(n)).sqrt();
                -(if d.is_finite() && d < FAR {
                    d - half
                } else {
                    FAR
                }) as f32
            } else {
                let d = f64::from(away.at(n)).sqrt();
                (if d.is_finite() && d < FAR {
                    d - half
                } else {
                    FAR
                }) as f32
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed box-shaped tube (a square duct with end caps) from z = `bottom` to `top`, normals out.
    fn duct(half: f64, bottom: f64, top: f64) -> TriangleMesh {
        let mut mesh = TriangleMesh::default();
        for &z in &[bottom, top] {
            for &(x, y) in &[(-half, -half), (half, -half), (half, half), (-half, half)] {
                mesh.vertices.push(Point3::new(x, y, z));
            }
        }
        // Quads as two triangles each, wound so that their normals point out.
        let quads = [
            [0, 3, 2, 1], // bottom (z = 0), facing −z
            [4, 5, 6, 7], // top, facing +z
            [0, 1, 5, 4], // y = −half
            [1, 2, 6, 5], // x = +half
            [2, 3, 7, 6], // y = +half
            [3, 0, 4, 7], // x = −half
        ];
        for [a, b, c, d] in quads {
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
        mesh
    }

    #[test]
    fn a_closed_duct_is_filled_inside_and_its_signed_distance_is_the_distance_to_its_nearest_wall()
    {
        // Walls between the voxels' centres, as a scan's are.
        let (half, bottom, top) = (4.1, 0.2, 30.1);
        let mesh = duct(half, bottom, top);
        for t in 0..mesh.triangles.len() {
            let [a, b, c] = mesh.triangle(t);
            let centroid = (a.coords + b.coords + c.coords) / 3.0;
            let outward = centroid - Vector3::new(0.0, 0.0, 15.0);
            assert!(
                mesh.triangle_normal(t).dot(&outward) > 0.0,
                "triangle {t} faces in"
            );
        }
        let cell = 0.5;
        let grid = VoxelGrid {
            dims: [25, 25, 71],
            spacing: Vector3::repeat(cell),
            origin: Vector3::new(-6.0, -6.0, -2.5),
            direction: nalgebra::Matrix3::identity(),
        };
        let mask = filled(&mesh, &grid);
        let expected = (0..grid.len())
            .filter(|&n| {
                let p = grid.position(n);
                p.x.abs() < half && p.y.abs() < half && p.z > bottom && p.z < top
            })
            .count();
        let found = mask.inside.iter().filter(|v| **v).count();
        assert_eq!(found, expected);
        let sd = signed_distance(&mask);
        for (n, &found) in sd.iter().enumerate() {
            let p = grid.position(n);
            // Inside, the nearest wall of the duct; outside, the distance to the duct's box.
            let truth = if mask.inside[n] {
                -(half - p.x.abs())
                    .min(half - p.y.abs())
                    .min(p.z - bottom)
                    .min(top - p.z)
            } else {
                let q = Vector3::new(
                    (p.x.abs() - half).max(0.0),
                    (p.y.abs() - half).max(0.0),
                    (bottom - p.z).max(p.z - top).max(0.0),
                );
                q.norm()
            };
            assert!(
                (f64::from(found) - truth).abs() <= cell * 0.51 + 1e-9,
                "voxel at {p:?}: {found} against {truth}"
            );
        }
    }

    #[test]
    fn an_open_end_spoils_only_its_own_columns() {
        // The duct without its top cap: columns through the open top see one crossing, entering, and stay
        // inside to the top of the grid; the rest of the duct is filled as before.
        let mut mesh = duct(4.1, 0.2, 30.1);
        mesh.triangles.drain(2..4);
        let grid = VoxelGrid {
            dims: [25, 25, 40],
            spacing: Vector3::repeat(0.5),
            origin: Vector3::new(-6.0, -6.0, -2.5),
            direction: nalgebra::Matrix3::identity(),
        };
        let mask = filled(&mesh, &grid);
        for n in 0..grid.len() {
            let p = grid.position(n);
            let inside = p.x.abs() < 4.1 && p.y.abs() < 4.1 && p.z > 0.2;
            assert_eq!(mask.inside[n], inside, "voxel at {p:?}");
        }
    }
}
