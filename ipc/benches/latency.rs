//! Driver IPC latency and throughput (issue 6): engine <-> driver over
//! iceoryx2 shared memory, side by side with the same payloads over a
//! loopback TCP socket in the same run, for a 512 x 512 B-mode frame and for
//! the arm state (`ArmState`, 600 bytes).
//!
//! `cargo bench -p sonotree-ipc --bench latency` (`LATENCY_BENCH_SAMPLES=N`
//! for another number of timed samples a case than 10,000). Without
//! `--bench` (`cargo test --benches`) it runs a few hundred samples only, to
//! check the machinery; nothing here ever fails on time.
//!
//! # Two processes
//!
//! The bench is the engine; it re-executes itself (`current_exe`) with
//! `SONOTREE_LATENCY_BENCH_DRIVER` set, and that child is the driver: it
//! publishes what the engine asks for. Every measurement crosses the process
//! boundary. The child is killed when the engine side fails (a guard's
//! drop), and leaves on its own when the engine is gone (its parent changes,
//! the socket closes) or silent for 10 s. Service names carry the engine's
//! pid, so parallel runs do not collide.
//!
//! # Method
//!
//! - **Latency is one-way, driver -> engine, on the shared clock**:
//!   `CLOCK_MONOTONIC` (`sonotree_ipc::monotonic_s`) is one clock for every
//!   process on a Linux machine. The driver reads it just before it loans
//!   (iceoryx2) or writes (TCP) a message and puts it in the message's stamp
//!   (`FrameHeader::stamp_s`, `ArmState::joints_stamp_s`); the engine reads
//!   it once it holds the message and has checked its header and one pixel
//!   (the last one) or the state's version and sequence number. Messages are
//!   paced: the engine asks for each with a small request (`Go`, not timed)
//!   only after the previous one arrived, so nothing queues; the request
//!   goes over the transport being measured. A warm-up of 1,000 messages,
//!   then 10,000 timed ones a case. Processes are not pinned to cores.
//! - **iceoryx2** with the protocol's service settings (history 1, a
//!   subscriber buffer of 2 frames or 16 states, static allocation sized for
//!   the frame). The driver writes into the loaned sample; frames in two
//!   ways: *copied into the loan*, the pixels copied from a frame buffer the
//!   driver already holds, as `sonotree driver sim` does (one 256 KiB
//!   memcpy); and *written in place*, only the header and two pixels written,
//!   as a driver whose grabber renders straight into the loan would (the
//!   transport's own cost). The engine reads the header and one pixel in
//!   shared memory: nothing is copied out.
//! - **TCP**: 127.0.0.1, `TCP_NODELAY`, a `u32` length prefix and then the
//!   same bytes (the `FrameHeader` and the pixels; the `ArmState` struct).
//!   The driver's message is built once, then only its header and two pixels
//!   are rewritten before each `write`; the engine reads the whole message
//!   into its buffer (it knows the size, so prefix and payload come in one
//!   `read_exact`, a syscall fewer than reading the prefix first: in TCP's
//!   favour) and checks the same fields.
//! - **Receive side**: busy polling (`std::hint::spin_loop()`), as the
//!   engine's lockstep wait does for its first 50 us: iceoryx2's `receive`
//!   in a loop, TCP on a non-blocking socket. TCP with blocking reads (the
//!   engine sleeps in `read`, as a plain TCP client would) is shown too.
//! - **Throughput**: a stream of 10,000 frames (100,000 states) sent back to
//!   back with the receiver keeping up, after a stream a tenth as long as a
//!   warm-up. iceoryx2 on services like the protocol's but without safe
//!   overflow and with a publisher that waits for the subscriber
//!   (`RetryUntilDelivered`), so nothing is dropped (the engine checks every
//!   sequence number; its subscribers connect to the driver's publishers
//!   before any stream, since a publisher that waits discards instead while
//!   its subscriber has not connected yet); TCP by its flow control. Timed
//!   from the engine's request to the last message read; MB = 10^6 bytes of
//!   payload (the pixels, or the 600-byte `ArmState`).
//!
//! iceoryx2 logs errors only (`IOX2_LOG_LEVEL=Warn` for more).

use std::io::{ErrorKind, Read, Write};
use std::mem::{offset_of, size_of};
use std::net::{Ipv4Addr, TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use sonotree_ipc::messages::{ArmState, FrameHeader, MAX_JOINTS, PROTOCOL_VERSION};
use sonotree_ipc::monotonic_s;

type Ipc = ipc::Service;

/// Set in the child: `<service prefix>,<TCP port>,<engine pid>`.
const DRIVER_ENV: &str = "SONOTREE_LATENCY_BENCH_DRIVER";
const WIDTH: u32 = 512;
const HEIGHT: u32 = 512;
const FRAME_BYTES: usize = (WIDTH * HEIGHT) as usize;
const HEADER_BYTES: usize = size_of::<FrameHeader>();
const STATE_BYTES: usize = size_of::<ArmState>();
/// The TCP length prefix.
const PREFIX: usize = size_of::<u32>();
/// The protocol's subscriber buffers (ipc/src/lib.rs).
const FRAME_BUFFER: usize = 2;
const STATE_BUFFER: usize = 16;
/// A wait longer than this is a failure (of the other side).
const SILENCE: Duration = Duration::from_secs(10);

/// The engine's request to the driver: send `count` messages of `case`
/// numbered from `seq`, on the stream services when `stream` is 1.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("sonotree_bench::Go")]
struct Go {
    case: u32,
    stream: u32,
    seq: u64,
    count: u64,
}

const GO_BYTES: usize = size_of::<Go>();

/// [`Go::case`] values.
mod case {
    /// Answer with an arm state numbered `seq`: the driver is there.
    pub const HELLO: u32 = 0;
    pub const FRAME_COPY: u32 = 1;
    pub const FRAME_IN_PLACE: u32 = 2;
    pub const STATE: u32 = 3;
    pub const QUIT: u32 = 4;
}

/// How much to measure.
#[derive(Clone, Copy)]
struct Plan {
    warmup: usize,
    samples: usize,
    stream_frames: u64,
    stream_states: u64,
}

/// The engine's pid, in the driver (which leaves once its parent changes).
static ENGINE_PID: OnceLock<u32> = OnceLock::new();

fn main() {
    set_log_level_from_env_or(LogLevel::Error);
    if let Ok(spec) = std::env::var(DRIVER_ENV) {
        driver(&spec);
        return;
    }
    // `cargo bench` passes --bench; `cargo test --benches` does not: then only a smoke run.
    let plan = if std::env::args().any(|a| a == "--bench") {
        let samples = match std::env::var("LATENCY_BENCH_SAMPLES") {
            Ok(s) => s.parse().expect("LATENCY_BENCH_SAMPLES: a number of samples"),
            Err(_) => 10_000,
        };
        Plan { warmup: 1_000, samples, stream_frames: 10_000, stream_states: 100_000 }
    } else {
        Plan { warmup: 50, samples: 200, stream_frames: 200, stream_states: 2_000 }
    };
    engine(plan);
}

// ---------------------------------------------------------------- helpers

/// Busy-waits, checking now and then that the wait has not gone on too
/// long and, in the driver, that the engine is still there.
struct Spin {
    since: Instant,
    n: u32,
    what: &'static str,
}

impl Spin {
    fn new(what: &'static str) -> Self {
        Spin { since: Instant::now(), n: 0, what }
    }

    fn wait(&mut self) {
        self.n = self.n.wrapping_add(1);
        if self.n.is_multiple_of(1024) {
            if let Some(&engine) = ENGINE_PID.get()
                && std::os::unix::process::parent_id() != engine
            {
                eprintln!("latency bench driver: the engine is gone");
                std::process::exit(3);
            }
            if self.since.elapsed() > SILENCE {
                if ENGINE_PID.get().is_some() {
                    eprintln!("latency bench driver: nothing from the engine for {SILENCE:?}");
                    std::process::exit(3);
                }
                panic!("latency bench: no {} within {SILENCE:?}", self.what);
            }
        }
        std::hint::spin_loop();
    }
}

fn spin_until<T>(what: &'static str, mut f: impl FnMut() -> Option<T>) -> T {
    let mut spin = Spin::new(what);
    loop {
        if let Some(v) = f() {
            return v;
        }
        spin.wait();
    }
}

/// The bytes of a message.
fn bytes_of<T: Copy + ZeroCopySend>(v: &T) -> &[u8] {
    // SAFETY: only called with `Go`, `FrameHeader` and `ArmState`: `#[repr(C)]`
    // structs of u32/u64/f64 fields laid out without padding (their sizes are
    // the sums of their fields; messages.rs tests the protocol's), so all
    // `size_of::<T>()` bytes are initialised, and `v` outlives the slice.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_ne_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_ne_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_ne_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

fn go_from_bytes(b: &[u8; GO_BYTES]) -> Go {
    Go {
        case: u32_at(b, offset_of!(Go, case)),
        stream: u32_at(b, offset_of!(Go, stream)),
        seq: u64_at(b, offset_of!(Go, seq)),
        count: u64_at(b, offset_of!(Go, count)),
    }
}

fn frame_header(seq: u64, stamp_s: f64) -> FrameHeader {
    FrameHeader {
        version: PROTOCOL_VERSION,
        width_px: WIDTH,
        height_px: HEIGHT,
        channels: 1,
        seq,
        stamp_s,
        spacing_m: [1e-4, 1e-4],
    }
}

fn arm_state(seq: u64, stamp_s: f64) -> ArmState {
    let mut q = [0.0; MAX_JOINTS];
    q[..7].copy_from_slice(&[0.0, 0.6, 0.0, -1.2, 0.0, 1.1, 0.0]);
    ArmState {
        version: PROTOCOL_VERSION,
        dof: 7,
        joints_seq: seq,
        joints_stamp_s: stamp_s,
        q,
        t_base_flange: [0.55, 0.0, 0.35, 0.0, 1.0, 0.0, 0.0],
        jacobian: [0.01; 6 * MAX_JOINTS],
        wrench_seq: seq,
        wrench_stamp_s: stamp_s,
        wrench_force: [0.0, 0.0, -5.0],
        wrench_torque: [0.0; 3],
        joints_valid: 1,
        wrench_valid: 1,
    }
}

/// Message bytes after the TCP prefix.
fn tcp_len(case: u32) -> usize {
    if case == case::STATE || case == case::HELLO { STATE_BYTES } else { HEADER_BYTES + FRAME_BYTES }
}

/// Reads all of `buf`, spinning while a non-blocking socket has nothing.
/// `None` when the peer closed the connection.
fn read_exact_spin(s: &mut TcpStream, buf: &mut [u8]) -> Option<()> {
    let mut got = 0;
    let mut spin = Spin::new("TCP message");
    while got < buf.len() {
        match s.read(&mut buf[got..]) {
            Ok(0) => return None,
            Ok(n) => got += n,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                spin.wait()
            }
            Err(e) => panic!("latency bench: TCP read: {e}"),
        }
    }
    Some(())
}

/// Writes all of `buf`, spinning while a non-blocking socket is full.
fn write_all_spin(s: &mut TcpStream, mut buf: &[u8]) {
    let mut spin = Spin::new("room in the TCP socket");
    while !buf.is_empty() {
        match s.write(buf) {
            Ok(0) => panic!("latency bench: TCP peer closed"),
            Ok(n) => buf = &buf[n..],
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                spin.wait()
            }
            Err(e)
                if ENGINE_PID.get().is_some()
                    && matches!(e.kind(), ErrorKind::BrokenPipe | ErrorKind::ConnectionReset) =>
            {
                eprintln!("latency bench driver: the engine is gone ({e})");
                std::process::exit(3);
            }
            Err(e) => panic!("latency bench: TCP write: {e}"),
        }
    }
}

// ---------------------------------------------------------------- iceoryx2 set-up

fn make_node(name: &str) -> Node<Ipc> {
    NodeBuilder::new()
        .name(&NodeName::new(name).expect("a valid node name"))
        // The bench's own Ctrl-C (the default action) ends both processes.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .expect("an iceoryx2 node")
}

fn service_name(prefix: &str, what: &str) -> ServiceName {
    ServiceName::new(&format!("{prefix}/{what}")).expect("a valid service name")
}

/// Frames: `[u8]` pixels with a `FrameHeader`. `stream`: no safe overflow
/// (the publisher waits instead), no history.
fn frame_service(node: &Node<Ipc>, prefix: &str, stream: bool) -> PubSub<Ipc, [u8], FrameHeader> {
    let builder = node
        .service_builder(&service_name(prefix, if stream { "frame_stream" } else { "frame" }))
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .subscriber_max_buffer_size(FRAME_BUFFER);
    let builder = if stream { builder.history_size(0).enable_safe_overflow(false) } else { builder.history_size(1) };
    builder.open_or_create().expect("the frame service")
}

fn state_service(node: &Node<Ipc>, prefix: &str, stream: bool) -> PubSub<Ipc, ArmState, ()> {
    let builder = node
        .service_builder(&service_name(prefix, if stream { "state_stream" } else { "state" }))
        .publish_subscribe::<ArmState>()
        .subscriber_max_buffer_size(STATE_BUFFER);
    let builder = if stream { builder.history_size(0).enable_safe_overflow(false) } else { builder.history_size(1) };
    builder.open_or_create().expect("the state service")
}

fn go_service(node: &Node<Ipc>, prefix: &str) -> PubSub<Ipc, Go, ()> {
    node.service_builder(&service_name(prefix, "go"))
        .publish_subscribe::<Go>()
        .history_size(0)
        .subscriber_max_buffer_size(STATE_BUFFER)
        .open_or_create()
        .expect("the request service")
}

// ---------------------------------------------------------------- driver (child)

struct DriverPorts {
    go: Subscriber<Ipc, Go, ()>,
    frame: Publisher<Ipc, [u8], FrameHeader>,
    frame_stream: Publisher<Ipc, [u8], FrameHeader>,
    state: Publisher<Ipc, ArmState, ()>,
    state_stream: Publisher<Ipc, ArmState, ()>,
}

fn frame_publisher(service: &PubSub<Ipc, [u8], FrameHeader>, stream: bool) -> Publisher<Ipc, [u8], FrameHeader> {
    let builder =
        service.publisher_builder().initial_max_slice_len(FRAME_BYTES).allocation_strategy(AllocationStrategy::Static);
    let builder =
        if stream { builder.backpressure_strategy(BackpressureStrategy::RetryUntilDelivered) } else { builder };
    builder.create().expect("a frame publisher")
}

fn state_publisher(service: &PubSub<Ipc, ArmState, ()>, stream: bool) -> Publisher<Ipc, ArmState, ()> {
    let builder = service.publisher_builder();
    let builder =
        if stream { builder.backpressure_strategy(BackpressureStrategy::RetryUntilDelivered) } else { builder };
    builder.create().expect("a state publisher")
}

/// A driver's frame buffer: a gradient, as a grey image.
fn test_image() -> Vec<u8> {
    (0..FRAME_BYTES).map(|i| ((i % WIDTH as usize + i / WIDTH as usize) / 4) as u8).collect()
}

fn driver(spec: &str) {
    let mut parts = spec.split(',');
    let (Some(prefix), Some(port), Some(engine)) = (parts.next(), parts.next(), parts.next()) else {
        panic!("{DRIVER_ENV}: expected <prefix>,<port>,<pid>, got {spec}");
    };
    let port: u16 = port.parse().expect("a TCP port");
    ENGINE_PID.set(engine.parse().expect("the engine's pid")).expect("set once");

    let node = make_node(&format!("sonotree-bench-driver-{}", std::process::id()));
    let ports = DriverPorts {
        go: go_service(&node, prefix).subscriber_builder().create().expect("a request subscriber"),
        frame: frame_publisher(&frame_service(&node, prefix, false), false),
        frame_stream: frame_publisher(&frame_service(&node, prefix, true), true),
        state: state_publisher(&state_service(&node, prefix, false), false),
        state_stream: state_publisher(&state_service(&node, prefix, true), true),
    };
    let mut tcp = TcpStream::connect((Ipv4Addr::LOCALHOST, port)).expect("connect to the engine");
    tcp.set_nodelay(true).expect("TCP_NODELAY");
    tcp.set_nonblocking(true).expect("a non-blocking socket");

    let mut image = test_image();
    let mut tcp_frame = vec![0u8; PREFIX + HEADER_BYTES + FRAME_BYTES];
    tcp_frame[..PREFIX].copy_from_slice(&((HEADER_BYTES + FRAME_BYTES) as u32).to_le_bytes());
    tcp_frame[PREFIX + HEADER_BYTES..].copy_from_slice(&image);
    let mut tcp_state = vec![0u8; PREFIX + STATE_BYTES];
    tcp_state[..PREFIX].copy_from_slice(&(STATE_BYTES as u32).to_le_bytes());

    let mut go_buf = [0u8; GO_BYTES];
    let mut go_got = 0;
    let mut spin = Spin::new("request");
    loop {
        if let Some(sample) = ports.go.receive().expect("receive a request") {
            let go = *sample.payload();
            drop(sample);
            if go.case == case::QUIT {
                return;
            }
            serve_ipc(&ports, go, &mut image);
            spin = Spin::new("request");
            continue;
        }
        match tcp.read(&mut go_buf[go_got..]) {
            // The engine has closed its socket: it has finished or failed.
            Ok(0) => return,
            Ok(n) => {
                go_got += n;
                if go_got == GO_BYTES {
                    go_got = 0;
                    let go = go_from_bytes(&go_buf);
                    if go.case == case::QUIT {
                        return;
                    }
                    serve_tcp(&mut tcp, go, &mut tcp_frame, &mut tcp_state);
                    spin = Spin::new("request");
                    continue;
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
            Err(e) => panic!("latency bench driver: TCP read: {e}"),
        }
        spin.wait();
    }
}

fn serve_ipc(ports: &DriverPorts, go: Go, image: &mut [u8]) {
    let stream = go.stream != 0;
    for seq in go.seq..go.seq + go.count {
        match go.case {
            case::FRAME_COPY | case::FRAME_IN_PLACE => {
                let publisher = if stream { &ports.frame_stream } else { &ports.frame };
                let t0 = monotonic_s();
                let mut sample = publisher.loan_slice_uninit(FRAME_BYTES).expect("loan a frame");
                *sample.user_header_mut() = frame_header(seq, t0);
                let sample = if go.case == case::FRAME_COPY {
                    // A new frame in the driver's buffer, then the one copy, into the loan.
                    image[0] = seq as u8;
                    image[FRAME_BYTES - 1] = seq as u8;
                    sample.write_from_slice(image)
                } else {
                    let pixels = sample.payload_mut();
                    pixels[0].write(seq as u8);
                    pixels[FRAME_BYTES - 1].write(seq as u8);
                    // SAFETY: u8 has no invalid values, and the loan's bytes are
                    // initialised memory: the data segment is shared memory that
                    // the OS zero-fills when it is created, and the other pixels
                    // keep what an earlier frame left there (a grabber rendering
                    // in place overwrites them; here they are not looked at).
                    unsafe { sample.assume_init() }
                };
                sample.send().expect("send a frame");
            }
            case::STATE | case::HELLO => {
                let publisher = if stream { &ports.state_stream } else { &ports.state };
                let t0 = monotonic_s();
                let sample = publisher.loan_uninit().expect("loan an arm state");
                sample.write_payload(arm_state(seq, t0)).send().expect("send an arm state");
            }
            other => panic!("latency bench driver: unknown case {other}"),
        }
    }
}

fn serve_tcp(tcp: &mut TcpStream, go: Go, frame: &mut [u8], state: &mut [u8]) {
    for seq in go.seq..go.seq + go.count {
        let t0 = monotonic_s();
        match go.case {
            case::FRAME_COPY => {
                frame[PREFIX..PREFIX + HEADER_BYTES].copy_from_slice(bytes_of(&frame_header(seq, t0)));
                frame[PREFIX + HEADER_BYTES] = seq as u8;
                frame[PREFIX + HEADER_BYTES + FRAME_BYTES - 1] = seq as u8;
                write_all_spin(tcp, frame);
            }
            case::STATE | case::HELLO => {
                state[PREFIX..].copy_from_slice(bytes_of(&arm_state(seq, t0)));
                write_all_spin(tcp, state);
            }
            other => panic!("latency bench driver: unknown TCP case {other}"),
        }
    }
}

// ---------------------------------------------------------------- engine (parent)

/// The driver process: killed and reaped when dropped (the engine failed,
/// or it did not leave when told to).
struct DriverProcess(Child);

impl DriverProcess {
    fn check_alive(&mut self) {
        if let Ok(Some(status)) = self.0.try_wait() {
            panic!("latency bench: the driver process ended early ({status})");
        }
    }

    /// Waits up to 5 s for the driver to leave after QUIT.
    fn finish(mut self) {
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            match self.0.try_wait() {
                Ok(Some(status)) if status.success() => return,
                Ok(Some(status)) => panic!("latency bench: the driver process failed ({status})"),
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => panic!("latency bench: waiting for the driver process: {e}"),
            }
        }
        eprintln!("latency bench: the driver did not leave; killing it");
    }
}

impl Drop for DriverProcess {
    fn drop(&mut self) {
        // Both fail harmlessly once the child has been reaped.
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

struct EnginePorts {
    go: Publisher<Ipc, Go, ()>,
    frame: Subscriber<Ipc, [u8], FrameHeader>,
    frame_stream: Subscriber<Ipc, [u8], FrameHeader>,
    state: Subscriber<Ipc, ArmState, ()>,
    state_stream: Subscriber<Ipc, ArmState, ()>,
}

struct Latency {
    p50: f64,
    p99: f64,
    max: f64,
}

/// Nearest-rank percentiles of one-way latencies in microseconds.
fn latency(mut us: Vec<f64>) -> Latency {
    assert!(!us.is_empty(), "no samples");
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((q * us.len() as f64).ceil() as usize).clamp(1, us.len()) - 1];
    Latency { p50: at(0.50), p99: at(0.99), max: us[us.len() - 1] }
}

struct Throughput {
    msgs_per_s: f64,
    mb_per_s: f64,
}

fn throughput(count: u64, payload_bytes: usize, elapsed: Duration) -> Throughput {
    let msgs_per_s = count as f64 / elapsed.as_secs_f64();
    Throughput { msgs_per_s, mb_per_s: msgs_per_s * payload_bytes as f64 / 1e6 }
}

fn payload_bytes(case: u32) -> usize {
    if case == case::STATE { STATE_BYTES } else { FRAME_BYTES }
}

/// Checks a frame as the engine would (header, one pixel); its stamp.
fn check_frame(h: &FrameHeader, pixels: &[u8], seq: u64) -> f64 {
    assert!(
        h.version == PROTOCOL_VERSION
            && h.width_px == WIDTH
            && h.height_px == HEIGHT
            && h.seq == seq
            && pixels.len() == FRAME_BYTES
            && pixels[FRAME_BYTES - 1] == seq as u8,
        "latency bench: a bad frame (seq {}, expected {seq})",
        h.seq
    );
    h.stamp_s
}

fn check_state(s: &ArmState, seq: u64) -> f64 {
    assert!(
        s.version == PROTOCOL_VERSION && s.dof == 7 && s.joints_seq == seq && s.joints_valid == 1,
        "latency bench: a bad arm state (seq {}, expected {seq})",
        s.joints_seq
    );
    s.joints_stamp_s
}

/// The same checks on a TCP message (after its prefix).
fn check_tcp(case: u32, buf: &[u8], seq: u64) -> f64 {
    let prefix = u32::from_le_bytes(buf[..PREFIX].try_into().expect("4 bytes"));
    assert_eq!(prefix as usize, tcp_len(case), "latency bench: a bad TCP length prefix");
    let m = &buf[PREFIX..];
    if case == case::STATE {
        assert!(
            u32_at(m, offset_of!(ArmState, version)) == PROTOCOL_VERSION
                && u32_at(m, offset_of!(ArmState, dof)) == 7
                && u64_at(m, offset_of!(ArmState, joints_seq)) == seq
                && u32_at(m, offset_of!(ArmState, joints_valid)) == 1,
            "latency bench: a bad arm state over TCP"
        );
        f64_at(m, offset_of!(ArmState, joints_stamp_s))
    } else {
        assert!(
            u32_at(m, offset_of!(FrameHeader, version)) == PROTOCOL_VERSION
                && u32_at(m, offset_of!(FrameHeader, width_px)) == WIDTH
                && u32_at(m, offset_of!(FrameHeader, height_px)) == HEIGHT
                && u64_at(m, offset_of!(FrameHeader, seq)) == seq
                && m[HEADER_BYTES + FRAME_BYTES - 1] == seq as u8,
            "latency bench: a bad frame over TCP"
        );
        f64_at(m, offset_of!(FrameHeader, stamp_s))
    }
}

/// Waits for message `seq` of `case` on iceoryx2 (older ones, e.g. answers
/// to repeated hellos, are skipped), checks it; its stamp. `stream`: on the
/// stream services, where nothing may be skipped.
fn ipc_receive(p: &EnginePorts, case: u32, stream: bool, seq: u64) -> f64 {
    if case == case::STATE {
        let sub = if stream { &p.state_stream } else { &p.state };
        let s = spin_until("arm state", || {
            sub.receive().expect("receive an arm state").filter(|s| stream || s.payload().joints_seq == seq)
        });
        check_state(s.payload(), seq)
    } else {
        let sub = if stream { &p.frame_stream } else { &p.frame };
        let s = spin_until("frame", || {
            sub.receive().expect("receive a frame").filter(|s| stream || s.user_header().seq == seq)
        });
        check_frame(s.user_header(), s.payload(), seq)
    }
}

fn ipc_latency(p: &EnginePorts, plan: Plan, case: u32, seq: &mut u64) -> Latency {
    let mut us = Vec::with_capacity(plan.samples);
    for i in 0..plan.warmup + plan.samples {
        *seq += 1;
        p.go.send_copy(Go { case, stream: 0, seq: *seq, count: 1 }).expect("send a request");
        let stamp = ipc_receive(p, case, false, *seq);
        let t1 = monotonic_s();
        if i >= plan.warmup {
            us.push((t1 - stamp) * 1e6);
        }
    }
    latency(us)
}

fn ipc_stream(p: &EnginePorts, case: u32, count: u64, seq: &mut u64) -> Throughput {
    let mut run = |count: u64| {
        let first = *seq + 1;
        *seq += count;
        let start = Instant::now();
        p.go.send_copy(Go { case, stream: 1, seq: first, count }).expect("send a request");
        for s in first..first + count {
            ipc_receive(p, case, true, s);
        }
        start.elapsed()
    };
    run((count / 10).max(1));
    throughput(count, payload_bytes(case), run(count))
}

fn tcp_latency(tcp: &mut TcpStream, buf: &mut [u8], plan: Plan, case: u32, seq: &mut u64) -> Latency {
    let n = PREFIX + tcp_len(case);
    let mut us = Vec::with_capacity(plan.samples);
    for i in 0..plan.warmup + plan.samples {
        *seq += 1;
        write_all_spin(tcp, bytes_of(&Go { case, stream: 0, seq: *seq, count: 1 }));
        read_exact_spin(tcp, &mut buf[..n]).expect("the driver closed the socket");
        let stamp = check_tcp(case, &buf[..n], *seq);
        let t1 = monotonic_s();
        if i >= plan.warmup {
            us.push((t1 - stamp) * 1e6);
        }
    }
    latency(us)
}

fn tcp_stream(tcp: &mut TcpStream, buf: &mut [u8], case: u32, count: u64, seq: &mut u64) -> Throughput {
    let n = PREFIX + tcp_len(case);
    let mut run = |count: u64| {
        let first = *seq + 1;
        *seq += count;
        let start = Instant::now();
        write_all_spin(tcp, bytes_of(&Go { case, stream: 1, seq: first, count }));
        for s in first..first + count {
            read_exact_spin(tcp, &mut buf[..n]).expect("the driver closed the socket");
            check_tcp(case, &buf[..n], s);
        }
        start.elapsed()
    };
    run((count / 10).max(1));
    throughput(count, payload_bytes(case), run(count))
}

struct Row {
    transport: &'static str,
    /// The stream's MB/s are nominal: the pixels were neither written nor read.
    nominal: bool,
    payload: &'static str,
    latency: Latency,
    throughput: Throughput,
}

fn engine(plan: Plan) {
    let pid = std::process::id();
    let prefix = format!("sonotree-bench/{pid}");
    let node = make_node(&format!("sonotree-bench-engine-{pid}"));
    let ports = EnginePorts {
        go: go_service(&node, &prefix).publisher_builder().create().expect("a request publisher"),
        frame: frame_service(&node, &prefix, false).subscriber_builder().create().expect("a frame subscriber"),
        frame_stream: frame_service(&node, &prefix, true).subscriber_builder().create().expect("a frame subscriber"),
        state: state_service(&node, &prefix, false).subscriber_builder().create().expect("a state subscriber"),
        state_stream: state_service(&node, &prefix, true).subscriber_builder().create().expect("a state subscriber"),
    };
    let listener = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).expect("a loopback TCP port");
    let port = listener.local_addr().expect("the port bound").port();

    let exe = std::env::current_exe().expect("the bench's own executable");
    let child = Command::new(exe)
        .env(DRIVER_ENV, format!("{prefix},{port},{pid}"))
        .stdin(Stdio::null())
        .spawn()
        .expect("start the driver process");
    let mut driver = DriverProcess(child);

    listener.set_nonblocking(true).expect("a non-blocking listener");
    let mut spin = Spin::new("driver's TCP connection");
    let mut tcp = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                driver.check_alive();
                std::thread::sleep(Duration::from_millis(1));
                spin.wait();
            }
            Err(e) => panic!("latency bench: accept: {e}"),
        }
    };
    tcp.set_nonblocking(false).expect("a blocking socket");
    tcp.set_nodelay(true).expect("TCP_NODELAY");
    tcp.set_read_timeout(Some(SILENCE)).expect("a read timeout");

    // iceoryx2: hello until the driver answers (its ports are connected).
    let mut spin = Spin::new("driver's hello");
    loop {
        ports.go.send_copy(Go { case: case::HELLO, stream: 0, seq: 0, count: 1 }).expect("send a hello");
        std::thread::sleep(Duration::from_millis(1));
        if ports.state.receive().expect("receive a hello").is_some() {
            break;
        }
        driver.check_alive();
        spin.wait();
    }
    // The driver's publishers all exist now: connect the subscribers to them
    // before anything is streamed. Without safe overflow, a publisher whose
    // subscriber has not connected yet discards what does not fit in the
    // buffer (iceoryx2 avoids a deadlock that way), so a stream would lose
    // messages until the subscriber's first `receive`.
    ports.frame.update_connections().expect("connect to the driver's frames");
    ports.frame_stream.update_connections().expect("connect to the driver's frame stream");
    ports.state.update_connections().expect("connect to the driver's arm state");
    ports.state_stream.update_connections().expect("connect to the driver's state stream");

    let mut seq = 0;
    let mut buf = vec![0u8; PREFIX + HEADER_BYTES + FRAME_BYTES];
    let mut rows = Vec::new();
    let frame = "512 x 512 frame (256 KiB)";
    let state = "ArmState (600 B)";
    for (case, payload, count) in
        [(case::FRAME_COPY, frame, plan.stream_frames), (case::STATE, state, plan.stream_states)]
    {
        rows.push(Row {
            transport: if case == case::STATE { "iceoryx2" } else { "iceoryx2, copied into the loan" },
            nominal: false,
            payload,
            latency: ipc_latency(&ports, plan, case, &mut seq),
            throughput: ipc_stream(&ports, case, count, &mut seq),
        });
        if case == case::FRAME_COPY {
            rows.push(Row {
                transport: "iceoryx2, written in place",
                nominal: true,
                payload,
                latency: ipc_latency(&ports, plan, case::FRAME_IN_PLACE, &mut seq),
                throughput: ipc_stream(&ports, case::FRAME_IN_PLACE, count, &mut seq),
            });
        }
        for (transport, nonblocking) in [("TCP loopback, busy poll", true), ("TCP loopback, blocking read", false)] {
            tcp.set_nonblocking(nonblocking).expect("set the socket's mode");
            rows.push(Row {
                transport,
                nominal: false,
                payload,
                latency: tcp_latency(&mut tcp, &mut buf, plan, case, &mut seq),
                throughput: tcp_stream(&mut tcp, &mut buf, case, count, &mut seq),
            });
        }
    }
    ports.go.send_copy(Go { case: case::QUIT, stream: 0, seq: 0, count: 0 }).expect("send quit");
    driver.finish();

    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "Driver IPC latency: one-way driver -> engine on CLOCK_MONOTONIC, {} samples a case after {} warm-up, \
         busy-polled receive; throughput: {} frames / {} states back to back; {cores} cores.\n",
        plan.samples, plan.warmup, plan.stream_frames, plan.stream_states
    );
    println!("| transport | payload | p50 (us) | p99 (us) | max (us) | stream (msg/s) | stream (MB/s) |");
    println!("|---|---|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.0} | {:.0}{} |",
            r.transport,
            r.payload,
            r.latency.p50,
            r.latency.p99,
            r.latency.max,
            r.throughput.msgs_per_s,
            r.throughput.mb_per_s,
            if r.nominal { " *" } else { "" }
        );
    }
    println!("\n\\* nominal: pixels neither written nor read, only the header and two bytes.");
    let p99 = |transport: &str, payload: &str| {
        rows.iter().find(|r| r.transport == transport && r.payload == payload).map_or(f64::NAN, |r| r.latency.p99)
    };
    let ipc = p99("iceoryx2, copied into the loan", frame);
    let in_place = p99("iceoryx2, written in place", frame);
    let tcp_spin = p99("TCP loopback, busy poll", frame);
    let tcp_block = p99("TCP loopback, blocking read", frame);
    let met = ipc < 50.0 && tcp_spin / ipc >= 10.0;
    println!(
        "\nFrame p99: iceoryx2 {ipc:.1} us copied into the loan ({in_place:.1} us written in place); TCP {tcp_spin:.1} us \
         busy-polled ({:.1}x), {tcp_block:.1} us blocking ({:.1}x).\nTarget (p99 < 50 us and >= 10x below TCP, \
         copied frame against busy-polled TCP): {}.",
        tcp_spin / ipc,
        tcp_block / ipc,
        if met { "met" } else { "not met" }
    );
}
