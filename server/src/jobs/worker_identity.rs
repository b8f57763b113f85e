//! Who holds a lease: `carina@HOST:PID:INSTANCE:worker-N`. A lease names its process, so a process that
//! starts on the same machine can tell a lease whose process is gone (a crash, `kill -9`, a power cut) from one
//! a live neighbour holds, and take the job back at once instead of waiting out the lease. Leases held on other
//! machines, or by a process whose id was reused, still expire on their own.

/// This process's part of its workers' lease names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkerIdentity {
    host: String,
    pid: u32,
    instance: String,
}

impl WorkerIdentity {
    pub fn of_this_process() -> Self {
        Self {
            host: host_name(),
            pid: std::process::id(),
            instance: uuid::Uuid::now_v7().simple().to_string()[20..].to_owned(),
        }
    }

    /// The lease owner of this process's worker `index`.
    pub fn owner(&self, index: usize) -> String {
        format!(
            "carina@{}:{}:{}:worker-{index}",
            self.host, self.pid, self.instance
        )
    }

    fn parse(owner: &str) -> Option<Self> {
        let mut parts = owner.strip_prefix("carina@")?.split(':');
        let host = parts.next()?.to_owned();
        let pid = parts.next()?.parse().ok()?;
        let instance = parts.next()?.to_owned();
        Some(Self {
            host,
            pid,
            instance,
        })
    }

    /// Whether `owner` names a process on this machine that is no longer running. A lease with this process's
    /// id but another instance is an earlier process's (a container restarts its one process under the same
    /// id); any other id is looked up among the machine's processes.
    pub fn outlived(&self, owner: &str) -> bool {
        let Some(other) = Self::parse(owner) else {
            return false;
        };
        if other.host != self.host || other.instance == self.instance {
            return false;
        }
        other.pid == self.pid || !process_exists(other.pid)
    }
}

fn host_name() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let name = name.trim();
    // ':' separates the owner's parts and no host name has one.
    if name.is_empty() || name.contains(':') {
        "unknown-host".into()
    } else {
        name.to_owned()
    }
}

/// Where processes cannot be listed, every other process is taken as alive: its leases then expire as leases.
fn process_exists(pid: u32) -> bool {
    let proc = std::path::Path::new("/proc");
    !proc.join("self").exists() || proc.join(pid.to_string()).exists()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners_name_their_process() {
        let me = WorkerIdentity::of_this_process();
        let owner = me.owner(3);
        assert!(owner.ends_with(":worker-3"), "{owner}");
        assert_eq!(WorkerIdentity::parse(&owner), Some(me.clone()));
        assert!(!me.outlived(&owner), "this process is alive");
        assert!(
            !me.outlived("w"),
            "a name of another form is left to expire"
        );

        let earlier = WorkerIdentity {
            instance: "earlier".into(),
            ..me.clone()
        };
        assert!(
            me.outlived(&earlier.owner(0)),
            "same id, another instance: gone"
        );
        let elsewhere = WorkerIdentity {
            host: "another-host".into(),
            pid: 1,
            instance: "x".into(),
        };
        assert!(
            !me.outlived(&elsewhere.owner(0)),
            "another machine's lease expires on its own"
        );
        if std::path::Path::new("/proc/self").exists() {
            let gone = WorkerIdentity {
                pid: u32::MAX - 1,
                instance: "x".into(),
                ..me.clone()
            };
            assert!(me.outlived(&gone.owner(0)));
            let parent = WorkerIdentity {
                pid: 1,
                instance: "x".into(),
                ..me.clone()
            };
            assert!(!me.outlived(&parent.owner(0)), "process 1 always runs");
        }
    }
}
