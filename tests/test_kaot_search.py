"""Behaviour of KAOT's additions: motion prior, re-detection, 1-D scale filter.

Generated sequences only (textured target on a textured background).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from kaot_synth import textured_background

import tracker
from tracker.base import Box
from tracker.features import extract
from tracker.kaot import BadParamError, KaotParams
from tracker.kaot.scale_filter import ScaleFilter
from tracker.kaot.search import predicted_centre, ring_offsets, smoothed_velocity


def _texture(rng, h, w, blur):
    tex = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return cv2.normalize(cv2.GaussianBlur(tex, (0, 0), blur), None, 0, 255, cv2.NORM_MINMAX)


def _pasted_sequence(xs, ys, side=30, size=(300, 480), seed=3):
    """A side×side textured square pasted at integer (x, y) per frame (x None: not there, box
    NaN); boxes (n, 4)."""
    rng = np.random.default_rng(seed)
    bg = textured_background(*size, seed)
    tex = _texture(rng, side, side, 1.0)
    frames, gts = [], []
    for x, y in zip(xs, ys, strict=True):
        f = bg.copy()
        if x is None:
            frames.append(f)
            gts.append((np.nan, np.nan, side, side))
            continue
        f[int(y) : int(y) + side, int(x) : int(x) + side] = tex
        frames.append(f)
        gts.append((int(x), int(y), side, side))
    return frames, np.array(gts, dtype=np.float64)


def _zoom_sequence(n=25, growth=1.03, size=(300, 400), box=(170.0, 120.0, 40.0, 40.0), seed=5):
    """A textured square growing by ``growth`` per frame about a fixed centre."""
    rng = np.random.default_rng(seed)
    rows, cols = size
    bg = textured_background(rows, cols, seed)
    tex = _texture(rng, 64, 64, 2.0)
    x0, y0, w0, h0 = box
    cx, cy = x0 + w0 / 2, y0 + h0 / 2
    frames, gts = [], []
    for k in range(n):
        w, h = w0 * growth**k, h0 * growth**k
        m = np.float32([[w / 64, 0, cx - w / 2], [0, h / 64, cy - h / 2]])
        warped = cv2.warpAffine(tex, m, (cols, rows), flags=cv2.INTER_LINEAR)
        alpha = cv2.warpAffine(np.ones((64, 64), np.float32), m, (cols, rows))[..., None]
        frames.append((bg * (1 - alpha) + warped * alpha).astype(np.uint8))
        gts.append((cx - w / 2, cy - h / 2, w, h))
    return frames, np.array(gts)


def _track(frames, gts, preset="bacf_iccv17", **overrides):
    t = tracker.create(preset, integer_positions=False, **overrides)
    t.init(frames[0], Box(*gts[0]))
    out = np.array([t.update(f).box.as_tuple() for f in frames[1:]])
    g = gts[1:]
    err = np.hypot(
        out[:, 0] + out[:, 2] / 2 - g[:, 0] - g[:, 2] / 2,
        out[:, 1] + out[:, 3] / 2 - g[:, 1] - g[:, 3] / 2,
    )
    return err, out[:, 2] / g[:, 2]


# ---------------------------------------------------------------------------- pure helpers
def test_ring_offsets_are_the_eight_neighbours_at_the_radius():
    off = ring_offsets(10.0)
    assert off.shape == (8, 2)
    assert np.all(np.abs(off).max(axis=1) == 10.0)
    assert len({tuple(o) for o in off}) == 8
    with pytest.raises(ValueError, match="radius_px"):
        ring_offsets(0.0)


def test_velocity_smoothing_and_prediction():
    v = smoothed_velocity(np.zeros(2), np.array([10.0, -4.0]), 0.5)
    np.testing.assert_allclose(v, [5.0, -2.0])
    np.testing.assert_allclose(predicted_centre(np.array([100.0, 50.0]), v, 1.0), [105.0, 48.0])
    np.testing.assert_allclose(predicted_centre(np.array([100.0, 50.0]), v, 0.0), [100.0, 50.0])


@pytest.mark.parametrize(
    "override",
    [
        {"motion_prior_gain": 2.0},
        {"motion_smoothing": 0.0},
        {"redetect_psr": -1.0},
        {"redetect_radius": 5.0},
        {"scale_filter": 1},
        {"scale_filter_scales": 16},
        {"scale_filter_step": 1.0},
    ],
)
def test_out_of_range_search_and_scale_parameters_are_rejected(override):
    with pytest.raises(BadParamError):
        KaotParams.paper().with_overrides(**override)


def test_the_paper_preset_keeps_every_addition_off():
    p = KaotParams.paper()
    assert p.motion_prior_gain == 0.0 and p.redetect_psr == 0.0 and not p.scale_filter


# ---------------------------------------------------------------------------- scale filter
@pytest.mark.parametrize("zoom", [1.0, 1.0612, 1.0 / 1.0612])
def test_scale_filter_recovers_a_synthetic_zoom(zoom):
    frames, gts = _zoom_sequence(n=2, growth=zoom)
    sf = ScaleFilter(extract, ("fhog",), n_scales=17, step=1.02)
    pos = np.array([gts[0][1] + gts[0][3] / 2, gts[0][0] + gts[0][2] / 2])
    sf.train(frames[0], pos, 40.0)
    est = sf.estimate(frames[1], pos, 40.0)
    # within one pyramid step of the true zoom (one training frame; the model sharpens over time)
    assert abs(np.log(est / zoom)) <= 1.01 * np.log(1.02)
    assert np.sign(np.round(np.log(est), 6)) == np.sign(np.round(np.log(zoom), 6))


def test_scale_filter_needs_training_first():
    sf = ScaleFilter(extract, ("fhog",))
    with pytest.raises(RuntimeError, match="before train"):
        sf.estimate(np.zeros((50, 50, 3), np.uint8), np.array([25.0, 25.0]), 20.0)


def test_tracker_with_scale_filter_follows_a_fast_zoom_that_the_scale_search_cannot():
    frames, gts = _zoom_sequence(n=25, growth=1.03)
    _, ratio_plain = _track(frames, gts)
    err, ratio_sf = _track(frames, gts, scale_filter=True)
    assert abs(ratio_sf[-1] - 1.0) < 0.05
    assert abs(ratio_plain[-1] - 1.0) > 0.15  # 5 × 1.01 follows at most 2 % per frame
    assert err.max() < 5.0


# ---------------------------------------------------------------------------- re-detection
def _jump_sequence():
    xs = [120.0 + k for k in range(12)] + [131.0 + 80.0 + k for k in range(12)]
    ys = [130.0] * 12 + [136.0] * 12
    return _pasted_sequence(xs, ys)


def test_redetection_recovers_a_target_that_jumped_out_of_the_reliable_search_zone():
    frames, gts = _jump_sequence()
    err_plain, _ = _track(frames, gts)
    err_rd, _ = _track(frames, gts, redetect_psr=8.0)
    assert err_plain[-5:].min() > 50.0  # the plain tracker stays behind
    assert err_rd.max() < 3.0


def test_redetection_does_not_move_a_well_tracked_target():
    xs = [120.0 + 2 * k for k in range(20)]
    frames, gts = _pasted_sequence(xs, [130.0] * 20)
    err_plain, _ = _track(frames, gts)
    err_rd, _ = _track(frames, gts, redetect_psr=8.0)
    np.testing.assert_array_equal(err_rd, err_plain)


APP = {"update_min_confidence": 0.5, "update_resume_confidence": 0.8}  # follow.app's kaot


def test_search_in_background_finds_a_target_back_beyond_the_window_one_frame_later():
    # moving 1 px a frame, gone for 4 frames, back 80 px further on: beyond what the centre
    # window reaches, within the ring's — the searched frames give the same results either
    # way; the ring inline re-finds it on the frame it is back, in the background one later
    import threading

    back = 16
    xs = [120.0 + k for k in range(12)] + [None] * 4 + [131.0 + 80.0 + k for k in range(10)]
    frames, gts = _pasted_sequence(xs, [130.0] * len(xs))
    threads = set()

    def noting_thread(patches, kinds, cell):
        threads.add(threading.current_thread().name)
        return extract(patches, kinds, cell)

    runs = {}
    for background in (False, True):
        t = tracker.create("kaot", search_in_background=background, feature_fn=noting_thread, **APP)
        t.init(frames[0], Box(*gts[0]))
        runs[background] = [t.update(f) for f in frames[1:]]
    inline, deferred = runs[False], runs[True]

    def err(r, k):
        b = r.box
        return float(np.hypot(b.x + b.w / 2 - gts[k, 0] - gts[k, 2] / 2,
                              b.y + b.h / 2 - gts[k, 1] - gts[k, 3] / 2))

    assert all(r.confidence < 0.5 for r in inline[11:back - 1])  # lost while gone
    assert [(r.box, r.confidence) for r in inline[:back - 1]] == [
        (r.box, r.confidence) for r in deferred[:back - 1]]
    assert inline[back - 1].confidence >= 0.5 and err(inline[back - 1], back) < 3.0
    assert deferred[back - 1].confidence < 0.5 and err(deferred[back - 1], back) > 50.0
    for k in range(back + 1, len(frames)):
        assert deferred[k - 1].confidence >= 0.5 and err(deferred[k - 1], k) < 3.0
        assert inline[k - 1].confidence >= 0.5 and err(inline[k - 1], k) < 3.0
    assert any(n.startswith("kaot-search") for n in threads)  # the ring, on the helper
    with pytest.raises(BadParamError):
        KaotParams(search_in_background="yes")


# ---------------------------------------------------------------------------- motion prior
def test_motion_prior_keeps_up_with_an_accelerating_fast_target():
    xs = [40.0 + 45.0 * k * min(k, 6) / 6 for k in range(22)]
    frames, gts = _pasted_sequence(xs, [130.0] * 22, size=(300, 1500), seed=7)
    err_plain, _ = _track(frames, gts)
    err_mp, _ = _track(frames, gts, motion_prior_gain=1.0)
    assert err_plain[-1] > 100.0
    assert err_mp.max() < 3.0


# ---------------------------------------------------------------------------- update gate
def test_low_confidence_frames_are_not_learned_with_the_update_gate():
    from kaot_synth import gray_cells, moving_blob_sequence

    frames, gt = moving_blob_sequence(26, seed=2, occlude=range(18, 26))
    spectra = {}
    for gate in (0.0, 0.5):
        t = tracker.create("kaot_paper", update_min_confidence=gate, feature_fn=gray_cells)
        t.init(frames[0], Box(*gt[0]))
        out = []
        for f in frames[1:]:
            r = t.update(f)
            out.append((r.confidence, t.filter_spectrum))
        spectra[gate] = out
    # frames 19.. (index 18..) are hidden: confidence < 0.5 there (see the confidence test)
    hidden = [i for i in range(18, 25) if spectra[0.5][i][0] < 0.5]
    assert len(hidden) >= 5
    for i in hidden:
        np.testing.assert_array_equal(spectra[0.5][i][1], spectra[0.5][hidden[0] - 1][1])
        assert not np.array_equal(spectra[0.0][i][1], spectra[0.0][i - 1][1])
    # confident frames learn exactly as without the gate
    for i in range(0, hidden[0] - 1):
        np.testing.assert_array_equal(spectra[0.5][i][1], spectra[0.0][i][1])


# ---------------------------------------------------------------------------- presets
def test_the_default_preset_keeps_kaot_terms_on_bacf_geometry_and_paper_stays_available():
    import dataclasses

    paper, measured = KaotParams.paper(), KaotParams.measured()
    changed = {
        f.name for f in dataclasses.fields(KaotParams) if getattr(paper, f.name) != getattr(measured, f.name)
    }
    assert changed == {
        "features", "search_area_scale", "size_rule", "admm_beta", "newton_iterations",
        "resize_interpolation",
    }
    assert measured.context and measured.gamma == 20.0 and not measured.integer_positions
    assert tracker.create("kaot_paper").params == paper
    assert tracker.create("kaot").params == measured
    # the paper preset is still exactly the spec's kaot_hc
    assert paper.features == ("gray", "fhog", "cn") and paper.search_area_scale == 4.5
