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
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Error, Inbox, Outbox};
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
    let bad_config = |e: &dyn std::fmt::Display| {
        error!("{e}");
        ExitCode::from(Exit::BadConfig)
    };
    let config = match args.load_config() {
        Ok(c) => c,
        Err(e) => return bad_config(&e),
    };
    let mut bus = match Bus::new(&config, faults) {
        Ok(b) => b,
        Err(e) => return bad_config(&e),
    };
    bus.set_clock_drift_ppm(clock_drift_ppm);
    let socket = match RawSocket::open(interface) {
        Ok(s) => s,
        Err(e) => return bad_config(&e),
    };
    let served = node(&args.domain, "ethercat-drives").and_then(|node| {
        let mut drives = Drives {
            truth_out: Outbox::producing(&node, &args.domain, Topic::SimTruth)?,
            // The servo's commands, only for their ticks (see `Bus::align_tick`).
            commands: Inbox::taking(&node, &args.domain, Topic::ActuatorCommand, Party::HAL_SIM)?,
            period_ns: config.clock.period_ns(),
            lockstep: args.lockstep,
            last_cycle_ns: 0,
            watchdog_trips: 0,
            all_op: false,
            answer_ns: 0,
            answers: 0,
            bus,
            socket,
        };
        info!(
            interface,
            drives = drives.bus.escs.len(),
            vendor_id = format_args!("{:#010x}", config.ethercat.vendor_id),
            product_code = format_args!("{:#010x}", config.ethercat.product_code),
            lockstep = args.lockstep,
            clock_drift_ppm,
            "emulated EtherCAT drives ready"
        );
        let mut frame = vec![0u8; FRAME_MAX];
        while keep_running(&node) {
            if let Some(n) = drives.receive(&mut frame)? {
                drives.answer(&mut frame[..n])?;
            }
            drives.keep_time()?;
        }
        let mean_answer_us = drives.answer_ns as f64 / drives.answers.max(1) as f64 / 1e3;
        let (frames, ticks, watchdog_trips) = (drives.bus.frames, drives.bus.tick(), drives.watchdog_trips);
        info!(frames, ticks, watchdog_trips, mean_answer_us, "emulated drives stopped");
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

/// The line of drives on its wire, and what its loop keeps between frames.
struct Drives {
    bus: Bus,
    socket: RawSocket,
    truth_out: Outbox<SimTruth>,
    commands: Inbox<ActuatorCommand>,
    period_ns: u64,
    lockstep: bool,
    /// When the drives last ran their cycle (real time), ns.
    last_cycle_ns: u64,
    watchdog_trips: u64,
    all_op: bool,
    /// What answering costs here: from a frame's arrival to its reply's send, ns.
    answer_ns: u64,
    answers: u64,
}

impl Drives {
    /// The next frame's length, waiting at most until a period after the next cycle is
    /// due (None: none came, or the cable is pulled).
    fn receive(&self, frame: &mut [u8]) -> Result<Option<usize>, Error> {
        let wait = if self.lockstep || self.last_cycle_ns == 0 {
            IDLE_WAKE
        } else {
            let due = self.last_cycle_ns + self.period_ns * 3 / 2;
            Duration::from_nanos(due.saturating_sub(monotonic_ns())).min(IDLE_WAKE)
        };
        match self.socket.recv(frame, wait) {
            Ok(r) => Ok(r),
            Err(e) if link_down(&e) => {
                // The cable pulled: the drives run on until their SM watchdog, and
                // answer again when it is back.
                std::thread::sleep(IDLE_WAKE);
                Ok(None)
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Pass `frame` through the line and send it back; run the drives' cycle once every
    /// drive has its outputs.
    fn answer(&mut self, frame: &mut [u8]) -> Result<(), Error> {
        let now = monotonic_ns();
        // In real time the frame returns the inputs latched before it, so the period it
        // starts is sampled by the master's next tick's feedback.
        while let Some(cmd) = self.commands.try_recv()? {
            self.bus.align_tick(cmd.tick + u64::from(!self.lockstep));
        }
        if self.lockstep {
            let (processed, truth) = self.bus.process_lockstep(frame, now);
            if processed.answered {
                self.reply(frame, now)?;
            }
            if let Some(truth) = truth {
                self.truth_out.send(&truth)?;
            }
        } else {
            let processed = self.bus.process(frame, now);
            if processed.answered {
                // Answered before the plant steps: the round trip is the wire's.
                self.reply(frame, now)?;
            }
            if processed.process_data && self.bus.outputs_complete() {
                self.truth_out.send(&self.bus.cycle(now))?;
                self.last_cycle_ns = now;
            }
        }
        Ok(())
    }

    fn reply(&mut self, frame: &[u8], arrived_ns: u64) -> Result<(), Error> {
        send(&self.socket, frame)?;
        (self.answer_ns, self.answers) = (self.answer_ns + monotonic_ns() - arrived_ns, self.answers + 1);
        Ok(())
    }

    /// Between frames: say when the bus enters or leaves OP, run a period without a
    /// frame on the last outputs (real time), and trip the SM watchdogs.
    fn keep_time(&mut self) -> Result<(), Error> {
        let now = monotonic_ns();
        let op = self.bus.escs.iter().all(|e| e.al_state() == super::esc::al::OP);
        if op != self.all_op {
            self.all_op = op;
            info!(drives = self.bus.escs.len(), "{}", if op { "every drive in OP" } else { "the bus left OP" });
        }
        let running = self.bus.escs.iter().any(|e| e.al_state() >= super::esc::al::SAFE_OP);
        let late = self.last_cycle_ns > 0 && now >= self.last_cycle_ns + self.period_ns * 3 / 2;
        if !self.lockstep && running && late {
            // A period without a frame: the drives run on their last outputs.
            self.last_cycle_ns += self.period_ns;
            self.truth_out.send(&self.bus.cycle(self.last_cycle_ns))?;
        }
        for (position, silent_ns) in self.bus.check_watchdogs(now) {
            self.watchdog_trips += 1;
            // The last data's time on CLOCK_MONOTONIC, shared with the launcher, so that
            // the silence can be timed against the fault on one clock.
            warn!(
                position,
                silent_ms = silent_ns as f64 / 1e6,
                last_data_ns = now - silent_ns,
                "SM watchdog: no process data within its time; the drive stops (AL status code 0x001B)"
            );
        }
        Ok(())
    }
}
