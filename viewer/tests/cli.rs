//! The viewer refuses a bad configuration by name, before it serves anything. (Also what
//! makes `cargo test --workspace` build this binary, which the system tests start: cargo
//! builds a package's binaries for its integration tests only.)

use std::process::Command;

#[test]
fn viewer_refuses_a_missing_config_by_name() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-view"))
        .args(["--config", "/nonexistent/cdhrm.toml", "--port", "0"])
        .args(["--domain", &format!("view-cli-{}", std::process::id())])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "exit 2, bad config");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/cdhrm.toml"), "{err}");
}
