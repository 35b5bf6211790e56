//! The calibration scenario side by side (`calibration.md` and `tip_error.svg`): the same
//! task on the arm as built under the drawing's controller, under the calibrated one, and
//! under the calibrated one with the tip's outer loop on the tracker, beside the same task
//! on an arm built exactly to its drawing, and what the calibration identified (its
//! `calibration.json`).

use crate::plots::{color, series_chart, PlotError, Series};
use crate::ReportError;
use std::path::{Path, PathBuf};

/// The runs of the scenario and the calibration between them.
pub struct CalibrationRuns {
    /// The task on the as-built arm, controller on the drawing.
    pub drawn: PathBuf,
    /// The excitation the calibration was identified from.
    pub excitation: PathBuf,
    /// The same task, controller calibrated.
    pub calibrated: PathBuf,
    /// The same task, controller calibrated, with `[tip_loop]` on the tracker.
    pub tip_loop: PathBuf,
    /// The same task on an arm built exactly as drawn: what the controller reaches
    /// without deviations.
    pub exact: PathBuf,
    pub calibration_json: PathBuf,
}

/// Each tick's tip error against the truth, |true − desired|, m, from channels.csv.
fn tip_errors(run: &Path) -> Result<Vec<(f64, f64)>, ReportError> {
    let path = run.join("channels.csv");
    let mut reader = csv::Reader::from_path(&path).map_err(|e| ReportError::file(&path, e))?;
    let headers = reader.headers().map_err(|e| ReportError::file(&path, e))?.clone();
    let column = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| ReportError::file(&path, format!("no column {name}")))
    };
    let t = column("t_s")?;
    let desired = [column("ee_desired_x_m")?, column("ee_desired_y_m")?, column("ee_desired_z_m")?];
    let truth = [column("ee_true_x_m")?, column("ee_true_y_m")?, column("ee_true_z_m")?];
    let mut out = Vec::new();
    for row in reader.records() {
        let row = row.map_err(|e| ReportError::file(&path, e))?;
        let value = |k: usize| row.get(k).and_then(|v| v.parse::<f64>().ok());
        let (Some(t), Some(d), Some(e)) = (
            value(t),
            desired.iter().map(|&k| value(k)).collect::<Option<Vec<f64>>>(),
            truth.iter().map(|&k| value(k)).collect::<Option<Vec<f64>>>(),
        ) else {
            continue;
        };
        out.push((t, d.iter().zip(&e).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt()));
    }
    Ok(out)
}

fn summary(run: &Path) -> Result<serde_json::Value, ReportError> {
    let path = run.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| ReportError::file(&path, e))
}

/// `calibration.md` and `tip_error.svg` into `out`.
pub fn compare_calibration(runs: &CalibrationRuns, out: &Path) -> Result<(), ReportError> {
    let rows = [
        ("as built, controller on the drawing", &runs.drawn),
        ("as built, controller calibrated", &runs.calibrated),
        ("built exactly as drawn (reference)", &runs.exact),
        ("as built, calibrated, with the tip loop on the tracker", &runs.tip_loop),
    ];
    let mut md = String::from(
        "# Calibration: the arm as built, before and after\n\nThe same task in lockstep: on the arm as built (`[plant.as_built]`), its controller \
         first told only the drawing, then the calibration identified from the excitation run; on an arm built \
         exactly to its drawing, what the same controller reaches without deviations; and on the arm as built \
         again, calibrated, with the tip's outer loop trimming the task by the tracker (`[tip_loop]`). Tip \
         error is the true tip against the desired one.\n\n| run | tip error RMS | tip error max | pose estimate vs truth RMS | worst cable RMSE |\n|---|---|---|---|---|\n",
    );
    let um = |v: &serde_json::Value| v.as_f64().map_or("—".to_string(), |m| format!("{:.1} µm", m * 1e6));
    let mut rms = Vec::new();
    for (name, dir) in rows {
        let s = summary(dir)?;
        md += &format!(
            "| {name} | {} | {} | {} | {} |\n",
            um(&s["ee_error_truth_rms_m"]),
            um(&s["ee_error_truth_max_m"]),
            um(&s["estimate_vs_truth_rms_m"]),
            um(&s["max_cable_rmse_m"])
        );
        rms.push(s["ee_error_truth_rms_m"].as_f64().unwrap_or(f64::NAN));
    }
    let config = runs.tip_loop.join("config.toml");
    let noise = cdhrm_shared::Config::load(&config).map_err(|e| ReportError::file(&config, e))?.tracker.noise_m;
    md += &format!(
        "\nCalibrated over exact: {:.2} times the tip error (the issue's target: within 1.5). Calibration cut the \
         tip error {:.1} times. The tip loop: {:.2} times the tracker's noise ({:.1} µm per axis; the target: \
         within 2).\n\n![tip error](tip_error.svg)\n",
        rms[1] / rms[2],
        rms[0] / rms[1],
        rms[3] / noise,
        noise * 1e6
    );
    md += &calibration_section(&runs.calibration_json, &runs.excitation)?;
    std::fs::write(out.join("calibration.md"), md).map_err(|e| ReportError::file(&out.join("calibration.md"), e))?;
    let series: Vec<Series> = rows
        .iter()
        .enumerate()
        .map(|(i, (name, dir))| {
            let points = tip_errors(dir)?.into_iter().map(|(t, e)| (t, e * 1e6)).collect();
            Ok((name.to_string(), points, color(i)))
        })
        .collect::<Result<_, ReportError>>()?;
    let svg = out.join("tip_error.svg");
    series_chart(&svg, "Tip error against the truth", "|true − desired| (µm)", &series)
        .map_err(PlotError::of(&svg))
        .map_err(|e| ReportError::file(&svg, e))
}

/// What `calibration.json` says: the fit, what it identified, and (simulation) how it
/// compares with the truth.
fn calibration_section(json: &Path, excitation: &Path) -> Result<String, ReportError> {
    let text = std::fs::read_to_string(json).map_err(|e| ReportError::file(json, e))?;
    let c: serde_json::Value = serde_json::from_str(&text).map_err(|e| ReportError::file(json, e))?;
    let f = |k: &str| c[k].as_f64().unwrap_or(f64::NAN);
    let pair = |k: &str| (c[k][0].as_f64().unwrap_or(f64::NAN), c[k][1].as_f64().unwrap_or(f64::NAN));
    let mut md = format!(
        "\n## Calibration\n\nFrom the excitation run (`{}`): {} samples, {} with the tracker, {} parameters; {} directions \
         identified (their standard deviation under a tenth of their tolerance; condition {:.0}), {:.1} s to \
         compute. Noise found: cables {:.2} µm, tracker {:.1} µm.\n\n",
        excitation.display(),
        c["samples"],
        c["tracked"],
        c["parameters"],
        c["rank"],
        f("condition"),
        f("compute_s"),
        f("cable_noise_um"),
        f("tracker_noise_um"),
    );
    let (before, after) = pair("cables_tip_vs_truth_um");
    md += &format!("On the excitation itself, the tip as the cables place it: {before:.1} µm RMS from the truth on the drawing, {after:.1} µm calibrated.\n\n");
    md += "| parameters | count | pinned by the data | narrowed | left to the tolerance |\n|---|---|---|---|---|\n";
    for g in c["groups"].as_array().into_iter().flatten() {
        md += &format!(
            "| {} | {} | {} | {} | {} |\n",
            g["group"].as_str().unwrap_or(""),
            g["parameters"],
            g["identified"],
            g["narrowed"],
            g["tolerance_only"]
        );
    }
    if let Some(t) = c["truth_check"].as_object() {
        md += &format!(
            "\nAgainst the truth the simulation knows: {} of {} parameters within 3σ of it (worst {:.2}σ, {}); {} of {} identified directions (worst {:.1}σ).\n",
            t["parameters_within_3_sigma"],
            t["parameters"],
            t["worst_parameter_sigmas"].as_f64().unwrap_or(f64::NAN),
            t["worst_parameter"].as_str().unwrap_or(""),
            t["directions_within_3_sigma"],
            t["directions"],
            t["worst_direction_sigmas"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(md)
}
