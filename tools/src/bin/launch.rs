//! `cdhrm-launch`: runs one task on the arm. It checks the config and the trajectory
//! before anything starts, starts recorder, hal-sim, servo, kinematics and planner in
//! that order (each waited for until its Health says Ready), shows progress, stops them
//! in order when the task ends or on Ctrl-C (hal-sim first, so the clock stops before
//! the servo; the recorder last, so it drains everything), reaps every child, writes the
//! report into the run directory, and exits with a code that says what happened. It
//! first cleans the resources of dead nodes in its domain (a crash of everything) and
//! refuses a domain in which a run is alive.
//!
//! The recorder starts first, not fourth: a subscriber only sees what is published after
//! it exists, and the log must hold the run from its first tick.

use cdhrm_runtime::init_logging;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Inbox};
use cdhrm_shared::{Config, Exit, Health, ProcessKind, ProcessState, SensorFeedback};
use cdhrm_tools::scenario::Scenario;
use cdhrm_tools::servo_watch::{ServoAction, ServoWatch};
use cdhrm_tools::supervision::{Event, EventKind};
use clap::Parser;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

#[derive(Parser, Clone)]
#[command(
    name = "cdhrm-launch",
    version,
    about = "Run a task on the (simulated) arm and report it",
    after_help = format!("Exit codes:\n{}", Exit::table())
)]
struct Args {
    /// Configuration TOML (default: the prototype writing "ZJU").
    #[arg(long)]
    config: Option<PathBuf>,
    /// Lockstep: deterministic and as fast as the machine allows.
    #[arg(long)]
    lockstep: bool,
    /// Text to write (overrides board.text).
    #[arg(long)]
    text: Option<String>,
    /// Run waypoints from this CSV/TOML file instead of writing.
    #[arg(long)]
    waypoints: Option<PathBuf>,
    /// One of the paper's experiments (on top of --config): board (in air), set1 (in
    /// water), set2 (in water, 500 g load), set3 (grasp from the container), or all four
    /// one after the other with a side-by-side report.
    #[arg(long, value_enum)]
    scenario: Option<Scenario>,
    /// Service-name domain (default: unique per launch).
    #[arg(long)]
    domain: Option<String>,
    /// Directory that receives runs/<id>/.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Run id (default: UTC time and pid).
    #[arg(long)]
    run_id: Option<String>,
    /// Where the cdhrm binaries are (default: beside this one).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Real time: SCHED_FIFO priority for servo and hal-sim, where permitted.
    #[arg(long, default_value_t = 80)]
    rt_priority: i32,
    /// Inject a process fault: `kill:PROCESS@TICK` (SIGKILL) or `stop:PROCESS@TICK+MS`
    /// (SIGSTOP, SIGCONT MS later). Repeatable.
    #[arg(long, value_parser = parse_injection)]
    inject: Vec<Injection>,
    /// Inject a simulated hardware fault, passed to hal-sim: KIND:CABLE@TICK with KIND
    /// encoder-stuck, encoder-jump, motor-stall, drive-fault or cable-break; or
    /// clock-stall@TICK+MS (the DAQ's sample clock stops for MS ms). Repeatable.
    #[arg(long)]
    hw_fault: Vec<String>,
    /// Real time: how the servo and hal-sim wait for their next sample.
    #[arg(long, value_enum, default_value_t = cdhrm_shared::transport::Wakeup::Event)]
    wakeup: cdhrm_shared::transport::Wakeup,
    /// Planning load (latency benchmarks): extra cold IK solves per task point in the
    /// kinematics process.
    #[arg(long, default_value_t = 0)]
    planning_load: u32,
}

#[derive(Debug, Clone)]
struct Injection {
    target: String,
    tick: u64,
    stop_ms: Option<u64>,
}

fn parse_injection(text: &str) -> Result<Injection, String> {
    let bad = || format!("--inject = '{text}': expected kill:PROCESS@TICK or stop:PROCESS@TICK+MS");
    let (action, rest) = text.split_once(':').ok_or_else(bad)?;
    let (target, when) = rest.split_once('@').ok_or_else(bad)?;
    if ProcessKind::from_name(target).is_none() {
        return Err(format!("--inject = '{text}': no process '{target}'"));
    }
    let (tick, stop_ms) = match action {
        "kill" => (when.parse().map_err(|_| bad())?, None),
        "stop" => {
            let (t, ms) = when.split_once('+').ok_or_else(bad)?;
            (t.parse().map_err(|_| bad())?, Some(ms.parse().map_err(|_| bad())?))
        }
        _ => return Err(bad()),
    };
    Ok(Injection { target: target.to_string(), tick, stop_ms })
}

/// How to start one process.
struct Spec {
    kind: ProcessKind,
    argv: Vec<String>,
}

/// Starts processes, restarts them by policy, and keeps the record of what happened.
struct Supervisor {
    run_dir: PathBuf,
    bin_dir: PathBuf,
    started: Instant,
    events: Vec<Event>,
    restarts: std::collections::HashMap<&'static str, u32>,
}

impl Supervisor {
    fn event(&mut self, tick: u64, process: &'static str, event: EventKind, detail: &str) {
        warn!("{process} {event} at tick {tick}: {detail}");
        self.events.push(Event {
            time_s: self.started.elapsed().as_secs_f64(),
            tick,
            process: process.into(),
            event,
            detail: detail.into(),
        });
    }

    /// Start `spec` (restart number `restart`, if any) and wait until it is ready.
    fn start(
        &self,
        spec: &Spec,
        node: &cdhrm_shared::transport::Node<cdhrm_shared::transport::ipc::Service>,
        health: &Inbox<Health>,
        restart: Option<u32>,
    ) -> Result<Proc, String> {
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
        let child = Command::new(self.bin_dir.join(spec.kind.binary()))
            .args(&argv)
            .stdout(Stdio::null())
            .stderr(stderr)
            // Own process group: the terminal's Ctrl-C reaches only the launcher, which
            // then stops the children in order.
            .process_group(0)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", spec.kind.name()))?;
        let mut p = Proc { kind: spec.kind, child };
        wait_ready(node, health, &mut p).map_err(|e| format!("{e} (see {})", log.display()))?;
        Ok(p)
    }

    fn restart(
        &mut self,
        tick: u64,
        spec: &Spec,
        node: &cdhrm_shared::transport::Node<cdhrm_shared::transport::ipc::Service>,
        health: &Inbox<Health>,
    ) -> Result<Proc, String> {
        let n = self.restarts.entry(spec.kind.name()).or_insert(0);
        *n += 1;
        let n = *n;
        if n > MAX_RESTARTS {
            return Err(format!("{} died {n} times: giving up", spec.kind.name()));
        }
        let p = self.start(spec, node, health, Some(n))?;
        let detail = if spec.kind == ProcessKind::Servo { "restarted with --rearm" } else { "restarted" };
        self.event(tick, spec.kind.name(), EventKind::Restarted, &format!("{detail} (pid {})", p.child.id()));
        Ok(p)
    }

    fn write_summary(&self) {
        let path = self.run_dir.join("supervision.json");
        let _ = std::fs::write(&path, serde_json::to_string_pretty(&self.events).unwrap_or_default());
        for e in &self.events {
            info!("supervision: {:.3} s tick {} {} {} {}", e.time_s, e.tick, e.process, e.event, e.detail);
        }
    }
}

/// Restarts per process before the supervisor gives up.
const MAX_RESTARTS: u32 = 3;

const READY_TIMEOUT: Duration = Duration::from_secs(20);
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

struct Proc {
    kind: ProcessKind,
    child: Child,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    if args.scenario == Some(Scenario::All) {
        return run_all(&args).into();
    }
    run(&args).into()
}

/// Every set, each a run of its own under `<runs>/<id>/<set>`, then `sets.md` beside them.
fn run_all(args: &Args) -> Exit {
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
        runs.push((set, dir.join(set.name())));
    }
    match cdhrm_tools::report::compare_sets(&runs, &dir.join("sets.md")) {
        Ok(()) => info!("side-by-side report: {}", dir.join("sets.md").display()),
        Err(e) => {
            error!("side-by-side report: {e}");
            worst = worst.max(Exit::ProcessFailed);
        }
    }
    worst
}

fn run(args: &Args) -> Exit {
    let mut config = match &args.config {
        Some(p) => match Config::load(p) {
            Ok(c) => c,
            Err(e) => {
                error!("{e}");
                return Exit::BadConfig;
            }
        },
        None => Config::default(),
    };
    if let Some(s) = args.scenario {
        s.apply(&mut config);
    }
    if let Some(t) = &args.text {
        config.board.text = t.clone();
    }
    let config = match config.validated() {
        Ok(c) => c,
        Err(e) => {
            error!("{e}");
            return Exit::BadConfig;
        }
    };
    // The board goes where this arm can write on it (unless the config places it), so
    // that the run's config.toml says where it was.
    let mut config = config;
    if args.waypoints.is_none() && args.scenario.is_none_or(|s| s.task() == ["write"]) {
        match cdhrm_planner::place_board(&config, &cdhrm_kinematics::Chain::new(&config.arm)) {
            Ok(board) => {
                if config.board.auto_place {
                    info!(
                        "board placed from the arm's workspace: {} m from the base, letters {} m high",
                        board.distance_m, board.letter_height_m
                    );
                }
                config.board = board;
            }
            Err(e) => {
                error!("trajectory refused; nothing was started: {e}");
                return Exit::Refused;
            }
        }
    }
    let bin_dir = args.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf)).unwrap_or_default()
    });
    let run_id = args.run_id.clone().unwrap_or_else(default_run_id);
    let run_dir = args.runs_dir.join(&run_id);
    if let Err(e) = std::fs::create_dir_all(&run_dir) {
        error!("cannot create {}: {e}", run_dir.display());
        return Exit::ProcessFailed;
    }
    let config_path = run_dir.join("config.toml");
    if let Err(e) = std::fs::write(&config_path, config.to_toml_string()) {
        error!("cannot write {}: {e}", config_path.display());
        return Exit::ProcessFailed;
    }
    let domain = args.domain.clone().unwrap_or_else(|| format!("cdhrm-{}", std::process::id()));
    let mut task_args: Vec<String> = match (&args.waypoints, args.scenario) {
        (Some(w), _) => vec!["waypoints".into(), w.display().to_string()],
        (None, Some(s)) => s.task(),
        (None, None) => vec!["write".into()],
    };

    // Refuse a bad trajectory before anything starts (the arm starts straight).
    let check = Command::new(bin_dir.join(ProcessKind::Planner.binary()))
        .args(["--config", &config_path.display().to_string(), "--check"])
        .args(&task_args)
        .stdout(Stdio::piped())
        .output();
    match check {
        Ok(out) if out.status.success() => {
            info!("trajectory accepted: {}", String::from_utf8_lossy(&out.stdout).trim())
        }
        Ok(out) => {
            error!("trajectory refused; nothing was started:\n{}", String::from_utf8_lossy(&out.stderr).trim());
            return if out.status.code().and_then(Exit::from_code) == Some(Exit::BadConfig) {
                Exit::BadConfig
            } else {
                Exit::Refused
            };
        }
        Err(e) => {
            error!(
                "cannot run {}: {e} (build with `cargo build --release`)",
                bin_dir.join(ProcessKind::Planner.binary()).display()
            );
            return Exit::ProcessFailed;
        }
    }

    // A domain left behind by a crash (every process SIGKILLed) is cleaned; a domain in
    // use by a live run is refused: two runs must never drive the same arm.
    match cdhrm_shared::transport::survey_domain(&domain, true) {
        Ok(survey) => {
            if !survey.dead.is_empty() {
                warn!("removed the resources of dead nodes in domain {domain}: {}", survey.dead.join(", "));
            }
            if !survey.alive.is_empty() {
                let live: Vec<String> = survey.alive.iter().map(|(n, pid)| format!("{n} (pid {pid})")).collect();
                error!(
                    "domain {domain} is in use by a live run: {}; stop it or choose another --domain",
                    live.join(", ")
                );
                return Exit::DomainBusy;
            }
        }
        Err(e) => {
            error!("cannot survey domain {domain}: {e}");
            return Exit::ProcessFailed;
        }
    }
    let node = match node(&domain, "launcher") {
        Ok(n) => n,
        Err(e) => {
            error!("{e}");
            return Exit::ProcessFailed;
        }
    };
    let health = match Inbox::<Health>::new(&node, &domain, Topic::Health) {
        Ok(h) => h,
        Err(e) => {
            error!("{e}");
            return Exit::ProcessFailed;
        }
    };

    let common = |lockstep: bool| {
        let mut v = vec!["--domain".to_string(), domain.clone(), "--config".into(), config_path.display().to_string()];
        if lockstep {
            v.push("--lockstep".into());
        }
        v
    };
    let rt: Vec<String> = if args.lockstep {
        vec![]
    } else {
        let wakeup = args.wakeup.as_str().to_string();
        vec![
            "--rt-priority".into(),
            args.rt_priority.to_string(),
            "--cpu".into(),
            "1".into(),
            "--wakeup".into(),
            wakeup,
        ]
    };
    let mut log_arg = common(args.lockstep);
    log_arg.extend(["--out".into(), run_dir.join("log.bin").display().to_string()]);
    let mut hal_args = common(args.lockstep);
    hal_args.extend(rt.iter().cloned());
    for f in &args.hw_fault {
        match f.strip_prefix("clock-stall@") {
            Some(when) => hal_args.extend(["--clock-stall".to_string(), when.to_string()]),
            None => hal_args.extend(["--fault".to_string(), f.clone()]),
        }
    }
    let mut servo_args = common(args.lockstep);
    servo_args.extend(rt.iter().cloned());
    let mut kin_args = vec![
        "--config".to_string(),
        config_path.display().to_string(),
        "serve".into(),
        "--domain".into(),
        domain.clone(),
    ];
    if args.lockstep {
        kin_args.push("--lockstep".into());
    }
    if args.planning_load > 0 {
        kin_args.extend(["--planning-load".into(), args.planning_load.to_string()]);
    }
    let mut planner_args = common(args.lockstep);
    planner_args.append(&mut task_args);
    let specs: Vec<Spec> = vec![
        Spec { kind: ProcessKind::Recorder, argv: log_arg },
        Spec { kind: ProcessKind::HalSim, argv: hal_args },
        Spec { kind: ProcessKind::Servo, argv: servo_args },
        Spec { kind: ProcessKind::Kinematics, argv: kin_args },
        Spec { kind: ProcessKind::Planner, argv: planner_args },
    ];
    let feedback = match Inbox::<SensorFeedback>::sparse(&node, &domain, Topic::SensorFeedback) {
        Ok(f) => f,
        Err(e) => {
            error!("{e}");
            return Exit::ProcessFailed;
        }
    };
    info!(run = %run_dir.display(), domain = %domain, lockstep = args.lockstep, "starting");
    let started = Instant::now();
    let mut sup =
        Supervisor { run_dir: run_dir.clone(), bin_dir, started, events: Vec::new(), restarts: Default::default() };
    let mut procs: Vec<Proc> = Vec::new();
    let mut outcome = Exit::Done;
    for spec in &specs {
        match sup.start(spec, &node, &health, None) {
            Ok(p) => procs.push(p),
            Err(e) => {
                error!("{e}");
                outcome = Exit::ProcessFailed;
                break;
            }
        }
        info!("{} ready", spec.kind.name());
    }

    // Run: until the planner finishes, an unrecoverable death, or Ctrl-C. Restart
    // policy: recorder, kinematics and planner are restarted at once (at most
    // MAX_RESTARTS each); the servo only once hal-sim shows its watchdog expired (its
    // outputs are safe), and then with --rearm; a dead hal-sim (the hardware) ends the run.
    let mut faults = 0u64;
    let mut injections = args.inject.clone();
    let mut resume_at: Vec<(Instant, u32, &'static str)> = Vec::new();
    let mut servo_watch = ServoWatch::default();
    let mut tick = 0u64;
    if outcome == Exit::Done {
        let mut last_progress = Instant::now();
        'run: loop {
            if !keep_running(&node) {
                warn!("interrupted: stopping in order");
                outcome = Exit::Interrupted;
                break;
            }
            while let Ok(Some(h)) = health.try_recv() {
                if h.state == ProcessState::Fault as u8 {
                    faults += 1;
                    if let Some(f) = h.fault().filter(|f| h.kind == ProcessKind::Servo as u8 && f.is_hardware()) {
                        let what = format!("{f} on cable {}", h.fault_cable + 1);
                        error!("servo safe-stopped the arm: {what}; ending the run");
                        sup.event(h.tick, ProcessKind::Servo.name(), EventKind::SafeStop, &what);
                        outcome = Exit::Faults;
                        break 'run;
                    }
                }
            }
            while let Ok(Some(fb)) = feedback.try_recv() {
                tick = tick.max(fb.tick);
                servo_watch.feedback(fb.tick, fb.watchdog_expired != 0);
            }
            // Injected faults: real signals at a given tick.
            injections.retain(|inj| {
                if tick < inj.tick {
                    return true;
                }
                if let Some(p) = procs.iter().find(|p| p.kind.name() == inj.target) {
                    let pid = p.child.id();
                    let signal = if inj.stop_ms.is_some() { libc::SIGSTOP } else { libc::SIGKILL };
                    // SAFETY: signalling our own child by pid.
                    unsafe { libc::kill(pid as i32, signal) };
                    let what = match inj.stop_ms {
                        Some(ms) => {
                            resume_at.push((Instant::now() + Duration::from_millis(ms), pid, p.kind.name()));
                            format!("SIGSTOP for {ms} ms")
                        }
                        None => "SIGKILL".to_string(),
                    };
                    sup.event(tick, p.kind.name(), EventKind::Injected, &what);
                }
                false
            });
            resume_at.retain(|&(at, pid, name)| {
                if Instant::now() < at {
                    return true;
                }
                // SAFETY: as above.
                unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                sup.event(tick, name, EventKind::Injected, "SIGCONT");
                false
            });
            // Deaths and the restart policy.
            let mut i = 0;
            while i < procs.len() {
                let status = match procs[i].child.try_wait() {
                    Ok(Some(status)) => status,
                    _ => {
                        i += 1;
                        continue;
                    }
                };
                let p = procs.remove(i);
                if p.kind == ProcessKind::Planner && status.code() == Some(0) {
                    info!("task complete");
                    break 'run;
                }
                if p.kind == ProcessKind::Planner && status.code() == Some(i32::from(Exit::Refused.code())) {
                    error!("planner refused the trajectory");
                    outcome = Exit::Refused;
                    break 'run;
                }
                sup.event(tick, p.kind.name(), EventKind::Died, &status.to_string());
                let spec = specs.iter().find(|s| s.kind == p.kind).unwrap();
                match p.kind {
                    ProcessKind::HalSim => {
                        error!("hal-sim (the hardware) died: stopping");
                        outcome = Exit::ProcessFailed;
                        break 'run;
                    }
                    ProcessKind::Servo => servo_watch.died(),
                    _ => match sup.restart(tick, spec, &node, &health) {
                        Ok(p) => procs.push(p),
                        Err(e) => {
                            error!("{e}");
                            outcome = Exit::ProcessFailed;
                            break 'run;
                        }
                    },
                }
            }
            // The servo under the watchdog (see `cdhrm_tools::servo_watch`): a stop is
            // followed by the restart at once when the watchdog has expired.
            loop {
                match servo_watch.action() {
                    ServoAction::Nothing => break,
                    ServoAction::Stop => {
                        if let Some(pos) = procs.iter().position(|p| p.kind == ProcessKind::Servo) {
                            let mut p = procs.remove(pos);
                            sup.event(tick, p.kind.name(), EventKind::Stopped, "watchdog expired under it");
                            stop(&mut p);
                        }
                        servo_watch.stopped();
                    }
                    ServoAction::Restart => {
                        let spec = specs.iter().find(|s| s.kind == ProcessKind::Servo).unwrap();
                        match sup.restart(tick, spec, &node, &health) {
                            Ok(p) => procs.push(p),
                            Err(e) => {
                                error!("{e}");
                                outcome = Exit::ProcessFailed;
                                break 'run;
                            }
                        }
                        // What was published while it started is not its doing.
                        while let Ok(Some(fb)) = feedback.try_recv() {
                            tick = tick.max(fb.tick);
                            servo_watch.feedback(fb.tick, fb.watchdog_expired != 0);
                        }
                        servo_watch.restarted(tick);
                        break;
                    }
                }
            }
            if last_progress.elapsed() >= Duration::from_secs(1) {
                info!("tick {tick}, {:.1} s", started.elapsed().as_secs_f64());
                last_progress = Instant::now();
            }
            feedback.wait(Duration::from_millis(20)).ok();
        }
    }
    if outcome == Exit::Done
        && !sup.events.is_empty()
        && sup.events.iter().any(|e| matches!(e.event, EventKind::Died | EventKind::Stopped))
    {
        outcome = Exit::Recovered;
    }
    sup.write_summary();

    // Stop in order: the clock first, then the servo, the solver, the planner, the log.
    for kind in
        [ProcessKind::HalSim, ProcessKind::Servo, ProcessKind::Kinematics, ProcessKind::Planner, ProcessKind::Recorder]
    {
        if let Some(p) = procs.iter_mut().find(|p| p.kind == kind) {
            // A process left SIGSTOPped by an injection must be resumed to hear SIGTERM.
            // SAFETY: signalling our own child by pid.
            unsafe { libc::kill(p.child.id() as i32, libc::SIGCONT) };
            stop(p);
        }
    }
    if !run_dir.join("log.bin").exists() {
        return outcome;
    }
    // Report whatever ran, also after a failure or an interrupt.
    match cdhrm_tools::report::write(&run_dir) {
        Ok(s) => {
            info!(
                "report: {} (max cable RMSE {:.2} µm, real-time factor {:.1}, missed ticks {}, watchdog trips {})",
                run_dir.join("report.md").display(),
                s.max_cable_rmse_m * 1e6,
                s.real_time_factor,
                s.missed_ticks,
                s.watchdog_trips
            );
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
    outcome
}

fn default_run_id() -> String {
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

/// Wait until `p` reports Ready over Health, or fail if it exits or takes too long.
fn wait_ready(
    node: &cdhrm_shared::transport::Node<cdhrm_shared::transport::ipc::Service>,
    health: &Inbox<Health>,
    p: &mut Proc,
) -> Result<(), String> {
    let deadline = Instant::now() + READY_TIMEOUT;
    loop {
        while let Ok(Some(h)) = health.try_recv() {
            if h.kind == p.kind as u8 && h.pid == p.child.id() && h.state >= ProcessState::Ready as u8 {
                return Ok(());
            }
        }
        if let Ok(Some(status)) = p.child.try_wait() {
            return Err(format!("{} exited before it was ready ({status})", p.kind.name()));
        }
        if Instant::now() >= deadline {
            return Err(format!("{} not ready within {READY_TIMEOUT:?}", p.kind.name()));
        }
        if !keep_running(node) {
            return Err("interrupted while starting".into());
        }
        health.wait(Duration::from_millis(100)).map_err(|e| e.to_string())?;
    }
}

/// SIGTERM, wait, then SIGKILL; always reaped.
fn stop(p: &mut Proc) {
    if let Ok(Some(_)) = p.child.try_wait() {
        return;
    }
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + STOP_TIMEOUT;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = p.child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    warn!("{} did not stop on SIGTERM: killing it", p.kind.name());
    let _ = p.child.kill();
    let _ = p.child.wait();
}
