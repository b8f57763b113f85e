//! The 6-DoF refinement of pq-space registration (the paper's Fig. 2 e): from a start pose (the EM sensor's, its
//! roll recovered), a local search of the pose that makes the render most like the video, on an image pyramid
//! (coarse first, then the working image).
//!
//! The similarity of a render has no gradient worth the name (a pixel's ray jumps from one triangle to the next),
//! so the search is argmin's Nelder–Mead simplex over a shift and a turn in the camera's own frame, scaled so
//! that one unit is a millimetre or a degree. The shift is bounded: a pose that wanders out of its search box is
//! refused, as a registration that found a wall elsewhere would be wrong.

use argmin::core::{CostFunction, Error as ArgminError, Executor};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::cell::Cell;

use super::roll::SearchLevel;
use super::similarity::Similarity;
use crate::render::{LensLight, RenderScene};

/// The settings of the pose search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSearch {
    /// The simplex's first step along each axis: millimetres of shift, degrees of turn.
    pub initial_step: f64,
    /// Iterations per pyramid level.
    pub iterations_per_level: u64,
    /// The farthest the pose may move from its start, mm; beyond it the cost is made prohibitive.
    pub max_shift_mm: f64,
    /// The farthest it may turn, degrees.
    pub max_turn_deg: f64,
    pub reach_mm: f64,
    /// The start pose as a prior (the EM sensor's reading): a shift of `prior_shift_mm` or a tilt of the view
    /// axis of `prior_tilt_deg` costs `prior_weight` of similarity, growing with the square, so that the image
    /// moves the pose only as far as it has evidence to. The roll about the view axis is free. 0: no prior.
    pub prior_weight: f64,
    pub prior_shift_mm: f64,
    pub prior_tilt_deg: f64,
}

impl Default for PoseSearch {
    fn default() -> Self {
        Self {
            initial_step: 1.5,
            iterations_per_level: 60,
            max_shift_mm: 8.0,
            max_turn_deg: 20.0,
            reach_mm: 200.0,
            prior_weight: 0.0,
            prior_shift_mm: 1.0,
            prior_tilt_deg: 0.5,
        }
    }
}

/// The pose found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    pub pose: Isometry3<f64>,
    pub similarity: f64,
    pub renders: usize,
}

/// The start pose moved by `x` = (shift in mm, turn in degrees), both in the camera's own frame.
pub fn moved(start: &Isometry3<f64>, x: &[f64]) -> Isometry3<f64> {
    let shift = Vector3::new(x[0], x[1], x[2]);
    let turn = Vector3::new(x[3], x[4], x[5]) * std::f64::consts::PI / 180.0;
    start
        * Isometry3::from_parts(
            Translation3::from(shift),
            UnitQuaternion::from_scaled_axis(turn),
        )
}

struct Problem<'a> {
    scene: &'a RenderScene,
    start: Isometry3<f64>,
    level: &'a SearchLevel<'a>,
    measure: &'a dyn Similarity,
    search: &'a PoseSearch,
    renders: &'a Cell<usize>,
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        let shift = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        let turn = (x[3] * x[3] + x[4] * x[4] + x[5] * x[5]).sqrt();
        if shift > self.search.max_shift_mm || turn > self.search.max_turn_deg {
            return Ok(10.0);
        }
        self.renders.set(self.renders.get() + 1);
        let render = self.scene.render(
            &self.level.camera,
            &moved(&self.start, x),
            &LensLight::default(),
            self.search.reach_mm,
        );
        let s = self.search;
        let prior = if s.prior_weight > 0.0 {
            let tilt = (x[3] * x[3] + x[4] * x[4]).sqrt();
            s.prior_weight
                * ((shift / s.prior_shift_mm.max(1e-9)).powi(2)
                    + (tilt / s.prior_tilt_deg.max(1e-9)).powi(2))
        } else {
            0.0
        };
        Ok(prior - self.measure.score(&self.level.observed, &render))
    }
}

/// Refines `start` level by level through `levels` (coarse first).
pub fn refine_pose(
    scene: &RenderScene,
    start: &Isometry3<f64>,
    levels: &[SearchLevel<'_>],
    measure: &dyn Similarity,
    search: &PoseSearch,
) -> PoseEstimate {
    let renders = Cell::new(0);
    let mut x = vec![0.0; 6];
    let mut similarity = f64::NEG_INFINITY;
    for level in levels {
        let problem = Problem {
            scene,
            start: *start,
            level,
            measure,
            search,
            renders: &renders,
        };
        let simplex: Vec<Vec<f64>> = std::iter::once(x.clone())
            .chain((0..6).map(|axis| {
                let mut vertex = x.clone();
                vertex[axis] += search.initial_step;
                vertex
            }))
            .collect();
        let Ok(solver) = NelderMead::new(simplex).with_sd_tolerance(1e-5) else {
            break;
        };
        let outcome = Executor::new(problem, solver)
            .configure(|state| state.max_iters(search.iterations_per_level))
            .run();
        let Ok(outcome) = outcome else {
            break;
        };
        if let Some(best) = outcome.state.best_param {
            x = best;
            similarity = -outcome.state.best_cost;
        }
    }
    PoseEstimate {
        pose: moved(start, &x),
        similarity,
        renders: renders.get(),
    }
}
