//! `cdhrm-kinematics serve`: the IK/cable-solver process. Each TaskSetpoint becomes a
//! CableSetpoint (displacements from warm-started IK, rates from the IK path itself); each
//! SensorFeedback becomes a PoseEstimate (cables to joints).
//!
//! Safety contract: never NaN, never a joint outside its limits (the IK guarantees
//! both and refuses non-finite input); an unreachable point sends the nearest reachable
//! one flagged; no cable is asked to move faster than its slider can (rate limit).

use cdhrm_kinematics::statics::MotionDrag;
use cdhrm_kinematics::{CableEstimator, Chain, Frames, IkSolver, IkTarget, StretchModel};
use cdhrm_runtime::{HealthReporter, RunArgs};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, CallbackProgression, Error, Inbox, Outbox};
use cdhrm_shared::{
    CableSetpoint, Config, PoseEstimate, ProcessKind, ProcessState, SensorFeedback, TaskSetpoint, MAX_ANGLES,
};
use nalgebra::Vector3;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

const HEALTH_EVERY: u64 = 100;
/// A pose estimate every this many ticks (100 Hz at 1 kHz): enough to watch the arm and
/// to start the planner from, while an estimate every tick (a stretch-compensated
/// cables-to-joints fit) took a sixth of the CPU the lockstep loop shares.
const POSE_EVERY_TICKS: u64 = 10;
/// The last pose estimate is sent again after this long without a new one (a planner
/// restarted while the lockstep clock stands still starts from it).
const POSE_RESEND: Duration = Duration::from_millis(50);
/// Measured angles within this of straight (0.1°, tens of encoder counts) start the stream cold, rad: as the planner's
/// check does from the straight arm, so that both take the same joint path.
const STRAIGHT_START_RAD: f64 = 2e-3;

pub fn serve(run: &RunArgs, config: &Config, planning_load: u32) -> Result<(), Error> {
    let domain = &run.domain;
    let node = node(domain, ProcessKind::Kinematics.name())?;
    let task_in = Inbox::<TaskSetpoint>::new(&node, domain, Topic::TaskSetpoint)?;
    // The pose estimate is for monitoring and the planner's start: every few ticks will
    // do, so feedback wakes this process only every few samples (sparse).
    let feedback_in = Inbox::<SensorFeedback>::sparse(&node, domain, Topic::SensorFeedback)?;
    let cable_out = Outbox::<CableSetpoint>::new(&node, domain, Topic::CableSetpoint)?;
    let pose_out = Outbox::<PoseEstimate>::new(&node, domain, Topic::PoseEstimate)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::Kinematics)?;

    let chain = Chain::new(&config.arm);
    let mut solver = IkSolver::streaming(chain.clone(), config.clock.period_s());
    let dt = config.clock.period_s();
    let mut pending: Option<CableSetpoint> = None;
    let mut before: Option<(u64, [f64; cdhrm_shared::MAX_CABLES])> = None;
    let mut estimator = CableEstimator::new();
    let mut converter = Converter::new(&chain, config);
    let mut measured_angles: Option<Vec<f64>> = None;
    let mut load_solver = IkSolver::new(chain.clone());
    let mut pose_stretch =
        config.mechanics.compensate_stretch.then(|| StretchModel::new(&chain, config).ok()).flatten();
    let mut gripper_closed = false;
    let cold_seed = vec![0.0; chain.angle_count()];

    let waitset = cdhrm_shared::transport::waitset()?;
    let _task_guard = waitset.attach_notification(task_in.listener())?;
    let _feedback_guard = waitset.attach_notification(feedback_in.listener())?;

    let mut neighbours =
        cdhrm_shared::transport::NeighbourWatch::new(domain, &[ProcessKind::Planner.name(), ProcessKind::Servo.name()]);
    health.publish(ProcessState::Ready, 0)?;
    info!(joints = chain.joints(), "kinematics ready");
    let mut last_tick = 0;
    let mut last_pose: Option<PoseEstimate> = None;
    let mut last_pose_sent = Instant::now();
    let mut health_period = 0;
    while keep_running(&node) {
        waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::from_millis(50))?;
        task_in.clear_notifications()?;
        feedback_in.clear_notifications()?;

        // Pose estimate from the newest feedback (older ones are superseded), every
        // POSE_EVERY_TICKS. While the clock stands (lockstep, waiting for the planner)
        // the last estimate is sent again, not made again: the stretch model's warm
        // start would move a second estimate of the same sample in its last bits, and
        // the planner starts from whichever it reads.
        let mut newest: Option<SensorFeedback> = None;
        while let Some(fb) = feedback_in.try_recv()? {
            let due = last_pose.is_none_or(|p| fb.tick >= p.tick + POSE_EVERY_TICKS);
            if due && newest.is_none_or(|n| fb.tick > n.tick) {
                newest = Some(fb);
            }
        }
        if let (None, Some(pose)) = (&newest, &mut last_pose) {
            if last_pose_sent.elapsed() >= POSE_RESEND {
                pose.published_ns = monotonic_ns();
                pose_out.send(pose)?;
                last_pose_sent = Instant::now();
            }
        }
        if let Some(fb) = newest.filter(|f| f.is_well_formed(chain.cable_count())) {
            let measured = &fb.displacement[..chain.cable_count()];
            let est = match &mut pose_stretch {
                Some(model) => model.estimate(&chain, &mut estimator, measured, gripper_closed),
                None => estimator.estimate(&chain, measured),
            };
            let mut pose = PoseEstimate {
                tick: fb.tick,
                sampled_ns: fb.sampled_ns,
                published_ns: 0,
                angle_count: chain.angle_count() as u32,
                _pad: 0,
                angles: [0.0; MAX_ANGLES],
                position: est.pose.position.into(),
                rotation: std::array::from_fn(|r| std::array::from_fn(|c| est.pose.rotation[(r, c)])),
                residual: est.residual_rms,
            };
            pose.angles[..est.angles.len()].copy_from_slice(&est.angles);
            pose.published_ns = monotonic_ns();
            pose_out.send(&pose)?;
            last_pose = Some(pose);
            last_pose_sent = Instant::now();
            if measured_angles.is_none() {
                let mut seed = est.angles.clone();
                chain.clamp_to_limits(&mut seed);
                if seed.iter().all(|a| a.abs() < STRAIGHT_START_RAD) {
                    seed.fill(0.0);
                }
                info!(
                    largest_rad = seed.iter().fold(0.0_f64, |m, a| m.max(a.abs())),
                    "first seed from the measured pose"
                );
                measured_angles = Some(seed);
            }
            last_tick = fb.tick;
        }

        while let Some(task) = task_in.try_recv()? {
            let received_ns = monotonic_ns();
            gripper_closed = task.gripper != 0;
            let seed = converter.previous_angles.clone().or_else(|| measured_angles.clone());
            for _ in 0..planning_load {
                let target = IkTarget { position: Vector3::from(task.position), direction: None };
                std::hint::black_box(load_solver.solve(&target, &cold_seed).ok());
            }
            match converter.convert(&mut solver, &task, seed, received_ns) {
                Ok(sp) => {
                    if sp.reachable == 0 {
                        warn!(
                            tick = task.tick,
                            error_m = sp.position_error,
                            "unreachable task point: sending the nearest"
                        );
                    }
                    // Each setpoint leaves one task later, with its rate as the central
                    // difference of its neighbours (the IK path's own rate, posture motion
                    // included, which no Jacobian of the task velocity alone gives).
                    if let Some(mut p) = pending.take() {
                        set_rate(&mut p, before.as_ref(), Some((sp.tick, &sp.displacement)), dt);
                        p.kinematics_published_ns = monotonic_ns();
                        cable_out.send(&p)?;
                        before = Some((p.tick, p.displacement));
                    }
                    if sp.last != 0 {
                        let mut last = sp;
                        set_rate(&mut last, before.as_ref(), None, dt);
                        last.kinematics_published_ns = monotonic_ns();
                        cable_out.send(&last)?;
                        before = None;
                    } else {
                        pending = Some(sp);
                    }
                    health.sample.cycles += 1;
                }
                Err(e) => {
                    warn!(tick = task.tick, "task setpoint refused: {e}");
                    health.sample.rejected += 1;
                }
            }
        }
        for dead in neighbours.newly_dead() {
            // Nothing to stop here (the servo holds without setpoints); say it, and let
            // the launcher's restart policy act.
            error!("{dead} is dead (its node is gone)");
            health.sample.set_fault(cdhrm_shared::Fault::NeighbourDead);
            health.publish(ProcessState::Degraded, last_tick)?;
        }
        // Once per HEALTH_EVERY ticks of the clock, not on every wake-up in that tick.
        if last_tick / HEALTH_EVERY != health_period {
            health_period = last_tick / HEALTH_EVERY;
            health.publish(ProcessState::Running, last_tick)?;
        }
    }
    health.publish(ProcessState::Stopping, last_tick)?;
    info!(setpoints = health.sample.cycles, rejected = health.sample.rejected, "kinematics stopped");
    Ok(())
}

/// Rate of `sp` from its neighbours' displacements (central where both exist).
fn set_rate(
    sp: &mut CableSetpoint,
    before: Option<&(u64, [f64; cdhrm_shared::MAX_CABLES])>,
    after: Option<(u64, &[f64; cdhrm_shared::MAX_CABLES])>,
    dt: f64,
) {
    let n = sp.cable_count as usize;
    let (t0, d0) = before.map_or((sp.tick, &sp.displacement), |(t, d)| (*t, d));
    let (t1, d1) = after.unwrap_or((sp.tick, &sp.displacement));
    let span = t1.saturating_sub(t0) as f64 * dt;
    let rates: Vec<f64> = (0..n).map(|r| if span > 0.0 { (d1[r] - d0[r]) / span } else { 0.0 }).collect();
    sp.rate[..n].copy_from_slice(&rates);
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
}

/// How much of the object's load the stretch compensation counts, from the gripper
/// command alone (so that a lockstep run stays a function of its task): none until the
/// jaws have had their closing time, then ramped in over HOLD_RAMP_S; ramped out once
/// they have had half of it to open (the plant lets go at half open). Counted at once when
/// the command came on, it stepped every cable's setpoint by up to 25 µm in one tick
/// 0.3 s before the jaws took the object, and the drive's current hit its 5 A limit.
struct HeldLoad {
    share: f64,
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
                1.0
            } else if -self.ticks_in_state > self.close_ticks / 2 {
                0.0
            } else {
                self.share
            };
            self.share += (target - self.share).clamp(-self.step_per_tick, self.step_per_tick);
        }
        self.share
    }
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
        }
    }

    fn convert(
        &mut self,
        solver: &mut IkSolver,
        task: &TaskSetpoint,
        seed: Option<Vec<f64>>,
        received_ns: u64,
    ) -> Result<CableSetpoint, String> {
        if !task.is_well_formed() {
            return Err("non-finite position, velocity or direction".into());
        }
        if let Some((tick, _)) = &self.previous {
            if task.tick <= *tick {
                return Err(format!("tick {} not after {tick}", task.tick));
            }
        }
        let target = IkTarget {
            position: Vector3::from(task.position),
            direction: (task.has_direction != 0).then(|| Vector3::from(task.direction)),
        };
        let seed = seed.unwrap_or_else(|| vec![0.0; self.chain.angle_count()]);
        let solution = solver.solve_or_restart(&target, &seed).map_err(|e| e.to_string())?;
        if solution.restarted {
            let jump = solution.angles.iter().zip(&seed).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            tracing::warn!(
                tick = task.tick,
                jump_rad = jump,
                "warm IK missed a reachable target: posture restarted (rate-limited)"
            );
        }
        let cables = self.chain.cable_count();
        self.chain.frames_into(&solution.angles, &mut self.frames);
        self.chain.cable_displacements_from(&self.frames, &mut self.displacement);
        let elapsed = self.previous.as_ref().map_or(1, |(tick, _)| task.tick.saturating_sub(*tick));
        let held = self.held.advance(task.gripper != 0, elapsed);
        // Only the stretch compensation needs the desired motion's link middles.
        let middles =
            self.stretch.is_some().then(|| cdhrm_kinematics::statics::link_middles(&self.chain, &self.frames));
        let drag = middles
            .as_ref()
            .map_or_else(Vec::new, |m| self.motion_drag.drag(&self.mechanics, &self.chain, &self.frames, task.tick, m));
        if let Some(model) = &mut self.stretch {
            // The slider must take in the stretch as well (or pay out what it loses);
            // stretch is linear in the load, so a share of the object's is a blend (both
            // statics solved only during the 0.1 s ramp).
            let mut stretch =
                |holding| model.relative_in(&self.chain, &self.frames, holding, &drag).map_err(|e| e.to_string());
            let stretch = if held <= 0.0 {
                stretch(false)?
            } else if held >= 1.0 {
                stretch(true)?
            } else {
                let (free, holding) = (stretch(false)?, stretch(true)?);
                free.iter().zip(&holding).map(|(f, h)| f + held * (h - f)).collect()
            };
            for (d, s) in self.displacement.iter_mut().zip(stretch) {
                *d -= s;
            }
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
        sp.angles[..solution.angles.len()].copy_from_slice(&solution.angles);
        sp.displacement[..cables].copy_from_slice(&self.displacement);

        // Rate limit against the previous setpoint: scale the whole step so that no cable
        // moves faster than its slider can follow.
        if let Some((tick, previous)) = &self.previous {
            let allowed = self.max_step_m_per_tick * (task.tick - tick) as f64;
            let largest = (0..cables).map(|r| (sp.displacement[r] - previous[r]).abs()).fold(0.0, f64::max);
            if largest > allowed {
                let scale = allowed / largest;
                for (d, p) in sp.displacement[..cables].iter_mut().zip(previous) {
                    *d = p + (*d - p) * scale;
                }
                sp.rate_limited = 1;
            }
        }
        if sp.displacement[..cables].iter().any(|v| !v.is_finite()) {
            return Err("solver produced a non-finite cable value".into());
        }
        self.previous_angles = Some(solution.angles);
        self.previous = Some((task.tick, sp.displacement[..cables].to_vec()));
        if let Some(middles) = middles {
            self.motion_drag.remember(task.tick, middles);
        }
        sp.solve_ns = monotonic_ns().saturating_sub(received_ns);
        Ok(sp)
    }
}
