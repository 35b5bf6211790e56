//! The `cdhrm-planner` binary's offline modes: check and preview, and its refusals.

use std::process::Command;

fn planner(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cdhrm-planner")).args(args).output().unwrap()
}

#[test]
fn check_accepts_the_default_task_within_table_4_limits() {
    let out = planner(&["--check"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["accepted"], true);
    assert!(v["peak_speed_m_s"].as_f64().unwrap() <= 0.086 * 1.001);
    assert!(v["peak_accel_m_s2"].as_f64().unwrap() <= 0.43 * 1.02);
}

#[test]
fn preview_writes_csv_and_svg_and_runs_nothing() {
    let dir = std::env::temp_dir().join(format!("cdhrm-preview-{}", std::process::id()));
    let out = planner(&["--preview", dir.to_str().unwrap(), "write", "--text", "A1?"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = std::fs::read_to_string(dir.join("plan.csv")).unwrap();
    assert!(csv.lines().count() > 1000);
    assert!(std::fs::read_to_string(dir.join("plan.svg")).unwrap().starts_with("<svg"));
}

#[test]
fn refusals_name_the_problem() {
    // Not printable ASCII: a bad config (2); printable but not in the font: refused (3).
    let out = planner(&["--check", "write", "--text", "Zé"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("board.text"));
    let out = planner(&["--check", "write", "--text", "Z~"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("board.text: character '~' at position 1"));
    let out = planner(&["--check", "line", "--to", "0.2,0,0"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unreachable"));
    let out = planner(&["--check", "arc", "--center", "0.6,0,0", "--radius=-1"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--radius = -1"));
}
