//! One host's part of a run (`--host operator|base`): its processes, the bridge that
//! joins its iceoryx2 domain to the other host's over Zenoh, and what it sees of the
//! other host's processes (their liveliness tokens, through the bridge's LinkStatus).

use crate::args::LaunchArgs;
use crate::children::LaunchError;
use crate::prepare::Prepared;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::hosts::{Place, Split, SplitError};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{ipc, keep_running, Inbox, Node};
use cdhrm_shared::{LinkStatus, ProcessKind};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tracing::info;

/// How long one host's part waits for the other's: the link, then each of the other
/// host's processes it starts after (a person may start the second part by hand).
pub const REMOTE_WAIT: Duration = Duration::from_secs(120);

/// The split of this run, if it is one host's part of it (checked in `prepare`).
pub fn split(args: &LaunchArgs) -> Option<Result<Split, SplitError>> {
    let host = args.host?;
    Some(match &args.local {
        Some(names) => Split::parse(host, names),
        None => Ok(Split::default_for(host)),
    })
}

/// Whether `kind` runs here (always, on one host).
pub fn is_local(split: Option<&Split>, kind: ProcessKind) -> bool {
    split.is_none_or(|s| s.is_local(Place::Process(kind)))
}

/// Start `cdhrm-bridge` for this host's part, its log `bridge[.n].log` in the run
/// directory.
pub fn start_bridge(args: &LaunchArgs, prepared: &Prepared, restart: Option<u32>) -> Result<Child, LaunchError> {
    let suffix = restart.map_or(String::new(), |n| format!(".{n}"));
    let log = prepared.run_dir.join(format!("bridge{suffix}.log"));
    let stderr = std::fs::File::create(&log).map(Stdio::from).unwrap_or(Stdio::inherit());
    let mut command = Command::new(prepared.bin_dir.join("cdhrm-bridge"));
    command.args(["--domain", &prepared.domain, "--config", &prepared.config_path.display().to_string()]);
    if let Some(host) = args.host {
        command.args(["--host", host.name()]);
    }
    if let Some(local) = &args.local {
        command.args(["--local", local]);
    }
    command.args(["--link", &args.link]);
    let e = &args.endpoints;
    for (option, value) in [("--listen", &e.listen), ("--connect", &e.connect)] {
        if let Some(value) = value {
            command.args([option, value]);
        }
    }
    for (option, value) in [("--tls-ca", &e.tls_ca), ("--tls-cert", &e.tls_cert), ("--tls-key", &e.tls_key)] {
        if let Some(value) = value {
            command.arg(option).arg(value);
        }
    }
    command
        .args(["--lease-ms", &e.lease_ms.to_string()])
        .stdout(Stdio::null())
        .stderr(stderr)
        .env(cdhrm_runtime::SUPERVISOR_PID_ENV, std::process::id().to_string())
        .process_group(0)
        .spawn()
        .map_err(|source| LaunchError::Spawn { process: "bridge", source })
}

/// The other host as this host's bridge sees it.
pub struct LinkWatch {
    inbox: Inbox<LinkStatus>,
    pub newest: LinkStatus,
}

impl LinkWatch {
    pub fn new(node: &Node<ipc::Service>, domain: &str) -> Result<Self, cdhrm_shared::transport::Error> {
        Ok(Self { inbox: Inbox::taking(node, domain, Topic::Link, Party::Launcher)?, newest: LinkStatus::zeroed() })
    }

    /// Take the newest status.
    pub fn refresh(&mut self) {
        while let Ok(Some(s)) = self.inbox.try_recv() {
            self.newest = s;
        }
    }

    /// Wait until `ok` holds of the link (`what`: said while waiting and in the error),
    /// at most `timeout`; the bridge must stay alive meanwhile.
    pub fn await_until(
        &mut self,
        node: &Node<ipc::Service>,
        bridge: &mut Child,
        what: &'static str,
        timeout: Duration,
        ok: impl Fn(&LinkStatus) -> bool,
    ) -> Result<(), LaunchError> {
        let deadline = Instant::now() + timeout;
        let mut said = false;
        loop {
            self.refresh();
            if ok(&self.newest) {
                return Ok(());
            }
            if !said {
                info!("waiting for {what}");
                said = true;
            }
            if let Ok(Some(status)) = bridge.try_wait() {
                return Err(LaunchError::ExitedEarly { process: "bridge", status, log: "bridge.log".into() });
            }
            if Instant::now() >= deadline {
                return Err(LaunchError::NotReady { process: what, timeout, log: "bridge.log".into() });
            }
            if !keep_running(node) {
                return Err(LaunchError::Interrupted { process: what });
            }
            let _ = self.inbox.wait(Duration::from_millis(20));
        }
    }
}
