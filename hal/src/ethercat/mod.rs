//! The EtherCAT backend: the drives as CiA 402 slaves (Maxon EPOS4) on an ethercrab
//! master. [`Master::open`] starts the master on an interface, [`Master::scan`] brings
//! the bus to PRE-OP and reads every drive's identity (nothing enabled),
//! [`check_bus`] holds it against the config, [`Master::start`] writes each drive's
//! PDO mapping, mode, velocity unit and current limit over CoE at PRE-OP, arms the
//! SM watchdogs and distributed clocks (SYNC0 at the clock's rate), and brings the
//! bus to OP; [`Master::exchange`] is one process-data cycle.

pub mod arm;
pub mod io;
pub mod socket;

use crate::FoundDrive;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::config::{DriveMode, EthercatConfig};
use ethercrab::subdevice_group::{DcConfiguration, HasDc, Op, PreOp};
use ethercrab::{
    DcSync, DefaultLock, MainDevice, MainDeviceConfig, PduStorage, RegisterAddress, SubDeviceGroup, Timeouts,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The most drives one bus carries: one per cable of the largest arm, rounded up to
/// the power of two ethercrab's group storage takes.
pub const MAX_DRIVES: usize = cdhrm_shared::MAX_CABLES.next_power_of_two();
const MAX_PDI: usize = MAX_DRIVES * (RX_BYTES + TX_BYTES);
const MAX_FRAMES: usize = 32;
const MAX_PDU_DATA: usize = PduStorage::element_size(1400);
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// The outputs the master maps (RxPDO 0x1600): controlword, target velocity, target
/// position, digital outputs (both targets mapped, so CSV and CSP differ only by
/// 0x6060).
const RX_MAPPING: [u32; 4] = [0x6040_0010, 0x60FF_0020, 0x607A_0020, 0x60FE_0120];
const RX_BYTES: usize = 14;
/// The inputs (TxPDO 0x1A00): statusword, position actual, velocity actual, current
/// actual averaged (EPOS4 0x30D1:02, mA), error code.
const TX_MAPPING: [u32; 5] = [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x30D1_0220, 0x603F_0010];
const TX_BYTES: usize = 16;
/// The velocity unit objects (0x60A9) for 10^-3..10^0 rpm.
const VELOCITY_UNITS: [(f64, u32); 4] =
    [(0.001, 0xFDB4_4700), (0.01, 0xFEB4_4700), (0.1, 0xFFB4_4700), (1.0, 0x00B4_4700)];
/// The gripper's output: the first physical digital output (0x60FE:01 bit 16).
pub const GRIPPER_OUTPUT: u32 = 0x0001_0000;

type PreOpGroup = SubDeviceGroup<MAX_DRIVES, MAX_PDI, DefaultLock, PreOp>;
type OpGroup = SubDeviceGroup<MAX_DRIVES, MAX_PDI, DefaultLock, Op, HasDc>;

/// What went wrong, naming the interface, the bus position or the object.
#[derive(Debug, thiserror::Error)]
pub enum EthercatError {
    /// No such interface, no CAP_NET_RAW, or the socket's own error.
    #[error(transparent)]
    Open(#[from] socket::OpenError),
    #[error("EtherCAT interface {0}: {1}")]
    Socket(String, std::io::Error),
    #[error("one EtherCAT master per process")]
    SecondMaster,
    #[error("the bus has {found} drives, the arm {arm}: {what}")]
    Count { expected: usize, found: usize, arm: String, what: String },
    #[error("drive at bus position {position}: expected vendor {ev:#010x} product {ep:#010x}{er}, found vendor {fv:#010x} product {fp:#010x} revision {fr:#010x} ({name})")]
    Identity { position: u16, ev: u32, ep: u32, er: String, fv: u32, fp: u32, fr: u32, name: String },
    #[error("drive at bus position {position}: writing {what}: {source}")]
    Configure { position: u16, what: String, source: ethercrab::error::Error },
    #[error("{what}: {source}")]
    Bus { what: &'static str, source: ethercrab::error::Error },
    #[error("{0}")]
    State(String),
}

/// One drive's outputs for a cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveOutputs {
    pub controlword: u16,
    pub target_velocity: i32,
    pub target_position: i32,
    pub digital_outputs: u32,
}

/// One drive's inputs from a cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveInputs {
    pub statusword: u16,
    pub position: i32,
    pub velocity: i32,
    pub current_ma: i32,
    pub error_code: u16,
}

impl DriveOutputs {
    fn pack(&self, out: &mut [u8]) {
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2..6].copy_from_slice(&self.target_velocity.to_le_bytes());
        out[6..10].copy_from_slice(&self.target_position.to_le_bytes());
        out[10..14].copy_from_slice(&self.digital_outputs.to_le_bytes());
    }
}

impl DriveInputs {
    fn unpack(b: &[u8]) -> Self {
        let i32_at = |k: usize| i32::from_le_bytes(b[k..k + 4].try_into().unwrap());
        Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32_at(2),
            velocity: i32_at(6),
            current_ma: i32_at(10),
            error_code: u16::from_le_bytes([b[14], b[15]]),
        }
    }
}

/// What one cycle brought back besides the inputs ([`Master::inputs`]).
#[derive(Debug, Clone, Copy)]
pub struct Exchange {
    /// The process data's working counter, and the one every drive answering gives.
    pub working_counter: u16,
    pub expected_working_counter: u16,
    /// The DC system time of the cycle (ns since 2000).
    pub dc_time_ns: u64,
    /// When the next cycle should start (CLOCK_MONOTONIC ns), half a period after the
    /// drives' next SYNC0: ethercrab's wait, counted from just before this exchange sent
    /// its frame (the drives' clock was read just after, by half a round trip: a
    /// constant a follower absorbs).
    pub next_cycle_due_ns: u64,
    /// How long after the drives' last SYNC0 the frame passed the reference clock (the
    /// first drive with DC): the master's phase on the drives' clock.
    pub after_sync0: Duration,
}

/// A drive found out of OP: its bus position, its AL state as its ESC says it, and
/// its AL status code with ethercrab's name for it.
#[derive(Debug, Clone)]
pub struct DriveOutOfOp {
    pub position: u16,
    pub state: String,
    pub code: String,
}

fn al_state_name(state: u16) -> &'static str {
    match state {
        0x01 => "INIT",
        0x02 => "PRE-OP",
        0x03 => "BOOT",
        0x04 => "SAFE-OP",
        0x08 => "OP",
        _ => "an unknown AL state",
    }
}

/// The master on one interface.
pub struct Master {
    interface: String,
    io: io::FrameIo,
    maindevice: Arc<MainDevice<'static>>,
    pre_op: Option<PreOpGroup>,
    op: Option<OpGroup>,
    outputs: Vec<DriveOutputs>,
    /// Every drive's inputs from the last cycle, by bus position (one buffer, written
    /// in place: a cycle allocates nothing).
    inputs: Vec<DriveInputs>,
    /// The process data's working counter with every drive answering, as it was when
    /// the whole bus reached OP (each drive counts 1 for each frame its inputs are read
    /// in and 2 for each its outputs are written in: 3 per drive on a bus whose image
    /// fits one frame, more where ethercrab splits it over several).
    expected_wkc: u16,
}

/// How long the bus may take to reach a state.
const STATE_TIMEOUT: Duration = Duration::from_secs(10);

/// The config's drive mode as CiA 402's modes of operation (0x6060: 9 CSV, 8 CSP), and
/// its velocity unit as the EPOS4's SI unit code (0x60A9).
fn mode_and_velocity_unit(ec: &EthercatConfig) -> Result<(u8, u32), EthercatError> {
    let unit = VELOCITY_UNITS
        .iter()
        .find(|(rpm, _)| (rpm / ec.velocity_unit_rpm - 1.0).abs() < 1e-9)
        .map(|u| u.1)
        .ok_or_else(|| {
            EthercatError::State(format!(
                "ethercat.velocity_unit_rpm = {}: an EPOS4 takes 0.001, 0.01, 0.1 or 1",
                ec.velocity_unit_rpm
            ))
        })?;
    let mode = match ec.mode {
        DriveMode::Csv => 9,
        DriveMode::Csp => 8,
    };
    Ok((mode, unit))
}

impl Master {
    /// Start the master's frame I/O on `interface`.
    pub fn open(interface: &str) -> Result<Self, EthercatError> {
        let socket = socket::RawSocket::open(interface)?;
        let (tx, rx, pdu_loop) = PDU_STORAGE.try_split().map_err(|_| EthercatError::SecondMaster)?;
        let io = io::FrameIo::new(socket, tx, rx).map_err(|e| EthercatError::Socket(interface.into(), e))?;
        let timeouts = Timeouts {
            state_transition: STATE_TIMEOUT,
            // Generous for bring-up on a loaded controller: a PDU that comes late is
            // waited for, not repeated.
            pdu: Duration::from_millis(500),
            eeprom: Duration::from_secs(1),
            mailbox_echo: Duration::from_secs(1),
            mailbox_response: Duration::from_secs(2),
            ..Timeouts::default()
        };
        let config = MainDeviceConfig { dc_static_sync_iterations: 1000, ..MainDeviceConfig::default() };
        Ok(Self {
            interface: interface.into(),
            io,
            maindevice: Arc::new(MainDevice::new(pdu_loop, timeouts, config)),
            pre_op: None,
            op: None,
            outputs: Vec::new(),
            inputs: Vec::new(),
            expected_wkc: 0,
        })
    }

    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// Bring the bus to PRE-OP and say what is on it (nothing is enabled).
    pub fn scan(&mut self) -> Result<Vec<FoundDrive>, EthercatError> {
        let md = &*self.maindevice;
        let group: PreOpGroup = self
            .io
            .block_on(md.init_single_group::<MAX_DRIVES, MAX_PDI>(ethercrab::std::ethercat_now))
            .map_err(|source| EthercatError::Bus { what: "bringing the bus to PRE-OP", source })?;
        let mut found = Vec::new();
        for (position, sd) in group.iter(md).enumerate() {
            let id = sd.identity();
            let state =
                self.io.block_on(sd.status()).map(|(s, _)| format!("{s}")).unwrap_or_else(|e| format!("? ({e})"));
            found.push(FoundDrive {
                position: position as u16,
                name: sd.name().to_string(),
                vendor_id: id.vendor_id,
                product_code: id.product_id,
                revision: id.revision,
                serial: id.serial,
                state,
            });
        }
        self.pre_op = Some(group);
        Ok(found)
    }

    /// Configure every drive and bring the bus to OP with the drives disabled. The SM
    /// watchdogs are written off here (0): the cyclic exchange they guard starts when
    /// the caller starts cycling, and it arms them then ([`Master::arm_sm_watchdogs`]);
    /// armed at OP, a controller slow between its start-up and its first cycle stopped
    /// the drives before they had moved.
    pub fn start(&mut self, ec: &EthercatConfig, rate_hz: f64, current_limit_a: f64) -> Result<(), EthercatError> {
        let mut group = self.pre_op.take().ok_or_else(|| EthercatError::State("start before scan".into()))?;
        let md = &*self.maindevice;
        let period = Duration::from_nanos((1e9 / rate_hz).round() as u64);
        let (mode, unit) = mode_and_velocity_unit(ec)?;
        for mut sd in group.iter_mut(md) {
            let position = sd.configured_address() - 0x1000;
            let fail = |what: &str| {
                let what = what.to_string();
                move |source| EthercatError::Configure { position, what, source }
            };
            self.io.block_on(async {
                sd.sdo_write(0x1C12, 0, 0u8).await.map_err(fail("0x1C12:00 (RxPDO assign)"))?;
                sd.sdo_write(0x1C13, 0, 0u8).await.map_err(fail("0x1C13:00 (TxPDO assign)"))?;
                for (pdo, entries) in [(0x1600u16, &RX_MAPPING[..]), (0x1A00, &TX_MAPPING[..])] {
                    sd.sdo_write(pdo, 0, 0u8).await.map_err(fail(&format!("{pdo:#06x}:00")))?;
                    for (k, e) in entries.iter().enumerate() {
                        sd.sdo_write(pdo, k as u8 + 1, *e)
                            .await
                            .map_err(fail(&format!("{pdo:#06x}:{:02} = {e:#010x}", k + 1)))?;
                    }
                    sd.sdo_write(pdo, 0, entries.len() as u8).await.map_err(fail(&format!("{pdo:#06x}:00")))?;
                }
                sd.sdo_write(0x1C12, 1, 0x1600u16).await.map_err(fail("0x1C12:01"))?;
                sd.sdo_write(0x1C12, 0, 1u8).await.map_err(fail("0x1C12:00"))?;
                sd.sdo_write(0x1C13, 1, 0x1A00u16).await.map_err(fail("0x1C13:01"))?;
                sd.sdo_write(0x1C13, 0, 1u8).await.map_err(fail("0x1C13:00"))?;
                sd.sdo_write(0x6060, 0, mode).await.map_err(fail("0x6060 (modes of operation)"))?;
                sd.sdo_write(0x60A9, 0, unit).await.map_err(fail("0x60A9 (SI unit velocity)"))?;
                let limit_ma = (current_limit_a * 1000.0).round() as u32;
                sd.sdo_write(0x3001, 2, limit_ma).await.map_err(fail("0x3001:02 (output current limit)"))?;
                // Synchronous with SYNC0, at the servo's period.
                sd.sdo_write(0x1C32, 1, 2u16).await.map_err(fail("0x1C32:01 (sync mode)"))?;
                sd.sdo_write(0x1C32, 2, period.as_nanos() as u32).await.map_err(fail("0x1C32:02 (cycle time)"))?;
                // SM watchdog: 100 µs units (divider 2498 at 25 MHz).
                sd.register_write(RegisterAddress::WatchdogDivider, 2498u16)
                    .await
                    .map_err(fail("0x0400 (watchdog divider)"))?;
                sd.register_write(RegisterAddress::SyncManagerWatchdog, 0u16)
                    .await
                    .map_err(fail("0x0420 (SM watchdog)"))?;
                Ok::<(), EthercatError>(())
            })?;
            sd.set_dc_sync(DcSync::Sync0);
        }
        let bus = |what: &'static str| move |source| EthercatError::Bus { what, source };
        let group = self.io.block_on(async {
            let group = group.into_pre_op_pdi(md).await.map_err(bus("mapping the process data"))?;
            let group = group
                .configure_dc_sync(
                    md,
                    DcConfiguration {
                        start_delay: Duration::from_millis(50),
                        sync0_period: period,
                        sync0_shift: period / 2,
                    },
                )
                .await
                .map_err(bus("configuring distributed clocks"))?;
            let group = group.into_safe_op(md).await.map_err(bus("PRE-OP -> SAFE-OP"))?;
            group.request_into_op(md).await.map_err(bus("SAFE-OP -> OP"))
        })?;
        let drives = group.len();
        self.outputs = vec![DriveOutputs::default(); drives];
        self.op = Some(group);
        self.await_op(period)
    }

    /// Cycle the process data every `period` until every drive reports OP (its working
    /// counter then expected of every exchange), or refuse after STATE_TIMEOUT.
    fn await_op(&mut self, period: Duration) -> Result<(), EthercatError> {
        let md = &*self.maindevice;
        let bus = |what: &'static str| move |source| EthercatError::Bus { what, source };
        let deadline = Instant::now() + STATE_TIMEOUT;
        loop {
            let cycle = Instant::now();
            let (all_op, wkc) = {
                let group = self.op.as_ref().unwrap();
                let r = self.io.block_on(group.tx_rx_dc(md)).map_err(bus("process data while going to OP"))?;
                (r.all_op(), r.working_counter)
            };
            if all_op {
                self.expected_wkc = wkc;
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(EthercatError::State(format!("the bus did not reach OP within {STATE_TIMEOUT:?}")));
            }
            std::thread::sleep((cycle + period).saturating_duration_since(Instant::now()));
        }
    }

    /// Every drive's SM watchdog to `ms` (in its 100 µs counts), in one broadcast
    /// frame right after a process-data cycle (a watchdog runs from its drive's last
    /// outputs: armed drive by drive, or long after the last cycle, it fired at once).
    /// With no process data for that long, a drive stops on its own.
    pub fn arm_sm_watchdogs(&mut self, outputs: &[DriveOutputs], ms: f64) -> Result<Exchange, EthercatError> {
        let exchange = self.exchange(outputs)?;
        let counts = (ms * 10.0).round() as u16;
        let md = &*self.maindevice;
        self.io
            .block_on(
                ethercrab::Command::bwr(RegisterAddress::SyncManagerWatchdog.into())
                    .with_wkc(self.outputs.len() as u16)
                    .send(md, counts),
            )
            .map_err(|source| EthercatError::Bus { what: "arming the SM watchdogs (0x0420, every drive)", source })?;
        Ok(exchange)
    }

    /// One SDO download to the drive at bus position `position` with the bus in OP (the
    /// mailbox runs beside the process data): an object the cycle does not map, as the
    /// mode of operation or the homing parameters. `what` names the object in errors.
    pub fn sdo_write_in_op<T: ethercrab::EtherCrabWireWrite>(
        &mut self,
        position: usize,
        index: u16,
        sub: u8,
        value: T,
        what: &str,
    ) -> Result<(), EthercatError> {
        let md = &*self.maindevice;
        let group = self.op.as_ref().ok_or_else(|| EthercatError::State("SDO in OP before start".into()))?;
        let fail = |source| EthercatError::Configure { position: position as u16, what: what.to_string(), source };
        let sd = group.subdevice(md, position).map_err(fail)?;
        self.io.block_on(sd.sdo_write(index, sub, value)).map_err(fail)
    }

    /// The number of drives in OP.
    pub fn drives(&self) -> usize {
        self.outputs.len()
    }

    /// One process-data cycle: `outputs` (by bus position) out, every drive's inputs in.
    pub fn exchange(&mut self, outputs: &[DriveOutputs]) -> Result<Exchange, EthercatError> {
        let md = &*self.maindevice;
        let group = self.op.as_ref().ok_or_else(|| EthercatError::State("exchange before start".into()))?;
        for (sd, out) in group.iter(md).zip(outputs) {
            out.pack(&mut sd.outputs_raw_mut());
        }
        let started_ns = monotonic_ns();
        let response = self
            .io
            .block_on(group.tx_rx_dc(md))
            .map_err(|source| EthercatError::Bus { what: "process data", source })?;
        self.inputs.resize(group.len(), DriveInputs::default());
        for (input, sd) in self.inputs.iter_mut().zip(group.iter(md)) {
            *input = DriveInputs::unpack(&sd.inputs_raw());
        }
        Ok(Exchange {
            working_counter: response.working_counter,
            expected_working_counter: self.expected_wkc,
            dc_time_ns: response.extra.dc_system_time,
            next_cycle_due_ns: started_ns + response.extra.next_cycle_wait.as_nanos() as u64,
            after_sync0: response.extra.cycle_start_offset,
        })
    }

    /// The drives whose ESC is not in OP or flags an error, with their AL status code,
    /// read one by one (after the process data came back short: which drive left).
    /// A drive that does not answer the read either is said so.
    pub fn drives_out_of_op(&mut self) -> Vec<DriveOutOfOp> {
        let md = &*self.maindevice;
        let Some(group) = self.op.as_ref() else { return Vec::new() };
        let mut out = Vec::new();
        for (position, sd) in group.iter(md).enumerate() {
            let status = self.io.block_on(sd.register_read::<u16>(RegisterAddress::AlStatus));
            let code = self.io.block_on(sd.register_read::<ethercrab::AlStatusCode>(RegisterAddress::AlStatusCode));
            let state = match status {
                Ok(s) if s & 0x0F == 0x08 && s & 0x10 == 0 => continue,
                Ok(s) => format!("{}{}", al_state_name(s & 0x0F), if s & 0x10 != 0 { " + error" } else { "" }),
                Err(e) => format!("not answering ({e})"),
            };
            let code = code.map_or_else(|e| format!("unread ({e})"), |c| c.to_string());
            out.push(DriveOutOfOp { position: position as u16, state, code });
        }
        out
    }

    /// The round trip of each frame of the last cycle, ns: the wire's and the drives'
    /// share of it, without the master's own work.
    pub fn frame_round_trips(&self) -> &[u64] {
        self.io.round_trips()
    }

    /// Every drive's inputs from the last cycle, by bus position.
    pub fn inputs(&self) -> &[DriveInputs] {
        &self.inputs
    }

    /// Back to INIT (the drives' outputs invalid: they stop).
    pub fn stop(&mut self) -> Result<(), EthercatError> {
        let md = &*self.maindevice;
        if let Some(group) = self.op.take() {
            self.io
                .block_on(async {
                    let g = group.into_safe_op(md).await?;
                    let g = g.into_pre_op(md).await?;
                    g.into_init(md).await.map(|_| ())
                })
                .map_err(|source| EthercatError::Bus { what: "OP -> INIT", source })?;
        }
        Ok(())
    }
}

/// The bus as found against the config: one drive per cable and, with `stage`, one
/// more for the insertion stage, each of the configured identity (revision 0 in the
/// config: any). Refused before anything is enabled, naming the bus position and both
/// identities.
pub fn check_bus(found: &[FoundDrive], ec: &EthercatConfig, cables: usize, stage: bool) -> Result<(), EthercatError> {
    let drives = cables + usize::from(stage);
    if found.len() != drives {
        let what = if found.len() < drives {
            format!("missing from bus position {} on", found.len())
        } else {
            let extra: Vec<String> = found[drives..].iter().map(|d| format!("{} ({})", d.position, d.name)).collect();
            format!("extra at bus positions {}", extra.join(", "))
        };
        let arm = if stage {
            format!("{cables} cables and an insertion stage ({drives} drives)")
        } else {
            format!("{cables} cables")
        };
        return Err(EthercatError::Count { expected: drives, found: found.len(), arm, what });
    }
    for d in found {
        let revision_ok = ec.revision == 0 || d.revision == ec.revision;
        if d.vendor_id != ec.vendor_id || d.product_code != ec.product_code || !revision_ok {
            return Err(EthercatError::Identity {
                position: d.position,
                ev: ec.vendor_id,
                ep: ec.product_code,
                er: if ec.revision == 0 { String::new() } else { format!(" revision {:#010x}", ec.revision) },
                fv: d.vendor_id,
                fp: d.product_code,
                fr: d.revision,
                name: d.name.clone(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(position: u16, product: u32) -> FoundDrive {
        FoundDrive {
            position,
            name: "EPOS4".into(),
            vendor_id: 0xFB,
            product_code: product,
            revision: 0x0160_0000,
            serial: 1,
            state: "PRE-OP".into(),
        }
    }

    #[test]
    fn a_bus_unlike_the_config_is_refused_naming_the_position_and_both_identities() {
        let ec = EthercatConfig::default();
        let good: Vec<FoundDrive> = (0..3).map(|p| drive(p, ec.product_code)).collect();
        assert!(check_bus(&good, &ec, 3, false).is_ok());
        let e = check_bus(&good[..2], &ec, 3, false).unwrap_err().to_string();
        assert!(e.contains("2 drives") && e.contains("3 cables") && e.contains("position 2"), "{e}");
        let e = check_bus(&good, &ec, 2, false).unwrap_err().to_string();
        assert!(e.contains("extra at bus positions 2"), "{e}");
        // An arm on a stage has its drive after the cables'.
        assert!(check_bus(&good, &ec, 2, true).is_ok());
        let e = check_bus(&good, &ec, 3, true).unwrap_err().to_string();
        assert!(e.contains("3 cables and an insertion stage (4 drives)") && e.contains("position 3"), "{e}");
        let mut wrong = good.clone();
        wrong[1] = drive(1, 0x1234);
        let e = check_bus(&wrong, &ec, 3, false).unwrap_err().to_string();
        assert!(e.contains("position 1") && e.contains("0x63500000") && e.contains("0x00001234"), "{e}");
    }

    #[test]
    fn the_mapping_sizes_match_the_images() {
        let bytes = |m: &[u32]| m.iter().map(|e| (e & 0xFF) as usize / 8).sum::<usize>();
        assert_eq!(bytes(&RX_MAPPING), RX_BYTES);
        assert_eq!(bytes(&TX_MAPPING), TX_BYTES);
        let mut buf = [0u8; RX_BYTES];
        DriveOutputs { controlword: 0x0F, target_velocity: -5, target_position: 7, digital_outputs: GRIPPER_OUTPUT }
            .pack(&mut buf);
        assert_eq!(&buf[..6], &[0x0F, 0, 0xFB, 0xFF, 0xFF, 0xFF]);
    }
}
