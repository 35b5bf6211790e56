//! `[scene]`: the obstacles around the arm (`[[scene.obstacle]]`), the clearance the
//! planner keeps its body from them, and how thick that body is. Each obstacle's signed
//! distance at a point is here, so that the config can refuse an obstacle that encloses
//! the base; the body's distance to it (segments, gradients) is the kinematics crate's.

use crate::config::FieldError;
use serde::{Deserialize, Serialize};

/// `[scene]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// The least distance every part of the body keeps from every obstacle, m (beyond
    /// its own radius): what the planner refuses a trajectory for coming closer than.
    pub clearance_m: f64,
    /// How far each plate reaches beyond its holes' circle, m: the body is capsules of
    /// `arm.tube_radius_m` plus this about the links' axes (an assumption of the drawing:
    /// a plate needs material outside its holes).
    pub plate_rim_m: f64,
    /// How hard the IK spends the arm's redundancy keeping clear: the weight of its
    /// obstacle barrier against least bending (0: not at all, the planner only checks).
    pub avoidance_weight: f64,
    /// How far beyond `clearance_m` the barrier reaches, m: a part farther from every
    /// obstacle is left to least bending.
    pub avoidance_reach_m: f64,
    pub obstacle: Vec<Obstacle>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            clearance_m: 0.01,
            plate_rim_m: 0.005,
            avoidance_weight: 300.0,
            avoidance_reach_m: 0.03,
            obstacle: Vec::new(),
        }
    }
}

/// One obstacle, in the base frame, m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Obstacle {
    Sphere {
        name: String,
        centre_m: [f64; 3],
        radius_m: f64,
    },
    /// Every point within `radius_m` of the segment from `from_m` to `to_m` (a post, a
    /// pipe's outside, a rod).
    Capsule {
        name: String,
        from_m: [f64; 3],
        to_m: [f64; 3],
        radius_m: f64,
    },
    /// An axis-aligned box between its corners.
    Box {
        name: String,
        min_m: [f64; 3],
        max_m: [f64; 3],
    },
    /// An opening: a flat round plate of `thickness_m` across the axis `normal_m`
    /// through `centre_m`, out to `outer_radius_m`, with a round hole of
    /// `hole_radius_m` about that axis for the arm to pass through.
    Plate {
        name: String,
        centre_m: [f64; 3],
        normal_m: [f64; 3],
        hole_radius_m: f64,
        outer_radius_m: f64,
        thickness_m: f64,
    },
    /// A pipe, open at both ends: its wall is every point between `bore_radius_m` and
    /// `bore_radius_m + wall_m` from the polyline `path_m` (its axis, with its bends),
    /// between the planes across its first and its last point.
    Pipe {
        name: String,
        path_m: Vec<[f64; 3]>,
        bore_radius_m: f64,
        wall_m: f64,
    },
}

impl Obstacle {
    pub fn name(&self) -> &str {
        match self {
            Obstacle::Sphere { name, .. }
            | Obstacle::Capsule { name, .. }
            | Obstacle::Box { name, .. }
            | Obstacle::Plate { name, .. }
            | Obstacle::Pipe { name, .. } => name,
        }
    }

    /// An opening (a plate's hole, a pipe's bore): not convex, so that along a segment
    /// its distance may have several minima.
    pub fn is_opening(&self) -> bool {
        matches!(self, Obstacle::Plate { .. } | Obstacle::Pipe { .. })
    }

    /// Its signed distance at `p`, m: positive outside, negative inside. Exact for the
    /// convex shapes (along a segment they have one minimum) and for a plate (a
    /// rectangle's distance turned about its axis); for a pipe, exact along its length,
    /// and beyond an open end exact to that end's face (the ring across the axis there)
    /// where its first and last pieces are straight.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        match self {
            Obstacle::Sphere { centre_m, radius_m, .. } => norm(sub(p, *centre_m)) - radius_m,
            Obstacle::Capsule { from_m, to_m, radius_m, .. } => {
                let (ab, ap) = (sub(*to_m, *from_m), sub(p, *from_m));
                let length2 = dot(ab, ab);
                let t = if length2 > 0.0 { (dot(ap, ab) / length2).clamp(0.0, 1.0) } else { 0.0 };
                norm(sub(ap, scale(ab, t))) - radius_m
            }
            Obstacle::Box { min_m, max_m, .. } => {
                // Distance to the box outside it; minus the distance to the nearest face
                // inside it.
                let centre = scale(add(*min_m, *max_m), 0.5);
                let half = scale(sub(*max_m, *min_m), 0.5);
                let q: [f64; 3] = std::array::from_fn(|k| (p[k] - centre[k]).abs() - half[k]);
                let outside = norm(q.map(|v| v.max(0.0)));
                let inside = q[0].max(q[1]).max(q[2]).min(0.0);
                outside + inside
            }
            Obstacle::Plate { centre_m, normal_m, hole_radius_m, outer_radius_m, thickness_m, .. } => {
                let n = scale(*normal_m, 1.0 / norm(*normal_m));
                let rel = sub(p, *centre_m);
                let along = dot(rel, n);
                let across = norm(sub(rel, scale(n, along)));
                // The plate's section: the rectangle hole..outer across, ±thickness/2 along.
                let middle = 0.5 * (hole_radius_m + outer_radius_m);
                let q =
                    [(across - middle).abs() - 0.5 * (outer_radius_m - hole_radius_m), along.abs() - 0.5 * thickness_m];
                norm([q[0].max(0.0), q[1].max(0.0), 0.0]) + q[0].max(q[1]).min(0.0)
            }
            Obstacle::Pipe { path_m, bore_radius_m, wall_m, .. } => {
                let (bore, outer) = (*bore_radius_m, bore_radius_m + wall_m);
                // The wall about the polyline `axis` (its bends rounded on the outside).
                let wall_about = |axis: &[[f64; 3]]| {
                    let from_axis = axis
                        .windows(2)
                        .map(|w| {
                            let (ab, ap) = (sub(w[1], w[0]), sub(p, w[0]));
                            let t = (dot(ap, ab) / dot(ab, ab)).clamp(0.0, 1.0);
                            norm(sub(ap, scale(ab, t)))
                        })
                        .fold(f64::INFINITY, f64::min);
                    (from_axis - outer).max(bore - from_axis)
                };
                // Open ends: the wall stops at the planes across the first and last point.
                let last = path_m.len() - 1;
                let unit = |v: [f64; 3]| scale(v, 1.0 / norm(v));
                let (first_axis, last_axis) =
                    (unit(sub(path_m[1], path_m[0])), unit(sub(path_m[last], path_m[last - 1])));
                let before_start = -dot(sub(p, path_m[0]), first_axis);
                let past_end = dot(sub(p, path_m[last]), last_axis);
                if before_start <= 0.0 && past_end <= 0.0 {
                    // Inside the wall, the end faces bound the depth too.
                    return wall_about(path_m).max(before_start).max(past_end);
                }
                // Beyond an open end the nearest of its piece is the end's face, a ring
                // across the axis there: `along` in front of its plane, off its band of
                // radii by `off` (a point on the axis before the mouth is the mouth's
                // radius off, not the plane's distance). The other pieces count by their
                // own wall, at least as far as the plane.
                let ring = |end: [f64; 3], axis: [f64; 3], along: f64| {
                    let rel = sub(p, end);
                    let radial = norm(sub(rel, scale(axis, dot(rel, axis))));
                    let off = (bore - radial).max(radial - outer).max(0.0);
                    along.hypot(off)
                };
                let mut distance = f64::INFINITY;
                // The rest of the pipe, past the end piece, is at least `ahead + piece −
                // outer·tan(θ/2)` away: its wall reaches back along the end piece at most
                // outer·tan(θ/2) from their joint (θ their turn). The wall about the
                // rest's polyline alone is not enough: its first point is rounded into
                // the end piece's bore, nearer than any of the pipe there.
                let rest_beyond = |end: usize, joint: usize, next: Option<usize>, ahead: f64| {
                    let piece = norm(sub(path_m[joint], path_m[end]));
                    let half_turn_tan = next.map_or(0.0, |n| {
                        let c = dot(unit(sub(path_m[joint], path_m[end])), unit(sub(path_m[n], path_m[joint])));
                        ((1.0 - c) / (1.0 + c).max(1e-12)).sqrt()
                    });
                    (ahead + piece - outer * half_turn_tan).max(ahead)
                };
                if before_start > 0.0 {
                    let next = (last >= 2).then_some(2);
                    let rest = wall_about(&path_m[1..]).max(rest_beyond(0, 1, next, before_start));
                    distance = distance.min(ring(path_m[0], first_axis, before_start)).min(rest);
                }
                if past_end > 0.0 {
                    let next = last.checked_sub(2);
                    let rest = wall_about(&path_m[..last]).max(rest_beyond(last, last - 1, next, past_end));
                    distance = distance.min(ring(path_m[last], last_axis, past_end)).min(rest);
                }
                distance
            }
        }
    }
}

impl SceneConfig {
    /// Every bad field: a radius not above 0, a box inside out, a point not finite, a
    /// name empty or twice, and an obstacle the base stands in (within the body's radius
    /// of the base's centre, `body_radius_m`).
    pub fn problems(&self, body_radius_m: f64, errors: &mut Vec<FieldError>) {
        for (field, value) in [
            ("scene.clearance_m", self.clearance_m),
            ("scene.plate_rim_m", self.plate_rim_m),
            ("scene.avoidance_weight", self.avoidance_weight),
        ] {
            if !value.is_finite() || value < 0.0 {
                errors.push(FieldError::new(field, value, "must be finite and >= 0"));
            }
        }
        if !self.avoidance_reach_m.is_finite() || self.avoidance_reach_m <= 0.0 {
            errors.push(FieldError::new("scene.avoidance_reach_m", self.avoidance_reach_m, "must be finite and > 0"));
        }
        obstacle_problems("scene.obstacle", &self.obstacle, &[], body_radius_m, errors);
    }
}

/// Every bad field of the obstacles under `prefix` (`scene.obstacle`, `plant.obstacle`):
/// a radius not above 0, a box inside out, a point not finite, a name empty, twice, or
/// one of `taken` (another list's), and an obstacle the base stands in.
pub fn obstacle_problems(
    prefix: &str,
    obstacles: &[Obstacle],
    taken: &[Obstacle],
    body_radius_m: f64,
    errors: &mut Vec<FieldError>,
) {
    for (i, o) in obstacles.iter().enumerate() {
        let field = |name: &str| format!("{prefix}[{i}].{name}");
        let before = errors.len();
        if o.name().trim().is_empty() {
            errors.push(FieldError::new(field("name"), "\"\"", "must name the obstacle"));
        } else if obstacles[..i].iter().chain(taken).any(|p| p.name() == o.name()) {
            errors.push(FieldError::new(field("name"), o.name(), "is already another obstacle's name"));
        }
        let (points, radius): (Vec<(String, [f64; 3])>, Option<f64>) = match o {
            Obstacle::Sphere { centre_m, radius_m, .. } => (vec![("centre_m".into(), *centre_m)], Some(*radius_m)),
            Obstacle::Capsule { from_m, to_m, radius_m, .. } => {
                (vec![("from_m".into(), *from_m), ("to_m".into(), *to_m)], Some(*radius_m))
            }
            Obstacle::Box { min_m, max_m, .. } => (vec![("min_m".into(), *min_m), ("max_m".into(), *max_m)], None),
            Obstacle::Plate { centre_m, normal_m, .. } => {
                (vec![("centre_m".into(), *centre_m), ("normal_m".into(), *normal_m)], None)
            }
            Obstacle::Pipe { path_m, .. } => {
                (path_m.iter().enumerate().map(|(k, p)| (format!("path_m[{k}]"), *p)).collect(), None)
            }
        };
        for (name, p) in &points {
            for (axis, x) in ["x", "y", "z"].iter().zip(p) {
                if !x.is_finite() {
                    errors.push(FieldError::new(format!("{}.{axis}", field(name)), x, "must be finite"));
                }
            }
        }
        if let Some(r) = radius.filter(|r| !r.is_finite() || *r <= 0.0) {
            errors.push(FieldError::new(field("radius_m"), r, "must be finite and > 0"));
        }
        if let Obstacle::Box { min_m, max_m, .. } = o {
            for (k, axis) in ["x", "y", "z"].iter().enumerate() {
                if min_m[k] >= max_m[k] {
                    let problem = format!("must be above {prefix}[{i}].min_m.{axis} = {}", min_m[k]);
                    errors.push(FieldError::new(format!("{}.{axis}", field("max_m")), max_m[k], problem));
                }
            }
        }
        opening_problems(o, &field, body_radius_m, errors);
        // (Only of a shape whose fields are good: a pipe of one point has no distance.)
        let gap = || o.signed_distance([0.0; 3]) - body_radius_m;
        if errors.len() == before && gap() < 0.0 {
            errors.push(FieldError::new(
                field("kind"),
                format!("{} '{}'", kind(o), o.name()),
                format!(
                    "reaches the arm's base: the base's centre is {:.1} mm from it, inside the body's {:.1} mm radius",
                    (gap() + body_radius_m) * 1e3,
                    body_radius_m * 1e3
                ),
            ));
        }
    }
}

/// Part `part` of the body: 0 the base's plate to joint 1, k the k-th link (1-based).
pub fn part_name(part: usize) -> String {
    match part {
        0 => "the base's plate".to_string(),
        k => format!("link {k}"),
    }
}

/// What a contact of `part` with obstacle `obstacle` of `world` (`Config::world_obstacles`)
/// is: "link 4 with obstacle 'post'".
pub fn contact_text(part: usize, obstacle: usize, world: &[Obstacle]) -> String {
    match world.get(obstacle) {
        Some(o) => format!("{} with obstacle '{}'", part_name(part), o.name()),
        None => format!("{} with obstacle #{obstacle} (not in this config)", part_name(part)),
    }
}

/// An opening's own bad fields: a plate's axis of no length, its sizes not above 0 or
/// its rim inside its hole, a pipe of fewer than two points or with two the same, and a
/// hole or bore the body could not pass through (no wider than the body's radius).
fn opening_problems(o: &Obstacle, field: &dyn Fn(&str) -> String, body_radius_m: f64, errors: &mut Vec<FieldError>) {
    let positive = |name: &str, value: f64, errors: &mut Vec<FieldError>| {
        if !value.is_finite() || value <= 0.0 {
            errors.push(FieldError::new(field(name), value, "must be finite and > 0"));
        }
    };
    let passable = |name: &str, value: f64, errors: &mut Vec<FieldError>| {
        if value.is_finite() && value > 0.0 && value <= body_radius_m {
            let problem = format!(
                "must be wider than the body's {:.1} mm radius (arm.tube_radius_m + scene.plate_rim_m): the arm \
                 could not pass through",
                body_radius_m * 1e3
            );
            errors.push(FieldError::new(field(name), value, problem));
        }
    };
    match o {
        Obstacle::Plate { normal_m, hole_radius_m, outer_radius_m, thickness_m, .. } => {
            if normal_m.iter().all(|v| v.is_finite()) && norm(*normal_m) < 1e-12 {
                errors.push(FieldError::new(field("normal_m"), format!("{normal_m:?}"), "must not be of zero length"));
            }
            positive("hole_radius_m", *hole_radius_m, errors);
            positive("thickness_m", *thickness_m, errors);
            passable("hole_radius_m", *hole_radius_m, errors);
            if !outer_radius_m.is_finite() || outer_radius_m <= hole_radius_m {
                let problem = format!("must be above the hole's hole_radius_m = {hole_radius_m}");
                errors.push(FieldError::new(field("outer_radius_m"), outer_radius_m, problem));
            }
        }
        Obstacle::Pipe { path_m, bore_radius_m, wall_m, .. } => {
            if path_m.len() < 2 {
                errors.push(FieldError::new(
                    field("path_m"),
                    path_m.len(),
                    "must have at least 2 points (its two ends)",
                ));
            }
            for (k, w) in path_m.windows(2).enumerate() {
                if norm(sub(w[1], w[0])) < 1e-9 {
                    let problem = format!("must differ from path_m[{k}]: a pipe's axis has no zero-length piece");
                    errors.push(FieldError::new(field(&format!("path_m[{}]", k + 1)), format!("{:?}", w[1]), problem));
                }
            }
            // A mouth is square across its piece: a shorter end piece would let the next
            // piece's wall, rounded about their joint, reach into the mouth's bore.
            let outer = bore_radius_m + wall_m;
            let last = path_m.len().saturating_sub(1);
            for (k, piece) in [(1, path_m.get(..2)), (last, path_m.get(last.saturating_sub(1)..))] {
                if let Some([a, b]) = piece {
                    let length = norm(sub(*b, *a));
                    if length >= 1e-9 && length < outer {
                        let problem = format!(
                            "makes an end piece {length:.4} m long: at least the pipe's outer radius, {outer:.4} m"
                        );
                        errors.push(FieldError::new(field(&format!("path_m[{k}]")), format!("{b:?}"), problem));
                    }
                }
            }
            positive("bore_radius_m", *bore_radius_m, errors);
            positive("wall_m", *wall_m, errors);
            passable("bore_radius_m", *bore_radius_m, errors);
        }
        _ => {}
    }
}

fn kind(o: &Obstacle) -> &'static str {
    match o {
        Obstacle::Sphere { .. } => "sphere",
        Obstacle::Capsule { .. } => "capsule",
        Obstacle::Box { .. } => "box",
        Obstacle::Plate { .. } => "plate",
        Obstacle::Pipe { .. } => "pipe",
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|k| a[k] - b[k])
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|k| a[k] + b[k])
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|v| v * s)
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(name: &str, centre_m: [f64; 3], radius_m: f64) -> Obstacle {
        Obstacle::Sphere { name: name.into(), centre_m, radius_m }
    }

    #[test]
    fn each_shape_is_its_distance_outside_and_minus_its_depth_inside() {
        let s = sphere("s", [1.0, 0.0, 0.0], 0.5);
        assert!((s.signed_distance([2.0, 0.0, 0.0]) - 0.5).abs() < 1e-12);
        assert!((s.signed_distance([1.0, 0.0, 0.0]) + 0.5).abs() < 1e-12);
        let c = Obstacle::Capsule { name: "c".into(), from_m: [0.0, 0.0, 0.0], to_m: [0.0, 0.0, 1.0], radius_m: 0.1 };
        assert!((c.signed_distance([0.3, 0.0, 0.5]) - 0.2).abs() < 1e-12, "beside the axis");
        assert!((c.signed_distance([0.0, 0.0, 1.3]) - 0.2).abs() < 1e-12, "beyond an end");
        let b = Obstacle::Box { name: "b".into(), min_m: [0.0; 3], max_m: [1.0, 2.0, 3.0] };
        assert!((b.signed_distance([2.0, 3.0, 3.0]) - 2f64.sqrt()).abs() < 1e-12, "off an edge");
        assert!((b.signed_distance([0.5, 1.0, 1.0]) + 0.5).abs() < 1e-12, "inside: to the nearest face");
        assert!((b.signed_distance([0.5, 1.0, -0.25]) - 0.25).abs() < 1e-12, "below a face");
    }

    #[test]
    fn bad_obstacles_are_refused_naming_the_field_and_value() {
        let scene = SceneConfig {
            obstacle: vec![
                sphere("rock", [0.5, 0.0, 0.0], -0.1),
                sphere("rock", [0.5, f64::NAN, 0.0], 0.1),
                Obstacle::Box { name: " ".into(), min_m: [0.5, 0.0, 0.0], max_m: [0.4, 1.0, 1.0] },
                sphere("round the base", [0.0, 0.0, 0.0], 0.2),
                sphere("beside the base", [0.0, 0.1, 0.0], 0.07),
            ],
            ..SceneConfig::default()
        };
        let mut errors = Vec::new();
        scene.problems(0.0388, &mut errors);
        let named = |field: &str, value: &str| errors.iter().any(|e| e.field == field && e.value == value);
        assert!(named("scene.obstacle[0].radius_m", "-0.1"), "{errors:?}");
        assert!(named("scene.obstacle[1].name", "rock"), "{errors:?}");
        assert!(named("scene.obstacle[1].centre_m.y", "NaN"), "{errors:?}");
        assert!(named("scene.obstacle[2].name", "\"\""), "{errors:?}");
        assert!(named("scene.obstacle[2].max_m.x", "0.4"), "{errors:?}");
        assert!(named("scene.obstacle[3].kind", "sphere 'round the base'"), "{errors:?}");
        assert!(named("scene.obstacle[4].kind", "sphere 'beside the base'"), "a base 30 mm from it: {errors:?}");
        assert_eq!(errors.len(), 7, "{errors:?}");
        let fine = SceneConfig { obstacle: vec![sphere("rock", [0.5, 0.0, 0.0], 0.1)], ..SceneConfig::default() };
        let mut errors = Vec::new();
        fine.problems(0.0388, &mut errors);
        assert!(errors.is_empty(), "{errors:?}");
    }

    #[test]
    fn obstacles_read_from_the_config_by_kind_and_a_stray_field_is_refused() {
        let text = "[scene]\nclearance_m = 0.02\n[[scene.obstacle]]\nkind = \"capsule\"\nname = \"post\"\n\
                    from_m = [0.4, 0.1, -0.3]\nto_m = [0.4, 0.1, 0.3]\nradius_m = 0.02\n\
                    [[scene.obstacle]]\nkind = \"box\"\nname = \"wall\"\nmin_m = [0.7, -1, -1]\nmax_m = [0.8, 1, 1]\n";
        let config = crate::Config::from_toml_str(text, "test").unwrap();
        assert_eq!(config.scene.obstacle.len(), 2);
        assert_eq!(config.scene.obstacle[1].name(), "wall");
        let again = crate::Config::from_toml_str(&config.to_toml_string(), "again").unwrap();
        assert_eq!(again.scene, config.scene, "written back as read");
        for (bad, needle) in [
            (text.replace("radius_m = 0.02", "radius = 0.02"), "radius"),
            (text.replace("\"box\"", "\"cone\""), "cone"),
        ] {
            let err = crate::Config::from_toml_str(&bad, "test").unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
    }
    /// The plant's own obstacles are checked as the scene's, under their own field, and
    /// may not take a scene obstacle's name (a contact names its obstacle).
    #[test]
    fn the_plants_obstacles_are_refused_under_their_own_fields() {
        let mut config = crate::Config::default();
        config.scene.obstacle = vec![sphere("rock", [0.5, 0.2, 0.0], 0.05)];
        config.plant.obstacle = vec![sphere("rock", [0.5, -0.2, 0.0], 0.05), sphere("hidden", [0.5, 0.0, 0.0], 0.0)];
        let errors = config.problems();
        let named = |field: &str, value: &str| errors.iter().any(|e| e.field == field && e.value == value);
        assert!(named("plant.obstacle[0].name", "rock"), "{errors:?}");
        assert!(named("plant.obstacle[1].radius_m", "0"), "{errors:?}");
        assert_eq!(errors.len(), 2, "{errors:?}");
        assert_eq!(config.world_obstacles().len(), 3);
        assert_eq!(contact_text(4, 2, &config.world_obstacles()), "link 4 with obstacle 'hidden'");
        assert_eq!(
            contact_text(0, 9, &config.world_obstacles()),
            "the base's plate with obstacle #9 (not in this config)"
        );
    }
    /// A plate's hole or a pipe's bore the body could not pass through is refused naming
    /// the field and the body's radius, and so are the shapes' own impossibilities.
    #[test]
    fn an_opening_smaller_than_the_body_and_a_broken_opening_are_refused() {
        let plate = |hole: f64, outer: f64, normal: [f64; 3]| Obstacle::Plate {
            name: String::new(),
            centre_m: [0.3, 0.0, 0.0],
            normal_m: normal,
            hole_radius_m: hole,
            outer_radius_m: outer,
            thickness_m: 0.01,
        };
        let pipe = |path: Vec<[f64; 3]>, bore: f64| Obstacle::Pipe {
            name: String::new(),
            path_m: path,
            bore_radius_m: bore,
            wall_m: 0.005,
        };
        let scene = SceneConfig {
            obstacle: vec![
                plate(0.03, 0.2, [1.0, 0.0, 0.0]),
                plate(0.06, 0.05, [1.0, 0.0, 0.0]),
                plate(0.06, 0.2, [0.0, 0.0, 0.0]),
                pipe(vec![[0.3, 0.0, 0.0], [0.6, 0.0, 0.0]], 0.02),
                pipe(vec![[0.3, 0.0, 0.0]], 0.06),
                pipe(vec![[0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [0.6, 0.0, 0.0]], 0.06),
                plate(0.06, 0.2, [1.0, 0.0, 0.0]),
                pipe(vec![[0.3, 0.0, 0.0], [0.6, 0.0, 0.0], [0.6, 0.3, 0.0]], 0.06),
            ],
            ..SceneConfig::default()
        };
        let mut scene = scene;
        for (k, o) in scene.obstacle.iter_mut().enumerate() {
            if let Obstacle::Plate { name, .. } | Obstacle::Pipe { name, .. } = o {
                *name = format!("opening {k}");
            }
        }
        let mut errors = Vec::new();
        scene.problems(0.0388, &mut errors);
        let named = |field: &str, value: &str| errors.iter().any(|e| e.field == field && e.value == value);
        assert!(named("scene.obstacle[0].hole_radius_m", "0.03"), "{errors:?}");
        assert!(errors[0].to_string().contains("38.8 mm radius"), "{}", errors[0]);
        assert!(named("scene.obstacle[1].outer_radius_m", "0.05"), "{errors:?}");
        assert!(named("scene.obstacle[2].normal_m", "[0.0, 0.0, 0.0]"), "{errors:?}");
        assert!(named("scene.obstacle[3].bore_radius_m", "0.02"), "{errors:?}");
        assert!(named("scene.obstacle[4].path_m", "1"), "{errors:?}");
        assert!(named("scene.obstacle[5].path_m[1]", "[0.3, 0.0, 0.0]"), "{errors:?}");
        assert_eq!(errors.len(), 6, "the good plate and pipe pass: {errors:?}");
        // Through the good plate's hole on its axis: 60 mm from the rim; in its plane
        // beyond the rim, the distance to the rim's edge.
        let good = &scene.obstacle[6];
        assert!((good.signed_distance([0.3, 0.0, 0.0]) - 0.06).abs() < 1e-12);
        assert!((good.signed_distance([0.3, 0.25, 0.0]) - 0.05).abs() < 1e-12);
        assert!((good.signed_distance([0.3, 0.1, 0.0]) + 0.005).abs() < 1e-12, "inside the plate: its half-thickness");
        let bent = &scene.obstacle[7];
        assert!((bent.signed_distance([0.45, 0.0, 0.0]) - 0.06).abs() < 1e-12, "on the axis: the bore's radius");
        assert!((bent.signed_distance([0.45, 0.0625, 0.0]) + 0.0025).abs() < 1e-12, "in the wall");
        // Before the open end: to the mouth's ring (0.1 m ahead of it, 0.06 m off the axis),
        // not to its plane; in the mouth's plane within the wall's band, none.
        assert!((bent.signed_distance([0.2, 0.0, 0.0]) - 0.1f64.hypot(0.06)).abs() < 1e-12, "before the open end");
        assert!(bent.signed_distance([0.3 - 1e-9, 0.0, 0.0625]).abs() < 1e-8, "on the mouth's face");
    }
}
