//! `cdhrm-record`: records every topic of a run into a checksummed log
//! (`cdhrm_recorder::process::RecorderProcess` in the node runtime).

use cdhrm_recorder::process::RecorderProcess;
use cdhrm_runtime::{RunArgs, Scheduling};
use cdhrm_shared::ProcessKind;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "cdhrm-record", version, about = "Records every topic of a run into a checksummed log")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Log file to write.
    #[arg(long)]
    out: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    cdhrm_runtime::run(ProcessKind::Recorder, &args.run, Scheduling::default(), |rt| {
        RecorderProcess::new(rt, &args.out)
    })
}
