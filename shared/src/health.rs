//! The vocabulary of a process's Health: which process, its life-cycle state, the faults
//! it reports and what each is about, and the sample decoded once into these types
//! ([`Health::report`]). The Health payload itself is in `messages.rs` with the others.

use crate::messages::Health;

/// Which process a Health sample comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ProcessKind {
    HalSim = 0,
    Servo = 1,
    Kinematics = 2,
    Planner = 3,
    Recorder = 4,
}

impl ProcessKind {
    /// Every process of a run (the launcher's start order is
    /// [`crate::dataflow::start_order`]).
    pub const ALL: [ProcessKind; 5] =
        [ProcessKind::HalSim, ProcessKind::Servo, ProcessKind::Kinematics, ProcessKind::Planner, ProcessKind::Recorder];

    /// Its name: the node name in the domain, the log file's stem, the supervisor's events.
    pub fn name(self) -> &'static str {
        match self {
            ProcessKind::HalSim => "hal-sim",
            ProcessKind::Servo => "servo",
            ProcessKind::Kinematics => "kinematics",
            ProcessKind::Planner => "planner",
            ProcessKind::Recorder => "recorder",
        }
    }

    /// Its executable's file name.
    pub fn binary(self) -> &'static str {
        match self {
            ProcessKind::HalSim => "cdhrm-hal-sim",
            ProcessKind::Servo => "cdhrm-servo",
            ProcessKind::Kinematics => "cdhrm-kinematics",
            ProcessKind::Planner => "cdhrm-planner",
            ProcessKind::Recorder => "cdhrm-record",
        }
    }

    /// The kind of a process name.
    pub fn from_name(name: &str) -> Option<ProcessKind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Life-cycle state reported in Health.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ProcessState {
    Starting = 0,
    Ready = 1,
    Running = 2,
    /// Running but degraded: holding, or a neighbour is missing.
    Degraded = 3,
    /// A latched fault; see `last_fault`.
    Fault = 4,
    Stopping = 5,
}

/// What went wrong, as a process's Health reports it: `Health::last_fault` carries
/// [`Fault::code`] (0 = none; a byte read from shared memory could be any number, so it
/// is decoded with [`Fault::from_code`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Fault {
    WatchdogExpired = 1,
    FeedbackStale = 2,
    SetpointHold = 3,
    NeighbourDead = 4,
    /// The recorder cannot write the run log; `Health::fault_detail` carries the OS error
    /// number (0 when there is none, e.g. the log file was removed).
    LogWrite = 5,
    /// The run log was removed under the recorder (its directory deleted) and restored
    /// from the open file: nothing lost, the run goes on.
    LogRestored = 6,
    /// Hardware faults the servo detects; the cable (0-based) is `Health::fault_detail`.
    DriveFault = 10,
    EncoderJump = 11,
    EncoderStuck = 12,
    MotorStall = 13,
    CableBreak = 14,
    /// The simulated body touched an obstacle of its world (`Config::world_obstacles`):
    /// the DAQ's stop input opened, every drive held off. The part and the obstacle are
    /// `Health::fault_detail` ([`FaultDetail::Contact`]).
    Contact = 15,
}

impl Fault {
    pub const ALL: [Fault; 12] = [
        Fault::WatchdogExpired,
        Fault::FeedbackStale,
        Fault::SetpointHold,
        Fault::NeighbourDead,
        Fault::LogWrite,
        Fault::LogRestored,
        Fault::DriveFault,
        Fault::EncoderJump,
        Fault::EncoderStuck,
        Fault::MotorStall,
        Fault::CableBreak,
        Fault::Contact,
    ];

    /// The code carried in `Health::last_fault`.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// The fault of a code; None for 0 (none) and for codes no fault has.
    /// What a raw fault detail says for this fault.
    pub fn detail_of(self, raw: u32) -> FaultDetail {
        match self {
            f if f.is_hardware() => FaultDetail::Cable(raw as usize),
            Fault::LogWrite if raw > 0 => FaultDetail::OsError(raw as i32),
            Fault::Contact => FaultDetail::Contact { part: (raw >> 16) as usize, obstacle: (raw & 0xffff) as usize },
            _ => FaultDetail::None,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.code() == code)
    }

    pub const fn name(self) -> &'static str {
        match self {
            Fault::WatchdogExpired => "DAQ watchdog expired",
            Fault::FeedbackStale => "feedback stale",
            Fault::SetpointHold => "setpoint stale: holding",
            Fault::NeighbourDead => "neighbour process dead",
            Fault::LogWrite => "run log write failed",
            Fault::LogRestored => "run log removed: restored",
            Fault::DriveFault => "drive fault",
            Fault::EncoderJump => "encoder jump",
            Fault::EncoderStuck => "encoder stuck",
            Fault::MotorStall => "motor stall",
            Fault::CableBreak => "cable break (load lost)",
            Fault::Contact => "contact",
        }
    }

    /// True for the hardware faults that safe-stop the arm.
    pub const fn is_hardware(self) -> bool {
        matches!(
            self,
            Fault::DriveFault | Fault::EncoderJump | Fault::EncoderStuck | Fault::MotorStall | Fault::CableBreak
        )
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a fault is about, decoded by its kind from [`Health::fault_detail`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultDetail {
    None,
    /// The cable (0-based) a hardware fault is on.
    Cable(usize),
    /// The OS error a `LogWrite` met (`std::io::Error::from_raw_os_error`).
    OsError(i32),
    /// The body's part a `Contact` is on (`scene::part_name`) and
    /// the obstacle's index in `Config::world_obstacles` (each below 65 536: they share
    /// the detail's 32 bits).
    Contact {
        part: usize,
        obstacle: usize,
    },
}

/// A Health sample decoded once: its process, state and fault as types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealthReport {
    pub process: ProcessKind,
    pub state: ProcessState,
    pub tick: u64,
    pub overruns: u64,
    /// The last fault and what it is about (None: none).
    pub fault: Option<(Fault, FaultDetail)>,
}

/// A Health sample whose codes no process, state or fault has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("Health with kind {kind}, state {state}, fault code {fault}: not a process, state or fault of this build")]
pub struct UnknownHealth {
    pub kind: u8,
    pub state: u8,
    pub fault: u32,
}

impl Health {
    /// The last fault, decoded (None: none, or a code no fault has).
    pub fn fault(&self) -> Option<Fault> {
        Fault::from_code(self.last_fault)
    }

    /// Report `fault` as the last one, with nothing more to say.
    pub fn set_fault(&mut self, fault: Fault) {
        self.set_fault_about(fault, FaultDetail::None);
    }

    /// Report `fault` as the last one, and what it is about.
    pub fn set_fault_about(&mut self, fault: Fault, detail: FaultDetail) {
        self.last_fault = fault.code();
        self.fault_detail = match detail {
            FaultDetail::None => 0,
            FaultDetail::Cable(cable) => cable as u32,
            FaultDetail::OsError(errno) => errno.max(0) as u32,
            FaultDetail::Contact { part, obstacle } => (part.min(0xffff) as u32) << 16 | obstacle.min(0xffff) as u32,
        };
    }

    /// The sample decoded: its process, state and fault as types.
    pub fn report(&self) -> Result<HealthReport, UnknownHealth> {
        let unknown = UnknownHealth { kind: self.kind, state: self.state, fault: self.last_fault };
        let process = ProcessKind::try_from(self.kind).map_err(|_| unknown)?;
        let state = ProcessState::try_from(self.state).map_err(|_| unknown)?;
        let fault = match self.last_fault {
            0 => None,
            code => {
                let fault = Fault::from_code(code).ok_or(unknown)?;
                Some((fault, fault.detail_of(self.fault_detail)))
            }
        };
        Ok(HealthReport { process, state, tick: self.tick, overruns: self.overruns, fault })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_is_decoded_once_into_its_process_state_and_fault_detail() {
        let mut h = Health::zeroed();
        h.kind = ProcessKind::Servo as u8;
        h.state = ProcessState::Fault as u8;
        h.set_fault_about(Fault::MotorStall, FaultDetail::Cable(13));
        let r = h.report().unwrap();
        assert_eq!((r.process, r.state), (ProcessKind::Servo, ProcessState::Fault));
        assert_eq!(r.fault, Some((Fault::MotorStall, FaultDetail::Cable(13))));
        h.kind = ProcessKind::Recorder as u8;
        h.set_fault_about(Fault::LogWrite, FaultDetail::OsError(28));
        assert_eq!(h.report().unwrap().fault, Some((Fault::LogWrite, FaultDetail::OsError(28))));
        h.set_fault_about(Fault::LogWrite, FaultDetail::None);
        assert_eq!(h.report().unwrap().fault, Some((Fault::LogWrite, FaultDetail::None)), "no OS error: removed");
        h.kind = ProcessKind::HalSim as u8;
        h.set_fault_about(Fault::Contact, FaultDetail::Contact { part: 4, obstacle: 2 });
        assert_eq!(h.report().unwrap().fault, Some((Fault::Contact, FaultDetail::Contact { part: 4, obstacle: 2 })));
        h.set_fault(Fault::SetpointHold);
        assert_eq!(h.report().unwrap().fault, Some((Fault::SetpointHold, FaultDetail::None)));
        h.last_fault = 0;
        assert_eq!(h.report().unwrap().fault, None);
        h.kind = 9;
        let e = h.report().unwrap_err();
        assert!(e.to_string().contains("kind 9"), "{e}");
    }
}

#[cfg(test)]
mod fault_tests {
    use super::*;

    /// The code a Health sample carries decodes back to its fault; 0 and codes no fault
    /// has (anything may be read from shared memory) to none.
    #[test]
    fn every_fault_code_round_trips_and_nothing_else_decodes() {
        for f in Fault::ALL {
            assert_eq!(Fault::from_code(f.code()), Some(f));
            let mut h = Health::zeroed();
            assert_eq!(h.fault(), None);
            h.set_fault(f);
            assert_eq!(h.fault(), Some(f));
        }
        for code in [0, 7, 9, 16, u32::MAX] {
            assert_eq!(Fault::from_code(code), None, "{code}");
        }
        let hardware: Vec<u32> = Fault::ALL.into_iter().filter(|f| f.is_hardware()).map(Fault::code).collect();
        assert_eq!(hardware, vec![10, 11, 12, 13, 14]);
    }
}
