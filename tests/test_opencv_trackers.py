"""OpenCV tracker adapters: tracking, confidence convention, failure handling, contrib check."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import tracker
from tracker.base import BadFrameError, Box
from tracker.eval.synthetic import make_frames
from tracker.opencv_trackers import CONTRIB_PACKAGE, OpenCvTracker, has_contrib_trackers

needs_contrib = pytest.mark.skipif(
    not has_contrib_trackers(),
    reason=f"CSRT/KCF need {CONTRIB_PACKAGE} (installed instead of opencv-python-headless)",
)


def _centre_errors(trk, frames, gt):
    trk.init(frames[0], Box(*gt[0]))
    errs, confs = [], []
    for img, g in zip(frames[1:], gt[1:], strict=True):
        r = trk.update(img)
        errs.append(np.hypot(r.box.cx - (g[0] + (g[2] - 1) / 2), r.box.cy - (g[1] + (g[3] - 1) / 2)))
        confs.append(r.confidence)
    return np.array(errs), np.array(confs)


@pytest.mark.parametrize(
    "name", ["mil", pytest.param("csrt", marks=needs_contrib), pytest.param("kcf", marks=needs_contrib)]
)
def test_opencv_tracker_follows_a_slowly_moving_textured_target(name):
    frames, gt = make_frames(25, size=(200, 150), box=(60, 40, 32, 40), velocity_px=(2, 1), seed=3)
    errs, confs = _centre_errors(tracker.create(name), frames, gt)
    # Tracking, not lost: within a quarter of the 32-px target width on every frame (MIL
    # lags about one frame's motion behind, ~4 px here).
    assert errs.max() < 8.0, errs
    assert set(np.unique(confs)) <= {0.0, 1.0}


def test_mil_accepts_gray_frames_and_a_box_partly_outside():
    frames, gt = make_frames(6, size=(160, 120), box=(0, 10, 30, 30), velocity_px=(1, 0))
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    trk = tracker.create("mil")
    trk.init(gray[0], Box(-8.0, 10.0, 38.0, 30.0))
    r = trk.update(gray[1])
    assert r.confidence == 1.0 and r.box.w > 0


class _FakeCv:
    """Stands in for a cv2.Tracker: scripted update answers."""

    def __init__(self, answers):
        self.answers = list(answers)

    def init(self, frame, rect):
        self.rect = rect

    def update(self, frame):
        a = self.answers.pop(0)
        if isinstance(a, Exception):
            raise a
        return a


def test_failure_keeps_the_previous_box_with_zero_confidence():
    fake = _FakeCv([(True, (12, 10, 20, 20)), (False, (0, 0, 0, 0)), (True, (0, 0, 0, 0)),
                    cv2.error("window outside image"), (True, (14, 11, 20, 20))])
    trk = OpenCvTracker("fake", lambda: fake)
    img = np.zeros((60, 80, 3), np.uint8)
    trk.init(img, Box(10.4, 9.6, 20.0, 20.0))
    assert fake.rect == (10, 10, 20, 20)
    results = [trk.update(img) for _ in range(5)]
    assert [r.confidence for r in results] == [1.0, 0.0, 0.0, 0.0, 1.0]
    assert [r.box.as_tuple() for r in results[:4]] == [(12, 10, 20, 20)] * 4
    assert results[4].box == Box(14, 11, 20, 20)
    assert trk.failures == 3


def test_adapter_rejects_bad_use_clearly():
    trk = tracker.create("mil")
    with pytest.raises(RuntimeError, match="before init"):
        trk.update(np.zeros((50, 50, 3), np.uint8))
    trk.init(np.zeros((50, 50, 3), np.uint8), Box(5, 5, 10, 10))
    with pytest.raises(BadFrameError, match="size changed"):
        trk.update(np.zeros((40, 50, 3), np.uint8))
    with pytest.raises(TypeError, match="unknown parameter 'bogus'.*samplerSearchWinSize"):
        tracker.create("mil", bogus=1)


@pytest.mark.skipif(has_contrib_trackers(), reason="this cv2 has the contrib trackers")
@pytest.mark.parametrize("name", ["csrt", "kcf"])
def test_missing_contrib_build_names_the_package_to_install_instead(name):
    with pytest.raises(tracker.UnknownTrackerError, match=rf"{CONTRIB_PACKAGE}.*instead of\* opencv-python-headless"):
        tracker.create(name)


@needs_contrib
def test_kcf_gives_up_by_default_and_never_with_give_up_disabled():
    frames, gt = make_frames(8, size=(200, 150), box=(60, 40, 32, 40), velocity_px=(1, 0), seed=1)
    other, _ = make_frames(4, size=(200, 150), seed=99)  # a different scene: the peak collapses
    seq = frames[:5] + other
    stock = tracker.create("kcf")
    persistent = tracker.create("kcf", give_up=False)
    for trk in (stock, persistent):
        trk.init(seq[0], Box(*gt[0]))
    stock_conf = [stock.update(f).confidence for f in seq[1:]]
    persistent_conf = [persistent.update(f).confidence for f in seq[1:]]
    assert stock_conf[:4] == [1.0] * 4 and 0.0 in stock_conf[4:]
    assert persistent_conf == [1.0] * len(persistent_conf)
