//! Content-addressed blob store over `object_store`, on the local disk or in an S3-compatible bucket. An upload
//! streams into `staging/<uuid>` while it is hashed, and only a complete, hashed upload is moved to
//! `sha256/<aa>/<digest>`, so a broken or cancelled upload never leaves a visible blob, and identical content is
//! stored once. The parts of resumable uploads wait under `uploads/<id>/`, where every server sharing the store
//! can go on with them.

use std::ops::Range;
use std::path::{Path as FilePath, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use bytes::Bytes;
use futures::{Stream, StreamExt, TryStreamExt};
use object_store::local::LocalFileSystem;
use object_store::path::Path;
use object_store::prefix::PrefixStore;
use object_store::{GetOptions, GetRange, ObjectStore, ObjectStoreExt, PutPayload, WriteMultipart};
use sha2::{Digest, Sha256 as Sha256Hasher};

use crate::domain::Sha256;

/// Marks a folder as a carina blob store and lets readiness probes check that it answers.
const SENTINEL: &str = "carina-blob-store";
const STAGING: &str = "staging";
const BLOBS: &str = "sha256";
const PARTS: &str = "uploads";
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
    /// Set for the local backend: its files are handed to tools that need a path, and the partial files its
    /// multipart writer keeps are swept from disk after a crash.
    local_root: Option<PathBuf>,
    /// This process's own folder: copies of remote blobs for the tools that need a file (ffprobe and ffmpeg seek),
    /// kept by digest, so that a video is fetched once.
    scratch: PathBuf,
    /// The lock that says the scratch folder is in use, held while any clone of the store lives.
    _scratch_claim: Option<Arc<std::fs::File>>,
}

/// Takes a folder of this process's own under `root` and empties the folders no live process holds.
///
/// The folders are a cache: emptied at start, they drop the copies of blobs deleted since (the collection that
/// deleted them ran on another machine) and a crash's temporary files. Several processes may share one data
/// folder, so each holds a lock on `<id>.lock` beside its folder `<id>` for as long as it lives, and the sweep
/// takes only what it can lock. The sweep and the claim run under `.sweep.lock`, so that no process sees
/// another's folder before its lock is held.
fn claim_scratch(root: &std::path::Path) -> std::io::Result<(PathBuf, std::fs::File)> {
    use std::fs;
    fs::create_dir_all(root)?;
    let sweep = fs::File::create(root.join(".sweep.lock"))?;
    sweep.lock()?;
    let held = |name: &str| -> std::io::Result<bool> {
        match fs::File::open(root.join(format!("{name}.lock"))) {
            Ok(lock) => match lock.try_lock() {
                Ok(()) => Ok(false),
                Err(fs::TryLockError::WouldBlock) => Ok(true),
                Err(fs::TryLockError::Error(e)) => Err(e),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
            Err(e) => Err(e),
        }
    };
    for entry in fs::read_dir(root)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == ".sweep.lock" {
            continue;
        }
        let owner = name.strip_suffix(".lock").unwrap_or(&name).to_owned();
        if held(&owner)? {
            continue;
        }
        if entry.file_type()?.is_dir() {
            fs::remove_dir_all(entry.path())?;
        } else {
            fs::remove_file(entry.path())?;
        }
    }
    let id = uuid::Uuid::now_v7().to_string();
    let claim = fs::File::create(root.join(format!("{id}.lock")))?;
    claim.lock()?;
    let own = root.join(&id);
    fs::create_dir(&own)?;
    drop(sweep);
    Ok((own, claim))
}

/// A file on this machine holding a blob or a staged upload; a temporary copy goes when it is dropped.
#[derive(Debug)]
pub struct LocalFile {
    path: PathBuf,
    _copy: Option<tempfile::TempPath>,
}

impl LocalFile {
    pub fn path(&self) -> &FilePath {
        &self.path
    }
}

/// Where a blob store lives.
#[derive(Debug, Clone)]
pub enum BlobLocation {
    /// A folder on this machine (or one every process mounts).
    Local { root: PathBuf, fsync: bool },
    /// An S3-compatible bucket, `s3://bucket[/prefix]`, shared by every process of a lab's carina.
    S3(S3Location),
}

#[derive(Debug, Clone, Default)]
pub struct S3Location {
    pub url: String,
    /// The service's address where it is not AWS's (MinIO, Ceph, a test server); else `AWS_ENDPOINT`.
    pub endpoint: Option<String>,
    pub region: Option<String>,
    /// Plain HTTP to the endpoint (a service on the same trusted network only).
    pub allow_http: bool,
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

fn parts_of(upload: &str) -> Path {
    Path::from(format!("{PARTS}/{upload}"))
}

/// One request's bytes of a resumable upload: `[start, start + size)` of the file.
#[derive(Debug, Clone)]
struct Part {
    location: Path,
    start: u64,
    size: u64,
}

/// A path through the parts from byte 0 to exactly `received`. A part whose request was never acknowledged
/// (its server stopped before the offset was stored, or another server's request won) may lie beside the
/// acknowledged ones; every part holds the file's own bytes at its offsets, so any path covering the range gives
/// the same file.
fn chain(mut parts: Vec<Part>, received: u64) -> Option<Vec<Part>> {
    parts.sort_by_key(|p| (p.start, std::cmp::Reverse(p.size)));
    // Breadth first over offsets: `came_by[offset]` is the part that first reached it.
    let mut came_by: std::collections::HashMap<u64, usize> = Default::default();
    let mut frontier = vec![0u64];
    let mut reached = std::collections::HashSet::from([0u64]);
    while let Some(at) = frontier.pop() {
        if at == received {
            break;
        }
        for (i, p) in parts.iter().enumerate() {
            let end = p.start + p.size;
            if p.start == at && p.size > 0 && end <= received && reached.insert(end) {
                came_by.insert(end, i);
                frontier.push(end);
            }
        }
    }
    if !reached.contains(&received) {
        return None;
    }
    let mut path = Vec::new();
    let mut at = received;
    while at > 0 {
        let i = came_by[&at];
        at = parts[i].start;
        path.push(i);
    }
    path.reverse();
    Some(path.into_iter().map(|i| parts[i].clone()).collect())
}

impl BlobStore {
    /// Opens the store at `location`; `scratch` is this process's folder for local copies of remote blobs.
    pub async fn open(location: &BlobLocation, scratch: PathBuf) -> Result<Self, BlobError> {
        match location {
            BlobLocation::Local { root, fsync } => Self::open_local(root.clone(), *fsync).await,
            BlobLocation::S3(s3) => Self::open_s3(s3, scratch).await,
        }
    }

    /// A blob store in a local folder, created if absent. With `fsync`, blobs are on stable storage before
    /// an upload is acknowledged.
    pub async fn open_local(root: PathBuf, fsync: bool) -> Result<Self, BlobError> {
        tokio::fs::create_dir_all(&root).await?;
        let store = LocalFileSystem::new_with_prefix(&root)?
            .with_automatic_cleanup(true)
            .with_fsync(fsync);
        let blobs = Self {
            store: Arc::new(store),
            scratch: root.join("scratch"),
            local_root: Some(root),
            _scratch_claim: None,
        };
        blobs.mark().await?;
        Ok(blobs)
    }

    /// A blob store in an S3-compatible bucket. Credentials come from the usual `AWS_*` variables (or the
    /// instance's role); the bucket must exist.
    pub async fn open_s3(location: &S3Location, scratch: PathBuf) -> Result<Self, BlobError> {
        let mut builder = object_store::aws::AmazonS3Builder::from_env().with_url(&location.url);
        if let Some(endpoint) = &location.endpoint {
            builder = builder.with_endpoint(endpoint);
        }
        if let Some(region) = &location.region {
            builder = builder.with_region(region);
        }
        if location.allow_http {
            builder = builder.with_allow_http(true);
        }
        let (scratch, claim) = tokio::task::spawn_blocking(move || claim_scratch(&scratch))
            .await
            .map_err(|e| std::io::Error::other(e.to_string()))??;
        let bucket = builder.build()?;
        // The URL names the bucket to the builder; a folder within it is a prefix on every key.
        let prefix = location
            .url
            .strip_prefix("s3://")
            .and_then(|rest| rest.split_once('/'))
            .map(|(_, prefix)| prefix.trim_matches('/'))
            .unwrap_or_default();
        let store: Arc<dyn ObjectStore> = if prefix.is_empty() {
            Arc::new(bucket)
        } else {
            Arc::new(PrefixStore::new(bucket, prefix))
        };
        let blobs = Self {
            store,
            local_root: None,
            scratch,
            _scratch_claim: Some(Arc::new(claim)),
        };
        blobs.mark().await?;
        Ok(blobs)
    }

    /// Whether blobs live on this machine's disk (and a crashed upload's partial files with them).
    pub fn is_local(&self) -> bool {
        self.local_root.is_some()
    }

    async fn mark(&self) -> Result<(), BlobError> {
        self.store
            .put(
                &Path::from(SENTINEL),
                PutPayload::from_static(b"carina blob store v1\n"),
            )
            .await?;
        Ok(())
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
        let streamed = stream_into(&mut writer, body, limit, |chunk| hasher.update(chunk)).await;
        let failure = match streamed {
            Ok((_, Some(PartStop::PastEnd))) => BlobError::TooLarge { limit },
            Ok((_, Some(PartStop::BrokenOff(reason)))) => BlobError::Interrupted(reason),
            Err(e) => e,
            Ok((size, None)) => {
                writer.finish().await?;
                let sha256 = Sha256::from_digest(&hasher.finalize());
                return Ok(Staged {
                    location: staging,
                    blob: StoredBlob { sha256, size },
                });
            }
        };
        let _ = writer.abort().await;
        Err(failure)
    }

    /// The first `n` bytes of a staged upload (fewer if it is shorter), to tell its format.
    pub async fn staged_head(&self, staged: &Staged, n: u64) -> Result<Bytes, BlobError> {
        let end = n.min(staged.blob.size);
        if end == 0 {
            return Ok(Bytes::new());
        }
        Ok(self.store.get_range(&staged.location, 0..end).await?)
    }

    /// The whole content of a staged upload, for validation.
    pub async fn staged_bytes(&self, staged: &Staged) -> Result<Bytes, BlobError> {
        Ok(self.store.get(&staged.location).await?.bytes().await?)
    }

    /// A file holding a staged upload, for tools that need a path (ffprobe, tar): the staged file itself on the
    /// local disk, else a temporary copy in the scratch folder.
    pub async fn staged_file(&self, staged: &Staged) -> Result<LocalFile, BlobError> {
        if let Some(root) = &self.local_root {
            return Ok(LocalFile {
                path: root.join(staged.location.as_ref()),
                _copy: None,
            });
        }
        let copy = tempfile::NamedTempFile::new_in(&self.scratch)?.into_temp_path();
        self.download(&staged.location, &copy).await?;
        Ok(LocalFile {
            path: copy.to_path_buf(),
            _copy: Some(copy),
        })
    }

    /// A file holding a blob, for tools that need a path (ffmpeg): the blob's own file on the local disk, else a
    /// copy fetched once into the scratch folder (a blob never changes, so the copy stays good).
    pub async fn local_file(&self, sha256: &Sha256) -> Result<PathBuf, BlobError> {
        if let Some(root) = &self.local_root {
            return Ok(root.join(blob_path(sha256).as_ref()));
        }
        let path = self.scratch.join("blobs").join(sha256.as_str());
        if tokio::fs::try_exists(&path).await? {
            return Ok(path);
        }
        tokio::fs::create_dir_all(self.scratch.join("blobs")).await?;
        // Fetched beside it and renamed, so that a reader never sees half a copy.
        let partial = tempfile::NamedTempFile::new_in(self.scratch.join("blobs"))?.into_temp_path();
        match self.download(&blob_path(sha256), &partial).await {
            Err(BlobError::Store(object_store::Error::NotFound { .. })) => {
                return Err(BlobError::Missing(sha256.clone()))
            }
            other => other?,
        }
        partial.persist(&path).map_err(|e| e.error)?;
        Ok(path)
    }

    /// Drops this machine's copy of a deleted blob.
    async fn forget_local_copy(&self, sha256: &Sha256) {
        if self.local_root.is_none() {
            let _ = tokio::fs::remove_file(self.scratch.join("blobs").join(sha256.as_str())).await;
        }
    }

    async fn download(&self, location: &Path, to: &FilePath) -> Result<(), BlobError> {
        let mut stream = self.store.get(location).await?.into_stream();
        let mut out = tokio::fs::File::create(to).await?;
        while let Some(chunk) = stream.next().await {
            tokio::io::AsyncWriteExt::write_all(&mut out, &chunk?).await?;
        }
        out.sync_all().await?;
        Ok(())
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
            // S3 offers no rename that refuses to overwrite (without a locking provider): overwriting is harmless
            // here, since the target's name is its content's hash.
            Err(
                object_store::Error::NotSupported { .. }
                | object_store::Error::NotImplemented { .. },
            ) => {
                if let Err(e) = self.store.rename(staging, &target).await {
                    let _ = self.store.delete(staging).await;
                    return Err(e.into());
                }
                Ok(())
            }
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

    /// Removes what crashed uploads left in staging: objects, and for the local backend the partial files the
    /// multipart writer keeps beside them (and beside the parts of resumable uploads), untouched for longer than
    /// `older_than`. A store shared by several servers is swept with a grace longer than any upload's validation,
    /// so that one server never removes what another is still writing; a server alone on its store sweeps all
    /// at start, before it accepts uploads. (An S3 multipart upload that was never completed is not an object:
    /// the bucket's lifecycle rule `AbortIncompleteMultipartUpload` removes it.)
    pub async fn sweep_staging(&self, older_than: Duration) -> Result<usize, BlobError> {
        let cutoff = chrono::Utc::now()
            - chrono::Duration::from_std(older_than).unwrap_or(chrono::Duration::MAX);
        let mut removed = 0;
        let staged: Vec<_> = self
            .store
            .list(Some(&Path::from(STAGING)))
            .try_collect()
            .await?;
        for meta in staged {
            if meta.last_modified <= cutoff {
                self.store.delete(&meta.location).await?;
                removed += 1;
            }
        }
        if let Some(root) = &self.local_root {
            let cutoff = SystemTime::now()
                .checked_sub(older_than)
                .unwrap_or(SystemTime::UNIX_EPOCH);
            for dir in [root.join(STAGING), root.join(PARTS)] {
                for file in partial_files(&dir).await? {
                    let modified = tokio::fs::metadata(&file).await?.modified()?;
                    if modified <= cutoff {
                        tokio::fs::remove_file(&file).await?;
                        removed += 1;
                    }
                }
            }
        }
        Ok(removed)
    }

    /// Streams `body` into a new part of resumable upload `upload` starting at byte `start`, at most `limit`
    /// bytes. What arrived before the body broke off is kept: the part and the size it holds come back, with the
    /// reason it stopped short, if it did.
    pub async fn put_part<S, E>(
        &self,
        upload: &str,
        start: u64,
        body: S,
        limit: u64,
    ) -> Result<(String, u64, Option<PartStop>), BlobError>
    where
        S: Stream<Item = Result<Bytes, E>> + Unpin,
        E: std::fmt::Display,
    {
        // A name of its own, so that a request another server took at the same offset never overwrites it.
        let name = format!("{start:020}-{}", uuid::Uuid::now_v7().simple());
        let location = parts_of(upload).join(name.as_str());
        let sink = self.store.put_multipart(&location).await?;
        let mut writer = WriteMultipart::new_with_chunk_size(sink, PART_BYTES);
        // What arrived before the body stopped is kept: the upload goes on from there.
        match stream_into(&mut writer, body, limit, |_| {}).await {
            Ok((size, stop)) => {
                writer.finish().await?;
                Ok((name, size, stop))
            }
            Err(e) => {
                let _ = writer.abort().await;
                Err(e)
            }
        }
    }

    /// Removes one part (a request that lost to another, or that brought nothing).
    pub async fn delete_part(&self, upload: &str, name: &str) {
        let _ = self.store.delete(&parts_of(upload).join(name)).await;
    }

    /// The first `received` bytes of a resumable upload, read from its parts in order; `None` if the parts do
    /// not cover them.
    pub async fn read_parts(
        &self,
        upload: &str,
        received: u64,
    ) -> Result<
        Option<impl Stream<Item = Result<Bytes, BlobError>> + Send + Unpin + 'static>,
        BlobError,
    > {
        let metas: Vec<_> = self
            .store
            .list(Some(&parts_of(upload)))
            .try_collect()
            .await?;
        let parts = metas
            .into_iter()
            .filter_map(|m| {
                let start = m.location.filename()?.split('-').next()?.parse().ok()?;
                Some(Part {
                    start,
                    size: m.size,
                    location: m.location,
                })
            })
            .collect();
        let Some(path) = chain(parts, received) else {
            return Ok(None);
        };
        let store = self.store.clone();
        Ok(Some(Box::pin(
            futures::stream::iter(path)
                .then(move |part| {
                    let store = store.clone();
                    async move {
                        Ok::<_, BlobError>(
                            store
                                .get(&part.location)
                                .await?
                                .into_stream()
                                .map_err(BlobError::from),
                        )
                    }
                })
                .try_flatten(),
        )))
    }

    /// Removes every part of a resumable upload.
    pub async fn delete_parts(&self, upload: &str) -> Result<(), BlobError> {
        let metas: Vec<_> = self
            .store
            .list(Some(&parts_of(upload)))
            .try_collect()
            .await?;
        for meta in metas {
            match self.store.delete(&meta.location).await {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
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
        self.forget_local_copy(sha256).await;
        match self.store.delete(&blob_path(sha256)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }
}

/// Streams `body` into `writer`, at most `limit` bytes, showing `seen` each chunk: the bytes written and, if the
/// body stopped early, why. The object is left for the caller to finish or abort.
async fn stream_into<S, E>(
    writer: &mut WriteMultipart,
    mut body: S,
    limit: u64,
    mut seen: impl FnMut(&Bytes),
) -> Result<(u64, Option<PartStop>), BlobError>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
    E: std::fmt::Display,
{
    let mut size = 0u64;
    while let Some(chunk) = body.next().await {
        let chunk = match chunk {
            Ok(chunk) => chunk,
            Err(e) => return Ok((size, Some(PartStop::BrokenOff(e.to_string())))),
        };
        if size + chunk.len() as u64 > limit {
            return Ok((size, Some(PartStop::PastEnd)));
        }
        size += chunk.len() as u64;
        seen(&chunk);
        writer.wait_for_capacity(2).await?;
        writer.put(chunk);
    }
    Ok((size, None))
}

/// Why a part stopped short of its request's end.
#[derive(Debug)]
pub enum PartStop {
    /// The body went past the upload's length.
    PastEnd,
    /// The body broke off.
    BrokenOff(String),
}

/// The multipart writer's unfinished files under `dir`, at any depth (`<name>#<n>`: the local backend's own
/// naming, never a committed object's).
async fn partial_files(dir: &FilePath) -> Result<Vec<PathBuf>, BlobError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let mut entries = match tokio::fs::read_dir(&d).await {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(e.into()),
        };
        while let Some(entry) = entries.next_entry().await? {
            if entry.file_type().await?.is_dir() {
                stack.push(entry.path());
            } else if entry.file_name().to_string_lossy().contains('#') {
                out.push(entry.path());
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks(
        parts: Vec<&'static [u8]>,
    ) -> impl Stream<Item = Result<Bytes, std::io::Error>> + Unpin {
        futures::stream::iter(parts.into_iter().map(|p| Ok(Bytes::from_static(p))))
    }

    #[test]
    fn a_scratch_folder_is_emptied_only_when_no_live_process_holds_it() {
        let root = tempfile::tempdir().unwrap();
        let (first, first_claim) = claim_scratch(root.path()).unwrap();
        let (second, _second_claim) = claim_scratch(root.path()).unwrap();
        assert_ne!(first, second);
        std::fs::write(first.join("copy"), b"a").unwrap();
        std::fs::write(second.join("copy"), b"b").unwrap();
        // A crash's leftovers: a folder with no lock beside it.
        std::fs::create_dir(root.path().join("orphan")).unwrap();

        // While both live, a third process leaves their folders alone.
        let (third, _third_claim) = claim_scratch(root.path()).unwrap();
        assert!(first.join("copy").exists() && second.join("copy").exists());
        assert!(!root.path().join("orphan").exists());

        // Once the first has gone, the next start empties its folder and keeps the others.
        drop(first_claim);
        let (_fourth, _fourth_claim) = claim_scratch(root.path()).unwrap();
        assert!(!first.exists());
        assert!(second.join("copy").exists() && third.exists());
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
        assert_eq!(blobs.sweep_staging(Duration::ZERO).await.unwrap(), 1);
        assert!(files_under(&staging).await.is_empty());
    }
}
