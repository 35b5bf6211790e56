//! The CiA 402 (IEC 61800-7-201) drive state machine: the controlword's commands, the
//! statusword's states, and the fault reaction. Pure logic, stepped once per cycle.

/// The power drive system's states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

/// Statusword bits beyond the state's: voltage enabled, remote (the controlword is
/// obeyed over the bus).
const VOLTAGE_ENABLED: u16 = 0x0010;
const REMOTE: u16 = 0x0200;

impl State {
    /// The statusword (bits 0-6 the state, 4 voltage, 9 remote).
    pub fn statusword(self) -> u16 {
        let bits = match self {
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021 | VOLTAGE_ENABLED,
            State::SwitchedOn => 0x0023 | VOLTAGE_ENABLED,
            State::OperationEnabled => 0x0027 | VOLTAGE_ENABLED,
            State::QuickStopActive => 0x0007 | VOLTAGE_ENABLED,
            State::FaultReactionActive => 0x000F | VOLTAGE_ENABLED,
            State::Fault => 0x0008 | VOLTAGE_ENABLED,
        };
        bits | REMOTE
    }

    /// The power stage drives the motor (the speed loop runs).
    pub fn torque_on(self) -> bool {
        matches!(self, State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive)
    }
}

/// One drive's state machine.
#[derive(Debug, Clone)]
pub struct Machine {
    pub state: State,
    /// The fault's error code (object 0x603F), 0 when none.
    pub error_code: u16,
    last_controlword: u16,
}

impl Default for Machine {
    fn default() -> Self {
        Self { state: State::SwitchOnDisabled, error_code: 0, last_controlword: 0 }
    }
}

impl Machine {
    /// Apply this cycle's controlword. `stopped`: the motor has come to rest (ends a
    /// quick stop or a fault reaction).
    pub fn step(&mut self, controlword: u16, stopped: bool) {
        use State::*;
        let fault_reset = controlword & 0x0080 != 0 && self.last_controlword & 0x0080 == 0;
        self.last_controlword = controlword;
        let cmd = controlword & 0x000F;
        let disable_voltage = cmd & 0x0002 == 0;
        let quick_stop = !disable_voltage && cmd & 0x0004 == 0;
        let shutdown = cmd & 0x0007 == 0x0006;
        let switch_on = cmd & 0x0007 == 0x0007;
        let enable = cmd == 0x000F;
        self.state = match self.state {
            FaultReactionActive if stopped => Fault,
            FaultReactionActive => FaultReactionActive,
            Fault if fault_reset => {
                self.error_code = 0;
                SwitchOnDisabled
            }
            Fault => Fault,
            _ if disable_voltage => SwitchOnDisabled,
            OperationEnabled if quick_stop => QuickStopActive,
            QuickStopActive if stopped => SwitchOnDisabled,
            QuickStopActive => QuickStopActive,
            _ if quick_stop => SwitchOnDisabled,
            SwitchOnDisabled if shutdown => ReadyToSwitchOn,
            SwitchOnDisabled => SwitchOnDisabled,
            ReadyToSwitchOn if enable => OperationEnabled,
            ReadyToSwitchOn if switch_on => SwitchedOn,
            ReadyToSwitchOn => ReadyToSwitchOn,
            SwitchedOn if enable => OperationEnabled,
            SwitchedOn if shutdown => ReadyToSwitchOn,
            SwitchedOn => SwitchedOn,
            OperationEnabled if shutdown => ReadyToSwitchOn,
            OperationEnabled if switch_on && !enable => SwitchedOn,
            OperationEnabled => OperationEnabled,
        };
    }

    /// A fault (error code `code`): the drive stops the motor, then sits in Fault until
    /// the master resets it. A second fault keeps the first code.
    pub fn fault(&mut self, code: u16) {
        if !matches!(self.state, State::Fault | State::FaultReactionActive) {
            self.state = if self.state.torque_on() { State::FaultReactionActive } else { State::Fault };
            self.error_code = code;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_enable_sequence_quick_stop_and_fault_reset() {
        let mut m = Machine::default();
        assert_eq!(m.state.statusword() & 0x4F, 0x40);
        m.step(0x0006, true);
        assert_eq!(m.state, State::ReadyToSwitchOn);
        m.step(0x0007, true);
        assert_eq!(m.state, State::SwitchedOn);
        m.step(0x000F, true);
        assert_eq!((m.state, m.state.statusword() & 0x6F), (State::OperationEnabled, 0x27));
        // Quick stop: active until the motor stops, then switch-on disabled.
        m.step(0x000B, false);
        assert_eq!(m.state, State::QuickStopActive);
        m.step(0x000B, true);
        assert_eq!(m.state, State::SwitchOnDisabled);
        // A fault while enabled: reaction, then fault; a reset edge clears it.
        for cw in [0x06, 0x0F] {
            m.step(cw, true);
        }
        m.fault(0x2310);
        assert_eq!(m.state, State::FaultReactionActive);
        m.step(0x000F, true);
        assert_eq!((m.state, m.error_code), (State::Fault, 0x2310));
        m.step(0x008F, true);
        assert_eq!((m.state, m.error_code), (State::SwitchOnDisabled, 0));
        // Enabling from switch-on disabled in one step is refused.
        m.step(0x000F, true);
        assert_eq!(m.state, State::SwitchOnDisabled);
    }
}
