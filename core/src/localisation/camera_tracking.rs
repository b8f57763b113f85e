//! The camera followed through a registered video (the paper's section 2.2): Condensation over the camera's 5 DoF
//! (its position, and its view direction in a chart), moved by AR(2) dynamics and weighted, field by field, by
//! the two sensors the registration read: the EM tip carried onto the lens, and the pq-space registration's pose
//! (mode e). Each says how far it is to be trusted at that instant: the EM tip by its reported error (a reading
//! the tracker flags is widened or left out), the registration by its field's quality score (a refused field
//! gives nothing). The roll, which only the image tells, is followed on its own ([`RollTrack`]).
//!
//! Faults are data: every field says which measurements it used and why not the others, and a field with none
//! is the prediction alone, its spread growing. When nothing the particles hold explains the measurements the
//! filter is lost, and starts again about the most trusted one.

use nalgebra::{DMatrix, DVector, Isometry3, Point3, Translation3, Unit, Vector2, Vector3};
use serde::Serialize;

use super::airway_lumen::AirwayLumen;
use super::condensation::{Condensation, Fusion, Measurement, MeasurementError};
use super::em_smoother::ConstantVelocity;
use super::roll_track::{ReadingSource, RollReading, RollTrack, RollTracking};
use crate::dynamics::{Ar2Model, DirectionChart, CAMERA_STATE};
use crate::registration::video_registration::{
    FieldRegistration, Mode, ModePose, PoseStatus, VideoRegistration,
};
use crate::registration::wrap_degrees;

/// How the tracker weighs its sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingOptions {
    /// Particles (N).
    pub particles: usize,
    pub seed: u64,
    pub fusion: Fusion,
    /// The EM tip's position spread per axis, mm, where it reports no larger error (the Aurora's 1 mm RMS).
    pub em_sd_mm: f64,
    /// The EM tip's view-direction spread per axis, degrees.
    pub em_direction_sd_deg: f64,
    /// A reading the tracker flags (its reported error above the registration's limit) is widened by this
    /// factor, or left out where `None` (the default). Through the demo phantom's distortion burst, left out, (f)
    /// is 1.73–2.90 mm RMS off the airway on four seeds where widened threefold it was 1.69–4.62 mm: a tip
    /// millimetres off, however wide, draws the track along the motions the image pins loosely.
    pub flagged_em_widening: Option<f64>,
    /// The registration's position and view-direction spread per axis, mm and degrees, at a quality score of 1;
    /// a lower score widens them as 1/√score.
    pub image_sd_mm: f64,
    pub image_direction_sd_deg: f64,
    /// Where set, the registration's pose is also as uncertain as the 6-DoF refinement's curvature says
    /// ([`crate::registration::PoseEstimate::curvature`], its cost's Hessian worth this many nats a unit): along
    /// the motions the image does not pin down (the depth down a straight tube, a shift across a round bronchus
    /// that a roll makes up for) its pose is wider than the quality score alone says, and the EM tip is leant on
    /// there ([`curvature_covariance`]). On the demo phantom's tests, 1 000 nats takes (f) from 0.637 to 0.612 mm
    /// relative to the airway on seed 12 and from 0.638 to 0.622 mm on seed 4 (the mean over four filter seeds),
    /// seed 1 level (0.457 against 0.463 mm); 50 nats, the roll's, is far too wide for the position (0.90 mm on
    /// seed 4).
    pub image_curvature_nats: Option<f64>,
    /// Below this quality score the registration's pose is not used.
    pub min_image_score: f64,
    /// The registration's pose of a field whose EM reading is flagged or missing is not used: the registration
    /// searched from the EM pose, and a distorted start draws it along.
    pub image_needs_em: bool,
    /// The particles' spread at the start and at a restart, mm and degrees.
    pub start_sd_mm: f64,
    pub start_sd_deg: f64,
    pub roll: RollTracking,
    /// The dynamics' noise (B) is widened by this factor for the particles.
    pub process_noise_scale: f64,
    /// An estimate further than this (standard deviations, its spread and the measurement's together) from the
    /// most trusted measurement starts the particles again about it: a prediction that ran on alone across a gap
    /// and was caught out.
    pub restart_sd: f64,
    /// Poses a reviewer accepted (or corrected): each is the most trusted measurement of its field, and sets the
    /// roll outright.
    pub anchors: Vec<Anchor>,
    /// An anchor's spread: position per axis (mm), view direction per axis and roll (degrees).
    pub anchor_sd_mm: f64,
    pub anchor_direction_sd_deg: f64,
    pub anchor_roll_sd_deg: f64,
}

/// A field's pose as a reviewer labelled it: ground truth to track through.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchor {
    pub frame: usize,
    pub field: crate::registration::FieldParity,
    /// The camera (OpenCV axes) in the CT.
    pub camera_to_ct: Isometry3<f64>,
}

impl Default for TrackingOptions {
    fn default() -> Self {
        Self {
            particles: 5000,
            seed: 1,
            fusion: Fusion::Sum,
            em_sd_mm: 0.6,
            em_direction_sd_deg: 0.3,
            flagged_em_widening: None,
            image_sd_mm: 0.2,
            image_direction_sd_deg: 0.2,
            image_curvature_nats: Some(1000.0),
            min_image_score: 0.2,
            image_needs_em: false,
            start_sd_mm: 1.5,
            start_sd_deg: 2.0,
            roll: RollTracking::default(),
            process_noise_scale: 3.0,
            restart_sd: 6.0,
            anchors: Vec::new(),
            anchor_sd_mm: 0.1,
            anchor_direction_sd_deg: 0.1,
            anchor_roll_sd_deg: 1.0,
        }
    }
}

/// What the EM tip gave a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EmUse {
    Used,
    /// Flagged by the tracker and used, widened.
    Widened,
    /// Flagged by the tracker and left out.
    Flagged,
    /// No reading near the field's time (a dropout).
    Missing,
}

/// What the registration gave a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageUse {
    Used,
    /// The quality score refused the field (its reason is the registration's).
    Refused,
    /// Below the tracker's own least score.
    LowScore,
    /// Left out because the EM start it was searched from is flagged or missing.
    NoEmStart,
    /// The registration made no 6-DoF pose of this field.
    NotRegistered,
}

/// What the roll's reading did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RollUse {
    Used,
    Refused,
    Started,
    /// Set by a reviewer's anchor.
    Anchored,
    /// The image told no roll (refused, or every roll alike).
    None,
}

macro_rules! names {
    ($t:ty { $($v:ident => $n:literal),* $(,)? }) => {
        impl $t {
            pub fn name(self) -> &'static str {
                match self { $(Self::$v => $n),* }
            }
            pub fn parse(text: &str) -> Option<Self> {
                match text { $($n => Some(Self::$v),)* _ => None }
            }
        }
    };
}
names!(EmUse { Used => "used", Widened => "widened", Flagged => "flagged", Missing => "missing" });
names!(ImageUse { Used => "used", Refused => "refused", LowScore => "low_score", NoEmStart => "no_em_start", NotRegistered => "not_registered" });
names!(RollUse { Used => "used", Refused => "refused", Started => "started", Anchored => "anchored", None => "none" });

/// One field's tracked pose.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedField {
    pub frame: usize,
    pub field: crate::registration::FieldParity,
    pub time_s: f64,
    /// The camera's pose in the CT (OpenCV camera axes).
    pub pose: Isometry3<f64>,
    /// The particles' RMS distance from their mean, mm.
    pub position_spread_mm: f64,
    /// Their view directions' RMS angle from the mean's, degrees.
    pub direction_spread_deg: f64,
    /// The roll (about the view, from the chart's unrolled orientation), degrees, and its standard deviation;
    /// before the image first tells it, the registration's roll carried back, with a spread of a uniform angle.
    pub roll_deg: f64,
    pub roll_sd_deg: f64,
    pub em: EmUse,
    pub image: ImageUse,
    pub roll: RollUse,
    pub effective_particles: f64,
    /// Nothing the particles held explained the measurements.
    pub lost: bool,
    /// The particles were started again about a measurement.
    pub restarted: bool,
}

/// A video tracked field by field.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraTrack {
    pub fields: Vec<TrackedField>,
    pub fusion: Fusion,
    /// The filter's own time per field (the registration's not counted), ms.
    pub ms_per_field: f64,
}

/// Why tracking cannot run.
#[derive(Debug, thiserror::Error)]
pub enum TrackingError {
    #[error("the dynamics have {found} components; the camera's state has {expected} ({names})")]
    Dimension {
        found: usize,
        expected: usize,
        names: String,
    },
    #[error("the dynamics step {dynamics_s} s; this video's fields are {fields_s} s apart (train them at the video's field rate)")]
    TimeStep { dynamics_s: f64, fields_s: f64 },
    #[error("the registration has no field with an EM reading to start from")]
    NoStart,
    #[error(transparent)]
    Measurement(#[from] MeasurementError),
}

/// Dynamics for a camera when none were learned: every component keeps its velocity, and its acceleration is
/// white noise of `position_sd_mm` and `direction_sd_deg` a step.
pub fn constant_velocity_dynamics(
    time_step_s: f64,
    position_sd_mm: f64,
    direction_sd_deg: f64,
) -> Ar2Model {
    let d = CAMERA_STATE.len();
    let sd = DVector::from_fn(d, |i, _| {
        if i < 3 {
            position_sd_mm
        } else {
            direction_sd_deg.to_radians()
        }
    });
    Ar2Model::new(
        time_step_s,
        DMatrix::identity(d, d) * 2.0,
        -DMatrix::identity(d, d),
        DVector::zeros(d),
        DMatrix::from_diagonal(&sd),
    )
}

/// The dynamics a tracker uses when none were learned: [`constant_velocity_dynamics`] with the noise that
/// dynamics learned on the phantom's trajectories have (0.01–0.02 mm and some 0.12° a step of 0.02 s).
pub fn default_camera_dynamics(time_step_s: f64) -> Ar2Model {
    constant_velocity_dynamics(time_step_s, 0.015, 0.12)
}

/// The state's components of position and of view direction.
const POSITION: [usize; 3] = [0, 1, 2];
const DIRECTION: [usize; 2] = [3, 4];

fn view(pose: &Isometry3<f64>) -> Unit<Vector3<f64>> {
    Unit::new_normalize(pose.rotation * Vector3::z())
}

/// The state a camera pose stands for: its position and its view in `chart`.
fn camera_state(pose: &Isometry3<f64>, chart: &DirectionChart) -> nalgebra::Vector5<f64> {
    let p = pose.translation.vector;
    let c = chart.coordinates(&view(pose));
    nalgebra::Vector5::new(p.x, p.y, p.z, c.x, c.y)
}

/// A reading of the state from a camera pose with per-axis spreads.
fn reading(
    pose: &Isometry3<f64>,
    chart: &DirectionChart,
    sd_mm: f64,
    sd_rad: f64,
    extra_mm2: f64,
) -> Measurement {
    let position = sd_mm * sd_mm + extra_mm2;
    Measurement {
        components: vec![0, 1, 2, 3, 4],
        value: DVector::from_column_slice(camera_state(pose, chart).as_slice()),
        covariance: DMatrix::from_diagonal(&DVector::from_vec(vec![
            position,
            position,
            position,
            sd_rad * sd_rad,
            sd_rad * sd_rad,
        ])),
    }
}

/// The shortest time between successive fields of a registration, s.
pub fn field_step(fields: &[FieldRegistration]) -> Option<f64> {
    fields
        .windows(2)
        .map(|w| w[1].time_s - w[0].time_s)
        .filter(|d| *d > 1e-6)
        .min_by(f64::total_cmp)
}

/// The chart the track's directions are written in: about the EM tip's mean view over the recording, so that
/// every view the scope takes is far from the chart's one blind direction.
fn chart_of(registration: &VideoRegistration) -> DirectionChart {
    let sum = registration
        .fields
        .iter()
        .filter_map(|f| f.pose(Mode::Breathing)?.pose)
        .fold(Vector3::zeros(), |s, p| s + view(&p).into_inner());
    DirectionChart::new(&Unit::try_new(sum, 1e-9).unwrap_or(Vector3::z_axis()))
}

/// The learned dynamics carried to this recording. What carries over from other subjects is how the camera moves,
/// not where: the learned mean is where the training airways were, and even within one recording a pull back to
/// a mean (its start, say) drags the particles back up the tree as the scope goes deeper. So the velocity's
/// persistence and the noise are kept, about wherever the camera is: A₂ as learned, A₁ = I − A₂ (so that
/// x_t − x_{t−1} = −A₂ (x_{t−1} − x_{t−2}) + B w_t: the velocity decays as the training's did) and no offset.
/// The position's block is kept as it was learned (the CT's LPS axes are the same anatomical axes in every
/// subject), the view direction's made isotropic (its chart's axes were the training trajectories', not this
/// one's: their mean diagonal carries over), and the coupling between the two, written in the training charts,
/// dropped. The noise is scaled by `noise_scale`: a finite particle set follows a trajectory only if its
/// prediction spreads at least as far as the trajectory can surprise it.
fn carried_dynamics(dynamics: &Ar2Model, noise_scale: f64) -> Ar2Model {
    let d = dynamics.dimension();
    let carry = |m: &DMatrix<f64>, isotropic: bool| {
        let mut out = DMatrix::zeros(d, d);
        for i in POSITION {
            for j in POSITION {
                out[(i, j)] = m[(i, j)];
            }
        }
        let mean = DIRECTION.iter().map(|&i| m[(i, i)]).sum::<f64>() / DIRECTION.len() as f64;
        for i in DIRECTION {
            out[(i, i)] = if isotropic { mean } else { m[(i, i)] };
        }
        out
    };
    let a2 = carry(&dynamics.a2, true);
    let a1 = DMatrix::identity(d, d) - &a2;
    // B's direction block: the root of the mean variance.
    let mut b = carry(&dynamics.b, false);
    let c = dynamics.covariance();
    let variance = DIRECTION.iter().map(|&i| c[(i, i)]).sum::<f64>() / DIRECTION.len() as f64;
    for i in DIRECTION {
        b[(i, i)] = variance.sqrt();
    }
    let offset = DVector::zeros(d);
    Ar2Model::new(dynamics.time_step_s, a1, a2, offset, b * noise_scale)
}

/// The sensor roll (about the coil, degrees, as the registration turns it) that puts the camera at `roll_rad` in
/// `chart`: the coil lies along the view, so turning it turns the camera's roll by as much; two corrections take
/// up what the lens's tilt off the coil leaves.
fn sensor_roll_for(
    registration: &VideoRegistration,
    sensor: &Isometry3<f64>,
    chart: &DirectionChart,
    roll_rad: f64,
) -> f64 {
    let mut r = 0.0;
    for _ in 0..3 {
        let camera = registration.rig.camera_in_ct(sensor, r);
        r = wrap_degrees(r + (roll_rad - chart.roll(&camera.rotation)).to_degrees());
    }
    r
}

/// Tracks the registered video with `dynamics` (a dynamics file's model, or [`constant_velocity_dynamics`]).
pub fn track_camera(
    registration: &VideoRegistration,
    dynamics: &Ar2Model,
    options: &TrackingOptions,
) -> Result<CameraTrack, TrackingError> {
    track_camera_within(registration, dynamics, options, None)
}

/// [`track_camera`], the particles the model's `lumen` puts outside the airway at their field's b₁ weighted down
/// (beyond the paper).
pub fn track_camera_within(
    registration: &VideoRegistration,
    dynamics: &Ar2Model,
    options: &TrackingOptions,
    lumen: Option<&AirwayLumen>,
) -> Result<CameraTrack, TrackingError> {
    track_camera_watched(registration, dynamics, options, lumen, None)
}

/// What a field's particles were once it was settled: positions in the CT (mm) with their weights.
pub struct ParticleCloud<'a> {
    filter: Option<&'a Condensation>,
}

impl ParticleCloud<'_> {
    /// Each particle's position and weight (none before the first field with a measurement).
    pub fn positions(&self) -> impl Iterator<Item = (Point3<f64>, f64)> + '_ {
        self.filter.into_iter().flat_map(|f| {
            f.particles().map(|(x, w)| {
                (
                    Point3::new(x[POSITION[0]], x[POSITION[1]], x[POSITION[2]]),
                    w,
                )
            })
        })
    }
}

/// Sees each field as soon as the tracker has settled it, before the next is read: what a live view of a running
/// job shows. Called from the thread that tracks, in the fields' order.
pub trait FieldWatch: Sync {
    fn field(&self, tracked: &TrackedField, particles: &ParticleCloud);
}

/// [`track_camera_within`], each field shown to `watch` as it is settled.
pub fn track_camera_watched(
    registration: &VideoRegistration,
    dynamics: &Ar2Model,
    options: &TrackingOptions,
    lumen: Option<&AirwayLumen>,
    watch: Option<&dyn FieldWatch>,
) -> Result<CameraTrack, TrackingError> {
    let started = std::time::Instant::now();
    if dynamics.dimension() != CAMERA_STATE.len() {
        return Err(TrackingError::Dimension {
            found: dynamics.dimension(),
            expected: CAMERA_STATE.len(),
            names: CAMERA_STATE.join(", "),
        });
    }
    let fields = &registration.fields;
    let step = field_step(fields).unwrap_or(dynamics.time_step_s);
    // The fields must lie whole steps of the dynamics apart (further apart, every n-th frame, they are predicted
    // across).
    let steps_per_field = (step / dynamics.time_step_s).round();
    if steps_per_field < 1.0 || (step / (steps_per_field * dynamics.time_step_s) - 1.0).abs() > 0.02
    {
        return Err(TrackingError::TimeStep {
            dynamics_s: dynamics.time_step_s,
            fields_s: step,
        });
    }
    let chart = chart_of(registration);
    let lens_offset2 = registration
        .rig
        .camera_of_sensor()
        .translation
        .vector
        .xy()
        .norm_squared();
    let em_rad = options.em_direction_sd_deg.to_radians();
    let image_rad = options.image_direction_sd_deg.to_radians();
    let start_spread = DVector::from_fn(CAMERA_STATE.len(), |i, _| {
        if i < 3 {
            options.start_sd_mm
        } else {
            options.start_sd_deg.to_radians()
        }
    });
    let anchors: std::collections::HashMap<_, _> = options
        .anchors
        .iter()
        .map(|a| ((a.frame, a.field), a.camera_to_ct))
        .collect();
    let anchor_rad = options.anchor_direction_sd_deg.to_radians();
    let mut filter: Option<Condensation> = None;
    let mut roll = RollTrack::new(options.roll);
    let mut tracked = Vec::with_capacity(fields.len());
    let mut last_time: Option<f64> = None;
    for field in fields {
        let dt = last_time.map_or(0.0, |t| field.time_s - t);
        last_time = Some(field.time_s);
        match (field.image_turn, tracked.last()) {
            (Some(turn), Some(last)) => roll.predict_turned(
                dt,
                chart_turn(&chart, &registration.rig, last, field, turn.degrees),
                turn.correlation,
            ),
            _ => roll.predict(dt),
        }
        // The roll first: the EM tip is carried onto the lens at it.
        let roll_reading = roll_reading(field, &chart, &roll, options);
        let anchor = anchors.get(&(field.frame, field.field));
        let roll_use = match (anchor, roll_reading) {
            (Some(pose), _) => {
                roll.anchor(
                    chart.roll(&pose.rotation).to_degrees(),
                    options.anchor_roll_sd_deg,
                );
                RollUse::Anchored
            }
            (None, None) => RollUse::None,
            (None, Some((degrees, sd))) => match roll.read(degrees, sd) {
                RollReading::Used => RollUse::Used,
                RollReading::Refused => RollUse::Refused,
                RollReading::Started => RollUse::Started,
            },
        };
        let roll_now = roll.estimate();
        let mut measurements = Vec::new();
        let em = match (&field.sensor_in_ct, field.em_flagged) {
            (None, _) => EmUse::Missing,
            (Some(_), true) if options.flagged_em_widening.is_none() => EmUse::Flagged,
            (Some(sensor), flagged) => {
                let widen = if flagged {
                    options.flagged_em_widening.unwrap_or(1.0)
                } else {
                    1.0
                };
                let sd = options
                    .em_sd_mm
                    .max(field.em_error.unwrap_or(0.0) / 3f64.sqrt())
                    * widen;
                let (camera, extra) = match roll_now {
                    Some((degrees, _)) => {
                        let r = sensor_roll_for(registration, sensor, &chart, degrees.to_radians());
                        (registration.rig.camera_in_ct(sensor, r), 0.0)
                    }
                    // The roll unknown: the lens on the coil's axis, as far off it as the lens sits.
                    None => (
                        registration.rig.camera_without_roll(sensor),
                        lens_offset2 / 2.0,
                    ),
                };
                measurements.push(reading(&camera, &chart, sd, em_rad * widen, extra));
                if flagged {
                    EmUse::Widened
                } else {
                    EmUse::Used
                }
            }
        };
        let image = image_use(field, options, em);
        if image == ImageUse::Used {
            if let Some(pose) = field.pose(Mode::Refined).and_then(|p| p.pose) {
                let score = field.quality.map_or(1.0, |q| q.score).clamp(0.05, 1.0);
                let widen = 1.0 / score.sqrt();
                let mut image_reading = reading(
                    &pose,
                    &chart,
                    options.image_sd_mm * widen,
                    image_rad * widen,
                    0.0,
                );
                if let (Some(nats), Some(curvature)) =
                    (options.image_curvature_nats, &field.refined_curvature)
                {
                    if let Some(c) = curvature_covariance(&pose, curvature, &chart, nats) {
                        image_reading.covariance += c;
                    }
                }
                measurements.push(image_reading);
            }
        }
        // The reviewer's pose: the field's state is known, so the particles start again about it at its spread.
        let anchor_reading =
            anchor.map(|pose| reading(pose, &chart, options.anchor_sd_mm, anchor_rad, 0.0));
        let mut restarted = false;
        let b1 = field.b1;
        let within = |x: &DVector<f64>| {
            lumen.map_or(0.0, |l| {
                l.log_weight(&nalgebra::Point3::new(x[0], x[1], x[2]), b1)
            })
        };
        let estimate = if let Some(known) = &anchor_reading {
            let spread = DVector::from_fn(CAMERA_STATE.len(), |i, _| {
                if i < 3 {
                    options.anchor_sd_mm
                } else {
                    anchor_rad
                }
            });
            let f = filter.get_or_insert_with(|| {
                Condensation::new(
                    carried_dynamics(dynamics, options.process_noise_scale),
                    options.particles,
                    &known.value,
                    &spread,
                    options.seed,
                )
            });
            f.restart(&known.value, &spread);
            restarted = true;
            f.step_within(std::slice::from_ref(known), options.fusion, within)?
        } else {
            match &mut filter {
                None => {
                    // The first field with a measurement starts the particles about it.
                    let Some(first) = measurements.last() else {
                        continue;
                    };
                    let model = carried_dynamics(dynamics, options.process_noise_scale);
                    let mut f = Condensation::new(
                        model,
                        options.particles,
                        &first.value,
                        &start_spread,
                        options.seed,
                    );
                    let e = f.step_within(&measurements, options.fusion, within)?;
                    filter = Some(f);
                    restarted = true;
                    e
                }
                Some(f) => {
                    // A gap of several steps (every n-th frame, a field left out) is predicted across.
                    let steps = (dt / dynamics.time_step_s).round().max(1.0) as usize;
                    for _ in 1..steps {
                        f.step_within(&[], options.fusion, within)?;
                    }
                    let mut e = f.step_within(&measurements, options.fusion, within)?;
                    // Lost, or further from the most trusted measurement than the two spreads together allow (as a
                    // prediction that ran on alone across a gap is when it is caught out): the particles are put where
                    // that measurement says.
                    let far = measurements
                        .last()
                        .is_some_and(|best| distance_sd(&e, best) > options.restart_sd);
                    if e.lost || far {
                        if let Some(best) = measurements.last() {
                            f.restart(&best.value, &start_spread);
                            let lost = e.lost;
                            e = f.step_within(&measurements, options.fusion, within)?;
                            e.lost = lost;
                            restarted = true;
                        }
                    }
                    e
                }
            }
        };
        let mean = &estimate.mean;
        let coordinates = Vector2::new(mean[DIRECTION[0]], mean[DIRECTION[1]]);
        // Before the image first tells the roll: the registration's, carried back; in a field it has no pose of (an
        // EM dropout) the last field's, turned as the video showed, not the chart's arbitrary zero.
        let (roll_deg, roll_sd_deg) = match roll_now {
            Some(r) => r,
            None => {
                let registered = field
                    .pose(Mode::Roll)
                    .and_then(|p| p.pose)
                    .map(|p| chart.roll(&p.rotation).to_degrees());
                let held = || {
                    let last = tracked.last()?;
                    let turn = field.image_turn.map_or(0.0, |t| {
                        chart_turn(&chart, &registration.rig, last, field, t.degrees)
                    });
                    Some(wrap_degrees(last.roll_deg + turn))
                };
                (registered.or_else(held).unwrap_or(0.0), 180.0 / 3f64.sqrt())
            }
        };
        let pose = Isometry3::from_parts(
            Translation3::new(mean[POSITION[0]], mean[POSITION[1]], mean[POSITION[2]]),
            chart.oriented(&coordinates, roll_deg.to_radians()),
        );
        let c = &estimate.covariance;
        tracked.push(TrackedField {
            frame: field.frame,
            field: field.field,
            time_s: field.time_s,
            pose,
            position_spread_mm: POSITION.iter().map(|&i| c[(i, i)]).sum::<f64>().sqrt(),
            direction_spread_deg: DIRECTION
                .iter()
                .map(|&i| c[(i, i)])
                .sum::<f64>()
                .sqrt()
                .to_degrees(),
            roll_deg,
            roll_sd_deg,
            em,
            image,
            roll: roll_use,
            effective_particles: estimate.effective_particles,
            lost: estimate.lost,
            restarted,
        });
        if let (Some(watch), Some(last)) = (watch, tracked.last()) {
            watch.field(
                last,
                &ParticleCloud {
                    filter: filter.as_ref(),
                },
            );
        }
    }
    if tracked.is_empty() && !fields.is_empty() {
        return Err(TrackingError::NoStart);
    }
    let ms_per_field = 1e3 * started.elapsed().as_secs_f64() / fields.len().max(1) as f64;
    Ok(CameraTrack {
        fields: tracked,
        fusion: options.fusion,
        ms_per_field,
    })
}

/// How many standard deviations the estimate is from a measurement, their covariances summed (Mahalanobis).
fn distance_sd(estimate: &super::Estimate, measurement: &Measurement) -> f64 {
    let k = measurement.components.len();
    let residual = DVector::from_fn(k, |i, _| {
        measurement.value[i] - estimate.mean[measurement.components[i]]
    });
    let covariance = DMatrix::from_fn(k, k, |i, j| {
        estimate.covariance[(measurement.components[i], measurement.components[j])]
            + measurement.covariance[(i, j)]
    });
    covariance.cholesky().map_or(f64::INFINITY, |c| {
        c.solve(&residual).dot(&residual).max(0.0).sqrt()
    })
}

/// A turn of the camera about its view by `turn` degrees since the `last` tracked field, as a change of `chart`'s
/// roll: the chart's own roll reference turns a little as the view swings (to the EM tip's view, where the field
/// has it).
fn chart_turn(
    chart: &DirectionChart,
    rig: &crate::registration::TrackerRig,
    last: &TrackedField,
    field: &FieldRegistration,
    turn: f64,
) -> f64 {
    let before = last.pose.rotation;
    let turned = crate::registration::rolled(&last.pose, turn).rotation;
    let swung = match field.sensor_in_ct.as_ref().filter(|_| !field.em_flagged) {
        Some(sensor) => {
            let view = rig.camera_without_roll(sensor).rotation * Vector3::z();
            let from = turned * Vector3::z();
            nalgebra::UnitQuaternion::rotation_between(&from, &view)
                .unwrap_or_else(nalgebra::UnitQuaternion::identity)
                * turned
        }
        None => turned,
    };
    crate::registration::wrap_degrees((chart.roll(&swung) - chart.roll(&before)).to_degrees())
}

/// The roll the image told in a field, in `chart`'s terms, degrees: the registration's refined pose where it made
/// one, else its roll's; with the reading's standard deviation from its sweep's contrast.
fn roll_reading(
    field: &FieldRegistration,
    chart: &DirectionChart,
    track: &RollTrack,
    options: &TrackingOptions,
) -> Option<(f64, f64)> {
    // The roll was searched about the coil's axis as the tracker gave it, and where the tracker flagged its
    // sample that axis is wrong: the views it compared were not the camera's, and their best roll can be any.
    if field.em_flagged {
        return None;
    }
    let told = |p: &&ModePose| p.status == PoseStatus::Registered;
    let refined = field
        .pose(Mode::Refined)
        .filter(told)
        .filter(|p| p.similarity.is_some());
    let pose = refined
        .or_else(|| field.pose(Mode::Roll).filter(told))?
        .pose?;
    let source = match refined {
        Some(_) => ReadingSource::Refined {
            pinned_sd_deg: field.refined_curvature.map(|c| pinned_roll_sd(&c, options)),
        },
        None => ReadingSource::RollSearch,
    };
    let sd = track.reading_sd(field.roll_contrast.unwrap_or(0.0), source);
    Some((chart.roll(&pose.rotation).to_degrees(), sd))
}

/// How far the roll is let go where the image's curvature ties it to a shift across the view (down a round
/// bronchus): a roll the image leaves open is still known within some tens of degrees (the roll track's), and
/// a combination of roll and shift the curvature leaves wholly free would otherwise have no finite spread.
const CURVATURE_ROLL_PRIOR_DEG: f64 = 30.0;

/// The covariance of the state (position, view in `chart`) that the 6-DoF refinement's `curvature` (search
/// units: mm and degrees in the camera's own frame, the roll last) gives the registered `pose`, its cost worth
/// `nats` a unit: the search's motions carried to the state to first order, the roll let go (it moves neither)
/// within 30° (`CURVATURE_ROLL_PRIOR_DEG`). `None` where the curvature is not a covariance's inverse.
pub fn curvature_covariance(
    pose: &Isometry3<f64>,
    curvature: &nalgebra::Matrix6<f64>,
    chart: &DirectionChart,
    nats: f64,
) -> Option<DMatrix<f64>> {
    let at = camera_state(pose, chart);
    let step = 1e-3;
    let mut jacobian = nalgebra::Matrix5x6::zeros();
    for i in 0..6 {
        let mut x = [0.0; 6];
        x[i] = step;
        let moved = crate::registration::pose_search::moved(pose, &x);
        let column = (camera_state(&moved, chart) - at) / step;
        jacobian.set_column(i, &column);
    }
    let mut information = curvature * nats;
    information[(5, 5)] += CURVATURE_ROLL_PRIOR_DEG.powi(-2);
    let search = information.try_inverse()?;
    let c = jacobian * search * jacobian.transpose();
    if !c.iter().all(|v| v.is_finite()) {
        return None;
    }
    let c = (c + c.transpose()) / 2.0;
    Some(DMatrix::from_fn(5, 5, |i, j| c[(i, j)]))
}

/// How closely the 6-DoF refinement's `curvature` (search units: mm, degrees; the roll last) pins the roll down,
/// degrees: its standard deviation with the other five motions let go, the shift held by the EM tip's spread and
/// the tilt by its view's ([`RollTracking::curvature_nats`]). Infinite where the curvature says nothing of it.
fn pinned_roll_sd(curvature: &nalgebra::Matrix6<f64>, options: &TrackingOptions) -> f64 {
    let mut information = curvature * options.roll.curvature_nats;
    for i in 0..3 {
        information[(i, i)] += options.em_sd_mm.powi(-2);
    }
    for i in 3..5 {
        information[(i, i)] += options.em_direction_sd_deg.powi(-2);
    }
    information
        .try_inverse()
        .map_or(f64::INFINITY, |c| c[(5, 5)].max(0.0).sqrt())
}

fn image_use(field: &FieldRegistration, options: &TrackingOptions, em: EmUse) -> ImageUse {
    let Some(refined) = field.pose(Mode::Refined) else {
        return ImageUse::NotRegistered;
    };
    if field.quality.is_some_and(|q| q.refusal.is_some()) || refined.status == PoseStatus::Refused {
        return ImageUse::Refused;
    }
    if refined.similarity.is_none() || refined.pose.is_none() {
        return ImageUse::NotRegistered;
    }
    if options.image_needs_em && !matches!(em, EmUse::Used) {
        return ImageUse::NoEmStart;
    }
    if field
        .quality
        .is_some_and(|q| q.score < options.min_image_score)
    {
        return ImageUse::LowScore;
    }
    ImageUse::Used
}

/// The EM-only baseline's poses: the tip's camera position and view direction smoothed forward and back, the
/// roll the tracker's own (the camera as mode c puts it, turned onto the smoothed view). `None` where the whole
/// recording has no reading.
pub fn smooth_em(
    registration: &VideoRegistration,
    position: ConstantVelocity,
    direction: ConstantVelocity,
    options: &TrackingOptions,
) -> Vec<Option<Isometry3<f64>>> {
    let fields = &registration.fields;
    let chart = chart_of(registration);
    let times: Vec<f64> = fields.iter().map(|f| f.time_s).collect();
    let cameras: Vec<Option<Isometry3<f64>>> = fields
        .iter()
        .map(|f| {
            f.pose(Mode::Breathing)
                .and_then(|p| p.pose)
                .filter(|_| !f.em_flagged)
        })
        .collect();
    let sd = |f: &FieldRegistration| {
        options
            .em_sd_mm
            .max(f.em_error.unwrap_or(0.0) / 3f64.sqrt())
    };
    let component = |k: usize| -> Vec<(f64, f64)> {
        let readings: Vec<Option<(f64, f64)>> = cameras
            .iter()
            .zip(fields)
            .map(|(c, f)| {
                c.map(|c| {
                    if k < 3 {
                        (c.translation.vector[k], sd(f))
                    } else {
                        (
                            chart.coordinates(&view(&c))[k - 3],
                            options.em_direction_sd_deg.to_radians(),
                        )
                    }
                })
            })
            .collect();
        let model = if k < 3 { position } else { direction };
        model.smooth(&times, &readings)
    };
    let smoothed: Vec<Vec<(f64, f64)>> = (0..CAMERA_STATE.len()).map(component).collect();
    // The orientation of the nearest reading, for its roll.
    let mut nearest: Option<Isometry3<f64>> = None;
    let mut out = Vec::with_capacity(fields.len());
    for (k, field) in fields.iter().enumerate() {
        if let Some(c) = field.pose(Mode::Breathing).and_then(|p| p.pose) {
            nearest = Some(c);
        }
        let Some(reference) = nearest.or_else(|| cameras.iter().flatten().next().copied()) else {
            out.push(None);
            continue;
        };
        let value = |i: usize| smoothed[i][k].0;
        if !(0..CAMERA_STATE.len()).all(|i| value(i).is_finite()) {
            out.push(None);
            continue;
        }
        let direction = chart.direction(&Vector2::new(value(3), value(4)));
        let turn = nalgebra::UnitQuaternion::rotation_between(&view(&reference), &direction)
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        out.push(Some(Isometry3::from_parts(
            Translation3::new(value(0), value(1), value(2)),
            turn * reference.rotation,
        )));
    }
    out
}

impl CameraTrack {
    /// The track's poses as `mode`'s beside the registration's, field by field (a field the track has no pose of,
    /// before any measurement, gets none).
    pub fn add_to(&self, registration: &mut VideoRegistration, mode: Mode) {
        let by_field: std::collections::BTreeMap<(usize, &str), &TrackedField> = self
            .fields
            .iter()
            .map(|t| ((t.frame, t.field.name()), t))
            .collect();
        for field in &mut registration.fields {
            let tracked = by_field.get(&(field.frame, field.field.name()));
            let similarity = field
                .pose(Mode::Refined)
                .and_then(|p| p.similarity)
                .filter(|_| tracked.is_some_and(|t| t.image == ImageUse::Used));
            let pose = match tracked {
                None => ModePose {
                    mode,
                    pose: None,
                    roll_deg: 0.0,
                    similarity: None,
                    status: PoseStatus::NoTracker,
                },
                Some(t) => ModePose {
                    mode,
                    pose: Some(t.pose),
                    roll_deg: t.roll_deg,
                    similarity,
                    status: match t.roll {
                        RollUse::Used | RollUse::Started => PoseStatus::Registered,
                        _ if t.image == ImageUse::Refused => PoseStatus::Refused,
                        _ => PoseStatus::RollUnobservable,
                    },
                },
            };
            field.poses.retain(|p| p.mode != mode);
            field.poses.push(pose);
        }
        if !registration.modes.contains(&mode) {
            registration.modes.push(mode);
        }
    }
}

/// The EM-only baseline's poses (from [`smooth_em`]) as its mode's beside the registration's.
pub fn add_smoothed(registration: &mut VideoRegistration, poses: &[Option<Isometry3<f64>>]) {
    let mode = Mode::EmSmoothed;
    for (field, pose) in registration.fields.iter_mut().zip(poses) {
        field.poses.retain(|p| p.mode != mode);
        field.poses.push(ModePose {
            mode,
            pose: *pose,
            roll_deg: 0.0,
            similarity: None,
            status: if pose.is_some() {
                PoseStatus::Registered
            } else {
                PoseStatus::NoTracker
            },
        });
    }
    if !registration.modes.contains(&mode) {
        registration.modes.push(mode);
    }
}

/// How the EM-only baseline smooths: each component's acceleration density, mm²/s³ for the position and rad²/s³
/// for the view direction's chart coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmootherOptions {
    pub position_density: f64,
    pub direction_density: f64,
}

impl Default for SmootherOptions {
    fn default() -> Self {
        Self {
            position_density: 30.0,
            direction_density: 0.05,
        }
    }
}

/// Tracks a registered video with both fusions and smooths its EM tip, adding their poses to `registration` as
/// modes (f), f_product and em_smoother; gives back the track of `options.fusion`.
pub fn track_registration(
    registration: &mut VideoRegistration,
    dynamics: &Ar2Model,
    options: &TrackingOptions,
    smoother: &SmootherOptions,
    lumen: Option<&AirwayLumen>,
) -> Result<CameraTrack, TrackingError> {
    track_registration_watched(registration, dynamics, options, smoother, lumen, None)
}

/// [`track_registration`], each field of the track it gives back (`options.fusion`) shown to `watch` as it is
/// settled.
pub fn track_registration_watched(
    registration: &mut VideoRegistration,
    dynamics: &Ar2Model,
    options: &TrackingOptions,
    smoother: &SmootherOptions,
    lumen: Option<&AirwayLumen>,
    watch: Option<&dyn FieldWatch>,
) -> Result<CameraTrack, TrackingError> {
    let with = |fusion: Fusion, lumen: Option<&AirwayLumen>| {
        let watch = watch.filter(|_| fusion == options.fusion && lumen.is_none());
        track_camera_watched(
            registration,
            dynamics,
            &TrackingOptions {
                fusion,
                ..options.clone()
            },
            lumen,
            watch,
        )
    };
    // The fusions are independent: one on each core.
    let ((sum, product), within) = rayon::join(
        || rayon::join(|| with(Fusion::Sum, None), || with(Fusion::Product, None)),
        || lumen.map(|l| with(options.fusion, Some(l))),
    );
    let (sum, product, within) = (sum?, product?, within.transpose()?);
    let smoothed = smooth_em(
        registration,
        ConstantVelocity {
            acceleration_density: smoother.position_density,
        },
        ConstantVelocity {
            acceleration_density: smoother.direction_density,
        },
        options,
    );
    sum.add_to(registration, Mode::Fused);
    product.add_to(registration, Mode::FusedProduct);
    if let Some(within) = &within {
        within.add_to(registration, Mode::FusedInLumen);
    }
    add_smoothed(registration, &smoothed);
    Ok(match options.fusion {
        Fusion::Sum => sum,
        Fusion::Product => product,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix6;

    #[test]
    fn a_roll_the_image_ties_to_a_shift_is_pinned_only_as_well_as_the_tip_pins_the_shift() {
        let options = TrackingOptions::default();
        let nats = options.roll.curvature_nats;
        // Every motion sharply pinned, the roll on its own: its spread is the curvature's.
        let mut sharp = Matrix6::from_diagonal_element(100.0);
        sharp[(5, 5)] = 2.0;
        let alone = pinned_roll_sd(&sharp, &options);
        assert!((alone - 1.0 / (2.0 * nats).sqrt()).abs() < 1e-9, "{alone}");
        // Down a round bronchus: a shift across the view of 0.05 mm a degree of roll makes the same picture, so
        // the cost sees only (x − 0.05·roll), however sharply. The roll is then known to the tip's spread across
        // the view over 0.05 mm a degree, and no better.
        let k = 0.05;
        let mut tied = Matrix6::from_diagonal_element(100.0);
        let a = 1e4;
        tied[(0, 0)] = a;
        tied[(0, 5)] = -a * k;
        tied[(5, 0)] = -a * k;
        tied[(5, 5)] = a * k * k;
        let pinned = pinned_roll_sd(&tied, &options);
        let expected = options.em_sd_mm / k;
        assert!(
            (pinned / expected - 1.0).abs() < 0.01,
            "{pinned} against {expected}"
        );
        // What the image says of the roll is the same in both (a·k² = 25 against 2), yet tied to the shift it
        // is pinned a hundred times less closely.
        assert!(pinned > 100.0 * alone);
        assert!(pinned_roll_sd(&Matrix6::zeros(), &options).is_infinite());
    }

    #[test]
    fn the_image_is_as_uncertain_as_its_curvature_along_the_motions_it_does_not_pin() {
        let nats = 1000.0;
        // A camera looking along the CT's x, its own x along the CT's y: the curvature's motions are the
        // camera's, the covariance the CT's.
        let rotation = nalgebra::UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_columns(&[
            Vector3::y(),
            Vector3::z(),
            Vector3::x(),
        ]));
        let pose = Isometry3::from_parts(Translation3::new(10.0, -4.0, 30.0), rotation);
        let chart = DirectionChart::new(&view(&pose));
        // Across the view pinned to (1000·4)^-½ mm, the depth to (1000·0.25)^-½, each tilt to (1000·9)^-½°.
        let curvature =
            Matrix6::from_diagonal(&nalgebra::Vector6::new(4.0, 4.0, 0.25, 9.0, 9.0, 2.0));
        let c = curvature_covariance(&pose, &curvature, &chart, nats).unwrap();
        let across = 1.0 / (nats * 4.0);
        let depth = 1.0 / (nats * 0.25);
        // The depth is along the view (the CT's x), across it the CT's y and z.
        for (i, expected) in [(0, depth), (1, across), (2, across)] {
            assert!(
                (c[(i, i)] / expected - 1.0).abs() < 1e-3,
                "{i}: {} against {expected}",
                c[(i, i)]
            );
        }
        assert!(c[(0, 1)].abs() < 1e-9 && c[(1, 2)].abs() < 1e-9);
        let tilt = 1f64.to_radians().powi(2) / (nats * 9.0);
        assert!(((c[(3, 3)] + c[(4, 4)]) / (2.0 * tilt) - 1.0).abs() < 1e-3);
        assert!(c[(0, 3)].abs() < 1e-12);

        // Down a round bronchus the cost sees only (x − 0.05·roll): the shift across the view is then known
        // only as well as the roll, let go within 30°, pins it: 0.05 mm a degree over 30°, 1.5 mm.
        let k = 0.05;
        let a = 4.0;
        let mut tied = curvature;
        tied[(0, 0)] = a;
        tied[(0, 5)] = -a * k;
        tied[(5, 0)] = -a * k;
        tied[(5, 5)] = a * k * k;
        let c = curvature_covariance(&pose, &tied, &chart, nats).unwrap();
        // The camera's x is the CT's y.
        let expected = (k * 30.0).powi(2) + 1.0 / (nats * a);
        assert!(
            (c[(1, 1)] / expected - 1.0).abs() < 1e-3,
            "{} against {expected}",
            c[(1, 1)]
        );
        assert!((c[(2, 2)] / across - 1.0).abs() < 1e-3);
    }
}
