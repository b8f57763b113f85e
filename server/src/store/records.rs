//! What the store hands back: one struct per table, shaped as the API shows it.

use serde::Serialize;
use utoipa::ToSchema;

use crate::domain::{rfc3339, AssetKind, JobState};

fn ms<S: serde::Serializer>(value: &i64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&rfc3339(*value))
}

fn opt_ms<S: serde::Serializer>(value: &Option<i64>, s: S) -> Result<S::Ok, S::Error> {
    match value {
        Some(v) => s.serialize_str(&rfc3339(*v)),
        None => s.serialize_none(),
    }
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Project {
    pub id: String,
    pub name: String,
    pub description: String,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub created_at: i64,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub updated_at: i64,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Subject {
    pub id: String,
    pub project_id: String,
    pub label: String,
    pub description: String,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub created_at: i64,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub updated_at: i64,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Session {
    pub id: String,
    pub subject_id: String,
    pub project_id: String,
    pub label: String,
    /// Date of the acquisition, `YYYY-MM-DD`, when known.
    pub acquired_on: Option<String>,
    pub description: String,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub created_at: i64,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub updated_at: i64,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Asset {
    pub id: String,
    pub session_id: String,
    pub kind: AssetKind,
    pub file_name: String,
    pub media_type: String,
    pub size_bytes: i64,
    pub sha256: String,
    pub created_by: String,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub created_at: i64,
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
    /// The job that produced this asset, for results.
    pub produced_by_job: Option<String>,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Job {
    pub id: String,
    pub session_id: String,
    pub kind: String,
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
    pub created_by: String,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub created_at: i64,
    #[serde(serialize_with = "opt_ms")]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub started_at: Option<i64>,
    #[serde(serialize_with = "opt_ms")]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub finished_at: Option<i64>,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub updated_at: i64,
    pub error: Option<String>,
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    pub input_asset_ids: Vec<String>,
    pub result_asset_ids: Vec<String>,
    #[serde(skip)]
    pub lease_owner: Option<String>,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct JobLogEntry {
    /// Increases with every line; pass it as `after` to read on.
    pub seq: i64,
    pub attempt: i64,
    #[serde(serialize_with = "ms")]
    #[schema(value_type = String, format = DateTime)]
    pub at: i64,
    pub level: String,
    pub message: String,
}
