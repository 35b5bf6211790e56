//! What every cdhrm process shares: its command-line run options, its config, and its
//! Health reports.

use crate::config::Config;
use crate::messages::{Health, ProcessKind, ProcessState};
use crate::services::{Topic, DEFAULT_DOMAIN};
use crate::transport::{ipc, Error, Node, Outbox};
use std::path::PathBuf;

/// Options every process takes.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Service-name prefix of this run; processes of different domains never meet.
    #[arg(long, default_value = DEFAULT_DOMAIN)]
    pub domain: String,
    /// Configuration TOML (default: the built-in prototype).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Lockstep: the clock advances only when the servo has answered (deterministic).
    #[arg(long)]
    pub lockstep: bool,
    /// How the servo and hal-sim wait for their next sample in real time.
    #[arg(long, value_enum, default_value_t = crate::transport::Wakeup::Event)]
    pub wakeup: crate::transport::Wakeup,
}

impl RunArgs {
    pub fn load_config(&self) -> Result<Config, String> {
        match &self.config {
            Some(path) => Config::load(path).map_err(|e| e.to_string()),
            None => Ok(Config::default()),
        }
    }
}

/// The body of a control process's `main`: log to stderr, load the config (exit 2 on a
/// bad one, before anything is opened), take real-time scheduling where asked, run
/// (exit 1 on failure).
pub fn run_process(
    name: &str,
    run: &RunArgs,
    rt_priority: Option<i32>,
    cpu: Option<usize>,
    body: impl FnOnce(&Config) -> Result<(), Error>,
) -> std::process::ExitCode {
    init_logging();
    let config = match run.load_config() {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e}");
            return std::process::ExitCode::from(2);
        }
    };
    apply_realtime(name, rt_priority, cpu);
    match body(&config) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{name} failed: {e}");
            std::process::ExitCode::from(1)
        }
    }
}

/// Publishes this process's Health.
pub struct HealthReporter {
    outbox: Outbox<Health>,
    pub sample: Health,
}

impl HealthReporter {
    pub fn new(node: &Node<ipc::Service>, domain: &str, kind: ProcessKind) -> Result<Self, Error> {
        Ok(Self {
            outbox: Outbox::new(node, domain, Topic::Health)?,
            sample: Health {
                tick: 0,
                published_ns: 0,
                pid: std::process::id(),
                kind: kind as u8,
                state: ProcessState::Starting as u8,
                _pad: [0; 2],
                cycles: 0,
                rejected: 0,
                overruns: 0,
                last_fault: 0,
                fault_cable: 0,
            },
        })
    }

    pub fn publish(&mut self, state: ProcessState, tick: u64) -> Result<(), Error> {
        self.sample.state = state as u8;
        self.sample.tick = tick;
        self.sample.published_ns = crate::clock::monotonic_ns();
        self.outbox.send(&self.sample)
    }
}

/// Start the process's log: `tracing` to stderr, level from RUST_LOG (default info).
pub fn init_logging() {
    // iceoryx2 warns at every start that no config file exists: defaults are intended.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,iceoryx2=error".into());
    let _ =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
}

/// Give this process SCHED_FIFO at `priority` and pin it to `cpu`, where the system
/// permits; where it does not, say so and run on with the default scheduler.
pub fn apply_realtime(process: &str, priority: Option<i32>, cpu: Option<usize>) {
    if let Some(cpu) = cpu {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes inside it.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        if ok {
            tracing::info!("{process}: pinned to CPU {cpu}");
        } else {
            tracing::warn!(
                "{process}: cannot pin to CPU {cpu} ({}); running unpinned",
                std::io::Error::last_os_error()
            );
        }
    }
    if let Some(priority) = priority {
        let param = libc::sched_param { sched_priority: priority };
        // SAFETY: plain syscall on this process with a valid sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            tracing::info!("{process}: SCHED_FIFO priority {priority}");
        } else {
            tracing::warn!(
                "{process}: SCHED_FIFO {priority} not permitted ({}); running with the default scheduler",
                std::io::Error::last_os_error()
            );
        }
    }
}
