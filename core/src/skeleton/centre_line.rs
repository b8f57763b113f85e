//! A branch's centre line as a curve parametrised by arc length: positions, tangents and radii anywhere along
//! it, for sampling at the same fractions in every phase.

use nalgebra::Vector3;

use super::SkeletonBranch;

#[derive(Debug, Clone)]
pub struct CentreLine {
    points: Vec<Vector3<f64>>,
    radii: Vec<f64>,
    /// Arc length at each point.
    at: Vec<f64>,
}

impl CentreLine {
    pub fn of(branch: &SkeletonBranch) -> Self {
        let points: Vec<Vector3<f64>> = branch.points.iter().map(|&p| p.into()).collect();
        let mut at = vec![0.0];
        for w in points.windows(2) {
            at.push(at.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
        }
        Self {
            points,
            radii: branch.radii_mm.clone(),
            at,
        }
    }

    pub fn length(&self) -> f64 {
        self.at.last().copied().unwrap_or(0.0)
    }

    /// Index of the segment holding arc length `s`, and the fraction along it.
    fn locate(&self, s: f64) -> (usize, f64) {
        let s = s.clamp(0.0, self.length());
        let i = self
            .at
            .partition_point(|&x| x <= s)
            .clamp(1, self.at.len().max(2) - 1)
            - 1;
        let span = (self.at[i + 1] - self.at[i]).max(1e-12);
        (i, ((s - self.at[i]) / span).clamp(0.0, 1.0))
    }

    pub fn point(&self, s: f64) -> Vector3<f64> {
        if self.points.len() < 2 {
            return self.points.first().copied().unwrap_or_default();
        }
        let (i, f) = self.locate(s);
        self.points[i] * (1.0 - f) + self.points[i + 1] * f
    }

    pub fn radius(&self, s: f64) -> f64 {
        if self.radii.len() < 2 {
            return self.radii.first().copied().unwrap_or(1.0);
        }
        let (i, f) = self.locate(s);
        self.radii[i] * (1.0 - f) + self.radii[i + 1] * f
    }

    /// Unit tangent at `s`, as the chord over ±`h` mm (voxel curves zigzag at the scale of a voxel).
    pub fn tangent(&self, s: f64, h: f64) -> Vector3<f64> {
        let l = self.length();
        let (a, b) = ((s - h).max(0.0), (s + h).min(l));
        (self.point(b) - self.point(a))
            .try_normalize(1e-12)
            .or_else(|| (self.point(l) - self.point(0.0)).try_normalize(1e-12))
            .unwrap_or_else(Vector3::z)
    }
}
