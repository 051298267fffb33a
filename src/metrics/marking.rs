//! Tumour margin metrics (seed 004 §III.I, §IV.A), scored against the
//! simulator's ground truth when the plan is published:
//!
//! - the true margin area: the true tumour (the scenario's inclusion, an
//!   ellipsoid, or several that touch: an irregular tumour, whose margin is
//!   the union of theirs) grown by the plan's margin along its exact normals, projected onto the
//!   true surface by the plan's method (CPP: closest point; DPP: along the
//!   direction from the true centre to its closest surface point), and its
//!   outline in the tangent plane at the surface point closest to the true
//!   centre. This is the truth built the way the plan is built, from the
//!   real tumour and surface instead of the scanned ones, as seed 004 built
//!   its reference from IR-tracked rather than IMU-fused poses;
//! - TPR = A_TP / A_GT and FNR = 1 - TPR (eq. 16), with A_TP the planned
//!   outline's overlap with the true one in that plane, and FDR = A_FP /
//!   A_PRED, the share of the planned area outside the truth (eq. 17 is
//!   garbled as extracted; this is the false discovery rate's definition).
//!   `fp_over_gt` is A_FP / A_GT, the other reading of eq. 17;
//! - `tumor_covered`: the share of the unmargined tumour's projection inside
//!   the planned outline (seed 004: 0.992);
//! - the scan: each boundary point's radial distance from the true
//!   ellipsoid (positive outside), and the hull centroid's distance from the
//!   true centre, in 3D, along the surface normal, and between their closest surface points (seed 004:
//!   the projected centroids were 3.2 +- 1.4 mm apart).
//!
//! - the co-registration: its FRE;
//! - the marking (when the procedure marks), on every tick from the first
//!   contact until the tool leaves: the tool's target against its fused
//!   pose (what seed 004 reports, 0.54 +- 0.30 mm and 0.7 +- 0.53 deg);
//!   and, on the organ, the target and the fused pose against the true tip
//!   (seed 004's IR-tracked against IMU-inferred trajectories, 3.4 +- 0.7
//!   mm apart), and the outline through the true contact points against
//!   the one through the fused (seed 004's executed marking: TPR 0.875 +-
//!   0.035, FDR 0.135 +- 0.058); and the burnt track's outline in the same
//!   tangent plane against the true margin:
//!   TPR, FDR and FNR of the executed marking.
//!
//! The plan lives in the probe arm's base frame as the arm's encoders read
//! it, which is the true base frame only as far as the arm is accurate; the
//! registration to the landmark frame (`t_base_ref`) ties it to the world.
//! So the truth is brought into that frame through the procedure's own
//! registration, and the burnt track with it: a plan is scored by where it
//! would land on the organ, and an error common to the scan, the camera's
//! cloud and the tool (an arm's homing, which the registration absorbs)
//! counts only as far as it does there. Without a registration on the
//! blackboard the two frames are taken to be one.
//!
//! The observer exists only when the procedure has a margin trajectory.

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use serde_json::{Map, Value as Json, json};
use sonotree_drivers::{GroundTruth, SurfaceShape, TruthFacts};
use sonotree_engine::blackboard::{Blackboard, Slot};
use sonotree_engine::value::Value;
use sonotree_skills::marking::margin::{PlaneFrame, plane_convex_hull, plane_coordinates, plane_union_area_overlap};

/// Points on the true tumour's surface for its margin.
const TRUTH_SAMPLES: usize = 4000;

struct Slots {
    trajectory: Slot,
    target: Option<Slot>,
    fused_tool: Option<Slot>,
    marked: Option<Slot>,
    contacts: Option<Slot>,
    stage: Option<Slot>,
    toolbase: Option<Slot>,
    reference: Option<Slot>,
    fre: Option<Slot>,
    tumor_points: Option<Slot>,
    centroid: Option<Slot>,
    method: Option<Slot>,
    distance: Option<Slot>,
    probe_fused: Option<Slot>,
    tumor_visible: Option<Slot>,
}

pub(super) struct Marking {
    slots: Slots,
    plan: Option<Map<String, Json>>,
    /// The truth's margin outline and its plane, kept from the plan's scoring.
    truth: Option<(PlaneFrame, Vec<Vec<[f64; 2]>>)>,
    /// The true base frame into the plan's (the probe arm's registration to
    /// the landmark frame against the truth), kept from the plan's scoring.
    t_plan_base: Isometry3<f64>,
    /// While marking: the target against the fused and the true tool pose,
    /// (position m, angle rad) per tick.
    tracking_fused: Vec<(f64, f64)>,
    tracking_true: Vec<(f64, f64)>,
    /// The fused tool pose against the true one, both on the organ (the
    /// plan's frame), per tick.
    fused_vs_true: Vec<(f64, f64)>,
    /// At each contact's start: the fused and the true tip, in the plan's frame.
    contact_starts: Vec<(Point3<f64>, Point3<f64>)>,
    execution: Option<Map<String, Json>>,
    /// The phantom's surface shape, kept for the tool's clearance at the end.
    surface: Option<SurfaceShape>,
    /// The planned outline and the burnt track in the truth's plane, m.
    planned: Vec<[f64; 2]>,
    burnt: Vec<[f64; 2]>,
    /// Before the plan, on every tick the tumour was in view: the probe's
    /// fused pose and its true one, each in its base frame.
    scan_poses: Vec<(Isometry3<f64>, Isometry3<f64>)>,
}

/// The true surface of the phantom, in the base frame.
struct TrueSurface {
    shape: SurfaceShape,
    t_base_phantom: Isometry3<f64>,
}

impl TrueSurface {
    fn closest(&self, p: &Point3<f64>) -> (Point3<f64>, Vector3<f64>) {
        let (q, n) = self.shape.closest(&(self.t_base_phantom.inverse() * p));
        (self.t_base_phantom * q, self.t_base_phantom.rotation * n)
    }

    /// The surface point on the line through `p` along `v` (eq. 23-24
    /// iterated on the exact tangent planes).
    fn along(&self, p: &Point3<f64>, v: &Unit<Vector3<f64>>) -> Point3<f64> {
        let mut x = *p;
        for _ in 0..50 {
            let (s, n) = self.closest(&x);
            let denom = n.dot(v);
            if denom.abs() < 1e-6 {
                break;
            }
            let sigma = n.dot(&(s - x)) / denom;
            x += v.into_inner() * sigma;
            if sigma.abs() < 1e-10 {
                break;
            }
        }
        x
    }
}

/// Points on an ellipsoid (semi-axes `a`, pose `t`) with their outward normals.
fn ellipsoid_surface(t: &Isometry3<f64>, a: &Vector3<f64>, n: usize) -> Vec<(Point3<f64>, Vector3<f64>)> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            let u = Vector3::new(r * phi.cos(), r * phi.sin(), z);
            let local = Point3::new(a.x * u.x, a.y * u.y, a.z * u.z);
            let normal = Vector3::new(u.x / a.x, u.y / a.y, u.z / a.z).normalize();
            (t * local, t.rotation * normal)
        })
        .collect()
}

/// Whether the inclusions form one tumour: each within the margin of
/// another (by their bounding spheres), all linked.
fn one_cluster(inclusions: &[(Isometry3<f64>, Vector3<f64>)], margin_m: f64) -> bool {
    let n = inclusions.len();
    let near = |i: usize, j: usize| {
        let (ti, ai) = &inclusions[i];
        let (tj, aj) = &inclusions[j];
        (ti.translation.vector - tj.translation.vector).norm() <= ai.max() + aj.max() + margin_m
    };
    let mut linked = vec![false; n];
    let mut stack = vec![0];
    while let Some(i) = stack.pop() {
        if std::mem::replace(&mut linked[i], true) {
            continue;
        }
        stack.extend((0..n).filter(|&j| !linked[j] && near(i, j)));
    }
    linked.iter().all(|&l| l)
}

impl Marking {
    pub(super) fn new(bb: &Blackboard) -> Option<Marking> {
        let trajectory = bb.slot("margin_trajectory")?;
        Some(Marking {
            slots: Slots {
                trajectory,
                target: bb.slot("tool_target"),
                fused_tool: bb.slot("t_toolbase_tool_fused"),
                marked: bb.slot("marked_length"),
                contacts: bb.slot("tool_contacts"),
                stage: bb.slot("mark_stage"),
                toolbase: bb.slot("t_base_toolbase"),
                reference: bb.slot("t_base_ref"),
                fre: bb.slot("coregistration_fre"),
                tumor_points: bb.slot("tumor_points"),
                centroid: bb.slot("tumor_centroid"),
                method: bb.slot("margin_method"),
                distance: bb.slot("margin_distance"),
                probe_fused: bb.slot("t_base_probe_fused"),
                tumor_visible: bb.slot("tumor_visible"),
            },
            plan: None,
            truth: None,
            t_plan_base: Isometry3::identity(),
            tracking_fused: Vec::new(),
            tracking_true: Vec::new(),
            fused_vs_true: Vec::new(),
            contact_starts: Vec::new(),
            execution: None,
            surface: None,
            planned: Vec::new(),
            burnt: Vec::new(),
            scan_poses: Vec::new(),
        })
    }

    /// While the tool marks (the trajectory begun): its target against the
    /// fused pose (what seed 004 reports), both in the tool arm's base as its
    /// encoders read it; and, in the plan's frame, where the tool registered
    /// puts the target and the fused tip on the organ against where the tip
    /// truly is (seed 004's IR-tracked against IMU trajectories).
    fn observe_tracking(&mut self, bb: &Blackboard, world: &dyn GroundTruth) {
        let get = |s: Option<Slot>| s.and_then(|s| bb.get(s));
        // From the first contact until the tool leaves the surface.
        let contacts = get(self.slots.contacts).and_then(Value::as_quantity).map_or(0.0, |q| q.si);
        let contacted = contacts > 0.0;
        let leaving = matches!(get(self.slots.stage), Some(Value::Text(t)) if &**t == "leave");
        if !contacted || leaving {
            return;
        }
        let Some(Value::Pose(target)) = get(self.slots.target) else { return };
        let error = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
            ((a.translation.vector - b.translation.vector).norm(), (a.rotation * b.rotation.inverse()).angle())
        };
        let fused = match get(self.slots.fused_tool) {
            Some(Value::Pose(fused)) => Some(*fused),
            _ => None,
        };
        if let Some(fused) = &fused {
            self.tracking_fused.push(error(target, fused));
        }
        let (Some(Value::Pose(t_plan_toolbase)), Some(tip), Some(t_base_toolbase)) =
            (get(self.slots.toolbase), world.tool_tip_true(), world.t_base_toolbase_true())
        else {
            return;
        };
        let tip_in_plan = self.t_plan_base * t_base_toolbase * tip;
        self.tracking_true.push(error(&(t_plan_toolbase * target), &tip_in_plan));
        if let Some(fused) = &fused {
            let fused_in_plan = t_plan_toolbase * fused;
            self.fused_vs_true.push(error(&fused_in_plan, &tip_in_plan));
            // A new contact: where the tool believes it touched, and where it did.
            if contacts > self.contact_starts.len() as f64 {
                let at = |t: &Isometry3<f64>| Point3::from(t.translation.vector);
                self.contact_starts.push((at(&fused_in_plan), at(&tip_in_plan)));
            }
        }
    }

    /// Once the run is over: the burnt track against the true margin.
    pub(super) fn observe_end(&mut self, bb: &Blackboard, world: &dyn GroundTruth) {
        let mut m = Map::new();
        let stats = |v: &[(f64, f64)], k: usize, scale: f64| {
            let x: Vec<f64> = v.iter().map(|e| if k == 0 { e.0 } else { e.1 } * scale).collect();
            let n = x.len().max(1) as f64;
            let mean = x.iter().sum::<f64>() / n;
            let sd = (x.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n).sqrt();
            json!({ "mean": mean, "sd": sd, "max": x.iter().copied().fold(0.0, f64::max) })
        };
        if !self.tracking_fused.is_empty() {
            m.insert("tracking_vs_fused_mm".into(), stats(&self.tracking_fused, 0, 1e3));
            m.insert("tracking_vs_fused_deg".into(), stats(&self.tracking_fused, 1, 180.0 / std::f64::consts::PI));
        }
        if !self.tracking_true.is_empty() {
            m.insert("tracking_vs_true_mm".into(), stats(&self.tracking_true, 0, 1e3));
            m.insert("tracking_vs_true_deg".into(), stats(&self.tracking_true, 1, 180.0 / std::f64::consts::PI));
        }
        if !self.fused_vs_true.is_empty() {
            m.insert("fused_vs_true_mm".into(), stats(&self.fused_vs_true, 0, 1e3));
            m.insert("fused_vs_true_deg".into(), stats(&self.fused_vs_true, 1, 180.0 / std::f64::consts::PI));
        }
        let get = |s: Option<Slot>| s.and_then(|s| bb.get(s)).and_then(Value::as_quantity).map(|q| q.si);
        // The co-registration's own FRE.
        if let Some(fre) = get(self.slots.fre) {
            m.insert("coregistration_fre_mm".into(), json!(fre * 1e3));
        }
        // Seed 004's executed marking (§IV.B): the outline through the points
        // where the tool truly initiated contact against the outline through
        // where its fused pose put them (IR-tracked against IMU-inferred,
        // 3.4 +- 0.7 mm apart; TPR 0.875 +- 0.035, FDR 0.135 +- 0.058).
        if let Some((plane, _)) = &self.truth
            && self.contact_starts.len() >= 3
        {
            let inferred: Vec<[f64; 2]> = self.contact_starts.iter().map(|(fused, _)| plane.to_plane(fused)).collect();
            let executed: Vec<[f64; 2]> = self.contact_starts.iter().map(|(_, tip)| plane.to_plane(tip)).collect();
            let (a_executed, a_inferred, a_tp) =
                plane_union_area_overlap(&plane_convex_hull(&executed), &[plane_convex_hull(&inferred)]);
            let apart: Vec<(f64, f64)> =
                self.contact_starts.iter().map(|(fused, tip)| ((fused - tip).norm(), 0.0)).collect();
            if a_inferred > 0.0 && a_executed > 0.0 {
                m.insert(
                    "executed_vs_inferred".into(),
                    json!({
                        "tpr": a_tp / a_inferred,
                        "fdr": (a_executed - a_tp) / a_executed,
                        "apart_mm": stats(&apart, 0, 1e3),
                        "contacts": self.contact_starts.len(),
                    }),
                );
            }
        }
        if let Some(l) = get(self.slots.marked) {
            m.insert("marked_length_mm".into(), json!(l * 1e3));
        }
        if let Some(c) = get(self.slots.contacts) {
            m.insert("contacts".into(), json!(c));
        }
        // Where the tool tip ended: its height above the true surface.
        if let (Some(shape), Some(tip), Some(t_base_toolbase)) =
            (self.surface, world.tool_tip_true(), world.t_base_toolbase_true())
        {
            let surface = TrueSurface { shape, t_base_phantom: world.t_base_phantom() };
            let p = t_base_toolbase * Point3::from(tip.translation.vector);
            let (foot, n) = surface.closest(&p);
            m.insert("tool_clearance_end_mm".into(), json!((p - foot).dot(&n) * 1e3));
        }
        let burnt = world.burnt_track();
        m.insert("burnt_points".into(), json!(burnt.len()));
        if let Some((plane, _)) = &self.truth {
            self.burnt = burnt.iter().map(|p| plane.to_plane(&(self.t_plan_base * p))).collect();
        }
        if let Some((_, truth)) = &self.truth
            && burnt.len() >= 3
        {
            let marked = plane_convex_hull(&self.burnt);
            let (a_marked, a_gt, a_tp) = plane_union_area_overlap(&marked, truth);
            if a_gt > 0.0 && a_marked > 0.0 {
                m.insert("marked_area_mm2".into(), json!(a_marked * 1e6));
                m.insert("tpr".into(), json!(a_tp / a_gt));
                m.insert("fnr".into(), json!(1.0 - a_tp / a_gt));
                m.insert("fdr".into(), json!((a_marked - a_tp) / a_marked));
            }
        }
        if world.tool_tip_true().is_some() {
            self.execution = Some(m);
        }
    }

    /// After a tick: score the plan once it is published.
    pub(super) fn observe(&mut self, bb: &Blackboard, world: &dyn GroundTruth, facts: &TruthFacts) {
        if self.plan.is_some() {
            self.observe_tracking(bb, world);
            return;
        }
        let get = |s: Option<Slot>| s.and_then(|s| bb.get(s));
        if let (Some(Value::Bool(true)), Some(Value::Pose(fused))) =
            (get(self.slots.tumor_visible), get(self.slots.probe_fused))
        {
            self.scan_poses.push((*fused, world.t_base_probe_true()));
        }
        let Some(Value::Points(trajectory)) = bb.get(self.slots.trajectory) else { return };
        if trajectory.is_empty() {
            return;
        }
        let method = match get(self.slots.method) {
            Some(Value::Text(t)) => t.to_string(),
            _ => "cpp".into(),
        };
        let margin_m = get(self.slots.distance).and_then(Value::as_quantity).map_or(0.0, |q| q.si);
        self.surface = Some(facts.surface);
        let mut m = Map::new();
        m.insert("projection".into(), json!(method));
        m.insert("margin_mm".into(), json!(margin_m * 1e3));
        m.insert("trajectory_points".into(), json!(trajectory.len()));
        if facts.inclusions.is_empty() || !one_cluster(&facts.inclusions, margin_m) {
            m.insert(
                "error".into(),
                json!(format!(
                    "the scenario has {} tumours apart from each other: the margin is scored on one",
                    facts.inclusions.len()
                )),
            );
            self.plan = Some(m);
            return;
        }
        // The phantom in the plan's frame: the landmark frame is the phantom's.
        let t_plan_phantom = match get(self.slots.reference) {
            Some(Value::Pose(t_base_ref)) => *t_base_ref,
            _ => world.t_base_phantom(),
        };
        self.t_plan_base = t_plan_phantom * world.t_base_phantom().inverse();
        let surface = TrueSurface { shape: facts.surface, t_base_phantom: t_plan_phantom };
        // An irregular tumour is several overlapping inclusions: its centre
        // is their volume-weighted centre, its margin the union of theirs.
        let parts: Vec<(Isometry3<f64>, Vector3<f64>)> =
            facts.inclusions.iter().map(|(t, a)| (surface.t_base_phantom * t, *a)).collect();
        let volume: f64 = parts.iter().map(|(_, a)| a.x * a.y * a.z).sum();
        let centre = Point3::from(
            parts.iter().map(|(t, a)| t.translation.vector * (a.x * a.y * a.z)).sum::<Vector3<f64>>() / volume,
        );
        let (ccp, n_ccp) = surface.closest(&centre);
        let direction = Unit::new_normalize(ccp - centre);
        let project =
            |p: &Point3<f64>| if method == "dpp" { surface.along(p, &direction) } else { surface.closest(p).0 };
        let plane = plane_coordinates(&ccp, &Unit::new_normalize(n_ccp));
        let outline = |points: &mut dyn Iterator<Item = Point3<f64>>| {
            plane_convex_hull(&points.map(|p| plane.to_plane(&project(&p))).collect::<Vec<_>>())
        };
        let samples: Vec<Vec<(Point3<f64>, Vector3<f64>)>> =
            parts.iter().map(|(t, a)| ellipsoid_surface(t, a, TRUTH_SAMPLES)).collect();
        let truth: Vec<Vec<[f64; 2]>> =
            samples.iter().map(|s| outline(&mut s.iter().map(|(p, n)| p + n * margin_m))).collect();
        let tumor: Vec<Vec<[f64; 2]>> = samples.iter().map(|s| outline(&mut s.iter().map(|(p, _)| *p))).collect();
        let planned = plane_convex_hull(&trajectory.iter().map(|p| plane.to_plane(p)).collect::<Vec<_>>());
        self.truth = Some((plane, truth.clone()));
        self.planned = planned.clone();
        let (a_pred, a_gt, a_tp) = plane_union_area_overlap(&planned, &truth);
        let (_, a_tumor, a_covered) = plane_union_area_overlap(&planned, &tumor);
        m.insert("area_true_mm2".into(), json!(a_gt * 1e6));
        m.insert("area_planned_mm2".into(), json!(a_pred * 1e6));
        if a_gt > 0.0 && a_pred > 0.0 {
            let tpr = a_tp / a_gt;
            m.insert("tpr".into(), json!(tpr));
            m.insert("fnr".into(), json!(1.0 - tpr));
            m.insert("fdr".into(), json!((a_pred - a_tp) / a_pred));
            m.insert("fp_over_gt".into(), json!((a_pred - a_tp) / a_gt));
        }
        if a_tumor > 0.0 {
            m.insert("tumor_covered".into(), json!(a_covered / a_tumor));
        }
        if let Some(Value::Points(points)) = get(self.slots.tumor_points)
            && !points.is_empty()
        {
            // The radial distance from the nearest part (negative inside it).
            let radial: Vec<f64> = points
                .iter()
                .map(|q| {
                    parts
                        .iter()
                        .map(|(t, a)| {
                            let l = t.inverse() * q;
                            let s = Vector3::new(l.x / a.x, l.y / a.y, l.z / a.z).norm().max(1e-12);
                            l.coords.norm() * (1.0 - 1.0 / s) * 1e3
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            let n = radial.len() as f64;
            m.insert("scan_points".into(), json!(radial.len()));
            m.insert("scan_bias_mm".into(), json!(radial.iter().sum::<f64>() / n));
            m.insert("scan_rms_mm".into(), json!((radial.iter().map(|d| d * d).sum::<f64>() / n).sqrt()));
        }
        if let Some(Value::Vector3(c)) = get(self.slots.centroid) {
            let planned_centre = Point3::from(*c);
            m.insert("centroid_error_mm".into(), json!((planned_centre - centre).norm() * 1e3));
            // Positive: the planned centroid lies nearer the surface than the true one.
            m.insert("centroid_error_along_normal_mm".into(), json!((planned_centre - centre).dot(&n_ccp) * 1e3));
            let shift = (surface.closest(&planned_centre).0 - ccp).norm();
            m.insert("projected_centroid_shift_mm".into(), json!(shift * 1e3));
        }
        // How far the fused probe pose alone moves the tumour's centre in
        // the scan: the true centre taken into each frame's true probe pose
        // and back out through the fused one, on the frames that showed the
        // tumour. Its mean against `centroid_error_mm` tells the kinematics'
        // share of a misplaced plan from the segmentation's.
        if !self.scan_poses.is_empty() {
            let c_base = self.t_plan_base.inverse() * centre;
            let shifts: Vec<Vector3<f64>> =
                self.scan_poses.iter().map(|(fused, truth)| fused * (truth.inverse() * c_base) - centre).collect();
            let n = shifts.len() as f64;
            let mean = shifts.iter().sum::<Vector3<f64>>() / n;
            m.insert("scan_pose_shift_mm".into(), json!(mean.norm() * 1e3));
            m.insert("scan_pose_shift_along_normal_mm".into(), json!(mean.dot(&n_ccp) * 1e3));
            m.insert("scan_pose_error_mean_mm".into(), json!(shifts.iter().map(|v| v.norm()).sum::<f64>() / n * 1e3));
        }
        self.plan = Some(m);
    }

    /// The figure's data, in the truth's tangent plane, mm: the true
    /// margin's outlines (one per part of the tumour), the plan's outline and
    /// the burnt track.
    pub(super) fn series(&self) -> Option<Json> {
        let (_, truth) = self.truth.as_ref()?;
        let mm = |v: &[[f64; 2]]| v.iter().map(|p| [p[0] * 1e3, p[1] * 1e3]).collect::<Vec<_>>();
        Some(json!({
            "truth": truth.iter().map(|r| mm(r)).collect::<Vec<_>>(),
            "planned": mm(&self.planned),
            "burnt": mm(&self.burnt),
        }))
    }

    pub(super) fn finish(&self) -> Map<String, Json> {
        let mut m = self.plan.clone().unwrap_or_default();
        if let Some(e) = &self.execution {
            m.insert("marked".into(), Json::Object(e.clone()));
        }
        m
    }
}
