//! What the store hands back: one struct per table, its fields the domain's validated types, so that nothing
//! downstream parses an id or a digest again. The API's bodies are made from these (`api::bodies`); the rows
//! as the database holds them are the SQL store's own (`sql::rows`).

use crate::domain::{
    AssetId, AssetKind, Description, FileName, JobId, JobKind, JobState, Label, MediaType, Name,
    ProjectId, SessionId, Sha256, SubjectId, UserName,
};

/// Times are milliseconds since the Unix epoch, UTC, as both databases keep them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Project {
    pub id: ProjectId,
    pub name: Name,
    pub description: Description,
    pub created_at: i64,
    pub updated_at: i64,
    /// Raised by one on every change; the record's ETag.
    pub version: i64,
    pub created_by: UserName,
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Subject {
    pub id: SubjectId,
    pub project_id: ProjectId,
    pub label: Label,
    pub description: Description,
    pub created_at: i64,
    pub updated_at: i64,
    pub version: i64,
    pub created_by: UserName,
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Session {
    pub id: SessionId,
    pub subject_id: SubjectId,
    pub project_id: ProjectId,
    pub label: Label,
    pub acquired_on: Option<chrono::NaiveDate>,
    pub description: Description,
    pub created_at: i64,
    pub updated_at: i64,
    pub version: i64,
    pub created_by: UserName,
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Asset {
    pub id: AssetId,
    pub session_id: SessionId,
    pub kind: AssetKind,
    pub file_name: FileName,
    pub media_type: MediaType,
    pub size_bytes: u64,
    pub sha256: Sha256,
    pub created_by: UserName,
    pub created_at: i64,
    pub metadata: serde_json::Value,
    /// The job that produced this asset, for results.
    pub produced_by_job: Option<JobId>,
    pub version: i64,
    pub updated_by: UserName,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Job {
    pub id: JobId,
    pub session_id: SessionId,
    pub kind: JobKind,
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
    pub created_by: UserName,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub updated_at: i64,
    pub error: Option<String>,
    pub result: Option<serde_json::Value>,
    /// The port its Rerun recording is streamed on (gRPC) while it runs.
    pub live_port: Option<u16>,
    pub input_asset_ids: Vec<AssetId>,
    pub result_asset_ids: Vec<AssetId>,
    pub lease_owner: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct JobLogEntry {
    /// Increases with every line.
    pub seq: i64,
    pub attempt: i64,
    pub at: i64,
    pub level: String,
    pub message: String,
}

/// One change in the audit log: who did what to which record, and the record before and after.
#[derive(Debug, Clone, PartialEq)]
pub struct AuditEntry {
    pub id: String,
    pub at: i64,
    pub actor: UserName,
    pub action: String,
    pub entity: String,
    pub entity_id: String,
    pub project_id: Option<ProjectId>,
    pub before: Option<serde_json::Value>,
    pub after: Option<serde_json::Value>,
}
