//! Taubin's λ|μ smoothing (Taubin, SIGGRAPH 1995): a shrinking Laplacian step (λ > 0) followed by an inflating
//! one (μ < −λ), which together low-pass filter the surface without the shrinkage of plain Laplacian smoothing.
//! The staircase of a voxel surface is high-frequency; the airway's shape is not.

use nalgebra::Vector3;

use super::TriangleMesh;
use crate::par_chunks;

#[derive(Debug, Clone, Copy)]
pub struct TaubinOptions {
    pub iterations: usize,
    pub lambda: f64,
    pub mu: f64,
}

impl Default for TaubinOptions {
    fn default() -> Self {
        // Pass-band k_PB = 1/λ + 1/μ ≈ 0.1, as Taubin recommends.
        Self {
            iterations: 10,
            lambda: 0.5,
            mu: -0.53,
        }
    }
}

pub fn smooth(mesh: &mut TriangleMesh, options: &TaubinOptions) {
    let (start, list) = mesh.vertex_neighbour_table();
    let mut pos: Vec<Vector3<f64>> = mesh.vertices.iter().map(|p| p.coords).collect();
    let mut next = pos.clone();
    // Below this many vertices a thread costs more than it saves.
    const LEAST_PER_THREAD: usize = 20_000;
    for _ in 0..options.iterations {
        for factor in [options.lambda, options.mu] {
            let step = |first: usize, out: &mut [Vector3<f64>]| {
                for (o, v) in out.iter_mut().zip(first..) {
                    let around = &list[start[v]..start[v + 1]];
                    *o = if around.is_empty() {
                        pos[v]
                    } else {
                        let mut sum = Vector3::zeros();
                        for &u in around {
                            sum += pos[u as usize];
                        }
                        let mean = sum / around.len() as f64;
                        pos[v] + (mean - pos[v]) * factor
                    };
                }
            };
            par_chunks::fill_chunks(&mut next, 1, LEAST_PER_THREAD, step);
            std::mem::swap(&mut pos, &mut next);
        }
    }
    for (p, q) in mesh.vertices.iter_mut().zip(&pos) {
        p.coords = *q;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::marching_cubes::marching_cubes;
    use nalgebra::Point3;

    #[test]
    fn smoothing_a_voxel_sphere_keeps_its_volume_and_removes_the_staircase() {
        let n = 30;
        let (c, r) = (14.5, 10.0);
        // A binary ball: the staircase surface marching cubes gives for a mask.
        let values: Vec<f32> = (0..n * n * n)
            .map(|m| {
                let (i, j, k) = (m % n, (m / n) % n, m / (n * n));
                let d = Vector3::new(i as f64 - c, j as f64 - c, k as f64 - c).norm();
                if d < r {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let mut mesh = marching_cubes(&values, [n; 3], 0.5, Point3::from);
        let spread = |m: &TriangleMesh| {
            let d: Vec<f64> = m
                .vertices
                .iter()
                .map(|p| (p.coords - Vector3::repeat(c)).norm())
                .collect();
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            (
                mean,
                (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt(),
            )
        };
        let (_, before) = spread(&mesh);
        let volume = mesh.signed_volume();
        smooth(&mut mesh, &TaubinOptions::default());
        let (mean, after) = spread(&mesh);
        assert!(after < 0.6 * before, "roughness {before} → {after}");
        assert!((mesh.signed_volume() / volume - 1.0).abs() < 0.02);
        assert!((mean - r).abs() < 0.3, "mean radius {mean}");
    }
}
