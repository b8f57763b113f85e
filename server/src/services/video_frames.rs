//! Decoded video frames, kept between requests so that a reviewer stepping through a video is served from
//! memory. Starting ffmpeg, seeking and decoding up to the frame costs about a tenth of a second per request;
//! here a request decodes the whole run of [`RUN`] frames its frame falls in with one ffmpeg process, and the
//! run beside it is decoded ahead (in the background) once the reviewer is halfway towards it, and so is the
//! other field's run of the same frames, since a reviewer steps from a frame's top field to its bottom one
//! (ffmpeg separates fields before its conversion to RGB, so a field is decoded as such). Runs are kept
//! in a moka cache weighed by their pixels, bounded by `frame_cache_mib`; the least used go first. A request
//! that finds its run being decoded waits for that decode rather than starting a second one.

use std::path::PathBuf;
use std::sync::Arc;

use carina_core::video::{frames_rgb_run, Deinterlace};
use carina_core::FormatError;
use image::RgbImage;
use moka::future::Cache;

use super::decoded_assets::FrameTimes;
use crate::domain::Sha256;

/// Frames decoded together: a second of PAL video.
pub const RUN: usize = 25;

/// A run: the video's content, how its frames are deinterlaced, and which run of [`RUN`] frames.
type RunKey = (Sha256, Option<DeinterlaceKey>, usize);

/// [`Deinterlace`] as a cache key (it is not `Hash`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum DeinterlaceKey {
    TopField,
    BottomField,
    Yadif,
}

impl From<Deinterlace> for DeinterlaceKey {
    fn from(d: Deinterlace) -> Self {
        match d {
            Deinterlace::TopField => Self::TopField,
            Deinterlace::BottomField => Self::BottomField,
            Deinterlace::Yadif => Self::Yadif,
        }
    }
}

impl From<DeinterlaceKey> for Deinterlace {
    fn from(d: DeinterlaceKey) -> Self {
        match d {
            DeinterlaceKey::TopField => Self::TopField,
            DeinterlaceKey::BottomField => Self::BottomField,
            DeinterlaceKey::Yadif => Self::Yadif,
        }
    }
}

/// One video's file and what is known of it before decoding.
#[derive(Clone)]
pub struct VideoSource {
    pub sha256: Sha256,
    pub path: PathBuf,
    pub times: Arc<FrameTimes>,
    /// The picture size probed at upload, which saves an ffprobe run per decode.
    pub size: Option<(u32, u32)>,
}

/// A decoded frame: its run, kept alive while the frame is used, and where in it the frame is.
pub struct DecodedFrame {
    run: Arc<Vec<RgbImage>>,
    at: usize,
}

impl DecodedFrame {
    pub fn image(&self) -> &RgbImage {
        &self.run[self.at]
    }
}

#[derive(Clone)]
pub struct VideoFrames {
    cache: Cache<RunKey, Arc<Vec<RgbImage>>>,
}

impl VideoFrames {
    pub fn new(budget_mib: u64) -> Self {
        let cache = Cache::builder()
            .max_capacity(budget_mib.saturating_mul(1024))
            .weigher(|_, run: &Arc<Vec<RgbImage>>| {
                let bytes: usize = run.iter().map(|f| f.as_raw().len()).sum();
                (bytes / 1024).clamp(1, u32::MAX as usize) as u32
            })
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
        deinterlace: Option<Deinterlace>,
    ) -> Result<DecodedFrame, FormatError> {
        let mode = deinterlace.map(DeinterlaceKey::from);
        let run_index = index / RUN;
        let run = self.run(video, mode, run_index).await?;
        let at = index % RUN;
        if at >= run.len() {
            return Err(FormatError::new(
                video.path.display().to_string(),
                format!("frame {index} did not decode"),
            ));
        }
        // Decode ahead in the direction the reviewer is going: forward past the middle of a run, backward in
        // its first quarter.
        let runs = video.times.len().div_ceil(RUN);
        let ahead = if at >= RUN / 2 && run_index + 1 < runs {
            Some(run_index + 1)
        } else if at < RUN / 4 && run_index > 0 {
            Some(run_index - 1)
        } else {
            None
        };
        let other_field = match mode {
            Some(DeinterlaceKey::TopField) => Some(DeinterlaceKey::BottomField),
            Some(DeinterlaceKey::BottomField) => Some(DeinterlaceKey::TopField),
            _ => None,
        };
        let wanted = ahead
            .map(|ahead| (mode, ahead))
            .into_iter()
            .chain(other_field.map(|other| (Some(other), run_index)));
        for (mode, run_index) in wanted {
            if !self
                .cache
                .contains_key(&(video.sha256.clone(), mode, run_index))
            {
                let this = self.clone();
                let video = video.clone();
                tokio::spawn(async move {
                    // A failure here is met again, and reported, by the request that needs the run.
                    let _ = this.run(&video, mode, run_index).await;
                });
            }
        }
        Ok(DecodedFrame { run, at })
    }

    async fn run(
        &self,
        video: &VideoSource,
        mode: Option<DeinterlaceKey>,
        run_index: usize,
    ) -> Result<Arc<Vec<RgbImage>>, FormatError> {
        let key = (video.sha256.clone(), mode, run_index);
        let video = video.clone();
        self.cache
            .try_get_with(key, async move {
                let file = video.path.display().to_string();
                tokio::task::spawn_blocking(move || {
                    frames_rgb_run(
                        &video.path,
                        &video.times,
                        run_index * RUN,
                        RUN,
                        mode.map(Deinterlace::from),
                        video.size,
                    )
                })
                .await
                .map_err(|e| FormatError::new(file, format!("the decoder stopped: {e}")))?
                .map(Arc::new)
            })
            .await
            .map_err(|e| (*e).clone())
    }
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
            size: Some((64, 48)),
        }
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
        // Three runs (0–24, 25–49, 50–59), each decoded once whatever was asked and decoded ahead.
        let (runs, kib) = frames.usage().await;
        assert_eq!(runs, 3);
        assert_eq!(kib, (60 * 64 * 48 * 3 / 1024) as u64);
    }

    #[tokio::test]
    async fn a_field_brings_the_other_field_of_its_run() {
        let dir = tempfile::tempdir().unwrap();
        let video = test_video(dir.path());
        let frames = VideoFrames::new(64);
        let top = frames
            .frame(&video, 3, Some(Deinterlace::TopField))
            .await
            .unwrap();
        let alone = carina_core::video::frame_rgb(
            &video.path,
            &video.times,
            3,
            Some(Deinterlace::TopField),
        )
        .unwrap();
        assert!(top.image() == &alone);
        // The bottom field's run is decoded in the background, without a request for it.
        let key = (video.sha256.clone(), Some(DeinterlaceKey::BottomField), 0);
        for _ in 0..200 {
            if frames.cache.contains_key(&key) {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
        assert!(
            frames.cache.contains_key(&key),
            "the bottom field's run was not decoded ahead"
        );
        let bottom = frames
            .frame(&video, 3, Some(Deinterlace::BottomField))
            .await
            .unwrap();
        let alone = carina_core::video::frame_rgb(
            &video.path,
            &video.times,
            3,
            Some(Deinterlace::BottomField),
        )
        .unwrap();
        assert!(bottom.image() == &alone);
    }

    #[tokio::test]
    async fn the_budget_holds() {
        let dir = tempfile::tempdir().unwrap();
        let video = test_video(dir.path());
        // A run of 25 frames of 64×48 is 225 KiB: a budget of 1 MiB holds four of them, not all six kinds.
        let frames = VideoFrames::new(1);
        for mode in [None, Some(Deinterlace::TopField), Some(Deinterlace::Yadif)] {
            for n in [0usize, 30] {
                frames.frame(&video, n, mode).await.unwrap();
            }
        }
        let (_, kib) = frames.usage().await;
        assert!(kib <= 1024, "{kib} KiB kept");
    }
}
