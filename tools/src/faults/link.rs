//! Faults on the link between the two hosts of a split run: the link cut for 500 ms, the
//! link lossy and slow for 1 s (20 % of the packets dropped each way, the rest held 50 ms
//! each way: a round trip of 100 ms and more, TCP's retransmissions on top), and the base
//! controller's bridge SIGKILLed. Each host's part runs in its own network
//! namespace, the two joined only by a veth pair (`netns::TwoHosts`; root and `ip`),
//! each in its own iceoryx2 domain, real time, the "-" task; the fault strikes at
//! FAULT_TICK of the base's clock. Judged from the operator's run log (the recorder is
//! the operator's, so every sample in it crossed the link), both parts' supervision
//! records and their exits: the servo holds on its stale setpoints (drift <= 10 µm), the
//! watchdog never trips, nothing published before the fault is lost, and the stream
//! resumes without a step when the link is back.

use super::around::{launch_log, wait_for_children, wait_for_tick};
use super::{final_state, Analysis, Kind, Outcome, FAULT_TICK, MAX_HOLD_DRIFT_M, MAX_RESUME_STEP_M};
use crate::error::{context, failed, ToolError};
use crate::netns::{Impaired, Impairment, TwoHosts};
use cdhrm_launcher::supervision::{self, EventKind};
use cdhrm_shared::transport::live_pids;
use cdhrm_shared::Exit;
use std::path::Path;
use std::time::{Duration, Instant};

/// How long the link is cut.
const CUT: Duration = Duration::from_millis(500);
/// The lossy link, and for how long.
const LOSSY: Impairment = Impairment { loss: 0.2, delay: Duration::from_millis(50), seed: 14 };
const LOSSY_FOR: Duration = Duration::from_secs(1);
/// Both parts of a run end within this, or are killed.
const RUN_DEADLINE: Duration = Duration::from_secs(120);
/// The base's processes, as the launcher's children are named (15 characters at most).
const BASE: [&str; 4] = ["cdhrm-hal-sim", "cdhrm-servo", "cdhrm-kinematic", "cdhrm-bridge"];

/// What the two parts did.
struct Ran {
    operator_exit: Option<i32>,
    base_exit: Option<i32>,
    /// When the base's bridge was SIGKILLed, and its pid.
    killed: Option<i32>,
    /// What the lossy link did to the packets.
    impaired: Option<Impaired>,
}

fn run_split(kind: Kind, hosts: &TwoHosts, bin_dir: &Path, runs_dir: &Path, id: &str) -> Result<Ran, ToolError> {
    std::fs::create_dir_all(runs_dir).map_err(context(runs_dir.display()))?;
    for dir in [id.to_string(), format!("{id}-base")] {
        let _ = std::fs::remove_dir_all(runs_dir.join(dir));
    }
    let link = format!("faults-{id}-{}", std::process::id());
    let task = ["--text".to_string(), "-".to_string()];
    let mut operator = hosts.launch_part("operator", bin_dir, runs_dir, id, &link, &task)?;
    let mut base = hosts.launch_part("base", bin_dir, runs_dir, id, &link, &task)?;
    let base_domain = format!("{link}-base");
    wait_for_children(base.child(), |names| BASE.iter().all(|n| names.iter().any(|m| m == n)))?;
    wait_for_tick(&base_domain, FAULT_TICK, base.child())?;
    let (mut killed, mut impaired) = (None, None);
    match kind {
        Kind::LinkCut => {
            hosts.set_link(false)?;
            std::thread::sleep(CUT);
            hosts.set_link(true)?;
        }
        Kind::LossyLink => {
            let link = hosts.impair(LOSSY)?;
            std::thread::sleep(LOSSY_FOR);
            impaired = Some(link.restore()?);
        }
        Kind::KillBridge => {
            let pid =
                live_pids(&base_domain, &["bridge"])[0].ok_or_else(|| failed("the base's bridge has no live node"))?;
            // SAFETY: a process of this scenario's own run.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            killed = Some(pid);
        }
        _ => unreachable!("not a link fault"),
    }
    let deadline = Instant::now() + RUN_DEADLINE;
    let operator_exit = operator.wait_until(deadline);
    let base_exit = base.wait_until(deadline);
    Ok(Ran { operator_exit, base_exit, killed, impaired })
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
        Err(e) => o.detail = e.to_string(),
    }
    o
}

fn last_line(text: &str) -> &str {
    text.lines().last().unwrap_or("")
}

fn judge(kind: Kind, o: &mut Outcome, ran: &Ran, runs_dir: &Path, id: &str) -> Result<(), ToolError> {
    let log = cdhrm_runlog::run::read_run(&runs_dir.join(id)).map_err(context("the operator's log"))?;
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
    let (hold, excursion) = match a.hold_drift() {
        Some((start, ticks, drift)) => {
            o.detected_after(start.saturating_sub(FAULT_TICK), dt);
            (format!("held {ticks} ticks ({:.0} ms)", ticks as f64 * dt * 1e3), drift)
        }
        None => {
            // Then the servo followed the stream throughout: its reference against the
            // stream it was sent over the outage, which a step would show.
            let (followed, _) = a.resent_deviation(FAULT_TICK..=FAULT_TICK + 3000);
            ("no hold (the stream's lead covered the outage)".to_string(), followed)
        }
    };
    // Bumpless, through the fault, every hold and every resume after it: the reference
    // moves no faster a tick than the stream's fastest and the resume speed together.
    // (It stepped 136-188 µm in a tick after a cut, and 102 µm after the bridge's
    // restart with no hold, while the stream's largest step is 29: the servo held a late
    // setpoint, then jumped to the stream that had caught up; it now crosses a hole in
    // the stream on the line between its sides, and joins a late stream by the blend.)
    let step = a.reference_step_over(FAULT_TICK..FAULT_TICK + 3000);
    let smooth = a.largest_stream_step() + MAX_RESUME_STEP_M;
    o.detected_by = match kind {
        Kind::KillBridge => "base launcher (waitpid) restarts the bridge; servo holds if the stream runs dry".into(),
        Kind::LossyLink => "servo holds if the stream runs dry (the lead is 200 ms)".into(),
        _ => "servo (setpoint stale → hold)".into(),
    };
    // The lossy link is detected when it did what it says to the packets (a hold is the
    // servo's answer only if the lead ran out).
    o.detected = match (kind, ran.impaired) {
        (Kind::KillBridge, _) => ran.killed.is_some() && restarted.is_some(),
        (Kind::LossyLink, Some(i)) => i.dropped > 0 && i.delayed > 0,
        _ => o.detection_ticks.is_some(),
    };
    if let (Kind::KillBridge, Some(t)) = (kind, restarted) {
        o.detected_after(t.saturating_sub(FAULT_TICK), dt);
    }
    o.max_excursion_m = excursion;
    let tripped = a.watchdog_tripped.is_some() || a.watchdog_expiry().is_some();
    o.detail = format!(
        "{hold}; the reference's steps from the fault on <= {:.2} µm/tick (the stream's own <= {:.2}); watchdog trips: {}; \
         ticks missing after the fault: {lost_after}{}",
        step * 1e6,
        (smooth - MAX_RESUME_STEP_M) * 1e6,
        u8::from(tripped),
        restarted.map_or(String::new(), |t| format!("; bridge restarted at tick {t}"))
    );
    if let Some(i) = ran.impaired {
        o.detail += &format!("; packets dropped {}, delayed {}", i.dropped, i.delayed);
    }
    if let Ok(Some(l)) = cdhrm_report::read_summary(&runs_dir.join(id)).map(|s| s.link) {
        o.detail += &format!(
            "; the peer silent at most {:.0} ms, link outages {}; setpoints' round trip p50/p99 {:.2}/{:.2} ms",
            l.longest_silence_ms, l.outages, l.round_trip_p50_ms, l.round_trip_p99_ms
        );
    }
    o.pass = o.detected
        && excursion <= MAX_HOLD_DRIFT_M
        && step <= smooth
        && !tripped
        && o.frames_lost == 0
        && ran.operator_exit.and_then(Exit::from_code) == Some(Exit::Done)
        && ran.base_exit.and_then(Exit::from_code) == Some(want_base);
    Ok(())
}
