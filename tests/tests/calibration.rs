//! Calibration end to end (`--scenario calibration`, lockstep): an arm built off its
//! drawing (seed 7) with a tracker writes under the drawing's controller, runs the
//! planner's excitation, is calibrated from that run, and writes again calibrated; the
//! same task on an arm built exactly as drawn is the reference. The calibrated tip comes
//! within 1.5 times the reference's error, every identified parameter within 3σ of the
//! truth the simulation knows.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};

#[test]
fn calibration_brings_the_arm_as_built_to_within_reach_of_one_built_as_drawn() {
    let dir = scratch("calibration");
    let out = launch(&dir, "loop", &["--lockstep", "--scenario", "calibration", "--text", "ZJ"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Done), "{stderr}");
    let run = dir.join("loop");
    let tip = |step: &str| summary(&run.join(step))["ee_error_truth_rms_m"].as_f64().unwrap();
    let (drawn, calibrated, exact) = (tip("drawn"), tip("calibrated"), tip("exact"));
    assert!(drawn > 300e-6, "as built under the drawing: {drawn} m RMS (the tolerances cost tenths of a mm)");
    assert!(calibrated < 1.5 * exact, "calibrated {calibrated} m RMS, exact arm {exact} m RMS");
    let json = std::fs::read_to_string(run.join("calibration.json")).unwrap();
    let c: serde_json::Value = serde_json::from_str(&json).unwrap();
    let check = &c["truth_check"];
    assert!(c["rank"].as_u64().unwrap() > 10, "{json}");
    assert_eq!(check["parameters_within_3_sigma"], check["parameters"], "{check}");
    // The controller was given the calibration: the calibrated run's config has it.
    let config = std::fs::read_to_string(run.join("calibrated").join("config.toml")).unwrap();
    assert!(config.contains("[calibration]"), "{config}");
    let md = std::fs::read_to_string(run.join("calibration.md")).unwrap();
    assert!(md.contains("Calibrated over exact") && run.join("tip_error.svg").exists(), "{md}");
}
