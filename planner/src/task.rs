//! A task as the planner takes it (board writing, a line, an arc, waypoints, a grasp),
//! turned into path segments, time-scaled and checked whole: `plan` gives the trajectory
//! or the exit code of its refusal.

use crate::scene::SceneReport;
use crate::trajectory::{
    arc_segments, board_segments, bowed_approach, check, check_cable_motion, grasp_segments, time_scale,
    waypoint_segments, CableMotion, CheckReport, Segment, Trajectory, APPROACH_BOWS_M,
};
use cdhrm_kinematics::Chain;
use cdhrm_shared::{Config, Exit};
use clap::Subcommand;
use nalgebra::Vector3;
use std::path::PathBuf;
use std::process::ExitCode;
use tracing::{error, info, warn};

#[derive(Subcommand, Clone)]
pub enum Task {
    /// Write text on the board (default: board.text of the config).
    Write {
        #[arg(long)]
        text: Option<String>,
    },
    /// A straight line to a point.
    Line {
        #[arg(long, allow_hyphen_values = true)]
        to: String,
    },
    /// A circle arc in the plane x = center.x.
    Arc {
        #[arg(long, allow_hyphen_values = true)]
        center: String,
        #[arg(long)]
        radius: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        start_deg: f64,
        #[arg(long, default_value_t = 360.0, allow_hyphen_values = true)]
        sweep_deg: f64,
    },
    /// Through the waypoints of a CSV or TOML file.
    Waypoints { file: PathBuf },
    /// Pick the configured object up and lift it out (SET3; needs gripper.present).
    Grasp,
    /// The calibration's excitation: tip waypoints over the arm's reach, as many as
    /// make the calibration's parameters observable (see `excitation`).
    Calibration,
    /// Follow-the-leader on the insertion stage: the stage advances until the tip reaches
    /// the end of `insertion.path_m`, every joint centre on the tip's path.
    Follow,
}

/// The config the task runs with: its text on the board (validated), and for a writing
/// task the board placed from the arm's reach. A bad value is `BadConfig`, a board the
/// arm cannot write on `Refused`.
pub fn task_config(mut config: Config, task: &Task) -> Result<Config, (String, Exit)> {
    if let Task::Write { text: Some(t) } = task {
        config.board.text = t.clone();
        config = config.validated().map_err(|e| (e.to_string(), Exit::BadConfig))?;
    }
    if matches!(task, Task::Write { .. }) {
        let board = crate::place_board(&config, &Chain::new(&config.arm))
            .map_err(|e| (format!("refused: {e}"), Exit::Refused))?;
        if config.board.auto_place {
            info!(
                distance_m = board.distance_m,
                letter_height_m = board.letter_height_m,
                "board placed from the arm's workspace"
            );
        }
        config.board = board;
    }
    Ok(config)
}

/// `--check` / `--preview`: plan from `from` (default: the straight arm's tip) and check,
/// printing the check as JSON; with `preview`, write the planned path there. Connects to
/// nothing.
pub fn check_offline(
    task: &Task,
    config: &Config,
    chain: &Chain,
    from: Option<&str>,
    preview: Option<&std::path::Path>,
) -> ExitCode {
    let start = match from.map(|text| parse_point("--from", text)) {
        Some(Ok(p)) => p,
        Some(Err(e)) => {
            error!("{e}");
            return Exit::BadConfig.into();
        }
        None => chain.forward(&vec![0.0; chain.angle_count()]).position,
    };
    let traj = match plan(task, config, chain, start) {
        Ok(p) => p.traj,
        Err(code) => return code,
    };
    if let Some(dir) = preview {
        if let Err(e) = crate::preview::write(&traj, dir) {
            error!("{e}");
            return ExitCode::from(1);
        }
        info!("preview written to {}", dir.display());
    }
    ExitCode::SUCCESS
}

pub fn parse_point(field: &str, text: &str) -> Result<Vector3<f64>, crate::PlanError> {
    let v: Vec<f64> = text
        .split(',')
        .enumerate()
        .map(|(i, s)| s.trim().parse::<f64>().map_err(|_| format!("{field}[{i}] = '{}' is not a number", s.trim())))
        .collect::<Result<_, _>>()?;
    if v.len() != 3 {
        return Err(format!("{field} has {} values, expected 3", v.len()).into());
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("{field}[{i}] = {} is not finite", v[i]).into());
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

fn segments(task: &Task, config: &Config, start: Vector3<f64>) -> Result<Vec<Segment>, crate::PlanError> {
    match task {
        Task::Write { .. } => board_segments(&config.board, start),
        Task::Line { to } => Ok(vec![Segment::line(start, parse_point("--to", to)?, true)]),
        Task::Arc { center, radius, start_deg, sweep_deg } => {
            arc_segments(start, parse_point("--center", center)?, *radius, *start_deg, *sweep_deg)
        }
        Task::Waypoints { file } => waypoint_segments(file, start),
        Task::Grasp if !config.gripper.present => {
            Err(String::from("grasp: gripper.present = false, the arm has no gripper").into())
        }
        Task::Grasp => Ok(grasp_segments(&config.gripper, start)),
        Task::Calibration => crate::excitation::excitation_segments(config, start),
        // Planned whole by `follow::follow_trajectory` (see `plan`), never as segments.
        Task::Follow => Err(String::from("follow: a follow-the-leader task has no tip segments").into()),
    }
}

/// A trajectory with everything its checks found.
struct Checked {
    traj: Trajectory,
    report: CheckReport,
    scene: SceneReport,
    motion: CableMotion,
}

/// Time-scale `segs` and run every check on the result.
fn checked(segs: &[Segment], config: &Config, chain: &Chain) -> Result<Checked, crate::PlanError> {
    let traj = time_scale(segs, &config.planner, config.clock.period_s());
    let report = check(&traj, config, chain)?;
    let scene = crate::scene::check_scene(&traj, &report.angles, config, chain)?;
    // No cable faster than the solver's rate limit (accelerations are reported).
    let motion = check_cable_motion(&traj, &report.angles, chain, config.hardware.cable_rate_limit_m_s())?;
    Ok(Checked { traj, report, scene, motion })
}

fn refuse(e: crate::PlanError) -> ExitCode {
    error!("refused: {e}");
    ExitCode::from(Exit::Refused)
}

/// An accepted trajectory and how its first move was bowed out of its plane (None:
/// straight), which [`replan`] needs to plan it again.
pub struct Plan {
    pub traj: Trajectory,
    pub bow_m: Option<f64>,
}

/// Plan and check; on refusal log why and return the exit code. A refused plan is tried
/// again with its first move bowed out of its plane (see [`bowed_approach`]); the
/// first refusal is the one reported if none passes.
pub fn plan(task: &Task, config: &Config, chain: &Chain, start: Vector3<f64>) -> Result<Plan, ExitCode> {
    if matches!(task, Task::Follow) {
        let c = followed(config, chain).map_err(refuse)?;
        accepted(&c);
        return Ok(Plan { traj: c.traj, bow_m: None });
    }
    let segs = segments(task, config, start).map_err(refuse)?;
    let (c, bow_m) = match checked(&segs, config, chain) {
        Ok(c) => (c, None),
        Err(first_refusal) => APPROACH_BOWS_M
            .iter()
            .find_map(|&bow| {
                let bowed = bowed_approach(&segs, bow)?;
                let c = checked(&bowed, config, chain).ok()?;
                info!(
                    bow_m = bow,
                    "the straight first move was refused ({first_refusal}); bowed out of its plane it passes"
                );
                Some((c, Some(bow)))
            })
            .ok_or_else(|| refuse(first_refusal))?,
    };
    accepted(&c);
    Ok(Plan { traj: c.traj, bow_m })
}

/// A follow-the-leader trajectory with every check but the IK's (its postures are exact).
fn followed(config: &Config, chain: &Chain) -> Result<Checked, crate::PlanError> {
    let f = crate::follow::follow_trajectory(config, chain)?;
    let report = crate::follow::report(&f);
    let scene = crate::scene::check_scene(&f.traj, &report.angles, config, chain)?;
    let motion = check_cable_motion(&f.traj, &report.angles, chain, config.hardware.cable_rate_limit_m_s())?;
    Ok(Checked { traj: f.traj, report, scene, motion })
}

/// Say what the checks of an accepted trajectory found: warnings to the log, the
/// summary as JSON on stdout.
fn accepted(c: &Checked) {
    let Checked { traj, report, scene, motion } = c;
    for w in &scene.warnings {
        warn!("{w}");
    }
    println!(
        "{}",
        serde_json::json!({
            "accepted": true,
            "samples": traj.samples.len(),
            "duration_s": report.duration_s,
            "peak_speed_m_s": report.peak_speed_m_s,
            "peak_accel_m_s2": report.peak_accel_m_s2,
            "worst_ik_error_m": report.worst_ik_error_m,
            "ik_restarts": report.ik_restarts,
            "cable_motion": motion,
            "peak_tension_n": scene.peak_tension_n,
            "peak_tension_cable": scene.peak_tension_cable,
            "least_tension_n": scene.least_tension_n,
            "peak_pull_current_a": scene.peak_pull_current_a,
            "least_wall_clearance_m": scene.least_wall_clearance_m,
            "least_obstacle_clearance": scene.least_obstacle_clearance,
            "peak_drag_tension_n": scene.peak_drag_tension_n,
            "least_buckling_margin": scene.least_buckling_margin,
            "warnings": scene.warnings,
        })
    );
}

/// The trajectory [`plan`] accepted for the same task, config and start, with its bow,
/// planned again without its checks: a restarted planner resumes its predecessor's
/// stream, and must be ready within the stream's lead (the checks cost tens of ms on a
/// short task, seconds on a long one). Planning is deterministic, and the caller checks
/// the length against the record.
pub fn replan(task: &Task, config: &Config, start: Vector3<f64>, bow_m: Option<f64>) -> Result<Trajectory, ExitCode> {
    if matches!(task, Task::Follow) {
        let chain = Chain::new(&config.arm);
        return crate::follow::follow_trajectory(config, &chain).map(|f| f.traj).map_err(refuse);
    }
    let mut segs = segments(task, config, start).map_err(refuse)?;
    if let Some(bow) = bow_m {
        segs = bowed_approach(&segs, bow)
            .ok_or_else(|| refuse(format!("the recorded stream's bow {bow} m does not fit this task").into()))?;
    }
    Ok(time_scale(&segs, &config.planner, config.clock.period_s()))
}
