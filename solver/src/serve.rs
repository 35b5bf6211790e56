//! `cdhrm-kinematics serve`: the IK/cable-solver process. Each TaskSetpoint becomes a
//! CableSetpoint (displacements from warm-started IK, rates from the IK path itself); every
//! `pose_every_ticks`-th SensorFeedback becomes a PoseEstimate (cables to joints). It runs
//! in the node runtime like every other process.
//!
//! Safety contract: never NaN, never a joint outside its limits (the IK guarantees
//! both and refuses non-finite input); an unreachable point sends the nearest reachable
//! one flagged; no cable is asked to move faster than its slider can (rate limit).

use crate::tip_loop::TipLoop;
use cdhrm_kinematics::follow::FollowTheLeader;
use cdhrm_kinematics::statics::MotionDrag;
use cdhrm_kinematics::StaticsError;
use cdhrm_kinematics::{CableEstimator, Chain, EstimatedMotion, Frames, IkSolution, IkSolver, IkTarget, StretchModel};
use cdhrm_runtime::{Flow, Process, Runtime, HEALTH_EVERY_TICKS};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{Error, Inbox, Outbox};
use cdhrm_shared::{
    CableSetpoint, Config, PoseEstimate, ProcessState, SensorFeedback, ServoStatus, TaskSetpoint, TipMeasurement,
    MAX_ANGLES, MAX_CABLES,
};
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// A pose estimate of every tick that is a multiple of this (200 Hz at 1 kHz, 100 Hz
/// beyond SHORT_ARM_JOINTS): enough to watch the arm and to start the planner from,
/// while an estimate every tick (a stretch-compensated cables-to-joints fit) took a sixth
/// of the CPU the lockstep loop shares. Fixed ticks, not the newest sample at a wake-up:
/// a lockstep run's estimates (and the warm starts between them) are then the same in
/// every run. Every 5 ticks where it is cheap: the estimate takes the drag of its own
/// motion from the estimates before it, and 10 ms apart they saw an 8-joint arm's 20 ms
/// swing out of its plane late (the sweep's slim8 deep circle: 10.4 µm RMS off the
/// truth, 8.7 every 5 ticks). Beyond, the estimate grows as N^2.7 (0.26 ms at N = 16,
/// 16 ms at 64, `cargo bench -p cdhrm-kinematics -- pose_estimate`), and twice as many
/// took lockstep N = 64 from 1.30 to 0.82 times real time.
const fn pose_every_ticks(joints: usize) -> u64 {
    if joints <= SHORT_ARM_JOINTS {
        5
    } else {
        10
    }
}
/// The longest arm estimated every 5 ticks.
const SHORT_ARM_JOINTS: usize = 16;
/// Between task setpoints the process looks at the feedback this often (it is woken by
/// task setpoints only).
const FEEDBACK_POLL: Duration = Duration::from_millis(1);
/// The last pose estimate is sent again after this long without a new one (a planner
/// restarted while the lockstep clock stands still starts from it).
const POSE_RESEND: Duration = Duration::from_millis(50);
/// Measured angles within this of straight (0.1°, tens of encoder counts) start the stream cold, rad: as the planner's
/// check does from the straight arm, so that both take the same joint path.
const STRAIGHT_START_RAD: f64 = 2e-3;

pub struct KinematicsProcess {
    task_in: Inbox<TaskSetpoint>,
    feedback_in: Inbox<SensorFeedback>,
    cable_out: Outbox<CableSetpoint>,
    pose_out: Outbox<PoseEstimate>,
    /// With `[tip_loop]`: the tracker's topic and the outer loop it feeds.
    tip_loop: Option<(Inbox<TipMeasurement>, TipLoop)>,
    /// Task setpoints received, not yet due for conversion (with the tip loop, a task
    /// waits until the clock is within its lead; without, none waits).
    waiting: VecDeque<TaskSetpoint>,
    chain: Chain,
    dt: f64,
    planning_load: u32,
    solver: IkSolver,
    load_solver: IkSolver,
    /// The straight arm: the planning load's cold seed.
    cold_seed: Vec<f64>,
    converter: Converter,
    estimator: CableEstimator,
    pose_stretch: Option<StretchModel>,
    /// The motion the pose estimates make, whose water drag the cables hold.
    estimated_motion: EstimatedMotion,
    /// Per cable: where its encoder reads zero off the straight arm's slider
    /// (`[calibration]`'s; 0 as drawn). A reading plus its zero is the slider's position.
    encoder_zero_m: Vec<f64>,
    /// The readings plus their zeros, reused from one estimate to the next.
    sliders: Vec<f64>,
    /// The setpoint converted last, sent once the next one gives its rate.
    pending: Option<CableSetpoint>,
    /// The setpoint sent last: tick and displacements.
    before: Option<CableSetpoint>,
    /// The first estimate's angles: the stream's first seed.
    measured_angles: Option<Vec<f64>>,
    /// The newest well-formed sample seen.
    newest_feedback: Option<SensorFeedback>,
    /// The stream is converted after this tick (see `stream_start`).
    stream_after: Option<u64>,
    /// Task setpoints skipped (see `skip`).
    skipped: u64,
    last_tick: u64,
    last_pose: Option<PoseEstimate>,
    last_pose_sent: Instant,
    health_period: u64,
}

impl KinematicsProcess {
    pub fn new(rt: &mut Runtime, planning_load: u32) -> Result<Self, Error> {
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        // The arm as calibrated (`[calibration]`), or as drawn.
        let chain = cdhrm_kinematics::as_built::controller_chain(config);
        let process = Self {
            task_in: Inbox::taking(node, domain, Topic::TaskSetpoint, Party::KINEMATICS)?,
            // Read every `pose_every_ticks`-th sample; woken by none (see FEEDBACK_POLL).
            feedback_in: Inbox::taking(node, domain, Topic::SensorFeedback, Party::KINEMATICS)?,
            cable_out: Outbox::producing(node, domain, Topic::CableSetpoint)?,
            pose_out: Outbox::producing(node, domain, Topic::PoseEstimate)?,
            tip_loop: match TipLoop::new(config) {
                Some(tip_loop) => Some((Inbox::taking(node, domain, Topic::Tracker, Party::KINEMATICS)?, tip_loop)),
                None => None,
            },
            waiting: VecDeque::new(),
            dt: config.clock.period_s(),
            planning_load,
            solver: IkSolver::of_stream(chain.clone(), config.clock.period_s(), config),
            load_solver: IkSolver::new(chain.clone()),
            cold_seed: vec![0.0; chain.angle_count()],
            converter: Converter::new(&chain, config),
            estimator: CableEstimator::new(),
            pose_stretch: config.mechanics.compensate_stretch.then(|| StretchModel::new(&chain, config).ok()).flatten(),
            estimated_motion: EstimatedMotion::new(config.clock.period_s()),
            encoder_zero_m: encoder_zeros(config, &chain),
            sliders: Vec::with_capacity(chain.cable_count()),
            pending: None,
            before: None,
            measured_angles: None,
            newest_feedback: None,
            stream_after: None,
            skipped: 0,
            last_tick: 0,
            last_pose: None,
            last_pose_sent: Instant::now(),
            health_period: 0,
            chain,
        };
        info!(joints = process.chain.joints(), tip_loop = process.tip_loop.is_some(), "kinematics ready");
        Ok(process)
    }

    /// Estimate the pose of every pending feedback whose tick is due; while the clock
    /// stands (lockstep, waiting for the planner) send the last estimate again instead
    /// (a second estimate of the same sample would move in its last bits with the stretch
    /// model's warm start, and the planner starts from whichever it reads).
    fn estimate_poses(&mut self) -> Result<(), Error> {
        let mut estimated = false;
        while let Some(fb) = self.feedback_in.try_recv()? {
            if !fb.is_well_formed(self.chain.cable_count()) {
                continue;
            }
            let due = fb.tick.is_multiple_of(pose_every_ticks(self.chain.joints()))
                && self.last_pose.is_none_or(|p| fb.tick > p.tick);
            if due {
                self.estimate(&fb)?;
                estimated = true;
            }
            self.newest_feedback = Some(fb);
        }
        if let (false, Some(pose)) = (estimated, &mut self.last_pose) {
            if self.last_pose_sent.elapsed() >= POSE_RESEND {
                pose.published_ns = monotonic_ns();
                self.pose_out.send(pose)?;
                self.last_pose_sent = Instant::now();
            }
        }
        Ok(())
    }

    /// The pose cable displacements (of a slider's side) say at `tick`.
    fn estimate_pose(&mut self, tick: u64, displacement: &[f64]) -> cdhrm_kinematics::estimate::Estimate {
        let read = &displacement[..self.chain.cable_count()];
        self.sliders.clear();
        self.sliders.extend(read.iter().zip(&self.encoder_zero_m).map(|(r, z)| r + z));
        let (object_held, drag) = self.converter.load_at(tick);
        match &mut self.pose_stretch {
            Some(model) => {
                let motion = &mut self.estimated_motion;
                model.estimate_moving(&self.chain, &mut self.estimator, &self.sliders, object_held, drag, motion, tick)
            }
            None => self.estimator.estimate(&self.chain, &self.sliders),
        }
    }

    /// Where the stream starts, found at its first task: the tick after which tasks
    /// are converted, with the first seed set. At a normal start the first task is
    /// after the clock's tick and the seed is the first measured pose (the arm has
    /// rested since; estimating again would move the estimator's warm start, and every
    /// later estimate in its last bits). A restarted solver is
    /// replayed the topics' history, tasks whose tick has passed among them: it joins
    /// the stream where the servo's reference is (its newest status: the dead solver's
    /// own setpoint, whose posture the cables give back to 0.01 mrad), or failing that
    /// where the arm is. Seeded from the first sample it saw instead (100 ticks old),
    /// the redundant arm's minimum-norm steps took another posture, 1.6-2.9 mrad off the
    /// uninterrupted stream (65-120 µm on the cables); from the measured pose, 0.2 mrad
    /// (8-12 µm: tracking and estimate errors).
    fn stream_start(&mut self, rt: &Runtime, first_task: u64, fb: &SensorFeedback) -> Result<u64, Error> {
        if first_task > fb.tick && self.measured_angles.is_some() {
            return Ok(fb.tick);
        }
        let joined = if first_task <= fb.tick { servo_reference(rt, self.chain.cable_count())? } else { None };
        let (tick, cables) = joined.unwrap_or((fb.tick, fb.displacement));
        let est = self.estimate_pose(tick, &cables);
        self.seed_from(tick, &est.angles);
        if joined.is_some() {
            info!(tick, "joined the stream at the servo's reference");
        }
        Ok(tick)
    }

    /// The stream's first seed: `angles` (of the pose the cables say at `tick`), within
    /// the limits (zero when the arm is straight).
    fn seed_from(&mut self, tick: u64, angles: &[f64]) {
        let mut seed = angles.to_vec();
        self.chain.clamp_to_limits(&mut seed);
        if seed.iter().all(|a| a.abs() < STRAIGHT_START_RAD) {
            seed.fill(0.0);
        }
        info!(
            tick,
            largest_rad = seed.iter().fold(0.0_f64, |m, a| m.max(a.abs())),
            "the stream's first seed, from the cables"
        );
        self.measured_angles = Some(seed);
    }

    fn estimate(&mut self, fb: &SensorFeedback) -> Result<(), Error> {
        let est = self.estimate_pose(fb.tick, &fb.displacement);
        let mut pose = PoseEstimate {
            tick: fb.tick,
            sampled_ns: fb.sampled_ns,
            published_ns: 0,
            angle_count: self.chain.angle_count() as u32,
            _pad: 0,
            angles: [0.0; MAX_ANGLES],
            // In the world: the stage carries the base (0 without one).
            position: (est.pose.position + Vector3::new(fb.stage_m, 0.0, 0.0)).into(),
            rotation: std::array::from_fn(|r| std::array::from_fn(|c| est.pose.rotation[(r, c)])),
            residual: est.residual_rms,
        };
        pose.angles[..est.angles.len()].copy_from_slice(&est.angles);
        pose.published_ns = monotonic_ns();
        self.pose_out.send(&pose)?;
        self.last_pose = Some(pose);
        self.last_pose_sent = Instant::now();
        if self.measured_angles.is_none() {
            self.seed_from(fb.tick, &est.angles);
        }
        self.last_tick = fb.tick;
        Ok(())
    }

    /// Whether `task` is to be skipped (and counted): before the stream's start (see
    /// `stream_start`, which the first task settles), or sent again by a restarted
    /// planner (it resumes after the clock's tick, behind what its predecessor had
    /// streamed ahead), so converted already.
    fn skip(&mut self, rt: &Runtime, task: &TaskSetpoint) -> Result<bool, Error> {
        if let (None, None, Some(fb)) = (self.stream_after, &self.converter.previous_angles, self.newest_feedback) {
            self.stream_after = Some(self.stream_start(rt, task.tick, &fb)?);
        }
        let converted = self.converter.previous.as_ref().map(|(tick, _)| *tick);
        let skip = self.stream_after.max(converted).is_some_and(|t| task.tick <= t);
        self.skipped += u64::from(skip);
        Ok(skip)
    }

    /// Convert every pending task setpoint. Each setpoint leaves one task later, with its
    /// rate as the central difference of its neighbours (the IK path's own rate, posture
    /// motion included, which no Jacobian of the task velocity alone gives).
    fn convert_tasks(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        // No stream without a seed: the tasks wait in the inbox for the first sample.
        if self.converter.previous_angles.is_none() && self.newest_feedback.is_none() {
            return Ok(());
        }
        while let Some(task) = self.task_in.try_recv()? {
            self.waiting.push_back(task);
        }
        while let Some(task) = self.next_due() {
            let received_ns = monotonic_ns();
            if self.skip(rt, &task)? {
                continue;
            }
            let trim = self.tip_loop.as_mut().map_or_else(Vector3::zeros, |(_, l)| l.trim_for(task.tick));
            let seed = self.converter.previous_angles.clone().or_else(|| self.measured_angles.clone());
            for _ in 0..self.planning_load {
                let target = IkTarget { position: Vector3::from(task.position), direction: None };
                std::hint::black_box(self.load_solver.solve(&target, &self.cold_seed).ok());
            }
            let sp = match self.converter.convert(&mut self.solver, &task, seed, trim, received_ns) {
                Ok((sp, achieved)) => {
                    if let Some((_, tip_loop)) = &mut self.tip_loop {
                        tip_loop.given(task.tick, Vector3::from(task.position), achieved);
                    }
                    sp
                }
                Err(e) => {
                    warn!(tick = task.tick, "task setpoint refused: {e}");
                    rt.health.sample.rejected += 1;
                    continue;
                }
            };
            if sp.reachable == 0 {
                warn!(tick = task.tick, error_m = sp.position_error, "unreachable task point: sending the nearest");
            }
            if let Some(mut p) = self.pending.take() {
                set_rate(&mut p, self.before.as_ref(), Some(&sp), self.dt);
                p.kinematics_published_ns = monotonic_ns();
                self.cable_out.send(&p)?;
                self.before = Some(p);
            }
            if sp.last != 0 {
                let mut last = sp;
                set_rate(&mut last, self.before.as_ref(), None, self.dt);
                last.kinematics_published_ns = monotonic_ns();
                self.cable_out.send(&last)?;
                self.before = None;
            } else {
                self.pending = Some(sp);
            }
            rt.health.sample.cycles += 1;
        }
        Ok(())
    }

    /// The next waiting task, if it is due: at once without the tip loop; with it, once
    /// the clock (the newest feedback) is within the loop's lead of the task.
    fn next_due(&mut self) -> Option<TaskSetpoint> {
        let task = self.waiting.front()?;
        let due = match (&self.tip_loop, &self.newest_feedback) {
            (None, _) => true,
            (Some((_, tip_loop)), Some(fb)) => tip_loop.due(task.tick, fb.tick),
            (Some(_), None) => false,
        };
        if due {
            self.waiting.pop_front()
        } else {
            None
        }
    }

    /// Hand the tracker's new measurements to the tip loop (after the feedback is read:
    /// see `TipLoop::trim_for`).
    fn receive_tracker(&mut self) -> Result<(), Error> {
        if let Some((inbox, tip_loop)) = &mut self.tip_loop {
            while let Some(m) = inbox.try_recv()? {
                if m.is_well_formed() {
                    tip_loop.receive(m);
                }
            }
        }
        Ok(())
    }
}

impl Process for KinematicsProcess {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        // Woken by a task setpoint, or after FEEDBACK_POLL to look at the feedback.
        self.task_in.wait(FEEDBACK_POLL)?;
        self.estimate_poses()?;
        self.receive_tracker()?;
        self.convert_tasks(rt)?;
        // Once per HEALTH_EVERY_TICKS ticks of the clock, not on every wake-up in that tick.
        if self.last_tick / HEALTH_EVERY_TICKS != self.health_period {
            self.health_period = self.last_tick / HEALTH_EVERY_TICKS;
            rt.health.publish(ProcessState::Running, self.last_tick)?;
        }
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.last_tick
    }

    fn stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        info!(
            setpoints = rt.health.sample.cycles,
            rejected = rt.health.sample.rejected,
            skipped = self.skipped,
            "kinematics stopped"
        );
        if let Some((_, tip_loop)) = &self.tip_loop {
            let c = &tip_loop.counts;
            info!(
                used = c.used,
                dropouts = c.dropouts,
                refused = c.refused,
                unmatched = c.unmatched,
                clamped = c.clamped,
                largest_trim_m = c.largest_trim_m,
                "tip loop stopped"
            );
        }
        Ok(())
    }
}

/// How long a restarted solver waits for the servo's status (its history).
const REFERENCE_WAIT: Duration = Duration::from_millis(300);

/// The servo's newest reference: its tick and desired displacements (None: no status
/// within REFERENCE_WAIT, or a malformed one). Subscribed for this once: the status
/// topic's history brings it.
fn servo_reference(rt: &Runtime, cables: usize) -> Result<Option<(u64, [f64; MAX_CABLES])>, Error> {
    let status = Inbox::<ServoStatus>::taking(&rt.node, &rt.domain, Topic::ServoStatus, Party::KINEMATICS)?;
    let deadline = Instant::now() + REFERENCE_WAIT;
    let mut newest: Option<ServoStatus> = None;
    while Instant::now() < deadline {
        while let Some(s) = status.try_recv()? {
            newest = Some(s);
        }
        if newest.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    // Read from shared memory: only a reference of this arm's cables, finite and within
    // a slider's reach, may seed the solver.
    let usable = |s: &ServoStatus| {
        s.cable_count as usize == cables && s.desired[..cables].iter().all(|v| v.is_finite() && v.abs() <= 0.2)
    };
    Ok(newest.filter(usable).map(|s| (s.tick, s.desired)))
}

/// Rate of `sp` from its neighbours' displacements, and the stage's (central where both
/// exist).
fn set_rate(sp: &mut CableSetpoint, before: Option<&CableSetpoint>, after: Option<&CableSetpoint>, dt: f64) {
    let n = sp.cable_count as usize;
    let (b, a) = (before.copied().unwrap_or(*sp), after.copied().unwrap_or(*sp));
    let span = a.tick.saturating_sub(b.tick) as f64 * dt;
    let rate = |from: f64, to: f64| if span > 0.0 { (to - from) / span } else { 0.0 };
    for r in 0..n {
        sp.rate[r] = rate(b.displacement[r], a.displacement[r]);
    }
    sp.stage_rate_m_s = rate(b.stage_m, a.stage_m);
}

/// Task setpoints to cable setpoints, with the warm start and the rate limit as state.
struct Converter {
    chain: Chain,
    frames: Frames,
    displacement: Vec<f64>,
    previous_angles: Option<Vec<f64>>,
    previous: Option<(u64, Vec<f64>)>,
    max_step_m_per_tick: f64,
    /// With `mechanics.compensate_stretch`: the cables' predicted stretch, added to
    /// every setpoint.
    stretch: Option<StretchModel>,
    /// The object's load as the stretch compensation counts it (0 to 1), in task time.
    held: HeldLoad,
    /// The desired motion, whose water drag the stretch compensation counts (left out,
    /// its stretch bent a long arm off its path: N = 16 "ZJU", 453 µm RMS at the
    /// end-effector, 92 µm with it).
    motion_drag: MotionDrag,
    mechanics: cdhrm_shared::config::MechanicsConfig,
    /// Per cable: its encoder's zero (see `KinematicsProcess::encoder_zero_m`): a slider
    /// position less it is what the encoder is to read.
    encoder_zero_m: Vec<f64>,
    /// The loads the stretch compensation counted at the ticks a pose is estimated at
    /// (every `pose_every_ticks`-th), for the estimate: the cables hold their stretch too.
    loads_of_estimated_ticks: VecDeque<TickLoad>,
    /// The tip loop's trim as joint angles: its damping, m, and the end's Jacobians and
    /// the trimmed angles, reused.
    trim_damping_m: f64,
    end_position_jacobian: Vec<Vector3<f64>>,
    end_axis_jacobian: Vec<Vector3<f64>>,
    trimmed: Vec<f64>,
    /// With an insertion stage: follow-the-leader's postures for `follow` tasks, and
    /// whether the arm has one (its setpoint rides every cable setpoint).
    follow: Option<FollowTheLeader>,
    stage: bool,
    follow_angles: Vec<f64>,
}

/// The tip loop's trim is taken into the angles by least squares damped by this share of
/// the arm's straight length: a direction along which the tip moves less than this per
/// radian (the straight arm's own axis) takes the trim only in part, and never at the
/// price of a large joint motion.
const TRIM_DAMPING: f64 = 0.05;

/// Estimated ticks whose loads are remembered: 320 ticks or more, beyond the planner's
/// lead (200 ticks).
const LOADS_REMEMBERED: usize = 64;

/// The loads on the arm at one tick as the commands have them, for the estimate of the
/// pose at that tick: whether the jaws hold the object (the converted task runs up to the
/// planner's lead ahead of the cables measured: counted from the newest task, and ramped
/// as the compensation ramps it, the estimate of a grasp took the object's stretch 0.2 s
/// early) and the desired motion's drag on the links' middles (where the estimate's drag
/// of the arm's own motion starts from; see `StretchModel::estimate_moving`).
struct TickLoad {
    tick: u64,
    object_held: bool,
    drag: Vec<Vector3<f64>>,
}

/// Each cable's encoder zero, m: `[calibration]`'s, or 0 (homed exactly).
fn encoder_zeros(config: &Config, chain: &Chain) -> Vec<f64> {
    cdhrm_kinematics::as_built::controller_deviations(config)
        .map_or_else(|| vec![0.0; chain.cable_count()], |d| d.encoder_zero_m)
}

/// How much of the object's load the stretch compensation counts, from the gripper
/// command alone (so that a lockstep run stays a function of its task): none until the
/// jaws have had their closing time, then ramped in over HOLD_RAMP_S; ramped out once
/// they have had half of it to open (the plant lets go at half open). Counted at once when
/// the command came on, it stepped every cable's setpoint by up to 25 µm in one tick
/// 0.3 s before the jaws took the object, and the drive's current hit its 5 A limit.
struct HeldLoad {
    share: f64,
    /// Whether the jaws hold the object at the newest task tick, as the command has it:
    /// from the end of their closing time until they are half open. The plant takes the
    /// load then at once, so that the cables' stretch steps and the estimate's must too.
    jaws_hold: bool,
    /// Task ticks the gripper command has been on (positive) or off (negative).
    ticks_in_state: i64,
    close_ticks: i64,
    step_per_tick: f64,
}

/// Time over which the compensation takes the object's load in or out, s.
const HOLD_RAMP_S: f64 = 0.1;

impl HeldLoad {
    fn new(config: &Config) -> Self {
        let dt = config.clock.period_s();
        Self {
            share: 0.0,
            jaws_hold: false,
            ticks_in_state: -1,
            close_ticks: (config.gripper.close_time_s / dt).round() as i64,
            step_per_tick: dt / HOLD_RAMP_S,
        }
    }

    /// Advance by `ticks` of task time with the gripper commanded `closed`.
    fn advance(&mut self, closed: bool, ticks: u64) -> f64 {
        // Past this many ticks in one state the share has settled.
        let settled = self.close_ticks as u64 + (1.0 / self.step_per_tick).ceil() as u64 + 1;
        for _ in 0..ticks.min(settled) {
            self.ticks_in_state = match (closed, self.ticks_in_state >= 0) {
                (true, true) => self.ticks_in_state + 1,
                (false, false) => self.ticks_in_state - 1,
                (true, false) => 0,
                (false, true) => -1,
            };
            let target = if self.ticks_in_state >= self.close_ticks {
                self.jaws_hold = true;
                1.0
            } else if -self.ticks_in_state > self.close_ticks / 2 {
                self.jaws_hold = false;
                0.0
            } else {
                self.share
            };
            self.share += (target - self.share).clamp(-self.step_per_tick, self.step_per_tick);
        }
        self.share
    }
}

/// Why a task setpoint was refused (counted in Health's `rejected`, nothing sent).
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("non-finite position, velocity or direction")]
    NotFinite,
    #[error("tick {tick} not after {previous}")]
    NotAfter { tick: u64, previous: u64 },
    #[error("solver produced a non-finite cable value")]
    NotFiniteAnswer,
    #[error(transparent)]
    Ik(#[from] cdhrm_kinematics::ik::IkError),
    #[error(transparent)]
    Stretch(#[from] StaticsError),
    #[error("a follow-the-leader task for an arm without an insertion stage or a path it can follow ([insertion])")]
    NoStage,
    #[error("follow-the-leader: {0}")]
    Follow(#[from] cdhrm_kinematics::follow::FollowError),
}

impl Converter {
    fn new(chain: &Chain, config: &Config) -> Self {
        Self {
            chain: chain.clone(),
            frames: Frames::default(),
            displacement: vec![0.0; chain.cable_count()],
            previous_angles: None,
            previous: None,
            max_step_m_per_tick: config.hardware.cable_rate_limit_m_s() * config.clock.period_s(),
            stretch: config.mechanics.compensate_stretch.then(|| StretchModel::new(chain, config).ok()).flatten(),
            held: HeldLoad::new(config),
            motion_drag: MotionDrag::new(config.clock.period_s()),
            mechanics: config.mechanics.clone(),
            encoder_zero_m: encoder_zeros(config, chain),
            loads_of_estimated_ticks: VecDeque::with_capacity(LOADS_REMEMBERED),
            trim_damping_m: TRIM_DAMPING * chain.straight_length(),
            end_position_jacobian: vec![Vector3::zeros(); chain.angle_count()],
            end_axis_jacobian: vec![Vector3::zeros(); chain.angle_count()],
            trimmed: Vec::with_capacity(chain.angle_count()),
            // Validated with the config; a path the planner could not follow is refused
            // there, before any task comes.
            follow: config.insertion.present.then(|| FollowTheLeader::of_config(chain.clone(), config).ok()).flatten(),
            stage: config.insertion.present,
            follow_angles: vec![0.0; chain.angle_count()],
        }
    }

    /// Whether the jaws hold the object at `tick`, and the desired motion's drag there, if
    /// it was converted lately and is one the pose is estimated at (else as at the newest
    /// task, without drag).
    fn load_at(&self, tick: u64) -> (bool, &[Vector3<f64>]) {
        self.loads_of_estimated_ticks
            .iter()
            .find(|l| l.tick == tick)
            .map_or((self.held.jaws_hold, &[]), |l| (l.object_held, l.drag.as_slice()))
    }

    /// The angles `solved` (whose frames are in `self.frames`) moved so that the tip moves
    /// by `trim` and the tool axis, where the task gives one, does not turn: by damped
    /// least squares on the end's Jacobians, within the limits, into `self.trimmed`.
    /// Returns the tip's motion achieved (first order).
    fn trim_angles(&mut self, solved: &[f64], trim: Vector3<f64>, holds_axis: bool) -> Vector3<f64> {
        let (p, a) = (&mut self.end_position_jacobian, &mut self.end_axis_jacobian);
        self.chain.end_jacobians_from(&self.frames, p, a);
        // Rows: the tip's position (m), then the axis (scaled to m by the arm's length).
        let length = self.chain.straight_length();
        let row = |m: usize| {
            let axis = if holds_axis { a[m] * length } else { Vector3::zeros() };
            nalgebra::Vector6::new(p[m].x, p[m].y, p[m].z, axis.x, axis.y, axis.z)
        };
        let mut normal = nalgebra::Matrix6::identity() * self.trim_damping_m.powi(2);
        for m in 0..solved.len() {
            normal += row(m) * row(m).transpose();
        }
        let wanted = nalgebra::Vector6::new(trim.x, trim.y, trim.z, 0.0, 0.0, 0.0);
        let Some(y) = normal.cholesky().map(|c| c.solve(&wanted)) else { return Vector3::zeros() };
        self.trimmed.clear();
        self.trimmed.extend((0..solved.len()).map(|m| solved[m] + row(m).dot(&y)));
        self.chain.clamp_to_limits(&mut self.trimmed);
        (0..solved.len()).map(|m| p[m] * (self.trimmed[m] - solved[m])).sum()
    }

    /// With `mechanics.compensate_stretch`: take the cables' predicted stretch off the
    /// displacements (a slider must take in the stretch as well, or pay out what it
    /// loses), with the desired motion's drag and `held` of the object's load; the link
    /// middles the drag was taken at, for the next tick's.
    fn compensate_stretch(
        &mut self,
        tick: u64,
        held: f64,
    ) -> Result<Option<Vec<nalgebra::Vector3<f64>>>, StaticsError> {
        let Some(model) = &mut self.stretch else { return Ok(None) };
        let middles = cdhrm_kinematics::statics::link_middles(&self.chain, &self.frames);
        let drag = self.motion_drag.drag(&self.mechanics, &self.chain, &self.frames, tick, &middles);
        if tick.is_multiple_of(pose_every_ticks(self.chain.joints())) {
            // The oldest entry's buffer is reused once all are taken.
            let mut entry = match self.loads_of_estimated_ticks.len() {
                LOADS_REMEMBERED => self.loads_of_estimated_ticks.pop_front().expect("full"),
                _ => TickLoad { tick, object_held: false, drag: Vec::with_capacity(drag.len()) },
            };
            (entry.tick, entry.object_held) = (tick, self.held.jaws_hold);
            entry.drag.clone_from(&drag);
            self.loads_of_estimated_ticks.push_back(entry);
        }
        let stretch = model.relative_in_held(&self.chain, &self.frames, held, &drag)?;
        for (d, s) in self.displacement.iter_mut().zip(stretch) {
            *d -= s;
        }
        Ok(Some(middles))
    }

    /// Rate limit against the previous setpoint: scale the whole step so that no cable
    /// moves faster than its slider can follow.
    fn rate_limit(&self, sp: &mut CableSetpoint) {
        let cables = self.chain.cable_count();
        let Some((tick, previous)) = &self.previous else { return };
        let allowed = self.max_step_m_per_tick * (sp.tick - tick) as f64;
        let largest = (0..cables).map(|r| (sp.displacement[r] - previous[r]).abs()).fold(0.0, f64::max);
        if largest > allowed {
            let scale = allowed / largest;
            for (d, p) in sp.displacement[..cables].iter_mut().zip(previous) {
                *d = p + (*d - p) * scale;
            }
            sp.rate_limited = 1;
        }
    }

    fn convert(
        &mut self,
        solver: &mut IkSolver,
        task: &TaskSetpoint,
        seed: Option<Vec<f64>>,
        trim: Vector3<f64>,
        received_ns: u64,
    ) -> Result<(CableSetpoint, Vector3<f64>), Refused> {
        if !task.is_well_formed() {
            return Err(Refused::NotFinite);
        }
        if let Some((tick, _)) = &self.previous {
            if task.tick <= *tick {
                return Err(Refused::NotAfter { tick: task.tick, previous: *tick });
            }
        }
        // The task's point in the base's frame: the stage carries the base.
        let stage_m = if self.stage { task.stage_m } else { 0.0 };
        let target = IkTarget {
            position: Vector3::from(task.position) - Vector3::new(stage_m, 0.0, 0.0),
            direction: (task.has_direction != 0).then(|| Vector3::from(task.direction)),
        };
        let seed = seed.unwrap_or_else(|| vec![0.0; self.chain.angle_count()]);
        // Follow-the-leader's posture fills the frames already; the IK's are filled below.
        let mut frames_filled = false;
        let solution = match &self.follow {
            None if task.follow != 0 => return Err(Refused::NoStage),
            Some(follow) if task.follow != 0 => {
                // The posture is exact: the tip is where the path puts it.
                follow.posture_into(stage_m, &mut self.follow_angles)?;
                self.chain.frames_into(&self.follow_angles, &mut self.frames);
                frames_filled = true;
                let position = self.frames.end().position;
                IkSolution {
                    angles: self.follow_angles.clone(),
                    position,
                    position_error_m: (position - target.position).norm(),
                    direction_error_rad: 0.0,
                    reachable: true,
                    iterations: 0,
                    restarted: false,
                }
            }
            _ => solver.solve_or_restart(&target, &seed)?,
        };
        if solution.restarted {
            let jump = solution.angles.iter().zip(&seed).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            tracing::warn!(
                tick = task.tick,
                jump_rad = jump,
                "warm IK missed a reachable target: posture restarted (rate-limited)"
            );
        }
        let cables = self.chain.cable_count();
        if !frames_filled {
            self.chain.frames_into(&solution.angles, &mut self.frames);
        }
        // The tip loop's trim moves the angles sent, not the IK's stream (its warm start
        // stays the task's own path).
        let trimmed = trim != Vector3::zeros();
        let mut achieved = Vector3::zeros();
        if trimmed {
            achieved = self.trim_angles(&solution.angles, trim, target.direction.is_some());
            self.chain.frames_into(&self.trimmed, &mut self.frames);
        }
        self.chain.cable_displacements_from(&self.frames, &mut self.displacement);
        let elapsed = self.previous.as_ref().map_or(1, |(tick, _)| task.tick.saturating_sub(*tick));
        let held = self.held.advance(task.gripper != 0, elapsed);
        let middles = self.compensate_stretch(task.tick, held)?;
        for (d, z) in self.displacement.iter_mut().zip(&self.encoder_zero_m) {
            *d -= z;
        }
        let mut sp = CableSetpoint::zeroed();
        sp.tick = task.tick;
        sp.planner_published_ns = task.planner_published_ns;
        sp.kinematics_received_ns = received_ns;
        sp.cable_count = cables as u32;
        sp.angle_count = self.chain.angle_count() as u32;
        sp.reachable = u8::from(solution.reachable);
        sp.last = task.last;
        sp.gripper = task.gripper;
        sp.position_error = solution.position_error_m;
        sp.stage = u8::from(self.stage);
        sp.stage_m = stage_m;
        let angles = if trimmed { &self.trimmed } else { &solution.angles };
        sp.angles[..angles.len()].copy_from_slice(angles);
        sp.displacement[..cables].copy_from_slice(&self.displacement);

        self.rate_limit(&mut sp);
        if sp.displacement[..cables].iter().any(|v| !v.is_finite()) {
            return Err(Refused::NotFiniteAnswer);
        }
        self.previous_angles = Some(solution.angles);
        self.previous = Some((task.tick, sp.displacement[..cables].to_vec()));
        if let Some(middles) = middles {
            self.motion_drag.remember(task.tick, middles);
        }
        sp.solve_ns = monotonic_ns().saturating_sub(received_ns);
        Ok((sp, achieved))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The jaws hold the object from the end of their closing time (the plant takes its
    /// load then) until they have had half of it to open; the compensation's share
    /// ramps in after.
    #[test]
    fn the_jaws_hold_the_object_from_their_closing_time_until_half_open() {
        let config = Config::default();
        let close_ticks = (config.gripper.close_time_s / config.clock.period_s()).round() as u64;
        let mut held = HeldLoad::new(&config);
        held.advance(true, close_ticks - 10);
        assert!(!held.jaws_hold);
        assert_eq!(held.share, 0.0);
        held.advance(true, 20);
        assert!(held.jaws_hold);
        assert!(held.share > 0.0 && held.share < 1.0, "{}", held.share);
        held.advance(true, close_ticks);
        assert_eq!(held.share, 1.0);
        held.advance(false, close_ticks / 2 - 10);
        assert!(held.jaws_hold);
        held.advance(false, 20);
        assert!(!held.jaws_hold);
    }
}
