//! The words of a lab's data: projects, subjects, sessions, assets and jobs, as validated types.
//! Anything that reaches the store has passed through one of these constructors.

/// Deserialising a newtype (a request body, a stored row) goes through its `parse`, like every other way in; it
/// serialises as the string it holds.
macro_rules! parsed_from_string {
    ($($name:ident),* $(,)?) => {$(
        impl TryFrom<String> for $name {
            type Error = $crate::domain::Invalid;
            fn try_from(raw: String) -> Result<Self, $crate::domain::Invalid> {
                Self::parse(&raw)
            }
        }

        impl From<$name> for String {
            fn from(value: $name) -> String {
                value.0.to_string()
            }
        }
    )*};
}

/// Text newtypes print as the text they hold, and compare equal to it.
macro_rules! displayed_as_text {
    ($($name:ident),* $(,)?) => {$(
        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl PartialEq<&str> for $name {
            fn eq(&self, other: &&str) -> bool {
                self.0 == *other
            }
        }
    )*};
}

/// Kinds, states and digests compare equal to their text.
macro_rules! equal_to_text {
    ($($name:ident),* $(,)?) => {$(
        impl PartialEq<&str> for $name {
            fn eq(&self, other: &&str) -> bool {
                self.as_str() == *other
            }
        }
    )*};
}

mod asset;
mod frame_label;
mod ids;
mod job;
mod role;
mod tag;
mod text;

pub use asset::{AssetKind, FileName, MediaType, Sha256};
pub use frame_label::{Judgement, RejectReason, Verdict};
pub use ids::{
    AssetId, JobId, ProjectId, SessionId, SubjectId, TokenId, UploadId, UserId, VersionId,
};
pub use job::{JobKind, JobState};
pub use role::ProjectRole;
pub use tag::Tag;
pub use text::{is_bidi_control, quoted, Description, Label, Name, UserName};

/// Why a value was refused; `field` names what the client sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct Invalid {
    pub field: &'static str,
    pub reason: String,
}

impl Invalid {
    pub fn new(field: &'static str, reason: impl Into<String>) -> Self {
        Self {
            field,
            reason: reason.into(),
        }
    }
}

/// Milliseconds since the Unix epoch, UTC: the one time representation both databases share.
pub fn now_ms() -> i64 {
    chrono::Utc::now().timestamp_millis()
}

/// RFC 3339 with millisecond precision, as the API shows times.
pub fn rfc3339(ms: i64) -> String {
    chrono::DateTime::from_timestamp_millis(ms)
        .unwrap_or_default()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}
