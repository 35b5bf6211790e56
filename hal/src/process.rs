//! The pipeline's hardware process on a [`Hardware`] backend (`cdhrm-hal run`): each
//! tick one cycle (the servo's last command out, the tick's sample in), the sample
//! published, then the servo's answer awaited: in lockstep until it comes, in real
//! time until the tick's deadline on the process's clock. A backend error (a bus that
//! stopped answering) safe-stops the hardware and ends the process with a failure: the
//! servo sees its feedback stop and holds, the launcher sees the death.

use crate::boundary::{HalError, Hardware};
use cdhrm_runtime::{Flow, Pacing, Process, Runtime, TickClock};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, Error, Inbox, Outbox};
use cdhrm_shared::{ActuatorCommand, ProcessState, SensorFeedback};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// In lockstep, a servo silent this long is treated as absent for that tick (as the
/// DAQ's); tick 0's may take longer (the servo waits for the planner).
const LOCKSTEP_COMMAND_TIMEOUT: Duration = Duration::from_secs(2);
const LOCKSTEP_FIRST_COMMAND_TIMEOUT: Duration = Duration::from_secs(65);
const LOCKSTEP_RESEND: Duration = Duration::from_millis(50);

pub struct HardwareProcess<H: Hardware> {
    hardware: H,
    feedback_out: Outbox<SensorFeedback>,
    commands: Inbox<ActuatorCommand>,
    cables: usize,
    clock: TickClock,
    tick: u64,
    pending: Option<ActuatorCommand>,
    stopped: bool,
}

impl<H: Hardware> HardwareProcess<H> {
    /// Configure (the hardware checked against the config) and enable, then serve.
    pub fn new(rt: &mut Runtime, mut hardware: H) -> Result<Self, HalError> {
        hardware.configure()?;
        hardware.enable()?;
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        let period_ns = (1e9 / config.clock.rate_hz).round() as u64;
        info!(
            hardware = hardware.name(),
            cables = config.arm.cables(),
            lockstep = rt.pacing.is_lockstep(),
            "hardware ready"
        );
        Ok(Self {
            feedback_out: Outbox::new(node, domain, Topic::SensorFeedback)?,
            commands: Inbox::new(node, domain, Topic::ActuatorCommand)?,
            cables: config.arm.cables(),
            clock: TickClock::start(period_ns),
            tick: 0,
            pending: None,
            stopped: false,
            hardware,
        })
    }

    /// The newest well-formed command for `tick`, if any (malformed ones counted).
    fn take_command(&self, rt: &mut Runtime, tick: u64) -> Result<Option<ActuatorCommand>, Error> {
        let mut found = None;
        while let Some(cmd) = self.commands.try_recv()? {
            if !cmd.is_well_formed(self.cables) {
                rt.health.sample.rejected += 1;
            } else if cmd.tick == tick {
                found = Some(cmd);
            }
        }
        Ok(found)
    }

    fn await_command(&mut self, rt: &mut Runtime, fb: &SensorFeedback) -> Result<Option<ActuatorCommand>, Error> {
        match rt.pacing {
            Pacing::Lockstep => {
                let timeout = if fb.tick == 0 { LOCKSTEP_FIRST_COMMAND_TIMEOUT } else { LOCKSTEP_COMMAND_TIMEOUT };
                let deadline = Instant::now() + timeout;
                loop {
                    if let Some(cmd) = self.take_command(rt, fb.tick)? {
                        return Ok(Some(cmd));
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || !keep_running(&rt.node) {
                        return Ok(None);
                    }
                    if !rt.pacing.await_sample(&self.commands, None, left.min(LOCKSTEP_RESEND))? {
                        self.feedback_out.send(fb)?;
                    }
                }
            }
            Pacing::RealTime(wakeup) => {
                let mut found = None;
                while found.is_none() {
                    found = self.take_command(rt, fb.tick)?;
                    if found.is_none()
                        && (!self.commands.await_until(wakeup, self.clock.deadline_ns())? || !keep_running(&rt.node))
                    {
                        break;
                    }
                }
                if self.clock.end_tick() {
                    rt.health.sample.overruns += 1;
                }
                Ok(found)
            }
        }
    }
}

impl<H: Hardware> Process for HardwareProcess<H> {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        let command = self.pending.take();
        let mut fb = match self.hardware.cycle(self.tick, command.as_ref()) {
            Ok(fb) => fb,
            Err(e) => {
                error!(tick = self.tick, "{}: {e}; safe stop", self.hardware.name());
                self.hardware.safe_stop();
                self.stopped = true;
                rt.health.publish(ProcessState::Fault, self.tick)?;
                return Err(format!("{}: {e}", self.hardware.name()).into());
            }
        };
        fb.published_ns = cdhrm_shared::clock::monotonic_ns();
        self.feedback_out.send(&fb)?;
        self.pending = self.await_command(rt, &fb)?;
        if self.pending.is_none() && rt.pacing.is_lockstep() && keep_running(&rt.node) {
            warn!(tick = self.tick, "lockstep: no command within its timeout");
        }
        rt.health.sample.cycles += 1;
        self.tick += 1;
        let expired = fb.watchdog_expired != 0;
        rt.health.on_cadence(self.tick, || if expired { ProcessState::Fault } else { ProcessState::Running })?;
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.tick
    }

    fn stop(&mut self, _rt: &mut Runtime) -> Result<(), Error> {
        if !self.stopped {
            if let Err(e) = self.hardware.disable() {
                warn!("{}: disabling: {e}; safe stop", self.hardware.name());
                self.hardware.safe_stop();
            }
        }
        info!(ticks = self.tick, hardware = self.hardware.name(), "hardware stopped");
        Ok(())
    }
}
