//! Frame labels in SQL: an append-only table whose unique (field, rater, version) keeps two writers from both
//! appending the same next version.

use async_trait::async_trait;
use carina_core::registration::{FieldParity, Mode};

use super::*;
use crate::domain::{Judgement, UserId};
use crate::store::frame_labels::{FrameLabel, FrameLabelStore, NewFrameLabel};

const LABEL_COLUMNS: &str =
    "l.job_id, l.frame, l.field, l.rater_id, l.rater, l.version, l.mode, l.verdict, l.roll_deg, l.reasons, l.note, l.at";

fn corrupt(what: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(format!("frame label: {what}"))
}

fn label_row(row: &sqlx::any::AnyRow) -> StoreResult<FrameLabel> {
    let text = |name: &str| -> StoreResult<String> { Ok(row.try_get::<String, _>(name)?) };
    let reasons: Vec<String> = serde_json::from_str(&text("reasons")?).map_err(corrupt)?;
    let field = text("field")?;
    let mode = text("mode")?;
    Ok(FrameLabel {
        job_id: JobId::parse(&text("job_id")?).map_err(corrupt)?,
        frame: row.try_get("frame")?,
        field: FieldParity::parse(&field).ok_or_else(|| corrupt(format!("field {field:?}")))?,
        rater_id: UserId::parse(&text("rater_id")?).map_err(corrupt)?,
        rater: UserName::parse(&text("rater")?).map_err(corrupt)?,
        version: row.try_get("version")?,
        mode: Mode::parse(&mode).ok_or_else(|| corrupt(format!("mode {mode:?}")))?,
        judgement: Judgement::parse(
            &text("verdict")?,
            row.try_get("roll_deg")?,
            &reasons,
            &text("note")?,
        )
        .map_err(corrupt)?,
        at: row.try_get("at")?,
    })
}

fn snapshot(label: &FrameLabel) -> serde_json::Value {
    let j = &label.judgement;
    serde_json::json!({
        "frame": label.frame, "field": label.field.name(), "rater": label.rater.as_str(),
        "version": label.version, "mode": label.mode.name(), "verdict": j.verdict.as_str(),
        "roll_deg": j.roll_deg, "reasons": j.reasons.iter().map(|r| r.as_str()).collect::<Vec<_>>(),
        "note": j.note,
    })
}

#[async_trait]
impl FrameLabelStore for SqlStore {
    async fn label_field(
        &self,
        new: NewFrameLabel,
        expected: Option<i64>,
    ) -> StoreResult<FrameLabel> {
        let project: Option<String> = sqlx::query_scalar(
            "SELECT b.project_id FROM jobs j JOIN sessions s ON s.id = j.session_id
             JOIN subjects b ON b.id = s.subject_id WHERE j.id = $1",
        )
        .bind(new.job_id.to_string())
        .fetch_optional(&self.pool)
        .await?;
        let project = project.ok_or_else(|| not_found("job", new.job_id))?;
        // The label it follows is read before the write lock is taken, so that the one writer SQLite allows holds
        // it for two inserts only. That is safe because versions are only ever appended: if another writer
        // appends the same next version first, the unique key refuses this one, which is then stale against an
        // expected version, or, with none expected, tried again on top of the newer one. Each refusal means another
        // writer's version went in, so the tries are bounded by the writers at once; the cap only guards the loop.
        const TRIES: usize = 64;
        let mut attempts = 0;
        loop {
            attempts += 1;
            let retry = attempts < TRIES;
            if let Some(label) = self.append_label(&new, expected, &project, retry).await? {
                return Ok(label);
            }
        }
    }

    async fn current_labels(
        &self,
        job: JobId,
        rater: Option<UserId>,
    ) -> StoreResult<Vec<FrameLabel>> {
        let by_rater = if rater.is_some() {
            " AND l.rater_id = $2"
        } else {
            ""
        };
        let sql = format!(
            "SELECT {LABEL_COLUMNS} FROM frame_labels l
             WHERE l.job_id = $1{by_rater} AND l.version = (
                 SELECT MAX(m.version) FROM frame_labels m
                 WHERE m.job_id = l.job_id AND m.frame = l.frame AND m.field = l.field
                   AND m.rater_id = l.rater_id)
             ORDER BY l.frame, l.field, l.rater"
        );
        let mut query = sqlx::query(&sql).bind(job.to_string());
        if let Some(rater) = rater {
            query = query.bind(rater.to_string());
        }
        query
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(label_row)
            .collect()
    }

    async fn label_history(
        &self,
        job: JobId,
        frame: i64,
        field: FieldParity,
    ) -> StoreResult<Vec<FrameLabel>> {
        let sql = format!(
            "SELECT {LABEL_COLUMNS} FROM frame_labels l
             WHERE l.job_id = $1 AND l.frame = $2 AND l.field = $3 ORDER BY l.at, l.rater, l.version"
        );
        sqlx::query(&sql)
            .bind(job.to_string())
            .bind(frame)
            .bind(field.name())
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(label_row)
            .collect()
    }
}

impl SqlStore {
    /// Appends the next version of `new`'s label, or `None` when another writer appended it first and `retry`
    /// says to read again.
    async fn append_label(
        &self,
        new: &NewFrameLabel,
        expected: Option<i64>,
        project: &str,
        retry: bool,
    ) -> StoreResult<Option<FrameLabel>> {
        let sql = format!(
            "SELECT {LABEL_COLUMNS} FROM frame_labels l
             WHERE l.job_id = $1 AND l.frame = $2 AND l.field = $3 AND l.rater_id = $4
             ORDER BY l.version DESC LIMIT 1"
        );
        let before = sqlx::query(&sql)
            .bind(new.job_id.to_string())
            .bind(new.frame)
            .bind(new.field.name())
            .bind(new.rater_id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .map(|row| label_row(&row))
            .transpose()?;
        let current = before.as_ref().map_or(0, |l| l.version);
        let entity_id = format!("{}/{}/{}", new.job_id, new.frame, new.field.name());
        if let Some(expected) = expected.filter(|e| *e != current) {
            return Err(StoreError::Stale {
                entity: "label",
                id: entity_id,
                expected,
                current,
            });
        }
        let now = self.clock.now_ms();
        let label = FrameLabel {
            job_id: new.job_id,
            frame: new.frame,
            field: new.field,
            rater_id: new.rater_id,
            rater: new.rater.clone(),
            version: current + 1,
            mode: new.mode,
            judgement: new.judgement.clone(),
            at: now,
        };
        let reasons: Vec<&str> = label.judgement.reasons.iter().map(|r| r.as_str()).collect();
        // A roll is bound only when there is one: PostgreSQL keeps the first parameter types a cached statement
        // was run with, and a NULL bound first would refuse a number bound later ("incorrect binary data
        // format"), so the two shapes are two statements.
        let roll = if label.judgement.roll_deg.is_some() {
            "$13"
        } else {
            "NULL"
        };
        let sql = format!(
            "INSERT INTO frame_labels (id, job_id, frame, field, rater_id, rater, version, mode, verdict,
                                       reasons, note, at, roll_deg)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, {roll})"
        );
        let mut insert = sqlx::query(&sql)
            .bind(uuid::Uuid::now_v7().to_string())
            .bind(label.job_id.to_string())
            .bind(label.frame)
            .bind(label.field.name())
            .bind(label.rater_id.to_string())
            .bind(label.rater.as_str().to_owned())
            .bind(label.version)
            .bind(label.mode.name())
            .bind(label.judgement.verdict.as_str())
            .bind(serde_json::Value::from(reasons).to_string())
            .bind(label.judgement.note.clone())
            .bind(now);
        if let Some(roll) = label.judgement.roll_deg {
            insert = insert.bind(roll);
        }
        let mut tx = self.begin_write().await?;
        match insert.execute(&mut *tx).await {
            Ok(_) => {}
            // Another writer appended this version first.
            Err(e) if is_unique_violation(&e) => {
                return match expected {
                    None if retry => Ok(None),
                    _ => Err(StoreError::Stale {
                        entity: "label",
                        id: entity_id,
                        expected: expected.unwrap_or(current),
                        current: current + 1,
                    }),
                };
            }
            Err(e) => return Err(e.into()),
        }
        audit::record(
            &mut tx,
            now,
            audit::Change {
                by: &label.rater,
                action: if before.is_some() { "update" } else { "create" },
                entity: "frame_label",
                entity_id,
                project_id: Some(project.to_owned()),
                before: before.as_ref().map(snapshot),
                after: Some(snapshot(&label)),
            },
        )
        .await?;
        tx.commit().await?;
        Ok(Some(label))
    }
}
