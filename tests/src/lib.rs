//! Helpers of the system tests: where the binaries are, fresh run directories, and a
//! launcher call. The tests themselves are in `tests/tests/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The directory holding this build's binaries (target/<profile>/). `cargo test
/// --workspace` builds them because every package with a binary has an integration test
/// of its own (cargo builds a package's binaries for those only); `cargo test -p
/// cdhrm-system-tests` alone does not.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/<test>").to_path_buf();
    for name in [
        "cdhrm-launch",
        "cdhrm-hal-sim",
        "cdhrm-servo",
        "cdhrm-kinematics",
        "cdhrm-planner",
        "cdhrm-record",
        "cdhrm-view",
        "cdhrm-bridge",
        "cdhrm-hal",
    ] {
        assert!(
            dir.join(name).exists(),
            "{} missing: run the whole suite (`cargo test --workspace` builds every binary), or `cargo build --bins` before testing this package alone",
            dir.join(name).display()
        );
    }
    dir
}

/// A fresh, empty directory for one test.
pub fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdhrm-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Run the launcher with `args`, its runs under `runs`, in a domain of its own.
pub fn launch(runs: &Path, tag: &str, args: &[&str]) -> Output {
    Command::new(bin_dir().join("cdhrm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", runs.to_str().unwrap(), "--run-id", tag])
        .args(["--domain", &format!("test-{tag}-{}", std::process::id())])
        .args(args)
        .output()
        .expect("launcher starts")
}

pub fn summary(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).unwrap()
}

/// The tip loop's counts as the solver said them at its stop (`tip loop stopped used=..
/// refused=..`), from the run's kinematics.log.
pub fn tip_loop_counts(run_dir: &Path) -> std::collections::HashMap<String, f64> {
    let log = std::fs::read_to_string(run_dir.join("kinematics.log")).expect("kinematics.log written");
    let said = log.lines().find(|l| l.contains("tip loop stopped")).expect("the tip loop ran and said so");
    said.split_whitespace()
        .filter_map(|field| field.split_once('='))
        .filter_map(|(key, value)| Some((key.to_string(), value.parse().ok()?)))
        .collect()
}

pub use cdhrm_tools::netns::TwoHosts;
