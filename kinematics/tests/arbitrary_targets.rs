//! The solver fed any task point a task setpoint could carry once it passes
//! `TaskSetpoint::is_well_formed` (finite, however large) and any warm start: it never
//! panics, and what it answers is finite and within the joint limits.

use cdhrm_kinematics::{Chain, IkSolver, IkTarget};
use cdhrm_shared::Config;
use nalgebra::Vector3;
use proptest::prelude::*;

fn coordinate() -> impl Strategy<Value = f64> {
    prop_oneof![3 => -1.0..1.0f64, 1 => any::<u64>().prop_map(f64::from_bits).prop_filter("finite", |v| v.is_finite())]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn any_finite_target_gives_finite_angles_within_the_limits(
        target in (coordinate(), coordinate(), coordinate()),
        seed in proptest::collection::vec(-0.5..0.5f64, 10),
    ) {
        let config = Config::default();
        let chain = Chain::new(&config.arm);
        let mut solver = IkSolver::streaming(chain.clone(), config.clock.period_s());
        let target = IkTarget { position: Vector3::new(target.0, target.1, target.2), direction: None };
        if let Ok(solution) = solver.solve_or_restart(&target, &seed) {
            prop_assert!(solution.angles.iter().all(|a| a.is_finite()), "{:?}", solution.angles);
            let mut clamped = solution.angles.clone();
            chain.clamp_to_limits(&mut clamped);
            prop_assert_eq!(&clamped, &solution.angles, "within the joint limits");
            prop_assert!(solution.position_error_m.is_finite() || !solution.reachable);
        }
    }
}
