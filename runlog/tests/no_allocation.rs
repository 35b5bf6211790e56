//! Writing a sample to the run log, and to the MCAP view, allocates nothing once their
//! buffers have grown to the largest message: the record borrows the sample's active
//! arrays where they lie, the frame is encoded into a reused buffer, and the view's
//! messages (per-topic samples, /tf frames, the cables' and the object's scene) are
//! serialised from typed structs over reused buffers. (A record owning copies of its
//! arrays was several allocations per sample, tens of thousands a second in real time;
//! the view's JSON value trees and frame names kept the allocator's pages churning, the
//! likeliest cause of the recorder's one step of private memory in a real-time soak.)

use cdhrm_runlog::log::{Header, RecordOf, Writer};
use cdhrm_runlog::mcap::McapLog;
use cdhrm_shared::{ActuatorCommand, CableSetpoint, Config, Health, SensorFeedback, ServoStatus, SimTruth};
use cdhrm_test_support::allocations;

/// Counts this thread's allocations (`cdhrm_test_support`).
#[global_allocator]
static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;

fn header(config: &Config) -> Header {
    Header {
        software_version: "test".into(),
        format_version: cdhrm_runlog::log::FORMAT_VERSION,
        domain: "test".into(),
        lockstep: true,
        started_unix_s: 0.0,
        config_toml: config.to_toml_string(),
    }
}

#[test]
fn a_logged_sample_allocates_nothing() {
    let config = Config::default();
    let (cables, angles) = (config.arm.cables() as u32, 2 * config.arm.joints as u32);
    let header = header(&config);
    let mut writer = Writer::new(std::io::sink(), &header).unwrap();
    let mut feedback = SensorFeedback { cable_count: cables, ..SensorFeedback::zeroed() };
    let mut truth = SimTruth { cable_count: cables, angle_count: angles, ..SimTruth::zeroed() };
    let mut command = ActuatorCommand { cable_count: cables, ..ActuatorCommand::zeroed() };
    let mut status = ServoStatus { cable_count: cables, ..ServoStatus::zeroed() };
    let mut setpoint = CableSetpoint { cable_count: cables, angle_count: angles, ..CableSetpoint::zeroed() };
    let mut write_tick = |writer: &mut Writer<std::io::Sink>, tick: u64| {
        feedback.tick = tick;
        truth.tick = tick;
        command.tick = tick;
        status.tick = tick;
        setpoint.tick = tick;
        writer.record(&RecordOf::from(&feedback)).unwrap();
        writer.record(&RecordOf::from(&truth)).unwrap();
        writer.record(&RecordOf::from(&command)).unwrap();
        writer.record(&RecordOf::from(&status)).unwrap();
        writer.record(&RecordOf::from(&setpoint)).unwrap();
    };
    // The frame buffer grows to the largest record first.
    write_tick(&mut writer, 0);
    let before = allocations();
    for tick in 1..=1000 {
        write_tick(&mut writer, tick);
    }
    let allocations = allocations() - before;
    assert_eq!(allocations, 0, "{allocations} allocations for 5000 logged samples");
    assert_eq!(writer.frames, 5005);
}

/// Discards what is written, keeping the position (the MCAP writer seeks).
#[derive(Default)]
struct Discard {
    position: u64,
}

impl std::io::Write for Discard {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.position += data.len() as u64;
        Ok(data.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Seek for Discard {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        match to {
            std::io::SeekFrom::Current(0) | std::io::SeekFrom::End(0) => Ok(self.position),
            other => Err(std::io::Error::other(format!("Discard cannot seek to {other:?}"))),
        }
    }
}

#[test]
fn the_mcap_view_of_a_run_allocates_nothing_per_sample() {
    // An arm of another size than the prototype's, holding the object (SET3's sphere).
    let mut config = Config::default();
    config.arm.joints = 7;
    let (cables, angles) = (config.arm.cables() as u32, 2 * config.arm.joints as u32);
    let mut view = McapLog::new(Discard::default(), &header(&config), &config).unwrap();
    let mut truth = SimTruth { cable_count: cables, angle_count: angles, object_present: 1, ..SimTruth::zeroed() };
    let mut setpoint = CableSetpoint { cable_count: cables, angle_count: angles, ..CableSetpoint::zeroed() };
    let mut status = ServoStatus { cable_count: cables, ..ServoStatus::zeroed() };
    let mut feedback = SensorFeedback { cable_count: cables, ..SensorFeedback::zeroed() };
    let mut health = Health { kind: 2, state: 1, ..Health::zeroed() };
    // The arm's motion at `phase` ms, shown at `tick`.
    let mut show_tick = |view: &mut McapLog<Discard>, tick: u64, phase: u64| {
        let bend = 0.2 * (phase as f64 * 1e-3).sin();
        truth.angles[..angles as usize].fill(bend);
        setpoint.angles[..angles as usize].fill(bend);
        status.desired[..cables as usize].fill(bend * 1e-3);
        (truth.tick, setpoint.tick, status.tick, feedback.tick, health.tick) = (tick, tick, tick, tick, tick);
        health.cycles = tick;
        view.record(&RecordOf::from(&truth)).unwrap();
        view.record(&RecordOf::from(&setpoint)).unwrap();
        view.record(&RecordOf::from(&status)).unwrap();
        view.record(&RecordOf::from(&feedback)).unwrap();
        view.record(&RecordOf::from(&health)).unwrap();
    };
    // The scene goes once, and the buffers grow to the largest message: the same 5 s of
    // motion shown once before they are counted. (A 200-tick warm-up counted a buffer's
    // growth as an allocation when a later message, its numbers' digits, came out longer
    // than any before: one at tick 300.)
    for tick in 0..5000 {
        show_tick(&mut view, tick, tick);
    }
    let (before, messages_before) = (allocations(), view.messages);
    for tick in 5000..10_000 {
        show_tick(&mut view, tick, tick - 5000);
    }
    let allocations = allocations() - before;
    let messages = view.messages - messages_before;
    // 5 s at 1 kHz: frames of both arms and the object at 50 Hz, cables at 10 Hz, four
    // per-tick topics at 100 Hz, Health at every sample.
    assert_eq!(messages, 5 * (3 * 50 + 10 + 4 * 100 + 1000), "messages shown");
    assert_eq!(allocations, 0, "{allocations} allocations for {messages} MCAP messages");
}
