//! `cdhrm-hal-sim`: the simulated hardware process. It plays the DAQ's sample clock:
//! every tick it samples the encoders, publishes SensorFeedback (and the simulator's
//! truth), then integrates the plant over the tick with the command that answered it.
//!
//! Real time: ticks follow CLOCK_MONOTONIC with absolute sleeps; a command must arrive
//! before the next tick to count as fresh. Lockstep: the next tick starts as soon as the
//! command for this one has arrived, so a run is deterministic and as fast as the
//! machine allows.

use cdhrm_hal_sim::daq::{ArmNews, Daq};
use cdhrm_hal_sim::HardwareFault;
use cdhrm_shared::clock::{monotonic_ns, sleep_until};
use cdhrm_shared::process::{HealthReporter, RunArgs};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{ipc, keep_running, node, Inbox, Node, Outbox, Wakeup};
use cdhrm_shared::{ActuatorCommand, ProcessKind, ProcessState, SensorFeedback, SimTruth};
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
    if args.clock_stall.is_some() && args.run.lockstep {
        return Err("--clock-stall: a stalled clock is about wall time; it needs real-time mode".into());
    }
    let mut daq = Daq::new(config, &args.fault)?;
    let period_ns = (1e9 / config.clock.rate_hz).round() as u64;
    let stall = args.clock_stall.map(|(at, ms)| at..at + (ms as f64 * 1e6 / period_ns as f64).round() as u64);

    health.publish(ProcessState::Ready, 0)?;
    info!(cables, rate_hz = config.clock.rate_hz, lockstep = args.run.lockstep, "hal-sim ready");
    let mut tick: u64 = 0;
    let mut next_ns = monotonic_ns() + period_ns;
    while keep_running(&node) && args.ticks.is_none_or(|limit| tick < limit) {
        for (kind, r) in daq.inject_due(tick) {
            warn!(tick, cable = r + 1, "injected hardware fault: {kind:?}");
        }
        if let Some(stalled) = stall.as_ref().filter(|s| s.contains(&tick)) {
            if tick == stalled.start {
                warn!(tick, "injected sample-clock stall: no samples, outputs held");
            }
            // The board's clock has stopped: nothing is sampled or published.
            sleep_until(next_ns);
            next_ns += period_ns;
            if daq.stalled_tick() {
                report_expiry(&mut health, tick, "during the clock stall")?;
            }
            tick += 1;
            continue;
        }
        // Sample: encoders now, then publish. The simulator's own physics after it is not
        // on the control path (a real DAQ would not compute it).
        let sampled_ns = monotonic_ns();
        let mut fb = daq.sample(tick, sampled_ns);
        fb.published_ns = monotonic_ns();
        feedback_out.send(&fb)?;
        let (truth, news) = daq.simulate(tick, sampled_ns);
        report_news(tick, &news);
        truth_out.send(&truth)?;

        let (command, own_overrun) = if args.run.lockstep {
            (lockstep_command(&node, &commands, &feedback_out, &fb, cables, &mut health)?, false)
        } else {
            realtime_command(&node, &commands, args.run.wakeup, tick, (&mut next_ns, period_ns), cables, &mut health)?
        };
        let applied = daq.apply(command, sampled_ns, args.run.lockstep, own_overrun);
        if applied.rearmed {
            info!(tick, "DAQ watchdog re-armed by the servo");
            health.publish(ProcessState::Running, tick)?;
        }
        if applied.expired {
            let alive = cdhrm_shared::transport::process_alive(domain, ProcessKind::Servo.name());
            report_expiry(&mut health, tick, if alive { "(servo silent)" } else { "(servo dead)" })?;
        }
        health.sample.cycles += 1;
        tick += 1;
        if tick.is_multiple_of(HEALTH_EVERY_TICKS) {
            let state = if daq.watchdog.expired { ProcessState::Fault } else { ProcessState::Running };
            health.publish(state, tick)?;
        }
    }
    health.publish(ProcessState::Stopping, tick)?;
    info!(
        ticks = tick,
        overruns = health.sample.overruns,
        watchdog_trips = daq.watchdog.trips,
        truth_evaluations_per_tick = daq.arm.residual_evaluations as f64 / tick.max(1) as f64,
        truth_jacobian_refreshes = daq.arm.jacobian_refreshes,
        "hal-sim stopped"
    );
    Ok(())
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

/// Lockstep: wait for this tick's command (the next tick starts when it has come), or
/// give up after the timeout.
fn lockstep_command(
    node: &Node<ipc::Service>,
    commands: &Inbox<ActuatorCommand>,
    feedback_out: &Outbox<SensorFeedback>,
    fb: &SensorFeedback,
    cables: usize,
    health: &mut HealthReporter,
) -> Result<Option<(ActuatorCommand, u64)>, cdhrm_shared::transport::Error> {
    let timeout = if fb.tick == 0 { LOCKSTEP_FIRST_COMMAND_TIMEOUT } else { LOCKSTEP_COMMAND_TIMEOUT };
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(cmd) = take_command(commands, fb.tick, cables, health)? {
            return Ok(Some((cmd, monotonic_ns())));
        }
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        if !keep_running(node) {
            return Ok(None);
        }
        if left.is_zero() {
            warn!(tick = fb.tick, "lockstep: no command within {timeout:?}");
            return Ok(None);
        }
        if !commands.spin_wait(LOCKSTEP_SPIN, left.min(LOCKSTEP_RESEND))? {
            // A servo that subscribed after this tick's sample never saw it: say it
            // again (same tick, same values) rather than stall.
            feedback_out.send(fb)?;
        }
    }
}

/// Real time: a command is applied the moment it arrives (the servo writes the DAQ's
/// outputs itself), and the tick ends at its deadline either way, kept to the
/// microsecond whatever the servo does. With the command, whether this process itself
/// was descheduled past the tick (its overrun, not the servo's).
fn realtime_command(
    node: &Node<ipc::Service>,
    commands: &Inbox<ActuatorCommand>,
    wakeup: Wakeup,
    tick: u64,
    (next_ns, period_ns): (&mut u64, u64),
    cables: usize,
    health: &mut HealthReporter,
) -> Result<(Option<(ActuatorCommand, u64)>, bool), cdhrm_shared::transport::Error> {
    let mut found = None;
    loop {
        if let Some(cmd) = take_command(commands, tick, cables, health)? {
            found = Some((cmd, monotonic_ns()));
            break;
        }
        if !commands.await_until(wakeup, *next_ns)? || !keep_running(node) {
            break;
        }
    }
    let now = monotonic_ns();
    let mut own_overrun = false;
    if now > *next_ns + period_ns / 2 {
        own_overrun = true;
        health.sample.overruns += 1;
        *next_ns = now;
    } else {
        sleep_until(*next_ns);
    }
    *next_ns += period_ns;
    Ok((found, own_overrun))
}
/// Log and publish a watchdog expiry; `why` says what starved it.
fn report_expiry(health: &mut HealthReporter, tick: u64, why: &str) -> Result<(), cdhrm_shared::transport::Error> {
    warn!(tick, "DAQ watchdog expired {why}: drives disabled, outputs 0 V (latched)");
    health.sample.set_fault(cdhrm_shared::Fault::WatchdogExpired);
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
        if !cmd.is_well_formed(cables) {
            health.sample.rejected += 1;
            continue;
        }
        if cmd.tick == tick {
            found = Some(cmd);
        }
    }
    Ok(found)
}
