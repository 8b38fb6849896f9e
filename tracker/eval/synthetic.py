"""Small synthetic tracking sequences (a textured target moving over a textured background).

For tests and examples: they need no data set, are deterministic for a seed, and can be
written in the OTB layout or as a video so that every loader path can be exercised.
"""

from __future__ import annotations

import pathlib
from collections.abc import Iterator

import cv2
import numpy as np

__all__ = ["iter_frames", "make_frames", "write_otb_sequence", "write_video"]


def _texture(rng: np.random.Generator, h: int, w: int, blur_px: float) -> np.ndarray:
    noise = rng.random((h, w, 3)).astype(np.float32) * 255.0
    smooth = cv2.GaussianBlur(noise, (0, 0), blur_px)
    lo, hi = smooth.min(), smooth.max()
    return ((smooth - lo) / max(hi - lo, 1e-6) * 255.0).astype(np.uint8)


def iter_frames(
    n_frames: int = 20,
    size: tuple[int, int] = (160, 120),
    box: tuple[float, float, float, float] = (40.0, 30.0, 24.0, 32.0),
    velocity_px: tuple[float, float] = (2.0, 1.0),
    seed: int = 0,
) -> Iterator[tuple[np.ndarray, tuple[int, int, int, int]]]:
    """Yield ``(frame, box)`` of a target translating at constant velocity, one at a time.

    Parameters as in ``make_frames``.
    """
    rng = np.random.default_rng(seed)
    width, height = size
    x, y, w, h = (int(round(v)) for v in box)
    vx, vy = (int(round(v)) for v in velocity_px)
    background = _texture(rng, height, width, blur_px=6.0)
    target = _texture(rng, h, w, blur_px=1.5)
    for _ in range(n_frames):
        img = background.copy()
        img[y : y + h, x : x + w] = target
        yield img, (x, y, w, h)
        if not 0 <= x + vx <= width - w:
            vx = -vx
        if not 0 <= y + vy <= height - h:
            vy = -vy
        x, y = x + vx, y + vy


def make_frames(
    n_frames: int = 20,
    size: tuple[int, int] = (160, 120),
    box: tuple[float, float, float, float] = (40.0, 30.0, 24.0, 32.0),
    velocity_px: tuple[float, float] = (2.0, 1.0),
    seed: int = 0,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames of a target translating at constant velocity, with its 0-based boxes.

    Parameters
    ----------
    n_frames : int
        Number of frames.
    size : (width, height)
        Frame size, px.
    box : (x, y, w, h)
        Target box in the first frame, 0-based px (integers keep the drawing exact).
    velocity_px : (vx, vy)
        Displacement per frame, px (integer for exact boxes); the target bounces off
        the image borders.
    seed : int
        Seed of the textures.

    Returns
    -------
    frames : list of numpy.ndarray, uint8 H×W×3
    gt : numpy.ndarray, shape (n_frames, 4), 0-based ``x, y, w, h``
    """
    pairs = list(iter_frames(n_frames, size, box, velocity_px, seed))
    return [f for f, _ in pairs], np.array([b for _, b in pairs], dtype=np.float64).reshape(-1, 4)


def write_otb_sequence(
    root: str | pathlib.Path,
    name: str = "synthetic",
    n_frames: int = 20,
    size: tuple[int, int] = (160, 120),
    seed: int = 0,
    separator: str = ",",
    image_ext: str = ".png",
    **motion,
) -> pathlib.Path:
    """Write ``root/name/img/0001.png ...`` + ``groundtruth_rect.txt`` (1-based) and return the folder.

    ``motion`` goes to ``make_frames`` (``box``, ``velocity_px``).
    """
    seq = pathlib.Path(root) / name
    (seq / "img").mkdir(parents=True, exist_ok=True)
    gt = []
    for i, (img, b) in enumerate(iter_frames(n_frames, size, seed=seed, **motion), start=1):
        if not cv2.imwrite(str(seq / "img" / f"{i:04d}{image_ext}"), img):
            raise OSError(f"cannot write {seq / 'img'}")
        gt.append(b)
    lines = [separator.join(f"{v + (1 if k < 2 else 0):g}" for k, v in enumerate(row)) for row in gt]
    (seq / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return seq


def write_video(path: str | pathlib.Path, frames: list[np.ndarray], fps: float = 10.0) -> pathlib.Path:
    """Write ``frames`` as an mp4v .mp4 (or MJPG .avi) file and return its path."""
    path = pathlib.Path(path)
    fourcc = "MJPG" if path.suffix.lower() == ".avi" else "mp4v"
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write {path} with codec {fourcc}")
    try:
        for img in frames:
            writer.write(img)
    finally:
        writer.release()
    return path
