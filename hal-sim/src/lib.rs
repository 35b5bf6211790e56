//! Simulated hardware of the prototype (the paper's Table 2), channel for channel:
//!
//! * DAQ (Quanser QPID): analog outputs ±10 V quantised to 16 bits, encoder counters,
//!   a hardware sample clock, and a watchdog that sends every output to its expiration
//!   state (drive disabled, 0 V) when commands stop, latched until re-armed.
//! * Drive (ESCON 50/5, speed mode): set value ±10 V -> ±max motor speed, a PI speed
//!   controller with the configured closed-loop bandwidth, current limit.
//! * Motor (EC-max 30) + gearhead (GP 32 C) + lead screw: J·dω/dt = k_t·i − b·ω + τ_T −
//!   friction, with τ_T = T·lead/(2π·ratio) the cable tension's torque (a tension pays
//!   cable out, towards positive displacement) and friction = Coulomb + a load-dependent
//!   share of τ_T (the screw's thread friction; self-locking by default, so tension
//!   alone never turns a motor); slider speed = ω / (2π·ratio) · lead.
//! * Encoder (LM10): counts = floor(x / resolution) after 4X decoding.
//!
//! The arm's links are rigid; its cables stretch under tension (EA per cable), so a
//! slider's position is its cable's arm-side displacement less the stretch: the true
//! pose, the tensions (statics of `cdhrm_kinematics::statics`: weight, buoyancy,
//! payload, water drag) and each joint's pretension are solved together from the
//! sliders every tick (see [`Arm`]).

pub mod daq;
pub mod ethercat;
pub mod process;
pub mod tracker;
pub use daq::Daq;

use cdhrm_kinematics::as_built;
use cdhrm_kinematics::{Chain, StaticsError, TensionModel};
use cdhrm_shared::config::HardwareConfig;
use cdhrm_shared::Config;
use std::f64::consts::TAU;

pub use cdhrm_shared::faults::HardwareFault;

/// Size of an injected encoder jump, counts.
pub const ENCODER_JUMP_COUNTS: i64 = 2000;

/// One cable's drive train: ESCON speed loop, motor, gearhead, lead screw, slider.
#[derive(Debug, Clone, Default)]
pub struct Channel {
    /// Motor speed, rad/s.
    pub speed: f64,
    /// Slider position = cable displacement, m.
    pub position: f64,
    /// Motor current at the end of the last step, A.
    pub current: f64,
    /// What the ESCON's analog current monitor (set to the averaged actual current) puts
    /// on the DAQ's input: the current's mean over the last step, A. The instantaneous
    /// current swings by ±0.3 A within a tick as the speed loop answers each new set
    /// value, so its value at the tick's end is not the current that moved the slider.
    pub monitored_current: f64,
    /// Cable tension at the slider, N.
    pub tension: f64,
    integral: f64,
    /// Injected faults in force on this channel.
    pub stuck_count: Option<i64>,
    pub count_offset: i64,
    pub stalled: bool,
    pub drive_faulted: bool,
    pub cable_broken: bool,
}

/// Gains of the drive's PI speed loop, from the wanted bandwidth on the pure inertia.
#[derive(Debug, Clone, Copy)]
pub struct SpeedLoop {
    kp: f64,
    ki: f64,
}

impl SpeedLoop {
    pub fn new(hw: &HardwareConfig) -> Self {
        let wb = TAU * hw.speed_loop_bandwidth_hz;
        // Open loop kp·k_t/(J·s) crosses over at wb; the integral zero a quarter below.
        let kp = hw.motor_inertia_kgm2 * wb / hw.motor_torque_constant_nm_a;
        Self { kp, ki: kp * wb / 4.0 }
    }
}

/// The hardware of all channels.
#[derive(Debug, Clone)]
pub struct Plant {
    pub hw: HardwareConfig,
    pub channels: Vec<Channel>,
    /// Per cable: the slider position its encoder reads zero at, m (0: homed exactly
    /// on the straight arm; as built, off by the homing's tolerance).
    encoder_zero_m: Vec<f64>,
    speed_loop: SpeedLoop,
    /// A channel whose slider meets hard stops (the insertion stage's): its index and
    /// the positions of its stops, m.
    end_stops: Option<(usize, f64, f64)>,
    max_speed_rad_s: f64,
    /// Slider metres per motor radian (also N·m of motor load per N of tension).
    m_per_rad: f64,
    dac_step_v: f64,
}

impl Plant {
    pub fn new(hw: &HardwareConfig, cables: usize) -> Self {
        Self {
            speed_loop: SpeedLoop::new(hw),
            end_stops: None,
            max_speed_rad_s: hw.drive_max_speed_rpm * TAU / 60.0,
            m_per_rad: hw.m_per_motor_rad(),
            dac_step_v: 2.0 * hw.analog_out_range_v / f64::from(1u32 << hw.analog_out_bits),
            channels: vec![Channel::default(); cables],
            encoder_zero_m: vec![0.0; cables],
            hw: hw.clone(),
        }
    }

    /// The same drive trains with their encoders zeroed at `zeros` (per cable, m; a
    /// channel beyond them keeps its zero).
    pub fn with_encoder_zeros(mut self, zeros: &[f64]) -> Self {
        self.encoder_zero_m[..zeros.len()].copy_from_slice(zeros);
        self
    }

    /// Channel `channel`'s slider starts at `position`, m, where its incremental encoder,
    /// powered up there, reads 0 (a stage that has not been homed).
    pub fn with_start(mut self, channel: usize, position: f64) -> Self {
        self.channels[channel].position = position;
        self.encoder_zero_m[channel] = position;
        self
    }

    /// Channel `channel`'s slider stops dead at `lo` and `hi`, m (a stage's end stops).
    pub fn with_end_stops(mut self, channel: usize, lo: f64, hi: f64) -> Self {
        self.end_stops = Some((channel, lo, hi));
        self
    }

    /// What the DAQ's 16-bit DAC actually puts out for a requested voltage.
    pub fn dac(&self, volts: f64) -> f64 {
        let range = self.hw.analog_out_range_v;
        if !volts.is_finite() {
            return 0.0;
        }
        let code = (volts.clamp(-range, range - self.dac_step_v) / self.dac_step_v).round();
        code * self.dac_step_v
    }

    /// Encoder count of channel `r`, as its (possibly faulty) encoder reports it.
    pub fn encoder_count(&self, r: usize) -> i64 {
        let ch = &self.channels[r];
        let read = ch.position - self.encoder_zero_m[r];
        ch.stuck_count.unwrap_or_else(|| (read / self.hw.encoder_resolution_m).floor() as i64 + ch.count_offset)
    }

    /// Put `fault` in force on channel `r`.
    pub fn inject(&mut self, r: usize, fault: HardwareFault) {
        let count = self.encoder_count(r);
        let ch = &mut self.channels[r];
        match fault {
            HardwareFault::EncoderStuck => ch.stuck_count = Some(count),
            HardwareFault::EncoderJump => ch.count_offset += ENCODER_JUMP_COUNTS,
            HardwareFault::MotorStall => ch.stalled = true,
            HardwareFault::DriveFault => ch.drive_faulted = true,
            HardwareFault::CableBreak => {
                ch.cable_broken = true;
                ch.tension = 0.0;
            }
            // The drive's bus, not the channel: the emulated ESC takes it (ethercat::Bus).
            HardwareFault::BusError | HardwareFault::WrongDrive => {}
        }
    }

    /// Set the cable tensions the sliders hold, N (a broken cable stays at zero).
    pub fn set_tensions(&mut self, tensions: &[f64]) {
        for (ch, &t) in self.channels.iter_mut().zip(tensions) {
            ch.tension = if ch.cable_broken || !t.is_finite() { 0.0 } else { t.max(0.0) };
        }
    }

    /// Advance every channel by `dt` with DAC outputs `volts` and enable lines `enabled`.
    pub fn step(&mut self, volts: &[f64], enabled: &[bool], dt: f64) {
        let h = dt / f64::from(self.hw.substeps);
        let SpeedLoop { kp, ki } = self.speed_loop;
        let (kt, j, b, imax) = (
            self.hw.motor_torque_constant_nm_a,
            self.hw.motor_inertia_kgm2,
            self.hw.motor_viscous_nms,
            self.hw.drive_current_limit_a,
        );
        // Divisions hoisted out of the substep loop: each substep depends on the last,
        // and two divisions per substep were most of the plant's time. The channels are
        // independent: stepping all of them one substep at a time (rather than one
        // channel through all its substeps) lets the CPU overlap their dependency
        // chains. Each channel's arithmetic, and so its result, is the same either way.
        let (j_over_h, h_over_j, slider_h) = (j / h, h / j, self.m_per_rad * h);
        let (range, max_speed, m_per_rad) = (self.hw.analog_out_range_v, self.max_speed_rad_s, self.m_per_rad);
        let (coulomb_nm, screw_friction) = (self.hw.motor_coulomb_nm, self.hw.screw_friction_ratio);
        for ch in &mut self.channels {
            ch.monitored_current = 0.0;
        }
        let share = 1.0 / f64::from(self.hw.substeps);
        for _ in 0..self.hw.substeps {
            for (r, ch) in self.channels.iter_mut().enumerate() {
                let set_speed = volts[r] / range * max_speed;
                let load = ch.tension * m_per_rad;
                let coulomb = coulomb_nm + screw_friction * load;
                let current = if enabled[r] && !ch.drive_faulted {
                    let err = set_speed - ch.speed;
                    let unclamped = kp * err + ki * ch.integral;
                    let current = unclamped.clamp(-imax, imax);
                    // Anti-windup: integrate only while the current is not limited.
                    if current == unclamped {
                        ch.integral += err * h;
                    }
                    current
                } else {
                    // A disabled ESCON lets the motor coast: no current, no integral.
                    ch.integral = 0.0;
                    0.0
                };
                // Semi-implicit Euler: speed first, then position with the new speed.
                // Friction opposes motion, and holds the motor still (stiction) while
                // the drive's and the cable's torque together are below it.
                let drive = kt * current - b * ch.speed + load;
                let friction = coulomb.min((drive + ch.speed * j_over_h).abs());
                let opposing = if ch.speed != 0.0 { ch.speed.signum() } else { drive.signum() };
                ch.speed += (drive - friction * opposing) * h_over_j;
                if ch.stalled {
                    ch.speed = 0.0;
                }
                ch.position += ch.speed * slider_h;
                if let Some((_, lo, hi)) = self.end_stops.filter(|(c, ..)| *c == r) {
                    if !(lo..=hi).contains(&ch.position) {
                        // A hard stop: the slider stops dead against it.
                        ch.position = ch.position.clamp(lo, hi);
                        ch.speed = 0.0;
                    }
                }
                ch.current = current;
                ch.monitored_current += current * share;
            }
        }
    }

    /// Slider speed of channel `r`, m/s.
    pub fn slider_speed(&self, r: usize) -> f64 {
        self.channels[r].speed * self.m_per_rad
    }
}

/// The arm the cables hold, from the sliders' true positions.
///
/// Links are rigid and cables elastic: cable r, of arm-side length L_r and tension T_r,
/// runs L_r + run from its slider and is T_r·(L_r + run)/EA longer than unloaded, so a
/// slider at x_r holds its arm-side displacement at d_r(q) = x_r + s_r, s_r the stretch
/// beyond the one at the encoders' zero (a slider must take in the stretch as well).
/// The tensions are the statics' least-tension distribution for the pose plus, per
/// joint, an extra pretension e_i along its unit null vector (pulling a joint's three
/// cables alike bends nothing): three cables, two angles and one pretension per joint,
/// three unknowns for three equations. Pulling all three sliders of a joint in raises
/// its pretension (EA/(L + run) ≈ 80 N per mm), paying them out lowers it, down to a
/// slack cable. Each update solves the 3N equations x_r − d_r(q) + s_r(q, e) = 0 by a
/// Newton iteration warm-started from the last tick (see `solve_compatibility`), with
/// the water drag taken at the pose solved for, so the pose, tensions and stretch are mutually consistent
/// every tick: FK of the true angles reproduces every taut cable's arm-side
/// displacement to `TRUTH_TOLERANCE_M`, with no relaxation lag.
#[derive(Debug, Clone)]
pub struct Arm {
    chain: Chain,
    mechanics: cdhrm_shared::config::MechanicsConfig,
    tensions: TensionModel,
    pub frames: cdhrm_kinematics::Frames,
    lengths: Vec<f64>,
    displacement: Vec<f64>,
    /// The inverse of the compatibility solve's Jacobian, kept across ticks while it
    /// works and improved by Broyden's update after every step.
    inverse: Option<nalgebra::DMatrix<f64>>,
    /// True joint angles of the last update.
    pub angles: Vec<f64>,
    /// True end-effector position of the last update, m.
    pub position: [f64; 3],
    /// Cable tensions of the last update, N.
    pub tension: Vec<f64>,
    /// Each cable's stretch beyond the one the encoders were zeroed at, m.
    pub stretch: Vec<f64>,
    /// Each cable's arm-side displacement, slider plus stretch, m (a broken cable's:
    /// what the pose gives).
    pub arm_side: Vec<f64>,
    /// Per joint, the pretension beyond the least-tension distribution, N.
    pub extra_pretension: Vec<f64>,
    /// Largest |x − d(q) + s| over the taut, intact cables after the update's solve, m.
    pub compatibility_residual_m: f64,
    /// Residual evaluations so far (each an FK and a statics solve): the truth model's cost.
    pub residual_evaluations: u64,
    /// Jacobian refreshes so far (each 3N evaluations).
    pub jacobian_refreshes: u64,
    /// Cables that went slack (their slider paid out more than the pose takes).
    pub slack_cables: usize,
    /// Joints whose intact cables can no longer hold them.
    pub unheld_joints: Vec<usize>,
    pub gripper: Option<Gripper>,
    stretch_at_zero: Vec<f64>,
    /// Each cable's axial stiffness EA, N (the drawing's, or as built).
    stiffness_n: Vec<f64>,
    /// Each cable's slider position its encoder reads zero at, m (as built).
    pub encoder_zero_m: Vec<f64>,
    drag: Vec<nalgebra::Vector3<f64>>,
    /// Time since the last update, s (the drag's velocity is taken over it).
    dt: f64,
    /// How the solved state [angles, pretensions] changed over the last update.
    last_change: Vec<f64>,
    previous_middles: Option<Vec<nalgebra::Vector3<f64>>>,
    /// Each link middle's speed across its axis over the last update, m/s: the drag's
    /// magnitude factor for the next one (see `update_drag`).
    previous_speeds: Vec<f64>,
}

/// The compatibility solve stops when every taut cable agrees to this, m.
pub const TRUTH_TOLERANCE_M: f64 = 1e-9;
/// Newton iterations per update at most (warm-started it takes a few).
const TRUTH_MAX_ITERATIONS: usize = 40;

/// The gripper at the end-effector and the object of the scene (SET3).
#[derive(Debug, Clone)]
pub struct Gripper {
    config: cdhrm_shared::config::GripperConfig,
    /// 0 open ..= 1 closed.
    pub closure: f64,
    pub object_position: nalgebra::Vector3<f64>,
    pub grasped: bool,
    offset: nalgebra::Vector3<f64>,
}

impl Gripper {
    /// Move the jaws toward `close` over `dt`; a grasp happens when they shut with the
    /// object's centre within the tolerance of the end-effector, a release when they open.
    fn step(&mut self, close: bool, end: nalgebra::Vector3<f64>, dt: f64) {
        let rate = dt / self.config.close_time_s;
        let was_closed = self.closure >= 1.0;
        self.closure = if close { (self.closure + rate).min(1.0) } else { (self.closure - rate).max(0.0) };
        if self.closure >= 1.0 && !was_closed && !self.grasped {
            let offset = self.object_position - end;
            if offset.norm() <= self.config.grasp_tolerance_m {
                self.grasped = true;
                self.offset = offset;
            }
        }
        if self.grasped && self.closure < 0.5 {
            self.grasped = false;
        }
        if self.grasped {
            self.object_position = end + self.offset;
        }
    }
}

impl Arm {
    pub fn new(config: &Config) -> Self {
        // As built, from `[plant.as_built]`: the controller is never told these.
        let built = as_built::plant_deviations(config);
        let chain = as_built::chain_of(&config.arm, built.as_ref());
        let (angles, cables) = (chain.angle_count(), chain.cable_count());
        let ea = config.mechanics.cable_axial_stiffness_n;
        let gripper = config.gripper.present.then(|| Gripper {
            object_position: config.gripper.object_position_m.into(),
            config: config.gripper.clone(),
            closure: 0.0,
            grasped: false,
            offset: nalgebra::Vector3::zeros(),
        });
        let mut arm = Self {
            mechanics: config.mechanics.clone(),
            tensions: TensionModel::new(&config.mechanics),
            frames: cdhrm_kinematics::Frames::default(),
            lengths: vec![0.0; cables],
            displacement: vec![0.0; cables],
            inverse: None,
            angles: vec![0.0; angles],
            position: [0.0; 3],
            tension: vec![0.0; cables],
            stretch: vec![0.0; cables],
            arm_side: vec![0.0; cables],
            extra_pretension: vec![0.0; chain.joints()],
            compatibility_residual_m: 0.0,
            residual_evaluations: 0,
            jacobian_refreshes: 0,
            slack_cables: 0,
            unheld_joints: Vec::new(),
            gripper,
            stretch_at_zero: vec![0.0; cables],
            stiffness_n: built
                .as_ref()
                .map_or(vec![ea; cables], |d| d.stiffness_factor.iter().map(|f| f * ea).collect()),
            encoder_zero_m: built.map_or(vec![0.0; cables], |d| d.encoder_zero_m),
            drag: Vec::new(),
            dt: 0.0,
            last_change: Vec::new(),
            previous_middles: None,
            previous_speeds: Vec::new(),
            chain,
        };
        // The encoders were zeroed on the arm at rest, straight and pretensioned (with
        // its payload): that stretch is every cable's zero.
        arm.chain.frames_into(&arm.angles, &mut arm.frames);
        if let Ok(t) = arm.tensions.solve_in(&arm.chain, &arm.frames, &vec![false; cables], &[]) {
            arm.chain.cable_lengths_from(&arm.frames, &mut arm.lengths);
            let run = arm.mechanics.cable_run_m;
            arm.stretch_at_zero =
                (0..cables).map(|r| t.tension[r] * (run + arm.lengths[r]) / arm.stiffness_n[r]).collect();
            arm.tension = t.tension;
        }
        arm.position = arm.frames.end().position.into();
        arm
    }

    /// Update pose, tensions and gripper from the sliders' true positions, `dt` after
    /// the last update (the water drag of the last tick's link motion loads this one).
    /// A broken cable no longer ties its slider to the arm: its joint is held by its two
    /// other cables, its equation drops out.
    pub fn update(
        &mut self,
        slider_positions: &[f64],
        broken: &[bool],
        gripper_close: bool,
        dt: f64,
    ) -> Result<(), StaticsError> {
        if slider_positions.iter().any(|x| !x.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        let mut payload = nalgebra::Vector3::from(self.mechanics.payload_wet_weight());
        if let Some(g) = self.gripper.as_ref().filter(|g| g.grasped) {
            payload += nalgebra::Vector3::from(g.config.object_wet_weight(&self.mechanics));
        }
        self.tensions.set_payload_load(payload);
        self.dt = dt;
        let unheld = self.solve_compatibility(slider_positions, broken)?;
        self.unheld_joints = unheld;
        self.position = self.frames.end().position.into();
        if let Some(g) = &mut self.gripper {
            g.step(gripper_close, self.frames.end().position, dt);
        }

        let middles = cdhrm_kinematics::statics::link_middles(&self.chain, &self.frames);
        self.previous_speeds = match self.previous_middles.as_ref().filter(|_| dt > 0.0) {
            Some(before) => middles
                .iter()
                .zip(before)
                .enumerate()
                .map(|(j, (now, was))| {
                    cdhrm_kinematics::statics::across_link(&self.frames, j, &((now - was) / dt)).norm()
                })
                .collect(),
            None => Vec::new(),
        };
        self.previous_middles = Some(middles);
        Ok(())
    }

    /// Newton on the 3N equations from the last pose and pretensions: for a taut cable
    /// x − d(q) + s(q, e) = 0; for a slack one (its tension would be negative) its
    /// tension is zero instead; for a broken one its joint's pretension stays 0 (its
    /// joint is held by the two others, with no pretension left to choose). The
    /// Jacobian is taken by finite differences, inverted, and kept while it works,
    /// improved by Broyden's update after each step: warm-started from the last tick,
    /// two or three steps converge (about four evaluations a tick), and it is taken
    /// afresh only when a step shrinks the residual by less than half (the pose moved
    /// on, or a cable went slack). A solve that fails leaves the last tick's pose and
    /// tensions in place.
    fn solve_compatibility(&mut self, x: &[f64], broken: &[bool]) -> Result<Vec<usize>, StaticsError> {
        let unknowns = self.chain.angle_count() + self.chain.joints();
        // Start from the last state moved on by its last change (the arm keeps its
        // speed over a tick): the drag, taken at the pose solved for, then starts near
        // its value instead of at zero.
        let mut state: Vec<f64> = self.angles.iter().chain(&self.extra_pretension).copied().collect();
        for (s, d) in state.iter_mut().zip(&self.last_change) {
            *s += d;
        }
        let before = state.clone();
        let mut residual = vec![0.0; unknowns];
        let mut t = self.residual_at(x, broken, &state, &mut residual)?;
        let mut norm = max_abs(&residual);
        let mut fresh_jacobian = false;
        // Whether frames, lengths and displacement are still those of `state` (the last
        // evaluation was of it, not of a refused trial).
        let mut evaluated_at_state = true;
        let mut trial = state.clone();
        let mut trial_residual = vec![0.0; unknowns];
        for _ in 0..TRUTH_MAX_ITERATIONS {
            if norm <= TRUTH_TOLERANCE_M {
                break;
            }
            if self.inverse.is_none() {
                self.refresh_jacobian(x, broken, &state, &residual)?;
                fresh_jacobian = true;
            }
            let Some(inverse) = self.inverse.as_mut() else { break };
            let f = nalgebra::DVector::from_column_slice(&residual);
            let mut step = &*inverse * &f;
            // A fresh Jacobian's step that overshoots (a load that changed at once, as
            // when the gripper takes its object) is halved until it helps.
            let (solved, trial_norm) = loop {
                for ((n, s), d) in trial.iter_mut().zip(&state).zip(step.iter()) {
                    *n = s - d;
                }
                let solved = self.residual_at(x, broken, &trial, &mut trial_residual);
                evaluated_at_state = false;
                let trial_norm = solved.as_ref().map_or(f64::INFINITY, |_| max_abs(&trial_residual));
                if trial_norm < norm || !fresh_jacobian || max_abs(step.as_slice()) < TRUTH_TOLERANCE_M {
                    break (solved, trial_norm);
                }
                step *= 0.5;
            };
            if trial_norm.is_finite() {
                let inverse = self.inverse.as_mut().expect("inverse in use");
                broyden_update(inverse, &step, &f, &trial_residual);
            }
            if trial_norm.is_finite() && trial_norm < norm {
                let progress = trial_norm / norm;
                state.copy_from_slice(&trial);
                residual.copy_from_slice(&trial_residual);
                norm = trial_norm;
                t = solved?;
                evaluated_at_state = true;
                if progress > 0.5 && norm > TRUTH_TOLERANCE_M {
                    self.inverse = None;
                }
            } else if fresh_jacobian {
                // Even a fresh Jacobian cannot improve: keep the best found.
                break;
            } else {
                self.inverse = None;
            }
            fresh_jacobian = false;
        }
        if !evaluated_at_state && state.iter().all(|v| v.is_finite()) {
            t = self.residual_at(x, broken, &state, &mut residual)?;
        }
        self.commit(x, broken, &state, &before, &residual, t)
    }

    /// Commit the best state found, with the frames, tensions and stretch of it (`t`,
    /// `residual`: of `state`; `before`: the state the tick started from).
    fn commit(
        &mut self,
        x: &[f64],
        broken: &[bool],
        state: &[f64],
        before: &[f64],
        residual: &[f64],
        t: cdhrm_kinematics::Tensions,
    ) -> Result<Vec<usize>, StaticsError> {
        if !state.iter().all(|v| v.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        let unknowns = state.len();
        let angles = self.chain.angle_count();
        self.last_change.resize(unknowns, 0.0);
        for ((c, now), start) in self.last_change.iter_mut().zip(state).zip(before) {
            // The change over this tick: the prediction's plus the correction's.
            *c += now - start;
        }
        self.angles.copy_from_slice(&state[..angles]);
        self.extra_pretension.copy_from_slice(&state[angles..]);
        self.compatibility_residual_m = max_abs(residual);
        self.slack_cables = 0;
        for r in 0..self.tension.len() {
            let slack = !broken[r] && t.tension[r] < 0.0;
            self.slack_cables += usize::from(slack);
            self.tension[r] = if broken[r] { 0.0 } else { t.tension[r].max(0.0) };
            self.stretch[r] = self.tension[r] * self.compliance(r) - self.stretch_at_zero[r];
            self.arm_side[r] = if broken[r] || slack { self.displacement[r] } else { x[r] + self.stretch[r] };
        }
        Ok(t.unheld_joints)
    }

    /// Water drag on each link's middle at the pose in `frames`, against the middle's
    /// velocity since the last update across the link's axis: ½ρC_dA·|v₀|·v, with v
    /// taken at the pose being solved for (implicitly) and |v₀| the speed of the last
    /// update (semi-implicit, the drag linear in v).
    /// - Implicit in v: a drag from the last tick's motion fed back through the cables'
    ///   compliance (a newton on a link moves a long arm's tip by millimetres) and
    ///   oscillated from tick to tick, growing, on long arms.
    /// - Linear in v: the fully implicit |v|·v is not smooth where a link starts to move,
    ///   and the compatibility solve's finite-difference Jacobian (1e-7 rad moves a
    ///   4 m arm's far middles by 0.4 mm/s over a tick, as much as their speed) was
    ///   wrong there: at N = 32 the solve needed hundreds of residual evaluations a
    ///   tick and then failed. |v| changes little from one tick to the next.
    fn update_drag(&mut self) {
        let Some(before) = self.previous_middles.as_ref().filter(|_| self.dt > 0.0) else {
            self.drag.clear();
            return;
        };
        let middles = cdhrm_kinematics::statics::link_middles(&self.chain, &self.frames);
        let drag: Vec<_> = middles
            .iter()
            .zip(before)
            .enumerate()
            .map(|(j, (now, was))| {
                let speed = self.previous_speeds.get(j).copied().unwrap_or(0.0);
                let v = (now - was) / self.dt;
                cdhrm_kinematics::statics::link_drag(&self.mechanics, &self.chain, &self.frames, j, &v, Some(speed))
            })
            .collect();
        self.drag = drag;
    }

    /// Metres of stretch per newton of cable r at the current lengths.
    fn compliance(&self, r: usize) -> f64 {
        (self.lengths[r] + self.mechanics.cable_run_m) / self.stiffness_n[r]
    }

    /// The equations' residuals (m) at `state` = [angles, extra pretensions], leaving
    /// `frames`, `lengths` and `displacement` at that pose.
    fn residual_at(
        &mut self,
        x: &[f64],
        broken: &[bool],
        state: &[f64],
        out: &mut [f64],
    ) -> Result<cdhrm_kinematics::Tensions, StaticsError> {
        let angles = self.chain.angle_count();
        let (q, extra) = state.split_at(angles);
        self.residual_evaluations += 1;
        self.chain.frames_into(q, &mut self.frames);
        self.update_drag();
        let cables = Some((&mut self.lengths[..], &mut self.displacement[..]));
        let t =
            self.tensions.solve_pretensioned_measuring(&self.chain, &self.frames, broken, &self.drag, extra, cables)?;
        for r in 0..x.len() {
            let c = self.compliance(r);
            out[r] = if broken[r] {
                // Its joint has no pretension to choose: keep the unknown at 0 (scaled
                // like a stretch).
                extra[r / 3] * c
            } else if t.tension[r] < 0.0 {
                t.tension[r] * c
            } else {
                x[r] - self.displacement[r] + t.tension[r] * c - self.stretch_at_zero[r]
            };
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(StaticsError::NotFinite);
        }
        Ok(t)
    }

    /// Finite-difference Jacobian of the residuals at `state`, factorised.
    fn refresh_jacobian(
        &mut self,
        x: &[f64],
        broken: &[bool],
        state: &[f64],
        residual: &[f64],
    ) -> Result<(), StaticsError> {
        let unknowns = state.len();
        let angles = self.chain.angle_count();
        let mut jacobian = nalgebra::DMatrix::zeros(unknowns, unknowns);
        let mut probe = state.to_vec();
        let mut out = vec![0.0; unknowns];
        for m in 0..unknowns {
            let h = if m < angles { 1e-7 } else { 1e-4 };
            probe[m] = state[m] + h;
            self.residual_at(x, broken, &probe, &mut out)?;
            probe[m] = state[m];
            for r in 0..unknowns {
                jacobian[(r, m)] = (out[r] - residual[r]) / h;
            }
        }
        self.inverse = jacobian.try_inverse();
        self.jacobian_refreshes += 1;
        Ok(())
    }
}

/// Broyden's ("good") update of the `inverse` Jacobian from the step just taken (the
/// residual went from `f` to `f_new`): H += (dx − H·df)·dxᵀH / (dxᵀH·df), with dx =
/// −step. A kept Jacobian alone converged linearly (six evaluations a tick); with the
/// update, superlinearly.
fn broyden_update(
    inverse: &mut nalgebra::DMatrix<f64>,
    step: &nalgebra::DVector<f64>,
    f: &nalgebra::DVector<f64>,
    f_new: &[f64],
) {
    let df = nalgebra::DVector::from_column_slice(f_new) - f;
    let h_df = &*inverse * &df;
    let dx_h = (-step).transpose() * &*inverse;
    let denominator = (dx_h.clone() * &df)[0];
    if denominator.abs() > 1e-300 && denominator.is_finite() {
        inverse.ger(1.0 / denominator, &(-step - h_df), &dx_h.transpose(), 1.0);
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// The DAQ watchdog is the hardware boundary's command watchdog.
pub use cdhrm_hal::Watchdog;

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> Plant {
        Plant::new(&HardwareConfig::default(), 1)
    }

    #[test]
    fn full_set_value_reaches_full_slider_speed() {
        let mut p = plant();
        for _ in 0..200 {
            p.step(&[10.0 - 1e-3], &[true], 1e-3);
        }
        let expected = HardwareConfig::default().max_slider_speed_m_s();
        assert!((p.slider_speed(0) - expected).abs() < 1e-3 * expected, "{} vs {expected}", p.slider_speed(0));
    }

    #[test]
    fn speed_loop_settles_in_a_few_milliseconds() {
        let mut p = plant();
        let target = 0.01 / HardwareConfig::default().max_slider_speed_m_s() * 10.0;
        let mut t63 = None;
        for k in 0..300 {
            p.step(&[target], &[true], 1e-4);
            if t63.is_none() && p.slider_speed(0) >= 0.632 * 0.01 {
                t63 = Some(k);
            }
        }
        // 100 Hz bandwidth: a time constant near 1.6 ms.
        let t63 = t63.expect("reaches 63%") as f64 * 1e-4;
        assert!((0.8e-3..3e-3).contains(&t63), "time constant {t63}");
        assert!((p.slider_speed(0) - 0.01).abs() < 1e-4, "{}", p.slider_speed(0));
    }

    #[test]
    fn disabled_drive_stops_within_tens_of_milliseconds() {
        let mut p = plant();
        for _ in 0..100 {
            p.step(&[5.0], &[true], 1e-3);
        }
        assert!(p.slider_speed(0) > 0.04);
        let mut stopped_after = None;
        for k in 0..200 {
            p.step(&[5.0], &[false], 1e-3);
            if stopped_after.is_none() && p.slider_speed(0) == 0.0 {
                stopped_after = Some(k + 1);
            }
        }
        let ms = stopped_after.expect("friction stops the disabled motor");
        assert!(ms <= 80, "stopped after {ms} ms");
        assert_eq!(p.slider_speed(0), 0.0, "and it stays stopped");
    }

    /// Self-locking screw: a disabled drive holds a tensioned cable where it is.
    #[test]
    fn tension_alone_does_not_turn_a_disabled_motor() {
        let mut p = plant();
        p.set_tensions(&[300.0]);
        for _ in 0..100 {
            p.step(&[0.0], &[false], 1e-3);
        }
        assert_eq!(p.channels[0].position, 0.0);
    }

    /// Pulling a tensioned cable in costs current; with the cable broken, only friction is left.
    #[test]
    fn pulling_against_tension_draws_current_and_a_broken_cable_does_not() {
        let hw = HardwareConfig::default();
        let pull = -0.005 / hw.max_slider_speed_m_s() * 10.0;
        let steady_current = |broken: bool| {
            let mut p = Plant::new(&hw, 1);
            p.set_tensions(&[100.0]);
            if broken {
                p.inject(0, HardwareFault::CableBreak);
                p.set_tensions(&[100.0]);
            }
            for _ in 0..200 {
                p.step(&[pull], &[true], 1e-3);
            }
            assert!(p.slider_speed(0) < -0.004, "pulling in");
            p.channels[0].current
        };
        // The plant draws what the planner's check and the servo's monitor predict
        // (`HardwareConfig::pull_current_a`; pulling in is negative current), to 1 mN·m.
        let (loaded, broken) = (steady_current(false), steady_current(true));
        let within = |current: f64, tension: f64| {
            (current + hw.pull_current_a(tension)).abs() * hw.motor_torque_constant_nm_a < 1e-3
        };
        assert!(within(loaded, 100.0), "{loaded} A against 100 N, predicted {}", -hw.pull_current_a(100.0));
        assert!(within(broken, 0.0), "{broken} A with the cable broken, predicted {}", -hw.pull_current_a(0.0));
    }

    #[test]
    fn dac_is_16_bit_and_clamped() {
        let p = plant();
        let step: f64 = 20.0 / 65536.0;
        assert_eq!(p.dac(0.0), 0.0);
        assert!((p.dac(1.0) - (1.0 / step).round() * step).abs() < 1e-12);
        assert!(p.dac(50.0) < 10.0 && p.dac(-50.0) == -10.0);
        assert_eq!(p.dac(f64::NAN), 0.0);
    }

    #[test]
    fn disabled_drive_produces_no_torque() {
        let mut p = plant();
        p.step(&[5.0], &[false], 1e-3);
        assert_eq!(p.channels[0].position, 0.0);
        assert_eq!(p.channels[0].current, 0.0);
    }

    #[test]
    fn injected_faults_behave_as_named() {
        let mut p = Plant::new(&HardwareConfig::default(), 4);
        p.inject(0, HardwareFault::EncoderStuck);
        p.inject(1, HardwareFault::EncoderJump);
        p.inject(2, HardwareFault::MotorStall);
        p.inject(3, HardwareFault::DriveFault);
        for _ in 0..50 {
            p.step(&[2.0; 4], &[true; 4], 1e-3);
        }
        assert_eq!(p.encoder_count(0), 0, "stuck");
        assert!(p.channels[0].position > 5e-4, "but the slider moves");
        assert!(p.encoder_count(1) > ENCODER_JUMP_COUNTS, "jumped");
        assert_eq!(p.channels[2].position, 0.0, "stalled");
        assert_eq!(
            p.channels[2].current.abs(),
            HardwareConfig::default().drive_current_limit_a,
            "at the current limit"
        );
        assert_eq!(p.channels[3].current, 0.0, "faulted drive gives no torque");
        assert_eq!("motor-stall".parse::<HardwareFault>(), Ok(HardwareFault::MotorStall));
        let refused = "melt".parse::<HardwareFault>().unwrap_err().to_string();
        assert!(refused.contains("'melt'") && refused.contains("cable-break"), "{refused}");
        // The bus's own faults are the emulated drives', not the simulated DAQ's.
        assert!("bus-error".parse::<HardwareFault>().unwrap().needs_ethercat());
        assert!("wrong-drive".parse::<HardwareFault>().unwrap().needs_ethercat());
        assert!(!HardwareFault::DriveFault.needs_ethercat());
    }

    #[test]
    fn encoder_quantises_to_its_resolution() {
        let mut p = plant();
        p.channels[0].position = 12.7e-6;
        assert_eq!(p.encoder_count(0), 12);
        p.channels[0].position = -0.5e-6;
        assert_eq!(p.encoder_count(0), -1);
    }

    #[test]
    fn watchdog_trips_after_limit_and_latches() {
        let mut w = Watchdog::new(3);
        // Not armed before the first command.
        assert!(!w.tick(false) && !w.tick(false) && !w.tick(false) && !w.tick(false));
        assert!(!w.tick(true));
        assert!(!w.tick(false) && !w.tick(false));
        assert!(w.tick(false));
        assert!(w.expired);
        assert!(!w.tick(true));
        assert!(w.expired, "latched until re-armed");
        w.rearm();
        assert!(!w.expired);
        assert_eq!(w.trips, 1);
    }
}
