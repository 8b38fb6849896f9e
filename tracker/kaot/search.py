"""Where to look: a constant-velocity motion prior and confidence-driven re-detection.

Both are additions to KAOT (the paper searches one window around the last position,
kaot-spec.md §6.1). At 10 frames/s a drone-view target moves a large part of its own size
between frames; a correlation filter only answers reliably near the window centre (the Hann
window and the zero padding of the support both fade the edges), so

* the **motion prior** centres the search window on ``pos + gain·v``, with ``v`` an
  exponentially smoothed per-frame displacement (px/frame), and
* **re-detection** runs, when the chosen response's peak-to-sidelobe ratio (PSR) falls below
  a threshold, the same filter on a ring of 8 extra windows around the search centre and
  moves there if one of them gives both a higher peak and a higher PSR.

All functions are pure; the tracker holds the velocity.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ring_offsets", "smoothed_velocity", "predicted_centre"]


def ring_offsets(radius_px: float) -> np.ndarray:
    """Offsets (row, col) of 8 windows on a ring of ``radius_px`` around the centre.

    The four axis neighbours at ``radius_px`` and the four diagonals at ``radius_px`` along
    each axis (a square ring, so the union of windows tiles a 3×3 block when the radius
    is one window side). Returns (8, 2) float64.
    """
    r = float(radius_px)
    if not math.isfinite(r) or r <= 0.0:
        raise ValueError(f"radius_px must be a positive finite number, got {radius_px!r}")
    d = np.array([(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)], float)
    return d * r


def smoothed_velocity(velocity: np.ndarray, step: np.ndarray, smoothing: float) -> np.ndarray:
    """Exponential smoothing v ← (1 − a)·v + a·step of the per-frame displacement (px)."""
    a = float(smoothing)
    return (1.0 - a) * np.asarray(velocity, dtype=np.float64) + a * np.asarray(step, dtype=np.float64)


def predicted_centre(pos: np.ndarray, velocity: np.ndarray, gain: float) -> np.ndarray:
    """Search centre ``pos + gain·velocity`` (row, col), px, float64."""
    return np.asarray(pos, dtype=np.float64) + float(gain) * np.asarray(velocity, dtype=np.float64)
