//! The 6-DoF refinement of pq-space registration (the paper's Fig. 2 e): from a start pose (the EM sensor's, its
//! roll recovered), a local search of the pose that makes the render most like the video, on an image pyramid
//! (coarse first, then the working image).
//!
//! The pose is a shift and a turn from the start in the camera's own frame, scaled so that one unit is a
//! millimetre or a degree. A measure that is a sum of squares the render can linearise (the paper's pq-space
//! agreement, see [`Similarity::linearise`]) is climbed by argmin's trust-region method on its Gauss–Newton
//! model: one render a step, each giving the cost, its gradient and the Hessian at once, so that a field needs
//! a dozen renders. Any other measure (the intensity measures, whose statistics are global) is searched by
//! argmin's Nelder–Mead simplex, which needs some twenty times as many. The shift is bounded: a pose that wanders
//! out of its search box is refused, as a registration that found a wall elsewhere would be wrong.

use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient, Hessian};
use argmin::solver::neldermead::NelderMead;
use argmin::solver::trustregion::{Steihaug, TrustRegion};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use std::cell::{Cell, RefCell};

use super::roll::SearchLevel;
use super::similarity::{Linearisation, Similarity};
use crate::render::{LensLight, RenderScene};

/// The settings of the pose search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSearch {
    /// The simplex's first step along each axis: millimetres of shift, degrees of turn.
    pub initial_step: f64,
    /// The simplex's iterations per pyramid level.
    pub iterations_per_level: u64,
    /// The trust region's steps per pyramid level (a render each).
    pub steps_per_level: u64,
    /// The trust region's first radius, in the search's units (mm and degrees together).
    pub trust_radius: f64,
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
            steps_per_level: 3,
            trust_radius: 1.0,
            max_shift_mm: 8.0,
            max_turn_deg: 20.0,
            reach_mm: 60.0,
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
    /// The Gauss–Newton Hessian of the cost (`1 −` similarity) at the pose found, on the last level, in the
    /// search's units (the shift in mm, the turn in degrees, both in the camera's own frame; the roll last):
    /// how sharply the image pins each motion down, and which motions it cannot tell apart (down a round
    /// bronchus, a roll and a shift across the view that make the same picture). `None` from the simplex.
    pub curvature: Option<Matrix6<f64>>,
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

/// The prior's cost at `x`, its gradient and its (diagonal) Hessian.
fn prior(search: &PoseSearch, x: &[f64]) -> (f64, Vector6<f64>, Vector6<f64>) {
    if search.prior_weight <= 0.0 {
        return (0.0, Vector6::zeros(), Vector6::zeros());
    }
    let per_shift = search.prior_weight / search.prior_shift_mm.max(1e-9).powi(2);
    let per_tilt = search.prior_weight / search.prior_tilt_deg.max(1e-9).powi(2);
    let scale = Vector6::new(per_shift, per_shift, per_shift, per_tilt, per_tilt, 0.0);
    let x = Vector6::from_column_slice(x);
    let cost = x.component_mul(&x).dot(&scale);
    (cost, 2.0 * scale.component_mul(&x), 2.0 * scale)
}

/// Beyond the search box: no pose there is taken.
fn out_of_bounds(search: &PoseSearch, x: &[f64]) -> bool {
    let shift = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
    let turn = (x[3] * x[3] + x[4] * x[4] + x[5] * x[5]).sqrt();
    shift > search.max_shift_mm || turn > search.max_turn_deg
}

/// What every search of one level shares.
struct Level<'a> {
    scene: &'a RenderScene,
    start: Isometry3<f64>,
    level: &'a SearchLevel<'a>,
    measure: &'a dyn Similarity,
    search: &'a PoseSearch,
    renders: &'a Cell<usize>,
}

impl Level<'_> {
    fn render(&self, x: &[f64]) -> crate::render::Render {
        self.renders.set(self.renders.get() + 1);
        self.scene.render(
            &self.level.camera,
            &moved(&self.start, x),
            &LensLight::default(),
            self.search.reach_mm,
        )
    }
}

/// The simplex's cost: the prior less the similarity.
struct Simplex<'a>(Level<'a>);

impl CostFunction for Simplex<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        let level = &self.0;
        if out_of_bounds(level.search, x) {
            return Ok(10.0);
        }
        let render = level.render(x);
        Ok(prior(level.search, x).0 - level.measure.score(&level.level.observed, &render))
    }
}

/// One pose's cost (`1 −` similarity, plus the prior), with its gradient and Gauss–Newton Hessian in the
/// search's units.
#[derive(Debug, Clone)]
struct Evaluated {
    x: Vec<f64>,
    curvature: Matrix6<f64>,
    cost: f64,
    score: f64,
    gradient: Vec<f64>,
    hessian: Vec<Vec<f64>>,
}

/// The trust region's problem: every cost, gradient and Hessian at a pose comes from one render of it, kept
/// until another pose is asked for.
struct GaussNewton<'a> {
    level: Level<'a>,
    last: RefCell<Option<Evaluated>>,
    /// Every pose rendered, to report the best one's similarity and curvature.
    scores: RefCell<Vec<Evaluated>>,
}

impl GaussNewton<'_> {
    fn evaluated(&self, x: &[f64]) -> Evaluated {
        if let Some(last) = self.last.borrow().as_ref().filter(|e| e.x == x) {
            return last.clone();
        }
        let level = &self.level;
        let (prior_cost, prior_gradient, prior_curvature) = prior(level.search, x);
        let linear = if out_of_bounds(level.search, x) {
            None
        } else {
            let render = level.render(x);
            Some(
                level
                    .measure
                    .linearise(&level.level.observed, &render, &level.level.camera)
                    .unwrap_or(Linearisation {
                        cost: 1.0,
                        gradient: Vector6::zeros(),
                        hessian: Matrix6::zeros(),
                    }),
            )
        };
        let evaluated = match linear {
            None => Evaluated {
                x: x.to_vec(),
                curvature: Matrix6::zeros(),
                cost: 10.0,
                score: f64::NEG_INFINITY,
                gradient: vec![0.0; 6],
                hessian: vec![vec![0.0; 6]; 6],
            },
            Some(linear) => {
                // From a motion of the camera at the moved pose to a change of the search's coordinates: the
                // shift is applied before the turn, so it is seen turned back; the turn in degrees.
                let turn = UnitQuaternion::from_scaled_axis(
                    Vector3::new(x[3], x[4], x[5]).map(f64::to_radians),
                );
                let mut chain = Matrix6::zeros();
                chain
                    .fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(turn.inverse().to_rotation_matrix().matrix());
                chain
                    .fixed_view_mut::<3, 3>(3, 3)
                    .copy_from(&(nalgebra::Matrix3::identity() * 1f64.to_radians()));
                let gradient = chain.transpose() * linear.gradient + prior_gradient;
                let hessian = chain.transpose() * linear.hessian * chain
                    + Matrix6::from_diagonal(&prior_curvature);
                Evaluated {
                    x: x.to_vec(),
                    curvature: hessian,
                    cost: linear.cost + prior_cost,
                    score: linear.score(),
                    gradient: gradient.iter().copied().collect(),
                    hessian: (0..6)
                        .map(|r| (0..6).map(|c| hessian[(r, c)]).collect())
                        .collect(),
                }
            }
        };
        self.scores.borrow_mut().push(evaluated.clone());
        *self.last.borrow_mut() = Some(evaluated.clone());
        evaluated
    }
}

impl CostFunction for GaussNewton<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        Ok(self.evaluated(x).cost)
    }
}

impl Gradient for GaussNewton<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Vec<f64>) -> Result<Vec<f64>, ArgminError> {
        Ok(self.evaluated(x).gradient)
    }
}

impl Hessian for GaussNewton<'_> {
    type Param = Vec<f64>;
    type Hessian = Vec<Vec<f64>>;
    fn hessian(&self, x: &Vec<f64>) -> Result<Vec<Vec<f64>>, ArgminError> {
        Ok(self.evaluated(x).hessian)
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
    let mut curvature = None;
    for level in levels {
        let level_search = Level {
            scene,
            start: *start,
            level,
            measure,
            search,
            renders: &renders,
        };
        let found = if measure.linearises() {
            trust_region(level_search, &x)
        } else {
            simplex(level_search, &x).map(|(best, score)| (best, score, None))
        };
        if let Some((best, score, at_best)) = found {
            x = best;
            similarity = score;
            curvature = at_best;
        }
    }
    PoseEstimate {
        pose: moved(start, &x),
        similarity,
        renders: renders.get(),
        curvature,
    }
}

/// The trust region's steps from `x` on one level: the best pose, its similarity and its cost's Hessian.
fn trust_region(level: Level<'_>, x: &[f64]) -> Option<(Vec<f64>, f64, Option<Matrix6<f64>>)> {
    let search = *level.search;
    let problem = GaussNewton {
        level,
        last: RefCell::new(None),
        scores: RefCell::new(Vec::new()),
    };
    let solver = TrustRegion::new(Steihaug::new().with_max_iters(12))
        .with_radius(search.trust_radius)
        .ok()?
        .with_max_radius(4.0 * search.trust_radius)
        .ok()?;
    let outcome = Executor::new(problem, solver)
        .configure(|state| state.param(x.to_vec()).max_iters(search.steps_per_level))
        .run()
        .ok()?;
    let best = outcome.state.best_param?;
    let problem = outcome.problem.problem?;
    let (score, curvature) = problem
        .scores
        .borrow()
        .iter()
        .find(|e| e.x == best)
        .map(|e| (e.score, e.curvature))?;
    Some((best, score, Some(curvature)))
}

/// The simplex's search from `x` on one level: the best pose and its similarity.
fn simplex(level: Level<'_>, x: &[f64]) -> Option<(Vec<f64>, f64)> {
    let search = *level.search;
    let simplex: Vec<Vec<f64>> = std::iter::once(x.to_vec())
        .chain((0..6).map(|axis| {
            let mut vertex = x.to_vec();
            vertex[axis] += search.initial_step;
            vertex
        }))
        .collect();
    let solver = NelderMead::new(simplex).with_sd_tolerance(1e-5).ok()?;
    let outcome = Executor::new(Simplex(level), solver)
        .configure(|state| state.max_iters(search.iterations_per_level))
        .run()
        .ok()?;
    let best = outcome.state.best_param?;
    let score = prior(&search, &best).0 - outcome.state.best_cost;
    Some((best, score))
}
