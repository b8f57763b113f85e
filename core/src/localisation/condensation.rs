//! Condensation (Isard & Blake, IJCV 29 (1998) 5), the paper's fusion of its two sensors: a set of particles, each
//! a state with the one before it (so that AR(2) dynamics can move it), resampled by weight, predicted through the
//! dynamics, and weighted by the observation density of the paper's Eq. 2, p(z | x) = Σ_m p_m(z^m | x), a Gaussian
//! per measurement whose spread says how far that sensor is to be trusted at that instant. The product of the
//! terms (independent sensors that must all agree) is the alternative the paper's sum is compared with: the sum
//! keeps a particle that one sensor explains alive when the other is wrong.

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::dynamics::Ar2Model;

/// One sensor's reading at an instant: the values it gives of some of the state's components, and its covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Which components of the state it measures, in the order of `value`.
    pub components: Vec<usize>,
    pub value: DVector<f64>,
    pub covariance: DMatrix<f64>,
}

/// How the measurements' densities are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fusion {
    /// The paper's Eq. 2: Σ_m p_m.
    Sum,
    /// Π_m p_m.
    Product,
}

impl Fusion {
    pub fn name(self) -> &'static str {
        match self {
            Fusion::Sum => "sum",
            Fusion::Product => "product",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        [Fusion::Sum, Fusion::Product]
            .into_iter()
            .find(|f| f.name() == text.trim())
    }
}

/// Why a measurement cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeasurementError {
    #[error("measurement {index}: {components} components named, {values} values and a {rows} × {columns} covariance")]
    Shape {
        index: usize,
        components: usize,
        values: usize,
        rows: usize,
        columns: usize,
    },
    #[error("measurement {index}: component {component} is not one of the state's {dimension}")]
    Component {
        index: usize,
        component: usize,
        dimension: usize,
    },
    #[error("measurement {index}: its covariance is not positive definite")]
    Covariance { index: usize },
}

/// The filter's estimate at an instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The particles' weighted mean.
    pub mean: DVector<f64>,
    /// Their weighted covariance: what the filter does not know.
    pub covariance: DMatrix<f64>,
    /// The effective number of particles (1 / Σ w²): near N where the measurements told little, small where few
    /// particles explain them.
    pub effective_particles: f64,
    /// No particle came within some ten standard deviations of the measurements: the weights were left even.
    pub lost: bool,
}

/// The particle set and its dynamics.
#[derive(Debug, Clone)]
pub struct Condensation {
    dynamics: Ar2Model,
    /// Each particle's state and the one before it.
    particles: Vec<(DVector<f64>, DVector<f64>)>,
    weights: Vec<f64>,
    rng: ChaCha8Rng,
}

impl Condensation {
    /// `count` particles about `start`, each component spread by the standard deviation `spread` (its previous
    /// state the same, so that it starts at rest); seeded, so that the same seed gives the same estimates.
    pub fn new(
        dynamics: Ar2Model,
        count: usize,
        start: &DVector<f64>,
        spread: &DVector<f64>,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let count = count.max(1);
        let particles = scatter(&mut rng, start, spread, count);
        Self {
            dynamics,
            particles,
            weights: vec![1.0 / count as f64; count],
            rng,
        }
    }

    /// Starts again about `start`, as [`new`](Self::new) does, keeping the dynamics, the number of particles and
    /// the random stream: for a filter that has lost what it follows and is given a reading to follow again.
    pub fn restart(&mut self, start: &DVector<f64>, spread: &DVector<f64>) {
        let count = self.particles.len().max(1);
        self.particles = scatter(&mut self.rng, start, spread, count);
        self.weights = vec![1.0 / count as f64; count];
    }

    /// Each particle's state and weight, as the last step left them.
    pub fn particles(&self) -> impl Iterator<Item = (&DVector<f64>, f64)> {
        self.particles
            .iter()
            .map(|(x, _)| x)
            .zip(self.weights.iter().copied())
    }

    pub fn len(&self) -> usize {
        self.particles.len()
    }

    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }

    /// One instant: resample by the last weights, predict through the dynamics, weight by `measurements` (none:
    /// the prediction alone, its spread growing), and say the estimate.
    pub fn step(
        &mut self,
        measurements: &[Measurement],
        fusion: Fusion,
    ) -> Result<Estimate, MeasurementError> {
        self.step_within(measurements, fusion, |_| 0.0)
    }

    /// [`step`](Self::step) with each particle's weight also multiplied by `exp(prior(x))`: what is known of
    /// where the state can be apart from the measurements (the airway's lumen). Whether the filter is lost is
    /// judged on the measurements alone.
    pub fn step_within(
        &mut self,
        measurements: &[Measurement],
        fusion: Fusion,
        prior: impl Fn(&DVector<f64>) -> f64,
    ) -> Result<Estimate, MeasurementError> {
        let d = self.dynamics.dimension();
        let prepared = measurements
            .iter()
            .enumerate()
            .map(|(k, m)| Prepared::new(k, m, d))
            .collect::<Result<Vec<_>, _>>()?;
        self.resample();
        let model = &self.dynamics;
        for (x, before) in &mut self.particles {
            let w = DVector::from_fn(d, |_, _| StandardNormal.sample(&mut self.rng));
            let next = model.step(x, before, &w);
            *before = std::mem::replace(x, next);
        }
        let measured: Vec<f64> = self
            .particles
            .iter()
            .map(|(x, _)| log_density(&prepared, x, fusion))
            .collect();
        // Lost: no particle within some ten standard deviations of what the measurements say (50 nats below the
        // density's peak). Weighting then would pick one stray particle; the weights are left even instead.
        let best = measured.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let explained = best >= peak_log_density(&prepared, fusion) - 50.0;
        let lost = !prepared.is_empty() && !explained;
        let n = self.particles.len();
        if lost {
            self.weights = vec![1.0 / n as f64; n];
        } else {
            let log_weights: Vec<f64> = self
                .particles
                .iter()
                .zip(measured)
                .map(|((x, _), l)| l + prior(x))
                .collect();
            self.correct(log_weights, |x| {
                log_density(&prepared, x, fusion) + prior(x)
            });
        }
        Ok(self.estimate(lost))
    }

    /// Weights the particles by `log_weight` (already evaluated as `first`), in stages where it is far sharper
    /// than their spread: a progressive correction (Oudjane & Musso 2000). Each stage takes the greatest power of
    /// the likelihood that leaves `MIN_EFFECTIVE_FRACTION` of the particles effective, then resamples and moves
    /// them by a regularising kernel (Musso, Oudjane & Le Gland 2001) so that the next stage has distinct particles
    /// to tell apart; the powers sum to one, so the whole measurement is used within the instant.
    fn correct(&mut self, first: Vec<f64>, log_weight: impl Fn(&DVector<f64>) -> f64) {
        let n = self.particles.len();
        let least = MIN_EFFECTIVE_FRACTION * n as f64;
        let mut logs = first;
        let mut remaining = 1.0;
        for stage in 0..MAX_CORRECTION_STAGES {
            let (power, weights) = if stage + 1 == MAX_CORRECTION_STAGES {
                (remaining, powered(&logs, remaining))
            } else {
                greatest_power(&logs, remaining, least)
            };
            self.weights = weights;
            remaining -= power;
            if remaining <= 1e-9 {
                return;
            }
            let kernel = self.kernel();
            self.resample();
            if let Some(kernel) = kernel {
                for (x, before) in &mut self.particles {
                    let z = DVector::from_fn(kernel.nrows(), |_, _| {
                        StandardNormal.sample(&mut self.rng)
                    });
                    let shift = &kernel * z;
                    // Both states moved alike: the particle keeps its velocity.
                    *x += &shift;
                    *before += &shift;
                }
            }
            logs = self.particles.iter().map(|(x, _)| log_weight(x)).collect();
        }
    }

    /// The regularising kernel's factor: the weighted covariance's Cholesky factor scaled by the bandwidth that is
    /// optimal for a Gaussian (Silverman's rule, (4 / (N (d + 2)))^(1 / (d + 4))); none where the particles have
    /// collapsed to a point in some direction.
    fn kernel(&self) -> Option<DMatrix<f64>> {
        let spread = self.estimate(false).covariance;
        let d = spread.nrows() as f64;
        let n = self.particles.len() as f64;
        let bandwidth = (4.0 / (n * (d + 2.0))).powf(1.0 / (d + 4.0));
        spread.cholesky().map(|c| c.l() * bandwidth)
    }

    fn estimate(&self, lost: bool) -> Estimate {
        let d = self.dynamics.dimension();
        let mut mean = DVector::zeros(d);
        for ((x, _), w) in self.particles.iter().zip(&self.weights) {
            mean += x * *w;
        }
        let mut covariance = DMatrix::zeros(d, d);
        for ((x, _), w) in self.particles.iter().zip(&self.weights) {
            let off = x - &mean;
            covariance.ger(*w, &off, &off, 1.0);
        }
        Estimate {
            mean,
            covariance,
            effective_particles: 1.0 / self.weights.iter().map(|w| w * w).sum::<f64>(),
            lost,
        }
    }

    /// Systematic resampling: one uniform offset, N evenly spaced pointers into the weights' running sum.
    fn resample(&mut self) {
        let n = self.particles.len();
        let chosen = systematic(&self.weights, self.rng.random::<f64>(), n);
        self.particles = chosen.iter().map(|&k| self.particles[k].clone()).collect();
        self.weights = vec![1.0 / n as f64; n];
    }
}

/// `count` particles about `start`, each at rest (its previous state the same).
fn scatter(
    rng: &mut ChaCha8Rng,
    start: &DVector<f64>,
    spread: &DVector<f64>,
    count: usize,
) -> Vec<(DVector<f64>, DVector<f64>)> {
    (0..count)
        .map(|_| {
            let x = start
                + DVector::from_fn(start.len(), |i, _| {
                    spread[i] * Distribution::<f64>::sample(&StandardNormal, rng)
                });
            (x.clone(), x)
        })
        .collect()
}

/// Where the measurements are far sharper than the particles' spread (the first fields after an EM dropout,
/// the cloud grown by seconds of prediction; the first after a distortion burst, the cloud millimetres off), all
/// their weight would fall on a particle or two, the estimate would be that particle and the cloud its copies for
/// fields after. No stage of the correction leaves fewer than this fraction effective.
const MIN_EFFECTIVE_FRACTION: f64 = 0.01;

/// At most this many stages of the correction; the last takes whatever power is left. Each stage narrows the cloud
/// by a factor of some ten in each direction the measurement pins, so a few reach from seconds of prediction to a
/// tenth of a millimetre.
const MAX_CORRECTION_STAGES: usize = 8;

/// Normalised weights from log-weights raised to `power`.
fn powered(log_weights: &[f64], power: f64) -> Vec<f64> {
    let top = log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = log_weights
        .iter()
        .map(|l| {
            if !top.is_finite() {
                1.0
            } else if l.is_finite() {
                (power * (l - top)).exp()
            } else {
                // A particle no measurement can explain: nothing, even at a power of 0.
                0.0
            }
        })
        .collect();
    let total: f64 = w.iter().sum();
    w.into_iter().map(|x| x / total).collect()
}

/// The greatest power up to `most` of the likelihood whose weights leave at least `least` particles effective,
/// and those weights.
fn greatest_power(log_weights: &[f64], most: f64, least: f64) -> (f64, Vec<f64>) {
    let effective = |w: &[f64]| 1.0 / w.iter().map(|x| x * x).sum::<f64>();
    let full = powered(log_weights, most);
    if effective(&full) >= least {
        return (most, full);
    }
    // The effective count falls as the power grows: bisect.
    let (mut low, mut high) = (0.0, most);
    for _ in 0..30 {
        let mid = 0.5 * (low + high);
        if effective(&powered(log_weights, mid)) >= least {
            low = mid;
        } else {
            high = mid;
        }
    }
    (low, powered(log_weights, low))
}

/// The indices systematic resampling takes from `weights` (summing to 1) with offset `u` in [0, 1).
fn systematic(weights: &[f64], u: f64, count: usize) -> Vec<usize> {
    let mut chosen = Vec::with_capacity(count);
    let mut running = weights.first().copied().unwrap_or(0.0);
    let mut k = 0;
    for i in 0..count {
        let pointer = (i as f64 + u) / count as f64;
        while pointer > running && k + 1 < weights.len() {
            k += 1;
            running += weights[k];
        }
        chosen.push(k);
    }
    chosen
}

/// A measurement ready to be evaluated: its covariance's Cholesky factor and the normalising constant.
struct Prepared<'a> {
    measurement: &'a Measurement,
    factor: DMatrix<f64>,
    log_constant: f64,
}

impl<'a> Prepared<'a> {
    fn new(index: usize, m: &'a Measurement, dimension: usize) -> Result<Self, MeasurementError> {
        let k = m.components.len();
        if m.value.len() != k || m.covariance.shape() != (k, k) {
            return Err(MeasurementError::Shape {
                index,
                components: k,
                values: m.value.len(),
                rows: m.covariance.nrows(),
                columns: m.covariance.ncols(),
            });
        }
        if let Some(&component) = m.components.iter().find(|&&c| c >= dimension) {
            return Err(MeasurementError::Component {
                index,
                component,
                dimension,
            });
        }
        let factor = m
            .covariance
            .clone()
            .cholesky()
            .ok_or(MeasurementError::Covariance { index })?
            .l();
        let log_det: f64 = (0..k).map(|i| factor[(i, i)].ln()).sum();
        Ok(Self {
            measurement: m,
            factor,
            log_constant: -log_det - 0.5 * k as f64 * std::f64::consts::TAU.ln(),
        })
    }

    fn log_density(&self, x: &DVector<f64>) -> f64 {
        let m = self.measurement;
        let residual = DVector::from_iterator(
            m.components.len(),
            m.components
                .iter()
                .zip(m.value.iter())
                .map(|(&c, v)| v - x[c]),
        );
        match self.factor.solve_lower_triangular(&residual) {
            Some(white) => self.log_constant - 0.5 * white.norm_squared(),
            None => f64::NEG_INFINITY,
        }
    }
}

/// ln Σ e^l, without overflow; −∞ for nothing, or for nothing but −∞.
fn log_sum_exp(logs: &[f64]) -> f64 {
    let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !top.is_finite() {
        return top;
    }
    top + logs.iter().map(|l| (l - top).exp()).sum::<f64>().ln()
}

/// The highest the combined density can be: every measurement met exactly.
fn peak_log_density(prepared: &[Prepared<'_>], fusion: Fusion) -> f64 {
    let constants = prepared.iter().map(|p| p.log_constant);
    match fusion {
        Fusion::Product => constants.sum(),
        Fusion::Sum => log_sum_exp(&constants.collect::<Vec<_>>()),
    }
}

/// The log of the combined density of the measurements at `x` (0 for none: every particle alike).
fn log_density(prepared: &[Prepared<'_>], x: &DVector<f64>, fusion: Fusion) -> f64 {
    if prepared.is_empty() {
        return 0.0;
    }
    let logs = prepared.iter().map(|p| p.log_density(x));
    match fusion {
        Fusion::Product => logs.sum(),
        Fusion::Sum => log_sum_exp(&logs.collect::<Vec<_>>()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::Oscillator;

    #[test]
    fn systematic_resampling_takes_each_particle_in_proportion_to_its_weight() {
        let chosen = systematic(&[0.5, 0.25, 0.0, 0.25], 0.37, 1000);
        let count = |k| chosen.iter().filter(|&&c| c == k).count();
        assert_eq!((count(0), count(1), count(2), count(3)), (500, 250, 0, 250));
        // Never more than one away from N·w, whatever the offset.
        for u in [0.0, 0.5, 0.999] {
            let chosen = systematic(&[0.1, 0.6, 0.3], u, 7);
            for (k, w) in [0.1, 0.6, 0.3].iter().enumerate() {
                let n = chosen.iter().filter(|&&c| c == k).count() as f64;
                assert!((n - 7.0 * w).abs() < 1.0, "{u}: {chosen:?}");
            }
        }
    }

    /// A slow 1-D oscillation and its noisy measurements.
    fn swaying(seed: u64, steps: usize) -> (Ar2Model, Vec<f64>) {
        let model = Ar2Model::of_oscillators(
            0.02,
            &[Oscillator {
                frequency_hz: 0.25,
                damping_per_s: 0.3,
            }],
            &DVector::from_element(1, 10.0),
            DMatrix::from_element(1, 1, 0.05),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = vec![10.0, 10.0];
        for _ in 0..steps + 200 {
            let n = x.len();
            let w = DVector::from_element(1, StandardNormal.sample(&mut rng));
            let next = model.step(
                &DVector::from_element(1, x[n - 1]),
                &DVector::from_element(1, x[n - 2]),
                &w,
            );
            x.push(next[0]);
        }
        (model, x.split_off(202))
    }

    fn reading(value: f64, sigma: f64) -> Measurement {
        Measurement {
            components: vec![0],
            value: DVector::from_element(1, value),
            covariance: DMatrix::from_element(1, 1, sigma * sigma),
        }
    }

    #[test]
    fn fusing_two_noisy_sensors_tracks_better_than_either_and_survives_one_going_wrong() {
        let (model, truth) = swaying(3, 1500);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut noise = |s: f64| s * Distribution::<f64>::sample(&StandardNormal, &mut rng);
        // Sensor a: 1 mm noise; sensor b: 1.5 mm, and from step 600 to 700 off by 15 mm (a distortion burst)
        // while still claiming its usual spread.
        let readings: Vec<(f64, f64)> = truth
            .iter()
            .enumerate()
            .map(|(t, x)| {
                let burst = if (600..700).contains(&t) { 15.0 } else { 0.0 };
                (x + noise(1.0), x + burst + noise(1.5))
            })
            .collect();
        let run = |fusion: Fusion, seed: u64| {
            let mut filter = Condensation::new(
                model.clone(),
                500,
                &DVector::from_element(1, truth[0]),
                &DVector::from_element(1, 1.0),
                seed,
            );
            readings
                .iter()
                .map(|&(a, b)| {
                    filter
                        .step(&[reading(a, 1.0), reading(b, 1.5)], fusion)
                        .unwrap()
                })
                .collect::<Vec<_>>()
        };
        let rms = |errors: &mut dyn Iterator<Item = f64>| {
            let (sum, n) = errors.fold((0.0, 0), |(s, n), e| (s + e * e, n + 1));
            (sum / n as f64).sqrt()
        };
        let calm = |t: &usize| !(600..720).contains(t);
        let sum = run(Fusion::Sum, 5);
        let product = run(Fusion::Product, 5);
        let steady_sum = rms(&mut (0..truth.len())
            .filter(calm)
            .map(|t| sum[t].mean[0] - truth[t]));
        let steady_product = rms(&mut (0..truth.len())
            .filter(calm)
            .map(|t| product[t].mean[0] - truth[t]));
        let sensor_a = rms(&mut (0..truth.len())
            .filter(calm)
            .map(|t| readings[t].0 - truth[t]));
        // With the dynamics, both fusions beat the better sensor alone (1 mm), and the best static fusion of the
        // two (0.83 mm). While both sensors are right the product, which multiplies their evidence, is the tighter.
        assert!(
            steady_sum < 0.75 * sensor_a,
            "sum {steady_sum}, sensor {sensor_a}"
        );
        assert!(
            steady_product < 0.65 * sensor_a,
            "product {steady_product}, sensor {sensor_a}"
        );
        assert!(
            steady_product < steady_sum,
            "{steady_product} against {steady_sum}"
        );
        // In the burst the product is pulled half way to the wrong sensor; the sum follows the one that agrees
        // with the dynamics.
        let burst = |e: &[Estimate]| rms(&mut (620..700).map(|t| e[t].mean[0] - truth[t]));
        assert!(burst(&sum) < 2.0, "sum in the burst {}", burst(&sum));
        assert!(
            burst(&product) > 2.0 * burst(&sum),
            "product {}",
            burst(&product)
        );
        // Same seed, same estimates.
        assert_eq!(run(Fusion::Sum, 5)[..50], sum[..50]);
    }

    #[test]
    fn a_reading_far_sharper_than_the_cloud_does_not_leave_it_one_particle() {
        let (model, _) = swaying(4, 10);
        let mut filter = Condensation::new(
            model,
            2000,
            &DVector::from_element(1, 0.0),
            &DVector::from_element(1, 5.0),
            3,
        );
        // Weighted at once, about 2000 × 0.001 / (5 √(2π)) ≈ 0.16 particles would be effective: the estimate would
        // be the one particle nearest the reading, some 2.5 mm from it on average.
        let sharp = filter.step(&[reading(1.0, 0.001)], Fusion::Sum).unwrap();
        assert!(!sharp.lost);
        assert!(
            sharp.effective_particles >= 0.01 * 2000.0 - 1e-6,
            "{}",
            sharp.effective_particles
        );
        // In stages, the whole reading is used within the instant: the cloud is where it says, as narrow as it.
        assert!((sharp.mean[0] - 1.0).abs() < 0.005, "{}", sharp.mean[0]);
        let spread = sharp.covariance[(0, 0)].sqrt();
        assert!(spread < 0.005, "{spread}");
        let mut last = sharp;
        for _ in 0..5 {
            last = filter.step(&[reading(1.0, 0.001)], Fusion::Sum).unwrap();
        }
        assert!((last.mean[0] - 1.0).abs() < 0.002, "{}", last.mean[0]);
    }

    #[test]
    fn without_measurements_the_spread_grows_and_bad_measurements_are_refused() {
        let (model, truth) = swaying(4, 200);
        let mut filter = Condensation::new(
            model,
            300,
            &DVector::from_element(1, truth[0]),
            &DVector::from_element(1, 0.5),
            1,
        );
        for &x in &truth[..100] {
            filter.step(&[reading(x, 0.5)], Fusion::Sum).unwrap();
        }
        let tracked = filter
            .step(&[reading(truth[100], 0.5)], Fusion::Sum)
            .unwrap();
        let mut blind = tracked.clone();
        for _ in 0..25 {
            blind = filter.step(&[], Fusion::Sum).unwrap();
        }
        assert!(
            blind.covariance[(0, 0)] > 2.0 * tracked.covariance[(0, 0)],
            "{} against {}",
            blind.covariance[(0, 0)],
            tracked.covariance[(0, 0)]
        );
        // A reading no particle can explain leaves the weights even and says so.
        let lost = filter.step(&[reading(1e6, 1e-3)], Fusion::Sum).unwrap();
        assert!(lost.lost && (lost.effective_particles - 300.0).abs() < 1e-6);
        let mut wrong = reading(1.0, 1.0);
        wrong.components = vec![3];
        assert!(matches!(
            filter.step(&[wrong], Fusion::Sum),
            Err(MeasurementError::Component { component: 3, .. })
        ));
        let mut wrong = reading(1.0, 1.0);
        wrong.covariance[(0, 0)] = -1.0;
        assert!(matches!(
            filter.step(&[wrong], Fusion::Sum),
            Err(MeasurementError::Covariance { index: 0 })
        ));
    }
}
