use std::sync::Arc;

use metrics_exporter_prometheus::PrometheusHandle;
use tokio::sync::Notify;

use crate::config::Config;
use crate::jobs::JobRegistry;
use crate::store::{
    AccountStore, BlobStore, DatasetStore, FrameLabelStore, JobQueue, MembershipStore,
    MetadataStore, TagStore, UploadStore,
};

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    pub meta: Arc<dyn MetadataStore>,
    pub queue: Arc<dyn JobQueue>,
    pub accounts: Arc<dyn AccountStore>,
    pub memberships: Arc<dyn MembershipStore>,
    pub labels: Arc<dyn FrameLabelStore>,
    pub datasets: Arc<dyn DatasetStore>,
    pub uploads: Arc<dyn UploadStore>,
    pub tags: Arc<dyn TagStore>,
    pub blobs: BlobStore,
    pub registry: Arc<JobRegistry>,
    pub config: Arc<Config>,
    /// Wakes this process's idle workers when a job is submitted.
    pub wake: Arc<Notify>,
    pub metrics: PrometheusHandle,
    /// Stored assets decoded once and kept within the memory budget (slices, frames, samples, jobs).
    pub decoded: Arc<crate::services::decoded_assets::DecodedAssets>,
    /// Video frames decoded a run at a time and kept within their own budget (the frame endpoint).
    pub frames: crate::services::video_frames::VideoFrames,
    /// Registration jobs' models kept ready to render the virtual view.
    pub views: Arc<crate::services::virtual_views::VirtualViews>,
    /// The render endpoint's rate limit per person.
    pub render_rate: Arc<crate::services::render_rate::RenderRate>,
    /// Cancelled when the server begins to shut down, so that endless event streams end and let it stop.
    pub shutdown: tokio_util::sync::CancellationToken,
}
