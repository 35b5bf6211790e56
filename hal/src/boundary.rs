//! The hardware boundary: what the pipeline's hardware process runs, whichever the
//! drives. A backend finds its hardware and checks it against the config, enables it,
//! runs one cycle per tick (the servo's command out in physical units, every drive's
//! feedback in as a `SensorFeedback`), disables it, and stops it safely whatever state
//! it is in. A new backend (the paper's Quanser HIL board through its C library, or
//! another fieldbus) is one module implementing [`Hardware`]; see docs/ARCHITECTURE.md.

use cdhrm_shared::{ActuatorCommand, Fault, FaultDetail, SensorFeedback};

/// Why the hardware cannot go on, naming what failed (a bus position, a register, an
/// object, the interface).
pub type HalError = Box<dyn std::error::Error + Send + Sync>;

/// Whether a tick was sampled, or not: the hardware's sample clock stalled this tick
/// (the simulated DAQ's injected stall), and whether its command watchdog expired
/// meanwhile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sample {
    Taken,
    Stalled { expired: bool },
}

/// What writing a tick's command did to the command watchdog.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Applied {
    /// The servo's command re-armed an expired watchdog.
    pub rearmed: bool,
    /// The watchdog expired on this tick.
    pub expired: bool,
    /// It is expired after this tick (latched until re-armed).
    pub latched: bool,
}

/// A tick is: [`Hardware::sample`] (every drive read, the sample published), then
/// [`Hardware::meanwhile`] while the servo computes, then [`Hardware::apply`] with its
/// answer. A bus whose frame both writes and reads (EtherCAT) sends the command applied
/// at tick t with the read of tick t + 1.
pub trait Hardware {
    /// Find the hardware and check it against the config: count, identity, order.
    /// Nothing is enabled; an error names what differs.
    fn configure(&mut self) -> Result<(), HalError>;
    /// Make every drive ready to move (powered, no torque until a command enables it).
    fn enable(&mut self) -> Result<(), HalError>;
    /// Read every drive into `fb`: the sample of `tick`, taken at `sampled_ns` (the
    /// process's one buffer: a tick allocates nothing).
    fn sample(&mut self, tick: u64, sampled_ns: u64, fb: &mut SensorFeedback) -> Result<Sample, HalError>;
    /// Off the control path, while the servo answers (the simulator runs its physics
    /// and publishes its truth here). Nothing by default.
    fn meanwhile(&mut self, _tick: u64, _sampled_ns: u64) -> Result<(), HalError> {
        Ok(())
    }
    /// Why the emergency-stop chain opened, once it has (every drive held off, latched,
    /// `SensorFeedback::emergency_stop` set): the fault the process reports. None (the
    /// default) while it is closed, and on hardware that has no such input.
    fn emergency_stop(&self) -> Option<(Fault, FaultDetail)> {
        None
    }
    /// When the hardware's own clock says the next tick starts (CLOCK_MONOTONIC ns),
    /// known after [`Hardware::sample`], for hardware that keeps a clock: an EtherCAT
    /// bus's distributed clock, on whose SYNC0 the drives act. The process's tick clock
    /// follows it in real time. None (the default): the process's clock is the tick's
    /// (the simulated DAQ, whose sample clock is the QPID's own timer).
    fn next_tick_due_ns(&self) -> Option<u64> {
        None
    }
    /// The servo's answer to the sample taken at `sampled_ns` and when it arrived (None:
    /// none in time; the drives hold their last set values until the command watchdog
    /// trips), written through the command watchdog. `own_overrun`: this process itself
    /// was late for the tick (descheduled), which gave the servo no chance to answer.
    fn apply(
        &mut self,
        command: Option<(&ActuatorCommand, u64)>,
        sampled_ns: u64,
        lockstep: bool,
        own_overrun: bool,
    ) -> Result<Applied, HalError>;
    /// Every drive to no torque, then the hardware to its idle state.
    fn disable(&mut self) -> Result<(), HalError>;
    /// Stop every drive now, whatever state the hardware is in. Cannot fail: it does
    /// what it can and says what it could not.
    fn safe_stop(&mut self);
    /// What the hardware is, for the logs and the report (`sim`, `ethercat:eth1`).
    fn name(&self) -> String;
}

/// The command watchdog: armed by the first command (until then the outputs sit in
/// their safe state anyway), it expires after `limit` ticks without a fresh command
/// and stays expired (latched) until re-armed. The DAQ's (the QPID's own) and the
/// EtherCAT master's (which disables its drives when it expires).
#[derive(Debug, Clone)]
pub struct Watchdog {
    limit: u64,
    missed: u64,
    armed: bool,
    pub expired: bool,
    pub trips: u64,
}

impl Watchdog {
    pub fn new(limit: u64) -> Self {
        Self { limit, missed: 0, armed: false, expired: false, trips: 0 }
    }

    /// Record one tick; `fresh` when a command for it arrived. Returns true on the tick
    /// it trips.
    pub fn tick(&mut self, fresh: bool) -> bool {
        if !self.armed {
            self.armed = fresh;
            return false;
        }
        if fresh {
            self.missed = 0;
            return false;
        }
        self.missed += 1;
        if !self.expired && self.missed >= self.limit {
            self.expired = true;
            self.trips += 1;
            return true;
        }
        false
    }

    /// While expired, every output sits in its expiration state: drive disabled, 0 V.
    pub fn gate(&self, volts: &mut [f64], enabled: &mut [bool]) {
        if self.expired {
            volts.fill(0.0);
            enabled.fill(false);
        }
    }

    pub fn rearm(&mut self) {
        self.expired = false;
        self.missed = 0;
    }
}
