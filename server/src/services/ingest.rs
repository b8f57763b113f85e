//! The one way a file becomes an asset: stage its bytes, read it as the kind it was declared (refusing it if
//! it is not one), commit the blob, then write the asset's row. An upload, the demo's phantom and the imports to
//! come all go through [`ingest`], so a file is checked the same way whoever brings it, and a refusal or a crash
//! at any step leaves no asset and no committed blob behind. DICOM is de-identified first
//! ([`dicom_deidentification`]), so what is checked and stored is the de-identified file.

use bytes::Bytes;
use futures::Stream;
use serde_json::Value;

use crate::domain::{AssetId, AssetKind, FileName, MediaType, SessionId, UserName};
use crate::services::dicom_deidentification::{self, DicomPolicy, Outcome};
use crate::services::file_summary;
use crate::store::{
    Asset, BlobError, BlobStore, MetadataStore, NewAsset, OriginalFile, StoreError,
};

/// What is known of a file before its bytes arrive.
#[derive(Debug, Clone)]
pub struct Incoming {
    pub session_id: SessionId,
    pub kind: AssetKind,
    pub file_name: FileName,
    pub media_type: MediaType,
    pub created_by: UserName,
    /// Kept as given; the reader's summary is added as `format`.
    pub metadata: Value,
}

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// Too large, or the blob store failed.
    #[error(transparent)]
    Blob(#[from] BlobError),
    /// The file is not a readable file of its declared kind.
    #[error(transparent)]
    Unreadable(carina_core::FormatError),
    /// DICOM that the de-identification refuses (burned-in text, a label that names the patient) or cannot
    /// read.
    #[error(transparent)]
    Deidentification(carina_core::deidentification::DeidentificationError),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The upload would take its project or its uploader past their quota.
    #[error(
        "{whose} quota is {quota} bytes: {used} are in use, and this file's {size} would pass it"
    )]
    QuotaExceeded {
        whose: &'static str,
        quota: u64,
        used: u64,
        size: u64,
    },
    #[error("{0}")]
    Internal(String),
}

/// What the lab's configuration asks of every file on its way in.
#[derive(Debug, Clone, Default)]
pub struct IngestPolicy {
    pub dicom: DicomPolicy,
    pub quotas: Quotas,
}

impl IngestPolicy {
    pub fn of_config(config: &crate::config::Config) -> Self {
        Self {
            dicom: DicomPolicy::of_config(config),
            quotas: Quotas::of_config(config),
        }
    }
}

/// How much a project and a person may store (0: no limit).
#[derive(Debug, Clone, Copy, Default)]
pub struct Quotas {
    pub project_bytes: u64,
    pub user_bytes: u64,
}

impl Quotas {
    pub fn of_config(config: &crate::config::Config) -> Self {
        Self {
            project_bytes: config.project_quota_bytes,
            user_bytes: config.user_quota_bytes,
        }
    }

    /// Refuses `size` more bytes for `session`'s project and for `user` where that passes a quota.
    pub async fn check(
        &self,
        meta: &dyn MetadataStore,
        session: &crate::store::Session,
        user: &UserName,
        size: u64,
    ) -> Result<(), IngestError> {
        if self.project_bytes == 0 && self.user_bytes == 0 {
            return Ok(());
        }
        let (project, mine) = meta.storage_used(session.project_id, user).await?;
        for (whose, quota, used) in [
            ("the project's", self.project_bytes, project),
            ("your", self.user_bytes, mine),
        ] {
            if quota > 0 && used.saturating_add(size) > quota {
                return Err(IngestError::QuotaExceeded {
                    whose,
                    quota,
                    used,
                    size,
                });
            }
        }
        Ok(())
    }
}

/// Stores `body` as an asset of `incoming.session_id`, at most `limit` bytes.
pub async fn ingest<S, E>(
    meta: &dyn MetadataStore,
    blobs: &BlobStore,
    policy: &IngestPolicy,
    incoming: Incoming,
    body: &mut S,
    limit: u64,
) -> Result<Asset, IngestError>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin + Send,
    E: std::fmt::Display,
{
    // Refuse before reading a byte if the session is gone.
    let session = meta.get_session(incoming.session_id).await?;
    let mut metadata = incoming.metadata;
    if !metadata.is_object() {
        metadata = serde_json::json!({});
    }
    let mut file_name = incoming.file_name;
    let mut staged = blobs.stage(body, limit).await?;
    if let Err(e) = policy
        .quotas
        .check(meta, &session, &incoming.created_by, staged.blob.size)
        .await
    {
        blobs.discard(staged).await;
        return Err(e);
    }
    let mut original = None;
    if incoming.kind == AssetKind::CtVolume {
        match dicom_deidentification::deidentify_staged(
            meta,
            blobs,
            &policy.dicom,
            &session,
            staged,
        )
        .await?
        {
            Outcome::Rewritten(rewritten) => {
                staged = rewritten.staged;
                original = rewritten
                    .original
                    .map(|o| (o, file_name.as_str().to_owned()));
                file_name = rewritten.file_name;
                // The name the client gave may be the patient's; it stays with the original only.
                if let Some(fields) = metadata.as_object_mut() {
                    fields.remove("client_file_name");
                }
                metadata["deidentification"] = rewritten.report;
            }
            Outcome::NotDicom(same) => staged = same,
        }
    }
    if file_summary::is_validated(incoming.kind) {
        match check(blobs, &staged, incoming.kind, &file_name).await {
            Ok(Some(summary)) => metadata["format"] = summary,
            Ok(None) => {}
            Err(e) => {
                blobs.discard(staged).await;
                if let Some((o, _)) = original {
                    blobs.discard(o).await;
                }
                return Err(e);
            }
        }
    }
    let original = match original {
        Some((o, name)) => Some(OriginalFile {
            blob: blobs.commit(o).await?,
            file_name: name,
        }),
        None => None,
    };
    let blob = blobs.commit(staged).await?;
    Ok(meta
        .insert_asset(NewAsset {
            id: AssetId::generate(),
            session_id: incoming.session_id,
            kind: incoming.kind,
            file_name,
            media_type: incoming.media_type,
            blob,
            created_by: incoming.created_by,
            metadata,
            original,
        })
        .await?)
}

/// Reads the staged file as `kind`: its summary, or why it is refused.
async fn check(
    blobs: &BlobStore,
    staged: &crate::store::Staged,
    kind: AssetKind,
    file_name: &FileName,
) -> Result<Option<Value>, IngestError> {
    let name = file_name.as_str().to_owned();
    let joined = if kind == AssetKind::Video {
        // ffprobe seeks, so a video is read from its staged file.
        let file = blobs.staged_file(staged).await?;
        tokio::task::spawn_blocking(move || {
            file_summary::validate_video(&name, file.path()).map(Some)
        })
        .await
    } else {
        let bytes = blobs.staged_bytes(staged).await?;
        tokio::task::spawn_blocking(move || file_summary::validate_upload(kind, &name, &bytes))
            .await
    };
    joined
        .map_err(|e| IngestError::Internal(e.to_string()))?
        .map_err(IngestError::Unreadable)
}

/// Stores the file at `path` as an asset, through [`ingest`].
pub async fn ingest_file(
    meta: &dyn MetadataStore,
    blobs: &BlobStore,
    policy: &IngestPolicy,
    incoming: Incoming,
    path: &std::path::Path,
) -> Result<Asset, IngestError> {
    let file = tokio::fs::File::open(path).await.map_err(|e| {
        IngestError::Unreadable(carina_core::FormatError::io(path.display().to_string(), e))
    })?;
    let mut stream = tokio_util::io::ReaderStream::new(file);
    ingest(meta, blobs, policy, incoming, &mut stream, u64::MAX).await
}
