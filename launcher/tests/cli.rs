//! The launcher refuses bad arguments clearly, before anything starts. (Also what makes
//! `cargo test` build this binary for the system tests.)

use std::process::Command;

#[test]
fn launcher_refuses_a_malformed_injection() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch")).args(["--inject", "melt:servo@10"]).output().unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("melt"), "{err}");
}
