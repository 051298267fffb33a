#!/usr/bin/env python3
"""A force-sensor driver written outside Rust, on PyPI iceoryx2 0.10 and
sonotree_ipc.py alone: it serves the ``force`` device of a rig, free-running.

Usage: force_driver.py RIG [--seconds N] [--limit-n F] [--silent-after-s S]

* ``force/info``: SensorInfo, free-running, 500 Hz, silent after
  ``--silent-after-s`` (default 0.1 s, 50 periods: a Python process sharing
  two cores with the engine and the simulator is sometimes not scheduled for
  tens of milliseconds, and a stale force reading trips the force guard).
* ``force/wrench``: a WrenchMsg every 2 ms stamped with time.monotonic(),
  force along -z: 2 N until 1.5 s after the engine's first arm command, then
  ramping by 13 mN a sample (6.5 N/s) to 12 N.
* It listens to ``arm/command`` (counting the commands by kind) and to
  ``engine/tick``. Once a HOLD command has come after the force it sent
  reached ``--limit-n`` (default 8 N, the procedure's guard), it waits for the
  engine to finish (at most 5 s more) and exits 0.

Stdout: one JSON line of what it sent and received. Exit 0 on success; 1
(with the reason on stderr and under "error") when no HOLD came after the
limit within --seconds (default 40) or the protocol could not be used.
"""

import argparse
import json
import os
import signal
import sys
import time

sys.dont_write_bytecode = True  # leave no __pycache__ in the work tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sonotree_ipc as ipc  # noqa: E402

RATE_HZ = 500.0
PERIOD_S = 1.0 / RATE_HZ
PLATEAU_MN = 2000  # force before the ramp, mN
RAMP_STEP_MN = 13  # per sample
TOP_MN = 12000
PLATEAU_AFTER_FIRST_COMMAND_S = 1.5
LINGER_S = 5.0  # after the HOLD: keep publishing until the engine says it has finished
MAX_LISTED = 1000  # forces listed from the limit on (2 s of readings)


class Terminated(Exception):
    pass


def on_sigterm(signum, frame):
    raise Terminated()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rig")
    ap.add_argument("--seconds", type=float, default=40.0, help="give up after this long (default 40)")
    ap.add_argument("--limit-n", type=float, default=8.0, help="the force guard's limit, N (default 8)")
    ap.add_argument(
        "--silent-after-s",
        type=float,
        default=0.1,
        help="freshness bound declared in force/info, s (default 0.1)",
    )
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, on_sigterm)

    counts = {name: 0 for name in ipc.COMMAND_KINDS.values()}
    result = {
        "rig": args.rig,
        "silent_after_s": args.silent_after_s,
        "wrench_sent": 0,
        "commands": counts,
        "bad_commands": 0,
        "engine_ticks": 0,
        "engine_finished": False,
        # engine ticks heard after the first force at or above the limit was sent, up to the engine's last
        "ticks_after_limit": 0,
        "holds_before_limit": 0,
        "limit_n": args.limit_n,
        "limit_passed": False,
        "hold_after_limit": False,
        # every force sent from the limit on (the guard measured one of them), at most MAX_LISTED
        "forces_from_limit_n": [],
        "max_force_n": 0.0,
        "max_gap_ms": 0.0,
        # gaps between two readings longer than silent_after_s: the engine took the sensor as silent then
        "late_gaps": 0,
        # how many gaps between two readings were longer than 5, 10, 20 and 50 ms
        "gaps_over_ms": {"5": 0, "10": 0, "20": 0, "50": 0},
    }

    def finish(error=None):
        result["max_gap_ms"] = round(result["max_gap_ms"], 3)
        if error:
            result["error"] = error
            print(f"force_driver: {error}", file=sys.stderr)
        print(json.dumps(result), flush=True)
        return 1 if error else 0

    try:
        node = ipc.node(f"force-driver-py-{args.rig}")
        info_pub = ipc.publisher(node, args.rig, "force", "info")
        wrench_pub = ipc.publisher(node, args.rig, "force", "wrench")
        commands = ipc.subscriber(node, args.rig, "arm", "command")
        ticks = ipc.subscriber(node, args.rig, "engine", "tick")
        info_pub.send_copy(
            ipc.SensorInfo(
                version=ipc.PROTOCOL_VERSION,
                stepped=0,
                rate_hz=RATE_HZ,
                silent_after_s=args.silent_after_s,
            )
        )
    except Exception as e:
        return finish(f"cannot open the protocol's services on rig '{args.rig}': {e}")
    print(
        f"force_driver: serving force on rig '{args.rig}' at {RATE_HZ:.0f} Hz; waiting for an engine",
        file=sys.stderr,
    )

    start = time.monotonic()
    deadline = start + args.seconds
    ramp_from = None  # when the ramp starts (monotonic s), once a command came
    ramp_k = 0
    force_mn = PLATEAU_MN
    seq = 0
    last_sent = None
    next_send = start
    hold_at = None

    def take_messages(now):
        nonlocal ramp_from, hold_at
        for c in ipc.receive_all(commands, ipc.ArmCommand):
            kind = ipc.COMMAND_KINDS.get(c.kind) if c.version == ipc.PROTOCOL_VERSION else None
            if kind is None:
                result["bad_commands"] += 1
                continue
            counts[kind] += 1
            if ramp_from is None:
                ramp_from = now + PLATEAU_AFTER_FIRST_COMMAND_S
            if c.kind == ipc.HOLD:
                if result["limit_passed"]:
                    if hold_at is None:
                        hold_at = now
                    result["hold_after_limit"] = True
                else:
                    result["holds_before_limit"] += 1
        for t in ipc.receive_all(ticks, ipc.EngineTick):
            if t.version != ipc.PROTOCOL_VERSION:
                continue
            result["engine_ticks"] += 1
            if result["limit_passed"]:
                result["ticks_after_limit"] += 1
            if t.finished:
                result["engine_finished"] = True

    try:
        while True:
            now = time.monotonic()
            take_messages(now)
            if hold_at is not None and (result["engine_finished"] or now - hold_at > LINGER_S):
                return finish()
            if now > deadline:
                return finish(
                    f"no HOLD command came after the force passed {args.limit_n} N within {args.seconds} s "
                    f"(limit passed: {result['limit_passed']}, commands: {counts})"
                )
            if now >= next_send:
                if ramp_from is not None and now >= ramp_from:
                    force_mn = min(PLATEAU_MN + RAMP_STEP_MN * ramp_k, TOP_MN)
                    ramp_k += 1
                force_n = force_mn / 1000.0
                seq += 1
                stamp = time.monotonic()
                wrench_pub.send_copy(
                    ipc.WrenchMsg(
                        version=ipc.PROTOCOL_VERSION,
                        seq=seq,
                        stamp_s=stamp,
                        force_n=(0.0, 0.0, -force_n),
                        torque_nm=(0.0, 0.0, 0.0),
                    )
                )
                result["wrench_sent"] += 1
                result["max_force_n"] = max(result["max_force_n"], force_n)
                if last_sent is not None:
                    gap = stamp - last_sent
                    result["max_gap_ms"] = max(result["max_gap_ms"], gap * 1e3)
                    for ms in result["gaps_over_ms"]:
                        if gap * 1e3 > int(ms):
                            result["gaps_over_ms"][ms] += 1
                    if gap > args.silent_after_s:
                        result["late_gaps"] += 1
                        print(f"force_driver: {gap * 1e3:.1f} ms between two readings at t = {stamp - start:.3f} s", file=sys.stderr)
                last_sent = stamp
                if force_n >= args.limit_n:
                    result["limit_passed"] = True
                    if len(result["forces_from_limit_n"]) < MAX_LISTED:
                        result["forces_from_limit_n"].append(force_n)
                next_send += PERIOD_S
                if now > next_send + 0.1:
                    next_send = now  # fell behind (suspended): do not race to catch up
            # Late subscribers (an engine that starts now) get the info and the newest reading.
            info_pub.update_connections()
            wrench_pub.update_connections()
            time.sleep(max(0.0, min(0.0005, next_send - time.monotonic())))
    except KeyboardInterrupt:
        return finish("interrupted")
    except Terminated:
        return finish("terminated")
    except Exception as e:
        return finish(f"{type(e).__name__}: {e}")


if __name__ == "__main__":
    sys.exit(main())
