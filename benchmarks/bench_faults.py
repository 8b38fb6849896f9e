"""The fault suite, both autopilot personalities, one markdown table.

Default (the fault scenario library, ``follow.faults``): every scenario's full version with
the whole application in lock-step (renderer, KAOT, geometry, estimator, control, state
machine, MAVLink link) against the fake PX4 and ArduPilot, through
``follow.faults.run_fault_scenario`` — the same runner as ``follow sim --fault NAME``. One
row per scenario and personality: what was injected, the outcome per criterion, the safety
figures checked on every tick (max commanded horizontal speed, climb, descent, yaw rate,
height and distance from home, each against its limit), setpoints after a declared release
(sent by the link / received by the autopilot) and after the pilot's switch, the reaction
times (coast, hold, lost, link lost, override) against their bounds, the re-acquisition time,
the longest gap of the set point stream the link sent, crashes. Then the tick cost (median,
p99) and peak memory.

Usage::

    python benchmarks/bench_faults.py [--short] [--only a,b] [--personality px4,ardupilot]
                                      [--size 640x480] [--seed 0] [--json out.json]

``--link``: the older link-only suite below (no application; the link and the fake
autopilot with more kinds of packet faults), as its own table.

Link-only suite (``--link``)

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


def link_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="the link-only fault suite")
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


# ---------------------------------------------------------------------------------------------
# the application-level suite (default)
# ---------------------------------------------------------------------------------------------


def _v(x, fmt="{:.2f}"):
    return "–" if x is None else fmt.format(x)


def app_row(run, config) -> dict:
    """One table row (a dict of column → text) and the raw figures of a fault run."""
    out, f = run.outcome, run.outcome.figures
    lim = config.limits
    failed = [k for k, ok in out.criteria.items() if not ok]
    outcome = "crash" if run.error else ("pass" if out.passed else "FAIL: " + ", ".join(failed or ["?"]))
    crit = " ".join(f"{k}{'✓' if ok else '✗'}" for k, ok in out.criteria.items())
    react = []
    for key in ("coast", "hold", "lost", "link_lost", "stale_telemetry"):
        if f.get(f"{key}_after_s") is not None or f.get(f"{key}_limit_s") is not None:
            react.append(f"{key.replace('_', ' ')} {_v(f.get(key + '_after_s'))}/{_v(f.get(key + '_limit_s'))}")
    if "override_after_s" in f:
        react.append(f"override {_v(f.get('override_after_s'))}/{0.2 + 2 / 30:.2f}")
    yaw = f.get("max_yaw_rate_rads")
    return {
        "scenario": run.scenario.name,
        "injected": run.scenario.injects,
        "autopilot": run.personality,
        "outcome": outcome,
        "criteria": crit,
        "speed m/s": f"{_v(f.get('max_speed_mps'))}/{lim.max_horizontal_speed_mps:g}",
        "climb m/s": f"{_v(f.get('max_climb_mps'))}/{lim.max_climb_rate_mps:g}",
        "descent m/s": f"{_v(f.get('max_descent_mps'))}/{lim.max_descent_rate_mps:g}",
        "yaw °/s": f"{_v(None if yaw is None else math.degrees(yaw), '{:.1f}')}/"
                   f"{math.degrees(lim.max_yaw_rate_rads):g}",
        "height m": f"{_v(f.get('max_height_m'), '{:.1f}')}/{lim.max_height_m:g}",
        "home m": f"{_v(f.get('max_radius_m'), '{:.1f}')}/{lim.max_radius_m:g}",
        "sp after release (sent/recv)": f"{f.get('setpoints_sent_after_release', '–')}/"
                                        f"{f.get('setpoints_received_after_release', '–')}",
        "sp after pilot switch": str(f.get("setpoints_after_pilot_switch", "–")),
        "reaction s / bound": "; ".join(react) or "–",
        "re-acq s": _v(f.get("recovery_s")),
        "longest sp gap ms": _v(None if f.get("longest_setpoint_gap_s") is None
                                else 1e3 * f["longest_setpoint_gap_s"], "{:.0f}"),
        "crash": "1" if run.error else "0",
    }


def markdown_table(rows: list[dict]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(r[c]).replace("|", "/") for c in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if "--link" in argv:
        return link_main([a for a in argv if a != "--link"])
    import json

    from follow.config import FollowConfig
    from follow.faults import fault_scenario, fault_scenario_names, run_fault_scenario

    ap = argparse.ArgumentParser(description="the fault suite (application level), one table")
    ap.add_argument("--short", action="store_true", help="the short versions (as in CI)")
    ap.add_argument("--only", default="", help="comma-separated scenario names")
    ap.add_argument("--personality", default="px4,ardupilot")
    ap.add_argument("--size", default="640x480", help="camera WxH (default 640x480)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the injections")
    ap.add_argument("--tracker", default="kaot")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write every figure as JSON")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    names = [n for n in fault_scenario_names() if not args.only or n in args.only.split(",")]
    small = {} if (w, h) != (320, 240) else {"ground_size_m": 80.0, "ground_m_per_px": 0.1}
    rows, raw, ticks = [], [], []
    wall0 = time.perf_counter()
    for name in names:
        for personality in args.personality.split(","):
            t = time.perf_counter()
            config = fault_scenario(name).configured(FollowConfig(), args.short)
            run = run_fault_scenario(name, personality, short=args.short, seed=args.seed,
                                     tracker=args.tracker, width_px=w, height_px=h, **small)
            rows.append(app_row(run, config))
            if run.sim is not None:
                ticks += [r.timings_ms.get("total") for r in run.sim.records
                          if r.timings_ms.get("total") is not None]
            raw.append({"scenario": name, "personality": personality, "passed": run.outcome.passed,
                        "criteria": run.outcome.criteria, "failures": run.outcome.failures,
                        "figures": run.outcome.figures, "error": run.error,
                        "wall_s": round(time.perf_counter() - t, 1)})
            print(f"  {name} / {personality}: {rows[-1]['outcome']} ({time.perf_counter() - t:.0f} s)",
                  file=sys.stderr, flush=True)
    print(f"Fault suite, {'short' if args.short else 'full'} versions, {w}×{h}, tracker "
          f"{args.tracker}, seed {args.seed} (limits: the default configuration)\n")
    print(markdown_table(rows))
    ticks.sort()
    if ticks:
        p99 = ticks[min(len(ticks) - 1, int(0.99 * len(ticks)))]
        print(f"\napplication tick, {len(ticks)} ticks: median {statistics.median(ticks):.1f} ms, "
              f"p99 {p99:.1f} ms")
    crashes = sum(r["crash"] == "1" for r in rows)
    failed = sum(not r["passed"] for r in raw)
    after = sum(int(r["sp after release (sent/recv)"].split("/")[0] or 0) for r in rows
                if r["sp after release (sent/recv)"][0].isdigit())
    print(f"runs {len(rows)}, failed {failed}, crashes {crashes}, setpoints sent after a release "
          f"{after}; wall {time.perf_counter() - wall0:.0f} s; peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    if args.json:
        from follow.recording import json_safe

        Path(args.json).write_text(json.dumps(json_safe(raw), indent=1), encoding="utf-8")
    return 1 if crashes or failed else 0


if __name__ == "__main__":
    sys.exit(main())
