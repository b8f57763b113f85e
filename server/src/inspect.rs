//! `carina inspect PATH`: what a file is, as one JSON object on stdout; or the problem on stderr and exit 2.

use std::path::Path;

use carina_core::error::ReadLimits;
use carina_core::formats::{self, VolumeFile};
use serde_json::{json, Value};

/// The summary of a CT volume that `inspect` prints and uploads store in their metadata.
pub fn volume_summary(file: &VolumeFile) -> Value {
    let v = &file.volume;
    let d = v.direction();
    let (lo, hi) = v.value_range();
    json!({
        "kind": "ct_volume",
        "format": file.format,
        "dims": v.dims(),
        "spacing": v.spacing(),
        "origin": v.origin(),
        "direction": (0..3).flat_map(|r| (0..3).map(move |c| d[(r, c)])).collect::<Vec<f64>>(),
        "hu_range": [lo, hi],
        "warnings": file.warnings,
    })
}

pub fn inspect(path: &Path) -> Result<Value, carina_core::FormatError> {
    if path.is_dir() {
        return Err(carina_core::FormatError::new(
            path.display().to_string(),
            "is a folder; DICOM series are not read yet (NIfTI, MetaImage and NRRD files are)",
        ));
    }
    formats::read_volume(path, &ReadLimits::default()).map(|f| volume_summary(&f))
}
