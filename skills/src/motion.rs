//! Probe motion through the arm's Cartesian velocity interface: `retract`
//! (away from the skin along the beam axis), `hold`, and `rollback` to the
//! last safe pose (seed 000's catheter-lost rule; [`PoseServo`] is the
//! point-to-point motion it shares with the sweep and the catheter drive).
//!
//! Progress is measured on the encoder pose (forward kinematics), the only
//! pose a real arm reports. Velocity commands are renewed every tick; the
//! arm's watchdog holds position if they stop (a halted skill also holds).

use nalgebra::{Isometry3, Vector3};
use sonotree_drivers::{DriverError, Twist};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::value::Value;
use sonotree_engine::{Context, Declared, Skill, Status};

/// The most recent pose a skill declared safe (seed 000: where the catheter
/// was last seen following the plan); `rollback` returns to it.
pub const LAST_SAFE_POSE: &str = "last_safe_pose";

use crate::Rig;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<Retract>()?;
    r.add::<Hold>()?;
    r.add::<Rollback>()?;
    r.add::<MoveTo>()?;
    r.add::<RememberPose>()
}

/// Stop the arm where it is, as a failing or halted motion skill must. A
/// refused hold is not reported here: an arm that cannot hold is dead or
/// silent, which the `drivers_alive` guard reports.
pub(crate) fn hold_arm(cx: &mut Context<Rig>) {
    if let Some(arm) = cx.world.drivers.arm() {
        let _ = arm.hold();
    }
}

/// An arm that stops answering for a moment, as a lift rides it out.
///
/// A reading that does not come (silent) or comes as NaN may be a dropped
/// packet or a glitch of a joint's encoder, and the arm's own watchdog
/// holds it where it is meanwhile. A lift that gave up at once would leave
/// the probe (or the tool) pressed on the patient when the arm answers
/// again a moment later, so it waits up to its `wait_for_arm` and lifts
/// then. Any other refusal (a limit, an unreachable pose) ends it at once.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct ArmOutage {
    since_s: Option<f64>,
}

impl ArmOutage {
    /// After `err`: `Ok` to keep waiting, or why to give up.
    pub(crate) fn ride_out(
        &mut self,
        cx: &mut Context<Rig>,
        who: &str,
        err: &DriverError,
        limit_s: f64,
    ) -> Result<(), String> {
        if !matches!(err, DriverError::Silent { .. } | DriverError::NonFinite { .. }) {
            return Err(err.to_string());
        }
        let since = match self.since_s {
            Some(t) => t,
            None => {
                cx.log(format!("{who}: the arm does not answer ({err}); waiting up to {limit_s:.1} s for it"));
                *self.since_s.insert(cx.now)
            }
        };
        if cx.now - since >= limit_s - 1e-9 {
            return Err(format!("the arm did not answer for {limit_s:.1} s ({err})"));
        }
        Ok(())
    }

    /// How long the arm has been out so far, s (0 when it is not).
    pub(crate) fn so_far(&self, now: f64) -> f64 {
        self.since_s.map_or(0.0, |since| now - since)
    }

    /// Whether the arm is out now.
    pub(crate) fn ongoing(&self) -> bool {
        self.since_s.is_some()
    }

    /// The arm took a command again: how long it had been out, s (0 when
    /// it was not). A silent arm may still hand out its last reading while
    /// it refuses commands, so only an accepted command ends an outage.
    pub(crate) fn ended(&mut self, cx: &mut Context<Rig>, who: &str) -> f64 {
        let Some(since) = self.since_s.take() else { return 0.0 };
        let out = cx.now - since;
        cx.log(format!("{who}: the arm answers again after {out:.3} s"));
        out
    }
}

/// The probe's pose in the base frame from the arm's encoders, the only
/// pose a real arm reports.
pub(crate) fn encoder_pose(cx: &mut Context<Rig>) -> Result<Isometry3<f64>, String> {
    let arm = cx.world.drivers.arm().ok_or("no arm")?;
    arm.t_base_probe().map_err(|e| format!("cannot read the arm pose: {e}"))
}

/// The pose `move_to` goes to and `remember_pose` stores (a port to remap).
pub const POSE: &str = "pose";

/// Store the probe's pose now (`ports: { pose: <entry> }`) for a later move_to
#[derive(Declared)]
#[skill(name = "remember_pose", needs = "arm")]
struct RememberPose {
    /// The probe's pose, base frame
    #[write(name = POSE, ty = ValueType::Pose)]
    pose: Slot,
}

impl Skill<Rig> for RememberPose {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let pose = match cx.world.drivers.arm().map(|a| a.t_base_probe()) {
            Some(Ok(p)) => p,
            Some(Err(e)) => {
                cx.log(format!("remember_pose: cannot read the arm pose: {e}"));
                return Status::Failure;
            }
            None => return Status::Failure,
        };
        match cx.bb.set(self.pose, Value::Pose(pose)) {
            Ok(()) => Status::Success,
            Err(e) => {
                cx.log(format!("remember_pose: {e}"));
                Status::Failure
            }
        }
    }
}

/// Point-to-point probe motion in a straight line at a set speed, as
/// Cartesian velocity toward a set-point that moves along the line (so the
/// arm never jumps at its own limit speed), with the encoder pose as the
/// measure of arrival.
#[derive(Debug, Clone)]
pub struct PoseServo {
    from: Isometry3<f64>,
    to: Isometry3<f64>,
    speed_mps: f64,
    angular_speed_rad_per_s: f64,
    started_s: f64,
}

/// Arrived within this distance and angle.
const ARRIVED_M: f64 = 0.03e-3;
const ARRIVED_RAD: f64 = 0.0005;
/// Gain pulling the probe onto the moving set-point, 1/s.
const SERVO_GAIN: f64 = 25.0;

impl PoseServo {
    pub fn new(from: Isometry3<f64>, to: Isometry3<f64>, speed_mps: f64, now_s: f64) -> PoseServo {
        PoseServo { from, to, speed_mps, angular_speed_rad_per_s: 0.3, started_s: now_s }
    }

    pub fn target(&self) -> &Isometry3<f64> {
        &self.to
    }

    /// One tick: Ok(true) when the probe has arrived (the arm then holds).
    pub fn tick(&mut self, cx: &mut Context<Rig>) -> Result<bool, String> {
        let pose = encoder_pose(cx)?;
        let dp = self.to.translation.vector - self.from.translation.vector;
        let dr = (self.to.rotation * self.from.rotation.inverse()).scaled_axis();
        let duration = (dp.norm() / self.speed_mps.max(1e-6)).max(dr.norm() / self.angular_speed_rad_per_s);
        let f = if duration > 0.0 { ((cx.now - self.started_s + cx.period) / duration).min(1.0) } else { 1.0 };
        let set_point = self.from.lerp_slerp(&self.to, f);
        let e_lin = set_point.translation.vector - pose.translation.vector;
        let e_ang = (set_point.rotation * pose.rotation.inverse()).scaled_axis();
        let (final_lin, final_ang) = (
            self.to.translation.vector - pose.translation.vector,
            (self.to.rotation * pose.rotation.inverse()).angle(),
        );
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        if f >= 1.0 && final_lin.norm() < ARRIVED_M && final_ang < ARRIVED_RAD {
            arm.hold().map_err(|e| format!("arm refused to hold: {e}"))?;
            return Ok(true);
        }
        let cap = |v: Vector3<f64>, max: f64| if v.norm() > max { v * (max / v.norm()) } else { v };
        let feed = if f < 1.0 { dp / duration } else { Vector3::zeros() };
        let twist = Twist {
            linear: cap(feed + e_lin * SERVO_GAIN, 2.0 * self.speed_mps),
            angular: cap(e_ang * SERVO_GAIN, 2.0 * self.angular_speed_rad_per_s),
        };
        arm.servo_twist(twist).map_err(|e| format!("arm refused the motion: {e}"))?;
        // Far past the nominal time without arriving: the arm is blocked.
        if cx.now - self.started_s > 3.0 * duration + 2.0 {
            return Err(format!("did not reach the pose in {:.1} s", cx.now - self.started_s));
        }
        Ok(false)
    }
}

/// Go back to the last safe pose a skill declared (seed 000: where the catheter was last seen on its path)
#[derive(Declared)]
#[skill(name = "rollback", needs = "arm", moves_in_contact)]
struct Rollback {
    /// Where to go back to
    #[param(choice("last_safe_pose"), default = "last_safe_pose")]
    to: String,
    /// Speed of the way back
    #[param(unit = SPEED, default = "5 mm/s", range("0.1 mm/s", "50 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// The pose to go back to
    #[read(name = LAST_SAFE_POSE, ty = ValueType::Pose)]
    pose: Slot,
    go: GoTo,
}

impl Skill<Rig> for Rollback {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let what = format!("the {}", self.to.replace('_', " "));
        self.go.start(cx, self.pose, 0.0, self.speed, &what)
    }
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        self.go.tick(cx)
    }
    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.go.halt(cx);
    }
}

/// Move the probe in a straight line to a pose on the blackboard, or `lift` above it along its beam
#[derive(Declared)]
#[skill(name = "move_to", needs = "arm", moves_in_contact)]
struct MoveTo {
    /// Stop this far above the pose, along its beam
    #[param(unit = LENGTH, default = "0 mm", range("0 mm", "100 mm"))]
    lift: f64,
    /// Speed
    #[param(unit = SPEED, default = "5 mm/s", range("0.1 mm/s", "50 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// The pose to go to (give its entry: `ports: { pose: insertion_pose }`)
    #[read(name = POSE, ty = ValueType::Pose)]
    pose: Slot,
    go: GoTo,
}

impl Skill<Rig> for MoveTo {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.go.start(cx, self.pose, self.lift, self.speed, "the pose")
    }
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        self.go.tick(cx)
    }
    fn halt(&mut self, cx: &mut Context<Rig>) {
        self.go.halt(cx);
    }
}

/// What `rollback` and `move_to` share: the journey to a pose on the
/// blackboard, `lift_m` above it along its beam.
#[derive(Default)]
struct GoTo {
    servo: Option<PoseServo>,
}

impl GoTo {
    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(why);
        hold_arm(cx);
        self.servo = None;
        Status::Failure
    }

    fn start(&mut self, cx: &mut Context<Rig>, slot: Slot, lift_m: f64, speed_mps: f64, what: &str) -> Status {
        let Some(Value::Pose(to)) = cx.bb.get(slot).cloned() else {
            return self.fail(cx, format!("{what} is not known yet: there is nothing to go to"));
        };
        let to =
            Isometry3::from_parts((to.translation.vector - to.rotation * Vector3::z() * lift_m).into(), to.rotation);
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        match arm.t_base_probe() {
            Ok(now) => {
                let mm = (now.translation.vector - to.translation.vector).norm() * 1e3;
                cx.log(format!("going {mm:.1} mm to {what}"));
                self.servo = Some(PoseServo::new(now, to, speed_mps, cx.now));
                self.tick(cx)
            }
            Err(e) => self.fail(cx, format!("cannot read the arm pose: {e}")),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(mut servo) = self.servo.take() else { return self.fail(cx, "not started".into()) };
        match servo.tick(cx) {
            Ok(true) => Status::Success,
            Ok(false) => {
                self.servo = Some(servo);
                Status::Running
            }
            Err(e) => self.fail(cx, e),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        hold_arm(cx);
        self.servo = None;
    }
}

/// Lift the probe off the skin along its beam axis
#[derive(Declared)]
#[skill(name = "retract", needs = "arm")]
struct Retract {
    /// How far to lift
    #[param(unit = LENGTH, default = "20 mm", range("1 mm", "200 mm"))]
    distance: f64,
    /// Lift speed
    #[param(unit = SPEED, default = "10 mm/s", range("0.1 mm/s", "100 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// How long to wait for an arm that stops answering (silent, or NaN readings) before giving up the lift
    #[param(unit = TIME, default = "2 s", range("0 s", "30 s"))]
    wait_for_arm: f64,
    /// The pose it started from, the direction of the lift (base frame) and
    /// when (later by the time the arm was out).
    start: Option<(Isometry3<f64>, Vector3<f64>, f64)>,
    outage: ArmOutage,
}

impl Retract {
    fn progress(&self, pose: &Isometry3<f64>) -> f64 {
        match &self.start {
            Some((p0, dir, _)) => (pose.translation.vector - p0.translation.vector).dot(dir),
            None => 0.0,
        }
    }

    fn stop(&mut self, cx: &mut Context<Rig>) -> Result<f64, String> {
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        arm.hold().map_err(|e| e.to_string())?;
        let pose = arm.t_base_probe().map_err(|e| e.to_string())?;
        Ok(self.progress(&pose))
    }

    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(why);
        hold_arm(cx);
        self.start = None;
        Status::Failure
    }

    /// The arm refused a read or a command with `err`: wait for it, or give up.
    fn arm_out(&mut self, cx: &mut Context<Rig>, what: &str, err: &DriverError) -> Status {
        match self.outage.ride_out(cx, "retract", err, self.wait_for_arm) {
            Ok(()) => Status::Running,
            Err(why) => self.fail(cx, format!("{what}: {why}; the probe is not lifted")),
        }
    }
}

impl Skill<Rig> for Retract {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.start = None;
        self.outage = ArmOutage::default();
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        let pose = match arm.t_base_probe() {
            Ok(p) => p,
            Err(e) => return self.arm_out(cx, "cannot read the arm pose", &e),
        };
        // The lift starts where the arm first answers, along the beam; the
        // time it was out does not count against the lift's own time.
        let (_, dir, t0) = *self.start.get_or_insert((pose, pose.rotation * -Vector3::z(), cx.now));
        let t0 = t0 + self.outage.so_far(cx.now);
        let done = self.progress(&pose);
        if done >= self.distance - 1e-5 {
            return match self.stop(cx) {
                Ok(_) => {
                    self.start = None;
                    Status::Success
                }
                Err(e) => self.fail(cx, e),
            };
        }
        // Three times the nominal duration (plus a second) without arriving
        // means the arm is blocked: fail rather than push on.
        if cx.now - t0 > 3.0 * self.distance / self.speed + 1.0 {
            return self.fail(cx, format!("moved {:.1} of {:.1} mm in time", done * 1e3, self.distance * 1e3));
        }
        // Slow down over the last period so as not to overshoot.
        let speed = self.speed.min((self.distance - done) / cx.period.max(1e-6));
        let twist = Twist { linear: dir * speed, angular: Vector3::zeros() };
        match cx.world.drivers.arm().map(|a| a.servo_twist(twist)) {
            Some(Ok(())) => {
                let out_s = self.outage.ended(cx, "retract");
                if let Some(start) = &mut self.start {
                    start.2 += out_s;
                }
                Status::Running
            }
            Some(Err(e)) => self.arm_out(cx, "arm refused the motion", &e),
            None => self.fail(cx, "no arm".into()),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        let _ = self.stop(cx);
        self.start = None;
    }
}

/// Stop the arm and hold its position
#[derive(Declared)]
#[skill(name = "hold", needs = "arm")]
struct Hold;

impl Skill<Rig> for Hold {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match cx.world.drivers.arm().map(|a| a.hold()) {
            Some(Ok(())) => Status::Success,
            Some(Err(e)) => {
                cx.log(format!("hold: {e}"));
                Status::Failure
            }
            None => Status::Failure,
        }
    }
}
