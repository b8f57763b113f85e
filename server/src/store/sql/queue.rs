//! Jobs: submission, claiming under a lease, heartbeats, finishing, and their logs.

use std::str::FromStr;

use async_trait::async_trait;

use sqlx::FromRow;

use super::rows::{
    asset_row, insert_poses, job_row, pose_row, JobLogRow, ASSET_COLUMNS, JOB_COLUMNS, POSE_COLUMNS,
};
use super::*;

#[async_trait]
impl JobQueue for SqlStore {
    async fn submit(&self, new: NewJob) -> StoreResult<Job> {
        let session = self.get_session(new.session_id).await?;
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
            let owner: Option<String> =
                sqlx::query("SELECT session_id FROM assets WHERE id = $1 AND deleted_at IS NULL")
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
        // Read inside the transaction: once it commits, an idle worker may claim the job before a read after it.
        // The answer is the job as submitted: queued, with the inputs just written and no results yet.
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_one(&mut *tx)
            .await?;
        let mut job = job_row(&row)?;
        job.input_asset_ids = new.inputs;
        job.result_asset_ids = Vec::new();
        let change = super::audit::Change {
            by: &new.created_by,
            action: "submit",
            entity: "job",
            entity_id: id.to_string(),
            project_id: Some(session.project_id.to_string()),
            before: None,
            after: super::audit::snapshot(&job),
        };
        super::audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(job)
    }

    async fn get_job(&self, id: JobId) -> StoreResult<Job> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = self.fetch_by_id(&sql, "job", id).await?;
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
        if filter.reach != Reach::All {
            let within = reach_clause(&filter.reach, "b.project_id", binds.len() + 1);
            sql.push_str(&format!(
                " AND session_id IN (SELECT s.id FROM sessions s JOIN subjects b ON b.id = s.subject_id
                                     WHERE 1 = 1{within})"
            ));
            binds.extend(reach_ids(&filter.reach));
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

    async fn request_cancel(&self, id: JobId, by: &UserName) -> StoreResult<Job> {
        let before = self.get_job(id).await?;
        let project = self.get_session(before.session_id).await?.project_id;
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE jobs SET cancel_requested = 1, updated_at = $1,
                 state = CASE WHEN state = 'queued' THEN 'cancelled' ELSE state END,
                 finished_at = CASE WHEN state = 'queued' THEN $1 ELSE finished_at END,
                 stage = CASE WHEN state = 'queued' THEN 'cancelled' ELSE stage END
             WHERE id = $2",
        )
        .bind(now)
        .bind(id.to_string())
        .execute(&mut *tx)
        .await?;
        one_row(done, "job", id)?;
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_one(&mut *tx)
            .await?;
        let mut after = job_row(&row)?;
        after.input_asset_ids = before.input_asset_ids.clone();
        after.result_asset_ids = before.result_asset_ids.clone();
        let change = super::audit::Change {
            by,
            action: "cancel",
            entity: "job",
            entity_id: id.to_string(),
            project_id: Some(project.to_string()),
            before: super::audit::snapshot(&before),
            after: super::audit::snapshot(&after),
        };
        super::audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(after)
    }

    async fn claim(&self, owner: &str, lease_ms: i64) -> StoreResult<Option<(Lease, Job)>> {
        let now = self.clock.now_ms();
        self.reap_expired(now).await?;
        let claimed = sqlx::query(self.backend.claim_sql())
            .bind(owner.to_owned())
            .bind(now + lease_ms)
            .bind(now)
            .fetch_optional(&self.writer)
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

    async fn running_leases(&self) -> StoreResult<Vec<Lease>> {
        let rows: Vec<(String, i64, Option<String>)> = sqlx::query_as(
            "SELECT id, attempt, lease_owner FROM jobs WHERE state = 'running' ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|(id, attempt, owner)| {
                Ok(Lease {
                    job_id: JobId::parse(&id).map_err(|e| StoreError::Corrupt(e.to_string()))?,
                    attempt,
                    owner: owner.unwrap_or_default(),
                })
            })
            .collect()
    }

    async fn expire_lease(&self, lease: &Lease) -> StoreResult<bool> {
        let done = sqlx::query(
            "UPDATE jobs SET lease_expires_at = 0
             WHERE id = $1 AND attempt = $2 AND lease_owner = $3 AND state = 'running'",
        )
        .bind(lease.job_id.to_string())
        .bind(lease.attempt)
        .bind(lease.owner.clone())
        .execute(&self.writer)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn heartbeat(
        &self,
        lease: &Lease,
        lease_ms: i64,
        progress: f64,
        stage: &str,
        live_port: Option<u16>,
    ) -> StoreResult<Heartbeat> {
        let now = self.clock.now_ms();
        // A port of -1 stands for none: `IS DISTINCT FROM` is PostgreSQL's and `IS NOT` SQLite's.
        let row = sqlx::query(
            "UPDATE jobs SET lease_expires_at = $1,
                 updated_at = CASE WHEN progress <> $2 OR stage <> $3 OR COALESCE(live_port, -1) <> $8
                     THEN $4 ELSE updated_at END,
                 progress = $2, stage = $3, live_port = NULLIF($8, -1)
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
        .bind(live_port.map_or(-1, i64::from))
        .fetch_optional(&self.writer)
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
        let (state, progress_sql, error, result, outputs, poses) = match finish {
            Finish::Succeeded {
                result,
                outputs,
                poses,
            } => (
                "succeeded",
                "1",
                None,
                Some(result.to_string()),
                outputs,
                poses,
            ),
            Finish::Failed { error } => (
                "failed",
                "progress",
                Some(error),
                None,
                Vec::new(),
                Vec::new(),
            ),
            Finish::Cancelled => ("cancelled", "progress", None, None, Vec::new(), Vec::new()),
            Finish::Released => ("queued", "progress", None, None, Vec::new(), Vec::new()),
        };
        let finished_at = (state != "queued").then_some(now);
        // A job released by a shutdown did not fail: the attempt it was on is given back, so that restarts
        // never use up its attempts.
        let attempt_sql = if state == "queued" {
            "attempt - 1"
        } else {
            "attempt"
        };
        let sql = format!(
            "UPDATE jobs SET state = $1, progress = {progress_sql}, stage = $1, finished_at = $2, updated_at = $3,
                 error = $4, result = $5, lease_owner = NULL, lease_expires_at = NULL, live_port = NULL,
                 attempt = {attempt_sql}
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
        insert_poses(&mut tx, &job_id, &poses).await?;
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
            .execute(&self.writer)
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
        .map(|r| Ok(JobLogRow::from_row(r)?.into()))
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

    async fn job_poses(
        &self,
        job: JobId,
        frames: std::ops::Range<i64>,
        mode: Option<&str>,
        limit: u32,
    ) -> StoreResult<Vec<RegisteredPose>> {
        self.get_job(job).await?;
        let mut sql = format!(
            "SELECT {POSE_COLUMNS} FROM registered_poses WHERE job_id = $1 AND frame >= $2 AND frame < $3"
        );
        if mode.is_some() {
            sql.push_str(" AND mode = $5");
        }
        sql.push_str(" ORDER BY frame, CASE field WHEN 'bottom' THEN 1 ELSE 0 END, mode LIMIT $4");
        let mut query = sqlx::query(&sql)
            .bind(job.to_string())
            .bind(frames.start)
            .bind(frames.end)
            .bind(i64::from(limit.clamp(1, 100_000)));
        if let Some(mode) = mode {
            query = query.bind(mode.to_owned());
        }
        query
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(pose_row)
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
