//! `cdhrm-planner`: plans a task, checks the whole trajectory, then streams TaskSetpoints
//! ahead of the clock (`cdhrm_planner::process::PlannerProcess` in the node runtime).
//! `--check` and `--preview` plan and check without connecting to anything. Exit codes:
//! 0 done, 2 bad config or arguments, 3 (`Exit::Refused`) trajectory refused, 1 failure.

use cdhrm_planner::process::PlannerProcess;
use cdhrm_planner::task::{check_offline, task_config, Task};
use cdhrm_runtime::{init_logging, RunArgs, Scheduling};
use cdhrm_shared::{Exit, ProcessKind};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use tracing::error;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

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
    /// Record the stream here when it starts (its first tick and the start position); a
    /// planner started with the file present (a restart) plans the same trajectory from
    /// the recorded start and resumes it at the clock's tick instead of starting over.
    #[arg(long, value_name = "FILE")]
    stream_state: Option<PathBuf>,
    #[command(subcommand)]
    task: Option<Task>,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let task = args.task.clone().unwrap_or(Task::Write { text: None });
    let config = match args
        .run
        .load_config()
        .map_err(|e| (e.to_string(), Exit::BadConfig))
        .and_then(|c| task_config(c, &task))
    {
        Ok(c) => c,
        Err((e, code)) => {
            error!("{e}");
            return code.into();
        }
    };
    let chain = cdhrm_kinematics::as_built::controller_chain(&config);
    if args.check || args.preview.is_some() {
        return check_offline(&task, &config, &chain, args.from.as_deref(), args.preview.as_deref());
    }
    let state = args.stream_state.as_deref();
    let streaming = |rt: &mut cdhrm_runtime::Runtime| PlannerProcess::start(rt, &chain, &task, state);
    cdhrm_runtime::run_with_config(ProcessKind::Planner, &args.run, config, Scheduling::default(), streaming)
}
