//! A run's samples for the calibration: the instants its tracker saw the tip (its own
//! in the log, or a real one's `tracker.csv` beside it), and at each the encoders, their
//! rates, and the drawing's statics (stretch, each joint's pull, the motion's drag).

use crate::{tracker_csv, Error};
use cdhrm_kinematics::calibration::{self, Sample};
use cdhrm_kinematics::statics;
use cdhrm_kinematics::{CableEstimator, Chain, Frames, StretchModel};
use cdhrm_shared::Config;
use nalgebra::Vector3;
use std::collections::BTreeMap;
use std::path::Path;

/// Without a tracker, every this many ticks is a (cables-only) sample.
const CABLE_SAMPLE_EVERY_TICKS: u64 = 100;

/// One run's samples and, where the log has it, the true tip at each (simulation).
pub(crate) struct RunSamples {
    pub(crate) samples: Vec<Sample>,
    pub(crate) truth: Vec<Option<Vector3<f64>>>,
    /// Where the tracker was a CSV beside the run: its clock's offset to the run's, s.
    pub(crate) tracker_offset_s: Option<f64>,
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
    cables: &[Option<&Vec<f64>>],
    config: &Config,
    known_offset: Option<f64>,
) -> Result<(Vec<Instant>, f64), Error> {
    let path = run.join(tracker_csv::FILE);
    let measurements = tracker_csv::read(&path)?;
    let period = config.clock.period_s();
    let last = cables.len() - 1;
    let mut truth: Vec<Option<Vector3<f64>>> = vec![None; last + 1];
    for (tick, t) in ticks {
        truth[*tick as usize] = t.truth_position.map(Vector3::from);
    }
    let offset = match known_offset {
        Some(o) => o,
        None => tracker_csv::align(&measurements, &cable_tips(config, cables), period)
            .ok_or_else(|| Error::Align { file: path.clone() })?,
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

/// The tip the cables give at every tick (the drawing's, unstretched: only its motion is
/// correlated), the last one held over a missing tick.
fn cable_tips(config: &Config, cables: &[Option<&Vec<f64>>]) -> Vec<Vector3<f64>> {
    let chain = Chain::new(&config.arm);
    let mut estimator = CableEstimator::new();
    let mut tip = chain.forward(&vec![0.0; chain.angle_count()]).position;
    cables
        .iter()
        .map(|c| {
            if let Some(c) = c {
                tip = estimator.estimate(&chain, c).pose.position;
            }
            tip
        })
        .collect()
}

/// A run's samples, at most `most`: at its tracker's instants (its own, or a real
/// tracker's `tracker.csv` beside it), with no tracker every 100th tick; their stretch
/// and pulls from the drawing's statics (taken again on a first fit's arm, whose holes'
/// moment arms the tensions follow, the prototype's "ZJ" calibrated to the same tip
/// error within its noise, 13.7 against 15.5 µm, at twice the compute).
pub(crate) fn samples_of(
    run: &Path,
    config: &Config,
    most: usize,
    known_offset: Option<f64>,
) -> Result<RunSamples, Error> {
    let log = cdhrm_runlog::run::read_run(run).map_err(|source| Error::Log { run: run.into(), source })?;
    let ticks = cdhrm_runlog::ticks::ticks_of(&log.records, config.clock.period_s());
    let period = config.clock.period_s();
    let encoders = by_tick(&ticks);
    let (instants, offset) = if run.join(tracker_csv::FILE).exists() {
        let (instants, offset) = csv_instants(run, &ticks, &encoders, config, known_offset)?;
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
                let angles = model.estimate(&chain, &mut estimator, &at.cables, false, &[]).angles;
                let frames = chain.frames(&angles);
                let drag = motion_drag(&drawing, &chain, &frames, &desired, at.tick);
                stretch_and_pulls(model, &chain, &frames, &drag)
            }
            None => (vec![0.0; at.cables.len()], calibration::pulls_alike(at.cables.len() / 3)),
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
        Ok(s) => (
            s,
            model
                .pull_response(chain, frames, false, drag)
                .unwrap_or_else(|_| calibration::pulls_alike(chain.joints())),
        ),
        Err(_) => (vec![0.0; cables], calibration::pulls_alike(chain.joints())),
    }
}
