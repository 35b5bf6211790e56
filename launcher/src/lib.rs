//! The launcher (`cdhrm-launch`): runs one task on the arm. It checks the config and the
//! trajectory before anything starts (`prepare`), claims the domain, starts recorder,
//! hal-sim, servo, kinematics and planner in that order, each waited for until its
//! Health says Ready (`children`), supervises the run (`supervise`), stops the processes
//! in order when the task ends or on Ctrl-C (hal-sim first, so the clock stops before
//! the servo; the recorder last, so it drains everything), reaps every child, writes the
//! report into the run directory, and exits with a code that says what happened.

pub mod args;
pub mod calibration;
pub mod children;
pub mod hal;
pub mod hosts;
pub mod prepare;
pub mod progress;
pub mod scenario;
pub mod servo_watch;
pub mod supervise;
pub mod supervision;

use crate::scenario::Scenario;
use crate::supervision::EventKind;
use args::LaunchArgs;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, Inbox};
use cdhrm_shared::{Exit, Health, SensorFeedback};
use children::{specs, Supervisor};
use prepare::{default_run_id, prepare};
use std::path::Path;
use std::time::Instant;
use supervise::{Ports, Supervision};
use tracing::{error, info, warn};

/// One run of the task the options name; how it ended.
pub fn run(args: &LaunchArgs) -> Exit {
    run_reporting(args).0
}

/// [`run`], and the run's directory once there is one.
pub fn run_reporting(args: &LaunchArgs) -> (Exit, Option<std::path::PathBuf>) {
    let domain = args.domain.clone().unwrap_or_else(|| format!("cdhrm-{}", std::process::id()));
    // One run per domain, taken before anything is created: held until this returns.
    let _lock = match lock_domain(&domain) {
        Ok(lock) => lock,
        Err(code) => return (code, None),
    };
    let prepared = match prepare(args, &domain) {
        Ok(p) => p,
        Err(code) => return (code, None),
    };
    (run_prepared(args, &prepared), Some(prepared.run_dir.clone()))
}

/// The run itself, everything settled.
fn run_prepared(args: &LaunchArgs, prepared: &prepare::Prepared) -> Exit {
    match run_settled(args, prepared) {
        Ok(exit) | Err(exit) => exit,
    }
}

/// What [`run_prepared`] does; `Err` is a run that could not start, and why it ended.
fn run_settled(args: &LaunchArgs, prepared: &prepare::Prepared) -> Result<Exit, Exit> {
    claim_domain(&prepared.domain)?;
    let ports = open_ports(&prepared.domain).map_err(|e| failed(&e, Exit::ProcessFailed))?;
    let reserve = Reserve::take(&prepared.run_dir)
        .map_err(|e| failed(&format!("{e}: the run could not be recorded, so it does not start"), Exit::LogLost))?;
    // The emulated drives (`--hal ethercat`) first: the master scans them at its start.
    let drives = start_emulated_drives(args, prepared)?;
    let master_interface = match &args.hal {
        hal::HalChoice::Sim => None,
        hal::HalChoice::EmulatedEthercat => drives.as_ref().map(|d| d.wire.master_if.clone()),
        hal::HalChoice::Ethercat(i) => Some(i.clone()),
    };
    let hardware = args.hal.describe(master_interface.as_deref());
    if let Err(e) = std::fs::write(prepared.run_dir.join("hardware"), format!("{hardware}\n")) {
        warn!("the report will not say which hardware ran: {e}");
    }
    if args.scan {
        let interface = master_interface.clone().unwrap_or_default();
        return Ok(match hal::scan(&prepared.bin_dir, &interface, &prepared.config_path) {
            0 => Exit::Done,
            2 => Exit::BadConfig,
            _ => Exit::ProcessFailed,
        });
    }
    let split = hosts::split(args).and_then(Result::ok);
    let mut specs = specs(args, prepared, master_interface.as_deref());
    specs.retain(|s| hosts::is_local(split.as_ref(), s.kind));
    // Lockstep: hal-sim and the servo hand every tick to each other on CONTROL_CPU, and
    // the tick takes as long as the two take there; everything else (this launcher,
    // the viewer, the recorder, the solver, the planner) is kept off that core while
    // the run lasts. Scheduled there as well, they delayed the hand-over: 1.1-1.2x
    // faster kept off (prototype, two sets of 5 alternated pairs).
    let off_control_cpu = args.lockstep.then(|| cdhrm_runtime::AvoidCpu::new(children::CONTROL_CPU));
    info!(run = %prepared.run_dir.display(), domain = %prepared.domain, lockstep = args.lockstep, hardware, "starting");
    let mut viewer = args
        .view
        .then(|| children::start_viewer(args, prepared))
        .transpose()
        .map_err(|e| failed(&e, Exit::ProcessFailed))?;
    if viewer.is_some() {
        info!(
            "live view: ws://{}:{} (in Foxglove: Open connection → Foxglove WebSocket)",
            args.view_host, args.view_port
        );
    }
    let sup = supervisor(prepared, &ports);
    let part = split
        .map(|split| host_part(args, prepared, &ports, split))
        .transpose()
        .map_err(|e| failed(&e, Exit::ProcessFailed))?;
    let progress = progress::Progress::new(prepared.task_s, prepared.period_s);
    let mut supervision = Supervision::new(&specs, ports, sup, args.inject.clone(), progress, part);
    supervision.ethercat_cable = drives.as_ref().map(|d| (d.wire.drives_ns.clone(), d.wire.drives_if.clone()));
    supervision.world_obstacles.clone_from(&prepared.world_obstacles);
    supervision.cables = prepared.cables;
    let outcome = supervise(&mut supervision, args, reserve);
    // The emulated drives after the master has disabled them and let go of the bus.
    drop(drives);
    if let Some(v) = viewer.as_mut() {
        if let Ok(Some(status)) = v.try_wait() {
            warn!("the viewer ended during the run ({status}): see viewer.log");
        }
        children::stop_child(v, "viewer");
    }
    // The report may use every core.
    drop(off_control_cpu);
    Ok(report(&prepared.run_dir, outcome, supervision.faults))
}

/// Say `e` and end the run with `exit`.
fn failed(e: &dyn std::fmt::Display, exit: Exit) -> Exit {
    error!("{e}");
    exit
}

/// `--hal ethercat`: the emulated drives on their veth pair, ready (None for the other
/// hardware).
fn start_emulated_drives(args: &LaunchArgs, prepared: &prepare::Prepared) -> Result<Option<hal::EmulatedDrives>, Exit> {
    if !matches!(args.hal, hal::HalChoice::EmulatedEthercat) {
        return Ok(None);
    }
    let mut drive_args = vec!["--domain".to_string(), prepared.domain.clone()];
    drive_args.extend(["--config".to_string(), prepared.config_path.display().to_string()]);
    if args.lockstep {
        drive_args.push("--lockstep".into());
    } else {
        drive_args.extend(hal::drives_realtime(args.rt_priority));
    }
    for f in &args.hw_fault {
        drive_args.extend(f.simulator_args());
    }
    hal::EmulatedDrives::start(&prepared.bin_dir, &drive_args, &prepared.run_dir.join("drives.log"))
        .map(Some)
        .map_err(|e| failed(&format!("{e}; nothing was started"), Exit::BadConfig))
}

/// The run's supervisor, its events also going to the run's record.
fn supervisor(prepared: &prepare::Prepared, ports: &Ports) -> Supervisor {
    Supervisor {
        run_dir: prepared.run_dir.clone(),
        bin_dir: prepared.bin_dir.clone(),
        started: Instant::now(),
        events: Vec::new(),
        restarts: Default::default(),
        planning: prepared.check_took,
        notes: cdhrm_shared::transport::Outbox::producing(&ports.node, &prepared.domain, Topic::Supervision)
            .map_err(|e| warn!("supervision events will not be in the run's log: {e}"))
            .ok(),
    }
}

/// Start every process, supervise the run to its end, and stop them; how it ended.
fn supervise(supervision: &mut Supervision<'_>, args: &LaunchArgs, reserve: Reserve) -> Exit {
    let mut outcome = match supervision.start_all() {
        Ok(()) => supervision.supervise(),
        Err(code) => code,
    };
    let recovered = supervision.sup.events.iter().any(|e| matches!(e.event, EventKind::Died | EventKind::Stopped));
    if outcome == Exit::Done && recovered {
        outcome = Exit::Recovered;
    }
    if outcome == Exit::LogLost {
        supervision.hold(args.lockstep);
    }
    // What the run writes now (supervision.json, the report) has the reserved room.
    reserve.release();
    supervision.sup.write_summary();
    if matches!(outcome, Exit::Done | Exit::Recovered) {
        supervision.await_peer_end();
    }
    supervision.stop_all();
    outcome
}

/// `--host`: this host's part of the run, its bridge started.
fn host_part<'a>(
    args: &'a LaunchArgs,
    prepared: &'a prepare::Prepared,
    ports: &Ports,
    split: cdhrm_shared::hosts::Split,
) -> Result<supervise::HostPart<'a>, cdhrm_shared::transport::Error> {
    let (node, domain) = (&ports.node, &prepared.domain);
    let link = hosts::LinkWatch::new(node, domain)?;
    let planner_remote = !split.is_local(cdhrm_shared::hosts::Place::Process(cdhrm_shared::ProcessKind::Planner));
    let task = planner_remote
        .then(|| Inbox::<cdhrm_shared::TaskSetpoint>::taking(node, domain, Topic::TaskSetpoint, Party::Launcher))
        .transpose()?;
    let bridge = hosts::start_bridge(args, prepared, None)?;
    info!(host = ?args.host, "this host's part of the run; bridge started (see bridge.log)");
    Ok(supervise::HostPart {
        split,
        link,
        bridge,
        bridge_restarts: 0,
        start_bridge: Box::new(move |n| hosts::start_bridge(args, prepared, Some(n))),
        task,
        last_tick: None,
    })
}

/// Rewrite each of the run's MCAP files (written unchunked, see `cdhrm_runlog::mcap`)
/// chunked and indexed, for viewers to seek in. A file that cannot be (the disk is
/// full) stays as the recorder left it, which every MCAP reader still opens.
fn index_mcaps(run_dir: &Path) {
    let Ok(entries) = std::fs::read_dir(run_dir) else { return };
    let mut mcaps: Vec<_> =
        entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == "mcap")).collect();
    mcaps.sort();
    for path in mcaps {
        match cdhrm_runlog::mcap::index(&path) {
            Ok(done) => match done.torn {
                None => info!(mcap = %path.display(), messages = done.messages, "MCAP indexed"),
                Some(why) => {
                    warn!(mcap = %path.display(), messages = done.messages, "MCAP indexed up to a torn end: {why}")
                }
            },
            Err(e) => warn!(mcap = %path.display(), "MCAP left unindexed: {e}"),
        }
    }
}

/// Room kept on the run directory's filesystem for what the launcher writes after the
/// run (supervision.json, summary.json, report.md, the plots): a file of zeros written
/// before anything starts (written, not sparse, so the blocks are really taken), removed
/// when the run ends, so that a disk the run log filled still takes the report.
struct Reserve {
    path: std::path::PathBuf,
}

/// The reserve could not be written: the run could not be recorded either.
#[derive(Debug, thiserror::Error)]
#[error("cannot reserve {} MiB for the report in {}: {source}", Reserve::BYTES >> 20, dir.display())]
struct ReserveError {
    dir: std::path::PathBuf,
    source: std::io::Error,
}

impl Reserve {
    const BYTES: usize = 4 << 20;

    fn take(run_dir: &Path) -> Result<Self, ReserveError> {
        let path = run_dir.join(".reserve");
        let written = std::fs::File::create(&path).and_then(|mut f| {
            use std::io::Write;
            f.write_all(&vec![0u8; Self::BYTES])?;
            f.sync_all()
        });
        match written {
            Ok(()) => Ok(Self { path }),
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                Err(ReserveError { dir: run_dir.to_path_buf(), source: e })
            }
        }
    }

    fn release(self) {
        // Gone with a removed run directory, which is the recorder's to report.
        if let Err(e) = std::fs::remove_file(&self.path).or_else(|e| match e.kind() {
            std::io::ErrorKind::NotFound => Ok(()),
            _ => Err(e),
        }) {
            warn!("cannot remove {}: {e}", self.path.display());
        }
    }
}

/// Every set, each a run of its own under `<runs>/<id>/<set>`, then `sets.md` beside them.
pub fn run_all(args: &LaunchArgs) -> Exit {
    let id = args.run_id.clone().unwrap_or_else(default_run_id);
    let dir = args.runs_dir.join(&id);
    let mut worst = Exit::Done;
    let mut runs = Vec::new();
    for set in Scenario::SETS {
        info!("scenario {}", set.name());
        let mut one = args.clone();
        one.scenario = Some(set);
        one.runs_dir = dir.clone();
        one.run_id = Some(set.name().into());
        one.domain = args.domain.as_ref().map(|d| format!("{d}-{}", set.name()));
        let code = run(&one);
        if code != Exit::Done {
            warn!("scenario {} ended with exit code {} ({})", set.name(), code.code(), code.meaning());
        }
        worst = worst.max(code);
        runs.push((set.name(), dir.join(set.name())));
    }
    match cdhrm_report::compare_sets(&runs, &dir.join("sets.md")) {
        Ok(()) => info!("side-by-side report: {}", dir.join("sets.md").display()),
        Err(e) => {
            error!("side-by-side report: {e}");
            worst = worst.max(Exit::ProcessFailed);
        }
    }
    worst
}

/// Exclusive ownership of `domain`: an advisory lock on its lock file, which the kernel
/// releases when this process ends however it ends. Two launchers started at the same
/// instant: one holds it, the other is refused (`DomainBusy`) before it has created or
/// cleaned anything. (Surveying the domain's nodes alone could not tell: both could
/// survey before either had created its node.)
fn lock_domain(domain: &str) -> Result<std::fs::File, Exit> {
    let name: String = domain.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    let path = std::env::temp_dir().join(format!("cdhrm-domain-{name}.lock"));
    let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&path).map_err(|e| {
        error!("cannot open the domain's lock {}: {e}", path.display());
        Exit::ProcessFailed
    })?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            error!(
                "domain {domain} is in use by a live run (it holds {}); stop it or choose another --domain",
                path.display()
            );
            Err(Exit::DomainBusy)
        }
        Err(std::fs::TryLockError::Error(e)) => {
            error!("cannot lock {}: {e}", path.display());
            Err(Exit::ProcessFailed)
        }
    }
}

/// A domain left behind by a crash (every process SIGKILLed) is cleaned; a domain in
/// use by a live run is refused: two runs must never drive the same arm.
fn claim_domain(domain: &str) -> Result<(), Exit> {
    let survey = cdhrm_shared::transport::survey_domain(domain, true).map_err(|e| {
        error!("cannot survey domain {domain}: {e}");
        Exit::ProcessFailed
    })?;
    if !survey.dead.is_empty() {
        warn!("removed the resources of dead nodes in domain {domain}: {}", survey.dead.join(", "));
    }
    if !survey.alive.is_empty() {
        let live: Vec<String> = survey.alive.iter().map(|(n, pid)| format!("{n} (pid {pid})")).collect();
        error!("domain {domain} is in use by a live run: {}; stop it or choose another --domain", live.join(", "));
        return Err(Exit::DomainBusy);
    }
    Ok(())
}

/// The launcher's node and what it reads.
fn open_ports(domain: &str) -> Result<Ports, cdhrm_shared::transport::Error> {
    let node = node(domain, "launcher")?;
    let health = Inbox::<Health>::taking(&node, domain, Topic::Health, Party::Launcher)?;
    let feedback = Inbox::<SensorFeedback>::taking(&node, domain, Topic::SensorFeedback, Party::Launcher)?;
    Ok(Ports { node, health, feedback })
}

/// Report whatever ran, also after a failure or an interrupt; a fault the report finds
/// (a watchdog trip) turns a done run into `Faults`.
fn report(run_dir: &Path, mut outcome: Exit, faults: u64) -> Exit {
    if !run_dir.join("log.bin").exists() {
        return outcome;
    }
    let written = match cdhrm_report::write(run_dir) {
        Err(cdhrm_report::ReportError::Incomplete { summary, missing }) => {
            warn!("report incomplete: {missing} (summary.json and report.md written)");
            Ok(*summary)
        }
        other => other,
    };
    match written {
        Ok(s) => {
            info!(
                "report: {} (max cable RMSE {:.2} µm, real-time factor {:.1}, missed ticks {}, watchdog trips {})",
                run_dir.join("report.md").display(),
                s.max_cable_rmse_m * 1e6,
                s.real_time_factor,
                s.missed_ticks,
                s.watchdog_trips
            );
            if s.log_lost_ticks > 0 {
                warn!(
                    "the log lacks samples of {} ticks: the recorder fell a subscriber's buffer behind (a slow disk?) and their oldest samples were overwritten",
                    s.log_lost_ticks
                );
            }
            if outcome == Exit::Done && (s.watchdog_trips > 0 || faults > 0) {
                outcome = Exit::Faults;
            }
        }
        Err(e) => {
            if outcome == Exit::Done {
                error!("report failed: {e}");
                outcome = Exit::ProcessFailed;
            } else {
                warn!("no report: {e}");
            }
        }
    }
    // After the report: on a full disk the report takes the room first.
    index_mcaps(run_dir);
    outcome
}
