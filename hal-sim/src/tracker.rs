//! The external tracker (`[tracker]`): the true tip measured at the tracker's own rate,
//! with Gaussian noise on each axis, published its latency later, and now and then lost
//! (the marker not seen). Seeded, so that a lockstep run stays a function of its config.

use cdhrm_shared::config::TrackerConfig;
use cdhrm_shared::TipMeasurement;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

pub struct Tracker {
    /// A measurement every this many clock ticks, published this many ticks after it.
    every_ticks: u64,
    latency_ticks: u64,
    noise_m: f64,
    dropout_rate: f64,
    glitch_rate: f64,
    glitch_m: f64,
    rng: ChaCha8Rng,
    /// Measured, not yet published: (due tick, measurement).
    pending: VecDeque<(u64, TipMeasurement)>,
}

impl Tracker {
    /// The tracker of a validated config, on a clock of `clock_hz` (none when absent).
    pub fn new(config: &TrackerConfig, clock_hz: f64) -> Option<Self> {
        config.present.then(|| Self {
            every_ticks: config.every_ticks(clock_hz),
            latency_ticks: config.latency_ticks(clock_hz),
            noise_m: config.noise_m,
            dropout_rate: config.dropout_rate,
            glitch_rate: config.glitch_rate,
            glitch_m: config.glitch_m,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            pending: VecDeque::new(),
        })
    }

    /// At clock tick `tick` (sampled at `now_ns`) with the true tip at `tip`: measure if
    /// it is the tracker's instant, and hand out what is due for publishing now.
    pub fn step(&mut self, tick: u64, now_ns: u64, tip: [f64; 3]) -> Option<TipMeasurement> {
        if tick.is_multiple_of(self.every_ticks) {
            let seen = self.rng.random::<f64>() >= self.dropout_rate;
            let mut position = [0.0; 3];
            for (p, t) in position.iter_mut().zip(tip) {
                *p = t + self.noise_m * standard_normal(&mut self.rng);
            }
            // Drawn only when configured: a tracker without glitches keeps its sequence.
            if self.glitch_rate > 0.0 && self.rng.random::<f64>() < self.glitch_rate {
                let direction: [f64; 3] = std::array::from_fn(|_| standard_normal(&mut self.rng));
                let norm = direction.iter().map(|d| d * d).sum::<f64>().sqrt().max(1e-12);
                for (p, d) in position.iter_mut().zip(direction) {
                    *p += self.glitch_m * d / norm;
                }
            }
            let m = TipMeasurement {
                tick,
                measured_ns: now_ns,
                published_ns: 0,
                position: if seen { position } else { [0.0; 3] },
                valid: u8::from(seen),
                _pad: [0; 7],
            };
            self.pending.push_back((tick + self.latency_ticks, m));
        }
        let due = self.pending.front().is_some_and(|(at, _)| *at <= tick);
        due.then(|| self.pending.pop_front().map(|(_, m)| m)).flatten()
    }
}

/// One draw of N(0, 1) (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_at_its_rate_publishes_its_latency_later_with_its_noise_and_its_dropouts() {
        let config = TrackerConfig { present: true, dropout_rate: 0.1, ..TrackerConfig::default() };
        let mut t = Tracker::new(&config, 1000.0).unwrap();
        let tip = [0.6, 0.01, -0.02];
        let out: Vec<(u64, TipMeasurement)> =
            (0..10_000).filter_map(|k| t.step(k, k * 1_000_000, tip).map(|m| (k, m))).collect();
        // 100 Hz on a 1 kHz clock, 5 ms late.
        assert_eq!(out.len(), 1000);
        assert!(out.iter().all(|(k, m)| m.tick % 10 == 0 && *k == m.tick + 5));
        let seen: Vec<&TipMeasurement> = out.iter().map(|(_, m)| m).filter(|m| m.valid == 1).collect();
        let lost = out.len() - seen.len();
        assert!((70..=130).contains(&lost), "{lost} of 1000 lost at a 10 % rate");
        let errors: Vec<f64> = seen.iter().flat_map(|m| m.position.iter().zip(tip).map(|(p, t)| p - t)).collect();
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((rms / config.noise_m - 1.0).abs() < 0.05, "noise {rms} m RMS, configured {} m", config.noise_m);
        assert!(Tracker::new(&TrackerConfig::default(), 1000.0).is_none(), "absent by default");
    }

    #[test]
    fn a_glitch_is_its_distance_off_at_its_rate() {
        let config = TrackerConfig { present: true, glitch_rate: 0.1, glitch_m: 0.005, ..TrackerConfig::default() };
        let mut t = Tracker::new(&config, 1000.0).unwrap();
        let tip = [0.6, 0.01, -0.02];
        let off: Vec<f64> = (0..10_000)
            .filter_map(|k| t.step(k, 0, tip))
            .filter(|m| m.valid == 1)
            .map(|m| m.position.iter().zip(tip).map(|(p, t)| (p - t).powi(2)).sum::<f64>().sqrt())
            .collect();
        let glitches = off.iter().filter(|d| **d > 0.004).count();
        assert!((70..=130).contains(&glitches), "{glitches} of {} glitched at a 10 % rate", off.len());
        assert!(off.iter().all(|d| *d < 2e-4 || (d - 0.005).abs() < 2e-4), "a glitch is 5 mm off, the rest noise");
    }
}
