//! Arms other than the prototype, through the launcher a user runs (lockstep): a config
//! that gives only the number of joints gets its holes (3N) and its board placed from its
//! workspace, and the run finishes with every cable tracked, hal-sim's truth consistent,
//! and no safe stop on fault-free hardware. Short tasks: the sweep (`cdhrm-bench sweep`)
//! runs the long ones.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};

/// Worst cable RMSE these arms must keep, m (the sweep's target for N <= 16).
const WORST_RMSE_M: f64 = 10e-6;

fn run(tag: &str, config_toml: &str, task: &[&str]) -> serde_json::Value {
    let dir = scratch(tag);
    let config = dir.join("config.toml");
    std::fs::write(&config, format!("{config_toml}[planner]\nsettle_s = 0.1\n")).unwrap();
    let mut args = vec!["--lockstep", "--config", config.to_str().unwrap()];
    args.extend_from_slice(task);
    let out = launch(&dir, tag, &args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Done), "{tag}: launch failed: {stderr}");
    let s = summary(&dir.join(tag));
    let cables = s["cables"].as_u64().unwrap() as usize;
    let rmse: Vec<f64> = s["per_cable_rmse_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(rmse.len(), cables);
    assert!(rmse.iter().all(|e| *e > 0.0 && *e <= WORST_RMSE_M), "{tag}: cable RMSE {rmse:?}");
    assert_eq!(s["watchdog_trips"], 0, "{tag}");
    assert_eq!(s["hold_ticks_in_task"], 0, "{tag}");
    // hal-sim's truth: every tick checked, none off.
    assert!(s["truth_check_ticks"].as_u64().unwrap() >= s["task_ticks"].as_u64().unwrap(), "{tag}: {s}");
    assert_eq!(s["truth_check_failures"], 0, "{tag}: worst {}", s["truth_check_worst_m"]);
    s
}

#[test]
fn three_joints_write_on_a_board_placed_for_them() {
    let s = run("n3", "[arm]\njoints = 3\n", &["--text", "-"]);
    assert_eq!(s["joints"], 3);
    assert_eq!(s["cables"], 9, "holes follow the joints");
    // The planner's check accepted the board the launcher placed inside the reach.
    let config = std::fs::read_to_string(scratch_config("n3")).unwrap();
    let board: toml::Table = toml::from_str(&config).unwrap();
    let distance = board["board"]["distance_m"].as_float().unwrap();
    assert!(distance > 0.3 && distance < 0.39, "board at {distance} m for a 0.39 m arm");
}

#[test]
fn eight_joints_of_other_geometry_follow_a_circle_from_a_waypoint_file() {
    let dir = scratch("slim8-circle");
    let config = cdhrm_shared::Config::from_toml_str(cdhrm_tools::sweep::SLIM8, "slim8").unwrap();
    let board = cdhrm_planner::place_board(&config, &cdhrm_kinematics::Chain::new(&config.arm)).unwrap();
    let placed = cdhrm_shared::Config { board, ..config };
    let circle = dir.join("circle.csv");
    std::fs::write(&circle, cdhrm_tools::sweep::circle_csv(&placed)).unwrap();
    let s = run("slim8", cdhrm_tools::sweep::SLIM8, &["--waypoints", circle.to_str().unwrap()]);
    assert_eq!(s["joints"], 8);
}

/// Issue 10's case: slim8 enters a 4 cm circle deep inside its reach (x = 0.55 m) from
/// the straight pose. The first move folds it in its plane to where the planar postures
/// end and it must turn out of the plane, pulling cable 23 in from 25 to 56 mm/s with
/// its acceleration easing fast; the servo's lost-load check, comparing the current of
/// the tick with the acceleration of five ticks before, safe-stopped it as a broken cable.
#[test]
fn eight_joints_of_other_geometry_turn_out_of_their_plane_into_a_deep_circle() {
    let dir = scratch("slim8-deep-circle");
    let config = cdhrm_shared::Config::from_toml_str(cdhrm_tools::sweep::SLIM8, "slim8").unwrap();
    let csv = cdhrm_tools::sweep::deep_circle_csv(&cdhrm_kinematics::Chain::new(&config.arm)).unwrap();
    let first: Vec<f64> = csv.lines().nth(1).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    assert!((first[0] - 0.55).abs() < 0.002 && (first[1] - 0.02).abs() < 1e-9, "the issue's circle: {first:?}");
    let circle = dir.join("deep.csv");
    std::fs::write(&circle, csv).unwrap();
    let s = run("slim8-deep", cdhrm_tools::sweep::SLIM8, &["--waypoints", circle.to_str().unwrap()]);
    assert_eq!(s["joints"], 8);
    // The pose the cables say, through the swing out of the plane that estimates 10 ms
    // apart saw late (10.4 µm RMS off the truth; every 5 ticks 8.7).
    let estimate = s["estimate_vs_truth_rms_m"].as_f64().unwrap();
    assert!(estimate < 10e-6, "the estimate is {:.1} µm RMS off the truth", estimate * 1e6);
    // The report says what the run did (it said "Board writing of \"ZJU\"" of any task).
    let report = std::fs::read_to_string(scratch_config("slim8-deep").with_file_name("report.md")).unwrap();
    assert!(report.contains("Following the waypoints of deep.csv, 8 joints / 24 cables"), "{report}");
}

#[test]
fn sixteen_joints_write_a_stroke() {
    let s = run("n16", "[arm]\njoints = 16\n", &["--text", "-"]);
    assert_eq!(s["cables"], 48);
    // The pose the cables say, with the water drag of the motion the estimates make (the
    // plant's is the true motion's): 6.3 µm RMS off the truth; with the plan's drag,
    // which the true motion lags and ripples about, 9.9 µm.
    let estimate = s["estimate_vs_truth_rms_m"].as_f64().unwrap();
    assert!(estimate < 8e-6, "the estimate is {:.1} µm RMS off the truth", estimate * 1e6);
}

/// A 24-joint arm buckles under the pretension of its default cables (EA = 40 kN; it
/// needs 56 kN straight): refused before anything starts, naming the field, its value
/// and what would hold. With the stiffer cables the refusal names, it writes a stroke.
#[test]
fn twenty_four_joints_need_stiffer_cables_and_write_with_them() {
    let dir = scratch("n24-default");
    let config = dir.join("config.toml");
    std::fs::write(&config, "[arm]\njoints = 24\n").unwrap();
    let out = launch(&dir, "n24-default", &["--lockstep", "--config", config.to_str().unwrap(), "--text", "-"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Refused), "{stderr}");
    assert!(
        stderr.contains("would buckle") && stderr.contains("mechanics.cable_axial_stiffness_n = 40000 N"),
        "{stderr}"
    );
    assert!(!dir.join("n24-default").join("log.bin").exists(), "nothing was started");
    // The stiffness the refusal asks for, rounded up.
    let needed: f64 = stderr
        .split("EA >= ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no stiffness named: {stderr}"));
    assert!(needed > 60_000.0 && needed < 100_000.0, "{needed}");
    let s = run(
        "n24",
        &format!("[arm]\njoints = 24\n[mechanics]\ncable_axial_stiffness_n = {}\n", needed.ceil()),
        &["--text", "-"],
    );
    assert_eq!(s["cables"], 72);
}

/// The run directory's config.toml (what the launcher ran with).
fn scratch_config(tag: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("cdhrm-{tag}-{}", std::process::id())).join(tag).join("config.toml")
}
