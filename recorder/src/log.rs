//! The run log: an 8-byte magic, then frames of `[u32 length][u32 CRC-32][bincode]`
//! (little endian). The first frame is the [`Header`] (config and versions); every other
//! frame is one [`Record`], a sample of one topic with its active arrays only. A crash
//! can tear at most the last frame: the reader detects it (short or bad CRC) and
//! reports it, and everything before it stays readable.

use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Config, Health, PoseEstimate, SensorFeedback, ServoStatus, SimTruth, TaskSetpoint,
};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Why a log (or a part of one) cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("not a cdhrm run log (bad magic{})", if *.empty { ", the file is empty" } else { "" })]
    NotALog { empty: bool },
    #[error("log has no header frame")]
    NoHeader,
    #[error("bad header: {0}")]
    BadHeader(#[source] bincode::error::DecodeError),
    #[error("the header's config: {0}")]
    Config(#[source] cdhrm_shared::ConfigError),
    #[error("{path}: {source}")]
    In {
        path: PathBuf,
        #[source]
        source: Box<LogError>,
    },
}

pub const MAGIC: &[u8; 8] = b"CDHRMLG1";
/// Frames larger than this are corrupt (the largest record is a few KiB).
const MAX_FRAME: u32 = 1 << 20;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub software_version: String,
    pub format_version: u32,
    pub domain: String,
    pub lockstep: bool,
    pub started_unix_s: f64,
    /// The run's configuration as TOML (kept as text so the log never depends on the
    /// exact struct layout of a later version).
    pub config_toml: String,
}

impl Header {
    pub fn config(&self) -> Result<Config, LogError> {
        Config::from_toml_str(&self.config_toml, "log header").map_err(LogError::Config)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Feedback {
        tick: u64,
        sampled_ns: u64,
        published_ns: u64,
        watchdog_expired: bool,
        clock_overrun: bool,
        counts: Vec<i64>,
        displacement: Vec<f64>,
        drive_enabled: Vec<u8>,
    },
    Truth {
        tick: u64,
        displacement: Vec<f64>,
        velocity: Vec<f64>,
        current: Vec<f64>,
        tension: Vec<f64>,
        /// Arm-side displacement (slider plus stretch) per cable, m.
        arm_side: Vec<f64>,
        angles: Vec<f64>,
        position: [f64; 3],
        /// hal-sim's own pose/tension/stretch solve: largest disagreement, m; slack cables.
        compatibility_residual_m: f64,
        slack_cables: u16,
        applied_tick: u64,
        applied_ns: u64,
        plant_step_ns: u64,
        /// The scene's object (SET3), when there is one: where, and whether held.
        object: Option<([f64; 3], bool)>,
    },
    Command {
        tick: u64,
        sampled_ns: u64,
        received_ns: u64,
        published_ns: u64,
        volts: Vec<f64>,
        enable: Vec<u8>,
    },
    Status {
        tick: u64,
        mode: u8,
        sampled_ns: u64,
        published_ns: u64,
        setpoint_planner_ns: u64,
        setpoint_kinematics_ns: u64,
        setpoint_received_ns: u64,
        desired: Vec<f64>,
        measured: Vec<f64>,
        command: Vec<f64>,
    },
    Task {
        tick: u64,
        published_ns: u64,
        position: [f64; 3],
        velocity: [f64; 3],
        tool_down: bool,
        last: bool,
        sequence: u64,
    },
    Cable {
        tick: u64,
        planner_ns: u64,
        received_ns: u64,
        published_ns: u64,
        displacement: Vec<f64>,
        rate: Vec<f64>,
        angles: Vec<f64>,
        reachable: bool,
        rate_limited: bool,
        position_error: f64,
        solve_ns: u64,
    },
    Pose {
        tick: u64,
        angles: Vec<f64>,
        position: [f64; 3],
        residual: f64,
    },
    Health {
        kind: u8,
        state: u8,
        tick: u64,
        pid: u32,
        cycles: u64,
        rejected: u64,
        overruns: u64,
        last_fault: u32,
        fault_cable: u32,
        published_ns: u64,
    },
}

impl Record {
    /// The tick of the clock the sample is for (a Health sample's is its process's own
    /// count, not the clock's: none).
    pub fn clock_tick(&self) -> Option<u64> {
        match self {
            Record::Feedback { tick, .. }
            | Record::Truth { tick, .. }
            | Record::Command { tick, .. }
            | Record::Status { tick, .. }
            | Record::Task { tick, .. }
            | Record::Cable { tick, .. }
            | Record::Pose { tick, .. } => Some(*tick),
            Record::Health { .. } => None,
        }
    }
}

fn active<T: Copy>(values: &[T], count: u32) -> Vec<T> {
    values[..(count as usize).min(values.len())].to_vec()
}

impl From<&SensorFeedback> for Record {
    fn from(s: &SensorFeedback) -> Self {
        Record::Feedback {
            tick: s.tick,
            sampled_ns: s.sampled_ns,
            published_ns: s.published_ns,
            watchdog_expired: s.watchdog_expired != 0,
            clock_overrun: s.clock_overrun != 0,
            counts: active(&s.encoder_counts, s.cable_count),
            displacement: active(&s.displacement, s.cable_count),
            drive_enabled: active(&s.drive_enabled, s.cable_count),
        }
    }
}
impl From<&SimTruth> for Record {
    fn from(s: &SimTruth) -> Self {
        Record::Truth {
            tick: s.tick,
            displacement: active(&s.displacement, s.cable_count),
            velocity: active(&s.velocity, s.cable_count),
            tension: active(&s.tension, s.cable_count),
            current: active(&s.current, s.cable_count),
            arm_side: active(&s.arm_side, s.cable_count),
            angles: active(&s.angles, s.angle_count),
            position: s.position,
            compatibility_residual_m: s.compatibility_residual_m,
            slack_cables: s.slack_cables,
            applied_tick: s.applied_tick,
            applied_ns: s.applied_ns,
            plant_step_ns: s.plant_step_ns,
            object: (s.object_present != 0).then_some((s.object_position, s.object_grasped != 0)),
        }
    }
}
impl From<&ActuatorCommand> for Record {
    fn from(s: &ActuatorCommand) -> Self {
        Record::Command {
            tick: s.tick,
            sampled_ns: s.sampled_ns,
            received_ns: s.servo_received_ns,
            published_ns: s.servo_published_ns,
            volts: active(&s.set_value_v, s.cable_count),
            enable: active(&s.enable, s.cable_count),
        }
    }
}
impl From<&ServoStatus> for Record {
    fn from(s: &ServoStatus) -> Self {
        Record::Status {
            tick: s.tick,
            mode: s.mode,
            sampled_ns: s.sampled_ns,
            published_ns: s.servo_published_ns,
            setpoint_planner_ns: s.setpoint_planner_published_ns,
            setpoint_kinematics_ns: s.setpoint_kinematics_published_ns,
            setpoint_received_ns: s.setpoint_received_ns,
            desired: active(&s.desired, s.cable_count),
            measured: active(&s.measured, s.cable_count),
            command: active(&s.command, s.cable_count),
        }
    }
}
impl From<&TaskSetpoint> for Record {
    fn from(s: &TaskSetpoint) -> Self {
        Record::Task {
            tick: s.tick,
            published_ns: s.planner_published_ns,
            position: s.position,
            velocity: s.velocity,
            tool_down: s.tool_down != 0,
            last: s.last != 0,
            sequence: s.sequence,
        }
    }
}
impl From<&CableSetpoint> for Record {
    fn from(s: &CableSetpoint) -> Self {
        Record::Cable {
            tick: s.tick,
            planner_ns: s.planner_published_ns,
            received_ns: s.kinematics_received_ns,
            published_ns: s.kinematics_published_ns,
            displacement: active(&s.displacement, s.cable_count),
            rate: active(&s.rate, s.cable_count),
            angles: active(&s.angles, s.angle_count),
            reachable: s.reachable != 0,
            rate_limited: s.rate_limited != 0,
            position_error: s.position_error,
            solve_ns: s.solve_ns,
        }
    }
}
impl From<&PoseEstimate> for Record {
    fn from(s: &PoseEstimate) -> Self {
        Record::Pose {
            tick: s.tick,
            angles: active(&s.angles, s.angle_count),
            position: s.position,
            residual: s.residual,
        }
    }
}
impl From<&Health> for Record {
    fn from(s: &Health) -> Self {
        Record::Health {
            kind: s.kind,
            state: s.state,
            tick: s.tick,
            pid: s.pid,
            cycles: s.cycles,
            rejected: s.rejected,
            overruns: s.overruns,
            last_fault: s.last_fault,
            fault_cable: s.fault_cable,
            published_ns: s.published_ns,
        }
    }
}

fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(value, bincode::config::standard()).expect("log records always encode")
}

/// Appends frames to a log file.
pub struct Writer<W: Write> {
    out: W,
    pub frames: u64,
    /// The frame being encoded, reused: a fresh vector per record, grown by
    /// reallocation, was an eighth of the recorder's time.
    encoded: Vec<u8>,
}

impl<W: Write> Writer<W> {
    pub fn new(mut out: W, header: &Header) -> std::io::Result<Self> {
        out.write_all(MAGIC)?;
        let mut w = Self { out, frames: 0, encoded: Vec::with_capacity(4096) };
        w.frame(&encode(header))?;
        w.frames = 0;
        Ok(w)
    }

    fn frame(&mut self, payload: &[u8]) -> std::io::Result<()> {
        self.out.write_all(&(payload.len() as u32).to_le_bytes())?;
        self.out.write_all(&crc32fast::hash(payload).to_le_bytes())?;
        self.out.write_all(payload)?;
        self.frames += 1;
        Ok(())
    }

    pub fn record(&mut self, record: &Record) -> std::io::Result<()> {
        let mut encoded = std::mem::take(&mut self.encoded);
        encoded.clear();
        bincode::serde::encode_into_std_write(record, &mut encoded, bincode::config::standard())
            .expect("log records always encode");
        let written = self.frame(&encoded);
        self.encoded = encoded;
        written
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer (flush first).
    pub fn get_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// The underlying writer (flush first).
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// A log read back.
#[derive(Debug, Clone)]
pub struct Log {
    pub header: Header,
    pub records: Vec<Record>,
    /// Set when the file ends inside a frame or a frame's CRC fails: what, and at which
    /// byte offset. Everything before it was read.
    pub torn: Option<String>,
    /// Parts of the run's log that could not be read at all (an empty part a recorder
    /// restarted on a full disk left, say), each with why: skipped, the rest read.
    pub skipped_parts: Vec<String>,
}

/// A run's whole log: `log.bin` and the parts a restarted recorder wrote
/// (`log.1.bin`, ...), records in order. `torn` reports the first part's tear; a part
/// that cannot be read at all is skipped and named in `skipped_parts` (the first,
/// `log.bin`, holds the header and must be readable).
pub fn read_run(run_dir: &Path) -> Result<Log, LogError> {
    // A run kept (or shared) as its MCAP alone is read from that.
    if !run_dir.join("log.bin").exists() && run_dir.join("run.mcap").exists() {
        return crate::mcap::read(&run_dir.join("run.mcap"));
    }
    let mut log = read(&run_dir.join("log.bin"))?;
    for n in 1.. {
        let part = run_dir.join(format!("log.{n}.bin"));
        if !part.exists() {
            break;
        }
        let more = match read(&part) {
            Ok(more) => more,
            Err(e) => {
                log.skipped_parts.push(e.to_string());
                continue;
            }
        };
        if log.torn.is_none() {
            log.torn = more.torn.map(|t| format!("log.{n}.bin: {t}"));
        }
        log.records.extend(more.records);
    }
    Ok(log)
}

pub fn read(path: &Path) -> Result<Log, LogError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| LogError::Io { path: path.into(), source })?;
    parse(&bytes).map_err(|e| LogError::In { path: path.into(), source: Box::new(e) })
}

pub fn parse(bytes: &[u8]) -> Result<Log, LogError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(LogError::NotALog { empty: bytes.is_empty() });
    }
    let mut at = MAGIC.len();
    let mut frames = Vec::new();
    let mut torn = None;
    while at < bytes.len() {
        if bytes.len() - at < 8 {
            torn = Some(format!("torn frame header at byte {at}"));
            break;
        }
        // The 8 header bytes are there (checked above).
        let word = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        let (len, crc) = (word(at), word(at + 4));
        if len > MAX_FRAME || bytes.len() - at - 8 < len as usize {
            torn = Some(format!("torn frame at byte {at} ({len} bytes announced, {} left)", bytes.len() - at - 8));
            break;
        }
        let payload = &bytes[at + 8..at + 8 + len as usize];
        if crc32fast::hash(payload) != crc {
            torn = Some(format!("checksum mismatch in frame at byte {at}"));
            break;
        }
        frames.push(payload);
        at += 8 + len as usize;
    }
    let Some((first, rest)) = frames.split_first() else {
        return Err(LogError::NoHeader);
    };
    let (header, _): (Header, usize) =
        bincode::serde::decode_from_slice(first, bincode::config::standard()).map_err(LogError::BadHeader)?;
    let mut records = Vec::with_capacity(rest.len());
    for (i, payload) in rest.iter().enumerate() {
        match bincode::serde::decode_from_slice::<Record, _>(payload, bincode::config::standard()) {
            Ok((r, _)) => records.push(r),
            Err(e) => {
                torn = Some(format!("undecodable record {i}: {e}"));
                break;
            }
        }
    }
    Ok(Log { header, records, torn, skipped_parts: Vec::new() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            software_version: "test".into(),
            format_version: 1,
            domain: "d".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: Config::default().to_toml_string(),
        }
    }

    fn sample_log(n: u64) -> Vec<u8> {
        let mut w = Writer::new(Vec::new(), &header()).unwrap();
        for tick in 0..n {
            w.record(&Record::Pose { tick, angles: vec![0.1; 10], position: [0.6, 0.0, 0.0], residual: 0.0 }).unwrap();
        }
        w.out
    }

    #[test]
    fn a_run_reads_every_readable_part_and_names_the_others() {
        let dir = std::env::temp_dir().join(format!("cdhrm-log-parts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("log.bin"), sample_log(3)).unwrap();
        // A recorder restarted on a full disk: its part is empty.
        std::fs::write(dir.join("log.1.bin"), b"").unwrap();
        std::fs::write(dir.join("log.2.bin"), sample_log(2)).unwrap();
        let log = read_run(&dir).unwrap();
        assert_eq!(log.records.len(), 5, "log.bin's 3 and log.2.bin's 2");
        assert_eq!(log.skipped_parts.len(), 1, "{:?}", log.skipped_parts);
        assert!(log.skipped_parts[0].contains("log.1.bin") && log.skipped_parts[0].contains("empty"));
        // The first part holds the header: without it there is no run to read.
        std::fs::write(dir.join("log.bin"), b"").unwrap();
        assert!(
            matches!(read_run(&dir), Err(LogError::In { source, .. }) if matches!(*source, LogError::NotALog { empty: true }))
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn round_trip() {
        let log = parse(&sample_log(5)).unwrap();
        assert_eq!(log.records.len(), 5);
        assert!(log.torn.is_none());
        assert_eq!(log.header.config().unwrap(), Config::default());
    }

    #[test]
    fn torn_tail_is_reported_and_everything_before_it_kept() {
        let bytes = sample_log(5);
        for cut in 1..30 {
            let log = parse(&bytes[..bytes.len() - cut]).unwrap();
            assert_eq!(log.records.len(), 4, "cut {cut}");
            assert!(log.torn.is_some());
        }
        let mut flipped = bytes.clone();
        let last = flipped.len() - 3;
        flipped[last] ^= 0xff;
        let log = parse(&flipped).unwrap();
        assert_eq!(log.records.len(), 4);
        assert!(log.torn.unwrap().contains("checksum"));
    }
}
