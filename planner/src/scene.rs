//! What physics and the scene say about a trajectory, before it runs: the cable tensions
//! it needs (statics along the IK path, with the payload and, once the gripper has
//! closed, the object), the motor current that takes, and the container's walls.
//! Refusals name the point, the cable or the wall; warnings say what is close.

use crate::trajectory::Trajectory;
use cdhrm_kinematics::statics::link_middles;
use cdhrm_kinematics::{Chain, TensionModel};
use cdhrm_shared::Config;
use nalgebra::Vector3;

/// Tensions above this share of `mechanics.max_tension_n` (or currents above this share
/// of the drive's limit) are accepted with a warning.
const WARN_SHARE: f64 = 0.8;

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SceneReport {
    pub peak_tension_n: f64,
    /// 1-based, the paper's r.
    pub peak_tension_cable: usize,
    pub least_tension_n: f64,
    /// Current to pull the tightest cable in, A (Coulomb + screw friction + tension).
    pub peak_pull_current_a: f64,
    /// Closest approach of the arm to a container wall or floor, m (None: no container).
    pub least_wall_clearance_m: Option<f64>,
    pub warnings: Vec<String>,
}

/// Check every sample of `traj` at its joint `angles` (one per sample, from the
/// whole-trajectory check's IK).
pub fn check_scene(
    traj: &Trajectory,
    angles: &[Vec<f64>],
    config: &Config,
    chain: &Chain,
) -> Result<SceneReport, String> {
    let where_ = |k: usize| traj.point_name(k);
    let m = &config.mechanics;
    let hw = &config.hardware;
    let mut tensions = TensionModel::new(m);
    let payload = Vector3::from(m.payload_wet_weight());
    let with_object = payload + Vector3::from(config.gripper.object_wet_weight(m));
    let broken = vec![false; chain.cable_count()];
    let mut report = SceneReport { least_tension_n: f64::INFINITY, ..Default::default() };
    let mut warned_tension = false;
    let mut warned_current = false;
    let mut frames = cdhrm_kinematics::Frames::default();
    for (k, (sample, q)) in traj.samples.iter().zip(angles).enumerate() {
        // The object weighs on the arm once the gripper has closed on it.
        let holding = config.gripper.present && sample.tool_down;
        tensions.set_payload_load(if holding { with_object } else { payload });
        chain.frames_into(q, &mut frames);
        let t = tensions.solve_in(chain, &frames, &broken, &[]).map_err(|e| format!("{}: {e}", where_(k)))?;
        let (cable, peak) = t.max();
        if peak > m.max_tension_n {
            return Err(format!(
                "{}: cable {} would carry {peak:.0} N, above mechanics.max_tension_n = {}",
                where_(k),
                cable + 1,
                m.max_tension_n
            ));
        }
        let current = hw.pull_current_a(peak);
        if current > hw.drive_current_limit_a {
            return Err(format!(
                "{}: pulling cable {} in at {peak:.0} N needs {current:.2} A, above hardware.drive_current_limit_a = {}",
                where_(k),
                cable + 1,
                hw.drive_current_limit_a
            ));
        }
        if peak > WARN_SHARE * m.max_tension_n && !warned_tension {
            warned_tension = true;
            report.warnings.push(format!(
                "{}: cable {} at {peak:.0} N, {:.0}% of its limit",
                where_(k),
                cable + 1,
                100.0 * peak / m.max_tension_n
            ));
        }
        if current > WARN_SHARE * hw.drive_current_limit_a && !warned_current {
            warned_current = true;
            report.warnings.push(format!(
                "{}: cable {} needs {current:.2} A to pull in, {:.0}% of the drive's limit",
                where_(k),
                cable + 1,
                100.0 * current / hw.drive_current_limit_a
            ));
        }
        if peak > report.peak_tension_n {
            report.peak_tension_n = peak;
            report.peak_tension_cable = cable + 1;
            report.peak_pull_current_a = current;
        }
        report.least_tension_n = report.least_tension_n.min(t.tension.iter().copied().fold(f64::INFINITY, f64::min));
        if config.container.present {
            let clearance = wall_clearance(config, chain, &frames)
                .map_err(|wall| format!("{}: the arm would touch {wall}", where_(k)))?;
            report.least_wall_clearance_m =
                Some(report.least_wall_clearance_m.map_or(clearance, |c: f64| c.min(clearance)));
        }
    }
    Ok(report)
}

/// The arm's least clearance to the container's walls and floor (links: their centres,
/// plates and middles with `container.clearance_m` of tube radius; the end-effector with
/// the gripper's 2 cm), or the wall it would touch. Only what is below the rim counts,
/// and the wall the base is mounted on is not an obstacle.
fn wall_clearance(config: &Config, chain: &Chain, frames: &cdhrm_kinematics::Frames) -> Result<f64, String> {
    const GRIPPER_RADIUS_M: f64 = 0.02;
    let c = &config.container;
    let n = chain.joints();
    let mut points: Vec<(Vector3<f64>, f64)> = Vec::new();
    for p in frames.centre.iter().chain(&frames.origin[1..n]).chain(&link_middles(chain, frames)) {
        points.push((*p, c.clearance_m));
    }
    points.push((frames.origin[n], GRIPPER_RADIUS_M));
    let mut least = f64::INFINITY;
    for (p, radius) in points {
        if p.z >= c.max_m[2] {
            continue;
        }
        for (gap, wall) in [
            (c.max_m[0] - p.x, "the far wall (x max)"),
            (p.y - c.min_m[1], "a side wall (y min)"),
            (c.max_m[1] - p.y, "a side wall (y max)"),
            (p.z - c.min_m[2], "the floor"),
        ] {
            let clearance = gap - radius;
            if clearance < 0.0 {
                return Err(format!("{wall} ({:.1} mm short)", -clearance * 1e3));
            }
            least = least.min(clearance);
        }
    }
    Ok(least)
}
