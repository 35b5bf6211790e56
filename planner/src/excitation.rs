//! The calibration's excitation task (`calibration`): tip waypoints spread over the
//! arm's reach, and as many of them as the calibration needs. Batches of waypoints are
//! added until a batch adds under a tenth more of the directions the calibration would
//! identify (more poses always pin a few more, ever fewer per batch): the planned
//! poses, as the check's IK finds them, are handed to
//! [`cdhrm_kinematics::calibration`] as the cables and a tracker would see them on the
//! drawing (the same subsampling as `cdhrm-calibrate`), and its rank is the measure. The
//! task's length is that of the batches it took.

use crate::trajectory::{check, time_scale, Segment};
use cdhrm_kinematics::calibration::{self, Sample};
use cdhrm_kinematics::Chain;
use cdhrm_shared::config::Tolerances;
use cdhrm_shared::Config;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tracing::info;

/// Waypoints per batch, and batches at most.
pub const BATCH: usize = 8;
pub const MAX_BATCHES: usize = 8;
/// Batches at least: the identified count levels off early, the tip error on other tasks
/// still falls (slim8's held-out "ZJU": 140 µm RMS after 2 batches, see MIN_BATCHES'
/// measurement in docs/calibration.md).
pub const MIN_BATCHES: usize = 4;
/// The waypoints' poses bend each joint within this share of its limits: the reach of a
/// task the planner's checks pass with margin.
const SHARE_OF_LIMITS: f64 = 0.4;
/// Seed of the waypoints: a task is a function of its config.
const SEED: u64 = 32;

/// Tip waypoints of seeded poses within [`SHARE_OF_LIMITS`] of the limits, batch by
/// batch, from `start` and back to it; stops when a batch adds under a tenth more
/// identified directions.
pub fn excitation_segments(config: &Config, start: Vector3<f64>) -> Result<Vec<Segment>, crate::PlanError> {
    let chain = cdhrm_kinematics::as_built::controller_chain(config);
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let mut waypoints = Vec::new();
    let mut rank = 0;
    for batch in 1..=MAX_BATCHES {
        for _ in 0..BATCH {
            let q: Vec<f64> = (0..chain.angle_count())
                .map(|m| {
                    let (lo, hi) = chain.angle_bounds(m);
                    SHARE_OF_LIMITS * rng.random_range(lo..=hi)
                })
                .collect();
            waypoints.push(chain.forward(&q).position);
        }
        let segments = through(start, &waypoints);
        let now = identified(config, &chain, &segments)?;
        info!(batch, waypoints = waypoints.len(), identified = now, "calibration excitation");
        if batch >= MIN_BATCHES && 10 * now < 11 * rank {
            return Ok(segments);
        }
        rank = now;
    }
    Ok(through(start, &waypoints))
}

/// Lines from `start` through every waypoint and back, the tool up.
fn through(start: Vector3<f64>, waypoints: &[Vector3<f64>]) -> Vec<Segment> {
    let mut at = start;
    let mut segments: Vec<Segment> = waypoints
        .iter()
        .map(|&p| {
            let s = Segment::line(at, p, false);
            at = p;
            s
        })
        .collect();
    segments.push(Segment::line(at, start, false));
    segments
}

/// How many directions a calibration from `segments`' poses would identify.
fn identified(config: &Config, chain: &Chain, segments: &[Segment]) -> Result<usize, crate::PlanError> {
    let traj = time_scale(segments, &config.planner, config.clock.period_s());
    let report = check(&traj, config, chain)?;
    let every_tracked = config.tracker.every_ticks(config.clock.rate_hz) as usize;
    let tracked = report.angles.len().div_ceil(every_tracked);
    // As many as `cdhrm-calibrate` will take of the run.
    let every = every_tracked * tracked.div_ceil(calibration::samples_for(chain.joints())).max(1);
    let alike = calibration::pulls_alike(chain.joints());
    let samples: Vec<Sample> = report
        .angles
        .iter()
        .step_by(every)
        .map(|q| Sample {
            cables: chain.cable_displacements(q),
            stretch: vec![0.0; chain.cable_count()],
            pull_response: alike.clone(),
            tip: Some(chain.forward(q).position),
            cable_rate: Vec::new(),
        })
        .collect();
    let noise = (config.hardware.encoder_resolution_m / 12f64.sqrt(), config.tracker.noise_m);
    let tolerances = config.plant.as_built.as_ref().map_or_else(Tolerances::default, |b| b.tolerances);
    calibration::identifiable_directions(&config.arm, &tolerances, &samples, noise)
        .map_err(|e| format!("calibration excitation: {e}").into())
}
