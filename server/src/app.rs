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
use crate::store::{BlobStore, MetadataStore, SqlStore};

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
    let blob_dir = config.blob_dir();
    let blobs = BlobStore::open_local(blob_dir.clone(), config.fsync)
        .await
        .with_context(|| format!("cannot open the blob store {}", blob_dir.display()))?;
    tracing::info!(database = %redact_url(&url), backend = store.backend().name(), blobs = %blob_dir.display(), "store open");
    Ok((Arc::new(store), blobs))
}

impl Application {
    pub async fn build(config: Config, role: Role) -> anyhow::Result<Self> {
        let (store, blobs) = open_stores(&config).await?;
        if role == Role::Server {
            // Only the API accepts uploads, so it sweeps what crashed uploads left before taking new ones.
            let swept = blobs
                .sweep_staging()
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
            let recovered = crate::services::resumable_uploads::Uploads {
                meta: state.meta.as_ref(),
                uploads: state.uploads.as_ref(),
                blobs: &state.blobs,
                policy: crate::services::ingest::IngestPolicy::of_config(&config),
                data_dir: &config.data_dir,
            }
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
        let threads = config.worker_threads();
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
                state.meta.clone(),
                state.blobs.clone(),
                std::time::Duration::from_secs_f64(state.config.gc_interval_hours * 3600.0),
                std::time::Duration::from_secs_f64(state.config.gc_grace_hours * 3600.0),
                state.shutdown.clone(),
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

/// [`collect_garbage`] every `interval` until `stop`, the first time soon after start, so that a server restarted
/// more often than `interval` still collects.
async fn scheduled_gc(
    meta: Arc<dyn MetadataStore>,
    blobs: BlobStore,
    interval: std::time::Duration,
    grace: std::time::Duration,
    stop: tokio_util::sync::CancellationToken,
) {
    let mut wait = interval.min(std::time::Duration::from_secs(600));
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            _ = tokio::time::sleep(wait) => {}
        }
        match collect_garbage(meta.as_ref(), &blobs, grace).await {
            Ok(removed) => {
                metrics::counter!("carina_gc_blobs_removed_total").increment(removed as u64);
                if removed > 0 {
                    tracing::info!(removed, "deleted blobs no asset refers to");
                }
            }
            Err(e) => tracing::warn!("could not collect unreferenced blobs: {e:#}"),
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
