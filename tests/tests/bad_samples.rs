//! Malformed samples published into a live run reach no motor: every consumer drops
//! them (counted in its Health), and the run goes on as if they had not been sent.

use cdhrm_runlog::log::Record;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, Inbox, Outbox};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Health, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint, MAX_CABLES,
};
use cdhrm_system_tests::{bin_dir, scratch, summary};
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn malformed_samples_are_dropped_and_the_run_goes_on() {
    let dir = scratch("badsamples");
    let domain = format!("test-badsamples-{}", std::process::id());
    let config = dir.join("config.toml");
    std::fs::write(&config, "[planner]\nsettle_s = 0.5\n").unwrap();
    let mut launcher = Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", "run"])
        // Lockstep: in real time a VM stall of 5 ms trips the DAQ watchdog now and then
        // (2 of 4 runs on the development VM one day, with or without the bad samples),
        // and the run ends "done after a restart": not what this test is about.
        .args(["--domain", &domain, "--lockstep", "--config", config.to_str().unwrap(), "--text", "-"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Join the domain only once the launcher has claimed it (it refuses a busy one).
    let mut stderr = BufReader::new(launcher.stderr.take().unwrap());
    let mut seen = String::new();
    let mut line = String::new();
    while stderr.read_line(&mut line).unwrap() > 0 {
        seen.push_str(&line);
        if line.contains("recorder ready") {
            break;
        }
        line.clear();
    }
    assert!(seen.contains("recorder ready"), "{seen}");
    let n = node(&domain, "intruder").unwrap();
    let health = Inbox::<Health>::new(&n, &domain, Topic::Health).unwrap();
    // Wait (blocking, on Health) until the planner streams, then send the bad samples.
    loop {
        if let Some(h) = health.try_recv().unwrap() {
            if h.kind == ProcessKind::Planner as u8 && h.state == ProcessState::Ready as u8 {
                break;
            }
            continue;
        }
        health.wait(Duration::from_secs(30)).unwrap();
    }
    let cable_out = Outbox::<CableSetpoint>::new(&n, &domain, Topic::CableSetpoint).unwrap();
    let mut sp = CableSetpoint::zeroed();
    sp.cable_count = 999;
    cable_out.send(&sp).unwrap();
    sp.cable_count = 15;
    sp.tick = u64::MAX / 2;
    sp.displacement[3] = f64::NAN;
    cable_out.send(&sp).unwrap();
    let feedback_out = Outbox::<SensorFeedback>::new(&n, &domain, Topic::SensorFeedback).unwrap();
    let mut fb = SensorFeedback {
        tick: u64::MAX / 2,
        cable_count: 999,
        drive_enabled: [1; MAX_CABLES],
        ..SensorFeedback::zeroed()
    };
    feedback_out.send(&fb).unwrap();
    fb.cable_count = 15;
    fb.displacement[0] = f64::INFINITY;
    feedback_out.send(&fb).unwrap();
    let command_out = Outbox::<ActuatorCommand>::new(&n, &domain, Topic::ActuatorCommand).unwrap();
    let cmd = ActuatorCommand {
        cable_count: 999,
        speed_m_s: [f64::NAN; MAX_CABLES],
        enable: [1; MAX_CABLES],
        ..ActuatorCommand::zeroed()
    };
    command_out.send(&cmd).unwrap();
    let task_out = Outbox::<TaskSetpoint>::new(&n, &domain, Topic::TaskSetpoint).unwrap();
    task_out
        .send(&TaskSetpoint { tick: u64::MAX / 2, position: [f64::NAN, 0.0, 0.0], ..TaskSetpoint::zeroed() })
        .unwrap();
    // Keep the intruder's ports until the run is over: a sample whose publisher is gone
    // before a subscriber connected would never arrive, and then nothing is tested.

    let mut rest = String::new();
    stderr.read_to_string(&mut rest).unwrap();
    let status = launcher.wait().unwrap();
    drop((cable_out, feedback_out, command_out, task_out, health, n));
    assert_eq!(status.code(), Some(0), "{seen}{rest}");
    let run = dir.join("run");
    let s = summary(&run);
    // The whole task ran: a spoofed far-future tick did not end it early.
    assert!(s["ticks_run"].as_u64().unwrap() >= s["task_ticks"].as_u64().unwrap(), "{s}");
    assert!(s["task_ticks"].as_u64().unwrap() >= 4000);
    // Had the far-future setpoint been taken, every real one after it would be "out of
    // order" and the servo would hold for the rest of the run.
    let holds = s["hold_ticks_in_task"].as_u64().unwrap();
    assert_eq!(holds, 0, "the bad setpoints interrupted tracking: {holds} hold ticks");
    assert!(s["malformed_records"].as_u64().unwrap() >= 5, "the recorder saw the bad samples");
    // The bad samples do not disturb tracking: 3.26 µm measured (lockstep), bound at 3x.
    assert!(s["max_cable_rmse_m"].as_f64().unwrap() < 10e-6, "{}", s["max_cable_rmse_m"]);
    // Every command of the arm's shape (what the DAQ would apply) was finite; the
    // consumers counted the rejects.
    let log = cdhrm_runlog::run::read_run(&run).unwrap();
    let mut rejected = std::collections::HashMap::new();
    for r in &log.records {
        match r {
            Record::Command { speed_m_s, .. } if speed_m_s.len() == 15 => {
                assert!(speed_m_s.iter().all(|v| v.is_finite()))
            }
            Record::Health { kind, rejected: n, .. } => {
                let e = rejected.entry(*kind).or_insert(0);
                *e = (*e).max(*n);
            }
            _ => {}
        }
    }
    assert!(rejected.get(&(ProcessKind::Servo as u8)).copied().unwrap_or(0) >= 3, "servo rejects: {rejected:?}");
    assert!(rejected.get(&(ProcessKind::HalSim as u8)).copied().unwrap_or(0) >= 1, "hal-sim rejects: {rejected:?}");
    assert!(
        rejected.get(&(ProcessKind::Kinematics as u8)).copied().unwrap_or(0) >= 1,
        "kinematics rejects: {rejected:?}"
    );
}
