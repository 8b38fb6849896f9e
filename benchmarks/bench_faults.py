"""The link-level fault scenarios, both autopilot personalities, one table.

Each run: the link (``link.vehicle.Vehicle``) and the fake autopilot (``sim.autopilot``) in
lock-step over an in-memory pair with ``link.faults.FaultyTransport`` on the vehicle's end
(``sim.faults.LinkRig``); take off, engage the follow mode, command 1 m/s at 30 frames/s for
``--seconds``, with one fault:

=================  ===========================================================================
none               no fault (the baseline)
loss-20            20 % of the packets lost, both ways, from the start
reorder-20         20 % held back 60 ms (overtaken by later packets)
reorder-300ms      50 % of what the vehicle's end receives held back 300 ms (two radio paths)
duplicate-20       20 % delivered twice
corrupt-20         20 % with 1–3 bytes changed or cut short
jitter-30ms        20 ms latency + 0–30 ms jitter
link-loss-2s       the link cut 2 s (5 s after engaging), then restored
link-cut           the link cut 5 s (longer than the 3 s heartbeat timeout), then restored
telemetry-dropout  ATTITUDE blocked 2 s, everything else flows
pilot-override     the pilot flips to POSCTL/LOITER at a random moment 1–8 s after engaging
pilot-sticks       the pilot moves the sticks then (PX4 default COM_RC_OVERRIDE=1: not in OFFBOARD;
                   ArduPilot: sticks never change the mode) — the vehicle keeps following
pilot-sticks-rc3   the same with PX4 COM_RC_OVERRIDE=3 (sticks also leave OFFBOARD)
=================  ===========================================================================

Columns: outcome (the link's state at the end, and when/why it released), commands ACKed /
timed out, longest gap of the setpoint stream as sent by the link and as received by the
autopilot (cut windows excluded), commanding messages the link sent after it released,
setpoints the autopilot received after the release, follow-mode requests after the release
(a re-take), the autopilot's last mode, exceptions (crashes). Then the tick cost (median,
p99) and peak memory.

Usage::

    python benchmarks/bench_faults.py [--seconds 20] [--seeds 2] [--personality px4,ardupilot]
"""

from __future__ import annotations

import argparse
import math
import random
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from link.faults import LinkFaultParams, MessageBlock  # noqa: E402
from link.vehicle import FollowState, VelocityNed  # noqa: E402
from sim.faults import LinkRig  # noqa: E402

PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}


def scenarios(seed: int) -> dict[str, tuple[str, LinkFaultParams | None, LinkFaultParams | None]]:
    """name → (injection text, faults from the start, faults armed after engaging)."""
    return {
        "none": ("-", None, None),
        "loss-20": ("drop 20 % both ways", LinkFaultParams(drop_rate=0.2, seed=seed), None),
        "reorder-20": ("20 % held 60 ms", LinkFaultParams(reorder_rate=0.2, seed=seed), None),
        "reorder-300ms": ("50 % in held 300 ms", LinkFaultParams(reorder_rate=0.5, reorder_delay_s=0.3,
                                                                 direction="incoming", seed=seed + 10), None),
        "duplicate-20": ("20 % twice", LinkFaultParams(duplicate_rate=0.2, seed=seed), None),
        "corrupt-20": ("20 % corrupted", LinkFaultParams(corrupt_rate=0.2, seed=seed), None),
        "jitter-30ms": ("20 ms + 0-30 ms", LinkFaultParams(delay_s=0.02, jitter_s=0.03, seed=seed), None),
        "link-loss-2s": ("cut 2 s at +5 s", None, LinkFaultParams(cuts=((5.0, 7.0),))),
        "link-cut": ("cut 5 s at +5 s", None, LinkFaultParams(cuts=((5.0, 10.0),))),
        "telemetry-dropout": ("ATTITUDE off 2 s at +5 s", None,
                              LinkFaultParams(blocks=(MessageBlock((mav.MAVLINK_MSG_ID_ATTITUDE,), 5.0, 7.0),))),
        "pilot-override": ("RC switch at +1..8 s", None, None),
        "pilot-sticks": ("sticks at +1..8 s", None, None),
        "pilot-sticks-rc3": ("sticks, COM_RC_OVERRIDE=3", None, None),
    }


def run_one(personality: str, name: str, seed: int, seconds: float) -> dict:
    injection, start_faults, armed_faults = scenarios(seed)[name]
    rig = LinkRig(personality)
    if start_faults is not None:
        rig.inject(start_faults)
    tick_ms: list[float] = []
    wall0 = time.perf_counter()
    airborne = rig.take_off()
    engaged = airborne and rig.engage(VelocityNed(1.0, 0.0, 0.0))
    t_engaged = rig.t
    cuts: list[tuple[float, float]] = []
    switch_at = math.nan
    if engaged:
        if armed_faults is not None:
            rig.inject(armed_faults)
            cuts = list(rig.faulty.params.cuts)
        if name.startswith("pilot-"):
            switch_at = rig.t + random.Random(seed).uniform(1.0, 8.0)
            if name == "pilot-override":
                rig.autopilot.pilot.switch_mode(PILOT_MODE[personality], at_s=switch_at)
            else:
                if name == "pilot-sticks-rc3" and personality == "px4":
                    rig.autopilot.set_param("COM_RC_OVERRIDE", 3)  # sticks also leave OFFBOARD
                rig.autopilot.pilot.move_sticks(at_s=switch_at)
        handles = []
        end = rig.t + seconds
        next_cmd = rig.t + 1.0
        while rig.t < end - 1e-9:
            if rig.t >= next_cmd and (not handles or handles[-1].done) and rig.vehicle.autopilot:
                handles.append(rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0))
                next_cmd = rig.t + 1.0
            t0 = time.perf_counter()
            rig.step(catch=True)
            tick_ms.append((time.perf_counter() - t0) * 1e3)
        rig.run(2.0, catch=True)  # let the last command finish
    else:
        handles = []
    released = rig.first_event(FollowState.RELEASED) if engaged else None
    t_rel = released.t_s if released is not None else math.inf
    end_stream = min(t_rel, rig.t)
    latency = rig.faulty.params.max_latency_s
    if released is not None:
        after = f"{released.reason.value} at +{released.t_s - t_engaged:.2f} s"
        if name.startswith("pilot-"):
            after += f" ({(released.t_s - switch_at) * 1e3:.0f} ms after the pilot)"
        outcome = f"released: {after}"
    elif not engaged:
        outcome = "did not take off" if not airborne else f"not engaged ({rig.vehicle.engage_error})"
    else:
        outcome = rig.vehicle.follow_state.value
    row = dict(
        personality=personality, scenario=name, seed=seed, injection=injection, outcome=outcome,
        acked=sum(h.ok for h in handles), timeouts=sum(h.done and h.state.value == "timed_out" for h in handles),
        sent_gap_ms=1e3 * rig.longest_sent_gap_s(t_engaged, end_stream) if engaged else math.nan,
        recv_gap_ms=1e3 * rig.longest_received_gap_s(t_engaged, end_stream, exclude=cuts) if engaged else math.nan,
        cmds_after=rig.commands_sent_after(t_rel) if released is not None else 0,
        recv_after=sum(1 for t in rig.setpoints_received() if t > t_rel + latency + 1e-9),
        retakes=rig.mode_requests_sent_after(t_rel) if released is not None else 0,
        ap_mode=rig.autopilot.mode.name,
        crashes=len(rig.errors),
        wall_s=time.perf_counter() - wall0,
        tick_ms=tick_ms,
    )
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of following per run")
    ap.add_argument("--seeds", type=int, default=2, help="runs per scenario (seeds 0..N-1)")
    ap.add_argument("--personality", default="px4,ardupilot")
    ap.add_argument("--only", default="", help="comma-separated scenario names")
    args = ap.parse_args(argv)
    names = [n for n in scenarios(0) if not args.only or n in args.only.split(",")]
    rows = []
    for personality in args.personality.split(","):
        for name in names:
            for seed in range(args.seeds):
                rows.append(run_one(personality, name, seed, args.seconds))
    head = (f"{'autopilot':9s} {'scenario':17s} {'seed':>4s} {'injection':24s} {'outcome':62s} "
            f"{'ack/to':>6s} {'sent gap':>8s} {'recv gap':>8s} {'cmd>rel':>7s} {'sp>rel':>6s} "
            f"{'retake':>6s} {'AP mode':11s} {'crash':>5s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['personality']:9s} {r['scenario']:17s} {r['seed']:4d} {r['injection']:24s} "
              f"{r['outcome'][:62]:62s} {r['acked']:>2d}/{r['timeouts']:<3d} {r['sent_gap_ms']:6.0f}ms "
              f"{r['recv_gap_ms']:6.0f}ms {r['cmds_after']:7d} {r['recv_after']:6d} {r['retakes']:6d} "
              f"{r['ap_mode']:11s} {r['crashes']:5d}")
    ticks = sorted(t for r in rows for t in r["tick_ms"])
    if ticks:
        p99 = ticks[min(len(ticks) - 1, int(0.99 * len(ticks)))]
        print(f"\nlock-step tick (autopilot + link + faults), {len(ticks)} ticks: median "
              f"{statistics.median(ticks) * 1e3:.0f} µs, p99 {p99 * 1e3:.0f} µs")
    print(f"runs: {len(rows)}, wall {sum(r['wall_s'] for r in rows):.1f} s; peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    bad = [r for r in rows if r["crashes"] or r["cmds_after"] or r["recv_after"] or r["retakes"]]
    print(f"crashes {sum(r['crashes'] for r in rows)}, commands after release "
          f"{sum(r['cmds_after'] for r in rows)}, setpoints received after release "
          f"{sum(r['recv_after'] for r in rows)}, re-takes {sum(r['retakes'] for r in rows)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
