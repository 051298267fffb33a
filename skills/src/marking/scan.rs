//! The tumour scan of seed 004 (§III.F) as two skills that run beside the
//! probe's controller (`servo_probe`) and its coupling loop:
//!
//! - `segment_tumor`: the tumour in each new frame ([`super::tumor`]), its
//!   centre for centring, and every boundary point mapped into the base
//!   frame with the chosen kinematics: the tumour's 3D point set;
//! - `scan_tumor`: the three passes. The probe moves along the image normal
//!   until the tumour appears, centres it while it goes on, and stops once
//!   it has passed it: `beyond` after its last section, which must be a
//!   tapered one (a section lost at full size is a dropout, not the end). It then turns by 30 deg about the axis through the
//!   point set's centroid (along the beam) and crosses the tumour again
//!   in the opposite direction, and once more at 60 deg: "three scans were
//!   necessary to capture the full 3D geometry". The turn is a rotation
//!   about the beam together with the sideways velocity that keeps the
//!   centroid's axis fixed (v = w x r), so the probe stays on the surface.
//!
//! Contact is not these skills' business: the tree's coupling loop (seed
//! 004 lifts the probe slightly as it moves and lets the coupling estimate
//! bring it back) and the FSR's lift-off run beside them.

use nalgebra::{Point3, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{FileParam, Registry};
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use super::tumor::find_tumor;
use crate::Rig;
use crate::contact::{FORWARD_VELOCITY, LATERAL_VELOCITY};
use crate::following::TURN_RATE;
use crate::kinematics;
use crate::perception::FramePacer;
use crate::perception::model::SegmentationModel;
use crate::perception::template::GrayImage;

pub const TUMOR_CENTER: &str = "tumor_center";
pub const TUMOR_VISIBLE: &str = "tumor_visible";
pub const TUMOR_ASIDE: &str = "tumor_aside";
pub const TUMOR_POINTS: &str = "tumor_points";
pub const TUMOR_FRAMES: &str = "tumor_frames";
pub const TUMOR_PASSES: &str = "tumor_passes";
pub const TUMOR_DIAMETER: &str = "tumor_diameter";

/// A pass has passed the tumour once it was last seen at most this share of
/// the largest cross-section the pass saw: an ellipsoid's sections taper to
/// nothing at its end, while a section lost at full size is a dropout.
const TAPER: f64 = 0.75;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<SegmentTumor>()?;
    r.add::<ScanTumor>()
}

/// Segment the hypoechoic tumour in each new B-mode frame and map its boundary into the base frame (seed 004)
#[derive(Declared)]
#[skill(name = "segment_tumor", needs = "probe", prepare = Self::load_model)]
struct SegmentTumor {
    /// Segment a frame this often
    #[param(unit = TIME, default = "100 ms", range("1 ms", "2 s"))]
    period: f64,
    /// Smaller dark regions are not the tumour
    #[param(unit = LENGTH, default = "3 mm", range("0.5 mm", "50 mm"))]
    min_diameter: f64,
    /// A cell is tumour below this fraction of the tissue grey around it (half-way between tissue and a 0.4 bead)
    #[param(unit = NONE, default = "0.7", range("0.1", "0.95"))]
    dark_fraction: f64,
    /// Segment with this ONNX model (as seed 004's U-Net; models/tumor_unet.onnx, tools/models/) instead of the classical method (dark_fraction is then unused); relative to the procedure
    #[param(file)]
    model: Option<FileParam>,
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// Centre of the tumour in the last frame that showed it (column, row), px
    #[write(name = TUMOR_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// The last segmented frame showed the tumour
    #[write(name = TUMOR_VISIBLE, ty = ValueType::Bool)]
    visible: Slot,
    /// The last segmented frame showed a tumour only where the image's side cuts it (its centre in tumor_center, to steer by; no section)
    #[write(name = TUMOR_ASIDE, ty = ValueType::Bool)]
    aside: Slot,
    /// The tumour's boundary points, base frame, each time a run of detections ends
    #[write(name = TUMOR_POINTS, ty = ValueType::Points)]
    points: Slot,
    /// Frames that showed the tumour
    #[write(name = TUMOR_FRAMES, ty = ValueType::Quantity(Dim::NONE))]
    frames: Slot,
    /// Diameter of the tumour's last section (the circle of its area)
    #[write(name = TUMOR_DIAMETER, ty = ValueType::Quantity(Dim::LENGTH))]
    diameter: Slot,
    pacer: FramePacer,
    cloud: Vec<Point3<f64>>,
    /// Points of the current run of detections, kept once it is long enough.
    pending: Vec<Point3<f64>>,
    /// Consecutive frames with the tumour, and its last centre (px).
    run: u32,
    last_center_px: Option<[f64; 2]>,
    seen_frames: u32,
    segmentation: Option<SegmentationModel>,
}

/// Consecutive detections before a run's points join the point set: a dark
/// blob in one or two frames is speckle or a coupling edge, and one false
/// point far out would grow the convex hull (and so the margin) there.
const CONFIRM_FRAMES: u32 = 3;
/// Largest move of the tumour's centre between consecutive frames of a run, m.
const MAX_JUMP_M: f64 = 3e-3;

impl SegmentTumor {
    /// Loaded and checked when the procedure loads, so that a wrong model is
    /// refused at its line before anything moves.
    fn load_model(&mut self) -> Result<(), String> {
        self.segmentation = self.model.as_ref().map(SegmentationModel::load).transpose()?;
        Ok(())
    }

    /// The point set so far onto the blackboard: once per run of
    /// detections, when it ends (and on halt), rather than a copy of the
    /// growing set on every frame. Its readers look once a pass is over,
    /// which is `beyond` after the last run ended.
    fn publish(&self, cx: &mut Context<Rig>) {
        // Declared as points: no refusal.
        let _ = cx.bb.set(self.points, Value::Points(self.cloud.clone().into()));
    }
}

impl Skill<Rig> for SegmentTumor {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.cloud.clear();
        self.pending.clear();
        self.run = 0;
        self.last_center_px = None;
        self.seen_frames = 0;
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let frame = match self.pacer.next(cx, self.period) {
            Ok(Some(f)) => f,
            Ok(None) => return Status::Running,
            Err(e) => {
                cx.log(format!("segment_tumor: {e}"));
                return Status::Failure;
            }
        };
        let image = match GrayImage::from_frame(&frame.image) {
            Ok(i) => i,
            Err(e) => {
                cx.log(format!("segment_tumor: {e}"));
                return Status::Failure;
            }
        };
        let spacing = frame.image.spacing_m[0];
        let min_diameter_px = self.min_diameter / spacing;
        let found = match find_tumor(self.segmentation.as_mut(), &image, min_diameter_px, self.dark_fraction) {
            Ok(found) => found,
            Err(e) => {
                cx.log(format!("segment_tumor: {e}"));
                return Status::Failure;
            }
        };
        // A tumour cut by the image's side says where to move, but its
        // section is not the tumour's: no run, no points.
        let aside = found.as_ref().filter(|t| t.cut).map(|t| t.center_px);
        let was_aside = matches!(cx.bb.get(self.aside), Some(Value::Bool(true)));
        if let (Some([u, v]), false) = (aside, was_aside) {
            cx.log(format!(
                "segment_tumor: a tumour cut by the image's side at ({u:.0}, {v:.0}) px: steering toward it"
            ));
        }
        let _ = cx.bb.set(self.aside, Value::Bool(aside.is_some()));
        let found = found.filter(|t| !t.cut);
        // A detection continues the run when its centre is near the last one.
        let found = found.filter(|t| {
            let jump_px = self.last_center_px.map_or(0.0, |c| (t.center_px[0] - c[0]).hypot(t.center_px[1] - c[1]));
            self.run == 0 || jump_px * spacing <= MAX_JUMP_M
        });
        let confirmed = found.is_some() && self.run + 1 >= CONFIRM_FRAMES;
        let was_visible = matches!(cx.bb.get(self.visible), Some(Value::Bool(true)));
        match (&found, was_visible, confirmed) {
            (Some(t), false, true) => cx.log(format!(
                "segment_tumor: tumour in view at ({:.0}, {:.0}) px, {:.1} mm across",
                t.center_px[0],
                t.center_px[1],
                t.diameter_px() * spacing * 1e3
            )),
            (None, true, _) => cx.log("segment_tumor: tumour out of view"),
            _ => {}
        }
        // Every value set below has its declared type: no refusal.
        let _ = cx.bb.set(self.visible, Value::Bool(confirmed));
        let Some(t) = found else {
            if let Some(c) = aside {
                let _ = cx.bb.set(self.center, Value::ImagePoint(c));
            }
            if self.run >= CONFIRM_FRAMES {
                self.publish(cx);
            }
            self.run = 0;
            self.last_center_px = None;
            self.pending.clear();
            return Status::Running;
        };
        self.run += 1;
        self.last_center_px = Some(t.center_px);
        let pose = self.pose.0;
        if let (Some(pose), Some(probe)) = (kinematics::pose(cx, pose), cx.world.drivers.probe()) {
            let geometry = probe.geometry();
            // Boundary positions are continuous (a pixel's centre is at
            // +0.5); pixel_to_probe takes pixel indices.
            self.pending.extend(t.boundary_px.iter().map(|b| pose * geometry.pixel_to_probe(b[0] - 0.5, b[1] - 0.5)));
        }
        if confirmed {
            let _ = cx.bb.set(self.center, Value::ImagePoint(t.center_px));
            let _ = cx.bb.set(self.diameter, Value::Quantity(Quantity::new(t.diameter_px() * spacing, Dim::LENGTH)));
            self.seen_frames += 1;
            let _ = cx.bb.set(self.frames, Value::Quantity(Quantity::new(self.seen_frames as f64, Dim::NONE)));
            self.cloud.append(&mut self.pending);
        }
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if self.run >= CONFIRM_FRAMES {
            self.publish(cx);
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Crossing the tumour in direction `dir` (+1 along the image normal);
    /// `frames_before`: frames that showed it before this pass.
    /// `sections`: the largest and the last section seen in this pass, m.
    Pass { dir: f64, travel_m: f64, last_seen_m: Option<f64>, frames_before: Option<f64>, sections: (f64, f64) },
    /// Turning about the centroid's axis; `left` rad to go.
    Turn { left_rad: f64, next_dir: f64 },
}

impl Default for Phase {
    /// The first pass, forward.
    fn default() -> Self {
        Phase::Pass { dir: 1.0, travel_m: 0.0, last_seen_m: None, frames_before: None, sections: (0.0, 0.0) }
    }
}

/// Cross the tumour along the image normal, centring it, three times: at 0, then turned about its centroid by `turn` and back, then by `turn` again (seed 004)
#[derive(Declared)]
#[skill(name = "scan_tumor", needs = "probe", moves_in_contact)]
struct ScanTumor {
    /// Along the image normal
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "10 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Turn between passes (seed 004: 30 deg, so 0, 30 and 60 deg)
    #[param(unit = ANGLE, default = "30 deg", range("5 deg", "90 deg"))]
    turn: f64,
    /// Passes across the tumour (seed 004: 3)
    #[param(default = "3", range("1", "6"))]
    passes: u32,
    /// A pass ends this far after the tumour was last seen
    #[param(unit = LENGTH, default = "3 mm", range("0.5 mm", "30 mm"))]
    beyond: f64,
    /// A pass has crossed the tumour once this many frames of it showed it
    #[param(default = "5", range("1", "1000"))]
    min_frames: u64,
    /// Fail when a pass has not found the tumour after this far
    #[param(unit = LENGTH, default = "50 mm", range("5 mm", "200 mm"))]
    max_pass: f64,
    /// How fast to turn between passes
    #[param(unit = ANGULAR_SPEED, default = "6 deg/s", range("0.5 deg/s", "30 deg/s"))]
    turn_rate: f64,
    /// Sideways speed per metre of the tumour's offset from the image centre
    #[param(unit = FREQUENCY, default = "1 Hz", range("0 Hz", "10 Hz"))]
    center_gain: f64,
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// From segment_tumor
    #[read(name = TUMOR_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// From segment_tumor
    #[read(name = TUMOR_VISIBLE, ty = ValueType::Bool)]
    visible: Slot,
    /// From segment_tumor
    #[read(name = TUMOR_ASIDE, ty = ValueType::Bool, optional)]
    aside: Slot,
    /// From segment_tumor
    #[read(name = TUMOR_POINTS, ty = ValueType::Points)]
    points: Slot,
    /// From segment_tumor
    #[read(name = TUMOR_FRAMES, ty = ValueType::Quantity(Dim::NONE))]
    frames: Slot,
    /// From segment_tumor
    #[read(name = TUMOR_DIAMETER, ty = ValueType::Quantity(Dim::LENGTH))]
    diameter: Slot,
    /// Along probe x, for servo_probe
    #[write(name = LATERAL_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    lateral: Slot,
    /// Along probe y, the image normal, for servo_probe
    #[write(name = FORWARD_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    forward: Slot,
    /// About the beam, for servo_probe
    #[write(name = TURN_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED))]
    turning: Slot,
    /// Passes completed
    #[write(name = TUMOR_PASSES, ty = ValueType::Quantity(Dim::NONE))]
    done: Slot,
    /// Set by `start`, as are `completed` and `last_s`.
    phase: Phase,
    completed: u32,
    last_s: f64,
    centroid: Option<Point3<f64>>,
}

impl ScanTumor {
    fn command(&self, cx: &mut Context<Rig>, lateral: f64, forward: f64, turn: f64) {
        // Declared with these dimensions: no refusal.
        let _ = cx.bb.set(self.lateral, Value::Quantity(Quantity::new(lateral, Dim::SPEED)));
        let _ = cx.bb.set(self.forward, Value::Quantity(Quantity::new(forward, Dim::SPEED)));
        let _ = cx.bb.set(self.turning, Value::Quantity(Quantity::new(turn, Dim::ANGULAR_SPEED)));
    }

    /// The sideways speed that centres the tumour, when it is in view or
    /// cut by the image's side.
    fn centring(&self, cx: &mut Context<Rig>) -> f64 {
        let seen = [self.visible, self.aside].iter().any(|&k| matches!(cx.bb.get(k), Some(Value::Bool(true))));
        let Some(Value::ImagePoint([u, v])) = cx.bb.get(self.center).cloned() else { return 0.0 };
        let Some(probe) = cx.world.drivers.probe() else { return 0.0 };
        if !seen {
            return 0.0;
        }
        let offset_m = probe.geometry().pixel_to_probe(u - 0.5, v - 0.5).x;
        (self.center_gain * offset_m).clamp(-self.speed, self.speed)
    }

    fn centroid(&self, cx: &Context<Rig>) -> Option<Point3<f64>> {
        let Some(Value::Points(points)) = cx.bb.get(self.points) else { return None };
        if points.is_empty() {
            return None;
        }
        let sum = points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords);
        Some(Point3::from(sum / points.len() as f64))
    }

    fn finish_pass(&mut self, cx: &mut Context<Rig>, dir: f64) -> Option<Status> {
        self.completed += 1;
        let _ = cx.bb.set(self.done, Value::Quantity(Quantity::new(self.completed as f64, Dim::NONE)));
        if self.completed >= self.passes {
            self.command(cx, 0.0, 0.0, 0.0);
            cx.log(format!("scan_tumor: {} passes done", self.completed));
            return Some(Status::Success);
        }
        self.centroid = self.centroid(cx);
        cx.log(format!(
            "scan_tumor: pass {} done; turning {:.0} deg about the tumour",
            self.completed,
            self.turn.to_degrees()
        ));
        self.phase = Phase::Turn { left_rad: self.turn, next_dir: -dir };
        None
    }
}

impl Skill<Rig> for ScanTumor {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.phase =
            Phase::Pass { dir: 1.0, travel_m: 0.0, last_seen_m: None, frames_before: None, sections: (0.0, 0.0) };
        self.completed = 0;
        self.last_s = cx.now;
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let dt = (cx.now - self.last_s).max(0.0);
        self.last_s = cx.now;
        match self.phase {
            Phase::Pass { dir, travel_m, last_seen_m, frames_before, sections } => {
                let travel_m = travel_m + self.speed * dt;
                let frames = cx.bb.get(self.frames).and_then(Value::as_quantity).map_or(0.0, |q| q.si);
                let frames_before = frames_before.unwrap_or(frames);
                let crossed = frames - frames_before >= self.min_frames as f64;
                let seen = matches!(cx.bb.get(self.visible), Some(Value::Bool(true)));
                let last_seen_m = if seen { Some(travel_m) } else { last_seen_m };
                let sections = match cx.bb.get(self.diameter).and_then(Value::as_quantity) {
                    Some(d) if seen => (sections.0.max(d.si), d.si),
                    _ => sections,
                };
                let (largest, last) = sections;
                match last_seen_m {
                    Some(at) if crossed && travel_m - at >= self.beyond && last <= TAPER * largest => {
                        if let Some(s) = self.finish_pass(cx, dir) {
                            return s;
                        }
                        return Status::Running;
                    }
                    Some(at) if crossed && travel_m - at >= self.beyond + largest => {
                        self.command(cx, 0.0, 0.0, 0.0);
                        cx.log(format!(
                            "scan_tumor: pass {} lost the tumour while it was {:.1} mm across (its largest section {:.1} mm) and did not find it again",
                            self.completed + 1,
                            last * 1e3,
                            largest * 1e3
                        ));
                        return Status::Failure;
                    }
                    _ if !crossed && travel_m > self.max_pass => {
                        self.command(cx, 0.0, 0.0, 0.0);
                        cx.log(format!(
                            "scan_tumor: pass {} saw no tumour within {:.0} mm",
                            self.completed + 1,
                            self.max_pass * 1e3
                        ));
                        return Status::Failure;
                    }
                    _ => {}
                }
                self.phase = Phase::Pass { dir, travel_m, last_seen_m, frames_before: Some(frames_before), sections };
                let lateral = self.centring(cx);
                self.command(cx, lateral, dir * self.speed, 0.0);
                Status::Running
            }
            Phase::Turn { left_rad, next_dir } => {
                let pose = self.pose.0;
                let (Some(c), Some(pose)) = (self.centroid, kinematics::pose(cx, pose)) else {
                    self.command(cx, 0.0, 0.0, 0.0);
                    cx.log("scan_tumor: no tumour points or no pose to turn about");
                    return Status::Failure;
                };
                let step = (self.turn_rate * dt).min(left_rad);
                let left_rad = left_rad - step;
                if left_rad <= 1e-9 {
                    self.phase = Phase::Pass {
                        dir: next_dir,
                        travel_m: 0.0,
                        last_seen_m: None,
                        frames_before: None,
                        sections: (0.0, 0.0),
                    };
                    self.command(cx, 0.0, 0.0, 0.0);
                    return Status::Running;
                }
                self.phase = Phase::Turn { left_rad, next_dir };
                // The probe origin relative to the axis through the
                // centroid along the beam, in the probe frame; turning at w
                // about that axis moves the origin at w z x r.
                let c_probe = pose.inverse() * c;
                let r = Vector3::new(-c_probe.x, -c_probe.y, 0.0);
                let w = self.turn_rate;
                let v = Vector3::z().cross(&r) * w;
                self.command(cx, v.x, v.y, w);
                Status::Running
            }
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.command(cx, 0.0, 0.0, 0.0);
    }
}
