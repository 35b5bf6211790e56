//! Statics of the chain: the cable tensions that hold a pose against the links' and the
//! payload's weight less buoyancy.
//!
//! By virtual work, a cable of tension T does work −T·dL on the arm, and a load f at a
//! point c does f·dc; in equilibrium, for every angle θ_m,
//!
//!   Σ_r T_r ∂L_r/∂θ_m = Q_m,   Q_m = Σ_loads a_m · ((c − o_m) × f)
//!
//! with a_m the angle's world axis and o_m its joint's centre. Since a cable's length is
//! the sum of its spans and joint i's span depends on joint i's angles only, the cable
//! Jacobian is block lower triangular and the system solves joint by joint from the tip
//! inward: joint i's two equations hold its own three cables' tensions once the cables
//! of the joints beyond it (which cross joint i too) are known.
//!
//! Two equations, three cables: the tensions are the minimum-norm solution plus a
//! multiple of the null-space vector n (all positive: pulling all three cables equally
//! bends nothing, near [1, 1, 1]), chosen so that the slackest cable sits exactly at the
//! minimum pretension. This is the least tension that keeps every cable taut, so the
//! motors and the cables carry no more than the pose needs. [`TensionModel::solve_pretensioned`]
//! adds a given extra pretension per joint along its unit null vector: what the plant
//! uses, where that extra comes from the cables' compatibility (hal-sim).

use crate::chain::{Chain, Frames};
use cdhrm_shared::config::MechanicsConfig;
use nalgebra::{Matrix2, Vector2, Vector3};

/// Why a pose cannot be held.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StaticsError {
    /// Joint `joint`'s three cables cannot all pull and still hold it (the null space
    /// is not all-positive: far outside any usable bend).
    #[error("joint {}: no distribution of its three cable tensions keeps all of them pulling", joint + 1)]
    NoPositiveDistribution { joint: usize },
    /// Angles or loads are not finite.
    #[error("angles or loads are not finite")]
    NotFinite,
}

/// The tensions of one pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensions {
    /// Per cable, N (0 for a broken cable).
    pub tension: Vec<f64>,
    /// Generalized load force on each angle, N·m (what the cables must balance).
    pub joint_load: Vec<f64>,
    /// Joints whose intact cables cannot hold them (a broken cable left the other two
    /// needing to push): their tensions are clamped at zero and the joint is not held.
    pub unheld_joints: Vec<usize>,
    /// Per joint, the unit null vector of its three cables (tensions along it bend
    /// nothing); zero for a joint with a broken cable.
    pub null: Vec<[f64; 3]>,
}

impl Tensions {
    /// The tightest cable: (cable index, tension).
    pub fn max(&self) -> (usize, f64) {
        self.tension.iter().copied().enumerate().fold((0, f64::MIN), |a, b| if b.1 > a.1 { b } else { a })
    }
}

/// Solves tensions for a stream of poses, reusing its buffers.
#[derive(Debug, Clone)]
pub struct TensionModel {
    link_load: Vector3<f64>,
    payload_load: Vector3<f64>,
    min_tension: f64,
    frames: Frames,
    jacobian: Vec<f64>,
}

impl TensionModel {
    pub fn new(mechanics: &MechanicsConfig) -> Self {
        Self {
            link_load: Vector3::from(mechanics.link_wet_weight()),
            payload_load: Vector3::from(mechanics.payload_wet_weight()),
            min_tension: mechanics.min_tension_n,
            frames: Frames::default(),
            jacobian: Vec::new(),
        }
    }

    /// Change the payload's wet weight (a grasped object), N in the base frame.
    pub fn set_payload_load(&mut self, load: Vector3<f64>) {
        self.payload_load = load;
    }

    /// Tensions holding angles `q`; `broken[r]` marks cables that carry nothing.
    pub fn solve(&mut self, chain: &Chain, q: &[f64], broken: &[bool]) -> Result<Tensions, StaticsError> {
        self.solve_with(chain, q, broken, &[])
    }

    /// As [`TensionModel::solve`], with an extra force on each link's middle (water drag),
    /// N in the base frame; an empty slice for none.
    pub fn solve_with(
        &mut self,
        chain: &Chain,
        q: &[f64],
        broken: &[bool],
        link_forces: &[Vector3<f64>],
    ) -> Result<Tensions, StaticsError> {
        if q.iter().any(|v| !v.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        let mut frames = std::mem::take(&mut self.frames);
        chain.frames_into(q, &mut frames);
        let solved = self.solve_in(chain, &frames, broken, link_forces);
        self.frames = frames;
        solved
    }

    /// As [`TensionModel::solve_with`], for the pose whose frames the caller already has
    /// (`chain.frames_into`), so they are not computed twice.
    pub fn solve_in(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        broken: &[bool],
        link_forces: &[Vector3<f64>],
    ) -> Result<Tensions, StaticsError> {
        self.solve_pretensioned(chain, frames, broken, link_forces, &[])
    }

    /// As [`TensionModel::solve_in`], with joint i's three tensions raised by
    /// `extra[i]`·n̂ᵢ beyond the least-tension distribution (n̂ᵢ its unit null vector;
    /// negative lowers them, and a cable may then go below the minimum or below zero:
    /// the caller decides). An empty `extra` is the least-tension distribution.
    pub fn solve_pretensioned(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        broken: &[bool],
        link_forces: &[Vector3<f64>],
        extra: &[f64],
    ) -> Result<Tensions, StaticsError> {
        self.solve_pretensioned_measuring(chain, frames, broken, link_forces, extra, None)
    }

    /// [`TensionModel::solve_pretensioned`], and with `measure` every cable's length and
    /// displacement at the pose, as [`Chain::cable_lengths_and_displacements_from`] gives
    /// them, from the spans the cable Jacobian takes anyway.
    #[allow(clippy::needless_range_loop)] // cable r and its column of the Jacobian go together
    pub fn solve_pretensioned_measuring(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        broken: &[bool],
        link_forces: &[Vector3<f64>],
        extra: &[f64],
        measure: Option<(&mut [f64], &mut [f64])>,
    ) -> Result<Tensions, StaticsError> {
        let finite = frames.trig.iter().flatten().chain(self.link_load.iter()).chain(self.payload_load.iter());
        if !finite.into_iter().all(|v| v.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        let (n, angles, cables) = (chain.joints(), chain.angle_count(), chain.cable_count());
        assert_eq!(broken.len(), cables, "broken-cable mask length");
        self.jacobian.resize(cables * angles, 0.0);
        match measure {
            Some((lengths, displacements)) => {
                chain.cable_jacobian_and_lengths_from(frames, &mut self.jacobian, lengths, displacements)
            }
            None => chain.cable_jacobian_from(frames, &mut self.jacobian),
        }
        let joint_load = self.joint_loads(chain, frames, link_forces);
        let jac = |r: usize, m: usize| self.jacobian[r * angles + m];

        let mut tension = vec![0.0; cables];
        let mut null = vec![[0.0; 3]; n];
        let mut unheld_joints = Vec::new();
        for i in (0..n).rev() {
            let (ma, mb) = (2 * i, 2 * i + 1);
            // What joint i's own cables must still provide after the outer cables' share.
            let mut need = Vector2::new(joint_load[ma], joint_load[mb]);
            for r in 3 * (i + 1)..cables {
                need -= Vector2::new(jac(r, ma), jac(r, mb)) * tension[r];
            }
            let own: [usize; 3] = [3 * i, 3 * i + 1, 3 * i + 2];
            let intact: Vec<usize> = own.iter().copied().filter(|&r| !broken[r]).collect();
            if intact.len() == 3 {
                let (t, unit) = distribute(own.map(|r| Vector2::new(jac(r, ma), jac(r, mb))), need, self.min_tension)
                    .ok_or(StaticsError::NoPositiveDistribution { joint: i })?;
                let more = extra.get(i).copied().unwrap_or(0.0);
                for (k, &r) in own.iter().enumerate() {
                    tension[r] = t[k] + more * unit[k];
                }
                null[i] = unit;
            } else {
                // No redundancy left: the intact cables alone must balance the joint.
                let solved = match intact.as_slice() {
                    [r1, r2] => Matrix2::new(jac(*r1, ma), jac(*r2, ma), jac(*r1, mb), jac(*r2, mb))
                        .try_inverse()
                        .map(|inv| inv * need),
                    _ => None,
                };
                match solved {
                    Some(t) if t.iter().all(|&v| v >= 0.0) => {
                        tension[intact[0]] = t[0];
                        tension[intact[1]] = t[1];
                    }
                    other => {
                        if let Some(t) = other {
                            tension[intact[0]] = t[0].max(0.0);
                            tension[intact[1]] = t[1].max(0.0);
                        }
                        unheld_joints.push(i);
                    }
                }
            }
        }
        unheld_joints.reverse();
        Ok(Tensions { tension, joint_load, unheld_joints, null })
    }

    /// Q_m for every angle at the pose in `frames`, without link forces.
    pub(crate) fn joint_loads_in(&self, chain: &Chain, frames: &Frames) -> Vec<f64> {
        self.joint_loads(chain, frames, &[])
    }

    /// Q_m for every angle: the loads' moments about each joint centre along its axes.
    fn joint_loads(&self, chain: &Chain, f: &Frames, link_forces: &[Vector3<f64>]) -> Vec<f64> {
        let n = chain.joints();
        // Link j's load acts at its middle, D + H/2 beyond its joint centre.
        let link_mid = link_middles(chain, f);
        let end = f.origin[n];
        (0..chain.angle_count())
            .map(|m| {
                let i = m / 2;
                let o = f.centre[i];
                let mut moment = (end - o).cross(&self.payload_load);
                for (j, c) in link_mid.iter().enumerate().skip(i) {
                    let extra = link_forces.get(j).copied().unwrap_or_else(Vector3::zeros);
                    moment += (c - o).cross(&(self.link_load + extra));
                }
                chain.angle_axis(f, m).dot(&moment)
            })
            .collect()
    }
}

/// Each cable's stretch under `tension` at arm-side `lengths`, m: T·(run + L)/EA_r, with
/// EA_r the drawing's EA times the cable's `stiffness` factor.
fn stretch_at(mechanics: &MechanicsConfig, stiffness: &[f64], lengths: &[f64], tension: &[f64]) -> Vec<f64> {
    lengths
        .iter()
        .zip(tension)
        .zip(stiffness)
        .map(|((l, t), f)| t * (mechanics.cable_run_m + l) / (mechanics.cable_axial_stiffness_n * f))
        .collect()
}

/// The middle of every link (where its weight, buoyancy and drag act), base frame.
pub fn link_middles(chain: &Chain, frames: &Frames) -> Vec<Vector3<f64>> {
    (0..chain.joints()).map(|j| frames.centre[j] + frames.rotation[j + 1].column(0) * link_middle(chain)).collect()
}

/// Water drag on link j's middle moving at `velocity` (m/s), with the pose in `frames`:
/// ½ρC_dA·speed·v⊥ against the motion across the link's axis (A its diameter times its
/// tube length). `speed` is |v⊥| for the drag of a known motion (the solver's, from
/// its desired poses), or the last tick's |v⊥| for hal-sim's semi-implicit form.
pub fn link_drag(
    m: &MechanicsConfig,
    chain: &Chain,
    frames: &Frames,
    j: usize,
    velocity: &Vector3<f64>,
    speed: Option<f64>,
) -> Vector3<f64> {
    let across = across_link(frames, j, velocity);
    let area = m.link_diameter_m * chain.tube_length();
    -0.5 * m.fluid_density_kg_m3 * m.drag_coefficient * area * speed.unwrap_or_else(|| across.norm()) * across
}

/// Poses over which [`MotionDrag`] takes the desired motion's velocity.
pub const MOTION_DRAG_WINDOW: usize = 20;

/// The water drag of a desired motion, pose by pose: each link middle's velocity over
/// the last [`MOTION_DRAG_WINDOW`] poses. Over one pose, a kink in the joint path steps
/// the velocity, and the drag with it (N = 16: the solver's stretch compensation turned
/// that into a setpoint step, a cable's rate reversing by 9 mm/s in a tick, 4.1 A).
#[derive(Debug, Clone)]
pub struct MotionDrag {
    /// The link middles of the last poses, with their ticks.
    window: std::collections::VecDeque<(u64, Vec<Vector3<f64>>)>,
    dt: f64,
}

impl MotionDrag {
    /// For poses `dt` apart per tick, s.
    pub fn new(dt: f64) -> Self {
        Self { window: std::collections::VecDeque::with_capacity(MOTION_DRAG_WINDOW + 1), dt }
    }

    /// The drag on every link of the pose in `frames` (its link `middles`) at `tick`,
    /// N in the base frame; none before a pose is remembered.
    pub fn drag(
        &self,
        m: &MechanicsConfig,
        chain: &Chain,
        frames: &Frames,
        tick: u64,
        middles: &[Vector3<f64>],
    ) -> Vec<Vector3<f64>> {
        let Some((first, before)) = self.window.front().filter(|(first, _)| tick > *first) else {
            return Vec::new();
        };
        let span = (tick - first) as f64 * self.dt;
        (0..middles.len()).map(|j| link_drag(m, chain, frames, j, &((middles[j] - before[j]) / span), None)).collect()
    }

    /// Remember the pose of `tick` (the window keeps the last [`MOTION_DRAG_WINDOW`]).
    pub fn remember(&mut self, tick: u64, middles: Vec<Vector3<f64>>) {
        if self.window.len() == MOTION_DRAG_WINDOW {
            self.window.pop_front();
        }
        self.window.push_back((tick, middles));
    }
}

/// The arm's own motion as its pose estimates give it, for the water drag its cables
/// hold: each link middle's velocity at a new estimate from it and the last two (the
/// second-order backward difference, exact for a motion of constant acceleration; one
/// estimate back, the first-order one). The desired motion's drag ([`MotionDrag`]) is the
/// plan's; the plant's is the true motion's, which lags and ripples about it: on the
/// 16-joint arm writing "ZJU" they are 3 % RMS apart, and the estimate that took the
/// plan's was 11.7 µm off the truth, with this one 6.2 µm (the sweep, lockstep).
#[derive(Debug, Clone)]
pub struct EstimatedMotion {
    /// The link middles of the last two estimates, with their ticks, oldest first.
    last: std::collections::VecDeque<(u64, Vec<Vector3<f64>>)>,
    /// The last estimate's drag less the drag it started from: the next starts from its
    /// own start plus this (the true motion's lag and ripple about the plan change
    /// little in an estimate's spacing).
    correction: Vec<Vector3<f64>>,
    dt: f64,
}

impl EstimatedMotion {
    /// For estimates of ticks `dt` apart per tick, s.
    pub fn new(dt: f64) -> Self {
        Self { last: std::collections::VecDeque::with_capacity(3), correction: Vec::new(), dt }
    }

    /// The velocity of each link middle at `tick`, the link `middles` then, into `out`, m/s;
    /// false (and `out` untouched) when no earlier estimate is remembered.
    fn velocities(&self, tick: u64, middles: &[Vector3<f64>], out: &mut Vec<Vector3<f64>>) -> bool {
        let Some((t1, m1)) = self.last.back().filter(|(t1, m1)| *t1 < tick && m1.len() == middles.len()) else {
            return false;
        };
        let h = (tick - t1) as f64 * self.dt;
        out.clear();
        match self.last.front().filter(|(t2, _)| self.last.len() == 2 && t1 - t2 == tick - t1) {
            Some((_, m2)) => {
                out.extend(middles.iter().zip(m1).zip(m2).map(|((m, a), b)| (3.0 * m - 4.0 * a + b) / (2.0 * h)))
            }
            None => out.extend(middles.iter().zip(m1).map(|(m, a)| (m - a) / h)),
        }
        true
    }

    /// Remember the estimate of `tick` (an estimate out of order starts afresh) and its
    /// drag's `correction` of its start.
    fn remember(&mut self, tick: u64, middles: Vec<Vector3<f64>>, correction: impl Iterator<Item = Vector3<f64>>) {
        if self.last.back().is_some_and(|(t, _)| *t >= tick) {
            self.last.clear();
        }
        if self.last.len() == 2 {
            self.last.pop_front();
        }
        self.last.push_back((tick, middles));
        self.correction.clear();
        self.correction.extend(correction);
    }
}

/// The part of `v` across link j's axis in `frames`.
pub fn across_link(frames: &Frames, j: usize, v: &Vector3<f64>) -> Vector3<f64> {
    let axis = frames.rotation[j + 1].column(0).into_owned();
    v - axis * axis.dot(v)
}

/// Distance from a joint centre to the middle of the link after it: D + H/2.
fn link_middle(chain: &Chain) -> f64 {
    chain.joint_offset() + chain.tube_length() / 2.0
}

/// Three tensions with A·t = need (A's columns `columns`), min(t) = `min_tension`, and
/// the unit null vector of A.
fn distribute(columns: [Vector2<f64>; 3], need: Vector2<f64>, min_tension: f64) -> Option<([f64; 3], [f64; 3])> {
    let rows = [
        Vector3::new(columns[0].x, columns[1].x, columns[2].x),
        Vector3::new(columns[0].y, columns[1].y, columns[2].y),
    ];
    let mut null = rows[0].cross(&rows[1]);
    if null.sum() < 0.0 {
        null = -null;
    }
    if null.iter().any(|&v| v <= 0.0) {
        return None;
    }
    // Minimum-norm particular solution t = Aᵀ(AAᵀ)⁻¹·need.
    let gram = Matrix2::new(rows[0].dot(&rows[0]), rows[0].dot(&rows[1]), rows[1].dot(&rows[0]), rows[1].dot(&rows[1]));
    let y = gram.try_inverse()? * need;
    let particular = rows[0] * y.x + rows[1] * y.y;
    let lambda = (0..3).map(|k| (min_tension - particular[k]) / null[k]).fold(f64::MIN, f64::max);
    let t = particular + null * lambda;
    let unit = null / null.norm();
    Some(([t[0], t[1], t[2]], [unit[0], unit[1], unit[2]]))
}

/// Predicts each cable's stretch at a pose, relative to the stretch the encoders were
/// zeroed with (the arm at rest, straight, with its configured payload). A slider at x
/// holds an arm-side displacement of x + stretch (it must take the stretch in as well):
/// the solver takes the stretch off a cable setpoint so that the arm-side length, not
/// only the slider, follows the plan, and adds it to a measurement to estimate the true
/// pose.
/// Fixed-point iterations of [`StretchModel::estimate`] at most, and its tolerance:
/// 1e-9 rad moves the prototype's tip by 0.7 nm, a thousandth of an encoder count (at
/// 1e-12 the iterations took a third of the solver process's time; the report's
/// estimate-vs-truth figure is the same to 0.1 µm either way).
const ESTIMATE_ITERATIONS: usize = 24;
/// The least share of the stretch's correction an estimate's iteration takes (see
/// `StretchModel::estimate`).
const MIN_STRETCH_SHARE: f64 = 1.0 / 16.0;
const ESTIMATE_TOLERANCE_RAD: f64 = 1e-9;

/// The share of the drag's correction [`StretchModel::estimate_moving`] starts at, and
/// its tolerance (0.1 mN moves the 16-joint arm's tip by about 0.2 µm).
const MOVING_DRAG_SHARE: f64 = 0.4;
const MOVING_DRAG_TOLERANCE_N: f64 = 1e-4;

/// The pretension [`StretchModel::pull_response`] probes with, N (the statics are linear
/// in it: any size gives the same shape).
const PULL_PROBE_N: f64 = 1.0;

#[derive(Debug, Clone)]
pub struct StretchModel {
    mechanics: MechanicsConfig,
    tensions: TensionModel,
    frames: Frames,
    lengths: Vec<f64>,
    displacements: Vec<f64>,
    /// No cable is broken in the prediction.
    intact: Vec<bool>,
    at_zero: Vec<f64>,
    /// Each cable's EA over the drawing's (`[calibration]`'s, or 1).
    stiffness: Vec<f64>,
    payload: Vector3<f64>,
    with_object: Vector3<f64>,
    /// The stretch of the last [`StretchModel::estimate`], its next warm start.
    last_stretch: Vec<f64>,
    /// The frames of an estimate's iterates, reused.
    fit_frames: Frames,
}

impl StretchModel {
    pub fn new(chain: &Chain, config: &cdhrm_shared::Config) -> Result<Self, StaticsError> {
        let m = &config.mechanics;
        let payload = Vector3::from(m.payload_wet_weight());
        let mut model = Self {
            mechanics: m.clone(),
            tensions: TensionModel::new(m),
            frames: Frames::default(),
            lengths: Vec::new(),
            displacements: Vec::new(),
            intact: Vec::new(),
            at_zero: Vec::new(),
            stiffness: config
                .calibration
                .as_ref()
                .map_or_else(|| vec![1.0; chain.cable_count()], |c| c.stiffness_factor.clone()),
            payload,
            with_object: payload + Vector3::from(config.gripper.object_wet_weight(m)),
            last_stretch: Vec::new(),
            fit_frames: Frames::default(),
        };
        let straight = chain.frames(&vec![0.0; chain.angle_count()]);
        model.at_zero = model.total(chain, &straight, false, &[])?;
        Ok(model)
    }

    fn total(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        holding_object: bool,
        link_forces: &[Vector3<f64>],
    ) -> Result<Vec<f64>, StaticsError> {
        self.tensions.set_payload_load(if holding_object { self.with_object } else { self.payload });
        let cables = chain.cable_count();
        self.intact.resize(cables, false);
        self.lengths.resize(cables, 0.0);
        self.displacements.resize(cables, 0.0);
        // The lengths from the spans the tension solve's Jacobian takes.
        let measure = Some((&mut self.lengths[..], &mut self.displacements[..]));
        let t = self.tensions.solve_pretensioned_measuring(chain, frames, &self.intact, link_forces, &[], measure)?;
        Ok(stretch_at(&self.mechanics, &self.stiffness, &self.lengths, &t.tension))
    }

    /// What a pretension the model does not know does to the cables at the pose in
    /// `frames`: per joint k, every cable's stretch when joint k's tensions are raised
    /// along its unit null vector n̂ (the plant's pretension), scaled so that joint k's own
    /// three average 1. Pulling a joint's three cables along n̂ bends nothing, so no one
    /// sees the plant's pretension but the cables themselves; and the proximal joints
    /// carry the distal cables' pull, so it reaches their cables too.
    pub fn pull_response(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        holding_object: bool,
        link_forces: &[Vector3<f64>],
    ) -> Result<Vec<Vec<f64>>, StaticsError> {
        let base = self.total(chain, frames, holding_object, link_forces)?;
        let n = chain.joints();
        let mut response = Vec::with_capacity(n);
        for k in 0..n {
            let mut extra = vec![0.0; n];
            extra[k] = PULL_PROBE_N;
            let measure = Some((&mut self.lengths[..], &mut self.displacements[..]));
            let t = self.tensions.solve_pretensioned_measuring(
                chain,
                frames,
                &self.intact,
                link_forces,
                &extra,
                measure,
            )?;
            let pulled = stretch_at(&self.mechanics, &self.stiffness, &self.lengths, &t.tension);
            let mut column: Vec<f64> = pulled.iter().zip(&base).map(|(p, b)| p - b).collect();
            let own = (column[3 * k] + column[3 * k + 1] + column[3 * k + 2]) / 3.0;
            if own > 0.0 {
                column.iter_mut().for_each(|v| *v /= own);
            }
            response.push(column);
        }
        Ok(response)
    }

    /// Stretch at angles `q` beyond the zero's, m per cable.
    pub fn relative(&mut self, chain: &Chain, q: &[f64], holding_object: bool) -> Result<Vec<f64>, StaticsError> {
        self.relative_loaded(chain, q, holding_object, &[])
    }

    /// As [`StretchModel::relative`], with `link_forces` on the links' middles (the
    /// motion's drag; none: empty).
    pub fn relative_loaded(
        &mut self,
        chain: &Chain,
        q: &[f64],
        holding_object: bool,
        link_forces: &[Vector3<f64>],
    ) -> Result<Vec<f64>, StaticsError> {
        if q.iter().any(|v| !v.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        let mut frames = std::mem::take(&mut self.frames);
        chain.frames_into(q, &mut frames);
        let s = self.relative_in(chain, &frames, holding_object, link_forces);
        self.frames = frames;
        s
    }

    /// The pose the measured slider positions hold: the cables-to-joints estimate of
    /// `measured` plus the stretch at that pose, iterated to its fixed point (the stretch
    /// moves the pose by tens of mrad, and the stretch at a pose that far off is tenths
    /// of a millimetre off, so one correction is not enough; each iteration shrinks the
    /// error by the stretch's few-% sensitivity to the pose). Falls back to the plain
    /// estimate if the statics fail. `link_forces`: the forces on the links' middles
    /// (the motion's drag at the measured instant; none: empty), whose stretch the
    /// cables hold too.
    pub fn estimate(
        &mut self,
        chain: &Chain,
        estimator: &mut crate::CableEstimator,
        measured: &[f64],
        holding_object: bool,
        link_forces: &[Vector3<f64>],
    ) -> crate::Estimate {
        let mut forces = link_forces.to_vec();
        self.fit(chain, estimator, measured, holding_object, &mut forces, None).0
    }

    /// As [`StretchModel::estimate`] of the sliders `measured` at `tick`, with the water
    /// drag of the motion the estimates themselves make (see [`EstimatedMotion`], which
    /// remembers this one), solved with the pose: the drag is the implicit
    /// −½ρC_dA·|v|·v of the pose being solved for, as the plant's is. `start` is the
    /// plan's drag (none: empty): the solve starts from it plus the last estimate's
    /// correction of it, and keeps it while no earlier estimate is remembered.
    #[allow(clippy::too_many_arguments)]
    pub fn estimate_moving(
        &mut self,
        chain: &Chain,
        estimator: &mut crate::CableEstimator,
        measured: &[f64],
        holding_object: bool,
        start: &[Vector3<f64>],
        motion: &mut EstimatedMotion,
        tick: u64,
    ) -> crate::Estimate {
        let zero = Vector3::zeros();
        let mut applied: Vec<_> = match motion.correction.len() == start.len() {
            true => start.iter().zip(&motion.correction).map(|(s, c)| s + c).collect(),
            false => start.to_vec(),
        };
        let (mut est, converged) =
            self.fit(chain, estimator, measured, holding_object, &mut applied, Some((motion, tick)));
        let correction: Vec<_> = match converged {
            true => applied.iter().enumerate().map(|(j, a)| a - start.get(j).unwrap_or(&zero)).collect(),
            // A motion too fast for the estimates' spacing (its drag's correction grew):
            // the plan's drag, and the next estimate starts from it again.
            false => {
                applied = start.to_vec();
                est = self.fit(chain, estimator, measured, holding_object, &mut applied, None).0;
                Vec::new()
            }
        };
        let mut frames = std::mem::take(&mut self.fit_frames);
        chain.frames_into(&est.angles, &mut frames);
        motion.remember(tick, link_middles(chain, &frames), correction.into_iter());
        self.fit_frames = frames;
        est
    }

    /// The fixed point of [`StretchModel::estimate`] with the forces `applied` on the
    /// links' middles; with `moving`, the drag of the motion from the last estimates to
    /// the pose being solved for, found in the same iterations (`applied` left at it).
    /// False when that drag's correction grew instead of converging, or the statics
    /// failed (the plain estimate then, and the next one starts cold).
    ///
    /// The drag's fixed point is stable but the plain iteration to it is not: an
    /// estimate a little off moves its velocity by that over the estimates' spacing, and
    /// the drag of that moves the pose back by more (on the 16-joint arm about twice as
    /// much, and the iteration ran 1.9 m away). So each iteration takes a share of the
    /// drag's correction, halved while the correction does not shrink.
    fn fit(
        &mut self,
        chain: &Chain,
        estimator: &mut crate::CableEstimator,
        measured: &[f64],
        holding_object: bool,
        applied: &mut Vec<Vector3<f64>>,
        mut moving: Option<(&EstimatedMotion, u64)>,
    ) -> (crate::Estimate, bool) {
        // Warm start: the last estimate's stretch (a stream of estimates moves little).
        let mut stretch = vec![0.0; measured.len()];
        if self.last_stretch.len() == measured.len() {
            stretch.copy_from_slice(&self.last_stretch);
        }
        let mut arm_side: Vec<f64> = measured.iter().zip(&stretch).map(|(m, s)| m + s).collect();
        let mut est = estimator.estimate(chain, &arm_side);
        let mut within = Vec::with_capacity(est.angles.len());
        let mut frames = std::mem::take(&mut self.fit_frames);
        let (mut velocities, mut drag) = (Vec::new(), Vec::new());
        // Each iteration takes this share of the stretch's correction: all of it while the
        // iteration contracts, half as much each time it does not. Near the joint limits
        // the fixed point alternates and grows (the stretch's sensitivity to the pose,
        // times the pose's to the cables, there beyond minus one: just beyond on the
        // prototype, where halved, that mode shrinks by 0.03 an iteration): a deep
        // circle's estimate converges instead of swinging millimetres about the pose.
        let (mut share, mut moved_before) = (1.0, f64::INFINITY);
        let (mut drag_share, mut change_before, mut first_change) = (MOVING_DRAG_SHARE, f64::INFINITY, None);
        let mut drag_change = 0.0;
        for _ in 0..ESTIMATE_ITERATIONS {
            // The stretch of the pose within the limits: an iterate beyond them (the
            // arm cannot be there) has no pulling tensions, and a stretch left stale by
            // one held every later estimate of a deep circle 50 mm off.
            within.clear();
            within.extend_from_slice(&est.angles);
            chain.clamp_to_limits(&mut within);
            chain.frames_into(&within, &mut frames);
            if let Some((motion, tick)) = moving {
                let middles = link_middles(chain, &frames);
                if motion.velocities(tick, &middles, &mut velocities) {
                    drag.clear();
                    drag.extend(
                        (0..middles.len()).map(|j| link_drag(&self.mechanics, chain, &frames, j, &velocities[j], None)),
                    );
                    applied.resize(drag.len(), Vector3::zeros());
                    drag_change = drag.iter().zip(applied.iter()).map(|(d, a)| (d - a).norm()).fold(0.0, f64::max);
                    if drag_change > 0.9 * change_before {
                        drag_share = (drag_share * 0.5).max(MIN_STRETCH_SHARE);
                    }
                    change_before = drag_change;
                    first_change.get_or_insert(drag_change);
                    for (a, d) in applied.iter_mut().zip(&drag) {
                        *a += drag_share * (d - *a);
                    }
                } else {
                    // Nothing to take a motion from: the start's drag stands.
                    moving = None;
                    drag_change = 0.0;
                }
            }
            let Ok(s) = self.relative_in(chain, &frames, holding_object, applied) else {
                // The plain estimate, and the next one starts cold.
                self.last_stretch.clear();
                self.fit_frames = frames;
                return (estimator.estimate(chain, measured), false);
            };
            for (((a, m), p), s) in arm_side.iter_mut().zip(measured).zip(&mut stretch).zip(&s) {
                *p += share * (s - *p);
                *a = m + *p;
            }
            let next = estimator.estimate(chain, &arm_side);
            let moved = next.angles.iter().zip(&est.angles).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            est = next;
            if moved < ESTIMATE_TOLERANCE_RAD && drag_change < MOVING_DRAG_TOLERANCE_N {
                break;
            }
            if moved > 0.9 * moved_before {
                share = (share * 0.5).max(MIN_STRETCH_SHARE);
            }
            moved_before = moved;
        }
        self.fit_frames = frames;
        self.last_stretch = stretch;
        let converged = drag_change.is_finite() && first_change.is_none_or(|first| drag_change <= first);
        (est, converged)
    }

    /// As [`StretchModel::relative_in`], with `held` (0 to 1) of the object's load.
    /// Stretch is linear in the load, so a share of it is a blend of the stretch without
    /// and with the object (both solved only while the share is between).
    pub fn relative_in_held(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        held: f64,
        link_forces: &[Vector3<f64>],
    ) -> Result<Vec<f64>, StaticsError> {
        if held <= 0.0 || held >= 1.0 {
            return self.relative_in(chain, frames, held >= 1.0, link_forces);
        }
        let free = self.relative_in(chain, frames, false, link_forces)?;
        let holding = self.relative_in(chain, frames, true, link_forces)?;
        Ok(free.iter().zip(&holding).map(|(f, h)| f + held * (h - f)).collect())
    }

    /// As [`StretchModel::relative`], for a pose whose frames the caller already has.
    pub fn relative_in(
        &mut self,
        chain: &Chain,
        frames: &Frames,
        holding_object: bool,
        link_forces: &[Vector3<f64>],
    ) -> Result<Vec<f64>, StaticsError> {
        let mut s = self.total(chain, frames, holding_object, link_forces)?;
        for (v, z) in s.iter_mut().zip(&self.at_zero) {
            *v -= z;
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::ArmConfig;

    fn setup() -> (Chain, TensionModel, MechanicsConfig) {
        let m = MechanicsConfig::default();
        (Chain::new(&ArmConfig::default()), TensionModel::new(&m), m)
    }

    #[test]
    fn weightless_straight_arm_has_every_cable_at_pretension() {
        let (chain, _, mut m) = setup();
        m.gravity_m_s2 = [0.0; 3];
        let mut model = TensionModel::new(&m);
        let t = model.solve(&chain, &[0.0; 10], &[false; 15]).unwrap();
        for (r, v) in t.tension.iter().enumerate() {
            assert!((v - m.min_tension_n).abs() < 1e-9, "cable {r}: {v}");
        }
    }

    /// Tensions balance the loads: the virtual-work equations hold for every angle.
    #[test]
    fn tensions_balance_the_loads_and_none_is_slack() {
        let (chain, mut model, m) = setup();
        let q = [0.2, -0.1, 0.3, 0.15, -0.25, 0.05, 0.1, 0.2, -0.3, -0.2];
        let t = model.solve(&chain, &q, &[false; 15]).unwrap();
        let jac = chain.cable_jacobian(&q);
        for mi in 0..10 {
            let pulled: f64 = (0..15).map(|r| jac[(r, mi)] * t.tension[r]).sum();
            assert!((pulled - t.joint_load[mi]).abs() < 1e-9, "angle {mi}: {pulled} vs {}", t.joint_load[mi]);
        }
        for k in 0..5 {
            let own = &t.tension[3 * k..3 * k + 3];
            let least = own.iter().copied().fold(f64::MAX, f64::min);
            assert!((least - m.min_tension_n).abs() < 1e-9, "joint {k}: slackest {least}");
        }
    }

    /// The generalized load equals the finite-difference gradient of the potential: of
    /// the links' wet weight, a payload at the end and a constant force on each link's
    /// middle (as the drag is, at one instant).
    #[test]
    fn joint_load_is_the_potential_gradient() {
        let (chain, mut model, m) = setup();
        let payload = Vector3::new(0.3, -0.2, -1.1);
        model.set_payload_load(payload);
        let forces: Vec<_> = (0..5).map(|j| Vector3::new(0.05 * j as f64, -0.1, 0.02 * (j as f64 - 2.0))).collect();
        let q = [0.1, 0.2, -0.2, 0.1, 0.3, -0.1, 0.0, 0.25, -0.15, 0.1];
        let t = model.solve_with(&chain, &q, &[false; 15], &forces).unwrap();
        let potential = |q: &[f64]| {
            let f = chain.frames(q);
            let w = Vector3::from(m.link_wet_weight());
            let mut v = -payload.dot(&f.origin[5]);
            for (j, force) in forces.iter().enumerate() {
                v -= (w + force).dot(&(f.centre[j] + f.rotation[j + 1].column(0) * link_middle(&chain)));
            }
            v
        };
        for mi in 0..10 {
            let h = 1e-6;
            let (mut qp, mut qm) = (q, q);
            qp[mi] += h;
            qm[mi] -= h;
            let grad = -(potential(&qp) - potential(&qm)) / (2.0 * h);
            assert!((grad - t.joint_load[mi]).abs() < 1e-6, "angle {mi}: {grad} vs {}", t.joint_load[mi]);
        }
    }

    #[test]
    fn a_payload_raises_the_tensions() {
        let (chain, mut model, mut m) = setup();
        let q = [0.0, 0.1, 0.0, 0.1, 0.0, 0.1, 0.0, 0.1, 0.0, 0.1];
        let unloaded = model.solve(&chain, &q, &[false; 15]).unwrap().max().1;
        m.payload_mass_kg = 0.5;
        let loaded = TensionModel::new(&m).solve(&chain, &q, &[false; 15]).unwrap().max().1;
        // 0.5 kg at ~0.6 m from the base is ~2.9 N·m on joint 1, shared by all 15 cables
        // that cross it at R = 34 mm.
        assert!(loaded > unloaded + 10.0, "{unloaded} -> {loaded}");
    }

    /// Straight, joint 5's load pulls toward two of its cables: with cable 13 broken its
    /// other two (14, 15) still balance it; with cable 14 broken the two left cannot (one
    /// would have to push), and the joint is reported unheld; with two broken, likewise.
    #[test]
    fn a_broken_cable_carries_nothing_and_may_leave_its_joint_unheld() {
        let (chain, mut model, _) = setup();
        let q = [0.0; 10];
        let broken = |cables: &[usize]| {
            let mut mask = [false; 15];
            cables.iter().for_each(|&r| mask[r] = true);
            mask
        };
        let intact = model.solve(&chain, &q, &[false; 15]).unwrap();
        assert!(intact.unheld_joints.is_empty());

        let held = model.solve(&chain, &q, &broken(&[12])).unwrap();
        assert!(held.unheld_joints.is_empty());
        assert_eq!(held.tension[12], 0.0);
        assert!(held.tension[13] > 0.0 && held.tension[14] > 0.0, "{:?}", &held.tension[12..]);
        assert_ne!(held.tension[13], intact.tension[13], "the joint's other cables take the load");

        for cables in [&[13][..], &[14], &[12, 13]] {
            let t = model.solve(&chain, &q, &broken(cables)).unwrap();
            assert_eq!(t.unheld_joints, vec![4], "cables {cables:?} broken");
            assert!(cables.iter().all(|&r| t.tension[r] == 0.0));
            assert!(t.tension.iter().all(|v| v.is_finite() && *v >= 0.0));
            // The joints before it are held as before.
            assert!(t.tension[..12].iter().all(|v| *v > 0.0));
        }
    }

    #[test]
    fn non_finite_angles_are_refused() {
        let (chain, mut model, _) = setup();
        let mut q = [0.0; 10];
        q[3] = f64::NAN;
        assert_eq!(model.solve(&chain, &q, &[false; 15]), Err(StaticsError::NotFinite));
    }

    /// The cables of a pose under the motion's drag hold its stretch: the estimate told
    /// the drag finds the pose, one not told is off by the drag's stretch (on a 16-joint
    /// arm writing in water, 0.4 mm at the tip before the solver told it).
    #[test]
    fn the_estimate_told_the_drag_finds_the_pose_the_cables_hold_under_it() {
        let config = cdhrm_shared::Config::from_toml_str("[arm]\njoints = 16\n", "test").unwrap();
        let chain = Chain::new(&config.arm);
        let mut model = StretchModel::new(&chain, &config).unwrap();
        let q: Vec<f64> = (0..chain.angle_count()).map(|m| 0.02 * ((m as f64) * 0.7).sin()).collect();
        // 0.05 N across every link, the drag of the task's 0.086 m/s in water.
        let drag = vec![Vector3::new(0.0, 0.05, -0.03); chain.joints()];
        let stretch = model.relative_loaded(&chain, &q, false, &drag).unwrap();
        let sliders: Vec<f64> = chain.cable_displacements(&q).iter().zip(&stretch).map(|(l, s)| l - s).collect();
        let tip = chain.forward(&q).position;
        let mut estimator = crate::CableEstimator::new();
        let told = model.estimate(&chain, &mut estimator, &sliders, false, &drag);
        let mut model = StretchModel::new(&chain, &config).unwrap();
        let untold = model.estimate(&chain, &mut estimator, &sliders, false, &[]);
        let (told, untold) = ((told.pose.position - tip).norm(), (untold.pose.position - tip).norm());
        assert!(told < 1e-6, "told the drag: {told} m from the tip");
        assert!(untold > 20.0 * told.max(1e-6), "not told: {untold} m, told: {told} m");
    }

    /// The last of 21 estimates 10 ticks apart along a bend at `rate` rad/s an angle, and
    /// the estimate with the plan's drag: their distances to the true tip, m.
    fn moving_estimate_errors(rate: f64) -> (f64, f64) {
        let config = cdhrm_shared::Config::from_toml_str("[arm]\njoints = 16\n", "test").unwrap();
        let chain = Chain::new(&config.arm);
        let dt = config.clock.period_s();
        let pose_at = |t: f64| -> Vec<f64> {
            (0..chain.angle_count()).map(|m| 0.02 * ((m as f64) * 0.7).sin() + rate * t).collect()
        };
        let mut truth = StretchModel::new(&chain, &config).unwrap();
        let mut model = StretchModel::new(&chain, &config).unwrap();
        let (mut estimator, mut motion) = (crate::CableEstimator::new(), EstimatedMotion::new(dt));
        let (mut moving, mut planned_only) = (f64::NAN, f64::NAN);
        for tick in (0..=200).step_by(10) {
            let t = tick as f64 * dt;
            let q = pose_at(t);
            let frames = chain.frames(&q);
            // The true drag: the middles' velocity by a central difference of 1 µs.
            let ahead = link_middles(&chain, &chain.frames(&pose_at(t + 1e-6)));
            let behind = link_middles(&chain, &chain.frames(&pose_at(t - 1e-6)));
            let drag: Vec<_> = (0..chain.joints())
                .map(|j| link_drag(&config.mechanics, &chain, &frames, j, &((ahead[j] - behind[j]) / 2e-6), None))
                .collect();
            let stretch = truth.relative_loaded(&chain, &q, false, &drag).unwrap();
            let sliders: Vec<f64> = chain.cable_displacements(&q).iter().zip(&stretch).map(|(l, s)| l - s).collect();
            let tip = frames.end().position;
            // The plan's drag, 10 % short of the true motion's.
            let planned: Vec<_> = drag.iter().map(|d| 0.9 * d).collect();
            let est = model.estimate_moving(&chain, &mut estimator, &sliders, false, &planned, &mut motion, tick);
            moving = (est.pose.position - tip).norm();
            let mut plain = StretchModel::new(&chain, &config).unwrap();
            planned_only =
                (plain.estimate(&chain, &mut estimator, &sliders, false, &planned).pose.position - tip).norm();
        }
        (moving, planned_only)
    }

    /// A 16-joint arm bending at 5 mrad/s an angle (its tip at about 0.1 m/s), its
    /// cables holding the drag of that motion, the plan's drag 10 % short of it: the
    /// estimate that takes the drag of the motion its own estimates make finds the pose
    /// (the first estimate's error, the plan's, fading by about a third an estimate),
    /// one that takes the plan's is off by the difference's stretch. The plain iteration
    /// of that drag ran away on this arm (see `StretchModel::fit`).
    #[test]
    fn the_estimate_takes_the_drag_of_the_motion_its_estimates_make() {
        let (moving, planned_only) = moving_estimate_errors(0.005);
        assert!(moving < 1e-6, "with its own motion's drag: {moving} m from the tip");
        assert!(planned_only > 10.0 * moving.max(1e-7), "with the plan's drag: {planned_only} m, own: {moving} m");
    }

    /// Ten times faster (the tip at about 1 m/s): the iteration of the drag's correction
    /// grows instead of converging, and the estimate falls back to the plan's drag, no
    /// worse than it (the plain iteration had run metres away).
    #[test]
    fn a_motion_too_fast_for_the_estimates_spacing_is_estimated_no_worse_than_with_the_plan() {
        let (moving, planned_only) = moving_estimate_errors(0.05);
        assert!(moving.is_finite() && moving <= planned_only * 1.001, "own: {moving} m, plan's: {planned_only} m");
    }

    /// At the corners of the joint limits (the sweep's deep circle on the prototype) the
    /// estimate's fixed point alternates and grows unless each correction is halved:
    /// there it swung 4-5 mrad about the pose, and a stale stretch once held it 50 mm
    /// off. Cold, the estimate finds the pose the cables hold to within 0.1 µm at the tip.
    #[test]
    fn the_estimate_converges_at_the_corners_of_the_joint_limits() {
        let config = cdhrm_shared::Config::default();
        let chain = Chain::new(&config.arm);
        let q = [-0.4204, 0.4289, 0.03, 0.1069, 0.4291, -0.3914, 0.4327, -0.4293, 0.4282, -0.4118];
        let mut model = StretchModel::new(&chain, &config).unwrap();
        let stretch = model.relative(&chain, &q, false).unwrap();
        let sliders: Vec<f64> = chain.cable_displacements(&q).iter().zip(&stretch).map(|(l, s)| l - s).collect();
        let tip = chain.forward(&q).position;
        let mut estimator = crate::CableEstimator::new();
        let mut model = StretchModel::new(&chain, &config).unwrap();
        for k in 0..3 {
            let e = model.estimate(&chain, &mut estimator, &sliders, false, &[]);
            let off = (e.pose.position - tip).norm();
            assert!(off < 1e-7, "estimate {k}: {off} m from the tip");
        }
    }
}
