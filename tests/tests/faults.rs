//! Process faults with real signals on the real processes, through the launcher's
//! `--inject` (real time: these faults are about timing). Bounds are generous where the
//! loaded 2-core machine's scheduling enters; each test reads what happened from the run
//! log, not from timing.

use cdhrm_system_tests::{launch, scratch};
use cdhrm_tools::log::{self, Record};
use std::collections::BTreeMap;

/// The default DAQ watchdog, ticks.
const WATCHDOG_TICKS: u64 = 5;

struct Run {
    log: log::Log,
    events: Vec<serde_json::Value>,
    code: Option<i32>,
    stderr: String,
}

fn run_with(tag: &str, inject: &str) -> Run {
    let dir = scratch(tag);
    let out = launch(&dir, tag, &["--text", "-", "--inject", inject]);
    let run = dir.join(tag);
    let events = serde_json::from_str(&std::fs::read_to_string(run.join("supervision.json")).unwrap()).unwrap();
    Run {
        log: log::read_run(&run).unwrap(),
        events,
        code: out.status.code(),
        stderr: String::from_utf8_lossy(&out.stderr).into(),
    }
}

fn has_event(run: &Run, process: &str, event: &str) -> bool {
    run.events.iter().any(|e| e["process"] == process && e["event"] == event)
}

/// No frame published before the fault is lost: the log is intact and every DAQ tick
/// from the first to the last is in it.
fn assert_nothing_lost(run: &Run) {
    assert!(run.log.torn.is_none(), "{:?}", run.log.torn);
    let ticks: std::collections::BTreeSet<u64> =
        run.log.records.iter().filter_map(|r| if let Record::Feedback { tick, .. } = r { Some(*tick) } else { None }).collect();
    let (first, last) = (*ticks.first().unwrap(), *ticks.last().unwrap());
    assert_eq!(ticks.len() as u64, last - first + 1, "feedback ticks missing from the log");
}

#[test]
fn servo_death_disables_the_drives_within_the_watchdog_and_a_new_servo_takes_over() {
    let run = run_with("kill-servo", "kill:servo@2000");
    assert_eq!(run.code, Some(7), "recovered run: {}", run.stderr);
    assert!(has_event(&run, "servo", "died") && has_event(&run, "servo", "restarted"), "{:?}", run.events);
    let mut commands = std::collections::BTreeSet::new();
    let mut expired_at = None;
    let mut rearmed_at = None;
    let mut enabled_at_expiry = None;
    for r in &run.log.records {
        match r {
            Record::Command { tick, .. } => {
                commands.insert(*tick);
            }
            Record::Feedback { tick, watchdog_expired, drive_enabled, .. } => {
                if *watchdog_expired && expired_at.is_none() {
                    expired_at = Some(*tick);
                    enabled_at_expiry = Some(drive_enabled.iter().any(|e| *e != 0));
                }
                if !*watchdog_expired && expired_at.is_some_and(|e| *tick > e) && rearmed_at.is_none() {
                    rearmed_at = Some(*tick);
                }
            }
            _ => {}
        }
    }
    let expired = expired_at.expect("the watchdog expired");
    let last_command = *commands.range(..expired).next_back().unwrap();
    let latency = expired - last_command;
    println!("servo death: last command tick {last_command}, drives disabled at tick {expired} ({latency} ticks)");
    assert!(latency <= WATCHDOG_TICKS + 1, "drives disabled {latency} ticks after the last command");
    assert_eq!(enabled_at_expiry, Some(false), "every drive reads back disabled");
    assert!(rearmed_at.is_some(), "the new servo re-armed the watchdog");
    assert_nothing_lost(&run);
}

/// Largest cable motion, m, while the servo held (Holding mode) after a setpoint source died.
fn hold_drift(run: &Run) -> (usize, f64) {
    let mut held: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in &run.log.records {
        if let Record::Status { tick, mode, measured, .. } = r {
            if *mode == cdhrm_shared::ServoMode::Holding as u8 {
                held.insert(*tick, measured.clone());
            }
        }
    }
    // The first contiguous hold after the stream began.
    let ticks: Vec<u64> = held.keys().copied().collect();
    let start = ticks.iter().position(|t| *t > 1000).expect("the servo held");
    let mut end = start;
    while end + 1 < ticks.len() && ticks[end + 1] == ticks[end] + 1 {
        end += 1;
    }
    let origin = &held[&ticks[start]];
    let drift = ticks[start..=end]
        .iter()
        .flat_map(|t| held[t].iter().zip(origin).map(|(a, b)| (a - b).abs()))
        .fold(0.0, f64::max);
    (end - start + 1, drift)
}

#[test]
fn planner_and_kinematics_deaths_are_restarted_and_the_task_finishes() {
    for target in ["planner", "kinematics"] {
        let run = run_with(&format!("kill-{target}"), &format!("kill:{target}@2000"));
        assert_eq!(run.code, Some(7), "{target}: {}", run.stderr);
        assert!(has_event(&run, target, "died") && has_event(&run, target, "restarted"), "{:?}", run.events);
        assert_nothing_lost(&run);
    }
}

#[test]
fn a_stalled_setpoint_source_makes_the_servo_hold_without_drift() {
    // Stalled longer than the 100-tick look-ahead: the servo runs out of setpoints.
    for target in ["planner", "kinematics"] {
        let run = run_with(&format!("stop-{target}"), &format!("stop:{target}@2000+400"));
        assert_eq!(run.code, Some(0), "{target}: {}", run.stderr);
        let (ticks, drift) = hold_drift(&run);
        println!("{target} stalled: held {ticks} ticks, cable drift {:.2} µm", drift * 1e6);
        assert!(ticks >= 100, "{target}: held only {ticks} ticks");
        assert!(drift <= 10e-6, "{target}: cable drift while holding: {drift} m");
        assert_nothing_lost(&run);
    }
}

#[test]
fn a_stalled_servo_trips_the_watchdog_and_is_replaced() {
    let run = run_with("stop-servo", "stop:servo@2000+100");
    assert_eq!(run.code, Some(7), "{}", run.stderr);
    assert!(has_event(&run, "servo", "stopped") && has_event(&run, "servo", "restarted"), "{:?}", run.events);
    assert!(run.log.records.iter().any(|r| matches!(r, Record::Feedback { watchdog_expired: true, .. })));
    assert_nothing_lost(&run);
}
