//! `cdhrm-calibrate RUN_DIR... --out calibrated.toml`: the arm's as-built geometry,
//! encoder zeros and cable stiffness identified from logged runs
//! ([`cdhrm_kinematics::calibration`]), written as the runs' config with a
//! `[calibration]` section the controller applies, and `calibration.json` beside it:
//! what was identified, how well, and what was not.
//!
//! Each sample is one clock tick at which the tracker saw the tip: the encoders'
//! readings, the statics' stretch at the pose the drawing's estimator gives them (the
//! stretch's few-percent sensitivity to the pose makes that pose good enough), and the
//! tracker's tip. Runs without a tracker give cable samples alone, which identify
//! nothing (the fit says so, and why). In simulation the config holds the truth
//! (`[plant.as_built]`), and the summary checks the estimate against it.

use cdhrm_kinematics::as_built::{self, Deviations};
use cdhrm_kinematics::calibration::{self, Calibration, CalibrationError, Parameter, Sample};
use cdhrm_kinematics::statics;
use cdhrm_kinematics::{CableEstimator, Chain, Frames, StretchModel};
use cdhrm_runlog::log::LogError;
use cdhrm_shared::Config;
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant as Clock;

pub mod tracker_csv;

/// Without a tracker, every this many ticks is a (cables-only) sample.
const CABLE_SAMPLE_EVERY_TICKS: u64 = 100;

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

/// One run's samples and, where the log has it, the true tip at each (simulation).
struct RunSamples {
    samples: Vec<Sample>,
    truth: Vec<Option<Vector3<f64>>>,
    /// Where the tracker was a CSV beside the run: its clock's offset to the run's, s.
    tracker_offset_s: Option<f64>,
}

/// One instant a sample is taken at: the encoders then, and the tip as the tracker and
/// (simulation) the truth had it.
struct Instant {
    tick: u64,
    cables: Vec<f64>,
    tip: Option<Vector3<f64>>,
    truth: Option<Vector3<f64>>,
}

/// Ticks either side of an instant over which the cables' rate is taken.
const RATE_HALF_WINDOW_TICKS: usize = 5;

/// Each cable's rate at tick `k`, m/s, centred over [`RATE_HALF_WINDOW_TICKS`] either
/// side (empty where a tick is missing: the fit then takes the tracker's delay as none).
fn cable_rate(by_tick: &[Option<&Vec<f64>>], k: usize, period_s: f64) -> Vec<f64> {
    let h = RATE_HALF_WINDOW_TICKS;
    match (k.checked_sub(h).and_then(|a| by_tick[a]), by_tick.get(k + h).copied().flatten()) {
        (Some(a), Some(b)) => a.iter().zip(b).map(|(x, y)| (y - x) / (2 * h) as f64 / period_s).collect(),
        _ => Vec::new(),
    }
}

/// Every tick's encoders, by tick.
fn by_tick(ticks: &[(u64, cdhrm_runlog::ticks::Tick)]) -> Vec<Option<&Vec<f64>>> {
    let last = ticks.last().map_or(0, |(tick, _)| *tick) as usize;
    let mut out = vec![None; last + 1];
    for (tick, t) in ticks {
        out[*tick as usize] = t.displacement.as_ref();
    }
    out
}

/// The instants of the log's own tracker (`Record::Tip`): its tracked ticks; with none,
/// every 100th tick, cables alone.
fn logged_instants(ticks: &[(u64, cdhrm_runlog::ticks::Tick)]) -> Vec<Instant> {
    let tracked = ticks.iter().any(|(_, t)| matches!(t.tracker, Some(Some(_))));
    ticks
        .iter()
        .filter(
            |(tick, t)| if tracked { matches!(t.tracker, Some(Some(_))) } else { tick % CABLE_SAMPLE_EVERY_TICKS == 0 },
        )
        .filter_map(|(tick, t)| {
            Some(Instant {
                tick: *tick,
                cables: t.displacement.clone()?,
                tip: t.tracker.flatten().map(Vector3::from),
                truth: t.truth_position.map(Vector3::from),
            })
        })
        .collect()
}

/// The instants of a real tracker's CSV beside the run, its clock aligned to the run's
/// by the motion; the encoders interpolated between the two ticks around each
/// measurement (a 100 Hz tracker's instants fall anywhere in a 1 ms tick, and 0.5 ms is
/// 40 µm at the tip's 0.086 m/s). The offset found, s.
fn csv_instants(
    run: &Path,
    ticks: &[(u64, cdhrm_runlog::ticks::Tick)],
    config: &Config,
    known_offset: Option<f64>,
) -> Result<(Vec<Instant>, f64), Error> {
    let path = run.join(tracker_csv::FILE);
    let measurements = tracker_csv::read(&path)?;
    let period = config.clock.period_s();
    let last = ticks.last().map_or(0, |(tick, _)| *tick) as usize;
    let cables = by_tick(ticks);
    let mut truth: Vec<Option<Vector3<f64>>> = vec![None; last + 1];
    for (tick, t) in ticks {
        truth[*tick as usize] = t.truth_position.map(Vector3::from);
    }
    // The tip the cables give at every tick (the drawing's, unstretched: only its
    // motion is correlated), the last one held over a missing tick.
    let chain = Chain::new(&config.arm);
    let mut estimator = CableEstimator::new();
    let mut tip = chain.forward(&vec![0.0; chain.angle_count()]).position;
    let tips: Vec<Vector3<f64>> = cables
        .iter()
        .map(|c| {
            if let Some(c) = c {
                tip = estimator.estimate(&chain, c).pose.position;
            }
            tip
        })
        .collect();
    let offset = match known_offset {
        Some(o) => o,
        None => tracker_csv::align(&measurements, &tips, period).ok_or_else(|| Error::Align { file: path.clone() })?,
    };
    let instants = measurements
        .iter()
        .filter_map(|m| {
            let at = (m.t_s + offset) / period;
            let (k, frac) = (at.floor(), at - at.floor());
            if k < 0.0 || k as usize + 1 > last {
                return None;
            }
            let k = k as usize;
            let (a, b) = (cables[k]?, cables[k + 1]?);
            let lerp = |x: f64, y: f64| x + frac * (y - x);
            Some(Instant {
                tick: k as u64,
                cables: a.iter().zip(b).map(|(x, y)| lerp(*x, *y)).collect(),
                tip: Some(m.position),
                truth: truth[k].zip(truth[k + 1]).map(|(x, y)| x + (y - x) * frac),
            })
        })
        .collect();
    Ok((instants, offset))
}

/// A run's samples, at most `most`: at its tracker's instants (its own, or a real
/// tracker's `tracker.csv` beside it), with no tracker every 100th tick; their stretch
/// and pulls from the drawing's statics (taken again on a first fit's arm, whose holes'
/// moment arms the tensions follow, the prototype's "ZJ" calibrated to the same tip
/// error within its noise, 13.7 against 15.5 µm, at twice the compute).
fn samples_of(run: &Path, config: &Config, most: usize, known_offset: Option<f64>) -> Result<RunSamples, Error> {
    let log = cdhrm_runlog::run::read_run(run).map_err(|source| Error::Log { run: run.into(), source })?;
    let ticks = cdhrm_runlog::ticks::ticks_of(&log.records, config.clock.period_s());
    let period = config.clock.period_s();
    let encoders = by_tick(&ticks);
    let (instants, offset) = if run.join(tracker_csv::FILE).exists() {
        let (instants, offset) = csv_instants(run, &ticks, config, known_offset)?;
        (instants, Some(offset))
    } else {
        (logged_instants(&ticks), None)
    };
    if instants.is_empty() {
        return Err(Error::NoFeedback { run: run.into() });
    }
    // The statics of the drawing: the calibration scales their stretch per cable.
    let drawing = Config { calibration: None, ..config.clone() };
    let chain = Chain::new(&drawing.arm);
    let mut stretch = StretchModel::new(&chain, &drawing).ok();
    let mut estimator = CableEstimator::new();
    let desired: BTreeMap<u64, &Vec<f64>> = ticks
        .iter()
        .filter_map(|(tick, t)| t.angles.as_ref().filter(|a| a.len() == chain.angle_count()).map(|a| (*tick, a)))
        .collect();
    let every = instants.len().div_ceil(most.max(1));
    let (mut samples, mut truth) = (Vec::new(), Vec::new());
    for at in instants.into_iter().step_by(every) {
        let (s, pull_response) = match stretch.as_mut() {
            Some(model) => {
                let angles = model.estimate(&chain, &mut estimator, &at.cables, false).angles;
                let frames = chain.frames(&angles);
                let drag = motion_drag(&drawing, &chain, &frames, &desired, at.tick);
                stretch_and_pulls(model, &chain, &frames, &drag)
            }
            None => (vec![0.0; at.cables.len()], alike(at.cables.len())),
        };
        let rate = cable_rate(&encoders, at.tick as usize, period);
        samples.push(Sample { cables: at.cables, stretch: s, pull_response, tip: at.tip, cable_rate: rate });
        truth.push(at.truth);
    }
    Ok(RunSamples { samples, truth, tracker_offset_s: offset })
}

/// Ticks either side of a sample over which the motion's velocity is taken.
const DRAG_HALF_WINDOW_TICKS: u64 = 5;

/// The water drag on every link at `tick`, from the desired motion's velocity centred on
/// it (the arm follows its setpoints within micrometres; at 0.1 m/s the drag stretches a
/// cable by micrometres, so the statics without it were 0.7 µm RMS, 6.6 µm at worst,
/// off the plant's stretch on "ZJ", and 0.015 µm RMS with it). None at a run's ends.
fn motion_drag(
    config: &Config,
    chain: &Chain,
    frames: &Frames,
    desired: &BTreeMap<u64, &Vec<f64>>,
    tick: u64,
) -> Vec<Vector3<f64>> {
    let half = DRAG_HALF_WINDOW_TICKS;
    let (Some(before), Some(after)) = (desired.get(&tick.saturating_sub(half)), desired.get(&(tick + half))) else {
        return Vec::new();
    };
    let (a, b) =
        (statics::link_middles(chain, &chain.frames(before)), statics::link_middles(chain, &chain.frames(after)));
    let span = 2.0 * half as f64 * config.clock.period_s();
    (0..chain.joints())
        .map(|j| statics::link_drag(&config.mechanics, chain, frames, j, &((b[j] - a[j]) / span), None))
        .collect()
}

/// The statics' stretch at the pose in `frames` under `drag`, and each joint's unknown
/// pull's response there.
fn stretch_and_pulls(
    model: &mut StretchModel,
    chain: &Chain,
    frames: &Frames,
    drag: &[Vector3<f64>],
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let cables = chain.cable_count();
    match model.relative_in(chain, frames, false, drag) {
        Ok(s) => (s, model.pull_response(chain, frames, false, drag).unwrap_or_else(|_| alike(cables))),
        Err(_) => (vec![0.0; cables], alike(cables)),
    }
}

/// Each joint's pull on its own three cables alike (where the statics cannot say).
fn alike(cables: usize) -> Vec<Vec<f64>> {
    (0..cables / 3).map(|k| (0..cables).map(|r| if r / 3 == k { 1.0 } else { 0.0 }).collect()).collect()
}

/// Every run's samples, their truth and their CSV offsets, in run order.
struct Gathered {
    samples: Vec<Sample>,
    truth: Vec<Option<Vector3<f64>>>,
    offsets: Vec<Option<f64>>,
}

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

fn group_of(p: &Parameter) -> &'static str {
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
fn rms_um(tips: &[Vector3<f64>], reference: &[Option<Vector3<f64>>]) -> Option<f64> {
    let d: Vec<f64> = tips.iter().zip(reference).filter_map(|(t, r)| r.map(|r| (t - r).norm_squared())).collect();
    (!d.is_empty()).then(|| (d.iter().sum::<f64>() / d.len() as f64).sqrt() * 1e6)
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

fn groups(c: &Calibration) -> Vec<GroupSummary> {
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
fn truth_check(c: &Calibration, truth: &[f64]) -> TruthCheck {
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
