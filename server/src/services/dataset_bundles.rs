//! A data set version as one tar, and a tar back into a project. The bundle holds `manifest.json` (the version's
//! manifest, byte for byte: its SHA-256 is the one the version is cited by), every asset's bytes at the path the
//! manifest gives, the labels as they stood (`labels/{job}.csv`) and the audit log of the version's records up
//! to its making (`audit.jsonl`). It is written as it is sent, a blob at a time, so a bundle of any size holds
//! little memory; it is read back from disk, each file checked against the manifest before anything is stored.

use std::collections::{BTreeMap, HashSet};
use std::io::Read;
use std::sync::Arc;

use bytes::Bytes;
use futures::{Stream, StreamExt};
use serde::Deserialize;
use serde_json::{json, Value};
use sha2::Digest;
use tokio::sync::mpsc;

use crate::domain::{
    AssetKind, Description, FileName, Label, MediaType, Name, ProjectId, Sha256, UserId, UserName,
};
use crate::services::dataset_versions::{
    self, Selection, Stores, MANIFEST_FORMAT, MANIFEST_FORMAT_VERSION,
};
use crate::services::ingest::{ingest_file, Incoming, IngestError, IngestPolicy};
use crate::store::{
    AuditFilter, BlobError, BlobStore, DatasetVersion, MetadataStore, NewProject, NewSession,
    NewSubject, Page, Staged, StoreError,
};

const BLOCK: usize = 512;

fn header(path: &str, size: u64, mtime_s: u64) -> std::io::Result<[u8; BLOCK]> {
    let mut h = tar::Header::new_ustar();
    h.set_path(path)?;
    h.set_size(size);
    h.set_mode(0o644);
    h.set_mtime(mtime_s);
    h.set_entry_type(tar::EntryType::Regular);
    h.set_cksum();
    Ok(*h.as_bytes())
}

fn padding(size: u64) -> Bytes {
    let rest = (size % BLOCK as u64) as usize;
    Bytes::from(vec![0u8; if rest == 0 { 0 } else { BLOCK - rest }])
}

#[derive(Deserialize)]
struct ManifestAsset {
    id: String,
    subject: String,
    session: String,
    kind: String,
    file_name: String,
    media_type: String,
    size_bytes: u64,
    sha256: String,
    #[serde(default)]
    metadata: Value,
    path: String,
}

#[derive(Deserialize)]
struct ManifestVersion {
    id: String,
    name: String,
    #[serde(default)]
    description: String,
}

#[derive(Deserialize)]
struct Manifest {
    format: String,
    format_version: u32,
    version: ManifestVersion,
    assets: Vec<ManifestAsset>,
}

fn manifest_of(text: &str) -> Result<Manifest, String> {
    let manifest: Manifest = serde_json::from_str(text)
        .map_err(|e| format!("manifest.json is not a version's manifest: {e}"))?;
    if manifest.format != MANIFEST_FORMAT || manifest.format_version != MANIFEST_FORMAT_VERSION {
        return Err(format!(
            "manifest.json is {} version {}; this carina reads {MANIFEST_FORMAT} version {MANIFEST_FORMAT_VERSION}",
            manifest.format, manifest.format_version
        ));
    }
    Ok(manifest)
}

/// The audit log of the version's records (its project's subjects, sessions and assets it names, and the
/// version itself), oldest first, up to the version's making.
async fn audit_lines(
    meta: &dyn MetadataStore,
    version: &DatasetVersion,
    ids: &HashSet<String>,
) -> Result<String, StoreError> {
    let filter = &AuditFilter::Project(version.project_id);
    let entries = Page::every(
        |p| async move { meta.audit_log(filter, &p).await },
        |e| e.id.clone(),
    )
    .await?;
    let mut lines: Vec<Value> = entries
        .into_iter()
        .filter(|e| e.at <= version.created_at && ids.contains(&e.entity_id))
        .map(|e| {
            json!({
                "id": e.id, "at_ms": e.at, "actor": e.actor.as_str(), "action": e.action,
                "entity": e.entity, "entity_id": e.entity_id, "before": e.before, "after": e.after,
            })
        })
        .collect();
    lines.reverse();
    Ok(lines.iter().map(|l| format!("{l}\n")).collect())
}

/// The bundle of `version`, as a stream of bytes. Every blob is looked up first, so that a missing one is an
/// error before the first byte is sent rather than a cut-off download.
pub async fn export(
    meta: Arc<dyn MetadataStore>,
    blobs: BlobStore,
    version: DatasetVersion,
) -> Result<impl Stream<Item = Result<Bytes, std::io::Error>> + Send + 'static, ExportError> {
    let manifest = manifest_of(&version.manifest).map_err(ExportError::Corrupt)?;
    for asset in &manifest.assets {
        let sha = Sha256::parse(&asset.sha256).map_err(|e| ExportError::Corrupt(e.to_string()))?;
        blobs.size(&sha).await?;
    }
    let mut ids: HashSet<String> = manifest.assets.iter().map(|a| a.id.clone()).collect();
    ids.insert(version.id.to_string());
    let (store, project) = (meta.as_ref(), version.project_id);
    let subjects = Page::every(
        |p| async move { store.list_subjects(project, &p).await },
        |s| s.id.to_string(),
    )
    .await?;
    for subject in subjects {
        if manifest
            .assets
            .iter()
            .any(|a| a.subject == subject.label.as_str())
        {
            ids.insert(subject.id.to_string());
            let subject = subject.id;
            let sessions = Page::every(
                |p| async move { store.list_sessions(subject, &p).await },
                |s| s.id.to_string(),
            )
            .await?;
            for session in sessions {
                ids.insert(session.id.to_string());
            }
        }
    }
    let audit = audit_lines(meta.as_ref(), &version, &ids).await?;
    let (tx, rx) = mpsc::channel::<Result<Bytes, std::io::Error>>(4);
    let tar = TarStream {
        tx,
        mtime: (version.created_at / 1000).max(0) as u64,
    };
    tokio::spawn(async move {
        if let Err(TarStop::Failed(e)) =
            write_bundle(&tar, &blobs, &version, &manifest, audit).await
        {
            // The body ends in an error, so the client sees a broken download rather than a short tar.
            let _ = tar.tx.send(Err(e)).await;
        }
    });
    Ok(futures::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|item| (item, rx))
    }))
}

async fn write_bundle(
    tar: &TarStream,
    blobs: &BlobStore,
    version: &DatasetVersion,
    manifest: &Manifest,
    audit: String,
) -> Result<(), TarStop> {
    tar.entry("manifest.json", version.manifest.clone().into_bytes())
        .await?;
    for asset in &manifest.assets {
        let sha = Sha256::parse(&asset.sha256).map_err(TarStop::failed)?;
        let stream = blobs.read(&sha, None).await.map_err(TarStop::failed)?;
        tar.blob(&asset.path, asset.size_bytes, stream).await?;
    }
    for (path, text) in &version.label_files {
        tar.entry(path, text.clone().into_bytes()).await?;
    }
    tar.entry("audit.jsonl", audit.into_bytes()).await?;
    tar.finish().await
}

/// A ustar archive written as it is sent: each entry its header, its bytes and the padding to a block, into a
/// bounded channel that the HTTP body reads, so that the writer waits for a slow client.
struct TarStream {
    tx: mpsc::Sender<Result<Bytes, std::io::Error>>,
    mtime: u64,
}

/// Why writing a bundle stopped early.
enum TarStop {
    /// The client went away: there is no one to tell.
    Gone,
    /// Something failed, to be passed on as the body's error.
    Failed(std::io::Error),
}

impl TarStop {
    fn failed(e: impl std::fmt::Display) -> Self {
        Self::Failed(std::io::Error::other(e.to_string()))
    }
}

impl TarStream {
    async fn send(&self, bytes: Bytes) -> Result<(), TarStop> {
        self.tx.send(Ok(bytes)).await.map_err(|_| TarStop::Gone)
    }

    async fn header(&self, path: &str, size: u64) -> Result<(), TarStop> {
        let head = header(path, size, self.mtime).map_err(TarStop::Failed)?;
        self.send(Bytes::copy_from_slice(&head)).await
    }

    /// A file held in memory (the manifest, the labels, the audit log).
    async fn entry(&self, path: &str, bytes: Vec<u8>) -> Result<(), TarStop> {
        let size = bytes.len() as u64;
        self.header(path, size).await?;
        self.send(Bytes::from(bytes)).await?;
        self.send(padding(size)).await
    }

    /// A file streamed from the blob store, `size` bytes as its header says; a blob that turns out shorter or
    /// longer fails the bundle rather than shifting every entry after it.
    async fn blob<S, E>(&self, path: &str, size: u64, stream: S) -> Result<(), TarStop>
    where
        S: Stream<Item = Result<Bytes, E>>,
        E: std::fmt::Display,
    {
        self.header(path, size).await?;
        let mut stream = std::pin::pin!(stream);
        let mut sent = 0u64;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.map_err(TarStop::failed)?;
            sent += chunk.len() as u64;
            if sent > size {
                return Err(TarStop::failed(format!(
                    "{path} holds more than the {size} bytes of the manifest"
                )));
            }
            self.send(chunk).await?;
        }
        if sent != size {
            return Err(TarStop::failed(format!(
                "{path} holds {sent} bytes in the store, not the {size} of the manifest"
            )));
        }
        self.send(padding(size)).await
    }

    /// The two zero blocks that end a tar.
    async fn finish(&self) -> Result<(), TarStop> {
        self.send(Bytes::from(vec![0u8; 2 * BLOCK])).await
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Blob(#[from] BlobError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("the version's manifest is unreadable: {0}")]
    Corrupt(String),
}

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// Not a bundle, or one whose files do not match its manifest.
    #[error("{0}")]
    Damaged(String),
    /// A file of the bundle that carina refuses as its kind.
    #[error("{path}: {source}")]
    Refused { path: String, source: IngestError },
    #[error(transparent)]
    Blob(#[from] BlobError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Internal(String),
}

/// What an import made.
pub struct Imported {
    pub project: ProjectId,
    pub version: DatasetVersion,
}

struct Unpacked {
    manifest: Manifest,
    manifest_sha256: String,
    /// Manifest path → the file on disk, checked.
    files: BTreeMap<String, std::path::PathBuf>,
}

/// Reads the tar at `path` into `dir`, every asset file checked against the manifest (size and SHA-256).
fn unpack(path: &std::path::Path, dir: &std::path::Path) -> Result<Unpacked, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("the bundle cannot be read: {e}"))?;
    let mut archive = tar::Archive::new(std::io::BufReader::new(file));
    let mut entries = archive.entries().map_err(|e| format!("not a tar: {e}"))?;
    let mut first = entries
        .next()
        .ok_or("the bundle is empty")?
        .map_err(|e| format!("not a tar: {e}"))?;
    if first
        .path()
        .map(|p| p.to_string_lossy() != "manifest.json")
        .unwrap_or(true)
    {
        return Err("a bundle begins with manifest.json".into());
    }
    let mut text = String::new();
    first
        .by_ref()
        .take(64 << 20)
        .read_to_string(&mut text)
        .map_err(|e| format!("manifest.json: {e}"))?;
    let manifest = manifest_of(&text)?;
    let manifest_sha256 = hex::encode(sha2::Sha256::digest(text.as_bytes()));
    let wanted: BTreeMap<&str, &ManifestAsset> = manifest
        .assets
        .iter()
        .map(|a| (a.path.as_str(), a))
        .collect();
    let mut files = BTreeMap::new();
    for (n, entry) in entries.enumerate() {
        let mut entry =
            entry.map_err(|e| format!("the tar is damaged after manifest.json: {e}"))?;
        let name = entry
            .path()
            .map_err(|e| format!("an entry's name: {e}"))?
            .to_string_lossy()
            .into_owned();
        let Some(asset) = wanted.get(name.as_str()) else {
            continue;
        };
        let target = dir.join(format!("{n}"));
        let mut out = std::fs::File::create(&target).map_err(|e| format!("{name}: {e}"))?;
        let mut hasher = sha2::Sha256::new();
        let mut buffer = vec![0u8; 1 << 16];
        let mut size = 0u64;
        loop {
            let k = entry
                .read(&mut buffer)
                .map_err(|e| format!("{name}: {e}"))?;
            if k == 0 {
                break;
            }
            hasher.update(&buffer[..k]);
            std::io::Write::write_all(&mut out, &buffer[..k])
                .map_err(|e| format!("{name}: {e}"))?;
            size += k as u64;
        }
        let digest = hex::encode(hasher.finalize());
        if size != asset.size_bytes || digest != asset.sha256 {
            return Err(format!(
                "{name} is not the file the manifest names: {size} bytes with SHA-256 {digest}, where the manifest says {} bytes with {}",
                asset.size_bytes, asset.sha256
            ));
        }
        files.insert(name, target);
    }
    if let Some(missing) = manifest
        .assets
        .iter()
        .find(|a| !files.contains_key(&a.path))
    {
        return Err(format!(
            "{} is in the manifest but not in the bundle",
            missing.path
        ));
    }
    Ok(Unpacked {
        manifest,
        manifest_sha256,
        files,
    })
}

pub struct ImportContext<'a> {
    pub stores: Stores<'a>,
    pub blobs: &'a BlobStore,
    pub policy: IngestPolicy,
    pub by: UserName,
    pub owner: UserId,
    pub scratch: &'a std::path::Path,
}

/// Imports the staged bundle as a new project named `name` (or after the version), with the version made again
/// in it. Either all of it is stored, or, when a file is refused, the project is removed again.
pub async fn import(
    cx: &ImportContext<'_>,
    staged: &Staged,
    name: Option<Name>,
) -> Result<Imported, ImportError> {
    let dir = tempfile::tempdir_in(cx.scratch).map_err(|e| ImportError::Internal(e.to_string()))?;
    // Held until the tar is unpacked: on a remote store, a copy in this process's scratch folder.
    let tar_file = cx.blobs.staged_file(staged).await?;
    let tar_path = tar_file.path().to_owned();
    let into = dir.path().to_owned();
    let unpacked = tokio::task::spawn_blocking(move || unpack(&tar_path, &into))
        .await
        .map_err(|e| ImportError::Internal(e.to_string()))?
        .map_err(ImportError::Damaged)?;
    let manifest = &unpacked.manifest;
    let meta = cx.stores.meta;
    let name = match name {
        Some(n) => n,
        None => Name::parse(&format!("{} (imported)", manifest.version.name))
            .map_err(|e| ImportError::Damaged(format!("the version's name: {e}")))?,
    };
    let project = meta
        .create_project(NewProject {
            name,
            description: Description::parse(&format!(
                "imported from data set version {} (manifest SHA-256 {})",
                manifest.version.id, unpacked.manifest_sha256
            ))
            .map_err(|e| ImportError::Internal(e.to_string()))?,
            created_by: cx.by.clone(),
            owner: Some(cx.owner),
        })
        .await?;
    match fill(cx, project.id, &unpacked).await {
        Ok(version) => Ok(Imported {
            project: project.id,
            version,
        }),
        Err(e) => {
            if let Err(undo) = meta.delete_project(project.id, true, None, &cx.by).await {
                tracing::error!(
                    "an import failed and its project {} could not be removed: {undo}",
                    project.id
                );
            }
            Err(e)
        }
    }
}

async fn fill(
    cx: &ImportContext<'_>,
    project: ProjectId,
    unpacked: &Unpacked,
) -> Result<DatasetVersion, ImportError> {
    let meta = cx.stores.meta;
    let damaged = |what: String| ImportError::Damaged(what);
    let mut subjects = BTreeMap::new();
    let mut sessions = BTreeMap::new();
    for asset in &unpacked.manifest.assets {
        let subject = match subjects.get(&asset.subject) {
            Some(id) => *id,
            None => {
                let label = Label::parse(&asset.subject)
                    .map_err(|e| damaged(format!("{}: subject: {e}", asset.path)))?;
                let made = meta
                    .create_subject(NewSubject {
                        project_id: project,
                        label,
                        description: Description::default(),
                        created_by: cx.by.clone(),
                    })
                    .await?;
                subjects.insert(asset.subject.clone(), made.id);
                made.id
            }
        };
        let key = (asset.subject.clone(), asset.session.clone());
        let session = match sessions.get(&key) {
            Some(id) => *id,
            None => {
                let label = Label::parse(&asset.session)
                    .map_err(|e| damaged(format!("{}: session: {e}", asset.path)))?;
                let made = meta
                    .create_session(NewSession {
                        subject_id: subject,
                        label,
                        acquired_on: None,
                        description: Description::default(),
                        created_by: cx.by.clone(),
                    })
                    .await?;
                sessions.insert(key, made.id);
                made.id
            }
        };
        let kind: AssetKind = asset
            .kind
            .parse()
            .map_err(|e: crate::domain::Invalid| damaged(format!("{}: {e}", asset.path)))?;
        let mut metadata = if asset.metadata.is_object() {
            asset.metadata.clone()
        } else {
            json!({})
        };
        if let Some(fields) = metadata.as_object_mut() {
            // carina reads the file again and writes its own summary.
            fields.remove("format");
        }
        let incoming = Incoming {
            session_id: session,
            kind,
            file_name: FileName::parse(&asset.file_name)
                .map_err(|e| damaged(format!("{}: {e}", asset.path)))?,
            media_type: MediaType::parse(&asset.media_type)
                .map_err(|e| damaged(format!("{}: {e}", asset.path)))?,
            created_by: cx.by.clone(),
            metadata,
        };
        ingest_file(
            meta,
            cx.blobs,
            &cx.policy,
            incoming,
            &unpacked.files[&asset.path],
        )
        .await
        .map_err(|source| ImportError::Refused {
            path: asset.path.clone(),
            source,
        })?;
    }
    let version = &unpacked.manifest.version;
    dataset_versions::create_version(
        &cx.stores,
        project,
        Name::parse(&version.name).map_err(|e| damaged(format!("the version's name: {e}")))?,
        Description::parse(&version.description)
            .map_err(|e| damaged(format!("the version's description: {e}")))?,
        &Selection::default(),
        &cx.by,
        Some(json!({ "version_id": version.id, "manifest_sha256": unpacked.manifest_sha256 })),
    )
    .await
    .map_err(|e| match e {
        dataset_versions::VersionError::Store(s) => ImportError::Store(s),
        other => ImportError::Internal(other.to_string()),
    })
}
