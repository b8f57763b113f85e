use std::fmt;

use serde::{Deserialize, Serialize};
use uuid::Uuid;

use super::Invalid;

macro_rules! entity_id {
    ($(#[$doc:meta])* $name:ident, $field:literal) => {
        $(#[$doc])*
        /// Time-ordered (UUIDv7), so that ordering by id is ordering by creation and pagination cursors are ids.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(Uuid);

        impl $name {
            pub fn generate() -> Self {
                Self(Uuid::now_v7())
            }

            pub fn parse(s: &str) -> Result<Self, Invalid> {
                Uuid::try_parse(s)
                    .map(Self)
                    .map_err(|_| Invalid::new($field, format!("{} is not a UUID", super::text::quoted(s))))
            }

            pub fn as_uuid(&self) -> Uuid {
                self.0
            }
        }

        parsed_from_string!($name);

        /// An id equals the text of the same UUID.
        impl PartialEq<&str> for $name {
            fn eq(&self, other: &&str) -> bool {
                Self::parse(other).is_ok_and(|id| id == *self)
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.as_hyphenated().fmt(f)
            }
        }
    };
}

entity_id!(ProjectId, "project_id");
entity_id!(SubjectId, "subject_id");
entity_id!(SessionId, "session_id");
entity_id!(AssetId, "asset_id");
entity_id!(JobId, "job_id");
entity_id!(UserId, "user_id");
entity_id!(TokenId, "token_id");
entity_id!(
    /// A resumable (tus) upload in progress.
    UploadId,
    "upload_id"
);
entity_id!(
    /// An immutable snapshot of a selection of a project's assets (a data set version).
    VersionId,
    "version_id"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_round_trip_and_reject_garbage() {
        let id = AssetId::generate();
        assert_eq!(AssetId::parse(&id.to_string()).unwrap(), id);
        let err = AssetId::parse("../etc/passwd").unwrap_err();
        assert_eq!(err.field, "asset_id");
    }

    #[test]
    fn ids_sort_by_creation() {
        let a = JobId::generate();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = JobId::generate();
        assert!(a < b);
        assert!(a.to_string() < b.to_string());
    }
}
