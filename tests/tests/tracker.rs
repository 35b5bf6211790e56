//! The external tracker (`[tracker]`): hal-sim measures the true tip at the tracker's
//! rate, with its noise, latency and dropouts, on a topic of its own that the recorder
//! logs and the report reads. Through the launcher (lockstep), on an arm built off its
//! drawing: the tracker sees the tip error the truth has, to within its own noise.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary, tip_loop_counts};

#[test]
fn the_tracker_measures_the_tip_with_its_own_noise_and_dropouts_and_sees_what_the_truth_sees() {
    let dir = scratch("tracker");
    let config = dir.join("config.toml");
    std::fs::write(
        &config,
        "[planner]\nsettle_s = 0.1\n[plant.as_built]\nseed = 7\n[tracker]\npresent = true\nnoise_m = 20e-6\ndropout_rate = 0.05\n",
    )
    .unwrap();
    let out = launch(&dir, "run", &["--lockstep", "--config", config.to_str().unwrap(), "--text", "ZJ"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Done), "{stderr}");
    let s = summary(&dir.join("run"));
    let f = |k: &str| s[k].as_f64().unwrap();
    // 100 Hz over the run, one in twenty lost.
    let (measured, lost) = (s["tracker_measurements"].as_u64().unwrap(), s["tracker_dropouts"].as_u64().unwrap());
    assert!(measured > 500, "{measured} measurements");
    let share = lost as f64 / measured as f64;
    assert!((0.02..0.09).contains(&share), "{lost} of {measured} lost at a 5 % rate");
    // Its own error is its noise: 20 µm per axis is √3·20 µm in 3D.
    let own = f("tracker_vs_truth_rms_m");
    assert!((own / (3f64.sqrt() * 20e-6) - 1.0).abs() < 0.15, "tracker vs truth {own} m RMS");
    // The tip error it measures is the truth's (0.6 mm as built), give or take its noise.
    let (seen, truth) = (f("ee_error_tracker_rms_m"), f("ee_error_truth_rms_m"));
    assert!(truth > 200e-6 && (seen - truth).abs() < 2.0 * own, "tracker sees {seen} m, truth {truth} m");
    let report = std::fs::read_to_string(dir.join("run").join("report.md")).unwrap();
    assert!(report.contains("External tracker:"), "{report}");
}

/// The tip's outer loop (`[tip_loop]`) on a tracker that now and then locks onto a
/// reflection 5 mm off: the solver trims the task by the rest and refuses every glitch,
/// and the tip comes within twice the tracker's noise (20 µm per axis), under the error
/// of the same run without the loop.
#[test]
fn the_tip_loop_trims_the_tip_to_within_the_trackers_noise_and_refuses_its_glitches() {
    let dir = scratch("tip-loop");
    let base = "[planner]\nsettle_s = 0.1\n[tracker]\npresent = true\nglitch_rate = 0.03\nglitch_m = 0.005\n";
    let tip = |name: &str, extra: &str| lockstep_zj_tip_error(&dir, name, &format!("{base}{extra}"));
    let (open, closed) = (tip("open", ""), tip("closed", "[tip_loop]\nenabled = true\n"));
    assert!(closed < 2.0 * 20e-6 && closed < 0.7 * open, "with the loop {closed} m RMS, without {open} m");
    let counts = tip_loop_counts(&dir.join("closed"));
    let taken = counts["used"] + counts["refused"];
    // 3 % of the measurements are glitches: each refused, none followed.
    assert!(taken > 900.0 && (0.015..0.05).contains(&(counts["refused"] / taken)), "{counts:?}");
    assert!(counts["largest_trim_m"] < 1e-3 && counts["clamped"] == 0.0, "{counts:?}");
}

/// A 16-joint arm amplifies each cable's micrometres at its tip more than a 100 Hz
/// tracker's loop can take out: at the paper's gains, 52 µm RMS on "ZJ" with the loop
/// (exact arm). With `docs/examples/sixteen-joints.toml` (a stiffer cable loop, the IK's
/// posture drift braked), 30 µm: within twice the tracker's noise.
#[test]
fn a_sixteen_joint_arm_with_a_stiffer_cable_loop_holds_its_tip_within_twice_the_trackers_noise() {
    let dir = scratch("tip-loop-n16");
    let example = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/examples/sixteen-joints.toml");
    let loop_on = "\n[tracker]\npresent = true\n[tip_loop]\nenabled = true\n";
    let tip = |name: &str, arm: &str| lockstep_zj_tip_error(&dir, name, &format!("{arm}{loop_on}"));
    let stiff = tip("stiff", &std::fs::read_to_string(example).unwrap());
    let paper = tip("paper", "[arm]\njoints = 16\n");
    assert!(stiff < 2.0 * 20e-6 && stiff < 0.8 * paper, "{stiff} m RMS with the example's settings, {paper} m without");
}

/// Lockstep "ZJ" as run `name` under `dir` with the config `toml`: the tip's RMS error
/// against the truth, m (the run must end done).
fn lockstep_zj_tip_error(dir: &std::path::Path, name: &str, toml: &str) -> f64 {
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(&config, toml).unwrap();
    let out = launch(dir, name, &["--lockstep", "--config", config.to_str().unwrap(), "--text", "ZJ"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code().and_then(Exit::from_code), Some(Exit::Done), "{name}: {stderr}");
    summary(&dir.join(name))["ee_error_truth_rms_m"].as_f64().unwrap()
}
