"""Overhead of the evaluation runner relative to the tracking it measures.

Writes a synthetic 1280×720 JPEG sequence to a temporary folder, runs the OTB one-pass loop
(``tracker.eval.runner.track_sequence``) with a tracker, and prints per-frame medians and
p99 of the tracker step and of frame decoding, the runner's own bookkeeping per frame, each
as a share of the tracking time, and the peak resident memory.

    python benchmarks/bench_eval.py                 # MIL (any OpenCV build), 60 frames
    python benchmarks/bench_eval.py --tracker kcf --frames 150

Set OPENBLAS_NUM_THREADS=1 for single-thread figures (the runner's workers do).
"""

from __future__ import annotations

import argparse
import pathlib
import resource
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from tracker.eval.otb import load_otb  # noqa: E402
from tracker.eval.runner import TrackerSpec, make_tracker, track_sequence  # noqa: E402
from tracker.eval.synthetic import write_otb_sequence  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracker", default="mil")
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        seq_dir = write_otb_sequence(
            tmp, "bench", n_frames=args.frames, size=(1280, 720), image_ext=".jpg",
            box=(600, 300, 40, 80), velocity_px=(3, 1),
        )
        seq = load_otb(seq_dir)
        trk = make_tracker(TrackerSpec.of(args.tracker))
        t0 = time.perf_counter()
        run = track_sequence(trk, seq)
        wall = time.perf_counter() - t0
    upd = run.update_s[1:] * 1e3
    dec = run.decode_s * 1e3
    track_s = float(np.sum(run.update_s))
    book_s = run.loop_s - float(np.sum(run.decode_s)) - track_s
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"tracker {args.tracker}, {len(seq)} frames 1280x720 JPEG, wall {wall:.2f} s")
    print(f"update  median {np.median(upd):8.3f} ms  p99 {np.percentile(upd, 99):8.3f} ms")
    print(f"decode  median {np.median(dec):8.3f} ms  p99 {np.percentile(dec, 99):8.3f} ms"
          f"  ({100 * np.sum(run.decode_s) / track_s:.1f} % of tracking time)")
    print(f"runner bookkeeping {1e6 * book_s / len(seq):8.1f} us/frame"
          f"  ({100 * book_s / track_s:.3f} % of tracking time)")
    print(f"peak RSS {rss_mb:.0f} MiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
