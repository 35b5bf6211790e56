//! `cdhrm-faults`: runs every fault scenario against the real processes and prints the
//! table (scenario, detected by, detection latency, largest cable excursion, final state,
//! frames lost); `--json FILE` writes it; exits non-zero if any scenario fails.

use cdhrm_tools::faults;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "cdhrm-faults", version, about = "Process-level fault-injection campaign")]
struct Args {
    /// Write the outcomes as a JSON array.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Runs of the scenarios go here.
    #[arg(long, default_value = "runs/faults")]
    runs_dir: PathBuf,
    /// Only scenarios whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// Where the cdhrm binaries are (default: beside this one).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let bin_dir = args.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe().ok().and_then(|p| p.parent().map(|d| d.to_path_buf())).unwrap_or_default()
    });
    if let Some(only) = args.only.as_ref().filter(|o| !faults::ALL.iter().any(|k| k.name().contains(o.as_str()))) {
        let names: Vec<&str> = faults::ALL.iter().map(|k| k.name()).collect();
        eprintln!("error: --only {only:?} matches no scenario (they are: {})", names.join(", "));
        return ExitCode::from(2);
    }
    let chosen: Vec<_> =
        faults::ALL.into_iter().filter(|k| args.only.as_ref().is_none_or(|o| k.name().contains(o.as_str()))).collect();
    let mut steps = cdhrm_launcher::progress::Steps::new("scenario", chosen.len());
    let mut outcomes = Vec::new();
    for kind in chosen {
        steps.begin(kind.name());
        let outcome = faults::run_undisturbed(kind, &bin_dir, &args.runs_dir);
        steps.end(&format!("{}: {}", kind.name(), if outcome.pass { "pass" } else { "FAIL" }));
        outcomes.push(outcome);
    }
    steps.finish();
    println!("{}", faults::table(&outcomes));
    if let Some(path) = &args.json {
        if let Err(e) = std::fs::write(path, serde_json::to_string_pretty(&outcomes).unwrap()) {
            eprintln!("error: cannot write {}: {e}", path.display());
            return ExitCode::from(2);
        }
    }
    let failed = outcomes.iter().filter(|o| !o.pass).count();
    if failed > 0 {
        eprintln!("{failed} scenario(s) failed");
        return ExitCode::from(1);
    }
    ExitCode::SUCCESS
}
