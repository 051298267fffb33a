//! Record and replay of driver traffic, independent of any file format.
//!
//! [`RecordingDrivers`] wraps a rig and logs every reading it handed out
//! (errors included) and every command with its result, tagged with the tick
//! (the number of [`Drivers::step`] calls so far). [`ReplayDrivers`] serves a
//! log back in the same order; a call that differs from the recorded sequence
//! is a [`Divergence`] and gets a [`DriverError`], never a panic. A run whose
//! tree only sees the world through the driver traits therefore makes the same
//! decisions on replay as it did live.
//!
//! Frames are logged by `Arc` (no pixel copy); their serialized form carries
//! only size and stamp, so a file format stores the pixels once per frame on
//! its own image channel and hands them back with [`ReplayDrivers::attach_image`].
//!
//! Every device of [`Drivers`] is recorded, seed 004's tool rig included
//! (since issue 16): the tool arm's calls are [`Call`]s of their own
//! (`Tool*`, the [`Arm`] methods on the second arm, never confused with the
//! probe arm's), as are the tool IMU's, the ESU's and the landmark frame's;
//! their constant properties (the tool arm's dof, limits and tool mounting,
//! the tool IMU's and ESU's rates, the landmark frame's design) are in the
//! [`RigDescription`]. The additions are backward compatible: a recording
//! made before them has none of these calls and no tool rig in its
//! description, and still reads and replays; one of a rig with a tool rig
//! but no description of it ([`RigDescription::unrecorded`]) was made
//! before the tool rig was recorded.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix6xX, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use sonotree_engine::value::Image;

use crate::{
    Arm, ArmLimits, DriverError, Drivers, Esu, EsuReading, ForceSensor, Frame, Fsr, FsrReading, ImageGeometry, Imu,
    ImuReading, JointReading, LandmarkFrame, Probe, Stamp, SurfaceCamera, SurfaceScan, Twist, Wrench, WrenchReading,
};

/// Floats in records. JSON has no NaN or infinity (serde_json writes null,
/// which does not read back as a number), so non-finite values are written
/// as the strings "NaN", "inf" and "-inf" and read back from them; finite
/// values stay plain numbers.
pub mod floats {
    use serde::de::{self, Deserializer, Visitor};
    use serde::ser::Serializer;
    use serde::{Deserialize, Serialize};

    /// One float, serialized as above.
    #[derive(Debug, Clone, Copy)]
    pub struct F(pub f64);

    impl Serialize for F {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            match self.0 {
                v if v.is_finite() => s.serialize_f64(v),
                v if v.is_nan() => s.serialize_str("NaN"),
                v if v > 0.0 => s.serialize_str("inf"),
                _ => s.serialize_str("-inf"),
            }
        }
    }

    impl<'de> Deserialize<'de> for F {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<F, D::Error> {
            struct V;
            impl Visitor<'_> for V {
                type Value = F;
                fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                    f.write_str("a number, \"NaN\", \"inf\" or \"-inf\"")
                }
                fn visit_f64<E: de::Error>(self, v: f64) -> Result<F, E> {
                    Ok(F(v))
                }
                fn visit_i64<E: de::Error>(self, v: i64) -> Result<F, E> {
                    Ok(F(v as f64))
                }
                fn visit_u64<E: de::Error>(self, v: u64) -> Result<F, E> {
                    Ok(F(v as f64))
                }
                fn visit_str<E: de::Error>(self, v: &str) -> Result<F, E> {
                    match v {
                        "NaN" => Ok(F(f64::NAN)),
                        "inf" => Ok(F(f64::INFINITY)),
                        "-inf" => Ok(F(f64::NEG_INFINITY)),
                        _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
                    }
                }
            }
            d.deserialize_any(V)
        }
    }

    /// Equal as recorded: NaN matches NaN (a replayed NaN command is the recorded one).
    pub fn same(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
    }

    /// `#[serde(with = "floats::scalar")]` for an `f64`.
    pub mod scalar {
        use super::*;
        pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
            F(*v).serialize(s)
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
            F::deserialize(d).map(|f| f.0)
        }
    }

    /// `#[serde(with = "floats::vec")]` for a `Vec<f64>`.
    pub mod vec {
        use super::*;
        pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter().map(|x| F(*x)))
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
            Ok(Vec::<F>::deserialize(d)?.into_iter().map(|f| f.0).collect())
        }
    }

    /// `#[serde(with = "floats::array")]` for an `[f64; N]`.
    pub mod array {
        use super::*;
        pub fn serialize<S: Serializer, const N: usize>(v: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter().map(|x| F(*x)))
        }
        pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
            let v = super::vec::deserialize(d)?;
            let n = v.len();
            v.try_into().map_err(|_| de::Error::invalid_length(n, &format!("{N} numbers").as_str()))
        }
    }
}

/// A stamp in integer nanoseconds, as file formats keep time.
pub fn stamp_ns(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

/// A pose as translation and unit quaternion; converts to and from
/// `Isometry3` bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    #[serde(with = "floats::array")]
    pub translation_m: [f64; 3],
    /// Unit quaternion, (x, y, z, w).
    #[serde(with = "floats::array")]
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    pub fn from_isometry(t: &Isometry3<f64>) -> Pose {
        let v = &t.translation.vector;
        let q = t.rotation.quaternion();
        Pose { translation_m: [v.x, v.y, v.z], rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }

    /// The isometry; the quaternion is taken as recorded (it was unit when recorded).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation_m;
        let [qx, qy, qz, qw] = self.rotation_xyzw;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::new_unchecked(Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

/// A reading's stamp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StampRec {
    #[serde(with = "floats::scalar")]
    pub t_s: f64,
    pub seq: u64,
}

impl From<Stamp> for StampRec {
    fn from(s: Stamp) -> Self {
        StampRec { t_s: s.t_s, seq: s.seq }
    }
}

impl From<StampRec> for Stamp {
    fn from(s: StampRec) -> Self {
        Stamp { t_s: s.t_s, seq: s.seq }
    }
}

/// A driver call as the tree made it: the method and, for commands, its arguments.
///
/// The calls from `ToolJointPositions` on are seed 004's tool rig's (added
/// by issue 16; older recordings have none): `Tool*` is the [`Arm`] method
/// of the same name on the tool arm (whose "probe" frame is the tool tip,
/// in the tool arm's own base frame) and `ToolImuReading` the tool IMU's
/// reading, so that the second arm's calls never match the first's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Call {
    JointPositions,
    TBaseFlange,
    TBaseProbe,
    Jacobian,
    ProbeJacobian,
    ExternalWrench,
    MoveToPose {
        t_base_probe: Pose,
    },
    ServoTwist {
        #[serde(with = "floats::array")]
        linear_m_s: [f64; 3],
        #[serde(with = "floats::array")]
        angular_rad_s: [f64; 3],
    },
    ServoJointVelocities {
        #[serde(with = "floats::vec")]
        qd: Vec<f64>,
    },
    Hold,
    LatestBmode,
    /// The newest B-mode frame's stamp alone (liveness checks).
    LatestBmodeStamp,
    LatestDoppler,
    LatestXplane,
    Wrench,
    FsrForce,
    ImuReading,
    SurfaceCapture,
    ToolJointPositions,
    ToolTBaseFlange,
    ToolTBaseProbe,
    ToolJacobian,
    ToolProbeJacobian,
    ToolExternalWrench,
    ToolMoveToPose {
        t_base_probe: Pose,
    },
    ToolServoTwist {
        #[serde(with = "floats::array")]
        linear_m_s: [f64; 3],
        #[serde(with = "floats::array")]
        angular_rad_s: [f64; 3],
    },
    ToolServoJointVelocities {
        #[serde(with = "floats::vec")]
        qd: Vec<f64>,
    },
    ToolHold,
    ToolImuReading,
    EsuReading,
    EsuSetOutput {
        on: bool,
    },
    /// [`LandmarkFrame::touch`]: the tip of `arm` (0: probe arm, 1: tool arm) on landmark `index`.
    LandmarkTouch {
        arm: usize,
        index: usize,
    },
}

impl Call {
    /// The same call as recorded: `==`, except that NaN arguments match NaN.
    pub fn same_as(&self, other: &Call) -> bool {
        use floats::same;
        match (self, other) {
            (Call::MoveToPose { t_base_probe: a }, Call::MoveToPose { t_base_probe: b })
            | (Call::ToolMoveToPose { t_base_probe: a }, Call::ToolMoveToPose { t_base_probe: b }) => {
                same(&a.translation_m, &b.translation_m) && same(&a.rotation_xyzw, &b.rotation_xyzw)
            }
            (
                Call::ServoTwist { linear_m_s: la, angular_rad_s: wa },
                Call::ServoTwist { linear_m_s: lb, angular_rad_s: wb },
            )
            | (
                Call::ToolServoTwist { linear_m_s: la, angular_rad_s: wa },
                Call::ToolServoTwist { linear_m_s: lb, angular_rad_s: wb },
            ) => same(la, lb) && same(wa, wb),
            (Call::ServoJointVelocities { qd: a }, Call::ServoJointVelocities { qd: b })
            | (Call::ToolServoJointVelocities { qd: a }, Call::ToolServoJointVelocities { qd: b }) => same(a, b),
            _ => self == other,
        }
    }

    /// Commands change the world; the rest are readings.
    pub fn is_command(&self) -> bool {
        matches!(
            self,
            Call::MoveToPose { .. }
                | Call::ServoTwist { .. }
                | Call::ServoJointVelocities { .. }
                | Call::Hold
                | Call::ToolMoveToPose { .. }
                | Call::ToolServoTwist { .. }
                | Call::ToolServoJointVelocities { .. }
                | Call::ToolHold
                | Call::EsuSetOutput { .. }
        )
    }

    /// The device the call addresses (a name of [`crate::capability`]).
    pub fn device(&self) -> &'static str {
        match self {
            Call::LatestBmode | Call::LatestBmodeStamp | Call::LatestDoppler | Call::LatestXplane => "probe",
            Call::Wrench => "force",
            Call::FsrForce => "fsr",
            Call::ImuReading => "imu",
            Call::SurfaceCapture => "camera",
            Call::JointPositions
            | Call::TBaseFlange
            | Call::TBaseProbe
            | Call::Jacobian
            | Call::ProbeJacobian
            | Call::ExternalWrench
            | Call::MoveToPose { .. }
            | Call::ServoTwist { .. }
            | Call::ServoJointVelocities { .. }
            | Call::Hold => "arm",
            Call::ToolJointPositions
            | Call::ToolTBaseFlange
            | Call::ToolTBaseProbe
            | Call::ToolJacobian
            | Call::ToolProbeJacobian
            | Call::ToolExternalWrench
            | Call::ToolMoveToPose { .. }
            | Call::ToolServoTwist { .. }
            | Call::ToolServoJointVelocities { .. }
            | Call::ToolHold => "tool_arm",
            Call::ToolImuReading => "tool_imu",
            Call::EsuReading | Call::EsuSetOutput { .. } => "esu",
            Call::LandmarkTouch { .. } => "landmarks",
        }
    }

    /// The same call addressed to the tool arm (and the tool IMU): a probe
    /// arm call becomes its `Tool*` twin, an IMU reading the tool IMU's;
    /// every other call is returned as it is.
    pub fn on_tool_arm(self) -> Call {
        match self {
            Call::JointPositions => Call::ToolJointPositions,
            Call::TBaseFlange => Call::ToolTBaseFlange,
            Call::TBaseProbe => Call::ToolTBaseProbe,
            Call::Jacobian => Call::ToolJacobian,
            Call::ProbeJacobian => Call::ToolProbeJacobian,
            Call::ExternalWrench => Call::ToolExternalWrench,
            Call::MoveToPose { t_base_probe } => Call::ToolMoveToPose { t_base_probe },
            Call::ServoTwist { linear_m_s, angular_rad_s } => Call::ToolServoTwist { linear_m_s, angular_rad_s },
            Call::ServoJointVelocities { qd } => Call::ToolServoJointVelocities { qd },
            Call::Hold => Call::ToolHold,
            Call::ImuReading => Call::ToolImuReading,
            other => other,
        }
    }
}

/// Which arm (and which IMU) a [`Tap`] or [`ReplayDrivers`] is handed out
/// as: set by the [`Drivers`] accessor that hands it out (`arm()` / `imu()`
/// or `tool_arm()` / `tool_imu()`), fixed while the borrow it returns lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum Side {
    #[default]
    Probe,
    Tool,
}

impl Side {
    /// `call`, a probe arm or IMU call, as addressed to this side.
    fn of(self, call: Call) -> Call {
        match self {
            Side::Probe => call,
            Side::Tool => call.on_tool_arm(),
        }
    }

    /// The arm's device name.
    fn arm(self) -> &'static str {
        match self {
            Side::Probe => crate::capability::ARM,
            Side::Tool => crate::capability::TOOL_ARM,
        }
    }

    /// The IMU's device name.
    fn imu(self) -> &'static str {
        match self {
            Side::Probe => crate::capability::IMU,
            Side::Tool => crate::capability::TOOL_IMU,
        }
    }
}

/// A [`DriverError`] with owned strings, so that it can be read back from a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "error", rename_all = "snake_case")]
pub enum RecordedError {
    Silent {
        device: String,
        #[serde(with = "floats::scalar")]
        last_s: f64,
        #[serde(with = "floats::scalar")]
        silent_for_s: f64,
    },
    NonFinite {
        device: String,
        what: String,
    },
    LimitViolation {
        device: String,
        joint: Option<usize>,
        detail: String,
    },
    Unreachable {
        device: String,
        detail: String,
    },
    InvalidCommand {
        device: String,
        detail: String,
    },
    NotAvailable {
        device: String,
        what: String,
    },
    Garbled {
        device: String,
        rejected: u32,
        reason: String,
    },
}

impl From<&DriverError> for RecordedError {
    fn from(e: &DriverError) -> Self {
        match e.clone() {
            DriverError::Silent { device, last_s, silent_for_s } => {
                RecordedError::Silent { device: device.into(), last_s, silent_for_s }
            }
            DriverError::NonFinite { device, what } => {
                RecordedError::NonFinite { device: device.into(), what: what.into() }
            }
            DriverError::LimitViolation { device, joint, detail } => {
                RecordedError::LimitViolation { device: device.into(), joint, detail }
            }
            DriverError::Unreachable { device, detail } => RecordedError::Unreachable { device: device.into(), detail },
            DriverError::InvalidCommand { device, detail } => {
                RecordedError::InvalidCommand { device: device.into(), detail }
            }
            DriverError::NotAvailable { device, what } => {
                RecordedError::NotAvailable { device: device.into(), what: what.into() }
            }
            DriverError::Garbled { device, rejected, reason } => {
                RecordedError::Garbled { device: device.into(), rejected, reason }
            }
        }
    }
}

impl From<&RecordedError> for DriverError {
    fn from(e: &RecordedError) -> Self {
        match e.clone() {
            RecordedError::Silent { device, last_s, silent_for_s } => {
                DriverError::Silent { device: intern(&device), last_s, silent_for_s }
            }
            RecordedError::NonFinite { device, what } => {
                DriverError::NonFinite { device: intern(&device), what: intern(&what) }
            }
            RecordedError::LimitViolation { device, joint, detail } => {
                DriverError::LimitViolation { device: intern(&device), joint, detail }
            }
            RecordedError::Unreachable { device, detail } => {
                DriverError::Unreachable { device: intern(&device), detail }
            }
            RecordedError::InvalidCommand { device, detail } => {
                DriverError::InvalidCommand { device: intern(&device), detail }
            }
            RecordedError::NotAvailable { device, what } => {
                DriverError::NotAvailable { device: intern(&device), what: intern(&what) }
            }
            RecordedError::Garbled { device, rejected, reason } => {
                DriverError::Garbled { device: intern(&device), rejected, reason }
            }
        }
    }
}

/// `DriverError` names devices and quantities by `&'static str`; strings read
/// back from a file (or another process) are leaked once per distinct text
/// (a handful per rig).
pub fn intern(s: &str) -> &'static str {
    const KNOWN: [&str; 10] =
        ["arm", "probe", "force", "fsr", "imu", "camera", "tool_arm", "tool_imu", "esu", "landmarks"];
    if let Some(k) = KNOWN.iter().find(|k| **k == s) {
        return k;
    }
    static TABLE: Mutex<Vec<&'static str>> = Mutex::new(Vec::new());
    let mut table = TABLE.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(k) = table.iter().find(|k| **k == s) {
        return k;
    }
    let leaked: &'static str = Box::leak(s.to_owned().into_boxed_str());
    table.push(leaked);
    leaked
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointsRec {
    pub stamp: StampRec,
    #[serde(with = "floats::vec")]
    pub q: Vec<f64>,
}

/// A 6 x n matrix, column-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatrixRec {
    pub ncols: usize,
    #[serde(with = "floats::vec")]
    pub column_major: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WrenchRec {
    pub stamp: StampRec,
    #[serde(with = "floats::array")]
    pub force_n: [f64; 3],
    #[serde(with = "floats::array")]
    pub torque_nm: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FsrRec {
    pub stamp: StampRec,
    #[serde(with = "floats::scalar")]
    pub force_n: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuRec {
    pub stamp: StampRec,
    #[serde(with = "floats::array")]
    pub gravity_probe_m_s2: [f64; 3],
    #[serde(with = "floats::array")]
    pub angular_rate_probe_rad_s: [f64; 3],
}

/// An ESU reading (seed 004's electrosurgical unit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EsuRec {
    pub stamp: StampRec,
    #[serde(with = "floats::scalar")]
    pub voltage_v: f64,
    #[serde(with = "floats::scalar")]
    pub current_a: f64,
    #[serde(with = "floats::scalar")]
    pub power_set_w: f64,
    pub active: bool,
}

impl From<&EsuReading> for EsuRec {
    fn from(r: &EsuReading) -> Self {
        EsuRec {
            stamp: r.stamp.into(),
            voltage_v: r.voltage_v,
            current_a: r.current_a,
            power_set_w: r.power_set_w,
            active: r.active,
        }
    }
}

impl From<EsuRec> for EsuReading {
    fn from(r: EsuRec) -> Self {
        EsuReading {
            stamp: r.stamp.into(),
            voltage_v: r.voltage_v,
            current_a: r.current_a,
            power_set_w: r.power_set_w,
            active: r.active,
        }
    }
}

/// A point, m (a landmark touch: the tip in that arm's base frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointRec {
    #[serde(with = "floats::array")]
    pub position_m: [f64; 3],
}

/// A surface point cloud (stereo camera), base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurfaceRec {
    pub stamp: StampRec,
    /// x, y, z of each point in turn, m.
    #[serde(with = "floats::vec")]
    pub points_m: Vec<f64>,
    #[serde(with = "floats::array")]
    pub view: [f64; 3],
}

/// A frame: its stamp and size; the pixels travel by `Arc` in memory and are
/// not serialized (a file stores them once per frame on an image channel).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRec {
    pub stamp: StampRec,
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    #[serde(with = "floats::array")]
    pub spacing_m: [f64; 2],
    #[serde(skip)]
    pub image: Option<Arc<Image>>,
}

impl From<&Frame> for FrameRec {
    fn from(f: &Frame) -> Self {
        FrameRec {
            stamp: f.stamp.into(),
            width: f.image.width,
            height: f.image.height,
            channels: f.image.channels,
            spacing_m: f.image.spacing_m,
            image: Some(f.image.clone()),
        }
    }
}

/// What a call returned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reply {
    Done(Result<(), RecordedError>),
    Joints(Result<JointsRec, RecordedError>),
    Pose(Result<Pose, RecordedError>),
    Matrix(Result<MatrixRec, RecordedError>),
    Wrench(Result<WrenchRec, RecordedError>),
    Frame(Result<FrameRec, RecordedError>),
    Stamp(Result<StampRec, RecordedError>),
    Xplane(Result<[FrameRec; 2], RecordedError>),
    Fsr(Result<FsrRec, RecordedError>),
    Imu(Result<ImuRec, RecordedError>),
    Surface(Result<SurfaceRec, RecordedError>),
    /// Since issue 16: the ESU's readings and the landmark touches.
    Esu(Result<EsuRec, RecordedError>),
    Point(Result<PointRec, RecordedError>),
}

impl Reply {
    /// The error, when the call failed.
    pub fn error(&self) -> Option<&RecordedError> {
        match self {
            Reply::Done(r) => r.as_ref().err(),
            Reply::Joints(r) => r.as_ref().err(),
            Reply::Pose(r) => r.as_ref().err(),
            Reply::Matrix(r) => r.as_ref().err(),
            Reply::Wrench(r) => r.as_ref().err(),
            Reply::Frame(r) => r.as_ref().err(),
            Reply::Stamp(r) => r.as_ref().err(),
            Reply::Xplane(r) => r.as_ref().err(),
            Reply::Fsr(r) => r.as_ref().err(),
            Reply::Imu(r) => r.as_ref().err(),
            Reply::Surface(r) => r.as_ref().err(),
            Reply::Esu(r) => r.as_ref().err(),
            Reply::Point(r) => r.as_ref().err(),
        }
    }
}

/// One driver call of a run: when, what, and what came back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriverEvent {
    /// Number of `Drivers::step` calls before this call (= the engine tick in `sonotree run`).
    pub tick: u64,
    pub call: Call,
    pub reply: Reply,
}

/// The constant properties of a rig (what `&self` methods return), recorded
/// once so that a replay presents the same rig.
///
/// Seed 004's tool rig (`tool_arm`, `tool_imu_rate_hz`, `esu_rate_hz`,
/// `landmarks`) was added by issue 16; a rig without it writes none of
/// these fields (so a recording of the probe rig alone is what it was), and
/// a description without them reads back as a rig without a tool rig.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RigDescription {
    pub capabilities: Vec<String>,
    pub start_time_s: f64,
    pub arm: Option<ArmDescription>,
    pub probe: Option<ProbeDescription>,
    pub force_rate_hz: Option<f64>,
    pub fsr_rate_hz: Option<f64>,
    pub imu_rate_hz: Option<f64>,
    /// The rig has a surface camera (recordings before it came have none).
    #[serde(default)]
    pub camera: bool,
    /// The second arm (seed 004: the electrosurgical tool's PSM; its
    /// `t_flange_probe` is the tool tip's mounting on its flange).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_arm: Option<ArmDescription>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_imu_rate_hz: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub esu_rate_hz: Option<f64>,
    /// The landmark frame's design: its landmarks in its own coordinates, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmarks: Option<Vec<[f64; 3]>>,
}

impl RigDescription {
    fn arm_of(&self, side: Side) -> Option<&ArmDescription> {
        match side {
            Side::Probe => self.arm.as_ref(),
            Side::Tool => self.tool_arm.as_ref(),
        }
    }

    /// That arm's joint count; 0 for a rig without it.
    fn arm_dof(&self, side: Side) -> usize {
        self.arm_of(side).map_or(0, |a| a.dof)
    }

    /// That arm's TCP mounting (the probe's, the tool tip's); identity for a rig without it.
    fn t_flange_probe(&self, side: Side) -> Isometry3<f64> {
        self.arm_of(side).map_or_else(Isometry3::identity, |a| a.t_flange_probe.to_isometry())
    }

    fn imu_rate_hz(&self, side: Side) -> f64 {
        match side {
            Side::Probe => self.imu_rate_hz,
            Side::Tool => self.tool_imu_rate_hz,
        }
        .unwrap_or(0.0)
    }

    /// The landmark frame's design as points.
    fn landmark_design(&self) -> Vec<nalgebra::Point3<f64>> {
        self.landmarks.iter().flatten().map(|&p| nalgebra::Point3::from(p)).collect()
    }

    /// Devices the rig has (by its capabilities) whose constant properties
    /// the description lacks: a recording made before their calls were
    /// recorded (the tool rig's, before issue 16), which cannot replay them.
    pub fn unrecorded(&self) -> Vec<&str> {
        use crate::capability::{ESU, LANDMARKS, TOOL_ARM, TOOL_IMU};
        let described = |c: &str| match c {
            TOOL_ARM => self.tool_arm.is_some(),
            TOOL_IMU => self.tool_imu_rate_hz.is_some(),
            ESU => self.esu_rate_hz.is_some(),
            LANDMARKS => self.landmarks.is_some(),
            _ => true,
        };
        self.capabilities.iter().map(String::as_str).filter(|c| !described(c)).collect()
    }

    /// The probe's image geometry; all zeros for a rig without a probe
    /// (whose frame calls then fail as absent).
    fn probe_geometry(&self) -> ImageGeometry {
        self.probe.map(|p| p.geometry()).unwrap_or(ImageGeometry {
            width_px: 0,
            height_px: 0,
            spacing_m: [0.0; 2],
            width_m: 0.0,
            depth_m: 0.0,
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmDescription {
    pub dof: usize,
    pub q_min: Vec<f64>,
    pub q_max: Vec<f64>,
    pub qd_max: Vec<f64>,
    pub max_linear_speed_m_s: f64,
    pub max_angular_speed_rad_s: f64,
    pub t_flange_probe: Pose,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeDescription {
    pub width_px: u32,
    pub height_px: u32,
    pub spacing_m: [f64; 2],
    pub width_m: f64,
    pub depth_m: f64,
    pub bmode_rate_hz: f64,
    pub doppler_rate_hz: f64,
}

impl ProbeDescription {
    pub fn geometry(&self) -> ImageGeometry {
        ImageGeometry {
            width_px: self.width_px,
            height_px: self.height_px,
            spacing_m: self.spacing_m,
            width_m: self.width_m,
            depth_m: self.depth_m,
        }
    }
}

impl ArmDescription {
    /// The constant properties of a live arm.
    pub fn of(a: &dyn Arm) -> ArmDescription {
        let l = a.limits();
        ArmDescription {
            dof: a.dof(),
            q_min: l.q_min.clone(),
            q_max: l.q_max.clone(),
            qd_max: l.qd_max.clone(),
            max_linear_speed_m_s: l.max_linear_speed,
            max_angular_speed_rad_s: l.max_angular_speed,
            t_flange_probe: Pose::from_isometry(&a.t_flange_probe()),
        }
    }

    fn limits(&self) -> ArmLimits {
        ArmLimits {
            q_min: self.q_min.clone(),
            q_max: self.q_max.clone(),
            qd_max: self.qd_max.clone(),
            max_linear_speed: self.max_linear_speed_m_s,
            max_angular_speed: self.max_angular_speed_rad_s,
        }
    }
}

impl RigDescription {
    /// Read the constant properties of a live rig.
    pub fn of(d: &mut dyn Drivers) -> RigDescription {
        let capabilities = d.capabilities().into_iter().map(String::from).collect();
        let start_time_s = d.time_s();
        let arm = d.arm().map(|a| ArmDescription::of(a));
        let probe = d.probe().map(|p| {
            let g = p.geometry();
            ProbeDescription {
                width_px: g.width_px,
                height_px: g.height_px,
                spacing_m: g.spacing_m,
                width_m: g.width_m,
                depth_m: g.depth_m,
                bmode_rate_hz: p.bmode_rate_hz(),
                doppler_rate_hz: p.doppler_rate_hz(),
            }
        });
        RigDescription {
            capabilities,
            start_time_s,
            arm,
            probe,
            force_rate_hz: d.force().map(|f| f.rate_hz()),
            fsr_rate_hz: d.fsr().map(|f| f.rate_hz()),
            imu_rate_hz: d.imu().map(|i| i.rate_hz()),
            camera: d.camera().is_some(),
            tool_arm: d.tool_arm().map(|a| ArmDescription::of(a)),
            tool_imu_rate_hz: d.tool_imu().map(|i| i.rate_hz()),
            esu_rate_hz: d.esu().map(|e| e.rate_hz()),
            landmarks: d.landmarks().map(|l| l.design().iter().map(|p| [p.x, p.y, p.z]).collect()),
        }
    }

    /// That arm's limits; empty for a rig without it.
    fn arm_limits(&self, side: Side) -> ArmLimits {
        self.arm_of(side).map_or_else(
            || ArmLimits {
                q_min: vec![],
                q_max: vec![],
                qd_max: vec![],
                max_linear_speed: 0.0,
                max_angular_speed: 0.0,
            },
            ArmDescription::limits,
        )
    }
}

/// The log a [`RecordingDrivers`] appends to, shared with whoever writes it out.
#[derive(Debug, Default)]
pub struct CallLog {
    /// Number of `step` calls so far.
    pub tick: u64,
    /// Calls are logged only while on: a host turns it off around its own
    /// reads (progress line, metrics, frame dump) so that the log holds what
    /// the tree did and nothing a replay would not repeat.
    pub enabled: bool,
    pub events: Vec<DriverEvent>,
}

/// A handle on the log of a [`RecordingDrivers`].
pub type SharedLog = Rc<RefCell<CallLog>>;

fn map_result<T, U>(r: &Result<T, DriverError>, f: impl FnOnce(&T) -> U) -> Result<U, RecordedError> {
    match r {
        Ok(v) => Ok(f(v)),
        Err(e) => Err(e.into()),
    }
}

fn joints_rec(j: &JointReading) -> JointsRec {
    JointsRec { stamp: j.stamp.into(), q: j.q.clone() }
}

fn matrix_rec(m: &Matrix6xX<f64>) -> MatrixRec {
    MatrixRec { ncols: m.ncols(), column_major: m.as_slice().to_vec() }
}

fn wrench_rec(w: &WrenchReading) -> WrenchRec {
    let (f, t) = (&w.wrench_base.force, &w.wrench_base.torque);
    WrenchRec { stamp: w.stamp.into(), force_n: [f.x, f.y, f.z], torque_nm: [t.x, t.y, t.z] }
}

fn absent(device: &'static str) -> DriverError {
    DriverError::NotAvailable { device, what: "this device" }
}

/// A rig that forwards every call to the wrapped one and logs it.
pub struct RecordingDrivers {
    tap: Tap,
}

/// The wrapped rig; implements every device trait by forwarding to the
/// inner rig's device (a device the inner rig lacks is never handed out).
/// It is handed out as the probe arm or the tool arm (and IMU) by `side`.
struct Tap {
    inner: Box<dyn Drivers>,
    log: SharedLog,
    desc: RigDescription,
    /// The probe arm's and the tool arm's limits.
    arm_limits: [ArmLimits; 2],
    side: Side,
}

impl RecordingDrivers {
    /// Wrap `inner`; logging is on.
    pub fn new(mut inner: Box<dyn Drivers>) -> RecordingDrivers {
        let desc = RigDescription::of(inner.as_mut());
        let arm_limits = [desc.arm_limits(Side::Probe), desc.arm_limits(Side::Tool)];
        let log = Rc::new(RefCell::new(CallLog { tick: 0, enabled: true, events: Vec::with_capacity(64) }));
        RecordingDrivers { tap: Tap { inner, log, desc, arm_limits, side: Side::Probe } }
    }

    pub fn log(&self) -> SharedLog {
        self.tap.log.clone()
    }

    pub fn description(&self) -> &RigDescription {
        &self.tap.desc
    }

    /// The wrapped rig (e.g. for the simulator's ground truth in reports).
    pub fn inner(&self) -> &dyn Drivers {
        self.tap.inner.as_ref()
    }
}

impl Tap {
    fn push(&self, call: Call, reply: Reply) {
        let mut log = self.log.borrow_mut();
        if log.enabled {
            let tick = log.tick;
            log.events.push(DriverEvent { tick, call, reply });
        }
    }

    fn frame(&mut self, call: Call, r: Result<Frame, DriverError>) -> Result<Frame, DriverError> {
        self.push(call, Reply::Frame(map_result(&r, |f| FrameRec::from(f))));
        r
    }

    fn done(&mut self, call: Call, r: Result<(), DriverError>) -> Result<(), DriverError> {
        self.push(self.side.of(call), Reply::Done(map_result(&r, |_| ())));
        r
    }

    /// The wrapped rig's arm on this side.
    fn inner_arm(&mut self) -> Result<&mut dyn Arm, DriverError> {
        let side = self.side;
        match side {
            Side::Probe => self.inner.arm(),
            Side::Tool => self.inner.tool_arm(),
        }
        .ok_or(absent(side.arm()))
    }

    fn pose(&mut self, call: Call, r: Result<Isometry3<f64>, DriverError>) -> Result<Isometry3<f64>, DriverError> {
        self.push(self.side.of(call), Reply::Pose(map_result(&r, Pose::from_isometry)));
        r
    }

    fn matrix(&mut self, call: Call, r: Result<Matrix6xX<f64>, DriverError>) -> Result<Matrix6xX<f64>, DriverError> {
        self.push(self.side.of(call), Reply::Matrix(map_result(&r, matrix_rec)));
        r
    }
}

impl Drivers for RecordingDrivers {
    fn step(&mut self, dt: f64) {
        self.tap.inner.step(dt);
        self.tap.log.borrow_mut().tick += 1;
    }
    fn time_s(&self) -> f64 {
        self.tap.inner.time_s()
    }
    fn arm(&mut self) -> Option<&mut dyn Arm> {
        self.tap.side = Side::Probe;
        if self.tap.inner.arm().is_some() { Some(&mut self.tap) } else { None }
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        if self.tap.inner.probe().is_some() { Some(&mut self.tap) } else { None }
    }
    fn force(&mut self) -> Option<&mut dyn ForceSensor> {
        if self.tap.inner.force().is_some() { Some(&mut self.tap) } else { None }
    }
    fn fsr(&mut self) -> Option<&mut dyn Fsr> {
        if self.tap.inner.fsr().is_some() { Some(&mut self.tap) } else { None }
    }
    fn imu(&mut self) -> Option<&mut dyn Imu> {
        self.tap.side = Side::Probe;
        if self.tap.inner.imu().is_some() { Some(&mut self.tap) } else { None }
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        if self.tap.inner.camera().is_some() { Some(&mut self.tap) } else { None }
    }
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        self.tap.side = Side::Tool;
        if self.tap.inner.tool_arm().is_some() { Some(&mut self.tap) } else { None }
    }
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        self.tap.side = Side::Tool;
        if self.tap.inner.tool_imu().is_some() { Some(&mut self.tap) } else { None }
    }
    fn esu(&mut self) -> Option<&mut dyn Esu> {
        if self.tap.inner.esu().is_some() { Some(&mut self.tap) } else { None }
    }
    fn landmarks(&mut self) -> Option<&mut dyn LandmarkFrame> {
        if self.tap.inner.landmarks().is_some() { Some(&mut self.tap) } else { None }
    }
    fn capabilities(&self) -> Vec<&'static str> {
        self.tap.inner.capabilities()
    }
}

/// The probe arm's calls, or the tool arm's (`side`: their `Tool*` twins).
impl Arm for Tap {
    fn dof(&self) -> usize {
        self.desc.arm_dof(self.side)
    }
    fn limits(&self) -> &ArmLimits {
        &self.arm_limits[self.side as usize]
    }
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.desc.t_flange_probe(self.side)
    }
    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        let r = self.inner_arm().and_then(|a| a.joint_positions());
        self.push(self.side.of(Call::JointPositions), Reply::Joints(map_result(&r, joints_rec)));
        r
    }
    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError> {
        let r = self.inner_arm().and_then(|a| a.t_base_flange());
        self.pose(Call::TBaseFlange, r)
    }
    fn t_base_probe(&mut self) -> Result<Isometry3<f64>, DriverError> {
        let r = self.inner_arm().and_then(|a| a.t_base_probe());
        self.pose(Call::TBaseProbe, r)
    }
    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let r = self.inner_arm().and_then(|a| a.jacobian());
        self.matrix(Call::Jacobian, r)
    }
    fn probe_jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let r = self.inner_arm().and_then(|a| a.probe_jacobian());
        self.matrix(Call::ProbeJacobian, r)
    }
    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let r = self.inner_arm().and_then(|a| a.external_wrench());
        self.push(self.side.of(Call::ExternalWrench), Reply::Wrench(map_result(&r, wrench_rec)));
        r
    }
    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError> {
        let r = self.inner_arm().and_then(|a| a.move_to_pose(t_base_probe));
        self.done(Call::MoveToPose { t_base_probe: Pose::from_isometry(&t_base_probe) }, r)
    }
    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError> {
        let r = self.inner_arm().and_then(|a| a.servo_twist(twist));
        let (l, w) = (twist.linear, twist.angular);
        self.done(Call::ServoTwist { linear_m_s: [l.x, l.y, l.z], angular_rad_s: [w.x, w.y, w.z] }, r)
    }
    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError> {
        let r = self.inner_arm().and_then(|a| a.servo_joint_velocities(qd));
        self.done(Call::ServoJointVelocities { qd: qd.to_vec() }, r)
    }
    fn hold(&mut self) -> Result<(), DriverError> {
        let r = self.inner_arm().and_then(|a| a.hold());
        self.done(Call::Hold, r)
    }
}

impl Probe for Tap {
    fn geometry(&self) -> ImageGeometry {
        self.desc.probe_geometry()
    }
    fn bmode_rate_hz(&self) -> f64 {
        self.desc.probe.map_or(0.0, |p| p.bmode_rate_hz)
    }
    fn doppler_rate_hz(&self) -> f64 {
        self.desc.probe.map_or(0.0, |p| p.doppler_rate_hz)
    }
    fn latest_bmode(&mut self) -> Result<Frame, DriverError> {
        let r = self.inner.probe().ok_or(absent("probe")).and_then(|p| p.latest_bmode());
        self.frame(Call::LatestBmode, r)
    }
    fn latest_bmode_stamp(&mut self) -> Result<Stamp, DriverError> {
        let r = self.inner.probe().ok_or(absent("probe")).and_then(|p| p.latest_bmode_stamp());
        self.push(Call::LatestBmodeStamp, Reply::Stamp(map_result(&r, |s| StampRec::from(*s))));
        r
    }
    fn latest_doppler(&mut self) -> Result<Frame, DriverError> {
        let r = self.inner.probe().ok_or(absent("probe")).and_then(|p| p.latest_doppler());
        self.frame(Call::LatestDoppler, r)
    }
    fn latest_xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        let r = self.inner.probe().ok_or(absent("probe")).and_then(|p| p.latest_xplane());
        self.push(Call::LatestXplane, Reply::Xplane(map_result(&r, |(a, b)| [FrameRec::from(a), FrameRec::from(b)])));
        r
    }
}

impl ForceSensor for Tap {
    fn wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let r = self.inner.force().ok_or(absent("force")).and_then(|f| f.wrench());
        self.push(Call::Wrench, Reply::Wrench(map_result(&r, wrench_rec)));
        r
    }
    fn rate_hz(&self) -> f64 {
        self.desc.force_rate_hz.unwrap_or(0.0)
    }
}

impl Fsr for Tap {
    fn force(&mut self) -> Result<FsrReading, DriverError> {
        let r = self.inner.fsr().ok_or(absent("fsr")).and_then(|f| f.force());
        self.push(Call::FsrForce, Reply::Fsr(map_result(&r, |f| FsrRec { stamp: f.stamp.into(), force_n: f.force_n })));
        r
    }
    fn rate_hz(&self) -> f64 {
        self.desc.fsr_rate_hz.unwrap_or(0.0)
    }
}

/// The probe's IMU, or the tool's (`side`).
impl Imu for Tap {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        let side = self.side;
        let imu = match side {
            Side::Probe => self.inner.imu(),
            Side::Tool => self.inner.tool_imu(),
        };
        let r = imu.ok_or(absent(side.imu())).and_then(|i| i.reading());
        self.push(
            side.of(Call::ImuReading),
            Reply::Imu(map_result(&r, |i| {
                let (g, w) = (&i.gravity_probe, &i.angular_rate_probe);
                ImuRec {
                    stamp: i.stamp.into(),
                    gravity_probe_m_s2: [g.x, g.y, g.z],
                    angular_rate_probe_rad_s: [w.x, w.y, w.z],
                }
            })),
        );
        r
    }
    fn rate_hz(&self) -> f64 {
        self.desc.imu_rate_hz(self.side)
    }
}

impl Esu for Tap {
    fn reading(&mut self) -> Result<EsuReading, DriverError> {
        let r = self.inner.esu().ok_or(absent("esu")).and_then(|e| e.reading());
        self.push(Call::EsuReading, Reply::Esu(map_result(&r, |e| EsuRec::from(e))));
        r
    }
    fn set_output(&mut self, on: bool) -> Result<(), DriverError> {
        let r = self.inner.esu().ok_or(absent("esu")).and_then(|e| e.set_output(on));
        self.push(Call::EsuSetOutput { on }, Reply::Done(map_result(&r, |_| ())));
        r
    }
    fn rate_hz(&self) -> f64 {
        self.desc.esu_rate_hz.unwrap_or(0.0)
    }
}

impl LandmarkFrame for Tap {
    fn design(&self) -> Vec<nalgebra::Point3<f64>> {
        self.desc.landmark_design()
    }
    fn touch(&mut self, arm: usize, index: usize) -> Result<nalgebra::Point3<f64>, DriverError> {
        let r = self.inner.landmarks().ok_or(absent("landmarks")).and_then(|l| l.touch(arm, index));
        self.push(
            Call::LandmarkTouch { arm, index },
            Reply::Point(map_result(&r, |p| PointRec { position_m: [p.x, p.y, p.z] })),
        );
        r
    }
}

impl SurfaceCamera for Tap {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        let r = self.inner.camera().ok_or(absent("camera")).and_then(|c| c.capture());
        self.push(
            Call::SurfaceCapture,
            Reply::Surface(map_result(&r, |s| SurfaceRec {
                stamp: s.stamp.into(),
                points_m: s.points_ref.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
                view: [s.view_ref.x, s.view_ref.y, s.view_ref.z],
            })),
        );
        r
    }
}

/// The first call of a replay that did not match the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Tick of the replay at which it happened.
    pub tick: u64,
    /// The recorded call due next (None: the recording has no further call).
    pub expected: Option<(u64, Call)>,
    /// The call the replayed tree made (None: it made no further call on this tick).
    pub got: Option<Call>,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let expected = match &self.expected {
            Some((t, c)) if *t == self.tick => format!("{c:?}"),
            Some((t, c)) => format!("no further call on this tick (next recorded: {c:?} at tick {t})"),
            None => "no further call (end of recording)".to_string(),
        };
        let got = match &self.got {
            Some(c) => format!("{c:?}"),
            None => "no further call on this tick".to_string(),
        };
        write!(f, "driver calls differ at tick {}: expected {expected}, got {got}", self.tick)
    }
}

/// The replies carrying frames, by (call, X-plane index (0 for a single
/// frame), acquisition stamp in ns): their positions in the log, so that
/// attaching pixels takes a look-up, not a pass over every call.
type FrameIndex = std::collections::HashMap<(std::mem::Discriminant<Call>, usize, u64), Vec<usize>>;

fn frame_index(events: &[DriverEvent]) -> FrameIndex {
    let mut index = FrameIndex::new();
    for (i, e) in events.iter().enumerate() {
        let d = std::mem::discriminant(&e.call);
        match &e.reply {
            Reply::Frame(Ok(f)) => index.entry((d, 0, stamp_ns(f.stamp.t_s))).or_default().push(i),
            Reply::Xplane(Ok(pair)) => {
                for (k, f) in pair.iter().enumerate() {
                    index.entry((d, k, stamp_ns(f.stamp.t_s))).or_default().push(i);
                }
            }
            _ => {}
        }
    }
    index
}

/// A rig that answers from a recorded log. After the first divergence every
/// call fails with [`DriverError::NotAvailable`].
pub struct ReplayDrivers {
    desc: RigDescription,
    /// The probe arm's and the tool arm's limits.
    arm_limits: [ArmLimits; 2],
    /// Which arm and IMU the replay is handed out as, as in [`Tap`].
    side: Side,
    capabilities: Vec<&'static str>,
    events: Vec<DriverEvent>,
    cursor: usize,
    tick: u64,
    time_s: f64,
    divergence: Option<Divergence>,
    /// Built by the first [`ReplayDrivers::attach_pixels`].
    frames: Option<FrameIndex>,
}

const DIVERGED: &str = "recorded reply (the replay left the recorded sequence)";

impl ReplayDrivers {
    /// A replay of `events` (in call order) on a rig described by `desc`.
    pub fn new(desc: RigDescription, events: Vec<DriverEvent>) -> ReplayDrivers {
        let arm_limits = [desc.arm_limits(Side::Probe), desc.arm_limits(Side::Tool)];
        let capabilities = desc.capabilities.iter().map(|c| intern(c)).collect();
        let time_s = desc.start_time_s;
        ReplayDrivers {
            desc,
            arm_limits,
            side: Side::Probe,
            capabilities,
            events,
            cursor: 0,
            tick: 0,
            time_s,
            divergence: None,
            frames: None,
        }
    }

    /// The first divergence, if any.
    pub fn divergence(&self) -> Option<&Divergence> {
        self.divergence.as_ref()
    }

    /// Recorded calls not served yet.
    pub fn remaining(&self) -> usize {
        self.events.len() - self.cursor.min(self.events.len())
    }

    /// Give the recorded frames of `call`'s stream (X-plane: `index` 0 or 1)
    /// acquired at `stamp_ns` their pixels (for logs read from files, which
    /// store pixels once per frame). Returns how many replies took them.
    pub fn attach_pixels(&mut self, call: &Call, index: usize, stamp_ns: u64, data: Arc<[u8]>) -> usize {
        let frames = self.frames.get_or_insert_with(|| frame_index(&self.events));
        let index = if matches!(call, Call::LatestXplane) { index.min(1) } else { 0 };
        let Some(replies) = frames.get(&(std::mem::discriminant(call), index, stamp_ns)) else { return 0 };
        let mut shared: Option<Arc<Image>> = None;
        let mut n = 0;
        for &i in replies {
            let f = match &mut self.events[i].reply {
                Reply::Frame(Ok(f)) => f,
                Reply::Xplane(Ok(pair)) => &mut pair[index],
                _ => continue,
            };
            if f.image.is_some() || self::stamp_ns(f.stamp.t_s) != stamp_ns {
                continue;
            }
            if shared.is_none() {
                shared = Image::new(f.width, f.height, f.channels, f.spacing_m, data.clone()).map(Arc::new);
            }
            if let Some(image) = &shared
                && image.width == f.width
                && image.height == f.height
                && image.channels == f.channels
            {
                f.image = Some(image.clone());
                n += 1;
            }
        }
        n
    }

    fn diverge(&mut self, got: Option<Call>) {
        if self.divergence.is_none() {
            let expected = self.events.get(self.cursor).map(|e| (e.tick, e.call.clone()));
            self.divergence = Some(Divergence { tick: self.tick, expected, got });
        }
    }

    /// The recorded reply to `call`, or None after recording a divergence.
    fn next(&mut self, call: Call) -> Option<Reply> {
        if self.divergence.is_some() {
            return None;
        }
        match self.events.get(self.cursor) {
            Some(e) if e.tick == self.tick && e.call.same_as(&call) => {
                self.cursor += 1;
                Some(e.reply.clone())
            }
            _ => {
                self.diverge(Some(call));
                None
            }
        }
    }

    fn diverged(device: &'static str) -> DriverError {
        DriverError::NotAvailable { device, what: DIVERGED }
    }

    fn frame(&mut self, call: Call) -> Result<Frame, DriverError> {
        match self.next(call) {
            Some(Reply::Frame(r)) => unframe(r),
            _ => Err(Self::diverged("probe")),
        }
    }

    /// A command's result (`call`, a probe arm command, on this side's arm).
    fn done(&mut self, call: Call) -> Result<(), DriverError> {
        let call = self.side.of(call);
        let device = call.device();
        match self.next(call) {
            Some(Reply::Done(r)) => r.map_err(|e| (&e).into()),
            _ => Err(Self::diverged(device)),
        }
    }

    fn pose(&mut self, call: Call) -> Result<Isometry3<f64>, DriverError> {
        match self.next(self.side.of(call)) {
            Some(Reply::Pose(r)) => r.map(|p| p.to_isometry()).map_err(|e| (&e).into()),
            _ => Err(Self::diverged(self.side.arm())),
        }
    }

    fn matrix(&mut self, call: Call) -> Result<Matrix6xX<f64>, DriverError> {
        match self.next(self.side.of(call)) {
            Some(Reply::Matrix(Ok(m))) if m.column_major.len() == 6 * m.ncols => {
                Ok(Matrix6xX::from_vec(m.column_major))
            }
            Some(Reply::Matrix(Ok(_))) => {
                Err(DriverError::NotAvailable { device: self.side.arm(), what: "a well-formed Jacobian" })
            }
            Some(Reply::Matrix(Err(e))) => Err((&e).into()),
            _ => Err(Self::diverged(self.side.arm())),
        }
    }

    fn wrench_of(&mut self, call: Call, device: &'static str) -> Result<WrenchReading, DriverError> {
        match self.next(call) {
            Some(Reply::Wrench(r)) => r
                .map(|w| WrenchReading {
                    stamp: w.stamp.into(),
                    wrench_base: Wrench { force: Vector3::from(w.force_n), torque: Vector3::from(w.torque_nm) },
                })
                .map_err(|e| (&e).into()),
            _ => Err(Self::diverged(device)),
        }
    }
}

fn unframe(r: Result<FrameRec, RecordedError>) -> Result<Frame, DriverError> {
    match r {
        Ok(f) => match f.image {
            Some(image) => Ok(Frame { stamp: f.stamp.into(), image }),
            None => Err(DriverError::NotAvailable { device: "probe", what: "the recorded frame's pixels" }),
        },
        Err(e) => Err((&e).into()),
    }
}

impl Drivers for ReplayDrivers {
    fn step(&mut self, dt: f64) {
        // A call the recording had on this tick but the replay did not make.
        if self.divergence.is_none() && self.events.get(self.cursor).is_some_and(|e| e.tick == self.tick) {
            self.diverge(None);
        }
        self.tick += 1;
        self.time_s += dt;
    }
    fn time_s(&self) -> f64 {
        self.time_s
    }
    fn arm(&mut self) -> Option<&mut dyn Arm> {
        self.side = Side::Probe;
        if self.desc.arm.is_some() { Some(self) } else { None }
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        if self.desc.probe.is_some() { Some(self) } else { None }
    }
    fn force(&mut self) -> Option<&mut dyn ForceSensor> {
        if self.desc.force_rate_hz.is_some() { Some(self) } else { None }
    }
    fn fsr(&mut self) -> Option<&mut dyn Fsr> {
        if self.desc.fsr_rate_hz.is_some() { Some(self) } else { None }
    }
    fn imu(&mut self) -> Option<&mut dyn Imu> {
        self.side = Side::Probe;
        if self.desc.imu_rate_hz.is_some() { Some(self) } else { None }
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        if self.desc.camera { Some(self) } else { None }
    }
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        self.side = Side::Tool;
        if self.desc.tool_arm.is_some() { Some(self) } else { None }
    }
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        self.side = Side::Tool;
        if self.desc.tool_imu_rate_hz.is_some() { Some(self) } else { None }
    }
    fn esu(&mut self) -> Option<&mut dyn Esu> {
        if self.desc.esu_rate_hz.is_some() { Some(self) } else { None }
    }
    fn landmarks(&mut self) -> Option<&mut dyn LandmarkFrame> {
        if self.desc.landmarks.is_some() { Some(self) } else { None }
    }
    fn capabilities(&self) -> Vec<&'static str> {
        self.capabilities.clone()
    }
}

/// The probe arm's recorded calls, or the tool arm's (`side`).
impl Arm for ReplayDrivers {
    fn dof(&self) -> usize {
        self.desc.arm_dof(self.side)
    }
    fn limits(&self) -> &ArmLimits {
        &self.arm_limits[self.side as usize]
    }
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.desc.t_flange_probe(self.side)
    }
    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        match self.next(self.side.of(Call::JointPositions)) {
            Some(Reply::Joints(r)) => {
                r.map(|j| JointReading { stamp: j.stamp.into(), q: j.q }).map_err(|e| (&e).into())
            }
            _ => Err(Self::diverged(self.side.arm())),
        }
    }
    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError> {
        self.pose(Call::TBaseFlange)
    }
    fn t_base_probe(&mut self) -> Result<Isometry3<f64>, DriverError> {
        self.pose(Call::TBaseProbe)
    }
    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        self.matrix(Call::Jacobian)
    }
    fn probe_jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        self.matrix(Call::ProbeJacobian)
    }
    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError> {
        self.wrench_of(self.side.of(Call::ExternalWrench), self.side.arm())
    }
    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError> {
        self.done(Call::MoveToPose { t_base_probe: Pose::from_isometry(&t_base_probe) })
    }
    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError> {
        let (l, w) = (twist.linear, twist.angular);
        self.done(Call::ServoTwist { linear_m_s: [l.x, l.y, l.z], angular_rad_s: [w.x, w.y, w.z] })
    }
    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError> {
        self.done(Call::ServoJointVelocities { qd: qd.to_vec() })
    }
    fn hold(&mut self) -> Result<(), DriverError> {
        self.done(Call::Hold)
    }
}

impl Probe for ReplayDrivers {
    fn geometry(&self) -> ImageGeometry {
        self.desc.probe_geometry()
    }
    fn bmode_rate_hz(&self) -> f64 {
        self.desc.probe.map_or(0.0, |p| p.bmode_rate_hz)
    }
    fn doppler_rate_hz(&self) -> f64 {
        self.desc.probe.map_or(0.0, |p| p.doppler_rate_hz)
    }
    fn latest_bmode(&mut self) -> Result<Frame, DriverError> {
        self.frame(Call::LatestBmode)
    }
    fn latest_bmode_stamp(&mut self) -> Result<Stamp, DriverError> {
        match self.next(Call::LatestBmodeStamp) {
            Some(Reply::Stamp(r)) => r.map(Stamp::from).map_err(|e| (&e).into()),
            _ => Err(Self::diverged("probe")),
        }
    }
    fn latest_doppler(&mut self) -> Result<Frame, DriverError> {
        self.frame(Call::LatestDoppler)
    }
    fn latest_xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        match self.next(Call::LatestXplane) {
            Some(Reply::Xplane(Ok([a, b]))) => Ok((unframe(Ok(a))?, unframe(Ok(b))?)),
            Some(Reply::Xplane(Err(e))) => Err((&e).into()),
            _ => Err(Self::diverged("probe")),
        }
    }
}

impl ForceSensor for ReplayDrivers {
    fn wrench(&mut self) -> Result<WrenchReading, DriverError> {
        self.wrench_of(Call::Wrench, "force")
    }
    fn rate_hz(&self) -> f64 {
        self.desc.force_rate_hz.unwrap_or(0.0)
    }
}

impl Fsr for ReplayDrivers {
    fn force(&mut self) -> Result<FsrReading, DriverError> {
        match self.next(Call::FsrForce) {
            Some(Reply::Fsr(r)) => {
                r.map(|f| FsrReading { stamp: f.stamp.into(), force_n: f.force_n }).map_err(|e| (&e).into())
            }
            _ => Err(Self::diverged("fsr")),
        }
    }
    fn rate_hz(&self) -> f64 {
        self.desc.fsr_rate_hz.unwrap_or(0.0)
    }
}

/// The probe's IMU, or the tool's (`side`).
impl Imu for ReplayDrivers {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        match self.next(self.side.of(Call::ImuReading)) {
            Some(Reply::Imu(r)) => r
                .map(|i| ImuReading {
                    stamp: i.stamp.into(),
                    gravity_probe: Vector3::from(i.gravity_probe_m_s2),
                    angular_rate_probe: Vector3::from(i.angular_rate_probe_rad_s),
                })
                .map_err(|e| (&e).into()),
            _ => Err(Self::diverged(self.side.imu())),
        }
    }
    fn rate_hz(&self) -> f64 {
        self.desc.imu_rate_hz(self.side)
    }
}

impl Esu for ReplayDrivers {
    fn reading(&mut self) -> Result<EsuReading, DriverError> {
        match self.next(Call::EsuReading) {
            Some(Reply::Esu(r)) => r.map(EsuReading::from).map_err(|e| (&e).into()),
            _ => Err(Self::diverged("esu")),
        }
    }
    fn set_output(&mut self, on: bool) -> Result<(), DriverError> {
        match self.next(Call::EsuSetOutput { on }) {
            Some(Reply::Done(r)) => r.map_err(|e| (&e).into()),
            _ => Err(Self::diverged("esu")),
        }
    }
    fn rate_hz(&self) -> f64 {
        self.desc.esu_rate_hz.unwrap_or(0.0)
    }
}

impl LandmarkFrame for ReplayDrivers {
    fn design(&self) -> Vec<nalgebra::Point3<f64>> {
        self.desc.landmark_design()
    }
    fn touch(&mut self, arm: usize, index: usize) -> Result<nalgebra::Point3<f64>, DriverError> {
        match self.next(Call::LandmarkTouch { arm, index }) {
            Some(Reply::Point(r)) => r.map(|p| nalgebra::Point3::from(p.position_m)).map_err(|e| (&e).into()),
            _ => Err(Self::diverged("landmarks")),
        }
    }
}

impl SurfaceCamera for ReplayDrivers {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        match self.next(Call::SurfaceCapture) {
            Some(Reply::Surface(r)) => r
                .map(|s| SurfaceScan {
                    stamp: s.stamp.into(),
                    points_ref: s.points_m.chunks_exact(3).map(|c| nalgebra::Point3::new(c[0], c[1], c[2])).collect(),
                    view_ref: nalgebra::Unit::new_normalize(Vector3::from(s.view)),
                })
                .map_err(|e| (&e).into()),
            _ => Err(Self::diverged("camera")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world_from_name;

    fn world() -> Box<dyn Drivers> {
        let start = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../procedures");
        Box::new(world_from_name("femoral_volunteer_1", &start, None).expect("scenario"))
    }

    /// A scripted client: readings, a command, a frame, per tick.
    fn script(d: &mut dyn Drivers, ticks: u64) -> Vec<String> {
        let mut seen = vec![];
        for k in 0..ticks {
            if let Some(a) = d.arm() {
                seen.push(format!("{:?}", a.t_base_probe()));
                seen.push(format!("{:?}", a.external_wrench()));
                let twist = Twist { linear: Vector3::new(0.0, 0.0, 0.002), angular: Vector3::zeros() };
                seen.push(format!("{:?}", a.servo_twist(twist)));
                if k % 7 == 0 {
                    seen.push(format!("{:?}", a.probe_jacobian()));
                }
            }
            if let Some(p) = d.probe() {
                seen.push(format!("{:?}", p.latest_bmode().map(|f| (f.stamp, f.image.data.len()))));
            }
            if let Some(f) = d.force() {
                seen.push(format!("{:?}", f.wrench()));
            }
            d.step(1e-3);
        }
        seen
    }

    #[test]
    fn replay_serves_what_was_recorded_through_json() {
        let mut rec = RecordingDrivers::new(world());
        let live = script(&mut rec, 200);
        let events = std::mem::take(&mut rec.log().borrow_mut().events);
        assert!(events.iter().any(|e| e.call.is_command()));
        // Through JSON, as a file stores it; pixels travel separately.
        let text = serde_json::to_string(&events).expect("serializes");
        let back: Vec<DriverEvent> = serde_json::from_str(&text).expect("parses");
        let desc: RigDescription =
            serde_json::from_str(&serde_json::to_string(rec.description()).expect("json")).expect("parses");
        let mut replay = ReplayDrivers::new(desc, back);
        for e in &events {
            if let Reply::Frame(Ok(f)) = &e.reply
                && let Some(image) = &f.image
            {
                replay.attach_pixels(&e.call, 0, stamp_ns(f.stamp.t_s), image.data.clone());
            }
        }
        let replayed = script(&mut replay, 200);
        assert_eq!(replay.divergence(), None);
        assert_eq!(replay.remaining(), 0);
        assert_eq!(live, replayed);
    }

    /// NaN and infinite command arguments survive JSON (as strings, not
    /// null) and a replay making the same call matches them.
    #[test]
    fn non_finite_call_arguments_round_trip_and_replay_as_recorded() {
        let nan_twist = Twist { linear: Vector3::new(f64::NAN, 0.0, 0.001), angular: Vector3::zeros() };
        let qd = [f64::INFINITY, f64::NEG_INFINITY, -0.0, 0.5, f64::NAN, 0.0, 1e-300];
        let calls = |d: &mut dyn Drivers| {
            let arm = d.arm().expect("an arm");
            let replies =
                (format!("{:?}", arm.servo_twist(nan_twist)), format!("{:?}", arm.servo_joint_velocities(&qd)));
            d.step(1e-3);
            replies
        };
        let mut rec = RecordingDrivers::new(world());
        let live = calls(&mut rec);
        let events = std::mem::take(&mut rec.log().borrow_mut().events);
        let text = serde_json::to_string(&events).expect("serializes");
        assert!(text.contains(r#""NaN""#) && text.contains(r#""-inf""#) && !text.contains("null"), "{text}");
        let back: Vec<DriverEvent> = serde_json::from_str(&text).expect("parses");
        assert_eq!(back.len(), events.len());
        for (a, b) in events.iter().zip(&back) {
            assert!(a.call.same_as(&b.call), "{:?} vs {:?}", a.call, b.call);
        }
        match &back[1].call {
            Call::ServoJointVelocities { qd: got } => {
                let bits = |v: &[f64]| v.iter().map(|x| if x.is_nan() { 0 } else { x.to_bits() }).collect::<Vec<_>>();
                assert_eq!(bits(got), bits(&qd), "every value, -0.0 and infinities included");
            }
            other => panic!("expected the joint velocities, got {other:?}"),
        }
        let mut replay = ReplayDrivers::new(rec.description().clone(), back.clone());
        assert_eq!(calls(&mut replay), live);
        assert_eq!(replay.divergence(), None);
        // Another value where NaN was recorded is a divergence.
        let mut replay = ReplayDrivers::new(rec.description().clone(), back);
        let finite = Twist { linear: Vector3::new(0.0, 0.0, 0.001), angular: Vector3::zeros() };
        assert!(replay.arm().expect("an arm").servo_twist(finite).is_err());
        assert!(replay.divergence().is_some());
    }

    /// Seed 004's rig: the liver phantom with the tool arm, tool IMU, ESU
    /// and landmark frame; the tool IMU reads NaN from 50 ms on.
    fn marking_world() -> Box<dyn Drivers> {
        use crate::sim::{Device, FaultKind, FaultSpec, SimWorld, presets};
        let mut spec = presets::liver_tumor_peak();
        spec.faults
            .push(FaultSpec { at_s: 0.05, kind: FaultKind::NanReading { device: Device::ToolImu, duration_s: 1.0 } });
        Box::new(SimWorld::new(spec).expect("the marking preset builds"))
    }

    /// A scripted client of the tool rig (and of the probe arm, whose calls
    /// must not be confused with the tool arm's): landmark touches, the
    /// tool's pose, Jacobian, IMU and ESU readings, the ESU switched and
    /// the tool commanded, per tick.
    fn tool_script(d: &mut dyn Drivers, ticks: u64) -> Vec<String> {
        let mut seen = vec![];
        if let Some(l) = d.landmarks() {
            seen.push(format!("{:?}", l.design()));
            for arm in 0..3 {
                seen.push(format!("{:?}", l.touch(arm, 1)));
            }
            seen.push(format!("{:?}", l.touch(1, 99)));
        }
        if let Some(e) = d.esu() {
            seen.push(format!("{:?} {}", e.set_output(true), e.rate_hz()));
        }
        for k in 0..ticks {
            if let Some(a) = d.arm() {
                seen.push(format!("{:?}", a.t_base_probe()));
            }
            if let Some(a) = d.tool_arm() {
                seen.push(format!("{} {:?} {:?}", a.dof(), a.limits(), a.t_flange_probe()));
                seen.push(format!("{:?}", a.t_base_flange()));
                seen.push(format!("{:?}", a.jacobian()));
                let t = a.t_base_probe();
                seen.push(format!("{t:?}"));
                if let Ok(t) = t {
                    seen.push(format!("{:?}", a.move_to_pose(t * Isometry3::translation(0.0, 0.0, 1e-4))));
                }
                if k % 5 == 0 {
                    seen.push(format!("{:?}", a.joint_positions()));
                    seen.push(format!("{:?}", a.hold()));
                }
            }
            if let Some(i) = d.tool_imu() {
                seen.push(format!("{:?} {}", i.reading(), i.rate_hz()));
            }
            if let Some(i) = d.imu() {
                seen.push(format!("{:?}", i.reading()));
            }
            if let Some(e) = d.esu() {
                seen.push(format!("{:?}", e.reading()));
            }
            d.step(1e-2);
        }
        if let Some(e) = d.esu() {
            seen.push(format!("{:?}", e.set_output(false)));
        }
        seen
    }

    /// The tool rig's calls are recorded as their own variants, through
    /// JSON (the tool IMU's NaN fault as its error, the description with the
    /// tool arm's and the landmark frame's constants), and replay as recorded.
    #[test]
    fn the_tool_rig_is_recorded_and_replays_through_json() {
        let mut rec = RecordingDrivers::new(marking_world());
        let live = tool_script(&mut rec, 12);
        let events = std::mem::take(&mut rec.log().borrow_mut().events);
        let devices: std::collections::BTreeSet<&str> = events.iter().map(|e| e.call.device()).collect();
        for d in ["arm", "imu", "tool_arm", "tool_imu", "esu", "landmarks"] {
            assert!(devices.contains(d), "{d} in {devices:?}");
        }
        assert!(events.iter().any(|e| matches!(e.call, Call::ToolMoveToPose { .. }) && e.call.is_command()));
        assert!(events.iter().any(|e| e.call == Call::EsuSetOutput { on: true } && e.call.is_command()));
        assert!(
            events.iter().any(|e| e.call == Call::ToolImuReading
                && matches!(e.reply.error(), Some(RecordedError::NonFinite { device, .. }) if device == "tool_imu")),
            "the NaN fault is recorded as the tool IMU's error"
        );
        let inner_dof = rec.tap.inner.tool_arm().expect("a tool arm").dof();
        let desc = rec.description();
        let tool = desc.tool_arm.as_ref().expect("the tool arm is described");
        assert_eq!(tool.dof, inner_dof);
        assert_ne!(Some(tool), desc.arm.as_ref(), "two arms, two descriptions");
        assert!(desc.landmarks.as_ref().is_some_and(|l| l.len() >= 3), "{:?}", desc.landmarks);
        assert!(desc.unrecorded().is_empty(), "{:?}", desc.unrecorded());
        let text = serde_json::to_string(&events).expect("serializes");
        assert!(text.contains(r#"{"method":"tool_move_to_pose","t_base_probe":"#), "{}", &text[..400]);
        let back: Vec<DriverEvent> = serde_json::from_str(&text).expect("parses");
        assert_eq!(back, events);
        let desc: RigDescription = serde_json::from_str(&serde_json::to_string(desc).expect("json")).expect("parses");
        assert_eq!(&desc, rec.description());
        let mut replay = ReplayDrivers::new(desc.clone(), back.clone());
        assert_eq!(tool_script(&mut replay, 12), live);
        assert_eq!(replay.divergence(), None);
        assert_eq!(replay.remaining(), 0);
        // The probe arm's pose where the tool arm's was recorded: a divergence naming both.
        let mut replay = ReplayDrivers::new(desc, back);
        let first_tool = events.iter().position(|e| e.call.device() == "tool_arm").expect("a tool arm call");
        for e in &events[..first_tool] {
            assert_eq!(e.tick, 0);
        }
        tool_script_prefix(&mut replay, first_tool);
        assert!(replay.arm().expect("an arm").t_base_flange().is_err());
        let d = replay.divergence().expect("diverged");
        assert_eq!(d.expected.as_ref().map(|(_, c)| c), Some(&Call::ToolTBaseFlange), "{d}");
        assert!(d.to_string().contains("expected ToolTBaseFlange, got TBaseFlange"), "{d}");
    }

    /// The calls of [`tool_script`] before its first tool arm call, on tick 0.
    fn tool_script_prefix(d: &mut ReplayDrivers, n: usize) {
        let mut made = 0;
        let l = d.landmarks().expect("landmarks");
        for arm in 0..3 {
            let _ = l.touch(arm, 1);
        }
        let _ = l.touch(1, 99);
        made += 4;
        let _ = d.esu().expect("an ESU").set_output(true);
        let _ = d.arm().expect("an arm").t_base_probe();
        made += 2;
        assert_eq!(made, n, "the script's calls before the tool arm's");
        assert_eq!(d.divergence(), None);
    }

    /// Every new reply round-trips JSON bit for bit, NaN and infinities
    /// included (as strings, never null).
    #[test]
    fn the_tool_rigs_replies_round_trip_non_finite_values() {
        let stamp = StampRec { t_s: 1.5, seq: 7 };
        let nan_pose = Pose { translation_m: [f64::NAN, 0.1, -0.0], rotation_xyzw: [0.0, 0.0, f64::INFINITY, 1.0] };
        let events = vec![
            DriverEvent {
                tick: 3,
                call: Call::EsuReading,
                reply: Reply::Esu(Ok(EsuRec {
                    stamp,
                    voltage_v: f64::NAN,
                    current_a: f64::NEG_INFINITY,
                    power_set_w: 30.0,
                    active: true,
                })),
            },
            DriverEvent {
                tick: 3,
                call: Call::LandmarkTouch { arm: 1, index: 4 },
                reply: Reply::Point(Ok(PointRec { position_m: [f64::NAN, f64::INFINITY, 1e-300] })),
            },
            DriverEvent { tick: 3, call: Call::ToolTBaseProbe, reply: Reply::Pose(Ok(nan_pose)) },
            DriverEvent {
                tick: 4,
                call: Call::ToolImuReading,
                reply: Reply::Imu(Ok(ImuRec {
                    stamp,
                    gravity_probe_m_s2: [f64::NAN; 3],
                    angular_rate_probe_rad_s: [0.0, -0.0, f64::INFINITY],
                })),
            },
            DriverEvent {
                tick: 4,
                call: Call::ToolJointPositions,
                reply: Reply::Joints(Ok(JointsRec { stamp, q: vec![f64::NAN, 0.5] })),
            },
            DriverEvent {
                tick: 4,
                call: Call::ToolMoveToPose { t_base_probe: nan_pose },
                reply: Reply::Done(Err(RecordedError::NonFinite { device: "tool_arm".into(), what: "target".into() })),
            },
            DriverEvent {
                tick: 4,
                call: Call::ToolServoTwist { linear_m_s: [f64::NAN, 0.0, 1.0], angular_rad_s: [0.0; 3] },
                reply: Reply::Done(Ok(())),
            },
            DriverEvent {
                tick: 4,
                call: Call::ToolServoJointVelocities { qd: vec![f64::NEG_INFINITY, f64::NAN] },
                reply: Reply::Done(Ok(())),
            },
            DriverEvent { tick: 5, call: Call::EsuSetOutput { on: false }, reply: Reply::Done(Ok(())) },
            DriverEvent {
                tick: 5,
                call: Call::EsuReading,
                reply: Reply::Esu(Err(RecordedError::Silent {
                    device: "esu".into(),
                    last_s: 1.0,
                    silent_for_s: f64::NAN,
                })),
            },
        ];
        let text = serde_json::to_string(&events).expect("serializes");
        // No float is null (a command's Ok(()) is).
        let floats = text.replace(r#"{"Ok":null}"#, "");
        assert!(floats.contains(r#""NaN""#) && floats.contains(r#""-inf""#) && !floats.contains("null"), "{text}");
        let back: Vec<DriverEvent> = serde_json::from_str(&text).expect("parses");
        // Bit for bit (NaN as NaN): the same text again, and each call the same as recorded.
        assert_eq!(serde_json::to_string(&back).expect("serializes"), text);
        for (a, b) in events.iter().zip(&back) {
            assert!(a.call.same_as(&b.call), "{:?} vs {:?}", a.call, b.call);
        }
        match &back[1].reply {
            Reply::Point(Ok(p)) => {
                assert!(p.position_m[0].is_nan() && p.position_m[1] == f64::INFINITY && p.position_m[2] == 1e-300)
            }
            other => panic!("expected the touch's point, got {other:?}"),
        }
        // A tool call is not its probe arm twin, NaN arguments or not.
        assert!(!Call::MoveToPose { t_base_probe: nan_pose }.same_as(&back[5].call));
        assert!(Call::MoveToPose { t_base_probe: nan_pose }.on_tool_arm().same_as(&back[5].call));
        // A description without the tool rig writes none of its fields, and
        // one written before they existed reads back as a rig without it.
        let plain = RigDescription { capabilities: vec!["arm".into()], ..RigDescription::default() };
        let text = serde_json::to_string(&plain).expect("json");
        assert!(!text.contains("tool") && !text.contains("esu") && !text.contains("landmarks"), "{text}");
        let old = r#"{"capabilities":["arm","tool_arm","esu"],"start_time_s":0.0,"arm":null,"probe":null,"force_rate_hz":null,"fsr_rate_hz":null,"imu_rate_hz":null}"#;
        let old: RigDescription = serde_json::from_str(old).expect("an old description reads");
        assert_eq!(old.tool_arm, None);
        assert_eq!(old.unrecorded(), ["tool_arm", "esu"]);
    }

    #[test]
    fn another_command_is_a_divergence_not_a_panic() {
        let mut rec = RecordingDrivers::new(world());
        script(&mut rec, 5);
        let events = std::mem::take(&mut rec.log().borrow_mut().events);
        let mut replay = ReplayDrivers::new(rec.description().clone(), events);
        let arm = replay.arm().expect("an arm");
        assert!(arm.t_base_probe().is_ok());
        assert!(arm.external_wrench().is_ok());
        let other = Twist { linear: Vector3::new(0.0, 0.0, 0.003), angular: Vector3::zeros() };
        assert!(arm.servo_twist(other).is_err());
        let d = replay.divergence().expect("diverged").clone();
        assert_eq!(d.tick, 0);
        assert!(matches!(d.expected, Some((0, Call::ServoTwist { .. }))));
        assert!(matches!(d.got, Some(Call::ServoTwist { linear_m_s: [_, _, z], .. }) if z == 0.003));
        assert!(d.to_string().contains("tick 0"), "{d}");
        // Everything after fails too, and stepping on is safe.
        assert!(replay.probe().expect("a probe").latest_bmode().is_err());
        replay.step(1e-3);
    }
}
