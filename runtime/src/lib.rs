//! The runtime every cdhrm process runs in. It owns what each process used to write for
//! itself: start-up (log, config, real-time scheduling, the node in the run's domain),
//! how the process waits for its next sample ([`Pacing`], chosen once from the run's
//! options), the Health reports' cadence, its neighbours' deaths, the stop signals (and
//! the launcher's death), and the orderly stop. A process is a [`Process`]: built once,
//! stepped until the run stops, stopped.
//!
//! ```text
//! run(kind, args) ── init log, load config (exit 2), SCHED_FIFO/pin where asked
//!    └─ node + Health ─ build(rt) ─ Ready ─ loop { step(rt) } ─ Stopping ─ stop(rt)
//! ```
//!
//! See `docs/ARCHITECTURE.md` for where each concern lives.

pub mod heap;
pub mod pacing;
mod start;

pub use pacing::{Pacing, TickClock};
pub use start::{
    apply_realtime, init_logging, init_logging_to, stop_with_supervisor, AvoidCpu, HealthReporter, RunArgs,
    HEALTH_EVERY_TICKS, SUPERVISOR_PID_ENV,
};

use cdhrm_shared::transport::{ipc, keep_running, node, Error, NeighbourWatch, Node};
use cdhrm_shared::{Config, Exit, ProcessKind, ProcessState};
use std::process::ExitCode;

/// What a process's step tells the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// The process is done (its tick limit, its task): stop as a signal would.
    Finish,
}

/// Why a process did not get to run its loop.
#[derive(Debug)]
pub enum Startup {
    /// Start-up failed (exit 1).
    Failed(Error),
    /// The process decided to exit with this code before its loop (the planner's
    /// refusal, say); it has said why.
    Exit(ExitCode),
}

impl From<Error> for Startup {
    fn from(e: Error) -> Self {
        Startup::Failed(e)
    }
}

/// A cdhrm process: its state between ticks and its per-tick work.
pub trait Process {
    /// One turn of the loop: wait for inputs as `rt.pacing` says, compute, publish.
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error>;
    /// The tick the process has reached (its Stopping report carries it).
    fn tick(&self) -> u64;
    /// After the loop, once Stopping is published: the process's last words.
    fn stop(&mut self, _rt: &mut Runtime) -> Result<(), Error> {
        Ok(())
    }
    /// The process's exit code after an orderly stop.
    fn exit_code(&self) -> ExitCode {
        ExitCode::SUCCESS
    }
}

/// What a process gets from the runtime: its node, domain, config, pacing and Health.
pub struct Runtime {
    pub kind: ProcessKind,
    pub domain: String,
    pub node: Node<ipc::Service>,
    pub config: Config,
    pub pacing: Pacing,
    pub health: HealthReporter,
    /// The neighbours whose death this process reports (see [`Runtime::report_dead_neighbours`]).
    neighbours: NeighbourWatch,
}

/// Whose death each process reports, besides the launcher's waitpid, as the data flow's
/// table declares it (`Take::watches`): the solver its planner and servo, the recorder
/// the producers of the control path's topics. The servo and hal-sim
/// tell each other's death by their own means (stale feedback and a node check; the
/// DAQ watchdog), the planner by its clock's silence.
fn neighbours_of(kind: ProcessKind) -> Vec<&'static str> {
    cdhrm_shared::dataflow::neighbours_of(kind).into_iter().map(ProcessKind::name).collect()
}

impl Runtime {
    /// Say a neighbour's death (its iceoryx2 node gone; surveyed at most every 250 ms):
    /// logged, the `NeighbourDead` fault set and Health Degraded at `tick`. Nothing stops
    /// here: the launcher's restart policy acts, and the log shows where that process's
    /// samples end, and why.
    pub fn report_dead_neighbours(&mut self, tick: u64) -> Result<(), Error> {
        for dead in self.neighbours.newly_dead() {
            tracing::warn!("{dead} is dead (its node is gone)");
            self.health.sample.set_fault(cdhrm_shared::Fault::NeighbourDead);
            self.health.publish(ProcessState::Degraded, tick)?;
        }
        Ok(())
    }
}

/// SCHED_FIFO priority and CPU a process asks for (real-time mode).
#[derive(Debug, Clone, Copy, Default)]
pub struct Scheduling {
    pub priority: Option<i32>,
    pub cpu: Option<usize>,
}

/// The whole of a process's `main`: start up, build the process with `build`, step it
/// until a stop signal or its own `Flow::Finish`, stop. Exit codes: the process's own
/// after an orderly stop (0 unless it says otherwise), 2 for a bad config (nothing
/// opened), 1 for a failure.
pub fn run<P: Process, E: Into<Startup>>(
    kind: ProcessKind,
    args: &RunArgs,
    scheduling: Scheduling,
    build: impl FnOnce(&mut Runtime) -> Result<P, E>,
) -> ExitCode {
    init_logging();
    match args.load_config() {
        Ok(config) => run_with_config(kind, args, config, scheduling, build),
        Err(e) => {
            tracing::error!("{e}");
            Exit::BadConfig.into()
        }
    }
}

/// [`run`] with a config the process has already loaded (and completed, as the planner
/// places its board).
pub fn run_with_config<P: Process, E: Into<Startup>>(
    kind: ProcessKind,
    args: &RunArgs,
    config: Config,
    scheduling: Scheduling,
    build: impl FnOnce(&mut Runtime) -> Result<P, E>,
) -> ExitCode {
    init_logging();
    stop_with_supervisor();
    match serve(kind, args, config, scheduling, build) {
        Ok(code) => code,
        Err(Startup::Exit(code)) => code,
        Err(Startup::Failed(e)) => {
            tracing::error!("{} failed: {e}", kind.name());
            ExitCode::from(1)
        }
    }
}

/// This process's CPU time so far (user + system), s: what it cost the cores it shares
/// with the control loop (0 where unreadable).
pub fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        (libc::getrusage(libc::RUSAGE_SELF, &mut usage) == 0).then_some(usage)
    };
    usage.map_or(0.0, |u| {
        let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        s(u.ru_utime) + s(u.ru_stime)
    })
}

fn serve<P: Process, E: Into<Startup>>(
    kind: ProcessKind,
    args: &RunArgs,
    config: Config,
    scheduling: Scheduling,
    build: impl FnOnce(&mut Runtime) -> Result<P, E>,
) -> Result<ExitCode, Startup> {
    let node = node(&args.domain, kind.name())?;
    let health = HealthReporter::new(&node, &args.domain, kind)?;
    let pacing = Pacing::of(args);
    let neighbours = NeighbourWatch::new(&args.domain, &neighbours_of(kind));
    let mut rt = Runtime { kind, domain: args.domain.clone(), node, config, pacing, health, neighbours };
    let mut process = build(&mut rt).map_err(Into::into)?;
    // Real-time only once built: a servo restarted beside a running hal-sim set up its
    // node and ports at SCHED_FIFO on hal-sim's CPU, and hal-sim's clock stalled 35-60 ms.
    apply_realtime(kind.name(), scheduling.priority, scheduling.cpu);
    rt.health.publish(ProcessState::Ready, 0)?;
    while keep_running(&rt.node) {
        if process.step(&mut rt)? == Flow::Finish {
            break;
        }
        rt.report_dead_neighbours(process.tick())?;
    }
    rt.health.publish(ProcessState::Stopping, process.tick())?;
    process.stop(&mut rt)?;
    let heap::Heap { live_bytes, live_blocks, allocations } = heap::now();
    tracing::info!(
        tick = process.tick(),
        cpu_s = cpu_seconds(),
        heap_kib = live_bytes / 1024,
        heap_blocks = live_blocks,
        allocations,
        private_kib = ?heap::private_kib(),
        "{} done",
        kind.name()
    );
    Ok(process.exit_code())
}
