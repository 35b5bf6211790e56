//! `cdhrm-calibrate` as a user meets it: a run it cannot read is named, and a run with no
//! tracker is calibrated to the drawing with the reason said (three cables per joint are
//! its two angles and its pretension: the cables alone identify nothing).

use cdhrm_runlog::log::{Header, RecordOf, Writer, FORMAT_VERSION};
use cdhrm_shared::Config;
use std::borrow::Cow;
use std::process::Command;

fn calibrate(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cdhrm-calibrate")).args(args).output().expect("cdhrm-calibrate starts")
}

#[test]
fn a_run_that_is_not_there_is_named_and_nothing_is_written() {
    let dir = std::env::temp_dir().join(format!("cdhrm-calibrate-missing-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("calibrated.toml");
    let missing = dir.join("no-such-run");
    let o = calibrate(&[missing.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("no-such-run"), "{stderr}");
    assert!(!out.exists());
}

/// The bending arm the made-up logs record: every angle 0.1 rad · sin(t + m).
fn angles(t: f64, count: usize) -> Vec<f64> {
    (0..count).map(|m| 0.1 * (t + m as f64).sin()).collect()
}

/// A run directory whose log holds `seconds` of a prototype on the drawing bending by
/// [`angles`], its encoders alone.
fn encoders_only_run(run: &std::path::Path, seconds: u64) {
    std::fs::create_dir_all(run).unwrap();
    let config = Config::default();
    let header = Header {
        software_version: "test".into(),
        format_version: FORMAT_VERSION,
        domain: "test".into(),
        lockstep: true,
        started_unix_s: 0.0,
        config_toml: config.to_toml_string(),
    };
    let chain = cdhrm_kinematics::Chain::new(&config.arm);
    let mut log = Writer::new(std::fs::File::create(run.join("log.bin")).unwrap(), &header).unwrap();
    for tick in 0..seconds * 1000 {
        let q = angles(tick as f64 * 1e-3, chain.angle_count());
        let displacement: Vec<f64> = chain.cable_displacements(&q).iter().map(|d| (d / 1e-6).floor() * 1e-6).collect();
        let counts: Vec<i64> = displacement.iter().map(|d| (d / 1e-6).round() as i64).collect();
        log.record(&RecordOf::Feedback {
            tick,
            sampled_ns: tick * 1_000_000,
            published_ns: tick * 1_000_000,
            watchdog_expired: false,
            clock_overrun: false,
            gripper_closed: false,
            counts: Cow::Owned(counts),
            displacement: Cow::Owned(displacement),
            drive_enabled: Cow::Owned(vec![1; chain.cable_count()]),
            motor_current: Cow::Owned(vec![0.0; chain.cable_count()]),
            drive_speed_m_s: None,
            stage_m: None,
        })
        .unwrap();
    }
    log.flush().unwrap();
}

#[test]
fn without_a_tracker_the_cables_identify_nothing_and_the_tool_says_why() {
    let dir = std::env::temp_dir().join(format!("cdhrm-calibrate-cables-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    encoders_only_run(&run, 2);
    let out = dir.join("calibrated.toml");
    let o = calibrate(&[run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert_eq!(o.status.code(), Some(0), "{stdout}{stderr}");
    assert!(stdout.contains("0 with the tracker") && stdout.contains("0 directions identified"), "{stdout}");
    assert!(stdout.contains("the cables alone identify nothing"), "{stdout}");
    // The config written is the run's with the drawing as its calibration: valid, and
    // every deviation nothing.
    let written = Config::load(&out).expect("a valid config");
    let c = written.calibration.expect("[calibration] written");
    assert!(c.encoder_zero_mm.iter().chain(&c.tube_length_mm).all(|v| v.abs() < 1e-9), "{c:?}");
    assert!(dir.join("calibration.json").exists());
}

#[test]
fn a_real_trackers_csv_beside_the_run_is_aligned_to_its_clock_by_the_motion() {
    let dir = std::env::temp_dir().join(format!("cdhrm-calibrate-csv-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    encoders_only_run(&run, 4);
    // A 120 Hz tracker whose clock reads 812.3456 s more than the run's, with a few
    // micrometres of made-up noise and a lost measurement now and then.
    let chain = cdhrm_kinematics::Chain::new(&Config::default().arm);
    let shift = 812.3456;
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    for i in 0..470 {
        let t = 0.0137 + i as f64 / 120.0;
        if i % 97 == 5 {
            csv += &format!("{:.6},,,\n", t + shift);
            continue;
        }
        let p = chain.forward(&angles(t, chain.angle_count())).position;
        let noise = |k: f64| 5e-6 * (1e4 * t + k).sin();
        csv += &format!("{:.6},{:.9},{:.9},{:.9}\n", t + shift, p.x + noise(0.0), p.y + noise(1.0), p.z + noise(2.0));
    }
    std::fs::write(run.join("tracker.csv"), csv).unwrap();
    let out = dir.join("calibrated.toml");
    let o = calibrate(&[run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert_eq!(o.status.code(), Some(0), "{stdout}{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("calibration.json")).unwrap()).unwrap();
    // Aligned by the motion to a tick or two, out of 800 s (the fit's delay takes up the
    // rest on an arm whose cables stretch as its statics say: the system test's; these
    // made-up encoders do not stretch, which the fit cannot know).
    let offset = json["tracker_csv_offset_s"][0].as_f64().expect("aligned");
    assert!((offset + shift).abs() < 2e-3, "offset {offset} s, the clocks differ by {shift} s");
    assert!(json["tracked"].as_u64().unwrap() > 400, "{json}");
    assert!(stdout.contains("aligned to the run's clock"), "{stdout}");
}
