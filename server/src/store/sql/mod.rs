//! The SQL store over sqlx's `Any` driver: one body of SQL written in the dialect SQLite and PostgreSQL
//! share (`$n` placeholders, `RETURNING`, BIGINT epoch-millisecond times, JSON kept as TEXT), with the few
//! statements that must differ chosen by [`Backend`]. Both backends run the same test suite.
//!
//! Why `Any` rather than two typed pools: the queries are identical but for job claiming and transaction
//! start, and two copies of every query would drift apart. The catalogue (projects, subjects, sessions,
//! assets) and the queue (jobs, their inputs and logs) are implemented apart; rows are read by sqlx
//! ([`rows`]) and turned into the store's records through the domain's constructors.

mod accounts;
mod audit;
mod catalogue;
mod dataset_versions;
mod frame_labels;
mod memberships;
mod queue;
mod resumable_uploads;
mod rows;
mod tags;

use std::sync::Arc;
use std::time::Duration;

use sqlx::any::AnyPoolOptions;
use sqlx::migrate::Migrator;
use sqlx::{AnyPool, Row};

use super::clock::{Clock, SystemClock};
use super::*;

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
        // The oldest runnable job: queued, or running under a lease that expired with attempts left.
        macro_rules! claim {
            ($lock:literal, $recheck:literal) => {
                concat!(
                    "UPDATE jobs SET state = 'running', attempt = attempt + 1, lease_owner = $1,
                        lease_expires_at = $2, started_at = COALESCE(started_at, $3), updated_at = $3,
                        stage = 'started', progress = 0, live_port = NULL
                     WHERE id = (SELECT id FROM jobs
                                 WHERE cancel_requested = 0
                                   AND (state = 'queued'
                                        OR (state = 'running' AND lease_expires_at < $3 AND attempt < max_attempts))
                                 ORDER BY created_at, id LIMIT 1 ",
                    $lock,
                    ")",
                    $recheck,
                    " RETURNING id, attempt"
                )
            };
        }
        match self {
            Self::Sqlite => claim!("", ""),
            // Another claimer may have taken the row between the subquery and the lock: check it again.
            Self::Postgres => claim!(
                "FOR UPDATE SKIP LOCKED",
                " AND cancel_requested = 0
                   AND (state = 'queued' OR (state = 'running' AND lease_expires_at < $3))"
            ),
        }
    }
}

#[derive(Clone)]
pub struct SqlStore {
    pool: AnyPool,
    /// What writes go through. SQLite lets one writer in at a time, and a writer that finds the lock taken
    /// sleeps in SQLite's busy handler (1, 2, 5 … 100 ms at a go) and tries again: with twenty at once, the
    /// unlucky waited over a second. On SQLite this is a pool of its own with one connection, whose queue hands
    /// the lock over in order of arrival the moment it is free; on PostgreSQL, which writes concurrently, the
    /// same pool as reads.
    writer: AnyPool,
    backend: Backend,
    clock: Arc<dyn Clock>,
}

impl std::fmt::Debug for SqlStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqlStore")
            .field("backend", &self.backend)
            .finish()
    }
}

/// An insert refused for a parent that is not there (a foreign key) is that parent not found.
fn parent_missing(
    entity: &'static str,
    id: impl ToString,
) -> impl FnOnce(sqlx::Error) -> StoreError {
    let id = id.to_string();
    move |e| match &e {
        sqlx::Error::Database(db) if db.is_foreign_key_violation() => not_found(entity, id),
        _ => StoreError::Database(e),
    }
}

fn not_found(entity: &'static str, id: impl ToString) -> StoreError {
    StoreError::NotFound {
        entity,
        id: id.to_string(),
    }
}

/// A statement by id changed its row, or the id names nothing.
fn one_row(
    done: sqlx::any::AnyQueryResult,
    entity: &'static str,
    id: impl std::fmt::Display,
) -> StoreResult<()> {
    if done.rows_affected() == 0 {
        return Err(not_found(entity, id));
    }
    Ok(())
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

/// ` AND column IN ($first, …)` for a reach of some projects (nothing for all of them, and a clause no row
/// meets for none); [`reach_ids`] gives the values to bind, in order.
fn reach_clause(reach: &Reach, column: &str, first: usize) -> String {
    match reach {
        Reach::All => String::new(),
        Reach::Only(ids) if ids.is_empty() => " AND 1 = 0".to_owned(),
        Reach::Only(ids) => {
            let places: Vec<String> = (0..ids.len()).map(|i| format!("${}", first + i)).collect();
            format!(" AND {column} IN ({})", places.join(", "))
        }
    }
}

fn reach_ids(reach: &Reach) -> Vec<String> {
    match reach {
        Reach::All => Vec::new(),
        Reach::Only(ids) => ids.iter().map(ProjectId::to_string).collect(),
    }
}

/// A SQLite URL that names no `mode` opens read-write and creates the file, as a first run expects; one that names
/// a mode (`ro`, say) is the operator's choice and is kept.
fn creating_sqlite_file(url: &str, backend: Backend) -> String {
    if backend != Backend::Sqlite || url.contains("mode=") || url.contains(":memory:") {
        return url.to_owned();
    }
    let separator = if url.contains('?') { '&' } else { '?' };
    format!("{url}{separator}mode=rwc")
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
        let url = &creating_sqlite_file(url, backend);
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
        backend.migrator().run(&pool).await?;
        let writer = match backend {
            Backend::Sqlite => {
                AnyPoolOptions::new()
                    .max_connections(1)
                    .acquire_timeout(Duration::from_secs(30))
                    .connect(url)
                    .await?
            }
            Backend::Postgres => pool.clone(),
        };
        Ok(Self {
            pool,
            writer,
            backend,
            clock: Arc::new(SystemClock),
        })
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
        self.writer.close().await;
        self.pool.close().await;
    }

    async fn begin_write(&self) -> StoreResult<sqlx::Transaction<'static, sqlx::Any>> {
        Ok(self.writer.begin_with(self.backend.begin_write()).await?)
    }

    /// The one row `sql` selects by `$1 = id`, or not found as `entity`.
    async fn fetch_by_id(
        &self,
        sql: &str,
        entity: &'static str,
        id: impl std::fmt::Display,
    ) -> StoreResult<sqlx::any::AnyRow> {
        sqlx::query(sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found(entity, id))
    }

    /// Deletes the row of `table` with this id, or says it was not found as `entity`.
    /// Deletes the record at `version` and records `change`, in one transaction; a record that has moved on
    /// meanwhile is left as it is.
    async fn delete_guarded(
        &self,
        table: &'static str,
        entity: &'static str,
        id: &(dyn std::fmt::Display + Sync),
        version: i64,
        expected: Option<i64>,
        change: audit::Change<'_>,
    ) -> StoreResult<()> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(&format!(
            "DELETE FROM {table} WHERE id = $1 AND version = $2"
        ))
        .bind(id.to_string())
        .bind(version)
        .execute(&mut *tx)
        .await?;
        if done.rows_affected() == 0 {
            drop(tx);
            return Err(self.why_unchanged(table, entity, id, expected).await);
        }
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(())
    }

    /// Refuses an edit made against another version than the record's `current` one.
    fn check_version(
        entity: &'static str,
        id: &dyn std::fmt::Display,
        current: i64,
        expected: Option<i64>,
    ) -> StoreResult<()> {
        match expected {
            Some(expected) if expected != current => Err(StoreError::Stale {
                entity,
                id: id.to_string(),
                expected,
                current,
            }),
            _ => Ok(()),
        }
    }

    /// Why a change guarded by `WHERE id = … AND version = …` touched no row: the record is gone, or it has
    /// moved past the version the change was made against.
    async fn why_unchanged(
        &self,
        table: &'static str,
        entity: &'static str,
        id: &(dyn std::fmt::Display + Sync),
        expected: Option<i64>,
    ) -> StoreError {
        let current: Result<Option<i64>, sqlx::Error> =
            sqlx::query_scalar(&format!("SELECT version FROM {table} WHERE id = $1"))
                .bind(id.to_string())
                .fetch_optional(&self.pool)
                .await;
        match (current, expected) {
            (Err(e), _) => e.into(),
            (Ok(None), _) => not_found(entity, id),
            (Ok(Some(current)), Some(expected)) => StoreError::Stale {
                entity,
                id: id.to_string(),
                expected,
                current,
            },
            // Changed between this edit's read and its write, by another writer; this one named no version.
            (Ok(Some(_)), None) => StoreError::Conflict(format!(
                "{entity} {id} changed while this edit was made; send it again"
            )),
        }
    }

    /// How many rows of `table` have `column = id`.
    async fn rows_of(
        &self,
        table: &'static str,
        column: &'static str,
        id: impl std::fmt::Display,
    ) -> StoreResult<i64> {
        self.count(
            &format!("SELECT COUNT(*) FROM {table} WHERE {column} = $1"),
            &id.to_string(),
        )
        .await
    }

    async fn count(&self, sql: &str, id: &str) -> StoreResult<i64> {
        Ok(sqlx::query(sql)
            .bind(id.to_owned())
            .fetch_one(&self.pool)
            .await?
            .try_get(0)?)
    }

    async fn fill_job_assets(&self, mut job: Job) -> StoreResult<Job> {
        let ids = |rows: Vec<sqlx::any::AnyRow>| -> StoreResult<Vec<AssetId>> {
            rows.iter()
                .map(|r| {
                    AssetId::parse(&r.try_get::<String, _>(0)?)
                        .map_err(|e| StoreError::Corrupt(e.to_string()))
                })
                .collect()
        };
        job.input_asset_ids = ids(sqlx::query(
            "SELECT asset_id FROM job_inputs WHERE job_id = $1 ORDER BY position",
        )
        .bind(job.id.to_string())
        .fetch_all(&self.pool)
        .await?)?;
        job.result_asset_ids = ids(sqlx::query(
            "SELECT id FROM assets WHERE produced_by_job = $1 ORDER BY id",
        )
        .bind(job.id.to_string())
        .fetch_all(&self.pool)
        .await?)?;
        Ok(job)
    }

    /// Settles the running jobs whose lease ran out: cancelled if that was asked, failed if no attempt is left,
    /// otherwise queued again. Each says so in its log, so that a job that lost its worker shows why it ran twice.
    async fn reap_expired(&self, now: i64) -> StoreResult<()> {
        let expired: Vec<(String, i64, i64, i64, Option<String>)> = sqlx::query_as(
            "SELECT id, attempt, max_attempts, cancel_requested, lease_owner FROM jobs
             WHERE state = 'running' AND lease_expires_at < $1",
        )
        .bind(now)
        .fetch_all(&self.pool)
        .await?;
        for (id, attempt, max_attempts, cancel_requested, owner) in expired {
            let owner = owner.unwrap_or_default();
            let (state, error, message) = if cancel_requested != 0 {
                (
                    "cancelled",
                    None,
                    format!("the worker running attempt {attempt} ({owner}) stopped answering; the job was being cancelled"),
                )
            } else if attempt >= max_attempts {
                (
                    "failed",
                    Some(format!(
                        "the worker running attempt {attempt} stopped answering and no attempts are left"
                    )),
                    format!("the worker running attempt {attempt} ({owner}) stopped answering; {max_attempts} attempt(s) used, the job fails"),
                )
            } else {
                (
                    "queued",
                    None,
                    format!("the worker running attempt {attempt} ({owner}) stopped answering; the job is queued for attempt {}", attempt + 1),
                )
            };
            let finished_at = (state != "queued").then_some(now);
            let mut tx = self.begin_write().await?;
            // Guarded by the attempt and the expiry, so that of several processes reaping at once one settles it.
            let done = sqlx::query(
                "UPDATE jobs SET state = $1, stage = $1, finished_at = $2, updated_at = $3, lease_owner = NULL,
                     lease_expires_at = NULL, error = COALESCE($4, error)
                 WHERE id = $5 AND attempt = $6 AND state = 'running' AND lease_expires_at < $3",
            )
            .bind(state)
            .bind(finished_at)
            .bind(now)
            .bind(error)
            .bind(id.clone())
            .bind(attempt)
            .execute(&mut *tx)
            .await?;
            if done.rows_affected() != 1 {
                tx.rollback().await?;
                continue;
            }
            sqlx::query(
                "INSERT INTO job_logs (job_id, attempt, at, level, message) VALUES ($1, $2, $3, 'warn', $4)",
            )
            .bind(id.clone())
            .bind(attempt)
            .bind(now)
            .bind(message.clone())
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            tracing::warn!(job = %id, attempt, "lease lost: {message}");
        }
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
    .execute(&mut *conn)
    .await
    .map_err(parent_missing("session", new.session_id))?;
    if let Some(original) = &new.original {
        sqlx::query(
            "INSERT INTO asset_originals (asset_id, sha256, size_bytes, file_name, created_at)
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(new.id.to_string())
        .bind(original.blob.sha256.as_str().to_owned())
        .bind(original.blob.size as i64)
        .bind(original.file_name.clone())
        .bind(now)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_sqlite_url_without_a_mode_creates_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("given.db");
        let store = SqlStore::connect(&format!("sqlite://{}", path.display()), 2)
            .await
            .unwrap();
        store.close().await;
        assert!(path.exists());
        assert_eq!(
            creating_sqlite_file("sqlite:///a/b.db?mode=ro", Backend::Sqlite),
            "sqlite:///a/b.db?mode=ro"
        );
        assert_eq!(
            creating_sqlite_file("sqlite:///a/b.db?cache=shared", Backend::Sqlite),
            "sqlite:///a/b.db?cache=shared&mode=rwc"
        );
        assert_eq!(
            creating_sqlite_file("postgres://h/db", Backend::Postgres),
            "postgres://h/db"
        );
    }
}
