//! Foxglove's message types as the view writes them (`foxglove.SceneUpdate`,
//! `foxglove.FrameTransforms`, `foxglove.Log`): typed structs serialised straight into
//! reused buffers, and their JSON schemas.

use super::{FRAME_TRANSFORMS, LOG, SCENE_UPDATE};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};

pub(super) fn stamp(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

pub(super) fn quaternion(r: &Rotation3<f64>) -> Value {
    let q = UnitQuaternion::from_rotation_matrix(r);
    json!({ "x": q.i, "y": q.j, "z": q.k, "w": q.w })
}

/// A foxglove.SceneUpdate of one entity, as its JSON schema names the fields.
#[derive(serde::Serialize)]
pub(super) struct SceneOf<E> {
    pub(super) deletions: [(); 0],
    pub(super) entities: [E; 1],
}

/// The object (SET3) as a sphere.
#[derive(serde::Serialize)]
pub(super) struct SphereEntity {
    pub(super) timestamp: Stamp,
    pub(super) frame_id: &'static str,
    pub(super) id: &'static str,
    pub(super) lifetime: Stamp,
    pub(super) frame_locked: bool,
    pub(super) spheres: [Sphere; 1],
}

#[derive(serde::Serialize)]
pub(super) struct Sphere {
    pub(super) pose: Pose,
    pub(super) size: Xyz,
    pub(super) color: Rgba,
}

#[derive(serde::Serialize)]
pub(super) struct CableEntity<'a> {
    pub(super) timestamp: Stamp,
    pub(super) frame_id: &'static str,
    pub(super) id: &'static str,
    pub(super) lifetime: Stamp,
    pub(super) frame_locked: bool,
    pub(super) lines: CableLines<'a>,
}

/// Every cable's line: `points` end to end, cable r's ending at `ends[r]`.
pub(super) struct CableLines<'a> {
    pub(super) points: &'a [Vector3<f64>],
    pub(super) ends: &'a [usize],
}

impl serde::Serialize for CableLines<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let mut lines = s.serialize_seq(Some(self.ends.len()))?;
        let mut start = 0;
        for &end in self.ends {
            lines.serialize_element(&CableLine { points: &self.points[start..end] })?;
            start = end;
        }
        lines.end()
    }
}

/// One cable as a foxglove.LinePrimitive: a red line strip through its holes.
pub(super) struct CableLine<'a> {
    pub(super) points: &'a [Vector3<f64>],
}

impl serde::Serialize for CableLine<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        struct Points<'a>(&'a [Vector3<f64>]);
        impl serde::Serialize for Points<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_seq(self.0.iter().map(|p| Xyz { x: p.x, y: p.y, z: p.z }))
            }
        }
        let identity =
            Pose { position: Xyz { x: 0.0, y: 0.0, z: 0.0 }, orientation: Xyzw { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
        let mut line = s.serialize_struct("LinePrimitive", 8)?;
        line.serialize_field("type", &0)?;
        line.serialize_field("pose", &identity)?;
        line.serialize_field("thickness", &0.0015)?;
        line.serialize_field("scale_invariant", &false)?;
        line.serialize_field("points", &Points(self.points))?;
        line.serialize_field("color", &Rgba { r: 0.85, g: 0.2, b: 0.2, a: 1.0 })?;
        line.serialize_field("colors", &[(); 0])?;
        line.serialize_field("indices", &[(); 0])?;
        line.end()
    }
}

#[derive(serde::Serialize)]
pub(super) struct Pose {
    pub(super) position: Xyz,
    pub(super) orientation: Xyzw,
}

#[derive(serde::Serialize)]
pub(super) struct Rgba {
    pub(super) r: f64,
    pub(super) g: f64,
    pub(super) b: f64,
    pub(super) a: f64,
}

/// One arm's frames for `/tf`: where its tubes and end-effector were at the last set
/// sent, and their names under the arm's prefix, made once.
pub(super) struct FrameSet {
    pub(super) last_tick: Option<u64>,
    pub(super) frames: cdhrm_kinematics::Frames,
    /// `<prefix>/tube1` .. `<prefix>/tubeN`, then `<prefix>/end_effector`.
    pub(super) names: Vec<String>,
}

impl FrameSet {
    pub(super) fn new(prefix: &str, joints: usize) -> Self {
        let mut names: Vec<String> = (1..=joints).map(|k| format!("{prefix}/tube{k}")).collect();
        names.push(format!("{prefix}/end_effector"));
        Self { last_tick: None, frames: cdhrm_kinematics::Frames::default(), names }
    }
}

/// foxglove.FrameTransforms of a [`FrameSet`], as its JSON schema names the fields:
/// `base_link` in `world`, then every tube's frame and the end-effector in `base_link`.
pub(super) struct FrameTransforms<'a> {
    pub(super) stamp: Stamp,
    pub(super) set: &'a FrameSet,
}

impl serde::Serialize for FrameTransforms<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut message = serializer.serialize_struct("FrameTransforms", 1)?;
        message.serialize_field("transforms", &TransformList(self))?;
        message.end()
    }
}

pub(super) struct TransformList<'a>(&'a FrameTransforms<'a>);

impl serde::Serialize for TransformList<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let FrameTransforms { stamp, set } = *self.0;
        let (frames, joints) = (&set.frames, set.frames.centre.len());
        let mut list = serializer.serialize_seq(Some(joints + 2))?;
        list.serialize_element(&Transform::new(stamp, "world", "base_link", &Vector3::zeros(), &Matrix3::identity()))?;
        for i in 0..joints {
            let tube = Transform::new(stamp, "base_link", &set.names[i], &frames.centre[i], &frames.rotation[i + 1]);
            list.serialize_element(&tube)?;
        }
        let end = frames.end();
        list.serialize_element(&Transform::new(stamp, "base_link", &set.names[joints], &end.position, &end.rotation))?;
        list.end()
    }
}

#[derive(serde::Serialize, Clone, Copy)]
pub(super) struct Stamp {
    pub(super) sec: u64,
    pub(super) nsec: u64,
}

impl Stamp {
    pub(super) fn of(ns: u64) -> Self {
        Self { sec: ns / 1_000_000_000, nsec: ns % 1_000_000_000 }
    }
}

#[derive(serde::Serialize)]
pub(super) struct Xyz {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
}

#[derive(serde::Serialize)]
pub(super) struct Xyzw {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
    pub(super) w: f64,
}

#[derive(serde::Serialize)]
pub(super) struct Transform<'a> {
    pub(super) timestamp: Stamp,
    pub(super) parent_frame_id: &'static str,
    pub(super) child_frame_id: &'a str,
    pub(super) translation: Xyz,
    pub(super) rotation: Xyzw,
}

impl<'a> Transform<'a> {
    pub(super) fn new(
        timestamp: Stamp,
        parent: &'static str,
        child: &'a str,
        p: &Vector3<f64>,
        r: &Matrix3<f64>,
    ) -> Self {
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
        Self {
            timestamp,
            parent_frame_id: parent,
            child_frame_id: child,
            translation: Xyz { x: p.x, y: p.y, z: p.z },
            rotation: Xyzw { x: q.i, y: q.j, z: q.k, w: q.w },
        }
    }
}

pub(super) fn object(properties: Value) -> Value {
    json!({ "type": "object", "properties": properties })
}

pub(super) fn time_schema() -> Value {
    object(json!({ "sec": { "type": "integer" }, "nsec": { "type": "integer" } }))
}

pub(super) fn vector_schema(names: &[&str]) -> Value {
    let mut p = serde_json::Map::new();
    for n in names {
        p.insert((*n).to_string(), json!({ "type": "number" }));
    }
    object(Value::Object(p))
}

pub(super) fn pose_schema() -> Value {
    object(json!({ "position": vector_schema(&["x", "y", "z"]), "orientation": vector_schema(&["x", "y", "z", "w"]) }))
}

pub(super) fn array(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

/// Foxglove's FrameTransforms, as far as these messages fill it in.
pub(super) fn frame_transforms_schema() -> Value {
    let t = object(json!({
        "timestamp": time_schema(),
        "parent_frame_id": { "type": "string" },
        "child_frame_id": { "type": "string" },
        "translation": vector_schema(&["x", "y", "z"]),
        "rotation": vector_schema(&["x", "y", "z", "w"]),
    }));
    let mut s = object(json!({ "transforms": array(t) }));
    s["title"] = json!(FRAME_TRANSFORMS);
    s
}

/// Foxglove's SceneUpdate, as far as these messages fill it in (cubes, cylinders,
/// spheres and lines).
pub(super) fn scene_update_schema() -> Value {
    let color = vector_schema(&["r", "g", "b", "a"]);
    let cube = object(json!({ "pose": pose_schema(), "size": vector_schema(&["x", "y", "z"]), "color": color }));
    let cylinder = object(json!({
        "pose": pose_schema(), "size": vector_schema(&["x", "y", "z"]),
        "bottom_scale": { "type": "number" }, "top_scale": { "type": "number" }, "color": color,
    }));
    let line = object(json!({
        "type": { "type": "integer" }, "pose": pose_schema(), "thickness": { "type": "number" },
        "scale_invariant": { "type": "boolean" }, "points": array(vector_schema(&["x", "y", "z"])), "color": color,
    }));
    let entity = object(json!({
        "timestamp": time_schema(), "frame_id": { "type": "string" }, "id": { "type": "string" },
        "lifetime": time_schema(), "frame_locked": { "type": "boolean" },
        "cubes": array(cube.clone()), "cylinders": array(cylinder), "spheres": array(cube), "lines": array(line),
    }));
    let mut s = object(json!({ "deletions": array(object(json!({}))), "entities": array(entity) }));
    s["title"] = json!(SCENE_UPDATE);
    s
}

/// Foxglove's Log.
pub(super) fn log_schema() -> Value {
    let mut s = object(json!({
        "timestamp": time_schema(), "level": { "type": "integer" }, "message": { "type": "string" },
        "name": { "type": "string" }, "file": { "type": "string" }, "line": { "type": "integer" },
    }));
    s["title"] = json!(LOG);
    s
}
