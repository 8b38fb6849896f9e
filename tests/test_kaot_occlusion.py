"""KAOT under a full occlusion: with ``update_min_confidence`` and the
``update_resume_confidence`` hysteresis (the follow application's setting) the model is frozen
while the target is hidden behind a textured occluder, and the unchanged filter finds the target
again when it comes out (issue 6)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.kaot_synth import moving_blob_sequence
from tracker.base import Box
from tracker.kaot import KaotParams, KaotTracker

N_FRAMES = 70
BOX = (40.0, 70.0, 30.0, 44.0)
VELOCITY = (2.0, 0.3)
BAND_X = (100, 160)  # the occluder's columns; the target (30 px wide) is fully hidden inside
APP = {"update_min_confidence": 0.5, "update_resume_confidence": 0.8}  # follow.app's setting


def _occluded_sequence():
    """The moving target passing behind a static, textured vertical band (a tree in front)."""
    frames, boxes = moving_blob_sequence(n_frames=N_FRAMES, size=(200, 260), box=BOX,
                                         velocity_px=VELOCITY, seed=7)
    rng = np.random.default_rng(99)
    band = cv2.GaussianBlur(rng.integers(0, 256, (200, BAND_X[1] - BAND_X[0], 3), dtype=np.uint8),
                            (0, 0), 2.0)
    out = []
    for f in frames:
        f = f.copy()
        f[:, BAND_X[0]:BAND_X[1]] = band
        out.append(f)
    hidden = np.array([b[0] >= BAND_X[0] and b[0] + b[2] <= BAND_X[1] for b in boxes])
    return out, boxes, hidden


def _run(params: KaotParams):
    frames, boxes, hidden = _occluded_sequence()
    trk = KaotTracker(params)
    trk.init(frames[0], tuple(boxes[0]))
    rows = []
    for k in range(1, N_FRAMES):
        before = trk.filter_spectrum
        res = trk.update(frames[k])
        learned = not np.array_equal(before, trk.filter_spectrum)
        rows.append((k, res, learned, trk.learning_frozen))
    return rows, boxes, hidden


@pytest.fixture(scope="module")
def app_run():
    return _run(KaotParams.measured().with_overrides(**APP))


def test_sequence_hides_the_target_for_several_frames():
    _, _, hidden = _occluded_sequence()
    assert hidden.sum() >= 8
    assert not hidden[0] and not hidden[-1]


def test_model_is_not_updated_while_the_target_is_hidden(app_run):
    rows, _, hidden = app_run
    hidden_rows = [r for r in rows if hidden[r[0]]]
    assert hidden_rows
    assert all(r[1].confidence < 0.8 for r in hidden_rows)
    # Every hidden frame after the first low-confidence one is not learned.
    first = next(i for i, r in enumerate(hidden_rows) if r[3])
    assert first <= 1  # frozen from (about) the first hidden frame
    assert all(r[3] and not r[2] for r in hidden_rows[first:])


def test_tracker_re_finds_the_target_after_the_occlusion(app_run):
    rows, boxes, hidden = app_run
    last_hidden = max(k for k in range(N_FRAMES) if hidden[k])
    # Found again within 10 frames of coming out from behind the band (it is half hidden for
    # the first few), then tracked and learned to the end.
    found = next(r[0] for r in rows if r[0] > last_hidden and r[1].confidence >= 0.5)
    assert found <= last_hidden + 10
    for k, res, learned, frozen in rows[found - 1:]:
        assert res.box.iou(Box(*boxes[k])) > 0.5, (k, res.box, boxes[k])
        assert res.confidence >= 0.5 and learned and not frozen


def test_hysteresis_resumes_only_on_a_confident_frame():
    p = KaotParams.measured().with_overrides(**APP)
    trk = KaotTracker(p)
    assert [trk._learning_frozen(c) for c in (0.9, 0.4, 0.6, 0.79, 0.8, 0.6)] == [
        False, True, True, True, False, False]


def test_confidence_while_hidden_stays_below_the_tracked_threshold(app_run):
    rows, _, hidden = app_run
    assert all(r[1].confidence < 0.5 for r in rows if hidden[r[0]])


def test_without_the_threshold_every_frame_is_learned():
    rows, _, _ = _run(KaotParams.measured())
    assert all(r[2] and not r[3] for r in rows)
