#!/usr/bin/env python3
"""The sonotree driver protocol for Python drivers (PyPI ``iceoryx2==0.10.0``).

A mirror of ``ipc/src/messages.rs`` and of the service settings in
``ipc/src/lib.rs``: import it, open the services your device serves with
:func:`publisher` / :func:`subscriber`, and exchange the ctypes messages below.

Conventions
-----------
* Services are named ``sonotree/<rig>/<device>/<stream>``
  (:func:`service_name`); the rig is 1 to 64 letters, digits, ``_`` or ``-``.
* Every service is publish-subscribe over ``iceoryx2.ServiceType.Ipc`` with
  one of three settings (:data:`INFO`, :data:`READING`, :data:`QUEUE`), as in
  the table :data:`SERVICES`. Both sides create-or-open with the same
  settings, so whichever process comes first creates the service.
* Payloads are fixed-size ``#[repr(C)]`` structs, no user header (frames are
  ``[u8]`` slices with a :class:`FrameHeader` user header). iceoryx2 compares
  each payload's type name, size and alignment when a service is opened: the
  names are ``sonotree::<Name>`` (the ``type_name()`` of each class).
* Every message starts with ``version`` = :data:`PROTOCOL_VERSION`; the engine
  rejects (and counts) any other version, non-finite numbers, non-unit
  quaternions and impossible frame sizes.
* SI units, ``f64``; poses are ``[x, y, z, qx, qy, qz, qw]`` (metres, unit
  quaternion); ``seq`` grows by one per new reading of a stream.
* Stamps: a free-running driver (``stepped`` 0 in its info) stamps readings
  with ``CLOCK_MONOTONIC`` in seconds, ``time.monotonic()``; the engine ticks
  on the same clock and takes a stream as silent once its newest reading is
  older than the ``silent_after_s`` its info declares.
* Info messages (history 1) are constant: publish one at start and keep the
  publisher; call ``update_connections()`` on it regularly (or send it again)
  so that an engine that starts later receives it.
* An arm driver answers every ``ArmCommand`` with a ``CommandAck`` carrying
  the command's ``seq`` and ``run_id`` within 100 ms, and holds the arm when
  it hears no ``EngineTick`` for its watchdog time. It follows the first
  engine it hears (``run_id`` of its ticks and commands) and ignores any
  other until that one finishes or falls silent for the watchdog.
* Every service is created with safe overflow on and exactly the history,
  buffer and (``engine/tick``, ``arm/command``) publisher count below; the
  engine refuses a rig whose services were created otherwise.

``python3 sonotree_ipc.py`` checks the layouts (exit 0 when they hold);
``--json`` prints them (the Rust test ``tests/ipc_python.rs`` compares them
with the Rust types).
"""

import ctypes
import json
import sys

try:
    import iceoryx2 as iox2
except ImportError:  # the layouts can be checked without the package
    iox2 = None

PROTOCOL_VERSION = 4
MAX_JOINTS = 8
DETAIL_BYTES = 192
MAX_FRAME_BYTES = 1024 * 1024 * 3

# ArmCommand.kind
MOVE_TO_POSE = 1
SERVO_TWIST = 2
SERVO_JOINT_VELOCITIES = 3
HOLD = 4
COMMAND_KINDS = {
    MOVE_TO_POSE: "move_to_pose",
    SERVO_TWIST: "servo_twist",
    SERVO_JOINT_VELOCITIES: "servo_joint_velocities",
    HOLD: "hold",
}

# CommandAck.code
ACK_OK = 0
ACK_SILENT = 1
ACK_NON_FINITE = 2
ACK_LIMIT_VIOLATION = 3
ACK_UNREACHABLE = 4
ACK_INVALID_COMMAND = 5
ACK_NOT_AVAILABLE = 6

u32 = ctypes.c_uint32
i32 = ctypes.c_int32
u64 = ctypes.c_uint64
f64 = ctypes.c_double
Pose = f64 * 7


def _named(rust_name):
    """Give a ctypes Structure the type name iceoryx2 compares."""

    def wrap(cls):
        cls.type_name = staticmethod(lambda: rust_name)
        return cls

    return wrap


class _Message(ctypes.Structure):
    def to_dict(self):
        """The fields as plain Python values (arrays as lists)."""
        out = {}
        for name, _ in self._fields_:
            v = getattr(self, name)
            out[name] = list(v) if isinstance(v, ctypes.Array) else v
        return out


@_named("sonotree::ArmInfo")
class ArmInfo(_Message):
    _fields_ = [
        ("version", u32),
        ("dof", u32),
        ("q_min", f64 * MAX_JOINTS),
        ("q_max", f64 * MAX_JOINTS),
        ("qd_max", f64 * MAX_JOINTS),
        ("max_linear_speed", f64),
        ("max_angular_speed", f64),
        ("t_flange_probe", Pose),
        ("state_period_s", f64),
        ("silent_after_s", f64),
        ("stepped", u32),
        ("_reserved", u32),
    ]


@_named("sonotree::ArmState")
class ArmState(_Message):
    _fields_ = [
        ("version", u32),
        ("dof", u32),
        ("joints_seq", u64),
        ("joints_stamp_s", f64),
        ("q", f64 * MAX_JOINTS),
        ("t_base_flange", Pose),
        # 6 x dof, column-major, linear rows first, base frame, flange origin.
        ("jacobian", f64 * (6 * MAX_JOINTS)),
        ("wrench_seq", u64),
        ("wrench_stamp_s", f64),
        ("wrench_force", f64 * 3),
        ("wrench_torque", f64 * 3),
        ("joints_valid", u32),
        ("wrench_valid", u32),
    ]


@_named("sonotree::ArmCommand")
class ArmCommand(_Message):
    _fields_ = [
        ("version", u32),
        ("kind", u32),
        ("seq", u64),
        ("run_id", u64),
        ("t_base_probe", Pose),
        ("twist", f64 * 6),
        ("qd", f64 * MAX_JOINTS),
        ("n_qd", u32),
        ("_reserved", u32),
    ]


@_named("sonotree::CommandAck")
class CommandAck(_Message):
    _fields_ = [
        ("version", u32),
        ("code", u32),
        ("command_seq", u64),
        ("run_id", u64),
        ("joint", i32),
        ("_reserved", u32),
        ("silent_last_s", f64),
        ("silent_for_s", f64),
        ("detail", ctypes.c_uint8 * DETAIL_BYTES),
    ]


@_named("sonotree::SensorInfo")
class SensorInfo(_Message):
    _fields_ = [
        ("version", u32),
        ("stepped", u32),
        ("rate_hz", f64),
        ("silent_after_s", f64),
    ]


@_named("sonotree::Wrench")
class WrenchMsg(_Message):
    _fields_ = [
        ("version", u32),
        ("_reserved", u32),
        ("seq", u64),
        ("stamp_s", f64),
        ("force_n", f64 * 3),
        ("torque_nm", f64 * 3),
    ]


@_named("sonotree::Fsr")
class FsrMsg(_Message):
    _fields_ = [
        ("version", u32),
        ("_reserved", u32),
        ("seq", u64),
        ("stamp_s", f64),
        ("force_n", f64),
    ]


@_named("sonotree::Imu")
class ImuMsg(_Message):
    _fields_ = [
        ("version", u32),
        ("_reserved", u32),
        ("seq", u64),
        ("stamp_s", f64),
        ("gravity_probe", f64 * 3),
        ("angular_rate_probe", f64 * 3),
    ]


@_named("sonotree::ProbeInfo")
class ProbeInfo(_Message):
    _fields_ = [
        ("version", u32),
        ("width_px", u32),
        ("height_px", u32),
        ("xplane", u32),
        ("spacing_m", f64 * 2),
        ("width_m", f64),
        ("depth_m", f64),
        ("bmode_rate_hz", f64),
        ("doppler_rate_hz", f64),
        ("silent_after_s", f64),
        ("stepped", u32),
        ("_reserved", u32),
    ]


@_named("sonotree::FrameHeader")
class FrameHeader(_Message):
    _fields_ = [
        ("version", u32),
        ("width_px", u32),
        ("height_px", u32),
        ("channels", u32),
        ("seq", u64),
        ("stamp_s", f64),
        ("spacing_m", f64 * 2),
    ]


@_named("sonotree::EngineTick")
class EngineTick(_Message):
    _fields_ = [
        ("version", u32),
        ("finished", u32),
        ("tick", u64),
        ("t_s", f64),
        ("dt_s", f64),
        ("run_id", u64),
    ]


@_named("sonotree::StepDone")
class StepDone(_Message):
    _fields_ = [
        ("version", u32),
        ("ready", u32),
        ("tick", u64),
        ("t_s", f64),
        ("run_id", u64),
    ]


# Seed 004's marking rig (ipc/src/messages.rs: the ESU, landmark frame and camera).
MAX_LANDMARKS = 16


@_named("sonotree::Esu")
class EsuMsg(_Message):
    _fields_ = [
        ("version", u32),
        ("active", u32),
        ("seq", u64),
        ("stamp_s", f64),
        ("voltage_v", f64),
        ("current_a", f64),
        ("power_set_w", f64),
    ]


@_named("sonotree::EsuCommand")
class EsuCommand(_Message):
    _fields_ = [("version", u32), ("on", u32), ("seq", u64), ("run_id", u64)]


@_named("sonotree::LandmarkInfo")
class LandmarkInfo(_Message):
    _fields_ = [("version", u32), ("count", u32), ("design_m", (f64 * 3) * MAX_LANDMARKS)]


@_named("sonotree::LandmarkTouch")
class LandmarkTouch(_Message):
    _fields_ = [
        ("version", u32),
        ("arm", u32),
        ("seq", u64),
        ("run_id", u64),
        ("index", u32),
        ("_reserved", u32),
    ]


@_named("sonotree::LandmarkReply")
class LandmarkReply(_Message):
    _fields_ = [("ack", CommandAck), ("point_m", f64 * 3)]


@_named("sonotree::CameraInfo")
class CameraInfo(_Message):
    _fields_ = [("version", u32), ("stepped", u32), ("max_points", u64)]


@_named("sonotree::CaptureRequest")
class CaptureRequest(_Message):
    _fields_ = [("version", u32), ("_reserved", u32), ("seq", u64), ("run_id", u64)]


@_named("sonotree::ScanHeader")
class ScanHeader(_Message):
    _fields_ = [("ack", CommandAck), ("seq", u64), ("stamp_s", f64), ("view_ref", f64 * 3)]


@_named("sonotree::SurfacePoint")
class SurfacePoint(_Message):
    _fields_ = [("p", f64 * 3)]


MESSAGES = [
    ArmInfo,
    ArmState,
    ArmCommand,
    CommandAck,
    SensorInfo,
    WrenchMsg,
    FsrMsg,
    ImuMsg,
    ProbeInfo,
    FrameHeader,
    EngineTick,
    StepDone,
    EsuMsg,
    EsuCommand,
    LandmarkInfo,
    LandmarkTouch,
    LandmarkReply,
    CameraInfo,
    CaptureRequest,
    ScanHeader,
    SurfacePoint,
]

# The Rust sizes (ipc/src/messages.rs); every message is 8-byte aligned.
SIZES = {
    ArmInfo: 8 + 3 * 64 + 16 + 56 + 16 + 8,
    ArmState: 8 + 8 + 8 + 64 + 56 + 384 + 8 + 8 + 24 + 24 + 8,
    ArmCommand: 24 + 56 + 48 + 64 + 8,
    CommandAck: 48 + DETAIL_BYTES,
    SensorInfo: 8 + 8 + 8,
    WrenchMsg: 24 + 48,
    FsrMsg: 24 + 8,
    ImuMsg: 24 + 48,
    ProbeInfo: 16 + 16 + 40 + 8,
    FrameHeader: 16 + 16 + 16,
    EngineTick: 40,
    StepDone: 32,
    EsuMsg: 48,
    EsuCommand: 24,
    LandmarkInfo: 8 + 24 * MAX_LANDMARKS,
    LandmarkTouch: 32,
    LandmarkReply: 48 + DETAIL_BYTES + 24,
    CameraInfo: 16,
    CaptureRequest: 24,
    ScanHeader: 48 + DETAIL_BYTES + 40,
    SurfacePoint: 24,
}

# (history_size, subscriber_max_buffer_size), as ipc/src/lib.rs `Qos`.
INFO = (1, 1)  # constant information; the newest is kept for late subscribers
READING = (1, 16)  # readings: the newest is kept, a few are queued
QUEUE = (0, 16)  # acknowledgements, step answers: queued, nothing kept
# Ticks and arm commands: QUEUE settings, and one publisher (one engine per rig).
ENGINE_ONLY = {("arm", "command"), ("engine", "tick")}
FRAME = (1, 2)  # probe frames: [u8] slices with a FrameHeader user header

# (device, stream) -> (payload, settings, who publishes)
SERVICES = {
    ("arm", "info"): (ArmInfo, INFO, "driver"),
    ("arm", "state"): (ArmState, READING, "driver"),
    ("arm", "command"): (ArmCommand, QUEUE, "engine"),
    ("arm", "ack"): (CommandAck, QUEUE, "driver"),
    ("probe", "info"): (ProbeInfo, INFO, "driver"),
    ("probe", "bmode"): (FrameHeader, FRAME, "driver"),
    ("probe", "doppler"): (FrameHeader, FRAME, "driver"),
    ("probe", "xplane"): (FrameHeader, FRAME, "driver"),
    ("force", "info"): (SensorInfo, INFO, "driver"),
    ("force", "wrench"): (WrenchMsg, READING, "driver"),
    ("fsr", "info"): (SensorInfo, INFO, "driver"),
    ("fsr", "force"): (FsrMsg, READING, "driver"),
    ("imu", "info"): (SensorInfo, INFO, "driver"),
    ("imu", "reading"): (ImuMsg, READING, "driver"),
    ("engine", "tick"): (EngineTick, QUEUE, "engine"),
    ("clock", "step_done"): (StepDone, QUEUE, "driver"),
}


def service_name(rig, device, stream):
    """``sonotree/<rig>/<device>/<stream>``."""
    ok = 0 < len(rig) <= 64 and all(c.isascii() and (c.isalnum() or c in "_-") for c in rig)
    if not ok:
        raise ValueError(f"rig name {rig!r}: use 1 to 64 letters, digits, '_' or '-'")
    return f"sonotree/{rig}/{device}/{stream}"


def _need_iceoryx2():
    if iox2 is None:
        raise RuntimeError("the iceoryx2 package is not installed: pip install iceoryx2==0.10.0")
    return iox2


def node(name):
    """An iceoryx2 node that leaves signals to Python (Ctrl-C stays KeyboardInterrupt)."""
    x = _need_iceoryx2()
    x.set_log_level_from_env_or(x.LogLevel.Error)
    return (
        x.NodeBuilder.new()
        .name(x.NodeName.new(name))
        .signal_handling_mode(x.SignalHandlingMode.Disabled)
        .create(x.ServiceType.Ipc)
    )


def open_service(n, rig, device, stream):
    """Create or open ``sonotree/<rig>/<device>/<stream>`` with the protocol's settings."""
    x = _need_iceoryx2()
    payload, (history, buffer), _ = SERVICES[(device, stream)]
    name = service_name(rig, device, stream)
    builder = n.service_builder(x.ServiceName.new(name))
    if payload is FrameHeader:
        builder = builder.publish_subscribe(x.Slice[ctypes.c_uint8]).user_header(FrameHeader)
    else:
        builder = builder.publish_subscribe(payload)
    if (device, stream) in ENGINE_ONLY:
        builder = builder.max_publishers(1)
    try:
        builder = builder.enable_safe_overflow(True).history_size(history).subscriber_max_buffer_size(buffer)
        return builder.open_or_create()
    except Exception as e:  # iceoryx2 raises its own error types
        raise RuntimeError(f"service {name}: {e!r}") from e


def publisher(n, rig, device, stream):
    """A publisher on a protocol stream (frames: allocate with ``initial_max_slice_len``)."""
    return open_service(n, rig, device, stream).publisher_builder().create()


def subscriber(n, rig, device, stream):
    """A subscriber on a protocol stream."""
    return open_service(n, rig, device, stream).subscriber_builder().create()


def receive_all(sub, kind):
    """Every queued message of ``sub`` as a copy of ``kind`` (the sample is released)."""
    out = []
    while True:
        sample = sub.receive()
        if sample is None:
            return out
        out.append(kind.from_buffer_copy(sample.payload().contents))
        sample.delete()


def detail_text(raw):
    """A ``CommandAck.detail`` as text (up to the first NUL)."""
    b = bytes(raw)
    return b.split(b"\0", 1)[0].decode("utf-8", "replace")


def detail_bytes(text):
    """``text`` as a NUL-padded ``CommandAck.detail`` (cut at a character boundary)."""
    b = text.encode("utf-8")[:DETAIL_BYTES]
    while b:
        try:
            b.decode("utf-8")
            break
        except UnicodeDecodeError:
            b = b[:-1]
    return (ctypes.c_uint8 * DETAIL_BYTES)(*b)


def layouts():
    """Each message's type name, size, alignment and fields (name, offset, size), for comparison with Rust."""
    return {
        m.__name__: {
            "type_name": m.type_name(),
            "size": ctypes.sizeof(m),
            "align": ctypes.alignment(m),
            "fields": [[name, getattr(m, name).offset, ctypes.sizeof(t)] for name, t in m._fields_],
        }
        for m in MESSAGES
    }


def self_check():
    """Problems with the layouts (empty when every size and alignment is the Rust one)."""
    problems = []
    for m in MESSAGES:
        if ctypes.sizeof(m) != SIZES[m]:
            problems.append(f"{m.__name__}: {ctypes.sizeof(m)} bytes, Rust has {SIZES[m]}")
        if ctypes.alignment(m) != 8:
            problems.append(f"{m.__name__}: aligned to {ctypes.alignment(m)}, Rust to 8")
        offset = 0
        for name, t in m._fields_:
            field = getattr(m, name)
            if field.offset != offset:
                problems.append(f"{m.__name__}.{name}: implicit padding before offset {field.offset}")
            offset = field.offset + ctypes.sizeof(t)
        if offset != ctypes.sizeof(m):
            problems.append(f"{m.__name__}: implicit padding at the end")
    for (device, stream), (payload, _, _) in SERVICES.items():
        if payload not in MESSAGES:
            problems.append(f"{device}/{stream}: payload {payload.__name__} is not a protocol message")
    return problems


if __name__ == "__main__":
    found = self_check()
    if "--json" in sys.argv[1:]:
        print(json.dumps({"layouts": layouts(), "problems": found}))
    for p in found:
        print(f"sonotree_ipc: {p}", file=sys.stderr)
    sys.exit(1 if found else 0)
