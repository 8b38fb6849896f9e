"""Per-tick cost of the follow core (geometry, estimator, control, state machine, status line).

Run from the repository root: ``python benchmarks/bench_follow_core.py [--ticks N]``.
Prints median and 99th percentile per stage (µs), the import time of ``follow.estimator``
(filterpy) and the process's peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=3000)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    from follow.estimator import TargetEstimator, measurement_covariance

    import_s = time.perf_counter() - t0
    from follow.config import FollowConfig
    from follow.control import FollowController, VehicleState
    from follow.geometry import (
        Attitude,
        CameraIntrinsics,
        GimbalMount,
        camera_to_ned,
        locate_target,
    )
    from follow.state import Inputs, MachineState, Mode, transition
    from follow.status import StatusRecord
    from tracker.base import Box

    cfg = FollowConfig()
    intr = CameraIntrinsics.from_fov(1280, 720, cfg.camera.hfov_rad)
    est = TargetEstimator(cfg.estimator)
    ctl = FollowController(cfg.control, cfg.limits, cfg.camera)
    machine = MachineState(Mode.FOLLOW, 0.0)
    rng = np.random.default_rng(0)
    stages = {k: [] for k in ("geometry", "estimator", "control", "state", "status", "total")}
    dt = 1.0 / 30.0
    for k in range(args.ticks):
        t = k * dt
        box = Box.from_center(640 + rng.normal(0, 3), 400 + rng.normal(0, 3), 35, 85)
        a = time.perf_counter()
        r = camera_to_ned(Attitude(0.01, -0.02, 0.3), GimbalMount(math.radians(-30)))
        fix = locate_target(box, intr, r, (1.0, 2.0), 8.0, cfg.camera)
        b = time.perf_counter()
        rm = measurement_covariance(fix.cov_ne_m2, fix.range_m, 0.9, cfg.estimator)
        res = est.update(fix.pos_ne_m, rm, t)
        e = est.predicted(t + cfg.estimator.command_latency_s)
        c = time.perf_counter()
        cmd = ctl.step(VehicleState((1.0, 2.0, -8.0), 0.3, 8.0, (0.0, 0.0), -0.5), e.pos_ne_m,
                       e.vel_ne_mps, dt, bearing_ned_rad=fix.bearing_ned_rad,
                       elevation_ned_rad=fix.elevation_ned_rad)
        d = time.perf_counter()
        machine, act = transition(machine, Inputs(t, track_confidence=0.9, telemetry_age_s=0.02,
                                                  follow_mode_active=True, airborne=True), cfg.state)
        f = time.perf_counter()
        line = json.dumps(StatusRecord(
            t_s=t, box=box.as_tuple(), fix_pos_ne_m=tuple(fix.pos_ne_m), est_update=res.outcome,
            est_pos_ne_m=tuple(e.pos_ne_m), cmd_vel_ned_mps=(cmd.vn_mps, cmd.ve_mps, cmd.vd_mps),
            pid=cmd.terms, state=machine.mode.value, output=act.output.value).to_dict(), allow_nan=False)
        g = time.perf_counter()
        assert line
        for name, x0, x1 in (("geometry", a, b), ("estimator", b, c), ("control", c, d),
                             ("state", d, f), ("status", f, g), ("total", a, g)):
            stages[name].append((x1 - x0) * 1e6)
    print(f"follow core, {args.ticks} ticks (1280×720 intrinsics), times in µs:")
    for name, xs in stages.items():
        xs = np.asarray(xs[100:])  # drop warm-up
        print(f"  {name:10s} median {np.median(xs):8.1f}   p99 {np.percentile(xs, 99):8.1f}")
    print(f"import follow.estimator (filterpy): {import_s * 1e3:.0f} ms")
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"peak RSS: {rss_kb / 1024:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
