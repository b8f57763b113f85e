//! The store: metadata in SQL (SQLite embedded, or PostgreSQL), file content in a content-addressed blob store.
//! Handlers and workers see the metadata only through the [`MetadataStore`] and [`JobQueue`] traits.

pub mod accounts;
mod blob;
mod clock;
pub mod dataset_versions;
pub mod frame_labels;
pub mod memberships;
mod records;
pub mod resumable_uploads;
mod sql;
pub mod tags;

use async_trait::async_trait;

pub use accounts::AccountStore;
pub use blob::{
    BlobError, BlobLocation, BlobStore, LocalFile, PartStop, S3Location, Staged, StoredBlob,
};
pub use carina_core::model_files::RegisteredPose;
pub use clock::{Clock, ManualClock, SystemClock};
pub use dataset_versions::{DatasetStore, DatasetVersion, NewDatasetVersion};
pub use frame_labels::{FrameLabel, FrameLabelStore, NewFrameLabel};
pub use memberships::{Member, MembershipStore};
pub use records::{Asset, AuditEntry, Job, JobLogEntry, Project, Session, Subject};
pub use resumable_uploads::{NewResumableUpload, ResumableUpload, UploadStore};
pub use sql::{Backend, SqlStore};
pub use tags::{Found, SearchQuery, TagStore, Tagged};

use crate::domain::{
    AssetId, AssetKind, Description, FileName, JobId, JobKind, JobState, Label, MediaType, Name,
    ProjectId, SessionId, Sha256, SubjectId, UserId, UserName,
};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{entity} {id} does not exist")]
    NotFound { entity: &'static str, id: String },
    #[error("{0}")]
    Conflict(String),
    /// An asset deleted while jobs still name it among their inputs: its record stays as a tombstone.
    #[error("{entity} {id} was deleted by {by} at {at}")]
    Deleted {
        entity: &'static str,
        id: String,
        by: String,
        at: String,
    },
    /// An edit or delete made against a version of a record that is no longer its latest (`If-Match`).
    #[error("{entity} {id} has changed since version {expected}: it is at version {current} now; read it again and redo the change")]
    Stale {
        entity: &'static str,
        id: String,
        expected: i64,
        current: i64,
    },
    /// A record others depend on right now (an asset a queued or running job reads).
    #[error("{0}")]
    InUse(String),
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("migration: {0}")]
    Migration(#[from] sqlx::migrate::MigrateError),
    #[error("stored row is corrupt: {0}")]
    Corrupt(String),
}

pub type StoreResult<T> = Result<T, StoreError>;

/// Keyset pagination: items come in id order (ids are time-ordered), `after` is the last id of the previous page.
#[derive(Debug, Clone)]
pub struct Page {
    pub limit: u32,
    pub after: Option<String>,
}

impl Page {
    pub const MAX_LIMIT: u32 = 500;
    pub fn first(limit: u32) -> Self {
        Self { limit, after: None }
    }

    /// Every row a paged listing gives, page after page: `page_of` lists one page, `id` is the key a row is
    /// paged after.
    pub async fn every<T, F, Fut>(mut page_of: F, id: impl Fn(&T) -> String) -> StoreResult<Vec<T>>
    where
        F: FnMut(Page) -> Fut,
        Fut: std::future::Future<Output = StoreResult<Vec<T>>>,
    {
        let mut all = Vec::new();
        let mut page = Page::first(Page::MAX_LIMIT);
        loop {
            let batch = page_of(page.clone()).await?;
            let done = batch.len() < page.limit as usize;
            page.after = batch.last().map(&id);
            all.extend(batch);
            if done {
                return Ok(all);
            }
        }
    }
}

pub struct NewProject {
    pub name: Name,
    pub description: Description,
    pub created_by: UserName,
    /// Who becomes the project's first owner, in the same transaction; `None` for a project no one owns yet
    /// (the demo's, made before any account).
    pub owner: Option<UserId>,
}

/// Which projects a listing may show: every one (an administrator, the CLI) or only these.
#[derive(Debug, Clone, PartialEq)]
pub enum Reach {
    All,
    Only(Vec<ProjectId>),
}

impl Reach {
    pub fn includes(&self, project: ProjectId) -> bool {
        match self {
            Self::All => true,
            Self::Only(ids) => ids.contains(&project),
        }
    }
}

/// A record whose project is asked for: access is decided per project.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InProject {
    Project(ProjectId),
    Subject(SubjectId),
    Session(SessionId),
    Asset(AssetId),
    Job(JobId),
}

/// Which entries of the audit log to list.
pub enum AuditFilter {
    Project(ProjectId),
    Entity(String),
    /// Everything, people's accounts included: the administrators' view.
    All,
}

#[derive(Default)]
pub struct ProjectPatch {
    pub name: Option<Name>,
    pub description: Option<Description>,
}

pub struct NewSubject {
    pub project_id: ProjectId,
    pub label: Label,
    pub description: Description,
    pub created_by: UserName,
}

#[derive(Default)]
pub struct SubjectPatch {
    pub label: Option<Label>,
    pub description: Option<Description>,
}

pub struct NewSession {
    pub subject_id: SubjectId,
    pub label: Label,
    pub acquired_on: Option<chrono::NaiveDate>,
    pub description: Description,
    pub created_by: UserName,
}

#[derive(Default)]
pub struct SessionPatch {
    pub label: Option<Label>,
    pub acquired_on: Option<Option<chrono::NaiveDate>>,
    pub description: Option<Description>,
}

#[derive(Debug, Clone)]
pub struct NewAsset {
    pub id: AssetId,
    pub session_id: SessionId,
    pub kind: AssetKind,
    pub file_name: FileName,
    pub media_type: MediaType,
    pub blob: StoredBlob,
    pub created_by: UserName,
    pub metadata: serde_json::Value,
    /// The file as uploaded, kept beside a de-identified asset where the lab's configuration says so.
    pub original: Option<OriginalFile>,
}

/// An upload's bytes before de-identification, and the name it came under.
#[derive(Debug, Clone)]
pub struct OriginalFile {
    pub blob: StoredBlob,
    pub file_name: String,
}

pub struct NewJob {
    pub session_id: SessionId,
    pub kind: JobKind,
    pub parameters: serde_json::Value,
    pub inputs: Vec<AssetId>,
    pub created_by: UserName,
    pub max_attempts: u32,
}

#[derive(Debug, Clone)]
pub struct JobFilter {
    pub session_id: Option<SessionId>,
    pub state: Option<JobState>,
    /// Only jobs of sessions in these projects.
    pub reach: Reach,
}

/// A job a worker holds: the fence (`id`, `attempt`, `owner`) guards every write it makes.
#[derive(Debug, Clone)]
pub struct Lease {
    pub job_id: JobId,
    pub attempt: i64,
    pub owner: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heartbeat {
    Held { cancel_requested: bool },
    Lost,
}

/// How a worker ends an attempt; each is refused if the lease is no longer this worker's.
pub enum Finish {
    Succeeded {
        result: serde_json::Value,
        outputs: Vec<NewAsset>,
        /// The poses a registration found, stored with the success.
        poses: Vec<RegisteredPose>,
    },
    Failed {
        error: String,
    },
    Cancelled,
    /// Put back in the queue (the worker is shutting down); the next claim starts a new attempt.
    Released,
}

#[async_trait]
pub trait MetadataStore: Send + Sync {
    async fn ping(&self) -> StoreResult<()>;

    async fn create_project(&self, new: NewProject) -> StoreResult<Project>;
    async fn list_projects(&self, reach: &Reach, page: &Page) -> StoreResult<Vec<Project>>;
    /// The project a record belongs to, or belonged to before it was deleted (its audit log says); `None`
    /// when carina never held it.
    async fn project_of(&self, record: InProject) -> StoreResult<Option<ProjectId>>;
    async fn get_project(&self, id: ProjectId) -> StoreResult<Project>;
    /// `expected`, when given, is the version the change was made against (`If-Match`): another is
    /// [`StoreError::Stale`]. The check and the change are one statement, so two writers cannot both pass it.
    async fn update_project(
        &self,
        id: ProjectId,
        patch: ProjectPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Project>;
    /// Without `cascade`, refuses a project that still has subjects.
    async fn delete_project(
        &self,
        id: ProjectId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()>;

    async fn create_subject(&self, new: NewSubject) -> StoreResult<Subject>;
    async fn list_subjects(&self, project: ProjectId, page: &Page) -> StoreResult<Vec<Subject>>;
    async fn get_subject(&self, id: SubjectId) -> StoreResult<Subject>;
    async fn update_subject(
        &self,
        id: SubjectId,
        patch: SubjectPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Subject>;
    async fn delete_subject(
        &self,
        id: SubjectId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()>;

    async fn create_session(&self, new: NewSession) -> StoreResult<Session>;
    async fn list_sessions(&self, subject: SubjectId, page: &Page) -> StoreResult<Vec<Session>>;
    async fn get_session(&self, id: SessionId) -> StoreResult<Session>;
    async fn update_session(
        &self,
        id: SessionId,
        patch: SessionPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Session>;
    async fn delete_session(
        &self,
        id: SessionId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()>;

    async fn insert_asset(&self, new: NewAsset) -> StoreResult<Asset>;
    async fn list_assets(
        &self,
        session: SessionId,
        kind: Option<AssetKind>,
        page: &Page,
    ) -> StoreResult<Vec<Asset>>;
    async fn get_asset(&self, id: AssetId) -> StoreResult<Asset>;
    async fn update_asset_metadata(
        &self,
        id: AssetId,
        metadata: serde_json::Value,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Asset>;
    /// Deletes an asset no job has used; keeps one a finished job used as a tombstone (listings and reads then
    /// say it is gone); refuses while a queued or running job is to read it.
    async fn delete_asset(
        &self,
        id: AssetId,
        by: &UserName,
        expected: Option<i64>,
    ) -> StoreResult<()>;
    /// The audit log, newest change first: a project's (everything in it), or one record's (`entity_id`).
    async fn audit_log(&self, filter: &AuditFilter, page: &Page) -> StoreResult<Vec<AuditEntry>>;
    /// Whether any asset still points at this blob (as its content or its kept original), or a data set version
    /// holds it; unreferenced blobs are collected.
    async fn blob_is_referenced(&self, sha256: &Sha256) -> StoreResult<bool>;
    /// Bytes of live assets the project holds, and that `user` has uploaded (everywhere): what quotas count.
    async fn storage_used(&self, project: ProjectId, user: &UserName) -> StoreResult<(u64, u64)>;
    /// The project's de-identification key (64 hex digits): the one stored, or else `fresh`, stored now. Two
    /// servers asking at once get the same key.
    async fn project_key(&self, project: ProjectId, fresh: &str) -> StoreResult<String>;
    /// The original kept for a de-identified asset, if any.
    async fn asset_original(&self, asset: AssetId) -> StoreResult<Option<OriginalFile>>;
}

#[async_trait]
pub trait JobQueue: Send + Sync {
    async fn submit(&self, new: NewJob) -> StoreResult<Job>;
    async fn get_job(&self, id: JobId) -> StoreResult<Job>;
    async fn list_jobs(&self, filter: &JobFilter, page: &Page) -> StoreResult<Vec<Job>>;
    /// Jobs changed after `since` (ms), oldest change first: what progress streams send.
    async fn jobs_changed_since(&self, since: i64, limit: u32) -> StoreResult<Vec<Job>>;
    /// A queued job is cancelled at once; a running one is asked to stop at its next checkpoint.
    async fn request_cancel(&self, id: JobId, by: &UserName) -> StoreResult<Job>;

    /// Takes the oldest runnable job: queued, or running under a lease that expired (its worker died),
    /// which starts a new attempt. Jobs whose lease expired on their last allowed attempt are failed first.
    async fn claim(&self, owner: &str, lease_ms: i64) -> StoreResult<Option<(Lease, Job)>>;
    /// The leases of running jobs.
    async fn running_leases(&self) -> StoreResult<Vec<Lease>>;
    /// Ends a lease now, as if its time had run out: its holder is known to be gone.
    async fn expire_lease(&self, lease: &Lease) -> StoreResult<bool>;
    /// Renews the lease and persists progress; tells the worker if cancellation was asked or the lease lost.
    async fn heartbeat(
        &self,
        lease: &Lease,
        lease_ms: i64,
        progress: f64,
        stage: &str,
        live_port: Option<u16>,
    ) -> StoreResult<Heartbeat>;
    /// Ends the attempt. Returns false, and changes nothing, if the lease is no longer this worker's.
    async fn finish(&self, lease: &Lease, finish: Finish) -> StoreResult<bool>;

    async fn append_log(
        &self,
        job: JobId,
        attempt: i64,
        level: &str,
        message: &str,
    ) -> StoreResult<()>;
    async fn read_log(&self, job: JobId, after: i64, limit: u32) -> StoreResult<Vec<JobLogEntry>>;
    async fn job_inputs(&self, job: JobId) -> StoreResult<Vec<Asset>>;
    /// Number of jobs in each state, for metrics.
    async fn count_by_state(&self) -> StoreResult<Vec<(JobState, i64)>>;
    /// The poses a registration job stored for frames `frames` (in frame, field, mode order), of one mode or all.
    async fn job_poses(
        &self,
        job: JobId,
        frames: std::ops::Range<i64>,
        mode: Option<&str>,
        limit: u32,
    ) -> StoreResult<Vec<RegisteredPose>>;
}
