//! The messages of the driver protocol: plain `#[repr(C)]` data, no
//! pointers, no padding left implicit, so that a driver in C, C++ or Python
//! (ctypes) lays them out the same way. Every message starts with
//! `version: u32`; a receiver rejects any other version.
//!
//! Conventions: SI units, `f64`; poses as `[x, y, z, qx, qy, qz, qw]` (metres,
//! unit quaternion) named like the frames (`t_base_flange`); stamps in
//! seconds on the driver's clock with a sequence number that grows by one
//! per new reading of the stream.
//!
//! The type names (`#[type_name]`) are what iceoryx2 compares when a
//! process opens a service: a foreign driver declares the same names (see
//! the README's "Writing a driver" section).

use iceoryx2::prelude::ZeroCopySend;

/// The protocol version every message carries. 3: a `truth/state` section
/// says whether its vessel meets another in the image. 4: a surface capture
/// is in the landmark frame, no longer in the probe arm's base frame.
pub const PROTOCOL_VERSION: u32 = 4;
/// Joints an arm message has room for (the 7-DoF iiwa fits; unused entries are 0).
pub const MAX_JOINTS: usize = 8;
/// Bytes of text in a command acknowledgement's `detail`.
pub const DETAIL_BYTES: usize = 192;
/// Largest frame a probe stream carries: 1024 x 1024 RGB.
pub const MAX_FRAME_BYTES: usize = 1024 * 1024 * 3;

/// A pose `[x, y, z, qx, qy, qz, qw]`.
pub type PoseArray = [f64; 7];

/// What an arm offers: constant for the life of the driver (history 1, so an
/// engine that starts later still gets it).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::ArmInfo")]
pub struct ArmInfo {
    pub version: u32,
    /// Joints in use (<= MAX_JOINTS).
    pub dof: u32,
    pub q_min: [f64; MAX_JOINTS],
    pub q_max: [f64; MAX_JOINTS],
    pub qd_max: [f64; MAX_JOINTS],
    /// m/s.
    pub max_linear_speed: f64,
    /// rad/s.
    pub max_angular_speed: f64,
    /// The probe mounting (calibration).
    pub t_flange_probe: PoseArray,
    /// Period of `arm/state`, s.
    pub state_period_s: f64,
    /// A reading older than this is stale (the driver's freshness bound), s.
    pub silent_after_s: f64,
    /// 1 when the arm advances only on engine ticks (lockstep, answered on `clock/step_done`).
    pub stepped: u32,
    pub _reserved: u32,
}

/// The arm's state after a control period: encoders, forward kinematics, the
/// Jacobian and the joint-torque wrench estimate. A reading the driver could
/// not take has its `*_valid` flag 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::ArmState")]
pub struct ArmState {
    pub version: u32,
    pub dof: u32,
    pub joints_seq: u64,
    pub joints_stamp_s: f64,
    pub q: [f64; MAX_JOINTS],
    /// Forward kinematics from `q`.
    pub t_base_flange: PoseArray,
    /// Geometric Jacobian at `q`, 6 x dof, column-major, base frame, linear
    /// rows first, reference point the flange origin.
    pub jacobian: [f64; 6 * MAX_JOINTS],
    pub wrench_seq: u64,
    pub wrench_stamp_s: f64,
    /// External force on the probe, base frame, N.
    pub wrench_force: [f64; 3],
    /// External torque about the probe origin, base frame, N m.
    pub wrench_torque: [f64; 3],
    pub joints_valid: u32,
    pub wrench_valid: u32,
}

/// [`ArmCommand::kind`] values.
pub mod command_kind {
    pub const MOVE_TO_POSE: u32 = 1;
    pub const SERVO_TWIST: u32 = 2;
    pub const SERVO_JOINT_VELOCITIES: u32 = 3;
    pub const HOLD: u32 = 4;
}

/// A command from the engine to the arm. The driver answers every command
/// with a [`CommandAck`] carrying the same `seq` and `run_id`, and carries out
/// only the commands of the engine it follows (see [`EngineTick::run_id`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::ArmCommand")]
pub struct ArmCommand {
    pub version: u32,
    /// One of [`command_kind`].
    pub kind: u32,
    pub seq: u64,
    /// The sending engine's run id.
    pub run_id: u64,
    /// MOVE_TO_POSE: target pose of the probe in the base frame.
    pub t_base_probe: PoseArray,
    /// SERVO_TWIST: probe-origin velocity, base frame: linear (m/s) then angular (rad/s).
    pub twist: [f64; 6],
    /// SERVO_JOINT_VELOCITIES: rad/s (or m/s), first `n_qd` entries.
    pub qd: [f64; MAX_JOINTS],
    pub n_qd: u32,
    pub _reserved: u32,
}

/// [`CommandAck::code`] values: the driver error kinds.
pub mod ack_code {
    pub const OK: u32 = 0;
    pub const SILENT: u32 = 1;
    pub const NON_FINITE: u32 = 2;
    pub const LIMIT_VIOLATION: u32 = 3;
    pub const UNREACHABLE: u32 = 4;
    pub const INVALID_COMMAND: u32 = 5;
    pub const NOT_AVAILABLE: u32 = 6;
}

/// The arm's answer to a command.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::CommandAck")]
pub struct CommandAck {
    pub version: u32,
    /// One of [`ack_code`].
    pub code: u32,
    /// The `seq` of the command answered.
    pub command_seq: u64,
    /// The `run_id` of the command answered.
    pub run_id: u64,
    /// LIMIT_VIOLATION: the joint, or -1.
    pub joint: i32,
    pub _reserved: u32,
    /// SILENT: the last reading's time and how long the device has been silent, s.
    pub silent_last_s: f64,
    pub silent_for_s: f64,
    /// Why, as UTF-8, NUL-padded (empty when OK).
    pub detail: [u8; DETAIL_BYTES],
}

/// Rate and freshness of a sensor stream (force, FSR, IMU; history 1).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::SensorInfo")]
pub struct SensorInfo {
    pub version: u32,
    /// 1 when the sensor advances only on engine ticks.
    pub stepped: u32,
    pub rate_hz: f64,
    pub silent_after_s: f64,
}

/// A six-axis force/torque reading: force on the probe, base frame, torque
/// about the probe origin.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::Wrench")]
pub struct WrenchMsg {
    pub version: u32,
    pub _reserved: u32,
    pub seq: u64,
    pub stamp_s: f64,
    pub force_n: [f64; 3],
    pub torque_nm: [f64; 3],
}

/// A force-sensitive resistor reading, N.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::Fsr")]
pub struct FsrMsg {
    pub version: u32,
    pub _reserved: u32,
    pub seq: u64,
    pub stamp_s: f64,
    pub force_n: f64,
}

/// An IMU reading in the probe frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::Imu")]
pub struct ImuMsg {
    pub version: u32,
    pub _reserved: u32,
    pub seq: u64,
    pub stamp_s: f64,
    /// m/s^2.
    pub gravity_probe: [f64; 3],
    /// rad/s.
    pub angular_rate_probe: [f64; 3],
}

/// The probe's image geometry and frame rates (history 1).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::ProbeInfo")]
pub struct ProbeInfo {
    pub version: u32,
    pub width_px: u32,
    pub height_px: u32,
    /// 1 when the probe serves `probe/xplane` (matrix probes).
    pub xplane: u32,
    /// Pixel size across the array, then in depth, m.
    pub spacing_m: [f64; 2],
    pub width_m: f64,
    pub depth_m: f64,
    pub bmode_rate_hz: f64,
    /// 0 when the scanner has no colour Doppler.
    pub doppler_rate_hz: f64,
    pub silent_after_s: f64,
    /// 1 when the probe advances only on engine ticks.
    pub stepped: u32,
    pub _reserved: u32,
}

/// The header of a frame; the pixels are the sample's `[u8]` payload, row
/// by row, `channels` bytes a pixel (1: grey, 3: RGB).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::FrameHeader")]
pub struct FrameHeader {
    pub version: u32,
    pub width_px: u32,
    pub height_px: u32,
    pub channels: u32,
    pub seq: u64,
    pub stamp_s: f64,
    pub spacing_m: [f64; 2],
}

/// The engine's tick: its heartbeat, and in lockstep the order to advance
/// the world by `dt_s`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::EngineTick")]
pub struct EngineTick {
    pub version: u32,
    /// 1 on the last message of a run: the engine has finished and leaves.
    pub finished: u32,
    pub tick: u64,
    /// Engine time after this tick, s.
    pub t_s: f64,
    pub dt_s: f64,
    /// Random, non-zero, one per engine run: a driver follows the first
    /// engine it hears and ignores ticks and commands of any other until
    /// that one finishes or falls silent for the driver's watchdog.
    pub run_id: u64,
}

/// A stepped driver's answer to an [`EngineTick`]: every reading of the new
/// instant has been published. `tick` is the engine tick answered; the first
/// message, sent before any tick (history 1), has `ready` 1 and tick 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::StepDone")]
pub struct StepDone {
    pub version: u32,
    pub ready: u32,
    pub tick: u64,
    /// Driver clock after the step, s.
    pub t_s: f64,
    /// The `run_id` of the tick answered.
    pub run_id: u64,
}

/// Landmarks a landmark frame's info has room for.
pub const MAX_LANDMARKS: usize = 16;
/// Most points one surface capture carries.
pub const MAX_SURFACE_POINTS: usize = 1 << 16;

/// An electrosurgical unit's output reading (`esu/reading`; its rate and
/// freshness on `esu/info`, a [`SensorInfo`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::Esu")]
pub struct EsuMsg {
    pub version: u32,
    /// 1 while the output is on.
    pub active: u32,
    pub seq: u64,
    pub stamp_s: f64,
    /// Output voltage and current, RMS: V, A.
    pub voltage_v: f64,
    pub current_a: f64,
    /// The power setting, W.
    pub power_set_w: f64,
}

/// The engine switching the ESU's output (`esu/command`, one publisher),
/// answered by a [`CommandAck`] on `esu/ack` with the same `seq` and `run_id`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::EsuCommand")]
pub struct EsuCommand {
    pub version: u32,
    /// 1: output on; 0: off.
    pub on: u32,
    pub seq: u64,
    pub run_id: u64,
}

/// A landmark frame's design (`landmarks/info`, history 1): its landmarks
/// in the frame's own coordinates, m.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::LandmarkInfo")]
pub struct LandmarkInfo {
    pub version: u32,
    /// Landmarks in use (<= MAX_LANDMARKS).
    pub count: u32,
    pub design_m: [[f64; 3]; MAX_LANDMARKS],
}

/// The engine asking where an arm's tip reads on a landmark
/// (`landmarks/request`, one publisher), answered on `landmarks/reply`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::LandmarkTouch")]
pub struct LandmarkTouch {
    pub version: u32,
    /// 0: the probe arm; 1: the tool arm.
    pub arm: u32,
    pub seq: u64,
    pub run_id: u64,
    pub index: u32,
    pub _reserved: u32,
}

/// The answer to a [`LandmarkTouch`]: the tip as that arm's kinematics
/// read it, its base frame, m (when `ack.code` is OK).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::LandmarkReply")]
pub struct LandmarkReply {
    pub ack: CommandAck,
    pub point_m: [f64; 3],
}

/// A surface camera (`camera/info`, history 1). Captures are on request,
/// so it declares no rate.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::CameraInfo")]
pub struct CameraInfo {
    pub version: u32,
    /// 1 when the camera's clock is the engine's ticks (its stamps are simulated time).
    pub stepped: u32,
    /// Most points one capture of this driver carries (<= MAX_SURFACE_POINTS).
    pub max_points: u64,
}

/// The engine asking for one capture (`camera/request`, one publisher),
/// answered on `camera/scan`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::CaptureRequest")]
pub struct CaptureRequest {
    pub version: u32,
    pub _reserved: u32,
    pub seq: u64,
    pub run_id: u64,
}

/// The header of a capture on `camera/scan`; the points are the sample's
/// payload (`[SurfacePoint]`, at most MAX_SURFACE_POINTS), base frame, m.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree::ScanHeader")]
pub struct ScanHeader {
    pub ack: CommandAck,
    /// The capture's stamp (when `ack.code` is OK).
    pub seq: u64,
    pub stamp_s: f64,
    /// From the surface towards the camera, landmark frame (unit).
    pub view_ref: [f64; 3],
}

/// Room for a loan's header before it is written (iceoryx2 asks for one).
impl Default for ScanHeader {
    fn default() -> ScanHeader {
        let ack = CommandAck {
            version: PROTOCOL_VERSION,
            code: ack_code::OK,
            command_seq: 0,
            run_id: 0,
            joint: -1,
            _reserved: 0,
            silent_last_s: 0.0,
            silent_for_s: 0.0,
            detail: [0; DETAIL_BYTES],
        };
        ScanHeader { ack, seq: 0, stamp_s: 0.0, view_ref: [0.0; 3] }
    }
}

/// One surface point of a capture, m.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sonotree::SurfacePoint")]
pub struct SurfacePoint {
    pub p: [f64; 3],
}

/// `text` as a NUL-padded detail field (cut at a character boundary).
pub fn detail_bytes(text: &str) -> [u8; DETAIL_BYTES] {
    let mut out = [0u8; DETAIL_BYTES];
    let mut end = text.len().min(DETAIL_BYTES);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// A detail field as text (up to the first NUL; invalid UTF-8 replaced).
pub fn detail_text(bytes: &[u8; DETAIL_BYTES]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(DETAIL_BYTES);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layouts a foreign driver must reproduce (tests/interop/sonotree_ipc.py
    /// declares the same sizes).
    #[test]
    fn sizes_are_fixed() {
        assert_eq!(size_of::<ArmInfo>(), 8 + 3 * 64 + 16 + 56 + 16 + 8);
        assert_eq!(size_of::<ArmCommand>(), 24 + 56 + 48 + 64 + 8);
        assert_eq!(size_of::<CommandAck>(), 48 + DETAIL_BYTES);
        assert_eq!(size_of::<WrenchMsg>(), 24 + 48);
        assert_eq!(size_of::<FrameHeader>(), 16 + 16 + 16);
        assert_eq!(size_of::<EngineTick>(), 40);
        assert_eq!(size_of::<StepDone>(), 32);
        assert_eq!(size_of::<EsuMsg>(), 48);
        assert_eq!(size_of::<EsuCommand>(), 24);
        assert_eq!(size_of::<LandmarkInfo>(), 8 + 24 * MAX_LANDMARKS);
        assert_eq!(size_of::<LandmarkTouch>(), 32);
        assert_eq!(size_of::<LandmarkReply>(), 48 + DETAIL_BYTES + 24);
        assert_eq!(size_of::<ScanHeader>(), 48 + DETAIL_BYTES + 40);
    }

    #[test]
    fn detail_round_trips_and_cuts_at_a_char_boundary() {
        assert_eq!(detail_text(&detail_bytes("joint 3 past its limit")), "joint 3 past its limit");
        let long = "é".repeat(200);
        let cut = detail_text(&detail_bytes(&long));
        assert!(cut.len() <= DETAIL_BYTES && cut.chars().all(|c| c == 'é'));
    }
}
