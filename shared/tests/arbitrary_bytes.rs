//! Any byte pattern in shared memory, read as each payload: validation never panics, and
//! what it accepts has the counts of this arm and finite values.

use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, PlainData, SensorFeedback, TaskSetpoint, FEEDBACK_CURRENT_LIMIT_A,
    FEEDBACK_DISPLACEMENT_LIMIT_M, MAX_CABLES,
};
use proptest::prelude::*;

const CABLES: usize = 15;

/// Any f64 bit pattern half the time (NaN, infinities, huge values), small finite ones
/// otherwise.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![any::<u64>().prop_map(f64::from_bits), -1.2..1.2f64, -1.2e3..1.2e3f64]
}

/// Arbitrary bytes read as a payload, then (mostly) given a count the test asks about,
/// and half the time readings in range in every active slot but one, which takes any
/// value: a random u32 count alone would almost never be this arm's, and random f64s
/// almost never all in range, so the paths that accept would go untested.
#[derive(Debug, Clone)]
struct Shaped {
    bytes: Vec<u8>,
    count: u32,
    /// Sane readings, and the slot that gets the arbitrary `value` instead.
    sane: Option<(usize, f64)>,
}

fn shaped<T: PlainData>() -> impl Strategy<Value = Shaped> {
    let count = prop_oneof![
        Just(0u32),
        Just(CABLES as u32),
        Just(MAX_CABLES as u32),
        Just(MAX_CABLES as u32 + 1),
        any::<u32>()
    ];
    let sane = proptest::option::of((0..MAX_CABLES, slot_value()));
    (proptest::collection::vec(any::<u8>(), std::mem::size_of::<T>()), count, sane)
        .prop_map(|(bytes, count, sane)| Shaped { bytes, count, sane })
}

/// The one slot's value: a reading, a value out of any reading's range, or not a number.
fn slot_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        2 => value(),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-1e300),
    ]
}

/// `active` slots of `values` set to `reading`, one of them to the arbitrary value.
fn fill(values: &mut [f64], active: usize, reading: f64, sane: Option<(usize, f64)>) {
    if let Some((slot, value)) = sane {
        let active = active.min(values.len());
        values[..active].fill(reading);
        if active > 0 {
            values[slot % active] = value;
        }
    }
}

fn feedback(s: &Shaped) -> SensorFeedback {
    let mut fb = SensorFeedback::from_bytes(&s.bytes).unwrap();
    fb.cable_count = s.count;
    let active = s.count as usize;
    fill(&mut fb.displacement, active, 1e-3, s.sane);
    fill(&mut fb.motor_current, active, 0.5, s.sane.map(|(k, _)| (k, 0.5)));
    fill(&mut fb.drive_speed_m_s, active, 1e-3, s.sane.map(|(k, _)| (k, 1e-3)));
    if s.sane.is_some() {
        fb.drive_speed_read &= 1;
        fb.stage &= 1;
        (fb.stage_m, fb.stage_current_a) = (0.1, 0.5);
    }
    fb
}

fn command(s: &Shaped) -> ActuatorCommand {
    let mut cmd = ActuatorCommand::from_bytes(&s.bytes).unwrap();
    cmd.cable_count = s.count;
    fill(&mut cmd.speed_m_s, s.count as usize, 1e-3, s.sane);
    if s.sane.is_some() {
        cmd.stage_speed_m_s = 1e-3;
    }
    cmd
}

fn setpoint(s: &Shaped) -> CableSetpoint {
    let mut sp = CableSetpoint::from_bytes(&s.bytes).unwrap();
    sp.cable_count = s.count;
    fill(&mut sp.displacement, s.count as usize, 1e-3, s.sane);
    fill(&mut sp.rate, s.count as usize, 1e-3, s.sane.map(|(k, _)| (k, 1e-3)));
    if s.sane.is_some() {
        sp.stage &= 1;
        (sp.stage_m, sp.stage_rate_m_s) = (0.1, 1e-3);
    }
    sp
}

fn task(s: &Shaped) -> TaskSetpoint {
    let mut task = TaskSetpoint::from_bytes(&s.bytes).unwrap();
    if let Some((slot, value)) = s.sane {
        task.position = [0.1; 3];
        task.velocity = [0.0; 3];
        task.direction = [0.0, 0.0, 1.0];
        task.position[slot % 3] = value;
        task.follow &= 1;
        task.stage_m = 0.1;
    }
    task
}

/// Every payload read from arbitrary bytes: validation never panics, and what it accepts
/// has this arm's count and finite values. Each payload's accepting and refusing paths
/// are both taken, counted over the run (a check that passed because nothing was
/// accepted would prove nothing).
#[test]
fn random_payloads_are_refused_or_sound() {
    use proptest::test_runner::{Config, TestRunner};
    use std::cell::RefCell;
    // [payload][refused, accepted]: feedback, command, setpoint, task.
    let seen = RefCell::new([[0u64; 2]; 4]);
    let strategy =
        (shaped::<SensorFeedback>(), shaped::<ActuatorCommand>(), shaped::<CableSetpoint>(), shaped::<TaskSetpoint>());
    let mut runner = TestRunner::new_with_rng(
        Config::with_cases(512),
        proptest::test_runner::TestRng::deterministic_rng(proptest::test_runner::RngAlgorithm::ChaCha),
    );
    runner
        .run(&strategy, |(fb, cmd, sp, t)| {
            let (fb, cmd, sp, t) = (feedback(&fb), command(&cmd), setpoint(&sp), task(&t));
            let mut seen = seen.borrow_mut();
            for cables in [0, CABLES, MAX_CABLES, MAX_CABLES + 1] {
                let ok = fb.is_well_formed(cables);
                if ok {
                    prop_assert!(cables <= MAX_CABLES && fb.cable_count as usize == cables);
                    prop_assert!(fb.displacement[..cables].iter().all(|d| d.is_finite()));
                    prop_assert!(
                        fb.drive_speed_read <= 1 && fb.drive_speed_m_s[..cables].iter().all(|v| v.is_finite())
                    );
                    prop_assert!(fb.stage <= 1 && fb.stage_m.is_finite() && fb.stage_current_a.is_finite());
                }
                let ok_cmd = cmd.is_well_formed(cables);
                if ok_cmd {
                    prop_assert!(cables <= MAX_CABLES && cmd.speed_m_s[..cables].iter().all(|v| v.is_finite()));
                    prop_assert!(cmd.stage_speed_m_s.is_finite());
                }
                let ok_sp = sp.is_well_formed(cables);
                if ok_sp {
                    prop_assert!(cables <= MAX_CABLES);
                    prop_assert!(sp.displacement[..cables].iter().chain(&sp.rate[..cables]).all(|v| v.is_finite()));
                    prop_assert!(sp.stage <= 1 && sp.stage_m.is_finite() && sp.stage_rate_m_s.is_finite());
                }
                // Counted where this arm's count is asked, with a payload of some count.
                if cables == CABLES && fb.cable_count as usize == CABLES {
                    seen[0][usize::from(ok)] += 1;
                }
                if cables == CABLES && cmd.cable_count as usize == CABLES {
                    seen[1][usize::from(ok_cmd)] += 1;
                }
                if cables == CABLES && sp.cable_count as usize == CABLES {
                    seen[2][usize::from(ok_sp)] += 1;
                }
            }
            let ok_task = t.is_well_formed();
            if ok_task {
                prop_assert!(t.position.iter().chain(&t.velocity).all(|v| v.is_finite()));
                prop_assert!(t.follow <= 1 && t.stage_m.is_finite());
            }
            seen[3][usize::from(ok_task)] += 1;
            Ok(())
        })
        .unwrap();
    let seen = seen.into_inner();
    for (name, [refused, accepted]) in ["feedback", "command", "setpoint", "task"].into_iter().zip(seen) {
        eprintln!("{name}: {refused} refused, {accepted} accepted of this arm's count");
        assert!(refused > 0 && accepted > 0, "{name}: {refused} refused, {accepted} accepted of this arm's count");
    }
}

proptest! {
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
