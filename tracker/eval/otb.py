"""Reader for the OTB sequence layout: ``NAME/img/*.jpg`` + ``NAME/groundtruth_rect.txt``.

The files hold 1-based ``x, y, w, h`` (the MATLAB toolkit's convention); this loader is the
one place that converts them to the project's 0-based boxes.
"""

from __future__ import annotations

import pathlib
import re
from dataclasses import dataclass

import numpy as np

__all__ = ["Sequence", "SequenceError", "read_boxes", "load_otb"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


class SequenceError(ValueError):
    """A sequence on disk cannot be read; the message names the sequence and line."""


@dataclass(frozen=True)
class Sequence:
    """A tracking sequence: frame paths and 0-based ground-truth boxes (n, 4), NaN = absent."""

    name: str
    frames: tuple[pathlib.Path, ...]
    gt: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)


def read_boxes(path: pathlib.Path, one_based: bool = True) -> np.ndarray:
    """Read a box file (comma, tab or space separated; NaN rows allowed) as (n, 4) float64.

    With ``one_based`` the boxes are shifted to 0-based pixel coordinates.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: box file not found")
    rows: list[list[float]] = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        fields = [f for f in re.split(r"[,\s]+", line.strip()) if f]
        if len(fields) != 4:
            raise SequenceError(f"{path}:{lineno}: expected 4 values x,y,w,h, got {len(fields)}")
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            raise SequenceError(f"{path}:{lineno}: not a number in {line.strip()!r}") from exc
        rows.append(values)
    if not rows:
        raise SequenceError(f"{path}: no boxes")
    boxes = np.array(rows, dtype=np.float64)
    if one_based:
        boxes[:, :2] -= 1.0
    return boxes


def load_otb(seq_dir: str | pathlib.Path) -> Sequence:
    """Load one sequence in the OTB layout."""
    seq_dir = pathlib.Path(seq_dir)
    img_dir = seq_dir / "img"
    if not img_dir.is_dir():
        raise SequenceError(f"{seq_dir}: no img/ folder (expected the OTB layout NAME/img/*.jpg)")
    frames = tuple(sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))
    if not frames:
        raise SequenceError(f"{seq_dir}: img/ holds no images")
    gt = read_boxes(seq_dir / "groundtruth_rect.txt")
    if len(gt) != len(frames):
        raise SequenceError(
            f"{seq_dir.name}: {len(frames)} frames but {len(gt)} ground-truth boxes"
        )
    return Sequence(seq_dir.name, frames, gt)
