//! The tables' rows as the database holds them (text, integers), read by sqlx, and turned into the store's
//! records through the domain's constructors: a row that no longer parses is reported as corrupt, not passed on.

use std::str::FromStr;

use sqlx::any::AnyRow;
use sqlx::FromRow;

use super::super::{
    Asset, AuditEntry, Job, JobLogEntry, Project, Session, StoreError, StoreResult, Subject,
};
use crate::domain::{AssetKind, Invalid, JobState};

pub const PROJECT_COLUMNS: &str =
    "id, name, description, created_at, updated_at, version, created_by, updated_by";
pub const SUBJECT_COLUMNS: &str =
    "id, project_id, label, description, created_at, updated_at, version, created_by, updated_by";
pub const SESSION_COLUMNS: &str =
    "s.id, s.subject_id, sub.project_id, s.label, s.acquired_on, s.description, s.created_at, s.updated_at, s.version, \
                                   s.created_by, s.updated_by";
pub const ASSET_COLUMNS: &str =
    "id, session_id, kind, file_name, media_type, size_bytes, sha256, created_by, \
                                 created_at, metadata, produced_by_job, version, updated_by";
pub const JOB_COLUMNS: &str = "id, session_id, kind, parameters, state, progress, stage, attempt, max_attempts, \
                               cancel_requested, lease_owner, created_by, created_at, started_at, finished_at, \
                               updated_at, error, result, live_port";

fn corrupt(e: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(e.to_string())
}

/// A stored text column through its type's constructor.
fn parsed<T: TryFrom<String, Error = Invalid>>(raw: String) -> StoreResult<T> {
    T::try_from(raw).map_err(corrupt)
}

fn json(column: &str, text: &str) -> StoreResult<serde_json::Value> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("{column}: {e}")))
}

#[derive(FromRow)]
struct ProjectRow {
    id: String,
    name: String,
    description: String,
    created_at: i64,
    updated_at: i64,
    version: i64,
    created_by: String,
    updated_by: String,
}

pub fn project_row(row: &AnyRow) -> StoreResult<Project> {
    let r = ProjectRow::from_row(row)?;
    Ok(Project {
        id: parsed(r.id)?,
        name: parsed(r.name)?,
        description: parsed(r.description)?,
        created_at: r.created_at,
        updated_at: r.updated_at,
        version: r.version,
        created_by: parsed(r.created_by)?,
        updated_by: parsed(r.updated_by)?,
    })
}

#[derive(FromRow)]
struct SubjectRow {
    id: String,
    project_id: String,
    label: String,
    description: String,
    created_at: i64,
    updated_at: i64,
    version: i64,
    created_by: String,
    updated_by: String,
}

pub fn subject_row(row: &AnyRow) -> StoreResult<Subject> {
    let r = SubjectRow::from_row(row)?;
    Ok(Subject {
        id: parsed(r.id)?,
        project_id: parsed(r.project_id)?,
        label: parsed(r.label)?,
        description: parsed(r.description)?,
        created_at: r.created_at,
        updated_at: r.updated_at,
        version: r.version,
        created_by: parsed(r.created_by)?,
        updated_by: parsed(r.updated_by)?,
    })
}

#[derive(FromRow)]
struct SessionRow {
    id: String,
    subject_id: String,
    project_id: String,
    label: String,
    acquired_on: Option<String>,
    description: String,
    created_at: i64,
    updated_at: i64,
    version: i64,
    created_by: String,
    updated_by: String,
}

pub fn session_row(row: &AnyRow) -> StoreResult<Session> {
    let r = SessionRow::from_row(row)?;
    Ok(Session {
        id: parsed(r.id)?,
        subject_id: parsed(r.subject_id)?,
        project_id: parsed(r.project_id)?,
        label: parsed(r.label)?,
        acquired_on: r
            .acquired_on
            .map(|d| chrono::NaiveDate::from_str(&d))
            .transpose()
            .map_err(|e| StoreError::Corrupt(format!("acquired_on: {e}")))?,
        description: parsed(r.description)?,
        created_at: r.created_at,
        updated_at: r.updated_at,
        version: r.version,
        created_by: parsed(r.created_by)?,
        updated_by: parsed(r.updated_by)?,
    })
}

#[derive(FromRow)]
struct AssetRow {
    id: String,
    session_id: String,
    kind: String,
    file_name: String,
    media_type: String,
    size_bytes: i64,
    sha256: String,
    created_by: String,
    created_at: i64,
    metadata: String,
    produced_by_job: Option<String>,
    version: i64,
    updated_by: Option<String>,
}

pub fn asset_row(row: &AnyRow) -> StoreResult<Asset> {
    let r = AssetRow::from_row(row)?;
    Ok(Asset {
        id: parsed(r.id)?,
        session_id: parsed(r.session_id)?,
        kind: AssetKind::from_str(&r.kind).map_err(corrupt)?,
        file_name: parsed(r.file_name)?,
        media_type: parsed(r.media_type)?,
        size_bytes: u64::try_from(r.size_bytes).map_err(corrupt)?,
        sha256: parsed(r.sha256)?,
        created_at: r.created_at,
        metadata: json("metadata", &r.metadata)?,
        produced_by_job: r.produced_by_job.map(parsed).transpose()?,
        version: r.version,
        updated_by: parsed(r.updated_by.unwrap_or_else(|| r.created_by.clone()))?,
        created_by: parsed(r.created_by)?,
    })
}

#[derive(FromRow)]
struct JobRow {
    id: String,
    session_id: String,
    kind: String,
    parameters: String,
    state: String,
    progress: f64,
    stage: String,
    attempt: i64,
    max_attempts: i64,
    cancel_requested: i64,
    lease_owner: Option<String>,
    created_by: String,
    created_at: i64,
    started_at: Option<i64>,
    finished_at: Option<i64>,
    updated_at: i64,
    error: Option<String>,
    result: Option<String>,
    live_port: Option<i64>,
}

/// A job without its input and result assets, which come from their own tables.
pub fn job_row(row: &AnyRow) -> StoreResult<Job> {
    let r = JobRow::from_row(row)?;
    Ok(Job {
        id: parsed(r.id)?,
        session_id: parsed(r.session_id)?,
        kind: parsed(r.kind)?,
        parameters: json("parameters", &r.parameters)?,
        state: JobState::from_str(&r.state).map_err(corrupt)?,
        progress: r.progress,
        stage: r.stage,
        attempt: r.attempt,
        max_attempts: r.max_attempts,
        cancel_requested: r.cancel_requested != 0,
        lease_owner: r.lease_owner,
        created_by: parsed(r.created_by)?,
        created_at: r.created_at,
        started_at: r.started_at,
        finished_at: r.finished_at,
        updated_at: r.updated_at,
        error: r.error,
        result: r.result.map(|t| json("result", &t)).transpose()?,
        live_port: r.live_port.and_then(|p| u16::try_from(p).ok()),
        input_asset_ids: Vec::new(),
        result_asset_ids: Vec::new(),
    })
}

#[derive(FromRow)]
pub struct JobLogRow {
    id: i64,
    attempt: i64,
    at: i64,
    level: String,
    message: String,
}

impl From<JobLogRow> for JobLogEntry {
    fn from(r: JobLogRow) -> Self {
        Self {
            seq: r.id,
            attempt: r.attempt,
            at: r.at,
            level: r.level,
            message: r.message,
        }
    }
}

pub const POSE_COLUMNS: &str =
    "frame, field, time_s, mode, x, y, z, qw, qx, qy, qz, roll_deg, similarity, \
                                quality, status, refusal, b1, position_spread_mm, direction_spread_deg, \
                                roll_sd_deg, measurements_used";

#[derive(FromRow)]
struct PoseRow {
    frame: i64,
    field: String,
    time_s: f64,
    mode: String,
    x: Option<f64>,
    y: Option<f64>,
    z: Option<f64>,
    qw: Option<f64>,
    qx: Option<f64>,
    qy: Option<f64>,
    qz: Option<f64>,
    roll_deg: f64,
    similarity: Option<f64>,
    quality: Option<f64>,
    status: String,
    refusal: Option<String>,
    b1: f64,
    position_spread_mm: Option<f64>,
    direction_spread_deg: Option<f64>,
    roll_sd_deg: Option<f64>,
    measurements_used: Option<String>,
}

pub fn pose_row(row: &AnyRow) -> StoreResult<carina_core::model_files::RegisteredPose> {
    use carina_core::registration::{FieldParity, Mode};
    use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
    let r = PoseRow::from_row(row)?;
    let camera_to_ct = match (r.x, r.y, r.z, r.qw, r.qx, r.qy, r.qz) {
        (Some(x), Some(y), Some(z), Some(w), Some(i), Some(j), Some(k)) => {
            Some(Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_quaternion(Quaternion::new(w, i, j, k)),
            ))
        }
        _ => None,
    };
    Ok(carina_core::model_files::RegisteredPose {
        frame: usize::try_from(r.frame).map_err(corrupt)?,
        field: FieldParity::parse(&r.field)
            .ok_or_else(|| corrupt(format!("pose field {:?}", r.field)))?,
        time_s: r.time_s,
        mode: Mode::parse(&r.mode).ok_or_else(|| corrupt(format!("pose mode {:?}", r.mode)))?,
        camera_to_ct,
        roll_deg: r.roll_deg,
        similarity: r.similarity,
        quality: r.quality,
        status: r.status,
        refusal: r.refusal,
        b1: r.b1,
        spread: match (
            r.position_spread_mm,
            r.direction_spread_deg,
            r.roll_sd_deg,
            r.measurements_used,
        ) {
            (Some(position_mm), Some(direction_deg), Some(roll_sd_deg), Some(used)) => {
                Some(carina_core::model_files::PoseSpread {
                    position_mm,
                    direction_deg,
                    roll_sd_deg,
                    used,
                })
            }
            _ => None,
        },
    })
}

/// Inserts a job's poses in batches (one statement per hundred rows).
pub async fn insert_poses(
    tx: &mut sqlx::Transaction<'static, sqlx::Any>,
    job_id: &str,
    poses: &[carina_core::model_files::RegisteredPose],
) -> StoreResult<()> {
    const COLUMNS: usize = 22;
    for chunk in poses.chunks(100) {
        let rows: Vec<String> = (0..chunk.len())
            .map(|r| {
                let cells: Vec<String> = (1..=COLUMNS)
                    .map(|c| format!("${}", r * COLUMNS + c))
                    .collect();
                format!("({})", cells.join(", "))
            })
            .collect();
        let sql = format!(
            "INSERT INTO registered_poses (job_id, {POSE_COLUMNS}) VALUES {}",
            rows.join(", ")
        );
        let mut query = sqlx::query(&sql);
        for p in chunk {
            let (t, q) = match &p.camera_to_ct {
                Some(pose) => (
                    Some(pose.translation.vector),
                    Some(pose.rotation.into_inner()),
                ),
                None => (None, None),
            };
            query = query
                .bind(job_id.to_owned())
                .bind(p.frame as i64)
                .bind(p.field.name().to_owned())
                .bind(p.time_s)
                .bind(p.mode.name().to_owned())
                .bind(t.map(|t| t.x))
                .bind(t.map(|t| t.y))
                .bind(t.map(|t| t.z))
                .bind(q.map(|q| q.w))
                .bind(q.map(|q| q.i))
                .bind(q.map(|q| q.j))
                .bind(q.map(|q| q.k))
                .bind(p.roll_deg)
                .bind(p.similarity)
                .bind(p.quality)
                .bind(p.status.clone())
                .bind(p.refusal.clone())
                .bind(p.b1)
                .bind(p.spread.as_ref().map(|s| s.position_mm))
                .bind(p.spread.as_ref().map(|s| s.direction_deg))
                .bind(p.spread.as_ref().map(|s| s.roll_sd_deg))
                .bind(p.spread.as_ref().map(|s| s.used.clone()));
        }
        query.execute(&mut **tx).await?;
    }
    Ok(())
}

pub const AUDIT_COLUMNS: &str =
    "id, at, actor, action, entity, entity_id, project_id, before, after";

#[derive(FromRow)]
struct AuditRow {
    id: String,
    at: i64,
    actor: String,
    action: String,
    entity: String,
    entity_id: String,
    project_id: Option<String>,
    before: Option<String>,
    after: Option<String>,
}

pub fn audit_row(row: &AnyRow) -> StoreResult<AuditEntry> {
    let r = AuditRow::from_row(row)?;
    Ok(AuditEntry {
        id: r.id,
        at: r.at,
        actor: parsed(r.actor)?,
        action: r.action,
        entity: r.entity,
        entity_id: r.entity_id,
        project_id: r.project_id.map(parsed).transpose()?,
        before: r.before.map(|t| json("before", &t)).transpose()?,
        after: r.after.map(|t| json("after", &t)).transpose()?,
    })
}
