//! The `carina` command line.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

use crate::app::{open_stores, shutdown_signal, Application, Role};
use crate::config::{Config, Overrides};

#[derive(Debug, Parser)]
#[command(
    name = "carina",
    version,
    about = "Respiratory-motion-aware bronchoscope tracking and its expert review"
)]
pub struct Cli {
    /// TOML configuration file (default: ./carina.toml if present). CARINA_* variables override it.
    #[arg(long, global = true, env = "CARINA_CONFIG")]
    pub config: Option<PathBuf>,
    /// Folder for the embedded database and the blob store.
    #[arg(long, global = true)]
    pub data_dir: Option<PathBuf>,
    /// sqlite://… or postgres://user:password@host/db
    #[arg(long, global = true)]
    pub database_url: Option<String>,
    /// Address to listen on, e.g. 127.0.0.1:8080 (port 0 picks a free one).
    #[arg(long, global = true)]
    pub bind: Option<std::net::SocketAddr>,
    /// Worker threads for jobs (0: one per core).
    #[arg(long, global = true)]
    pub workers: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the HTTP API and the pages, with job workers in the same process.
    Serve,
    /// Run job workers only, against the same database and blob store as a server.
    Worker,
    /// Apply the database migrations and exit.
    Migrate,
    /// Run carina on its embedded default store and print the URL to open.
    Demo,
    /// Delete blobs no asset refers to (older than --grace-hours).
    Gc {
        #[arg(long, default_value_t = 1.0)]
        grace_hours: f64,
    },
    /// Generate the deformable airway phantom (CT phases, video, EM logs, calibration, ground truth) into a folder.
    Phantom {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// `demo` (what `carina demo` serves) or `paper` (the paper's scale: slower).
        #[arg(long, default_value = "demo")]
        preset: String,
        /// Also write each CT phase as a DICOM series.
        #[arg(long)]
        dicom: bool,
        /// Also write the video frames as lossless PNG.
        #[arg(long)]
        png_frames: bool,
    },
    /// Airway stages 1–4 on one CT (or a ready-made mask): mask, skeleton, mesh, control points, report.json.
    Airway {
        /// The CT volume (DICOM folder or zip, NIfTI, MetaImage, NRRD).
        ct: Option<PathBuf>,
        /// A ready-made airway mask instead of the CT (a NIfTI, MetaImage, NRRD or DICOM label volume). A mask
        /// of one label is taken whole (a probability map above 0.5); a label map of several needs --label.
        #[arg(long, conflicts_with = "ct")]
        mask: Option<PathBuf>,
        /// The airway's label (or labels, `1,2`) in a --mask that holds several structures.
        #[arg(
            long,
            requires = "mask",
            value_delimiter = ',',
            num_args = 1,
            allow_hyphen_values = true
        )]
        label: Option<Vec<i32>>,
        #[arg(long)]
        out: PathBuf,
        /// A point inside the trachea, `x,y,z` in LPS mm, instead of finding it.
        #[arg(long, value_delimiter = ',', num_args = 1, allow_hyphen_values = true)]
        seed: Option<Vec<f64>>,
    },
    /// The airway motion model over the CT phases of one subject: shape model, deformation basis, report.json.
    Model {
        /// Two or more CT phases of one subject.
        #[arg(required = true, num_args = 2..)]
        cts: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// The phase (0-based) whose mesh the model deforms.
        #[arg(long, default_value_t = 0)]
        reference: usize,
        /// A point inside the trachea in every phase, `x,y,z` in LPS mm, instead of finding it.
        #[arg(long, value_delimiter = ',', num_args = 1, allow_hyphen_values = true)]
        seed: Option<Vec<f64>>,
    },
    /// Say what a file is (CT volume formats today) as one JSON object; exit 2 if it cannot be read.
    Inspect { path: PathBuf },
    /// Benchmarks of the server foundation; results are printed as JSON.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Stream a large upload through `carina serve` and compare with `cp` on the same disk; reports peak RSS.
    Upload {
        /// Size of the upload in MiB.
        #[arg(long, default_value_t = 2048)]
        size_mib: u64,
        /// Folder on the disk to measure (default: the system's temporary folder).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// DICOM series ingest against SimpleITK, CT slice PNG latency, video random frame access.
    Formats {
        /// Slices of the generated 512 × 512 series.
        #[arg(long, default_value_t = 400)]
        slices: usize,
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Airway stages (segmentation, skeleton, mesh) on the paper phantom and a 512 × 512 × 400 volume, against
    /// scikit-image and VTK (bench/airway_peers.py installs them with pip).
    Airway {
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Each stage is timed this many times, carina and peers alike; the best run counts.
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Time carina only (no Python peers).
        #[arg(long)]
        no_peers: bool,
        /// Only the case whose name starts with this (`paper` or `512`).
        #[arg(long)]
        only: Option<String>,
    },
    /// Job claim + complete throughput with several worker threads, on the configured database.
    Queue {
        #[arg(long, default_value_t = 2000)]
        jobs: u64,
        #[arg(long, default_value_t = 4)]
        threads: usize,
    },
}

pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Command::Inspect { path } = &cli.command {
        match crate::inspect::inspect(path) {
            Ok(summary) => {
                println!("{summary}");
                return Ok(());
            }
            Err(e) => {
                eprintln!("carina inspect: {e}");
                std::process::exit(2);
            }
        }
    }
    if let Command::Phantom {
        seed,
        out,
        preset,
        dicom,
        png_frames,
    } = &cli.command
    {
        let Some(preset) = carina_core::phantom::Preset::parse(preset) else {
            eprintln!("carina phantom: --preset {preset:?} is not `demo` or `paper`");
            std::process::exit(2);
        };
        let options = carina_core::phantom::Options {
            dicom: *dicom,
            png_frames: *png_frames,
            max_frames: None,
        };
        let started = std::time::Instant::now();
        match generate_phantom(*seed, preset, out, &options) {
            Ok(_) => {
                println!(
                    "phantom (seed {seed}, {}) written to {} in {:.1} s",
                    preset.name(),
                    out.display(),
                    started.elapsed().as_secs_f64()
                );
                return Ok(());
            }
            Err(e) => {
                eprintln!("carina phantom: {e}");
                std::process::exit(2);
            }
        }
    }
    match &cli.command {
        Command::Airway {
            ct,
            mask,
            label,
            out,
            seed,
        } => {
            use carina_core::segmentation::MaskLabels;
            let which = label.as_deref().map_or(MaskLabels::Any, MaskLabels::Only);
            let result = match (ct, mask, seed_point(seed)) {
                (_, _, Err(e)) => Err(e),
                (Some(ct), None, Ok(seed)) => run_airway(ct, None, out, seed),
                (None, Some(mask), Ok(seed)) => run_airway(mask, Some(which), out, seed),
                _ => Err(anyhow::anyhow!(
                    "give a CT volume, or --mask with a ready-made airway mask"
                )),
            };
            return exit_on_error("carina airway", result);
        }
        Command::Model {
            cts,
            out,
            reference,
            seed,
        } => {
            let result = seed_point(seed).and_then(|seed| run_model(cts, out, *reference, seed));
            return exit_on_error("carina model", result);
        }
        _ => {}
    }
    let overrides = Overrides {
        data_dir: cli.data_dir.clone(),
        database_url: cli.database_url.clone(),
        bind: cli.bind,
        workers: cli.workers,
    };
    let config = Config::load(cli.config.as_deref(), &overrides)?;
    crate::telemetry::init_logging(config.log_format, &config.log_filter);
    for name in Config::unknown_environment() {
        tracing::warn!("{name} is set but names no carina setting; it is ignored");
    }
    tracing::debug!(?config, "configuration");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("carina-io")
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async move {
        match cli.command {
            Command::Inspect { .. }
            | Command::Phantom { .. }
            | Command::Airway { .. }
            | Command::Model { .. } => Ok(()),
            Command::Bench(BenchCommand::Queue { jobs, threads }) => {
                crate::bench::queue(&config, jobs, threads).await
            }
            Command::Bench(BenchCommand::Formats { slices, dir }) => {
                let dir = dir.unwrap_or_else(crate::bench::default_dir);
                tokio::task::block_in_place(|| crate::bench::formats(&dir, slices))
            }
            Command::Bench(BenchCommand::Airway {
                dir,
                runs,
                no_peers,
                only,
            }) => {
                let dir = dir.unwrap_or_else(crate::bench::default_dir);
                let options = crate::bench::AirwayBench {
                    runs: runs.max(1),
                    peers: !no_peers,
                    only,
                };
                // On a thread of its own, away from the runtime's workers: timed with the runtime's threads
                // beside it, the segmentation measured 10–30 % slower than the same code outside.
                tokio::task::block_in_place(|| {
                    std::thread::spawn(move || crate::bench::airway(&dir, &options))
                        .join()
                        .map_err(|_| anyhow::anyhow!("the airway benchmark panicked"))?
                })
            }
            Command::Bench(BenchCommand::Upload { size_mib, dir }) => {
                let dir = dir.unwrap_or_else(crate::bench::default_dir);
                tokio::task::block_in_place(|| crate::bench::upload(&dir, size_mib))
            }
            Command::Serve => serve(config, false).await,
            Command::Demo => serve(config, true).await,
            Command::Worker => {
                let app = Application::build(config, Role::Worker).await?;
                println!("carina worker running; Ctrl-C to stop");
                app.run_until(shutdown_signal()).await
            }
            Command::Migrate => {
                let (store, _) = open_stores(&config).await?;
                println!(
                    "database is at the latest schema ({})",
                    store.backend().name()
                );
                store.close().await;
                Ok(())
            }
            Command::Gc { grace_hours } => {
                let (store, blobs) = open_stores(&config).await?;
                let grace = std::time::Duration::from_secs_f64(grace_hours.max(0.0) * 3600.0);
                let removed = crate::app::collect_garbage(store.as_ref(), &blobs, grace).await?;
                println!("removed {removed} unreferenced blob(s)");
                Ok(())
            }
        }
    })
}

async fn serve(config: Config, demo: bool) -> anyhow::Result<()> {
    if demo {
        let dir = tokio::task::block_in_place(|| crate::demo::ensure_generated(&config))?;
        let (store, blobs) = open_stores(&config).await?;
        crate::demo::ensure_ingested(&*store, &blobs, &dir).await?;
        crate::demo::ensure_model_job(&store).await?;
    }
    let app = Application::build(config, Role::Server).await?;
    let addr = app.local_addr().context("no listening address")?;
    let url = format!("http://{addr}/");
    // Tests and scripts read this line to find the port.
    println!("carina listening on {url}");
    if demo {
        println!("Open {url} in a browser; the API is described at {url}api.html. Ctrl-C to stop.");
    }
    app.run_until(shutdown_signal()).await
}

/// Generates a phantom with a progress bar on the terminal.
pub fn generate_phantom(
    seed: u64,
    preset: carina_core::phantom::Preset,
    out: &std::path::Path,
    options: &carina_core::phantom::Options,
) -> Result<serde_json::Value, carina_core::phantom::PhantomError> {
    let bar = progress_bar(12);
    let mut stages: Vec<(String, std::time::Instant)> = Vec::new();
    let result =
        carina_core::phantom::generate(seed, preset, out, options, &mut |stage, fraction| {
            if stages.last().is_none_or(|(s, _)| s != stage) {
                stages.push((stage.to_owned(), std::time::Instant::now()));
            }
            bar.set_message(stage.to_owned());
            bar.set_position((fraction * 1000.0) as u64);
        });
    bar.finish_and_clear();
    let times: Vec<String> = stages
        .windows(2)
        .map(|w| format!("{} {:.1} s", w[0].0, (w[1].1 - w[0].1).as_secs_f64()))
        .collect();
    eprintln!("{}", times.join(", "));
    result
}

fn exit_on_error(command: &str, result: anyhow::Result<()>) -> anyhow::Result<()> {
    if let Err(e) = result {
        eprintln!("{command}: {e:#}");
        std::process::exit(2);
    }
    Ok(())
}

/// A progress bar over 0–1000 with a stage message `message_width` characters wide.
fn progress_bar(message_width: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(1000);
    let template =
        format!("{{spinner}} {{msg:{message_width}}} [{{bar:40}}] {{percent:>3}}% {{elapsed}}");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

fn read_ct(path: &std::path::Path) -> anyhow::Result<carina_core::CtVolume> {
    Ok(carina_core::formats::read_volume(path, &Default::default())?.volume)
}

/// Runs stages 1–4 on one volume with a progress bar; returns the analysis and the seconds per stage.
/// `--seed x,y,z`: three numbers or a clear error.
fn seed_point(seed: &Option<Vec<f64>>) -> anyhow::Result<Option<[f64; 3]>> {
    seed.as_ref()
        .map(|v| {
            <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
                anyhow::anyhow!(
                    "--seed takes three numbers, x,y,z in LPS mm; got {}",
                    v.len()
                )
            })
        })
        .transpose()
}

/// `mask`: the volume is a ready-made mask, and which of its voxels are airway; `None`: it is a CT.
fn analyse_with_bar(
    volume: &carina_core::CtVolume,
    mask: Option<carina_core::segmentation::MaskLabels<'_>>,
    seed: Option<[f64; 3]>,
    bar: &indicatif::ProgressBar,
    label: &str,
    span: (f64, f64),
) -> anyhow::Result<(carina_core::airway_model::AirwayAnalysis, serde_json::Value)> {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    let input = match mask {
        Some(which) => AirwayInput::Mask(volume, which),
        None => AirwayInput::Ct(volume),
    };
    let mut times = serde_json::Map::new();
    let mut last: Option<(String, std::time::Instant)> = None;
    let mut options = AirwayOptions::default();
    options.segmentation.seed_at = seed;
    let analysis = analyse(input, &options, &mut |stage, fraction| {
        if let Some((name, at)) = &last {
            if name != stage {
                times.insert(name.clone(), at.elapsed().as_secs_f64().into());
            }
        }
        if last.as_ref().is_none_or(|(name, _)| name != stage) {
            last = Some((stage.to_owned(), std::time::Instant::now()));
        }
        bar.set_message(format!("{label}{stage}"));
        bar.set_position(((span.0 + fraction * (span.1 - span.0)) * 1000.0) as u64);
    })?;
    Ok((analysis, serde_json::Value::Object(times)))
}

fn run_airway(
    path: &std::path::Path,
    mask: Option<carina_core::segmentation::MaskLabels<'_>>,
    out: &std::path::Path,
    seed: Option<[f64; 3]>,
) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let volume = read_ct(path)?;
    let bar = progress_bar(28);
    let (analysis, times) = analyse_with_bar(&volume, mask, seed, &bar, "", (0.0, 1.0))?;
    bar.finish_and_clear();
    let files = crate::airway::airway_files(&analysis, "", &times);
    crate::airway::write_files(out, &files)?;
    let r = &analysis.skeleton_report;
    println!(
        "airway: {:.1} ml, {} branches, {} bifurcations, {:.0} mm of centre line, mesh {} triangles ({}); written to {} in {:.1} s",
        analysis.segmentation.volume_ml,
        r.branches,
        r.bifurcations.len(),
        r.total_length_mm,
        analysis.mesh_report.topology.triangles,
        if analysis.mesh_report.topology.watertight { "watertight" } else { "NOT watertight" },
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn run_model(
    paths: &[PathBuf],
    out: &std::path::Path,
    reference: usize,
    seed: Option<[f64; 3]>,
) -> anyhow::Result<()> {
    use carina_core::airway_model::{build, ModelOptions};
    let started = std::time::Instant::now();
    if reference >= paths.len() {
        anyhow::bail!(
            "--reference {reference} is not one of the {} phases (0-based)",
            paths.len()
        );
    }
    let bar = progress_bar(28);
    let n = paths.len() as f64;
    let mut analyses = Vec::new();
    let mut reports = Vec::new();
    let mut sources = Vec::new();
    for (k, path) in paths.iter().enumerate() {
        let volume = read_ct(path)?;
        let span = (0.7 * k as f64 / n, 0.7 * (k + 1) as f64 / n);
        let (analysis, times) =
            analyse_with_bar(&volume, None, seed, &bar, &format!("phase {k}: "), span)
                .with_context(|| format!("phase {k} ({})", path.display()))?;
        let mut report = analysis.report();
        report["source"] = path.display().to_string().into();
        report["timings_s"] = times;
        reports.push(report);
        sources.push(path.display().to_string());
        analyses.push(analysis);
    }
    let options = ModelOptions {
        reference,
        ..Default::default()
    };
    let model = build(&analyses, &options, &mut |stage, fraction| {
        bar.set_message(stage.to_owned());
        bar.set_position(((0.7 + 0.3 * fraction) * 1000.0) as u64);
    })?;
    bar.finish_and_clear();
    crate::airway::write_files(out, &crate::airway::model_files(&model, &sources, reports))?;
    let explained = model.model.explained();
    println!(
        "model: {} phases, {} points, first mode {:.1} % of the variance, generalisation {:.2} mm, {} branches matched, {} dropped; written to {} in {:.1} s",
        paths.len(),
        model.model.points(),
        100.0 * explained.first().copied().unwrap_or(0.0),
        model.report["generalisation_mm"].as_f64().unwrap_or(f64::NAN),
        model.correspondence.matched.len(),
        model.correspondence.dropped.len(),
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
