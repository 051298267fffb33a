//! The engine's side of the driver protocol: [`IpcDrivers`], a rig whose
//! devices live in driver processes.
//!
//! Readings are drained from the subscribers once per engine tick (in
//! [`Drivers::step`]) and answered from there, so a skill's read costs no
//! IPC. Every message is checked before it is used: a wrong version or
//! impossible contents are rejected and counted, never handed on.

use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use nalgebra::{Isometry3, Matrix6xX, Point3, Vector3};
use sonotree_drivers::record::{Pose, RecordedError, intern};
use sonotree_drivers::{
    Arm, ArmLimits, DriverError, Drivers, Esu, EsuReading, ForceSensor, Frame, Fsr, FsrReading, ImageGeometry, Imu,
    ImuReading, JointReading, LandmarkFrame, Probe, Stamp, SurfaceCamera, SurfaceScan, Twist, Wrench, WrenchReading,
    capability,
};
use sonotree_engine::value::Image;

use crate::messages::*;
use crate::{Ipc, IpcError, Qos, poll_until, publisher, stream, subscriber};

/// How the engine connects to a rig's driver processes.
#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// The rig name in `sonotree/<rig>/...`.
    pub rig: String,
    /// How long to wait for the required devices' drivers to appear.
    pub connect_timeout: Duration,
    /// A stepped driver must answer a tick, and an arm a command, within this.
    pub reply_timeout: Duration,
    /// Rejected messages in a row after which a device is `Garbled`.
    pub garbage_limit: u32,
    /// The share of a device's last 100 messages (once 20 have come) from
    /// which it is `Garbled`, however the bad ones are spread.
    pub garbage_rate: f64,
    /// The site's freshness limit per device (capability name, s): a driver
    /// may declare a tighter `silent_after_s`, never a looser one, so that
    /// no driver can turn staleness detection off for itself.
    pub site_silence_s: Vec<(String, f64)>,
    /// An iceoryx2 config file (root path, prefix) instead of iceoryx2's lookup.
    pub iceoryx2_config: Option<std::path::PathBuf>,
}

impl ClientOptions {
    pub fn new(rig: &str) -> ClientOptions {
        ClientOptions {
            rig: rig.to_string(),
            connect_timeout: Duration::from_secs(10),
            reply_timeout: Duration::from_millis(100),
            garbage_limit: 10,
            garbage_rate: 0.5,
            site_silence_s: vec![],
            iceoryx2_config: None,
        }
    }

    fn site_silence(&self, device: &str) -> Option<f64> {
        self.site_silence_s.iter().find(|(d, _)| d == device).map(|(_, s)| *s)
    }
}

/// Why a rig could not be connected.
#[derive(Debug, Clone, PartialEq)]
pub enum ConnectError {
    Ipc(IpcError),
    /// Required devices the protocol has no services for.
    Unsupported {
        devices: Vec<String>,
    },
    /// Required devices whose drivers never published their info.
    Missing {
        rig: String,
        missing: Vec<&'static str>,
        present: Vec<&'static str>,
    },
    /// A device's info message is unusable.
    BadInfo {
        device: &'static str,
        reason: String,
    },
    /// A stepped driver did not answer the engine's first tick.
    NoAnswer {
        rig: String,
    },
    /// Another engine already ticks and commands this rig.
    EngineRunning {
        rig: String,
    },
    /// Some devices advance on engine ticks, others on the machine's clock:
    /// their stamps cannot be compared, so no age would mean anything.
    MixedClocks {
        stepped: Vec<&'static str>,
        free_running: Vec<&'static str>,
    },
    /// A driver declares a freshness bound looser than the site allows (or
    /// the site sets none for it).
    Freshness {
        device: &'static str,
        declared_s: f64,
        site_s: Option<f64>,
    },
}

impl std::fmt::Display for ConnectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConnectError::Ipc(e) => write!(f, "{e}"),
            ConnectError::Unsupported { devices } => write!(
                f,
                "the procedure needs {}, which the IPC protocol has no services for yet (it carries {}): \
                 run it with --drivers sim",
                devices.join(", "),
                crate::SERVED_DEVICES.join(", ")
            ),
            ConnectError::Missing { rig, missing, present } => write!(
                f,
                "no driver serves {} on rig '{rig}' (services sonotree/{rig}/<device>/info); found {}. \
                 Start one, e.g. `sonotree driver sim --rig {rig} --scenario femoral_volunteer_1`",
                missing.join(", "),
                if present.is_empty() { "none".to_string() } else { present.join(", ") }
            ),
            ConnectError::BadInfo { device, reason } => write!(f, "{device}: unusable info message: {reason}"),
            ConnectError::EngineRunning { rig } => write!(
                f,
                "another engine is already running on rig '{rig}' (one engine per rig: it steps the world and \
                 commands the arm); stop it or use another --rig"
            ),
            ConnectError::MixedClocks { stepped, free_running } => write!(
                f,
                "{} advance on the engine's ticks (stepped) but {} on the machine's clock (free-running): \
                 the engine cannot compare their stamps. Run every driver of the rig stepped, or every one \
                 free-running (`sonotree driver sim --free-running`)",
                stepped.join(", "),
                free_running.join(", ")
            ),
            ConnectError::Freshness { device, declared_s, site_s: Some(site_s) } => write!(
                f,
                "the {device} driver declares readings fresh for {:.0} ms, above the site's limit of {:.0} ms \
                 (max_{device}_silence in the site file): configure the driver to declare at most that",
                declared_s * 1e3,
                site_s * 1e3
            ),
            ConnectError::Freshness { device, site_s: None, .. } => write!(
                f,
                "the site sets no freshness limit for the {device} driver: add e.g. `max_{device}_silence: \
                 100 ms` under `limits:` in the site file"
            ),
            ConnectError::NoAnswer { rig } => {
                write!(f, "the stepped driver of rig '{rig}' did not answer the engine's first tick")
            }
        }
    }
}

impl std::error::Error for ConnectError {}

impl From<IpcError> for ConnectError {
    fn from(e: IpcError) -> Self {
        ConnectError::Ipc(e)
    }
}

/// Messages in the window a device's rejection rate is taken over.
const RATE_WINDOW: u32 = 100;
/// Fewest messages in the window before its rate counts.
const RATE_MIN_SEEN: u32 = 20;

/// Rejections of one device: counted, the first ones and then every 1000th
/// logged, in a row and over its last [`RATE_WINDOW`] messages (one bit each).
#[derive(Debug, Default)]
struct Rejects {
    in_row: u32,
    total: u64,
    received: u64,
    recent: u128,
    last_reason: String,
}

impl Rejects {
    fn reject(&mut self, device: &str, reason: String) {
        self.in_row = self.in_row.saturating_add(1);
        self.total += 1;
        self.push(true);
        if self.total <= 5 || self.total.is_multiple_of(1000) {
            eprintln!("ipc: rejected a message from the {device} driver ({} so far): {reason}", self.total);
        }
        self.last_reason = reason;
    }

    fn accept(&mut self) {
        self.in_row = 0;
        self.push(false);
    }

    fn push(&mut self, rejected: bool) {
        self.received += 1;
        self.recent = (self.recent << 1 | rejected as u128) & ((1u128 << RATE_WINDOW) - 1);
    }

    /// (rejected, messages) in the window.
    fn recent(&self) -> (u32, u32) {
        (self.recent.count_ones(), self.received.min(RATE_WINDOW as u64) as u32)
    }

    /// Garbled: `limit` rejections in a row, or at least `max_rate` of the
    /// recent messages (9 bad in 10 is never 10 in a row).
    fn garbled(&self, device: &'static str, limit: u32, max_rate: f64) -> Option<DriverError> {
        let (bad, seen) = self.recent();
        let rate_exceeded = seen >= RATE_MIN_SEEN && bad as f64 >= max_rate * seen as f64;
        (self.in_row >= limit || rate_exceeded).then(|| DriverError::Garbled {
            device,
            rejected: self.in_row.max(bad),
            reason: if self.in_row >= limit {
                self.last_reason.clone()
            } else {
                format!("{bad} of its last {seen} messages rejected, the last: {}", self.last_reason)
            },
        })
    }
}

/// A value that is no reading: the device reports it at once (the guards
/// fire), and the message counts as rejected.
#[derive(Debug, Clone, PartialEq)]
enum Bad {
    NonFinite(&'static str),
    /// Beyond what any sensor of the kind measures (1e30 N m): why.
    OutOfRange(String),
}

impl Bad {
    fn reason(&self) -> String {
        match self {
            Bad::NonFinite(what) => format!("{what} is not finite"),
            Bad::OutOfRange(why) => why.clone(),
        }
    }
}

/// The largest magnitudes a reading may have: far above what a rig
/// measures, far below what only a broken or hostile driver sends.
mod range {
    pub const FORCE_N: f64 = 1e3;
    pub const TORQUE_NM: f64 = 1e2;
    /// 16 g.
    pub const ACCELERATION: f64 = 160.0;
    /// 2000 deg/s.
    pub const ANGULAR_RATE: f64 = 35.0;
    /// Joint positions (rad or m), Jacobian entries (m/rad or 1).
    pub const JOINT: f64 = 1e2;
    /// The flange's distance from the base, m.
    pub const REACH_M: f64 = 10.0;
    /// An ESU's output voltage (V), current (A) or power setting (W).
    pub const ESU_OUTPUT: f64 = 1e4;
}

/// Every value finite and within `limit` of zero, else what is wrong.
fn check(what: &'static str, values: &[f64], limit: f64, unit: &str) -> Result<(), Bad> {
    if !finite(values) {
        return Err(Bad::NonFinite(what));
    }
    match values.iter().find(|v| v.abs() > limit) {
        Some(v) => Err(Bad::OutOfRange(format!("{what} {v:e} {unit} is beyond ±{limit} {unit}"))),
        None => Ok(()),
    }
}

/// The newest accepted reading of a stream and its freshness.
#[derive(Debug)]
struct Latest<T> {
    device: &'static str,
    silent_after_s: f64,
    value: Option<(Stamp, T)>,
    /// The newest message held a value that is no reading.
    bad: Option<Bad>,
    /// Driver clock when the stream was opened: before a first reading, its
    /// absence counts from then.
    since_s: f64,
}

impl<T: Clone> Latest<T> {
    fn new(device: &'static str, silent_after_s: f64, link: &LinkState) -> Latest<T> {
        Latest { device, silent_after_s, value: None, bad: None, since_s: link.now_s }
    }

    fn set(&mut self, stamp: Stamp, v: T) {
        self.value = Some((stamp, v));
        self.bad = None;
    }

    /// As the simulator's own streams answer: the newest reading unless it is
    /// older than the freshness bound.
    fn get(&self, link: &LinkState, rejects: &Rejects) -> Result<(Stamp, T), DriverError> {
        let last_s = self.value.as_ref().map_or(self.since_s, |(s, _)| s.t_s);
        let age = link.now_s - last_s;
        if link.dead.is_some() {
            return Err(DriverError::Silent { device: self.device, last_s, silent_for_s: age });
        }
        if let Some(e) = rejects.garbled(self.device, link.garbage_limit, link.garbage_rate) {
            return Err(e);
        }
        match &self.bad {
            Some(Bad::NonFinite(what)) => return Err(DriverError::NonFinite { device: self.device, what }),
            Some(Bad::OutOfRange(reason)) => {
                let (device, rejected, reason) = (self.device, rejects.in_row.max(1), reason.clone());
                return Err(DriverError::Garbled { device, rejected, reason });
            }
            None => {}
        }
        match &self.value {
            Some((s, v)) if age <= self.silent_after_s + 1e-9 => Ok((*s, v.clone())),
            None if age <= self.silent_after_s + 1e-9 => {
                Err(DriverError::NotAvailable { device: self.device, what: "a first reading" })
            }
            _ => Err(DriverError::Silent { device: self.device, last_s, silent_for_s: age }),
        }
    }
}

/// What every device link needs from the rig: the driver clock and whether
/// the link has died.
#[derive(Debug, Clone)]
struct LinkState {
    now_s: f64,
    /// `now_s` is CLOCK_MONOTONIC (else the stepped driver's clock).
    free_running: bool,
    dead: Option<String>,
    garbage_limit: u32,
    garbage_rate: f64,
    reply_timeout: Duration,
}

fn check_version(version: u32) -> Result<(), String> {
    if version == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(format!("protocol version {version}, expected {PROTOCOL_VERSION}"))
    }
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// How far ahead of the engine's clock a stamp may be (rounding, the
/// moment between a stamp and its receipt): beyond it a reading is refused,
/// so that a future stamp never counts as fresh.
const AHEAD_TOLERANCE_S: f64 = 1e-3;

impl LinkState {
    /// A finite stamp that is not ahead of the engine's clock. Free-running,
    /// the clock is read again before refusing: the reading may have been
    /// taken after `now_s` was.
    fn stamp(&self, seq: u64, stamp_s: f64) -> Result<Stamp, String> {
        if !stamp_s.is_finite() {
            return Err(format!("stamp {stamp_s} s"));
        }
        let now_s = if self.free_running { crate::monotonic_s().max(self.now_s) } else { self.now_s };
        if stamp_s > now_s + AHEAD_TOLERANCE_S {
            return Err(format!(
                "stamp {stamp_s:.6} s is {:.6} s ahead of the engine's clock ({now_s:.6} s{})",
                stamp_s - now_s,
                if self.free_running { ", CLOCK_MONOTONIC" } else { ", the stepped driver's" }
            ));
        }
        Ok(Stamp { t_s: stamp_s, seq })
    }
}

/// A pose array as an isometry, bit for bit; None unless finite with a unit quaternion.
pub(crate) fn pose(p: &PoseArray) -> Option<Isometry3<f64>> {
    let norm = (p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6]).sqrt();
    (finite(p) && (norm - 1.0).abs() < 1e-6)
        .then(|| Pose { translation_m: [p[0], p[1], p[2]], rotation_xyzw: [p[3], p[4], p[5], p[6]] }.to_isometry())
}

pub(crate) fn pose_array(t: &Isometry3<f64>) -> PoseArray {
    let p = Pose::from_isometry(t);
    let [x, y, z] = p.translation_m;
    let [qx, qy, qz, qw] = p.rotation_xyzw;
    [x, y, z, qx, qy, qz, qw]
}

/// Receive everything queued on `sub`; a receive error counts as a rejection.
fn drain<T: Copy + std::fmt::Debug + ZeroCopySend>(
    sub: &Subscriber<Ipc, T, ()>,
    device: &'static str,
    rejects: &mut Rejects,
    mut f: impl FnMut(T, &mut Rejects),
) {
    loop {
        match sub.receive() {
            Ok(Some(s)) => f(*s, rejects),
            Ok(None) => return,
            Err(e) => {
                rejects.reject(device, format!("receive failed: {e:?}"));
                return;
            }
        }
    }
}

/// What the joint encoders give, with the kinematics at those positions.
#[derive(Debug, Clone)]
struct Kinematics {
    q: Vec<f64>,
    t_base_flange: Isometry3<f64>,
    jacobian: Matrix6xX<f64>,
}

/// Requests of one device that its driver answers one at a time (the arms'
/// and the ESU's commands, landmark touches, captures): numbered, carrying
/// the engine's run id, each waited for within the reply timeout; only the
/// answer with the request's number and run id is taken (others answer an
/// earlier request that timed out, or another engine's).
struct Requests<Q: Copy + std::fmt::Debug + ZeroCopySend + 'static> {
    device: &'static str,
    publisher: Publisher<Ipc, Q, ()>,
    next_seq: u64,
    run_id: u64,
}

/// Why a request has no answer.
enum NoAnswer {
    /// It could not be delivered within the reply timeout.
    Undelivered(String),
    /// None came within the reply timeout.
    Timeout,
    /// Receiving failed.
    Receive(String),
}

/// A request message: numbered by [`Requests`] before it is sent.
trait Request {
    fn number(&mut self, seq: u64, run_id: u64);
}

/// An answer to a request: the driver's result, which says which request
/// (`command_seq`, `run_id`) it answers, and its protocol version.
trait Answer {
    fn ack(&self) -> &CommandAck;
}

macro_rules! request {
    ($($t:ty),*) => {$(
        impl Request for $t {
            fn number(&mut self, seq: u64, run_id: u64) {
                (self.seq, self.run_id) = (seq, run_id);
            }
        }
    )*};
}
request!(ArmCommand, EsuCommand, LandmarkTouch, CaptureRequest);

impl Answer for CommandAck {
    fn ack(&self) -> &CommandAck {
        self
    }
}
impl Answer for LandmarkReply {
    fn ack(&self) -> &CommandAck {
        &self.ack
    }
}
impl Answer for Capture {
    fn ack(&self) -> &CommandAck {
        &self.0.ack
    }
}

impl<Q: Request + Copy + std::fmt::Debug + ZeroCopySend + 'static> Requests<Q> {
    fn open(
        node: &Node<Ipc>,
        rig: &str,
        device: &'static str,
        which: (&str, &str),
        run_id: u64,
        bound: Duration,
    ) -> Result<Requests<Q>, IpcError> {
        // One publisher at most: no other process can command the device.
        let publisher = publisher(node, rig, which, Qos::EngineOnly, bound)?;
        Ok(Requests { device, publisher, next_seq: 1, run_id })
    }

    /// Send `q`, numbered, without waiting for its answer; its number.
    fn send(&mut self, mut q: Q) -> Result<u64, NoAnswer> {
        let seq = self.next_seq;
        self.next_seq += 1;
        q.number(seq, self.run_id);
        self.publisher.send_copy(q).map_err(|e| NoAnswer::Undelivered(format!("{e:?}")))?;
        Ok(seq)
    }

    /// Send `q` and wait for its answer from `receive` (the next answer
    /// queued, if any); answers of another protocol version are rejected.
    fn call<A: Answer>(
        &mut self,
        q: Q,
        link: &LinkState,
        rejects: &mut Rejects,
        mut receive: impl FnMut() -> Result<Option<A>, String>,
    ) -> Result<A, NoAnswer> {
        let seq = self.send(q)?;
        let run_id = self.run_id;
        let mut garbage = Vec::new();
        let answer = poll_until(Instant::now() + link.reply_timeout, || {
            loop {
                match receive() {
                    Ok(Some(a)) => match a.ack() {
                        k if k.version != PROTOCOL_VERSION => {
                            garbage.push(format!("an answer of protocol version {}", k.version))
                        }
                        k if k.command_seq == seq && k.run_id == run_id => return Some(Ok(a)),
                        _ => {}
                    },
                    Ok(None) => return None,
                    Err(e) => return Some(Err(e)),
                }
            }
        });
        for reason in garbage {
            rejects.reject(self.device, reason);
        }
        match answer {
            Some(Ok(a)) => Ok(a),
            Some(Err(e)) => Err(NoAnswer::Receive(e)),
            None => Err(NoAnswer::Timeout),
        }
    }
}

/// The next message queued on `sub`, copied out.
fn next<T: Copy + std::fmt::Debug + ZeroCopySend>(sub: &Subscriber<Ipc, T, ()>) -> Result<Option<T>, String> {
    sub.receive().map(|s| s.map(|s| *s)).map_err(|e| format!("{e:?}"))
}

/// What a request to `device` came to: the driver's result and the answer
/// as `accept` takes it against the link's clock (a refused answer counts
/// as rejected and reads Garbled), or, unanswered, that device's driver
/// dead from now on: `unanswered` says what went unanswered.
fn outcome<A: Answer, T>(
    answer: Result<A, NoAnswer>,
    device: &'static str,
    unanswered: &str,
    (link, rejects): (&mut LinkState, &mut Rejects),
    accept: impl FnOnce(&A, &LinkState) -> Result<T, String>,
) -> Result<T, DriverError> {
    let a = match answer {
        Ok(a) => a,
        Err(e) => {
            let why = format!("{unanswered}: {}", no_answer(&e));
            eprintln!("ipc: {why}: its driver is taken as dead");
            link.dead = Some(why);
            return Err(silent_device(device, link));
        }
    };
    ack_result(a.ack(), device)?;
    match accept(&a, link) {
        Ok(v) => {
            rejects.accept();
            Ok(v)
        }
        Err(reason) => {
            rejects.reject(device, reason.clone());
            Err(DriverError::Garbled { device, rejected: 1, reason })
        }
    }
}

struct ArmLink {
    device: &'static str,
    dof: usize,
    limits: ArmLimits,
    t_flange_probe: Isometry3<f64>,
    state: Subscriber<Ipc, ArmState, ()>,
    commands: Requests<ArmCommand>,
    acks: Subscriber<Ipc, CommandAck, ()>,
    kinematics: Latest<Kinematics>,
    wrench: Latest<Wrench>,
    rejects: Rejects,
    link: LinkState,
}

const ARM: &str = capability::ARM;

impl ArmLink {
    fn connect(
        node: &Node<Ipc>,
        rig: &str,
        streams: stream::ArmStreams,
        info: &ArmInfo,
        link: &LinkState,
        run_id: u64,
    ) -> Result<ArmLink, ConnectError> {
        let device = streams.device;
        let bad = |reason: String| ConnectError::BadInfo { device, reason };
        check_version(info.version).map_err(bad)?;
        let dof = info.dof as usize;
        if dof == 0 || dof > MAX_JOINTS {
            return Err(bad(format!("{dof} joints (1 to {MAX_JOINTS})")));
        }
        let t_flange_probe = pose(&info.t_flange_probe).ok_or_else(|| bad("t_flange_probe is not a pose".into()))?;
        let limits = ArmLimits {
            q_min: info.q_min[..dof].to_vec(),
            q_max: info.q_max[..dof].to_vec(),
            qd_max: info.qd_max[..dof].to_vec(),
            max_linear_speed: info.max_linear_speed,
            max_angular_speed: info.max_angular_speed,
        };
        let numbers = [info.max_linear_speed, info.max_angular_speed, info.silent_after_s];
        if !finite(&limits.q_min) || !finite(&limits.q_max) || !finite(&limits.qd_max) || !finite(&numbers) {
            return Err(bad("a limit is not finite".into()));
        }
        if info.silent_after_s <= 0.0 {
            return Err(bad(format!("silent_after_s {} (must be positive)", info.silent_after_s)));
        }
        Ok(ArmLink {
            device,
            dof,
            limits,
            t_flange_probe,
            state: subscriber(node, rig, streams.state, Qos::Reading)?,
            commands: Requests::open(node, rig, device, streams.command, run_id, link.reply_timeout)?,
            acks: subscriber(node, rig, streams.ack, Qos::Queue)?,
            kinematics: Latest::new(device, info.silent_after_s, link),
            wrench: Latest::new(device, info.silent_after_s, link),
            rejects: Rejects::default(),
            link: link.clone(),
        })
    }

    fn drain(&mut self) {
        let (dof, link, device) = (self.dof, &self.link, self.device);
        let (kin, wrench) = (&mut self.kinematics, &mut self.wrench);
        drain(&self.state, device, &mut self.rejects, |m, rejects| {
            if let Err(reason) = accept_arm_state(&m, dof, link, kin, wrench) {
                rejects.reject(device, reason);
            } else {
                rejects.accept();
            }
        });
    }

    /// Publish a command and wait for its acknowledgement.
    fn command(&mut self, cmd: ArmCommand) -> Result<(), DriverError> {
        if self.link.dead.is_some() {
            return Err(self.silent());
        }
        let acks = &self.acks;
        let answer = self.commands.call(cmd, &self.link, &mut self.rejects, || next(acks));
        let (seq, bound_ms) = (self.commands.next_seq - 1, self.link.reply_timeout.as_millis());
        match answer {
            Ok(a) => ack_result(&a, self.device),
            Err(NoAnswer::Receive(e)) => {
                eprintln!("ipc: cannot receive the {}'s acknowledgements: {e}", self.device);
                Err(DriverError::NotAvailable { device: self.device, what: "acknowledgements" })
            }
            Err(NoAnswer::Undelivered(e)) => {
                Err(self
                    .die(format!("{} command {seq} could not be delivered within {bound_ms} ms ({e})", self.device)))
            }
            Err(NoAnswer::Timeout) => {
                Err(self.die(format!("the {} did not acknowledge command {seq} within {bound_ms} ms", self.device)))
            }
        }
    }

    fn silent(&self) -> DriverError {
        let last_s = self.kinematics.value.as_ref().map_or(self.kinematics.since_s, |(s, _)| s.t_s);
        DriverError::Silent { device: self.device, last_s, silent_for_s: self.link.now_s - last_s }
    }

    /// The arm's driver is dead from now on: say why, and send a HOLD that
    /// nobody waits for, in case the driver still reads its commands.
    fn die(&mut self, why: String) -> DriverError {
        eprintln!("ipc: {why}: the {}'s driver is taken as dead; a last HOLD was sent without waiting", self.device);
        self.hold_best_effort();
        self.link.dead = Some(why);
        self.silent()
    }

    fn hold_best_effort(&mut self) {
        let _ = self.commands.send(empty_command(command_kind::HOLD));
    }

    fn kinematics(&self) -> Result<(Stamp, Kinematics), DriverError> {
        self.kinematics.get(&self.link, &self.rejects)
    }
}

fn accept_arm_state(
    m: &ArmState,
    dof: usize,
    link: &LinkState,
    kinematics: &mut Latest<Kinematics>,
    wrench: &mut Latest<Wrench>,
) -> Result<(), String> {
    check_version(m.version)?;
    if m.dof as usize != dof {
        return Err(format!("arm state with {} joints, the arm has {dof}", m.dof));
    }
    // A value that is no reading makes the device report it at once and
    // counts as rejected; the other half of the message still counts.
    let mut bad = vec![];
    if m.joints_valid != 0 {
        let stamp = link.stamp(m.joints_seq, m.joints_stamp_s)?;
        let q = &m.q[..dof];
        let jac = &m.jacobian[..6 * dof];
        let checked = check("joint positions", q, range::JOINT, "rad")
            .and_then(|_| check("Jacobian", jac, range::JOINT, ""))
            .and_then(|_| check("t_base_flange", &m.t_base_flange[..3], range::REACH_M, "m"))
            // The rotation: finite here; `pose` checks that it is a unit quaternion.
            .and_then(|_| check("t_base_flange", &m.t_base_flange[3..], f64::INFINITY, ""));
        match checked {
            Ok(()) => {
                let t_base_flange =
                    pose(&m.t_base_flange).ok_or("t_base_flange: the rotation is not a unit quaternion")?;
                let jacobian = Matrix6xX::from_column_slice(jac);
                kinematics.set(stamp, Kinematics { q: q.to_vec(), t_base_flange, jacobian });
            }
            Err(b) => {
                bad.push(b.reason());
                kinematics.bad = Some(b);
            }
        }
    }
    if m.wrench_valid != 0 {
        let stamp = link.stamp(m.wrench_seq, m.wrench_stamp_s)?;
        match wrench_value(&m.wrench_force, &m.wrench_torque, "external wrench") {
            Ok(w) => wrench.set(stamp, w),
            Err(b) => {
                bad.push(b.reason());
                wrench.bad = Some(b);
            }
        }
    }
    if bad.is_empty() { Ok(()) } else { Err(bad.join("; ")) }
}

fn wrench_value(force: &[f64; 3], torque: &[f64; 3], what: &'static str) -> Result<Wrench, Bad> {
    check(what, force, range::FORCE_N, "N")?;
    check(what, torque, range::TORQUE_NM, "N m")?;
    Ok(Wrench { force: Vector3::from(*force), torque: Vector3::from(*torque) })
}

/// The result a driver reported for a command or request of `device`.
fn ack_result(a: &CommandAck, device: &'static str) -> Result<(), DriverError> {
    let detail = detail_text(&a.detail);
    let device = device.to_string();
    let e = match a.code {
        ack_code::OK => return Ok(()),
        ack_code::SILENT => RecordedError::Silent { device, last_s: a.silent_last_s, silent_for_s: a.silent_for_s },
        ack_code::NON_FINITE => RecordedError::NonFinite { device, what: detail },
        ack_code::LIMIT_VIOLATION => {
            RecordedError::LimitViolation { device, joint: usize::try_from(a.joint).ok(), detail }
        }
        ack_code::UNREACHABLE => RecordedError::Unreachable { device, detail },
        ack_code::NOT_AVAILABLE => RecordedError::NotAvailable { device, what: detail },
        ack_code::INVALID_COMMAND => RecordedError::InvalidCommand { device, detail },
        other => RecordedError::InvalidCommand { device, detail: format!("unknown result code {other}: {detail}") },
    };
    Err(DriverError::from(&e))
}

fn empty_command(kind: u32) -> ArmCommand {
    ArmCommand {
        version: PROTOCOL_VERSION,
        kind,
        seq: 0,
        run_id: 0,
        t_base_probe: [0.0; 7],
        twist: [0.0; 6],
        qd: [0.0; MAX_JOINTS],
        n_qd: 0,
        _reserved: 0,
    }
}

impl Arm for ArmLink {
    fn dof(&self) -> usize {
        self.dof
    }
    fn limits(&self) -> &ArmLimits {
        &self.limits
    }
    fn t_flange_probe(&self) -> Isometry3<f64> {
        self.t_flange_probe
    }
    fn joint_positions(&mut self) -> Result<JointReading, DriverError> {
        let (stamp, k) = self.kinematics()?;
        Ok(JointReading { stamp, q: k.q })
    }
    fn t_base_flange(&mut self) -> Result<Isometry3<f64>, DriverError> {
        Ok(self.kinematics()?.1.t_base_flange)
    }
    fn jacobian(&mut self) -> Result<Matrix6xX<f64>, DriverError> {
        Ok(self.kinematics()?.1.jacobian)
    }
    fn external_wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let (stamp, wrench_base) = self.wrench.get(&self.link, &self.rejects)?;
        Ok(WrenchReading { stamp, wrench_base })
    }
    fn move_to_pose(&mut self, t_base_probe: Isometry3<f64>) -> Result<(), DriverError> {
        let mut c = empty_command(command_kind::MOVE_TO_POSE);
        c.t_base_probe = pose_array(&t_base_probe);
        self.command(c)
    }
    fn servo_twist(&mut self, twist: Twist) -> Result<(), DriverError> {
        let mut c = empty_command(command_kind::SERVO_TWIST);
        let (l, a) = (twist.linear, twist.angular);
        c.twist = [l.x, l.y, l.z, a.x, a.y, a.z];
        self.command(c)
    }
    fn servo_joint_velocities(&mut self, qd: &[f64]) -> Result<(), DriverError> {
        if qd.len() > MAX_JOINTS {
            return Err(DriverError::InvalidCommand {
                device: self.device,
                detail: format!("{} joint velocities; the protocol carries at most {MAX_JOINTS}", qd.len()),
            });
        }
        let mut c = empty_command(command_kind::SERVO_JOINT_VELOCITIES);
        c.qd[..qd.len()].copy_from_slice(qd);
        c.n_qd = qd.len() as u32;
        self.command(c)
    }
    fn hold(&mut self) -> Result<(), DriverError> {
        self.command(empty_command(command_kind::HOLD))
    }
}

type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// One frame stream: the newest sample stays in shared memory until a skill
/// reads it, and is copied out once then.
struct FrameStream {
    sub: Subscriber<Ipc, [u8], FrameHeader>,
    channels: u32,
    pending: Option<(Stamp, FrameSample)>,
    latest: Latest<Arc<Image>>,
}

impl FrameStream {
    fn new(
        node: &Node<Ipc>,
        rig: &str,
        which: (&str, &str),
        channels: u32,
        silent_after_s: f64,
        link: &LinkState,
    ) -> Result<FrameStream, IpcError> {
        let sub = crate::open_frame_service(node, rig, which)?
            .subscriber_builder()
            .create()
            .map_err(crate::ipc_err(format!("subscriber on {}", crate::service_name(rig, which))))?;
        Ok(FrameStream { sub, channels, pending: None, latest: Latest::new("probe", silent_after_s, link) })
    }

    fn drain(&mut self, g: &ImageGeometry, link: &LinkState, rejects: &mut Rejects) {
        loop {
            match self.sub.receive() {
                Ok(Some(s)) => match check_frame(s.user_header(), s.payload().len(), g, self.channels, link) {
                    Ok(stamp) => {
                        rejects.accept();
                        self.pending = Some((stamp, s));
                    }
                    Err(reason) => rejects.reject("probe", reason),
                },
                Ok(None) => return,
                Err(e) => {
                    rejects.reject("probe", format!("receive failed: {e:?}"));
                    return;
                }
            }
        }
    }

    fn get(&mut self, link: &LinkState, rejects: &Rejects, g: &ImageGeometry) -> Result<Frame, DriverError> {
        if let Some((stamp, s)) = self.pending.take() {
            let h = s.user_header();
            let image = Image::new(h.width_px, h.height_px, h.channels as u8, g.spacing_m, Arc::from(s.payload()));
            // check_frame has matched the size; Image::new cannot refuse it.
            if let Some(image) = image {
                self.latest.set(stamp, Arc::new(image));
            }
        }
        let (stamp, image) = self.latest.get(link, rejects)?;
        Ok(Frame { stamp, image })
    }
}

/// The stamp of a frame whose header matches the probe's geometry and this
/// stream's channels, and whose payload has exactly the pixels it says.
fn check_frame(
    h: &FrameHeader,
    len: usize,
    g: &ImageGeometry,
    channels: u32,
    link: &LinkState,
) -> Result<Stamp, String> {
    check_version(h.version)?;
    if (h.width_px, h.height_px, h.channels) != (g.width_px, g.height_px, channels) {
        return Err(format!(
            "frame {} x {} x {} does not match the probe's {} x {} x {channels}",
            h.width_px, h.height_px, h.channels, g.width_px, g.height_px
        ));
    }
    let expected = h.width_px as usize * h.height_px as usize * h.channels as usize;
    if len != expected {
        return Err(format!("frame of {len} bytes, {expected} expected for its size"));
    }
    link.stamp(h.seq, h.stamp_s)
}

struct ProbeLink {
    geometry: ImageGeometry,
    bmode_rate_hz: f64,
    doppler_rate_hz: f64,
    bmode: FrameStream,
    doppler: Option<FrameStream>,
    xplane: Option<FrameStream>,
    rejects: Rejects,
    link: LinkState,
}

impl ProbeLink {
    fn connect(node: &Node<Ipc>, rig: &str, info: &ProbeInfo, link: &LinkState) -> Result<ProbeLink, ConnectError> {
        let bad = |reason: String| ConnectError::BadInfo { device: "probe", reason };
        check_version(info.version).map_err(bad)?;
        let (w, h) = (info.width_px as usize, info.height_px as usize);
        if w == 0 || h == 0 || w * h * 3 > MAX_FRAME_BYTES {
            return Err(bad(format!("image {w} x {h} px (at most {MAX_FRAME_BYTES} bytes a frame)")));
        }
        let numbers =
            [info.spacing_m[0], info.spacing_m[1], info.width_m, info.depth_m, info.bmode_rate_hz, info.silent_after_s];
        if !numbers.iter().all(|v| v.is_finite() && *v > 0.0)
            || info.doppler_rate_hz.is_nan()
            || info.doppler_rate_hz < 0.0
        {
            return Err(bad("geometry, rates and silent_after_s must be positive numbers".into()));
        }
        let geometry = ImageGeometry {
            width_px: info.width_px,
            height_px: info.height_px,
            spacing_m: info.spacing_m,
            width_m: info.width_m,
            depth_m: info.depth_m,
        };
        let quiet = info.silent_after_s;
        let has_doppler = info.doppler_rate_hz > 0.0;
        Ok(ProbeLink {
            geometry,
            bmode_rate_hz: info.bmode_rate_hz,
            doppler_rate_hz: info.doppler_rate_hz,
            bmode: FrameStream::new(node, rig, stream::BMODE, 1, quiet, link)?,
            doppler: has_doppler.then(|| FrameStream::new(node, rig, stream::DOPPLER, 3, quiet, link)).transpose()?,
            xplane: (has_doppler && info.xplane != 0)
                .then(|| FrameStream::new(node, rig, stream::XPLANE, 3, quiet, link))
                .transpose()?,
            rejects: Rejects::default(),
            link: link.clone(),
        })
    }

    fn drain(&mut self) {
        let g = self.geometry;
        self.bmode.drain(&g, &self.link, &mut self.rejects);
        for s in [&mut self.doppler, &mut self.xplane].into_iter().flatten() {
            s.drain(&g, &self.link, &mut self.rejects);
        }
    }
}

impl Probe for ProbeLink {
    fn geometry(&self) -> ImageGeometry {
        self.geometry
    }
    fn bmode_rate_hz(&self) -> f64 {
        self.bmode_rate_hz
    }
    fn doppler_rate_hz(&self) -> f64 {
        self.doppler_rate_hz
    }
    fn latest_bmode(&mut self) -> Result<Frame, DriverError> {
        self.bmode.get(&self.link, &self.rejects, &self.geometry)
    }
    fn latest_doppler(&mut self) -> Result<Frame, DriverError> {
        match &mut self.doppler {
            Some(s) => s.get(&self.link, &self.rejects, &self.geometry),
            None => Err(DriverError::NotAvailable { device: "probe", what: "colour Doppler" }),
        }
    }
    fn latest_xplane(&mut self) -> Result<(Frame, Frame), DriverError> {
        let cross = self.latest_doppler()?;
        let Some(s) = &mut self.xplane else {
            return Err(DriverError::NotAvailable { device: "probe", what: "X-plane imaging" });
        };
        let long = s.get(&self.link, &self.rejects, &self.geometry)?;
        if long.stamp.seq != cross.stamp.seq {
            // The pair is published Doppler first: the longitudinal plane is on its way.
            return Err(DriverError::NotAvailable { device: "probe", what: "the X-plane partner of this frame" });
        }
        Ok((cross, long))
    }
}

/// A message as (stamp, value or why it is no reading), or why it is refused.
type Parse<M, T> = fn(&M, &LinkState) -> Result<(Stamp, Result<T, Bad>), String>;

/// An IMU reading: gravity and angular rate in the probe frame.
type ImuValue = (Vector3<f64>, Vector3<f64>);

/// A scalar or vector sensor stream (force, FSR, IMU).
struct SensorLink<M: Copy + std::fmt::Debug + ZeroCopySend + 'static, T> {
    device: &'static str,
    rate_hz: f64,
    sub: Subscriber<Ipc, M, ()>,
    latest: Latest<T>,
    rejects: Rejects,
    link: LinkState,
    parse: Parse<M, T>,
}

impl<M: Copy + std::fmt::Debug + ZeroCopySend + 'static, T: Clone> SensorLink<M, T> {
    #[allow(clippy::too_many_arguments)]
    fn connect(
        node: &Node<Ipc>,
        rig: &str,
        device: &'static str,
        which: (&str, &str),
        info: &SensorInfo,
        link: &LinkState,
        parse: Parse<M, T>,
    ) -> Result<SensorLink<M, T>, ConnectError> {
        let bad = |reason: String| ConnectError::BadInfo { device, reason };
        check_version(info.version).map_err(bad)?;
        if !(info.rate_hz.is_finite()
            && info.rate_hz > 0.0
            && info.silent_after_s.is_finite()
            && info.silent_after_s > 0.0)
        {
            return Err(bad(format!(
                "rate {} Hz, silent_after_s {}: both must be positive",
                info.rate_hz, info.silent_after_s
            )));
        }
        Ok(SensorLink {
            device,
            rate_hz: info.rate_hz,
            sub: subscriber(node, rig, which, Qos::Reading)?,
            latest: Latest::new(device, info.silent_after_s, link),
            rejects: Rejects::default(),
            link: link.clone(),
            parse,
        })
    }

    fn drain(&mut self) {
        let (latest, parse, device, link) = (&mut self.latest, self.parse, self.device, &self.link);
        drain(&self.sub, device, &mut self.rejects, |m, rejects| match parse(&m, link) {
            Ok((stamp, Ok(v))) => {
                rejects.accept();
                latest.set(stamp, v);
            }
            Ok((_, Err(bad))) => {
                rejects.reject(device, bad.reason());
                latest.bad = Some(bad);
            }
            Err(reason) => rejects.reject(device, reason),
        });
    }

    fn get(&self) -> Result<(Stamp, T), DriverError> {
        self.latest.get(&self.link, &self.rejects)
    }
}

fn parse_wrench(m: &WrenchMsg, link: &LinkState) -> Result<(Stamp, Result<Wrench, Bad>), String> {
    check_version(m.version)?;
    Ok((link.stamp(m.seq, m.stamp_s)?, wrench_value(&m.force_n, &m.torque_nm, "wrench")))
}

fn parse_fsr(m: &FsrMsg, link: &LinkState) -> Result<(Stamp, Result<f64, Bad>), String> {
    check_version(m.version)?;
    Ok((link.stamp(m.seq, m.stamp_s)?, check("force", &[m.force_n], range::FORCE_N, "N").map(|_| m.force_n)))
}

fn parse_imu(m: &ImuMsg, link: &LinkState) -> Result<(Stamp, Result<ImuValue, Bad>), String> {
    check_version(m.version)?;
    let value = check("gravity", &m.gravity_probe, range::ACCELERATION, "m/s^2")
        .and_then(|_| check("angular rate", &m.angular_rate_probe, range::ANGULAR_RATE, "rad/s"))
        .map(|_| (Vector3::from(m.gravity_probe), Vector3::from(m.angular_rate_probe)));
    Ok((link.stamp(m.seq, m.stamp_s)?, value))
}

type ForceLink = SensorLink<WrenchMsg, Wrench>;
type FsrLink = SensorLink<FsrMsg, f64>;
type ImuLink = SensorLink<ImuMsg, ImuValue>;

impl ForceSensor for ForceLink {
    fn wrench(&mut self) -> Result<WrenchReading, DriverError> {
        let (stamp, wrench_base) = self.get()?;
        Ok(WrenchReading { stamp, wrench_base })
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
}

impl Fsr for FsrLink {
    fn force(&mut self) -> Result<FsrReading, DriverError> {
        let (stamp, force_n) = self.get()?;
        Ok(FsrReading { stamp, force_n })
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
}

impl Imu for ImuLink {
    fn reading(&mut self) -> Result<ImuReading, DriverError> {
        let (stamp, (gravity_probe, angular_rate_probe)) = self.get()?;
        Ok(ImuReading { stamp, gravity_probe, angular_rate_probe })
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
}

/// An ESU reading: output voltage and current, the power setting, on.
type EsuValue = (f64, f64, f64, bool);

fn parse_esu(m: &EsuMsg, link: &LinkState) -> Result<(Stamp, Result<EsuValue, Bad>), String> {
    check_version(m.version)?;
    let value = check("output", &[m.voltage_v, m.current_a], range::ESU_OUTPUT, "V or A")
        .and_then(|_| check("power setting", &[m.power_set_w], range::ESU_OUTPUT, "W"))
        .map(|_| (m.voltage_v, m.current_a, m.power_set_w, m.active != 0));
    Ok((link.stamp(m.seq, m.stamp_s)?, value))
}

/// The ESU: its readings, and its output switched by command. Its driver
/// is dead once a command goes unanswered (`readings.link.dead`): every
/// reading is then Silent, which fails `drivers_alive`.
struct EsuLink {
    readings: SensorLink<EsuMsg, EsuValue>,
    commands: Requests<EsuCommand>,
    acks: Subscriber<Ipc, CommandAck, ()>,
}

impl Esu for EsuLink {
    fn reading(&mut self) -> Result<EsuReading, DriverError> {
        let (stamp, (voltage_v, current_a, power_set_w, active)) = self.readings.get()?;
        Ok(EsuReading { stamp, voltage_v, current_a, power_set_w, active })
    }
    fn set_output(&mut self, on: bool) -> Result<(), DriverError> {
        if self.readings.link.dead.is_some() {
            return Err(silent_device("esu", &self.readings.link));
        }
        let q = EsuCommand { version: PROTOCOL_VERSION, on: on as u32, seq: 0, run_id: 0 };
        let (acks, r) = (&self.acks, &mut self.readings);
        let answer = self.commands.call(q, &r.link, &mut r.rejects, || next(acks));
        let unanswered = format!("the ESU did not answer its command to switch {}", if on { "on" } else { "off" });
        outcome(answer, "esu", &unanswered, (&mut r.link, &mut r.rejects), |_, _| Ok(()))
    }
    fn rate_hz(&self) -> f64 {
        self.readings.rate_hz
    }
}

impl EsuLink {
    /// Switch the output off without waiting (the link is dying).
    fn off_best_effort(&mut self) {
        let _ = self.commands.send(EsuCommand { version: PROTOCOL_VERSION, on: 0, seq: 0, run_id: 0 });
    }
}

fn no_answer(e: &NoAnswer) -> String {
    match e {
        NoAnswer::Undelivered(e) => format!("it could not be delivered ({e})"),
        NoAnswer::Timeout => "no answer within the reply timeout".into(),
        NoAnswer::Receive(e) => format!("receiving failed ({e})"),
    }
}

/// A dead device link's error.
fn silent_device(device: &'static str, link: &LinkState) -> DriverError {
    DriverError::Silent { device, last_s: link.now_s, silent_for_s: 0.0 }
}

/// The landmark frame: its design from its info, touches on request.
struct LandmarkLink {
    design: Vec<Point3<f64>>,
    requests: Requests<LandmarkTouch>,
    replies: Subscriber<Ipc, LandmarkReply, ()>,
    rejects: Rejects,
    link: LinkState,
}

impl LandmarkLink {
    fn connect(
        node: &Node<Ipc>,
        rig: &str,
        info: &LandmarkInfo,
        link: &LinkState,
        run_id: u64,
    ) -> Result<LandmarkLink, ConnectError> {
        let bad = |reason: String| ConnectError::BadInfo { device: capability::LANDMARKS, reason };
        check_version(info.version).map_err(bad)?;
        let n = info.count as usize;
        if n > MAX_LANDMARKS {
            return Err(bad(format!("{n} landmarks (at most {MAX_LANDMARKS})")));
        }
        let design = &info.design_m[..n];
        check("a landmark", design.as_flattened(), range::REACH_M, "m").map_err(|b| bad(b.reason()))?;
        Ok(LandmarkLink {
            design: design.iter().map(|p| Point3::from(*p)).collect(),
            requests: Requests::open(node, rig, "landmarks", stream::LANDMARK_REQUEST, run_id, link.reply_timeout)?,
            replies: subscriber(node, rig, stream::LANDMARK_REPLY, Qos::Queue)?,
            rejects: Rejects::default(),
            link: link.clone(),
        })
    }
}

impl LandmarkFrame for LandmarkLink {
    fn design(&self) -> Vec<Point3<f64>> {
        self.design.clone()
    }
    fn touch(&mut self, arm: usize, index: usize) -> Result<Point3<f64>, DriverError> {
        const DEVICE: &str = capability::LANDMARKS;
        if self.link.dead.is_some() {
            return Err(silent_device(DEVICE, &self.link));
        }
        let (arm, index) = match (u32::try_from(arm), u32::try_from(index)) {
            (Ok(a), Ok(i)) => (a, i),
            _ => {
                return Err(DriverError::InvalidCommand {
                    device: DEVICE,
                    detail: format!("arm {arm}, landmark {index}"),
                });
            }
        };
        let q = LandmarkTouch { version: PROTOCOL_VERSION, arm, seq: 0, run_id: 0, index, _reserved: 0 };
        let replies = &self.replies;
        let answer = self.requests.call(q, &self.link, &mut self.rejects, || next(replies));
        let unanswered = "the landmark frame did not answer a touch";
        outcome(answer, DEVICE, unanswered, (&mut self.link, &mut self.rejects), |r, _| {
            check("a landmark touch", &r.point_m, range::REACH_M, "m").map_err(|b| b.reason())?;
            Ok(Point3::from(r.point_m))
        })
    }
}

/// A capture as it came: its header and points.
type Capture = (ScanHeader, Vec<SurfacePoint>);

/// The surface camera: one capture per request.
struct CameraLink {
    requests: Requests<CaptureRequest>,
    scans: Subscriber<Ipc, [SurfacePoint], ScanHeader>,
    rejects: Rejects,
    link: LinkState,
}

impl CameraLink {
    fn connect(
        node: &Node<Ipc>,
        rig: &str,
        info: &CameraInfo,
        link: &LinkState,
        run_id: u64,
    ) -> Result<CameraLink, ConnectError> {
        check_version(info.version).map_err(|reason| ConnectError::BadInfo { device: capability::CAMERA, reason })?;
        let scans = crate::open_slice_service::<SurfacePoint, ScanHeader>(
            node,
            rig,
            stream::CAMERA_SCAN,
            Qos::Queue.settings(),
        )?
        .subscriber_builder()
        .create()
        .map_err(crate::ipc_err(format!("subscriber on {}", crate::service_name(rig, stream::CAMERA_SCAN))))?;
        Ok(CameraLink {
            requests: Requests::open(node, rig, "camera", stream::CAMERA_REQUEST, run_id, link.reply_timeout)?,
            scans,
            rejects: Rejects::default(),
            link: link.clone(),
        })
    }
}

/// A capture checked: a stamp not ahead of the engine's clock, finite
/// points within reach, a unit view direction.
fn accept_capture((h, points): &Capture, link: &LinkState) -> Result<SurfaceScan, String> {
    let stamp = link.stamp(h.seq, h.stamp_s)?;
    if points.len() > MAX_SURFACE_POINTS {
        return Err(format!("a capture of {} points (at most {MAX_SURFACE_POINTS})", points.len()));
    }
    let flat: Vec<f64> = points.iter().flat_map(|p| p.p).collect();
    check("a surface point", &flat, range::REACH_M, "m").map_err(|b| b.reason())?;
    let view = Vector3::from(h.view_ref);
    if !(finite(&h.view_ref) && (view.norm() - 1.0).abs() < 1e-6) {
        return Err("the view direction is not a unit vector".into());
    }
    Ok(SurfaceScan {
        stamp,
        points_ref: points.iter().map(|p| Point3::from(p.p)).collect(),
        view_ref: nalgebra::Unit::new_unchecked(view),
    })
}

impl SurfaceCamera for CameraLink {
    fn capture(&mut self) -> Result<SurfaceScan, DriverError> {
        const DEVICE: &str = capability::CAMERA;
        if self.link.dead.is_some() {
            return Err(silent_device(DEVICE, &self.link));
        }
        let q = CaptureRequest { version: PROTOCOL_VERSION, _reserved: 0, seq: 0, run_id: 0 };
        let scans = &self.scans;
        let receive = || match scans.receive() {
            Ok(Some(s)) => Ok(Some((*s.user_header(), s.payload().to_vec()))),
            Ok(None) => Ok(None),
            Err(e) => Err(format!("{e:?}")),
        };
        let answer = self.requests.call(q, &self.link, &mut self.rejects, receive);
        let unanswered = "the camera did not answer a capture request";
        outcome(answer, DEVICE, unanswered, (&mut self.link, &mut self.rejects), accept_capture)
    }
}

/// The info subscribers, polled until the devices a procedure needs have answered.
struct Infos {
    arm: Subscriber<Ipc, ArmInfo, ()>,
    probe: Subscriber<Ipc, ProbeInfo, ()>,
    force: Subscriber<Ipc, SensorInfo, ()>,
    fsr: Subscriber<Ipc, SensorInfo, ()>,
    imu: Subscriber<Ipc, SensorInfo, ()>,
    tool_arm: Subscriber<Ipc, ArmInfo, ()>,
    tool_imu: Subscriber<Ipc, SensorInfo, ()>,
    esu: Subscriber<Ipc, SensorInfo, ()>,
    landmarks: Subscriber<Ipc, LandmarkInfo, ()>,
    camera: Subscriber<Ipc, CameraInfo, ()>,
}

fn newest<T: Copy + std::fmt::Debug + ZeroCopySend>(sub: &Subscriber<Ipc, T, ()>, slot: &mut Option<T>) {
    while let Ok(Some(s)) = sub.receive() {
        *slot = Some(*s);
    }
}

/// Whether a device advances only on engine ticks.
trait Stepped {
    fn stepped(&self) -> bool;
}
impl Stepped for ArmInfo {
    fn stepped(&self) -> bool {
        self.stepped != 0
    }
}
impl Stepped for ProbeInfo {
    fn stepped(&self) -> bool {
        self.stepped != 0
    }
}
impl Stepped for SensorInfo {
    fn stepped(&self) -> bool {
        self.stepped != 0
    }
}
impl Stepped for CameraInfo {
    fn stepped(&self) -> bool {
        self.stepped != 0
    }
}

/// One device's messages over a run.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceMessages {
    pub device: &'static str,
    pub received: u64,
    pub rejected: u64,
    /// Rejected among the `recent` last messages (the window of the
    /// rejection-rate check).
    pub recent_rejected: u32,
    pub recent: u32,
}

/// A rig served by driver processes over iceoryx2.
pub struct IpcDrivers {
    _node: Node<Ipc>,
    opts: ClientOptions,
    ticks: Publisher<Ipc, EngineTick, ()>,
    /// Some when a device is stepped: the engine and that driver go in lockstep.
    step_done: Option<Subscriber<Ipc, StepDone, ()>>,
    tick: u64,
    engine_t_s: f64,
    /// Carried by every tick and command: drivers follow one engine.
    run_id: u64,
    link: LinkState,
    arm: Option<ArmLink>,
    probe: Option<ProbeLink>,
    force: Option<ForceLink>,
    fsr: Option<FsrLink>,
    imu: Option<ImuLink>,
    /// Seed 004's marking rig.
    tool_arm: Option<ArmLink>,
    tool_imu: Option<ImuLink>,
    esu: Option<EsuLink>,
    landmarks: Option<LandmarkLink>,
    camera: Option<CameraLink>,
}

impl IpcDrivers {
    /// Connect to rig `opts.rig`: wait until every device in `required`
    /// (capability names) has published its info, take the others that have
    /// by then, and, when a driver is stepped, fetch the first instant.
    pub fn connect(opts: ClientOptions, required: &[&str]) -> Result<IpcDrivers, ConnectError> {
        crate::check_rig_name(&opts.rig).map_err(|e| ConnectError::Ipc(IpcError(e)))?;
        let unsupported: Vec<String> =
            required.iter().filter(|r| !crate::SERVED_DEVICES.contains(r)).map(|r| r.to_string()).collect();
        if !unsupported.is_empty() {
            return Err(ConnectError::Unsupported { devices: unsupported });
        }
        let rig = opts.rig.clone();
        let node = crate::node(&format!("sonotree-engine-{rig}"), opts.iceoryx2_config.as_deref())?;
        let infos = Infos {
            arm: subscriber(&node, &rig, stream::ARM_INFO, Qos::Info)?,
            probe: subscriber(&node, &rig, stream::PROBE_INFO, Qos::Info)?,
            force: subscriber(&node, &rig, stream::FORCE_INFO, Qos::Info)?,
            fsr: subscriber(&node, &rig, stream::FSR_INFO, Qos::Info)?,
            imu: subscriber(&node, &rig, stream::IMU_INFO, Qos::Info)?,
            tool_arm: subscriber(&node, &rig, stream::TOOL_ARM_INFO, Qos::Info)?,
            tool_imu: subscriber(&node, &rig, stream::TOOL_IMU_INFO, Qos::Info)?,
            esu: subscriber(&node, &rig, stream::ESU_INFO, Qos::Info)?,
            landmarks: subscriber(&node, &rig, stream::LANDMARK_INFO, Qos::Info)?,
            camera: subscriber(&node, &rig, stream::CAMERA_INFO, Qos::Info)?,
        };
        let (mut arm, mut probe, mut force, mut fsr, mut imu) = (None, None, None, None, None);
        let (mut tool_arm, mut tool_imu, mut esu, mut landmarks, mut camera) = (None, None, None, None, None);
        let mut poll = || {
            newest(&infos.arm, &mut arm);
            newest(&infos.probe, &mut probe);
            newest(&infos.force, &mut force);
            newest(&infos.fsr, &mut fsr);
            newest(&infos.imu, &mut imu);
            newest(&infos.tool_arm, &mut tool_arm);
            newest(&infos.tool_imu, &mut tool_imu);
            newest(&infos.esu, &mut esu);
            newest(&infos.landmarks, &mut landmarks);
            newest(&infos.camera, &mut camera);
            [
                (arm.is_some(), capability::ARM),
                (probe.is_some(), capability::PROBE),
                (force.is_some(), capability::FORCE),
                (fsr.is_some(), capability::FSR),
                (imu.is_some(), capability::IMU),
                (tool_arm.is_some(), capability::TOOL_ARM),
                (tool_imu.is_some(), capability::TOOL_IMU),
                (esu.is_some(), capability::ESU),
                (landmarks.is_some(), capability::LANDMARKS),
                (camera.is_some(), capability::CAMERA),
            ]
            .into_iter()
            .filter_map(|(there, c)| there.then_some(c))
            .collect::<Vec<_>>()
        };
        let start = Instant::now();
        let all_there = poll_until(start + opts.connect_timeout, || {
            let have = poll();
            required.iter().all(|r| have.contains(r)).then_some(())
        });
        // Drivers publish all their infos at once: a short grace for devices not required.
        let settle = Instant::now() + Duration::from_millis(50);
        while Instant::now() < settle {
            poll();
            std::thread::sleep(Duration::from_millis(2));
        }
        let have = poll();
        if all_there.is_none() {
            let missing = required.iter().filter(|r| !have.contains(r)).map(|r| intern(r)).collect();
            return Err(ConnectError::Missing { rig, missing, present: have });
        }
        // The landmark frame's touches carry no stamp; the camera's captures
        // do, but come on request, so it declares no freshness bound.
        let clocks: Vec<(&'static str, bool, Option<f64>)> = [
            arm.map(|i| (capability::ARM, i.stepped(), Some(i.silent_after_s))),
            probe.map(|i| (capability::PROBE, i.stepped(), Some(i.silent_after_s))),
            force.map(|i| (capability::FORCE, i.stepped(), Some(i.silent_after_s))),
            fsr.map(|i| (capability::FSR, i.stepped(), Some(i.silent_after_s))),
            imu.map(|i| (capability::IMU, i.stepped(), Some(i.silent_after_s))),
            tool_arm.map(|i| (capability::TOOL_ARM, i.stepped(), Some(i.silent_after_s))),
            tool_imu.map(|i| (capability::TOOL_IMU, i.stepped(), Some(i.silent_after_s))),
            esu.map(|i| (capability::ESU, i.stepped(), Some(i.silent_after_s))),
            camera.map(|i| (capability::CAMERA, i.stepped(), None)),
        ]
        .into_iter()
        .flatten()
        .collect();
        let on = |s: bool| clocks.iter().filter(|c| c.1 == s).map(|c| c.0).collect::<Vec<_>>();
        let (stepped_devices, free_running) = (on(true), on(false));
        if !stepped_devices.is_empty() && !free_running.is_empty() {
            return Err(ConnectError::MixedClocks { stepped: stepped_devices, free_running });
        }
        let stepped = !stepped_devices.is_empty();
        // Unusable bounds (not positive, not finite) are each link's to refuse.
        for &(device, _, declared_s) in &clocks {
            let Some(declared_s) = declared_s else { continue };
            let site_s = opts.site_silence(device);
            if declared_s.is_finite() && declared_s > 0.0 && !site_s.is_some_and(|s| declared_s <= s) {
                return Err(ConnectError::Freshness { device, declared_s, site_s });
            }
        }
        let run_id = new_run_id();
        let link = LinkState {
            now_s: if stepped { 0.0 } else { crate::monotonic_s() },
            free_running: !stepped,
            dead: None,
            garbage_limit: opts.garbage_limit,
            garbage_rate: opts.garbage_rate,
            reply_timeout: opts.reply_timeout,
        };
        // First: the one place a second engine on this rig is refused.
        let ticks = publisher(&node, &rig, stream::ENGINE_TICK, Qos::EngineOnly, opts.reply_timeout).map_err(|e| {
            if e.0.contains("ExceedsMaxSupportedPublishers") {
                ConnectError::EngineRunning { rig: rig.clone() }
            } else {
                ConnectError::Ipc(e)
            }
        })?;
        let force_link = force
            .map(|i| ForceLink::connect(&node, &rig, "force", stream::WRENCH, &i, &link, parse_wrench))
            .transpose()?;
        let fsr_link =
            fsr.map(|i| FsrLink::connect(&node, &rig, "fsr", stream::FSR, &i, &link, parse_fsr)).transpose()?;
        let imu_link =
            imu.map(|i| ImuLink::connect(&node, &rig, "imu", stream::IMU, &i, &link, parse_imu)).transpose()?;
        let tool_imu_link = tool_imu
            .map(|i| ImuLink::connect(&node, &rig, "tool_imu", stream::TOOL_IMU, &i, &link, parse_imu))
            .transpose()?;
        let bound = opts.reply_timeout;
        let esu_link = match esu {
            Some(i) => Some(EsuLink {
                readings: SensorLink::connect(&node, &rig, "esu", stream::ESU, &i, &link, parse_esu)?,
                commands: Requests::open(&node, &rig, "esu", stream::ESU_COMMAND, run_id, bound)?,
                acks: subscriber(&node, &rig, stream::ESU_ACK, Qos::Queue)?,
            }),
            None => None,
        };
        let mut rig_drivers = IpcDrivers {
            arm: arm.map(|i| ArmLink::connect(&node, &rig, stream::PROBE_ARM, &i, &link, run_id)).transpose()?,
            tool_arm: tool_arm
                .map(|i| ArmLink::connect(&node, &rig, stream::TOOL_ARM, &i, &link, run_id))
                .transpose()?,
            tool_imu: tool_imu_link,
            esu: esu_link,
            landmarks: landmarks.map(|i| LandmarkLink::connect(&node, &rig, &i, &link, run_id)).transpose()?,
            camera: camera.map(|i| CameraLink::connect(&node, &rig, &i, &link, run_id)).transpose()?,
            probe: probe.map(|i| ProbeLink::connect(&node, &rig, &i, &link)).transpose()?,
            force: force_link,
            fsr: fsr_link,
            imu: imu_link,
            ticks,
            step_done: if stepped { Some(subscriber(&node, &rig, stream::STEP_DONE, Qos::Queue)?) } else { None },
            tick: 0,
            engine_t_s: 0.0,
            run_id,
            link,
            _node: node,
            opts,
        };
        // The sync tick (dt 0): the drivers learn this engine's run id before
        // its first command; a stepped one publishes its current instant
        // again, now that every subscriber exists, and answers.
        if let Err(why) = rig_drivers.exchange(SYNC_TICK, 0.0) {
            eprintln!("ipc: {why}");
            return Err(ConnectError::NoAnswer { rig: rig_drivers.opts.rig.clone() });
        }
        rig_drivers.share_link();
        if stepped {
            rig_drivers.drain();
        }
        Ok(rig_drivers)
    }

    /// True when the engine goes in lockstep with a stepped driver.
    pub fn lockstep(&self) -> bool {
        self.step_done.is_some()
    }

    /// Why the link to the drivers is dead, if it is.
    pub fn dead(&self) -> Option<&str> {
        let arms = [&self.arm, &self.tool_arm].into_iter().flatten().map(|a| a.link.dead.as_deref());
        let others = [
            self.esu.as_ref().and_then(|e| e.readings.link.dead.as_deref()),
            self.landmarks.as_ref().and_then(|l| l.link.dead.as_deref()),
            self.camera.as_ref().and_then(|c| c.link.dead.as_deref()),
        ];
        self.link.dead.as_deref().or_else(|| arms.chain(others).flatten().next())
    }

    /// Messages rejected so far, per device.
    pub fn rejected(&self) -> Vec<(&'static str, u64)> {
        self.messages().iter().map(|m| (m.device, m.rejected)).collect()
    }

    /// What each device's driver sent and how much of it was refused.
    pub fn messages(&self) -> Vec<DeviceMessages> {
        let force = self.force.as_ref().map(|s| (s.device, &s.rejects));
        let fsr = self.fsr.as_ref().map(|s| (s.device, &s.rejects));
        let imu = self.imu.as_ref().map(|s| (s.device, &s.rejects));
        let arm = self.arm.as_ref().map(|a| (ARM, &a.rejects));
        let probe = self.probe.as_ref().map(|p| ("probe", &p.rejects));
        let tool_arm = self.tool_arm.as_ref().map(|a| (a.device, &a.rejects));
        let tool_imu = self.tool_imu.as_ref().map(|s| (s.device, &s.rejects));
        let esu = self.esu.as_ref().map(|e| (e.readings.device, &e.readings.rejects));
        let landmarks = self.landmarks.as_ref().map(|l| (capability::LANDMARKS, &l.rejects));
        let camera = self.camera.as_ref().map(|c| (capability::CAMERA, &c.rejects));
        [arm, probe, force, fsr, imu, tool_arm, tool_imu, esu, landmarks, camera]
            .into_iter()
            .flatten()
            .map(|(device, r)| {
                let (recent_rejected, recent) = r.recent();
                DeviceMessages { device, received: r.received, rejected: r.total, recent_rejected, recent }
            })
            .collect()
    }

    /// Publish a tick and, in lockstep, wait for the driver's answer to it;
    /// why not, when the tick could not be delivered or was not answered.
    fn exchange(&mut self, tick: u64, dt_s: f64) -> Result<(), String> {
        let run_id = self.run_id;
        let msg = EngineTick { version: PROTOCOL_VERSION, finished: 0, tick, t_s: self.engine_t_s, dt_s, run_id };
        let bound_ms = self.opts.reply_timeout.as_millis();
        if let Err(e) = self.ticks.send_copy(msg) {
            return Err(format!(
                "engine tick {tick} could not be delivered to every subscriber of engine/tick within {bound_ms} ms \
                 ({e:?})"
            ));
        }
        let Some(sub) = &self.step_done else { return Ok(()) };
        let deadline = Instant::now() + self.opts.reply_timeout;
        let answer = poll_until(deadline, || {
            loop {
                match sub.receive() {
                    Ok(Some(d)) if d.version == PROTOCOL_VERSION && d.tick == tick && d.run_id == run_id => {
                        return Some(Some(d.t_s));
                    }
                    Ok(Some(_)) => {}
                    Ok(None) => return None,
                    Err(_) => return Some(None),
                }
            }
        });
        match answer.flatten() {
            Some(t_s) if t_s.is_finite() => {
                self.link.now_s = t_s;
                Ok(())
            }
            _ => Err(format!(
                "the stepped driver of rig '{}' did not answer tick {tick} within {bound_ms} ms",
                self.opts.rig
            )),
        }
    }

    /// Take in everything the drivers published; nothing once the link is
    /// dead (every reading is Silent then, and a dead driver's last messages
    /// would only count as rejected against the engine's clock).
    fn drain(&mut self) {
        if self.link.dead.is_some() {
            return;
        }
        for a in [&mut self.arm, &mut self.tool_arm].into_iter().flatten() {
            a.drain();
        }
        if let Some(p) = &mut self.probe {
            p.drain();
        }
        if let Some(s) = &mut self.force {
            s.drain();
        }
        if let Some(s) = &mut self.fsr {
            s.drain();
        }
        for s in [&mut self.imu, &mut self.tool_imu].into_iter().flatten() {
            s.drain();
        }
        if let Some(e) = &mut self.esu {
            e.readings.drain();
        }
    }

    /// Hand the rig's clock and liveness to every device link; free-running,
    /// take in what arrived since (the drivers do not wait for the engine).
    fn share_link(&mut self) {
        if self.step_done.is_none() {
            self.link.now_s = crate::monotonic_s();
        }
        let link = &self.link;
        // A device link that died on an unanswered command or request stays dead.
        let keep_dead = |own: &mut LinkState| {
            let dead = own.dead.take().or_else(|| link.dead.clone());
            *own = LinkState { dead, ..link.clone() };
        };
        for a in [&mut self.arm, &mut self.tool_arm].into_iter().flatten() {
            keep_dead(&mut a.link);
        }
        if let Some(l) = &mut self.landmarks {
            keep_dead(&mut l.link);
        }
        if let Some(c) = &mut self.camera {
            keep_dead(&mut c.link);
        }
        if let Some(e) = &mut self.esu {
            keep_dead(&mut e.readings.link);
        }
        if let Some(p) = &mut self.probe {
            p.link = link.clone();
        }
        for l in [
            self.force.as_mut().map(|s| &mut s.link),
            self.fsr.as_mut().map(|s| &mut s.link),
            self.imu.as_mut().map(|s| &mut s.link),
            self.tool_imu.as_mut().map(|s| &mut s.link),
        ]
        .into_iter()
        .flatten()
        {
            *l = link.clone();
        }
        if self.step_done.is_none() {
            self.drain();
        }
    }
}

/// The tick number of the sync exchange at connect.
const SYNC_TICK: u64 = u64::MAX;

/// A random, non-zero run id (std's hasher keys are random per process;
/// the pid and the clock tell two engines of one process apart).
fn new_run_id() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(crate::monotonic_s().to_bits());
    h.finish().max(1)
}

impl Drop for IpcDrivers {
    /// Tell the drivers the engine has finished (a stepped simulator exits then).
    fn drop(&mut self) {
        let (tick, t_s, run_id) = (self.tick, self.engine_t_s, self.run_id);
        let msg = EngineTick { version: PROTOCOL_VERSION, finished: 1, tick, t_s, dt_s: 0.0, run_id };
        let _ = self.ticks.send_copy(msg);
    }
}

impl Drivers for IpcDrivers {
    fn step(&mut self, dt: f64) {
        self.tick += 1;
        self.engine_t_s += dt;
        // A dead rig is not asked again: each tick would wait out the reply
        // timeout, and a lift riding out the outage (`retract`'s
        // `wait_for_arm`) would take 2,000 of them.
        if self.link.dead.is_none()
            && let Err(why) = self.exchange(self.tick, dt)
        {
            eprintln!("ipc: {why}: the rig's devices are taken as dead");
            if let Some(e) = &mut self.esu {
                e.off_best_effort();
            }
            for a in [&mut self.arm, &mut self.tool_arm].into_iter().flatten() {
                a.hold_best_effort();
            }
            self.link.dead = Some(why);
        }
        if self.link.dead.is_some() && self.step_done.is_some() {
            // The world's clock has stopped with its driver: go on in engine time.
            self.link.now_s += dt;
        }
        // Free-running, share_link takes in what arrived; stepped, the links
        // get the new instant first, so they judge its stamps against it.
        self.share_link();
        if self.step_done.is_some() {
            self.drain();
        }
    }

    fn time_s(&self) -> f64 {
        self.link.now_s
    }

    fn arm(&mut self) -> Option<&mut dyn Arm> {
        self.share_link();
        self.arm.as_mut().map(|a| a as &mut dyn Arm)
    }
    fn probe(&mut self) -> Option<&mut dyn Probe> {
        self.share_link();
        self.probe.as_mut().map(|p| p as &mut dyn Probe)
    }
    fn force(&mut self) -> Option<&mut dyn ForceSensor> {
        self.share_link();
        self.force.as_mut().map(|f| f as &mut dyn ForceSensor)
    }
    fn fsr(&mut self) -> Option<&mut dyn Fsr> {
        self.share_link();
        self.fsr.as_mut().map(|f| f as &mut dyn Fsr)
    }
    fn imu(&mut self) -> Option<&mut dyn Imu> {
        self.share_link();
        self.imu.as_mut().map(|i| i as &mut dyn Imu)
    }
    fn tool_arm(&mut self) -> Option<&mut dyn Arm> {
        self.share_link();
        self.tool_arm.as_mut().map(|a| a as &mut dyn Arm)
    }
    fn tool_imu(&mut self) -> Option<&mut dyn Imu> {
        self.share_link();
        self.tool_imu.as_mut().map(|i| i as &mut dyn Imu)
    }
    fn esu(&mut self) -> Option<&mut dyn Esu> {
        self.share_link();
        self.esu.as_mut().map(|e| e as &mut dyn Esu)
    }
    fn landmarks(&mut self) -> Option<&mut dyn LandmarkFrame> {
        self.share_link();
        self.landmarks.as_mut().map(|l| l as &mut dyn LandmarkFrame)
    }
    fn camera(&mut self) -> Option<&mut dyn SurfaceCamera> {
        self.share_link();
        self.camera.as_mut().map(|c| c as &mut dyn SurfaceCamera)
    }

    fn capabilities(&self) -> Vec<&'static str> {
        let mut v = vec![];
        if self.arm.is_some() {
            v.push(capability::ARM);
        }
        if self.probe.is_some() {
            v.push(capability::PROBE);
        }
        if self.force.is_some() {
            v.push(capability::FORCE);
        }
        if self.fsr.is_some() {
            v.push(capability::FSR);
        }
        if self.imu.is_some() {
            v.push(capability::IMU);
        }
        let marking = [
            (self.tool_arm.is_some(), capability::TOOL_ARM),
            (self.tool_imu.is_some(), capability::TOOL_IMU),
            (self.esu.is_some(), capability::ESU),
            (self.landmarks.is_some(), capability::LANDMARKS),
            (self.camera.is_some(), capability::CAMERA),
        ];
        v.extend(marking.into_iter().filter_map(|(there, c)| there.then_some(c)));
        v
    }
}
