//! The cable servo: one PID per cable, eq (8) of the paper,
//!
//! ```text
//! u_r = Kp·(l_dr − l_r) + Kc·∫(l_dr − l_r)dt + Kd·(dl_dr/dt − dl_r/dt)  [+ Kff·dl_dr/dt]
//! ```
//!
//! with l in metres and u the slider speed command in m/s, which the drive (speed mode)
//! turns into motor speed. The feed-forward term is an addition (0 gives the paper's law):
//! with Kd = 1 the speed-error term alone leaves half of the desired speed to the
//! proportional and integral terms, so every ramp of the trajectory costs millimetres of
//! lag; with the feed-forward the lag shrinks to what the drive's own speed loop adds.
//! The measured speed dl_r/dt is the encoder's backward difference over one tick, as
//! eq (8) has it, or the drive's own speed where a motor encoder gives one
//! (`hardware.motor_encoder_lines`, see [`Pid::update_with_speed`]). The encoder's
//! difference is not filtered: any filter's lag enters the Kd term during every
//! acceleration, and on the board-writing task a 2 ms filter raised the worst cable RMSE
//! from 0.36 µm to 2.65 µm, while the quantisation noise it would remove (one 1 µm count
//! per 1 ms tick, 1 mm/s, ~0.1 V of set value) is mostly smoothed by the drive's speed
//! loop. Not wholly: a 64-joint arm's sliders still jitter by 0.10 mm/s RMS about their
//! motion, which a motor encoder's speed removes. The output saturates at the drive's
//! full speed; the integral stops growing while the output saturates in its direction
//! and its contribution is kept within ±`integral_limit` (anti-windup).

use cdhrm_shared::config::ServoConfig;
use cdhrm_shared::Fault;

pub mod node;
pub mod process;
pub use node::{Answer, Servo};

/// One cable's controller state.
#[derive(Debug, Clone, Default)]
pub struct CablePid {
    integral: f64,
    /// The last measurement and the tick it was sampled at.
    last_measured: Option<(u64, f64)>,
    /// Measured speed of the last update, m/s.
    speed: f64,
}

/// All cables' controllers.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: ServoConfig,
    max_speed: f64,
    dt: f64,
    cables: Vec<CablePid>,
}

impl Pid {
    pub fn new(gains: &ServoConfig, max_speed_m_s: f64, dt: f64, cables: usize) -> Self {
        Self { gains: gains.clone(), max_speed: max_speed_m_s, dt, cables: vec![CablePid::default(); cables] }
    }

    /// Forget the integrals: entering a hold, what they learned while tracking would
    /// otherwise keep pushing the cables away from the held positions.
    pub fn reset_integrals(&mut self) {
        self.cables.iter_mut().for_each(|c| c.integral = 0.0);
    }

    /// Speed command of cable `r`, m/s, for desired position/speed and the position
    /// measured at `tick`. The measured speed is the backward difference over the ticks
    /// since the last measurement: in real time a late servo answers only the newest
    /// sample, and dividing two ticks' motion by one tick would double the speed and
    /// kick the Kd term by the cable's whole speed (seen as drive-current spikes to the
    /// 5 A limit at every missed tick).
    pub fn update(&mut self, r: usize, tick: u64, desired: f64, desired_rate: f64, measured: f64) -> f64 {
        self.update_with_speed(r, tick, desired, desired_rate, measured, None)
    }

    /// As [`Pid::update`], with the Kd term's speed from the drive (`drive_speed`, m/s of
    /// slider, from the motor's encoder) where there is one. The LM10's difference steps
    /// by a count per tick (1 mm/s at 1 µm), and the sliders jittered by 0.10 mm/s RMS
    /// about their motion on a 64-joint arm: drag the plant felt and the pose estimate
    /// could not see. A motor encoder of 2048 lines counts 84 nm of slider; the speeds that
    /// smooth the LM10's difference instead lag and tracked worse (docs/calibration.md).
    pub fn update_with_speed(
        &mut self,
        r: usize,
        tick: u64,
        desired: f64,
        desired_rate: f64,
        measured: f64,
        drive_speed: Option<f64>,
    ) -> f64 {
        let g = &self.gains;
        let c = &mut self.cables[r];
        let encoder_speed = c.last_measured.map_or(0.0, |(last_tick, last)| {
            let ticks = tick.saturating_sub(last_tick).max(1);
            (measured - last) / (ticks as f64 * self.dt)
        });
        c.speed = drive_speed.unwrap_or(encoder_speed);
        c.last_measured = Some((tick, measured));
        let error = desired - measured;
        let without_integral = g.kp * error + g.kd * (desired_rate - c.speed) + g.velocity_feedforward * desired_rate;
        let integral_term = (g.kc * c.integral).clamp(-g.integral_limit_m_s, g.integral_limit_m_s);
        let unclamped = without_integral + integral_term;
        // The last guard before a drive: nothing non-finite leaves (well-formed feedback
        // cannot give one; a NaN would pass `clamp`).
        if !unclamped.is_finite() {
            c.integral = 0.0;
            return 0.0;
        }
        let u = unclamped.clamp(-self.max_speed, self.max_speed);
        // Integrate unless saturated and the error would push further into saturation.
        let saturated_same_way = u != unclamped && error.signum() == unclamped.signum();
        if !saturated_same_way {
            let next = c.integral + error * self.dt;
            if g.kc == 0.0 || (g.kc * next).abs() <= g.integral_limit_m_s {
                c.integral = next;
            }
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pid(ff: f64) -> Pid {
        Pid::new(&ServoConfig { velocity_feedforward: ff, ..ServoConfig::default() }, 0.1, 1e-3, 1)
    }

    #[test]
    fn proportional_term_is_kp_times_error() {
        let mut p = pid(0.0);
        let u = p.update(0, 1, 1e-3, 0.0, 0.0);
        // Kp·e + Kc·(∫e after this step: not yet) = 10·1e-3.
        assert!((u - 0.01).abs() < 1e-12, "{u}");
    }

    #[test]
    fn derivative_and_feedforward_terms() {
        let mut p = pid(1.0);
        let u = p.update(0, 1, 0.0, 0.02, 0.0);
        // Kd·(0.02 − 0) + Kff·0.02.
        assert!((u - 0.04).abs() < 1e-12, "{u}");
    }

    /// A skipped sample (a late servo in real time) must not double the measured speed.
    #[test]
    fn measured_speed_spans_the_ticks_since_the_last_sample() {
        let mut p = Pid::new(
            &ServoConfig { kp: 0.0, kc: 0.0, velocity_feedforward: 0.0, ..ServoConfig::default() },
            0.1,
            1e-3,
            1,
        );
        p.update(0, 10, 0.0, 0.0, 0.0);
        // 10 µm in two ticks is 5 mm/s; the Kd term answers −Kd·5 mm/s.
        let u = p.update(0, 12, 0.0, 0.0, 10e-6);
        assert!((u + 0.005).abs() < 1e-12, "{u}");
    }

    /// The drive's speed, where given, is the Kd term's: the LM10's difference is not.
    #[test]
    fn the_drives_speed_replaces_the_encoders_difference_in_the_kd_term() {
        let gains = ServoConfig { kp: 0.0, kc: 0.0, velocity_feedforward: 0.0, ..ServoConfig::default() };
        let mut p = Pid::new(&gains, 0.1, 1e-3, 1);
        p.update_with_speed(0, 10, 0.0, 0.0, 0.0, Some(0.0));
        // One count in one tick reads 1 mm/s from the LM10; the motor says 0.3 mm/s.
        let u = p.update_with_speed(0, 11, 0.0, 0.0, 1e-6, Some(3e-4));
        assert!((u + 3e-4).abs() < 1e-12, "{u}");
        let u = p.update_with_speed(0, 12, 0.0, 0.0, 2e-6, None);
        assert!((u + 1e-3).abs() < 1e-12, "without it, the LM10's difference: {u}");
    }

    #[test]
    fn output_saturates_and_integral_does_not_wind_up() {
        let mut p = pid(0.0);
        for tick in 0..10_000 {
            let u = p.update(0, tick, 1.0, 0.0, 0.0);
            assert!(u <= 0.1);
        }
        // Back on target: the integral did not grow while saturated, so no overshoot kick.
        let u = p.update(0, 10_000, 0.0, 0.0, 0.0);
        assert!(u.abs() <= 0.01 + 1e-9, "{u}");
    }

    #[test]
    fn integral_removes_steady_error() {
        // A speed-mode drive (first order, 2 ms) that loses 1 mm/s: the integral must
        // cancel the loss.
        let mut p = pid(1.0);
        let (mut x, mut v) = (0.0, 0.0);
        for tick in 0..20_000 {
            let u = p.update(0, tick, 0.001, 0.0, x);
            for _ in 0..10 {
                v += (u - v) * 1e-4 / 2e-3;
                x += (v - 0.001) * 1e-4;
            }
        }
        assert!((x - 0.001).abs() < 1e-7, "{x}");
    }
}

/// Hardware-fault detection from what the servo sees each tick (encoders, drive
/// read-back, current monitors) against what it commanded.
#[derive(Debug, Clone)]
pub struct FaultMonitor {
    /// Largest plausible encoder change in one tick, m.
    max_step_m: f64,
    current_limit_a: f64,
    /// Pulling a cable in at its least tension takes more current than this, A; a
    /// slider pulling with less has lost its load.
    slack_current_a: f64,
    last: Vec<Option<f64>>,
    /// Per cable, its last INERTIA_WINDOW·2 + 1 measured positions and currents
    /// (newest last).
    recent: Vec<std::collections::VecDeque<(f64, f64)>>,
    /// Motor current per m/s² of slider acceleration, A: J/(kt·m_per_rad).
    inertia_a_per_m_s2: f64,
    dt: f64,
    last_tick: Option<u64>,
    still_ticks: Vec<u32>,
    /// Per cable, the largest |current| since its encoder last changed, A.
    still_peak_current_a: Vec<f64>,
    disabled_ticks: Vec<u32>,
    /// The drive has read back enabled since we enabled it.
    seen_enabled: Vec<bool>,
    slack_ticks: Vec<u32>,
    /// Channels from here on (an insertion stage's drive) carry no cable: every check
    /// but the slack cable's.
    cables: usize,
}

/// A commanded slider speed above this must show on the encoder, m/s.
const NO_MOTION_SPEED_M_S: f64 = 0.002;
/// Ticks of commanded motion with an unchanged encoder before it is a fault (the drive
/// breaks stiction within a few).
const NO_MOTION_TICKS: u32 = 20;

/// A cable commanded to move whose encoder stands still is a seized motor when its drive
/// has run into its current limit meanwhile (a locked rotor draws all the drive gives),
/// and a stuck encoder otherwise (a free motor draws what its load takes, well below the
/// limit). A tenth below the limit: the current read is the tick's average of a current
/// the drive holds at its limit, not the limit's exact value.
const STALL_SHARE_OF_CURRENT_LIMIT: f64 = 0.9;
/// Ticks a drive we enabled must read back disabled to be faulty (one late command
/// leaves a drive briefly off).
const DRIVE_OFF_TICKS: u32 = 3;
/// Ticks a drive may take to read back enabled the first time after we enable it: the
/// DAQ's ESCON does at once, a CiA 402 drive on a fieldbus steps through its state
/// machine a cycle at a time, a frame behind (3 to 4 ticks at 1 kHz, more on a late
/// cycle; an EPOS4 may take milliseconds more), and a drive that never gets there is
/// faulty all the same.
const DRIVE_ENABLE_TICKS: u32 = 50;

/// Half-window, ticks, over which the slider's acceleration is taken (positions 2·this
/// apart: 1 µm counts give ±0.04 m/s², ±0.03 A of inertia current).
const INERTIA_WINDOW: usize = 5;

/// The load current over a full window: the currents weighted as the positions' second
/// difference weights the acceleration (a triangle centred on the window's middle), less
/// the inertia's share. The second difference of positions W ticks apart is the
/// acceleration averaged over the window with weights (W − |k − W|)/W²; the current of one
/// tick, compared with it, is out of step by W ticks: on a pull-in whose acceleration eases
/// at 90 m/s³ (an arm turning out of a plane, slim8's 4 cm circle) that was 0.4 A of
/// "missing" load on a taut 51 N cable, a false cable break. Averaging also takes out the
/// speed loop's tick-to-tick current ripple (±0.25 A there).
fn load_current_a(window: &std::collections::VecDeque<(f64, f64)>, inertia_a_per_m_s2: f64, dt: f64) -> f64 {
    let w = INERTIA_WINDOW as f64;
    let span = w * dt;
    let (old, mid, new) = (window[0].0, window[INERTIA_WINDOW].0, window[2 * INERTIA_WINDOW].0);
    let accel = ((new - mid) - (mid - old)) / (span * span);
    let current: f64 =
        window.iter().enumerate().map(|(k, &(_, i))| (w - (k as f64 - w).abs()) * i).sum::<f64>() / (w * w);
    current - inertia_a_per_m_s2 * accel
}

/// Ticks on which a slider pulls cable in with no load's worth of current before the
/// cable counts as broken (about 10 µm of pull-in).
const SLACK_PULL_TICKS: u32 = 10;

/// A detected hardware fault and the cable (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Detected {
    pub code: Fault,
    pub cable: usize,
}

impl FaultMonitor {
    pub fn new(config: &cdhrm_shared::Config) -> Self {
        // Every drive: the cables', and an insertion stage's after them.
        let (hw, cables, drives) = (&config.hardware, config.arm.cables(), config.drives());
        // Pulling in against half the least tension is the threshold (see
        // `HardwareConfig::pull_current_a`).
        Self {
            cables,
            // Twice the top speed over a tick, plus two counts of quantisation.
            max_step_m: 2.0 * hw.max_slider_speed_m_s() * config.clock.period_s() + 2.0 * hw.encoder_resolution_m,
            current_limit_a: hw.drive_current_limit_a,
            slack_current_a: hw.pull_current_a(0.5 * config.mechanics.min_tension_n),
            last: vec![None; drives],
            recent: vec![std::collections::VecDeque::with_capacity(2 * INERTIA_WINDOW + 1); drives],
            inertia_a_per_m_s2: hw.motor_inertia_kgm2 / (hw.motor_torque_constant_nm_a * hw.m_per_motor_rad()),
            dt: config.clock.period_s(),
            last_tick: None,
            still_ticks: vec![0; drives],
            still_peak_current_a: vec![0.0; drives],
            disabled_ticks: vec![0; drives],
            seen_enabled: vec![false; drives],
            slack_ticks: vec![0; drives],
        }
    }

    /// Check one tick. Each slice holds every channel, the cables' and then an
    /// insertion stage's (its fault named as channel 3N); `commanded` is last tick's
    /// speed command per channel (m/s), `enabled` whether our previous commands enabled
    /// the drives. Nothing is checked while the DAQ watchdog holds the drives off.
    #[allow(clippy::too_many_arguments)] // one sample's fields, each a different check's input
    pub fn check(
        &mut self,
        tick: u64,
        measured: &[f64],
        drive_readback: &[u8],
        current: &[f64],
        commanded: &[f64],
        enabled: bool,
        watchdog_expired: bool,
    ) -> Option<Detected> {
        let mut found = None;
        // A late servo answers only the newest sample: the plausible change grows with
        // the ticks since the last one it saw.
        let gap = self.last_tick.replace(tick).map_or(1, |t| tick.saturating_sub(t).max(1));
        for r in 0..measured.len() {
            let last = self.last[r].replace(measured[r]);
            if last != Some(measured[r]) {
                self.still_peak_current_a[r] = 0.0;
            }
            self.still_peak_current_a[r] = self.still_peak_current_a[r].max(current[r].abs());
            if watchdog_expired || !enabled {
                self.still_ticks[r] = 0;
                self.seen_enabled[r] = false;
                continue;
            }
            if drive_readback[r] == 0 {
                self.disabled_ticks[r] += 1;
                let allowed = if self.seen_enabled[r] { DRIVE_OFF_TICKS } else { DRIVE_ENABLE_TICKS };
                if self.disabled_ticks[r] >= allowed {
                    found = found.or(Some(Detected { code: Fault::DriveFault, cable: r }));
                }
                continue;
            }
            self.disabled_ticks[r] = 0;
            self.seen_enabled[r] = true;
            let Some(last) = last else { continue };
            if (measured[r] - last).abs() > self.max_step_m * gap as f64 {
                found = found.or(Some(Detected { code: Fault::EncoderJump, cable: r }));
                continue;
            }
            // Cable tension pays cable out (positive displacement): a slider that pulls in
            // (count falling) against a taut cable draws at least the slack current, less
            // what its own deceleration gives back (the rotor's inertia: 1 m/s² of slider
            // is 0.8 A; a pull-in slowing after a kink of the joint path draws little
            // current with its cable taut).
            let window = &mut self.recent[r];
            if gap > 1 {
                window.clear();
            }
            if window.len() == 2 * INERTIA_WINDOW + 1 {
                window.pop_front();
            }
            window.push_back((measured[r], current[r]));
            // Until the window is full the acceleration is unknown: no verdict yet.
            let load_a = (window.len() == 2 * INERTIA_WINDOW + 1)
                .then(|| load_current_a(window, self.inertia_a_per_m_s2, self.dt));
            let carries_a_cable = r < self.cables;
            if let (Some(load_a), true) = (load_a, carries_a_cable && measured[r] < last && commanded[r] < 0.0) {
                if load_a > -self.slack_current_a {
                    self.slack_ticks[r] += 1;
                    if self.slack_ticks[r] >= SLACK_PULL_TICKS {
                        found = found.or(Some(Detected { code: Fault::CableBreak, cable: r }));
                    }
                } else {
                    self.slack_ticks[r] = 0;
                }
            }
            if commanded[r].abs() > NO_MOTION_SPEED_M_S && measured[r] == last {
                self.still_ticks[r] += 1;
                if self.still_ticks[r] >= NO_MOTION_TICKS {
                    // A seized motor draws the drive's full current; a stuck encoder
                    // hides a motor that is moving normally. The peak since the encoder
                    // last moved, not this tick's current: near a reversal of the
                    // command a seized rotor's current swings from one limit through
                    // zero toward the other, and at the verdict it may be passing zero.
                    let code = if self.still_peak_current_a[r] >= STALL_SHARE_OF_CURRENT_LIMIT * self.current_limit_a {
                        Fault::MotorStall
                    } else {
                        Fault::EncoderStuck
                    };
                    found = found.or(Some(Detected { code, cable: r }));
                }
            } else {
                self.still_ticks[r] = 0;
            }
        }
        found
    }
}

#[cfg(test)]
mod fault_tests {
    use super::*;
    use cdhrm_shared::Fault;

    /// The prototype's hardware (slack current ≈ 0.79 A); the tests use two of its cables.
    fn monitor() -> FaultMonitor {
        FaultMonitor::new(&cdhrm_shared::Config::default())
    }

    #[test]
    fn normal_motion_raises_nothing() {
        let mut m = monitor();
        for k in 0..100 {
            let x = k as f64 * 10e-6;
            assert_eq!(m.check(k, &[x, 0.0], &[1, 1], &[0.5, 0.0], &[0.01, 0.0], true, false), None);
        }
    }

    #[test]
    fn each_fault_is_named_with_its_cable() {
        let mut m = monitor();
        m.check(0, &[0.0, 0.0], &[1, 1], &[0.0; 2], &[0.0; 2], true, false);
        let found = (0..3).map(|_| m.check(0, &[0.0, 0.0], &[1, 0], &[0.0; 2], &[0.0; 2], true, false)).last().unwrap();
        assert_eq!(found, Some(Detected { code: Fault::DriveFault, cable: 1 }));
        // A drive that never reads back enabled is given its state machine's time
        // (DRIVE_ENABLE_TICKS), then named all the same.
        let mut m = monitor();
        let first = (1..=DRIVE_ENABLE_TICKS)
            .map(|k| m.check(u64::from(k), &[0.0, 0.0], &[1, 0], &[0.0; 2], &[0.0; 2], true, false))
            .position(|d| d.is_some());
        assert_eq!(first, Some(DRIVE_ENABLE_TICKS as usize - 1));
        let mut m = monitor();
        m.check(0, &[0.0, 0.0], &[1, 1], &[0.0; 2], &[0.0; 2], true, false);
        // 2 mm over five ticks is plausible for a servo that skipped four samples...
        assert_eq!(m.check(5, &[0.0005, 0.0], &[1, 1], &[0.0; 2], &[0.0; 2], true, false), None);
        // ...2 mm in one tick is not.
        assert_eq!(
            m.check(6, &[0.0025, 0.0], &[1, 1], &[0.0; 2], &[0.0; 2], true, false),
            Some(Detected { code: Fault::EncoderJump, cable: 0 })
        );
        for (current, code) in [(0.3, Fault::EncoderStuck), (5.0, Fault::MotorStall)] {
            let mut m = monitor();
            let found =
                (0..30).find_map(|_| m.check(0, &[0.0, 0.0], &[1, 1], &[0.0, current], &[0.0, 0.01], true, false));
            assert_eq!(found, Some(Detected { code, cable: 1 }));
        }
    }

    #[test]
    fn a_seized_motor_at_a_reversal_is_a_stall_not_a_stuck_encoder() {
        // The rotor seizes while the command is slow: the drive's current climbs to the
        // limit (tick 20), then swings back through zero as the command reverses; the 20
        // ticks of commanded motion (above 2 mm/s from tick 31) without an encoder change
        // end at tick 50, as the current passes zero.
        let mut m = monitor();
        let mut found = None;
        for k in 0..80u64 {
            let t = k as f64;
            let commanded = 0.001 - 0.0001 * t;
            let current =
                if t < 20.0 { 5.0 * t / 20.0 } else { 5.0 * (std::f64::consts::FRAC_PI_2 * (t - 20.0) / 30.0).cos() };
            found = found.or(m.check(k, &[0.001, 0.0], &[1, 1], &[current, 0.0], &[commanded, 0.0], true, false));
        }
        assert_eq!(found, Some(Detected { code: Fault::MotorStall, cable: 0 }));
    }

    #[test]
    fn pulling_in_without_load_current_is_a_broken_cable() {
        // Cable 0 pulls in at 1 mm/s with a taut cable's current; cable 1 with only friction.
        let mut m = monitor();
        let found = (0..30).find_map(|k| {
            let x = -(k as f64) * 1e-6;
            m.check(k, &[x, x], &[1, 1], &[-1.0, -0.6], &[-0.001, -0.001], true, false)
        });
        assert_eq!(found, Some(Detected { code: Fault::CableBreak, cable: 1 }));
        // Paying out (positive motion) needs little current with or without load: no verdict.
        let mut m = monitor();
        for k in 0..30 {
            let x = k as f64 * 1e-6;
            assert_eq!(m.check(k, &[x, x], &[1, 1], &[0.1, 0.1], &[0.001, 0.001], true, false), None);
        }
    }

    /// A taut cable's slider slowing its pull-in draws less current (its rotor gives
    /// back its momentum): not a broken cable. The same low current at a steady speed is.
    #[test]
    fn a_decelerating_pull_in_is_not_a_lost_load() {
        let hw = cdhrm_shared::config::HardwareConfig::default();
        let inertia_a_per_m_s2 = hw.motor_inertia_kgm2 / (hw.motor_torque_constant_nm_a * hw.m_per_motor_rad());
        // From 30 mm/s in, slowing at 2 m/s²: the drive needs 1.6 A less than at steady speed.
        let (v0, a) = (-0.03, 2.0);
        let taut_steady = -1.0;
        let mut m = monitor();
        for k in 0..14u64 {
            let t = k as f64 * 1e-3;
            let x = v0 * t + 0.5 * a * t * t;
            let current = taut_steady + inertia_a_per_m_s2 * a;
            assert_eq!(
                m.check(k, &[x, x], &[1, 1], &[current, -1.0], &[v0 + a * t, v0 + a * t], true, false),
                None,
                "tick {k}"
            );
        }
        let mut m = monitor();
        let found = (0..30u64).find_map(|k| {
            let x = v0 * k as f64 * 1e-3;
            m.check(k, &[x, x], &[1, 1], &[taut_steady + inertia_a_per_m_s2 * a, -1.0], &[v0, v0], true, false)
        });
        assert_eq!(found, Some(Detected { code: Fault::CableBreak, cable: 0 }));
    }

    /// A taut cable's pull-in whose acceleration eases fast (slim8's 4 cm circle: an arm
    /// turning out of a plane, cable 23 from 25 to 56 mm/s in, 51 N): the current follows
    /// the acceleration of this tick while the positions' second difference gives the
    /// acceleration of five ticks ago. Compared out of step, it read as a lost load.
    #[test]
    fn a_pull_in_with_easing_acceleration_is_not_a_lost_load() {
        let hw = cdhrm_shared::config::HardwareConfig::default();
        let inertia_a_per_m_s2 = hw.motor_inertia_kgm2 / (hw.motor_torque_constant_nm_a * hw.m_per_motor_rad());
        let taut = -hw.pull_current_a(51.0);
        let (v0, a0, jerk) = (-0.025, -2.2, 93.0);
        let mut m = monitor();
        for k in 0..30u64 {
            let t = k as f64 * 1e-3;
            let x = v0 * t + a0 * t * t / 2.0 + jerk * t * t * t / 6.0;
            let counted = (x / 1e-6).floor() * 1e-6;
            let current = taut + inertia_a_per_m_s2 * (a0 + jerk * t);
            let speed = v0 + a0 * t + jerk * t * t / 2.0;
            assert_eq!(
                m.check(k, &[counted, 0.0], &[1, 1], &[current, 0.0], &[speed, 0.0], true, false),
                None,
                "tick {k}"
            );
        }
    }

    #[test]
    fn nothing_is_blamed_while_the_watchdog_holds_the_drives_off() {
        let mut m = monitor();
        for _ in 0..50 {
            assert_eq!(m.check(0, &[0.0, 0.0], &[0, 0], &[0.0; 2], &[0.05, 0.05], true, true), None);
        }
    }
}
