//! `cdhrm-hal`: the arm's drives on EtherCAT. `run` is the pipeline's hardware process
//! on them (in place of `cdhrm-hal-sim`: feedback out, the servo's commands in, at the
//! clock's rate). For bring-up: `scan` lists every drive with its identity and state
//! and checks the bus against the config (nothing is enabled); `jog` enables every
//! drive, moves one cable (or the insertion stage) at a set speed for a while (the
//! others hold), and says how far its encoder says it went: the check of a drive's
//! direction and counts per metre before a run.

use cdhrm_hal::cia402::{next_controlword, DriveState};
use cdhrm_hal::ethercat::arm::EthercatArm;
use cdhrm_hal::ethercat::{check_bus, DriveOutputs, EthercatError, Master};
use cdhrm_hal::process::HardwareProcess;
use cdhrm_runtime::{Scheduling, Startup, TickClock};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::{Config, Exit, ProcessKind};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "cdhrm-hal", version, about = "Bring up cdhrm's EtherCAT drives: scan the bus, jog a cable")]
struct Args {
    /// The network interface of the bus (default: the config's ethercat.interface).
    #[arg(long, value_name = "IFACE")]
    interface: Option<String>,
    /// Configuration TOML (default: the built-in prototype).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The pipeline's hardware process on the bus (the launcher's `--hal ethercat`).
    Run {
        #[command(flatten)]
        run: cdhrm_runtime::RunArgs,
        /// Try SCHED_FIFO at this priority (real-time mode).
        #[arg(long)]
        rt_priority: Option<i32>,
        /// Pin to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
    },
    /// Every drive on the bus, its identity and state, against the config.
    Scan,
    /// The master's cycle for a while at the clock's rate, drives in OP and not enabled:
    /// each exchange's round trip and the cycles it missed, as JSON on stdout (the
    /// EtherCAT part of `cdhrm-bench ethercat`).
    Bench {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Try SCHED_FIFO at this priority (as `run` in real time).
        #[arg(long)]
        rt_priority: Option<i32>,
        /// Pin to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
        /// Keep the cycle on this host's clock alone, not following the drives'
        /// distributed clock (to see what following it does).
        #[arg(long)]
        free_running: bool,
    },
    /// Move one cable (or the insertion stage) at a speed for a while, the others holding.
    Jog {
        /// The cable, from 1 (the paper's r).
        #[arg(long, required_unless_present = "stage", conflicts_with = "stage")]
        cable: Option<usize>,
        /// The insertion stage's drive instead of a cable's (`[insertion]`).
        #[arg(long)]
        stage: bool,
        /// Slider speed, m/s (positive pays the cable out, or inserts the stage).
        #[arg(long, allow_hyphen_values = true)]
        speed: f64,
        #[arg(long, default_value_t = 0.5)]
        seconds: f64,
    },
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Command::Run { run, rt_priority, cpu } = &args.command {
        return hardware_process(args.interface.as_deref(), run, Scheduling { priority: *rt_priority, cpu: *cpu });
    }
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    let config = match &args.config {
        Some(path) => Config::load(path),
        None => Ok(Config::default()),
    };
    let config = match config {
        Ok(c) => c,
        Err(e) => {
            eprintln!("cdhrm-hal: {e}");
            return Exit::BadConfig.into();
        }
    };
    let interface = args.interface.clone().unwrap_or_else(|| config.ethercat.interface.clone());
    if interface.is_empty() {
        eprintln!("cdhrm-hal: no interface: give --interface or set ethercat.interface in the config");
        return Exit::BadConfig.into();
    }
    if let Command::Jog { cable, stage, speed, seconds } = args.command {
        let cables = config.arm.cables();
        if let Some(cable) = cable.filter(|&c| c == 0 || c > cables) {
            eprintln!("cdhrm-hal: --cable = {cable}: the arm's cables are 1..={cables}");
            return Exit::BadConfig.into();
        }
        if stage && !config.insertion.present {
            eprintln!("cdhrm-hal: --stage: the config has no insertion stage (insertion.present = false)");
            return Exit::BadConfig.into();
        }
        let top = config.hardware.max_slider_speed_m_s();
        if !speed.is_finite() || speed.abs() > top {
            eprintln!("cdhrm-hal: --speed = {speed}: must be finite and within ±{top:.4} m/s (the slider's top speed)");
            return Exit::BadConfig.into();
        }
        if !seconds.is_finite() || !(0.0..=60.0).contains(&seconds) {
            eprintln!("cdhrm-hal: --seconds = {seconds}: must be within 0..=60");
            return Exit::BadConfig.into();
        }
    }
    if let Command::Bench { rt_priority, cpu, .. } = args.command {
        // Placed as `run` is in real time, before the master starts its threads.
        cdhrm_runtime::apply_realtime("cdhrm-hal bench", rt_priority, cpu);
    }
    let mut master = match Master::open(&interface) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("cdhrm-hal: {e}");
            return Exit::BadConfig.into();
        }
    };
    match run(&mut master, &config, &args.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ (EthercatError::Count { .. } | EthercatError::Identity { .. })) => {
            eprintln!("cdhrm-hal: the bus is not the config's: {e}; nothing was enabled");
            Exit::BadConfig.into()
        }
        Err(e) => {
            eprintln!("cdhrm-hal: {e}");
            let _ = master.stop();
            ExitCode::FAILURE
        }
    }
}

/// `run`: the hardware process, in the node runtime. Bad options and a bus unlike the
/// config exit 2 before anything is enabled.
fn hardware_process(interface: Option<&str>, run: &cdhrm_runtime::RunArgs, scheduling: Scheduling) -> ExitCode {
    cdhrm_runtime::run(ProcessKind::HalSim, run, scheduling, |rt| {
        let interface = interface.map(str::to_string).unwrap_or_else(|| rt.config.ethercat.interface.clone());
        let refuse = |e: &dyn std::fmt::Display| {
            tracing::error!("{e}");
            Startup::Exit(Exit::BadConfig.into())
        };
        if interface.is_empty() {
            return Err(refuse(&"no interface: give --interface or set ethercat.interface in the config"));
        }
        let master = Master::open(&interface).map_err(|e| refuse(&e))?;
        let arm = EthercatArm::new(master, &rt.config, !rt.pacing.is_lockstep());
        HardwareProcess::new(rt, arm, None).map_err(|e| match e.downcast_ref::<EthercatError>() {
            Some(EthercatError::Count { .. } | EthercatError::Identity { .. }) => {
                refuse(&format!("the bus is not the config's: {e}; nothing was enabled"))
            }
            _ => Startup::Failed(e),
        })
    })
}

fn run(master: &mut Master, config: &Config, command: &Command) -> Result<(), EthercatError> {
    let found = master.scan()?;
    if let Command::Scan = command {
        println!("{} drives on {}:", found.len(), master.interface());
        for d in &found {
            println!("{d}");
        }
    }
    check_bus(&found, &config.ethercat, config.arm.cables(), config.insertion.present)?;
    if let Command::Bench { seconds, free_running, .. } = *command {
        return bench(master, config, seconds, !free_running);
    }
    let Command::Jog { cable, speed, seconds, .. } = *command else {
        if matches!(command, Command::Run { .. }) {
            unreachable!("run is served by hardware_process");
        }
        let stage = if config.insertion.present { " and the insertion stage's" } else { "" };
        println!("the bus matches the config: {} drives, one per cable{stage}", found.len());
        return Ok(());
    };
    // The stage's drive is drive 3N, after the cables'.
    let r = cable.map_or(config.arm.cables(), |c| c - 1);
    jog(master, config, r, speed, seconds)
}

/// `jog`: every drive enabled (holding), drive `r` (cable r + 1, or the stage's at 3N)
/// moved at `speed` for `seconds`, then every drive disabled; what it was asked and
/// what it moved, printed.
fn jog(master: &mut Master, config: &Config, r: usize, speed: f64, seconds: f64) -> Result<(), EthercatError> {
    let (ec, hw) = (&config.ethercat, &config.hardware);
    master.start(ec, config.clock.rate_hz, ec.current_limit_a(hw))?;
    let position = usize::from(ec.bus_position(r));
    let units_per_m_s = ec.velocity_units_per_m_s(hw);
    let counts_per_m = ec.counts_per_m(hw);
    let period = Duration::from_secs_f64(1.0 / config.clock.rate_hz);
    let mut outputs = vec![DriveOutputs::default(); master.drives()];
    master.arm_sm_watchdogs(&outputs, ec.sm_watchdog_ms)?;
    // Enable every drive (at zero speed: holding), then move the one cable.
    enable_all(master, &mut outputs, period)?;
    let start = master.inputs()[position].position;
    let cycles = (seconds * config.clock.rate_hz).round() as u64;
    let mut wkc_errors = 0;
    let mut next = Instant::now();
    // CSV: the speed; CSP: the position it integrates to, cycle by cycle (every other
    // drive holds where it is).
    for (out, i) in outputs.iter_mut().zip(master.inputs()) {
        out.target_position = i.position;
    }
    let csp = ec.mode == cdhrm_shared::config::DriveMode::Csp;
    let step_counts = speed * ec.direction(r) * counts_per_m / config.clock.rate_hz;
    for k in 0..cycles + 50 {
        let moving = k < cycles;
        outputs[position].target_velocity =
            if moving && !csp { (speed * ec.direction(r) * units_per_m_s).round() as i32 } else { 0 };
        if csp {
            outputs[position].target_position = start + (step_counts * k.min(cycles) as f64).round() as i32;
        }
        let exchange = master.exchange(&outputs)?;
        if exchange.working_counter != exchange.expected_working_counter {
            wkc_errors += 1;
        }
        if let Some((p, i)) = master
            .inputs()
            .iter()
            .enumerate()
            .find(|(_, i)| DriveState::of(i.statusword) != DriveState::OperationEnabled)
        {
            return Err(EthercatError::State(format!(
                "the drive at bus position {p} left operation enabled after {k} cycles: {:?}, error code {:#06x}",
                DriveState::of(i.statusword),
                i.error_code
            )));
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    let end = master.inputs()[position].position;
    let moved_m = f64::from(end - start) * ec.direction(r) / counts_per_m;
    for out in &mut outputs {
        out.controlword = next_controlword(DriveState::OperationEnabled, false, false);
        out.target_velocity = 0;
    }
    master.exchange(&outputs)?;
    master.stop()?;
    let what = cdhrm_shared::faults::channel_name(r, config.arm.cables());
    println!(
        "{what} (drive at bus position {position}): {:+.6} m asked ({speed} m/s for {seconds} s), {moved_m:+.6} m moved ({} counts), {wkc_errors} working-counter errors",
        speed * seconds,
        end - start
    );
    Ok(())
}

/// Every drive through CiA 402's state machine to operation enabled, one exchange a
/// `period`; refused after 2 s, naming each drive's state.
fn enable_all(master: &mut Master, outputs: &mut [DriveOutputs], period: Duration) -> Result<(), EthercatError> {
    let deadline = Instant::now() + Duration::from_secs(2);
    while !master.inputs().iter().all(|i| DriveState::of(i.statusword) == DriveState::OperationEnabled) {
        if Instant::now() > deadline {
            let states: Vec<String> = master
                .inputs()
                .iter()
                .enumerate()
                .map(|(p, i)| format!("{p}: {:?}", DriveState::of(i.statusword)))
                .collect();
            return Err(EthercatError::State(format!("the drives did not enable within 2 s: {}", states.join(", "))));
        }
        for (out, inp) in outputs.iter_mut().zip(master.inputs()) {
            out.controlword = next_controlword(DriveState::of(inp.statusword), true, false);
        }
        master.exchange(outputs)?;
        std::thread::sleep(period);
    }
    Ok(())
}

/// `bench`: the bus in OP, one exchange per period on an absolute clock; every
/// exchange's round trip (ns), every frame's within them, and the periods missed (an
/// exchange that ended past the next period's start), as JSON.
fn bench(master: &mut Master, config: &Config, seconds: f64, follow_drives: bool) -> Result<(), EthercatError> {
    let ec = &config.ethercat;
    master.start(ec, config.clock.rate_hz, ec.current_limit_a(&config.hardware))?;
    let outputs = vec![DriveOutputs::default(); master.drives()];
    master.arm_sm_watchdogs(&outputs, ec.sm_watchdog_ms)?;
    let cycles = (seconds * config.clock.rate_hz).round() as u64;
    let (mut round_trips, mut missed, mut wkc_errors) = (Vec::with_capacity(cycles as usize), 0u64, 0u64);
    let mut frame_round_trips = Vec::with_capacity(2 * cycles as usize);
    let mut after_sync0 = Vec::with_capacity(cycles as usize);
    // Paced as `run` paces its ticks (cdhrm_hal::process): the same clock, following
    // the drives' as it does.
    let mut clock = TickClock::start(config.clock.period_ns());
    for _ in 0..cycles {
        let sent = monotonic_ns();
        let exchange = master.exchange(&outputs)?;
        let done = monotonic_ns();
        round_trips.push(done - sent);
        frame_round_trips.extend_from_slice(master.frame_round_trips());
        after_sync0.push(exchange.after_sync0.as_nanos() as u64);
        wkc_errors += u64::from(exchange.working_counter != exchange.expected_working_counter);
        if follow_drives {
            clock.follow(exchange.next_cycle_due_ns);
        }
        missed += u64::from(done > clock.deadline_ns());
        clock.end_tick();
    }
    master.stop()?;
    let foreign = cdhrm_hal::ethercat::io::FOREIGN_FRAMES.load(std::sync::atomic::Ordering::Relaxed);
    let list = |v: &[u64]| v.iter().map(u64::to_string).collect::<Vec<_>>().join(", ");
    println!(
        "{{\"drives\": {}, \"cycles\": {cycles}, \"missed\": {missed}, \"wkc_errors\": {wkc_errors}, \"foreign_frames\": {foreign}, \"round_trips_ns\": [{}], \"frame_round_trips_ns\": [{}], \"after_sync0_ns\": [{}]}}",
        master.drives(),
        list(&round_trips),
        list(&frame_round_trips),
        list(&after_sync0)
    );
    Ok(())
}
