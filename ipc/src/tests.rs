//! Bad input from a driver process: every malformed message is rejected with
//! a reason and counted, nothing panics, and repeated garbage fails the device.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use sonotree_drivers::{DriverError, Drivers, Twist};

use crate::messages::*;
use crate::server::TruthOf;
use crate::{ClientOptions, ConnectError, IpcDrivers, Qos, ServeOptions, monotonic_s, publisher, stream, subscriber};

/// How long a fake driver's send may wait for a full subscriber.
const BOUND: Duration = Duration::from_millis(50);

fn rig_name(test: &str) -> String {
    format!("t{}-{test}", std::process::id())
}

fn wrench(version: u32, seq: u64, force_n: [f64; 3]) -> WrenchMsg {
    WrenchMsg { version, _reserved: 0, seq, stamp_s: monotonic_s(), force_n, torque_nm: [0.0; 3] }
}

#[derive(Clone, Copy)]
#[allow(clippy::large_enum_variant)] // test data, a handful of values
enum AnyInfo {
    Arm(ArmInfo),
    Probe(ProbeInfo),
    Force(SensorInfo),
}

/// A fake driver's info messages, sent again every 10 ms from a thread of
/// their own (as a driver's loop would), until dropped.
struct Beacon {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Beacon {
    fn start(rig: &str, infos: Vec<AnyInfo>) -> Beacon {
        let stop = Arc::new(AtomicBool::new(false));
        let (rig, halt) = (rig.to_string(), stop.clone());
        let thread = std::thread::spawn(move || {
            let node = crate::node(&format!("beacon-{rig}"), None).expect("node");
            let (mut arms, mut probes, mut forces) = (vec![], vec![], vec![]);
            for i in infos {
                match i {
                    AnyInfo::Arm(v) => arms.push(crate::server::send_info(&node, &rig, stream::ARM_INFO, v, BOUND)),
                    AnyInfo::Probe(v) => {
                        probes.push(crate::server::send_info(&node, &rig, stream::PROBE_INFO, v, BOUND))
                    }
                    AnyInfo::Force(v) => {
                        forces.push(crate::server::send_info(&node, &rig, stream::FORCE_INFO, v, BOUND))
                    }
                }
            }
            while !halt.load(Ordering::Relaxed) {
                arms.iter().flatten().for_each(|i| i.send().expect("arm info"));
                probes.iter().flatten().for_each(|i| i.send().expect("probe info"));
                forces.iter().flatten().for_each(|i| i.send().expect("force info"));
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        Beacon { stop, thread: Some(thread) }
    }
}

impl Drop for Beacon {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Options for a test rig: the fake drivers declare 5 s freshness, which this site allows.
fn options(rig: &str) -> ClientOptions {
    let site_silence_s = ["arm", "probe", "force", "fsr", "imu"].map(|d| (d.to_string(), 5.0)).to_vec();
    ClientOptions { connect_timeout: Duration::from_secs(5), site_silence_s, ..ClientOptions::new(rig) }
}

fn connect(rig: &str, required: &[&str]) -> IpcDrivers {
    IpcDrivers::connect(options(rig), required).expect("the fake driver's devices are found")
}

#[test]
fn malformed_sensor_messages_are_rejected_and_repeated_garbage_fails_the_device() {
    let rig = rig_name("force");
    let node = crate::node("fake-force", None).expect("node");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 5.0 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let wrenches = publisher::<WrenchMsg>(&node, &rig, stream::WRENCH, Qos::Reading, BOUND).expect("publisher");
    let mut d = connect(&rig, &["force"]);
    assert_eq!(d.capabilities(), vec!["force"]);
    let read = |d: &mut IpcDrivers| {
        d.step(0.001);
        d.force().expect("force sensor").wrench()
    };

    // Another protocol version: refused, so there is still no reading.
    wrenches.send_copy(wrench(PROTOCOL_VERSION + 1, 1, [0.0, 0.0, 1.0])).expect("send");
    assert!(matches!(read(&mut d), Err(DriverError::NotAvailable { .. })));
    assert_eq!(d.rejected(), vec![("force", 1)]);

    wrenches.send_copy(wrench(PROTOCOL_VERSION, 2, [0.0, 0.0, 3.0])).expect("send");
    let w = read(&mut d).expect("a valid reading is taken");
    assert_eq!((w.stamp.seq, w.wrench_base.force.z), (2, 3.0));

    // NaN: the device reports a non-finite value, never the number.
    wrenches.send_copy(wrench(PROTOCOL_VERSION, 3, [f64::NAN, 0.0, 3.0])).expect("send");
    assert!(matches!(read(&mut d), Err(DriverError::NonFinite { device: "force", .. })));
    wrenches.send_copy(wrench(PROTOCOL_VERSION, 4, [0.0, 0.0, 4.0])).expect("send");
    assert_eq!(read(&mut d).expect("valid again").wrench_base.force.z, 4.0);

    // A stamp that is not a number.
    let mut bad = wrench(PROTOCOL_VERSION, 5, [0.0; 3]);
    bad.stamp_s = f64::INFINITY;
    wrenches.send_copy(bad).expect("send");
    assert_eq!(read(&mut d).expect("the last good reading stands").stamp.seq, 4);

    // Ten malformed messages in a row: the device is garbled until a good one comes.
    for seq in 0..10 {
        wrenches.send_copy(wrench(7, 10 + seq, [0.0; 3])).expect("send");
        let _ = read(&mut d);
    }
    match read(&mut d) {
        Err(DriverError::Garbled { device: "force", rejected, reason }) => {
            assert!(rejected >= 10, "{rejected}");
            assert!(reason.contains("protocol version 7"), "{reason}");
        }
        other => panic!("expected Garbled, got {other:?}"),
    }
    wrenches.send_copy(wrench(PROTOCOL_VERSION, 30, [0.0, 0.0, 5.0])).expect("send");
    assert_eq!(read(&mut d).expect("a good message clears it").wrench_base.force.z, 5.0);
    assert_eq!(d.rejected(), vec![("force", 13)]);
}

/// A free-running arm of `dof` joints in [-1, 1] rad.
fn arm_info(dof: u32) -> ArmInfo {
    ArmInfo {
        version: PROTOCOL_VERSION,
        dof,
        q_min: [-1.0; MAX_JOINTS],
        q_max: [1.0; MAX_JOINTS],
        qd_max: [1.0; MAX_JOINTS],
        max_linear_speed: 0.1,
        max_angular_speed: 0.5,
        t_flange_probe: [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0],
        state_period_s: 1e-3,
        silent_after_s: 5.0,
        stepped: 0,
        _reserved: 0,
    }
}

fn frame_header(width_px: u32, height_px: u32, channels: u32, seq: u64) -> FrameHeader {
    FrameHeader {
        version: PROTOCOL_VERSION,
        width_px,
        height_px,
        channels,
        seq,
        stamp_s: monotonic_s(),
        spacing_m: [1e-4; 2],
    }
}

#[test]
fn frames_of_impossible_size_and_arm_poses_that_are_not_poses_are_rejected() {
    let rig = rig_name("probe");
    let node = crate::node("fake-probe", None).expect("node");
    let probe_info = ProbeInfo {
        version: PROTOCOL_VERSION,
        width_px: 64,
        height_px: 48,
        xplane: 0,
        spacing_m: [1e-4, 1e-4],
        width_m: 6.4e-3,
        depth_m: 4.8e-3,
        bmode_rate_hz: 25.0,
        doppler_rate_hz: 0.0,
        silent_after_s: 5.0,
        stepped: 0,
        _reserved: 0,
    };
    let frames = crate::server::frame_publisher(&node, &rig, stream::BMODE, 64 * 64 * 3, BOUND).expect("frames");
    let mut arm_info = arm_info(2);
    arm_info.q_min[0] = -2.0;
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Probe(probe_info), AnyInfo::Arm(arm_info)]);
    let states = publisher::<ArmState>(&node, &rig, stream::ARM_STATE, Qos::Reading, BOUND).expect("publisher");
    let mut d = connect(&rig, &["probe", "arm"]);

    let send = |h: FrameHeader, len: usize| {
        let mut s = frames.loan_slice_uninit(len).expect("loan");
        *s.user_header_mut() = h;
        s.write_from_fn(|i| i as u8).send().expect("send");
    };
    let bad = [
        (frame_header(0, 0, 1, 1), 16),            // no pixels
        (frame_header(64, 48, 1, 2), 100),         // fewer bytes than it says
        (frame_header(64, 48, 3, 3), 64 * 48 * 3), // colour on the grey stream
        (frame_header(4_000_000, 1, 1, 4), 64),    // a size nobody has
    ];
    for (h, len) in bad {
        send(h, len);
        d.step(0.001);
        let probe = d.probe().expect("probe");
        assert!(matches!(probe.latest_bmode(), Err(DriverError::NotAvailable { .. })));
    }
    send(frame_header(64, 48, 1, 5), 64 * 48);
    d.step(0.001);
    let f = d.probe().expect("probe").latest_bmode().expect("a well-formed frame is taken");
    assert_eq!((f.stamp.seq, f.image.width, f.image.data[3]), (5, 64, 3));

    let mut state = ArmState {
        version: PROTOCOL_VERSION,
        dof: 2,
        joints_seq: 1,
        joints_stamp_s: monotonic_s(),
        q: [0.1; MAX_JOINTS],
        t_base_flange: [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 2.0], // not a unit quaternion
        jacobian: [0.0; 6 * MAX_JOINTS],
        wrench_seq: 1,
        wrench_stamp_s: monotonic_s(),
        wrench_force: [0.0; 3],
        wrench_torque: [0.0; 3],
        joints_valid: 1,
        wrench_valid: 1,
    };
    states.send_copy(state).expect("send");
    state.dof = 9; // more joints than the arm has
    state.t_base_flange[6] = 1.0;
    states.send_copy(state).expect("send");
    d.step(0.001);
    assert!(matches!(d.arm().expect("arm").t_base_flange(), Err(DriverError::NotAvailable { .. })));
    state.dof = 2;
    state.t_base_flange[0] = f64::NAN;
    states.send_copy(state).expect("send");
    d.step(0.001);
    assert!(matches!(d.arm().expect("arm").t_base_flange(), Err(DriverError::NonFinite { device: "arm", .. })));
    state.t_base_flange[0] = 0.0;
    states.send_copy(state).expect("send");
    d.step(0.001);
    let arm = d.arm().expect("arm");
    assert_eq!(arm.t_base_flange().expect("a pose").translation.z, 0.5);
    assert_eq!(arm.limits().q_min, vec![-2.0, -1.0]);
    let rejected: u64 = d.rejected().iter().map(|(_, n)| n).sum();
    assert_eq!(rejected, 4 + 2 + 1, "{:?}", d.rejected());
}

#[test]
fn an_arm_that_never_acknowledges_is_dead_within_the_reply_timeout() {
    let rig = rig_name("deaf");
    let info = arm_info(1);
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Arm(info)]);
    let mut d = connect(&rig, &["arm"]);
    let node = crate::node("deaf-listener", None).expect("node");
    let commands = subscriber::<ArmCommand>(&node, &rig, stream::ARM_COMMAND, Qos::EngineOnly).expect("subscriber");
    let arm = d.arm().expect("arm");
    let still = Twist { linear: Vector3::zeros(), angular: Vector3::zeros() };
    assert!(matches!(arm.servo_twist(still), Err(DriverError::Silent { device: "arm", .. })));
    // From then on it fails at once, without waiting again.
    assert!(matches!(arm.hold(), Err(DriverError::Silent { .. })));
    assert!(matches!(arm.joint_positions(), Err(DriverError::Silent { .. })));
    assert!(d.dead().is_some_and(|why| why.contains("did not acknowledge")));
    // The command, then one HOLD sent without waiting when the arm was declared dead.
    let mut seen = vec![];
    while let Some(c) = commands.receive().expect("receive") {
        seen.push((c.seq, c.kind, c.run_id));
    }
    let run_id = seen.first().map(|c| c.2).expect("the command was sent");
    assert_ne!(run_id, 0);
    assert_eq!(seen, vec![(1, command_kind::SERVO_TWIST, run_id), (2, command_kind::HOLD, run_id)]);
}

/// A third process's acknowledgements, for the command's seq but another run
/// id, are not the arm's answer: the command still times out.
#[test]
fn a_forged_acknowledgement_is_ignored() {
    let rig = rig_name("forged");
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Arm(arm_info(1))]);
    let mut d = connect(&rig, &["arm"]);
    let node = crate::node("forger", None).expect("node");
    let acks = publisher::<CommandAck>(&node, &rig, stream::ARM_ACK, Qos::Queue, BOUND).expect("publisher");
    for run_id in [0, 1, 0xdead_beef] {
        for seq in 1..=4 {
            let forged = CommandAck {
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
            acks.send_copy(forged).expect("send");
        }
    }
    let arm = d.arm().expect("arm");
    assert!(matches!(arm.hold(), Err(DriverError::Silent { device: "arm", .. })));
    assert!(d.dead().is_some_and(|why| why.contains("did not acknowledge command 1")));
}

/// A service another process created first with looser settings than the
/// protocol's (8 publishers on `arm/command`) is refused, naming that process.
#[test]
fn a_pre_created_service_with_eight_publishers_is_refused() {
    let rig = rig_name("squat8");
    let node = crate::node("squatter", None).expect("node");
    let name = ServiceName::new(&crate::service_name(&rig, stream::ARM_COMMAND)).expect("name");
    let _squat = node
        .service_builder(&name)
        .publish_subscribe::<ArmCommand>()
        .max_publishers(8)
        .history_size(0)
        .subscriber_max_buffer_size(16)
        .create()
        .expect("the squatter's service");
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Arm(arm_info(1))]);
    match IpcDrivers::connect(options(&rig), &["arm"]) {
        Err(ConnectError::Ipc(e)) => {
            assert!(e.0.contains("arm/command was created with other settings"), "{e}");
            assert!(e.0.contains("max_publishers 8 (the protocol: 1)"), "{e}");
            assert!(e.0.contains(&format!("node 'squatter' (process {}", std::process::id())), "{e}");
        }
        Err(e) => panic!("expected a refusal of arm/command, got {e}"),
        Ok(_) => panic!("an arm/command service with 8 publishers was accepted"),
    }
}

/// A squatter that created `engine/tick` without safe overflow and never
/// reads it cannot freeze the engine: the rig is refused at connect.
#[test]
fn a_squatting_subscriber_without_safe_overflow_does_not_freeze_the_engine() {
    let rig = rig_name("squatsub");
    let node = crate::node("squatter", None).expect("node");
    let name = ServiceName::new(&crate::service_name(&rig, stream::ENGINE_TICK)).expect("name");
    let service = node
        .service_builder(&name)
        .publish_subscribe::<EngineTick>()
        .enable_safe_overflow(false)
        .max_publishers(1)
        .history_size(0)
        .subscriber_max_buffer_size(16)
        .create()
        .expect("the squatter's service");
    let _never_reads = service.subscriber_builder().create().expect("subscriber");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 0.1 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let start = Instant::now();
    match IpcDrivers::connect(options(&rig), &["force"]) {
        Err(ConnectError::Ipc(e)) => {
            assert!(e.0.contains("engine/tick") && e.0.contains("IncompatibleOverflowBehavior"), "{e}");
            assert!(e.0.contains("stop that process"), "{e}");
        }
        Err(e) => panic!("expected a refusal of engine/tick, got {e}"),
        Ok(_) => panic!("an engine/tick service without safe overflow was accepted"),
    }
    assert!(start.elapsed() < Duration::from_secs(3), "{:?}", start.elapsed());
}

/// A reading stamped in the future is refused (counted), never fresh: the
/// stream goes silent once its last good reading ages past the bound.
#[test]
fn a_reading_stamped_in_the_future_is_refused_and_the_stream_goes_silent() {
    let rig = rig_name("future");
    let node = crate::node("fake-future", None).expect("node");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 0.05 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let wrenches = publisher::<WrenchMsg>(&node, &rig, stream::WRENCH, Qos::Reading, BOUND).expect("publisher");
    let mut d = connect(&rig, &["force"]);
    wrenches.send_copy(wrench(PROTOCOL_VERSION, 1, [0.0, 0.0, 1.0])).expect("send");
    let mut ahead = wrench(PROTOCOL_VERSION, 2, [0.0, 0.0, 2.0]);
    ahead.stamp_s += 1e6;
    wrenches.send_copy(ahead).expect("send");
    d.step(0.001);
    let w = d.force().expect("force").wrench().expect("the reading of now stands");
    assert_eq!(w.stamp.seq, 1);
    assert_eq!(d.rejected(), vec![("force", 1)]);
    std::thread::sleep(Duration::from_millis(100));
    d.step(0.001);
    match d.force().expect("force").wrench() {
        Err(DriverError::Silent { device: "force", silent_for_s, .. }) => assert!(silent_for_s >= 0.05),
        other => panic!("expected Silent 100 ms after the last reading of now, got {other:?}"),
    }
}

/// A driver cannot turn staleness detection off by declaring a huge bound:
/// above the site's limit it is refused at connect, and a site without a
/// limit for a device refuses it too.
/// hazard: H-DRIVER-01
#[test]
fn a_freshness_bound_above_the_site_limit_is_refused_at_connect() {
    let rig = rig_name("lax");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 1e9 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let mut opts = options(&rig);
    match IpcDrivers::connect(opts.clone(), &["force"]) {
        Err(e @ ConnectError::Freshness { device: "force", site_s: Some(5.0), .. }) => {
            assert!(e.to_string().contains("above the site's limit of 5000 ms"), "{e}")
        }
        Err(e) => panic!("expected a freshness refusal, got {e}"),
        Ok(_) => panic!("a driver declaring 1e9 s freshness was accepted"),
    }
    opts.site_silence_s.clear();
    match IpcDrivers::connect(opts, &["force"]) {
        Err(e @ ConnectError::Freshness { site_s: None, .. }) => {
            assert!(e.to_string().contains("max_force_silence"), "{e}")
        }
        Err(e) => panic!("expected a freshness refusal, got {e}"),
        Ok(_) => panic!("a driver was accepted without a site freshness limit"),
    }
}

/// Stepped and free-running devices on one rig: refused at connect, since
/// the stamps of one clock are no age on the other.
#[test]
fn a_rig_mixing_stepped_and_free_running_drivers_is_refused() {
    let rig = rig_name("mixed");
    let mut arm = arm_info(1);
    arm.stepped = 1;
    let force = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 0.1 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Arm(arm), AnyInfo::Force(force)]);
    match IpcDrivers::connect(options(&rig), &["arm", "force"]) {
        Err(e @ ConnectError::MixedClocks { .. }) => {
            assert_eq!(e, ConnectError::MixedClocks { stepped: vec!["arm"], free_running: vec!["force"] });
            assert!(e.to_string().contains("--free-running"), "{e}");
        }
        Err(e) => panic!("expected a mixed-clock refusal, got {e}"),
        Ok(_) => panic!("a rig mixing stepped and free-running drivers was accepted"),
    }
}

/// A torque no sensor measures (1e30 N m) is no reading: the device reports
/// it at once as garbled, as NaN is reported as non-finite.
#[test]
fn a_reading_beyond_any_sensor_range_is_refused_at_once() {
    let rig = rig_name("range");
    let node = crate::node("fake-range", None).expect("node");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 5.0 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let wrenches = publisher::<WrenchMsg>(&node, &rig, stream::WRENCH, Qos::Reading, BOUND).expect("publisher");
    let mut d = connect(&rig, &["force"]);
    wrenches.send_copy(wrench(PROTOCOL_VERSION, 1, [0.0, 0.0, 3.0])).expect("send");
    let mut huge = wrench(PROTOCOL_VERSION, 2, [0.0, 0.0, 3.0]);
    huge.torque_nm[1] = 1e30;
    wrenches.send_copy(huge).expect("send");
    d.step(0.001);
    match d.force().expect("force").wrench() {
        Err(DriverError::Garbled { device: "force", reason, .. }) => {
            assert!(reason.contains("1e30 N m is beyond ±100 N m"), "{reason}")
        }
        other => panic!("a 1e30 N m torque must not be a reading: {other:?}"),
    }
    assert_eq!(d.rejected(), vec![("force", 1)]);
}

/// Nine bad messages in ten, over and over, never make ten in a row; the
/// rate over the recent messages makes the device garbled, and is counted.
#[test]
fn a_high_rejection_rate_makes_the_device_garbled() {
    let rig = rig_name("rate");
    let node = crate::node("fake-rate", None).expect("node");
    let info = SensorInfo { version: PROTOCOL_VERSION, stepped: 0, rate_hz: 100.0, silent_after_s: 5.0 };
    let _beacon = Beacon::start(&rig, vec![AnyInfo::Force(info)]);
    let wrenches = publisher::<WrenchMsg>(&node, &rig, stream::WRENCH, Qos::Reading, BOUND).expect("publisher");
    let mut d = connect(&rig, &["force"]);
    let mut seq = 0;
    for _ in 0..5 {
        for _ in 0..9 {
            seq += 1;
            wrenches.send_copy(wrench(PROTOCOL_VERSION + 1, seq, [0.0; 3])).expect("send");
        }
        seq += 1;
        wrenches.send_copy(wrench(PROTOCOL_VERSION, seq, [0.0, 0.0, 1.0])).expect("send");
        // Drained every ten, so that no message is dropped by the 16-message buffer.
        d.step(0.001);
    }
    match d.force().expect("force").wrench() {
        Err(DriverError::Garbled { device: "force", rejected: 45, reason }) => {
            assert!(reason.contains("45 of its last 50 messages rejected"), "{reason}")
        }
        other => panic!("9 bad messages in 10 must make the device garbled: {other:?}"),
    }
    let m = &d.messages()[0];
    assert_eq!((m.received, m.rejected, m.recent_rejected, m.recent), (50, 45, 45, 50));
}

/// The simulator's truth, as `sonotree driver sim` hands it to `serve`.
fn sim_truth(d: &dyn Drivers) -> Option<&dyn sonotree_drivers::GroundTruth> {
    let any: &dyn std::any::Any = d;
    any.downcast_ref::<sonotree_drivers::sim::SimWorld>().map(|w| w as &dyn sonotree_drivers::GroundTruth)
}

/// A simulator served in lockstep publishes its truth: after each engine
/// step the snapshot stamped with the step's time is the twin world's truth
/// at that instant, bit for bit, and the whole truth asked for at the end
/// carries the coupled fraction too. A world served without a truth
/// publishes none.
#[test]
fn a_served_simulator_publishes_the_truth_of_each_step() {
    use sonotree_drivers::GroundTruth;
    use sonotree_drivers::sim::{SimWorld, presets};
    let mut spec = presets::femoral_leg(1);
    spec.probe = sonotree_drivers::sim::scenario::ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 32, 32);
    spec.motion.breathing_m = 0.002;
    let mut twin = SimWorld::new(spec.clone()).expect("the preset builds");
    for (truth, rig) in [(true, rig_name("truth")), (false, rig_name("notruth"))] {
        let mut link = crate::truth::TruthLink::open(&rig, None).expect("a truth link");
        let stop = Arc::new(AtomicBool::new(false));
        let opts = ServeOptions { truth: truth.then_some(sim_truth as TruthOf), ..ServeOptions::new(&rig) };
        let world = SimWorld::new(spec.clone()).expect("the preset builds");
        let server = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut world = world;
                crate::serve(&mut world, &opts, &stop, &mut |_| {})
            })
        };
        let mut d = connect(&rig, &["arm"]);
        assert_eq!(link.published(), truth, "published once connected");
        if !truth {
            assert!(link.at(d.time_s()).is_none());
            drop(d);
            assert!(server.join().is_ok_and(|r| r.is_ok()));
            continue;
        }
        let start = twin.t_base_probe_true();
        let down = nalgebra::Isometry3::translation(0.0, 0.0, -0.008) * start;
        d.arm().expect("an arm").move_to_pose(down).expect("in reach");
        twin.arm().expect("an arm").move_to_pose(down).expect("in reach");
        for _ in 0..300 {
            let m = link.at(d.time_s()).expect("the snapshot of this instant");
            assert_eq!(m.t_s(), twin.time_s());
            assert_eq!(m.t_base_probe_true(), twin.t_base_probe_true());
            assert_eq!(m.normal_force_true(), twin.normal_force_true());
            assert_eq!(m.vessel_sections(), twin.vessel_sections());
            assert_eq!(m.vessels(), twin.vessels());
            assert!(m.coupled_fraction().is_nan(), "a step's snapshot leaves it out");
            d.step(0.001);
            twin.step(0.001);
        }
        assert!(twin.normal_force_true() > 0.0, "the probe came down onto the skin");
        let end = link.complete(Some(d.time_s()), Duration::from_secs(2)).expect("the whole truth");
        assert_eq!(end.coupled_fraction(), twin.coupled_fraction());
        assert_eq!(end.t_base_probe_true(), twin.t_base_probe_true());
        assert_eq!(link.rejected(), (0, None));
        drop(d);
        assert!(server.join().is_ok_and(|r| r.is_ok()), "the driver ends with the engine");
    }
}

#[test]
fn a_rig_that_needs_devices_the_protocol_does_not_carry_is_refused_at_once_by_name() {
    let rig = rig_name("unsupported");
    // Refused before looking for drivers (which would end in `Missing` after
    // the connect timeout).
    let err = IpcDrivers::connect(options(&rig), &["arm", "laser", "esu", "sonar"]).err().expect("refused");
    assert_eq!(err, ConnectError::Unsupported { devices: vec!["laser".into(), "sonar".into()] });
    let text = err.to_string();
    assert!(text.contains("laser, sonar") && text.contains("--drivers sim"), "{text}");
}

/// Seed 004's marking rig served in lockstep answers as the world does, bit
/// for bit: the tool arm's state and commands, the tool IMU, the ESU
/// switched on and read, the landmark touches, a capture of the surface,
/// and the truth (the tool tip, its arm's base, the burnt track). Nobody
/// else can command the tool arm or switch the ESU: their command services
/// take the engine's publisher only.
#[test]
fn a_served_marking_rig_answers_as_the_world_does() {
    use sonotree_drivers::GroundTruth;
    use sonotree_drivers::sim::{SimWorld, presets};
    let mut spec = presets::liver_tumor_peak();
    spec.probe = sonotree_drivers::sim::scenario::ProbeSpec::sized(spec.probe.width_m, spec.probe.depth_m, 32, 32);
    let mut twin = SimWorld::new(spec.clone()).expect("the preset builds");
    let rig = rig_name("marking");
    let mut link = crate::truth::TruthLink::open(&rig, None).expect("a truth link");
    let stop = Arc::new(AtomicBool::new(false));
    // The twin's steps take wall time (its camera capture, in a debug build
    // under a loaded machine, more than the 50 ms default): the watchdog
    // holding the served arm meanwhile would make the two worlds differ.
    let opts = ServeOptions {
        truth: Some(sim_truth as TruthOf),
        watchdog: Duration::from_secs(30),
        ..ServeOptions::new(&rig)
    };
    let world = SimWorld::new(spec).expect("the preset builds");
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut world = world;
            crate::serve(&mut world, &opts, &stop, &mut |_| {})
        })
    };
    let mut opts = options(&rig);
    opts.site_silence_s.extend(["tool_arm", "tool_imu", "esu"].map(|d| (d.to_string(), 5.0)));
    let required = ["arm", "tool_arm", "tool_imu", "esu", "landmarks", "camera"];
    let mut d = IpcDrivers::connect(opts, &required).expect("the marking rig is served");
    for c in required {
        assert!(d.capabilities().contains(&c), "{c} in {:?}", d.capabilities());
    }
    // The command services have their one publisher: the engine's.
    let intruder = crate::node("intruder", None).expect("node");
    for which in [stream::TOOL_ARM_COMMAND, stream::ESU_COMMAND] {
        let refused = publisher::<ArmCommand>(&intruder, &rig, which, Qos::EngineOnly, BOUND);
        assert!(refused.is_err(), "a second publisher on {which:?}");
    }
    let design = twin.landmarks().expect("landmarks").design();
    assert_eq!(d.landmarks().expect("landmarks").design(), design);
    for (arm, index) in [(0, 0), (1, 0), (1, 5)] {
        let there = d.landmarks().expect("landmarks").touch(arm, index).expect("a touch");
        assert_eq!(there, twin.landmarks().expect("landmarks").touch(arm, index).expect("a touch"));
    }
    assert!(matches!(
        d.landmarks().expect("landmarks").touch(1, 99),
        Err(DriverError::InvalidCommand { device: "landmarks", .. })
    ));
    let _ = twin.landmarks().expect("landmarks").touch(1, 99);
    let scan = d.camera().expect("a camera").capture().expect("a capture");
    assert_eq!(scan, twin.camera().expect("a camera").capture().expect("a capture"));
    assert!(scan.points_ref.len() > 500, "{} points", scan.points_ref.len());
    // Down onto the surface with the ESU on: it reads contact, and burns.
    let tip = d.tool_arm().expect("a tool arm").t_base_probe().expect("its pose");
    assert_eq!(tip, twin.tool_arm().expect("a tool arm").t_base_probe().expect("its pose"));
    let down = tip * nalgebra::Isometry3::translation(0.0, 0.0, 0.03);
    d.tool_arm().expect("a tool arm").move_to_pose(down).expect("in reach");
    twin.tool_arm().expect("a tool arm").move_to_pose(down).expect("in reach");
    d.esu().expect("an ESU").set_output(true).expect("switched on");
    twin.esu().expect("an ESU").set_output(true).expect("switched on");
    let mut touched = false;
    for _ in 0..2000 {
        d.step(0.001);
        twin.step(0.001);
        let r = d.esu().expect("an ESU").reading().expect("a reading");
        assert_eq!(r, twin.esu().expect("an ESU").reading().expect("a reading"));
        touched |= r.power_ratio() > 0.5;
        let g = d.tool_imu().expect("a tool IMU").reading().expect("a reading");
        assert_eq!(g, twin.tool_imu().expect("a tool IMU").reading().expect("a reading"));
        let q = d.tool_arm().expect("a tool arm").joint_positions().expect("encoders");
        assert_eq!(q, twin.tool_arm().expect("a tool arm").joint_positions().expect("encoders"));
        let m = link.at(d.time_s()).expect("the snapshot of this instant");
        assert_eq!(m.tool_tip_true(), twin.tool_tip_true());
    }
    assert!(touched, "the tip came down onto the surface and the ESU read contact");
    d.esu().expect("an ESU").set_output(false).expect("switched off");
    twin.esu().expect("an ESU").set_output(false).expect("switched off");
    let end = link.complete(Some(d.time_s()), Duration::from_secs(2)).expect("the whole truth");
    assert!(!twin.burnt_track().is_empty(), "the tip burnt the surface");
    assert_eq!(end.burnt_track(), twin.burnt_track());
    assert_eq!(end.t_base_toolbase_true(), twin.t_base_toolbase_true());
    assert_eq!(link.rejected(), (0, None));
    assert!(d.rejected().iter().all(|(_, n)| *n == 0), "{:?}", d.rejected());
    drop(d);
    assert!(server.join().is_ok_and(|r| r.is_ok()), "the driver ends with the engine");
}
