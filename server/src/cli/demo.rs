//! `carina demo`: the embedded default dataset. The demo phantom is generated into the data directory once
//! (into a temporary folder renamed when complete, so that a crash never leaves half a phantom), then ingested
//! as a project "Phantom" with one subject and one session holding every file as an asset. The manifest is
//! ingested last: a project without it is an interrupted ingest, removed and done again.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::json;

use carina_core::model_files::PhantomManifest;

use crate::config::Config;
use crate::domain::{AssetKind, Description, FileName, Label, MediaType, Name, UserName};
use crate::services::ingest::{ingest_file, Incoming, IngestPolicy};
use crate::store::BlobStore;
use crate::store::{MetadataStore, NewProject, NewSession, NewSubject, Page, Reach};

pub const SEED: u64 = 1;
const PROJECT: &str = "Phantom";

pub fn phantom_dir(config: &Config) -> PathBuf {
    config.data_dir.join(format!("phantom/demo-seed-{SEED}"))
}

/// Generates the demo phantom unless it is already there.
pub fn ensure_generated(config: &Config) -> anyhow::Result<PathBuf> {
    let dir = phantom_dir(config);
    if carina_core::phantom::manifest_path(&dir).exists() {
        return Ok(dir);
    }
    let partial = dir.with_extension("partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial)
            .with_context(|| format!("cannot clear {}", partial.display()))?;
    }
    println!(
        "generating the demo phantom (seed {SEED}) into {}",
        dir.display()
    );
    super::phantom::generate(
        SEED,
        carina_core::phantom::Preset::Demo,
        &partial,
        &Default::default(),
    )
    .map_err(|e| anyhow::anyhow!("the demo phantom: {e}"))?;
    std::fs::rename(&partial, &dir)
        .with_context(|| format!("cannot move the phantom to {}", dir.display()))?;
    Ok(dir)
}

/// What each of the phantom's files is, in the order they are ingested (the manifest last).
fn files(manifest: &PhantomManifest) -> Vec<(String, AssetKind, &'static str)> {
    let mut out: Vec<(String, AssetKind, &'static str)> = manifest
        .ct_phases
        .iter()
        .map(|phase| (phase.path.clone(), AssetKind::CtVolume, "application/gzip"))
        .collect();
    let em = &manifest.em;
    let truth = &manifest.ground_truth;
    out.extend([
        (manifest.video.path.clone(), AssetKind::Video, "video/mp4"),
        (em.tip.clone(), AssetKind::TrackingLog, "text/csv"),
        (em.reference.clone(), AssetKind::TrackingLog, "text/csv"),
        (
            em.plus_sequence.clone(),
            AssetKind::TrackingLog,
            "application/octet-stream",
        ),
        (
            manifest.calibration.camera.clone(),
            AssetKind::CameraCalibration,
            "application/x-yaml",
        ),
        (
            manifest.calibration.registration.clone(),
            AssetKind::Other,
            "application/json",
        ),
        (manifest.tree.clone(), AssetKind::Other, "application/json"),
        (truth.frames.clone(), AssetKind::Annotation, "text/csv"),
        (
            truth.phases.clone(),
            AssetKind::Annotation,
            "application/json",
        ),
        (
            truth.breathing.clone(),
            AssetKind::Annotation,
            "application/json",
        ),
        ("manifest.json".into(), AssetKind::Other, "application/json"),
    ]);
    out
}

/// Ingests the phantom at `dir` as the project "Phantom", unless a complete ingest is already there.
pub async fn ensure_ingested(
    store: &dyn MetadataStore,
    blobs: &BlobStore,
    dir: &Path,
) -> anyhow::Result<()> {
    let manifest = PhantomManifest::read_from(dir)?;
    let wanted: std::collections::BTreeSet<String> = files(&manifest)
        .into_iter()
        .map(|(path, _, _)| path)
        .collect();
    let demo = UserName::parse("carina-demo")?;
    let projects = store
        .list_projects(&Reach::All, &Page::first(Page::MAX_LIMIT))
        .await?;
    for project in projects.iter().filter(|p| p.name.as_str() == PROJECT) {
        // Complete when the project holds every file of the phantom: a crash part-way leaves fewer.
        if ingested_files(store, project.id).await? == wanted {
            return Ok(());
        }
        store.delete_project(project.id, true, None, &demo).await?;
    }
    let project = store
        .create_project(NewProject {
            name: Name::parse(PROJECT)?,
            description: Description::parse("carina's deformable airway phantom")?,
            created_by: demo.clone(),
            // The demo's account is an administrator, who reaches every project.
            owner: None,
        })
        .await?;
    let subject = store
        .create_subject(NewSubject {
            project_id: project.id,
            label: Label::parse("phantom-01")?,
            description: Description::parse(
                "digital twin of the paper's silicone airway phantom, with ground truth",
            )?,
            created_by: demo.clone(),
        })
        .await?;
    let session = store
        .create_session(NewSession {
            subject_id: subject.id,
            label: Label::parse(&format!("demo-seed-{SEED}"))?,
            acquired_on: None,
            description: Description::parse(
                "six CT phases, bronchoscope video, EM logs, calibration, ground truth",
            )?,
            created_by: demo.clone(),
        })
        .await?;
    let session_id = session.id;
    for (relative, kind, media) in files(&manifest) {
        let path = dir.join(&relative);
        let name = relative.rsplit('/').next().unwrap_or(&relative).to_owned();
        let incoming = Incoming {
            session_id,
            kind,
            file_name: FileName::parse(&name)?,
            media_type: MediaType::parse(media)?,
            created_by: UserName::parse("carina-demo")?,
            metadata: json!({ "phantom_path": relative, "client_file_name": relative }),
        };
        // The phantom's files are NIfTI and carina's own: no DICOM to de-identify.
        ingest_file(store, blobs, &IngestPolicy::default(), incoming, &path)
            .await
            .with_context(|| format!("cannot ingest {}", path.display()))?;
    }
    Ok(())
}

/// The phantom paths of the files a project's sessions hold.
async fn ingested_files(
    store: &dyn MetadataStore,
    project: crate::domain::ProjectId,
) -> anyhow::Result<std::collections::BTreeSet<String>> {
    let mut paths = std::collections::BTreeSet::new();
    let all = || Page::first(Page::MAX_LIMIT);
    for subject in store.list_subjects(project, &all()).await? {
        for session in store.list_sessions(subject.id, &all()).await? {
            for asset in store.list_assets(session.id, None, &all()).await? {
                if let Some(path) = asset.metadata["phantom_path"].as_str() {
                    paths.insert(path.to_owned());
                }
            }
        }
    }
    Ok(paths)
}

/// Queues the `build-airway-model` job over the phantom's six CT phases, unless one was already queued for its
/// session (whatever became of it: a finished model is kept, a failed one is there to be read).
pub async fn ensure_model_job(store: &crate::store::SqlStore) -> anyhow::Result<()> {
    use crate::store::{JobFilter, JobQueue, NewJob};
    let projects = store
        .list_projects(&Reach::All, &Page::first(Page::MAX_LIMIT))
        .await?;
    let Some(project) = projects.iter().find(|p| p.name.as_str() == PROJECT) else {
        return Ok(());
    };
    let project_id = project.id;
    for subject in store
        .list_subjects(project_id, &Page::first(Page::MAX_LIMIT))
        .await?
    {
        let subject_id = subject.id;
        for session in store
            .list_sessions(subject_id, &Page::first(Page::MAX_LIMIT))
            .await?
        {
            let session_id = session.id;
            let filter = JobFilter {
                session_id: Some(session_id),
                state: None,
                reach: Reach::All,
            };
            let jobs = store
                .list_jobs(&filter, &Page::first(Page::MAX_LIMIT))
                .await?;
            if jobs
                .iter()
                .any(|j| j.kind.as_str() == crate::jobs::kinds::BUILD_AIRWAY_MODEL)
            {
                continue;
            }
            let mut cts: Vec<_> = store
                .list_assets(
                    session_id,
                    Some(AssetKind::CtVolume),
                    &Page::first(Page::MAX_LIMIT),
                )
                .await?
                .into_iter()
                .filter(|a| a.produced_by_job.is_none())
                .collect();
            cts.sort_by(|a, b| a.file_name.as_str().cmp(b.file_name.as_str()));
            if cts.len() < 2 {
                continue;
            }
            store
                .submit(NewJob {
                    session_id,
                    kind: crate::domain::JobKind::parse(crate::jobs::kinds::BUILD_AIRWAY_MODEL)?,
                    parameters: json!({}),
                    inputs: cts.iter().map(|a| a.id).collect(),
                    created_by: UserName::parse("carina-demo")?,
                    max_attempts: 3,
                })
                .await?;
        }
    }
    Ok(())
}

/// How the demo tracks its video: every field (registration and tracking take some 50 ms a field on two cores,
/// so the demo's 24 s of video are tracked a minute after its model is built), the tracker's defaults.
pub fn track_parameters() -> serde_json::Value {
    json!({"every": 1})
}

/// Queues `track-video` over the demo session's video once its model job has succeeded, unless one was already
/// queued. Returns whether the demo's tracking is queued (or was before).
pub async fn ensure_track_job(store: &crate::store::SqlStore) -> anyhow::Result<bool> {
    use crate::jobs::kinds::{BUILD_AIRWAY_MODEL, TRACK_VIDEO};
    use crate::store::{JobFilter, JobQueue, NewJob};
    let all = || Page::first(Page::MAX_LIMIT);
    let projects = store.list_projects(&Reach::All, &all()).await?;
    let Some(project) = projects.iter().find(|p| p.name.as_str() == PROJECT) else {
        return Ok(false);
    };
    let mut queued = false;
    for subject in store.list_subjects(project.id, &all()).await? {
        for session in store.list_sessions(subject.id, &all()).await? {
            let filter = JobFilter {
                session_id: Some(session.id),
                state: None,
                reach: Reach::All,
            };
            let jobs = store.list_jobs(&filter, &all()).await?;
            if jobs.iter().any(|j| j.kind.as_str() == TRACK_VIDEO) {
                queued = true;
                continue;
            }
            let Some(model) = jobs.iter().find(|j| {
                j.kind.as_str() == BUILD_AIRWAY_MODEL
                    && j.state == crate::domain::JobState::Succeeded
            }) else {
                continue;
            };
            let assets = store.list_assets(session.id, None, &all()).await?;
            let by_path = |path: &str| {
                assets
                    .iter()
                    .find(|a| a.metadata["phantom_path"].as_str() == Some(path))
                    .map(|a| a.id)
            };
            let from_model = |name: &str| {
                assets
                    .iter()
                    .find(|a| a.produced_by_job == Some(model.id) && a.file_name.as_str() == name)
                    .map(|a| a.id)
            };
            let inputs: Option<Vec<_>> = [
                by_path("video/bronchoscopy.mp4"),
                by_path("calibration/camera.yml"),
                by_path("em/tip.csv"),
                by_path("em/reference.csv"),
                by_path("calibration/registration.json"),
                from_model("shape_model.json"),
                from_model("deformation.bin"),
                // The first phase's CT, whose planes the recording shows through the camera.
                by_path("ct/phase-0.nii.gz"),
            ]
            .into_iter()
            .collect();
            let Some(inputs) = inputs else {
                tracing::warn!("the demo session lacks an input of the tracking; none is queued");
                continue;
            };
            store
                .submit(NewJob {
                    session_id: session.id,
                    kind: crate::domain::JobKind::parse(TRACK_VIDEO)?,
                    parameters: track_parameters(),
                    inputs,
                    created_by: UserName::parse("carina-demo")?,
                    max_attempts: 3,
                })
                .await?;
            queued = true;
        }
    }
    Ok(queued)
}

/// Waits (in the background) for the demo's model and then queues its tracking.
pub fn track_when_modelled(
    store: std::sync::Arc<crate::store::SqlStore>,
    wake: std::sync::Arc<tokio::sync::Notify>,
) {
    tokio::spawn(async move {
        loop {
            match ensure_track_job(&store).await {
                Ok(true) => {
                    wake.notify_one();
                    return;
                }
                Ok(false) => {}
                Err(e) => {
                    tracing::warn!("cannot queue the demo's tracking: {e:#}");
                    return;
                }
            }
            tokio::time::sleep(std::time::Duration::from_secs(2)).await;
        }
    });
}

/// The demo's account, made on the first run with a made-up password (only its hash is kept), and how to log
/// in, to print once the server listens at `url`: a one-time link good for ten minutes, so that the demo's
/// first page opens in one step, and the password for later.
pub async fn ensure_demo_user(
    store: &dyn crate::store::AccountStore,
    url: &str,
) -> anyhow::Result<String> {
    use crate::services::accounts::{add_user, issue_login_ticket, random_text, TICKET_MS};
    let name = UserName::parse(DEMO_USER)?;
    let password = if store.credentials(&name).await?.is_some() {
        "printed when it was made".to_owned()
    } else {
        let password = random_text();
        add_user(store, DEMO_USER, &password, true, &name).await?;
        format!("{password} (shown once)")
    };
    let ticket = issue_login_ticket(store, &name, chrono::Utc::now().timestamp_millis()).await?;
    Ok(format!(
        "Log in by opening {url}login.html#ticket={ticket} (works once, for {} minutes).\n\
         Later, log in as {DEMO_USER} with the password {password}, or add someone: carina user add NAME",
        TICKET_MS / 60_000
    ))
}

const DEMO_USER: &str = "demo";

/// Makes the demo's account the owner of the project "Phantom", as if it had made it.
pub async fn ensure_demo_owner(store: &crate::store::SqlStore) -> anyhow::Result<()> {
    use crate::store::{AccountStore, MembershipStore};
    let name = UserName::parse(DEMO_USER)?;
    let Some(credentials) = store.credentials(&name).await? else {
        return Ok(());
    };
    let projects = store
        .list_projects(&Reach::All, &Page::first(Page::MAX_LIMIT))
        .await?;
    for project in projects.iter().filter(|p| p.name.as_str() == PROJECT) {
        if store
            .role_in(credentials.user.id, project.id)
            .await?
            .is_none()
        {
            store
                .set_role(
                    project.id,
                    credentials.user.id,
                    crate::domain::ProjectRole::Owner,
                    &name,
                )
                .await?;
        }
    }
    Ok(())
}
