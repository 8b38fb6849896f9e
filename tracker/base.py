"""The tracker interface shared by every tracker in this package.

Conventions (ARCHITECTURE.md): boxes are ``Box(x, y, w, h)`` in pixels, float, with
(x, y) the 0-based top-left corner; images are ``numpy.ndarray`` uint8, H×W×3 BGR or
H×W gray.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Box",
    "TrackResult",
    "Tracker",
    "TrackerError",
    "BadFrameError",
    "BadBoxError",
    "check_frame",
    "check_init_box",
]


class TrackerError(ValueError):
    """Base class of the errors a tracker raises on input it cannot use."""


class BadFrameError(TrackerError):
    """The frame is not an image the tracker can read (dtype, shape, size change)."""


class BadBoxError(TrackerError):
    """The initial box is empty, degenerate, not finite, or outside the image."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in pixels.

    Attributes
    ----------
    x, y : float
        Top-left corner, 0-based pixel coordinates (x = column, y = row).
    w, h : float
        Width (columns) and height (rows) in pixels.
    """

    x: float
    y: float
    w: float
    h: float

    @classmethod
    def from_center(cls, cx: float, cy: float, w: float, h: float) -> Box:
        """Box of size ``w``×``h`` whose centre is at column ``cx``, row ``cy``.

        The centre of a box is ``(x + (w - 1)/2, y + (h - 1)/2)``: pixel centres lie on
        integers, so a 1-px box at x = 5 has its centre at 5.
        """
        return cls(cx - (w - 1) / 2.0, cy - (h - 1) / 2.0, w, h)

    @property
    def cx(self) -> float:
        return self.x + (self.w - 1) / 2.0

    @property
    def cy(self) -> float:
        return self.y + (self.h - 1) / 2.0

    @property
    def area(self) -> float:
        return max(self.w, 0.0) * max(self.h, 0.0)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.w, self.h))

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.w, self.h)

    def iou(self, other: Box) -> float:
        """Intersection over union (0 for disjoint or empty boxes)."""
        ix = min(self.x + self.w, other.x + other.w) - max(self.x, other.x)
        iy = min(self.y + self.h, other.y + other.h) - max(self.y, other.y)
        inter = max(ix, 0.0) * max(iy, 0.0)
        union = self.area + other.area - inter
        return inter / union if union > 0 else 0.0

    def clipped(self, width: int, height: int) -> Box:
        """The part of the box inside a ``width``×``height`` image (may be empty)."""
        x0, y0 = max(self.x, 0.0), max(self.y, 0.0)
        x1, y1 = min(self.x + self.w, float(width)), min(self.y + self.h, float(height))
        return Box(x0, y0, max(x1 - x0, 0.0), max(y1 - y0, 0.0))


@dataclass(frozen=True)
class TrackResult:
    """What a tracker reports for one frame.

    Attributes
    ----------
    box : Box
        The estimate in this frame.
    confidence : float
        0..1, calibrated so that one threshold separates tracked from lost frames.
    score : float
        The raw peak value of the response (tracker-specific units).
    """

    box: Box
    confidence: float
    score: float


@runtime_checkable
class Tracker(Protocol):
    """A single-object visual tracker."""

    def init(self, frame: np.ndarray, box: Box) -> None:
        """Start tracking the object inside ``box`` of ``frame``, afresh: nothing from before
        the call changes what follows it (the application's warm-up and the pipelined
        loop's tracking ahead rely on that)."""
        ...

    def update(self, frame: np.ndarray) -> TrackResult:
        """Locate the object in the next frame."""
        ...


def check_frame(frame: object, expected_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Validate a frame and return it as a uint8 H×W or H×W×3 array.

    4-channel (BGRA) frames lose their alpha channel; H×W×1 frames become H×W.

    Raises
    ------
    BadFrameError
        If the frame is not a non-empty uint8 image, or its size differs from
        ``expected_shape`` (the first frame's H×W).
    """
    if not isinstance(frame, np.ndarray):
        raise BadFrameError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise BadFrameError(f"frame must be uint8, got dtype {frame.dtype}")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    elif frame.ndim == 3 and frame.shape[2] == 4:
        frame = frame[:, :, :3]
    if not (frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] == 3)):
        raise BadFrameError(
            f"frame must be H×W (gray) or H×W×3 (BGR), got shape {frame.shape}"
        )
    if frame.shape[0] < 2 or frame.shape[1] < 2:
        raise BadFrameError(f"frame is empty or too small: shape {frame.shape}")
    if expected_shape is not None and frame.shape[:2] != tuple(expected_shape[:2]):
        raise BadFrameError(
            f"frame size changed from {expected_shape[1]}×{expected_shape[0]} "
            f"to {frame.shape[1]}×{frame.shape[0]}; re-initialise the tracker"
        )
    return frame


def check_init_box(box: object, frame_shape: tuple[int, ...], min_side_px: float = 2.0) -> Box:
    """Validate an initial box against the first frame and return it as a ``Box``.

    A box may stick out of the image (replicate padding handles that) but must overlap it.

    Raises
    ------
    BadBoxError
        If the box is not finite, smaller than ``min_side_px`` on a side, or does not
        overlap the image.
    """
    if isinstance(box, Box):
        b = box
    else:
        try:
            x, y, w, h = (float(v) for v in box)  # type: ignore[union-attr]
        except (TypeError, ValueError) as exc:
            raise BadBoxError(f"box must be (x, y, w, h), got {box!r}") from exc
        b = Box(x, y, w, h)
    if not b.is_finite():
        raise BadBoxError(f"box has a non-finite value: {b}")
    if b.w < min_side_px or b.h < min_side_px:
        raise BadBoxError(f"box is too small ({b.w:g}×{b.h:g} px, minimum {min_side_px:g} px a side)")
    rows, cols = frame_shape[:2]
    if b.clipped(cols, rows).area <= 0:
        raise BadBoxError(f"box {b} lies outside the {cols}×{rows} image")
    return b
