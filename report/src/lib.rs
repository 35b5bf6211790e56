//! The run report: from a run log, the paper's Table 3 (RMSE of cable displacement per
//! cable and per joint) and Table 4 figures, end-effector errors against the simulator's
//! truth and against the cable-based estimate, SVG plots in the manner of the paper's
//! Figures 7-9, a CSV of every channel, and `summary.json`.

mod analysis;
pub mod calibration;
mod channels;
mod compare;
pub mod files;
mod follow;
mod markdown;
mod plots;
pub mod scene3d;
mod summary;

pub use compare::compare_sets;
pub use plots::PlotError;
pub use summary::{LinkSummary, Summary};

use analysis::{Samples, Tick};
use channels::Channels;
use markdown::markdown;
use plots::plots;

use cdhrm_runlog::log::{self, Record};
use std::path::Path;

/// How closely FK of hal-sim's true angles must reproduce its arm-side cables, m.
pub const TRUTH_CHECK_TOLERANCE_M: f64 = 1e-9;

/// Counts match the arm and every value is finite.
pub(crate) fn well_formed(r: &Record, cables: usize, angles: usize) -> bool {
    // Finite and of a size a real sample can have (metres, m/s, newtons, amperes
    // all well below it): a finite 1e200 from a faulty publisher squared to infinity in
    // an RMSE, and an arbitrary-bytes test found the report's peak speed infinite.
    let sane = |v: &[f64]| v.iter().all(|x| x.is_finite() && x.abs() <= PLAUSIBLE);
    match r {
        Record::Feedback { displacement, .. } => displacement.len() == cables && sane(displacement),
        Record::Truth { displacement, arm_side, angles: a, tension, current, position, .. } => {
            displacement.len() == cables
                && arm_side.len() == cables
                && tension.len() == cables
                && current.len() == cables
                && a.len() == angles
                && [displacement, arm_side, tension, current, a].iter().all(|v| sane(v))
                && sane(position)
        }
        Record::Command { speed_m_s, .. } => speed_m_s.len() == cables && sane(speed_m_s),
        Record::Status { desired, measured, command, .. } => {
            desired.len() == cables && measured.len() == cables && sane(desired) && sane(measured) && sane(command)
        }
        Record::Task { position, velocity, .. } => sane(position) && sane(velocity),
        Record::Cable { displacement, angles: a, .. } => {
            displacement.len() == cables && a.len() == angles && sane(displacement) && sane(a)
        }
        Record::Pose { position, .. } => sane(position),
        Record::Tip { position, .. } => position.as_ref().is_none_or(|p| sane(p)),
        Record::Health { .. } | Record::Supervision { .. } | Record::Link { .. } => true,
    }
}

/// Beyond this no value of a sample is physical (SI units).
const PLAUSIBLE: f64 = 1e6;

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0u64), |(s, n), v| (s + v * v, n + 1));
    rms_of(sum, n)
}

/// The root mean square of `n` values whose squares sum to `sum_sq` (0 of none).
fn rms_of(sum_sq: f64, n: u64) -> f64 {
    if n == 0 {
        0.0
    } else {
        (sum_sq / n as f64).sqrt()
    }
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Why a report could not be written (or a summary read).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Log(#[from] log::LogError),
    #[error("the log holds no task setpoints: nothing was run")]
    NoTask,
    #[error("{file}: {source}")]
    File {
        file: std::path::PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// summary.json and report.md were written, a plot or channels.csv was not (a disk
    /// that filled, say).
    #[error("report incomplete (summary.json and report.md written): {missing}")]
    Incomplete { summary: Box<Summary>, missing: Box<ReportError> },
}

impl ReportError {
    fn file(file: &Path, source: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        ReportError::File { file: file.into(), source: source.into() }
    }
}

/// The summary.json of the run in `run_dir`, typed.
pub fn read_summary(run_dir: &Path) -> Result<Summary, ReportError> {
    let path = run_dir.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| ReportError::file(&path, e))
}

/// Write the report of the run in `run_dir` (summary.json, report.md, channels.csv and
/// the plots) from its log; the summary. Smallest first: when only the plots or the CSV
/// could not be written, the error is `Incomplete` and still carries the summary.
pub fn write(run_dir: &Path) -> Result<Summary, ReportError> {
    // Streamed: the records are folded by tick as they are read, never held (see
    // `analysis`); the channels' CSV is written on the way.
    let config = cdhrm_runlog::run::read_run_header(run_dir)?.config()?;
    let channels = Channels::create(run_dir, config.arm.cables(), 2 * config.arm.joints);
    let mut samples = Samples::new(&config, Some(channels));
    let meta = cdhrm_runlog::run::for_each_in_run(run_dir, |r| samples.add(&r))?;
    let mut analysis = samples.finish(&meta, &config)?;
    analysis.summary.hardware = std::fs::read_to_string(run_dir.join("hardware"))
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "sim (simulated QPID DAQ and ESCON drives)".into());
    analysis.summary.safe_stop = files::safe_stop(run_dir);
    let summary = &analysis.summary;
    let window: Vec<&Tick> = analysis.window.iter().collect();
    let path = run_dir.join("summary.json");
    let json = serde_json::to_string_pretty(summary).map_err(|e| ReportError::file(&path, e))?;
    crate::files::write_atomic(&path, json.as_bytes()).map_err(|e| ReportError::file(&path, e))?;
    let md = run_dir.join("report.md");
    let task = files::TaskFile::read(run_dir).map(|t| t.description);
    crate::files::write_atomic(&md, markdown(summary, &config, task.as_deref()).as_bytes())
        .map_err(|e| ReportError::file(&md, e))?;
    let practical_speed = practical_speed(&window);
    let rest = plots(run_dir, &window, config.arm.cables(), &practical_speed)
        .map_err(|e| ReportError::file(&e.file.clone(), e))
        .and_then(|()| match analysis.channels.take().map(Channels::finish) {
            Some(Err((csv, e))) => Err(ReportError::file(&csv, e)),
            _ => Ok(()),
        })
        .and_then(|()| {
            // The arm in 3D as a viewer of the run's MCAP sees it (a run kept as its log
            // alone has none).
            let mcap = run_dir.join("run.mcap");
            let svg = run_dir.join("arm_3d.svg");
            match mcap.exists() {
                true => scene3d::render(&mcap, &svg, 2.0 / 3.0).map_err(|e| ReportError::file(&svg, e)),
                false => Ok(()),
            }
        });
    match rest {
        Ok(()) => Ok(analysis.summary),
        Err(missing) => {
            Err(ReportError::Incomplete { summary: Box::new(analysis.summary), missing: Box::new(missing) })
        }
    }
}

/// The true end-effector speed over the task: (t, m/s).
fn practical_speed(window: &[&Tick]) -> Vec<(f64, f64)> {
    let truth_path: Vec<(f64, [f64; 3])> = window.iter().filter_map(|t| Some((t.t, t.truth_position?))).collect();
    truth_path.windows(2).map(|w| (w[1].0, dist(&w[1].1, &w[0].1) / (w[1].0 - w[0].0))).collect()
}

#[cfg(test)]
mod tests {
    //! The report's metrics on a hand-made log whose every figure is known.
    use super::*;

    /// The analysis of a log in memory, as `write` does it streaming.
    fn analyse_log(log: &Log, config: &Config) -> Result<analysis::Analysis, ReportError> {
        let mut samples = Samples::new(config, None);
        log.records.iter().for_each(|r| samples.add(r));
        let meta = log::RunMeta {
            header: log.header.clone(),
            records: log.records.len(),
            torn: log.torn.clone(),
            skipped_parts: log.skipped_parts.clone(),
        };
        samples.finish(&meta, config)
    }
    use cdhrm_runlog::log::{Header, Log, RecordOf};
    use cdhrm_shared::{Config, ServoMode};

    const CABLES: usize = 15;

    fn feedback(tick: u64, sampled_ns: u64, watchdog: bool) -> Record {
        Record::Feedback {
            tick,
            sampled_ns,
            published_ns: sampled_ns,
            watchdog_expired: watchdog,
            clock_overrun: false,
            gripper_closed: false,
            counts: vec![0; CABLES].into(),
            displacement: vec![0.0; CABLES].into(),
            drive_enabled: vec![1; CABLES].into(),
            motor_current: vec![0.0; CABLES].into(),
            drive_speed_m_s: None,
            stage_m: None,
        }
    }

    fn command(tick: u64) -> Record {
        Record::Command {
            tick,
            sampled_ns: 0,
            received_ns: 0,
            published_ns: 0,
            speed_m_s: vec![0.0; CABLES].into(),
            enable: vec![1; CABLES].into(),
            stage_speed_m_s: None,
        }
    }

    fn status(tick: u64, mode: ServoMode, error_cable_1: f64) -> Record {
        let mut desired = vec![0.0; CABLES];
        desired[0] = error_cable_1;
        Record::Status {
            tick,
            mode: mode as u8,
            sampled_ns: 0,
            published_ns: 0,
            setpoint_planner_ns: 0,
            setpoint_kinematics_ns: 0,
            setpoint_received_ns: 0,
            desired: desired.into(),
            measured: vec![0.0; CABLES].into(),
            command: vec![0.0; CABLES].into(),
            stage: None,
        }
    }

    fn task(tick: u64, x: f64) -> Record {
        Record::Task {
            tick,
            published_ns: 0,
            position: [x, 0.0, 0.0],
            velocity: [0.01, 0.0, 0.0],
            tool_down: true,
            last: false,
            sequence: tick,
            stage_m: None,
        }
    }

    /// The straight arm's truth: FK of zero angles gives zero displacements, so the truth
    /// check holds unless `arm_side` is moved.
    fn truth(tick: u64, x: f64, arm_side_1: f64) -> Record {
        let mut arm_side = vec![0.0; CABLES];
        arm_side[0] = arm_side_1;
        Record::Truth {
            tick,
            displacement: vec![0.0; CABLES].into(),
            velocity: vec![0.0; CABLES].into(),
            current: vec![1.5; CABLES].into(),
            tension: vec![40.0; CABLES].into(),
            arm_side: arm_side.into(),
            angles: vec![0.0; 10].into(),
            position: [x, 0.0, 0.0],
            compatibility_residual_m: 0.0,
            slack_cables: 0,
            applied_tick: tick,
            applied_ns: 0,
            plant_step_ns: 0,
            object: None,
            stage_m: 0.0,
        }
    }

    fn log(records: Vec<Record>) -> Log {
        let header = Header {
            software_version: "test".into(),
            format_version: log::FORMAT_VERSION,
            domain: "test".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: Config::default().to_toml_string(),
        };
        Log { header, records, torn: None, skipped_parts: Vec::new() }
    }

    /// Ticks 0..10 sampled every 0.5 ms (1 ms ticks: twice real time); the task runs over
    /// ticks 2..=7 with cable 1 off by 3 µm on ticks 2..=4 and exact after; tick 5 is
    /// never answered (no command, no status); the watchdog reads expired on ticks 3-4 and 8; the servo holds on
    /// tick 6; the truth's cable 1 is 2 nm off FK on tick 7.
    fn run() -> Log {
        let mut records = Vec::new();
        for tick in 0..10u64 {
            records.push(feedback(tick, 1_000_000 + tick * 500_000, matches!(tick, 3 | 4 | 8)));
            if tick != 5 {
                records.push(command(tick));
            }
            let mode = if tick == 6 { ServoMode::Holding } else { ServoMode::Tracking };
            if tick != 5 {
                records.push(status(tick, mode, if (2..=4).contains(&tick) { 3e-6 } else { 0.0 }));
            }
            if (2..=7).contains(&tick) {
                records.push(task(tick, 0.5));
            }
            records.push(truth(tick, 0.5 + if tick == 4 { 1e-3 } else { 0.0 }, if tick == 7 { 2e-9 } else { 0.0 }));
        }
        // A malformed sample (wrong cable count) is counted, never used.
        let mut bad = feedback(11, 0, true);
        if let Record::Feedback { displacement, .. } = &mut bad {
            displacement.to_mut().pop();
        }
        records.push(bad);
        log(records)
    }

    #[test]
    fn tracking_error_is_the_rms_over_the_task_of_each_cable() {
        let s = analyse_log(&run(), &Config::default()).unwrap().summary;
        // Cable 1: 3 µm on 3 of the task's 5 answered ticks.
        let expected = (3.0 * 9e-12 / 5.0_f64).sqrt();
        assert!((s.per_cable_rmse_m[0] - expected).abs() < 1e-15, "{}", s.per_cable_rmse_m[0]);
        assert_eq!(s.max_cable_rmse_m, s.per_cable_rmse_m[0]);
        assert!(s.per_cable_rmse_m[1..].iter().all(|e| *e == 0.0));
        assert!((s.per_joint_rmse_m[0] - expected / 3f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.task_ticks, 6);
        assert_eq!(s.hold_ticks_in_task, 1);
    }

    #[test]
    fn missed_ticks_and_watchdog_trips_are_counted_from_the_samples() {
        let s = analyse_log(&run(), &Config::default()).unwrap().summary;
        assert_eq!(s.missed_ticks, 1, "tick 5 had no command");
        assert_eq!(s.watchdog_trips, 2, "expired on 3-4 (one trip) and on 8 (another)");
        assert_eq!(s.ticks_run, 10);
        assert_eq!(s.malformed_records, 1);
    }

    #[test]
    fn samples_the_log_lacks_are_counted_apart_from_the_servos_misses() {
        let mut lossy = run();
        // The recorder lost tick 8's feedback and tick 3's command (its status is there:
        // the servo answered it).
        lossy.records.retain(|r| {
            !matches!(r, Record::Feedback { tick: 8, .. }) && !matches!(r, Record::Command { tick: 3, .. })
        });
        let s = analyse_log(&lossy, &Config::default()).unwrap().summary;
        assert_eq!(s.log_lost_ticks, 2);
        assert_eq!(s.missed_ticks, 1, "tick 5, unanswered, still the one miss");
        assert_eq!(analyse_log(&run(), &Config::default()).unwrap().summary.log_lost_ticks, 0);
    }

    #[test]
    fn real_time_factor_is_simulated_over_wall_time_during_the_task() {
        let s = analyse_log(&run(), &Config::default()).unwrap().summary;
        // Ticks 2..=7: 5 ticks of 1 ms simulated in 5 × 0.5 ms.
        assert!((s.simulated_time_s - 5e-3).abs() < 1e-12);
        assert!((s.wall_time_s - 2.5e-3).abs() < 1e-12);
        assert!((s.real_time_factor - 2.0).abs() < 1e-9, "{}", s.real_time_factor);
    }

    #[test]
    fn truth_is_checked_against_fk_every_sample_and_end_effector_error_measured() {
        let s = analyse_log(&run(), &Config::default()).unwrap().summary;
        assert_eq!(s.truth_check_ticks, 10);
        assert_eq!(s.truth_check_failures, 1, "2 nm off on tick 7, beyond the 1 nm tolerance");
        assert!((s.truth_check_worst_m - 2e-9).abs() < 1e-15, "{}", s.truth_check_worst_m);
        // The truth is 1 mm off the task on tick 4 of six.
        assert!((s.ee_error_truth_max_m - 1e-3).abs() < 1e-12);
        assert!((s.ee_error_truth_rms_m - (1e-6_f64 / 6.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.peak_motor_current_a, 1.5);
        assert_eq!(s.tension_max_n[0], 40.0);
    }

    /// The straight arm's true body against the scene's obstacles: its least clearance,
    /// the part and the obstacle, and none reported without obstacles.
    #[test]
    fn the_true_bodys_least_clearance_to_the_obstacles_is_reported() {
        use cdhrm_shared::scene::Obstacle;
        assert_eq!(analyse_log(&run(), &Config::default()).unwrap().summary.obstacle_clearance, None);
        let mut config = Config::default();
        // Beside the straight arm's tip (0.65 m out): 50 mm off its axis, 10 mm of radius.
        let rock = Obstacle::Sphere { name: "rock".into(), centre_m: [0.6, 0.05, 0.0], radius_m: 0.01 };
        config.scene.obstacle = vec![rock];
        let c = analyse_log(&run(), &config).unwrap().summary.obstacle_clearance.unwrap();
        let radius = config.body_radius_m();
        assert!((c.metres - (0.05 - 0.01 - radius)).abs() < 1e-9, "{c:?}");
        assert_eq!((c.tick, c.part.as_str(), c.obstacle.as_str()), (0, "link 5", "rock"));
        let md = markdown::markdown(&analyse_log(&run(), &config).unwrap().summary, &config, None);
        assert!(md.contains("link 5 to obstacle 'rock'"), "{md}");
    }

    #[test]
    fn a_log_without_a_task_is_refused_by_name() {
        let mut only_feedback = run();
        only_feedback.records.retain(|r| !matches!(r, Record::Task { .. }));
        let e = analyse_log(&only_feedback, &Config::default()).err().expect("no task: no report");
        assert!(matches!(e, ReportError::NoTask), "{e}");
        assert!(e.to_string().contains("no task setpoints"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        /// Arbitrary samples in the log (what a faulty process could have published):
        /// the report never panics, counts what it drops, and its figures are finite.
        #[test]
        fn arbitrary_samples_are_counted_not_reported(
            seeds in proptest::collection::vec(proptest::collection::vec(proptest::prelude::any::<u8>(), 16384), 1..12)
        ) {
            use cdhrm_shared::{ActuatorCommand, CableSetpoint, PlainData, PoseEstimate, SensorFeedback, ServoStatus, SimTruth, TaskSetpoint};
            let mut records = run().records;
            for b in &seeds {
                let of = |n: usize| &b[..n];
                records.push(RecordOf::from(&SensorFeedback::from_bytes(of(std::mem::size_of::<SensorFeedback>())).unwrap()).into_owned());
                records.push(RecordOf::from(&SimTruth::from_bytes(of(std::mem::size_of::<SimTruth>())).unwrap()).into_owned());
                records.push(RecordOf::from(&ActuatorCommand::from_bytes(of(std::mem::size_of::<ActuatorCommand>())).unwrap()).into_owned());
                records.push(RecordOf::from(&ServoStatus::from_bytes(of(std::mem::size_of::<ServoStatus>())).unwrap()).into_owned());
                records.push(RecordOf::from(&TaskSetpoint::from_bytes(of(std::mem::size_of::<TaskSetpoint>())).unwrap()).into_owned());
                records.push(RecordOf::from(&CableSetpoint::from_bytes(of(std::mem::size_of::<CableSetpoint>())).unwrap()).into_owned());
                records.push(RecordOf::from(&PoseEstimate::from_bytes(of(std::mem::size_of::<PoseEstimate>())).unwrap()).into_owned());
            }
            let s = analyse_log(&log(records), &Config::default()).unwrap().summary;
            proptest::prop_assert!(s.malformed_records >= 1);
            for (name, v) in [
                ("max_cable_rmse_m", s.max_cable_rmse_m),
                ("ee_error_truth_rms_m", s.ee_error_truth_rms_m),
                ("peak_ee_speed_m_s", s.peak_ee_speed_m_s),
                ("peak_motor_current_a", s.peak_motor_current_a),
            ] {
                proptest::prop_assert!(v.is_finite(), "{} = {}", name, v);
            }
        }
    }
}
