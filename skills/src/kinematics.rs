//! Where the probe is: encoder kinematics, and encoder kinematics fused with
//! the gravity an IMU in the probe measures (seed 003, "Inertial measurement
//! unit", eq. 2).
//!
//! `fuse_imu` publishes both poses every tick, `t_base_probe_raw` (forward
//! kinematics of the encoders, what the arm reports) and
//! `t_base_probe_fused`; the skills that map images into the base frame or
//! move the probe in its own frame choose one with their `kinematics`
//! parameter ([`ChosenPose`]).
//!
//! The fusion (eq. 2): the kinematic orientation predicts where gravity
//! should point in the probe frame; the IMU measures where it does point.
//! Their cross product is the rotation that carries the one onto the other;
//! seed 003 applies it in full in every step (K_p = 1/dt) and starts afresh
//! from the encoders each time (no recursion), which is what
//! [`fuse_orientation`] does with the exact rotation between the two
//! directions. Gravity says nothing about a rotation about the vertical, so
//! that part of the encoders' error stays. The corrected orientation is
//! then carried back along the chain: the tool's last joint (the flange) is
//! taken from the encoders, where the wrist's play and compliance have not
//! yet acted, and the probe hangs off it at its calibrated lever arm,
//! turned by the corrected orientation ([`fused_pose`]).
//!
//! The PSM's base frame is set up level (the dVRK's setup joints), so
//! gravity points along its -z axis, as seed 003 takes "the z-axis of the
//! global frame T_PSM" for the gravity reference.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use sonotree_engine::blackboard::Slot;
use sonotree_engine::skill::{Manifest, ParamSpec, Params, Part, Ports, Registry};
use sonotree_engine::value::{Value, ValueType};
use sonotree_engine::{Context, Declared, Skill, Status};

use crate::Rig;

pub const T_BASE_PROBE_FUSED: &str = "t_base_probe_fused";
pub const T_BASE_PROBE_RAW: &str = "t_base_probe_raw";
pub const T_TOOLBASE_TOOL_FUSED: &str = "t_toolbase_tool_fused";
pub const T_TOOLBASE_TOOL_RAW: &str = "t_toolbase_tool_raw";

/// Gravity's direction in the PSM base frame.
pub const GRAVITY_BASE: Vector3<f64> = Vector3::new(0.0, 0.0, -1.0);

/// The probe pose a skill works with, as a `#[part]` of its declaration:
/// the `kinematics` parameter (fused or raw) and the two poses `fuse_imu`
/// publishes, bound to the one it chose.
#[derive(Debug, Clone, Copy)]
pub struct ChosenPose(pub Slot);

impl Part for ChosenPose {
    fn params(manifest: Manifest) -> Manifest {
        manifest.param(
            ParamSpec::choice(
                "kinematics",
                &["fused", "raw"],
                "fused: encoder kinematics corrected by the IMU's gravity (fuse_imu, seed 003 eq. 2); raw: encoders only",
            )
            .default("fused"),
        )
    }

    fn ports(manifest: Manifest) -> Manifest {
        manifest.reads(T_BASE_PROBE_FUSED, ValueType::Pose, "From fuse_imu").reads(
            T_BASE_PROBE_RAW,
            ValueType::Pose,
            "From fuse_imu",
        )
    }

    fn build(params: &Params, ports: &Ports) -> Result<Self, String> {
        let raw = params.text("kinematics")? == "raw";
        ports.slot(if raw { T_BASE_PROBE_RAW } else { T_BASE_PROBE_FUSED }).map(ChosenPose)
    }
}

/// The pose in `slot`, if `fuse_imu` has published one.
pub fn pose(cx: &Context<Rig>, slot: Slot) -> Option<Isometry3<f64>> {
    match cx.bb.get(slot) {
        Some(Value::Pose(p)) => Some(*p),
        _ => None,
    }
}

/// Eq. 2 with the full update: the encoders' orientation `r_base_probe`
/// turned (in the probe frame) by the rotation that carries the measured
/// gravity direction onto the one the encoders predict, so that the result
/// predicts the measurement exactly. `None` for a zero gravity reading.
pub fn fuse_orientation(
    r_base_probe: &UnitQuaternion<f64>,
    gravity_probe: &Vector3<f64>,
) -> Option<UnitQuaternion<f64>> {
    let measured = gravity_probe.try_normalize(1e-9)?;
    let predicted = r_base_probe.inverse() * GRAVITY_BASE;
    // r_fused^-1 g_base = measured  <=>  delta^-1 predicted = measured.
    let delta = UnitQuaternion::rotation_between(&measured, &predicted)
        // Antiparallel (the probe upside down against the encoders): turn
        // half a circle about any axis across gravity.
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
    Some(r_base_probe * delta)
}

/// The probe pose with the fused orientation, carried back to the flange:
/// the flange position from the encoders, the probe at its mounting lever
/// arm under the fused orientation.
pub fn fused_pose(
    t_base_flange: &Isometry3<f64>,
    t_flange_probe: &Isometry3<f64>,
    gravity_probe: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let raw = t_base_flange * t_flange_probe;
    let r = fuse_orientation(&raw.rotation, gravity_probe)?;
    // The probe's rotation relative to the flange is fixed; so is the lever
    // arm in the flange frame: turn it with the flange's corrected rotation.
    let r_flange = r * t_flange_probe.rotation.inverse();
    let p = t_base_flange.translation.vector + r_flange * t_flange_probe.translation.vector;
    Some(Isometry3::from_parts(Translation3::from(p), r))
}

/// Seed 004 eq. 1-7: the tool's orientation corrected by gravity (eq. 1-3,
/// as [`fuse_orientation`]), then carried back into the last three joints
/// only: the wrist angles that turn the encoders' orientation into the
/// fused one (eq. 4-5, here through the wrist's columns of the encoder
/// Jacobian instead of Euler angles of a chain the driver does not expose),
/// and the forward kinematics with those angles (eq. 6-7, to first order:
/// the correction is a few degrees). The first three joints (the fulcrum's
/// two angles and the insertion) stay as the encoders read them. `None`
/// for a zero gravity reading or a wrist whose axes are degenerate.
pub fn fused_pose_last_three(
    t_base_flange: &Isometry3<f64>,
    jacobian: &nalgebra::Matrix6xX<f64>,
    t_flange_tool: &Isometry3<f64>,
    gravity_tool: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let raw = t_base_flange * t_flange_tool;
    let fused = fuse_orientation(&raw.rotation, gravity_tool)?;
    let n = jacobian.ncols();
    if n < 3 {
        return None;
    }
    let turn = (fused * raw.rotation.inverse()).scaled_axis();
    let wrist = jacobian.fixed_view::<3, 3>(3, n - 3).into_owned();
    let dq = wrist.lu().solve(&turn)?;
    let flange = flange_with_play(t_base_flange, jacobian, [dq[0], dq[1], dq[2]]);
    let p = flange * Point3::from(t_flange_tool.translation.vector);
    Some(Isometry3::from_parts(Translation3::from(p.coords), fused))
}

pub fn register(r: &mut Registry<Rig>) -> Result<(), String> {
    r.add::<FuseToolImu>()?;
    r.add::<FuseImu>()
}

/// The wrist's play as a dead band (the standard backlash model): a joint's
/// link follows its motor only once the motor has taken up the play, so
/// the link lags the encoder by up to half the band, on the side it last
/// came from. Seed 003 names the skips this causes and proposes modelling
/// the backlash as future work (after Chrysilla et al. 2019); with its
/// play known from the instrument's calibration, the lag is tracked here
/// from the encoders alone. Gravity then corrects what the model misses.
#[derive(Debug, Clone)]
pub struct WristPlay {
    band_rad: f64,
    /// The estimated link angles of the last three joints.
    link: Option<[f64; 3]>,
}

impl WristPlay {
    pub fn new(band_rad: f64) -> Self {
        WristPlay { band_rad: band_rad.max(0.0), link: None }
    }

    /// The links' offset from the encoders (link - encoder) of the last
    /// three joints, after the encoders `q`. The first reading takes the
    /// links as where the encoders are (their side of the band unknown).
    pub fn update(&mut self, q: &[f64]) -> [f64; 3] {
        let n = q.len();
        if n < 3 {
            return [0.0; 3];
        }
        let enc = [q[n - 3], q[n - 2], q[n - 1]];
        let half = self.band_rad / 2.0;
        let link = self.link.get_or_insert(enc);
        for k in 0..3 {
            link[k] = link[k].clamp(enc[k] - half, enc[k] + half);
        }
        [link[0] - enc[0], link[1] - enc[1], link[2] - enc[2]]
    }
}

/// The flange pose with the last three joints turned by `dq` (rad), to
/// first order through the encoder Jacobian (6 x n, base frame, linear rows
/// first, about the flange): the play is a few degrees, so the second-order
/// error is a few hundredths of a degree.
pub fn flange_with_play(
    t_base_flange: &Isometry3<f64>,
    jacobian: &nalgebra::Matrix6xX<f64>,
    dq: [f64; 3],
) -> Isometry3<f64> {
    let n = jacobian.ncols();
    if n < 3 {
        return *t_base_flange;
    }
    let (mut dp, mut dw) = (Vector3::zeros(), Vector3::zeros());
    for (k, d) in dq.iter().enumerate() {
        let c = jacobian.column(n - 3 + k);
        dp += Vector3::new(c[0], c[1], c[2]) * *d;
        dw += Vector3::new(c[3], c[4], c[5]) * *d;
    }
    Isometry3::from_parts(
        Translation3::from(t_base_flange.translation.vector + dp),
        UnitQuaternion::from_scaled_axis(dw) * t_base_flange.rotation,
    )
}

/// Publish the probe pose from the encoders and from the encoders fused with the IMU's gravity (seed 003 eq. 2), every tick
#[derive(Declared)]
#[skill(name = "fuse_imu", needs = "arm", needs = "imu")]
struct FuseImu {
    /// Play of each of the last three joints (the instrument's roll, pitch and yaw), from its calibration; 0 deg: seed 003's fusion, which ignores it
    #[param(unit = ANGLE, default = "0 deg", range("0 deg", "20 deg"))]
    wrist_backlash: f64,
    /// Probe pose, base frame, orientation corrected by gravity
    #[write(name = T_BASE_PROBE_FUSED, ty = ValueType::Pose)]
    fused: Slot,
    /// Probe pose, base frame, from the encoders
    #[write(name = T_BASE_PROBE_RAW, ty = ValueType::Pose)]
    raw: Slot,
    /// The play model of `wrist_backlash`, from the first tick that uses it.
    play: Option<WristPlay>,
}

impl FuseImu {
    fn poses(&mut self, cx: &mut Context<Rig>) -> Result<(Isometry3<f64>, Isometry3<f64>), String> {
        let arm = cx.world.drivers.arm().ok_or("no arm")?;
        let t_base_flange = arm.t_base_flange().map_err(|e| format!("cannot read the arm: {e}"))?;
        let t_flange_probe = arm.t_flange_probe();
        let modelled = if self.wrist_backlash > 0.0 {
            let q = arm.joint_positions().map_err(|e| format!("cannot read the arm: {e}"))?.q;
            let jacobian = arm.jacobian().map_err(|e| format!("cannot read the arm: {e}"))?;
            let play = self.play.get_or_insert_with(|| WristPlay::new(self.wrist_backlash));
            flange_with_play(&t_base_flange, &jacobian, play.update(&q))
        } else {
            t_base_flange
        };
        let imu = cx.world.drivers.imu().ok_or("no IMU")?;
        let g = imu.reading().map_err(|e| format!("cannot read the IMU: {e}"))?.gravity_probe;
        let fused = fused_pose(&modelled, &t_flange_probe, &g).ok_or("the IMU reads no gravity")?;
        Ok((t_base_flange * t_flange_probe, fused))
    }
}

impl Skill<Rig> for FuseImu {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match self.poses(cx) {
            Ok((raw, fused)) => {
                // Both declared as poses: cannot be refused.
                let _ = cx.bb.set(self.raw, Value::Pose(raw));
                let _ = cx.bb.set(self.fused, Value::Pose(fused));
                Status::Running
            }
            Err(e) => {
                cx.log(format!("fuse_imu: {e}"));
                Status::Failure
            }
        }
    }
}

/// Publish the tool's pose in its arm's base from the encoders and fused with the tool IMU's gravity in the last three joints (seed 004 eq. 1-7), every tick
#[derive(Declared)]
#[skill(name = "fuse_tool_imu", needs = "tool_arm", needs = "tool_imu")]
struct FuseToolImu {
    /// Tool tip pose, tool arm's base frame, wrist corrected by gravity
    #[write(name = T_TOOLBASE_TOOL_FUSED, ty = ValueType::Pose)]
    fused: Slot,
    /// Tool tip pose, tool arm's base frame, from the encoders
    #[write(name = T_TOOLBASE_TOOL_RAW, ty = ValueType::Pose)]
    raw: Slot,
}

impl FuseToolImu {
    fn poses(cx: &mut Context<Rig>) -> Result<(Isometry3<f64>, Isometry3<f64>), String> {
        let arm = cx.world.drivers.tool_arm().ok_or("no tool arm")?;
        let read = |e: sonotree_drivers::DriverError| format!("cannot read the tool arm: {e}");
        let t_base_flange = arm.t_base_flange().map_err(read)?;
        let jacobian = arm.jacobian().map_err(read)?;
        let t_flange_tool = arm.t_flange_probe();
        let imu = cx.world.drivers.tool_imu().ok_or("no tool IMU")?;
        let g = imu.reading().map_err(|e| format!("cannot read the tool IMU: {e}"))?.gravity_probe;
        let fused = fused_pose_last_three(&t_base_flange, &jacobian, &t_flange_tool, &g)
            .ok_or("the tool IMU reads no gravity, or the wrist is singular")?;
        Ok((t_base_flange * t_flange_tool, fused))
    }
}

impl Skill<Rig> for FuseToolImu {
    fn tick(&mut self, cx: &mut Context<Rig>) -> Status {
        match Self::poses(cx) {
            Ok((raw, fused)) => {
                // Both declared as poses: cannot be refused.
                let _ = cx.bb.set(self.raw, Value::Pose(raw));
                let _ = cx.bb.set(self.fused, Value::Pose(fused));
                Status::Running
            }
            Err(e) => {
                cx.log(format!("fuse_tool_imu: {e}"));
                Status::Failure
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_recovers_the_tilt_and_keeps_the_heading() {
        // The true probe: beam down, tilted 4 deg about x and 3 deg about y,
        // headed 30 deg about the vertical.
        let truth = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI + 0.07)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.05);
        let g_probe = truth.inverse() * GRAVITY_BASE * 9.81;
        // The encoders err by 5 deg of wrist tilt and 2 deg about the vertical.
        let raw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.035)
            * truth
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.087);
        let fused = fuse_orientation(&raw, &g_probe).unwrap();
        // Gravity is predicted exactly...
        assert!((fused.inverse() * GRAVITY_BASE - g_probe.normalize()).norm() < 1e-12);
        // ... the tilt error is gone, and what stays is a rotation about the
        // vertical, which gravity cannot see: the 2 deg of heading, turned
        // a little by the wrist error it came with.
        let left = fused * truth.inverse();
        assert!(left.axis().unwrap().z.abs() > 1.0 - 1e-9);
        assert!(left.angle() < 0.05, "left {} rad", left.angle());
        assert!((raw * truth.inverse()).angle() > 0.09);
        assert!(fuse_orientation(&raw, &Vector3::zeros()).is_none());
    }

    #[test]
    fn seed_004_fusion_corrects_the_wrist_and_keeps_the_first_three_joints() {
        // A spherical wrist at the flange (roll z, pitch y, yaw x, as the
        // PSM's last three joints), 14 cm into the patient, the tool tip 20 mm
        // out along the tool axis, pointing about down.
        let wrist = |q: [f64; 3]| {
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[0])
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), q[1])
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), q[2])
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        };
        let at = |q: [f64; 3]| Isometry3::from_parts(Translation3::new(0.02, -0.01, -0.14), wrist(q));
        let jacobian = |q: [f64; 3]| {
            // Angular columns: each joint's axis where the joints before it put it.
            let r1 = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[0]);
            let r2 = r1 * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), q[1]);
            let axes = [Vector3::z(), r1 * Vector3::y(), r2 * Vector3::x()];
            let mut j = nalgebra::Matrix6xX::zeros(3);
            for (k, a) in axes.iter().enumerate() {
                j[(3, k)] = a.x;
                j[(4, k)] = a.y;
                j[(5, k)] = a.z;
            }
            j
        };
        let t_flange_tool = Isometry3::translation(0.0, 0.0, 0.02);
        let q_enc = [0.3, 0.2, -0.15];
        // The wrist's play and compliance: the links are off the encoders.
        let q_true = [q_enc[0] + 0.05, q_enc[1] - 0.06, q_enc[2] + 0.04];
        let truth = at(q_true) * t_flange_tool;
        let raw = at(q_enc) * t_flange_tool;
        let gravity = truth.rotation.inverse() * GRAVITY_BASE * 9.81;
        let fused = fused_pose_last_three(&at(q_enc), &jacobian(q_enc), &t_flange_tool, &gravity).unwrap();
        let position = |t: &Isometry3<f64>| (t.translation.vector - truth.translation.vector).norm();
        // Gravity is predicted exactly; what stays is a turn about the vertical.
        assert!((fused.rotation.inverse() * GRAVITY_BASE - gravity.normalize()).norm() < 1e-9);
        let left = fused.rotation * truth.rotation.inverse();
        assert!(left.angle() < 1e-9 || left.axis().unwrap().z.abs() > 0.999, "{left:?}");
        // The tip's position error shrinks: what remains is the heading
        // gravity cannot see, turning the 20 mm lever, and the first order.
        assert!(position(&raw) > 1e-3, "raw {} mm", position(&raw) * 1e3);
        assert!(
            position(&fused) < 0.4 * position(&raw),
            "fused {} mm, raw {} mm",
            position(&fused) * 1e3,
            position(&raw) * 1e3
        );
        // The first three joints are not touched: the flange stays.
        assert!(
            (fused * t_flange_tool.inverse()).translation.vector.metric_distance(&at(q_enc).translation.vector) < 1e-12
        );
    }

    #[test]
    fn the_play_model_lags_the_encoders_by_half_the_band_after_a_reversal() {
        let band = 4f64.to_radians();
        let mut play = WristPlay::new(band);
        let q = |w: f64| [0.1, 0.2, 0.05, 0.3, w, -0.2];
        // The first reading: no lag known.
        assert_eq!(play.update(&q(0.0)), [0.0; 3]);
        // Turning the pitch up by 10 deg: the link trails half the band behind.
        let d = play.update(&q(10f64.to_radians()));
        assert!((d[1] + band / 2.0).abs() < 1e-12 && d[0] == 0.0 && d[2] == 0.0, "{d:?}");
        // Back by 3 deg (less than the band): the link stays where it was.
        let d = play.update(&q(7f64.to_radians()));
        assert!((d[1] - 1f64.to_radians()).abs() < 1e-12, "{d:?}");
        // Further back: it trails on the other side.
        let d = play.update(&q(0.0));
        assert!((d[1] - band / 2.0).abs() < 1e-12, "{d:?}");
        // No play: the encoders are the links.
        assert_eq!(WristPlay::new(0.0).update(&q(0.3)), [0.0; 3]);
    }

    #[test]
    fn the_play_turns_the_flange_about_the_joint_axes() {
        // One revolute joint about base z at the origin, the flange 0.1 m out along x.
        let mut j = nalgebra::Matrix6xX::zeros(3);
        j[(5, 2)] = 1.0;
        j[(1, 2)] = 0.1;
        let flange = Isometry3::translation(0.1, 0.0, 0.0);
        let turned = flange_with_play(&flange, &j, [0.0, 0.0, 0.01]);
        assert!((turned.rotation.angle() - 0.01).abs() < 1e-12);
        assert!((turned.translation.vector - Vector3::new(0.1, 0.001, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn the_lever_arm_turns_about_the_flange() {
        let t_flange_probe = Isometry3::translation(0.0, 0.02, 0.015);
        let t_base_flange = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.2),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        // Gravity as the encoders predict it: the pose does not change.
        let g = (t_base_flange.rotation.inverse() * GRAVITY_BASE) * 9.81;
        let same = fused_pose(&t_base_flange, &t_flange_probe, &g).unwrap();
        assert!(((t_base_flange * t_flange_probe).translation.vector - same.translation.vector).norm() < 1e-12);
        // The probe really tilted by 0.1 rad about its x: the lever arm
        // (25 mm) swings with it, the flange stays.
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.1);
        let g_tilted = (tilt.inverse() * t_base_flange.rotation.inverse()) * GRAVITY_BASE * 9.81;
        let moved = fused_pose(&t_base_flange, &t_flange_probe, &g_tilted).unwrap();
        let arm_before = same.translation.vector - t_base_flange.translation.vector;
        let arm_after = moved.translation.vector - t_base_flange.translation.vector;
        assert!((arm_before.norm() - arm_after.norm()).abs() < 1e-12);
        assert!((arm_before.angle(&arm_after) - 0.1).abs() < 1e-9);
    }
}
