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

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Matrix6xX, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use sonotree_engine::value::Image;

use crate::{
    Arm, ArmLimits, DriverError, Drivers, ForceSensor, Frame, Fsr, FsrReading, ImageGeometry, Imu, ImuReading,
    JointReading, Probe, Stamp, SurfaceCamera, SurfaceScan, Twist, Wrench, WrenchReading,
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
}

impl Call {
    /// The same call as recorded: `==`, except that NaN arguments match NaN.
    pub fn same_as(&self, other: &Call) -> bool {
        use floats::same;
        match (self, other) {
            (Call::MoveToPose { t_base_probe: a }, Call::MoveToPose { t_base_probe: b }) => {
                same(&a.translation_m, &b.translation_m) && same(&a.rotation_xyzw, &b.rotation_xyzw)
            }
            (
                Call::ServoTwist { linear_m_s: la, angular_rad_s: wa },
                Call::ServoTwist { linear_m_s: lb, angular_rad_s: wb },
            ) => same(la, lb) && same(wa, wb),
            (Call::ServoJointVelocities { qd: a }, Call::ServoJointVelocities { qd: b }) => same(a, b),
            _ => self == other,
        }
    }

    /// Commands change the world; the rest are readings.
    pub fn is_command(&self) -> bool {
        matches!(
            self,
            Call::MoveToPose { .. } | Call::ServoTwist { .. } | Call::ServoJointVelocities { .. } | Call::Hold
        )
    }

    /// The device the call addresses.
    pub fn device(&self) -> &'static str {
        match self {
            Call::LatestBmode | Call::LatestBmodeStamp | Call::LatestDoppler | Call::LatestXplane => "probe",
            Call::Wrench => "force",
            Call::FsrForce => "fsr",
            Call::ImuReading => "imu",
            Call::SurfaceCapture => "camera",
            _ => "arm",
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

/// Devices a recording passes through without recording their calls.
pub const NOT_RECORDED: [&str; 4] =
    [crate::capability::TOOL_ARM, crate::capability::TOOL_IMU, crate::capability::ESU, crate::capability::LANDMARKS];

/// `DriverError` names devices and quantities by `&'static str`; strings read
/// back from a file (or another process) are leaked once per distinct text
/// (a handful per rig).
pub fn intern(s: &str) -> &'static str {
    const KNOWN: [&str; 6] = ["arm", "probe", "force", "fsr", "imu", "camera"];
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
}

impl RigDescription {
    /// The arm's joint count; 0 for a rig without an arm.
    fn arm_dof(&self) -> usize {
        self.arm.as_ref().map_or(0, |a| a.dof)
    }

    /// The probe mounting; identity for a rig without an arm.
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.arm.as_ref().map_or_else(Isometry3::identity, |a| a.t_flange_probe.to_isometry())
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

impl RigDescription {
    /// Read the constant properties of a live rig.
    pub fn of(d: &mut dyn Drivers) -> RigDescription {
        let capabilities = d.capabilities().into_iter().map(String::from).collect();
        let start_time_s = d.time_s();
        let arm = d.arm().map(|a| {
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
        });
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
        }
    }

    fn arm_limits(&self) -> ArmLimits {
        match &self.arm {
            Some(a) => ArmLimits {
                q_min: a.q_min.clone(),
                q_max: a.q_max.clone(),
                qd_max: a.qd_max.clone(),
                max_linear_speed: a.max_linear_speed_m_s,
                max_angular_speed: a.max_angular_speed_rad_s,
            },
            None => ArmLimits {
                q_min: vec![],
                q_max: vec![],
                qd_max: vec![],
                max_linear_speed: 0.0,
                max_angular_speed: 0.0,
            },
        }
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
struct Tap {
    inner: Box<dyn Drivers>,
    log: SharedLog,
    desc: RigDescription,
    arm_limits: ArmLimits,
}

impl RecordingDrivers {
    /// Wrap `inner`; logging is on.
    pub fn new(mut inner: Box<dyn Drivers>) -> RecordingDrivers {
        let desc = RigDescription::of(inner.as_mut());
        let arm_limits = desc.arm_limits();
        let log = Rc::new(RefCell::new(CallLog { tick: 0, enabled: true, events: Vec::with_capacity(64) }));
        RecordingDrivers { tap: Tap { inner, log, desc, arm_limits } }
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
        self.push(call, Reply::Done(map_result(&r, |_| ())));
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
        if self.tap.inner.imu().is_some() { Some(&mut self.tap) } else { None }
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        if self.tap.inner.camera().is_some() { Some(&mut self.tap) } else { None }
    }
    // Seed 004's tool rig is passed through unrecorded (see NOT_RECORDED).
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        self.tap.inner.tool_arm()
    }
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        self.tap.inner.tool_imu()
    }
    fn esu(&mut self) -> Option<&mut dyn crate::Esu> {
        self.tap.inner.esu()
    }
    fn landmarks(&mut self) -> Option<&mut dyn crate::LandmarkFrame> {
        self.tap.inner.landmarks()
    }
    fn capabilities(&self) -> Vec<&'static str> {
        self.tap.inner.capabilities()
    }
}

impl Arm for Tap {
    fn dof(&self) -> usize {
        self.desc.arm_dof()
    }
    fn limits(&self) -> &ArmLimits {
        &self.arm_limits
    }
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.desc.t_flange_probe()
    }
    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.joint_positions());
        self.push(Call::JointPositions, Reply::Joints(map_result(&r, joints_rec)));
        r
    }
    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.t_base_flange());
        self.push(Call::TBaseFlange, Reply::Pose(map_result(&r, Pose::from_isometry)));
        r
    }
    fn t_base_probe(&mut self) -> Result<Isometry3<f64>, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.t_base_probe());
        self.push(Call::TBaseProbe, Reply::Pose(map_result(&r, Pose::from_isometry)));
        r
    }
    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.jacobian());
        self.push(Call::Jacobian, Reply::Matrix(map_result(&r, matrix_rec)));
        r
    }
    fn probe_jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.probe_jacobian());
        self.push(Call::ProbeJacobian, Reply::Matrix(map_result(&r, matrix_rec)));
        r
    }
    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.external_wrench());
        self.push(Call::ExternalWrench, Reply::Wrench(map_result(&r, wrench_rec)));
        r
    }
    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.move_to_pose(t_base_probe));
        self.done(Call::MoveToPose { t_base_probe: Pose::from_isometry(&t_base_probe) }, r)
    }
    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.servo_twist(twist));
        let (l, w) = (twist.linear, twist.angular);
        self.done(Call::ServoTwist { linear_m_s: [l.x, l.y, l.z], angular_rad_s: [w.x, w.y, w.z] }, r)
    }
    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.servo_joint_velocities(qd));
        self.done(Call::ServoJointVelocities { qd: qd.to_vec() }, r)
    }
    fn hold(&mut self) -> Result<(), DriverError> {
        let r = self.inner.arm().ok_or(absent("arm")).and_then(|a| a.hold());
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

impl Imu for Tap {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        let r = self.inner.imu().ok_or(absent("imu")).and_then(|i| i.reading());
        self.push(
            Call::ImuReading,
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
        self.desc.imu_rate_hz.unwrap_or(0.0)
    }
}

impl SurfaceCamera for Tap {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        let r = self.inner.camera().ok_or(absent("camera")).and_then(|c| c.capture());
        self.push(
            Call::SurfaceCapture,
            Reply::Surface(map_result(&r, |s| SurfaceRec {
                stamp: s.stamp.into(),
                points_m: s.points_base.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
                view: [s.view_base.x, s.view_base.y, s.view_base.z],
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

/// A rig that answers from a recorded log. After the first divergence every
/// call fails with [`DriverError::NotAvailable`].
pub struct ReplayDrivers {
    desc: RigDescription,
    arm_limits: ArmLimits,
    capabilities: Vec<&'static str>,
    events: Vec<DriverEvent>,
    cursor: usize,
    tick: u64,
    time_s: f64,
    divergence: Option<Divergence>,
}

const DIVERGED: &str = "recorded reply (the replay left the recorded sequence)";

impl ReplayDrivers {
    /// A replay of `events` (in call order) on a rig described by `desc`.
    pub fn new(desc: RigDescription, events: Vec<DriverEvent>) -> ReplayDrivers {
        let arm_limits = desc.arm_limits();
        let capabilities = desc.capabilities.iter().map(|c| intern(c)).collect();
        let time_s = desc.start_time_s;
        ReplayDrivers { desc, arm_limits, capabilities, events, cursor: 0, tick: 0, time_s, divergence: None }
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
        let mut shared: Option<Arc<Image>> = None;
        let mut n = 0;
        for e in self.events.iter_mut().filter(|e| &e.call == call) {
            let f = match &mut e.reply {
                Reply::Frame(Ok(f)) => f,
                Reply::Xplane(Ok(pair)) => &mut pair[index.min(1)],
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

    fn done(&mut self, call: Call) -> Result<(), DriverError> {
        match self.next(call) {
            Some(Reply::Done(r)) => r.map_err(|e| (&e).into()),
            _ => Err(Self::diverged("arm")),
        }
    }

    fn pose(&mut self, call: Call) -> Result<Isometry3<f64>, DriverError> {
        match self.next(call) {
            Some(Reply::Pose(r)) => r.map(|p| p.to_isometry()).map_err(|e| (&e).into()),
            _ => Err(Self::diverged("arm")),
        }
    }

    fn matrix(&mut self, call: Call) -> Result<Matrix6xX<f64>, DriverError> {
        match self.next(call) {
            Some(Reply::Matrix(Ok(m))) if m.column_major.len() == 6 * m.ncols => {
                Ok(Matrix6xX::from_vec(m.column_major))
            }
            Some(Reply::Matrix(Ok(_))) => {
                Err(DriverError::NotAvailable { device: "arm", what: "a well-formed Jacobian" })
            }
            Some(Reply::Matrix(Err(e))) => Err((&e).into()),
            _ => Err(Self::diverged("arm")),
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
        if self.desc.imu_rate_hz.is_some() { Some(self) } else { None }
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        if self.desc.camera { Some(self) } else { None }
    }
    fn capabilities(&self) -> Vec<&'static str> {
        self.capabilities.clone()
    }
}

impl Arm for ReplayDrivers {
    fn dof(&self) -> usize {
        self.desc.arm_dof()
    }
    fn limits(&self) -> &ArmLimits {
        &self.arm_limits
    }
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.desc.t_flange_probe()
    }
    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        match self.next(Call::JointPositions) {
            Some(Reply::Joints(r)) => {
                r.map(|j| JointReading { stamp: j.stamp.into(), q: j.q }).map_err(|e| (&e).into())
            }
            _ => Err(Self::diverged("arm")),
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
        self.wrench_of(Call::ExternalWrench, "arm")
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

impl Imu for ReplayDrivers {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        match self.next(Call::ImuReading) {
            Some(Reply::Imu(r)) => r
                .map(|i| ImuReading {
                    stamp: i.stamp.into(),
                    gravity_probe: Vector3::from(i.gravity_probe_m_s2),
                    angular_rate_probe: Vector3::from(i.angular_rate_probe_rad_s),
                })
                .map_err(|e| (&e).into()),
            _ => Err(Self::diverged("imu")),
        }
    }
    fn rate_hz(&self) -> f64 {
        self.desc.imu_rate_hz.unwrap_or(0.0)
    }
}

impl SurfaceCamera for ReplayDrivers {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        match self.next(Call::SurfaceCapture) {
            Some(Reply::Surface(r)) => r
                .map(|s| SurfaceScan {
                    stamp: s.stamp.into(),
                    points_base: s.points_m.chunks_exact(3).map(|c| nalgebra::Point3::new(c[0], c[1], c[2])).collect(),
                    view_base: nalgebra::Unit::new_normalize(Vector3::from(s.view)),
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
