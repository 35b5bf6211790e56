//! The whole pipeline as real processes over real shared memory, through the launcher a
//! user runs. Each test has its own service domain, so they run in parallel.

use cdhrm_runlog::log::{self, Record};
use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};
use std::collections::BTreeSet;

/// The worst cable RMSE this run may have: about 3x the 4.18 µm it measures (lockstep,
/// deterministic; docs/running.md's "ZJU" is 4.21 µm), so that a tracking regression of
/// a few times fails here, well inside the paper's worst, 54.68 µm.
const WORST_RMSE_M: f64 = 12.5e-6;

fn write_config(dir: &std::path::Path, extra: &str) -> String {
    let path = dir.join("config.toml");
    std::fs::write(&path, format!("[planner]\nsettle_s = 0.1\n{extra}")).unwrap();
    path.display().to_string()
}

#[test]
fn lockstep_writing_tracks_within_three_times_its_measured_rmse_and_reports_everything() {
    let dir = scratch("lockstep");
    let config = write_config(&dir, "");
    let out = launch(&dir, "zj", &["--lockstep", "--config", &config, "--text", "ZJ"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "launch failed: {stderr}");
    let run = dir.join("zj");
    let s = summary(&run);

    let rmse: Vec<f64> = s["per_cable_rmse_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(rmse.len(), 15);
    for (r, e) in rmse.iter().enumerate() {
        assert!(*e < WORST_RMSE_M, "cable {r}: RMSE {e} m");
        assert!(*e > 0.0, "cable {r}: an RMSE of exactly 0 means nothing was compared");
    }
    assert_eq!(s["watchdog_trips"], 0);
    assert_eq!(s["missed_ticks"], 0);
    assert_eq!(s["hold_ticks_in_task"], 0);

    // The log is readable and its sample counts match the ticks: every DAQ tick once,
    // every tick answered by exactly one command and one status, one setpoint per task tick.
    let log = log::read(&run.join("log.bin")).unwrap();
    assert!(log.torn.is_none(), "{:?}", log.torn);
    let mut feedback = BTreeSet::new();
    let (mut commands, mut statuses, mut tasks, mut cables) = (BTreeSet::new(), BTreeSet::new(), 0u64, 0u64);
    for r in &log.records {
        match r {
            // The lockstep clock may say a tick again when nobody answered it in time.
            Record::Feedback { tick, .. } => {
                feedback.insert(*tick);
            }
            Record::Command { tick, .. } => assert!(commands.insert(*tick), "two commands for tick {tick}"),
            Record::Status { tick, .. } => assert!(statuses.insert(*tick), "two statuses for tick {tick}"),
            Record::Task { .. } => tasks += 1,
            Record::Cable { .. } => cables += 1,
            _ => {}
        }
    }
    let ticks_run = s["ticks_run"].as_u64().unwrap();
    assert_eq!(feedback.len() as u64, ticks_run);
    let (first, last) = (*feedback.first().unwrap(), *feedback.last().unwrap());
    assert_eq!(last - first + 1, ticks_run, "no tick skipped");
    assert_eq!(commands, statuses);
    // The clock stops after the last command it applied; only the final sample may be
    // unanswered.
    assert!(feedback.len() - commands.len() <= 1, "{} ticks, {} commands", feedback.len(), commands.len());
    assert_eq!(tasks, s["task_ticks"].as_u64().unwrap());
    assert_eq!(cables, tasks, "every task setpoint became a cable setpoint");

    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    for heading in ["## Table 3", "## Table 4", "## End-effector error", "## Plots"] {
        assert!(report.contains(heading), "report lacks {heading}");
    }
    for plot in ["path.svg", "joint_angles.svg", "cable_displacement.svg", "tracking_error.svg", "velocity.svg"] {
        let svg = std::fs::read_to_string(run.join(plot)).unwrap_or_else(|_| panic!("{plot} missing"));
        assert!(svg.starts_with("<svg") && svg.len() > 10_000, "{plot} looks empty");
        assert!(report.contains(plot), "report does not show {plot}");
    }
    let csv = std::fs::read_to_string(run.join("channels.csv")).unwrap();
    assert!(csv.lines().count() as u64 > ticks_run, "one CSV row per tick");
    assert!(csv.lines().next().unwrap().contains("cable15_error_m"));
}

#[test]
fn lockstep_is_deterministic() {
    let dir = scratch("determinism");
    let config = write_config(&dir, "");
    let mut results = Vec::new();
    for id in ["a", "b"] {
        let out = launch(&dir, id, &["--lockstep", "--config", &config, "--text", "-"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let s = summary(&dir.join(id));
        results.push((s["per_cable_rmse_m"].clone(), s["ee_error_truth_rms_m"].clone(), s["task_ticks"].clone()));
    }
    assert_eq!(results[0], results[1], "two lockstep runs of one task must agree exactly");
}

#[test]
fn short_real_time_run_has_no_watchdog_trip() {
    let dir = scratch("realtime");
    // The trip threshold is the default's 10x: this checks that a healthy run never
    // trips, on a shared 2-core CI machine that may deschedule anything for ms.
    let config = write_config(&dir, "[hardware]\nwatchdog_ticks = 50\n");
    let out = launch(&dir, "rt", &["--config", &config, "--text", "-"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&dir.join("rt"));
    assert_eq!(s["mode"], "real time");
    assert_eq!(s["watchdog_trips"], 0);
    // Real time on a loaded machine misses the odd tick (the plant then repeats the
    // last command): it must still track, within a bound generous for that.
    let worst = s["max_cable_rmse_m"].as_f64().unwrap();
    assert!(worst < 0.5e-3, "real-time RMSE {worst}");
}

#[test]
fn bad_config_is_refused_before_anything_starts() {
    let dir = scratch("badconfig");
    let config = dir.join("bad.toml");
    std::fs::write(&config, "[arm]\ntube_radius_m = -0.01\n[servo]\nkp = nan\n").unwrap();
    let out = launch(&dir, "bad", &["--lockstep", "--config", config.to_str().unwrap()]);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::BadConfig));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("arm.tube_radius_m = -0.01") && stderr.contains("servo.kp = NaN"), "{stderr}");
    assert!(!dir.join("bad").join("log.bin").exists(), "nothing may start");
}

#[test]
fn bad_trajectory_files_are_refused_before_anything_starts() {
    let dir = scratch("badtraj");
    let cases = [
        ("nan.csv", "x,y,z\n0.6,0.0,0.0\n0.6,NaN,0.0\n", "row 2: y = NaN is not finite"),
        ("malformed.csv", "x,y,z\n0.6,0.0,zero\n", "row 1"),
        ("far.toml", "[[waypoint]]\nx = 0.2\ny = 0.0\nz = 0.0\n", "unreachable"),
        ("fast.csv", "x,y,z,t\n0.6,0.0,0.0,0\n0.6,0.1,0.0,0.3\n", "above planner.max_"),
    ];
    for (name, text, expect) in cases {
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        let id = name.replace('.', "-");
        let out = launch(&dir, &id, &["--lockstep", "--waypoints", file.to_str().unwrap()]);
        assert_eq!(
            out.status.code().and_then(Exit::from_code),
            Some(Exit::Refused),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expect), "{name}: expected '{expect}' in: {stderr}");
        assert!(!dir.join(&id).join("log.bin").exists(), "{name}: nothing may start");
    }
}
