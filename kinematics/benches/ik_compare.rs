//! IK method comparison and accuracy figures, written as JSON and a markdown table.
//! Run: `cargo bench -p cdhrm-kinematics --bench ik_compare` (writes
//! target/ik_compare.json). Targets: success 100% on reachable targets, error <= 1 µm,
//! median <= 1 nm. Times are per solve in this run; compare them as ratios.

use cdhrm_kinematics::{CableEstimator, Chain, IkMethod, IkOptions, IkSolver, IkTarget};
use cdhrm_shared::ArmConfig;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::time::Instant;

const TARGETS: usize = 1000;

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn random_angles(c: &Chain, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..c.angle_count())
        .map(|m| {
            let (lo, hi) = c.angle_bounds(m);
            rng.random_range(lo..=hi)
        })
        .collect()
}

/// `ik --batch` without seeds: every target warm-starts from the previous answer (a far
/// posture), so reaching it relies on the cold fallback of `solve_or_restart`.
fn seeded_batch(c: &Chain) -> serde_json::Value {
    let mut rng = ChaCha8Rng::seed_from_u64(2020);
    let mut solver = IkSolver::new(c.clone());
    let mut seed = vec![0.0; c.angle_count()];
    let (mut errors, mut times) = (Vec::new(), Vec::new());
    let (mut success, mut restarts) = (0, 0);
    for _ in 0..TARGETS {
        let target = IkTarget::position(c.forward(&random_angles(c, &mut rng)).position);
        let start = Instant::now();
        let s = solver.solve_or_restart(&target, &seed).unwrap();
        times.push(start.elapsed().as_secs_f64());
        errors.push(s.position_error_m);
        success += usize::from(s.reachable && s.position_error_m <= 1e-6);
        restarts += usize::from(s.restarted);
        seed = s.angles;
    }
    let row = json!({
        "joints": c.joints(), "method": "MinimumNorm", "task": "position, seeded by the previous answer",
        "targets": TARGETS, "success_rate": success as f64 / TARGETS as f64, "cold_restarts": restarts,
        "error_median_m": percentile(&mut errors, 0.5), "error_max_m": percentile(&mut errors, 1.0),
        "time_median_s": percentile(&mut times, 0.5), "time_p99_s": percentile(&mut times, 0.99),
    });
    println!(
        "| {} | MinimumNorm | position, seeded by the previous answer ({restarts} cold restarts) | {:.1}% | {:.1e} m | {:.1e} m | | {:.1} µs | {:.1} µs |",
        c.joints(),
        row["success_rate"].as_f64().unwrap() * 100.0,
        row["error_median_m"].as_f64().unwrap(),
        row["error_max_m"].as_f64().unwrap(),
        row["time_median_s"].as_f64().unwrap() * 1e6,
        row["time_p99_s"].as_f64().unwrap() * 1e6,
    );
    row
}

fn main() {
    let mut rows = Vec::new();
    println!("| N | method | task | success | error median | error max | iterations median | time median | time p99 |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for n in [5, 10, 20, 50] {
        let c = Chain::new(&ArmConfig::default().with_joints(n));
        for method in [IkMethod::MinimumNorm, IkMethod::Fabrik] {
            for with_direction in [false, true] {
                if with_direction && method == IkMethod::Fabrik && n > 5 {
                    continue;
                }
                if method == IkMethod::MinimumNorm && !with_direction {
                    rows.push(seeded_batch(&c));
                }
                rows.push(cold_batch(&c, method, with_direction));
            }
        }
    }
    let c = Chain::new(&ArmConfig::default());
    let quantization = quantization(&c);
    println!("\n1 µm encoder quantization -> tip error: {quantization}");
    let stream = streaming(&c);
    println!("streaming 0.1 mm steps: {stream}");

    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/ik_compare.json");
    let doc = json!({ "ik": rows, "quantization": quantization, "streaming": stream });
    std::fs::write(&out, serde_json::to_string_pretty(&doc).unwrap()).expect("write ik_compare.json");
    println!("wrote {}", out.display());
}

/// Cold solves of random reachable targets by `method` (with the tip's axis too, or not).
fn cold_batch(c: &Chain, method: IkMethod, with_direction: bool) -> serde_json::Value {
    let n = c.joints();
    let mut rng = ChaCha8Rng::seed_from_u64(2019);
    let mut solver = IkSolver::with_options(c.clone(), IkOptions { method, ..IkOptions::default() });
    let zero = vec![0.0; c.angle_count()];
    let (mut errors, mut iterations, mut times) = (Vec::new(), Vec::new(), Vec::new());
    let mut success = 0;
    for _ in 0..TARGETS {
        let pose = c.forward(&random_angles(c, &mut rng));
        let target = IkTarget { position: pose.position, direction: with_direction.then(|| pose.axis()) };
        let start = Instant::now();
        let s = solver.solve_or_restart(&target, &zero).unwrap();
        times.push(start.elapsed().as_secs_f64());
        errors.push(s.position_error_m);
        iterations.push(s.iterations as f64);
        success += usize::from(s.reachable && s.position_error_m <= 1e-6);
    }
    let task = if with_direction { "position+axis" } else { "position" };
    let row = json!({
        "joints": n,
        "method": format!("{method:?}"),
        "task": task,
        "targets": TARGETS,
        "success_rate": success as f64 / TARGETS as f64,
        "error_median_m": percentile(&mut errors, 0.5),
        "error_max_m": percentile(&mut errors, 1.0),
        "iterations_median": percentile(&mut iterations, 0.5),
        "time_median_s": percentile(&mut times, 0.5),
        "time_p99_s": percentile(&mut times, 0.99),
    });
    println!(
        "| {n} | {method:?} | {task} | {:.1}% | {:.1e} m | {:.1e} m | {} | {:.1} µs | {:.1} µs |",
        row["success_rate"].as_f64().unwrap() * 100.0,
        row["error_median_m"].as_f64().unwrap(),
        row["error_max_m"].as_f64().unwrap(),
        row["iterations_median"],
        row["time_median_s"].as_f64().unwrap() * 1e6,
        row["time_p99_s"].as_f64().unwrap() * 1e6,
    );
    row
}

/// Pose error from 1 µm encoder quantization through the cables-to-joints estimate.
fn quantization(c: &Chain) -> serde_json::Value {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut est = CableEstimator::new();
    let mut tip = Vec::new();
    for _ in 0..TARGETS {
        let q = random_angles(c, &mut rng);
        let quantized: Vec<f64> = c.cable_displacements(&q).iter().map(|d| (d * 1e6).round() * 1e-6).collect();
        tip.push((est.estimate(c, &quantized).pose.position - c.forward(&q).position).norm());
    }
    json!({
        "encoder_resolution_m": 1e-6,
        "tip_error_median_m": percentile(&mut tip, 0.5),
        "tip_error_p99_m": percentile(&mut tip, 0.99),
        "tip_error_max_m": percentile(&mut tip, 1.0),
    })
}

/// Streaming along a 0.1 mm-per-tick path: iterations per warm solve.
fn streaming(c: &Chain) -> serde_json::Value {
    let mut solver = IkSolver::new(c.clone());
    let a = Vector3::new(0.58, 0.12, -0.08);
    let b = Vector3::new(0.55, -0.12, 0.1);
    let mut q = solver.solve(&IkTarget::position(a), &[0.0; 10]).unwrap().angles;
    let steps = ((b - a).norm() / 1e-4) as usize;
    let mut warm_iterations = Vec::new();
    for s in 1..=steps {
        let sol = solver.solve(&IkTarget::position(a + (b - a) * (s as f64 / steps as f64)), &q).unwrap();
        warm_iterations.push(sol.iterations as f64);
        q = sol.angles;
    }
    json!({
        "steps": steps,
        "iterations_median": percentile(&mut warm_iterations, 0.5),
        "iterations_max": percentile(&mut warm_iterations, 1.0),
    })
}
