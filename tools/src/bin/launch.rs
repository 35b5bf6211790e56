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

use cdhrm_shared::process::init_logging;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Inbox};
use cdhrm_shared::{Config, Health, ProcessKind, ProcessState};
use clap::Parser;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

#[derive(Parser)]
#[command(name = "cdhrm-launch", version, about = "Run a task on the (simulated) arm and report it")]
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
}

/// Exit codes.
const EXIT_BAD_CONFIG: u8 = 2;
const EXIT_REFUSED: u8 = 3;
const EXIT_PROCESS_FAILED: u8 = 4;
const EXIT_FAULTS: u8 = 5;
const EXIT_DOMAIN_BUSY: u8 = 6;
const EXIT_INTERRUPTED: u8 = 130;

const READY_TIMEOUT: Duration = Duration::from_secs(20);
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

struct Proc {
    name: &'static str,
    kind: ProcessKind,
    child: Child,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    ExitCode::from(run(&args))
}

fn run(args: &Args) -> u8 {
    let mut config = match &args.config {
        Some(p) => match Config::load(p) {
            Ok(c) => c,
            Err(e) => {
                error!("{e}");
                return EXIT_BAD_CONFIG;
            }
        },
        None => Config::default(),
    };
    if let Some(t) = &args.text {
        config.board.text = t.clone();
    }
    let config = match config.validated() {
        Ok(c) => c,
        Err(e) => {
            error!("{e}");
            return EXIT_BAD_CONFIG;
        }
    };
    let bin_dir = args.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf)).unwrap_or_default()
    });
    let run_id = args.run_id.clone().unwrap_or_else(default_run_id);
    let run_dir = args.runs_dir.join(&run_id);
    if let Err(e) = std::fs::create_dir_all(&run_dir) {
        error!("cannot create {}: {e}", run_dir.display());
        return EXIT_PROCESS_FAILED;
    }
    let config_path = run_dir.join("config.toml");
    if let Err(e) = std::fs::write(&config_path, config.to_toml_string()) {
        error!("cannot write {}: {e}", config_path.display());
        return EXIT_PROCESS_FAILED;
    }
    let domain = args.domain.clone().unwrap_or_else(|| format!("cdhrm-{}", std::process::id()));
    let mut task_args: Vec<String> = match &args.waypoints {
        Some(w) => vec!["waypoints".into(), w.display().to_string()],
        None => vec!["write".into()],
    };

    // Refuse a bad trajectory before anything starts (the arm starts straight).
    let check = Command::new(bin_dir.join("cdhrm-planner"))
        .args(["--config", &config_path.display().to_string(), "--check"])
        .args(&task_args)
        .stdout(Stdio::piped())
        .output();
    match check {
        Ok(out) if out.status.success() => info!("trajectory accepted: {}", String::from_utf8_lossy(&out.stdout).trim()),
        Ok(out) => {
            error!("trajectory refused; nothing was started:\n{}", String::from_utf8_lossy(&out.stderr).trim());
            return if out.status.code() == Some(2) { EXIT_BAD_CONFIG } else { EXIT_REFUSED };
        }
        Err(e) => {
            error!("cannot run {}: {e} (build with `cargo build --release`)", bin_dir.join("cdhrm-planner").display());
            return EXIT_PROCESS_FAILED;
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
                error!("domain {domain} is in use by a live run: {}; stop it or choose another --domain", live.join(", "));
                return EXIT_DOMAIN_BUSY;
            }
        }
        Err(e) => {
            error!("cannot survey domain {domain}: {e}");
            return EXIT_PROCESS_FAILED;
        }
    }
    let node = match node(&domain, "launcher") {
        Ok(n) => n,
        Err(e) => {
            error!("{e}");
            return EXIT_PROCESS_FAILED;
        }
    };
    let health = match Inbox::<Health>::new(&node, &domain, Topic::Health) {
        Ok(h) => h,
        Err(e) => {
            error!("{e}");
            return EXIT_PROCESS_FAILED;
        }
    };

    let common = |lockstep: bool| {
        let mut v = vec!["--domain".to_string(), domain.clone(), "--config".into(), config_path.display().to_string()];
        if lockstep {
            v.push("--lockstep".into());
        }
        v
    };
    let rt: Vec<String> = if args.lockstep { vec![] } else { vec!["--rt-priority".into(), args.rt_priority.to_string(), "--cpu".into(), "1".into()] };
    let mut log_arg = common(args.lockstep);
    log_arg.extend(["--out".into(), run_dir.join("log.bin").display().to_string()]);
    let mut hal_args = common(args.lockstep);
    hal_args.extend(rt.iter().cloned());
    let mut servo_args = common(args.lockstep);
    servo_args.extend(rt.iter().cloned());
    let mut kin_args = vec!["--config".to_string(), config_path.display().to_string(), "serve".into(), "--domain".into(), domain.clone()];
    if args.lockstep {
        kin_args.push("--lockstep".into());
    }
    let mut planner_args = common(args.lockstep);
    planner_args.append(&mut task_args);
    let plan: [(&'static str, &str, ProcessKind, Vec<String>); 5] = [
        ("recorder", "cdhrm-record", ProcessKind::Recorder, log_arg),
        ("hal-sim", "cdhrm-hal-sim", ProcessKind::HalSim, hal_args),
        ("servo", "cdhrm-servo", ProcessKind::Servo, servo_args),
        ("kinematics", "cdhrm-kinematics", ProcessKind::Kinematics, kin_args),
        ("planner", "cdhrm-planner", ProcessKind::Planner, planner_args),
    ];
    info!(run = %run_dir.display(), domain = %domain, lockstep = args.lockstep, "starting");
    let started = Instant::now();
    let mut procs: Vec<Proc> = Vec::new();
    let mut outcome = 0u8;
    for (name, binary, kind, argv) in plan {
        let stderr = std::fs::File::create(run_dir.join(format!("{name}.log"))).map(Stdio::from).unwrap_or(Stdio::inherit());
        let spawned = Command::new(bin_dir.join(binary))
            .args(&argv)
            .stdout(Stdio::null())
            .stderr(stderr)
            // Own process group: the terminal's Ctrl-C reaches only the launcher, which
            // then stops the children in order.
            .process_group(0)
            .spawn();
        match spawned {
            Ok(child) => procs.push(Proc { name, kind, child }),
            Err(e) => {
                error!("cannot start {name}: {e}");
                outcome = EXIT_PROCESS_FAILED;
                break;
            }
        }
        if let Err(e) = wait_ready(&node, &health, procs.last_mut().unwrap()) {
            error!("{e} (see {})", run_dir.join(format!("{name}.log")).display());
            outcome = EXIT_PROCESS_FAILED;
            break;
        }
        info!("{name} ready");
    }

    // Run: until the planner exits, a child dies, or Ctrl-C.
    let mut faults = 0u64;
    if outcome == 0 {
        let mut last_progress = Instant::now();
        let mut tick = 0;
        loop {
            if !keep_running(&node) {
                warn!("interrupted: stopping in order");
                outcome = EXIT_INTERRUPTED;
                break;
            }
            while let Ok(Some(h)) = health.try_recv() {
                tick = tick.max(h.tick);
                if h.state == ProcessState::Fault as u8 {
                    faults += 1;
                }
            }
            if let Some(p) = procs.iter_mut().find(|p| p.kind == ProcessKind::Planner) {
                if let Ok(Some(status)) = p.child.try_wait() {
                    match status.code() {
                        Some(0) => info!("task complete"),
                        Some(3) => {
                            error!("planner refused the trajectory");
                            outcome = EXIT_REFUSED;
                        }
                        other => {
                            error!("planner ended with {other:?}");
                            outcome = EXIT_PROCESS_FAILED;
                        }
                    }
                    break;
                }
            }
            if let Some(p) = procs.iter_mut().find_map(|p| {
                (p.kind != ProcessKind::Planner && matches!(p.child.try_wait(), Ok(Some(_)))).then_some(p.name)
            }) {
                error!("{p} died during the run");
                outcome = EXIT_PROCESS_FAILED;
                break;
            }
            if last_progress.elapsed() >= Duration::from_secs(1) {
                info!("tick {tick}, {:.1} s", started.elapsed().as_secs_f64());
                last_progress = Instant::now();
            }
            health.wait(Duration::from_millis(100)).ok();
        }
    }

    // Stop in order: the clock first, then the servo, the solver, the planner, the log.
    for name in ["hal-sim", "servo", "kinematics", "planner", "recorder"] {
        if let Some(p) = procs.iter_mut().find(|p| p.name == name) {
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
            if outcome == 0 && (s.watchdog_trips > 0 || faults > 0) {
                outcome = EXIT_FAULTS;
            }
        }
        Err(e) => {
            if outcome == 0 {
                error!("report failed: {e}");
                outcome = EXIT_PROCESS_FAILED;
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
            return Err(format!("{} exited before it was ready ({status})", p.name));
        }
        if Instant::now() >= deadline {
            return Err(format!("{} not ready within {READY_TIMEOUT:?}", p.name));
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
    warn!("{} did not stop on SIGTERM: killing it", p.name);
    let _ = p.child.kill();
    let _ = p.child.wait();
}
