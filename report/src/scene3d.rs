//! The arm in 3D (`arm_3d.svg`), drawn from the run's MCAP: the scene it carries
//! (`/scene`: the tubes and plates in their frames, the board, the cables) placed by its
//! frames (`/tf`), as Foxglove's 3D panel shows them, at one instant of the task, with
//! the true tip's whole path. What the picture shows is what a viewer of the file sees.

use nalgebra::{UnitQuaternion, Vector3};
use plotters::prelude::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// Why the picture could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum Scene3dError {
    #[error("{}: {source}", file.display())]
    Mcap { file: std::path::PathBuf, source: cdhrm_runlog::mcap::McapError },
    #[error("{}: no frames", .0.display())]
    NoFrames(std::path::PathBuf),
    #[error("{}: no scene to draw", .0.display())]
    NoScene(std::path::PathBuf),
    /// plotters' errors borrow the backend, so kept as text.
    #[error("{}: {message}", file.display())]
    Draw { file: std::path::PathBuf, message: String },
}

/// A line of the picture in base_link: from, to, colour, width.
type Segment = (Vector3<f64>, Vector3<f64>, RGBAColor, u32);

/// What the file holds that the picture needs.
#[derive(Default)]
struct Scene {
    /// The first scene update: tubes, plates, board (container, object).
    statics: Vec<Value>,
    /// Frame name → (position, rotation) in base_link, at the instant drawn.
    frames: BTreeMap<String, (Vector3<f64>, UnitQuaternion<f64>)>,
    /// The true cables at the instant drawn (line strips in base_link).
    cables: Option<Value>,
    /// The true tip over the run.
    tip: Vec<Vector3<f64>>,
}

fn vector(v: &Value) -> Vector3<f64> {
    Vector3::new(v["x"].as_f64().unwrap_or(0.0), v["y"].as_f64().unwrap_or(0.0), v["z"].as_f64().unwrap_or(0.0))
}

fn rotation(v: &Value) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(
        v["w"].as_f64().unwrap_or(1.0),
        v["x"].as_f64().unwrap_or(0.0),
        v["y"].as_f64().unwrap_or(0.0),
        v["z"].as_f64().unwrap_or(0.0),
    );
    UnitQuaternion::from_quaternion(q)
}

/// Read the MCAP at `mcap`: the frames and cables at `fraction` (0..1) of its /tf time
/// span, the statics and the tip's path.
fn read(mcap: &Path, fraction: f64) -> Result<Scene, Scene3dError> {
    let failed = |source| Scene3dError::Mcap { file: mcap.to_path_buf(), source };
    // First pass: the time span of the true frames.
    let (mut first, mut last) = (u64::MAX, 0);
    cdhrm_runlog::mcap::for_each_message(mcap, |topic, time, _| {
        if topic == "/tf" {
            (first, last) = (first.min(time), last.max(time));
        }
    })
    .map_err(failed)?;
    if first > last {
        return Err(Scene3dError::NoFrames(mcap.to_path_buf()));
    }
    let at = first + ((last - first) as f64 * fraction) as u64;
    let mut scene = Scene::default();
    cdhrm_runlog::mcap::for_each_message(mcap, |topic, time, data| {
        if topic != "/tf" && topic != "/scene" {
            return;
        }
        let Ok(v) = serde_json::from_slice::<Value>(data) else { return };
        match topic {
            "/tf" => {
                for t in v["transforms"].as_array().into_iter().flatten() {
                    let child = t["child_frame_id"].as_str().unwrap_or_default();
                    let placed = (vector(&t["translation"]), rotation(&t["rotation"]));
                    if child == "true/end_effector" {
                        scene.tip.push(placed.0);
                    }
                    if time <= at {
                        scene.frames.insert(child.to_string(), placed);
                    }
                }
            }
            "/scene" => {
                for e in v["entities"].as_array().into_iter().flatten() {
                    if e["id"] == "cables" {
                        if time <= at {
                            scene.cables = Some(e.clone());
                        }
                    } else if scene.statics.iter().all(|s| s["id"] != e["id"]) {
                        scene.statics.push(e.clone());
                    }
                }
            }
            _ => {}
        }
    })
    .map_err(failed)?;
    Ok(scene)
}

/// Draw the run's MCAP `mcap` into `svg`, the arm as it was at `fraction` of the run.
pub fn render(mcap: &Path, svg: &Path, fraction: f64) -> Result<(), Scene3dError> {
    let scene = read(mcap, fraction)?;
    let segments = segments(&scene);
    if segments.is_empty() {
        return Err(Scene3dError::NoScene(mcap.to_path_buf()));
    }
    draw(svg, &segments, &scene.tip).map_err(|e| Scene3dError::Draw { file: svg.to_path_buf(), message: e.to_string() })
}

/// The scene's tubes, plates, board outline, obstacles and cables placed by their frames,
/// as lines.
fn segments(scene: &Scene) -> Vec<Segment> {
    let mut segments = Vec::new();
    for entity in &scene.statics {
        let frame = entity["frame_id"].as_str().unwrap_or_default();
        let Some((origin, rot)) = scene
            .frames
            .get(frame)
            .copied()
            .or_else(|| (frame == "base_link").then(|| (Vector3::zeros(), UnitQuaternion::identity())))
        else {
            continue;
        };
        let place = |p: Vector3<f64>| origin + rot * p;
        let desired = frame.starts_with("desired/");
        for c in entity["cylinders"].as_array().into_iter().flatten() {
            // A cylinder's axis is its pose's z.
            let centre = vector(&c["pose"]["position"]);
            let axis = rotation(&c["pose"]["orientation"]) * Vector3::z();
            let (length, diameter) = (c["size"]["z"].as_f64().unwrap_or(0.0), c["size"]["x"].as_f64().unwrap_or(0.0));
            let plate = length < diameter;
            let colour = match (desired, plate) {
                (true, _) => RGBAColor(120, 140, 200, 0.35),
                (false, true) => RGBAColor(50, 90, 150, 1.0),
                (false, false) => RGBAColor(150, 150, 160, 1.0),
            };
            if plate {
                // A plate: a short bar across the tube, its diameter long.
                let across = rot * (rotation(&c["pose"]["orientation"]) * Vector3::x());
                let middle = place(centre);
                segments.push((middle - across * diameter / 2.0, middle + across * diameter / 2.0, colour, 3));
            } else {
                let half = axis * length / 2.0;
                segments.push((place(centre - half), place(centre + half), colour, if desired { 3 } else { 6 }));
            }
        }
        for sphere in entity["spheres"].as_array().into_iter().flatten() {
            // An obstacle's sphere: its three great circles about the axes.
            let (centre, r) =
                (place(vector(&sphere["pose"]["position"])), sphere["size"]["x"].as_f64().unwrap_or(0.0) / 2.0);
            for (u, v) in [(Vector3::x(), Vector3::y()), (Vector3::y(), Vector3::z()), (Vector3::z(), Vector3::x())] {
                let at = |k: usize| {
                    let a = k as f64 * std::f64::consts::TAU / 24.0;
                    centre + (u * a.cos() + v * a.sin()) * r
                };
                segments.extend((0..24).map(|k| (at(k), at(k + 1), RGBAColor(215, 115, 50, 1.0), 1)));
            }
        }
        for line in entity["lines"].as_array().into_iter().flatten() {
            // An opening's lines (a plate's hole and rim, a pipe's bore).
            let points: Vec<Vector3<f64>> =
                line["points"].as_array().into_iter().flatten().map(|p| place(vector(p))).collect();
            segments.extend(points.windows(2).map(|w| (w[0], w[1], RGBAColor(215, 115, 50, 1.0), 1)));
        }
        for b in entity["cubes"].as_array().into_iter().flatten() {
            // The board (and the container): the outline of its face towards the arm.
            let (centre, size) = (place(vector(&b["pose"]["position"])), vector(&b["size"]));
            let x = centre.x - size.x / 2.0;
            let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0)]
                .map(|(u, v)| Vector3::new(x, centre.y + u * size.y / 2.0, centre.z + v * size.z / 2.0));
            for w in corners.windows(2) {
                segments.push((w[0], w[1], RGBAColor(90, 90, 90, 1.0), 1));
            }
        }
    }
    for line in scene.cables.iter().flat_map(|c| c["lines"].as_array().into_iter().flatten()) {
        let points: Vec<Vector3<f64>> = line["points"].as_array().into_iter().flatten().map(vector).collect();
        for w in points.windows(2) {
            segments.push((w[0], w[1], RGBAColor(200, 50, 50, 0.9), 1));
        }
    }
    segments
}

/// The lines and the tip's path into `svg`, projected.
fn draw<'a>(svg: &'a Path, segments: &[Segment], tip: &[Vector3<f64>]) -> Result<(), Box<dyn std::error::Error + 'a>> {
    // Bounds over everything drawn, equal on every axis (no distortion).
    let all = segments.iter().flat_map(|s| [s.0, s.1]).chain(tip.iter().copied());
    let (mut lo, mut hi) = (Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN));
    for p in all {
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    let middle = (lo + hi) / 2.0;
    let half = (hi - lo).max() / 2.0 * 1.05;
    let range = |i: usize| middle[i] - half..middle[i] + half;

    let root = SVGBackend::new(svg, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    // plotters' 3D y is up: world (x, y, z) is drawn as (x, z, y).
    let mut chart = ChartBuilder::on(&root)
        .caption("The arm at two thirds of the task (from run.mcap: /scene placed by /tf)", ("sans-serif", 18))
        .margin(10)
        .build_cartesian_3d(range(0), range(2), range(1))?;
    chart.with_projection(|mut p| {
        p.pitch = 0.3;
        p.yaw = 0.9;
        p.scale = 0.9;
        p.into_matrix()
    });
    chart.configure_axes().light_grid_style(RGBAColor(230, 230, 230, 1.0)).max_light_lines(2).draw()?;
    let to_plot = |p: &Vector3<f64>| (p.x, p.z, p.y);
    for (from, to, colour, width) in segments {
        chart.draw_series(LineSeries::new([to_plot(from), to_plot(to)], colour.stroke_width(*width)))?;
    }
    chart
        .draw_series(LineSeries::new(tip.iter().map(to_plot), RGBAColor(30, 150, 60, 1.0).stroke_width(1)))?
        .label("true tip path")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBAColor(30, 150, 60, 1.0)));
    chart.configure_series_labels().border_style(BLACK).background_style(WHITE.mix(0.8)).draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An obstacle's sphere is drawn as its three great circles, every point on it.
    #[test]
    fn a_sphere_obstacle_is_drawn_as_its_great_circles() {
        let entity = serde_json::json!({
            "frame_id": "base_link", "id": "obstacle/rock",
            "spheres": [{ "pose": { "position": { "x": 0.5, "y": 0.1, "z": -0.2 } }, "size": { "x": 0.06, "y": 0.06, "z": 0.06 } }],
        });
        let scene = Scene { statics: vec![entity], ..Scene::default() };
        let drawn = segments(&scene);
        assert_eq!(drawn.len(), 72);
        let centre = Vector3::new(0.5, 0.1, -0.2);
        assert!(
            drawn
                .iter()
                .all(|(a, b, ..)| ((a - centre).norm() - 0.03).abs() < 1e-12
                    && ((b - centre).norm() - 0.03).abs() < 1e-12)
        );
    }
}
