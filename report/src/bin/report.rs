//! `cdhrm-report RUN_DIR`: writes report.md, the plots, channels.csv and summary.json
//! from RUN_DIR/log.bin.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "cdhrm-report", version, about = "Report of a cdhrm run (Tables 3 and 4, plots, CSV, summary.json)")]
struct Args {
    run_dir: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match cdhrm_report::write(&args.run_dir) {
        Ok(s) => {
            println!("{}", serde_json::to_string(&s).expect("summary serialises"));
            eprintln!("report: {}", args.run_dir.join("report.md").display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
