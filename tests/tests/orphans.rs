//! Children never outlive supervision: when the launcher dies by SIGKILL (an OOM kill, a
//! closed SSH session), every process of its run stops within a second, the way a
//! normal stop does. Real processes, real signals.

use cdhrm_system_tests::{bin_dir, scratch};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The launcher's children, from /proc.
fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The command name of `pid`.
fn comm(pid: u32) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap_or_default().trim().to_string()
}

/// Whether `pid` still runs (a zombie waiting for its reaper does not).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| stat.rsplit_once(") ").map(|(_, rest)| !rest.starts_with('Z')))
        .unwrap_or(false)
}

fn launcher(tag: &str) -> (Child, std::path::PathBuf) {
    let runs = scratch(tag);
    let child = Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", runs.to_str().unwrap(), "--run-id", tag])
        .args(["--domain", &format!("test-{tag}-{}", std::process::id()), "--lockstep"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("launcher starts");
    (child, runs)
}

/// SIGKILL the launcher once its children's names are `when` says; how long until none
/// of them runs.
fn kill_launcher_when(when: impl Fn(&[String]) -> bool, tag: &str) -> (Duration, std::path::PathBuf) {
    let (mut launcher, runs) = launcher(tag);
    let deadline = Instant::now() + Duration::from_secs(120);
    let pids = loop {
        let pids = children(launcher.id());
        if when(&pids.iter().map(|p| comm(*p)).collect::<Vec<_>>()) {
            break pids;
        }
        assert!(Instant::now() < deadline, "the launcher never got there");
        assert!(launcher.try_wait().unwrap().is_none(), "the launcher ended first");
        std::thread::sleep(Duration::from_millis(1));
    };
    launcher.kill().unwrap();
    let killed = Instant::now();
    launcher.wait().unwrap();
    while pids.iter().any(|p| running(*p)) && killed.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let gone = killed.elapsed();
    println!("{tag}: {} children, all gone {gone:?} after the launcher's SIGKILL", pids.len());
    let left: Vec<u32> = pids.iter().copied().filter(|p| running(*p)).collect();
    for p in &left {
        // SAFETY: cleaning up after a failed test; the pids are this test's grandchildren.
        unsafe { libc::kill(*p as i32, libc::SIGKILL) };
    }
    assert!(left.is_empty(), "{} of {} children still run 10 s after the launcher's death", left.len(), pids.len());
    (gone, runs)
}

#[test]
fn every_child_stops_within_a_second_of_the_launchers_death() {
    // All five started: the run is under way.
    let all = ["cdhrm-record", "cdhrm-hal-sim", "cdhrm-servo", "cdhrm-kinematic", "cdhrm-planner"];
    let (gone, runs) = kill_launcher_when(|names| all.iter().all(|n| names.iter().any(|m| m == n)), "orphans-running");
    assert!(gone <= Duration::from_secs(1), "children gone {gone:?} after the launcher's death");
    // The recorder stopped the way a normal stop does: its log is whole.
    let log = cdhrm_recorder::log::read_run(&runs.join("orphans-running")).expect("the log is readable");
    assert!(log.torn.is_none(), "torn log: {:?}", log.torn);
    assert!(!log.records.is_empty());
}

#[test]
fn a_launcher_dying_during_start_up_leaves_no_process_behind() {
    // The recorder has started, the servo not yet (it waits for hal-sim to be ready).
    let starting =
        |names: &[String]| names.iter().any(|n| n == "cdhrm-record") && !names.iter().any(|n| n == "cdhrm-servo");
    let (gone, _) = kill_launcher_when(starting, "orphans-start-up");
    assert!(gone <= Duration::from_secs(1), "children gone {gone:?} after the launcher's death");
}
