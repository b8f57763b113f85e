/// A file that could not be read or written: which file, and what is wrong with it, in words a person can act on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {problem}")]
pub struct FormatError {
    pub file: String,
    pub problem: String,
}

impl FormatError {
    pub fn new(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            problem: problem.into(),
        }
    }

    pub fn io(file: impl Into<String>, e: std::io::Error) -> Self {
        Self::new(file, format!("cannot be read: {e}"))
    }
}

/// Bounds every reader checks before it allocates: sizes declared in a header are compared with these and with
/// the bytes actually present, so a 2 GB claim in a 1 kB file is an error, not an out-of-memory abort.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    /// Largest number of voxels in one volume.
    pub max_voxels: u64,
    /// Largest number of bytes a reader will inflate from a compressed stream.
    pub max_decompressed_bytes: u64,
}

impl Default for ReadLimits {
    fn default() -> Self {
        Self {
            max_voxels: 1 << 30,
            max_decompressed_bytes: 8 << 30,
        }
    }
}
