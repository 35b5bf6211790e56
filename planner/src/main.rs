//! `cdhrm-planner`: plans a task, checks the whole trajectory, then streams TaskSetpoints
//! ahead of the clock, each stamped with the tick it is for. `--check` and `--preview`
//! plan and check without connecting to anything.

use cdhrm_kinematics::Chain;
use cdhrm_planner::preview;
use cdhrm_planner::scene::SceneReport;
use cdhrm_planner::trajectory::{
    arc_segments, board_segments, bowed_approach, check, check_cable_motion, grasp_segments, time_scale,
    waypoint_segments, CableMotion, CheckReport, Segment, Trajectory, APPROACH_BOWS_M,
};
use cdhrm_runtime::{init_logging, HealthReporter, RunArgs};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Error, Inbox, Outbox};
use cdhrm_shared::Exit;
use cdhrm_shared::{Config, PoseEstimate, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint};
use clap::{Parser, Subcommand};
use nalgebra::Vector3;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

#[derive(Parser)]
#[command(name = "cdhrm-planner", version, about = "Plans, checks and streams task trajectories")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Only plan and check; print the check as JSON and exit (0 = accepted).
    #[arg(long)]
    check: bool,
    /// Write the planned path (plan.csv, plan.svg) into DIR and exit; runs nothing.
    #[arg(long, value_name = "DIR")]
    preview: Option<PathBuf>,
    /// Start point x,y,z (m) for --check/--preview; default: the straight arm's tip.
    #[arg(long, allow_hyphen_values = true)]
    from: Option<String>,
    #[command(subcommand)]
    task: Option<Task>,
}

#[derive(Subcommand, Clone)]
enum Task {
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
}

// The planner exits 0 done, 2 bad config or arguments, 3 (`Exit::Refused`) trajectory
// refused, 1 runtime failure.

/// How long the planner waits for the first pose estimate.
const POSE_WAIT: Duration = Duration::from_secs(10);
/// Without a sample for this long the planner asks whether hal-sim's node is alive.
const CLOCK_SILENT: Duration = Duration::from_secs(1);

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let mut config = match args.run.load_config() {
        Ok(c) => c,
        Err(e) => {
            error!("{e}");
            return ExitCode::from(2);
        }
    };
    let task = args.task.clone().unwrap_or(Task::Write { text: None });
    if let Task::Write { text: Some(t) } = &task {
        config.board.text = t.clone();
        if let Err(e) = config.clone().validated() {
            error!("{e}");
            return ExitCode::from(2);
        }
    }
    let chain = Chain::new(&config.arm);
    if matches!(task, Task::Write { .. }) {
        match cdhrm_planner::place_board(&config, &chain) {
            Ok(board) => {
                if config.board.auto_place {
                    info!(
                        distance_m = board.distance_m,
                        letter_height_m = board.letter_height_m,
                        "board placed from the arm's workspace"
                    );
                }
                config.board = board;
            }
            Err(e) => {
                error!("refused: {e}");
                return ExitCode::from(Exit::Refused);
            }
        }
    }
    let offline = args.check || args.preview.is_some();
    let start = match (&args.from, offline) {
        (Some(text), _) => match parse_point("--from", text) {
            Ok(p) => p,
            Err(e) => {
                error!("{e}");
                return ExitCode::from(2);
            }
        },
        (None, true) => chain.forward(&vec![0.0; chain.angle_count()]).position,
        (None, false) => Vector3::zeros(), // taken from the pose estimate once connected
    };
    if offline {
        let traj = match plan(&task, &config, &chain, start) {
            Ok(t) => t,
            Err(code) => return code,
        };
        if let Some(dir) = &args.preview {
            if let Err(e) = preview::write(&traj, dir) {
                error!("{e}");
                return ExitCode::from(1);
            }
            info!("preview written to {}", dir.display());
        }
        return ExitCode::SUCCESS;
    }
    match stream(&args, &config, &chain, &task) {
        Ok(code) => code,
        Err(e) => {
            error!("planner failed: {e}");
            ExitCode::from(1)
        }
    }
}

fn parse_point(field: &str, text: &str) -> Result<Vector3<f64>, String> {
    let v: Vec<f64> = text
        .split(',')
        .enumerate()
        .map(|(i, s)| s.trim().parse::<f64>().map_err(|_| format!("{field}[{i}] = '{}' is not a number", s.trim())))
        .collect::<Result<_, _>>()?;
    if v.len() != 3 {
        return Err(format!("{field} has {} values, expected 3", v.len()));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("{field}[{i}] = {} is not finite", v[i]));
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

fn segments(task: &Task, config: &Config, start: Vector3<f64>) -> Result<Vec<Segment>, String> {
    match task {
        Task::Write { .. } => board_segments(&config.board, start),
        Task::Line { to } => Ok(vec![Segment::line(start, parse_point("--to", to)?, true)]),
        Task::Arc { center, radius, start_deg, sweep_deg } => {
            arc_segments(start, parse_point("--center", center)?, *radius, *start_deg, *sweep_deg)
        }
        Task::Waypoints { file } => waypoint_segments(file, start),
        Task::Grasp if !config.gripper.present => Err("grasp: gripper.present = false, the arm has no gripper".into()),
        Task::Grasp => Ok(grasp_segments(&config.gripper, start)),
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
fn checked(segs: &[Segment], config: &Config, chain: &Chain) -> Result<Checked, String> {
    let traj = time_scale(segs, &config.planner, config.clock.period_s());
    let report = check(&traj, &config.planner, chain)?;
    let scene = cdhrm_planner::scene::check_scene(&traj, &report.angles, config, chain)?;
    // No cable faster than the solver's rate limit (accelerations are reported).
    let motion = check_cable_motion(&traj, &report.angles, chain, config.hardware.cable_rate_limit_m_s())?;
    Ok(Checked { traj, report, scene, motion })
}

/// Plan and check; on refusal log why and return the exit code. A refused plan is tried
/// again with its first move bowed out of its plane (see [`bowed_approach`]); the
/// first refusal is the one reported if none passes.
fn plan(task: &Task, config: &Config, chain: &Chain, start: Vector3<f64>) -> Result<Trajectory, ExitCode> {
    let refuse = |e: String| {
        error!("refused: {e}");
        ExitCode::from(Exit::Refused)
    };
    let segs = segments(task, config, start).map_err(refuse)?;
    let Checked { traj, report, scene, motion } = match checked(&segs, config, chain) {
        Ok(c) => c,
        Err(first_refusal) => APPROACH_BOWS_M
            .iter()
            .find_map(|&bow| {
                let bowed = bowed_approach(&segs, bow)?;
                let c = checked(&bowed, config, chain).ok()?;
                info!(
                    bow_m = bow,
                    "the straight first move was refused ({first_refusal}); bowed out of its plane it passes"
                );
                Some(c)
            })
            .ok_or_else(|| refuse(first_refusal))?,
    };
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
            "peak_drag_tension_n": scene.peak_drag_tension_n,
            "least_buckling_margin": scene.least_buckling_margin,
            "warnings": scene.warnings,
        })
    );
    Ok(traj)
}

fn stream(args: &Args, config: &Config, chain: &Chain, task: &Task) -> Result<ExitCode, Error> {
    let domain = &args.run.domain;
    let node = node(domain, ProcessKind::Planner.name())?;
    // Woken every few ticks (sparse): with 100 ticks of lead it tops up the stream in
    // batches, and a wake-up per tick would take a core from the control loop.
    let feedback_in = Inbox::<SensorFeedback>::sparse(&node, domain, Topic::SensorFeedback)?;
    let pose_in = Inbox::<PoseEstimate>::new(&node, domain, Topic::PoseEstimate)?;
    let task_out = Outbox::<TaskSetpoint>::new(&node, domain, Topic::TaskSetpoint)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::Planner)?;
    health.publish(ProcessState::Starting, 0)?;

    // Start where the arm is: the pose estimated from its measured cables.
    let deadline = Instant::now() + POSE_WAIT;
    let start = loop {
        let mut newest = None;
        while let Some(p) = pose_in.try_recv()? {
            newest = Some(p);
        }
        if let Some(p) = newest {
            break Vector3::from(p.position);
        }
        if Instant::now() >= deadline || !keep_running(&node) {
            error!("no pose estimate within {POSE_WAIT:?}: is the kinematics process running?");
            return Ok(ExitCode::from(1));
        }
        pose_in.wait(Duration::from_millis(100))?;
    };
    let traj = match plan(task, config, chain, start) {
        Ok(t) => t,
        Err(code) => return Ok(code),
    };
    health.publish(ProcessState::Ready, 0)?;
    info!(
        samples = traj.samples.len(),
        duration_s = traj.samples.len() as f64 * traj.dt,
        start_m = ?[start.x, start.y, start.z],
        "trajectory accepted; streaming"
    );

    let lead = config.planner.lead_ticks;
    let total = traj.samples.len() as u64;
    let mut first_tick: Option<u64> = None;
    let mut sent: u64 = 0;
    let mut last_feedback = Instant::now();
    while keep_running(&node) {
        feedback_in.wait(Duration::from_millis(100))?;
        if last_feedback.elapsed() > CLOCK_SILENT
            && !cdhrm_shared::transport::process_alive(domain, ProcessKind::HalSim.name())
        {
            // The clock is gone for good (its node is dead, not just slow): nothing to
            // stream against.
            error!(sent, "hal-sim is dead (its node is gone): stopping the stream");
            return Ok(ExitCode::from(1));
        }
        let mut now_tick = None;
        while let Some(fb) = feedback_in.try_recv()? {
            // A malformed sample must not move the stream's clock.
            let cables = config.arm.cables();
            if fb.is_well_formed(cables) {
                now_tick = Some(now_tick.map_or(fb.tick, |t: u64| t.max(fb.tick)));
            }
        }
        let Some(now) = now_tick else { continue };
        last_feedback = Instant::now();
        let first = *first_tick.get_or_insert(now + 1);
        while sent < total && first + sent <= now + lead {
            let s = &traj.samples[sent as usize];
            let sp = TaskSetpoint {
                tick: first + sent,
                planner_published_ns: monotonic_ns(),
                position: s.position.into(),
                velocity: s.velocity.into(),
                direction: [0.0; 3],
                has_direction: 0,
                tool_down: u8::from(s.tool_down),
                last: u8::from(sent + 1 == total),
                // With a gripper, the tool is the gripper: closed while the tool is down.
                gripper: u8::from(config.gripper.present && s.tool_down),
                _pad: [0; 4],
                sequence: sent,
            };
            task_out.send(&sp)?;
            sent += 1;
            health.sample.cycles = sent;
        }
        if sent.is_multiple_of(1000) || sent == total {
            health.publish(ProcessState::Running, now)?;
        }
        // Done once the clock has passed the last setpoint's tick.
        if sent == total && now > first + total {
            health.publish(ProcessState::Stopping, now)?;
            info!(setpoints = total, first_tick = first, "trajectory complete");
            return Ok(ExitCode::SUCCESS);
        }
    }
    info!(sent, "planner interrupted");
    Ok(ExitCode::from(130))
}
