//! `cdhrm-planner`: plans a task, checks the whole trajectory, then streams TaskSetpoints
//! ahead of the clock (`cdhrm_planner::process::PlannerProcess` in the node runtime).
//! `--check` and `--preview` plan and check without connecting to anything. Exit codes:
//! 0 done, 2 bad config or arguments, 3 (`Exit::Refused`) trajectory refused, 1 failure.

use cdhrm_kinematics::Chain;
use cdhrm_planner::preview;
use cdhrm_planner::process::PlannerProcess;
use cdhrm_planner::task::{parse_point, plan, Task};
use cdhrm_runtime::{init_logging, RunArgs, Scheduling};
use cdhrm_shared::{Exit, ProcessKind};
use clap::Parser;
use nalgebra::Vector3;
use std::path::PathBuf;
use std::process::ExitCode;
use tracing::{error, info};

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
    let streaming = |rt: &mut cdhrm_runtime::Runtime| PlannerProcess::start(rt, &chain, &task);
    cdhrm_runtime::run_with_config(ProcessKind::Planner, &args.run, config, Scheduling::default(), streaming)
}
