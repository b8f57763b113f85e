//! A job's current labels as the files others train and test trackers on (`carina_core`'s `labels.csv` and
//! PLUS sequence): each label joined to the pose it judged, the pose turned to the reviewer's roll where they
//! corrected it. Cleared labels are no labels and are left out.

use std::collections::HashMap;

use carina_core::model_files::{LabelVerdict, LabelledPose};
use carina_core::registration::{FieldParity, Mode};

use crate::domain::Verdict;
use crate::store::{FrameLabel, RegisteredPose};

/// The labels, in time order and by rater, with their poses.
pub fn labelled_poses(labels: &[FrameLabel], poses: &[RegisteredPose]) -> Vec<LabelledPose> {
    let tracked: HashMap<(i64, FieldParity, Mode), &RegisteredPose> = poses
        .iter()
        .map(|p| ((p.frame as i64, p.field, p.mode), p))
        .collect();
    let mut rows: Vec<LabelledPose> = labels
        .iter()
        .filter_map(|label| {
            let verdict = match label.judgement.verdict {
                Verdict::Accept => LabelVerdict::Accept,
                Verdict::Correct => LabelVerdict::Correct,
                Verdict::Reject => LabelVerdict::Reject,
                Verdict::Clear => return None,
            };
            // A label is only ever made of a stored pose, and poses are never removed from a job.
            let pose = tracked.get(&(label.frame, label.field, label.mode))?;
            let roll_deg = label.judgement.roll_deg.unwrap_or(pose.roll_deg);
            Some(LabelledPose {
                frame: pose.frame,
                field: label.field,
                time_s: pose.time_s,
                mode: label.mode,
                rater: label.rater.as_str().to_owned(),
                verdict,
                version: label.version,
                labelled_at_ms: label.at,
                tracked_roll_deg: pose.roll_deg,
                roll_deg,
                camera_to_ct: pose
                    .camera_to_ct
                    .map(|p| LabelledPose::corrected_pose(&p, pose.roll_deg, roll_deg)),
                reasons: label
                    .judgement
                    .reasons
                    .iter()
                    .map(|r| r.as_str().to_owned())
                    .collect(),
                note: label.judgement.note.clone(),
            })
        })
        .collect();
    // In the video's time order (a frame's top field before its bottom one), raters by name.
    rows.sort_by(|a, b| {
        a.time_s
            .total_cmp(&b.time_s)
            .then_with(|| a.rater.cmp(&b.rater))
    });
    rows
}
