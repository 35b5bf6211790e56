//! The servo's tick (taking setpoints in, answering feedback: the PID on every cable, the
//! fault monitor, the hold and the resume blend) allocates nothing.
use cdhrm_servo::Servo;
use cdhrm_shared::{CableSetpoint, Config, SensorFeedback};
use cdhrm_test_support::allocations;

/// Counts this thread's allocations (`cdhrm_test_support`).
#[global_allocator]
static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;

#[test]
fn a_tick_allocates_nothing() {
    let config = Config::default();
    let cables = config.arm.cables();
    let mut servo = Servo::new(&config, false);
    let setpoint = |tick: u64| {
        let mut sp = CableSetpoint { tick, cable_count: cables as u32, ..CableSetpoint::zeroed() };
        sp.displacement[..cables].fill(tick as f64 * 1e-6);
        sp.rate[..cables].fill(1e-3);
        sp
    };
    let mut measured = 0.0;
    let mut tick_once = |servo: &mut Servo, tick: u64, with_setpoint: bool| {
        if with_setpoint {
            servo.offer_setpoint(setpoint(tick + 200), 0);
        }
        let mut fb = SensorFeedback { tick, cable_count: cables as u32, ..SensorFeedback::zeroed() };
        fb.displacement[..cables].fill(measured);
        fb.drive_enabled[..cables].fill(1);
        measured = servo.step(&fb, 0).status.desired[0];
    };
    // The setpoint queue grows to its lead first.
    for tick in 0..200 {
        servo.offer_setpoint(setpoint(tick), 0);
    }
    for tick in 0..300 {
        tick_once(&mut servo, tick, true);
    }
    let before = allocations();
    // Tracking, then a stream that stops (a hold), then comes back (the blend).
    for tick in 300..1000 {
        tick_once(&mut servo, tick, !(500..700).contains(&tick));
    }
    assert_eq!(allocations() - before, 0, "allocations in 700 servo ticks");
}
