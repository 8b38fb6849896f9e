"""Measure how much of the feature energy colour names take, on real tracker samples.

Development tool (research data; never part of the tests). For each OTB-layout sequence it
initialises the ``kaot`` tracker on a few ground-truth frames with a feature extractor that
records what the tracker sees, and prints, over all recorded samples:

* the mean per-channel energy ``E[x²]`` of the FHOG (31) and colour-name (10) channels, and the
  same after removing each channel's patch mean (``E[(x − x̄)²]``, what the filter can use to
  localise), and the colour names' share of the total energy;
* the mean top name probability and the mean centred-vector norm of the table on the pixels.

    python scripts/cn_energy.py                            # the shipped table
    python scripts/cn_energy.py --table /tmp/candidate.npy # a candidate table
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import tracker  # noqa: E402
import tracker.features.colornames as colornames  # noqa: E402
from tracker.base import Box  # noqa: E402
from tracker.eval.otb import load_otb  # noqa: E402
from tracker.features import extract  # noqa: E402
from tracker.kaot.tracker import KaotTracker  # noqa: E402

DEFAULT_ROOT = pathlib.Path("/work/shared/data/seqs")


def use_table(path: pathlib.Path) -> None:
    """Make the colour-name features of this process read ``path`` instead of the package's."""
    table = np.ascontiguousarray(np.load(path, allow_pickle=False).astype(np.float32))
    table.flags.writeable = False
    colornames.cn_table = lambda: table


def measure(root: pathlib.Path, frames_per_seq: int) -> dict:
    fhog_e, fhog_v, cn_e, cn_v, top, norm = [], [], [], [], [], []

    def recording(patches, kinds, cell=4, backend="auto"):
        out = extract(patches, kinds, cell, backend)
        f = out[:, 1:32].astype(np.float64)  # gray, fhog(31), cn(10)
        c = out[:, 32:42].astype(np.float64)
        fhog_e.append(np.mean(f**2))
        cn_e.append(np.mean(c**2))
        fhog_v.append(np.mean((f - f.mean(axis=(2, 3), keepdims=True)) ** 2))
        cn_v.append(np.mean((c - c.mean(axis=(2, 3), keepdims=True)) ** 2))
        px = patches[:, ::4, ::4].reshape(-1, 3)
        p = colornames.name_probabilities(px)
        top.append(p.max(axis=1).mean())
        norm.append(np.linalg.norm(p - 1 / 11, axis=1).mean())
        return out

    params = tracker.create("kaot").params
    for seq_dir in sorted(p for p in root.iterdir() if (p / "img").is_dir()):
        seq = load_otb(seq_dir)
        valid = np.flatnonzero(np.all(np.isfinite(seq.gt), axis=1))
        for k in valid[np.linspace(0, len(valid) - 1, frames_per_seq).astype(int)]:
            frame = cv2.imread(str(seq.frames[k]), cv2.IMREAD_COLOR)
            KaotTracker(params, feature_fn=recording).init(frame, Box(*seq.gt[k]))
    return {
        "fhog_energy": np.mean(fhog_e),
        "cn_energy": np.mean(cn_e),
        "fhog_var": np.mean(fhog_v),
        "cn_var": np.mean(cn_v),
        "top": np.mean(top),
        "norm": np.mean(norm),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=pathlib.Path, default=DEFAULT_ROOT)
    ap.add_argument("--table", type=pathlib.Path, default=None, help="candidate table .npy")
    ap.add_argument("--frames", type=int, default=3, help="ground-truth frames per sequence")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.table is not None:
        use_table(args.table)
    m = measure(args.root, args.frames)
    share = 10 * m["cn_energy"] / (10 * m["cn_energy"] + 31 * m["fhog_energy"])
    share_v = 10 * m["cn_var"] / (10 * m["cn_var"] + 31 * m["fhog_var"])
    print(f"table: {args.table or colornames.TABLE_PATH}")
    print(
        f"per-channel energy E[x²]: FHOG {m['fhog_energy']:.5f}, CN {m['cn_energy']:.5f} "
        f"(CN/FHOG {m['cn_energy'] / m['fhog_energy']:.2f}); CN share of total {share:.1%}"
    )
    print(
        f"per-channel variance about the patch mean: FHOG {m['fhog_var']:.5f}, "
        f"CN {m['cn_var']:.5f} (CN/FHOG {m['cn_var'] / m['fhog_var']:.2f}); "
        f"CN share {share_v:.1%}"
    )
    print(
        f"on the pixels: mean top name probability {m['top']:.3f}, "
        f"mean centred norm {m['norm']:.3f} (one-hot {np.sqrt(10 / 11):.3f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
