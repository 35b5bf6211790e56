//! The pipeline's hardware process, on any [`Hardware`] backend (`cdhrm-hal-sim` on the
//! simulated DAQ, `cdhrm-hal run` on EtherCAT). It keeps the sample clock: every tick
//! it has the hardware sample every drive, publishes the SensorFeedback, lets the
//! hardware do its off-path work while the servo answers, then writes the answer.
//!
//! Real time: ticks follow CLOCK_MONOTONIC with absolute sleeps, phase-locked to the
//! hardware's own clock where it has one (`Hardware::next_tick_due_ns`); a command must arrive
//! before the next tick to count as fresh, and is applied from the moment it arrived.
//! Lockstep: the next tick starts as soon as the command for this one has arrived, so a
//! run is deterministic and as fast as the machine allows. A backend error (a bus that
//! stopped answering) safe-stops the hardware and ends the process with a failure: the
//! servo sees its feedback stop and holds, the launcher sees the death.

use crate::boundary::{Applied, HalError, Hardware, Sample};
use cdhrm_runtime::{Flow, Pacing, Process, Runtime, TickClock};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, Error, Inbox, Outbox, ProcessWatch, Wakeup};
use cdhrm_shared::{ActuatorCommand, Fault, ProcessKind, ProcessState, SensorFeedback};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// In lockstep, a servo silent this long is treated as absent for that tick.
const LOCKSTEP_COMMAND_TIMEOUT: Duration = Duration::from_secs(2);
/// In lockstep, the tick's feedback is said again after this long without an answer.
const LOCKSTEP_RESEND: Duration = Duration::from_millis(50);

pub struct HardwareProcess<H: Hardware> {
    hardware: H,
    feedback_out: Outbox<SensorFeedback>,
    commands: Inbox<ActuatorCommand>,
    cables: usize,
    clock: TickClock,
    tick_limit: Option<u64>,
    tick: u64,
    /// The sample being taken (written in place by the hardware).
    feedback: SensorFeedback,
    stopped: bool,
    /// The commanding servo's process, for the watchdog's expiry: found once (see
    /// [`HardwareProcess::find_servo`]), then followed through its pidfd.
    servo: ProcessWatch,
    /// The emergency stop's fault has been reported (it is latched: once).
    emergency_stop_reported: bool,
}

impl<H: Hardware> HardwareProcess<H> {
    /// Configure (the hardware checked against the config) and enable, then serve,
    /// for `tick_limit` ticks (None: until told to stop).
    pub fn new(rt: &mut Runtime, mut hardware: H, tick_limit: Option<u64>) -> Result<Self, HalError> {
        hardware.configure()?;
        hardware.enable()?;
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        let period_ns = config.clock.period_ns();
        info!(
            hardware = hardware.name(),
            cables = config.arm.cables(),
            rate_hz = config.clock.rate_hz,
            lockstep = rt.pacing.is_lockstep(),
            "hardware ready"
        );
        Ok(Self {
            feedback_out: Outbox::producing(node, domain, Topic::SensorFeedback)?,
            commands: Inbox::taking(node, domain, Topic::ActuatorCommand, Party::HAL_SIM)?,
            cables: config.arm.cables(),
            clock: TickClock::start(period_ns),
            tick_limit,
            tick: 0,
            feedback: SensorFeedback::zeroed(),
            stopped: false,
            emergency_stop_reported: false,
            servo: ProcessWatch::new(domain, &[ProcessKind::Servo.name()], Duration::from_secs(1)),
            hardware,
        })
    }

    /// Find the servo that commands (a walk of iceoryx2's node directory, at most once a
    /// second until found), so that the watchdog's expiry, on this real-time loop, asks
    /// the servo's pidfd (a poll) whether it died rather than walking the directory then
    /// (thousands of allocations: that first walk, at a servo's death, stepped this
    /// process's private memory by 56-60 KiB for good).
    fn find_servo(&mut self) {
        if !self.servo.all_found() {
            self.servo.survey();
        }
    }

    /// Drain the command queue; the last valid command for `tick`, if any. Malformed
    /// samples (bad count, non-finite set values) are counted and dropped, never applied.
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

    /// Lockstep: wait for this tick's command (the next tick starts when it has come),
    /// or give up after the timeout.
    fn lockstep_command(&self, rt: &mut Runtime, fb: &SensorFeedback) -> Result<Option<(ActuatorCommand, u64)>, Error> {
        let timeout =
            if fb.tick == 0 { cdhrm_shared::lockstep::FIRST_COMMAND_TIMEOUT } else { LOCKSTEP_COMMAND_TIMEOUT };
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(cmd) = self.take_command(rt, fb.tick)? {
                return Ok(Some((cmd, monotonic_ns())));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !keep_running(&rt.node) {
                return Ok(None);
            }
            if left.is_zero() {
                warn!(tick = fb.tick, "lockstep: no command within {timeout:?}");
                return Ok(None);
            }
            if !rt.pacing.await_sample(&self.commands, None, left.min(LOCKSTEP_RESEND))? {
                // A servo that subscribed after this tick's sample never saw it: say it
                // again (same tick, same values) rather than stall.
                self.feedback_out.send(fb)?;
            }
        }
    }

    /// Real time: a command is applied the moment it arrives, and the tick ends at its
    /// deadline either way, kept to the microsecond whatever the servo does. `found`:
    /// the command already taken, with when. With the command, whether this process
    /// itself was descheduled past the tick (its overrun, not the servo's).
    fn realtime_command(
        &mut self,
        rt: &mut Runtime,
        wakeup: Wakeup,
        mut found: Option<(ActuatorCommand, u64)>,
    ) -> Result<(Option<(ActuatorCommand, u64)>, bool), Error> {
        while found.is_none() {
            if let Some(cmd) = self.take_command(rt, self.tick)? {
                found = Some((cmd, monotonic_ns()));
            } else if !self.commands.await_until(wakeup, self.clock.deadline_ns())? || !keep_running(&rt.node) {
                break;
            }
        }
        let own_overrun = self.clock.end_tick();
        if own_overrun {
            rt.health.sample.overruns += 1;
        }
        Ok((found, own_overrun))
    }

    /// The hardware failed: safe stop, say so, end the process.
    fn failed(&mut self, rt: &mut Runtime, e: HalError) -> Result<Flow, Error> {
        error!(tick = self.tick, "{}: {e}; safe stop", self.hardware.name());
        self.hardware.safe_stop();
        self.stopped = true;
        rt.health.publish(ProcessState::Fault, self.tick)?;
        Err(format!("{}: {e}", self.hardware.name()).into())
    }

    /// The emergency-stop chain's opening, said and published once (the drives are
    /// already held off: the hardware did that itself).
    fn report_emergency_stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        if self.emergency_stop_reported {
            return Ok(());
        }
        let Some((fault, detail)) = self.hardware.emergency_stop() else { return Ok(()) };
        error!(tick = self.tick, ?detail, "emergency stop: {fault}; every drive held off (latched)");
        self.emergency_stop_reported = true;
        rt.health.sample.set_fault_about(fault, detail);
        rt.health.publish(ProcessState::Fault, self.tick)
    }

    /// What the command did to the watchdog, said and published.
    fn report(&mut self, rt: &mut Runtime, applied: Applied) -> Result<(), Error> {
        if applied.rearmed {
            info!(tick = self.tick, "command watchdog re-armed by the servo");
            rt.health.publish(ProcessState::Running, self.tick)?;
        }
        if applied.expired {
            self.servo.survey();
            let why = if self.servo.alive(ProcessKind::Servo.name()) { "(servo silent)" } else { "(servo dead)" };
            report_expiry(rt, self.tick, why)?;
        }
        Ok(())
    }
}

impl<H: Hardware> Process for HardwareProcess<H> {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        if self.tick_limit.is_some_and(|limit| self.tick >= limit) {
            return Ok(Flow::Finish);
        }
        let tick = self.tick;
        let sampled_ns = monotonic_ns();
        let mut fb = self.feedback;
        match self.hardware.sample(tick, sampled_ns, &mut fb) {
            Ok(Sample::Taken) => {}
            Ok(Sample::Stalled { expired }) => {
                // Nothing sampled or published; the drives run on their held values.
                self.clock.skip_tick();
                if expired {
                    report_expiry(rt, tick, "during the clock stall")?;
                }
                self.tick += 1;
                return Ok(Flow::Continue);
            }
            Err(e) => return self.failed(rt, e),
        }
        if let (Pacing::RealTime(_), Some(due)) = (rt.pacing, self.hardware.next_tick_due_ns()) {
            self.clock.follow(due);
        }
        fb.published_ns = monotonic_ns();
        self.feedback_out.send(&fb)?;
        let answered = if rt.pacing.is_lockstep() {
            None
        } else {
            // Hand the core to the servo the sample just woke (same SCHED_FIFO priority,
            // same core): it answers before the off-path work below runs, and its
            // command is taken (applied from) the moment the yield returns. Left to this
            // process's next sleep, the hand-over sometimes never came on this VM's
            // kernel: traced, hal-sim slept 40 times in 6 ms with the woken servo ready
            // and no context switch, and the watchdog expired (docs: "Soak").
            std::thread::yield_now();
            self.take_command(rt, tick)?.map(|cmd| (cmd, monotonic_ns()))
        };
        if let Err(e) = self.hardware.meanwhile(tick, sampled_ns) {
            return self.failed(rt, e);
        }
        self.report_emergency_stop(rt)?;
        let (command, own_overrun) = match rt.pacing {
            Pacing::Lockstep => (self.lockstep_command(rt, &fb)?, false),
            Pacing::RealTime(wakeup) => self.realtime_command(rt, wakeup, answered)?,
        };
        if command.is_some() {
            self.find_servo();
        }
        let lockstep = rt.pacing.is_lockstep();
        let applied =
            match self.hardware.apply(command.as_ref().map(|(c, at)| (c, *at)), sampled_ns, lockstep, own_overrun) {
                Ok(applied) => applied,
                Err(e) => return self.failed(rt, e),
            };
        self.report(rt, applied)?;
        rt.health.sample.cycles += 1;
        self.tick += 1;
        let held_off = applied.latched || self.emergency_stop_reported;
        rt.health.on_cadence(self.tick, || if held_off { ProcessState::Fault } else { ProcessState::Running })?;
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.tick
    }

    fn stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        if !self.stopped {
            if let Err(e) = self.hardware.disable() {
                warn!("{}: disabling: {e}; safe stop", self.hardware.name());
                self.hardware.safe_stop();
            }
        }
        info!(
            ticks = self.tick,
            overruns = rt.health.sample.overruns,
            hardware = self.hardware.name(),
            "hardware stopped"
        );
        Ok(())
    }
}

/// Log and publish a command watchdog expiry; `why` says what starved it.
fn report_expiry(rt: &mut Runtime, tick: u64, why: &str) -> Result<(), Error> {
    warn!(tick, "command watchdog expired {why}: drives disabled, outputs at rest (latched)");
    rt.health.sample.set_fault(Fault::WatchdogExpired);
    rt.health.publish(ProcessState::Fault, tick)
}
