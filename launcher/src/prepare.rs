//! Everything the launcher settles before it starts a process: the config (validated,
//! with the board placed from the arm's reach), the run directory with its config.toml,
//! the domain, the task, and the planner's verdict on the whole trajectory. A refusal
//! here has started nothing.

use super::args::{Action, HwFault, LaunchArgs, PlannedTask};
use cdhrm_shared::faults::HardwareFault;
use cdhrm_shared::{Config, Exit, ProcessKind};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tracing::{error, info};

/// What a run starts from.
pub struct Prepared {
    pub config_path: PathBuf,
    pub run_dir: PathBuf,
    pub bin_dir: PathBuf,
    pub domain: String,
    /// The planner's task arguments (`write`, `waypoints FILE`, ...).
    pub task_args: Vec<String>,
    /// How long the trajectory check took: the serving planner plans and checks the same
    /// task again before it is ready (a 30 min task: about 20 s).
    pub check_took: Duration,
    /// The task's length and the clock's period, s, from the check's verdict (0 if it
    /// did not say).
    pub task_s: f64,
    pub period_s: f64,
    /// Every obstacle of the arm's world (`Config::world_obstacles`): a contact fault
    /// names one by its index here.
    pub world_obstacles: Vec<cdhrm_shared::scene::Obstacle>,
    /// The arm's cables: a servo fault on channel `cables` is the insertion stage's.
    pub cables: usize,
}

pub fn prepare(args: &LaunchArgs, domain: &str) -> Result<Prepared, Exit> {
    let config = load_config(args)?;
    check_options(args, &config)?;
    let bin_dir = args.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf)).unwrap_or_default()
    });
    check_binaries(args, &bin_dir)?;
    let run_id = args.run_id.clone().unwrap_or_else(default_run_id);
    let run_dir = args.runs_dir.join(&run_id);
    if let Err(e) = std::fs::create_dir_all(&run_dir) {
        error!("cannot create {}: {e}", run_dir.display());
        return Err(Exit::ProcessFailed);
    }
    // A stream recorded by an earlier run under this id is not this run's to resume.
    let _ = std::fs::remove_file(run_dir.join("stream.json"));
    let config_path = run_dir.join("config.toml");
    if let Err(e) = std::fs::write(&config_path, config.to_toml_string()) {
        error!("cannot write {}: {e}", config_path.display());
        return Err(Exit::ProcessFailed);
    }
    let domain = domain.to_string();
    let task_args: Vec<String> = match (&args.waypoints, args.task, args.scenario) {
        (Some(w), _, _) => vec!["waypoints".into(), w.display().to_string()],
        (None, Some(PlannedTask::Calibration), _) => vec!["calibration".into()],
        (None, Some(PlannedTask::Follow), _) => vec!["follow".into()],
        (None, None, Some(s)) => s.task(),
        (None, None, None) => vec!["write".into()],
    };
    let task =
        cdhrm_report::files::TaskFile { description: describe_task(args, &config), planner_args: task_args.clone() };
    if let Err(e) = task.write(&run_dir) {
        error!("cannot write {}: {e}", run_dir.join(cdhrm_report::files::TaskFile::NAME).display());
        return Err(Exit::ProcessFailed);
    }
    let mut prepared = Prepared {
        world_obstacles: config.world_obstacles(),
        cables: config.arm.cables(),
        config_path,
        run_dir,
        bin_dir,
        domain,
        task_args,
        check_took: Duration::ZERO,
        task_s: 0.0,
        period_s: config.clock.period_s(),
    };
    let started = Instant::now();
    let verdict = check_trajectory(&prepared)?;
    prepared.check_took = started.elapsed();
    prepared.task_s = verdict["duration_s"].as_f64().unwrap_or(0.0);
    Ok(prepared)
}

/// The task in words, for the report: what the planner is told to do.
fn describe_task(args: &LaunchArgs, config: &Config) -> String {
    let scenario = args.scenario.map(|s| format!(" ({})", s.name().to_uppercase())).unwrap_or_default();
    if args.task == Some(PlannedTask::Calibration) {
        return format!("The calibration's excitation{scenario}");
    }
    let task = match args.task {
        Some(PlannedTask::Follow) => Some(vec![String::from("follow")]),
        _ => args.scenario.map(|s| s.task()),
    };
    match (&args.waypoints, task) {
        (Some(w), _) => {
            format!("Following the waypoints of {}", w.file_name().map_or(w.as_os_str(), |n| n).to_string_lossy())
        }
        (None, Some(task)) if task == ["grasp"] => format!("Grasping the object{scenario}"),
        (None, Some(task)) if task == ["follow"] => {
            format!("Follow-the-leader along the tip's path, inserted by the stage{scenario}")
        }
        _ => format!("Board writing of \"{}\"{scenario}", config.board.text),
    }
}

/// The config of the run: the file (or the prototype), the scenario and text on top,
/// validated as a whole (the scenario may add what the file's fields count, as the
/// pipe's stage is one more drive for `ethercat.bus_positions`), and the board placed where this arm can write on it (unless the config
/// places it), so that the run's config.toml says where it was.
fn load_config(args: &LaunchArgs) -> Result<Config, Exit> {
    let mut config = match &args.config {
        Some(p) => Config::load_unvalidated(p).map_err(|e| {
            error!("{e}");
            Exit::BadConfig
        })?,
        None => Config::default(),
    };
    if let Some(s) = args.scenario {
        s.apply(&mut config);
    }
    if let Some(t) = &args.text {
        config.board.text = t.clone();
    }
    let mut config = config.validated().map_err(|e| {
        error!("{e}");
        Exit::BadConfig
    })?;
    if args.waypoints.is_none() && args.task.is_none() && args.scenario.is_none_or(|s| s.task() == ["write"]) {
        let board = cdhrm_planner::place_board(&config, &cdhrm_kinematics::Chain::new(&config.arm)).map_err(|e| {
            error!("trajectory refused; nothing was started: {e}");
            Exit::Refused
        })?;
        if config.board.auto_place {
            info!(
                "board placed from the arm's workspace: {} m from the base, letters {} m high",
                board.distance_m, board.letter_height_m
            );
        }
        config.board = board;
    }
    Ok(config)
}

/// What the options name must exist on this arm: a fault's cable, a waypoint file.
fn check_options(args: &LaunchArgs, config: &Config) -> Result<(), Exit> {
    let refuse = |why: String| {
        error!("{why}; nothing was started");
        Exit::BadConfig
    };
    if args.hal.is_ethercat() {
        if let Some(f) = args.hw_fault.iter().find(|f| matches!(f, HwFault::ClockStall { .. })) {
            return Err(refuse(format!(
                "--hw-fault = '{f}': the DAQ's sample clock; with --hal ethercat the master keeps the clock"
            )));
        }
        if matches!(args.hal, crate::hal::HalChoice::Ethercat(_)) && !args.hw_fault.is_empty() {
            return Err(refuse(
                "--hw-fault: simulated faults need simulated drives (--hal sim or ethercat), not real ones".into(),
            ));
        }
        if args.host.is_some() {
            return Err(refuse("--hal ethercat with --host: not yet (the drives are on the base's bus)".into()));
        }
        if matches!(args.hal, crate::hal::HalChoice::Ethercat(_))
            && args.inject.iter().any(|i| i.action == Action::Unplug)
        {
            return Err(refuse(
                "--inject unplug: the emulated bus's cable (--hal ethercat); a real one is pulled by hand".into(),
            ));
        }
    } else if let Some(i) = args.inject.iter().find(|i| i.action == Action::Unplug) {
        return Err(refuse(format!(
            "--inject unplug:{}@{}: there is no EtherCAT cable without --hal ethercat",
            i.target.name(),
            i.tick
        )));
    } else if args.scan {
        return Err(refuse("--scan: lists an EtherCAT bus; give --hal ethercat or --hal ethercat:IFACE".into()));
    } else if config.plant.stage_start_m != 0.0 {
        return Err(refuse(format!(
            "plant.stage_start_m = {}: the simulated DAQ's stage cannot be homed (its ESCON in speed mode has no homing); \
             a stage off its retracted end is homed by an EtherCAT drive (--hal ethercat)",
            config.plant.stage_start_m
        )));
    }
    for f in &args.hw_fault {
        let HwFault::Channel { fault, cable, .. } = *f else { continue };
        if fault.needs_ethercat() && !args.hal.is_ethercat() {
            return Err(refuse(format!("--hw-fault = '{f}': a fault of the EtherCAT bus; it needs --hal ethercat")));
        }
        if cable == cdhrm_shared::faults::STAGE_CHANNEL {
            if !config.insertion.present {
                return Err(refuse(format!("--hw-fault = '{f}': this arm has no insertion stage (insertion.present)")));
            }
            if fault == HardwareFault::CableBreak {
                return Err(refuse(format!("--hw-fault = '{f}': the insertion stage has no cable to break")));
            }
        } else if cable >= config.arm.cables() {
            return Err(refuse(format!(
                "--hw-fault = '{f}': cable {} is beyond this arm's {} cables",
                cable + 1,
                config.arm.cables()
            )));
        }
    }
    if let Some(w) = args.waypoints.as_ref().filter(|w| !w.is_file()) {
        return Err(refuse(format!("--waypoints = '{}': no such file", w.display())));
    }
    match crate::hosts::split(args) {
        Some(split) => {
            split.map_err(|e| refuse(e.to_string()))?;
            args.endpoints.check().map_err(|e| refuse(e.to_string()))?;
        }
        None if args.endpoints.listen.is_some() || args.endpoints.connect.is_some() => {
            return Err(refuse("--listen and --connect join two hosts' parts of a run: give --host too".into()));
        }
        None => {}
    }
    Ok(())
}

/// Every binary this run starts is built, before anything starts (`launch.sh` builds
/// only those its options ask for): the planner, which checks the task on either host,
/// this host's processes, the viewer with `--view`, the bridge with `--host`. A missing
/// one is named with the command that builds it.
fn check_binaries(args: &LaunchArgs, bin_dir: &Path) -> Result<(), Exit> {
    let split = crate::hosts::split(args).and_then(Result::ok);
    let mut needed: Vec<&str> = ProcessKind::ALL
        .into_iter()
        .filter(|&kind| kind == ProcessKind::Planner || crate::hosts::is_local(split.as_ref(), kind))
        .map(ProcessKind::binary)
        .collect();
    needed.extend(args.view.then_some("cdhrm-view"));
    needed.extend(args.host.is_some().then_some("cdhrm-bridge"));
    needed.extend(args.hal.is_ethercat().then_some("cdhrm-hal"));
    let missing: Vec<&str> = needed.into_iter().filter(|bin| !bin_dir.join(bin).is_file()).collect();
    if missing.is_empty() {
        return Ok(());
    }
    let build: Vec<String> = missing.iter().map(|bin| format!("--bin {bin}")).collect();
    error!(
        "not built in {}: {}; nothing was started (build with `cargo build --release {}`, or run through launch.sh)",
        bin_dir.display(),
        missing.join(", "),
        build.join(" ")
    );
    Err(Exit::ProcessFailed)
}

/// Refuse a bad trajectory before anything starts (the arm starts straight): the
/// planner's `--check` of the whole task; its verdict (JSON: samples, duration, peaks).
fn check_trajectory(prepared: &Prepared) -> Result<serde_json::Value, Exit> {
    let planner = prepared.bin_dir.join(ProcessKind::Planner.binary());
    let check = Command::new(&planner)
        .args(["--config", &prepared.config_path.display().to_string(), "--check"])
        .args(&prepared.task_args)
        .stdout(Stdio::piped())
        .output();
    match check {
        Ok(out) if out.status.success() => {
            let verdict = String::from_utf8_lossy(&out.stdout);
            info!("trajectory accepted: {}", verdict.trim());
            Ok(serde_json::from_str(verdict.trim()).unwrap_or_default())
        }
        Ok(out) => {
            error!("trajectory refused; nothing was started:\n{}", String::from_utf8_lossy(&out.stderr).trim());
            Err(if out.status.code().and_then(Exit::from_code) == Some(Exit::BadConfig) {
                Exit::BadConfig
            } else {
                Exit::Refused
            })
        }
        Err(e) => {
            error!("cannot run {}: {e} (build with `cargo build --release`)", planner.display());
            Err(Exit::ProcessFailed)
        }
    }
}

/// UTC date and time, and the pid: `20261215-063425-4233`.
pub fn default_run_id() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (d, s) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970 (Howard Hinnant's algorithm).
    let z = d as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}{month:02}{day:02}-{:02}{:02}{:02}-{}", s / 3600, s / 60 % 60, s % 60, std::process::id())
}
