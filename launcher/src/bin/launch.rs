//! `cdhrm-launch`: runs one task on the arm and reports it (`cdhrm_launcher`).

use cdhrm_launcher::args::LaunchArgs;
use cdhrm_launcher::scenario::Scenario;
use cdhrm_launcher::{run, run_all};
use cdhrm_runtime::init_logging;
use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    init_logging();
    let args = LaunchArgs::parse();
    if args.scenario == Some(Scenario::All) {
        return run_all(&args).into();
    }
    run(&args).into()
}
