//! The report refuses bad arguments clearly, before anything starts. (Also what makes
//! `cargo test` build this binary for the system tests.)

use std::process::Command;

#[test]
fn report_of_a_missing_run_names_it() {
    let missing = std::env::temp_dir().join(format!("cdhrm-no-such-run-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-report")).arg(&missing).output().unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&missing.display().to_string()), "{err}");
}
