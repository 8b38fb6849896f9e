"""Benchmark the feature extractors: ms per call (median, p99), numba JIT/cache time, peak RSS.

Single-threaded (``OPENBLAS_NUM_THREADS=1``, ``cv2.setNumThreads(1)``, numba's kernels are
serial). Patches are seeded random-with-structure uint8 BGR.

Usage::

    python benchmarks/bench_features.py [--repeats 50] [--sizes 252 200] [--batches 1 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import pathlib  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _patches(n: int, size: int, seed: int = 0) -> np.ndarray:
    """Smooth shapes + edges + noise, so that FHOG sees realistic gradient statistics."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:size, 0:size].astype(np.float32)
    out = np.empty((n, size, size, 3), np.uint8)
    for k in range(n):
        base = 128 + 90 * np.sin(0.05 * (k + 1) * r + 0.08 * c) * np.cos(0.03 * c)
        disc = 80.0 * (((r - size / 2) ** 2 + (c - size / 3) ** 2) < (size / 5) ** 2)
        img = np.stack([base, base * 0.7 + disc, 255 - base], axis=-1)
        img += rng.normal(0, 8, img.shape)
        out[k] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts_ms = np.asarray(ts) * 1e3
    return float(np.median(ts_ms)), float(np.percentile(ts_ms, 99))


_FIRST_CALL = """
import time, numpy as np, sys
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from tracker.features import extract
t1 = time.perf_counter()
extract(np.zeros((1, 64, 64, 3), np.uint8), backend="numba")
t2 = time.perf_counter()
print(f"{{t1 - t0:.3f}} {{t2 - t1:.3f}}")
"""


def numba_start_up() -> tuple[tuple[float, float], tuple[float, float]]:
    """(import s, first call s) with an empty numba cache (JIT) and then with the cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = _FIRST_CALL.format(root=str(ROOT))
        runs = []
        for _ in range(2):  # first: compile and write the cache; second: load it
            res = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            runs.append(tuple(float(v) for v in res.stdout.split()))
    return runs[0], runs[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--sizes", type=int, nargs="+", default=[252, 200])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 5])
    parser.add_argument("--no-startup", action="store_true", help="skip the JIT/cache timing")
    args = parser.parse_args(argv)

    import cv2

    cv2.setNumThreads(1)
    from tracker.features import extract
    from tracker.features.colornames import cn_cells
    from tracker.features.fhog import active_backend, fhog_batch
    from tracker.features.gray import gray_cells

    if not args.no_startup:
        (imp_cold, jit), (imp_warm, load) = numba_start_up()
        print(f"numba first call: JIT {jit * 1e3:.0f} ms (empty cache), cache load {load * 1e3:.0f} ms")
        print(f"import tracker.features: {imp_cold * 1e3:.0f} / {imp_warm * 1e3:.0f} ms")
    print(f"auto backend: {active_backend()}; repeats {args.repeats}; single-threaded")
    print(f"{'item':<28}{'S':>5}{'n':>4}{'median ms':>11}{'p99 ms':>9}{'ms/patch':>10}")
    for size in args.sizes:
        for n in args.batches:
            p = _patches(n, size)
            cases = [
                ("fhog numba", lambda p=p: fhog_batch(p, backend="numba")),
                ("fhog numpy", lambda p=p: fhog_batch(p, backend="numpy")),
                ("gray", lambda p=p: gray_cells(p)),
                ("cn numba", lambda p=p: cn_cells(p, backend="numba")),
                ("cn numpy", lambda p=p: cn_cells(p, backend="numpy")),
                ("extract 42 ch (numba)", lambda p=p: extract(p, backend="numba")),
                ("extract 42 ch (numpy)", lambda p=p: extract(p, backend="numpy")),
                ("extract 32 ch gray", lambda p=p: extract(p[..., 1], kinds=("gray", "fhog"))),
            ]
            for name, fn in cases:
                reps = max(5, args.repeats // 5) if "numpy" in name else args.repeats
                med, p99 = _time(fn, reps)
                print(f"{name:<28}{size:>5}{n:>4}{med:>11.2f}{p99:>9.2f}{med / n:>10.2f}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak RSS: {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
