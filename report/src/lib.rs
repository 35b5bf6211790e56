//! The run report: from a run log, the paper's Table 3 (RMSE of cable displacement per
//! cable and per joint) and Table 4 figures, end-effector errors against the simulator's
//! truth and against the cable-based estimate, SVG plots in the manner of the paper's
//! Figures 7-9, a CSV of every channel, and `summary.json`.

mod analysis;
mod channels;
pub mod files;
pub mod scene3d;

use analysis::{Samples, Tick};
use channels::Channels;

use cdhrm_runlog::log::{self, Record};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// The paper's Table 3 range (per joint, board writing and SET1-3), in 1e-4 cm = µm.
const PAPER_RMSE_RANGE_UM: (f64, f64) = (7.45, 54.68);

/// How closely FK of hal-sim's true angles must reproduce its arm-side cables, m.
pub const TRUTH_CHECK_TOLERANCE_M: f64 = 1e-9;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub mode: String,
    /// The hardware the run drove (`sim`, or `ethercat:IFACE`, emulated or real drives),
    /// as the launcher wrote it in the run's `hardware` file.
    #[serde(default)]
    pub hardware: String,
    pub joints: usize,
    pub cables: usize,
    pub ticks_run: u64,
    pub task_ticks: u64,
    pub missed_ticks: u64,
    pub watchdog_trips: u64,
    pub hold_ticks_in_task: u64,
    /// Wall and simulated time of the task (first to last task tick).
    pub wall_time_s: f64,
    pub simulated_time_s: f64,
    pub real_time_factor: f64,
    pub log_frames: usize,
    pub log_torn_tail: Option<String>,
    /// Log parts that could not be read at all, with why (skipped; the rest reported).
    #[serde(default)]
    pub log_skipped_parts: Vec<String>,
    /// Records with counts that do not fit the arm or non-finite values (dropped).
    pub malformed_records: usize,
    /// Records of a tick the report had already folded in, far behind the clock (a log
    /// written out of order beyond any subscriber's buffer; dropped).
    #[serde(default)]
    pub late_records: u64,
    /// Ticks the log lacks samples of (the recorder fell a subscriber's buffer behind
    /// and the oldest were overwritten): a clock tick skipped between two recorded ones,
    /// or an answered tick (its servo status recorded) without its command. Not counted
    /// as missed ticks, which are the servo's.
    #[serde(default)]
    pub log_lost_ticks: u64,
    /// RMSE of (desired − measured) cable displacement over the task, m, per cable.
    pub per_cable_rmse_m: Vec<f64>,
    /// Per joint: RMS over its three cables, m.
    pub per_joint_rmse_m: Vec<f64>,
    pub max_cable_rmse_m: f64,
    /// Largest per-cable RMSE as a percentage of that cable's length (Table 4).
    pub tracking_error_percent_of_cable_length: f64,
    pub peak_ee_speed_m_s: f64,
    pub peak_ee_accel_m_s2: f64,
    pub practical_peak_ee_speed_m_s: f64,
    /// End-effector position error, truth vs desired, m.
    pub ee_error_truth_rms_m: f64,
    pub ee_error_truth_max_m: f64,
    /// Cable-based estimate vs desired, m.
    pub ee_error_estimate_rms_m: f64,
    pub ee_error_estimate_max_m: f64,
    /// Estimate vs truth, m: mostly the water drag, which the estimator's statics leave
    /// out (on "ZJU" in water 10.4 µm RMS from the exact slider positions, 10.8 µm from
    /// the 1 µm counts; in air 2.2 and 3.6 µm).
    pub estimate_vs_truth_rms_m: f64,
    /// hal-sim's truth checked here, apart from any estimator: ticks where FK of the
    /// true angles (this report's own kinematics) reproduces every taut cable's
    /// arm-side displacement within `TRUTH_CHECK_TOLERANCE_M`, ticks where it does not,
    /// the worst disagreement (m), and ticks with a slack cable (not checked on it).
    pub truth_check_ticks: u64,
    pub truth_check_failures: u64,
    pub truth_check_worst_m: f64,
    pub slack_cable_ticks: u64,
    pub load_kg: f64,
    /// Per cable, the least and the largest tension over the task, N.
    pub tension_min_n: Vec<f64>,
    pub tension_max_n: Vec<f64>,
    /// Largest motor current magnitude over the task, A.
    pub peak_motor_current_a: f64,
    /// The object (SET3): where it ended, whether the gripper held it then, and whether
    /// it ended above the container's rim.
    pub object_final_position_m: Option<[f64; 3]>,
    pub object_grasped_at_end: Option<bool>,
    pub object_lifted_out: Option<bool>,
    /// The link to the other host, for a run across two hosts (none on one host).
    #[serde(default)]
    pub link: Option<LinkSummary>,
}

/// The link to the other host as this host's bridge saw it (its `LinkStatus` records).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// The timed stream toward the other host's control process (the task's setpoints,
    /// in the default split), bridge to bridge and back, read on this host's clock alone:
    /// how many round trips, their median, 99th percentile and largest, ms. The one-way
    /// setpoint latency is about half, and the stream's lead must exceed it.
    pub round_trips: u64,
    pub round_trip_p50_ms: f64,
    pub round_trip_p99_ms: f64,
    pub round_trip_max_ms: f64,
    /// Outages the link came back from (after it first came up), and their time in all,
    /// s. (At a run's end the peer's bridge stops first: that is not an outage.)
    pub outages: u64,
    pub down_s: f64,
    /// The longest the peer was silent while the link was up (nothing received), ms: a
    /// link cut shorter than Zenoh's lease shows here, not as an outage.
    pub longest_silence_ms: f64,
    /// Samples sent across, received, and refused by this host's bridge.
    pub sent: u64,
    pub received: u64,
    pub refused: u64,
}

/// The bridge's statuses, folded as they are read.
#[derive(Debug, Default)]
struct LinkStatuses {
    summary: Option<LinkSummary>,
    /// Since when the link has been down (after it was up), and whether it ever was up.
    down_since: Option<u64>,
    was_up: bool,
}

impl LinkStatuses {
    fn add(&mut self, r: &Record) {
        let Record::Link {
            published_ns,
            link_up,
            sent,
            received,
            refused,
            last_received_ns,
            round_trips,
            round_trip_p50_ns,
            round_trip_p99_ns,
            round_trip_max_ns,
            ..
        } = r
        else {
            return;
        };
        let s = self.summary.get_or_insert_with(LinkSummary::default);
        match (*link_up, self.down_since) {
            (true, Some(since)) => {
                s.outages += 1;
                s.down_s += published_ns.saturating_sub(since) as f64 * 1e-9;
                self.down_since = None;
            }
            (false, None) if self.was_up => self.down_since = Some(*published_ns),
            _ => {}
        }
        self.was_up |= *link_up;
        if *link_up && *last_received_ns > 0 {
            s.longest_silence_ms =
                s.longest_silence_ms.max(published_ns.saturating_sub(*last_received_ns) as f64 * 1e-6);
        }
        let ms = |ns: &u64| *ns as f64 * 1e-6;
        (s.round_trips, s.round_trip_p50_ms, s.round_trip_p99_ms, s.round_trip_max_ms) =
            (*round_trips, ms(round_trip_p50_ns), ms(round_trip_p99_ns), ms(round_trip_max_ns));
        (s.sent, s.received, s.refused) = (*sent, *received, *refused);
    }
}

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

/// The summary.json of the run in `run_dir`, typed.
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
        .map_err(|e| ReportError::file(run_dir, e))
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

/// The report in markdown; `task` in words (the run's `task.json`), or else from the config.
fn markdown(s: &Summary, config: &cdhrm_shared::Config, task: Option<&str>) -> String {
    let mut md = String::new();
    let um = |m: f64| m * 1e6;
    let _ = writeln!(md, "# cdhrm run report\n");
    let _ = writeln!(
        md,
        "{}, {} joints / {} cables, {} mode, clock {} Hz, in {} ({} kg/m³), load {} kg. Hardware: {}, servo \
         gains Kp = {}, Kc = {}, Kd = {}, speed feed-forward {}.\n",
        match task {
            Some(task) => task.to_string(),
            None if config.gripper.present => "Grasping the object".to_string(),
            None => format!("Board writing of \"{}\"", config.board.text),
        },
        s.joints,
        s.cables,
        s.mode,
        config.clock.rate_hz,
        if config.mechanics.fluid_density_kg_m3 > 100.0 { "water" } else { "air" },
        config.mechanics.fluid_density_kg_m3,
        config.mechanics.payload_mass_kg,
        s.hardware,
        config.servo.kp,
        config.servo.kc,
        config.servo.kd,
        config.servo.velocity_feedforward
    );
    let _ = writeln!(md, "| run | value |\n|---|---|");
    let _ = writeln!(md, "| ticks run | {} ({} in the task) |", s.ticks_run, s.task_ticks);
    let _ = writeln!(
        md,
        "| task: simulated / wall time | {:.2} s / {:.2} s (real-time factor {:.1}) |",
        s.simulated_time_s, s.wall_time_s, s.real_time_factor
    );
    let _ = writeln!(md, "| missed ticks | {} |", s.missed_ticks);
    if s.log_lost_ticks > 0 {
        let _ = writeln!(md, "| ticks the log lacks samples of (the recorder fell behind) | {} |", s.log_lost_ticks);
    }
    let _ = writeln!(md, "| watchdog trips | {} |", s.watchdog_trips);
    let _ = writeln!(md, "| servo hold ticks during the task | {} |", s.hold_ticks_in_task);
    let _ = writeln!(md, "| malformed samples seen (dropped) | {} |", s.malformed_records);
    if let Some(l) = &s.link {
        let _ = writeln!(
            md,
            "| across the link: task setpoints' round trip, bridge to bridge (p50 / p99 / max) | {:.2} / {:.2} / {:.2} ms ({} round trips) |",
            l.round_trip_p50_ms, l.round_trip_p99_ms, l.round_trip_max_ms, l.round_trips
        );
        let _ = writeln!(
            md,
            "| across the link: outages, down time, longest silence; samples sent / received / refused | {}, {:.3} s, {:.0} ms; {} / {} / {} |",
            l.outages, l.down_s, l.longest_silence_ms, l.sent, l.received, l.refused
        );
    }
    let _ = writeln!(
        md,
        "| log frames | {}{}{} |\n",
        s.log_frames,
        s.log_torn_tail.as_ref().map_or(String::new(), |t| format!(" (torn tail: {t})")),
        if s.log_skipped_parts.is_empty() {
            String::new()
        } else {
            format!(" ({} unreadable parts skipped: {})", s.log_skipped_parts.len(), s.log_skipped_parts.join("; "))
        }
    );

    let _ = writeln!(md, "## Table 3: RMSE of cable displacement\n");
    let _ = writeln!(md, "In µm; 1 µm = 1e-4 cm, so the same numbers are the paper's unit (1e-4 cm).\n");
    let _ = writeln!(md, "| joint | cable 1 | cable 2 | cable 3 | joint (RMS of its cables) |\n|---|---|---|---|---|");
    for k in 0..s.joints {
        let c = &s.per_cable_rmse_m[3 * k..3 * k + 3];
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} |",
            k + 1,
            um(c[0]),
            um(c[1]),
            um(c[2]),
            um(s.per_joint_rmse_m[k])
        );
    }
    let _ = writeln!(
        md,
        "\nLargest cable RMSE {:.2} µm. The paper reports {:.2} to {:.2} (1e-4 cm) per joint on the real prototype.\n",
        um(s.max_cable_rmse_m),
        PAPER_RMSE_RANGE_UM.0,
        PAPER_RMSE_RANGE_UM.1
    );
    let _ = writeln!(md, "## Table 4\n\n| | load | peak EE speed | peak EE acceleration | tracking error (% of cable length) |\n|---|---|---|---|---|");
    let _ = writeln!(
        md,
        "| this run | {:.1} kg | {:.3} m/s | {:.2} m/s² | {:.4} % |",
        s.load_kg, s.peak_ee_speed_m_s, s.peak_ee_accel_m_s2, s.tracking_error_percent_of_cable_length
    );
    let _ = writeln!(md, "| paper (largest of its sets) | 0.5 kg | 0.086 m/s | 0.43 m/s² | 0.011 % |\n");
    let _ = writeln!(md, "## End-effector error\n\n| | RMS | max |\n|---|---|---|");
    let _ = writeln!(
        md,
        "| simulator truth vs desired | {:.1} µm | {:.1} µm |",
        um(s.ee_error_truth_rms_m),
        um(s.ee_error_truth_max_m)
    );
    let _ = writeln!(
        md,
        "| cable-based estimate vs desired | {:.1} µm | {:.1} µm |",
        um(s.ee_error_estimate_rms_m),
        um(s.ee_error_estimate_max_m)
    );
    let _ = writeln!(md, "| estimate vs truth (mostly the water drag the estimator's statics leave out; encoder counts add ~1 µm) | {:.1} µm | |\n", um(s.estimate_vs_truth_rms_m));
    let _ = writeln!(
        md,
        "Simulator truth, checked apart from the estimator: FK of the true angles reproduces every taut cable's arm-side displacement within {:e} m on {} of {} ticks (worst {:.1e} m); {} ticks had a slack cable.\n",
        TRUTH_CHECK_TOLERANCE_M,
        s.truth_check_ticks - s.truth_check_failures,
        s.truth_check_ticks,
        s.truth_check_worst_m,
        s.slack_cable_ticks
    );
    let _ = writeln!(
        md,
        "## Cable tensions (statics: weight less buoyancy, minimum pretension {} N)\n",
        config.mechanics.min_tension_n
    );
    let _ =
        writeln!(md, "Least – largest over the task, N.\n\n| joint | cable 1 | cable 2 | cable 3 |\n|---|---|---|---|");
    for k in 0..s.joints {
        let cell = |r: usize| format!("{:.1} – {:.1}", s.tension_min_n[r], s.tension_max_n[r]);
        let _ = writeln!(md, "| {} | {} | {} | {} |", k + 1, cell(3 * k), cell(3 * k + 1), cell(3 * k + 2));
    }
    let _ = writeln!(
        md,
        "\nPeak motor current {:.2} A (drive limit {} A).\n",
        s.peak_motor_current_a, config.hardware.drive_current_limit_a
    );
    if let (Some(p), Some(held), Some(out)) = (s.object_final_position_m, s.object_grasped_at_end, s.object_lifted_out)
    {
        let _ = writeln!(
            md,
            "## Grasp\n\nObject at the end: [{:.3}, {:.3}, {:.3}] m, {}; {} (rim at z = {} m).\n",
            p[0],
            p[1],
            p[2],
            if held { "held by the gripper" } else { "not held" },
            if out { "lifted out of the container" } else { "not out of the container" },
            config.container.max_m[2]
        );
    }
    let _ = writeln!(md, "## Plots\n");
    for (file, title) in [
        ("path.svg", "Desired vs practical writing path on the board (Figure 7)"),
        ("joint_angles.svg", "Desired joint angles (Figure 8a)"),
        ("cable_displacement.svg", "Desired vs practical cable displacement (Figures 8b, 9a)"),
        ("tracking_error.svg", "Tracking error per cable (Figure 9b)"),
        ("velocity.svg", "End-effector velocity (Figure 9d)"),
    ] {
        let _ = writeln!(md, "### {title}\n\n![{title}]({file})\n");
    }
    let _ = writeln!(md, "Every channel per tick: `channels.csv`; the figures above machine-readable: `summary.json`.");
    md
}

/// At most `max` evenly spaced items, so the SVGs stay small.
fn thin<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    let step = v.len().div_ceil(max).max(1);
    v.iter().step_by(step).copied().collect()
}

/// One plotted line: its label, its (t, value) points, its colour.
type Series = (String, Vec<(f64, f64)>, RGBColor);

fn series_chart<'a>(
    path: &'a Path,
    title: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), Box<dyn std::error::Error + 'a>> {
    let root = SVGBackend::new(path, (1000, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let all = series.iter().flat_map(|s| s.1.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 >= x1 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    chart.configure_mesh().light_line_style(WHITE).x_desc("t (s)").y_desc(y_label).draw()?;
    for (name, points, color) in series {
        let color = *color;
        chart
            .draw_series(LineSeries::new(thin(points, 2000), color))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], color));
    }
    if series.len() <= 16 {
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    root.present()?;
    Ok(())
}

fn color(i: usize) -> RGBColor {
    let (r, g, b) = Palette99::COLORS[i % Palette99::COLORS.len()];
    RGBColor(r, g, b)
}

fn plots(dir: &Path, window: &[&Tick], cables: usize, practical_speed: &[(f64, f64)]) -> Result<(), String> {
    let e = |x: Box<dyn std::error::Error + '_>| x.to_string();
    // Figure 7: the writing path on the board, pen-down samples, seen from the base.
    {
        let path = dir.join("path.svg");
        let root = SVGBackend::new(&path, (900, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| x.to_string())?;
        let desired: Vec<(f64, f64)> =
            window.iter().filter_map(|t| t.task.filter(|x| x.2).map(|x| (-x.0[1] * 1e3, x.0[2] * 1e3))).collect();
        let practical: Vec<(f64, f64)> = window
            .iter()
            .filter(|t| t.task.is_some_and(|x| x.2))
            .filter_map(|t| t.truth_position.map(|p| (-p[1] * 1e3, p[2] * 1e3)))
            .collect();
        let (u0, u1) = desired.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (v0, v1) = desired.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        if !desired.is_empty() {
            let mut chart = ChartBuilder::on(&root)
                .caption("Writing path on the board, seen from the base", ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(50)
                .build_cartesian_2d(u0 - 5.0..u1 + 5.0, v0 - 5.0..v1 + 5.0)
                .map_err(|x| x.to_string())?;
            chart
                .configure_mesh()
                .light_line_style(WHITE)
                .x_desc("u = -y (mm)")
                .y_desc("v = z (mm)")
                .draw()
                .map_err(|x| x.to_string())?;
            chart
                .draw_series(desired.iter().step_by(3).map(|&p| Circle::new(p, 2, BLUE.filled())))
                .map_err(|x| x.to_string())?
                .label("desired")
                .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
            chart
                .draw_series(practical.iter().step_by(3).map(|&p| Circle::new(p, 1, RED.filled())))
                .map_err(|x| x.to_string())?
                .label("practical (simulator truth)")
                .legend(|(x, y)| Circle::new((x, y), 3, RED.filled()));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperMiddle)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|x| x.to_string())?;
        }
        root.present().map_err(|x| x.to_string())?;
    }
    let angles = window.iter().find_map(|t| t.angles.as_ref().map(|a| a.len())).unwrap_or(0);
    let angle_series: Vec<Series> = (0..angles)
        .map(|m| {
            let pts = window.iter().filter_map(|t| Some((t.t, t.angles.as_ref()?[m].to_degrees()))).collect();
            (format!("{}{}", if m % 2 == 0 { "α" } else { "β" }, m / 2 + 1), pts, color(m))
        })
        .collect();
    series_chart(&dir.join("joint_angles.svg"), "Desired joint angles", "angle (deg)", &angle_series).map_err(e)?;
    let mut cable_series = Vec::new();
    for r in 0..cables {
        let d = window.iter().filter_map(|t| Some((t.t, t.desired.as_ref()?[r] * 1e3))).collect();
        let m = window.iter().filter_map(|t| Some((t.t, t.measured.as_ref()?[r] * 1e3))).collect();
        cable_series.push((format!("l_d{}", r + 1), d, color(r)));
        cable_series.push((format!("l_{}", r + 1), m, color(r).mix(0.5).to_rgba().rgb_tuple_color()));
    }
    series_chart(
        &dir.join("cable_displacement.svg"),
        "Desired (l_d) and practical (l, encoder) cable displacement",
        "displacement (mm)",
        &cable_series,
    )
    .map_err(e)?;
    let error_series: Vec<_> = (0..cables)
        .map(|r| {
            let pts = window
                .iter()
                .filter_map(|t| Some((t.t, (t.desired.as_ref()?[r] - t.measured.as_ref()?[r]) * 1e6)))
                .collect();
            (format!("e{}", r + 1), pts, color(r))
        })
        .collect();
    series_chart(&dir.join("tracking_error.svg"), "Tracking error per cable", "e = l_d - l (µm)", &error_series)
        .map_err(e)?;
    let desired_speed: Vec<(f64, f64)> =
        window.iter().filter_map(|t| t.task.map(|x| (t.t, dist(&x.1, &[0.0; 3]) * 1e3))).collect();
    let practical: Vec<(f64, f64)> = practical_speed.iter().map(|&(t, v)| (t, v * 1e3)).collect();
    series_chart(
        &dir.join("velocity.svg"),
        "End-effector speed",
        "speed (mm/s)",
        &[("desired".into(), desired_speed, BLUE), ("practical (truth)".into(), practical, RED)],
    )
    .map_err(e)?;
    Ok(())
}

trait RgbTuple {
    fn rgb_tuple_color(&self) -> RGBColor;
}

impl RgbTuple for RGBAColor {
    fn rgb_tuple_color(&self) -> RGBColor {
        // Blend toward white by the alpha, so a lighter shade of the same hue.
        let a = self.3;
        let blend = |c: u8| (f64::from(c) * a + 255.0 * (1.0 - a)) as u8;
        RGBColor(blend(self.0), blend(self.1), blend(self.2))
    }
}

/// The experiment sets side by side: the paper's Table 3 layout (RMSE per joint, one
/// column per set) and Table 4 beside the paper's rows, from each run's summary.json.
pub fn compare_sets(runs: &[(&str, std::path::PathBuf)], out: &Path) -> Result<(), String> {
    let mut sets = Vec::new();
    for (set, dir) in runs {
        let text = std::fs::read_to_string(dir.join("summary.json")).map_err(|e| format!("{}: {e}", dir.display()))?;
        let s: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", dir.display()))?;
        sets.push((set.to_uppercase(), s));
    }
    let um = |v: &serde_json::Value| v.as_f64().map_or("—".to_string(), |m| format!("{:.2}", m * 1e6));
    let mut md = String::from("# The experiment sets side by side\n\nLockstep or real time as launched; each set's own report is in its directory.\n\n");
    md.push_str("## Table 3: RMSE of cable displacement per joint\n\nIn µm = the paper's 1e-4 cm (the paper: 7.45 to 54.68 across joints and sets).\n\n| joint |");
    for (name, _) in &sets {
        md.push_str(&format!(" {name} |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(sets.len()));
    md.push('\n');
    let joints = sets.first().and_then(|(_, s)| s["per_joint_rmse_m"].as_array().map(Vec::len)).unwrap_or(0);
    for k in 0..joints {
        md.push_str(&format!("| {} |", k + 1));
        for (_, s) in &sets {
            md.push_str(&format!(" {} |", um(&s["per_joint_rmse_m"][k])));
        }
        md.push('\n');
    }
    md.push_str("| worst cable |");
    for (_, s) in &sets {
        md.push_str(&format!(" {} |", um(&s["max_cable_rmse_m"])));
    }
    md.push_str("\n\n## Table 4 and the true end-effector error\n\n| | load | peak EE speed | peak EE acceleration | tracking error (% of cable length) | EE error truth vs desired, RMS / max | tensions | grasp |\n|---|---|---|---|---|---|---|---|\n");
    for (name, s) in &sets {
        let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
        let least = s["tension_min_n"]
            .as_array()
            .map_or(f64::NAN, |v| v.iter().filter_map(|x| x.as_f64()).fold(f64::INFINITY, f64::min));
        let most =
            s["tension_max_n"].as_array().map_or(f64::NAN, |v| v.iter().filter_map(|x| x.as_f64()).fold(0.0, f64::max));
        let grasp = match (s["object_grasped_at_end"].as_bool(), s["object_lifted_out"].as_bool()) {
            (Some(held), Some(out)) => {
                format!("{}, {}", if held { "held" } else { "not held" }, if out { "lifted out" } else { "not out" })
            }
            _ => "—".into(),
        };
        md.push_str(&format!(
            "| {name} | {:.1} kg | {:.3} m/s | {:.2} m/s² | {:.4} % | {:.1} / {:.1} µm | {least:.0}–{most:.0} N | {grasp} |\n",
            f("load_kg"),
            f("peak_ee_speed_m_s"),
            f("peak_ee_accel_m_s2"),
            f("tracking_error_percent_of_cable_length"),
            f("ee_error_truth_rms_m") * 1e6,
            f("ee_error_truth_max_m") * 1e6,
        ));
    }
    md.push_str(
        "| paper, this CDHRM | 0.5 kg | ≤ 0.086 m/s | ≤ 0.43 m/s² | ≤ 0.011 % (cable length) | — | — | grasped |\n",
    );
    md.push_str("| paper [50] | 2.5 kg | ≥ 0.25 m/s | ≥ 0.05 m/s² | ≤ 10 % (cable tension) | | | |\n");
    md.push_str("| paper [51] | 0.5 kg | ≤ 0.016 m/s | — | ≤ 2 % (end trajectory) | | | |\n");
    if let (Some((_, s1)), Some((_, s2))) =
        (sets.iter().find(|(n, _)| n == "SET1"), sets.iter().find(|(n, _)| n == "SET2"))
    {
        let ratio =
            s2["max_cable_rmse_m"].as_f64().unwrap_or(f64::NAN) / s1["max_cable_rmse_m"].as_f64().unwrap_or(f64::NAN);
        md.push_str(&format!("\nSET2 / SET1 worst cable RMSE: {ratio:.2} (target ≤ 1.5: the load has little effect on the slider loop).\n"));
    }
    std::fs::write(out, md).map_err(|e| format!("{}: {e}", out.display()))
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
            counts: vec![0; CABLES].into(),
            displacement: vec![0.0; CABLES].into(),
            drive_enabled: vec![1; CABLES].into(),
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
