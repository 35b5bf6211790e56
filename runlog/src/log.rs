//! The run log: an 8-byte magic, then frames of `[u32 length][u32 CRC-32][bincode]`
//! (little endian). The first frame is the [`Header`] (config and versions); every other
//! frame is one [`Record`], a sample of one topic with its active arrays only. A crash
//! can tear at most the last frame: the reader detects it (short or bad CRC) and
//! reports it, and everything before it stays readable.

use cdhrm_shared::services::Topic;
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Config, Health, PoseEstimate, SensorFeedback, ServoStatus, SimTruth, TaskSetpoint,
};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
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
    #[error("log format_version {found}: this reader reads {FORMAT_VERSION} (format 2 recorded the command's set values in volts; 3 in m/s, without the feedback's motor currents, drive speeds and gripper input; 4 without the insertion stage)")]
    Version { found: u32 },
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
/// What the records mean, bumped when a field's meaning changes (the framing is MAGIC's).
pub const FORMAT_VERSION: u32 = 5;
/// Frames larger than this are corrupt (the largest record is a few KiB).
pub(crate) const MAX_FRAME: u32 = 1 << 20;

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

/// The record kind (the [`RecordOf`] variant) a topic's samples are written as.
pub fn record_kind(topic: Topic) -> &'static str {
    match topic {
        Topic::SensorFeedback => "Feedback",
        Topic::SimTruth => "Truth",
        Topic::ActuatorCommand => "Command",
        Topic::ServoStatus => "Status",
        Topic::TaskSetpoint => "Task",
        Topic::CableSetpoint => "Cable",
        Topic::PoseEstimate => "Pose",
        Topic::Health => "Health",
        Topic::Supervision => "Supervision",
        Topic::Link => "Link",
        Topic::Tracker => "Tip",
    }
}

/// One frame of the log: a sample of one topic, its active arrays only. Written from the
/// sample where it lies in shared memory (`RecordOf<'a>` borrows its arrays: the recorder
/// allocates nothing per sample), read back owned ([`Record`]); both serialise alike
/// (a borrowed slice and a vector are the same sequence to serde).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RecordOf<'a> {
    Feedback {
        tick: u64,
        sampled_ns: u64,
        published_ns: u64,
        watchdog_expired: bool,
        clock_overrun: bool,
        gripper_closed: bool,
        counts: Cow<'a, [i64]>,
        displacement: Cow<'a, [f64]>,
        drive_enabled: Cow<'a, [u8]>,
        /// Each ESCON's current monitor, A.
        motor_current: Cow<'a, [f64]>,
        /// Each slider's speed from its motor's encoder, m/s; None without motor
        /// encoders (`hardware.motor_encoder_lines = 0`).
        drive_speed_m_s: Option<Cow<'a, [f64]>>,
        /// The insertion stage's linear encoder, m (None: no stage).
        stage_m: Option<f64>,
    },
    Truth {
        tick: u64,
        displacement: Cow<'a, [f64]>,
        velocity: Cow<'a, [f64]>,
        current: Cow<'a, [f64]>,
        tension: Cow<'a, [f64]>,
        /// Arm-side displacement (slider plus stretch) per cable, m.
        arm_side: Cow<'a, [f64]>,
        angles: Cow<'a, [f64]>,
        position: [f64; 3],
        /// hal-sim's own pose/tension/stretch solve: largest disagreement, m; slack cables.
        compatibility_residual_m: f64,
        slack_cables: u16,
        applied_tick: u64,
        applied_ns: u64,
        plant_step_ns: u64,
        /// The scene's object (SET3), when there is one: where, and whether held.
        object: Option<([f64; 3], bool)>,
        /// The insertion stage's true position, m (0 without one): the base's origin is
        /// at (stage_m, 0, 0) and `position` in that world frame.
        stage_m: f64,
    },
    Command {
        tick: u64,
        sampled_ns: u64,
        received_ns: u64,
        published_ns: u64,
        /// The slider speed set values, m/s.
        speed_m_s: Cow<'a, [f64]>,
        enable: Cow<'a, [u8]>,
        /// The insertion stage's speed set value, m/s, when it is enabled.
        stage_speed_m_s: Option<f64>,
    },
    Status {
        tick: u64,
        mode: u8,
        sampled_ns: u64,
        published_ns: u64,
        setpoint_planner_ns: u64,
        setpoint_kinematics_ns: u64,
        setpoint_received_ns: u64,
        desired: Cow<'a, [f64]>,
        measured: Cow<'a, [f64]>,
        command: Cow<'a, [f64]>,
        /// The insertion stage's channel: desired, measured (m) and command (m/s).
        stage: Option<[f64; 3]>,
    },
    Task {
        tick: u64,
        published_ns: u64,
        position: [f64; 3],
        velocity: [f64; 3],
        tool_down: bool,
        last: bool,
        sequence: u64,
        /// A follow-the-leader task's stage position, m.
        stage_m: Option<f64>,
    },
    Cable {
        tick: u64,
        planner_ns: u64,
        received_ns: u64,
        published_ns: u64,
        displacement: Cow<'a, [f64]>,
        rate: Cow<'a, [f64]>,
        angles: Cow<'a, [f64]>,
        reachable: bool,
        rate_limited: bool,
        position_error: f64,
        solve_ns: u64,
        /// The insertion stage's setpoint, m (None: no stage).
        stage_m: Option<f64>,
    },
    Pose {
        tick: u64,
        angles: Cow<'a, [f64]>,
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
    /// A supervision event of the launcher (`SupervisionNote`).
    Supervision {
        tick: u64,
        published_ns: u64,
        level: u8,
        text: Cow<'a, str>,
    },
    /// The link to the other host as this host's bridge saw it (`LinkStatus`, a run
    /// across two hosts): whether it was up, the peer's live processes, the samples
    /// across, and the round trip of the timed stream (ns, this host's clock).
    Link {
        published_ns: u64,
        link_up: bool,
        remote_alive: u32,
        sent: u64,
        received: u64,
        refused: u64,
        last_received_ns: u64,
        round_trips: u64,
        round_trip_p50_ns: u64,
        round_trip_p99_ns: u64,
        round_trip_max_ns: u64,
    },
    /// The tip as the external tracker measured it at `tick` (`TipMeasurement`; None in a
    /// dropout). Appended last: logs written before it read as they did.
    Tip {
        tick: u64,
        measured_ns: u64,
        published_ns: u64,
        position: Option<[f64; 3]>,
    },
}

/// A record read back from a log: owns its arrays.
pub type Record = RecordOf<'static>;

impl RecordOf<'_> {
    /// The tick of the clock the sample is for (a Health sample's is its process's own
    /// count, not the clock's: none).
    pub fn clock_tick(&self) -> Option<u64> {
        match self {
            Self::Feedback { tick, .. }
            | Self::Truth { tick, .. }
            | Self::Command { tick, .. }
            | Self::Status { tick, .. }
            | Self::Task { tick, .. }
            | Self::Cable { tick, .. }
            | Self::Pose { tick, .. }
            | Self::Tip { tick, .. } => Some(*tick),
            Self::Health { .. } | Self::Supervision { .. } | Self::Link { .. } => None,
        }
    }

    /// The record with its arrays copied out of the sample it borrows, through the log's
    /// own encoding, which both forms share (tests keep records of samples they drop).
    pub fn into_owned(self) -> Record {
        let (owned, _) = bincode::serde::decode_from_slice(&encode(&self), bincode::config::standard())
            .expect("a record decodes from its own encoding");
        owned
    }
}

impl<'a> From<&'a cdhrm_shared::SupervisionNote> for RecordOf<'a> {
    fn from(n: &'a cdhrm_shared::SupervisionNote) -> Self {
        Self::Supervision {
            tick: n.tick,
            published_ns: n.published_ns,
            level: n.level,
            text: n
                .text()
                .map_or_else(|| Cow::Owned(format!("(a malformed note of {} bytes)", n.text_len)), Cow::Borrowed),
        }
    }
}

impl From<&cdhrm_shared::LinkStatus> for RecordOf<'_> {
    fn from(l: &cdhrm_shared::LinkStatus) -> Self {
        Self::Link {
            published_ns: l.published_ns,
            link_up: l.link_up != 0,
            remote_alive: l.remote_alive,
            sent: l.sent,
            received: l.received,
            refused: l.refused,
            last_received_ns: l.last_received_ns,
            round_trips: l.round_trips,
            round_trip_p50_ns: l.round_trip_p50_ns,
            round_trip_p99_ns: l.round_trip_p99_ns,
            round_trip_max_ns: l.round_trip_max_ns,
        }
    }
}

fn active<T: Clone>(values: &[T], count: u32) -> Cow<'_, [T]> {
    Cow::Borrowed(&values[..(count as usize).min(values.len())])
}

impl<'a> From<&'a SensorFeedback> for RecordOf<'a> {
    fn from(s: &'a SensorFeedback) -> Self {
        Self::Feedback {
            tick: s.tick,
            sampled_ns: s.sampled_ns,
            published_ns: s.published_ns,
            watchdog_expired: s.watchdog_expired != 0,
            clock_overrun: s.clock_overrun != 0,
            gripper_closed: s.gripper_closed != 0,
            counts: active(&s.encoder_counts, s.cable_count),
            displacement: active(&s.displacement, s.cable_count),
            drive_enabled: active(&s.drive_enabled, s.cable_count),
            motor_current: active(&s.motor_current, s.cable_count),
            drive_speed_m_s: (s.drive_speed_read != 0).then(|| active(&s.drive_speed_m_s, s.cable_count)),
            stage_m: (s.stage != 0).then_some(s.stage_m),
        }
    }
}
impl<'a> From<&'a SimTruth> for RecordOf<'a> {
    fn from(s: &'a SimTruth) -> Self {
        Self::Truth {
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
            stage_m: s.stage_m,
        }
    }
}
impl<'a> From<&'a ActuatorCommand> for RecordOf<'a> {
    fn from(s: &'a ActuatorCommand) -> Self {
        Self::Command {
            tick: s.tick,
            sampled_ns: s.sampled_ns,
            received_ns: s.servo_received_ns,
            published_ns: s.servo_published_ns,
            speed_m_s: active(&s.speed_m_s, s.cable_count),
            enable: active(&s.enable, s.cable_count),
            stage_speed_m_s: (s.stage_enable != 0).then_some(s.stage_speed_m_s),
        }
    }
}
impl<'a> From<&'a ServoStatus> for RecordOf<'a> {
    fn from(s: &'a ServoStatus) -> Self {
        Self::Status {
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
            stage: (s.stage != 0).then_some([s.stage_desired_m, s.stage_measured_m, s.stage_command_m_s]),
        }
    }
}
impl<'a> From<&'a TaskSetpoint> for RecordOf<'a> {
    fn from(s: &'a TaskSetpoint) -> Self {
        Self::Task {
            tick: s.tick,
            published_ns: s.planner_published_ns,
            position: s.position,
            velocity: s.velocity,
            tool_down: s.tool_down != 0,
            last: s.last != 0,
            sequence: s.sequence,
            stage_m: (s.follow != 0).then_some(s.stage_m),
        }
    }
}
impl<'a> From<&'a CableSetpoint> for RecordOf<'a> {
    fn from(s: &'a CableSetpoint) -> Self {
        Self::Cable {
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
            stage_m: (s.stage != 0).then_some(s.stage_m),
        }
    }
}
impl<'a> From<&'a PoseEstimate> for RecordOf<'a> {
    fn from(s: &'a PoseEstimate) -> Self {
        Self::Pose {
            tick: s.tick,
            angles: active(&s.angles, s.angle_count),
            position: s.position,
            residual: s.residual,
        }
    }
}
impl From<&cdhrm_shared::TipMeasurement> for RecordOf<'_> {
    fn from(s: &cdhrm_shared::TipMeasurement) -> Self {
        Self::Tip {
            tick: s.tick,
            measured_ns: s.measured_ns,
            published_ns: s.published_ns,
            position: (s.valid == 1).then_some(s.position),
        }
    }
}
impl<'a> From<&'a Health> for RecordOf<'a> {
    fn from(s: &'a Health) -> Self {
        Self::Health {
            kind: s.kind,
            state: s.state,
            tick: s.tick,
            pid: s.pid,
            cycles: s.cycles,
            rejected: s.rejected,
            overruns: s.overruns,
            last_fault: s.last_fault,
            fault_cable: s.fault_detail,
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

    pub fn record(&mut self, record: &RecordOf<'_>) -> std::io::Result<()> {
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

/// What a run's log says of itself besides its records: its header, how many records
/// were read, and what was torn or skipped (as in [`Log`]).
#[derive(Debug, Clone)]
pub struct RunMeta {
    pub header: Header,
    pub records: usize,
    pub torn: Option<String>,
    pub skipped_parts: Vec<String>,
}

/// One log file, streamed: its header, how many records it gave `each`, its tear.
pub(crate) fn read_part(
    path: &Path,
    each: &mut impl FnMut(Record),
) -> Result<(Header, usize, Option<String>), LogError> {
    let file = std::fs::File::open(path).map_err(|source| LogError::Io { path: path.into(), source })?;
    read_frames(std::io::BufReader::with_capacity(1 << 20, file), each).map_err(|e| match e {
        LogError::Io { source, .. } => LogError::Io { path: path.into(), source },
        e => LogError::In { path: path.into(), source: Box::new(e) },
    })
}

pub fn read(path: &Path) -> Result<Log, LogError> {
    let mut records = Vec::new();
    let (header, _, torn) = read_part(path, &mut |r| records.push(r))?;
    Ok(Log { header, records, torn, skipped_parts: Vec::new() })
}

pub fn parse(bytes: &[u8]) -> Result<Log, LogError> {
    let mut records = Vec::new();
    let (header, _, torn) = read_frames(bytes, &mut |r| records.push(r))?;
    Ok(Log { header, records, torn, skipped_parts: Vec::new() })
}

/// Up to `buf.len()` bytes from `input`, fewer only at its end.
fn read_up_to(input: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// The frames of one log from `input`: the header, then each record to `each` until the
/// end or the first frame that is torn, fails its checksum or does not decode (its
/// description, and where it was, is the third value; everything before it was read).
pub(crate) fn read_frames(
    mut input: impl Read,
    each: &mut impl FnMut(Record),
) -> Result<(Header, usize, Option<String>), LogError> {
    let io = |source| LogError::Io { path: PathBuf::new(), source };
    let mut magic = [0u8; MAGIC.len()];
    let got = read_up_to(&mut input, &mut magic).map_err(io)?;
    if got < MAGIC.len() || &magic != MAGIC {
        return Err(LogError::NotALog { empty: got == 0 });
    }
    let (mut at, mut header, mut records, mut torn) = (MAGIC.len(), None::<Header>, 0, None);
    let mut payload = Vec::new();
    loop {
        let mut head = [0u8; 8];
        let got = read_up_to(&mut input, &mut head).map_err(io)?;
        if got == 0 {
            break;
        }
        if got < head.len() {
            torn = Some(format!("torn frame header at byte {at}"));
            break;
        }
        let word = |i: usize| u32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
        let (len, crc) = (word(0), word(4));
        if len > MAX_FRAME {
            torn = Some(format!("torn frame at byte {at} ({len} bytes announced)"));
            break;
        }
        payload.resize(len as usize, 0);
        let got = read_up_to(&mut input, &mut payload).map_err(io)?;
        if got < payload.len() {
            torn = Some(format!("torn frame at byte {at} ({len} bytes announced, {got} left)"));
            break;
        }
        if crc32fast::hash(&payload) != crc {
            torn = Some(format!("checksum mismatch in frame at byte {at}"));
            break;
        }
        at += 8 + payload.len();
        if header.is_none() {
            let (h, _): (Header, usize) = bincode::serde::decode_from_slice(&payload, bincode::config::standard())
                .map_err(LogError::BadHeader)?;
            if h.format_version != FORMAT_VERSION {
                return Err(LogError::Version { found: h.format_version });
            }
            header = Some(h);
            continue;
        }
        match bincode::serde::decode_from_slice::<Record, _>(&payload, bincode::config::standard()) {
            Ok((r, _)) => {
                each(r);
                records += 1;
            }
            Err(e) => {
                torn = Some(format!("undecodable record {records}: {e}"));
                break;
            }
        }
    }
    let header = header.ok_or(LogError::NoHeader)?;
    Ok((header, records, torn))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::{for_each_in_run, read_run, read_run_header};

    fn header() -> Header {
        Header {
            software_version: "test".into(),
            format_version: FORMAT_VERSION,
            domain: "d".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: Config::default().to_toml_string(),
        }
    }

    fn sample_log(n: u64) -> Vec<u8> {
        let mut w = Writer::new(Vec::new(), &header()).unwrap();
        for tick in 0..n {
            w.record(&Record::Pose { tick, angles: vec![0.1; 10].into(), position: [0.6, 0.0, 0.0], residual: 0.0 })
                .unwrap();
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
    fn a_log_of_another_format_is_refused_naming_its_version() {
        // Format 2 recorded the command in volts: read as m/s it would be wrong, not
        // unreadable. Format 3's feedback lacks fields 4 has: its records would not decode.
        for old in [2, 3] {
            let mut w = Writer::new(Vec::new(), &Header { format_version: old, ..header() }).unwrap();
            let pose = Record::Pose { tick: 0, angles: vec![0.1; 10].into(), position: [0.6, 0.0, 0.0], residual: 0.0 };
            w.record(&pose).unwrap();
            let err = read_frames(w.out.as_slice(), &mut |_| {}).unwrap_err();
            assert!(matches!(err, LogError::Version { found } if found == old), "{err}");
            assert!(err.to_string().contains(&format!("format_version {old}")), "{err}");
        }
    }

    #[test]
    fn the_feedback_keeps_its_currents_gripper_and_drive_speeds_where_read() {
        let mut fb = SensorFeedback::zeroed();
        fb.cable_count = 3;
        fb.gripper_closed = 1;
        fb.motor_current[..3].copy_from_slice(&[0.5, -0.25, 1.0]);
        fb.drive_speed_m_s[..4].copy_from_slice(&[1e-3, -2e-3, 3e-3, 9.0]);
        let read_back = |fb: &SensorFeedback| {
            let mut w = Writer::new(Vec::new(), &header()).unwrap();
            w.record(&RecordOf::from(fb)).unwrap();
            w.flush().unwrap();
            let mut records = Vec::new();
            read_frames(w.out.as_slice(), &mut |r| records.push(r)).unwrap();
            records.pop().unwrap()
        };
        let Record::Feedback { gripper_closed, motor_current, drive_speed_m_s, .. } = read_back(&fb) else {
            panic!("not a feedback record")
        };
        assert!(gripper_closed);
        assert_eq!(motor_current.as_ref(), &[0.5, -0.25, 1.0]);
        assert_eq!(drive_speed_m_s.as_deref(), None, "no motor encoder: the speed field is not a reading");
        fb.drive_speed_read = 1;
        let Record::Feedback { drive_speed_m_s, .. } = read_back(&fb) else { panic!("not a feedback record") };
        assert_eq!(drive_speed_m_s.as_deref(), Some(&[1e-3, -2e-3, 3e-3][..]), "the active cables' only");
        // The MCAP's per-topic message holds the same fields, read back alike.
        let record = RecordOf::from(&fb).into_owned();
        let (kind, _, fields) = crate::mcap::split(&record);
        assert_eq!(crate::mcap::record_of(kind, fields.to_string().as_bytes()), Some(record));
    }

    #[test]
    fn the_header_is_read_alone_and_the_records_streamed_in_order() {
        let dir = std::env::temp_dir().join(format!("cdhrm-log-stream-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // More records than the header read's window (MAX_FRAME bytes) holds.
        std::fs::write(dir.join("log.bin"), sample_log(20_000)).unwrap();
        assert_eq!(read_run_header(&dir).unwrap().domain, "d");
        let mut ticks = Vec::new();
        let meta = for_each_in_run(&dir, |r| ticks.push(r.clock_tick().unwrap())).unwrap();
        assert_eq!((meta.records, meta.torn), (20_000, None));
        assert!(ticks.iter().copied().eq(0..20_000));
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
