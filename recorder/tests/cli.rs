//! The recorder refuses what it cannot do clearly. (Also what makes `cargo test` build
//! the recorder for the system tests.)

use std::process::Command;

/// The recorder says which log it cannot create, and exits non-zero.
#[test]
fn recorder_names_the_log_it_cannot_create() {
    let out = std::env::temp_dir().join(format!("cdhrm-no-such-dir-{}", std::process::id())).join("log.bin");
    let status = Command::new(env!("CARGO_BIN_EXE_cdhrm-record"))
        .args(["--domain", &format!("cdhrm-cli-record-{}", std::process::id()), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_ne!(status.status.code(), Some(0));
    let err = String::from_utf8_lossy(&status.stderr);
    assert!(err.contains(&out.display().to_string()), "{err}");
}
