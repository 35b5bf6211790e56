//! The arm's drives on EtherCAT as a [`Hardware`]: cable r is the drive at bus position
//! `ethercat.bus_positions[r]`, and an insertion stage's drive is the one after the
//! cables' (drive 3N), as in the servo; the servo's slider speed becomes the drive's target
//! velocity (CSV) or a target position integrated from it (CSP), in the drive's units
//! and direction; its enable, the CiA 402 controlword that steps the drive towards
//! operation enabled or back to switched on. Feedback: position actual (the slider's
//! encoder) in metres, the current, and "enabled" only in operation enabled. The
//! master's own command watchdog disables every drive when the servo goes silent
//! (latched until a command re-arms it, which also resets drives in Fault); the
//! drives' SM watchdog stops them if the master itself goes silent.

use super::{check_bus, DriveInputs, DriveOutputs, EthercatError, Exchange, Master, GRIPPER_OUTPUT};
use crate::boundary::{Applied, HalError, Hardware, Sample, Watchdog};
use crate::cia402::{controlword, homing, next_controlword, DriveState};
use cdhrm_shared::config::DriveMode;
use cdhrm_shared::{ActuatorCommand, Config, SensorFeedback};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Homing backs off the stage's limit switch at this share of the speed it found it at.
const ZERO_SEARCH_SHARE: f64 = 0.01;

pub struct EthercatArm {
    master: Master,
    config: Config,
    /// Arm the drives' SM watchdog at the first cycle (not in lockstep: the master waits
    /// for its servo as long as that takes).
    sm_watchdog: bool,
    armed: bool,
    cables: usize,
    /// The insertion stage's drive is drive `cables`.
    stage: bool,
    /// Bus position of each drive.
    position_of: Vec<usize>,
    direction: Vec<f64>,
    units_per_m_s: f64,
    counts_per_m: f64,
    dt: f64,
    watchdog: Watchdog,
    outputs: Vec<DriveOutputs>,
    inputs: Vec<DriveInputs>,
    /// CSP: the target position each drive is driven to, counts.
    targets: Vec<f64>,
    wkc_errors_in_a_row: u32,
    reported_faults: Vec<u16>,
    /// When the drives' clock says the next cycle starts (see `next_tick_due_ns`).
    next_cycle_ns: Option<u64>,
    /// Where on the drives' clock the frames passed, for the log at the end.
    phase: PhaseHistogram,
}

/// The master's phase after the drives' SYNC0 over a run, in 1 % bins of the period:
/// a fixed array, so that a cycle allocates nothing.
#[derive(Debug, Clone)]
pub struct PhaseHistogram {
    period_ns: u64,
    bins: [u64; 100],
}

impl PhaseHistogram {
    pub fn new(period_ns: u64) -> Self {
        Self { period_ns: period_ns.max(1), bins: [0; 100] }
    }

    pub fn record(&mut self, after_sync0: Duration) {
        let bin = (after_sync0.as_nanos() as u64 % self.period_ns) * 100 / self.period_ns;
        self.bins[bin as usize] += 1;
    }

    /// The phase below which a fraction `q` of the frames passed (its bin's middle), µs.
    pub fn quantile_us(&self, q: f64) -> f64 {
        let total: u64 = self.bins.iter().sum();
        let wanted = (q * total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        let bin = self.bins.iter().position(|&n| {
            seen += n;
            seen >= wanted
        });
        bin.map_or(0.0, |b| (b as f64 + 0.5) * self.period_ns as f64 / 100.0 / 1e3)
    }
}

impl EthercatArm {
    pub fn new(master: Master, config: &Config, sm_watchdog: bool) -> Self {
        let (ec, hw) = (&config.ethercat, &config.hardware);
        let (cables, drives) = (config.arm.cables(), config.drives());
        Self {
            master,
            sm_watchdog,
            armed: false,
            cables,
            stage: config.insertion.present,
            position_of: (0..drives).map(|r| usize::from(ec.bus_position(r))).collect(),
            direction: (0..drives).map(|r| ec.direction(r)).collect(),
            units_per_m_s: ec.velocity_units_per_m_s(hw),
            counts_per_m: ec.counts_per_m(hw),
            dt: config.clock.period_s(),
            watchdog: Watchdog::new(hw.watchdog_ticks),
            outputs: vec![DriveOutputs::default(); drives],
            inputs: vec![DriveInputs::default(); drives],
            targets: vec![0.0; drives],
            wkc_errors_in_a_row: 0,
            reported_faults: vec![0; drives],
            next_cycle_ns: None,
            phase: PhaseHistogram::new(config.clock.period_ns()),
            config: config.clone(),
        }
    }

    fn exchange(&mut self) -> Result<Exchange, EthercatError> {
        let exchange = self.master.exchange(&self.outputs)?;
        if exchange.working_counter == exchange.expected_working_counter {
            self.wkc_errors_in_a_row = 0;
        } else {
            self.wkc_errors_in_a_row += 1;
            warn!(
                working_counter = exchange.working_counter,
                expected = exchange.expected_working_counter,
                in_a_row = self.wkc_errors_in_a_row,
                "EtherCAT working-counter error: some drive did not answer the process data"
            );
            let limit = self.config.ethercat.wkc_errors_in_a_row;
            if self.wkc_errors_in_a_row >= limit {
                let left = self.which_drives_left();
                return Err(EthercatError::State(format!(
                    "{} working-counter errors in a row (ethercat.wkc_errors_in_a_row = {limit}): last {} of {}; {left}",
                    self.wkc_errors_in_a_row, exchange.working_counter, exchange.expected_working_counter,
                )));
            }
            // The inputs of a frame that some drive missed are not trusted: the last
            // good ones stand for this cycle.
            return Ok(exchange);
        }
        self.inputs.clear();
        self.inputs.extend_from_slice(self.master.inputs());
        Ok(exchange)
    }

    /// What drive `r` moves: "cable 3", or "the insertion stage".
    fn drive_name(&self, r: usize) -> String {
        cdhrm_shared::faults::channel_name(r, self.cables)
    }

    /// Which drives the short working counter is about, each with its cable.
    fn which_drives_left(&mut self) -> String {
        let left = self.master.drives_out_of_op();
        if left.is_empty() {
            return "every drive still in OP (frames lost on the wire?)".into();
        }
        let named: Vec<String> = left
            .iter()
            .map(|d| {
                let drive = self.position_of.iter().position(|&p| p == usize::from(d.position));
                let cable = drive.map_or("no cable".into(), |r| self.drive_name(r));
                format!("the drive at bus position {} ({cable}) in {}, AL status code {}", d.position, d.state, d.code)
            })
            .collect();
        named.join("; ")
    }

    /// Outputs for drive `r` (a cable's, or the stage's) from the servo's command.
    fn drive_outputs(&mut self, r: usize, speed_m_s: f64, enable: bool, reset: bool) {
        let p = self.position_of[r];
        let state = DriveState::of(self.inputs[p].statusword);
        let mut word = next_controlword(state, enable, reset);
        // A fault reset is an edge: after one cycle of it, the bit drops again.
        if word == controlword::FAULT_RESET && self.outputs[p].controlword == controlword::FAULT_RESET {
            word = controlword::DISABLE_VOLTAGE;
        }
        let out = &mut self.outputs[p];
        out.controlword = word;
        let moving = enable && state == DriveState::OperationEnabled;
        let speed = if moving && speed_m_s.is_finite() { speed_m_s } else { 0.0 };
        out.target_velocity = (speed * self.direction[r] * self.units_per_m_s).round() as i32;
        if !moving {
            self.targets[p] = f64::from(self.inputs[p].position);
        } else {
            self.targets[p] += speed * self.direction[r] * self.counts_per_m * self.dt;
        }
        out.target_position = self.targets[p].round() as i32;
        if self.config.ethercat.mode == DriveMode::Csp {
            out.target_velocity = 0;
        }
    }

    /// The stage's drive homed on its limit switch at the stage's retracted end, the
    /// cables' drives switched on and still meanwhile: CiA 402 homing mode (method 17 on
    /// the negative limit, 18 on the positive where the drive is mounted reversed), out
    /// at `insertion.homing_speed_m_s`, back off the switch at a hundredth of it (the
    /// edge found to 0.2 µm a cycle at the defaults, under the LM10's count); its
    /// position reads 0 at the switch's edge. Then back to the cyclic mode, switched on.
    /// Refused, naming the drive, if it faults, reports a homing error, or has not homed
    /// within the time to cross its whole travel.
    fn home_stage(&mut self) -> Result<(), HalError> {
        let (r, dt, paced) = (self.cables, self.dt, self.sm_watchdog);
        let p = self.position_of[r];
        let speed = self.config.insertion.homing_speed_m_s;
        let method = if self.direction[r] > 0.0 { homing::ON_NEGATIVE_LIMIT } else { homing::ON_POSITIVE_LIMIT };
        let units = |v: f64| (v * self.units_per_m_s).round() as u32;
        let (search, zero) = (units(speed), units(ZERO_SEARCH_SHARE * speed));
        let m = &mut self.master;
        m.sdo_write_in_op(p, 0x6098, 0, method, "0x6098 (homing method)")?;
        m.sdo_write_in_op(p, 0x6099, 1, search, "0x6099:01 (homing speed to the switch)")?;
        m.sdo_write_in_op(p, 0x6099, 2, zero, "0x6099:02 (homing speed off the switch)")?;
        m.sdo_write_in_op(p, 0x607C, 0, 0i32, "0x607C (home offset)")?;
        m.sdo_write_in_op(p, 0x6060, 0, homing::MODE, "0x6060 (modes of operation: homing)")?;
        let drive = format!("the insertion stage's drive (bus position {p})");
        // Out over the whole travel and its end stop's margin, back off over that margin.
        let margin = cdhrm_shared::insertion::END_STOP_MARGIN_M;
        let out_and_back = (self.config.insertion.travel_m + margin) / speed + margin / (ZERO_SEARCH_SHARE * speed);
        let cycles = ((out_and_back + 1.0) / dt).ceil() as u64;
        let (start, mut before_home) = (self.inputs[p].position, self.inputs[p].position);
        let mut running = false;
        for _ in 0..cycles {
            let (status, position) = (self.inputs[p].statusword, self.inputs[p].position);
            let state = DriveState::of(status);
            if state == DriveState::Fault || (running && status & homing::ERROR != 0) {
                let code = self.inputs[p].error_code;
                return Err(format!("homing {drive}: {state:?}, error code {code:#06x}").into());
            }
            let attained =
                status & (homing::ATTAINED | homing::TARGET_REACHED) == homing::ATTAINED | homing::TARGET_REACHED;
            if running && attained {
                self.outputs[p].controlword = controlword::SWITCH_ON;
                self.exchange()?;
                let mode = if self.config.ethercat.mode == DriveMode::Csp { 8u8 } else { 9 };
                self.master.sdo_write_in_op(p, 0x6060, 0, mode, "0x6060 (modes of operation)")?;
                let out_m = f64::from(start - before_home) * self.direction[r] / self.counts_per_m;
                info!(out_m, "{drive} homed on its limit switch at the stage's retracted end");
                return Ok(());
            }
            // Homing has begun once the drive in operation says it is not attained.
            running |= state == DriveState::OperationEnabled && status & homing::ATTAINED == 0;
            before_home = position;
            self.outputs[p].controlword = match state {
                DriveState::OperationEnabled => controlword::HOMING_START,
                other => next_controlword(other, true, false),
            };
            self.exchange()?;
            if paced {
                std::thread::sleep(Duration::from_secs_f64(dt));
            }
        }
        Err(format!("homing {drive}: not homed within {:.1} s", cycles as f64 * dt).into())
    }

    /// The last good inputs as the tick's sample.
    fn feedback(&mut self, tick: u64, sampled_ns: u64) -> SensorFeedback {
        let mut fb = SensorFeedback {
            tick,
            sampled_ns,
            cable_count: self.cables as u32,
            watchdog_expired: u8::from(self.watchdog.expired),
            // The drive's velocity actual value (0x606C) is worth the servo's Kd where it
            // comes from a motor encoder; from the EC-max 30's Hall sensors alone it is
            // coarser than the LM10's own differences.
            drive_speed_read: u8::from(self.config.hardware.motor_encoder_lines > 0),
            ..SensorFeedback::zeroed()
        };
        for r in 0..self.position_of.len() {
            let p = self.position_of[r];
            let i = &self.inputs[p];
            let counts = (f64::from(i.position) * self.direction[r]) as i64;
            let state = DriveState::of(i.statusword);
            let enabled = u8::from(state == DriveState::OperationEnabled && !self.watchdog.expired);
            let current_a = f64::from(i.current_ma) * 1e-3 * self.direction[r];
            if r < self.cables {
                fb.encoder_counts[r] = counts;
                fb.displacement[r] = counts as f64 / self.counts_per_m;
                fb.drive_enabled[r] = enabled;
                fb.motor_current[r] = current_a;
                fb.drive_speed_m_s[r] = f64::from(i.velocity) * self.direction[r] / self.units_per_m_s;
            } else {
                fb.stage = 1;
                fb.stage_count = counts;
                fb.stage_m = counts as f64 / self.counts_per_m;
                fb.stage_enabled = enabled;
                fb.stage_current_a = current_a;
            }
            if i.error_code != 0 && i.error_code != self.reported_faults[p] {
                warn!(
                    tick,
                    drive = %self.drive_name(r),
                    position = p,
                    error_code = format_args!("{:#06x}", i.error_code),
                    ?state,
                    "drive fault"
                );
            }
            self.reported_faults[p] = i.error_code;
        }
        fb
    }
}

impl Hardware for EthercatArm {
    fn configure(&mut self) -> Result<(), HalError> {
        let found = self.master.scan()?;
        check_bus(&found, &self.config.ethercat, self.cables, self.stage)?;
        info!(drives = found.len(), interface = self.master.interface(), "the bus matches the config");
        Ok(())
    }

    fn enable(&mut self) -> Result<(), HalError> {
        let (ec, hw) = (&self.config.ethercat, &self.config.hardware);
        self.master.start(ec, self.config.clock.rate_hz, ec.current_limit_a(hw))?;
        // Every drive to switched on (powered, no torque): from there one cycle of the
        // servo's enable puts it in operation.
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            self.exchange()?;
            if self.inputs.iter().all(|i| DriveState::of(i.statusword) == DriveState::SwitchedOn) {
                if self.stage {
                    self.home_stage()?;
                }
                for (p, t) in self.targets.iter_mut().enumerate() {
                    *t = f64::from(self.inputs[p].position);
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                let states: Vec<String> = self
                    .inputs
                    .iter()
                    .enumerate()
                    .filter(|(_, i)| DriveState::of(i.statusword) != DriveState::SwitchedOn)
                    .map(|(p, i)| format!("{p}: {:?} (error code {:#06x})", DriveState::of(i.statusword), i.error_code))
                    .collect();
                return Err(format!("drives not switched on within 2 s: {}", states.join(", ")).into());
            }
            for (out, i) in self.outputs.iter_mut().zip(&self.inputs) {
                out.controlword = next_controlword(DriveState::of(i.statusword), false, true);
            }
            std::thread::sleep(Duration::from_secs_f64(self.dt));
        }
    }

    /// One process-data frame: the outputs the last command set out, every drive's
    /// inputs in. The drives' SM watchdogs are armed with the first (see
    /// [`Master::arm_sm_watchdogs`]).
    fn sample(&mut self, tick: u64, sampled_ns: u64, fb: &mut SensorFeedback) -> Result<Sample, HalError> {
        if self.sm_watchdog && !self.armed {
            self.master.arm_sm_watchdogs(&self.outputs, self.config.ethercat.sm_watchdog_ms)?;
            self.armed = true;
        }
        let exchange = self.exchange()?;
        self.next_cycle_ns = Some(exchange.next_cycle_due_ns);
        self.phase.record(exchange.after_sync0);
        *fb = self.feedback(tick, sampled_ns);
        Ok(Sample::Taken)
    }

    /// The drives act on SYNC0 and the cycle is meant half a period after it
    /// (`Master::start`'s SYNC0 shift), so that jitter either way does not take a
    /// frame across a SYNC0: the tick follows the drives' clock.
    fn next_tick_due_ns(&self) -> Option<u64> {
        self.next_cycle_ns
    }

    /// The servo's answer into every drive's outputs, sent with the next frame.
    fn apply(
        &mut self,
        command: Option<(&ActuatorCommand, u64)>,
        _sampled_ns: u64,
        _lockstep: bool,
        _own_overrun: bool,
    ) -> Result<Applied, HalError> {
        let command = command.map(|(c, _)| c);
        let mut applied = Applied { expired: self.watchdog.tick(command.is_some()), ..Applied::default() };
        let rearm = command.is_some_and(|c| c.rearm != 0);
        if rearm && self.watchdog.expired {
            self.watchdog.rearm();
            applied.rearmed = true;
            info!("drives in Fault reset by the re-arming command");
        }
        let expired = self.watchdog.expired;
        applied.latched = expired;
        for r in 0..self.position_of.len() {
            let (speed, enable) = match command {
                Some(c) if !expired && r == self.cables => (c.stage_speed_m_s, c.stage_enable != 0),
                Some(c) if !expired => (c.speed_m_s[r], c.enable[r] != 0),
                // No answer this tick: hold the last set values (the watchdog counts).
                None if !expired => {
                    let p = self.position_of[r];
                    let held = f64::from(self.outputs[p].target_velocity) / self.direction[r] / self.units_per_m_s;
                    (held, self.outputs[p].controlword == controlword::ENABLE_OPERATION)
                }
                _ => (0.0, false),
            };
            self.drive_outputs(r, speed, enable, rearm);
        }
        let gripper = command.map_or(self.outputs[self.position_of[0]].digital_outputs != 0, |c| c.gripper != 0);
        self.outputs[self.position_of[0]].digital_outputs = if gripper { GRIPPER_OUTPUT } else { 0 };
        Ok(applied)
    }

    fn disable(&mut self) -> Result<(), HalError> {
        for out in &mut self.outputs {
            out.controlword = controlword::SWITCH_ON;
            out.target_velocity = 0;
        }
        for _ in 0..3 {
            self.exchange()?;
            std::thread::sleep(Duration::from_secs_f64(self.dt));
        }
        self.master.stop()?;
        let p = |q| self.phase.quantile_us(q);
        info!(
            p1_us = p(0.01),
            p50_us = p(0.5),
            p99_us = p(0.99),
            period_us = self.dt * 1e6,
            "the frames passed the drives' clock this long after SYNC0 (aimed at half a period)"
        );
        Ok(())
    }

    fn safe_stop(&mut self) {
        for out in &mut self.outputs {
            out.controlword = controlword::QUICK_STOP;
            out.target_velocity = 0;
        }
        for _ in 0..3 {
            if let Err(e) = self.master.exchange(&self.outputs) {
                warn!("safe stop: the quick stop did not reach the drives ({e}); their SM watchdog stops them");
                break;
            }
        }
        if let Err(e) = self.master.stop() {
            warn!("safe stop: the bus did not go back to INIT ({e})");
        }
    }

    fn name(&self) -> String {
        format!("ethercat:{}", self.master.interface())
    }
}
