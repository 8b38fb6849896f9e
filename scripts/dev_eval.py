"""Run tracker presets on OTB-layout sequences and print precision@20 px and success AUC.

Development tool for tuning the KAOT tracker on real sequences (research data; never part of
the tests). Each worker process runs single-threaded (BLAS/OpenCV threads = 1).

    python scripts/dev_eval.py                                  # kaot and bacf, all sequences
    python scripts/dev_eval.py --presets kaot --set kappa=0.05 --jobs 2
    python scripts/dev_eval.py --presets kaot --calibrate psr.npz  # per-frame PSR and IoU
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import ast  # noqa: E402
import multiprocessing as mp  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import tracker  # noqa: E402
from tracker.base import Box  # noqa: E402
from tracker.eval.metrics import summarize  # noqa: E402
from tracker.eval.otb import load_otb  # noqa: E402

DEFAULT_ROOT = pathlib.Path("/work/shared/data/seqs")


def _parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set expects key=value, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def run_sequence(job: tuple[str, dict, str, int | None]) -> dict:
    """Track one sequence with one configuration; returns boxes, metrics and timing."""
    preset, overrides, seq_dir, max_frames = job
    cv2.setNumThreads(1)
    seq = load_otb(seq_dir)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    gt = seq.gt[:n]
    first = int(np.flatnonzero(np.all(np.isfinite(gt), axis=1))[0])
    pred = np.full((n, 4), np.nan)
    psr_conf = np.full(n, np.nan)
    scores = np.full(n, np.nan)
    psr = np.full(n, np.nan)
    t = tracker.create(preset, **overrides)
    elapsed = 0.0
    for k in range(first, n):
        frame = cv2.imread(str(seq.frames[k]), cv2.IMREAD_COLOR)
        if frame is None:
            raise SystemExit(f"{seq.frames[k]}: cannot read image")
        t0 = time.perf_counter()
        if k == first:
            t.init(frame, Box(*gt[k]))
            pred[k] = gt[k]
        else:
            r = t.update(frame)
            pred[k] = r.box.as_tuple()
            psr_conf[k] = r.confidence
            scores[k] = r.score
            psr[k] = getattr(t, "last_psr", np.nan)
        elapsed += time.perf_counter() - t0
    metrics = summarize(pred[first:], gt[first:])
    return {
        "preset": preset,
        "seq": seq.name,
        "metrics": metrics,
        "ms_per_frame": 1e3 * elapsed / max(n - first, 1),
        "pred": pred,
        "gt": gt,
        "confidence": psr_conf,
        "score": scores,
        "psr": psr,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=pathlib.Path, default=DEFAULT_ROOT, help="folder of sequences")
    ap.add_argument("--seqs", nargs="*", default=None, help="sequence names (default: all)")
    ap.add_argument("--presets", nargs="+", default=["kaot", "bacf"])
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="parameter override applied to every preset (repeatable)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (each single-threaded)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--calibrate", type=pathlib.Path, default=None,
                    help="write per-frame confidence, score and IoU to this .npz")
    args = ap.parse_args(argv)

    overrides = _parse_overrides(args.overrides)
    names = args.seqs or sorted(p.name for p in args.root.iterdir() if (p / "img").is_dir())
    jobs = [(p, overrides, str(args.root / s), args.max_frames) for p in args.presets for s in names]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with mp.get_context("fork").Pool(args.jobs) as pool:
            results = pool.map(run_sequence, jobs, chunksize=1)
    else:
        results = [run_sequence(j) for j in jobs]
    wall = time.perf_counter() - t0

    by = {(r["preset"], r["seq"]): r for r in results}
    tag = " ".join(f"{k}={v}" for k, v in overrides.items())
    print(f"overrides: {tag or 'none'}")
    head = f"{'sequence':22}" + "".join(f" | {p:>8} P@20   AUC   ms" for p in args.presets)
    print(head)
    print("-" * len(head))
    for s in names:
        row = f"{s:22}"
        for p in args.presets:
            m = by[(p, s)]["metrics"]
            row += f" | {m['precision20']:13.3f} {m['auc']:5.3f} {by[(p, s)]['ms_per_frame']:4.0f}"
        print(row)
    row = f"{'mean':22}"
    for p in args.presets:
        p20 = np.mean([by[(p, s)]["metrics"]["precision20"] for s in names])
        auc = np.mean([by[(p, s)]["metrics"]["auc"] for s in names])
        ms = np.mean([by[(p, s)]["ms_per_frame"] for s in names])
        row += f" | {p20:13.3f} {auc:5.3f} {ms:4.0f}"
    print(row)
    print(f"wall time {wall:.0f} s with {args.jobs} job(s)")

    if args.calibrate is not None:
        from tracker.eval.metrics import ious

        conf, score, psr, iou, seq_idx = [], [], [], [], []
        for i, r in enumerate(results):
            valid = np.isfinite(r["confidence"]) & np.all(np.isfinite(r["gt"]), axis=1)
            conf.append(r["confidence"][valid])
            score.append(r["score"][valid])
            psr.append(r["psr"][valid])
            iou.append(ious(r["pred"][valid], r["gt"][valid]))
            seq_idx.append(np.full(valid.sum(), i))
        np.savez(
            args.calibrate,
            confidence=np.concatenate(conf),
            score=np.concatenate(score),
            psr=np.concatenate(psr),
            iou=np.concatenate(iou),
            seq=np.concatenate(seq_idx),
            names=np.array([f"{r['preset']}/{r['seq']}" for r in results]),
        )
        print(f"wrote {args.calibrate}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
