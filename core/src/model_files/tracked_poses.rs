//! What `carina track` writes: `poses.csv`, one row per video field with the tracker's pose (CT LPS mm, OpenCV
//! camera axes), its spread and the measurements it used; `modes.csv`, every mode's pose per field in the
//! registration's `poses.csv` format (so that (f) sits beside (b)–(e) and the EM-only smoother); and `report.json`
//! (format `carina-tracking-report`), the figures per mode and how each came through the recording's faults.

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::registered_poses::{pose_rows, write_field_errors_csv, write_poses_csv};
use super::EmToCtReport;
use super::{OutputFile, OutputRole, VersionedJson};
use crate::error::FormatError;
use crate::evaluation::{FaultRecovery, FieldError, ModeSummary};
use crate::localisation::{CameraTrack, EmUse, ImageUse, RollUse, TrackedField};
use crate::registration::{FieldParity, VideoRegistration};

/// The header line of a track's `poses.csv`.
pub const TRACK_HEADER: &str = "frame,field,time_s,x,y,z,qw,qx,qy,qz,position_spread_mm,direction_spread_deg,roll_deg,roll_sd_deg,em,image,roll,effective_particles,lost,restarted";

fn row(f: &TrackedField) -> String {
    let (t, q) = (f.pose.translation.vector, f.pose.rotation);
    format!(
        "{},{},{:.4},{:.4},{:.4},{:.4},{:.7},{:.7},{:.7},{:.7},{:.4},{:.4},{:.3},{:.3},{},{},{},{:.1},{},{}",
        f.frame,
        f.field.name(),
        f.time_s,
        t.x,
        t.y,
        t.z,
        q.w,
        q.i,
        q.j,
        q.k,
        f.position_spread_mm,
        f.direction_spread_deg,
        f.roll_deg,
        f.roll_sd_deg,
        f.em.name(),
        f.image.name(),
        f.roll.name(),
        f.effective_particles,
        f.lost,
        f.restarted
    )
}

/// The track as `poses.csv`.
pub fn write_track_csv(track: &CameraTrack) -> String {
    let mut out = format!("{TRACK_HEADER}\n");
    for f in &track.fields {
        out.push_str(&row(f));
        out.push('\n');
    }
    out
}

/// Reads a track's `poses.csv`.
pub fn read_track_csv(path: &Path) -> Result<Vec<TrackedField>, FormatError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(&file, e))?;
    parse_track_csv(&file, &text)
}

pub fn parse_track_csv(file: &str, text: &str) -> Result<Vec<TrackedField>, FormatError> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(TRACK_HEADER) {
        return Err(FormatError::new(
            file,
            format!("is not a carina track: its first line is not `{TRACK_HEADER}`"),
        ));
    }
    let columns = TRACK_HEADER.split(',').count();
    let mut fields = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let line_no = n + 2;
        let bad = |what: &str| FormatError::new(file, format!("line {line_no}: {what}"));
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != columns {
            return Err(bad(&format!("{} columns, not {columns}", cells.len())));
        }
        let number = |k: usize| {
            cells[k]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    bad(&format!(
                        "{} {:?} is not a number",
                        TRACK_HEADER.split(',').nth(k).unwrap_or("?"),
                        cells[k]
                    ))
                })
        };
        let flag = |k: usize| {
            cells[k]
                .parse::<bool>()
                .map_err(|_| bad(&format!("{:?} is not true or false", cells[k])))
        };
        let v: Vec<f64> = (3..10).map(number).collect::<Result<_, _>>()?;
        let pose = Isometry3::from_parts(
            Translation3::new(v[0], v[1], v[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[4], v[5], v[6])),
        );
        fields.push(TrackedField {
            frame: cells[0]
                .parse()
                .map_err(|_| bad(&format!("frame {:?} is not a whole number", cells[0])))?,
            field: FieldParity::parse(cells[1])
                .ok_or_else(|| bad(&format!("field {:?} is not top, bottom or whole", cells[1])))?,
            time_s: number(2)?,
            pose,
            position_spread_mm: number(10)?,
            direction_spread_deg: number(11)?,
            roll_deg: number(12)?,
            roll_sd_deg: number(13)?,
            em: EmUse::parse(cells[14])
                .ok_or_else(|| bad(&format!("em {:?} is not a use of the EM tip", cells[14])))?,
            image: ImageUse::parse(cells[15])
                .ok_or_else(|| bad(&format!("image {:?} is not a use of the image", cells[15])))?,
            roll: RollUse::parse(cells[16])
                .ok_or_else(|| bad(&format!("roll {:?} is not a use of the roll", cells[16])))?,
            effective_particles: number(17)?,
            lost: flag(18)?,
            restarted: flag(19)?,
        });
    }
    Ok(fields)
}

/// How the tracker ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerSettings {
    /// Where the dynamics came from: a file, or the built-in constant velocity.
    pub dynamics: String,
    pub particles: usize,
    pub seed: u64,
    /// `sum` (the paper's Eq. 2) or `product`.
    pub fusion: String,
    /// Whether mode f_lumen was tracked too (the particles outside the model's lumen weighted down).
    #[serde(default)]
    pub lumen: bool,
}

/// What the filter did over the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackSummary {
    pub fields: usize,
    /// Fields by what the EM tip, the image and the roll gave them.
    pub em: std::collections::BTreeMap<String, usize>,
    pub image: std::collections::BTreeMap<String, usize>,
    pub roll: std::collections::BTreeMap<String, usize>,
    pub lost: usize,
    pub restarts: usize,
    /// The mean position spread over the fields with the EM tip used, and over those without, mm.
    pub spread_with_em_mm: Option<f64>,
    pub spread_without_em_mm: Option<f64>,
    /// The filter's own time per field (the registration's not counted), ms.
    pub filter_ms_per_field: f64,
}

impl TrackSummary {
    pub fn of(track: &CameraTrack) -> Self {
        let count = |name: &dyn Fn(&TrackedField) -> &'static str| {
            let mut out = std::collections::BTreeMap::new();
            for f in &track.fields {
                *out.entry(name(f).to_owned()).or_insert(0) += 1;
            }
            out
        };
        let mean = |pick: &dyn Fn(&TrackedField) -> bool| {
            let v: Vec<f64> = track
                .fields
                .iter()
                .filter(|f| pick(f))
                .map(|f| f.position_spread_mm)
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Self {
            fields: track.fields.len(),
            em: count(&|f| f.em.name()),
            image: count(&|f| f.image.name()),
            roll: count(&|f| f.roll.name()),
            lost: track.fields.iter().filter(|f| f.lost).count(),
            restarts: track.fields.iter().filter(|f| f.restarted).count(),
            spread_with_em_mm: mean(&|f| f.em == EmUse::Used),
            spread_without_em_mm: mean(&|f| f.em != EmUse::Used),
            filter_ms_per_field: track.ms_per_field,
        }
    }
}

/// `report.json` of a track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingReport {
    pub video: String,
    pub frames: usize,
    pub fields: usize,
    pub em_to_ct: EmToCtReport,
    pub b1_calibration: String,
    pub tracker: TrackerSettings,
    pub track: TrackSummary,
    /// The whole run's wall time per field, registration included, ms.
    pub ms_per_field: f64,
    /// `phantom ground truth`, or `null` where there is no truth.
    pub measured_against: Option<String>,
    /// Every mode on the fields every mode has a pose of: (b)–(e), (f), its product and the EM-only smoother.
    pub modes: Vec<ModeSummary>,
    /// Each mode through each run of faults (with truth).
    pub recoveries: Vec<FaultRecovery>,
}

impl TrackingReport {
    /// The report of `track` through `registration` of `video`, with the fields' errors where there is truth;
    /// `started` is when the whole run (registration included) began.
    pub fn of(
        video: &str,
        registration: &VideoRegistration,
        track: &CameraTrack,
        em_to_ct: EmToCtReport,
        tracker: TrackerSettings,
        started: std::time::Instant,
        errors: &[FieldError],
    ) -> Self {
        let fields = registration.fields.len();
        Self {
            video: video.to_owned(),
            frames: registration.frame_count(),
            fields,
            em_to_ct,
            b1_calibration: registration.b1_calibration.clone(),
            tracker,
            track: TrackSummary::of(track),
            ms_per_field: 1e3 * started.elapsed().as_secs_f64() / fields.max(1) as f64,
            measured_against: (!errors.is_empty()).then(|| "phantom ground truth".to_owned()),
            modes: crate::evaluation::summarise(registration, errors),
            recoveries: crate::evaluation::fault_recoveries(registration, errors),
        }
    }
}

impl VersionedJson for TrackingReport {
    const FORMAT: &'static str = "carina-tracking-report";
    const VERSION: u32 = 1;
}

/// What a track writes: `poses.csv`, `modes.csv`, `report.json`, the figures, and with truth `field_errors.csv`.
pub fn tracking_files(
    track: &CameraTrack,
    registration: &VideoRegistration,
    report: &TrackingReport,
    errors: &[FieldError],
    figures: Vec<(String, String)>,
) -> Vec<OutputFile> {
    let mut files = vec![
        OutputFile {
            name: "poses.csv".into(),
            role: OutputRole::Poses,
            media_type: "text/csv",
            bytes: write_track_csv(track).into_bytes(),
        },
        OutputFile {
            name: "modes.csv".into(),
            role: OutputRole::Poses,
            media_type: "text/csv",
            bytes: write_poses_csv(&pose_rows(registration)).into_bytes(),
        },
        OutputFile {
            name: "report.json".into(),
            role: OutputRole::Report,
            media_type: "application/json",
            bytes: report.to_json(),
        },
    ];
    if !errors.is_empty() {
        files.push(OutputFile {
            name: "field_errors.csv".into(),
            role: OutputRole::Poses,
            media_type: "text/csv",
            bytes: write_field_errors_csv(errors).into_bytes(),
        });
    }
    for (name, svg) in figures {
        files.push(OutputFile {
            name,
            role: OutputRole::Report,
            media_type: "image/svg+xml",
            bytes: svg.into_bytes(),
        });
    }
    files
}

/// The track's fields as rows of mode f beside the registration's (with their spread and what they used), for
/// the store.
pub fn tracked_pose_rows(
    track: &CameraTrack,
    registration: &VideoRegistration,
) -> Vec<super::RegisteredPose> {
    let by_field: std::collections::BTreeMap<
        (usize, &str),
        &crate::registration::FieldRegistration,
    > = registration
        .fields
        .iter()
        .map(|f| ((f.frame, f.field.name()), f))
        .collect();
    track
        .fields
        .iter()
        .map(|t| {
            let field = by_field.get(&(t.frame, t.field.name()));
            let fused = field.and_then(|f| f.pose(crate::registration::Mode::Fused));
            super::RegisteredPose {
                frame: t.frame,
                field: t.field,
                time_s: t.time_s,
                mode: crate::registration::Mode::Fused,
                camera_to_ct: Some(t.pose),
                roll_deg: t.roll_deg,
                similarity: fused.and_then(|p| p.similarity),
                quality: field.and_then(|f| f.quality.map(|q| q.score)),
                status: fused.map_or("registered", |p| p.status.name()).to_owned(),
                refusal: field
                    .and_then(|f| f.quality.and_then(|q| q.refusal))
                    .map(|r| r.name().to_owned()),
                b1: field.map_or(0.0, |f| f.b1),
                spread: Some(super::PoseSpread {
                    position_mm: t.position_spread_mm,
                    direction_deg: t.direction_spread_deg,
                    roll_sd_deg: t.roll_sd_deg,
                    used: format!(
                        "em={};image={};roll={}",
                        t.em.name(),
                        t.image.name(),
                        t.roll.name()
                    ),
                }),
            }
        })
        .collect()
}
