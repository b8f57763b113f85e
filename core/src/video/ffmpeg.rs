use std::path::Path;
use std::process::{Command, Stdio};

use image::RgbImage;
use serde_json::Value;

use crate::FormatError;

/// What `ffprobe` says of a video's first video stream.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VideoInfo {
    /// The container, e.g. `mov,mp4,m4a,3gp,3g2,mj2` or `avi`.
    pub format: String,
    pub width: u32,
    pub height: u32,
    /// Average frame rate (frames per second).
    pub fps: f64,
    /// Number of frames, counted from the stream.
    pub frames: usize,
    pub codec: String,
    pub interlaced: bool,
    /// `progressive`, `tt`, `bb`, `tb`, `bt`, or `unknown`.
    pub field_order: String,
    pub duration: f64,
}

fn run(file: &str, program: &str, args: &[&str]) -> Result<Vec<u8>, FormatError> {
    let output = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| {
            FormatError::of_kind(
                crate::error::FormatErrorKind::ToolMissing,
                file,
                format!("cannot run {program} (install Debian's ffmpeg): {e}"),
            )
        })?;
    if !output.status.success() {
        let message = String::from_utf8_lossy(&output.stderr);
        let first = message
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        // ffmpeg names the file by its path, which is where carina keeps it (a staging or blob folder): the
        // message is about the file, which the error names already.
        let first = first.trim();
        let first = first
            .strip_prefix(file)
            .map(|rest| rest.trim_start_matches(':').trim_start())
            .unwrap_or(first)
            .replace(file, "the file");
        return Err(FormatError::new(
            file,
            format!("is not a video {program} can read: {first}"),
        ));
    }
    Ok(output.stdout)
}

/// The file's name for messages, and its path as the UTF-8 argument ffmpeg takes.
fn names(path: &Path) -> Result<(String, &str), FormatError> {
    let file = path.display().to_string();
    match path.to_str() {
        Some(p) => Ok((file, p)),
        None => Err(FormatError::new(file, "has a name that is not UTF-8")),
    }
}

fn rate(text: &str) -> Option<f64> {
    let (n, d) = text.split_once('/')?;
    let (n, d) = (n.parse::<f64>().ok()?, d.parse::<f64>().ok()?);
    (d != 0.0 && n > 0.0).then(|| n / d)
}

/// Probes a video file: size, rate, frame count (from the frame table), codec, interlacing, duration.
pub fn probe(path: &Path) -> Result<VideoInfo, FormatError> {
    let (file, p) = names(path)?;
    let out = run(
        &file,
        "ffprobe",
        &[
            "-v",
            "error",
            "-print_format",
            "json",
            "-show_format",
            "-show_streams",
            "-select_streams",
            "v:0",
            p,
        ],
    )?;
    let json: Value = serde_json::from_slice(&out)
        .map_err(|e| FormatError::new(&file, format!("ffprobe said something unreadable: {e}")))?;
    let stream = json["streams"]
        .get(0)
        .ok_or_else(|| FormatError::new(&file, "has no video stream"))?;
    let field_order = stream["field_order"]
        .as_str()
        .unwrap_or("unknown")
        .to_owned();
    let fps = stream["avg_frame_rate"]
        .as_str()
        .and_then(rate)
        .or_else(|| stream["r_frame_rate"].as_str().and_then(rate))
        .unwrap_or(0.0);
    let frames = frame_times(path)?.len();
    let duration = json["format"]["duration"]
        .as_str()
        .and_then(|d| d.parse().ok())
        .unwrap_or(0.0);
    Ok(VideoInfo {
        format: json["format"]["format_name"]
            .as_str()
            .unwrap_or("unknown")
            .to_owned(),
        width: stream["width"].as_u64().unwrap_or(0) as u32,
        height: stream["height"].as_u64().unwrap_or(0) as u32,
        fps,
        frames,
        codec: stream["codec_name"]
            .as_str()
            .unwrap_or("unknown")
            .to_owned(),
        interlaced: matches!(field_order.as_str(), "tt" | "bb" | "tb" | "bt"),
        field_order,
        duration,
    })
}

/// The presentation time (s) of every frame, in presentation order, read from the decoded stream.
pub fn frame_times(path: &Path) -> Result<Vec<f64>, FormatError> {
    let (file, p) = names(path)?;
    let out = run(
        &file,
        "ffprobe",
        &[
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            "frame=best_effort_timestamp_time",
            "-of",
            "csv=p=0",
            p,
        ],
    )?;
    let text = String::from_utf8_lossy(&out);
    let mut times: Vec<f64> = text
        .lines()
        .filter_map(|l| l.trim().trim_end_matches(',').parse::<f64>().ok())
        .collect();
    times.sort_by(f64::total_cmp);
    if times.is_empty() {
        return Err(FormatError::new(
            file,
            "has a video stream with no decodable frames",
        ));
    }
    Ok(times)
}

/// How to turn an interlaced frame into a progressive one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Deinterlace {
    /// One field, its lines doubled: no mixing of the two instants 20 ms apart.
    TopField,
    BottomField,
    /// FFmpeg's yadif, one output frame per input frame.
    Yadif,
}

/// Where ffmpeg seeks to for the frame at time `t`, and the filter that picks it: just before the frame
/// (ffmpeg decodes from the keyframe before it and drops what precedes the seek point), with the stream's own
/// timestamps kept (-copyts), the frame picked by its presentation time so that rounding cannot land on a
/// neighbour.
fn seek_to(times: &[f64], t: f64) -> (String, String) {
    let tolerance = if times.len() > 1 {
        (times[1] - times[0]).abs() / 4.0
    } else {
        0.001
    };
    (
        format!("{:.6}", (t - tolerance).max(0.0)),
        format!("select='gte(t\\,{:.6})'", t - tolerance),
    )
}

/// The frame-picking filter followed by `deinterlace`'s: a field has its lines doubled back to the frame's
/// height (nearest neighbour, so that no line of the other field's instant is mixed in).
fn with_deinterlacing(select: String, deinterlace: Option<Deinterlace>) -> String {
    let then = match deinterlace {
        Some(Deinterlace::TopField) => "field=top,scale=iw:ih*2:flags=neighbor",
        Some(Deinterlace::BottomField) => "field=bottom,scale=iw:ih*2:flags=neighbor",
        Some(Deinterlace::Yadif) => "yadif=mode=send_frame",
        None => return select,
    };
    format!("{select},{then}")
}

/// Frame `index` of the video as RGB, given the frame table from [`frame_times`].
pub fn frame_rgb(
    path: &Path,
    times: &[f64],
    index: usize,
    deinterlace: Option<Deinterlace>,
) -> Result<RgbImage, FormatError> {
    frame_rgb_sized(path, times, index, deinterlace, None)
}

/// [`frame_rgb`] for a video whose frame size is already known, which saves an ffprobe run per frame.
pub fn frame_rgb_sized(
    path: &Path,
    times: &[f64],
    index: usize,
    deinterlace: Option<Deinterlace>,
    size: Option<(u32, u32)>,
) -> Result<RgbImage, FormatError> {
    let mut run = frames_rgb_run(path, times, index, 1, deinterlace, size)?;
    run.pop().ok_or_else(|| {
        FormatError::new(
            path.display().to_string(),
            format!("frame {index} did not decode"),
        )
    })
}

/// Frames `first .. first + count` of the video as RGB (fewer where the video ends), from one ffmpeg run: a
/// reviewer steps through neighbouring frames, and one seek and one decoder start serve a run of them.
pub fn frames_rgb_run(
    path: &Path,
    times: &[f64],
    first: usize,
    count: usize,
    deinterlace: Option<Deinterlace>,
    size: Option<(u32, u32)>,
) -> Result<Vec<RgbImage>, FormatError> {
    let (file, p) = names(path)?;
    let t = *times.get(first).ok_or_else(|| {
        FormatError::new(
            &file,
            format!("has {} frames; there is no frame {first}", times.len()),
        )
    })?;
    let count = count.clamp(1, times.len() - first);
    let (start_text, filter) = seek_to(times, t);
    let filter = with_deinterlacing(filter, deinterlace);
    let frames = count.to_string();
    let out = run(
        &file,
        "ffmpeg",
        &[
            "-v",
            "error",
            "-nostdin",
            "-copyts",
            "-ss",
            &start_text,
            "-i",
            p,
            "-vf",
            &filter,
            // Frames in, frames out: no duplicates or drops to meet a rate.
            "-fps_mode",
            "passthrough",
            "-frames:v",
            &frames,
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "pipe:1",
        ],
    )?;
    let (w, h) = match size {
        Some(size) => size,
        None => probe_size(&file, p)?,
    };
    let frame_bytes = w as usize * h as usize * 3;
    if frame_bytes == 0 || out.len() < frame_bytes || out.len() % frame_bytes != 0 {
        return Err(FormatError::new(
            &file,
            format!(
                "frames from {first} did not decode to whole {w}×{h} pictures ({} bytes)",
                out.len()
            ),
        ));
    }
    Ok(out
        .chunks_exact(frame_bytes)
        .filter_map(|bytes| RgbImage::from_raw(w, h, bytes.to_vec()))
        .collect())
}

fn probe_size(file: &str, p: &str) -> Result<(u32, u32), FormatError> {
    let out = run(
        file,
        "ffprobe",
        &[
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=width,height",
            "-of",
            "csv=p=0",
            p,
        ],
    )?;
    let text = String::from_utf8_lossy(&out);
    let mut parts = text.trim().split(',').map(|n| n.trim().parse::<u32>());
    match (parts.next(), parts.next()) {
        (Some(Ok(w)), Some(Ok(h))) => Ok((w, h)),
        _ => Err(FormatError::new(file, "has no frame size")),
    }
}

/// An H.264 encoder fed raw RGB frames through ffmpeg's stdin. Single-threaded and bit-exact, so that one
/// input gives one output file, byte for byte; marked interlaced (top field first), as the frames are.
pub struct Encoder {
    child: std::process::Child,
    frame_bytes: usize,
}

pub fn encoder(path: &Path, width: u32, height: u32, fps: f64) -> Result<Encoder, String> {
    let child = Command::new("ffmpeg")
        .args([
            "-hide_banner",
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .args([
            "-s",
            &format!("{width}x{height}"),
            "-r",
            &format!("{fps}"),
            "-i",
            "-",
        ])
        .args([
            "-c:v", "libx264", "-preset", "medium", "-crf", "16", "-pix_fmt", "yuv420p",
        ])
        .args([
            "-flags",
            "+ildct+ilme+bitexact",
            "-x264-params",
            "tff=1:threads=1",
        ])
        .args([
            "-fflags",
            "+bitexact",
            "-map_metadata",
            "-1",
            "-movflags",
            "+faststart",
        ])
        .arg(path)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start ffmpeg (is it installed?): {e}"))?;
    Ok(Encoder {
        child,
        frame_bytes: width as usize * height as usize * 3,
    })
}

impl Encoder {
    pub fn push(&mut self, rgb: &[u8]) -> Result<(), String> {
        if rgb.len() != self.frame_bytes {
            return Err(format!(
                "a frame of {} bytes, not {}",
                rgb.len(),
                self.frame_bytes
            ));
        }
        let stdin = self
            .child
            .stdin
            .as_mut()
            .ok_or("ffmpeg's input is closed")?;
        std::io::Write::write_all(stdin, rgb)
            .map_err(|e| format!("ffmpeg stopped taking frames: {e}"))
    }

    pub fn finish(mut self) -> Result<(), String> {
        drop(self.child.stdin.take());
        let out = self.child.wait_with_output().map_err(|e| e.to_string())?;
        if out.status.success() {
            Ok(())
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_owned())
        }
    }
}

/// The frames of a video decoded in order by one ffmpeg process, from a given frame on: the way to read many
/// frames (a registration over a whole video), where [`frame_rgb`] would start a decoder per frame.
pub struct FrameStream {
    child: std::process::Child,
    stdout: std::process::ChildStdout,
    file: String,
    width: u32,
    height: u32,
    next: usize,
    end: usize,
}

/// Frames `first..end` of the video (`times` from [`frame_times`], `size` its frame size), in order.
pub fn frame_stream(
    path: &Path,
    times: &[f64],
    first: usize,
    end: usize,
    size: (u32, u32),
) -> Result<FrameStream, FormatError> {
    frame_stream_deinterlaced(path, times, first, end, size, None)
}

/// [`frame_stream`] of fields, or of frames through yadif: each frame as soon as it is decoded.
pub fn frame_stream_deinterlaced(
    path: &Path,
    times: &[f64],
    first: usize,
    end: usize,
    size: (u32, u32),
    deinterlace: Option<Deinterlace>,
) -> Result<FrameStream, FormatError> {
    let (file, p) = names(path)?;
    let end = end.min(times.len());
    let t = times.get(first).copied().unwrap_or(0.0);
    let (start_text, filter) = seek_to(times, t);
    let filter = with_deinterlacing(filter, deinterlace);
    let mut child = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-nostdin",
            "-copyts",
            "-ss",
            &start_text,
            "-i",
            p,
        ])
        .args(["-vf", &filter, "-fps_mode", "passthrough"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| {
            FormatError::of_kind(
                crate::error::FormatErrorKind::ToolMissing,
                &file,
                format!("cannot run ffmpeg (install Debian's ffmpeg): {e}"),
            )
        })?;
    let Some(stdout) = child.stdout.take() else {
        return Err(FormatError::new(&file, "ffmpeg gave no output to read"));
    };
    Ok(FrameStream {
        child,
        stdout,
        file,
        width: size.0,
        height: size.1,
        next: first,
        end,
    })
}

impl FrameStream {
    /// The next frame and its index, or `None` past the last one asked for.
    pub fn next_frame(&mut self) -> Result<Option<(usize, RgbImage)>, FormatError> {
        if self.next >= self.end {
            return Ok(None);
        }
        let mut bytes = vec![0u8; self.width as usize * self.height as usize * 3];
        std::io::Read::read_exact(&mut self.stdout, &mut bytes).map_err(|e| {
            FormatError::new(
                &self.file,
                format!("ended before frame {} could be decoded: {e}", self.next),
            )
        })?;
        let index = self.next;
        self.next += 1;
        let image = RgbImage::from_raw(self.width, self.height, bytes)
            .ok_or_else(|| FormatError::new(&self.file, "decoded to a frame of the wrong size"))?;
        Ok(Some((index, image)))
    }
}

impl Drop for FrameStream {
    fn drop(&mut self) {
        // Stopping early is normal (a range of frames, a cancelled job): the decoder is not left running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
