//! The reviewers' ground truth of a tracked video, for training and testing trackers elsewhere: `labels.csv`
//! (every current label: the field, its rater and verdict, the tracker's roll and the label's, the labelled pose
//! and the reasons of a rejection) and a PLUS sequence of the accepted poses (`labels.seq.mha`: one frame per
//! accepted field, its camera-to-CT transform, `CameraToCTTransform`, at the field's video time).
//!
//! The labelled pose of an accepted field is the tracker's; of a corrected one, the tracker's turned about its
//! view axis to the reviewer's roll; a rejected field keeps the tracker's pose, as the negative example it is.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::em::{plus_matrix, write_plus_frames, PlusFrame};
use crate::error::FormatError;
use crate::registration::{rolled, wrap_degrees, FieldParity, Mode};

/// The CSV's columns.
pub const LABELS_HEADER: [&str; 19] = [
    "frame",
    "field",
    "time_s",
    "mode",
    "rater",
    "verdict",
    "version",
    "labelled_at_ms",
    "tracked_roll_deg",
    "roll_deg",
    "x",
    "y",
    "z",
    "qw",
    "qx",
    "qy",
    "qz",
    "reasons",
    "note",
];

/// What a reviewer said of a field (a cleared label is no label, and is not exported).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabelVerdict {
    Accept,
    Correct,
    Reject,
}

impl LabelVerdict {
    pub fn name(self) -> &'static str {
        match self {
            Self::Accept => "accept",
            Self::Correct => "correct",
            Self::Reject => "reject",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        [Self::Accept, Self::Correct, Self::Reject]
            .into_iter()
            .find(|v| v.name() == text)
    }
}

/// One current label of one field, with the pose it makes.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledPose {
    pub frame: usize,
    pub field: FieldParity,
    pub time_s: f64,
    pub mode: Mode,
    pub rater: String,
    pub verdict: LabelVerdict,
    /// The label's version (1 for a rater's first label of the field).
    pub version: i64,
    /// When the label was made, Unix milliseconds.
    pub labelled_at_ms: i64,
    /// The roll the tracker found, degrees in (−180°, 180°].
    pub tracked_roll_deg: f64,
    /// The roll the label gives: the reviewer's for a correction, the tracker's otherwise.
    pub roll_deg: f64,
    /// The labelled pose, camera (OpenCV axes) to CT, LPS mm; absent where the tracker had none.
    pub camera_to_ct: Option<Isometry3<f64>>,
    /// Why a field was rejected: blur, bubbles, specular, outside_airway, wrong_branch, other.
    pub reasons: Vec<String>,
    pub note: String,
}

impl LabelledPose {
    /// The label of a field whose tracked pose is `tracked` (at `tracked_roll_deg`): for a correction to
    /// `corrected_roll_deg`, the pose turned about its view axis by the difference.
    pub fn corrected_pose(
        tracked: &Isometry3<f64>,
        tracked_roll_deg: f64,
        corrected_roll_deg: f64,
    ) -> Isometry3<f64> {
        rolled(tracked, wrap_degrees(corrected_roll_deg - tracked_roll_deg))
    }

    /// Whether the label says the pose is right (as it was, or with its roll corrected).
    pub fn is_accepted(&self) -> bool {
        matches!(self.verdict, LabelVerdict::Accept | LabelVerdict::Correct)
    }
}

/// `labels.csv`: a header line and a row per label, quoted where a note needs it.
pub fn write_labels_csv(rows: &[LabelledPose]) -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    let _ = writer.write_record(LABELS_HEADER);
    for row in rows {
        let pose: Vec<String> = match &row.camera_to_ct {
            Some(p) => {
                let (t, q) = (p.translation.vector, p.rotation);
                [t.x, t.y, t.z]
                    .iter()
                    .map(|v| format!("{v:.4}"))
                    .chain([q.w, q.i, q.j, q.k].iter().map(|v| format!("{v:.7}")))
                    .collect()
            }
            None => vec![String::new(); 7],
        };
        let mut record = vec![
            row.frame.to_string(),
            row.field.name().to_owned(),
            format!("{:.4}", row.time_s),
            row.mode.name().to_owned(),
            row.rater.clone(),
            row.verdict.name().to_owned(),
            row.version.to_string(),
            row.labelled_at_ms.to_string(),
            format!("{:.3}", row.tracked_roll_deg),
            format!("{:.3}", row.roll_deg),
        ];
        record.extend(pose);
        record.push(row.reasons.join(";"));
        record.push(row.note.clone());
        let _ = writer.write_record(&record);
    }
    String::from_utf8(writer.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// Reads `labels.csv` back.
pub fn parse_labels_csv(file: &str, text: &str) -> Result<Vec<LabelledPose>, FormatError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| FormatError::new(file, format!("has no header line: {e}")))?;
    if header.iter().ne(LABELS_HEADER.iter().copied()) {
        return Err(FormatError::new(
            file,
            format!(
                "is not a carina labels.csv: its first line is not `{}`",
                LABELS_HEADER.join(",")
            ),
        ));
    }
    let mut rows = Vec::new();
    for (n, record) in reader.records().enumerate() {
        let line_no = n + 2;
        let bad = |what: String| FormatError::new(file, format!("row {line_no}: {what}"));
        let record = record.map_err(|e| bad(e.to_string()))?;
        if record.len() != LABELS_HEADER.len() {
            return Err(bad(format!(
                "{} columns, not {}",
                record.len(),
                LABELS_HEADER.len()
            )));
        }
        let cell = |k: usize| record.get(k).unwrap_or("");
        let number = |k: usize| {
            cell(k)
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    bad(format!(
                        "{} {:?} is not a number",
                        LABELS_HEADER[k],
                        cell(k)
                    ))
                })
        };
        let whole = |k: usize| {
            cell(k).parse::<i64>().map_err(|_| {
                bad(format!(
                    "{} {:?} is not a whole number",
                    LABELS_HEADER[k],
                    cell(k)
                ))
            })
        };
        let camera_to_ct = if cell(10).is_empty() {
            None
        } else {
            let v: Vec<f64> = (10..17).map(number).collect::<Result<_, _>>()?;
            Some(Isometry3::from_parts(
                Translation3::new(v[0], v[1], v[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[4], v[5], v[6])),
            ))
        };
        rows.push(LabelledPose {
            frame: usize::try_from(whole(0)?)
                .map_err(|_| bad(format!("frame {:?} is negative", cell(0))))?,
            field: FieldParity::parse(cell(1))
                .ok_or_else(|| bad(format!("field {:?} is not top, bottom or whole", cell(1))))?,
            time_s: number(2)?,
            mode: Mode::parse(cell(3))
                .ok_or_else(|| bad(format!("mode {:?} is not a mode", cell(3))))?,
            rater: cell(4).to_owned(),
            verdict: LabelVerdict::parse(cell(5)).ok_or_else(|| {
                bad(format!(
                    "verdict {:?} is not accept, correct or reject",
                    cell(5)
                ))
            })?,
            version: whole(6)?,
            labelled_at_ms: whole(7)?,
            tracked_roll_deg: number(8)?,
            roll_deg: number(9)?,
            camera_to_ct,
            reasons: cell(17)
                .split(';')
                .filter(|r| !r.is_empty())
                .map(str::to_owned)
                .collect(),
            note: cell(18).to_owned(),
        });
    }
    Ok(rows)
}

/// The accepted poses (as they were, or with the roll corrected) as a tracker-only PLUS sequence, in time order:
/// one frame per labelled field, its `CameraToCTTransform` (status OK), the video's `FrameNumber`, and the field,
/// rater and verdict as fields of their own.
pub fn write_labels_plus_sequence(rows: &[LabelledPose]) -> Vec<u8> {
    let mut accepted: Vec<&LabelledPose> = rows
        .iter()
        .filter(|r| r.is_accepted() && r.camera_to_ct.is_some())
        .collect();
    accepted.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    let frames: Vec<PlusFrame> = accepted
        .iter()
        .filter_map(|r| {
            let pose = r.camera_to_ct?;
            // PLUS field values are single words: a rater's name keeps its letters, digits, dots and dashes.
            let rater: String = r
                .rater
                .chars()
                .filter(|c| c.is_ascii_alphanumeric() || "._-".contains(*c))
                .collect();
            Some(PlusFrame {
                timestamp: r.time_s,
                fields: vec![
                    ("FrameNumber".into(), r.frame.to_string()),
                    ("ImageStatus".into(), "INVALID".into()),
                    (
                        "CameraToCTTransform".into(),
                        plus_matrix(&pose.rotation, &pose.translation.vector),
                    ),
                    ("CameraToCTTransformStatus".into(), "OK".into()),
                    ("VideoField".into(), r.field.name().into()),
                    ("Rater".into(), rater),
                    ("Verdict".into(), r.verdict.name().into()),
                    ("RollDeg".into(), format!("{:.3}", r.roll_deg)),
                ],
            })
        })
        .collect();
    write_plus_frames(&frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn label(frame: usize, verdict: LabelVerdict, note: &str) -> LabelledPose {
        let tracked = Isometry3::from_parts(
            Translation3::new(10.0 + frame as f64, -4.5, 120.25),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        let roll = if verdict == LabelVerdict::Correct {
            -170.0
        } else {
            12.5
        };
        LabelledPose {
            frame,
            field: FieldParity::Top,
            time_s: frame as f64 * 0.04,
            mode: Mode::Fused,
            rater: "dr. ana-maria".into(),
            verdict,
            version: 2,
            labelled_at_ms: 1_766_000_000_000,
            tracked_roll_deg: 12.5,
            roll_deg: roll,
            camera_to_ct: Some(LabelledPose::corrected_pose(&tracked, 12.5, roll)),
            reasons: if verdict == LabelVerdict::Reject {
                vec!["blur".into(), "other".into()]
            } else {
                vec![]
            },
            note: note.into(),
        }
    }

    #[test]
    fn a_correction_turns_the_pose_about_its_view_axis_only() {
        let tracked = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        // From 170° to −170° is a turn of 20°, not of −340°.
        let corrected = LabelledPose::corrected_pose(&tracked, 170.0, -170.0);
        assert_eq!(corrected.translation, tracked.translation);
        let view = |p: &Isometry3<f64>| p.rotation * Vector3::z();
        assert!((view(&corrected) - view(&tracked)).norm() < 1e-12);
        let turn = (tracked.rotation.inverse() * corrected.rotation).scaled_axis();
        assert!((turn - Vector3::z() * 20f64.to_radians()).norm() < 1e-12);
    }

    #[test]
    fn labels_csv_reads_back_with_quoted_notes() {
        let rows = vec![
            label(3, LabelVerdict::Accept, ""),
            label(4, LabelVerdict::Correct, "turned, by eye"),
            label(9, LabelVerdict::Reject, "a \"bubble\",\nthen fog"),
        ];
        let text = write_labels_csv(&rows);
        let back = parse_labels_csv("labels.csv", &text).unwrap();
        assert_eq!(back.len(), 3);
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(
                (a.frame, a.verdict, &a.rater, &a.reasons, &a.note),
                (b.frame, b.verdict, &b.rater, &b.reasons, &b.note)
            );
            assert!((a.roll_deg - b.roll_deg).abs() < 1e-3);
            let (pa, pb) = (a.camera_to_ct.unwrap(), b.camera_to_ct.unwrap());
            assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-4);
            assert!(pa.rotation.angle_to(&pb.rotation) < 1e-6);
        }
        let err = parse_labels_csv("x.csv", "frame,field\n1,top\n").unwrap_err();
        assert!(err.problem.contains("not a carina labels.csv"), "{err}");
        let broken = text.replacen(",accept,", ",maybe,", 1);
        let err = parse_labels_csv("labels.csv", &broken).unwrap_err();
        assert!(
            err.problem.contains("row 2") && err.problem.contains("maybe"),
            "{err}"
        );
    }

    #[test]
    fn the_plus_sequence_holds_the_accepted_poses_for_plus_readers() {
        let rows = vec![
            label(7, LabelVerdict::Correct, ""),
            label(3, LabelVerdict::Accept, ""),
            label(5, LabelVerdict::Reject, "fog"),
        ];
        let bytes = write_labels_plus_sequence(&rows);
        let text = String::from_utf8(bytes.clone()).unwrap();
        assert!(text.contains("DimSize = 0 0 2\n"), "{text}");
        assert!(text.contains("Seq_Frame0000_FrameNumber = 3\n"));
        assert!(text.contains("Seq_Frame0001_FrameNumber = 7\n"));
        assert!(text.contains("Seq_Frame0001_Rater = dr.ana-maria\n"));
        let log = crate::em::read_plus_sequence("labels.seq.mha", &bytes).unwrap();
        let camera = log
            .find_tool("CameraToCT")
            .expect("the camera's transforms");
        assert_eq!(camera.samples.len(), 2);
        for (sample, row) in camera.samples.iter().zip([&rows[1], &rows[0]]) {
            let pose = row.camera_to_ct.unwrap();
            assert!((sample.time - row.time_s).abs() < 1e-9);
            assert!((sample.position - pose.translation.vector).norm() < 1e-9);
            assert!(sample.rotation.angle_to(&pose.rotation) < 1e-9);
        }
    }
}
