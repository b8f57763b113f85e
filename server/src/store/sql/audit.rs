//! The audit log: one row per change, written in the transaction of the change itself, so that no change
//! lands without its entry and no entry names a change that did not land.

use serde::Serialize;
use serde_json::Value;

use super::*;

/// One change about to be recorded.
pub struct Change<'a> {
    pub by: &'a UserName,
    pub action: &'static str,
    pub entity: &'static str,
    pub entity_id: String,
    pub project_id: Option<String>,
    pub before: Option<Value>,
    pub after: Option<Value>,
}

/// A record as the log keeps it.
pub fn snapshot(record: &impl Serialize) -> Option<Value> {
    serde_json::to_value(record).ok()
}

pub async fn record(
    conn: &mut sqlx::AnyConnection,
    at: i64,
    change: Change<'_>,
) -> StoreResult<()> {
    sqlx::query(
        "INSERT INTO audit_log (id, at, actor, action, entity, entity_id, project_id, before, after)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
    )
    .bind(uuid::Uuid::now_v7().to_string())
    .bind(at)
    .bind(change.by.as_str().to_owned())
    .bind(change.action)
    .bind(change.entity)
    .bind(change.entity_id)
    .bind(change.project_id)
    .bind(change.before.map(|v| v.to_string()))
    .bind(change.after.map(|v| v.to_string()))
    .execute(conn)
    .await?;
    Ok(())
}
