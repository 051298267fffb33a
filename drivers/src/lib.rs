//! sonotree-drivers: the driver traits of sonotree, shaped like the real devices
//! (arm, ultrasound probe, force sensor, FSR, IMU), and their backends. The
//! traits know nothing about behaviour trees; the simulator ([`sim`]) is one
//! backend, real hardware over IPC and recorded logs are others.
//!
//! Conventions: SI units (m, s, N, rad), `f64`, poses as
//! `nalgebra::Isometry3<f64>` named `t_a_b` = pose of frame b in frame a.
//!
//! Frames:
//! - `base`: the robot base.
//! - `flange`: the arm's last link (tool flange), from forward kinematics.
//! - `probe`: the probe face centre; z along the beam (into tissue), x along the
//!   array (image columns), y = z x x (elevation, the image-plane normal).
//! - `image`: origin at the top-left pixel corner, x along columns, y along rows
//!   (depth); see [`ImageGeometry::t_probe_image`].
//!
//! Every reading carries a [`Stamp`] (driver clock in seconds and a sequence
//! number that increases with every new reading), so a consumer can tell a
//! stale reading from a fresh one. Every reading method returns
//! `Result<_, DriverError>`: a driver that has fallen silent returns
//! [`DriverError::Silent`], and a non-finite value is returned as
//! [`DriverError::NonFinite`], never as data.

pub mod arm;
pub mod camera;
pub mod error;
pub mod esu;
pub mod force;
pub mod fsr;
pub mod imu;
pub mod probe;
pub mod record;
pub mod sim;
pub mod truth;

pub use arm::{Arm, ArmLimits, JointReading, shift_jacobian};
pub use camera::{SurfaceCamera, SurfaceScan};
pub use error::DriverError;
pub use esu::{Esu, EsuReading, LandmarkFrame};
pub use force::{ForceSensor, WrenchReading};
pub use fsr::{Fsr, FsrReading};
pub use imu::{Imu, ImuReading};
pub use probe::{Frame, ImageGeometry, Probe};
pub use truth::{GroundTruth, SurfaceShape, TruthFacts, VesselFacts, VesselKind, VesselSection, VesselTruth};

use nalgebra::Vector3;

/// When a reading was taken: driver clock and sequence number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamp {
    /// Driver clock, seconds.
    pub t_s: f64,
    /// Increases by one with every new reading of this stream.
    pub seq: u64,
}

/// A force and torque; which point and frame is said where it is used.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// N.
    pub force: Vector3<f64>,
    /// N m.
    pub torque: Vector3<f64>,
}

/// A linear and angular velocity; which point and frame is said where it is used.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// m/s.
    pub linear: Vector3<f64>,
    /// rad/s.
    pub angular: Vector3<f64>,
}

/// Capability names, as procedures list them under `requires:`.
pub mod capability {
    pub const ARM: &str = "arm";
    pub const PROBE: &str = "probe";
    pub const FORCE: &str = "force";
    pub const FSR: &str = "fsr";
    pub const IMU: &str = "imu";
    pub const CAMERA: &str = "camera";
    pub const TOOL_ARM: &str = "tool_arm";
    pub const TOOL_IMU: &str = "tool_imu";
    pub const ESU: &str = "esu";
    pub const LANDMARKS: &str = "landmarks";
}

/// A rig: the set of devices a procedure runs against. (`Any` lets the run
/// report reach the simulator's ground truth; skills never downcast, as
/// skills/tests/no_ground_truth.rs checks.) Every device but the clock is
/// optional (`None` by default): seed 004's rig adds a second arm with its
/// own IMU, an electrosurgical unit, a stereo camera and a landmark frame.
pub trait Drivers: std::any::Any {
    /// Advance the backend by `dt` seconds: a world step in simulation, a no-op
    /// for real hardware (whose clock runs by itself).
    fn step(&mut self, dt: f64);
    /// The driver clock, seconds.
    fn time_s(&self) -> f64;
    fn arm(&mut self) -> Option<&mut dyn Arm> {
        None
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        None
    }
    fn force(&mut self) -> Option<&mut dyn ForceSensor> {
        None
    }
    fn fsr(&mut self) -> Option<&mut dyn Fsr> {
        None
    }
    fn imu(&mut self) -> Option<&mut dyn Imu> {
        None
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        None
    }
    /// The second arm (seed 004: the electrosurgical tool's PSM); its TCP is the tool tip.
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        None
    }
    /// The IMU on the tool.
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        None
    }
    fn esu(&mut self) -> Option<&mut dyn Esu> {
        None
    }
    fn landmarks(&mut self) -> Option<&mut dyn LandmarkFrame> {
        None
    }
    /// Names from [`capability`] of the devices this rig has.
    fn capabilities(&self) -> Vec<&'static str>;
}
