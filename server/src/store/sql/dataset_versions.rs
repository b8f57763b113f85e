//! Data set versions in SQL: written once, in one transaction with the blobs they hold and their audit entry.

use std::collections::BTreeMap;

use async_trait::async_trait;

use super::*;
use crate::domain::VersionId;
use crate::store::dataset_versions::{DatasetStore, DatasetVersion, NewDatasetVersion};

const VERSION_COLUMNS: &str =
    "id, project_id, name, description, manifest, manifest_sha256, label_files, created_by, created_at";

fn corrupt(what: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(format!("dataset version: {what}"))
}

fn version_row(row: &sqlx::any::AnyRow) -> StoreResult<DatasetVersion> {
    let text = |name: &str| -> StoreResult<String> { Ok(row.try_get::<String, _>(name)?) };
    let label_files: BTreeMap<String, String> =
        serde_json::from_str(&text("label_files")?).map_err(corrupt)?;
    Ok(DatasetVersion {
        id: VersionId::parse(&text("id")?).map_err(corrupt)?,
        project_id: ProjectId::parse(&text("project_id")?).map_err(corrupt)?,
        name: Name::parse(&text("name")?).map_err(corrupt)?,
        description: Description::parse(&text("description")?).map_err(corrupt)?,
        manifest: text("manifest")?,
        manifest_sha256: Sha256::parse(&text("manifest_sha256")?).map_err(corrupt)?,
        label_files,
        created_by: UserName::parse(&text("created_by")?).map_err(corrupt)?,
        created_at: row.try_get("created_at")?,
    })
}

#[async_trait]
impl DatasetStore for SqlStore {
    async fn create_version(&self, new: NewDatasetVersion) -> StoreResult<DatasetVersion> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let taken: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM dataset_versions WHERE project_id = $1 AND name = $2",
        )
        .bind(new.project_id.to_string())
        .bind(new.name.as_str().to_owned())
        .fetch_one(&mut *tx)
        .await?;
        if taken > 0 {
            return Err(StoreError::Conflict(format!(
                "the project already has a version named {:?}",
                new.name.as_str()
            )));
        }
        sqlx::query(
            "INSERT INTO dataset_versions (id, project_id, name, description, manifest, manifest_sha256,
                                           label_files, created_by, created_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
        )
        .bind(new.id.to_string())
        .bind(new.project_id.to_string())
        .bind(new.name.as_str().to_owned())
        .bind(new.description.as_str().to_owned())
        .bind(new.manifest.clone())
        .bind(new.manifest_sha256.as_str().to_owned())
        .bind(serde_json::to_string(&new.label_files).map_err(corrupt)?)
        .bind(new.created_by.as_str().to_owned())
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(parent_missing("project", new.project_id))?;
        let mut blobs = new.blobs.clone();
        blobs.sort_by(|a, b| a.as_str().cmp(b.as_str()));
        blobs.dedup();
        for blob in &blobs {
            sqlx::query("INSERT INTO dataset_version_blobs (version_id, sha256) VALUES ($1, $2)")
                .bind(new.id.to_string())
                .bind(blob.as_str().to_owned())
                .execute(&mut *tx)
                .await?;
        }
        let sql = format!("SELECT {VERSION_COLUMNS} FROM dataset_versions WHERE id = $1");
        let version = version_row(
            &sqlx::query(&sql)
                .bind(new.id.to_string())
                .fetch_one(&mut *tx)
                .await?,
        )?;
        audit::record(
            &mut tx,
            now,
            audit::Change {
                by: &new.created_by,
                action: "create",
                entity: "dataset_version",
                entity_id: version.id.to_string(),
                project_id: Some(version.project_id.to_string()),
                before: None,
                after: Some(serde_json::json!({
                    "name": version.name.as_str(),
                    "manifest_sha256": version.manifest_sha256.as_str(),
                    "assets": blobs.len(),
                })),
            },
        )
        .await?;
        tx.commit().await?;
        Ok(version)
    }

    async fn list_versions(
        &self,
        project: ProjectId,
        after: Option<VersionId>,
        limit: u32,
    ) -> StoreResult<Vec<DatasetVersion>> {
        let sql = format!(
            "SELECT {VERSION_COLUMNS} FROM dataset_versions WHERE project_id = $1 AND id > $2
             ORDER BY id LIMIT $3"
        );
        sqlx::query(&sql)
            .bind(project.to_string())
            .bind(after.map(|a| a.to_string()).unwrap_or_default())
            .bind(i64::from(limit.clamp(1, Page::MAX_LIMIT)))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(version_row)
            .collect()
    }

    async fn get_version(&self, id: VersionId) -> StoreResult<DatasetVersion> {
        let sql = format!("SELECT {VERSION_COLUMNS} FROM dataset_versions WHERE id = $1");
        sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .map(|row| version_row(&row))
            .transpose()?
            .ok_or_else(|| not_found("dataset version", id))
    }
}
