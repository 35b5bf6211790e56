//! `cdhrm-hal-sim --ethercat IFACE`: the emulated drives' process. It answers every
//! EtherCAT frame on the interface at once, then runs the drives' cycle (the plant one
//! period on) once every drive has had its outputs, and publishes the simulator's
//! truth on the run's domain as the DAQ does. (A bus whose image takes two frames has
//! its outputs when the second has passed: the cycle ran after each frame that carried
//! process data before, so twice a period at N = 16, and the second frame waited for
//! the first's step.) In real time the drives also run on, on
//! their own clock, through a period without a frame (a real drive does not stop
//! because the master is late), and each drive's SM watchdog stops it when the frames
//! stop. It is hardware, not a control process: no Health, not supervised; it stops on
//! SIGINT/SIGTERM (or its launcher's death).

use super::Bus;
use crate::daq::ScheduledFault;
use cdhrm_hal::ethercat::socket::RawSocket;
use cdhrm_runtime::{RunArgs, Scheduling};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Inbox, Outbox};
use cdhrm_shared::{ActuatorCommand, Exit, SimTruth};
use std::process::ExitCode;
use std::time::Duration;
use tracing::{error, info, warn};

/// The longest an Ethernet frame can be.
const FRAME_MAX: usize = 1518;
/// Without frames, the loop still wakes this often (watchdogs, stop signals).
const IDLE_WAKE: Duration = Duration::from_millis(1);

/// The interface went down (its cable pulled): not the drives' failure.
fn link_down(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::ENETDOWN | libc::ENXIO | libc::ENOBUFS))
}

/// Send a reply; one the interface cannot take because it is down is lost, as on a
/// pulled cable.
fn send(socket: &RawSocket, frame: &[u8]) -> std::io::Result<()> {
    match socket.send(frame) {
        Err(e) if link_down(&e) => Ok(()),
        other => other,
    }
}

/// Play the drives on `interface` until stopped.
/// `scheduling`: SCHED_FIFO and a core in real time, as hardware answers (see
/// `cdhrm_launcher::hal::drives_realtime`).
/// `clock_drift_ppm`: how much faster the drives' quartzes run than the host's.
pub fn run(
    interface: &str,
    args: &RunArgs,
    scheduling: Scheduling,
    faults: &[ScheduledFault],
    clock_drift_ppm: i64,
) -> ExitCode {
    cdhrm_runtime::init_logging();
    cdhrm_runtime::stop_with_supervisor();
    cdhrm_runtime::apply_realtime("ethercat-drives", scheduling.priority, scheduling.cpu);
    let config = match args.load_config() {
        Ok(c) => c,
        Err(e) => {
            error!("{e}");
            return Exit::BadConfig.into();
        }
    };
    let mut bus = match Bus::new(&config, faults) {
        Ok(b) => b,
        Err(e) => {
            error!("{e}");
            return Exit::BadConfig.into();
        }
    };
    bus.set_clock_drift_ppm(clock_drift_ppm);
    let socket = match RawSocket::open(interface) {
        Ok(s) => s,
        Err(e) => {
            error!("{e}");
            return Exit::BadConfig.into();
        }
    };
    let served = node(&args.domain, "ethercat-drives").and_then(|node| {
        let truth_out = Outbox::<SimTruth>::quiet(&node, &args.domain, Topic::SimTruth)?;
        // The servo's commands, only for their ticks (see `Bus::align_tick`).
        let commands = Inbox::<ActuatorCommand>::new(&node, &args.domain, Topic::ActuatorCommand)?;
        info!(
            interface,
            drives = bus.escs.len(),
            vendor_id = format_args!("{:#010x}", config.ethercat.vendor_id),
            product_code = format_args!("{:#010x}", config.ethercat.product_code),
            lockstep = args.lockstep,
            clock_drift_ppm,
            "emulated EtherCAT drives ready"
        );
        let period_ns = config.clock.period_ns();
        let mut frame = vec![0u8; FRAME_MAX];
        let (mut last_cycle_ns, mut watchdog_trips) = (0u64, 0u64);
        let mut all_op = false;
        // What answering costs here: from a frame's arrival to its reply's send, ns.
        let (mut answer_ns, mut answers) = (0u64, 0u64);
        while keep_running(&node) {
            let wait = if args.lockstep || last_cycle_ns == 0 {
                IDLE_WAKE
            } else {
                Duration::from_nanos((last_cycle_ns + period_ns * 3 / 2).saturating_sub(monotonic_ns())).min(IDLE_WAKE)
            };
            let received = match socket.recv(&mut frame, wait) {
                Ok(r) => r,
                Err(e) if link_down(&e) => {
                    // The cable pulled: the drives run on until their SM watchdog, and
                    // answer again when it is back.
                    std::thread::sleep(IDLE_WAKE);
                    None
                }
                Err(e) => return Err(e.into()),
            };
            if let Some(n) = received {
                let now = monotonic_ns();
                // In real time the frame returns the inputs latched before it, so the
                // period it starts is sampled by the master's next tick's feedback.
                while let Some(cmd) = commands.try_recv()? {
                    bus.align_tick(cmd.tick + u64::from(!args.lockstep));
                }
                if args.lockstep {
                    let (processed, truth) = bus.process_lockstep(&mut frame[..n], now);
                    if processed.answered {
                        send(&socket, &frame[..n])?;
                        (answer_ns, answers) = (answer_ns + monotonic_ns() - now, answers + 1);
                    }
                    if let Some(truth) = truth {
                        truth_out.send(&truth)?;
                    }
                } else {
                    let processed = bus.process(&mut frame[..n], now);
                    if processed.answered {
                        // Answered before the plant steps: the round trip is the wire's.
                        send(&socket, &frame[..n])?;
                        (answer_ns, answers) = (answer_ns + monotonic_ns() - now, answers + 1);
                    }
                    if processed.process_data && bus.outputs_complete() {
                        truth_out.send(&bus.cycle(now))?;
                        last_cycle_ns = now;
                    }
                }
            }
            let now = monotonic_ns();
            let op = bus.escs.iter().all(|e| e.al_state() == super::esc::al::OP);
            if op != all_op {
                all_op = op;
                info!(drives = bus.escs.len(), "{}", if op { "every drive in OP" } else { "the bus left OP" });
            }
            let running = bus.escs.iter().any(|e| e.al_state() >= super::esc::al::SAFE_OP);
            if !args.lockstep && running && last_cycle_ns > 0 && now >= last_cycle_ns + period_ns * 3 / 2 {
                // A period without a frame: the drives run on their last outputs.
                last_cycle_ns += period_ns;
                truth_out.send(&bus.cycle(last_cycle_ns))?;
            }
            for (position, silent_ns) in bus.check_watchdogs(now) {
                watchdog_trips += 1;
                warn!(
                    position,
                    silent_ms = silent_ns as f64 / 1e6,
                    "SM watchdog: no process data within its time; the drive stops (AL status code 0x001B)"
                );
            }
        }
        let mean_answer_us = answer_ns as f64 / answers.max(1) as f64 / 1e3;
        info!(frames = bus.frames, ticks = bus.tick(), watchdog_trips, mean_answer_us, "emulated drives stopped");
        Ok(())
    });
    match served {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("emulated drives failed: {e}");
            ExitCode::FAILURE
        }
    }
}
