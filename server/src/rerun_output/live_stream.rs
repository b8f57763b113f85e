//! A running tracking job's recording streamed live to the Rerun viewer: each job serves its own gRPC endpoint
//! (Rerun's message proxy, `rerun+http://HOST:PORT/proxy`) on a port of the configured range while it runs, and
//! lets it go a while after it ends (`rerun_live_linger_seconds`), so that a viewer that connects as the job
//! finishes is still shown all of it. Browsers may read it only from carina's own pages (its CORS origins are
//! carina's).

use std::collections::BTreeSet;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rerun::grpc_server::GrpcServerSink;
use rerun::log::ChunkBatcherConfig;
use rerun::sink::{LogSink, SinkFlushError};

use crate::config::Config;

/// The ports this process may serve live streams on, and which of them its jobs hold.
#[derive(Debug)]
pub struct LiveStreams {
    bind: IpAddr,
    ports: std::ops::RangeInclusive<u16>,
    memory_limit_bytes: u64,
    origins: Vec<String>,
    linger: Duration,
    taken: Mutex<BTreeSet<u16>>,
}

/// One job's stream: its server and the port it holds, kept for the linger once the job lets it go.
pub struct LivePort {
    pool: Arc<LiveStreams>,
    port: u16,
    server: Option<Arc<GrpcServerSink>>,
}

impl LivePort {
    pub fn port(&self) -> u16 {
        self.port
    }

    /// A sink for the job's recording stream that sends to this server.
    pub fn sink(&self) -> Box<dyn LogSink> {
        Box::new(LiveSink(self.server.clone()))
    }
}

impl Drop for LivePort {
    fn drop(&mut self) {
        let (pool, port, server) = (self.pool.clone(), self.port, self.server.take());
        let release = move || {
            // The last holder of the server: dropping it flushes and stops it.
            drop(server);
            if let Ok(mut taken) = pool.taken.lock() {
                taken.remove(&port);
            }
        };
        let linger = self.pool.linger;
        if linger.is_zero() {
            release();
        } else {
            let spawned = std::thread::Builder::new()
                .name(format!("rerun-live-{port}"))
                .spawn(move || {
                    std::thread::sleep(linger);
                    release();
                });
            if let Err(e) = spawned {
                tracing::warn!("the live stream on port {port} ends now: {e}");
            }
        }
    }
}

/// Sends to a job's server, which outlives the recording stream by the linger.
struct LiveSink(Option<Arc<GrpcServerSink>>);

impl LogSink for LiveSink {
    fn send(&self, msg: rerun::log::LogMsg) {
        if let Some(server) = &self.0 {
            server.send(msg);
        }
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), SinkFlushError> {
        match &self.0 {
            Some(server) => server.flush_blocking(timeout),
            None => Ok(()),
        }
    }

    fn default_batcher_config(&self) -> ChunkBatcherConfig {
        ChunkBatcherConfig::LOW_LATENCY
    }
}

/// carina's own origins: each host it answers to at its `port` (http, and https behind TLS), and those the
/// configuration adds.
pub fn own_origins(config: &Config, port: u16) -> Vec<String> {
    let schemes: &[&str] = if config.secure_cookies {
        &["https", "http"]
    } else {
        &["http"]
    };
    let mut origins = Vec::new();
    for host in &config.allowed_hosts {
        let host = if host.contains(':') {
            format!("[{host}]")
        } else {
            host.clone()
        };
        for scheme in schemes {
            origins.push(format!("{scheme}://{host}:{port}"));
        }
    }
    origins.extend(config.allowed_origins.iter().cloned());
    origins
}

impl LiveStreams {
    /// The configured range, or none when `rerun_live_port` is 0 (live streams off); `served_port` is the port
    /// carina's pages are served on.
    pub fn of_config(config: &Config, served_port: u16) -> Option<Arc<Self>> {
        let first = config.rerun_live_port;
        if first == 0 || config.rerun_live_ports == 0 {
            return None;
        }
        let last = first.saturating_add(config.rerun_live_ports - 1);
        Some(Arc::new(Self {
            bind: config.rerun_live_bind,
            ports: first..=last,
            memory_limit_bytes: config.rerun_live_memory_mib.saturating_mul(1024 * 1024),
            origins: own_origins(config, served_port),
            linger: Duration::from_secs_f64(config.rerun_live_linger_seconds),
            taken: Mutex::new(BTreeSet::new()),
        }))
    }

    /// A gRPC server for one recording on the first port of the range that is free (not held by another job
    /// here, and not bound by another program); none when all are taken.
    pub fn open(self: &Arc<Self>) -> Option<LivePort> {
        let mut taken = self.taken.lock().ok()?;
        let port = self
            .ports
            .clone()
            .find(|p| !taken.contains(p) && std::net::TcpListener::bind((self.bind, *p)).is_ok())?;
        let ip = match self.bind {
            IpAddr::V6(v6) => format!("[{v6}]"),
            IpAddr::V4(v4) => v4.to_string(),
        };
        let options = rerun::ServerOptions {
            // A viewer that connects late is shown the job from its start.
            playback_behavior: rerun::PlaybackBehavior::OldestFirst,
            memory_limit: rerun::MemoryLimit::from_bytes(self.memory_limit_bytes),
            cors_allowed_origins: self.origins.clone(),
        };
        let sink = GrpcServerSink::new(&ip, port, options).ok()?;
        taken.insert(port);
        Some(LivePort {
            pool: self.clone(),
            port,
            server: Some(Arc::new(sink)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bindable(port: u16) -> bool {
        std::net::TcpListener::bind(("127.0.0.1", port)).is_ok()
    }

    #[test]
    fn jobs_take_distinct_ports_and_give_them_back() {
        // Three ports in a row that no one holds, the first then taken by "another program" (this listener).
        let (listener, busy) = (20000..60000u16)
            .step_by(101)
            .find_map(|p| {
                let held = std::net::TcpListener::bind(("127.0.0.1", p)).ok()?;
                (bindable(p + 1) && bindable(p + 2)).then_some((held, p))
            })
            .unwrap();
        let config = Config {
            rerun_live_port: busy,
            rerun_live_ports: 3,
            rerun_live_linger_seconds: 0.0,
            ..Config::default()
        };
        let pool = LiveStreams::of_config(&config, 8080).unwrap();
        // The first port is another program's: it is passed over.
        let a = pool.open().unwrap();
        assert_ne!(a.port(), busy);
        let b = pool.open().unwrap();
        assert_ne!(a.port(), b.port());
        let held = a.port();
        drop(a);
        assert!(!pool.taken.lock().unwrap().contains(&held));
        // Its server lets the port go as its thread ends.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while !bindable(held) {
            assert!(
                std::time::Instant::now() < deadline,
                "port {held} is still bound"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        // All three taken (one by another program): no stream, rather than a clash.
        let _c = pool.open().unwrap();
        assert!(pool.open().is_none());
        let off = Config {
            rerun_live_port: 0,
            ..Config::default()
        };
        assert!(LiveStreams::of_config(&off, 8080).is_none());
        drop(listener);
    }

    #[test]
    fn the_origins_are_carinas_own() {
        let config = Config {
            allowed_hosts: vec!["localhost".into(), "::1".into()],
            allowed_origins: vec!["https://carina.lab.example".into()],
            ..Config::default()
        };
        assert_eq!(
            own_origins(&config, 8123),
            [
                "http://localhost:8123",
                "http://[::1]:8123",
                "https://carina.lab.example"
            ]
        );
    }
}
