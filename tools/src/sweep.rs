//! `cdhrm-bench sweep`: the whole pipeline (lockstep, through the launcher) on arms other
//! than the prototype and on tasks other than "ZJU": N = 3..16 joints of the prototype's
//! geometry and a slimmer 8-joint arm, each writing two texts on its own board (placed
//! from its workspace), following a circle and a set of lines from waypoint files (sized
//! from the board's letters), the paper's sets on the prototype, and long arms (N = 24..64,
//! with cables stiff enough not to buckle) writing "Z". Per case: exit code,
//! worst cable RMSE, end-effector error (truth vs desired), peak tension and current,
//! real-time factor, hal-sim's truth check. JSON plus a markdown table.

use crate::error::{context, ToolError};
use cdhrm_kinematics::Chain;
use cdhrm_shared::Config;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// One arm of the sweep: a name and the TOML that makes it.
#[derive(Debug, Clone)]
pub struct Arm {
    pub name: String,
    pub toml: String,
}

/// The arms: the prototype's geometry at several N, and an 8-joint arm of other geometry
/// (R = 25 mm, D = 10 mm, H = 80 mm, M = 24, ±0.35 rad).
pub fn arms(joints: &[usize]) -> Vec<Arm> {
    let mut arms: Vec<Arm> =
        joints.iter().map(|n| Arm { name: format!("N{n}"), toml: format!("[arm]\njoints = {n}\n") }).collect();
    arms.push(Arm { name: "slim8".into(), toml: SLIM8.into() });
    arms
}

/// The long arms' motor encoders, lines per turn (84 nm of slider a count).
const LONG_ARM_MOTOR_ENCODER_LINES: u32 = 2048;

/// Long arms of the prototype's geometry, each with cables stiff enough not to buckle
/// (the default 40 kN rope holds N <= 20): 1.1 times what the planner's margin asks at
/// the straight pose (the task's poses ask a few percent more), rounded up to 10 kN.
/// They write "Z" only: a 64-joint arm runs at about real time in lockstep. Their motors
/// carry 2048-line encoders for the servo's Kd speed: with the LM10's difference alone
/// the 64-joint arm's sliders jittered and its pose estimate was 12.9 µm off the truth,
/// with them 7.7 µm (docs/calibration.md).
pub fn long_arms(joints: &[usize]) -> Result<Vec<Arm>, ToolError> {
    joints
        .iter()
        .map(|&n| {
            let mut config = Config::default();
            config.arm = config.arm.with_joints(n);
            let chain = Chain::new(&config.arm);
            let straight = vec![0.0; chain.angle_count()];
            let mut tensions = cdhrm_kinematics::TensionModel::new(&config.mechanics);
            let mut frames = cdhrm_kinematics::Frames::default();
            let s = cdhrm_kinematics::stability::stability(
                &mut tensions,
                &chain,
                &config.mechanics,
                &straight,
                &mut frames,
            )
            .map_err(context(format!("N = {n}")))?;
            let needed = 1.1 * cdhrm_planner::scene::BUCKLING_MARGIN * s.critical_stiffness_n;
            let kn = ((needed / 1e4).ceil() * 10.0).max(40.0);
            Ok(Arm {
                name: format!("N{n}, EA {kn:.0} kN, motor encoders"),
                toml: format!(
                    "[arm]\njoints = {n}\n[mechanics]\ncable_axial_stiffness_n = {:.0}\n\
                     [hardware]\nmotor_encoder_lines = {LONG_ARM_MOTOR_ENCODER_LINES}\n",
                    kn * 1e3
                ),
            })
        })
        .collect()
}

/// The 8-joint arm of other geometry.
pub const SLIM8: &str =
    "[arm]\njoints = 8\ntube_radius_m = 0.025\njoint_offset_m = 0.010\ntube_length_m = 0.080\nholes = 24\n\
[arm.default_limits]\nalpha_min_rad = -0.35\nalpha_max_rad = 0.35\nbeta_min_rad = -0.35\nbeta_max_rad = 0.35\n";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    Zju,
    Hello,
    Z,
    Circle,
    Lines,
    /// A small circle deep inside the reach, entered from the straight pose: the first
    /// move folds the arm in its plane to the end of the planar postures, where it must
    /// turn out of the plane (issue 10's slim8 case, a false cable break before).
    DeepCircle,
    Set1,
    Set2,
    Set3,
}

impl Task {
    pub fn name(self) -> &'static str {
        match self {
            Task::Zju => "write \"ZJU\"",
            Task::Hello => "write \"HELLO\"",
            Task::Z => "write \"Z\"",
            Task::Circle => "circle (waypoints)",
            Task::Lines => "line set (waypoints)",
            Task::DeepCircle => "deep circle (waypoints)",
            Task::Set1 => "SET1",
            Task::Set2 => "SET2 (0.5 kg)",
            Task::Set3 => "SET3 (grasp)",
        }
    }
}

/// What one case measured.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub arm: String,
    pub joints: usize,
    pub task: Task,
    pub exit_code: Option<i32>,
    /// The launcher's last error line when it did not finish.
    pub error: Option<String>,
    pub worst_cable_rmse_m: Option<f64>,
    pub ee_error_truth_rms_m: Option<f64>,
    pub ee_error_truth_max_m: Option<f64>,
    pub peak_tension_n: Option<f64>,
    pub peak_motor_current_a: Option<f64>,
    pub real_time_factor: Option<f64>,
    pub truth_check_failures: Option<u64>,
    pub board_distance_m: Option<f64>,
    pub letter_height_m: Option<f64>,
}

/// A circle of the letters' height in the board plane, centred on the board: 72 points,
/// pen down.
pub fn circle_csv(config: &Config) -> String {
    let b = &config.board;
    let radius = b.letter_height_m / 2.0;
    let mut csv = String::from("x,y,z,tool_down\n");
    for k in 0..=72 {
        let a = std::f64::consts::TAU * k as f64 / 72.0;
        let _ =
            writeln!(csv, "{},{},{},1", b.distance_m, b.center_y_m + radius * a.cos(), b.center_z_m + radius * a.sin());
    }
    csv
}

/// The nearest point to the base on the arm's axis that the arm reaches (folded with
/// every joint near its limits), m: bisection on cold IK solves, to 0.1 mm.
pub fn fold_depth_m(chain: &Chain) -> Result<f64, ToolError> {
    let mut solver = cdhrm_kinematics::IkSolver::new(chain.clone());
    let straight = vec![0.0; chain.angle_count()];
    let (mut unreachable, mut reachable) = (0.0, chain.straight_length());
    while reachable - unreachable > 1e-4 {
        let x = 0.5 * (unreachable + reachable);
        let target = cdhrm_kinematics::IkTarget::position(nalgebra::Vector3::new(x, 0.0, 0.0));
        let solution = solver.solve_or_restart(&target, &straight)?;
        if solution.reachable {
            reachable = x;
        } else {
            unreachable = x;
        }
    }
    Ok(reachable)
}

/// A circle of radius 1/40 of the straight arm's reach, centred on the arm's axis in the
/// plane 4 % of the way from the fold depth to the straight reach (on the 0.8 m slim8:
/// 2 cm at x = 0.55 m, issue 10's case), but no nearer the base than half the reach (the
/// 16-joint arm folds back to 8 cm of its base, where its cables would buckle it: the
/// planner refuses that), pen up to its first point and down around it: 72 points.
pub fn deep_circle_csv(chain: &Chain) -> Result<String, ToolError> {
    let (reach, fold) = (chain.straight_length(), fold_depth_m(chain)?);
    let (x, radius) = ((fold + 0.04 * (reach - fold)).max(0.5 * reach), reach / 40.0);
    let mut csv = String::from("x,y,z,tool_down\n");
    for k in 0..=72 {
        let a = std::f64::consts::TAU * k as f64 / 72.0;
        let _ = writeln!(csv, "{x},{},{},{}", radius * a.cos(), radius * a.sin(), u8::from(k > 0));
    }
    Ok(csv)
}

/// A zigzag of lines across a box of 2 x 1 letter heights on the board, pen down, and
/// back to its start.
pub fn lines_csv(config: &Config) -> String {
    let b = &config.board;
    let (w, h) = (b.letter_height_m, b.letter_height_m / 2.0);
    let points = [(-w, -h), (w, -h), (-w, 0.0), (w, 0.0), (-w, h), (w, h), (-w, -h)];
    let mut csv = String::from("x,y,z,tool_down\n");
    for (y, z) in points {
        let _ = writeln!(csv, "{},{},{},1", b.distance_m, b.center_y_m + y, b.center_z_m + z);
    }
    csv
}

/// Run one case: the arm's config, the task's launcher arguments, the summary.
pub fn run_case(bin_dir: &Path, work: &Path, arm: &Arm, task: Task) -> Result<CaseResult, ToolError> {
    let id: String = format!("{}-{:?}", arm.name, task)
        .to_lowercase()
        .chars()
        .filter_map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                Some(c)
            } else if c == ' ' {
                Some('-')
            } else {
                None
            }
        })
        .collect();
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let config_file = work.join(format!("{id}.toml"));
    std::fs::write(&config_file, &arm.toml)?;
    let config = Config::load(&config_file)?;
    // The board this arm writes on (placed from its workspace): the waypoint tasks are
    // drawn on it too.
    let chain = Chain::new(&config.arm);
    let board = cdhrm_planner::place_board(&config, &chain).ok();
    let mut placed = config.clone();
    if let Some(b) = &board {
        placed.board = b.clone();
    }
    let mut args: Vec<String> = vec!["--config".into(), config_file.display().to_string()];
    match task {
        Task::Zju => args.extend(["--text".into(), "ZJU".into()]),
        Task::Hello => args.extend(["--text".into(), "HELLO".into()]),
        Task::Z => args.extend(["--text".into(), "Z".into()]),
        Task::Circle | Task::Lines | Task::DeepCircle => {
            let file = work.join(format!("{id}.csv"));
            let csv = match task {
                Task::Circle => circle_csv(&placed),
                Task::Lines => lines_csv(&placed),
                _ => deep_circle_csv(&chain)?,
            };
            std::fs::write(&file, csv)?;
            args.extend(["--waypoints".into(), file.display().to_string()]);
        }
        Task::Set1 => args.extend(["--scenario".into(), "set1".into()]),
        Task::Set2 => args.extend(["--scenario".into(), "set2".into()]),
        Task::Set3 => args.extend(["--scenario".into(), "set3".into()]),
    }
    let run_dir = work.join(&id);
    let _ = std::fs::remove_dir_all(&run_dir);
    let out = Command::new(bin_dir.join("cdhrm-launch"))
        .args(["--bin-dir", &bin_dir.display().to_string(), "--runs-dir", &work.display().to_string(), "--run-id", &id])
        .args(["--domain", &format!("sweep-{id}-{}", std::process::id()), "--lockstep"])
        .args(&args)
        .output()
        .map_err(context("cdhrm-launch"))?;
    // A run that stopped before its report has no summary: its figures are absent.
    let summary = cdhrm_report::read_summary(&run_dir).ok();
    prune_bulk(&run_dir);
    let get = |figure: fn(&cdhrm_report::Summary) -> f64| summary.as_ref().map(figure);
    let peak_tension = get(|s| s.tension_max_n.iter().copied().fold(0.0, f64::max));
    let error = (!out.status.success()).then(|| {
        let text = String::from_utf8_lossy(&out.stderr);
        text.lines().rfind(|l| l.contains("ERROR") || l.contains("refused")).unwrap_or("").to_string()
    });
    Ok(CaseResult {
        arm: arm.name.clone(),
        joints: config.arm.joints,
        task,
        exit_code: out.status.code(),
        error,
        worst_cable_rmse_m: get(|s| s.max_cable_rmse_m),
        ee_error_truth_rms_m: get(|s| s.ee_error_truth_rms_m),
        ee_error_truth_max_m: get(|s| s.ee_error_truth_max_m),
        peak_tension_n: peak_tension,
        peak_motor_current_a: get(|s| s.peak_motor_current_a),
        real_time_factor: get(|s| s.real_time_factor),
        truth_check_failures: summary.as_ref().map(|s| s.truth_check_failures),
        board_distance_m: board.as_ref().map(|b| b.distance_m),
        letter_height_m: board.as_ref().map(|b| b.letter_height_m),
    })
}

/// Remove a finished case's run log and channel CSV (0.1-1 GB a case; the sweep's 39
/// filled tens of GB), keeping its summary, report, plots, config and process logs.
pub fn prune_bulk(run_dir: &Path) {
    let Ok(entries) = std::fs::read_dir(run_dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == "channels.csv" || (name.starts_with("log") && name.ends_with(".bin")) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The tasks of one arm: the two texts, the circle and the lines everywhere; the paper's
/// sets on the prototype (their scene is the prototype's container).
pub fn tasks(arm: &Arm) -> Vec<Task> {
    if arm.name.contains("EA") {
        return vec![Task::Z];
    }
    let mut t = vec![Task::Zju, Task::Hello, Task::Circle, Task::Lines, Task::DeepCircle];
    if arm.name == "N5" {
        t.extend([Task::Set1, Task::Set2, Task::Set3]);
    }
    t
}

pub fn markdown(results: &[CaseResult]) -> String {
    let mut md = String::from(
        "| arm | N | task | exit | worst cable RMSE | EE error truth vs desired, RMS / max | peak tension | peak current | real-time factor | truth check failures |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let um = |v: Option<f64>| v.map_or("—".into(), |x| format!("{:.2} µm", x * 1e6));
    for r in results {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} / {} | {} | {} | {} | {} |",
            r.arm,
            r.joints,
            r.task.name(),
            r.exit_code.map_or("signal".into(), |c| c.to_string()),
            um(r.worst_cable_rmse_m),
            um(r.ee_error_truth_rms_m),
            um(r.ee_error_truth_max_m),
            r.peak_tension_n.map_or("—".into(), |t| format!("{t:.0} N")),
            r.peak_motor_current_a.map_or("—".into(), |a| format!("{a:.2} A")),
            r.real_time_factor.map_or("—".into(), |f| format!("{f:.1}x")),
            r.truth_check_failures.map_or("—".into(), |n| n.to_string()),
        );
    }
    md
}

/// Every case of the arms (`joints` of the prototype's geometry, the slim 8-joint arm and
/// the `long` arms with their stiffer cables) x their tasks (only those in `only`, when
/// given); writes `json` and the markdown beside it.
pub fn sweep(
    bin_dir: &Path,
    joints: &[usize],
    long: &[usize],
    only: &[Task],
    json: &PathBuf,
) -> Result<Vec<CaseResult>, ToolError> {
    let work = json.with_extension("runs");
    let cases: Vec<_> = arms(joints)
        .into_iter()
        .chain(long_arms(long)?)
        .flat_map(|arm| tasks(&arm).into_iter().map(move |task| (arm.clone(), task)))
        .filter(|(_, task)| only.is_empty() || only.contains(task))
        .collect();
    let mut steps = cdhrm_launcher::progress::Steps::new("sweep case", cases.len());
    let mut results = Vec::new();
    for (arm, task) in cases {
        steps.begin(&format!("{} {}", arm.name, task.name()));
        let r = run_case(bin_dir, &work, &arm, task)?;
        steps.end(&format!(
            "{} {}: exit {:?}, worst cable RMSE {}",
            arm.name,
            task.name(),
            r.exit_code,
            r.worst_cable_rmse_m.map_or("—".into(), |v| format!("{:.2} µm", v * 1e6))
        ));
        results.push(r);
    }
    steps.finish();
    let md = markdown(&results);
    std::fs::write(json, serde_json::to_string_pretty(&results)?).map_err(context(json.display()))?;
    std::fs::write(json.with_extension("md"), &md)?;
    print!("{md}");
    Ok(results)
}
