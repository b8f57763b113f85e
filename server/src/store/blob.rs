//! Content-addressed blob store over `object_store`. An upload streams into `staging/<uuid>` while it is
//! hashed, and only a complete, hashed upload is moved to `sha256/<aa>/<digest>`, so a broken or cancelled
//! upload never leaves a visible blob, and identical content is stored once.

use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;

use bytes::Bytes;
use futures::{Stream, StreamExt, TryStreamExt};
use object_store::local::LocalFileSystem;
use object_store::path::Path;
use object_store::{GetOptions, GetRange, ObjectStore, ObjectStoreExt, PutPayload, WriteMultipart};
use sha2::{Digest, Sha256 as Sha256Hasher};

use crate::domain::Sha256;

/// Marks a folder as a carina blob store and lets readiness probes check that it answers.
const SENTINEL: &str = "carina-blob-store";
const STAGING: &str = "staging";
const BLOBS: &str = "sha256";
/// Parts of this size are handed to the object store; large enough for S3's 5 MiB minimum.
const PART_BYTES: usize = 8 * 1024 * 1024;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredBlob {
    pub sha256: Sha256,
    pub size: u64,
}

/// An upload that is complete and hashed but not yet visible: commit or discard it.
#[derive(Debug)]
pub struct Staged {
    location: Path,
    pub blob: StoredBlob,
}

#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    #[error("the upload is larger than the limit of {limit} bytes")]
    TooLarge { limit: u64 },
    #[error("the upload was interrupted: {0}")]
    Interrupted(String),
    #[error("blob {0} is missing from the blob store")]
    Missing(Sha256),
    #[error("blob store: {0}")]
    Store(#[from] object_store::Error),
    #[error("blob store: {0}")]
    Io(#[from] std::io::Error),
}

#[derive(Clone)]
pub struct BlobStore {
    store: Arc<dyn ObjectStore>,
    /// Set for the local backend: its staged multipart files are swept from disk after a crash.
    local_root: Option<PathBuf>,
}

impl std::fmt::Debug for BlobStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BlobStore({})", self.store)
    }
}

fn blob_path(sha256: &Sha256) -> Path {
    let hex = sha256.as_str();
    Path::from(format!("{BLOBS}/{}/{hex}", &hex[..2]))
}

impl BlobStore {
    /// A blob store in a local folder, created if absent. With `fsync`, blobs are on stable storage before
    /// an upload is acknowledged.
    pub async fn open_local(root: PathBuf, fsync: bool) -> Result<Self, BlobError> {
        tokio::fs::create_dir_all(&root).await?;
        let store = LocalFileSystem::new_with_prefix(&root)?
            .with_automatic_cleanup(true)
            .with_fsync(fsync);
        let blobs = Self {
            store: Arc::new(store),
            local_root: Some(root),
        };
        blobs
            .store
            .put(
                &Path::from(SENTINEL),
                PutPayload::from_static(b"carina blob store v1\n"),
            )
            .await?;
        Ok(blobs)
    }

    /// Checks that the store answers, for `/readyz`.
    pub async fn ping(&self) -> Result<(), BlobError> {
        self.store.head(&Path::from(SENTINEL)).await?;
        Ok(())
    }

    /// Streams `body` into the store, hashing it on the way. Fails without leaving anything behind if the
    /// stream breaks or passes `limit` bytes.
    pub async fn ingest<S, E>(&self, body: S, limit: u64) -> Result<StoredBlob, BlobError>
    where
        S: Stream<Item = Result<Bytes, E>> + Unpin,
        E: std::fmt::Display,
    {
        let staged = self.stage(body, limit).await?;
        self.commit(staged).await
    }

    /// Streams `body` into a staging object, hashed but not yet visible, so that it can be checked first.
    pub async fn stage<S, E>(&self, body: S, limit: u64) -> Result<Staged, BlobError>
    where
        S: Stream<Item = Result<Bytes, E>> + Unpin,
        E: std::fmt::Display,
    {
        let staging = Path::from(format!("{STAGING}/{}", uuid::Uuid::now_v7()));
        let upload = self.store.put_multipart(&staging).await?;
        let mut writer = WriteMultipart::new_with_chunk_size(upload, PART_BYTES);
        let mut hasher = Sha256Hasher::new();
        let mut size: u64 = 0;
        let mut body = body;
        let failure = loop {
            match body.next().await {
                None => break None,
                Some(Err(e)) => break Some(BlobError::Interrupted(e.to_string())),
                Some(Ok(chunk)) => {
                    size += chunk.len() as u64;
                    if size > limit {
                        break Some(BlobError::TooLarge { limit });
                    }
                    hasher.update(&chunk);
                    if let Err(e) = writer.wait_for_capacity(2).await {
                        break Some(e.into());
                    }
                    writer.put(chunk);
                }
            }
        };
        if let Some(failure) = failure {
            let _ = writer.abort().await;
            return Err(failure);
        }
        writer.finish().await?;
        let sha256 = Sha256::from_digest(&hasher.finalize());
        Ok(Staged {
            location: staging,
            blob: StoredBlob { sha256, size },
        })
    }

    /// The whole content of a staged upload, for validation.
    pub async fn staged_bytes(&self, staged: &Staged) -> Result<Bytes, BlobError> {
        Ok(self.store.get(&staged.location).await?.bytes().await?)
    }

    /// The file holding a staged upload, for tools that need a path (ffprobe); `None` off the local disk.
    pub fn staged_local_path(&self, staged: &Staged) -> Option<PathBuf> {
        self.local_root
            .as_ref()
            .map(|root| root.join(staged.location.as_ref()))
    }

    /// The file holding a blob, for tools that need a path (ffmpeg); `None` off the local disk.
    pub fn local_path(&self, sha256: &Sha256) -> Option<PathBuf> {
        self.local_root
            .as_ref()
            .map(|root| root.join(blob_path(sha256).as_ref()))
    }

    /// Makes a staged upload visible under its hash.
    pub async fn commit(&self, staged: Staged) -> Result<StoredBlob, BlobError> {
        self.promote(&staged.location, &staged.blob.sha256).await?;
        Ok(staged.blob)
    }

    /// Drops a staged upload that was refused.
    pub async fn discard(&self, staged: Staged) {
        let _ = self.store.delete(&staged.location).await;
    }

    /// Stores a small in-memory blob, such as a job's report.
    pub async fn put_bytes(&self, bytes: Bytes) -> Result<StoredBlob, BlobError> {
        let size = bytes.len() as u64;
        self.ingest(
            futures::stream::iter([Ok::<_, std::io::Error>(bytes)]),
            size,
        )
        .await
    }

    async fn promote(&self, staging: &Path, sha256: &Sha256) -> Result<(), BlobError> {
        let target = blob_path(sha256);
        match self.store.rename_if_not_exists(staging, &target).await {
            Ok(()) => Ok(()),
            // The same content is stored already. It may be a blob no asset refers to any more, which the garbage
            // collector deletes once it is older than its grace: written again, it is young, and the asset about
            // to refer to it is committed well within the grace.
            Err(object_store::Error::AlreadyExists { .. }) => {
                if let Err(e) = self.store.rename(staging, &target).await {
                    let _ = self.store.delete(staging).await;
                    return Err(e.into());
                }
                Ok(())
            }
            Err(e) => {
                let _ = self.store.delete(staging).await;
                Err(e.into())
            }
        }
    }

    pub async fn size(&self, sha256: &Sha256) -> Result<u64, BlobError> {
        match self.store.head(&blob_path(sha256)).await {
            Ok(meta) => Ok(meta.size),
            Err(object_store::Error::NotFound { .. }) => Err(BlobError::Missing(sha256.clone())),
            Err(e) => Err(e.into()),
        }
    }

    /// The blob's bytes in `range` (or all of it), as a stream.
    pub async fn read(
        &self,
        sha256: &Sha256,
        range: Option<Range<u64>>,
    ) -> Result<impl Stream<Item = Result<Bytes, BlobError>> + Send + 'static, BlobError> {
        let options = GetOptions::new().with_range(range.map(GetRange::Bounded));
        match self.store.get_opts(&blob_path(sha256), options).await {
            Ok(result) => Ok(result.into_stream().map_err(BlobError::from)),
            Err(object_store::Error::NotFound { .. }) => Err(BlobError::Missing(sha256.clone())),
            Err(e) => Err(e.into()),
        }
    }

    /// The whole of a blob in memory, for the readers that parse a file at once.
    pub async fn read_all(&self, sha256: &Sha256) -> Result<Bytes, BlobError> {
        match self.store.get(&blob_path(sha256)).await {
            Ok(result) => Ok(result.bytes().await?),
            Err(object_store::Error::NotFound { .. }) => Err(BlobError::Missing(sha256.clone())),
            Err(e) => Err(e.into()),
        }
    }

    /// Removes what crashed uploads left: staged objects, and for the local backend the partial files the
    /// multipart writer keeps beside them. Called at start-up, before uploads are accepted.
    pub async fn sweep_staging(&self) -> Result<usize, BlobError> {
        let mut removed = 0;
        let staged: Vec<_> = self
            .store
            .list(Some(&Path::from(STAGING)))
            .try_collect()
            .await?;
        for meta in staged {
            self.store.delete(&meta.location).await?;
            removed += 1;
        }
        if let Some(root) = &self.local_root {
            let dir = root.join(STAGING);
            if let Ok(mut entries) = tokio::fs::read_dir(&dir).await {
                while let Some(entry) = entries.next_entry().await? {
                    tokio::fs::remove_file(entry.path()).await?;
                    removed += 1;
                }
            }
        }
        Ok(removed)
    }

    /// Every blob in the store, for garbage collection and audits.
    pub async fn list_blobs(
        &self,
    ) -> Result<Vec<(Sha256, chrono::DateTime<chrono::Utc>)>, BlobError> {
        let metas: Vec<_> = self
            .store
            .list(Some(&Path::from(BLOBS)))
            .try_collect()
            .await?;
        Ok(metas
            .into_iter()
            .filter_map(|m| {
                let name = m.location.filename()?;
                Sha256::parse(name).ok().map(|s| (s, m.last_modified))
            })
            .collect())
    }

    pub async fn delete(&self, sha256: &Sha256) -> Result<(), BlobError> {
        match self.store.delete(&blob_path(sha256)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks(
        parts: Vec<&'static [u8]>,
    ) -> impl Stream<Item = Result<Bytes, std::io::Error>> + Unpin {
        futures::stream::iter(parts.into_iter().map(|p| Ok(Bytes::from_static(p))))
    }

    async fn files_under(dir: &std::path::Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            let Ok(mut entries) = tokio::fs::read_dir(&d).await else {
                continue;
            };
            while let Some(e) = entries.next_entry().await.unwrap() {
                if e.file_type().await.unwrap().is_dir() {
                    stack.push(e.path());
                } else {
                    out.push(e.path());
                }
            }
        }
        out
    }

    #[tokio::test]
    async fn identical_content_is_stored_once_under_its_hash() {
        let dir = tempfile::tempdir().unwrap();
        let blobs = BlobStore::open_local(dir.path().to_path_buf(), false)
            .await
            .unwrap();
        let a = blobs
            .ingest(chunks(vec![b"hello ", b"world"]), 100)
            .await
            .unwrap();
        let b = blobs
            .ingest(chunks(vec![b"hello world"]), 100)
            .await
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(a.size, 11);
        assert_eq!(
            a.sha256.as_str(),
            "b94d27b9934d3e08a52e52d7da7dabfac484efe37a5380ee9088f7ace2efcde9"
        );
        assert_eq!(blobs.list_blobs().await.unwrap().len(), 1);
        let bytes: Vec<Bytes> = blobs
            .read(&a.sha256, Some(6..11))
            .await
            .unwrap()
            .try_collect()
            .await
            .unwrap();
        assert_eq!(bytes.concat(), b"world");
    }

    #[tokio::test]
    async fn an_oversized_or_broken_upload_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let blobs = BlobStore::open_local(dir.path().to_path_buf(), false)
            .await
            .unwrap();
        let err = blobs
            .ingest(chunks(vec![b"0123456789", b"abc"]), 12)
            .await
            .unwrap_err();
        assert!(matches!(err, BlobError::TooLarge { limit: 12 }));
        let broken = futures::stream::iter(vec![
            Ok(Bytes::from_static(b"partial")),
            Err(std::io::Error::other("connection reset")),
        ]);
        let err = blobs.ingest(broken, 100).await.unwrap_err();
        assert!(matches!(err, BlobError::Interrupted(_)), "{err}");
        let left: Vec<_> = files_under(dir.path())
            .await
            .into_iter()
            .filter(|p| !p.ends_with(SENTINEL))
            .collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }

    #[tokio::test]
    async fn a_crashed_upload_is_swept_at_start() {
        let dir = tempfile::tempdir().unwrap();
        let staging = dir.path().join(STAGING);
        std::fs::create_dir_all(&staging).unwrap();
        std::fs::write(staging.join("0193aa#1"), b"half an upload").unwrap();
        let blobs = BlobStore::open_local(dir.path().to_path_buf(), false)
            .await
            .unwrap();
        assert_eq!(blobs.sweep_staging().await.unwrap(), 1);
        assert!(files_under(&staging).await.is_empty());
    }
}
