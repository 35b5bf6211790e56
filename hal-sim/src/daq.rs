//! The simulated DAQ's tick, without shared memory: inject the faults that are due,
//! sample the encoders, solve the arm (the simulator's truth), then apply the command
//! that answered the tick (or none) through the watchdog and integrate the plant. The
//! process (`main.rs`) only keeps the clock, waits for commands and moves samples.

use crate::{Arm, HardwareFault, Plant, Watchdog};
pub use cdhrm_hal::Applied;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::{ActuatorCommand, Config, SensorFeedback, SimTruth, MAX_ANGLES, MAX_CABLES};

/// A fault to inject: what, on which cable (0-based), at which tick.
pub use cdhrm_shared::faults::ScheduledFault;
use cdhrm_shared::faults::STAGE_CHANNEL;

/// What the arm's solve found worth saying this tick.
#[derive(Debug, Clone, Default)]
pub struct ArmNews {
    /// The statics failed; the tensions stay those of the last tick.
    pub statics_error: Option<cdhrm_kinematics::StaticsError>,
    /// The gripper took (true) or let go of (false) the object.
    pub grasp_changed: Option<bool>,
    /// The joints whose intact cables can no longer hold them, when that set changed.
    pub unheld_changed: Option<Vec<usize>>,
    /// The body touched an obstacle on this tick (the first touch only: it latches).
    pub contact: Option<Contact>,
}

/// The body's first touch of an obstacle of its world.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    pub tick: u64,
    /// How far into the obstacle the body's surface was, m (>= 0).
    pub depth_m: f64,
    /// The part and the obstacle (`cdhrm_kinematics::clearance::part_name`, an index
    /// into `Config::world_obstacles`), and both named.
    pub part: usize,
    pub obstacle: usize,
    pub text: String,
}

/// The DAQ, its drives and motors, and the arm they pull.
#[derive(Debug)]
pub struct Daq {
    cables: usize,
    /// The arm rides an insertion stage: its drive is the plant's channel after the
    /// cables' (`cables`), read by its own LM10.
    stage: bool,
    dt: f64,
    encoder_resolution_m: f64,
    pub plant: Plant,
    pub arm: Arm,
    pub watchdog: Watchdog,
    broken: Vec<bool>,
    pending_faults: Vec<ScheduledFault>,
    reported_unheld: Vec<usize>,
    /// The gripper's digital output, as last commanded (held through silences).
    gripper_close: bool,
    was_grasped: bool,
    /// The outputs as last written (held until the next command).
    volts: Vec<f64>,
    enabled: Vec<bool>,
    true_positions: Vec<f64>,
    /// The last command applied: its tick, and when (ns).
    last_applied: (u64, u64),
    /// The last tick's cost of the simulator's own physics, ns.
    plant_step_ns: u64,
    arm_update_ns: u64,
    /// This process overran the last tick (reported in the next sample).
    late: bool,
    /// The set values pass the QPID's 16-bit DAC (true) or reach the drives as numbers
    /// (a fieldbus drive's target velocity).
    through_dac: bool,
    /// Slider metres per count of the motors' encoders (none fitted: None), and each
    /// motor's tick, count and speed at the last sample: its speed is the counts' difference
    /// over the ticks between samples.
    motor_count_m: Option<f64>,
    motor_counts: Vec<Option<(u64, i64, f64)>>,
    /// The ESCONs' speed scale as configured (±range V is ± the slider's top speed): the
    /// servo's slider speed in m/s becomes this many volts on the analog output.
    volts_per_m_s: f64,
    /// Every obstacle of the arm's world (the scene's and the plant's) and the body's
    /// radius: the true body is checked against them every tick.
    world: Vec<cdhrm_shared::scene::Obstacle>,
    body_radius_m: f64,
    /// The true body in the world (the arm's frames carried by the stage), reused.
    body: cdhrm_kinematics::Frames,
    /// The first contact: the emergency-stop input opened, every drive held off.
    pub contact: Option<Contact>,
}

/// A fault asked for on a cable (or a stage) the arm does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--fault: {0}")]
pub struct NoSuchCable(pub String);

/// `faults` on the hardware's channels of `config`: a cable's as it is, the stage's
/// ([`cdhrm_shared::faults::STAGE_CHANNEL`]) as the channel after the cables'. A cable
/// the arm does not have, a stage it does not have, or a stage's cable break (it has
/// none) is refused.
pub fn channel_faults(config: &Config, faults: &[ScheduledFault]) -> Result<Vec<ScheduledFault>, NoSuchCable> {
    let cables = config.arm.cables();
    let stage = config.insertion.present;
    faults
        .iter()
        .map(|&(kind, r, at)| match r {
            STAGE_CHANNEL if !stage => Err(NoSuchCable("the stage: this arm has no insertion stage".into())),
            STAGE_CHANNEL if kind == HardwareFault::CableBreak => {
                Err(NoSuchCable("cable-break on the stage: the stage has no cable".into()))
            }
            STAGE_CHANNEL => Ok((kind, cables, at)),
            r if r >= cables => Err(NoSuchCable(format!("cable {} is beyond the arm's {cables}", r + 1))),
            r => Ok((kind, r, at)),
        })
        .collect()
}

impl Daq {
    /// The hardware of `config` at rest, with `faults` to inject; an error names a fault
    /// on a cable the arm does not have.
    pub fn new(config: &Config, faults: &[ScheduledFault]) -> Result<Self, NoSuchCable> {
        let cables = config.arm.cables();
        let faults = channel_faults(config, faults)?;
        let arm = Arm::new(config);
        let stage = config.insertion.present;
        // The stage's drive is one more channel, at `plant.stage_start_m` (0: at its
        // retracted end, as if homed).
        let channels = cables + usize::from(stage);
        let mut plant = Plant::new(&config.hardware, channels).with_encoder_zeros(&arm.encoder_zero_m);
        if stage {
            let margin = cdhrm_shared::insertion::END_STOP_MARGIN_M;
            plant = plant
                .with_end_stops(cables, -margin, config.insertion.travel_m + margin)
                .with_start(cables, config.plant.stage_start_m);
        }
        Ok(Self {
            cables,
            stage,
            // The sample clock's period as the process keeps it, whole nanoseconds.
            dt: config.clock.period_ns() as f64 * 1e-9,
            encoder_resolution_m: config.hardware.encoder_resolution_m,
            plant,
            arm,
            watchdog: Watchdog::new(config.hardware.watchdog_ticks),
            broken: vec![false; cables],
            pending_faults: faults,
            reported_unheld: Vec::new(),
            gripper_close: false,
            was_grasped: false,
            volts: vec![0.0; channels],
            enabled: vec![false; channels],
            true_positions: vec![0.0; cables],
            last_applied: (0, 0),
            plant_step_ns: 0,
            arm_update_ns: 0,
            late: false,
            through_dac: true,
            motor_count_m: config.hardware.motor_count_m(),
            motor_counts: vec![None; cables],
            volts_per_m_s: config.hardware.analog_out_range_v / config.hardware.max_slider_speed_m_s(),
            world: config.world_obstacles(),
            body_radius_m: config.body_radius_m(),
            body: cdhrm_kinematics::Frames::default(),
            contact: None,
        })
    }

    /// Set values that reach the drives as numbers, not through the DAC.
    pub fn with_digital_set_values(mut self) -> Self {
        self.through_dac = false;
        self
    }

    /// Put in force the faults due at `tick`; the ones injected now.
    pub fn inject_due(&mut self, tick: u64) -> Vec<(HardwareFault, usize)> {
        let mut injected = Vec::new();
        let (plant, broken) = (&mut self.plant, &mut self.broken);
        self.pending_faults.retain(|&(kind, r, at)| {
            if tick < at {
                return true;
            }
            plant.inject(r, kind);
            // (A stage's channel, after the cables', has no cable to break: refused.)
            if kind == HardwareFault::CableBreak {
                broken[r] = true;
            }
            injected.push((kind, r));
            false
        });
        injected
    }

    /// The arm's cables (a stage's channel is the one after them).
    pub fn cables(&self) -> usize {
        self.cables
    }

    /// The insertion stage's true position, m (0 without one).
    pub fn stage_m(&self) -> f64 {
        if self.stage {
            self.plant.channels[self.cables].position
        } else {
            0.0
        }
    }

    /// The true body's touch of an obstacle, if it touches one now.
    fn touch(&mut self, tick: u64) -> Option<Contact> {
        if self.world.is_empty() {
            return None;
        }
        self.body.clone_from(&self.arm.frames);
        self.body.translate(&nalgebra::Vector3::new(self.stage_m(), 0.0, 0.0));
        let c = cdhrm_kinematics::clearance::least_clearance(&self.body, self.body_radius_m, &self.world)?;
        (c.metres <= 0.0).then(|| Contact {
            tick,
            depth_m: -c.metres,
            part: c.part,
            obstacle: c.obstacle,
            text: cdhrm_shared::scene::contact_text(c.part, c.obstacle, &self.world),
        })
    }

    /// While the stop chain is open, every output sits at rest: drive disabled, 0 V.
    fn hold_off_if_stopped(&mut self) {
        if self.contact.is_some() {
            self.volts.fill(0.0);
            self.enabled.fill(false);
        }
    }

    /// A tick of a stalled sample clock: nothing is sampled, the drives run on the held
    /// outputs and the watchdog keeps counting. True when it expired on this tick.
    pub fn stalled_tick(&mut self) -> bool {
        let expired = self.watchdog.tick(false);
        self.watchdog.gate(&mut self.volts, &mut self.enabled);
        self.hold_off_if_stopped();
        self.plant.step(&self.volts, &self.enabled, self.dt);
        expired
    }

    /// The encoders and drive read-backs now (`published_ns` is left to the sender).
    pub fn sample(&mut self, tick: u64, sampled_ns: u64) -> SensorFeedback {
        let mut fb = SensorFeedback {
            tick,
            sampled_ns,
            cable_count: self.cables as u32,
            watchdog_expired: u8::from(self.watchdog.expired),
            clock_overrun: u8::from(self.late),
            emergency_stop: u8::from(self.contact.is_some()),
            gripper_closed: u8::from(self.arm.gripper.as_ref().is_some_and(|g| g.closure >= 1.0)),
            ..SensorFeedback::zeroed()
        };
        for r in 0..self.cables {
            let count = self.plant.encoder_count(r);
            let ch = &self.plant.channels[r];
            fb.encoder_counts[r] = count;
            fb.displacement[r] = count as f64 * self.encoder_resolution_m;
            fb.drive_enabled[r] = u8::from(self.enabled[r] && !self.watchdog.expired && !ch.drive_faulted);
            // (An open stop chain has already cleared `enabled`.)
            fb.motor_current[r] = ch.monitored_current;
            self.true_positions[r] = ch.position;
        }
        if self.stage {
            let r = self.cables;
            let ch = &self.plant.channels[r];
            fb.stage = 1;
            fb.stage_count = self.plant.encoder_count(r);
            fb.stage_m = fb.stage_count as f64 * self.encoder_resolution_m;
            fb.stage_enabled = u8::from(self.enabled[r] && !self.watchdog.expired && !ch.drive_faulted);
            fb.stage_current_a = ch.monitored_current;
        }
        if let Some(count_m) = self.motor_count_m {
            fb.drive_speed_read = 1;
            for r in 0..self.cables {
                // The motor turns with its slider (gearhead and screw taken as rigid).
                let count = (self.plant.channels[r].position / count_m).floor() as i64;
                let speed = match self.motor_counts[r] {
                    Some((t, _, speed)) if t == tick => speed,
                    Some((t, before, _)) if t < tick => {
                        (count - before) as f64 * count_m / ((tick - t) as f64 * self.dt)
                    }
                    _ => 0.0,
                };
                fb.drive_speed_m_s[r] = speed;
                self.motor_counts[r] = Some((tick, count, speed));
            }
        }
        fb
    }

    /// The pose the sliders hold and the tensions it takes (applied over this tick), and
    /// the simulator's truth of the tick sampled at `sampled_ns`.
    pub fn simulate(&mut self, tick: u64, sampled_ns: u64) -> (SimTruth, ArmNews) {
        let mut news = ArmNews::default();
        let started = monotonic_ns();
        if let Err(e) = self.arm.update(&self.true_positions, &self.broken, self.gripper_close, self.dt) {
            news.statics_error = Some(e);
        }
        self.arm_update_ns = monotonic_ns() - started;
        let arm = &self.arm;
        self.plant.set_tensions(&arm.tension);
        let grasped = arm.gripper.as_ref().is_some_and(|g| g.grasped);
        if grasped != self.was_grasped {
            news.grasp_changed = Some(grasped);
            self.was_grasped = grasped;
        }
        if arm.unheld_joints != self.reported_unheld {
            news.unheld_changed = Some(arm.unheld_joints.clone());
            self.reported_unheld.clone_from(&arm.unheld_joints);
        }
        if self.contact.is_none() {
            news.contact = self.touch(tick);
            self.contact.clone_from(&news.contact);
        }
        let (cables, arm) = (self.cables, &self.arm);
        let mut truth = SimTruth {
            tick,
            sampled_ns,
            cable_count: cables as u32,
            angle_count: arm.angles.len() as u32,
            displacement: [0.0; MAX_CABLES],
            velocity: [0.0; MAX_CABLES],
            current: [0.0; MAX_CABLES],
            tension: [0.0; MAX_CABLES],
            angles: [0.0; MAX_ANGLES],
            position: [arm.position[0] + self.stage_m(), arm.position[1], arm.position[2]],
            applied_tick: self.last_applied.0,
            applied_ns: self.last_applied.1,
            plant_step_ns: self.plant_step_ns,
            object_position: arm.gripper.as_ref().map_or([0.0; 3], |g| g.object_position.into()),
            object_grasped: u8::from(grasped),
            object_present: u8::from(arm.gripper.is_some()),
            slack_cables: arm.slack_cables as u16,
            _pad: [0; 4],
            arm_side: [0.0; MAX_CABLES],
            compatibility_residual_m: arm.compatibility_residual_m,
            stage_m: self.stage_m(),
        };
        truth.arm_side[..cables].copy_from_slice(&arm.arm_side);
        truth.displacement[..cables].copy_from_slice(&self.true_positions);
        truth.tension[..cables].copy_from_slice(&arm.tension);
        truth.angles[..arm.angles.len()].copy_from_slice(&arm.angles);
        for r in 0..cables {
            truth.velocity[r] = self.plant.slider_speed(r);
            truth.current[r] = self.plant.channels[r].current;
        }
        (truth, news)
    }

    /// End the tick sampled at `sampled_ns` with `command` (and when it arrived, ns), or
    /// none. In real time the outputs held last tick's values until the command came;
    /// `own_overrun` marks a tick this process itself was late for (descheduled), which
    /// gave the servo no chance to answer: it neither counts as missed nor arms the
    /// watchdog.
    pub fn apply(
        &mut self,
        command: Option<(ActuatorCommand, u64)>,
        sampled_ns: u64,
        lockstep: bool,
        own_overrun: bool,
    ) -> Applied {
        let step_started = monotonic_ns();
        let dt = self.dt;
        // A stop chain opened by this tick's pose holds the drives off from its start.
        self.hold_off_if_stopped();
        let held_for = match (command, lockstep) {
            (Some((_, at)), false) => (at.saturating_sub(sampled_ns) as f64 * 1e-9).min(dt),
            _ => 0.0,
        };
        if held_for > 0.0 {
            self.plant.step(&self.volts, &self.enabled, held_for);
        }
        let mut applied = Applied::default();
        let range = self.plant.hw.analog_out_range_v;
        if let Some((cmd, at)) = command {
            self.last_applied = (cmd.tick, at);
            if cmd.rearm != 0 && self.watchdog.expired {
                self.watchdog.rearm();
                applied.rearmed = true;
            }
            self.gripper_close = cmd.gripper != 0;
            for r in 0..self.cables {
                let v = cmd.speed_m_s[r] * self.volts_per_m_s;
                self.volts[r] = if self.through_dac {
                    self.plant.dac(v)
                } else if v.is_finite() {
                    v.clamp(-range, range)
                } else {
                    0.0
                };
                self.enabled[r] = cmd.enable[r] != 0;
            }
            if self.stage {
                let (r, v) = (self.cables, cmd.stage_speed_m_s * self.volts_per_m_s);
                self.volts[r] = match (self.through_dac, v.is_finite()) {
                    (true, _) => self.plant.dac(v),
                    (false, true) => v.clamp(-range, range),
                    (false, false) => 0.0,
                };
                self.enabled[r] = cmd.stage_enable != 0;
            }
        }
        let fresh = command.is_some();
        let excused = own_overrun && !fresh;
        self.late = own_overrun;
        applied.expired = !excused && self.watchdog.tick(fresh);
        applied.latched = self.watchdog.expired;
        self.watchdog.gate(&mut self.volts, &mut self.enabled);
        self.hold_off_if_stopped();
        if held_for < dt {
            self.plant.step(&self.volts, &self.enabled, dt - held_for);
        }
        self.plant_step_ns = monotonic_ns() - step_started + self.arm_update_ns;
        applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command of `volts` at the analog outputs, as the servo says it: a slider speed.
    fn command(tick: u64, config: &Config, volts: f64) -> ActuatorCommand {
        let cables = config.arm.cables();
        let mut cmd = ActuatorCommand { tick, cable_count: cables as u32, ..ActuatorCommand::zeroed() };
        let hw = &config.hardware;
        cmd.speed_m_s[..cables].fill(volts * hw.max_slider_speed_m_s() / hw.analog_out_range_v);
        cmd.enable[..cables].fill(1);
        cmd
    }

    /// One lockstep tick: sample, simulate, apply `cmd`.
    fn tick(daq: &mut Daq, t: u64, cmd: Option<ActuatorCommand>) -> (SensorFeedback, Applied) {
        daq.inject_due(t);
        let fb = daq.sample(t, 0);
        daq.simulate(t, 0);
        (fb, daq.apply(cmd.map(|c| (c, 0)), 0, true, false))
    }

    /// The insertion stage is the drive after the cables': its speed set value moves it
    /// (read by its own LM10), it carries the true tip with it, and it stops dead at its
    /// end stop past its travel.
    #[test]
    fn the_stage_drives_carries_the_tip_and_meets_its_end_stop() {
        let mut config = Config::default();
        config.insertion.present = true;
        config.insertion.travel_m = 0.002;
        let mut daq = Daq::new(&config, &[]).unwrap();
        let straight_tip = config.arm.straight_length();
        let mut cmd = command(0, &config, 0.0);
        (cmd.stage_speed_m_s, cmd.stage_enable) = (0.02, 1);
        let (mut fb, mut truth) = (SensorFeedback::zeroed(), SimTruth::zeroed());
        for t in 0..500 {
            cmd.tick = t;
            fb = tick(&mut daq, t, Some(cmd)).0;
            truth = daq.simulate(t, 0).0;
            if t == 200 {
                // 0.2 s at 20 mm/s, less the speed loop's few ms to get going.
                assert!((fb.stage_m - 0.004).abs() < 2e-4, "{}", fb.stage_m);
                assert_eq!((fb.stage, fb.stage_enabled), (1, 1));
                assert!((truth.position[0] - straight_tip - truth.stage_m).abs() < 1e-9, "the tip rides the stage");
            }
        }
        // 10 mm in 0.5 s: through the end of travel to the stop 5 mm past it, no further.
        let stop = 0.002 + cdhrm_shared::insertion::END_STOP_MARGIN_M;
        assert!((daq.stage_m() - stop).abs() < 1e-12, "{}", daq.stage_m());
        assert!((fb.stage_m - stop).abs() <= config.hardware.encoder_resolution_m);
        assert!(truth.stage_m == daq.stage_m());
        // The cables' drives were told 0 and stayed.
        assert!(fb.displacement[..config.arm.cables()].iter().all(|d| d.abs() < 1e-5));
    }

    /// The true body touching an obstacle of the plant's world opens the stop chain on
    /// that tick: every drive off from then on whatever the commands say, the feedback
    /// saying so, the sliders still; the touch named once, with its part and obstacle.
    #[test]
    fn a_touch_holds_every_drive_off_from_its_tick_on() {
        let mut config = Config::default();
        config.plant.obstacle = vec![cdhrm_shared::scene::Obstacle::Sphere {
            name: "rock".into(),
            centre_m: [0.3, 0.05, 0.0],
            radius_m: 0.02,
        }];
        let mut daq = Daq::new(&config, &[]).unwrap();
        daq.inject_due(0);
        assert_eq!(daq.sample(0, 0).emergency_stop, 0, "not before the pose is known");
        let (_, news) = daq.simulate(0, 0);
        let touch = news.contact.expect("the straight arm's third link is 8.8 mm into the rock");
        assert_eq!((touch.part, touch.obstacle, touch.text.as_str()), (3, 0, "link 3 with obstacle 'rock'"));
        assert!((touch.depth_m - (0.0388 + 0.02 - 0.05)).abs() < 1e-9, "{touch:?}");
        daq.apply(Some((command(0, &config, 1.0), 0)), 0, true, false);
        let start: Vec<f64> = daq.plant.channels.iter().map(|c| c.position).collect();
        for t in 1..20 {
            let fb = daq.sample(t, 0);
            assert_eq!(fb.emergency_stop, 1, "tick {t}");
            assert!(fb.drive_enabled[..15].iter().all(|e| *e == 0), "tick {t}");
            let (_, news) = daq.simulate(t, 0);
            assert!(news.contact.is_none(), "said once");
            daq.apply(Some((command(t, &config, 1.0), 0)), 0, true, false);
        }
        let moved = daq.plant.channels.iter().zip(&start).map(|(c, s)| (c.position - s).abs()).fold(0.0, f64::max);
        assert!(moved < 1e-9, "the sliders moved {moved} m with the drives held off");
        // Without the rock the same commands drive the sliders.
        config.plant.obstacle.clear();
        let mut free = Daq::new(&config, &[]).unwrap();
        for t in 0..20 {
            let (fb, _) = tick(&mut free, t, Some(command(t, &config, 1.0)));
            assert_eq!(fb.emergency_stop, 0);
        }
        assert!(free.plant.channels[0].position.abs() > 1e-5, "{}", free.plant.channels[0].position);
    }

    /// With motor encoders, each sample carries the slider's speed from their counts:
    /// within one count per tick of the slider's true speed, and far finer than the
    /// LM10's difference; without them, none is claimed.
    #[test]
    fn motor_encoders_give_the_sliders_speed_finer_than_the_linear_counts() {
        let mut config = Config::default();
        let mut daq = Daq::new(&config, &[]).unwrap();
        for t in 0..50 {
            let (fb, _) = tick(&mut daq, t, Some(command(t, &config, 0.05)));
            assert_eq!(fb.drive_speed_read, 0, "no motor encoder fitted");
        }
        config.hardware.motor_encoder_lines = 2048;
        let count_m = config.hardware.motor_count_m().unwrap();
        assert!((count_m - 0.004 / (5.8 * 8192.0)).abs() < 1e-15, "{count_m}");
        let mut daq = Daq::new(&config, &[]).unwrap();
        let (mut worst, mut worst_linear, mut before) = (0.0_f64, 0.0_f64, None::<f64>);
        for t in 0..400 {
            let was = daq.true_positions[0];
            let (fb, _) = tick(&mut daq, t, Some(command(t, &config, 0.05)));
            assert_eq!(fb.drive_speed_read, 1);
            // The true speed over the tick that just ended (the sample follows it).
            let true_speed = (daq.true_positions[0] - was) / daq.dt;
            if t > 100 {
                worst = worst.max((fb.drive_speed_m_s[0] - true_speed).abs());
                if let Some(b) = before {
                    worst_linear = worst_linear.max(((fb.displacement[0] - b) / daq.dt - true_speed).abs());
                }
            }
            before = Some(fb.displacement[0]);
        }
        let count_per_tick = count_m / daq.dt;
        assert!(worst <= count_per_tick + 1e-12, "{worst} m/s off, a count per tick is {count_per_tick}");
        assert!(worst_linear > 10.0 * worst, "the LM10's difference {worst_linear}, the motor's {worst}");
    }

    #[test]
    fn commands_drive_the_sliders_and_silence_trips_the_watchdog() {
        let config = Config::default();
        let limit = config.hardware.watchdog_ticks;
        let mut daq = Daq::new(&config, &[]).unwrap();
        for t in 0..200 {
            let (fb, applied) = tick(&mut daq, t, Some(command(t, &config, 1.0)));
            assert!(!applied.expired);
            assert!(fb.drive_enabled[..15].iter().all(|e| *e == u8::from(t > 0)), "tick {t}");
        }
        let moved = daq.sample(200, 0).displacement[0];
        assert!(moved > 1e-4, "a tenth of full speed for 0.2 s: {moved} m");
        // The servo goes silent: the watchdog trips after its limit, drives off, latched.
        let mut expired_at = None;
        for t in 200..200 + 2 * limit {
            let (_, applied) = tick(&mut daq, t, None);
            if applied.expired {
                expired_at = Some(t);
            }
        }
        assert_eq!(expired_at, Some(200 + limit - 1));
        let fb = daq.sample(300, 0);
        assert_eq!(fb.watchdog_expired, 1);
        assert!(fb.drive_enabled[..15].iter().all(|e| *e == 0));
        // A command alone does not re-arm it; one that asks to does.
        let (fb, applied) = tick(&mut daq, 300, Some(command(300, &config, 0.0)));
        assert_eq!((fb.watchdog_expired, applied.rearmed), (1, false));
        let rearm = ActuatorCommand { rearm: 1, ..command(301, &config, 0.0) };
        let (_, applied) = tick(&mut daq, 301, Some(rearm));
        assert!(applied.rearmed);
        assert_eq!(daq.sample(302, 0).watchdog_expired, 0);
    }

    #[test]
    fn an_injected_motor_stall_stops_its_slider_at_its_tick() {
        let config = Config::default();
        let mut daq = Daq::new(&config, &[(HardwareFault::MotorStall, 3, 50)]).unwrap();
        let mut at_stall = 0.0;
        for t in 0..150 {
            if t == 50 {
                at_stall = daq.sample(t, 0).displacement[3];
            }
            tick(&mut daq, t, Some(command(t, &config, 2.0)));
        }
        let fb = daq.sample(150, 0);
        assert!(fb.displacement[0] > 1e-4, "the others move on");
        assert!((fb.displacement[3] - at_stall).abs() <= 1e-6, "{} vs {at_stall}", fb.displacement[3]);
        assert!(fb.motor_current[3].abs() >= 0.99 * config.hardware.drive_current_limit_a);
        let refused = |faults: &[ScheduledFault]| Daq::new(&config, faults).err().map(|e| e.to_string());
        assert_eq!(refused(&[(HardwareFault::MotorStall, 15, 0)]).unwrap(), "--fault: cable 16 is beyond the arm's 15");
        let stage_fault = (HardwareFault::DriveFault, STAGE_CHANNEL, 0);
        assert!(refused(&[stage_fault]).unwrap().contains("no insertion stage"));
        let mut staged = config.clone();
        staged.insertion.present = true;
        let on_the_stage = channel_faults(&staged, &[stage_fault, (HardwareFault::CableBreak, 2, 9)]).unwrap();
        assert_eq!(on_the_stage, vec![(HardwareFault::DriveFault, 15, 0), (HardwareFault::CableBreak, 2, 9)]);
        let no_cable = channel_faults(&staged, &[(HardwareFault::CableBreak, STAGE_CHANNEL, 0)]);
        assert!(no_cable.unwrap_err().to_string().contains("the stage has no cable"));
    }

    #[test]
    fn a_tick_this_process_overran_does_not_count_against_the_servo() {
        let config = Config::default();
        let mut daq = Daq::new(&config, &[]).unwrap();
        tick(&mut daq, 0, Some(command(0, &config, 0.0)));
        for t in 1..100 {
            daq.sample(t, 0);
            assert!(!daq.apply(None, 0, false, true).expired, "excused ticks never trip it");
        }
        assert_eq!(daq.sample(100, 0).clock_overrun, 1, "the overrun is reported");
        let bad = ActuatorCommand { cable_count: 999, ..command(0, &config, 0.0) };
        assert!(!bad.is_well_formed(15));
        let mut nan = command(0, &config, 0.0);
        nan.speed_m_s[2] = f64::NAN;
        assert!(!nan.is_well_formed(15) && command(0, &config, 1.0).is_well_formed(15));
    }
}
