//! Making and keeping contact. `approach` moves the probe along its beam
//! axis until the measured contact force reaches a target, then holds.
//! `couple` is the compliant controller of seed 002 (eq. 7): it holds a
//! contact force along the probe axis and moves the probe with the
//! velocities other skills publish on the blackboard.

use nalgebra::Vector3;
use sonotree_drivers::Twist;
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::Registry;
use sonotree_engine::units::Dim;
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;
use crate::safety::contact_force_n;

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<Couple>()?;
    r.add::<Approach>()
}

/// Move the probe along its beam until the contact force reaches `force`, then hold
#[derive(Declared)]
#[skill(name = "approach", needs = "arm", moves_in_contact)]
struct Approach {
    /// Contact force to reach
    #[param(unit = FORCE, default = "3 N", range("0.2 N", "20 N"), capped_by = "max_force", held_under("force_below", "max"))]
    force: f64,
    /// Approach speed
    #[param(unit = SPEED, default = "2 mm/s", range("0.1 mm/s", "20 mm/s"), capped_by = "max_speed")]
    speed: f64,
    /// Give up after moving this far without contact
    #[param(unit = LENGTH, default = "30 mm", range("1 mm", "200 mm"))]
    max_travel: f64,
    /// Start position and beam direction, base frame.
    start: Option<(Vector3<f64>, Vector3<f64>)>,
}

impl Approach {
    fn fail(&mut self, cx: &mut Context<Rig>, why: String) -> Status {
        cx.log(format!("approach: {why}"));
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
        self.start = None;
        Status::Failure
    }
}

impl Skill<Rig> for Approach {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        match arm.t_base_probe() {
            Ok(p) => {
                self.start = Some((p.translation.vector, p.rotation * Vector3::z()));
                self.tick(cx)
            }
            Err(e) => self.fail(cx, format!("cannot read the arm pose: {e}")),
        }
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        let Some((p0, beam)) = self.start else { return self.fail(cx, "not started".into()) };
        let force = match contact_force_n(cx.world) {
            Ok(f) => f,
            Err(e) => return self.fail(cx, e),
        };
        if force >= self.force {
            return match cx.world.drivers.arm().map(|a| a.hold()) {
                Some(Ok(())) => {
                    self.start = None;
                    Status::Success
                }
                Some(Err(e)) => self.fail(cx, e.to_string()),
                None => self.fail(cx, "no arm".into()),
            };
        }
        let Some(arm) = cx.world.drivers.arm() else { return self.fail(cx, "no arm".into()) };
        let travelled = match arm.t_base_probe() {
            Ok(p) => (p.translation.vector - p0).dot(&beam),
            Err(e) => return self.fail(cx, format!("cannot read the arm pose: {e}")),
        };
        if travelled > self.max_travel {
            return self.fail(cx, format!("no contact after {:.1} mm", travelled * 1e3));
        }
        // Slow down as the force builds so as not to overshoot the target:
        // full speed in free space, a fifth of it at the target.
        let scale = 1.0 - 0.8 * (force / self.force).clamp(0.0, 1.0);
        let twist = Twist { linear: beam * self.speed * scale, angular: Vector3::zeros() };
        match arm.servo_twist(twist) {
            Ok(()) => Status::Running,
            Err(e) => self.fail(cx, format!("arm refused the motion: {e}")),
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
        self.start = None;
    }
}

/// Blackboard entries of the compliant controller's set-points: other
/// skills (centering, advance, calibration) publish probe-frame velocities
/// here, `couple` turns them into joint velocities together with the force
/// loop (eq. 7 of seed 002), so one controller owns the arm.
pub const LATERAL_VELOCITY: &str = "lateral_velocity";
pub const FORWARD_VELOCITY: &str = "forward_velocity";
pub const CONTACT_FORCE: &str = "contact_force";

/// Compliant contact (seed 002 eq. 7): hold `force` along the probe axis while following the published velocities
///
/// Seed 002 eq. 7: q_dot = (J^T F_d - tau_ext) D^-1 + J^+ V_d.
///
/// With tau_ext = J^T F_applied (the arm's estimate of the force it applies),
/// the force term is D^-1 J^T (F_d - F_applied), restricted to the probe z
/// axis, the one force-controlled DoF of the paper. V_d carries the
/// published lateral and forward velocities (probe frame) and, because
/// "the probe's orientation was held constant" in the study, an angular
/// velocity that holds the orientation the controller started with.
/// J^+ is the damped pseudo-inverse J^T (J J^T + lambda^2 I)^-1, which stays
/// bounded near singularities. The force term is scaled so the probe moves
/// no faster than `approach_speed`, and the whole command so no joint
/// exceeds its speed limit.
#[derive(Declared)]
#[skill(name = "couple", needs = "arm", moves_in_contact)]
struct Couple {
    /// Contact force along the probe's z axis (f_d)
    #[param(unit = FORCE, default = "5 N", range("0.5 N", "20 N"), capped_by = "max_force", held_under("force_below", "max"))]
    force: f64,
    /// Joint damping d_i of the matrix D
    #[param(unit = ANGULAR_DAMPING, default = "5 Nms", range("0.5 Nms", "100 Nms"))]
    damping: f64,
    /// Largest speed of the force loop (reaching the skin)
    #[param(unit = SPEED, default = "10 mm/s", range("0.5 mm/s", "50 mm/s"), capped_by = "max_speed")]
    approach_speed: f64,
    /// Velocity along the probe x axis
    #[read(name = LATERAL_VELOCITY, ty = ValueType::Quantity(Dim::SPEED), optional)]
    lateral: Slot,
    /// Velocity along the probe y axis
    #[read(name = FORWARD_VELOCITY, ty = ValueType::Quantity(Dim::SPEED), optional)]
    forward: Slot,
    /// Measured contact force along the probe axis
    #[write(name = CONTACT_FORCE, ty = ValueType::Quantity(Dim::FORCE))]
    contact: Slot,
    hold_orientation: Option<nalgebra::UnitQuaternion<f64>>,
}

/// Gain of the orientation hold, 1/s.
const ORIENTATION_GAIN: f64 = 2.0;
/// Damping of the pseudo-inverse, m.
const PINV_LAMBDA: f64 = 0.01;

impl Couple {
    fn setpoint(cx: &Context<Rig>, slot: sonotree_engine::blackboard::Slot) -> f64 {
        cx.bb
            .get(slot)
            .and_then(sonotree_engine::value::Value::as_quantity)
            .map(|q| q.si)
            .filter(|v| v.is_finite())
            .unwrap_or(0.0)
    }

    fn command(&mut self, cx: &mut Context<Rig>) -> Result<f64, String> {
        use nalgebra::{DMatrix, DVector, Vector6};
        let vx = Self::setpoint(cx, self.lateral);
        let vy = Self::setpoint(cx, self.forward);
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        let t_base_probe = arm.t_base_probe().map_err(|e| e.to_string())?;
        let j = arm.probe_jacobian().map_err(|e| e.to_string())?;
        let wrench = arm.external_wrench().map_err(|e| e.to_string())?;
        let r = t_base_probe.rotation;
        let z = r * Vector3::z();
        // The environment pushes back against the beam: the force the arm
        // applies along +z is minus the measured external force along z.
        let applied_n = -wrench.wrench_base.force.dot(&z);
        let n = j.ncols();
        let jt = j.transpose();
        // Force term, restricted to the probe axis.
        let mut f_err = Vector6::zeros();
        let dz = z * (self.force - applied_n);
        f_err.fixed_rows_mut::<3>(0).copy_from(&dz);
        let mut qd_force: DVector<f64> = (&jt * DVector::from_column_slice(f_err.as_slice())) / self.damping;
        let v_force = (&j * &qd_force).fixed_rows::<3>(0).norm();
        if v_force > self.approach_speed {
            qd_force *= self.approach_speed / v_force;
        }
        // Motion term: published velocities and the orientation hold.
        let hold = *self.hold_orientation.get_or_insert(r);
        let w = (hold * r.inverse()).scaled_axis() * ORIENTATION_GAIN;
        let v = r * Vector3::new(vx, vy, 0.0);
        let twist = DVector::from_column_slice(&[v.x, v.y, v.z, w.x, w.y, w.z]);
        let jjt = &j * &jt + DMatrix::<f64>::identity(6, 6) * PINV_LAMBDA.powi(2);
        let Some(jjt_inv) = jjt.try_inverse() else { return Err("the Jacobian is singular".into()) };
        let mut qd = qd_force + &jt * (jjt_inv * twist);
        let limits = arm.limits();
        let scale = (0..n).map(|i| qd[i].abs() / limits.qd_max[i]).fold(1.0, f64::max);
        qd /= scale;
        arm.servo_joint_velocities(qd.as_slice()).map_err(|e| e.to_string())?;
        Ok(applied_n)
    }
}

impl Skill<Rig> for Couple {
    fn start(&mut self, cx: &mut Context<Rig>) -> Status {
        self.hold_orientation = None;
        self.tick(cx)
    }

    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.command(cx) {
            Ok(f) => {
                let q = sonotree_engine::units::Quantity::new(f, Dim::FORCE);
                // Declared as a force by the manifest; cannot be refused.
                let _ = cx.bb.set(self.contact, sonotree_engine::value::Value::Quantity(q));
                Status::Running
            }
            Err(e) => {
                cx.log(format!("couple: {e}"));
                if let Some(a) = cx.world.drivers.arm() {
                    let _ = a.hold();
                }
                Status::Failure
            }
        }
    }

    fn halt(&mut self, cx: &mut Context<Rig>) {
        if let Some(a) = cx.world.drivers.arm() {
            let _ = a.hold();
        }
    }
}
