"""The KAOT tracker end to end: presets, tracking, confidence, gray video, bad input (§10, T6–T8, T16)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kaot_synth import gray_cells, moving_blob_sequence, textured_background

import tracker
from tracker.base import BadBoxError, BadFrameError, Box
from tracker.kaot import (
    BadParamError,
    FeatureError,
    KaotParams,
    KaotTracker,
    NotInitialisedError,
    UnknownParamError,
)


def _features_or_skip():
    features = pytest.importorskip("tracker.features")
    return features.extract


def _centre_errors(boxes, gt):
    gt_c = gt[:, :2] + (gt[:, 2:] - 1) / 2
    b = np.array([[r.cx, r.cy] for r in boxes])
    return np.hypot(*(b - gt_c).T)


def _run(t, frames, gt):
    t.init(frames[0], Box(*gt[0]))
    results = [t.update(f) for f in frames[1:]]
    return results


# ----------------------------------------------------------------------------- presets


def test_registry_creates_kaot_and_bacf_from_their_presets():
    assert {"kaot", "kaot_paper", "bacf"} <= set(tracker.available())
    k = tracker.create("kaot_paper")
    b = tracker.create("bacf")
    assert isinstance(k, KaotTracker) and isinstance(b, KaotTracker)
    assert k.params == KaotParams.paper() and b.params == KaotParams.bacf()
    assert tracker.create("kaot").params == KaotParams.measured()
    assert b.params.gamma == 0.0 and b.params.context is False


def test_bacf_iccv17_preset_tracks_with_fhog_only_and_integer_positions():
    extract = _features_or_skip()
    assert "bacf_iccv17" in tracker.available()
    frames, gt = moving_blob_sequence(20, seed=0)
    seen = []

    def spy(patches, kinds, cell):
        seen.append(tuple(kinds))
        return extract(patches, kinds, cell)

    t = tracker.create("bacf_iccv17", feature_fn=spy)
    results = _run(t, frames, gt)
    assert set(seen) == {("fhog",)}
    assert t.params.admm_beta == 10.0 and t.params.newton_iterations == 50
    for r in results:
        assert r.box.x == int(r.box.x) and r.box.y == int(r.box.y)
    assert _centre_errors([r.box for r in results], gt[1:]).mean() < 2.0


def test_overrides_apply_to_the_preset_and_unknown_keys_are_named():
    t = tracker.create("kaot_paper", learning_rate=0.006, n_scales=3)
    assert t.params.learning_rate == 0.006 and t.params.n_scales == 3
    assert t.params.context is True
    with pytest.raises(UnknownParamError, match="learnig_rate"):
        tracker.create("kaot_paper", learnig_rate=0.01)
    with pytest.raises(BadParamError, match="n_scales"):
        tracker.create("kaot_paper", n_scales=4)
    with pytest.raises(BadParamError, match="gamma or as kappa"):
        tracker.create("kaot_paper", gamma=5.0, kappa=0.1)
    with pytest.raises(BadParamError, match="kappa"):
        tracker.create("kaot_paper", kappa=1.0)
    with pytest.raises(BadParamError, match="feature kind"):
        tracker.create("kaot_paper", features=("hog",))


def test_kappa_is_resolved_to_gamma_at_init_and_not_written_back():
    frames, gt = moving_blob_sequence(2)
    t = tracker.create("kaot_paper", kappa=0.05, feature_fn=gray_cells)
    t.init(frames[0], Box(*gt[0]))
    n = t.geometry.n_cells
    assert t.gamma == pytest.approx(0.05 * n / 0.95)
    assert t.gamma / (n + t.gamma) == pytest.approx(0.05)
    assert t.params.kappa == 0.05 and t.params.gamma == 20.0
    assert KaotParams.paper().resolved_gamma(n) == 20.0


def test_kaot_without_keyfilter_and_context_is_bit_identical_to_bacf():
    frames, gt = moving_blob_sequence(20, seed=3)
    a = _run(tracker.create("kaot_paper", gamma=0.0, context=False, feature_fn=gray_cells), frames, gt)
    b = _run(tracker.create("bacf", feature_fn=gray_cells), frames, gt)
    assert [r.box for r in a] == [r.box for r in b]
    assert [r.score for r in a] == [r.score for r in b]


def test_context_and_keyfilter_change_the_filter_of_kaot_relative_to_bacf():
    frames, gt = moving_blob_sequence(17, seed=4)
    k = tracker.create("kaot_paper", kappa=0.2, feature_fn=gray_cells)
    b = tracker.create("bacf", feature_fn=gray_cells)
    _run(k, frames, gt)
    _run(b, frames, gt)
    gk, gb = k.filter_spectrum, b.filter_spectrum
    rel = np.linalg.norm(gk - gb) / np.linalg.norm(gb)
    assert 1e-3 < rel < 1.0


# ----------------------------------------------------------------------------- tracking


@pytest.mark.parametrize("preset", ["kaot", "kaot_paper", "bacf"])
def test_tracks_a_moving_textured_blob_with_small_centre_error(preset):
    extract = _features_or_skip()
    frames, gt = moving_blob_sequence(30, seed=0)
    t = tracker.create(preset, features=("gray", "fhog"), feature_fn=extract)
    results = _run(t, frames, gt)
    err = _centre_errors([r.box for r in results], gt[1:])
    assert err.mean() < 1.5 and err.max() < 4.0
    assert all(0.0 <= r.confidence <= 1.0 for r in results)
    assert min(r.confidence for r in results) > 0.5


def test_tracks_with_the_minimal_gray_feature_too():
    frames, gt = moving_blob_sequence(30, seed=1, velocity_px=(-2.0, 2.5), box=(200.0, 40.0, 36.0, 50.0))
    results = _run(tracker.create("kaot_paper", feature_fn=gray_cells), frames, gt)
    err = _centre_errors([r.box for r in results], gt[1:])
    assert err.mean() < 2.0 and err.max() < 5.0


def test_confidence_drops_while_the_target_is_hidden():
    frames, gt = moving_blob_sequence(26, seed=2, occlude=range(18, 26))
    results = _run(tracker.create("kaot_paper", feature_fn=gray_cells), frames, gt)
    seen = [r.confidence for r in results[:16]]
    hidden = [r.confidence for r in results[18:]]
    assert min(seen) > 0.6
    assert max(hidden) < 0.4
    assert np.mean(hidden) < np.mean(seen) - 0.4


@pytest.mark.parametrize("shift", [(3, -5), (-8, 6), (12, 0)])
def test_translated_image_moves_the_estimate_by_the_translation(shift):
    extract = _features_or_skip()
    img = textured_background(480, 640, seed=5, blur=2.0)
    dy, dx = shift
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    moved = cv2.warpAffine(img, m, (640, 480), borderMode=cv2.BORDER_REPLICATE)
    t = tracker.create("bacf", features=("gray", "fhog"), feature_fn=extract)
    t.init(img, Box(300.0, 200.0, 40.0, 80.0))
    # detection measures the displacement from round⁺(pos), where the sample was taken (D16)
    before = np.floor(np.array([t.box.cy, t.box.cx]) + 0.5)
    r = t.update(moved)
    after = np.array([r.box.cy, r.box.cx])
    assert np.allclose(after - before, shift, atol=1.0)


def test_gray_looking_colour_video_uses_the_32_channel_stack_and_tracks():
    extract = _features_or_skip()
    frames, gt = moving_blob_sequence(12, seed=6)
    gray3 = [np.repeat(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)[:, :, None], 3, axis=2) for f in frames]
    t = tracker.create("kaot_paper", feature_fn=extract)
    results = _run(t, gray3, gt)
    assert t.feature_kinds == ("gray", "fhog")
    assert t.filter_spectrum.shape[0] == 32
    assert _centre_errors([r.box for r in results], gt[1:]).max() < 4.0
    # true 2-D gray frames give the same track as their R=G=B copies
    t2 = tracker.create("kaot_paper", feature_fn=extract)
    results2 = _run(t2, [f[:, :, 0].copy() for f in gray3], gt)
    assert [r.box for r in results2] == [r.box for r in results]


def test_colour_video_uses_all_requested_kinds():
    frames, gt = moving_blob_sequence(3)
    seen = []

    def spy(patches, kinds, cell):
        seen.append((patches.shape, tuple(kinds), cell))
        return gray_cells(patches, kinds, cell)

    t = tracker.create("kaot_paper", feature_fn=spy)
    t.init(frames[0], Box(*gt[0]))
    t.update(frames[1])
    assert seen[0][1] == ("gray", "fhog", "cn") and seen[0][2] == 4
    s = t.geometry.window_px
    assert seen[0][0] == (9, s, s, 3)  # frame 1: target + 8 context samples
    assert seen[1][0] == (5, s, s, 3)  # detection: 5 scales
    assert seen[2][0] == (1, s, s, 3)  # training, no context on frame 2


def test_reusing_the_detection_sample_for_training_changes_nothing():
    frames, gt = moving_blob_sequence(12, seed=9, velocity_px=(0.3, 0.2))
    calls = []

    def counting(patches, kinds, cell):
        calls.append(patches.shape[0])
        return gray_cells(patches, kinds, cell)

    a = _run(tracker.create("kaot_paper", feature_fn=counting), frames, gt)
    reused = calls.count(5) - calls.count(1)  # detections without a separate training sample
    b_tracker = tracker.create("kaot_paper", feature_fn=gray_cells)
    b_tracker._reuse_detection_sample = False
    b = _run(b_tracker, frames, gt)
    assert reused > 0
    assert [r.box for r in a] == [r.box for r in b]
    assert [r.score for r in a] == [r.score for r in b]


def test_a_second_feature_thread_changes_no_number_and_uses_the_helper():
    import threading

    extract = _features_or_skip()
    frames, gt = moving_blob_sequence(20, seed=4, velocity_px=(0.6, -0.4))
    threads = []

    def noting_thread(patches, kinds, cell):
        threads.append(threading.get_ident())
        return extract(patches, kinds, cell)

    one = tracker.create("kaot")
    two = tracker.create("kaot", feature_threads=2, feature_fn=noting_thread)
    a, b = _run(one, frames, gt), _run(two, frames, gt)  # frame 1 has all 8 context samples
    assert [(r.box, r.confidence, r.score) for r in a] == [(r.box, r.confidence, r.score) for r in b]
    np.testing.assert_array_equal(one.filter_spectrum, two.filter_spectrum)
    assert len(set(threads)) == 2  # the stacks were split between two threads
    with pytest.raises(BadParamError):
        KaotParams(feature_threads=3)


def test_training_in_the_background_changes_no_number_and_waits_before_a_reinit():
    import threading

    extract = _features_or_skip()
    frames, gt = moving_blob_sequence(24, seed=5, velocity_px=(0.5, 0.4))
    threads = set()

    def noting_thread(patches, kinds, cell):
        threads.add(threading.current_thread().name)
        return extract(patches, kinds, cell)

    one = tracker.create("kaot")
    two = tracker.create("kaot", train_in_background=True, feature_threads=2, feature_fn=noting_thread)
    for t in (one, two):
        t.init(frames[0], Box(*gt[0]))
    a, b = [], []
    for k, f in enumerate(frames[1:], start=1):
        if k == 12:  # a re-selection in the middle (the app's re-detection does this)
            for t in (one, two):
                t.init(f, Box(*gt[k]))
            continue
        a.append(one.update(f))
        b.append(two.update(f))
        if k == 6:  # reading the filter waits for the frame's training
            np.testing.assert_array_equal(one.filter_spectrum, two.filter_spectrum)
    assert [(r.box, r.confidence, r.score) for r in a] == [(r.box, r.confidence, r.score) for r in b]
    np.testing.assert_array_equal(one.filter_spectrum, two.filter_spectrum)
    assert any(n.startswith("kaot-train") for n in threads)  # trained on the helper thread
    with pytest.raises(BadParamError):
        KaotParams(train_in_background=1)


def test_state_stays_small():
    frames, gt = moving_blob_sequence(9)
    t = tracker.create("kaot_paper", feature_fn=gray_cells)
    _run(t, frames, gt)
    assert 0 < t.state_nbytes() < 50e6


# ----------------------------------------------------------------------------- bad input


def test_update_before_init_is_an_error():
    with pytest.raises(NotInitialisedError):
        tracker.create("kaot_paper", feature_fn=gray_cells).update(np.zeros((240, 320, 3), np.uint8))


def test_bad_frames_are_rejected_with_clear_errors():
    frames, gt = moving_blob_sequence(2)
    t = tracker.create("kaot_paper", feature_fn=gray_cells)
    with pytest.raises(BadFrameError, match="uint8"):
        t.init(frames[0].astype(np.float32), Box(*gt[0]))
    t.init(frames[0], Box(*gt[0]))
    with pytest.raises(BadFrameError, match="size changed"):
        t.update(frames[1][:200])
    with pytest.raises(BadFrameError, match="colour"):
        t.update(frames[1][:, :, 0].copy())
    with pytest.raises(BadFrameError):
        t.update(np.full((240, 320, 3), np.nan))
    with pytest.raises(BadFrameError):
        t.update("not a frame")
    # a BGRA frame loses its alpha and is tracked like BGR
    bgra = np.concatenate([frames[1], np.full((240, 320, 1), 255, np.uint8)], axis=2)
    r = t.update(bgra)
    assert r.box.is_finite()


def test_bad_boxes_are_rejected():
    frame = textured_background(240, 320, seed=0)
    t = tracker.create("kaot_paper", feature_fn=gray_cells)
    for box in [(np.nan, 0, 10, 10), (10, 10, 0, 10), (1000, 1000, 20, 20), (1, 2, 3)]:
        with pytest.raises(BadBoxError):
            t.init(frame, box)


def test_a_feature_extractor_with_the_wrong_shape_is_reported():
    frames, gt = moving_blob_sequence(1)
    t = KaotTracker(KaotParams.paper(), feature_fn=lambda p, k, c: np.zeros((p.shape[0], 3, 5, 5)))
    with pytest.raises(FeatureError, match="shape"):
        t.init(frames[0], Box(*gt[0]))


def test_colour_frames_after_a_gray_init_use_channel_zero():
    frames, gt = moving_blob_sequence(4)
    g = [f[:, :, 0].copy() for f in frames]
    a = _run(tracker.create("bacf", feature_fn=gray_cells), g, gt)
    t = tracker.create("bacf", feature_fn=gray_cells)
    t.init(g[0], Box(*gt[0]))
    b = [t.update(f) for f in frames[1:]]
    assert [r.box for r in a] == [r.box for r in b]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=st.floats(-30, 300),
    y=st.floats(-30, 220),
    w=st.floats(2, 400),
    h=st.floats(2, 300),
)
def test_any_valid_box_gives_finite_estimates(x, y, w, h):
    frame = textured_background(240, 320, seed=7)
    box = Box(x, y, w, h)
    if box.clipped(320, 240).area <= 0:
        return
    for name in ("kaot", "kaot_paper", "bacf_iccv17"):
        t = tracker.create(name, feature_fn=gray_cells, n_scales=3)
        t.init(frame, box)
        _two_finite_updates(t, frame)


def _two_finite_updates(t, frame):
    for _ in range(2):
        r = t.update(frame)
        assert r.box.is_finite() and r.box.w > 0 and r.box.h > 0
        assert 0.0 <= r.confidence <= 1.0 and np.isfinite(r.score)


@pytest.mark.parametrize("box", [(150.0, 100.0, 3.0, 3.0), (150.0, 10.0, 2.0, 200.0), (0.0, 120.0, 320.0, 2.0)])
def test_tiny_and_elongated_boxes_initialise_and_track(box):
    frame = textured_background(240, 320, seed=8)
    t = tracker.create("kaot_paper", feature_fn=gray_cells)
    t.init(frame, box)
    m_r, m_c = t.geometry.support
    assert 1 <= m_r <= t.geometry.grid and 1 <= m_c <= t.geometry.grid
    r = t.update(frame)
    assert r.box.is_finite() and r.box.w > 0 and r.box.h > 0
    # a static scene: the estimate stays within a few pixels (a stripe box is ambiguous along
    # its length, hence no tighter bound)
    assert abs(r.box.cx - t.geometry.pos[1]) < 5.0 and abs(r.box.cy - t.geometry.pos[0]) < 5.0


def test_a_target_leaving_the_image_never_yields_nan():
    frames, gt = moving_blob_sequence(25, velocity_px=(12.0, 0.0), box=(200.0, 90.0, 40.0, 60.0))
    results = _run(tracker.create("kaot_paper", feature_fn=gray_cells), frames, gt)
    assert all(r.box.is_finite() and np.isfinite(r.score) for r in results)


def test_context_spread_extracts_one_context_sample_per_frame_before_a_context_frame():
    frames, gt = moving_blob_sequence(34, seed=10)
    sizes = []

    def counting(patches, kinds, cell):
        sizes.append(patches.shape[0])
        return gray_cells(patches, kinds, cell)

    t = tracker.create("kaot_paper", context_spread=True, feature_fn=counting)
    t._reuse_detection_sample = False  # one training call per frame, easier to count
    results = _run(t, frames, gt)
    train = sizes[2::2]  # init (9), then per frame: detection (5), training (1 + context)
    assert sizes[0] == 9
    per_frame = dict(zip(range(2, 35), train, strict=True))
    assert [per_frame[k] for k in range(2, 8)] == [1] * 6  # frames before the run-up
    assert [per_frame[k] for k in range(8, 16)] == [2] * 8  # frames 8..15 gather samples 0..7
    assert per_frame[16] == 1  # the context frame reuses them
    assert [per_frame[k] for k in range(24, 32)] == [2] * 8 and per_frame[32] == 1
    err = _centre_errors([r.box for r in results], gt[1:])
    assert err.mean() < 2.0
    plain = tracker.create("kaot_paper", feature_fn=gray_cells)
    base = _centre_errors([r.box for r in _run(plain, frames, gt)], gt[1:])
    assert abs(err.mean() - base.mean()) < 0.5


def test_a_faulty_feature_extractor_never_puts_nan_into_the_state():
    frames, gt = moving_blob_sequence(8, seed=11)
    calls = {"n": 0}

    def flaky(patches, kinds, cell):
        calls["n"] += 1
        out = gray_cells(patches, kinds, cell)
        if calls["n"] in (2, 5):  # a detection batch, then a training sample
            out[:, 0, 3, 3] = np.nan
        return out

    t = tracker.create("kaot_paper", feature_fn=flaky)
    t._reuse_detection_sample = False
    results = _run(t, frames, gt)
    assert results[0].confidence == 0.0  # the frame whose response was NaN
    assert all(r.box.is_finite() and np.isfinite(r.score) for r in results)
    assert np.all(np.isfinite(t.filter_spectrum))
    assert _centre_errors([r.box for r in results[2:]], gt[3:]).max() < 4.0
    def all_nan(patches, kinds, cell):
        return np.full_like(gray_cells(patches, kinds, cell), np.nan)

    bad = tracker.create("kaot_paper", feature_fn=all_nan)
    with pytest.raises(FeatureError, match="non-finite"):
        bad.init(frames[0], Box(*gt[0]))


def test_matlab_rank1_context_solver_runs_in_the_tracker():
    frames, gt = moving_blob_sequence(18, seed=12)
    results = _run(tracker.create("kaot_paper", context_solver="matlab_rank1", feature_fn=gray_cells), frames, gt)
    assert _centre_errors([r.box for r in results], gt[1:]).mean() < 2.0
