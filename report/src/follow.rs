//! How well the body followed its tip (an arm on an insertion stage): each true joint
//! centre's distance to the path the true tip has swept, as a share of the arm's length
//! (Shentu et al.'s shape deviation), and how the stage tracked its setpoints.
//!
//! The tip's path starts as the straight arm's axis (the body lies along it before the
//! stage moves), then is every true tip position at least `PATH_STEP_M` from the last.
//! A joint centre is measured against the path as far as the tip has swept it then.

use crate::summary::FollowSummary;
use cdhrm_kinematics::follow::LeaderPath;
use cdhrm_kinematics::{Chain, Frames};
use nalgebra::Vector3;

/// The swept path keeps a point per this much of the tip's motion, m.
const PATH_STEP_M: f64 = 1e-3;
/// The centres are measured every this many ticks (the shape changes by 0.6 mm per
/// 20 ms at 30 mm/s).
const EVERY_TICKS: u64 = 20;

#[derive(Debug)]
pub(crate) struct FollowShape {
    swept: LeaderPath,
    arm_length_m: f64,
    sum_percent: f64,
    measured: usize,
    /// The largest deviation, m, with its tick and joint (1-based).
    worst: Option<(f64, u64, usize)>,
    stage_span: Option<(f64, f64)>,
    stage_error_squares: f64,
    stage_errors: usize,
}

impl FollowShape {
    pub fn new(chain: &Chain) -> Self {
        let arm_length_m = chain.straight_length();
        Self {
            swept: LeaderPath::from_points(vec![Vector3::zeros(), Vector3::new(arm_length_m, 0.0, 0.0)]),
            arm_length_m,
            sum_percent: 0.0,
            measured: 0,
            worst: None,
            stage_span: None,
            stage_error_squares: 0.0,
            stage_errors: 0,
        }
    }

    /// One tick of the truth: its frames (in the world, the stage's shift in them), and
    /// where the stage was.
    pub fn add_truth(&mut self, tick: u64, frames: &Frames, stage_m: f64) {
        let tip = frames.end().position;
        if self.swept.points().last().is_none_or(|last| (tip - last).norm() >= PATH_STEP_M) {
            self.swept.push(tip);
        }
        let (lo, hi) = self.stage_span.unwrap_or((stage_m, stage_m));
        self.stage_span = Some((lo.min(stage_m), hi.max(stage_m)));
        if !tick.is_multiple_of(EVERY_TICKS) {
            return;
        }
        for (j, centre) in frames.centre.iter().enumerate() {
            let off = self.swept.distance(centre);
            self.sum_percent += off / self.arm_length_m * 100.0;
            self.measured += 1;
            if self.worst.is_none_or(|(w, ..)| off > w) {
                self.worst = Some((off, tick, j + 1));
            }
        }
    }

    /// The servo's stage channel at one tick: desired and measured, m.
    pub fn add_stage_status(&mut self, desired_m: f64, measured_m: f64) {
        self.stage_error_squares += (desired_m - measured_m).powi(2);
        self.stage_errors += 1;
    }

    pub fn finish(self) -> Option<FollowSummary> {
        let (worst_m, tick, joint) = self.worst?;
        let (lo, hi) = self.stage_span.unwrap_or_default();
        Some(FollowSummary {
            arm_length_m: self.arm_length_m,
            shape_deviation_mean_percent: self.sum_percent / self.measured as f64,
            shape_deviation_max_percent: worst_m / self.arm_length_m * 100.0,
            shape_deviation_max_m: worst_m,
            worst_tick: tick,
            worst_joint: joint,
            stage_travel_m: hi - lo,
            stage_rmse_m: if self.stage_errors > 0 {
                (self.stage_error_squares / self.stage_errors as f64).sqrt()
            } else {
                0.0
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_kinematics::follow::FollowTheLeader;
    use cdhrm_shared::ArmConfig;

    /// A body that follows exactly deviates by nothing; one whose tip leads it off the
    /// path, by as much as its centres are off.
    #[test]
    fn the_deviation_is_the_centres_distance_to_the_swept_path() {
        let chain = Chain::new(&ArmConfig::default());
        let length = chain.straight_length();
        let path = LeaderPath::new(length, &[[length + 0.3, 0.0, 0.0], [length + 0.5, 0.15, 0.0]], 0.4).unwrap();
        let ftl = FollowTheLeader::new(chain.clone(), path);
        let full = ftl.full_insertion_m().unwrap();
        let mut exact = FollowShape::new(&chain);
        let mut bent = FollowShape::new(&chain);
        for tick in 0..=2000u64 {
            let stage = full * tick as f64 / 2000.0;
            let q = ftl.posture(stage).unwrap();
            let mut frames = chain.frames(&q);
            frames.translate(&Vector3::new(stage, 0.0, 0.0));
            exact.add_truth(tick, &frames, stage);
            // The same body with its first joint bent 0.01 rad: its centres leave the path.
            let mut off = q.clone();
            off[1] += 0.01;
            let mut frames = chain.frames(&off);
            frames.translate(&Vector3::new(stage, 0.0, 0.0));
            bent.add_truth(tick, &frames, stage);
        }
        let exact = exact.finish().unwrap();
        // The swept path is the tip's positions 1 mm apart: chords of a 0.4 m bend.
        assert!(exact.shape_deviation_max_m < 1e-5, "{exact:?}");
        assert!((exact.stage_travel_m - full).abs() < 1e-12);
        let bent = bent.finish().unwrap();
        assert!(bent.shape_deviation_max_m > 1e-3, "{bent:?}");
        assert!(bent.shape_deviation_mean_percent > 10.0 * exact.shape_deviation_mean_percent);
    }
}
