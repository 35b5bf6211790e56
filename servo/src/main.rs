//! `cdhrm-servo`: the 3N-channel PID cable servo process. Its loop is
//! `cdhrm_servo::process::ServoProcess` in the node runtime; its per-tick logic is
//! `cdhrm_servo::Servo`.

use cdhrm_runtime::{RunArgs, Scheduling};
use cdhrm_servo::process::ServoProcess;
use cdhrm_shared::ProcessKind;
use clap::Parser;
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

#[derive(Parser)]
#[command(name = "cdhrm-servo", version, about = "3N-channel PID cable servo (eq. 8)")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Re-arm an expired DAQ watchdog: this servo was started to take over after one
    /// (the launcher passes it only once hal-sim has confirmed the expiry).
    #[arg(long)]
    rearm: bool,
    /// Try SCHED_FIFO at this priority (real-time mode).
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Pin to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let scheduling = Scheduling { priority: args.rt_priority, cpu: args.cpu };
    cdhrm_runtime::run(ProcessKind::Servo, &args.run, scheduling, |rt| ServoProcess::new(rt, args.rearm))
}
