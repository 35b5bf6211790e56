//! `--scenario calibration`: the whole calibration loop for a person, each step a run of
//! its own under `<runs>/<id>/`: the task on the arm as built under the drawing's
//! controller (`drawn`), the excitation (`excitation`), the calibration
//! (`calibrated.toml`, `calibration.json`), the task again under the calibrated
//! controller (`calibrated`), calibrated with the tip's outer loop on the tracker
//! (`tip_loop`), and on an arm built exactly as drawn (`exact`), then `calibration.md`
//! and `tip_error.svg` side by side.

use crate::args::{LaunchArgs, PlannedTask};
use crate::prepare::default_run_id;
use crate::run;
use cdhrm_shared::{Config, Exit};
use std::path::Path;
use tracing::{error, info, warn};

/// One step: `args` as the scenario's run `name` under `dir`, with `change` made.
fn step(args: &LaunchArgs, dir: &Path, name: &str, change: impl FnOnce(&mut LaunchArgs)) -> Exit {
    info!("calibration scenario: {name}");
    let mut one = args.clone();
    one.runs_dir = dir.to_path_buf();
    one.run_id = Some(name.into());
    one.domain = args.domain.as_ref().map(|d| format!("{d}-{name}"));
    change(&mut one);
    let code = run(&one);
    if code != Exit::Done {
        warn!("calibration scenario: {name} ended with exit code {} ({})", code.code(), code.meaning());
    }
    code
}

/// Write `config` to `path` for a later step.
fn write_config(path: &Path, config: &Config) -> Result<(), Exit> {
    std::fs::write(path, config.to_toml_string()).map_err(|e| {
        error!("cannot write {}: {e}", path.display());
        Exit::ProcessFailed
    })
}

pub fn run_calibration(args: &LaunchArgs) -> Exit {
    match calibration_loop(args) {
        Ok(code) | Err(code) => code,
    }
}

fn calibration_loop(args: &LaunchArgs) -> Result<Exit, Exit> {
    let id = args.run_id.clone().unwrap_or_else(default_run_id);
    let dir = args.runs_dir.join(&id);
    let code = step(args, &dir, "drawn", |_| {});
    if code != Exit::Done {
        return Err(code);
    }
    let code = step(args, &dir, "excitation", |a| a.task = Some(PlannedTask::Calibration));
    if code != Exit::Done {
        return Err(code);
    }
    let excitation = dir.join("excitation");
    let (calibrated, summary) =
        cdhrm_calibrate::calibrate_runs(std::slice::from_ref(&excitation), None).map_err(|e| {
            error!("calibration: {e}");
            Exit::ProcessFailed
        })?;
    let calibrated_path = dir.join("calibrated.toml");
    cdhrm_calibrate::write(&calibrated_path, &calibrated, &summary).map_err(|e| {
        error!("calibration: {e}");
        Exit::ProcessFailed
    })?;
    info!("calibration: {}", cdhrm_calibrate::text(&summary).lines().next().unwrap_or(""));
    // The same task's config, calibrated; and on an arm built as drawn (no scenario:
    // it would build it again).
    let mut worst = step(args, &dir, "calibrated", |a| a.config = Some(calibrated_path.clone()));
    let mut tip_loop = calibrated.clone();
    tip_loop.tip_loop.enabled = true;
    let tip_loop_path = dir.join("tip-loop.toml");
    write_config(&tip_loop_path, &tip_loop)?;
    worst = worst.max(step(args, &dir, "tip_loop", |a| {
        a.config = Some(tip_loop_path.clone());
        a.scenario = None;
    }));
    let exact = Config { plant: Default::default(), calibration: None, ..calibrated };
    let exact_path = dir.join("exact.toml");
    write_config(&exact_path, &exact)?;
    worst = worst.max(step(args, &dir, "exact", |a| {
        a.config = Some(exact_path.clone());
        a.scenario = None;
    }));
    let runs = cdhrm_report::calibration::CalibrationRuns {
        drawn: dir.join("drawn"),
        excitation: excitation.clone(),
        calibrated: dir.join("calibrated"),
        tip_loop: dir.join("tip_loop"),
        exact: dir.join("exact"),
        calibration_json: dir.join("calibration.json"),
    };
    match cdhrm_report::calibration::compare_calibration(&runs, &dir) {
        Ok(()) => info!("side-by-side report: {}", dir.join("calibration.md").display()),
        Err(e) => {
            error!("side-by-side report: {e}");
            worst = worst.max(Exit::ProcessFailed);
        }
    }
    Ok(worst)
}
