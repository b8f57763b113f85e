//! The EM-only baseline: what a user without images would do with the tip's readings. Each component of the
//! camera's state (position, view direction in a chart) is smoothed on its own by a constant-velocity Kalman
//! filter run forward and a Rauch–Tung–Striebel pass run back, so that every field's estimate uses the readings
//! before and after it. Missing and flagged readings are gaps the model bridges, its spread growing across them.

use nalgebra::{Matrix2, Vector2};

/// How one component moves: its acceleration's white-noise density (units² / s³).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantVelocity {
    pub acceleration_density: f64,
}

impl ConstantVelocity {
    fn transition(dt: f64) -> Matrix2<f64> {
        Matrix2::new(1.0, dt, 0.0, 1.0)
    }

    fn noise(&self, dt: f64) -> Matrix2<f64> {
        Matrix2::new(dt.powi(3) / 3.0, dt.powi(2) / 2.0, dt.powi(2) / 2.0, dt)
            * self.acceleration_density
    }

    /// The smoothed value and its standard deviation at each of `times` (increasing), from `readings` (a value and
    /// its standard deviation, or none) at the same instants. Before the first reading there is nothing to smooth
    /// from: the first reading's value is held, with its spread.
    pub fn smooth(&self, times: &[f64], readings: &[Option<(f64, f64)>]) -> Vec<(f64, f64)> {
        let n = times.len().min(readings.len());
        let Some(first) = readings[..n].iter().flatten().next().copied() else {
            return vec![(f64::NAN, f64::INFINITY); n];
        };
        // Forward: the predicted and the filtered state of every instant.
        let mut predicted: Vec<(Vector2<f64>, Matrix2<f64>)> = Vec::with_capacity(n);
        let mut filtered: Vec<(Vector2<f64>, Matrix2<f64>)> = Vec::with_capacity(n);
        let mut x = Vector2::new(first.0, 0.0);
        // A loose start: the first reading's spread, and a rate of some units a second.
        let mut p = Matrix2::new(first.1.powi(2), 0.0, 0.0, 100.0);
        for k in 0..n {
            if k > 0 {
                let dt = times[k] - times[k - 1];
                let f = Self::transition(dt);
                x = f * x;
                p = f * p * f.transpose() + self.noise(dt);
            }
            predicted.push((x, p));
            if let Some((value, sd)) = readings[k] {
                let s = p[(0, 0)] + sd * sd;
                let gain = Vector2::new(p[(0, 0)], p[(1, 0)]) / s;
                x += gain * (value - x[0]);
                p = (Matrix2::identity() - gain * Vector2::new(1.0, 0.0).transpose()) * p;
                p = (p + p.transpose()) / 2.0;
            }
            filtered.push((x, p));
        }
        // Back: each filtered state corrected by what the instants after it saw.
        let mut smoothed = filtered.clone();
        for k in (0..n.saturating_sub(1)).rev() {
            let dt = times[k + 1] - times[k];
            let f = Self::transition(dt);
            let (xf, pf) = filtered[k];
            let (xp, pp) = predicted[k + 1];
            let Some(inverse) = pp.try_inverse() else {
                continue;
            };
            let c = pf * f.transpose() * inverse;
            let (xs, ps) = smoothed[k + 1];
            smoothed[k] = (xf + c * (xs - xp), pf + c * (ps - pp) * c.transpose());
        }
        smoothed
            .into_iter()
            .map(|(x, p)| (x[0], p[(0, 0)].max(0.0).sqrt()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn a_breathing_motion_is_smoothed_below_its_readings_and_bridged_across_a_gap() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let noise = Normal::new(0.0, 0.6).unwrap();
        let times: Vec<f64> = (0..1000).map(|k| k as f64 * 0.02).collect();
        let truth: Vec<f64> = times
            .iter()
            .map(|t| 3.0 * t + 4.0 * (std::f64::consts::TAU * 0.25 * t).sin())
            .collect();
        let gap = 400..430;
        let readings: Vec<Option<(f64, f64)>> = truth
            .iter()
            .enumerate()
            .map(|(k, x)| (!gap.contains(&k)).then(|| (x + noise.sample(&mut rng), 0.6)))
            .collect();
        let smoothed = ConstantVelocity {
            acceleration_density: 20.0,
        }
        .smooth(&times, &readings);
        let error = |range: std::ops::Range<usize>| {
            let n = range.len() as f64;
            (range
                .map(|k| (smoothed[k].0 - truth[k]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        };
        let steady = error(20..380);
        assert!(steady < 0.3, "{steady:.3}");
        // Across the gap the motion is bridged, less well, and the smoother says so.
        let bridged = error(400..430);
        assert!(bridged < 1.5, "{bridged:.3}");
        assert!(
            smoothed[415].1 > 2.0 * smoothed[200].1,
            "{} against {}",
            smoothed[415].1,
            smoothed[200].1
        );
    }
}
