//! The launcher's run: until the planner finishes, an unrecoverable death, a safe stop
//! or Ctrl-C. Restart policy: recorder, kinematics and planner are restarted at once (at
//! most MAX_RESTARTS each within a minute); the servo only once hal-sim shows its
//! watchdog expired (its outputs are safe), and then with --rearm (see
//! `crate::servo_watch`); a dead hal-sim (the hardware) ends the run.

use super::args::{Action, Injection, Target, ETHERCAT_CABLE};
use super::children::{stop, stop_child, LaunchError, Proc, Spec, Supervisor};
use crate::hosts::{LinkWatch, REMOTE_WAIT};
use crate::progress::Progress;
use crate::servo_watch::{ServoAction, ServoWatch};
use crate::supervision::EventKind;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::hosts::{Place, Split};
use cdhrm_shared::transport::{ipc, keep_running, Inbox, Node};
use cdhrm_shared::{Exit, Fault, Health, LinkStatus, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint};
use std::ops::ControlFlow::{self, Break, Continue};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// How long the launcher waits for the servo to hold before it stops the arm anyway:
/// the stream lead (200 ms) plus the stale limit, with room for a slow machine.
const HOLD_WAIT: Duration = Duration::from_secs(2);

/// What the launcher reads: every Health, and the clock (sparse).
pub struct Ports {
    pub node: Node<ipc::Service>,
    pub health: Inbox<Health>,
    pub feedback: Inbox<SensorFeedback>,
}

/// How often a dead bridge is restarted before the run is given up.
const MAX_BRIDGE_RESTARTS: u32 = 5;

/// How long a completed run's operator part waits for the arm's part to end (it ends
/// when its clock passes the stream's last setpoint, ticks after the planner here).
const PEER_END_WAIT: Duration = Duration::from_secs(5);

/// One host's part of a run: the bridge to the other host and what it says of it.
pub struct HostPart<'a> {
    pub split: Split,
    pub link: LinkWatch,
    pub bridge: std::process::Child,
    pub bridge_restarts: u32,
    /// Starts the bridge again (its restart number).
    pub start_bridge: Box<dyn Fn(u32) -> Result<std::process::Child, LaunchError> + 'a>,
    /// With the planner on the other host: its stream, to see where the task ends.
    pub task: Option<Inbox<TaskSetpoint>>,
    /// The tick of the stream's last setpoint, once seen.
    pub last_tick: Option<u64>,
}

/// The run's supervision state.
pub struct Supervision<'a> {
    specs: &'a [Spec],
    node: Node<ipc::Service>,
    health: Inbox<Health>,
    feedback: Inbox<SensorFeedback>,
    pub sup: Supervisor,
    pub procs: Vec<Proc>,
    servo_watch: ServoWatch,
    /// Process faults still to inject, and SIGSTOPped processes to resume: when, pid, name.
    injections: Vec<Injection>,
    resume_at: Vec<(Instant, u32, &'static str)>,
    /// The newest tick of the clock seen.
    tick: u64,
    /// Health samples in the Fault state.
    pub faults: u64,
    progress: Progress,
    /// `--host`: this host's part of a run across two hosts.
    pub part: Option<HostPart<'a>>,
    /// `--hal ethercat`: the emulated bus's cable (the drives' namespace and link), for
    /// `--inject unplug:ethercat@TICK`.
    pub ethercat_cable: Option<(String, String)>,
    /// The arm's world (`Config::world_obstacles`), to name a contact's obstacle.
    pub world_obstacles: Vec<cdhrm_shared::scene::Obstacle>,
    /// The arm's cables, to name a fault's channel (the stage's is the one after them).
    pub cables: usize,
}

impl<'a> Supervision<'a> {
    pub fn new(
        specs: &'a [Spec],
        Ports { node, health, feedback }: Ports,
        sup: Supervisor,
        injections: Vec<Injection>,
        progress: Progress,
        part: Option<HostPart<'a>>,
    ) -> Self {
        Self {
            specs,
            node,
            health,
            feedback,
            sup,
            procs: Vec::new(),
            servo_watch: ServoWatch::default(),
            injections,
            resume_at: Vec::new(),
            tick: 0,
            faults: 0,
            progress,
            part,
            ethercat_cable: None,
            world_obstacles: Vec::new(),
            cables: 0,
        }
    }

    /// Start every process in order, each waited for until Ready. One host's part of a
    /// run first waits for the link, and before each process waits for those of the
    /// other host that start before it (their liveliness tokens): the recorder before
    /// the clock, the solver before the planner.
    pub fn start_all(&mut self) -> Result<(), Exit> {
        let failed = |e: LaunchError| {
            error!("{e}");
            // The bridge refuses a peer of another build or config with exit 2, and so
            // does this part of the run: the same mistake, the same code.
            match e {
                LaunchError::ExitedEarly { process: "bridge", status, .. } if refused(status) => Exit::BadConfig,
                _ => Exit::ProcessFailed,
            }
        };
        if let Some(part) = &mut self.part {
            part.link
                .await_until(&self.node, &mut part.bridge, "the link", REMOTE_WAIT, |s| s.link_up == 1)
                .map_err(failed)?;
            info!("link up: the other host's bridge answers");
        }
        for kind in cdhrm_shared::dataflow::start_order() {
            if let Some(spec) = self.specs.iter().find(|s| s.kind == kind) {
                let p = self.sup.start(spec, &self.node, &self.health, None).map_err(failed)?;
                self.procs.push(p);
                info!("{} ready", kind.name());
            } else if let Some(part) = self.part.as_mut().filter(|p| !p.split.is_local(Place::Process(kind))) {
                part.link
                    .await_until(&self.node, &mut part.bridge, kind.name(), REMOTE_WAIT, |s| s.remote_alive(kind))
                    .map_err(failed)?;
                info!("{} alive on the other host", kind.name());
            }
        }
        Ok(())
    }

    /// Supervise until the run ends; how it ended (`Exit::Done` when the task did).
    pub fn supervise(&mut self) -> Exit {
        self.read_feedback();
        self.progress.begin(self.tick);
        loop {
            if let Break(outcome) = self.turn() {
                self.progress.finish();
                return outcome;
            }
            if let Some(line) = self.progress.line(self.tick) {
                info!("{line}");
            }
            self.feedback.wait(Duration::from_millis(20)).ok();
        }
    }

    fn turn(&mut self) -> ControlFlow<Exit> {
        if !keep_running(&self.node) {
            warn!("interrupted: stopping in order");
            return Break(Exit::Interrupted);
        }
        self.read_health()?;
        self.read_feedback();
        self.inject();
        self.reap()?;
        self.watch_part()?;
        // The servo's policy is its host's.
        if crate::hosts::is_local(self.part.as_ref().map(|p| &p.split), ProcessKind::Servo) {
            self.servo_policy()?;
        }
        Continue(())
    }

    /// One host's part: the bridge kept alive (restarted at once: the servo holds on
    /// what it has meanwhile), and with the planner on the other host, the task's end
    /// seen where the planner sees it (the clock past the stream's last setpoint).
    fn watch_part(&mut self) -> ControlFlow<Exit> {
        let Some(part) = &mut self.part else { return Continue(()) };
        part.link.refresh();
        if let Ok(Some(status)) = part.bridge.try_wait() {
            self.sup.event(self.tick, "bridge", EventKind::Died, &status.to_string());
            if refused(status) {
                error!("the bridge refused the other host's bridge (another build or config: see bridge.log)");
                return Break(Exit::BadConfig);
            }
            if part.bridge_restarts >= MAX_BRIDGE_RESTARTS {
                error!("the bridge died {} times: giving up", part.bridge_restarts + 1);
                return Break(Exit::ProcessFailed);
            }
            part.bridge_restarts += 1;
            match (part.start_bridge)(part.bridge_restarts) {
                Ok(child) => {
                    let detail = format!("restarted (pid {})", child.id());
                    part.bridge = child;
                    self.sup.event(self.tick, "bridge", EventKind::Restarted, &detail);
                }
                Err(e) => {
                    error!("{e}");
                    return Break(Exit::ProcessFailed);
                }
            }
        }
        if let Some(task) = &part.task {
            while let Ok(Some(sp)) = task.try_recv() {
                if sp.last != 0 {
                    part.last_tick = Some(sp.tick);
                }
            }
        }
        if part.last_tick.is_some_and(|last| self.tick > last + 1) {
            info!("task complete: the clock has passed the stream's last setpoint");
            return Break(Exit::Done);
        }
        Continue(())
    }

    /// Count faults; a hardware fault the servo safe-stopped on ends the run, and so do
    /// the body's contact with an obstacle (hal-sim's emergency stop) and a run log the
    /// recorder cannot write.
    fn read_health(&mut self) -> ControlFlow<Exit> {
        use cdhrm_shared::FaultDetail::{Cable, Contact, OsError};
        use ProcessKind::{HalSim, Recorder, Servo};
        while let Ok(Some(h)) = self.health.try_recv() {
            let Ok(h) = h.report().map_err(|e| warn!("{e}: ignored")) else { continue };
            if h.process == HalSim {
                self.progress.clock_overruns = h.overruns;
            }
            match (h.process, h.state, h.fault) {
                (Recorder, ProcessState::Degraded, Some((Fault::LogRestored, _))) => {
                    let what = format!("the run log was removed and restored in {}", self.sup.run_dir.display());
                    self.sup.event(self.tick, Recorder.name(), EventKind::LogRestored, &what);
                }
                (_, ProcessState::Fault, fault) => {
                    self.faults += 1;
                    match fault {
                        Some((Fault::LogWrite, detail)) if h.process == Recorder => {
                            let why = match detail {
                                OsError(errno) => std::io::Error::from_raw_os_error(errno).to_string(),
                                _ => "its log file was removed or replaced".into(),
                            };
                            return Break(self.log_lost(&why));
                        }
                        Some((f, Cable(cable))) if h.process == Servo => {
                            let what = format!("{f} on {}", cdhrm_shared::faults::channel_name(cable, self.cables));
                            error!("servo safe-stopped the arm: {what}; ending the run");
                            self.sup.event(h.tick, Servo.name(), EventKind::SafeStop, &what);
                            return Break(Exit::Faults);
                        }
                        Some((Fault::Contact, Contact { part, obstacle })) if h.process == HalSim => {
                            let what = format!(
                                "contact: {}",
                                cdhrm_shared::scene::contact_text(part, obstacle, &self.world_obstacles)
                            );
                            error!("the body touched an obstacle, every drive held off: {what}; ending the run");
                            self.sup.event(h.tick, HalSim.name(), EventKind::SafeStop, &what);
                            return Break(Exit::Faults);
                        }
                        _ => {}
                    }
                }
                _ => {}
            }
        }
        Continue(())
    }

    /// The clock and the watchdog as the feedback shows them.
    fn read_feedback(&mut self) {
        while let Ok(Some(fb)) = self.feedback.try_recv() {
            self.tick = self.tick.max(fb.tick);
            self.servo_watch.feedback(fb.tick, fb.watchdog_expired != 0);
        }
    }

    /// Injected faults: real signals at a given tick, and the SIGCONT after a SIGSTOP.
    fn inject(&mut self) {
        let tick = self.tick;
        let due: Vec<Injection> = self.injections.iter().filter(|i| tick >= i.tick).cloned().collect();
        self.injections.retain(|i| tick < i.tick);
        for inj in due {
            if inj.action == Action::Unplug {
                let (began, began_ns) = (Instant::now(), monotonic_ns());
                let what = match self.ethercat_cable.as_ref().map(|(ns, link)| crate::hal::set_link(ns, link, false)) {
                    // How long `ip` took: the link went down somewhere within it.
                    Some(Ok(())) => format!(
                        "the EtherCAT cable pulled (the drives' end of the veth down) in {:.1} ms",
                        began.elapsed().as_secs_f64() * 1e3
                    ),
                    Some(Err(e)) => format!("the EtherCAT cable could not be pulled: {e}"),
                    None => "no EtherCAT cable to pull".to_string(),
                };
                let acted = Some([began_ns, monotonic_ns()]);
                self.sup.event_acted(tick, ETHERCAT_CABLE, EventKind::Injected, &what, acted);
                continue;
            }
            let Some(p) = self.procs.iter().find(|p| Target::Process(p.kind) == inj.target) else { continue };
            let (pid, name) = (p.child.id(), p.kind.name());
            let signal = if inj.action == Action::Kill { libc::SIGKILL } else { libc::SIGSTOP };
            let sent_ns = monotonic_ns();
            // SAFETY: signalling our own child by pid.
            unsafe { libc::kill(pid as i32, signal) };
            let acted = Some([sent_ns, monotonic_ns()]);
            let what = match inj.action {
                Action::Stop { ms } => {
                    self.resume_at.push((Instant::now() + Duration::from_millis(ms), pid, name));
                    format!("SIGSTOP for {ms} ms")
                }
                _ => "SIGKILL".to_string(),
            };
            self.sup.event_acted(tick, name, EventKind::Injected, &what, acted);
        }
        let now = Instant::now();
        for (_, pid, name) in self.resume_at.iter().filter(|(at, ..)| now >= *at) {
            // SAFETY: as above.
            unsafe { libc::kill(*pid as i32, libc::SIGCONT) };
            self.sup.event(tick, name, EventKind::Injected, "SIGCONT");
        }
        self.resume_at.retain(|(at, ..)| now < *at);
    }

    /// Deaths and the restart policy. The planner's own exit ends the run: 0 the task is
    /// complete, `Refused` it refused the trajectory from where the arm was.
    fn reap(&mut self) -> ControlFlow<Exit> {
        let mut i = 0;
        while i < self.procs.len() {
            let Ok(Some(status)) = self.procs[i].child.try_wait() else {
                i += 1;
                continue;
            };
            let p = self.procs.remove(i);
            if p.kind == ProcessKind::Planner && status.code() == Some(0) {
                info!("task complete");
                return Break(Exit::Done);
            }
            if p.kind == ProcessKind::Planner && status.code() == Some(i32::from(Exit::Refused.code())) {
                error!("planner refused the trajectory");
                return Break(Exit::Refused);
            }
            self.sup.event(self.tick, p.kind.name(), EventKind::Died, &status.to_string());
            // Its Health said why, unless that was missed; a restart would write no better.
            if p.kind == ProcessKind::Recorder && status.code() == Some(i32::from(Exit::LogLost.code())) {
                return Break(self.log_lost("its exit code says so (see recorder.log if it could be written)"));
            }
            match p.kind {
                ProcessKind::HalSim => {
                    error!("hal-sim (the hardware) died: stopping");
                    return Break(Exit::ProcessFailed);
                }
                ProcessKind::Servo => self.servo_watch.died(),
                kind => self.restart(kind)?,
            }
        }
        Continue(())
    }

    fn restart(&mut self, kind: ProcessKind) -> ControlFlow<Exit> {
        let Some(spec) = self.specs.iter().find(|s| s.kind == kind) else { return Continue(()) };
        match self.sup.restart(self.tick, spec, &self.node, &self.health) {
            Ok(p) => {
                self.procs.push(p);
                Continue(())
            }
            Err(e) => {
                error!("{e}");
                Break(Exit::ProcessFailed)
            }
        }
    }

    /// The servo under the watchdog: a stop is followed by the restart at once when the
    /// watchdog has expired.
    fn servo_policy(&mut self) -> ControlFlow<Exit> {
        loop {
            match self.servo_watch.action() {
                ServoAction::Nothing => return Continue(()),
                ServoAction::Stop => {
                    if let Some(pos) = self.procs.iter().position(|p| p.kind == ProcessKind::Servo) {
                        let mut p = self.procs.remove(pos);
                        self.sup.event(self.tick, p.kind.name(), EventKind::Stopped, "watchdog expired under it");
                        stop(&mut p);
                    }
                    self.servo_watch.stopped();
                }
                ServoAction::Restart => {
                    self.restart(ProcessKind::Servo)?;
                    // What was published while it started is not its doing.
                    self.read_feedback();
                    self.servo_watch.restarted(self.tick);
                    return Continue(());
                }
            }
        }
    }

    /// The run log cannot be written: the run cannot go on unrecorded.
    fn log_lost(&mut self, why: &str) -> Exit {
        let what = format!("cannot write the run log in {}: {why}", self.sup.run_dir.display());
        error!("the recorder {what}; holding the arm, then stopping");
        self.sup.event(self.tick, ProcessKind::Recorder.name(), EventKind::LogLost, &what);
        Exit::LogLost
    }

    /// Bring the arm to rest under control before the ordered stop: stop the planner, so
    /// the setpoint stream ends and the servo holds the cable positions it measures when
    /// the stream goes stale (its safety contract), and wait until it says it holds (at
    /// most HOLD_WAIT). The ordered stop that follows disables the drives, and the
    /// self-locking lead screws keep the arm where it was held. Disabling the drives at
    /// once instead would leave the arm wherever friction stops it mid-motion. In
    /// lockstep the clock waits for the stream, so the simulated arm stops with the
    /// planner: nothing to wait for.
    pub fn hold(&mut self, lockstep: bool) {
        if let Some(pos) = self.procs.iter().position(|p| p.kind == ProcessKind::Planner) {
            let mut planner = self.procs.remove(pos);
            stop(&mut planner);
            self.sup.event(self.tick, planner.kind.name(), EventKind::Stopped, "to hold the arm");
        }
        if lockstep {
            return;
        }
        let deadline = Instant::now() + HOLD_WAIT;
        while Instant::now() < deadline {
            self.read_feedback();
            while let Ok(Some(h)) = self.health.try_recv() {
                if h.kind == ProcessKind::Servo as u8 && h.fault() == Some(Fault::SetpointHold) {
                    self.sup.event(
                        h.tick,
                        ProcessKind::Servo.name(),
                        EventKind::Held,
                        "holding the measured positions",
                    );
                    return;
                }
            }
            self.feedback.wait(Duration::from_millis(10)).ok();
        }
        warn!("the servo did not report a hold within {HOLD_WAIT:?}: stopping anyway");
    }

    /// Stop in order: the clock first, then the servo, the solver, the planner, the log.
    /// A completed run's part that records the other host's real-time pair (the
    /// operator's, by default): wait until that pair has ended on the other host, at
    /// most `PEER_END_WAIT`, before this host's recorder stops. Its planner ends the task
    /// as soon as it sees the clock pass the last setpoint, while the arm's last samples
    /// are still crossing: measured, the base's bridge had sent 19 832 samples and this
    /// one received 19 046 when the operator stopped first, and the report lacked the
    /// servo's last 175 ticks (the lockstep run across two hosts then differed from the
    /// run on one). The base's bridge forwards every sample within its 2 ms wait, long
    /// before it drops a dead process's token (every 50 ms): after, sent = received.
    pub fn await_peer_end(&mut self) {
        let Some(part) = &mut self.part else { return };
        if part.split.is_local(Place::Process(ProcessKind::Servo))
            || !part.split.is_local(Place::Process(ProcessKind::Recorder))
        {
            return;
        }
        let ended = |s: &LinkStatus| {
            s.link_up == 0 || !(s.remote_alive(ProcessKind::Servo) || s.remote_alive(ProcessKind::HalSim))
        };
        let what = "the other host's servo and hal-sim to end";
        if let Err(e) = part.link.await_until(&self.node, &mut part.bridge, what, PEER_END_WAIT, ended) {
            warn!("{e}: stopping, the record may lack the other host's last samples");
        }
    }

    pub fn stop_all(&mut self) {
        for kind in cdhrm_shared::dataflow::stop_order() {
            if let Some(p) = self.procs.iter_mut().find(|p| p.kind == kind) {
                // A process left SIGSTOPped by an injection must be resumed to hear SIGTERM.
                // SAFETY: signalling our own child by pid.
                unsafe { libc::kill(p.child.id() as i32, libc::SIGCONT) };
                stop(p);
            }
        }
        // Last: what this host's processes said last crosses before the link goes.
        if let Some(part) = &mut self.part {
            stop_child(&mut part.bridge, "bridge");
        }
    }
}

/// Whether the bridge exited refusing its peer (a restart would only be refused again).
fn refused(status: std::process::ExitStatus) -> bool {
    status.code() == Some(Exit::BadConfig as i32)
}
