//! Which hardware a run drives (`--hal`): the simulated DAQ (`sim`, the default), the
//! simulated arm behind emulated EPOS4 drives on a veth pair this launcher sets up
//! (`ethercat`, root), or real drives on an interface (`ethercat:IFACE`). With EtherCAT
//! the pipeline's hardware process is `cdhrm-hal run`, the master, in place of
//! `cdhrm-hal-sim`; `--scan` lists the bus and stops.

use cdhrm_shared::faults::OptionError;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `--hal`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HalChoice {
    Sim,
    /// The simulated arm's emulated drives, on a veth pair into a namespace.
    EmulatedEthercat,
    /// Real drives on this interface.
    Ethercat(String),
}

impl HalChoice {
    pub fn is_ethercat(&self) -> bool {
        !matches!(self, HalChoice::Sim)
    }

    /// What the report calls it.
    pub fn describe(&self, interface: Option<&str>) -> String {
        match self {
            HalChoice::Sim => "sim (simulated QPID DAQ and ESCON drives)".into(),
            HalChoice::EmulatedEthercat => {
                format!("ethercat:{} (emulated EPOS4 drives on a veth pair)", interface.unwrap_or("?"))
            }
            HalChoice::Ethercat(i) => format!("ethercat:{i}"),
        }
    }
}

pub fn parse_hal(text: &str) -> Result<HalChoice, OptionError> {
    match text {
        "sim" => Ok(HalChoice::Sim),
        "ethercat" => Ok(HalChoice::EmulatedEthercat),
        _ => match text.strip_prefix("ethercat:") {
            Some(i) if !i.is_empty() => Ok(HalChoice::Ethercat(i.to_string())),
            _ => Err(OptionError {
                option: "--hal",
                text: text.into(),
                why: "expected sim, ethercat or ethercat:IFACE".into(),
            }),
        },
    }
}

/// Why the emulated drives' wire or process could not be set up, named.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("ip: {0}")]
    NoIp(std::io::Error),
    #[error("ip {step}: {stderr}")]
    Ip { step: String, stderr: String },
    #[error("--hal ethercat sets up a veth pair and a network namespace for the emulated drives: run as root (or give --hal ethercat:IFACE for drives on a real interface)")]
    NotRoot,
    #[error("{path}: {source}", path = .path.display())]
    Log { path: std::path::PathBuf, source: std::io::Error },
    #[error("cdhrm-hal-sim --ethercat: {0}")]
    Spawn(std::io::Error),
    #[error("the emulated drives exited {status} before they were ready (see {log})", log = .log.display())]
    Exited { status: std::process::ExitStatus, log: std::path::PathBuf },
    #[error("the emulated drives were not ready within 30 s (see {log})", log = .log.display())]
    Late { log: std::path::PathBuf },
}

/// Run `ip` with `args`; its refusal named with its words.
fn ip(args: &[&str]) -> Result<(), WireError> {
    let out = Command::new("ip").args(args).output().map_err(WireError::NoIp)?;
    if out.status.success() {
        Ok(())
    } else {
        Err(WireError::Ip { step: args.join(" "), stderr: String::from_utf8_lossy(&out.stderr).trim().into() })
    }
}

/// An EtherCAT cable: a veth pair with the master's end in this namespace and the
/// drives' end in a namespace of its own, where `cdhrm-hal-sim --ethercat` plays the
/// drives. No addresses: EtherCAT frames are raw Ethernet. Needs root and `ip`;
/// removed on drop.
pub struct EthercatWire {
    /// The drives' namespace.
    pub drives_ns: String,
    /// The master's interface (in this namespace).
    pub master_if: String,
    /// The drives' interface (in `drives_ns`).
    pub drives_if: String,
}

impl EthercatWire {
    pub fn create(tag: &str) -> Result<Self, WireError> {
        static MADE: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let made = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let id = std::process::id() % 100_000 * 10 + made % 10;
        let wire = Self {
            drives_ns: format!("cdhrm-{tag}-drives-{id}"),
            master_if: format!("em{id}"),
            drives_if: format!("ed{id}"),
        };
        let (ns, em, ed) = (wire.drives_ns.as_str(), wire.master_if.as_str(), wire.drives_if.as_str());
        let steps: [&[&str]; 6] = [
            &["netns", "add", ns],
            &["link", "add", em, "type", "veth", "peer", "name", ed],
            &["link", "set", ed, "netns", ns],
            &["link", "set", em, "up"],
            &["-n", ns, "link", "set", ed, "up"],
            &["-n", ns, "link", "set", "lo", "up"],
        ];
        for step in steps {
            ip(step)?;
        }
        Ok(wire)
    }

    /// Take the drives' end down (`false`: the cable pulled) or up again.
    pub fn set_link(&self, up: bool) -> Result<(), WireError> {
        set_link(&self.drives_ns, &self.drives_if, up)
    }

    /// `cdhrm-hal-sim --ethercat` on the drives' end, its arguments to be added.
    pub fn drives_command(&self, bin_dir: &Path) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.drives_ns]).arg(bin_dir.join("cdhrm-hal-sim"));
        command.args(["--ethercat", &self.drives_if]);
        command
    }
}

impl Drop for EthercatWire {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.drives_ns]).output();
        let _ = Command::new("ip").args(["link", "del", &self.master_if]).output();
    }
}

/// Link `link` in namespace `ns` down (`false`: a cable pulled) or up.
pub fn set_link(ns: &str, link: &str, up: bool) -> Result<(), WireError> {
    ip(&["-n", ns, "link", "set", link, if up { "up" } else { "down" }])
}

/// The core the emulated drives run on in real time, beside the control pair's.
pub const DRIVES_CPU: usize = 0;

/// The emulated drives' placement in real time: SCHED_FIFO below the control pair
/// (`rt_priority` - 10), on [`DRIVES_CPU`]. They stand in for drives, whose ESCs pass a
/// frame in microseconds whatever the controller is doing; under the default scheduler
/// on the core the planner, solver and recorder share, a frame waited for them to be
/// scheduled (the master's round trip p99 several times the wire's).
pub fn drives_realtime(rt_priority: i32) -> Vec<String> {
    let priority = (rt_priority - 10).max(1);
    vec!["--rt-priority".into(), priority.to_string(), "--cpu".into(), DRIVES_CPU.to_string()]
}

/// The emulated drives of a run: their process and their wire, stopped and removed on
/// drop (after the master, which the supervisor stops first).
pub struct EmulatedDrives {
    pub wire: EthercatWire,
    child: Child,
}

impl EmulatedDrives {
    /// Start them with `args` (domain, config, lockstep, faults), their log in
    /// `log`, and wait until they say they are ready.
    pub fn start(bin_dir: &Path, args: &[String], log: &Path) -> Result<Self, WireError> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return Err(WireError::NotRoot);
        }
        let wire = EthercatWire::create("run")?;
        let stderr = std::fs::File::create(log).map_err(|source| WireError::Log { path: log.into(), source })?;
        let child = wire
            .drives_command(bin_dir)
            .args(args)
            .env(cdhrm_runtime::SUPERVISOR_PID_ENV, std::process::id().to_string())
            .stdout(Stdio::null())
            .stderr(stderr)
            .process_group(0)
            .spawn()
            .map_err(WireError::Spawn)?;
        let mut drives = Self { wire, child };
        await_drives_ready(&mut drives.child, log)?;
        Ok(drives)
    }
}

/// Wait until the emulated drives started as `child` say in `log` that they are ready
/// (at most 30 s); an error says they exited or were late, pointing at the log.
pub fn await_drives_ready(child: &mut Child, log: &Path) -> Result<(), WireError> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("emulated EtherCAT drives ready") {
            return Ok(());
        }
        if let Ok(Some(status)) = child.try_wait() {
            return Err(WireError::Exited { status, log: log.into() });
        }
        if Instant::now() > deadline {
            return Err(WireError::Late { log: log.into() });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Drop for EmulatedDrives {
    fn drop(&mut self) {
        // SAFETY: our own child, not yet reaped (ip netns exec passes SIGTERM on by
        // exec'ing the drives' binary in its place).
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

use std::os::unix::process::CommandExt;

/// `--scan`: the bus on `interface` against the config, by `cdhrm-hal scan`; its exit
/// code (0 the bus matches, 2 it does not or the options are bad).
pub fn scan(bin_dir: &Path, interface: &str, config: &Path) -> i32 {
    let status = Command::new(bin_dir.join("cdhrm-hal"))
        .args(["--interface", interface, "--config"])
        .arg(config)
        .arg("scan")
        .status();
    match status {
        Ok(s) => s.code().unwrap_or(1),
        Err(e) => {
            tracing::error!("cdhrm-hal: {e}");
            1
        }
    }
}
