//! Jobs: the registry of kinds the server can run, the context a running job sees, and the pool of worker
//! OS threads that claim jobs from the queue. CPU-bound work runs on those threads, never on the async runtime.

mod build_airway_model;
mod context;
mod register_video;
mod runner;
mod track_video;
mod verify_assets;
mod worker_identity;

use std::collections::BTreeMap;
use std::sync::Arc;

pub use context::{BlobReader, JobContext, JobError};

/// The kinds this build can run, by name, for whoever submits them (the demo, the tests, scripts).
pub mod kinds {
    pub const VERIFY_ASSETS: &str = "verify-assets";
    pub const BUILD_AIRWAY_MODEL: &str = "build-airway-model";
    pub const REGISTER_VIDEO: &str = "register-video";
    pub const TRACK_VIDEO: &str = "track-video";
    pub const RE_TRACK: &str = "re-track";
}
pub use runner::{reclaim_outlived_leases, JobServices, WorkerPool, WorkerSettings};
pub use worker_identity::WorkerIdentity;

use crate::domain::{AssetKind, Invalid};
use crate::store::Asset;
use carina_core::model_files::OutputRole;

/// One kind of job. `run` is called on a worker thread and may block; it must call
/// [`JobContext::checkpoint`] often enough (well under a second apart) that cancellation is prompt.
pub trait JobHandler: Send + Sync {
    fn kind(&self) -> &'static str;
    /// One sentence for the API's list of kinds.
    fn description(&self) -> &'static str;
    /// Checks parameters and inputs when the job is submitted, so a bad request never reaches a worker.
    fn validate(&self, parameters: &serde_json::Value, inputs: &[Asset]) -> Result<(), Invalid>;
    /// Does the work; the value returned becomes the job's `result`.
    fn run(&self, ctx: &mut JobContext) -> Result<serde_json::Value, JobError>;
}

#[derive(Clone, Default)]
pub struct JobRegistry {
    handlers: BTreeMap<&'static str, Arc<dyn JobHandler>>,
}

impl JobRegistry {
    /// Every kind this build of carina can run.
    pub fn builtin() -> Self {
        let mut registry = Self::default();
        registry.register(Arc::new(verify_assets::VerifyAssets));
        registry.register(Arc::new(build_airway_model::BuildAirwayModel));
        registry.register(Arc::new(register_video::RegisterVideo));
        registry.register(Arc::new(track_video::TrackVideo));
        registry.register(Arc::new(track_video::ReTrack));
        registry
    }

    pub fn register(&mut self, handler: Arc<dyn JobHandler>) {
        self.handlers.insert(handler.kind(), handler);
    }

    pub fn get(&self, kind: &str) -> Option<Arc<dyn JobHandler>> {
        self.handlers.get(kind).cloned()
    }

    pub fn kinds(&self) -> impl Iterator<Item = &Arc<dyn JobHandler>> {
        self.handlers.values()
    }
}

/// Where each file a core stage writes is filed among a session's assets.
pub(crate) fn asset_kind(role: OutputRole) -> AssetKind {
    match role {
        OutputRole::Mask => AssetKind::CtVolume,
        OutputRole::Skeleton => AssetKind::Other,
        OutputRole::Mesh => AssetKind::Mesh,
        OutputRole::Report => AssetKind::Report,
        OutputRole::ShapeModel => AssetKind::ShapeModel,
        OutputRole::Poses => AssetKind::Annotation,
        OutputRole::Dynamics => AssetKind::Other,
    }
}
