//! Typed writers and readers of the files carina writes for others to read back: the shape model and its
//! deformation basis, the reports of the airway stages and of the model, the phantom's manifest. Each JSON file
//! carries a `format` and a `version`; a reader refuses a file of another format or version with an error that
//! names both, rather than misreading it.

pub mod airway_report;
pub mod deformation_file;
pub mod model_report;
pub mod output_files;
pub mod phantom_manifest;
pub mod shape_model_file;

pub use airway_report::{AirwayReport, ControlPointsReport};
pub use deformation_file::DeformationFile;
pub use model_report::ModelReport;
pub use output_files::{OutputFile, OutputRole};
pub use phantom_manifest::PhantomManifest;
pub use shape_model_file::{DeformationLayout, ShapeModelFile};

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
