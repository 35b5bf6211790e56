//! The arm's body against the scene's obstacles (`[[scene.obstacle]]`): the body is a
//! capsule about each segment of its axis (the base's plate to the first joint, then
//! each link from its joint's centre to the next, the last to the end-effector), of
//! the plates' radius. Its clearance to an obstacle is the least distance from a
//! segment to it less that radius, exact for each shape.

use crate::Frames;
use cdhrm_shared::scene::Obstacle;
use nalgebra::Vector3;

/// The closest approach of the body to the obstacles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// Distance from the body's surface to the obstacle's, m (negative: they overlap).
    pub metres: f64,
    /// The body's part ([`part_name`]).
    pub part: usize,
    /// The obstacle's index in the scene.
    pub obstacle: usize,
    /// The point of the part's axis closest to it, base frame.
    pub at: Vector3<f64>,
}

pub use cdhrm_shared::scene::part_name;

/// The body's axis: the base's origin, each joint's centre, the end-effector (N + 2
/// points, N + 1 segments).
fn axis_points(frames: &Frames) -> impl Iterator<Item = Vector3<f64>> + '_ {
    let end = frames.origin.len() - 1;
    std::iter::once(frames.origin[0]).chain(frames.centre.iter().copied()).chain(std::iter::once(frames.origin[end]))
}

/// Every part of the body ([`part_name`]) with its axis segment: (part, from, to), the
/// base's plate (0) first.
pub fn parts(frames: &Frames) -> impl Iterator<Item = (usize, Vector3<f64>, Vector3<f64>)> + '_ {
    axis_points(frames).zip(axis_points(frames).skip(1)).enumerate().map(|(part, (from, to))| (part, from, to))
}

/// The body's least clearance to any of `obstacles` (None without obstacles), the body a
/// capsule of `body_radius_m` about each segment of its axis.
pub fn least_clearance(frames: &Frames, body_radius_m: f64, obstacles: &[Obstacle]) -> Option<Clearance> {
    if obstacles.is_empty() {
        return None;
    }
    let mut least: Option<Clearance> = None;
    for (part, from, to) in parts(frames) {
        for (i, o) in obstacles.iter().enumerate() {
            let (distance, at) = segment_distance(o, &from, &to);
            let metres = distance - body_radius_m;
            if least.is_none_or(|l| metres < l.metres) {
                least = Some(Clearance { metres, part, obstacle: i, at });
            }
        }
    }
    least
}

/// The least signed distance from the segment `a`..`b` to `o`, and the segment's point
/// where it is.
pub fn segment_distance(o: &Obstacle, a: &Vector3<f64>, b: &Vector3<f64>) -> (f64, Vector3<f64>) {
    match o {
        Obstacle::Sphere { centre_m, radius_m, .. } => {
            let at = closest_on_segment(a, b, &Vector3::from(*centre_m));
            ((at - Vector3::from(*centre_m)).norm() - radius_m, at)
        }
        Obstacle::Capsule { from_m, to_m, radius_m, .. } => {
            let (at, on_obstacle) = closest_between_segments(a, b, &Vector3::from(*from_m), &Vector3::from(*to_m));
            ((at - on_obstacle).norm() - radius_m, at)
        }
        Obstacle::Box { min_m, max_m, .. } => {
            let t = segment_box(a, b, min_m, max_m);
            let at = a + (b - a) * t;
            (o.signed_distance(at.into()), at)
        }
        Obstacle::Plate { .. } | Obstacle::Pipe { .. } => {
            let t = segment_search(o, a, b);
            let at = a + (b - a) * t;
            (o.signed_distance(at.into()), at)
        }
    }
}

/// Samples along a segment an opening's search starts from, and the golden-section
/// steps that refine each of their local minima.
const OPENING_SAMPLES: usize = 64;
const OPENING_REFINE_STEPS: usize = 40;

/// Where along the segment a..b (0..1) an opening's signed distance is least. An
/// opening is not convex (a segment through a plate's hole comes nearest the rim at
/// either face, one in a bent pipe touches the wall where it bends), so there is no
/// one minimum to walk to: OPENING_SAMPLES + 1 evenly spaced points, and every one of
/// them lower than its neighbours refined by golden section between them, the least
/// kept. Exact when each minimum's basin is wider than a sample's spacing (a link of
/// 0.1 m: 1.6 mm); where two of the distance's pieces meet in a narrower valley (near a
/// pipe's open end, a fold of its axis), at most 4.1 µm above the least of 20 001 points
/// over 4 000 random 0.15 m segments by plates and folded pipes (58 µm with 32 samples).
fn segment_search(o: &Obstacle, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let at = |t: f64| o.signed_distance((a + (b - a) * t).into());
    let step = 1.0 / OPENING_SAMPLES as f64;
    let samples: Vec<f64> = (0..=OPENING_SAMPLES).map(|k| at(k as f64 * step)).collect();
    let mut best = (0.0, samples[0]);
    for k in 0..=OPENING_SAMPLES {
        let left = if k > 0 { samples[k - 1] } else { f64::INFINITY };
        let right = if k < OPENING_SAMPLES { samples[k + 1] } else { f64::INFINITY };
        if samples[k] > left || samples[k] > right {
            continue;
        }
        let t = k as f64 * step;
        for candidate in [(t, samples[k]), golden_section(&at, (t - step).max(0.0), (t + step).min(1.0))] {
            if candidate.1 < best.1 {
                best = candidate;
            }
        }
    }
    best.0
}

/// The least of `f` on [lo, hi] by golden section (exact where it is unimodal there),
/// with its value.
fn golden_section(f: &impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> (f64, f64) {
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - ratio * (hi - lo), lo + ratio * (hi - lo));
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..OPENING_REFINE_STEPS {
        if f1 <= f2 {
            (hi, x2, f2) = (x2, x1, f1);
            x1 = hi - ratio * (hi - lo);
            f1 = f(x1);
        } else {
            (lo, x1, f1) = (x1, x2, f2);
            x2 = lo + ratio * (hi - lo);
            f2 = f(x2);
        }
    }
    if f1 <= f2 {
        (x1, f1)
    } else {
        (x2, f2)
    }
}

/// The unit direction in which the obstacle's signed distance grows fastest at `p` (its
/// gradient): away from its surface outside it, toward the nearest face inside. Where it
/// has none (the very centre of a sphere, a point on a capsule's axis), any unit vector.
pub fn outward_normal(o: &Obstacle, p: &Vector3<f64>) -> Vector3<f64> {
    let away = |from: Vector3<f64>| (p - from).try_normalize(1e-15).unwrap_or_else(Vector3::x);
    match o {
        Obstacle::Sphere { centre_m, .. } => away(Vector3::from(*centre_m)),
        Obstacle::Capsule { from_m, to_m, .. } => {
            away(closest_on_segment(&Vector3::from(*from_m), &Vector3::from(*to_m), p))
        }
        Obstacle::Box { min_m, max_m, .. } => {
            let (lo, hi) = (Vector3::from(*min_m), Vector3::from(*max_m));
            let clamped = p.zip_zip_map(&lo, &hi, |x, l, h| x.clamp(l, h));
            if clamped != *p {
                return away(clamped);
            }
            // Inside: out through the nearest face.
            let (mut best, mut normal) = (f64::INFINITY, Vector3::x());
            for k in 0..3 {
                for (depth, sign) in [(p[k] - lo[k], -1.0), (hi[k] - p[k], 1.0)] {
                    if depth < best {
                        best = depth;
                        normal = Vector3::zeros();
                        normal[k] = sign;
                    }
                }
            }
            normal
        }
        // The openings' gradient by central differences (their distance is smooth
        // wherever it has one).
        Obstacle::Plate { .. } | Obstacle::Pipe { .. } => {
            let h = 1e-7;
            let slope = |k: usize| {
                let (mut up, mut down) = (*p, *p);
                up[k] += h;
                down[k] -= h;
                (o.signed_distance(up.into()) - o.signed_distance(down.into())) / (2.0 * h)
            };
            Vector3::new(slope(0), slope(1), slope(2)).try_normalize(1e-12).unwrap_or_else(Vector3::x)
        }
    }
}

/// How the distance from part `part` of the body (1..=N: the links; the base's plate
/// moves with no angle) to an obstacle changes with each angle, into `out` (2N):
/// ∂d/∂q_m = n·(ω_m × (p − o_m)) = ω_m·((p − o_m) × n) for the angles of the joints
/// before the part, 0 beyond it; p is the part's axis point closest to the obstacle, n
/// the obstacle's outward normal there ([`outward_normal`]), ω_m and o_m the angle's
/// axis and its joint's centre. (The closest point's own slide along the part does not
/// change d to first order.)
pub fn distance_gradient(
    chain: &crate::Chain,
    frames: &Frames,
    part: usize,
    at: &Vector3<f64>,
    normal: &Vector3<f64>,
    out: &mut [f64],
) {
    out.fill(0.0);
    for (m, d) in out.iter_mut().enumerate().take(2 * part) {
        *d = chain.angle_axis(frames, m).dot(&(at - frames.centre[m / 2]).cross(normal));
    }
}

/// A sphere enclosing the obstacle (centre, radius), for a cheap test of a part far from
/// it before its exact distance.
pub fn bounding_sphere(o: &Obstacle) -> (Vector3<f64>, f64) {
    match o {
        Obstacle::Sphere { centre_m, radius_m, .. } => (Vector3::from(*centre_m), *radius_m),
        Obstacle::Capsule { from_m, to_m, radius_m, .. } => {
            let (a, b) = (Vector3::from(*from_m), Vector3::from(*to_m));
            ((a + b) * 0.5, (b - a).norm() * 0.5 + radius_m)
        }
        Obstacle::Box { min_m, max_m, .. } => {
            let (lo, hi) = (Vector3::from(*min_m), Vector3::from(*max_m));
            ((lo + hi) * 0.5, (hi - lo).norm() * 0.5)
        }
        Obstacle::Plate { centre_m, outer_radius_m, thickness_m, .. } => {
            (Vector3::from(*centre_m), outer_radius_m.hypot(0.5 * thickness_m))
        }
        Obstacle::Pipe { path_m, bore_radius_m, wall_m, .. } => {
            let points: Vec<Vector3<f64>> = path_m.iter().map(|p| Vector3::from(*p)).collect();
            let centre = points.iter().sum::<Vector3<f64>>() / points.len().max(1) as f64;
            let far = points.iter().map(|p| (p - centre).norm()).fold(0.0, f64::max);
            (centre, far + bore_radius_m + wall_m)
        }
    }
}

/// Where along the segment a..b (0..1) the box's signed distance is least, exactly.
/// Outside the box the squared distance is a sum over the axes of a quadratic in t, each
/// changing form where its coordinate crosses a face: between those breakpoints it is
/// one convex quadratic, minimised at its vertex or an end. Where the segment enters
/// the box, the distance is minus the depth, the least of six linear functions of t: a
/// concave function whose greatest value lies at an end of the part inside or where two
/// of them cross.
fn segment_box(a: &Vector3<f64>, b: &Vector3<f64>, lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let d = b - a;
    let at = |t: f64| a + d * t;
    let outside2 = |t: f64| {
        let p = at(t);
        (0..3).map(|k| (lo[k] - p[k]).max(0.0).max(p[k] - hi[k])).map(|e| e * e).sum::<f64>()
    };
    // The breakpoints, in order: the pieces' ends (on the stack: this runs per box, per
    // segment, per pose).
    let mut knots = [1.0; 8];
    knots[0] = 0.0;
    for k in 0..3 {
        if d[k] != 0.0 {
            for (j, t) in [(lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]].into_iter().enumerate() {
                knots[2 + 2 * k + j] = t.clamp(0.0, 1.0);
            }
        }
    }
    knots.sort_unstable_by(f64::total_cmp);
    let mut best = (outside2(0.0), 0.0);
    for w in knots.windows(2).filter(|w| w[1] > w[0]) {
        let (t0, t1) = (w[0], w[1]);
        // The piece's quadratic from three of its values: its vertex, clamped to it.
        let (f0, fm, f1) = (outside2(t0), outside2((t0 + t1) / 2.0), outside2(t1));
        let h = (t1 - t0) / 2.0;
        let curvature = (f0 - 2.0 * fm + f1) / (h * h);
        let vertex = if curvature > 0.0 { (t0 + t1) / 2.0 - (f1 - f0) / (2.0 * h) / curvature } else { t0 };
        for t in [t0, t1, vertex.clamp(t0, t1)] {
            let f = outside2(t);
            if f < best.0 {
                best = (f, t);
            }
        }
    }
    if best.0 > 0.0 {
        return best.1;
    }
    // Inside: the part of the segment within the box (slab clipping), and the depth's
    // candidates there.
    let (mut t_in, mut t_out) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k] != 0.0 {
            let (u, v) = ((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]);
            (t_in, t_out) = (t_in.max(u.min(v)), t_out.min(u.max(v)));
        }
    }
    let depth = |t: f64| {
        let p = at(t);
        (0..3).map(|k| (p[k] - lo[k]).min(hi[k] - p[k])).fold(f64::INFINITY, f64::min)
    };
    // Each face's depth as a line c + s·t; where two cross.
    let lines: [(f64, f64); 6] = std::array::from_fn(|i| {
        let k = i / 2;
        if i % 2 == 0 {
            (a[k] - lo[k], d[k])
        } else {
            (hi[k] - a[k], -d[k])
        }
    });
    let crossings = (0..6).flat_map(|i| (i + 1..6).map(move |j| (i, j))).filter_map(|(i, j)| {
        let ((c1, s1), (c2, s2)) = (lines[i], lines[j]);
        (s1 != s2).then(|| (c2 - c1) / (s1 - s2))
    });
    [t_in, t_out]
        .into_iter()
        .chain(crossings)
        .filter(|t| (t_in..=t_out).contains(t))
        .map(|t| (depth(t), t))
        .max_by(|x, y| x.0.total_cmp(&y.0))
        .map_or(best.1, |(_, t)| t)
}

fn closest_on_segment(a: &Vector3<f64>, b: &Vector3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let ab = b - a;
    let length2 = ab.norm_squared();
    let t = if length2 > 0.0 { ((p - a).dot(&ab) / length2).clamp(0.0, 1.0) } else { 0.0 };
    a + ab * t
}

/// The closest points of segments p1..q1 and p2..q2 (Ericson, Real-Time Collision
/// Detection, 5.1.9), degenerate segments included.
fn closest_between_segments(
    p1: &Vector3<f64>,
    q1: &Vector3<f64>,
    p2: &Vector3<f64>,
    q2: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    const EPS: f64 = 1e-18;
    let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
    let (a, e, f) = (d1.norm_squared(), d2.norm_squared(), d2.dot(&r));
    let (s, t) = if a <= EPS && e <= EPS {
        (0.0, 0.0)
    } else if a <= EPS {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > EPS { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    (p1 + d1 * s, p2 + d2 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The segment's least signed distance by brute force: 20 001 points along it.
    fn sampled(o: &Obstacle, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        (0..=20_000).map(|k| o.signed_distance((a + (b - a) * (k as f64 / 20_000.0)).into())).fold(f64::MAX, f64::min)
    }

    fn point() -> impl Strategy<Value = [f64; 3]> {
        [-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        /// Each shape's segment distance is the least of its signed distance along the
        /// segment, to the sampling's step (a segment under 3.5 m: 0.2 mm), never below it.
        #[test]
        fn a_segments_distance_is_the_least_along_it(
            a in point(), b in point(), c in point(), d in point(), r in 0.01..0.5f64, shape in 0..3usize,
        ) {
            let o = match shape {
                0 => Obstacle::Sphere { name: "s".into(), centre_m: c, radius_m: r },
                1 => Obstacle::Capsule { name: "c".into(), from_m: c, to_m: d, radius_m: r },
                _ => Obstacle::Box {
                    name: "b".into(),
                    min_m: std::array::from_fn(|k| c[k].min(d[k]) - 0.01),
                    max_m: std::array::from_fn(|k| c[k].max(d[k]) + 0.01),
                },
            };
            let (a, b) = (Vector3::from(a), Vector3::from(b));
            let (exact, at) = segment_distance(&o, &a, &b);
            let brute = sampled(&o, &a, &b);
            prop_assert!(exact <= brute + 1e-9, "{exact} above the sampled {brute}");
            prop_assert!(brute - exact <= 2e-4, "{exact} against the sampled {brute}");
            prop_assert!((o.signed_distance(at.into()) - exact).abs() < 1e-9, "the point is where it is");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        /// An opening's segment search finds the least of its distance along a link-long
        /// segment near it (0.05 to 0.2 m), within 10 µm of the brute force's least of
        /// 20 001 points where that is clear of it (see `segment_search`: 4.1 µm the worst
        /// measured), and a touch where the segment enters it.
        #[test]
        fn an_openings_distance_along_a_link_is_found(
            c in point(), n in point(), d in point(), e in point(), f in point(),
            hole in 0.05..0.1f64, rim in 0.05..0.3f64, thick in 0.005..0.02f64,
            length in 0.05..0.2f64, plate in any::<bool>(),
        ) {
            let centre = Vector3::from(c) * 0.3;
            let o = if plate {
                Obstacle::Plate {
                    name: "plate".into(), centre_m: centre.into(), normal_m: n.map(|v| v + 1e-3),
                    hole_radius_m: hole, outer_radius_m: hole + rim, thickness_m: thick,
                }
            } else {
                let path = [centre, centre + Vector3::from(d) * 0.3, centre + Vector3::from(e) * 0.3];
                Obstacle::Pipe { name: "pipe".into(), path_m: path.map(Into::into).to_vec(), bore_radius_m: hole, wall_m: thick }
            };
            let a = centre + Vector3::from(f) * 0.2;
            let b = a + Vector3::from(d).try_normalize(1e-9).unwrap_or_else(Vector3::x) * length;
            let (found, at) = segment_distance(&o, &a, &b);
            let brute = sampled(&o, &a, &b);
            if brute >= 0.0 {
                prop_assert!((found - brute).abs() <= 1e-5, "{found} against the sampled {brute}");
            } else {
                // Inside the material the body touches already: its depth is not searched
                // to the µm (where a random pipe folds into its own wall, the depth has
                // valleys narrower than a sample), only found below 0.
                prop_assert!(found < 0.0, "{found} against the sampled {brute}");
            }
            prop_assert!((o.signed_distance(at.into()) - found).abs() < 1e-12);
            // A unit normal, wherever it is taken (at a fold of a random pipe's axis, or a
            // plate's edge, the distance has a kink and the normal is one side's).
            prop_assert!((outward_normal(&o, &at).norm() - 1.0).abs() < 1e-9);
        }
    }

    /// A segment along a plate's axis through its hole keeps the hole's radius less its
    /// own from the rim; one through a pipe's bend, the bore's from its wall.
    #[test]
    fn through_a_hole_and_a_bend_the_distance_is_the_openings_radius() {
        let plate = Obstacle::Plate {
            name: "plate".into(),
            centre_m: [0.3, 0.0, 0.0],
            normal_m: [1.0, 0.0, 0.0],
            hole_radius_m: 0.06,
            outer_radius_m: 0.3,
            thickness_m: 0.01,
        };
        let (d, _) = segment_distance(&plate, &Vector3::new(0.2, 0.0, 0.0), &Vector3::new(0.4, 0.0, 0.0));
        assert!((d - 0.06).abs() < 1e-9, "{d}");
        let (d, _) = segment_distance(&plate, &Vector3::new(0.2, 0.02, 0.0), &Vector3::new(0.4, 0.02, 0.0));
        assert!((d - 0.04).abs() < 1e-9, "off the axis by 20 mm: {d}");
        let pipe = Obstacle::Pipe {
            name: "pipe".into(),
            path_m: vec![[0.3, 0.0, 0.0], [0.6, 0.0, 0.0], [0.6, 0.3, 0.0]],
            bore_radius_m: 0.06,
            wall_m: 0.005,
        };
        let (d, _) = segment_distance(&pipe, &Vector3::new(0.4, 0.0, 0.0), &Vector3::new(0.6, 0.0, 0.0));
        assert!((d - 0.06).abs() < 1e-9, "along the axis: {d}");
        // Cutting the bend's corner, 20 mm inside it at its nearest.
        let (d, _) = segment_distance(&pipe, &Vector3::new(0.5, 0.0, 0.0), &Vector3::new(0.6, 0.1, 0.0));
        assert!(d > 0.0 && d < 0.06, "{d}");
        assert!(pipe.signed_distance([0.0, 0.0, 0.0]) > 0.2, "the base is well before its open end");
        // Inside the bore, the normal points in, away from the wall.
        let n = outward_normal(&pipe, &Vector3::new(0.45, 0.03, 0.0));
        assert!((n - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-6, "{n}");
        let n = outward_normal(&plate, &Vector3::new(0.3, 0.02, 0.0));
        assert!((n - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-6, "{n}");
    }

    #[test]
    fn the_straight_arm_names_the_link_that_comes_closest() {
        let config = cdhrm_shared::Config::default();
        let chain = crate::Chain::new(&config.arm);
        let frames = chain.frames(&vec![0.0; chain.angle_count()]);
        // A post across the straight arm's axis beside its third link.
        let x = (frames.centre[2].x + frames.centre[3].x) / 2.0;
        let post =
            Obstacle::Capsule { name: "post".into(), from_m: [x, 0.1, -1.0], to_m: [x, 0.1, 1.0], radius_m: 0.02 };
        let far = Obstacle::Sphere { name: "far".into(), centre_m: [0.0, 2.0, 0.0], radius_m: 0.1 };
        let c = least_clearance(&frames, 0.0388, &[far, post]).unwrap();
        assert_eq!((c.part, c.obstacle, part_name(c.part)), (3, 1, "link 3".to_string()));
        assert!((c.metres - (0.1 - 0.02 - 0.0388)).abs() < 1e-12, "{c:?}");
        assert!(least_clearance(&frames, 0.0388, &[]).is_none());
    }
}
