//! What every cdhrm process starts with: its command-line run options, its config, its
//! log, its scheduling, and its Health reports.

use cdhrm_shared::config::Config;
use cdhrm_shared::services::{Topic, DEFAULT_DOMAIN};
use cdhrm_shared::transport::{ipc, Error, Node, Outbox};
use cdhrm_shared::{Health, ProcessKind, ProcessState};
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
    #[arg(long, value_enum, default_value_t = cdhrm_shared::transport::Wakeup::Event)]
    pub wakeup: cdhrm_shared::transport::Wakeup,
}

impl RunArgs {
    pub fn load_config(&self) -> Result<Config, cdhrm_shared::ConfigError> {
        match &self.config {
            Some(path) => Config::load(path),
            None => Ok(Config::default()),
        }
    }
}

/// A control process publishes its Health every this many ticks (10 Hz at 1 kHz).
pub const HEALTH_EVERY_TICKS: u64 = 100;

/// Publishes this process's Health.
pub struct HealthReporter {
    outbox: Outbox<Health>,
    pub sample: Health,
}

impl HealthReporter {
    pub fn new(node: &Node<ipc::Service>, domain: &str, kind: ProcessKind) -> Result<Self, Error> {
        Ok(Self {
            outbox: Outbox::producing(node, domain, Topic::Health)?,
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
                fault_detail: 0,
            },
        })
    }

    /// Publish on the runtime's cadence: at every `HEALTH_EVERY_TICKS`-th tick (the
    /// launcher's supervision reads these; `state` is asked only when one is due).
    pub fn on_cadence(&mut self, tick: u64, state: impl FnOnce() -> ProcessState) -> Result<(), Error> {
        if tick.is_multiple_of(HEALTH_EVERY_TICKS) {
            self.publish(state(), tick)?;
        }
        Ok(())
    }

    pub fn publish(&mut self, state: ProcessState, tick: u64) -> Result<(), Error> {
        self.sample.state = state as u8;
        self.sample.tick = tick;
        self.sample.published_ns = cdhrm_shared::clock::monotonic_ns();
        self.outbox.send(&self.sample)
    }
}

/// Start the process's log: `tracing` to stderr, level from RUST_LOG (default info).
pub fn init_logging() {
    init_logging_to(std::io::stderr);
}

/// [`init_logging`] through `writer` (a terminal's stderr shared with a progress bar).
pub fn init_logging_to<W>(writer: W)
where
    W: for<'a> tracing_subscriber::fmt::MakeWriter<'a> + Send + Sync + 'static,
{
    // iceoryx2 warns at every start that no config file exists: defaults are intended.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,iceoryx2=error".into());
    // Colour only for a person at a terminal: a process's log file, a pipe or a CI log
    // gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_target(false)
        .with_ansi(ansi)
        .try_init();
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

/// While held, this process (and every child it starts meanwhile: they inherit the
/// mask) runs on the CPUs it may use except `cpu`; dropped, the previous mask is back.
/// Nothing changes where `cpu` is not in the mask or is the only CPU in it.
pub struct AvoidCpu {
    previous: Option<libc::cpu_set_t>,
}

impl AvoidCpu {
    pub fn new(cpu: usize) -> Self {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity and
        // sched_setaffinity read and write only the set they are given, of its size;
        // CPU_ISSET/CPU_CLR/CPU_COUNT stay inside it (cpu is checked against its size).
        let previous = unsafe {
            let mut mask: libc::cpu_set_t = std::mem::zeroed();
            let size = std::mem::size_of::<libc::cpu_set_t>();
            let readable = libc::sched_getaffinity(0, size, &mut mask) == 0;
            let avoidable = readable && cpu < 8 * size && libc::CPU_ISSET(cpu, &mask) && libc::CPU_COUNT(&mask) > 1;
            let mut others = mask;
            if avoidable {
                libc::CPU_CLR(cpu, &mut others);
            }
            (avoidable && libc::sched_setaffinity(0, size, &others) == 0).then_some(mask)
        };
        if previous.is_some() {
            tracing::info!("keeping off CPU {cpu}, and so are the processes started meanwhile");
        }
        Self { previous }
    }
}

impl Drop for AvoidCpu {
    fn drop(&mut self) {
        if let Some(mask) = &self.previous {
            // SAFETY: as in `new`, with the mask read there.
            unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), mask) };
        }
    }
}

/// Through this environment variable the launcher tells each child its pid.
pub const SUPERVISOR_PID_ENV: &str = "CDHRM_SUPERVISOR_PID";

/// Children never outlive supervision. A process the launcher started asks the kernel
/// for SIGTERM when the launcher dies, by any death (`PR_SET_PDEATHSIG`: a SIGKILL, an
/// OOM kill, a closed session), and stops the way a normal stop does: the servo stops
/// commanding, hal-sim's watchdog sees no command, the recorder drains, flushes and
/// closes its log. A launcher already dead when this runs (it died during start-up)
/// shows in the parent pid: the process stops at once. Started by hand (no launcher),
/// nothing changes.
pub fn stop_with_supervisor() {
    let Some(supervisor) = std::env::var(SUPERVISOR_PID_ENV).ok().and_then(|v| v.parse::<i32>().ok()) else {
        return;
    };
    // The stop handler first: SIGTERM must reach it, not the default action.
    cdhrm_shared::transport::install_stop_handler();
    // SAFETY: plain prctl on this process with a valid signal number.
    let set = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) } == 0;
    if !set {
        tracing::warn!("cannot ask for SIGTERM on the launcher's death: {}", std::io::Error::last_os_error());
    }
    // SAFETY: getppid cannot fail.
    if unsafe { libc::getppid() } != supervisor {
        tracing::warn!("the launcher (pid {supervisor}) is gone: stopping");
        cdhrm_shared::transport::request_stop();
    }
}
