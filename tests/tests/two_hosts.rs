//! One run across two hosts: the base controller's part (hal-sim, servo, kinematics) and
//! the operator station's (recorder, planner), each in its own iceoryx2 domain, so that
//! the only path between them is the Zenoh link of their two bridges (here on loopback).
//! In lockstep the run is the same run as on one host, to the last digit.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{bin_dir, launch, scratch, summary, TwoHosts};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `host`'s part of a run (`operator` listens, `base` connects), in namespace `ns` if
/// given; its run directory `dir/<host>`, its stderr `dir/<host>.stderr`.
fn part(dir: &Path, host: &str, ns: Option<&String>, link: &str, endpoint: &str, task: &[&str]) -> Command {
    let launcher = bin_dir().join("cdhrm-launch");
    let mut command = match ns {
        Some(ns) => TwoHosts::command(ns, &launcher),
        None => Command::new(&launcher),
    };
    let link_option = if host == "operator" { "--listen" } else { "--connect" };
    command
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", host])
        .args(["--domain", &format!("{link}-{host}"), "--host", host, "--link", link, link_option, endpoint])
        .args(task)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{host}.stderr"))).unwrap());
    command
}

#[test]
fn a_lockstep_run_across_two_hosts_is_the_run_on_one() {
    let dir = scratch("two-hosts");
    let config = dir.join("config.toml");
    // With the tracker: its topic crosses from the arm's host to the recorder's too.
    std::fs::write(&config, "[planner]\nsettle_s = 0.1\n[tracker]\npresent = true\n").unwrap();
    let config = config.to_str().unwrap();
    let task = ["--lockstep", "--config", config, "--text", "-"];

    let one = launch(&dir, "one", &task);
    assert!(one.status.success(), "one host: {}", String::from_utf8_lossy(&one.stderr));

    // Two network namespaces joined by a veth pair where this machine allows (root, as
    // in CI); else both parts on loopback.
    let hosts = TwoHosts::create("2h").map_err(|e| eprintln!("no network namespaces ({e}): over loopback")).ok();
    let (port, link) = (free_port(), format!("test-two-hosts-{}", std::process::id()));
    let operator_ip = hosts.as_ref().map_or("127.0.0.1", |h| h.operator_ip);
    let endpoint = format!("tcp/{operator_ip}:{port}");
    let part = |host, ns| part(&dir, host, ns, &link, &endpoint, &task);
    let mut base = part("base", hosts.as_ref().map(|h| &h.base)).spawn().unwrap();
    let operator = part("operator", hosts.as_ref().map(|h| &h.operator)).status().unwrap();
    if !operator.success() {
        // Not left waiting for a link that will not come.
        let _ = base.kill();
    }
    let base = base.wait().unwrap();
    let stderr = |host: &str| std::fs::read_to_string(dir.join(format!("{host}.stderr"))).unwrap_or_default();
    let (op_err, base_err) = (stderr("operator"), stderr("base"));
    assert_eq!(operator.code().and_then(Exit::from_code), Some(Exit::Done), "operator: {op_err}\nbase: {base_err}");
    assert_eq!(base.code().and_then(Exit::from_code), Some(Exit::Done), "base: {base_err}\noperator: {op_err}");

    let (one, two) = (summary(&dir.join("one")), summary(&dir.join("operator")));
    for figure in [
        "per_cable_rmse_m",
        "ee_error_truth_rms_m",
        "task_ticks",
        "hold_ticks_in_task",
        "watchdog_trips",
        "tracker_measurements",
        "tracker_vs_truth_rms_m",
    ] {
        assert_eq!(one[figure], two[figure], "{figure}: one host {}, two hosts {}", one[figure], two[figure]);
    }
    assert!(two["task_ticks"].as_u64().unwrap() > 1000, "{two}");
    assert!(two["tracker_measurements"].as_u64().unwrap() > 100, "{two}");
    // The task's setpoints' round trip across the link, read on the operator's clock.
    let link = &two["link"];
    assert!(link["round_trips"].as_u64().unwrap() > 1000, "{link}");
    let (p50, p99) = (link["round_trip_p50_ms"].as_f64().unwrap(), link["round_trip_p99_ms"].as_f64().unwrap());
    assert!(p50 > 0.0 && p99 >= p50, "{link}");
    assert_eq!(link["refused"], 0, "{link}");
    eprintln!("task setpoints' round trip across the link: p50 {p50:.3} ms, p99 {p99:.3} ms");
    assert!(one["link"].is_null(), "a one-host run has no link: {}", one["link"]);
    // Each host's part ran only its own processes.
    assert!(dir.join("operator/planner.log").exists() && !dir.join("operator/servo.log").exists());
    assert!(dir.join("base/servo.log").exists() && !dir.join("base/planner.log").exists());
    assert!(dir.join("base/bridge.log").exists() && dir.join("operator/bridge.log").exists());
}

/// Two parts whose configs differ refuse each other before anything moves: both bridges
/// see the other's config hash, and both launchers exit 2 (bad config), as a bad config
/// on one host does, rather than 4 (a process failed) or a restarted bridge.
#[test]
fn parts_of_two_configs_refuse_each_other_with_exit_2() {
    let dir = scratch("two-configs");
    let (base_config, operator_config) = (dir.join("base.toml"), dir.join("operator.toml"));
    std::fs::write(&base_config, "[planner]\nsettle_s = 0.1\n").unwrap();
    std::fs::write(&operator_config, "[planner]\nsettle_s = 0.2\n").unwrap();
    let (port, link) = (free_port(), format!("test-two-configs-{}", std::process::id()));
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let task = |config: &Path| ["--lockstep", "--config", config.to_str().unwrap(), "--text", "-"].map(String::from);
    let start = |host: &str, config: &Path| {
        let task = task(config);
        let task: Vec<&str> = task.iter().map(String::as_str).collect();
        part(&dir, host, None, &link, &endpoint, &task).spawn().unwrap()
    };
    let (mut base, mut operator) = (start("base", &base_config), start("operator", &operator_config));
    let deadline = Instant::now() + Duration::from_secs(60);
    let exit = |child: &mut std::process::Child| loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status.code();
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (operator, base) = (exit(&mut operator), exit(&mut base));
    let stderr = |host: &str| std::fs::read_to_string(dir.join(format!("{host}.stderr"))).unwrap_or_default();
    assert_eq!(operator.and_then(Exit::from_code), Some(Exit::BadConfig), "operator: {}", stderr("operator"));
    assert_eq!(base.and_then(Exit::from_code), Some(Exit::BadConfig), "base: {}", stderr("base"));
    let bridge_log = std::fs::read_to_string(dir.join("base/bridge.log")).unwrap_or_default();
    assert!(bridge_log.contains("refused"), "the base's bridge does not say it refused: {bridge_log}");
    // Nothing moved: the base never started its servo.
    assert!(!dir.join("base/servo.log").exists(), "the base started its servo");
}
