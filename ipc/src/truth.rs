//! A simulator's ground truth for the run metrics of an engine in another
//! process: `sonotree run --drivers ipc` scores a run against the same truth
//! as in-process.
//!
//! The driver that serves a simulated arm ([`crate::ServeOptions::truth`])
//! publishes two services of its own and answers on them a third:
//!
//! - `truth/facts`: what stays the same over the run ([`TruthFacts`]: the
//!   probe's imaging, the scored target, the vessels and inclusions in the
//!   phantom frame), as UTF-8 JSON ([`FactsWire`]) under a
//!   [`TruthFactsHeader`]; history 1, sent when the driver starts, on every
//!   sync tick and again every [`crate::server::INFO_EVERY`]. JSON because
//!   the facts are names and lists of points sent once, not per step; f64
//!   values go through it bit for bit (serde_json's `float_roundtrip`).
//! - `truth/state`: after every step, before the step is answered on
//!   `clock/step_done`, a [`TruthState`] header (the true probe and flange
//!   poses, where the phantom is, the true contact force, stamped with the
//!   driver's clock) over the vessels' sections in the image plane
//!   (`[TruthSection]`).
//! - `truth/request`: the CLI asks for the whole truth of the current
//!   instant ([`TruthRequest`]), which the driver answers on `truth/state`
//!   with the coupled fraction too. That one is left out of the per-step
//!   states: it costs a surface query per image column (some 40 us on the
//!   hepatic phantom, ten world steps) and the metrics read it once, when
//!   the run is over.
//!
//! The engine's side is [`TruthLink`], which the CLI opens beside the rig
//! and hands to its metrics only: it is no part of [`crate::IpcDrivers`], so
//! no skill, which sees the rig through the device traits, can reach it.
//! [`TruthMirror`] is a [`GroundTruth`] rebuilt from the two: the vessels and
//! inclusions of an instant are the facts' phantom-frame geometry moved by
//! that instant's phantom pose, which is how the simulator computes them, so
//! the mirror answers bit for bit what the world in the driver would.
//!
//! In lockstep the metrics read, after each engine step, the snapshot
//! stamped with the time the driver answered that step with: the world
//! instant the in-process metrics see at the same tick. Free-running, they
//! read the newest snapshot, as close to the readings as two clocks allow. Everything is
//! checked before use (protocol version, finite values, unit quaternions,
//! vessel indices within the facts); a bad message is rejected, counted and
//! its reason kept, never used.

use std::time::Duration;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};
use sonotree_drivers::{
    GroundTruth, ImageGeometry, SurfaceShape, TruthFacts, VesselFacts, VesselKind, VesselSection, VesselTruth,
};

use crate::client::{pose, pose_array};
use crate::messages::*;
use crate::{
    Ipc, IpcError, PubSub, Qos, STATE_BUFFER, Settings, ipc_err, open_slice_service, poll_until, publisher,
    service_name, stream, subscriber,
};

/// `truth/facts`: the newest is kept for a late subscriber, as an info message.
const FACTS_QOS: Settings = (1, 1, None);
/// `truth/state`: the newest is kept, a few are queued (lockstep: one per step).
const STATE_QOS: Settings = (1, STATE_BUFFER, None);

/// How long sending a request may wait for a full queue (never: safe overflow).
const REQUEST_SEND_BOUND: Duration = Duration::from_millis(100);

/// Largest facts message, bytes (a phantom of 254 vessels of a few thousand points fits).
pub const MAX_FACTS_BYTES: usize = 16 * 1024 * 1024;

// The messages of the `truth/*` services: `#[repr(C)]` as the protocol's
// (ipc/src/messages.rs), kept here since they are no part of what a driver
// must speak; a foreign simulator that wants its runs scored may publish them.

/// The header of the simulator's constant ground truth on `truth/facts`
/// (history 1, sent again every [`crate::server::INFO_EVERY`]); the payload
/// is the facts as UTF-8 JSON (see the module's docs). Read only by the
/// CLI's run metrics, never by a skill.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::TruthFactsHeader")]
pub struct TruthFactsHeader {
    pub version: u32,
    pub _reserved: u32,
}

/// [`TruthSection::kind`] values.
pub mod vessel_kind {
    pub const ARTERY: u32 = 0;
    pub const VEIN: u32 = 1;
}

/// The simulator's ground truth after a step, on `truth/state`: the header
/// of a sample whose payload is the vessels' sections in the image plane
/// ([`TruthSection`], any number). Published before the step is answered
/// on `clock/step_done`, stamped with the same `t_s`; and in answer to a
/// [`TruthRequest`], with the coupled fraction.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::TruthState")]
pub struct TruthState {
    pub version: u32,
    /// 1 when `coupled_fraction` was computed (in answers to a request
    /// only: it costs a surface query per image column, ten world steps).
    pub coupled: u32,
    /// Grows by one per snapshot.
    pub seq: u64,
    /// The `seq` of the [`TruthRequest`] this answers; 0 after a step.
    pub answers: u64,
    /// The driver's clock at this instant, s (stepped: the simulated time
    /// the step answer carries).
    pub t_s: f64,
    /// True probe and flange poses, base frame.
    pub t_base_probe: PoseArray,
    pub t_base_flange: PoseArray,
    /// Where the phantom is (its vessels and inclusions move with it).
    pub t_base_phantom: PoseArray,
    /// True force of the tissue on the probe, base frame, N.
    pub contact_force_n: [f64; 3],
    /// True normal contact force, N, >= 0.
    pub normal_force_n: f64,
    /// Fraction of the array's columns coupled to the tissue, 0..=1 (when `coupled` is 1).
    pub coupled_fraction: f64,
    /// 1 when the rig has seed 004's tool arm: the two poses below are its.
    pub tool: u32,
    pub _reserved: u32,
    /// The tool tip's true pose in the tool arm's base frame.
    pub tool_tip: PoseArray,
    /// The tool arm's true base in the probe arm's base frame.
    pub t_base_toolbase: PoseArray,
}

/// The header of the electrosurgical tool's burnt track on `truth/burnt`
/// (base frame, `[SurfacePoint]`), sent with every answer to a
/// [`TruthRequest`] of a rig that has a tool, before the answer's state.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::TruthBurnt")]
pub struct TruthBurnt {
    pub version: u32,
    pub _reserved: u32,
    /// The `seq` of the request it answers.
    pub answers: u64,
}

/// The CLI's metrics asking the simulator for its whole truth now, on
/// `truth/request` (history 0): answered with a [`TruthState`] whose
/// `answers` is this `seq`, coupled fraction included.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::TruthRequest")]
pub struct TruthRequest {
    pub version: u32,
    pub _reserved: u32,
    /// Non-zero, growing by one per request.
    pub seq: u64,
}

/// Where a vessel's centreline crosses the image plane (see
/// `sonotree_drivers::VesselSection`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::TruthSection")]
pub struct TruthSection {
    /// Index into the facts' vessels.
    pub vessel: u32,
    /// One of [`vessel_kind`].
    pub kind: u32,
    /// 1 when inside the image bounds and the tissue.
    pub in_image: u32,
    /// 1 when the vessel's lumen meets another in the image
    /// ([`VesselSection::meets_another`]).
    pub meets_another: u32,
    /// (column, row), fractional pixels.
    pub center_px: [f64; 2],
    /// The crossing in the probe frame, m.
    pub center_probe: [f64; 3],
    /// Lumen radius there, m.
    pub radius_m: f64,
}

/// The facts as they go over `truth/facts` (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FactsWire {
    pub width_px: u32,
    pub height_px: u32,
    /// Pixel size across the array, then in depth, m.
    pub spacing_m: [f64; 2],
    pub width_m: f64,
    pub depth_m: f64,
    pub bmode_rate_hz: f64,
    pub target: Option<String>,
    pub vessels: Vec<VesselWire>,
    pub inclusions: Vec<InclusionWire>,
    /// The phantom's upper surface: "plane", "cylinder" or "sphere" (older
    /// drivers send none: a plane).
    #[serde(default)]
    pub surface: Option<String>,
    /// Its radius, m (cylinder and sphere).
    #[serde(default)]
    pub surface_radius_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VesselWire {
    pub name: String,
    /// "artery" or "vein".
    pub kind: String,
    pub nominal_radius_m: f64,
    pub wall_thickness_m: f64,
    /// Centreline points in the phantom frame, m.
    pub centerline_phantom_m: Vec<[f64; 3]>,
    pub radii_m: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InclusionWire {
    /// Centre pose in the phantom frame, `[x, y, z, qx, qy, qz, qw]`.
    pub t_phantom_inclusion: PoseArray,
    pub semi_axes_m: [f64; 3],
}

fn kind_name(k: VesselKind) -> &'static str {
    match k {
        VesselKind::Artery => "artery",
        VesselKind::Vein => "vein",
    }
}

fn kind_code(k: VesselKind) -> u32 {
    match k {
        VesselKind::Artery => vessel_kind::ARTERY,
        VesselKind::Vein => vessel_kind::VEIN,
    }
}

fn kind_of_code(k: u32) -> Option<VesselKind> {
    match k {
        vessel_kind::ARTERY => Some(VesselKind::Artery),
        vessel_kind::VEIN => Some(VesselKind::Vein),
        _ => None,
    }
}

impl FactsWire {
    pub fn from_facts(f: &TruthFacts) -> FactsWire {
        let g = &f.geometry;
        FactsWire {
            width_px: g.width_px,
            height_px: g.height_px,
            spacing_m: g.spacing_m,
            width_m: g.width_m,
            depth_m: g.depth_m,
            bmode_rate_hz: f.bmode_rate_hz,
            target: f.target.clone(),
            vessels: f
                .vessels
                .iter()
                .map(|v| VesselWire {
                    name: v.name.clone(),
                    kind: kind_name(v.kind).to_string(),
                    nominal_radius_m: v.nominal_radius_m,
                    wall_thickness_m: v.wall_thickness_m,
                    centerline_phantom_m: v.centerline_phantom.iter().map(|p| [p.x, p.y, p.z]).collect(),
                    radii_m: v.radii_m.clone(),
                })
                .collect(),
            inclusions: f
                .inclusions
                .iter()
                .map(|(t, a)| InclusionWire { t_phantom_inclusion: pose_array(t), semi_axes_m: [a.x, a.y, a.z] })
                .collect(),
            surface: Some(
                match f.surface {
                    SurfaceShape::Plane => "plane",
                    SurfaceShape::Cylinder { .. } => "cylinder",
                    SurfaceShape::Sphere { .. } => "sphere",
                }
                .into(),
            ),
            surface_radius_m: match f.surface {
                SurfaceShape::Plane => 0.0,
                SurfaceShape::Cylinder { radius_m } | SurfaceShape::Sphere { radius_m } => radius_m,
            },
        }
    }

    /// The facts, or why they cannot be used.
    pub fn to_facts(&self) -> Result<TruthFacts, String> {
        let positive = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("{what} {v} is not a positive number")) }
        };
        if !(1..=4096).contains(&self.width_px) || !(1..=4096).contains(&self.height_px) {
            return Err(format!("an image of {} x {} px (1 to 4096 a side)", self.width_px, self.height_px));
        }
        positive("pixel width", self.spacing_m[0])?;
        positive("pixel height", self.spacing_m[1])?;
        positive("image width", self.width_m)?;
        positive("image depth", self.depth_m)?;
        positive("B-mode rate", self.bmode_rate_hz)?;
        let mut vessels = Vec::with_capacity(self.vessels.len());
        for v in &self.vessels {
            let kind = match v.kind.as_str() {
                "artery" => VesselKind::Artery,
                "vein" => VesselKind::Vein,
                other => return Err(format!("vessel '{}' of kind '{other}'", v.name)),
            };
            if v.centerline_phantom_m.len() != v.radii_m.len() {
                return Err(format!(
                    "vessel '{}' has {} points and {} radii",
                    v.name,
                    v.centerline_phantom_m.len(),
                    v.radii_m.len()
                ));
            }
            let numbers = v.centerline_phantom_m.iter().flatten().chain(&v.radii_m);
            if !numbers.chain([&v.nominal_radius_m, &v.wall_thickness_m]).all(|x| x.is_finite()) {
                return Err(format!("vessel '{}' has a non-finite number", v.name));
            }
            vessels.push(VesselFacts {
                name: v.name.clone(),
                kind,
                nominal_radius_m: v.nominal_radius_m,
                wall_thickness_m: v.wall_thickness_m,
                centerline_phantom: v.centerline_phantom_m.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
                radii_m: v.radii_m.clone(),
            });
        }
        let mut inclusions = Vec::with_capacity(self.inclusions.len());
        for (k, i) in self.inclusions.iter().enumerate() {
            let t = pose(&i.t_phantom_inclusion).ok_or(format!("inclusion {k}: not a pose"))?;
            if !i.semi_axes_m.iter().all(|a| a.is_finite()) {
                return Err(format!("inclusion {k}: non-finite semi-axes"));
            }
            inclusions.push((t, Vector3::from(i.semi_axes_m)));
        }
        let radius_m = self.surface_radius_m;
        let surface = match self.surface.as_deref() {
            None | Some("plane") => SurfaceShape::Plane,
            Some("cylinder") => {
                positive("surface radius", radius_m)?;
                SurfaceShape::Cylinder { radius_m }
            }
            Some("sphere") => {
                positive("surface radius", radius_m)?;
                SurfaceShape::Sphere { radius_m }
            }
            Some(other) => return Err(format!("a surface of kind '{other}'")),
        };
        Ok(TruthFacts {
            geometry: ImageGeometry {
                width_px: self.width_px,
                height_px: self.height_px,
                spacing_m: self.spacing_m,
                width_m: self.width_m,
                depth_m: self.depth_m,
            },
            bmode_rate_hz: self.bmode_rate_hz,
            target: self.target.clone(),
            vessels,
            inclusions,
            surface,
        })
    }
}

/// One instant's truth, checked.
#[derive(Debug, Clone, PartialEq)]
struct Snapshot {
    seq: u64,
    /// The request this answers (0: a step's).
    answers: u64,
    t_s: f64,
    t_base_probe: Isometry3<f64>,
    t_base_flange: Isometry3<f64>,
    t_base_phantom: Isometry3<f64>,
    contact_force_n: Vector3<f64>,
    normal_force_n: f64,
    /// In answers to a request only.
    coupled_fraction: Option<f64>,
    sections: Vec<VesselSection>,
    /// The tool tip in its arm's base, and that base in the probe arm's (seed 004's rig).
    tool: Option<(Isometry3<f64>, Isometry3<f64>)>,
    /// The burnt track, base frame (in answers to a request, of a rig with a tool).
    burnt: Vec<Point3<f64>>,
}

/// The header and sections of one instant of `truth`, stamped `t_s`;
/// answering request `answers` (0: none) with the coupled fraction.
pub fn state_message(truth: &dyn GroundTruth, seq: u64, answers: u64, t_s: f64) -> (TruthState, Vec<TruthSection>) {
    let header = TruthState {
        version: PROTOCOL_VERSION,
        coupled: (answers != 0) as u32,
        seq,
        answers,
        t_s,
        t_base_probe: pose_array(&truth.t_base_probe_true()),
        t_base_flange: pose_array(&truth.t_base_flange_true()),
        t_base_phantom: pose_array(&truth.t_base_phantom()),
        contact_force_n: truth.contact_force_true().into(),
        normal_force_n: truth.normal_force_true(),
        coupled_fraction: if answers != 0 { truth.coupled_fraction() } else { 0.0 },
        tool: 0,
        _reserved: 0,
        tool_tip: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        t_base_toolbase: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    };
    let header = match (truth.tool_tip_true(), truth.t_base_toolbase_true()) {
        (Some(tip), Some(base)) => {
            TruthState { tool: 1, tool_tip: pose_array(&tip), t_base_toolbase: pose_array(&base), ..header }
        }
        _ => header,
    };
    let sections = truth
        .vessel_sections()
        .iter()
        .map(|s| TruthSection {
            vessel: u32::try_from(s.vessel).unwrap_or(u32::MAX),
            kind: kind_code(s.kind),
            in_image: s.in_image as u32,
            meets_another: s.meets_another as u32,
            center_px: s.center_px,
            center_probe: s.center_probe.coords.into(),
            radius_m: s.radius_m,
        })
        .collect();
    (header, sections)
}

/// A `truth/facts` message checked.
fn parse_facts(h: &TruthFactsHeader, json: &[u8]) -> Result<TruthFacts, String> {
    if h.version != PROTOCOL_VERSION {
        return Err(format!("truth facts of protocol version {}, expected {PROTOCOL_VERSION}", h.version));
    }
    let wire: FactsWire =
        serde_json::from_slice(json).map_err(|e| format!("truth facts that are not the facts' JSON: {e}"))?;
    wire.to_facts().map_err(|e| format!("truth facts with {e}"))
}

/// An instant of `truth/state` checked against the facts it refers to.
fn parse_state(h: &TruthState, sections: &[TruthSection], facts: &TruthFacts) -> Result<Snapshot, String> {
    if h.version != PROTOCOL_VERSION {
        return Err(format!("protocol version {}, expected {PROTOCOL_VERSION}", h.version));
    }
    let posed = |what: &str, p: &PoseArray| pose(p).ok_or(format!("{what} is not a pose (non-finite or not unit)"));
    let (t_base_probe, t_base_flange) =
        (posed("t_base_probe", &h.t_base_probe)?, posed("t_base_flange", &h.t_base_flange)?);
    let t_base_phantom = posed("t_base_phantom", &h.t_base_phantom)?;
    if !h.t_s.is_finite() || !h.contact_force_n.iter().all(|f| f.is_finite()) {
        return Err("non-finite stamp or contact force".into());
    }
    if !(h.normal_force_n.is_finite() && h.normal_force_n >= 0.0) {
        return Err(format!("normal force {} N", h.normal_force_n));
    }
    let tool = match h.tool {
        0 => None,
        1 => Some((posed("the tool tip", &h.tool_tip)?, posed("t_base_toolbase", &h.t_base_toolbase)?)),
        other => return Err(format!("tool {other} (0 or 1)")),
    };
    let coupled_fraction = match h.coupled {
        0 => None,
        1 if (0.0..=1.0).contains(&h.coupled_fraction) => Some(h.coupled_fraction),
        1 => return Err(format!("coupled fraction {}", h.coupled_fraction)),
        other => return Err(format!("coupled {other} (0 or 1)")),
    };
    let mut out = Vec::with_capacity(sections.len());
    for s in sections {
        let vessel = s.vessel as usize;
        if vessel >= facts.vessels.len() {
            return Err(format!("a section of vessel {vessel}; the phantom has {}", facts.vessels.len()));
        }
        let kind = kind_of_code(s.kind).ok_or(format!("a section of vessel kind {}", s.kind))?;
        let usable =
            s.center_px.iter().chain(&s.center_probe).chain([&s.radius_m]).all(|v| v.is_finite()) && s.radius_m >= 0.0;
        if !usable || s.in_image > 1 || s.meets_another > 1 {
            return Err(format!(
                "a section of vessel {vessel} with non-finite values, a negative radius, in_image {} or meets_another {}",
                s.in_image, s.meets_another
            ));
        }
        out.push(VesselSection {
            vessel,
            kind,
            center_px: s.center_px,
            center_probe: Point3::from(s.center_probe),
            radius_m: s.radius_m,
            in_image: s.in_image == 1,
            meets_another: s.meets_another == 1,
        });
    }
    Ok(Snapshot {
        seq: h.seq,
        answers: h.answers,
        t_s: h.t_s,
        t_base_probe,
        t_base_flange,
        t_base_phantom,
        contact_force_n: Vector3::from(h.contact_force_n),
        normal_force_n: h.normal_force_n,
        coupled_fraction,
        sections: out,
        tool,
        burnt: vec![],
    })
}

/// A `truth/burnt` message checked: finite points within reach.
fn parse_burnt(h: &TruthBurnt, points: &[SurfacePoint]) -> Result<(u64, Vec<Point3<f64>>), String> {
    if h.version != PROTOCOL_VERSION {
        return Err(format!("a burnt track of protocol version {}, expected {PROTOCOL_VERSION}", h.version));
    }
    if !points.iter().flat_map(|p| p.p).all(|v| v.is_finite() && v.abs() < 10.0) {
        return Err("a burnt track with non-finite or far-off points".into());
    }
    Ok((h.answers, points.iter().map(|p| Point3::from(p.p)).collect()))
}

/// The truth of one instant of a world in another process: its facts and
/// the newest snapshot, answering as the world itself would.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthMirror {
    facts: TruthFacts,
    now: Snapshot,
}

impl TruthMirror {
    /// The driver's clock at this instant, s.
    pub fn t_s(&self) -> f64 {
        self.now.t_s
    }
}

impl GroundTruth for TruthMirror {
    fn facts(&self) -> TruthFacts {
        self.facts.clone()
    }
    fn t_base_probe_true(&self) -> Isometry3<f64> {
        self.now.t_base_probe
    }
    fn t_base_flange_true(&self) -> Isometry3<f64> {
        self.now.t_base_flange
    }
    fn contact_force_true(&self) -> Vector3<f64> {
        self.now.contact_force_n
    }
    fn normal_force_true(&self) -> f64 {
        self.now.normal_force_n
    }
    /// Known only in the answer to a request ([`TruthLink::complete`]);
    /// NaN in a step's snapshot (the metrics read it at the end of a run).
    fn coupled_fraction(&self) -> f64 {
        self.now.coupled_fraction.unwrap_or(f64::NAN)
    }
    fn vessels(&self) -> Vec<VesselTruth> {
        let t = self.now.t_base_phantom;
        self.facts
            .vessels
            .iter()
            .map(|v| VesselTruth {
                name: v.name.clone(),
                kind: v.kind,
                centerline_base: v.centerline_phantom.iter().map(|p| t * p).collect(),
                radii_m: v.radii_m.clone(),
            })
            .collect()
    }
    fn vessel_sections(&self) -> Vec<VesselSection> {
        self.now.sections.clone()
    }
    fn inclusions(&self) -> Vec<(Isometry3<f64>, Vector3<f64>)> {
        let t = self.now.t_base_phantom;
        self.facts.inclusions.iter().map(|(pose, axes)| (t * pose, *axes)).collect()
    }
    fn t_base_phantom(&self) -> Isometry3<f64> {
        self.now.t_base_phantom
    }
    fn tool_tip_true(&self) -> Option<Isometry3<f64>> {
        self.now.tool.map(|(tip, _)| tip)
    }
    fn t_base_toolbase_true(&self) -> Option<Isometry3<f64>> {
        self.now.tool.map(|(_, base)| base)
    }
    fn burnt_track(&self) -> Vec<Point3<f64>> {
        self.now.burnt.clone()
    }
}

/// A driver's side of the `truth/*` services.
pub(crate) struct TruthPorts {
    facts: Publisher<Ipc, [u8], TruthFactsHeader>,
    json: Vec<u8>,
    state: Publisher<Ipc, [TruthSection], TruthState>,
    burnt: Publisher<Ipc, [SurfacePoint], TruthBurnt>,
    requests: Subscriber<Ipc, TruthRequest, ()>,
    seq: u64,
}

impl TruthPorts {
    /// The publishers, with the facts of `truth` sent once.
    pub(crate) fn create(
        node: &Node<Ipc>,
        rig: &str,
        truth: &dyn GroundTruth,
        bound: Duration,
    ) -> Result<TruthPorts, IpcError> {
        let facts = truth.facts();
        let json = serde_json::to_vec(&FactsWire::from_facts(&facts))
            .map_err(|e| IpcError(format!("the ground truth's facts cannot be written as JSON: {e}")))?;
        if json.len() > MAX_FACTS_BYTES {
            return Err(IpcError(format!(
                "the ground truth's facts take {} bytes, more than the {MAX_FACTS_BYTES} of truth/facts",
                json.len()
            )));
        }
        // Every section crosses the plane on a centreline segment, once at most.
        let segments: usize = facts.vessels.iter().map(|v| v.centerline_phantom.len().saturating_sub(1)).sum();
        let name = |which| service_name(rig, which);
        let facts_publisher = open_slice_service::<u8, TruthFactsHeader>(node, rig, stream::TRUTH_FACTS, FACTS_QOS)?
            .publisher_builder()
            .set_backpressure_handler(crate::backpressure(bound))
            .initial_max_slice_len(json.len().max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(ipc_err(format!("publisher on {}", name(stream::TRUTH_FACTS))))?;
        let state = open_slice_service::<TruthSection, TruthState>(node, rig, stream::TRUTH_STATE, STATE_QOS)?
            .publisher_builder()
            .set_backpressure_handler(crate::backpressure(bound))
            .initial_max_slice_len(segments.max(1))
            // Room to grow, should a world report more sections than segments.
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(ipc_err(format!("publisher on {}", name(stream::TRUTH_STATE))))?;
        let burnt = open_slice_service::<SurfacePoint, TruthBurnt>(node, rig, stream::TRUTH_BURNT, STATE_QOS)?
            .publisher_builder()
            .set_backpressure_handler(crate::backpressure(bound))
            .initial_max_slice_len(1024)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(ipc_err(format!("publisher on {}", name(stream::TRUTH_BURNT))))?;
        let requests = subscriber(node, rig, stream::TRUTH_REQUEST, Qos::Queue)?;
        let ports = TruthPorts { facts: facts_publisher, json, state, burnt, requests, seq: 0 };
        ports.send_facts()?;
        Ok(ports)
    }

    pub(crate) fn send_facts(&self) -> Result<(), IpcError> {
        let mut sample = self.facts.loan_slice_uninit(self.json.len()).map_err(ipc_err("loan the truth facts"))?;
        *sample.user_header_mut() = TruthFactsHeader { version: PROTOCOL_VERSION, _reserved: 0 };
        sample.write_from_slice(&self.json).send().map_err(ipc_err("send the truth facts"))?;
        Ok(())
    }

    /// Whether a request is queued (a receive error counts as none).
    pub(crate) fn requested(&self) -> bool {
        self.requests.has_samples().unwrap_or(false)
    }

    /// Answer every queued request with the truth of the current instant,
    /// stamped `t_s`; how many were answered. Another version's is ignored.
    pub(crate) fn answer(&mut self, truth: &dyn GroundTruth, t_s: f64) -> Result<usize, IpcError> {
        let mut answered = 0;
        while let Some(r) = self.requests.receive().map_err(ipc_err("receive a truth request"))? {
            if r.version == PROTOCOL_VERSION && r.seq != 0 {
                if truth.tool_tip_true().is_some() {
                    self.send_burnt(truth, r.seq)?;
                }
                self.send_state(truth, t_s, r.seq)?;
                answered += 1;
            }
        }
        Ok(answered)
    }

    /// Publish the truth of the current instant, stamped `t_s`, answering
    /// request `answers` (0: after a step).
    fn send_burnt(&mut self, truth: &dyn GroundTruth, answers: u64) -> Result<(), IpcError> {
        let points: Vec<SurfacePoint> =
            truth.burnt_track().iter().map(|p| SurfacePoint { p: p.coords.into() }).collect();
        let mut sample = self.burnt.loan_slice_uninit(points.len()).map_err(ipc_err("loan a burnt track"))?;
        *sample.user_header_mut() = TruthBurnt { version: PROTOCOL_VERSION, _reserved: 0, answers };
        sample.write_from_slice(&points).send().map_err(ipc_err("send the burnt track"))?;
        Ok(())
    }

    pub(crate) fn send_state(&mut self, truth: &dyn GroundTruth, t_s: f64, answers: u64) -> Result<(), IpcError> {
        self.seq += 1;
        let (header, sections) = state_message(truth, self.seq, answers, t_s);
        let mut sample = self.state.loan_slice_uninit(sections.len()).map_err(ipc_err("loan a truth state"))?;
        *sample.user_header_mut() = header;
        sample.write_from_slice(&sections).send().map_err(ipc_err("send a truth state"))?;
        Ok(())
    }
}

/// The engine's side of a rig's `truth/*` services, for the CLI's metrics.
pub struct TruthLink {
    _node: Node<Ipc>,
    facts_service: PubSub<[u8], TruthFactsHeader>,
    facts_sub: Subscriber<Ipc, [u8], TruthFactsHeader>,
    state_sub: Subscriber<Ipc, [TruthSection], TruthState>,
    burnt_sub: Subscriber<Ipc, [SurfacePoint], TruthBurnt>,
    requests: Publisher<Ipc, TruthRequest, ()>,
    request_seq: u64,
    /// The burnt track that answers the last request, once it came.
    burnt: Option<Vec<Point3<f64>>>,
    facts: Option<TruthFacts>,
    mirror: Option<TruthMirror>,
    /// The answer to the last request, once it came.
    answer: Option<Snapshot>,
    /// Messages refused, and the first refusal's reason.
    rejected: u64,
    first_rejection: Option<String>,
}

impl TruthLink {
    /// Subscribe to rig `rig`'s truth, on a node of its own. Open it before
    /// connecting to the rig: a stepped driver publishes its first instant
    /// again on the engine's sync tick, which a subscriber that exists then
    /// receives.
    pub fn open(rig: &str, iceoryx2_config: Option<&std::path::Path>) -> Result<TruthLink, IpcError> {
        crate::check_rig_name(rig).map_err(IpcError)?;
        let node = crate::node(&format!("sonotree-metrics-{rig}"), iceoryx2_config)?;
        let facts_service = open_slice_service::<u8, TruthFactsHeader>(&node, rig, stream::TRUTH_FACTS, FACTS_QOS)?;
        let facts_sub = facts_service
            .subscriber_builder()
            .create()
            .map_err(ipc_err(format!("subscriber on {}", service_name(rig, stream::TRUTH_FACTS))))?;
        let state_sub = open_slice_service::<TruthSection, TruthState>(&node, rig, stream::TRUTH_STATE, STATE_QOS)?
            .subscriber_builder()
            .create()
            .map_err(ipc_err(format!("subscriber on {}", service_name(rig, stream::TRUTH_STATE))))?;
        let burnt_sub = open_slice_service::<SurfacePoint, TruthBurnt>(&node, rig, stream::TRUTH_BURNT, STATE_QOS)?
            .subscriber_builder()
            .create()
            .map_err(ipc_err(format!("subscriber on {}", service_name(rig, stream::TRUTH_BURNT))))?;
        let requests = publisher(&node, rig, stream::TRUTH_REQUEST, Qos::Queue, REQUEST_SEND_BOUND)?;
        Ok(TruthLink {
            _node: node,
            facts_service,
            facts_sub,
            state_sub,
            burnt_sub,
            requests,
            request_seq: 0,
            burnt: None,
            facts: None,
            mirror: None,
            answer: None,
            rejected: 0,
            first_rejection: None,
        })
    }

    /// Whether any driver publishes the truth (a sonotree simulator serving
    /// the arm creates its publishers before it publishes anything else, so
    /// once the rig is connected this is settled).
    pub fn published(&self) -> bool {
        self.facts_service.dynamic_config().number_of_publishers() > 0
    }

    fn reject(&mut self, why: String) {
        self.rejected += 1;
        self.first_rejection.get_or_insert(why);
    }

    /// Take in what arrived: the newest usable facts, then the newest usable state.
    fn drain(&mut self) {
        let mut refused = vec![];
        loop {
            let parsed = match self.facts_sub.receive() {
                Ok(Some(s)) => parse_facts(s.user_header(), s.payload()),
                Ok(None) => break,
                Err(e) => {
                    refused.push(format!("receiving the truth facts failed: {e:?}"));
                    break;
                }
            };
            match parsed {
                Ok(f) => {
                    if self.facts.as_ref() != Some(&f) {
                        // Another world: the old one's instant is no truth of it.
                        self.mirror = None;
                    }
                    self.facts = Some(f);
                }
                Err(why) => refused.push(why),
            }
        }
        loop {
            let parsed = match self.state_sub.receive() {
                Ok(Some(s)) => match &self.facts {
                    Some(f) => parse_state(s.user_header(), s.payload(), f),
                    // A state before any facts cannot be checked: dropped
                    // (the driver sends its facts first).
                    None => continue,
                },
                Ok(None) => break,
                Err(e) => {
                    refused.push(format!("receiving a truth state failed: {e:?}"));
                    break;
                }
            };
            match (parsed, &self.facts) {
                (Ok(now), Some(_)) if now.answers != 0 => {
                    if now.answers == self.request_seq {
                        self.answer = Some(now);
                    }
                }
                (Ok(now), Some(facts)) => match &mut self.mirror {
                    Some(m) => m.now = now,
                    None => self.mirror = Some(TruthMirror { facts: facts.clone(), now }),
                },
                (Ok(_), None) => {}
                (Err(why), _) => refused.push(format!("a truth state with {why}")),
            }
        }
        loop {
            let parsed = match self.burnt_sub.receive() {
                Ok(Some(s)) => parse_burnt(s.user_header(), s.payload()),
                Ok(None) => break,
                Err(e) => {
                    refused.push(format!("receiving the burnt track failed: {e:?}"));
                    break;
                }
            };
            match parsed {
                Ok((answers, points)) if answers == self.request_seq => self.burnt = Some(points),
                Ok(_) => {}
                Err(why) => refused.push(why),
            }
        }
        for why in refused {
            self.reject(why);
        }
    }

    /// The truth of the instant the driver stamped `t_s` (in lockstep: the
    /// time its answer to the last step carried), if that is the newest.
    pub fn at(&mut self, t_s: f64) -> Option<&TruthMirror> {
        self.drain();
        self.mirror.as_ref().filter(|m| m.now.t_s == t_s)
    }

    /// The newest truth, whatever its instant (free-running drivers).
    pub fn newest(&mut self) -> Option<&TruthMirror> {
        self.drain();
        self.mirror.as_ref()
    }

    /// The whole truth of the driver's current instant, coupled fraction
    /// included: asked for on `truth/request`, waited for at most `timeout`.
    /// With `t_s`, only an answer stamped so (in lockstep: the instant of
    /// the last step's answer). None when no answer came.
    pub fn complete(&mut self, t_s: Option<f64>, timeout: Duration) -> Option<TruthMirror> {
        self.request_seq += 1;
        (self.answer, self.burnt) = (None, None);
        let seq = self.request_seq;
        let r = TruthRequest { version: PROTOCOL_VERSION, _reserved: 0, seq };
        if let Err(e) = self.requests.send_copy(r) {
            self.reject(format!("the truth request could not be sent: {e:?}"));
            return None;
        }
        // A rig with a tool sends its burnt track before the answer's state.
        poll_until(std::time::Instant::now() + timeout, || {
            self.drain();
            let burnt_there = self.burnt.is_some() || self.answer.as_ref().is_some_and(|a| a.tool.is_none());
            (self.answer.is_some() && burnt_there).then_some(())
        })?;
        let mut now = self.answer.take().filter(|a| t_s.is_none_or(|t| a.t_s == t))?;
        now.burnt = self.burnt.take().unwrap_or_default();
        Some(TruthMirror { facts: self.facts.clone()?, now })
    }

    /// Messages refused so far, and why the first was.
    pub fn rejected(&self) -> (u64, Option<&str>) {
        (self.rejected, self.first_rejection.as_deref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sonotree_drivers::Drivers;
    use sonotree_drivers::sim::{SimWorld, presets};

    fn world() -> SimWorld {
        let mut spec = presets::hepatic_branched();
        spec.probe = sonotree_drivers::sim::scenario::ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 32, 32);
        spec.motion.breathing_m = 0.003;
        SimWorld::new(spec).expect("the preset builds")
    }

    /// What the mirror answers is what the world answers, bit for bit, after
    /// a trip through the wire formats.
    #[test]
    fn the_mirror_answers_as_the_world_does() {
        let mut w = world();
        w.step(0.4);
        let wire: FactsWire =
            serde_json::from_slice(&serde_json::to_vec(&FactsWire::from_facts(&w.facts())).expect("json"))
                .expect("parses");
        let facts = wire.to_facts().expect("usable facts");
        assert_eq!(facts, w.facts());
        let (h, sections) = state_message(&w, 7, 3, w.time_s());
        let now = parse_state(&h, &sections, &facts).expect("a usable state");
        let m = TruthMirror { facts, now };
        assert_eq!(m.t_s(), w.time_s());
        assert_eq!(m.t_base_probe_true(), w.t_base_probe_true());
        assert_eq!(m.t_base_flange_true(), w.t_base_flange_true());
        assert_eq!(m.t_base_phantom(), w.t_base_phantom());
        assert_eq!(m.contact_force_true(), w.contact_force_true());
        assert_eq!(m.normal_force_true(), w.normal_force_true());
        assert_eq!(m.coupled_fraction(), w.coupled_fraction());
        assert_eq!(m.vessels(), w.vessels());
        assert_eq!(m.vessel_sections(), w.vessel_sections());
        assert!(!m.vessel_sections().is_empty(), "the probe images a vessel");
        assert_eq!(m.inclusions(), w.inclusions());
        // A step's snapshot leaves the coupled fraction out.
        let (h, sections) = state_message(&w, 8, 0, w.time_s());
        let now = parse_state(&h, &sections, &m.facts).expect("a usable state");
        assert_eq!((now.coupled_fraction, h.coupled), (None, 0));
    }

    /// The layouts of the truth messages.
    #[test]
    fn sizes_are_fixed() {
        assert_eq!(size_of::<TruthFactsHeader>(), 8);
        assert_eq!(size_of::<TruthState>(), 32 + 3 * 56 + 24 + 16 + 8 + 2 * 56);
        assert_eq!(size_of::<TruthBurnt>(), 16);
        assert_eq!(size_of::<TruthRequest>(), 16);
        assert_eq!(size_of::<TruthSection>(), 16 + 16 + 24 + 8);
    }

    /// Bad states and facts are refused with a reason, never used.
    #[test]
    fn bad_truth_is_refused() {
        let w = world();
        let facts = w.facts();
        let (h, sections) = state_message(&w, 1, 1, 0.0);
        let bad = |f: &dyn Fn(&mut TruthState, &mut Vec<TruthSection>)| {
            let (mut h, mut s) = (h, sections.clone());
            f(&mut h, &mut s);
            parse_state(&h, &s, &facts).expect_err("refused")
        };
        assert!(bad(&|h, _| h.version = 1).contains("protocol version 1"));
        assert!(bad(&|h, _| h.t_base_probe[6] = 2.0).contains("not a pose"));
        assert!(bad(&|h, _| h.normal_force_n = f64::NAN).contains("normal force"));
        assert!(bad(&|h, _| h.coupled_fraction = 1.5).contains("coupled fraction"));
        assert!(bad(&|h, _| h.coupled = 2).contains("coupled 2"));
        assert!(bad(&|_, s| s[0].vessel = 99).contains("vessel 99"));
        assert!(bad(&|_, s| s[0].kind = 7).contains("kind 7"));
        assert!(bad(&|_, s| s[0].radius_m = f64::INFINITY).contains("non-finite"));
        let mut wire = FactsWire::from_facts(&facts);
        wire.bmode_rate_hz = 0.0;
        assert!(wire.to_facts().expect_err("refused").contains("B-mode rate"));
        let mut wire = FactsWire::from_facts(&facts);
        wire.vessels[0].radii_m.pop();
        assert!(wire.to_facts().expect_err("refused").contains("radii"));
        assert!(serde_json::from_slice::<FactsWire>(b"{\"width_px\": 3").is_err());
    }
}
