//! The real `carina` binary as a process of its own (`serve` or `worker`), to be killed with SIGKILL where a
//! test needs a crash, and started again on the same database and blob store.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

pub struct CarinaProcess {
    child: Child,
    /// `http://127.0.0.1:<port>` for a server; empty for a worker.
    pub base: String,
}

impl CarinaProcess {
    /// Starts `carina <role>` on `data_dir` (and `database_url`, else the SQLite database there), with short
    /// leases so that a killed worker's job is taken over quickly, and `env` on top.
    pub fn start(
        role: &str,
        data_dir: &Path,
        database_url: Option<&str>,
        env: &[(&str, String)],
    ) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_carina"));
        command
            .arg(role)
            .env("CARINA_DATA_DIR", data_dir)
            .env("CARINA_BIND", "127.0.0.1:0")
            .env("CARINA_WORKERS", "1")
            .env("CARINA_LEASE_SECONDS", "1.5")
            .env("CARINA_HEARTBEAT_SECONDS", "0.2")
            .env("CARINA_POLL_SECONDS", "0.1")
            .env("CARINA_LOG_FILTER", "warn")
            .env_remove("CARINA_CONFIG")
            .env_remove("CARINA_DATABASE_URL")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(url) = database_url {
            command.env("CARINA_DATABASE_URL", url);
        }
        for (key, value) in env {
            command.env(key, value);
        }
        let mut child = command.spawn().expect("carina starts");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let base = match role {
            "worker" => {
                assert!(
                    line.starts_with("carina worker running"),
                    "unexpected first line {line:?}"
                );
                String::new()
            }
            _ => line
                .trim()
                .strip_prefix("carina listening on ")
                .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
                .trim_end_matches('/')
                .to_owned(),
        };
        Self { child, base }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL: no shutdown, no flush, as a crash or the kernel's OOM killer would stop it.
    pub fn kill_9(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for CarinaProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
