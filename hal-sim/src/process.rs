//! The simulated hardware process. It plays the DAQ's sample clock: every tick it
//! samples the encoders, publishes SensorFeedback (and the simulator's truth), then
//! integrates the plant over the tick with the command that answered it. The per-tick
//! logic is [`Daq`]; this moves samples between it and shared memory and keeps the clock.
//!
//! Real time: ticks follow CLOCK_MONOTONIC with absolute sleeps; a command must arrive
//! before the next tick to count as fresh. Lockstep: the next tick starts as soon as the
//! command for this one has arrived, so a run is deterministic and as fast as the
//! machine allows.

use crate::daq::{ArmNews, Daq, ScheduledFault};
use cdhrm_runtime::{Flow, Pacing, Process, Runtime, TickClock};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, Error, Inbox, Outbox, ProcessWatch, Wakeup};
use cdhrm_shared::{ActuatorCommand, Fault, ProcessKind, ProcessState, SensorFeedback, SimTruth};
use std::ops::Range;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// In lockstep, a servo silent this long is treated as absent for that tick.
const LOCKSTEP_COMMAND_TIMEOUT: Duration = Duration::from_secs(2);
/// Tick 0's command may wait longer: the servo holds it back until the planner has
/// planned (it waits up to 60 s), so that the task starts at the same tick in every
/// lockstep run.
const LOCKSTEP_FIRST_COMMAND_TIMEOUT: Duration = Duration::from_secs(65);
/// In lockstep, the tick's feedback is said again after this long without an answer.
const LOCKSTEP_RESEND: Duration = Duration::from_millis(50);

/// What the process is asked to do beyond the config.
#[derive(Debug, Clone, Default)]
pub struct HalSimOptions {
    /// Stop after this many ticks.
    pub ticks: Option<u64>,
    /// Hardware faults to inject.
    pub faults: Vec<ScheduledFault>,
    /// Stall the sample clock at TICK for MS milliseconds (real time only).
    pub clock_stall: Option<(u64, u64)>,
}

/// `--clock-stall TICK+MS`.
pub fn parse_clock_stall(text: &str) -> Result<(u64, u64), String> {
    let bad = || format!("--clock-stall = '{text}': expected TICK+MS, both whole numbers");
    let (tick, ms) = text.split_once('+').ok_or_else(bad)?;
    Ok((tick.parse().map_err(|_| bad())?, ms.parse().map_err(|_| bad())?))
}

/// `--fault KIND:CABLE@TICK`, CABLE counted from 1 (the paper's r); the cable comes back
/// 0-based.
pub fn parse_fault(text: &str) -> Result<ScheduledFault, String> {
    let bad = |why: String| format!("--fault = '{text}': {why}");
    let (kind, rest) = text.split_once(':').ok_or_else(|| bad("expected KIND:CABLE@TICK".into()))?;
    let (cable, tick) = rest.split_once('@').ok_or_else(|| bad("expected KIND:CABLE@TICK".into()))?;
    let kind = kind.parse().map_err(bad)?;
    let cable: usize = cable.parse().map_err(|_| bad(format!("cable '{cable}' is not a number")))?;
    if cable == 0 {
        return Err(bad("cables count from 1".into()));
    }
    let tick = tick.parse().map_err(|_| bad(format!("tick '{tick}' is not a number")))?;
    Ok((kind, cable - 1, tick))
}

pub struct HalSimProcess {
    feedback_out: Outbox<SensorFeedback>,
    truth_out: Outbox<SimTruth>,
    commands: Inbox<ActuatorCommand>,
    daq: Daq,
    cables: usize,
    clock: TickClock,
    stall: Option<Range<u64>>,
    tick_limit: Option<u64>,
    tick: u64,
    /// The commanding servo's process, for the watchdog's expiry: found once (see
    /// [`HalSimProcess::find_servo`]), then followed through its pidfd.
    servo: ProcessWatch,
}

impl HalSimProcess {
    pub fn new(rt: &mut Runtime, options: &HalSimOptions) -> Result<Self, Error> {
        if options.clock_stall.is_some() && rt.pacing.is_lockstep() {
            return Err("--clock-stall: a stalled clock is about wall time; it needs real-time mode".into());
        }
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        let period_ns = (1e9 / config.clock.rate_hz).round() as u64;
        let ticks_of = |ms: u64| (ms as f64 * 1e6 / period_ns as f64).round() as u64;
        let process = Self {
            feedback_out: Outbox::new(node, domain, Topic::SensorFeedback)?,
            truth_out: Outbox::quiet(node, domain, Topic::SimTruth)?,
            commands: Inbox::new(node, domain, Topic::ActuatorCommand)?,
            daq: Daq::new(config, &options.faults)?,
            cables: config.arm.cables(),
            clock: TickClock::start(period_ns),
            stall: options.clock_stall.map(|(at, ms)| at..at + ticks_of(ms)),
            tick_limit: options.ticks,
            tick: 0,
            servo: ProcessWatch::new(domain, &[ProcessKind::Servo.name()], Duration::from_secs(1)),
        };
        info!(
            cables = process.cables,
            rate_hz = config.clock.rate_hz,
            lockstep = rt.pacing.is_lockstep(),
            "hal-sim ready"
        );
        Ok(process)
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

    /// A tick of the stalled board: nothing is sampled or published, the drives run on.
    fn stalled_tick(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        if self.stall.as_ref().is_some_and(|s| s.start == self.tick) {
            warn!(tick = self.tick, "injected sample-clock stall: no samples, outputs held");
        }
        self.clock.skip_tick();
        if self.daq.stalled_tick() {
            report_expiry(rt, self.tick, "during the clock stall")?;
        }
        Ok(())
    }

    /// Lockstep: wait for this tick's command (the next tick starts when it has come),
    /// or give up after the timeout.
    fn lockstep_command(&self, rt: &mut Runtime, fb: &SensorFeedback) -> Result<Option<(ActuatorCommand, u64)>, Error> {
        let timeout = if fb.tick == 0 { LOCKSTEP_FIRST_COMMAND_TIMEOUT } else { LOCKSTEP_COMMAND_TIMEOUT };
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

    /// Real time: a command is applied the moment it arrives (the servo writes the DAQ's
    /// outputs itself), and the tick ends at its deadline either way, kept to the
    /// microsecond whatever the servo does. `found`: the command already taken, with
    /// when. With the command, whether this process itself was descheduled past the tick
    /// (its overrun, not the servo's).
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
}

impl Process for HalSimProcess {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        if self.tick_limit.is_some_and(|limit| self.tick >= limit) {
            return Ok(Flow::Finish);
        }
        let tick = self.tick;
        for (kind, r) in self.daq.inject_due(tick) {
            warn!(tick, cable = r + 1, "injected hardware fault: {kind:?}");
        }
        if self.stall.as_ref().is_some_and(|s| s.contains(&tick)) {
            self.stalled_tick(rt)?;
            self.tick += 1;
            return Ok(Flow::Continue);
        }
        // Sample: encoders now, then publish. The simulator's own physics after it is not
        // on the control path (a real DAQ would not compute it).
        let sampled_ns = monotonic_ns();
        let mut fb = self.daq.sample(tick, sampled_ns);
        fb.published_ns = monotonic_ns();
        self.feedback_out.send(&fb)?;
        let answered = if rt.pacing.is_lockstep() {
            None
        } else {
            // Hand the core to the servo the sample just woke (same SCHED_FIFO priority,
            // same core): it answers before the simulation below runs, and its command
            // is taken (applied from) the moment the yield returns. Left to this
            // process's next sleep, the hand-over sometimes never came on this VM's
            // kernel: traced, hal-sim slept 40 times in 6 ms with the woken servo ready
            // and no context switch, and the watchdog expired (README, "Soak").
            std::thread::yield_now();
            self.take_command(rt, tick)?.map(|cmd| (cmd, monotonic_ns()))
        };
        let (truth, news) = self.daq.simulate(tick, sampled_ns);
        report_news(tick, &news);
        self.truth_out.send(&truth)?;

        let (command, own_overrun) = match rt.pacing {
            Pacing::Lockstep => (self.lockstep_command(rt, &fb)?, false),
            Pacing::RealTime(wakeup) => self.realtime_command(rt, wakeup, answered)?,
        };
        let lockstep = rt.pacing.is_lockstep();
        if command.is_some() {
            self.find_servo();
        }
        let applied = self.daq.apply(command, sampled_ns, lockstep, own_overrun);
        if applied.rearmed {
            info!(tick, "DAQ watchdog re-armed by the servo");
            rt.health.publish(ProcessState::Running, tick)?;
        }
        if applied.expired {
            self.servo.survey();
            let alive = self.servo.alive(ProcessKind::Servo.name());
            report_expiry(rt, tick, if alive { "(servo silent)" } else { "(servo dead)" })?;
        }
        rt.health.sample.cycles += 1;
        self.tick += 1;
        let expired = self.daq.watchdog.expired;
        rt.health.on_cadence(self.tick, || if expired { ProcessState::Fault } else { ProcessState::Running })?;
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.tick
    }

    fn stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        info!(
            ticks = self.tick,
            overruns = rt.health.sample.overruns,
            watchdog_trips = self.daq.watchdog.trips,
            truth_evaluations_per_tick = self.daq.arm.residual_evaluations as f64 / self.tick.max(1) as f64,
            truth_jacobian_refreshes = self.daq.arm.jacobian_refreshes,
            "hal-sim stopped"
        );
        Ok(())
    }
}

/// Log what the arm's solve found.
fn report_news(tick: u64, news: &ArmNews) {
    if let Some(e) = &news.statics_error {
        warn!(tick, "statics: {e}; tensions kept from the last tick");
    }
    if let Some(grasped) = news.grasp_changed {
        info!(tick, "object {}", if grasped { "grasped" } else { "released" });
    }
    for joint in news.unheld_changed.iter().flatten() {
        warn!(tick, joint = joint + 1, "a joint's intact cables can no longer hold it (one would have to push)");
    }
}

/// Log and publish a watchdog expiry; `why` says what starved it.
fn report_expiry(rt: &mut Runtime, tick: u64, why: &str) -> Result<(), Error> {
    warn!(tick, "DAQ watchdog expired {why}: drives disabled, outputs 0 V (latched)");
    rt.health.sample.set_fault(Fault::WatchdogExpired);
    rt.health.publish(ProcessState::Fault, tick)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HardwareFault;

    #[test]
    fn fault_options_parse_and_name_what_is_wrong() {
        assert_eq!(parse_fault("motor-stall:3@1200"), Ok((HardwareFault::MotorStall, 2, 1200)));
        let refused = |text: &str, why: &str| {
            let e = parse_fault(text).expect_err(text);
            assert!(e.contains(text) && e.contains(why), "{text}: {e}");
        };
        refused("motor-stal:3@1200", "motor-stal");
        refused("motor-stall:0@1200", "count from 1");
        refused("motor-stall:x@1200", "'x' is not a number");
        refused("motor-stall:3", "KIND:CABLE@TICK");
        assert_eq!(parse_clock_stall("500+20"), Ok((500, 20)));
        assert!(parse_clock_stall("500-20").unwrap_err().contains("TICK+MS"));
    }
}
