//! EM tracker logs (the sensor's record, not camera tracking): every tracker's file becomes one [`TrackingLog`].

mod ndi_csv;
mod plain_csv;
mod plus_sequence;
mod time_alignment;
mod tracking_log;

pub use ndi_csv::{read_ndi_csv, write_ndi_track_csv};
pub use plain_csv::{read_plain_csv, write_plain_csv};
pub use plus_sequence::{
    plus_matrix, read_plus_sequence, write_plus_frames, write_plus_sequence, PlusFrame,
};
pub use time_alignment::{resample, starting_together, Alignment};
pub use tracking_log::{Dof, Sample, SampleStatus, Tool, TrackingLog};

/// Reads a tracking log of any supported format, recognised by content.
pub fn read_tracking_log(path: &std::path::Path) -> Result<TrackingLog, crate::FormatError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| crate::FormatError::io(&file, e))?;
    read_tracking_log_bytes(&file, &bytes)
}

/// Whether the first bytes of a file (a MiB is plenty) are a PLUS sequence, in MetaImage or NRRD form, rather
/// than an image of the same format.
pub fn is_plus_sequence(head: &[u8]) -> bool {
    let metaimage = crate::formats::metaimage::sniff(head);
    if !metaimage && !head.starts_with(b"NRRD") {
        return false;
    }
    if metaimage {
        if let Ok(header) = crate::formats::metaimage::parse_header("", head) {
            return header.is_sequence();
        }
    }
    // A long PLUS header may not fit in `head`; its first frame field does.
    head.windows(9)
        .any(|w| w.eq_ignore_ascii_case(b"Seq_Frame"))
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
