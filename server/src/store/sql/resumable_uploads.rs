//! Resumable uploads in SQL. `received` only moves by a conditional update, so two requests for one upload
//! cannot both append at the same offset.

use async_trait::async_trait;

use super::*;
use crate::domain::UploadId;
use crate::store::resumable_uploads::{NewResumableUpload, ResumableUpload, UploadStore};

const UPLOAD_COLUMNS: &str =
    "id, session_id, kind, file_name, media_type, length, received, asset_id, \
                              created_by, created_at, updated_at";

fn corrupt(what: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(format!("resumable upload: {what}"))
}

fn upload_row(row: &sqlx::any::AnyRow) -> StoreResult<ResumableUpload> {
    let text = |name: &str| -> StoreResult<String> { Ok(row.try_get::<String, _>(name)?) };
    let asset: Option<String> = row.try_get("asset_id")?;
    Ok(ResumableUpload {
        id: UploadId::parse(&text("id")?).map_err(corrupt)?,
        session_id: SessionId::parse(&text("session_id")?).map_err(corrupt)?,
        kind: text("kind")?.parse().map_err(corrupt)?,
        file_name: FileName::parse(&text("file_name")?).map_err(corrupt)?,
        media_type: MediaType::parse(&text("media_type")?).map_err(corrupt)?,
        length: row.try_get::<i64, _>("length")? as u64,
        received: row.try_get::<i64, _>("received")? as u64,
        asset_id: asset
            .as_deref()
            .map(AssetId::parse)
            .transpose()
            .map_err(corrupt)?,
        created_by: UserName::parse(&text("created_by")?).map_err(corrupt)?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

#[async_trait]
impl UploadStore for SqlStore {
    async fn create_upload(&self, new: NewResumableUpload) -> StoreResult<ResumableUpload> {
        let id = UploadId::generate();
        let now = self.clock.now_ms();
        sqlx::query(
            "INSERT INTO resumable_uploads (id, session_id, kind, file_name, media_type, length, received,
                                            created_by, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6, 0, $7, $8, $8)",
        )
        .bind(id.to_string())
        .bind(new.session_id.to_string())
        .bind(new.kind.as_str())
        .bind(new.file_name.as_str().to_owned())
        .bind(new.media_type.as_str().to_owned())
        .bind(new.length as i64)
        .bind(new.created_by.as_str().to_owned())
        .bind(now)
        .execute(&self.writer)
        .await
        .map_err(parent_missing("session", new.session_id))?;
        self.get_upload(id).await
    }

    async fn get_upload(&self, id: UploadId) -> StoreResult<ResumableUpload> {
        let sql = format!("SELECT {UPLOAD_COLUMNS} FROM resumable_uploads WHERE id = $1");
        sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .map(|row| upload_row(&row))
            .transpose()?
            .ok_or_else(|| not_found("upload", id))
    }

    async fn advance_upload(&self, id: UploadId, from: u64, to: u64) -> StoreResult<bool> {
        let done = sqlx::query(
            "UPDATE resumable_uploads SET received = $1, updated_at = $2 WHERE id = $3 AND received = $4",
        )
        .bind(to as i64)
        .bind(self.clock.now_ms())
        .bind(id.to_string())
        .bind(from as i64)
        .execute(&self.writer)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn finish_upload(&self, id: UploadId, asset: AssetId) -> StoreResult<()> {
        sqlx::query("UPDATE resumable_uploads SET asset_id = $1, updated_at = $2 WHERE id = $3")
            .bind(asset.to_string())
            .bind(self.clock.now_ms())
            .bind(id.to_string())
            .execute(&self.writer)
            .await?;
        Ok(())
    }

    async fn delete_upload(&self, id: UploadId) -> StoreResult<()> {
        sqlx::query("DELETE FROM resumable_uploads WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.writer)
            .await?;
        Ok(())
    }

    async fn complete_unfinished_uploads(&self) -> StoreResult<Vec<ResumableUpload>> {
        let sql = format!(
            "SELECT {UPLOAD_COLUMNS} FROM resumable_uploads WHERE received = length AND asset_id IS NULL ORDER BY id"
        );
        sqlx::query(&sql)
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(upload_row)
            .collect()
    }

    async fn abandoned_uploads(&self, before: i64) -> StoreResult<Vec<ResumableUpload>> {
        let sql = format!(
            "SELECT {UPLOAD_COLUMNS} FROM resumable_uploads WHERE asset_id IS NULL AND updated_at < $1 ORDER BY id"
        );
        sqlx::query(&sql)
            .bind(before)
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(upload_row)
            .collect()
    }
}
