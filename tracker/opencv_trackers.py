"""OpenCV's trackers (CSRT, KCF, MIL) behind the project's ``Tracker`` interface.

These are the baselines a user could pick instead of KAOT. MIL is in every OpenCV build;
CSRT and KCF live only in ``opencv-contrib-python-headless``, which must *replace*
``opencv-python-headless`` in an environment (both ship the same ``cv2/`` folder, and
installing the plain wheel after the contrib one silently removes CSRT and KCF;
performance-notes.md, "OpenCV 5.1"). They are registered only where the installed ``cv2``
has them; asking for them otherwise raises ``UnknownTrackerError`` naming the package.

Confidence
----------
OpenCV reports only a success flag per frame, so ``TrackResult.confidence`` (and
``score``) is 1.0 when ``update`` reports success and 0.0 when it reports failure. On
failure the adapter keeps the previous box, which is what the OTB protocol does with an
invalid output. KCF's failure is its "give-up" test: the response peak below
``detect_thresh`` (0.5 in OpenCV); ``KcfParams(give_up=False)`` disables it so that KCF
always follows its peak (the way the data README measured it).

Boxes are handed to OpenCV as integer pixel rectangles clipped to the image (MIL crashes
on an initial box that sticks out of the frame).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from tracker.base import BadBoxError, Box, TrackResult, check_frame, check_init_box
from tracker.registry import UnknownTrackerError, register

__all__ = [
    "CONTRIB_PACKAGE",
    "KcfParams",
    "OpenCvTracker",
    "has_contrib_trackers",
    "create_csrt",
    "create_kcf",
    "create_mil",
]

_log = logging.getLogger(__name__)

#: The wheel that provides CSRT and KCF (it replaces opencv-python-headless).
CONTRIB_PACKAGE = "opencv-contrib-python-headless"

_MISSING_CONTRIB = (
    "OpenCV tracker {name!r} is not in the installed cv2 {version} (it is only in "
    f"{CONTRIB_PACKAGE}). Install that package *instead of* opencv-python-headless: "
    f"pip uninstall opencv-python-headless && pip install {CONTRIB_PACKAGE} "
    "(both wheels share the cv2 folder and must not be installed side by side)."
)


def has_contrib_trackers() -> bool:
    """True when the installed ``cv2`` has CSRT and KCF (the contrib build)."""
    return hasattr(cv2, "TrackerCSRT") and hasattr(cv2, "TrackerKCF")


@dataclass(frozen=True)
class KcfParams:
    """Options of the KCF adapter beyond OpenCV's own ``TrackerKCF_Params``.

    Attributes
    ----------
    give_up : bool
        True (OpenCV's behaviour): a frame whose response peak is below
        ``detect_thresh`` is reported as a failure and the box stays where it was — on
        fast motion KCF then often freezes for the rest of the sequence. False: the
        threshold is disabled and KCF always moves to its peak.
    detect_thresh : float
        Peak value under which KCF gives up (unitless correlation response, 0..1);
        default 0.5 is OpenCV's. Ignored when ``give_up`` is False.
    """

    give_up: bool = True
    detect_thresh: float = 0.5


@dataclass
class _State:
    shape: tuple[int, ...] | None = None
    box: Box | None = None
    failures: int = field(default=0)


class OpenCvTracker:
    """One OpenCV ``cv2.Tracker`` behind the project's ``Tracker`` interface.

    Parameters
    ----------
    name : str
        The tracker's name (for messages).
    make : callable
        ``make() -> cv2.Tracker``; called on every ``init`` (OpenCV's trackers cannot be
        re-initialised reliably).
    """

    def __init__(self, name: str, make) -> None:
        self.name = name
        self._make = make
        self._tracker = None
        self._state = _State()

    @property
    def failures(self) -> int:
        """Frames since ``init`` on which OpenCV reported failure (or raised)."""
        return self._state.failures

    def init(self, frame: np.ndarray, box: Box) -> None:
        frame = check_frame(frame)
        b = check_init_box(box, frame.shape)
        rect = _to_rect(b, frame.shape)
        if rect[2] < 2 or rect[3] < 2:
            raise BadBoxError(f"{self.name}: box {b} has less than 2×2 px inside the image")
        self._tracker = self._make()
        try:
            self._tracker.init(_bgr(frame), rect)
        except cv2.error as exc:
            raise BadBoxError(f"{self.name}: OpenCV refused the initial box {rect}: {exc}") from exc
        self._state = _State(shape=frame.shape, box=b)

    def update(self, frame: np.ndarray) -> TrackResult:
        if self._tracker is None or self._state.box is None:
            raise RuntimeError(f"{self.name}: update() called before init()")
        frame = check_frame(frame, expected_shape=self._state.shape)
        try:
            ok, rect = self._tracker.update(_bgr(frame))
        except cv2.error as exc:
            # A tracker that throws on one frame (e.g. its window left the image) has lost
            # the target; report it as a failure rather than stopping the caller.
            _log.warning("%s: OpenCV raised in update(), reported as lost: %s", self.name, exc)
            ok, rect = False, None
        if ok and rect is not None:
            new = Box(*(float(v) for v in rect))
            if new.w > 0 and new.h > 0 and new.is_finite():
                self._state.box = new
                return TrackResult(new, 1.0, 1.0)
        self._state.failures += 1
        return TrackResult(self._state.box, 0.0, 0.0)


def _bgr(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.ndim == 2 else frame


def _to_rect(b: Box, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    c = b.clipped(shape[1], shape[0])
    x0, y0 = int(round(c.x)), int(round(c.y))
    x1 = min(int(round(c.x + c.w)), shape[1])
    y1 = min(int(round(c.y + c.h)), shape[0])
    return (x0, y0, max(x1 - x0, 0), max(y1 - y0, 0))


def _opencv_params(params_cls, name: str, options: dict):
    """An OpenCV ``*_Params`` object with ``options`` set; unknown names are an error."""
    p = params_cls()
    known = sorted(a for a in dir(p) if not a.startswith("_"))
    for key, value in options.items():
        if key not in known:
            raise TypeError(f"{name}: unknown parameter {key!r}; OpenCV's are: {', '.join(known)}")
        setattr(p, key, value)
    return p


def create_mil(**options) -> OpenCvTracker:
    """OpenCV's MIL tracker; ``options`` are ``cv2.TrackerMIL_Params`` fields."""
    p = _opencv_params(cv2.TrackerMIL_Params, "mil", options)
    return OpenCvTracker("mil", lambda: cv2.TrackerMIL_create(p))


def create_csrt(**options) -> OpenCvTracker:
    """OpenCV's CSRT (CSR-DCF); ``options`` are ``cv2.TrackerCSRT_Params`` fields."""
    if not hasattr(cv2, "TrackerCSRT"):
        raise UnknownTrackerError(_MISSING_CONTRIB.format(name="csrt", version=cv2.__version__))
    p = _opencv_params(cv2.TrackerCSRT_Params, "csrt", options)
    return OpenCvTracker("csrt", lambda: cv2.TrackerCSRT_create(p))


def create_kcf(give_up: bool = True, **options) -> OpenCvTracker:
    """OpenCV's KCF; ``give_up`` as in ``KcfParams``, other ``options`` are
    ``cv2.TrackerKCF_Params`` fields (``detect_thresh``, ``sigma``, ...)."""
    if not hasattr(cv2, "TrackerKCF"):
        raise UnknownTrackerError(_MISSING_CONTRIB.format(name="kcf", version=cv2.__version__))
    kcf = KcfParams(give_up=bool(give_up), detect_thresh=float(options.pop("detect_thresh", 0.5)))
    p = _opencv_params(cv2.TrackerKCF_Params, "kcf", options)
    # -inf: no response peak is below it, so KCF never reports failure.
    p.detect_thresh = kcf.detect_thresh if kcf.give_up else -math.inf
    return OpenCvTracker("kcf", lambda: cv2.TrackerKCF_create(p))


register("mil", create_mil, "OpenCV MIL (any OpenCV build; slow, ~60 ms/frame at 720p)")
# CSRT and KCF are registered even without the contrib build so that asking for them
# gives the message that names the missing package instead of "unknown tracker".
_suffix = "" if has_contrib_trackers() else f" — needs {CONTRIB_PACKAGE}, not installed"
register("csrt", create_csrt, "OpenCV CSRT (CSR-DCF, contrib build)" + _suffix)
register("kcf", create_kcf, "OpenCV KCF (contrib build; give_up=False disables its give-up test)" + _suffix)
