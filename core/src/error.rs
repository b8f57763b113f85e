/// What kind of trouble a [`FormatError`] is, for callers that act on it (answer 413 rather than 422, fall back
/// to another reader, tell the user to install a tool); the message stays for people.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FormatErrorKind {
    /// The file could not be opened, read or written (the operating system said no).
    Unreadable,
    /// The content breaks its format's rules, is truncated, or contradicts itself.
    Malformed,
    /// A well-formed file in a variant carina does not read (a codec, an encoding, a dimensionality).
    Unsupported,
    /// The file declares or inflates to more than the read limits allow.
    OverLimit,
    /// The file or folder holds none of what was looked for (no DICOM files, no frames, no samples).
    Empty,
    /// A program the reader runs (ffmpeg, ffprobe) is not installed or could not be started.
    ToolMissing,
    /// A file carina wrote itself, of another format or version than this build reads.
    WrongVersion,
}

/// A file that could not be read or written: which file, and what is wrong with it, in words a person can act on.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {problem}")]
pub struct FormatError {
    pub kind: FormatErrorKind,
    pub file: String,
    pub problem: String,
}

impl FormatError {
    /// A malformed file; the other kinds have their own constructors or [`FormatError::of_kind`].
    pub fn new(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::of_kind(FormatErrorKind::Malformed, file, problem)
    }

    pub fn of_kind(
        kind: FormatErrorKind,
        file: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        Self {
            kind,
            file: file.into(),
            problem: problem.into(),
        }
    }

    pub fn io(file: impl Into<String>, e: std::io::Error) -> Self {
        Self::of_kind(
            FormatErrorKind::Unreadable,
            file,
            format!("cannot be read: {e}"),
        )
    }

    pub fn unsupported(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::of_kind(FormatErrorKind::Unsupported, file, problem)
    }

    pub fn over_limit(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::of_kind(FormatErrorKind::OverLimit, file, problem)
    }

    pub fn empty(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::of_kind(FormatErrorKind::Empty, file, problem)
    }

    /// The same problem about another file (a member of a zip named by the zip, an upload by its name).
    pub fn for_file(self, file: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            ..self
        }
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
