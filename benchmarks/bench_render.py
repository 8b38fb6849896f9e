"""Benchmark: frames per second of the simulator's renderer, one thread.

Renders a scenario from the scripted chase camera and times only ``Renderer.render``
(poses are computed beforehand). Prints median and p99 frame time, fps, and peak RSS for each
resolution. Budget (issue 4): ≥ 200 fps at 640×480 and ≥ 60 fps at 1280×720.

    python benchmarks/bench_render.py [--scenario walk] [--frames 300] [--jpeg 90] [--repeat 3]

On a shared machine the wall time mostly measures the other processes; the thread's CPU time
and, with ``--repeat N``, each frame's fastest of N passes are closer to what one free core
does.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import resource
import sys
import time

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from sim.camera import PinholeCamera  # noqa: E402
from sim.render import Renderer, RenderParams, angular_rate_between  # noqa: E402
from sim.scenarios import make_scenario  # noqa: E402
from sim.sequence import ChaseCamera, ChaseParams  # noqa: E402


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="walk")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fps", type=float, default=30.0, help="scenario frame rate (sets the poses)")
    ap.add_argument("--jpeg", type=int, default=None, help="also JPEG round trip at this quality")
    ap.add_argument("--hfov-deg", type=float, default=80.0)
    ap.add_argument("--repeat", type=int, default=1,
                    help="render every frame this many times; also print each frame's best pass")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    sc = make_scenario(args.scenario, seed=args.seed)
    print(f"scenario {args.scenario} (seed {args.seed}) built in {time.perf_counter() - t0:.2f} s; "
          f"{len(sc.world.people)} people, {len(sc.world.occluders)} occluders; "
          f"OpenCV {cv2.__version__}, threads {cv2.getNumThreads()}")
    chase = ChaseCamera(sc, ChaseParams(seed=args.seed))
    poses = [chase.step(k / args.fps) for k in range(args.frames)]
    rates = [np.zeros(3)] + [angular_rate_between(poses[k - 1][0], poses[k][0], 1.0 / args.fps)
                             for k in range(1, len(poses))]
    for w, h in ((640, 480), (1280, 720)):
        cam = PinholeCamera.from_fov_deg(w, h, args.hfov_deg)
        r = Renderer(cam, sc.world, RenderParams(jpeg_quality=args.jpeg))
        for k in range(5):  # warm-up
            r.render(poses[k][0], k / args.fps, rates[k], poses[k][1])
        times = np.zeros((args.repeat, len(poses)))
        cpu = np.zeros_like(times)
        for rep in range(args.repeat):
            for k, (pose, vel) in enumerate(poses):
                t, c = time.perf_counter(), time.thread_time()
                r.render(pose, k / args.fps, rates[k], vel)
                times[rep, k] = time.perf_counter() - t
                cpu[rep, k] = time.thread_time() - c
        ms = times[0] * 1e3
        cms = cpu[0] * 1e3
        med, p99 = float(np.median(ms)), float(np.percentile(ms, 99))
        print(f"{w}x{h}: wall median {med:.2f} ms  p99 {p99:.2f} ms  → {1000 / med:.0f} fps; "
              f"CPU median {np.median(cms):.2f} ms → {1000 / np.median(cms):.0f} fps  "
              f"(frames {len(ms)}, jpeg {args.jpeg})  peak RSS {_peak_rss_mb():.0f} MB")
        if args.repeat > 1:
            # each frame's fastest of the passes: what the frame costs when no other process
            # takes the core (or its cache) away — an estimate for a quiet machine
            bw, bc = times.min(axis=0) * 1e3, cpu.min(axis=0) * 1e3
            print(f"{w}x{h}: best of {args.repeat} per frame: wall median {np.median(bw):.2f} ms "
                  f"→ {1000 / np.median(bw):.0f} fps; CPU median {np.median(bc):.2f} ms → "
                  f"{1000 / np.median(bc):.0f} fps")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs: on a shared machine "
          "the CPU time shows what one free core would do")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
