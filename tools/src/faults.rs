//! The fault campaign: each scenario runs the real processes through the launcher, with
//! a real signal injected at a tick (or a bad input), and is judged from what the run log
//! and the supervision record say happened. `cdhrm-faults` runs them all; the system tests
//! run each one and assert it passes.

mod around;
mod contact;
mod ethercat;
mod link;

use crate::error::{context, failed, ToolError};
use crate::log::{self, Record};
use cdhrm_launcher::supervision::{self, EventKind};
use cdhrm_runlog::counts::RunCounts;
use cdhrm_runlog::ticks::ticks_of;
use cdhrm_shared::faults::{HardwareFault, HwFault};
use cdhrm_shared::{Exit, Fault, ProcessKind};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

/// The default DAQ watchdog, ticks, and the hold-drift bound of the safety contract.
const WATCHDOG_TICKS: u64 = 5;
const MAX_HOLD_DRIFT_M: f64 = 10e-6;
/// Where the injections land: mid-trajectory of the "-" task (4 s, pen on the board
/// from about 1.9 s).
const FAULT_TICK: u64 = 2000;
/// The channel hardware faults hit (0-based; the paper's cable 14, on joint 5).
const FAULT_CABLE: usize = 13;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    KillServo,
    StopServo,
    KillHalSim,
    StopHalSim,
    KillPlanner,
    KillKinematics,
    KillRecorder,
    KillPlannerLockstep,
    KillKinematicsLockstep,
    StopPlanner,
    StopKinematics,
    BadConfig,
    NanWaypoint,
    UnreachableWaypoint,
    TooFastWaypoint,
    EncoderStuck,
    EncoderJump,
    MotorStall,
    DriveFault,
    CableBreak,
    ClockStall,
    KillLauncher,
    KillLauncherStartUp,
    FullDisk,
    LostLogDir,
    RacingLaunchers,
    BadHwFault,
    LinkCut,
    LossyLink,
    KillBridge,
    EcatKillMaster,
    EcatUnplug,
    EcatDriveFault,
    EcatBusError,
    EcatWrongDrive,
    Contact,
}

/// Every scenario of the campaign, in its order.
pub const ALL: [Kind; 36] = {
    let mut all = [Kind::KillServo; 36];
    let mut k = 0;
    while k < SCENARIOS.len() {
        all[k] = SCENARIOS[k].kind;
        k += 1;
    }
    all
};

/// What a scenario injects through the launcher (`--inject`), at FAULT_TICK.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Signal {
    /// SIGKILL the process.
    Kill(&'static str),
    /// SIGSTOP it, SIGCONT this many ms later.
    Stop(&'static str, u64),
}

/// One scenario: its row of the campaign and how it is run.
#[derive(Debug, Clone, Copy)]
pub struct Scenario {
    pub kind: Kind,
    pub name: &'static str,
    signal: Option<Signal>,
    /// The simulated hardware fault, and the fault code the servo must name for it.
    hardware: Option<(HardwareFault, Fault)>,
    /// Run in lockstep (deterministic ticks). Not the recorder: at 20x real time its
    /// restart outlasts the topics' history, so the few samples its dead predecessor had
    /// queued but not drained are lost.
    lockstep: bool,
    /// On the simulated arm behind emulated EtherCAT drives (`--hal ethercat`).
    ethercat: bool,
    /// Bad input: refused before anything starts.
    bad_input: bool,
}

impl Scenario {
    const fn new(kind: Kind, name: &'static str) -> Self {
        Self { kind, name, signal: None, hardware: None, lockstep: false, ethercat: false, bad_input: false }
    }
    const fn kill(self, process: &'static str) -> Self {
        Self { signal: Some(Signal::Kill(process)), ..self }
    }
    const fn stop(self, process: &'static str, ms: u64) -> Self {
        Self { signal: Some(Signal::Stop(process, ms)), ..self }
    }
    const fn hw(self, injected: HardwareFault, fault: Fault) -> Self {
        Self { hardware: Some((injected, fault)), ..self }
    }
    const fn in_lockstep(self) -> Self {
        Self { lockstep: true, ..self }
    }
    const fn on_ethercat(self) -> Self {
        Self { ethercat: true, ..self }
    }
    const fn refused(self) -> Self {
        Self { bad_input: true, ..self }
    }
}

/// The campaign, one row per scenario.
pub const SCENARIOS: [Scenario; 36] = [
    Scenario::new(Kind::EncoderStuck, "encoder stuck (cable 14)").hw(HardwareFault::EncoderStuck, Fault::EncoderStuck),
    Scenario::new(Kind::EncoderJump, "encoder jump (cable 14)").hw(HardwareFault::EncoderJump, Fault::EncoderJump),
    Scenario::new(Kind::MotorStall, "motor stall (cable 14)").hw(HardwareFault::MotorStall, Fault::MotorStall),
    Scenario::new(Kind::DriveFault, "drive fault (cable 14)").hw(HardwareFault::DriveFault, Fault::DriveFault),
    Scenario::new(Kind::CableBreak, "cable break (cable 14)").hw(HardwareFault::CableBreak, Fault::CableBreak),
    Scenario::new(Kind::ClockStall, "sample-clock stall 100 ms"),
    Scenario::new(Kind::Contact, "contact with an obstacle the planner was not told of").in_lockstep(),
    Scenario::new(Kind::KillServo, "SIGKILL servo").kill("servo"),
    Scenario::new(Kind::StopServo, "SIGSTOP servo 100 ms").stop("servo", 100),
    Scenario::new(Kind::KillHalSim, "SIGKILL hal-sim").kill("hal-sim"),
    Scenario::new(Kind::StopHalSim, "SIGSTOP hal-sim 100 ms").stop("hal-sim", 100),
    Scenario::new(Kind::KillPlanner, "SIGKILL planner").kill("planner"),
    Scenario::new(Kind::KillKinematics, "SIGKILL kinematics").kill("kinematics"),
    Scenario::new(Kind::KillRecorder, "SIGKILL recorder").kill("recorder"),
    Scenario::new(Kind::KillPlannerLockstep, "SIGKILL planner (lockstep)").kill("planner").in_lockstep(),
    Scenario::new(Kind::KillKinematicsLockstep, "SIGKILL kinematics (lockstep)").kill("kinematics").in_lockstep(),
    Scenario::new(Kind::StopPlanner, "SIGSTOP planner 400 ms").stop("planner", 400),
    Scenario::new(Kind::StopKinematics, "SIGSTOP kinematics 400 ms").stop("kinematics", 400),
    Scenario::new(Kind::BadConfig, "bad config (NaN gain, negative radius)").refused(),
    Scenario::new(Kind::NanWaypoint, "NaN in a waypoint file").refused(),
    Scenario::new(Kind::UnreachableWaypoint, "unreachable waypoint").refused(),
    Scenario::new(Kind::TooFastWaypoint, "too-fast waypoint timing").refused(),
    Scenario::new(Kind::BadHwFault, "bad --hw-fault (a typo)").refused(),
    Scenario::new(Kind::KillLauncher, "SIGKILL launcher mid-task"),
    Scenario::new(Kind::KillLauncherStartUp, "SIGKILL launcher during start-up"),
    Scenario::new(Kind::FullDisk, "disk full mid-task"),
    Scenario::new(Kind::LostLogDir, "run directory removed mid-task"),
    Scenario::new(Kind::RacingLaunchers, "two launchers racing for a domain"),
    Scenario::new(Kind::LinkCut, "link cut 500 ms (two hosts)"),
    Scenario::new(Kind::LossyLink, "link 20 % loss, 50 ms delay, 1 s (two hosts)"),
    Scenario::new(Kind::KillBridge, "SIGKILL bridge (base host)"),
    Scenario::new(Kind::EcatKillMaster, "SIGKILL EtherCAT master").on_ethercat(),
    Scenario::new(Kind::EcatUnplug, "EtherCAT cable pulled mid-task").on_ethercat(),
    Scenario::new(Kind::EcatDriveFault, "EtherCAT drive fault (cable 14)")
        .hw(HardwareFault::DriveFault, Fault::DriveFault)
        .on_ethercat(),
    Scenario::new(Kind::EcatBusError, "EtherCAT drive leaves OP (cable 14)").on_ethercat(),
    Scenario::new(Kind::EcatWrongDrive, "EtherCAT drive of the wrong identity (cable 7)").on_ethercat(),
];

impl Kind {
    fn scenario(self) -> &'static Scenario {
        SCENARIOS.iter().find(|s| s.kind == self).expect("every kind has its row (a test checks)")
    }

    pub fn name(self) -> &'static str {
        self.scenario().name
    }

    /// The simulated hardware fault of this scenario, and the fault code the servo must
    /// name for it.
    fn hardware(self) -> Option<(HardwareFault, Fault)> {
        self.scenario().hardware
    }

    fn lockstep(self) -> bool {
        self.scenario().lockstep
    }

    fn is_ethercat(self) -> bool {
        self.scenario().ethercat
    }

    fn is_bad_input(self) -> bool {
        self.scenario().bad_input
    }

    fn inject(self) -> Option<String> {
        let t = FAULT_TICK;
        self.scenario().signal.map(|signal| match signal {
            Signal::Kill(process) => format!("kill:{process}@{t}"),
            Signal::Stop(process, ms) => format!("stop:{process}@{t}+{ms}"),
        })
    }
}

/// One row of the campaign table.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub scenario: String,
    pub detected: bool,
    pub detected_by: String,
    pub detection_ticks: Option<u64>,
    pub detection_ms: Option<f64>,
    pub max_excursion_m: f64,
    pub final_state: String,
    pub frames_lost: u64,
    pub pass: bool,
    pub detail: String,
    /// A supervision event before the fault was injected (a watchdog trip when a shared
    /// VM's CPU was taken from the real-time pair for milliseconds, say): the run then
    /// measured the machine as well as the fault. See [`run_undisturbed`].
    pub disturbed: Option<String>,
}

/// A gap of this many periods between two of hal-sim's samples is a machine stall.
const MACHINE_STALL_PERIODS: f64 = 5.0;

/// Attempts [`run_undisturbed`] makes at most.
pub const ATTEMPTS: usize = 3;

/// [`run`], repeated (up to [`ATTEMPTS`] in all) while a run fails having been disturbed
/// by the machine (a supervision event before its fault was injected, or hal-sim's own
/// sample clock stalled for several periods); a run that fails undisturbed, or passes, is
/// final.
/// Every disturbance is kept in the returned outcome's detail.
pub fn run_undisturbed(kind: Kind, bin_dir: &Path, runs_dir: &Path) -> Outcome {
    let mut disturbances = Vec::new();
    loop {
        let mut o = run(kind, bin_dir, runs_dir);
        let retry = !o.pass && disturbances.len() + 1 < ATTEMPTS;
        if let Some(d) = o.disturbed.clone().filter(|_| !o.pass) {
            disturbances.push(d);
        }
        if !retry || o.disturbed.is_none() {
            if !disturbances.is_empty() {
                o.detail = format!("{}; repeated after: {}", o.detail, disturbances.join("; "));
            }
            return o;
        }
    }
}

/// What a launcher exit code means.
pub(crate) fn final_state(code: Option<i32>) -> String {
    let Some(code) = code else { return "killed".into() };
    match Exit::from_code(code) {
        Some(Exit::Done) => "completed".into(),
        Some(Exit::BadConfig) => "refused: bad config, nothing started".into(),
        Some(Exit::Refused) => "refused: trajectory, nothing started".into(),
        Some(Exit::ProcessFailed) => "stopped: process failed".into(),
        Some(Exit::Faults) => "safe stop: fault named".into(),
        Some(Exit::Recovered) => "completed after restarts".into(),
        Some(Exit::LogLost) => "held, then stopped: run log lost".into(),
        Some(Exit::DomainBusy) => "refused: domain in use".into(),
        _ => format!("exit {code}"),
    }
}

/// The launcher command of scenario `kind`, run `id` under `runs_dir` (writing the bad
/// input files its refusal scenarios need).
fn launch_command(kind: Kind, bin_dir: &Path, runs_dir: &Path, id: &str) -> Result<Command, ToolError> {
    std::fs::create_dir_all(runs_dir).map_err(context(runs_dir.display()))?;
    let mut cmd = Command::new(bin_dir.join("cdhrm-launch"));
    cmd.arg("--bin-dir").arg(bin_dir).arg("--runs-dir").arg(runs_dir).args(["--run-id", id]);
    cmd.args(["--domain", &format!("faults-{id}-{}", std::process::id())]);
    let input = runs_dir.join(format!("{id}.input"));
    match kind {
        Kind::BadConfig => {
            std::fs::write(&input, "[arm]\ntube_radius_m = -0.01\n[servo]\nkp = nan\n")
                .map_err(context(input.display()))?;
            cmd.arg("--config").arg(&input);
        }
        Kind::NanWaypoint | Kind::UnreachableWaypoint | Kind::TooFastWaypoint => {
            let text = match kind {
                Kind::NanWaypoint => "x,y,z\n0.6,0.0,0.0\n0.6,NaN,0.0\n",
                Kind::UnreachableWaypoint => "x,y,z\n0.2,0.0,0.0\n",
                _ => "x,y,z,t\n0.6,0.0,0.0,0\n0.6,0.1,0.0,0.3\n",
            };
            let file = input.with_extension("csv");
            std::fs::write(&file, text).map_err(context(file.display()))?;
            cmd.arg("--waypoints").arg(&file);
        }
        Kind::ClockStall => {
            cmd.args(["--text", "-", "--hw-fault", &format!("clock-stall@{FAULT_TICK}+100")]);
        }
        Kind::BadHwFault => {
            cmd.args(["--text", "-", "--hw-fault", "motor-stal:3@2000"]);
        }
        Kind::Contact => {
            let file = input.with_extension("toml");
            std::fs::write(&file, contact::HIDDEN_OBSTACLE).map_err(context(file.display()))?;
            cmd.arg("--config").arg(&file).args(["--text", "-", "--lockstep"]);
        }
        _ if kind.is_ethercat() => {
            cmd.args(["--hal", "ethercat", "--text", "-"]).args(ethercat::options(kind));
        }
        _ => match (kind.hardware(), kind.inject()) {
            // Cable 14 (joint 5) moves throughout the stroke, so a missing motion shows.
            (Some((fault, _)), _) => {
                let hw_fault = HwFault::Channel { fault, cable: FAULT_CABLE, tick: FAULT_TICK };
                cmd.args(["--text", "-", "--hw-fault", &hw_fault.to_string()]);
            }
            (None, Some(inject)) => {
                cmd.args(["--text", "-", "--inject", &inject]);
                if kind.lockstep() {
                    cmd.arg("--lockstep");
                }
            }
            (None, None) => return Err(failed(format!("{}: neither a hardware fault nor an injection", kind.name()))),
        },
    }
    Ok(cmd)
}

/// The campaign's id of scenario `kind`: its run directory's name.
fn run_id(kind: Kind) -> String {
    if kind == Kind::KillLauncherStartUp {
        return "sigkill-launcher-start-up".into();
    }
    if kind.is_ethercat() {
        return format!("ethercat-{kind:?}").to_lowercase();
    }
    let mut id = kind.name().split(' ').take(2).collect::<Vec<_>>().join("-").to_lowercase().replace(['(', ')'], "");
    if kind.lockstep() {
        id.push_str("-lockstep");
    }
    id
}

impl Outcome {
    fn new(kind: Kind, final_state: String) -> Self {
        Outcome {
            scenario: kind.name().into(),
            detected: false,
            detected_by: String::new(),
            detection_ticks: None,
            detection_ms: None,
            max_excursion_m: 0.0,
            final_state,
            frames_lost: 0,
            pass: false,
            detail: String::new(),
            disturbed: None,
        }
    }

    /// Detected at `tick`, `from` ticks after the fault, with ticks of `dt` s.
    fn detected_after(&mut self, ticks: u64, dt: f64) {
        self.detection_ticks = Some(ticks);
        self.detection_ms = Some(ticks as f64 * dt * 1e3);
    }
}

/// Run one scenario with the binaries in `bin_dir`, its run under `runs_dir`, and judge
/// it from the launcher's exit code, its supervision events and the run log.
pub fn run(kind: Kind, bin_dir: &Path, runs_dir: &Path) -> Outcome {
    let id = run_id(kind);
    match kind {
        Kind::KillLauncher | Kind::KillLauncherStartUp => return around::kill_launcher(kind, bin_dir, runs_dir, &id),
        Kind::FullDisk => return around::full_disk(bin_dir, runs_dir, &id),
        Kind::LostLogDir => return around::lost_log_dir(bin_dir, runs_dir, &id),
        Kind::RacingLaunchers => return around::racing_launchers(bin_dir, runs_dir, &id),
        Kind::LinkCut | Kind::LossyLink | Kind::KillBridge => return link::link_fault(kind, bin_dir, runs_dir, &id),
        _ => {}
    }
    let run_dir = runs_dir.join(&id);
    let _ = std::fs::remove_dir_all(&run_dir);
    let launched =
        launch_command(kind, bin_dir, runs_dir, &id).and_then(|mut cmd| cmd.output().map_err(context("cdhrm-launch")));
    let out = match launched {
        Ok(out) => out,
        Err(e) => {
            let mut o = Outcome::new(kind, "not started".into());
            o.detail = e.to_string();
            return o;
        }
    };
    let mut o = Outcome::new(kind, final_state(out.status.code()));
    let exit = out.status.code().and_then(Exit::from_code);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    if kind.is_bad_input() {
        judge_refusal(kind, &mut o, exit, &stderr, &run_dir);
        return o;
    }
    let said = ethercat::Said::read(&run_dir, &stderr);
    if kind == Kind::EcatWrongDrive {
        ethercat::judge_wrong_drive(&mut o, exit, &said);
        return o;
    }
    let Ok(log) = cdhrm_runlog::run::read_run(&run_dir) else {
        o.detail = format!("no readable log; launcher said: {}", stderr.lines().last().unwrap_or(""));
        return o;
    };
    let events = match supervision::read(&run_dir) {
        Ok(events) => events,
        Err(e) => {
            o.detail = e.to_string();
            return o;
        }
    };
    let run = Judged::new(kind, &log, events, exit);
    if kind.is_ethercat() {
        run.judge_common(&mut o);
        let config = log.header.config();
        let cables = config.as_ref().map_or(15, |c| c.arm.cables());
        let sm_watchdog_ms = config.as_ref().map_or(10.0, |c| c.ethercat.sm_watchdog_ms);
        run.judge_ethercat(&mut o, &said, cables, sm_watchdog_ms);
    } else if kind == Kind::Contact {
        run.judge_common(&mut o);
        run.judge_contact(&mut o, contact::true_touch(&log).as_ref());
    } else {
        run.judge(&mut o, || uninterrupted_stream(bin_dir, runs_dir));
    }
    o
}

/// Bad input: refused before anything started, naming what was wrong.
fn judge_refusal(kind: Kind, o: &mut Outcome, exit: Option<Exit>, stderr: &str, run_dir: &Path) {
    let (want_code, by, needle) = match kind {
        Kind::BadConfig => (Exit::BadConfig, "launcher config check", "arm.tube_radius_m = -0.01"),
        Kind::NanWaypoint => (Exit::Refused, "planner whole-trajectory check", "y = NaN is not finite"),
        Kind::UnreachableWaypoint => (Exit::Refused, "planner whole-trajectory check", "unreachable"),
        Kind::BadHwFault => (Exit::BadConfig, "launcher option check", "--hw-fault = 'motor-stal:3@2000'"),
        _ => (Exit::Refused, "planner whole-trajectory check", "above planner.max_"),
    };
    o.detected = exit == Some(want_code) && stderr.contains(needle);
    o.detected_by = by.into();
    o.detected_after(0, 0.0);
    let started = run_dir.join("log.bin").exists();
    o.pass = o.detected && !started;
    o.detail = if started { "a process was started".into() } else { format!("message names '{needle}'") };
}

/// A finished run with a fault in it: what its log and events show.
struct Judged {
    kind: Kind,
    a: Analysis,
    events: Vec<supervision::Event>,
    exit: Option<Exit>,
    dt: f64,
    /// The tick the fault was injected at.
    injected: u64,
}

impl Judged {
    fn new(kind: Kind, log: &log::Log, events: Vec<supervision::Event>, exit: Option<Exit>) -> Self {
        let dt = log.header.config().map_or(1e-3, |c| c.clock.period_s());
        let injected = events.iter().find(|e| e.event == EventKind::Injected).map_or(FAULT_TICK, |e| e.tick);
        Self { kind, a: Analysis::of(log), events, exit, dt, injected }
    }

    fn event_tick(&self, process: &str, event: EventKind) -> Option<u64> {
        self.events.iter().find(|e| e.process == process && e.event == event).map(|e| e.tick)
    }

    /// What every run is judged on: whether the machine disturbed it, and whether
    /// anything published before the fault is missing from the log (a dead recorder loses
    /// only what was published while it was dead; a stalled clock samples nothing from
    /// its first stalled tick on).
    fn judge_common(&self, o: &mut Outcome) {
        o.disturbed = self.disturbance();
        let until = if self.kind == Kind::ClockStall { self.injected - 1 } else { self.injected };
        o.frames_lost = self.a.missing_ticks(until);
    }

    /// Judge a run of a process or hardware fault (the EtherCAT ones need the drives'
    /// own words: [`Judged::judge_ethercat`]); `reference` runs the task without a fault,
    /// for the restarts in lockstep (called for those alone).
    fn judge(&self, o: &mut Outcome, reference: impl FnOnce() -> Result<Stream, ToolError>) {
        self.judge_common(o);
        match self.kind {
            Kind::EncoderStuck | Kind::EncoderJump | Kind::MotorStall | Kind::DriveFault | Kind::CableBreak => {
                self.judge_hardware_fault(o)
            }
            Kind::KillServo | Kind::StopServo => self.judge_servo_loss(o),
            Kind::ClockStall => self.judge_clock_stall(o),
            Kind::KillHalSim => self.judge_hal_sim_death(o),
            Kind::StopHalSim => self.judge_hal_sim_stop(o),
            Kind::KillPlanner
            | Kind::KillKinematics
            | Kind::KillRecorder
            | Kind::KillPlannerLockstep
            | Kind::KillKinematicsLockstep => {
                // Only lockstep repeats to the µm: a real-time run is its own reference.
                let reference = if self.kind.lockstep() { reference() } else { Ok(Stream::new()) };
                match reference {
                    Ok(reference) => self.judge_restart(o, &reference),
                    Err(e) => o.detail = format!("no uninterrupted run to compare with: {e}"),
                }
            }
            Kind::StopPlanner | Kind::StopKinematics => self.judge_hold(o),
            other => o.detail = format!("{} is not judged from its log alone", other.name()),
        }
    }

    /// Whether the machine, not the fault, disturbed the run: a supervision event before
    /// the fault, or hal-sim's own sample clock (pinned, SCHED_FIFO) stalling for several
    /// periods (a VM's CPU taken away), except where the fault stalls it itself: a
    /// stopped or stalled hal-sim from its injection for its 100 ms and as long again to
    /// catch up (a 6 ms stall 1.4 s after a SIGSTOP of hal-sim tripped the watchdog), a
    /// killed one from its death on. A lockstep clock waits for its neighbours by design.
    fn disturbance(&self) -> Option<String> {
        let injected = self.injected;
        let early = self.events.iter().find(|e| e.event != EventKind::Injected && e.tick < injected).map(|e| {
            format!("{} {} at tick {} ({}), before the fault at tick {injected}", e.process, e.event, e.tick, e.detail)
        });
        if early.is_some() || self.kind.lockstep() {
            return early;
        }
        let own_stall = match self.kind {
            Kind::StopHalSim | Kind::ClockStall => Some(injected..injected + (0.2 / self.dt).round() as u64),
            Kind::KillHalSim | Kind::EcatKillMaster | Kind::EcatUnplug | Kind::EcatBusError => Some(injected..u64::MAX),
            _ => None,
        };
        let (gap_ns, gap_tick) = self.a.longest_sample_gap_outside(own_stall);
        (gap_ns as f64 > MACHINE_STALL_PERIODS * self.dt * 1e9).then(|| {
            format!("hal-sim's own sample clock stalled {:.1} ms before tick {gap_tick}", gap_ns as f64 * 1e-6)
        })
    }

    fn judge_hardware_fault(&self, o: &mut Outcome) {
        let want = self.kind.hardware().map(|(_, fault)| fault);
        o.detected_by = "servo (hardware-fault monitor) → safe stop".into();
        if let Some((tick, cable)) = self.a.servo_fault {
            // A broken cable leaves its joint on two cables, which cannot both pull for
            // most loads: whichever of the joint's cables pulls in first shows the lost
            // load. Every other fault must name cable 14 itself.
            let named_right =
                if self.kind == Kind::CableBreak { cable / 3 == FAULT_CABLE / 3 } else { cable == FAULT_CABLE };
            o.detected = self.a.servo_fault_code.is_some() && self.a.servo_fault_code == want && named_right;
            o.detected_after(tick.saturating_sub(FAULT_TICK), self.dt);
            // How far the real cables moved after the fault: the truth, as a faulty
            // encoder's reading is exactly what cannot be trusted.
            o.max_excursion_m = self.a.true_excursion_from(tick);
            let code = self.a.servo_fault_code.map_or("nothing", Fault::name);
            o.detail = format!("named: {code} on cable {} (joint {})", cable + 1, cable / 3 + 1);
        }
        o.pass = o.detected
            && self.exit == Some(Exit::Faults)
            && o.frames_lost == 0
            && o.max_excursion_m <= MAX_SAFE_STOP_EXCURSION_M;
    }

    fn judge_servo_loss(&self, o: &mut Outcome) {
        o.detected_by = "DAQ watchdog (hal-sim), then launcher".into();
        let Some((last_command, expired)) = self.a.watchdog_expiry() else { return };
        let excused = self.a.overruns.range(last_command + 1..=expired).count() as u64;
        let ticks = expired - last_command - excused;
        o.detected = true;
        o.detected_after(ticks, self.dt);
        o.max_excursion_m = self.a.excursion_from(last_command, expired + 100);
        let disabled = self.a.disabled_at(expired);
        // Bumpless restart: the new servo's reference joins the stream (which moved on
        // during the outage) without a step.
        let step = self.a.resume_jump_after(expired);
        o.pass = ticks <= WATCHDOG_TICKS + 1
            && disabled
            && self.exit == Some(Exit::Recovered)
            && o.frames_lost == 0
            && step <= MAX_RESUME_STEP_M;
        o.detail = format!(
            "drives disabled: {disabled}; new servo re-armed: {}; its reference joins the stream with steps <= {:.1} µm/tick",
            self.a.rearmed_after(expired),
            step * 1e6
        );
    }

    /// No samples, so no commands: the board's watchdog counts the silence, the drives
    /// stop on the held outputs, and the servo is replaced to re-arm it.
    fn judge_clock_stall(&self, o: &mut Outcome) {
        o.detected_by = "DAQ watchdog (hal-sim), servo (feedback stale), then launcher".into();
        let last_command = self.a.commands.range(..=self.injected).next_back().copied();
        let (Some(last_command), Some(tripped)) = (last_command, self.a.watchdog_tripped) else { return };
        let ticks = tripped.saturating_sub(last_command);
        o.detected = true;
        o.detected_after(ticks, self.dt);
        let resumed = self.a.feedback.range(self.injected + 1..).next().map_or(self.injected, |(t, _)| *t);
        o.max_excursion_m = self.a.excursion_from(last_command, resumed + 100);
        let disabled = self.a.disabled_at(resumed);
        let stale = self.a.servo_stale_reported;
        o.pass = ticks <= WATCHDOG_TICKS + 1
            && disabled
            && stale
            && self.exit == Some(Exit::Recovered)
            && o.frames_lost == 0;
        o.detail = format!(
            "samples resumed at tick {resumed} with drives disabled: {disabled}; servo saw stale feedback: {stale}"
        );
    }

    fn judge_hal_sim_death(&self, o: &mut Outcome) {
        o.detected_by = "servo (feedback stale), launcher (waitpid)".into();
        let died = self.event_tick(ProcessKind::HalSim.name(), EventKind::Died);
        o.detected = died.is_some();
        if let Some(d) = died {
            o.detected_after(d.saturating_sub(self.injected), self.dt);
        }
        // With no samples the servo has nothing to answer: no command after the last
        // sample, i.e. it stopped commanding at once.
        let after = self.a.commands.range(self.a.last_feedback + 1..).count();
        o.pass = o.detected && after == 0 && self.exit == Some(Exit::ProcessFailed) && o.frames_lost == 0;
        o.detail = format!("commands after the last sample: {after}");
    }

    fn judge_hal_sim_stop(&self, o: &mut Outcome) {
        o.detected_by = "servo (feedback stale); hal-sim counts its own overrun".into();
        let stale = self.a.servo_stale_reported;
        o.detected = stale;
        let tripped = self.a.watchdog_expiry().is_some();
        o.pass = stale && !tripped && self.exit == Some(Exit::Done) && o.frames_lost == 0;
        o.detail = format!("watchdog trips: {}", u8::from(tripped));
    }

    /// A killed planner, solver or recorder is restarted, and the arm goes on as if
    /// nothing had died: over the outage (from the kill to RECOVERY_TICKS after the
    /// restart) the servo's reference stays within MAX_HOLD_DRIFT_M of the uninterrupted
    /// stream: in lockstep, what a run without the fault sent for the same task tick; in
    /// real time, what the dead process had sent (the restarted one sends the ticks its
    /// predecessor had streamed ahead again) and the stream the servo was sent.
    fn judge_restart(&self, o: &mut Outcome, uninterrupted: &Stream) {
        let name = match self.kind {
            Kind::KillPlanner | Kind::KillPlannerLockstep => ProcessKind::Planner.name(),
            Kind::KillKinematics | Kind::KillKinematicsLockstep => ProcessKind::Kinematics.name(),
            _ => ProcessKind::Recorder.name(),
        };
        o.detected_by = "launcher (waitpid), restarted".into();
        let died = self.event_tick(name, EventKind::Died);
        o.detected = died.is_some() && self.event_tick(name, EventKind::Restarted).is_some();
        if let Some(d) = died {
            o.detected_after(d.saturating_sub(self.injected), self.dt);
        }
        let restarted = self.event_tick(name, EventKind::Restarted).unwrap_or(self.injected);
        let window = self.injected..=restarted + RECOVERY_TICKS;
        let (deviation, how) = if self.kind.lockstep() {
            (
                self.a.deviation_from(uninterrupted, window.clone()),
                "reference vs an uninterrupted lockstep run".to_string(),
            )
        } else {
            // Real time is not repeatable to the µm (the straight start is singular), so
            // the run is its own reference: the servo followed what it was sent, and what
            // a restarted process sent again matches what its predecessor had sent.
            let (followed, resent) = self.a.resent_deviation(window.clone());
            let needs_resent = name != ProcessKind::Recorder.name();
            let deviation = match resent {
                Some(r) => Some(followed.max(r)),
                None if !needs_resent => Some(followed),
                None => None,
            };
            let resent = resent.map_or("nothing sent again".into(), |r| format!("{:.2} µm", r * 1e6));
            (deviation, format!("reference vs its stream {:.2} µm, sent again vs first sent {resent}", followed * 1e6))
        };
        o.max_excursion_m = deviation.unwrap_or(f64::INFINITY);
        let hold = self
            .a
            .hold_drift()
            .map_or("none".to_string(), |(_, ticks, d)| format!("{ticks} ticks, drift {:.2} µm", d * 1e6));
        o.detail = format!("over ticks {}..={}: {how}; hold: {hold}", window.start(), window.end());
        o.pass = o.detected
            && self.exit == Some(Exit::Recovered)
            && o.frames_lost == 0
            && o.max_excursion_m <= MAX_HOLD_DRIFT_M;
    }

    fn judge_hold(&self, o: &mut Outcome) {
        o.detected_by = "servo (setpoint stale → hold measured)".into();
        let Some((start, ticks, drift)) = self.a.hold_drift() else { return };
        o.detected = true;
        o.detected_after(start.saturating_sub(self.injected), self.dt);
        o.max_excursion_m = drift;
        o.detail = format!("held {ticks} ticks");
        o.pass = drift <= MAX_HOLD_DRIFT_M && self.exit == Some(Exit::Done) && o.frames_lost == 0;
    }
}

/// After a restart, the outage is judged this long (1 s at 1 kHz).
const RECOVERY_TICKS: u64 = 1000;

/// A cable setpoint stream by task tick (0 = the stream's first tick).
type Stream = BTreeMap<u64, Vec<f64>>;

/// The "-" task run in lockstep without a fault: the stream every restart is compared
/// with. Planning and the IK are deterministic, so a run without a fault sends the same
/// setpoint for the same task tick in lockstep and in real time.
fn uninterrupted_stream(bin_dir: &Path, runs_dir: &Path) -> Result<Stream, ToolError> {
    let id = "uninterrupted";
    let run_dir = runs_dir.join(id);
    if cdhrm_runlog::run::read_run(&run_dir).is_err() {
        let out = Command::new(bin_dir.join("cdhrm-launch"))
            .arg("--bin-dir")
            .arg(bin_dir)
            .arg("--runs-dir")
            .arg(runs_dir)
            .args(["--run-id", id, "--domain", &format!("faults-{id}-{}", std::process::id())])
            .args(["--text", "-", "--lockstep"])
            .output()
            .map_err(context("cdhrm-launch"))?;
        if !out.status.success() {
            return Err(failed(format!("the uninterrupted run failed ({})", out.status)));
        }
    }
    let log = cdhrm_runlog::run::read_run(&run_dir)?;
    Ok(task_stream(&Analysis::of(&log).stream))
}

/// The largest element-wise difference of two equally long series.
fn largest_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// `stream` keyed by task tick.
fn task_stream(stream: &BTreeMap<u64, Vec<f64>>) -> Stream {
    let first = stream.keys().next().copied().unwrap_or(0);
    stream.iter().map(|(t, d)| (t - first, d.clone())).collect()
}

/// A restarted servo's reference may close its gap to the stream by at most this much
/// per tick: the default resume speed (1 mm/s), plus rounding.
const MAX_RESUME_STEP_M: f64 = 1.01e-6;

/// After a hardware fault is named, the arm must stop within this much true cable motion.
const MAX_SAFE_STOP_EXCURSION_M: f64 = 0.5e-3;

/// What a run log says about a fault.
#[derive(Default)]
struct Analysis {
    commands: BTreeSet<u64>,
    feedback: BTreeMap<u64, (bool, bool)>,
    overruns: BTreeSet<u64>,
    last_feedback: u64,
    measured: BTreeMap<u64, Vec<f64>>,
    holding: BTreeSet<u64>,
    desired: BTreeMap<u64, Vec<f64>>,
    /// The cable setpoint stream, per tick.
    stream: BTreeMap<u64, Vec<f64>>,
    /// Task points by tick (the first sent).
    tasks: BTreeMap<u64, [f64; 3]>,
    /// Ticks whose task point or cable setpoint was sent twice (a restarted process
    /// re-sending what its predecessor had), with the largest difference between the
    /// two, m.
    resent: BTreeMap<u64, f64>,
    servo_stale_reported: bool,
    /// First hardware fault the servo reported: (tick, cable), and its code.
    servo_fault: Option<(u64, usize)>,
    servo_fault_code: Option<Fault>,
    /// Tick hal-sim reported its watchdog expired at.
    watchdog_tripped: Option<u64>,
    truth: BTreeMap<u64, Vec<f64>>,
    /// The fastest slider in the truth's last sample, m/s.
    last_true_speed: f64,
    /// When hal-sim sampled each tick, ns.
    sampled: BTreeMap<u64, u64>,
    /// What every reader of a run counts (its holds, its watchdog trips), counted as the
    /// report counts them.
    counts: RunCounts,
}

impl Analysis {
    fn of(log: &log::Log) -> Self {
        let mut a = Analysis::default();
        for (tick, t) in ticks_of(&log.records, log.header.config().map_or(1e-3, |c| c.clock.period_s())) {
            a.counts.add(tick, &t);
        }
        a.counts.finish();
        for r in &log.records {
            a.add(r);
        }
        a
    }

    /// What `r` says, kept by tick.
    fn add(&mut self, r: &Record) {
        match r {
            Record::Command { tick, .. } => {
                self.commands.insert(*tick);
            }
            Record::Feedback {
                tick, sampled_ns, watchdog_expired, drive_enabled, clock_overrun, displacement, ..
            } => {
                self.sampled.insert(*tick, *sampled_ns);
                self.feedback.insert(*tick, (*watchdog_expired, drive_enabled.iter().any(|e| *e != 0)));
                if *clock_overrun {
                    self.overruns.insert(*tick);
                }
                self.last_feedback = self.last_feedback.max(*tick);
                self.measured.insert(*tick, displacement.to_vec());
            }
            Record::Status { tick, mode, desired, .. } => {
                if *mode == cdhrm_shared::ServoMode::Holding as u8 {
                    self.holding.insert(*tick);
                }
                self.desired.insert(*tick, desired.to_vec());
            }
            Record::Health { .. } => self.add_health(r),
            Record::Truth { tick, displacement, velocity, .. } => {
                self.truth.insert(*tick, displacement.to_vec());
                self.last_true_speed = velocity.iter().fold(0.0, |m, v| m.max(v.abs()));
            }
            Record::Cable { tick, displacement, .. } => {
                // Sent again for a tick (by a restarted solver): against the first.
                if let Some(first) = self.stream.get(tick) {
                    self.resent.insert(*tick, largest_difference(first, displacement));
                } else {
                    self.stream.insert(*tick, displacement.to_vec());
                }
            }
            Record::Task { tick, position, .. } => {
                // Sent again for a tick (by a restarted planner): against the first.
                if let Some(first) = self.tasks.get(tick) {
                    self.resent.insert(*tick, largest_difference(first, position).max(self.resent_at(*tick)));
                } else {
                    self.tasks.insert(*tick, *position);
                }
            }
            _ => {}
        }
    }

    /// The servo's faults (a stale neighbour, the first hardware fault on a cable) and
    /// hal-sim's watchdog expiry, from their health.
    fn add_health(&mut self, r: &Record) {
        match r {
            Record::Health { kind, last_fault, fault_cable, tick, .. }
                if *kind == cdhrm_shared::ProcessKind::Servo as u8 =>
            {
                let fault = Fault::from_code(*last_fault);
                if matches!(fault, Some(Fault::FeedbackStale | Fault::NeighbourDead)) {
                    self.servo_stale_reported = true;
                }
                if let Some((f, cdhrm_shared::FaultDetail::Cable(cable))) =
                    fault.map(|f| (f, f.detail_of(*fault_cable)))
                {
                    if self.servo_fault.is_none() {
                        self.servo_fault = Some((*tick, cable));
                        self.servo_fault_code = Some(f);
                    }
                }
            }
            Record::Health { kind, last_fault, tick, .. }
                if *kind == cdhrm_shared::ProcessKind::HalSim as u8
                    && Fault::from_code(*last_fault) == Some(Fault::WatchdogExpired) =>
            {
                self.watchdog_tripped = self.watchdog_tripped.or(Some(*tick));
            }
            _ => {}
        }
    }

    /// The longest gap between two consecutive samples of hal-sim's own clock, ns, and
    /// the tick after it, leaving out gaps ending on the ticks `skip`.
    fn longest_sample_gap_outside(&self, skip: Option<std::ops::Range<u64>>) -> (u64, u64) {
        let pairs = self.sampled.iter().zip(self.sampled.iter().skip(1));
        pairs
            .filter(|(_, (tick, _))| !skip.as_ref().is_some_and(|s| s.contains(tick)))
            .map(|((_, before), (tick, after))| (after.saturating_sub(*before), *tick))
            .max()
            .unwrap_or((0, 0))
    }

    /// Ticks missing from the log among those up to `until`.
    fn missing_ticks(&self, until: u64) -> u64 {
        let Some(&first) = self.feedback.keys().next() else { return until };
        let present = self.feedback.range(first..=until).count() as u64;
        (until.min(self.last_feedback) + 1 - first).saturating_sub(present)
    }

    /// (last command before the first expiry, tick of the first expired sample).
    fn watchdog_expiry(&self) -> Option<(u64, u64)> {
        let expired = self.counts.first_trip?;
        Some((*self.commands.range(..expired).next_back()?, expired))
    }

    fn disabled_at(&self, tick: u64) -> bool {
        self.feedback.get(&tick).is_some_and(|(_, enabled)| !enabled)
    }

    fn rearmed_after(&self, tick: u64) -> bool {
        self.feedback.range(tick..).any(|(_, (e, _))| !e)
    }

    /// Largest cable motion between `from` and `to` relative to the position at `from`.
    fn excursion_from(&self, from: u64, to: u64) -> f64 {
        let Some(origin) = self.measured.get(&from) else { return 0.0 };
        self.measured
            .range(from..=to)
            .flat_map(|(_, m)| m.iter().zip(origin).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max)
    }

    /// How a restarted servo's reference joins the stream: the larger of its first
    /// reference's distance from the measured positions and the largest per-tick step on
    /// any cable over its first 400 ticks after `tick`: of (reference − stream) while it
    /// tracks, of the reference itself into, during and out of a hold (a new servo holds
    /// where the arm is until its first setpoint arrives, a few ticks, while the stream
    /// moves on). A servo that snapped to a stream which moved on during its outage shows
    /// the whole gap.
    fn resume_jump_after(&self, tick: u64) -> f64 {
        let Some((&first, _)) = self.desired.range(tick + 1..).next() else { return f64::INFINITY };
        let lag = |t: u64| -> Option<Vec<f64>> {
            let (reference, stream) = (self.desired.get(&t)?, self.stream.get(&t)?);
            Some(reference.iter().zip(stream).map(|(r, s)| r - s).collect())
        };
        // Its first reference must be where the arm is: the positions it measured then.
        let start = match (self.desired.get(&first), self.measured.get(&first)) {
            (Some(reference), Some(measured)) => {
                reference.iter().zip(measured).map(|(r, m)| (r - m).abs()).fold(0.0, f64::max)
            }
            _ => f64::INFINITY,
        };
        let step = |t: u64| -> Option<Vec<f64>> {
            if self.holding.contains(&t) || self.holding.contains(&(t - 1)) {
                let (now, before) = (self.desired.get(&t)?, self.desired.get(&(t - 1))?);
                Some(now.iter().zip(before).map(|(a, b)| a - b).collect())
            } else {
                let (now, before) = (lag(t)?, lag(t - 1)?);
                Some(now.iter().zip(before).map(|(a, b)| a - b).collect())
            }
        };
        (first + 1..first + 400).filter_map(step).flatten().map(f64::abs).fold(start, f64::max)
    }

    /// Largest true cable motion after `from` (to the end of the log).
    fn last_true_speed(&self) -> f64 {
        self.last_true_speed
    }

    fn true_excursion_from(&self, from: u64) -> f64 {
        let Some(origin) = self.truth.get(&from) else { return f64::INFINITY };
        self.truth.range(from..).flat_map(|(_, m)| m.iter().zip(origin).map(|(a, b)| (a - b).abs())).fold(0.0, f64::max)
    }

    fn resent_at(&self, tick: u64) -> f64 {
        self.resent.get(&tick).copied().unwrap_or(0.0)
    }

    /// How far the servo's reference is from the stream it was sent over `ticks` (a
    /// hold shows here), and how far what a restarted process sent again is from what
    /// its predecessor had sent for the same ticks (None: nothing was sent again).
    fn resent_deviation(&self, ticks: std::ops::RangeInclusive<u64>) -> (f64, Option<f64>) {
        let followed = self
            .desired
            .range(ticks.clone())
            .filter_map(|(t, r)| Some(largest_difference(r, self.stream.get(t)?)))
            .fold(0.0, f64::max);
        let resent = self.resent.range(ticks).map(|(_, d)| *d).reduce(f64::max);
        (followed, resent)
    }

    /// The largest distance between the servo's reference and `uninterrupted` over
    /// `ticks`, both by task tick (None: no tick of the window in both).
    fn deviation_from(&self, uninterrupted: &Stream, ticks: std::ops::RangeInclusive<u64>) -> Option<f64> {
        let first = *self.stream.keys().next()?;
        let pairs: Vec<(&Vec<f64>, &Vec<f64>)> = self
            .desired
            .range(ticks)
            .filter_map(|(t, reference)| Some((reference, uninterrupted.get(&t.checked_sub(first)?)?)))
            .collect();
        (!pairs.is_empty()).then(|| {
            pairs.iter().flat_map(|(r, u)| r.iter().zip(u.iter()).map(|(a, b)| (a - b).abs())).fold(0.0, f64::max)
        })
    }

    /// The largest per-tick step of the servo's reference on any cable over `ticks`.
    fn reference_step_over(&self, ticks: std::ops::Range<u64>) -> f64 {
        let steps = self.desired.range(ticks).filter_map(|(t, now)| {
            let before = self.desired.get(&t.checked_sub(1)?)?;
            Some(largest_difference(now, before))
        });
        steps.fold(0.0, f64::max)
    }

    /// The largest per-tick step of the setpoint stream on any cable (the trajectory's
    /// own fastest motion).
    fn largest_stream_step(&self) -> f64 {
        let pairs = self.stream.iter().zip(self.stream.iter().skip(1));
        pairs
            .filter(|((t0, _), (t1, _))| *t1 - *t0 == 1)
            .map(|((_, a), (_, b))| largest_difference(a, b))
            .fold(0.0, f64::max)
    }

    /// The first hold after the task began: (start tick, length, largest cable motion
    /// while holding).
    fn hold_drift(&self) -> Option<(u64, u64, f64)> {
        self.counts.holds.first.map(|h| (h.start, h.ticks, h.excursion_m))
    }
}

/// The campaign as a markdown table.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut t = String::from(
        "| scenario | detected | detected by | detection | max cable excursion | final state | frames lost | pass |\n|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        let detection = match (o.detection_ticks, o.detection_ms) {
            (Some(t), Some(ms)) => format!("{t} ticks / {ms:.0} ms"),
            (None, Some(ms)) => format!("{ms:.0} ms"),
            _ => "—".into(),
        };
        t.push_str(&format!(
            "| {} | {} | {} | {} | {:.1} µm | {} | {} | {} |\n",
            o.scenario,
            if o.detected { "yes" } else { "no" },
            o.detected_by,
            detection,
            o.max_excursion_m * 1e6,
            o.final_state,
            o.frames_lost,
            if o.pass { "PASS" } else { "FAIL" }
        ));
    }
    t
}

#[cfg(test)]
mod judges {
    //! Each judge on made-up logs: a run that handled its fault as the safety contract
    //! says passes, and the same run with the one thing wrong that the judge exists to
    //! catch fails.
    use super::*;
    use cdhrm_runlog::log::{Header, Log};
    use cdhrm_shared::{Config, ServoMode};

    const CABLES: usize = 15;
    const END: u64 = 3000;
    /// Every cable sits here: the arm holds still, so any motion a test adds is the
    /// excursion it measures.
    const AT: f64 = 1e-3;

    fn feedback(tick: u64, expired: bool, enabled: bool, at: f64) -> Record {
        Record::Feedback {
            tick,
            sampled_ns: tick * 1_000_000,
            published_ns: tick * 1_000_000,
            watchdog_expired: expired,
            clock_overrun: false,
            gripper_closed: false,
            counts: vec![0; CABLES].into(),
            displacement: vec![at; CABLES].into(),
            drive_enabled: vec![u8::from(enabled); CABLES].into(),
            motor_current: vec![0.0; CABLES].into(),
            drive_speed_m_s: None,
            stage_m: None,
        }
    }

    fn command(tick: u64) -> Record {
        Record::Command {
            tick,
            sampled_ns: 0,
            received_ns: 0,
            published_ns: 0,
            speed_m_s: vec![0.0; CABLES].into(),
            enable: vec![1; CABLES].into(),
            stage_speed_m_s: None,
        }
    }

    fn status(tick: u64, mode: ServoMode) -> Record {
        Record::Status {
            tick,
            mode: mode as u8,
            sampled_ns: 0,
            published_ns: 0,
            setpoint_planner_ns: 0,
            setpoint_kinematics_ns: 0,
            setpoint_received_ns: 0,
            desired: vec![AT; CABLES].into(),
            measured: vec![AT; CABLES].into(),
            command: vec![0.0; CABLES].into(),
            stage: None,
        }
    }

    fn cable(tick: u64) -> Record {
        Record::Cable {
            tick,
            planner_ns: 0,
            received_ns: 0,
            published_ns: 0,
            displacement: vec![AT; CABLES].into(),
            rate: vec![0.0; CABLES].into(),
            angles: vec![0.0; 10].into(),
            reachable: true,
            rate_limited: false,
            position_error: 0.0,
            solve_ns: 0,
            stage_m: None,
        }
    }

    fn task(tick: u64) -> Record {
        let (position, velocity) = ([0.6, 0.0, 0.0], [0.0; 3]);
        Record::Task {
            tick,
            published_ns: 0,
            position,
            velocity,
            tool_down: false,
            last: false,
            sequence: tick,
            stage_m: None,
        }
    }

    fn truth(tick: u64, at: f64) -> Record {
        Record::Truth {
            tick,
            displacement: vec![at; CABLES].into(),
            velocity: vec![0.0; CABLES].into(),
            current: vec![0.0; CABLES].into(),
            tension: vec![40.0; CABLES].into(),
            arm_side: vec![at; CABLES].into(),
            angles: vec![0.0; 10].into(),
            position: [0.6, 0.0, 0.0],
            compatibility_residual_m: 0.0,
            slack_cables: 0,
            applied_tick: tick,
            applied_ns: 0,
            plant_step_ns: 0,
            object: None,
            stage_m: 0.0,
        }
    }

    fn health(kind: ProcessKind, tick: u64, fault: Fault, cable: usize) -> Record {
        Record::Health {
            kind: kind as u8,
            state: cdhrm_shared::ProcessState::Fault as u8,
            tick,
            pid: 1,
            cycles: tick,
            rejected: 0,
            overruns: 0,
            last_fault: fault.code(),
            fault_cable: cable as u32,
            published_ns: 0,
        }
    }

    fn event(tick: u64, process: &str, event: EventKind) -> supervision::Event {
        let detail = String::new();
        supervision::Event { time_s: tick as f64 * 1e-3, tick, process: process.into(), event, detail, acted_ns: None }
    }

    /// A run that tracks a still task from tick 0 to END, every tick sampled, answered and
    /// recorded; `tick` may change or drop each tick's records.
    fn run(mut tick: impl FnMut(u64, &mut Vec<Record>)) -> Log {
        let mut records = Vec::new();
        for t in 0..END {
            let mut these = vec![
                feedback(t, false, true, AT),
                command(t),
                status(t, ServoMode::Tracking),
                task(t),
                cable(t),
                truth(t, AT),
            ];
            tick(t, &mut these);
            records.extend(these);
        }
        let header = Header {
            software_version: "test".into(),
            format_version: log::FORMAT_VERSION,
            domain: "test".into(),
            lockstep: false,
            started_unix_s: 0.0,
            config_toml: Config::default().to_toml_string(),
        };
        Log { header, records, torn: None, skipped_parts: Vec::new() }
    }

    fn judged(kind: Kind, log: &Log, mut events: Vec<supervision::Event>, exit: Exit) -> Outcome {
        events.insert(0, event(FAULT_TICK, "launcher", EventKind::Injected));
        let mut o = Outcome::new(kind, format!("{exit:?}"));
        Judged::new(kind, log, events, Some(exit)).judge(&mut o, || Err(failed("no reference in a unit test")));
        o
    }

    fn is_feedback(r: &Record) -> bool {
        matches!(r, Record::Feedback { .. })
    }

    /// A contact passes only stopped on the tick of the first touch, named for the part
    /// and the obstacle the truth shows, with the drives off from the next sample.
    #[test]
    fn a_contact_must_stop_on_the_touch_and_name_what_touched() {
        let touched = FAULT_TICK + 700;
        let log = run(|t, records| {
            if t > touched {
                records.retain(|r| !matches!(r, Record::Feedback { .. }));
                records.push(feedback(t, false, false, AT));
            }
        });
        let touch = contact::Touch { first_tick: touched, part: 5, obstacle: "hidden rock".into(), deepest_m: 0.1e-3 };
        let judge = |stop_tick: u64, detail: &str, touch: &contact::Touch| {
            let stop = supervision::Event { detail: detail.into(), ..event(stop_tick, "hal-sim", EventKind::SafeStop) };
            let mut o = Outcome::new(Kind::Contact, "safe stop".into());
            let judged = Judged::new(Kind::Contact, &log, vec![stop], Some(Exit::Faults));
            judged.judge_common(&mut o);
            judged.judge_contact(&mut o, Some(touch));
            o
        };
        let right = "contact: link 5 with obstacle 'hidden rock'";
        let o = judge(touched, right, &touch);
        assert!(o.pass && o.detection_ticks == Some(0), "{o:?}");
        assert!(!judge(touched + 1, right, &touch).pass, "a tick late");
        assert!(!judge(touched, "contact: link 4 with obstacle 'hidden rock'", &touch).pass, "the wrong part");
        let deep = contact::Touch { deepest_m: 2e-3, ..touch.clone() };
        assert!(!judge(touched, right, &deep).pass, "2 mm into it");
        let mut o = Outcome::new(Kind::Contact, "completed".into());
        Judged::new(Kind::Contact, &log, vec![], Some(Exit::Done)).judge_contact(&mut o, None);
        assert!(!o.pass && o.detail.contains("never touched"), "{o:?}");
    }

    /// The motor on cable 14 seizes: the servo names it within ticks and stops safely.
    fn stalled(named_cable: usize) -> Log {
        run(|t, records| {
            if t == FAULT_TICK + 3 {
                records.push(health(ProcessKind::Servo, t, Fault::MotorStall, named_cable));
            }
            if t > FAULT_TICK + 3 {
                records.retain(|r| !matches!(r, Record::Command { .. }));
            }
        })
    }

    #[test]
    fn every_scenario_has_one_row() {
        for kind in ALL {
            assert_eq!(SCENARIOS.iter().filter(|s| s.kind == kind).count(), 1, "{kind:?}");
        }
        assert_eq!(Kind::StopPlanner.inject().as_deref(), Some("stop:planner@2000+400"));
        assert!(Kind::KillKinematicsLockstep.lockstep() && !Kind::KillKinematics.lockstep());
        assert_eq!(Kind::EcatDriveFault.hardware(), Some((HardwareFault::DriveFault, Fault::DriveFault)));
        assert!(Kind::EcatDriveFault.is_ethercat() && Kind::BadHwFault.is_bad_input());
    }

    #[test]
    fn a_hardware_fault_passes_when_the_servo_names_its_cable_and_fails_when_it_names_another() {
        let o = judged(Kind::MotorStall, &stalled(FAULT_CABLE), vec![], Exit::Faults);
        assert!(o.pass && o.detected && o.detection_ticks == Some(3), "{o:?}");
        let o = judged(Kind::MotorStall, &stalled(2), vec![], Exit::Faults);
        assert!(!o.pass && !o.detected, "the wrong cable named: {o:?}");
        let o = judged(Kind::MotorStall, &stalled(FAULT_CABLE), vec![], Exit::Done);
        assert!(!o.pass, "no safe stop: {o:?}");
    }

    /// The servo dies at the fault: its commands stop, the DAQ watchdog expires
    /// `expiry` ticks later and disables the drives, a new servo re-arms them.
    fn servo_lost(expiry: u64) -> Log {
        let expired = FAULT_TICK + expiry;
        let rearmed = FAULT_TICK + 200;
        run(|t, records| {
            if (FAULT_TICK..rearmed).contains(&t) {
                records.retain(|r| !matches!(r, Record::Command { .. } | Record::Status { .. }));
            }
            if (expired..rearmed).contains(&t) {
                records.retain(|r| !is_feedback(r));
                records.push(feedback(t, true, false, AT));
            }
        })
    }

    #[test]
    fn a_lost_servo_passes_when_the_watchdog_disables_the_drives_in_time_and_fails_when_late() {
        let restarted = vec![event(FAULT_TICK + 5, "servo", EventKind::Died)];
        let o = judged(Kind::KillServo, &servo_lost(WATCHDOG_TICKS), restarted.clone(), Exit::Recovered);
        assert!(o.pass && o.detection_ticks == Some(WATCHDOG_TICKS + 1), "{o:?}");
        let o = judged(Kind::KillServo, &servo_lost(50), restarted, Exit::Recovered);
        assert!(!o.pass && o.detection_ticks == Some(51), "the drives ran on for 50 ticks: {o:?}");
    }

    /// hal-sim dies at the fault: its samples end, and with them the servo's commands
    /// (unless `commands_after`).
    fn hal_sim_dead(commands_after: bool) -> Log {
        run(|t, records| {
            if t > FAULT_TICK {
                records.retain(|r| matches!(r, Record::Command { .. }) && commands_after);
            }
        })
    }

    #[test]
    fn a_dead_hal_sim_passes_when_the_servo_stops_commanding_and_fails_when_it_goes_on() {
        let died = vec![event(FAULT_TICK + 1, "hal-sim", EventKind::Died)];
        let o = judged(Kind::KillHalSim, &hal_sim_dead(false), died.clone(), Exit::ProcessFailed);
        assert!(o.pass, "{o:?}");
        let o = judged(Kind::KillHalSim, &hal_sim_dead(true), died, Exit::ProcessFailed);
        assert!(!o.pass && o.detail.contains("commands after the last sample: 999"), "{o:?}");
    }

    /// The planner stops: the servo holds the measured positions from a few ticks after
    /// the fault while the arm moves `drift` (it should not).
    fn held(drift: f64) -> Log {
        let hold = FAULT_TICK + 10..FAULT_TICK + 400;
        run(|t, records| {
            if hold.contains(&t) {
                records.retain(|r| !matches!(r, Record::Status { .. }) && !is_feedback(r));
                records.push(status(t, ServoMode::Holding));
                let moved = AT + drift * (t - hold.start) as f64 / (hold.end - hold.start) as f64;
                records.push(feedback(t, false, true, moved));
            }
        })
    }

    #[test]
    fn a_hold_passes_when_the_arm_stays_and_fails_when_it_drifts() {
        let o = judged(Kind::StopPlanner, &held(0.0), vec![], Exit::Done);
        assert!(o.pass && o.detection_ticks == Some(10) && o.max_excursion_m == 0.0, "{o:?}");
        let o = judged(Kind::StopPlanner, &held(50e-6), vec![], Exit::Done);
        assert!(!o.pass && o.max_excursion_m > MAX_HOLD_DRIFT_M, "drifted 50 µm while holding: {o:?}");
    }

    /// The sample clock stalls at the fault for 100 ms: no samples, so no commands; the
    /// board's watchdog expires `expiry` ticks after the last command, the drives come
    /// back disabled, and the servo says its feedback went stale (unless not `stale`).
    fn clock_stalled(expiry: u64, stale: bool) -> Log {
        let resumed = FAULT_TICK + 1;
        let mut log = run(|t, records| {
            if t > FAULT_TICK {
                records.retain(|r| !matches!(r, Record::Command { .. }) && !is_feedback(r));
                records.push(feedback(t, t < FAULT_TICK + 100, t >= FAULT_TICK + 100, AT));
            }
            if t == FAULT_TICK + expiry {
                records.push(health(ProcessKind::HalSim, t, Fault::WatchdogExpired, 0));
            }
            if t == FAULT_TICK + 20 && stale {
                records.push(health(ProcessKind::Servo, t, Fault::FeedbackStale, 0));
            }
        });
        // The samples resume 100 ms late (the stall is the fault's own, not the machine's).
        for r in &mut log.records {
            if let Record::Feedback { tick, sampled_ns, .. } = r {
                *sampled_ns += if *tick >= resumed { 100_000_000 } else { 0 };
            }
        }
        log
    }

    #[test]
    fn a_clock_stall_passes_when_the_watchdog_trips_in_time_and_the_servo_sees_it_and_fails_otherwise() {
        let o = judged(Kind::ClockStall, &clock_stalled(WATCHDOG_TICKS, true), vec![], Exit::Recovered);
        assert!(o.pass && o.disturbed.is_none(), "{o:?}");
        let o = judged(Kind::ClockStall, &clock_stalled(WATCHDOG_TICKS, false), vec![], Exit::Recovered);
        assert!(!o.pass && o.detail.contains("stale feedback: false"), "the servo never saw it: {o:?}");
        let o = judged(Kind::ClockStall, &clock_stalled(40, true), vec![], Exit::Recovered);
        assert!(!o.pass && o.detection_ticks == Some(40), "the watchdog 40 ticks late: {o:?}");
    }

    /// hal-sim is stopped 100 ms: the servo says its feedback went stale; the watchdog
    /// must not trip (unless `tripped`).
    fn hal_sim_stopped(tripped: bool) -> Log {
        run(|t, records| {
            if t == FAULT_TICK + 20 {
                records.push(health(ProcessKind::Servo, t, Fault::FeedbackStale, 0));
            }
            if tripped && t == FAULT_TICK + 150 {
                records.retain(|r| !is_feedback(r));
                records.push(feedback(t, true, false, AT));
            }
        })
    }

    #[test]
    fn a_stopped_hal_sim_passes_without_a_trip_and_fails_with_one() {
        let o = judged(Kind::StopHalSim, &hal_sim_stopped(false), vec![], Exit::Done);
        assert!(o.pass && o.detected, "{o:?}");
        let o = judged(Kind::StopHalSim, &hal_sim_stopped(true), vec![], Exit::Done);
        assert!(!o.pass && o.detail.contains("watchdog trips: 1"), "{o:?}");
    }

    /// The planner is killed at the fault and restarted 100 ticks later; the restarted one
    /// sends the ticks its predecessor had streamed ahead again, `off` from what it sent.
    fn planner_restarted(off: f64) -> Log {
        let task = |tick: u64, x: f64| Record::Task {
            tick,
            published_ns: 0,
            position: [x, 0.0, 0.0],
            velocity: [0.0; 3],
            tool_down: false,
            last: false,
            sequence: tick,
            stage_m: None,
        };
        run(|t, records| {
            records.push(task(t, 0.6));
            if (FAULT_TICK + 100..FAULT_TICK + 300).contains(&t) {
                records.push(task(t, 0.6 + off));
            }
        })
    }

    #[test]
    fn a_restarted_planner_passes_when_it_resends_its_stream_and_fails_when_it_resends_another() {
        let restarted = || {
            vec![
                event(FAULT_TICK, "planner", EventKind::Died),
                event(FAULT_TICK + 100, "planner", EventKind::Restarted),
            ]
        };
        let o = judged(Kind::KillPlanner, &planner_restarted(0.0), restarted(), Exit::Recovered);
        assert!(o.pass && o.max_excursion_m == 0.0, "{o:?}");
        let o = judged(Kind::KillPlanner, &planner_restarted(50e-6), restarted(), Exit::Recovered);
        assert!(!o.pass && (o.max_excursion_m - 50e-6).abs() < 1e-9, "re-sent 50 µm off: {o:?}");
        let o = judged(Kind::KillPlanner, &planner_restarted(0.0), vec![], Exit::Recovered);
        assert!(!o.pass && !o.detected, "no death nor restart said: {o:?}");
    }

    #[test]
    fn a_sample_missing_from_the_log_before_the_fault_fails_a_run_that_otherwise_passes() {
        let mut log = stalled(FAULT_CABLE);
        log.records.retain(|r| !(is_feedback(r) && r.clock_tick() == Some(1500)));
        let o = judged(Kind::MotorStall, &log, vec![], Exit::Faults);
        assert!(!o.pass && o.frames_lost == 1, "{o:?}");
    }

    #[test]
    fn a_machine_stall_before_the_fault_is_said_as_a_disturbance() {
        let mut log = stalled(FAULT_CABLE);
        for r in &mut log.records {
            if let Record::Feedback { tick, sampled_ns, .. } = r {
                *sampled_ns += if *tick >= 1000 { 20_000_000 } else { 0 };
            }
        }
        let o = judged(Kind::MotorStall, &log, vec![], Exit::Faults);
        assert!(o.disturbed.as_deref().is_some_and(|d| d.contains("stalled 21.0 ms")), "{o:?}");
    }

    fn restarted(process: &str) -> Vec<supervision::Event> {
        vec![event(FAULT_TICK, process, EventKind::Died), event(FAULT_TICK + 100, process, EventKind::Restarted)]
    }

    #[test]
    fn a_lockstep_restart_passes_on_the_uninterrupted_stream_and_fails_off_it_or_without_one() {
        let log = run(|_, _| {});
        let judge = |reference: Result<Stream, ToolError>| {
            let mut events = restarted("kinematics");
            events.insert(0, event(FAULT_TICK, "launcher", EventKind::Injected));
            let mut o = Outcome::new(Kind::KillKinematicsLockstep, "Recovered".into());
            Judged::new(Kind::KillKinematicsLockstep, &log, events, Some(Exit::Recovered)).judge(&mut o, || reference);
            o
        };
        let stream = |off: f64| (0..END).map(|t| (t, vec![AT + off; CABLES])).collect::<Stream>();
        let o = judge(Ok(stream(0.0)));
        assert!(o.pass && o.max_excursion_m == 0.0, "{o:?}");
        let o = judge(Ok(stream(50e-6)));
        assert!(
            !o.pass && (o.max_excursion_m - 50e-6).abs() < 1e-12,
            "the reference 50 µm off the uninterrupted run: {o:?}"
        );
        let o = judge(Err(failed("the uninterrupted run failed")));
        assert!(!o.pass && o.detail.contains("no uninterrupted run"), "{o:?}");
    }

    #[test]
    fn a_refusal_passes_when_the_exit_and_the_message_name_it_and_nothing_started() {
        let dir = std::env::temp_dir().join(format!("cdhrm-refusal-judge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let said = "error: invalid config: arm.tube_radius_m = -0.01: must be finite and > 0";
        let judge = |exit: Exit, stderr: &str| {
            let mut o = Outcome::new(Kind::BadConfig, format!("{exit:?}"));
            judge_refusal(Kind::BadConfig, &mut o, Some(exit), stderr, &dir);
            o
        };
        assert!(judge(Exit::BadConfig, said).pass);
        assert!(!judge(Exit::Refused, said).pass, "the wrong exit code");
        assert!(!judge(Exit::BadConfig, "error: invalid config").pass, "the field not named");
        std::fs::write(dir.join("log.bin"), b"").unwrap();
        let o = judge(Exit::BadConfig, said);
        assert!(!o.pass && o.detail.contains("started"), "a process had started: {o:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// When the launcher killed the master: 2.005 s on CLOCK_MONOTONIC, the signal taking
    /// 20 µs.
    const KILLED_NS: [u64; 2] = [2_005_000_000, 2_005_020_000];

    /// What the drives say when the master goes silent `before_ms` before it is killed:
    /// `trips` SM watchdog trips after `silent_ms` each.
    fn silent_master(trips: usize, silent_ms: f64, before_ms: f64) -> ethercat::Said {
        let last_data_ns = KILLED_NS[0] as i64 - (before_ms * 1e6) as i64;
        let line = format!(
            "2026-12-24T05:00:02.010Z WARN drive: SM watchdog silent_ms={silent_ms} last_data_ns={last_data_ns}\n"
        );
        ethercat::Said { master: String::new(), drives: line.repeat(trips), launcher: String::new() }
    }

    #[test]
    fn a_killed_master_passes_when_every_drive_stops_on_its_watchdog_in_time_and_fails_otherwise() {
        let log = run(|t, records| {
            if t > FAULT_TICK {
                records.retain(|r| !matches!(r, Record::Command { .. }));
            }
        });
        let judge = |said: &ethercat::Said| {
            let mut killed = event(FAULT_TICK, "hal-sim", EventKind::Injected);
            killed.acted_ns = Some(KILLED_NS);
            let events = vec![killed];
            let mut o = Outcome::new(Kind::EcatKillMaster, "ProcessFailed".into());
            let run = Judged::new(Kind::EcatKillMaster, &log, events, Some(Exit::ProcessFailed));
            run.judge_common(&mut o);
            run.judge_ethercat(&mut o, said, CABLES, 10.0);
            o
        };
        let o = judge(&silent_master(CABLES, 10.5, 0.5));
        assert!(o.pass && o.detection_ms == Some(10.5), "{o:?}");
        assert!(!judge(&silent_master(CABLES - 1, 10.5, 0.5)).pass, "a drive that never stopped");
        assert!(!judge(&silent_master(CABLES, 40.0, 0.5)).pass, "watchdogs 4 times their time");
        let o = judge(&silent_master(CABLES, 10.5, 30.0));
        assert!(!o.pass && o.detail.contains("not all silent from the fault on"), "silent before the kill: {o:?}");
        assert!(!judge(&silent_master(CABLES, 10.5, -5.0)).pass, "data after the master was dead");
    }

    #[test]
    fn a_bus_error_passes_when_the_master_names_the_drive_within_five_ticks_and_fails_when_late() {
        let log = run(|_, _| {});
        let judge = |tick: u64| {
            let line = format!(
                "1970-01-01T00:00:02.004000Z ERROR 3 working-counter errors in a row: the drive at bus position {FAULT_CABLE} (cable {}) in SAFE-OP + error, AL status 0x001a tick={tick}",
                FAULT_CABLE + 1
            );
            let said = ethercat::Said { master: line, drives: String::new(), launcher: String::new() };
            let events = vec![event(FAULT_TICK, "launcher", EventKind::Injected)];
            let mut o = Outcome::new(Kind::EcatBusError, "ProcessFailed".into());
            let run = Judged::new(Kind::EcatBusError, &log, events, Some(Exit::ProcessFailed));
            run.judge_common(&mut o);
            run.judge_ethercat(&mut o, &said, CABLES, 10.0);
            o
        };
        let o = judge(FAULT_TICK + 3);
        assert!(o.pass && o.detection_ticks == Some(3), "{o:?}");
        assert!(!judge(FAULT_TICK + 20).pass, "named 20 ticks late");
    }
}
