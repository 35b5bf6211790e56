//! The launcher's options: what to run, where, and which faults to inject.

use crate::scenario::Scenario;
use cdhrm_shared::{Exit, ProcessKind};
use clap::Parser;
use std::path::PathBuf;

#[derive(Parser, Clone)]
#[command(
    name = "cdhrm-launch",
    version,
    about = "Run a task on the (simulated) arm and report it",
    after_help = format!("Exit codes:\n{}", Exit::table())
)]
pub struct LaunchArgs {
    /// Configuration TOML (default: the prototype writing "ZJU").
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Lockstep: deterministic and as fast as the machine allows.
    #[arg(long)]
    pub lockstep: bool,
    /// Text to write (overrides board.text).
    #[arg(long)]
    pub text: Option<String>,
    /// Run waypoints from this CSV/TOML file instead of writing.
    #[arg(long)]
    pub waypoints: Option<PathBuf>,
    /// One of the paper's experiments (on top of --config): board (in air), set1 (in
    /// water), set2 (in water, 500 g load), set3 (grasp from the container), or all four
    /// one after the other with a side-by-side report.
    #[arg(long, value_enum)]
    pub scenario: Option<Scenario>,
    /// Service-name domain (default: unique per launch).
    #[arg(long)]
    pub domain: Option<String>,
    /// Directory that receives runs/<id>/.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Run id (default: UTC time and pid).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Where the cdhrm binaries are (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Real time: SCHED_FIFO priority for servo and hal-sim, where permitted.
    #[arg(long, default_value_t = 80)]
    pub rt_priority: i32,
    /// Inject a process fault: `kill:PROCESS@TICK` (SIGKILL) or `stop:PROCESS@TICK+MS`
    /// (SIGSTOP, SIGCONT MS later). Repeatable.
    #[arg(long, value_parser = parse_injection)]
    pub inject: Vec<Injection>,
    /// Inject a simulated hardware fault, passed to hal-sim: KIND:CABLE@TICK with KIND
    /// encoder-stuck, encoder-jump, motor-stall, drive-fault or cable-break; or
    /// clock-stall@TICK+MS (the DAQ's sample clock stops for MS ms). Repeatable.
    #[arg(long)]
    pub hw_fault: Vec<String>,
    /// Real time: how the servo and hal-sim wait for their next sample.
    #[arg(long, value_enum, default_value_t = cdhrm_shared::transport::Wakeup::Event)]
    pub wakeup: cdhrm_shared::transport::Wakeup,
    /// Planning load (latency benchmarks): extra cold IK solves per task point in the
    /// kinematics process.
    #[arg(long, default_value_t = 0)]
    pub planning_load: u32,
}

#[derive(Debug, Clone)]
pub struct Injection {
    pub target: String,
    pub tick: u64,
    pub stop_ms: Option<u64>,
}

pub fn parse_injection(text: &str) -> Result<Injection, String> {
    let bad = || format!("--inject = '{text}': expected kill:PROCESS@TICK or stop:PROCESS@TICK+MS");
    let (action, rest) = text.split_once(':').ok_or_else(bad)?;
    let (target, when) = rest.split_once('@').ok_or_else(bad)?;
    if ProcessKind::from_name(target).is_none() {
        return Err(format!("--inject = '{text}': no process '{target}'"));
    }
    let (tick, stop_ms) = match action {
        "kill" => (when.parse().map_err(|_| bad())?, None),
        "stop" => {
            let (t, ms) = when.split_once('+').ok_or_else(bad)?;
            (t.parse().map_err(|_| bad())?, Some(ms.parse().map_err(|_| bad())?))
        }
        _ => return Err(bad()),
    };
    Ok(Injection { target: target.to_string(), tick, stop_ms })
}
