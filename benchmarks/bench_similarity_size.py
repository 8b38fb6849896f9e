"""How the colour-mix similarity of the *right* person falls with the size of their box.

The appearance verifier (``follow.verify``) learns the person's colour model while following
at the set distance (a box of 60-ish pixels), and after a loss must recognise them again,
often farther away. A small box has fewer pixels, a larger share of them on the silhouette's
edge (mixed colours) and is more sensitive to a pixel of misalignment, so the Bhattacharyya
coefficient of the right person drops. This measures it: the target of the ``walk`` scenario
(standing still, several headings and walking phases, several patches of ground) is rendered
from a camera behind and above it at increasing distances; the model is learned from frames
at the follow distance; each far frame's similarity is computed for the true box and for the
box moved by up to ``--jitter`` pixels (a tracker is that far off).

Usage::

    python benchmarks/bench_similarity_size.py [--json out.json]

The table: box height (px), effective pixels of the kernel-weighted box, similarity
quantiles. ``VerifyParams.match_similarity_pixels`` is chosen from it (see its source text).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from follow.config import VerifyParams
from follow.verify import AppearanceModel, effective_pixels, region_histograms
from sim.camera import PinholeCamera, camera_pose
from sim.people import Person, Stop, WalkPath
from sim.render import Renderer
from sim.scenarios import TARGET_APPEARANCE, make_scenario
from sim.world import World


def _pose(target_ne, heading, back_m, up_m):
    c, s = math.cos(heading), math.sin(heading)
    pos = [target_ne[0] - back_m * c, target_ne[1] - back_m * s, -up_m]
    pitch = -math.atan2(up_m - 1.0, back_m)
    return camera_pose(pos, 0.0, 0.0, heading, pitch)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", default="")
    ap.add_argument("--jitter", type=float, default=1.0, help="box offsets tried, px (±)")
    args = ap.parse_args()
    p = VerifyParams()
    cam = PinholeCamera.from_fov_deg(640, 480, 80.0)
    base = make_scenario("walk").world
    rows = []
    for spot, (n0, e0, heading) in enumerate([(0.0, 0.0, 0.0), (15.0, 5.0, 1.2), (-10.0, 8.0, 2.5),
                                              (5.0, -12.0, -1.0)]):
        path = WalkPath((n0, e0), [Stop(100.0)], start_heading_rad=heading)
        world = World(base.ground, (Person(1, TARGET_APPEARANCE, path, "target"),), 1, (), base.lighting)
        rend = Renderer(cam, world)
        model = AppearanceModel(p)
        for k in range(30):  # the follow distance, a little variation of range and height
            fr = rend.render(_pose((n0, e0), heading, 8.0 + 0.05 * k, 8.0), 0.1 * k)
            b = fr.truth.target.box
            fg, bg = region_histograms(fr.image, b, p)
            model.learn(fg, bg, (b.w, b.h))
        for back in (8.0, 11.0, 14.0, 18.0, 22.0, 26.0, 30.0, 35.0, 40.0):
            for k in range(6):
                fr = rend.render(_pose((n0, e0), heading, back, 8.0), 5.0 + 0.37 * k)
                b = fr.truth.target.box
                if b is None or fr.truth.target.visible_fraction < 0.99:
                    continue
                for dx in (-args.jitter, 0.0, args.jitter):
                    for dy in (-args.jitter, 0.0, args.jitter):
                        box = type(b)(b.x + dx, b.y + dy, b.w, b.h)
                        fg, _ = region_histograms(fr.image, box, p, with_ring=False)
                        if fg is None:
                            continue
                        rows.append(dict(spot=spot, back_m=back, h_px=float(b.h), w_px=float(b.w),
                                         n_eff=effective_pixels(box),
                                         similarity=model.similarity(fg), score=model.score(fg)[0]))
    print(f"{'range':>6} {'h px':>6} {'n_eff':>7} {'sim min':>8} {'p05':>6} {'median':>7} {'n':>4}")
    for back in sorted({r["back_m"] for r in rows}):
        sel = [r for r in rows if r["back_m"] == back]
        sims = np.array([r["similarity"] for r in sel])
        print(f"{back:6.1f} {np.median([r['h_px'] for r in sel]):6.1f} "
              f"{np.median([r['n_eff'] for r in sel]):7.0f} {sims.min():8.3f} "
              f"{np.quantile(sims, 0.05):6.3f} {np.median(sims):7.3f} {len(sel):4d}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh)


if __name__ == "__main__":
    main()
