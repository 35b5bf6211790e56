//! The IK's obstacle barrier: its distance gradients against finite differences, and
//! the redundancy it spends keeping the body clear (the tip on target all the same).

use cdhrm_kinematics::clearance::{distance_gradient, least_clearance, outward_normal, parts, segment_distance};
use cdhrm_kinematics::{Chain, Frames, IkSolver, IkTarget};
use cdhrm_shared::scene::Obstacle;
use cdhrm_shared::ArmConfig;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The prototype's body radius (R + the 5 mm rim) and the default clearance, m.
const BODY_M: f64 = 0.0388;
const CLEARANCE_M: f64 = 0.01;

fn chain(n: usize) -> Chain {
    Chain::new(&ArmConfig::default().with_joints(n))
}

/// The axis of part `part` (1..=N) in `frames`.
fn part_axis(frames: &Frames, part: usize) -> (Vector3<f64>, Vector3<f64>) {
    parts(frames).nth(part).map(|(_, from, to)| (from, to)).unwrap()
}

/// Each part's distance gradient over the angles is the distance's own change, for
/// every shape, at random postures (central differences, 1e-7 rad).
#[test]
fn a_parts_distance_gradient_is_its_finite_difference() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    for n in [3, 5, 10] {
        let c = chain(n);
        for case in 0..30 {
            let q: Vec<f64> = (0..c.angle_count())
                .map(|m| {
                    let (lo, hi) = c.angle_bounds(m);
                    0.5 * rng.random_range(lo..=hi)
                })
                .collect();
            let frames = c.frames(&q);
            let part = rng.random_range(1..=n);
            let (a, b) = part_axis(&frames, part);
            let near = a + (b - a) * rng.random_range(0.0..1.0);
            let side =
                Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                    .normalize();
            let at = near + side * 0.08;
            let obstacle = match case % 3 {
                0 => Obstacle::Sphere { name: "s".into(), centre_m: at.into(), radius_m: 0.02 },
                1 => Obstacle::Capsule {
                    name: "c".into(),
                    from_m: (at - Vector3::z() * 0.1).into(),
                    to_m: (at + Vector3::z() * 0.1).into(),
                    radius_m: 0.015,
                },
                _ => Obstacle::Box {
                    name: "b".into(),
                    min_m: (at - Vector3::new(0.02, 0.03, 0.04)).into(),
                    max_m: (at + Vector3::new(0.02, 0.03, 0.04)).into(),
                },
            };
            let (_, closest) = segment_distance(&obstacle, &a, &b);
            let mut gradient = vec![0.0; c.angle_count()];
            distance_gradient(&c, &frames, part, &closest, &outward_normal(&obstacle, &closest), &mut gradient);
            let h = 1e-7;
            for m in 0..c.angle_count() {
                let distance_at = |delta: f64| {
                    let mut moved = q.clone();
                    moved[m] += delta;
                    let (a, b) = part_axis(&c.frames(&moved), part);
                    segment_distance(&obstacle, &a, &b).0
                };
                let numeric = (distance_at(h) - distance_at(-h)) / (2.0 * h);
                assert!(
                    (numeric - gradient[m]).abs() < 1e-6,
                    "N = {n}, case {case}, part {part}, angle {m}: analytic {} vs numeric {numeric}",
                    gradient[m]
                );
            }
        }
    }
}

/// An obstacle 5 mm inside the barrier's reach of a middle link of the least-bending
/// solution: with the barrier the solve bends the arm out of its plane, away from it, and
/// the tip is on target just the same.
#[test]
fn the_barrier_spends_the_redundancy_on_clearance_and_leaves_the_tip_on_target() {
    for n in [5, 10] {
        let c = chain(n);
        let length = c.frames(&vec![0.0; c.angle_count()]).end().position.x;
        let target = IkTarget::position(Vector3::new(0.85 * length, 0.2 * length, 0.0));
        let plain = IkSolver::new(c.clone()).solve(&target, &vec![0.0; c.angle_count()]).unwrap();
        assert!(plain.reachable);
        // A sphere above the middle link, 5 mm beyond the clearance.
        let frames = c.frames(&plain.angles);
        let middle = n / 2 + 1;
        let (a, b) = part_axis(&frames, middle);
        let radius = 0.02;
        let centre = (a + b) * 0.5 + Vector3::z() * (BODY_M + CLEARANCE_M + 0.005 + radius);
        let obstacles = [Obstacle::Sphere { name: "above".into(), centre_m: centre.into(), radius_m: radius }];
        let before = least_clearance(&frames, BODY_M, &obstacles).unwrap().metres;
        let mut avoiding = IkSolver::new(c.clone()).avoiding(&obstacles, BODY_M, CLEARANCE_M);
        let steered = avoiding.solve(&target, &vec![0.0; c.angle_count()]).unwrap();
        assert!(steered.reachable && steered.position_error_m < 1e-9, "N = {n}: {steered:?}");
        let after = least_clearance(&c.frames(&steered.angles), BODY_M, &obstacles).unwrap().metres;
        println!("N = {n}: clearance {:.2} mm without the barrier, {:.2} mm with it", before * 1e3, after * 1e3);
        assert!((before - (CLEARANCE_M + 0.005)).abs() < 1e-3, "N = {n}: {before}");
        assert!(after > before + 0.01, "N = {n}: {:.2} -> {:.2} mm", before * 1e3, after * 1e3);
    }
}
