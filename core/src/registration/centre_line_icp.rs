//! EM ↔ CT registration without fiducials: the path the tracked tip swept through the airway, fitted to the
//! airway's centre lines by ICP (as CustusX's "bronchoscopy registration" does): each tracked sample is paired
//! with the centre-line point nearest it, counting a direction term (the tip runs along the bronchus, so its
//! axis should lie along the centre line's), the worst pairs are trimmed away (the tip is rarely on the centre
//! line, and it leaves it at bifurcations), and the rigid transform of the rest is solved (Umeyama) until the
//! pairs stop changing.
//!
//! ICP is local: it needs a start within some ten millimetres and degrees (a previous registration, or the
//! field generator's known placement beside the table).

use nalgebra::{Isometry3, Point3, Vector3};

use super::paired_points::{register, PairedPointsError};

/// The airway's centre lines as points with their direction.
#[derive(Debug, Clone, PartialEq)]
pub struct CentreLines {
    pub points: Vec<Point3<f64>>,
    /// Unit, along the branch.
    pub directions: Vec<Vector3<f64>>,
    /// How far along its branch each point stands for (half the way to its neighbours), mm.
    pub reach: Vec<f64>,
}

impl CentreLines {
    /// The centre-line control points of a shape model (its mean shape: the airway over the breath), each
    /// branch's in order of their place along it.
    pub fn of_shape_model(model: &crate::model_files::ShapeModelFile) -> Self {
        Self::of_shape_model_at(model, &[])
    }

    /// The same for the shape at coefficients `b` (the airway at an instant of the breath).
    pub fn of_shape_model_at(model: &crate::model_files::ShapeModelFile, b: &[f64]) -> Self {
        let mut shape = model.mean.clone();
        for (coefficient, mode) in b.iter().zip(&model.modes) {
            for (x, m) in shape.iter_mut().zip(mode) {
                *x += coefficient * m;
            }
        }
        let mean: Vec<Point3<f64>> = shape
            .chunks_exact(3)
            .map(|c| Point3::new(c[0], c[1], c[2]))
            .collect();
        let mut by_branch: std::collections::BTreeMap<usize, Vec<(f64, Point3<f64>)>> =
            Default::default();
        for (label, point) in model.labels.iter().zip(&mean) {
            if label.ring.is_none() {
                by_branch
                    .entry(label.branch)
                    .or_default()
                    .push((label.fraction, *point));
            }
        }
        let mut lines = Self {
            points: Vec::new(),
            directions: Vec::new(),
            reach: Vec::new(),
        };
        for (_, mut samples) in by_branch {
            samples.sort_by(|a, b| a.0.total_cmp(&b.0));
            for k in 0..samples.len() {
                let (a, b) = (
                    samples[k.saturating_sub(1)].1,
                    samples[(k + 1).min(samples.len() - 1)].1,
                );
                let Some(direction) = (b - a).try_normalize(1e-9) else {
                    continue;
                };
                lines.points.push(samples[k].1);
                lines.directions.push(direction);
                lines.reach.push(
                    (b - a).norm()
                        / if k == 0 || k + 1 == samples.len() {
                            2.0
                        } else {
                            4.0
                        },
                );
            }
        }
        lines
    }
}

/// The settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// The share of pairs kept at each step (the closest).
    pub keep: f64,
    /// mm² of distance a right angle between the tip's axis and the centre line costs.
    pub direction_weight_mm2: f64,
    pub max_iterations: usize,
    /// Stop when the transform moves less than this, mm (at the path's points).
    pub tolerance_mm: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            keep: 1.0,
            direction_weight_mm2: 4.0,
            max_iterations: 200,
            tolerance_mm: 0.01,
        }
    }
}

/// The fit and its residual.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpRegistration {
    pub fg_to_ct: Isometry3<f64>,
    /// RMS distance of the kept pairs at the end, mm.
    pub residual_rms_mm: f64,
    pub iterations: usize,
    pub pairs: usize,
}

/// Fits the tracked `path` (positions and unit axes in the field generator's frame) to `lines`, from `start`
/// and from starts a few millimetres and degrees about it (ICP settles in the nearest minimum of its pairing,
/// and a path of a few straight bronchi has several close together): the fit that leaves the least residual.
pub fn register_path(
    path: &[(Point3<f64>, Vector3<f64>)],
    lines: &CentreLines,
    start: &Isometry3<f64>,
    options: &IcpOptions,
) -> Result<IcpRegistration, PairedPointsError> {
    let which = vec![0; path.len()];
    best_of_starts(path, std::slice::from_ref(lines), &which, start, options)
}

/// A tracked sample of the tip: its time (s, the tracker's clock), position and unit axis in the field
/// generator's frame.
pub type TipSample = (f64, Point3<f64>, Vector3<f64>);

/// [`register_path`] with the airway breathing: each sample is paired with the centre lines of the shape at its
/// instant's b₁ (Eq. 4, from the 6-DoF `reference` sensor's positions, tracker clock and field generator's frame),
/// not with the mean shape's, which the tip runs through only twice a breath. b₁ depends on where the
/// registration puts the reference sensor, so the fit and b₁ are found in turn (a few rounds).
pub fn register_breathing_path(
    path: &[TipSample],
    reference: &[(f64, Point3<f64>)],
    model: &crate::model_files::ShapeModelFile,
    start: &Isometry3<f64>,
    options: &IcpOptions,
) -> Result<IcpRegistration, PairedPointsError> {
    use crate::shape_model::respiratory_phase::PhaseFromSensor;
    let points: Vec<(Point3<f64>, Vector3<f64>)> = path.iter().map(|s| (s.1, s.2)).collect();
    let mean = CentreLines::of_shape_model(model);
    let mut fit = register_path(&points, &mean, start, options)?;
    let asm = model.active_shape_model();
    let spread = model
        .deformation
        .b_sd
        .first()
        .copied()
        .unwrap_or(1.0)
        .max(1e-9);
    // b₁ in steps of a tenth of its spread: a dozen sets of centre lines, not one a sample.
    let quantum = spread / 10.0;
    for _ in 0..3 {
        let in_ct: Vec<(f64, Option<Point3<f64>>)> = reference
            .iter()
            .map(|(t, p)| (*t, Some(fit.fg_to_ct * p)))
            .collect();
        let recording: Vec<Point3<f64>> = in_ct.iter().filter_map(|s| s.1).collect();
        let Some(phase) = recording
            .first()
            .and_then(|typical| PhaseFromSensor::new(&asm, typical, &[], &recording))
        else {
            return Ok(fit);
        };
        let series: Vec<(f64, f64)> = phase
            .series(&in_ct, 0.4)
            .into_iter()
            .filter_map(|(t, b)| b.map(|b| (t, b)))
            .collect();
        let steps: Vec<i64> = path
            .iter()
            .map(|s| {
                let after = series
                    .partition_point(|x| x.0 < s.0)
                    .min(series.len().saturating_sub(1));
                let b1 = series.get(after).map_or(0.0, |x| x.1);
                (b1 / quantum).round() as i64
            })
            .collect();
        let mut distinct = steps.clone();
        distinct.sort_unstable();
        distinct.dedup();
        let lines: Vec<CentreLines> = distinct
            .iter()
            .map(|k| CentreLines::of_shape_model_at(model, &[*k as f64 * quantum]))
            .collect();
        let which: Vec<usize> = steps
            .iter()
            .map(|k| distinct.binary_search(k).unwrap_or(0))
            .collect();
        let next = best_of_starts(&points, &lines, &which, &fit.fg_to_ct, options)?;
        let moved = points
            .iter()
            .map(|(p, _)| (next.fg_to_ct * p - fit.fg_to_ct * p).norm())
            .fold(0.0, f64::max);
        fit = next;
        if moved < options.tolerance_mm {
            break;
        }
    }
    Ok(fit)
}

/// Why a recording's tracked path cannot be fitted to the centre lines.
#[derive(Debug, thiserror::Error)]
pub enum PathRegistrationError {
    #[error("the EM log has no tool {tool:?} (tools: {tools})")]
    NoTool { tool: String, tools: String },
    #[error("the tip tool {tool:?} has {samples} valid samples with a reported error under {max_error_mm} mm: a path needs at least {least}")]
    TooFewSamples {
        tool: String,
        samples: usize,
        max_error_mm: f64,
        least: usize,
    },
    #[error(transparent)]
    Fit(#[from] PairedPointsError),
}

/// The most samples of a recording the fit pairs (every n-th, evenly): a minute at the Aurora's 40 Hz is 2 400,
/// and a few hundred along the same bronchi say as much.
const PATH_SAMPLES: usize = 400;

/// A recording's EM ↔ CT registration without fiducials: the `tip` tool's valid samples whose reported error is
/// under `max_error_mm` (a distorted reading is off the airway), fitted to `model`'s centre lines from `start`,
/// each to the airway at its instant's b₁ where the log has the 6-DoF `reference` tool, else to the mean shape.
pub fn register_tracked_path(
    log: &crate::em::TrackingLog,
    tip: &str,
    reference: Option<&str>,
    model: &crate::model_files::ShapeModelFile,
    start: &Isometry3<f64>,
    max_error_mm: f64,
    options: &IcpOptions,
) -> Result<IcpRegistration, PathRegistrationError> {
    const LEAST: usize = 20;
    let tool = |name: &str| {
        log.find_tool(name)
            .ok_or_else(|| PathRegistrationError::NoTool {
                tool: name.to_owned(),
                tools: log.tool_names(),
            })
    };
    let samples: Vec<TipSample> = tool(tip)?
        .samples
        .iter()
        .filter(|s| s.is_valid() && s.error.is_none_or(|e| e < max_error_mm))
        .map(|s| (s.time, Point3::from(s.position), s.axis()))
        .collect();
    if samples.len() < LEAST {
        return Err(PathRegistrationError::TooFewSamples {
            tool: tip.to_owned(),
            samples: samples.len(),
            max_error_mm,
            least: LEAST,
        });
    }
    let step = samples.len().div_ceil(PATH_SAMPLES).max(1);
    let path: Vec<TipSample> = samples.into_iter().step_by(step).collect();
    match reference {
        Some(name) => {
            let breath: Vec<(f64, Point3<f64>)> = tool(name)?
                .samples
                .iter()
                .filter(|s| s.is_valid())
                .map(|s| (s.time, Point3::from(s.position)))
                .collect();
            Ok(register_breathing_path(
                &path, &breath, model, start, options,
            )?)
        }
        None => {
            let plain: Vec<(Point3<f64>, Vector3<f64>)> = path.iter().map(|s| (s.1, s.2)).collect();
            Ok(register_path(
                &plain,
                &CentreLines::of_shape_model(model),
                start,
                options,
            )?)
        }
    }
}

/// [`fit_from`] from `start` and from starts 6 mm and 6° about it along each axis: the least residual.
fn best_of_starts(
    path: &[(Point3<f64>, Vector3<f64>)],
    lines: &[CentreLines],
    which: &[usize],
    start: &Isometry3<f64>,
    options: &IcpOptions,
) -> Result<IcpRegistration, PairedPointsError> {
    let centre = path
        .iter()
        .map(|(p, _)| (start * p).coords)
        .sum::<Vector3<f64>>()
        / path.len().max(1) as f64;
    let about_centre = |turn: Vector3<f64>, shift: Vector3<f64>| {
        let rotation = nalgebra::UnitQuaternion::from_scaled_axis(turn.map(f64::to_radians));
        let pivot = nalgebra::Translation3::from(centre);
        nalgebra::Translation3::from(shift) * pivot * rotation * pivot.inverse() * start
    };
    let mut starts = vec![*start];
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut v = Vector3::zeros();
            v[axis] = sign * 6.0;
            starts.push(about_centre(v, Vector3::zeros()));
            starts.push(about_centre(Vector3::zeros(), v));
        }
    }
    let mut best: Option<IcpRegistration> = None;
    for s in &starts {
        let fit = fit_from(path, lines, which, s, options)?;
        if best
            .as_ref()
            .is_none_or(|b| fit.residual_rms_mm < b.residual_rms_mm)
        {
            best = Some(fit);
        }
    }
    best.ok_or(PairedPointsError::TooFew(0))
}

/// ICP from `start`, sample `k` of `path` paired with the centre lines `lines[which[k]]`.
fn fit_from(
    path: &[(Point3<f64>, Vector3<f64>)],
    lines: &[CentreLines],
    which: &[usize],
    start: &Isometry3<f64>,
    options: &IcpOptions,
) -> Result<IcpRegistration, PairedPointsError> {
    let fewest = lines.iter().map(|l| l.points.len()).min().unwrap_or(0);
    if fewest < 3 || which.len() != path.len() || which.iter().any(|w| *w >= lines.len()) {
        return Err(PairedPointsError::TooFew(fewest));
    }
    let mut transform = *start;
    let mut residual = f64::INFINITY;
    let mut iterations = 0;
    let mut kept = 0;
    for _ in 0..options.max_iterations {
        iterations += 1;
        // Pair each sample with its nearest centre-line point, the direction term counted.
        let mut pairs: Vec<(f64, Point3<f64>, Point3<f64>)> = path
            .iter()
            .zip(which)
            .filter_map(|((p, axis), w)| {
                let lines = &lines[*w];
                let (q, a) = (transform * p, transform.rotation * axis);
                lines
                    .points
                    .iter()
                    .zip(&lines.directions)
                    .zip(&lines.reach)
                    .map(|((c, d), reach)| {
                        let along = a.dot(d).abs().min(1.0);
                        let cost = (q - c).norm_squared()
                            + options.direction_weight_mm2 * (1.0 - along * along);
                        (cost, *c, *d, *reach)
                    })
                    .min_by(|x, y| x.0.total_cmp(&y.0))
                    // Paired with the foot of the perpendicular on the line there, not with the sample: the
                    // path is free to slide along a bronchus, which plain point-to-point ICP crawls along.
                    .map(|(cost, c, d, reach)| {
                        (cost, *p, c + d * (q - c).dot(&d).clamp(-reach, reach))
                    })
            })
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        kept = ((pairs.len() as f64 * options.keep).round() as usize)
            .max(3)
            .min(pairs.len());
        let (from, to): (Vec<Point3<f64>>, Vec<Point3<f64>>) =
            pairs[..kept].iter().map(|(_, p, c)| (*p, *c)).unzip();
        let fit = register(&from, &to)?;
        let moved = from
            .iter()
            .map(|p| (fit.from_to * p - transform * p).norm())
            .fold(0.0, f64::max);
        transform = fit.from_to;
        residual = fit.fre_rms_mm;
        if moved < options.tolerance_mm {
            break;
        }
    }
    Ok(IcpRegistration {
        fg_to_ct: transform,
        residual_rms_mm: residual,
        iterations,
        pairs: kept,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A Y of centre lines: a trachea down z, two bronchi off at ±35°, sampled every mm.
    fn lines() -> CentreLines {
        let mut lines = CentreLines {
            points: vec![],
            directions: vec![],
            reach: vec![],
        };
        let mut add = |from: Point3<f64>, d: Vector3<f64>, length: usize| {
            let d = d.normalize();
            for k in 0..length {
                lines.points.push(from + d * k as f64);
                lines.directions.push(d);
                lines.reach.push(0.5);
            }
        };
        add(Point3::new(0.0, 0.0, 100.0), -Vector3::z(), 100);
        let (s, c) = 35f64.to_radians().sin_cos();
        add(Point3::origin(), Vector3::new(s, 0.0, -c), 50);
        add(Point3::origin(), Vector3::new(-s, 0.3, -c), 50);
        lines
    }

    #[test]
    fn a_path_down_the_tree_is_brought_back_onto_its_centre_lines() {
        let truth = Isometry3::from_parts(
            Translation3::new(-10.0, 180.0, -90.0),
            UnitQuaternion::from_euler_angles(1.5, 0.1, -0.2),
        );
        let lines = lines();
        // The tip runs down the trachea and into the right bronchus, wandering 1.5 mm about the centre line.
        let mut state = 7u64;
        let mut noise = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1.0
        };
        let ct_to_fg = truth.inverse();
        let mut path = Vec::new();
        for k in (0..150).step_by(2) {
            let (c, d) = (lines.points[k], lines.directions[k]);
            // Off the line by up to 1.5 mm across it, at random.
            let across = Vector3::new(noise(), noise(), noise());
            let off = (across - d * across.dot(&d)) * 3.0;
            let p = c + off;
            path.push((ct_to_fg * p, ct_to_fg.rotation * d));
        }
        let start = Isometry3::from_parts(
            Translation3::new(6.0, -5.0, 4.0),
            UnitQuaternion::from_euler_angles(0.08, -0.06, 0.1),
        ) * truth;
        let fit = register_path(&path, &lines, &start, &IcpOptions::default()).unwrap();
        // The airway the tip went through.
        let targets: Vec<Point3<f64>> = lines.points[..150].iter().step_by(10).copied().collect();
        let tre = super::super::paired_points::target_error_rms(&fit.fg_to_ct, &truth, &targets);
        let before = super::super::paired_points::target_error_rms(&start, &truth, &targets);
        assert!(
            tre < 2.0 && tre < before / 4.0,
            "TRE {tre:.2} mm from {before:.2} mm {fit:?}"
        );
        assert!(fit.residual_rms_mm < 2.5, "{fit:?}");
    }
}
