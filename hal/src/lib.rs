//! cdhrm's hardware boundary: what the pipeline's hardware process needs of the drives,
//! whichever bus they are on. The `sim` backend is hal-sim's plant; [`ethercat`] drives
//! CiA 402 drives (Maxon EPOS4) over EtherCAT.

pub mod boundary;
pub mod cia402;
pub mod ethercat;
pub mod process;

pub use boundary::{Applied, HalError, Hardware, Sample, Watchdog};

/// A drive found on a bus: where, and what it says it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundDrive {
    /// Position on the bus, from 0 (the first after the master).
    pub position: u16,
    pub name: String,
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
    /// Its EtherCAT state (INIT, PRE-OP, SAFE-OP, OP) as it reported it.
    pub state: String,
}

impl std::fmt::Display for FoundDrive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:>3}  {:<10} vendor {:#010x}  product {:#010x}  revision {:#010x}  serial {:#010x}  {}",
            self.position, self.name, self.vendor_id, self.product_code, self.revision, self.serial, self.state
        )
    }
}
