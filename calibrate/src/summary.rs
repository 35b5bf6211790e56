//! What a calibration found, as `calibration.json` and for a person.

use crate::tracker_csv;
use cdhrm_kinematics::calibration::{Calibration, Parameter};
use nalgebra::Vector3;
use serde::Serialize;

/// The figures of a calibration (calibration.json).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub runs: Vec<String>,
    /// Per run, where its tracker was a `tracker.csv` beside it: the offset found from
    /// the tracker's clock to the run's, s (None: the log's own tracker, or none).
    pub tracker_csv_offset_s: Vec<Option<f64>>,
    /// The tracker's delay behind the encoders the fit found beyond that, ms, and its σ.
    pub tracker_delay_ms: [f64; 2],
    pub joints: usize,
    pub samples: usize,
    pub tracked: usize,
    pub parameters: usize,
    /// Identified directions and their condition number (tolerance-scaled).
    pub rank: usize,
    pub condition: f64,
    pub iterations: usize,
    pub compute_s: f64,
    pub cable_noise_um: f64,
    pub tracker_noise_um: f64,
    /// The fit's RMS residuals on the drawing and calibrated, µm.
    pub cable_residual_um: [f64; 2],
    pub tracker_residual_um: [f64; 2],
    /// The tip as the cables alone place it (what the controller believes), RMS
    /// distance to the tracker and (simulation) to the truth, µm: on the drawing and
    /// calibrated.
    pub cables_tip_vs_tracker_um: Option<[f64; 2]>,
    pub cables_tip_vs_truth_um: Option<[f64; 2]>,
    pub groups: Vec<GroupSummary>,
    /// Simulation only: the estimate against the truth's identifiable part.
    pub truth_check: Option<TruthCheck>,
    pub estimates: Vec<Estimate>,
}

/// How much of one kind of parameter the data pinned.
#[derive(Debug, Clone, Serialize)]
pub struct GroupSummary {
    pub group: &'static str,
    pub parameters: usize,
    /// By the data (its variance under a hundredth of its tolerance's), in part, and
    /// by its tolerance alone (the data narrowed its variance by under 1 %).
    pub identified: usize,
    pub narrowed: usize,
    pub tolerance_only: usize,
}

/// The estimate against the truth: every identified direction, and every parameter, in
/// their own posterior standard deviations.
#[derive(Debug, Clone, Serialize)]
pub struct TruthCheck {
    pub directions: usize,
    pub directions_within_3_sigma: usize,
    pub worst_direction_sigmas: f64,
    pub parameters: usize,
    pub parameters_within_3_sigma: usize,
    pub worst_parameter_sigmas: f64,
    pub worst_parameter: String,
}

/// One parameter: its estimate and standard deviation (SI: m, rad, or the compliance's
/// share), its share in the identified subspace, and the truth in simulation.
#[derive(Debug, Clone, Serialize)]
pub struct Estimate {
    pub parameter: String,
    pub estimate: f64,
    pub sigma: f64,
    pub observed: f64,
    pub truth: Option<f64>,
}

pub(crate) fn group_of(p: &Parameter) -> &'static str {
    match p {
        Parameter::Zero(_) => "encoder zeros",
        Parameter::Compliance(_) => "cable compliances (EA)",
        Parameter::Tube(_) => "tube lengths",
        Parameter::Plate(_) => "plate offsets",
        Parameter::HoleRadius { .. } => "hole radii",
        Parameter::HoleAngle { .. } => "hole angles",
        Parameter::TrackerDelay => "tracker delay",
    }
}

/// RMS distance, µm, between each sample's `reference` (where there is one) and `tips`.
pub(crate) fn rms_um(tips: &[Vector3<f64>], reference: &[Option<Vector3<f64>>]) -> Option<f64> {
    let d: Vec<f64> = tips.iter().zip(reference).filter_map(|(t, r)| r.map(|r| (t - r).norm_squared())).collect();
    (!d.is_empty()).then(|| (d.iter().sum::<f64>() / d.len() as f64).sqrt() * 1e6)
}

pub(crate) fn groups(c: &Calibration) -> Vec<GroupSummary> {
    let mut out: Vec<GroupSummary> = Vec::new();
    for (p, observed) in c.layout.parameters().iter().zip(&c.observed) {
        let name = group_of(p);
        if out.last().is_none_or(|g| g.group != name) {
            out.push(GroupSummary { group: name, parameters: 0, identified: 0, narrowed: 0, tolerance_only: 0 });
        }
        let g = out.last_mut().expect("pushed");
        g.parameters += 1;
        match observed {
            o if *o >= 0.99 => g.identified += 1,
            o if *o >= 0.01 => g.narrowed += 1,
            _ => g.tolerance_only += 1,
        }
    }
    // Holes alternate radius and angle per cable: fold the repeats into one row each.
    let mut folded: Vec<GroupSummary> = Vec::new();
    for g in out {
        match folded.iter_mut().find(|f| f.group == g.group) {
            Some(f) => {
                f.parameters += g.parameters;
                f.identified += g.identified;
                f.narrowed += g.narrowed;
                f.tolerance_only += g.tolerance_only;
            }
            None => folded.push(g),
        }
    }
    folded
}

/// The estimate against the truth.
pub(crate) fn truth_check(c: &Calibration, truth: &[f64]) -> TruthCheck {
    let directions = c.direction_errors(truth);
    let mut check = TruthCheck {
        directions: directions.len(),
        directions_within_3_sigma: directions.iter().filter(|z| **z <= 3.0).count(),
        worst_direction_sigmas: directions.iter().copied().fold(0.0, f64::max),
        parameters: 0,
        parameters_within_3_sigma: 0,
        worst_parameter_sigmas: 0.0,
        worst_parameter: String::new(),
    };
    for (j, p) in c.layout.parameters().iter().enumerate() {
        // The tracker's delay is no part of the arm: the simulation has no truth of it.
        if c.sigma[j] <= 0.0 || *p == Parameter::TrackerDelay {
            continue;
        }
        let z = (c.theta[j] - truth[j]).abs() / c.sigma[j];
        check.parameters += 1;
        check.parameters_within_3_sigma += usize::from(z <= 3.0);
        if z > check.worst_parameter_sigmas {
            check.worst_parameter_sigmas = z;
            check.worst_parameter = p.to_string();
        }
    }
    check
}

/// The summary for a person.
pub fn text(s: &Summary) -> String {
    let mut out = format!(
        "{} samples ({} with the tracker) of a {}-joint arm; {} parameters, {} directions identified (condition {:.0}), {} iterations, {:.2} s\n",
        s.samples, s.tracked, s.joints, s.parameters, s.rank, s.condition, s.iterations, s.compute_s
    );
    out += &format!(
        "noise found: cables {:.2} µm, tracker {:.1} µm; residuals drawn -> calibrated: cables {:.2} -> {:.2} µm, tracker {:.1} -> {:.1} µm\n",
        s.cable_noise_um,
        s.tracker_noise_um,
        s.cable_residual_um[0],
        s.cable_residual_um[1],
        s.tracker_residual_um[0],
        s.tracker_residual_um[1]
    );
    for (run, offset) in s.runs.iter().zip(&s.tracker_csv_offset_s) {
        if let Some(o) = offset {
            out += &format!("{run}: the tracker's {} aligned to the run's clock at {o:+.4} s\n", tracker_csv::FILE);
        }
    }
    out += &format!("tracker delay found: {:+.3} ± {:.3} ms\n", s.tracker_delay_ms[0], s.tracker_delay_ms[1]);
    for (what, pair) in [("tracker", s.cables_tip_vs_tracker_um), ("truth", s.cables_tip_vs_truth_um)] {
        if let Some([before, after]) = pair {
            out += &format!("tip from the cables vs the {what}: {before:.1} µm RMS drawn, {after:.1} µm calibrated\n");
        }
    }
    for g in &s.groups {
        out += &format!(
            "  {:<24} {:>4}: {:>4} pinned by the data, {:>4} narrowed, {:>4} left to the tolerance\n",
            g.group, g.parameters, g.identified, g.narrowed, g.tolerance_only
        );
    }
    if let Some(t) = &s.truth_check {
        out += &format!(
            "against the truth (simulation): {} of {} identified directions within 3σ (worst {:.2}σ); {} of {} parameters (worst {:.2}σ: {})\n",
            t.directions_within_3_sigma,
            t.directions,
            t.worst_direction_sigmas,
            t.parameters_within_3_sigma,
            t.parameters,
            t.worst_parameter_sigmas,
            t.worst_parameter
        );
    }
    if s.tracked == 0 {
        out += "no tracker: three cables per joint are its two angles and its pretension, so the cables alone \
                identify nothing of the geometry; log a run with [tracker]\n";
    }
    out
}
