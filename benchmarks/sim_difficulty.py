"""How hard the simulator's scenarios are for a tracker: precision per scenario.

Renders each scenario from the chase camera, runs a tracker initialised on the first frame's
ground-truth box, and prints precision at 20 px (centre error) over the frames where the
target is at least partly visible, with the median centre error and the tracker's speed.

    python benchmarks/sim_difficulty.py [--tracker mil] [--scenarios walk,occlusion,crossing]
        [--fps 10] [--duration-s 45] [--size 640x480]

``--tracker mil`` uses OpenCV's TrackerMIL directly; any other name goes to the project's
``tracker.create(name)`` (KAOT, BACF, … where built).
"""

from __future__ import annotations

import argparse
import pathlib
import resource
import sys
import time

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from sim.camera import PinholeCamera  # noqa: E402
from sim.scenarios import make_scenario  # noqa: E402
from sim.sequence import iter_frames  # noqa: E402


class _OpenCvMil:
    def __init__(self):
        self._t = cv2.TrackerMIL.create()

    def init(self, frame, box):
        self._t.init(frame, tuple(int(round(v)) for v in box))

    def update(self, frame):
        ok, b = self._t.update(frame)
        return tuple(float(v) for v in b)


class _Project:
    def __init__(self, name):
        import tracker
        from tracker.base import Box

        self._Box = Box
        self._t = tracker.create(name)

    def init(self, frame, box):
        self._t.init(frame, self._Box(*box))

    def update(self, frame):
        b = self._t.update(frame).box
        return (b.x, b.y, b.w, b.h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracker", default="mil")
    ap.add_argument("--scenarios", default="walk,occlusion,crossing")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--duration-s", type=float, default=45.0)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    w, h = (int(v) for v in args.size.split("x"))
    cam = PinholeCamera.from_fov_deg(w, h, 80.0)
    for name in args.scenarios.split(","):
        sc = make_scenario(name, seed=args.seed)
        trk = _OpenCvMil() if args.tracker == "mil" else _Project(args.tracker)
        errs, times = [], []
        for k, fr in enumerate(iter_frames(sc, cam, args.fps, min(args.duration_s, sc.duration_s))):
            gt = fr.truth.target
            if k == 0:
                trk.init(fr.image, tuple(gt.box))
                continue
            t0 = time.perf_counter()
            b = trk.update(fr.image)
            times.append(time.perf_counter() - t0)
            if gt is None or gt.box is None or gt.visible_fraction <= 0:
                continue
            c = np.array([b[0] + b[2] / 2, b[1] + b[3] / 2])
            g = np.array([gt.box.x + gt.box.w / 2, gt.box.y + gt.box.h / 2])
            errs.append(float(np.hypot(*(c - g))))
        e = np.array(errs)
        ms = np.array(times) * 1e3
        print(f"{name:12s} {args.tracker}: precision@20px {np.mean(e <= 20):.3f}  median error "
              f"{np.median(e):.1f} px  ({len(e)} frames with the target visible)  update median "
              f"{np.median(ms):.1f} ms p99 {np.percentile(ms, 99):.1f} ms  peak RSS "
              f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
