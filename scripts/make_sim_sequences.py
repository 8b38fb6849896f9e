"""Write simulator scenarios as OTB-layout tracking sequences.

    python scripts/make_sim_sequences.py OUT_DIR [--scenarios walk,occlusion] [--seed 1]
        [--fps 30] [--size 640x480] [--hfov-deg 80] [--duration-s 30] [--jpeg-quality 92]

Each scenario becomes OUT_DIR/NAME/ with img/00001.jpg…, groundtruth_rect.txt (1-based
x,y,w,h; NaN rows where the target is fully hidden or out of view) and sim_truth.csv.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402

from sim.camera import CameraConfigError, PinholeCamera  # noqa: E402
from sim.render import RenderParams  # noqa: E402
from sim.scenarios import SCENARIOS, UnknownScenarioError, make_scenario  # noqa: E402
from sim.sequence import SequenceWriteError, write_otb_sequence  # noqa: E402


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    return w, h


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write simulator scenarios as OTB sequences.")
    ap.add_argument("out_dir", type=pathlib.Path)
    ap.add_argument("--scenarios", default=",".join(n for n in SCENARIOS if n != "long"),
                    help="comma-separated names (default: all but 'long'); known: "
                         + ", ".join(SCENARIOS))
    ap.add_argument("--seed", type=int, default=None, help="default: each scenario's own")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--size", type=_size, default=(640, 480))
    ap.add_argument("--hfov-deg", type=float, default=80.0)
    ap.add_argument("--duration-s", type=float, default=None, help="cap on each sequence")
    ap.add_argument("--jpeg-quality", type=int, default=92)
    ap.add_argument("--suffix", default="", help="appended to each sequence name")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    try:
        camera = PinholeCamera.from_fov_deg(args.size[0], args.size[1], args.hfov_deg)
        names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
        for name in names:
            t0 = time.perf_counter()
            sc = make_scenario(name, seed=args.seed)
            seq = write_otb_sequence(sc, args.out_dir, name=f"sim-{name}{args.suffix}",
                                     camera=camera, fps=args.fps, duration_s=args.duration_s,
                                     render_params=RenderParams(noise_seed=sc.seed),
                                     jpeg_quality=args.jpeg_quality)
            n = len(list((seq / "img").iterdir()))
            print(f"{seq}: {n} frames in {time.perf_counter() - t0:.1f} s")
    except (UnknownScenarioError, CameraConfigError, SequenceWriteError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
