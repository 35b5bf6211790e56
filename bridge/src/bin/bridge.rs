//! `cdhrm-bridge`: carries a run's topics between the operator station's iceoryx2 domain
//! and the arm's base controller's, over Zenoh (see the crate's docs). Runs until
//! SIGINT/SIGTERM. Exit codes: 0 stopped, 2 a bad option or config, or a peer of another
//! build or config (refused), 4 a failure (the session, shared memory).

use cdhrm_bridge::run::{run, BridgeArgs};
use clap::Parser;
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

#[derive(Parser)]
#[command(name = "cdhrm-bridge", version, about = "Carries a run's topics between two hosts over Zenoh")]
struct Args {
    #[command(flatten)]
    bridge: BridgeArgs,
}

fn main() -> ExitCode {
    cdhrm_runtime::init_logging();
    let args = Args::parse();
    // Started by a launcher: stop with it (never outlive supervision).
    cdhrm_runtime::stop_with_supervisor();
    run(&args.bridge).into()
}
