//! `cdhrm-hal-sim`: the simulated hardware process. It plays the DAQ's sample clock:
//! every tick it samples the encoders, publishes SensorFeedback (and the simulator's
//! truth), then integrates the plant over the tick with the command that answered it.
//!
//! Real time: ticks follow CLOCK_MONOTONIC with absolute sleeps; a command must arrive
//! before the next tick to count as fresh. Lockstep: the next tick starts as soon as the
//! command for this one has arrived, so a run is deterministic and as fast as the
//! machine allows.

use cdhrm_hal_sim::{Arm, HardwareFault, Plant, Watchdog};
use cdhrm_shared::clock::{monotonic_ns, sleep_until};
use cdhrm_shared::process::{HealthReporter, RunArgs};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Inbox, Outbox};
use cdhrm_shared::{
    ActiveCount, ActuatorCommand, ProcessKind, ProcessState, SensorFeedback, SimTruth, MAX_ANGLES, MAX_CABLES,
};
use clap::Parser;
use std::process::ExitCode;
use std::time::Duration;
use tracing::{info, warn};

#[derive(Parser)]
#[command(name = "cdhrm-hal-sim", version, about = "Simulated QPID DAQ, ESCON drives, motors and LM10 encoders")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Stop after this many ticks (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    ticks: Option<u64>,
    /// Try SCHED_FIFO at this priority (real-time mode).
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Pin to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Inject a hardware fault: KIND:CABLE@TICK, KIND one of encoder-stuck,
    /// encoder-jump, motor-stall, drive-fault, cable-break; CABLE 1..=3N (the paper's r).
    /// Repeatable.
    #[arg(long, value_parser = parse_fault)]
    fault: Vec<(HardwareFault, usize, u64)>,
    /// Stall the DAQ's sample clock: TICK+MS, no samples for MS milliseconds from TICK
    /// while the drives keep running on their last set values (real-time mode only).
    #[arg(long, value_parser = parse_clock_stall)]
    clock_stall: Option<(u64, u64)>,
}

fn parse_clock_stall(text: &str) -> Result<(u64, u64), String> {
    let bad = || format!("--clock-stall = '{text}': expected TICK+MS, both whole numbers");
    let (tick, ms) = text.split_once('+').ok_or_else(bad)?;
    Ok((tick.parse().map_err(|_| bad())?, ms.parse().map_err(|_| bad())?))
}

fn parse_fault(text: &str) -> Result<(HardwareFault, usize, u64), String> {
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

/// In lockstep, a servo silent this long is treated as absent for that tick.
const LOCKSTEP_COMMAND_TIMEOUT: Duration = Duration::from_secs(2);
/// Tick 0's command may wait longer: the servo holds it back until the planner has
/// planned (it waits up to 60 s), so that the task starts at the same tick in every
/// lockstep run.
const LOCKSTEP_FIRST_COMMAND_TIMEOUT: Duration = Duration::from_secs(65);
const LOCKSTEP_RESEND: Duration = Duration::from_millis(50);
/// In lockstep, poll this long for the servo's answer before blocking on its event.
const LOCKSTEP_SPIN: Duration = Duration::from_micros(50);
const HEALTH_EVERY_TICKS: u64 = 100;

fn main() -> ExitCode {
    let args = Args::parse();
    cdhrm_shared::process::run_process(ProcessKind::HalSim.name(), &args.run, args.rt_priority, args.cpu, |config| {
        run(&args, config)
    })
}

fn run(args: &Args, config: &cdhrm_shared::Config) -> Result<(), cdhrm_shared::transport::Error> {
    let domain = &args.run.domain;
    let node = node(domain, ProcessKind::HalSim.name())?;
    let feedback_out = Outbox::<SensorFeedback>::new(&node, domain, Topic::SensorFeedback)?;
    let truth_out = Outbox::<SimTruth>::quiet(&node, domain, Topic::SimTruth)?;
    let commands = Inbox::<ActuatorCommand>::new(&node, domain, Topic::ActuatorCommand)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::HalSim)?;

    let cables = config.arm.cables();
    if let Some((_, r, _)) = args.fault.iter().find(|(_, r, _)| *r >= cables) {
        return Err(format!("--fault: cable {} is beyond the arm's {cables}", r + 1).into());
    }
    if args.clock_stall.is_some() && args.run.lockstep {
        return Err("--clock-stall: a stalled clock is about wall time; it needs real-time mode".into());
    }
    let mut pending_faults = args.fault.clone();
    let mut plant = Plant::new(&config.hardware, cables);
    let mut arm = Arm::new(config);
    let mut broken = vec![false; cables];
    let mut reported_unheld = Vec::new();
    // The gripper's digital output, as last commanded (held through silences).
    let mut gripper_close = false;
    let mut was_grasped = false;
    let mut watchdog = Watchdog::new(config.hardware.watchdog_ticks);
    let period_ns = (1e9 / config.clock.rate_hz).round() as u64;
    let dt = period_ns as f64 * 1e-9;
    let mut volts = vec![0.0; cables];
    let mut enabled = vec![false; cables];
    let mut true_positions = vec![0.0; cables];

    health.publish(ProcessState::Ready, 0)?;
    info!(cables, rate_hz = config.clock.rate_hz, lockstep = args.run.lockstep, "hal-sim ready");
    let mut tick: u64 = 0;
    let mut next_ns = monotonic_ns() + period_ns;
    let mut late = false;
    // The last command applied (its tick, when) and the last plant step's cost, ns.
    let mut last_applied = (0u64, 0u64);
    let mut plant_step_ns = 0u64;
    loop {
        if !keep_running(&node) {
            break;
        }
        if args.ticks.is_some_and(|limit| tick >= limit) {
            break;
        }
        pending_faults.retain(|&(kind, r, at)| {
            if tick < at {
                return true;
            }
            warn!(tick, cable = r + 1, "injected hardware fault: {kind:?}");
            plant.inject(r, kind);
            broken[r] |= kind == HardwareFault::CableBreak;
            false
        });
        if let Some((at, ms)) = args.clock_stall {
            let stall_ticks = (ms as f64 * 1e-3 / dt).round() as u64;
            if (at..at + stall_ticks).contains(&tick) {
                if tick == at {
                    warn!(tick, ms, "injected sample-clock stall: no samples, outputs held");
                }
                // The board's clock has stopped: nothing is sampled or published, but the
                // drives run on the held outputs and the watchdog timer keeps counting.
                sleep_until(next_ns);
                next_ns += period_ns;
                if watchdog.tick(false) {
                    report_expiry(&mut health, tick, "during the clock stall")?;
                }
                watchdog.gate(&mut volts, &mut enabled);
                plant.step(&volts, &enabled, dt);
                tick += 1;
                continue;
            }
        }
        // Sample: encoders now, then publish.
        let sampled_ns = monotonic_ns();
        let mut fb = SensorFeedback {
            tick,
            sampled_ns,
            published_ns: 0,
            cable_count: cables as u32,
            watchdog_expired: u8::from(watchdog.expired),
            clock_overrun: u8::from(late),
            gripper_closed: u8::from(arm.gripper.as_ref().is_some_and(|g| g.closure >= 1.0)),
            _pad: [0; 1],
            encoder_counts: [0; MAX_CABLES],
            displacement: [0.0; MAX_CABLES],
            drive_enabled: [0; MAX_CABLES],
            motor_current: [0.0; MAX_CABLES],
        };
        for r in 0..cables {
            let count = plant.encoder_count(r);
            fb.encoder_counts[r] = count;
            fb.displacement[r] = count as f64 * config.hardware.encoder_resolution_m;
            fb.drive_enabled[r] = u8::from(enabled[r] && !watchdog.expired && !plant.channels[r].drive_faulted);
            fb.motor_current[r] = plant.channels[r].current;
            true_positions[r] = plant.channels[r].position;
        }
        // The sample goes out first: the simulator's own physics below is not on the
        // control path (a real DAQ would not compute it).
        fb.published_ns = monotonic_ns();
        feedback_out.send(&fb)?;
        // The pose the sliders hold, and the tensions it takes (applied over this tick).
        let arm_started = monotonic_ns();
        if let Err(e) = arm.update(&true_positions, &broken, gripper_close, dt) {
            warn!(tick, "statics: {e}; tensions kept from the last tick");
        }
        let arm_update_ns = monotonic_ns() - arm_started;
        plant.set_tensions(&arm.tension);
        let grasped = arm.gripper.as_ref().is_some_and(|g| g.grasped);
        if grasped != was_grasped {
            info!(tick, "object {}", if grasped { "grasped" } else { "released" });
            was_grasped = grasped;
        }
        if arm.unheld_joints != reported_unheld {
            for joint in &arm.unheld_joints {
                warn!(
                    tick,
                    joint = joint + 1,
                    "a joint's intact cables can no longer hold it (one would have to push)"
                );
            }
            reported_unheld.clone_from(&arm.unheld_joints);
        }
        let mut truth = SimTruth {
            tick,
            sampled_ns,
            cable_count: cables as u32,
            angle_count: 2 * config.arm.joints as u32,
            displacement: [0.0; MAX_CABLES],
            velocity: [0.0; MAX_CABLES],
            current: [0.0; MAX_CABLES],
            tension: [0.0; MAX_CABLES],
            angles: [0.0; MAX_ANGLES],
            position: arm.position,
            applied_tick: last_applied.0,
            applied_ns: last_applied.1,
            plant_step_ns,
            object_position: arm.gripper.as_ref().map_or([0.0; 3], |g| g.object_position.into()),
            object_grasped: u8::from(arm.gripper.as_ref().is_some_and(|g| g.grasped)),
            object_present: u8::from(arm.gripper.is_some()),
            slack_cables: arm.slack_cables as u16,
            _pad: [0; 4],
            arm_side: [0.0; MAX_CABLES],
            compatibility_residual_m: arm.compatibility_residual_m,
        };
        truth.arm_side[..cables].copy_from_slice(&arm.arm_side);
        truth.displacement[..cables].copy_from_slice(&true_positions);
        truth.tension[..cables].copy_from_slice(&arm.tension);
        truth.angles[..arm.angles.len()].copy_from_slice(&arm.angles);
        for r in 0..cables {
            truth.velocity[r] = plant.slider_speed(r);
            truth.current[r] = plant.channels[r].current;
        }
        truth_out.send(&truth)?;

        // Lockstep: wait for this tick's command, then start the next tick. Real time: a
        // command is applied the moment it arrives (the servo writes the DAQ's outputs
        // itself), and the tick ends at its deadline either way.
        let mut own_overrun = false;
        let command: Option<(ActuatorCommand, u64)> = if args.run.lockstep {
            let timeout = if tick == 0 { LOCKSTEP_FIRST_COMMAND_TIMEOUT } else { LOCKSTEP_COMMAND_TIMEOUT };
            let deadline = std::time::Instant::now() + timeout;
            loop {
                if let Some(cmd) = take_command(&commands, tick, cables, &mut health)? {
                    break Some((cmd, monotonic_ns()));
                }
                let left = deadline.saturating_duration_since(std::time::Instant::now());
                if !keep_running(&node) {
                    break None;
                }
                if left.is_zero() {
                    warn!(tick, "lockstep: no command within {timeout:?}");
                    break None;
                }
                if !commands.spin_wait(LOCKSTEP_SPIN, left.min(LOCKSTEP_RESEND))? {
                    // A servo that subscribed after this tick's sample never saw it: say it
                    // again (same tick, same values) rather than stall.
                    feedback_out.send(&fb)?;
                }
            }
        } else {
            // Until the command comes or the tick ends, whichever is first: the deadline
            // is kept to the microsecond, whatever the servo does.
            let mut found = None;
            loop {
                if let Some(cmd) = take_command(&commands, tick, cables, &mut health)? {
                    found = Some((cmd, monotonic_ns()));
                    break;
                }
                if !commands.await_until(args.run.wakeup, next_ns)? || !keep_running(&node) {
                    break;
                }
            }
            let now = monotonic_ns();
            if now > next_ns + period_ns / 2 {
                // We were descheduled past the tick: our overrun, not the servo's.
                own_overrun = true;
                health.sample.overruns += 1;
                next_ns = now;
            } else {
                sleep_until(next_ns);
            }
            next_ns += period_ns;
            found
        };
        // Until the command arrived the outputs held last tick's values (real time).
        let step_started = monotonic_ns();
        let held_for = match (command, args.run.lockstep) {
            (Some((_, at)), false) => (at.saturating_sub(sampled_ns) as f64 * 1e-9).min(dt),
            _ => 0.0,
        };
        if held_for > 0.0 {
            plant.step(&volts, &enabled, held_for);
        }
        let command = command.map(|(cmd, at)| {
            last_applied = (cmd.tick, at);
            cmd
        });
        let fresh = command.is_some();
        if command.is_some_and(|c| c.rearm != 0) && watchdog.expired {
            watchdog.rearm();
            info!(tick, "DAQ watchdog re-armed by the servo");
            health.publish(ProcessState::Running, tick)?;
        }
        if let Some(cmd) = command {
            gripper_close = cmd.gripper != 0;
            for r in 0..cables {
                volts[r] = plant.dac(cmd.set_value_v[r]);
                enabled[r] = cmd.enable[r] != 0;
            }
        }
        // A tick this process itself was late for (descheduled) gave the servo no chance
        // to answer: it neither counts as missed nor arms the watchdog.
        let excused = own_overrun && !fresh;
        late = own_overrun;
        if !excused && watchdog.tick(fresh) {
            let servo = if cdhrm_shared::transport::process_alive(&args.run.domain, ProcessKind::Servo.name()) {
                "silent"
            } else {
                "dead"
            };
            report_expiry(&mut health, tick, &format!("(servo {servo})"))?;
        }
        watchdog.gate(&mut volts, &mut enabled);
        if held_for < dt {
            plant.step(&volts, &enabled, dt - held_for);
        }
        plant_step_ns = monotonic_ns() - step_started + arm_update_ns;
        health.sample.cycles += 1;
        tick += 1;
        if tick.is_multiple_of(HEALTH_EVERY_TICKS) {
            let state = if watchdog.expired { ProcessState::Fault } else { ProcessState::Running };
            health.publish(state, tick)?;
        }
    }
    health.publish(ProcessState::Stopping, tick)?;
    info!(
        ticks = tick,
        overruns = health.sample.overruns,
        watchdog_trips = watchdog.trips,
        truth_evaluations_per_tick = arm.residual_evaluations as f64 / tick.max(1) as f64,
        truth_jacobian_refreshes = arm.jacobian_refreshes,
        "hal-sim stopped"
    );
    Ok(())
}

/// Log and publish a watchdog expiry; `why` says what starved it.
fn report_expiry(health: &mut HealthReporter, tick: u64, why: &str) -> Result<(), cdhrm_shared::transport::Error> {
    warn!(tick, "DAQ watchdog expired {why}: drives disabled, outputs 0 V (latched)");
    health.sample.last_fault = cdhrm_shared::fault::WATCHDOG_EXPIRED;
    health.publish(ProcessState::Fault, tick)
}

/// Drain the command queue; the last valid command for `tick`, if any. Malformed
/// samples (bad count, non-finite set values) are counted and dropped, never applied.
fn take_command(
    commands: &Inbox<ActuatorCommand>,
    tick: u64,
    cables: usize,
    health: &mut HealthReporter,
) -> Result<Option<ActuatorCommand>, cdhrm_shared::transport::Error> {
    let mut found = None;
    while let Some(cmd) = commands.try_recv()? {
        if !cmd.count_is_valid()
            || cmd.cable_count as usize != cables
            || cmd.set_value_v[..cables].iter().any(|v| !v.is_finite())
        {
            health.sample.rejected += 1;
            continue;
        }
        if cmd.tick == tick {
            found = Some(cmd);
        }
    }
    Ok(found)
}
