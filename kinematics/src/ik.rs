//! Inverse kinematics of the hyper-redundant chain: 2N angles for a 3-D target position,
//! optionally also the tool-axis direction (5 task rows).
//!
//! Two methods:
//!
//! * [`IkMethod::MinimumNorm`] (default): a damped Newton iteration on the analytic
//!   Jacobian that solves `min ½‖q‖²  subject to  x(q) = target, q within limits`. Each
//!   step takes the minimum-norm *posture* of the linearised constraint,
//!   `q⁺ = Jᵀ(JJᵀ + λ²I)⁻¹(e + J·q)`, rather than the minimum-norm *increment*, so its
//!   fixed points are exactly the constrained optimum's KKT points (q in the row space
//!   of J). This is the redundancy resolution: least total bending, which spreads the
//!   bend evenly along the arm instead of piling it on a few joints, and a solution that
//!   is a smooth function of the target (implicit function theorem), so a streamed path
//!   gives a smooth joint path with no drift from where the stream started. λ is adapted
//!   Levenberg-Marquardt style; joints at a limit that the step would push further out
//!   are frozen for that step (active set), and every iterate is clamped, so limits hold
//!   strictly. An unreachable target converges to the nearest reachable point (the
//!   damped least-squares fixed point) and is flagged.
//!
//! * [`IkMethod::Fabrik`]: geometric, in the spirit of the paper's Section 3.3: FABRIK on
//!   the joint centres, which sit 2D + H apart; after every backward pass, the forward
//!   pass turns each link direction into the universal joint's (a, b) exactly, clamps
//!   them to the limits, and rebuilds the chain from them, so every iterate is a real
//!   configuration. It is cheap per iteration but converges only linearly and leaves
//!   the posture to the seed, so it is kept as the comparison (see the `ik_compare`
//!   benchmark).

use crate::chain::{Chain, Frames};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Which IK algorithm to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IkMethod {
    #[default]
    MinimumNorm,
    Fabrik,
}

/// What the end-effector should reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkTarget {
    /// Position in the base frame, m.
    pub position: Vector3<f64>,
    /// Unit tool-axis direction, if it is also prescribed.
    pub direction: Option<Vector3<f64>>,
}

impl IkTarget {
    pub fn position(position: Vector3<f64>) -> Self {
        Self { position, direction: None }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub method: IkMethod,
    pub max_iterations: usize,
    /// Converged when the position error is below this, m.
    pub position_tolerance_m: f64,
    /// Converged when the tool-axis error is below this, rad.
    pub direction_tolerance_rad: f64,
    /// A result whose error is above this is flagged unreachable, m.
    pub reach_tolerance_m: f64,
    /// Weight of one radian of tool-axis error against one metre of position error, m.
    pub direction_weight_m: f64,
    /// Largest posture change of any angle in one step of a warm solve, rad.
    pub max_posture_step_rad: f64,
    /// Largest motion a posture change may give any point of the arm (joint centres,
    /// end plates) in one step of a warm solve, m: on a long arm many small angle
    /// changes add up along the links.
    pub max_posture_point_move_m: f64,
    /// How fast a warm solve's posture drift may slow down as it nears its optimum: the
    /// largest angle's drift per step is at most √(2·this·distance left), rad per step²
    /// (infinite: it stops at once). Stopping at once, a drift at its full rate ends in
    /// one tick and every cable's rate steps (on a 16-joint arm, by up to 2 mm/s: a slow
    /// cable's rate reverses and its drive's friction holds the slider for 8 ms).
    pub posture_braking_rad: f64,
    /// Largest length (2-norm over all angles) of one step, rad.
    pub max_step_rad: f64,
    /// Weight of the joint-limit barrier in the posture objective (0: least bending
    /// alone). The posture minimises Σ ½q² + margin·h²·(−ln(1 − u²)) over the angles,
    /// u = the angle's place in its range (−1 at one limit, 1 at the other), h = half the
    /// range: negligible mid-range (at u = 0.5 it adds 4 % to the curvature), it turns a
    /// joint away from its limit smoothly instead of letting it run into it, where the
    /// clamp would kink the joint path (and step the cable rates).
    pub limit_margin: f64,
    /// Weight of the obstacle barrier in the posture objective (see
    /// [`IkSolver::avoiding`]; 0: none). Each part of the body within
    /// `obstacle_reach_m` of the clearance it must keep from an obstacle adds
    /// weight·b(d), b(d) = −(d − r)²·ln(d/r), d its gap beyond that clearance, r the reach:
    /// zero with zero slope and curvature at the reach, so it starts softly, and rising
    /// without bound toward the clearance.
    pub obstacle_weight: f64,
    /// How far beyond the clearance the obstacle barrier reaches, m.
    pub obstacle_reach_m: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            method: IkMethod::MinimumNorm,
            max_iterations: 200,
            position_tolerance_m: 1e-12,
            direction_tolerance_rad: 1e-11,
            reach_tolerance_m: 1e-6,
            direction_weight_m: 0.1,
            max_step_rad: 0.5,
            max_posture_step_rad: 2e-3,
            max_posture_point_move_m: f64::INFINITY,
            posture_braking_rad: f64::INFINITY,
            limit_margin: LIMIT_MARGIN,
            obstacle_weight: OBSTACLE_WEIGHT,
            obstacle_reach_m: OBSTACLE_REACH_M,
        }
    }
}

/// Limits on one step's posture motion (see [`IkOptions`]): its largest angle change,
/// its largest point motion, and its braking.
#[derive(Debug, Clone, Copy)]
struct PostureCaps {
    angle: f64,
    point: f64,
    braking: f64,
}

impl PostureCaps {
    const NONE: PostureCaps = PostureCaps { angle: f64::INFINITY, point: f64::INFINITY, braking: f64::INFINITY };
}

/// Result of one solve. Always finite and within the joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    pub angles: Vec<f64>,
    /// Where the end-effector actually is for `angles`.
    pub position: Vector3<f64>,
    pub position_error_m: f64,
    /// Tool-axis error (0 when no direction was asked for), rad.
    pub direction_error_rad: f64,
    /// False when the target could not be reached within the reach tolerance; `angles`
    /// are then the nearest reachable configuration found.
    pub reachable: bool,
    pub iterations: usize,
    /// A warm solve missed and this is the nudged or cold solve it fell back to
    /// ([`IkSolver::solve_or_restart`]): the posture may have jumped from the seed's.
    pub restarted: bool,
}

/// Input the solver refuses, naming the field and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("{field}[{index}] = {value} is not finite")]
    NonFinite { field: &'static str, index: usize, value: f64 },
    #[error("seed has {got} angles, the arm has {expected} (2 per joint)")]
    SeedLength { expected: usize, got: usize },
    #[error("direction has zero length")]
    ZeroDirection,
}

/// Fastest posture change a streamed solve may make, rad/s per angle: the posture drift
/// toward least bending is real cable motion.
pub const STREAM_POSTURE_RATE_RAD_S: f64 = 0.02;
/// Fastest a streamed solve's posture change may move any point of the arm, m/s: the
/// drift is also links moving through water. At 0.02 rad/s per angle alone, a 64-joint
/// arm writing "Z" swung its middle at 0.75 m/s while its tip moved at 5 cm/s, and the
/// drag put 220 N more on a base cable.
pub const STREAM_POSTURE_SPEED_M_S: f64 = 0.02;

/// Default [`IkOptions::limit_margin`].
pub const LIMIT_MARGIN: f64 = 0.01;
/// Default [`IkOptions::obstacle_weight`] (`scene.avoidance_weight`'s default): at
/// half its reach the barrier's pull on a part 0.3 m out along the arm is about that of
/// 3 rad of bending on one angle, so the posture turns away well before the clearance.
/// The prototype writing "Z" past a rock its least-bending path passes 5.0 mm from:
/// at 30 the stream still came just inside the 10 mm clearance (refused), at 300 it
/// keeps 10.1 mm.
pub const OBSTACLE_WEIGHT: f64 = 300.0;
/// Default [`IkOptions::obstacle_reach_m`] (`scene.avoidance_reach_m`'s).
pub const OBSTACLE_REACH_M: f64 = 0.03;
/// The barrier's gap is taken as at least this share of its reach: inside the clearance
/// (a seed already too close) it pushes hard but stays finite.
const OBSTACLE_GAP_FLOOR: f64 = 1e-3;

/// Rows of the task: 3 of position, plus 2 of tool axis when it is prescribed.
const MAX_ROWS: usize = 5;
type Column = [f64; MAX_ROWS];

const LAMBDA_MIN: f64 = 1e-9;
const LAMBDA_MAX: f64 = 1e3;
/// Regularisation of the posture projector, m: keeps it bounded at singular poses
/// (its eigenvalues stay in [0, 1]) while exact elsewhere to ~(μ/σ)².
const POSTURE_DAMPING_M: f64 = 1e-9;
/// A posture this close to its optimum is left alone when already on target, rad.
const POSTURE_SETTLED_RAD: f64 = 1e-9;
/// Most warm passes [`IkSolver::settle_among_obstacles`] takes.
const SETTLE_PASSES: usize = 100;
/// Re-solves per step after stopping joints on their limits.
const MAX_CLAMP_PASSES: usize = 6;
/// Below this error a step that raises the error slightly is still taken: near the
/// constraint the posture steps move along it, and their second-order error is mended
/// by the next step.
const ACCEPT_BAND_M: f64 = 1e-5;
/// Below this task error the steps leave the posture alone (see `minimum_norm`), m.
const POLISH_BELOW_M: f64 = 1e-7;
/// Longest posture step a cold solve takes at once, in steps of its linear
/// convergence (see `minimum_norm`).
const MAX_EXTRAPOLATION: f64 = 10.0;
/// Task error, m, within which a long posture step, mended back toward the task, is
/// taken if it lowered the posture objective.
const EXTRAPOLATION_BAND_M: f64 = 1e-4;
/// See `minimum_norm`.
const POSTURE_FIGHTS: usize = 4;
/// FABRIK passes without a better error before it gives up (it creeps near the
/// straight pose, so it gets longer than the Newton method).
const FABRIK_STALL_STEPS: usize = 30;
/// Steps without a better error before an unreachable target is given up on.
const STALL_STEPS: usize = 8;
/// Angle of the bend put into an exactly straight seed, rad: at q = 0 the Jacobian has
/// no row along the arm, so a straight seed could never shorten the reach.
const STRAIGHT_SEED_BEND_RAD: f64 = 0.02;
/// Newton steps of the cold seed's arc bend (see `arc_bend`).
const ARC_NEWTON_STEPS: usize = 3;

/// See `solve_or_restart`: how far a missed warm seed is nudged out of its plane, rad.
const NUDGES_RAD: [f64; 3] = [0.01, 0.03, 0.1];

/// Restart seeds (bend per joint, turn of its plane), tried in order while the target
/// is not reached: toward the target harder, then curled away and back (an S or a hook).
const RESTART_SEEDS: [(f64, f64); 8] = [
    (0.15, 0.0),
    (0.3, 0.0),
    (0.15, std::f64::consts::PI),
    (0.15, std::f64::consts::FRAC_PI_2),
    (0.15, -std::f64::consts::FRAC_PI_2),
    (0.3, std::f64::consts::PI),
    (0.05, 0.0),
    (0.3, std::f64::consts::FRAC_PI_2),
];

/// Seeded random restarts after the fixed ones.
const RANDOM_RESTARTS: usize = 8;
const RANDOM_RESTART_SEED: u64 = 0x5eed;

/// A reusable solver: owns the chain and every buffer, so warm-started streaming
/// allocates nothing but the returned angles.
#[derive(Debug, Clone)]
pub struct IkSolver {
    chain: Chain,
    pub options: IkOptions,
    frames: Frames,
    trial_frames: Frames,
    columns: Vec<Column>,
    q: Vec<f64>,
    trial: Vec<f64>,
    /// Frames of the straight arm (q = 0), where every cold solve starts.
    straight: Frames,
    /// A trial mended back onto the task (see `corrected_trial`).
    corrected: Vec<f64>,
    corrected_frames: Frames,
    step: Vec<f64>,
    free: Vec<bool>,
    points: Vec<Vector3<f64>>,
    /// Per angle at the current iterate: the posture objective's gradient, and the
    /// inverse of its curvature (the metric both steps are taken in).
    posture_gradient: Vec<f64>,
    inverse_curvature: Vec<f64>,
    /// The posture part of the current step, per angle, before its gain.
    posture_step: Vec<f64>,
    /// The obstacles the posture keeps the body clear of (none: no barrier), and the
    /// barrier's curvature per angle before it joins the metric.
    avoidance: Option<Avoidance>,
    barrier_curvature: Vec<f64>,
    /// One part's distance gradient over the angles (scratch).
    gap_gradient: Vec<f64>,
}

/// What the obstacle barrier keeps the body from (see [`IkSolver::avoiding`]).
#[derive(Debug, Clone)]
struct Avoidance {
    obstacles: Vec<cdhrm_shared::scene::Obstacle>,
    /// Each obstacle's enclosing sphere, for the cheap test first.
    bounds: Vec<(Vector3<f64>, f64)>,
    body_radius_m: f64,
    clearance_m: f64,
}

impl Avoidance {
    /// Every part of the body within `reach` of the clearance it must keep from an
    /// obstacle, but the base's plate (no angle moves it): `each(part, p, n, gap)` with p
    /// the part's axis point closest to the obstacle, n the obstacle's outward normal
    /// there and gap its distance beyond the clearance, m. A part whose segment is far
    /// from an obstacle's enclosing sphere is passed over before the exact distance.
    fn near(&self, frames: &Frames, reach: f64, mut each: impl FnMut(usize, &Vector3<f64>, &Vector3<f64>, f64)) {
        let beyond = self.body_radius_m + self.clearance_m + reach;
        for (part, a, b) in crate::clearance::parts(frames).skip(1) {
            let (middle, half) = ((a + b) * 0.5, (b - a).norm() * 0.5);
            for (o, (centre, radius)) in self.obstacles.iter().zip(&self.bounds) {
                if (centre - middle).norm() - radius - half >= beyond {
                    continue;
                }
                let (distance, at) = crate::clearance::segment_distance(o, &a, &b);
                let gap = distance - self.body_radius_m - self.clearance_m;
                if gap < reach {
                    each(part, &at, &crate::clearance::outward_normal(o, &at), gap);
                }
            }
        }
    }
}

/// The obstacle barrier b(d) = −(d − r)²·ln(d/r) at gap `d` for reach `r`, with its
/// first and second derivatives: zero beyond the reach, and with the gap floored at
/// OBSTACLE_GAP_FLOOR·r (inside the clearance it pushes hard, but finitely).
fn obstacle_barrier(d: f64, r: f64) -> (f64, f64, f64) {
    if d >= r {
        return (0.0, 0.0, 0.0);
    }
    let d = d.max(OBSTACLE_GAP_FLOOR * r);
    let (e, l) = (d - r, (d / r).ln());
    (-e * e * l, -2.0 * e * l - e * e / d, -2.0 * l - 4.0 * e / d + e * e / (d * d))
}

/// Task error at one configuration.
#[derive(Debug, Clone, Copy)]
struct TaskError {
    rows: Column,
    position_m: f64,
    direction_rad: f64,
    /// Weighted norm of `rows`: what the iteration decreases.
    merit: f64,
}

/// The damping of a `minimum_norm` solve: the task's λ and the posture step's gain,
/// raised after a refused step and lowered after a taken one.
struct Damping {
    lambda: f64,
    posture_gain: f64,
    /// Posture steps that raised the error near the target (taken or refused): past
    /// POSTURE_FIGHTS the posture and the limits are at odds, and the solve finishes on
    /// the task alone.
    fights: usize,
    best_merit: f64,
    /// Accepted steps in a row that did not lower the error (an unreachable target).
    stalled: usize,
}

impl Damping {
    fn new(merit: f64) -> Self {
        Damping { lambda: LAMBDA_MIN, posture_gain: 1.0, fights: 0, best_merit: merit, stalled: 0 }
    }

    /// After a step with posture `gain` from an error of merit `before` to a trial of
    /// merit `trial`, `accepted` or refused: the damping for the next. True when the
    /// solve should stop (stalled, or damped beyond LAMBDA_MAX).
    fn after_step(&mut self, gain: f64, before: f64, trial: f64, accepted: bool) -> bool {
        if trial > before && gain > 0.0 && before < ACCEPT_BAND_M {
            self.fights += 1;
            if self.fights >= POSTURE_FIGHTS {
                self.posture_gain = 0.0;
            }
        }
        if accepted {
            self.lambda = (self.lambda * 0.1).max(LAMBDA_MIN);
            if self.posture_gain > 0.0 {
                self.posture_gain = (self.posture_gain * 2.0).min(1.0);
            }
            if trial < self.best_merit * (1.0 - 1e-9) {
                self.best_merit = trial;
                self.stalled = 0;
            } else if trial > ACCEPT_BAND_M {
                self.stalled += 1;
                return self.stalled >= STALL_STEPS;
            }
            false
        } else {
            // Too long a step: damp the task part and shorten the posture part.
            self.lambda = (self.lambda * 10.0).max(1e-4);
            self.posture_gain *= 0.5;
            self.lambda > LAMBDA_MAX
        }
    }
}

/// Cold solves: the posture converges linearly (the metric leaves out the constraint's
/// curvature), at a steady ratio r per step; once r holds, the rest of the way is about
/// 1/(1 − r) steps' worth, taken at once (up to MAX_EXTRAPOLATION).
#[derive(Clone, Copy)]
struct Extrapolation {
    /// The posture step's multiple for the next step (1: none).
    factor: f64,
    last_move: f64,
    last_ratio: f64,
}

impl Default for Extrapolation {
    fn default() -> Self {
        Extrapolation { factor: 1.0, last_move: f64::INFINITY, last_ratio: 0.0 }
    }
}

impl Extrapolation {
    /// A taken posture step of `posture_move`: extrapolate when the ratio holds.
    fn observe(&mut self, posture_move: f64) {
        let ratio = posture_move / self.last_move;
        let steady = (0.5..0.98).contains(&ratio) && (ratio - self.last_ratio).abs() < 0.05 * ratio;
        if steady {
            self.factor = (1.0 / (1.0 - ratio)).min(MAX_EXTRAPOLATION);
        }
        (self.last_ratio, self.last_move) = (ratio, posture_move);
    }
}

/// The target with the precomputed basis of the plane normal to its direction.
struct Goal {
    position: Vector3<f64>,
    direction: Option<(Vector3<f64>, [Vector3<f64>; 2])>,
    weight: f64,
}

impl Goal {
    fn rows(&self) -> usize {
        if self.direction.is_some() {
            5
        } else {
            3
        }
    }

    fn error(&self, frames: &Frames) -> TaskError {
        let end = frames.end();
        let dp = self.position - end.position;
        let mut rows = [dp.x, dp.y, dp.z, 0.0, 0.0];
        let position_m = dp.norm();
        let mut direction_rad = 0.0;
        if let Some((goal, [u1, u2])) = &self.direction {
            let t = end.axis();
            // Tangent-plane coordinates of t, scaled to the geodesic angle so that the
            // error keeps growing past 90° instead of shrinking again.
            let (c1, c2) = (u1.dot(&t), u2.dot(&t));
            let sin = (c1 * c1 + c2 * c2).sqrt();
            direction_rad = sin.atan2(goal.dot(&t));
            let scale = if sin > 1e-300 { direction_rad / sin } else { 1.0 };
            rows[3] = -c1 * scale * self.weight;
            rows[4] = -c2 * scale * self.weight;
        }
        let merit = rows.iter().map(|r| r * r).sum::<f64>().sqrt();
        TaskError { rows, position_m, direction_rad, merit }
    }
}

impl IkSolver {
    pub fn new(chain: Chain) -> Self {
        let n = chain.angle_count();
        Self {
            straight: chain.frames(&vec![0.0; n]),
            frames: Frames::default(),
            trial_frames: Frames::default(),
            columns: vec![[0.0; MAX_ROWS]; n],
            q: vec![0.0; n],
            trial: vec![0.0; n],
            corrected: vec![0.0; n],
            corrected_frames: Frames::default(),
            step: vec![0.0; n],
            free: vec![true; n],
            points: vec![Vector3::zeros(); chain.joints() + 1],
            posture_gradient: vec![0.0; n],
            inverse_curvature: vec![1.0; n],
            posture_step: vec![0.0; n],
            avoidance: None,
            barrier_curvature: vec![0.0; n],
            gap_gradient: vec![0.0; n],
            options: IkOptions::default(),
            chain,
        }
    }

    /// The solver of a stream of task points `period_s` apart, as the solver process
    /// runs it (and the planner's whole-trajectory check, so that both take the same
    /// joint path): the posture drifts toward least bending at no more than
    /// [`STREAM_POSTURE_RATE_RAD_S`].
    pub fn streaming(chain: Chain, period_s: f64) -> Self {
        let mut s = Self::new(chain);
        s.options.max_posture_step_rad = STREAM_POSTURE_RATE_RAD_S * period_s;
        s.options.max_posture_point_move_m = STREAM_POSTURE_SPEED_M_S * period_s;
        s
    }

    /// As [`IkSolver::streaming`], with a posture drift at its full rate taking
    /// `posture_stop_s` to stop as it reaches its optimum (0: at once; see
    /// [`IkOptions::posture_braking_rad`]).
    pub fn streaming_braked(chain: Chain, period_s: f64, posture_stop_s: f64) -> Self {
        let mut s = Self::streaming(chain, period_s);
        if posture_stop_s > 0.0 {
            s.options.posture_braking_rad = STREAM_POSTURE_RATE_RAD_S / posture_stop_s * period_s * period_s;
        }
        s
    }

    /// The solver of `config`'s task stream, task points `period_s` apart: braked as
    /// `planner.posture_stop_s` says, and steering the body clear of the scene's
    /// obstacles. The solver process and the planner's whole-trajectory check both build
    /// it here, so that both take the same joint path.
    pub fn of_stream(chain: Chain, period_s: f64, config: &cdhrm_shared::Config) -> Self {
        let scene = &config.scene;
        let mut s = Self::streaming_braked(chain, period_s, config.planner.posture_stop_s).avoiding(
            &scene.obstacle,
            config.body_radius_m(),
            scene.clearance_m,
        );
        (s.options.obstacle_weight, s.options.obstacle_reach_m) = (scene.avoidance_weight, scene.avoidance_reach_m);
        s
    }

    /// This solver with its posture keeping every part of the body (capsules of
    /// `body_radius_m` about the axis) at least `clearance_m` from every one of
    /// `obstacles`, beside least bending and the joint limits: the barrier of
    /// [`IkOptions::obstacle_weight`], through the redundancy alone (the task is met
    /// first). It steers, it does not guarantee: a path whose body cannot keep clear is
    /// the planner's to refuse.
    pub fn avoiding(
        mut self,
        obstacles: &[cdhrm_shared::scene::Obstacle],
        body_radius_m: f64,
        clearance_m: f64,
    ) -> Self {
        self.avoidance = (!obstacles.is_empty()).then(|| Avoidance {
            obstacles: obstacles.to_vec(),
            bounds: obstacles.iter().map(crate::clearance::bounding_sphere).collect(),
            body_radius_m,
            clearance_m,
        });
        self
    }

    pub fn with_options(chain: Chain, options: IkOptions) -> Self {
        let mut s = Self::new(chain);
        s.options = options;
        s
    }

    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// Solve for `target` starting from `seed` (2N angles; the previous solution when
    /// streaming, all zeros for a cold solve). Refuses non-finite input; never returns
    /// NaN or out-of-limit angles.
    pub fn solve(&mut self, target: &IkTarget, seed: &[f64]) -> Result<IkSolution, IkError> {
        let n = self.chain.angle_count();
        if seed.len() != n {
            return Err(IkError::SeedLength { expected: n, got: seed.len() });
        }
        check_finite("target", target.position.as_slice())?;
        check_finite("seed", seed)?;
        let goal = self.goal_of(target)?;
        self.q.copy_from_slice(seed);
        self.chain.clamp_to_limits(&mut self.q);
        let cold = self.q.iter().all(|v| v.abs() < 1e-9);
        // The straight arm's own tip, where every stream starts, is the answer of a cold
        // solve there: the Jacobian is singular on it, so iterating would only creep.
        // (A warm seed on target still takes its posture step.)
        let at_straight = cold.then(|| goal.error(&self.straight));
        if let Some(at_seed) = at_straight.filter(|e| {
            e.position_m <= self.options.position_tolerance_m
                && (goal.direction.is_none() || e.direction_rad <= self.options.direction_tolerance_rad)
        }) {
            return Ok(IkSolution {
                angles: self.q.clone(),
                position: self.straight.end().position,
                position_error_m: at_seed.position_m,
                direction_error_rad: at_seed.direction_rad,
                reachable: true,
                iterations: 0,
                restarted: false,
            });
        }
        if cold {
            let bend = self.arc_bend(goal.position.norm()).max(STRAIGHT_SEED_BEND_RAD);
            self.prebend(&goal.position, bend, 0.0);
        }
        let (mut error, mut iterations) = self.run(&goal, cold);
        // A cold solve that ends in a local minimum (the limits fold the reachable
        // set's boundary) restarts from a few deterministic seeds and keeps the best.
        // A warm solve never does: streaming must not jump to another posture, so it
        // returns the nearest reachable point near its seed, flagged.
        if cold {
            (error, iterations) = self.restart_cold(&goal, error, iterations);
            (error, iterations) = self.settle_among_obstacles(&goal, error, iterations);
        }
        // `run` leaves `frames` at `q` (and so does a restart that kept the better one).
        let reachable = self.is_reachable(&goal, &error);
        Ok(IkSolution {
            angles: self.q.clone(),
            position: self.frames.end().position,
            position_error_m: error.position_m,
            direction_error_rad: error.direction_rad,
            reachable,
            iterations,
            restarted: false,
        })
    }

    /// The goal of `target`: its direction (if any) normalised with its tangent basis.
    fn goal_of(&self, target: &IkTarget) -> Result<Goal, IkError> {
        let direction = match target.direction {
            None => None,
            Some(d) => {
                check_finite("direction", d.as_slice())?;
                let norm = d.norm();
                if norm < 1e-12 {
                    return Err(IkError::ZeroDirection);
                }
                let d = d / norm;
                Some((d, tangent_basis(&d)))
            }
        };
        Ok(Goal { position: target.position, direction, weight: self.options.direction_weight_m })
    }

    /// A cold solve that missed (its `error` after `iterations`) tried again from the
    /// restart seeds, then seeded random postures, until one reaches; the best kept.
    fn restart_cold(&mut self, goal: &Goal, mut error: TaskError, mut iterations: usize) -> (TaskError, usize) {
        let cold = true;
        let mut restart = 0;
        let mut rng = ChaCha8Rng::seed_from_u64(RANDOM_RESTART_SEED);
        while !self.is_reachable(goal, &error) && restart < RESTART_SEEDS.len() + RANDOM_RESTARTS {
            let best = (self.q.clone(), error);
            match RESTART_SEEDS.get(restart) {
                Some(&(bend, turn)) => self.prebend(&goal.position, bend, turn),
                // Then seeded random postures in the inner half of the limits: the
                // same sequence every call, so a solve stays a function of its input.
                None => {
                    for m in 0..self.q.len() {
                        let (lo, hi) = self.chain.angle_bounds(m);
                        self.q[m] = 0.5 * rng.random_range(lo..=hi);
                    }
                }
            }
            restart += 1;
            if goal.direction.is_some() {
                // Reach the point first; its posture is a good seed for the axis.
                let point = Goal { position: goal.position, direction: None, weight: goal.weight };
                iterations += self.run(&point, cold).1;
            }
            let (e, it) = self.run(goal, cold);
            iterations += it;
            error = e;
            if best.1.merit < error.merit {
                self.q = best.0;
                error = best.1;
                self.chain.frames_into(&self.q, &mut self.frames);
            }
        }
        (error, iterations)
    }

    /// A cold solve's posture brought onto the obstacle barrier's optimum. A cold solve
    /// moves its posture only while far from the target and then polishes the task
    /// alone: exact for least bending (a quadratic its steps solve), not for the
    /// barrier, which only its curvature's diagonal enters. So it takes uncapped warm
    /// steps (one posture step, then the task) until the posture stops moving, keeping
    /// only postures on target. Nothing to do without obstacles near the body.
    fn settle_among_obstacles(
        &mut self,
        goal: &Goal,
        mut error: TaskError,
        mut iterations: usize,
    ) -> (TaskError, usize) {
        let near = |s: &Self| {
            let mut any = false;
            if let Some(a) = s.barrier() {
                a.near(&s.frames, s.options.obstacle_reach_m, |_, _, _, _| any = true);
            }
            any
        };
        if self.options.method == IkMethod::Fabrik || !self.is_reachable(goal, &error) || !near(self) {
            return (error, iterations);
        }
        let kept = self.options;
        self.options.max_posture_step_rad = f64::INFINITY;
        self.options.max_posture_point_move_m = f64::INFINITY;
        self.options.posture_braking_rad = f64::INFINITY;
        let mut before = self.q.clone();
        for _ in 0..SETTLE_PASSES {
            let (e, it) = self.minimum_norm(goal, false);
            iterations += it;
            if !self.is_reachable(goal, &e) {
                self.q.copy_from_slice(&before);
                self.chain.frames_into(&self.q, &mut self.frames);
                break;
            }
            error = e;
            let moved = self.q.iter().zip(&before).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            before.copy_from_slice(&self.q);
            if moved < POSTURE_SETTLED_RAD * 1e3 {
                break;
            }
        }
        self.options = kept;
        (error, iterations)
    }

    /// As [`IkSolver::solve`], but a warm solve that misses its target falls back to a
    /// cold one (with its restarts) before the target is called unreachable: a warm
    /// solve stays near its seed's posture, and the nearest point near a seed from a far
    /// posture can be half a metre from a target the arm reaches. Of the two, a reached
    /// one (the warm one first) or else the closer is returned; `restarted` tells the
    /// cold one was taken.
    pub fn solve_or_restart(&mut self, target: &IkTarget, seed: &[f64]) -> Result<IkSolution, IkError> {
        let warm = self.solve(target, seed)?;
        if warm.reachable || seed.iter().all(|v| v.abs() < 1e-9) {
            return Ok(warm);
        }
        // First the seed nudged out of its plane: the least-bending posture of targets
        // in a plane is planar, and where a planar posture runs into its limits a small
        // turn out of the plane (a few hundredths of a radian of posture) reaches on.
        // Of the nudges that reach, the one whose posture moved least.
        let mut best: Option<(f64, IkSolution)> = None;
        for nudge in NUDGES_RAD {
            for (axis, sign) in [(1, 1.0), (1, -1.0), (0, 1.0), (0, -1.0)] {
                let nudged: Vec<f64> =
                    seed.iter().enumerate().map(|(m, v)| if m % 2 == axis { v + sign * nudge } else { *v }).collect();
                let s = self.solve(target, &nudged)?;
                let moved = s.angles.iter().zip(seed).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                if s.reachable && best.as_ref().is_none_or(|(m, _)| moved < *m) {
                    best = Some((moved, s));
                }
            }
            if let Some((_, mut s)) = best {
                s.restarted = true;
                s.iterations += warm.iterations;
                return Ok(s);
            }
        }
        let zero = vec![0.0; seed.len()];
        let mut cold = self.solve(target, &zero)?;
        cold.iterations += warm.iterations;
        let cold_better = cold.reachable
            || cold.position_error_m + cold.direction_error_rad * self.options.direction_weight_m
                < warm.position_error_m + warm.direction_error_rad * self.options.direction_weight_m;
        if cold_better {
            cold.restarted = true;
            Ok(cold)
        } else {
            Ok(IkSolution { iterations: cold.iterations, ..warm })
        }
    }

    fn is_reachable(&self, goal: &Goal, error: &TaskError) -> bool {
        error.position_m <= self.options.reach_tolerance_m
            && (goal.direction.is_none() || error.direction_rad * goal.weight <= self.options.reach_tolerance_m)
    }

    fn run(&mut self, goal: &Goal, cold: bool) -> (TaskError, usize) {
        match self.options.method {
            IkMethod::MinimumNorm => self.minimum_norm(goal, cold),
            IkMethod::Fabrik => self.fabrik(goal),
        }
    }

    /// Seed every joint with the same bend of `bend` rad, in the plane of the target's
    /// lateral offset turned by `turn` rad about the base axis.
    fn prebend(&mut self, target: &Vector3<f64>, bend: f64, turn: f64) {
        let lateral = (target.y * target.y + target.z * target.z).sqrt();
        let plane = if lateral > 1e-9 { target.z.atan2(target.y) } else { 0.0 } + turn;
        // a turns the arm toward +y, b toward −z (small-angle reading of eqs 1-2).
        for i in 0..self.chain.joints() {
            self.q[2 * i] = bend * plane.cos();
            self.q[2 * i + 1] = -bend * plane.sin();
        }
        self.chain.clamp_to_limits(&mut self.q);
    }

    /// The bend per joint of a uniformly bent arm whose tip is `distance` from its base:
    /// the chord of N equal links turned φ each is link·sin(Nφ/2)/sin(φ/2). A cold seed
    /// at the target's distance leaves the Newton steps only its direction to find.
    fn arc_bend(&self, distance: f64) -> f64 {
        let n = self.chain.joints() as f64;
        let link = self.chain.link_length();
        let chord = |phi: f64| if phi < 1e-12 { n * link } else { link * (n * phi / 2.0).sin() / (phi / 2.0).sin() };
        if distance >= chord(0.0) {
            return 0.0;
        }
        // Newton on φ in [0, π/N] (the chord falls from N·link to about 0.64·N·link),
        // from the small-angle chord N·link·(1 − (N² − 1)φ²/24): a seed needs no more
        // than a few steps, the solve finishes it.
        let top = std::f64::consts::PI / n;
        if distance <= chord(top) {
            return top;
        }
        let mut phi = (24.0 * (1.0 - distance / (n * link)) / (n * n - 1.0).max(1e-12)).sqrt().min(top);
        for _ in 0..ARC_NEWTON_STEPS {
            let ((sn, cn), (sh, ch)) = ((n * phi / 2.0).sin_cos(), (phi / 2.0).sin_cos());
            if sh < 1e-12 {
                break;
            }
            let slope = link * (0.5 * n * cn * sh - 0.5 * sn * ch) / (sh * sh);
            if slope >= 0.0 {
                break;
            }
            phi = (phi - (link * sn / sh - distance) / slope).clamp(0.0, top);
        }
        phi
    }

    fn minimum_norm(&mut self, goal: &Goal, cold: bool) -> (TaskError, usize) {
        let opts = self.options;
        // Streaming: the posture drifts toward its optimum at a bounded rate, so a limit
        // that engages or lets go bends the joint path instead of kinking it.
        let caps = if cold {
            PostureCaps::NONE
        } else {
            PostureCaps {
                angle: opts.max_posture_step_rad,
                point: opts.max_posture_point_move_m,
                braking: opts.posture_braking_rad,
            }
        };
        self.chain.frames_into(&self.q, &mut self.frames);
        let mut error = goal.error(&self.frames);
        let mut damping = Damping::new(error.merit);
        let mut iterations = 0;
        let mut extrapolation = Extrapolation::default();
        while iterations < opts.max_iterations {
            let on_target =
                error.position_m < opts.position_tolerance_m && error.direction_rad < opts.direction_tolerance_rad;
            if on_target && iterations > 0 {
                break;
            }
            // The posture moves on the first step and, in a cold solve, while far from
            // the target; the rest are plain Newton steps, which converge quadratically
            // where the posture's own (linear) convergence would not. A warm solve thus
            // moves the posture by at most one capped step per call.
            let gain =
                if iterations == 0 || (cold && error.merit > POLISH_BELOW_M) { damping.posture_gain } else { 0.0 };
            self.fill_columns(goal);
            let (lambda, long) = (damping.lambda, extrapolation.factor);
            let posture_move = self.minimum_norm_step(goal.rows(), &error.rows, lambda, gain * long, caps);
            if on_target && posture_move < POSTURE_SETTLED_RAD {
                break;
            }
            iterations += 1;
            for ((t, q), s) in self.trial.iter_mut().zip(&self.q).zip(&self.step) {
                *t = q + s;
            }
            self.chain.clamp_to_limits(&mut self.trial);
            self.chain.frames_into(&self.trial, &mut self.trial_frames);
            let mut trial_error = goal.error(&self.trial_frames);
            let mut accepted = trial_error.merit <= error.merit || (gain > 0.0 && trial_error.merit < ACCEPT_BAND_M);
            if extrapolation.factor > 1.0 {
                // The long step leaves the constraint by its second-order error: one
                // Newton step brings it back. Still refused, the plain step is next.
                extrapolation = Extrapolation { factor: 1.0, last_move: f64::INFINITY, ..extrapolation };
                if !accepted {
                    trial_error = self.corrected_trial(goal, &trial_error);
                    iterations += 1;
                    // Back near the task (the next Newton steps converge from there)
                    // with a better posture: what the long step was for.
                    accepted = trial_error.merit < EXTRAPOLATION_BAND_M
                        && self.posture_objective(&self.trial, &self.trial_frames)
                            < self.posture_objective(&self.q, &self.frames);
                    if !accepted {
                        continue;
                    }
                }
            } else if cold && gain > 0.0 && accepted {
                extrapolation.observe(posture_move);
            }
            let stop = damping.after_step(gain, error.merit, trial_error.merit, accepted);
            if accepted {
                std::mem::swap(&mut self.q, &mut self.trial);
                std::mem::swap(&mut self.frames, &mut self.trial_frames);
                error = trial_error;
            }
            if stop {
                break;
            }
        }
        (error, iterations)
    }

    /// `self.trial` after one task-only Newton step from it, with its frames and error.
    fn corrected_trial(&mut self, goal: &Goal, trial_error: &TaskError) -> TaskError {
        std::mem::swap(&mut self.q, &mut self.trial);
        std::mem::swap(&mut self.frames, &mut self.trial_frames);
        self.fill_columns(goal);
        self.minimum_norm_step(goal.rows(), &trial_error.rows, LAMBDA_MIN, 0.0, PostureCaps::NONE);
        for ((c, q), s) in self.corrected.iter_mut().zip(&self.q).zip(&self.step) {
            *c = q + s;
        }
        self.chain.clamp_to_limits(&mut self.corrected);
        self.chain.frames_into(&self.corrected, &mut self.corrected_frames);
        std::mem::swap(&mut self.q, &mut self.trial);
        std::mem::swap(&mut self.frames, &mut self.trial_frames);
        std::mem::swap(&mut self.trial, &mut self.corrected);
        std::mem::swap(&mut self.trial_frames, &mut self.corrected_frames);
        goal.error(&self.trial_frames)
    }

    /// Jacobian columns of the task rows at `self.frames`.
    fn fill_columns(&mut self, goal: &Goal) {
        let frames = &self.frames;
        let end = frames.end();
        let t = end.axis();
        for (m, col) in self.columns.iter_mut().enumerate() {
            let omega = self.chain.angle_axis(frames, m);
            let dp = omega.cross(&(end.position - frames.centre[m / 2]));
            col[0] = dp.x;
            col[1] = dp.y;
            col[2] = dp.z;
            if let Some((_, [u1, u2])) = &goal.direction {
                let dt = omega.cross(&t);
                col[3] = u1.dot(&dt) * goal.weight;
                col[4] = u2.dot(&dt) * goal.weight;
            }
        }
    }

    /// The posture objective Σ ½q² + margin·h²·(−ln(1 − u²)) at `q` (see
    /// [`IkOptions::limit_margin`]; u the angle's place between its limits, h their
    /// half-width), plus the obstacle barrier at its `frames`.
    fn posture_objective(&self, q: &[f64], frames: &Frames) -> f64 {
        let bending: f64 = (0..q.len())
            .map(|m| {
                let barrier = self
                    .limit_place(m, q[m])
                    .map_or(0.0, |(u, half)| -self.options.limit_margin * half * half * (1.0 - u * u).ln());
                0.5 * q[m] * q[m] + barrier
            })
            .sum();
        let (weight, reach) = (self.options.obstacle_weight, self.options.obstacle_reach_m);
        let mut clearing = 0.0;
        if let Some(a) = self.barrier() {
            a.near(frames, reach, |_, _, _, gap| clearing += weight * obstacle_barrier(gap, reach).0);
        }
        bending + clearing
    }

    /// Angle m's place u ∈ (−1, 1) between its limits at value `q`, with their
    /// half-width h: the barrier's coordinate. None without a barrier.
    fn limit_place(&self, m: usize, q: f64) -> Option<(f64, f64)> {
        let (lo, hi) = self.chain.angle_bounds(m);
        let (centre, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        (self.options.limit_margin > 0.0 && half > 0.0)
            .then(|| (((q - centre) / half).clamp(-1.0 + 1e-9, 1.0 - 1e-9), half))
    }

    /// The posture objective's gradient and inverse curvature at the current angles
    /// (see [`IkOptions::limit_margin`]), with the obstacle barrier's when the step
    /// moves the posture (`with_obstacles`; the task alone needs only the metric).
    fn update_posture_terms(&mut self, with_obstacles: bool) {
        let margin = self.options.limit_margin;
        for m in 0..self.q.len() {
            let q = self.q[m];
            let Some((u, half)) = self.limit_place(m, q) else {
                self.posture_gradient[m] = q;
                self.inverse_curvature[m] = 1.0;
                continue;
            };
            let room = 1.0 - u * u;
            self.posture_gradient[m] = q + margin * half * 2.0 * u / room;
            self.inverse_curvature[m] = 1.0 / (1.0 + margin * 2.0 * (1.0 + u * u) / (room * room));
        }
        if with_obstacles {
            self.add_obstacle_terms();
        }
    }

    /// The obstacles, when the barrier is in force (some, and a weight above 0).
    fn barrier(&self) -> Option<&Avoidance> {
        self.avoidance.as_ref().filter(|_| self.options.obstacle_weight > 0.0)
    }

    /// The obstacle barrier's gradient into the posture's (each near part's distance
    /// gradient, `clearance::distance_gradient`, times the barrier's slope), and its
    /// Gauss-Newton curvature's diagonal into the metric.
    fn add_obstacle_terms(&mut self) {
        let (weight, reach) = (self.options.obstacle_weight, self.options.obstacle_reach_m);
        // (The fields, not `barrier()`: the gradient and metric are written meanwhile.)
        let Some(avoidance) = self.avoidance.as_ref().filter(|_| weight > 0.0) else { return };
        let (chain, frames) = (&self.chain, &self.frames);
        let (gradient, inverse_curvature) = (&mut self.posture_gradient, &mut self.inverse_curvature);
        let (curvature, dgap) = (&mut self.barrier_curvature, &mut self.gap_gradient);
        curvature.fill(0.0);
        avoidance.near(frames, reach, |part, at, normal, gap| {
            let (_, slope, bend) = obstacle_barrier(gap, reach);
            crate::clearance::distance_gradient(chain, frames, part, at, normal, dgap);
            for m in 0..2 * part {
                gradient[m] += weight * slope * dgap[m];
                curvature[m] += weight * bend * dgap[m] * dgap[m];
            }
        });
        for (w_inv, c) in inverse_curvature.iter_mut().zip(curvature.iter()) {
            *w_inv = 1.0 / (1.0 / *w_inv + c);
        }
    }

    /// One step into `self.step`, in the metric of the posture objective's curvature
    /// W (diagonal; the identity without the limit barrier): the damped task step
    /// `W⁻¹Jᵀ(JW⁻¹Jᵀ + λ²I)⁻¹e` plus `gain` times the posture step
    /// `−(I − W⁻¹Jᵀ(JW⁻¹Jᵀ + μ²I)⁻¹J)·W⁻¹g` (g the objective's gradient), a Newton step
    /// along the linearised constraint toward the best posture (without the barrier, at
    /// gain 1 the sum lands on the linearised problem's minimum-norm point). A joint
    /// near a limit thus takes a smaller share of the task and of the posture motion, and
    /// hands it to the others smoothly. A joint whose step would leave
    /// its limits is stopped on the limit and the others are solved again with that
    /// fixed motion taken out of the task (clamping loop), so the step stays consistent
    /// with the linearised task instead of being cut afterwards.
    /// Returns the largest posture component asked for (before the cap).
    fn minimum_norm_step(&mut self, rows: usize, e: &Column, lambda: f64, gain: f64, caps: PostureCaps) -> f64 {
        self.free.fill(true);
        self.step.fill(0.0);
        self.update_posture_terms(gain > 0.0);
        let mut posture_move = 0.0_f64;
        for _pass in 0..=self.q.len().min(MAX_CLAMP_PASSES) {
            // G = J_f W⁻¹J_fᵀ and J_f W⁻¹g_f over the free columns; the task less the motion
            // of the clamped ones.
            let mut g = [[0.0; MAX_ROWS]; MAX_ROWS];
            let mut jq = [0.0; MAX_ROWS];
            let mut task_rhs = *e;
            for (m, col) in self.columns.iter().enumerate() {
                if !self.free[m] {
                    for r in 0..rows {
                        task_rhs[r] -= col[r] * self.step[m];
                    }
                    continue;
                }
                let (w_inv, gradient) = (self.inverse_curvature[m], self.posture_gradient[m]);
                for r in 0..rows {
                    jq[r] += col[r] * w_inv * gradient;
                    for c in 0..=r {
                        g[r][c] += w_inv * col[r] * col[c];
                    }
                }
            }
            let factor = |damping: f64| {
                let mut a = g;
                for (r, row) in a.iter_mut().enumerate().take(rows) {
                    row[r] += damping * damping;
                }
                cholesky_factor(&mut a, rows);
                a
            };
            let task_factor = factor(lambda);
            let mut y_task = task_rhs;
            cholesky_substitute(&task_factor, &mut y_task, rows);
            let mut gain = gain;
            if gain > 0.0 {
                // The same factor when the task is undamped (the usual case).
                let posture_factor = if lambda == POSTURE_DAMPING_M { task_factor } else { factor(POSTURE_DAMPING_M) };
                let mut y_posture = jq;
                cholesky_substitute(&posture_factor, &mut y_posture, rows);
                posture_move = self.fill_posture_step(rows, &y_posture);
                // The step is the whole way to the (linearised) optimum: its largest
                // component is the distance left, which braking turns into a speed.
                let braked =
                    if caps.braking.is_finite() { (2.0 * caps.braking * posture_move).sqrt() } else { caps.angle };
                let angle_cap = caps.angle.min(braked);
                if posture_move * gain > angle_cap {
                    gain = angle_cap / posture_move;
                }
                if caps.point.is_finite() {
                    let point_move = self.largest_point_motion(&self.posture_step);
                    if point_move * gain > caps.point {
                        gain = caps.point / point_move;
                    }
                }
            }
            if !self.take_free_steps(rows, &y_task, gain) {
                break;
            }
        }
        self.trust_region();
        posture_move
    }

    /// The posture step of the free angles into `self.posture_step` (zero for the
    /// clamped), from the solved `y_posture`; its largest component.
    fn fill_posture_step(&mut self, rows: usize, y_posture: &Column) -> f64 {
        let mut posture_move = 0.0_f64;
        for m in 0..self.q.len() {
            self.posture_step[m] = if self.free[m] {
                let col = &self.columns[m];
                let along: f64 = col[..rows].iter().zip(&y_posture[..rows]).map(|(c, y)| c * y).sum();
                self.inverse_curvature[m] * (along - self.posture_gradient[m])
            } else {
                0.0
            };
            posture_move = posture_move.max(self.posture_step[m].abs());
        }
        posture_move
    }

    /// The free angles' steps (task from the solved `y_task`, plus `gain` times the
    /// posture step) into `self.step`; an angle whose step would leave its limits is
    /// stopped on the limit and no longer free. True when one was newly clamped.
    fn take_free_steps(&mut self, rows: usize, y_task: &Column, gain: f64) -> bool {
        let mut newly_clamped = false;
        for m in 0..self.q.len() {
            if !self.free[m] {
                continue;
            }
            let col = &self.columns[m];
            let along: f64 = col[..rows].iter().zip(&y_task[..rows]).map(|(c, y)| c * y).sum();
            let mut s = self.inverse_curvature[m] * along;
            if gain > 0.0 {
                s += gain * self.posture_step[m];
            }
            let (lo, hi) = self.chain.angle_bounds(m);
            let target = self.q[m] + s;
            if target < lo || target > hi {
                self.step[m] = target.clamp(lo, hi) - self.q[m];
                self.free[m] = false;
                newly_clamped = true;
            } else {
                self.step[m] = s;
            }
        }
        newly_clamped
    }

    /// Trust region on the whole step (2-norm): a long arm turns many joints at once.
    fn trust_region(&mut self) {
        let length = self.step.iter().map(|s| s * s).sum::<f64>().sqrt();
        if !length.is_finite() {
            self.step.fill(0.0);
        } else if length > self.options.max_step_rad {
            let scale = self.options.max_step_rad / length;
            self.step.iter_mut().for_each(|s| *s *= scale);
        }
    }

    /// How far the angle change `step` (small) moves the farthest joint centre or end
    /// plate from its place in `frames`, m. Each angle turns everything beyond it by
    /// ω_m = a_m·step_m about its joint centre o_m, so a point p beyond joint i moves by
    /// Σ ω_m × (p − o_m) = W × p − M, with W = Σ ω_m and M = Σ ω_m × o_m over the angles
    /// up to joint i: one pass from the base.
    fn largest_point_motion(&self, step: &[f64]) -> f64 {
        let (n, f) = (self.chain.joints(), &self.frames);
        let (mut w, mut moment) = (Vector3::zeros(), Vector3::zeros());
        let mut largest = 0.0_f64;
        for i in 0..n {
            for m in [2 * i, 2 * i + 1] {
                let omega = self.chain.angle_axis(f, m) * step[m];
                w += omega;
                moment += omega.cross(&f.centre[i]);
            }
            // Link i's rigid body runs from its joint centre to the next one (or the end
            // plate of the last); a rigid body's points move most at its ends.
            let far = if i + 1 < n { f.centre[i + 1] } else { f.origin[n] };
            largest = largest.max((w.cross(&f.origin[i + 1]) - moment).norm()).max((w.cross(&far) - moment).norm());
        }
        largest
    }

    fn fabrik(&mut self, goal: &Goal) -> (TaskError, usize) {
        let opts = self.options;
        let n = self.chain.joints();
        let link = self.chain.link_length();
        let tip = self.chain.tip_length();
        let length = |i: usize| if i + 1 == n { tip } else { link };
        self.chain.frames_into(&self.q, &mut self.frames);
        self.load_points();
        let mut error = goal.error(&self.frames);
        let mut best = error.merit;
        let mut stalled = 0;
        let mut iterations = 0;
        while iterations < opts.max_iterations {
            if error.position_m < opts.position_tolerance_m && error.direction_rad < opts.direction_tolerance_rad {
                break;
            }
            iterations += 1;
            // Backward: pin the tip (and, with a direction, the last centre) on the goal.
            let mut from = n;
            self.points[n] = goal.position;
            if let Some((d, _)) = &goal.direction {
                self.points[n - 1] = goal.position - d * length(n - 1);
                from = n - 1;
            }
            for i in (1..from).rev() {
                let toward = self.points[i] - self.points[i + 1];
                self.points[i] = self.points[i + 1] + toward.normalize() * length(i);
            }
            // Forward: from the fixed first centre, each link direction becomes the
            // joint's (a, b), clamped to the limits, and the chain is rebuilt from them.
            let mut rot = Matrix3::identity();
            for i in 0..n {
                let toward = self.points[i + 1] - self.points[i];
                let local = rot.transpose() * toward.normalize();
                let (a, b) = angles_for_direction(i, &local);
                let (lo_a, hi_a) = self.chain.angle_bounds(2 * i);
                let (lo_b, hi_b) = self.chain.angle_bounds(2 * i + 1);
                self.q[2 * i] = if a.is_finite() { a.clamp(lo_a, hi_a) } else { 0.0 };
                self.q[2 * i + 1] = if b.is_finite() { b.clamp(lo_b, hi_b) } else { 0.0 };
                let t = self.chain.joint_transform(i, self.q[2 * i], self.q[2 * i + 1]);
                rot *= t.fixed_view::<3, 3>(0, 0);
                self.points[i + 1] = self.points[i] + rot.column(0) * length(i);
            }
            self.chain.frames_into(&self.q, &mut self.frames);
            error = goal.error(&self.frames);
            if error.merit < best * (1.0 - 1e-9) {
                best = error.merit;
                stalled = 0;
            } else {
                stalled += 1;
                if stalled >= FABRIK_STALL_STEPS {
                    break;
                }
            }
        }
        (error, iterations)
    }

    /// Joint centres and tip of `self.frames` into `self.points`.
    fn load_points(&mut self) {
        let n = self.chain.joints();
        self.points[..n].copy_from_slice(&self.frames.centre);
        self.points[n] = self.frames.end().position;
    }
}

/// (a, b) of joint `i` that point its distal link along `d` (unit, in frame I_i):
/// odd joints give R·x = (ca·cb, sa·cb, −sb), even ones (cb·ca, sa, −sb·ca).
fn angles_for_direction(i: usize, d: &Vector3<f64>) -> (f64, f64) {
    if i.is_multiple_of(2) {
        (d.y.atan2(d.x), (-d.z).clamp(-1.0, 1.0).asin())
    } else {
        (d.y.clamp(-1.0, 1.0).asin(), (-d.z).atan2(d.x))
    }
}

/// Two unit vectors completing `d` to an orthonormal basis.
fn tangent_basis(d: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if d.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let u1 = d.cross(&helper).normalize();
    [u1, d.cross(&u1)]
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), IkError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(IkError::NonFinite { field, index, value: values[index] }),
        None => Ok(()),
    }
}

/// Solve A·x = b in place for the leading `m` x `m` block of a symmetric positive
/// definite A whose lower triangle is filled (λ² > 0 keeps it definite).
#[allow(clippy::needless_range_loop)] // the indices are the factorisation's own
fn cholesky_factor(a: &mut [[f64; MAX_ROWS]; MAX_ROWS], m: usize) {
    for j in 0..m {
        let mut d = a[j][j];
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        let d = d.max(f64::MIN_POSITIVE).sqrt();
        a[j][j] = d;
        for i in j + 1..m {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / d;
        }
    }
}

/// Solves L·Lᵀx = b in place, L the lower triangle [`cholesky_factor`] left in `a`.
fn cholesky_substitute(a: &[[f64; MAX_ROWS]; MAX_ROWS], b: &mut Column, m: usize) {
    for i in 0..m {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    for i in (0..m).rev() {
        let mut s = b[i];
        for k in i + 1..m {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
}
