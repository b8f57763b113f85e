//! `carina bench`: the foundation's benchmarks, run against the real binary and store.
//! - `upload`: a large streaming upload through `carina serve` against `cp` of the same file on the same disk,
//!   with the server's peak resident memory.
//! - `queue`: job claim + complete throughput on a backend with several worker threads.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::domain::{Description, JobKind, Label, Name, ProjectId, SessionId, SubjectId, UserName};
use crate::store::{Finish, JobQueue, MetadataStore, NewJob, NewProject, NewSession, NewSubject};

fn bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {bytes}/{total_bytes} {bytes_per_sec}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

/// Peak resident set size of a process, from /proc (Linux).
fn peak_rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn write_test_file(path: &Path, size: u64) -> anyhow::Result<()> {
    use std::io::Write;
    let mut file = std::io::BufWriter::with_capacity(8 << 20, std::fs::File::create(path)?);
    let progress = bar(size, "generate");
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut block = vec![0u8; 1 << 20];
    let mut written = 0;
    while written < size {
        for chunk in block.chunks_exact_mut(8) {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            chunk.copy_from_slice(&state.to_le_bytes());
        }
        let n = (size - written).min(block.len() as u64) as usize;
        file.write_all(&block[..n])?;
        written += n as u64;
        progress.set_position(written);
    }
    file.flush()?;
    file.get_ref().sync_all()?;
    progress.finish_and_clear();
    Ok(())
}

fn drop_page_cache_hint(path: &Path) {
    // Reading the source once puts both runs on equal footing: each reads it from the page cache.
    let _ = Command::new("cat").arg(path).stdout(Stdio::null()).status();
}

pub fn upload(dir: &Path, size_mib: u64) -> anyhow::Result<()> {
    let size = size_mib * 1024 * 1024;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-")
        .tempdir_in(dir)?;
    let source = work.path().join("source.bin");
    write_test_file(&source, size)?;
    drop_page_cache_hint(&source);

    let copy_target = work.path().join("copy.bin");
    let started = Instant::now();
    let status = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "cp '{}' '{}' && sync '{}'",
            source.display(),
            copy_target.display(),
            copy_target.display()
        ))
        .status()
        .context("cp")?;
    if !status.success() {
        bail!("cp failed");
    }
    let cp_seconds = started.elapsed().as_secs_f64();
    std::fs::remove_file(&copy_target)?;

    let data_dir = work.path().join("data");
    let exe = std::env::current_exe()?;
    let mut child = Command::new(exe)
        .arg("serve")
        .env("CARINA_DATA_DIR", &data_dir)
        .env("CARINA_BIND", "127.0.0.1:0")
        .env("CARINA_LOG_FILTER", "warn")
        .env("CARINA_MAX_UPLOAD_BYTES", (size * 2).to_string())
        .stdout(Stdio::piped())
        .spawn()
        .context("start carina serve")?;
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().context("stdout")?),
        &mut line,
    )?;
    let base = line
        .trim()
        .strip_prefix("carina listening on ")
        .context("carina serve did not print its address")?
        .trim_end_matches('/')
        .to_owned();
    let curl = |args: &[&str]| -> anyhow::Result<serde_json::Value> {
        let out = Command::new("curl")
            .args(["-sS", "--fail-with-body"])
            .args(args)
            .output()
            .context("curl")?;
        if !out.status.success() {
            bail!("curl {args:?}: {}", String::from_utf8_lossy(&out.stdout));
        }
        Ok(serde_json::from_slice(&out.stdout)?)
    };
    let json_post = |path: &str, body: serde_json::Value| {
        curl(&[
            "-X",
            "POST",
            "-H",
            "content-type: application/json",
            "-d",
            &body.to_string(),
            &format!("{base}{path}"),
        ])
    };
    let id = |v: serde_json::Value| v["id"].as_str().unwrap_or_default().to_owned();
    let project = id(json_post("/api/v1/projects", json!({ "name": "bench" }))?);
    let subject = id(json_post(
        &format!("/api/v1/projects/{project}/subjects"),
        json!({ "label": "b" }),
    )?);
    let session = id(json_post(
        &format!("/api/v1/subjects/{subject}/sessions"),
        json!({ "label": "b" }),
    )?);
    let rss_before = peak_rss_bytes(child.id()).unwrap_or(0);

    let started = Instant::now();
    let url = format!("{base}/api/v1/sessions/{session}/assets?kind=other&file_name=source.bin");
    // -T streams the file from disk; --data-binary would read it into curl's memory first.
    let asset = curl(&[
        "-X",
        "POST",
        "-T",
        &source.display().to_string(),
        "-H",
        "content-type: application/octet-stream",
        &url,
    ])?;
    let upload_seconds = started.elapsed().as_secs_f64();
    let peak = peak_rss_bytes(child.id()).unwrap_or(0);
    let _ = child.kill();
    let _ = child.wait();
    if asset["size_bytes"].as_u64() != Some(size) {
        bail!(
            "the upload stored {:?} bytes, not {size}",
            asset["size_bytes"]
        );
    }
    let mib = size as f64 / (1024.0 * 1024.0);
    let report = json!({
        "benchmark": "upload",
        "bytes": size,
        "cp_seconds": cp_seconds,
        "cp_mib_per_s": mib / cp_seconds,
        "upload_seconds": upload_seconds,
        "upload_mib_per_s": mib / upload_seconds,
        "upload_vs_cp": cp_seconds / upload_seconds,
        "server_peak_rss_mib_before_upload": rss_before as f64 / (1024.0 * 1024.0),
        "server_peak_rss_mib": peak as f64 / (1024.0 * 1024.0),
        "peak_rss_target_mib": 150,
        "meets_target": peak < 150 * 1024 * 1024,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

pub async fn queue(
    config: &crate::config::Config,
    jobs: u64,
    threads: usize,
) -> anyhow::Result<()> {
    let (store, _) = crate::app::open_stores(config).await?;
    let name = format!("bench {}", uuid::Uuid::now_v7());
    let project = store
        .create_project(NewProject {
            name: Name::parse(&name)?,
            description: Description::default(),
        })
        .await?;
    let subject = store
        .create_subject(NewSubject {
            project_id: ProjectId::parse(&project.id)?,
            label: Label::parse("bench")?,
            description: Description::default(),
        })
        .await?;
    let session = store
        .create_session(NewSession {
            subject_id: SubjectId::parse(&subject.id)?,
            label: Label::parse("bench")?,
            acquired_on: None,
            description: Description::default(),
        })
        .await?;
    let session_id = SessionId::parse(&session.id)?;
    let progress = bar(jobs, "submit");
    let started = Instant::now();
    for _ in 0..jobs {
        store
            .submit(NewJob {
                session_id,
                kind: JobKind::parse("bench-noop")?,
                parameters: json!({}),
                inputs: vec![],
                created_by: UserName::anonymous(),
                max_attempts: 1,
            })
            .await?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    let submit_seconds = started.elapsed().as_secs_f64();

    let done = Arc::new(AtomicU64::new(0));
    let runtime = tokio::runtime::Handle::current();
    let started = Instant::now();
    let workers: Vec<_> = (0..threads)
        .map(|w| {
            let store = store.clone();
            let done = done.clone();
            let runtime = runtime.clone();
            std::thread::spawn(move || -> anyhow::Result<()> {
                let owner = format!("bench-{w}");
                while let Some((lease, _)) = runtime.block_on(store.claim(&owner, 60_000))? {
                    let finished = runtime.block_on(store.finish(
                        &lease,
                        Finish::Succeeded {
                            result: json!({}),
                            outputs: vec![],
                        },
                    ))?;
                    if !finished {
                        bail!("a lease was lost during the benchmark");
                    }
                    done.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            })
        })
        .collect();
    for worker in workers {
        worker
            .join()
            .map_err(|_| anyhow::anyhow!("worker panicked"))??;
    }
    let run_seconds = started.elapsed().as_secs_f64();
    let completed = done.load(Ordering::Relaxed);
    store
        .delete_project(ProjectId::parse(&project.id)?, true)
        .await?;
    let report = json!({
        "benchmark": "queue",
        "backend": store.backend().name(),
        "threads": threads,
        "jobs": completed,
        "submit_per_s": jobs as f64 / submit_seconds,
        "claim_complete_seconds": run_seconds,
        "claim_complete_per_s": completed as f64 / run_seconds,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

pub fn default_dir() -> PathBuf {
    std::env::temp_dir()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn median_ms(mut samples: Vec<f64>) -> (f64, f64) {
    samples.sort_by(f64::total_cmp);
    (
        percentile(&samples, 50.0) * 1e3,
        percentile(&samples, 99.0) * 1e3,
    )
}

/// A CT-like volume: air outside a body ellipse, soft tissue with texture inside, deterministic.
fn synthetic_ct(nx: usize, ny: usize, nz: usize) -> anyhow::Result<carina_core::CtVolume> {
    let mut values = Vec::with_capacity(nx * ny * nz);
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    for _k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let (x, y) = (
                    (i as f64 / nx as f64 - 0.5) * 2.0,
                    (j as f64 / ny as f64 - 0.5) * 2.0,
                );
                let inside = x * x / 0.8 + y * y / 0.5 < 1.0;
                let noise = (state % 41) as i16 - 20;
                values.push(if inside { 40 + noise } else { -1000 + noise });
            }
        }
    }
    Ok(carina_core::CtVolume::new(
        [nx, ny, nz],
        [0.7, 0.7, 1.0],
        [-179.0, -179.0, -400.0],
        nalgebra::Matrix3::identity(),
        carina_core::Voxels::I16(values),
    )?)
}

/// One HTTP/1.1 GET on a kept-alive connection; returns the body length.
fn http_get(stream: &mut std::net::TcpStream, host: &str, path: &str) -> anyhow::Result<usize> {
    use std::io::{BufRead, Read, Write};
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n")?;
    let mut reader = std::io::BufReader::new(stream.try_clone()?);
    let mut status = String::new();
    reader.read_line(&mut status)?;
    if !status.contains(" 200 ") {
        bail!("GET {path}: {}", status.trim());
    }
    let mut length = 0usize;
    loop {
        let mut line = String::new();
        reader.read_line(&mut line)?;
        if line == "\r\n" || line.is_empty() {
            break;
        }
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            length = v.trim().parse()?;
        }
    }
    let mut body = vec![0u8; length];
    reader.read_exact(&mut body)?;
    Ok(length)
}

/// The formats benchmarks: DICOM series ingest against SimpleITK, CT slice PNG latency, video random access.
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
    let script = "import sys, time, SimpleITK as sitk\n\
        r = sitk.ImageSeriesReader()\n\
        names = r.GetGDCMSeriesFileNames(sys.argv[1])\n\
        runs = []; whole = []\n\
        for _ in range(3):\n\
        \x20   t0 = time.perf_counter(); names = r.GetGDCMSeriesFileNames(sys.argv[1])\n\
        \x20   t = time.perf_counter(); img = sitk.ReadImage(names); t1 = time.perf_counter()\n\
        \x20   runs.append(t1 - t); whole.append(t1 - t0)\n\
        print(sorted(runs)[1], sorted(whole)[1], img.GetSize())\n";
    let sitk = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&series)
        .output();
    // ReadImage alone, and with GetGDCMSeriesFileNames, which groups and orders the files as carina's reader does.
    let (sitk_seconds, sitk_with_discovery) = match sitk {
        Ok(out) if out.status.success() => {
            let text = String::from_utf8_lossy(&out.stdout);
            let mut numbers = text.split_whitespace().map(|s| s.parse::<f64>().ok());
            (numbers.next().flatten(), numbers.next().flatten())
        }
        _ => (None, None),
    };
    let (carina_median, _) = median_ms(carina_runs);

    // Slice PNG latency through the real server, on a kept-alive connection.
    let nii = work.path().join("ct.nii");
    carina_core::formats::nifti::write(&nii, &volume)?;
    let data_dir = work.path().join("data");
    let mut child = Command::new(std::env::current_exe()?)
        .arg("serve")
        .env("CARINA_DATA_DIR", &data_dir)
        .env("CARINA_BIND", "127.0.0.1:0")
        .env("CARINA_LOG_FILTER", "warn")
        .stdout(Stdio::piped())
        .spawn()?;
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().context("stdout")?),
        &mut line,
    )?;
    let base = line
        .trim()
        .strip_prefix("carina listening on ")
        .context("no address")?
        .trim_end_matches('/')
        .to_owned();
    let host = base.trim_start_matches("http://").to_owned();
    let post = |path: &str, body: &str| -> anyhow::Result<String> {
        let out = Command::new("curl")
            .args([
                "-sS",
                "--fail-with-body",
                "-H",
                "content-type: application/json",
                "-d",
                body,
                &format!("{base}{path}"),
            ])
            .output()?;
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        Ok(v["id"].as_str().unwrap_or_default().to_owned())
    };
    let project = post("/api/v1/projects", r#"{"name":"bench"}"#)?;
    let subject = post(
        &format!("/api/v1/projects/{project}/subjects"),
        r#"{"label":"b"}"#,
    )?;
    let session = post(
        &format!("/api/v1/subjects/{subject}/sessions"),
        r#"{"label":"b"}"#,
    )?;
    let out = Command::new("curl")
        .args([
            "-sS",
            "--fail-with-body",
            "-X",
            "POST",
            "-T",
            &nii.display().to_string(),
        ])
        .arg(format!(
            "{base}/api/v1/sessions/{session}/assets?kind=ct_volume&file_name=ct.nii"
        ))
        .output()?;
    let asset: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let id = asset["id"].as_str().context("upload failed")?.to_owned();
    let mut stream = std::net::TcpStream::connect(&host)?;
    stream.set_nodelay(true)?;
    let started = Instant::now();
    http_get(
        &mut stream,
        &host,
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
            &host,
            &format!("/api/v1/assets/{id}/slice.png?plane=axial&index={index}&window={window}"),
        )?;
        latencies.push(started.elapsed().as_secs_f64());
    }
    let _ = child.kill();
    let _ = child.wait();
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
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// The airway stages on the `paper` phantom and on a 512 × 512 × 400 volume (the same airway, finer voxels),
/// against scikit-image and VTK on the same inputs in the same run (`bench/airway_peers.py`).
pub struct AirwayBench {
    /// Best of this many runs, carina and peers alike.
    pub runs: usize,
    pub peers: bool,
    /// Only the case whose name starts with this.
    pub only: Option<String>,
}

pub fn airway(dir: &Path, bench: &AirwayBench) -> anyhow::Result<()> {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    use carina_core::mesh::{lumen_field, taubin};
    use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
    use carina_core::segmentation;
    use carina_core::skeleton;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-airway-")
        .tempdir_in(dir)?;
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let field = phantom::breathing_field(&tree);
    let geometry = AirwayGeometry::at(&tree, &field, 0.0);
    let paper = phantom::ct_grid(&tree, &spec);
    let big = {
        let (lo, hi) = tree.bounds();
        let dims = [512usize, 512, 400];
        let margin = 8.0;
        let spacing = (0..3)
            .map(|a| (hi[a] - lo[a] + 2.0 * margin) / dims[a] as f64)
            .fold(0.0, f64::max);
        let centre = nalgebra::center(&lo, &hi);
        let origin = centre
            - nalgebra::Vector3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64)
                * (spacing / 2.0);
        ct_phase::CtGrid {
            origin,
            dims,
            spacing,
        }
    };
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/airway_peers.py");
    let mut cases = Vec::new();
    for (name, grid) in [("paper phantom", paper), ("512×512×400", big)] {
        if bench
            .only
            .as_ref()
            .is_some_and(|o| !name.starts_with(o.as_str()))
        {
            continue;
        }
        eprintln!(
            "{name}: rasterising {:?} voxels of {:.2} mm",
            grid.dims, grid.spacing
        );
        let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 7);
        let options = AirwayOptions::default();
        // One untimed run first, here and in the peers' script: the first run of anything pays for memory the
        // process has not touched yet.
        let time = |f: &mut dyn FnMut()| {
            f();
            (0..bench.runs)
                .map(|_| {
                    let t = Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        // The whole segmentation and its two halves: the trachea search (flood has none: it is given carina's
        // seed), and the growth from that seed, which is what flood does. Timed in turn, round after round, so
        // that none of the three is measured while the process is still settling (the first timed was up to a
        // quarter slower than the same work timed later).
        let (mut seg, mut grown) = (None, None);
        let (mut seg_s, mut search_s, mut from_seed_s) =
            (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for round in 0..=bench.runs {
            let t = Instant::now();
            seg = Some(segmentation::segment_airway(&ct, &options.segmentation));
            let whole = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let start = segmentation::find_start(&ct, &options.segmentation)?;
            let search = t.elapsed().as_secs_f64();
            let t = Instant::now();
            grown = Some(segmentation::segment_from(
                &ct,
                &start,
                &options.segmentation,
            ));
            let from_seed = t.elapsed().as_secs_f64();
            // Round 0 is the untimed first run.
            if round > 0 {
                seg_s = seg_s.min(whole);
                search_s = search_s.min(search);
                from_seed_s = from_seed_s.min(from_seed);
            }
        }
        let (mask, report) = seg.expect("ran")?;
        let (grown, _) = grown.expect("ran")?;
        anyhow::ensure!(
            grown == mask,
            "{name}: the growth from the found seed differs from the whole segmentation"
        );
        let mut skel = None;
        let skel_s = time(&mut || skel = skeleton::skeletonize(&mask, &options.pruning));
        let (_, skel_report) =
            skel.ok_or_else(|| anyhow::anyhow!("{name}: nothing left after thinning"))?;
        let mut mesh = None;
        let mesh_s = time(&mut || {
            let f = lumen_field::from_ct(&ct, &mask, report.air_level_hu.unwrap_or(-1000.0));
            let mut m = f.surface(&mask.grid);
            taubin::smooth(&mut m, &options.smoothing);
            mesh = Some(m);
        });
        let mesh = mesh.expect("ran");
        // RBF deformation of this mesh: fit to 1200 control points, one mode's field at every vertex (done once
        // per mode when a model is built), then the mesh at a new b (what the viewer and the tracker do).
        let rbf = {
            use carina_core::deformation::rbf::{spread_subset, Kernel, RbfInterpolant};
            let t = Instant::now();
            let picks = spread_subset(&mesh.vertices, 1200);
            let centres: Vec<_> = picks.iter().map(|&i| mesh.vertices[i]).collect();
            let field: Vec<nalgebra::Vector3<f64>> = centres
                .iter()
                .map(|c| nalgebra::Vector3::new((c.z * 0.05).sin(), 0.0, (c.x * 0.03).cos()))
                .collect();
            let interpolant = RbfInterpolant::new(centres, Kernel::ThinPlate)?;
            let weights = interpolant.solve(&[field])?;
            let fit_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mode = interpolant.evaluate(&weights, &mesh.vertices).remove(0);
            let evaluate_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut deformed = mesh.vertices.clone();
            for _ in 0..10 {
                for (p, (v, d)) in deformed.iter_mut().zip(mesh.vertices.iter().zip(&mode)) {
                    *p = v + d * 1.7;
                }
            }
            let deform_s = t.elapsed().as_secs_f64() / 10.0;
            serde_json::json!({"vertices": mesh.vertices.len(), "centres": 1200, "fit_s": fit_s,
                "mode_field_s": evaluate_s, "deform_to_b_s": deform_s, "checksum": deformed[0].x})
        };
        let mut whole = None;
        let whole_s =
            time(&mut || whole = Some(analyse(AirwayInput::Ct(&ct), &options, &mut |_, _| {})));
        whole.expect("ran")?;
        let ct_path = work.path().join("ct.nii");
        let mask_path = work.path().join("mask.nii");
        carina_core::formats::nifti::write(&ct_path, &ct)?;
        carina_core::formats::nifti::write(&mask_path, &mask.to_volume())?;
        let seed = report.seed_voxel.unwrap_or([0; 3]);
        let start = report
            .growth
            .as_ref()
            .map_or(-900.0, |g| g.steps[0].threshold_hu);
        // What the peer's flood should reach: carina's first region, grown at that threshold from that seed.
        let first_region_voxels = report.growth.as_ref().map_or(0, |g| {
            (g.steps[0].volume_ml * 1000.0 / mask.grid.voxel_volume_mm3()).round() as usize
        });
        eprintln!("{name}: carina done ({whole_s:.2} s for stages 1–4); timing the peers");
        let run_peers = || {
            Command::new("python3")
                .arg(script)
                .env("CARINA_BENCH_RUNS", bench.runs.to_string())
                .arg(&ct_path)
                .arg(&mask_path)
                .args(seed.iter().map(|x| x.to_string()))
                .arg(start.to_string())
                .stderr(Stdio::inherit())
                .output()
        };
        let peers: serde_json::Value = if !bench.peers {
            serde_json::json!({"skipped": true})
        } else {
            match run_peers() {
                Ok(out) if out.status.success() => {
                    serde_json::from_slice(&out.stdout).unwrap_or_default()
                }
                Ok(out) => {
                    serde_json::json!({"error": format!("{} exited with {}", script, out.status)})
                }
                Err(e) => serde_json::json!({"error": format!("cannot run {script}: {e}")}),
            }
        };
        let ratio = |peer: &str, ours: f64| peers[peer].as_f64().map(|p| p / ours);
        cases.push(serde_json::json!({
            "case": name,
            "dims": grid.dims,
            "spacing_mm": grid.spacing,
            "mask_voxels": mask.count(),
            "first_region_voxels": first_region_voxels,
            "branches": skel_report.branches,
            "triangles": mesh.triangles.len(),
            "rbf": rbf,
            "carina_s": {
                "segmentation": seg_s, "trachea_search": search_s, "segmentation_from_seed": from_seed_s,
                "skeleton": skel_s, "mesh": mesh_s,
                "ct_to_mesh_and_skeleton": seg_s + skel_s + mesh_s, "stages_1_to_4": whole_s,
            },
            "peers_s": peers,
            "speedup": {
                "segmentation_from_seed_vs_flood": ratio("flood_s", from_seed_s),
                "segmentation_with_trachea_search_vs_flood": ratio("flood_s", seg_s),
                "segmentation_from_seed_vs_flood_26": ratio("flood_26_s", from_seed_s),
                "skeleton_vs_skeletonize": ratio("skeletonize_s", skel_s),
                "mesh_vs_marching_cubes": ratio("marching_cubes_s", mesh_s),
                "mesh_vs_flying_edges": ratio("flying_edges_s", mesh_s),
                "ct_to_mesh_and_skeleton": ratio("ct_to_mesh_and_skeleton_s", seg_s + skel_s + mesh_s),
            },
        }));
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "machine": {"cores": std::thread::available_parallelism().map_or(1, |n| n.get())},
            "cases": cases,
        }))?
    );
    Ok(())
}
