//! The servo process: woken by each SensorFeedback tick, it answers with the
//! ActuatorCommand for that tick and publishes its status. The per-tick logic is
//! [`Servo`]; this moves samples between it and shared memory, waits as the runtime's
//! pacing says, and reports.
//!
//! Safety contract: feedback stale -> stop commanding (the DAQ watchdog takes over); the
//! rest is `crate::node`'s.

use crate::Servo;
use cdhrm_runtime::{Flow, Process, Runtime};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, process_alive, Error, Inbox, Outbox};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Fault, FaultDetail, LinkStatus, ProcessKind, ProcessState, SensorFeedback,
    ServoMode, ServoStatus,
};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// In lockstep the clock is this process's own answer: feedback waits are long.
const LOCKSTEP_FEEDBACK_WAIT: Duration = Duration::from_secs(5);

/// The operator's host silent this long, link up: a cut or a stall (its bridge's status
/// comes every 50 ms, the planner's stream at every tick).
const LINK_SILENCE_MS: f64 = 100.0;

pub struct ServoProcess {
    feedback_in: Inbox<SensorFeedback>,
    setpoint_in: Inbox<CableSetpoint>,
    command_out: Outbox<ActuatorCommand>,
    status_out: Outbox<ServoStatus>,
    servo: Servo,
    cables: usize,
    period_ns: u64,
    setpoint_timeout: Duration,
    /// Real time: feedback silent this long means the hardware is gone (`servo.feedback_stale_ticks`).
    feedback_stale: Duration,
    last_sampled_ns: Option<u64>,
    last_feedback: Instant,
    last_answered: Option<u64>,
    stale_reported: bool,
    /// The link to the operator's host, when the planner is across one (`cdhrm-bridge`):
    /// read only when the stream stops, to say why.
    link_in: Inbox<LinkStatus>,
    link: Option<LinkStatus>,
}

impl ServoProcess {
    /// Open the servo's ports; `rearm`: this servo takes over after a watchdog expiry.
    pub fn new(rt: &mut Runtime, rearm: bool) -> Result<Self, Error> {
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        let process = Self {
            feedback_in: Inbox::taking(node, domain, Topic::SensorFeedback, Party::SERVO)?,
            setpoint_in: Inbox::taking(node, domain, Topic::CableSetpoint, Party::SERVO)?,
            command_out: Outbox::producing(node, domain, Topic::ActuatorCommand)?,
            status_out: Outbox::producing(node, domain, Topic::ServoStatus)?,
            servo: Servo::new(config, rearm),
            cables: config.arm.cables(),
            period_ns: config.clock.period_ns(),
            setpoint_timeout: Duration::from_millis(config.servo.lockstep_setpoint_timeout_ms),
            feedback_stale: Duration::from_nanos(config.servo.feedback_stale_ticks * config.clock.period_ns()),
            last_sampled_ns: None,
            last_feedback: Instant::now(),
            last_answered: None,
            stale_reported: false,
            link_in: Inbox::taking(node, domain, Topic::Link, Party::SERVO)?,
            link: None,
        };
        info!(cables = process.cables, lockstep = rt.pacing.is_lockstep(), "servo ready");
        Ok(process)
    }

    /// Take every pending setpoint into the stream (rejects counted).
    fn drain_setpoints(&mut self, rejected: &mut u64) -> Result<(), Error> {
        while let Some(sp) = self.setpoint_in.try_recv()? {
            if !self.servo.offer_setpoint(sp, monotonic_ns()) {
                *rejected += 1;
            }
        }
        Ok(())
    }

    /// The newest well-formed feedback of a tick not yet answered. Each tick gets one
    /// command: a repeat (the lockstep clock says a tick again when nobody answered it
    /// in time) is dropped.
    fn newest_feedback(&mut self, rejected: &mut u64) -> Result<Option<SensorFeedback>, Error> {
        let mut newest: Option<SensorFeedback> = None;
        while let Some(fb) = self.feedback_in.try_recv()? {
            if !fb.is_well_formed(self.cables) {
                *rejected += 1;
            } else if self.last_answered.is_none_or(|t| fb.tick > t) && newest.is_none_or(|n| fb.tick > n.tick) {
                newest = Some(fb);
            }
        }
        Ok(newest)
    }

    /// No feedback: once it has been silent `servo.feedback_stale_ticks` periods, stop commanding and let the
    /// watchdog act, saying whether hal-sim is dead (its node gone) or stalled.
    fn on_silence(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        if self.last_feedback.elapsed() < self.feedback_stale || self.stale_reported {
            return Ok(());
        }
        self.stale_reported = true;
        if process_alive(&rt.domain, ProcessKind::HalSim.name()) {
            warn!("feedback stale for {:?} (hal-sim alive, stalled): not commanding", self.last_feedback.elapsed());
            rt.health.sample.set_fault(Fault::FeedbackStale);
        } else {
            error!("hal-sim is dead (its node is gone): not commanding");
            rt.health.sample.set_fault(Fault::NeighbourDead);
        }
        rt.health.publish(ProcessState::Degraded, 0)
    }

    /// Why the stream stopped, as far as this host can tell: the solver dead here, or,
    /// across the link (its bridge's LinkStatus), the link down, the operator's host
    /// silent while the link is still up by its lease (a cut shorter than the lease), or
    /// the planner dead there.
    fn why_no_setpoints(&mut self, rt: &Runtime) -> Result<String, Error> {
        if !process_alive(&rt.domain, ProcessKind::Kinematics.name()) {
            return Ok("the solver (kinematics) is dead".into());
        }
        while let Some(status) = self.link_in.try_recv()? {
            self.link = Some(status);
        }
        let Some(link) = self.link else { return Ok("the solver is alive: the stream is late".into()) };
        let silent_ms = monotonic_ns().saturating_sub(link.last_received_ns) as f64 * 1e-6;
        Ok(if link.link_up == 0 {
            "the link to the operator's host is down".into()
        } else if !link.remote_alive(ProcessKind::Planner) {
            "the planner, across the link, is dead".into()
        } else if silent_ms > LINK_SILENCE_MS {
            format!(
                "nothing from the operator's host for {silent_ms:.0} ms: the link is cut or stalled, up by its lease"
            )
        } else {
            "the stream is late: the link is up and the planner alive".into()
        })
    }

    /// Lockstep is deterministic: once a stream runs, wait for the setpoint of this very
    /// tick; before any stream, wait for the planner's first setpoint (it starts the
    /// stream from the tick it sees). Never stall the clock past the timeout.
    fn await_lockstep_setpoint(&mut self, rt: &mut Runtime, tick: u64) -> Result<(), Error> {
        let streaming = self.servo.setpoints.streaming();
        let ready = |s: &Servo| if streaming { s.setpoints.has_reached(tick) } else { s.setpoints.streaming() };
        let timeout =
            if tick == 0 && !streaming { cdhrm_shared::lockstep::START_TIMEOUT } else { self.setpoint_timeout };
        let deadline = Instant::now() + timeout;
        while !ready(&self.servo) && Instant::now() < deadline && keep_running(&rt.node) {
            // A solver restarted meanwhile joins the stream at this servo's reference:
            // its status history must reach it while the clock stands.
            self.status_out.update_connections()?;
            self.setpoint_in.wait(deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(20)))?;
            self.drain_setpoints(&mut rt.health.sample.rejected)?;
        }
        if streaming && !ready(&self.servo) && keep_running(&rt.node) {
            warn!(
                tick,
                "lockstep: no setpoint for this tick within {timeout:?}: holding (the run is no longer deterministic)"
            );
        }
        Ok(())
    }
}

impl Process for ServoProcess {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        let wait = if rt.pacing.is_lockstep() { LOCKSTEP_FEEDBACK_WAIT } else { self.feedback_stale };
        let due_ns = self.last_sampled_ns.map(|sampled| sampled + self.period_ns);
        rt.pacing.await_sample(&self.feedback_in, due_ns, wait)?;
        let Some(fb) = self.newest_feedback(&mut rt.health.sample.rejected)? else {
            self.on_silence(rt)?;
            return Ok(Flow::Continue);
        };
        let received_ns = monotonic_ns();
        self.last_sampled_ns = Some(fb.sampled_ns);
        self.last_feedback = Instant::now();
        self.stale_reported = false;
        self.last_answered = Some(fb.tick);

        self.drain_setpoints(&mut rt.health.sample.rejected)?;
        if rt.pacing.is_lockstep() {
            self.await_lockstep_setpoint(rt, fb.tick)?;
        }
        let mut answer = self.servo.step(&fb, received_ns);
        if let Some(d) = answer.detected {
            error!(
                tick = fb.tick,
                cable = d.cable + 1,
                "{} on cable {}: safe stop, every cable held",
                d.code,
                d.cable + 1
            );
            rt.health.sample.set_fault_about(d.code, FaultDetail::Cable(d.cable));
            rt.health.publish(ProcessState::Fault, fb.tick)?;
        }
        if answer.holding_in_stream && rt.health.sample.fault() != Some(Fault::SetpointHold) {
            let why = self.why_no_setpoints(rt)?;
            warn!(tick = fb.tick, "setpoint stale or missing ({why}): holding measured cable positions");
            rt.health.sample.set_fault(Fault::SetpointHold);
        }
        answer.command.servo_published_ns = monotonic_ns();
        answer.status.servo_published_ns = answer.command.servo_published_ns;
        self.command_out.send(&answer.command)?;
        self.status_out.send(&answer.status)?;
        rt.health.sample.cycles += 1;
        rt.health.on_cadence(fb.tick, || match answer.mode {
            ServoMode::Fault => ProcessState::Fault,
            ServoMode::Holding => ProcessState::Degraded,
            _ => ProcessState::Running,
        })?;
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        self.last_answered.unwrap_or(0)
    }

    fn stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        info!(cycles = rt.health.sample.cycles, rejected = rt.health.sample.rejected, "servo stopped");
        Ok(())
    }
}
