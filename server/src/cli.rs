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
            Command::Inspect { .. } => Ok(()),
            Command::Bench(BenchCommand::Queue { jobs, threads }) => {
                crate::bench::queue(&config, jobs, threads).await
            }
            Command::Bench(BenchCommand::Formats { slices, dir }) => {
                let dir = dir.unwrap_or_else(crate::bench::default_dir);
                tokio::task::block_in_place(|| crate::bench::formats(&dir, slices))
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
