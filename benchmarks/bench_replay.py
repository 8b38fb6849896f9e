"""Replay benchmark: the speed of `follow replay` against real time.

    python benchmarks/bench_replay.py RUN_DIR [--tracker bacf] [--repeat 3]
    python benchmarks/bench_replay.py --video v.mp4 --telemetry f.tlog --box x,y,w,h --time-offset 2

Replays (no output files written) and prints, per repeat, the speed factor (recorded seconds per
wall second of the replay loop) and the tick time (FollowApp.step, ms: median, p99), then the
median speed factor and the peak RSS of this process.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", nargs="?", default=None)
    ap.add_argument("--tracker", default=None)
    ap.add_argument("--video", default=None)
    ap.add_argument("--telemetry", default=None)
    ap.add_argument("--box", default=None)
    ap.add_argument("--time-offset", type=float, default=0.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)

    from follow.foreign_logs import load_foreign
    from follow.replay import ReplayOptions, load_run, replay

    box = tuple(float(v) for v in a.box.split(",")) if a.box else None
    if a.telemetry:
        run = load_foreign(a.video, a.telemetry, time_offset_s=a.time_offset)
    else:
        run = load_run(a.run_dir, a.video)
    factors = []
    for k in range(a.repeat):
        t0 = time.perf_counter()
        res = replay(run, ReplayOptions(tracker=a.tracker, box=box))
        total = time.perf_counter() - t0
        ms = np.array([r.timings_ms.get("total", np.nan) for r in res.records])
        factors.append(res.speed_factor)
        print(f"repeat {k}: {len(res.records)} ticks, {res.span_s:.2f} s recorded in {res.wall_s:.2f} s "
              f"(loop) / {total:.2f} s (with set-up): {res.speed_factor:.2f}x real time; tick median "
              f"{np.nanmedian(ms):.2f} ms, p99 {np.nanpercentile(ms, 99):.2f} ms")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"speed factor median {float(np.median(factors)):.2f}x, peak RSS {peak_mb:.0f} MB, "
          f"load average {' '.join(f'{v:.1f}' for v in __import__('os').getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
