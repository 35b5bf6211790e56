//! The `cdhrm-hal-sim` binary refuses a bad config before it opens any port.

use std::process::Command;

#[test]
fn bad_config_exits_2_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("cdhrm-halsim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(&file, "[hardware]\nencoder_resolution_m = 0.0\nwatchdog_ticks = 0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-hal-sim"))
        .args(["--domain", &format!("halsim-cli-{}", std::process::id()), "--config", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("hardware.encoder_resolution_m = 0") && err.contains("hardware.watchdog_ticks = 0"), "{err}");
}

#[test]
fn malformed_fault_arguments_are_refused_naming_them() {
    for (arg, value, needle) in [
        ("--fault", "melt:3@10", "'melt' is not"),
        ("--fault", "cable-break:0@10", "cables count from 1"),
        ("--clock-stall", "10", "expected TICK+MS"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-hal-sim")).args([arg, value]).output().unwrap();
        assert_ne!(out.status.code(), Some(0));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{arg} {value}: {err}");
    }
}

#[test]
fn a_clock_stall_needs_real_time() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-hal-sim"))
        .args(["--domain", &format!("halsim-stall-{}", std::process::id()), "--lockstep", "--clock-stall", "10+5"])
        .output()
        .unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("needs real-time mode"), "{err}");
}
