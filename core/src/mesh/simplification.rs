//! A mesh with fewer triangles that stays within a distance of the original: edges collapsed by quadric error
//! (Garland & Heckbert 1997) through meshoptimizer's `simplify`. The simplified mesh keeps every vertex and its
//! number, and only its triangles change, so a deformation given per vertex (the shape model's) moves it as it
//! moves the original.
//!
//! Why: a marching-cubes wall has triangles a fraction of a voxel across, far finer than a pixel of the small
//! images registration renders, and a render's cost at those sizes is its triangles, not its pixels.

use meshopt::{simplify_decoder, SimplifyOptions};
use nalgebra::Vector3;

use super::TriangleMesh;

impl TriangleMesh {
    /// This mesh with as few triangles as keep each corner within `tolerance_mm` of the planes of the triangles it
    /// stood for (the middle of a long triangle across a curved wall sags further, up to some three times that);
    /// its open borders (a clipped wall's edge) stay where they are. The vertices are kept as they are.
    pub fn simplified(&self, tolerance_mm: f64) -> TriangleMesh {
        // A tolerance that is not a positive number (0 or NaN) asks for nothing to change.
        if self.triangles.is_empty()
            || tolerance_mm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        {
            return self.clone();
        }
        // Positions about their mean, so that single precision loses nothing that matters far from the origin.
        let mean = self
            .vertices
            .iter()
            .fold(Vector3::zeros(), |sum, v| sum + v.coords)
            / self.vertices.len() as f64;
        let positions: Vec<[f32; 3]> = self
            .vertices
            .iter()
            .map(|v| {
                let p = v.coords - mean;
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect();
        let indices: Vec<u32> = self.triangles.iter().flatten().copied().collect();
        let kept = simplify_decoder(
            &indices,
            &positions,
            0,
            tolerance_mm as f32,
            SimplifyOptions::ErrorAbsolute | SimplifyOptions::LockBorder,
            None,
        );
        TriangleMesh {
            vertices: self.vertices.clone(),
            triangles: kept.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    /// An open cylinder of `radius` round the z axis, `length` long, finely divided.
    fn cylinder(radius: f64, length: f64, around: usize, along: usize) -> TriangleMesh {
        let mut mesh = TriangleMesh::default();
        for k in 0..=along {
            for a in 0..around {
                let angle = std::f64::consts::TAU * a as f64 / around as f64;
                mesh.vertices.push(Point3::new(
                    radius * angle.cos(),
                    radius * angle.sin(),
                    length * k as f64 / along as f64,
                ));
            }
        }
        let at = |k: usize, a: usize| (k * around + a % around) as u32;
        for k in 0..along {
            for a in 0..around {
                mesh.triangles
                    .push([at(k, a), at(k + 1, a), at(k + 1, a + 1)]);
                mesh.triangles
                    .push([at(k, a), at(k + 1, a + 1), at(k, a + 1)]);
            }
        }
        mesh
    }

    #[test]
    fn a_simplified_cylinder_keeps_its_surface_its_vertices_and_its_ends() {
        let radius = 6.0;
        let mesh = cylinder(radius, 40.0, 180, 200);
        for tolerance in [0.005, 0.02, 0.1] {
            let simple = mesh.simplified(tolerance);
            assert_eq!(simple.vertices, mesh.vertices, "the vertices are kept");
            // Along the axis nothing bends, so long thin triangles stay on the surface: most can go.
            assert!(
                simple.triangles.len() * 4 < mesh.triangles.len(),
                "{tolerance} mm: {} of {} triangles",
                simple.triangles.len(),
                mesh.triangles.len()
            );
            // A flat triangle lies inside the curved wall by its sagitta; it may not sink further than allowed.
            let mut worst = 0f64;
            for t in 0..simple.triangles.len() {
                let [a, b, c] = simple.triangle(t);
                for (u, v) in [(1.0 / 3.0, 1.0 / 3.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5)] {
                    let p = a + (b - a) * u + (c - a) * v;
                    worst = worst.max((radius - p.xy().coords.norm()).abs());
                }
            }
            // meshoptimizer's error is the corners' distance to the planes they leave; a long flat triangle's
            // middle sags further (here up to three times as far at the finest tolerance).
            assert!(worst <= 3.0 * tolerance, "{tolerance} mm: {worst} mm off");
            // Still facing out and closed round: the same area to within the sagitta's share.
            let ratio = simple.area() / mesh.area();
            assert!((1.0 - ratio).abs() < 0.01, "{tolerance} mm: area ×{ratio}");
            // The open ends stay where they were: every vertex of either rim is still a corner.
            let used: std::collections::HashSet<u32> =
                simple.triangles.iter().flatten().copied().collect();
            for a in 0..180u32 {
                assert!(
                    used.contains(&a) && used.contains(&(200 * 180 + a)),
                    "rim vertex {a}"
                );
            }
        }
        // Nothing to simplify, or no tolerance: the mesh as it is.
        assert_eq!(mesh.simplified(0.0), mesh);
        assert_eq!(
            TriangleMesh::default().simplified(0.1),
            TriangleMesh::default()
        );
    }
}
