//! sonotree-ipc: the driver protocol between the engine and driver
//! processes, over iceoryx2 shared-memory publish-subscribe.
//!
//! - [`IpcDrivers`] is the engine's side: a [`Drivers`](sonotree_drivers::Drivers)
//!   rig whose devices are whatever driver processes serve the rig's services.
//! - [`serve`] is a driver's side for any in-process backend (the simulator:
//!   `sonotree driver sim`).
//! - [`messages`] are the `#[repr(C)]` payloads.
//!
//! # Services
//!
//! Every service is named `sonotree/<rig>/<device>/<stream>`:
//!
//! | service | payload | from | history |
//! |---|---|---|---|
//! | `arm/info` | `ArmInfo` | driver | 1 |
//! | `arm/state` | `ArmState` (encoders, FK, Jacobian, wrench estimate) | driver, every control period | 1 |
//! | `arm/command` | `ArmCommand` (one publisher: one engine per rig) | engine | 0 |
//! | `arm/ack` | `CommandAck`, one per command | driver | 0 |
//! | `probe/info` | `ProbeInfo` | driver | 1 |
//! | `probe/bmode`, `probe/doppler`, `probe/xplane` | `[u8]` pixels, user header `FrameHeader` | driver, per frame | 1 |
//! | `force/info`, `fsr/info`, `imu/info` | `SensorInfo` | driver | 1 |
//! | `force/wrench`, `fsr/force`, `imu/reading` | `WrenchMsg`, `FsrMsg`, `ImuMsg` | driver | 1 |
//! | `tool_arm/info`, `/state`, `/command`, `/ack` | as the arm's: seed 004's second arm | as the arm's | as the arm's |
//! | `tool_imu/info`, `tool_imu/reading` | `SensorInfo`, `ImuMsg` | driver | 1 |
//! | `esu/info`, `esu/reading` | `SensorInfo`, `EsuMsg` (output voltage, current, setting, on) | driver | 1 |
//! | `esu/command`, `esu/ack` | `EsuCommand` (one publisher), `CommandAck` | engine, driver | 0 |
//! | `landmarks/info` | `LandmarkInfo` (the frame's design) | driver | 1 |
//! | `landmarks/request`, `landmarks/reply` | `LandmarkTouch` (one publisher), `LandmarkReply` | engine, driver | 0 |
//! | `camera/info` | `CameraInfo` | driver | 1 |
//! | `camera/request`, `camera/scan` | `CaptureRequest` (one publisher), `[SurfacePoint]` under `ScanHeader` | engine, driver | 0 |
//! | `engine/tick` | `EngineTick`, every engine tick (the engine's heartbeat; one publisher) | engine | 0 |
//! | `clock/step_done` | `StepDone` (stepped drivers only) | driver | 0 |
//! | `truth/facts` | JSON bytes, user header `TruthFactsHeader` (the simulator only) | driver serving the arm | 1 |
//! | `truth/state` | `[TruthSection]`, user header `TruthState`, after every step and per request | driver serving the arm | 1 |
//! | `truth/request` | `TruthRequest` (the whole truth now, for the end of a run) | the CLI's metrics | 0 |
//! | `truth/burnt` | `[SurfacePoint]` under `TruthBurnt`: the tool's burnt track, with each answer to a request | driver serving the arm | 1 |
//!
//! The `truth/*` services carry a simulator's ground truth for the CLI's
//! run metrics ([`truth`]); no device link reads them, so no skill can.
//!
//! `probe/xplane` carries the longitudinal plane of a matrix probe's X-plane
//! pair; its partner is the `probe/doppler` frame with the same `seq`.
//!
//! Commands and requests (both arms', the ESU's, landmark touches,
//! captures) are numbered and carry the engine's run id; the driver answers
//! each, and the engine waits for the answer with that number within the
//! reply timeout, else the device is dead from then on (its readings and
//! calls are `Silent`). Their services take one publisher, the engine's: no
//! other process can move either arm or switch the ESU on. A driver that
//! stops serving, or whose engine falls silent, switches the ESU off and
//! holds both arms.
//!
//! iceoryx2 hands a late subscriber a service's history only when the
//! publisher next sends, so drivers send their info messages again every
//! [`server::INFO_EVERY`] (the rule for foreign drivers: at least every
//! 100 ms), and an engine connecting to a stepped driver first sends a tick
//! with `dt_s` 0, which asks for the current readings again.
//!
//! # Time, lockstep and liveness
//!
//! A driver that serves `clock/step_done` is *stepped* (the simulator): it
//! advances its world by `dt_s` on each `EngineTick`, publishes every reading
//! of the new instant, then answers `StepDone`. The engine waits for that
//! answer before its next tick, so a run over IPC makes the same decisions,
//! tick for tick, as the same run in-process. Stamps are then simulated time.
//!
//! Otherwise drivers run on their own, stamping readings with the machine's
//! `CLOCK_MONOTONIC` in seconds (Python's `time.monotonic()`), and the engine
//! ticks on the same clock.
//!
//! One clock per rig: a rig that mixes stepped and free-running drivers is
//! refused at connect, and a reading stamped ahead of the engine's clock is
//! rejected, so no age is negative (beyond 1 ms of rounding).
//!
//! Liveness, engine side: a stepped driver that does not answer a tick, or an
//! arm that does not acknowledge a command, within [`ClientOptions::reply_timeout`]
//! (default 100 ms) is dead from then on: every reading of its devices is
//! `DriverError::Silent`, so the `drivers_alive` guard fires on the next
//! tick, and the arm gets one HOLD nobody waits for. A tick or command that
//! cannot be delivered within the same bound is a dead link too. A
//! free-running stream is stale once its newest reading is older than its
//! `silent_after_s`, which the driver declares in its info and the site
//! bounds ([`ClientOptions::site_silence_s`]). Liveness, driver side: a
//! driver that hears no `EngineTick` for its watchdog time (the simulator:
//! 50 ms) holds the arm.
//!
//! One engine per rig: services are checked to have exactly the protocol's
//! settings (one publisher on `engine/tick` and `arm/command`), ticks and
//! commands carry the engine's run id, acknowledgements are matched by seq
//! and run id, and a driver follows one engine at a time.
//!
//! Bad messages (another protocol version, impossible frame sizes, NaN in a
//! pose, a quaternion that is not unit, values beyond any sensor's range)
//! are rejected with a logged reason and counted;
//! [`ClientOptions::garbage_limit`] rejections in a row, or
//! [`ClientOptions::garbage_rate`] of the recent messages, make a device
//! `DriverError::Garbled`, which fails `drivers_alive`.

pub mod client;
pub mod messages;
pub mod server;
pub mod truth;

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{NodeDetails, NodeState, NodeView};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError};
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::publish_subscribe;
use iceoryx2::service::static_config::publish_subscribe::StaticConfig;
use iceoryx2_bb_system_types::file_path::FilePath;

pub use client::{ClientOptions, ConnectError, DeviceMessages, IpcDrivers};
pub use server::{ServeOptions, serve};

/// The devices the protocol carries: every device a rig of the four
/// procedures has.
pub const SERVED_DEVICES: &[&str] = {
    use sonotree_drivers::capability::*;
    &[ARM, PROBE, FORCE, FSR, IMU, TOOL_ARM, TOOL_IMU, ESU, LANDMARKS, CAMERA]
};

use messages::FrameHeader;

/// iceoryx2 across processes.
pub type Ipc = ipc::Service;

/// Device and stream names of the protocol.
pub mod stream {
    pub const ARM_INFO: (&str, &str) = ("arm", "info");
    pub const ARM_STATE: (&str, &str) = ("arm", "state");
    pub const ARM_COMMAND: (&str, &str) = ("arm", "command");
    pub const ARM_ACK: (&str, &str) = ("arm", "ack");
    pub const PROBE_INFO: (&str, &str) = ("probe", "info");
    pub const BMODE: (&str, &str) = ("probe", "bmode");
    pub const DOPPLER: (&str, &str) = ("probe", "doppler");
    pub const XPLANE: (&str, &str) = ("probe", "xplane");
    pub const FORCE_INFO: (&str, &str) = ("force", "info");
    pub const WRENCH: (&str, &str) = ("force", "wrench");
    pub const FSR_INFO: (&str, &str) = ("fsr", "info");
    pub const FSR: (&str, &str) = ("fsr", "force");
    pub const IMU_INFO: (&str, &str) = ("imu", "info");
    pub const IMU: (&str, &str) = ("imu", "reading");
    pub const TOOL_ARM_INFO: (&str, &str) = ("tool_arm", "info");
    pub const TOOL_ARM_STATE: (&str, &str) = ("tool_arm", "state");
    pub const TOOL_ARM_COMMAND: (&str, &str) = ("tool_arm", "command");
    pub const TOOL_ARM_ACK: (&str, &str) = ("tool_arm", "ack");
    pub const TOOL_IMU_INFO: (&str, &str) = ("tool_imu", "info");
    pub const TOOL_IMU: (&str, &str) = ("tool_imu", "reading");
    pub const ESU_INFO: (&str, &str) = ("esu", "info");
    pub const ESU: (&str, &str) = ("esu", "reading");
    pub const ESU_COMMAND: (&str, &str) = ("esu", "command");
    pub const ESU_ACK: (&str, &str) = ("esu", "ack");
    pub const LANDMARK_INFO: (&str, &str) = ("landmarks", "info");
    pub const LANDMARK_REQUEST: (&str, &str) = ("landmarks", "request");
    pub const LANDMARK_REPLY: (&str, &str) = ("landmarks", "reply");
    pub const CAMERA_INFO: (&str, &str) = ("camera", "info");
    pub const CAMERA_REQUEST: (&str, &str) = ("camera", "request");
    pub const CAMERA_SCAN: (&str, &str) = ("camera", "scan");
    pub const ENGINE_TICK: (&str, &str) = ("engine", "tick");
    pub const STEP_DONE: (&str, &str) = ("clock", "step_done");
    pub const TRUTH_FACTS: (&str, &str) = ("truth", "facts");
    pub const TRUTH_STATE: (&str, &str) = ("truth", "state");
    pub const TRUTH_REQUEST: (&str, &str) = ("truth", "request");
    pub const TRUTH_BURNT: (&str, &str) = ("truth", "burnt");

    /// An arm's four streams: info, state, command, ack.
    #[derive(Debug, Clone, Copy)]
    pub struct ArmStreams {
        pub device: &'static str,
        pub info: (&'static str, &'static str),
        pub state: (&'static str, &'static str),
        pub command: (&'static str, &'static str),
        pub ack: (&'static str, &'static str),
    }

    /// The probe arm's.
    pub const PROBE_ARM: ArmStreams =
        ArmStreams { device: "arm", info: ARM_INFO, state: ARM_STATE, command: ARM_COMMAND, ack: ARM_ACK };
    /// Seed 004's second arm, the electrosurgical tool's.
    pub const TOOL_ARM: ArmStreams = ArmStreams {
        device: "tool_arm",
        info: TOOL_ARM_INFO,
        state: TOOL_ARM_STATE,
        command: TOOL_ARM_COMMAND,
        ack: TOOL_ARM_ACK,
    };
}

/// Frames a subscriber queues (the newest is what counts).
const FRAME_BUFFER: usize = 2;
/// Readings and commands a subscriber queues between two drains.
const STATE_BUFFER: usize = 16;

/// An iceoryx2 call that failed, with what was being done.
#[derive(Debug, Clone, PartialEq)]
pub struct IpcError(pub String);

impl std::fmt::Display for IpcError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for IpcError {}

fn ipc_err<E: std::fmt::Debug>(what: impl std::fmt::Display) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError(format!("{what}: {e:?}"))
}

/// `sonotree/<rig>/<device>/<stream>`.
pub fn service_name(rig: &str, (device, stream): (&str, &str)) -> String {
    format!("sonotree/{rig}/{device}/{stream}")
}

/// A rig name is part of every service name: letters, digits, `_` and `-`.
pub fn check_rig_name(rig: &str) -> Result<(), String> {
    if !rig.is_empty() && rig.len() <= 64 && rig.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        Ok(())
    } else {
        Err(format!("rig name '{rig}': use 1 to 64 letters, digits, '_' or '-'"))
    }
}

/// A node that leaves signals to the program (the engine's Ctrl-C handler
/// stops a run safely; iceoryx2's own would swallow it), on the iceoryx2
/// config in `config_file` if given (else iceoryx2's lookup:
/// `config/iceoryx2.toml` in the working directory, then the user's, then
/// `/etc/iceoryx2/iceoryx2.toml`, then its defaults). iceoryx2 logs only
/// errors unless its log level is raised in the environment (its warning
/// that no config file exists is noise: its defaults are what we use).
///
/// Before anything is opened, the resources of dead nodes (a driver or
/// engine killed with SIGKILL) are removed, so that they cannot break this
/// run.
pub fn node(name: &str, config_file: Option<&std::path::Path>) -> Result<Node<Ipc>, IpcError> {
    set_log_level_from_env_or(LogLevel::Error);
    let node_name = NodeName::new(name).map_err(ipc_err("node name"))?;
    let builder = NodeBuilder::new().name(&node_name).signal_handling_mode(SignalHandlingMode::Disabled);
    let builder = match config_file {
        Some(path) => {
            let what = || format!("--iceoryx2-config {}", path.display());
            let file = FilePath::new(path.as_os_str().as_encoded_bytes())
                .map_err(|e| IpcError(format!("{}: not a usable path ({e:?})", what())))?;
            let config = Config::from_file(&file).map_err(|e| {
                IpcError(format!("{}: cannot be read as an iceoryx2 config ({e:?}); fix or remove it", what()))
            })?;
            builder.config(&config)
        }
        None => builder,
    };
    let node = builder.create::<Ipc>().map_err(ipc_err("cannot create the iceoryx2 node"))?;
    remove_dead_nodes(&node);
    Ok(node)
}

/// Remove what dead nodes left behind: their ports stay registered in the
/// services (a dead engine's publisher would take `engine/tick`'s one slot)
/// and their service files and segments stay on disk. A node counts as dead
/// only when iceoryx2 finds its process gone (its monitor is free), so a
/// live peer's node is never touched; one another process is cleaning up
/// is waited for a little, then left to it.
fn remove_dead_nodes(node: &Node<Ipc>) {
    let (mut removed, mut failed) = (0, vec![]);
    let listed = Node::<Ipc>::list(node.config(), |state| {
        if let NodeState::Dead(dead) = state {
            let who = describe_node("dead ", dead.id(), dead.details());
            // A dead node whose details are gone is one iceoryx2 half removed
            // already and cannot finish (InternalError): not worth a line a run.
            let known = dead.details().is_some();
            match dead.blocking_remove_stale_resources(Duration::from_millis(200)) {
                Ok(()) => removed += 1,
                Err(e) if known => failed.push(format!("{who}: {e:?}")),
                Err(_) => {}
            }
        }
        CallbackProgression::Continue
    });
    if removed > 0 {
        eprintln!(
            "ipc: removed what {removed} dead iceoryx2 node(s) left behind (a process killed without cleaning up)"
        );
    }
    if let Some(first) = failed.first() {
        eprintln!(
            "ipc: {} dead iceoryx2 node(s) could not be cleaned up (the first: {first}); once no iceoryx2 \
             process runs, `rm -rf /tmp/iceoryx2 /dev/shm/iox2_*` removes what they left (default paths)",
            failed.len()
        );
    }
    if let Err(e) = listed {
        eprintln!("ipc: cannot list the iceoryx2 nodes to remove dead ones: {e:?}");
    }
}

/// How a service is created or opened: both sides use these settings, so
/// that whichever process comes first creates it the way the other opens it.
#[derive(Clone, Copy)]
enum Qos {
    /// Constant information: the newest is kept for late subscribers.
    Info,
    /// Readings: the newest is kept for late subscribers, a few are queued.
    Reading,
    /// Acknowledgements, step answers: queued, nothing kept.
    Queue,
    /// What only the engine sends (ticks, arm commands): queued, nothing
    /// kept, and one publisher at most, so that a second engine on the same
    /// rig is refused rather than stepping and commanding it too.
    EngineOnly,
}

impl Qos {
    fn settings(self) -> Settings {
        match self {
            Qos::Info => (1, 1, None),
            Qos::Reading => (1, STATE_BUFFER, None),
            Qos::Queue => (0, STATE_BUFFER, None),
            Qos::EngineOnly => (0, STATE_BUFFER, Some(1)),
        }
    }
}

/// (history, subscriber buffer, max publishers when the protocol fixes it).
type Settings = (usize, usize, Option<usize>);

/// Frames: the newest is kept, two are queued.
const FRAME_QOS: Settings = (1, FRAME_BUFFER, None);

/// iceoryx2 opens a service whose limits are at least the ones asked for:
/// a process that created `arm/command` with 8 publishers first would let
/// a second engine in. So the settings are checked to be exactly the
/// protocol's, and a service created otherwise is refused, naming the
/// processes attached to it.
fn verify<S: PortFactory<Service = Ipc, StaticConfig = StaticConfig>>(
    name: &str,
    service: &S,
    (history, buffer, publishers): Settings,
) -> Result<(), IpcError> {
    let c = service.static_config();
    let mut wrong = vec![];
    if c.history_size() != history {
        wrong.push(format!("history {} (the protocol: {history})", c.history_size()));
    }
    if c.subscriber_max_buffer_size() != buffer {
        wrong.push(format!("subscriber buffer {} (the protocol: {buffer})", c.subscriber_max_buffer_size()));
    }
    if !c.has_safe_overflow() {
        wrong.push("safe overflow off (the protocol: on)".to_string());
    }
    if let Some(p) = publishers
        && c.max_publishers() != p
    {
        wrong.push(format!("max_publishers {} (the protocol: {p})", c.max_publishers()));
    }
    if wrong.is_empty() {
        return Ok(());
    }
    let mut nodes = vec![];
    let _ = service.nodes(|n| {
        nodes.push(match &n {
            NodeState::Alive(v) => describe_node("", v.id(), v.details()),
            NodeState::Dead(v) => describe_node("dead ", v.id(), v.details()),
            NodeState::Inaccessible(id) => format!("node {id:?} (inaccessible)"),
            NodeState::Undefined(id) => format!("node {id:?} (undefined)"),
        });
        CallbackProgression::Continue
    });
    Err(IpcError(format!(
        "service {name} was created with other settings than the protocol's: {}; attached: {}. \
         A process that is not a sonotree driver or engine created it first: stop it, then start the \
         driver again (or use another --rig)",
        wrong.join(", "),
        if nodes.is_empty() { "no node".to_string() } else { nodes.join(", ") }
    )))
}

fn describe_node(state: &str, id: &UniqueNodeId, details: &Option<NodeDetails>) -> String {
    match details {
        Some(d) => format!(
            "{state}node '{}' (process {}, {})",
            d.name().as_str(),
            d.process_id().value(),
            d.executable().as_string()
        ),
        None => format!("{state}node {id:?}"),
    }
}

fn open_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    qos: Qos,
) -> Result<PubSub<T, ()>, IpcError> {
    let name = service_name(rig, which);
    let sname = ServiceName::new(&name).map_err(ipc_err(format!("service name {name}")))?;
    let settings = qos.settings();
    let (history, buffer, publishers) = settings;
    let builder = node.service_builder(&sname).publish_subscribe::<T>();
    let builder = match publishers {
        Some(p) => builder.max_publishers(p),
        None => builder,
    };
    let service = builder
        .enable_safe_overflow(true)
        .history_size(history)
        .subscriber_max_buffer_size(buffer)
        .open_or_create()
        .map_err(open_err(&name))?;
    verify(&name, &service, settings)?;
    Ok(service)
}

type PubSub<T, H> = publish_subscribe::PortFactory<Ipc, T, H>;
type FrameService = PubSub<[u8], FrameHeader>;

fn open_err(name: &str) -> impl FnOnce(PublishSubscribeOpenOrCreateError) -> IpcError + '_ {
    move |e| {
        let hint = if matches!(
            e,
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleOverflowBehavior
                    | PublishSubscribeOpenError::DoesNotSupportRequestedMinBufferSize
                    | PublishSubscribeOpenError::DoesNotSupportRequestedMinHistorySize
                    | PublishSubscribeOpenError::DoesNotSupportRequestedAmountOfPublishers
            )
        ) {
            ": it was created with other settings than the protocol's, by a process that is not a sonotree \
             driver or engine; stop that process (or use another --rig)"
        } else if matches!(
            e,
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(PublishSubscribeOpenError::HangsInCreation)
        ) {
            ": a process that was creating it was killed midway, and iceoryx2 0.10 keeps such a service half \
             made until its files are removed. Use another --rig, or, once no iceoryx2 process runs, \
             `rm -rf /tmp/iceoryx2 /dev/shm/iox2_*` (default paths)"
        } else {
            ""
        };
        IpcError(format!("service {name}: {e:?}{hint}"))
    }
}

fn open_frame_service(node: &Node<Ipc>, rig: &str, which: (&str, &str)) -> Result<FrameService, IpcError> {
    open_slice_service::<u8, FrameHeader>(node, rig, which, FRAME_QOS)
}

/// A service of variable-size payloads (`[T]`) with a user header `H`.
fn open_slice_service<T, H>(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    settings: Settings,
) -> Result<PubSub<[T], H>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
    H: std::fmt::Debug + ZeroCopySend + 'static,
{
    let name = service_name(rig, which);
    let sname = ServiceName::new(&name).map_err(ipc_err(format!("service name {name}")))?;
    let (history, buffer, _) = settings;
    let service = node
        .service_builder(&sname)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .enable_safe_overflow(true)
        .history_size(history)
        .subscriber_max_buffer_size(buffer)
        .open_or_create()
        .map_err(open_err(&name))?;
    verify(&name, &service, settings)?;
    Ok(service)
}

/// What a send does when a subscriber's buffer is full (possible only on a
/// service without safe overflow, which [`verify`] refuses): it retries for
/// at most `bound`, then drops the sample for that subscriber and fails,
/// which the caller treats as a dead link. No send waits longer.
pub(crate) fn backpressure(bound: Duration) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send + 'static {
    move |info| {
        if info.elapsed_time < bound { BackpressureAction::Retry } else { BackpressureAction::DiscardDataAndFail }
    }
}

/// A publisher of `T` on a protocol stream whose sends wait at most `bound`.
pub(crate) fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    qos: Qos,
    bound: Duration,
) -> Result<Publisher<Ipc, T, ()>, IpcError> {
    open_service::<T>(node, rig, which, qos)?
        .publisher_builder()
        .set_backpressure_handler(backpressure(bound))
        .create()
        .map_err(ipc_err(format!("publisher on {}", service_name(rig, which))))
}

/// A subscriber of `T` on a protocol stream.
pub(crate) fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    qos: Qos,
) -> Result<Subscriber<Ipc, T, ()>, IpcError> {
    open_service::<T>(node, rig, which, qos)?
        .subscriber_builder()
        .create()
        .map_err(ipc_err(format!("subscriber on {}", service_name(rig, which))))
}

/// Polls `f` until it yields a value or `deadline` passes, waiting as
/// [`back_off`] says between polls.
pub(crate) fn poll_until<T>(deadline: Instant, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        back_off(start.elapsed());
    }
}

/// One pause of a wait that has lasted `waited`: spinning for the first
/// 50 us (a lockstep answer usually comes within them), then yielding the
/// core, then sleeping 100 us at a time so that a long wait costs no CPU.
pub(crate) fn back_off(waited: Duration) {
    if waited < Duration::from_micros(50) {
        std::hint::spin_loop();
    } else if waited < Duration::from_millis(2) {
        std::thread::yield_now();
    } else {
        std::thread::sleep(Duration::from_micros(100));
    }
}

/// The machine's monotonic clock in seconds: what free-running drivers stamp
/// readings with (`CLOCK_MONOTONIC`, shared by every process on the machine).
pub fn monotonic_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests;
