//! The `carina` command line: the commands and their flags here, each group's work in its own file.

mod airway;
pub mod demo;
mod dynamics;
mod people;
mod phantom;
mod progress_bar;
mod register;
mod track;

pub use register::frame_range;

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
        /// At most this many video frames (and EM samples over them): a short recording for a quick look.
        #[arg(long)]
        frames: Option<usize>,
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
    /// Register a bronchoscopy video field by field in the evaluation modes of the paper's Fig. 2 (b: EM tip in
    /// the static CT; c: airway deformed to b1(t); d: roll from the image; e: pq-space 6-DoF refinement):
    /// poses.csv and report.json, measured against the truth when the inputs are a phantom's.
    Register {
        #[command(flatten)]
        recording: RecordingArgs,
        /// The last mode to compute: b, c, d or e (each brings the ones before it).
        #[arg(long, default_value = "e")]
        mode: String,
        /// How many fields figure.png shows beside their virtual views in every mode (the paper's Fig. 2); 0 for
        /// none.
        #[arg(long, default_value_t = 4)]
        figure: usize,
    },
    /// Track the bronchoscope's camera through a video by Condensation (the paper's section 2.2): the video
    /// registered as `carina register` does (modes b–e), then fused with the EM tip through AR(2) dynamics (mode
    /// f, beside the product of the densities and an EM-only smoother): poses.csv with each field's spread and
    /// measurements used, modes.csv, report.json and the figures, measured against the truth for a phantom.
    Track {
        #[command(flatten)]
        recording: RecordingArgs,
        /// Learned dynamics (`carina dynamics train`); without them the camera keeps its velocity.
        #[arg(long)]
        dynamics: Option<PathBuf>,
        /// Particles.
        #[arg(long, default_value_t = 5000)]
        particles: usize,
        /// The filter's random seed (the same seed gives the same poses).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// How the sensors' densities combine: sum (the paper's Eq. 2) or product.
        #[arg(long, default_value = "sum")]
        fusion: String,
        /// Also track with the particles outside the model's lumen weighted down (mode f_lumen, beyond the
        /// paper).
        #[arg(long)]
        lumen: bool,
    },
    /// The camera's dynamics (the paper's Eq. 3).
    Dynamics {
        #[command(subcommand)]
        action: DynamicsCommand,
    },
    /// Say what a file is (CT volume formats today) as one JSON object; exit 2 if it cannot be read.
    Inspect { path: PathBuf },
    /// People who can log in.
    User {
        #[command(subcommand)]
        action: people::UserCommand,
    },
    /// API tokens for scripts.
    Token {
        #[command(subcommand)]
        action: people::TokenCommand,
    },
}

/// Where a recording's inputs come from, and which frames to take.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordingArgs {
    /// A phantom's manifest.json (its video, EM log, calibration, fiducials and truth).
    #[arg(long, conflicts_with_all = ["video", "em", "calibration", "registration"])]
    pub manifest: Option<PathBuf>,
    /// The video (with --em, --calibration and --registration, instead of --manifest).
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// The EM tracking log (NDI CSV, PLUS sequence or carina CSV) with the tip and reference tools.
    #[arg(long)]
    pub em: Option<PathBuf>,
    /// The camera calibration (OpenCV YAML or JSON) with the sensor_to_camera transform.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// The fiducials for the EM ↔ CT registration (carina-fiducial-registration JSON).
    #[arg(long)]
    pub registration: Option<PathBuf>,
    /// Register EM to CT without fiducials: the tip's tracked path fitted to the model's centre lines (ICP,
    /// the airway breathing), started from the field generator → CT placement in this JSON file
    /// (`{"fg_to_ct": [[…4], [..], [..], [0, 0, 0, 1]]}`, row by row: a previous registration, or the
    /// generator's known place by the table, within some ten millimetres and degrees).
    #[arg(long)]
    pub centre_lines_from: Option<PathBuf>,
    /// The folder `carina model` wrote (shape_model.json, deformation.bin).
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Frames A..B (B excluded), A.. or one frame N.
    #[arg(long)]
    pub frames: Option<String>,
    /// Every N-th frame of the range.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// The tip sensor's tool name (default: the log's only 5-DoF tool).
    #[arg(long)]
    pub tip_tool: Option<String>,
    /// The reference sensor's tool name (default: the log's only 6-DoF tool).
    #[arg(long)]
    pub reference_tool: Option<String>,
    /// Tracker clock minus video clock, seconds (default: the log and the video start together).
    #[arg(long, allow_hyphen_values = true)]
    pub clock_offset: Option<f64>,
}

#[derive(Debug, Subcommand)]
pub enum DynamicsCommand {
    /// Learn AR(2) dynamics of the camera's 5 DoF by maximum likelihood from trajectories, each a phantom's
    /// manifest.json (its ground truth), a ground-truth frames.csv, a registration's poses.csv, or
    /// phantom:SEED[:PRESET] (the true trajectory of that phantom, computed without rendering it): dynamics.json.
    Train {
        /// The training trajectories (their moments are summed: modular training).
        #[arg(required = true, num_args = 1..)]
        sequences: Vec<PathBuf>,
        /// Trajectories held out of training, on which the learned dynamics' likelihood is measured.
        #[arg(long, num_args = 1..)]
        held_out: Vec<PathBuf>,
        /// Which mode's poses to take from a registration's poses.csv.
        #[arg(long, default_value = "e")]
        mode: String,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The commands that read and write files only, without the configuration, the store or the runtime.
    match &cli.command {
        Command::Inspect { path } => match crate::services::file_summary::inspect(path) {
            Ok(summary) => {
                println!("{summary}");
                return Ok(());
            }
            Err(e) => {
                eprintln!("carina inspect: {e}");
                std::process::exit(2);
            }
        },
        Command::Phantom {
            seed,
            out,
            preset,
            dicom,
            png_frames,
            frames,
        } => phantom::run(*seed, preset, out, *dicom, *png_frames, *frames),
        Command::Airway {
            ct,
            mask,
            label,
            out,
            seed,
        } => {
            use carina_core::segmentation::MaskLabels;
            let which = label.as_deref().map_or(MaskLabels::Any, MaskLabels::Only);
            let result = match (ct, mask, airway::seed_point(seed)) {
                (_, _, Err(e)) => Err(e),
                (Some(ct), None, Ok(seed)) => airway::airway(ct, None, out, seed),
                (None, Some(mask), Ok(seed)) => airway::airway(mask, Some(which), out, seed),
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
            let result =
                airway::seed_point(seed).and_then(|seed| airway::model(cts, out, *reference, seed));
            return exit_on_error("carina model", result);
        }
        Command::Register {
            recording,
            mode,
            figure,
        } => {
            let args = register::RegisterArgs {
                recording: recording.clone(),
                mode: mode.clone(),
                figure_fields: *figure,
            };
            return exit_on_error("carina register", register::register(&args));
        }
        Command::Track {
            recording,
            dynamics,
            particles,
            seed,
            fusion,
            lumen,
        } => {
            let args = track::TrackArgs {
                recording: recording.clone(),
                dynamics: dynamics.clone(),
                particles: *particles,
                seed: *seed,
                fusion: fusion.clone(),
                lumen: *lumen,
            };
            return exit_on_error("carina track", track::track(&args));
        }
        Command::Dynamics {
            action:
                DynamicsCommand::Train {
                    sequences,
                    held_out,
                    mode,
                    out,
                },
        } => {
            return exit_on_error(
                "carina dynamics train",
                dynamics::train(sequences, held_out, mode, out),
            );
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
            | Command::Model { .. }
            | Command::Register { .. }
            | Command::Track { .. }
            | Command::Dynamics { .. } => Ok(()),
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
            Command::User { action } => {
                let (store, _) = open_stores(&config).await?;
                let base = format!("http://{}/", config.bind);
                let done = people::user(store.as_ref(), &action, &base).await;
                store.close().await;
                done
            }
            Command::Token { action } => {
                let (store, _) = open_stores(&config).await?;
                let done = people::token(store.as_ref(), &action).await;
                store.close().await;
                done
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

async fn serve(config: Config, with_demo: bool) -> anyhow::Result<()> {
    let demo_store = if with_demo {
        let dir = tokio::task::block_in_place(|| demo::ensure_generated(&config))?;
        let (store, blobs) = open_stores(&config).await?;
        demo::ensure_ingested(&*store, &blobs, &dir).await?;
        demo::ensure_model_job(&store).await?;
        Some(store)
    } else {
        None
    };
    let app = Application::build(config, Role::Server).await?;
    let addr = app.local_addr().context("no listening address")?;
    let url = format!("http://{addr}/");
    let login = match demo_store {
        Some(store) => {
            // The registration needs the model's files: it is queued once the model job has succeeded.
            demo::track_when_modelled(store.clone(), app.state().wake.clone());
            let login = demo::ensure_demo_user(store.as_ref(), &url).await?;
            demo::ensure_demo_owner(&store).await?;
            Some(login)
        }
        None => None,
    };
    // Tests and scripts read this line to find the port.
    println!("carina listening on {url}");
    if let Some(login) = login {
        println!("Open {url} in a browser; the API is described at {url}api.html. Ctrl-C to stop.");
        println!("{login}");
    }
    app.run_until(shutdown_signal()).await
}

fn exit_on_error(command: &str, result: anyhow::Result<()>) -> anyhow::Result<()> {
    if let Err(e) = result {
        eprintln!("{command}: {e:#}");
        std::process::exit(2);
    }
    Ok(())
}
