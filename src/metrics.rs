//! Run metrics against the simulator's ground truth, for the report only.
//!
//! The metric code watches the blackboard entries the skills publish
//! (`vessel_center`, `vessel_visible`, `contact_force`, `scanned`,
//! `corrective_moves`, `tracking_time`) and compares them with the simulated
//! world's truth. A metric appears only when its entries exist, so one
//! observer serves every procedure. Skills never see any of this.
//!
//! Tracking is scored on every B-mode frame instant of the scan (the probe's
//! B-mode rate), not only when the tracker moved its estimate, against the
//! scenario's named target vessel (`target:`), never the nearest vessel: a
//! tracker that switched onto the vein or a branch scores the distance to the
//! target. A frame counts as available when the tracker has an estimate that
//! it saw in its last frame (`vessel_visible`); the error statistics take
//! every frame with an estimate, held ones included, since a held position
//! is what Algorithm 1 outputs. A frame's truth (the target where the image
//! plane was at the frame's instant) is scored against the estimate the
//! tracker holds when the next frame comes: its answer to that frame. Scored
//! at the instant itself, every frame would carry one frame period of the
//! probe's motion, an error of the metric, not of the tracker.
//!
//! A procedure that publishes its probe pose (`t_base_probe_fused`,
//! `t_base_probe_raw`: the hepatic scan of seed 003) also has its vessel
//! path scored, under the report's `hepatic` object (see [`hepatic`]).
//!
//! The truth is whatever [`GroundTruth`] the run loop hands over (see
//! [`TruthSource`]): the simulator behind the rig in-process, or, over IPC,
//! the mirror of the simulator in the driver process (sonotree-ipc's
//! `truth` module), which answers bit for bit as that world does. So the
//! metric code is one, and an IPC run in lockstep scores as in-process.
//! Rather than a trait of its own, the metrics read the drivers'
//! [`GroundTruth`], whose [`GroundTruth::facts`] replaced their reads of the
//! scenario spec: one interface of the truth, which the simulator already
//! implements and the mirror implements whole.

use nalgebra::Point3;
use serde_json::{Map, Value as Json, json};
use sonotree_drivers::sim::SimWorld;
use sonotree_drivers::{GroundTruth, ImageGeometry, TruthFacts, VesselKind};
use sonotree_engine::blackboard::{Blackboard, Slot};
use sonotree_engine::value::Value;
use sonotree_ipc::truth::TruthLink;
use sonotree_skills::Rig;

mod hepatic;
mod marking;
mod tcar;

pub use hepatic::MAX_PATH_POINTS;

#[derive(Default)]
pub struct Metrics {
    slots: Option<Slots>,
    /// The procedure's `max_force` limit, N: the true force is timed above it.
    force_limit_n: Option<f64>,
    /// The true contact force over the whole run (lift-off and reactions included).
    true_force: TrueForce,
    /// The probe at the end of the run (set by [`Metrics::observe_end`]).
    end: Option<EndState>,
    /// What stays the same over the run, taken from the truth at the first look.
    facts: Option<TruthFacts>,
    /// The scored vessel, resolved from the world at the first look.
    target: Option<Target>,
    last_center: Option<[f64; 2]>,
    /// Index of the next B-mode frame instant (instant = k / rate).
    next_frame: Option<u64>,
    /// The probe's B-mode rate, Hz (frames to seconds).
    frame_rate_hz: Option<f64>,
    /// The last frame instant's truth, scored at the next instant.
    pending: Option<Pending>,
    /// Every B-mode frame instant of the scan.
    frames: Vec<ScanFrame>,
    /// Moves of the tracker's estimate during the scan.
    updates: Vec<f64>,
    /// (t, measured force N, true normal force N) while scanning.
    force: Vec<(f64, f64, f64)>,
    tracking_ms: Vec<f64>,
    scan_start: Option<nalgebra::Vector3<f64>>,
    scan_started_s: Option<f64>,
    last_scanned: f64,
    last_progress_s: f64,
    /// The vessel path, for a procedure that publishes its probe pose.
    hepatic: Option<hepatic::Hepatic>,
    tcar: Option<tcar::Tcar>,
    marking: Option<marking::Marking>,
}

/// The true normal force over the run: its peak and its excursions above the limit.
#[derive(Default)]
struct TrueForce {
    peak_n: f64,
    /// When the current excursion above the limit began.
    over_since: Option<f64>,
    over_longest_s: f64,
    over_total_s: f64,
    last_t: Option<f64>,
}

impl TrueForce {
    fn add(&mut self, t: f64, force_n: f64, limit_n: Option<f64>) {
        self.peak_n = self.peak_n.max(force_n);
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        match limit_n {
            Some(limit) if force_n > limit => {
                let since = *self.over_since.get_or_insert(t);
                self.over_total_s += dt;
                self.over_longest_s = self.over_longest_s.max(t - since + dt);
            }
            _ => self.over_since = None,
        }
    }
}

/// The probe when the run ended: was it lifted off the skin (the safe state)?
struct EndState {
    true_force_n: f64,
    coupled_fraction: f64,
}

/// Below this true normal force the probe counts as lifted off the skin.
pub const LIFTED_BELOW_N: f64 = 0.05;

struct Slots {
    center: Option<Slot>,
    visible: Option<Slot>,
    force: Option<Slot>,
    scanned: Option<Slot>,
    moves: Option<Slot>,
    tracking_ms: Option<Slot>,
    confidence: Option<Slot>,
}

/// The scenario's target vessel: its index in [`GroundTruth::vessels`], or
/// the name the scenario gave that the phantom does not have.
enum Target {
    Vessel { index: usize, name: String },
    Unknown(String),
}

/// One B-mode frame instant of the scan.
struct ScanFrame {
    t: f64,
    /// Distance of the probe from where the scan began, mm.
    along_mm: f64,
    score: Score,
    /// The tracker's own confidence in its answer was at least
    /// [`CONFIDENT`]; `None` for a tracker that publishes none.
    confident: Option<bool>,
}

/// The confidence that counts as a confident fix for the coverage (the
/// femoral procedure's `min_confidence`).
pub const CONFIDENT: f64 = 0.5;

/// A frame instant's truth, waiting for the tracker's answer.
struct Pending {
    t: f64,
    along_mm: f64,
    /// Where the target crosses the image plane (px; a tortuous target may
    /// cross twice), or its projection when it does not cross; empty when
    /// neither exists.
    truth: Vec<[f64; 2]>,
    /// The radius within which an estimate is on the target there, mm (one
    /// per `truth` point; see [`on_target_radius_mm`]).
    radius_mm: Vec<f64>,
    projected: bool,
}

enum Score {
    /// The tracker has no position yet.
    NoEstimate,
    /// The target neither crosses the image plane nor projects into the image.
    TargetOutOfPlane,
    Scored {
        error_px: f64,
        error_mm: f64,
        /// The tracker saw the vessel in its last frame (else the position is held).
        visible: bool,
        /// Scored against the target's nearest point projected into the plane.
        projected: bool,
        /// The estimate is outside the target's lumen.
        off_target: bool,
    },
}

fn si(bb: &Blackboard, slot: Option<Slot>) -> Option<f64> {
    slot.and_then(|s| bb.get(s)).and_then(Value::as_quantity).map(|q| q.si)
}

/// The truth of an in-process simulator behind the rig (none for other rigs).
pub fn in_process(rig: &Rig) -> Option<&dyn GroundTruth> {
    crate::backend(rig).downcast_ref::<SimWorld>().map(|w| w as &dyn GroundTruth)
}

/// Where a run's metrics read the truth: the simulator behind the rig, in
/// this process, or the mirror of a simulator in a driver process
/// ([`TruthLink`]), which the run loop holds beside the rig and hands to
/// the metrics only.
pub struct TruthSource {
    link: Option<TruthLink>,
    stepped: bool,
    /// Looks at the truth that found no snapshot of the rig's instant.
    missed: u64,
    /// The whole truth at the end of the run, over IPC.
    end: Option<sonotree_ipc::truth::TruthMirror>,
    /// Over IPC, the whole truth at the end did not come.
    end_missing: bool,
}

/// How long the end of a run waits for the driver's whole truth.
const END_TRUTH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

impl TruthSource {
    /// `link`: the rig's truth services (IPC), else the in-process
    /// simulator's; `stepped`: the rig goes in lockstep.
    pub fn new(link: Option<TruthLink>, stepped: bool) -> TruthSource {
        TruthSource { link, stepped, missed: 0, end: None, end_missing: false }
    }

    /// The truth of the rig's current instant, if there is one. Over IPC in
    /// lockstep, the snapshot the driver stamped with the time it answered
    /// the last step with (the instant the rig's readings are of); a tick
    /// without it (a dead link) has no truth and is not scored.
    /// Free-running, the newest snapshot.
    pub fn read<'a>(&'a mut self, rig: &'a Rig) -> Option<&'a dyn GroundTruth> {
        let Some(link) = &mut self.link else { return in_process(rig) };
        let mirror = if self.stepped { link.at(rig.drivers.time_s()) } else { link.newest() };
        if mirror.is_none() {
            self.missed += 1;
        }
        mirror.map(|m| m as &dyn GroundTruth)
    }

    /// The whole truth of the rig's instant once the run is over, for
    /// [`Metrics::observe_end`]: over IPC, asked of the driver (a step's
    /// snapshot leaves out the coupled fraction, which only the end reads).
    pub fn read_end<'a>(&'a mut self, rig: &'a Rig) -> Option<&'a dyn GroundTruth> {
        let Some(link) = &mut self.link else { return in_process(rig) };
        let t_s = self.stepped.then(|| rig.drivers.time_s());
        self.end = link.complete(t_s, END_TRUTH_TIMEOUT);
        self.end_missing = self.end.is_none();
        self.end.as_ref().map(|m| m as &dyn GroundTruth)
    }

    /// What to tell the operator of the truth over IPC, once the run is over.
    pub fn summary(&self) -> Option<String> {
        let link = self.link.as_ref()?;
        let mut parts = vec![];
        if self.missed > 0 {
            parts.push(format!("{} looks found no snapshot of the rig's instant and were not scored", self.missed));
        }
        if self.end_missing {
            parts.push("the driver did not send its truth at the end: no end_* metrics".to_string());
        }
        if let (n, Some(why)) = link.rejected()
            && n > 0
        {
            parts.push(format!("{n} malformed truth messages rejected (the first: {why})"));
        }
        (!parts.is_empty()).then(|| format!("metrics: {}", parts.join("; ")))
    }
}

fn mean_std(v: impl Iterator<Item = f64> + Clone) -> Option<(f64, f64)> {
    let n = v.clone().count();
    if n == 0 {
        return None;
    }
    let mean = v.clone().sum::<f64>() / n as f64;
    let var = v.map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    Some((mean, var.sqrt()))
}

/// Mean, std, 95th percentile (nearest rank) and max; `None` when empty.
fn stats(v: &[f64]) -> Option<[f64; 4]> {
    let (mean, std) = mean_std(v.iter().copied())?;
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    // Not empty (mean_std saw a value), so rank - 1 and len - 1 index it.
    let rank = ((0.95 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some([mean, std, sorted[rank - 1], sorted[sorted.len() - 1]])
}

/// The target the scenario names, else the phantom's first artery (the
/// femoral legs' `femoral_artery`), else its first vessel.
fn resolve_target(facts: &TruthFacts) -> Option<Target> {
    let vessels = &facts.vessels;
    let index = match &facts.target {
        Some(name) => match vessels.iter().position(|v| &v.name == name) {
            Some(i) => i,
            None => return Some(Target::Unknown(name.clone())),
        },
        None => vessels.iter().position(|v| v.kind == VesselKind::Artery).or(
            // A phantom of veins only (the hepatic one) tracks a vein.
            (!vessels.is_empty()).then_some(0),
        )?,
    };
    Some(Target::Vessel { index, name: vessels[index].name.clone() })
}

/// Where the target is in the current image (px, fractional) and whether
/// that is a projection: the crossings of its centreline with the image
/// plane, else (the target does not cross the plane) its centreline point
/// nearest the plane projected onto it, if that lands in the image; empty
/// when neither exists.
fn target_in_image(world: &dyn GroundTruth, facts: &TruthFacts, target: usize) -> (Vec<[f64; 2]>, Vec<f64>, bool) {
    let g = &facts.geometry;
    let sections: Vec<_> = world.vessel_sections().into_iter().filter(|s| s.vessel == target).collect();
    if !sections.is_empty() {
        let radii = sections.iter().map(|s| on_target_radius_mm(facts, target, s.radius_m)).collect();
        return (sections.iter().map(|s| s.center_px).collect(), radii, false);
    }
    let t_probe_base = world.t_base_probe_true().inverse();
    let nearest: Option<Point3<f64>> = world.vessels().into_iter().nth(target).and_then(|v| {
        v.centerline_base.iter().map(|p| t_probe_base * p).min_by(|a, b| a.y.abs().total_cmp(&b.y.abs()))
    });
    let projected: Vec<[f64; 2]> = nearest
        .map(|p| g.probe_to_pixel(&p))
        .filter(|px| px[0] >= 0.0 && px[1] >= 0.0 && px[0] < g.width_px as f64 && px[1] < g.height_px as f64)
        .into_iter()
        .collect();
    let radii = projected.iter().map(|_| on_target_radius_mm(facts, target, 0.0)).collect();
    (projected, radii, true)
}

/// Within this distance of the target's centre an estimate is on the target:
/// the lumen's radius at that frame, or the vessel's narrowest radius before
/// any stenosis where a stenosis narrows the lumen below it (over a stenosis
/// the probe is still over the artery), in mm.
fn on_target_radius_mm(facts: &TruthFacts, target: usize, lumen_m: f64) -> f64 {
    let nominal = facts.vessels.get(target).map_or(0.0, |v| v.nominal_radius_m);
    let nominal = if nominal.is_finite() { nominal } else { 0.0 };
    lumen_m.max(nominal) * 1e3
}

/// Score a frame's truth against the tracker's answer to it.
fn score(p: &Pending, g: &ImageGeometry, center: Option<[f64; 2]>, visible: bool) -> Score {
    let Some(c) = center else { return Score::NoEstimate };
    // Of two crossings of the target, the one the tracker is on.
    let Some((truth, radius_mm)) =
        p.truth.iter().copied().zip(p.radius_mm.iter().copied()).min_by(|a, b| dist(a.0, c).total_cmp(&dist(b.0, c)))
    else {
        return Score::TargetOutOfPlane;
    };
    let du = (truth[0] - c[0]) * g.spacing_m[0];
    let dv = (truth[1] - c[1]) * g.spacing_m[1];
    let error_mm = (du * du + dv * dv).sqrt() * 1e3;
    Score::Scored {
        error_px: dist(truth, c),
        error_mm,
        visible,
        projected: p.projected,
        off_target: error_mm > radius_mm,
    }
}

impl Metrics {
    /// Metrics that time the true contact force above the procedure's
    /// `max_force` limit (`None`: no limit, only the peak is kept).
    pub fn new(force_limit_n: Option<f64>) -> Metrics {
        Metrics { force_limit_n, ..Metrics::default() }
    }

    /// Look at the world once the run is over (its reactions and cleanups
    /// done): is the probe off the skin? `truth`: the world's, if there is one.
    pub fn observe_end(&mut self, now: f64, bb: &Blackboard, truth: Option<&dyn GroundTruth>) {
        let Some(world) = truth else { return };
        if let (Some(t), Some(facts)) = (&mut self.tcar, &self.facts) {
            t.observe_end(world, facts);
        }
        if let Some(k) = &mut self.marking {
            k.observe_end(bb, world);
        }
        let force = world.normal_force_true();
        self.true_force.add(now, force, self.force_limit_n);
        self.end = Some(EndState { true_force_n: force, coupled_fraction: world.coupled_fraction() });
    }

    /// Look at the world after a tick (before the world steps); `truth`:
    /// the world's, if there is one (see [`TruthSource::read`]).
    pub fn observe(&mut self, now: f64, bb: &Blackboard, truth: Option<&dyn GroundTruth>) {
        let Some(world) = truth else { return };
        let facts = &*self.facts.get_or_insert_with(|| world.facts());
        self.true_force.add(now, world.normal_force_true(), self.force_limit_n);
        if self.slots.is_none() {
            self.hepatic = hepatic::Hepatic::new(bb);
            self.tcar = tcar::Tcar::new(bb);
            self.marking = marking::Marking::new(bb);
        }
        if let Some(t) = &mut self.tcar {
            t.observe(bb, world, facts);
        }
        if let Some(k) = &mut self.marking {
            k.observe(bb, world, facts);
        }
        let slots = self.slots.get_or_insert_with(|| Slots {
            center: bb.slot("vessel_center"),
            visible: bb.slot("vessel_visible"),
            force: bb.slot("contact_force"),
            scanned: bb.slot("scanned"),
            moves: bb.slot("corrective_moves"),
            tracking_ms: bb.slot("tracking_time"),
            confidence: bb.slot("tracking_confidence"),
        });
        let pose = world.t_base_probe_true().translation.vector;
        let scanned = si(bb, slots.scanned).unwrap_or(0.0);
        if scanned > 0.0 && self.scan_started_s.is_none() {
            self.scan_started_s = Some(now);
        }
        // Distances along the scan count from where the probe was when the
        // scan began.
        if self.scan_started_s.is_some() && self.scan_start.is_none() {
            self.scan_start = Some(pose);
        }
        let start = self.scan_start.unwrap_or(pose);
        if scanned > self.last_scanned {
            self.last_scanned = scanned;
            self.last_progress_s = now;
        }
        let Some(t0) = self.scan_started_s else {
            // Tracking before the scan (lock-on, calibration) is not scored:
            // the paper's error is over the 20 cm scan.
            return;
        };
        if let Some(h) = &mut self.hepatic {
            h.observe(now, t0, bb, world, facts);
        }
        if let Some(f) = si(bb, slots.force) {
            self.force.push((now, f, world.normal_force_true()));
        }
        // Only a procedure that tracks a vessel has its tracking scored.
        let Some(center_slot) = slots.center else { return };
        let center = match bb.get(center_slot) {
            Some(Value::ImagePoint(c)) => Some(*c),
            _ => None,
        };
        if center.is_some() && self.last_center != center {
            self.last_center = center;
            self.updates.push(now);
            // The compute time of the update that moved the centre (sampled
            // here, where an update is known to have happened).
            if let Some(t) = si(bb, slots.tracking_ms) {
                self.tracking_ms.push(t * 1e3);
            }
        }
        let visible = match slots.visible.and_then(|s| bb.get(s)) {
            Some(Value::Bool(b)) => *b,
            // A tracker that publishes no visibility: its estimate is its word.
            _ => slots.visible.is_none(),
        };
        let confident = slots.confidence.map(|s| si(bb, Some(s)).is_some_and(|c| c >= CONFIDENT));
        let rate = facts.bmode_rate_hz;
        self.frame_rate_hz = Some(rate);
        let target = self.target.get_or_insert_with(|| {
            resolve_target(facts).unwrap_or(Target::Unknown("(the phantom has no vessel)".into()))
        });
        let Target::Vessel { index, .. } = *target else { return };
        // The first frame instant at or after the scan's start.
        let next = self.next_frame.get_or_insert_with(|| (t0 * rate - 1e-9).ceil().max(0.0) as u64);
        let g = facts.geometry;
        // `observe` runs between the tree's tick and the world's step, so
        // the world is one tick behind `now`: the world has produced frame k
        // (at t_k) only once `now > t_k`, and the tracker's answer to frame
        // k stands until the tick with `now > t_(k+1)` processes the next.
        loop {
            if let Some(p) = self.pending.take_if(|p| now + 1e-9 >= p.t + 1.0 / rate) {
                let score = score(&p, &g, center, visible);
                self.frames.push(ScanFrame { t: p.t, along_mm: p.along_mm, score, confident });
            }
            let t = *next as f64 / rate;
            if self.pending.is_some() || now <= t + 1e-9 {
                break;
            }
            *next += 1;
            let (truth, radius_mm, projected) = target_in_image(world, facts, index);
            self.pending = Some(Pending { t, along_mm: (pose - start).norm() * 1e3, truth, radius_mm, projected });
        }
    }

    /// Metrics for the report, and the series behind them (for plots).
    /// None without a truth (a rig that publishes none): nothing was scored,
    /// and a limit's zero time over it would claim what nobody saw.
    pub fn finish(&self, bb: &Blackboard) -> (Map<String, Json>, Json) {
        let mut m = Map::new();
        if self.facts.is_none() {
            return (m, json!({ "tracking_error": [], "contact_force": [] }));
        }
        // The scan ends with its last advance; after it the controller is
        // stopped and the probe lifted, which is no part of the scan.
        let scan_end = self.last_progress_s;
        let force: Vec<&(f64, f64, f64)> = self.force.iter().filter(|f| f.0 <= scan_end).collect();
        let frames: Vec<&ScanFrame> = self.frames.iter().filter(|f| f.t <= scan_end + 1e-9).collect();
        match &self.target {
            Some(Target::Vessel { name, .. }) => {
                let scored: Vec<(f64, f64, f64)> = frames
                    .iter()
                    .filter_map(|f| match f.score {
                        Score::Scored { error_px, error_mm, .. } => Some((f.along_mm, error_px, error_mm)),
                        _ => None,
                    })
                    .collect();
                let available =
                    frames.iter().filter(|f| matches!(f.score, Score::Scored { visible: true, .. })).count();
                let count = |p: fn(&Score) -> bool| frames.iter().filter(|f| p(&f.score)).count();
                m.insert("tracking_target".into(), json!(name));
                m.insert("tracking_frames".into(), json!(frames.len()));
                m.insert("tracking_frames_scored".into(), json!(scored.len()));
                m.insert("tracking_updates".into(), json!(self.updates.iter().filter(|t| **t <= scan_end).count()));
                if !frames.is_empty() {
                    m.insert("tracking_availability".into(), json!(available as f64 / frames.len() as f64));
                }
                m.insert("frames_target_out_of_plane".into(), json!(count(|s| matches!(s, Score::TargetOutOfPlane))));
                // Off the target: scored outside its lumen, or the target not in the image.
                let off: Vec<(f64, bool)> = frames
                    .iter()
                    .filter_map(|f| match f.score {
                        Score::Scored { off_target, .. } => Some((f.t, off_target)),
                        Score::TargetOutOfPlane => Some((f.t, true)),
                        Score::NoEstimate => None,
                    })
                    .collect();
                if !off.is_empty() {
                    let n_off = off.iter().filter(|o| o.1).count();
                    m.insert("tracking_off_target_frames".into(), json!(n_off));
                    m.insert("tracking_off_target_fraction".into(), json!(n_off as f64 / off.len() as f64));
                    let rate = self.frame_rate_hz.unwrap_or(25.0);
                    m.insert("longest_off_target_s".into(), json!(longest_run(&off) as f64 / rate));
                }
                m.insert(
                    "frames_target_projected".into(),
                    json!(count(|s| matches!(s, Score::Scored { projected: true, .. }))),
                );
                for (unit, values) in [
                    ("mm", scored.iter().map(|s| s.2).collect::<Vec<_>>()),
                    ("px", scored.iter().map(|s| s.1).collect::<Vec<_>>()),
                ] {
                    if let Some(s) = stats(&values) {
                        for (stat, v) in ["mean", "std", "p95", "max"].iter().zip(s) {
                            m.insert(format!("tracking_error_{stat}_{unit}"), json!(v));
                        }
                    }
                }
            }
            Some(Target::Unknown(name)) => {
                m.insert("tracking_target_unknown".into(), json!(name));
            }
            None => {}
        }
        // The tracker's own word, no ground truth: how much of the scan's
        // length it followed with a confident fix.
        let mut covered = (0.0, 0.0);
        for w in frames.windows(2) {
            let step = (w[1].along_mm - w[0].along_mm).abs();
            covered.1 += step;
            if w[1].confident == Some(true) {
                covered.0 += step;
            }
        }
        if frames.first().is_some_and(|f| f.confident.is_some()) && covered.1 > 0.0 {
            m.insert("tracking_coverage".into(), json!(covered.0 / covered.1));
            m.insert("tracking_coverage_over_mm".into(), json!(covered.1));
        }
        if let Some((mean, std)) = mean_std(force.iter().map(|f| f.1)) {
            m.insert("contact_force_mean_n".into(), json!(mean));
            m.insert("contact_force_std_n".into(), json!(std));
        }
        if let Some((mean, std)) = mean_std(force.iter().map(|f| f.2)) {
            m.insert("true_contact_force_mean_n".into(), json!(mean));
            m.insert("true_contact_force_std_n".into(), json!(std));
        }
        if self.true_force.last_t.is_some() {
            m.insert("true_force_peak_n".into(), json!(self.true_force.peak_n));
        }
        if let Some(limit) = self.force_limit_n {
            m.insert("force_limit_n".into(), json!(limit));
            m.insert("true_force_over_limit_longest_s".into(), json!(self.true_force.over_longest_s));
            m.insert("true_force_over_limit_total_s".into(), json!(self.true_force.over_total_s));
        }
        if let Some(e) = &self.end {
            m.insert("end_true_force_n".into(), json!(e.true_force_n));
            m.insert("end_coupled_fraction".into(), json!(e.coupled_fraction));
            m.insert("end_lifted_off".into(), json!(e.true_force_n < LIFTED_BELOW_N));
        }
        if let Some(t0) = self.scan_started_s {
            m.insert("scan_length_mm".into(), json!(self.last_scanned * 1e3));
            m.insert("scan_time_s".into(), json!(self.last_progress_s - t0));
        }
        if let Some(n) = self.slots.as_ref().and_then(|s| si(bb, s.moves)) {
            m.insert("corrective_moves".into(), json!(n));
        }
        if let Some((mean, _)) = mean_std(self.tracking_ms.iter().copied()) {
            m.insert("tracking_ms_per_frame".into(), json!(mean));
        }
        let mut series = json!({
            // [distance along the scan mm, error mm, error px] per scored frame.
            "tracking_error": frames.iter().filter_map(|f| match f.score {
                Score::Scored { error_px, error_mm, .. } => Some([f.along_mm, error_mm, error_px]),
                _ => None,
            }).collect::<Vec<_>>(),
            "contact_force": force.iter().step_by(10).map(|f| [f.0, f.1, f.2]).collect::<Vec<_>>(),
        });
        if let Some(t) = &self.tcar {
            m.insert("tcar".into(), Json::Object(t.finish()));
            series["catheter"] = t.series();
        }
        if let Some(k) = &self.marking {
            m.insert("marking".into(), Json::Object(k.finish()));
            if let Some(outlines) = k.series() {
                series["margin"] = outlines;
            }
        }
        if let Some(h) = &self.hepatic {
            let (metrics, path) = h.finish(bb, scan_end);
            m.insert("hepatic".into(), Json::Object(metrics));
            if !path.is_null() {
                series["vessel_path"] = path;
            }
        }
        (m, series)
    }
}

/// The most consecutive frames flagged true.
fn longest_run(flags: &[(f64, bool)]) -> usize {
    let (mut best, mut cur) = (0, 0);
    for (_, f) in flags {
        cur = if *f { cur + 1 } else { 0 };
        best = best.max(cur);
    }
    best
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use sonotree_drivers::VesselSection;
    use sonotree_drivers::sim::presets;
    use sonotree_engine::units::{Dim, Quantity};
    use sonotree_engine::value::ValueType;

    /// A blackboard with the entries the femoral scan publishes.
    struct Board {
        bb: Blackboard,
        center: Slot,
        visible: Slot,
        scanned: Slot,
    }

    impl Board {
        fn new() -> Board {
            let mut bb = Blackboard::default();
            let center = bb.declare("vessel_center", ValueType::ImagePoint);
            let visible = bb.declare("vessel_visible", ValueType::Bool);
            let scanned = bb.declare("scanned", ValueType::Quantity(Dim::LENGTH));
            Board { bb, center, visible, scanned }
        }

        /// The tracker's output at a tick, with the scan `scanned_m` along.
        fn publish(&mut self, center: Option<[f64; 2]>, visible: bool, scanned_m: f64) {
            if let Some(c) = center {
                self.bb.set(self.center, Value::ImagePoint(c)).expect("declared as an image point");
            }
            self.bb.set(self.visible, Value::Bool(visible)).expect("declared as a bool");
            self.bb.set(self.scanned, Value::Quantity(Quantity::new(scanned_m, Dim::LENGTH))).expect("a length");
        }
    }

    /// Volunteer 1's leg, probe over the artery with the vein beside it:
    /// the rig and the two vessels' true sections (pixel, probe frame).
    fn leg() -> (Rig, VesselSection, VesselSection) {
        let world = SimWorld::new(presets::femoral_leg(1)).expect("the preset builds");
        let section = |name: &str| {
            let k = world.spec().phantom.vessels.iter().position(|v| v.name == name).expect("a vessel of the leg");
            world.vessel_sections().into_iter().find(|s| s.vessel == k).expect("crosses the image plane")
        };
        let (artery, vein) = (section("femoral_artery"), section("femoral_vein"));
        (Rig::new(Box::new(world)), artery, vein)
    }

    fn metric(m: &Map<String, Json>, key: &str) -> f64 {
        m.get(key).and_then(Json::as_f64).unwrap_or_else(|| panic!("no {key} in {m:?}"))
    }

    #[test]
    fn a_tracker_on_the_vein_scores_the_distance_to_the_artery() {
        let (rig, artery, vein) = leg();
        let mut b = Board::new();
        let mut metrics = Metrics::default();
        // One second of scan at 1 ms ticks, the tracker locked on the vein.
        for i in 0..=1000 {
            b.publish(Some(vein.center_px), true, (i + 1) as f64 * 1e-5);
            metrics.observe(i as f64 * 1e-3, &b.bb, in_process(&rig));
        }
        let (m, _) = metrics.finish(&b.bb);
        assert_eq!(m["tracking_target"], "femoral_artery");
        let gap_mm = (vein.center_probe - artery.center_probe).norm() * 1e3;
        let err = metric(&m, "tracking_error_mean_mm");
        assert!((err - gap_mm).abs() < 1e-6, "error {err} mm, the vessels {gap_mm} mm apart");
        assert!(metric(&m, "tracking_error_std_mm") < 1e-9, "the same error on every frame");
        let px = dist(vein.center_px, artery.center_px);
        assert!((metric(&m, "tracking_error_mean_px") - px).abs() < 1e-9);
        assert_eq!(metric(&m, "tracking_frames"), 25.0, "25 Hz over 0..=1 s, the last unanswered");
        assert_eq!(metric(&m, "tracking_availability"), 1.0);
        // The vein is further from the artery's centre than its radius: off the target throughout.
        assert_eq!(metric(&m, "tracking_off_target_fraction"), 1.0);
        assert!((metric(&m, "longest_off_target_s") - 1.0).abs() < 1e-9, "25 frames at 25 Hz");
    }

    #[test]
    fn frames_without_an_estimate_or_unseen_count_as_unavailable() {
        let (rig, artery, _) = leg();
        let mut b = Board::new();
        let mut metrics = Metrics::default();
        // 1 s with no estimate yet, 1 s on the artery, 1 s held after misses.
        for i in 0..3000 {
            let (center, visible) = match i / 1000 {
                0 => (None, false),
                1 => (Some(artery.center_px), true),
                _ => (Some(artery.center_px), false),
            };
            b.publish(center, visible, (i + 1) as f64 * 1e-5);
            metrics.observe(i as f64 * 1e-3, &b.bb, in_process(&rig));
        }
        let (m, series) = metrics.finish(&b.bb);
        // Frame instants every 40 ms, frame k scored with the estimate of
        // instant k + 1: frames 0-23 without an estimate, 24-48 seen, 49-73
        // held; frame 74 waits for an answer the run did not give.
        assert_eq!(metric(&m, "tracking_frames"), 74.0);
        assert_eq!(metric(&m, "tracking_frames_scored"), 50.0, "held positions are scored");
        assert!((metric(&m, "tracking_availability") - 25.0 / 74.0).abs() < 1e-12);
        assert!(metric(&m, "tracking_error_max_mm") < 1e-9, "on the artery's true centre");
        assert_eq!(metric(&m, "tracking_off_target_fraction"), 0.0, "held on the artery is on it");
        assert_eq!(series["tracking_error"].as_array().map(Vec::len), Some(50));
        assert_eq!(metric(&m, "frames_target_out_of_plane"), 0.0);
    }

    /// A second on volunteer 1's leg with the probe 5 mm beyond the vessels'
    /// end (y = 110 mm) at `x`, the tracker's estimate at the image centre.
    fn beyond_the_end(x: f64) -> Map<String, Json> {
        let mut spec = presets::femoral_leg(1);
        spec.arm.start_probe_in_phantom = presets::probe_down(x, 0.115, 0.005);
        let rig = Rig::new(Box::new(SimWorld::new(spec).expect("the start is in reach")));
        let (mut b, mut metrics) = (Board::new(), Metrics::default());
        for i in 0..=1000 {
            b.publish(Some([194.0, 255.0]), true, (i + 1) as f64 * 1e-5);
            metrics.observe(i as f64 * 1e-3, &b.bb, in_process(&rig));
        }
        metrics.finish(&b.bb).0
    }

    #[test]
    fn a_target_out_of_the_plane_is_projected_or_unavailable() {
        let end_x = presets::femoral_leg(1).phantom.vessels[0].points_m.last().map(|p| p[0]).expect("points");
        let near = beyond_the_end(end_x);
        assert_eq!(metric(&near, "frames_target_projected"), 25.0, "the artery's end, 5 mm off the plane");
        assert_eq!(metric(&near, "tracking_availability"), 1.0);
        assert!(near.contains_key("tracking_error_mean_mm"));
        // 50 mm to the side, the end's projection is outside the 38 mm image.
        let far = beyond_the_end(end_x + 0.05);
        assert_eq!(metric(&far, "frames_target_out_of_plane"), 25.0);
        assert_eq!(metric(&far, "tracking_availability"), 0.0);
        assert!(!far.contains_key("tracking_error_mean_mm"), "nothing to score against");
    }

    #[test]
    fn coverage_is_the_share_of_the_scan_length_with_a_confident_fix() {
        let (mut rig, artery, _) = leg();
        let mut b = Board::new();
        let confidence = b.bb.declare("tracking_confidence", ValueType::Quantity(Dim::NONE));
        let mut metrics = Metrics::default();
        let start = rig.drivers.arm().expect("an arm").t_base_probe().expect("a pose");
        // Two seconds along the leg at 5 mm/s, confident over the first.
        for i in 0..2000 {
            let along = start.rotation * nalgebra::Vector3::y() * (0.005 * i as f64 * 1e-3);
            let pose = nalgebra::Isometry3::from_parts((start.translation.vector + along).into(), start.rotation);
            rig.drivers.arm().expect("an arm").move_to_pose(pose).expect("in reach");
            let c = if i < 1000 { 0.9 } else { 0.2 };
            b.bb.set(confidence, Value::Quantity(Quantity::plain(c))).expect("a number");
            b.publish(Some(artery.center_px), true, (i + 1) as f64 * 1e-5);
            metrics.observe(i as f64 * 1e-3, &b.bb, in_process(&rig));
            rig.drivers.step(1e-3);
        }
        let (m, _) = metrics.finish(&b.bb);
        let coverage = metric(&m, "tracking_coverage");
        assert!((coverage - 0.5).abs() < 0.05, "coverage {coverage}");
    }

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let [mean, _, p95, max] = stats(&v).expect("not empty");
        assert_eq!((mean, p95, max), (50.5, 95.0, 100.0));
        assert_eq!(stats(&[3.0]).map(|s| s[2]), Some(3.0));
        assert!(stats(&[]).is_none());
    }
}
