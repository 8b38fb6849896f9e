"""Closed-loop benchmark: every scenario × both autopilot personalities × trackers, in the
lock-step simulator, with the issue's metrics and the speed factor against real time.

    python benchmarks/bench_closed_loop.py                       # everything, full length
    python benchmarks/bench_closed_loop.py --scenarios walk,occlusion --trackers kaot \
        --duration 30 --jobs 2
    python benchmarks/bench_closed_loop.py --override 15          # override at 15 s (default 12)
    python benchmarks/bench_closed_loop.py --json a.json          # also keep the rows
    /tmp/venv-contrib/bin/python benchmarks/bench_closed_loop.py --trackers csrt --json b.json
    python benchmarks/bench_closed_loop.py --merge a.json b.json  # one markdown table of both

By default every scenario runs its full length, and a ``walk`` run per personality and
tracker has a pilot override at 12 s (``--override -1``: none). After the per-run lines it
prints a markdown table (paste-ready for the README / the issue) with the issue's criteria
marked: **bold** = not met.

Each run is a fresh process (spawned), so its peak RSS is its own. Columns:

  in_img%   target inside the image, % of the time it is not occluded    (done: >= 99)
  dist%     after 5 s, distance within ±2 m of the set distance, % time  (done: >= 95)
  ctr%      median image-centre error, % of the image width              (done: <= 10)
  viol      commands/setpoints beyond a limit                            (done: 0)
  reacq     re-acquisitions after a hold / coast recoveries (COAST -> FOLLOW)
  ovr       setpoints + gimbal/command packets after a pilot override    (done: 0)
  x_rt      simulated seconds per wall second of the frame loop          (done: >= 3 at 640x480)
  tick      FollowApp.step median / p99 (ms)
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _one(job: dict) -> dict:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)
    from follow.config import load_config
    from follow.lockstep import LockstepSim, SimOptions
    from follow.recording import scenario_metrics

    t0 = time.perf_counter()
    opts = SimOptions(scenario=job["scenario"], autopilot=job["autopilot"], tracker=job["tracker"],
                      duration_s=job["duration"], width_px=job["w"], height_px=job["h"],
                      pilot_override_at_s=job["override"],
                      **({} if job.get("pipeline") is None else {"pipeline": job["pipeline"]}))
    config = load_config(job["config"])
    try:
        sim = LockstepSim(opts, config)
        run = sim.run()
        sim.close()
    except Exception as exc:  # noqa: BLE001 - a failed run is a row of the table, not a crash
        return {**job, "error": f"{type(exc).__name__}: {exc}"}
    m = scenario_metrics(run.records, run.truth, config, opts.width_px, opts.height_px,
                         setpoints=run.setpoint_samples, override_at_s=run.override_at_s,
                         setpoints_after_override=run.setpoints_after_override,
                         gimbal_after_override=run.gimbal_msgs_after_override)
    return {**job, "metrics": m, "speed": run.speed_factor, "wall_s": time.perf_counter() - t0,
            "sim_s": run.sim_time_s, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


#: The issue's criteria (issue 6, "Done means").
IN_IMAGE_MIN, DISTANCE_OK_MIN, CENTRE_ERR_MAX = 99.0, 95.0, 10.0


def _cell(v, ok: bool, f="{:.1f}") -> str:
    if v is None:
        return "-"
    text = f.format(v)
    return text if ok else f"**{text}**"


def markdown_table(rows: list[dict]) -> str:
    """The issue's table: one line per scenario × autopilot × tracker (override runs last),
    criteria not met in bold. ``rows``: what :func:`_one` returned (or read back from --json)."""
    head = ("| scenario | autopilot | tracker | sim s | in image % [≥ 99] | ±2 m % [≥ 95] | "
            "centre err % width [≤ 10] | limit violations [0] | re-acquired (hold / coast) | "
            "commands after override [0] | × real time |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    from sim.scenarios import scenario_names

    sc = {n: i for i, n in enumerate(scenario_names())}
    order = {"kaot": 0, "bacf": 1, "csrt": 2}
    rows = sorted(rows, key=lambda r: (r.get("override") is not None, sc.get(r["scenario"], 99),
                                       r["autopilot"] != "px4", order.get(r["tracker"], 9)))
    for r in rows:
        name = r["scenario"] + (f" + pilot override at {r['override']:g} s" if r.get("override") is not None else "")
        if "error" in r:
            out.append(f"| {name} | {r['autopilot']} | {r['tracker']} | error: {r['error']} |"
                       + " |" * 7)
            continue
        m = r["metrics"]
        lv = m["limit_violations"]["total"]
        if r["scenario"] == "occlusion" or m["reacquisitions"] or m["coast_recoveries"]:
            reacq = f"{m['reacquisitions']} / {m['coast_recoveries']}"
            if r["scenario"] == "occlusion":
                # re-acquired = lost (coast/hold), followed again, and the person (not an
                # occluder the tracker stayed on) kept in view: the state machine alone
                # cannot tell a tracker that slid onto the occluder from the target
                lost = m["reacquisitions"] + m["coast_recoveries"] > 0
                got = lost and m["final_state"] == "follow" and (m["in_image_pct"] or 0) >= IN_IMAGE_MIN
                why = "" if got else (", loss never detected" if not lost else
                                      f", ends {m['final_state']}, target in view "
                                      f"{m['in_image_pct']:.0f} %")
                reacq = f"yes ({reacq})" if got else f"**no** ({reacq}{why})"
        else:
            reacq = "0 / 0"
        ovr = "-"
        if r.get("override") is not None:
            c = m["commands_after_override"]
            n = c["setpoints_sent"] + c["gimbal_or_command_packets"]
            ovr = _cell(n, n == 0, "{:d}")
        if r.get("override") is not None:
            # after the override the vehicle is the pilot's: framing and distance are not ours
            img = dist = ctr = "-"
        else:
            img = _cell(m["in_image_pct"], (m["in_image_pct"] or 0) >= IN_IMAGE_MIN)
            dist = _cell(m["distance_ok_pct"], (m["distance_ok_pct"] or 0) >= DISTANCE_OK_MIN)
            ctr = _cell(m["centre_err_median_pct"], (m["centre_err_median_pct"] or 99) <= CENTRE_ERR_MAX)
        out.append(
            f"| {name} | {r['autopilot']} | {r['tracker']} | {r['sim_s']:.0f} | {img} | {dist} | "
            f"{ctr} | {_cell(lv, lv == 0, '{:d}')} | {reacq} | {ovr} | {r['speed']:.2f} |")
    return "\n".join(out)


def _fmt(v, f="{:.1f}"):
    return "-" if v is None else f.format(v)


def main(argv=None) -> int:
    from sim.scenarios import scenario_names

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default=",".join(scenario_names()))
    p.add_argument("--autopilots", default="px4,ardupilot")
    import cv2

    default_trackers = ["kaot", "bacf"] + (["csrt"] if hasattr(cv2, "TrackerCSRT") else [])
    p.add_argument("--trackers", default=",".join(default_trackers))
    p.add_argument("--duration", type=float, default=0.0,
                   help="simulated seconds per run (0: each scenario's full length)")
    p.add_argument("--size", default="640x480")
    p.add_argument("--override", type=float, default=12.0, metavar="S",
                   help="also a walk run per personality/tracker with a pilot override at S "
                        "seconds (negative: none; default 12)")
    p.add_argument("--json", default=None, metavar="FILE", help="write the rows to FILE")
    p.add_argument("--merge", nargs="+", default=None, metavar="FILE",
                   help="print the markdown table of rows written by --json runs, run nothing")
    p.add_argument("--config", default=None)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=None,
                   help="pipelined / serial lock-step (default: SimOptions' default)")
    args = p.parse_args(argv)
    if args.merge:
        rows = []
        for f in args.merge:
            rows.extend(json.loads(Path(f).read_text()))
        print(markdown_table(rows))
        return 0
    if args.override is not None and args.override < 0:
        args.override = None
    w, h = (int(v) for v in args.size.split("x"))
    jobs = []
    for sc in args.scenarios.split(","):
        for ap in args.autopilots.split(","):
            for tr in args.trackers.split(","):
                jobs.append(dict(scenario=sc, autopilot=ap, tracker=tr, duration=args.duration or None,
                                 w=w, h=h, override=None, config=args.config, pipeline=args.pipeline))
    if args.override is not None:
        for ap in args.autopilots.split(","):
            for tr in args.trackers.split(","):
                jobs.append(dict(scenario="walk", autopilot=ap, tracker=tr,
                                 duration=max(args.duration or 0.0, args.override + 5.0), w=w, h=h,
                                 override=args.override, config=args.config, pipeline=args.pipeline))
    print(f"# {len(jobs)} runs at {w}x{h}, 30 fps, jobs={args.jobs}, pipeline {args.pipeline}, "
          f"load {os.getloadavg()[0]:.1f}",
          flush=True)
    head = (f"{'scenario':12s} {'ap':9s} {'tracker':7s} {'sim_s':>6s} {'in_img%':>7s} {'dist%':>6s} "
            f"{'ctr%':>5s} {'viol':>4s} {'reacq':>6s} {'ovr':>4s} {'x_rt':>5s} {'tick ms':>11s} "
            f"{'RSS MB':>6s}  final")
    print(head)
    ctx = multiprocessing.get_context("spawn")
    rows = []
    with cf.ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx, max_tasks_per_child=1) as ex:
        for res in ex.map(_one, jobs):
            rows.append(res)
            if args.json:  # after every run: an interrupted table keeps what it measured
                Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
            name = res["scenario"] + ("+ovr" if res["override"] is not None else "")
            if "error" in res:
                print(f"{name:12s} {res['autopilot']:9s} {res['tracker']:7s} ERROR {res['error']}",
                      flush=True)
                continue
            m = res["metrics"]
            ovr = None
            if res["override"] is not None:
                c = m["commands_after_override"]
                ovr = c["setpoints_sent"] + c["gimbal_or_command_packets"]
            print(f"{name:12s} {res['autopilot']:9s} {res['tracker']:7s} {res['sim_s']:6.0f} "
                  f"{_fmt(m['in_image_pct']):>7s} {_fmt(m['distance_ok_pct']):>6s} "
                  f"{_fmt(m['centre_err_median_pct']):>5s} {m['limit_violations']['total']:4d} "
                  f"{m['reacquisitions']:>3d}/{m['coast_recoveries']:<2d} {_fmt(ovr, '{:d}'):>4s} "
                  f"{res['speed']:5.2f} {_fmt(m['tick_ms_median']):>5s}/{_fmt(m['tick_ms_p99']):<5s} "
                  f"{res['rss_mb']:6.0f}  {m['final_state']}", flush=True)
    ok = [r for r in rows if "error" not in r]
    print()
    print(markdown_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    if ok:
        import numpy as np

        sp = np.array([r["speed"] for r in ok])
        print(f"# speed factor vs real time: median {np.median(sp):.2f}x, min {sp.min():.2f}x, "
              f"max {sp.max():.2f}x; peak RSS max {max(r['rss_mb'] for r in ok):.0f} MB")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
