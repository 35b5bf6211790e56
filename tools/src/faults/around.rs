//! Faults around the control processes: the launcher's death (mid-task and during
//! start-up), a full disk, the run directory removed, two launchers racing for one
//! domain. Each runs the real launcher, real time, and watches it from outside: /proc
//! for its children, the domain's own clock for the tick to strike at, the run log and
//! the supervision record afterwards.

use super::{Analysis, Kind, Outcome, FAULT_TICK, WATCHDOG_TICKS};
use crate::error::{context, failed, ToolError};
use crate::procs;
use cdhrm_launcher::supervision::{self, EventKind};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, survey_domain, Inbox};
use cdhrm_shared::{Exit, SensorFeedback};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Every child of a dead launcher must be gone within this (issue 12's target).
const CHILDREN_GONE_WITHIN: Duration = Duration::from_secs(1);

/// The full disk: a tmpfs this small, of which the launcher reserves 4 MiB for the
/// report; the log (~2 MB/s) fills the rest in about two seconds of the task.
const FULL_DISK_BYTES: u64 = 8 << 20;

/// The recorder looks for its log file every 500 ms; a tick is 1 ms.
const LOG_CHECK_TICKS: u64 = 600;

/// A launcher of scenario `id` (the "-" task, real time) with `extra` options; its
/// stderr goes to `<runs_dir>/<id>.launch.log`.
fn spawn(bin_dir: &Path, runs_dir: &Path, id: &str, domain: &str, extra: &[&str]) -> Result<Child, ToolError> {
    std::fs::create_dir_all(runs_dir).map_err(context(runs_dir.display()))?;
    let err_path = runs_dir.join(format!("{id}.launch.log"));
    let err = std::fs::File::create(&err_path).map_err(context(err_path.display()))?;
    Command::new(bin_dir.join("cdhrm-launch"))
        .arg("--bin-dir")
        .arg(bin_dir)
        .arg("--runs-dir")
        .arg(runs_dir)
        .args(["--run-id", id, "--domain", domain, "--text", "-"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map_err(context("cdhrm-launch"))
}

pub(super) fn launch_log(runs_dir: &Path, id: &str) -> String {
    std::fs::read_to_string(runs_dir.join(format!("{id}.launch.log"))).unwrap_or_default()
}

/// Wait until the launcher's children named by `ready` are up.
pub(super) fn wait_for_children(
    launcher: &mut Child,
    ready: impl Fn(&[String]) -> bool,
) -> Result<Vec<u32>, ToolError> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let children = procs::children(launcher.id());
        let names: Vec<String> = children.iter().map(|(_, n)| n.clone()).collect();
        if ready(&names) {
            return Ok(children.into_iter().map(|(p, _)| p).collect());
        }
        if launcher.try_wait()?.is_some() {
            return Err(failed(format!("the launcher ended first (children seen: {names:?})")));
        }
        if Instant::now() >= deadline {
            return Err(failed(format!("the launcher never got there (children: {names:?})")));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

const ALL_FIVE: [&str; 5] = ["cdhrm-record", "cdhrm-hal-sim", "cdhrm-servo", "cdhrm-kinematic", "cdhrm-planner"];

fn all_five(names: &[String]) -> bool {
    ALL_FIVE.iter().all(|n| names.iter().any(|m| m == n))
}

/// Wait, on the run's own clock, until it reaches `tick` (every process must be up: a
/// node of ours in the domain before the launcher claims it would be refused as a live
/// run).
pub(super) fn wait_for_tick(domain: &str, tick: u64, launcher: &mut Child) -> Result<(), ToolError> {
    let watcher = node(domain, "faults-watcher")?;
    let clock = Inbox::<SensorFeedback>::sparse(&watcher, domain, Topic::SensorFeedback)?;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        while let Some(fb) = clock.try_recv()? {
            if fb.tick >= tick {
                return Ok(());
            }
        }
        if launcher.try_wait()?.is_some() || Instant::now() >= deadline {
            return Err(failed(format!("the run never reached tick {tick}")));
        }
        clock.wait(Duration::from_millis(50))?;
    }
}

/// How long after `since` the last of `pids` stopped running (None: not within 10 s;
/// those left are killed).
fn gone_after(pids: &[u32], since: Instant) -> Option<Duration> {
    while pids.iter().any(|p| procs::running(*p)) {
        if since.elapsed() > Duration::from_secs(10) {
            for p in pids.iter().filter(|p| procs::running(**p)) {
                // SAFETY: cleaning up after a failed scenario; these are its own grandchildren.
                unsafe { libc::kill(*p as i32, libc::SIGKILL) };
            }
            return None;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Some(since.elapsed())
}

/// The launcher SIGKILLed (an OOM kill, a closed SSH session), mid-task or during
/// start-up: every child must learn of it and stop the normal way within a second, with
/// the drives disabled (or the clock stopped) within W + 1 ticks of the servo's last
/// command, and the log whole up to the end.
pub(super) fn kill_launcher(kind: Kind, bin_dir: &Path, runs_dir: &Path, id: &str) -> Outcome {
    let mut o = Outcome::new(kind, "not started".into());
    o.detected_by = "every child (PR_SET_PDEATHSIG), stopping in order".into();
    let domain = format!("faults-{id}-{}", std::process::id());
    let start_up = kind == Kind::KillLauncherStartUp;
    let struck = spawn(bin_dir, runs_dir, id, &domain, &[]).and_then(|mut launcher| {
        let pids = if start_up {
            // The recorder has started, the servo not yet (it waits for hal-sim).
            wait_for_children(&mut launcher, |n| {
                n.iter().any(|m| m == "cdhrm-record") && !n.iter().any(|m| m == "cdhrm-servo")
            })?
        } else {
            let pids = wait_for_children(&mut launcher, all_five)?;
            wait_for_tick(&domain, FAULT_TICK, &mut launcher)?;
            pids
        };
        launcher.kill()?;
        let killed = Instant::now();
        launcher.wait()?;
        let gone = gone_after(&pids, killed);
        Ok((pids, gone))
    });
    let (pids, gone) = match struck {
        Ok(r) => r,
        Err(e) => {
            o.detail = e.to_string();
            return o;
        }
    };
    let survey = survey_domain(&domain, true).map(|s| s.alive.len() + s.dead.len()).unwrap_or(usize::MAX);
    o.final_state = match gone {
        Some(t) => format!("all {} of its processes gone {:.0} ms after the kill", pids.len(), t.as_secs_f64() * 1e3),
        None => format!("children still running 10 s after the kill (of {})", pids.len()),
    };
    o.detected = gone.is_some();
    o.detection_ms = gone.map(|t| t.as_secs_f64() * 1e3);
    let in_time = gone.is_some_and(|t| t <= CHILDREN_GONE_WITHIN);
    if start_up {
        o.pass = in_time && survey == 0;
        o.detail = format!("domain nodes left: {survey}");
        return o;
    }
    let run_dir = runs_dir.join(id);
    let log = match cdhrm_runlog::run::read_run(&run_dir) {
        Ok(log) => log,
        Err(e) => {
            o.detail = format!("no readable log: {e}");
            return o;
        }
    };
    let a = Analysis::of(&log);
    o.frames_lost = a.missing_ticks(a.last_feedback);
    let last_command = a.commands.iter().next_back().copied().unwrap_or(0);
    // Ticks the plant ran with its drives enabled after the servo's last command.
    let enabled_after = a.feedback.range(last_command + 1..).filter(|(_, (_, enabled))| *enabled).count() as u64;
    o.max_excursion_m = a.excursion_from(last_command, a.last_feedback);
    o.pass = in_time
        && survey == 0
        && log.torn.is_none()
        && o.frames_lost == 0
        && last_command >= FAULT_TICK
        && enabled_after <= WATCHDOG_TICKS + 1;
    o.detail = format!(
        "servo's last command at tick {last_command}; drives enabled for {enabled_after} ticks after it; log torn: {}; domain nodes left: {survey}",
        log.torn.is_some()
    );
    o
}

/// A tmpfs mounted for one scenario, unmounted when dropped.
struct Tmpfs {
    path: PathBuf,
}

impl Tmpfs {
    fn mount(path: &Path, bytes: u64) -> Result<Self, ToolError> {
        std::fs::create_dir_all(path).map_err(context(path.display()))?;
        let c = |s: &str| std::ffi::CString::new(s).expect("no NUL");
        let (target, options) = (c(&path.display().to_string()), c(&format!("size={bytes}")));
        // SAFETY: valid NUL-terminated strings; mounting needs CAP_SYS_ADMIN (root).
        let rc =
            unsafe { libc::mount(c"tmpfs".as_ptr(), target.as_ptr(), c"tmpfs".as_ptr(), 0, options.as_ptr().cast()) };
        if rc != 0 {
            return Err(failed(format!(
                "cannot mount a {bytes}-byte tmpfs on {} (needs root): {}",
                path.display(),
                std::io::Error::last_os_error()
            )));
        }
        Ok(Self { path: path.to_path_buf() })
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        if let Ok(target) = std::ffi::CString::new(self.path.display().to_string()) {
            // SAFETY: a valid path this scenario mounted.
            unsafe { libc::umount2(target.as_ptr(), libc::MNT_DETACH) };
        }
    }
}

/// Copy the files of `from` into `to` (the run directory off the tmpfs, to keep).
fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name()))?;
        }
    }
    Ok(())
}

/// The disk fills during the task: the recorder must say so (path, OS error) and exit
/// with its code, the launcher hold the arm and stop it with `Exit::LogLost`, the report
/// be written from every intact frame, and no process panic.
pub(super) fn full_disk(bin_dir: &Path, runs_dir: &Path, id: &str) -> Outcome {
    let mut o = Outcome::new(Kind::FullDisk, "not started".into());
    o.detected_by = "recorder (write error) → launcher: hold, then stop".into();
    let fs_dir = runs_dir.join(format!("{id}.tmpfs"));
    let domain = format!("faults-{id}-{}", std::process::id());
    let ran = Tmpfs::mount(&fs_dir, FULL_DISK_BYTES).and_then(|fs| {
        let status = spawn(bin_dir, &fs.path, id, &domain, &[])?.wait()?;
        let kept = runs_dir.join(id);
        let _ = std::fs::remove_dir_all(&kept);
        copy_dir(&fs.path.join(id), &kept).map_err(context("copying the run off the tmpfs"))?;
        Ok((status, launch_log(&fs.path, id)))
    });
    let (status, stderr) = match ran {
        Ok(r) => r,
        Err(e) => {
            o.detail = e.to_string();
            return o;
        }
    };
    let run_dir = runs_dir.join(id);
    o.final_state = super::final_state(status.code());
    let named = stderr.contains("No space left on device") && stderr.contains(id);
    let events = supervision::read(&run_dir).unwrap_or_default();
    let lost_at = events.iter().find(|e| e.event == EventKind::LogLost).map(|e| e.tick);
    let held_at = events.iter().find(|e| e.event == EventKind::Held).map(|e| e.tick);
    let held = held_at.is_some();
    let summary = cdhrm_report::read_summary(&run_dir);
    let panicked = panics_in(&run_dir);
    let log = cdhrm_runlog::run::read_run(&run_dir);
    let last_logged = log.as_ref().map(|l| Analysis::of(l).last_feedback).unwrap_or(0);
    let dt = log.as_ref().ok().and_then(|l| l.header.config().ok()).map_or(1e-3, |c| c.clock.period_s());
    o.detected = named && lost_at.is_some();
    if let Some(at) = lost_at {
        o.detected_after(at.saturating_sub(last_logged), dt);
    }
    // Unrecorded, with nowhere to write: the ticks from the log's last to the hold.
    o.frames_lost = held_at.map_or(0, |h| h.saturating_sub(last_logged));
    let frames = summary.as_ref().map_or(0, |s| s.log_frames);
    o.pass = o.detected
        && status.code().and_then(Exit::from_code) == Some(Exit::LogLost)
        && held
        && frames > 0
        && panicked.is_empty();
    o.detail = format!(
        "report read {frames} frames (log up to tick {last_logged}, torn tail: {}); servo held at tick {}; panics: {}",
        log.as_ref().is_ok_and(|l| l.torn.is_some()),
        held_at.map_or("never".into(), |t| t.to_string()),
        if panicked.is_empty() { "none".into() } else { panicked.join(", ") }
    );
    o
}

/// The process logs in `run_dir` that report a panic.
fn panics_in(run_dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(run_dir) else { return Vec::new() };
    entries
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "log"))
        .filter(|e| std::fs::read_to_string(e.path()).is_ok_and(|t| t.contains("panicked")))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect()
}

/// The run directory removed mid-task (`rm -rf runs/<id>`): the recorder must notice,
/// restore its log from the open file and go on, so that nothing is lost and the run
/// ends with its report.
pub(super) fn lost_log_dir(bin_dir: &Path, runs_dir: &Path, id: &str) -> Outcome {
    let mut o = Outcome::new(Kind::LostLogDir, "not started".into());
    o.detected_by = "recorder (its log file gone) → restored from the open file".into();
    let domain = format!("faults-{id}-{}", std::process::id());
    let run_dir = runs_dir.join(id);
    let _ = std::fs::remove_dir_all(&run_dir);
    let ran = spawn(bin_dir, runs_dir, id, &domain, &[]).and_then(|mut launcher| {
        wait_for_children(&mut launcher, all_five)?;
        wait_for_tick(&domain, FAULT_TICK, &mut launcher)?;
        std::fs::remove_dir_all(&run_dir).map_err(context(format!("removing {}", run_dir.display())))?;
        Ok(launcher.wait()?)
    });
    let status = match ran {
        Ok(s) => s,
        Err(e) => {
            o.detail = e.to_string();
            return o;
        }
    };
    o.final_state = super::final_state(status.code());
    let events = supervision::read(&run_dir).unwrap_or_default();
    let restored_at = events.iter().find(|e| e.event == EventKind::LogRestored).map(|e| e.tick);
    let log = match cdhrm_runlog::run::read_run(&run_dir) {
        Ok(log) => log,
        Err(e) => {
            o.detail = format!("no readable log: {e}");
            return o;
        }
    };
    let a = Analysis::of(&log);
    o.frames_lost = a.missing_ticks(a.last_feedback);
    o.detected = restored_at.is_some();
    if let Some(at) = restored_at {
        o.detected_after(at.saturating_sub(FAULT_TICK), log.header.config().map_or(1e-3, |c| c.clock.period_s()));
    }
    let reported = run_dir.join("report.md").is_file();
    o.pass = o.detected
        && o.detection_ticks.is_some_and(|t| t <= LOG_CHECK_TICKS)
        && status.code().and_then(Exit::from_code) == Some(Exit::Done)
        && o.frames_lost == 0
        && log.torn.is_none()
        && reported;
    o.detail = format!(
        "log from tick {} to {}, torn: {}; report written: {reported}",
        a.feedback.keys().next().copied().unwrap_or(0),
        a.last_feedback,
        log.torn.is_some()
    );
    o
}

/// Two launchers with one `--domain` at the same instant: one runs, the other exits 6
/// and touches nothing of the first.
pub(super) fn racing_launchers(bin_dir: &Path, runs_dir: &Path, id: &str) -> Outcome {
    let mut o = Outcome::new(Kind::RacingLaunchers, "not started".into());
    o.detected_by = "launcher (domain lock)".into();
    let domain = format!("faults-{id}-{}", std::process::id());
    let (a, b) = (format!("{id}-a"), format!("{id}-b"));
    for r in [&a, &b] {
        let _ = std::fs::remove_dir_all(runs_dir.join(r));
    }
    let both = spawn(bin_dir, runs_dir, &a, &domain, &["--lockstep"])
        .and_then(|first| Ok((first, spawn(bin_dir, runs_dir, &b, &domain, &["--lockstep"])?)))
        .and_then(|(mut first, mut second)| {
            let codes = (first.wait()?, second.wait()?);
            Ok((codes.0.code().and_then(Exit::from_code), codes.1.code().and_then(Exit::from_code)))
        });
    let (winner, loser) = match both {
        Ok((Some(Exit::Done), Some(Exit::DomainBusy))) => (a, b),
        Ok((Some(Exit::DomainBusy), Some(Exit::Done))) => (b, a),
        Ok(other) => {
            o.detail = format!("expected one run and one refusal, got {other:?}");
            return o;
        }
        Err(e) => {
            o.detail = e.to_string();
            return o;
        }
    };
    let named = launch_log(runs_dir, &loser).contains(&format!("domain {domain} is in use"));
    let untouched = !runs_dir.join(&loser).exists();
    let missed = cdhrm_report::read_summary(&runs_dir.join(&winner)).map_or(u64::MAX, |s| s.missed_ticks);
    o.detected = named;
    o.detection_ticks = Some(0);
    o.detection_ms = Some(0.0);
    o.final_state = format!("{winner} completed, {loser} refused (exit 6)");
    o.pass = named && untouched && missed == 0;
    o.detail = format!("the refused one created nothing: {untouched}; the run's missed ticks: {missed}");
    o
}
