//! The `cdhrm-servo` binary refuses a bad config before it commands anything.

use std::process::Command;

#[test]
fn bad_config_exits_2_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("cdhrm-servo-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(&file, "[servo]\nkp = -10.0\nkd = inf\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-servo"))
        .args(["--domain", &format!("servo-cli-{}", std::process::id()), "--config", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("servo.kp = -10") && err.contains("servo.kd = inf"), "{err}");
}
