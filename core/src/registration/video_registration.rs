//! The per-field pipeline of the paper's Fig. 2: every video field gets the camera's pose by each of the
//! evaluation modes, from the EM sensor alone up to the full pq-space registration.
//!
//! - (b) the EM tip's pose mapped into the static reference CT;
//! - (c) the same pose, with the airway deformed to b₁(t) from the reference sensor (Eq. 4): the pose in the
//!   scanner's frame does not change, where it sits in the anatomy does;
//! - (d) (c) with the roll the 5-DoF sensor cannot see recovered from the image;
//! - (e) (d) refined in all six degrees of freedom against the video.
//!
//! Each field is its own instant (PAL fields are 20 ms apart), with the EM samples and b₁ resampled at it. A
//! field the quality score refuses, or whose roll the image cannot tell (down a straight bronchus every roll
//! looks alike), keeps the last roll the image could tell, and says so.

use std::collections::BTreeMap;

use image::RgbImage;
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;
use serde::Serialize;

use super::field_pyramid::{FieldPyramid, PyramidLayout};
use super::field_quality::{FieldQuality, Refusal};
use super::image_turn::{image_turn, ImageTurn, RingLayout, RingTexture, TurnOptions};
use super::pose_search::{refine_pose, PoseSearch};
use super::pq_space::ShadingModel;
use super::roll::{recover_roll_about, rolled, wrap_degrees, RollEstimate, RollRig, RollSearch};
use super::roll_continuity::{RollBelief, RollContinuity};
use super::similarity::PqAgreement;
use super::tracked_camera::TrackerRig;
use super::video_field::{FieldParity, SensorResponse};
use crate::camera::CameraCalibration;
use crate::em::{resample, Alignment, Sample, TrackingLog};
use crate::model_files::{DeformationFile, ShapeModelFile};
use crate::progress::{Progress, Stopped};
use crate::render::{RenderError, RenderScene};
use crate::shape_model::respiratory_phase::PhaseFromSensor;
use crate::FormatError;

/// The evaluation modes of the paper's Fig. 2, each a pose per field: (b)–(e) the registration's, (f) and its
/// baselines the tracker's (`localisation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub enum Mode {
    /// The EM tip in the static reference CT.
    #[serde(rename = "b")]
    Em,
    /// The EM tip with the airway deformed to b₁(t).
    #[serde(rename = "c")]
    Breathing,
    /// (c) with the roll recovered from the image.
    #[serde(rename = "d")]
    Roll,
    /// (d) refined in six degrees of freedom.
    #[serde(rename = "e")]
    Refined,
    /// Condensation fusion of the EM tip and (e), the densities summed (the paper's Eq. 2).
    #[serde(rename = "f")]
    Fused,
    /// The same filter with the densities multiplied, for comparison.
    #[serde(rename = "f_product")]
    FusedProduct,
    /// The EM-only baseline: the tip's readings smoothed forward and back (no image).
    #[serde(rename = "em_smoother")]
    EmSmoothed,
    /// (f) with the particles the model puts outside its lumen weighted down (beyond the paper).
    #[serde(rename = "f_lumen")]
    FusedInLumen,
}

impl Mode {
    /// The registration's modes.
    pub const ALL: [Mode; 4] = [Mode::Em, Mode::Breathing, Mode::Roll, Mode::Refined];
    /// The tracker's modes, which build on the registration's.
    pub const TRACKING: [Mode; 4] = [
        Mode::Fused,
        Mode::FusedProduct,
        Mode::EmSmoothed,
        Mode::FusedInLumen,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Em => "b",
            Mode::Breathing => "c",
            Mode::Roll => "d",
            Mode::Refined => "e",
            Mode::Fused => "f",
            Mode::FusedProduct => "f_product",
            Mode::EmSmoothed => "em_smoother",
            Mode::FusedInLumen => "f_lumen",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .chain(Self::TRACKING)
            .find(|m| m.name() == text.trim())
    }

    /// What the mode is, in words.
    pub fn description(self) -> &'static str {
        match self {
            Mode::Em => "EM tip in the static reference CT",
            Mode::Breathing => "EM tip, airway deformed to b1(t)",
            Mode::Roll => "EM tip, airway deformed, roll from the image",
            Mode::Refined => "pq-space 6-DoF refinement from (d)",
            Mode::Fused => "Condensation fusion of the EM tip and (e), densities summed",
            Mode::FusedProduct => "Condensation fusion of the EM tip and (e), densities multiplied",
            Mode::EmSmoothed => "EM tip smoothed forward and back (constant velocity), no image",
            Mode::FusedInLumen => {
                "(f) with particles outside the model's lumen weighted down (beyond the paper)"
            }
        }
    }

    /// Whether the mode's airway moves with breathing.
    pub fn deforms(self) -> bool {
        self != Mode::Em
    }

    /// Whether the mode uses the image.
    pub fn uses_image(self) -> bool {
        matches!(
            self,
            Mode::Roll | Mode::Refined | Mode::Fused | Mode::FusedProduct | Mode::FusedInLumen
        )
    }
}

/// Why a field has no pose of its own in a mode, or has one of lesser standing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseStatus {
    /// The mode's pose, as the mode makes it.
    Registered,
    /// No valid EM tip sample near the field's time: no pose at all.
    NoTracker,
    /// The image was refused (its reason beside it): the roll is the last one the image told.
    Refused,
    /// Every roll looks alike here (a straight bronchus): the roll is the last one the image told.
    RollUnobservable,
}

impl PoseStatus {
    pub fn name(self) -> &'static str {
        match self {
            PoseStatus::Registered => "registered",
            PoseStatus::NoTracker => "no_tracker",
            PoseStatus::Refused => "refused",
            PoseStatus::RollUnobservable => "roll_unobservable",
        }
    }
}

/// One field's pose in one mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModePose {
    pub mode: Mode,
    /// The camera's pose in the CT (OpenCV camera axes), absent without an EM sample.
    pub pose: Option<Isometry3<f64>>,
    /// The turn of the sensor about its coil from the tracker's own (arbitrary) roll, degrees.
    pub roll_deg: f64,
    /// The pq-space similarity of the render at the pose, where the mode measured it.
    pub similarity: Option<f64>,
    pub status: PoseStatus,
}

/// One field and its poses.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldRegistration {
    pub frame: usize,
    pub field: FieldParity,
    /// Seconds on the video's clock.
    pub time_s: f64,
    /// The model's breathing coefficient at that instant, from the reference sensor.
    pub b1: f64,
    /// The EM tip's reported error at that instant, where it reports one.
    pub em_error: Option<f64>,
    /// The error is above the options' limit: the tracker says its reading is unreliable.
    pub em_flagged: bool,
    /// The EM tip sensor's pose in the CT (the tracker's own roll), where the field has a sample.
    pub sensor_in_ct: Option<Isometry3<f64>>,
    /// The image's verdict (absent when no mode used the image).
    pub quality: Option<FieldQuality>,
    /// How much the best roll stood above the others (modes d and e).
    pub roll_contrast: Option<f64>,
    pub renders: usize,
    /// Time spent on this field's shading and roll (mode d), and on its 6-DoF refinement (mode e), ms.
    pub roll_ms: f64,
    pub refine_ms: f64,
    /// The 6-DoF refinement's curvature at its pose ([`super::PoseEstimate::curvature`]): which motions of the
    /// camera the image pins down there, and which it cannot tell apart.
    pub refined_curvature: Option<nalgebra::Matrix6<f64>>,
    /// The camera's turn about its view axis since the field before, read from the video's texture
    /// ([`super::image_turn`]): in an interlaced video, half the turn since the field of this one's order two
    /// back where that reads, so that the turns summed over a stretch are the turn between its ends; absent for
    /// the first field, after a gap, or where no field before agrees.
    pub image_turn: Option<ImageTurn>,
    pub poses: Vec<ModePose>,
}

impl FieldRegistration {
    pub fn pose(&self, mode: Mode) -> Option<&ModePose> {
        self.poses.iter().find(|p| p.mode == mode)
    }
}

/// A video's registration, field by field.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoRegistration {
    pub fields: Vec<FieldRegistration>,
    pub modes: Vec<Mode>,
    /// The transforms the sensor's poses were carried onto the lens by.
    pub rig: TrackerRig,
    /// How b₁ was calibrated from the reference sensor.
    pub b1_calibration: String,
    /// The wall time of the whole run divided by the fields, ms.
    pub ms_per_field: f64,
}

impl VideoRegistration {
    /// How many video frames its fields come from.
    pub fn frame_count(&self) -> usize {
        self.fields
            .iter()
            .map(|f| f.frame)
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    }
}

/// What the registration reads.
pub struct RegistrationInputs<'a> {
    pub calibration: &'a CameraCalibration,
    pub fg_to_ct: Isometry3<f64>,
    pub log: &'a TrackingLog,
    /// The 5-DoF (or 6-DoF) sensor at the bronchoscope's tip.
    pub tip_tool: &'a str,
    /// The 6-DoF reference sensor on the chest (b₁ from it); without it the airway stays at the model's mean.
    pub reference_tool: Option<&'a str>,
    /// Tracker clock minus video clock, seconds.
    pub clock_offset_s: f64,
    pub shape_model: &'a ShapeModelFile,
    pub deformation: &'a DeformationFile,
    /// Every frame's presentation time, seconds.
    pub frame_times: &'a [f64],
    /// Interlaced with the top field first (PAL), bottom first, or progressive.
    pub field_order: FieldOrder,
}

/// How a frame holds its instants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FieldOrder {
    TopFirst,
    BottomFirst,
    Progressive,
}

impl FieldOrder {
    /// From ffprobe's `field_order` (`tt`, `tb`, `bb`, `bt`, `progressive`, `unknown`): unknown interlacing is
    /// taken as PAL's top field first.
    pub fn of_probe(field_order: &str, interlaced: bool) -> Self {
        match field_order {
            "bb" | "bt" => FieldOrder::BottomFirst,
            "tt" | "tb" => FieldOrder::TopFirst,
            "progressive" if !interlaced => FieldOrder::Progressive,
            _ => FieldOrder::TopFirst,
        }
    }

    /// The fields of a frame in time order, each with its delay after the frame's time, s.
    pub fn fields(self, frame_interval_s: f64) -> Vec<(FieldParity, f64)> {
        let half = frame_interval_s / 2.0;
        match self {
            FieldOrder::TopFirst => vec![(FieldParity::Top, 0.0), (FieldParity::Bottom, half)],
            FieldOrder::BottomFirst => vec![(FieldParity::Bottom, 0.0), (FieldParity::Top, half)],
            FieldOrder::Progressive => vec![(FieldParity::Whole, 0.0)],
        }
    }
}

/// How the registration runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationOptions {
    /// The last mode to compute (every mode before it comes too).
    pub up_to: Mode,
    /// Frames `first..end` of the video.
    pub frames: std::ops::Range<usize>,
    /// Every `every`-th frame of the range.
    pub every: usize,
    /// The pyramid's widths, coarse first (the roll is swept on the first, refined on the last).
    pub widths: Vec<usize>,
    pub roll: RollSearch,
    /// How the roll may move from one field to the next.
    pub roll_continuity: RollContinuity,
    pub pose: PoseSearch,
    pub shading: ShadingModel,
    pub response: SensorResponse,
    /// Below this sweep contrast the roll is taken as unobservable.
    pub min_roll_contrast: f64,
    /// A field refused as blurred still gives its roll when the sweep's contrast is at least this: blur takes
    /// the fine detail, not the coarse shape the roll is swept on.
    pub clear_roll_contrast: f64,
    /// Blur judged against the video itself: a field is blurred when its fine detail falls below this share of
    /// the median of the fields before it, and not blurred (whatever the fixed limit says) when it stays above
    /// `1 − (1 − this) / 2` of it. How much detail a sharp field shows depends on the scene (how near the wall,
    /// how fine the mucosa), so the fixed limit alone refuses whole stretches of soft but sharp video.
    pub relative_sharpness: f64,
    /// How many earlier fields that median is over.
    pub sharpness_history: usize,
    /// Largest gap between the two EM samples a field's pose is interpolated from, s.
    pub max_em_gap_s: f64,
    /// Above this reported error (mm) a field's EM sample is flagged (a distorted field, metal near the coil).
    pub max_em_error_mm: f64,
    /// The window b₁ is averaged over, s.
    pub b1_window_s: f64,
    /// Frames decoded and registered together (in parallel) between progress reports.
    pub batch_frames: usize,
    /// The airway's mesh is rendered simplified to within this distance of its surface, mm (0: as it is). A
    /// finely meshed wall has triangles far smaller than the pixels of the images registration renders, whose
    /// cost is then their triangles. At 0.01 mm (the surface within some 0.03 mm, a twentieth of a fine CT
    /// voxel) a wall meshed at 0.6 mm keeps a quarter of its triangles; a model meshed at its CT's voxels, whose
    /// triangles are already as large as its curvature allows, keeps nine tenths.
    pub mesh_tolerance_mm: f64,
    /// How the turn between consecutive fields is read from the video; `None`: not read, and a roll the image
    /// cannot tell is carried unturned.
    pub image_turn: Option<TurnOptions>,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        Self {
            up_to: Mode::Refined,
            frames: 0..usize::MAX,
            every: 1,
            widths: vec![60, 120],
            roll: RollSearch::default(),
            roll_continuity: RollContinuity::default(),
            pose: PoseSearch {
                prior_weight: 0.002,
                ..PoseSearch::default()
            },
            shading: ShadingModel::default(),
            response: SensorResponse::default(),
            min_roll_contrast: 0.03,
            clear_roll_contrast: 0.1,
            relative_sharpness: 0.8,
            sharpness_history: 12,
            max_em_gap_s: 0.1,
            max_em_error_mm: 2.0,
            b1_window_s: 0.4,
            batch_frames: 8,
            mesh_tolerance_mm: 0.01,
            image_turn: Some(TurnOptions::default()),
        }
    }
}

/// Why a registration cannot run. Each names the input at fault.
#[derive(Debug, thiserror::Error)]
pub enum RegistrationError {
    #[error("the camera calibration has no sensor_to_camera (the EM sensor → camera transform): the EM tip's pose cannot be carried onto the lens")]
    NoHandEye,
    #[error("the EM log has no tool {wanted:?} (it has {available})")]
    NoTipTool { wanted: String, available: String },
    #[error("the EM log's tool {0:?} has no valid samples")]
    EmptyTool(String),
    #[error("the EM log covers {log_from:.2}–{log_to:.2} s on the video's clock; the frames asked for are at {video_from:.2}–{video_to:.2} s: no field has a tracker sample (is the clock offset right?)")]
    NoOverlap {
        log_from: f64,
        log_to: f64,
        video_from: f64,
        video_to: f64,
    },
    #[error("the shape model does not fit this recording: {inside_percent:.0} % of the tracked tip positions lie inside its airway (a model of another subject, or a wrong EM ↔ CT registration?)")]
    ModelMismatch { inside_percent: f64 },
    #[error("the video has no frames in {first}..{end}")]
    NoFrames { first: usize, end: usize },
    #[error(transparent)]
    Video(#[from] FormatError),
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

/// Where the frames come from, in order.
pub trait FrameSource {
    /// The next frame and its index, or `None` at the end.
    fn next_frame(&mut self) -> Result<Option<(usize, RgbImage)>, FormatError>;
}

impl FrameSource for crate::video::FrameStream {
    fn next_frame(&mut self) -> Result<Option<(usize, RgbImage)>, FormatError> {
        crate::video::FrameStream::next_frame(self)
    }
}

/// The EM tip's and the airway's state at each field, before any image is looked at.
struct FieldPlan {
    frame: usize,
    field: FieldParity,
    time_s: f64,
    sensor: Option<Sample>,
    b1: f64,
}

impl FieldPlan {
    /// The tracker reports an error above `max_em_error_mm` for the field's sample.
    fn em_flagged(&self, max_em_error_mm: f64) -> bool {
        self.sensor
            .as_ref()
            .is_some_and(|s| em_flagged(s, max_em_error_mm))
    }
}

/// The tracker says its reading is unreliable: a reported error above `max_em_error_mm`.
fn em_flagged(sample: &Sample, max_em_error_mm: f64) -> bool {
    sample.error.is_some_and(|e| e > max_em_error_mm)
}

/// The airway model as the registration renders it: the mesh at any b₁.
pub struct AirwayAtBreath<'a> {
    deformation: &'a DeformationFile,
    modes: usize,
}

impl<'a> AirwayAtBreath<'a> {
    pub fn new(deformation: &'a DeformationFile) -> Self {
        Self {
            deformation,
            modes: deformation.modes.len(),
        }
    }

    /// The vertices at breathing coefficient `b1` (the other modes at 0), or the static reference phase.
    pub fn vertices(&self, b1: Option<f64>) -> Vec<Point3<f64>> {
        let mut out = vec![Point3::origin(); self.deformation.vertices.len()];
        self.write_vertices(b1, &mut out);
        out
    }

    /// Deforms `scene` (a mesh of the model's vertices, its triangles any subset of the model's) to `b1` in
    /// place. A scene of another mesh is refused.
    pub fn deform(&self, scene: &mut RenderScene, b1: Option<f64>) -> Result<(), RenderError> {
        let expected = self.deformation.vertices.len();
        if scene.mesh().vertices.len() != expected {
            return Err(RenderError::VertexCount {
                expected,
                got: scene.mesh().vertices.len(),
            });
        }
        scene.deform_with(|vertices| self.write_vertices(b1, vertices));
        Ok(())
    }

    fn write_vertices(&self, b1: Option<f64>, out: &mut [Point3<f64>]) {
        match b1 {
            Some(b1) => {
                let mut b = vec![0.0; self.modes.max(1)];
                b[0] = b1;
                self.deformation.deform_vertices(&b, out);
            }
            None => {
                for (p, v) in out.iter_mut().zip(&self.deformation.vertices) {
                    *p = Point3::from(v.map(f64::from));
                }
            }
        }
    }
}

/// The reference sensor's b₁ through a recording: Eq. 4 with the recording's mean taken as the model's mean.
fn breathing(
    inputs: &RegistrationInputs<'_>,
    rig: &TrackerRig,
    window_s: f64,
) -> Option<(PhaseFromSensor, Vec<(f64, f64)>)> {
    let tool = inputs.log.find_tool(inputs.reference_tool?)?;
    let model = inputs.shape_model.active_shape_model();
    let samples: Vec<(f64, Option<Point3<f64>>)> = tool
        .samples
        .iter()
        .map(|s| {
            (
                s.time - inputs.clock_offset_s,
                s.is_valid().then(|| rig.point_in_ct(&s.position)),
            )
        })
        .collect();
    let recording: Vec<Point3<f64>> = samples.iter().filter_map(|s| s.1).collect();
    let typical = recording.first()?;
    let phase = PhaseFromSensor::new(&model, typical, &[], &recording)?;
    let series: Vec<(f64, f64)> = phase
        .series(&samples, window_s)
        .into_iter()
        .filter_map(|(t, b)| b.map(|b| (t, b)))
        .collect();
    Some((phase, series))
}

/// Linear interpolation in a time series (held at its ends).
fn at_time(series: &[(f64, f64)], t: f64) -> Option<f64> {
    let after = series.partition_point(|s| s.0 < t);
    match (
        after.checked_sub(1).and_then(|i| series.get(i)),
        series.get(after),
    ) {
        (Some(a), Some(b)) if b.0 > a.0 => Some(a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0)),
        (Some(a), _) => Some(a.1),
        (None, Some(b)) => Some(b.1),
        (None, None) => None,
    }
}

/// Whether `point` is inside the closed mesh of `scene` (its normals pointing out): the nearest wall along each
/// of six directions faces away from the point, by a majority.
pub fn inside_mesh(scene: &RenderScene, point: &Point3<f64>) -> bool {
    let directions = [
        nalgebra::Vector3::x(),
        -nalgebra::Vector3::x(),
        nalgebra::Vector3::y(),
        -nalgebra::Vector3::y(),
        nalgebra::Vector3::z(),
        -nalgebra::Vector3::z(),
    ];
    let votes = directions
        .iter()
        .filter(|d| {
            scene
                .cast(point, d, 400.0)
                .is_some_and(|hit| scene.normal_at(&hit).dot(d) > 0.0)
        })
        .count();
    votes >= 4
}

/// What the plan gives: the fields, how b₁ was calibrated, and b₁ over the whole recording (video clock).
type Plan = (Vec<FieldPlan>, String, Vec<(f64, f64)>);

/// Checks what can be checked before any frame is decoded, and plans the fields.
fn plan(
    inputs: &RegistrationInputs<'_>,
    rig: &TrackerRig,
    options: &RegistrationOptions,
) -> Result<Plan, RegistrationError> {
    let Some(tip) = inputs.log.find_tool(inputs.tip_tool) else {
        return Err(RegistrationError::NoTipTool {
            wanted: inputs.tip_tool.to_owned(),
            available: inputs.log.tool_names(),
        });
    };
    if tip.valid_count() == 0 {
        return Err(RegistrationError::EmptyTool(tip.name.clone()));
    }
    let end = options.frames.end.min(inputs.frame_times.len());
    let first = options.frames.start;
    if first >= end {
        return Err(RegistrationError::NoFrames {
            first,
            end: options.frames.end,
        });
    }
    let interval = if inputs.frame_times.len() > 1 {
        (inputs.frame_times[inputs.frame_times.len() - 1] - inputs.frame_times[0])
            / (inputs.frame_times.len() - 1) as f64
    } else {
        0.04
    };
    let mut planned: Vec<(usize, FieldParity, f64)> = Vec::new();
    for frame in (first..end).step_by(options.every.max(1)) {
        for (field, delay) in inputs.field_order.fields(interval) {
            planned.push((frame, field, inputs.frame_times[frame] + delay));
        }
    }
    let times: Vec<f64> = planned.iter().map(|p| p.2).collect();
    let alignment = Alignment {
        clock_offset: inputs.clock_offset_s,
        max_gap: options.max_em_gap_s,
    };
    let sensors = resample(tip, &times, alignment);
    if sensors.iter().all(Option::is_none) {
        let (log_from, log_to) = inputs.log.time_range().unwrap_or((0.0, 0.0));
        return Err(RegistrationError::NoOverlap {
            log_from: log_from - inputs.clock_offset_s,
            log_to: log_to - inputs.clock_offset_s,
            video_from: times.first().copied().unwrap_or(0.0),
            video_to: times.last().copied().unwrap_or(0.0),
        });
    }
    let (calibration, series) = match breathing(inputs, rig, options.b1_window_s) {
        Some((phase, series)) => (phase.calibration.to_owned(), series),
        None => (
            "no reference sensor: the airway held at the model's mean".to_owned(),
            Vec::new(),
        ),
    };
    let fields = planned
        .into_iter()
        .zip(sensors)
        .map(|((frame, field, time_s), sensor)| FieldPlan {
            frame,
            field,
            time_s,
            sensor,
            b1: at_time(&series, time_s).unwrap_or(0.0),
        })
        .collect();
    Ok((fields, calibration, series))
}

/// The model must hold the tracked tip: nearly all its positions over the whole recording (not only the frames
/// asked for: a short stretch in the trachea fits any airway), in the CT at b₁ of their instant, lie inside the
/// airway's mesh. Samples the tracker itself flags are left out (a distorted field moves the reading, not the
/// tip).
fn check_model_fits(
    inputs: &RegistrationInputs<'_>,
    rig: &TrackerRig,
    series: &[(f64, f64)],
    airway: &AirwayAtBreath<'_>,
    max_em_error_mm: f64,
    mut scene: RenderScene,
) -> Result<(), RegistrationError> {
    let Some(tip) = inputs.log.find_tool(inputs.tip_tool) else {
        return Ok(());
    };
    let trusted: Vec<&Sample> = tip
        .samples
        .iter()
        .filter(|s| s.is_valid() && !em_flagged(s, max_em_error_mm))
        .collect();
    let step = (trusted.len() / 160).max(1);
    // In order of b₁, in steps of an eighth of its spread, so that the mesh is deformed a dozen times and not
    // once a sample.
    let quantum = inputs
        .shape_model
        .deformation
        .b_sd
        .first()
        .map_or(1.0, |sd| sd / 8.0)
        .max(1e-9);
    let mut checks: Vec<(i64, Point3<f64>)> = trusted
        .iter()
        .step_by(step)
        .map(|s| {
            let b1 = at_time(series, s.time - inputs.clock_offset_s).unwrap_or(0.0);
            let camera = rig.camera_without_roll(&rig.sensor_in_ct(&sensor_pose(s)));
            (
                (b1 / quantum).round() as i64,
                Point3::from(camera.translation.vector),
            )
        })
        .collect();
    checks.sort_by_key(|c| c.0);
    let (mut inside, mut checked) = (0usize, 0usize);
    let mut deformed_to = None;
    for (step, lens) in &checks {
        if deformed_to != Some(*step) {
            let b1 = (!series.is_empty()).then_some(*step as f64 * quantum);
            if airway.deform(&mut scene, b1).is_err() {
                continue;
            }
            deformed_to = Some(*step);
        }
        checked += 1;
        if inside_mesh(&scene, lens) {
            inside += 1;
        }
    }
    let share = inside as f64 / checked.max(1) as f64;
    // With its own model, mode (c) keeps the lens inside the lumen in more than 99 % of fields.
    if checked > 0 && share < 0.9 {
        return Err(RegistrationError::ModelMismatch {
            inside_percent: 100.0 * share,
        });
    }
    Ok(())
}

fn sensor_pose(sample: &Sample) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::from(sample.position),
        sample.rotation,
    )
}

/// A 6-DoF refinement's pose, similarity, renders and time (ms).
/// A field's 6-DoF refinement.
struct Refined {
    pose: Isometry3<f64>,
    similarity: f64,
    renders: usize,
    ms: f64,
    curvature: Option<nalgebra::Matrix6<f64>>,
}

/// The image part of one field: shape from shading, the roll, and (for mode e) nothing yet.
struct ImageResult {
    /// The field's undistorted levels and their shading, kept for the refinement.
    pyramid: FieldPyramid,
    quality: FieldQuality,
    roll: Option<RollEstimate>,
    renders: usize,
    ms: f64,
}

/// Registers the video's fields by every mode up to `options.up_to`.
pub fn register_video(
    inputs: &RegistrationInputs<'_>,
    frames: &mut dyn FrameSource,
    options: &RegistrationOptions,
    progress: &Progress<'_>,
) -> Result<VideoRegistration, RegistrationError> {
    let started = std::time::Instant::now();
    let sensor_to_camera = inputs
        .calibration
        .sensor_to_camera
        .ok_or(RegistrationError::NoHandEye)?;
    let rig = TrackerRig {
        fg_to_ct: inputs.fg_to_ct,
        sensor_to_camera,
    };
    progress.enter("plan", 0.0)?;
    let (plans, b1_calibration, series) = plan(inputs, &rig, options)?;
    let airway = AirwayAtBreath::new(inputs.deformation);
    let base_scene = RenderScene::new(
        inputs
            .deformation
            .deform(&[])
            .simplified(options.mesh_tolerance_mm),
    );
    check_model_fits(
        inputs,
        &rig,
        &series,
        &airway,
        options.max_em_error_mm,
        base_scene.clone(),
    )?;
    let modes: Vec<Mode> = Mode::ALL
        .into_iter()
        .filter(|m| *m <= options.up_to)
        .collect();
    let image = options.up_to.uses_image();
    let mut fields = Vec::with_capacity(plans.len());
    // The camera whose roll the image told, the told fields fused and carried by the video's turns since.
    let mut last_camera: Option<CarriedCamera> = None;
    // The belief over the roll after the last field with an EM sample: its instant and the sensor's pose.
    let mut belief: Option<(RollBelief, f64, Isometry3<f64>)> = None;
    // The video's turn of the camera since that field, degrees (a field with no turn read adds none).
    let mut turned_since_belief = 0.0;
    // For the rare field whose roll is refined again at the peak the fields before agree on.
    let mut continuity_scene = base_scene.clone();
    let scenes = ScenePool::new(&base_scene);
    let mut sharpness: std::collections::VecDeque<f64> = std::collections::VecDeque::new();
    // The last two fields' textures, latest first, with their instants and field orders, for the turns into the
    // first fields of the next batch.
    let mut previous_textures: Vec<Option<(f64, FieldParity, RingTexture)>> = Vec::new();
    // The rings' places in the frames, per field order, worked out on the first frame of each; the same for the
    // pyramid's pixels.
    let mut layouts: Vec<RingLayout> = Vec::new();
    let mut pyramid_layouts: Vec<PyramidLayout> = Vec::new();
    // Fields before the first whose image told the roll, waiting for the roll carried back to them.
    let mut deferred: Vec<DeferredRefinement<'_>> = Vec::new();
    let mut by_frame: BTreeMap<usize, Vec<&FieldPlan>> = BTreeMap::new();
    for p in &plans {
        by_frame.entry(p.frame).or_default().push(p);
    }
    let wanted: Vec<usize> = by_frame.keys().copied().collect();
    let mut next_wanted = 0;
    let batch = options.batch_frames.max(1);
    while next_wanted < wanted.len() {
        progress.enter("fields", next_wanted as f64 / wanted.len() as f64)?;
        // Decode the next batch of wanted frames (the stream gives every frame; the unwanted are passed over).
        let mut decoded: Vec<(usize, RgbImage)> = Vec::new();
        while decoded.len() < batch && next_wanted < wanted.len() {
            if !image {
                decoded.push((wanted[next_wanted], RgbImage::new(0, 0)));
                next_wanted += 1;
                continue;
            }
            match frames.next_frame()? {
                Some((index, frame)) if index == wanted[next_wanted] => {
                    decoded.push((index, frame));
                    next_wanted += 1;
                }
                Some((index, _)) if index < wanted[next_wanted] => {}
                _ => {
                    return Err(RegistrationError::Video(FormatError::new(
                        "video",
                        format!("ended before frame {}", wanted[next_wanted]),
                    )))
                }
            }
        }
        let jobs: Vec<(&FieldPlan, &RgbImage)> = decoded
            .iter()
            .flat_map(|(index, frame)| by_frame[index].iter().map(move |p| (*p, frame)))
            .collect();
        // Stage 1 (parallel): shading, quality and the roll of each field, from the frame's layouts (made on the
        // first frame of each field order).
        for (plan, frame) in jobs.iter().filter(|_| image) {
            if !pyramid_layouts.iter().any(|l| l.fits(frame, plan.field)) {
                pyramid_layouts.push(PyramidLayout::new(
                    frame,
                    plan.field,
                    inputs.calibration,
                    &options.widths,
                ));
            }
            match &options.image_turn {
                Some(t) if !layouts.iter().any(|l| l.fits(frame, plan.field)) => layouts.extend(
                    RingLayout::new(frame, plan.field, inputs.calibration, t, 0.0),
                ),
                _ => {}
            }
        }
        let (results, textures): (Vec<Option<ImageResult>>, Vec<Option<RingTexture>>) = if image {
            jobs.par_iter()
                .map(|(plan, frame)| {
                    let texture = options.image_turn.as_ref().and_then(|t| {
                        let layout = layouts.iter().find(|l| l.fits(frame, plan.field))?;
                        RingTexture::of_frame(
                            layout,
                            frame,
                            inputs.calibration,
                            &options.response,
                            t,
                        )
                    });
                    let pyramid = pyramid_layouts.iter().find(|l| l.fits(frame, plan.field));
                    let result = pyramid.and_then(|pyramid| {
                        scenes.with(|scene| {
                            let field = FieldInput {
                                plan,
                                frame,
                                pyramid,
                            };
                            image_stage(inputs, &rig, &airway, scene, options, &field)
                        })
                    });
                    (result, texture)
                })
                .unzip()
        } else {
            jobs.iter().map(|_| (None, None)).unzip()
        };
        // The turn into each field from the fields just before it in time (in this batch or the last).
        let turns: Vec<Option<ImageTurn>> = match &options.image_turn {
            None => jobs.iter().map(|_| None).collect(),
            Some(t) => (0..jobs.len())
                .into_par_iter()
                .map(|i| {
                    let earlier = |back: usize| {
                        if back <= i {
                            let (plan, _) = jobs[i - back];
                            return textures[i - back]
                                .as_ref()
                                .map(|x| (plan.time_s, plan.field, x));
                        }
                        let (time, parity, x) = previous_textures.get(back - i - 1)?.as_ref()?;
                        Some((*time, *parity, x))
                    };
                    let plan = jobs[i].0;
                    turn_into(plan.time_s, plan.field, textures[i].as_ref()?, earlier, t)
                })
                .collect(),
        };
        // The last two fields' textures, latest first, for the turns into the next batch.
        for ((plan, _), texture) in jobs.iter().zip(textures) {
            previous_textures.insert(0, texture.map(|x| (plan.time_s, plan.field, x)));
        }
        previous_textures.truncate(2);
        // Sequential: blur judged against the fields before; a field whose roll the image cannot tell keeps the
        // last one it could.
        let mut results = results;
        let relative: Vec<Option<f64>> = results
            .iter_mut()
            .map(|r| {
                r.as_mut()
                    .and_then(|r| judge_blur(&mut r.quality, &mut sharpness, options))
            })
            .collect();
        // The two fields of an interlaced frame are exposed 20 ms apart, so a shake that blurs one blurs the
        // other: beside a field refused as blurred, one that is itself soft (short of the clear share of the
        // median) is refused too.
        let clear = 1.0 - (1.0 - options.relative_sharpness) / 2.0;
        for i in 0..jobs.len() {
            let partner_blurred = [i.wrapping_sub(1), i + 1].into_iter().any(|j| {
                j < jobs.len()
                    && jobs[j].0.frame == jobs[i].0.frame
                    && results[j]
                        .as_ref()
                        .is_some_and(|r| r.quality.refusal == Some(Refusal::Blurred))
            });
            if let (true, Some(result), Some(relative)) =
                (partner_blurred, results[i].as_mut(), relative[i])
            {
                if result.quality.refusal.is_none() && relative < clear {
                    result.quality.refusal = Some(Refusal::Blurred);
                }
            }
        }
        let mut rolls = Vec::with_capacity(jobs.len());
        for (((plan, _), result), turn) in jobs.iter().zip(results.iter_mut()).zip(&turns) {
            // The camera the roll is carried from turns as the video shows the scope turned; with no turn read
            // (a gap, a field that does not agree with the last) it is carried as it was.
            if let Some(camera) = &mut last_camera {
                camera.turn(plan.time_s, turn.as_ref(), &options.roll_continuity);
            }
            turned_since_belief += turn.map_or(0.0, |t| t.degrees);
            let sensor = plan
                .sensor
                .as_ref()
                .map(|s| rig.sensor_in_ct(&sensor_pose(s)));
            // The tracker's own roll reference turns as the coil's axis does, so a roll is carried as the camera's
            // orientation, not as an angle.
            let carried = || match (&last_camera, &sensor) {
                (Some(previous), Some(sensor)) => Some(carry_roll(&rig, sensor, &previous.camera)),
                _ => None,
            };
            // The belief of the fields before, brought to this one's instant and sensor, and turned as the video
            // showed the camera turned meanwhile (a hand turning the scope fast would otherwise leave the belief
            // a sweep step or two behind, and the roll refined at a neighbouring peak). A sensor the tracker
            // flags (a distorted field) has its orientation thrown too: the belief is neither brought to it nor
            // taught by it, and its roll is the image's alone.
            let flagged = plan.em_flagged(options.max_em_error_mm);
            let predicted = match (&belief, &sensor) {
                _ if flagged => None,
                (Some((belief, time, previous)), Some(sensor)) => Some(belief.predict(
                    carry_roll(
                        &rig,
                        sensor,
                        &rolled(&rig.camera_in_ct(previous, 0.0), turned_since_belief),
                    ),
                    plan.time_s - time,
                    &options.roll_continuity,
                )),
                _ => None,
            };
            let (status, roll) = match result {
                None => (PoseStatus::Registered, None),
                Some(r) => {
                    let told = match &r.roll {
                        Some(found) if r.quality.refusal.is_none() => {
                            found.contrast >= options.min_roll_contrast
                        }
                        // Blur takes the fine detail the refinement needs, not the coarse shape the roll is
                        // swept on: a blurred field that tells its roll clearly still tells it.
                        Some(found) if r.quality.refusal == Some(Refusal::Blurred) => {
                            found.contrast >= options.clear_roll_contrast
                        }
                        _ => false,
                    };
                    let posterior = r.roll.as_ref().map(|found| {
                        predicted
                            .as_ref()
                            .unwrap_or(&RollBelief::uniform(found.sweep.scores.len()))
                            .update(&found.sweep, &options.roll_continuity)
                    });
                    match (&sensor, &posterior, &predicted) {
                        _ if flagged => {}
                        (Some(sensor), Some(posterior), _) => {
                            belief = Some((posterior.clone(), plan.time_s, *sensor));
                            turned_since_belief = 0.0;
                        }
                        (Some(sensor), None, Some(predicted)) => {
                            belief = Some((predicted.clone(), plan.time_s, *sensor));
                            turned_since_belief = 0.0;
                        }
                        _ => {}
                    }
                    // The peak the field tells: the belief's own where it has one; where it is split (the
                    // fields before far back or thrown), the one nearer the camera carried from the last field
                    // that told its roll, turned by the video since, which drifts by tens of degrees, not half a
                    // turn. Before any field has told it there is nothing better than the belief's best, nor
                    // in a field whose sensor the tracker flags (its axis, that the carried camera is put
                    // about, thrown with it).
                    let chosen = posterior.as_ref().map(|posterior| match carried() {
                        Some(roll)
                            if !flagged
                                && posterior.decisiveness()
                                    < options.roll_continuity.min_decisiveness =>
                        {
                            posterior
                                .most_probable_near(roll, options.roll_continuity.carried_sd_deg)
                        }
                        _ => posterior.most_probable(),
                    });
                    match (told, &sensor, chosen) {
                        (true, Some(sensor), Some(chosen)) => {
                            let found = r.roll.as_mut().expect("told from a sweep");
                            let step = found.sweep.step();
                            let off =
                                wrap_degrees(found.sweep.angle(chosen) - found.roll_deg).abs();
                            // Another peak than the sweep's best: refined there instead.
                            if off > 1.5 * step
                                && airway.deform(&mut continuity_scene, Some(plan.b1)).is_ok()
                            {
                                let levels = r.pyramid.search_levels();
                                let roll_rig = RollRig {
                                    scene: &continuity_scene,
                                    axis: sensor,
                                    axis_to_camera: &rig.camera_of_sensor(),
                                    measure: &PqAgreement,
                                    search: &options.roll,
                                };
                                let mut again =
                                    roll_rig.refine(&levels, found.sweep.angle(chosen), step);
                                r.renders += again.renders;
                                again.renders += found.renders;
                                again.contrast = found.contrast;
                                again.sweep = std::mem::take(&mut found.sweep);
                                *found = again;
                            }
                            // Nor is the camera of a flagged sensor carried to the fields after it.
                            // The roll told is weighed with the camera carried to the field: a faint sweep's
                            // roll is good to some 6–18°, the camera carried from clear fields by the video's
                            // turns to a few, and one far off the carried camera is not taken.
                            let mut roll = found.roll_deg;
                            let mut status = PoseStatus::Registered;
                            if !flagged {
                                let fused = options.roll_continuity.weigh_told(
                                    last_camera
                                        .as_ref()
                                        .zip(carried())
                                        .map(|(camera, before)| (before, camera.variance)),
                                    found.roll_deg,
                                    found.contrast,
                                );
                                match fused {
                                    Some((fused, variance)) => {
                                        roll = fused;
                                        last_camera = Some(CarriedCamera {
                                            camera: rig.camera_in_ct(sensor, fused),
                                            variance,
                                            time_s: plan.time_s,
                                        });
                                    }
                                    None => {
                                        status = PoseStatus::RollUnobservable;
                                        roll = carried().unwrap_or(roll);
                                    }
                                }
                            }
                            (status, Some(roll))
                        }
                        _ if r.quality.refusal.is_some() => (PoseStatus::Refused, carried()),
                        _ => (PoseStatus::RollUnobservable, carried()),
                    }
                }
            };
            // Before any field has told the roll, the roll here is the tracker's arbitrary one: refined from it,
            // the camera would be placed about the wrong side of the coil, and turning it afterwards would turn
            // the refinement's correction of the EM tip with it.
            let defer = options.up_to >= Mode::Refined
                && last_camera.is_none()
                && result.as_ref().is_some_and(|r| r.quality.refusal.is_none());
            rolls.push((status, roll.unwrap_or(0.0), defer));
        }
        // Stage 2 (parallel): the 6-DoF refinement from each field's roll.
        let refined: Vec<Option<Refined>> = if options.up_to >= Mode::Refined {
            jobs.par_iter()
                .zip(&results)
                .zip(&rolls)
                .map(|(((plan, _), result), (_, roll, defer))| {
                    let result = result.as_ref()?;
                    if result.quality.refusal.is_some() || *defer {
                        return None;
                    }
                    scenes.with(|scene| {
                        refine_stage(&rig, &airway, scene, options, plan, &result.pyramid, *roll)
                    })
                })
                .collect()
        } else {
            jobs.iter().map(|_| None).collect()
        };
        for ((((plan, _), mut result), ((status, roll, defer), refined)), turn) in jobs
            .iter()
            .zip(results)
            .zip(rolls.into_iter().zip(refined))
            .zip(turns)
        {
            if let (true, Some(result)) = (defer, result.as_mut()) {
                deferred.push(DeferredRefinement {
                    field: fields.len(),
                    plan,
                    pyramid: std::mem::take(&mut result.pyramid),
                });
            }
            let mut field = assemble(
                &rig,
                options.max_em_error_mm,
                &modes,
                plan,
                result,
                status,
                roll,
                refined,
            );
            field.image_turn = turn;
            fields.push(field);
        }
        // A recording whose image tells no roll for long holds no more fields than this: those are refined from
        // the roll they have, and turned with it later as a whole.
        if deferred.len() > MAX_DEFERRED_REFINEMENTS {
            refine_deferred(&mut deferred, &mut fields, &rig, &airway, &scenes, options);
        }
    }
    carry_roll_back(&mut fields, &plans, &rig);
    refine_deferred(&mut deferred, &mut fields, &rig, &airway, &scenes, options);
    progress.report("fields", 1.0);
    let ms_per_field = 1e3 * started.elapsed().as_secs_f64() / fields.len().max(1) as f64;
    Ok(VideoRegistration {
        fields,
        modes,
        rig,
        b1_calibration,
        ms_per_field,
    })
}

/// The camera the roll is carried from: the told fields' rolls fused by their spreads, turned by the video's turns
/// since, and how far it is trusted (a variance, degrees²).
struct CarriedCamera {
    camera: Isometry3<f64>,
    variance: f64,
    time_s: f64,
}

impl CarriedCamera {
    /// Brought to the field at `time_s`: turned by the video's `turn` into it, its spread grown by the turn's
    /// (or, with no turn read, by the hand's turn over the time since).
    fn turn(&mut self, time_s: f64, turn: Option<&ImageTurn>, model: &RollContinuity) {
        match turn {
            Some(turn) => {
                self.camera = rolled(&self.camera, turn.degrees);
                self.variance +=
                    (model.turn_sd_deg / turn.correlation.clamp(0.05, 1.0).powi(2)).powi(2);
            }
            None => self.variance += (model.turn_rate_deg_s * (time_s - self.time_s)).powi(2),
        }
        self.time_s = time_s;
    }
}

/// The most fields whose refinement waits for the first roll the image tells (each keeps its field's pyramid,
/// some 0.4 MB at the default levels): 10 s of an interlaced video.
const MAX_DEFERRED_REFINEMENTS: usize = 500;

/// A field's 6-DoF refinement put off until the roll it starts from is known.
struct DeferredRefinement<'a> {
    /// Its place in the registration's fields.
    field: usize,
    plan: &'a FieldPlan,
    pyramid: FieldPyramid,
}

/// Refines the fields of `deferred` (emptied) from the roll their mode (d) holds now, and puts the refined poses in
/// their registrations.
fn refine_deferred(
    deferred: &mut Vec<DeferredRefinement<'_>>,
    fields: &mut [FieldRegistration],
    rig: &TrackerRig,
    airway: &AirwayAtBreath<'_>,
    scenes: &ScenePool<'_>,
    options: &RegistrationOptions,
) {
    let refined: Vec<(usize, Option<Refined>)> = deferred
        .par_drain(..)
        .map(|d| {
            let roll = fields[d.field].pose(Mode::Roll).map_or(0.0, |p| p.roll_deg);
            let refined = scenes
                .with(|scene| refine_stage(rig, airway, scene, options, d.plan, &d.pyramid, roll));
            (d.field, refined)
        })
        .collect();
    for (index, refined) in refined {
        let Some(refined) = refined else {
            continue;
        };
        let field = &mut fields[index];
        field.renders += refined.renders;
        field.refine_ms = refined.ms;
        field.refined_curvature = refined.curvature;
        if let Some(p) = field.poses.iter_mut().find(|p| p.mode == Mode::Refined) {
            p.pose = Some(refined.pose);
            p.similarity = Some(refined.similarity);
        }
    }
}

/// Scenes to deform, one per task at a time. Rayon splits a batch into more tasks than it has threads and
/// `map_init` would copy the whole airway (some 12 MB) for each; a scene handed back is handed out again.
struct ScenePool<'a> {
    base: &'a RenderScene,
    free: std::sync::Mutex<Vec<RenderScene>>,
}

impl<'a> ScenePool<'a> {
    fn new(base: &'a RenderScene) -> Self {
        Self {
            base,
            free: std::sync::Mutex::new(Vec::new()),
        }
    }

    fn with<R>(&self, work: impl FnOnce(&mut RenderScene) -> R) -> R {
        let taken = self.free.lock().ok().and_then(|mut free| free.pop());
        let mut scene = taken.unwrap_or_else(|| self.base.clone());
        let out = work(&mut scene);
        if let Ok(mut free) = self.free.lock() {
            free.push(scene);
        }
        out
    }
}

/// Before the first field whose image told the roll, the roll is unknown rather than the tracker's own (arbitrary)
/// one: those fields take the orientation of the first camera told, carried back as later fields carry it forward.
/// The refined pose of such a field is turned with its roll, about the coil as the tip turns.
fn carry_roll_back(fields: &mut [FieldRegistration], plans: &[FieldPlan], rig: &TrackerRig) {
    let told = |f: &FieldRegistration| {
        !f.em_flagged
            && f.pose(Mode::Roll)
                .is_some_and(|p| p.status == PoseStatus::Registered && p.pose.is_some())
    };
    let Some(first) = fields.iter().position(told) else {
        return;
    };
    let Some(mut camera) = fields[first].pose(Mode::Roll).and_then(|p| p.pose) else {
        return;
    };
    // Back from the first field that told its roll, each field's camera turned back by the turn the video showed
    // into the field after it.
    let mut turn_after = fields[first].image_turn.map(|t| t.degrees);
    let sensors: BTreeMap<(usize, &'static str), &Sample> = plans
        .iter()
        .filter_map(|p| Some(((p.frame, p.field.name()), p.sensor.as_ref()?)))
        .collect();
    for field in fields[..first].iter_mut().rev() {
        if let Some(turn) = turn_after {
            camera = rolled(&camera, -turn);
        }
        turn_after = field.image_turn.map(|t| t.degrees);
        let Some(sample) = sensors.get(&(field.frame, field.field.name())) else {
            continue;
        };
        let sensor = rig.sensor_in_ct(&sensor_pose(sample));
        let roll = carry_roll(rig, &sensor, &camera);
        let Some(before) = field.pose(Mode::Roll).and_then(|p| p.pose) else {
            continue;
        };
        let after = rig.camera_in_ct(&sensor, roll);
        let turn = after * before.inverse();
        for pose in &mut field.poses {
            match pose.mode {
                Mode::Roll => {
                    pose.pose = Some(after);
                    pose.roll_deg = roll;
                }
                Mode::Refined => {
                    pose.pose = pose.pose.map(|p| turn * p);
                    pose.roll_deg = roll;
                }
                _ => {}
            }
        }
    }
}

/// The roll of the sensor at `sensor` that turns the camera as `previous` was turned about its view axis.
fn carry_roll(rig: &TrackerRig, sensor: &Isometry3<f64>, previous: &Isometry3<f64>) -> f64 {
    let at_zero = rig.camera_in_ct(sensor, 0.0);
    wrap_degrees(-super::tracked_camera::roll_between(previous, &at_zero))
}

/// Re-judges blur against the median sharpness of the fields before (kept in `history`); the field's sharpness as
/// a share of that median, where it was judged so.
fn judge_blur(
    quality: &mut FieldQuality,
    history: &mut std::collections::VecDeque<f64>,
    options: &RegistrationOptions,
) -> Option<f64> {
    if matches!(
        quality.refusal,
        Some(Refusal::Saturated | Refusal::Specular | Refusal::TooLittleSurface)
    ) {
        return None;
    }
    let mut share = None;
    if history.len() >= 3 {
        let mut sorted: Vec<f64> = history.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let relative = quality.sharpness / median.max(1e-12);
        let clear = 1.0 - (1.0 - options.relative_sharpness) / 2.0;
        if relative < options.relative_sharpness {
            quality.refusal = Some(Refusal::Blurred);
        } else if relative >= clear && quality.refusal == Some(Refusal::Blurred) {
            quality.refusal = None;
        }
        share = Some(relative);
    }
    // Blurred fields count too: the median follows the video into a soft stretch rather than refusing it all.
    history.push_back(quality.sharpness);
    if history.len() > options.sharpness_history.max(3) {
        history.pop_front();
    }
    share
}

/// One field to register: its plan, its frame and where the frame's pixels are sampled.
struct FieldInput<'a> {
    plan: &'a FieldPlan,
    frame: &'a RgbImage,
    pyramid: &'a PyramidLayout,
}

fn image_stage(
    inputs: &RegistrationInputs<'_>,
    rig: &TrackerRig,
    airway: &AirwayAtBreath<'_>,
    scene: &mut RenderScene,
    options: &RegistrationOptions,
    field: &FieldInput<'_>,
) -> Option<ImageResult> {
    let started = std::time::Instant::now();
    let plan = field.plan;
    let pyramid = FieldPyramid::from_layout(
        field.pyramid,
        field.frame,
        inputs.calibration,
        &options.response,
        &options.shading,
    );
    let quality = pyramid.finest()?.1.quality;
    let mut result = ImageResult {
        pyramid,
        quality,
        roll: None,
        renders: 0,
        ms: 0.0,
    };
    // A field the fixed blur limit refuses may yet be judged sharp against the video (in `judge_blur`): its roll
    // is searched too.
    let usable = matches!(quality.refusal, None | Some(Refusal::Blurred));
    if let (true, Some(sensor)) = (usable, &plan.sensor) {
        airway.deform(scene, Some(plan.b1)).ok()?;
        let levels = result.pyramid.search_levels();
        let found = recover_roll_about(
            scene,
            &rig.sensor_in_ct(&sensor_pose(sensor)),
            &rig.camera_of_sensor(),
            &levels,
            &PqAgreement,
            &options.roll,
        );
        result.renders = found.renders;
        result.roll = Some(found);
    }
    result.ms = 1e3 * started.elapsed().as_secs_f64();
    Some(result)
}

fn refine_stage(
    rig: &TrackerRig,
    airway: &AirwayAtBreath<'_>,
    scene: &mut RenderScene,
    options: &RegistrationOptions,
    plan: &FieldPlan,
    pyramid: &FieldPyramid,
    roll: f64,
) -> Option<Refined> {
    let started = std::time::Instant::now();
    let sensor = plan.sensor.as_ref()?;
    airway.deform(scene, Some(plan.b1)).ok()?;
    let start = rig.camera_in_ct(&rig.sensor_in_ct(&sensor_pose(sensor)), roll);
    let found = refine_pose(
        scene,
        &start,
        &pyramid.search_levels(),
        &PqAgreement,
        &options.pose,
    );
    Some(Refined {
        pose: found.pose,
        similarity: found.similarity,
        renders: found.renders,
        ms: 1e3 * started.elapsed().as_secs_f64(),
        curvature: found.curvature,
    })
}

#[allow(clippy::too_many_arguments)]
fn assemble(
    rig: &TrackerRig,
    max_em_error_mm: f64,
    modes: &[Mode],
    plan: &FieldPlan,
    image: Option<ImageResult>,
    status: PoseStatus,
    roll: f64,
    refined: Option<Refined>,
) -> FieldRegistration {
    let sensor = plan
        .sensor
        .as_ref()
        .map(|s| rig.sensor_in_ct(&sensor_pose(s)));
    let refusal: Option<Refusal> = image.as_ref().and_then(|i| i.quality.refusal);
    let poses = modes
        .iter()
        .map(|&mode| {
            let Some(sensor) = sensor else {
                return ModePose {
                    mode,
                    pose: None,
                    roll_deg: 0.0,
                    similarity: None,
                    status: PoseStatus::NoTracker,
                };
            };
            match mode {
                Mode::Em | Mode::Breathing => ModePose {
                    mode,
                    pose: Some(rig.camera_without_roll(&sensor)),
                    roll_deg: 0.0,
                    similarity: None,
                    status: PoseStatus::Registered,
                },
                Mode::Roll => ModePose {
                    mode,
                    pose: Some(rig.camera_in_ct(&sensor, roll)),
                    roll_deg: roll,
                    similarity: image
                        .as_ref()
                        .and_then(|i| i.roll.as_ref())
                        .filter(|_| status == PoseStatus::Registered)
                        .map(|r| r.similarity),
                    status,
                },
                Mode::Refined => match (&refined, refusal) {
                    (Some(found), None) => ModePose {
                        mode,
                        pose: Some(found.pose),
                        roll_deg: roll,
                        similarity: Some(found.similarity),
                        status,
                    },
                    _ => ModePose {
                        mode,
                        pose: Some(rig.camera_in_ct(&sensor, roll)),
                        roll_deg: roll,
                        similarity: None,
                        status: if refusal.is_some() {
                            PoseStatus::Refused
                        } else {
                            status
                        },
                    },
                },
                // The tracker's modes are the tracker's to give.
                Mode::Fused | Mode::FusedProduct | Mode::EmSmoothed | Mode::FusedInLumen => {
                    ModePose {
                        mode,
                        pose: None,
                        roll_deg: 0.0,
                        similarity: None,
                        status: PoseStatus::NoTracker,
                    }
                }
            }
        })
        .collect();
    FieldRegistration {
        frame: plan.frame,
        field: plan.field,
        time_s: plan.time_s,
        b1: plan.b1,
        em_error: plan.sensor.as_ref().and_then(|s| s.error),
        em_flagged: plan.em_flagged(max_em_error_mm),
        sensor_in_ct: sensor,
        quality: image.as_ref().map(|i| i.quality),
        roll_contrast: image
            .as_ref()
            .and_then(|i| i.roll.as_ref().map(|r| r.contrast)),
        renders: image.as_ref().map_or(0, |i| i.renders)
            + refined.as_ref().map_or(0, |r| r.renders),
        roll_ms: image.as_ref().map_or(0.0, |i| i.ms),
        refine_ms: refined.as_ref().map_or(0.0, |r| r.ms),
        refined_curvature: refined
            .as_ref()
            .filter(|_| refusal.is_none())
            .and_then(|r| r.curvature),
        image_turn: None,
        poses,
    }
}

/// Two fields further apart than this are not compared for the turn between them (a gap in the frames asked
/// for, `every` above 1): a hand turns a scope too far in that time to follow.
const MAX_TURN_GAP_S: f64 = 0.05;

/// The turn of the camera about its view into a field (at `time_s`, of field order `parity`, with `texture`) from
/// the fields before it (`earlier(1)` the one just before, `earlier(2)` the one before that: instant, field order,
/// texture). An interlaced video's two fields sample the frame on rows one apart, and the wall's finest texture
/// aliases differently on each: a turn read between fields of the two orders is biased by some tenths of its
/// size, and the bias adds up field after field. So the turn is read between fields of one order, two apart, and
/// half of it given to each field: a field's share lags by half a field, but their sum over a stretch telescopes
/// to the turn between its ends, read without that bias. Where the field two back is missing or does not agree,
/// the turn from the field just before.
fn turn_into<'a>(
    time_s: f64,
    parity: FieldParity,
    texture: &RingTexture,
    earlier: impl Fn(usize) -> Option<(f64, FieldParity, &'a RingTexture)>,
    options: &TurnOptions,
) -> Option<ImageTurn> {
    let within = |back: usize, (time, _, _): &(f64, FieldParity, &RingTexture)| {
        let gap = time_s - time;
        gap > 0.0 && gap <= back as f64 * MAX_TURN_GAP_S
    };
    if parity != FieldParity::Whole {
        let two_back = earlier(2).filter(|e| e.1 == parity && within(2, e));
        let wider = TurnOptions {
            max_turn_deg: 2.0 * options.max_turn_deg,
            max_swing_deg: 2.0 * options.max_swing_deg,
            ..*options
        };
        if let Some(turn) = two_back.and_then(|(_, _, x)| image_turn(x, texture, &wider)) {
            return Some(ImageTurn {
                degrees: turn.degrees / 2.0,
                correlation: turn.correlation,
            });
        }
    }
    let (_, _, x) = earlier(1).filter(|e| within(1, e))?;
    image_turn(x, texture, options)
}

/// Counts of refused fields by reason.
pub fn refusals(registration: &VideoRegistration) -> BTreeMap<&'static str, usize> {
    let mut counts = BTreeMap::new();
    for f in &registration.fields {
        if let Some(reason) = f.quality.and_then(|q| q.refusal) {
            *counts.entry(reason.name()).or_insert(0) += 1;
        }
    }
    counts
}
