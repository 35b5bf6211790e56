//! `cdhrm-kinematics`: the IK/cable-solver process of the pipeline (`serve`, in the node
//! runtime) and the offline kinematics tools (fk, ik, estimate, workspace: JSON out, SI
//! units). Every bad input exits non-zero naming the field and the value.

mod offline;
mod serve;
mod tip_loop;
mod workspace;

use clap::Parser;
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

fn main() -> ExitCode {
    let cli = offline::Cli::parse();
    match offline::run(cli) {
        Ok(code) => code,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::from(2)
        }
    }
}
