//! One run across two hosts: the base controller's part (hal-sim, servo, kinematics) and
//! the operator station's (recorder, planner), each in its own iceoryx2 domain, so that
//! the only path between them is the Zenoh link of their two bridges (here on loopback).
//! In lockstep the run is the same run as on one host, to the last digit.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{bin_dir, launch, scratch, summary, TwoHosts};
use std::process::{Command, Stdio};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn a_lockstep_run_across_two_hosts_is_the_run_on_one() {
    let dir = scratch("two-hosts");
    let config = dir.join("config.toml");
    std::fs::write(&config, "[planner]\nsettle_s = 0.1\n").unwrap();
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
    let launcher = bin_dir().join("cdhrm-launch");
    let part = |host: &str, ns: Option<&String>, link_option: &str| {
        let mut command = match ns {
            Some(ns) => TwoHosts::command(ns, &launcher),
            None => Command::new(&launcher),
        };
        command
            .args(["--bin-dir", bin_dir().to_str().unwrap(), "--runs-dir", dir.to_str().unwrap(), "--run-id", host])
            .args(["--domain", &format!("{link}-{host}"), "--host", host, "--link", &link, link_option, &endpoint])
            .args(task)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("{host}.stderr"))).unwrap());
        command
    };
    let mut base = part("base", hosts.as_ref().map(|h| &h.base), "--connect").spawn().unwrap();
    let operator = part("operator", hosts.as_ref().map(|h| &h.operator), "--listen").status().unwrap();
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
    for figure in ["per_cable_rmse_m", "ee_error_truth_rms_m", "task_ticks", "hold_ticks_in_task", "watchdog_trips"] {
        assert_eq!(one[figure], two[figure], "{figure}: one host {}, two hosts {}", one[figure], two[figure]);
    }
    assert!(two["task_ticks"].as_u64().unwrap() > 1000, "{two}");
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
