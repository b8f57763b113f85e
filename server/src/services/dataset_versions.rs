//! A data set version made from a selection of a project: the manifest (format, project, the version's name,
//! and per asset its subject, session, kind, file name, media type, size, SHA-256 and metadata) written once as
//! canonical JSON, and the labels of the selection's tracked videos as they stand, one `labels.csv` per job.
//! Nothing later changes it: assets edited or deleted afterwards keep their bytes in the version.

use std::collections::BTreeMap;

use carina_core::model_files::write_labels_csv;
use serde_json::{json, Value};
use sha2::Digest;

use crate::domain::{
    AssetId, Description, JobState, Name, ProjectId, SessionId, Sha256, UserName, VersionId,
};
use crate::services::label_export::labelled_poses;
use crate::store::{
    Asset, DatasetStore, DatasetVersion, FrameLabelStore, JobFilter, JobQueue, MetadataStore,
    NewDatasetVersion, Page, Reach, StoreError,
};

/// The name and version of the manifest's format, for readers of bundles.
pub const MANIFEST_FORMAT: &str = "carina-dataset-version";
pub const MANIFEST_FORMAT_VERSION: u32 = 1;

/// What goes into a version: the whole project, some of its sessions, or some of its assets.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    pub sessions: Vec<SessionId>,
    pub assets: Vec<AssetId>,
}

#[derive(Debug, thiserror::Error)]
pub enum VersionError {
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A session or asset of the selection is in another project (or nowhere).
    #[error("{0}")]
    NotInProject(String),
    #[error("the selection holds no asset")]
    Empty,
}

pub struct Stores<'a> {
    pub meta: &'a dyn MetadataStore,
    pub queue: &'a dyn JobQueue,
    pub labels: &'a dyn FrameLabelStore,
    pub datasets: &'a dyn DatasetStore,
}

/// The selection's assets, each with its subject's and session's labels, in session and asset order.
async fn selected_assets(
    meta: &dyn MetadataStore,
    project: ProjectId,
    selection: &Selection,
) -> Result<Vec<(String, String, Asset)>, VersionError> {
    let subjects = Page::every(
        |p| async move { meta.list_subjects(project, &p).await },
        |s| s.id.to_string(),
    )
    .await?;
    let mut out = Vec::new();
    let mut seen_sessions = Vec::new();
    for subject in &subjects {
        let sessions = Page::every(
            |p| async move { meta.list_sessions(subject.id, &p).await },
            |s| s.id.to_string(),
        )
        .await?;
        for session in sessions {
            seen_sessions.push(session.id);
            let assets = Page::every(
                |p| async move { meta.list_assets(session.id, None, &p).await },
                |a| a.id.to_string(),
            )
            .await?;
            for asset in assets {
                let wanted = (selection.sessions.is_empty() && selection.assets.is_empty())
                    || selection.sessions.contains(&session.id)
                    || selection.assets.contains(&asset.id);
                if wanted {
                    out.push((
                        subject.label.as_str().to_owned(),
                        session.label.as_str().to_owned(),
                        asset,
                    ));
                }
            }
        }
    }
    if let Some(stray) = selection
        .sessions
        .iter()
        .find(|s| !seen_sessions.contains(s))
    {
        return Err(VersionError::NotInProject(format!(
            "session {stray} is not in this project"
        )));
    }
    if let Some(stray) = selection
        .assets
        .iter()
        .find(|a| !out.iter().any(|(_, _, asset)| asset.id == **a))
    {
        return Err(VersionError::NotInProject(format!(
            "asset {stray} is not in this project"
        )));
    }
    if out.is_empty() {
        return Err(VersionError::Empty);
    }
    Ok(out)
}

/// The current labels of every labelled tracked video in the sessions of `assets`, as `labels/{job}.csv`.
async fn label_files(
    stores: &Stores<'_>,
    project: ProjectId,
    assets: &[(String, String, Asset)],
) -> Result<BTreeMap<String, String>, VersionError> {
    let mut sessions: Vec<SessionId> = assets.iter().map(|(_, _, a)| a.session_id).collect();
    sessions.sort();
    sessions.dedup();
    let mut files = BTreeMap::new();
    for session in sessions {
        let filter = JobFilter {
            session_id: Some(session),
            state: Some(JobState::Succeeded),
            reach: Reach::Only(vec![project]),
        };
        let filter = &filter;
        let jobs = Page::every(
            |p| async move { stores.queue.list_jobs(filter, &p).await },
            |j| j.id.to_string(),
        )
        .await?;
        for job in jobs {
            let labels = stores.labels.current_labels(job.id, None).await?;
            if labels.is_empty() {
                continue;
            }
            let poses = stores
                .queue
                .job_poses(job.id, 0..i64::MAX, None, 10_000_000)
                .await?;
            let rows = labelled_poses(&labels, &poses);
            if !rows.is_empty() {
                files.insert(format!("labels/{}.csv", job.id), write_labels_csv(&rows));
            }
        }
    }
    Ok(files)
}

fn sha256_of(bytes: &[u8]) -> Sha256 {
    Sha256::from_digest(&sha2::Sha256::digest(bytes))
}

/// The manifest's entry for one asset.
pub fn asset_entry(subject: &str, session: &str, asset: &Asset) -> Value {
    json!({
        "id": asset.id,
        "subject": subject,
        "session": session,
        "kind": asset.kind.as_str(),
        "file_name": asset.file_name.as_str(),
        "media_type": asset.media_type.as_str(),
        "size_bytes": asset.size_bytes,
        "sha256": asset.sha256.as_str(),
        "created_at_ms": asset.created_at,
        "created_by": asset.created_by.as_str(),
        "metadata": asset.metadata,
        "path": bundle_path(asset.id, asset.file_name.as_str()),
    })
}

/// Where an asset's bytes sit in a bundle.
pub fn bundle_path(asset: AssetId, file_name: &str) -> String {
    format!("assets/{asset}/{file_name}")
}

/// Makes the version: its manifest, its labels, its blobs held.
pub async fn create_version(
    stores: &Stores<'_>,
    project: ProjectId,
    name: Name,
    description: Description,
    selection: &Selection,
    by: &UserName,
    imported_from: Option<Value>,
) -> Result<DatasetVersion, VersionError> {
    let record = stores.meta.get_project(project).await?;
    let assets = selected_assets(stores.meta, project, selection).await?;
    let labels = label_files(stores, project, &assets).await?;
    let id = VersionId::generate();
    let mut manifest = json!({
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_FORMAT_VERSION,
        "version": { "id": id, "name": name.as_str(), "description": description.as_str(),
                     "created_by": by.as_str(),
                     "created_at": chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true) },
        "project": { "id": project, "name": record.name.as_str() },
        "assets": assets.iter().map(|(subject, session, a)| asset_entry(subject, session, a)).collect::<Vec<_>>(),
        "labels": labels.iter().map(|(path, text)| json!({ "path": path, "sha256": sha256_of(text.as_bytes()).as_str(), "size_bytes": text.len() })).collect::<Vec<_>>(),
    });
    if let Some(from) = imported_from {
        manifest["imported_from"] = from;
    }
    // serde_json's maps are sorted by key: the same content is always the same bytes.
    let text = serde_json::to_string_pretty(&manifest).expect("JSON values serialise");
    let manifest_sha256 = sha256_of(text.as_bytes());
    Ok(stores
        .datasets
        .create_version(NewDatasetVersion {
            id,
            project_id: project,
            name,
            description,
            blobs: assets.iter().map(|(_, _, a)| a.sha256.clone()).collect(),
            manifest: text,
            manifest_sha256,
            label_files: labels,
            created_by: by.clone(),
        })
        .await?)
}
