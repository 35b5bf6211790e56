//! `cdhrm-hal-sim`: the simulated hardware process (QPID DAQ, ESCON drives, motors,
//! encoders and the arm they hold): the pipeline's hardware process
//! (`cdhrm_hal::process::HardwareProcess`) on the `sim` backend
//! (`cdhrm_hal_sim::process::SimHardware`), whose per-tick logic is
//! `cdhrm_hal_sim::daq::Daq`. With `--ethercat`, the same arm behind emulated drives.

use cdhrm_hal::process::HardwareProcess;
use cdhrm_hal_sim::daq::ScheduledFault;
use cdhrm_hal_sim::process::{HalSimOptions, SimHardware};
use cdhrm_runtime::{RunArgs, Scheduling};
use cdhrm_shared::faults::{parse_clock_stall, parse_fault};
use cdhrm_shared::ProcessKind;
use clap::Parser;
use std::process::ExitCode;

// mimalloc, counted: see `cdhrm_runtime::heap` for why every process has it.
#[global_allocator]
static ALLOCATOR: cdhrm_runtime::heap::CountedMimalloc = cdhrm_runtime::heap::CountedMimalloc;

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
    /// encoder-jump, motor-stall, drive-fault, cable-break (and, with --ethercat,
    /// bus-error: the drive drops out of OP, and wrong-drive: its identity is not the
    /// config's, at start-up); CABLE 1..=3N (the paper's r), or `stage` (an insertion
    /// stage's drive). Repeatable.
    #[arg(long, value_parser = parse_fault)]
    fault: Vec<ScheduledFault>,
    /// Stall the DAQ's sample clock: TICK+MS, no samples for MS milliseconds from TICK
    /// while the drives keep running on their last set values (real-time mode only).
    #[arg(long, value_parser = parse_clock_stall)]
    clock_stall: Option<(u64, u64)>,
    /// Play the drives on EtherCAT instead of the DAQ: one emulated EPOS4 per cable,
    /// answering a master's frames on this interface (raw sockets: CAP_NET_RAW).
    #[arg(long, value_name = "IFACE")]
    ethercat: Option<String>,
    /// With --ethercat: the drives' quartzes run this many parts per million fast
    /// (negative: slow) against this host's, so their distributed clock drifts against
    /// the master's as real drives' do (tens of ppm).
    #[arg(long, value_name = "PPM", default_value_t = 0, allow_negative_numbers = true,
          value_parser = clap::value_parser!(i64).range(-10_000..=10_000))]
    dc_drift_ppm: i64,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let scheduling = Scheduling { priority: args.rt_priority, cpu: args.cpu };
    if let Some(interface) = &args.ethercat {
        if args.clock_stall.is_some() || args.ticks.is_some() {
            eprintln!(
                "cdhrm-hal-sim: --clock-stall and --ticks are the DAQ's; with --ethercat the master keeps the clock"
            );
            return cdhrm_shared::Exit::BadConfig.into();
        }
        return cdhrm_hal_sim::ethercat::process::run(interface, &args.run, scheduling, &args.fault, args.dc_drift_ppm);
    }
    if args.dc_drift_ppm != 0 {
        eprintln!(
            "cdhrm-hal-sim: --dc-drift-ppm {}: the emulated drives' clock; it needs --ethercat",
            args.dc_drift_ppm
        );
        return cdhrm_shared::Exit::BadConfig.into();
    }
    if let Some((kind, _, _)) = args.fault.iter().find(|(kind, ..)| kind.needs_ethercat()) {
        eprintln!("cdhrm-hal-sim: --fault {kind:?}: a fault of the EtherCAT bus; it needs --ethercat");
        return cdhrm_shared::Exit::BadConfig.into();
    }
    let options = HalSimOptions { ticks: args.ticks, faults: args.fault, clock_stall: args.clock_stall };
    cdhrm_runtime::run(ProcessKind::HalSim, &args.run, scheduling, |rt| {
        let sim = SimHardware::new(rt, &options)?;
        HardwareProcess::new(rt, sim, options.ticks)
    })
}
