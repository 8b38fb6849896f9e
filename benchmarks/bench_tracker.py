"""Speed and memory of the KAOT tracker presets on a synthetic drone-view sequence.

Prints, for each preset and resolution: median / p99 / mean ms per frame (context frames
amortised in), fps, the median of context frames (k mod 16 = 0) and of the other frames,
the same in thread CPU time (a fairer figure on a shared machine),
peak RSS and the tracker's state size; the first-use warm-up (numba JIT / cache load) is
measured and reported separately. ``--stages`` adds a per-stage breakdown.

Single-threaded on purpose (the tracking process of the application runs that way):
``OPENBLAS_NUM_THREADS=1`` etc. are set before numpy is imported, and ``cv2.setNumThreads(1)``.

    python benchmarks/bench_tracker.py                 # every preset, 1280×720 and 640×360
    python benchmarks/bench_tracker.py --frames 64 --presets kaot --stages

Besides registry names, ``--presets`` takes the variants of :data:`VARIANTS` (``kaot+cn``: the
default with gray and colour names added, the issue's "kaot (colour, 5 scales)").
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import ast  # noqa: E402
import pathlib  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import tracker  # noqa: E402
from tracker.base import Box  # noqa: E402

cv2.setNumThreads(1)

#: Benchmark-only variants: label → (registry name, parameter overrides).
VARIANTS: dict[str, tuple[str, dict]] = {
    "kaot+cn": ("kaot", {"features": ("gray", "fhog", "cn")}),
}

# 40×80 px person at 1280×720 (ARCHITECTURE.md budget: ~35×85); scaled with the frame.
RESOLUTIONS = {"1280x720": ((720, 1280), (40.0, 80.0)), "640x360": ((360, 640), (20.0, 40.0))}


class SyntheticSequence:
    """Textured ground with a textured person-sized target walking a curved path.

    Frames are rendered on demand (holding 100 frames of 1280×720 would dominate peak RSS).
    """

    def __init__(self, shape: tuple[int, int], size_wh: tuple[float, float], seed: int = 0):
        rng = np.random.default_rng(seed)
        rows, cols = shape
        bg = cv2.GaussianBlur(rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8), (0, 0), 3)
        self.bg = cv2.normalize(bg, None, 30, 210, cv2.NORM_MINMAX)
        w, h = size_wh
        self.size_wh = size_wh
        wi, hi = int(w), int(h)
        tex = cv2.GaussianBlur(rng.integers(0, 256, (hi, wi, 3), dtype=np.uint8), (0, 0), 1.2)
        self.tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
        self.shape = shape

    def box(self, k: int) -> tuple[float, float, float, float]:
        rows, cols = self.shape
        x = cols * 0.4 + 1.5 * k * cols / 1280 + 20 * np.sin(k / 15) * cols / 1280
        y = rows * 0.4 + 0.6 * k * rows / 720
        return (x, y, *self.size_wh)

    def frame(self, k: int) -> np.ndarray:
        rows, cols = self.shape
        x, y, w, h = self.box(k)
        m = np.float32([[1, 0, x], [0, 1, y]])
        warped = cv2.warpAffine(self.tex, m, (cols, rows))
        alpha = cv2.warpAffine(np.ones(self.tex.shape[:2], np.float32), m, (cols, rows))[..., None]
        return (self.bg * (1 - alpha) + warped * alpha).astype(np.uint8)


class StageTimer:
    """Wraps module-level functions of the tracker to accumulate time per stage."""

    def __init__(self):
        self.total_s = defaultdict(float)
        self.calls = defaultdict(int)
        self._undo = []

    def wrap(self, module, name, label):
        fn = getattr(module, name)

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.total_s[label] += time.perf_counter() - t0
                self.calls[label] += 1

        setattr(module, name, timed)
        self._undo.append((module, name, fn))

    def restore(self):
        for module, name, fn in reversed(self._undo):
            setattr(module, name, fn)
        self._undo.clear()


def _track(t, seq: SyntheticSequence, n_frames: int) -> tuple[list, list, list]:
    """Frames 1..n through ``t.update``: wall ms, thread-CPU ms and centre error px per frame."""
    times, cpu, errs = [], [], []
    for k in range(1, n_frames + 1):
        frame = seq.frame(k)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        r = t.update(frame)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        gx, gy, gw, gh = seq.box(k)
        errs.append(np.hypot(r.box.cx - (gx + (gw - 1) / 2), r.box.cy - (gy + (gh - 1) / 2)))
    return times, cpu, errs


def run_one(preset: str, res: str, n_frames: int, stages: bool, overrides: dict | None = None) -> dict:
    shape, size_wh = RESOLUTIONS[res]
    seq = SyntheticSequence(shape, size_wh)
    timer = StageTimer()
    if stages:
        import tracker.kaot.tracker as kt

        timer.wrap(kt, "extract_patches", "patches")
        timer.wrap(kt, "rfft2", "window+rfft2 of features")
        timer.wrap(kt, "admm_train", "ADMM")
        timer.wrap(kt, "detect", "detect (response, irfft, Newton)")
        timer.wrap(kt, "peak_to_sidelobe", "confidence (PSR)")
        import tracker.kaot.detection as kd

        timer.wrap(kd, "responses", "  of which response + irfft2")
        timer.wrap(kd, "newton_refine", "  of which Newton (fft2 + loop)")
    name, extra = VARIANTS.get(preset, (preset, {}))
    t = tracker.create(name, **{**extra, **(overrides or {})})
    if stages:
        inner = t._feature_fn if t._feature_fn is not None else None
        from tracker.kaot.tracker import _default_features

        feat = inner or _default_features()

        def timed_features(p, k, c):
            t0 = time.perf_counter()
            try:
                return feat(p, k, c)
            finally:
                timer.total_s["features"] += time.perf_counter() - t0
                timer.calls["features"] += 1

        t._feature_fn = timed_features
    t0 = time.perf_counter()
    t.init(seq.frame(0), Box(*seq.box(0)))
    init_ms = (time.perf_counter() - t0) * 1e3
    times, cpu, errs = _track(t, seq, n_frames)
    timer.restore()
    times = np.array(times)
    cpu = np.array(cpu)
    ks = np.arange(2, n_frames + 2)
    ctx = ks % 16 == 0
    out = {
        "preset": preset,
        "res": res,
        "S": t.geometry.window_px,
        "F": t.geometry.grid,
        "D": t.filter_spectrum.shape[0],
        "init_ms": init_ms,
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "mean_ms": float(times.mean()),
        "ctx_median_ms": float(np.median(times[ctx])) if ctx.any() and t.params.context else float("nan"),
        "other_median_ms": float(np.median(times[~ctx])),
        "cpu_median_ms": float(np.median(cpu)),
        "cpu_mean_ms": float(cpu.mean()),
        "cpu_ctx_median_ms": float(np.median(cpu[ctx])) if ctx.any() and t.params.context else float("nan"),
        "state_mb": t.state_nbytes() / 1e6,
        "mean_err_px": float(np.mean(errs)),
        "stages": {k: (v * 1e3 / n_frames, timer.calls[k]) for k, v in timer.total_s.items()},
    }
    return out


def run_opencv(name: str, res: str, n_frames: int) -> dict:
    """The same sequence through one of OpenCV's trackers (the baselines a user could pick)."""
    shape, size_wh = RESOLUTIONS[res]
    seq = SyntheticSequence(shape, size_wh)
    t = tracker.create(name)
    t0 = time.perf_counter()
    t.init(seq.frame(0), Box(*seq.box(0)))
    init_ms = (time.perf_counter() - t0) * 1e3
    times, cpu, errs = _track(t, seq, n_frames)
    times, cpu = np.array(times), np.array(cpu)
    return {
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "mean_ms": float(times.mean()),
        "init_ms": init_ms,
        "mean_err_px": float(np.mean(errs)),
        "cpu_median_ms": float(np.median(cpu)),
        "cpu_mean_ms": float(cpu.mean()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=96, help="frames tracked after init (≥ 64)")
    ap.add_argument("--presets", nargs="+", default=["kaot", "kaot+cn", "kaot_paper", "bacf"],
                    help=f"registry names or benchmark variants ({', '.join(VARIANTS)})")
    ap.add_argument("--res", nargs="+", default=list(RESOLUTIONS), choices=list(RESOLUTIONS))
    ap.add_argument("--stages", action="store_true", help="print a per-stage time breakdown")
    ap.add_argument("--opencv", nargs="*", default=None, metavar="NAME",
                    help="OpenCV trackers to time on the same sequence (default: csrt, kcf and mil, "
                         "those the installed cv2 has; CSRT/KCF need opencv-contrib-python-headless)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="parameter override for every preset, e.g. resize_interpolation=linear")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.overrides:
        key, _, value = item.partition("=")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    if overrides:
        print("overrides:", overrides)

    print(f"load average at the start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    import_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    # Warm-up: first use pays imports, numba JIT or cache load; reported, not counted.
    t0 = time.perf_counter()
    seq = SyntheticSequence((240, 320), (30.0, 50.0))
    w = tracker.create("kaot")
    w.init(seq.frame(0), Box(*seq.box(0)))
    w.update(seq.frame(1))
    warm_s = time.perf_counter() - t0
    warm_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    try:
        from tracker.features import active_backend

        backend = active_backend()
    except Exception:  # noqa: BLE001 - report only
        backend = "?"
    print(f"warm-up (first tracker use, FHOG backend {backend}): {warm_s:.2f} s")
    print(
        f"{'preset':10} {'res':9} {'S/F/D':11} {'median':>7} {'p99':>7} {'mean':>7} {'fps':>6} "
        f"{'ctx-med':>8} {'other':>7} {'init':>7} {'state':>7} {'err':>6} "
        f"{'cpu-med':>7} {'cpu-mean':>8} {'cpu-ctx':>7}"
    )
    kaot_means: dict[tuple[str, str], tuple[float, float]] = {}
    for preset in args.presets:
        for res in args.res:
            r = run_one(preset, res, args.frames, args.stages, overrides)
            kaot_means[(preset, res)] = (r["median_ms"], r["mean_ms"])
            print(
                f"{preset:10} {res:9} {r['S']}/{r['F']}/{r['D']:<4} {r['median_ms']:7.2f} {r['p99_ms']:7.2f} "
                f"{r['mean_ms']:7.2f} {1e3 / r['mean_ms']:6.1f} {r['ctx_median_ms']:8.2f} "
                f"{r['other_median_ms']:7.2f} {r['init_ms']:7.1f} {r['state_mb']:6.2f}M {r['mean_err_px']:6.2f} "
                f"{r['cpu_median_ms']:7.2f} {r['cpu_mean_ms']:8.2f} {r['cpu_ctx_median_ms']:7.2f}"
            )
            if args.stages:
                for name, (ms, calls) in sorted(r["stages"].items(), key=lambda kv: -kv[1][0]):
                    print(f"    {name:34} {ms:7.2f} ms/frame  ({calls} calls)")
    from tracker.opencv_trackers import has_contrib_trackers

    names = args.opencv
    if names is None:
        names = (["csrt", "kcf"] if has_contrib_trackers() else []) + ["mil"]
    opencv_ms = {}
    for name in names:
        for res in args.res:
            r = run_opencv(name, res, args.frames)
            opencv_ms[(name, res)] = (r["median_ms"], r["mean_ms"])
            print(
                f"{name:10} {res:9} {'-':11} {r['median_ms']:7.2f} {r['p99_ms']:7.2f} "
                f"{r['mean_ms']:7.2f} {1e3 / r['mean_ms']:6.1f} {'':8} {'':7} {r['init_ms']:7.1f} "
                f"{'':7} {r['mean_err_px']:6.2f} {r['cpu_median_ms']:7.2f} {r['cpu_mean_ms']:8.2f}"
            )
    for (name, res), (med, mean) in opencv_ms.items():
        for (preset, res2), (kmed, kmean) in kaot_means.items():
            if res2 == res:
                print(f"ratio {preset}/{name} at {res}: median {kmed / med:.2f}, mean (amortised) {kmean / mean:.2f}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(
        "times in ms per frame (update = detect + train), wall clock; ctx-med: frames k mod 16 = 0;"
        " cpu-*: this thread's CPU time (less sensitive to other load on the machine)"
    )
    print(f"load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"peak RSS {peak_mb:.0f} MB (after imports: {import_mb:.0f} MB; after warm-up: {warm_mb:.0f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
