use std::io::Read;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use futures::stream::BoxStream;
use futures::StreamExt;
use tokio::runtime::Handle;

use crate::domain::{AssetId, AssetKind, FileName, MediaType, Sha256, UserName};
use crate::store::{Asset, BlobError, BlobStore, Job, JobQueue, Lease, NewAsset};

/// How a job stops short of success.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("cancelled")]
    Cancelled,
    /// The worker lost its lease or is shutting down; the job will run again under a new attempt.
    #[error("interrupted")]
    Interrupted,
    /// The job cannot succeed; the error keeps its chain of causes (the job's record shows them joined).
    #[error("{0:#}")]
    Failed(anyhow::Error),
}

impl JobError {
    pub fn failed(e: impl Into<anyhow::Error>) -> Self {
        Self::Failed(e.into())
    }

    pub fn message(message: impl std::fmt::Display) -> Self {
        Self::Failed(anyhow::anyhow!("{message}"))
    }
}

impl From<BlobError> for JobError {
    fn from(e: BlobError) -> Self {
        Self::failed(e)
    }
}

/// State shared between a running job, its heartbeat and the pool.
#[derive(Debug, Default)]
pub(crate) struct Signals {
    progress_bits: AtomicU64,
    pub(crate) stage: Mutex<String>,
    /// The port the job's recording is streamed on, 0 for none.
    live_port: std::sync::atomic::AtomicU16,
    pub(crate) cancel_requested: AtomicBool,
    pub(crate) lease_lost: AtomicBool,
}

impl Signals {
    pub(crate) fn progress(&self) -> f64 {
        f64::from_bits(self.progress_bits.load(Ordering::Relaxed))
    }
    pub(crate) fn stage(&self) -> String {
        self.stage.lock().map(|s| s.clone()).unwrap_or_default()
    }
    pub(crate) fn live_port(&self) -> Option<u16> {
        Some(self.live_port.load(Ordering::Relaxed)).filter(|&p| p != 0)
    }
}

/// What a job sees while it runs: its record and inputs, progress reporting, its log, cancellation, and
/// reading and writing blobs. Blocking: it is used from a worker thread.
pub struct JobContext {
    pub(crate) runtime: Handle,
    pub(crate) queue: Arc<dyn JobQueue>,
    pub(crate) blobs: BlobStore,
    pub(crate) decoded: Arc<crate::services::decoded_assets::DecodedAssets>,
    pub(crate) live: Option<Arc<crate::rerun_output::LiveStreams>>,
    pub(crate) lease: Lease,
    pub(crate) signals: Arc<Signals>,
    pub(crate) shutdown: Arc<AtomicBool>,
    pub(crate) outputs: Vec<NewAsset>,
    pub(crate) poses: Vec<crate::store::RegisteredPose>,
    pub job: Job,
    pub inputs: Vec<Asset>,
}

impl JobContext {
    pub fn attempt(&self) -> i64 {
        self.lease.attempt
    }

    /// Fraction done, 0 to 1; persisted by the heartbeat.
    pub fn set_progress(&self, fraction: f64) {
        let clamped = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.signals
            .progress_bits
            .store(clamped.to_bits(), Ordering::Relaxed);
    }

    /// A live stream for the job's recording on a free port of the configured range, if live streams are on
    /// and a port is free.
    pub fn open_live_stream(&self) -> Option<crate::rerun_output::LivePort> {
        self.live.as_ref()?.open()
    }

    /// Says (through the heartbeat) that the job's recording is streamed live on `port`, or no longer.
    pub fn set_live_port(&self, port: Option<u16>) {
        self.signals
            .live_port
            .store(port.unwrap_or(0), Ordering::Relaxed);
    }

    pub fn set_stage(&self, stage: impl Into<String>) {
        if let Ok(mut s) = self.signals.stage.lock() {
            *s = stage.into();
        }
    }

    /// Appends a line to the job's log, stored at once so that it survives a crash of the worker.
    pub fn log(&self, level: &str, message: impl AsRef<str>) {
        let message = message.as_ref();
        tracing::info!(job = %self.lease.job_id, attempt = self.lease.attempt, level, "{message}");
        let written = self.runtime.block_on(self.queue.append_log(
            self.lease.job_id,
            self.lease.attempt,
            level,
            message,
        ));
        if let Err(e) = written {
            tracing::warn!(job = %self.lease.job_id, "could not store a log line: {e}");
        }
    }

    /// Returns an error once the job should stop: cancellation asked, lease lost, or the worker shutting down.
    pub fn checkpoint(&self) -> Result<(), JobError> {
        if self.signals.lease_lost.load(Ordering::Relaxed) || self.shutdown.load(Ordering::Relaxed)
        {
            return Err(JobError::Interrupted);
        }
        if self.signals.cancel_requested.load(Ordering::Relaxed) {
            return Err(JobError::Cancelled);
        }
        Ok(())
    }

    /// Sleeps for `duration` in short steps, stopping early if the job must stop.
    pub fn pause(&self, duration: std::time::Duration) -> Result<(), JobError> {
        let deadline = std::time::Instant::now() + duration;
        loop {
            self.checkpoint()?;
            let now = std::time::Instant::now();
            if now >= deadline {
                return Ok(());
            }
            std::thread::sleep((deadline - now).min(std::time::Duration::from_millis(50)));
        }
    }

    /// The CT volume an input holds, through the decode service (decoded once per content).
    pub fn volume(
        &self,
        asset: &Asset,
    ) -> Result<Arc<carina_core::CtVolume>, crate::services::decoded_assets::DecodeError> {
        self.runtime.block_on(self.decoded.volume(asset))
    }

    /// Reads an asset's content as a blocking reader.
    pub fn open_blob(&self, sha256: &Sha256) -> Result<BlobReader, JobError> {
        let stream = self
            .runtime
            .block_on(self.blobs.read(sha256, None))?
            .boxed();
        Ok(BlobReader {
            runtime: self.runtime.clone(),
            stream,
            current: Bytes::new(),
        })
    }

    /// Stores one of the files a core stage wrote as an output asset, of the kind its role gives.
    pub fn add_output_file(
        &mut self,
        file: carina_core::model_files::output_files::OutputFile,
        metadata: serde_json::Value,
    ) -> Result<(), JobError> {
        self.add_output(
            super::asset_kind(file.role),
            &file.name,
            file.media_type,
            Bytes::from(file.bytes),
            metadata,
        )
    }

    /// Stores a result file. It becomes an asset of the job's session only if the job succeeds, in the
    /// same transaction that records the success.
    pub fn add_output(
        &mut self,
        kind: AssetKind,
        file_name: &str,
        media_type: &str,
        content: Bytes,
        metadata: serde_json::Value,
    ) -> Result<(), JobError> {
        let bad = |e: crate::domain::Invalid| {
            JobError::Failed(anyhow::Error::new(e).context(format!("output {file_name}")))
        };
        let file_name = FileName::parse(file_name).map_err(bad)?;
        let media_type = MediaType::parse(media_type).map_err(bad)?;
        let session_id = self.job.session_id;
        let blob = self.runtime.block_on(self.blobs.put_bytes(content))?;
        self.outputs.push(NewAsset {
            id: AssetId::generate(),
            session_id,
            kind,
            file_name,
            media_type,
            blob,
            created_by: UserName::parse(&format!("job:{}", self.job.kind)).map_err(bad)?,
            metadata,
            original: None,
        });
        Ok(())
    }
}

impl JobContext {
    /// Stores a registration's poses with the job's success (in the same transaction as its outputs).
    pub fn add_poses(&mut self, poses: Vec<crate::store::RegisteredPose>) {
        self.poses.extend(poses);
    }

    /// A video input's file on this machine and its frame table, through the decode service.
    pub fn frame_table(
        &self,
        asset: &Asset,
    ) -> Result<
        (
            std::path::PathBuf,
            Arc<crate::services::decoded_assets::FrameTimes>,
        ),
        crate::services::decoded_assets::DecodeError,
    > {
        self.runtime.block_on(self.decoded.frame_table(asset))
    }

    pub fn tracking_log(
        &self,
        asset: &Asset,
    ) -> Result<Arc<carina_core::em::TrackingLog>, crate::services::decoded_assets::DecodeError>
    {
        self.runtime.block_on(self.decoded.tracking_log(asset))
    }

    pub fn calibration(
        &self,
        asset: &Asset,
    ) -> Result<
        Arc<carina_core::camera::CameraCalibration>,
        crate::services::decoded_assets::DecodeError,
    > {
        self.runtime.block_on(self.decoded.calibration(asset))
    }

    /// An input's bytes, whole.
    pub fn read_all(&self, asset: &Asset) -> Result<Vec<u8>, JobError> {
        let mut bytes = Vec::new();
        self.open_blob(&asset.sha256)?
            .read_to_end(&mut bytes)
            .map_err(|e| JobError::failed(anyhow::anyhow!("{}: {e}", asset.file_name)))?;
        Ok(bytes)
    }
}

/// A running job is the sink of its stages' progress: their stage and fraction go to its record (the heartbeat
/// persists them), and a cancellation, a lost lease or a shutdown asks them to stop.
impl carina_core::progress::ProgressSink for JobContext {
    fn report(&self, stage: &str, fraction: f64) {
        self.set_stage(stage);
        self.set_progress(fraction);
    }

    fn stop_requested(&self) -> bool {
        self.checkpoint().is_err()
    }
}

impl JobContext {
    /// Why a stage that answered [`carina_core::progress::Stopped`] stopped: cancelled, or interrupted.
    pub fn stopped(&self) -> JobError {
        self.checkpoint().err().unwrap_or(JobError::Cancelled)
    }
}

/// A blob as `std::io::Read`, pulling chunks from the object store on the worker thread.
pub struct BlobReader {
    runtime: Handle,
    stream: BoxStream<'static, Result<Bytes, BlobError>>,
    current: Bytes,
}

impl Read for BlobReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        while self.current.is_empty() {
            match self.runtime.block_on(self.stream.next()) {
                None => return Ok(0),
                Some(Ok(chunk)) => self.current = chunk,
                Some(Err(e)) => return Err(std::io::Error::other(e)),
            }
        }
        let n = buf.len().min(self.current.len());
        buf[..n].copy_from_slice(&self.current.split_to(n));
        Ok(n)
    }
}
