//! `cdhrm-calibrate RUN_DIR... --out calibrated.toml`: the arm's as-built geometry,
//! encoder zeros and cable stiffness identified from logged runs
//! ([`cdhrm_kinematics::calibration`]), written as the runs' config with a
//! `[calibration]` section the controller applies, and `calibration.json` beside it:
//! what was identified, how well, and what was not.
//!
//! Each sample is one instant the tracker saw the tip (a tick of the log's own tracker,
//! or a measurement of a real one's `tracker.csv` beside the run, its clock aligned to
//! the run's): the encoders' readings and rates, the statics' stretch and each joint's
//! pull at the pose the drawing's estimator gives them (the stretch's few-percent
//! sensitivity to the pose makes that pose good enough), and the tracker's tip. Runs without a tracker give cable samples alone, which identify
//! nothing (the fit says so, and why). In simulation the config holds the truth
//! (`[plant.as_built]`), and the summary checks the estimate against it.

use cdhrm_kinematics::as_built::{self, Deviations};
use cdhrm_kinematics::calibration::{self, CalibrationError, Sample};
use cdhrm_runlog::log::LogError;
use cdhrm_shared::Config;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::time::Instant as Clock;

mod samples;
mod summary;
pub mod tracker_csv;

use samples::samples_of;
use summary::{groups, rms_um, truth_check};
pub use summary::{text, Estimate, GroupSummary, Summary, TruthCheck};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{run}: {source}")]
    Log { run: PathBuf, source: LogError },
    #[error("{run}: its arm differs from {first}'s: calibrate runs of one arm together")]
    ArmDiffers { run: PathBuf, first: PathBuf },
    #[error("{run}: no encoder sample in the log")]
    NoFeedback { run: PathBuf },
    #[error("no run given")]
    NoRuns,
    #[error(transparent)]
    TrackerCsv(#[from] tracker_csv::CsvError),
    #[error("{file}: its motion does not match the run's at any offset (is it this run's tracker?)")]
    Align { file: PathBuf },
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    #[error("{path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
}

/// Every run's samples, their truth and their CSV offsets, in run order.
struct Gathered {
    samples: Vec<Sample>,
    truth: Vec<Option<Vector3<f64>>>,
    offsets: Vec<Option<f64>>,
}

/// Calibrate from `runs` (at most `per_run` samples each, default
/// [`calibration::samples_for`] the arm); the runs' first config with `[calibration]`
/// and the summary.
pub fn calibrate_runs(runs: &[PathBuf], per_run: Option<usize>) -> Result<(Config, Summary), Error> {
    let first = runs.first().ok_or(Error::NoRuns)?;
    let header =
        cdhrm_runlog::run::read_run_header(first).map_err(|source| Error::Log { run: first.clone(), source })?;
    let config = header.config().map_err(|source| Error::Log { run: first.clone(), source })?;
    let mut configs = Vec::new();
    for run in runs {
        let h = cdhrm_runlog::run::read_run_header(run).map_err(|source| Error::Log { run: run.clone(), source })?;
        let c = h.config().map_err(|source| Error::Log { run: run.clone(), source })?;
        if c.arm != config.arm {
            return Err(Error::ArmDiffers { run: run.clone(), first: first.clone() });
        }
        configs.push(c);
    }
    let arm = &config.arm;
    let tolerances = config.plant.as_built.as_ref().map(|b| b.tolerances).unwrap_or_default();
    let noise = (config.hardware.encoder_resolution_m / 12f64.sqrt(), config.tracker.noise_m);
    let per_run = per_run.unwrap_or_else(|| calibration::samples_for(arm.joints));
    let started = Clock::now();
    // Every run's samples, each CSV run at its `known` offset (None: aligned afresh).
    let gather = |known: &[Option<f64>]| -> Result<Gathered, Error> {
        let mut all = Gathered { samples: Vec::new(), truth: Vec::new(), offsets: Vec::new() };
        for ((run, c), offset) in runs.iter().zip(&configs).zip(known) {
            let mut got = samples_of(run, c, per_run, *offset)?;
            all.samples.append(&mut got.samples);
            all.truth.append(&mut got.truth);
            all.offsets.push(got.tracker_offset_s);
        }
        Ok(all)
    };
    let Gathered { mut samples, mut truth, mut offsets } = gather(&vec![None; runs.len()])?;
    let mut c = calibration::calibrate(arm, &tolerances, &samples, noise)?;
    // A CSV's alignment by the motion is a tick or so off; the fit finds the rest as the
    // tracker's delay, but its samples were taken at the first guess's instants (their
    // cables interpolated, their stretch and drag evaluated there). Once more at the
    // corrected instants (1.5 ms off on the prototype's excitation: the calibrated
    // cables' tip 79.6 µm from the truth, 15.8 µm the second time, as from the log's own tracker).
    if offsets.iter().any(Option::is_some) {
        let delay = c.tracker_delay_s().0;
        let corrected: Vec<Option<f64>> = offsets.iter().map(|o| o.map(|o| o + delay)).collect();
        Gathered { samples, truth, offsets } = gather(&corrected)?;
        c = calibration::calibrate(arm, &tolerances, &samples, noise)?;
    }
    let compute_s = started.elapsed().as_secs_f64();
    // The cables at the tracker's instants, its delay taken out.
    let (delay_s, delay_sigma_s) = c.tracker_delay_s();
    for s in samples.iter_mut() {
        s.cables.iter_mut().zip(&s.cable_rate).for_each(|(y, rate)| *y += rate * delay_s);
    }
    let tips = |d: Option<&Deviations>| calibration::cables_tips(arm, d, &samples);
    let (drawn, calibrated) = (tips(None), tips(Some(&c.deviations)));
    let tracker: Vec<Option<Vector3<f64>>> = samples.iter().map(|s| s.tip).collect();
    let pair = |r: &[Option<Vector3<f64>>]| Some([rms_um(&drawn, r)?, rms_um(&calibrated, r)?]);
    // The truth of a zero as the encoder realises it: counts are floored, so a cable
    // reads half a count less than its slider's distance from the zero, on average.
    let half_count = config.hardware.encoder_resolution_m / 2.0;
    let truth_theta = as_built::plant_deviations(&config).map(|mut d| {
        d.encoder_zero_m.iter_mut().for_each(|z| *z += half_count);
        c.layout.vector(&d)
    });
    let summary = Summary {
        runs: runs.iter().map(|r| r.display().to_string()).collect(),
        tracker_csv_offset_s: offsets,
        tracker_delay_ms: [delay_s * 1e3, delay_sigma_s * 1e3],
        joints: arm.joints,
        samples: c.samples,
        tracked: c.tracked,
        parameters: c.layout.len(),
        rank: c.rank,
        condition: c.condition,
        iterations: c.iterations,
        compute_s,
        cable_noise_um: c.cable_noise_m * 1e6,
        tracker_noise_um: c.tip_noise_m * 1e6,
        cable_residual_um: [c.before.cable_rms_m * 1e6, c.after.cable_rms_m * 1e6],
        tracker_residual_um: [c.before.tip_rms_m * 1e6, c.after.tip_rms_m * 1e6],
        cables_tip_vs_tracker_um: pair(&tracker),
        cables_tip_vs_truth_um: pair(&truth),
        groups: groups(&c),
        truth_check: truth_theta.as_ref().map(|t| truth_check(&c, t)),
        estimates: (0..c.layout.len())
            .map(|j| Estimate {
                parameter: c.layout.parameters()[j].to_string(),
                estimate: c.theta[j],
                sigma: c.sigma[j],
                observed: c.observed[j],
                truth: truth_theta.as_ref().map(|t| t[j]),
            })
            .collect(),
    };
    let source = format!("cdhrm-calibrate {} from {}", env!("CARGO_PKG_VERSION"), summary.runs.join(", "));
    let calibrated_config = Config { calibration: Some(c.deviations.to_calibration(source)), ..config };
    Ok((calibrated_config, summary))
}

/// Write the calibrated config to `out` and `calibration.json` beside it.
pub fn write(out: &Path, config: &Config, summary: &Summary) -> Result<PathBuf, Error> {
    let text = format!(
        "# The arm as cdhrm-calibrate identified it: the runs' config with [calibration].\n{}",
        config.to_toml_string()
    );
    std::fs::write(out, text).map_err(|source| Error::Write { path: out.into(), source })?;
    let json = out.with_file_name("calibration.json");
    let body = serde_json::to_string_pretty(summary).expect("a summary serialises");
    std::fs::write(&json, body).map_err(|source| Error::Write { path: json.clone(), source })?;
    Ok(json)
}
