//! The marking arm's skills (seed 004 §III.C, §III.E, §III.H):
//!
//! - `coregister_arms`: both arms' tips on the landmark frame give each
//!   arm's pose of the frame (eq. 8), and so the tool arm's base in the
//!   probe arm's, which carries the plan across; `register_probe_arm`, the
//!   probe arm's half alone, for a plan without a tool. The probe arm's
//!   pose of the frame also brings the camera's cloud into its base;
//! - `mark`: the PI pose controller of eq. 15 on the tool's IMU-fused pose,
//!   started 10 mm above the trajectory's first point until it holds within
//!   0.75 mm and 0.25 deg; then down until the ESU's power ratio r_P (eq.
//!   10) shows contact, along the trajectory while lifting slowly, and
//!   every 3 mm up until contact is lost and down until it is back: the
//!   saw-tooth that keeps the tip from sticking in the tissue;
//! - `tool_outside_margin`: the energy guard, holding while the tool tip is
//!   outside the tumour's margin volume (the hull grown by the margin);
//! - [`ContactDetector`]: r_P with hysteresis.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::shape::ConvexPolyhedron;
use sonotree_drivers::DriverError;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use super::coregistration::{Axis, Coregistration, coregister, relative};
use super::plan::{MARGIN_POINTS, MARGIN_TRAJECTORY, SURFACE_POINTS, SURFACE_VIEW, surface_cloud};
use crate::Rig;
use crate::kinematics::T_TOOLBASE_TOOL_FUSED;
use crate::motion::ArmOutage;

pub const T_BASE_TOOLBASE: &str = "t_base_toolbase";
pub const T_BASE_REF: &str = "t_base_ref";
pub const COREGISTRATION_FRE: &str = "coregistration_fre";
pub const TOOL_TARGET: &str = "tool_target";
pub const TOOL_CONTACT: &str = "tool_contact";
pub const MARKED_LENGTH: &str = "marked_length";
pub const TOOL_CONTACTS: &str = "tool_contacts";
pub const MARK_STAGE: &str = "mark_stage";

/// r_P with hysteresis: contact above `on`, lost below `off` (seed 004
/// thresholds the ratio; Fig. 5 separates contact from air by far more than
/// the readings' noise, so two thresholds keep noise from chattering).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactDetector {
    pub on: f64,
    pub off: f64,
    pub in_contact: bool,
}

impl ContactDetector {
    pub fn new(on: f64, off: f64) -> Self {
        ContactDetector { on, off, in_contact: false }
    }

    /// The contact after a new ratio.
    pub fn update(&mut self, ratio: f64) -> bool {
        if self.in_contact && ratio < self.off {
            self.in_contact = false;
        } else if !self.in_contact && ratio > self.on {
            self.in_contact = true;
        }
        self.in_contact
    }
}

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<CoregisterArms>()?;
    r.add::<RegisterProbeArm>()?;
    r.add::<Mark>()?;
    r.add::<RetractTool>()?;
    r.add::<ToolOutsideMargin>()
}

/// Register the tool arm's base to the probe arm's from both tips on the landmark frame (seed 004 eq. 8)
#[derive(Declared)]
#[skill(name = "coregister_arms", needs = "landmarks")]
struct CoregisterArms {
    /// Fail when either arm's fiducial registration error is above this
    #[param(unit = LENGTH, default = "1.5 mm", range("0.1 mm", "10 mm"))]
    max_fre: f64,
    /// The tool arm's base in the probe arm's base frame
    #[write(name = T_BASE_TOOLBASE, ty = ValueType::Pose)]
    pose: Slot,
    /// The landmark frame in the probe arm's base frame (where the camera's cloud is)
    #[write(name = T_BASE_REF, ty = ValueType::Pose)]
    reference: Slot,
    /// The larger of the two arms' FRE
    #[write(name = COREGISTRATION_FRE, ty = ValueType::Quantity(Dim::LENGTH))]
    fre: Slot,
}

/// Register the probe arm's base to the landmark frame from its tip on the landmarks (seed 004 eq. 8): what brings the camera's cloud into the probe arm's base when no tool arm is co-registered
#[derive(Declared)]
#[skill(name = "register_probe_arm", needs = "landmarks")]
struct RegisterProbeArm {
    /// Fail when the fiducial registration error is above this
    #[param(unit = LENGTH, default = "1.5 mm", range("0.1 mm", "10 mm"))]
    max_fre: f64,
    /// The landmark frame in the probe arm's base frame (where the camera's cloud is)
    #[write(name = T_BASE_REF, ty = ValueType::Pose)]
    reference: Slot,
    /// Its FRE
    #[write(name = COREGISTRATION_FRE, ty = ValueType::Quantity(Dim::LENGTH))]
    fre: Slot,
}

/// The pairs of landmarks whose connecting vector lies along the frame's x
/// or y axis: the axes eq. 8's rotation is built from.
fn axis_pairs(design: &[Point3<f64>]) -> Vec<(usize, usize, Axis)> {
    let mut pairs = Vec::new();
    for i in 0..design.len() {
        for j in i + 1..design.len() {
            let d = design[j] - design[i];
            let n = d.norm();
            if n < 1e-6 {
                continue;
            }
            if d.x.abs() > 0.999 * n {
                pairs.push((i, j, Axis::X));
            } else if d.y.abs() > 0.999 * n {
                pairs.push((i, j, Axis::Y));
            }
        }
    }
    pairs
}

/// Each of `arms` (0: the probe arm, 1: the tool arm) touches every
/// landmark of the frame; its registration to the frame (eq. 8).
fn register_arms(cx: &mut Context<Rig>, arms: &[usize]) -> Result<Vec<Coregistration>, String> {
    let frame = cx.world.drivers.landmarks().ok_or("the rig has no landmark frame")?;
    let design = frame.design();
    let pairs = axis_pairs(&design);
    let mut regs = Vec::new();
    for &arm in arms {
        let touched = (0..design.len())
            .map(|j| frame.touch(arm, j))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("landmark touch: {e}"))?;
        regs.push(coregister(&design, &touched, &pairs).map_err(|e| format!("arm {arm}: {e}"))?);
    }
    Ok(regs)
}

impl CoregisterArms {
    fn run(&self, cx: &mut Context<Rig>) -> Result<(Coregistration, Isometry3<f64>, f64), String> {
        let regs = register_arms(cx, &[0, 1])?;
        let fre = regs[0].fre_m.max(regs[1].fre_m);
        if fre > self.max_fre {
            return Err(format!(
                "fiducial registration error {:.2} mm (probe arm {:.2}, tool arm {:.2}) is above max_fre {:.2} mm: touch the landmarks again",
                fre * 1e3,
                regs[0].fre_m * 1e3,
                regs[1].fre_m * 1e3,
                self.max_fre * 1e3
            ));
        }
        Ok((regs[0], relative(&regs[0], &regs[1]), fre))
    }
}

impl Skill<Rig> for CoregisterArms {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.run(cx) {
            Ok((probe_arm, pose, fre)) => {
                cx.log(format!("coregister_arms: FRE {:.2} mm", fre * 1e3));
                // Declared types: no refusal.
                let _ = cx.bb.set(self.pose, Value::Pose(pose));
                let _ = cx.bb.set(self.reference, Value::Pose(probe_arm.t_psm_ref));
                let _ = cx.bb.set(self.fre, Value::Quantity(Quantity::new(fre, Dim::LENGTH)));
                Status::Success
            }
            Err(e) => {
                cx.log(format!("coregister_arms: {e}"));
                Status::Failure
            }
        }
    }
}

impl Skill<Rig> for RegisterProbeArm {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let reg = register_arms(cx, &[0]).and_then(|regs| match regs[0] {
            r if r.fre_m > self.max_fre => Err(format!(
                "fiducial registration error {:.2} mm is above max_fre {:.2} mm: touch the landmarks again",
                r.fre_m * 1e3,
                self.max_fre * 1e3
            )),
            r => Ok(r),
        });
        match reg {
            Ok(r) => {
                cx.log(format!("register_probe_arm: FRE {:.2} mm", r.fre_m * 1e3));
                // Declared types: no refusal.
                let _ = cx.bb.set(self.reference, Value::Pose(r.t_psm_ref));
                let _ = cx.bb.set(self.fre, Value::Quantity(Quantity::new(r.fre_m, Dim::LENGTH)));
                Status::Success
            }
            Err(e) => {
                cx.log(format!("register_probe_arm: {e}"));
                Status::Failure
            }
        }
    }
}

/// Where `mark` is.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Stage {
    /// Holding the start pose until the controller has settled.
    #[default]
    Settle,
    /// Down along the normal until contact.
    Approach,
    /// Along the trajectory.
    Trace,
    /// Up until contact is lost (a re-contact's first half).
    Release,
    /// Done: up to the safe distance.
    Leave,
}

impl Stage {
    fn name(self) -> &'static str {
        match self {
            Stage::Settle => "settle",
            Stage::Approach => "approach",
            Stage::Trace => "trace",
            Stage::Release => "release",
            Stage::Leave => "leave",
        }
    }
}

/// The trajectory in the tool arm's base: each point with its surface normal.
struct Path {
    points: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
    /// Arc length at each point; the last entry is the loop's length.
    arc: Vec<f64>,
}

impl Path {
    fn length(&self) -> f64 {
        *self.arc.last().unwrap_or(&0.0)
    }

    /// Point and normal at arc length `s` along the closed loop.
    fn at(&self, s: f64) -> (Point3<f64>, Vector3<f64>) {
        let n = self.points.len();
        let s = s.clamp(0.0, self.length());
        let k = self.arc.partition_point(|&a| a <= s).saturating_sub(1).min(n - 1);
        let (a, b) = (k, (k + 1) % n);
        let seg = self.arc[k + 1] - self.arc[k];
        let f = if seg > 0.0 { (s - self.arc[k]) / seg } else { 0.0 };
        let p = self.points[a] + (self.points[b] - self.points[a]) * f;
        let normal = (self.normals[a] * (1.0 - f) + self.normals[b] * f).normalize();
        (p, normal)
    }
}

/// Mark the trajectory with the electrosurgical tool: PI pose control on the fused pose (eq. 15), contact by the ESU's power ratio (eq. 10), a saw-tooth re-contact every `recontact_every` (seed 004)
#[derive(Declared)]
#[skill(name = "mark", needs = "tool_arm", needs = "esu", delivers_energy, prepare = Self::check)]
struct Mark {
    /// Along the trajectory
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "10 mm/s"))]
    speed: f64,
    /// Towards and away from the surface
    #[param(unit = SPEED, default = "1 mm/s", range("0.1 mm/s", "5 mm/s"))]
    approach_speed: f64,
    /// Re-approach after this much trajectory (seed 004: 3 mm)
    #[param(unit = LENGTH, default = "3 mm", range("0.5 mm", "20 mm"))]
    recontact_every: f64,
    /// Lift per length along the trajectory while marking
    #[param(unit = NONE, default = "0.05", range("0", "0.5"))]
    lift: f64,
    /// Start and end this far off the surface (seed 004: 10 mm)
    #[param(unit = LENGTH, default = "10 mm", range("2 mm", "50 mm"))]
    safe_distance: f64,
    /// Fail when no contact shows this far below the surface (where the last contact found it, but never lower than this below the camera's), or when contact does not break this far above where it was made
    #[param(unit = LENGTH, default = "3 mm", range("0.5 mm", "10 mm"))]
    max_depth: f64,
    /// The ball electrode's radius: the tool frame is at its centre, so the ball meets the surface with its centre this far above it (a 2 mm ball)
    #[param(unit = LENGTH, default = "1 mm", range("0 mm", "5 mm"))]
    tip_radius: f64,
    /// Proportional gain of eq. 15
    #[param(unit = NONE, default = "0.5", range("0", "2"))]
    kp: f64,
    /// Integral gain of eq. 15
    #[param(unit = FREQUENCY, default = "2 Hz", range("0 Hz", "20 Hz"))]
    ki: f64,
    /// Held before the approach (seed 004: 0.75 mm)
    #[param(unit = LENGTH, default = "0.75 mm", range("0.05 mm", "5 mm"))]
    position_tolerance: f64,
    /// Held before the approach (seed 004: 0.25 deg)
    #[param(unit = ANGLE, default = "0.25 deg", range("0.01 deg", "5 deg"))]
    angle_tolerance: f64,
    /// r_P above this is contact
    #[param(unit = NONE, default = "0.5", range("0.05", "1"))]
    contact_on: f64,
    /// r_P below this is no contact
    #[param(unit = NONE, default = "0.3", range("0.01", "1"))]
    contact_off: f64,
    /// The ESU goes off while the fused tool is farther than this from its track across the surface, and back on within half of it (ours: seed 004 has no such cut-out)
    #[param(unit = LENGTH, default = "2 mm", range("0.5 mm", "10 mm"))]
    max_track_error: f64,
    /// ...or turned farther than this from its target, back on within half of it (ours)
    #[param(unit = ANGLE, default = "5 deg", range("1 deg", "30 deg"))]
    max_track_angle: f64,
    /// ...or pushed harder than this, by the tool arm's own estimate of the force on its tip, back on below half of it: a skid bends the whole arm, which the fused pose sees only in part, but the arm's joints feel it (ours)
    #[param(unit = FORCE, default = "4 N", range("0.5 N", "20 N"))]
    max_tool_force: f64,
    /// Surface normals by PCA within this radius (seed 004: 10 mm)
    #[param(unit = LENGTH, default = "10 mm", range("3 mm", "30 mm"))]
    normal_radius: f64,
    /// From plan_margin, probe arm's base frame
    #[read(name = MARGIN_TRAJECTORY, ty = ValueType::Points)]
    trajectory: Slot,
    /// From capture_surface
    #[read(name = SURFACE_POINTS, ty = ValueType::Points)]
    surface: Slot,
    /// From capture_surface
    #[read(name = SURFACE_VIEW, ty = ValueType::Vector3)]
    view: Slot,
    /// From coregister_arms
    #[read(name = T_BASE_TOOLBASE, ty = ValueType::Pose)]
    toolbase: Slot,
    /// From fuse_tool_imu
    #[read(name = T_TOOLBASE_TOOL_FUSED, ty = ValueType::Pose)]
    tool: Slot,
    /// The pose the tool should have now, tool arm's base frame
    #[write(name = TOOL_TARGET, ty = ValueType::Pose)]
    target_out: Slot,
    /// The ESU shows contact
    #[write(name = TOOL_CONTACT, ty = ValueType::Bool)]
    contact_out: Slot,
    /// Trajectory marked so far
    #[write(name = MARKED_LENGTH, ty = ValueType::Quantity(Dim::LENGTH))]
    marked_out: Slot,
    /// Contacts made
    #[write(name = TOOL_CONTACTS, ty = ValueType::Quantity(Dim::NONE))]
    contacts_out: Slot,
    /// settle, approach, trace, release or leave
    #[write(name = MARK_STAGE, ty = ValueType::Text)]
    stage_out: Slot,
    /// Set by `start` from `contact_on` and `contact_off`, as are the fields below.
    contact: ContactDetector,
    path: Option<Path>,
    stage: Stage,
    /// Along the loop, m; the ball's lowest point above the expected surface, m (the tip's target).
    s: f64,
    height: f64,
    /// Where the last contact was made, against the expected surface, m:
    /// the surface as the tool finds it (0 before the first contact). A
    /// release may lift `max_depth` above it; an approach may go `max_depth`
    /// below it, but never below the camera's surface by more: contacts
    /// that keep coming lower are a tool walking off the organ's edge.
    found_surface: f64,
    since_contact_m: f64,
    contacts: u32,
    integral: [Vector3<f64>; 2],
    /// The tool's roll about its axis, kept from the start (+x until a
    /// fused tool pose was seen).
    heading: Option<Vector3<f64>>,
    last_s: f64,
    started_s: f64,
    /// The ESU is off because the tool left its track ([`Mark::max_track_error`]).
    off_track: bool,
    /// Since when an off-track tool has been back within the bounds, s.
    back_since: Option<f64>,
}

/// Longest the controller may take to settle at the start, s.
const SETTLE_TIMEOUT_S: f64 = 20.0;

impl Mark {
    /// The hysteresis needs `contact_off` below `contact_on` (checked at load).
    fn check(&self) -> Result<(), String> {
        let (on, off) = (self.contact_on, self.contact_off);
        if off >= on {
            return Err(format!("contact_off ({off}) must be below contact_on ({on}): the hysteresis"));
        }
        Ok(())
    }

    /// How low an approach may go before it fails, against the expected surface, m.
    fn approach_floor(&self) -> f64 {
        self.found_surface.max(0.0) - self.max_depth
    }

    /// What the approach's depth is counted from, for a message.
    fn surface_reference(&self) -> &'static str {
        if self.found_surface > 0.0 { "the surface found at the last contact" } else { "the surface the camera saw" }
    }

    /// The trajectory in the tool arm's base frame, with the surface normals
    /// the camera's cloud gives there.
    fn path(&self, cx: &Context<Rig>) -> Result<Path, String> {
        let Some(Value::Points(traj)) = cx.bb.get(self.trajectory) else {
            return Err("no margin trajectory (plan_margin first)".into());
        };
        if traj.len() < 3 {
            return Err(format!("a trajectory of {} points is no loop", traj.len()));
        }
        let Some(Value::Pose(t_base_toolbase)) = cx.bb.get(self.toolbase) else {
            return Err("the arms are not co-registered (coregister_arms first)".into());
        };
        let surface = surface_cloud(cx, self.surface, self.view, self.normal_radius)?;
        let t_toolbase_base = t_base_toolbase.inverse();
        let points: Vec<Point3<f64>> = traj.iter().map(|p| t_toolbase_base * p).collect();
        let normals = traj.iter().map(|p| t_toolbase_base.rotation * surface.closest(p).normal.into_inner()).collect();
        let mut arc = vec![0.0];
        for k in 0..points.len() {
            let d = (points[(k + 1) % points.len()] - points[k]).norm();
            arc.push(arc[k] + d);
        }
        Ok(Path { points, normals, arc })
    }

    /// The tool's target: `height` above the trajectory at `s`, its axis
    /// (tool z, out of the tip) against the surface normal.
    fn target(&self, path: &Path) -> Isometry3<f64> {
        let (p, n) = path.at(self.s);
        let z = -n;
        let heading = self.heading.unwrap_or_else(Vector3::x);
        let x =
            (heading - z * z.dot(&heading)).try_normalize(1e-9).unwrap_or_else(|| z.cross(&Vector3::y()).normalize());
        let y = z.cross(&x);
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        Isometry3::from_parts(
            Translation3::from((p + n * (self.height + self.tip_radius)).coords),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    /// Switch the ESU off when the fused tool is more than `max_track_error`
    /// from its target across the surface while it marks, and on again
    /// within half of it.
    fn watch_track(&mut self, cx: &mut Context<Rig>, path: &Path, measured: &Isometry3<f64>) -> Result<(), String> {
        if !matches!(self.stage, Stage::Approach | Stage::Trace | Stage::Release) {
            return Ok(());
        }
        let (dp, da) = error(&self.target(path), measured);
        let normal = path.at(self.s).1;
        let (across, turned) = ((dp - normal * normal.dot(&dp)).norm(), da.norm());
        let pushed = match cx.world.drivers.tool_arm().map(|a| a.external_wrench()) {
            Some(Ok(w)) => w.wrench_base.force.norm(),
            Some(Err(e)) => return Err(format!("cannot read the tool arm's force estimate: {e}")),
            None => return Err("the rig has no tool arm".into()),
        };
        let off = across > self.max_track_error || turned > self.max_track_angle || pushed > self.max_tool_force;
        let back = across < 0.5 * self.max_track_error
            && turned < 0.5 * self.max_track_angle
            && pushed < 0.5 * self.max_tool_force;
        // Back on once the tool has stayed back for a while: the arm springs
        // back from a skid after the push has gone.
        self.back_since = if self.off_track && back { self.back_since.or(Some(cx.now)) } else { None };
        let settled = self.back_since.is_some_and(|t| cx.now - t >= BACK_ON_TRACK_S);
        let switch = match self.off_track {
            false if off => Some(false),
            true if settled => Some(true),
            _ => None,
        };
        let Some(on) = switch else { return Ok(()) };
        self.off_track = !on;
        let state = format!("{:.2} mm, {:.1} deg and {pushed:.1} N", across * 1e3, turned.to_degrees());
        cx.log(if on {
            format!("mark: back on its track ({state}); ESU on")
        } else {
            format!("mark: the tool left its track ({state}); ESU off until it is back")
        });
        match cx.world.drivers.esu().map(|e| e.set_output(on)) {
            Some(Ok(())) => Ok(()),
            Some(Err(e)) => Err(format!("cannot switch the ESU {}: {e}", if on { "on" } else { "off" })),
            None => Err("the rig has no ESU".into()),
        }
    }

    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("mark: {why}"));
        self.stop(cx);
        Status::Failure
    }

    fn stop(&mut self, cx: &mut Context<Rig>) {
        if let Some(esu) = cx.world.drivers.esu() {
            let _ = esu.set_output(false);
        }
        if let Some(arm) = cx.world.drivers.tool_arm() {
            let _ = arm.hold();
        }
    }
}

/// How long an off-track tool stays back within the bounds before the ESU
/// is on again, s.
const BACK_ON_TRACK_S: f64 = 0.3;

impl Skill<Rig> for Mark {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let path = match self.path(cx) {
            Ok(p) => p,
            Err(e) => return self.fail(cx, e),
        };
        if let Some(Value::Pose(tool)) = cx.bb.get(self.tool) {
            self.heading = Some(tool.rotation * Vector3::x());
        }
        self.path = Some(path);
        self.stage = Stage::Settle;
        self.s = 0.0;
        self.height = self.safe_distance;
        self.found_surface = 0.0;
        self.since_contact_m = 0.0;
        self.contacts = 0;
        self.integral = [Vector3::zeros(); 2];
        self.contact = ContactDetector::new(self.contact_on, self.contact_off);
        self.last_s = cx.now;
        self.started_s = cx.now;
        self.off_track = false;
        self.back_since = None;
        if let Some(esu) = cx.world.drivers.esu()
            && let Err(e) = esu.set_output(true)
        {
            return self.fail(cx, format!("cannot switch the ESU on: {e}"));
        }
        cx.log(format!(
            "mark: {:.0} mm of trajectory; settling {:.0} mm above its start",
            self.path.as_ref().map_or(0.0, Path::length) * 1e3,
            self.safe_distance * 1e3
        ));
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let dt = (cx.now - self.last_s).max(0.0);
        self.last_s = cx.now;
        let Some(Value::Pose(measured)) = cx.bb.get(self.tool).cloned() else {
            return self.fail(cx, "no fused tool pose (is fuse_tool_imu running?)".into());
        };
        let ratio = match cx.world.drivers.esu().map(|e| e.reading()) {
            Some(Ok(r)) => r.power_ratio(),
            Some(Err(e)) => return self.fail(cx, format!("cannot read the ESU: {e}")),
            None => return self.fail(cx, "the rig has no ESU".into()),
        };
        let Some(path) = self.path.take() else { return self.fail(cx, "no path".into()) };
        // No burn off the track: a tool pushed off it (a skid, a knock) has
        // the ESU off, and the stages wait, until the controller has it back.
        if let Err(e) = self.watch_track(cx, &path, &measured) {
            self.path = Some(path);
            return self.fail(cx, e);
        }
        let was = self.contact.in_contact;
        // Without output the power ratio says nothing of contact.
        let touching = if self.off_track { was } else { self.contact.update(ratio) };
        match self.stage {
            _ if self.off_track => {}
            Stage::Settle => {
                let target = self.target(&path);
                let (dp, da) = error(&target, &measured);
                if cx.now - self.started_s > SETTLE_TIMEOUT_S {
                    self.path = Some(path);
                    return self.fail(
                        cx,
                        format!(
                            "the tool did not settle within {SETTLE_TIMEOUT_S:.0} s ({:.2} mm, {:.2} deg off)",
                            dp.norm() * 1e3,
                            da.norm().to_degrees()
                        ),
                    );
                }
                if dp.norm() < self.position_tolerance && da.norm() < self.angle_tolerance {
                    cx.log(format!(
                        "mark: settled within {:.2} mm and {:.2} deg; approaching",
                        dp.norm() * 1e3,
                        da.norm().to_degrees()
                    ));
                    self.stage = Stage::Approach;
                }
            }
            Stage::Approach => {
                self.height -= self.approach_speed * dt;
                if touching {
                    self.contacts += 1;
                    self.found_surface = self.height;
                    self.since_contact_m = 0.0;
                    self.stage = Stage::Trace;
                } else if self.height < self.approach_floor() {
                    self.path = Some(path);
                    return self.fail(
                        cx,
                        format!(
                            "the ESU showed no contact down to {:.1} mm below {} (r_P {:.2}): tool lifted, ESU off",
                            self.max_depth * 1e3,
                            self.surface_reference(),
                            ratio
                        ),
                    );
                }
            }
            Stage::Trace => {
                let step = self.speed * dt;
                self.s += step;
                self.since_contact_m += step;
                self.height += self.lift * step;
                if self.s >= path.length() {
                    self.s = path.length();
                    cx.log(format!("mark: trajectory done, {} contacts", self.contacts));
                    self.stage = Stage::Leave;
                    if let Some(esu) = cx.world.drivers.esu() {
                        let _ = esu.set_output(false);
                    }
                } else if self.since_contact_m >= self.recontact_every {
                    self.stage = if touching { Stage::Release } else { Stage::Approach };
                }
            }
            Stage::Release => {
                self.height += self.approach_speed * dt;
                if was && !touching {
                    self.stage = Stage::Approach;
                } else if self.height > self.found_surface + self.max_depth {
                    self.path = Some(path);
                    return self.fail(
                        cx,
                        format!(
                            "contact did not break {:.1} mm above the surface found at the last contact (r_P {ratio:.2}): the tool may be stuck",
                            self.max_depth * 1e3
                        ),
                    );
                }
            }
            Stage::Leave => {
                self.height += self.approach_speed * 4.0 * dt;
                if self.height >= self.safe_distance {
                    self.path = Some(path);
                    self.stop(cx);
                    return Status::Success;
                }
            }
        }
        // Eq. 15: the command is the target corrected by the PI terms of the
        // error between the target and the fused pose.
        let target = self.target(&path);
        let (dp, da) = error(&target, &measured);
        self.integral[0] += dp * dt;
        self.integral[1] += da * dt;
        let cp = dp * self.kp + self.integral[0] * self.ki;
        let ca = da * self.kp + self.integral[1] * self.ki;
        let command = Isometry3::from_parts(
            Translation3::from(target.translation.vector + cp),
            UnitQuaternion::from_scaled_axis(ca) * target.rotation,
        );
        let [t_slot, c_slot, l_slot, n_slot, stage_slot] =
            [self.target_out, self.contact_out, self.marked_out, self.contacts_out, self.stage_out];
        // Declared types: no refusal.
        let _ = cx.bb.set(t_slot, Value::Pose(target));
        let _ = cx.bb.set(c_slot, Value::Bool(touching));
        let _ = cx.bb.set(l_slot, Value::Quantity(Quantity::new(self.s, Dim::LENGTH)));
        let _ = cx.bb.set(n_slot, Value::Quantity(Quantity::new(self.contacts as f64, Dim::NONE)));
        let _ = cx.bb.set(stage_slot, Value::Text(self.stage.name().into()));
        self.path = Some(path);
        match cx.world.drivers.tool_arm().map(|a| a.move_to_pose(command)) {
            Some(Ok(())) => Status::Running,
            Some(Err(e)) => self.fail(cx, format!("the tool arm refused the command: {e}")),
            None => self.fail(cx, "the rig has no tool arm".into()),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.stop(cx);
    }
}

/// The error from `measured` to `target`: position (m) and rotation vector (rad), base frame.
fn error(target: &Isometry3<f64>, measured: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        target.translation.vector - measured.translation.vector,
        (target.rotation * measured.rotation.inverse()).scaled_axis(),
    )
}

/// Switch the ESU off and lift the tool back along its axis
#[derive(Declared)]
#[skill(name = "retract_tool", needs = "tool_arm")]
struct RetractTool {
    /// How far to lift
    #[param(unit = LENGTH, default = "15 mm", range("1 mm", "100 mm"))]
    distance: f64,
    /// How long to wait for a tool arm that stops answering (silent, or NaN readings) before giving up the lift
    #[param(unit = TIME, default = "2 s", range("0 s", "30 s"))]
    wait_for_arm: f64,
    target: Option<Isometry3<f64>>,
    /// When the lift's time began (later by the time the arm was out).
    started_s: f64,
    outage: ArmOutage,
}

/// Longest a tool retraction may take, s.
const RETRACT_TIMEOUT_S: f64 = 20.0;

impl RetractTool {
    /// The arm refused a read or a command with `err`: wait for it, or give up.
    fn arm_out(&mut self, cx: &mut Context<Rig>, what: &str, err: &DriverError) -> Status {
        match self.outage.ride_out(cx, "retract_tool", err, self.wait_for_arm) {
            Ok(()) => Status::Running,
            Err(why) => {
                cx.log(format!("retract_tool: {what}: {why}; the tool is not lifted"));
                Status::Failure
            }
        }
    }
}

impl Skill<Rig> for RetractTool {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        if let Some(esu) = cx.world.drivers.esu() {
            let _ = esu.set_output(false);
        }
        self.started_s = cx.now;
        self.target = None;
        self.outage = ArmOutage::default();
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(read) = cx.world.drivers.tool_arm().map(|arm| arm.t_base_probe()) else {
            cx.log("retract_tool: the rig has no tool arm");
            return Status::Failure;
        };
        let t = match read {
            Ok(t) => t,
            Err(e) => return self.arm_out(cx, "cannot read the tool arm", &e),
        };
        // The move is commanded when the lift begins, and again after the
        // arm was out (its watchdog held it meanwhile).
        let target = match self.target {
            Some(target) if !self.outage.ongoing() => target,
            _ => {
                let target = *self.target.get_or_insert(t * Isometry3::translation(0.0, 0.0, -self.distance));
                if let Some(Err(e)) = cx.world.drivers.tool_arm().map(|arm| arm.move_to_pose(target)) {
                    return self.arm_out(cx, "the tool arm refused the motion", &e);
                }
                self.started_s += self.outage.ended(cx, "retract_tool");
                target
            }
        };
        if (t.translation.vector - target.translation.vector).norm() < 0.5e-3 {
            Status::Success
        } else if cx.now - self.started_s < RETRACT_TIMEOUT_S {
            Status::Running
        } else {
            cx.log("retract_tool: the tool did not reach its retracted pose in time");
            Status::Failure
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(arm) = cx.world.drivers.tool_arm() {
            let _ = arm.hold();
        }
    }
}

/// Holds while the tool tip is outside the tumour's margin volume, deeper than `tolerance` (the energy guard)
#[derive(Declared)]
#[skill(name = "tool_outside_margin", guards_against = delivers_energy)]
struct ToolOutsideMargin {
    /// How far inside the margin volume the tip may reach
    #[param(unit = LENGTH, default = "1 mm", range("0 mm", "10 mm"))]
    tolerance: f64,
    /// From plan_margin
    #[read(name = MARGIN_POINTS, ty = ValueType::Points)]
    margin: Slot,
    /// From coregister_arms
    #[read(name = T_BASE_TOOLBASE, ty = ValueType::Pose)]
    toolbase: Slot,
    /// From fuse_tool_imu
    #[read(name = T_TOOLBASE_TOOL_FUSED, ty = ValueType::Pose)]
    tool: Slot,
    hull: Option<ConvexPolyhedron>,
}

impl Skill<Rig> for ToolOutsideMargin {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        // Before there is a plan, co-registration and a tool pose there is
        // no margin volume to enter: the guard holds.
        if self.hull.is_none()
            && let Some(Value::Points(margin)) = cx.bb.get(self.margin)
        {
            self.hull = ConvexPolyhedron::from_convex_hull(margin);
        }
        let (Some(hull), Some(Value::Pose(t_base_toolbase)), Some(Value::Pose(tool))) =
            (&self.hull, cx.bb.get(self.toolbase), cx.bb.get(self.tool))
        else {
            return Status::Success;
        };
        let tip = t_base_toolbase * Point3::from(tool.translation.vector);
        use parry3d_f64::query::PointQuery;
        let projection = hull.project_local_point(&tip, false);
        let depth = if projection.is_inside { (projection.point - tip).norm() } else { 0.0 };
        if depth > self.tolerance {
            cx.log(format!("tool_outside_margin: the tool tip is {:.1} mm inside the margin volume", depth * 1e3));
            Status::Failure
        } else {
            Status::Success
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// test: the tool tip moves into a margin cube
    ///
    /// Writes a 10 mm cube of margin points about the origin, the tool
    /// arm's base at the origin, and the tool tip from x = -10.25 mm moving
    /// 0.5 mm along x every tick, into the cube (no tick puts it exactly on a
    /// face, where the hull's projection is degenerate: it reads 5 mm deep).
    #[derive(Declared)]
    #[skill(name = "tool_into_margin")]
    struct ToolIntoMargin {
        /// a cube
        #[write(name = MARGIN_POINTS, ty = ValueType::Points)]
        margin: Slot,
        /// identity
        #[write(name = T_BASE_TOOLBASE, ty = ValueType::Pose)]
        toolbase: Slot,
        /// the tip
        #[write(name = T_TOOLBASE_TOOL_FUSED, ty = ValueType::Pose)]
        tool: Slot,
        ticks: u32,
    }

    impl Skill<Rig> for ToolIntoMargin {
        fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
            let cube: Vec<Point3<f64>> = (0..8)
                .map(|i| {
                    Point3::new(
                        if i & 1 == 0 { -5e-3 } else { 5e-3 },
                        if i & 2 == 0 { -5e-3 } else { 5e-3 },
                        if i & 4 == 0 { -5e-3 } else { 5e-3 },
                    )
                })
                .collect();
            let x = -10.25e-3 + 0.5e-3 * self.ticks as f64;
            self.ticks += 1;
            let tip = Isometry3::translation(x, 0.0, 0.0);
            let written = [
                cx.bb.set(self.margin, Value::Points(cube.into())),
                cx.bb.set(self.toolbase, Value::Pose(Isometry3::identity())),
                cx.bb.set(self.tool, Value::Pose(tip)),
            ];
            if written.iter().any(Result::is_err) { Status::Failure } else { Status::Running }
        }
    }

    #[test]
    fn a_contact_hysteresis_that_is_not_one_is_refused_at_load() {
        let yaml = "procedure: m\ntree: { mark: { contact_on: 0.3, contact_off: 0.5 } }\n";
        let site = sonotree_engine::limits::SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n")
            .expect("site");
        let reg = crate::registry();
        let Err(d) = sonotree_engine::load_str(std::path::Path::new("m.yaml"), yaml, &reg, &site, &[]) else {
            panic!("loaded");
        };
        assert!(d.to_string().contains("contact_off (0.5) must be below contact_on (0.3)"), "{d}");
    }

    /// hazard: H-ENERGY-01
    #[test]
    fn the_energy_guard_trips_once_the_tool_tip_reaches_past_its_tolerance_into_the_margin_volume() {
        use sonotree_engine::event::EventKind;
        use sonotree_engine::limits::SiteLimits;
        use sonotree_engine::run::{Outcome, Runner, SimClock};
        let mut reg = crate::registry();
        reg.add::<ToolIntoMargin>().expect("registers");
        let yaml = "procedure: energy\nguards:\n  - tool_outside_margin: { tolerance: 1 mm }\n    name: tool outside the margin volume\n    hazard: H-ENERGY-01\n    on_violation: { log: { message: energy off } }\ntree: { tool_into_margin: {} }\n";
        let site = SiteLimits::parse("site.yaml", "site: t\nlimits:\n  max_force: 10 N\n").expect("site");
        let p = sonotree_engine::load_str(std::path::Path::new("energy.yaml"), yaml, &reg, &site, &[])
            .unwrap_or_else(|d| panic!("{d}"));
        let mut r = Runner::new(p, 0.01);
        let mut rig = crate::NoDevices::rig();
        let outcome = loop {
            if let Some(o) = r.step(&mut rig, &mut SimClock) {
                break o;
            }
            assert!(r.tick < 100, "the tip crossed the cube without a trip");
        };
        assert_eq!(outcome, Outcome::Aborted { guard: "tool outside the margin volume".into() });
        let tip = match r.procedure.tree.bb.slot(T_TOOLBASE_TOOL_FUSED).and_then(|s| r.procedure.tree.bb.get(s)) {
            Some(Value::Pose(p)) => p.translation.x,
            other => panic!("{other:?}"),
        };
        // The guard trips on the tip the tree wrote a tick before, the first
        // one more than 1 mm inside the face at x = -5 mm: -3.75 mm (-4.25 mm
        // is 0.75 mm inside, tolerated).
        assert!((tip + 3.75e-3).abs() < 1e-9, "tripped with the tip at {:.2} mm: {:?}", tip * 1e3, r.events);
        let events: Vec<_> = r.guard_events().collect();
        assert_eq!(events.len(), 1, "{events:?}");
        match &events[0].kind {
            EventKind::GuardViolation { hazards, .. } => assert_eq!(hazards, &["H-ENERGY-01"]),
            k => panic!("{k:?}"),
        }
    }

    #[test]
    fn contact_detection_has_hysteresis() {
        let mut d = ContactDetector::new(0.5, 0.3);
        // Noise around 0.4 neither makes nor breaks contact.
        assert!(!d.update(0.45));
        assert!(d.update(0.55));
        assert!(d.update(0.35) && d.update(0.45));
        assert!(!d.update(0.25));
        assert!(!d.update(0.45));
    }

    #[test]
    fn the_landmark_axes_come_from_the_design() {
        let design: Vec<Point3<f64>> =
            [(0.0, 0.0), (0.11, 0.0), (0.11, 0.11), (0.0, 0.11), (0.055, 0.0), (0.055, 0.11)]
                .iter()
                .map(|&(x, y)| Point3::new(x, y, 0.0))
                .collect();
        let pairs = axis_pairs(&design);
        let along = |a: Axis| pairs.iter().filter(|p| p.2 == a).count();
        // x: 0-1, 0-4, 4-1 and 3-2, 3-5, 5-2; y: 0-3, 1-2, 4-5.
        assert_eq!((along(Axis::X), along(Axis::Y)), (6, 3), "{pairs:?}");
    }

    #[test]
    fn the_path_walks_the_closed_loop() {
        let points = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.01, 0.0, 0.0), Point3::new(0.01, 0.01, 0.0)];
        let normals = vec![Vector3::z(); 3];
        let mut arc = vec![0.0];
        for k in 0..3 {
            arc.push(arc[k] + (points[(k + 1) % 3] - points[k]).norm());
        }
        let path = Path { points, normals, arc };
        assert!((path.length() - (0.02 + 0.01 * 2f64.sqrt())).abs() < 1e-12);
        let (p, n) = path.at(0.015);
        assert!((p - Point3::new(0.01, 0.005, 0.0)).norm() < 1e-12 && (n - Vector3::z()).norm() < 1e-12);
        // The end of the loop is its start.
        assert!((path.at(path.length()).0 - Point3::origin()).norm() < 1e-9);
    }
}
