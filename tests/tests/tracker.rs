//! The external tracker (`[tracker]`): hal-sim measures the true tip at the tracker's
//! rate, with its noise, latency and dropouts, on a topic of its own that the recorder
//! logs and the report reads. Through the launcher (lockstep), on an arm built off its
//! drawing: the tracker sees the tip error the truth has, to within its own noise.

use cdhrm_shared::Exit;
use cdhrm_system_tests::{launch, scratch, summary};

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
