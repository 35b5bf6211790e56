//! `cdhrm-calibrate RUN_DIR... --out calibrated.toml`: see the crate's documentation.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "cdhrm-calibrate",
    version,
    about = "Identify the arm as built (encoder zeros, cable stiffness, tube lengths, plate offsets, holes) from logged runs"
)]
struct Args {
    /// Run directories (each with its log.bin or run.mcap), all of one arm.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The calibrated config to write (calibration.json is written beside it).
    #[arg(long)]
    out: PathBuf,
    /// Samples kept per run at most, spread evenly over it (default: a 60 s run's every
    /// tracker sample, fewer on a long arm, so that the fit takes seconds to a minute).
    #[arg(long)]
    samples: Option<usize>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = cdhrm_calibrate::calibrate_runs(&args.runs, args.samples)
        .and_then(|(config, summary)| Ok((cdhrm_calibrate::write(&args.out, &config, &summary)?, summary)));
    match result {
        Ok((json, s)) => {
            println!("{}", cdhrm_calibrate::text(&s));
            eprintln!("calibrated config: {}; figures: {}", args.out.display(), json.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
