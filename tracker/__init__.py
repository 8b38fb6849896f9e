"""Visual trackers behind one interface: KAOT (with BACF presets) and OpenCV adapters.

>>> import tracker
>>> t = tracker.create("kaot")          # doctest: +SKIP
>>> t.init(frame0, tracker.Box(100, 80, 40, 80))  # doctest: +SKIP
>>> result = t.update(frame1)           # doctest: +SKIP
"""

from tracker.base import (
    BadBoxError,
    BadFrameError,
    Box,
    Tracker,
    TrackerError,
    TrackResult,
)
from tracker.registry import UnknownTrackerError, available, create, register

__all__ = [
    "Box",
    "TrackResult",
    "Tracker",
    "TrackerError",
    "BadFrameError",
    "BadBoxError",
    "UnknownTrackerError",
    "create",
    "available",
    "register",
]
