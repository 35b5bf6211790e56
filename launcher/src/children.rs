//! The launcher's children: how each is started (its `Spec`), waited for until Ready,
//! restarted by policy with the record of what happened (`Supervisor`), and stopped.

use super::args::LaunchArgs;
use super::prepare::Prepared;
use crate::supervision::{Event, EventKind};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::transport::{ipc, keep_running, Inbox, Node, Outbox};
use cdhrm_shared::{Health, ProcessKind, ProcessState, SupervisionNote};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Why a process could not be (re)started.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("cannot start {process}: {source}")]
    Spawn {
        process: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{process} exited before it was ready ({status}) (see {log})")]
    ExitedEarly { process: &'static str, status: std::process::ExitStatus, log: String },
    #[error("{process} not ready within {timeout:?} (see {log})")]
    NotReady { process: &'static str, timeout: Duration, log: String },
    #[error("interrupted while starting {process}")]
    Interrupted { process: &'static str },
    #[error("{process}'s Health: {source}")]
    Health {
        process: &'static str,
        #[source]
        source: cdhrm_shared::transport::Error,
    },
    #[error("{process} died {deaths} times within {window_s} s: giving up")]
    GaveUp { process: &'static str, deaths: u32, window_s: u64 },
}

/// How to start one process.
pub struct Spec {
    pub kind: ProcessKind,
    pub argv: Vec<String>,
    /// The binary (the kind's own, but for the hardware process on EtherCAT: the
    /// master, `cdhrm-hal run`).
    pub program: &'static str,
}

/// Starts processes, restarts them by policy, and keeps the record of what happened.
pub struct Supervisor {
    pub run_dir: PathBuf,
    pub bin_dir: PathBuf,
    pub started: Instant,
    pub events: Vec<Event>,
    pub restarts: std::collections::HashMap<&'static str, Restarts>,
    /// How long the launcher's trajectory check took (see `ready_timeout`).
    pub planning: Duration,
    /// Each event also goes to the run's record (the recorder logs it; the MCAP shows it
    /// on `/log`); None when the topic could not be opened (the events still go to
    /// supervision.json).
    pub notes: Option<Outbox<SupervisionNote>>,
}

impl Supervisor {
    pub fn event(&mut self, tick: u64, process: &'static str, event: EventKind, detail: &str) {
        self.event_acted(tick, process, event, detail, None);
    }

    /// An event with its own time on CLOCK_MONOTONIC (`Event::acted_ns`).
    pub fn event_acted(
        &mut self,
        tick: u64,
        process: &'static str,
        event: EventKind,
        detail: &str,
        acted_ns: Option<[u64; 2]>,
    ) {
        warn!("{process} {event} at tick {tick}: {detail}");
        if let Some(notes) = &self.notes {
            let note =
                SupervisionNote::new(tick, monotonic_ns(), event.level(), &format!("{process} {event}: {detail}"));
            if let Err(e) = notes.send(&note) {
                warn!("cannot publish the supervision event for the run's record: {e}");
            }
        }
        self.events.push(Event {
            time_s: self.started.elapsed().as_secs_f64(),
            tick,
            process: process.into(),
            event,
            detail: detail.into(),
            acted_ns,
        });
    }

    /// How long `kind` may take to be ready: READY_TIMEOUT, and for the planner (which
    /// plans and checks the whole task first) twice what the launcher's own check took
    /// on top, so that a long task is not given up on for its length.
    fn ready_timeout(&self, kind: ProcessKind) -> Duration {
        match kind {
            ProcessKind::Planner => READY_TIMEOUT + 2 * self.planning,
            _ => READY_TIMEOUT,
        }
    }

    /// Start `spec` (restart number `restart`, if any) and wait until it is ready.
    pub fn start(
        &self,
        spec: &Spec,
        node: &Node<ipc::Service>,
        health: &Inbox<Health>,
        restart: Option<u32>,
    ) -> Result<Proc, LaunchError> {
        let suffix = restart.map_or(String::new(), |n| format!(".{n}"));
        let mut argv = spec.argv.clone();
        if let Some(n) = restart {
            match spec.kind {
                // A restarted recorder starts a new log part; the report reads them all.
                ProcessKind::Recorder => {
                    if let Some(out) = argv.iter().position(|a| a == "--out") {
                        argv[out + 1] = self.run_dir.join(format!("log.{n}.bin")).display().to_string();
                    }
                }
                ProcessKind::Servo => argv.push("--rearm".into()),
                _ => {}
            }
        }
        let log = self.run_dir.join(format!("{}{suffix}.log", spec.kind.name()));
        let stderr = std::fs::File::create(&log).map(Stdio::from).unwrap_or(Stdio::inherit());
        let child = Command::new(self.bin_dir.join(spec.program))
            .args(&argv)
            .stdout(Stdio::null())
            .stderr(stderr)
            // The child stops when this process dies (see cdhrm_runtime::stop_with_supervisor).
            .env(cdhrm_runtime::SUPERVISOR_PID_ENV, std::process::id().to_string())
            // Own process group: the terminal's Ctrl-C reaches only the launcher, which
            // then stops the children in order.
            .process_group(0)
            .spawn()
            .map_err(|source| LaunchError::Spawn { process: spec.kind.name(), source })?;
        let mut p = Proc { kind: spec.kind, child };
        if let Err(e) = wait_ready(node, health, &mut p, self.ready_timeout(spec.kind), &log.display().to_string()) {
            // Not ready is not left running.
            stop(&mut p);
            return Err(e);
        }
        Ok(p)
    }

    pub fn restart(
        &mut self,
        tick: u64,
        spec: &Spec,
        node: &Node<ipc::Service>,
        health: &Inbox<Health>,
    ) -> Result<Proc, LaunchError> {
        let restarts = self.restarts.entry(spec.kind.name()).or_default();
        let n = restarts.died(Instant::now());
        if restarts.recent.len() > MAX_RESTARTS {
            let deaths = restarts.recent.len() as u32;
            return Err(LaunchError::GaveUp { process: spec.kind.name(), deaths, window_s: RESTART_WINDOW.as_secs() });
        }
        let p = self.start(spec, node, health, Some(n))?;
        let detail = if spec.kind == ProcessKind::Servo { "restarted with --rearm" } else { "restarted" };
        self.event(tick, spec.kind.name(), EventKind::Restarted, &format!("{detail} (pid {})", p.child.id()));
        Ok(p)
    }

    /// The run's supervision record, `supervision.json`, written atomically (valid JSON
    /// or absent, never empty); a failure is said, not hidden.
    pub fn write_summary(&self) {
        let path = self.run_dir.join("supervision.json");
        // The run directory may have been removed during the run.
        let written = std::fs::create_dir_all(&self.run_dir)
            .and_then(|()| serde_json::to_string_pretty(&self.events).map_err(std::io::Error::other))
            .and_then(|json| cdhrm_report::files::write_atomic(&path, json.as_bytes()));
        if let Err(e) = written {
            tracing::error!("cannot write {}: {e}", path.display());
        }
        for e in &self.events {
            info!("supervision: {:.3} s tick {} {} {} {}", e.time_s, e.tick, e.process, e.event, e.detail);
        }
    }
}

/// Restarts per process within RESTART_WINDOW before the supervisor gives up: a process
/// that keeps dying is given up on, while a long run survives the odd death (a 30 min
/// soak on a shared VM had its servo replaced four times over 4.5 min of builds
/// beside it, and a limit per run ended it).
const MAX_RESTARTS: usize = 3;
const RESTART_WINDOW: Duration = Duration::from_secs(60);

/// One process's deaths: how many in all (its log parts are numbered by it) and when
/// the recent ones were.
#[derive(Debug, Default)]
pub struct Restarts {
    count: u32,
    recent: std::collections::VecDeque<Instant>,
}

impl Restarts {
    /// Count a death at `now`; the restart's number.
    fn died(&mut self, now: Instant) -> u32 {
        self.count += 1;
        self.recent.push_back(now);
        while self.recent.front().is_some_and(|t| now.duration_since(*t) > RESTART_WINDOW) {
            self.recent.pop_front();
        }
        self.count
    }
}

const READY_TIMEOUT: Duration = Duration::from_secs(20);
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

pub struct Proc {
    pub kind: ProcessKind,
    pub child: Child,
}

/// Wait until `p` reports Ready over Health, or fail if it exits or takes too long
/// (`log`: where its own account is).
fn wait_ready(
    node: &Node<ipc::Service>,
    health: &Inbox<Health>,
    p: &mut Proc,
    timeout: Duration,
    log: &str,
) -> Result<(), LaunchError> {
    let (process, log) = (p.kind.name(), log.to_string());
    let deadline = Instant::now() + timeout;
    loop {
        while let Ok(Some(h)) = health.try_recv() {
            if h.kind == p.kind as u8 && h.pid == p.child.id() && h.state >= ProcessState::Ready as u8 {
                return Ok(());
            }
        }
        if let Ok(Some(status)) = p.child.try_wait() {
            return Err(LaunchError::ExitedEarly { process, status, log });
        }
        if Instant::now() >= deadline {
            return Err(LaunchError::NotReady { process, timeout, log });
        }
        if !keep_running(node) {
            return Err(LaunchError::Interrupted { process });
        }
        health.wait(Duration::from_millis(100)).map_err(|source| LaunchError::Health { process, source })?;
    }
}

/// SIGTERM, wait, then SIGKILL; always reaped.
pub fn stop(p: &mut Proc) {
    stop_child(&mut p.child, p.kind.name());
}

/// [`stop`] for any child of the launcher (`name` for the warning).
pub fn stop_child(child: &mut Child, name: &str) {
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    warn!("{name} did not stop on SIGTERM: killing it");
    let _ = child.kill();
    let _ = child.wait();
}

/// `--view`: start `cdhrm-view` on the run's domain, its log `viewer.log` in the run
/// directory. Not one of the run's processes: nothing of the control depends on it, a
/// viewer that dies is said and the run goes on (it dies with the launcher, like them).
pub fn start_viewer(args: &LaunchArgs, prepared: &Prepared) -> Result<Child, LaunchError> {
    let log = prepared.run_dir.join("viewer.log");
    let stderr = std::fs::File::create(&log).map(Stdio::from).unwrap_or(Stdio::inherit());
    Command::new(prepared.bin_dir.join("cdhrm-view"))
        .args(["--domain", &prepared.domain, "--config", &prepared.config_path.display().to_string()])
        .args(["--host", &args.view_host, "--port", &args.view_port.to_string()])
        .stdout(Stdio::null())
        .stderr(stderr)
        .env(cdhrm_runtime::SUPERVISOR_PID_ENV, std::process::id().to_string())
        .process_group(0)
        .spawn()
        .map_err(|source| LaunchError::Spawn { process: "viewer", source })
}

/// The core of the control loop: hal-sim and the servo run there.
pub const CONTROL_CPU: usize = 1;

/// The five processes of a run with their arguments, in the data flow's start order
/// ([`cdhrm_shared::dataflow::start_order`]: the recorder first, since a subscriber only
/// sees what is published after it exists, then from the hardware up the command path).
/// `master_interface`: the hardware is EtherCAT drives on this interface (the hardware
/// process is then `cdhrm-hal run` on it, and the simulated faults go to the emulated
/// drives instead).
pub fn specs(args: &LaunchArgs, prepared: &Prepared, master_interface: Option<&str>) -> Vec<Spec> {
    let config = prepared.config_path.display().to_string();
    let common = || {
        let mut v = vec!["--domain".to_string(), prepared.domain.clone(), "--config".into(), config.clone()];
        if args.lockstep {
            v.push("--lockstep".into());
        }
        v
    };
    // Real time: servo and hal-sim SCHED_FIFO on CONTROL_CPU, waking as asked. Lockstep:
    // the two on CONTROL_CPU as well, where each one's yielding poll hands the core
    // straight to the other (unpinned, each spun on its own core while the solver and
    // the recorder waited for one: 20-30 % slower), and the rest kept off it (see
    // `run_prepared`).
    let cpu = CONTROL_CPU.to_string();
    let realtime: Vec<String> = if args.lockstep {
        vec!["--cpu".into(), cpu]
    } else {
        let (priority, wakeup) = (args.rt_priority.to_string(), args.wakeup.as_str().to_string());
        vec!["--rt-priority".into(), priority, "--cpu".into(), cpu, "--wakeup".into(), wakeup]
    };
    let mut recorder = common();
    recorder.extend(["--out".into(), prepared.run_dir.join("log.bin").display().to_string()]);
    let (mut hal_sim, hardware_program) = match master_interface {
        Some(interface) => (vec!["--interface".to_string(), interface.to_string(), "run".into()], "cdhrm-hal"),
        None => (Vec::new(), ProcessKind::HalSim.binary()),
    };
    hal_sim.extend(common());
    hal_sim.extend(realtime.iter().cloned());
    for f in args.hw_fault.iter().filter(|_| master_interface.is_none()) {
        hal_sim.extend(f.simulator_args());
    }
    let mut servo = common();
    servo.extend(realtime.iter().cloned());
    let mut kinematics = vec!["--config".to_string(), config.clone(), "serve".into(), "--domain".into()];
    kinematics.push(prepared.domain.clone());
    if args.lockstep {
        kinematics.push("--lockstep".into());
    }
    if args.planning_load > 0 {
        kinematics.extend(["--planning-load".into(), args.planning_load.to_string()]);
    }
    let mut planner = common();
    // A restarted planner resumes the stream its predecessor recorded here.
    planner.extend(["--stream-state".into(), prepared.run_dir.join("stream.json").display().to_string()]);
    planner.extend(prepared.task_args.iter().cloned());
    let mut specs = vec![
        Spec { kind: ProcessKind::Recorder, argv: recorder, program: ProcessKind::Recorder.binary() },
        Spec { kind: ProcessKind::HalSim, argv: hal_sim, program: hardware_program },
        Spec { kind: ProcessKind::Servo, argv: servo, program: ProcessKind::Servo.binary() },
        Spec { kind: ProcessKind::Kinematics, argv: kinematics, program: ProcessKind::Kinematics.binary() },
        Spec { kind: ProcessKind::Planner, argv: planner, program: ProcessKind::Planner.binary() },
    ];
    let order = cdhrm_shared::dataflow::start_order();
    specs.sort_by_key(|s| order.iter().position(|k| *k == s.kind));
    specs
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deaths far apart are survived however many; more than MAX_RESTARTS within the
    /// window are not. The count (the log parts' numbers) goes on either way.
    #[test]
    fn restarts_are_limited_per_window_not_per_run() {
        let start = Instant::now();
        let mut r = Restarts::default();
        for k in 0..10u32 {
            assert_eq!(r.died(start + RESTART_WINDOW * 2 * k), k + 1);
            assert_eq!(r.recent.len(), 1, "a death two windows after the last stands alone");
        }
        let later = start + RESTART_WINDOW * 30;
        for k in 0..=MAX_RESTARTS as u32 {
            r.died(later + Duration::from_secs(u64::from(k)));
        }
        assert!(r.recent.len() > MAX_RESTARTS, "four deaths within a minute: give up");
        assert_eq!(r.count, 14);
    }
}
