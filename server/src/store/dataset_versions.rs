//! Data set versions: immutable, named snapshots of a selection of a project's assets. A version's manifest
//! (canonical JSON naming every asset with its SHA-256) is written once; its blobs are held against collection
//! for as long as the version exists, whatever becomes of the assets.

use std::collections::BTreeMap;

use async_trait::async_trait;

use super::StoreResult;
use crate::domain::{Description, Name, ProjectId, Sha256, UserName, VersionId};

#[derive(Debug, Clone, PartialEq)]
pub struct DatasetVersion {
    pub id: VersionId,
    pub project_id: ProjectId,
    pub name: Name,
    pub description: Description,
    /// The manifest exactly as written: its bytes are what [`DatasetVersion::manifest_sha256`] digests.
    pub manifest: String,
    pub manifest_sha256: Sha256,
    /// The labels of the selection's tracked videos as they stood: bundle path → CSV text.
    pub label_files: BTreeMap<String, String>,
    pub created_by: UserName,
    pub created_at: i64,
}

pub struct NewDatasetVersion {
    pub id: VersionId,
    pub project_id: ProjectId,
    pub name: Name,
    pub description: Description,
    pub manifest: String,
    pub manifest_sha256: Sha256,
    pub label_files: BTreeMap<String, String>,
    /// Every blob the manifest names.
    pub blobs: Vec<Sha256>,
    pub created_by: UserName,
}

#[async_trait]
pub trait DatasetStore: Send + Sync {
    /// Stores the version and holds its blobs, recorded in the audit log; a name the project already gave a
    /// version is a conflict.
    async fn create_version(&self, new: NewDatasetVersion) -> StoreResult<DatasetVersion>;
    /// The project's versions, oldest first, after the cursor `after` (a version id).
    async fn list_versions(
        &self,
        project: ProjectId,
        after: Option<VersionId>,
        limit: u32,
    ) -> StoreResult<Vec<DatasetVersion>>;
    async fn get_version(&self, id: VersionId) -> StoreResult<DatasetVersion>;
}
