//! The server side of tus 1.0 (https://tus.io/protocols/resumable-upload): a file sent in as many requests as
//! the network needs, each appending at the offset the last one reached. What has arrived is kept in
//! `<data_dir>/uploads/<id>.part`, synced to disk before its offset is stored, so that after a crash HEAD answers
//! an offset whose bytes are all there; anything past it is cut off when the next request appends. The last byte
//! in, the file goes through [`ingest`](crate::services::ingest) like any upload: staged, read as its kind,
//! committed to the content-addressed store, the asset's row written.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::{LazyLock, Mutex};

use bytes::Bytes;
use futures::{Stream, StreamExt};
use tokio::io::{AsyncSeekExt, AsyncWriteExt};

use crate::domain::UploadId;
use crate::services::ingest::{ingest_file, Incoming, IngestError, IngestPolicy};
use crate::store::{Asset, BlobStore, MetadataStore, ResumableUpload, StoreError, UploadStore};

/// Where an upload's bytes wait.
pub fn part_path(data_dir: &Path, id: UploadId) -> PathBuf {
    data_dir.join("uploads").join(format!("{id}.part"))
}

#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    /// The request's offset is not where the upload stands.
    #[error("the upload stands at {at} bytes, not {claimed}: ask with HEAD and go on from there")]
    WrongOffset { at: u64, claimed: u64 },
    /// Another request is appending to the same upload right now.
    #[error("another request is appending to this upload")]
    Busy,
    #[error("the upload is {length} bytes long and this request goes past its end")]
    PastEnd { length: u64 },
    /// The client stopped sending; what arrived is kept.
    #[error("the request body broke off after {kept} bytes: {reason}")]
    BrokenOff { kept: u64, reason: String },
    #[error(transparent)]
    Ingest(#[from] IngestError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Disk(#[from] std::io::Error),
}

static APPENDING: LazyLock<Mutex<HashSet<UploadId>>> = LazyLock::new(Default::default);

/// Held while a request appends: a second request for the same upload in this process is refused.
struct Appending(UploadId);

impl Appending {
    fn take(id: UploadId) -> Option<Self> {
        APPENDING
            .lock()
            .expect("not poisoned")
            .insert(id)
            .then_some(Self(id))
    }
}

impl Drop for Appending {
    fn drop(&mut self) {
        APPENDING.lock().expect("not poisoned").remove(&self.0);
    }
}

pub struct Uploads<'a> {
    pub meta: &'a dyn MetadataStore,
    pub uploads: &'a dyn UploadStore,
    pub blobs: &'a BlobStore,
    pub policy: IngestPolicy,
    pub data_dir: &'a Path,
}

impl Uploads<'_> {
    /// Makes the empty file of a new upload (and ingests it at once if it is empty).
    pub async fn begin(&self, upload: &ResumableUpload) -> Result<Option<Asset>, UploadError> {
        let path = part_path(self.data_dir, upload.id);
        tokio::fs::create_dir_all(path.parent().expect("in a folder")).await?;
        tokio::fs::File::create(&path).await?.sync_all().await?;
        if upload.length == 0 {
            return Ok(Some(self.finish(upload).await?));
        }
        Ok(None)
    }

    /// Appends `body` at `offset`, returning the new offset and, when that was the last byte, the asset.
    pub async fn append<S, E>(
        &self,
        upload: &ResumableUpload,
        offset: u64,
        body: S,
    ) -> Result<(u64, Option<Asset>), UploadError>
    where
        S: Stream<Item = Result<Bytes, E>> + Unpin,
        E: std::fmt::Display,
    {
        let _held = Appending::take(upload.id).ok_or(UploadError::Busy)?;
        // Read again under the hold: another server may have moved it.
        let upload = self.uploads.get_upload(upload.id).await?;
        if offset != upload.received {
            return Err(UploadError::WrongOffset {
                at: upload.received,
                claimed: offset,
            });
        }
        if upload.received == upload.length {
            let asset = match upload.asset_id {
                Some(id) => self.meta.get_asset(id).await?,
                None => self.finish(&upload).await?,
            };
            return Ok((upload.received, Some(asset)));
        }
        let path = part_path(self.data_dir, upload.id);
        let mut file = tokio::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .await?;
        // Bytes past the stored offset were never acknowledged (a crash before their sync): drop them.
        file.set_len(upload.received).await?;
        file.seek(std::io::SeekFrom::Start(upload.received)).await?;
        let mut at = upload.received;
        let mut body = body;
        let mut failure = None;
        while let Some(chunk) = body.next().await {
            match chunk {
                Ok(chunk) => {
                    if at + chunk.len() as u64 > upload.length {
                        failure = Some(UploadError::PastEnd {
                            length: upload.length,
                        });
                        break;
                    }
                    file.write_all(&chunk).await?;
                    at += chunk.len() as u64;
                }
                Err(e) => {
                    failure = Some(UploadError::BrokenOff {
                        kept: at - upload.received,
                        reason: e.to_string(),
                    });
                    break;
                }
            }
        }
        file.sync_data().await?;
        drop(file);
        if at != upload.received
            && !self
                .uploads
                .advance_upload(upload.id, upload.received, at)
                .await?
        {
            return Err(UploadError::Busy);
        }
        if let Some(failure) = failure {
            return Err(failure);
        }
        if at == upload.length {
            let mut done = upload.clone();
            done.received = at;
            return Ok((at, Some(self.finish(&done).await?)));
        }
        Ok((at, None))
    }

    /// Ingests the whole file as the upload's asset. A file refused as its kind ends the upload.
    pub async fn finish(&self, upload: &ResumableUpload) -> Result<Asset, UploadError> {
        let path = part_path(self.data_dir, upload.id);
        let incoming = Incoming {
            session_id: upload.session_id,
            kind: upload.kind,
            file_name: upload.file_name.clone(),
            media_type: upload.media_type.clone(),
            created_by: upload.created_by.clone(),
            metadata: serde_json::json!({ "uploaded_by": "tus", "upload_id": upload.id }),
        };
        match ingest_file(self.meta, self.blobs, &self.policy, incoming, &path).await {
            Ok(asset) => {
                self.uploads.finish_upload(upload.id, asset.id).await?;
                let _ = tokio::fs::remove_file(&path).await;
                Ok(asset)
            }
            Err(e @ (IngestError::Unreadable(_) | IngestError::Deidentification(_))) => {
                self.end(upload.id).await?;
                Err(e.into())
            }
            Err(e) => Err(e.into()),
        }
    }

    async fn asset_of(
        &self,
        upload: &ResumableUpload,
    ) -> Result<Option<crate::domain::AssetId>, UploadError> {
        let mut page = crate::store::Page::first(crate::store::Page::MAX_LIMIT);
        loop {
            let assets = self
                .meta
                .list_assets(upload.session_id, Some(upload.kind), &page)
                .await?;
            if let Some(a) = assets
                .iter()
                .find(|a| a.metadata["upload_id"] == upload.id.to_string())
            {
                return Ok(Some(a.id));
            }
            if assets.len() < page.limit as usize {
                return Ok(None);
            }
            page.after = assets.last().map(|a| a.id.to_string());
        }
    }

    /// Removes an upload and what it received.
    pub async fn end(&self, id: UploadId) -> Result<(), UploadError> {
        self.uploads.delete_upload(id).await?;
        match tokio::fs::remove_file(part_path(self.data_dir, id)).await {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// At start: ingests the uploads whose last byte had arrived when the server stopped, and removes those
    /// left unfinished for longer than `expiry_ms`.
    pub async fn recover(&self, now_ms: i64, expiry_ms: i64) -> Result<usize, UploadError> {
        let mut done = 0;
        for upload in self.uploads.complete_unfinished_uploads().await? {
            // Stopped between the asset's row and the upload's record of it: the asset is there already.
            if let Some(asset) = self.asset_of(&upload).await? {
                self.uploads.finish_upload(upload.id, asset).await?;
                let _ = tokio::fs::remove_file(part_path(self.data_dir, upload.id)).await;
                done += 1;
                continue;
            }
            match self.finish(&upload).await {
                Ok(_) => done += 1,
                Err(e) => {
                    tracing::warn!(upload = %upload.id, "a completed upload could not be stored: {e}")
                }
            }
        }
        for upload in self.uploads.abandoned_uploads(now_ms - expiry_ms).await? {
            self.end(upload.id).await?;
        }
        Ok(done)
    }
}
