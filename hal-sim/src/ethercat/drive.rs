//! One emulated EPOS4: its object dictionary (identity, PDO mapping and assignment,
//! the CiA 402 objects it is driven by), the PDO images it packs and unpacks, and its
//! per-cycle behaviour in front of one channel of the plant: controlword through the
//! state machine, target velocity (CSV) or position (CSP) to the speed loop's set
//! value, encoder, velocity and current back; and homing mode (0x6060 = 6) on a limit
//! switch, for an insertion stage's drive.

use super::cia402::{Machine, State};
use super::coe::{abort, Dictionary, DownloadCheck};
use super::sii::{Identity, DEVICE_NAME, PROCESS_DATA_MAX};
use cdhrm_shared::config::{DriveMode, EthercatConfig, HardwareConfig};

/// The objects a master maps (index, subindex, bytes) and which direction they go.
const RX_MAPPABLE: [(u16, u8, usize); 5] =
    [(0x6040, 0, 2), (0x60FF, 0, 4), (0x607A, 0, 4), (0x60FE, 1, 4), (0x6060, 0, 1)];
const TX_MAPPABLE: [(u16, u8, usize); 7] =
    [(0x6041, 0, 2), (0x6064, 0, 4), (0x606C, 0, 4), (0x30D1, 2, 4), (0x603F, 0, 2), (0x60FD, 0, 4), (0x6061, 0, 1)];

/// CiA 402 error codes the drive raises.
pub mod error_code {
    /// Continuous over-current: the current held at its limit (a stalled motor).
    pub const OVER_CURRENT: u16 = 0x2310;
    /// The power stage's own fault (the injected `drive-fault`).
    pub const POWER_STAGE: u16 = 0x2320;
    /// Following error (CSP): the position left the following-error window.
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// Homing ran into the limit switch it was not searching (a switch wired to the
    /// other input, or a method of the wrong direction). The emulation's own code, in
    /// CiA 402's 0x8A00 group (positioning controller): a real EPOS4's may differ.
    pub const HOMING_ERROR: u16 = 0x8A80;
    /// The process data stopped (the sync-manager watchdog).
    pub const COMMUNICATION: u16 = 0x8130;
}

/// How long the current may sit at its limit before the drive faults, s.
const OVER_CURRENT_S: f64 = 0.2;
/// CSP position loop gain, 1/s (the drive's own).
const POSITION_GAIN: f64 = 60.0;

/// What one cycle asks of the plant's channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demand {
    /// Slider speed set value, m/s (the drive's speed loop follows it).
    pub speed_m_s: f64,
    pub torque_on: bool,
    /// The drive's first digital output (the gripper, on the first drive).
    pub output_0: bool,
}

/// What the plant's channel reads back.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measured {
    pub counts: i64,
    pub speed_m_s: f64,
    pub current_a: f64,
    pub stopped: bool,
    pub power_stage_fault: bool,
    pub at_current_limit: bool,
    /// The limit switches on the drive's digital inputs (0x60FD bits 0 and 1), in the
    /// drive's own direction: an insertion stage's at its retracted end.
    pub negative_limit: bool,
    pub positive_limit: bool,
}

/// Homing methods (0x6098) this drive runs: on the negative or the positive limit
/// switch, without an index pulse (CiA 402 methods 17 and 18): out at the search speed
/// (0x6099:01) until the switch, back at the zero speed (0x6099:02) until it releases;
/// that edge is the home, where the position becomes the home offset (0x607C).
pub const HOMING_ON_NEGATIVE_LIMIT: i8 = 17;
pub const HOMING_ON_POSITIVE_LIMIT: i8 = 18;

/// Statusword bits in homing mode.
pub mod homing_status {
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const ATTAINED: u16 = 1 << 12;
    pub const ERROR: u16 = 1 << 13;
}

/// Where a homing run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Homing {
    Idle,
    /// Out towards the switch.
    Search,
    /// Back off it, slowly, until it releases.
    Release,
    Attained,
    Failed,
}

/// A drive's mapping: (index, subindex, bytes) in order.
type Layout = Vec<(u16, u8, usize)>;

#[derive(Debug, Clone)]
pub struct Drive {
    pub dict: Dictionary,
    pub machine: Machine,
    rx: Layout,
    tx: Layout,
    direction: f64,
    counts_per_m: f64,
    /// Motor rpm per m/s of slider, over the velocity unit.
    velocity_units_per_m_s_at_unit_rpm: f64,
    dt: f64,
    last_target_position: Option<i32>,
    over_current_s: f64,
    homing: Homing,
    /// Homing's start is controlword bit 4's rising edge.
    homing_start_bit: bool,
    /// Counts added to the encoder's since homing set the home.
    position_offset: i64,
}

impl Drive {
    /// A drive of identity `id`, wired to a cable with `direction` (+1 or -1), cycling at
    /// `rate_hz`.
    pub fn new(id: Identity, ec: &EthercatConfig, hw: &HardwareConfig, direction: f64, rate_hz: f64) -> Self {
        let mut d = Dictionary::default();
        d.add(0x1000, 0, &0x0002_0192u32.to_le_bytes(), false);
        d.add(0x1008, 0, DEVICE_NAME.as_bytes(), false);
        d.add(0x1018, 0, &[4], false);
        for (sub, v) in [(1, id.vendor_id), (2, id.product_code), (3, id.revision), (4, id.serial)] {
            d.add(0x1018, sub, &v.to_le_bytes(), false);
        }
        // Four PDOs each way (as an EPOS4); by default the first carries controlword and
        // target velocity out, statusword and position in, the others nothing.
        let default_rx = [0x6040_0010u32, 0x60FF_0020];
        let default_tx = [0x6041_0010u32, 0x6064_0020];
        for (pdo, entries) in (0..4u16).flat_map(|k| {
            let (rx, tx): (&[u32], &[u32]) = if k == 0 { (&default_rx, &default_tx) } else { (&[], &[]) };
            [(0x1600 + k, rx), (0x1A00 + k, tx)]
        }) {
            d.add(pdo, 0, &[entries.len() as u8], true);
            for sub in 1..=8u8 {
                let v = entries.get(usize::from(sub) - 1).copied().unwrap_or(0);
                d.add(pdo, sub, &v.to_le_bytes(), true);
            }
        }
        for (assign, pdo) in [(0x1C12u16, 0x1600u16), (0x1C13, 0x1A00)] {
            d.add(assign, 0, &[1], true);
            d.add(assign, 1, &pdo.to_le_bytes(), true);
        }
        d.add(0x1C00, 0, &[4], false);
        for (sub, kind) in [(1u8, 1u8), (2, 2), (3, 3), (4, 4)] {
            d.add(0x1C00, sub, &[kind], false);
        }
        // Sync: 0 free run, 2 DC SYNC0; the cycle time, ns.
        for sm in [0x1C32u16, 0x1C33] {
            d.add(sm, 1, &0u16.to_le_bytes(), true);
            d.add(sm, 2, &((1e9 / rate_hz) as u32).to_le_bytes(), true);
            d.add(sm, 4, &0x0005u16.to_le_bytes(), false);
        }
        for (index, sub, bytes) in RX_MAPPABLE.iter().chain(TX_MAPPABLE.iter()) {
            d.add(*index, *sub, &vec![0; *bytes], RX_MAPPABLE.iter().any(|m| (m.0, m.1) == (*index, *sub)));
        }
        d.add(0x60FE, 0, &[1], false);
        // Homing: method, speeds (search, zero; velocity units), acceleration, offset.
        d.add(0x6098, 0, &[HOMING_ON_NEGATIVE_LIMIT as u8], true);
        d.add(0x6099, 0, &[2], false);
        d.add(0x6099, 1, &0u32.to_le_bytes(), true);
        d.add(0x6099, 2, &0u32.to_le_bytes(), true);
        d.add(0x609A, 0, &0u32.to_le_bytes(), true);
        d.add(0x607C, 0, &0i32.to_le_bytes(), true);
        d.add(0x6065, 0, &2000u32.to_le_bytes(), true);
        d.add(0x6502, 0, &0x0000_0180u32.to_le_bytes(), false);
        // Velocity unit (0x60A9): rpm (0x00B44700) by default, 0xFDB44700 milli-rpm.
        d.add(0x60A9, 0, &0x00B4_4700u32.to_le_bytes(), true);
        // Stored as the master writes it; the plant keeps hardware.drive_current_limit_a
        // (one limit for every channel).
        let limit_ma = (hw.drive_current_limit_a * 1000.0) as u32;
        d.add(0x3001, 1, &limit_ma.to_le_bytes(), true);
        d.add(0x3001, 2, &limit_ma.to_le_bytes(), true);
        let mut drive = Self {
            dict: d,
            machine: Machine::default(),
            rx: Vec::new(),
            tx: Vec::new(),
            direction,
            counts_per_m: 1.0 / hw.encoder_resolution_m,
            velocity_units_per_m_s_at_unit_rpm: ec.velocity_units_per_m_s(hw) * ec.velocity_unit_rpm,
            dt: 1.0 / rate_hz,
            last_target_position: None,
            over_current_s: 0.0,
            homing: Homing::Idle,
            homing_start_bit: false,
            position_offset: 0,
        };
        drive.set_mode(ec.mode);
        drive
    }

    fn set_mode(&mut self, mode: DriveMode) {
        let code = match mode {
            DriveMode::Csv => 9,
            DriveMode::Csp => 8,
        };
        self.dict.set(0x6060, 0, &[code]);
    }

    /// The velocity unit in rpm, from 0x60A9's prefix (10^prefix rpm).
    fn velocity_unit_rpm(&self) -> f64 {
        let prefix = (self.dict.u32(0x60A9, 0) >> 24) as u8 as i8;
        10f64.powi(i32::from(prefix))
    }

    fn velocity_units_per_m_s(&self) -> f64 {
        self.velocity_units_per_m_s_at_unit_rpm / self.velocity_unit_rpm()
    }

    /// The mapping of the PDOs assigned to `assign` (0x1C12 or 0x1C13).
    fn layout(&self, assign: u16) -> Layout {
        let mut out = Vec::new();
        for k in 1..=self.dict.u32(assign, 0) as u8 {
            let pdo = self.dict.u32(assign, k) as u16;
            for sub in 1..=self.dict.u32(pdo, 0) as u8 {
                let entry = self.dict.u32(pdo, sub);
                out.push(((entry >> 16) as u16, (entry >> 8) as u8, (entry & 0xFF) as usize / 8));
            }
        }
        out
    }

    /// The process image sizes the mapping gives, (outputs, inputs) bytes.
    pub fn image_sizes(&self) -> (usize, usize) {
        let size = |l: Layout| l.iter().map(|e| e.2).sum();
        (size(self.layout(0x1C12)), size(self.layout(0x1C13)))
    }

    /// PRE-OP to SAFE-OP: the mapping is fixed from now on.
    pub fn start_process_data(&mut self) {
        self.rx = self.layout(0x1C12);
        self.tx = self.layout(0x1C13);
        self.last_target_position = None;
    }

    /// The master left OP (or its process data stopped): the outputs are no longer
    /// valid, and an enabled drive stops (its fault reaction).
    pub fn outputs_lost(&mut self, code: Option<u16>) {
        match code {
            Some(code) => self.machine.fault(code),
            None if self.machine.state.torque_on() => self.machine.state = State::QuickStopActive,
            None => {}
        }
    }

    /// A cycle's start: the outputs the master wrote (None: outside OP, held at safe
    /// values) through the state machine, against the channel as it is now; what the
    /// channel is asked to do over the cycle.
    pub fn command(&mut self, outputs: Option<&[u8]>, m: &Measured) -> Demand {
        let mut at = 0;
        if let Some(out) = outputs {
            for &(index, sub, n) in &self.rx {
                if let Some(bytes) = out.get(at..at + n) {
                    self.dict.set(index, sub, bytes);
                }
                at += n;
            }
        }
        let controlword = if outputs.is_some() { self.dict.u32(0x6040, 0) as u16 } else { 0x0002 };
        if m.power_stage_fault {
            self.machine.fault(error_code::POWER_STAGE);
        }
        self.over_current_s = if m.at_current_limit { self.over_current_s + self.dt } else { 0.0 };
        if self.over_current_s >= OVER_CURRENT_S {
            self.machine.fault(error_code::OVER_CURRENT);
        }
        let position = self.position(m);
        let mode = self.dict.i32(0x6060, 0) as i8;
        if mode == 8 && self.machine.state == State::OperationEnabled {
            let target = self.dict.i32(0x607A, 0);
            if (i64::from(target) - i64::from(position)).unsigned_abs() > u64::from(self.dict.u32(0x6065, 0)) {
                self.machine.fault(error_code::FOLLOWING_ERROR);
            }
        }
        self.machine.step(controlword, m.stopped);
        let state = self.machine.state;
        let start_bit = controlword & 0x0010 != 0;
        let homing_speed = if mode == 6 && state == State::OperationEnabled {
            self.home(start_bit, m)
        } else {
            if self.homing != Homing::Attained {
                self.homing = Homing::Idle;
            }
            0.0
        };
        self.homing_start_bit = start_bit;
        let speed_m_s = match state {
            State::OperationEnabled if mode == 6 => self.direction * homing_speed,
            State::OperationEnabled if mode == 9 => {
                self.direction * f64::from(self.dict.i32(0x60FF, 0)) / self.velocity_units_per_m_s()
            }
            State::OperationEnabled if mode == 8 => {
                let target = self.dict.i32(0x607A, 0);
                let feed = self.last_target_position.map_or(0.0, |last| f64::from(target - last) / self.dt);
                self.last_target_position = Some(target);
                let counts_per_s = feed + POSITION_GAIN * f64::from(target - position);
                self.direction * counts_per_s / self.counts_per_m
            }
            _ => 0.0,
        };
        if state != State::OperationEnabled {
            self.last_target_position = None;
        }
        Demand { speed_m_s, torque_on: state.torque_on(), output_0: self.dict.u32(0x60FE, 1) & 0x0001_0000 != 0 }
    }

    /// One cycle of homing (its start on bit 4's rising edge, its halt when bit 4
    /// drops); the speed it asks, m/s in the drive's direction.
    fn home(&mut self, start_bit: bool, m: &Measured) -> f64 {
        let method = self.dict.i32(0x6098, 0) as i8;
        let towards = if method == HOMING_ON_NEGATIVE_LIMIT { -1.0 } else { 1.0 };
        let (on_switch, on_other) =
            if towards < 0.0 { (m.negative_limit, m.positive_limit) } else { (m.positive_limit, m.negative_limit) };
        if start_bit && !self.homing_start_bit {
            self.homing = if on_switch { Homing::Release } else { Homing::Search };
        }
        if !start_bit && matches!(self.homing, Homing::Search | Homing::Release) {
            self.homing = Homing::Idle;
        }
        if on_other && matches!(self.homing, Homing::Search | Homing::Release) {
            self.homing = Homing::Failed;
            self.machine.fault(error_code::HOMING_ERROR);
        }
        let speed = |sub: u8| f64::from(self.dict.u32(0x6099, sub)) / self.velocity_units_per_m_s();
        match self.homing {
            Homing::Search if on_switch => {
                self.homing = Homing::Release;
                0.0
            }
            Homing::Search => towards * speed(1),
            Homing::Release if !on_switch => {
                // The edge: the home, where the position reads the home offset.
                let raw = (m.counts as f64 * self.direction) as i64;
                self.position_offset = i64::from(self.dict.i32(0x607C, 0)) - raw;
                self.homing = Homing::Attained;
                0.0
            }
            Homing::Release => -towards * speed(2),
            Homing::Idle | Homing::Attained | Homing::Failed => 0.0,
        }
    }

    fn position(&self, m: &Measured) -> i32 {
        ((m.counts as f64 * self.direction) as i64 + self.position_offset) as i32
    }

    /// The cycle's end: the channel as it is after it, latched into the inputs the next
    /// frame reads.
    pub fn latch(&mut self, m: &Measured, inputs: &mut [u8]) {
        let state = self.machine.state;
        let mode = self.dict.i32(0x6060, 0) as i8;
        let mode_display = if state == State::OperationEnabled { mode } else { 0 };
        self.dict.set(0x6061, 0, &[mode_display as u8]);
        let homing_bits = match self.homing {
            _ if mode != 6 => 0,
            Homing::Attained => homing_status::ATTAINED | homing_status::TARGET_REACHED,
            Homing::Failed => homing_status::ERROR,
            Homing::Idle => homing_status::TARGET_REACHED,
            Homing::Search | Homing::Release => 0,
        };
        self.dict.set(0x6041, 0, &(state.statusword() | homing_bits).to_le_bytes());
        let limits = u32::from(m.negative_limit) | u32::from(m.positive_limit) << 1;
        self.dict.set(0x60FD, 0, &limits.to_le_bytes());
        self.dict.set(0x603F, 0, &self.machine.error_code.to_le_bytes());
        self.dict.set(0x6064, 0, &self.position(m).to_le_bytes());
        let velocity = (m.speed_m_s * self.direction * self.velocity_units_per_m_s()).round() as i32;
        self.dict.set(0x606C, 0, &velocity.to_le_bytes());
        self.dict.set(0x30D1, 2, &((m.current_a * 1000.0 * self.direction).round() as i32).to_le_bytes());
        let mut at = 0;
        for &(index, sub, n) in &self.tx {
            if let (Some(dst), Some(src)) = (inputs.get_mut(at..at + n), self.dict.get(index, sub)) {
                dst.copy_from_slice(&src[..n]);
            }
            at += n;
        }
    }
}

/// The checks a download passes before it is stored; `pre_op`: the drive is in PRE-OP
/// (mappings and assignments change only there).
pub struct Checks {
    pub pre_op: bool,
}

impl DownloadCheck for Checks {
    fn check(&self, dict: &Dictionary, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let word = |d: &[u8]| d.iter().rev().fold(0u32, |acc, b| (acc << 8) | u32::from(*b));
        let value = word(data);
        let mapping = matches!(index, 0x1600..=0x1603 | 0x1A00..=0x1A03);
        let assignment = matches!(index, 0x1C12 | 0x1C13);
        if (mapping || assignment) && !self.pre_op {
            return Err(abort::WRONG_STATE);
        }
        if mapping && sub == 0 {
            if value > 8 {
                return Err(abort::VALUE_RANGE);
            }
            let table = if index < 0x1A00 { &RX_MAPPABLE[..] } else { &TX_MAPPABLE[..] };
            let mut bytes = 0;
            for k in 1..=value as u8 {
                let e = dict.u32(index, k);
                let (i, s, bits) = ((e >> 16) as u16, (e >> 8) as u8, e & 0xFF);
                match table.iter().find(|m| (m.0, m.1) == (i, s)) {
                    Some(m) if m.2 as u32 * 8 == bits => bytes += m.2,
                    // 0x06040041: the object cannot be mapped into the PDO.
                    _ => return Err(0x0604_0041),
                }
            }
            if bytes > usize::from(PROCESS_DATA_MAX) {
                // 0x06040042: the number and length of the mapped objects exceed the PDO.
                return Err(0x0604_0042);
            }
        }
        if assignment && sub > 0 && value != 0 {
            let base = if index == 0x1C12 { 0x1600 } else { 0x1A00 };
            if !(base..base + 4).contains(&value) {
                return Err(abort::VALUE_RANGE);
            }
        }
        if index == 0x60A9 && !matches!(value, 0x00B4_4700 | 0xFDB4_4700 | 0xFEB4_4700 | 0xFFB4_4700) {
            return Err(abort::VALUE_RANGE);
        }
        if index == 0x6060 && !matches!(value as u8, 6 | 8 | 9) {
            return Err(abort::VALUE_RANGE);
        }
        if index == 0x6098 && !matches!(value as u8 as i8, HOMING_ON_NEGATIVE_LIMIT | HOMING_ON_POSITIVE_LIMIT) {
            return Err(abort::VALUE_RANGE);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::Config;

    /// A drive of `direction` in homing mode by `method`, in front of a slider that
    /// starts `start_m` out from a limit switch made behind 0 (on the drive's negative
    /// input when +1, its positive when -1, as an insertion stage's): (whether it homed,
    /// where the slider ended, m, the position it read there, counts, the error code).
    fn home(direction: f64, method: i8, start_m: f64) -> (bool, f64, i32, u16) {
        let c = Config::default();
        let id = Identity { vendor_id: 0xFB, product_code: 1, revision: 1, serial: 1 };
        let mut d = Drive::new(id, &c.ethercat, &c.hardware, direction, 1000.0);
        d.start_process_data();
        d.dict.set(0x6060, 0, &[6]);
        d.dict.set(0x6098, 0, &[method as u8]);
        let units = d.velocity_units_per_m_s();
        d.dict.set(0x6099, 1, &((0.02 * units) as u32).to_le_bytes());
        d.dict.set(0x6099, 2, &((0.002 * units) as u32).to_le_bytes());
        let (mut x, dt, res) = (start_m, 1e-3, c.hardware.encoder_resolution_m);
        let measured = |x: f64| Measured {
            counts: ((x - start_m) / res).floor() as i64,
            negative_limit: x < 0.0 && direction > 0.0,
            positive_limit: x < 0.0 && direction < 0.0,
            stopped: true,
            ..Measured::default()
        };
        let mut inputs = [0u8; 6];
        for k in 0..20_000 {
            let cw: u16 = [0x06, 0x07, 0x0F].get(k).copied().unwrap_or(0x1F);
            let mut out = [0u8; 6];
            out[..2].copy_from_slice(&cw.to_le_bytes());
            let demand = d.command(Some(&out), &measured(x));
            if demand.torque_on {
                x += demand.speed_m_s * dt;
            }
            d.latch(&measured(x), &mut inputs);
            let status = d.dict.u32(0x6041, 0) as u16;
            if k > 3 && status & homing_status::ATTAINED != 0 {
                return (true, x, d.dict.i32(0x6064, 0), d.machine.error_code);
            }
            if d.machine.error_code != 0 {
                break;
            }
        }
        (false, x, d.dict.i32(0x6064, 0), d.machine.error_code)
    }

    #[test]
    fn homing_finds_the_limit_switchs_edge_and_zeroes_the_position_there() {
        for (direction, method) in [(1.0, HOMING_ON_NEGATIVE_LIMIT), (-1.0, HOMING_ON_POSITIVE_LIMIT)] {
            for start in [0.05, 0.0, -0.001] {
                let (homed, x, position, _) = home(direction, method, start);
                assert!(homed, "direction {direction}, from {start} m");
                // At the edge to within a cycle of the slow speed (2 µm), reading 0.
                assert!((0.0..3e-6).contains(&x), "direction {direction}, from {start} m: ended at {x} m");
                assert_eq!(position, 0, "direction {direction}, from {start} m");
            }
        }
        // A method for the other switch, on this one: a homing error, not a run away
        // from it (a real stage would have run on into its far end stop).
        let (homed, _, _, code) = home(1.0, HOMING_ON_POSITIVE_LIMIT, -0.001);
        assert!(!homed && code == error_code::HOMING_ERROR, "{code:#06x}");
    }
}
