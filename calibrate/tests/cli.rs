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

#[test]
fn without_a_tracker_the_cables_identify_nothing_and_the_tool_says_why() {
    let dir = std::env::temp_dir().join(format!("cdhrm-calibrate-cables-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    // A log of a bent arm's encoders alone, on the drawing, for 2 s.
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
    for tick in 0..2000u64 {
        let q: Vec<f64> = (0..chain.angle_count()).map(|m| 0.1 * ((tick as f64) * 1e-3 + m as f64).sin()).collect();
        let displacement: Vec<f64> = chain.cable_displacements(&q).iter().map(|d| (d / 1e-6).floor() * 1e-6).collect();
        let counts: Vec<i64> = displacement.iter().map(|d| (d / 1e-6).round() as i64).collect();
        log.record(&RecordOf::Feedback {
            tick,
            sampled_ns: tick * 1_000_000,
            published_ns: tick * 1_000_000,
            watchdog_expired: false,
            clock_overrun: false,
            counts: Cow::Owned(counts),
            displacement: Cow::Owned(displacement),
            drive_enabled: Cow::Owned(vec![1; chain.cable_count()]),
        })
        .unwrap();
    }
    log.flush().unwrap();
    drop(log);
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
