//! What physics and the scene say about a trajectory, before it runs: the cable tensions
//! it needs (statics along the IK path, with the payload, once the gripper has closed
//! the object, and the water drag of the motion), the motor current that takes, whether
//! the cables hold each pose without buckling, and the container's walls.
//! Refusals name the point, the cable or the wall; warnings say what is close.

use crate::trajectory::Trajectory;
use cdhrm_kinematics::clearance;
use cdhrm_kinematics::stability::{stability, Stability};
use cdhrm_kinematics::statics::{link_middles, MotionDrag};
use cdhrm_kinematics::{Chain, TensionModel};
use cdhrm_shared::Config;
use nalgebra::Vector3;

/// Tensions above this share of `mechanics.max_tension_n` (or currents above this share
/// of the drive's limit) are accepted with a warning.
const WARN_SHARE: f64 = 0.8;

/// The cables must be this many times stiffer than the stiffness at which a pose
/// buckles (see `cdhrm_kinematics::stability`): a rope's EA is known to some tens of
/// percent and falls as it beds in, and near its critical stiffness the arm's softest
/// mode is so soft that the cable lengths no longer fix its pose (water drag moves it).
/// 1.5 is the margin usual for columns; the default cables give the prototype 7.5 and
/// a 16-joint arm 1.6.
pub const BUCKLING_MARGIN: f64 = 1.5;
/// How often along the trajectory the buckling margin is checked, s (it changes slowly
/// with the pose, and costs 4N cable Jacobians a pose).
const STABILITY_INTERVAL_S: f64 = 0.1;

/// Where the body came closest to an obstacle along a trajectory.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObstacleClearance {
    /// From the body's surface to the obstacle's, m.
    pub metres: f64,
    /// The trajectory's point (as its refusals name it), the body's part, the obstacle.
    pub at: String,
    pub part: String,
    pub obstacle: String,
}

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
    /// Closest approach of the body to the scene's obstacles (None: there are none).
    pub least_obstacle_clearance: Option<ObstacleClearance>,
    /// The most the water drag of the motion adds to a cable's tension, N.
    pub peak_drag_tension_n: f64,
    /// The cables' axial stiffness over the least stiffness that holds the poses
    /// checked without buckling (infinite when none needs any).
    pub least_buckling_margin: f64,
    pub warnings: Vec<String>,
}

/// Check every sample of `traj` at its joint `angles` (one per sample, from the
/// whole-trajectory check's IK).
pub fn check_scene(
    traj: &Trajectory,
    angles: &[Vec<f64>],
    config: &Config,
    chain: &Chain,
) -> Result<SceneReport, crate::PlanError> {
    let where_ = |k: usize| traj.point_name(k);
    let m = &config.mechanics;
    let hw = &config.hardware;
    let mut tensions = TensionModel::new(m);
    let payload = Vector3::from(m.payload_wet_weight());
    let with_object = payload + Vector3::from(config.gripper.object_wet_weight(m));
    let broken = vec![false; chain.cable_count()];
    let mut report =
        SceneReport { least_tension_n: f64::INFINITY, least_buckling_margin: f64::INFINITY, ..Default::default() };
    let stability_stride = ((STABILITY_INTERVAL_S / traj.dt).round() as usize).max(1);
    let mut warned = Warned::default();
    let (mut frames, mut scratch) = (cdhrm_kinematics::Frames::default(), cdhrm_kinematics::Frames::default());
    // The drag as the solver counts it (a 7 m arm writing at 8.6 cm/s: 220 N more on a
    // base cable than it holds in still water).
    let mut motion = MotionDrag::new(traj.dt);
    // The pose that needs the stiffest cables: (its sample, what it needs).
    let mut stiffest: Option<(usize, Stability)> = None;
    for (k, (sample, q)) in traj.samples.iter().zip(angles).enumerate() {
        // The object weighs on the arm once the gripper has closed on it.
        let holding = config.gripper.present && sample.tool_down;
        tensions.set_payload_load(if holding { with_object } else { payload });
        chain.frames_into(q, &mut frames);
        // The body in the world: carried by the insertion stage (0 without one).
        frames.translate(&Vector3::new(sample.stage_m, 0.0, 0.0));
        let middles = link_middles(chain, &frames);
        let drag = motion.drag(m, chain, &frames, k as u64, &middles);
        let statics = |source| crate::PlanError::Statics { at: where_(k), source };
        let t = tensions.solve_in(chain, &frames, &broken, &drag).map_err(statics)?;
        let still = tensions.solve_in(chain, &frames, &broken, &[]).map_err(statics)?;
        let (cable, peak) = t.max();
        let current = hw.pull_current_a(peak);
        refuse_overload(&where_(k), cable, peak, current, still.tension[cable], config)?;
        let drag_share = t.tension.iter().zip(&still.tension).map(|(a, b)| a - b).fold(0.0, f64::max);
        report.peak_drag_tension_n = report.peak_drag_tension_n.max(drag_share);
        warned.note(&mut report, || where_(k), cable, peak, current, config);
        if k % stability_stride == 0 || k + 1 == traj.samples.len() {
            let s = stability(&mut tensions, chain, m, q, &mut scratch)
                .map_err(|source| crate::PlanError::Statics { at: where_(k), source })?;
            if stiffest.as_ref().is_none_or(|(_, worst)| s.critical_stiffness_n > worst.critical_stiffness_n) {
                stiffest = Some((k, s));
            }
        }
        report.least_tension_n = report.least_tension_n.min(t.tension.iter().copied().fold(f64::INFINITY, f64::min));
        motion.remember(k as u64, middles);
        if config.container.present {
            let clearance = wall_clearance(config, chain, &frames)
                .map_err(|wall| format!("{}: the arm would touch {wall}", where_(k)))?;
            report.least_wall_clearance_m =
                Some(report.least_wall_clearance_m.map_or(clearance, |c: f64| c.min(clearance)));
        }
        obstacle_clearance(config, &frames, &mut report, || where_(k))?;
    }
    if let Some((k, s)) = stiffest {
        report.least_buckling_margin = buckling_margin(&where_(k), &s, m)?;
    }
    Ok(report)
}

/// The body's clearance to the scene's obstacles at one pose: refused under
/// `scene.clearance_m`, naming the point, the body's part and the obstacle; the least
/// kept in `report`.
fn obstacle_clearance(
    config: &Config,
    frames: &cdhrm_kinematics::Frames,
    report: &mut SceneReport,
    at: impl Fn() -> String,
) -> Result<(), crate::PlanError> {
    let scene = &config.scene;
    let radius = config.body_radius_m();
    let Some(c) = clearance::least_clearance(frames, radius, &scene.obstacle) else { return Ok(()) };
    let (part, obstacle) = (clearance::part_name(c.part), scene.obstacle[c.obstacle].name());
    if c.metres < scene.clearance_m {
        let how = match c.metres < 0.0 {
            true => format!("would run {:.1} mm into", -c.metres * 1e3),
            false => format!("would come within {:.1} mm of", c.metres * 1e3),
        };
        return Err(format!(
            "{}: {part} {how} obstacle '{obstacle}' at ({:.3}, {:.3}, {:.3}) m, closer than scene.clearance_m = {} m",
            at(),
            c.at.x,
            c.at.y,
            c.at.z,
            scene.clearance_m
        )
        .into());
    }
    if report.least_obstacle_clearance.as_ref().is_none_or(|l| c.metres < l.metres) {
        report.least_obstacle_clearance =
            Some(ObstacleClearance { metres: c.metres, at: at(), part, obstacle: obstacle.to_string() });
    }
    Ok(())
}

/// Refused: the most loaded cable above its tension limit, or its drive above its
/// current limit to pull it in; `still` is that cable's share holding the pose in still
/// water (the rest is the motion's drag).
fn refuse_overload(
    at: &str,
    cable: usize,
    peak: f64,
    current: f64,
    still: f64,
    config: &Config,
) -> Result<(), crate::PlanError> {
    let (m, hw) = (&config.mechanics, &config.hardware);
    if peak <= m.max_tension_n && current <= hw.drive_current_limit_a {
        return Ok(());
    }
    let why = format!(
        "{peak:.0} N ({still:.0} N of it holding the pose in still water, the rest the water drag of the motion at up to planner.max_speed_m_s = {} m/s)",
        config.planner.max_speed_m_s
    );
    Err(if peak > m.max_tension_n {
        format!("{at}: cable {} would carry {why}, above mechanics.max_tension_n = {}", cable + 1, m.max_tension_n)
    } else {
        format!(
            "{at}: pulling cable {} in at {why} needs {current:.2} A, above hardware.drive_current_limit_a = {}",
            cable + 1,
            hw.drive_current_limit_a
        )
    }
    .into())
}

/// Which warnings near a limit were given (each once a trajectory).
#[derive(Default)]
struct Warned {
    tension: bool,
    current: bool,
}

impl Warned {
    /// A warning for a load near a limit (the first time), and the peak load kept.
    fn note(
        &mut self,
        report: &mut SceneReport,
        at: impl Fn() -> String,
        cable: usize,
        peak: f64,
        current: f64,
        config: &Config,
    ) {
        let (m, hw) = (&config.mechanics, &config.hardware);
        if peak > WARN_SHARE * m.max_tension_n && !self.tension {
            self.tension = true;
            report.warnings.push(format!(
                "{}: cable {} at {peak:.0} N, {:.0}% of its limit",
                at(),
                cable + 1,
                100.0 * peak / m.max_tension_n
            ));
        }
        if current > WARN_SHARE * hw.drive_current_limit_a && !self.current {
            self.current = true;
            report.warnings.push(format!(
                "{}: cable {} needs {current:.2} A to pull in, {:.0}% of the drive's limit",
                at(),
                cable + 1,
                100.0 * current / hw.drive_current_limit_a
            ));
        }
        if peak > report.peak_tension_n {
            report.peak_tension_n = peak;
            report.peak_tension_cable = cable + 1;
            report.peak_pull_current_a = current;
        }
    }
}

/// The cables' stiffness over what the stiffest-needing pose `s` (at `at`) needs, or the
/// refusal when below the margin.
fn buckling_margin(
    at: &str,
    s: &Stability,
    m: &cdhrm_shared::config::MechanicsConfig,
) -> Result<f64, crate::PlanError> {
    let margin = m.cable_axial_stiffness_n / s.critical_stiffness_n;
    if margin < BUCKLING_MARGIN {
        return Err(format!(
            "{}: the arm would buckle under its cables' tension (most at joint {}): mechanics.cable_axial_stiffness_n = {} N is {margin:.2} times the {:.0} N at which this pose gives way, below the margin of {BUCKLING_MARGIN}; stiffer cables (EA >= {:.0} N, for the whole task) or less pretension (mechanics.min_tension_n = {} N) hold it",
            at,
            s.joint + 1,
            m.cable_axial_stiffness_n,
            s.critical_stiffness_n,
            (BUCKLING_MARGIN * s.critical_stiffness_n).ceil(),
            m.min_tension_n
        ).into());
    }
    Ok(margin)
}

/// The arm's least clearance to the container's walls and floor (links: their centres,
/// plates and middles with `container.clearance_m` of tube radius; the end-effector with
/// the gripper's 2 cm), or the wall it would touch. Only what is below the rim counts,
/// and the wall the base is mounted on is not an obstacle.
fn wall_clearance(config: &Config, chain: &Chain, frames: &cdhrm_kinematics::Frames) -> Result<f64, crate::PlanError> {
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
                return Err(format!("{wall} ({:.1} mm short)", -clearance * 1e3).into());
            }
            least = least.min(clearance);
        }
    }
    Ok(least)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{check, time_scale, Segment};

    /// A straight stroke across the arm's reach at the planner's speed, checked.
    fn stroke(config: &Config) -> Result<SceneReport, crate::PlanError> {
        let chain = Chain::new(&config.arm);
        let tip = chain.forward(&vec![0.0; chain.angle_count()]).position;
        let from = tip - Vector3::new(0.1 * tip.x, 0.0, 0.0);
        let seg = Segment::line(from, from + Vector3::new(0.0, 0.1 * tip.x, 0.0), true);
        let traj = time_scale(&[seg], &config.planner, config.clock.period_s());
        let report = check(&traj, config, &chain)?;
        check_scene(&traj, &report.angles, config, &chain)
    }

    fn arm(joints: usize) -> Config {
        let mut config = Config::default();
        config.arm = config.arm.with_joints(joints);
        config
    }

    #[test]
    fn an_arm_that_buckles_under_its_cables_is_refused_naming_the_stiffness_it_needs() {
        let e = stroke(&arm(24)).unwrap_err().to_string();
        assert!(e.contains("would buckle") && e.contains("mechanics.cable_axial_stiffness_n = 40000 N"), "{e}");
        let needed: f64 = e.split("EA >= ").nth(1).and_then(|r| r.split(' ').next()).unwrap().parse().unwrap();
        let mut stiffer = arm(24);
        stiffer.mechanics.cable_axial_stiffness_n = needed;
        let report = stroke(&stiffer).unwrap();
        assert!(
            report.least_buckling_margin >= BUCKLING_MARGIN && report.least_buckling_margin < 1.01 * BUCKLING_MARGIN
        );
        // The prototype holds with a wide margin.
        assert!(stroke(&arm(5)).unwrap().least_buckling_margin > 5.0);
    }

    /// The water drag of the motion is in the check: written at half the speed, a
    /// stroke's drag loads the cables a quarter as much; without drag, not at all.
    #[test]
    fn the_motions_drag_is_in_the_tensions() {
        let peak = |speed: f64, drag_coefficient: f64| {
            let mut config = arm(16);
            config.planner.max_speed_m_s = speed;
            config.mechanics.drag_coefficient = drag_coefficient;
            stroke(&config).unwrap().peak_drag_tension_n
        };
        // Drag goes as the speed squared.
        let (fast, slow) = (peak(0.086, 1.2), peak(0.043, 1.2));
        assert!(fast > 0.1 && (fast / slow - 4.0).abs() < 0.5, "fast {fast} N, slow {slow} N");
        assert_eq!(peak(0.086, 0.0), 0.0);
    }

    /// An obstacle in the stroke's way is refused before anything moves, naming the
    /// point, the body's part and the obstacle; one clear of it is reported with the
    /// least clearance, off the default too (ten joints).
    #[test]
    fn an_obstacle_in_the_way_is_refused_naming_the_part_and_one_beside_it_reported() {
        use cdhrm_shared::scene::Obstacle;
        for joints in [5, 10] {
            let mut config = arm(joints);
            let chain = Chain::new(&config.arm);
            let tip = chain.forward(&vec![0.0; chain.angle_count()]).position;
            // Where the stroke's tip passes halfway, and 10 cm beside it.
            let (x, y) = (0.9 * tip.x, 0.05 * tip.x);
            let rock = |dz: f64| Obstacle::Sphere { name: "rock".into(), centre_m: [x, y, dz], radius_m: 0.01 };
            config.scene.obstacle = vec![rock(0.0)];
            let err = stroke(&config).unwrap_err().to_string();
            // Named where the stroke first comes closer than the clearance.
            let last = format!("link {joints} would");
            assert!(
                err.contains(&last) && err.contains("obstacle 'rock'") && err.contains("scene.clearance_m"),
                "{err}"
            );
            config.scene.obstacle = vec![rock(0.1)];
            let c = stroke(&config).unwrap().least_obstacle_clearance.unwrap();
            let radius = config.body_radius_m();
            assert!((c.metres - (0.1 - 0.01 - radius)).abs() < 2e-3, "{c:?}");
            assert_eq!((c.part.as_str(), c.obstacle.as_str()), (format!("link {joints}").as_str(), "rock"));
            // Closer than the clearance asked for, and not touching: refused too.
            config.scene.clearance_m = 0.1;
            let err = stroke(&config).unwrap_err().to_string();
            assert!(err.contains("would come within") && err.contains("scene.clearance_m = 0.1 m"), "{err}");
        }
    }
    /// A rock beside a middle link, 5 mm from the least-bending stroke's body: with the
    /// IK's barrier off the stroke comes closer than the clearance and is refused; with it
    /// on (the default) the redundancy bends the body away and the stroke keeps the
    /// clearance, the tip on the same path. Off the default too (ten joints).
    #[test]
    fn the_redundancy_keeps_a_middle_link_clear_of_a_rock_the_least_bending_path_passes_too_close() {
        use cdhrm_shared::scene::Obstacle;
        for joints in [5, 10] {
            let mut config = arm(joints);
            config.scene.avoidance_weight = 0.0;
            let chain = Chain::new(&config.arm);
            let tip = chain.forward(&vec![0.0; chain.angle_count()]).position;
            let from = tip - Vector3::new(0.1 * tip.x, 0.0, 0.0);
            let seg = Segment::line(from, from + Vector3::new(0.0, 0.1 * tip.x, 0.0), true);
            let traj = time_scale(&[seg], &config.planner, config.clock.period_s());
            let plain = check(&traj, &config, &chain).unwrap();
            let frames = chain.frames(&plain.angles[plain.angles.len() / 2]);
            let middle = (frames.centre[joints / 2 - 1] + frames.centre[joints / 2]) * 0.5;
            let radius = 0.01;
            let out = config.body_radius_m() + 0.005 + radius;
            let rock = Obstacle::Sphere {
                name: "rock".into(),
                centre_m: (middle + Vector3::z() * out).into(),
                radius_m: radius,
            };
            config.scene.obstacle = vec![rock];
            let err = stroke(&config).unwrap_err().to_string();
            assert!(err.contains("would come within") && err.contains("obstacle 'rock'"), "N = {joints}: {err}");
            config.scene.avoidance_weight = cdhrm_shared::scene::SceneConfig::default().avoidance_weight;
            let c = stroke(&config).unwrap().least_obstacle_clearance.unwrap();
            assert!(c.metres >= config.scene.clearance_m, "N = {joints}: {c:?}");
        }
    }
    /// A bulkhead across the arm with a hole it passes through: a wide hole is kept
    /// clear (its least clearance reported, to the plate), a hole little wider than the
    /// body is refused naming the plate. Off the default too (ten joints).
    #[test]
    fn a_hole_in_a_plate_is_passed_through_when_wide_and_refused_when_tight() {
        use cdhrm_shared::scene::Obstacle;
        for joints in [5, 10] {
            let mut config = arm(joints);
            let reach = Chain::new(&config.arm).straight_length();
            let plate = |hole: f64| Obstacle::Plate {
                name: "bulkhead".into(),
                centre_m: [0.4 * reach, 0.0, 0.0],
                normal_m: [1.0, 0.0, 0.0],
                hole_radius_m: hole,
                outer_radius_m: reach,
                thickness_m: 0.01,
            };
            // The stroke starts 10 % in from the straight arm's reach: the arm bows out
            // by about a sixth of its length on the way (0.11 m at N = 5).
            let wide = 0.3 * reach;
            config.scene.obstacle = vec![plate(wide)];
            let c = stroke(&config).unwrap().least_obstacle_clearance.unwrap();
            assert_eq!(c.obstacle, "bulkhead");
            assert!(
                c.metres > config.scene.clearance_m && c.metres < wide - config.body_radius_m(),
                "N = {joints}: {c:?}"
            );
            config.scene.obstacle = vec![plate(config.body_radius_m() + 0.005)];
            let err = stroke(&config).unwrap_err().to_string();
            assert!(err.contains("obstacle 'bulkhead'") && err.contains("scene.clearance_m"), "N = {joints}: {err}");
        }
    }
}
