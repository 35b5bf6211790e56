//! The launcher and report binaries refuse bad arguments clearly, before anything starts.
//! (Also what makes `cargo test` build these binaries for the system tests.)

use std::process::Command;

#[test]
fn launcher_refuses_a_malformed_injection() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch")).args(["--inject", "melt:servo@10"]).output().unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("melt"), "{err}");
}

#[test]
fn report_of_a_missing_run_names_it() {
    let missing = std::env::temp_dir().join(format!("cdhrm-no-such-run-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-report")).arg(&missing).output().unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&missing.display().to_string()), "{err}");
}

/// A campaign filter that matches nothing must not pass by running nothing.
#[test]
fn campaign_refuses_a_filter_that_matches_no_scenario() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-faults")).args(["--only", "no-such-scenario"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-scenario") && err.contains("SIGKILL servo"), "{err}");
}
