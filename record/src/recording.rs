//! `sonotree run --record FILE.mcap`: the run as an MCAP file that Foxglove
//! and the mcap Python package open without configuration, and that
//! `sonotree replay` drives the same procedure from.
//!
//! Images are protobuf foxglove.RawImage (raw pixels); every other channel
//! is JSON with a JSON Schema, transforms, logs and the vessel path in the
//! Foxglove well-known schemas. Chunks are zstd-compressed, closed at 1 MiB and at
//! every simulated second, and flushed to the file then, so a killed run
//! leaves every message up to the last complete chunk readable.
//!
//! `sonotree run --live` serves the same messages over the Foxglove WebSocket
//! protocol ([`crate::live`]): the writer hands each to the file and to the
//! server alike ([`Outputs`]), with or without a file.
//!
//! The tick loop only moves what changed (status transitions, the
//! blackboard entries written, new events, the tick's driver calls, frames
//! by `Arc`) into a batch that a writer thread encodes, compresses and
//! writes; batches are reused, so the loop allocates nothing for them.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions, Writer};
use serde_json::{Value as Json, json};
use sonotree_drivers::record::{Call, DriverEvent, FrameRec, Pose, Reply, RigDescription};
use sonotree_engine::event::{Event, EventKind};
use sonotree_engine::run::Runner;
use sonotree_engine::tree::{NodeStatus, Tree};
use sonotree_engine::value::Value;
use sonotree_skills::Rig;

use crate::live::{Live, LiveView};
use crate::rawimage::{self, RawImage};

/// Chunk size at which a chunk is closed regardless of time.
pub const CHUNK_SIZE_BYTES: u64 = 1 << 20;
/// Simulated time after which the open chunk is closed and flushed.
pub const FLUSH_EVERY_S: f64 = 1.0;
/// Ticks handed to the writer at once: one wake-up of the writer thread per
/// batch instead of per tick (32 ms at 1 kHz; a batch is also handed over
/// whenever a flush is due, so the crash guarantee keeps its timing).
pub const BATCH_TICKS: usize = 32;
/// The batch when the run is served live: a message waits for its batch, so
/// 32 ticks would hold a live view 16 ms behind on average; 4 ms costs more
/// wake-ups of the writer, which a live view is worth.
pub const LIVE_BATCH_TICKS: usize = 4;
/// Batches the writer hands back for reuse; beyond these it drops them itself.
const SPARE_BATCHES: usize = 4;
/// Ticks the writer may fall behind before the tick loop waits for it
/// (10 s at 1 kHz: a stalled disk slows the run rather than eating memory).
pub const QUEUE_TICKS: usize = 10_000;
/// zstd level 1: frames dominate the bytes and compress little better at
/// higher levels, which cost twice the time.
pub const ZSTD_LEVEL: u32 = 1;

pub mod topic {
    pub const STATUS: &str = "/tree/status";
    pub const BLACKBOARD: &str = "/blackboard";
    pub const GUARD_EVENTS: &str = "/guard_events";
    pub const EVENTS: &str = "/events";
    /// Real-time runs: the tick at which each node's off-thread work landed.
    pub const WORK_LANDED: &str = "/work/landed";
    pub const CALLS: &str = "/drivers/calls";
    pub const RIG: &str = "/drivers/rig";
    pub const ARM: &str = "/drivers/arm";
    pub const WRENCH: &str = "/drivers/wrench";
    pub const FSR: &str = "/drivers/fsr";
    pub const IMU: &str = "/drivers/imu";
    /// Seed 004's tool rig (a rig with one alone): the tool IMU's and the ESU's new readings.
    pub const TOOL_IMU: &str = "/drivers/tool_imu";
    pub const ESU: &str = "/drivers/esu";
    pub const BMODE: &str = "/probe/bmode";
    pub const DOPPLER: &str = "/probe/doppler";
    pub const XPLANE: &str = "/probe/xplane";
    pub const TF: &str = "/tf";
    pub const COMMANDS: &str = "/commands";
    pub const REPORT: &str = "/report";
    /// The vessel centre of each new B-mode frame in the base frame (a
    /// procedure that publishes `vessel_center` and a probe pose only).
    pub const VESSEL_PATH: &str = "/vessel_path";
}

/// What goes into the file's `sonotree` metadata record (and what replay reads back).
pub struct RunInfo<'a> {
    pub procedure: &'a str,
    pub procedure_file: &'a str,
    pub procedure_text: &'a str,
    pub procedure_sha256: &'a str,
    pub scenario: Option<&'a str>,
    pub seed: Option<u64>,
    pub period_s: f64,
    pub max_time_s: f64,
    pub overrides: &'a [(String, String)],
    /// The files skills read (models), with their sha256: a replay with
    /// another file is a divergence.
    pub data_files: &'a [sonotree_engine::load::DataFile],
}

#[derive(Clone, Copy)]
struct Channels {
    status: u16,
    blackboard: u16,
    guard_events: u16,
    events: u16,
    work_landed: u16,
    calls: u16,
    rig: u16,
    arm: u16,
    wrench: u16,
    fsr: u16,
    imu: u16,
    bmode: u16,
    doppler: u16,
    xplane: u16,
    tf: u16,
    commands: u16,
    report: u16,
    vessel_path: Option<u16>,
    tool_imu: Option<u16>,
    esu: Option<u16>,
}

/// One tick of a batch: its entries in the batch's lists end at these offsets.
struct TickSpan {
    tick: u64,
    t_s: f64,
    transitions: usize,
    blackboard: usize,
    events: usize,
    calls: usize,
}

/// What some ticks changed, as the tick loop hands it to the writer thread.
#[derive(Default)]
struct Batch {
    ticks: Vec<TickSpan>,
    /// (node id, old, new).
    transitions: Vec<(u32, NodeStatus, NodeStatus)>,
    /// Blackboard entries written (slot, value).
    blackboard: Vec<(u32, Value)>,
    events: Vec<Event>,
    calls: Vec<DriverEvent>,
}

impl Batch {
    fn clear(&mut self) {
        self.ticks.clear();
        self.transitions.clear();
        self.blackboard.clear();
        self.events.clear();
        self.calls.clear();
    }
}

enum ToWriter {
    Ticks(Batch),
    Finish { t_s: f64, report: Json },
}

/// The tick loop's side of a recording.
pub struct Recorder {
    /// The live server's URL and subscriptions, when the run is served live.
    pub live: Option<LiveView>,
    /// Ticks per hand-over to the writer.
    batch_ticks: usize,
    tx: Option<SyncSender<ToWriter>>,
    writer: Option<JoinHandle<Result<u64, String>>>,
    /// Batches the writer is done with, to fill again.
    spare: Receiver<Batch>,
    batch: Batch,
    /// Simulated time of the last hand-over at a due flush.
    handed_flush_s: f64,
    prev_status: Vec<NodeStatus>,
    bb_writes: u64,
    events_seen: usize,
}

/// Where a recording goes: an MCAP file, a live Foxglove server, or both.
pub struct Outputs<'a> {
    pub file: Option<&'a Path>,
    pub live: Option<Live>,
}

/// The writer's outlets: every schema, channel and message goes to the file
/// and to the live server that are there, with the same ids.
struct Outlets {
    file: Option<Writer<BufWriter<File>>>,
    live: Option<Live>,
    /// Schemas by id (name, encoding, data), which a live channel advertises.
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// Ids given without a file (the file's writer numbers them with one).
    next_schema: u16,
    next_channel: u16,
}

impl Outlets {
    fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16, String> {
        let id = match &mut self.file {
            Some(w) => w.add_schema(name, encoding, data).map_err(err_text)?,
            None => {
                self.next_schema += 1;
                self.next_schema
            }
        };
        self.schemas.insert(id, (name.to_string(), encoding.to_string(), data.to_vec()));
        Ok(id)
    }

    fn add_channel(&mut self, schema: u16, topic: &str, encoding: &str) -> Result<u16, String> {
        let id = match &mut self.file {
            Some(w) => w.add_channel(schema, topic, encoding, &BTreeMap::new()).map_err(err_text)?,
            None => {
                self.next_channel += 1;
                self.next_channel
            }
        };
        if let (Some(live), Some(schema)) = (&mut self.live, self.schemas.get(&schema)) {
            live.add_channel(id, topic, encoding, schema)?;
        }
        Ok(id)
    }

    fn write(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), String> {
        if let Some(live) = &self.live {
            live.log(header.channel_id, header.log_time, data);
        }
        match &mut self.file {
            Some(w) => w.write_to_known_channel(header, data).map_err(err_text),
            None => Ok(()),
        }
    }

    fn flush(&mut self) -> Result<(), String> {
        self.file.as_mut().map_or(Ok(()), |w| w.flush().map_err(err_text))
    }

    /// Close the file (its summary and footer) and stop the live server.
    fn finish(&mut self) -> Result<(), String> {
        if let Some(live) = self.live.take() {
            live.stop();
        }
        self.file.as_mut().map_or(Ok(()), |w| w.finish().map(|_| ()).map_err(err_text))
    }
}

/// The writer thread's side: the outlets and what it has written.
struct Sink {
    out: Outlets,
    ch: Channels,
    seq: u32,
    paths: Vec<String>,
    bb_names: Vec<String>,
    /// Each blackboard entry's last written text, by slot.
    bb_prev: Vec<Option<String>>,
    last_flush_s: f64,
    last_seq: BTreeMap<(&'static str, usize), u64>,
    t_flange_probe: Option<Pose>,
    /// The tool tip on the tool arm's flange (seed 004's tool arm).
    t_flange_tool: Option<Pose>,
    t_probe_image: Option<Pose>,
    path: Option<VesselPath>,
    /// foxglove.PointCloud's schema, and the channel of each point-set entry
    /// written so far (`/points/<entry>`), by slot.
    cloud_schema: u16,
    clouds: BTreeMap<u32, u16>,
    buf: Vec<u8>,
    messages: u64,
}

/// The vessel path for Foxglove's 3D panel: at each new B-mode frame, the
/// vessel centre the tracker holds (`vessel_center`, while
/// `vessel_visible`) mapped into the base frame through the skills' fused
/// kinematics (`t_base_probe_fused`, green) and encoder kinematics
/// (`t_base_probe_raw`, red), the two reconstructions seed 003 compares. Each
/// point is its own scene entity that never expires, so the path builds up
/// beside the images without configuring the panel.
struct VesselPath {
    center: usize,
    visible: Option<usize>,
    fused: Option<usize>,
    raw: Option<usize>,
    geometry: sonotree_drivers::ImageGeometry,
    /// The entries' current values, as the blackboard writes set them.
    now_center: Option<[f64; 2]>,
    now_visible: bool,
    now_fused: Option<nalgebra::Isometry3<f64>>,
    now_raw: Option<nalgebra::Isometry3<f64>>,
    points: u64,
}

/// Sphere diameter of a path point in Foxglove, m.
const PATH_POINT_M: f64 = 0.001;

impl VesselPath {
    /// For a procedure with `vessel_center` and a probe pose entry, on a rig with a probe.
    fn new(bb_names: &[String], rig: &RigDescription) -> Option<VesselPath> {
        let slot = |name: &str| bb_names.iter().position(|n| n == name);
        let (fused, raw) = (slot("t_base_probe_fused"), slot("t_base_probe_raw"));
        if fused.is_none() && raw.is_none() {
            return None;
        }
        let visible = slot("vessel_visible");
        Some(VesselPath {
            center: slot("vessel_center")?,
            visible,
            fused,
            raw,
            geometry: rig.probe.as_ref()?.geometry(),
            now_center: None,
            // A tracker that publishes no visibility: its estimate is its word.
            now_visible: visible.is_none(),
            now_fused: None,
            now_raw: None,
            points: 0,
        })
    }

    fn write(&mut self, slot: usize, v: &Value) {
        match v {
            Value::ImagePoint(c) if slot == self.center => self.now_center = Some(*c),
            Value::Bool(b) if Some(slot) == self.visible => self.now_visible = *b,
            Value::Pose(p) if Some(slot) == self.fused => self.now_fused = Some(*p),
            Value::Pose(p) if Some(slot) == self.raw => self.now_raw = Some(*p),
            _ => {}
        }
    }

    /// The scene entities of a new frame at `t_s`: the centre through each pose known.
    fn entities(&mut self, t_s: f64) -> Vec<msg::SceneEntity> {
        let Some([u, v]) = self.now_center.filter(|_| self.now_visible) else { return vec![] };
        let in_probe = self.geometry.pixel_to_probe(u, v);
        self.points += 1;
        let n = self.points;
        [("fused", self.now_fused, [0.1, 0.75, 0.25]), ("raw", self.now_raw, [0.85, 0.15, 0.15])]
            .into_iter()
            .filter_map(|(kind, pose, [r, g, b])| {
                let p = pose? * in_probe;
                Some(msg::SceneEntity::sphere(
                    t_s,
                    format!("{kind}/{n}"),
                    [p.x, p.y, p.z],
                    PATH_POINT_M,
                    [r, g, b, 1.0],
                ))
            })
            .collect()
    }
}

use sonotree_drivers::record::stamp_ns as ns;

fn stamp(t_s: f64) -> Json {
    let n = ns(t_s);
    json!({ "sec": n / 1_000_000_000, "nsec": n % 1_000_000_000 })
}

fn err_text<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Schemas: the Foxglove ones as published in foxglove/schemas (JSON Schema flavour).
fn time_schema() -> Json {
    json!({ "type": "object", "properties": { "sec": { "type": "integer", "minimum": 0 }, "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 } } })
}

fn frame_transforms_schema() -> Json {
    let vec3 = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } });
    let quat = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } });
    json!({
        "title": "foxglove.FrameTransforms", "description": "An array of FrameTransform messages", "type": "object",
        "properties": { "transforms": { "type": "array", "items": {
            "title": "foxglove.FrameTransform", "type": "object",
            "properties": {
                "timestamp": time_schema(),
                "parent_frame_id": { "type": "string" },
                "child_frame_id": { "type": "string" },
                "translation": vec3,
                "rotation": quat
            }
        } } }
    })
}

fn log_schema() -> Json {
    json!({
        "title": "foxglove.Log", "description": "A log message", "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "level": { "type": "integer", "oneOf": [
                { "title": "UNKNOWN", "const": 0 }, { "title": "DEBUG", "const": 1 }, { "title": "INFO", "const": 2 },
                { "title": "WARNING", "const": 3 }, { "title": "ERROR", "const": 4 }, { "title": "FATAL", "const": 5 }
            ] },
            "message": { "type": "string" },
            "name": { "type": "string" },
            "file": { "type": "string" },
            "line": { "type": "integer", "minimum": 0 },
            // Not foxglove.Log's: a guard violation's hazard ids (of the site's register).
            "hazards": { "type": "array", "items": { "type": "string" } }
        }
    })
}

/// foxglove.SceneUpdate with the fields the vessel path fills (spheres).
fn scene_update_schema() -> Json {
    let vec3 = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } });
    let quat = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } });
    let color = json!({ "type": "object", "properties": { "r": { "type": "number" }, "g": { "type": "number" }, "b": { "type": "number" }, "a": { "type": "number" } } });
    let any_array = json!({ "type": "array", "items": {} });
    json!({
        "title": "foxglove.SceneUpdate", "description": "An update to the entities displayed in a 3D scene", "type": "object",
        "properties": {
            "deletions": any_array,
            "entities": { "type": "array", "items": {
                "title": "foxglove.SceneEntity", "type": "object",
                "properties": {
                    "timestamp": time_schema(),
                    "frame_id": { "type": "string" },
                    "id": { "type": "string" },
                    "lifetime": time_schema(),
                    "frame_locked": { "type": "boolean" },
                    "metadata": any_array, "arrows": any_array, "cubes": any_array,
                    "spheres": { "type": "array", "items": {
                        "title": "foxglove.SpherePrimitive", "type": "object",
                        "properties": {
                            "pose": { "type": "object", "properties": { "position": vec3, "orientation": quat } },
                            "size": vec3,
                            "color": color
                        }
                    } },
                    "cylinders": any_array, "lines": any_array, "triangles": any_array, "texts": any_array, "models": any_array
                }
            } }
        }
    })
}

/// foxglove.PointCloud (JSON Schema flavour of foxglove/schemas).
fn point_cloud_schema() -> Json {
    let vec3 = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } });
    let quat = json!({ "type": "object", "properties": { "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } } });
    json!({
        "title": "foxglove.PointCloud",
        "description": "A collection of N-dimensional points, which may contain additional fields with information like normals, intensity, etc.",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": { "type": "string" },
            "pose": { "type": "object", "properties": { "position": vec3, "orientation": quat } },
            "point_stride": { "type": "integer", "minimum": 0 },
            "fields": { "type": "array", "items": {
                "title": "foxglove.PackedElementField", "type": "object",
                "properties": { "name": { "type": "string" }, "offset": { "type": "integer", "minimum": 0 }, "type": { "type": "integer" } }
            } },
            "data": { "type": "string", "contentEncoding": "base64" }
        }
    })
}

fn object_schema(title: &str, description: &str, properties: Json) -> Json {
    json!({ "title": title, "description": description, "type": "object", "properties": properties })
}

/// The messages written every tick, serialized straight from these structs
/// (building `json!` maps cost the writer allocations per field).
mod msg {
    use serde::Serialize;
    use sonotree_drivers::record::{Call, Pose};

    #[derive(Serialize)]
    pub struct Time {
        pub sec: u64,
        pub nsec: u64,
    }

    impl Time {
        pub fn at(t_s: f64) -> Time {
            let n = super::ns(t_s);
            Time { sec: n / 1_000_000_000, nsec: n % 1_000_000_000 }
        }
    }

    #[derive(Serialize)]
    pub struct Vector3 {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }

    #[derive(Serialize)]
    pub struct Quaternion {
        pub x: f64,
        pub y: f64,
        pub z: f64,
        pub w: f64,
    }

    /// foxglove.FrameTransform.
    #[derive(Serialize)]
    pub struct Transform<'a> {
        pub timestamp: Time,
        pub parent_frame_id: &'a str,
        pub child_frame_id: &'a str,
        pub translation: Vector3,
        pub rotation: Quaternion,
    }

    impl Transform<'_> {
        pub fn new<'a>(t_s: f64, parent: &'a str, child: &'a str, p: &Pose) -> Transform<'a> {
            let [x, y, z] = p.translation_m;
            let [qx, qy, qz, qw] = p.rotation_xyzw;
            Transform {
                timestamp: Time::at(t_s),
                parent_frame_id: parent,
                child_frame_id: child,
                translation: Vector3 { x, y, z },
                rotation: Quaternion { x: qx, y: qy, z: qz, w: qw },
            }
        }
    }

    /// foxglove.FrameTransforms.
    #[derive(Serialize)]
    pub struct Transforms<'a> {
        pub transforms: &'a [Transform<'a>],
    }

    #[derive(Serialize)]
    pub struct Color {
        pub r: f64,
        pub g: f64,
        pub b: f64,
        pub a: f64,
    }

    #[derive(Serialize)]
    pub struct PoseMsg {
        pub position: Vector3,
        pub orientation: Quaternion,
    }

    /// foxglove.SpherePrimitive.
    #[derive(Serialize)]
    pub struct Sphere {
        pub pose: PoseMsg,
        pub size: Vector3,
        pub color: Color,
    }

    /// foxglove.SceneEntity (spheres only; the other primitive lists empty,
    /// present because Foxglove's JSON reader expects every field).
    #[derive(Serialize)]
    pub struct SceneEntity {
        pub timestamp: Time,
        pub frame_id: &'static str,
        pub id: String,
        /// Zero: it stays.
        pub lifetime: Time,
        pub frame_locked: bool,
        pub metadata: [(); 0],
        pub arrows: [(); 0],
        pub cubes: [(); 0],
        pub spheres: [Sphere; 1],
        pub cylinders: [(); 0],
        pub lines: [(); 0],
        pub triangles: [(); 0],
        pub texts: [(); 0],
        pub models: [(); 0],
    }

    impl SceneEntity {
        /// A sphere of diameter `size_m` at `p` (base frame, m), colour RGBA 0..=1.
        pub fn sphere(t_s: f64, id: String, p: [f64; 3], size_m: f64, [r, g, b, a]: [f64; 4]) -> SceneEntity {
            let [x, y, z] = p;
            SceneEntity {
                timestamp: Time::at(t_s),
                frame_id: "base",
                id,
                lifetime: Time { sec: 0, nsec: 0 },
                frame_locked: false,
                metadata: [],
                arrows: [],
                cubes: [],
                spheres: [Sphere {
                    pose: PoseMsg {
                        position: Vector3 { x, y, z },
                        orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
                    },
                    size: Vector3 { x: size_m, y: size_m, z: size_m },
                    color: Color { r, g, b, a },
                }],
                cylinders: [],
                lines: [],
                triangles: [],
                texts: [],
                models: [],
            }
        }
    }

    /// foxglove.SceneUpdate.
    #[derive(Serialize)]
    pub struct SceneUpdate<'a> {
        pub deletions: [(); 0],
        pub entities: &'a [SceneEntity],
    }

    #[derive(Serialize)]
    pub struct Command<'a> {
        pub tick: u64,
        pub command: &'a Call,
        pub result: &'a str,
    }

    #[derive(Serialize)]
    pub struct Arm<'a> {
        pub stamp_s: f64,
        pub seq: u64,
        pub q: &'a [f64],
    }

    #[derive(Serialize)]
    pub struct Wrench<'a> {
        pub source: &'a str,
        pub stamp_s: f64,
        pub seq: u64,
        pub force_n: [f64; 3],
        pub torque_nm: [f64; 3],
    }

    #[derive(Serialize)]
    pub struct Fsr {
        pub stamp_s: f64,
        pub force_n: f64,
    }

    #[derive(Serialize)]
    pub struct Imu {
        pub stamp_s: f64,
        pub gravity_probe_m_s2: [f64; 3],
        pub angular_rate_probe_rad_s: [f64; 3],
    }

    #[derive(Serialize)]
    pub struct Esu {
        pub stamp_s: f64,
        pub voltage_v: f64,
        pub current_a: f64,
        pub power_set_w: f64,
        pub active: bool,
        /// r_P = U I / P_des (seed 004 eq. 10), 0 with the output off.
        pub power_ratio: f64,
    }
}

impl Recorder {
    /// Create the file, write the header, schemas, channels, metadata and
    /// the procedure as an attachment, advertise the channels on the live
    /// server, and start the writer thread. `tree` gives the node paths and
    /// blackboard names the messages spell out.
    pub fn create(to: Outputs, info: &RunInfo, rig: &RigDescription, tree: &Tree<Rig>) -> Result<Recorder, String> {
        let paths = tree.meta.iter().map(|m| m.path.clone()).collect();
        let bb_names = tree.bb.names().map(String::from).collect();
        let live = to.live.as_ref().map(Live::view);
        let sink = Sink::create(to, info, rig, paths, bb_names)?;
        let batch_ticks = if live.is_some() { LIVE_BATCH_TICKS } else { BATCH_TICKS };
        let (tx, rx) = sync_channel(QUEUE_TICKS.div_ceil(batch_ticks));
        // Few spares: a returned batch still holds its frames until it is refilled.
        let (spare_tx, spare) = sync_channel(SPARE_BATCHES);
        let writer = std::thread::Builder::new()
            .name("sonotree-record".into())
            .spawn(move || sink.run(rx, spare_tx))
            .map_err(err_text)?;
        Ok(Recorder {
            live,
            batch_ticks,
            tx: Some(tx),
            writer: Some(writer),
            spare,
            batch: Batch::default(),
            handed_flush_s: 0.0,
            prev_status: vec![],
            bb_writes: 0,
            events_seen: 0,
        })
    }

    /// Record tick `tick` (just run, at `t_s`): status transitions, the
    /// blackboard entries written, new events, and `calls` (the tick's driver
    /// calls, moved out; the vector keeps its capacity for the next tick).
    pub fn tick(
        &mut self,
        runner: &Runner<Rig>,
        tick: u64,
        t_s: f64,
        calls: &mut Vec<DriverEvent>,
    ) -> Result<(), String> {
        let tree = &runner.procedure.tree;
        if self.prev_status.len() != tree.len() {
            self.prev_status = vec![NodeStatus::Idle; tree.len()];
        }
        let b = &mut self.batch;
        let before = (b.transitions.len(), b.blackboard.len(), b.events.len(), b.calls.len());
        for (id, (s, prev)) in tree.statuses().zip(self.prev_status.iter_mut()).enumerate() {
            if *prev != s {
                b.transitions.push((id as u32, *prev, s));
                *prev = s;
            }
        }
        if tree.bb.writes != self.bb_writes {
            b.blackboard.extend(tree.bb.written_since(self.bb_writes).map(|(slot, v)| (slot.0, v.clone())));
            self.bb_writes = tree.bb.writes;
        }
        b.events.extend_from_slice(runner.events.get(self.events_seen..).unwrap_or(&[]));
        self.events_seen = runner.events.len();
        b.calls.append(calls);
        let after = (b.transitions.len(), b.blackboard.len(), b.events.len(), b.calls.len());
        if after != before {
            let (transitions, blackboard, events, calls) = after;
            b.ticks.push(TickSpan { tick, t_s, transitions, blackboard, events, calls });
        }
        let flush_due = t_s - self.handed_flush_s >= FLUSH_EVERY_S;
        if flush_due {
            self.handed_flush_s = t_s;
        }
        if b.ticks.len() >= self.batch_ticks || (flush_due && !b.ticks.is_empty()) {
            self.hand_over()?;
        }
        Ok(())
    }

    /// Send the batch to the writer and take a spare one to fill.
    fn hand_over(&mut self) -> Result<(), String> {
        let mut next = self.spare.try_recv().unwrap_or_default();
        // Emptied here, not by the writer: memory is freed by the thread that allocated it, which
        // keeps glibc's per-thread caches warm instead of both threads contending for one arena.
        next.clear();
        let batch = std::mem::replace(&mut self.batch, next);
        match &self.tx {
            Some(tx) if tx.send(ToWriter::Ticks(batch)).is_ok() => Ok(()),
            _ => Err(self.writer_error()),
        }
    }

    /// The writer thread's error, once it has stopped.
    fn writer_error(&mut self) -> String {
        self.tx = None;
        match self.writer.take().map(JoinHandle::join) {
            Some(Ok(Err(e))) => e,
            Some(Err(_)) => "the recording thread panicked".into(),
            _ => "the recording thread stopped".into(),
        }
    }

    /// Write the report, the summary and the footer; waits for the writer.
    /// Returns the number of messages written.
    pub fn finish(mut self, t_s: f64, report: &Json) -> Result<u64, String> {
        if !self.batch.ticks.is_empty() {
            self.hand_over()?;
        }
        let Some(tx) = self.tx.take() else { return Err(self.writer_error()) };
        let _ = tx.send(ToWriter::Finish { t_s, report: report.clone() });
        drop(tx);
        match self.writer.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err("the recording thread panicked".into()),
            None => Err("the recording thread stopped".into()),
        }
    }
}

/// A recorder dropped without `finish` (an early return, a panic) still hands
/// over what it holds; the writer then closes the file.
impl Drop for Recorder {
    fn drop(&mut self) {
        if let Some(tx) = &self.tx
            && !self.batch.ticks.is_empty()
        {
            let _ = tx.send(ToWriter::Ticks(std::mem::take(&mut self.batch)));
        }
    }
}

impl Sink {
    /// The MCAP file at `path` (its directory made), open for writing.
    fn open(path: &Path) -> Result<Writer<BufWriter<File>>, String> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(err_text)?;
        }
        let file = File::create(path).map_err(err_text)?;
        WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(ZSTD_LEVEL)
            // Compress on the writer thread itself: zstd's own workers would compete with the tick loop for cores.
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .profile("")
            .library(format!("sonotree {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(err_text)
    }

    fn create(
        to: Outputs,
        info: &RunInfo,
        rig: &RigDescription,
        paths: Vec<String>,
        bb_names: Vec<String>,
    ) -> Result<Sink, String> {
        let file = to.file.map(Self::open).transpose()?;
        let mut w = Outlets { file, live: to.live, schemas: BTreeMap::new(), next_schema: 0, next_channel: 0 };
        let image_schema = w.add_schema(rawimage::SCHEMA_NAME, "protobuf", &rawimage::descriptor_set())?;
        let mut add_image = |topic: &str| w.add_channel(image_schema, topic, "protobuf");
        let (bmode, doppler, xplane) =
            (add_image(topic::BMODE)?, add_image(topic::DOPPLER)?, add_image(topic::XPLANE)?);
        let cloud_data = serde_json::to_vec(&point_cloud_schema()).map_err(err_text)?;
        let cloud_schema = w.add_schema("foxglove.PointCloud", "jsonschema", &cloud_data)?;
        let mut add = |topic: &str, schema: Json| -> Result<u16, String> {
            let name = schema.get("title").and_then(Json::as_str).unwrap_or(topic).to_string();
            let data = serde_json::to_vec(&schema).map_err(err_text)?;
            let sid = w.add_schema(&name, "jsonschema", &data)?;
            w.add_channel(sid, topic, "json")
        };

        let any = json!({});
        let mut ch = Channels {
            status: add(
                topic::STATUS,
                object_schema(
                    "sonotree.StatusTransitions",
                    "Node status changes of one tick",
                    json!({ "tick": { "type": "integer" }, "t_s": { "type": "number" }, "transitions": { "type": "array", "items": object_schema("sonotree.StatusTransition", "", json!({
                        "node": { "type": "integer" }, "path": { "type": "string" }, "old": { "type": "string" }, "new": { "type": "string" } })) } }),
                ),
            )?,
            blackboard: add(
                topic::BLACKBOARD,
                object_schema(
                    "sonotree.BlackboardWrite",
                    "A blackboard entry that changed on a tick",
                    json!({ "tick": { "type": "integer" }, "key": { "type": "string" }, "value": { "type": "string" } }),
                ),
            )?,
            guard_events: add(topic::GUARD_EVENTS, log_schema())?,
            events: add(topic::EVENTS, log_schema())?,
            work_landed: add(
                topic::WORK_LANDED,
                object_schema(
                    "sonotree.WorkLanded",
                    "A node's off-thread work landed on this tick (real-time runs; what replay lands it by)",
                    json!({ "tick": { "type": "integer" }, "node": { "type": "string" } }),
                ),
            )?,
            calls: add(
                topic::CALLS,
                object_schema(
                    "sonotree.DriverCalls",
                    "Every driver call of a tick with its reply (what replay serves)",
                    json!({ "tick": { "type": "integer" }, "calls": { "type": "array", "items": any } }),
                ),
            )?,
            rig: add(
                topic::RIG,
                object_schema("sonotree.RigDescription", "Constant properties of the rig", any.clone()),
            )?,
            arm: add(
                topic::ARM,
                object_schema(
                    "sonotree.ArmState",
                    "Joint encoder reading as the tree saw it",
                    json!({ "stamp_s": { "type": "number" }, "seq": { "type": "integer" }, "q": { "type": "array", "items": { "type": "number" } } }),
                ),
            )?,
            wrench: add(
                topic::WRENCH,
                object_schema(
                    "sonotree.Wrench",
                    "Force (N) and torque (N m) on the probe, base frame",
                    json!({ "source": { "type": "string" }, "stamp_s": { "type": "number" }, "seq": { "type": "integer" },
                        "force_n": { "type": "array", "items": { "type": "number" } }, "torque_nm": { "type": "array", "items": { "type": "number" } } }),
                ),
            )?,
            fsr: add(
                topic::FSR,
                object_schema(
                    "sonotree.Fsr",
                    "Normal force under the probe face, N",
                    json!({ "stamp_s": { "type": "number" }, "force_n": { "type": "number" } }),
                ),
            )?,
            imu: add(
                topic::IMU,
                object_schema(
                    "sonotree.Imu",
                    "Gravity (m/s^2) and angular rate (rad/s) in the probe frame",
                    json!({ "stamp_s": { "type": "number" }, "gravity_probe_m_s2": { "type": "array" }, "angular_rate_probe_rad_s": { "type": "array" } }),
                ),
            )?,
            bmode,
            doppler,
            xplane,
            tf: add(topic::TF, frame_transforms_schema())?,
            commands: add(
                topic::COMMANDS,
                object_schema(
                    "sonotree.Command",
                    "A command sent to a device and its result",
                    json!({ "tick": { "type": "integer" }, "command": any, "result": { "type": "string" } }),
                ),
            )?,
            report: add(
                topic::REPORT,
                object_schema("sonotree.Report", "The run report of `sonotree run --report`", any.clone()),
            )?,
            vessel_path: None,
            tool_imu: None,
            esu: None,
        };
        let path = VesselPath::new(&bb_names, rig);
        if path.is_some() {
            ch.vessel_path = Some(add(topic::VESSEL_PATH, scene_update_schema())?);
        }
        // Seed 004's tool rig, after every other channel: a rig without it
        // records the channels (and ids) it always did.
        if rig.tool_imu_rate_hz.is_some() {
            ch.tool_imu = Some(add(
                topic::TOOL_IMU,
                object_schema(
                    "sonotree.Imu",
                    "Gravity (m/s^2) and angular rate (rad/s) in the tool frame (the tool arm's IMU)",
                    json!({ "stamp_s": { "type": "number" }, "gravity_probe_m_s2": { "type": "array" }, "angular_rate_probe_rad_s": { "type": "array" } }),
                ),
            )?);
        }
        if rig.esu_rate_hz.is_some() {
            ch.esu = Some(add(
                topic::ESU,
                object_schema(
                    "sonotree.Esu",
                    "The electrosurgical unit's output: voltage (V), current (A), power setting (W), on, and the power ratio r_P",
                    json!({ "stamp_s": { "type": "number" }, "voltage_v": { "type": "number" }, "current_a": { "type": "number" },
                        "power_set_w": { "type": "number" }, "active": { "type": "boolean" }, "power_ratio": { "type": "number" } }),
                ),
            )?);
        }
        let mut meta = BTreeMap::new();
        meta.insert("procedure".into(), info.procedure.into());
        meta.insert("procedure_file".into(), info.procedure_file.into());
        meta.insert("procedure_sha256".into(), info.procedure_sha256.into());
        meta.insert("scenario".into(), info.scenario.unwrap_or("").into());
        meta.insert("seed".into(), info.seed.map(|s| s.to_string()).unwrap_or_default());
        meta.insert("sonotree_version".into(), env!("CARGO_PKG_VERSION").into());
        meta.insert("period_s".into(), format!("{:?}", info.period_s));
        meta.insert("max_time_s".into(), format!("{:?}", info.max_time_s));
        meta.insert("overrides".into(), serde_json::to_string(info.overrides).map_err(err_text)?);
        meta.insert("data_files".into(), serde_json::to_string(info.data_files).map_err(err_text)?);
        // The file's alone: a live client is told of the run by the server's name.
        if let Some(file) = &mut w.file {
            file.write_metadata(&Metadata { name: "sonotree".into(), metadata: meta }).map_err(err_text)?;
            let created_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            file.attach(&Attachment {
                log_time: 0,
                create_time: created_ns,
                name: "procedure.yaml".into(),
                media_type: "application/yaml".into(),
                data: Cow::Borrowed(info.procedure_text.as_bytes()),
            })
            .map_err(err_text)?;
        }
        let mut r = Sink {
            out: w,
            ch,
            seq: 0,
            paths,
            bb_prev: vec![None; bb_names.len()],
            bb_names,
            buf: Vec::with_capacity(1 << 16),
            last_flush_s: 0.0,
            last_seq: BTreeMap::new(),
            t_flange_probe: None,
            t_flange_tool: rig.tool_arm.as_ref().map(|a| a.t_flange_probe),
            t_probe_image: None,
            path,
            cloud_schema,
            clouds: BTreeMap::new(),
            messages: 0,
        };
        if let Some(a) = &rig.arm {
            r.t_flange_probe = Some(a.t_flange_probe);
        }
        if let Some(p) = &rig.probe {
            r.t_probe_image = Some(Pose::from_isometry(&p.geometry().t_probe_image()));
        }
        r.put(ch.rig, 0.0, &serde_json::to_value(rig).map_err(err_text)?)?;
        Ok(r)
    }

    /// Write ticks until the tick loop finishes (or goes away: then close
    /// the file as it is); hand each batch back through `spare`.
    fn run(mut self, rx: Receiver<ToWriter>, spare: SyncSender<Batch>) -> Result<u64, String> {
        while let Ok(m) = rx.recv() {
            match m {
                ToWriter::Ticks(b) => {
                    self.batch(&b)?;
                    let _ = spare.try_send(b);
                }
                ToWriter::Finish { t_s, report } => {
                    self.put(self.ch.report, t_s, &report)?;
                    break;
                }
            }
        }
        self.out.finish()?;
        Ok(self.messages)
    }

    fn put<T: serde::Serialize>(&mut self, channel_id: u16, t_s: f64, msg: &T) -> Result<(), String> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        serde_json::to_writer(&mut buf, msg).map_err(err_text)?;
        let r = self.put_bytes(channel_id, t_s, &buf);
        self.buf = buf;
        r
    }

    fn put_bytes(&mut self, channel_id: u16, t_s: f64, data: &[u8]) -> Result<(), String> {
        self.seq = self.seq.wrapping_add(1);
        let t = ns(t_s);
        let header = MessageHeader { channel_id, sequence: self.seq, log_time: t, publish_time: t };
        self.out.write(&header, data)?;
        self.messages += 1;
        Ok(())
    }

    fn batch(&mut self, b: &Batch) -> Result<(), String> {
        let (mut transitions, mut blackboard, mut events, mut calls) = (0, 0, 0, 0);
        for s in &b.ticks {
            self.tick(
                s.tick,
                s.t_s,
                b.transitions.get(transitions..s.transitions).unwrap_or(&[]),
                b.blackboard.get(blackboard..s.blackboard).unwrap_or(&[]),
                b.events.get(events..s.events).unwrap_or(&[]),
                b.calls.get(calls..s.calls).unwrap_or(&[]),
            )?;
            (transitions, blackboard, events, calls) = (s.transitions, s.blackboard, s.events, s.calls);
        }
        Ok(())
    }

    fn tick(
        &mut self,
        tick: u64,
        t_s: f64,
        transitions: &[(u32, NodeStatus, NodeStatus)],
        blackboard: &[(u32, Value)],
        events: &[Event],
        calls: &[DriverEvent],
    ) -> Result<(), String> {
        if !transitions.is_empty() {
            let transitions: Vec<Json> = transitions
                .iter()
                .map(|&(id, old, new)| {
                    let path = self.paths.get(id as usize).map_or("?", String::as_str);
                    json!({ "node": id, "path": path, "old": old.name(), "new": new.name() })
                })
                .collect();
            self.put(self.ch.status, t_s, &json!({ "tick": tick, "t_s": t_s, "transitions": transitions }))?;
        }
        for (slot, v) in blackboard {
            if let Some(p) = &mut self.path {
                p.write(*slot as usize, v);
            }
            if let Value::Points(points) = v {
                self.point_cloud(*slot, t_s, points)?;
            }
            let text = v.to_string();
            let i = *slot as usize;
            if self.bb_prev.len() <= i {
                self.bb_prev.resize(i + 1, None);
            }
            if self.bb_prev[i].as_ref() != Some(&text) {
                let key = self.bb_names.get(i).map_or("?", String::as_str);
                self.put(self.ch.blackboard, t_s, &json!({ "tick": tick, "key": key, "value": text }))?;
                self.bb_prev[i] = Some(text);
            }
        }
        for e in events {
            self.event(e)?;
        }
        if !calls.is_empty() {
            self.calls(tick, t_s, calls)?;
        }
        if t_s - self.last_flush_s >= FLUSH_EVERY_S {
            self.last_flush_s = t_s;
            self.out.flush()?;
        }
        Ok(())
    }

    /// A point-set entry (a reconstructed surface, a centre line, a path)
    /// as a foxglove.PointCloud in the base frame, on its own channel.
    fn point_cloud(&mut self, slot: u32, t_s: f64, points: &[nalgebra::Point3<f64>]) -> Result<(), String> {
        let channel = match self.clouds.get(&slot) {
            Some(&c) => c,
            None => {
                let key = self.bb_names.get(slot as usize).map_or("?", String::as_str);
                let c = self.out.add_channel(self.cloud_schema, &format!("/points/{key}"), "json")?;
                self.clouds.insert(slot, c);
                c
            }
        };
        let mut data = Vec::with_capacity(points.len() * 12);
        for p in points {
            for x in [p.x, p.y, p.z] {
                data.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        use base64::Engine as _;
        let msg = json!({
            "timestamp": stamp(t_s),
            "frame_id": "base",
            "pose": { "position": { "x": 0.0, "y": 0.0, "z": 0.0 }, "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 } },
            "point_stride": 12,
            // NumericType FLOAT32 = 7.
            "fields": [
                { "name": "x", "offset": 0, "type": 7 },
                { "name": "y", "offset": 4, "type": 7 },
                { "name": "z", "offset": 8, "type": 7 },
            ],
            "data": base64::engine::general_purpose::STANDARD.encode(&data),
        });
        self.put(channel, t_s, &msg)
    }

    /// An event on /events; a guard violation on /guard_events too, with
    /// the hazards its guard names (`hazards`, and in the message).
    fn event(&mut self, e: &Event) -> Result<(), String> {
        let (level, text, guard_hazards) = match &e.kind {
            EventKind::WorkLanded => {
                let node = e.node.and_then(|id| self.paths.get(id as usize)).map_or("?", String::as_str);
                let msg = json!({ "tick": e.tick, "node": node });
                return self.put(self.ch.work_landed, e.t, &msg);
            }
            EventKind::GuardViolation { guard, measured, limit, hazards, .. } => {
                let m = match (measured, limit) {
                    (Some(m), Some(l)) => format!(": measured {m}, limit {l}"),
                    _ => String::new(),
                };
                let h = if hazards.is_empty() { String::new() } else { format!(" (hazards {})", hazards.join(", ")) };
                (3, format!("guard {guard} violated{m}{h}"), Some(hazards))
            }
            EventKind::Timeout { waited_for: Some(w), .. } => (3, format!("timeout: {w}"), None),
            EventKind::Timeout { after_s, .. } => (3, format!("timeout after {after_s} s"), None),
            EventKind::Overrun { took_s, period_s } => (3, format!("tick overrun: {took_s} s > {period_s} s"), None),
            EventKind::Log { text } => (2, text.clone(), None),
            EventKind::Failure { reason } => (4, reason.clone(), None),
        };
        let mut msg = json!({ "timestamp": stamp(e.t), "level": level, "message": text, "name": format!("tick {}", e.tick), "file": "", "line": 0 });
        if let Some(hazards) = guard_hazards {
            msg["hazards"] = json!(hazards);
        }
        self.put(self.ch.events, e.t, &msg)?;
        if guard_hazards.is_some() {
            self.put(self.ch.guard_events, e.t, &msg)?;
        }
        Ok(())
    }

    /// True when this stream's reading `seq` was not written yet.
    fn is_new(&mut self, stream: &'static str, index: usize, seq: u64) -> bool {
        self.last_seq.insert((stream, index), seq) != Some(seq)
    }

    fn image(
        &mut self,
        t_s: f64,
        channel: u16,
        stream: &'static str,
        index: usize,
        f: &FrameRec,
    ) -> Result<bool, String> {
        if !self.is_new(stream, index, f.stamp.seq) {
            return Ok(false);
        }
        let Some(image) = &f.image else { return Ok(true) };
        let frame_id = if index == 1 { "image_long" } else { "image" };
        let msg =
            RawImage::of(ns(f.stamp.t_s), frame_id, image.width, image.height, image.channels, image.data.clone());
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        prost::Message::encode(&msg, &mut buf).map_err(err_text)?;
        let r = self.put_bytes(channel, t_s, &buf);
        self.buf = buf;
        r.map(|()| true)
    }

    fn calls(&mut self, tick: u64, t_s: f64, calls: &[DriverEvent]) -> Result<(), String> {
        #[derive(serde::Serialize)]
        struct CallsOut<'a> {
            tick: u64,
            calls: &'a [DriverEvent],
        }
        self.put(self.ch.calls, t_s, &CallsOut { tick, calls })?;
        let mut pose = None;
        let mut tool_pose = None;
        let mut new_bmode = false;
        for e in calls {
            match (&e.call, &e.reply) {
                (c, r) if c.is_command() => {
                    let result = r.error().map(|e| format!("{e:?}"));
                    let result = result.as_deref().unwrap_or("ok");
                    self.put(self.ch.commands, t_s, &msg::Command { tick, command: c, result })?;
                }
                (Call::JointPositions, Reply::Joints(Ok(j))) if self.is_new("joints", 0, j.stamp.seq) => {
                    self.put(self.ch.arm, t_s, &msg::Arm { stamp_s: j.stamp.t_s, seq: j.stamp.seq, q: &j.q })?;
                }
                (Call::TBaseFlange, Reply::Pose(Ok(p))) => pose = Some(("flange", *p)),
                (Call::TBaseProbe, Reply::Pose(Ok(p))) if pose.is_none() => pose = Some(("probe", *p)),
                (Call::ToolTBaseFlange, Reply::Pose(Ok(p))) => tool_pose = Some(("tool_flange", *p)),
                (Call::ToolTBaseProbe, Reply::Pose(Ok(p))) if tool_pose.is_none() => tool_pose = Some(("tool", *p)),
                (c @ (Call::Wrench | Call::ExternalWrench), Reply::Wrench(Ok(w))) => {
                    let source = if *c == Call::Wrench { "force_sensor" } else { "arm_estimate" };
                    if self.is_new(if *c == Call::Wrench { "wrench" } else { "ext_wrench" }, 0, w.stamp.seq) {
                        let (stamp_s, seq) = (w.stamp.t_s, w.stamp.seq);
                        let m = msg::Wrench { source, stamp_s, seq, force_n: w.force_n, torque_nm: w.torque_nm };
                        self.put(self.ch.wrench, t_s, &m)?;
                    }
                }
                (_, Reply::Fsr(Ok(f))) if self.is_new("fsr", 0, f.stamp.seq) => {
                    self.put(self.ch.fsr, t_s, &msg::Fsr { stamp_s: f.stamp.t_s, force_n: f.force_n })?;
                }
                (c @ (Call::ImuReading | Call::ToolImuReading), Reply::Imu(Ok(i))) => {
                    let (stream, channel) = match c {
                        Call::ImuReading => ("imu", Some(self.ch.imu)),
                        _ => ("tool_imu", self.ch.tool_imu),
                    };
                    if let Some(channel) = channel
                        && self.is_new(stream, 0, i.stamp.seq)
                    {
                        let m = msg::Imu {
                            stamp_s: i.stamp.t_s,
                            gravity_probe_m_s2: i.gravity_probe_m_s2,
                            angular_rate_probe_rad_s: i.angular_rate_probe_rad_s,
                        };
                        self.put(channel, t_s, &m)?;
                    }
                }
                (Call::EsuReading, Reply::Esu(Ok(r))) => {
                    if let Some(channel) = self.ch.esu
                        && self.is_new("esu", 0, r.stamp.seq)
                    {
                        let reading = sonotree_drivers::EsuReading::from(*r);
                        let m = msg::Esu {
                            stamp_s: r.stamp.t_s,
                            voltage_v: r.voltage_v,
                            current_a: r.current_a,
                            power_set_w: r.power_set_w,
                            active: r.active,
                            power_ratio: reading.power_ratio(),
                        };
                        self.put(channel, t_s, &m)?;
                    }
                }
                (Call::LatestBmode, Reply::Frame(Ok(f))) => {
                    new_bmode |= self.image(t_s, self.ch.bmode, "bmode", 0, f)?
                }
                (Call::LatestDoppler, Reply::Frame(Ok(f))) => {
                    self.image(t_s, self.ch.doppler, "doppler", 0, f)?;
                }
                (Call::LatestXplane, Reply::Xplane(Ok([a, b]))) => {
                    self.image(t_s, self.ch.xplane, "xplane", 0, a)?;
                    self.image(t_s, self.ch.xplane, "xplane", 1, b)?;
                }
                _ => {}
            }
        }
        if let Some((child, p)) = pose {
            let base = msg::Transform::new(t_s, "base", child, &p);
            let flange_probe = self.t_flange_probe.filter(|_| child == "flange");
            let flange_probe = flange_probe.map(|t| msg::Transform::new(t_s, "flange", "probe", &t));
            let probe_image = self.t_probe_image.map(|t| msg::Transform::new(t_s, "probe", "image", &t));
            let transforms = match (flange_probe, probe_image) {
                (Some(a), Some(b)) => &[base, a, b][..],
                (Some(a), None) | (None, Some(a)) => &[base, a][..],
                (None, None) => &[base][..],
            };
            self.put(self.ch.tf, t_s, &msg::Transforms { transforms })?;
        }
        // The tool arm's, in its own base frame (coregister_arms finds it in the probe arm's).
        if let Some((child, p)) = tool_pose {
            let base = msg::Transform::new(t_s, "tool_base", child, &p);
            let flange_tool = self.t_flange_tool.filter(|_| child == "tool_flange");
            let transforms = match flange_tool {
                Some(t) => &[base, msg::Transform::new(t_s, "tool_flange", "tool", &t)][..],
                None => &[base][..],
            };
            self.put(self.ch.tf, t_s, &msg::Transforms { transforms })?;
        }
        // The tick's blackboard writes are in: the tracker's answer as of this frame.
        if let (true, Some(channel), Some(path)) = (new_bmode, self.ch.vessel_path, self.path.as_mut()) {
            let entities = path.entities(t_s);
            if !entities.is_empty() {
                self.put(channel, t_s, &msg::SceneUpdate { deletions: [], entities: &entities })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use sonotree_drivers::record::{ProbeDescription, StampRec};

    use super::*;

    fn bmode(seq: u64) -> DriverEvent {
        let stamp = StampRec { t_s: seq as f64 * 0.04, seq };
        let frame = FrameRec { stamp, width: 32, height: 32, channels: 1, spacing_m: [0.001, 0.001], image: None };
        DriverEvent { tick: seq, call: Call::LatestBmode, reply: Reply::Frame(Ok(frame)) }
    }

    /// The vessel path channel: one point per new B-mode frame while the
    /// vessel is seen, through the fused and the raw pose.
    #[test]
    fn the_vessel_path_has_a_point_per_new_frame_through_each_pose() {
        let dir = std::env::temp_dir().join(format!("sonotree-vessel-path-{}", std::process::id()));
        let path = dir.join("path.mcap");
        let info = RunInfo {
            procedure: "p",
            procedure_file: "p.yaml",
            procedure_text: "",
            procedure_sha256: "",
            data_files: &[],
            scenario: None,
            seed: None,
            period_s: 0.004,
            max_time_s: 1.0,
            overrides: &[],
        };
        let probe = ProbeDescription {
            width_px: 32,
            height_px: 32,
            spacing_m: [0.001, 0.001],
            width_m: 0.032,
            depth_m: 0.032,
            bmode_rate_hz: 25.0,
            doppler_rate_hz: 0.0,
        };
        let rig = RigDescription { probe: Some(probe), ..RigDescription::default() };
        let names = ["vessel_center", "vessel_visible", "t_base_probe_fused", "t_base_probe_raw"];
        let mut sink = Sink::create(
            Outputs { file: Some(&path), live: None },
            &info,
            &rig,
            vec![],
            names.map(String::from).to_vec(),
        )
        .expect("created");
        let fused = nalgebra::Isometry3::translation(0.1, 0.0, 0.0);
        let raw = nalgebra::Isometry3::translation(0.0, 0.2, 0.0);
        // Pixel (15.5, 9.5): the image's lateral centre, 10 mm deep.
        let writes = [
            (0, Value::ImagePoint([15.5, 9.5])),
            (1, Value::Bool(true)),
            (2, Value::Pose(fused)),
            (3, Value::Pose(raw)),
        ];
        sink.tick(1, 0.04, &[], &writes, &[], &[bmode(1)]).expect("written");
        // The same frame again, then a frame with the vessel lost: no point.
        sink.tick(2, 0.044, &[], &[], &[], &[bmode(1)]).expect("written");
        sink.tick(3, 0.08, &[], &[(1, Value::Bool(false))], &[], &[bmode(2)]).expect("written");
        sink.tick(4, 0.12, &[], &[(1, Value::Bool(true))], &[], &[bmode(3)]).expect("written");
        sink.out.finish().expect("finished");
        let c = crate::mcapfile::read(&std::fs::read(&path).expect("the file")).expect("readable");
        let _ = std::fs::remove_dir_all(&dir);
        let (&id, ch) = c.channels.iter().find(|(_, ch)| ch.topic == topic::VESSEL_PATH).expect("a path channel");
        assert_eq!(ch.schema, "foxglove.SceneUpdate");
        let updates: Vec<Json> = c
            .messages
            .iter()
            .filter(|m| m.channel_id == id)
            .map(|m| serde_json::from_slice(&m.data).expect("JSON"))
            .collect();
        assert_eq!(updates.len(), 2, "frames 1 and 3");
        let entities = updates[0]["entities"].as_array().expect("entities");
        assert_eq!(entities.len(), 2);
        assert_eq!((entities[0]["id"].as_str(), entities[1]["id"].as_str()), (Some("fused/1"), Some("raw/1")));
        let at = |e: &Json| ["x", "y", "z"].map(|k| e["spheres"][0]["pose"]["position"][k].as_f64().expect("a number"));
        let near = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(near(at(&entities[0]), [0.1, 0.0, 0.01]), "{:?}", at(&entities[0]));
        assert!(near(at(&entities[1]), [0.0, 0.2, 0.01]), "{:?}", at(&entities[1]));
        assert_eq!(entities[0]["frame_id"], "base");
        assert_eq!(updates[1]["entities"][0]["id"], "fused/2");
    }
}
