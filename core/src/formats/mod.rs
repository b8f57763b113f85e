//! Readers and writers of the file formats carina meets: each reader follows its specification, accepts what
//! real devices write, and rejects what is broken with a [`FormatError`](crate::FormatError) naming the file.

pub mod metaimage;
pub mod nifti;
pub mod nrrd;
mod samples;

pub use samples::ElementType;

use crate::volume::CtVolume;

/// A volume as read from a file, with what the reader noticed and did about it.
#[derive(Debug, Clone)]
pub struct VolumeFile {
    pub volume: CtVolume,
    /// e.g. `nifti-1`, `nifti-2`, `metaimage`, `nrrd`.
    pub format: &'static str,
    pub warnings: Vec<String>,
}

/// Whether `bytes` start a gzip stream (RFC 1952).
pub(crate) fn is_gzip(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0x1f, 0x8b])
}

/// Reads at most `limit` bytes from `reader`, growing the buffer only as data arrives, so that a header's claim
/// never decides how much memory is taken before the bytes are there.
pub(crate) fn read_up_to<R: std::io::Read + ?Sized>(
    reader: &mut R,
    limit: u64,
) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut std::io::Read::take(reader, limit), &mut out)?;
    Ok(out)
}

pub(crate) fn file_label(path: &std::path::Path) -> String {
    path.display().to_string()
}
