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


def _corners(img, box, scale, colour):
    """Corner brackets of a box: they mark it without hiding the small figure inside."""
    x0, y0 = box.x * scale - 2, box.y * scale - 2
    x1, y1 = (box.x + box.w) * scale + 2, (box.y + box.h) * scale + 2
    k = max(3, int(0.3 * min(x1 - x0, y1 - y0)))
    for (px, py), (dx, dy) in (((x0, y0), (1, 1)), ((x1, y0), (-1, 1)), ((x0, y1), (1, -1)),
                               ((x1, y1), (-1, -1))):
        p = (int(round(px)), int(round(py)))
        cv2.line(img, p, (p[0] + dx * k, p[1]), colour, 1)
        cv2.line(img, p, (p[0], p[1] + dy * k), colour, 1)


def _annotate(img, truth, scale):
    out = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    for d in truth.distractors:
        if d.box is not None:
            _corners(out, d.box, scale, (255, 0, 255))
    t = truth.target
    if t is not None and t.box is not None:
        _corners(out, t.box, scale, (0, 255, 255))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/sim_contact_sheet.png"))
    ap.add_argument("--per-scenario", type=int, default=3)
    ap.add_argument("--scale", type=float, default=0.34)
    ap.add_argument("--max-kb", type=float, default=480.0)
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
                else:  # a look-alike over the target: the less of the target shows, the better
                    d = [abs(o.box.x + o.box.w / 2 - t.box.x - t.box.w / 2)
                         for o in fr.truth.distractors
                         if o.box is not None and t is not None and t.box is not None]
                    near = bool(d) and min(d) < 0.5 * t.box.w
                    score.append(t.visible_fraction if near else 2.0 + (min(d) if d else 1e9))
            # occlusion: one ordinary frame first; crossing: three meetings with look-alikes
            chosen = [int(0.1 * span * fps)] if name == "occlusion" else []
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
            cv2.rectangle(tile, (0, 0), (tile.shape[1], 13), (30, 30, 30), -1)
            cv2.putText(tile, label, (3, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1,
                        cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
        print(f"{name}: frames {picks}")
    sheet = np.vstack(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:  # a palette PNG keeps the committed file small (Pillow comes with matplotlib)
        from PIL import Image

        rgb = Image.fromarray(np.ascontiguousarray(sheet[..., ::-1]))
        for colours in (256, 192, 160, 128, 96, 64):  # the most colours under the size cap
            rgb.quantize(colors=colours, dither=Image.Dither.NONE).save(args.out, optimize=True)
            if args.out.stat().st_size <= args.max_kb * 1024:
                break
        print(f"palette of {colours} colours")
    except ImportError:
        cv2.imwrite(str(args.out), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{args.out}: {sheet.shape[1]}x{sheet.shape[0]}, {args.out.stat().st_size / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
