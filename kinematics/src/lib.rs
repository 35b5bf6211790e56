//! Kinematics of the cable-driven hyper-redundant manipulator (Tang et al. 2019).
//!
//! * [`Chain`]: joint transforms (eqs 1-2), cable holes (3-4), cable lengths (5-6), the
//!   end-effector pose and every intermediate frame (7), and their analytic Jacobians.
//! * [`estimate`]: measured cable displacements -> joint angles and pose, joint by joint.
//! * [`ik`]: inverse kinematics of the redundant chain (minimum-norm damped Newton, the
//!   default, and a FABRIK-style geometric solver on the joint centres).
//! * [`follow`]: follow-the-leader on an insertion stage: the posture that puts every
//!   joint centre on the tip's path.
//! * [`stability`]: the cable stiffness below which a pose buckles under the cables.
//! * [`workspace`]: sampling of the reachable end-effector points.
//! * [`urdf`]: the arm as a URDF (each universal joint two revolute joints).
//!
//! Angles are ordered `[a1, b1, a2, b2, ...]`, cables `r = 3(k-1) + (j-1)`; SI units.

pub mod as_built;
pub mod calibration;
pub mod chain;
pub mod clearance;
pub mod estimate;
pub mod follow;
pub mod ik;
pub mod stability;
pub mod statics;
pub mod urdf;
pub mod workspace;

pub use chain::{Chain, Frames, Pose};
pub use estimate::{CableEstimator, Estimate};
pub use ik::{IkMethod, IkOptions, IkSolution, IkSolver, IkTarget, STREAM_POSTURE_RATE_RAD_S};
pub use statics::{EstimatedMotion, StaticsError, StretchModel, TensionModel, Tensions};
