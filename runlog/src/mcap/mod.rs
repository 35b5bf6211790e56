//! The run as MCAP (`runs/<id>/run.mcap`), beside the run log, for the tools robotics
//! people replay a robot in (Foxglove, PlotJuggler, `mcap` CLI, any MCAP reader).
//!
//! Beside `log.bin`, not instead of it: the run log stays the record the report and the
//! fault campaign check, frame by frame with CRCs; the MCAP is its view, written by the
//! same recorder from the same samples. While the run goes on it is written unchunked,
//! flushed with the log (every 20 ms at most), so a SIGKILLed recorder leaves a file the
//! MCAP readers open up to its last complete record (without the summary, which only a
//! clean stop writes); a restarted recorder writes `run.<n>.mcap`. Unchunked because the
//! mcap crate's writer keeps an index entry per chunk in memory for the summary (about
//! 700 B a chunk: 1.2 MB over a 30 min run finishing a chunk a second), and a recorder
//! must not grow with the run. After the run, [`index`] rewrites each file chunked and
//! indexed (what viewers need to seek in a long run), outside the real-time part.
//!
//! Channels (JSON messages; log time = the sample's tick × the clock period, so a
//! lockstep run replays at real speed):
//! - one per topic, `/<topic>` (`/servo/status`, `/sim/truth`, ...), schema `cdhrm.<Kind>`,
//!   every TOPIC_EVERY_TICKS-th tick (pose estimates and Health: every sample):
//!   the sample's fields as the run log has them (per-cable arrays: `desired`,
//!   `measured`, `command` and `error` of the servo; `displacement`, `tension`,
//!   `current` of the truth; the slider speed set values `speed_m_s` of the command; ...);
//! - `/tf`, `foxglove.FrameTransforms`: `base_link` in `world`, and every tube's frame
//!   and the end-effector, true (`true/...`, from hal-sim's angles) and desired
//!   (`desired/...`, from the solver's angles), at TF_HZ whatever the clock's rate;
//! - `/scene`, `foxglove.SceneUpdate`: the tubes and end plates of both arms (in their
//!   frames, so `/tf` moves them) and the board, once at the start;
//! - `/log`, `foxglove.Log`: every process's state changes and faults from Health.
//!
//! The config is the `config` metadata record and the `config.toml` attachment.

mod foxglove;
mod index;

pub use index::{for_each_message, index, read, Indexed};

use crate::log::{Header, Record, RecordOf};
use cdhrm_kinematics::Chain;
use cdhrm_shared::dataflow::Shown;
use cdhrm_shared::{Config, Fault, FaultDetail, ProcessKind};
use foxglove::*;
use nalgebra::{Rotation3, Vector3};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// 3D at 50 Hz (displays need no more), on any clock: see [`tf_every_ticks`].
pub const TF_HZ: f64 = 50.0;

/// The clock ticks between two sets of frames: 20 at the prototype's 1 kHz, 100 at 5 kHz.
pub fn tf_every_ticks(config: &Config) -> u64 {
    (config.clock.rate_hz / TF_HZ).round().max(1.0) as u64
}
/// The per-tick topics at 100 Hz on the 1 kHz clock. At every tick, as JSON, the view
/// was three times the size of the run log (6 MB per second of run) and its encoding
/// took the recorder 65 % of a core at lockstep speed; the run log keeps every sample.
pub const TOPIC_EVERY_TICKS: u64 = 10;

/// The true arm's cables go to `/scene` at every this many ticks (10 Hz at 1 kHz): a
/// line strip per cable, hole to hole, is several kB of JSON.
pub const CABLES_EVERY_TICKS: u64 = 100;

/// The well-known schemas this file uses, by name; their JSON schema is the part of
/// Foxglove's that these messages fill in.
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
pub const LOG: &str = "foxglove.Log";

/// The per-topic channels (record kind, topic), in the data flow's order: each topic the
/// table ([`cdhrm_shared::dataflow`]) shows on a channel of its own.
pub static TOPICS: std::sync::LazyLock<Vec<(&'static str, &'static str)>> = std::sync::LazyLock::new(|| {
    cdhrm_shared::dataflow::DATAFLOW
        .iter()
        .filter_map(|flow| match flow.shown {
            Shown::Channel(channel) => Some((crate::log::record_kind(flow.topic), channel)),
            Shown::Log | Shown::No => None,
        })
        .collect()
});

pub type McapError = mcap::McapError;

/// Why the view could not write a message.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("MCAP: {0}")]
    Mcap(#[from] McapError),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("live view: {0}")]
    Live(String),
}

/// Where the view's messages go: an MCAP file ([`McapSink`]) or a live server
/// (`cdhrm-view`'s Foxglove WebSocket). The messages and their decimation are the view's,
/// the same for both.
pub trait Sink {
    /// Open a channel of JSON messages on `topic` with the JSON schema `schema`, named
    /// `schema_name`; its id (0, 1, ... in the order opened).
    fn channel(&mut self, topic: &str, schema_name: &str, schema: &Value) -> Result<u16, ViewError>;
    /// Whether anybody takes `channel`'s messages now (a live view: a client subscribed);
    /// nothing is built for a channel nobody takes.
    fn wanted(&self, _channel: u16) -> bool {
        true
    }
    /// Whether the static scene should go out again (a live client subscribed to it after
    /// it was sent).
    fn scene_wanted_again(&self) -> bool {
        false
    }
    fn write(&mut self, channel: u16, time_ns: u64, data: &[u8]) -> Result<(), ViewError>;
}

/// The view into an MCAP file.
pub struct McapSink<W: Write + Seek> {
    writer: mcap::Writer<W>,
    sequence: u32,
}

impl<W: Write + Seek> Sink for McapSink<W> {
    fn channel(&mut self, topic: &str, schema_name: &str, schema: &Value) -> Result<u16, ViewError> {
        let id = self.writer.add_schema(schema_name, "jsonschema", schema.to_string().as_bytes())?;
        Ok(self.writer.add_channel(id, topic, "json", &BTreeMap::new())?)
    }

    fn write(&mut self, channel: u16, time_ns: u64, data: &[u8]) -> Result<(), ViewError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        Ok(self.writer.write_to_known_channel(&header, data)?)
    }
}

/// The run as MCAP: the view into a file.
pub type McapLog<W> = View<McapSink<W>>;

/// The run as the tools show it: per-topic channels, frames, scene and log, built from
/// run-log records and written to a [`Sink`].
pub struct View<S: Sink> {
    sink: S,
    chain: Chain,
    /// The arm hal-sim simulates (as built, where the config says so): the true frames
    /// and cables are drawn on it, the desired ones on the drawing the controller knows.
    true_chain: Chain,
    config: Config,
    period_ns: u64,
    /// Channel id per record kind, in TOPICS order.
    topics: Vec<u16>,
    tf: u16,
    scene: u16,
    log: u16,
    scene_sent: bool,
    /// A sample's angles did not fit the config's arm.
    arm_mismatch: bool,
    /// Ticks between two sets of frames (TF_HZ on this clock).
    tf_every: u64,
    /// The true and the desired arm's frames as last sent, with their names.
    true_frames: FrameSet,
    desired_frames: FrameSet,
    /// Each process's last state and fault, to log only their changes.
    states: BTreeMap<u8, (u8, u32)>,
    /// Reused: a sample as serialised, the message made of it, a status's errors.
    buffer: Vec<u8>,
    message: Vec<u8>,
    error: Vec<f64>,
    /// Reused for the cables' lines: every cable's points end to end, and where each
    /// cable's end.
    cable_points: Vec<Vector3<f64>>,
    cable_ends: Vec<usize>,
    pub messages: u64,
}

impl<W: Write + Seek> View<McapSink<W>> {
    /// Start the file with its channels, the config as metadata and as an attachment.
    pub fn new(out: W, header: &Header, config: &Config) -> Result<Self, ViewError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("cdhrm-record {}", header.software_version))
            .use_chunks(false)
            .create(out)?;
        let fields = BTreeMap::from([
            ("config_toml".to_string(), header.config_toml.clone()),
            ("software_version".to_string(), header.software_version.clone()),
            ("domain".to_string(), header.domain.clone()),
            ("lockstep".to_string(), header.lockstep.to_string()),
            ("format_version".to_string(), header.format_version.to_string()),
        ]);
        writer.write_metadata(&mcap::records::Metadata { name: "config".into(), metadata: fields })?;
        writer.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: "config.toml".into(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(header.config_toml.as_bytes()),
        })?;
        View::with_sink(McapSink { writer, sequence: 0 }, config)
    }

    /// Flush: readable to here whatever comes next.
    pub fn flush(&mut self) -> Result<(), ViewError> {
        Ok(self.sink.writer.flush()?)
    }

    /// The summary and footer: a complete file.
    pub fn finish(&mut self) -> Result<(), ViewError> {
        self.sink.writer.finish()?;
        Ok(())
    }

    /// The file's writer (after [`View::finish`]).
    pub fn into_inner(self) -> W {
        self.sink.writer.into_inner()
    }
}

impl<S: Sink> View<S> {
    /// The view's channels opened on `sink`.
    pub fn with_sink(mut sink: S, config: &Config) -> Result<Self, ViewError> {
        let mut topics = vec![0; TOPICS.len()];
        for (id, (kind, topic)) in topics.iter_mut().zip(TOPICS.iter()) {
            let schema = json!({"type": "object", "title": format!("cdhrm {kind} sample")});
            *id = sink.channel(topic, &format!("cdhrm.{kind}"), &schema)?;
        }
        let tf = sink.channel("/tf", FRAME_TRANSFORMS, &frame_transforms_schema())?;
        let scene = sink.channel("/scene", SCENE_UPDATE, &scene_update_schema())?;
        let log = sink.channel("/log", LOG, &log_schema())?;
        Ok(Self {
            sink,
            chain: Chain::new(&config.arm),
            true_chain: cdhrm_kinematics::as_built::plant_chain(config),
            config: config.clone(),
            period_ns: config.clock.period_ns(),
            topics,
            tf,
            scene,
            log,
            scene_sent: false,
            arm_mismatch: false,
            tf_every: tf_every_ticks(config),
            true_frames: FrameSet::new("true", config.arm.joints),
            desired_frames: FrameSet::new("desired", config.arm.joints),
            states: BTreeMap::new(),
            buffer: Vec::with_capacity(8192),
            message: Vec::with_capacity(8192),
            error: Vec::with_capacity(cdhrm_shared::MAX_CABLES),
            cable_points: Vec::new(),
            cable_ends: Vec::new(),
            messages: 0,
        })
    }

    /// Whether a record of `kind` would make a message now (a live view: a client wants a
    /// channel it feeds).
    pub fn needs(&self, kind: &str) -> bool {
        if kind == "Supervision" {
            return self.sink.wanted(self.log);
        }
        let Some(index) = TOPICS.iter().position(|(k, _)| *k == kind) else { return false };
        self.sink.wanted(self.topics[index])
            || match kind {
                "Truth" => self.sink.wanted(self.tf) || self.sink.wanted(self.scene),
                "Cable" => self.sink.wanted(self.tf),
                "Health" => self.sink.wanted(self.log),
                _ => false,
            }
    }

    /// Whether `record` would make a message now ([`View::needs`] of its kind).
    pub fn needs_record(&self, record: &RecordOf<'_>) -> bool {
        self.needs(kind_and_tick(record).0)
    }

    /// Whether the run's angles did not fit the config's arm (no frames drawn then).
    pub fn arm_mismatch(&self) -> bool {
        self.arm_mismatch
    }

    /// Write `record` to its topic's channel, and what it shows to `/tf`, `/scene` and
    /// `/log`.
    pub fn record(&mut self, record: &RecordOf<'_>) -> Result<(), ViewError> {
        if let RecordOf::Supervision { tick, level, text, .. } = record {
            return self.supervision_log(*tick, *level, text);
        }
        let (kind, tick) = kind_and_tick(record);
        let Some(index) = TOPICS.iter().position(|(k, _)| *k == kind) else { return Ok(()) };
        let time = tick.saturating_mul(self.period_ns);
        match record {
            RecordOf::Truth { angles, object, stage_m, .. } => {
                if !self.scene_sent || self.sink.scene_wanted_again() {
                    self.scene_sent = true;
                    let scene = self.scene_update(time);
                    self.send(self.scene, time, &scene)?;
                }
                if self.frames("true", tick, angles, *stage_m)? {
                    if let Some((position, held)) = object {
                        self.object(time, position, *held)?;
                    }
                    if tick.is_multiple_of(CABLES_EVERY_TICKS) {
                        self.cables(time)?;
                    }
                }
            }
            RecordOf::Cable { angles, stage_m, .. } => {
                self.frames("desired", tick, angles, stage_m.unwrap_or(0.0))?;
            }
            RecordOf::Health { kind, state, last_fault, fault_cable, .. } => {
                self.health_log(time, *kind, *state, *last_fault, *fault_cable)?;
            }
            _ => {}
        }
        if !shown(record) || !self.sink.wanted(self.topics[index]) {
            return Ok(());
        }
        // Serialised straight into a reused buffer (a JSON value tree per sample cost
        // the lockstep pipeline a fifth of its speed): `{"Kind":{fields}}`, unwrapped.
        self.buffer.clear();
        serde_json::to_writer(&mut self.buffer, record)?;
        let fields = kind.len() + 4..self.buffer.len() - 1;
        self.message.clear();
        if let RecordOf::Status { desired, measured, .. } = record {
            self.error.clear();
            self.error.extend(desired.iter().zip(measured.iter()).map(|(d, m)| d - m));
            self.message.extend_from_slice(b"{\"error\":");
            serde_json::to_writer(&mut self.message, &self.error)?;
            self.message.push(b',');
            self.message.extend_from_slice(&self.buffer[fields.start + 1..fields.end]);
        } else {
            self.message.extend_from_slice(&self.buffer[fields]);
        }
        let message = std::mem::take(&mut self.message);
        let sent = self.send_bytes(self.topics[index], time, &message);
        self.message = message;
        sent
    }

    /// `message` as JSON, serialised into the reused buffer (unless nobody takes it).
    fn send(&mut self, channel: u16, time: u64, message: &impl serde::Serialize) -> Result<(), ViewError> {
        if !self.sink.wanted(channel) {
            return Ok(());
        }
        let mut data = std::mem::take(&mut self.message);
        data.clear();
        let sent = serde_json::to_writer(&mut data, message)
            .map_err(ViewError::from)
            .and_then(|()| self.send_bytes(channel, time, &data));
        self.message = data;
        sent
    }

    fn send_bytes(&mut self, channel: u16, time: u64, data: &[u8]) -> Result<(), ViewError> {
        self.messages += 1;
        self.sink.write(channel, time, data)
    }

    /// Every tube's frame and the end-effector of the arm at `angles`, under `prefix`.
    /// True when they were sent (at most every `tf_every` ticks). Serialised from the
    /// reused frames and frame names: at 50 Hz per arm a vector of transforms with a
    /// `String` per frame name was the view's steadiest allocation.
    fn frames(&mut self, prefix: &'static str, tick: u64, angles: &[f64], stage_m: f64) -> Result<bool, ViewError> {
        if angles.len() != self.chain.angle_count() {
            self.arm_mismatch |= !angles.is_empty();
            return Ok(false);
        }
        if !self.sink.wanted(self.tf) || angles.iter().any(|a| !a.is_finite()) {
            return Ok(false);
        }
        let set = if prefix == "true" { &mut self.true_frames } else { &mut self.desired_frames };
        if set.last_tick.is_some_and(|last| tick < last.saturating_add(self.tf_every)) {
            return Ok(false);
        }
        set.last_tick = Some(tick);
        let chain = if prefix == "true" { &self.true_chain } else { &self.chain };
        chain.frames_into(angles, &mut set.frames);
        // base_link is the world: the insertion stage carries the arm along its x.
        set.frames.translate(&Vector3::new(stage_m, 0.0, 0.0));
        let time = tick.saturating_mul(self.period_ns);
        let set = if prefix == "true" { &self.true_frames } else { &self.desired_frames };
        let mut data = std::mem::take(&mut self.message);
        data.clear();
        let serialised = serde_json::to_writer(&mut data, &FrameTransforms { stamp: Stamp::of(time), set });
        let sent = serialised.map_err(ViewError::from).and_then(|()| self.send_bytes(self.tf, time, &data));
        self.message = data;
        sent.map(|()| true)
    }

    /// The tubes and plates of both arms in their own frames, and the board.
    fn scene_update(&self, time: u64) -> Value {
        let (d, h) = (self.chain.joint_offset(), self.chain.tube_length());
        let tube_diameter = self.config.mechanics.link_diameter_m;
        // The body the planner keeps clear of the scene's obstacles is this thick.
        let plate_diameter = 2.0 * self.config.body_radius_m();
        // A cylinder's axis is z; the tubes run along x.
        let along_x = quaternion(&Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2));
        let cylinder = |x: f64, diameter: f64, length: f64, rgba: [f64; 4]| {
            json!({
                "pose": { "position": { "x": x, "y": 0.0, "z": 0.0 }, "orientation": along_x },
                "size": { "x": diameter, "y": diameter, "z": length },
                "bottom_scale": 1.0, "top_scale": 1.0,
                "color": { "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] },
            })
        };
        let mut entities = Vec::new();
        for (prefix, alpha) in [("true", 1.0), ("desired", 0.3)] {
            for k in 1..=self.chain.joints() {
                entities.push(json!({
                    "timestamp": stamp(time), "frame_id": format!("{prefix}/tube{k}"),
                    "id": format!("{prefix}/tube{k}"), "lifetime": stamp(0), "frame_locked": true,
                    "cylinders": [
                        cylinder(d + h / 2.0, tube_diameter, h, [0.75, 0.75, 0.78, alpha]),
                        cylinder(d, plate_diameter, 2e-3, [0.2, 0.35, 0.6, alpha]),
                        cylinder(d + h, plate_diameter, 2e-3, [0.2, 0.35, 0.6, alpha]),
                    ],
                }));
            }
        }
        let b = &self.config.board;
        entities.push(json!({
            "timestamp": stamp(time), "frame_id": "base_link", "id": "board", "lifetime": stamp(0),
            "frame_locked": true,
            "cubes": [{
                "pose": {
                    "position": { "x": b.distance_m + 0.005, "y": b.center_y_m, "z": b.center_z_m },
                    "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 },
                },
                "size": { "x": 0.01, "y": 12.0 * b.letter_height_m, "z": 4.0 * b.letter_height_m },
                "color": { "r": 0.95, "g": 0.95, "b": 0.9, "a": 0.8 },
            }],
        }));
        let c = &self.config.container;
        if c.present {
            let centre = |i: usize| (c.min_m[i] + c.max_m[i]) / 2.0;
            let size = |i: usize| c.max_m[i] - c.min_m[i];
            entities.push(json!({
                "timestamp": stamp(time), "frame_id": "base_link", "id": "container", "lifetime": stamp(0),
                "frame_locked": true,
                "cubes": [{
                    "pose": {
                        "position": { "x": centre(0), "y": centre(1), "z": centre(2) },
                        "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 },
                    },
                    "size": { "x": size(0), "y": size(1), "z": size(2) },
                    "color": { "r": 0.3, "g": 0.55, "b": 0.85, "a": 0.15 },
                }],
            }));
        }
        entities.extend(self.config.scene.obstacle.iter().map(|o| obstacle_entity(o, time)));
        json!({ "deletions": [], "entities": entities })
    }

    /// Every cable of the true arm (where its frames were just sent), hole to hole, as a
    /// line strip in the base frame. Built from typed structs over reused buffers: as
    /// JSON value trees these were most of the recorder's allocations and page faults in
    /// a soak (a tree of maps per point, 5 times a second).
    fn cables(&mut self, time: u64) -> Result<(), ViewError> {
        if !self.sink.wanted(self.scene) {
            return Ok(());
        }
        self.cable_points.clear();
        self.cable_ends.clear();
        for r in 0..self.chain.cable_count() {
            self.true_chain.cable_path_into(&self.true_frames.frames, r, &mut self.cable_points);
            self.cable_ends.push(self.cable_points.len());
        }
        let update = SceneOf {
            deletions: [],
            entities: [CableEntity {
                timestamp: Stamp::of(time),
                frame_id: "base_link",
                id: "cables",
                lifetime: Stamp::of(0),
                frame_locked: false,
                lines: CableLines { points: &self.cable_points, ends: &self.cable_ends },
            }],
        };
        let mut data = std::mem::take(&mut self.message);
        data.clear();
        let sent = serde_json::to_writer(&mut data, &update)
            .map_err(ViewError::from)
            .and_then(|()| self.send_bytes(self.scene, time, &data));
        self.message = data;
        sent
    }

    /// The scene's object (SET3) where the truth has it: a sphere of its volume, sent
    /// with the true frames (it moves with the gripper once held).
    fn object(&mut self, time: u64, position: &[f64; 3], held: bool) -> Result<(), ViewError> {
        let diameter = 2.0 * (3.0 * self.config.gripper.object_volume_m3 / (4.0 * std::f64::consts::PI)).cbrt();
        let rgba = if held { [0.2, 0.75, 0.3, 1.0] } else { [0.9, 0.5, 0.1, 1.0] };
        let update = SceneOf {
            deletions: [],
            entities: [SphereEntity {
                timestamp: Stamp::of(time),
                frame_id: "base_link",
                id: "object",
                lifetime: Stamp::of(0),
                frame_locked: false,
                spheres: [Sphere {
                    pose: Pose {
                        position: Xyz { x: position[0], y: position[1], z: position[2] },
                        orientation: Xyzw { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
                    },
                    size: Xyz { x: diameter, y: diameter, z: diameter },
                    color: Rgba { r: rgba[0], g: rgba[1], b: rgba[2], a: rgba[3] },
                }],
            }],
        };
        self.send(self.scene, time, &update)
    }

    /// A process's state change or new fault as a `foxglove.Log` line.
    fn health_log(&mut self, time: u64, kind: u8, state: u8, fault: u32, detail: u32) -> Result<(), ViewError> {
        if self.states.insert(kind, (state, fault)) == Some((state, fault)) {
            return Ok(());
        }
        let name = ProcessKind::ALL.into_iter().find(|k| *k as u8 == kind).map_or("?", |k| k.name());
        let state_name = cdhrm_shared::ProcessState::try_from(state).map_or("?".to_string(), |s| format!("{s:?}"));
        let (level, text) = match Fault::from_code(fault).map(|f| (f, f.detail_of(detail))) {
            Some((f, FaultDetail::Cable(cable))) => {
                let on = cdhrm_shared::faults::channel_name(cable, self.config.arm.cables());
                (4, format!("{name}: {state_name}, fault {f} on {on}"))
            }
            Some((f, FaultDetail::OsError(errno))) => {
                (4, format!("{name}: {state_name}, fault {f}: {}", std::io::Error::from_raw_os_error(errno)))
            }
            Some((f, FaultDetail::Contact { part, obstacle })) => {
                let what = cdhrm_shared::scene::contact_text(part, obstacle, &self.config.world_obstacles());
                (4, format!("{name}: {state_name}, fault {f}: {what}"))
            }
            Some((f, FaultDetail::None)) => (4, format!("{name}: {state_name}, fault {f}")),
            None => (2, format!("{name}: {state_name}")),
        };
        let line =
            json!({ "timestamp": stamp(time), "level": level, "message": text, "name": name, "file": "", "line": 0 });
        self.send(self.log, time, &line)
    }
}

impl<S: Sink> View<S> {
    /// A supervision event of the launcher as a `foxglove.Log` line (foxglove's levels:
    /// the note's plus one, 2 info, 3 warning, 4 error).
    fn supervision_log(&mut self, tick: u64, level: u8, text: &str) -> Result<(), ViewError> {
        let time = tick.saturating_mul(self.period_ns);
        let line = json!({
            "timestamp": stamp(time), "level": level.saturating_add(1), "message": text, "name": "launcher",
            "file": "", "line": 0,
        });
        self.send(self.log, time, &line)
    }
}

/// A scene obstacle as one foxglove entity (`obstacle/<name>`), in the base frame: a
/// sphere, a capsule as its cylinder and two end spheres, a box as a cube.
fn obstacle_entity(o: &cdhrm_shared::scene::Obstacle, time: u64) -> Value {
    use cdhrm_shared::scene::Obstacle;
    let colour = json!({ "r": 0.85, "g": 0.45, "b": 0.2, "a": 0.6 });
    let identity = json!({ "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 });
    let at = |p: &[f64; 3]| json!({ "x": p[0], "y": p[1], "z": p[2] });
    let sphere = |p: &[f64; 3], r: f64| json!({ "pose": { "position": at(p), "orientation": identity }, "size": { "x": 2.0 * r, "y": 2.0 * r, "z": 2.0 * r }, "color": colour });
    let (mut spheres, mut cylinders, mut cubes, mut lines) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut strip = |points: Vec<Vector3<f64>>| {
        let points: Vec<Value> = points.iter().map(|p| json!({ "x": p.x, "y": p.y, "z": p.z })).collect();
        lines.push(json!({
            "type": 0, "pose": { "position": at(&[0.0; 3]), "orientation": identity }, "thickness": 0.002,
            "scale_invariant": false, "points": points, "color": colour, "colors": [], "indices": [],
        }));
    };
    match o {
        Obstacle::Sphere { centre_m, radius_m, .. } => spheres.push(sphere(centre_m, *radius_m)),
        Obstacle::Capsule { from_m, to_m, radius_m, .. } => {
            let (a, b) = (Vector3::from(*from_m), Vector3::from(*to_m));
            let axis = b - a;
            // A cylinder's axis is its z: turned onto the capsule's.
            let turn = Rotation3::rotation_between(&Vector3::z(), &axis)
                .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
            let middle: [f64; 3] = ((a + b) / 2.0).into();
            cylinders.push(json!({
                "pose": { "position": at(&middle), "orientation": foxglove::quaternion(&turn) },
                "size": { "x": 2.0 * radius_m, "y": 2.0 * radius_m, "z": axis.norm() },
                "bottom_scale": 1.0, "top_scale": 1.0, "color": colour,
            }));
            spheres.extend([sphere(from_m, *radius_m), sphere(to_m, *radius_m)]);
        }
        Obstacle::Box { min_m, max_m, .. } => {
            let middle: [f64; 3] = std::array::from_fn(|k| (min_m[k] + max_m[k]) / 2.0);
            cubes.push(json!({
                "pose": { "position": at(&middle), "orientation": identity },
                "size": { "x": max_m[0] - min_m[0], "y": max_m[1] - min_m[1], "z": max_m[2] - min_m[2] },
                "color": colour,
            }));
        }
        // The openings as lines: a plate's hole and rim on both faces, a pipe's bore as a
        // circle at every point of its axis joined by four lines along it.
        Obstacle::Plate { centre_m, normal_m, hole_radius_m, outer_radius_m, thickness_m, .. } => {
            let n = Vector3::from(*normal_m).normalize();
            let (u, v) = across(&n);
            for face in [-0.5, 0.5] {
                let middle = Vector3::from(*centre_m) + n * (face * thickness_m);
                for r in [*hole_radius_m, *outer_radius_m] {
                    strip(circle(&middle, &u, &v, r));
                }
            }
        }
        Obstacle::Pipe { path_m, bore_radius_m, .. } => {
            let points: Vec<Vector3<f64>> = path_m.iter().map(|p| Vector3::from(*p)).collect();
            let mut rings = Vec::with_capacity(points.len());
            let mut u = across(&(points[1] - points[0]).normalize()).0;
            for (k, p) in points.iter().enumerate() {
                let before = if k > 0 { (p - points[k - 1]).normalize() } else { Vector3::zeros() };
                let after = if k + 1 < points.len() { (points[k + 1] - p).normalize() } else { Vector3::zeros() };
                let t = (before + after).try_normalize(1e-12).unwrap_or(after);
                // Carried along the axis (parallel transport), so the lines along it
                // do not twist.
                u = (u - t * u.dot(&t)).try_normalize(1e-12).unwrap_or_else(|| across(&t).0);
                let ring = circle(p, &u, &t.cross(&u), *bore_radius_m);
                strip(ring.clone());
                rings.push(ring);
            }
            for quarter in 0..4 {
                strip(rings.iter().map(|ring| ring[quarter * RING_POINTS / 4]).collect());
            }
        }
    }
    json!({
        "timestamp": stamp(time), "frame_id": "base_link", "id": format!("obstacle/{}", o.name()),
        "lifetime": stamp(0), "frame_locked": true, "spheres": spheres, "cylinders": cylinders, "cubes": cubes,
        "lines": lines,
    })
}

/// Points on a drawn circle (the first repeated last).
const RING_POINTS: usize = 24;

/// The circle of radius `r` about `centre` in the plane of `u` and `v`.
fn circle(centre: &Vector3<f64>, u: &Vector3<f64>, v: &Vector3<f64>, r: f64) -> Vec<Vector3<f64>> {
    (0..=RING_POINTS)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / RING_POINTS as f64;
            centre + (u * a.cos() + v * a.sin()) * r
        })
        .collect()
}

/// Two unit vectors across `n` (unit), square to it and to each other.
fn across(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let u = n.cross(&helper).normalize();
    (u, n.cross(&u))
}

/// Whether `record` goes to its topic's channel: the per-tick topics every
/// TOPIC_EVERY_TICKS (their full rate is in the run log), the sparse ones (pose
/// estimates, Health, the tracker's) always.
pub fn shown(record: &RecordOf<'_>) -> bool {
    match record {
        RecordOf::Pose { .. } | RecordOf::Health { .. } | RecordOf::Tip { .. } => true,
        // No topic channel of its own: the launcher's lines on `/log`.
        RecordOf::Supervision { .. } | RecordOf::Link { .. } => false,
        _ => kind_and_tick(record).1.is_multiple_of(TOPIC_EVERY_TICKS),
    }
}

/// A record's kind (its variant's name) and tick.
fn kind_and_tick(record: &RecordOf<'_>) -> (&'static str, u64) {
    match record {
        RecordOf::Feedback { tick, .. } => ("Feedback", *tick),
        RecordOf::Truth { tick, .. } => ("Truth", *tick),
        RecordOf::Command { tick, .. } => ("Command", *tick),
        RecordOf::Status { tick, .. } => ("Status", *tick),
        RecordOf::Task { tick, .. } => ("Task", *tick),
        RecordOf::Cable { tick, .. } => ("Cable", *tick),
        RecordOf::Pose { tick, .. } => ("Pose", *tick),
        RecordOf::Health { tick, .. } => ("Health", *tick),
        RecordOf::Supervision { tick, .. } => ("Supervision", *tick),
        RecordOf::Link { .. } => ("Link", 0),
        RecordOf::Tip { tick, .. } => ("Tip", *tick),
    }
}

/// A record's kind, its tick and its fields as JSON (serde's externally tagged form,
/// unwrapped).
pub fn split(record: &RecordOf<'_>) -> (&'static str, u64, Value) {
    let value = serde_json::to_value(record).unwrap_or(Value::Null);
    let (kind, fields) = match value {
        Value::Object(map) => map.into_iter().next().unwrap_or((String::new(), Value::Null)),
        _ => (String::new(), Value::Null),
    };
    let kind = TOPICS.iter().find(|(k, _)| *k == kind).map_or("", |(k, _)| *k);
    let tick = fields.get("tick").and_then(Value::as_u64).unwrap_or(0);
    (kind, tick, fields)
}

/// The record a per-topic message of `kind` holds (what `cdhrm-report` reads back).
pub fn record_of(kind: &str, fields: &[u8]) -> Option<Record> {
    let fields: Value = serde_json::from_slice(fields).ok()?;
    let mut wrapped = serde_json::Map::new();
    wrapped.insert(kind.to_string(), fields);
    serde_json::from_value(Value::Object(wrapped)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdhrm_shared::messages::SimTruth;

    #[test]
    fn frames_go_at_fifty_hertz_on_any_clock() {
        for rate_hz in [1000.0, 5000.0, 200.0] {
            let mut config = Config::default();
            config.clock.rate_hz = rate_hz;
            let chain = Chain::new(&config.arm);
            let sink = McapSink {
                writer: mcap::WriteOptions::new().use_chunks(false).create(std::io::Cursor::new(Vec::new())).unwrap(),
                sequence: 0,
            };
            let mut view = View::with_sink(sink, &config).unwrap();
            let seconds = 2.0;
            for tick in 0..(seconds * rate_hz) as u64 {
                let mut truth = SimTruth::zeroed();
                (truth.tick, truth.cable_count, truth.angle_count) = (tick, 15, chain.angle_count() as u32);
                view.record(&RecordOf::from(&truth)).unwrap();
            }
            view.finish().unwrap();
            let bytes = view.into_inner().into_inner();
            let frames =
                mcap::MessageStream::new(&bytes).unwrap().filter(|m| m.as_ref().unwrap().channel.topic == "/tf");
            let hz = frames.count() as f64 / seconds;
            assert!((hz - TF_HZ).abs() <= 1.0, "{hz} Hz of frames at a {rate_hz} Hz clock");
        }
    }

    #[test]
    fn the_true_frames_are_drawn_on_the_arm_hal_sim_simulates_and_the_desired_on_the_drawing() {
        let mut config = Config::default();
        config.plant.as_built = Some(cdhrm_shared::config::AsBuiltConfig { seed: 7, ..Default::default() });
        let (drawn, built) = (Chain::new(&config.arm), cdhrm_kinematics::as_built::plant_chain(&config));
        let angles: Vec<f64> = (0..drawn.angle_count()).map(|m| 0.2 * (m as f64).sin()).collect();
        let sink = McapSink {
            writer: mcap::WriteOptions::new().use_chunks(false).create(std::io::Cursor::new(Vec::new())).unwrap(),
            sequence: 0,
        };
        let mut view = View::with_sink(sink, &config).unwrap();
        let mut truth = SimTruth::zeroed();
        (truth.cable_count, truth.angle_count) = (15, drawn.angle_count() as u32);
        truth.angles[..angles.len()].copy_from_slice(&angles);
        view.record(&RecordOf::from(&truth)).unwrap();
        view.record(&RecordOf::Cable {
            tick: 0,
            planner_ns: 0,
            received_ns: 0,
            published_ns: 0,
            displacement: vec![0.0; 15].into(),
            rate: vec![0.0; 15].into(),
            angles: angles.clone().into(),
            reachable: true,
            rate_limited: false,
            position_error: 0.0,
            solve_ns: 0,
            stage_m: None,
        })
        .unwrap();
        view.finish().unwrap();
        let bytes = view.into_inner().into_inner();
        let mut tips = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).filter(|m| m.channel.topic == "/tf") {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            for t in v["transforms"].as_array().unwrap() {
                let name = t["child_frame_id"].as_str().unwrap().to_string();
                if name.ends_with("/end_effector") {
                    tips.insert(name, ["x", "y", "z"].map(|c| t["translation"][c].as_f64().unwrap()));
                }
            }
        }
        let off = |name: &str, chain: &Chain| (Vector3::from(tips[name]) - chain.forward(&angles).position).norm();
        assert!(off("true/end_effector", &built) < 1e-12 && off("desired/end_effector", &drawn) < 1e-12, "{tips:?}");
        assert!(off("true/end_effector", &drawn) > 1e-6, "the built arm's tip is not the drawing's");
    }

    #[test]
    fn index_makes_a_torn_or_finished_recording_chunked_and_indexed() {
        let config = Config::default();
        let header = Header {
            software_version: "test".into(),
            format_version: crate::log::FORMAT_VERSION,
            domain: "d".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: config.to_toml_string(),
        };
        let dir = std::env::temp_dir().join(format!("cdhrm-index-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let mut log =
            McapLog::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap()), &header, &config).unwrap();
        let chain = Chain::new(&config.arm);
        for tick in 0..5000 {
            let mut truth = SimTruth::zeroed();
            (truth.tick, truth.cable_count, truth.angle_count) = (tick, 15, chain.angle_count() as u32);
            log.record(&RecordOf::from(&truth)).unwrap();
        }
        log.finish().unwrap();
        let written = log.messages;
        drop(log);
        let recorded = std::fs::read(&path).unwrap();
        assert!(mcap::Summary::read(&recorded).unwrap().unwrap().chunk_indexes.is_empty(), "written unchunked");
        let torn = dir.join("torn.mcap");
        std::fs::write(&torn, &recorded[..recorded.len() / 2]).unwrap();

        let done = index(&path).unwrap();
        assert_eq!((done.messages, done.torn), (written, None));
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(summary.chunk_indexes.len() > 1);
        assert!(summary.attachment_indexes.iter().any(|a| a.name == "config.toml"));
        let before: Vec<_> = mcap::MessageStream::new(&recorded).unwrap().map(|m| m.unwrap()).collect();
        let after: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
        assert_eq!(before.len(), after.len());
        for (b, a) in before.iter().zip(&after) {
            assert_eq!((&b.channel.topic, b.log_time, &b.data), (&a.channel.topic, a.log_time, &a.data));
        }

        // A torn file keeps every complete record, and is complete afterwards.
        let done = index(&torn).unwrap();
        assert!(done.torn.is_some());
        assert!(done.messages > written / 3 && done.messages < written, "{} of {written}", done.messages);
        let bytes = std::fs::read(&torn).unwrap();
        assert!(mcap::Summary::read(&bytes).unwrap().is_some());
        assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count() as u64, done.messages);

        // Not an MCAP: an error, the file untouched, no temporary left.
        let junk = dir.join("junk.mcap");
        std::fs::write(&junk, b"not an mcap").unwrap();
        assert!(index(&junk).is_err());
        assert_eq!(std::fs::read(&junk).unwrap(), b"not an mcap");
        assert!(!dir.join("junk.mcap.indexing").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_scene_holds_the_container_and_follows_the_object() {
        use cdhrm_shared::scene::Obstacle;
        let mut config = Config::default();
        (config.container.present, config.gripper.present) = (true, true);
        config.scene.obstacle = vec![
            Obstacle::Capsule { name: "post".into(), from_m: [0.4, 0.2, -0.3], to_m: [0.4, 0.2, 0.1], radius_m: 0.02 },
            Obstacle::Box { name: "crate".into(), min_m: [0.5, -0.3, -0.4], max_m: [0.6, -0.2, -0.3] },
            Obstacle::Plate {
                name: "bulkhead".into(),
                centre_m: [0.3, 0.0, 0.0],
                normal_m: [1.0, 0.0, 0.0],
                hole_radius_m: 0.1,
                outer_radius_m: 0.3,
                thickness_m: 0.01,
            },
            Obstacle::Pipe {
                name: "pipe".into(),
                path_m: vec![[0.7, 0.0, 0.0], [0.9, 0.0, 0.0], [0.9, 0.2, 0.0]],
                bore_radius_m: 0.06,
                wall_m: 0.005,
            },
        ];
        let header = Header {
            software_version: "test".into(),
            format_version: crate::log::FORMAT_VERSION,
            domain: "d".into(),
            lockstep: true,
            started_unix_s: 0.0,
            config_toml: config.to_toml_string(),
        };
        let mut log = McapLog::new(std::io::Cursor::new(Vec::new()), &header, &config).unwrap();
        let chain = Chain::new(&config.arm);
        for tick in 0..45 {
            let mut truth = SimTruth::zeroed();
            (truth.tick, truth.cable_count, truth.angle_count) = (tick, 15, chain.angle_count() as u32);
            (truth.object_present, truth.object_grasped) = (1, u8::from(tick >= 40));
            truth.object_position = [0.5, 0.0, -0.4 + tick as f64 * 1e-3];
            log.record(&RecordOf::from(&truth)).unwrap();
        }
        log.finish().unwrap();
        let bytes = log.into_inner().into_inner();
        let scenes: Vec<Value> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == "/scene")
            .map(|m| serde_json::from_slice(&m.data).unwrap())
            .collect();
        let ids = |s: &Value| -> Vec<String> {
            s["entities"].as_array().unwrap().iter().map(|e| e["id"].as_str().unwrap().to_string()).collect()
        };
        assert!(ids(&scenes[0]).contains(&"container".to_string()), "{:?}", ids(&scenes[0]));
        // The obstacles as the config has them: the post's cylinder stood on its axis
        // between its end spheres, the crate a cube.
        let entity =
            |id: &str| scenes[0]["entities"].as_array().unwrap().iter().find(|e| e["id"] == id).unwrap().clone();
        let post = entity("obstacle/post");
        let cylinder = &post["cylinders"][0];
        assert_eq!((cylinder["size"]["x"].as_f64(), cylinder["size"]["z"].as_f64()), (Some(0.04), Some(0.4)));
        assert!((cylinder["pose"]["position"]["z"].as_f64().unwrap() + 0.1).abs() < 1e-12);
        assert!((cylinder["pose"]["orientation"]["w"].as_f64().unwrap() - 1.0).abs() < 1e-12, "z is its axis already");
        assert_eq!(post["spheres"].as_array().unwrap().len(), 2);
        let crate_ = entity("obstacle/crate");
        assert!((crate_["cubes"][0]["size"]["x"].as_f64().unwrap() - 0.1).abs() < 1e-12, "{crate_}");
        // The openings as lines: the plate's hole and rim on both faces, every point on
        // its circle; the pipe's bore a circle at each of its 3 points, and 4 lines along.
        let point =
            |p: &Value| Vector3::new(p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap(), p["z"].as_f64().unwrap());
        let plate = entity("obstacle/bulkhead");
        let loops = plate["lines"].as_array().unwrap();
        assert_eq!(loops.len(), 4);
        for (k, r) in [(0, 0.1), (1, 0.3), (2, 0.1), (3, 0.3)] {
            for p in loops[k]["points"].as_array().unwrap() {
                let p = point(p);
                assert!(((p.y * p.y + p.z * p.z).sqrt() - r).abs() < 1e-12 && (p.x - 0.3).abs() <= 0.005 + 1e-12);
            }
        }
        let pipe = entity("obstacle/pipe");
        let lines = pipe["lines"].as_array().unwrap();
        assert_eq!(lines.len(), 3 + 4);
        let along = lines[3]["points"].as_array().unwrap();
        assert_eq!(along.len(), 3);
        assert!((point(&along[0]) - Vector3::new(0.7, 0.0, 0.0)).norm() - 0.06 < 1e-12);
        // The object with every /tf of the truth: ticks 0, 20 and 40, held at the last.
        let cables: Vec<&Value> = scenes.iter().filter(|s| ids(s) == ["cables"]).collect();
        assert_eq!(cables.len(), 1, "tick 0 (then every CABLES_EVERY_TICKS)");
        let strips = cables[0]["entities"][0]["lines"].as_array().unwrap();
        assert_eq!(strips.len(), 15);
        // Cable 1 ends a tube past joint 1: the base plate's hole, the hole after the
        // joint, the plate it ends at; cable 15 crosses all five joints.
        assert_eq!(strips[0]["points"].as_array().unwrap().len(), 3);
        assert_eq!(strips[14]["points"].as_array().unwrap().len(), 11);
        // Field for field the message the JSON value tree made (now written from typed
        // structs over reused buffers).
        let frames = chain.frames(&vec![0.0; chain.angle_count()]);
        let point = |p: Vector3<f64>| json!({ "x": p.x, "y": p.y, "z": p.z });
        let expected: Vec<Value> = (0..15)
            .map(|r| {
                json!({
                    "type": 0,
                    "pose": { "position": { "x": 0.0, "y": 0.0, "z": 0.0 },
                              "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 } },
                    "thickness": 0.0015, "scale_invariant": false,
                    "points": chain.cable_path(&frames, r).into_iter().map(point).collect::<Vec<_>>(),
                    "color": { "r": 0.85, "g": 0.2, "b": 0.2, "a": 1.0 }, "colors": [], "indices": [],
                })
            })
            .collect();
        assert_eq!(strips, &expected);
        let entity = &cables[0]["entities"][0];
        assert_eq!(
            (&entity["frame_id"], &entity["id"], &entity["frame_locked"], &entity["lifetime"]),
            (&json!("base_link"), &json!("cables"), &json!(false), &json!({ "sec": 0, "nsec": 0 }))
        );
        assert_eq!(cables[0]["deletions"], json!([]));
        let objects: Vec<&Value> = scenes.iter().filter(|s| ids(s) == ["object"]).collect();
        assert_eq!(objects.len(), 3);
        let sphere = &objects[2]["entities"][0]["spheres"][0];
        assert!((sphere["pose"]["position"]["z"].as_f64().unwrap() - (-0.36)).abs() < 1e-12);
        assert_eq!(sphere["color"]["g"].as_f64(), Some(0.75), "green once held");
    }
}
