//! Writing a sample to the run log allocates nothing once the writer's buffer has grown
//! to the largest frame: the record borrows the sample's active arrays where they lie,
//! and the frame is encoded into a reused buffer. (A record owning copies of its arrays
//! was several allocations per sample, tens of thousands a second in real time.)

use cdhrm_recorder::log::{Header, RecordOf, Writer};
use cdhrm_shared::{ActuatorCommand, CableSetpoint, Config, SensorFeedback, ServoStatus, SimTruth};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts this thread's allocations (the test harness's own threads do not count).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    ALLOCATIONS.with(|n| n.set(n.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn a_logged_sample_allocates_nothing() {
    let config = Config::default();
    let (cables, angles) = (config.arm.cables() as u32, 2 * config.arm.joints as u32);
    let header = Header {
        software_version: "test".into(),
        format_version: 2,
        domain: "test".into(),
        lockstep: true,
        started_unix_s: 0.0,
        config_toml: config.to_toml_string(),
    };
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
    let before = ALLOCATIONS.with(Cell::get);
    for tick in 1..=1000 {
        write_tick(&mut writer, tick);
    }
    let allocations = ALLOCATIONS.with(Cell::get) - before;
    assert_eq!(allocations, 0, "{allocations} allocations for 5000 logged samples");
    assert_eq!(writer.frames, 5005);
}
