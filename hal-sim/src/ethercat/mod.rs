//! The simulated arm behind real EtherCAT: one emulated EPOS4 per cable (and one for an
//! insertion stage, the servo's channel after the cables, as in the DAQ), in a line,
//! answering a master's frames (EtherType 0x88A4) in front of the same plant, encoders
//! and arm as the DAQ's. `cdhrm-hal-sim --ethercat IFACE` runs it on a raw socket.
//!
//! A frame passes every drive in bus order, each executing each datagram as an ESC
//! would ([`esc`]); after a frame that wrote process data the drives run one cycle:
//! each drive's outputs through its CiA 402 state machine ([`drive`]), the plant one
//! period on, the inputs latched for the next frame. So the plant steps once per
//! process-data frame, and a lockstep master's run is deterministic.

pub mod cia402;
pub mod coe;
pub mod drive;
pub mod esc;
pub mod process;
pub mod sii;

use crate::daq::{channel_faults, Daq, NoSuchCable, ScheduledFault};
use crate::HardwareFault;
use cdhrm_shared::{ActuatorCommand, Config, SensorFeedback, SimTruth};
use drive::{Drive, Measured};
use esc::Esc;

pub use cdhrm_hal::ethercat::socket::ETHERTYPE;
const ETHERNET_HEADER: usize = 14;
const DATAGRAM_HEADER: usize = 10;

/// What a frame was.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Processed {
    /// An EtherCAT frame, answered in place.
    pub answered: bool,
    /// It wrote some drive's outputs: the drives' cycle is due.
    pub process_data: bool,
}

/// The drives on the bus and the arm they move.
pub struct Bus {
    pub escs: Vec<Esc>,
    /// The drive each bus position is: cable r, or the stage's at `cables`.
    drive_at: Vec<usize>,
    cables: usize,
    /// The stage's drive's direction: its limit switch, at the stage's retracted end, is
    /// the drive's negative one when +1, its positive one when -1.
    stage_direction: f64,
    pub daq: Daq,
    tick: u64,
    fb: SensorFeedback,
    pub frames: u64,
}

impl Bus {
    /// One drive per cable of `config`'s arm and one for its insertion stage, identified
    /// as its `[ethercat]` section says, wired as `bus_positions` and `directions` say,
    /// with `faults` to inject.
    pub fn new(config: &Config, faults: &[ScheduledFault]) -> Result<Self, NoSuchCable> {
        let (ec, hw) = (&config.ethercat, &config.hardware);
        let (cables, drives) = (config.arm.cables(), config.drives());
        let faults = &channel_faults(config, faults)?;
        let mut drive_at = vec![0; drives];
        for r in 0..drives {
            drive_at[usize::from(ec.bus_position(r))] = r;
        }
        let escs = (0..drives)
            .map(|p| {
                let wrong = faults.iter().any(|&(kind, r, _)| kind == HardwareFault::WrongDrive && r == drive_at[p]);
                let id = sii::Identity {
                    vendor_id: ec.vendor_id,
                    product_code: ec.product_code + u32::from(wrong),
                    revision: if ec.revision == 0 { 0x0160_0000 } else { ec.revision },
                    serial: 0x4000_0000 + p as u32,
                };
                let drive = Drive::new(id, ec, hw, ec.direction(drive_at[p]), config.clock.rate_hz);
                let mut esc = Esc::new(p as u16, p + 1 == drives, &id, drive);
                esc.set_chain_after((drives - 1 - p) as u16);
                esc
            })
            .collect();
        let mut daq = Daq::new(config, faults)?.with_digital_set_values();
        daq.inject_due(0);
        let fb = daq.sample(0, 0);
        let stage_direction = ec.direction(cables);
        Ok(Self { escs, drive_at, cables, stage_direction, daq, tick: 0, fb, frames: 0 })
    }

    /// Every drive's quartz `ppm` parts per million fast (negative: slow) against the
    /// host's, as two quartzes differ (tens of ppm): their distributed clock then
    /// drifts against the master's, which must follow it.
    pub fn set_clock_drift_ppm(&mut self, ppm: i64) {
        for esc in &mut self.escs {
            esc.clock_drift_ppm = ppm;
        }
    }

    /// The ticks the plant has run.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Number the next cycle as the one that applies the pipeline's command of `tick`
    /// (so its truth is the sample of `tick + 1`, as the master numbers its feedback):
    /// the drives cannot know the pipeline's ticks; the emulation reads them off the
    /// servo's commands so that the report can hold the truth against the task.
    pub fn align_tick(&mut self, tick: u64) {
        self.tick = tick;
    }

    /// Answer one Ethernet frame in place (each drive executes each datagram in turn,
    /// and marks the frame as passed by setting the source address's local bit, as
    /// an ESC does). Not an EtherCAT frame, or one already answered: left alone.
    pub fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Processed {
        let mut out = Processed::default();
        if frame.len() < ETHERNET_HEADER + 2
            || u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE
            || frame[6] & 0x02 != 0
        {
            return out;
        }
        let header = u16::from_le_bytes([frame[14], frame[15]]);
        let (length, kind) = (usize::from(header & 0x07FF), header >> 12);
        if kind != 1 || ETHERNET_HEADER + 2 + length > frame.len() {
            return out;
        }
        let mut at = ETHERNET_HEADER + 2;
        let end = at + length;
        while at + DATAGRAM_HEADER + 2 <= end {
            let len = usize::from(u16::from_le_bytes([frame[at + 6], frame[at + 7]]) & 0x07FF);
            let more = frame[at + 7] & 0x80 != 0;
            let data_at = at + DATAGRAM_HEADER;
            if data_at + len + 2 > end {
                break;
            }
            let command = frame[at];
            let address = [frame[at + 2], frame[at + 3], frame[at + 4], frame[at + 5]];
            let (head, rest) = frame.split_at_mut(data_at);
            let (data, tail) = rest.split_at_mut(len);
            let mut wkc = u16::from_le_bytes([tail[0], tail[1]]);
            let adp = self.datagram(command, address, data, &mut wkc, now_ns);
            head[at + 2..at + 4].copy_from_slice(&adp.to_le_bytes());
            tail[..2].copy_from_slice(&wkc.to_le_bytes());
            at = data_at + len + 2;
            if !more {
                break;
            }
        }
        frame[6] |= 0x02;
        self.frames += 1;
        // The cycle is due once every drive with outputs has had them (a master whose
        // process image spans several frames writes some drives in each).
        out.process_data = self.outputs_complete();
        out.answered = true;
        out
    }

    /// Lockstep: a process-data frame's outputs are applied and the plant run its
    /// period before the frame's reads, so the frame brings back the sample at the
    /// period's end: the lockstep DAQ's semantics (the command of a tick acts over that
    /// tick), with nothing of wall time in between. In real time ([`Bus::process`]) a
    /// frame returns the inputs latched before it, as a drive's buffers do, and the
    /// command acts from the next frame: one cycle more of latency, the fieldbus's own.
    /// The truth of the period run, if one was.
    pub fn process_lockstep(&mut self, frame: &mut [u8], now_ns: u64) -> (Processed, Option<SimTruth>) {
        for (command, logical, at, len) in datagrams(frame) {
            if matches!(command, 11 | 12) {
                let mut data = frame[at..at + len].to_vec();
                for esc in &mut self.escs {
                    logical_access(esc, logical, &mut data, false, true, now_ns);
                }
            }
        }
        let truth = self.outputs_complete().then(|| self.cycle(now_ns));
        let mut processed = self.process(frame, now_ns);
        if truth.is_some() {
            // The frame's own writes, done again in its pass, are the period's outputs.
            self.escs.iter_mut().for_each(|e| e.outputs_fresh = false);
            processed.process_data = false;
        }
        (processed, truth)
    }

    /// Every drive with outputs has had them since the last cycle.
    fn outputs_complete(&self) -> bool {
        let with_outputs = self.escs.iter().filter(|e| e.has_outputs());
        with_outputs.clone().count() > 0 && with_outputs.clone().all(|e| e.outputs_fresh)
    }

    /// One datagram through every drive; the address field's first word as it leaves.
    fn datagram(&mut self, command: u8, address: [u8; 4], data: &mut [u8], wkc: &mut u16, now: u64) -> u16 {
        let mut adp = u16::from_le_bytes([address[0], address[1]]);
        let ado = u16::from_le_bytes([address[2], address[3]]);
        let logical = u32::from_le_bytes(address);
        let incoming = data.to_vec();
        for esc in &mut self.escs {
            let (reads, writes) = match command {
                1 | 4 | 7 | 10 => (true, false),
                2 | 5 | 8 | 11 => (false, true),
                3 | 6 | 9 | 12 => (true, true),
                13 | 14 => (true, true),
                _ => (false, false),
            };
            let addressed = match command {
                1..=3 | 13 => adp == 0,
                4..=6 | 14 => adp == esc.station_address(),
                7..=9 => true,
                _ => false,
            };
            match command {
                // Auto-increment and configured-address reads/writes.
                1..=6 if addressed => {
                    if reads {
                        esc.read(ado, data, now);
                        *wkc += 1;
                    }
                    if writes {
                        esc.write(ado, &incoming, now);
                        *wkc += if reads { 2 } else { 1 };
                    }
                }
                // Broadcast: reads are OR-ed together.
                7..=9 => {
                    if reads {
                        let mut mine = vec![0u8; data.len()];
                        esc.read(ado, &mut mine, now);
                        data.iter_mut().zip(&mine).for_each(|(d, m)| *d |= m);
                    }
                    if writes {
                        esc.write(ado, &incoming, now);
                    }
                    *wkc += if reads && writes { 3 } else { 1 };
                }
                // Read at the addressed drive, multiple write at every other.
                13 | 14 => {
                    if addressed {
                        esc.read(ado, data, now);
                    } else {
                        let value = data.to_vec();
                        esc.write(ado, &value, now);
                    }
                    *wkc += 1;
                }
                10..=12 => {
                    let access = logical_access(esc, logical, data, reads, writes, now);
                    // LRD and LWR count 1 per drive that took part; LRW 1 for the read, 2
                    // for the write.
                    let write_weight = if reads { 2 } else { 1 };
                    *wkc += u16::from(access.read) + write_weight * u16::from(access.written);
                }
                _ => {}
            }
            if matches!(command, 1..=3 | 7..=9 | 13) {
                adp = adp.wrapping_add(1);
            }
        }
        adp
    }

    /// The drives' cycle after a process-data frame (or, in real time, a period without
    /// one: the drives run on): each drive's outputs through its state machine, the
    /// plant one period on, the inputs latched. The simulator's truth of the new tick.
    pub fn cycle(&mut self, now_ns: u64) -> SimTruth {
        let cables = self.cables;
        let mut cmd = ActuatorCommand { tick: self.tick, cable_count: cables as u32, ..ActuatorCommand::zeroed() };
        for p in 0..self.escs.len() {
            let r = self.drive_at[p];
            let measured = self.measured(r);
            let esc = &mut self.escs[p];
            let in_op = esc.al_state() == esc::al::OP;
            let outputs = esc.outputs();
            esc.outputs_fresh = false;
            let demand = esc.drive.command(in_op.then_some(outputs.as_slice()), &measured);
            if r == cables {
                (cmd.stage_speed_m_s, cmd.stage_enable) = (demand.speed_m_s, u8::from(demand.torque_on));
                continue;
            }
            cmd.speed_m_s[r] = demand.speed_m_s;
            cmd.enable[r] = u8::from(demand.torque_on);
            if r == 0 {
                cmd.gripper = u8::from(demand.output_0);
            }
        }
        self.daq.apply(Some((cmd, now_ns)), now_ns, true, false);
        self.tick += 1;
        for (kind, r) in self.daq.inject_due(self.tick) {
            let on = cdhrm_shared::faults::channel_name(r, self.cables);
            tracing::warn!(tick = self.tick, on, "injected hardware fault: {kind:?}");
            if kind == HardwareFault::BusError {
                let p = self.drive_at.iter().position(|&c| c == r).expect("every cable has a drive");
                self.escs[p].lose_sync();
            }
        }
        self.fb = self.daq.sample(self.tick, now_ns);
        let (truth, _) = self.daq.simulate(self.tick, now_ns);
        for p in 0..self.escs.len() {
            let measured = self.measured(self.drive_at[p]);
            self.escs[p].latch_inputs(&measured);
        }
        truth
    }

    /// What drive `r`'s sensors read: cable r's, or (r = cables) the stage's.
    fn measured(&self, r: usize) -> Measured {
        let ch = &self.daq.plant.channels[r];
        let speed = self.daq.plant.slider_speed(r);
        let stage = r == self.cables;
        // The velocity actual value from the motor's encoder where one is fitted (the
        // DAQ's count difference, as an EPOS4 measures it); without one, the plant's own
        // speed, which the master does not take (see `EthercatArm::feedback`). The DAQ
        // counts no motor encoder on the stage's drive: its own speed stands for it.
        let measured_speed = if self.fb.drive_speed_read == 1 && !stage { self.fb.drive_speed_m_s[r] } else { speed };
        // The stage's limit switch is made while the carriage is behind its retracted end.
        let limit = stage && self.daq.stage_m() < 0.0;
        Measured {
            negative_limit: limit && self.stage_direction > 0.0,
            positive_limit: limit && self.stage_direction < 0.0,
            counts: if stage { self.fb.stage_count } else { self.fb.encoder_counts[r] },
            speed_m_s: measured_speed,
            current_a: ch.monitored_current,
            stopped: speed.abs() < 1e-5,
            power_stage_fault: ch.drive_faulted,
            at_current_limit: ch.monitored_current.abs() >= 0.99 * self.daq.plant.hw.drive_current_limit_a,
        }
    }

    /// Every drive's SM watchdog; the bus positions that fired now, each with how long
    /// its outputs had gone unwritten (ns).
    pub fn check_watchdogs(&mut self, now_ns: u64) -> Vec<(u16, u64)> {
        self.escs.iter_mut().filter_map(|e| e.check_watchdog(now_ns).map(|silent| (e.position, silent))).collect()
    }
}

/// The datagrams of an EtherCAT frame: command, address, where the data starts, length.
fn datagrams(frame: &[u8]) -> Vec<(u8, u32, usize, usize)> {
    let mut out = Vec::new();
    if frame.len() < ETHERNET_HEADER + 2
        || u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE
        || frame[6] & 0x02 != 0
    {
        return out;
    }
    let end = (ETHERNET_HEADER + 2 + usize::from(u16::from_le_bytes([frame[14], frame[15]]) & 0x07FF)).min(frame.len());
    let mut at = ETHERNET_HEADER + 2;
    while at + DATAGRAM_HEADER + 2 <= end {
        let len = usize::from(u16::from_le_bytes([frame[at + 6], frame[at + 7]]) & 0x07FF);
        if at + DATAGRAM_HEADER + len + 2 > end {
            break;
        }
        let logical = u32::from_le_bytes([frame[at + 2], frame[at + 3], frame[at + 4], frame[at + 5]]);
        out.push((frame[at], logical, at + DATAGRAM_HEADER, len));
        if frame[at + 7] & 0x80 == 0 {
            break;
        }
        at += DATAGRAM_HEADER + len + 2;
    }
    out
}

/// A logical datagram at one ESC: through each active FMMU the datagram's range
/// overlaps, reads from and writes to the physical memory it maps.
fn logical_access(esc: &mut Esc, logical: u32, data: &mut [u8], reads: bool, writes: bool, now: u64) -> esc::Access {
    let mut access = esc::Access::default();
    let (lo, hi) = (u64::from(logical), u64::from(logical) + data.len() as u64);
    let incoming = data.to_vec();
    for k in 0..8 {
        let fmmu = esc.fmmu(k);
        if fmmu[12] & 0x01 == 0 {
            continue;
        }
        let start = u64::from(u32::from_le_bytes(fmmu[0..4].try_into().unwrap()));
        let len = u64::from(u16::from_le_bytes([fmmu[4], fmmu[5]]));
        let phys = u16::from_le_bytes([fmmu[8], fmmu[9]]);
        let kind = fmmu[11];
        let (from, to) = (start.max(lo), (start + len).min(hi));
        if from >= to {
            continue;
        }
        let (in_data, in_phys, n) = ((from - lo) as usize, phys + (from - start) as u16, (to - from) as usize);
        if kind & 0x01 != 0 && reads {
            esc.read(in_phys, &mut data[in_data..in_data + n], now);
            access.read = true;
        }
        if kind & 0x02 != 0 && writes && esc.takes_process_write(in_phys, n) {
            esc.write(in_phys, &incoming[in_data..in_data + n], now);
            access.written = true;
        }
    }
    access
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame of one datagram: command, address, data; from the master's address.
    fn frame(command: u8, address: [u8; 4], data: &[u8]) -> Vec<u8> {
        let mut f = vec![0xFF; 6];
        f.extend_from_slice(&[0x10; 6]);
        f.extend_from_slice(&ETHERTYPE.to_be_bytes());
        f.extend_from_slice(&((DATAGRAM_HEADER + data.len() + 2) as u16 | 0x1000).to_le_bytes());
        f.extend_from_slice(&[command, 0x01]);
        f.extend_from_slice(&address);
        f.extend_from_slice(&(data.len() as u16).to_le_bytes());
        f.extend_from_slice(&[0, 0]);
        f.extend_from_slice(data);
        f.extend_from_slice(&[0, 0]);
        f
    }

    /// (address field's first word, data, working counter) of a processed one-datagram frame.
    fn answer(f: &[u8]) -> (u16, Vec<u8>, u16) {
        let len = usize::from(u16::from_le_bytes([f[22], f[23]]) & 0x07FF);
        let data = f[26..26 + len].to_vec();
        (u16::from_le_bytes([f[18], f[19]]), data, u16::from_le_bytes([f[26 + len], f[27 + len]]))
    }

    #[test]
    fn datagrams_are_answered_as_a_line_of_escs_would() {
        let mut bus = Bus::new(&Config::default(), &[]).unwrap();
        // A broadcast read of the type register: every drive answers, the address
        // counts them, the frame comes back marked as passed.
        let mut f = frame(7, [0, 0, 0, 0], &[0]);
        assert!(bus.process(&mut f, 1).answered);
        assert_eq!(answer(&f), (15, vec![0x11], 15));
        assert_ne!(f[6] & 0x02, 0);
        assert!(!bus.process(&mut f, 2).answered, "an answered frame is not answered again");
        // Auto-increment write of drive 3's station address, then a configured read of
        // its AL status there: INIT, no error.
        let mut f = frame(2, [(-3i16) as u16 as u8, 0xFF, 0x10, 0x00], &0x1003u16.to_le_bytes());
        bus.process(&mut f, 3);
        assert_eq!(answer(&f).2, 1);
        let mut f = frame(4, [0x03, 0x10, 0x30, 0x01], &[0, 0]);
        bus.process(&mut f, 4);
        assert_eq!(answer(&f), (0x1003, vec![0x01, 0x00], 1));
        // PRE-OP without the mailbox sync managers set up: refused with the error
        // indicator and AL status code 0x0016, and the ESC stays in INIT.
        let mut f = frame(5, [0x03, 0x10, 0x20, 0x01], &[esc::al::PRE_OP, 0]);
        bus.process(&mut f, 5);
        let mut f = frame(4, [0x03, 0x10, 0x30, 0x01], &[0; 6]);
        bus.process(&mut f, 6);
        assert_eq!(answer(&f).1, vec![0x11, 0x00, 0, 0, 0x16, 0x00]);
        // A configured read of a station nobody has: nobody answers.
        let mut f = frame(4, [0x99, 0x10, 0x30, 0x01], &[0, 0]);
        bus.process(&mut f, 7);
        assert_eq!(answer(&f).2, 0);
    }
}
