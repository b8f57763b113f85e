//! EM tracking logs: every tracker's file becomes one [`TrackingLog`].

mod ndi_csv;
mod plain_csv;
mod plus_sequence;
mod time_alignment;
mod tracking_log;

pub use ndi_csv::read_ndi_csv;
pub use plain_csv::{read_plain_csv, write_plain_csv};
pub use plus_sequence::{read_plus_sequence, write_plus_sequence};
pub use time_alignment::{resample, Alignment};
pub use tracking_log::{Dof, Sample, SampleStatus, Tool, TrackingLog};

/// Reads a tracking log of any supported format, recognised by content.
pub fn read_tracking_log(path: &std::path::Path) -> Result<TrackingLog, crate::FormatError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| crate::FormatError::io(&file, e))?;
    read_tracking_log_bytes(&file, &bytes)
}

pub fn read_tracking_log_bytes(
    file: &str,
    bytes: &[u8],
) -> Result<TrackingLog, crate::FormatError> {
    if crate::formats::metaimage::sniff(bytes) || bytes.starts_with(b"NRRD") {
        return read_plus_sequence(file, bytes);
    }
    let text = std::str::from_utf8(bytes).map_err(|_| {
        crate::FormatError::new(
            file,
            "is neither a PLUS sequence nor a text CSV tracking log",
        )
    })?;
    if text.trim_start().starts_with(plain_csv::HEADER) {
        return read_plain_csv(file, text);
    }
    read_ndi_csv(file, text)
}
