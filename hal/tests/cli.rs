//! `cdhrm-hal` refuses bad options by name, exit 2, before it opens anything. (Also what
//! makes `cargo test --workspace` build this binary for the system tests.)

use std::process::Command;

fn hal(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cdhrm-hal")).args(args).output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn bad_options_are_refused_by_name_before_the_bus_is_touched() {
    let (code, err) = hal(&["--interface", "no-such-if0", "scan"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no-such-if0") && err.contains("no such network interface"), "{err}");
    let (code, err) = hal(&["scan"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--interface") && err.contains("ethercat.interface"), "{err}");
    let (code, err) = hal(&["--interface", "lo", "jog", "--cable", "16", "--speed", "0.001"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--cable = 16") && err.contains("1..=15"), "{err}");
    let (code, err) = hal(&["--interface", "lo", "jog", "--cable", "1", "--speed", "1.5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--speed = 1.5"), "{err}");
    let (code, err) = hal(&["--config", "/nonexistent/cdhrm.toml", "scan"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/nonexistent/cdhrm.toml"), "{err}");
}

#[test]
fn without_cap_net_raw_the_master_says_so() {
    // As an unprivileged user (setpriv, from util-linux, when this test runs as root;
    // otherwise it already runs without the capability, unless it was given it).
    let exe = env!("CARGO_BIN_EXE_cdhrm-hal");
    let root = unsafe { libc_geteuid() } == 0;
    let out = if root {
        Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups", "--inh-caps=-all", exe])
            .args(["--interface", "lo", "scan"])
            .output()
            .expect("setpriv (util-linux) runs")
    } else {
        Command::new(exe).args(["--interface", "lo", "scan"]).output().unwrap()
    };
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("CAP_NET_RAW") && err.contains("lo"), "{err}");
}

extern "C" {
    #[link_name = "geteuid"]
    fn libc_geteuid() -> u32;
}
