//! The fault and injection vocabulary, parsed into types at the edge: the simulated
//! hardware faults (`--hw-fault` of the launcher, `--fault` and `--clock-stall` of
//! hal-sim and the emulated drives) and the launcher's process injections (`--inject`).
//! Here, in the message crate, so that the launcher and the evaluators check and pass
//! them on without linking the simulator.

use crate::ProcessKind;
use std::fmt;

/// A hardware fault that can be injected on one channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HardwareFault {
    /// The encoder count freezes.
    EncoderStuck,
    /// The encoder count jumps by `ENCODER_JUMP_COUNTS` (hal-sim).
    EncoderJump,
    /// The motor locks (gearhead or screw seized): no motion, the drive hits its current limit.
    MotorStall,
    /// The ESCON goes to its fault state: no torque, and it reads back as not enabled.
    DriveFault,
    /// The cable parts: its slider carries no tension, its joint loses one of three cables.
    CableBreak,
    /// The cable's EtherCAT drive loses its sync and drops out of OP (SAFE-OP + error,
    /// AL status code 0x001A): it stops, and the process data's working counter comes
    /// back short. A fault of the bus: emulated drives only (`--hal ethercat`).
    BusError,
    /// The cable's EtherCAT drive is of another product (its SII's product code one
    /// more than the config's): a bus built unlike its config, found at start-up
    /// whatever the tick. Emulated drives only.
    WrongDrive,
}

impl HardwareFault {
    pub const ALL: [HardwareFault; 7] = [
        Self::EncoderStuck,
        Self::EncoderJump,
        Self::MotorStall,
        Self::DriveFault,
        Self::CableBreak,
        Self::BusError,
        Self::WrongDrive,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::EncoderStuck => "encoder-stuck",
            Self::EncoderJump => "encoder-jump",
            Self::MotorStall => "motor-stall",
            Self::DriveFault => "drive-fault",
            Self::CableBreak => "cable-break",
            Self::BusError => "bus-error",
            Self::WrongDrive => "wrong-drive",
        }
    }

    /// Faults of the EtherCAT bus, which the simulated DAQ has not.
    pub fn needs_ethercat(self) -> bool {
        matches!(self, Self::BusError | Self::WrongDrive)
    }
}

/// A fault name no hardware fault has.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{0}' is not {names}", names = HardwareFault::ALL.map(HardwareFault::name).join(", "))]
pub struct UnknownFault(pub String);

impl std::str::FromStr for HardwareFault {
    type Err = UnknownFault;
    fn from_str(s: &str) -> Result<Self, UnknownFault> {
        Self::ALL.into_iter().find(|f| f.name() == s).ok_or_else(|| UnknownFault(s.into()))
    }
}

/// A fault on one cable from a tick on: (fault, cable 0-based, tick); the cable
/// [`STAGE_CHANNEL`] is an insertion stage's drive.
pub type ScheduledFault = (HardwareFault, usize, u64);

/// The channel `KIND:stage@TICK` names: an insertion stage's drive, which the hardware
/// and the servo place after the cables' (their channel 3N).
pub const STAGE_CHANNEL: usize = usize::MAX;

/// A fault's channel as its option writes it: the cable from 1, or `stage`.
pub fn channel_option(cable: usize) -> String {
    if cable == STAGE_CHANNEL {
        "stage".into()
    } else {
        (cable + 1).to_string()
    }
}

/// Channel `r` of an arm of `cables` cables in words: "cable 4", or (r = cables) "the
/// insertion stage".
pub fn channel_name(r: usize, cables: usize) -> String {
    if r == cables {
        "the insertion stage".into()
    } else {
        format!("cable {}", r + 1)
    }
}

/// An option that could not be read, naming it, its text and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{option} = '{text}': {why}")]
pub struct OptionError {
    pub option: &'static str,
    pub text: String,
    pub why: String,
}

impl OptionError {
    fn new(option: &'static str, text: &str, why: impl Into<String>) -> Self {
        Self { option, text: text.into(), why: why.into() }
    }
}

/// `KIND:CABLE@TICK` of `option`, CABLE counted from 1 (the paper's r) or `stage` (an
/// insertion stage's drive); the cable comes back 0-based, the stage as
/// [`STAGE_CHANNEL`].
pub fn parse_fault_of(option: &'static str, text: &str) -> Result<ScheduledFault, OptionError> {
    let bad = |why: String| OptionError::new(option, text, why);
    let expected = || bad("expected KIND:CABLE@TICK (CABLE from 1, or stage)".into());
    let (kind, rest) = text.split_once(':').ok_or_else(expected)?;
    let (cable, tick) = rest.split_once('@').ok_or_else(expected)?;
    let kind = kind.parse().map_err(|e: UnknownFault| bad(e.to_string()))?;
    let cable = match cable {
        "stage" => STAGE_CHANNEL,
        _ => match cable.parse::<usize>() {
            Ok(0) => return Err(bad("cables count from 1".into())),
            Ok(r) => r - 1,
            Err(_) => return Err(bad(format!("cable '{cable}' is not a number or 'stage'"))),
        },
    };
    let tick = tick.parse().map_err(|_| bad(format!("tick '{tick}' is not a number")))?;
    Ok((kind, cable, tick))
}

/// hal-sim's `--fault KIND:CABLE@TICK`.
pub fn parse_fault(text: &str) -> Result<ScheduledFault, OptionError> {
    parse_fault_of("--fault", text)
}

/// `TICK+MS` of `option`.
fn parse_stall_of(option: &'static str, text: &str, shown: &str) -> Result<(u64, u64), OptionError> {
    let bad = || OptionError::new(option, shown, "expected TICK+MS, both whole numbers");
    let (tick, ms) = text.split_once('+').ok_or_else(bad)?;
    Ok((tick.parse().map_err(|_| bad())?, ms.parse().map_err(|_| bad())?))
}

/// hal-sim's `--clock-stall TICK+MS`.
pub fn parse_clock_stall(text: &str) -> Result<(u64, u64), OptionError> {
    parse_stall_of("--clock-stall", text, text)
}

/// A simulated hardware fault the launcher passes on (`--hw-fault`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HwFault {
    /// `KIND:CABLE@TICK`: a fault on one cable's channel.
    Channel { fault: HardwareFault, cable: usize, tick: u64 },
    /// `clock-stall@TICK+MS`: the DAQ's sample clock stops for MS ms (real time only).
    ClockStall { tick: u64, ms: u64 },
}

/// The launcher's `--hw-fault`.
pub fn parse_hw_fault(text: &str) -> Result<HwFault, OptionError> {
    match text.strip_prefix("clock-stall@") {
        Some(when) => parse_stall_of("--hw-fault", when, text).map(|(tick, ms)| HwFault::ClockStall { tick, ms }),
        None => parse_fault_of("--hw-fault", text).map(|(fault, cable, tick)| HwFault::Channel { fault, cable, tick }),
    }
}

impl HwFault {
    /// The simulator's option that injects it, and its value.
    pub fn simulator_args(&self) -> [String; 2] {
        match *self {
            HwFault::Channel { .. } => ["--fault".into(), self.to_string()],
            HwFault::ClockStall { tick, ms } => ["--clock-stall".into(), format!("{tick}+{ms}")],
        }
    }
}

impl fmt::Display for HwFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            HwFault::Channel { fault, cable, tick } => write!(f, "{}:{}@{tick}", fault.name(), channel_option(cable)),
            HwFault::ClockStall { tick, ms } => write!(f, "clock-stall@{tick}+{ms}"),
        }
    }
}

/// What an injection does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// SIGKILL the process.
    Kill,
    /// SIGSTOP it, SIGCONT after this many milliseconds.
    Stop { ms: u64 },
    /// Pull the EtherCAT cable (`--hal ethercat`'s veth, the drives' end down) for good.
    Unplug,
}

/// What an injection acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Process(ProcessKind),
    /// The EtherCAT cable between the master and the drives.
    EthercatCable,
}

/// The `--inject` target that is the EtherCAT cable, not a process.
pub const ETHERCAT_CABLE: &str = "ethercat";

impl Target {
    pub fn name(self) -> &'static str {
        match self {
            Target::Process(kind) => kind.name(),
            Target::EthercatCable => ETHERCAT_CABLE,
        }
    }
}

/// A process fault the launcher injects at a tick (`--inject`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Injection {
    pub target: Target,
    pub tick: u64,
    pub action: Action,
}

pub fn parse_injection(text: &str) -> Result<Injection, OptionError> {
    let form = format!("expected kill:PROCESS@TICK, stop:PROCESS@TICK+MS or unplug:{ETHERCAT_CABLE}@TICK");
    let bad = || OptionError::new("--inject", text, form.clone());
    let (action, rest) = text.split_once(':').ok_or_else(bad)?;
    let (target, when) = rest.split_once('@').ok_or_else(bad)?;
    if action == "unplug" {
        if target != ETHERCAT_CABLE {
            return Err(OptionError::new(
                "--inject",
                text,
                format!("only the EtherCAT cable unplugs ('{ETHERCAT_CABLE}')"),
            ));
        }
        let tick = when.parse().map_err(|_| bad())?;
        return Ok(Injection { target: Target::EthercatCable, tick, action: Action::Unplug });
    }
    let kind = ProcessKind::from_name(target)
        .ok_or_else(|| OptionError::new("--inject", text, format!("no process '{target}'")))?;
    let (tick, action) = match action {
        "kill" => (when.parse().map_err(|_| bad())?, Action::Kill),
        "stop" => {
            let (t, ms) = when.split_once('+').ok_or_else(bad)?;
            (t.parse().map_err(|_| bad())?, Action::Stop { ms: ms.parse().map_err(|_| bad())? })
        }
        _ => return Err(bad()),
    };
    Ok(Injection { target: Target::Process(kind), tick, action })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hardware_faults_are_read_into_types_naming_the_option() {
        let f = parse_hw_fault("motor-stall:14@2000").unwrap();
        assert_eq!(f, HwFault::Channel { fault: HardwareFault::MotorStall, cable: 13, tick: 2000 });
        assert_eq!(f.to_string(), "motor-stall:14@2000");
        assert_eq!(f.simulator_args(), ["--fault".to_string(), "motor-stall:14@2000".into()]);
        let stall = parse_hw_fault("clock-stall@2000+100").unwrap();
        assert_eq!(stall, HwFault::ClockStall { tick: 2000, ms: 100 });
        assert_eq!(stall.simulator_args(), ["--clock-stall".to_string(), "2000+100".into()]);
        let e = parse_hw_fault("motor-stal:14@2000").unwrap_err().to_string();
        assert!(e.contains("--hw-fault = 'motor-stal:14@2000'") && e.contains("'motor-stal'"), "{e}");
        let e = parse_hw_fault("clock-stall@2000").unwrap_err().to_string();
        assert!(e.contains("--hw-fault = 'clock-stall@2000'") && e.contains("TICK+MS"), "{e}");
        assert!(parse_hw_fault("drive-fault:0@5").unwrap_err().to_string().contains("count from 1"));
        assert!(parse_fault("cable-break:x@5").unwrap_err().to_string().starts_with("--fault = 'cable-break:x@5'"));
        // An insertion stage's drive is named `stage`, and passed on so.
        let f = parse_hw_fault("drive-fault:stage@3000").unwrap();
        assert_eq!(f, HwFault::Channel { fault: HardwareFault::DriveFault, cable: STAGE_CHANNEL, tick: 3000 });
        assert_eq!(f.simulator_args(), ["--fault".to_string(), "drive-fault:stage@3000".into()]);
        assert_eq!((channel_name(15, 15), channel_name(3, 15)), ("the insertion stage".into(), "cable 4".into()));
        for fault in HardwareFault::ALL {
            assert_eq!(fault.name().parse::<HardwareFault>(), Ok(fault));
        }
    }

    #[test]
    fn simulator_fault_options_parse_and_name_what_is_wrong() {
        assert_eq!(parse_fault("motor-stall:3@1200"), Ok((HardwareFault::MotorStall, 2, 1200)));
        let refused = |text: &str, why: &str| {
            let e = parse_fault(text).expect_err(text).to_string();
            assert!(e.contains(text) && e.contains(why), "{text}: {e}");
        };
        refused("motor-stal:3@1200", "motor-stal");
        refused("motor-stall:0@1200", "count from 1");
        refused("motor-stall:x@1200", "'x' is not a number");
        refused("motor-stall:3", "KIND:CABLE@TICK");
        assert_eq!(parse_clock_stall("500+20"), Ok((500, 20)));
        assert!(parse_clock_stall("500-20").unwrap_err().to_string().contains("TICK+MS"));
    }

    #[test]
    fn injections_name_the_process_and_the_form() {
        let kill = parse_injection("kill:servo@2000").unwrap();
        assert_eq!(kill.target, Target::Process(ProcessKind::Servo));
        assert_eq!(parse_injection("stop:planner@2000+100").unwrap().action, Action::Stop { ms: 100 });
        let e = |text| parse_injection(text).unwrap_err().to_string();
        assert!(e("kill:servoo@2000").contains("no process 'servoo'"));
        assert!(e("kill:servo").contains("expected kill:PROCESS@TICK"));
        assert_eq!(parse_injection("unplug:ethercat@2000").unwrap().target, Target::EthercatCable);
        assert!(e("unplug:servo@2000").contains("only the EtherCAT cable"));
    }
}
