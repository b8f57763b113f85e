//! Putting the parts together: store, blob store, workers and the HTTP server, as `carina serve` runs them
//! and as the tests start them.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use tokio::net::TcpListener;
use tokio::sync::Notify;

use crate::api::{self, AppState};
use crate::config::{redact_url, Config};
use crate::jobs::{
    reclaim_outlived_leases, JobRegistry, JobServices, WorkerIdentity, WorkerPool, WorkerSettings,
};
use crate::store::{BlobLocation, BlobStore, MetadataStore, SqlStore};

/// Which parts a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// HTTP API and workers (`carina serve`).
    Server,
    /// Workers only, sharing the database and blob store with a server (`carina worker`).
    Worker,
}

pub struct Application {
    state: AppState,
    store: Arc<SqlStore>,
    listener: Option<TcpListener>,
    workers: Option<WorkerPool>,
}

/// Opens the database (applying migrations) and the blob store, and clears what a crash left half-written.
pub async fn open_stores(config: &Config) -> anyhow::Result<(Arc<SqlStore>, BlobStore)> {
    let url = config.database_url();
    if url.starts_with("sqlite:") {
        tokio::fs::create_dir_all(&config.data_dir)
            .await
            .with_context(|| {
                format!(
                    "cannot create the data directory {}",
                    config.data_dir.display()
                )
            })?;
    }
    let connections = (config.worker_threads() as u32 + 8).max(10);
    let store = SqlStore::connect(&url, connections)
        .await
        .with_context(|| format!("cannot open the database {}", redact_url(&url)))?;
    let location = config.blob_location();
    let shown = match &location {
        BlobLocation::Local { root, .. } => root.display().to_string(),
        BlobLocation::S3(s3) => s3.url.clone(),
    };
    let blobs = BlobStore::open(&location, config.data_dir.join("scratch"))
        .await
        .with_context(|| format!("cannot open the blob store {shown}"))?;
    tracing::info!(database = %redact_url(&url), backend = store.backend().name(), blobs = %shown, "store open");
    Ok((Arc::new(store), blobs))
}

impl Application {
    pub async fn build(config: Config, role: Role) -> anyhow::Result<Self> {
        let (store, blobs) = open_stores(&config).await?;
        if role == Role::Server {
            // Only the API accepts uploads, so it sweeps what crashed uploads left before taking new ones: all of it
            // on a store of its own, and on a bucket other servers share only what is older than any upload in
            // flight could be.
            let swept = blobs
                .sweep_staging(staging_grace(&config, &blobs, true))
                .await
                .context("cannot clear unfinished uploads")?;
            if swept > 0 {
                tracing::info!(swept, "removed unfinished uploads left by an earlier crash");
            }
        }
        let registry = Arc::new(JobRegistry::builtin());
        let wake = Arc::new(Notify::new());
        let decoded = Arc::new(crate::services::decoded_assets::DecodedAssets::new(
            blobs.clone(),
            config.decode_cache_mib,
        ));
        let state = AppState {
            meta: store.clone(),
            queue: store.clone(),
            accounts: store.clone(),
            memberships: store.clone(),
            labels: store.clone(),
            datasets: store.clone(),
            uploads: store.clone(),
            tags: store.clone(),
            blobs: blobs.clone(),
            registry: registry.clone(),
            config: Arc::new(config.clone()),
            wake: wake.clone(),
            metrics: crate::telemetry::metrics_handle(),
            shutdown: tokio_util::sync::CancellationToken::new(),
            decoded: decoded.clone(),
            frames: crate::services::video_frames::VideoFrames::new(config.frame_cache_mib),
            views: Default::default(),
            render_rate: Arc::new(crate::services::render_rate::RenderRate::new(
                config.render_requests_per_second,
            )),
        };
        if role == Role::Server {
            // Resumable uploads whose last byte arrived as the server stopped become their assets now; those
            // that have not moved for a week go.
            let recovered = crate::api::resumable_uploads_of(&state)
                .recover(
                    chrono::Utc::now().timestamp_millis(),
                    crate::api::resumable_upload_expiry_ms(),
                )
                .await
                .context("cannot recover resumable uploads")?;
            if recovered > 0 {
                tracing::info!(
                    recovered,
                    "stored resumable uploads completed before a restart"
                );
            }
        }
        let listener = match role {
            Role::Server => Some(
                TcpListener::bind(config.bind)
                    .await
                    .with_context(|| format!("cannot listen on {}", config.bind))?,
            ),
            Role::Worker => None,
        };
        // carina's own port (the one it listens on, where the configuration leaves it to the system), which
        // the live streams let pages of read them.
        let served_port = listener
            .as_ref()
            .and_then(|l| l.local_addr().ok())
            .map_or(config.bind.port(), |a| a.port());
        let threads = match role {
            Role::Server if !config.serve_jobs => 0,
            _ => config.worker_threads(),
        };
        let identity = WorkerIdentity::of_this_process();
        if threads > 0 {
            reclaim_outlived_leases(store.as_ref(), &identity).await;
        }
        let workers = (threads > 0)
            .then(|| {
                WorkerPool::start(
                    tokio::runtime::Handle::current(),
                    JobServices {
                        queue: store.clone(),
                        blobs,
                        decoded,
                        registry,
                        live: crate::rerun_output::LiveStreams::of_config(&config, served_port),
                    },
                    WorkerSettings {
                        threads,
                        cores_per_worker: config.cores_per_worker(),
                        lease: config.lease(),
                        heartbeat: config.heartbeat(),
                        poll: config.poll(),
                    },
                    &identity,
                    wake,
                )
            })
            .transpose()
            .context("cannot start the worker threads")?;
        Ok(Self {
            state,
            store,
            listener,
            workers,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.listener.as_ref().and_then(|l| l.local_addr().ok())
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until `shutdown` resolves, then stops the workers (their jobs go back to the queue) and closes
    /// the database.
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let Self {
            state,
            store,
            listener,
            workers,
        } = self;
        let streams = state.shutdown.clone();
        // The API's server collects the blobs deleted assets left, on a schedule of its own.
        if listener.is_some() && state.config.gc_interval_hours > 0.0 {
            tokio::spawn(scheduled_gc(
                state.clone(),
                std::time::Duration::from_secs_f64(state.config.gc_interval_hours * 3600.0),
            ));
        }
        let shutdown = async move {
            shutdown.await;
            streams.cancel();
        };
        match listener {
            Some(listener) => {
                let limits = api::connections::ConnectionLimits::of(&state.config);
                api::connections::serve(listener, api::router(state), limits, shutdown).await;
            }
            None => shutdown.await,
        }
        if let Some(workers) = workers {
            tracing::info!("stopping workers");
            tokio::task::spawn_blocking(move || workers.join()).await?;
        }
        store.close().await;
        Ok(())
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
    tracing::info!("shutting down");
}

/// How old a staged upload must be before a sweep removes it. A server alone on its local store sweeps all of it
/// at start, before it accepts uploads; on a bucket other servers share, and on the schedule (uploads in flight
/// in this very server), only what is older than any upload's validation could be.
fn staging_grace(config: &Config, blobs: &BlobStore, at_start: bool) -> std::time::Duration {
    if at_start && blobs.is_local() {
        std::time::Duration::ZERO
    } else {
        std::time::Duration::from_secs_f64(config.gc_grace_hours * 3600.0)
            .max(std::time::Duration::from_secs(600))
    }
}

/// Every `interval` until the server stops, the first time soon after start (so that a server restarted more
/// often than `interval` still collects): [`collect_garbage`], staged uploads that crashed, and resumable uploads
/// left unfinished past their expiry.
async fn scheduled_gc(state: AppState, interval: std::time::Duration) {
    let grace = std::time::Duration::from_secs_f64(state.config.gc_grace_hours * 3600.0);
    let mut wait = interval.min(std::time::Duration::from_secs(600));
    loop {
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = tokio::time::sleep(wait) => {}
        }
        match collect_garbage(state.meta.as_ref(), &state.blobs, grace).await {
            Ok(removed) => {
                metrics::counter!("carina_gc_blobs_removed_total").increment(removed as u64);
                if removed > 0 {
                    tracing::info!(removed, "deleted blobs no asset refers to");
                }
            }
            Err(e) => tracing::warn!("could not collect unreferenced blobs: {e:#}"),
        }
        match state
            .blobs
            .sweep_staging(staging_grace(&state.config, &state.blobs, false))
            .await
        {
            Ok(0) => {}
            Ok(swept) => tracing::info!(swept, "removed staged uploads that never finished"),
            Err(e) => tracing::warn!("could not sweep staged uploads: {e}"),
        }
        match crate::api::resumable_uploads_of(&state)
            .expire(
                chrono::Utc::now().timestamp_millis(),
                crate::api::resumable_upload_expiry_ms(),
            )
            .await
        {
            Ok(0) => {}
            Ok(expired) => tracing::info!(expired, "removed resumable uploads left unfinished"),
            Err(e) => tracing::warn!("could not remove abandoned resumable uploads: {e}"),
        }
        wait = interval;
    }
}

/// Deletes blobs that no asset refers to and that are older than `grace`; the grace period covers an upload
/// whose blob is stored but whose asset row is not yet committed.
pub async fn collect_garbage(
    meta: &dyn MetadataStore,
    blobs: &BlobStore,
    grace: std::time::Duration,
) -> anyhow::Result<usize> {
    let cutoff =
        chrono::Utc::now() - chrono::Duration::from_std(grace).unwrap_or(chrono::Duration::zero());
    let mut removed = 0;
    for (sha256, modified) in blobs.list_blobs().await? {
        if modified < cutoff && !meta.blob_is_referenced(&sha256).await? {
            blobs.delete(&sha256).await?;
            removed += 1;
        }
    }
    Ok(removed)
}
