//! `cdhrm-bench clutter`: follow-the-leader through generated clutter, a benchmark no one
//! tunes to. Each scene is drawn from a seed for an arm of N joints (the prototype's
//! geometry): a bent pipe (one or two bends), plates with holes across a bent path, or a
//! slalom between posts; the tip's path, its bends' radii and turns, the bores, holes and
//! gaps all random within stated ranges. Each runs in lockstep through the launcher, the
//! real processes, twice:
//!
//! * on the insertion stage, the `follow` task: success (exit 0, no contact), the shape
//!   deviation (mean and max, % of the arm's length), the true body's least clearance and
//!   the solver's time per tick;
//! * on a fixed base (no stage), reaching the same clutter where the stage would have
//!   brought it (the scene moved back by the insertion), the tip along the same path
//!   through the planner's IK with its obstacle barrier: success, or the refusal before
//!   anything moved (no run log written).
//!
//! JSON of every case, and a markdown table per scene kind and N beside it.

use crate::error::{context, ToolError};
use cdhrm_kinematics::follow::{FollowTheLeader, LeaderPath};
use cdhrm_kinematics::Chain;
use cdhrm_shared::scene::Obstacle;
use cdhrm_shared::Config;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    Pipe,
    Plates,
    Slalom,
}

impl SceneKind {
    pub const ALL: [SceneKind; 3] = [SceneKind::Pipe, SceneKind::Plates, SceneKind::Slalom];

    fn name(self) -> &'static str {
        match self {
            SceneKind::Pipe => "bent pipe",
            SceneKind::Plates => "plate openings",
            SceneKind::Slalom => "post slalom",
        }
    }
}

/// The insertion's peak speed in every scene, m/s.
const SPEED_M_S: f64 = 0.05;
/// The stage's travel in every scene, m.
const TRAVEL_M: f64 = 0.9;

/// One generated scene: its tip path (for the stage) and its obstacles (world frame).
#[derive(Debug, Clone, Serialize)]
pub struct Scene {
    pub kind: SceneKind,
    pub joints: usize,
    pub seed: u64,
    pub path_m: Vec<[f64; 3]>,
    pub bend_radius_m: f64,
    pub obstacles: Vec<Obstacle>,
}

/// A unit direction turned `turn` off `from`, toward the azimuth `azimuth` about it.
fn turned(from: &Vector3<f64>, turn: f64, azimuth: f64) -> Vector3<f64> {
    let side = from.cross(&if from.x.abs() < 0.9 { Vector3::x() } else { Vector3::z() }).normalize();
    let axis = Rotation3::from_axis_angle(&Unit::new_normalize(*from), azimuth) * side;
    Rotation3::from_axis_angle(&Unit::new_normalize(axis), turn) * from
}

/// The path's corners from the straight tip: on along x `lead_m`, then each (turn,
/// azimuth, length) in turn.
fn corners(length: f64, lead_m: f64, legs: &[(f64, f64, f64)]) -> Vec<[f64; 3]> {
    let mut at = Vector3::new(length + lead_m, 0.0, 0.0);
    let mut heading = Vector3::x();
    let mut points = vec![at.into()];
    for &(turn, azimuth, leg) in legs {
        heading = turned(&heading, turn, azimuth);
        at += heading * leg;
        points.push(at.into());
    }
    points
}

/// Every `step_m` of `path` from arc length `from` on (its last point always), as a polyline.
fn sampled(path: &LeaderPath, from: f64, step_m: f64) -> Vec<[f64; 3]> {
    let mut points = Vec::new();
    let mut s = from;
    while s < path.length() {
        points.push(path.at(s).into());
        s += step_m;
    }
    points.push(path.at(path.length()).into());
    points
}

/// The scene of `kind` for an arm of `joints`, from `seed`.
pub fn scene(kind: SceneKind, joints: usize, seed: u64) -> Result<Scene, ToolError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((joints as u64) << 32) ^ ((kind as u64) << 48));
    let mut config = Config::default();
    config.arm = config.arm.with_joints(joints);
    let length = config.arm.straight_length();
    let body = config.body_radius_m();
    let radius = rng.random_range(0.40..0.55);
    let lead = rng.random_range(0.28..0.36);
    let deg = f64::to_radians;
    let legs: Vec<(f64, f64, f64)> = match kind {
        // One bend of 15-30° toward any side, or two of 12-22°. The path past the lead-in
        // is at most 0.53 m: the base's first joint must not leave the lead-in before the
        // tip is through (the prototype is 0.65 m long), and a pipe's last piece after
        // its bend at least 0.1 m (a square mouth).
        SceneKind::Pipe | SceneKind::Plates => {
            let tau = std::f64::consts::TAU;
            if rng.random_bool(0.5) {
                let first =
                    (deg(rng.random_range(12.0..22.0)), rng.random_range(0.0..tau), rng.random_range(0.22..0.28));
                vec![
                    first,
                    (deg(rng.random_range(12.0..22.0)), rng.random_range(0.0..tau), rng.random_range(0.20..0.25)),
                ]
            } else {
                vec![(deg(rng.random_range(15.0..30.0)), rng.random_range(0.0..tau), rng.random_range(0.30..0.45))]
            }
        }
        // A weave in one plane: out by θ, back across by 2θ, on.
        SceneKind::Slalom => {
            let (turn, azimuth) = (deg(rng.random_range(12.0..18.0)), rng.random_range(0.0..std::f64::consts::TAU));
            vec![(turn, azimuth, rng.random_range(0.26..0.32)), (2.0 * turn, azimuth + std::f64::consts::PI, 0.22)]
        }
    };
    let path_m = corners(length, lead, &legs);
    let path = LeaderPath::new(length, &path_m, radius).map_err(context(format!("{kind:?} N{joints} seed {seed}")))?;
    let mut obstacles = Vec::new();
    match kind {
        SceneKind::Pipe => {
            let bore = body + rng.random_range(0.020..0.035);
            let mouth = length + rng.random_range(0.05..0.12);
            let axis = path.bore_axis(mouth, 0.02);
            obstacles.push(Obstacle::Pipe { name: "pipe".into(), path_m: axis, bore_radius_m: bore, wall_m: 0.005 });
        }
        SceneKind::Plates => {
            let plates = rng.random_range(2..=4);
            let (first, last) = (length + 0.08, path.length() - 0.02);
            for k in 0..plates {
                let s = first + (last - first) * (k as f64 + rng.random_range(0.2..0.8)) / plates as f64;
                let (centre, ahead) = (path.at(s), path.at((s + 1e-3).min(path.length())));
                let hole = body + rng.random_range(0.022..0.035);
                obstacles.push(Obstacle::Plate {
                    name: format!("plate {}", k + 1),
                    centre_m: centre.into(),
                    normal_m: (ahead - centre).normalize().into(),
                    hole_radius_m: hole,
                    outer_radius_m: hole + 0.1,
                    thickness_m: rng.random_range(0.005..0.010),
                });
            }
        }
        SceneKind::Slalom => {
            // A post on the inside of each bend, its axis across the weave's plane.
            let normal = {
                let (a, b) = (Vector3::from(path_m[1]) - Vector3::from(path_m[0]), Vector3::x());
                b.cross(&a).normalize()
            };
            for (k, corner) in path_m.iter().enumerate().take(2) {
                let c = Vector3::from(*corner);
                let nearest = (0..=2000)
                    .map(|j| path.at(path.length() * j as f64 / 2000.0))
                    .min_by(|p, q| (p - c).norm().total_cmp(&(q - c).norm()))
                    .unwrap_or(c);
                // The bend's inside is the corner's side of the rounded path.
                let inward = (c - nearest).normalize();
                let post = rng.random_range(0.010..0.015);
                let gap = rng.random_range(0.018..0.030);
                let at = nearest + inward * (body + gap + post);
                obstacles.push(Obstacle::Capsule {
                    name: format!("post {}", k + 1),
                    from_m: (at - normal * 0.2).into(),
                    to_m: (at + normal * 0.2).into(),
                    radius_m: post,
                });
            }
        }
    }
    Ok(Scene { kind, joints, seed, path_m, bend_radius_m: radius, obstacles })
}

/// What one case measured.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub kind: SceneKind,
    pub joints: usize,
    pub seed: u64,
    /// "follow" (on the stage) or "fixed" (a fixed base).
    pub base: &'static str,
    pub exit_code: Option<i32>,
    /// The refusal or error line when it did not finish; whether a run log was written
    /// (a refusal before motion writes none).
    pub error: Option<String>,
    pub started: bool,
    pub shape_deviation_mean_percent: Option<f64>,
    pub shape_deviation_max_percent: Option<f64>,
    pub least_clearance_m: Option<f64>,
    pub contact: Option<String>,
    /// The solver's time per converted tick, s: median and largest.
    pub solve_p50_s: Option<f64>,
    pub solve_max_s: Option<f64>,
    pub insertion_m: Option<f64>,
}

impl CaseResult {
    pub fn succeeded(&self) -> bool {
        self.exit_code == Some(0) && self.contact.is_none()
    }
}

fn run_dir_id(scene: &Scene, base: &str) -> String {
    format!("{:?}-n{}-s{}-{base}", scene.kind, scene.joints, scene.seed).to_lowercase()
}

/// The config of a case: the scene's obstacles and, on the stage, its path.
fn case_config(scene: &Scene, follow: bool) -> Result<(Config, f64), ToolError> {
    let mut config = Config::default();
    config.arm = config.arm.with_joints(scene.joints);
    config.insertion.path_m = scene.path_m.clone();
    config.insertion.bend_radius_m = scene.bend_radius_m;
    config.insertion.speed_m_s = SPEED_M_S;
    config.insertion.travel_m = TRAVEL_M;
    let chain = Chain::new(&config.arm);
    let insertion = FollowTheLeader::of_config(chain, &config)
        .and_then(|f| f.full_insertion_m())
        .map_err(context(run_dir_id(scene, "follow")))?;
    config.scene.obstacle = scene.obstacles.clone();
    config.insertion.present = follow;
    if !follow {
        // The clutter where the stage would have brought it: moved back by the insertion.
        let back = |p: [f64; 3]| [p[0] - insertion, p[1], p[2]];
        for o in &mut config.scene.obstacle {
            match o {
                Obstacle::Sphere { centre_m, .. } => *centre_m = back(*centre_m),
                Obstacle::Capsule { from_m, to_m, .. } => (*from_m, *to_m) = (back(*from_m), back(*to_m)),
                Obstacle::Box { min_m, max_m, .. } => (*min_m, *max_m) = (back(*min_m), back(*max_m)),
                Obstacle::Plate { centre_m, .. } => *centre_m = back(*centre_m),
                Obstacle::Pipe { path_m, .. } => path_m.iter_mut().for_each(|p| *p = back(*p)),
            }
        }
    }
    Ok((config, insertion))
}

/// The fixed base's task: the tip along the same path relative to the clutter (moved
/// back by the insertion), from where it starts on the straight arm's axis, every 20 mm.
fn fixed_base_waypoints(scene: &Scene, insertion: f64) -> Result<String, ToolError> {
    let mut config = Config::default();
    config.arm = config.arm.with_joints(scene.joints);
    let length = config.arm.straight_length();
    let path = LeaderPath::new(length, &scene.path_m, scene.bend_radius_m).map_err(context("the path"))?;
    let mut csv = String::from("x,y,z,tool_down\n");
    for p in sampled(&path, length, 0.02) {
        let _ = writeln!(csv, "{},{},{},0", p[0] - insertion, p[1], p[2]);
    }
    Ok(csv)
}

/// Run one case through the launcher in lockstep.
pub fn run_case(bin_dir: &Path, work: &Path, scene: &Scene, follow: bool) -> Result<CaseResult, ToolError> {
    let base = if follow { "follow" } else { "fixed" };
    let id = run_dir_id(scene, base);
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let (config, insertion) = case_config(scene, follow)?;
    let config_file = work.join(format!("{id}.toml"));
    std::fs::write(&config_file, config.to_toml_string())?;
    let mut args: Vec<String> = vec!["--config".into(), config_file.display().to_string()];
    if follow {
        args.extend(["--task".into(), "follow".into()]);
    } else {
        let file = work.join(format!("{id}.csv"));
        std::fs::write(&file, fixed_base_waypoints(scene, insertion)?)?;
        args.extend(["--waypoints".into(), file.display().to_string()]);
    }
    let run_dir = work.join(&id);
    let _ = std::fs::remove_dir_all(&run_dir);
    let out = Command::new(bin_dir.join("cdhrm-launch"))
        .args(["--bin-dir", &bin_dir.display().to_string(), "--runs-dir", &work.display().to_string(), "--run-id", &id])
        .args(["--domain", &format!("clutter-{id}-{}", std::process::id()), "--lockstep"])
        .args(&args)
        .output()
        .map_err(context("cdhrm-launch"))?;
    let started = run_dir.join("log.bin").exists();
    let (mut solve, mut solve_max) = (Vec::new(), 0u64);
    if started {
        cdhrm_runlog::run::for_each_in_run(&run_dir, |r| {
            if let crate::log::Record::Cable { solve_ns, .. } = r {
                solve.push(solve_ns);
                solve_max = solve_max.max(solve_ns);
            }
        })
        .map_err(context(run_dir.display()))?;
    }
    solve.sort_unstable();
    let summary = cdhrm_report::read_summary(&run_dir).ok();
    crate::sweep::prune_bulk(&run_dir);
    let error = (!out.status.success()).then(|| {
        let text = String::from_utf8_lossy(&out.stderr);
        text.lines().rfind(|l| l.contains("refused") || l.contains("ERROR")).unwrap_or("").to_string()
    });
    let follow_summary = summary.as_ref().and_then(|s| s.follow.clone());
    Ok(CaseResult {
        kind: scene.kind,
        joints: scene.joints,
        seed: scene.seed,
        base,
        exit_code: out.status.code(),
        error,
        started,
        shape_deviation_mean_percent: follow_summary.as_ref().map(|f| f.shape_deviation_mean_percent),
        shape_deviation_max_percent: follow_summary.as_ref().map(|f| f.shape_deviation_max_percent),
        least_clearance_m: summary.as_ref().and_then(|s| s.obstacle_clearance.as_ref().map(|c| c.metres)),
        contact: summary.as_ref().and_then(|s| s.safe_stop.as_ref().map(|c| c.detail.clone())),
        solve_p50_s: (!solve.is_empty()).then(|| solve[solve.len() / 2] as f64 * 1e-9),
        solve_max_s: (!solve.is_empty()).then_some(solve_max as f64 * 1e-9),
        insertion_m: follow.then_some(insertion),
    })
}

/// The table: per scene kind and N, on the stage and on a fixed base.
pub fn markdown(results: &[CaseResult]) -> String {
    let mut md = String::from(
        "| scene | N | paths | follow-the-leader: success | shape deviation mean / max (% of length) | least clearance | solve per tick p50 / max | fixed base: success | refused before motion |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut groups: Vec<(SceneKind, usize)> = results.iter().map(|r| (r.kind, r.joints)).collect();
    groups.sort_by_key(|(k, n)| (*k as u8, *n));
    groups.dedup();
    for (kind, n) in groups {
        let of = |base: &'static str| -> Vec<&CaseResult> {
            results.iter().filter(|r| r.kind == kind && r.joints == n && r.base == base).collect()
        };
        let (follow, fixed) = (of("follow"), of("fixed"));
        let ok = follow.iter().filter(|r| r.succeeded()).count();
        let fold = |v: Vec<f64>, f: fn(f64, f64) -> f64, init: f64| v.into_iter().fold(init, f);
        let mean = follow.iter().filter_map(|r| r.shape_deviation_mean_percent).sum::<f64>()
            / follow.iter().filter(|r| r.shape_deviation_mean_percent.is_some()).count().max(1) as f64;
        let max = fold(follow.iter().filter_map(|r| r.shape_deviation_max_percent).collect(), f64::max, 0.0);
        let clearance = fold(follow.iter().filter_map(|r| r.least_clearance_m).collect(), f64::min, f64::INFINITY);
        let p50 = fold(follow.iter().filter_map(|r| r.solve_p50_s).collect(), f64::max, 0.0);
        let smax = fold(follow.iter().filter_map(|r| r.solve_max_s).collect(), f64::max, 0.0);
        let fixed_ok = fixed.iter().filter(|r| r.succeeded()).count();
        let before = fixed.iter().filter(|r| !r.succeeded() && !r.started).count();
        let _ = writeln!(
            md,
            "| {} | {n} | {} | {ok} / {} | {mean:.4} / {max:.4} | {:.1} mm | {:.1} / {:.0} µs | {fixed_ok} / {} | {before} of {} |",
            kind.name(),
            follow.len(),
            follow.len(),
            clearance * 1e3,
            p50 * 1e6,
            smax * 1e6,
            fixed.len(),
            fixed.len() - fixed_ok,
        );
    }
    md
}

/// `paths` scenes per N of `joints`, the kinds in turn, seeds from `seed`; each on the
/// stage and on a fixed base. Writes `json` and the markdown beside it.
pub fn clutter(
    bin_dir: &Path,
    joints: &[usize],
    paths: usize,
    seed: u64,
    json: &PathBuf,
) -> Result<Vec<CaseResult>, ToolError> {
    let work = json.with_extension("runs");
    let scenes: Vec<Scene> = joints
        .iter()
        .flat_map(|&n| (0..paths).map(move |k| (n, k)))
        .map(|(n, k)| scene(SceneKind::ALL[k % 3], n, seed + k as u64))
        .collect::<Result<_, _>>()?;
    let mut steps = cdhrm_launcher::progress::Steps::new("clutter case", 2 * scenes.len());
    let mut results = Vec::new();
    for s in &scenes {
        for follow in [true, false] {
            steps.begin(&format!(
                "{:?} N{} seed {} {}",
                s.kind,
                s.joints,
                s.seed,
                if follow { "follow" } else { "fixed" }
            ));
            let r = run_case(bin_dir, &work, s, follow)?;
            steps.end(&format!(
                "exit {:?}{}",
                r.exit_code,
                r.shape_deviation_max_percent.map_or(String::new(), |m| format!(", max deviation {m:.4} %"))
            ));
            results.push(r);
        }
    }
    steps.finish();
    let md = markdown(&results);
    std::fs::write(json, serde_json::to_string_pretty(&results)?).map_err(context(json.display()))?;
    std::fs::write(json.with_extension("md"), &md)?;
    print!("{md}");
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kind's scene is valid, the same for the same seed, and followable: the
    /// stage's insertion fits its travel and every posture is within the joints' limits.
    #[test]
    fn generated_scenes_are_valid_followable_and_seeded() {
        for kind in SceneKind::ALL {
            for joints in [5, 10, 16] {
                for seed in 0..3 {
                    let s = scene(kind, joints, seed).unwrap();
                    let again = scene(kind, joints, seed).unwrap();
                    assert_eq!(s.path_m, again.path_m, "seeded");
                    let (config, insertion) = case_config(&s, true).unwrap();
                    let config = config.validated().unwrap_or_else(|e| panic!("{kind:?} N{joints} seed {seed}: {e}"));
                    assert!(insertion > 0.3 && insertion < TRAVEL_M, "{kind:?} N{joints} seed {seed}: {insertion}");
                    let chain = Chain::new(&config.arm);
                    let f = cdhrm_planner::follow::follow_trajectory(&config, &chain)
                        .unwrap_or_else(|e| panic!("{kind:?} N{joints} seed {seed}: {e}"));
                    assert!(!f.angles.is_empty());
                    let (fixed, _) = case_config(&s, false).unwrap();
                    fixed.validated().unwrap_or_else(|e| panic!("{kind:?} N{joints} seed {seed} fixed: {e}"));
                }
            }
        }
    }
}
