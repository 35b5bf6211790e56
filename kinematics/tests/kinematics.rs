//! Hand-derived cases and seeded property tests of the kinematics library.

use cdhrm_kinematics::{CableEstimator, Chain, IkMethod, IkOptions, IkSolver, IkTarget};
use cdhrm_shared::ArmConfig;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const R: f64 = 0.0338;
const D: f64 = 0.012;
const H: f64 = 0.106;

fn chain(n: usize) -> Chain {
    Chain::new(&ArmConfig::default().with_joints(n))
}

fn random_angles(chain: &Chain, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..chain.angle_count())
        .map(|m| {
            let (lo, hi) = chain.angle_bounds(m);
            rng.random_range(lo..=hi)
        })
        .collect()
}

fn one_joint(n: usize, joint: usize, a: f64, b: f64) -> Vec<f64> {
    let mut q = vec![0.0; 2 * n];
    q[2 * joint] = a;
    q[2 * joint + 1] = b;
    q
}

/// Hole angle of cable r (0-based), eq (3) with M = 15.
fn phi(r: usize) -> f64 {
    let (k, j) = (r / 3 + 1, r % 3);
    k as f64 * std::f64::consts::TAU / 15.0 + j as f64 * std::f64::consts::TAU / 3.0
}

#[test]
fn zero_pose_cables_are_k_links_and_tip_is_on_x() {
    let c = chain(5);
    let q = vec![0.0; 10];
    let lengths = c.cable_lengths(&q);
    for (r, l) in lengths.iter().enumerate() {
        let k = (r / 3 + 1) as f64;
        assert!((l - k * (2.0 * D + H)).abs() < 1e-15, "cable {r}: {l}");
    }
    assert!(c.cable_displacements(&q).iter().all(|d| d.abs() < 1e-15));
    let pose = c.forward(&q);
    assert!((pose.position - Vector3::new(5.0 * (2.0 * D + H), 0.0, 0.0)).norm() < 1e-15);
    assert!((pose.rotation - Matrix3::identity()).abs().max() < 1e-15);
}

/// Bending joint 1 about z by t: working eq (5) by hand, the span of a hole at height
/// y = R·cos(phi) is 2·(D·cos(t/2) − y·sin(t/2)); about y, with z = −R·sin(phi), it is
/// 2·(D·cos(t/2) + z·sin(t/2)). Every cable crosses joint 1; the rest stay 2D.
#[test]
fn first_joint_bent_about_z_and_about_y() {
    let c = chain(5);
    let t: f64 = 0.3;
    for (q, span) in [
        (
            one_joint(5, 0, t, 0.0),
            Box::new(|p: f64| 2.0 * (D * (t / 2.0).cos() - R * p.cos() * (t / 2.0).sin())) as Box<dyn Fn(f64) -> f64>,
        ),
        (one_joint(5, 0, 0.0, t), Box::new(|p: f64| 2.0 * (D * (t / 2.0).cos() - R * p.sin() * (t / 2.0).sin()))),
    ] {
        let lengths = c.cable_lengths(&q);
        for (r, l) in lengths.iter().enumerate() {
            let k = (r / 3 + 1) as f64;
            let expect = span(phi(r)) + 2.0 * D * (k - 1.0) + k * H;
            assert!((l - expect).abs() < 1e-14, "cable {r}: {l} vs {expect}");
        }
    }
    // The tip swings about the joint centre (D, 0, 0).
    let rest = 5.0 * (2.0 * D + H) - D;
    let tip_z = c.forward(&one_joint(5, 0, t, 0.0)).position;
    assert!((tip_z - Vector3::new(D + rest * t.cos(), rest * t.sin(), 0.0)).norm() < 1e-15);
    let tip_y = c.forward(&one_joint(5, 0, 0.0, t)).position;
    assert!((tip_y - Vector3::new(D + rest * t.cos(), 0.0, -rest * t.sin())).norm() < 1e-15);
}

/// A bend of joint 2 moves only the cables of joints 2..5, by the same span formula.
#[test]
fn second_joint_bend_leaves_joint_one_cables_alone() {
    let c = chain(5);
    let t: f64 = -0.25;
    let d = c.cable_displacements(&one_joint(5, 1, t, 0.0));
    for (r, disp) in d.iter().enumerate() {
        let expect =
            if r < 3 { 0.0 } else { 2.0 * (D * (t / 2.0).cos() - R * phi(r).cos() * (t / 2.0).sin()) - 2.0 * D };
        assert!((disp - expect).abs() < 1e-15, "cable {r}");
    }
}

/// Odd joints turn z then y, even joints y then z: the same (a, b) points the next link
/// along (ca·cb, sa·cb, −sb) at joint 1 but (cb·ca, sa, −sb·ca) at joint 2.
#[test]
fn odd_and_even_joints_differ_in_rotation_order() {
    let c = chain(2);
    let (a, b): (f64, f64) = (0.3, 0.2);
    let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
    let odd = c.forward(&[a, b, 0.0, 0.0]);
    let rest = 2.0 * (2.0 * D + H) - D;
    let expect_odd = Vector3::new(D, 0.0, 0.0) + Vector3::new(ca * cb, sa * cb, -sb) * rest;
    assert!((odd.position - expect_odd).norm() < 1e-15);
    let even = c.forward(&[0.0, 0.0, a, b]);
    let centre2 = Vector3::new(3.0 * D + H, 0.0, 0.0);
    let expect_even = centre2 + Vector3::new(cb * ca, sa, -sb * ca) * (D + H);
    assert!((even.position - expect_even).norm() < 1e-15);
    // And the two orders really give different poses.
    let swapped = centre2 + Vector3::new(ca * cb, sa * cb, -sb) * (D + H);
    assert!((even.position - swapped).norm() > 1e-3);
}

#[test]
fn jacobians_match_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for n in [1, 2, 5, 10] {
        let c = chain(n);
        for _ in 0..20 {
            let q = random_angles(&c, &mut rng);
            let (jp, jt) = c.end_jacobians(&q);
            let jc = c.cable_jacobian(&q);
            let h = 1e-6;
            for m in 0..c.angle_count() {
                let mut plus = q.clone();
                let mut minus = q.clone();
                plus[m] += h;
                minus[m] -= h;
                let (fp, fm) = (c.forward(&plus), c.forward(&minus));
                let dp = (fp.position - fm.position) / (2.0 * h);
                let dt = (fp.axis() - fm.axis()) / (2.0 * h);
                let dl: Vec<f64> = c
                    .cable_lengths(&plus)
                    .iter()
                    .zip(c.cable_lengths(&minus))
                    .map(|(p, m)| (p - m) / (2.0 * h))
                    .collect();
                for r in 0..3 {
                    assert!((jp[(r, m)] - dp[r]).abs() < 1e-8, "N={n} dp/dq{m}");
                    assert!((jt[(r, m)] - dt[r]).abs() < 1e-8, "N={n} dt/dq{m}");
                }
                for (r, d) in dl.iter().enumerate() {
                    assert!((jc[(r, m)] - d).abs() < 1e-8, "N={n} dL{r}/dq{m}");
                }
            }
        }
    }
}

#[test]
fn cable_jacobian_is_block_lower_triangular() {
    let c = chain(5);
    let jc = c.cable_jacobian(&[0.1, 0.2, -0.1, 0.3, 0.2, -0.2, 0.1, 0.1, -0.3, 0.05]);
    for r in 0..15 {
        for m in 0..10 {
            if m / 2 > r / 3 {
                assert_eq!(jc[(r, m)], 0.0, "cable {r} must not depend on angle {m}");
            } else {
                assert!(jc[(r, m)].abs() > 1e-6, "cable {r} depends on angle {m}");
            }
        }
    }
}

#[test]
fn cables_to_joints_inverts_joints_to_cables() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut est = CableEstimator::new();
    for n in [1, 5, 16, 50] {
        let c = chain(n);
        for _ in 0..50 {
            let q = random_angles(&c, &mut rng);
            let e = est.estimate(&c, &c.cable_displacements(&q));
            let worst = q.iter().zip(&e.angles).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-10, "N={n}: angle error {worst}");
            assert!(e.residual_max < 1e-13, "N={n}: residual {}", e.residual_max);
            assert!((e.pose.position - c.forward(&q).position).norm() < 1e-10);
        }
    }
}

/// 1 µm encoder quantization: the pose error it causes, reported and bounded.
#[test]
fn encoder_quantization_pose_error() {
    let c = chain(5);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut est = CableEstimator::new();
    let mut errors = Vec::new();
    for _ in 0..500 {
        let q = random_angles(&c, &mut rng);
        let quantized: Vec<f64> = c.cable_displacements(&q).iter().map(|d| (d / 1e-6).round() * 1e-6).collect();
        let e = est.estimate(&c, &quantized);
        errors.push((e.pose.position - c.forward(&q).position).norm());
        assert!(e.residual_max <= 1e-6, "the fit explains the cables to within a count");
    }
    errors.sort_by(f64::total_cmp);
    let (median, worst) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    println!("1 um quantization -> tip error median {:.1} um, max {:.1} um", median * 1e6, worst * 1e6);
    // One count (1 µm) on a 33.8 mm hole radius is ~30 µrad per joint; over a 0.65 m
    // arm that is tens of µm at the tip, never a millimetre.
    assert!(worst < 2e-4 && median > 1e-7, "median {median}, max {worst}");
}

fn solve_all(method: IkMethod, n: usize, count: usize, with_direction: bool, seed: u64) -> Vec<f64> {
    solve_within(method, n, count, with_direction, seed, 1.0)
}

/// Solve `count` targets that are FK of random angles within `fraction` of the limits.
fn solve_within(method: IkMethod, n: usize, count: usize, with_direction: bool, seed: u64, fraction: f64) -> Vec<f64> {
    let c = chain(n);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut solver = IkSolver::with_options(c.clone(), IkOptions { method, ..IkOptions::default() });
    let zero = vec![0.0; c.angle_count()];
    (0..count)
        .map(|_| {
            let q: Vec<f64> = random_angles(&c, &mut rng).iter().map(|v| v * fraction).collect();
            let pose = c.forward(&q);
            let target = IkTarget { position: pose.position, direction: with_direction.then(|| pose.axis()) };
            let s = solver.solve(&target, &zero).unwrap();
            assert!(c.first_limit_violation(&s.angles).is_none(), "limits: {:?}", s.angles);
            let fk = c.forward(&s.angles);
            let err = (fk.position - pose.position).norm();
            assert!((err - s.position_error_m).abs() < 1e-12, "reported error is the FK error");
            assert!(s.reachable, "N={n}: target {:?} err {err} after {} it", pose.position, s.iterations);
            if with_direction {
                assert!(fk.axis().dot(&pose.axis()) > 1.0 - 1e-12, "direction");
            }
            err
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn fk_of_ik_hits_reachable_targets() {
    for n in [2, 5, 10, 20] {
        let errors = solve_all(IkMethod::MinimumNorm, n, 200, false, n as u64);
        let worst = errors.iter().cloned().fold(0.0, f64::max);
        assert!(worst <= 1e-6, "N={n}: worst {worst}");
        assert!(median(errors) <= 1e-9, "N={n}");
    }
}

#[test]
fn fk_of_ik_hits_position_and_direction() {
    let errors = solve_all(IkMethod::MinimumNorm, 5, 200, true, 3);
    assert!(errors.iter().all(|e| *e <= 1e-6));
    assert!(median(errors) <= 1e-9);
}

/// FABRIK clamps limits only in its forward pass, so it stalls where the limits bind
/// (the `ik_compare` benchmark counts how often); away from them it converges.
#[test]
fn fabrik_hits_targets_away_from_the_limits() {
    let c = chain(5);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut solver = IkSolver::with_options(c.clone(), IkOptions { method: IkMethod::Fabrik, ..IkOptions::default() });
    let mut hits = 0;
    for _ in 0..200 {
        let q: Vec<f64> = random_angles(&c, &mut rng).iter().map(|v| v * 0.5).collect();
        let target = c.forward(&q).position;
        let s = solver.solve(&IkTarget::position(target), &[0.0; 10]).unwrap();
        assert!(c.first_limit_violation(&s.angles).is_none());
        hits += usize::from(s.reachable);
    }
    // Near the straight pose its lateral pull vanishes and it stalls on a few targets.
    assert!(hits >= 180, "FABRIK reached {hits} of 200");
}

#[test]
fn unreachable_target_gives_nearest_in_limit_solution() {
    let c = chain(5);
    for method in [IkMethod::MinimumNorm, IkMethod::Fabrik] {
        let mut solver = IkSolver::with_options(c.clone(), IkOptions { method, ..IkOptions::default() });
        for target in [Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, -0.6), Vector3::new(-0.5, 0.2, 0.0)] {
            let s = solver.solve(&IkTarget::position(target), &[0.0; 10]).unwrap();
            assert!(!s.reachable, "{method:?} {target:?}");
            assert!(s.angles.iter().all(|v| v.is_finite()));
            assert!(c.first_limit_violation(&s.angles).is_none());
            // Straight ahead beyond reach: the nearest point is the straight tip.
            if target.x == 1.0 {
                assert!(
                    (s.position_error_m - (1.0 - c.straight_length())).abs() < 1e-4,
                    "{method:?} {}",
                    s.position_error_m
                );
            }
        }
    }
}

#[test]
fn bad_input_is_refused_not_solved() {
    let mut solver = IkSolver::new(chain(5));
    let err = solver.solve(&IkTarget::position(Vector3::new(0.5, f64::NAN, 0.0)), &[0.0; 10]).unwrap_err();
    assert_eq!(err.to_string(), "target[1] = NaN is not finite");
    let err = solver.solve(&IkTarget::position(Vector3::new(0.5, 0.0, 0.0)), &[0.0; 9]).unwrap_err();
    assert!(err.to_string().contains("seed has 9 angles"));
    let mut seed = [0.0; 10];
    seed[4] = f64::INFINITY;
    let err = solver.solve(&IkTarget::position(Vector3::new(0.5, 0.0, 0.0)), &seed).unwrap_err();
    assert_eq!(err.to_string(), "seed[4] = inf is not finite");
}

/// Streaming along a line with warm starts: the joint path is continuous (no flips), the
/// bend is spread (no joint far above the mean), and back at the start point the posture
/// settles to the same one as before the trip (it is pulled toward the least-bending
/// posture of the target, so a closed task path leaves no drift in the joints).
#[test]
fn warm_started_stream_is_smooth_spread_and_drift_free() {
    let c = chain(5);
    let mut solver = IkSolver::new(c.clone());
    let start = Vector3::new(0.58, 0.12, -0.08);
    let end = Vector3::new(0.55, -0.12, 0.1);
    let settle = |solver: &mut IkSolver, mut q: Vec<f64>| {
        for _ in 0..500 {
            q = solver.solve(&IkTarget::position(start), &q).unwrap().angles;
        }
        q
    };
    let cold = solver.solve(&IkTarget::position(start), &[0.0; 10]).unwrap();
    let settled = settle(&mut solver, cold.angles);
    let mut q = settled.clone();
    let steps = 2000;
    for s in (1..=steps).chain((0..steps).rev()) {
        let p = start + (end - start) * (s as f64 / steps as f64);
        let sol = solver.solve(&IkTarget::position(p), &q).unwrap();
        assert!(sol.reachable && sol.position_error_m < 1e-9);
        let jump = sol.angles.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        // 0.17 mm per step: a few mrad where a limit engages, never a flip to
        // another posture branch (tenths of a radian).
        assert!(jump < 1e-2, "step {s}: jump {jump}");
        let bends: Vec<f64> = (0..5).map(|k| sol.angles[2 * k].hypot(sol.angles[2 * k + 1])).collect();
        let mean = bends.iter().sum::<f64>() / 5.0;
        assert!(bends.iter().all(|b| *b < 2.5 * mean + 1e-3), "spread: {bends:?}");
        q = sol.angles;
    }
    let q = settle(&mut solver, q);
    let drift = q.iter().zip(&settled).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-6, "posture drift after a round trip: {drift}");
}

/// `ik --batch` without seeds warm-starts each target from the previous answer: a far
/// posture. Every reachable target must still be reached (the cold fallback), and the
/// straight arm's own tip (where every stream starts, a singular pose) is reached at once.
#[test]
fn reachable_targets_are_reached_whatever_the_seed() {
    use rand::{Rng, SeedableRng};
    for joints in [5, 8] {
        let c = chain(joints);
        let mut solver = IkSolver::new(c.clone());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(300);
        let mut seed = vec![0.0; c.angle_count()];
        let mut restarts = 0;
        for k in 0..300 {
            let q: Vec<f64> = (0..c.angle_count())
                .map(|m| {
                    let (lo, hi) = c.angle_bounds(m);
                    rng.random_range(lo..=hi)
                })
                .collect();
            let target = IkTarget::position(c.forward(&q).position);
            let s = solver.solve_or_restart(&target, &seed).unwrap();
            assert!(s.reachable && s.position_error_m < 1e-6, "N = {joints}, target {k}: {s:?}");
            restarts += usize::from(s.restarted);
            seed = s.angles;
        }
        // Without the fallback some of these would come back unreachable.
        assert!(restarts > 0, "N = {joints}: no warm solve needed the cold fallback");
        let tip = c.forward(&vec![0.0; c.angle_count()]).position;
        let s = solver.solve(&IkTarget::position(tip), &vec![0.0; c.angle_count()]).unwrap();
        assert!(s.reachable && s.iterations == 0 && s.angles.iter().all(|a| *a == 0.0), "{s:?}");
    }
}

#[test]
fn fused_lengths_and_displacements_equal_the_separate_ones() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for n in [1, 5, 16] {
        let c = chain(n);
        let frames = c.frames(&random_angles(&c, &mut rng));
        let (mut lengths, mut displacements) = (vec![0.0; c.cable_count()], vec![0.0; c.cable_count()]);
        c.cable_lengths_and_displacements_from(&frames, &mut lengths, &mut displacements);
        let (mut l, mut d) = (vec![0.0; c.cable_count()], vec![0.0; c.cable_count()]);
        c.cable_lengths_from(&frames, &mut l);
        c.cable_displacements_from(&frames, &mut d);
        assert_eq!(lengths, l);
        assert_eq!(displacements, d);
    }
}

/// The largest distance any joint centre or end plate moves between two poses, m.
fn largest_point_move(c: &Chain, a: &[f64], b: &[f64]) -> f64 {
    let (fa, fb) = (c.frames(a), c.frames(b));
    fa.centre
        .iter()
        .zip(&fb.centre)
        .chain(fa.origin.iter().zip(&fb.origin))
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

/// A streamed solve drifts a long arm's posture toward least bending no faster than
/// `STREAM_POSTURE_SPEED_M_S` at any point of the arm: held at a target reached with a
/// bent posture, a 32-joint arm moves no point by more than that a tick, where the
/// per-angle rate alone would swing its middle several times faster.
#[test]
fn streamed_posture_drift_moves_no_point_of_a_long_arm_too_fast() {
    let c = chain(32);
    let dt = 1e-3;
    // A zigzag: far from least bending, so the drift runs at its cap throughout.
    let bent: Vec<f64> = (0..c.angle_count())
        .map(|m| {
            if m % 4 == 0 {
                0.1
            } else if m % 4 == 2 {
                -0.1
            } else {
                0.0
            }
        })
        .collect();
    let target = IkTarget::position(c.forward(&bent).position);
    let fastest = |mut solver: IkSolver| {
        let mut q = bent.clone();
        let mut fastest = 0.0_f64;
        for _ in 0..200 {
            let sol = solver.solve(&target, &q).unwrap();
            assert!(sol.reachable && sol.position_error_m < 1e-9);
            fastest = fastest.max(largest_point_move(&c, &sol.angles, &q) / dt);
            q = sol.angles;
        }
        fastest
    };
    let capped = fastest(IkSolver::streaming(c.clone(), dt));
    let cap = cdhrm_kinematics::ik::STREAM_POSTURE_SPEED_M_S;
    assert!(capped <= cap * 1.01 && capped > 0.5 * cap, "fastest point {capped} m/s");
    let per_angle_only =
        IkOptions { max_posture_step_rad: cdhrm_kinematics::STREAM_POSTURE_RATE_RAD_S * dt, ..IkOptions::default() };
    let uncapped = fastest(IkSolver::with_options(c.clone(), per_angle_only));
    assert!(uncapped > 3.0 * cap, "per-angle cap alone: {uncapped} m/s");
}

/// With `posture_stop_s`, a streamed posture drift slows down as it reaches its optimum
/// instead of stopping in one tick: held at a target reached with a bent posture, the
/// largest angle's rate falls by no more than the braking allows from one tick to the
/// next, where without it the drift's last tick goes from its full rate to nothing.
#[test]
fn a_braked_posture_drift_slows_down_instead_of_stopping_at_once() {
    let c = chain(5);
    let dt = 1e-3;
    let bent: Vec<f64> = (0..c.angle_count()).map(|m| if m % 2 == 0 { 0.05 } else { -0.02 }).collect();
    let target = IkTarget::position(c.forward(&bent).position);
    // Each tick's largest angle change, rad/s, until the posture has settled.
    let rates = |mut solver: IkSolver| {
        let mut q = bent.clone();
        let mut rates = Vec::new();
        for _ in 0..20_000 {
            let sol = solver.solve(&target, &q).unwrap();
            assert!(sol.reachable && sol.position_error_m < 1e-9);
            let rate = sol.angles.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / dt;
            q = sol.angles;
            rates.push(rate);
            if rate < 1e-6 {
                break;
            }
        }
        rates
    };
    let largest_drop = |rates: &[f64]| rates.windows(2).map(|w| w[0] - w[1]).fold(0.0, f64::max);
    let full_rate = cdhrm_kinematics::STREAM_POSTURE_RATE_RAD_S;
    let at_once = rates(IkSolver::streaming(c.clone(), dt));
    assert!(at_once.iter().filter(|r| **r > 0.99 * full_rate).count() > 100, "the drift ran at its cap");
    assert!(largest_drop(&at_once) > 0.5 * full_rate, "without braking: {} rad/s", largest_drop(&at_once));
    let stop_s = 0.1;
    let braked = rates(IkSolver::streaming_braked(c.clone(), dt, stop_s));
    assert!(*braked.last().unwrap() < 1e-6, "the braked drift settles");
    // Braking at a = full_rate / stop_s: the rate falls by a·dt a tick, and by up to
    // twice that in the last (rate √(2a·d) over a distance d of a tick or two).
    let allowed = 2.5 * full_rate / stop_s * dt;
    assert!(largest_drop(&braked) < allowed, "braked: {} rad/s in a tick, {allowed} allowed", largest_drop(&braked));
}
