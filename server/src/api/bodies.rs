//! What the API answers with: one body per resource, made from the store's records. The wire format is
//! decided here and only here, so a column added to a table (an owner, a tombstone) reaches clients only when
//! a body says so. The bodies read back too, refusing fields they do not know: the end-to-end tests read every
//! answer through them, so a change of the wire format is a change of these types.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::domain::{
    rfc3339, AssetId, AssetKind, Description, FileName, JobId, JobKind, JobState, Label, MediaType,
    Name, ProjectId, SessionId, Sha256, SubjectId, UserName,
};
use crate::store;

/// A time as the API shows it: RFC 3339, UTC, with milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, ToSchema)]
#[schema(value_type = String, format = DateTime)]
pub struct Time(i64);

impl Time {
    pub fn from_millis(ms: i64) -> Self {
        Self(ms)
    }

    /// Milliseconds since the Unix epoch.
    pub fn millis(self) -> i64 {
        self.0
    }
}

impl Serialize for Time {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&rfc3339(self.0))
    }
}

impl<'de> Deserialize<'de> for Time {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        chrono::DateTime::parse_from_rfc3339(&text)
            .map(|t| Self(t.timestamp_millis()))
            .map_err(|e| serde::de::Error::custom(format!("{text:?} is not an RFC 3339 time: {e}")))
    }
}

/// A field of a record as its body holds it: as it is, or a time in milliseconds as a [`Time`].
trait Wire<T> {
    fn wire(self) -> T;
}

impl<T> Wire<T> for T {
    fn wire(self) -> T {
        self
    }
}

impl Wire<Time> for i64 {
    fn wire(self) -> Time {
        Time(self)
    }
}

impl Wire<Option<Time>> for Option<i64> {
    fn wire(self) -> Option<Time> {
        self.map(Time)
    }
}

/// `From<store::X> for X`, the named fields moved across through [`Wire`].
macro_rules! from_record {
    ($body:ident { $($field:ident),* $(,)? }) => {
        impl From<store::$body> for $body {
            fn from(record: store::$body) -> Self {
                Self { $($field: Wire::wire(record.$field),)* }
            }
        }
    };
}

from_record! { Project { id, name, description, created_at, updated_at, version, created_by, updated_by } }
from_record! { Subject {
    id, project_id, label, description, created_at, updated_at, version, created_by, updated_by
} }
from_record! { Session {
    id, subject_id, project_id, label, acquired_on, description, created_at, updated_at, version,
    created_by, updated_by
} }
from_record! { Asset {
    id, session_id, kind, file_name, media_type, size_bytes, sha256, created_by, created_at, metadata,
    produced_by_job, version, updated_by
} }
from_record! { Job {
    id, session_id, kind, parameters, state, progress, stage, attempt, max_attempts, cancel_requested,
    created_by, created_at, started_at, finished_at, updated_at, error, result, live_port,
    input_asset_ids, result_asset_ids
} }
from_record! { JobLogEntry { seq, attempt, at, level, message } }

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Project {
    #[schema(value_type = String)]
    pub id: ProjectId,
    #[schema(value_type = String)]
    pub name: Name,
    #[schema(value_type = String)]
    pub description: Description,
    pub created_at: Time,
    pub updated_at: Time,
    /// Raised by one on every change; the record's `ETag` is `"v<version>"`.
    pub version: i64,
    /// Who made the record, and who changed it last.
    #[schema(value_type = String)]
    pub created_by: UserName,
    #[schema(value_type = String)]
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Subject {
    #[schema(value_type = String)]
    pub id: SubjectId,
    #[schema(value_type = String)]
    pub project_id: ProjectId,
    #[schema(value_type = String)]
    pub label: Label,
    #[schema(value_type = String)]
    pub description: Description,
    pub created_at: Time,
    pub updated_at: Time,
    /// Raised by one on every change; the record's `ETag` is `"v<version>"`.
    pub version: i64,
    /// Who made the record, and who changed it last.
    #[schema(value_type = String)]
    pub created_by: UserName,
    #[schema(value_type = String)]
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Session {
    #[schema(value_type = String)]
    pub id: SessionId,
    #[schema(value_type = String)]
    pub subject_id: SubjectId,
    #[schema(value_type = String)]
    pub project_id: ProjectId,
    #[schema(value_type = String)]
    pub label: Label,
    /// Date of the acquisition, `YYYY-MM-DD`, when known.
    #[schema(value_type = Option<String>, format = Date)]
    pub acquired_on: Option<chrono::NaiveDate>,
    #[schema(value_type = String)]
    pub description: Description,
    pub created_at: Time,
    pub updated_at: Time,
    /// Raised by one on every change; the record's `ETag` is `"v<version>"`.
    pub version: i64,
    /// Who made the record, and who changed it last.
    #[schema(value_type = String)]
    pub created_by: UserName,
    #[schema(value_type = String)]
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Asset {
    #[schema(value_type = String)]
    pub id: AssetId,
    #[schema(value_type = String)]
    pub session_id: SessionId,
    pub kind: AssetKind,
    #[schema(value_type = String)]
    pub file_name: FileName,
    #[schema(value_type = String)]
    pub media_type: MediaType,
    pub size_bytes: u64,
    #[schema(value_type = String)]
    pub sha256: Sha256,
    #[schema(value_type = String)]
    pub created_by: UserName,
    pub created_at: Time,
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
    /// The job that produced this asset, for results.
    #[schema(value_type = Option<String>)]
    pub produced_by_job: Option<JobId>,
    /// Raised by one on every change of the metadata; the record's `ETag` is `"v<version>"`.
    pub version: i64,
    /// Who changed the metadata last (the uploader until someone does).
    #[schema(value_type = String)]
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Job {
    #[schema(value_type = String)]
    pub id: JobId,
    #[schema(value_type = String)]
    pub session_id: SessionId,
    #[schema(value_type = String)]
    pub kind: JobKind,
    #[schema(value_type = Object)]
    pub parameters: serde_json::Value,
    pub state: JobState,
    /// Fraction done, 0 to 1.
    pub progress: f64,
    /// What the job is doing now, in words.
    pub stage: String,
    /// How many times a worker has started it (1 on the first run).
    pub attempt: i64,
    pub max_attempts: i64,
    pub cancel_requested: bool,
    #[schema(value_type = String)]
    pub created_by: UserName,
    pub created_at: Time,
    pub started_at: Option<Time>,
    pub finished_at: Option<Time>,
    pub updated_at: Time,
    pub error: Option<String>,
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// While a tracking job runs: the port on carina's host where the Rerun viewer reads its recording live
    /// (`rerun+http://HOST:PORT/proxy`, gRPC).
    pub live_port: Option<u16>,
    #[schema(value_type = Vec<String>)]
    pub input_asset_ids: Vec<AssetId>,
    #[schema(value_type = Vec<String>)]
    pub result_asset_ids: Vec<AssetId>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JobLogEntry {
    /// Increases with every line; pass it as `after` to read on.
    pub seq: i64,
    pub attempt: i64,
    pub at: Time,
    pub level: String,
    pub message: String,
}

/// One change in the audit log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AuditEntry {
    pub id: String,
    pub at: Time,
    /// Who made the change.
    #[schema(value_type = String)]
    pub actor: UserName,
    /// `create`, `update`, `delete`, `delete with contents` (a cascade) or `tombstone` (an asset deleted
    /// after jobs used it).
    pub action: String,
    /// `project`, `subject`, `session` or `asset`.
    pub entity: String,
    pub entity_id: String,
    #[schema(value_type = Option<String>)]
    pub project_id: Option<ProjectId>,
    /// The record before the change (absent for a creation) and after it (absent for a deletion).
    #[schema(value_type = Option<Object>)]
    pub before: Option<serde_json::Value>,
    #[schema(value_type = Option<Object>)]
    pub after: Option<serde_json::Value>,
}

from_record! { AuditEntry { id, at, actor, action, entity, entity_id, project_id, before, after } }

/// A person who can log in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct User {
    #[schema(value_type = String)]
    pub id: crate::domain::UserId,
    #[schema(value_type = String)]
    pub name: UserName,
    /// May do everything in every project, and manage people.
    pub is_admin: bool,
    pub created_at: Time,
    #[schema(value_type = String)]
    pub created_by: UserName,
}

impl From<store::accounts::User> for User {
    fn from(user: store::accounts::User) -> Self {
        Self {
            id: user.id,
            name: user.name,
            is_admin: user.is_admin,
            created_at: Time(user.created_at),
            created_by: user.created_by,
        }
    }
}

/// Someone's role in a project.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Member {
    #[schema(value_type = String)]
    pub user_id: crate::domain::UserId,
    #[schema(value_type = String)]
    pub user: UserName,
    pub role: crate::domain::ProjectRole,
    pub granted_at: Time,
    #[schema(value_type = String)]
    pub granted_by: UserName,
}

impl From<store::Member> for Member {
    fn from(member: store::Member) -> Self {
        Self {
            user_id: member.user.id,
            user: member.user.name,
            role: member.role,
            granted_at: Time(member.granted_at),
            granted_by: member.granted_by,
        }
    }
}

/// An API token as its owner sees it; the secret itself is shown once, when it is issued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Token {
    #[schema(value_type = String)]
    pub id: crate::domain::TokenId,
    pub name: String,
    pub can_write: bool,
    /// The projects it is limited to; absent for every project its user may reach.
    #[schema(value_type = Option<Vec<String>>)]
    pub projects: Option<Vec<ProjectId>>,
    pub created_at: Time,
    pub expires_at: Time,
    pub revoked_at: Option<Time>,
}

impl From<store::accounts::ApiToken> for Token {
    fn from(token: store::accounts::ApiToken) -> Self {
        Self {
            id: token.id,
            name: token.name,
            can_write: token.can_write,
            projects: token.projects,
            created_at: Time(token.created_at),
            expires_at: Time(token.expires_at),
            revoked_at: token.revoked_at.map(Time),
        }
    }
}

/// A token just issued: its record and its secret, which carina does not keep and cannot show again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IssuedToken {
    pub token: Token,
    /// Send as `Authorization: Bearer <secret>`.
    pub secret: String,
}

/// One rater's current label of one field of a tracked video, at its version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameLabel {
    pub frame: i64,
    /// top, bottom or whole.
    pub field: String,
    #[schema(value_type = String)]
    pub rater: UserName,
    /// 1 for the rater's first label of the field, one more with each edit; the `ETag` is `"v<version>"`.
    pub version: i64,
    /// The job's pose reviewed (b to f).
    pub mode: String,
    /// accept, correct, reject or clear.
    pub verdict: String,
    /// The corrected roll (correct only), degrees in (−180, 180].
    pub roll_deg: Option<f64>,
    /// Why it was rejected: blur, bubbles, specular, outside_airway, wrong_branch, other.
    pub reasons: Vec<String>,
    pub note: String,
    pub at: Time,
}

impl From<store::FrameLabel> for FrameLabel {
    fn from(label: store::FrameLabel) -> Self {
        Self {
            frame: label.frame,
            field: label.field.name().to_owned(),
            rater: label.rater,
            version: label.version,
            mode: label.mode.name().to_owned(),
            verdict: label.judgement.verdict.as_str().to_owned(),
            roll_deg: label.judgement.roll_deg,
            reasons: label
                .judgement
                .reasons
                .iter()
                .map(|r| r.as_str().to_owned())
                .collect(),
            note: label.judgement.note,
            at: Time(label.at),
        }
    }
}

/// An immutable snapshot of a selection of a project's assets.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DatasetVersion {
    #[schema(value_type = String)]
    pub id: crate::domain::VersionId,
    #[schema(value_type = String)]
    pub project_id: ProjectId,
    #[schema(value_type = String)]
    pub name: Name,
    #[schema(value_type = String)]
    pub description: Description,
    /// The SHA-256 of the manifest's bytes (the bundle's `manifest.json`): cite it beside the id.
    #[schema(value_type = String)]
    pub manifest_sha256: Sha256,
    /// The manifest: the format, the project, the version, and per asset its subject, session, kind, file
    /// name, media type, size, SHA-256, metadata and path in the bundle; the labels' files.
    #[schema(value_type = Object)]
    pub manifest: serde_json::Value,
    #[schema(value_type = String)]
    pub created_by: UserName,
    pub created_at: Time,
}

impl From<store::DatasetVersion> for DatasetVersion {
    fn from(v: store::DatasetVersion) -> Self {
        Self {
            manifest: serde_json::from_str(&v.manifest).unwrap_or(serde_json::Value::Null),
            id: v.id,
            project_id: v.project_id,
            name: v.name,
            description: v.description,
            manifest_sha256: v.manifest_sha256,
            created_by: v.created_by,
            created_at: v.created_at.wire(),
        }
    }
}

/// What an import made: the new project and its version.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImportedBundle {
    #[schema(value_type = String)]
    pub project_id: ProjectId,
    pub version: DatasetVersion,
}

/// A resumable (tus) upload: how long, how much has arrived, and the asset it became.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ResumableUpload {
    #[schema(value_type = String)]
    pub id: crate::domain::UploadId,
    #[schema(value_type = String)]
    pub session_id: SessionId,
    #[schema(value_type = String)]
    pub kind: AssetKind,
    #[schema(value_type = String)]
    pub file_name: FileName,
    pub length: u64,
    pub received: u64,
    #[schema(value_type = Option<String>)]
    pub asset_id: Option<AssetId>,
    #[schema(value_type = String)]
    pub created_by: UserName,
    pub created_at: Time,
    pub updated_at: Time,
}

impl From<store::ResumableUpload> for ResumableUpload {
    fn from(u: store::ResumableUpload) -> Self {
        Self {
            id: u.id,
            session_id: u.session_id,
            kind: u.kind,
            file_name: u.file_name,
            length: u.length,
            received: u.received,
            asset_id: u.asset_id,
            created_by: u.created_by,
            created_at: u.created_at.wire(),
            updated_at: u.updated_at.wire(),
        }
    }
}
