//! Second-order auto-regressive dynamics (the paper's Eq. 3), learned by maximum likelihood:
//!
//! x_t = A₁ x_{t−1} + A₂ x_{t−2} + D + B w_t,  w_t ~ N(0, I),  x̄ = (I − A₁ − A₂)⁻¹ D.
//!
//! Given the first two states of each sequence, the likelihood is Gaussian in the residuals, so its maximum is the
//! least-squares fit of x_t on z_t = (x_{t−1}, x_{t−2}, 1), and C = B Bᵀ the mean outer product of the residuals
//! (Blake & Isard, *Active Contours*, ch. 11; North, Blake, Isard & Rittscher, IEEE PAMI 22 (2000) 1016). The
//! constant term estimates the mean jointly with the coefficients. Training is modular: each sequence contributes
//! the sums of its outer products ([`Ar2Moments`]), which add across sequences (and across subjects or parts of
//! the airway) before the one solve, with no false step from the end of one sequence to the start of the next.

use nalgebra::{DMatrix, DVector};

/// Why dynamics cannot be learned or applied. Each names the sequence or the quantity at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    #[error(
        "sequence {sequence}, state {step}: {found} components, where the dynamics have {expected}"
    )]
    Dimension {
        sequence: usize,
        step: usize,
        expected: usize,
        found: usize,
    },
    #[error("sequence {sequence}, state {step}: a component is not a finite number")]
    NotFinite { sequence: usize, step: usize },
    #[error("the training sequences hold {steps} steps; AR(2) dynamics of {dimension} components need at least {needed}")]
    TooFewSteps {
        steps: usize,
        dimension: usize,
        needed: usize,
    },
    #[error("the training sequences do not determine the dynamics: {0}")]
    Degenerate(&'static str),
    #[error("the time step must be a positive number of seconds, not {0}")]
    TimeStep(f64),
    #[error("sequence {sequence} is sampled every {step_s} s and the first every {first_step_s} s: one set of dynamics needs one rate")]
    Rates {
        sequence: usize,
        step_s: f64,
        first_step_s: f64,
    },
}

impl DynamicsError {
    /// The same error, said of the sequence numbered `sequence` among the caller's.
    pub fn in_sequence(self, sequence: usize) -> Self {
        match self {
            Self::Dimension {
                step,
                expected,
                found,
                ..
            } => Self::Dimension {
                sequence,
                step,
                expected,
                found,
            },
            Self::NotFinite { step, .. } => Self::NotFinite { sequence, step },
            other => other,
        }
    }
}

/// The sums over every step of some sequences that the maximum-likelihood solve needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Ar2Moments {
    dimension: usize,
    /// Σ z zᵀ, z = (x_{t−1}, x_{t−2}, 1).
    regressors: DMatrix<f64>,
    /// Σ x_t zᵀ.
    cross: DMatrix<f64>,
    /// Σ x_t x_tᵀ.
    outcomes: DMatrix<f64>,
    steps: usize,
    sequences: usize,
}

impl Ar2Moments {
    pub fn new(dimension: usize) -> Self {
        let z = 2 * dimension + 1;
        Self {
            dimension,
            regressors: DMatrix::zeros(z, z),
            cross: DMatrix::zeros(dimension, z),
            outcomes: DMatrix::zeros(dimension, dimension),
            steps: 0,
            sequences: 0,
        }
    }

    pub fn dimension(&self) -> usize {
        self.dimension
    }

    /// The steps added so far (a sequence of n states gives n − 2).
    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn sequences(&self) -> usize {
        self.sequences
    }

    /// Adds one sequence of states, evenly spaced in time. A sequence of fewer than three states adds no step. The
    /// sequence is checked whole before anything is added.
    pub fn add_sequence(&mut self, states: &[DVector<f64>]) -> Result<(), DynamicsError> {
        check_sequence(self.dimension, self.sequences, states)?;
        let d = self.dimension;
        let mut z = DVector::zeros(2 * d + 1);
        z[2 * d] = 1.0;
        for t in 2..states.len() {
            z.rows_mut(0, d).copy_from(&states[t - 1]);
            z.rows_mut(d, d).copy_from(&states[t - 2]);
            self.regressors.ger(1.0, &z, &z, 1.0);
            self.cross.ger(1.0, &states[t], &z, 1.0);
            self.outcomes.ger(1.0, &states[t], &states[t], 1.0);
            self.steps += 1;
        }
        self.sequences += 1;
        Ok(())
    }

    /// Adds another set of moments (another subject's, another part of the airway's).
    pub fn merge(&mut self, other: &Ar2Moments) -> Result<(), DynamicsError> {
        if other.dimension != self.dimension {
            return Err(DynamicsError::Dimension {
                sequence: self.sequences,
                step: 0,
                expected: self.dimension,
                found: other.dimension,
            });
        }
        self.regressors += &other.regressors;
        self.cross += &other.cross;
        self.outcomes += &other.outcomes;
        self.steps += other.steps;
        self.sequences += other.sequences;
        Ok(())
    }

    /// The maximum-likelihood dynamics of the sequences added, their states `time_step_s` apart.
    pub fn solve(&self, time_step_s: f64) -> Result<Ar2Model, DynamicsError> {
        if time_step_s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
            || !time_step_s.is_finite()
        {
            return Err(DynamicsError::TimeStep(time_step_s));
        }
        let d = self.dimension;
        // 2d + 1 coefficients per component, and at least d more steps for the residuals' covariance.
        let needed = 3 * d + 2;
        if d == 0 || self.steps < needed {
            return Err(DynamicsError::TooFewSteps {
                steps: self.steps,
                dimension: d,
                needed: needed.max(2),
            });
        }
        let dependent = DynamicsError::Degenerate(
            "the past states are linearly dependent (a component that never moves, or two that move as one)",
        );
        let regressors = self
            .regressors
            .clone()
            .cholesky()
            .ok_or(dependent.clone())?;
        // Each regressor's share of its own sum of squares that the ones before it leave unexplained: rounding
        // leaves some 1e-16 of it where there is none.
        let l = regressors.l_dirty();
        if (0..2 * d + 1).any(|i| l[(i, i)].powi(2) <= 1e-12 * self.regressors[(i, i)]) {
            return Err(dependent);
        }
        // Θ = [A₁ A₂ D] solves Θ Σzzᵀ = Σxzᵀ.
        let theta = regressors.solve(&self.cross.transpose()).transpose();
        let residual = (&self.outcomes - &theta * self.cross.transpose()) / self.steps as f64;
        let covariance = (&residual + residual.transpose()) * 0.5;
        let exact = DynamicsError::Degenerate(
            "the residuals have no spread along some direction (a component follows its past exactly)",
        );
        let b = covariance.cholesky().ok_or(exact.clone())?.l();
        let n = self.steps as f64;
        if (0..d).any(|i| b[(i, i)].powi(2) <= 1e-14 * self.outcomes[(i, i)] / n) {
            return Err(exact);
        }
        let a1 = theta.columns(0, d).into_owned();
        let a2 = theta.columns(d, d).into_owned();
        let offset = theta.column(2 * d).into_owned();
        Ok(Ar2Model::new(time_step_s, a1, a2, offset, b))
    }
}

fn check_sequence(
    dimension: usize,
    sequence: usize,
    states: &[DVector<f64>],
) -> Result<(), DynamicsError> {
    for (step, x) in states.iter().enumerate() {
        if x.len() != dimension {
            return Err(DynamicsError::Dimension {
                sequence,
                step,
                expected: dimension,
                found: x.len(),
            });
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err(DynamicsError::NotFinite { sequence, step });
        }
    }
    Ok(())
}

/// AR(2) dynamics: x_t = A₁ x_{t−1} + A₂ x_{t−2} + D + B w_t, the states `time_step_s` apart.
#[derive(Debug, Clone, PartialEq)]
pub struct Ar2Model {
    pub time_step_s: f64,
    pub a1: DMatrix<f64>,
    pub a2: DMatrix<f64>,
    /// D.
    pub offset: DVector<f64>,
    /// x̄ = (I − A₁ − A₂)⁻¹ D, where the dynamics have one: none where a combination of the components drifts
    /// without returning (A₁ + A₂ has an eigenvalue 1).
    pub mean: Option<DVector<f64>>,
    /// Lower triangular, C = B Bᵀ.
    pub b: DMatrix<f64>,
}

/// How a component's own coefficients read as a damped oscillator: A₁ = 2 e^(−βτ) cos(2π f τ), A₂ = −e^(−2βτ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Oscillator {
    /// f, Hz; 0 where the component does not oscillate (real roots: it relaxes, or drifts).
    pub frequency_hz: f64,
    /// β, 1/s: the envelope decays as e^(−βt); 0 or below where the component drifts or grows.
    pub damping_per_s: f64,
}

impl Ar2Model {
    /// The dynamics with these coefficients; the mean follows from them.
    pub fn new(
        time_step_s: f64,
        a1: DMatrix<f64>,
        a2: DMatrix<f64>,
        offset: DVector<f64>,
        b: DMatrix<f64>,
    ) -> Self {
        let d = offset.len();
        let mean = (DMatrix::identity(d, d) - &a1 - &a2)
            .lu()
            .solve(&offset)
            .filter(|m| m.iter().all(|v| v.is_finite()));
        Self {
            time_step_s,
            a1,
            a2,
            offset,
            mean,
            b,
        }
    }

    /// Independent damped oscillators about `mean`, one per component, `(frequency Hz, damping 1/s)`.
    pub fn of_oscillators(
        time_step_s: f64,
        oscillators: &[Oscillator],
        mean: &DVector<f64>,
        b: DMatrix<f64>,
    ) -> Self {
        let tau = time_step_s;
        let a1 = DMatrix::from_diagonal(&DVector::from_iterator(
            oscillators.len(),
            oscillators.iter().map(|o| {
                2.0 * (-o.damping_per_s * tau).exp()
                    * (std::f64::consts::TAU * o.frequency_hz * tau).cos()
            }),
        ));
        let a2 = DMatrix::from_diagonal(&DVector::from_iterator(
            oscillators.len(),
            oscillators
                .iter()
                .map(|o| -(-2.0 * o.damping_per_s * tau).exp()),
        ));
        let offset = (DMatrix::identity(mean.len(), mean.len()) - &a1 - &a2) * mean;
        Self::new(time_step_s, a1, a2, offset, b)
    }

    pub fn dimension(&self) -> usize {
        self.offset.len()
    }

    /// C = B Bᵀ.
    pub fn covariance(&self) -> DMatrix<f64> {
        &self.b * self.b.transpose()
    }

    /// The expected next state after `previous` and the one before it, `before`.
    pub fn predict(&self, previous: &DVector<f64>, before: &DVector<f64>) -> DVector<f64> {
        &self.a1 * previous + &self.a2 * before + &self.offset
    }

    /// The next state with the noise `w` (standard normal, one per component).
    pub fn step(
        &self,
        previous: &DVector<f64>,
        before: &DVector<f64>,
        w: &DVector<f64>,
    ) -> DVector<f64> {
        self.predict(previous, before) + &self.b * w
    }

    /// Each component's own coefficients read as a damped oscillator (the coupling between components aside).
    pub fn oscillators(&self) -> Vec<Oscillator> {
        let tau = self.time_step_s;
        (0..self.dimension())
            .map(|i| {
                let (a1, a2) = (self.a1[(i, i)], self.a2[(i, i)]);
                // The roots of λ² − a₁λ − a₂: complex (an oscillation) when a₁² + 4a₂ < 0.
                let discriminant = a1 * a1 + 4.0 * a2;
                if discriminant < 0.0 {
                    let radius = (-a2).sqrt();
                    let angle = (a1 / (2.0 * radius)).clamp(-1.0, 1.0).acos();
                    Oscillator {
                        frequency_hz: angle / (std::f64::consts::TAU * tau),
                        damping_per_s: -radius.ln() / tau,
                    }
                } else {
                    let largest = ((a1.abs() + discriminant.sqrt()) / 2.0).max(1e-300);
                    Oscillator {
                        frequency_hz: 0.0,
                        damping_per_s: -largest.ln() / tau,
                    }
                }
            })
            .collect()
    }

    /// The log-likelihood of `sequences` under these dynamics, each given its first two states, and the steps it
    /// is over: the measure of how well dynamics learned elsewhere explain held-out motion.
    pub fn log_likelihood(
        &self,
        sequences: &[Vec<DVector<f64>>],
    ) -> Result<Likelihood, DynamicsError> {
        let d = self.dimension();
        let b = self.b.clone();
        let log_det: f64 = (0..d).map(|i| b[(i, i)].abs().ln()).sum();
        if !log_det.is_finite() {
            return Err(DynamicsError::Degenerate("B is singular"));
        }
        let constant = -log_det - 0.5 * d as f64 * (std::f64::consts::TAU).ln();
        let mut total = 0.0;
        let mut steps = 0;
        for (sequence, states) in sequences.iter().enumerate() {
            check_sequence(d, sequence, states)?;
            for t in 2..states.len() {
                let residual = &states[t] - self.predict(&states[t - 1], &states[t - 2]);
                let white = b
                    .solve_lower_triangular(&residual)
                    .ok_or(DynamicsError::Degenerate("B is singular"))?;
                total += constant - 0.5 * white.norm_squared();
                steps += 1;
            }
        }
        Ok(Likelihood { total, steps })
    }
}

/// A log-likelihood (nats) over some steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Likelihood {
    pub total: f64,
    pub steps: usize,
}

impl Likelihood {
    /// Per step, so that sequences of different lengths compare.
    pub fn per_step(&self) -> f64 {
        if self.steps == 0 {
            f64::NAN
        } else {
            self.total / self.steps as f64
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn simulate(model: &Ar2Model, steps: usize, seed: u64) -> Vec<DVector<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let d = model.dimension();
        let start = model.mean.clone().unwrap_or_else(|| DVector::zeros(d));
        let mut states = vec![start.clone(), start];
        // A burn-in, so that the sequences start from the stationary spread rather than at the mean.
        for _ in 0..steps + 500 {
            let w = DVector::from_fn(d, |_, _| StandardNormal.sample(&mut rng));
            let n = states.len();
            let next = model.step(&states[n - 1], &states[n - 2], &w);
            states.push(next);
        }
        states.split_off(502)
    }

    /// A 0.25 Hz oscillator damped at 0.5/s (a breath) and a 1 Hz one at 2/s, about (5, −3), with coupled noise, at
    /// 25 Hz.
    pub(crate) fn breathing_and_nodding() -> Ar2Model {
        Ar2Model::of_oscillators(
            0.04,
            &[
                Oscillator {
                    frequency_hz: 0.25,
                    damping_per_s: 0.5,
                },
                Oscillator {
                    frequency_hz: 1.0,
                    damping_per_s: 2.0,
                },
            ],
            &DVector::from_vec(vec![5.0, -3.0]),
            DMatrix::from_row_slice(2, 2, &[0.3, 0.0, 0.1, 0.2]),
        )
    }

    #[test]
    fn a_damped_oscillator_is_recovered_from_simulated_sequences() {
        let truth = breathing_and_nodding();
        // The reading of the coefficients gives back what they were built from.
        let read = truth.oscillators();
        assert!(
            (read[0].frequency_hz - 0.25).abs() < 1e-9
                && (read[0].damping_per_s - 0.5).abs() < 1e-9
        );
        assert!(
            (read[1].frequency_hz - 1.0).abs() < 1e-9 && (read[1].damping_per_s - 2.0).abs() < 1e-9
        );

        // Modular training: four sequences, each its own moments, summed before the solve.
        let sequences: Vec<_> = (0..4).map(|s| simulate(&truth, 5000, s)).collect();
        let mut moments = Ar2Moments::new(2);
        for s in &sequences[..2] {
            moments.add_sequence(s).unwrap();
        }
        let mut others = Ar2Moments::new(2);
        for s in &sequences[2..] {
            others.add_sequence(s).unwrap();
        }
        moments.merge(&others).unwrap();
        assert_eq!((moments.sequences(), moments.steps()), (4, 4 * 4998));
        let fit = moments.solve(0.04).unwrap();

        let relative = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).norm() / b.norm();
        assert!(relative(&fit.a1, &truth.a1) < 0.02, "A1 {}", fit.a1);
        assert!(relative(&fit.a2, &truth.a2) < 0.02, "A2 {}", fit.a2);
        assert!(relative(&fit.b, &truth.b) < 0.02, "B {}", fit.b);
        // The mean is known only as well as the slowest return to it allows: √(C/n) / (1 − a₁ − a₂).
        let (mean, true_mean) = (fit.mean.clone().unwrap(), truth.mean.clone().unwrap());
        let c = truth.covariance();
        for i in 0..2 {
            let pull = 1.0 - truth.a1[(i, i)] - truth.a2[(i, i)];
            let spread = (c[(i, i)] / moments.steps() as f64).sqrt() / pull;
            assert!(
                (mean[i] - true_mean[i]).abs() < 4.0 * spread,
                "mean {i}: {} against {} (spread {spread})",
                mean[i],
                true_mean[i]
            );
        }
        let read = fit.oscillators();
        for (found, wanted) in read.iter().zip(truth.oscillators()) {
            assert!(
                (found.frequency_hz / wanted.frequency_hz - 1.0).abs() < 0.05
                    && (found.damping_per_s / wanted.damping_per_s - 1.0).abs() < 0.25,
                "{found:?} against {wanted:?}"
            );
        }

        // A held-out sequence: the learned dynamics explain it as well as the true ones, a random walk far worse.
        let held_out = vec![simulate(&truth, 3000, 99)];
        let learned = fit.log_likelihood(&held_out).unwrap().per_step();
        let true_ = truth.log_likelihood(&held_out).unwrap().per_step();
        let walk = Ar2Model::new(
            0.04,
            DMatrix::identity(2, 2),
            DMatrix::zeros(2, 2),
            DVector::zeros(2),
            truth.b.clone(),
        )
        .log_likelihood(&held_out)
        .unwrap()
        .per_step();
        assert!((learned - true_).abs() < 0.01, "{learned} against {true_}");
        assert!(walk < true_ - 0.5, "a random walk: {walk} against {true_}");
        // A random walk has no mean to return to.
        assert!(Ar2Model::new(
            0.04,
            DMatrix::identity(2, 2),
            DMatrix::zeros(2, 2),
            DVector::zeros(2),
            truth.b.clone(),
        )
        .mean
        .is_none());
    }

    #[test]
    fn training_that_cannot_determine_the_dynamics_says_why() {
        let mut moments = Ar2Moments::new(2);
        assert!(matches!(
            moments.add_sequence(&[DVector::zeros(2), DVector::zeros(3)]),
            Err(DynamicsError::Dimension {
                step: 1,
                expected: 2,
                found: 3,
                ..
            })
        ));
        assert!(matches!(
            moments.add_sequence(&[DVector::from_vec(vec![0.0, f64::NAN])]),
            Err(DynamicsError::NotFinite { step: 0, .. })
        ));
        // Nothing of a refused sequence was added.
        assert_eq!(moments.steps(), 0);
        assert!(matches!(
            moments.solve(0.04),
            Err(DynamicsError::TooFewSteps { steps: 0, .. })
        ));
        // A component that never moves.
        let still: Vec<_> = (0..100)
            .map(|t| DVector::from_vec(vec![(t as f64 * 0.3).sin(), 1.0]))
            .collect();
        moments.add_sequence(&still).unwrap();
        assert!(matches!(
            moments.solve(0.04),
            Err(DynamicsError::Degenerate(_))
        ));
        assert!(matches!(
            moments.solve(0.0),
            Err(DynamicsError::TimeStep(_))
        ));
        assert!(matches!(
            moments.merge(&Ar2Moments::new(3)),
            Err(DynamicsError::Dimension { .. })
        ));
    }
}
