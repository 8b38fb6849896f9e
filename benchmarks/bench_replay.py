"""Replay benchmark: the speed of `follow replay` against real time, stage by stage.

    python benchmarks/bench_replay.py RUN_DIR [--tracker bacf] [--repeat 3] [--modes threaded,serial]
    python benchmarks/bench_replay.py --video v.mp4 --telemetry f.tlog --box x,y,w,h --time-offset 2

Each repeat replays the run once per mode, the modes interleaved (A B A B …) so that a change
of machine load hits them alike. Modes: ``threaded`` (decoder and encoder on worker threads, the
default of `follow replay`), ``serial`` (the same work on one thread), each with the annotated
video (``+video``, written to a temporary folder) or without it. Then the outputs (status log,
comparison, plot) are written once.

Prints per mode: the speed factor (recorded seconds per wall second of the replay loop; median
and worst over the repeats), the application's tick time (median, p99), the milliseconds per
frame of each stage (median over the repeats; ``worker.*`` is the decoder and encoder threads'
busy time, which overlaps the rest when threaded), the outputs' seconds, the peak RSS of this
process and the load average.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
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
    ap.add_argument("--frames", default=None, metavar="A:B")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--modes", default="threaded+video,threaded",
                    help="comma-separated: threaded, serial, each optionally +video")
    a = ap.parse_args(argv)

    t_imp = time.perf_counter()
    from follow.commands.replay import parse_frames
    from follow.foreign_logs import load_foreign
    from follow.replay import ReplayOptions, compare, load_run, replay, write_outputs
    t_imp = time.perf_counter() - t_imp

    box = tuple(float(v) for v in a.box.split(",")) if a.box else None
    t0 = time.perf_counter()
    if a.telemetry:
        run = load_foreign(a.video, a.telemetry, time_offset_s=a.time_offset)
    else:
        run = load_run(a.run_dir, a.video)
    t_load = time.perf_counter() - t0
    opts = ReplayOptions(tracker=a.tracker, box=box, frames=parse_frames(a.frames) if a.frames else None)
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    for m in modes:
        if m.split("+")[0] not in ("threaded", "serial") or m.count("+") > 1 or ("+" in m and not m.endswith("+video")):
            ap.error(f"unknown mode {m!r}")
    per_mode: dict[str, dict] = {m: {"factor": [], "tick": [], "stages": []} for m in modes}
    last = None
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.repeat):
            for m in modes:
                video = Path(tmp) / f"{k}-{m}.mp4" if m.endswith("+video") else None
                res = replay(run, opts, annotated_video=video, threaded=m.startswith("threaded"))
                d = per_mode[m]
                d["factor"].append(res.speed_factor)
                d["tick"].extend(r.timings_ms.get("total", np.nan) for r in res.records if r.frame_index is not None)
                d["stages"].append(res.stage_ms_per_frame())
                if video is not None:
                    video.unlink(missing_ok=True)
                print(f"repeat {k} {m:<15}: {len(res.records)} ticks, {res.span_s:.2f} s recorded in "
                      f"{res.wall_s:.2f} s (+ set-up {res.timing['setup_s']:.2f} s): {res.speed_factor:.2f}x real time",
                      flush=True)
                last = res
        assert last is not None
        out = Path(tmp) / "out"
        cmp = None if run.foreign else compare([t.flight for t in last.ticks], last.records)
        summary = write_outputs(out, run, last, cmp, video=False, plots=True)
    h, w = _size(run)
    print(f"\n{w}x{h}, {sum(t.frame_index is not None for t in last.ticks)} frames, {last.span_s:.2f} s recorded; "
          f"imports {t_imp:.2f} s, loading the run {t_load:.2f} s, tracker {last.tracker}")
    for m in modes:
        d = per_mode[m]
        f = np.array(d["factor"])
        tick = np.array(d["tick"], dtype=float)
        keys = sorted({k for s in d["stages"] for k in s})
        stages = {k: float(np.median([s.get(k, 0.0) for s in d["stages"]])) for k in keys}
        print(f"{m:<15} speed {np.median(f):.2f}x real time (worst {f.min():.2f}x); app tick median "
              f"{np.nanmedian(tick):.2f} ms, p99 {np.nanpercentile(tick, 99):.2f} ms")
        print("   ms/frame: " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    print("outputs (s): " + ", ".join(f"{k} {v:.2f}" for k, v in summary["timing"]["outputs_s"].items()))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak RSS {peak_mb:.0f} MB, load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    return 0


def _size(run) -> tuple[int, int]:
    import cv2

    cap = cv2.VideoCapture(str(run.video_path))
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    finally:
        cap.release()


if __name__ == "__main__":
    raise SystemExit(main())
