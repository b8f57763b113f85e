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
}

impl From<store::Project> for Project {
    fn from(p: store::Project) -> Self {
        Self {
            id: p.id,
            name: p.name,
            description: p.description,
            created_at: Time(p.created_at),
            updated_at: Time(p.updated_at),
        }
    }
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
}

impl From<store::Subject> for Subject {
    fn from(s: store::Subject) -> Self {
        Self {
            id: s.id,
            project_id: s.project_id,
            label: s.label,
            description: s.description,
            created_at: Time(s.created_at),
            updated_at: Time(s.updated_at),
        }
    }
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
}

impl From<store::Session> for Session {
    fn from(s: store::Session) -> Self {
        Self {
            id: s.id,
            subject_id: s.subject_id,
            project_id: s.project_id,
            label: s.label,
            acquired_on: s.acquired_on,
            description: s.description,
            created_at: Time(s.created_at),
            updated_at: Time(s.updated_at),
        }
    }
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
}

impl From<store::Asset> for Asset {
    fn from(a: store::Asset) -> Self {
        Self {
            id: a.id,
            session_id: a.session_id,
            kind: a.kind,
            file_name: a.file_name,
            media_type: a.media_type,
            size_bytes: a.size_bytes,
            sha256: a.sha256,
            created_by: a.created_by,
            created_at: Time(a.created_at),
            metadata: a.metadata,
            produced_by_job: a.produced_by_job,
        }
    }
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
    #[schema(value_type = Vec<String>)]
    pub input_asset_ids: Vec<AssetId>,
    #[schema(value_type = Vec<String>)]
    pub result_asset_ids: Vec<AssetId>,
}

impl From<store::Job> for Job {
    fn from(j: store::Job) -> Self {
        Self {
            id: j.id,
            session_id: j.session_id,
            kind: j.kind,
            parameters: j.parameters,
            state: j.state,
            progress: j.progress,
            stage: j.stage,
            attempt: j.attempt,
            max_attempts: j.max_attempts,
            cancel_requested: j.cancel_requested,
            created_by: j.created_by,
            created_at: Time(j.created_at),
            started_at: j.started_at.map(Time),
            finished_at: j.finished_at.map(Time),
            updated_at: Time(j.updated_at),
            error: j.error,
            result: j.result,
            input_asset_ids: j.input_asset_ids,
            result_asset_ids: j.result_asset_ids,
        }
    }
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

impl From<store::JobLogEntry> for JobLogEntry {
    fn from(e: store::JobLogEntry) -> Self {
        Self {
            seq: e.seq,
            attempt: e.attempt,
            at: Time(e.at),
            level: e.level,
            message: e.message,
        }
    }
}
