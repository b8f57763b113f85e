//! Decoded video frames, kept between requests so that a reviewer stepping through a video is served from
//! memory. Starting ffmpeg, seeking and decoding up to a frame costs about a tenth of a second; here the first
//! request for a frame starts one ffmpeg on the whole run of [`RUN`] frames it falls in and is answered as soon as
//! its own frame is out of the decoder, while the rest of the run goes on decoding into memory. The run the
//! reviewer is heading for is started ahead once they are halfway towards it, and so is the other field's run of
//! the same frames, since a reviewer steps from a frame's top field to its bottom one (ffmpeg separates fields
//! before its conversion to RGB, so a field is decoded as such). A request for a frame still being decoded waits
//! for that frame only. Runs are kept in a moka cache weighed by their pixels, bounded by `frame_cache_mib`; the
//! least used go first.

use std::path::PathBuf;
use std::sync::{Arc, RwLock};

use carina_core::video::{frame_stream_deinterlaced, Deinterlace};
use carina_core::FormatError;
use image::RgbImage;
use moka::future::Cache;
use tokio::sync::watch;

use super::decoded_assets::FrameTimes;
use crate::domain::Sha256;

/// Frames decoded together: a second of PAL video.
pub const RUN: usize = 25;

/// A run: the video's content, how its frames are deinterlaced, and which run of [`RUN`] frames.
type RunKey = (Sha256, Option<Deinterlace>, usize);

/// One video's file and what is known of it before decoding.
#[derive(Clone)]
pub struct VideoSource {
    pub sha256: Sha256,
    pub path: PathBuf,
    pub times: Arc<FrameTimes>,
    /// The picture size probed at upload.
    pub size: (u32, u32),
}

/// How far a run's decoding has come.
#[derive(Debug, Clone, PartialEq)]
enum Decoding {
    /// This many frames are out.
    Under(usize),
    Done,
    Failed(FormatError),
}

/// A run of frames, filled while its decoder runs.
struct Run {
    frames: RwLock<Vec<Arc<RgbImage>>>,
    progress: watch::Sender<Decoding>,
}

impl Run {
    fn bytes(&self) -> usize {
        self.frames
            .read()
            .map(|f| f.iter().map(|i| i.as_raw().len()).sum())
            .unwrap_or(0)
    }

    /// Frame `at` of the run once it is decoded.
    async fn frame(&self, at: usize, file: &str) -> Result<Arc<RgbImage>, FormatError> {
        let mut progress = self.progress.subscribe();
        let reached = progress
            .wait_for(|d| !matches!(d, Decoding::Under(n) if *n <= at))
            .await
            .map(|d| d.clone())
            .unwrap_or(Decoding::Done);
        if let Decoding::Failed(e) = reached {
            return Err(e);
        }
        let frames = self
            .frames
            .read()
            .map_err(|_| FormatError::new(file, "a decoder stopped while holding its frames"))?;
        frames
            .get(at)
            .cloned()
            .ok_or_else(|| FormatError::new(file, format!("has no frame {at} in this run")))
    }
}

/// A decoded frame.
pub struct DecodedFrame(Arc<RgbImage>);

impl DecodedFrame {
    pub fn image(&self) -> &RgbImage {
        &self.0
    }
}

#[derive(Clone)]
pub struct VideoFrames {
    cache: Cache<RunKey, Arc<Run>>,
}

impl VideoFrames {
    pub fn new(budget_mib: u64) -> Self {
        let cache = Cache::builder()
            .max_capacity(budget_mib.saturating_mul(1024))
            .weigher(|_, run: &Arc<Run>| (run.bytes() / 1024).clamp(1, u32::MAX as usize) as u32)
            .build();
        Self { cache }
    }

    /// Runs kept now, and their weight in KiB (for the metrics).
    pub async fn usage(&self) -> (u64, u64) {
        self.cache.run_pending_tasks().await;
        (self.cache.entry_count(), self.cache.weighted_size())
    }

    /// Frame `index` of the video (which the caller has checked is one of its frames).
    pub async fn frame(
        &self,
        video: &VideoSource,
        index: usize,
        mode: Option<Deinterlace>,
    ) -> Result<DecodedFrame, FormatError> {
        let run_index = index / RUN;
        let at = index % RUN;
        let run = self.run(video, mode, run_index).await;
        let file = video.path.display().to_string();
        let frame = run.frame(at, &file).await.map(DecodedFrame)?;
        // Then start ahead in the direction the reviewer is going (forward past the middle of a run, backward in
        // its first quarter), and the other field of these frames: after this frame is out, so that their
        // decoders do not compete with its own.
        let runs = video.times.len().div_ceil(RUN);
        if at >= RUN / 2 && run_index + 1 < runs {
            self.run(video, mode, run_index + 1).await;
        } else if at < RUN / 4 && run_index > 0 {
            self.run(video, mode, run_index - 1).await;
        }
        match mode {
            Some(Deinterlace::TopField) => {
                self.run(video, Some(Deinterlace::BottomField), run_index)
                    .await;
            }
            Some(Deinterlace::BottomField) => {
                self.run(video, Some(Deinterlace::TopField), run_index)
                    .await;
            }
            _ => {}
        }
        Ok(frame)
    }

    /// The run, its decoder started if it is neither kept nor being decoded.
    async fn run(
        &self,
        video: &VideoSource,
        mode: Option<Deinterlace>,
        run_index: usize,
    ) -> Arc<Run> {
        let key = (video.sha256.clone(), mode, run_index);
        let video = video.clone();
        let cache = self.cache.clone();
        self.cache
            .get_with(key.clone(), async move {
                let (progress, _) = watch::channel(Decoding::Under(0));
                let run = Arc::new(Run {
                    frames: RwLock::new(Vec::with_capacity(RUN)),
                    progress,
                });
                let filling = run.clone();
                tokio::spawn(async move {
                    let decoded = filling.clone();
                    let outcome = tokio::task::spawn_blocking(move || {
                        decode(&video, mode, run_index, &decoded)
                    })
                    .await
                    .unwrap_or_else(|e| {
                        Err(FormatError::new(
                            "a video",
                            format!("the decoder stopped: {e}"),
                        ))
                    });
                    match outcome {
                        // Put back, so that the cache weighs the run as it now is.
                        Ok(()) => {
                            cache.insert(key, filling.clone()).await;
                            filling.progress.send_replace(Decoding::Done);
                        }
                        // Not kept: a later request tries again and meets the error itself.
                        Err(e) => {
                            filling.progress.send_replace(Decoding::Failed(e));
                            cache.invalidate(&key).await;
                        }
                    }
                });
                run
            })
            .await
    }
}

/// Decodes a run into `run`, saying after each frame how far it has come (its caller says when it is done).
fn decode(
    video: &VideoSource,
    mode: Option<Deinterlace>,
    run_index: usize,
    run: &Run,
) -> Result<(), FormatError> {
    let first = run_index * RUN;
    let end = (first + RUN).min(video.times.len());
    let mut stream =
        frame_stream_deinterlaced(&video.path, &video.times, first, end, video.size, mode)?;
    while let Some((_, frame)) = stream.next_frame()? {
        let count = match run.frames.write() {
            Ok(mut frames) => {
                frames.push(Arc::new(frame));
                frames.len()
            }
            Err(_) => break,
        };
        run.progress.send_replace(Decoding::Under(count));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 60-frame 64×48 H.264 video (ffmpeg's test pattern, a keyframe every 10 frames) and its frame table.
    fn test_video(dir: &std::path::Path) -> VideoSource {
        let path = dir.join("pattern.mp4");
        let status = std::process::Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-f",
                "lavfi",
                "-i",
                "testsrc2=size=64x48:rate=25",
            ])
            .args([
                "-frames:v",
                "60",
                "-c:v",
                "libx264",
                "-pix_fmt",
                "yuv420p",
                "-g",
                "10",
            ])
            .arg(&path)
            .status()
            .expect("ffmpeg runs");
        assert!(status.success());
        let times = carina_core::video::frame_times(&path).unwrap();
        VideoSource {
            sha256: Sha256::parse(&"ab".repeat(32)).unwrap(),
            path,
            times: Arc::new(FrameTimes(times)),
            size: (64, 48),
        }
    }

    /// What the decoders have finished, once they have.
    async fn settled(frames: &VideoFrames) -> (u64, u64) {
        for _ in 0..300 {
            let runs: Vec<_> = frames.cache.iter().map(|(_, run)| run).collect();
            if runs.iter().all(|r| *r.progress.borrow() == Decoding::Done) {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
        frames.usage().await
    }

    #[tokio::test]
    async fn each_frame_is_itself_and_a_run_is_decoded_once() {
        let dir = tempfile::tempdir().unwrap();
        let video = test_video(dir.path());
        let frames = VideoFrames::new(64);
        for n in [0usize, 1, 24, 25, 37, 59, 13] {
            let frame = frames.frame(&video, n, None).await.unwrap();
            // The test pattern moves from frame to frame: the frame decoded alone is the reference.
            let alone = carina_core::video::frame_rgb(&video.path, &video.times, n, None).unwrap();
            assert!(
                frame.image() == &alone,
                "frame {n} of its run is not frame {n}"
            );
        }
        // Three runs (0–24, 25–49, 50–59), each decoded once whatever was asked and started ahead.
        let (runs, kib) = settled(&frames).await;
        assert_eq!(runs, 3);
        assert_eq!(kib, (60 * 64 * 48 * 3 / 1024) as u64);
    }

    #[tokio::test]
    async fn a_field_brings_the_other_field_of_its_run() {
        let dir = tempfile::tempdir().unwrap();
        let video = test_video(dir.path());
        let frames = VideoFrames::new(64);
        for (n, mode) in [
            (3, Deinterlace::TopField),
            (3, Deinterlace::BottomField),
            (40, Deinterlace::BottomField),
        ] {
            let field = frames.frame(&video, n, Some(mode)).await.unwrap();
            let alone =
                carina_core::video::frame_rgb(&video.path, &video.times, n, Some(mode)).unwrap();
            assert!(field.image() == &alone, "{mode:?} of frame {n}");
        }
        // Frame 3's top field started its bottom field's run; frame 40's bottom field its top field's and,
        // past the middle of its run, the next run's bottom field: five runs, and no more.
        assert_eq!(settled(&frames).await.0, 5);
    }

    #[tokio::test]
    async fn a_missing_file_is_an_error_and_is_not_kept() {
        let dir = tempfile::tempdir().unwrap();
        let mut video = test_video(dir.path());
        video.path = dir.path().join("gone.mp4");
        let frames = VideoFrames::new(64);
        for _ in 0..2 {
            assert!(frames.frame(&video, 5, None).await.is_err());
        }
        assert_eq!(settled(&frames).await.0, 0);
    }

    #[tokio::test]
    async fn the_budget_holds() {
        let dir = tempfile::tempdir().unwrap();
        let video = test_video(dir.path());
        // A run of 25 frames of 64×48 is 225 KiB: a budget of 1 MiB holds four of them, not all eight.
        let frames = VideoFrames::new(1);
        for mode in [None, Some(Deinterlace::TopField), Some(Deinterlace::Yadif)] {
            for n in [0usize, 30] {
                frames.frame(&video, n, mode).await.unwrap();
            }
        }
        let (_, kib) = settled(&frames).await;
        assert!(kib <= 1024, "{kib} KiB kept");
    }
}
