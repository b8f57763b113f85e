//! Stage 6 of the airway model: the Active Shape Model s = s̄ + P b (paper Eq. 1; Cootes et al. 1995). PCA of
//! the phases' shape vectors, by the eigen-decomposition of their N×N Gram matrix (there are far fewer phases
//! than coordinates, so this is the SVD of the data matrix at a fraction of the cost). Optional rigid Procrustes
//! alignment first; off by default because the phases share the scanner's coordinates and the motion to model
//! includes the rigid part.

use nalgebra::{DMatrix, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeModelError {
    #[error("a shape model needs at least two shapes, got {0}")]
    TooFewShapes(usize),
    #[error("shape {0} has {1} coordinates, the first has {2}")]
    Mismatch(usize, usize, usize),
}

/// Eigenvectors as columns, unit length; variances λ_k, largest first.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShapeModel {
    pub mean: Vec<f64>,
    pub modes: Vec<Vec<f64>>,
    pub variances: Vec<f64>,
    /// Each training shape's coefficients.
    pub training_b: Vec<Vec<f64>>,
}

impl ShapeModel {
    pub fn fit(shapes: &[Vec<f64>]) -> Result<Self, ShapeModelError> {
        let n = shapes.len();
        if n < 2 {
            return Err(ShapeModelError::TooFewShapes(n));
        }
        let d = shapes[0].len();
        for (i, s) in shapes.iter().enumerate() {
            if s.len() != d {
                return Err(ShapeModelError::Mismatch(i, s.len(), d));
            }
        }
        let mut mean = vec![0.0; d];
        for s in shapes {
            for (m, x) in mean.iter_mut().zip(s) {
                *m += x / n as f64;
            }
        }
        let centred: Vec<Vec<f64>> = shapes
            .iter()
            .map(|s| s.iter().zip(&mean).map(|(x, m)| x - m).collect())
            .collect();
        let gram = DMatrix::from_fn(n, n, |i, j| {
            centred[i]
                .iter()
                .zip(&centred[j])
                .map(|(a, b)| a * b)
                .sum::<f64>()
        });
        let eig = gram.symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut modes = Vec::new();
        let mut variances = Vec::new();
        let total: f64 = eig.eigenvalues.iter().map(|x| x.max(0.0)).sum();
        for &k in &order {
            let value = eig.eigenvalues[k];
            // The centred shapes span at most n − 1 directions; drop the null ones.
            if value <= 1e-12 * total.max(1e-300) || modes.len() >= n - 1 {
                continue;
            }
            let mut v = vec![0.0; d];
            for (i, row) in centred.iter().enumerate() {
                let w = eig.eigenvectors[(i, k)];
                for (x, c) in v.iter_mut().zip(row) {
                    *x += w * c;
                }
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            modes.push(v);
            variances.push(value / (n - 1) as f64);
        }
        let mut model = Self {
            mean,
            modes,
            variances,
            training_b: Vec::new(),
        };
        model.training_b = shapes
            .iter()
            .map(|s| model.project(s, usize::MAX))
            .collect();
        Ok(model)
    }

    pub fn points(&self) -> usize {
        self.mean.len() / 3
    }

    /// b = Pᵀ (s − s̄) over the first `m` modes.
    pub fn project(&self, shape: &[f64], m: usize) -> Vec<f64> {
        self.modes
            .iter()
            .take(m)
            .map(|p| {
                p.iter()
                    .zip(shape.iter().zip(&self.mean))
                    .map(|(p, (s, m))| p * (s - m))
                    .sum()
            })
            .collect()
    }

    /// s = s̄ + P b.
    pub fn reconstruct(&self, b: &[f64]) -> Vec<f64> {
        let mut s = self.mean.clone();
        for (p, &bk) in self.modes.iter().zip(b) {
            for (x, pk) in s.iter_mut().zip(p) {
                *x += bk * pk;
            }
        }
        s
    }

    /// Share of the total variance in each mode.
    pub fn explained(&self) -> Vec<f64> {
        let total: f64 = self.variances.iter().sum();
        self.variances
            .iter()
            .map(|v| v / total.max(1e-300))
            .collect()
    }
}

/// Mean distance between corresponding points of two shape vectors, mm.
pub fn mean_point_distance(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() / 3;
    (0..n)
        .map(|i| {
            (Vector3::new(a[3 * i], a[3 * i + 1], a[3 * i + 2])
                - Vector3::new(b[3 * i], b[3 * i + 1], b[3 * i + 2]))
            .norm()
        })
        .sum::<f64>()
        / n.max(1) as f64
}

/// Rigid Procrustes (Kabsch): each shape rotated and translated onto the first, iterated onto their mean.
pub fn align_rigidly(shapes: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let to_points = |s: &[f64]| -> Vec<Vector3<f64>> {
        s.chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect()
    };
    let mut target = to_points(&shapes[0]);
    let mut out: Vec<Vec<Vector3<f64>>> = shapes.iter().map(|s| to_points(s)).collect();
    for _ in 0..3 {
        let tc = target.iter().sum::<Vector3<f64>>() / target.len() as f64;
        for pts in &mut out {
            let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
            let h: Matrix3<f64> = pts
                .iter()
                .zip(&target)
                .map(|(p, q)| (p - c) * (q - tc).transpose())
                .sum();
            let svd = h.svd(true, true);
            let (u, vt) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
            let mut dfix = Matrix3::identity();
            dfix[(2, 2)] = (vt.transpose() * u.transpose()).determinant().signum();
            let r = vt.transpose() * dfix * u.transpose();
            for p in pts.iter_mut() {
                *p = r * (*p - c) + tc;
            }
        }
        let n = out.len() as f64;
        target = (0..target.len())
            .map(|i| out.iter().map(|s| s[i]).sum::<Vector3<f64>>() / n)
            .collect();
    }
    out.into_iter()
        .map(|pts| pts.iter().flat_map(|p| [p.x, p.y, p.z]).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_mode_recovers_a_one_parameter_family_exactly() {
        // Shapes s_i = base + t_i · direction: one mode, all the variance, b proportional to t.
        let base: Vec<f64> = (0..30).map(|i| (i as f64 * 0.37).sin() * 10.0).collect();
        let dir: Vec<f64> = (0..30).map(|i| (i as f64 * 0.11).cos()).collect();
        let ts = [-2.0, -0.5, 0.0, 1.0, 3.5, 4.0];
        let shapes: Vec<Vec<f64>> = ts
            .iter()
            .map(|t| base.iter().zip(&dir).map(|(b, d)| b + t * d).collect())
            .collect();
        let m = ShapeModel::fit(&shapes).unwrap();
        assert_eq!(m.modes.len(), 1);
        assert!((m.explained()[0] - 1.0).abs() < 1e-12);
        let norm = dir.iter().map(|x| x * x).sum::<f64>().sqrt();
        let mean_t = ts.iter().sum::<f64>() / 6.0;
        for (s, t) in shapes.iter().zip(ts) {
            let b = m.project(s, 1)[0];
            assert!((b.abs() - ((t - mean_t) * norm).abs()).abs() < 1e-9);
            assert!(mean_point_distance(&m.reconstruct(&[b]), s) < 1e-9);
        }
        let var_t = ts.iter().map(|t| (t - mean_t).powi(2)).sum::<f64>() / 5.0;
        assert!((m.variances[0] - var_t * norm * norm).abs() < 1e-9);
    }
}
