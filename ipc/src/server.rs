//! A driver's side of the protocol for any in-process backend: [`serve`]
//! publishes the backend's devices on `sonotree/<rig>/...` and carries out
//! the engine's commands. `sonotree driver sim` serves the simulator with it.
//!
//! Stepped (the simulator, in lockstep): the backend advances only on an
//! `EngineTick`, by its `dt_s`, then every new reading is published and the
//! tick is answered on `clock/step_done`. Free-running: the backend advances
//! by the wall clock, one period at a time.
//!
//! Watchdog: when no engine tick has come for `watchdog` while the engine
//! had been ticking, the arm is told to hold, once, and the driver says so.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use nalgebra::{Vector3, Vector6};
use sonotree_drivers::{DriverError, Drivers, Frame, GroundTruth, Twist, capability};

use crate::client::pose_array;
use crate::messages::*;
use crate::truth::TruthPorts;
use crate::{FrameService, Ipc, IpcError, Qos, ipc_err, publisher, stream, subscriber};

/// How a backend is served.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub rig: String,
    /// Advance on engine ticks (lockstep) instead of the wall clock.
    pub stepped: bool,
    /// Free-running: the backend's period, s.
    pub period_s: f64,
    /// Hold the arm when the engine has been silent this long.
    pub watchdog: Duration,
    /// Capability names of the devices to serve (a subset of the backend's;
    /// empty: all).
    pub devices: Vec<String>,
    /// A reading older than this many of its periods is stale (declared to the engine).
    pub silent_after_periods: u32,
    /// Return once the engine says it has finished.
    pub exit_when_engine_finishes: bool,
    /// An iceoryx2 config file (root path, prefix) instead of iceoryx2's lookup.
    pub iceoryx2_config: Option<std::path::PathBuf>,
    /// The backend's ground truth, for the CLI's run metrics: when it gives
    /// one and the arm is served, the `truth/*` services carry it (see
    /// [`crate::truth`]). A function, so that this crate need not know
    /// which backends have a truth (the simulator's `SimWorld`).
    pub truth: Option<TruthOf>,
}

/// The ground truth of a backend, if it has one.
pub type TruthOf = fn(&dyn Drivers) -> Option<&dyn GroundTruth>;

impl ServeOptions {
    pub fn new(rig: &str) -> ServeOptions {
        ServeOptions {
            rig: rig.to_string(),
            stepped: true,
            period_s: 1e-3,
            watchdog: Duration::from_millis(50),
            devices: vec![],
            silent_after_periods: 5,
            exit_when_engine_finishes: true,
            iceoryx2_config: None,
            truth: None,
        }
    }
}

/// Why [`serve`] returned.
#[derive(Debug, Clone, PartialEq)]
pub enum ServeEnd {
    /// The engine said it had finished.
    EngineFinished { ticks: u64 },
    /// `stop` was set (Ctrl-C).
    Stopped,
}

/// Which of the backend's arms a port serves.
type ArmOf = for<'a> fn(&'a mut dyn Drivers) -> Option<&'a mut dyn sonotree_drivers::Arm>;

struct ArmPorts {
    streams: stream::ArmStreams,
    of: ArmOf,
    state: Publisher<Ipc, ArmState, ()>,
    commands: Subscriber<Ipc, ArmCommand, ()>,
    acks: Publisher<Ipc, CommandAck, ()>,
    info: Info<ArmInfo>,
    dof: usize,
    last: (u64, u64),
}

struct FramePorts {
    bmode: Publisher<Ipc, [u8], FrameHeader>,
    doppler: Option<Publisher<Ipc, [u8], FrameHeader>>,
    xplane: Option<Publisher<Ipc, [u8], FrameHeader>>,
    info: Info<ProbeInfo>,
    last: [u64; 3],
}

struct SensorPorts<M: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Ipc, M, ()>,
    info: Info<SensorInfo>,
    last: u64,
}

/// The ESU: its readings, and the engine's switching of its output.
struct EsuPorts {
    reading: SensorPorts<EsuMsg>,
    commands: Subscriber<Ipc, EsuCommand, ()>,
    acks: Publisher<Ipc, CommandAck, ()>,
}

/// The landmark frame: its design, and the engine's touches.
struct LandmarkPorts {
    info: Info<LandmarkInfo>,
    requests: Subscriber<Ipc, LandmarkTouch, ()>,
    replies: Publisher<Ipc, LandmarkReply, ()>,
}

/// The surface camera: captures on the engine's request.
struct CameraPorts {
    info: Info<CameraInfo>,
    requests: Subscriber<Ipc, CaptureRequest, ()>,
    scans: Publisher<Ipc, [SurfacePoint], ScanHeader>,
}

/// What the engine can see of the served devices.
struct Ports {
    arm: Option<ArmPorts>,
    probe: Option<FramePorts>,
    force: Option<SensorPorts<WrenchMsg>>,
    fsr: Option<SensorPorts<FsrMsg>>,
    imu: Option<SensorPorts<ImuMsg>>,
    /// Seed 004's marking rig.
    tool_arm: Option<ArmPorts>,
    tool_imu: Option<SensorPorts<ImuMsg>>,
    esu: Option<EsuPorts>,
    landmarks: Option<LandmarkPorts>,
    camera: Option<CameraPorts>,
    ticks: Subscriber<Ipc, EngineTick, ()>,
    step_done: Option<Publisher<Ipc, StepDone, ()>>,
    stepped: bool,
    /// The ground truth's publishers, and how to get the truth from the backend.
    truth: Option<(TruthPorts, TruthOf)>,
}

pub(crate) fn frame_publisher(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    bytes: usize,
    bound: Duration,
) -> Result<Publisher<Ipc, [u8], FrameHeader>, IpcError> {
    let service: FrameService = crate::open_frame_service(node, rig, which)?;
    service
        .publisher_builder()
        .set_backpressure_handler(crate::backpressure(bound))
        .initial_max_slice_len(bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(ipc_err(format!("publisher on {}", crate::service_name(rig, which))))
}

/// A device's info and its publisher. iceoryx2 hands a late subscriber the
/// history only when the publisher next sends, so info is sent again every
/// [`INFO_EVERY`]: an engine that starts later gets it within that time.
pub(crate) struct Info<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> {
    publisher: Publisher<Ipc, T, ()>,
    value: T,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Info<T> {
    pub(crate) fn send(&self) -> Result<(), IpcError> {
        self.publisher.send_copy(self.value).map(|_| ()).map_err(ipc_err("send an info message"))
    }
}

/// How often a driver sends its info messages again.
pub const INFO_EVERY: Duration = Duration::from_millis(50);

pub(crate) fn send_info<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<Ipc>,
    rig: &str,
    which: (&str, &str),
    value: T,
    bound: Duration,
) -> Result<Info<T>, IpcError> {
    let info = Info { publisher: publisher::<T>(node, rig, which, Qos::Info, bound)?, value };
    info.send()?;
    Ok(info)
}

impl Ports {
    fn create(node: &Node<Ipc>, d: &mut dyn Drivers, o: &ServeOptions) -> Result<Ports, IpcError> {
        let rig = o.rig.as_str();
        // No send waits longer than the engine's own silence would make the arm hold.
        let bound = o.watchdog;
        let serves = |c: &str| o.devices.is_empty() || o.devices.iter().any(|d| d == c);
        let stepped = o.stepped as u32;
        let quiet = o.silent_after_periods.max(1) as f64;
        // The truth is of the world the arm moves. Its publishers come first,
        // before any info message: once an engine has connected (it waits
        // for the infos), whether the rig publishes a truth is settled.
        let truth = match o.truth {
            Some(of) if d.arm().is_some() && serves(capability::ARM) => match of(&*d) {
                Some(t) => Some((TruthPorts::create(node, rig, t, bound)?, of)),
                None => None,
            },
            _ => None,
        };
        let arm_ports = |a: &mut dyn sonotree_drivers::Arm, streams, of| {
            arm_ports(node, rig, a, streams, of, (o.period_s, quiet, stepped), bound)
        };
        let arm = match d.arm().filter(|_| serves(capability::ARM)) {
            Some(a) => Some(arm_ports(a, stream::PROBE_ARM, |d| d.arm())?),
            None => None,
        };
        let tool_arm = match d.tool_arm().filter(|_| serves(capability::TOOL_ARM)) {
            Some(a) => Some(arm_ports(a, stream::TOOL_ARM, |d| d.tool_arm())?),
            None => None,
        };
        let probe = match d.probe().filter(|_| serves(capability::PROBE)) {
            Some(p) => {
                let g = p.geometry();
                let (bmode_hz, doppler_hz) = (p.bmode_rate_hz(), p.doppler_rate_hz());
                let xplane = doppler_hz > 0.0 && !matches!(p.latest_xplane(), Err(DriverError::NotAvailable { .. }));
                let info = ProbeInfo {
                    version: PROTOCOL_VERSION,
                    width_px: g.width_px,
                    height_px: g.height_px,
                    xplane: xplane as u32,
                    spacing_m: g.spacing_m,
                    width_m: g.width_m,
                    depth_m: g.depth_m,
                    bmode_rate_hz: bmode_hz,
                    doppler_rate_hz: doppler_hz,
                    silent_after_s: quiet / bmode_hz,
                    stepped,
                    _reserved: 0,
                };
                let pixels = g.width_px as usize * g.height_px as usize;
                Some(FramePorts {
                    bmode: frame_publisher(node, rig, stream::BMODE, pixels, bound)?,
                    doppler: (doppler_hz > 0.0)
                        .then(|| frame_publisher(node, rig, stream::DOPPLER, pixels * 3, bound))
                        .transpose()?,
                    xplane: xplane
                        .then(|| frame_publisher(node, rig, stream::XPLANE, pixels * 3, bound))
                        .transpose()?,
                    info: send_info(node, rig, stream::PROBE_INFO, info, bound)?,
                    last: [0; 3],
                })
            }
            None => None,
        };
        let sensor_info =
            |rate_hz: f64| SensorInfo { version: PROTOCOL_VERSION, stepped, rate_hz, silent_after_s: quiet / rate_hz };
        let force = match d.force().filter(|_| serves(capability::FORCE)) {
            Some(f) => Some(SensorPorts {
                info: send_info(node, rig, stream::FORCE_INFO, sensor_info(f.rate_hz()), bound)?,
                publisher: publisher(node, rig, stream::WRENCH, Qos::Reading, bound)?,
                last: 0,
            }),
            None => None,
        };
        let fsr = match d.fsr().filter(|_| serves(capability::FSR)) {
            Some(f) => Some(SensorPorts {
                info: send_info(node, rig, stream::FSR_INFO, sensor_info(f.rate_hz()), bound)?,
                publisher: publisher(node, rig, stream::FSR, Qos::Reading, bound)?,
                last: 0,
            }),
            None => None,
        };
        let imu = match d.imu().filter(|_| serves(capability::IMU)) {
            Some(i) => Some(SensorPorts {
                info: send_info(node, rig, stream::IMU_INFO, sensor_info(i.rate_hz()), bound)?,
                publisher: publisher(node, rig, stream::IMU, Qos::Reading, bound)?,
                last: 0,
            }),
            None => None,
        };
        let tool_imu = match d.tool_imu().filter(|_| serves(capability::TOOL_IMU)) {
            Some(i) => Some(SensorPorts {
                info: send_info(node, rig, stream::TOOL_IMU_INFO, sensor_info(i.rate_hz()), bound)?,
                publisher: publisher(node, rig, stream::TOOL_IMU, Qos::Reading, bound)?,
                last: 0,
            }),
            None => None,
        };
        let esu = match d.esu().filter(|_| serves(capability::ESU)) {
            Some(e) => Some(EsuPorts {
                reading: SensorPorts {
                    info: send_info(node, rig, stream::ESU_INFO, sensor_info(e.rate_hz()), bound)?,
                    publisher: publisher(node, rig, stream::ESU, Qos::Reading, bound)?,
                    last: 0,
                },
                commands: subscriber(node, rig, stream::ESU_COMMAND, Qos::EngineOnly)?,
                acks: publisher(node, rig, stream::ESU_ACK, Qos::Queue, bound)?,
            }),
            None => None,
        };
        let landmarks = match d.landmarks().filter(|_| serves(capability::LANDMARKS)) {
            Some(l) => {
                let design = l.design();
                if design.len() > MAX_LANDMARKS {
                    return Err(IpcError(format!(
                        "the landmark frame has {} landmarks; the protocol carries at most {MAX_LANDMARKS}",
                        design.len()
                    )));
                }
                let mut info = LandmarkInfo {
                    version: PROTOCOL_VERSION,
                    count: design.len() as u32,
                    design_m: [[0.0; 3]; MAX_LANDMARKS],
                };
                for (slot, p) in info.design_m.iter_mut().zip(&design) {
                    *slot = p.coords.into();
                }
                Some(LandmarkPorts {
                    info: send_info(node, rig, stream::LANDMARK_INFO, info, bound)?,
                    requests: subscriber(node, rig, stream::LANDMARK_REQUEST, Qos::EngineOnly)?,
                    replies: publisher(node, rig, stream::LANDMARK_REPLY, Qos::Queue, bound)?,
                })
            }
            None => None,
        };
        let camera = match d.camera().filter(|_| serves(capability::CAMERA)) {
            Some(_) => Some(CameraPorts {
                info: send_info(
                    node,
                    rig,
                    stream::CAMERA_INFO,
                    CameraInfo { version: PROTOCOL_VERSION, stepped, max_points: MAX_SURFACE_POINTS as u64 },
                    bound,
                )?,
                requests: subscriber(node, rig, stream::CAMERA_REQUEST, Qos::EngineOnly)?,
                scans: crate::open_slice_service::<SurfacePoint, ScanHeader>(
                    node,
                    rig,
                    stream::CAMERA_SCAN,
                    Qos::Queue.settings(),
                )?
                .publisher_builder()
                .set_backpressure_handler(crate::backpressure(bound))
                .initial_max_slice_len(MAX_SURFACE_POINTS)
                .allocation_strategy(AllocationStrategy::Static)
                .create()
                .map_err(ipc_err(format!("publisher on {}", crate::service_name(rig, stream::CAMERA_SCAN))))?,
            }),
            None => None,
        };
        Ok(Ports {
            arm,
            probe,
            force,
            fsr,
            imu,
            tool_arm,
            tool_imu,
            esu,
            landmarks,
            camera,
            ticks: subscriber(node, rig, stream::ENGINE_TICK, Qos::EngineOnly)?,
            step_done: if o.stepped { Some(publisher(node, rig, stream::STEP_DONE, Qos::Queue, bound)?) } else { None },
            stepped: o.stepped,
            truth,
        })
    }

    /// Send every info message again (for engines that came since).
    fn send_infos(&self) -> Result<(), IpcError> {
        if let Some((t, _)) = &self.truth {
            t.send_facts()?;
        }
        for a in [&self.arm, &self.tool_arm].into_iter().flatten() {
            a.info.send()?;
        }
        if let Some(p) = &self.probe {
            p.info.send()?;
        }
        for info in [
            &self.force.as_ref().map(|s| &s.info),
            &self.fsr.as_ref().map(|s| &s.info),
            &self.imu.as_ref().map(|s| &s.info),
            &self.tool_imu.as_ref().map(|s| &s.info),
            &self.esu.as_ref().map(|s| &s.reading.info),
        ]
        .into_iter()
        .flatten()
        {
            info.send()?;
        }
        if let Some(l) = &self.landmarks {
            l.info.send()?;
        }
        if let Some(c) = &self.camera {
            c.info.send()?;
        }
        Ok(())
    }

    /// Answer the metrics' requests for the whole truth now; whether there were any.
    fn truth_requests(&mut self, d: &dyn Drivers) -> Result<bool, IpcError> {
        let Some((ports, of)) = &mut self.truth else { return Ok(false) };
        if !ports.requested() {
            return Ok(false);
        }
        let Some(truth) = of(d) else { return Ok(false) };
        let now_s = d.time_s();
        let stamp = if self.stepped { now_s } else { crate::monotonic_s() };
        Ok(ports.answer(truth, stamp)? > 0)
    }

    /// Carry out every queued command and request of the followed engine
    /// and answer it: both arms', the ESU's, the landmark touches and the
    /// captures, in that order.
    fn commands(
        &mut self,
        d: &mut dyn Drivers,
        follow: &mut Follow,
        say: &mut dyn FnMut(&str),
    ) -> Result<(), IpcError> {
        let stepped = self.stepped;
        for a in [&mut self.arm, &mut self.tool_arm].into_iter().flatten() {
            let device = a.streams.device;
            each_request(&a.commands, device, follow, say, |c: &ArmCommand, valid| {
                let result = valid.and_then(|()| match (a.of)(d) {
                    Some(arm) => execute(arm, c, a.dof, device),
                    None => Err(DriverError::NotAvailable { device, what: "an arm" }),
                });
                a.acks.send_copy(ack(c.seq, c.run_id, result)).map(drop).map_err(ipc_err("send an acknowledgement"))
            })?;
        }
        if let Some(e) = &mut self.esu {
            each_request(&e.commands, "esu", follow, say, |c: &EsuCommand, valid| {
                let result = valid.and_then(|()| match d.esu() {
                    Some(esu) => esu.set_output(c.on != 0),
                    None => Err(DriverError::NotAvailable { device: "esu", what: "an ESU" }),
                });
                e.acks.send_copy(ack(c.seq, c.run_id, result)).map(drop).map_err(ipc_err("answer an ESU command"))
            })?;
        }
        if let Some(l) = &mut self.landmarks {
            each_request(&l.requests, "landmarks", follow, say, |r: &LandmarkTouch, valid| {
                let result = valid.and_then(|()| match d.landmarks() {
                    Some(frame) => frame.touch(r.arm as usize, r.index as usize),
                    None => Err(DriverError::NotAvailable { device: "landmarks", what: "a landmark frame" }),
                });
                let point_m = result.as_ref().map_or([0.0; 3], |p| p.coords.into());
                let reply = LandmarkReply { ack: ack(r.seq, r.run_id, result.map(|_| ())), point_m };
                l.replies.send_copy(reply).map(drop).map_err(ipc_err("answer a landmark touch"))
            })?;
        }
        if let Some(c) = &mut self.camera {
            each_request(&c.requests, "camera", follow, say, |r: &CaptureRequest, valid| {
                let result = valid.and_then(|()| match d.camera() {
                    Some(camera) => camera.capture().and_then(|scan| {
                        if scan.points_ref.len() > MAX_SURFACE_POINTS {
                            Err(DriverError::InvalidCommand {
                                device: "camera",
                                detail: format!(
                                    "a capture of {} points; the protocol carries at most {MAX_SURFACE_POINTS}",
                                    scan.points_ref.len()
                                ),
                            })
                        } else {
                            Ok(scan)
                        }
                    }),
                    None => Err(DriverError::NotAvailable { device: "camera", what: "a camera" }),
                });
                let shift = if stepped { 0.0 } else { crate::monotonic_s() - d.time_s() };
                send_scan(&c.scans, r.seq, r.run_id, result, shift)
            })?;
        }
        Ok(())
    }

    /// Publish the backend's readings: the new ones, or all of them (`again`).
    fn publish(&mut self, d: &mut dyn Drivers, again: bool) -> Result<(), IpcError> {
        let now_s = d.time_s();
        // Stepped, stamps are the backend's (simulated) time; free-running,
        // CLOCK_MONOTONIC, the time every free-running driver stamps with.
        let shift = if self.stepped { 0.0 } else { crate::monotonic_s() - now_s };
        if let Some((ports, of)) = &mut self.truth
            && let Some(truth) = of(&*d)
        {
            if again {
                ports.send_facts()?;
            }
            ports.send_state(truth, now_s + shift, 0)?;
        }
        for ports in [&mut self.arm, &mut self.tool_arm].into_iter().flatten() {
            if let Some(arm) = (ports.of)(d) {
                publish_arm(ports, arm, now_s, shift, again)?;
            }
        }
        if let (Some(ports), Some(probe)) = (&mut self.probe, d.probe()) {
            if let Ok(f) = probe.latest_bmode() {
                send_frame(&ports.bmode, &f, shift, &mut ports.last[0], again)?;
            }
            if let Some(p) = &ports.doppler
                && let Ok(f) = probe.latest_doppler()
            {
                send_frame(p, &f, shift, &mut ports.last[1], again)?;
            }
            if let Some(p) = &ports.xplane
                && let Ok((_, long)) = probe.latest_xplane()
            {
                send_frame(p, &long, shift, &mut ports.last[2], again)?;
            }
        }
        if let (Some(ports), Some(f)) = (&mut self.force, d.force()) {
            let (seq, stamp_s, force_n, torque_nm) = match f.wrench() {
                Ok(w) => (w.stamp.seq, w.stamp.t_s, w.wrench_base.force.into(), w.wrench_base.torque.into()),
                Err(DriverError::NonFinite { .. }) => (0, now_s, [f64::NAN; 3], [0.0; 3]),
                Err(_) => (ports.last, -1.0, [0.0; 3], [0.0; 3]),
            };
            if stamp_s >= 0.0 && (again || seq != ports.last || seq == 0) {
                let stamp_s = stamp_s + shift;
                let m = WrenchMsg { version: PROTOCOL_VERSION, _reserved: 0, seq, stamp_s, force_n, torque_nm };
                ports.publisher.send_copy(m).map_err(ipc_err("send the wrench"))?;
                ports.last = seq;
            }
        }
        if let (Some(ports), Some(f)) = (&mut self.fsr, d.fsr()) {
            let (seq, stamp_s, force_n) = match f.force() {
                Ok(r) => (r.stamp.seq, r.stamp.t_s, r.force_n),
                Err(DriverError::NonFinite { .. }) => (0, now_s, f64::NAN),
                Err(_) => (ports.last, -1.0, 0.0),
            };
            if stamp_s >= 0.0 && (again || seq != ports.last || seq == 0) {
                let m = FsrMsg { version: PROTOCOL_VERSION, _reserved: 0, seq, stamp_s: stamp_s + shift, force_n };
                ports.publisher.send_copy(m).map_err(ipc_err("send the FSR reading"))?;
                ports.last = seq;
            }
        }
        if let (Some(ports), Some(i)) = (&mut self.imu, d.imu()) {
            publish_imu(ports, i, now_s, shift, again)?;
        }
        if let (Some(ports), Some(i)) = (&mut self.tool_imu, d.tool_imu()) {
            publish_imu(ports, i, now_s, shift, again)?;
        }
        if let (Some(ports), Some(e)) = (&mut self.esu, d.esu()) {
            let ports = &mut ports.reading;
            let (seq, stamp_s, active, u, i, p) = match e.reading() {
                Ok(r) => (r.stamp.seq, r.stamp.t_s, r.active, r.voltage_v, r.current_a, r.power_set_w),
                Err(DriverError::NonFinite { .. }) => (0, now_s, false, f64::NAN, f64::NAN, 0.0),
                Err(_) => (ports.last, -1.0, false, 0.0, 0.0, 0.0),
            };
            if stamp_s >= 0.0 && (again || seq != ports.last || seq == 0) {
                let m = EsuMsg {
                    version: PROTOCOL_VERSION,
                    active: active as u32,
                    seq,
                    stamp_s: stamp_s + shift,
                    voltage_v: u,
                    current_a: i,
                    power_set_w: p,
                };
                ports.publisher.send_copy(m).map_err(ipc_err("send the ESU reading"))?;
                ports.last = seq;
            }
        }
        Ok(())
    }
}

/// An arm's ports on `streams`, its info sent. `timing`: the state's
/// period, the periods after which a reading is stale, stepped.
fn arm_ports(
    node: &Node<Ipc>,
    rig: &str,
    a: &mut dyn sonotree_drivers::Arm,
    streams: stream::ArmStreams,
    of: ArmOf,
    (period_s, quiet, stepped): (f64, f64, u32),
    bound: Duration,
) -> Result<ArmPorts, IpcError> {
    let dof = a.dof();
    let device = streams.device;
    if dof > MAX_JOINTS {
        return Err(IpcError(format!("the {device} has {dof} joints; the protocol carries at most {MAX_JOINTS}")));
    }
    let l = a.limits().clone();
    let mut info = ArmInfo {
        version: PROTOCOL_VERSION,
        dof: dof as u32,
        q_min: [0.0; MAX_JOINTS],
        q_max: [0.0; MAX_JOINTS],
        qd_max: [0.0; MAX_JOINTS],
        max_linear_speed: l.max_linear_speed,
        max_angular_speed: l.max_angular_speed,
        t_flange_probe: pose_array(&a.t_flange_probe()),
        state_period_s: period_s,
        silent_after_s: period_s * quiet,
        stepped,
        _reserved: 0,
    };
    if [&l.q_min, &l.q_max, &l.qd_max].iter().any(|v| v.len() < dof) {
        return Err(IpcError(format!("the {device}'s limits do not cover its {dof} joints")));
    }
    info.q_min[..dof].copy_from_slice(&l.q_min[..dof]);
    info.q_max[..dof].copy_from_slice(&l.q_max[..dof]);
    info.qd_max[..dof].copy_from_slice(&l.qd_max[..dof]);
    Ok(ArmPorts {
        streams,
        of,
        info: send_info(node, rig, streams.info, info, bound)?,
        state: publisher(node, rig, streams.state, Qos::Reading, bound)?,
        commands: subscriber(node, rig, streams.command, Qos::EngineOnly)?,
        acks: publisher(node, rig, streams.ack, Qos::Queue, bound)?,
        dof,
        last: (0, 0),
    })
}

/// Publish an arm's state: when new, or `again`.
fn publish_arm(
    ports: &mut ArmPorts,
    arm: &mut dyn sonotree_drivers::Arm,
    now_s: f64,
    shift: f64,
    again: bool,
) -> Result<(), IpcError> {
    let dof = ports.dof;
    let mut m = ArmState {
        version: PROTOCOL_VERSION,
        dof: dof as u32,
        joints_seq: 0,
        joints_stamp_s: 0.0,
        q: [0.0; MAX_JOINTS],
        t_base_flange: [0.0; 7],
        jacobian: [0.0; 6 * MAX_JOINTS],
        wrench_seq: 0,
        wrench_stamp_s: 0.0,
        wrench_force: [0.0; 3],
        wrench_torque: [0.0; 3],
        joints_valid: 0,
        wrench_valid: 0,
    };
    match (arm.joint_positions(), arm.t_base_flange(), arm.jacobian()) {
        (Ok(j), Ok(t), Ok(jac)) if j.q.len() >= dof && jac.ncols() >= dof => {
            m.joints_seq = j.stamp.seq;
            m.joints_stamp_s = j.stamp.t_s + shift;
            m.q[..dof].copy_from_slice(&j.q[..dof]);
            m.t_base_flange = pose_array(&t);
            m.jacobian[..6 * dof].copy_from_slice(&jac.as_slice()[..6 * dof]);
            m.joints_valid = 1;
        }
        (Err(DriverError::NonFinite { .. }), ..) => {
            // As a broken encoder would send it: the engine refuses it.
            m.q = [f64::NAN; MAX_JOINTS];
            m.joints_stamp_s = now_s + shift;
            m.joints_valid = 1;
        }
        _ => {}
    }
    match arm.external_wrench() {
        Ok(w) => {
            m.wrench_seq = w.stamp.seq;
            m.wrench_stamp_s = w.stamp.t_s + shift;
            m.wrench_force = w.wrench_base.force.into();
            m.wrench_torque = w.wrench_base.torque.into();
            m.wrench_valid = 1;
        }
        Err(DriverError::NonFinite { .. }) => {
            m.wrench_force = [f64::NAN; 3];
            m.wrench_stamp_s = now_s + shift;
            m.wrench_valid = 1;
        }
        Err(_) => {}
    }
    let seqs = (m.joints_seq, m.wrench_seq);
    let new = seqs != ports.last || m.joints_valid + m.wrench_valid < 2;
    if (again || new) && m.joints_valid + m.wrench_valid > 0 {
        ports.state.send_copy(m).map_err(ipc_err("send the arm state"))?;
        ports.last = seqs;
    }
    Ok(())
}

/// Publish an IMU's reading: when new, or `again`.
fn publish_imu(
    ports: &mut SensorPorts<ImuMsg>,
    i: &mut dyn sonotree_drivers::Imu,
    now_s: f64,
    shift: f64,
    again: bool,
) -> Result<(), IpcError> {
    let (seq, stamp_s, g, w) = match i.reading() {
        Ok(r) => (r.stamp.seq, r.stamp.t_s, r.gravity_probe.into(), r.angular_rate_probe.into()),
        Err(DriverError::NonFinite { .. }) => (0, now_s, [f64::NAN; 3], [0.0; 3]),
        Err(_) => (ports.last, -1.0, [0.0; 3], [0.0; 3]),
    };
    if stamp_s >= 0.0 && (again || seq != ports.last || seq == 0) {
        let m = ImuMsg {
            version: PROTOCOL_VERSION,
            _reserved: 0,
            seq,
            stamp_s: stamp_s + shift,
            gravity_probe: g,
            angular_rate_probe: w,
        };
        ports.publisher.send_copy(m).map_err(ipc_err("send the IMU reading"))?;
        ports.last = seq;
    }
    Ok(())
}

/// A capture's answer on `camera/scan`: its points in a shared-memory loan,
/// or none and why.
fn send_scan(
    p: &Publisher<Ipc, [SurfacePoint], ScanHeader>,
    seq: u64,
    run_id: u64,
    result: Result<sonotree_drivers::SurfaceScan, DriverError>,
    shift_s: f64,
) -> Result<(), IpcError> {
    let (points, header) = match result {
        Ok(scan) => {
            let points: Vec<SurfacePoint> =
                scan.points_ref.iter().map(|q| SurfacePoint { p: q.coords.into() }).collect();
            let header = ScanHeader {
                ack: ack(seq, run_id, Ok(())),
                seq: scan.stamp.seq,
                stamp_s: scan.stamp.t_s + shift_s,
                view_ref: scan.view_ref.into_inner().into(),
            };
            (points, header)
        }
        Err(e) => (vec![], ScanHeader { ack: ack(seq, run_id, Err(e)), seq: 0, stamp_s: 0.0, view_ref: [0.0; 3] }),
    };
    let mut sample = p.loan_slice_uninit(points.len()).map_err(ipc_err("loan a capture"))?;
    *sample.user_header_mut() = header;
    sample.write_from_slice(&points).send().map_err(ipc_err("send a capture"))?;
    Ok(())
}

fn wrong_version(device: &'static str, version: u32) -> DriverError {
    DriverError::InvalidCommand { device, detail: format!("protocol version {version}, expected {PROTOCOL_VERSION}") }
}

/// What every command and request carries: its protocol version and the
/// run id of the engine that sent it.
trait Sent {
    fn version(&self) -> u32;
    fn run_id(&self) -> u64;
}

macro_rules! sent {
    ($($t:ty),*) => {$(
        impl Sent for $t {
            fn version(&self) -> u32 {
                self.version
            }
            fn run_id(&self) -> u64 {
                self.run_id
            }
        }
    )*};
}
sent!(ArmCommand, EsuCommand, LandmarkTouch, CaptureRequest);

/// Hand each command or request queued on `sub` by the followed engine to
/// `answer`, with `Err` for one of another protocol version (`device`'s
/// error, which `answer` sends back as its result).
fn each_request<Q: Sent + Copy + std::fmt::Debug + ZeroCopySend>(
    sub: &Subscriber<Ipc, Q, ()>,
    device: &'static str,
    follow: &mut Follow,
    say: &mut dyn FnMut(&str),
    mut answer: impl FnMut(&Q, Result<(), DriverError>) -> Result<(), IpcError>,
) -> Result<(), IpcError> {
    while let Some(q) = sub.receive().map_err(ipc_err(format!("receive a command or request of the {device}")))? {
        if !follow.accepts(q.run_id(), say) {
            continue;
        }
        let valid = if q.version() == PROTOCOL_VERSION { Ok(()) } else { Err(wrong_version(device, q.version())) };
        answer(&q, valid)?;
    }
    Ok(())
}

/// Publish a frame into a shared-memory loan (the one copy: from the
/// renderer's buffer); skipped when it was sent already, unless `again`.
fn send_frame(
    p: &Publisher<Ipc, [u8], FrameHeader>,
    f: &Frame,
    shift_s: f64,
    last: &mut u64,
    again: bool,
) -> Result<(), IpcError> {
    if f.stamp.seq == *last && !again {
        return Ok(());
    }
    let img = &f.image;
    let mut sample = p.loan_slice_uninit(img.data.len()).map_err(ipc_err("loan a frame"))?;
    *sample.user_header_mut() = FrameHeader {
        version: PROTOCOL_VERSION,
        width_px: img.width,
        height_px: img.height,
        channels: img.channels as u32,
        seq: f.stamp.seq,
        stamp_s: f.stamp.t_s + shift_s,
        spacing_m: img.spacing_m,
    };
    sample.write_from_slice(&img.data).send().map_err(ipc_err("send a frame"))?;
    *last = f.stamp.seq;
    Ok(())
}

/// Carry out one command (of this protocol version) on one of the backend's arms.
fn execute(
    arm: &mut dyn sonotree_drivers::Arm,
    c: &ArmCommand,
    dof: usize,
    device: &'static str,
) -> Result<(), DriverError> {
    match c.kind {
        command_kind::MOVE_TO_POSE => {
            let p = &c.t_base_probe;
            let pose = sonotree_drivers::record::Pose {
                translation_m: [p[0], p[1], p[2]],
                rotation_xyzw: [p[3], p[4], p[5], p[6]],
            };
            arm.move_to_pose(pose.to_isometry())
        }
        command_kind::SERVO_TWIST => {
            let v = Vector6::from_row_slice(&c.twist);
            arm.servo_twist(Twist { linear: Vector3::new(v[0], v[1], v[2]), angular: Vector3::new(v[3], v[4], v[5]) })
        }
        command_kind::SERVO_JOINT_VELOCITIES => {
            let n = (c.n_qd as usize).min(MAX_JOINTS);
            if n != dof {
                return Err(DriverError::InvalidCommand {
                    device,
                    detail: format!("{n} joint velocities for {dof} joints"),
                });
            }
            arm.servo_joint_velocities(&c.qd[..n])
        }
        command_kind::HOLD => arm.hold(),
        other => Err(DriverError::InvalidCommand { device, detail: format!("unknown command kind {other}") }),
    }
}

/// The answer to command or request `seq` of engine run `run_id`.
fn ack(seq: u64, run_id: u64, r: Result<(), DriverError>) -> CommandAck {
    let mut a = CommandAck {
        version: PROTOCOL_VERSION,
        code: ack_code::OK,
        command_seq: seq,
        run_id,
        joint: -1,
        _reserved: 0,
        silent_last_s: 0.0,
        silent_for_s: 0.0,
        detail: [0; DETAIL_BYTES],
    };
    let Err(e) = r else { return a };
    let (code, detail) = match &e {
        DriverError::Silent { last_s, silent_for_s, .. } => {
            a.silent_last_s = *last_s;
            a.silent_for_s = *silent_for_s;
            (ack_code::SILENT, String::new())
        }
        DriverError::NonFinite { what, .. } => (ack_code::NON_FINITE, what.to_string()),
        DriverError::LimitViolation { joint, detail, .. } => {
            a.joint = joint.map_or(-1, |j| j as i32);
            (ack_code::LIMIT_VIOLATION, detail.clone())
        }
        DriverError::Unreachable { detail, .. } => (ack_code::UNREACHABLE, detail.clone()),
        DriverError::InvalidCommand { detail, .. } => (ack_code::INVALID_COMMAND, detail.clone()),
        DriverError::NotAvailable { what, .. } => (ack_code::NOT_AVAILABLE, what.to_string()),
        DriverError::Garbled { reason, .. } => (ack_code::INVALID_COMMAND, reason.clone()),
    };
    a.code = code;
    a.detail = detail_bytes(&detail);
    a
}

/// The engine a driver follows: the first one it hears, until that one
/// finishes or falls silent for the watchdog. Ticks and commands of any
/// other engine are ignored meanwhile (and said once per engine).
struct Follow {
    run_id: Option<u64>,
    last_tick: Option<Instant>,
    ignoring: Option<u64>,
    watchdog: Duration,
}

impl Follow {
    fn accepts(&mut self, run_id: u64, say: &mut dyn FnMut(&str)) -> bool {
        if self.run_id == Some(run_id) {
            return true;
        }
        let silent = self.last_tick.is_some_and(|t| t.elapsed() >= self.watchdog);
        if self.run_id.is_none() || silent {
            if let Some(old) = self.run_id {
                say(&format!("following engine run {run_id:016x}; run {old:016x} fell silent"));
            }
            (self.run_id, self.ignoring) = (Some(run_id), None);
            return true;
        }
        if self.ignoring != Some(run_id) {
            say(&format!(
                "ignoring the ticks and commands of engine run {run_id:016x}: this driver follows run {:016x}",
                self.run_id.unwrap_or_default()
            ));
            self.ignoring = Some(run_id);
        }
        false
    }

    fn finished(&mut self) {
        (self.run_id, self.last_tick) = (None, None);
    }
}

/// Serve `backend` until the engine finishes (with
/// `exit_when_engine_finishes`) or `stop` is set, then hold the arm. `say`
/// gets one line per thing worth telling the operator (the watchdog
/// holding the arm, say).
pub fn serve(
    backend: &mut dyn Drivers,
    o: &ServeOptions,
    stop: &Arc<AtomicBool>,
    say: &mut dyn FnMut(&str),
) -> Result<ServeEnd, IpcError> {
    crate::check_rig_name(&o.rig).map_err(IpcError)?;
    let node = crate::node(&format!("sonotree-driver-{}", o.rig), o.iceoryx2_config.as_deref())?;
    let mut ports = Ports::create(&node, backend, o)?;
    ports.publish(backend, true)?;
    // Only now: a driver stopped before has every service created (one killed
    // while creating a service leaves it half made, which iceoryx2 0.10 keeps).
    say("ready, waiting for an engine");
    let mut follow = Follow { run_id: None, last_tick: None, ignoring: None, watchdog: o.watchdog };
    let mut holding = false;
    let mut next_step = Instant::now();
    let mut idle_since = Instant::now();
    let mut infos_sent = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let mut busy = ports.truth_requests(backend)?;
        ports.commands(backend, &mut follow, say)?;
        while let Some(t) = ports.ticks.receive().map_err(ipc_err("receive an engine tick"))? {
            busy = true;
            if t.version != PROTOCOL_VERSION {
                say(&format!("ignored an engine tick of protocol version {}", t.version));
                continue;
            }
            if !follow.accepts(t.run_id, say) {
                continue;
            }
            if t.finished != 0 {
                say(&format!("the engine finished after {} ticks", t.tick));
                if o.exit_when_engine_finishes {
                    return Ok(ServeEnd::EngineFinished { ticks: t.tick });
                }
                follow.finished();
                continue;
            }
            follow.last_tick = Some(Instant::now());
            if holding {
                say("the engine is ticking again");
                holding = false;
            }
            if o.stepped {
                // Commands sent before the tick are carried out before the step.
                ports.commands(backend, &mut follow, say)?;
                let sync = t.dt_s == 0.0;
                if !sync {
                    backend.step(t.dt_s);
                }
                ports.publish(backend, sync)?;
                if let Some(p) = &ports.step_done {
                    let (tick, t_s, run_id) = (t.tick, backend.time_s(), t.run_id);
                    let m = StepDone { version: PROTOCOL_VERSION, ready: 1, tick, t_s, run_id };
                    p.send_copy(m).map_err(ipc_err("answer the tick"))?;
                }
            }
        }
        if !o.stepped && Instant::now() >= next_step {
            busy = true;
            backend.step(o.period_s);
            ports.publish(backend, false)?;
            next_step += Duration::from_secs_f64(o.period_s);
            if Instant::now() > next_step + Duration::from_millis(100) {
                next_step = Instant::now(); // fell behind (suspended): do not race to catch up
            }
        }
        if let Some(t) = follow.last_tick
            && !holding
            && t.elapsed() >= o.watchdog
        {
            holding = true;
            say(&format!("no engine tick for {} ms: {}", o.watchdog.as_millis(), hold(backend, &ports)));
        }
        if infos_sent.elapsed() >= INFO_EVERY {
            ports.send_infos()?;
            infos_sent = Instant::now();
        }
        if busy {
            idle_since = Instant::now();
        } else {
            crate::back_off(idle_since.elapsed());
        }
    }
    say(&format!("stopped: {}", hold(backend, &ports)));
    Ok(ServeEnd::Stopped)
}

/// Switch the served ESU's output off and hold the served arms; what
/// happened, for the operator.
fn hold(backend: &mut dyn Drivers, ports: &Ports) -> String {
    let mut said = vec![];
    if ports.esu.is_some()
        && let Some(esu) = backend.esu()
    {
        said.push(match esu.set_output(false) {
            Ok(()) => "the ESU's output is off".to_string(),
            Err(e) => format!("switching the ESU off failed: {e}"),
        });
    }
    for a in [&ports.arm, &ports.tool_arm].into_iter().flatten() {
        let device = a.streams.device;
        said.push(match (a.of)(backend).map(|arm| arm.hold()) {
            Some(Ok(())) if device == "arm" => "the arm holds its position".to_string(),
            Some(Ok(())) => format!("the {device} holds its position"),
            Some(Err(e)) => format!("holding the {device} failed: {e}"),
            None => format!("the {device} went away"),
        });
    }
    if said.is_empty() { "no arm to hold".to_string() } else { said.join("; ") }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A driver follows the first engine, ignores a second while the first
    /// ticks (said once), and takes the second once the first has fallen
    /// silent for the watchdog or has finished.
    #[test]
    fn a_driver_follows_one_engine_at_a_time() {
        let mut said = vec![];
        let mut say = |l: &str| said.push(l.to_string());
        let watchdog = Duration::from_millis(20);
        let mut f = Follow { run_id: None, last_tick: None, ignoring: None, watchdog };
        assert!(f.accepts(7, &mut say));
        f.last_tick = Some(Instant::now());
        assert!(!f.accepts(9, &mut say));
        assert!(!f.accepts(9, &mut say));
        assert!(f.accepts(7, &mut say));
        std::thread::sleep(watchdog);
        assert!(f.accepts(9, &mut say), "run 7 fell silent");
        f.last_tick = Some(Instant::now());
        assert!(!f.accepts(7, &mut say));
        f.finished();
        assert!(f.accepts(7, &mut say), "run 9 finished");
        assert_eq!(
            said,
            vec![
                "ignoring the ticks and commands of engine run 0000000000000009: this driver follows run 0000000000000007",
                "following engine run 0000000000000009; run 0000000000000007 fell silent",
                "ignoring the ticks and commands of engine run 0000000000000007: this driver follows run 0000000000000009",
            ]
        );
    }
}
