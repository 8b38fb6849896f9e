"""``follow run`` with its clock running N times faster than the wall clock (a test harness only).

    python scripts/follow_run_scaled.py N [follow run options …]

``follow run`` reads ``time.monotonic`` and sleeps with ``time.sleep`` (its link, its setpoint
stream, its frame times and its controller all run on that clock). Against an autopilot whose
clock runs N× real time (SITL ``--speedup N``) that clock is N× too slow in the vehicle's time:
gains, feed-forward speeds and the 20 Hz setpoint rate are all off by N. Until ``follow run`` can
take the autopilot's time itself, this wrapper replaces both, for this process only, with
``t0 + N·(monotonic − t0)`` and ``sleep(s / N)`` and then runs ``follow run`` unchanged. Blocking
waits inside libraries (``threading`` timeouts, the video reader) still run on the wall clock.
"""

from __future__ import annotations

import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: follow_run_scaled.py N [follow run options]", file=sys.stderr)
        return 2
    try:
        scale = float(argv[0])
    except ValueError:
        scale = math.nan
    if not (math.isfinite(scale) and 0.1 <= scale <= 50.0):
        print(f"follow_run_scaled.py: N must be in [0.1, 50], got {argv[0]!r}", file=sys.stderr)
        return 2
    wall_monotonic, wall_sleep = time.monotonic, time.sleep
    t0 = wall_monotonic()
    time.monotonic = lambda: t0 + scale * (wall_monotonic() - t0)
    time.sleep = lambda s: wall_sleep(max(0.0, s) / scale)
    sys.path.insert(0, str(ROOT))
    from follow.cli import main as follow_main

    return follow_main(["run", *argv[1:]])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
