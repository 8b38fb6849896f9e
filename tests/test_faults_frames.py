"""The fault-injecting frame source (``sim.faults.FaultyFrames``) and what the tracker does with
each fault: a result or a typed ``TrackerError`` — never a crash deep in numpy or OpenCV — and
a tracker that still works on the good frames after the fault."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tracker
from sim.faults import FRAME_FAULT_KINDS, FaultyFrames, FrameFault, occlude_box
from tests.kaot_synth import moving_blob_sequence
from tracker.base import TrackerError, check_frame

FPS = 10.0


@pytest.fixture(scope="module")
def sequence():
    frames, boxes = moving_blob_sequence(n_frames=24, size=(160, 200), box=(50.0, 40.0, 30.0, 44.0),
                                         velocity_px=(2.0, 1.0), seed=4)
    return frames, boxes


def _timed(frames):
    return [(f, k / FPS) for k, f in enumerate(frames)]


def test_no_faults_passes_every_frame_through(sequence):
    frames, _ = sequence
    out = list(FaultyFrames(_timed(frames)))
    assert len(out) == len(frames) and all(a[0] is b for a, b in zip(out, frames, strict=True))


def test_freeze_repeats_the_last_good_picture_with_new_times(sequence):
    frames, _ = sequence
    out = list(FaultyFrames(_timed(frames), [FrameFault("freeze", 0.5, 1.0)]))
    frozen = [f for f, t in out if 0.5 <= t < 1.0]
    assert len(frozen) == 5 and all(f is frames[4] for f in frozen)
    assert [t for _, t in out] == [k / FPS for k in range(len(frames))]


def test_stall_delivers_nothing_in_its_window_and_extra_fields_pass_through(sequence):
    frames, boxes = sequence
    src = [(f, k / FPS, boxes[k]) for k, f in enumerate(frames)]
    ff = FaultyFrames(src, [FrameFault("stall", 0.5, 1.5)])
    out = list(ff)
    times = [t for _, t, _ in out]
    assert max(b - a for a, b in zip(times, times[1:], strict=False)) == pytest.approx(1.1)
    assert ff.counts["stall"] == 10 and ff.delivered == len(frames) - 10
    assert all(np.array_equal(b, boxes[round(t * FPS)]) for _, t, b in out)


def test_drop_rate_is_seeded(sequence):
    frames, _ = sequence
    a = [t for _, t in FaultyFrames(_timed(frames), [FrameFault("drop", 0.0, rate=0.5)], seed=1)]
    b = [t for _, t in FaultyFrames(_timed(frames), [FrameFault("drop", 0.0, rate=0.5)], seed=1)]
    assert a == b and 4 <= len(a) <= 20


def test_occlusion_paints_over_the_target_with_background(sequence):
    frames, boxes = sequence
    box = boxes[5]
    out = occlude_box(frames[5], box)
    x, y, w, h = (int(round(v)) for v in box)
    assert not np.array_equal(out[y:y + h, x:x + w], frames[5][y:y + h, x:x + w])
    assert np.array_equal(out[:, 120:], frames[5][:, 120:])  # the rest untouched
    with pytest.raises(ValueError, match="target_box"):
        FaultyFrames(_timed(frames), [FrameFault("occlude", 0.0)])


@pytest.mark.parametrize("kwargs", [dict(kind="melt", start_s=0.0), dict(kind="drop", start_s=2.0, end_s=1.0),
                                    dict(kind="drop", start_s=0.0, rate=2.0)])
def test_bad_frame_fault_definitions_are_a_clear_error(kwargs):
    with pytest.raises(ValueError):
        FrameFault(**kwargs)


@pytest.mark.parametrize("kind", sorted(FRAME_FAULT_KINDS))
def test_tracker_answers_every_frame_fault_with_a_result_or_a_typed_error(sequence, kind):
    frames, boxes = sequence
    trk = tracker.create("kaot")
    trk.init(frames[0], tuple(boxes[0]))
    src = [(f, k / FPS) for k, f in enumerate(frames) if k > 0]
    faults = [FrameFault(kind, 0.4, 1.4)]
    ff = FaultyFrames(src, faults, seed=3, target_box=lambda t: boxes[round(t * FPS)])
    outcomes = []
    for frame, t in ff:
        try:
            r = trk.update(frame)
        except TrackerError as exc:  # typed, with a message that says what is wrong
            assert str(exc)
            outcomes.append((t, "error", type(exc).__name__))
            continue
        assert math.isfinite(r.confidence) and 0.0 <= r.confidence <= 1.0
        assert r.box.is_finite() and r.box.w > 0 and r.box.h > 0
        outcomes.append((t, "result", r.confidence))
    after = [o for o in outcomes if o[0] >= 1.4]
    assert after and all(o[1] == "result" for o in after), outcomes  # still tracking afterwards
    if kind in ("garbage", "wrong_dtype", "odd_size"):
        assert all(o[1] == "error" for o in outcomes if 0.4 <= o[0] < 1.4)
    if kind in ("black", "noise"):
        hit = [o for o in outcomes if 0.4 <= o[0] < 1.4]
        assert all(o[1] == "result" and o[2] < 0.5 for o in hit), hit  # "not tracked"


@pytest.mark.parametrize("kind", ["garbage", "wrong_dtype", "odd_size", "odd_layout"])
def test_check_frame_gives_a_typed_answer_for_every_bad_frame(sequence, kind):
    frames, _ = sequence
    ff = FaultyFrames(_timed(frames * 3), [FrameFault(kind, 0.0)], seed=9)
    for frame, _t in ff:
        try:
            out = check_frame(frame, frames[0].shape)
        except TrackerError:
            continue
        assert out.dtype == np.uint8 and out.shape[:2] == frames[0].shape[:2]
