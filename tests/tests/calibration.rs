//! Calibration end to end (`--scenario calibration`, lockstep): an arm built off its
//! drawing (seed 7) with a tracker writes under the drawing's controller, runs the
//! planner's excitation, is calibrated from that run, and writes again calibrated; the
//! same task on an arm built exactly as drawn is the reference. The calibrated tip comes
//! within 1.5 times the reference's error, every identified parameter within 3σ of the
//! truth the simulation knows; with the tip's outer loop on the tracker, within twice the
//! tracker's noise.

use cdhrm_runlog::log::Record;
use cdhrm_shared::Exit;
use cdhrm_system_tests::{bin_dir, launch, scratch, summary, tip_loop_counts};
use std::process::Command;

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
    // The tip's outer loop on the tracker (20 µm of noise per axis) takes the rest: the
    // calibrated tip within twice the tracker's noise, every measurement but the lost
    // ones taken, none refused.
    let tip_loop = tip("tip_loop");
    assert!(tip_loop < 2.0 * 20e-6 && tip_loop < 0.7 * calibrated, "tip loop {tip_loop} m RMS, without {calibrated}");
    let counts = tip_loop_counts(&run.join("tip_loop"));
    assert!(counts["used"] > 500.0 && counts["refused"] == 0.0 && counts["clamped"] == 0.0, "{counts:?}");
    let md = std::fs::read_to_string(run.join("calibration.md")).unwrap();
    assert!(md.contains("Calibrated over exact") && run.join("tip_error.svg").exists(), "{md}");

    // The same excitation's tracker as a real one's CSV beside the run: half its
    // measurements (50 Hz), on a clock 1000.0123 s ahead. cdhrm-calibrate aligns it by
    // the motion and finds the rest of the offset as the tracker's delay.
    let csv_run = dir.join("csv-run");
    std::fs::create_dir_all(&csv_run).unwrap();
    std::fs::copy(run.join("excitation").join("log.bin"), csv_run.join("log.bin")).unwrap();
    let log = cdhrm_runlog::run::read_run(&csv_run).unwrap();
    let shift = 1000.0123;
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    for r in &log.records {
        if let Record::Tip { tick, position: Some(p), .. } = r {
            if tick % 20 == 0 {
                csv += &format!("{:.6},{:.9},{:.9},{:.9}\n", *tick as f64 * 1e-3 + shift, p[0], p[1], p[2]);
            }
        }
    }
    std::fs::write(csv_run.join("tracker.csv"), csv).unwrap();
    let out = Command::new(bin_dir().join("cdhrm-calibrate"))
        .args([csv_run.to_str().unwrap(), "--out", csv_run.join("calibrated.toml").to_str().unwrap()])
        // A quarter of the samples: the alignment is what is checked here.
        .args(["--samples", "1500"])
        .output()
        .expect("cdhrm-calibrate starts (built with the workspace's binaries)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(csv_run.join("calibration.json")).unwrap()).unwrap();
    let offset =
        c["tracker_csv_offset_s"][0].as_f64().expect("aligned") + c["tracker_delay_ms"][0].as_f64().unwrap() * 1e-3;
    assert!((offset + shift).abs() < 5e-5, "the clocks found {offset} s apart, {shift} s in truth: {stdout}");
    let [before, after] = [0, 1].map(|k| c["cables_tip_vs_truth_um"][k].as_f64().unwrap());
    assert!(after < 0.1 * before, "the cables' tip {before} -> {after} µm from the truth: {stdout}");
}
