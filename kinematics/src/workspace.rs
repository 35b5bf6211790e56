//! The reachable workspace (the paper's Figure 6b): end-effector points of configurations
//! drawn uniformly inside the joint limits (written out, with its plot, by
//! `cdhrm-kinematics workspace`).

use crate::chain::Chain;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// End-effector positions of `samples` configurations drawn uniformly within the limits.
pub fn sample(chain: &Chain, samples: usize, seed: u64) -> Vec<Vector3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut q = vec![0.0; chain.angle_count()];
    (0..samples)
        .map(|_| {
            for (m, v) in q.iter_mut().enumerate() {
                let (lo, hi) = chain.angle_bounds(m);
                *v = rng.random_range(lo..=hi);
            }
            chain.forward(&q).position
        })
        .collect()
}
