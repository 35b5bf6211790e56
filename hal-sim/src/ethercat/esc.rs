//! One EtherCAT slave controller (ESC), as a master sees it through its datagrams
//! (ETG1000.4): the register space and process RAM, the station address, AL control
//! and status with their status codes, the SII EEPROM interface, FMMUs, sync managers
//! (mailbox and buffered), the sync-manager watchdog and the distributed clock's
//! registers. The drive behind it (its CoE mailbox and process data) is a
//! [`Drive`](super::drive::Drive).

use super::coe;
use super::drive::{error_code, Checks, Drive, Measured};
use super::sii::{self, MAILBOX_SIZE};

/// ESC memory: registers 0x0000..0x1000, process RAM above.
const MEMORY: usize = 0x4000;
const FMMUS: usize = 8;
const SYNC_MANAGERS: usize = 8;

/// Registers (ETG1000.4 Table 31).
pub mod reg {
    pub const STATION_ADDRESS: u16 = 0x0010;
    pub const DL_STATUS: u16 = 0x0110;
    pub const AL_CONTROL: u16 = 0x0120;
    pub const AL_STATUS: u16 = 0x0130;
    pub const AL_STATUS_CODE: u16 = 0x0134;
    pub const WATCHDOG_DIVIDER: u16 = 0x0400;
    pub const SM_WATCHDOG: u16 = 0x0420;
    pub const SM_WATCHDOG_STATUS: u16 = 0x0440;
    pub const SII_CONTROL: u16 = 0x0502;
    pub const SII_ADDRESS: u16 = 0x0504;
    pub const SII_DATA: u16 = 0x0508;
    pub const FMMU: u16 = 0x0600;
    pub const SM: u16 = 0x0800;
    pub const DC_PORT_TIMES: u16 = 0x0900;
    pub const DC_SYSTEM_TIME: u16 = 0x0910;
    pub const DC_RECEIVE_TIME: u16 = 0x0918;
    pub const DC_OFFSET: u16 = 0x0920;
    pub const DC_DELAY: u16 = 0x0928;
    pub const DC_DIFFERENCE: u16 = 0x092C;
    pub const DC_ACTIVATION: u16 = 0x0981;
    pub const DC_START_TIME: u16 = 0x0990;
    pub const DC_SYNC0_CYCLE: u16 = 0x09A0;
}

/// AL states (the AL status register's low nibble).
pub mod al {
    pub const INIT: u8 = 0x01;
    pub const PRE_OP: u8 = 0x02;
    pub const BOOT: u8 = 0x03;
    pub const SAFE_OP: u8 = 0x04;
    pub const OP: u8 = 0x08;
    /// AL status codes (ETG1000.6 Table 11).
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    pub const UNKNOWN_STATE: u16 = 0x0012;
    pub const BOOT_NOT_SUPPORTED: u16 = 0x0013;
    pub const INVALID_MAILBOX_CONFIG: u16 = 0x0016;
    pub const SYNC_ERROR: u16 = 0x001A;
    pub const SM_WATCHDOG: u16 = 0x001B;
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
    pub const INVALID_DC_SYNC_CONFIG: u16 = 0x0030;
}

/// Modelled forwarding delay of one drive (cable and ESC), ns.
pub const HOP_NS: u64 = 800;

/// What a datagram did at one ESC, for the working counter.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Access {
    pub read: bool,
    pub written: bool,
}

pub struct Esc {
    mem: Vec<u8>,
    eeprom: Vec<u8>,
    /// This ESC's local clock is the host's monotonic clock plus this, ns (every ESC's
    /// differs, as on a real bus, so the master's offsets matter).
    clock_base_ns: u64,
    /// How much faster than the host's this ESC's quartz runs, parts per million.
    pub clock_drift_ppm: i64,
    pub position: u16,
    pub last_on_bus: bool,
    al_state: u8,
    al_error: bool,
    al_code: u16,
    mailbox_counter: u8,
    /// A reply waiting for the read mailbox to be emptied.
    queued_reply: Option<Vec<u8>>,
    /// The outputs' sync manager was written since the last cycle.
    pub outputs_fresh: bool,
    /// When the outputs were last written (the SM watchdog's trigger), monotonic ns.
    last_outputs_ns: u64,
    pub drive: Drive,
}

impl Esc {
    pub fn new(position: u16, last_on_bus: bool, identity: &sii::Identity, drive: Drive) -> Self {
        let mut mem = vec![0u8; MEMORY];
        // Type (an ET1100-class ESC), revision, build; FMMUs, SMs, RAM KiB, ports 0/1 MII.
        mem[..8].copy_from_slice(&[0x11, 0x02, 0x01, 0x00, FMMUS as u8, SYNC_MANAGERS as u8, 8, 0x0F]);
        // Features: DC supported, 64-bit DC.
        mem[0x0008..0x000A].copy_from_slice(&0x000Cu16.to_le_bytes());
        // Watchdog divider 2498 (100 µs at 25 MHz), SM watchdog 1000 (100 ms): defaults.
        mem[0x0400..0x0402].copy_from_slice(&2498u16.to_le_bytes());
        mem[0x0410..0x0412].copy_from_slice(&1000u16.to_le_bytes());
        mem[0x0420..0x0422].copy_from_slice(&1000u16.to_le_bytes());
        // SII: 8-byte reads.
        mem[0x0502..0x0504].copy_from_slice(&0x0040u16.to_le_bytes());
        let mut esc = Self {
            mem,
            eeprom: sii::image(identity),
            clock_base_ns: 1_000_000_007 * (u64::from(position) + 1),
            clock_drift_ppm: 0,
            position,
            last_on_bus,
            al_state: al::INIT,
            al_error: false,
            al_code: 0,
            mailbox_counter: 0,
            queued_reply: None,
            outputs_fresh: false,
            last_outputs_ns: 0,
            drive,
        };
        esc.set_dl_status();
        esc.publish_al();
        esc
    }

    pub fn al_state(&self) -> u8 {
        self.al_state
    }

    fn u16_at(&self, at: u16) -> u16 {
        u16::from_le_bytes([self.mem[at as usize], self.mem[at as usize + 1]])
    }

    fn u32_at(&self, at: u16) -> u32 {
        let a = at as usize;
        u32::from_le_bytes(self.mem[a..a + 4].try_into().unwrap())
    }

    fn u64_at(&self, at: u16) -> u64 {
        let a = at as usize;
        u64::from_le_bytes(self.mem[a..a + 8].try_into().unwrap())
    }

    fn put(&mut self, at: u16, bytes: &[u8]) {
        self.mem[at as usize..at as usize + bytes.len()].copy_from_slice(bytes);
    }

    pub fn station_address(&self) -> u16 {
        self.u16_at(reg::STATION_ADDRESS)
    }

    /// Ports 0 (towards the master) and 1 (towards the next drive, but on the last).
    fn set_dl_status(&mut self) {
        // PDI operational (EEPROM loaded); port 0 link + communication; port 1 link +
        // communication, or its loop closed on the last drive; ports 2, 3 closed.
        let mut s = 0x0001 | 0x0010 | 0x0200 | 0x1000 | 0x4000;
        s |= if self.last_on_bus { 0x0400 } else { 0x0020 | 0x0800 };
        self.put(reg::DL_STATUS, &(s as u16).to_le_bytes());
    }

    fn publish_al(&mut self) {
        let status = u16::from(self.al_state) | if self.al_error { 0x0010 } else { 0 };
        self.put(reg::AL_STATUS, &status.to_le_bytes());
        self.put(reg::AL_STATUS_CODE, &self.al_code.to_le_bytes());
    }

    fn local_time(&self, now_ns: u64) -> u64 {
        let drift = (i128::from(now_ns) * i128::from(self.clock_drift_ppm) / 1_000_000) as i64;
        now_ns
            .wrapping_add_signed(drift)
            .wrapping_add(self.clock_base_ns)
            .wrapping_add(u64::from(self.position) * HOP_NS)
    }

    fn system_time(&self, now_ns: u64) -> u64 {
        self.local_time(now_ns).wrapping_add(self.u64_at(reg::DC_OFFSET))
    }

    /// ECAT may write this byte (read-only registers keep their value, as on an ESC).
    fn writable(at: usize) -> bool {
        match at {
            0x0010..=0x0013 | 0x0100..=0x010F | 0x0120..=0x012F | 0x0200..=0x021F | 0x0300..=0x0313 => true,
            0x0400..=0x0401 | 0x0410..=0x0411 | 0x0420..=0x0421 | 0x0500 | 0x0502..=0x050F => true,
            0x0600..=0x06FF => true,
            0x0800..=0x087F => !matches!(at % 8, 5 | 7),
            0x0920..=0x092B | 0x0930..=0x0935 | 0x0980..=0x0983 | 0x0990..=0x0997 | 0x09A0..=0x09A7 => true,
            0x0F00..=0x0FFF => true,
            0x1000.. => at < MEMORY,
            _ => false,
        }
    }

    /// FMMU `k`'s 16 configuration bytes (a plain look: no read side effects).
    pub fn fmmu(&self, k: usize) -> [u8; 16] {
        let at = usize::from(reg::FMMU) + 16 * k;
        self.mem[at..at + 16].try_into().unwrap()
    }

    /// A physical read of `data.len()` bytes at `at`.
    pub fn read(&mut self, at: u16, data: &mut [u8], now_ns: u64) {
        let range = usize::from(at)..usize::from(at) + data.len();
        let touches = |r: u16, n: usize| range.start < usize::from(r) + n && usize::from(r) < range.end;
        if touches(reg::DC_SYSTEM_TIME, 8) {
            let t = self.system_time(now_ns);
            self.put(reg::DC_SYSTEM_TIME, &t.to_le_bytes());
        }
        if touches(reg::DC_START_TIME, 8) && self.mem[reg::DC_ACTIVATION as usize] & 0x03 == 0x03 {
            // Once running, the start time register holds the next SYNC0 pulse.
            let (start, cycle) = (self.u64_at(reg::DC_START_TIME), u64::from(self.u32_at(reg::DC_SYNC0_CYCLE)));
            let now = self.system_time(now_ns);
            if cycle > 0 && now > start {
                let next = start + (now - start).div_ceil(cycle) * cycle;
                self.put(reg::DC_START_TIME, &next.to_le_bytes());
            }
        }
        for (k, byte) in data.iter_mut().enumerate() {
            *byte = self.mem.get(range.start + k).copied().unwrap_or(0);
        }
        // Reading the read mailbox's last byte empties it.
        let (start, len, enabled) = self.sm(1);
        if enabled && len > 0 && range.contains(&(usize::from(start) + usize::from(len) - 1)) {
            self.set_mailbox_full(1, false);
            if let Some(reply) = self.queued_reply.take() {
                self.post_reply(reply);
            }
        }
    }

    /// A physical write.
    pub fn write(&mut self, at: u16, data: &[u8], now_ns: u64) {
        let range = usize::from(at)..usize::from(at) + data.len();
        let touches = |r: u16, n: usize| range.start < usize::from(r) + n && usize::from(r) < range.end;
        for (k, &byte) in data.iter().enumerate() {
            let a = range.start + k;
            if Self::writable(a) {
                self.mem[a] = byte;
            }
        }
        if touches(reg::DC_PORT_TIMES, 4) {
            self.latch_receive_times(now_ns);
        }
        if touches(reg::DC_SYSTEM_TIME, 8) && range.start <= usize::from(reg::DC_SYSTEM_TIME) {
            let off = usize::from(reg::DC_SYSTEM_TIME) - range.start;
            let mut t = [0u8; 8];
            let n = data.len().saturating_sub(off).min(8);
            t[..n].copy_from_slice(&data[off..off + n]);
            self.compensate_drift(u64::from_le_bytes(t), n, now_ns);
        }
        if touches(reg::AL_CONTROL, 2) {
            self.al_request(self.u16_at(reg::AL_CONTROL));
        }
        if touches(reg::SII_CONTROL, 2) {
            self.sii_command();
        }
        let (start, len, enabled) = self.sm(0);
        if enabled && len > 0 && range.contains(&(usize::from(start) + usize::from(len) - 1)) {
            self.mailbox_received();
        }
        let (start, len, enabled) = self.sm(2);
        if enabled && len > 0 && range.start < usize::from(start) + usize::from(len) && usize::from(start) < range.end {
            self.outputs_fresh = true;
            self.last_outputs_ns = now_ns;
        }
    }

    /// Sync manager `k`: start, length, enabled.
    fn sm(&self, k: usize) -> (u16, u16, bool) {
        let at = reg::SM + 8 * k as u16;
        (self.u16_at(at), self.u16_at(at + 2), self.mem[at as usize + 6] & 0x01 != 0)
    }

    fn set_mailbox_full(&mut self, k: usize, full: bool) {
        let at = usize::from(reg::SM) + 8 * k + 5;
        if full {
            self.mem[at] |= 0x08;
        } else {
            self.mem[at] &= !0x08;
        }
    }

    fn latch_receive_times(&mut self, now_ns: u64) {
        let t0 = self.local_time(now_ns);
        self.put(reg::DC_PORT_TIMES, &(t0 as u32).to_le_bytes());
        // Port 1 sees the frame on its way back from the rest of the line.
        let back = if self.last_on_bus { 0 } else { t0 + 2 * HOP_NS * (self.chain_after() + 1) };
        self.put(reg::DC_PORT_TIMES + 4, &(back as u32).to_le_bytes());
        self.put(reg::DC_PORT_TIMES + 8, &[0; 8]);
        self.put(reg::DC_RECEIVE_TIME, &t0.to_le_bytes());
    }

    /// Drives after this one; set by the bus.
    fn chain_after(&self) -> u64 {
        u64::from(self.mem[0x0F80])
    }

    pub fn set_chain_after(&mut self, after: u16) {
        self.mem[0x0F80] = after.min(255) as u8;
    }

    /// A write of the reference clock's system time: the difference to this clock
    /// (after the propagation delay) is kept in 0x092C (sign and magnitude) and the
    /// offset corrected, so the clocks agree (a real ESC slews its clock instead).
    fn compensate_drift(&mut self, written: u64, bytes: usize, now_ns: u64) {
        let own = self.system_time(now_ns);
        let delay = u64::from(self.u32_at(reg::DC_DELAY));
        let diff = if bytes >= 8 {
            written.wrapping_add(delay).wrapping_sub(own) as i64
        } else {
            i64::from((written as u32).wrapping_add(delay as u32).wrapping_sub(own as u32) as i32)
        };
        let magnitude = (diff.unsigned_abs().min(0x7FFF_FFFF)) as u32;
        let reg_value = if diff < 0 { magnitude | 0x8000_0000 } else { magnitude };
        self.put(reg::DC_DIFFERENCE, &reg_value.to_le_bytes());
        let offset = self.u64_at(reg::DC_OFFSET).wrapping_add(diff as u64);
        self.put(reg::DC_OFFSET, &offset.to_le_bytes());
    }

    fn sii_command(&mut self) {
        let control = self.u16_at(reg::SII_CONTROL);
        if control & 0x0100 != 0 {
            let word = self.u32_at(reg::SII_ADDRESS) as usize;
            let mut data = [0u8; 8];
            for (k, b) in data.iter_mut().enumerate() {
                *b = self.eeprom.get(2 * word + k).copied().unwrap_or(0xFF);
            }
            self.put(reg::SII_DATA, &data);
        }
        // Commands complete at once; writes and reloads are refused (no write enable):
        // the command error bit, as an ESC with a write-protected EEPROM.
        let error = if control & 0x0600 != 0 { 0x2000 } else { 0 };
        self.put(reg::SII_CONTROL, &((control & 0x00C1) | 0x0040 | error).to_le_bytes());
    }

    fn al_request(&mut self, control: u16) {
        let requested = (control & 0x0F) as u8;
        if control & 0x0010 != 0 {
            self.al_error = false;
            self.al_code = 0;
        } else if self.al_error && requested > self.al_state {
            // With the error indicator set, a state is only left downwards until the
            // master acknowledges.
            self.publish_al();
            return;
        }
        if requested == self.al_state {
            self.publish_al();
            return;
        }
        let result = match (self.al_state, requested) {
            (_, al::INIT) => Ok(()),
            (_, al::BOOT) => Err(al::BOOT_NOT_SUPPORTED),
            (al::INIT, al::PRE_OP) => self.check_mailboxes(),
            (al::PRE_OP, al::SAFE_OP) => self.check_process_data(),
            (al::SAFE_OP, al::OP) => Ok(()),
            (al::OP | al::SAFE_OP, al::PRE_OP) | (al::OP, al::SAFE_OP) => Ok(()),
            (_, al::PRE_OP | al::SAFE_OP | al::OP) => Err(al::INVALID_STATE_CHANGE),
            _ => Err(al::UNKNOWN_STATE),
        };
        match result {
            Ok(()) => self.enter(requested),
            Err(code) => {
                self.al_error = true;
                self.al_code = code;
            }
        }
        self.publish_al();
    }

    fn enter(&mut self, state: u8) {
        let leaving_op = self.al_state == al::OP;
        if leaving_op {
            self.drive.outputs_lost(None);
        }
        if state == al::SAFE_OP && self.al_state == al::PRE_OP {
            self.drive.start_process_data();
        }
        if state <= al::PRE_OP {
            self.queued_reply = None;
            self.set_mailbox_full(1, false);
        }
        if state == al::OP {
            self.last_outputs_ns = 0;
        }
        self.al_state = state;
    }

    fn check_mailboxes(&self) -> Result<(), u16> {
        let ok = |k, start| {
            let (s, len, enabled) = self.sm(k);
            s == start && len == MAILBOX_SIZE && enabled
        };
        if ok(0, sii::MAILBOX_OUT) && ok(1, sii::MAILBOX_IN) {
            Ok(())
        } else {
            Err(al::INVALID_MAILBOX_CONFIG)
        }
    }

    fn check_process_data(&self) -> Result<(), u16> {
        let (outputs, inputs) = self.drive.image_sizes();
        let fits = |k: usize, at: u16, size: usize| {
            let (s, len, enabled) = self.sm(k);
            if size == 0 {
                !enabled || len == 0
            } else {
                s == at && usize::from(len) == size && enabled
            }
        };
        if !fits(2, sii::OUTPUTS_AT, outputs) {
            return Err(al::INVALID_OUTPUT_CONFIG);
        }
        if !fits(3, sii::INPUTS_AT, inputs) {
            return Err(al::INVALID_INPUT_CONFIG);
        }
        // Synchronised to SYNC0 (0x1C32:01 = 2) needs SYNC0 running, with a cycle.
        let dc_sync = self.drive.dict.u32(0x1C32, 1) == 2;
        let sync0 = self.mem[reg::DC_ACTIVATION as usize] & 0x03 == 0x03 && self.u32_at(reg::DC_SYNC0_CYCLE) > 0;
        if dc_sync && !sync0 {
            return Err(al::INVALID_DC_SYNC_CONFIG);
        }
        Ok(())
    }

    fn mailbox_received(&mut self) {
        let (start, len, _) = self.sm(0);
        let request = self.mem[usize::from(start)..usize::from(start) + usize::from(len)].to_vec();
        if self.al_state < al::PRE_OP {
            return;
        }
        let checks = Checks { pre_op: self.al_state == al::PRE_OP };
        if let Some(reply) = coe::serve(&request, &mut self.drive.dict, &checks, &mut self.mailbox_counter) {
            let (_, _, full) = self.sm(1);
            let full = full && self.mem[usize::from(reg::SM) + 8 + 5] & 0x08 != 0;
            if full {
                self.queued_reply = Some(reply);
            } else {
                self.post_reply(reply);
            }
        }
    }

    fn post_reply(&mut self, reply: Vec<u8>) {
        let (start, len, enabled) = self.sm(1);
        if !enabled {
            return;
        }
        let n = reply.len().min(usize::from(len));
        let at = usize::from(start);
        self.mem[at..at + usize::from(len)].fill(0);
        self.mem[at..at + n].copy_from_slice(&reply[..n]);
        self.set_mailbox_full(1, true);
    }

    /// The drive has process outputs (sync manager 2 enabled with a length).
    pub fn has_outputs(&self) -> bool {
        let (_, len, enabled) = self.sm(2);
        enabled && len > 0
    }

    /// The outputs' buffer (sync manager 2), as the master last wrote it.
    pub fn outputs(&self) -> Vec<u8> {
        let (start, len, _) = self.sm(2);
        self.mem[usize::from(start)..usize::from(start) + usize::from(len)].to_vec()
    }

    /// The drive's inputs, as measured now, into the inputs' buffer (sync manager 3).
    pub fn latch_inputs(&mut self, m: &Measured) {
        let (start, len, _) = self.sm(3);
        self.drive.latch(m, &mut self.mem[usize::from(start)..usize::from(start) + usize::from(len)]);
    }

    /// Whether a write of `n` bytes at `at` through an FMMU is taken: the outputs'
    /// sync manager is active in OP only (a slave's firmware deactivates it outside
    /// OP, as Beckhoff's slave stack does, so a drive out of OP neither takes the
    /// outputs nor counts them in the working counter).
    pub fn takes_process_write(&self, at: u16, n: usize) -> bool {
        let (start, len, _) = self.sm(2);
        let overlaps =
            usize::from(at) < usize::from(start) + usize::from(len) && usize::from(start) < usize::from(at) + n;
        !overlaps || self.al_state == al::OP
    }

    /// The drive loses its sync (an injected fault): it stops as on a lost master, and
    /// its ESC drops to SAFE-OP with the error indicator and code 0x001A, so that the
    /// process data's working counter comes back short by its outputs' 2.
    pub fn lose_sync(&mut self) {
        self.drive.outputs_lost(Some(error_code::COMMUNICATION));
        self.al_state = al::SAFE_OP;
        self.al_error = true;
        self.al_code = al::SYNC_ERROR;
        self.publish_al();
    }

    /// The SM watchdog: in OP, outputs unwritten for its time stop the drive and drop the
    /// ESC to SAFE-OP with the error indicator and code 0x001B. When it fired now, how
    /// long the outputs had gone unwritten, ns.
    pub fn check_watchdog(&mut self, now_ns: u64) -> Option<u64> {
        let divider_ns = (u64::from(self.u16_at(reg::WATCHDOG_DIVIDER)) + 2) * 40;
        let limit_ns = u64::from(self.u16_at(reg::SM_WATCHDOG)) * divider_ns;
        let watched = self.mem[usize::from(reg::SM) + 16 + 4] & 0x40 != 0;
        if self.al_state != al::OP || limit_ns == 0 || !watched {
            self.mem[reg::SM_WATCHDOG_STATUS as usize] = 1;
            return None;
        }
        if self.last_outputs_ns == 0 {
            self.last_outputs_ns = now_ns;
        }
        if now_ns.saturating_sub(self.last_outputs_ns) < limit_ns {
            self.mem[reg::SM_WATCHDOG_STATUS as usize] = 1;
            return None;
        }
        self.mem[reg::SM_WATCHDOG_STATUS as usize] = 0;
        self.drive.outputs_lost(Some(error_code::COMMUNICATION));
        self.al_state = al::SAFE_OP;
        self.al_error = true;
        self.al_code = al::SM_WATCHDOG;
        self.publish_al();
        Some(now_ns.saturating_sub(self.last_outputs_ns))
    }
}
