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

#[test]
fn launcher_prints_shell_completions() {
    for shell in ["bash", "zsh", "fish"] {
        let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch")).args(["completions", shell]).output().unwrap();
        assert!(out.status.success(), "{shell}: {}", String::from_utf8_lossy(&out.stderr));
        let script = String::from_utf8_lossy(&out.stdout);
        assert!(script.contains("cdhrm-launch") && script.contains("lockstep"), "{shell}: {script}");
    }
}

#[test]
fn a_refused_run_says_so_in_its_json_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch"))
        .args([
            "--json",
            "--config",
            "/nonexistent/cdhrm.toml",
            "--domain",
            &format!("cli-json-{}", std::process::id()),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON line on stdout");
    assert_eq!(line["exit_code"], 2);
    assert_eq!(line["run_dir"], serde_json::Value::Null, "nothing was started");
}
