//! Whether the cables hold a pose stably, or the arm buckles under them.
//!
//! Every cable pulls its end plate toward the base, so the backbone is in compression
//! under the tension of every cable that crosses it: at joint i, the 3(N − i) cables of
//! the joints beyond it. Their tension makes the joint softer (a cable's length is
//! concave in the bend, T·∂²L/∂θ² < 0), the cables' stretch makes it stiffer, and a long
//! arm whose cables are compliant gives way: its straight pose is an equilibrium, but
//! not a stable one.
//!
//! With the sliders held, the arm's potential energy is the cables' strain energy plus
//! the loads' potential, and its stiffness about an equilibrium q is
//!
//!   K = EA·Jᵀ·W·J + G,   W = diag(1 / (L_r + run)),   G = ∂(Jᵀ·T − Q)/∂q at fixed T,
//!
//! with J the cable Jacobian, T the tensions that hold q and Q the loads' generalized
//! forces (statics). The pose is stable while K is positive definite, that is while
//! EA exceeds the largest eigenvalue of −L⁻¹·G·L⁻ᵀ (L the Cholesky factor of Jᵀ·W·J):
//! the critical axial stiffness. hal-sim's compatibility solve finds unstable
//! equilibria as readily as stable ones (Newton does not tell them apart); an arm
//! below its critical stiffness tracks one for a while and then snaps to another
//! posture, its cables' tensions jumping by tens of newtons in a few ticks.
//!
//! G is taken by central differences of Jᵀ·T − Q (4N evaluations of the cable Jacobian
//! and the joint loads).

use crate::chain::{Chain, Frames};
use crate::statics::{StaticsError, TensionModel};
use cdhrm_shared::config::MechanicsConfig;
use nalgebra::{DMatrix, DVector};

/// How close a pose is to buckling.
#[derive(Debug, Clone, PartialEq)]
pub struct Stability {
    /// The cables' axial stiffness EA below which the pose buckles, N (0 when no
    /// stiffness is needed: the loads alone hold it stably).
    pub critical_stiffness_n: f64,
    /// The joint (0-based) that bends most in the buckling mode.
    pub joint: usize,
    /// The buckling mode: the direction in angles (length 2N) the pose gives way along.
    pub mode: Vec<f64>,
}

/// Angle step of the central differences, rad: the joint loads' derivatives are taken
/// to ~1e-12 relative, far below any margin that matters.
const STEP_RAD: f64 = 1e-6;

/// The critical stiffness of pose `q` held with the least-tension distribution of
/// `model` (its payload included). `frames` is scratch.
pub fn stability(
    model: &mut TensionModel,
    chain: &Chain,
    mechanics: &MechanicsConfig,
    q: &[f64],
    frames: &mut Frames,
) -> Result<Stability, StaticsError> {
    let (angles, cables) = (chain.angle_count(), chain.cable_count());
    let intact = vec![false; cables];
    chain.frames_into(q, frames);
    let tension = DVector::from_vec(model.solve_in(chain, frames, &intact, &[])?.tension);
    let mut jacobian = vec![0.0; cables * angles];
    // Jᵀ·T − Q at q + offset along angle m, T held.
    let mut net_load = |m: usize, offset: f64, frames: &mut Frames| {
        let mut probe = q.to_vec();
        probe[m] += offset;
        chain.frames_into(&probe, frames);
        chain.cable_jacobian_from(frames, &mut jacobian);
        let j = DMatrix::from_row_slice(cables, angles, &jacobian);
        j.transpose() * &tension - DVector::from_vec(model.joint_loads_in(chain, frames))
    };
    let mut g = DMatrix::zeros(angles, angles);
    for m in 0..angles {
        let column = (net_load(m, STEP_RAD, frames) - net_load(m, -STEP_RAD, frames)) / (2.0 * STEP_RAD);
        g.set_column(m, &column);
    }
    // G is symmetric (a Hessian); the differences' rounding is not.
    let g = (&g + g.transpose()) * 0.5;

    chain.frames_into(q, frames);
    chain.cable_jacobian_from(frames, &mut jacobian);
    let j = DMatrix::from_row_slice(cables, angles, &jacobian);
    let mut lengths = vec![0.0; cables];
    chain.cable_lengths_from(frames, &mut lengths);
    let mut weighted = j.clone();
    for (r, l) in lengths.iter().enumerate() {
        weighted.row_mut(r).scale_mut(1.0 / (l + mechanics.cable_run_m));
    }
    let elastic = j.transpose() * weighted;
    let factor = elastic.cholesky().ok_or(StaticsError::NotFinite)?.l();
    let inverse = factor.clone().try_inverse().ok_or(StaticsError::NotFinite)?;
    let softening = -(&inverse * g * inverse.transpose());
    let eigen = nalgebra::SymmetricEigen::new((&softening + softening.transpose()) * 0.5);
    let (k, &critical) =
        eigen.eigenvalues.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).ok_or(StaticsError::NotFinite)?;
    if !critical.is_finite() {
        return Err(StaticsError::NotFinite);
    }
    // The mode in angles: x = L⁻ᵀ·y.
    let mode = inverse.transpose() * eigen.eigenvectors.column(k);
    let joint = (0..chain.joints())
        .max_by(|&a, &b| {
            let bend = |i: usize| mode[2 * i].powi(2) + mode[2 * i + 1].powi(2);
            bend(a).total_cmp(&bend(b))
        })
        .unwrap_or(0);
    Ok(Stability { critical_stiffness_n: critical.max(0.0), joint, mode: mode.as_slice().to_vec() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::ArmConfig;

    /// The arm's potential energy with the sliders held where the cables have tension
    /// `tension` at `q0`: the cables' strain energy Σ ½·k_r·(L_r(q) − L0_r)² less the
    /// work of the links' wet weight at their middles, an independent route to the
    /// stiffness the function takes from the forces.
    fn energy(chain: &Chain, m: &MechanicsConfig, q0: &[f64], tension: &[f64], q: &[f64]) -> f64 {
        let (l0, l) = (chain.cable_lengths(q0), chain.cable_lengths(q));
        let mut energy = 0.0;
        for r in 0..l.len() {
            let k = m.cable_axial_stiffness_n / (l0[r] + m.cable_run_m);
            let rest = l0[r] - tension[r] / k;
            energy += 0.5 * k * (l[r] - rest).powi(2);
        }
        let weight = nalgebra::Vector3::from(m.link_wet_weight());
        let middles = crate::statics::link_middles(chain, &chain.frames(q));
        energy - middles.iter().map(|c| weight.dot(c)).sum::<f64>()
    }

    /// Around its critical stiffness, the straight arm's energy turns from a minimum
    /// (every direction costs energy) to a saddle (the buckling mode releases it).
    #[test]
    fn the_energy_turns_to_a_saddle_below_the_critical_stiffness() {
        let arm = ArmConfig::default().with_joints(12);
        let chain = Chain::new(&arm);
        let mut m = MechanicsConfig::default();
        let q0 = vec![0.0; chain.angle_count()];
        let mut frames = Frames::default();
        let s = stability(&mut TensionModel::new(&m), &chain, &m, &q0, &mut frames).unwrap();
        assert!(s.critical_stiffness_n > 1000.0, "{s:?}");
        let tension = TensionModel::new(&m).solve(&chain, &q0, &vec![false; chain.cable_count()]).unwrap().tension;
        // Along the buckling mode, bending every joint the same way, and joint by joint,
        // either way: the energy's second difference along each direction.
        let mut directions = vec![s.mode.clone(), (0..q0.len()).map(|i| if i % 2 == 0 { 1.0 } else { 0.3 }).collect()];
        directions.extend((0..q0.len()).map(|i| (0..q0.len()).map(|k| f64::from(k == i)).collect()));
        let least_curvature = |m: &MechanicsConfig| {
            directions
                .iter()
                .map(|d| {
                    let scale = 1e-4 / d.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
                    let along = |sign: f64| -> Vec<f64> { d.iter().map(|v| sign * scale * v).collect() };
                    let e = |q: &[f64]| energy(&chain, m, &q0, &tension, q);
                    e(&along(1.0)) + e(&along(-1.0)) - 2.0 * e(&q0)
                })
                .fold(f64::INFINITY, f64::min)
        };
        m.cable_axial_stiffness_n = 1.1 * s.critical_stiffness_n;
        assert!(least_curvature(&m) > 0.0, "above the critical stiffness every bend costs energy");
        m.cable_axial_stiffness_n = 0.9 * s.critical_stiffness_n;
        assert!(least_curvature(&m) < 0.0, "below it a bend releases energy");
    }

    /// Longer arms need stiffer cables: more cables cross the base joints, and each is
    /// longer (more compliant).
    #[test]
    fn the_critical_stiffness_grows_with_the_number_of_joints() {
        let m = MechanicsConfig::default();
        let critical = |n: usize| {
            let chain = Chain::new(&ArmConfig::default().with_joints(n));
            let q = vec![0.0; chain.angle_count()];
            stability(&mut TensionModel::new(&m), &chain, &m, &q, &mut Frames::default()).unwrap().critical_stiffness_n
        };
        let values: Vec<f64> = [5, 10, 16, 24].into_iter().map(critical).collect();
        assert!(values.windows(2).all(|w| w[1] > 1.5 * w[0]), "{values:?}");
        // The prototype holds with a wide margin; 24 joints do not with the default cables.
        assert!(values[0] < 0.2 * m.cable_axial_stiffness_n, "{values:?}");
        assert!(values[3] > m.cable_axial_stiffness_n, "{values:?}");
    }
}
