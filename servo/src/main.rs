//! `cdhrm-servo`: woken by each SensorFeedback tick, answers with the ActuatorCommand for
//! that tick (one PID per cable) and publishes its status.
//!
//! Safety contract: feedback stale -> stop commanding (the DAQ watchdog takes over);
//! setpoint stale, invalid or missing -> hold the cable positions measured when it went
//! missing. A servo starts (or restarts) from the measured positions, and whenever
//! tracking resumes after a hold the reference closes its gap to the stream at no more
//! than `servo.resume_speed_m_s` (bumpless transfer).

use cdhrm_servo::{FaultMonitor, Pid};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::process::{HealthReporter, RunArgs};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Error, Inbox, Outbox, Wakeup, SPIN_LEAD};
use cdhrm_shared::{
    fault, ActiveCount, ActuatorCommand, CableSetpoint, Config, ProcessKind, ProcessState, SensorFeedback, ServoMode,
    ServoStatus, MAX_CABLES,
};
use clap::Parser;
use std::collections::VecDeque;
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

/// A setpoint displacement beyond this is not a cable the slider can reach, m.
const MAX_DISPLACEMENT_M: f64 = 0.2;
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

struct Setpoints {
    /// Accepted setpoints with the time each was taken from shared memory, ns.
    queue: VecDeque<(CableSetpoint, u64)>,
    newest_tick: Option<u64>,
    first_tick: Option<u64>,
    ended: Option<CableSetpoint>,
}

impl Setpoints {
    /// Take in every pending setpoint; malformed or out-of-order ones are rejected.
    fn drain(&mut self, inbox: &Inbox<CableSetpoint>, cables: usize, rejected: &mut u64) -> Result<(), Error> {
        while let Some(sp) = inbox.try_recv()? {
            let taken_ns = monotonic_ns();
            let valid = sp.count_is_valid()
                && sp.cable_count as usize == cables
                && sp.displacement[..cables].iter().chain(&sp.rate[..cables]).all(|v| v.is_finite())
                && sp.displacement[..cables].iter().all(|v| v.abs() <= MAX_DISPLACEMENT_M)
                && self.newest_tick.is_none_or(|t| sp.tick > t);
            if !valid {
                *rejected += 1;
                continue;
            }
            self.newest_tick = Some(sp.tick);
            self.first_tick.get_or_insert(sp.tick);
            if sp.last != 0 {
                self.ended = Some(sp);
            }
            self.queue.push_back((sp, taken_ns));
        }
        Ok(())
    }

    /// The setpoint for `tick`: exact if present, else the latest older one within
    /// `stale` ticks, else the final one once the stream has ended.
    /// With it, when it was taken from shared memory.
    fn select(&mut self, tick: u64, stale: u64) -> Option<(CableSetpoint, u64)> {
        while self.queue.len() > 1 && self.queue[1].0.tick <= tick {
            self.queue.pop_front();
        }
        match self.queue.front() {
            Some((sp, taken)) if sp.tick == tick => Some((*sp, *taken)),
            Some((sp, taken)) if sp.tick < tick && (tick - sp.tick <= stale || sp.last != 0) => {
                // Between ticks of a late stream: hold its position, not its speed.
                let mut held = *sp;
                held.rate = [0.0; MAX_CABLES];
                Some((held, *taken))
            }
            _ => None,
        }
    }

    fn has_reached(&self, tick: u64) -> bool {
        self.ended.is_some() || self.newest_tick.is_some_and(|t| t >= tick)
    }
}

/// Bumpless transfer: the offset between the held positions and the stream at the tick
/// tracking resumed, closed at no more than the resume speed (so however far the stream
/// moved on during a hold or an outage, the arm joins it gently).
struct Resume {
    offset: [f64; MAX_CABLES],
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

fn run(args: &Args, config: &Config) -> Result<(), Error> {
    let domain = &args.run.domain;
    let node = node(domain, ProcessKind::Servo.name())?;
    let feedback_in = Inbox::<SensorFeedback>::new(&node, domain, Topic::SensorFeedback)?;
    let setpoint_in = Inbox::<CableSetpoint>::new(&node, domain, Topic::CableSetpoint)?;
    let command_out = Outbox::<ActuatorCommand>::new(&node, domain, Topic::ActuatorCommand)?;
    let status_out = Outbox::<ServoStatus>::quiet(&node, domain, Topic::ServoStatus)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::Servo)?;

    let cables = config.arm.cables();
    let dt = config.clock.period_s();
    let max_speed = config.hardware.max_slider_speed_m_s();
    let volts_per_m_s = config.hardware.analog_out_range_v / max_speed;
    let mut pid = Pid::new(&config.servo, max_speed, dt, cables);
    let mut setpoints = Setpoints { queue: VecDeque::new(), newest_tick: None, first_tick: None, ended: None };
    let mut hold: Option<[f64; MAX_CABLES]> = None;
    let mut resume: Option<Resume> = None;
    let mut started = false;
    let mut gripper_close = false;
    let mut last_sampled_ns: Option<u64> = None;
    let period_ns = (config.clock.period_s() * 1e9).round() as u64;
    let resume_step = config.servo.resume_speed_m_s * dt;
    let mut monitor = FaultMonitor::new(config);
    let mut last_command = [0.0; MAX_CABLES];
    // Whether our commands have been enabling the drives for a couple of ticks (the
    // read-back of a drive lags its enable by a tick).
    let mut enabled_ticks = 0u32;
    // A detected hardware fault: latched, with every cable held where it was.
    let mut hardware_fault: Option<(cdhrm_servo::Detected, [f64; MAX_CABLES])> = None;
    let mut last_feedback = Instant::now();
    let mut last_answered: Option<u64> = None;
    let mut stale_reported = false;
    let setpoint_timeout = Duration::from_millis(config.servo.lockstep_setpoint_timeout_ms);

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
            if !fb.count_is_valid()
                || fb.cable_count as usize != cables
                || fb.displacement[..cables].iter().any(|d| !d.is_finite())
            {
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
                    health.sample.last_fault = fault::FEEDBACK_STALE;
                } else {
                    error!("hal-sim is dead (its node is gone): not commanding");
                    health.sample.last_fault = fault::NEIGHBOUR_DEAD;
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

        setpoints.drain(&setpoint_in, cables, &mut health.sample.rejected)?;
        if args.run.lockstep {
            // Deterministic: once a stream runs, wait for the setpoint of this very tick;
            // before any stream, wait for the planner's first setpoint (it starts the
            // stream from the tick it sees). Never stall the clock past the timeout.
            let streaming = setpoints.newest_tick.is_some();
            let ready = |s: &Setpoints| if streaming { s.has_reached(tick) } else { s.newest_tick.is_some() };
            let timeout = if tick == 0 && !streaming { LOCKSTEP_START_TIMEOUT } else { setpoint_timeout };
            let deadline = Instant::now() + timeout;
            while !ready(&setpoints) && Instant::now() < deadline && keep_running(&node) {
                setpoint_in.wait(deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(100)))?;
                setpoints.drain(&setpoint_in, cables, &mut health.sample.rejected)?;
            }
            if streaming && !ready(&setpoints) && keep_running(&node) {
                warn!(tick, "lockstep: no setpoint for this tick within {timeout:?}: holding (the run is no longer deterministic)");
            }
        }
        let selected = setpoints.select(tick, config.servo.setpoint_stale_ticks);
        let chosen = selected.map(|(sp, _)| sp);
        // The gripper follows the stream; a hold or a fault keeps it as it is (an object
        // held is never dropped because a setpoint is late).
        if let (Some(sp), None) = (&chosen, &hardware_fault) {
            gripper_close = sp.gripper != 0;
        }

        let measured = &fb.displacement[..cables];
        if !started {
            // Starting (or restarted): the reference begins where the arm is, and a
            // stream already running is joined through the resume blend.
            let mut here = [0.0; MAX_CABLES];
            here[..cables].copy_from_slice(measured);
            hold = Some(here);
            started = true;
        }
        let drives_commanded_on = enabled_ticks >= 2;
        if hardware_fault.is_none() {
            let found = monitor.check(
                tick,
                measured,
                &fb.drive_enabled[..cables],
                &fb.motor_current[..cables],
                &last_command[..cables],
                drives_commanded_on,
                fb.watchdog_expired != 0,
            );
            if let Some(d) = found {
                error!(
                    tick,
                    cable = d.cable + 1,
                    "{} on cable {}: safe stop, every cable held",
                    fault::name(d.code),
                    d.cable + 1
                );
                let mut held = [0.0; MAX_CABLES];
                held[..cables].copy_from_slice(measured);
                hardware_fault = Some((d, held));
                health.sample.last_fault = d.code;
                health.sample.fault_cable = d.cable as u32;
                health.publish(ProcessState::Fault, tick)?;
            }
        }
        let (mode, desired, rate) = match (&hardware_fault, &chosen) {
            (Some((_, held)), _) => (ServoMode::Fault, *held, [0.0; MAX_CABLES]),
            (None, chosen) => match chosen {
                Some(sp) => {
                    if let Some(held) = hold.take() {
                        let mut offset = [0.0; MAX_CABLES];
                        for r in 0..cables {
                            offset[r] = held[r] - sp.displacement[r];
                        }
                        resume = Some(Resume { offset });
                    }
                    let (mut desired, mut rate) = (sp.displacement, sp.rate);
                    if let Some(blend) = &mut resume {
                        if blend.apply(resume_step, dt, &mut desired[..cables], &mut rate[..cables]) {
                            resume = None;
                        }
                    }
                    (ServoMode::Tracking, desired, rate)
                }
                None => {
                    if hold.is_none() {
                        pid.reset_integrals();
                    }
                    let held = *hold.get_or_insert_with(|| {
                        let mut h = [0.0; MAX_CABLES];
                        h[..cables].copy_from_slice(measured);
                        h
                    });
                    let streaming = setpoints.first_tick.is_some_and(|first| tick > first);
                    if streaming && health.sample.last_fault != fault::SETPOINT_HOLD {
                        warn!(tick, "setpoint stale or missing: holding measured cable positions");
                        health.sample.last_fault = fault::SETPOINT_HOLD;
                    }
                    (ServoMode::Holding, held, [0.0; MAX_CABLES])
                }
            },
        };

        let mut command = ActuatorCommand {
            tick,
            sampled_ns: fb.sampled_ns,
            servo_received_ns: received_ns,
            servo_published_ns: 0,
            cable_count: cables as u32,
            rearm: u8::from(args.rearm && fb.watchdog_expired != 0),
            gripper: u8::from(gripper_close),
            _pad: [0; 2],
            set_value_v: [0.0; MAX_CABLES],
            enable: [0; MAX_CABLES],
        };
        let mut status = ServoStatus {
            tick,
            sampled_ns: fb.sampled_ns,
            servo_published_ns: 0,
            setpoint_planner_published_ns: chosen.map_or(0, |s| s.planner_published_ns),
            setpoint_kinematics_published_ns: chosen.map_or(0, |s| s.kinematics_published_ns),
            setpoint_received_ns: selected.map_or(0, |(_, taken)| taken),
            cable_count: cables as u32,
            mode: mode as u8,
            _pad: [0; 3],
            desired: [0.0; MAX_CABLES],
            measured: [0.0; MAX_CABLES],
            error: [0.0; MAX_CABLES],
            command: [0.0; MAX_CABLES],
        };
        for r in 0..cables {
            let mut u = pid.update(r, tick, desired[r], rate[r], measured[r]);
            // The faulty channel's drive is disabled, its set value 0: it must not fight.
            let disabled = hardware_fault.is_some_and(|(d, _)| d.cable == r);
            if disabled {
                u = 0.0;
            }
            last_command[r] = u;
            command.set_value_v[r] = u * volts_per_m_s;
            command.enable[r] = u8::from(!disabled);
            status.desired[r] = desired[r];
            status.measured[r] = measured[r];
            status.error[r] = desired[r] - measured[r];
            status.command[r] = u;
        }
        command.servo_published_ns = monotonic_ns();
        status.servo_published_ns = command.servo_published_ns;
        command_out.send(&command)?;
        status_out.send(&status)?;
        enabled_ticks = enabled_ticks.saturating_add(1);
        health.sample.cycles += 1;
        if tick % HEALTH_EVERY_TICKS == 0 {
            let state = match mode {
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
