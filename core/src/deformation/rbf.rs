//! Stage 7 of the airway model: radial basis function deformation of the mesh from control-point displacements.
//!
//! Thin-plate (3-D biharmonic, φ(r) = r) with an affine part, or Wendland's compactly supported C² kernel
//! φ(r) = (1 − r/ρ)⁴₊ (4r/ρ + 1), which is positive definite in 3-D. The interpolation matrix depends only on
//! the control points, so it is factorised once and any number of displacement fields (one per shape mode)
//! solved against it; since a shape-model deformation is linear in b, each mode's field at every vertex is
//! computed once and deforming to any b is then a sum of vectors per vertex.

use nalgebra::{DMatrix, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::par_chunks;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kernel", rename_all = "snake_case")]
pub enum Kernel {
    ThinPlate,
    Wendland { support_mm: f64 },
}

impl Kernel {
    fn phi(self, r: f64) -> f64 {
        match self {
            Self::ThinPlate => r,
            Self::Wendland { support_mm } => {
                let q = r / support_mm;
                if q >= 1.0 {
                    0.0
                } else {
                    (1.0 - q).powi(4) * (4.0 * q + 1.0)
                }
            }
        }
    }

    fn affine(self) -> bool {
        matches!(self, Self::ThinPlate)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RbfError {
    #[error("no control points")]
    Empty,
    #[error("the interpolation system is singular (repeated or coplanar control points)")]
    Singular,
    #[error("{0} displacements for {1} control points")]
    Mismatch(usize, usize),
}

/// An interpolant fitted to fixed control points, ready to take displacement fields.
pub struct RbfInterpolant {
    centres: Vec<Point3<f64>>,
    kernel: Kernel,
    lu: nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>,
}

/// The solved weights of one or more displacement fields: rows are centres (then the affine part), three
/// columns per field.
pub struct RbfWeights {
    w: DMatrix<f64>,
}

impl RbfInterpolant {
    pub fn new(centres: Vec<Point3<f64>>, kernel: Kernel) -> Result<Self, RbfError> {
        let n = centres.len();
        if n == 0 {
            return Err(RbfError::Empty);
        }
        let extra = if kernel.affine() { 4 } else { 0 };
        let mut a = DMatrix::zeros(n + extra, n + extra);
        for i in 0..n {
            for j in 0..n {
                a[(i, j)] = kernel.phi((centres[i] - centres[j]).norm());
            }
            if extra > 0 {
                let p = centres[i];
                for (k, v) in [1.0, p.x, p.y, p.z].into_iter().enumerate() {
                    a[(i, n + k)] = v;
                    a[(n + k, i)] = v;
                }
            }
        }
        let lu = a.lu();
        if !lu.is_invertible() {
            return Err(RbfError::Singular);
        }
        Ok(Self {
            centres,
            kernel,
            lu,
        })
    }

    pub fn centres(&self) -> &[Point3<f64>] {
        &self.centres
    }

    /// Solves for several displacement fields at once (`fields[f][i]` is field f at centre i).
    pub fn solve(&self, fields: &[Vec<Vector3<f64>>]) -> Result<RbfWeights, RbfError> {
        let n = self.centres.len();
        let rows = self.lu.l().nrows();
        let mut rhs = DMatrix::zeros(rows, 3 * fields.len());
        for (f, field) in fields.iter().enumerate() {
            if field.len() != n {
                return Err(RbfError::Mismatch(field.len(), n));
            }
            for (i, d) in field.iter().enumerate() {
                for a in 0..3 {
                    rhs[(i, 3 * f + a)] = d[a];
                }
            }
        }
        let w = self.lu.solve(&rhs).ok_or(RbfError::Singular)?;
        Ok(RbfWeights { w })
    }

    /// Every field's displacement at each of `points`: `out[f][v]`. Threads over the points.
    pub fn evaluate(&self, weights: &RbfWeights, points: &[Point3<f64>]) -> Vec<Vec<Vector3<f64>>> {
        let fields = weights.w.ncols() / 3;
        let n = self.centres.len();
        let mut out = vec![vec![Vector3::zeros(); points.len()]; fields];
        let chunks = par_chunks::map_chunks(points, 1, 1, |first, chunk| {
            let mut part = vec![vec![Vector3::zeros(); chunk.len()]; fields];
            let mut phi = vec![0.0; n];
            for (v, p) in chunk.iter().enumerate() {
                for (i, c) in self.centres.iter().enumerate() {
                    phi[i] = self.kernel.phi((p - c).norm());
                }
                for (f, field) in part.iter_mut().enumerate() {
                    let mut d = Vector3::zeros();
                    for a in 0..3 {
                        let col = weights.w.column(3 * f + a);
                        let mut s: f64 = phi.iter().zip(col.iter()).map(|(x, w)| x * w).sum();
                        if self.kernel.affine() {
                            s += col[n] + col[n + 1] * p.x + col[n + 2] * p.y + col[n + 3] * p.z;
                        }
                        d[a] = s;
                    }
                    field[v] = d;
                }
            }
            (first, part)
        });
        for (first, part) in chunks {
            for (f, field) in part.into_iter().enumerate() {
                out[f][first..first + field.len()].copy_from_slice(&field);
            }
        }
        out
    }
}

/// Up to `max` of `points`, spread out (farthest-point sampling from the first), without repeats: RBF centres.
pub fn spread_subset(points: &[Point3<f64>], max: usize) -> Vec<usize> {
    if points.is_empty() {
        return Vec::new();
    }
    let mut chosen = vec![0usize];
    let mut nearest: Vec<f64> = points.iter().map(|p| (p - points[0]).norm()).collect();
    while chosen.len() < max.min(points.len()) {
        let (far, d) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, d)| (i, *d))
            .unwrap_or((0, 0.0));
        if d < 1e-6 {
            break;
        }
        chosen.push(far);
        for (x, p) in nearest.iter_mut().zip(points) {
            *x = x.min((p - points[far]).norm());
        }
    }
    chosen.sort_unstable();
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_kernels_interpolate_and_thin_plate_reproduces_affine_motion() {
        let centres: Vec<Point3<f64>> = (0..40)
            .map(|i| {
                let a = i as f64;
                Point3::new((a * 1.3).sin() * 20.0, (a * 0.7).cos() * 20.0, a - 20.0)
            })
            .collect();
        let affine =
            |p: &Point3<f64>| Vector3::new(0.1 * p.x + 2.0, -0.05 * p.z + 1.0, 0.02 * p.y - 0.5);
        let field: Vec<Vector3<f64>> = centres.iter().map(affine).collect();
        for kernel in [Kernel::ThinPlate, Kernel::Wendland { support_mm: 30.0 }] {
            let rbf = RbfInterpolant::new(centres.clone(), kernel).unwrap();
            let w = rbf.solve(std::slice::from_ref(&field)).unwrap();
            let at = rbf.evaluate(&w, &centres);
            for (got, want) in at[0].iter().zip(&field) {
                assert!(
                    (got - want).norm() < 1e-8,
                    "{kernel:?} does not interpolate"
                );
            }
        }
        // Away from the centres the thin-plate spline is exactly the affine motion.
        let rbf = RbfInterpolant::new(centres.clone(), Kernel::ThinPlate).unwrap();
        let w = rbf.solve(&[field]).unwrap();
        let probe = [Point3::new(3.0, -4.0, 7.0), Point3::new(-15.0, 9.0, 30.0)];
        for (got, p) in rbf.evaluate(&w, &probe)[0].iter().zip(&probe) {
            assert!((got - affine(p)).norm() < 1e-6);
        }
        assert_eq!(spread_subset(&centres, 10).len(), 10);
    }
}
