//! The server side of tus 1.0 (https://tus.io/protocols/resumable-upload): a file sent in as many requests as
//! the network needs, each appending at the offset the last one reached. Each request's bytes become a part in
//! the blob store (`uploads/<id>/`), complete before the upload's offset moves past them, so that after a crash
//! HEAD answers an offset whose bytes are all there, and a request cut off by a server's death is simply sent
//! again, to any server sharing the store. The last byte in, the parts go through
//! [`ingest`](crate::services::ingest) in order like any upload: staged, read as its kind, committed to the
//! content-addressed store, the asset's row written.

use std::collections::HashSet;
use std::sync::{LazyLock, Mutex};

use bytes::Bytes;
use futures::Stream;

use crate::domain::UploadId;
use crate::services::ingest::{ingest, Incoming, IngestError, IngestPolicy};
use crate::store::{
    Asset, BlobError, BlobStore, MetadataStore, Page, PartStop, ResumableUpload, StoreError,
    UploadStore,
};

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
    #[error(transparent)]
    Blobs(#[from] BlobError),
    /// The parts in the blob store do not hold the bytes the upload's record says arrived.
    #[error("the upload's received bytes are missing from the blob store")]
    PartsMissing,
}

static APPENDING: LazyLock<Mutex<HashSet<UploadId>>> = LazyLock::new(Default::default);

/// Held while a request appends: a second request for the same upload in this process is refused (one on another
/// server loses when it stores its offset).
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
}

impl Uploads<'_> {
    /// Begins an upload (and ingests it at once if it is empty).
    pub async fn begin(&self, upload: &ResumableUpload) -> Result<Option<Asset>, UploadError> {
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
        let key = upload.id.to_string();
        let (part, size, stop) = self
            .blobs
            .put_part(&key, upload.received, body, upload.length - upload.received)
            .await?;
        let at = upload.received + size;
        // The part is complete in the store before the offset says so; a request another server finished first
        // at the same offset wins, and this one's part goes.
        if size == 0
            || !self
                .uploads
                .advance_upload(upload.id, upload.received, at)
                .await?
        {
            self.blobs.delete_part(&key, &part).await;
            if size > 0 {
                return Err(UploadError::Busy);
            }
        }
        match stop {
            Some(PartStop::PastEnd) => {
                return Err(UploadError::PastEnd {
                    length: upload.length,
                })
            }
            Some(PartStop::BrokenOff(reason)) => {
                return Err(UploadError::BrokenOff { kept: size, reason })
            }
            None => {}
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
        let incoming = Incoming {
            session_id: upload.session_id,
            kind: upload.kind,
            file_name: upload.file_name.clone(),
            media_type: upload.media_type.clone(),
            created_by: upload.created_by.clone(),
            metadata: serde_json::json!({ "uploaded_by": "tus", "upload_id": upload.id }),
        };
        let mut parts = match self
            .blobs
            .read_parts(&upload.id.to_string(), upload.received)
            .await?
        {
            Some(parts) => parts,
            None => return Err(UploadError::PartsMissing),
        };
        match ingest(
            self.meta,
            self.blobs,
            &self.policy,
            incoming,
            &mut parts,
            upload.length,
        )
        .await
        {
            Ok(asset) => {
                self.uploads.finish_upload(upload.id, asset.id).await?;
                let _ = self.blobs.delete_parts(&upload.id.to_string()).await;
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
        let (meta, session, kind) = (self.meta, upload.session_id, upload.kind);
        let assets = Page::every(
            |p| async move { meta.list_assets(session, Some(kind), &p).await },
            |a| a.id.to_string(),
        )
        .await?;
        Ok(assets
            .iter()
            .find(|a| a.metadata["upload_id"] == upload.id.to_string())
            .map(|a| a.id))
    }

    /// Removes an upload and what it received.
    pub async fn end(&self, id: UploadId) -> Result<(), UploadError> {
        self.uploads.delete_upload(id).await?;
        self.blobs.delete_parts(&id.to_string()).await?;
        Ok(())
    }

    /// At start: ingests the uploads whose last byte had arrived when the server stopped, and removes those
    /// left unfinished for longer than `expiry_ms`.
    pub async fn recover(&self, now_ms: i64, expiry_ms: i64) -> Result<usize, UploadError> {
        let mut done = 0;
        for upload in self.uploads.complete_unfinished_uploads().await? {
            // Stopped between the asset's row and the upload's record of it: the asset is there already.
            if let Some(asset) = self.asset_of(&upload).await? {
                self.uploads.finish_upload(upload.id, asset).await?;
                let _ = self.blobs.delete_parts(&upload.id.to_string()).await;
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
        self.expire(now_ms, expiry_ms).await?;
        Ok(done)
    }

    /// Removes the uploads that have not moved for longer than `expiry_ms`, with their parts; how many.
    pub async fn expire(&self, now_ms: i64, expiry_ms: i64) -> Result<usize, UploadError> {
        let abandoned = self.uploads.abandoned_uploads(now_ms - expiry_ms).await?;
        for upload in &abandoned {
            self.end(upload.id).await?;
        }
        Ok(abandoned.len())
    }
}
