//! The servo's per-tick logic, without shared memory: which setpoint a tick follows, the
//! hold when there is none, the bumpless resume after it, the fault latch, and the
//! command and status the tick answers with. `main.rs` only waits, moves samples and
//! reports.
//!
//! Safety contract: setpoint stale, invalid or missing -> hold the cable positions
//! measured when it went missing. A servo starts (or restarts) from the measured
//! positions, and whenever tracking resumes after a hold the reference closes its gap to
//! the stream at no more than `servo.resume_speed_m_s` (bumpless transfer). A detected
//! hardware fault latches: every cable held where it was, the faulty channel's drive
//! disabled at 0 V.

use crate::{Detected, FaultMonitor, Pid};
use cdhrm_shared::{ActuatorCommand, CableSetpoint, Config, SensorFeedback, ServoMode, ServoStatus, MAX_CABLES};
use std::collections::VecDeque;

/// Every channel the servo drives: the cables, then the insertion stage where there is one.
pub const MAX_CHANNELS: usize = MAX_CABLES + 1;
/// One value per channel.
type Channels = [f64; MAX_CHANNELS];

/// Which channels a servo drives: `cables` cables, and with `stage` the insertion stage
/// as channel `cables`.
#[derive(Debug, Clone, Copy)]
struct Layout {
    cables: usize,
    stage: bool,
}

impl Layout {
    fn channels(self) -> usize {
        self.cables + usize::from(self.stage)
    }

    /// The measured positions, channel by channel.
    fn measured(self, fb: &SensorFeedback) -> Channels {
        let mut m = [0.0; MAX_CHANNELS];
        m[..self.cables].copy_from_slice(&fb.displacement[..self.cables]);
        if self.stage {
            m[self.cables] = fb.stage_m;
        }
        m
    }

    /// What each channel's drive reads back, enabled (1) or not, and its current, A.
    fn drives(self, fb: &SensorFeedback) -> ([u8; MAX_CHANNELS], Channels) {
        let (mut enabled, mut current) = ([0; MAX_CHANNELS], [0.0; MAX_CHANNELS]);
        enabled[..self.cables].copy_from_slice(&fb.drive_enabled[..self.cables]);
        current[..self.cables].copy_from_slice(&fb.motor_current[..self.cables]);
        if self.stage {
            (enabled[self.cables], current[self.cables]) = (fb.stage_enabled, fb.stage_current_a);
        }
        (enabled, current)
    }

    /// A setpoint's positions and rates, channel by channel.
    fn reference(self, sp: &CableSetpoint) -> (Channels, Channels) {
        let (mut d, mut r) = ([0.0; MAX_CHANNELS], [0.0; MAX_CHANNELS]);
        d[..self.cables].copy_from_slice(&sp.displacement[..self.cables]);
        r[..self.cables].copy_from_slice(&sp.rate[..self.cables]);
        if self.stage {
            (d[self.cables], r[self.cables]) = (sp.stage_m, sp.stage_rate_m_s);
        }
        (d, r)
    }
}

/// The setpoint stream as received.
#[derive(Debug, Default)]
pub struct Setpoints {
    /// Accepted setpoints with the time each was taken from shared memory, ns.
    queue: VecDeque<(CableSetpoint, u64)>,
    newest_tick: Option<u64>,
    first_tick: Option<u64>,
    ended: Option<CableSetpoint>,
}

impl Setpoints {
    /// Take in one setpoint taken from shared memory at `taken_ns`; false (rejected)
    /// when it is malformed, beyond the sliders' `travel_m` either way (not a cable the
    /// slider can reach: `hardware.slider_travel_m`), without the stage's setpoint or
    /// beyond its travel (`stage_travel_m`: `insertion.travel_m` for an arm on a stage)
    /// or not newer than the last one accepted.
    pub fn offer(
        &mut self,
        sp: CableSetpoint,
        taken_ns: u64,
        cables: usize,
        travel_m: f64,
        stage_travel_m: Option<f64>,
    ) -> bool {
        let stage_ok = match stage_travel_m {
            Some(travel) => sp.stage == 1 && (0.0..=travel).contains(&sp.stage_m),
            None => sp.stage == 0,
        };
        let valid = sp.is_well_formed(cables)
            && stage_ok
            && sp.displacement[..cables].iter().all(|v| v.abs() <= travel_m)
            && self.newest_tick.is_none_or(|t| sp.tick > t);
        if !valid {
            return false;
        }
        self.newest_tick = Some(sp.tick);
        self.first_tick.get_or_insert(sp.tick);
        if sp.last != 0 {
            self.ended = Some(sp);
        }
        self.queue.push_back((sp, taken_ns));
        true
    }

    /// The setpoint for `tick`: exact if present; else, inside a hole in the stream no
    /// longer than `stale` ticks whose far side has come, the two sides interpolated (a
    /// restarted bridge or solver loses a few setpoints; the lead brings the next ones
    /// before the servo gets there); else the latest older one within `stale` ticks
    /// (a late stream); else the final one once the stream has ended.
    /// With it, when it was taken from shared memory.
    pub fn select(&mut self, tick: u64, stale: u64) -> Option<(CableSetpoint, u64)> {
        while self.queue.len() > 1 && self.queue[1].0.tick <= tick {
            self.queue.pop_front();
        }
        match self.queue.front() {
            Some((sp, taken)) if sp.tick == tick => Some((*sp, *taken)),
            Some((before, taken))
                if before.tick < tick
                    && self.queue.get(1).is_some_and(|(after, _)| after.tick - before.tick <= stale) =>
            {
                let after = &self.queue[1].0;
                let along = (tick - before.tick) as f64 / (after.tick - before.tick) as f64;
                let mut between = CableSetpoint { tick, ..*before };
                for r in 0..before.cable_count as usize {
                    between.displacement[r] += along * (after.displacement[r] - before.displacement[r]);
                    between.rate[r] += along * (after.rate[r] - before.rate[r]);
                }
                between.stage_m += along * (after.stage_m - before.stage_m);
                between.stage_rate_m_s += along * (after.stage_rate_m_s - before.stage_rate_m_s);
                Some((between, *taken))
            }
            Some((sp, taken)) if sp.tick < tick && (tick - sp.tick <= stale || sp.last != 0) => {
                // Between ticks of a late stream: hold its position, not its speed.
                let mut held = *sp;
                held.rate = [0.0; MAX_CABLES];
                held.stage_rate_m_s = 0.0;
                Some((held, *taken))
            }
            _ => None,
        }
    }

    /// Whether any setpoint has come (the stream has started).
    pub fn streaming(&self) -> bool {
        self.newest_tick.is_some()
    }

    /// Whether the stream has a setpoint for `tick` or beyond (or has ended).
    pub fn has_reached(&self, tick: u64) -> bool {
        self.ended.is_some() || self.newest_tick.is_some_and(|t| t >= tick)
    }
}

/// Bumpless transfer: the offset between the held positions and the stream at the tick
/// tracking resumed, closed at no more than the resume speed (so however far the stream
/// moved on during a hold or an outage, the arm joins it gently).
#[derive(Debug)]
struct Resume {
    offset: Channels,
}

impl Resume {
    /// Close the offset by one tick's `step` (m) and add what remains (and the closing
    /// speed, m/s) to the reference; true once it is closed.
    fn apply(&mut self, step: f64, dt: f64, desired: &mut [f64], rate: &mut [f64]) -> bool {
        let mut closed = true;
        for r in 0..desired.len() {
            let o = &mut self.offset[r];
            let closing = o.clamp(-step, step);
            *o -= closing;
            desired[r] += *o;
            rate[r] -= closing / dt;
            closed &= *o == 0.0;
        }
        closed
    }
}

/// What one tick answers with.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    pub command: ActuatorCommand,
    pub status: ServoStatus,
    pub mode: ServoMode,
    /// A hardware fault detected this tick (the latch is set from now on).
    pub detected: Option<Detected>,
    /// Holding while a stream that has started is missing (stale or ended early).
    pub holding_in_stream: bool,
}

/// The servo's state from tick to tick.
#[derive(Debug)]
pub struct Servo {
    cables: usize,
    layout: Layout,
    /// `hardware.slider_travel_m`: a setpoint beyond it is refused; so is a stage
    /// setpoint beyond `insertion.travel_m` (with a stage).
    travel_m: f64,
    stage_travel_m: Option<f64>,
    dt: f64,
    resume_step_m: f64,
    stale_ticks: u64,
    /// This servo was started to take over after a watchdog expiry: re-arm it.
    rearm: bool,
    pid: Pid,
    pub setpoints: Setpoints,
    hold: Option<Channels>,
    resume: Option<Resume>,
    /// While tracking: last tick's setpoint (its tick), whether it was a late stream's
    /// older setpoint held, and the reference it gave.
    last_tracked: Option<(u64, bool, Channels)>,
    started: bool,
    gripper_close: bool,
    monitor: FaultMonitor,
    last_command: Channels,
    /// Ticks our commands have been enabling the drives (the read-back of a drive lags
    /// its enable by a tick).
    enabled_ticks: u32,
    /// A detected hardware fault: latched, with every cable held where it was.
    hardware_fault: Option<(Detected, Channels)>,
    /// The DAQ's emergency-stop input opened (the drives are held off by the stop
    /// chain): latched, every cable's reference where it was and every drive disabled.
    emergency_stop: Option<Channels>,
}

impl Servo {
    pub fn new(config: &Config, rearm: bool) -> Self {
        let cables = config.arm.cables();
        let layout = Layout { cables, stage: config.insertion.present };
        let dt = config.clock.period_s();
        let max_speed = config.hardware.max_slider_speed_m_s();
        Self {
            cables,
            layout,
            travel_m: config.hardware.slider_travel_m,
            stage_travel_m: config.insertion.present.then_some(config.insertion.travel_m),
            dt,
            resume_step_m: config.servo.resume_speed_m_s * dt,
            stale_ticks: config.servo.setpoint_stale_ticks,
            rearm,
            // The stage's drive train is the cables' (its own lead screw would need its
            // own top speed here): the same gains and limits serve it.
            pid: Pid::new(&config.servo, max_speed, dt, layout.channels()),
            setpoints: Setpoints::default(),
            hold: None,
            resume: None,
            last_tracked: None,
            started: false,
            gripper_close: false,
            monitor: FaultMonitor::new(config),
            last_command: [0.0; MAX_CHANNELS],
            enabled_ticks: 0,
            hardware_fault: None,
            emergency_stop: None,
        }
    }

    /// Take in a setpoint (see [`Setpoints::offer`]); false when rejected.
    pub fn offer_setpoint(&mut self, sp: CableSetpoint, taken_ns: u64) -> bool {
        self.setpoints.offer(sp, taken_ns, self.cables, self.travel_m, self.stage_travel_m)
    }

    /// The answer to feedback `fb` (well formed, newer than the last answered), received
    /// at `received_ns`.
    pub fn step(&mut self, fb: &SensorFeedback, received_ns: u64) -> Answer {
        let (cables, tick) = (self.cables, fb.tick);
        let selected = self.setpoints.select(tick, self.stale_ticks);
        let chosen = selected.map(|(sp, _)| sp);
        // The gripper follows the stream; a hold or a fault keeps it as it is (an object
        // held is never dropped because a setpoint is late).
        if let (Some(sp), None, None) = (&chosen, &self.hardware_fault, &self.emergency_stop) {
            self.gripper_close = sp.gripper != 0;
        }
        let (layout, channels) = (self.layout, self.layout.channels());
        let measured = layout.measured(fb);
        let here = || measured;
        if !self.started {
            // Starting (or restarted): the reference begins where the arm is, and a
            // stream already running is joined through the resume blend.
            self.hold = Some(here());
            self.started = true;
        }
        if fb.emergency_stop != 0 && self.emergency_stop.is_none() {
            self.emergency_stop = Some(here());
        }
        let mut detected = None;
        // Drives the stop chain holds off are not faulty: nothing is checked.
        if self.hardware_fault.is_none() && self.emergency_stop.is_none() {
            // Every drive is watched, an insertion stage's too (its faults as channel 3N).
            let (readback, current) = layout.drives(fb);
            detected = self.monitor.check(
                tick,
                &measured[..channels],
                &readback[..channels],
                &current[..channels],
                &self.last_command[..channels],
                self.enabled_ticks >= 2,
                fb.watchdog_expired != 0,
            );
            self.hardware_fault = detected.map(|d| (d, here()));
        }
        let (mode, desired, rate) = self.reference(tick, chosen.as_ref(), here);
        let holding_in_stream = mode == ServoMode::Holding && self.setpoints.first_tick.is_some_and(|f| tick > f);

        let mut command = ActuatorCommand {
            tick,
            sampled_ns: fb.sampled_ns,
            servo_received_ns: received_ns,
            cable_count: cables as u32,
            rearm: u8::from(self.rearm && fb.watchdog_expired != 0),
            gripper: u8::from(self.gripper_close),
            ..ActuatorCommand::zeroed()
        };
        let mut status = ServoStatus {
            tick,
            sampled_ns: fb.sampled_ns,
            setpoint_planner_published_ns: chosen.map_or(0, |s| s.planner_published_ns),
            setpoint_kinematics_published_ns: chosen.map_or(0, |s| s.kinematics_published_ns),
            setpoint_received_ns: selected.map_or(0, |(_, taken)| taken),
            cable_count: cables as u32,
            mode: mode as u8,
            stage: u8::from(layout.stage),
            ..ServoStatus::zeroed()
        };
        for r in 0..channels {
            let is_stage = r == cables;
            let drive_speed = (fb.drive_speed_read == 1 && !is_stage).then(|| fb.drive_speed_m_s[r]);
            let mut u = self.pid.update_with_speed(r, tick, desired[r], rate[r], measured[r], drive_speed);
            // The faulty channel's drive is disabled, its set value 0: it must not fight.
            let disabled = self.emergency_stop.is_some() || self.hardware_fault.is_some_and(|(d, _)| d.cable == r);
            if disabled {
                u = 0.0;
            }
            self.last_command[r] = u;
            if is_stage {
                (command.stage_speed_m_s, command.stage_enable) = (u, u8::from(!disabled));
                (status.stage_desired_m, status.stage_measured_m, status.stage_command_m_s) =
                    (desired[r], measured[r], u);
                continue;
            }
            command.speed_m_s[r] = u;
            command.enable[r] = u8::from(!disabled);
            status.desired[r] = desired[r];
            status.measured[r] = measured[r];
            status.error[r] = desired[r] - measured[r];
            status.command[r] = u;
        }
        self.enabled_ticks = self.enabled_ticks.saturating_add(1);
        Answer { command, status, mode, detected, holding_in_stream }
    }

    /// This tick's mode and reference (positions and speeds): the latched fault's held
    /// positions, the stream (through the resume blend after a hold), or a hold of the
    /// positions measured when the stream went missing.
    fn reference(
        &mut self,
        tick: u64,
        chosen: Option<&CableSetpoint>,
        here: impl FnOnce() -> Channels,
    ) -> (ServoMode, Channels, Channels) {
        if let Some(held) = self.hardware_fault.map(|(_, held)| held).or(self.emergency_stop) {
            self.last_tracked = None;
            return (ServoMode::Fault, held, [0.0; MAX_CHANNELS]);
        }
        let Some(sp) = chosen else {
            self.last_tracked = None;
            if self.hold.is_none() {
                self.pid.reset_integrals();
            }
            return (ServoMode::Holding, *self.hold.get_or_insert_with(here), [0.0; MAX_CHANNELS]);
        };
        // Joined through the blend from where the reference was: after a hold, and when
        // a late stream's older setpoint was held and another has come (the stream caught
        // up: without the blend the reference stepped by all the stream moved meanwhile,
        // 136 µm in a tick after a link cut). Ticks this servo skipped are no break: the
        // stream's own setpoint for this tick is where the reference would be.
        let from = match (self.hold.take(), &self.last_tracked) {
            (Some(held), _) => Some(held),
            (None, Some((last_tick, true, last))) if sp.tick != *last_tick => Some(*last),
            _ => None,
        };
        let (mut desired, mut rate) = self.layout.reference(sp);
        let channels = self.layout.channels();
        if let Some(from) = from {
            let mut offset = [0.0; MAX_CHANNELS];
            for r in 0..channels {
                offset[r] = from[r] - desired[r];
            }
            self.resume = Some(Resume { offset });
        }
        if let Some(blend) = &mut self.resume {
            if blend.apply(self.resume_step_m, self.dt, &mut desired[..channels], &mut rate[..channels]) {
                self.resume = None;
            }
        }
        self.last_tracked = Some((sp.tick, sp.tick < tick, desired));
        (ServoMode::Tracking, desired, rate)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::Fault;

    const CABLES: usize = 15;

    fn feedback(tick: u64, measured: f64) -> SensorFeedback {
        let mut fb = SensorFeedback { tick, cable_count: CABLES as u32, ..SensorFeedback::zeroed() };
        fb.displacement[..CABLES].fill(measured);
        fb.drive_enabled[..CABLES].fill(1);
        fb
    }

    fn setpoint(tick: u64, displacement: f64, rate: f64) -> CableSetpoint {
        let mut sp = CableSetpoint { tick, cable_count: CABLES as u32, ..CableSetpoint::zeroed() };
        sp.displacement[..CABLES].fill(displacement);
        sp.rate[..CABLES].fill(rate);
        sp
    }

    #[test]
    fn holds_where_it_starts_and_joins_a_stream_at_the_resume_speed() {
        let config = Config::default();
        let step = config.servo.resume_speed_m_s * config.clock.period_s();
        let mut servo = Servo::new(&config, false);
        let a = servo.step(&feedback(0, 1e-3), 0);
        assert_eq!((a.mode, a.holding_in_stream), (ServoMode::Holding, false));
        assert_eq!(a.status.desired[0], 1e-3, "the reference starts where the arm is");
        // A stream 2 mm away: the reference closes the gap by one step a tick, no more.
        let mut last = 1e-3;
        for tick in 1..=2100 {
            assert!(servo.offer_setpoint(setpoint(tick, 3e-3, 0.0), 0));
            let a = servo.step(&feedback(tick, last), 0);
            assert_eq!(a.mode, ServoMode::Tracking);
            let desired = a.status.desired[0];
            assert!((desired - last).abs() <= step * (1.0 + 1e-9), "tick {tick}: {last} -> {desired}");
            last = desired;
        }
        assert_eq!(last, 3e-3, "joined the stream");
    }

    /// A hole in the stream (setpoints 100..=129 never sent: a bridge restarted) whose far
    /// side is queued: the reference crosses it on the line between its two sides.
    #[test]
    fn a_hole_in_the_stream_is_crossed_on_the_line_between_its_sides() {
        let config = Config::default();
        let speed = 20e-6;
        let mut servo = Servo::new(&config, false);
        for tick in (0..400u64).filter(|t| !(100..130).contains(t)) {
            assert!(servo.offer_setpoint(setpoint(tick, tick as f64 * speed, 0.02), 0));
        }
        let mut last = 0.0;
        for tick in 0..400u64 {
            let a = servo.step(&feedback(tick, last), 0);
            assert_eq!(a.mode, ServoMode::Tracking, "tick {tick}");
            last = a.status.desired[0];
            assert!((last - tick as f64 * speed).abs() < 1e-12, "tick {tick}: {last} off the line");
        }
    }

    /// Ticks the servo skips (its own overruns) are no break in the stream: the reference
    /// is the stream's at every tick it answers, with no blend to lag it.
    #[test]
    fn skipped_ticks_leave_the_reference_on_the_stream() {
        let mut servo = Servo::new(&Config::default(), false);
        for tick in 0..300u64 {
            assert!(servo.offer_setpoint(setpoint(tick, tick as f64 * 20e-6, 0.02), 0));
        }
        let mut last = 0.0;
        for tick in (0..300u64).filter(|t| t % 7 != 3) {
            let a = servo.step(&feedback(tick, last), 0);
            last = a.status.desired[0];
            assert_eq!(last, tick as f64 * 20e-6, "tick {tick}");
        }
    }

    /// A stream late by less than the stale limit (its older setpoint held), then caught
    /// up all at once: the reference goes on from where it was, no faster than the stream
    /// and the resume speed together.
    #[test]
    fn a_late_stream_that_catches_up_is_joined_without_a_step() {
        let config = Config::default();
        let step = config.servo.resume_speed_m_s * config.clock.period_s();
        let speed = 20e-6; // m a tick: 20 mm/s
        let mut servo = Servo::new(&config, false);
        let mut last = None;
        for tick in 0..1000u64 {
            // Setpoints 100..130 come late: at tick 130 they arrive all together.
            match tick {
                100..=129 => {}
                130 => {
                    for late in 100..=130 {
                        assert!(servo.offer_setpoint(setpoint(late, late as f64 * speed, 0.02), 0));
                    }
                }
                _ => assert!(servo.offer_setpoint(setpoint(tick, tick as f64 * speed, 0.02), 0)),
            }
            // The arm follows its reference (the fault monitor sees it move as commanded).
            let a = servo.step(&feedback(tick, last.unwrap_or(0.0)), 0);
            assert_eq!(a.mode, ServoMode::Tracking, "tick {tick}");
            let desired = a.status.desired[0];
            if let Some(last) = last {
                let moved: f64 = desired - last;
                assert!(moved.abs() <= speed + step + 1e-12, "tick {tick}: the reference stepped {moved} m");
            }
            last = Some(desired);
        }
        // The 30 ticks' gap (0.6 mm) closed at the resume speed (1 µm a tick).
        assert!((last.unwrap() - 999.0 * speed).abs() < 1e-12, "joined the stream again");
    }

    #[test]
    fn a_stream_gone_stale_holds_the_measured_positions() {
        let config = Config::default();
        let stale = config.servo.setpoint_stale_ticks;
        let mut servo = Servo::new(&config, false);
        assert!(servo.offer_setpoint(setpoint(0, 0.0, 0.0), 0));
        assert_eq!(servo.step(&feedback(0, 0.0), 0).mode, ServoMode::Tracking);
        // A late stream: between its setpoints the position holds, not its speed.
        assert!(servo.offer_setpoint(setpoint(1, 2e-6, 0.01), 0));
        let on_time = servo.step(&feedback(1, 2e-6), 0);
        let late = servo.step(&feedback(2, 2e-6), 0);
        assert_eq!(late.mode, ServoMode::Tracking);
        assert!(on_time.status.command[0] > 0.005, "the speed feed-forward while on time");
        assert!(late.status.command[0].abs() < 1e-3, "held still between setpoints: {}", late.status.command[0]);
        // Nothing for longer than the stale limit: hold where the arm is then.
        let a = servo.step(&feedback(2 + stale, 5e-6), 0);
        assert_eq!((a.mode, a.holding_in_stream), (ServoMode::Holding, true));
        assert_eq!(a.status.desired[0], 5e-6);
        assert_eq!(servo.step(&feedback(3 + stale, 6e-6), 0).status.desired[0], 5e-6, "the hold stays put");
    }

    /// An arm on an insertion stage: the stage is the channel after the cables. It joins
    /// its stream through the resume blend like a cable, tracks it, holds where it was
    /// measured when the stream goes stale, and an open stop chain disables its drive too;
    /// a setpoint without the stage, or beyond its travel, is refused.
    #[test]
    fn the_insertion_stage_is_one_more_channel() {
        let mut config = Config::default();
        config.insertion.present = true;
        let stale = config.servo.setpoint_stale_ticks;
        let step = config.servo.resume_speed_m_s * config.clock.period_s();
        let mut servo = Servo::new(&config, false);
        let staged = |tick: u64, stage_m: f64| CableSetpoint { stage: 1, stage_m, ..setpoint(tick, 0.0, 0.0) };
        let at =
            |tick: u64, stage_m: f64| SensorFeedback { stage: 1, stage_m, stage_enabled: 1, ..feedback(tick, 0.0) };
        assert!(!servo.offer_setpoint(setpoint(0, 0.0, 0.0), 0), "no stage setpoint");
        assert!(!servo.offer_setpoint(staged(0, config.insertion.travel_m + 1e-3), 0), "beyond the travel");
        assert!(!servo.offer_setpoint(staged(0, -1e-3), 0), "behind the retracted end");
        // 1 mm out: the stage is blended in at the resume speed (1 mm/s) and then tracks.
        for tick in 0..1500u64 {
            assert!(servo.offer_setpoint(staged(tick, 1e-3), 0));
        }
        let mut measured = 0.0;
        for tick in 0..1500u64 {
            let a = servo.step(&at(tick, measured), 0);
            assert_eq!(a.status.stage, 1);
            assert_eq!(a.command.stage_enable, 1);
            let desired = a.status.stage_desired_m;
            assert!(desired <= (tick + 1) as f64 * step * (1.0 + 1e-9), "tick {tick}: {desired}");
            if desired < 1e-3 {
                assert!(a.command.stage_speed_m_s > 0.0, "tick {tick}: driven out");
            }
            measured = desired;
        }
        assert_eq!(measured, 1e-3, "joined the stream");
        // Stale: held where it was measured.
        let a = servo.step(&at(1500 + stale + 1, 0.9e-3), 0);
        assert_eq!(a.mode, ServoMode::Holding);
        assert_eq!(a.status.stage_desired_m, 0.9e-3);
        // The stop chain opens: the stage's drive is held off with every cable's.
        let stopped = SensorFeedback { emergency_stop: 1, ..at(1500 + stale + 2, 0.9e-3) };
        let a = servo.step(&stopped, 0);
        assert_eq!((a.command.stage_enable, a.command.stage_speed_m_s), (0, 0.0));
    }

    #[test]
    fn malformed_late_or_unreachable_setpoints_are_refused() {
        let mut servo = Servo::new(&Config::default(), false);
        assert!(servo.offer_setpoint(setpoint(5, 0.0, 0.0), 0));
        assert!(!servo.offer_setpoint(setpoint(5, 0.0, 0.0), 0), "not newer");
        assert!(!servo.offer_setpoint(setpoint(6, f64::NAN, 0.0), 0), "not finite");
        assert!(!servo.offer_setpoint(setpoint(7, 0.0, f64::INFINITY), 0), "rate not finite");
        assert!(
            !servo.offer_setpoint(setpoint(8, 2.0 * Config::default().hardware.slider_travel_m, 0.0), 0),
            "out of reach"
        );
        assert!(!servo.offer_setpoint(CableSetpoint { cable_count: 999, ..setpoint(9, 0.0, 0.0) }, 0), "bad count");
        assert!(!servo.offer_setpoint(CableSetpoint { cable_count: 6, ..setpoint(10, 0.0, 0.0) }, 0), "other arm");
        assert!(servo.offer_setpoint(setpoint(11, 0.0, 0.0), 0));
        let mut fb = feedback(0, 0.0);
        assert!(fb.is_well_formed(CABLES));
        fb.displacement[3] = f64::NAN;
        assert!(!fb.is_well_formed(CABLES));
        assert!(!feedback(0, 0.0).is_well_formed(6));
    }

    /// The stage's drive is watched as a cable's: when it reads back off while enabled it
    /// is a drive fault on channel 3N (the insertion stage), its drive held off with
    /// every cable held; and the stage drawing back with no load is no cable break.
    #[test]
    fn the_stages_drive_dropping_out_is_a_drive_fault_on_the_stage() {
        let mut config = Config::default();
        config.insertion.present = true;
        let mut servo = Servo::new(&config, false);
        let mut detected = None;
        for tick in 0..200u64 {
            // Out 10 mm, then back: the stage's slider pulls in with no cable on it.
            let stage_m = 0.01 - (tick as f64 - 100.0).abs() * 1e-4;
            let sp = CableSetpoint { stage: 1, stage_m, ..setpoint(tick, 0.0, 0.0) };
            assert!(servo.offer_setpoint(sp, 0));
            let dropped = tick >= 150;
            let fb = SensorFeedback { stage: 1, stage_m, stage_enabled: u8::from(!dropped), ..feedback(tick, 0.0) };
            let a = servo.step(&fb, 0);
            if let Some(d) = a.detected {
                detected = detected.or(Some((tick, d)));
            }
            if detected.is_some() {
                assert_eq!((a.command.stage_enable, a.command.stage_speed_m_s), (0, 0.0), "tick {tick}");
                assert!(a.command.enable[..CABLES].iter().all(|e| *e == 1), "the cables hold");
            }
        }
        let (tick, d) = detected.expect("the stage's drive fault was detected");
        assert_eq!((d.code, d.cable), (Fault::DriveFault, CABLES));
        assert!((150..160).contains(&tick), "detected at tick {tick}");
    }

    /// A seized motor: commanded to move, its encoder never does and its current sits at
    /// the drive's limit. The servo latches a safe stop: every cable held, the faulty
    /// channel disabled at 0 V, and it stays so whatever the stream does.
    #[test]
    fn a_motor_stall_latches_a_safe_stop_with_its_channel_disabled() {
        let config = Config::default();
        let limit = config.hardware.drive_current_limit_a;
        let mut servo = Servo::new(&config, false);
        let mut detected = None;
        for tick in 0..100 {
            assert!(servo.offer_setpoint(setpoint(tick, tick as f64 * 1e-5, 0.01), 0));
            let mut fb = feedback(tick, tick as f64 * 1e-5);
            // Cable 4 stays at 0 mm, drawing the full current.
            fb.displacement[3] = 0.0;
            fb.motor_current[3] = limit;
            let a = servo.step(&fb, 0);
            if let Some(d) = a.detected {
                detected = Some((tick, d));
            }
            if detected.is_some() {
                assert_eq!(a.mode, ServoMode::Fault);
                assert_eq!((a.command.enable[3], a.command.speed_m_s[3]), (0, 0.0));
                assert!(a.command.enable[..CABLES].iter().enumerate().all(|(r, e)| r == 3 || *e == 1));
            }
        }
        let (tick, d) = detected.expect("the stall was detected");
        assert_eq!((d.code, d.cable), (Fault::MotorStall, 3));
        assert!(tick < 40, "detected at tick {tick}");
    }
    /// The DAQ's stop input opens (the body touched something) and its drives read back
    /// off: the servo holds every cable where it was with every drive disabled, reports
    /// no drive fault (the drives are not faulty), and stays so when the input closes.
    #[test]
    fn an_open_emergency_stop_holds_every_cable_disabled_and_is_no_drive_fault() {
        let mut servo = Servo::new(&Config::default(), false);
        for tick in 0..200 {
            assert!(servo.offer_setpoint(setpoint(tick, tick as f64 * 1e-5, 0.01), 0));
            let mut fb = feedback(tick, tick as f64 * 1e-5);
            let stopped = (50..150).contains(&tick);
            if stopped {
                fb.emergency_stop = 1;
                fb.drive_enabled[..CABLES].fill(0);
                fb.displacement[..CABLES].fill(50e-5);
            }
            let a = servo.step(&fb, 0);
            assert_eq!(a.detected, None, "tick {tick}");
            if tick >= 50 {
                assert_eq!(a.mode, ServoMode::Fault, "tick {tick}");
                assert!(a.command.enable[..CABLES].iter().all(|e| *e == 0), "tick {tick}");
                assert!(a.command.speed_m_s[..CABLES].iter().all(|u| *u == 0.0), "tick {tick}");
                assert!(a.status.desired[..CABLES].iter().all(|d| *d == 50e-5), "held where it stopped");
            } else {
                assert_eq!(a.mode, ServoMode::Tracking, "tick {tick}");
            }
        }
    }
}
