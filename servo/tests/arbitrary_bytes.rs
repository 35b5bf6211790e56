//! The servo's per-tick logic fed arbitrary values where shared memory could hold them
//! (feedback and setpoints): it never panics, every malformed setpoint is refused, and
//! every command it answers a well-formed feedback with is finite and within the drive's
//! ±10 V.

use cdhrm_servo::Servo;
use cdhrm_shared::{CableSetpoint, Config, PlainData, SensorFeedback};
use proptest::prelude::*;

const CABLES: usize = 15;

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![3 => -2e-3..2e-3f64, 1 => any::<u64>().prop_map(f64::from_bits)]
}

/// A sample for this arm with arbitrary values, or (now and then) arbitrary bytes whole.
#[derive(Debug, Clone)]
enum Sample {
    Values(Vec<f64>, Vec<f64>, u8),
    Bytes(Vec<u8>),
}

fn sample(len: usize) -> impl Strategy<Value = Sample> {
    prop_oneof![
        8 => (proptest::collection::vec(value(), CABLES), proptest::collection::vec(value(), CABLES), any::<u8>())
            .prop_map(|(a, b, flag)| Sample::Values(a, b, flag)),
        1 => proptest::collection::vec(any::<u8>(), len).prop_map(Sample::Bytes),
    ]
}

fn feedback(s: &Sample, tick: u64) -> SensorFeedback {
    match s {
        Sample::Values(displacement, current, flag) => {
            let mut fb = SensorFeedback { tick, cable_count: CABLES as u32, ..SensorFeedback::zeroed() };
            fb.displacement[..CABLES].copy_from_slice(displacement);
            fb.motor_current[..CABLES].copy_from_slice(current);
            fb.drive_enabled[..CABLES].fill(*flag % 2);
            fb.watchdog_expired = flag / 128;
            fb
        }
        Sample::Bytes(b) => SensorFeedback::from_bytes(b).unwrap(),
    }
}

fn setpoint(s: &Sample, tick: u64) -> CableSetpoint {
    match s {
        Sample::Values(displacement, rate, flag) => {
            let mut sp = CableSetpoint { tick, cable_count: CABLES as u32, ..CableSetpoint::zeroed() };
            sp.displacement[..CABLES].copy_from_slice(displacement);
            sp.rate[..CABLES].copy_from_slice(rate);
            sp.gripper = *flag;
            sp
        }
        Sample::Bytes(b) => CableSetpoint::from_bytes(b).unwrap(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn arbitrary_samples_never_reach_a_drive(
        ticks in proptest::collection::vec(
            (sample(std::mem::size_of::<SensorFeedback>()), sample(std::mem::size_of::<CableSetpoint>())),
            1..80,
        )
    ) {
        let config = Config::default();
        let limit = config.hardware.max_slider_speed_m_s();
        let mut servo = Servo::new(&config, false);
        for (k, (fb, sp)) in ticks.iter().enumerate() {
            let sp = setpoint(sp, k as u64 + 1);
            let accepted = servo.offer_setpoint(sp, 0);
            if !sp.is_well_formed(CABLES) {
                prop_assert!(!accepted, "a malformed setpoint was taken");
            }
            let fb = feedback(fb, k as u64);
            // The process steps only on well-formed feedback (and counts the rest).
            if !fb.is_well_formed(CABLES) {
                continue;
            }
            let answer = servo.step(&fb, 0);
            for r in 0..CABLES {
                let v = answer.command.speed_m_s[r];
                prop_assert!(v.is_finite() && v.abs() <= limit + 1e-9, "tick {k} cable {r}: {v} m/s");
                prop_assert!(answer.command.enable[r] <= 1);
                prop_assert!(answer.status.desired[r].is_finite(), "tick {k} cable {r}: reference {}", answer.status.desired[r]);
            }
        }
    }
}
