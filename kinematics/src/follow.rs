//! Follow-the-leader on an insertion stage (`[insertion]`): the stage carries the base
//! along its x axis, and every joint centre lies on the path the tip has swept, so the
//! body threads where the tip went (a bent pipe, a hole in a plate, between posts).
//!
//! The posture is exact, not searched. The base's origin is at (s, 0, 0), its first joint
//! centre D further along x. Each next joint centre (and last the tip) is the first point
//! of the path beyond the one before at the link's length from it, a sphere-path
//! intersection; the link's direction then fixes its universal joint's two angles (a
//! U-joint with no twist reaches any direction in front of it, on one branch within
//! ±90°). The tip's path is the x axis up to the straight arm's tip, then the configured
//! waypoints, the corners rounded to arcs (a polyline's corner would kink the joints'
//! motion as each centre passes it).

use crate::Chain;
use nalgebra::{Matrix3, Vector3};

/// A point of a path, m.
pub type Point = Vector3<f64>;

/// Arcs are cut into chords at most this long, m: 1.25 µm from the arc at R = 0.4 m.
const CHORD_M: f64 = 0.002;

/// Why a posture cannot follow the path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FollowError {
    #[error("the path's corner at {corner} needs {needs_m:.3} m of straight either side to round to insertion.bend_radius_m, and has {has_m:.3} m")]
    CornerTooTight { corner: String, needs_m: f64, has_m: f64 },
    #[error("the path turns back on itself at {corner}")]
    TurnsBack { corner: String },
    #[error("the path goes on {beyond_m:.3} m past where the tip is when the base's first joint reaches the first bend (stage {stage_m:.4} m): a base on a linear stage follows no further")]
    TooLong { stage_m: f64, beyond_m: f64 },
    #[error("at stage {stage_m:.4} m the path ends before joint centre {joint} (the tip is N + 1): it is {path_m:.3} m long")]
    PathEnds { stage_m: f64, joint: usize, path_m: f64 },
    #[error("at stage {stage_m:.4} m the base's first joint ({at_m:.4} m along the axis) would leave the straight lead-in, which ends {lead_in_m:.4} m along it: a base on a linear stage cannot follow a bend")]
    BaseLeavesAxis { stage_m: f64, at_m: f64, lead_in_m: f64 },
    #[error("stage {stage_m} m is below the stage's retracted end (0)")]
    BehindStart { stage_m: f64 },
}

/// Corner `k` of the path's corners (the base's origin, the straight tip, the waypoints).
fn corner_name(k: usize) -> String {
    match k {
        1 => String::from("the straight arm's tip"),
        _ => format!("insertion.path_m[{}]", k - 2),
    }
}

/// A path as a dense polyline with its arc length at each point.
#[derive(Debug, Clone)]
pub struct LeaderPath {
    points: Vec<Vector3<f64>>,
    arc: Vec<f64>,
    /// Arc length where the straight lead-in along x ends (the first bend begins).
    lead_in_m: f64,
}

impl LeaderPath {
    /// The tip's path of an arm `straight_length_m` long: the x axis from the base's
    /// origin to the straight tip, then `waypoints`, every corner rounded to `bend_radius_m`.
    pub fn new(straight_length_m: f64, waypoints: &[[f64; 3]], bend_radius_m: f64) -> Result<Self, FollowError> {
        let mut corners = vec![Vector3::zeros(), Vector3::new(straight_length_m, 0.0, 0.0)];
        corners.extend(waypoints.iter().map(|w| Vector3::from(*w)));
        // Each interior corner k is cut back by t_k = R·tan(θ_k/2) along both pieces.
        let cut: Vec<f64> = (0..corners.len())
            .map(|k| {
                if k == 0 || k + 1 == corners.len() {
                    return Ok(0.0);
                }
                let (a, b) = ((corners[k] - corners[k - 1]).normalize(), (corners[k + 1] - corners[k]).normalize());
                let turn = a.dot(&b).clamp(-1.0, 1.0).acos();
                if turn > std::f64::consts::PI - 1e-6 {
                    return Err(FollowError::TurnsBack { corner: corner_name(k) });
                }
                Ok(bend_radius_m * (turn / 2.0).tan())
            })
            .collect::<Result<_, _>>()?;
        // Both ends' roundings must fit on each straight piece.
        for k in 0..corners.len() - 1 {
            let piece = (corners[k + 1] - corners[k]).norm();
            if cut[k] + cut[k + 1] > piece + 1e-12 {
                let (tight, other) = if cut[k] >= cut[k + 1] { (k, k + 1) } else { (k + 1, k) };
                let has_m = (piece - cut[other]).max(0.0);
                return Err(FollowError::CornerTooTight { corner: corner_name(tight), needs_m: cut[tight], has_m });
            }
        }
        let mut points = vec![corners[0]];
        for k in 1..corners.len() {
            if cut[k] == 0.0 || k + 1 == corners.len() {
                points.push(corners[k]);
                continue;
            }
            let (a, b) = ((corners[k] - corners[k - 1]).normalize(), (corners[k + 1] - corners[k]).normalize());
            let entry = corners[k] - a * cut[k];
            points.push(entry);
            // The arc from entry to exit about the centre on the inside of the turn.
            let turn = a.dot(&b).clamp(-1.0, 1.0).acos();
            let inward = (b - a * a.dot(&b)).normalize();
            let centre = entry + inward * bend_radius_m;
            let pieces = ((turn * bend_radius_m / CHORD_M).ceil() as usize).max(1);
            for j in 1..=pieces {
                let phi = turn * j as f64 / pieces as f64;
                points.push(centre + (-inward * phi.cos() + a * phi.sin()) * bend_radius_m);
            }
        }
        let mut path = Self::from_points(points);
        // The lead-in ends where the path first turns off the x axis.
        let straight = path.points.windows(2).zip(&path.arc).find(|(w, _)| {
            let d = (w[1] - w[0]).normalize();
            (d.x - 1.0).abs() > 1e-12
        });
        path.lead_in_m = straight.map_or(path.length(), |(_, &s)| s);
        Ok(path)
    }

    /// A path through `points` as they are (a swept tip's, say), its arc measured along them.
    pub fn from_points(points: Vec<Vector3<f64>>) -> Self {
        let mut arc = Vec::with_capacity(points.len());
        let mut s = 0.0;
        for (k, p) in points.iter().enumerate() {
            if k > 0 {
                s += (p - points[k - 1]).norm();
            }
            arc.push(s);
        }
        Self { points, arc, lead_in_m: 0.0 }
    }

    /// One more point at its end (a path being swept).
    pub fn push(&mut self, p: Vector3<f64>) {
        let s = self.points.last().map_or(0.0, |last| self.length() + (p - last).norm());
        self.points.push(p);
        self.arc.push(s);
    }

    pub fn length(&self) -> f64 {
        self.arc.last().copied().unwrap_or(0.0)
    }

    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    /// Arc length where the straight lead-in along x ends.
    pub fn lead_in_m(&self) -> f64 {
        self.lead_in_m
    }

    /// The point at arc length `s` (clamped to the path).
    pub fn at(&self, s: f64) -> Vector3<f64> {
        let k = self.segment_of(s);
        let (a, b) = (self.points[k], self.points[k + 1]);
        let len = self.arc[k + 1] - self.arc[k];
        let t = if len > 0.0 { ((s - self.arc[k]) / len).clamp(0.0, 1.0) } else { 0.0 };
        a + (b - a) * t
    }

    /// The segment arc length `s` falls in.
    fn segment_of(&self, s: f64) -> usize {
        let k = self.arc.partition_point(|&a| a <= s);
        k.saturating_sub(1).min(self.points.len().saturating_sub(2))
    }

    /// The first point past arc length `from` at distance `reach` from `centre` (which
    /// lies on the path at `from`): its arc length and position; None when the path ends
    /// first.
    pub fn reach(&self, from: f64, centre: &Vector3<f64>, reach: f64) -> Option<(f64, Vector3<f64>)> {
        for k in self.segment_of(from)..self.points.len() - 1 {
            let (a, b) = (self.points[k], self.points[k + 1]);
            let len = self.arc[k + 1] - self.arc[k];
            if len <= 0.0 {
                continue;
            }
            let u = (b - a) / len;
            // |a + t·u − c|² = reach²: the path leaves the sphere at the larger root.
            let w = a - centre;
            let (beta, gamma) = (u.dot(&w), w.norm_squared() - reach * reach);
            let disc = beta * beta - gamma;
            if disc < 0.0 {
                continue;
            }
            let t = -beta + disc.sqrt();
            let t0 = (from - self.arc[k]).max(0.0);
            if t >= t0 && t <= len {
                return Some((self.arc[k] + t, a + u * t));
            }
        }
        None
    }

    /// The axis of a pipe about this path whose mouth is `mouth_m` along the lead-in: the
    /// mouth, straight to where the path first bends (one piece: a square mouth), then
    /// the path's own points at least `spacing_m` apart (its straights stay whole, its
    /// arcs are sampled), and its end.
    pub fn bore_axis(&self, mouth_m: f64, spacing_m: f64) -> Vec<[f64; 3]> {
        let mut axis = vec![[mouth_m, 0.0, 0.0], [self.lead_in_m, 0.0, 0.0]];
        let last = self.points.len() - 1;
        for (k, p) in self.points.iter().enumerate() {
            let beyond_lead_in = self.arc[k] > self.lead_in_m + 1e-9;
            let apart = axis.last().is_none_or(|a| (p - Vector3::from(*a)).norm() >= spacing_m);
            if beyond_lead_in && (k == last || apart) {
                axis.push((*p).into());
            }
        }
        axis
    }

    /// The least distance from `p` to the path.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.points
            .windows(2)
            .map(|w| {
                let d = w[1] - w[0];
                let t =
                    if d.norm_squared() > 0.0 { ((p - w[0]).dot(&d) / d.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
                (w[0] + d * t - p).norm()
            })
            .fold(if self.points.len() == 1 { (self.points[0] - p).norm() } else { f64::INFINITY }, f64::min)
    }
}

/// The posture of follow-the-leader: the chain and its path.
#[derive(Debug, Clone)]
pub struct FollowTheLeader {
    chain: Chain,
    path: LeaderPath,
}

impl FollowTheLeader {
    pub fn new(chain: Chain, path: LeaderPath) -> Self {
        Self { chain, path }
    }

    /// From `[insertion]` of a validated config, for `chain`.
    pub fn of_config(chain: Chain, config: &cdhrm_shared::Config) -> Result<Self, FollowError> {
        let i = &config.insertion;
        let path = LeaderPath::new(chain.straight_length(), &i.path_m, i.bend_radius_m)?;
        Ok(Self::new(chain, path))
    }

    pub fn path(&self) -> &LeaderPath {
        &self.path
    }

    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The joint angles (2N) that put every joint centre and the tip on the path with the
    /// stage at `stage_m`, into `q`.
    pub fn posture_into(&self, stage_m: f64, q: &mut [f64]) -> Result<(), FollowError> {
        if stage_m.is_nan() || stage_m < 0.0 {
            return Err(FollowError::BehindStart { stage_m });
        }
        let n = self.chain.joints();
        let mut arc = stage_m + self.chain.centre_offset(0);
        if arc > self.path.lead_in_m + 1e-12 {
            return Err(FollowError::BaseLeavesAxis { stage_m, at_m: arc, lead_in_m: self.path.lead_in_m });
        }
        let mut centre = Vector3::new(arc, 0.0, 0.0);
        let mut rotation = Matrix3::identity();
        for i in 0..n {
            let link = self.chain.centre_to_next(i);
            let (s, next) = self.path.reach(arc, &centre, link).ok_or(FollowError::PathEnds {
                stage_m,
                joint: i + 2,
                path_m: self.path.length(),
            })?;
            let v: Vector3<f64> = rotation.transpose() * ((next - centre) / link);
            let (a, b) = Chain::angles_pointing(i, &v);
            q[2 * i] = a;
            q[2 * i + 1] = b;
            rotation *= Chain::local_rotation_of(i, a, b);
            (arc, centre) = (s, next);
        }
        Ok(())
    }

    /// The posture at `stage_m`, allocated.
    pub fn posture(&self, stage_m: f64) -> Result<Vec<f64>, FollowError> {
        let mut q = vec![0.0; self.chain.angle_count()];
        self.posture_into(stage_m, &mut q)?;
        Ok(q)
    }

    /// The stage's position that brings the tip to the path's end: the insertion the path
    /// needs (bisection: the tip's arc grows with the stage). The base's first joint may
    /// not pass the lead-in's end: a longer path is refused.
    pub fn full_insertion_m(&self) -> Result<f64, FollowError> {
        let mut q = vec![0.0; self.chain.angle_count()];
        self.posture_into(0.0, &mut q)?;
        let deepest = (self.path.lead_in_m - self.chain.centre_offset(0)).max(0.0);
        if self.posture_into(deepest, &mut q).is_ok() {
            let tip = self.chain.forward(&q).position + Vector3::new(deepest, 0.0, 0.0);
            let beyond = (self.path.at(self.path.length()) - tip).norm();
            if beyond > 1e-9 {
                return Err(FollowError::TooLong { stage_m: deepest, beyond_m: beyond });
            }
        }
        let (mut lo, mut hi) = (0.0, deepest);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            match self.posture_into(mid, &mut q) {
                Ok(()) => lo = mid,
                Err(FollowError::PathEnds { .. }) => hi = mid,
                Err(e) => return Err(e),
            }
        }
        Ok(lo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::ArmConfig;

    /// For an arm `length` long: on along x to 1.6 lengths, a 40° bend to the side and
    /// down of radius `length`, half a length on.
    fn bent_path(length: f64) -> LeaderPath {
        let turn = 40f64.to_radians();
        let corner = [1.6 * length, 0.0, 0.0];
        let on = 0.5 * length;
        let end = [corner[0] + on * turn.cos(), on * turn.sin() * 0.8, -on * turn.sin() * 0.6];
        LeaderPath::new(length, &[corner, end], length).unwrap()
    }

    #[test]
    fn every_joint_centre_and_the_tip_lie_on_the_path() {
        for joints in [1, 5, 10, 16] {
            let arm = ArmConfig::default().with_joints(joints);
            let chain = Chain::new(&arm);
            let path = bent_path(chain.straight_length());
            let ftl = FollowTheLeader::new(chain.clone(), path.clone());
            let full = ftl.full_insertion_m().unwrap();
            assert!(full > 0.9 * chain.straight_length(), "N = {joints}: {full}");
            for k in 0..=20 {
                let s = full * k as f64 / 20.0;
                let q = ftl.posture(s).unwrap();
                let mut frames = chain.frames(&q);
                frames.translate(&Vector3::new(s, 0.0, 0.0));
                for (i, c) in frames.centre.iter().enumerate() {
                    assert!(path.distance(c) < 1e-9, "N = {joints}, s = {s}: centre {i} off by {}", path.distance(c));
                }
                let tip = frames.end().position;
                assert!(path.distance(&tip) < 1e-9, "N = {joints}: tip off by {}", path.distance(&tip));
            }
            // At full insertion the tip is at the path's end.
            let mut frames = chain.frames(&ftl.posture(full).unwrap());
            frames.translate(&Vector3::new(full, 0.0, 0.0));
            assert!((frames.end().position - path.points().last().unwrap()).norm() < 1e-6);
        }
    }

    #[test]
    fn the_straight_arm_is_the_start_and_a_stage_beyond_the_lead_in_is_refused() {
        let chain = Chain::new(&ArmConfig::default());
        let ftl = FollowTheLeader::new(chain.clone(), bent_path(chain.straight_length()));
        assert!(ftl.posture(0.0).unwrap().iter().all(|a| a.abs() < 1e-12));
        assert!(matches!(ftl.posture(0.9), Err(FollowError::BaseLeavesAxis { .. })));
        assert!(matches!(ftl.posture(-0.01), Err(FollowError::BehindStart { .. })));
    }

    #[test]
    fn corners_that_cannot_be_rounded_are_named() {
        let err = LeaderPath::new(0.65, &[[0.70, 0.0, 0.0], [0.70, 0.3, 0.0]], 0.4).unwrap_err();
        assert!(matches!(&err, FollowError::CornerTooTight { corner, .. } if corner == "insertion.path_m[0]"), "{err}");
        let err = LeaderPath::new(0.65, &[[0.9, 0.0, 0.0], [0.7, 0.0, 0.0]], 0.1).unwrap_err();
        assert!(matches!(&err, FollowError::TurnsBack { corner } if corner == "insertion.path_m[0]"), "{err}");
        // A path longer than the lead-in lets the arm follow is refused whole.
        let chain = Chain::new(&ArmConfig::default());
        let long = LeaderPath::new(0.65, &[[0.8, 0.0, 0.0], [0.8, 1.0, 0.0]], 0.1).unwrap();
        let err = FollowTheLeader::new(chain, long).full_insertion_m().unwrap_err();
        assert!(matches!(err, FollowError::TooLong { .. }), "{err}");
    }

    #[test]
    fn the_rounded_corner_is_a_tangent_arc_of_the_radius() {
        let path = LeaderPath::new(0.65, &[[1.0, 0.0, 0.0], [1.0 + 0.3, 0.3, 0.0]], 0.2).unwrap();
        // The 45° corner is cut back by 0.2·tan(22.5°) and bends about (1 − 0.0828, 0.2).
        let cut = 0.2 * (22.5f64.to_radians()).tan();
        let centre = Vector3::new(1.0 - cut, 0.2, 0.0);
        assert!((path.lead_in_m() - (1.0 - cut)).abs() < 1e-9);
        let arc_m = 0.2 * 45f64.to_radians();
        let mut on_arc = 0;
        for k in 0..=100 {
            let p = path.at(path.lead_in_m() + arc_m * k as f64 / 100.0);
            // Chords of at most 2 mm sit within 2.5 µm inside the arc.
            assert!(((p - centre).norm() - 0.2).abs() < 2.5e-6, "{p}");
            on_arc += 1;
        }
        assert_eq!(on_arc, 101);
        // It leaves the arc along the second piece.
        let after = path.at(path.lead_in_m() + arc_m + 0.05) - path.at(path.lead_in_m() + arc_m);
        assert!((after.normalize() - Vector3::new(1.0, 1.0, 0.0).normalize()).norm() < 1e-9);
    }
}
