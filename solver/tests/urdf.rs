//! The URDF `cdhrm-kinematics urdf` writes, read back by a URDF parser (`urdf-rs`): FK
//! through its joint chain equals eq (7) to 1e-12 m and 1e-12 in rotation, at random
//! in-limit angles, for the prototype and for arms of other N and geometry; the limits
//! and masses are the config's.

use cdhrm_kinematics::urdf::urdf;
use cdhrm_kinematics::Chain;
use cdhrm_shared::{Config, JointLimits};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The pose of `end_effector` in `base_link` for angles `q`, walking the URDF's joints
/// from the end back to the base (each a transform by its origin, then a turn about its
/// axis by its angle).
fn urdf_fk(robot: &urdf_rs::Robot, q: &[f64]) -> (Vector3<f64>, Matrix3<f64>) {
    let mut chain = Vec::new();
    let mut link = "end_effector".to_string();
    while link != "base_link" {
        let joint =
            robot.joints.iter().find(|j| j.child.link == link).unwrap_or_else(|| panic!("no joint into {link}"));
        chain.push(joint);
        link = joint.parent.link.clone();
    }
    let (mut position, mut rotation) = (Vector3::zeros(), Matrix3::identity());
    for joint in chain.iter().rev() {
        let o = &joint.origin;
        let rpy = Rotation3::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]).into_inner();
        position += rotation * Vector3::new(o.xyz[0], o.xyz[1], o.xyz[2]);
        rotation *= rpy;
        if matches!(joint.joint_type, urdf_rs::JointType::Revolute) {
            let axis = Unit::new_normalize(Vector3::new(joint.axis.xyz[0], joint.axis.xyz[1], joint.axis.xyz[2]));
            rotation *= Rotation3::from_axis_angle(&axis, angle_of(&joint.name, q)).into_inner();
        }
    }
    (position, rotation)
}

/// `joint{k}_z` turns a_k = q[2(k-1)], `joint{k}_y` turns b_k = q[2(k-1)+1].
fn angle_of(name: &str, q: &[f64]) -> f64 {
    let (k, axis) = name.trim_start_matches("joint").split_once('_').expect("joint{k}_{axis}");
    let k: usize = k.parse().expect("joint number");
    q[2 * (k - 1) + usize::from(axis == "y")]
}

fn random_angles(chain: &Chain, rng: &mut ChaCha8Rng) -> Vec<f64> {
    chain
        .limits()
        .iter()
        .flat_map(|l| {
            [rng.random_range(l.alpha_min_rad..=l.alpha_max_rad), rng.random_range(l.beta_min_rad..=l.beta_max_rad)]
        })
        .collect()
}

fn check(config: &Config) {
    let text = urdf(config);
    let robot = urdf_rs::read_from_string(&text).expect("the URDF parses");
    let chain = Chain::new(&config.arm);
    let n = chain.joints();
    assert_eq!(robot.joints.iter().filter(|j| matches!(j.joint_type, urdf_rs::JointType::Revolute)).count(), 2 * n);
    // The paper's order: odd joints z then y, even joints y then z.
    for k in 1..=n {
        let first = robot.joints.iter().position(|j| j.name == format!("joint{k}_z")).unwrap();
        let second = robot.joints.iter().position(|j| j.name == format!("joint{k}_y")).unwrap();
        assert_eq!(first < second, k % 2 == 1, "joint {k}'s axis order");
        let limits = chain.limits()[k - 1];
        let z = &robot.joints[first].limit;
        let y = &robot.joints[second].limit;
        assert_eq!(
            (z.lower, z.upper, y.lower, y.upper),
            (limits.alpha_min_rad, limits.alpha_max_rad, limits.beta_min_rad, limits.beta_max_rad)
        );
    }
    let tubes: Vec<_> = robot.links.iter().filter(|l| l.name.starts_with("tube")).collect();
    assert_eq!(tubes.len(), n);
    assert!(tubes.iter().all(|t| t.inertial.mass.value == config.mechanics.link_mass_kg && !t.collision.is_empty()));
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for _ in 0..200 {
        let q = random_angles(&chain, &mut rng);
        let pose = chain.forward(&q);
        let (position, rotation) = urdf_fk(&robot, &q);
        let dp = (position - pose.position).norm();
        let dr = (rotation - pose.rotation).abs().max();
        assert!(dp <= 1e-12 && dr <= 1e-12, "N = {n}: position off by {dp:e} m, rotation by {dr:e}");
    }
}

#[test]
fn urdf_fk_is_eq_7_on_the_prototype() {
    check(&Config::default());
}

#[test]
fn urdf_fk_is_eq_7_on_other_arms() {
    for joints in [1, 2, 8, 16] {
        let mut config = Config::default();
        config.arm.joints = joints;
        config.arm.holes = 3 * joints;
        check(&config);
    }
    let mut other = Config::default();
    other.arm.joints = 8;
    other.arm.holes = 24;
    other.arm.tube_radius_m = 0.025;
    other.arm.joint_offset_m = 0.010;
    other.arm.tube_length_m = 0.080;
    other.arm.default_limits =
        JointLimits { alpha_min_rad: -0.35, alpha_max_rad: 0.3, beta_min_rad: -0.2, beta_max_rad: 0.35 };
    check(&other);
}
