"""Cost of the MAVLink link per application tick (µs): median, p99, peak memory.

One tick is what the follow application does each time round its loop: ``command_velocity``,
``command_gimbal`` and ``Vehicle.poll(now_s)`` — which parses the telemetry that arrived since
the last tick, updates the cache, and sends the heartbeat, setpoint, gimbal and camera messages
that are due. The vehicle is engaged (streaming setpoints at 20 Hz, gimbal v2 at 20 Hz) and
receives a realistic telemetry load, pre-encoded with pymavlink so that only the link's work is
timed: ATTITUDE 50 Hz, LOCAL_POSITION_NED 20 Hz, GLOBAL_POSITION_INT 10 Hz,
GIMBAL_DEVICE_ATTITUDE_STATUS 20 Hz, HEARTBEAT 1 Hz, EXTENDED_SYS_STATE 2 Hz.

Usage::

    python benchmarks/bench_link.py [--seconds 60] [--tick-hz 100] [--tlog] [--signing]
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from link.tlog import TlogWriter  # noqa: E402
from link.transport import memory_pair  # noqa: E402
from link.vehicle import FollowState, LinkConfig, SigningConfig, Vehicle, VelocityNed  # noqa: E402

KEY = bytes(range(32))
UNIX = 1.8e9


class _Sink:
    def __init__(self):
        self.buf = []

    def write(self, b):
        self.buf.append(bytes(b))


def telemetry_schedule(seconds: float, signing: bool) -> list[tuple[float, bytes]]:
    """(time, packet) of the autopilot's telemetry, pre-encoded."""
    sink = _Sink()
    ap = mav.MAVLink(sink, 1, 1)
    if signing:
        ap.signing.secret_key = KEY
        ap.signing.sign_outgoing = True
        ap.signing.timestamp = int((UNIX - 1420070400) * 1e5)
    rates = {"att": 50, "lpos": 20, "gpos": 10, "gimbal": 20, "hb": 1, "ess": 2}
    events = []
    for name, hz in rates.items():
        n = int(seconds * hz)
        events += [(i / hz, name) for i in range(n)]
    events.sort()
    out = []
    q = [math.cos(-0.25), 0.0, math.sin(-0.25), 0.0]
    for t, name in events:
        ms = int(t * 1000)
        if name == "att":
            ap.attitude_send(ms, 0.01, -0.02, 0.5 + 0.01 * t, 0.0, 0.0, 0.01)
        elif name == "lpos":
            ap.local_position_ned_send(ms, t, 0.0, -10.0, 1.0, 0.0, 0.0)
        elif name == "gpos":
            ap.global_position_int_send(ms, 473977420, 85455940, 498000, 10000, 100, 0, 0, 9000)
        elif name == "gimbal":
            ap.gimbal_device_attitude_status_send(0, 0, ms, 32, q, 0, 0, 0, 0)
        elif name == "hb":
            ap.heartbeat_send(2, 12, 129, 6 << 16, 4, 3)  # PX4, armed, OFFBOARD
        else:
            ap.extended_sys_state_send(0, 2)
        out.append((t, sink.buf.pop()))
    return out


def run(seconds: float, tick_hz: float, tlog: bool, signing: bool, trace: bool = False) -> dict:
    ours, theirs = memory_pair()
    config = LinkConfig(
        request_streams=False,
        signing=SigningConfig(KEY, UNIX) if signing else None,
    )
    tmp = tempfile.TemporaryDirectory()
    writer = TlogWriter(Path(tmp.name) / "bench.tlog") if tlog else None
    vehicle = Vehicle(ours, config, writer)
    schedule = telemetry_schedule(seconds + 2.0, signing)
    # connect and engage (the vehicle already reports OFFBOARD, so following starts at once)
    i = 0
    t = 0.0
    dt = 1.0 / tick_hz
    while t < 1.0:
        while i < len(schedule) and schedule[i][0] <= t:
            ours.inject(schedule[i][1])
            i += 1
        vehicle.poll(t)
        t += dt
    vehicle.request_follow_mode()
    assert vehicle.follow_state is FollowState.FOLLOWING, vehicle.follow_state
    theirs.receive()
    times_us = []
    if trace:  # tracemalloc slows Python down several-fold: never on in the timed run
        tracemalloc.start()
    n_ticks = int(seconds * tick_hz)
    for _ in range(n_ticks):
        while i < len(schedule) and schedule[i][0] <= t:
            ours.inject(schedule[i][1])
            i += 1
        t0 = time.perf_counter()
        vehicle.command_velocity(VelocityNed(1.0, 0.2, 0.0), 0.05, t)
        vehicle.command_gimbal(-0.5, 0.0, t)
        vehicle.poll(t)
        times_us.append((time.perf_counter() - t0) * 1e6)
        theirs.receive()  # discard what the link sent (not part of its cost)
        t += dt
    peak = 0
    if trace:
        _cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    if writer is not None:
        writer.close()
    tmp.cleanup()
    times_us.sort()
    return {
        "ticks": n_ticks,
        "median_us": statistics.median(times_us),
        "p99_us": times_us[int(0.99 * (len(times_us) - 1))],
        "max_us": times_us[-1],
        "cpu_per_s_ms": sum(times_us) / seconds / 1000.0,
        "setpoints": vehicle.stats.setpoints_sent,
        "messages_in": vehicle.stats.parser.messages,
        "traced_peak_kib": peak / 1024,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated flight time")
    ap.add_argument("--tick-hz", type=float, default=100.0, help="application ticks per second")
    ap.add_argument("--tlog", action="store_true", help="also write a tlog (flushed per packet)")
    ap.add_argument("--signing", action="store_true", help="MAVLink 2 signing on both sides")
    args = ap.parse_args(argv)
    r = run(args.seconds, args.tick_hz, args.tlog, args.signing)
    r["traced_peak_kib"] = run(min(args.seconds, 10.0), args.tick_hz, args.tlog, args.signing, trace=True)[
        "traced_peak_kib"
    ]
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"link tick ({args.tick_hz:g} Hz, tlog={'on' if args.tlog else 'off'}, "
        f"signing={'on' if args.signing else 'off'}): "
        f"median {r['median_us']:.1f} µs, p99 {r['p99_us']:.1f} µs, max {r['max_us']:.0f} µs "
        f"over {r['ticks']} ticks"
    )
    print(
        f"  link CPU {r['cpu_per_s_ms']:.1f} ms per second of flight; "
        f"{r['messages_in']} messages in, {r['setpoints']} setpoints out"
    )
    print(f"  peak memory: {r['traced_peak_kib']:.0f} KiB allocated by a 10 s run (tracemalloc), process RSS {rss_mib:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
