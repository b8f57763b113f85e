//! The camera's dynamics learned from trajectories: each a series of timed camera poses (a phantom's ground truth,
//! or any tracked sequence), its 5 DoF taken as a state (the position, and the view direction in a chart about the
//! trajectory's mean direction), cut where a sample is missing, and trained as summed moments.

use nalgebra::{DVector, Isometry3, Unit, Vector3};

use super::{Ar2Moments, DirectionChart, DynamicsError};
use crate::model_files::{DynamicsFile, HeldOut, TrainingSummary};

/// The names of the camera state's components, in order.
pub const CAMERA_STATE: [&str; 5] = ["x_mm", "y_mm", "z_mm", "view_across_rad", "view_up_rad"];

/// One trajectory: where it came from, and its camera poses (camera → CT, the camera looking along its z) with
/// their times in seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub source: String,
    pub poses: Vec<(f64, Isometry3<f64>)>,
}

/// A camera's view direction (its z axis).
fn view(pose: &Isometry3<f64>) -> Unit<Vector3<f64>> {
    Unit::new_normalize(pose.rotation * Vector3::z())
}

/// A camera pose as a state: its position and its view direction in `chart`.
pub fn camera_state(pose: &Isometry3<f64>, chart: &DirectionChart) -> DVector<f64> {
    let p = pose.translation.vector;
    let c = chart.coordinates(&view(pose));
    DVector::from_vec(vec![p.x, p.y, p.z, c.x, c.y])
}

impl Trajectory {
    /// The chart about the trajectory's mean view direction (`None` for no poses, or directions that cancel).
    pub fn chart(&self) -> Option<DirectionChart> {
        let sum = self
            .poses
            .iter()
            .fold(Vector3::zeros(), |s, (_, p)| s + view(p).into_inner());
        Unit::try_new(sum, 1e-9).map(|r| DirectionChart::new(&r))
    }

    /// The median time between successive poses, s.
    pub fn time_step(&self) -> Option<f64> {
        let mut steps: Vec<f64> = self
            .poses
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .filter(|d| *d > 0.0)
            .collect();
        steps.sort_by(f64::total_cmp);
        steps.get(steps.len() / 2).copied()
    }

    /// The states in runs of evenly spaced poses `time_step_s` apart: a gap of more than one and a half steps (a
    /// missing sample) ends a run.
    pub fn runs(&self, time_step_s: f64) -> Vec<Vec<DVector<f64>>> {
        let Some(chart) = self.chart() else {
            return Vec::new();
        };
        let mut runs: Vec<Vec<DVector<f64>>> = Vec::new();
        let mut last: Option<f64> = None;
        for (t, pose) in &self.poses {
            let gap = last.map(|l| t - l);
            if !gap.is_some_and(|g| g > 0.5 * time_step_s && g <= 1.5 * time_step_s) {
                runs.push(Vec::new());
            }
            if let Some(run) = runs.last_mut() {
                run.push(camera_state(pose, &chart));
            }
            last = Some(*t);
        }
        runs.retain(|r| r.len() >= 3);
        runs
    }
}

/// Trains the camera's AR(2) dynamics on `training` and, where there are any, measures them on `held_out`. Every
/// trajectory must be sampled at the same rate (within 1 %).
pub fn train_camera_dynamics(
    training: &[Trajectory],
    held_out: &[Trajectory],
) -> Result<DynamicsFile, DynamicsError> {
    let steps: Vec<(usize, f64)> = training
        .iter()
        .chain(held_out)
        .enumerate()
        .filter_map(|(k, t)| t.time_step().map(|s| (k, s)))
        .collect();
    let Some(&(_, time_step)) = steps.first() else {
        return Err(DynamicsError::TooFewSteps {
            steps: 0,
            dimension: CAMERA_STATE.len(),
            needed: 3 * CAMERA_STATE.len() + 2,
        });
    };
    if let Some(&(k, other)) = steps
        .iter()
        .find(|(_, s)| (s / time_step - 1.0).abs() > 0.01)
    {
        return Err(DynamicsError::Rates {
            sequence: k,
            step_s: other,
            first_step_s: time_step,
        });
    }
    let mut moments = Ar2Moments::new(CAMERA_STATE.len());
    for (k, trajectory) in training.iter().enumerate() {
        for run in trajectory.runs(time_step) {
            moments.add_sequence(&run).map_err(|e| e.in_sequence(k))?;
        }
    }
    let model = moments.solve(time_step)?;
    let held = if held_out.is_empty() {
        None
    } else {
        let runs: Vec<Vec<DVector<f64>>> =
            held_out.iter().flat_map(|t| t.runs(time_step)).collect();
        let likelihood = model.log_likelihood(&runs)?;
        Some(HeldOut {
            sources: held_out.iter().map(|t| t.source.clone()).collect(),
            steps: likelihood.steps,
            log_likelihood_per_step: likelihood.per_step(),
        })
    };
    Ok(DynamicsFile::of_model(
        &model,
        CAMERA_STATE.iter().map(|s| s.to_string()).collect(),
        TrainingSummary {
            sources: training.iter().map(|t| t.source.clone()).collect(),
            steps: moments.steps(),
        },
        held,
    ))
}

#[cfg(test)]
mod tests {
    use super::super::Ar2Model;
    use super::*;
    use nalgebra::{DMatrix, Translation3, UnitQuaternion};

    /// A camera swaying about a point and nodding, sampled every 20 ms with some samples missing.
    fn swaying(seconds: f64, missing: &[usize]) -> Trajectory {
        let poses = (0..(seconds / 0.02) as usize)
            .filter(|k| !missing.contains(k))
            .map(|k| {
                let t = k as f64 * 0.02;
                let sway = (std::f64::consts::TAU * 0.25 * t).sin();
                let nod = (std::f64::consts::TAU * 0.7 * t).sin() * 0.1;
                (
                    t,
                    Isometry3::from_parts(
                        Translation3::new(10.0 + 2.0 * sway, -5.0, 30.0 + sway),
                        UnitQuaternion::from_euler_angles(nod, 0.3, 0.0),
                    ),
                )
            })
            .collect();
        Trajectory {
            source: "swaying".into(),
            poses,
        }
    }

    #[test]
    fn trajectories_are_cut_at_missing_samples_and_their_states_charted() {
        let trajectory = swaying(2.0, &[30, 31, 70]);
        assert!((trajectory.time_step().unwrap() - 0.02).abs() < 1e-12);
        let runs = trajectory.runs(0.02);
        // 0–29, 32–69, 71–99.
        assert_eq!(runs.iter().map(Vec::len).collect::<Vec<_>>(), [30, 38, 29]);
        let chart = trajectory.chart().unwrap();
        let (_, first) = trajectory.poses[0];
        let state = &runs[0][0];
        assert!((state[0] - first.translation.x).abs() < 1e-12);
        let direction = chart.direction(&nalgebra::Vector2::new(state[3], state[4]));
        assert!(direction.angle(&(first.rotation * Vector3::z())) < 1e-9);
    }

    /// A camera moving by known dynamics: each position component and the view direction's two chart coordinates
    /// damped oscillators, at 50 Hz.
    fn moving_by(truth: &Ar2Model, chart: &DirectionChart, seconds: f64, seed: u64) -> Trajectory {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mean = truth.mean.clone().unwrap();
        let mut states = vec![mean.clone(), mean];
        let steps = (seconds / truth.time_step_s) as usize;
        for _ in 0..steps + 500 {
            let w = DVector::from_fn(5, |_, _| StandardNormal.sample(&mut rng));
            let n = states.len();
            let next = truth.step(&states[n - 1], &states[n - 2], &w);
            states.push(next);
        }
        let poses = states[502..]
            .iter()
            .enumerate()
            .map(|(k, x)| {
                let view = chart.direction(&nalgebra::Vector2::new(x[3], x[4]));
                let turn = UnitQuaternion::rotation_between(&Vector3::z(), &view).unwrap();
                (
                    k as f64 * truth.time_step_s,
                    Isometry3::from_parts(Translation3::new(x[0], x[1], x[2]), turn),
                )
            })
            .collect();
        Trajectory {
            source: format!("seed {seed}"),
            poses,
        }
    }

    #[test]
    fn camera_dynamics_are_trained_from_poses_and_measured_on_held_out_motion() {
        use super::super::Oscillator;
        let oscillator = |frequency_hz, damping_per_s| Oscillator {
            frequency_hz,
            damping_per_s,
        };
        let truth = Ar2Model::of_oscillators(
            0.02,
            &[
                oscillator(0.25, 0.5),
                oscillator(0.25, 0.8),
                oscillator(0.4, 1.0),
                oscillator(1.0, 3.0),
                oscillator(1.0, 3.0),
            ],
            &DVector::from_vec(vec![10.0, -5.0, 30.0, 0.0, 0.0]),
            DMatrix::from_diagonal(&DVector::from_vec(vec![0.05, 0.05, 0.03, 0.002, 0.002])),
        );
        let chart = DirectionChart::new(&Unit::new_normalize(Vector3::new(0.2, 0.9, -0.4)));
        let trajectory = |seed| moving_by(&truth, &chart, 60.0, seed);
        let file = train_camera_dynamics(
            &[trajectory(1), trajectory(2), trajectory(3)],
            &[trajectory(4)],
        )
        .unwrap();
        assert_eq!(file.components, CAMERA_STATE.map(String::from));
        assert!((file.time_step_s - 0.02).abs() < 1e-12);
        assert_eq!(file.training.steps, 3 * 2998);
        let fit = file.model("dynamics.json").unwrap();
        // Each trajectory's chart is about its own mean direction, so the direction's coordinates are measured
        // from a slightly different reference than they were made in: the dynamics, the same in both coordinates,
        // do not see it. (The coupling terms are learned too, but a component that returns slowly pins them down
        // slowly: the held-out likelihood below judges them.)
        for i in 0..5 {
            for (found, wanted, what) in [
                (fit.a1[(i, i)], truth.a1[(i, i)], "A1"),
                (fit.a2[(i, i)], truth.a2[(i, i)], "A2"),
                (fit.b[(i, i)], truth.b[(i, i)], "B"),
            ] {
                assert!(
                    (found / wanted - 1.0).abs() < 0.02,
                    "{what} {i}: {found} against {wanted}"
                );
            }
        }
        for (found, wanted) in file.oscillators.iter().zip(truth.oscillators()) {
            assert!(
                (found.frequency_hz / wanted.frequency_hz - 1.0).abs() < 0.1,
                "{found:?} against {wanted:?}"
            );
        }
        let held = file.held_out.as_ref().unwrap();
        assert_eq!(held.steps, 2998);
        let true_likelihood = truth
            .log_likelihood(&trajectory(4).runs(0.02))
            .unwrap()
            .per_step();
        assert!(
            (held.log_likelihood_per_step - true_likelihood).abs() < 0.05,
            "{} against {true_likelihood}",
            held.log_likelihood_per_step
        );

        // Sequences sampled at different rates cannot share dynamics.
        let mut slow = trajectory(5);
        slow.poses = slow.poses.into_iter().step_by(2).collect();
        assert!(matches!(
            train_camera_dynamics(&[trajectory(1), slow], &[]),
            Err(DynamicsError::Rates { sequence: 1, .. })
        ));
        assert!(matches!(
            train_camera_dynamics(&[], &[]),
            Err(DynamicsError::TooFewSteps { .. })
        ));
    }
}
