"""How hard the simulator's scenarios are for a tracker: precision and success per scenario.

Renders each scenario from the chase camera, runs each tracker initialised on the first
frame's ground-truth box, and prints precision at 20 px (centre error) and the success AUC
(OTB overlap curve) over the frames where the target is at least partly visible, with the
median centre error and the tracker's speed. The frames are rendered once per scenario and
shared by the trackers.

    python benchmarks/sim_difficulty.py [--trackers kaot,bacf] [--scenarios walk,occlusion,crossing]
        [--fps 10] [--duration-s 45] [--size 640x480]

``mil`` uses OpenCV's TrackerMIL directly; any other name goes to the project's
``tracker.create(name)`` (KAOT, BACF, …). ``--scenarios all`` runs every registered scenario.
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
from sim.scenarios import SCENARIOS, make_scenario  # noqa: E402
from sim.sequence import iter_frames  # noqa: E402
from tracker.eval.metrics import center_errors, ious, precision_at, success_auc  # noqa: E402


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


def _make(name):
    return _OpenCvMil() if name == "mil" else _Project(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trackers", "--tracker", default="kaot,bacf")
    ap.add_argument("--scenarios", default="walk,occlusion,crossing")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--duration-s", type=float, default=45.0)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    w, h = (int(v) for v in args.size.split("x"))
    cam = PinholeCamera.from_fov_deg(w, h, 80.0)
    names = list(SCENARIOS) if args.scenarios == "all" else args.scenarios.split(",")
    trackers = args.trackers.split(",")
    table = []
    for name in names:
        sc = make_scenario(name, seed=args.seed)
        frames = list(iter_frames(sc, cam, args.fps, min(args.duration_s, sc.duration_s)))
        gt = np.array([tuple(fr.truth.target.box) if (fr.truth.target is not None
                                                      and fr.truth.target.box is not None
                                                      and fr.truth.target.visible_fraction > 0)
                       else (np.nan,) * 4 for fr in frames[1:]], dtype=float)
        vis = np.array([fr.truth.target.visible_fraction if fr.truth.target is not None else 0.0
                        for fr in frames[1:]])
        for tname in trackers:
            trk = _make(tname)
            trk.init(frames[0].image, tuple(frames[0].truth.target.box))
            pred, times = [], []
            for fr in frames[1:]:
                t0 = time.perf_counter()
                pred.append(trk.update(fr.image))
                times.append(time.perf_counter() - t0)
            pred = np.array(pred, dtype=float)
            err = center_errors(pred, gt)
            p20, auc = precision_at(err, 20.0), success_auc(ious(pred, gt))
            ms = np.array(times) * 1e3
            table.append((name, tname, p20, auc))
            print(f"{name:12s} {tname:6s}: precision@20px {p20:.3f}  AUC {auc:.3f}  median error "
                  f"{np.median(err):.1f} px  ({len(err)} frames with the target visible, "
                  f"{np.mean(vis < 0.5):.0%} under half visible)  update median "
                  f"{np.median(ms):.1f} ms p99 {np.percentile(ms, 99):.1f} ms  peak RSS "
                  f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB",
                  flush=True)
    print("\n| scenario | " + " | ".join(f"{t} P@20 | {t} AUC" for t in trackers) + " |")
    print("|---|" + "---|---|" * len(trackers))
    for name in names:
        row = {t: (p, a) for n, t, p, a in table if n == name}
        print(f"| `{name}` | " + " | ".join(f"{row[t][0]:.3f} | {row[t][1]:.3f}" for t in trackers)
              + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
