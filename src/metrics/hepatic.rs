//! Vessel-path metrics of the hepatic scan (seed 003): the vessel as the
//! scan reconstructs it, scored against the phantom's true centreline.
//!
//! Seed 003 reconstructs the vessel twice from the same scans, once through
//! the encoder kinematics and once through the IMU-fused kinematics (its
//! eq. 2), and compares both with IR tracking. So every run scores both
//! reconstructions here, from the skills' `t_base_probe_raw` and
//! `t_base_probe_fused`, and the true probe pose gives the floor: what a
//! perfect tracker would reconstruct from the same detections (the
//! segmentation's own error and the tissue's deformation under the probe).
//!
//! Frames are paired as the in-plane tracking metric pairs them (see the
//! parent module): the truth at a B-mode frame instant (the true, fused and
//! raw poses, the phantom where it was then, breathing included) against the
//! detection the tracker holds when the next frame comes. Every frame instant
//! with `vessel_visible` counts, not only those a skill accepted: a
//! reconstruction is built from what the tracker said.
//!
//! The metrics appear only when the procedure has a pose entry
//! (`t_base_probe_fused` or `t_base_probe_raw`), so the femoral report is
//! untouched.

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use serde_json::{Map, Value as Json, json};
use sonotree_drivers::{GroundTruth, ImageGeometry, TruthFacts};
use sonotree_engine::blackboard::{Blackboard, Slot};
use sonotree_engine::value::Value;

use super::{Target, mean_std, resolve_target, si, stats};

/// The paths kept in the report's series are decimated to at most this many points.
pub const MAX_PATH_POINTS: usize = 2000;

/// The target's first point lies within another vessel's lumen plus this
/// much when it is a branch leaving that vessel (m).
const BRANCH_ROOT_TOLERANCE_M: f64 = 0.5e-3;
/// A frame whose face is at least this coupled counts as fully coupled
/// (a column or two at the edge of a curved surface aside).
const FULLY_COUPLED: f64 = 0.99;

struct Slots {
    fused: Option<Slot>,
    raw: Option<Slot>,
    center: Option<Slot>,
    visible: Option<Slot>,
    diameter: Option<Slot>,
    com: Option<Slot>,
    corrections: Option<Slot>,
    fsr: Option<Slot>,
    /// `segment_vessel`'s claim that the branch has merged.
    bifurcation: Option<Slot>,
}

/// The vessel-path observer, alive only for a procedure that publishes a probe pose.
pub(super) struct Hepatic {
    slots: Slots,
    target: Option<Target>,
    next_frame: Option<u64>,
    pending: Option<Pending>,
    frames: Vec<Frame>,
    /// The target's and the other vessels' true centrelines (base, m) at the
    /// scan's first frame instant, for the plots.
    vessels_at_start: Option<Vec<VesselLine>>,
    /// (t, FSR reading N if published, true normal force N) every tick of the scan.
    force: Vec<(f64, Option<f64>, f64)>,
    /// (t, c_COM) every tick of the scan.
    com: Vec<(f64, f64)>,
    /// When the tracker first claimed the bifurcation, s.
    claimed_s: Option<f64>,
}

/// A vessel's true centreline (base frame, m) and its widest lumen radius, m.
struct VesselLine {
    name: String,
    line: Vec<Point3<f64>>,
    radius_max_m: f64,
}

/// A frame instant's truth, waiting for the tracker's answer.
struct Pending {
    t: f64,
    fused: Option<Isometry3<f64>>,
    raw: Option<Isometry3<f64>>,
    truth: Isometry3<f64>,
    /// The target's true centreline then, base frame, m.
    centerline: Vec<Point3<f64>>,
    orientation_fused_deg: Option<f64>,
    orientation_raw_deg: Option<f64>,
    /// Where the target crosses the true image plane inside the image (the
    /// crossing nearest the image's lateral centre).
    crossing: Option<Crossing>,
    /// The nearest of the crossings to the target's first point, along it, mm.
    along_min_mm: Option<f64>,
    /// The true image plane cuts the bifurcation: the branch meets another
    /// vessel in it ([`sonotree_drivers::VesselSection::meets_another`]).
    at_bifurcation: bool,
    /// The target lumen's true radius at its crossing in the image (the
    /// crossing nearest the image's lateral centre), as the image shows it, mm.
    target_radius_mm: Option<f64>,
    /// The fraction of the face truly coupled to the tissue.
    coupled_fraction: f64,
}

/// A frame instant, scored.
struct Frame {
    t: f64,
    coupled_fraction: f64,
    orientation_fused_deg: Option<f64>,
    orientation_raw_deg: Option<f64>,
    alignment_deg: Option<f64>,
    along_min_mm: Option<f64>,
    at_bifurcation: bool,
    /// The tracker saw the vessel in the frame: its detection mapped to the base frame.
    detection: Option<Detection>,
}

/// A detection mapped to the base frame through one pose (m), and its
/// distance to the target's true centreline (mm).
type Mapped = (Point3<f64>, f64);

/// Which of a detection's mappings.
type Pick = fn(&Detection) -> Option<Mapped>;

struct Detection {
    fused: Option<Mapped>,
    raw: Option<Mapped>,
    /// Through the true pose (seed 003's IR tracking): the floor.
    truth: Mapped,
    /// Through the true pose, inside the target's lumen: the tracker is on
    /// the named vessel, not on another one beside it.
    on_target: bool,
    /// (estimated, true) lumen diameter, mm.
    diameter_mm: Option<(f64, Option<f64>)>,
}

/// Where a centreline crosses the image plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// The crossing in the probe frame, m.
    pub probe: Point3<f64>,
    /// The centreline's unit tangent there, base frame.
    pub tangent: Unit<Vector3<f64>>,
    /// Arc length from the centreline's first point, m.
    pub along_m: f64,
}

fn pose(bb: &Blackboard, slot: Option<Slot>) -> Option<Isometry3<f64>> {
    match slot.and_then(|s| bb.get(s)) {
        Some(Value::Pose(p)) => Some(*p),
        _ => None,
    }
}

/// Distance from `p` to the polyline `line` (its nearest point, segments
/// included), and the arc length there; `None` for an empty line.
pub fn distance_to_polyline(p: &Point3<f64>, line: &[Point3<f64>]) -> Option<(f64, f64)> {
    let first = line.first()?;
    let mut best = ((p - first).norm(), 0.0);
    let mut along = 0.0;
    for w in line.windows(2) {
        let d = w[1] - w[0];
        let len = d.norm();
        let f = if len > 0.0 { ((p - w[0]).dot(&d) / (len * len)).clamp(0.0, 1.0) } else { 0.0 };
        let dist = (p - (w[0] + d * f)).norm();
        if dist < best.0 {
            best = (dist, along + f * len);
        }
        along += len;
    }
    Some(best)
}

/// Length of a polyline, m.
pub fn polyline_length(line: &[Point3<f64>]) -> f64 {
    line.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Where the centreline `line` (base frame) crosses the image plane of the
/// probe at `t_base_probe` inside the image (laterally within the array,
/// between the face and the imaging depth): the rigid geometry, as IR
/// tracking would see the phantom.
pub fn plane_crossings(t_base_probe: &Isometry3<f64>, line: &[Point3<f64>], g: &ImageGeometry) -> Vec<Crossing> {
    let t_probe_base = t_base_probe.inverse();
    let pts: Vec<Point3<f64>> = line.iter().map(|p| t_probe_base * p).collect();
    let mut out = Vec::new();
    let mut along = 0.0;
    for (s, w) in pts.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let len = (b - a).norm();
        // Half-open, so that a point shared by two segments counts once.
        if (a.y <= 0.0) != (b.y <= 0.0) && a.y != b.y {
            let f = a.y / (a.y - b.y);
            let c = a + (b - a) * f;
            let inside = c.x.abs() <= g.width_m / 2.0 && c.z >= 0.0 && c.z <= g.depth_m;
            if let (true, Some(tangent)) = (inside, Unit::try_new(line[s + 1] - line[s], 1e-12)) {
                out.push(Crossing { probe: c, tangent, along_m: along + f * len });
            }
        }
        along += len;
    }
    out
}

/// Angle between two unit vectors, degrees.
fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Seed 003's orientation error: the angle between the image-plane normal
/// (probe y) of an estimated pose and of the true pose, degrees.
pub fn normal_error_deg(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> f64 {
    angle_deg(&(estimate.rotation * Vector3::y()), &(truth.rotation * Vector3::y()))
}

/// How well the image plane is set across the vessel as seed 003's planner
/// sets it: the angle between the true image normal and the centreline's
/// tangent projected onto the probe face (eq. 4-5 turn the probe about its
/// beam only, so a vessel dipping under a sloped surface leaves a tilt the
/// planner does not correct and this does not count), degrees, the scan's
/// direction not counting (0..=90).
pub fn alignment_error_deg(t_base_probe: &Isometry3<f64>, tangent: &Unit<Vector3<f64>>) -> f64 {
    let t = t_base_probe.rotation.inverse() * tangent.into_inner();
    let face = (t.x * t.x + t.y * t.y).sqrt();
    if face < 1e-12 {
        return 90.0;
    }
    (t.y.abs() / face).clamp(0.0, 1.0).acos().to_degrees()
}

/// Whether the bifurcation was reached: of the frames at which the tracker
/// was following the target, one whose true image plane cut the
/// bifurcation, where the branch meets its parent (their walls meet at the
/// carina, as a sonographer sees the two lumens meet); and the plane's
/// nearest approach to the branch's first point (along the branch, mm)
/// over those frames. `tracked` holds, per frame in time order, (t s, the
/// tracker's centre in the target's lumen, at the bifurcation, along mm of
/// the plane's crossing). Following: on the target at the frame or within
/// [`FOLLOWING_WITHIN_S`] before it, because the tracker loses the whole
/// lumen as the two merge (the union is no lumen's shape, and the image's
/// edge often cuts it), and the merge is what it reports. A tracker on
/// another vessel beside the target is not following it.
pub fn bifurcation(tracked: impl IntoIterator<Item = (f64, bool, bool, Option<f64>)>) -> (bool, Option<f64>) {
    let (mut reached, mut closest, mut last_seen) = (false, None::<f64>, f64::NEG_INFINITY);
    for (t, seen, at, along) in tracked {
        if seen {
            last_seen = t;
        }
        if t - last_seen <= FOLLOWING_WITHIN_S {
            reached |= at;
            if let Some(a) = along {
                closest = Some(closest.map_or(a, |c: f64| c.min(a)));
            }
        }
    }
    (reached, closest)
}

/// How long after the tracker last saw the vessel a frame still counts as
/// followed, for the bifurcation, s.
pub const FOLLOWING_WITHIN_S: f64 = 1.0;

/// Keep at most `max` of `v`, evenly spaced, the last one included.
fn decimate<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    if v.len() <= max || max < 2 {
        return v.to_vec();
    }
    let step = (v.len() - 1) as f64 / (max - 1) as f64;
    (0..max).map(|i| v[((i as f64 * step).round() as usize).min(v.len() - 1)]).collect()
}

fn mm(p: &Point3<f64>) -> [f64; 3] {
    [p.x * 1e3, p.y * 1e3, p.z * 1e3]
}

/// Mean, std, p95 and max of `v` under `{prefix}_{stat}_{unit}`.
fn insert_stats(m: &mut Map<String, Json>, prefix: &str, unit: &str, v: &[f64]) {
    if let Some(s) = stats(v) {
        for (stat, x) in ["mean", "std", "p95", "max"].iter().zip(s) {
            m.insert(format!("{prefix}_{stat}_{unit}"), json!(x));
        }
    }
}

impl Hepatic {
    /// The observer for a procedure whose blackboard has a probe pose entry, else `None`.
    pub(super) fn new(bb: &Blackboard) -> Option<Hepatic> {
        let slots = Slots {
            fused: bb.slot("t_base_probe_fused"),
            raw: bb.slot("t_base_probe_raw"),
            center: bb.slot("vessel_center"),
            visible: bb.slot("vessel_visible"),
            diameter: bb.slot("vessel_diameter"),
            com: bb.slot("coupling_com"),
            corrections: bb.slot("coupling_corrections"),
            fsr: bb.slot("fsr_force"),
            bifurcation: bb.slot("bifurcation"),
        };
        (slots.fused.is_some() || slots.raw.is_some()).then(|| Hepatic {
            slots,
            target: None,
            next_frame: None,
            pending: None,
            frames: Vec::new(),
            vessels_at_start: None,
            force: Vec::new(),
            com: Vec::new(),
            claimed_s: None,
        })
    }

    /// Look at the world after a tick of the scan (begun at `t0`), before the world steps.
    pub(super) fn observe(&mut self, now: f64, t0: f64, bb: &Blackboard, world: &dyn GroundTruth, facts: &TruthFacts) {
        self.force.push((now, si(bb, self.slots.fsr), world.normal_force_true()));
        if let Some(c) = si(bb, self.slots.com) {
            self.com.push((now, c));
        }
        if self.claimed_s.is_none() && matches!(self.slots.bifurcation.and_then(|s| bb.get(s)), Some(Value::Bool(true)))
        {
            self.claimed_s = Some(now);
        }
        let target = self.target.get_or_insert_with(|| {
            resolve_target(facts).unwrap_or(Target::Unknown("(the phantom has no vessel)".into()))
        });
        let Target::Vessel { index, .. } = *target else { return };
        let rate = facts.bmode_rate_hz;
        let g = facts.geometry;
        let mut next = *self.next_frame.get_or_insert_with(|| (t0 * rate - 1e-9).ceil().max(0.0) as u64);
        // The same instants and pairing as the in-plane tracking metric.
        loop {
            if let Some(p) = self.pending.take_if(|p| now + 1e-9 >= p.t + 1.0 / rate) {
                let frame = self.answer(p, bb, &g);
                self.frames.push(frame);
            }
            let t = next as f64 / rate;
            if self.pending.is_some() || now <= t + 1e-9 {
                break;
            }
            next += 1;
            self.pending = Some(self.instant(t, bb, world, facts, index));
        }
        self.next_frame = Some(next);
    }

    /// The truth at a frame instant: the poses, the target where it is now.
    fn instant(
        &mut self,
        t: f64,
        bb: &Blackboard,
        world: &dyn GroundTruth,
        facts: &TruthFacts,
        target: usize,
    ) -> Pending {
        let g = &facts.geometry;
        let vessels = world.vessels();
        if self.vessels_at_start.is_none() {
            let line = |v: &sonotree_drivers::VesselTruth| VesselLine {
                name: v.name.clone(),
                line: v.centerline_base.clone(),
                radius_max_m: v.radii_m.iter().copied().fold(0.0, f64::max),
            };
            self.vessels_at_start = Some(vessels.iter().map(line).collect());
        }
        let centerline = vessels.into_iter().nth(target).map(|v| v.centerline_base).unwrap_or_default();
        let truth = world.t_base_probe_true();
        let (fused, raw) = (pose(bb, self.slots.fused), pose(bb, self.slots.raw));
        let crossings = plane_crossings(&truth, &centerline, g);
        let crossing = crossings.iter().copied().min_by(|a, b| a.probe.x.abs().total_cmp(&b.probe.x.abs()));
        let along_min_mm = crossings.iter().map(|c| c.along_m * 1e3).min_by(f64::total_cmp);
        // The branch meeting another vessel in the image, as the frame
        // draws the deformed tissue, not the undeformed centrelines: under
        // the probe's press the two differ by millimetres.
        let sections = world.vessel_sections();
        let at_bifurcation = sections.iter().any(|a| a.vessel == target && a.in_image && a.meets_another);
        let target_radius_mm = sections
            .iter()
            .filter(|s| s.vessel == target && s.in_image)
            .min_by(|a, b| a.center_probe.x.abs().total_cmp(&b.center_probe.x.abs()))
            .map(|s| s.radius_m * 1e3);
        Pending {
            t,
            fused,
            raw,
            truth,
            orientation_fused_deg: fused.map(|f| normal_error_deg(&f, &truth)),
            orientation_raw_deg: raw.map(|r| normal_error_deg(&r, &truth)),
            crossing,
            along_min_mm,
            at_bifurcation,
            target_radius_mm,
            centerline,
            coupled_fraction: world.coupled_fraction(),
        }
    }

    /// Score a frame instant's truth against the tracker's answer to it.
    fn answer(&self, p: Pending, bb: &Blackboard, g: &ImageGeometry) -> Frame {
        let center = match self.slots.center.and_then(|s| bb.get(s)) {
            Some(Value::ImagePoint(c)) => Some(*c),
            _ => None,
        };
        let visible = match self.slots.visible.and_then(|s| bb.get(s)) {
            Some(Value::Bool(b)) => *b,
            // A tracker that publishes no visibility: its estimate is its word.
            _ => self.slots.visible.is_none(),
        };
        let detection = center.filter(|_| visible).and_then(|[u, v]| {
            let in_probe = g.pixel_to_probe(u, v);
            let score = |t: &Isometry3<f64>| {
                let q = t * in_probe;
                distance_to_polyline(&q, &p.centerline).map(|(d, _)| (q, d * 1e3))
            };
            let truth = score(&p.truth)?;
            Some(Detection {
                fused: p.fused.as_ref().and_then(score),
                raw: p.raw.as_ref().and_then(score),
                on_target: p.target_radius_mm.is_some_and(|r| truth.1 <= r),
                truth,
                diameter_mm: si(bb, self.slots.diameter).map(|d| (d * 1e3, p.target_radius_mm.map(|r| 2.0 * r))),
            })
        });
        Frame {
            t: p.t,
            coupled_fraction: p.coupled_fraction,
            orientation_fused_deg: p.orientation_fused_deg,
            orientation_raw_deg: p.orientation_raw_deg,
            alignment_deg: p.crossing.map(|c| alignment_error_deg(&p.truth, &c.tangent)),
            along_min_mm: p.along_min_mm,
            at_bifurcation: p.at_bifurcation,
            detection,
        }
    }

    /// Is the target a branch: does its first point lie in another vessel's lumen?
    fn is_branch(vessels: &[VesselLine], target: usize) -> bool {
        let Some(root) = vessels.get(target).and_then(|v| v.line.first()) else { return false };
        vessels.iter().enumerate().filter(|(k, _)| *k != target).any(|(_, v)| {
            distance_to_polyline(root, &v.line).is_some_and(|(d, _)| d <= v.radius_max_m + BRANCH_ROOT_TOLERANCE_M)
        })
    }

    /// The `hepatic` metrics object and the `vessel_path` series, over the
    /// scan up to `scan_end` (its last advance).
    pub(super) fn finish(&self, bb: &Blackboard, scan_end: f64) -> (Map<String, Json>, Json) {
        let mut m = Map::new();
        let frames: Vec<&Frame> = self.frames.iter().filter(|f| f.t <= scan_end + 1e-9).collect();
        let (index, name) = match &self.target {
            Some(Target::Vessel { index, name }) => (*index, name.clone()),
            Some(Target::Unknown(name)) => {
                m.insert("target_unknown".into(), json!(name));
                return (m, Json::Null);
            }
            None => return (m, Json::Null),
        };
        m.insert("target".into(), json!(name));
        m.insert("frames".into(), json!(frames.len()));
        let detections: Vec<&Detection> = frames.iter().filter_map(|f| f.detection.as_ref()).collect();
        m.insert("detections".into(), json!(detections.len()));
        m.insert("detections_on_target".into(), json!(detections.iter().filter(|d| d.on_target).count()));
        if !frames.is_empty() {
            m.insert("availability".into(), json!(detections.len() as f64 / frames.len() as f64));
        }
        let err = |pick: Pick| -> Vec<f64> { detections.iter().filter_map(|d| pick(d)).map(|x| x.1).collect() };
        insert_stats(&mut m, "path_error_fused", "mm", &err(|d| d.fused));
        insert_stats(&mut m, "path_error_raw", "mm", &err(|d| d.raw));
        insert_stats(&mut m, "path_error_true_pose", "mm", &err(|d| Some(d.truth)));
        let series_of =
            |pick: fn(&Frame) -> Option<f64>| -> Vec<f64> { frames.iter().filter_map(|f| pick(f)).collect() };
        insert_stats(&mut m, "orientation_error_fused", "deg", &series_of(|f| f.orientation_fused_deg));
        insert_stats(&mut m, "orientation_error_raw", "deg", &series_of(|f| f.orientation_raw_deg));
        let alignment = series_of(|f| f.alignment_deg);
        m.insert("alignment_frames".into(), json!(alignment.len()));
        insert_stats(&mut m, "alignment_error", "deg", &alignment);

        let vessels = self.vessels_at_start.as_deref().unwrap_or(&[]);
        if Self::is_branch(vessels, index) {
            let line = &vessels[index].line;
            // Up to the tracker's claim, which may come after the last
            // advance (the plane still turns while the vessel is centred),
            // else over the scan.
            let end = self.claimed_s.unwrap_or(scan_end);
            let frames: Vec<&Frame> = self.frames.iter().filter(|f| f.t <= end + 1e-9).collect();
            let on_target = |f: &Frame| f.detection.as_ref().is_some_and(|d| d.on_target);
            let (reached, closest) =
                bifurcation(frames.iter().map(|f| (f.t, on_target(f), f.at_bifurcation, f.along_min_mm)));
            m.insert("bifurcation_reached".into(), json!(reached));
            if let Some(c) = closest {
                m.insert("bifurcation_closest_mm".into(), json!(c));
            }
            m.insert("branch_length_mm".into(), json!(polyline_length(line) * 1e3));
            // Progress of the true image plane toward the bifurcation, from
            // where the scan began: 1 when it got there.
            let start = frames.iter().find_map(|f| f.along_min_mm);
            let nearest = frames.iter().filter_map(|f| f.along_min_mm).min_by(f64::total_cmp);
            if let (Some(s), Some(n)) = (start, nearest) {
                m.insert("branch_start_along_mm".into(), json!(s));
                m.insert("branch_covered_mm".into(), json!((s - n).max(0.0)));
                if s > 0.0 {
                    m.insert("scan_progress_fraction".into(), json!(((s - n) / s).clamp(0.0, 1.0)));
                }
            }
        }

        if let Some(n) = si(bb, self.slots.corrections) {
            m.insert("coupling_corrections".into(), json!(n));
        }
        // How well the face stayed coupled, by the truth (whatever the
        // coupling classifier said): the mean coupled fraction of the face
        // over the scan's frames, and the share of frames fully coupled.
        let coupled: Vec<f64> = frames.iter().map(|f| f.coupled_fraction).collect();
        if let Some((mean, _)) = mean_std(coupled.iter().copied()) {
            m.insert("coupled_fraction_true_mean".into(), json!(mean));
            let full = coupled.iter().filter(|&&c| c >= FULLY_COUPLED).count() as f64 / coupled.len() as f64;
            m.insert("fully_coupled_frames_true".into(), json!(full));
        }
        let com: Vec<f64> = self.com.iter().filter(|c| c.0 <= scan_end).map(|c| c.1).collect();
        if let Some((mean, _)) = mean_std(com.iter().copied()) {
            m.insert("coupling_com_mean".into(), json!(mean));
            m.insert("coupling_com_min".into(), json!(com.iter().copied().fold(f64::INFINITY, f64::min)));
        }
        let force: Vec<&(f64, Option<f64>, f64)> = self.force.iter().filter(|f| f.0 <= scan_end).collect();
        for (key, v) in [
            ("fsr_force", force.iter().filter_map(|f| f.1).collect::<Vec<_>>()),
            ("true_normal_force", force.iter().map(|f| f.2).collect()),
        ] {
            if let Some([mean, std, _, max]) = stats(&v) {
                m.insert(format!("{key}_mean_n"), json!(mean));
                m.insert(format!("{key}_std_n"), json!(std));
                m.insert(format!("{key}_max_n"), json!(max));
            }
        }
        let diameters: Vec<(f64, Option<f64>)> = detections.iter().filter_map(|d| d.diameter_mm).collect();
        if let Some((mean, _)) = mean_std(diameters.iter().map(|d| d.0)) {
            m.insert("vessel_diameter_mean_mm".into(), json!(mean));
        }
        if let Some((mean, _)) = mean_std(diameters.iter().filter_map(|d| Some((d.0 - d.1?).abs()))) {
            m.insert("vessel_diameter_error_mean_mm".into(), json!(mean));
        }

        let path = |pick: Pick| -> Vec<[f64; 3]> {
            let pts: Vec<[f64; 3]> = detections.iter().filter_map(|d| pick(d)).map(|x| mm(&x.0)).collect();
            decimate(&pts, MAX_PATH_POINTS)
        };
        let line_mm = |l: &[Point3<f64>]| l.iter().map(mm).collect::<Vec<_>>();
        let series = json!({
            "target": name,
            // The true centrelines at the scan's first frame (base frame, mm).
            "centerline_mm": vessels.get(index).map(|v| line_mm(&v.line)).unwrap_or_default(),
            "vessels": vessels.iter().enumerate().filter(|(k, _)| *k != index)
                .map(|(_, v)| json!({ "name": v.name, "centerline_mm": line_mm(&v.line) })).collect::<Vec<_>>(),
            // The detections mapped to the base frame, mm, at most MAX_PATH_POINTS each.
            "fused_mm": path(|d| d.fused),
            "raw_mm": path(|d| d.raw),
            "true_pose_mm": path(|d| Some(d.truth)),
        });
        (m, series)
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use nalgebra::{Translation3, UnitQuaternion};
    use sonotree_drivers::sim::scenario::{PoseSpec, ProbeSpec};
    use sonotree_drivers::sim::{SimWorld, imaging, presets};
    use sonotree_engine::units::{Dim, Quantity};
    use sonotree_engine::value::ValueType;
    use sonotree_skills::Rig;

    use super::super::Metrics;
    use super::*;

    fn probe_down_at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        PoseSpec::new([x, y, z], [PI, 0.0, 0.0]).to_isometry()
    }

    fn small_geometry() -> ImageGeometry {
        imaging::geometry(&ProbeSpec::sized(0.025, 0.04, 32, 32))
    }

    /// A straight vessel along base y, 20 mm under a probe pointing down at the origin.
    fn straight() -> Vec<Point3<f64>> {
        (0..=10).map(|k| Point3::new(0.0, -0.05 + 0.01 * k as f64, -0.02)).collect()
    }

    #[test]
    fn a_pose_2_mm_off_reconstructs_the_vessel_2_mm_off() {
        let (line, g) = (straight(), small_geometry());
        let truth = probe_down_at(0.0, 0.0, 0.0);
        let [u, v] = g.probe_to_pixel(&(truth.inverse() * Point3::new(0.0, 0.0, -0.02)));
        let detection = g.pixel_to_probe(u, v);
        let error_mm = |t: Isometry3<f64>| distance_to_polyline(&(t * detection), &line).map(|d| d.0 * 1e3);
        assert!(error_mm(truth).is_some_and(|e| e < 1e-9), "the true pose puts it on the centreline");
        let across = Translation3::new(0.002, 0.0, 0.0) * truth;
        assert!(error_mm(across).is_some_and(|e| (e - 2.0).abs() < 1e-9), "{:?}", error_mm(across));
        let deeper = Translation3::new(0.0, 0.0, -0.002) * truth;
        assert!(error_mm(deeper).is_some_and(|e| (e - 2.0).abs() < 1e-9));
        // Along the vessel, the reconstruction stays on it.
        let along = Translation3::new(0.0, 0.003, 0.0) * truth;
        assert!(error_mm(along).is_some_and(|e| e < 1e-9));
        // Beyond the vessel's end, the distance is to its end point.
        let beyond = Point3::new(0.0, 0.053, -0.024);
        let (d, s) = distance_to_polyline(&beyond, &line).expect("a line");
        assert!((d - 0.005).abs() < 1e-12 && (s - 0.1).abs() < 1e-12, "{d} {s}");
    }

    #[test]
    fn orientation_error_is_the_angle_between_image_normals() {
        let truth = probe_down_at(0.01, 0.02, 0.0);
        let turned = |axis: Vector3<f64>, deg: f64| {
            let r = UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), deg.to_radians());
            Isometry3::from_parts(truth.translation, truth.rotation * r)
        };
        // Tilts about the array (x) or the beam (z) turn the normal; a turn about it does not.
        assert!((normal_error_deg(&turned(Vector3::x(), 3.0), &truth) - 3.0).abs() < 1e-9);
        assert!((normal_error_deg(&turned(Vector3::z(), 5.0), &truth) - 5.0).abs() < 1e-9);
        assert!(normal_error_deg(&turned(Vector3::y(), 10.0), &truth) < 1e-6);
        // Alignment with a vessel along base y: the normal along it is 0,
        // either way round; yawed 20 deg, 20 deg.
        let tangent = Vector3::y_axis();
        assert!(alignment_error_deg(&truth, &tangent) < 1e-6);
        assert!(alignment_error_deg(&truth, &-tangent) < 1e-6);
        assert!((alignment_error_deg(&turned(Vector3::z(), 20.0), &tangent) - 20.0).abs() < 1e-9);
    }

    #[test]
    fn the_bifurcation_counts_where_the_vessels_meet_while_followed() {
        let reached = [(0.0, true, false, Some(12.0)), (0.04, true, true, Some(8.9)), (3.0, false, true, Some(0.5))];
        assert_eq!(bifurcation(reached), (true, Some(8.9)));
        // The lumen lost as it merges: the merge just after still counts.
        let merging = [(0.0, true, false, Some(9.0)), (0.04, false, true, Some(8.8)), (0.08, false, true, Some(8.6))];
        assert_eq!(bifurcation(merging), (true, Some(8.6)));
        // At the bifurcation only long after the tracker had lost the vessel: not reached.
        assert_eq!(
            bifurcation([
                (0.0, false, true, Some(1.0)),
                (1.0, true, false, Some(9.5)),
                (1.04, true, false, None),
                (2.1, false, true, Some(1.0))
            ]),
            (false, Some(9.5))
        );
        assert_eq!(bifurcation([(0.0, true, false, None)]), (false, None));
        // The plane's crossing, along an L-shaped centreline: 10 mm down x, then along y.
        let line = [Point3::new(-0.01, -0.02, -0.02), Point3::new(-0.01, -0.01, -0.02), Point3::new(0.0, -0.01, -0.02)];
        let plane_at = |y: f64| plane_crossings(&probe_down_at(-0.005, y, 0.0), &line, &small_geometry());
        let c = plane_at(-0.013);
        assert_eq!(c.len(), 1);
        assert!((c[0].along_m - 0.007).abs() < 1e-12, "{:?}", c[0]);
        assert!((c[0].tangent.y.abs() - 1.0).abs() < 1e-12);
        // Past the corner the plane is along the second leg: no crossing.
        assert!(plane_at(-0.005).is_empty());
    }

    #[test]
    fn paths_are_decimated_evenly_keeping_both_ends() {
        let v: Vec<usize> = (0..10_001).collect();
        let d = decimate(&v, MAX_PATH_POINTS);
        assert_eq!(d.len(), MAX_PATH_POINTS);
        assert_eq!((d[0], d[d.len() - 1]), (0, 10_000));
        assert_eq!(decimate(&v[..5], 2000).len(), 5);
    }

    /// The hepatic skills' blackboard entries.
    struct Board {
        bb: Blackboard,
        fused: Slot,
        raw: Slot,
        center: Slot,
        visible: Slot,
        diameter: Slot,
        com: Slot,
        corrections: Slot,
        fsr: Slot,
        scanned: Slot,
    }

    impl Board {
        fn new() -> Board {
            let mut bb = Blackboard::default();
            let length = ValueType::Quantity(Dim::LENGTH);
            Board {
                fused: bb.declare("t_base_probe_fused", ValueType::Pose),
                raw: bb.declare("t_base_probe_raw", ValueType::Pose),
                center: bb.declare("vessel_center", ValueType::ImagePoint),
                visible: bb.declare("vessel_visible", ValueType::Bool),
                diameter: bb.declare("vessel_diameter", length),
                com: bb.declare("coupling_com", ValueType::Quantity(Dim::NONE)),
                corrections: bb.declare("coupling_corrections", ValueType::Quantity(Dim::NONE)),
                fsr: bb.declare("fsr_force", ValueType::Quantity(Dim::FORCE)),
                scanned: bb.declare("scanned", length),
                bb,
            }
        }

        fn set(&mut self, slot: Slot, v: Value) {
            self.bb.set(slot, v).expect("declared with this type");
        }
    }

    /// One second of a hand-fed "scan" of the hepatic phantom (32 x 32
    /// images, the phantom breathing 3 mm) with the probe at `start` (the
    /// preset's when `None`): the tracker on the branch's true section, the
    /// fused pose the true one 2 mm across the vessel, the raw one tilted
    /// 3 deg about the array.
    fn hand_fed(start: Option<PoseSpec>) -> (Map<String, Json>, Json) {
        let mut spec = presets::hepatic_branched();
        spec.probe = ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 32, 32);
        spec.target = Some("branch".into());
        spec.motion.breathing_m = 0.003;
        // The poses' errors are fed by hand below: the worn wrist's zero
        // error and cable pull would only move the true plane off the
        // places the tests put it.
        spec.arm.wrist_encoder_offset_rad = [0.0; 3];
        spec.arm.cable_pull_n = [0.0; 3];
        if let Some(s) = start {
            spec.arm.start_probe_in_phantom = s;
        }
        let mut rig = Rig::new(Box::new(SimWorld::new(spec).expect("the preset builds")));
        let (mut b, mut metrics) = (Board::new(), Metrics::default());
        let (period, rate) = (0.004, 25.0);
        let mut frame = None;
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3f64.to_radians());
        for i in 0..=250 {
            let now = i as f64 * period;
            let world = super::super::in_process(&rig).expect("a sim world");
            let truth = world.t_base_probe_true();
            let branch = world.vessels().into_iter().position(|v| v.name == "branch").expect("a branch");
            // A new frame: the tracker reads the branch's section off it.
            let k = ((now - 1e-9) * rate).floor() as i64;
            if frame.as_ref().is_none_or(|(f, _)| *f != k) {
                let s = world.vessel_sections().into_iter().find(|s| s.vessel == branch && s.in_image);
                let s = s.expect("the branch is in the image");
                frame = Some((k, s));
            }
            let (_, s) = frame.clone().expect("set above");
            // 2 mm across the vessel, in the image plane: along the array.
            let across = Translation3::from(truth.rotation * Vector3::new(0.002, 0.0, 0.0));
            b.set(b.fused, Value::Pose(across * truth));
            b.set(b.raw, Value::Pose(Isometry3::from_parts(truth.translation, truth.rotation * tilt)));
            b.set(b.center, Value::ImagePoint(s.center_px));
            b.set(b.visible, Value::Bool(true));
            b.set(b.diameter, Value::Quantity(Quantity::new(2.0 * s.radius_m + 0.0005, Dim::LENGTH)));
            b.set(b.com, Value::Quantity(Quantity::plain(0.8)));
            b.set(b.corrections, Value::Quantity(Quantity::plain(2.0)));
            b.set(b.fsr, Value::Quantity(Quantity::new(1.5, Dim::FORCE)));
            b.set(b.scanned, Value::Quantity(Quantity::new((i + 1) as f64 * 1e-5, Dim::LENGTH)));
            metrics.observe(now, &b.bb, super::super::in_process(&rig));
            rig.drivers.step(period);
        }
        let (mut m, series) = metrics.finish(&b.bb);
        let Some(Json::Object(h)) = m.remove("hepatic") else { panic!("no hepatic metrics in {m:?}") };
        (h, series["vessel_path"].clone())
    }

    fn metric(m: &Map<String, Json>, key: &str) -> f64 {
        m.get(key).and_then(Json::as_f64).unwrap_or_else(|| panic!("no {key} in {m:?}"))
    }

    #[test]
    fn a_hand_fed_hepatic_scan_scores_both_kinematics_against_the_branch() {
        let (m, path) = hand_fed(None);
        assert_eq!(m["target"], "branch");
        assert_eq!(metric(&m, "frames"), 25.0, "25 Hz over 0..=1 s, the last unanswered");
        assert_eq!(metric(&m, "availability"), 1.0);
        // Through the true pose the detection is on the centreline where the
        // phantom was at the frame (no contact, so no deformation).
        assert!(metric(&m, "path_error_true_pose_max_mm") < 1e-6, "{m:?}");
        let fused = metric(&m, "path_error_fused_mean_mm");
        assert!((fused - 2.0).abs() < 0.02, "fused {fused} mm");
        assert!(metric(&m, "path_error_fused_std_mm") < 0.02);
        assert!(metric(&m, "orientation_error_fused_max_deg") < 1e-6);
        let raw = metric(&m, "orientation_error_raw_mean_deg");
        assert!((raw - 3.0).abs() < 1e-6, "raw {raw} deg");
        // Tilted about the array, the detection slides along the vessel: a
        // small path error for a large orientation error.
        assert!(metric(&m, "path_error_raw_max_mm") < 1.0, "{m:?}");
        // Pointing straight down over the branch's straight section, the
        // image normal lies along the branch's heading: the branch dips
        // some 18 deg with the convex surface there, which the probe's
        // turn about its beam cannot and the metric does not count.
        let alignment = metric(&m, "alignment_error_mean_deg");
        assert!(alignment < 2.0, "{m:?}");
        assert_eq!(m["bifurcation_reached"], false);
        let start = metric(&m, "branch_start_along_mm");
        assert!(start > 50.0 && start < metric(&m, "branch_length_mm"), "{m:?}");
        assert!((metric(&m, "bifurcation_closest_mm") - start).abs() < 0.5, "breathing only");
        assert!(metric(&m, "scan_progress_fraction") < 0.01);
        assert_eq!(metric(&m, "coupling_corrections"), 2.0);
        // The probe hangs above the surface: nothing truly coupled, whatever
        // c_COM the board was fed.
        assert_eq!(metric(&m, "coupled_fraction_true_mean"), 0.0);
        assert_eq!(metric(&m, "fully_coupled_frames_true"), 0.0);
        assert!((metric(&m, "coupling_com_mean") - 0.8).abs() < 1e-9);
        assert!((metric(&m, "fsr_force_mean_n") - 1.5).abs() < 1e-12);
        assert_eq!(metric(&m, "true_normal_force_max_n"), 0.0, "5 mm above the surface");
        assert!((metric(&m, "vessel_diameter_error_mean_mm") - 0.5).abs() < 1e-6);
        // The series behind the plots: a path per kinematics and the true centreline.
        for key in ["fused_mm", "raw_mm", "true_pose_mm"] {
            assert_eq!(path[key].as_array().map(Vec::len), Some(25), "{key}");
        }
        assert_eq!(path["target"], "branch");
        assert!(path["centerline_mm"].as_array().is_some_and(|c| c.len() > 20));
        assert_eq!(path["vessels"][0]["name"], "main");
    }

    #[test]
    fn a_plane_at_the_branch_root_reaches_the_bifurcation() {
        let spec = presets::hepatic_branched();
        // Half a millimetre down the branch from its root, the array's
        // centre 4 mm to the side (the branch heads off at 65 deg).
        let [p0, p1] = [0, 1].map(|k| spec.phantom.vessels[1].points_m[k]);
        let y = p0[1] + 0.2 * (p1[1] - p0[1]);
        let surface = presets::surface_z(spec.phantom.surface, p0[0], y);
        let (m, _) = hand_fed(Some(presets::probe_down(p0[0] + 0.004, y, surface + 0.005)));
        assert_eq!(m["bifurcation_reached"], true, "{m:?}");
        let closest = metric(&m, "bifurcation_closest_mm");
        // The wrist's sag under the probe's weight moves the true plane a
        // millimetre or so further along the branch than commanded.
        assert!(closest > 0.0 && closest < 3.0, "{closest} mm");
    }
}
