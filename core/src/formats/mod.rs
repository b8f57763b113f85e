//! Readers and writers of the file formats carina meets: each reader follows its specification, accepts what
//! real devices write, and rejects what is broken with a [`FormatError`](crate::FormatError) naming the file.

pub mod dicom;
mod dicom_lengths;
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

/// The number of voxels (or volumes) `sizes` declare; `u64::MAX`, over any limit, when the product overflows.
pub(crate) fn declared_count(sizes: impl IntoIterator<Item = u64>) -> u64 {
    sizes
        .into_iter()
        .try_fold(1u64, |acc, n| acc.checked_mul(n))
        .unwrap_or(u64::MAX)
}

pub(crate) fn file_label(path: &std::path::Path) -> String {
    path.display().to_string()
}

/// Reads a CT volume from a file, recognising the format by its content, not its name.
pub fn read_volume(
    path: &std::path::Path,
    limits: &crate::error::ReadLimits,
) -> Result<VolumeFile, crate::FormatError> {
    let file = file_label(path);
    let mut head = Vec::new();
    if path.is_dir() {
        return dicom::read_series(path, limits);
    }
    std::fs::File::open(path)
        .and_then(|f| std::io::Read::read_to_end(&mut std::io::Read::take(f, 4096), &mut head))
        .map_err(|e| crate::FormatError::io(&file, e))?;
    if head.starts_with(b"PK\x03\x04") {
        return dicom::read_series(path, limits);
    }
    match detect_volume(&head) {
        Some(VolumeFormat::Dicom) => dicom::read_series(path, limits),
        Some(VolumeFormat::Nifti) => nifti::read(
            path,
            &nifti::NiftiOptions {
                limits: *limits,
                ..Default::default()
            },
        ),
        Some(VolumeFormat::MetaImage) => metaimage::read(path, limits),
        Some(VolumeFormat::Nrrd) => nrrd::read(path, limits),
        None => Err(crate::FormatError::new(
            file,
            "is not a CT volume carina reads (DICOM, NIfTI-1/2, MetaImage, NRRD; gzip-compressed or not)",
        )),
    }
}

/// Reads a CT volume held in memory (an upload); detached data files cannot be followed.
pub fn read_volume_bytes(
    file: &str,
    bytes: &[u8],
    limits: &crate::error::ReadLimits,
) -> Result<VolumeFile, crate::FormatError> {
    if bytes.starts_with(b"PK\x03\x04") {
        return dicom::read_series_bytes(file, bytes.to_vec(), limits);
    }
    match detect_volume(bytes) {
        Some(VolumeFormat::Dicom) => dicom::read_series_bytes(file, bytes.to_vec(), limits),
        Some(VolumeFormat::Nifti) => nifti::read_bytes(
            file,
            bytes,
            &nifti::NiftiOptions {
                limits: *limits,
                ..Default::default()
            },
        ),
        Some(VolumeFormat::MetaImage) => metaimage::read_bytes(file, bytes, limits),
        Some(VolumeFormat::Nrrd) => nrrd::read_bytes(file, bytes, limits),
        None => Err(crate::FormatError::new(
            file,
            "is not a CT volume carina reads (DICOM, NIfTI-1/2, MetaImage, NRRD; gzip-compressed or not)",
        )),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VolumeFormat {
    Dicom,
    Nifti,
    MetaImage,
    Nrrd,
}

/// Recognises a volume format from the first bytes of a file.
pub fn detect_volume(head: &[u8]) -> Option<VolumeFormat> {
    if dicom::sniff(head) {
        Some(VolumeFormat::Dicom)
    } else if nrrd::sniff(head) {
        Some(VolumeFormat::Nrrd)
    } else if nifti::sniff(head) {
        Some(VolumeFormat::Nifti)
    } else if metaimage::sniff(head) {
        Some(VolumeFormat::MetaImage)
    } else {
        None
    }
}
