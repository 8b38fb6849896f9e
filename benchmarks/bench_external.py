"""Cost of one camera frame for an external autopilot (ms): median, p99, peak memory.

One frame is what ``python -m sim.external`` does per frame: take the observer's latest pose,
render the scenario from it (``sim.render``) and encode the JPEG it serves (``cv2.imencode``).
The fake autopilot runs in-process, lock-step, holding a hover 6 m up while the scenario's people
walk, so that only the camera's own work is timed. The frames per second it can sustain bound the
SITL speed-up it keeps up with: at a camera rate of F fps, a speed-up of N needs N·F frames per
wall second, else frames are skipped (and counted).

Usage::

    python benchmarks/bench_external.py [--frames 300] [--size 640x480] [--scenario walk]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from link.mavlink import MavEncoder, dialect  # noqa: E402
from sim.camera import PinholeCamera  # noqa: E402
from sim.external.camera import ExternalCamera, ExternalCameraParams  # noqa: E402
from sim.external.observer import TelemetryObserver  # noqa: E402
from sim.mjpeg import encode_jpeg  # noqa: E402
from sim.scenarios import make_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--scenario", default="walk")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    t_build = time.perf_counter()
    sc = make_scenario(args.scenario)
    build_s = time.perf_counter() - t_build
    obs = TelemetryObserver()
    enc = MavEncoder(1, 1)
    obs.receive(enc.encode(dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)), 0.0)
    obs.receive(enc.encode(dialect.MAVLink_home_position_message(
        473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0)), 0.0)
    cam = ExternalCamera(sc, PinholeCamera.from_fov_deg(w, h, 80.0), obs,
                         ExternalCameraParams(fps=30.0, start_height_m=0.0))
    render_ms, jpeg_ms = [], []
    for k in range(args.frames):
        t = k / 30.0
        ms = int(round(t * 1000))
        # hover 6 m up, following the scenario's heading, the gimbal at the start pitch
        obs.receive(enc.encode(dialect.MAVLink_local_position_ned_message(
            ms, 1.4 * t, 0.0, -6.0, 1.4, 0.0, 0.0)), t)
        obs.receive(enc.encode(dialect.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)), t)
        t0 = time.perf_counter()
        frame = cam.render_due(t)
        t1 = time.perf_counter()
        if frame is None:
            continue
        encode_jpeg(frame.image)
        t2 = time.perf_counter()
        render_ms.append(1000 * (t1 - t0))
        jpeg_ms.append(1000 * (t2 - t1))
    total = np.array(render_ms) + np.array(jpeg_ms)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"scenario {args.scenario}, {w}x{h}, {len(total)} frames (scenario built in {build_s:.1f} s)")
    for name, v in (("render+pose", np.array(render_ms)), ("jpeg", np.array(jpeg_ms)), ("frame", total)):
        print(f"  {name:12s} median {statistics.median(v):6.2f} ms   p99 {np.percentile(v, 99):6.2f} ms")
    fps = 1000.0 / float(np.mean(total))
    print(f"  sustainable  {fps:.0f} frames/s (mean) → keeps up with a {fps / 30.0:.1f}× speed-up at 30 fps")
    print(f"  peak RSS     {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
