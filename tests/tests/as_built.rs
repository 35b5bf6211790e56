//! The arm as built (`[plant.as_built]`): hal-sim simulates an arm whose every part is
//! off its drawing by a seeded deviation within ordinary tolerances, while the
//! controller is told only the drawing. Through the launcher a user runs (lockstep):
//! the cables still track, hal-sim's truth is consistent with the arm it simulated, and
//! the tip is measurably farther from the path than on an arm built exactly as drawn —
//! what calibration is for.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};

/// The lockstep "ZJ" task on the prototype, with `plant` appended to the config.
fn run(tag: &str, plant: &str) -> (serde_json::Value, String) {
    let dir = scratch(tag);
    let config = dir.join("config.toml");
    std::fs::write(&config, format!("[planner]\nsettle_s = 0.1\n{plant}")).unwrap();
    let out = launch(&dir, tag, &["--lockstep", "--config", config.to_str().unwrap(), "--text", "ZJ"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Done), "{tag}: {stderr}");
    let report = std::fs::read_to_string(dir.join(tag).join("report.md")).unwrap();
    (summary(&dir.join(tag)), report)
}

#[test]
fn an_arm_built_off_its_drawing_tracks_its_cables_but_misses_the_path_by_what_the_parts_cost() {
    let (drawn, drawn_report) = run("as-drawn", "");
    let (built, built_report) = run("as-built", "[plant.as_built]\nseed = 7\n");
    let f = |s: &serde_json::Value, k: &str| s[k].as_f64().unwrap();
    for (s, tag) in [(&drawn, "as drawn"), (&built, "as built")] {
        // The servo tracks the cables it measures on either arm (README: 4.1 µm).
        assert!(f(s, "max_cable_rmse_m") < 12e-6, "{tag}: {s}");
        // hal-sim's truth is checked against the arm it simulated, every tick.
        assert_eq!(s["truth_check_failures"], 0, "{tag}: worst {}", s["truth_check_worst_m"]);
        assert!(s["truth_check_ticks"].as_u64().unwrap() >= s["task_ticks"].as_u64().unwrap());
    }
    // Built as drawn the tip is 45 µm RMS off the path; built within ordinary tolerances
    // (0.6 mm for seed 7), the nominal controller cannot know where it is.
    let (tip_drawn, tip_built) = (f(&drawn, "ee_error_truth_rms_m"), f(&built, "ee_error_truth_rms_m"));
    assert!(tip_drawn < 100e-6, "as drawn: {tip_drawn} m");
    assert!(tip_built > 4.0 * tip_drawn && tip_built < 5e-3, "as built: {tip_built} m, as drawn {tip_drawn} m");
    assert!(drawn_report.contains("Plant: exactly as drawn"), "{drawn_report}");
    assert!(built_report.contains("Plant: as built, seed 7"), "{built_report}");
}

#[test]
fn tolerances_beyond_what_the_parts_allow_are_refused_naming_the_field() {
    let dir = scratch("as-built-bad");
    let config = dir.join("config.toml");
    std::fs::write(&config, "[plant.as_built]\nseed = 1\ntolerances = { length_mm = -1.0 }\n").unwrap();
    let out = launch(&dir, "bad", &["--lockstep", "--config", config.to_str().unwrap(), "--text", "Z"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::BadConfig), "{stderr}");
    assert!(stderr.contains("plant.as_built.tolerances.length_mm = -1"), "{stderr}");
    assert!(!dir.join("bad").join("log.bin").exists(), "nothing started");
}
