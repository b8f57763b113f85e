//! The phantom's breathing: a balloon below the main bifurcation inflates and deflates, pushing the airway
//! away from it. The displacement at a point x and time t is u(x, t) = b₁(t) · m(x), one mode m scaled by the
//! breathing coefficient b₁ (millimetres of carina displacement). m is smooth everywhere (C∞), largest near the
//! carina, and exactly zero at the fixed distal ends; its gradient is bounded so that x ↦ x + b₁ m(x) never
//! folds for the presets' amplitudes (the tests check det ∇ > 0 on a grid).

use nalgebra::{Matrix3, Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, serde::Serialize)]
pub struct BreathingField {
    pub balloon_centre: Point3<f64>,
    /// Softens the radial direction near the balloon (no singularity at its centre), mm.
    pub balloon_radius: f64,
    pub carina: Point3<f64>,
    /// Width of the region the balloon moves, mm.
    pub reach: f64,
    /// Points that never move, and how far from them the motion is damped, mm.
    pub fixed_points: Vec<Point3<f64>>,
    pub fixed_falloff: f64,
    /// Normalises m to unit length at the carina.
    scale: f64,
}

impl BreathingField {
    pub fn new(carina: Point3<f64>, fixed_points: Vec<Point3<f64>>) -> Self {
        let mut field = Self {
            // Below the carina and a little anterior, as the phantom's balloon.
            balloon_centre: carina + Vector3::new(0.0, -8.0, -28.0),
            balloon_radius: 20.0,
            carina,
            reach: 55.0,
            fixed_points,
            fixed_falloff: 12.0,
            scale: 1.0,
        };
        let at_carina = field.mode(&carina).norm();
        field.scale = if at_carina > 0.0 {
            1.0 / at_carina
        } else {
            1.0
        };
        field
    }

    /// The mode m(x): displacement per unit b₁.
    pub fn mode(&self, x: &Point3<f64>) -> Vector3<f64> {
        let from_balloon = x - self.balloon_centre;
        let radial =
            from_balloon / (from_balloon.norm_squared() + self.balloon_radius.powi(2)).sqrt();
        let envelope = (-(x - self.carina).norm_squared() / (2.0 * self.reach.powi(2))).exp();
        let fixed: f64 = self
            .fixed_points
            .iter()
            .map(|p| 1.0 - (-(x - p).norm_squared() / (2.0 * self.fixed_falloff.powi(2))).exp())
            .product();
        radial * (envelope * fixed * self.scale)
    }

    pub fn displacement(&self, x: &Point3<f64>, b1: f64) -> Vector3<f64> {
        self.mode(x) * b1
    }

    /// The Jacobian of x ↦ x + b₁ m(x), by central differences.
    pub fn jacobian(&self, x: &Point3<f64>, b1: f64) -> Matrix3<f64> {
        let h = 1e-3;
        let mut j = Matrix3::identity();
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = h;
            let d = (self.displacement(&(x + e), b1) - self.displacement(&(x - e), b1)) / (2.0 * h);
            j.set_column(k, &(j.column(k) + d));
        }
        j
    }
}

/// An irregular breathing trace: each breath has its own period and depth.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BreathingCycle {
    /// Start time of each breath, s, and its depth (peak b₁, mm); the last start ends the trace.
    pub breaths: Vec<(f64, f64)>,
}

impl BreathingCycle {
    pub fn irregular(rng: &mut ChaCha8Rng, duration: f64, period: f64, amplitude: f64) -> Self {
        let mut breaths = Vec::new();
        let mut t = -rng.random_range(0.0..period);
        while t < duration + period {
            let depth = amplitude * rng.random_range(0.8..1.2);
            breaths.push((t, depth));
            t += period * rng.random_range(0.85..1.15);
        }
        Self { breaths }
    }

    /// Respiratory phase in [0, 1) (0 at end-expiration) and b₁ at time t.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let n = self.breaths.partition_point(|(start, _)| *start <= t);
        if n == 0 || n >= self.breaths.len() {
            return (0.0, 0.0);
        }
        let (start, depth) = self.breaths[n - 1];
        let next = self.breaths[n].0;
        let phase = (t - start) / (next - start);
        // Inspiration is quicker than expiration: the peak comes at 40 % of the breath.
        let shaped = if phase < 0.4 {
            phase / 0.4 * 0.5
        } else {
            0.5 + (phase - 0.4) / 0.6 * 0.5
        };
        (
            phase,
            depth * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * shaped).cos()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn field() -> BreathingField {
        let ends = vec![
            Point3::new(-60.0, 10.0, -60.0),
            Point3::new(55.0, 20.0, -70.0),
            Point3::new(-40.0, -30.0, -20.0),
            Point3::new(30.0, 40.0, -90.0),
        ];
        BreathingField::new(Point3::origin(), ends)
    }

    #[test]
    fn largest_near_the_carina_zero_at_the_fixed_ends() {
        let f = field();
        assert!((f.mode(&Point3::origin()).norm() - 1.0).abs() < 1e-12);
        for end in &f.fixed_points {
            assert!(f.mode(end).norm() < 1e-12);
        }
        assert!(f.mode(&Point3::new(0.0, 0.0, 80.0)).norm() < 0.5);
    }

    #[test]
    fn no_folds_at_the_amplitudes_used() {
        let f = field();
        let mut worst = f64::MAX;
        for i in -10..=10 {
            for j in -10..=10 {
                for k in -10..=10 {
                    let x = Point3::new(i as f64 * 9.0, j as f64 * 9.0, k as f64 * 9.0 - 30.0);
                    worst = worst.min(f.jacobian(&x, 10.0).determinant());
                }
            }
        }
        assert!(worst > 0.3, "smallest det ∇ = {worst}");
    }

    #[test]
    fn breaths_differ_and_b1_stays_in_range() {
        let c = BreathingCycle::irregular(&mut ChaCha8Rng::seed_from_u64(1), 30.0, 4.0, 6.0);
        let periods: Vec<f64> = c.breaths.windows(2).map(|w| w[1].0 - w[0].0).collect();
        assert!(periods.iter().any(|p| (p - periods[0]).abs() > 0.05));
        for n in 0..300 {
            let (phase, b1) = c.at(n as f64 * 0.1);
            assert!((0.0..1.0).contains(&phase));
            assert!((0.0..=7.3).contains(&b1));
        }
    }
}
