//! CI smoke run of the latency benchmark: a short real-time measurement whose JSON must
//! hold every figure the issue names, each with samples behind it. The figures
//! themselves are never asserted (this machine's timing is not the code's).

use cdhrm_system_tests::{bin_dir, scratch};
use std::process::Command;

#[test]
fn latency_benchmark_writes_a_complete_report() {
    let dir = scratch("bench-smoke");
    let json = dir.join("latency.json");
    let out = Command::new(bin_dir().join("cdhrm-bench"))
        .args(["latency", "--seconds", "1", "--planning-load", "5", "--hal", "sim,ethercat"])
        .args(["--json", json.to_str().unwrap()])
        .output()
        .expect("cdhrm-bench runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let configurations = doc["configurations"].as_array().expect("configurations");
    // Both backends, each measured whole: the simulated DAQ and the simulated arm
    // behind emulated EtherCAT drives (root).
    assert_eq!(configurations.len(), 2);
    for (c, hal) in configurations.iter().zip(["sim", "ethercat"]) {
        assert_eq!(c["hal"], hal);
        check_latency_case(c);
        // On EtherCAT, the master's frames against the bare wire, in the same run.
        let frame_ratio = c["ethercat"]["p99_ratio"].as_f64();
        assert_eq!(frame_ratio.is_some_and(|r| r > 0.0), hal == "ethercat", "{}", c["ethercat"]);
        assert!(dir.join(format!("latency-1000hz-n5-event-{hal}.svg")).exists(), "latency plot");
    }
    assert!(dir.join("latency.md").exists(), "markdown table");
}

fn check_latency_case(c: &serde_json::Value) {
    for figure in [
        "control_latency_ns",
        "setpoint_latency_ns",
        "servo_period_jitter_ns",
        "hardware_period_jitter_ns",
        "baseline_ipc_ns",
        "baseline_timer_jitter_ns",
        "loaded_control_latency_ns",
        "viewed_control_latency_ns",
    ] {
        for field in ["p50", "p90", "p99", "p999", "max", "count"] {
            assert!(c[figure][field].is_u64(), "{figure}.{field} missing: {c}");
        }
        // One sample a tick (or a ping) over the 1 s run at 1 kHz: a figure from a few
        // stray samples would be no figure (real time here misses well under 1 %).
        let count = c[figure]["count"].as_u64().unwrap();
        assert!(count >= 800, "{figure} has {count} samples over 1 s at 1 kHz");
    }
    for stage in [
        "control_1_sample_to_servo",
        "control_1a_hardware_read",
        "control_1b_handover",
        "control_2_servo_compute",
        "control_3_command_to_applied",
        "setpoint_2_ik_solve",
    ] {
        assert!(c["stages_ns"][stage]["count"].as_u64().unwrap_or(0) > 0, "stage {stage}: {c}");
    }
    for part in ["pid", "plant", "ik"] {
        assert!(c["compute_in_process_ns"][part]["count"].as_u64().unwrap_or(0) > 0, "in-process {part}");
        assert!(c["compute_pipeline_ns"][part]["count"].as_u64().unwrap_or(0) > 0, "pipeline {part}");
    }
    for ratio in
        ["control_vs_ipc_p99", "jitter_vs_timer_p99", "loaded_vs_quiet_control_p99", "viewed_vs_quiet_control_p99"]
    {
        assert!(c["ratios"][ratio].as_f64().is_some_and(|r| r.is_finite() && r > 0.0), "ratio {ratio}: {c}");
    }
    // The viewed run had a client that got messages (a ratio over a view nobody watched
    // would measure nothing).
    assert!(c["viewer_messages"].as_u64().unwrap_or(0) > 0, "the viewer client got nothing: {c}");
}

#[test]
fn bad_arguments_are_refused_naming_them() {
    let dir = scratch("bench-bad");
    let json = dir.join("x.json");
    for (args, needle) in [
        (vec!["--rate", "50"], "--rate = 50"),
        (vec!["--joints", "0"], "--joints = 0"),
        (vec!["--seconds", "0.1"], "--seconds = 0.1"),
    ] {
        let out = Command::new(bin_dir().join("cdhrm-bench"))
            .arg("latency")
            .args(&args)
            .args(["--json", json.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!json.exists(), "nothing written");
    }
}

/// Smoke run of `cdhrm-bench ethercat` (root: a veth pair and a namespace): every figure
/// present, with a sample per period behind it; the figures themselves not asserted.
#[test]
fn ethercat_benchmark_writes_a_complete_report() {
    let dir = scratch("bench-ethercat");
    let json = dir.join("ethercat.json");
    let out = Command::new(bin_dir().join("cdhrm-bench"))
        .args(["ethercat", "--seconds", "1", "--joints", "2", "--json", json.to_str().unwrap()])
        .output()
        .expect("cdhrm-bench runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cases: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let c = &cases[0];
    assert_eq!(
        (c["joints"].as_u64(), c["drives"].as_u64(), c["cycles"].as_u64()),
        (Some(2), Some(6), Some(1000)),
        "{c}"
    );
    for figure in ["bare_round_trip_ns", "frame_round_trip_ns", "cycle_ns", "after_sync0_ns"] {
        let count = c[figure]["count"].as_u64().unwrap_or(0);
        assert!(count >= 800 && c[figure]["p99"].as_u64().unwrap_or(0) > 0, "{figure}: {c}");
    }
    assert!(c["p99_ratio"].as_f64().is_some_and(|r| r > 0.0), "{c}");
    assert_eq!(c["frames_per_cycle"].as_f64(), Some(1.0), "6 drives' image is one frame: {c}");
    assert_eq!(c["wkc_errors"], 0, "every drive answered every cycle: {c}");
}
