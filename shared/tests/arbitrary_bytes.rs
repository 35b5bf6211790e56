//! Any byte pattern in shared memory, read as each payload: validation never panics, and
//! what it accepts has the counts of this arm and finite values.

use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, PlainData, SensorFeedback, TaskSetpoint, FEEDBACK_CURRENT_LIMIT_A,
    FEEDBACK_DISPLACEMENT_LIMIT_M, MAX_CABLES,
};
use proptest::prelude::*;

const CABLES: usize = 15;

fn bytes_of<T: PlainData + std::fmt::Debug>() -> impl Strategy<Value = T> {
    proptest::collection::vec(any::<u8>(), std::mem::size_of::<T>()).prop_map(|b| T::from_bytes(&b).unwrap())
}

/// Any f64 bit pattern half the time (NaN, infinities, huge values), small finite ones
/// otherwise.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![any::<u64>().prop_map(f64::from_bits), -1.2..1.2f64, -1.2e3..1.2e3f64]
}

proptest! {
    #[test]
    fn random_payloads_are_refused_or_sound(fb in bytes_of::<SensorFeedback>(), cmd in bytes_of::<ActuatorCommand>(),
                                            sp in bytes_of::<CableSetpoint>(), task in bytes_of::<TaskSetpoint>()) {
        for cables in [0, CABLES, MAX_CABLES, MAX_CABLES + 1] {
            if fb.is_well_formed(cables) {
                prop_assert!(cables <= MAX_CABLES && fb.cable_count as usize == cables);
                prop_assert!(fb.displacement[..cables].iter().all(|d| d.is_finite()));
            }
            if cmd.is_well_formed(cables) {
                prop_assert!(cables <= MAX_CABLES && cmd.speed_m_s[..cables].iter().all(|v| v.is_finite()));
            }
            if sp.is_well_formed(cables) {
                prop_assert!(cables <= MAX_CABLES);
                prop_assert!(sp.displacement[..cables].iter().chain(&sp.rate[..cables]).all(|v| v.is_finite()));
            }
        }
        if task.is_well_formed() {
            prop_assert!(task.position.iter().chain(&task.velocity).all(|v| v.is_finite()));
        }
    }

    #[test]
    fn a_feedback_of_this_arm_is_accepted_exactly_when_every_value_is_a_reading(
        values in proptest::collection::vec(value(), CABLES),
        currents in proptest::collection::vec(value(), CABLES),
    ) {
        let mut fb = SensorFeedback { cable_count: CABLES as u32, ..SensorFeedback::zeroed() };
        fb.displacement[..CABLES].copy_from_slice(&values);
        fb.motor_current[..CABLES].copy_from_slice(&currents);
        let readings = values.iter().all(|v| v.is_finite() && v.abs() <= FEEDBACK_DISPLACEMENT_LIMIT_M)
            && currents.iter().all(|i| i.is_finite() && i.abs() <= FEEDBACK_CURRENT_LIMIT_A);
        prop_assert_eq!(fb.is_well_formed(CABLES), readings);
        prop_assert!(!fb.is_well_formed(CABLES - 1), "another arm's count is refused");
    }
}
