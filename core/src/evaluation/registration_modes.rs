//! The evaluation modes (b)–(e) of the paper's Fig. 2 against the phantom's exact truth, field by field.
//!
//! Each estimate is judged twice. In the scanner's frame: how far the camera is from where it was, and how far
//! its view axis and its roll are turned. And *relative to the airway*, which is what a navigator sees: the
//! camera carried into the reference phase's anatomy, the estimate by the mode's own idea of the anatomy (mode
//! b: the static CT, so not moved at all; modes c–e: the model's deformation at the estimated b₁ undone), the
//! truth by the phantom's exact breathing field. Whether the camera is inside the true lumen is asked there
//! too: a camera drawn outside the reference CT's airway is what the paper's Fig. 2 (b) shows.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::model_files::{
    read_field_truth, DeformationFile, FieldTruth, PhantomManifest, ShapeModelFile,
};
use crate::phantom::airway_geometry::AirwayGeometry;
use crate::phantom::airway_tree::AirwayTree;
use crate::phantom::breathing::BreathingField;
use crate::phantom::{self, Preset, Spec};
use crate::registration::video_registration::{Mode, PoseStatus, VideoRegistration};
use crate::registration::{roll_between, view_angle_between};
use crate::FormatError;

/// The phantom's truth as the evaluation needs it.
pub struct PhantomTruth {
    pub fields: Vec<FieldTruth>,
    breathing: BreathingField,
    /// The phantom's b₁ of the CT phase the model deforms.
    pub reference_b1: f64,
    reference: AirwayGeometry,
}

impl PhantomTruth {
    /// The truth of the phantom in `folder`, for a model whose reference phase is `shape_model`'s.
    pub fn read(folder: &Path, shape_model: &ShapeModelFile) -> Result<Self, FormatError> {
        let manifest = PhantomManifest::read_from(folder)?;
        let preset = Preset::parse(&manifest.preset).ok_or_else(|| {
            FormatError::new(
                folder.join("manifest.json").display().to_string(),
                format!(
                    "names preset {:?}, which this build does not know",
                    manifest.preset
                ),
            )
        })?;
        let fields = read_field_truth(&folder.join(&manifest.ground_truth.frames))?;
        let tree: AirwayTree = phantom::airway_tree(manifest.seed, &Spec::of(preset));
        let breathing = phantom::breathing_field(&tree);
        let reference_b1 = reference_phase_b1(&manifest, shape_model);
        let reference = AirwayGeometry::at(&tree, &breathing, reference_b1);
        Ok(Self {
            fields,
            breathing,
            reference_b1,
            reference,
        })
    }

    /// A point at an instant of breathing `b1`, carried into the reference phase's anatomy.
    pub fn to_reference(&self, x: &Point3<f64>, b1: f64) -> Point3<f64> {
        // The phantom's tree lies at b₁ = 0; x = y + b₁ m(y) is undone by fixed-point steps (the field is smooth
        // and its gradient small), then moved on to the reference phase.
        let mut y = *x;
        for _ in 0..40 {
            y = x - self.breathing.displacement(&y, b1);
        }
        y + self.breathing.displacement(&y, self.reference_b1)
    }

    /// Whether a point of the reference anatomy is inside its airway.
    pub fn inside_reference_lumen(&self, x: &Point3<f64>) -> bool {
        self.reference.lumen_distance(x) < 0.0
    }
}

/// The phantom's b₁ at the model's reference phase: the manifest's phase whose file the model's reference
/// phase was made from (by name), else the one at the same place in the list.
fn reference_phase_b1(manifest: &PhantomManifest, shape_model: &ShapeModelFile) -> f64 {
    let reference = shape_model.reference_phase;
    let leaf = |p: &str| p.rsplit(['/', '\\']).next().unwrap_or(p).to_owned();
    shape_model
        .phases
        .get(reference)
        .and_then(|phase| {
            manifest.ct_phases.iter().find(|c| {
                leaf(&c.path) == leaf(&phase.source) || phase.source.ends_with(&leaf(&c.path))
            })
        })
        .or_else(|| manifest.ct_phases.get(reference))
        .map_or(0.0, |c| c.b1)
}

/// The model's anatomy around one instant: carries points of the deformed airway back to the reference phase
/// through the displacement of the mesh's nearest vertices.
struct ModelAnatomy {
    deformed: Vec<Point3<f64>>,
    displacement: Vec<Vector3<f64>>,
}

impl ModelAnatomy {
    /// The vertices within `radius` of `centre` (reference coordinates), deformed to b₁.
    fn near(deformation: &DeformationFile, b1: f64, centre: &Point3<f64>, radius: f64) -> Self {
        let mut deformed = Vec::new();
        let mut displacement = Vec::new();
        for i in 0..deformation.vertices.len() {
            let v = Point3::from(deformation.vertices[i].map(f64::from));
            if (v - centre).norm_squared() > radius * radius {
                continue;
            }
            let mut d = Vector3::from(deformation.offset[i].map(f64::from));
            if let Some(mode) = deformation.modes.first() {
                d += Vector3::from(mode[i].map(f64::from)) * b1;
            }
            deformed.push(v + d);
            displacement.push(d);
        }
        Self {
            deformed,
            displacement,
        }
    }

    fn to_reference(&self, x: &Point3<f64>) -> Point3<f64> {
        const K: usize = 8;
        let mut nearest: Vec<(f64, usize)> = self
            .deformed
            .iter()
            .enumerate()
            .map(|(i, v)| ((v - x).norm_squared(), i))
            .collect();
        if nearest.is_empty() {
            return *x;
        }
        let k = K.min(nearest.len());
        nearest.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let (mut sum, mut weights) = (Vector3::zeros(), 0.0);
        for &(d2, i) in &nearest[..k] {
            let w = 1.0 / (d2.sqrt() + 0.5).powi(2);
            sum += self.displacement[i] * w;
            weights += w;
        }
        x - sum / weights
    }
}

/// One field's errors in one mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldError {
    pub frame: usize,
    pub field: String,
    pub mode: String,
    pub status: String,
    /// The phantom damaged this field.
    pub damaged: bool,
    /// The tracker flagged its reading (its reported error above the limit).
    pub em_flagged: bool,
    pub position_mm: f64,
    pub position_airway_mm: f64,
    pub direction_deg: f64,
    pub direction_airway_deg: f64,
    pub roll_deg: f64,
    pub inside_lumen: bool,
    pub similarity: Option<f64>,
    /// How clearly the image told the roll (modes d and e).
    pub roll_contrast: Option<f64>,
}

/// Every field's errors in every mode (fields without a pose, or without truth, are left out).
pub fn field_errors(
    registration: &VideoRegistration,
    truth: &PhantomTruth,
    deformation: &DeformationFile,
) -> Vec<FieldError> {
    let by_field: BTreeMap<(usize, &str), &FieldTruth> = truth
        .fields
        .iter()
        .map(|t| ((t.frame, t.field.name()), t))
        .collect();
    let mut errors = Vec::new();
    for field in &registration.fields {
        let Some(t) = by_field.get(&(field.frame, field.field.name())) else {
            continue;
        };
        let true_pose = t.camera_to_ct;
        let true_ref = carried(&true_pose, |x| truth.to_reference(x, t.b1));
        let centre = Point3::from(true_pose.translation.vector);
        let anatomy = ModelAnatomy::near(deformation, field.b1, &centre, 40.0);
        for pose in &field.poses {
            let Some(estimate) = pose.pose else { continue };
            let est_ref = if pose.mode.deforms() {
                carried(&estimate, |x| anatomy.to_reference(x))
            } else {
                carried(&estimate, |x| *x)
            };
            errors.push(FieldError {
                frame: field.frame,
                field: field.field.name().into(),
                mode: pose.mode.name().into(),
                status: pose.status.name().into(),
                damaged: t.damage.is_some(),
                em_flagged: field.em_flagged,
                position_mm: (estimate.translation.vector - true_pose.translation.vector).norm(),
                position_airway_mm: (est_ref.0 - true_ref.0).norm(),
                direction_deg: view_angle_between(&estimate, &true_pose),
                direction_airway_deg: est_ref.1.angle(&true_ref.1).to_degrees(),
                roll_deg: roll_between(&true_pose, &estimate),
                inside_lumen: truth.inside_reference_lumen(&est_ref.0),
                similarity: pose.similarity,
                roll_contrast: field.roll_contrast.filter(|_| pose.mode.uses_image()),
            });
        }
    }
    errors
}

/// A camera's position and view direction carried by `map` (the direction through a point 5 mm ahead).
fn carried(
    pose: &Isometry3<f64>,
    map: impl Fn(&Point3<f64>) -> Point3<f64>,
) -> (Point3<f64>, Vector3<f64>) {
    let eye = Point3::from(pose.translation.vector);
    let ahead = eye + pose.rotation * Vector3::z() * 5.0;
    let (e, a) = (map(&eye), map(&ahead));
    (e, (a - e).try_normalize(1e-12).unwrap_or_else(Vector3::z))
}

/// One mode's figures over the fields every mode has a pose of, with an undamaged image and an unflagged EM reading (refusals counted over
/// every field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeSummary {
    pub mode: String,
    pub description: String,
    /// Undamaged, unflagged fields with a pose in this mode: what the figures are over.
    pub fields: usize,
    /// Fields left out because the tracker flagged them, and because the phantom damaged them.
    pub fields_em_flagged: usize,
    pub fields_damaged: usize,
    pub position_rmse_mm: f64,
    pub position_rmse_airway_mm: f64,
    pub direction_rmse_deg: f64,
    pub direction_rmse_airway_deg: f64,
    pub roll_rmse_deg: f64,
    /// Over the fields whose roll the image could tell (modes d and e), and how many those were.
    pub roll_rmse_observable_deg: Option<f64>,
    pub roll_observable_fields: usize,
    pub inside_lumen_fraction: f64,
    /// Fields registered by the mode as it is meant to work (for b and c: every field with an EM sample).
    pub frames_registered: usize,
    /// Fields the image refused, by reason (modes d and e).
    pub frames_refused: BTreeMap<String, usize>,
    pub mean_similarity: Option<f64>,
    /// The mode's image work per video frame (two fields), on one core, ms.
    pub ms_per_frame: f64,
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v * v;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    }
}

/// Each mode's figures from the fields' errors.
pub fn summarise(registration: &VideoRegistration, errors: &[FieldError]) -> Vec<ModeSummary> {
    let frames = registration.frame_count().max(1);
    let roll_ms: f64 = registration.fields.iter().map(|f| f.roll_ms).sum();
    let refine_ms: f64 = registration.fields.iter().map(|f| f.refine_ms).sum();
    // Every mode is judged on the same fields: those each has a pose of (a tracker also predicts across an EM
    // dropout, where the registration has nothing; how it does there is the fault recovery's to say).
    let mut counts: BTreeMap<(usize, &str), usize> = BTreeMap::new();
    for e in errors {
        *counts.entry((e.frame, e.field.as_str())).or_insert(0) += 1;
    }
    let common = |e: &FieldError| {
        counts.get(&(e.frame, e.field.as_str())) == Some(&registration.modes.len())
    };
    let errors: Vec<FieldError> = errors.iter().filter(|e| common(e)).cloned().collect();
    let errors = &errors[..];
    registration
        .modes
        .iter()
        .map(|&mode| {
            let mine: Vec<&FieldError> = errors
                .iter()
                .filter(|e| e.mode == mode.name() && !e.damaged && !e.em_flagged)
                .collect();
            let of_mode = || errors.iter().filter(|e| e.mode == mode.name());
            let observable: Vec<f64> = mine
                .iter()
                .filter(|e| e.status == PoseStatus::Registered.name())
                .map(|e| e.roll_deg)
                .collect();
            let refused: BTreeMap<String, usize> = if mode.uses_image() {
                crate::registration::video_registration::refusals(registration)
                    .into_iter()
                    .map(|(reason, n)| (reason.to_owned(), n))
                    .collect()
            } else {
                BTreeMap::new()
            };
            let registered = registration
                .fields
                .iter()
                .filter(|f| {
                    f.pose(mode)
                        .is_some_and(|p| p.status == PoseStatus::Registered)
                })
                .count();
            let similarities: Vec<f64> = mine.iter().filter_map(|e| e.similarity).collect();
            // One core's time per frame: (e) builds on (d)'s roll.
            let ms = match mode {
                Mode::Em | Mode::Breathing | Mode::EmSmoothed => 0.0,
                Mode::Roll => roll_ms / frames as f64,
                // The filter's own time is some microseconds a field: the image is what costs.
                Mode::Refined | Mode::Fused | Mode::FusedProduct | Mode::FusedInLumen => {
                    (roll_ms + refine_ms) / frames as f64
                }
            };
            ModeSummary {
                mode: mode.name().into(),
                description: mode.description().into(),
                fields: mine.len(),
                fields_em_flagged: of_mode().filter(|e| e.em_flagged).count(),
                fields_damaged: of_mode().filter(|e| e.damaged).count(),
                position_rmse_mm: rms(mine.iter().map(|e| e.position_mm)),
                position_rmse_airway_mm: rms(mine.iter().map(|e| e.position_airway_mm)),
                direction_rmse_deg: rms(mine.iter().map(|e| e.direction_deg)),
                direction_rmse_airway_deg: rms(mine.iter().map(|e| e.direction_airway_deg)),
                roll_rmse_deg: rms(mine.iter().map(|e| e.roll_deg)),
                roll_rmse_observable_deg: mode
                    .uses_image()
                    .then(|| rms(observable.iter().copied())),
                roll_observable_fields: if mode.uses_image() {
                    observable.len()
                } else {
                    0
                },
                inside_lumen_fraction: mine.iter().filter(|e| e.inside_lumen).count() as f64
                    / mine.len().max(1) as f64,
                frames_registered: registered,
                frames_refused: refused,
                mean_similarity: (!similarities.is_empty())
                    .then(|| similarities.iter().sum::<f64>() / similarities.len() as f64),
                ms_per_frame: ms,
            }
        })
        .collect()
}
