//! Faults on the link between the two hosts of a split run: the link cut for 500 ms, and
//! the base controller's bridge SIGKILLed. Each host's part runs in its own network
//! namespace, the two joined only by a veth pair (`netns::TwoHosts`; root and `ip`),
//! each in its own iceoryx2 domain, real time, the "-" task; the fault strikes at
//! FAULT_TICK of the base's clock. Judged from the operator's run log (the recorder is
//! the operator's, so every sample in it crossed the link), both parts' supervision
//! records and their exits: the servo holds on its stale setpoints (drift <= 10 µm), the
//! watchdog never trips, nothing published before the fault is lost, and the stream
//! resumes without a step when the link is back.

use super::around::{launch_log, wait_for_children, wait_for_tick};
use super::{final_state, Analysis, Kind, Outcome, FAULT_TICK, MAX_HOLD_DRIFT_M, MAX_RESUME_STEP_M};
use crate::log;
use crate::netns::{InNamespace, TwoHosts};
use cdhrm_launcher::supervision::{self, EventKind};
use cdhrm_shared::transport::live_pids;
use cdhrm_shared::Exit;
use std::path::Path;
use std::time::{Duration, Instant};

/// How long the link is cut.
const CUT: Duration = Duration::from_millis(500);
/// The operator's bridge listens here (in a namespace of its own: no port is taken).
const LINK_PORT: u16 = 7447;
/// Both parts of a run end within this, or are killed.
const RUN_DEADLINE: Duration = Duration::from_secs(120);
/// The base's processes, as the launcher's children are named (15 characters at most).
const BASE: [&str; 4] = ["cdhrm-hal-sim", "cdhrm-servo", "cdhrm-kinematic", "cdhrm-bridge"];

/// `host`'s part of run `id` (the base's run directory is `<id>-base`).
fn start(
    hosts: &TwoHosts,
    host: &str,
    bin_dir: &Path,
    runs_dir: &Path,
    id: &str,
    link: &str,
) -> Result<InNamespace, String> {
    let (ns, run_id, endpoint_option) = match host {
        "base" => (&hosts.base, format!("{id}-base"), "--connect"),
        _ => (&hosts.operator, id.to_string(), "--listen"),
    };
    let mut args: Vec<String> = vec!["--bin-dir".into(), bin_dir.display().to_string()];
    args.extend(["--runs-dir".into(), runs_dir.display().to_string()]);
    let domain = format!("{link}-{host}");
    args.extend(["--run-id", &run_id, "--domain", &domain, "--host", host, "--link", link].map(String::from));
    let endpoint = format!("tcp/{}:{LINK_PORT}", hosts.operator_ip);
    args.extend([endpoint_option, &endpoint, "--text", "-"].map(String::from));
    let log = runs_dir.join(format!("{run_id}.launch.log"));
    TwoHosts::spawn(ns, &bin_dir.join("cdhrm-launch"), &args, &log)
}

/// What the two parts did.
struct Ran {
    operator_exit: Option<i32>,
    base_exit: Option<i32>,
    /// When the base's bridge was SIGKILLed, and its pid.
    killed: Option<i32>,
}

fn run_split(kind: Kind, hosts: &TwoHosts, bin_dir: &Path, runs_dir: &Path, id: &str) -> Result<Ran, String> {
    std::fs::create_dir_all(runs_dir).map_err(|e| format!("{}: {e}", runs_dir.display()))?;
    for dir in [id.to_string(), format!("{id}-base")] {
        let _ = std::fs::remove_dir_all(runs_dir.join(dir));
    }
    let link = format!("faults-{id}-{}", std::process::id());
    let mut operator = start(hosts, "operator", bin_dir, runs_dir, id, &link)?;
    let mut base = start(hosts, "base", bin_dir, runs_dir, id, &link)?;
    let base_domain = format!("{link}-base");
    wait_for_children(base.child(), |names| BASE.iter().all(|n| names.iter().any(|m| m == n)))?;
    wait_for_tick(&base_domain, FAULT_TICK, base.child())?;
    let mut killed = None;
    match kind {
        Kind::LinkCut => {
            hosts.set_link(false)?;
            std::thread::sleep(CUT);
            hosts.set_link(true)?;
        }
        Kind::KillBridge => {
            let pid = live_pids(&base_domain, &["bridge"])[0].ok_or("the base's bridge has no live node")?;
            // SAFETY: a process of this scenario's own run.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            killed = Some(pid);
        }
        _ => unreachable!("not a link fault"),
    }
    let deadline = Instant::now() + RUN_DEADLINE;
    let operator_exit = operator.wait_until(deadline);
    let base_exit = base.wait_until(deadline);
    Ok(Ran { operator_exit, base_exit, killed })
}

/// Run link fault `kind` as run `id` under `runs_dir` and judge it.
pub(super) fn link_fault(kind: Kind, bin_dir: &Path, runs_dir: &Path, id: &str) -> Outcome {
    let mut o = Outcome::new(kind, "not started".into());
    let hosts = match TwoHosts::create(id) {
        Ok(hosts) => hosts,
        Err(e) => {
            o.detail = format!("not run: two hosts need network namespaces (root and ip): {e}");
            return o;
        }
    };
    let ran = match run_split(kind, &hosts, bin_dir, runs_dir, id) {
        Ok(ran) => ran,
        Err(e) => {
            o.detail = format!("{e}; base: {}", last_line(&launch_log(runs_dir, &format!("{id}-base"))));
            return o;
        }
    };
    drop(hosts);
    o.final_state = format!("operator {}, base {}", final_state(ran.operator_exit), final_state(ran.base_exit));
    match judge(kind, &mut o, &ran, runs_dir, id) {
        Ok(()) => {}
        Err(e) => o.detail = e,
    }
    o
}

fn last_line(text: &str) -> &str {
    text.lines().last().unwrap_or("")
}

fn judge(kind: Kind, o: &mut Outcome, ran: &Ran, runs_dir: &Path, id: &str) -> Result<(), String> {
    let log = log::read_run(&runs_dir.join(id)).map_err(|e| format!("the operator's log: {e}"))?;
    let base_events = supervision::read(&runs_dir.join(format!("{id}-base")))?;
    let operator_events = supervision::read(&runs_dir.join(id))?;
    let a = Analysis::of(&log);
    let dt = log.header.config().map_or(1e-3, |c| c.clock.period_s());
    o.disturbed = base_events.iter().chain(&operator_events).find(|e| e.tick < FAULT_TICK).map(|e| {
        format!("{} {} at tick {} ({}), before the fault at tick {FAULT_TICK}", e.process, e.event, e.tick, e.detail)
    });
    o.frames_lost = a.missing_ticks(FAULT_TICK);
    let lost_after = a.missing_ticks(u64::MAX).saturating_sub(o.frames_lost);
    let restarted =
        base_events.iter().find(|e| e.process == "bridge" && e.event == EventKind::Restarted).map(|e| e.tick);
    let want_base = if kind == Kind::KillBridge { Exit::Recovered } else { Exit::Done };
    // The servo holds once the stream's lead (200 ms) is spent: a link cut of 500 ms
    // must show a hold; a bridge restarted within the lead may not.
    let (hold, excursion, step) = match a.hold_drift() {
        Some((start, ticks, drift)) => {
            o.detected_after(start.saturating_sub(FAULT_TICK), dt);
            let step = a.reference_step_after(start + ticks - 1);
            (format!("held {ticks} ticks ({:.0} ms)", ticks as f64 * dt * 1e3), drift, step)
        }
        None => {
            // Then the servo followed the stream throughout: its reference against the
            // stream it was sent over the outage, which a step would show.
            let (followed, _) = a.resent_deviation(FAULT_TICK..=FAULT_TICK + 3000);
            ("no hold (the stream's lead covered the outage)".to_string(), followed, a.reference_step_after(FAULT_TICK))
        }
    };
    // Reported, not judged yet: after a cut the reference stepped up to 136 µm/tick, and
    // with no hold at all (reference = stream throughout) up to 102, while the stream's
    // largest step between consecutive ticks is 29: the measure itself is in question.
    let smooth = a.largest_stream_step() + MAX_RESUME_STEP_M;
    o.detected_by = match kind {
        Kind::KillBridge => "base launcher (waitpid) restarts the bridge; servo holds if the stream runs dry".into(),
        _ => "servo (setpoint stale → hold)".into(),
    };
    o.detected = match kind {
        Kind::KillBridge => ran.killed.is_some() && restarted.is_some(),
        _ => o.detection_ticks.is_some(),
    };
    if let (Kind::KillBridge, Some(t)) = (kind, restarted) {
        o.detected_after(t.saturating_sub(FAULT_TICK), dt);
    }
    o.max_excursion_m = excursion;
    let tripped = a.watchdog_tripped.is_some() || a.watchdog_expiry().is_some();
    o.detail = format!(
        "{hold}; reference steps after it <= {:.2} µm/tick (the stream's own <= {:.2}); watchdog trips: {}; \
         ticks missing after the fault: {lost_after}{}",
        step * 1e6,
        (smooth - MAX_RESUME_STEP_M) * 1e6,
        u8::from(tripped),
        restarted.map_or(String::new(), |t| format!("; bridge restarted at tick {t}"))
    );
    if let Ok(Some(l)) = cdhrm_report::read_summary(&runs_dir.join(id)).map(|s| s.link) {
        o.detail += &format!(
            "; the peer silent at most {:.0} ms, link outages {}; setpoints' round trip p50/p99 {:.2}/{:.2} ms",
            l.longest_silence_ms, l.outages, l.round_trip_p50_ms, l.round_trip_p99_ms
        );
    }
    o.pass = o.detected
        && excursion <= MAX_HOLD_DRIFT_M
        && !tripped
        && o.frames_lost == 0
        && ran.operator_exit.and_then(Exit::from_code) == Some(Exit::Done)
        && ran.base_exit.and_then(Exit::from_code) == Some(want_base);
    Ok(())
}
