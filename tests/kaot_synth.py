"""Generated test data for the KAOT tests: textured scenes with a moving textured target."""

from __future__ import annotations

import cv2
import numpy as np


def textured_background(rows: int, cols: int, seed: int, blur: float = 4.0) -> np.ndarray:
    """Smooth random colour texture, uint8 (rows, cols, 3), values in ~40..200."""
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8), (0, 0), blur)
    return cv2.normalize(bg, None, 40, 200, cv2.NORM_MINMAX)


def moving_blob_sequence(
    n_frames: int = 30,
    size: tuple[int, int] = (240, 320),
    box: tuple[float, float, float, float] = (60.0, 80.0, 40.0, 60.0),
    velocity_px: tuple[float, float] = (3.0, 1.5),
    seed: int = 0,
    occlude: range | None = None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """A textured w×h target moving over a textured background.

    Returns BGR frames and the (n, 4) ground-truth boxes (x, y, w, h), 0-based. During the
    frames in ``occlude`` the target is not drawn (the scene shows background only).
    """
    rng = np.random.default_rng(seed + 1)
    rows, cols = size
    bg = textured_background(rows, cols, seed)
    x0, y0, w, h = box
    wi, hi = int(w), int(h)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (hi, wi, 3), dtype=np.uint8), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    frames, gts = [], []
    for k in range(n_frames):
        x = x0 + velocity_px[0] * k + 5.0 * np.sin(k / 4.0)
        y = y0 + velocity_px[1] * k
        m = np.float32([[1, 0, x], [0, 1, y]])
        if occlude is not None and k in occlude:
            frame = bg.copy()
        else:
            warped = cv2.warpAffine(tex, m, (cols, rows), flags=cv2.INTER_LINEAR)
            alpha = cv2.warpAffine(np.ones((hi, wi), np.float32), m, (cols, rows))[..., None]
            frame = (bg * (1.0 - alpha) + warped * alpha).astype(np.uint8)
        frames.append(frame)
        gts.append((x, y, w, h))
    return frames, np.array(gts, dtype=np.float64)


def gray_cells(patches: np.ndarray, kinds, cell: int) -> np.ndarray:
    """A minimal feature extractor for tests: one gray channel, cell-averaged, in [−0.5, 0.5].

    Same contract as ``tracker.features.extract``: (n, S, S[, 3]) uint8 → (n, 1, S/c, S/c).
    """
    p = patches.astype(np.float32)
    if p.ndim == 4:
        p = p @ np.array([0.114, 0.587, 0.299], np.float32)  # BGR weights
    n, s, _ = p.shape
    f = s // cell
    g = p[:, : f * cell, : f * cell].reshape(n, f, cell, f, cell).mean(axis=(2, 4))
    return (g / 255.0 - 0.5)[:, None].astype(np.float32)
