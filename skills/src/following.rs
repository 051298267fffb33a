//! Vessel following on a remote-centre arm without force sensing (seed 003,
//! "Planning and control"): the planner's movements as separate skills, so
//! that the procedure's tree, not one big skill, sets their priority.
//!
//! - `servo_probe`: the one controller that owns the arm. It follows the
//!   probe-frame velocities the other skills publish (lateral x, forward
//!   y, along the beam z, and rotations about the image normal y and the
//!   beam z), mapped into the base frame with the chosen kinematics. There
//!   is no force loop: the PSM has no force sensor; the FSR limits the
//!   force (`lift_off`, `fsr_below`).
//! - `adjust_coupling` (priority 1) with the condition `coupled`: tilt in
//!   the image plane toward the decoupled side, or press down when the
//!   whole face is off.
//! - centring (priority 2) is seed 002's `center_vessel` (navigation.rs),
//!   which publishes the lateral velocity `servo_probe` follows.
//! - `fit_centerline` and `align_centerline` (priority 3) with the
//!   condition `centerline_aligned`: eq. 4-7.
//! - `advance` (priority 4) is navigation.rs's.
//! - `lift_off`: back along the beam while the FSR reads too much.
//!
//! Axes: seed 003's probe frame has y_US along the beam and z_US the image
//! normal; sonotree's has z along the beam and y the image normal
//! (drivers/src/lib.rs). So the paper's "rotation about z_US" (coupling)
//! is a rotation about probe y here, its "rotation about y_US"
//! (alignment) one about probe z, and its I_xz selector (eq. 5) keeps
//! probe x and y.

use nalgebra::{Point3, Vector3};
use sonotree_drivers::Twist;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::{Dim, Quantity};
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;
use crate::contact::{FORWARD_VELOCITY, LATERAL_VELOCITY};
use crate::kinematics;
use crate::perception::coupling::{COUPLING_COM, COUPLING_MEAN};
use crate::perception::segmentation::VESSEL_FRAME;
use crate::perception::{VESSEL_CENTER, VESSEL_VISIBLE};
use crate::safety::FSR_FORCE;

/// Set-points `servo_probe` follows besides the lateral and forward velocity.
pub const BEAM_VELOCITY: &str = "beam_velocity";
pub const TILT_RATE: &str = "tilt_rate";
pub const TURN_RATE: &str = "turn_rate";
pub const COUPLING_CORRECTIONS: &str = "coupling_corrections";
pub const CENTERLINE_DIRECTION: &str = "centerline_direction";
pub const CENTERLINE_VALID: &str = "centerline_valid";
pub const CENTERLINE_POINTS: &str = "centerline_points";

fn set_number(cx: &mut Context<Rig>, slot: Slot, v: f64, dim: Dim) {
    // Every slot passed here is declared with this dimension: no refusal.
    let _ = cx.bb.set(slot, Value::Quantity(Quantity::new(v, dim)));
}

fn number(cx: &Context<Rig>, slot: Slot) -> Option<f64> {
    cx.bb.get(slot).and_then(Value::as_quantity).map(|q| q.si).filter(|v| v.is_finite())
}

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<ServoProbe>()?;
    r.add::<Coupled>()?;
    r.add::<AdjustCoupling>()?;
    r.add::<FitCenterline>()?;
    r.add::<CenterlineAligned>()?;
    r.add::<AlignCenterline>()?;
    r.add::<LiftOff>()
}

/// Follow the published probe velocities with the arm, mapped by the chosen kinematics (no force loop)
///
/// Runs until halted (then holds); a set-point that is absent or not
/// finite counts as zero. Fails when the pose or the arm fails: a
/// controller that cannot see must not move.
#[derive(Declared)]
#[skill(name = "servo_probe", needs = "arm", moves_in_contact)]
struct ServoProbe {
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// Along probe x
    #[read(name = LATERAL_VELOCITY, ty = ValueType::Quantity(Dim::SPEED), optional)]
    lateral: Slot,
    /// Along probe y (the image normal)
    #[read(name = FORWARD_VELOCITY, ty = ValueType::Quantity(Dim::SPEED), optional)]
    forward: Slot,
    /// Along the beam, into the tissue
    #[read(name = BEAM_VELOCITY, ty = ValueType::Quantity(Dim::SPEED), optional)]
    beam: Slot,
    /// About the image normal
    #[read(name = TILT_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED), optional)]
    tilt: Slot,
    /// About the beam
    #[read(name = TURN_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED), optional)]
    turn: Slot,
}

impl Skill<Rig> for ServoProbe {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let setpoints = [self.lateral, self.forward, self.beam, self.tilt, self.turn];
        let [vx, vy, vz, tilt, turn] = setpoints.map(|s| number(cx, s).unwrap_or(0.0));
        let pose = self.pose.0;
        let Some(pose) = kinematics::pose(cx, pose) else {
            cx.log("servo_probe: no probe pose (is fuse_imu running?)");
            return Status::Failure;
        };
        let r = pose.rotation;
        let Some(arm) = cx.world.drivers.arm() else { return Status::Failure };
        let limits = arm.limits();
        let mut twist = Twist { linear: r * Vector3::new(vx, vy, vz), angular: r * Vector3::new(0.0, tilt, turn) };
        let scale =
            (twist.linear.norm() / limits.max_linear_speed).max(twist.angular.norm() / limits.max_angular_speed);
        if scale > 1.0 {
            twist.linear /= scale;
            twist.angular /= scale;
        }
        if let Err(e) = arm.servo_twist(twist) {
            let _ = arm.hold();
            cx.log(format!("servo_probe: {e}"));
            return Status::Failure;
        }
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
    }
}

/// Holds while the probe is well coupled: |c_COM| and the mean decoupling below their limits (seed 003)
#[derive(Declared)]
#[skill(name = "coupled", condition, measures = "decoupling")]
struct Coupled {
    /// Largest |c_COM| (seed 003: 0.1)
    #[param(unit = NONE, default = "0.1", range("0", "1"))]
    max_com: f64,
    /// Largest mean decoupling of the slices
    #[param(unit = NONE, default = "0.25", range("0", "1"))]
    max_mean: f64,
    /// From coupling_quality
    #[read(name = COUPLING_COM, ty = ValueType::Quantity(Dim::NONE))]
    com: Slot,
    /// From coupling_quality
    #[read(name = COUPLING_MEAN, ty = ValueType::Quantity(Dim::NONE))]
    mean: Slot,
    last: f64,
}

impl Skill<Rig> for Coupled {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        // No classification yet counts as not coupled.
        let (Some(com), Some(mean)) = (number(cx, self.com), number(cx, self.mean)) else {
            self.last = f64::NAN;
            return Status::Failure;
        };
        self.last = com.abs().max(mean);
        if com.abs() <= self.max_com && mean <= self.max_mean { Status::Success } else { Status::Failure }
    }

    fn measurement(&self) -> Option<sonotree_engine::event::Measurement> {
        Some(sonotree_engine::event::Measurement {
            measured: Quantity::new(self.last, Dim::NONE),
            limit: Quantity::new(self.max_com, Dim::NONE),
        })
    }
}

/// Tilt rate per unit of c_COM, rad/s (a proportional approach: 0.5 of
/// c_COM, half the face off, turns at 8.6 deg/s before the limit).
const TILT_GAIN: f64 = 0.3;

/// Restore coupling: tilt toward the decoupled side about the image normal, or press along the beam when the whole face is off (seed 003)
#[derive(Declared)]
#[skill(name = "adjust_coupling", moves_in_contact)]
struct AdjustCoupling {
    /// Stop below this |c_COM|
    #[param(unit = NONE, default = "0.05", range("0", "1"))]
    until: f64,
    /// and below this mean decoupling
    #[param(unit = NONE, default = "0.15", range("0", "1"))]
    until_mean: f64,
    /// Largest tilt rate
    #[param(unit = ANGULAR_SPEED, default = "4 deg/s", range("0.1 deg/s", "30 deg/s"))]
    tilt_speed: f64,
    /// Speed along the beam when the whole face is off
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "10 mm/s"), capped_by = "max_speed")]
    press_speed: f64,
    /// Fail when not coupled after this long
    #[param(unit = TIME, default = "20 s", range("0.1 s", "300 s"))]
    max_time: f64,
    /// From coupling_quality
    #[read(name = COUPLING_COM, ty = ValueType::Quantity(Dim::NONE))]
    com: Slot,
    /// From coupling_quality
    #[read(name = COUPLING_MEAN, ty = ValueType::Quantity(Dim::NONE))]
    mean: Slot,
    /// Corrections so far
    #[read(name = COUPLING_CORRECTIONS, ty = ValueType::Quantity(Dim::NONE), optional)]
    count_so_far: Slot,
    /// Corrections so far, plus this one
    #[write(name = COUPLING_CORRECTIONS, ty = ValueType::Quantity(Dim::NONE))]
    count: Slot,
    /// Set-point for servo_probe
    #[write(name = TILT_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED))]
    tilt: Slot,
    /// Set-point for servo_probe
    #[write(name = BEAM_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    beam: Slot,
    started_s: f64,
}

impl AdjustCoupling {
    fn stop(&self, cx: &mut Context<Rig>) {
        set_number(cx, self.tilt, 0.0, Dim::ANGULAR_SPEED);
        set_number(cx, self.beam, 0.0, Dim::SPEED);
    }
}

impl Skill<Rig> for AdjustCoupling {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.started_s = cx.now;
        let n = number(cx, self.count_so_far).unwrap_or(0.0);
        set_number(cx, self.count, n + 1.0, Dim::NONE);
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let (Some(com), Some(mean)) = (number(cx, self.com), number(cx, self.mean)) else {
            self.stop(cx);
            cx.log("adjust_coupling: no coupling estimate (is coupling_quality running?)");
            return Status::Failure;
        };
        if com.abs() < self.until && mean < self.until_mean {
            self.stop(cx);
            return Status::Success;
        }
        if cx.now - self.started_s > self.max_time {
            self.stop(cx);
            cx.log(format!(
                "adjust_coupling: still decoupled after {:.0} s (c_COM {com:.2}, mean {mean:.2})",
                self.max_time
            ));
            return Status::Failure;
        }
        // Image x runs along probe x (the scanner's geometry). A decoupled
        // right side (c_COM > 0) comes down under a negative rotation
        // about probe y (x' = x cos a + z sin a, z' = -x sin a + z cos a).
        // With the face off as a whole, or off evenly (c_COM near 0 but a
        // high mean), the probe presses along the beam instead.
        let even = com.abs() < self.until;
        let (tilt, press) = if mean > 0.5 || even {
            (0.0, self.press_speed)
        } else {
            ((-TILT_GAIN * com).clamp(-self.tilt_speed, self.tilt_speed), 0.0)
        };
        set_number(cx, self.tilt, tilt, Dim::ANGULAR_SPEED);
        set_number(cx, self.beam, press, Dim::SPEED);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.stop(cx);
    }
}

/// Seed 003 eq. 4-7: the desired image normal, the centre line `t_cl`
/// (base frame) taken into the probe frame, its component along the beam
/// removed (the selector I_xz of eq. 5, so that the probe turns only about
/// its beam and neither lifts off nor digs in), back into the base frame
/// and normalised; oriented along the current normal (the scan goes on
/// forward). `None` when the line is along the beam.
pub fn desired_normal(r_base_probe: &nalgebra::UnitQuaternion<f64>, t_cl_base: &Vector3<f64>) -> Option<Vector3<f64>> {
    let mut t = r_base_probe.inverse() * t_cl_base;
    t.z = 0.0;
    let t = t.try_normalize(1e-9)?;
    let t = if t.y < 0.0 { -t } else { t };
    Some(r_base_probe * t)
}

/// The desired rotation of eq. 6-7 as a turn about the beam: the signed
/// angle from the current image normal to the desired one, rad (positive
/// about +z).
pub fn misalignment(r_base_probe: &nalgebra::UnitQuaternion<f64>, t_cl_base: &Vector3<f64>) -> Option<f64> {
    let want = r_base_probe.inverse() * desired_normal(r_base_probe, t_cl_base)?;
    // In the probe frame the current normal is +y; eq. 6's x axis follows
    // as y_des x z, so the frame stays right-handed.
    Some((-want.x).atan2(want.y))
}

/// The slots of the fitted line and of the pose the line is judged in.
struct LineSlots {
    direction: Slot,
    valid: Slot,
    pose: Slot,
}

impl LineSlots {
    /// The misalignment with the last valid fit; `None` without one.
    fn misalignment(&self, cx: &Context<Rig>) -> Option<f64> {
        let (Some(Value::Bool(true)), Some(Value::Vector3(t))) = (cx.bb.get(self.valid), cx.bb.get(self.direction))
        else {
            return None;
        };
        misalignment(&kinematics::pose(cx, self.pose)?.rotation, t)
    }
}

/// Holds while the image normal is within `tolerance` of the fitted centre line projected onto the probe face (seed 003 eq. 4-7), or no valid line exists
#[derive(Declared)]
#[skill(name = "centerline_aligned", condition, measures = "misalignment")]
struct CenterlineAligned {
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// Largest misalignment
    #[param(unit = ANGLE, default = "3 deg", range("0 deg", "90 deg"))]
    tolerance: f64,
    /// From fit_centerline
    #[read(name = CENTERLINE_DIRECTION, ty = ValueType::Vector3)]
    direction: Slot,
    /// From fit_centerline
    #[read(name = CENTERLINE_VALID, ty = ValueType::Bool)]
    valid: Slot,
    last_rad: f64,
}

impl CenterlineAligned {
    fn line(&self) -> LineSlots {
        LineSlots { direction: self.direction, valid: self.valid, pose: self.pose.0 }
    }
}

impl Skill<Rig> for CenterlineAligned {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        // Without a valid line seed 003 keeps the current orientation.
        self.last_rad = self.line().misalignment(cx).map_or(0.0, f64::abs);
        if self.last_rad <= self.tolerance { Status::Success } else { Status::Failure }
    }

    fn measurement(&self) -> Option<sonotree_engine::event::Measurement> {
        Some(sonotree_engine::event::Measurement {
            measured: Quantity::new(self.last_rad, Dim::ANGLE),
            limit: Quantity::new(self.tolerance, Dim::ANGLE),
        })
    }
}

/// Turn rate per radian of misalignment, 1/s.
const TURN_GAIN: f64 = 1.0;

/// Turn the probe about its beam until the image normal lies along the fitted centre line projected onto the face (seed 003 eq. 4-7)
#[derive(Declared)]
#[skill(name = "align_centerline", moves_in_contact)]
struct AlignCenterline {
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// Stop below this misalignment
    #[param(unit = ANGLE, default = "1 deg", range("0 deg", "90 deg"))]
    until: f64,
    /// Largest turn rate
    #[param(unit = ANGULAR_SPEED, default = "5 deg/s", range("0.1 deg/s", "45 deg/s"))]
    turn_speed: f64,
    /// Fail when not aligned after this long
    #[param(unit = TIME, default = "20 s", range("0.1 s", "300 s"))]
    max_time: f64,
    /// From fit_centerline
    #[read(name = CENTERLINE_DIRECTION, ty = ValueType::Vector3)]
    direction: Slot,
    /// From fit_centerline
    #[read(name = CENTERLINE_VALID, ty = ValueType::Bool)]
    valid: Slot,
    /// Set-point for servo_probe
    #[write(name = TURN_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED))]
    turn: Slot,
    started_s: f64,
}

impl AlignCenterline {
    fn line(&self) -> LineSlots {
        LineSlots { direction: self.direction, valid: self.valid, pose: self.pose.0 }
    }
}

impl Skill<Rig> for AlignCenterline {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.started_s = cx.now;
        if let Some(err) = self.line().misalignment(cx) {
            cx.log(format!("align_centerline: turning {:.1} deg about the beam", err.to_degrees()));
        }
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(err) = self.line().misalignment(cx) else {
            // The line went invalid: keep the orientation (seed 003).
            set_number(cx, self.turn, 0.0, Dim::ANGULAR_SPEED);
            return Status::Success;
        };
        if err.abs() <= self.until {
            set_number(cx, self.turn, 0.0, Dim::ANGULAR_SPEED);
            return Status::Success;
        }
        if cx.now - self.started_s > self.max_time {
            set_number(cx, self.turn, 0.0, Dim::ANGULAR_SPEED);
            cx.log(format!("align_centerline: still {:.1} deg off after {:.0} s", err.to_degrees(), self.max_time));
            return Status::Failure;
        }
        let rate = (TURN_GAIN * err).clamp(-self.turn_speed, self.turn_speed);
        set_number(cx, self.turn, rate, Dim::ANGULAR_SPEED);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        set_number(cx, self.turn, 0.0, Dim::ANGULAR_SPEED);
    }
}

/// One sample of the centre line: the vessel centre in the base frame and
/// whether it counts toward the validity rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub point: Option<Point3<f64>>,
    pub valid: bool,
}

/// The seed 003 rule: of the last `window` samples at least `share` valid,
/// and the last `points` detected centres span `min_span_m`; then the
/// line's direction by a separate least-squares fit of each coordinate
/// against the sample index, pointing the way the scan went. `None` when
/// the rule is not met.
pub fn fit_line(samples: &[Sample], points: usize, window: usize, share: f64, min_span_m: f64) -> Option<Vector3<f64>> {
    let recent = &samples[samples.len().saturating_sub(window)..];
    if recent.len() < window || (recent.iter().filter(|s| s.valid).count() as f64) < share * window as f64 - 1e-9 {
        return None;
    }
    // The last `points` detections, with their sample index.
    let mut pts: Vec<(f64, Point3<f64>)> =
        samples.iter().enumerate().rev().filter_map(|(i, s)| s.point.map(|p| (i as f64, p))).take(points).collect();
    pts.reverse();
    if pts.len() < 2 {
        return None;
    }
    let span = pts.iter().map(|(_, p)| (p - pts[0].1).norm()).fold(0.0, f64::max);
    if span < min_span_m {
        return None;
    }
    let n = pts.len() as f64;
    let mean_k = pts.iter().map(|(k, _)| k).sum::<f64>() / n;
    let mean_p = pts.iter().fold(Vector3::zeros(), |a, (_, p)| a + p.coords) / n;
    let skk: f64 = pts.iter().map(|(k, _)| (k - mean_k).powi(2)).sum();
    let slope = pts.iter().fold(Vector3::zeros(), |a, (k, p)| a + (p.coords - mean_p) * (k - mean_k)) / skk.max(1e-12);
    slope.try_normalize(1e-12)
}

/// Fit the vessel's centre line to its last segmented centres in the base frame, when enough of them are valid (seed 003)
///
/// On each newly segmented frame, a sample: the centre mapped into the
/// base frame with the chosen kinematics, valid when the vessel was seen,
/// the probe was coupled and was not turning. Runs until halted; a fit
/// that fails the rule leaves the last direction and says
/// `centerline_valid: no` (seed 003 keeps the orientation then).
#[derive(Declared)]
#[skill(name = "fit_centerline", needs = "probe", prepare = Self::check)]
struct FitCenterline {
    /// The `kinematics` parameter and the pose it chose
    #[part]
    pose: kinematics::ChosenPose,
    /// Centres the line is fitted to (seed 003: 35)
    #[param(default = "35")]
    points: usize,
    /// Samples the validity rule looks at (seed 003: 30)
    #[param(default = "30")]
    window: usize,
    /// Share of the window that must be valid (seed 003: 89 %)
    #[param(unit = NONE, default = "89 %", range("0 %", "100 %"))]
    valid_share: f64,
    /// The points must span at least this
    #[param(unit = LENGTH, default = "4 mm", range("0 mm", "100 mm"))]
    min_span: f64,
    /// A sample with |c_COM| above this is not valid (decoupled)
    #[param(unit = NONE, default = "0.1", range("0", "1"))]
    max_com: f64,
    /// A sample taken while the probe turned faster than this is not valid (seed 003: valid only if "the image normal plane remained constant"; the paper gives no threshold)
    #[param(unit = ANGULAR_SPEED, default = "0.5 deg/s", range("0 deg/s", "90 deg/s"))]
    max_turn: f64,
    /// From segment_vessel
    #[read(name = VESSEL_FRAME, ty = ValueType::Quantity(Dim::NONE))]
    frame: Slot,
    /// From segment_vessel
    #[read(name = VESSEL_CENTER, ty = ValueType::ImagePoint)]
    center: Slot,
    /// From segment_vessel
    #[read(name = VESSEL_VISIBLE, ty = ValueType::Bool)]
    visible: Slot,
    /// From coupling_quality
    #[read(name = COUPLING_COM, ty = ValueType::Quantity(Dim::NONE), optional)]
    com: Slot,
    /// Rotation set-points
    #[read(name = TILT_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED), optional)]
    tilt: Slot,
    /// Rotation set-points
    #[read(name = TURN_RATE, ty = ValueType::Quantity(Dim::ANGULAR_SPEED), optional)]
    turn: Slot,
    /// Unit direction of the fitted centre line, base frame, along the scan
    #[write(name = CENTERLINE_DIRECTION, ty = ValueType::Vector3)]
    direction: Slot,
    /// The last fit met the validity rule
    #[write(name = CENTERLINE_VALID, ty = ValueType::Bool)]
    valid: Slot,
    /// The centres the line was fitted to, base frame
    #[write(name = CENTERLINE_POINTS, ty = ValueType::Points)]
    cloud: Slot,
    last_frame: Option<f64>,
    /// Largest rotation set-point since the last sample, rad/s.
    turning: f64,
    samples: Vec<Sample>,
}

impl FitCenterline {
    /// What the manifest cannot say, refused when the procedure is loaded.
    fn check(&mut self) -> Result<(), String> {
        if self.points < 2 || self.window < 1 {
            return Err("fit_centerline needs at least 2 points and a window of 1".into());
        }
        Ok(())
    }

    fn sample(&self, cx: &mut Context<Rig>) -> Sample {
        let seen = matches!(cx.bb.get(self.visible), Some(Value::Bool(true)));
        let pose = self.pose.0;
        let point = match (seen, cx.bb.get(self.center).cloned(), kinematics::pose(cx, pose)) {
            (true, Some(Value::ImagePoint([u, v])), Some(pose)) => {
                cx.world.drivers.probe().map(|p| pose * p.geometry().pixel_to_probe(u, v))
            }
            _ => None,
        };
        let coupled = number(cx, self.com).is_some_and(|c| c.abs() <= self.max_com);
        Sample { point, valid: point.is_some() && coupled && self.turning <= self.max_turn }
    }
}

impl Skill<Rig> for FitCenterline {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let rotating = number(cx, self.tilt).unwrap_or(0.0).abs().max(number(cx, self.turn).unwrap_or(0.0).abs());
        self.turning = self.turning.max(rotating);
        let frame = number(cx, self.frame);
        if frame.is_none() || frame == self.last_frame {
            return Status::Running;
        }
        self.last_frame = frame;
        let s = self.sample(cx);
        self.turning = rotating;
        self.samples.push(s);
        let keep = self.points.max(self.window) * 4;
        if self.samples.len() > 2 * keep {
            self.samples.drain(..self.samples.len() - keep);
        }
        let fit = fit_line(&self.samples, self.points, self.window, self.valid_share, self.min_span);
        if let Some(d) = fit {
            let _ = cx.bb.set(self.direction, Value::Vector3(d));
        }
        let cloud: Vec<Point3<f64>> = self.samples.iter().rev().filter_map(|s| s.point).take(self.points).collect();
        // Declared types: no refusal.
        let _ = cx.bb.set(self.valid, Value::Bool(fit.is_some()));
        let _ = cx.bb.set(self.cloud, Value::Points(cloud.into()));
        Status::Running
    }
}

/// Move back along the beam until the zeroed FSR reads below `until` (seed 003: above 3.5 N the probe lifts off)
#[derive(Declared)]
#[skill(name = "lift_off", needs = "fsr")]
struct LiftOff {
    /// Stop below this force (below the threshold that starts the lift)
    #[param(unit = FORCE, default = "1 N", range("0 N", "20 N"))]
    until: f64,
    /// Lift speed
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "20 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Fail when the force stays after this long
    #[param(unit = TIME, default = "5 s", range("0.1 s", "60 s"))]
    max_time: f64,
    /// The zeroed FSR reading (fsr_below)
    #[read(name = FSR_FORCE, ty = ValueType::Quantity(Dim::FORCE))]
    force: Slot,
    /// Set-point for servo_probe
    #[write(name = BEAM_VELOCITY, ty = ValueType::Quantity(Dim::SPEED))]
    beam: Slot,
    started_s: f64,
}

impl Skill<Rig> for LiftOff {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.started_s = cx.now;
        if let Some(f) = number(cx, self.force) {
            cx.log(format!("lift_off: the FSR reads {f:.2} N: lifting off until below {:.2} N", self.until));
        }
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(f) = number(cx, self.force) else {
            set_number(cx, self.beam, 0.0, Dim::SPEED);
            cx.log("lift_off: no FSR reading (is an fsr_below condition watching it?)");
            return Status::Failure;
        };
        if f < self.until {
            set_number(cx, self.beam, 0.0, Dim::SPEED);
            return Status::Success;
        }
        if cx.now - self.started_s > self.max_time {
            set_number(cx, self.beam, 0.0, Dim::SPEED);
            cx.log(format!("lift_off: the FSR still reads {f:.2} N after {:.0} s", self.max_time));
            return Status::Failure;
        }
        set_number(cx, self.beam, -self.speed, Dim::SPEED);
        Status::Running
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        set_number(cx, self.beam, 0.0, Dim::SPEED);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn line(n: usize, valid: impl Fn(usize) -> bool) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample { point: Some(Point3::new(0.001 * i as f64, 0.0005 * i as f64, 0.0)), valid: valid(i) })
            .collect()
    }

    #[test]
    fn the_89_of_30_rule() {
        // 27 of the last 30 valid (90 %): a line, along the way the points went.
        let s = line(40, |i| !(i == 12 || i == 20 || i == 30));
        let d = fit_line(&s, 35, 30, 0.89, 0.004).expect("27 of 30 is 90 %");
        assert!((d - Vector3::new(2.0, 1.0, 0.0).normalize()).norm() < 1e-9);
        // 26 of 30 (86.7 %): none.
        let s = line(40, |i| !(i == 12 || i == 20 || i == 30 || i == 35));
        assert!(fit_line(&s, 35, 30, 0.89, 0.004).is_none());
        // Fewer than 30 samples: none.
        assert!(fit_line(&line(29, |_| true), 35, 30, 0.89, 0.004).is_none());
        // Points that do not span the minimum: none.
        let still: Vec<Sample> = (0..40).map(|_| Sample { point: Some(Point3::origin()), valid: true }).collect();
        assert!(fit_line(&still, 35, 30, 0.89, 0.004).is_none());
    }

    #[test]
    fn eq4_7_turns_only_about_the_beam() {
        // Beam down, image normal along base +y.
        let r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let y = r * Vector3::y();
        assert!((y - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        // A line 10 deg off the normal, in the horizontal, and dipping 15 deg.
        let a = 10f64.to_radians();
        let t = Vector3::new(a.sin(), -a.cos(), 0.0) * 15f64.to_radians().cos()
            + Vector3::new(0.0, 0.0, -(15f64.to_radians().sin()));
        let want = desired_normal(&r, &t).unwrap();
        // The dip is removed (no component along the beam) ...
        assert!((r.inverse() * want).z.abs() < 1e-12 && (want.norm() - 1.0).abs() < 1e-12);
        // ... and the turn is the 10 deg, either way the line is written.
        let e = misalignment(&r, &t).unwrap();
        assert!((e.abs() - a).abs() < 1e-9, "{}", e.to_degrees());
        assert!((misalignment(&r, &(-t)).unwrap() - e).abs() < 1e-9);
        // Turning by it aligns.
        let turned = r * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), e);
        assert!(misalignment(&turned, &t).unwrap().abs() < 1e-9);
        // A line along the beam gives no direction.
        assert!(desired_normal(&r, &Vector3::z()).is_none());
    }
}
