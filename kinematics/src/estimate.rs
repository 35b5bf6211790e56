//! Cables to joints: the arm measures only its 3N cable displacements (LM10 encoders on
//! the sliders); this recovers the 2N joint angles and the end-effector pose.
//!
//! Eq (6) makes the cables of joint k depend on joints 1..k only, so the problem is block
//! triangular: joint 1 from its own three cables, then joint 2 from its three cables
//! less joint 1's now-known contribution, and so on out to the tip. Each step is three
//! equations in two unknowns, solved by Gauss-Newton from the small-angle linear
//! solution; the least-squares fit absorbs measurement noise on the redundant third cable.

use crate::chain::{Chain, Frames, Pose};

/// Joint angles and pose recovered from cable displacements.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub angles: Vec<f64>,
    pub pose: Pose,
    /// RMS over all cables of (measured − predicted by the estimated angles), m.
    pub residual_rms: f64,
    /// Largest absolute cable residual, m.
    pub residual_max: f64,
}

/// Reusable estimator: owns its scratch buffers so a stream of estimates allocates nothing
/// but the returned angles.
#[derive(Debug, Clone, Default)]
pub struct CableEstimator {
    remaining: Vec<f64>,
    predicted: Vec<f64>,
    frames: Frames,
}

const MAX_GAUSS_NEWTON_STEPS: usize = 30;
/// Stop when a Gauss-Newton step changes an angle by less than this, rad.
const STEP_TOLERANCE: f64 = 1e-15;

impl CableEstimator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Estimate the angles from `displacements` (3N values, m, L − L(0)). The caller
    /// checks count and finiteness; non-finite input gives non-finite output, never a
    /// panic.
    pub fn estimate(&mut self, chain: &Chain, displacements: &[f64]) -> Estimate {
        let n = chain.joints();
        assert_eq!(displacements.len(), chain.cable_count(), "displacement vector length");
        self.remaining.clear();
        self.remaining.extend_from_slice(displacements);
        let mut angles = vec![0.0; 2 * n];
        for k in 0..n {
            let own = 3 * k..3 * k + 3;
            let [a, b] = solve_joint(chain, k, &self.remaining[own]);
            angles[2 * k] = a;
            angles[2 * k + 1] = b;
            // Joint k's span is now known for every cable that crosses it further out.
            let [local, _, _] = Chain::joint_rotations(k, a, b);
            for r in 3 * (k + 1)..3 * n {
                self.remaining[r] -= chain.span_displacement(r, k, &local);
            }
        }
        chain.frames_into(&angles, &mut self.frames);
        self.predicted.resize(chain.cable_count(), 0.0);
        chain.cable_displacements_from(&self.frames, &mut self.predicted);
        let (mut sum_sq, mut max) = (0.0_f64, 0.0_f64);
        for (m, p) in displacements.iter().zip(&self.predicted) {
            let e = m - p;
            sum_sq += e * e;
            max = max.max(e.abs());
        }
        Estimate {
            pose: self.frames.end(),
            angles,
            residual_rms: (sum_sq / displacements.len() as f64).sqrt(),
            residual_max: max,
        }
    }
}

/// Angles (a, b) of joint `k` whose spans best explain `targets`, the three own cables'
/// displacements with the proximal joints' spans already removed.
fn solve_joint(chain: &Chain, k: usize, targets: &[f64]) -> [f64; 2] {
    // Small-angle start: each span changes by g·(a, b) to first order.
    let grads: [[f64; 2]; 3] = std::array::from_fn(|j| chain.small_angle_gradient(3 * k + j));
    let mut q = least_squares_2(&grads, targets);
    for _ in 0..MAX_GAUSS_NEWTON_STEPS {
        let mut jac = [[0.0; 2]; 3];
        let mut res = [0.0; 3];
        let rotations = Chain::joint_rotations(k, q[0], q[1]);
        for j in 0..3 {
            let (value, g) = chain.span_term(3 * k + j, k, &rotations);
            jac[j] = g;
            res[j] = targets[j] - value;
        }
        let step = least_squares_2(&jac, &res);
        q[0] += step[0];
        q[1] += step[1];
        if step[0].abs().max(step[1].abs()) < STEP_TOLERANCE || !step[0].is_finite() {
            break;
        }
    }
    q
}

/// Least-squares x minimising ‖A·x − y‖ for A 3x2, via the 2x2 normal equations (A is
/// well conditioned: the three holes are 120° apart, so AᵀA ≈ 1.5·R²·I).
fn least_squares_2(a: &[[f64; 2]; 3], y: &[f64]) -> [f64; 2] {
    let (mut m00, mut m01, mut m11, mut v0, mut v1) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for j in 0..3 {
        m00 += a[j][0] * a[j][0];
        m01 += a[j][0] * a[j][1];
        m11 += a[j][1] * a[j][1];
        v0 += a[j][0] * y[j];
        v1 += a[j][1] * y[j];
    }
    let det = m00 * m11 - m01 * m01;
    [(m11 * v0 - m01 * v1) / det, (m00 * v1 - m01 * v0) / det]
}
