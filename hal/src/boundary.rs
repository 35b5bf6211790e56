//! The hardware boundary: what the pipeline's hardware process runs, whichever the
//! drives. A backend finds its hardware and checks it against the config, enables it,
//! runs one cycle per tick (the servo's command out in physical units, every drive's
//! feedback in as a `SensorFeedback`), disables it, and stops it safely whatever state
//! it is in. A new backend (the paper's Quanser HIL board through its C library, or
//! another fieldbus) is one module implementing [`Hardware`]; see docs/ARCHITECTURE.md.

use cdhrm_shared::{ActuatorCommand, SensorFeedback};

/// Why the hardware cannot go on, naming what failed (a bus position, a register, an
/// object, the interface).
pub type HalError = Box<dyn std::error::Error + Send + Sync>;

pub trait Hardware {
    /// Find the hardware and check it against the config: count, identity, order.
    /// Nothing is enabled; an error names what differs.
    fn configure(&mut self) -> Result<(), HalError>;
    /// Make every drive ready to move (powered, no torque until a command enables it).
    fn enable(&mut self) -> Result<(), HalError>;
    /// One tick: `command` out (None: the servo did not answer; the drives hold their
    /// last set values until the command watchdog trips), the sample of `tick` in.
    fn cycle(&mut self, tick: u64, command: Option<&ActuatorCommand>) -> Result<SensorFeedback, HalError>;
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
