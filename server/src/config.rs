//! Configuration: built-in defaults, then a TOML file, then `CARINA_*` environment variables, then the
//! command line. The defaults need nothing: a data directory `./carina-data` holding an SQLite database and
//! the blob store, bound to 127.0.0.1:8080.

use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use serde::{Deserialize, Serialize};

#[derive(Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Where the embedded database and the local blob store live.
    pub data_dir: PathBuf,
    /// `sqlite://…` or `postgres://…`; empty means `sqlite://<data_dir>/carina.db`.
    pub database_url: String,
    /// Where file content goes: empty means `<data_dir>/blobs` on the local disk.
    pub blob_dir: String,
    /// An S3-compatible bucket for file content instead of `blob_dir`, `s3://bucket[/prefix]`: the store that
    /// several servers and workers share. Credentials come from `AWS_ACCESS_KEY_ID` and
    /// `AWS_SECRET_ACCESS_KEY` (or the machine's role), never from this file.
    pub blob_url: String,
    /// The S3 service's address where it is not AWS's (MinIO, Ceph, a test server), e.g. `http://10.0.0.5:9000`;
    /// empty means `AWS_ENDPOINT` or AWS itself.
    pub s3_endpoint: String,
    /// The bucket's region; empty means `AWS_REGION` or `us-east-1`.
    pub s3_region: String,
    /// Speak plain HTTP to `s3_endpoint` (a service on the same trusted network only).
    pub s3_allow_http: bool,
    pub bind: SocketAddr,
    /// Worker threads for CPU-bound jobs; 0 means one per core.
    pub workers: usize,
    /// Whether `carina serve` runs jobs too; off, it is an API server only and `carina worker` processes on the
    /// same database run every job.
    pub serve_jobs: bool,
    /// Cores the workers share; 0 means every core of the machine. Each worker runs a job's parallel parts on a
    /// pool of its own of `cores / workers` threads (at least one), so that the workers together never ask for
    /// more threads than there are cores.
    pub cores: usize,
    /// Largest accepted upload, in bytes.
    pub max_upload_bytes: u64,
    /// Memory for decoded assets kept between requests (CT volumes for slices, frame tables, EM logs), in MiB;
    /// the least used go first once it is full.
    pub decode_cache_mib: u64,
    /// Memory for decoded video frames kept between requests, in MiB: frames are decoded a second's run at a
    /// time, so that a reviewer stepping through a video is served from memory; the least used runs go first.
    pub frame_cache_mib: u64,
    /// How long a claimed job stays a worker's without a heartbeat.
    pub lease_seconds: f64,
    /// How often a running job renews its lease, persists its progress and looks for a cancellation (a
    /// cancelled job stops within this and a stage's check, well under a second).
    pub heartbeat_seconds: f64,
    /// How often an idle worker looks for queued jobs submitted by other processes.
    pub poll_seconds: f64,
    /// How many times a job is started before a lost lease fails it for good.
    pub max_attempts: u32,
    /// `human` or `json`.
    pub log_format: LogFormat,
    /// A `tracing` filter such as `info` or `carina=debug,tower_http=info`.
    pub log_filter: String,
    /// Serve the browser pages from this folder instead of the copy built into the binary (development).
    pub static_dir: Option<PathBuf>,
    /// Call `fsync` on blobs before an upload is acknowledged, so that a power cut loses nothing acknowledged.
    pub fsync: bool,
    /// The host names carina answers to (the `Host` header, port aside). A request naming any other host is
    /// refused, so that a page whose name was rebound to this machine's address cannot read through it.
    pub allowed_hosts: Vec<String>,
    /// Origins besides carina's own (`scheme://host[:port]`) whose pages may change data, e.g. the address a
    /// reverse proxy serves carina under.
    pub allowed_origins: Vec<String>,
    /// How long a client has to send a request's headers, and how long an idle kept-alive connection stays open.
    pub header_read_timeout_seconds: f64,
    /// How long a request body may go without sending anything (an upload stalled this long is dropped).
    pub body_idle_timeout_seconds: f64,
    /// Connections served at once; past this, new ones wait in the listen queue.
    pub max_connections: usize,
    /// How long a log-in lasts.
    pub session_hours: f64,
    /// Mark the session cookie `Secure` (sent over HTTPS only): set it when carina is served behind TLS.
    pub secure_cookies: bool,
    /// The first port a running tracking job streams its Rerun recording on (gRPC, on `rerun_live_bind`);
    /// 0 turns live streams off.
    pub rerun_live_port: u16,
    /// The address the live streams listen on. Rerun's stream has no log-in of its own, so it is the loopback
    /// address unless a lab chooses to let other machines watch (and shields the ports itself).
    pub rerun_live_bind: std::net::IpAddr,
    /// How many ports from `rerun_live_port` on: as many tracking jobs stream at once.
    pub rerun_live_ports: u16,
    /// How much of a live stream each job's server keeps for viewers that connect late (MiB).
    pub rerun_live_memory_mib: u64,
    /// How often the server deletes the blobs no asset refers to (hours; 0: never, leaving it to `carina gc`).
    pub gc_interval_hours: f64,
    /// How old an unreferenced blob must be before it is deleted (hours): an upload's blob is stored a moment
    /// before its asset is.
    pub gc_grace_hours: f64,
    /// How long a job's live stream is still served once the job has finished with it, for viewers that connect
    /// as it ends (s).
    pub rerun_live_linger_seconds: f64,
    /// De-identify DICOM CT on ingest (the PS3.15 basic profile with the options below). Off only where every
    /// scan has been de-identified before it reaches carina.
    pub deidentify_dicom: bool,
    /// What the profile keeps: `retain_uids`, `retain_device_identity`, `retain_institution_identity`,
    /// `retain_patient_characteristics` (true or false) and `dates` (`remove`, `shift` or `keep`).
    pub deidentification: carina_core::deidentification::ProfileOptions,
    /// Keep the file as it was uploaded beside its de-identified asset (for administrators only).
    pub keep_dicom_originals: bool,
    /// Most bytes of live assets a project may hold (0: no limit).
    pub project_quota_bytes: u64,
    /// Most bytes of live assets one person may have uploaded (0: no limit).
    pub user_quota_bytes: u64,
    /// Virtual views (`render.png`) one person may ask for per second, in bursts of up to twice as many (0: no
    /// limit).
    pub render_requests_per_second: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Human,
    Json,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("./carina-data"),
            database_url: String::new(),
            blob_dir: String::new(),
            blob_url: String::new(),
            s3_endpoint: String::new(),
            s3_region: String::new(),
            s3_allow_http: false,
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            workers: 0,
            serve_jobs: true,
            cores: 0,
            max_upload_bytes: 64 * 1024 * 1024 * 1024,
            decode_cache_mib: 2048,
            frame_cache_mib: 512,
            lease_seconds: 30.0,
            heartbeat_seconds: 0.5,
            poll_seconds: 1.0,
            max_attempts: 3,
            log_format: LogFormat::Human,
            log_filter: "info".into(),
            static_dir: None,
            fsync: true,
            allowed_hosts: vec!["localhost".into(), "127.0.0.1".into(), "::1".into()],
            allowed_origins: Vec::new(),
            header_read_timeout_seconds: 10.0,
            body_idle_timeout_seconds: 60.0,
            max_connections: 512,
            session_hours: 12.0,
            secure_cookies: false,
            rerun_live_port: 9877,
            rerun_live_bind: std::net::IpAddr::from([127, 0, 0, 1]),
            rerun_live_ports: 8,
            rerun_live_memory_mib: 256,
            rerun_live_linger_seconds: 30.0,
            gc_interval_hours: 24.0,
            gc_grace_hours: 1.0,
            deidentify_dicom: true,
            deidentification: Default::default(),
            keep_dicom_originals: false,
            project_quota_bytes: 0,
            user_quota_bytes: 0,
            render_requests_per_second: 60.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("configuration: {0}")]
    Figment(Box<figment::Error>),
    #[error("configuration: {field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

/// Values given on the command line; each overrides the file and the environment.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Overrides {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data_dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub database_url: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bind: Option<SocketAddr>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workers: Option<usize>,
}

impl Config {
    const KEYS: [&'static str; 42] = [
        "data_dir",
        "database_url",
        "blob_dir",
        "blob_url",
        "s3_endpoint",
        "s3_region",
        "s3_allow_http",
        "bind",
        "workers",
        "serve_jobs",
        "cores",
        "max_upload_bytes",
        "decode_cache_mib",
        "frame_cache_mib",
        "lease_seconds",
        "heartbeat_seconds",
        "poll_seconds",
        "max_attempts",
        "log_format",
        "log_filter",
        "static_dir",
        "fsync",
        "allowed_hosts",
        "allowed_origins",
        "header_read_timeout_seconds",
        "body_idle_timeout_seconds",
        "max_connections",
        "session_hours",
        "secure_cookies",
        "rerun_live_port",
        "rerun_live_bind",
        "rerun_live_ports",
        "rerun_live_memory_mib",
        "rerun_live_linger_seconds",
        "gc_interval_hours",
        "gc_grace_hours",
        "deidentify_dicom",
        "deidentification",
        "keep_dicom_originals",
        "project_quota_bytes",
        "user_quota_bytes",
        "render_requests_per_second",
    ];

    /// `CARINA_*` variables in the environment that name no setting, so that a typo can be reported.
    pub fn unknown_environment() -> Vec<String> {
        let known: Vec<String> = Self::KEYS
            .iter()
            .map(|k| format!("CARINA_{}", k.to_ascii_uppercase()))
            .collect();
        let tools = [
            "CARINA_CONFIG",
            "CARINA_TEST_DATABASE_URL",
            "CARINA_TEST_MOTO",
            "CARINA_BIN",
        ];
        std::env::vars()
            .map(|(k, _)| k)
            .filter(|k| {
                k.starts_with("CARINA_") && !known.contains(k) && !tools.contains(&k.as_str())
            })
            .collect()
    }

    /// Loads the layers in order. `file` is the `--config` path; without it `./carina.toml` is read if present.
    pub fn load(file: Option<&Path>, overrides: &Overrides) -> Result<Self, ConfigError> {
        let mut figment = Figment::from(Serialized::defaults(Config::default()));
        match file {
            Some(path) => {
                if !path.exists() {
                    return Err(ConfigError::Invalid {
                        field: "--config",
                        reason: format!("{} does not exist", path.display()),
                    });
                }
                figment = figment.merge(Toml::file_exact(path));
            }
            None => figment = figment.merge(Toml::file("carina.toml")),
        }
        let config: Config = figment
            // Only the keys of this struct: other programs (test harnesses, wrappers) use CARINA_* names too.
            .merge(Env::prefixed("CARINA_").only(&Self::KEYS))
            .merge(Serialized::defaults(overrides))
            .extract()
            .map_err(|e| ConfigError::Figment(Box::new(e)))?;
        config.validate()?;
        Ok(config)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |field, reason: &str| {
            Err(ConfigError::Invalid {
                field,
                reason: reason.into(),
            })
        };
        if !(self.lease_seconds > 0.0 && self.lease_seconds.is_finite()) {
            return invalid("lease_seconds", "must be a positive number");
        }
        if !(self.heartbeat_seconds > 0.0 && self.heartbeat_seconds < self.lease_seconds) {
            return invalid(
                "heartbeat_seconds",
                "must be positive and shorter than lease_seconds",
            );
        }
        if !(self.poll_seconds > 0.0 && self.poll_seconds.is_finite()) {
            return invalid("poll_seconds", "must be a positive number");
        }
        if self.max_attempts == 0 {
            return invalid("max_attempts", "must be at least 1");
        }
        for (field, seconds) in [
            (
                "header_read_timeout_seconds",
                self.header_read_timeout_seconds,
            ),
            ("body_idle_timeout_seconds", self.body_idle_timeout_seconds),
            ("session_hours", self.session_hours),
        ] {
            if !(seconds > 0.0 && seconds.is_finite()) {
                return invalid(field, "must be a positive number");
            }
        }
        for (field, hours) in [
            ("gc_interval_hours", self.gc_interval_hours),
            ("gc_grace_hours", self.gc_grace_hours),
        ] {
            if !(hours >= 0.0 && hours.is_finite()) {
                return invalid(field, "must be a number of hours, 0 or more");
            }
        }
        if !(self.rerun_live_linger_seconds >= 0.0 && self.rerun_live_linger_seconds.is_finite()) {
            return invalid(
                "rerun_live_linger_seconds",
                "must be a number of seconds, 0 or more",
            );
        }
        if u32::from(self.rerun_live_port) + u32::from(self.rerun_live_ports) > 65536 {
            return invalid("rerun_live_ports", "runs past port 65535");
        }
        if !(self.render_requests_per_second >= 0.0 && self.render_requests_per_second.is_finite())
        {
            return invalid("render_requests_per_second", "must be a number, 0 or more");
        }
        if !self.blob_url.is_empty() {
            let bucket = self
                .blob_url
                .strip_prefix("s3://")
                .and_then(|rest| rest.split('/').next())
                .unwrap_or("");
            if bucket.is_empty() {
                return invalid("blob_url", "must be s3://bucket or s3://bucket/prefix");
            }
            if !self.blob_dir.is_empty() {
                return invalid("blob_url", "give blob_url or blob_dir, not both");
            }
        }
        let endpoint_ok = self.s3_endpoint.is_empty()
            || self.s3_endpoint.starts_with("https://")
            || self.s3_endpoint.starts_with("http://");
        if !endpoint_ok {
            return invalid("s3_endpoint", "must be an http:// or https:// address");
        }
        if self.max_connections == 0 {
            return invalid("max_connections", "must be at least 1");
        }
        if self.allowed_hosts.is_empty() {
            return invalid("allowed_hosts", "must name at least one host");
        }
        for host in &self.allowed_hosts {
            if host.is_empty()
                || host.contains([':', '/']) && host.parse::<std::net::Ipv6Addr>().is_err()
            {
                return Err(ConfigError::Invalid {
                    field: "allowed_hosts",
                    reason: format!(
                        "{host:?} is not a host name (give names without scheme or port)"
                    ),
                });
            }
        }
        for origin in &self.allowed_origins {
            if crate::api::origin::Origin::parse(origin).is_none() {
                return Err(ConfigError::Invalid {
                    field: "allowed_origins",
                    reason: format!(
                        "{origin:?} is not an origin such as https://carina.lab.example"
                    ),
                });
            }
        }
        let url = self.database_url();
        if !(url.starts_with("sqlite:")
            || url.starts_with("postgres:")
            || url.starts_with("postgresql:"))
        {
            return invalid("database_url", "must start with sqlite: or postgres:");
        }
        Ok(())
    }

    pub fn database_url(&self) -> String {
        if self.database_url.is_empty() {
            format!(
                "sqlite://{}?mode=rwc",
                self.data_dir.join("carina.db").display()
            )
        } else {
            self.database_url.clone()
        }
    }

    pub fn blob_dir(&self) -> PathBuf {
        if self.blob_dir.is_empty() {
            self.data_dir.join("blobs")
        } else {
            PathBuf::from(&self.blob_dir)
        }
    }

    /// Where the blob store lives: the bucket of `blob_url`, else the local folder.
    pub fn blob_location(&self) -> crate::store::BlobLocation {
        let given = |s: &str| (!s.is_empty()).then(|| s.to_owned());
        if self.blob_url.is_empty() {
            crate::store::BlobLocation::Local {
                root: self.blob_dir(),
                fsync: self.fsync,
            }
        } else {
            crate::store::BlobLocation::S3(crate::store::S3Location {
                url: self.blob_url.clone(),
                endpoint: given(&self.s3_endpoint),
                region: given(&self.s3_region),
                allow_http: self.s3_allow_http,
            })
        }
    }

    pub fn worker_threads(&self) -> usize {
        if self.workers == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.workers
        }
    }

    /// Threads of each worker's pool for a job's parallel parts.
    pub fn cores_per_worker(&self) -> usize {
        let cores = if self.cores == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.cores
        };
        (cores / self.worker_threads()).max(1)
    }

    pub fn lease(&self) -> Duration {
        Duration::from_secs_f64(self.lease_seconds)
    }
    pub fn heartbeat(&self) -> Duration {
        Duration::from_secs_f64(self.heartbeat_seconds)
    }
    pub fn poll(&self) -> Duration {
        Duration::from_secs_f64(self.poll_seconds)
    }
    pub fn header_read_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.header_read_timeout_seconds)
    }
    pub fn session_ms(&self) -> i64 {
        (self.session_hours * 3_600_000.0) as i64
    }
    pub fn body_idle_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.body_idle_timeout_seconds)
    }
}

/// A database URL with its password replaced, fit for logs.
pub fn redact_url(raw: &str) -> String {
    match url::Url::parse(raw) {
        Ok(mut url) if url.password().is_some() => {
            let _ = url.set_password(Some("***"));
            url.to_string()
        }
        Ok(url) => url.to_string(),
        Err(_) => "<unparseable url>".into(),
    }
}

impl fmt::Debug for Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Config")
            .field("data_dir", &self.data_dir)
            .field("database_url", &redact_url(&self.database_url()))
            .field("blob_dir", &self.blob_dir())
            .field("bind", &self.bind)
            .field("workers", &self.worker_threads())
            .field("cores_per_worker", &self.cores_per_worker())
            .field("max_upload_bytes", &self.max_upload_bytes)
            .field("decode_cache_mib", &self.decode_cache_mib)
            .field("frame_cache_mib", &self.frame_cache_mib)
            .field("lease_seconds", &self.lease_seconds)
            .field("heartbeat_seconds", &self.heartbeat_seconds)
            .field("log_format", &self.log_format)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
// figment's Jail API returns its own (large) error type; that is its signature, not ours.
#[allow(clippy::result_large_err)]
mod tests {
    use super::*;

    #[test]
    fn passwords_never_reach_the_logs() {
        let shown = redact_url("postgres://carina:s3cret@db.lab:5432/carina");
        assert!(!shown.contains("s3cret"), "{shown}");
        assert!(shown.contains("carina:***@db.lab"));
        let config = Config {
            database_url: "postgres://u:hunter2@h/db".into(),
            ..Config::default()
        };
        assert!(!format!("{config:?}").contains("hunter2"));
    }

    #[test]
    fn defaults_need_nothing() {
        let config = Config::default();
        assert!(config.validate().is_ok());
        assert!(config
            .database_url()
            .starts_with("sqlite://./carina-data/carina.db"));
        assert_eq!(config.blob_dir(), PathBuf::from("./carina-data/blobs"));
        assert_eq!(config.bind.to_string(), "127.0.0.1:8080");
        assert!(config.worker_threads() >= 1);
    }

    #[test]
    fn file_then_environment_then_flags() {
        figment::Jail::expect_with(|jail| {
            jail.create_file(
                "lab.toml",
                "bind = \"127.0.0.1:9000\"\nworkers = 3\nlease_seconds = 10\n",
            )?;
            jail.set_env("CARINA_WORKERS", "5");
            let config = Config::load(Some(Path::new("lab.toml")), &Overrides::default()).unwrap();
            assert_eq!(config.bind.port(), 9000);
            assert_eq!(config.workers, 5);
            assert_eq!(config.lease_seconds, 10.0);
            let flags = Overrides {
                workers: Some(7),
                ..Overrides::default()
            };
            let config = Config::load(Some(Path::new("lab.toml")), &flags).unwrap();
            assert_eq!(config.workers, 7);
            Ok(())
        });
    }

    #[test]
    fn foreign_environment_variables_are_left_alone() {
        figment::Jail::expect_with(|jail| {
            jail.set_env("CARINA_BIN", "/usr/local/bin/carina");
            jail.set_env("CARINA_WROKERS", "9");
            let config = Config::load(None, &Overrides::default()).unwrap();
            assert_eq!(config.workers, 0);
            assert_eq!(
                Config::unknown_environment(),
                vec!["CARINA_WROKERS".to_owned()]
            );
            Ok(())
        });
    }

    #[test]
    fn bad_values_name_their_field() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("bad.toml", "heartbeat_seconds = 60\n")?;
            let err = Config::load(Some(Path::new("bad.toml")), &Overrides::default()).unwrap_err();
            assert!(err.to_string().contains("heartbeat_seconds"), "{err}");
            jail.create_file("typo.toml", "wrokers = 2\n")?;
            let err =
                Config::load(Some(Path::new("typo.toml")), &Overrides::default()).unwrap_err();
            assert!(err.to_string().contains("wrokers"), "{err}");
            Ok(())
        });
    }
}
