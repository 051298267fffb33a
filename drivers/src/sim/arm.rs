//! The simulated arm: kinematic joint integration of the commanded velocities,
//! joint limits, damped-least-squares resolution of Cartesian commands, and for
//! the remote-centre (PSM) arm the seed-003 imperfections of the last three
//! joints: backlash (a dead band between motor and link) and load-dependent
//! compliance (link deflection proportional to the joint torque of the
//! contact force and the probe's weight). The encoders see the motor side, so
//! encoder-based kinematics err by millimetres and degrees. Any arm may also
//! have zero errors and give in its first three joints, and joint servos
//! that trail their setpoint and rest within a friction dead band of it
//! (seed 004's bench PSMs, `presets::bench_psm`).

use nalgebra::{DVector, Isometry3, Matrix6xX, Point3, UnitQuaternion, Vector6};

use super::kinematics::{Chain, dls, ik, pose_error, wrench_from_torques};
use super::scenario::{ArmModel, ArmSpec};
use super::sensors::Stream;
use crate::arm::shift_jacobian;
use crate::error::check_finite;
use crate::{Arm, ArmLimits, DriverError, JointReading, Twist, Wrench, WrenchReading};

/// The probe arm's device name (the tool arm's is `tool_arm`: [`SimArm::named`]).
const DEVICE: &str = "arm";
/// Damping of the Cartesian resolution.
const DLS_LAMBDA: f64 = 0.01;
/// Relaxation of the compliant deflection per step (a settling joint, a
/// time constant of some 80 ms at the 4 ms world step). The deflection
/// moves the probe, which changes the contact force that deflects it.
/// Stepped explicitly that is a fixed-point iteration that diverges (a
/// period-two chatter of the contact force) once RELAX * (1 + C k L^2)
/// exceeds 2, with C the compliance, k the contact's stiffness over one
/// step (its rate term c / dt included) and L the lever to the face; so
/// each step is solved against the contact's stiffness
/// ([`ContactStiffness`]), which converges for any of them.
const COMPLIANCE_RELAX: f64 = 0.05;

/// The contact that loads the arm, as the give has to be solved against it:
/// `direction` the unit wrench of the contact force about the probe origin
/// in the base frame, [n; r x n] (n its normal, r the lever from the probe
/// origin), and `stiffness_n_per_m` how much the force grows per metre the
/// contact point moves in along n over the next step (the tissue's spring
/// slope and its rate term's c / dt).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactStiffness {
    pub direction: Vector6<f64>,
    pub stiffness_n_per_m: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Mode {
    Hold,
    Pose(Isometry3<f64>),
    Twist(Twist),
    Joints(Vec<f64>),
}

#[derive(Debug, Clone)]
pub struct SimArm {
    device: &'static str,
    pub model: ArmModel,
    chain: Chain,
    limits: ArmLimits,
    /// The device's nominal mounting, which the driver reports and moves by.
    t_flange_probe: Isometry3<f64>,
    /// Where it truly sits ([`ArmSpec::grasp`]).
    t_flange_probe_true: Isometry3<f64>,
    /// The joint controller's setpoint, which commands move.
    q_set: Vec<f64>,
    /// Motor side (what the encoders read): the setpoint through the servo.
    pub(crate) q_motor: Vec<f64>,
    /// Link side after the backlash dead band.
    q_link: Vec<f64>,
    /// Compliant deflection of the last three joints, rad.
    deflection: [f64; 3],
    backlash: [f64; 3],
    compliance: [f64; 3],
    /// Encoder zero error of the last three joints, rad (true = encoder - offset).
    encoder_offset: [f64; 3],
    /// The first three joints' zero error, compliance and deflection
    /// ([`ArmSpec::proximal_offset`]), in each joint's unit.
    proximal_offset: [f64; 3],
    proximal_compliance: [f64; 3],
    proximal_deflection: [f64; 3],
    servo_lag_s: f64,
    servo_deadband: [f64; 3],
    mode: Mode,
    last_command_s: f64,
    timeout_s: f64,
    pub(crate) joints: Stream<Vec<f64>>,
    pub(crate) wrench: Stream<Wrench>,
    /// The driver has fallen silent (fault): readings go stale, commands fail.
    pub(crate) silent: bool,
    now_s: f64,
}

impl SimArm {
    pub fn new(spec: &ArmSpec, q0: Vec<f64>, period_s: f64, silent_after_periods: u32) -> SimArm {
        SimArm::named(DEVICE, spec, q0, period_s, silent_after_periods)
    }

    /// An arm whose errors name it `device` (seed 004's second arm: `tool_arm`).
    pub fn named(
        device: &'static str,
        spec: &ArmSpec,
        q0: Vec<f64>,
        period_s: f64,
        silent_after_periods: u32,
    ) -> SimArm {
        SimArm {
            device,
            model: spec.model,
            chain: spec.model.chain(),
            limits: spec.model.limits(),
            t_flange_probe: spec.t_flange_probe.to_isometry(),
            t_flange_probe_true: spec.t_flange_probe.to_isometry() * spec.grasp.to_isometry(),
            q_link: q0.clone(),
            q_set: q0.clone(),
            q_motor: q0,
            deflection: [0.0; 3],
            backlash: spec.backlash_rad.map(|b| b.max(0.0)),
            compliance: spec.compliance_rad_per_nm.map(|c| c.max(0.0)),
            encoder_offset: spec.wrist_encoder_offset_rad,
            proximal_offset: spec.proximal_offset,
            proximal_compliance: spec.proximal_compliance.map(|c| c.max(0.0)),
            proximal_deflection: [0.0; 3],
            servo_lag_s: spec.servo_lag_s.max(0.0),
            servo_deadband: spec.servo_deadband.map(|d| d.max(0.0)),
            mode: Mode::Hold,
            last_command_s: 0.0,
            timeout_s: spec.command_timeout_s.max(0.0),
            joints: Stream::new(device, period_s, silent_after_periods),
            wrench: Stream::new(device, period_s, silent_after_periods),
            silent: false,
            now_s: 0.0,
        }
    }

    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// True joint positions (link side, with deflection and the encoders'
    /// zero error).
    pub fn q_true(&self) -> Vec<f64> {
        let n = self.q_link.len();
        let mut q = self.q_link.clone();
        for k in 0..3.min(n) {
            q[k] += self.proximal_deflection[k] - self.proximal_offset[k];
            q[n - 3 + k] += self.deflection[k] - self.encoder_offset[k];
        }
        q
    }

    pub fn t_base_flange_true(&self) -> Isometry3<f64> {
        self.chain.fk(&self.q_true())
    }

    /// Where the encoders put the flange's origin when it truly touches `p`
    /// (base frame) turned as `rotation`: the joints that take it there,
    /// read back through the first three joints' zero errors. The arm rests
    /// on the landmark, so nothing deflects; the wrist is the needle
    /// driver's that seed 004 touches landmarks with, not the worn
    /// instrument's, and is taken as exact.
    pub fn encoder_reading_at(&self, p: &Point3<f64>, rotation: &UnitQuaternion<f64>) -> Point3<f64> {
        if self.proximal_offset.iter().all(|&o| o == 0.0) {
            return *p;
        }
        let target = Isometry3::from_parts(p.coords.into(), *rotation);
        let (limits, start) = (&self.limits, self.q_true());
        let (mut q, _, _) = ik(&self.chain, &Isometry3::identity(), &target, &start, &limits.q_min, &limits.q_max, 100);
        for (qk, offset) in q.iter_mut().zip(self.proximal_offset) {
            *qk += offset;
        }
        Point3::from(self.chain.fk(&q).translation.vector)
    }

    /// Where the held device truly sits on the flange: its nominal mounting
    /// (what the driver reports) and this run's seat in the jaws.
    pub fn t_flange_probe_true(&self) -> Isometry3<f64> {
        self.t_flange_probe_true
    }

    /// Probe Jacobian at joint positions q.
    pub fn probe_jacobian_at(&self, q: &[f64]) -> Matrix6xX<f64> {
        let t = self.chain.fk(q);
        shift_jacobian(&self.chain.jacobian(q), &(t.rotation * self.t_flange_probe.translation.vector))
    }

    fn scale_to_limits(&self, qd: &mut DVector<f64>) {
        let mut s: f64 = 1.0;
        for (i, v) in qd.iter().enumerate() {
            if v.abs() > self.limits.qd_max[i] {
                s = s.min(self.limits.qd_max[i] / v.abs());
            }
        }
        *qd *= s;
    }

    fn twist_to_qd(&self, v: &Vector6<f64>) -> DVector<f64> {
        let mut qd = dls(&self.probe_jacobian_at(&self.q_motor), v, DLS_LAMBDA);
        self.scale_to_limits(&mut qd);
        qd
    }

    /// Err when moving the joints along `qd` from here leaves the limits.
    fn check_direction(&self, qd: &[f64]) -> Result<(), DriverError> {
        for (i, &v) in qd.iter().enumerate() {
            let q = self.q_set[i];
            let eps = 1e-9;
            if (q >= self.limits.q_max[i] - eps && v > 1e-12) || (q <= self.limits.q_min[i] + eps && v < -1e-12) {
                return Err(DriverError::LimitViolation {
                    device: self.device,
                    joint: Some(i),
                    detail: format!(
                        "joint {} is at its limit ({:.4} in [{:.4}, {:.4}]) and the command moves it further",
                        i + 1,
                        q,
                        self.limits.q_min[i],
                        self.limits.q_max[i]
                    ),
                });
            }
        }
        Ok(())
    }

    fn alive(&self) -> Result<(), DriverError> {
        if self.silent {
            let (last_s, age) = self.joints.get().err().map_or((self.now_s, 0.0), |e| match e {
                DriverError::Silent { last_s, silent_for_s, .. } => (last_s, silent_for_s),
                _ => (self.now_s, 0.0),
            });
            return Err(DriverError::Silent { device: self.device, last_s, silent_for_s: age });
        }
        Ok(())
    }

    /// Advance the joints by `dt` under the current command, then update the
    /// backlash and compliant deflection given the external load `wrench_load`
    /// (force and torque about the probe origin, base frame) and, when a
    /// contact gives it, how that load stiffens as the arm gives.
    pub fn advance(&mut self, now_s: f64, dt: f64, wrench_load: &Wrench, contact: Option<&ContactStiffness>) {
        self.now_s = now_s;
        self.joints.set_now(now_s);
        self.wrench.set_now(now_s);
        if self.silent
            || (self.timeout_s > 0.0
                && matches!(self.mode, Mode::Twist(_) | Mode::Joints(_))
                && now_s - self.last_command_s > self.timeout_s)
        {
            self.mode = Mode::Hold;
        }
        let qd: Option<DVector<f64>> = match &self.mode {
            Mode::Hold => None,
            Mode::Joints(v) => Some(DVector::from_column_slice(v)),
            Mode::Twist(t) => {
                let v = Vector6::new(t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z);
                Some(self.twist_to_qd(&v))
            }
            Mode::Pose(target) => {
                // The trajectory generator runs on the setpoint.
                let cur = self.chain.fk(&self.q_set) * self.t_flange_probe;
                let e = pose_error(&cur, target);
                let (el, ea) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
                if el < 1e-6 && ea < 1e-5 {
                    self.mode = Mode::Hold;
                    None
                } else {
                    // Straight line at the speed limits, arriving exactly.
                    let sl = (self.limits.max_linear_speed * dt / el.max(1e-12)).min(1.0);
                    let sa = (self.limits.max_angular_speed * dt / ea.max(1e-12)).min(1.0);
                    let s = sl.min(sa) / dt;
                    Some(self.twist_to_qd(&(e * s)))
                }
            }
        };
        if let Some(qd) = qd {
            let mut hit = false;
            for i in 0..self.q_set.len() {
                let q = self.q_set[i] + qd[i] * dt;
                let c = q.clamp(self.limits.q_min[i], self.limits.q_max[i]);
                hit |= c != q;
                self.q_set[i] = c;
            }
            if hit {
                self.mode = Mode::Hold;
            }
        }
        self.follow_setpoint(dt);
        // Backlash: the link follows the motor only outside the dead band.
        let n = self.q_motor.len();
        for i in 0..n {
            let b = if i + 3 >= n { self.backlash[i + 3 - n] } else { 0.0 };
            let d = self.q_motor[i] - self.q_link[i];
            if d > b / 2.0 {
                self.q_link[i] = self.q_motor[i] - b / 2.0;
            } else if d < -b / 2.0 {
                self.q_link[i] = self.q_motor[i] + b / 2.0;
            }
        }
        // Compliance: deflection toward C * tau, tau = J^T w (a force along
        // a prismatic joint), solved implicitly against the contact: the
        // load falls by k (s . J_j)^2 per unit a joint gives (s the
        // contact's unit wrench), so each step's move is divided by
        // 1 + RELAX C k (s . J_j)^2. The explicit step chattered with
        // period two once the contact's rate term (c / dt: 5000 N/m at
        // 20 N s/m, five times the tissue's spring) met a long lever: the
        // marking mould's slopes, FSR 0.8 <-> 2.5 N every 4 ms until its
        // guard tripped. The fixed point (C tau) is the same.
        if self.compliance.iter().chain(&self.proximal_compliance).any(|&c| c > 0.0) {
            let j = self.probe_jacobian_at(&self.q_true());
            let w = Vector6::new(
                wrench_load.force.x,
                wrench_load.force.y,
                wrench_load.force.z,
                wrench_load.torque.x,
                wrench_load.torque.y,
                wrench_load.torque.z,
            );
            let tau = j.transpose() * w;
            // Per joint: how much the contact's load on it falls per unit it gives.
            let stiff = |i: usize| contact.map_or(0.0, |c| c.stiffness_n_per_m * c.direction.dot(&j.column(i)).powi(2));
            let relax = |d: &mut f64, c: f64, tau: f64, k: f64| {
                *d += COMPLIANCE_RELAX * (c * tau - *d) / (1.0 + COMPLIANCE_RELAX * c * k);
            };
            for k in 0..3.min(n) {
                let i = n - 3 + k;
                relax(&mut self.deflection[k], self.compliance[k], tau[i], stiff(i));
                relax(&mut self.proximal_deflection[k], self.proximal_compliance[k], tau[k], stiff(k));
            }
        }
    }

    /// The motors after the setpoint: a first-order lag, and the first three
    /// joints held by friction within their dead band of it.
    fn follow_setpoint(&mut self, dt: f64) {
        if self.servo_lag_s == 0.0 && self.servo_deadband.iter().all(|&d| d == 0.0) {
            self.q_motor.clone_from(&self.q_set);
            return;
        }
        let gain = if self.servo_lag_s > 0.0 { (dt / self.servo_lag_s).min(1.0) } else { 1.0 };
        for (i, (motor, set)) in self.q_motor.iter_mut().zip(&self.q_set).enumerate() {
            let band = self.servo_deadband.get(i).copied().unwrap_or(0.0);
            let e = set - *motor;
            if e.abs() > band {
                *motor += (e - band * e.signum()) * gain;
            }
        }
    }

    /// The joint-torque wrench estimate: tau = J_true^T w (+ noise already in
    /// w), then w_est = (J_enc^T)^+ tau with the encoder Jacobian.
    pub fn estimate_wrench(&self, w_measured_true: &Wrench) -> Wrench {
        let jt = self.probe_jacobian_at(&self.q_true());
        let je = self.probe_jacobian_at(&self.q_motor);
        let w = Vector6::new(
            w_measured_true.force.x,
            w_measured_true.force.y,
            w_measured_true.force.z,
            w_measured_true.torque.x,
            w_measured_true.torque.y,
            w_measured_true.torque.z,
        );
        let tau = jt.transpose() * w;
        let e = wrench_from_torques(&je, &tau);
        Wrench { force: e.fixed_rows::<3>(0).into(), torque: e.fixed_rows::<3>(3).into() }
    }
}

impl Arm for SimArm {
    fn dof(&self) -> usize {
        self.chain.dof()
    }

    fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.t_flange_probe
    }

    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        let (stamp, q) = self.joints.get()?;
        check_finite(self.device, "joint positions", q.iter())?;
        Ok(JointReading { stamp, q })
    }

    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError> {
        let q = self.joint_positions()?.q;
        Ok(self.chain.fk(&q))
    }

    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let q = self.joint_positions()?.q;
        Ok(self.chain.jacobian(&q))
    }

    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let (stamp, w) = self.wrench.get()?;
        check_finite(self.device, "external wrench", w.force.iter().chain(w.torque.iter()))?;
        Ok(WrenchReading { stamp, wrench_base: w })
    }

    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError> {
        self.alive()?;
        let v = t_base_probe.translation.vector;
        let r = t_base_probe.rotation.coords;
        check_finite(self.device, "target pose", v.iter().chain(r.iter())).map_err(|_| {
            DriverError::InvalidCommand { device: self.device, detail: "target pose is not finite".into() }
        })?;
        // Solve without clamping first: a solution outside the limits is a
        // limit violation, no solution at all is unreachable.
        let big = vec![f64::INFINITY; self.dof()];
        let small = vec![f64::NEG_INFINITY; self.dof()];
        let (q, ep, ea) = ik(&self.chain, &self.t_flange_probe, &t_base_probe, &self.q_motor, &small, &big, 300);
        if ep > 1e-4 || ea > 1e-3 {
            return Err(DriverError::Unreachable {
                device: self.device,
                detail: format!(
                    "no joint solution within 0.1 mm / 0.06 deg (best {:.1} mm, {:.2} deg)",
                    ep * 1e3,
                    ea.to_degrees()
                ),
            });
        }
        for (i, &qi) in q.iter().enumerate() {
            if qi < self.limits.q_min[i] || qi > self.limits.q_max[i] {
                return Err(DriverError::LimitViolation {
                    device: self.device,
                    joint: Some(i),
                    detail: format!(
                        "target pose needs joint {} at {:.4}, outside [{:.4}, {:.4}]",
                        i + 1,
                        qi,
                        self.limits.q_min[i],
                        self.limits.q_max[i]
                    ),
                });
            }
        }
        self.mode = Mode::Pose(t_base_probe);
        self.last_command_s = self.now_s;
        Ok(())
    }

    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError> {
        self.alive()?;
        check_finite(self.device, "twist", twist.linear.iter().chain(twist.angular.iter()))
            .map_err(|_| DriverError::InvalidCommand { device: self.device, detail: "twist is not finite".into() })?;
        if twist.linear.norm() > self.limits.max_linear_speed + 1e-12
            || twist.angular.norm() > self.limits.max_angular_speed + 1e-12
        {
            return Err(DriverError::LimitViolation {
                device: self.device,
                joint: None,
                detail: format!(
                    "twist {:.1} mm/s, {:.1} deg/s exceeds the speed limits {:.1} mm/s, {:.1} deg/s",
                    twist.linear.norm() * 1e3,
                    twist.angular.norm().to_degrees(),
                    self.limits.max_linear_speed * 1e3,
                    self.limits.max_angular_speed.to_degrees()
                ),
            });
        }
        let v = Vector6::new(
            twist.linear.x,
            twist.linear.y,
            twist.linear.z,
            twist.angular.x,
            twist.angular.y,
            twist.angular.z,
        );
        let qd = self.twist_to_qd(&v);
        self.check_direction(qd.as_slice())?;
        self.mode = Mode::Twist(twist);
        self.last_command_s = self.now_s;
        Ok(())
    }

    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError> {
        self.alive()?;
        if qd.len() != self.dof() {
            return Err(DriverError::InvalidCommand {
                device: self.device,
                detail: format!("{} joint velocities given, the arm has {} joints", qd.len(), self.dof()),
            });
        }
        check_finite(self.device, "joint velocities", qd.iter()).map_err(|_| DriverError::InvalidCommand {
            device: self.device,
            detail: "joint velocities are not finite".into(),
        })?;
        for (i, &v) in qd.iter().enumerate() {
            if v.abs() > self.limits.qd_max[i] {
                return Err(DriverError::LimitViolation {
                    device: self.device,
                    joint: Some(i),
                    detail: format!(
                        "joint {} speed {:.3} exceeds its limit {:.3}",
                        i + 1,
                        v.abs(),
                        self.limits.qd_max[i]
                    ),
                });
            }
        }
        self.check_direction(qd)?;
        self.mode = Mode::Joints(qd.to_vec());
        self.last_command_s = self.now_s;
        Ok(())
    }

    fn hold(&mut self) -> Result<(), DriverError> {
        self.mode = Mode::Hold;
        self.alive()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::sim::scenario::PoseSpec;

    /// A PSM with only the first three joints' errors.
    fn psm(offset: [f64; 3], compliance: [f64; 3]) -> SimArm {
        let mut spec = ArmSpec::new(ArmModel::DvrkPsm, PoseSpec::default());
        spec.backlash_rad = [0.0; 3];
        spec.compliance_rad_per_nm = [0.0; 3];
        spec.proximal_offset = offset;
        spec.proximal_compliance = compliance;
        SimArm::new(&spec, ArmModel::DvrkPsm.home(), 0.004, 25)
    }

    /// The flange's true position minus the encoders' FK, m.
    fn error(arm: &SimArm) -> Vector3<f64> {
        arm.t_base_flange_true().translation.vector - arm.chain().fk(&arm.q_motor).translation.vector
    }

    #[test]
    fn proximal_zero_errors_move_the_true_pose_and_not_the_encoders() {
        let arm = psm([0.0, 0.0, 1e-3], [0.0; 3]);
        // The insertion's zero error: the true flange 1 mm short along the shaft.
        let shaft = arm.chain().fk(&arm.q_motor).rotation * Vector3::z();
        let e = error(&arm);
        assert!((e.norm() - 1e-3).abs() < 1e-9 && (e.dot(&shaft).abs() - 1e-3).abs() < 1e-9, "{e:?}");
        // 0.5 deg about the remote centre, 120 mm in: about 1 mm across it.
        let arm = psm([0.5f64.to_radians(), 0.0, 0.0], [0.0; 3]);
        let e = error(&arm);
        assert!(e.dot(&shaft).abs() < 1e-5 && (e.norm() - 0.12 * 0.5f64.to_radians()).abs() < 0.2e-3, "{e:?}");
    }

    #[test]
    fn a_landmark_touch_reads_the_landmark_through_the_joints_zero_errors() {
        let exact = psm([0.0; 3], [0.0; 3]);
        let flange = exact.t_base_flange_true();
        let p = Point3::from(flange.translation.vector + Vector3::new(0.01, -0.005, 0.003));
        assert_eq!(exact.encoder_reading_at(&p, &flange.rotation), p);
        // The insertion reads 1 mm long: the encoders place the true touch
        // 1 mm deeper along the shaft (turned a little from the start's to
        // reach the landmark).
        let worn = psm([0.0, 0.0, 1e-3], [0.0; 3]);
        let read = worn.encoder_reading_at(&p, &flange.rotation);
        let shaft = flange.rotation * Vector3::z();
        let e = read - p;
        assert!((e.norm() - 1e-3).abs() < 1e-7 && e.dot(&shaft) > 0.99e-3, "{e:?}");
    }

    #[test]
    fn the_servo_trails_a_moving_setpoint_and_rests_within_its_dead_band() {
        let mut spec = ArmSpec::new(ArmModel::DvrkPsm, PoseSpec::default());
        spec.servo_lag_s = 0.02;
        spec.servo_deadband = [1e-3, 1e-3, 0.2e-3];
        let mut arm = SimArm::new(&spec, ArmModel::DvrkPsm.home(), 0.001, 25);
        // 5 mm/s of insertion for 1 s: the motor trails by about v lag plus
        // the dead band.
        let mut qd = vec![0.0; 6];
        qd[2] = 0.005;
        for k in 0..1000 {
            arm.servo_joint_velocities(&qd).expect("within the limits");
            arm.advance(k as f64 * 0.001, 0.001, &Wrench::default(), None);
        }
        let trail = arm.q_set[2] - arm.q_motor[2];
        assert!((trail - (0.005 * 0.02 + 0.2e-3)).abs() < 0.01e-3, "{trail}");
        // Stopped: it creeps up to the dead band's edge and rests there.
        arm.hold().expect("alive");
        for k in 1000..2000 {
            arm.advance(k as f64 * 0.001, 0.001, &Wrench::default(), None);
        }
        let rest = arm.q_set[2] - arm.q_motor[2];
        assert!((rest - 0.2e-3).abs() < 1e-9, "{rest}");
    }

    #[test]
    fn the_give_is_solved_against_a_stiffly_damped_contact_without_chatter() {
        // A tool pressed 1 mm into a spring-damper along its shaft (1000 N/m,
        // 400 N s/m: c / dt = 1e5 N/m at the 4 ms step) on an insertion that
        // gives 0.5 mm/N. Settled: F = k pen0 / (1 + C k) = 0.667 N.
        let run = |solved: bool| {
            let mut arm = psm([0.0; 3], [0.0, 0.0, 0.5e-3]);
            let shaft = arm.chain().fk(&arm.q_motor).rotation * Vector3::z();
            let (k, c, dt) = (1000.0, 400.0, 0.004);
            let n = -shaft;
            let stiffness = ContactStiffness {
                direction: Vector6::new(n.x, n.y, n.z, 0.0, 0.0, 0.0),
                stiffness_n_per_m: k + c / dt,
            };
            let (mut load, mut prev_pen, mut forces) = (Wrench::default(), 1e-3, vec![]);
            for step in 0..600 {
                arm.advance(step as f64 * dt, dt, &load, solved.then_some(&stiffness));
                let pen = (1e-3 + error(&arm).dot(&shaft)).max(0.0);
                let f = (k * pen + c * (pen - prev_pen) / dt).max(0.0);
                prev_pen = pen;
                load = Wrench { force: n * f, torque: Vector3::zeros() };
                forces.push(f);
            }
            let swing = forces[500..].windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max);
            (forces[599], swing)
        };
        let (settled, swing) = run(true);
        assert!((settled - 1.0 / 1.5).abs() < 1e-3 && swing < 1e-4, "{settled} N, swing {swing} N");
        // Stepped explicitly, the same contact chatters with period two.
        let (_, swing) = run(false);
        assert!(swing > 0.1, "explicit swing {swing} N");
    }

    #[test]
    fn proximal_compliance_gives_under_a_load_along_the_shaft() {
        let mut arm = psm([0.0; 3], [0.0, 0.0, 0.5e-3]);
        let shaft = arm.chain().fk(&arm.q_motor).rotation * Vector3::z();
        // 2 N pushing the tool back up the shaft: 1 mm of give, settling
        // with the deflection's time constant.
        let load = Wrench { force: -shaft * 2.0, torque: Vector3::zeros() };
        for k in 0..200 {
            arm.advance(k as f64 * 0.004, 0.004, &load, None);
        }
        let e = error(&arm);
        assert!((e.dot(&shaft) + 1e-3).abs() < 1e-5 && e.norm() < 1.0e-3 + 1e-5, "{e:?}");
        // Unloaded, it springs back.
        for k in 200..400 {
            arm.advance(k as f64 * 0.004, 0.004, &Wrench::default(), None);
        }
        assert!(error(&arm).norm() < 1e-7, "{:?}", error(&arm));
    }
}
