//! Serial-chain kinematics from Denavit-Hartenberg parameters: forward
//! kinematics, the geometric Jacobian, damped least squares and a small IK.
//! Both conventions are supported: standard DH (KUKA iiwa, UR) and Craig's
//! modified DH (the dVRK PSM).

use nalgebra::{DVector, Isometry3, Matrix6xX, Translation3, UnitQuaternion, Vector3, Vector6};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointType {
    Revolute,
    Prismatic,
}

/// One joint: a fixed transform before the joint motion, the motion (about or
/// along local z), a fixed transform after it.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub kind: JointType,
    pre: Isometry3<f64>,
    post: Isometry3<f64>,
    /// Fixed rotation (revolute) or translation (prismatic) added to q.
    offset: f64,
    /// The other z parameter (d for a revolute joint, theta for a prismatic one).
    fixed: f64,
}

fn rx(a: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a))
}

fn tx(a: f64) -> Isometry3<f64> {
    Isometry3::translation(a, 0.0, 0.0)
}

impl Joint {
    /// Standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha); q adds to theta (revolute)
    /// or d (prismatic).
    pub fn standard(kind: JointType, a: f64, alpha: f64, d: f64, theta: f64) -> Joint {
        let (offset, fixed) = match kind {
            JointType::Revolute => (theta, d),
            JointType::Prismatic => (d, theta),
        };
        Joint { kind, pre: Isometry3::identity(), post: tx(a) * rx(alpha), offset, fixed }
    }

    /// Modified DH (Craig): Rx(alpha) Tx(a) Rz(theta) Tz(d).
    pub fn modified(kind: JointType, a: f64, alpha: f64, d: f64, theta: f64) -> Joint {
        let (offset, fixed) = match kind {
            JointType::Revolute => (theta, d),
            JointType::Prismatic => (d, theta),
        };
        Joint { kind, pre: rx(alpha) * tx(a), post: Isometry3::identity(), offset, fixed }
    }

    fn motion(&self, q: f64) -> Isometry3<f64> {
        let (theta, d) = match self.kind {
            JointType::Revolute => (q + self.offset, self.fixed),
            JointType::Prismatic => (self.fixed, q + self.offset),
        };
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, d),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
        )
    }
}

/// A serial chain from the base to the flange.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub joints: Vec<Joint>,
    /// Fixed transform from the last DH frame to the flange.
    pub t_last_flange: Isometry3<f64>,
}

impl Chain {
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// t_base_flange(q). `q` shorter than the chain leaves the rest at zero.
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            t = t * j.pre * j.motion(q.get(i).copied().unwrap_or(0.0)) * j.post;
        }
        t * self.t_last_flange
    }

    /// Geometric Jacobian, 6 x n, base frame, linear rows first, about the
    /// flange origin.
    pub fn jacobian(&self, q: &[f64]) -> Matrix6xX<f64> {
        let n = self.dof();
        let mut axes = Vec::with_capacity(n);
        let mut t = Isometry3::identity();
        for (i, j) in self.joints.iter().enumerate() {
            let a = t * j.pre;
            axes.push((a.rotation * Vector3::z(), a.translation.vector));
            t = a * j.motion(q.get(i).copied().unwrap_or(0.0)) * j.post;
        }
        let p = (t * self.t_last_flange).translation.vector;
        let mut jac = Matrix6xX::zeros(n);
        for (i, (z, o)) in axes.iter().enumerate() {
            let (lin, ang) = match self.joints[i].kind {
                JointType::Revolute => (z.cross(&(p - o)), *z),
                JointType::Prismatic => (*z, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&ang);
        }
        jac
    }
}

/// Damped least squares: qd = J^T (J J^T + lambda^2 I)^-1 v.
pub fn dls(jac: &Matrix6xX<f64>, v: &Vector6<f64>, lambda: f64) -> DVector<f64> {
    let jjt = jac * jac.transpose() + nalgebra::Matrix6::identity() * (lambda * lambda);
    match jjt.cholesky() {
        Some(ch) => jac.transpose() * ch.solve(v),
        None => DVector::zeros(jac.ncols()),
    }
}

/// Pose error (target relative to current) as a 6-vector: translation and
/// rotation vector, base frame.
pub fn pose_error(current: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Iterative IK for the pose of a tool `t_flange_tool` at `target` (base frame),
/// from `q0`, clamping to [q_min, q_max]. Returns the solution and the final
/// position / orientation error (m, rad).
pub fn ik(
    chain: &Chain,
    t_flange_tool: &Isometry3<f64>,
    target: &Isometry3<f64>,
    q0: &[f64],
    q_min: &[f64],
    q_max: &[f64],
    iterations: usize,
) -> (Vec<f64>, f64, f64) {
    let mut q = q0.to_vec();
    let mut err = (f64::INFINITY, f64::INFINITY);
    for _ in 0..iterations {
        let t = chain.fk(&q) * t_flange_tool;
        let e = pose_error(&t, target);
        err = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
        if err.0 < 1e-7 && err.1 < 1e-6 {
            break;
        }
        let r = t.translation.vector - chain.fk(&q).translation.vector;
        let jac = crate::arm::shift_jacobian(&chain.jacobian(&q), &r);
        let dq = dls(&jac, &e, 0.02);
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = (*qi + dq[i]).clamp(q_min[i], q_max[i]);
        }
    }
    (q, err.0, err.1)
}

/// Pseudo-inverse solve of J^T w = tau for w (least squares), used to turn joint
/// torques into a wrench estimate.
pub fn wrench_from_torques(jac: &Matrix6xX<f64>, tau: &DVector<f64>) -> Vector6<f64> {
    // w = (J J^T + eps I)^-1 J tau
    let jjt = jac * jac.transpose() + nalgebra::Matrix6::identity() * 1e-9;
    let rhs = jac * tau;
    match jjt.cholesky() {
        Some(ch) => ch.solve(&rhs),
        None => Vector6::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::ArmModel;

    fn check_fd(model: ArmModel, q: &[f64]) {
        let chain = model.chain();
        let jac = chain.jacobian(q);
        let h = 1e-6;
        for i in 0..chain.dof() {
            let mut qp = q.to_vec();
            let mut qm = q.to_vec();
            qp[i] += h;
            qm[i] -= h;
            let tp = chain.fk(&qp);
            let tm = chain.fk(&qm);
            let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for k in 0..3 {
                assert!(
                    (dp[k] - jac[(k, i)]).abs() < 1e-6,
                    "{model:?} joint {i} lin {k}: fd {} vs J {}",
                    dp[k],
                    jac[(k, i)]
                );
                assert!(
                    (dr[k] - jac[(k + 3, i)]).abs() < 1e-6,
                    "{model:?} joint {i} ang {k}: fd {} vs J {}",
                    dr[k],
                    jac[(k + 3, i)]
                );
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences_for_all_arms() {
        check_fd(ArmModel::KukaIiwa14, &[0.1, 0.5, -0.3, -1.2, 0.4, 0.9, -0.2]);
        check_fd(ArmModel::Ur5, &[0.2, -1.3, 1.4, -1.6, -1.5, 0.3]);
        check_fd(ArmModel::DvrkPsm, &[0.2, -0.3, 0.12, 0.4, 0.3, -0.2]);
        check_fd(ArmModel::MitsubishiRv3sb, &[0.3, 0.2, 0.9, -0.4, 0.7, 0.5]);
    }

    #[test]
    fn rv3sb_fk_matches_its_link_lengths() {
        let chain = ArmModel::MitsubishiRv3sb.chain();
        // All joints at zero: the upper arm upright, the forearm level and the
        // flange along x: shoulder offset, forearm and flange along x; the
        // column, upper arm and elbow offset up.
        let t = chain.fk(&[0.0; 6]);
        let expected = Vector3::new(0.095 + 0.270 + 0.085, 0.0, 0.350 + 0.245 + 0.135);
        assert!((t.translation.vector - expected).norm() < 1e-9, "{:?}", t.translation.vector);
        assert!((t.rotation * Vector3::z() - Vector3::x()).norm() < 1e-9);
        // Home: the flange points straight down, in front of the base, with
        // the wrist away from its singularity (joint 5 at 45 deg).
        let home = ArmModel::MitsubishiRv3sb.home();
        let t = chain.fk(&home);
        assert!((t.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9, "{:?}", t.rotation * Vector3::z());
        assert!(t.translation.x > 0.3 && t.translation.y.abs() < 1e-9 && t.translation.z > 0.3, "{t:?}");
        assert!(home[4].abs() > 0.5);
    }

    #[test]
    fn kuka_fk_matches_known_geometry() {
        // Stretched upright: flange at the sum of the link lengths along z.
        let chain = ArmModel::KukaIiwa14.chain();
        let t = chain.fk(&[0.0; 7]);
        assert!((t.translation.vector - Vector3::new(0.0, 0.0, 0.36 + 0.42 + 0.40 + 0.126)).norm() < 1e-9);
        // Elbow (joint 4) bent by 90 deg moves the flange off the axis by the
        // forearm length 0.40 + 0.126.
        let t = chain.fk(&[0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0]);
        let r = (t.translation.x.powi(2) + t.translation.y.powi(2)).sqrt();
        assert!((r - 0.526).abs() < 1e-9, "r = {r}");
    }

    #[test]
    fn ik_reaches_a_reachable_pose_and_dls_moves_toward_twist() {
        let model = ArmModel::KukaIiwa14;
        let chain = model.chain();
        let lim = model.limits();
        let q0 = model.home();
        let start = chain.fk(&q0);
        let target = Isometry3::translation(0.03, -0.02, -0.05) * start;
        let (q, ep, er) = ik(&chain, &Isometry3::identity(), &target, &q0, &lim.q_min, &lim.q_max, 200);
        assert!(ep < 1e-5 && er < 1e-4, "ik error {ep} {er}");
        let got = chain.fk(&q);
        assert!((got.translation.vector - target.translation.vector).norm() < 1e-5);
        let v = Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0);
        let qd = dls(&chain.jacobian(&q0), &v, 1e-3);
        let achieved = chain.jacobian(&q0) * qd;
        assert!((achieved - v).norm() < 1e-4);
    }
}
