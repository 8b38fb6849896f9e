"""How well a tracker's confidence separates tracked from lost frames, from `follow track` output.

Reads the per-frame CSVs that `follow track --out DIR` writes (``DIR/results/TRACKER/SEQ_frames.csv``,
boxes 1-based like the OTB files) and the sequences' ground truth, labels each frame "tracked"
when the centre error is at most ``--threshold-px`` (20 px, the OTB precision threshold), and
prints the ROC AUC of the confidence per sequence and pooled over all frames (frame 1, the
initialisation, is left out).

    python scripts/confidence_roc.py runs/track /work/shared/data/seqs --tracker kaot
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from tracker.eval.metrics import center_errors, roc_auc  # noqa: E402
from tracker.eval.otb import read_boxes  # noqa: E402


def _frames(csv_path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    with csv_path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    boxes = np.array([[float(r[k]) for k in ("x", "y", "w", "h")] for r in rows])
    boxes[:, :2] -= 1.0  # the CSV is 1-based like the OTB results
    conf = np.array([float(r["confidence"]) for r in rows])
    return boxes, conf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=pathlib.Path, help="the --out folder of follow track")
    ap.add_argument("sequences", type=pathlib.Path, help="folder of OTB-layout sequences")
    ap.add_argument("--tracker", default="kaot")
    ap.add_argument("--threshold-px", type=float, default=20.0)
    args = ap.parse_args(argv)
    folder = args.results / "results" / args.tracker
    files = sorted(folder.glob("*_frames.csv"))
    if not files:
        print(f"no *_frames.csv in {folder}", file=sys.stderr)
        return 2
    all_conf, all_ok = [], []
    print(f"{'sequence':22} {'frames':>6} {'lost':>5} {'ROC AUC':>8}")
    for path in files:
        name = path.name[: -len("_frames.csv")]
        boxes, conf = _frames(path)
        gt = read_boxes(args.sequences / name / "groundtruth_rect.txt")
        valid = np.all(np.isfinite(gt), axis=1)
        err = center_errors(boxes, gt)  # only frames with ground truth
        c = conf[valid]
        ok = err <= args.threshold_px
        c, ok = c[1:], ok[1:]  # frame 1 is the given box
        all_conf.append(c)
        all_ok.append(ok)
        auc = roc_auc(c, ok)
        print(f"{name:22} {len(c):6d} {int((~ok).sum()):5d} {auc:8.3f}")
    c, ok = np.concatenate(all_conf), np.concatenate(all_ok)
    print(f"{'pooled':22} {len(c):6d} {int((~ok).sum()):5d} {roc_auc(c, ok):8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
