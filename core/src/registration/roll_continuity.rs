//! The roll from one field to the next: a bronchoscope is turned by hand, some tens of degrees a second at most,
//! so a field's roll is near the last one's. A seen-down-the-lumen bronchus looks nearly the same turned half
//! round (two bronchi side by side), and on a faint sweep that mirror peak can edge ahead of the true one. A
//! forward filter on the circle of the sweep's samples (a discrete Bayes filter: the belief carried to the
//! field's instant and spread by how far the hand can turn in the time between, times the field's own
//! likelihood from its sweep) picks the peak both agree on. A clear image still overrides a wrong belief: the
//! turn between fields allows, with a small probability, any roll at all.

use super::roll::{wrap_degrees, RollSweep};

/// How the belief moves between fields and how much one sweep says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollContinuity {
    /// The spread of the hand's turn per second, degrees.
    pub turn_rate_deg_s: f64,
    /// The spread it has however close the fields (the sweep's own step), degrees.
    pub floor_deg: f64,
    /// The chance, per field, of a turn to anywhere (lets a clear image correct a wrong belief).
    pub anywhere: f64,
    /// Similarity differences are worth this many nats per unit (a sweep's scores to its log-likelihood).
    pub score_nats: f64,
    /// A belief after a field that holds less than this much of its probability within a sample of its most
    /// probable roll ([`RollBelief::decisiveness`]) is split. With the fields before far back or thrown (after
    /// the distortion burst), a faint sweep of a bronchus that looks alike half a turn round leaves two peaks
    /// of nearly even weight, and taking the higher is a coin's toss of 180°: the camera carried from the last
    /// field that told the roll settles which.
    pub min_decisiveness: f64,
    /// How far the camera carried from the last field that told its roll is trusted to have drifted when it
    /// settles a split belief, degrees (a standard deviation).
    pub carried_sd_deg: f64,
    /// A told roll's standard deviation where its sweep stands `clear_contrast` above its median, degrees; it
    /// grows as the square of the contrast's fall below that (over the demo phantoms' test stretches, rolls told
    /// at contrast 0.05 and above are good to 1.4° RMS, at 0.03–0.05 to 6°, below 0.03 to 18°).
    pub reading_sd_deg: f64,
    pub clear_contrast: f64,
    /// The standard deviation of a turn read from the video between two fields whose textures agree perfectly,
    /// degrees; a turn read at correlation c is taken at this over c².
    pub turn_sd_deg: f64,
    /// A told roll fainter than `clear_contrast` further than this many standard deviations of its innovation
    /// from the camera carried to it is not taken: the field is carried.
    pub gate_sd: f64,
}

impl Default for RollContinuity {
    fn default() -> Self {
        Self {
            turn_rate_deg_s: 90.0,
            floor_deg: 6.0,
            anywhere: 0.02,
            score_nats: 50.0,
            min_decisiveness: 0.6,
            carried_sd_deg: 45.0,
            reading_sd_deg: 1.5,
            clear_contrast: 0.05,
            turn_sd_deg: 0.15,
            gate_sd: 3.0,
        }
    }
}

impl RollContinuity {
    /// The variance of a roll told by a sweep of `contrast`, degrees².
    pub fn reading_variance(&self, contrast: f64) -> f64 {
        let faint = (self.clear_contrast / contrast.max(1e-6)).max(1.0);
        (self.reading_sd_deg * faint * faint).powi(2)
    }

    /// A roll of `told_deg` told by a sweep of `contrast`, weighed with the roll `carried` to the field (degrees,
    /// and its variance) by their spreads: the roll and its variance after the field, or `None` where a faint
    /// roll lies too far from the carried one to be taken ([`RollContinuity::gate_sd`]). A clear roll is
    /// always taken, so that a carried roll gone wrong is put right by the next field that tells it plainly.
    pub fn weigh_told(
        &self,
        carried: Option<(f64, f64)>,
        told_deg: f64,
        contrast: f64,
    ) -> Option<(f64, f64)> {
        let variance = self.reading_variance(contrast);
        let Some((before, carried_variance)) = carried else {
            return Some((wrap_degrees(told_deg), variance));
        };
        let innovation = wrap_degrees(told_deg - before);
        let spread = (carried_variance + variance).sqrt();
        if contrast < self.clear_contrast && innovation.abs() > self.gate_sd * spread {
            return None;
        }
        let gain = carried_variance / (carried_variance + variance);
        Some((
            wrap_degrees(before + gain * innovation),
            (1.0 - gain) * carried_variance,
        ))
    }
}

/// The belief over the sweep's rolls (of the sensor about its coil) at the last field.
#[derive(Debug, Clone, PartialEq)]
pub struct RollBelief {
    pub probability: Vec<f64>,
    step: f64,
}

impl RollBelief {
    /// Certain of `degrees`, on a circle of `samples` rolls.
    pub fn at(degrees: f64, samples: usize) -> Self {
        let sweep = RollSweep {
            scores: vec![0.0; samples.max(1)],
        };
        let mut probability = vec![0.0; samples.max(1)];
        probability[sweep.nearest(degrees)] = 1.0;
        Self {
            probability,
            step: sweep.step(),
        }
    }

    /// Nothing known: every roll alike.
    pub fn uniform(samples: usize) -> Self {
        let n = samples.max(1);
        Self {
            probability: vec![1.0 / n as f64; n],
            step: 360.0 / n as f64,
        }
    }

    /// The belief `dt` seconds later, the sensor's roll reference having turned by `offset_deg` meanwhile.
    pub fn predict(&self, offset_deg: f64, dt: f64, model: &RollContinuity) -> Self {
        let n = self.probability.len();
        let spread = model
            .floor_deg
            .hypot(model.turn_rate_deg_s * dt.abs())
            .max(1e-6);
        let mut out = vec![model.anywhere / n as f64; n];
        for (k, slot) in out.iter_mut().enumerate() {
            let mut sum = 0.0;
            for (j, p) in self.probability.iter().enumerate() {
                if *p == 0.0 {
                    continue;
                }
                let turn = wrap_degrees(self.step * (k as f64 - j as f64) - offset_deg);
                sum += p * (-0.5 * (turn / spread).powi(2)).exp();
            }
            *slot += (1.0 - model.anywhere) * sum;
        }
        let mut belief = Self {
            probability: out,
            step: self.step,
        };
        belief.normalise();
        belief
    }

    /// The belief with a field's sweep counted in (the same circle of samples).
    pub fn update(&self, sweep: &RollSweep, model: &RollContinuity) -> Self {
        if sweep.scores.len() != self.probability.len() {
            return self.clone();
        }
        let top = sweep
            .scores
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let mut belief = Self {
            probability: self
                .probability
                .iter()
                .zip(&sweep.scores)
                .map(|(p, s)| p * (model.score_nats * (s - top)).exp())
                .collect(),
            step: self.step,
        };
        belief.normalise();
        belief
    }

    /// The most probable sample.
    pub fn most_probable(&self) -> usize {
        (0..self.probability.len())
            .max_by(|&a, &b| self.probability[a].total_cmp(&self.probability[b]))
            .unwrap_or(0)
    }

    /// The most probable sample once weighed by a roll of `degrees` known to `sd_deg`.
    pub fn most_probable_near(&self, degrees: f64, sd_deg: f64) -> usize {
        let circle = RollSweep {
            scores: vec![0.0; self.probability.len()],
        };
        let weighed = |k: usize| {
            let off = wrap_degrees(circle.angle(k) - degrees) / sd_deg.max(1e-6);
            self.probability[k] * (-0.5 * off * off).exp()
        };
        (0..self.probability.len())
            .max_by(|&a, &b| weighed(a).total_cmp(&weighed(b)))
            .unwrap_or(0)
    }

    /// The probability within one sample either side of the most probable roll: near 1 where the belief has
    /// one peak, at most a half where it is split between a roll and its mirror, 3/n where nothing is known.
    pub fn decisiveness(&self) -> f64 {
        let n = self.probability.len();
        if n <= 3 {
            return 1.0;
        }
        let k = self.most_probable();
        [n - 1, 0, 1]
            .iter()
            .map(|d| self.probability[(k + d) % n])
            .sum::<f64>()
            .min(1.0)
    }

    fn normalise(&mut self) {
        let total: f64 = self.probability.iter().sum();
        if total > 0.0 && total.is_finite() {
            for p in &mut self.probability {
                *p /= total;
            }
        } else {
            let n = self.probability.len() as f64;
            self.probability.iter_mut().for_each(|p| *p = 1.0 / n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sweep of 30 samples with peaks at `true_deg` and its mirror, the mirror `edge` higher.
    fn two_peaks(true_deg: f64, edge: f64) -> RollSweep {
        let mut sweep = RollSweep {
            scores: vec![0.0; 30],
        };
        let k = sweep.nearest(true_deg);
        let m = sweep.nearest(true_deg + 180.0);
        sweep.scores[k] = 0.04;
        sweep.scores[m] = 0.04 + edge;
        sweep
    }

    #[test]
    fn a_told_roll_is_weighed_with_the_carried_one_by_their_spreads() {
        let model = RollContinuity::default();
        // Nothing carried: the told roll as it is, at its own spread.
        let (roll, variance) = model.weigh_told(None, 190.0, 0.2).unwrap();
        assert!((roll - -170.0).abs() < 1e-9);
        assert!((variance - model.reading_sd_deg.powi(2)).abs() < 1e-9);
        // A clear roll and a carried one as sure: halfway, across the wrap at ±180°, and surer than either.
        let sure = model.reading_variance(0.2);
        let (roll, variance) = model.weigh_told(Some((176.0, sure)), -176.0, 0.2).unwrap();
        assert!((roll - 180.0).abs() < 1e-9, "{roll}");
        assert!((variance - sure / 2.0).abs() < 1e-9);
        // A faint roll barely moves a sure carried one, and one far off is not taken.
        assert!(model.reading_variance(0.025) > 15.0 * sure);
        let (roll, _) = model.weigh_told(Some((0.0, sure)), 8.0, 0.025).unwrap();
        assert!(roll > 0.0 && roll < 0.5, "{roll}");
        assert_eq!(model.weigh_told(Some((0.0, sure)), 30.0, 0.025), None);
        // A clear roll is taken however far off: the carried roll was wrong.
        let (roll, _) = model.weigh_told(Some((0.0, sure)), 60.0, 0.2).unwrap();
        assert!((roll - 30.0).abs() < 1e-9, "{roll}");
    }

    #[test]
    fn a_faint_mirror_peak_does_not_take_the_roll_from_the_one_before() {
        let model = RollContinuity::default();
        let belief = RollBelief::at(24.0, 30);
        let sweep = two_peaks(36.0, 0.005);
        assert_eq!(sweep.best(), sweep.nearest(216.0));
        let after = belief.predict(0.0, 0.2, &model).update(&sweep, &model);
        assert_eq!(after.most_probable(), sweep.nearest(36.0));
        // The sensor's reference turned by 180° meanwhile: the same camera is now at the other peak.
        let after = belief.predict(180.0, 0.2, &model).update(&sweep, &model);
        assert_eq!(after.most_probable(), sweep.nearest(216.0));
    }

    #[test]
    fn a_split_belief_is_settled_by_the_carried_roll() {
        let model = RollContinuity::default();
        // The fields before 1.6 s back: the belief carried to this one knows next to nothing, and nothing
        // where they were thrown.
        let far = RollBelief::at(30.0, 30).predict(0.0, 1.6, &model);
        assert!(far.decisiveness() < 0.2, "{}", far.decisiveness());
        let far = RollBelief::uniform(30);
        // A faint sweep whose mirror peak edges ahead of the true one at 36°.
        let sweep = two_peaks(36.0, 0.004);
        let after = far.update(&sweep, &model);
        assert_eq!(after.most_probable(), sweep.nearest(216.0));
        assert!(
            after.decisiveness() < model.min_decisiveness,
            "{}",
            after.decisiveness()
        );
        // A camera carried from the last told field, drifted 40° since, takes the true peak, not the mirror.
        let near = after.most_probable_near(36.0 - 40.0, model.carried_sd_deg);
        assert_eq!(near, sweep.nearest(36.0));
        // Carried the other way, it takes the mirror: the carried roll decides only between the peaks.
        let near = after.most_probable_near(216.0 + 30.0, model.carried_sd_deg);
        assert_eq!(near, sweep.nearest(216.0));
        // The field just before (0.2 s) leaves one peak: decisive, whatever the carried roll says.
        let close = RollBelief::at(30.0, 30)
            .predict(0.0, 0.2, &model)
            .update(&sweep, &model);
        assert!(close.decisiveness() >= model.min_decisiveness);
        assert_eq!(close.most_probable(), sweep.nearest(36.0));
        assert!((RollBelief::uniform(30).decisiveness() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_clear_image_corrects_a_wrong_belief() {
        let model = RollContinuity::default();
        let belief = RollBelief::at(-120.0, 30);
        let mut sweep = RollSweep {
            scores: vec![0.0; 30],
        };
        let k = sweep.nearest(60.0);
        sweep.scores[k] = 0.3;
        let after = belief.predict(0.0, 0.2, &model).update(&sweep, &model);
        assert_eq!(after.most_probable(), k);
        // With nothing seen, the belief stays where it was and spreads.
        let flat = RollSweep {
            scores: vec![0.0; 30],
        };
        let kept = belief.predict(0.0, 1.0, &model).update(&flat, &model);
        assert_eq!(kept.most_probable(), sweep.nearest(-120.0));
        assert!(kept.probability[sweep.nearest(-120.0)] < 0.5);
    }
}
