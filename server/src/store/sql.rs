//! The SQL store over sqlx's `Any` driver: one body of SQL written in the dialect SQLite and PostgreSQL
//! share (`$n` placeholders, `RETURNING`, BIGINT epoch-millisecond times, JSON kept as TEXT), with the few
//! statements that must differ chosen by [`Backend`]. Both backends run the same test suite.
//!
//! Why `Any` rather than two typed pools: the queries are identical but for job claiming and transaction
//! start, and two copies of every query would drift apart.

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::any::{AnyPoolOptions, AnyRow};
use sqlx::migrate::Migrator;
use sqlx::{AnyPool, Row};

use super::*;
use crate::domain::now_ms;

static SQLITE_MIGRATIONS: Migrator = sqlx::migrate!("../migrations/sqlite");
static POSTGRES_MIGRATIONS: Migrator = sqlx::migrate!("../migrations/postgres");

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    pub fn of_url(url: &str) -> Option<Self> {
        if url.starts_with("sqlite:") {
            Some(Self::Sqlite)
        } else if url.starts_with("postgres:") || url.starts_with("postgresql:") {
            Some(Self::Postgres)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Sqlite => "sqlite",
            Self::Postgres => "postgres",
        }
    }

    fn migrator(self) -> &'static Migrator {
        match self {
            Self::Sqlite => &SQLITE_MIGRATIONS,
            Self::Postgres => &POSTGRES_MIGRATIONS,
        }
    }

    /// SQLite must take the write lock when the transaction starts: a deferred transaction that reads and
    /// then writes fails with SQLITE_BUSY instead of waiting when another connection wrote in between.
    fn begin_write(self) -> &'static str {
        match self {
            Self::Sqlite => "BEGIN IMMEDIATE",
            Self::Postgres => "BEGIN",
        }
    }

    /// PostgreSQL lets concurrent claimers skip each other's rows; SQLite serialises writers, so the
    /// single UPDATE is already atomic there.
    fn claim_sql(self) -> &'static str {
        match self {
            Self::Sqlite => {
                "UPDATE jobs SET state = 'running', attempt = attempt + 1, lease_owner = $1,
                    lease_expires_at = $2, started_at = COALESCE(started_at, $3), updated_at = $3,
                    stage = 'started', progress = 0
                 WHERE id = (SELECT id FROM jobs
                             WHERE cancel_requested = 0
                               AND (state = 'queued'
                                    OR (state = 'running' AND lease_expires_at < $3 AND attempt < max_attempts))
                             ORDER BY created_at, id LIMIT 1)
                 RETURNING id, attempt"
            }
            Self::Postgres => {
                "UPDATE jobs SET state = 'running', attempt = attempt + 1, lease_owner = $1,
                    lease_expires_at = $2, started_at = COALESCE(started_at, $3), updated_at = $3,
                    stage = 'started', progress = 0
                 WHERE id = (SELECT id FROM jobs
                             WHERE cancel_requested = 0
                               AND (state = 'queued'
                                    OR (state = 'running' AND lease_expires_at < $3 AND attempt < max_attempts))
                             ORDER BY created_at, id LIMIT 1
                             FOR UPDATE SKIP LOCKED)
                   AND cancel_requested = 0
                   AND (state = 'queued' OR (state = 'running' AND lease_expires_at < $3))
                 RETURNING id, attempt"
            }
        }
    }
}

#[derive(Clone)]
pub struct SqlStore {
    pool: AnyPool,
    backend: Backend,
    clock: Arc<dyn Clock>,
}

/// Where the store reads the time it stamps records and measures leases by: the system's, or one a test moves
/// by hand, so that a lease's expiry never depends on how loaded the machine is.
pub trait Clock: Send + Sync {
    fn now_ms(&self) -> i64;
}

pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ms(&self) -> i64 {
        now_ms()
    }
}

/// A clock that stands still until it is moved.
#[derive(Debug)]
pub struct ManualClock(std::sync::atomic::AtomicI64);

impl ManualClock {
    pub fn starting_now() -> Self {
        Self(std::sync::atomic::AtomicI64::new(now_ms()))
    }

    pub fn advance(&self, by: Duration) {
        self.0
            .fetch_add(by.as_millis() as i64, std::sync::atomic::Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ms(&self) -> i64 {
        self.0.load(std::sync::atomic::Ordering::SeqCst)
    }
}

impl std::fmt::Debug for SqlStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqlStore")
            .field("backend", &self.backend)
            .finish()
    }
}

const PROJECT_COLUMNS: &str = "id, name, description, created_at, updated_at";
const SUBJECT_COLUMNS: &str = "id, project_id, label, description, created_at, updated_at";
const SESSION_COLUMNS: &str =
    "s.id, s.subject_id, sub.project_id, s.label, s.acquired_on, s.description, \
                               s.created_at, s.updated_at";
const ASSET_COLUMNS: &str =
    "id, session_id, kind, file_name, media_type, size_bytes, sha256, created_by, \
                             created_at, metadata, produced_by_job";
const JOB_COLUMNS: &str = "id, session_id, kind, parameters, state, progress, stage, attempt, max_attempts, \
                           cancel_requested, lease_owner, created_by, created_at, started_at, finished_at, \
                           updated_at, error, result";

fn not_found(entity: &'static str, id: impl ToString) -> StoreError {
    StoreError::NotFound {
        entity,
        id: id.to_string(),
    }
}

fn is_unique_violation(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(db) if db.is_unique_violation())
}

/// A unique-constraint violation as a conflict the client can act on; any other error as it is.
fn unique_conflict(e: sqlx::Error, message: impl FnOnce() -> String) -> StoreError {
    if is_unique_violation(&e) {
        StoreError::Conflict(message())
    } else {
        e.into()
    }
}

fn json_column(row: &AnyRow, column: &str) -> StoreResult<serde_json::Value> {
    let text: String = row.try_get(column)?;
    serde_json::from_str(&text).map_err(|e| StoreError::Corrupt(format!("{column}: {e}")))
}

fn project_row(row: &AnyRow) -> StoreResult<Project> {
    Ok(Project {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        description: row.try_get("description")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

fn subject_row(row: &AnyRow) -> StoreResult<Subject> {
    Ok(Subject {
        id: row.try_get("id")?,
        project_id: row.try_get("project_id")?,
        label: row.try_get("label")?,
        description: row.try_get("description")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

fn session_row(row: &AnyRow) -> StoreResult<Session> {
    Ok(Session {
        id: row.try_get("id")?,
        subject_id: row.try_get("subject_id")?,
        project_id: row.try_get("project_id")?,
        label: row.try_get("label")?,
        acquired_on: row.try_get("acquired_on")?,
        description: row.try_get("description")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

fn asset_row(row: &AnyRow) -> StoreResult<Asset> {
    let kind: String = row.try_get("kind")?;
    Ok(Asset {
        id: row.try_get("id")?,
        session_id: row.try_get("session_id")?,
        kind: AssetKind::from_str(&kind).map_err(|e| StoreError::Corrupt(e.to_string()))?,
        file_name: row.try_get("file_name")?,
        media_type: row.try_get("media_type")?,
        size_bytes: row.try_get("size_bytes")?,
        sha256: row.try_get("sha256")?,
        created_by: row.try_get("created_by")?,
        created_at: row.try_get("created_at")?,
        metadata: json_column(row, "metadata")?,
        produced_by_job: row.try_get("produced_by_job")?,
    })
}

fn job_row(row: &AnyRow) -> StoreResult<Job> {
    let state: String = row.try_get("state")?;
    let result: Option<String> = row.try_get("result")?;
    Ok(Job {
        id: row.try_get("id")?,
        session_id: row.try_get("session_id")?,
        kind: row.try_get("kind")?,
        parameters: json_column(row, "parameters")?,
        state: JobState::from_str(&state).map_err(|e| StoreError::Corrupt(e.to_string()))?,
        progress: row.try_get("progress")?,
        stage: row.try_get("stage")?,
        attempt: row.try_get("attempt")?,
        max_attempts: row.try_get("max_attempts")?,
        cancel_requested: row.try_get::<i64, _>("cancel_requested")? != 0,
        lease_owner: row.try_get("lease_owner")?,
        created_by: row.try_get("created_by")?,
        created_at: row.try_get("created_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
        updated_at: row.try_get("updated_at")?,
        error: row.try_get("error")?,
        result: result
            .map(|r| serde_json::from_str(&r))
            .transpose()
            .map_err(|e| StoreError::Corrupt(format!("result: {e}")))?,
        input_asset_ids: Vec::new(),
        result_asset_ids: Vec::new(),
    })
}

fn limit(page: &Page) -> i64 {
    i64::from(page.limit.clamp(1, Page::MAX_LIMIT))
}

impl SqlStore {
    /// Connects and applies the migrations of the URL's backend.
    pub async fn connect(url: &str, max_connections: u32) -> StoreResult<Self> {
        sqlx::any::install_default_drivers();
        let backend = Backend::of_url(url).ok_or_else(|| {
            StoreError::Database(sqlx::Error::Configuration(
                "database_url must start with sqlite: or postgres:".into(),
            ))
        })?;
        let options = AnyPoolOptions::new()
            .max_connections(max_connections)
            .acquire_timeout(Duration::from_secs(30));
        let pool = options.connect(url).await?;
        if backend == Backend::Sqlite {
            // WAL is a property of the database file, so setting it once covers every connection. sqlx turns
            // foreign keys on for each SQLite connection and leaves synchronous at SQLite's FULL, so a committed
            // upload or job result survives a power cut, not just a crash.
            sqlx::raw_sql("PRAGMA journal_mode = WAL")
                .execute(&pool)
                .await?;
        }
        let store = Self {
            pool,
            backend,
            clock: Arc::new(SystemClock),
        };
        store.migrate().await?;
        Ok(store)
    }

    /// The same store reading its time from `clock`.
    pub fn with_clock(self, clock: Arc<dyn Clock>) -> Self {
        Self { clock, ..self }
    }

    pub async fn migrate(&self) -> StoreResult<()> {
        self.backend.migrator().run(&self.pool).await?;
        Ok(())
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    async fn begin_write(&self) -> StoreResult<sqlx::Transaction<'static, sqlx::Any>> {
        Ok(self.pool.begin_with(self.backend.begin_write()).await?)
    }

    async fn count(&self, sql: &str, id: &str) -> StoreResult<i64> {
        Ok(sqlx::query(sql)
            .bind(id.to_owned())
            .fetch_one(&self.pool)
            .await?
            .try_get(0)?)
    }

    async fn fill_job_assets(&self, mut job: Job) -> StoreResult<Job> {
        job.input_asset_ids =
            sqlx::query("SELECT asset_id FROM job_inputs WHERE job_id = $1 ORDER BY position")
                .bind(job.id.clone())
                .fetch_all(&self.pool)
                .await?
                .iter()
                .map(|r| r.try_get(0))
                .collect::<Result<_, _>>()?;
        job.result_asset_ids =
            sqlx::query("SELECT id FROM assets WHERE produced_by_job = $1 ORDER BY id")
                .bind(job.id.clone())
                .fetch_all(&self.pool)
                .await?
                .iter()
                .map(|r| r.try_get(0))
                .collect::<Result<_, _>>()?;
        Ok(job)
    }

    async fn reap_expired(&self, now: i64) -> StoreResult<()> {
        sqlx::query(
            "UPDATE jobs SET state = 'cancelled', finished_at = $1, updated_at = $1, lease_owner = NULL,
                 lease_expires_at = NULL, stage = 'cancelled'
             WHERE state = 'running' AND lease_expires_at < $1 AND cancel_requested = 1",
        )
        .bind(now)
        .execute(&self.pool)
        .await?;
        sqlx::query(
            "UPDATE jobs SET state = 'failed', finished_at = $1, updated_at = $1, lease_owner = NULL,
                 lease_expires_at = NULL, stage = 'failed',
                 error = 'the worker running attempt ' || attempt || ' stopped answering and no attempts are left'
             WHERE state = 'running' AND lease_expires_at < $1 AND attempt >= max_attempts",
        )
        .bind(now)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}

async fn insert_asset_row(
    conn: &mut sqlx::AnyConnection,
    new: &NewAsset,
    produced_by: Option<&str>,
    now: i64,
) -> StoreResult<()> {
    sqlx::query(
        "INSERT INTO assets (id, session_id, kind, file_name, media_type, size_bytes, sha256, created_by,
                             created_at, metadata, produced_by_job)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11)",
    )
    .bind(new.id.to_string())
    .bind(new.session_id.to_string())
    .bind(new.kind.as_str())
    .bind(new.file_name.as_str().to_owned())
    .bind(new.media_type.as_str().to_owned())
    .bind(new.blob.size as i64)
    .bind(new.blob.sha256.as_str().to_owned())
    .bind(new.created_by.as_str().to_owned())
    .bind(now)
    .bind(new.metadata.to_string())
    .bind(produced_by.map(str::to_owned))
    .execute(conn)
    .await
    .map_err(|e| match &e {
        sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
            not_found("session", new.session_id)
        }
        _ => StoreError::Database(e),
    })?;
    Ok(())
}

#[async_trait]
impl MetadataStore for SqlStore {
    async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn create_project(&self, new: NewProject) -> StoreResult<Project> {
        let now = self.clock.now_ms();
        let project = Project {
            id: ProjectId::generate().to_string(),
            name: new.name.as_str().to_owned(),
            description: new.description.as_str().to_owned(),
            created_at: now,
            updated_at: now,
        };
        sqlx::query("INSERT INTO projects (id, name, description, created_at, updated_at) VALUES ($1, $2, $3, $4, $4)")
            .bind(project.id.clone())
            .bind(project.name.clone())
            .bind(project.description.clone())
            .bind(now)
            .execute(&self.pool)
            .await
            .map_err(|e| unique_conflict(e, || format!("a project named {:?} already exists", project.name)))?;
        Ok(project)
    }

    async fn list_projects(&self, page: &Page) -> StoreResult<Vec<Project>> {
        let sql =
            format!("SELECT {PROJECT_COLUMNS} FROM projects WHERE id > $1 ORDER BY id LIMIT $2");
        sqlx::query(&sql)
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(project_row)
            .collect()
    }

    async fn get_project(&self, id: ProjectId) -> StoreResult<Project> {
        let sql = format!("SELECT {PROJECT_COLUMNS} FROM projects WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("project", id))?;
        project_row(&row)
    }

    async fn update_project(&self, id: ProjectId, patch: ProjectPatch) -> StoreResult<Project> {
        let current = self.get_project(id).await?;
        let name = patch.name.map_or(current.name, |n| n.as_str().to_owned());
        let description = patch
            .description
            .map_or(current.description, |d| d.as_str().to_owned());
        sqlx::query(
            "UPDATE projects SET name = $1, description = $2, updated_at = $3 WHERE id = $4",
        )
        .bind(name.clone())
        .bind(description)
        .bind(self.clock.now_ms())
        .bind(id.to_string())
        .execute(&self.pool)
        .await
        .map_err(|e| unique_conflict(e, || format!("a project named {name:?} already exists")))?;
        self.get_project(id).await
    }

    async fn delete_project(&self, id: ProjectId, cascade: bool) -> StoreResult<()> {
        let children = self
            .count(
                "SELECT COUNT(*) FROM subjects WHERE project_id = $1",
                &id.to_string(),
            )
            .await?;
        if children > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "project {id} still has {children} subject(s); delete them first or pass cascade=true"
            )));
        }
        let done = sqlx::query("DELETE FROM projects WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("project", id));
        }
        Ok(())
    }

    async fn create_subject(&self, new: NewSubject) -> StoreResult<Subject> {
        self.get_project(new.project_id).await?;
        let now = self.clock.now_ms();
        let subject = Subject {
            id: SubjectId::generate().to_string(),
            project_id: new.project_id.to_string(),
            label: new.label.as_str().to_owned(),
            description: new.description.as_str().to_owned(),
            created_at: now,
            updated_at: now,
        };
        sqlx::query(
            "INSERT INTO subjects (id, project_id, label, description, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $5)",
        )
        .bind(subject.id.clone())
        .bind(subject.project_id.clone())
        .bind(subject.label.clone())
        .bind(subject.description.clone())
        .bind(now)
        .execute(&self.pool)
        .await
        .map_err(|e| match &e {
            _ if is_unique_violation(&e) => StoreError::Conflict(format!(
                "the project already has a subject labelled {:?}",
                subject.label
            )),
            sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
                not_found("project", new.project_id)
            }
            _ => e.into(),
        })?;
        Ok(subject)
    }

    async fn list_subjects(&self, project: ProjectId, page: &Page) -> StoreResult<Vec<Subject>> {
        self.get_project(project).await?;
        let sql = format!(
            "SELECT {SUBJECT_COLUMNS} FROM subjects WHERE project_id = $1 AND id > $2 ORDER BY id LIMIT $3"
        );
        sqlx::query(&sql)
            .bind(project.to_string())
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(subject_row)
            .collect()
    }

    async fn get_subject(&self, id: SubjectId) -> StoreResult<Subject> {
        let sql = format!("SELECT {SUBJECT_COLUMNS} FROM subjects WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("subject", id))?;
        subject_row(&row)
    }

    async fn update_subject(&self, id: SubjectId, patch: SubjectPatch) -> StoreResult<Subject> {
        let current = self.get_subject(id).await?;
        let label = patch.label.map_or(current.label, |l| l.as_str().to_owned());
        let description = patch
            .description
            .map_or(current.description, |d| d.as_str().to_owned());
        sqlx::query(
            "UPDATE subjects SET label = $1, description = $2, updated_at = $3 WHERE id = $4",
        )
        .bind(label.clone())
        .bind(description)
        .bind(self.clock.now_ms())
        .bind(id.to_string())
        .execute(&self.pool)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!("the project already has a subject labelled {label:?}")
            })
        })?;
        self.get_subject(id).await
    }

    async fn delete_subject(&self, id: SubjectId, cascade: bool) -> StoreResult<()> {
        let children = self
            .count(
                "SELECT COUNT(*) FROM sessions WHERE subject_id = $1",
                &id.to_string(),
            )
            .await?;
        if children > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "subject {id} still has {children} session(s); delete them first or pass cascade=true"
            )));
        }
        let done = sqlx::query("DELETE FROM subjects WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("subject", id));
        }
        Ok(())
    }

    async fn create_session(&self, new: NewSession) -> StoreResult<Session> {
        self.get_subject(new.subject_id).await?;
        let id = SessionId::generate();
        let now = self.clock.now_ms();
        let label = new.label.as_str().to_owned();
        sqlx::query(
            "INSERT INTO sessions (id, subject_id, label, acquired_on, description, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6, $6)",
        )
        .bind(id.to_string())
        .bind(new.subject_id.to_string())
        .bind(label.clone())
        .bind(new.acquired_on.map(|d| d.to_string()))
        .bind(new.description.as_str().to_owned())
        .bind(now)
        .execute(&self.pool)
        .await
        .map_err(|e| match &e {
            _ if is_unique_violation(&e) => {
                StoreError::Conflict(format!("the subject already has a session labelled {label:?}"))
            }
            sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
                not_found("subject", new.subject_id)
            }
            _ => e.into(),
        })?;
        self.get_session(id).await
    }

    async fn list_sessions(&self, subject: SubjectId, page: &Page) -> StoreResult<Vec<Session>> {
        self.get_subject(subject).await?;
        let sql = format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s JOIN subjects sub ON sub.id = s.subject_id
             WHERE s.subject_id = $1 AND s.id > $2 ORDER BY s.id LIMIT $3"
        );
        sqlx::query(&sql)
            .bind(subject.to_string())
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(session_row)
            .collect()
    }

    async fn get_session(&self, id: SessionId) -> StoreResult<Session> {
        let sql = format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s JOIN subjects sub ON sub.id = s.subject_id WHERE s.id = $1"
        );
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("session", id))?;
        session_row(&row)
    }

    async fn update_session(&self, id: SessionId, patch: SessionPatch) -> StoreResult<Session> {
        let current = self.get_session(id).await?;
        let label = patch.label.map_or(current.label, |l| l.as_str().to_owned());
        let acquired_on = match patch.acquired_on {
            Some(date) => date.map(|d| d.to_string()),
            None => current.acquired_on,
        };
        let description = patch
            .description
            .map_or(current.description, |d| d.as_str().to_owned());
        sqlx::query(
            "UPDATE sessions SET label = $1, acquired_on = $2, description = $3, updated_at = $4 WHERE id = $5",
        )
        .bind(label.clone())
        .bind(acquired_on)
        .bind(description)
        .bind(self.clock.now_ms())
        .bind(id.to_string())
        .execute(&self.pool)
        .await
        .map_err(|e| unique_conflict(e, || format!("the subject already has a session labelled {label:?}")))?;
        self.get_session(id).await
    }

    async fn delete_session(&self, id: SessionId, cascade: bool) -> StoreResult<()> {
        let assets = self
            .count(
                "SELECT COUNT(*) FROM assets WHERE session_id = $1",
                &id.to_string(),
            )
            .await?;
        let jobs = self
            .count(
                "SELECT COUNT(*) FROM jobs WHERE session_id = $1",
                &id.to_string(),
            )
            .await?;
        if assets + jobs > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "session {id} still has {assets} asset(s) and {jobs} job(s); delete them first or pass cascade=true"
            )));
        }
        let done = sqlx::query("DELETE FROM sessions WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("session", id));
        }
        Ok(())
    }

    async fn insert_asset(&self, new: NewAsset) -> StoreResult<Asset> {
        let now = self.clock.now_ms();
        let mut conn = self.pool.acquire().await?;
        insert_asset_row(&mut conn, &new, None, now).await?;
        drop(conn);
        self.get_asset(new.id).await
    }

    async fn list_assets(
        &self,
        session: SessionId,
        kind: Option<AssetKind>,
        page: &Page,
    ) -> StoreResult<Vec<Asset>> {
        self.get_session(session).await?;
        let after = page.after.clone().unwrap_or_default();
        let rows = match kind {
            Some(kind) => {
                let sql = format!(
                    "SELECT {ASSET_COLUMNS} FROM assets WHERE session_id = $1 AND kind = $2 AND id > $3
                     ORDER BY id LIMIT $4"
                );
                sqlx::query(&sql)
                    .bind(session.to_string())
                    .bind(kind.as_str())
                    .bind(after)
                    .bind(limit(page))
                    .fetch_all(&self.pool)
                    .await?
            }
            None => {
                let sql = format!(
                    "SELECT {ASSET_COLUMNS} FROM assets WHERE session_id = $1 AND id > $2 ORDER BY id LIMIT $3"
                );
                sqlx::query(&sql)
                    .bind(session.to_string())
                    .bind(after)
                    .bind(limit(page))
                    .fetch_all(&self.pool)
                    .await?
            }
        };
        rows.iter().map(asset_row).collect()
    }

    async fn get_asset(&self, id: AssetId) -> StoreResult<Asset> {
        let sql = format!("SELECT {ASSET_COLUMNS} FROM assets WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("asset", id))?;
        asset_row(&row)
    }

    async fn update_asset_metadata(
        &self,
        id: AssetId,
        metadata: serde_json::Value,
    ) -> StoreResult<Asset> {
        let done = sqlx::query("UPDATE assets SET metadata = $1 WHERE id = $2")
            .bind(metadata.to_string())
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("asset", id));
        }
        self.get_asset(id).await
    }

    async fn delete_asset(&self, id: AssetId) -> StoreResult<()> {
        let done = sqlx::query("DELETE FROM assets WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("asset", id));
        }
        Ok(())
    }

    async fn blob_is_referenced(&self, sha256: &Sha256) -> StoreResult<bool> {
        Ok(self
            .count(
                "SELECT COUNT(*) FROM assets WHERE sha256 = $1",
                sha256.as_str(),
            )
            .await?
            > 0)
    }
}

#[async_trait]
impl JobQueue for SqlStore {
    async fn submit(&self, new: NewJob) -> StoreResult<Job> {
        self.get_session(new.session_id).await?;
        let id = JobId::generate();
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO jobs (id, session_id, kind, parameters, state, progress, stage, attempt, max_attempts,
                               cancel_requested, created_by, created_at, updated_at)
             VALUES ($1, $2, $3, $4, 'queued', 0, 'queued', 0, $5, 0, $6, $7, $7)",
        )
        .bind(id.to_string())
        .bind(new.session_id.to_string())
        .bind(new.kind.as_str().to_owned())
        .bind(new.parameters.to_string())
        .bind(i64::from(new.max_attempts))
        .bind(new.created_by.as_str().to_owned())
        .bind(now)
        .execute(&mut *tx)
        .await?;
        for (position, asset) in new.inputs.iter().enumerate() {
            let owner: Option<String> = sqlx::query("SELECT session_id FROM assets WHERE id = $1")
                .bind(asset.to_string())
                .fetch_optional(&mut *tx)
                .await?
                .map(|r| r.try_get(0))
                .transpose()?;
            match owner {
                None => return Err(not_found("asset", asset)),
                Some(s) if s != new.session_id.to_string() => {
                    return Err(StoreError::Conflict(format!(
                        "asset {asset} belongs to session {s}, not to the job's session {}",
                        new.session_id
                    )))
                }
                Some(_) => {}
            }
            sqlx::query("INSERT INTO job_inputs (job_id, asset_id, position) VALUES ($1, $2, $3)")
                .bind(id.to_string())
                .bind(asset.to_string())
                .bind(position as i64)
                .execute(&mut *tx)
                .await
                .map_err(|e| {
                    unique_conflict(e, || {
                        format!("asset {asset} is listed twice among the inputs")
                    })
                })?;
        }
        tx.commit().await?;
        self.get_job(id).await
    }

    async fn get_job(&self, id: JobId) -> StoreResult<Job> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("job", id))?;
        self.fill_job_assets(job_row(&row)?).await
    }

    async fn list_jobs(&self, filter: &JobFilter, page: &Page) -> StoreResult<Vec<Job>> {
        let mut sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id > $1");
        let mut binds = vec![page.after.clone().unwrap_or_default()];
        if let Some(session) = filter.session_id {
            binds.push(session.to_string());
            sql.push_str(&format!(" AND session_id = ${}", binds.len()));
        }
        if let Some(state) = filter.state {
            binds.push(state.as_str().to_owned());
            sql.push_str(&format!(" AND state = ${}", binds.len()));
        }
        sql.push_str(&format!(" ORDER BY id LIMIT ${}", binds.len() + 1));
        let mut query = sqlx::query(&sql);
        for b in binds {
            query = query.bind(b);
        }
        let rows = query.bind(limit(page)).fetch_all(&self.pool).await?;
        let mut jobs = Vec::with_capacity(rows.len());
        for row in &rows {
            jobs.push(self.fill_job_assets(job_row(row)?).await?);
        }
        Ok(jobs)
    }

    async fn jobs_changed_since(&self, since: i64, limit: u32) -> StoreResult<Vec<Job>> {
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE updated_at > $1 ORDER BY updated_at, id LIMIT $2"
        );
        let rows = sqlx::query(&sql)
            .bind(since)
            .bind(i64::from(limit))
            .fetch_all(&self.pool)
            .await?;
        let mut jobs = Vec::with_capacity(rows.len());
        for row in &rows {
            jobs.push(self.fill_job_assets(job_row(row)?).await?);
        }
        Ok(jobs)
    }

    async fn request_cancel(&self, id: JobId) -> StoreResult<Job> {
        let now = self.clock.now_ms();
        let done = sqlx::query(
            "UPDATE jobs SET cancel_requested = 1, updated_at = $1,
                 state = CASE WHEN state = 'queued' THEN 'cancelled' ELSE state END,
                 finished_at = CASE WHEN state = 'queued' THEN $1 ELSE finished_at END,
                 stage = CASE WHEN state = 'queued' THEN 'cancelled' ELSE stage END
             WHERE id = $2",
        )
        .bind(now)
        .bind(id.to_string())
        .execute(&self.pool)
        .await?;
        if done.rows_affected() == 0 {
            return Err(not_found("job", id));
        }
        self.get_job(id).await
    }

    async fn claim(&self, owner: &str, lease_ms: i64) -> StoreResult<Option<(Lease, Job)>> {
        let now = self.clock.now_ms();
        self.reap_expired(now).await?;
        let claimed = sqlx::query(self.backend.claim_sql())
            .bind(owner.to_owned())
            .bind(now + lease_ms)
            .bind(now)
            .fetch_optional(&self.pool)
            .await?;
        let Some(row) = claimed else { return Ok(None) };
        let id: String = row.try_get("id")?;
        let attempt: i64 = row.try_get("attempt")?;
        let job_id = JobId::parse(&id).map_err(|e| StoreError::Corrupt(e.to_string()))?;
        let lease = Lease {
            job_id,
            attempt,
            owner: owner.to_owned(),
        };
        Ok(Some((lease, self.get_job(job_id).await?)))
    }

    async fn heartbeat(
        &self,
        lease: &Lease,
        lease_ms: i64,
        progress: f64,
        stage: &str,
    ) -> StoreResult<Heartbeat> {
        let now = self.clock.now_ms();
        let row = sqlx::query(
            "UPDATE jobs SET lease_expires_at = $1,
                 updated_at = CASE WHEN progress <> $2 OR stage <> $3 THEN $4 ELSE updated_at END,
                 progress = $2, stage = $3
             WHERE id = $5 AND attempt = $6 AND lease_owner = $7 AND state = 'running'
             RETURNING cancel_requested",
        )
        .bind(now + lease_ms)
        .bind(progress.clamp(0.0, 1.0))
        .bind(stage.to_owned())
        .bind(now)
        .bind(lease.job_id.to_string())
        .bind(lease.attempt)
        .bind(lease.owner.clone())
        .fetch_optional(&self.pool)
        .await?;
        Ok(match row {
            Some(row) => Heartbeat::Held {
                cancel_requested: row.try_get::<i64, _>(0)? != 0,
            },
            None => Heartbeat::Lost,
        })
    }

    async fn finish(&self, lease: &Lease, finish: Finish) -> StoreResult<bool> {
        let now = self.clock.now_ms();
        let (state, progress_sql, error, result, outputs) = match finish {
            Finish::Succeeded { result, outputs } => {
                ("succeeded", "1", None, Some(result.to_string()), outputs)
            }
            Finish::Failed { error } => ("failed", "progress", Some(error), None, Vec::new()),
            Finish::Cancelled => ("cancelled", "progress", None, None, Vec::new()),
            Finish::Released => ("queued", "progress", None, None, Vec::new()),
        };
        let finished_at = (state != "queued").then_some(now);
        let sql = format!(
            "UPDATE jobs SET state = $1, progress = {progress_sql}, stage = $1, finished_at = $2, updated_at = $3,
                 error = $4, result = $5, lease_owner = NULL, lease_expires_at = NULL
             WHERE id = $6 AND attempt = $7 AND lease_owner = $8 AND state = 'running'"
        );
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(&sql)
            .bind(state)
            .bind(finished_at)
            .bind(now)
            .bind(error)
            .bind(result)
            .bind(lease.job_id.to_string())
            .bind(lease.attempt)
            .bind(lease.owner.clone())
            .execute(&mut *tx)
            .await?;
        if done.rows_affected() != 1 {
            tx.rollback().await?;
            return Ok(false);
        }
        let job_id = lease.job_id.to_string();
        for output in &outputs {
            insert_asset_row(&mut tx, output, Some(&job_id), now).await?;
        }
        tx.commit().await?;
        Ok(true)
    }

    async fn append_log(
        &self,
        job: JobId,
        attempt: i64,
        level: &str,
        message: &str,
    ) -> StoreResult<()> {
        sqlx::query("INSERT INTO job_logs (job_id, attempt, at, level, message) VALUES ($1, $2, $3, $4, $5)")
            .bind(job.to_string())
            .bind(attempt)
            .bind(self.clock.now_ms())
            .bind(level.to_owned())
            .bind(message.to_owned())
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    async fn read_log(&self, job: JobId, after: i64, limit: u32) -> StoreResult<Vec<JobLogEntry>> {
        self.get_job(job).await?;
        sqlx::query(
            "SELECT id, attempt, at, level, message FROM job_logs WHERE job_id = $1 AND id > $2 ORDER BY id LIMIT $3",
        )
        .bind(job.to_string())
        .bind(after)
        .bind(i64::from(limit.clamp(1, 10_000)))
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| {
            Ok(JobLogEntry {
                seq: r.try_get("id")?,
                attempt: r.try_get("attempt")?,
                at: r.try_get("at")?,
                level: r.try_get("level")?,
                message: r.try_get("message")?,
            })
        })
        .collect()
    }

    async fn job_inputs(&self, job: JobId) -> StoreResult<Vec<Asset>> {
        let sql = format!(
            "SELECT {} FROM assets a JOIN job_inputs i ON i.asset_id = a.id WHERE i.job_id = $1 ORDER BY i.position",
            ASSET_COLUMNS
                .split(", ")
                .map(|c| format!("a.{c}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        sqlx::query(&sql)
            .bind(job.to_string())
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(asset_row)
            .collect()
    }

    async fn count_by_state(&self) -> StoreResult<Vec<(JobState, i64)>> {
        let rows = sqlx::query("SELECT state, COUNT(*) FROM jobs GROUP BY state")
            .fetch_all(&self.pool)
            .await?;
        let mut counts: Vec<(JobState, i64)> = JobState::ALL.iter().map(|s| (*s, 0)).collect();
        for row in rows {
            let state: String = row.try_get(0)?;
            let n: i64 = row.try_get(1)?;
            if let Ok(state) = JobState::from_str(&state) {
                if let Some(slot) = counts.iter_mut().find(|(s, _)| *s == state) {
                    slot.1 = n;
                }
            }
        }
        Ok(counts)
    }
}
