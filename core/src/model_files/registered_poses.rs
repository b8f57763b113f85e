//! `poses.csv` of a video registration: one row per video field and mode, the camera's pose in the CT (LPS mm,
//! OpenCV camera axes: x right, y down, z along the view), the roll recovered, the similarity reached and the
//! field's quality; and `report.json` (format `carina-registration-report`), the run's figures per mode.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::EmToCtReport;
use super::VersionedJson;
use super::{OutputFile, OutputRole};
use crate::error::FormatError;
use crate::evaluation::{FieldError, ModeSummary};
use crate::registration::{FieldParity, Mode, VideoRegistration};

/// The file's header line.
pub const POSES_HEADER: &str =
    "frame,field,time_s,mode,x,y,z,qw,qx,qy,qz,roll_deg,similarity,quality,status,refusal,b1";

/// One row of `poses.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisteredPose {
    pub frame: usize,
    pub field: FieldParity,
    pub time_s: f64,
    pub mode: Mode,
    /// Absent where the field had no EM sample.
    pub camera_to_ct: Option<Isometry3<f64>>,
    pub roll_deg: f64,
    pub similarity: Option<f64>,
    /// The field's quality score, 0 to 1, where the image was looked at.
    pub quality: Option<f64>,
    /// `registered`, `no_tracker`, `refused` or `roll_unobservable`.
    pub status: String,
    pub refusal: Option<String>,
    pub b1: f64,
    /// A tracker's spread and what it used (mode f), where a tracker made the pose; `poses.csv` of a
    /// registration has none (a track's own `poses.csv` carries them).
    pub spread: Option<PoseSpread>,
}

/// How sure a tracker is of a pose, and which measurements it used.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSpread {
    pub position_mm: f64,
    pub direction_deg: f64,
    pub roll_sd_deg: f64,
    /// `em=…;image=…;roll=…`.
    pub used: String,
}

fn optional(value: Option<f64>, precision: usize) -> String {
    value.map_or(String::new(), |v| format!("{v:.precision$}"))
}

/// Every field's poses as rows, field by field, modes in order.
pub fn pose_rows(registration: &VideoRegistration) -> Vec<RegisteredPose> {
    registration
        .fields
        .iter()
        .flat_map(|f| {
            f.poses.iter().map(move |p| RegisteredPose {
                frame: f.frame,
                field: f.field,
                time_s: f.time_s,
                mode: p.mode,
                camera_to_ct: p.pose,
                roll_deg: p.roll_deg,
                similarity: p.similarity,
                quality: f.quality.map(|q| q.score),
                status: p.status.name().into(),
                refusal: f
                    .quality
                    .and_then(|q| q.refusal)
                    .map(|r| r.name().to_owned()),
                b1: f.b1,
                spread: None,
            })
        })
        .collect()
}

impl RegisteredPose {
    /// The row (no line end).
    pub fn to_csv_row(&self) -> String {
        let pose = match &self.camera_to_ct {
            Some(p) => {
                let (t, q) = (p.translation.vector, p.rotation);
                format!(
                    "{:.4},{:.4},{:.4},{:.7},{:.7},{:.7},{:.7}",
                    t.x, t.y, t.z, q.w, q.i, q.j, q.k
                )
            }
            None => ",,,,,,".into(),
        };
        format!(
            "{},{},{:.4},{},{pose},{:.3},{},{},{},{},{:.5}",
            self.frame,
            self.field.name(),
            self.time_s,
            self.mode.name(),
            self.roll_deg,
            optional(self.similarity, 5),
            optional(self.quality, 4),
            self.status,
            self.refusal.as_deref().unwrap_or(""),
            self.b1
        )
    }
}

/// The whole file.
pub fn write_poses_csv(rows: &[RegisteredPose]) -> String {
    let mut out = format!("{POSES_HEADER}\n");
    for row in rows {
        out.push_str(&row.to_csv_row());
        out.push('\n');
    }
    out
}

/// Reads `poses.csv`.
pub fn read_poses_csv(path: &Path) -> Result<Vec<RegisteredPose>, FormatError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(&file, e))?;
    parse_poses_csv(&file, &text)
}

pub fn parse_poses_csv(file: &str, text: &str) -> Result<Vec<RegisteredPose>, FormatError> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(POSES_HEADER) {
        return Err(FormatError::new(
            file,
            format!("is not a carina poses.csv: its first line is not `{POSES_HEADER}`"),
        ));
    }
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let line_no = n + 2;
        let bad = |what: &str| FormatError::new(file, format!("line {line_no}: {what}"));
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != 17 {
            return Err(bad(&format!("{} columns, not 17", cells.len())));
        }
        let number = |k: usize, name: &str| {
            cells[k]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(&format!("{name} {:?} is not a number", cells[k])))
        };
        let maybe = |k: usize, name: &str| {
            if cells[k].is_empty() {
                Ok(None)
            } else {
                number(k, name).map(Some)
            }
        };
        let pose = if cells[4].is_empty() {
            None
        } else {
            let v: Vec<f64> = (4..11)
                .map(|k| number(k, "pose"))
                .collect::<Result<_, _>>()?;
            Some(Isometry3::from_parts(
                Translation3::new(v[0], v[1], v[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[4], v[5], v[6])),
            ))
        };
        rows.push(RegisteredPose {
            frame: cells[0]
                .parse()
                .map_err(|_| bad(&format!("frame {:?} is not a whole number", cells[0])))?,
            field: FieldParity::parse(cells[1])
                .ok_or_else(|| bad(&format!("field {:?} is not top, bottom or whole", cells[1])))?,
            time_s: number(2, "time_s")?,
            mode: Mode::parse(cells[3]).ok_or_else(|| {
                bad(&format!(
                    "mode {:?} is not a mode (b, c, d, e, f, f_product, em_smoother)",
                    cells[3]
                ))
            })?,
            camera_to_ct: pose,
            roll_deg: number(11, "roll_deg")?,
            similarity: maybe(12, "similarity")?,
            quality: maybe(13, "quality")?,
            status: cells[14].to_owned(),
            refusal: (!cells[15].is_empty()).then(|| cells[15].to_owned()),
            b1: number(16, "b1")?,
            spread: None,
        });
    }
    Ok(rows)
}

/// `report.json` of a registration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegistrationReport {
    pub video: String,
    pub frames: usize,
    pub fields: usize,
    pub em_to_ct: EmToCtReport,
    /// How b₁ was found from the reference sensor.
    pub b1_calibration: String,
    /// The wall time of the run per field, all cores, ms.
    pub ms_per_field: f64,
    /// What the figures are measured against (`phantom ground truth`), or `null` where there is no truth.
    pub measured_against: Option<String>,
    /// Per mode, in order.
    pub modes: Vec<ModeSummary>,
    /// Fields refused by the image, by reason.
    pub refusals: BTreeMap<String, usize>,
}

impl VersionedJson for RegistrationReport {
    const FORMAT: &'static str = "carina-registration-report";
    const VERSION: u32 = 1;
}

impl RegistrationReport {
    /// The report of `registration` of `video`, with the fields' errors where there is truth.
    pub fn of(
        video: &str,
        registration: &VideoRegistration,
        em_to_ct: EmToCtReport,
        errors: &[FieldError],
    ) -> Self {
        Self {
            video: video.to_owned(),
            frames: registration.frame_count(),
            fields: registration.fields.len(),
            em_to_ct,
            b1_calibration: registration.b1_calibration.clone(),
            ms_per_field: registration.ms_per_field,
            measured_against: (!errors.is_empty()).then(|| "phantom ground truth".to_owned()),
            modes: crate::evaluation::summarise(registration, errors),
            refusals: crate::registration::video_registration::refusals(registration)
                .into_iter()
                .map(|(k, v)| (k.to_owned(), v))
                .collect(),
        }
    }
}

/// The per-field errors against the truth as CSV (`field_errors.csv`).
pub fn write_field_errors_csv(errors: &[FieldError]) -> String {
    let mut out = String::from("frame,field,mode,status,damaged,em_flagged,position_mm,position_airway_mm,direction_deg,direction_airway_deg,roll_deg,inside_lumen,similarity,roll_contrast\n");
    for e in errors {
        out.push_str(&format!(
            "{},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.3},{},{},{}\n",
            e.frame,
            e.field,
            e.mode,
            e.status,
            e.damaged,
            e.em_flagged,
            e.position_mm,
            e.position_airway_mm,
            e.direction_deg,
            e.direction_airway_deg,
            e.roll_deg,
            e.inside_lumen,
            optional(e.similarity, 5),
            optional(e.roll_contrast, 5)
        ));
    }
    out
}

/// What a registration writes: `poses.csv`, `report.json` and, with truth, `field_errors.csv`.
pub fn registration_files(
    registration: &VideoRegistration,
    report: &RegistrationReport,
    errors: &[FieldError],
) -> Vec<OutputFile> {
    let mut files = vec![
        OutputFile {
            name: "poses.csv".into(),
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
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_read_back_as_written_and_bad_rows_are_named() {
        let rows = vec![
            RegisteredPose {
                frame: 3,
                field: FieldParity::Bottom,
                time_s: 0.14,
                mode: Mode::Refined,
                camera_to_ct: Some(Isometry3::from_parts(
                    Translation3::new(1.5, -2.25, 100.125),
                    UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
                )),
                roll_deg: -12.5,
                similarity: Some(0.81234),
                quality: Some(0.75),
                status: "registered".into(),
                refusal: None,
                b1: -0.5,
                spread: None,
            },
            RegisteredPose {
                frame: 4,
                field: FieldParity::Top,
                time_s: 0.16,
                mode: Mode::Em,
                camera_to_ct: None,
                roll_deg: 0.0,
                similarity: None,
                quality: None,
                status: "no_tracker".into(),
                refusal: Some("blurred".into()),
                b1: 0.0,
                spread: None,
            },
        ];
        let text = write_poses_csv(&rows);
        let back = parse_poses_csv("poses.csv", &text).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1], rows[1]);
        let (a, b) = (back[0].camera_to_ct.unwrap(), rows[0].camera_to_ct.unwrap());
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-4);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-6);
        let broken = text.replace(",e,", ",z,");
        let e = parse_poses_csv("poses.csv", &broken).unwrap_err();
        assert!(
            e.to_string().contains("line 2") && e.to_string().contains("mode"),
            "{e}"
        );
        assert!(parse_poses_csv("poses.csv", "frame,x\n").is_err());
    }
}
