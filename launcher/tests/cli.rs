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

#[test]
fn a_binary_not_built_is_named_before_anything_starts() {
    let empty = std::env::temp_dir().join(format!("cdhrm-no-bins-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let runs = empty.join("runs");
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch"))
        .args(["--bin-dir", empty.to_str().unwrap(), "--runs-dir", runs.to_str().unwrap(), "--view"])
        .args(["--domain", &format!("cli-bins-{}", std::process::id())])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{err}");
    for bin in ["cdhrm-planner", "cdhrm-hal-sim", "cdhrm-servo", "cdhrm-record", "cdhrm-view"] {
        assert!(err.contains(bin), "{bin} not named: {err}");
    }
    assert!(!err.contains("cdhrm-bridge"), "one host: no bridge needed: {err}");
    assert!(err.contains("cargo build --release --bin"), "{err}");
    assert!(!runs.exists(), "nothing was started, not even a run directory");
    let _ = std::fs::remove_dir_all(&empty);
}

#[test]
fn the_buss_own_faults_are_refused_without_the_bus() {
    let refused = |args: &[&str], needle: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-launch"))
            .args(args)
            .args(["--domain", &format!("cli-bus-{}", std::process::id())])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    refused(&["--hw-fault", "bus-error:14@2000"], "'bus-error:14@2000': a fault of the EtherCAT bus");
    refused(&["--inject", "unplug:ethercat@2000"], "no EtherCAT cable without --hal ethercat");
    refused(&["--hal", "ethercat:eth9", "--inject", "unplug:ethercat@2000"], "a real one is pulled by hand");
}
