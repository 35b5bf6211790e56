//! Criterion timings of the kinematics for N = 5, 10, 20, 50 joints.
//! Targets (N = 5): FK + all cables <= 1 µs; IK cold <= 4 µs (issue 10), warm <= 2 µs;
//! N = 50: IK cold <= 1 ms. Run: `cargo bench -p cdhrm-kinematics --bench kinematics`.

use cdhrm_kinematics::{CableEstimator, Chain, Frames, IkSolver, IkTarget};
use cdhrm_shared::ArmConfig;
use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const SIZES: [usize; 4] = [5, 10, 20, 50];

fn chain(n: usize) -> Chain {
    Chain::new(&ArmConfig::default().with_joints(n))
}

/// Reachable targets: FK of random in-limit angles (seeded, the same every run).
fn configurations(c: &Chain, count: usize) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    (0..count)
        .map(|_| {
            (0..c.angle_count())
                .map(|m| {
                    let (lo, hi) = c.angle_bounds(m);
                    rng.random_range(lo..=hi)
                })
                .collect()
        })
        .collect()
}

fn forward(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("fk_and_cables");
    for n in SIZES {
        let c = chain(n);
        let q = configurations(&c, 1).remove(0);
        let mut frames = Frames::default();
        let mut cables = vec![0.0; c.cable_count()];
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                c.frames_into(black_box(&q), &mut frames);
                c.cable_displacements_from(&frames, &mut cables);
                black_box(cables[0])
            })
        });
    }
    g.finish();
}

fn jacobians(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("jacobians");
    for n in SIZES {
        let c = chain(n);
        let q = configurations(&c, 1).remove(0);
        let frames = c.frames(&q);
        let mut p = vec![Vector3::zeros(); c.angle_count()];
        let mut t = vec![Vector3::zeros(); c.angle_count()];
        let mut cable = vec![0.0; c.cable_count() * c.angle_count()];
        g.bench_with_input(BenchmarkId::new("end_effector", n), &n, |b, _| {
            b.iter(|| {
                c.end_jacobians_from(black_box(&frames), &mut p, &mut t);
                black_box(p[0])
            })
        });
        g.bench_with_input(BenchmarkId::new("cables", n), &n, |b, _| {
            b.iter(|| {
                c.cable_jacobian_from(black_box(&frames), &mut cable);
                black_box(cable[0])
            })
        });
    }
    g.finish();
}

fn inverse(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("ik");
    for n in SIZES {
        let c = chain(n);
        let targets: Vec<Vector3<f64>> = configurations(&c, 64).iter().map(|q| c.forward(q).position).collect();
        let mut solver = IkSolver::new(c.clone());
        let zero = vec![0.0; c.angle_count()];
        // Warm: the seed is the solution of a target 0.1 mm away.
        let warm: Vec<(Vec<f64>, Vector3<f64>)> = targets
            .iter()
            .map(|t| {
                let near = t + Vector3::new(1.0, -1.0, 1.0).normalize() * 1e-4;
                (solver.solve(&IkTarget::position(near), &zero).unwrap().angles, *t)
            })
            .collect();
        let mut i = 0;
        g.bench_with_input(BenchmarkId::new("cold", n), &n, |b, _| {
            b.iter(|| {
                i = (i + 1) % targets.len();
                black_box(solver.solve(&IkTarget::position(targets[i]), &zero).unwrap().position_error_m)
            })
        });
        g.bench_with_input(BenchmarkId::new("warm", n), &n, |b, _| {
            b.iter_batched(
                || {
                    i = (i + 1) % warm.len();
                    &warm[i]
                },
                |(seed, t)| black_box(solver.solve(&IkTarget::position(*t), seed).unwrap().position_error_m),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn estimate(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("cables_to_joints");
    for n in SIZES {
        let c = chain(n);
        let d = c.cable_displacements(&configurations(&c, 1).remove(0));
        let mut est = CableEstimator::new();
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(est.estimate(&c, black_box(&d)).residual_rms))
        });
    }
    g.finish();
}

/// The pose estimate with the cables' stretch (every 10th tick in the solver), along a
/// slow motion whose drag the cables hold: with the plan's drag as given, and with the
/// drag of the motion its estimates make solved with the pose (the solver's). Target:
/// the latter within 3x the former, and under 1 ms at N = 16 (the solver's 10 ms
/// between estimates).
fn pose_estimate(cr: &mut Criterion) {
    use cdhrm_kinematics::{statics, EstimatedMotion, StretchModel};
    let mut g = cr.benchmark_group("pose_estimate");
    for n in [5, 16] {
        let config = cdhrm_shared::Config::from_toml_str(&format!("[arm]\njoints = {n}\n"), "bench").unwrap();
        let c = Chain::new(&config.arm);
        let dt = 10.0 * config.clock.period_s();
        let pose = |k: usize| -> Vec<f64> {
            (0..c.angle_count()).map(|m| 0.02 * ((m as f64) * 0.7).sin() + 0.005 * dt * k as f64).collect()
        };
        let mut truth = StretchModel::new(&c, &config).unwrap();
        let mut drags = Vec::new();
        let samples: Vec<Vec<f64>> = (0..50)
            .map(|k| {
                let (q, frames) = (pose(k), c.frames(&pose(k)));
                let ahead = statics::link_middles(&c, &c.frames(&pose(k + 1)));
                let now = statics::link_middles(&c, &frames);
                let drag: Vec<_> = (0..c.joints())
                    .map(|j| statics::link_drag(&config.mechanics, &c, &frames, j, &((ahead[j] - now[j]) / dt), None))
                    .collect();
                let stretch = truth.relative_loaded(&c, &q, false, &drag).unwrap();
                drags.push(drag);
                c.cable_displacements(&q).iter().zip(&stretch).map(|(l, s)| l - s).collect()
            })
            .collect();
        let mut model = StretchModel::new(&c, &config).unwrap();
        let mut est = CableEstimator::new();
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("plan_drag", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) % samples.len();
                black_box(model.estimate(&c, &mut est, &samples[k], false, &drags[k]).residual_rms)
            })
        });
        let mut motion = EstimatedMotion::new(config.clock.period_s());
        g.bench_with_input(BenchmarkId::new("own_motion_drag", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) % samples.len();
                let tick = 10 * k as u64;
                black_box(
                    model.estimate_moving(&c, &mut est, &samples[k], false, &drags[k], &mut motion, tick).residual_rms,
                )
            })
        });
    }
    g.finish();
}

/// The body's clearance to 10 obstacles (sphere, capsule and box in turn, seeded about
/// the arm's reach) at random poses: what the planner's check pays per sample, and the
/// measure an obstacle-aware IK will take each tick. Issue 33 gives that IK 3x today's
/// warm solve with 10 obstacles. This measure alone, 2026-12-24: 2.30 µs at N = 5 against
/// the warm solve's 1.40 (1.6x), 4.20 against 2.29 at N = 10, 18.9 against 9.7 at
/// N = 50 (1.9x); it was 10.8 µs at N = 5 with the boxes found by golden section, before
/// their exact piecewise form.
/// Target: under the warm IK's own solve at the same N.
fn clearance(cr: &mut Criterion) {
    use cdhrm_shared::scene::Obstacle;
    let mut g = cr.benchmark_group("clearance_10_obstacles");
    for &n in &SIZES {
        let c = chain(n);
        let reach = c.forward(&vec![0.0; c.angle_count()]).position.x;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut at = || -> [f64; 3] {
            [
                rng.random_range(0.2..1.0) * reach,
                rng.random_range(-0.5..0.5) * reach,
                rng.random_range(-0.5..0.5) * reach,
            ]
        };
        let obstacles: Vec<Obstacle> = (0..10)
            .map(|k| match k % 3 {
                0 => Obstacle::Sphere { name: format!("s{k}"), centre_m: at(), radius_m: 0.02 },
                1 => Obstacle::Capsule { name: format!("c{k}"), from_m: at(), to_m: at(), radius_m: 0.01 },
                _ => {
                    let p = at();
                    Obstacle::Box { name: format!("b{k}"), min_m: p, max_m: p.map(|v| v + 0.05) }
                }
            })
            .collect();
        let frames: Vec<Frames> = configurations(&c, 64).iter().map(|q| c.frames(q)).collect();
        let mut k = 0;
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) % frames.len();
                black_box(cdhrm_kinematics::clearance::least_clearance(&frames[k], 0.0388, &obstacles))
            })
        });
    }
    g.finish();
}

/// The streaming IK (1 kHz, the solver process's) along a circle near the edge of the
/// reach, alone and steering clear of 10 obstacles (spheres, capsules and boxes, seeded)
/// placed beside the plain solve's body, each 3 to 25 mm beyond its 10 mm clearance so
/// that the barrier is at work. Issue 33's target: the obstacle-aware solve within 3x
/// the plain one at the same N. Measured 2026-12-24: 2.59 against 1.58 µs at N = 5
/// (1.6x), 3.38 against 2.60 at N = 10 (1.3x), 7.88 against 3.98 at N = 16 (2.0x).
fn streaming_ik(cr: &mut Criterion) {
    use cdhrm_kinematics::clearance::least_clearance;
    use cdhrm_shared::scene::Obstacle;
    const BODY_M: f64 = 0.0388;
    const CLEARANCE_M: f64 = 0.01;
    let mut g = cr.benchmark_group("streaming_ik");
    for n in [5, 10, 16] {
        let c = chain(n);
        let reach = c.forward(&vec![0.0; c.angle_count()]).position.x;
        let stream: Vec<Vector3<f64>> = (0..2000)
            .map(|k| {
                let turn = std::f64::consts::TAU * k as f64 / 2000.0;
                Vector3::new(0.8 * reach, 0.15 * reach + 0.04 * turn.cos(), 0.04 * turn.sin())
            })
            .collect();
        let follow = |solver: &mut IkSolver| -> Vec<Vec<f64>> {
            let mut q = solver.solve(&IkTarget::position(stream[0]), &vec![0.0; c.angle_count()]).unwrap().angles;
            (0..stream.len())
                .map(|k| {
                    q = solver.solve(&IkTarget::position(stream[k]), &q).unwrap().angles;
                    q.clone()
                })
                .collect()
        };
        let plain_path = follow(&mut IkSolver::streaming(c.clone(), 1e-3));
        let bodies: Vec<Frames> = plain_path.iter().step_by(20).map(|q| c.frames(q)).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let obstacles: Vec<Obstacle> = (0..10)
            .map(|k| {
                let frames = &bodies[rng.random_range(0..bodies.len())];
                let part = rng.random_range(1..=n);
                let point = frames.centre[part - 1];
                let side = Vector3::new(0.0, rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
                let size = 0.015;
                let obstacle = |out: f64| {
                    let at: [f64; 3] = (point + side * (BODY_M + CLEARANCE_M + out + size)).into();
                    match k % 3 {
                        0 => Obstacle::Sphere { name: format!("s{k}"), centre_m: at, radius_m: size },
                        1 => Obstacle::Capsule {
                            name: format!("c{k}"),
                            from_m: [at[0] - 0.05, at[1], at[2]],
                            to_m: [at[0] + 0.05, at[1], at[2]],
                            radius_m: size,
                        },
                        _ => Obstacle::Box {
                            name: format!("b{k}"),
                            min_m: at.map(|v| v - size),
                            max_m: at.map(|v| v + size),
                        },
                    }
                };
                // Moved out until the plain path's whole body keeps 3 mm beyond the clearance.
                let mut out = rng.random_range(0.003..0.025);
                loop {
                    let o = obstacle(out);
                    let gap = bodies
                        .iter()
                        .filter_map(|f| least_clearance(f, BODY_M, std::slice::from_ref(&o)))
                        .map(|c| c.metres - CLEARANCE_M)
                        .fold(f64::INFINITY, f64::min);
                    if gap >= 0.003 {
                        return o;
                    }
                    // (Past the mark by 0.5 mm: a step of exactly the shortfall can land
                    // a rounding error short of it, for ever.)
                    out += 0.0035 - gap;
                }
            })
            .collect();
        for (name, mut solver) in [
            ("plain", IkSolver::streaming(c.clone(), 1e-3)),
            ("10_obstacles", IkSolver::streaming(c.clone(), 1e-3).avoiding(&obstacles, BODY_M, CLEARANCE_M)),
        ] {
            let mut q = follow(&mut solver).pop().unwrap();
            let mut k = 0;
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| {
                    k = (k + 1) % stream.len();
                    q = solver.solve(&IkTarget::position(stream[k]), &q).unwrap().angles;
                    black_box(q[0])
                })
            });
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = forward, jacobians, inverse, estimate, pose_estimate, clearance, streaming_ik
}
criterion_main!(benches);
