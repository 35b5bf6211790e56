//! The experiment sets side by side (`sets.md`), from each set's `summary.json`.

use crate::ReportError;
use std::path::Path;

/// The experiment sets side by side: the paper's Table 3 layout (RMSE per joint, one
/// column per set) and Table 4 beside the paper's rows, from each run's summary.json.
pub fn compare_sets(runs: &[(&str, std::path::PathBuf)], out: &Path) -> Result<(), ReportError> {
    let mut sets = Vec::new();
    for (set, dir) in runs {
        let path = dir.join("summary.json");
        let text = std::fs::read_to_string(&path).map_err(|e| ReportError::file(&path, e))?;
        let s: serde_json::Value = serde_json::from_str(&text).map_err(|e| ReportError::file(&path, e))?;
        sets.push((set.to_uppercase(), s));
    }
    let um = |v: &serde_json::Value| v.as_f64().map_or("—".to_string(), |m| format!("{:.2}", m * 1e6));
    let mut md = String::from("# The experiment sets side by side\n\nLockstep or real time as launched; each set's own report is in its directory.\n\n");
    md.push_str("## Table 3: RMSE of cable displacement per joint\n\nIn µm = the paper's 1e-4 cm (the paper: 7.45 to 54.68 across joints and sets).\n\n| joint |");
    for (name, _) in &sets {
        md.push_str(&format!(" {name} |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(sets.len()));
    md.push('\n');
    let joints = sets.first().and_then(|(_, s)| s["per_joint_rmse_m"].as_array().map(Vec::len)).unwrap_or(0);
    for k in 0..joints {
        md.push_str(&format!("| {} |", k + 1));
        for (_, s) in &sets {
            md.push_str(&format!(" {} |", um(&s["per_joint_rmse_m"][k])));
        }
        md.push('\n');
    }
    md.push_str("| worst cable |");
    for (_, s) in &sets {
        md.push_str(&format!(" {} |", um(&s["max_cable_rmse_m"])));
    }
    md.push_str("\n\n## Table 4 and the true end-effector error\n\n| | load | peak EE speed | peak EE acceleration | tracking error (% of cable length) | EE error truth vs desired, RMS / max | tensions | grasp |\n|---|---|---|---|---|---|---|---|\n");
    for (name, s) in &sets {
        let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
        let least = s["tension_min_n"]
            .as_array()
            .map_or(f64::NAN, |v| v.iter().filter_map(|x| x.as_f64()).fold(f64::INFINITY, f64::min));
        let most =
            s["tension_max_n"].as_array().map_or(f64::NAN, |v| v.iter().filter_map(|x| x.as_f64()).fold(0.0, f64::max));
        let grasp = match (s["object_grasped_at_end"].as_bool(), s["object_lifted_out"].as_bool()) {
            (Some(held), Some(out)) => {
                format!("{}, {}", if held { "held" } else { "not held" }, if out { "lifted out" } else { "not out" })
            }
            _ => "—".into(),
        };
        md.push_str(&format!(
            "| {name} | {:.1} kg | {:.3} m/s | {:.2} m/s² | {:.4} % | {:.1} / {:.1} µm | {least:.0}–{most:.0} N | {grasp} |\n",
            f("load_kg"),
            f("peak_ee_speed_m_s"),
            f("peak_ee_accel_m_s2"),
            f("tracking_error_percent_of_cable_length"),
            f("ee_error_truth_rms_m") * 1e6,
            f("ee_error_truth_max_m") * 1e6,
        ));
    }
    md.push_str(
        "| paper, this CDHRM | 0.5 kg | ≤ 0.086 m/s | ≤ 0.43 m/s² | ≤ 0.011 % (cable length) | — | — | grasped |\n",
    );
    md.push_str("| paper [50] | 2.5 kg | ≥ 0.25 m/s | ≥ 0.05 m/s² | ≤ 10 % (cable tension) | | | |\n");
    md.push_str("| paper [51] | 0.5 kg | ≤ 0.016 m/s | — | ≤ 2 % (end trajectory) | | | |\n");
    if let (Some((_, s1)), Some((_, s2))) =
        (sets.iter().find(|(n, _)| n == "SET1"), sets.iter().find(|(n, _)| n == "SET2"))
    {
        let ratio =
            s2["max_cable_rmse_m"].as_f64().unwrap_or(f64::NAN) / s1["max_cable_rmse_m"].as_f64().unwrap_or(f64::NAN);
        md.push_str(&format!("\nSET2 / SET1 worst cable RMSE: {ratio:.2} (target ≤ 1.5: the load has little effect on the slider loop).\n"));
    }
    std::fs::write(out, md).map_err(|e| ReportError::file(out, e))
}
