use super::worker_identity::WorkerIdentity;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::runtime::Handle;
use tokio::sync::Notify;

use super::context::Signals;
use super::{JobContext, JobError, JobRegistry};
use crate::services::decoded_assets::DecodedAssets;
use crate::store::{BlobStore, Finish, Heartbeat, Job, JobQueue, Lease};

#[derive(Debug, Clone)]
pub struct WorkerSettings {
    pub threads: usize,
    /// Threads of each worker's own pool, on which a job's parallel parts run.
    pub cores_per_worker: usize,
    pub lease: Duration,
    pub heartbeat: Duration,
    pub poll: Duration,
}

/// Worker OS threads that claim jobs, run them, and end each attempt through the fenced `finish`.
pub struct WorkerPool {
    threads: Vec<JoinHandle<()>>,
    shutdown: Arc<AtomicBool>,
    wake: Arc<Notify>,
}

/// What every worker of a pool reaches: the queue, the blobs, the decode service and the kinds it can run.
#[derive(Clone)]
pub struct JobServices {
    pub queue: Arc<dyn JobQueue>,
    pub blobs: BlobStore,
    pub decoded: Arc<DecodedAssets>,
    pub registry: Arc<JobRegistry>,
    /// The ports tracking jobs stream their recordings on; none when live streams are off.
    pub live: Option<Arc<crate::rerun_output::LiveStreams>>,
}

struct Worker {
    owner: String,
    runtime: Handle,
    services: JobServices,
    settings: WorkerSettings,
    shutdown: Arc<AtomicBool>,
    wake: Arc<Notify>,
}

impl WorkerPool {
    pub fn start(
        runtime: Handle,
        services: JobServices,
        settings: WorkerSettings,
        identity: &WorkerIdentity,
        wake: Arc<Notify>,
    ) -> std::io::Result<Self> {
        let shutdown = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::with_capacity(settings.threads);
        for index in 0..settings.threads {
            let worker = Worker {
                owner: identity.owner(index),
                runtime: runtime.clone(),
                services: services.clone(),
                settings: settings.clone(),
                shutdown: shutdown.clone(),
                wake: wake.clone(),
            };
            threads.push(
                std::thread::Builder::new()
                    .name(format!("carina-worker-{index}"))
                    .spawn(move || worker.run())?,
            );
        }
        tracing::info!(threads = settings.threads, "job workers started");
        Ok(Self {
            threads,
            shutdown,
            wake,
        })
    }

    /// Stops claiming; running jobs stop at their next checkpoint and go back to the queue.
    pub fn stop(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        self.wake.notify_waiters();
    }

    /// Stops and waits for every thread to end.
    pub fn join(mut self) {
        self.stop();
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.stop();
    }
}

impl Worker {
    fn run(self) {
        // A pool of its own, so that N workers run N × cores_per_worker threads, not N × every core.
        let pool = match rayon::ThreadPoolBuilder::new()
            .num_threads(self.settings.cores_per_worker.max(1))
            .thread_name({
                let owner = self.owner.clone();
                move |i| format!("{owner}-pool-{i}")
            })
            .build()
        {
            Ok(pool) => pool,
            Err(e) => {
                tracing::error!(worker = %self.owner, "cannot start the worker's thread pool: {e}");
                return;
            }
        };
        pool.install(|| self.claim_and_run());
    }

    fn claim_and_run(&self) {
        let lease_ms = self.settings.lease.as_millis() as i64;
        while !self.shutdown.load(Ordering::SeqCst) {
            let notified = self.wake.notified();
            match self
                .runtime
                .block_on(self.services.queue.claim(&self.owner, lease_ms))
            {
                Ok(Some((lease, job))) => self.run_attempt(lease, job),
                Ok(None) => {
                    let _ = self.runtime.block_on(async {
                        tokio::time::timeout(self.settings.poll, notified).await
                    });
                }
                Err(e) => {
                    tracing::warn!(worker = %self.owner, "could not claim a job: {e}");
                    std::thread::sleep(self.settings.poll);
                }
            }
        }
    }

    fn run_attempt(&self, lease: Lease, job: Job) {
        let signals = Arc::new(Signals::default());
        let heartbeat = self.runtime.spawn(heartbeat(
            self.services.queue.clone(),
            lease.clone(),
            signals.clone(),
            self.settings.clone(),
        ));
        let finish = self.execute(&lease, job, &signals);
        heartbeat.abort();
        let lost = signals.lease_lost.load(Ordering::SeqCst);
        let finish = match finish {
            Some(f) if !lost => f,
            _ => {
                tracing::warn!(job = %lease.job_id, attempt = lease.attempt, "lease lost: result discarded");
                return;
            }
        };
        let outcome = match &finish {
            Finish::Succeeded { .. } => "succeeded",
            Finish::Failed { .. } => "failed",
            Finish::Cancelled => "cancelled",
            Finish::Released => "released",
        };
        match self
            .runtime
            .block_on(self.services.queue.finish(&lease, finish))
        {
            Ok(true) => {
                metrics::counter!("carina_jobs_finished_total", "outcome" => outcome).increment(1);
                tracing::info!(job = %lease.job_id, attempt = lease.attempt, outcome, "job attempt ended");
            }
            Ok(false) => {
                tracing::warn!(job = %lease.job_id, attempt = lease.attempt, "a newer attempt owns the job: result discarded")
            }
            Err(e) => {
                tracing::error!(job = %lease.job_id, "could not record the end of the job: {e}")
            }
        }
    }

    /// Runs the handler; `None` means the attempt was interrupted with nothing to record.
    fn execute(&self, lease: &Lease, job: Job, signals: &Arc<Signals>) -> Option<Finish> {
        let Some(handler) = self.services.registry.get(job.kind.as_str()) else {
            return Some(Finish::Failed {
                error: format!("this server cannot run jobs of kind {:?}", job.kind),
            });
        };
        let inputs = match self
            .runtime
            .block_on(self.services.queue.job_inputs(lease.job_id))
        {
            Ok(inputs) => inputs,
            Err(e) => {
                return Some(Finish::Failed {
                    error: format!("could not read the job's inputs: {e}"),
                })
            }
        };
        let mut ctx = JobContext {
            runtime: self.runtime.clone(),
            queue: self.services.queue.clone(),
            blobs: self.services.blobs.clone(),
            decoded: self.services.decoded.clone(),
            live: self.services.live.clone(),
            lease: lease.clone(),
            signals: signals.clone(),
            shutdown: self.shutdown.clone(),
            outputs: Vec::new(),
            poses: Vec::new(),
            job,
            inputs,
        };
        ctx.log(
            "info",
            format!("attempt {} started on {}", lease.attempt, self.owner),
        );
        let ran = std::panic::catch_unwind(AssertUnwindSafe(|| handler.run(&mut ctx)));
        Some(match ran {
            Ok(Ok(result)) => {
                ctx.log("info", "finished");
                Finish::Succeeded {
                    result,
                    outputs: std::mem::take(&mut ctx.outputs),
                    poses: std::mem::take(&mut ctx.poses),
                }
            }
            Ok(Err(JobError::Cancelled)) => {
                ctx.log("info", "cancelled on request");
                Finish::Cancelled
            }
            Ok(Err(JobError::Interrupted)) => {
                if signals.lease_lost.load(Ordering::SeqCst) {
                    return None;
                }
                ctx.log(
                    "warn",
                    "interrupted by shutdown; the job goes back to the queue, and this attempt is not counted",
                );
                Finish::Released
            }
            Ok(Err(JobError::Failed(error))) => {
                let error = format!("{error:#}");
                ctx.log("error", &error);
                Finish::Failed { error }
            }
            Err(panic) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                let error = format!("internal error in the {} job: {what}", handler.kind());
                ctx.log("error", &error);
                Finish::Failed { error }
            }
        })
    }
}

/// Ends at once the leases that processes of this machine which are no longer running still hold, so that
/// after a crash their jobs run again now rather than once the lease runs out.
pub async fn reclaim_outlived_leases(queue: &dyn JobQueue, identity: &WorkerIdentity) {
    let leases = match queue.running_leases().await {
        Ok(leases) => leases,
        Err(e) => {
            tracing::warn!("cannot look for jobs left running by a crashed process: {e}");
            return;
        }
    };
    for lease in leases.iter().filter(|l| identity.outlived(&l.owner)) {
        match queue.expire_lease(lease).await {
            Ok(true) => {
                tracing::warn!(job = %lease.job_id, attempt = lease.attempt, owner = %lease.owner,
                    "the process that ran this job is gone; taking the job back");
                let _ = queue
                    .append_log(
                        lease.job_id,
                        lease.attempt,
                        "warn",
                        &format!(
                            "the process running attempt {} ({}) is gone from this machine; its lease is ended",
                            lease.attempt, lease.owner
                        ),
                    )
                    .await;
            }
            Ok(false) => {}
            Err(e) => tracing::warn!(job = %lease.job_id, "cannot end a dead process's lease: {e}"),
        }
    }
}

/// Renews the lease and persists progress until aborted; marks the lease lost if another worker took the job
/// or the store stayed unreachable for longer than the lease.
async fn heartbeat(
    queue: Arc<dyn JobQueue>,
    lease: Lease,
    signals: Arc<Signals>,
    settings: WorkerSettings,
) {
    let lease_ms = settings.lease.as_millis() as i64;
    let mut last_renewal = tokio::time::Instant::now();
    let mut ticker = tokio::time::interval(settings.heartbeat);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    loop {
        ticker.tick().await;
        match queue
            .heartbeat(
                &lease,
                lease_ms,
                signals.progress(),
                &signals.stage(),
                signals.live_port(),
            )
            .await
        {
            Ok(Heartbeat::Held { cancel_requested }) => {
                last_renewal = tokio::time::Instant::now();
                signals
                    .cancel_requested
                    .store(cancel_requested, Ordering::SeqCst);
            }
            Ok(Heartbeat::Lost) => {
                signals.lease_lost.store(true, Ordering::SeqCst);
                return;
            }
            Err(e) => {
                tracing::warn!(job = %lease.job_id, "heartbeat failed: {e}");
                if last_renewal.elapsed() >= settings.lease {
                    signals.lease_lost.store(true, Ordering::SeqCst);
                    return;
                }
            }
        }
    }
}
