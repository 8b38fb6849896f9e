"""Cost of the fake autopilot: µs per step and per message handled (median, p99, peak memory).

Scenario: the PX4 (or ArduPilot) personality flying in its follow mode, as in a closed-loop
simulation: the client streams SET_POSITION_TARGET_LOCAL_NED and GIMBAL_MANAGER_SET_PITCHYAW at
20 Hz (pre-encoded with pymavlink, so only the autopilot's work is timed) and the autopilot
sends its default telemetry (ATTITUDE 20 Hz, positions 10 Hz, gimbal 10 Hz, ...).

Timed separately:

* ``step``: one ``FakeAutopilot.step(now_s)`` advancing ``--step-ms`` of simulated time
  (physics in 10 ms sub-steps + the telemetry that falls due, encoded);
* ``vehicle.step``: the pure multicopter step function alone (one 10 ms physics step);
* ``receive``: handling one incoming message, per type (setpoint, gimbal stream, command with
  its ACK).

Usage::

    python benchmarks/bench_autopilot.py [--seconds 60] [--personality px4] [--step-ms 20]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sim.autopilot import FakeAutopilot  # noqa: E402
from sim.vehicle import MulticopterCommand, MulticopterParams, MulticopterState, step  # noqa: E402


def _stats(name: str, samples_ns: list[int]) -> str:
    us = sorted(s / 1000.0 for s in samples_ns)
    p99 = us[min(len(us) - 1, int(0.99 * len(us)))]
    return (f"{name:<34} n={len(us):>7}  median {statistics.median(us):8.1f} µs  "
            f"p99 {p99:8.1f} µs  max {us[-1]:8.1f} µs")


def _packets(personality: str) -> dict[str, bytes]:
    client = mav.MAVLink(None, 1, 191)
    setpoint = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 1479, 0, 0, 0, 2.0, 0.5, 0.0, 0, 0, 0, 0, 0.1)
    gimbal = mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, 0, 0, -0.4, float("nan"),
                                                             float("nan"), float("nan"))
    command = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    return {"SET_POSITION_TARGET_LOCAL_NED": setpoint.pack(client),
            "GIMBAL_MANAGER_SET_PITCHYAW": gimbal.pack(client),
            "COMMAND_LONG (+ACK +HOME_POSITION)": command.pack(client)}


def _prepare(personality: str) -> tuple[FakeAutopilot, float]:
    """An autopilot hovering at 10 m in its follow mode, with gimbal control taken."""
    ap = FakeAutopilot(personality)
    client = mav.MAVLink(None, 1, 191)
    t = 0.0

    def cmd(command: int, *p: float) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        ap.receive(mav.MAVLink_command_long_message(1, 1, command, 0, *p).pack(client), t)

    if personality == "px4":
        cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        cmd(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), ap.home_amsl_m + 10)
    else:
        cmd(mav.MAV_CMD_DO_SET_MODE, 1, 4)
        cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        cmd(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    cmd(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
    packets = _packets(personality)
    for _ in range(500):
        t += 0.02
        ap.receive(packets["SET_POSITION_TARGET_LOCAL_NED"], t)
        ap.step(t)
    if personality == "px4":
        cmd(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    ap.take_outgoing()
    return ap, t


def _peak_traced_bytes(personality: str) -> int:
    """Peak Python allocation of 10 simulated seconds (tracemalloc slows everything down, so
    it is not running while the times above are taken)."""
    tracemalloc.start()
    ap, t = _prepare(personality)
    packets = _packets(personality)
    for _ in range(500):
        t += 0.02
        ap.receive(packets["SET_POSITION_TARGET_LOCAL_NED"], t)
        ap.step(t)
        ap.take_outgoing()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--personality", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--step-ms", type=float, default=20.0, help="simulated time per step")
    args = parser.parse_args(argv)

    ap, t = _prepare(args.personality)
    assert ap.mode.name in ("OFFBOARD", "GUIDED"), ap.mode.name
    packets = _packets(args.personality)
    dt = args.step_ms / 1000.0
    n = int(args.seconds / dt)
    every = max(1, int(round(0.05 / dt)))                    # client streams at 20 Hz
    step_ns: list[int] = []
    recv_ns: dict[str, list[int]] = {k: [] for k in packets}
    sent = 0
    wall0 = time.perf_counter()
    for i in range(n):
        t += dt
        if i % every == 0:
            for name in ("SET_POSITION_TARGET_LOCAL_NED", "GIMBAL_MANAGER_SET_PITCHYAW"):
                t0 = time.perf_counter_ns()
                ap.receive(packets[name], t)
                recv_ns[name].append(time.perf_counter_ns() - t0)
        if i % 50 == 0:
            t0 = time.perf_counter_ns()
            ap.receive(packets["COMMAND_LONG (+ACK +HOME_POSITION)"], t)
            recv_ns["COMMAND_LONG (+ACK +HOME_POSITION)"].append(time.perf_counter_ns() - t0)
        t0 = time.perf_counter_ns()
        ap.step(t)
        step_ns.append(time.perf_counter_ns() - t0)
        sent += len(ap.take_outgoing())
    wall = time.perf_counter() - wall0
    assert ap.mode.name in ("OFFBOARD", "GUIDED"), f"left the follow mode: {ap.mode.name}"

    params = MulticopterParams()
    state = MulticopterState.hovering([0.0, 0.0, -10.0])
    command = MulticopterCommand.velocity([2.0, 0.5, 0.0], 0.1)
    vehicle_ns = []
    for _ in range(20000):
        t0 = time.perf_counter_ns()
        state = step(state, command, params, 0.01)
        vehicle_ns.append(time.perf_counter_ns() - t0)

    print(f"fake autopilot ({args.personality}), {args.seconds:.0f} simulated s in "
          f"{args.step_ms:.0f} ms steps; {sent} packets sent ({sent / args.seconds:.0f}/s)")
    print(_stats(f"step ({args.step_ms:.0f} ms simulated)", step_ns))
    print(_stats("vehicle.step (10 ms physics)", vehicle_ns))
    for name, samples in recv_ns.items():
        print(_stats(f"receive {name}", samples))
    print(f"real-time factor: {args.seconds / wall:.0f}x (simulated s per wall s, incl. receive)")
    peak = _peak_traced_bytes(args.personality)
    print(f"peak traced memory (separate 10 s run) {peak / 1e6:.2f} MB; peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
