"""Test-only trackers for the evaluation tests (importable by spawned worker processes
as ``eval_fakes:NAME``, since the workers get the test process's ``sys.path``)."""

from __future__ import annotations

import os

from tracker.base import Box, TrackResult, check_frame, check_init_box


class StillTracker:
    """Reports the initial box on every frame, with a fixed confidence."""

    def __init__(self, confidence: float = 0.75) -> None:
        self.confidence = confidence
        self.box: Box | None = None

    def init(self, frame, box: Box) -> None:
        frame = check_frame(frame)
        self.box = check_init_box(box, frame.shape)

    def update(self, frame) -> TrackResult:
        check_frame(frame)
        return TrackResult(self.box, self.confidence, 2 * self.confidence)


class ShiftTracker(StillTracker):
    """Moves its box ``dx`` px right per frame; every ``bad_every``-th output is invalid."""

    def __init__(self, dx: float = 1.0, bad_every: int = 0) -> None:
        super().__init__(1.0)
        self.dx, self.bad_every, self.k = dx, bad_every, 0

    def update(self, frame):
        self.k += 1
        if self.bad_every and self.k % self.bad_every == 0:
            return TrackResult(Box(float("nan"), 0.0, 1.0, 1.0), 0.0, 0.0)
        b = self.box
        self.box = Box(b.x + self.dx, b.y, b.w, b.h)
        return TrackResult(self.box, 1.0, 1.0)


class CrashingTracker(StillTracker):
    """Raises on update number ``after``."""

    def __init__(self, after: int = 3) -> None:
        super().__init__()
        self.after, self.k = after, 0

    def update(self, frame):
        self.k += 1
        if self.k >= self.after:
            raise RuntimeError(f"tracker bug on update {self.k}")
        return super().update(frame)


class DyingTracker(StillTracker):
    """Kills its process on the second update (like a crash inside a C++ tracker)."""

    def update(self, frame):
        if self.box is not None and getattr(self, "_seen", False):
            os._exit(3)
        self._seen = True
        return super().update(frame)


class ThreadEnvTracker(StillTracker):
    """Reports its process's OPENBLAS_NUM_THREADS as confidence and cv2's thread count as score."""

    def update(self, frame):
        import cv2

        r = super().update(frame)
        blas = float(os.environ.get("OPENBLAS_NUM_THREADS", "0"))
        return TrackResult(r.box, blas, float(cv2.getNumThreads()))
