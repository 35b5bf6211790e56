//! `cdhrm-launch`: runs one task on the arm and reports it (`cdhrm_launcher`).

use cdhrm_launcher::args::{Command, LaunchArgs};
use cdhrm_launcher::progress::LogWriter;
use cdhrm_launcher::scenario::Scenario;
use cdhrm_launcher::{run_all, run_reporting};
use cdhrm_runtime::init_logging_to;
use cdhrm_shared::Exit;
use clap::{CommandFactory, Parser};
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

fn main() -> ExitCode {
    init_logging_to(LogWriter);
    let args = LaunchArgs::parse();
    if let Some(Command::Completions { shell }) = args.command {
        clap_complete::generate(shell, &mut LaunchArgs::command(), "cdhrm-launch", &mut std::io::stdout());
        return ExitCode::SUCCESS;
    }
    if args.scenario == Some(Scenario::All) {
        return run_all(&args).into();
    }
    if args.scenario == Some(Scenario::Calibration) {
        return cdhrm_launcher::calibration::run_calibration(&args).into();
    }
    let (code, run_dir) = run_reporting(&args);
    if args.json {
        println!("{}", outcome_json(code, run_dir.as_deref()));
    }
    code.into()
}

/// The run in one line of JSON: where it is, how it ended, and the report's headline.
fn outcome_json(code: Exit, run_dir: Option<&std::path::Path>) -> serde_json::Value {
    let summary: Option<serde_json::Value> = run_dir
        .and_then(|d| std::fs::read_to_string(d.join("summary.json")).ok())
        .and_then(|text| serde_json::from_str(&text).ok());
    let headline = summary.map(|s| {
        let keys = [
            "mode",
            "joints",
            "max_cable_rmse_m",
            "real_time_factor",
            "missed_ticks",
            "watchdog_trips",
            "hold_ticks_in_task",
            "peak_motor_current_a",
            "log_frames",
        ];
        keys.iter().filter_map(|k| Some((k.to_string(), s.get(*k)?.clone()))).collect::<serde_json::Map<_, _>>()
    });
    serde_json::json!({
        "run_dir": run_dir.map(|d| d.display().to_string()),
        "exit_code": code.code(),
        "exit": code.meaning(),
        "report": headline,
    })
}
