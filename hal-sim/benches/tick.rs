//! Criterion timing of one simulated DAQ tick without shared memory: sample the
//! encoders, solve the arm's truth (pose, tensions, stretch), step the drives' plant,
//! for the prototype (N = 5) and N = 16, the servo's part played by a proportional
//! speed command along a slow joint motion. This is hal-sim's share of a lockstep tick,
//! which it shares with the servo on one core (issue 10's lockstep targets, >= 20x real
//! time on the prototype, leave 50 µs a tick for both). Target: prototype <= 25 µs,
//! N = 16 <= 100 µs. Run: `cargo bench -p cdhrm-hal-sim --bench tick`.

use cdhrm_hal_sim::daq::Daq;
use cdhrm_kinematics::{Chain, Frames};
use cdhrm_shared::{ActuatorCommand, Config};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::hint::black_box;

/// Ticks of the precomputed motion (4 s at 1 kHz), then it starts again.
const MOTION_TICKS: usize = 4000;

/// Cable displacements of every tick: every angle swinging up to 0.5/N rad and back
/// on a 4 s period (the whole arm bends 0.5 rad at most; each angle in its own phase).
fn motion(config: &Config) -> Vec<Vec<f64>> {
    let chain = Chain::new(&config.arm);
    let amplitude = 0.5 / chain.joints() as f64;
    let mut frames = Frames::default();
    (0..MOTION_TICKS)
        .map(|k| {
            let phase = std::f64::consts::TAU * k as f64 / MOTION_TICKS as f64;
            let q: Vec<f64> = (0..chain.angle_count())
                .map(|m| amplitude * (phase + m as f64).sin() * (1.0 - phase.cos()) / 2.0)
                .collect();
            chain.frames_into(&q, &mut frames);
            let mut d = vec![0.0; chain.cable_count()];
            chain.cable_displacements_from(&frames, &mut d);
            d
        })
        .collect()
}

fn tick(cr: &mut Criterion) {
    let mut g = cr.benchmark_group("daq_tick");
    for n in [5, 16] {
        let mut config = Config::default();
        config.arm = config.arm.with_joints(n);
        let path = motion(&config);
        let mut daq = Daq::new(&config, &[]).expect("no faults");
        let cables = config.arm.cables();
        let mut tick = 0_u64;
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                let fb = daq.sample(tick, 0);
                let (truth, _) = daq.simulate(tick, 0);
                let desired = &path[tick as usize % MOTION_TICKS];
                let mut cmd = ActuatorCommand { tick, cable_count: cables as u32, ..ActuatorCommand::zeroed() };
                for (r, (d, x)) in desired.iter().zip(&fb.displacement[..cables]).enumerate() {
                    cmd.speed_m_s[r] = 20.0 * (d - x);
                    cmd.enable[r] = 1;
                }
                daq.apply(Some((cmd, 0)), 0, true, false);
                tick += 1;
                black_box(truth.position)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, tick);
criterion_main!(benches);
