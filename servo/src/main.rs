//! `cdhrm-servo`: woken by each SensorFeedback tick, answers with the ActuatorCommand for
//! that tick (one PID per cable) and publishes its status. The per-tick logic (setpoint
//! selection, hold, bumpless resume, fault latch) is `cdhrm_servo::Servo`; this loop
//! waits, moves samples and reports.
//!
//! Safety contract: feedback stale -> stop commanding (the DAQ watchdog takes over); the
//! rest is `cdhrm_servo::node`'s.

use cdhrm_servo::Servo;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::process::{HealthReporter, RunArgs};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Error, Inbox, Outbox, Wakeup, SPIN_LEAD};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Config, Fault, ProcessKind, ProcessState, SensorFeedback, ServoMode, ServoStatus,
};
use clap::Parser;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

#[derive(Parser)]
#[command(name = "cdhrm-servo", version, about = "3N-channel PID cable servo (eq. 8)")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Re-arm an expired DAQ watchdog: this servo was started to take over after one
    /// (the launcher passes it only once hal-sim has confirmed the expiry).
    #[arg(long)]
    rearm: bool,
    #[arg(long)]
    rt_priority: Option<i32>,
    #[arg(long)]
    cpu: Option<usize>,
}

/// Feedback silent this long (real time) means the hardware is gone: stop commanding.
const FEEDBACK_STALE: Duration = Duration::from_millis(20);
const LOCKSTEP_FEEDBACK_WAIT: Duration = Duration::from_secs(5);
/// In lockstep, how long the clock may stand at tick 0 for the planner's first setpoint.
/// Planning (board placement, the whole-trajectory check) takes seconds on a loaded
/// machine: were the clock to run on meanwhile, the arm would idle a wall-clock-dependent
/// number of ticks before the task and two runs of one task would differ.
const LOCKSTEP_START_TIMEOUT: Duration = Duration::from_secs(60);
/// In lockstep, poll this long for the next tick before blocking on its event.
const LOCKSTEP_SPIN: Duration = Duration::from_micros(50);
const HEALTH_EVERY_TICKS: u64 = 100;

fn main() -> ExitCode {
    let args = Args::parse();
    cdhrm_shared::process::run_process(ProcessKind::Servo.name(), &args.run, args.rt_priority, args.cpu, |config| {
        run(&args, config)
    })
}

fn run(args: &Args, config: &Config) -> Result<(), Error> {
    let domain = &args.run.domain;
    let node = node(domain, ProcessKind::Servo.name())?;
    let feedback_in = Inbox::<SensorFeedback>::new(&node, domain, Topic::SensorFeedback)?;
    let setpoint_in = Inbox::<CableSetpoint>::new(&node, domain, Topic::CableSetpoint)?;
    let command_out = Outbox::<ActuatorCommand>::new(&node, domain, Topic::ActuatorCommand)?;
    let status_out = Outbox::<ServoStatus>::quiet(&node, domain, Topic::ServoStatus)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::Servo)?;

    let cables = config.arm.cables();
    let mut servo = Servo::new(config, args.rearm);
    let period_ns = (config.clock.period_s() * 1e9).round() as u64;
    let mut last_sampled_ns: Option<u64> = None;
    let mut last_feedback = Instant::now();
    let mut last_answered: Option<u64> = None;
    let mut stale_reported = false;
    let setpoint_timeout = Duration::from_millis(config.servo.lockstep_setpoint_timeout_ms);
    let drain = |servo: &mut Servo, rejected: &mut u64| -> Result<(), Error> {
        while let Some(sp) = setpoint_in.try_recv()? {
            if !servo.offer_setpoint(sp, monotonic_ns()) {
                *rejected += 1;
            }
        }
        Ok(())
    };

    health.publish(ProcessState::Ready, 0)?;
    info!(cables, lockstep = args.run.lockstep, "servo ready");
    while keep_running(&node) {
        if args.run.lockstep {
            feedback_in.spin_wait(LOCKSTEP_SPIN, LOCKSTEP_FEEDBACK_WAIT)?;
        } else {
            if let (Wakeup::Spin, Some(sampled)) = (args.run.wakeup, last_sampled_ns) {
                // The next sample is due a period after the last: sleep until just before.
                let due = sampled + period_ns;
                cdhrm_shared::clock::sleep_until(due.saturating_sub(SPIN_LEAD.as_nanos() as u64));
            }
            feedback_in.await_sample(args.run.wakeup, FEEDBACK_STALE)?;
        }
        let mut newest: Option<SensorFeedback> = None;
        while let Some(fb) = feedback_in.try_recv()? {
            if !fb.is_well_formed(cables) {
                health.sample.rejected += 1;
            } else if last_answered.is_none_or(|t| fb.tick > t) && newest.is_none_or(|n| fb.tick > n.tick) {
                newest = Some(fb);
            }
            // Else a repeat of a tick already answered (the lockstep clock says a tick
            // again when nobody answered it in time): each tick gets one command.
        }
        let Some(fb) = newest else {
            if last_feedback.elapsed() >= FEEDBACK_STALE && !stale_reported {
                // The hardware stopped talking: stop commanding, let its watchdog act.
                // Its node's liveness tells a dead hal-sim from a stalled one.
                stale_reported = true;
                if cdhrm_shared::transport::process_alive(domain, ProcessKind::HalSim.name()) {
                    warn!("feedback stale for {:?} (hal-sim alive, stalled): not commanding", last_feedback.elapsed());
                    health.sample.set_fault(Fault::FeedbackStale);
                } else {
                    error!("hal-sim is dead (its node is gone): not commanding");
                    health.sample.set_fault(Fault::NeighbourDead);
                }
                health.publish(ProcessState::Degraded, 0)?;
            }
            continue;
        };
        let received_ns = monotonic_ns();
        last_sampled_ns = Some(fb.sampled_ns);
        last_feedback = Instant::now();
        stale_reported = false;
        let tick = fb.tick;
        last_answered = Some(tick);

        drain(&mut servo, &mut health.sample.rejected)?;
        if args.run.lockstep {
            // Deterministic: once a stream runs, wait for the setpoint of this very tick;
            // before any stream, wait for the planner's first setpoint (it starts the
            // stream from the tick it sees). Never stall the clock past the timeout.
            let streaming = servo.setpoints.streaming();
            let ready = |s: &Servo| if streaming { s.setpoints.has_reached(tick) } else { s.setpoints.streaming() };
            let timeout = if tick == 0 && !streaming { LOCKSTEP_START_TIMEOUT } else { setpoint_timeout };
            let deadline = Instant::now() + timeout;
            while !ready(&servo) && Instant::now() < deadline && keep_running(&node) {
                setpoint_in.wait(deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(100)))?;
                drain(&mut servo, &mut health.sample.rejected)?;
            }
            if streaming && !ready(&servo) && keep_running(&node) {
                warn!(tick, "lockstep: no setpoint for this tick within {timeout:?}: holding (the run is no longer deterministic)");
            }
        }

        let mut answer = servo.step(&fb, received_ns);
        if let Some(d) = answer.detected {
            error!(tick, cable = d.cable + 1, "{} on cable {}: safe stop, every cable held", d.code, d.cable + 1);
            health.sample.set_fault(d.code);
            health.sample.fault_cable = d.cable as u32;
            health.publish(ProcessState::Fault, tick)?;
        }
        if answer.holding_in_stream && health.sample.fault() != Some(Fault::SetpointHold) {
            warn!(tick, "setpoint stale or missing: holding measured cable positions");
            health.sample.set_fault(Fault::SetpointHold);
        }
        answer.command.servo_published_ns = monotonic_ns();
        answer.status.servo_published_ns = answer.command.servo_published_ns;
        command_out.send(&answer.command)?;
        status_out.send(&answer.status)?;
        health.sample.cycles += 1;
        if tick % HEALTH_EVERY_TICKS == 0 {
            let state = match answer.mode {
                ServoMode::Fault => ProcessState::Fault,
                ServoMode::Holding => ProcessState::Degraded,
                _ => ProcessState::Running,
            };
            health.publish(state, tick)?;
        }
    }
    health.publish(ProcessState::Stopping, 0)?;
    info!(cycles = health.sample.cycles, rejected = health.sample.rejected, "servo stopped");
    Ok(())
}
