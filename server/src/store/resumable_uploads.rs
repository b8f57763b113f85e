//! Resumable uploads (tus 1.0): how long a file will be, how much of it is safely on disk, and the asset it
//! became. The bytes themselves are a file of the server's; the record is what any server of the lab reads.

use async_trait::async_trait;

use super::StoreResult;
use crate::domain::{AssetId, AssetKind, FileName, MediaType, SessionId, UploadId, UserName};

#[derive(Debug, Clone, PartialEq)]
pub struct ResumableUpload {
    pub id: UploadId,
    pub session_id: SessionId,
    pub kind: AssetKind,
    pub file_name: FileName,
    pub media_type: MediaType,
    pub length: u64,
    /// Bytes received and synced to disk: where the next PATCH must begin.
    pub received: u64,
    pub asset_id: Option<AssetId>,
    pub created_by: UserName,
    pub created_at: i64,
    pub updated_at: i64,
}

pub struct NewResumableUpload {
    pub session_id: SessionId,
    pub kind: AssetKind,
    pub file_name: FileName,
    pub media_type: MediaType,
    pub length: u64,
    pub created_by: UserName,
}

#[async_trait]
pub trait UploadStore: Send + Sync {
    async fn create_upload(&self, new: NewResumableUpload) -> StoreResult<ResumableUpload>;
    async fn get_upload(&self, id: UploadId) -> StoreResult<ResumableUpload>;
    /// Moves `received` from `from` to `to`; `false` when it was no longer `from` (another request moved it).
    async fn advance_upload(&self, id: UploadId, from: u64, to: u64) -> StoreResult<bool>;
    async fn finish_upload(&self, id: UploadId, asset: AssetId) -> StoreResult<()>;
    async fn delete_upload(&self, id: UploadId) -> StoreResult<()>;
    /// Uploads whose every byte has arrived but that became no asset (the server stopped in between).
    async fn complete_unfinished_uploads(&self) -> StoreResult<Vec<ResumableUpload>>;
    /// Uploads left unfinished since before `before` (ms), to be removed.
    async fn abandoned_uploads(&self, before: i64) -> StoreResult<Vec<ResumableUpload>>;
}
