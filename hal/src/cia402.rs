//! The master's side of CiA 402: which controlword brings a drive from the state its
//! statusword shows towards the one wanted (enabled or not), and what the statusword
//! says.

/// A drive's CiA 402 state, from its statusword (bits 0-3, 5, 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl DriveState {
    pub fn of(statusword: u16) -> Self {
        match statusword & 0x006F {
            s if s & 0x004F == 0x0000 => Self::NotReadyToSwitchOn,
            s if s & 0x004F == 0x0040 => Self::SwitchOnDisabled,
            0x0021 => Self::ReadyToSwitchOn,
            0x0023 => Self::SwitchedOn,
            0x0027 => Self::OperationEnabled,
            0x0007 => Self::QuickStopActive,
            s if s & 0x004F == 0x000F => Self::FaultReactionActive,
            s if s & 0x004F == 0x0008 => Self::Fault,
            _ => Self::NotReadyToSwitchOn,
        }
    }
}

/// Controlwords.
pub mod controlword {
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const FAULT_RESET: u16 = 0x0080;
    /// Enable operation with bit 4, homing operation start (in homing mode).
    pub const HOMING_START: u16 = 0x001F;
}

/// Homing mode (0x6060 = 6): its methods on a limit switch without an index pulse, and
/// the statusword's homing bits.
pub mod homing {
    pub const MODE: u8 = 6;
    pub const ON_NEGATIVE_LIMIT: i8 = 17;
    pub const ON_POSITIVE_LIMIT: i8 = 18;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const ATTAINED: u16 = 1 << 12;
    pub const ERROR: u16 = 1 << 13;
}

/// The controlword that moves a drive in `state` one step towards operation enabled
/// (`enable`) or towards switched on (not enabled: no torque, ready at once). A drive
/// in Fault gets a fault reset only when `reset` is asked (the reset is an edge: the
/// caller alternates it with 0).
pub fn next_controlword(state: DriveState, enable: bool, reset: bool) -> u16 {
    use controlword::*;
    match state {
        DriveState::Fault if reset => FAULT_RESET,
        DriveState::Fault | DriveState::FaultReactionActive | DriveState::NotReadyToSwitchOn => DISABLE_VOLTAGE,
        DriveState::SwitchOnDisabled => SHUTDOWN,
        DriveState::ReadyToSwitchOn => SWITCH_ON,
        DriveState::SwitchedOn if enable => ENABLE_OPERATION,
        DriveState::SwitchedOn => SWITCH_ON,
        DriveState::OperationEnabled if enable => ENABLE_OPERATION,
        DriveState::OperationEnabled => SWITCH_ON,
        DriveState::QuickStopActive => QUICK_STOP,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuswords_read_as_their_states_and_the_sequence_enables() {
        assert_eq!(DriveState::of(0x0240), DriveState::SwitchOnDisabled);
        assert_eq!(DriveState::of(0x0231), DriveState::ReadyToSwitchOn);
        assert_eq!(DriveState::of(0x0233), DriveState::SwitchedOn);
        assert_eq!(DriveState::of(0x0237), DriveState::OperationEnabled);
        assert_eq!(DriveState::of(0x0217), DriveState::QuickStopActive);
        assert_eq!(DriveState::of(0x0218), DriveState::Fault);
        assert_eq!(DriveState::of(0x021F), DriveState::FaultReactionActive);
        let seq: Vec<u16> = [DriveState::SwitchOnDisabled, DriveState::ReadyToSwitchOn, DriveState::SwitchedOn]
            .iter()
            .map(|s| next_controlword(*s, true, false))
            .collect();
        assert_eq!(seq, [0x06, 0x07, 0x0F]);
        assert_eq!(next_controlword(DriveState::Fault, true, false), 0);
        assert_eq!(next_controlword(DriveState::Fault, true, true), 0x80);
        assert_eq!(next_controlword(DriveState::OperationEnabled, false, false), 0x07);
    }
}
