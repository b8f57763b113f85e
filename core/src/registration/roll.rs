//! Axial-rotation recovery (the paper's Fig. 2 d): a 5-DoF EM sensor gives the bronchoscope tip's position and
//! view direction but not its roll about that direction, so the roll is found from the image alone: a 1-D search
//! of the similarity between the video field and renders turned about the view axis.
//!
//! The roll is periodic and a bronchus seen down its lumen is nearly symmetric, so the similarity has several
//! peaks: a coarse sweep of the whole circle on a small image finds the best one (no start value needed, so no
//! trap at ±180°), then a golden-section search refines it on the same image (or on the working image). Each of
//! the two renders once, wide enough for every roll it scores, and sees that render's surface points from each
//! roll's camera.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use rayon::prelude::*;

use super::similarity::{Observation, Similarity};
use crate::render::{LensLight, Pinhole, RenderScene, SurfacePoints};

/// One level of the search: an observation and the pinhole its renders are made with.
#[derive(Debug, Clone, Copy)]
pub struct SearchLevel<'a> {
    pub observed: Observation<'a>,
    pub camera: Pinhole,
}

/// The settings of the roll search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollSearch {
    /// The coarse sweep's step, degrees.
    pub sweep_step_deg: f64,
    /// The refinement stops when the bracket is this narrow, degrees.
    pub tolerance_deg: f64,
    /// How far renders see, mm.
    pub reach_mm: f64,
    /// How much finer than its level the pinhole of the render the sweep's rolls are carried from is. A sparser
    /// carrier leaves a carried view less like a render from the roll's own camera; the sweep picks the peak, and
    /// its renders are small.
    pub sweep_fineness: f64,
    /// The same for the golden section's carrier, whose bracket is one peak.
    pub refine_fineness: f64,
    /// Whether the golden section refines the sweep's peak on the finest level rather than on the sweep's own.
    /// The 6-DoF refinement that follows works on the finest level anyway; over the registration test's ten
    /// seeds (d) comes out as well either way, at a quarter of the pixels and a render a quarter the size
    /// ([registration](../../docs/registration.md#roll-recovery) gives what the finest level buys on clean
    /// fields).
    pub refine_finest: bool,
    /// Each roll scored with the lens at its best place within this far across the view of the tip's, mm (0: at
    /// the EM tip's place alone). A roll about the coil swings a lens that sits off the coil's axis round a
    /// circle; in a narrow bronchus where the view itself tells little roll, a sweep at the tip's place finds
    /// the roll whose lens's place best makes up for the tip's own millimetre of error, and stands out clearly at
    /// a roll some tens of degrees wrong. Scored at the best place, such a roll no longer stands out, and a roll
    /// that does is told by the view ([registration](../../docs/registration.md#roll-recovery) gives what it
    /// changes and costs).
    pub lateral_mm: f64,
    /// How the lens's best place is looked for at each roll.
    pub places: LensPlaces,
}

/// How a roll's best place of the lens is found within [`RollSearch::lateral_mm`] of the tip's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LensPlaces {
    /// The best of nine places on a 3 × 3 grid: nine carried views a roll.
    Grid,
    /// One Gauss–Newton step of the view's shift across the view, from the linearised similarity at the tip's
    /// place, bounded to the box: two carried views a roll.
    Linearised,
}

impl Default for RollSearch {
    fn default() -> Self {
        Self {
            sweep_step_deg: 12.0,
            tolerance_deg: 0.5,
            reach_mm: 60.0,
            sweep_fineness: 2.0,
            refine_fineness: 1.5,
            refine_finest: false,
            lateral_mm: 0.5,
            places: LensPlaces::Linearised,
        }
    }
}

/// The roll found, as a turn about the view axis applied to the pose searched from.
#[derive(Debug, Clone, PartialEq)]
pub struct RollEstimate {
    /// In (−180°, 180°].
    pub roll_deg: f64,
    pub pose: Isometry3<f64>,
    pub similarity: f64,
    /// How much the best roll of the sweep stands above its median: near 0 where every roll looks alike (down
    /// a straight bronchus, whose wall is the same all round), so the roll found says nothing.
    pub contrast: f64,
    pub renders: usize,
    /// The coarse sweep the estimate was refined from.
    pub sweep: RollSweep,
}

/// The pose `pose` turned by `degrees` about its own view axis (the camera's z).
pub fn rolled(pose: &Isometry3<f64>, degrees: f64) -> Isometry3<f64> {
    pose * Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_scaled_axis(Vector3::z() * degrees.to_radians()),
    )
}

/// An angle in degrees wrapped into (−180°, 180°].
pub fn wrap_degrees(degrees: f64) -> f64 {
    let wrapped = degrees.rem_euclid(360.0);
    if wrapped > 180.0 {
        wrapped - 360.0
    } else {
        wrapped
    }
}

/// Finds the roll about `pose`'s view axis that makes the render most like the video: swept on the first of
/// `levels` (coarse first, as a [`FieldPyramid`](super::FieldPyramid) gives them), refined there too or on the
/// last ([`RollSearch::refine_finest`]). With no level there is nothing to search: the pose comes back unturned.
pub fn recover_roll(
    scene: &RenderScene,
    pose: &Isometry3<f64>,
    levels: &[SearchLevel<'_>],
    measure: &dyn Similarity,
    search: &RollSearch,
) -> RollEstimate {
    recover_roll_about(scene, pose, &Isometry3::identity(), levels, measure, search)
}

/// [`recover_roll`] about an axis that is not the camera's own: the roll turns `axis` (the EM sensor's frame,
/// whose z is its coil) and the camera sits at `axis_to_camera` from it, so that a lens off the coil's axis
/// swings round it as the real tip does.
pub fn recover_roll_about(
    scene: &RenderScene,
    axis: &Isometry3<f64>,
    axis_to_camera: &Isometry3<f64>,
    levels: &[SearchLevel<'_>],
    measure: &dyn Similarity,
    search: &RollSearch,
) -> RollEstimate {
    let rig = RollRig {
        scene,
        axis,
        axis_to_camera,
        measure,
        search,
    };
    let Some(coarse) = levels.first() else {
        return RollEstimate {
            roll_deg: 0.0,
            pose: rig.camera(0.0),
            similarity: f64::NEG_INFINITY,
            contrast: 0.0,
            renders: 0,
            sweep: RollSweep::default(),
        };
    };
    let (sweep, sweep_renders) = rig.sweep(coarse);
    let best = sweep.best();
    let mut estimate = rig.refine(levels, sweep.angle(best), sweep.step());
    estimate.renders += sweep_renders;
    estimate.contrast = sweep.contrast();
    estimate.sweep = sweep;
    estimate
}

/// The coarse sweep's similarity at each roll of the circle: `scores[k]` at [`RollSweep::angle`]`(k)`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RollSweep {
    pub scores: Vec<f64>,
}

impl RollSweep {
    pub fn step(&self) -> f64 {
        360.0 / self.scores.len().max(1) as f64
    }

    /// The roll of sample `k`, degrees in (−180°, 180°].
    pub fn angle(&self, k: usize) -> f64 {
        -180.0 + self.step() * (k as f64 + 1.0)
    }

    /// The sample nearest `degrees`.
    pub fn nearest(&self, degrees: f64) -> usize {
        let n = self.scores.len().max(1);
        (((wrap_degrees(degrees) + 180.0) / self.step()).round() as usize + n - 1) % n
    }

    pub fn best(&self) -> usize {
        (0..self.scores.len())
            .max_by(|&a, &b| self.scores[a].total_cmp(&self.scores[b]))
            .unwrap_or(0)
    }

    /// How far the best sample stands above the median.
    pub fn contrast(&self) -> f64 {
        if self.scores.is_empty() {
            return 0.0;
        }
        let mut sorted = self.scores.clone();
        sorted.sort_by(f64::total_cmp);
        sorted[sorted.len() - 1] - sorted[sorted.len() / 2]
    }
}

/// What a roll search turns and scores.
pub struct RollRig<'a> {
    pub scene: &'a RenderScene,
    pub axis: &'a Isometry3<f64>,
    pub axis_to_camera: &'a Isometry3<f64>,
    pub measure: &'a dyn Similarity,
    pub search: &'a RollSearch,
}

impl RollRig<'_> {
    pub fn camera(&self, degrees: f64) -> Isometry3<f64> {
        rolled(self.axis, degrees) * self.axis_to_camera
    }

    /// The lens's places a roll is scored at ([`RollSearch::lateral_mm`]): across its view, about the tip's.
    fn lateral_places(&self) -> Vec<Vector3<f64>> {
        let d = self.search.lateral_mm;
        if d <= 0.0 {
            return vec![Vector3::zeros()];
        }
        (-1..=1)
            .flat_map(|i| (-1..=1).map(move |j| Vector3::new(i as f64 * d, j as f64 * d, 0.0)))
            .collect()
    }

    /// The camera at roll `degrees`, its lens moved by `place` across its view.
    fn camera_at(&self, degrees: f64, place: &Vector3<f64>) -> Isometry3<f64> {
        self.camera(degrees) * Translation3::from(*place)
    }

    fn score(&self, level: &SearchLevel<'_>, degrees: f64) -> f64 {
        let render = self.scene.render(
            &level.camera,
            &self.camera(degrees),
            &LensLight::default(),
            self.search.reach_mm,
        );
        self.measure.score(&level.observed, &render)
    }

    /// The whole circle in steps of about [`RollSearch::sweep_step_deg`] on `level`, and the renders it took.
    /// Every roll is scored on one render carried to that roll's camera: one render for thirty. Where no one
    /// pinhole can hold every roll's view (a lens looking far off the coil's axis), each roll is rendered.
    pub fn sweep(&self, level: &SearchLevel<'_>) -> (RollSweep, usize) {
        let steps = (360.0 / self.search.sweep_step_deg.max(1.0)).ceil() as usize;
        let step = 360.0 / steps as f64;
        let angles: Vec<f64> = (0..steps)
            .map(|s| -180.0 + step * (s as f64 + 1.0))
            .collect();
        let Some(carrier) = self.carrier(&level.camera, &angles, self.search.sweep_fineness) else {
            let scores = angles.iter().map(|&a| self.score(level, a)).collect();
            return (RollSweep { scores }, steps);
        };
        let scores = angles
            .par_iter()
            .map(|&a| self.at_best_place(&carrier, level, a).0)
            .collect();
        (RollSweep { scores }, 1)
    }

    /// The score of roll `degrees` with the lens at its best place ([`RollSearch::lateral_mm`]), and that place.
    fn at_best_place(
        &self,
        carrier: &Carrier,
        level: &SearchLevel<'_>,
        degrees: f64,
    ) -> (f64, Vector3<f64>) {
        let d = self.search.lateral_mm;
        if d > 0.0 && self.search.places == LensPlaces::Linearised {
            let camera = self.camera(degrees);
            let view = carrier.view(level, &camera);
            let at_tip = self.measure.score(&level.observed, &view);
            let Some((gradient, hessian)) =
                self.measure
                    .linearise_across(&level.observed, &view, &level.camera)
            else {
                return (at_tip, Vector3::zeros());
            };
            let Some(inverse) = hessian.try_inverse() else {
                return (at_tip, Vector3::zeros());
            };
            let step = -(inverse * gradient);
            let scale = (d / step.amax().max(1e-12)).min(1.0);
            let place = Vector3::new(step.x * scale, step.y * scale, 0.0);
            let moved = carrier.score(self, level, &(camera * Translation3::from(place)));
            return if moved > at_tip {
                (moved, place)
            } else {
                (at_tip, Vector3::zeros())
            };
        }
        self.lateral_places()
            .into_iter()
            .map(|place| {
                (
                    carrier.score(self, level, &self.camera_at(degrees, &place)),
                    place,
                )
            })
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap_or((f64::NEG_INFINITY, Vector3::zeros()))
    }

    /// One render from which every roll of `angles` (and the rolls between them) can be seen through `target`:
    /// made from the middle of the circle the lens swings round, its surface points carried to each roll's camera
    /// ([`SurfacePoints::seen_from`](crate::render::SurfacePoints::seen_from)). `None` where no one pinhole
    /// holds every roll's view.
    fn carrier(&self, target: &Pinhole, angles: &[f64], finer: f64) -> Option<Carrier> {
        let (camera, pose) = self.carrier_camera(target, angles, finer)?;
        let render = self
            .scene
            .render(&camera, &pose, &LensLight::default(), self.search.reach_mm);
        Some(Carrier {
            points: render.surface_points(&camera),
            pose,
        })
    }

    /// The camera a carrier renders from: at the centre of the circle the lens swings round (on the coil's axis
    /// at the lens's distance along it), turned as the lens is at the middle one of `angles`, its pinhole `finer`
    /// times as fine as `target` and wide enough for every roll's view with a margin for the lens's swing. `None`
    /// where some roll's view reaches 70° off the carrier's axis.
    fn carrier_camera(
        &self,
        target: &Pinhole,
        angles: &[f64],
        finer: f64,
    ) -> Option<(Pinhole, Isometry3<f64>)> {
        let along = self.axis_to_camera.translation.vector.z;
        let centre = self.axis * nalgebra::Point3::new(0.0, 0.0, along);
        // Turned as the lens is at the middle of the rolls, so that a narrow bracket's views stay near its axis.
        let middle = angles.get(angles.len() / 2).copied().unwrap_or(0.0);
        let pose = Isometry3::from_parts(
            Translation3::from(centre.coords),
            self.camera(middle).rotation,
        );
        let (w, h) = (target.width as f64 - 0.5, target.height as f64 - 0.5);
        let edge = [
            (-0.5, -0.5),
            (w, -0.5),
            (-0.5, h),
            (w, h),
            (w / 2.0, -0.5),
            (w / 2.0, h),
            (-0.5, h / 2.0),
            (w, h / 2.0),
        ];
        let (mut low, mut high) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        let limit = 70f64.to_radians().tan();
        for &a in angles {
            let turn = pose.rotation.inverse() * self.camera(a).rotation;
            for (u, v) in edge {
                let ray = turn
                    * Vector3::new(
                        (u - target.cx) / target.fx,
                        (v - target.cy) / target.fy,
                        1.0,
                    );
                if ray.z <= 0.0 {
                    return None;
                }
                let at = ray / ray.z;
                if at.x.abs() > limit || at.y.abs() > limit {
                    return None;
                }
                low = low.inf(&at);
                high = high.sup(&at);
            }
        }
        let margin = (high - low) * 0.05;
        let (low, high) = (low - margin, high + margin);
        let f = finer * target.fx.max(target.fy);
        let camera = Pinhole {
            width: ((high.x - low.x) * f).ceil() as usize + 1,
            height: ((high.y - low.y) * f).ceil() as usize + 1,
            fx: f,
            fy: f,
            cx: -low.x * f,
            cy: -low.y * f,
        };
        Some((camera, pose))
    }

    /// A golden-section search within `step` either side of `around`, on the first of `levels` (the sweep's) or
    /// on the last ([`RollSearch::refine_finest`]).
    pub fn refine(&self, levels: &[SearchLevel<'_>], around: f64, step: f64) -> RollEstimate {
        let level = if self.search.refine_finest {
            levels.last()
        } else {
            levels.first()
        };
        let Some(searched) = level else {
            return RollEstimate {
                roll_deg: wrap_degrees(around),
                pose: self.camera(around),
                similarity: f64::NEG_INFINITY,
                contrast: 0.0,
                renders: 0,
                sweep: RollSweep::default(),
            };
        };
        // The bracket is one sweep step either side, so one render a little wider than the image holds it all.
        let bracket: Vec<f64> = (0..=8)
            .map(|k| around - step + step * k as f64 / 4.0)
            .collect();
        let carrier = self.carrier(&searched.camera, &bracket, self.search.refine_fineness);
        let mut renders = usize::from(carrier.is_some());
        // The lens's place that suits the bracket's middle best, held through the search (each roll rendered
        // where no carrier holds the bracket: there at the tip's place).
        let place = match &carrier {
            Some(carrier) if self.search.lateral_mm > 0.0 => {
                self.at_best_place(carrier, searched, around).1
            }
            _ => Vector3::zeros(),
        };
        let mut score = |degrees: f64| match &carrier {
            Some(carrier) => carrier.score(self, searched, &self.camera_at(degrees, &place)),
            None => {
                renders += 1;
                self.score(searched, degrees)
            }
        };
        let ratio = (5f64.sqrt() - 1.0) / 2.0;
        let (mut a, mut b) = (around - step, around + step);
        let mut c = b - ratio * (b - a);
        let mut d = a + ratio * (b - a);
        let (mut fc, mut fd) = (score(c), score(d));
        while b - a > self.search.tolerance_deg {
            if fc > fd {
                (b, d, fd) = (d, c, fc);
                c = b - ratio * (b - a);
                fc = score(c);
            } else {
                (a, c, fc) = (c, d, fd);
                d = a + ratio * (b - a);
                fd = score(d);
            }
        }
        let (roll, similarity) = if fc > fd { (c, fc) } else { (d, fd) };
        let roll_deg = wrap_degrees(roll);
        RollEstimate {
            roll_deg,
            pose: self.camera(roll_deg),
            similarity,
            contrast: 0.0,
            renders,
            sweep: RollSweep::default(),
        }
    }
}

/// One render's surface points, kept to be seen from each roll's camera in turn.
struct Carrier {
    points: SurfacePoints,
    /// The pose it was rendered from.
    pose: Isometry3<f64>,
}

impl Carrier {
    /// The level's observation against the render seen from `camera`.
    fn score(&self, rig: &RollRig<'_>, level: &SearchLevel<'_>, camera: &Isometry3<f64>) -> f64 {
        rig.measure
            .score(&level.observed, &self.view(level, camera))
    }

    /// The render seen from `camera` through the level's pinhole.
    fn view(&self, level: &SearchLevel<'_>, camera: &Isometry3<f64>) -> crate::render::Render {
        self.points.seen_from(
            &(camera.inverse() * self.pose),
            &level.camera,
            &LensLight::default(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_one_turn() {
        assert_eq!(wrap_degrees(190.0), -170.0);
        assert_eq!(wrap_degrees(-190.0), 170.0);
        assert_eq!(wrap_degrees(180.0), 180.0);
        assert_eq!(wrap_degrees(-180.0), 180.0);
        assert_eq!(wrap_degrees(358.0), -2.0);
        assert_eq!(wrap_degrees(540.0), 180.0);
        assert!((wrap_degrees(-725.0) - -5.0).abs() < 1e-12);
        let pose = Isometry3::translation(1.0, 2.0, 3.0);
        let turned = rolled(&rolled(&pose, 170.0), 20.0);
        assert!((turned.rotation.angle().to_degrees() - 170.0).abs() < 1e-9);
        // The view axis does not move.
        assert!((turned.rotation * Vector3::z() - Vector3::z()).norm() < 1e-12);
    }
}
