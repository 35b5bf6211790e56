//! Paths (lines, arcs, board writing, waypoint files), their time scaling, and the
//! whole-trajectory check that runs before anything moves.
//!
//! Time scaling: every segment is rest-to-rest with the minimum-jerk (quintic) profile
//! s(τ) = L·(10τ³ − 15τ⁴ + 6τ⁵), whose peaks are 1.875·L/T in speed, 5.774·L/T² in
//! acceleration and 60·L/T³ in jerk; T is the shortest whole number of ticks that keeps
//! all three within the limits (arcs add their centripetal acceleration, so their T is
//! stretched until the sampled total acceleration fits). Stopping at every vertex is
//! what a pen on a board does at a letter's corners, and it keeps every limit exact.

use crate::font;
use cdhrm_kinematics::{Chain, IkSolver, IkTarget};
use cdhrm_shared::config::{BoardConfig, GripperConfig, PlannerConfig};
use cdhrm_shared::Config;
use nalgebra::Vector3;
use std::path::Path;

/// One piece of path.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Line {
        from: Vector3<f64>,
        to: Vector3<f64>,
    },
    /// Circle arc about `center` in the plane spanned by unit vectors `e1`, `e2`.
    Arc {
        center: Vector3<f64>,
        radius: f64,
        e1: Vector3<f64>,
        e2: Vector3<f64>,
        start_rad: f64,
        sweep_rad: f64,
    },
}

impl Shape {
    pub fn length(&self) -> f64 {
        match self {
            Shape::Line { from, to } => (to - from).norm(),
            Shape::Arc { radius, sweep_rad, .. } => radius * sweep_rad.abs(),
        }
    }

    /// Point and unit tangent at arc length `s`.
    fn at(&self, s: f64) -> (Vector3<f64>, Vector3<f64>) {
        match self {
            Shape::Line { from, to } => {
                let l = (to - from).norm();
                let dir = if l > 0.0 { (to - from) / l } else { Vector3::zeros() };
                (from + dir * s, dir)
            }
            Shape::Arc { center, radius, e1, e2, start_rad, sweep_rad } => {
                let theta = start_rad + sweep_rad.signum() * s / radius;
                let (sn, cs) = theta.sin_cos();
                let p = center + (e1 * cs + e2 * sn) * *radius;
                let t = (-e1 * sn + e2 * cs) * sweep_rad.signum();
                (p, t)
            }
        }
    }

    pub fn start(&self) -> Vector3<f64> {
        self.at(0.0).0
    }
    pub fn end(&self) -> Vector3<f64> {
        self.at(self.length()).0
    }

    fn radius(&self) -> Option<f64> {
        match self {
            Shape::Line { .. } => None,
            Shape::Arc { radius, .. } => Some(*radius),
        }
    }
}

/// A shape with its tool state and, for waypoint files with times, a fixed duration.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub shape: Shape,
    pub tool_down: bool,
    pub duration_s: Option<f64>,
}

impl Segment {
    pub fn line(from: Vector3<f64>, to: Vector3<f64>, tool_down: bool) -> Self {
        Self { shape: Shape::Line { from, to }, tool_down, duration_s: None }
    }
}

/// One tick of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub tool_down: bool,
    /// The insertion stage's position, m (a follow-the-leader task's; 0 otherwise).
    pub stage_m: f64,
}

#[derive(Debug, Clone)]
pub struct Trajectory {
    pub dt: f64,
    pub samples: Vec<Sample>,
}

impl Trajectory {
    /// Sample `k` as a refusal names it: index, time and position.
    pub fn point_name(&self, k: usize) -> String {
        let s = &self.samples[k];
        format!("point {k} (t = {:.3} s, [{:.4}, {:.4}, {:.4}] m)", s.t, s.position.x, s.position.y, s.position.z)
    }
}

/// Quintic rest-to-rest profile: (s/L, ds/dt·T/L, d²s/dt²·T²/L) at τ.
fn quintic(tau: f64) -> (f64, f64, f64) {
    let (t2, t3) = (tau * tau, tau * tau * tau);
    (
        10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2,
        30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2,
        60.0 * tau - 180.0 * t2 + 120.0 * t3,
    )
}

/// Shortest duration of `shape` within the limits, in whole ticks of `dt`.
fn duration_ticks(shape: &Shape, limits: &PlannerConfig, dt: f64) -> usize {
    let l = shape.length();
    if l == 0.0 {
        return 0;
    }
    let mut t = (1.875 * l / limits.max_speed_m_s)
        .max((5.7735 * l / limits.max_accel_m_s2).sqrt())
        .max((60.0 * l / limits.max_jerk_m_s3).cbrt());
    if let Some(r) = shape.radius() {
        // Stretch until tangential and centripetal acceleration together fit.
        let peak = |t: f64| {
            (0..=200)
                .map(|k| {
                    let (_, v, a) = quintic(k as f64 / 200.0);
                    let (v, a) = (v * l / t, a * l / (t * t));
                    (a * a + (v * v / r).powi(2)).sqrt()
                })
                .fold(0.0, f64::max)
        };
        while peak(t) > limits.max_accel_m_s2 {
            t *= 1.02;
        }
    }
    (t / dt).ceil() as usize
}

/// Time-scale `segments` from rest to rest, with `settle_s` of rest before and after.
pub fn time_scale(segments: &[Segment], limits: &PlannerConfig, dt: f64) -> Trajectory {
    let settle = (limits.settle_s / dt).round() as usize;
    let first = segments.first().map_or(Vector3::zeros(), |s| s.shape.start());
    let rest = |p: Vector3<f64>, tool_down: bool| Sample {
        t: 0.0,
        position: p,
        velocity: Vector3::zeros(),
        tool_down,
        stage_m: 0.0,
    };
    let mut samples = vec![rest(first, segments.first().is_some_and(|s| s.tool_down)); settle + 1];
    for seg in segments {
        let n = match seg.duration_s {
            Some(d) => (d / dt).round().max(1.0) as usize,
            None => duration_ticks(&seg.shape, limits, dt),
        };
        let (l, big_t) = (seg.shape.length(), n as f64 * dt);
        for k in 1..=n {
            let (s, v, _) = quintic(k as f64 / n as f64);
            let (p, tangent) = seg.shape.at(s * l);
            samples.push(Sample {
                t: 0.0,
                position: p,
                velocity: tangent * (v * l / big_t),
                tool_down: seg.tool_down,
                stage_m: 0.0,
            });
        }
    }
    // The final rest keeps the tool as the last segment left it (a gripper holding an
    // object keeps holding it).
    let last = samples.last().map_or((first, false), |s| (s.position, s.tool_down));
    samples.extend(std::iter::repeat_n(rest(last.0, last.1), settle));
    for (k, s) in samples.iter_mut().enumerate() {
        s.t = k as f64 * dt;
    }
    Trajectory { dt, samples }
}

/// Strokes of the board text as 3-D segments, starting from `start`: pen-up moves at
/// `pen_lift_m` in front of the board, strokes on it. Text runs along −y so that it
/// reads left to right seen from the arm's base; letters stand along +z.
pub fn board_segments(board: &BoardConfig, start: Vector3<f64>) -> Result<Vec<Segment>, crate::PlanError> {
    let strokes = font::text_strokes(&board.text)?;
    if strokes.is_empty() {
        return Err(format!("board.text = {:?}: nothing to write", board.text).into());
    }
    let scale = board.letter_height_m / font::HEIGHT;
    let half_width = font::text_width(&board.text) * scale / 2.0;
    let on_board = |(gx, gy): (f64, f64)| {
        Vector3::new(
            board.distance_m,
            board.center_y_m + half_width - gx * scale,
            board.center_z_m - font::HEIGHT * scale / 2.0 + gy * scale,
        )
    };
    let lift = Vector3::new(-board.pen_lift_m, 0.0, 0.0);
    let mut segments = Vec::new();
    let mut at = start;
    for stroke in strokes {
        let (Some(&first), Some(&last)) = (stroke.first(), stroke.last()) else { continue };
        let first = on_board(first);
        segments.push(Segment::line(at, first + lift, false));
        segments.push(Segment::line(first + lift, first, false));
        for pair in stroke.windows(2) {
            segments.push(Segment::line(on_board(pair[0]), on_board(pair[1]), true));
        }
        let end = on_board(last);
        segments.push(Segment::line(end, end + lift, false));
        at = end + lift;
    }
    // Drop zero-length moves (a stroke that starts where the last pen-up ended).
    segments.retain(|s| s.shape.length() > 1e-12);
    Ok(segments)
}

/// A circle arc in the board plane (x = center.x), from `start_deg` sweeping `sweep_deg`
/// (degrees at the edge, radians inside), reached from `start` by a pen-up line.
pub fn arc_segments(
    start: Vector3<f64>,
    center: Vector3<f64>,
    radius: f64,
    start_deg: f64,
    sweep_deg: f64,
) -> Result<Vec<Segment>, crate::PlanError> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(format!("--radius = {radius}: must be finite and > 0").into());
    }
    for (field, v) in [("--start-deg", start_deg), ("--sweep-deg", sweep_deg)] {
        if !v.is_finite() {
            return Err(format!("{field} = {v} is not finite").into());
        }
    }
    let arc = Shape::Arc {
        center,
        radius,
        e1: Vector3::y(),
        e2: Vector3::z(),
        start_rad: start_deg.to_radians(),
        sweep_rad: sweep_deg.to_radians(),
    };
    Ok(vec![Segment::line(start, arc.start(), false), Segment { shape: arc, tool_down: true, duration_s: None }])
}

/// SET3, picking the object up: from `start` through the approach points to above the
/// object, down onto it, a dwell while the gripper closes, back up through the approach
/// points in reverse and out to the lift point, a last dwell. The segments' `tool_down` is the gripper: closed from the dwell
/// on. (The container's walls are checked on the result by `scene::check_scene`.)
pub fn grasp_segments(gripper: &GripperConfig, start: Vector3<f64>) -> Vec<Segment> {
    let object = Vector3::from(gripper.object_position_m);
    let above = object + Vector3::new(0.0, 0.0, gripper.approach_height_m);
    let lift = Vector3::from(gripper.lift_to_m);
    let dwell = |p: Vector3<f64>, seconds: f64| Segment {
        shape: Shape::Line { from: p, to: p },
        tool_down: true,
        duration_s: Some(seconds),
    };
    let mut segments = Vec::new();
    let mut at = start;
    for via in &gripper.approach_via_m {
        let p = Vector3::from(*via);
        segments.push(Segment::line(at, p, false));
        at = p;
    }
    segments.push(Segment::line(at, above, false));
    segments.push(Segment::line(above, object, false));
    // The jaws close in close_time_s; 0.2 s more so that they have, before lifting.
    segments.push(dwell(object, gripper.close_time_s + 0.2));
    segments.push(Segment::line(object, above, true));
    at = above;
    for via in gripper.approach_via_m.iter().rev() {
        let p = Vector3::from(*via);
        segments.push(Segment::line(at, p, true));
        at = p;
    }
    segments.push(Segment::line(at, lift, true));
    segments.push(dwell(lift, 0.5));
    segments.retain(|s| s.shape.length() > 1e-12 || s.duration_s.is_some());
    segments
}

/// Out-of-plane offsets, m, of the bowed first moves the planner tries when the straight
/// one is refused (see [`bowed_approach`]), in order.
pub const APPROACH_BOWS_M: [f64; 4] = [0.005, -0.005, 0.02, -0.02];

/// `segments` with the first move (a line without a fixed duration) bowed through a via
/// point `bow_m` off its middle, across the plane of the move and the base axis; None
/// if the first segment is not such a line.
///
/// Why: a move that starts at the straight arm's tip, as every task does, lies in a
/// plane through the base axis, and the least-bending posture of points in such a plane
/// is planar. Where reaching on in the plane needs more bend than the joints' limits
/// give (a short arm pulling its tip back toward its base, e.g. N = 4 reaching a circle
/// near its axis), the planar posture family ends, and the only postures that reach on
/// are out of the plane: the joint path would jump. A move a few millimetres out of
/// the plane takes the out-of-plane posture from its start.
pub fn bowed_approach(segments: &[Segment], bow_m: f64) -> Option<Vec<Segment>> {
    let first = segments.first()?;
    let Shape::Line { from, to } = first.shape else { return None };
    if first.duration_s.is_some() {
        return None;
    }
    let chord = to - from;
    let across = Vector3::x().cross(&chord);
    let normal = if across.norm() > 1e-9 { across.normalize() } else { Vector3::z() };
    let via = from + chord / 2.0 + normal * bow_m;
    let mut bowed = vec![Segment::line(from, via, first.tool_down), Segment::line(via, to, first.tool_down)];
    bowed.extend_from_slice(&segments[1..]);
    Some(bowed)
}

/// Waypoints from a CSV (header `x,y,z[,tool_down][,t]`) or TOML (`[[waypoint]]` with the
/// same keys) file, as lines from `start` through every point. With `t` (seconds from
/// the first waypoint) the durations are the file's and the check may refuse them.
pub fn waypoint_segments(path: &Path, start: Vector3<f64>) -> Result<Vec<Segment>, crate::PlanError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {name}: {e}"))?;
    let rows: Vec<Waypoint> = if path.extension().is_some_and(|e| e == "toml") {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            waypoint: Vec<Waypoint>,
        }
        toml::from_str::<File>(&text).map_err(|e| format!("{name}: {e}"))?.waypoint
    } else {
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
        let mut rows = Vec::new();
        for (i, record) in reader.deserialize::<Waypoint>().enumerate() {
            rows.push(record.map_err(|e| format!("{name} row {}: {e}", i + 1))?);
        }
        rows
    };
    if rows.is_empty() {
        return Err(format!("{name}: no waypoints").into());
    }
    let mut segments = Vec::new();
    let mut at = start;
    let mut last_t: Option<f64> = None;
    for (i, w) in rows.iter().enumerate() {
        let row = i + 1;
        for (field, v) in [("x", w.x), ("y", w.y), ("z", w.z)] {
            if !v.is_finite() {
                return Err(format!("{name} row {row}: {field} = {v} is not finite").into());
            }
        }
        let p = Vector3::new(w.x, w.y, w.z);
        let mut seg = Segment::line(at, p, w.tool_down.unwrap_or(false));
        if let Some(t) = w.t {
            if !t.is_finite() || last_t.is_some_and(|l| t <= l) || (last_t.is_none() && t < 0.0) {
                return Err(
                    format!("{name} row {row}: t = {t} must be finite and after the previous waypoint's").into()
                );
            }
            if let Some(l) = last_t {
                seg.duration_s = Some(t - l);
            }
            last_t = Some(t);
        }
        segments.push(seg);
        at = p;
    }
    segments.retain(|s| s.shape.length() > 1e-12 || s.duration_s.is_some());
    Ok(segments)
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Waypoint {
    x: f64,
    y: f64,
    z: f64,
    #[serde(default, deserialize_with = "flag")]
    tool_down: Option<bool>,
    #[serde(default)]
    t: Option<f64>,
}

fn flag<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<bool>, D::Error> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Flag {
        B(bool),
        N(u8),
        S(String),
    }
    Ok(match Option::<Flag>::deserialize(d)? {
        None => None,
        Some(Flag::B(b)) => Some(b),
        Some(Flag::N(n)) => Some(n != 0),
        Some(Flag::S(s)) => match s.as_str() {
            "" => None,
            "1" | "true" | "down" => Some(true),
            "0" | "false" | "up" => Some(false),
            other => return Err(serde::de::Error::custom(format!("tool_down = '{other}' is not 0/1/true/false"))),
        },
    })
}

use serde::Deserialize as _;

/// What the whole-trajectory check found.
#[derive(Debug, Clone)]
pub struct CheckReport {
    pub peak_speed_m_s: f64,
    pub peak_accel_m_s2: f64,
    pub worst_ik_error_m: f64,
    pub duration_s: f64,
    /// The joint angles of every sample, as the check's IK found them (warm-started as
    /// the solver process will): what the scene check evaluates the statics at.
    pub angles: Vec<Vec<f64>>,
    /// Samples where the warm IK missed and a cold restart reached the point (a posture
    /// jump the solver process will make too, under its rate limit).
    pub ik_restarts: usize,
}

/// A distance for a message: mm above 1 mm, else µm, so that a small miss is not "0.00 mm".
fn format_distance(metres: f64) -> String {
    if metres >= 1e-3 {
        format!("{:.2} mm", metres * 1e3)
    } else {
        format!("{:.2} µm", metres * 1e6)
    }
}

/// The whole trajectory, checked before the first setpoint leaves: every sample finite,
/// within speed and acceleration limits (sampled, with 2% for the discretisation), and
/// reachable (IK along the path, warm-started as the solver process will). A refusal
/// names the first bad point.
pub fn check(traj: &Trajectory, config: &Config, chain: &Chain) -> Result<CheckReport, crate::PlanError> {
    let limits = &config.planner;
    let s = &traj.samples;
    let where_ = |k: usize| traj.point_name(k);
    for (k, sample) in s.iter().enumerate() {
        if !sample.position.iter().chain(sample.velocity.iter()).all(|v| v.is_finite()) {
            return Err(format!("{} is not finite", where_(k)).into());
        }
    }
    let (mut peak_v, mut peak_a) = (0.0_f64, 0.0_f64);
    for (k, v, a) in tip_motion(traj) {
        if v > limits.max_speed_m_s * 1.02 {
            return Err(format!(
                "{} moves at {v:.4} m/s, above planner.max_speed_m_s = {}",
                where_(k),
                limits.max_speed_m_s
            )
            .into());
        }
        if a > limits.max_accel_m_s2 * 1.02 {
            return Err(format!(
                "{} accelerates at {a:.4} m/s², above planner.max_accel_m_s2 = {}",
                where_(k),
                limits.max_accel_m_s2
            )
            .into());
        }
        peak_v = peak_v.max(v);
        peak_a = peak_a.max(a);
    }
    let mut solver = IkSolver::of_stream(chain.clone(), traj.dt, config);
    let mut q = vec![0.0; chain.angle_count()];
    let mut worst = 0.0_f64;
    let mut angles = Vec::with_capacity(s.len());
    let mut restarts = 0;
    for (k, sample) in s.iter().enumerate() {
        // Warm-started as the solver process will, with the same cold fallback.
        let solution = solver
            .solve_or_restart(&IkTarget::position(sample.position), &q)
            .map_err(|source| crate::PlanError::Ik { at: where_(k), source })?;
        if !solution.reachable {
            return Err(format!(
                "{} is unreachable: the nearest reachable point found is {} away (the straight arm reaches {:.4} m; {} joints within their limits)",
                where_(k),
                format_distance(solution.position_error_m),
                chain.straight_length(),
                chain.joints()
            ).into());
        }
        restarts += usize::from(solution.restarted);
        worst = worst.max(solution.position_error_m);
        q = solution.angles;
        angles.push(q.clone());
    }
    Ok(CheckReport {
        ik_restarts: restarts,
        peak_speed_m_s: peak_v,
        peak_accel_m_s2: peak_a,
        worst_ik_error_m: worst,
        duration_s: s.last().map_or(0.0, |x| x.t),
        angles,
    })
}

/// The tip's speed and acceleration at each inner sample k, by central differences:
/// (k, m/s, m/s²).
pub fn tip_motion(traj: &Trajectory) -> impl Iterator<Item = (usize, f64, f64)> + '_ {
    let (s, dt) = (&traj.samples, traj.dt);
    (1..s.len().saturating_sub(1)).map(move |k| {
        let v = (s[k + 1].position - s[k - 1].position).norm() / (2.0 * dt);
        let a = (s[k + 1].position - 2.0 * s[k].position + s[k - 1].position).norm() / (dt * dt);
        (k, v, a)
    })
}

/// The fastest and the most accelerated cable along the check's joint path.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct CableMotion {
    /// 1-based cable and its speed, m/s.
    pub fastest_cable: usize,
    pub peak_speed_m_s: f64,
    /// 1-based cable and its acceleration, m/s².
    pub most_accelerated_cable: usize,
    pub peak_accel_m_s2: f64,
}

/// The cable motion the check's joint path asks for, or a refusal naming the point where
/// a cable would have to move faster than `max_speed_m_s` (the solver's rate limit would
/// leave the path). Accelerations are reported, not refused: the IK path kinks where a
/// joint limit engages, a few m/s² of cable for a tick (on the prototype's "ZJU" too),
/// and the drive's speed loop rounds them off. Differences over one tick of the IK path,
/// which is smooth to ~1e-12 m.
#[allow(clippy::needless_range_loop)] // cable r of the last three samples
pub fn check_cable_motion(
    traj: &Trajectory,
    angles: &[Vec<f64>],
    chain: &Chain,
    max_speed_m_s: f64,
) -> Result<CableMotion, crate::PlanError> {
    let mut frames = cdhrm_kinematics::Frames::default();
    let cables = chain.cable_count();
    let mut history: Vec<Vec<f64>> = Vec::with_capacity(3);
    let mut motion = CableMotion::default();
    for (k, q) in angles.iter().enumerate() {
        chain.frames_into(q, &mut frames);
        let mut now = vec![0.0; cables];
        chain.cable_displacements_from(&frames, &mut now);
        history.push(now);
        if history.len() > 3 {
            history.remove(0);
        }
        let n = history.len();
        for r in 0..cables {
            if n >= 2 {
                let speed = (history[n - 1][r] - history[n - 2][r]).abs() / traj.dt;
                if speed > max_speed_m_s {
                    return Err(format!(
                        "{}: cable {} would have to move at {:.1} mm/s, above {:.1} mm/s (the solver sends at most 90 % of the slider's top speed): the joint path jumps there",
                        traj.point_name(k),
                        r + 1,
                        speed * 1e3,
                        max_speed_m_s * 1e3
                    ).into());
                }
                if speed > motion.peak_speed_m_s {
                    (motion.fastest_cable, motion.peak_speed_m_s) = (r + 1, speed);
                }
            }
            if n == 3 {
                let accel = (history[2][r] - 2.0 * history[1][r] + history[0][r]).abs() / (traj.dt * traj.dt);
                if accel > motion.peak_accel_m_s2 {
                    (motion.most_accelerated_cable, motion.peak_accel_m_s2) = (r + 1, accel);
                }
            }
        }
    }
    Ok(motion)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::ArmConfig;

    fn limits() -> PlannerConfig {
        PlannerConfig::default()
    }

    #[test]
    fn line_respects_every_limit_and_ends_at_rest() {
        let seg = Segment::line(Vector3::new(0.6, 0.0, 0.0), Vector3::new(0.6, 0.1, 0.0), true);
        let traj = time_scale(&[seg], &limits(), 1e-3);
        let report = check(&traj, &Config::default(), &Chain::new(&ArmConfig::default())).unwrap();
        assert!(report.peak_speed_m_s <= 0.086 * 1.001, "{report:?}");
        assert!(report.peak_accel_m_s2 <= 0.43 * 1.02, "{report:?}");
        let last = traj.samples.last().unwrap();
        assert!((last.position - Vector3::new(0.6, 0.1, 0.0)).norm() < 1e-12);
        assert_eq!(last.velocity, Vector3::zeros());
    }

    #[test]
    fn arc_includes_centripetal_acceleration() {
        let segs = arc_segments(Vector3::new(0.6, 0.0, 0.0), Vector3::new(0.6, 0.0, 0.0), 0.005, 0.0, 360.0).unwrap();
        let traj = time_scale(&segs, &limits(), 1e-3);
        let report = check(&traj, &Config::default(), &Chain::new(&ArmConfig::default())).unwrap();
        assert!(report.peak_accel_m_s2 <= 0.43 * 1.02, "{report:?}");
        let end = traj.samples.last().unwrap().position;
        assert!((end - Vector3::new(0.6, 0.005, 0.0)).norm() < 1e-9, "full circle returns: {end:?}");
    }

    #[test]
    fn board_text_is_on_the_board_with_pen_up_moves_in_front() {
        let board = BoardConfig::default();
        let segs = board_segments(&board, Vector3::new(0.65, 0.0, 0.0)).unwrap();
        for s in &segs {
            if s.tool_down {
                assert!((s.shape.start().x - board.distance_m).abs() < 1e-12);
                assert!((s.shape.end().x - board.distance_m).abs() < 1e-12);
            }
        }
        assert!(segs.iter().filter(|s| s.tool_down).count() >= 3 + 4 + 5);
    }

    #[test]
    fn too_fast_waypoints_and_unreachable_points_are_refused_with_the_point() {
        let dir = std::env::temp_dir().join(format!("cdhrm-planner-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let chain = Chain::new(&ArmConfig::default());
        let start = Vector3::new(0.6, 0.0, 0.0);
        let fast = dir.join("fast.csv");
        std::fs::write(&fast, "x,y,z,t\n0.6,0,0,0\n0.6,0.1,0,0.2\n").unwrap();
        let traj = time_scale(&waypoint_segments(&fast, start).unwrap(), &limits(), 1e-3);
        let e = check(&traj, &Config::default(), &chain).unwrap_err().to_string();
        assert!(e.contains("above planner.max_") && e.contains("point 301"), "{e}");
        let far = dir.join("far.toml");
        std::fs::write(&far, "[[waypoint]]\nx = 0.6\ny = 0.0\nz = 0.0\n[[waypoint]]\nx = 0.3\ny = 0.0\nz = 0.0\n")
            .unwrap();
        let traj = time_scale(&waypoint_segments(&far, start).unwrap(), &limits(), 1e-3);
        let e = check(&traj, &Config::default(), &chain).unwrap_err().to_string();
        assert!(e.contains("unreachable"), "{e}");
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "x,y,z\n0.6,0,0\n0.6,abc,0\n").unwrap();
        let e = waypoint_segments(&bad, start).unwrap_err().to_string();
        assert!(e.contains("row 2"), "{e}");
        std::fs::write(&bad, "x,y,z\n0.6,NaN,0\n").unwrap();
        let e = waypoint_segments(&bad, start).unwrap_err().to_string();
        assert!(e.contains("row 1: y = NaN is not finite"), "{e}");
    }

    /// N = 4 reaching a 16 mm circle whose start lies 16 mm off its axis: the straight
    /// first move from the straight arm's tip is in a plane through the base axis, the
    /// planar posture runs out of bend there and the joint path jumps (refused); bowed
    /// 5 mm out of that plane, the same task passes every check.
    #[test]
    fn a_first_move_bowed_out_of_its_plane_avoids_the_planar_postures_end() {
        let arm = ArmConfig::default().with_joints(4);
        let chain = Chain::new(&arm);
        let rate = cdhrm_shared::config::HardwareConfig::default().cable_rate_limit_m_s();
        let start = chain.forward(&[0.0; 8]).position;
        let centre = Vector3::new(0.464, 0.0, 0.0);
        let segs = arc_segments(start, centre, 0.016, 0.0, 360.0).unwrap();
        let passes = |segs: &[Segment]| {
            let traj = time_scale(segs, &limits(), 1e-3);
            let report = check(&traj, &Config::default(), &chain)?;
            check_cable_motion(&traj, &report.angles, &chain, rate)
        };
        let e = passes(&segs).unwrap_err().to_string();
        assert!(e.contains("the joint path jumps"), "{e}");
        let bowed = bowed_approach(&segs, APPROACH_BOWS_M[0]).unwrap();
        assert_eq!(bowed.len(), segs.len() + 1);
        let via = bowed[0].shape.end();
        // Off the plane of the base axis and the straight move, by the bow.
        let normal = Vector3::x().cross(&(segs[0].shape.end() - start)).normalize();
        assert!(((via - start).dot(&normal) - APPROACH_BOWS_M[0]).abs() < 1e-12);
        passes(&bowed).unwrap();
    }
}
