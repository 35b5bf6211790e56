//! The fault campaign refuses bad arguments clearly, before anything starts. (Also what makes
//! `cargo test` build this binary for the system tests.)

use std::process::Command;

/// A campaign filter that matches nothing must not pass by running nothing.
#[test]
fn campaign_refuses_a_filter_that_matches_no_scenario() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-faults")).args(["--only", "no-such-scenario"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-scenario") && err.contains("SIGKILL servo"), "{err}");
}
