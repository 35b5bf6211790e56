//! The `cdhrm-kinematics` binary as a user runs it: JSON out, named errors, batch mode.

use serde_json::Value;
use std::io::Write;
use std::process::{Command, Output, Stdio};

fn run(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cdhrm-kinematics"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("binary starts");
    child.stdin.take().unwrap().write_all(stdin.unwrap_or("").as_bytes()).unwrap();
    child.wait_with_output().unwrap()
}

fn ok_json(args: &[&str]) -> Value {
    let out = run(args, None);
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn refused(args: &[&str]) -> String {
    let out = run(args, None);
    assert!(!out.status.success(), "{args:?} should be refused");
    assert!(out.stdout.is_empty(), "nothing on stdout when refused");
    String::from_utf8(out.stderr).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn fk_straight_arm() {
    let v = ok_json(&["fk", "--angles", "0,0,0,0,0,0,0,0,0,0"]);
    let p = floats(&v["position"]);
    assert!((p[0] - 0.65).abs() < 1e-12 && p[1].abs() < 1e-15 && p[2].abs() < 1e-15);
    let lengths = floats(&v["cable_lengths"]);
    assert_eq!(lengths.len(), 15);
    assert!((lengths[14] - 0.65).abs() < 1e-12 && (lengths[0] - 0.13).abs() < 1e-12);
    assert_eq!(v["rotation"].as_array().unwrap().len(), 3);
}

#[test]
fn ik_then_fk_then_estimate_round_trip() {
    let ik = ok_json(&["ik", "--target", "0.55,0.12,-0.08"]);
    assert_eq!(ik["reachable"], true);
    assert!(ik["position_error_m"].as_f64().unwrap() < 1e-9);
    let angles: Vec<String> = floats(&ik["angles"]).iter().map(|a| a.to_string()).collect();
    let fk = ok_json(&["fk", "--angles", &angles.join(",")]);
    let p = floats(&fk["position"]);
    assert!((p[0] - 0.55).abs() < 1e-9 && (p[1] - 0.12).abs() < 1e-9 && (p[2] + 0.08).abs() < 1e-9);
    let d: Vec<String> = floats(&fk["cable_displacements"]).iter().map(|a| format!("{a:e}")).collect();
    let est = ok_json(&["estimate", "--displacements", &d.join(",")]);
    let back = floats(&est["position"]);
    assert!((back[0] - 0.55).abs() < 1e-9 && (back[1] - 0.12).abs() < 1e-9);
    assert!(est["residual_m"].as_f64().unwrap() < 1e-12);
}

#[test]
fn ik_unreachable_is_flagged_not_an_error() {
    let v = ok_json(&["ik", "--target", "0,0,-0.6"]);
    assert_eq!(v["reachable"], false);
    assert!(floats(&v["angles"]).iter().all(|a| a.is_finite() && a.abs() <= 0.4364));
}

#[test]
fn joints_override_and_config_file() {
    let v = ok_json(&["--joints", "10", "fk", "--angles", &vec!["0"; 20].join(",")]);
    assert!((floats(&v["position"])[0] - 1.3).abs() < 1e-12);
    let dir = std::env::temp_dir().join(format!("cdhrm-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.toml");
    std::fs::write(&good, "[arm]\njoints = 3\nholes = 9\n").unwrap();
    let v = ok_json(&["--config", good.to_str().unwrap(), "fk", "--angles", "0,0,0,0,0,0"]);
    assert_eq!(floats(&v["cable_lengths"]).len(), 9);
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[arm]\ntube_radius_m = -1.0\nholes = 14\n").unwrap();
    let msg = refused(&["--config", bad.to_str().unwrap(), "fk", "--angles", "0,0,0,0,0,0,0,0,0,0"]);
    assert!(msg.contains("arm.tube_radius_m = -1") && msg.contains("arm.holes = 14"), "{msg}");
}

#[test]
fn bad_input_names_field_and_value() {
    let msg = refused(&["fk", "--angles", "0,0,0"]);
    assert!(msg.contains("--angles has 3 values, expected 10"), "{msg}");
    let msg = refused(&["fk", "--angles", "0,0,0,abc,0,0,0,0,0,0"]);
    assert!(msg.contains("--angles[3] = 'abc' is not a number"), "{msg}");
    let msg = refused(&["ik", "--target", "0.5,NaN,0"]);
    assert!(msg.contains("--target[1] = NaN is not finite"), "{msg}");
    let msg = refused(&["ik", "--target", "0.5,0,0", "--direction", "inf,0,0"]);
    assert!(msg.contains("--direction[0] = inf"), "{msg}");
    let msg = refused(&["fk", "--angles", "0,0.9,0,0,0,0,0,0,0,0"]);
    assert!(msg.contains("--angles[1] (b1) = 0.9 rad is outside its limits"), "{msg}");
    let msg = refused(&["--joints", "65", "fk", "--angles", "0"]);
    assert!(msg.contains("arm.joints = 65"), "{msg}");
    let msg = refused(&["estimate", "--displacements", "1e-3"]);
    assert!(msg.contains("--displacements has 1 values, expected 15"), "{msg}");
}

#[test]
fn batch_answers_every_line_in_order() {
    let input = "{\"target\":[0.55,0.1,0.05]}\n{\"target\":[0.55,0.1]}\nnot json\n{\"target\":[0.5501,0.1,0.05]}\n";
    let out = run(&["ik", "--batch"], Some(input));
    assert!(!out.status.success(), "a refused line makes the exit code say so");
    let lines: Vec<Value> =
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["reachable"], true);
    assert!(lines[1]["error"].as_str().unwrap().contains("target has 2 values"));
    assert!(lines[2]["error"].as_str().unwrap().contains("line 3"));
    // The fourth warm-starts from the first: a 0.1 mm move takes a few iterations.
    assert!(lines[3]["iterations"].as_u64().unwrap() <= 4, "{}", lines[3]);

    let out = run(&["fk", "--batch"], Some("{\"angles\":[0,0,0,0,0,0,0,0,0,0]}\n{\"angles\":[1]}\n"));
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].contains("position") && lines[1].contains("error"));

    let out = run(&["estimate", "--batch"], Some(&format!("{{\"displacements\":[{}]}}\n", vec!["0"; 15].join(","))));
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(floats(&v["angles"]).iter().all(|a| a.abs() < 1e-12));
}

#[test]
fn workspace_writes_csv_and_svg() {
    let dir = std::env::temp_dir().join(format!("cdhrm-ws-{}", std::process::id()));
    let v = ok_json(&["workspace", "--samples", "500", "--out", dir.to_str().unwrap()]);
    assert!(v["max_reach_m"].as_f64().unwrap() <= 0.65 + 1e-12);
    let csv = std::fs::read_to_string(dir.join("workspace.csv")).unwrap();
    assert_eq!(csv.lines().count(), 501);
    let svg = std::fs::read_to_string(dir.join("workspace.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.matches("<circle").count() >= 1500);
}
