//! `carina-bench`: carina's benchmarks, each against a named peer in the same run, printed as JSON. Kept out of
//! the server's binary: it writes large scratch files, starts servers and installs Python peers with pip.
//!
//!     cargo run --release -p carina-bench -- airway|render|register|views|formats|upload|queue [FLAGS]

mod airway;
mod formats;
mod queue;
mod registration;
mod render;
mod review_load;
mod support;
mod tracking;
mod upload;
mod views;

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "carina-bench",
    about = "carina's benchmarks against named peers"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Stream a large upload through the carina server and compare with `cp` on the same disk; reports peak RSS.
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
    /// Airway stages (segmentation, skeleton, mesh) on the paper phantom, a 512 × 512 × 400 volume and a mask
    /// shaped like real ones, against scikit-image and VTK (bench/airway_peers.py installs them with pip).
    Airway {
        #[command(flatten)]
        timing: Timing,
        /// Only the case whose name starts with this (`paper`, `512` or `real`).
        #[arg(long)]
        only: Option<String>,
    },
    /// Virtual bronchoscopy (depth and normals) on the paper phantom's airway mesh at 128² and 256², against
    /// Embree through Open3D's RaycastingScene on the same rays (bench/render_peers.py installs open3d-cpu).
    Render {
        #[command(flatten)]
        timing: Timing,
    },
    /// pq-space registration of single video fields of the demo phantom, stage by stage: field, shading, roll,
    /// 6-DoF refinement, with the renders each takes.
    Register {
        #[arg(long)]
        dir: Option<PathBuf>,
        /// How many fields are registered.
        #[arg(long, default_value_t = 6)]
        fields: usize,
    },
    /// Camera tracking end to end on the demo phantom (registration and Condensation, every field): fields per
    /// second and each stage's time; the filter's step at 100, 1 000 and 10 000 particles.
    Track {
        #[arg(long)]
        dir: Option<PathBuf>,
        /// The phantom's length in frames (the first 40 are not tracked).
        #[arg(long, default_value_t = 240)]
        frames: usize,
    },
    /// The virtual view at a registration job's stored poses through the server (`render.png`, what the review's
    /// roll correction calls as a reviewer drags): median and p99 latency at random fields and rolls.
    Views {
        #[arg(long)]
        dir: Option<PathBuf>,
        #[arg(long, default_value_t = 300)]
        requests: usize,
        /// Image width (the height follows the calibration's aspect).
        #[arg(long, default_value_t = 256)]
        width: usize,
    },
    /// Job claim + complete throughput with several worker threads, on the database of CARINA_DATABASE_URL
    /// (default: a SQLite file in a temporary folder).
    Queue {
        #[arg(long, default_value_t = 2000)]
        jobs: u64,
        #[arg(long, default_value_t = 4)]
        threads: usize,
    },
    /// Reviewers at once against a real server for a fixed time: poses paged, fields labelled and relabelled;
    /// p50/p99 per kind of request, and every acknowledged label checked stored once. On CARINA_DATABASE_URL.
    Review {
        #[arg(long, default_value_t = 50)]
        reviewers: usize,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Frames of the tracked video the reviewers label.
        #[arg(long, default_value_t = 2000)]
        frames: usize,
    },
    /// The carina server, configured from CARINA_* variables: what `upload` and `formats` measure.
    #[command(hide = true)]
    Serve,
}

/// Where scratch files go, how many timed runs count, and whether the peers run too.
#[derive(Debug, clap::Args)]
struct Timing {
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Each measure is taken this many times, carina and peers alike; the best run counts.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Time carina only (no Python peers).
    #[arg(long)]
    no_peers: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // A --dir that does not exist yet is made, so that a scratch folder can be named before it is there.
    let dir = |d: Option<PathBuf>| -> anyhow::Result<PathBuf> {
        let d = d.unwrap_or_else(std::env::temp_dir);
        std::fs::create_dir_all(&d).with_context(|| format!("--dir {}", d.display()))?;
        Ok(d)
    };
    match cli.command {
        Command::Upload { size_mib, dir: d } => upload::upload(&dir(d)?, size_mib),
        Command::Formats { slices, dir: d } => formats::formats(&dir(d)?, slices),
        Command::Airway { timing, only } => airway::airway(
            &dir(timing.dir)?,
            &airway::AirwayBench {
                runs: timing.runs.max(1),
                peers: !timing.no_peers,
                only,
            },
        ),
        Command::Render { timing } => {
            render::render(&dir(timing.dir)?, timing.runs.max(1), !timing.no_peers)
        }
        Command::Register { dir: d, fields } => registration::register(&dir(d)?, fields),
        Command::Track { dir: d, frames } => tracking::track(&dir(d)?, frames),
        Command::Views {
            dir: d,
            requests,
            width,
        } => views::views(&dir(d)?, requests, width),
        Command::Queue { jobs, threads } => {
            let scratch = tempfile::tempdir()?;
            let mut config =
                carina::config::Config::load(None, &carina::config::Overrides::default())?;
            if std::env::var_os("CARINA_DATA_DIR").is_none() {
                config.data_dir = scratch.path().to_owned();
            }
            runtime()?.block_on(queue::queue(&config, jobs, threads))
        }
        Command::Review {
            reviewers,
            seconds,
            frames,
        } => {
            let scratch = tempfile::tempdir()?;
            let mut config =
                carina::config::Config::load(None, &carina::config::Overrides::default())?;
            if std::env::var_os("CARINA_DATA_DIR").is_none() {
                config.data_dir = scratch.path().to_owned();
            }
            config.bind = "127.0.0.1:0".parse()?;
            config.log_filter = "warn".into();
            runtime()?.block_on(review_load::review(
                config,
                &review_load::ReviewLoad {
                    reviewers,
                    seconds,
                    frames: frames.max(30),
                },
            ))
        }
        Command::Serve => {
            let config = carina::config::Config::load(None, &carina::config::Overrides::default())?;
            carina::telemetry::init_logging(config.log_format, &config.log_filter);
            runtime()?.block_on(async move {
                let app =
                    carina::app::Application::build(config, carina::app::Role::Server).await?;
                let addr = app.local_addr().context("no listening address")?;
                // The benchmarks read this line to find the port.
                println!("carina listening on http://{addr}/");
                app.run_until(carina::app::shutdown_signal()).await
            })
        }
    }
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}
