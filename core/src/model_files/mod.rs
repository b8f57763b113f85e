//! Typed writers and readers of the files carina writes for others to read back: the shape model and its
//! deformation basis, the reports of the airway stages and of the model, the phantom's manifest, the fiducials of
//! an EM ↔ CT registration, learned dynamics, the reviewers' labels. Each JSON file
//! carries a `format` and a `version`; a reader refuses a file of another format or version with an error that
//! names both, rather than misreading it.

pub mod airway_report;
pub mod deformation_file;
pub mod dynamics_file;
pub mod em_to_ct;
pub mod fiducial_registration;
pub mod field_truth;
pub mod labelled_poses;
pub mod model_report;
pub mod output_files;
pub mod phantom_manifest;
pub mod registered_poses;
pub mod shape_model_file;
pub mod tracked_poses;

pub use airway_report::{AirwayReport, ControlPointsReport};
pub use deformation_file::DeformationFile;
pub use dynamics_file::{DynamicsFile, HeldOut, OscillatorReading, TrainingSummary};
pub use em_to_ct::{register_em_to_ct, EmToCt, EmToCtError, EmToCtReport, TrackedTip};
pub use fiducial_registration::{rigid_transform, Fiducial, FiducialRegistration};
pub use field_truth::{read_field_truth, FieldTruth, FIELD_TRUTH_HEADER};
pub use labelled_poses::{
    parse_labels_csv, write_labels_csv, write_labels_plus_sequence, LabelVerdict, LabelledPose,
    LABELS_HEADER,
};
pub use model_report::ModelReport;
pub use output_files::{OutputFile, OutputRole};
pub use phantom_manifest::PhantomManifest;
pub use registered_poses::{
    parse_poses_csv, pose_rows, read_poses_csv, registration_files, write_poses_csv, PoseSpread,
    RegisteredPose, RegistrationReport,
};
pub use shape_model_file::{DeformationLayout, ShapeModelFile};
pub use tracked_poses::{
    parse_track_csv, read_track_csv, tracked_pose_rows, tracking_files, write_track_csv,
    TrackSummary, TrackerSettings, TrackingReport, TRACK_HEADER,
};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{FormatError, FormatErrorKind};

/// A JSON file of carina's with a fixed `format` name and `version`.
pub trait VersionedJson: Serialize + DeserializeOwned {
    const FORMAT: &'static str;
    const VERSION: u32;

    /// The file's bytes: the struct's fields with `format` and `version` beside them, pretty-printed.
    fn to_json(&self) -> Vec<u8> {
        let mut value = serde_json::to_value(self).unwrap_or(serde_json::Value::Null);
        if let Some(object) = value.as_object_mut() {
            object.insert("format".into(), Self::FORMAT.into());
            object.insert("version".into(), Self::VERSION.into());
        }
        serde_json::to_vec_pretty(&value).unwrap_or_default()
    }

    /// Reads the file named `file` (for errors) from its bytes, checking its format and version first.
    fn from_json(file: &str, bytes: &[u8]) -> Result<Self, FormatError> {
        let mut value: serde_json::Value = serde_json::from_slice(bytes)
            .map_err(|e| FormatError::new(file, format!("is not JSON: {e}")))?;
        let Some(object) = value.as_object_mut() else {
            return Err(FormatError::new(
                file,
                format!("is not a {} file: not a JSON object", Self::FORMAT),
            ));
        };
        let wrong =
            |problem: String| FormatError::of_kind(FormatErrorKind::WrongVersion, file, problem);
        match object.remove("format") {
            Some(serde_json::Value::String(f)) if f == Self::FORMAT => {}
            Some(serde_json::Value::String(f)) => {
                return Err(wrong(format!("is a {f} file, not {}", Self::FORMAT)))
            }
            _ => {
                return Err(wrong(format!(
                    "has no `format` field: not a {} file",
                    Self::FORMAT
                )))
            }
        }
        match object.remove("version").and_then(|v| v.as_u64()) {
            Some(v) if v == u64::from(Self::VERSION) => {}
            Some(v) => {
                return Err(wrong(format!(
                    "is {} version {v}; this build of carina reads version {}",
                    Self::FORMAT,
                    Self::VERSION
                )))
            }
            None => {
                return Err(wrong(format!(
                    "has no `version` field ({} files carry one)",
                    Self::FORMAT
                )))
            }
        }
        serde_json::from_value(value)
            .map_err(|e| FormatError::new(file, format!("is not a valid {}: {e}", Self::FORMAT)))
    }

    fn read(path: &std::path::Path) -> Result<Self, FormatError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| FormatError::io(&file, e))?;
        Self::from_json(&file, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shape_model::control_points::PointLabel;

    fn shape_model() -> ShapeModelFile {
        ShapeModelFile {
            coordinates: "CT LPS mm".into(),
            phases: vec![shape_model_file::PhaseShape {
                source: "a.nii.gz".into(),
                b: vec![1.25, -0.1],
            }],
            reference_phase: 0,
            points: 1,
            labels: vec![PointLabel {
                branch: 3,
                fraction: 0.5,
                ring: Some(2),
            }],
            mean: vec![1.0, 2.0, 3.0],
            modes: vec![vec![0.0, 0.6, 0.8]],
            variances: vec![4.0],
            explained: vec![1.0],
            reference_mesh: "reference_mesh.ply".into(),
            deformation: DeformationLayout {
                file: "deformation.bin".into(),
                vertices: 3,
                triangles: 1,
                modes: 1,
                b_sd: vec![2.0],
                layout: deformation_file::LAYOUT.into(),
            },
            rbf_centres: vec![0],
        }
    }

    #[test]
    fn a_file_reads_back_as_written_and_another_version_is_refused() {
        let file = shape_model();
        let bytes = file.to_json();
        assert_eq!(ShapeModelFile::from_json("m.json", &bytes).unwrap(), file);
        let mut value: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(value["format"], "carina-shape-model");
        value["version"] = 2.into();
        let err =
            ShapeModelFile::from_json("m.json", &serde_json::to_vec(&value).unwrap()).unwrap_err();
        assert_eq!(err.kind, FormatErrorKind::WrongVersion);
        assert!(
            err.to_string().contains("m.json")
                && err.to_string().contains("version 2")
                && err.to_string().contains("reads version 1"),
            "{err}"
        );
        value["version"] = 1.into();
        value["format"] = "carina-model-report".into();
        let err =
            ShapeModelFile::from_json("m.json", &serde_json::to_vec(&value).unwrap()).unwrap_err();
        assert_eq!(err.kind, FormatErrorKind::WrongVersion);
        assert!(
            err.problem
                .contains("carina-model-report file, not carina-shape-model"),
            "{err}"
        );
        value.as_object_mut().unwrap().remove("format");
        let err =
            ShapeModelFile::from_json("m.json", &serde_json::to_vec(&value).unwrap()).unwrap_err();
        assert!(err.problem.contains("no `format`"), "{err}");
        let err = ShapeModelFile::from_json(
            "m.json",
            b"{\"format\": \"carina-shape-model\", \"version\": 1}",
        )
        .unwrap_err();
        assert_eq!(err.kind, FormatErrorKind::Malformed);
        assert!(err.problem.contains("missing field"), "{err}");
        assert_eq!(
            ShapeModelFile::from_json("m.json", b"not json")
                .unwrap_err()
                .kind,
            FormatErrorKind::Malformed
        );
    }

    #[test]
    fn deformation_bin_reads_back_and_is_refused_when_it_does_not_fit() {
        let layout = shape_model().deformation;
        let file = DeformationFile {
            vertices: vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, -1.5]],
            offset: vec![[0.5, 0.0, 0.0]; 3],
            modes: vec![vec![[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.0, -1.0]]],
            triangles: vec![[0, 1, 2]],
        };
        let bytes = file.encode();
        assert_eq!(bytes.len(), 4 * (3 * 3 * 3 + 3));
        assert_eq!(
            DeformationFile::decode("d.bin", &bytes, &layout).unwrap(),
            file
        );
        let mesh = file.deform(&[2.0]);
        assert_eq!(mesh.vertices[1], nalgebra::Point3::new(10.5, 0.0, 4.0));
        let short =
            DeformationFile::decode("d.bin", &bytes[..bytes.len() - 4], &layout).unwrap_err();
        assert!(short.problem.contains("makes it 120 bytes"), "{short}");
        let mut bad = bytes.clone();
        let n = bad.len();
        bad[n - 4..].copy_from_slice(&7u32.to_le_bytes());
        let err = DeformationFile::decode("d.bin", &bad, &layout).unwrap_err();
        assert!(err.problem.contains("past the 3 vertices"), "{err}");
    }
}
