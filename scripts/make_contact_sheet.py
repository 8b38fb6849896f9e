"""Render a contact sheet of frames from every scenario: docs/sim_contact_sheet.png.

    python scripts/make_contact_sheet.py [--out docs/sim_contact_sheet.png] [--per-scenario 4]

Each row is one scenario seen from the chase camera at 640×480, frames evenly spread over the
first minute, scaled down; the target's ground-truth box is drawn in yellow, other people's in
magenta, with the visible fraction.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from sim.camera import PinholeCamera  # noqa: E402
from sim.scenarios import SCENARIOS, make_scenario  # noqa: E402
from sim.sequence import iter_frames  # noqa: E402


def _annotate(img, truth, scale):
    out = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    for d in truth.distractors:
        if d.box is not None:
            b = [int(round(v * scale)) for v in d.box]
            cv2.rectangle(out, (b[0], b[1]), (b[0] + b[2], b[1] + b[3]), (255, 0, 255), 1)
    t = truth.target
    if t is not None and t.box is not None:
        b = [int(round(v * scale)) for v in t.box]
        cv2.rectangle(out, (b[0], b[1]), (b[0] + b[2], b[1] + b[3]), (0, 255, 255), 1)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/sim_contact_sheet.png"))
    ap.add_argument("--per-scenario", type=int, default=4)
    ap.add_argument("--scale", type=float, default=0.4)
    ap.add_argument("--span-s", type=float, default=60.0)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cam = PinholeCamera.from_fov_deg(640, 480, 80.0)
    fps = 10.0
    rows = []
    for name in SCENARIOS:
        sc = make_scenario(name)
        span = min(sc.duration_s, args.span_s)
        n = args.per_scenario
        if name in ("occlusion", "crossing"):
            # show the hard moments: least visible target / nearest look-alike, spread in time
            score = []
            for fr in iter_frames(sc, cam, fps=fps, duration_s=span):
                t = fr.truth.target
                if name == "occlusion":
                    score.append(t.visible_fraction if t is not None else 0.0)
                else:
                    d = [abs(o.box.x + o.box.w / 2 - t.box.x - t.box.w / 2)
                         for o in fr.truth.distractors
                         if o.box is not None and t is not None and t.box is not None]
                    score.append(min(d) if d else 1e9)
            chosen = [int(0.1 * span * fps)]
            for k in np.argsort(score, kind="stable").tolist():
                if all(abs(k - c) > 3 * fps for c in chosen):
                    chosen.append(k)
                if len(chosen) == n:
                    break
            picks = sorted(chosen)
        else:
            picks = sorted({int(round(t * fps)) for t in np.linspace(0.1 * span, 0.95 * span, n)})
        tiles = []
        for k, fr in enumerate(iter_frames(sc, cam, fps=fps, duration_s=span)):
            if k not in picks:
                continue
            tile = _annotate(fr.image, fr.truth, args.scale)
            vis = fr.truth.target.visible_fraction if fr.truth.target else 0.0
            label = f"{name} t={fr.truth.t_s:.1f}s vis={vis:.2f}"
            cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3)
            cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
        print(f"{name}: frames {picks}")
    sheet = np.vstack(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{args.out}: {sheet.shape[1]}x{sheet.shape[0]}, {args.out.stat().st_size / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
