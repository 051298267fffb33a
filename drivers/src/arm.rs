//! A position-controlled manipulator with joint encoders and joint-torque
//! sensing (KUKA LBR iiwa, UR, dVRK PSM alike).

use nalgebra::{Isometry3, Matrix6xX};

use crate::{DriverError, Stamp, Twist, WrenchReading};

/// Joint encoder positions (rad for revolute joints, m for prismatic ones).
#[derive(Debug, Clone, PartialEq)]
pub struct JointReading {
    pub stamp: Stamp,
    pub q: Vec<f64>,
}

/// The arm's limits, one entry per joint where per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmLimits {
    /// Lower joint position limits (rad or m).
    pub q_min: Vec<f64>,
    /// Upper joint position limits (rad or m).
    pub q_max: Vec<f64>,
    /// Joint speed limits (rad/s or m/s), symmetric.
    pub qd_max: Vec<f64>,
    /// Cartesian speed limit of the probe origin, m/s.
    pub max_linear_speed: f64,
    /// Cartesian angular speed limit, rad/s.
    pub max_angular_speed: f64,
}

/// A manipulator. Cartesian commands address the probe frame (the TCP), i.e.
/// `t_base_flange * t_flange_probe`; the controller resolves them to joint
/// velocities. A command stays in force until replaced, except that a twist or
/// joint-velocity command not renewed within the arm's command timeout decays
/// to `hold` (the watchdog of real velocity interfaces).
pub trait Arm {
    /// Number of joints.
    fn dof(&self) -> usize;
    fn limits(&self) -> &ArmLimits;
    /// Pose of the probe in the flange frame (the mounting, from calibration).
    fn t_flange_probe(&self) -> Isometry3<f64>;
    /// Encoder positions.
    fn joint_positions(&mut self) -> Result<JointReading, DriverError>;
    /// Forward kinematics from the encoders (not the true flange pose when the
    /// arm is compliant or has backlash).
    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError>;
    /// Geometric Jacobian at the encoder positions: 6 x dof, base frame, linear
    /// rows first, reference point the flange origin. Use [`shift_jacobian`] for
    /// the probe origin.
    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError>;
    /// External wrench on the probe estimated from the joint torques: force and
    /// torque (about the probe origin) in the base frame.
    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError>;
    /// Move the probe to `t_base_probe` along a straight line at the arm's
    /// Cartesian speed limits. Fails when the target needs joints past their
    /// limits or is out of reach.
    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError>;
    /// Cartesian velocity of the probe origin, in the base frame.
    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError>;
    /// Joint velocities (rad/s or m/s).
    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError>;
    /// Stop and hold the current position.
    fn hold(&mut self) -> Result<(), DriverError>;

    /// Pose of the probe in the base frame from the encoders.
    fn t_base_probe(&mut self) -> Result<Isometry3<f64>, DriverError> {
        Ok(self.t_base_flange()? * self.t_flange_probe())
    }
    /// Jacobian at the probe origin (6 x dof, base frame, linear rows first).
    fn probe_jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let j = self.jacobian()?;
        let t_base_flange = self.t_base_flange()?;
        let r = t_base_flange.rotation * self.t_flange_probe().translation.vector;
        Ok(shift_jacobian(&j, &r))
    }
}

/// Move a geometric Jacobian's reference point by `r` (base frame):
/// v_p = v_o + w x r, so J_lin' = J_lin - [r]x J_ang.
pub fn shift_jacobian(j: &Matrix6xX<f64>, r: &nalgebra::Vector3<f64>) -> Matrix6xX<f64> {
    let mut out = j.clone();
    for c in 0..j.ncols() {
        let w = nalgebra::Vector3::new(j[(3, c)], j[(4, c)], j[(5, c)]);
        let extra = w.cross(r);
        for k in 0..3 {
            out[(k, c)] += extra[k];
        }
    }
    out
}
