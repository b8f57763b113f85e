//! `formats`: DICOM series ingest against SimpleITK, CT slice PNG latency through the server, video random
//! frame access (one ffmpeg run per frame), and video fields served as the review page steps through them.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{bail, Context};
use serde_json::json;

use crate::support::*;

pub fn formats(dir: &Path, slices: usize) -> anyhow::Result<()> {
    let work = tempfile::Builder::new()
        .prefix("carina-bench-formats-")
        .tempdir_in(dir)?;
    let volume = synthetic_ct(512, 512, slices)?;

    // DICOM ingest: carina's reader and SimpleITK's ReadImage on the same files, three runs each, median.
    let series = work.path().join("series");
    carina_core::formats::dicom::write_series(&series, &volume, "carina bench")?;
    let mut carina_runs = Vec::new();
    for _ in 0..3 {
        let started = Instant::now();
        let read = carina_core::formats::dicom::read_series(&series, &Default::default())?;
        carina_runs.push(started.elapsed().as_secs_f64());
        if read.volume.dims() != [512, 512, slices] {
            bail!("the series read back as {:?}", read.volume.dims());
        }
    }
    // ReadImage alone, and with GetGDCMSeriesFileNames, which groups and orders the files as carina's reader does.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/formats_peers.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(&series)
        .stderr(Stdio::inherit())
        .output()
        .with_context(|| format!("cannot run {script}"))?;
    if !out.status.success() {
        bail!("{script} exited with {}", out.status);
    }
    let peer: serde_json::Value =
        serde_json::from_slice(&out.stdout).with_context(|| format!("{script} printed no JSON"))?;
    let (sitk_seconds, sitk_with_discovery) = (
        peer["read_image_s"].as_f64(),
        peer["with_discovery_s"].as_f64(),
    );
    let (carina_median, _) = median_ms(carina_runs);

    // Slice PNG latency through the real server, on a kept-alive connection.
    let nii = work.path().join("ct.nii");
    carina_core::formats::nifti::write(&nii, &volume)?;
    let data_dir = work.path().join("data");
    let (mut child, api) = start_server(&data_dir, &[])?;
    let host = api.base.trim_start_matches("http://").to_owned();
    let session = api.session()?;
    let id = api.upload(&session, "ct_volume", &nii)?;
    let mut stream = std::net::TcpStream::connect(&host)?;
    stream.set_nodelay(true)?;
    let started = Instant::now();
    http_get(
        &mut stream,
        &api,
        &format!("/api/v1/assets/{id}/slice.png?index=0"),
    )?;
    let first = started.elapsed().as_secs_f64();
    let mut latencies = Vec::new();
    let mut seed: u64 = 12345;
    for n in 0..300 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let index = (seed >> 33) as usize % slices;
        let window = ["lung", "soft_tissue", "bone"][n % 3];
        let started = Instant::now();
        http_get(
            &mut stream,
            &api,
            &format!("/api/v1/assets/{id}/slice.png?plane=axial&index={index}&window={window}"),
        )?;
        latencies.push(started.elapsed().as_secs_f64());
    }
    let (slice_median, slice_p99) = median_ms(latencies);

    // Video random access: an interlaced PAL H.264 clip of 10 s, 40 frames chosen at random.
    let clip = work.path().join("pal.mp4");
    let status = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc2=size=720x576:rate=25",
            "-frames:v",
            "250",
            "-c:v",
            "libx264",
            "-g",
            "25",
            "-flags",
            "+ildct+ilme",
            "-x264-params",
            "tff=1",
            "-pix_fmt",
            "yuv420p",
        ])
        .arg(&clip)
        .status()?;
    if !status.success() {
        bail!("ffmpeg could not make the test clip");
    }
    let table_started = Instant::now();
    let times = carina_core::video::frame_times(&clip)?;
    let table_seconds = table_started.elapsed().as_secs_f64();
    let mut frame_latencies = Vec::new();
    for _ in 0..40 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let index = (seed >> 33) as usize % times.len();
        let started = Instant::now();
        carina_core::video::frame_rgb_sized(&clip, &times, index, None, Some((720, 576)))?;
        frame_latencies.push(started.elapsed().as_secs_f64());
    }
    let (frame_median, frame_p99) = median_ms(frame_latencies);

    // The same clip through the server, as the review page asks for it: JPEG fields, stepping field by field
    // (top, bottom, next frame's top, …) through the whole clip from a start with nothing decoded; then jumps
    // to random frames on a server started afresh, each request decoding the run it lands in.
    let video = api.upload(&session, "video", &clip)?;
    let field = |stream: &mut std::net::TcpStream, frame: usize, parity: &str| {
        let started = Instant::now();
        http_get(
            stream,
            &api,
            &format!("/api/v1/assets/{video}/frames/{frame}?mode={parity}_field&format=jpeg"),
        )
        .map(|_| started.elapsed().as_secs_f64())
    };
    let mut steps = Vec::new();
    let mut cold = Vec::new();
    let started = Instant::now();
    for frame in 0..times.len() {
        for parity in ["top", "bottom"] {
            let seconds = field(&mut stream, frame, parity)?;
            // The clip's first request reads its frame table; the jumps below time that apart.
            if frame > 0 || parity != "top" {
                steps.push(seconds);
            }
        }
    }
    let stepped_seconds = started.elapsed().as_secs_f64();
    // Jumps: a second clip of 40 s (other content, so nothing of it is decoded), a request each at frames 90
    // apart: more than three runs apart, so that no jump finds its run decoded ahead by the one before.
    let far = work.path().join("pal-long.mp4");
    let status = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=720x576:rate=25",
        ])
        .args([
            "-frames:v",
            "1000",
            "-c:v",
            "libx264",
            "-g",
            "25",
            "-flags",
            "+ildct+ilme",
        ])
        .args(["-x264-params", "tff=1", "-pix_fmt", "yuv420p"])
        .arg(&far)
        .status()?;
    if !status.success() {
        bail!("ffmpeg could not make the long test clip");
    }
    let far_video = api.upload(&session, "video", &far)?;
    // Its first request reads the frame table (ffprobe over the whole clip), once per video.
    let started = Instant::now();
    http_get(
        &mut stream,
        &api,
        &format!("/api/v1/assets/{far_video}/frames/0?mode=top_field&format=jpeg"),
    )?;
    let first_of_video = started.elapsed().as_secs_f64();
    for k in 1..11 {
        // A reviewer clicks the timeline now and then, not back to back: the runs the last jump started
        // decoding ahead are done by the next.
        std::thread::sleep(std::time::Duration::from_millis(1500));
        let frame = 90 * k + 37;
        let started = Instant::now();
        http_get(
            &mut stream,
            &api,
            &format!("/api/v1/assets/{far_video}/frames/{frame}?mode=top_field&format=jpeg"),
        )?;
        cold.push(started.elapsed().as_secs_f64());
    }
    let _ = child.kill();
    let _ = child.wait();
    let step_count = steps.len();
    let (step_median, step_p99) = median_ms(steps);
    let (cold_median, cold_p99) = median_ms(cold);

    let report = json!({
        "benchmark": "formats",
        "dicom_series": { "slices": slices, "rows": 512, "columns": 512,
            "carina_seconds_median_of_3": carina_median / 1e3,
            "simpleitk_seconds_median_of_3": sitk_seconds,
            "simpleitk_with_series_discovery_seconds_median_of_3": sitk_with_discovery,
            "carina_speedup": sitk_seconds.map(|s| s / (carina_median / 1e3)) },
        "ct_slice_png": { "volume": [512, 512, slices], "first_request_ms (decode + cache)": first * 1e3,
            "requests": 300, "median_ms": slice_median, "p99_ms": slice_p99 },
        "video_random_access": { "size": [720, 576], "frames": times.len(), "gop": 25,
            "frame_table_seconds": table_seconds, "samples": 40, "median_ms": frame_median, "p99_ms": frame_p99 },
        "video_fields_served": { "size": [720, 576], "format": "jpeg", "steps": step_count,
            "step_median_ms": step_median, "step_p99_ms": step_p99,
            "fields_per_second_stepping_through": (2 * times.len()) as f64 / stepped_seconds,
            "jumps": 10, "jump_median_ms": cold_median, "jump_p99_ms": cold_p99,
            "first_request_of_a_video_ms": first_of_video * 1e3 },
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
