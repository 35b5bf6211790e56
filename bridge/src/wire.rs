//! What crosses the link for one sample: a header that says which build and which run
//! it belongs to, then the sample as it lies in shared memory, less the unused tails of
//! its counted arrays (an arm of 5 joints sends 120 bytes of a 1536-byte array).
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `CDHB` |
//! | 8 | layout: [`layout_hash`] of the build that sent it (little-endian) |
//! | 8 | config: [`config_hash`] of the run's config (little-endian) |
//! | n | the sample: its bytes up to its first counted array, each array's active entries, the fields between and after them |
//!
//! A receiver rebuilds the sample with every unused tail zero: what
//! [`Payload::active_copy`] gives on the sending host. Two builds whose samples differ
//! in layout, or two hosts running different configs, refuse each other's samples.

use cdhrm_shared::{CountedBy, Payload, PlainData};

const MAGIC: &[u8; 4] = b"CDHB";
/// Bytes before the sample.
pub const HEADER_BYTES: usize = 20;
/// Bumped when this format changes (the header, or how a sample is cut).
const FORMAT_VERSION: u64 = 1;

/// Why a received sample was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("not a cdhrm bridge sample ({0} bytes, no CDHB header)")]
    NotASample(usize),
    #[error("sent by a build of another sample layout ({theirs:016x}, this build {ours:016x}): build both hosts from the same source")]
    Layout { theirs: u64, ours: u64 },
    #[error("sent by a host running another config (hash {theirs:016x}, this host {ours:016x}): give both hosts the same config file")]
    Config { theirs: u64, ours: u64 },
    #[error("{kind}: {got} bytes where its counts ({cables} cables, {angles} angles) make {expected}")]
    Length { kind: &'static str, got: usize, expected: usize, cables: usize, angles: usize },
}

/// FNV-1a, 64 bits: stable across builds, platforms and Rust versions (std's hashers
/// promise none of that).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// The hash of a config: of its canonical TOML, as every process writes it.
pub fn config_hash(config: &cdhrm_shared::Config) -> u64 {
    fnv1a(config.to_toml_string().as_bytes())
}

/// One payload's layout: its size, alignment and counted arrays.
fn describe<T: Payload>(name: &str, out: &mut String) {
    use std::fmt::Write;
    let _ = write!(out, "{name}:{}:{};", std::mem::size_of::<T>(), std::mem::align_of::<T>());
    for a in T::ARRAYS {
        let by = match a.counted_by {
            CountedBy::Cables => 'c',
            CountedBy::Angles => 'a',
        };
        let _ = write!(out, "{}+{}x{}{by};", a.offset, a.element_bytes, a.capacity);
    }
}

/// The layout of every sample this build carries, and this format's version: equal on
/// two builds only if their samples are cut and laid out the same.
pub fn layout_hash() -> u64 {
    use cdhrm_shared::*;
    let mut text = format!("cdhrm-bridge wire {FORMAT_VERSION};");
    describe::<TaskSetpoint>("TaskSetpoint", &mut text);
    describe::<CableSetpoint>("CableSetpoint", &mut text);
    describe::<ActuatorCommand>("ActuatorCommand", &mut text);
    describe::<SensorFeedback>("SensorFeedback", &mut text);
    describe::<ServoStatus>("ServoStatus", &mut text);
    describe::<PoseEstimate>("PoseEstimate", &mut text);
    describe::<SimTruth>("SimTruth", &mut text);
    describe::<Health>("Health", &mut text);
    describe::<SupervisionNote>("SupervisionNote", &mut text);
    describe::<TipMeasurement>("TipMeasurement", &mut text);
    fnv1a(text.as_bytes())
}

/// The build and the run every sample is stamped with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    pub layout: u64,
    pub config: u64,
}

/// The sample's bytes as they lie in memory.
fn bytes_of<T: Payload>(value: &T) -> &[u8] {
    // SAFETY: T is plain data without implicit padding (Payload's contract: repr(C)
    // integers and floats, explicit `_pad` fields, sizes checked at compile time in
    // cdhrm-shared), so all of its bytes are initialised.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The parts of a `T` that cross: (from, to) byte ranges, given its counts.
fn parts<T: Payload>(counts: (usize, usize)) -> impl Iterator<Item = (usize, usize)> {
    let mut from = 0;
    let mut arrays = T::ARRAYS.iter();
    std::iter::from_fn(move || {
        if from > std::mem::size_of::<T>() {
            return None;
        }
        let Some(a) = arrays.next() else {
            let last = (from, std::mem::size_of::<T>());
            from = usize::MAX;
            return Some(last);
        };
        let count = match a.counted_by {
            CountedBy::Cables => counts.0,
            CountedBy::Angles => counts.1,
        };
        let part = (from, a.offset + count.min(a.capacity) * a.element_bytes);
        from = a.offset + a.capacity * a.element_bytes;
        Some(part)
    })
}

/// Append `value` to `out` as it crosses, after the header.
pub fn encode<T: Payload>(stamp: Stamp, value: &T, out: &mut Vec<u8>) {
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&stamp.layout.to_le_bytes());
    out.extend_from_slice(&stamp.config.to_le_bytes());
    let bytes = bytes_of(value);
    for (from, to) in parts::<T>(value.counts()) {
        out.extend_from_slice(&bytes[from..to]);
    }
}

/// The sample in `data`, checked against this build and run.
pub fn decode<T: Payload + PlainData>(ours: Stamp, data: &[u8]) -> Result<T, Refusal> {
    if data.len() < HEADER_BYTES || &data[..4] != MAGIC {
        return Err(Refusal::NotASample(data.len()));
    }
    let word = |at: usize| u64::from_le_bytes(data[at..at + 8].try_into().expect("8 bytes"));
    let theirs = Stamp { layout: word(4), config: word(12) };
    if theirs.layout != ours.layout {
        return Err(Refusal::Layout { theirs: theirs.layout, ours: ours.layout });
    }
    if theirs.config != ours.config {
        return Err(Refusal::Config { theirs: theirs.config, ours: ours.config });
    }
    let body = &data[HEADER_BYTES..];
    let size = std::mem::size_of::<T>();
    let mut whole = vec![0u8; size];
    // The counts lie before the first array: read them from that first part.
    let head = T::ARRAYS.first().map_or(size, |a| a.offset);
    whole[..head.min(body.len())].copy_from_slice(&body[..head.min(body.len())]);
    let counts = T::from_bytes(&whole).expect("a whole T").counts();
    let expected: usize = parts::<T>(counts).map(|(from, to)| to - from).sum();
    if body.len() != expected {
        let kind = std::any::type_name::<T>().rsplit("::").next().unwrap_or("sample");
        return Err(Refusal::Length { kind, got: body.len(), expected, cables: counts.0, angles: counts.1 });
    }
    let mut at = 0;
    for (from, to) in parts::<T>(counts) {
        whole[from..to].copy_from_slice(&body[at..at + to - from]);
        at += to - from;
    }
    Ok(T::from_bytes(&whole).expect("a whole T"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::*;
    use proptest::prelude::*;

    const OURS: Stamp = Stamp { layout: 7, config: 9 };

    fn round_trip<T: Payload + PlainData + PartialEq + std::fmt::Debug>(value: T) -> usize {
        let mut data = Vec::new();
        encode(OURS, &value, &mut data);
        assert_eq!(decode::<T>(OURS, &data), Ok(value.active_copy()));
        data.len()
    }

    #[test]
    fn every_sample_crosses_as_its_active_copy_and_no_more() {
        let mut truth = SimTruth::zeroed();
        (truth.tick, truth.cable_count, truth.angle_count) = (41, 24, 16);
        truth.displacement = [1.5; MAX_CABLES];
        truth.angles = [0.25; MAX_ANGLES];
        (truth.position, truth.object_present, truth.slack_cables) = ([1.0, -2.0, 3.0], 1, 3);
        let bytes = round_trip(truth);
        assert_eq!(
            bytes,
            HEADER_BYTES + std::mem::size_of::<SimTruth>() - 40 * (MAX_CABLES - 24) - 8 * (MAX_ANGLES - 16)
        );
        let mut feedback = SensorFeedback::zeroed();
        (feedback.tick, feedback.cable_count) = (3, 15);
        feedback.displacement = [2.0; MAX_CABLES];
        round_trip(feedback);
        let mut setpoint = CableSetpoint::zeroed();
        (setpoint.cable_count, setpoint.angle_count) = (15, 10);
        setpoint.angles = [0.1; MAX_ANGLES];
        round_trip(setpoint);
        let task = TaskSetpoint { tick: 5, position: [0.9, 0.1, -0.1], ..TaskSetpoint::zeroed() };
        assert_eq!(round_trip(task), HEADER_BYTES + std::mem::size_of::<TaskSetpoint>());
        round_trip(Health { kind: 1, state: 2, cycles: 99, ..Health::zeroed() });
        round_trip(SupervisionNote::new(4, 5, 2, "servo died: SIGKILL"));
        let mut status = ServoStatus::zeroed();
        status.cable_count = 192;
        round_trip(status);
        round_trip(ActuatorCommand { cable_count: 1, ..ActuatorCommand::zeroed() });
        round_trip(PoseEstimate { angle_count: 10, ..PoseEstimate::zeroed() });
    }

    #[test]
    fn another_build_or_config_is_refused_by_name() {
        let mut data = Vec::new();
        encode(Stamp { layout: 8, config: 9 }, &Health::zeroed(), &mut data);
        let e = decode::<Health>(OURS, &data).unwrap_err();
        assert_eq!(e, Refusal::Layout { theirs: 8, ours: 7 });
        assert!(e.to_string().contains("0000000000000008") && e.to_string().contains("same source"), "{e}");
        data.clear();
        encode(Stamp { layout: 7, config: 1 }, &Health::zeroed(), &mut data);
        assert!(decode::<Health>(OURS, &data).unwrap_err().to_string().contains("same config file"));
        assert_eq!(decode::<Health>(OURS, b"CDH"), Err(Refusal::NotASample(3)));
    }

    #[test]
    fn the_layout_is_this_builds_and_stable() {
        assert_eq!(layout_hash(), layout_hash());
        assert_ne!(layout_hash(), fnv1a(b""));
        // Known answers of FNV-1a 64.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    proptest! {
        /// Any bytes after a good header: a sample or a named refusal, never a panic.
        #[test]
        fn arbitrary_bytes_decode_or_are_refused(body in proptest::collection::vec(any::<u8>(), 0..12_000)) {
            let mut data = Vec::new();
            data.extend_from_slice(MAGIC);
            data.extend_from_slice(&OURS.layout.to_le_bytes());
            data.extend_from_slice(&OURS.config.to_le_bytes());
            data.extend_from_slice(&body);
            let _ = decode::<SimTruth>(OURS, &data);
            let _ = decode::<CableSetpoint>(OURS, &data);
            let _ = decode::<TaskSetpoint>(OURS, &data);
            let _ = decode::<Health>(OURS, &body);
        }
    }
}
