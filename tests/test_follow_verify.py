"""The appearance check (``follow.verify``) on generated frames: a person in a red top and blue
trousers on textured grass, seen from above. It must tell that person from the grass around
them and from a person in other colours, survive an exposure change, follow its two decision
rules (searching: several tracked, matching frames in a row; following: reject only a sustained
mismatch), abstain where it has no usable model, and give the same verdicts on the same frames."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from follow.config import ConfigError, FollowConfig, VerifyParams, default_config_toml, loads_config
from follow.verify import (
    AppearanceVerifier,
    appearance_score,
    colour_bins,
    effective_pixels,
    is_following_mode,
    region_histograms,
)
from tracker.base import Box

H, W = 240, 320
RED_TOP, BLUE_JEANS = (40, 40, 190), (95, 55, 35)  # BGR, the simulator's target
YELLOW_TOP, GREY_TROUSERS = (60, 170, 220), (110, 110, 110)


def grass(seed: int) -> np.ndarray:
    """Green, grainy, with darker blotches (uint8 H×W×3 BGR)."""
    rng = np.random.default_rng(seed)
    base = np.array([45, 125, 60], np.float64)
    blotch = rng.normal(0.0, 1.0, (H // 16 + 1, W // 16 + 1))
    blotch = np.kron(blotch, np.ones((16, 16)))[:H, :W, None]
    img = base * (1.0 + 0.12 * blotch) + rng.normal(0.0, 9.0, (H, W, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def draw_person(img: np.ndarray, x: int, y: int, top=RED_TOP, trousers=BLUE_JEANS,
                w: int = 14, h: int = 40, hair=(30, 35, 45)) -> Box:
    """A person in a w×h box at (x, y): head, top, trousers; returns the box."""
    out = img
    cx = x + w // 2
    hr = max(w // 4, 2)
    out[y:y + 2 * hr, cx - hr:cx + hr] = hair
    out[y + 2 * hr:y + h // 2 + 2, x + 1:x + w - 1] = top
    out[y + h // 2 + 2:y + h, x + 3:x + w - 3] = trousers
    return Box(float(x), float(y), float(w), float(h))


def learned_verifier(params: VerifyParams | None = None, seed: int = 0, frames: int = 12):
    """A verifier that saw the red/blue person walk a few frames (following, confident)."""
    v = AppearanceVerifier(params or VerifyParams())
    for k in range(frames):
        img = grass(seed + k)
        box = draw_person(img, 100 + 2 * k, 90 + k)
        if k == 0:
            v.select(img, box)
        else:
            v.check(img, box, 0.95, True, following=True)
    return v


def score_of(v: AppearanceVerifier, img, box) -> float:
    fg, _ = region_histograms(img, box, v.params, with_ring=False)
    return v.model.score(fg)[0]


def test_the_person_scores_near_one_and_the_grass_beside_them_near_zero():
    v = learned_verifier()
    img = grass(100)
    person = draw_person(img, 200, 120)
    assert v.ready
    assert score_of(v, img, person) >= 0.85
    for dx, dy in ((-40, 0), (40, 0), (0, -60), (-90, -80)):
        empty = Box(person.x + dx, person.y + dy, person.w, person.h)
        assert abs(score_of(v, img, empty)) <= 0.15, (dx, dy)
    _, contrast = v.model.score(region_histograms(img, person, v.params)[0])
    assert contrast >= 0.5


def test_a_person_in_other_colours_is_rejected_while_searching():
    v = learned_verifier()
    for k in range(10):
        img = grass(200 + k)
        other = draw_person(img, 150, 100, top=YELLOW_TOP, trousers=GREY_TROUSERS)
        verdict = v.check(img, other, 0.99, True, following=False)
        assert not verdict.accepted and verdict.judged
        assert verdict.score < v.params.match_score
        assert "not the person" in verdict.note


def test_searching_accepts_the_person_only_after_match_frames_tracked_matches_in_a_row():
    p = VerifyParams(match_frames=3)
    v = learned_verifier(p)

    def check(k, tracked=True):
        img = grass(300 + k)
        return v.check(img, draw_person(img, 180, 100), 0.9 if tracked else 0.2, tracked, following=False)

    got = [check(0).accepted, check(1).accepted, check(2, tracked=False).accepted,
           check(3).accepted, check(4).accepted, check(5).accepted, check(6).accepted]
    # the untracked frame (tracker unsure) restarts the count even though the colours match
    assert got == [False, False, False, False, False, True, True]
    assert check(7).streak == 5


def test_following_rejects_only_a_sustained_mismatch_and_recovers_on_a_match():
    p = VerifyParams(mismatch_frames=4)
    v = learned_verifier(p)
    img = grass(400)
    empty = Box(20.0, 20.0, 14.0, 40.0)
    got = [v.check(img, empty, 0.99, True, following=True).accepted for _ in range(6)]
    assert got == [True, True, True, False, False, False]
    img = grass(401)
    back = v.check(img, draw_person(img, 60, 60), 0.99, True, following=True)
    assert back.accepted and back.streak == 0


def test_mismatching_boxes_are_not_learned_so_the_model_stays_on_the_person():
    v = learned_verifier()
    frames_before = v.model.frames
    fg_before = v.model.fg.copy()
    img = grass(500)
    for _ in range(30):  # a confident tracker sitting on grass while "following"
        verdict = v.check(img, Box(20.0, 20.0, 14.0, 40.0), 0.99, True, following=True)
        assert not verdict.learned
    assert v.model.frames == frames_before
    np.testing.assert_array_equal(v.model.fg, fg_before)
    # and nothing is learned while searching, even from the person
    img = grass(501)
    assert not v.check(img, draw_person(img, 50, 50), 0.99, True, following=False).learned


def test_the_score_survives_an_exposure_change():
    v = learned_verifier()
    for gain in (0.45, 1.5):
        img = grass(600)
        person = draw_person(img, 120, 100)
        lit = np.clip(img.astype(np.float64) * gain, 0, 255).astype(np.uint8)
        assert score_of(v, lit, person) >= v.params.match_score, gain
        assert score_of(v, lit, Box(20.0, 20.0, 14.0, 40.0)) < v.params.mismatch_score, gain


def test_the_check_abstains_without_a_usable_model():
    # not enough frames learned yet: everything is accepted, nothing is judged
    v = AppearanceVerifier(VerifyParams(ready_frames=5))
    img = grass(700)
    v.select(img, draw_person(img, 100, 100))
    verdict = v.check(img, Box(10.0, 10.0, 14.0, 40.0), 0.9, True, following=False)
    assert verdict.accepted and not verdict.judged
    # a person dressed like the grass: the colours cannot separate them, the tracker decides
    camo = (45, 125, 60)
    v = AppearanceVerifier()
    for k in range(10):
        img = grass(710 + k)
        box = draw_person(img, 100, 100, top=camo, trousers=camo, hair=camo)
        (v.select if k == 0 else lambda i, b: v.check(i, b, 0.95, True, True))(img, box)
    img = grass(720)
    verdict = v.check(img, Box(10.0, 10.0, 14.0, 40.0), 0.9, True, following=False)
    assert verdict.contrast < v.params.min_contrast
    assert verdict.accepted and not verdict.judged


def test_boxes_outside_the_image_or_not_finite_are_not_scored_and_do_not_raise():
    v = learned_verifier()
    img = grass(800)
    for box in (Box(-100.0, -100.0, 20.0, 40.0), Box(W + 5.0, 10.0, 20.0, 40.0),
                Box(math.nan, 10.0, 20.0, 40.0), Box(10.0, 10.0, 0.5, 0.5)):
        verdict = v.check(img, box, 0.9, True, following=False)
        assert math.isnan(verdict.score) and not verdict.accepted
        verdict = v.check(img, box, 0.9, True, following=True)
        assert verdict.accepted  # following: no evidence is not a mismatch
    # a box half outside the image is scored on its inside part
    half = draw_person(img, W - 7, 100)
    assert math.isfinite(score_of(v, img, half))


def test_verdicts_are_deterministic():
    def run():
        v = learned_verifier(seed=3)
        out = []
        for k in range(8):
            img = grass(900 + k)
            box = draw_person(img, 90 + 3 * k, 100) if k % 3 else Box(30.0, 30.0, 14.0, 40.0)
            d = v.check(img, box, 0.9, True, following=bool(k % 2))
            out.append((d.accepted, d.score, d.streak, d.learned))
        return out, v.model.fg.copy()

    (a, fa), (b, fb) = run(), run()
    assert a == b
    np.testing.assert_array_equal(fa, fb)


def test_histograms_are_normalised_and_large_boxes_are_subsampled():
    p = VerifyParams(max_pixels=2000)
    img = grass(1000)
    box = draw_person(img, 60, 20, w=60, h=180)
    fg, bg = region_histograms(img, box, p)
    n = p.hue_bins * p.saturation_bins + p.value_bins
    assert fg.shape == bg.shape == (n,)
    assert fg.sum() == pytest.approx(1.0) and bg.sum() == pytest.approx(1.0)
    assert np.all(fg >= 0) and np.all(bg >= 0)
    full, _ = region_histograms(img, box, VerifyParams())
    assert 0.5 * np.abs(fg - full).sum() < 0.1  # subsampling keeps the distribution


def test_the_interior_alone_is_the_same_numbers_as_with_the_ring():
    """``with_ring=False`` bins only the grid's block inside the box (the kernel is 0
    elsewhere): bit for bit the interior that the whole region gives — boxes inside, cut by
    an edge, tiny, subsampled, off the image."""
    rng = np.random.default_rng(11)
    img = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    params = (VerifyParams(), VerifyParams(max_pixels=400), VerifyParams(max_pixels=100))
    boxes = [Box(100.3, 60.7, 24.0, 61.5), Box(-10.0, 200.0, 30.0, 80.0), Box(300.5, -5.2, 40.0, 30.0),
             Box(150.0, 100.0, 3.0, 4.0), Box(0.0, 0.0, 320.0, 240.0), Box(400.0, 10.0, 20.0, 20.0)]
    boxes += [Box(float(x), float(y), float(w), float(h)) for x, y, w, h in zip(
        rng.uniform(-40, 330, 40), rng.uniform(-40, 250, 40), rng.uniform(1, 120, 40), rng.uniform(1, 160, 40), strict=True)]
    seen = 0
    for p in params:
        for box in boxes:
            alone, none = region_histograms(img, box, p, with_ring=False)
            both, _ = region_histograms(img, box, p)
            assert none is None
            if both is None:
                assert alone is None, box
            else:
                seen += 1
                np.testing.assert_array_equal(alone, both)
    assert seen > 60


def test_colour_bins_put_both_ends_of_red_together_and_grey_into_the_brightness_bins():
    p = VerifyParams()
    px = np.array([[[30, 30, 200], [40, 20, 200], [128, 128, 128], [10, 10, 10], [240, 240, 240]]],
                  np.uint8)  # red (hue ~0), red (hue ~178), grey, black, white
    b = colour_bins(px, p)[0]
    chroma = p.hue_bins * p.saturation_bins
    assert b[0] // p.saturation_bins == b[1] // p.saturation_bins
    assert b[2] >= chroma and b[3] >= chroma and b[4] >= chroma
    assert b[3] < b[2] < b[4]


def _colour_bins_by_formula(bgr: np.ndarray, params: VerifyParams) -> np.ndarray:
    """The bins straight from the module's definition, pixel arithmetic on int64 (the oracle
    of the table look-up in ``colour_bins``)."""
    import cv2

    hsv = cv2.cvtColor(bgr.reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.int64)
    hue, sat, val = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    nh, ns, nv = params.hue_bins, params.saturation_bins, params.value_bins
    s_min, v_min = int(round(params.min_saturation * 255.0)), int(round(params.min_value * 255.0))
    h_bin = ((2 * hue * nh + 180) // 360) % nh
    s_bin = np.minimum((sat - s_min).clip(0) * ns // max(256 - s_min, 1), ns - 1)
    v_bin = np.minimum(val * nv // 256, nv - 1)
    out = np.where((sat >= s_min) & (val >= v_min), h_bin * ns + s_bin, nh * ns + v_bin)
    return out.reshape(bgr.shape[:-1])


@pytest.mark.parametrize("params", [VerifyParams(),
                                    VerifyParams(hue_bins=7, saturation_bins=3, value_bins=5,
                                                 min_saturation=0.05, min_value=0.3)])
def test_colour_bins_equal_the_per_pixel_formula_for_every_colour_sampled(params):
    rng = np.random.default_rng(7)
    px = rng.integers(0, 256, (300, 211, 3), dtype=np.uint8)  # 63k colours, odd row length
    px[0, :6] = [[0, 0, 0], [255, 255, 255], [0, 0, 255], [255, 0, 0], [0, 255, 0], [1, 2, 3]]
    got = colour_bins(px, params)
    assert got.dtype == np.int64 and got.shape == px.shape[:2]
    np.testing.assert_array_equal(got, _colour_bins_by_formula(px, params))
    strided = px[::3, ::2]  # a non-contiguous view, as region_histograms passes
    np.testing.assert_array_equal(colour_bins(strided, params),
                                  _colour_bins_by_formula(np.ascontiguousarray(strided), params))


def test_score_scale_is_zero_for_the_surroundings_and_one_for_the_person():
    fg = np.array([0.6, 0.4, 0.0])
    bg = np.array([0.0, 0.3, 0.7])
    assert appearance_score(fg, bg, fg)[0] == pytest.approx(1.0)
    assert appearance_score(fg, bg, bg)[0] == pytest.approx(0.0)
    assert math.isnan(appearance_score(bg, bg, fg)[0])  # no contrast: no score


def test_following_modes():
    assert all(is_following_mode(m) for m in ("confirm", "engage", "follow"))
    assert not any(is_following_mode(m) for m in ("coast", "hold", "reacquire", "lost", "idle"))


def test_the_verify_section_loads_checks_and_round_trips():
    cfg = loads_config("[verify]\nmatch_frames = 5\nenabled = false\n")
    assert cfg.verify.match_frames == 5 and not cfg.verify.enabled
    assert loads_config(default_config_toml()) == FollowConfig()
    with pytest.raises(ConfigError, match=r"\[verify\] match_frame: unknown key"):
        loads_config("[verify]\nmatch_frame = 5\n")
    with pytest.raises(ConfigError, match=r"\[verify\] mismatch_score"):
        loads_config("[verify]\nmismatch_score = 0.8\nmatch_score = 0.5\n")
    with pytest.raises(ConfigError, match=r"\[verify\] hue_bins"):
        replace(VerifyParams(), hue_bins=1)


def test_a_passer_by_with_only_some_of_the_colours_is_told_apart_by_the_colour_mix():
    # a shirt in the person's trouser blue: the colours are "person-like", the mix is not
    v = learned_verifier()
    img = grass(1100)
    blue = draw_person(img, 150, 100, top=BLUE_JEANS, trousers=BLUE_JEANS)
    fg, _ = region_histograms(img, blue, v.params, with_ring=False)
    assert v.model.similarity(fg) < v.params.match_similarity
    img = grass(1101)
    same = draw_person(img, 150, 100)
    fg, _ = region_histograms(img, same, v.params, with_ring=False)
    assert v.model.similarity(fg) >= 0.95
    for k in range(6):
        img = grass(1110 + k)
        verdict = v.check(img, draw_person(img, 150, 100, top=BLUE_JEANS, trousers=BLUE_JEANS),
                          0.99, True, following=False)
        assert not verdict.accepted and verdict.redetect


def test_a_box_on_the_person_that_the_tracker_doubts_is_looked_at_again_after_match_frames():
    # searching (coast, hold): the tracker's box is on the person, frame after frame, but its
    # own confidence stays low (a stale model: the person came out from behind an occluder
    # nearer and turned). Not accepted as tracked; after match_frames such frames a search
    # is asked for (it finds the person there and the tracker restarts on a fresh model).
    # A tracked box on the person is the usual recovery, and asks for none.
    v = learned_verifier()
    n = v.params.match_frames
    got = []
    for k in range(n + 2):
        img = grass(1150 + k)
        verdict = v.check(img, draw_person(img, 150, 100), 0.2, False, following=False)
        got.append((verdict.accepted, verdict.redetect))
    assert got == [(False, False)] * (n - 1) + [(False, True)] * 3
    assert "tracker is unsure" in verdict.note
    for k in range(n):
        img = grass(1160 + k)
        verdict = v.check(img, draw_person(img, 150, 100), 0.9, True, following=False)
        assert not verdict.redetect
    assert verdict.accepted
    # grass in between starts the count again
    img = grass(1170)
    assert v.check(img, Box(20.0, 20.0, 30.0, 60.0), 0.2, False, following=False).redetect  # unlike
    img = grass(1171)
    assert not v.check(img, draw_person(img, 150, 100), 0.2, False, following=False).redetect


def test_search_finds_the_person_elsewhere_in_the_frame_and_nothing_when_they_are_gone():
    v = learned_verifier(VerifyParams(search_interval_frames=1))
    img = grass(1200)
    draw_person(img, 20, 20, top=YELLOW_TOP, trousers=GREY_TROUSERS)  # someone else
    person = draw_person(img, 260, 170)
    found = v.search(img)
    assert found is not None
    (x, y, w, h), verdict = found
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4 and abs(y + h / 2 - (person.y + person.h / 2)) <= 6
    assert verdict.score >= v.params.match_score and verdict.similarity >= v.params.match_similarity
    img = grass(1201)
    draw_person(img, 20, 20, top=YELLOW_TOP, trousers=GREY_TROUSERS)
    assert v.search(img) is None


def test_search_runs_once_every_search_interval_frames():
    v = learned_verifier(VerifyParams(search_interval_frames=3))
    img = grass(1300)
    draw_person(img, 200, 100)
    got = [v.search(img) is not None for _ in range(6)]
    assert got == [True, False, False, True, False, False]


def test_following_a_box_that_stops_matching_is_doubted_then_searched_around_then_rejected():
    # a post in the person's trouser colour: "person-like", but not the person's mix of colours
    p = VerifyParams(doubt_frames=3, doubt_reject_frames=6, mismatch_frames=100)
    v = learned_verifier(p)
    got = []
    for k in range(8):
        img = grass(1400 + k)
        post = draw_person(img, 150, 100, top=BLUE_JEANS, trousers=BLUE_JEANS)
        verdict = v.check(img, post, 0.99, True, following=True)
        assert not verdict.learned
        got.append((verdict.doubt, verdict.redetect, verdict.accepted))
    assert got == [(1, False, True), (2, False, True), (3, True, True), (4, True, True),
                   (5, True, True), (6, True, False), (7, True, False), (8, True, False)]
    assert "not the person's for 9 frames" in v.check(img, post, 0.99, True, following=True).note
    # the person again: the doubt is over at once
    img = grass(1420)
    back = v.check(img, draw_person(img, 150, 100), 0.99, True, following=True)
    assert back.accepted and back.doubt == 0 and not back.redetect


def test_doubt_needs_a_judging_model_and_is_off_with_zero_frames():
    img = grass(1430)
    post = draw_person(img, 150, 100, top=BLUE_JEANS, trousers=BLUE_JEANS)
    off = learned_verifier(VerifyParams(doubt_frames=0, doubt_reject_frames=0))
    for _ in range(40):
        verdict = off.check(img, post, 0.99, True, following=True)
        assert verdict.accepted and not verdict.redetect
    fresh = AppearanceVerifier(VerifyParams(doubt_frames=1, doubt_reject_frames=2))
    for _ in range(5):  # no model yet: no judgement, no doubt
        verdict = fresh.check(img, post, 0.99, True, following=True)
        assert verdict.doubt == 0 and verdict.accepted


def test_doubt_frames_may_not_exceed_doubt_reject_frames():
    with pytest.raises(ConfigError):
        VerifyParams(doubt_frames=40, doubt_reject_frames=30)
    VerifyParams(doubt_frames=40, doubt_reject_frames=0)  # 0: never rejected


def test_search_uses_the_size_it_is_given_and_only_the_window_and_candidates_accepted():
    v = learned_verifier(VerifyParams(search_interval_frames=1))
    img = grass(1500)
    left = draw_person(img, 40, 60, w=20, h=56)  # the person seen nearer: bigger than learned
    right = draw_person(img, 250, 150, w=20, h=56)  # a look-alike

    def centre_off(box, person):
        x, y, w, h = box
        return abs(x + w / 2 - (person.x + person.w / 2)), abs(y + h / 2 - (person.y + person.h / 2))

    (box, verdict) = v.search(img, size_wh=(20.0, 56.0))
    assert box[2:] == (20.0, 56.0) and verdict.similarity >= v.params.match_similarity
    # only the window around the left one
    box, _ = v.search(img, size_wh=(20.0, 56.0), window=(0.0, 0.0, 120.0, 200.0))
    dx, dy = centre_off(box, left)
    assert dx <= 4 and dy <= 8
    box, _ = v.search(img, size_wh=(20.0, 56.0), window=(200.0, 100.0, 320.0, 240.0))
    dx, dy = centre_off(box, right)
    assert dx <= 4 and dy <= 8
    # the application's test rejects the left one: the right one is handed back
    seen = []

    def not_left(cand):
        seen.append(cand)
        return cand[0] > 160.0

    box, _ = v.search(img, size_wh=(20.0, 56.0), accept=not_left)
    dx, dy = centre_off(box, right)
    assert dx <= 4 and dy <= 8 and seen
    assert v.search(img, size_wh=(20.0, 56.0), accept=lambda cand: False) is None
    # a window outside the picture, or a size that does not fit, finds nothing
    assert v.search(img, size_wh=(20.0, 56.0), window=(400.0, 0.0, 500.0, 100.0)) is None
    assert v.search(img, size_wh=(20.0, 500.0)) is None
    assert v.search(img, size_wh=(math.nan, 56.0)) is None


class _StillVehicle:
    """Telemetry stand-in for :meth:`FollowApp._redetect`: the pose comes from the patched
    ``vehicle_snapshot``."""

    telemetry = None
    follow_state = None


def _app_looking_at(monkeypatch, target_ne=(5.0, 0.0)):
    """A FollowApp whose camera (4 m up, looking north and down at ``target_ne``) has a
    learned verifier and an estimate of the person at ``target_ne``; a fix counts as near the
    prediction within 1 m."""
    import follow.app as app_mod
    from follow.app import FollowApp, VehicleSnapshot
    from follow.config import FollowConfig

    class _NoTracker:
        def init(self, frame, box):
            pass

        def update(self, frame):
            raise AssertionError("not used")

    snap = VehicleSnapshot((0.0, 0.0, -4.0), 0.0, 0.0, 0.0, 4.0,
                           -math.atan2(4.0 - 0.9, target_ne[0]), 0.0)
    monkeypatch.setattr(app_mod, "vehicle_snapshot", lambda tel, t_s, max_gap_s=0.25: snap)
    cfg = FollowConfig(verify=VerifyParams(search_interval_frames=1))
    cfg = replace(cfg, state=replace(cfg.state, reacquire_radius_m=1.0))
    app = FollowApp(_StillVehicle(), _NoTracker(), cfg, (W, H))
    app.verifier = learned_verifier(app.config.verify)
    app.estimator.reset(np.array(target_ne), np.eye(2) * 0.05, 0.0)
    return app, snap


def _expected_box(app, snap, ne):
    from follow.geometry import camera_to_ned, mount_from_params, person_box

    r = camera_to_ned(snap.attitude, mount_from_params(app.config.camera, snap.gimbal_pitch_rad, 0.0))
    w, h = app.verifier.model.size_wh
    return person_box(app.intrinsics, r, snap.pos_ned_m[:2], snap.height_agl_m, ne,
                      app.config.camera.person_height_m, w / h, app.config.camera.feet_offset_m)


def test_a_tracked_box_grown_too_tall_for_a_whole_person_is_found_again_at_the_right_size(monkeypatch):
    # The person under a steeply looking camera: the tracker's box kept its shape and grew
    # (twice as tall as a person standing where its feet are). Ground and size ranges
    # disagree, so the box is not a whole person; the search finds the person at the size
    # the geometry gives, which the tracker is restarted on.
    app, snap = _app_looking_at(monkeypatch)
    right = _expected_box(app, snap, (5.0, 0.0))
    img = grass(1590)
    person = draw_person(img, int(right[0]), int(right[1]), w=int(round(right[2])), h=int(round(right[3])))
    assert app._box_is_whole(person, 0.1)
    tall = Box(person.x - 0.5 * person.w, person.y - person.h, 2.0 * person.w, 2.0 * person.h)
    assert not app._box_is_whole(tall, 0.1)
    found = app._redetect(img, 0.1, tall, following=False)
    assert found is not None
    (x, y, w, h), _ = found
    assert app._box_is_whole(Box(x, y, w, h), 0.1)
    assert abs(h - person.h) <= 0.2 * person.h and abs(y - person.y) <= 0.2 * person.h


def test_the_app_searches_at_the_predicted_size_and_takes_only_a_candidate_near_the_prediction(monkeypatch):
    app, snap = _app_looking_at(monkeypatch)
    near = _expected_box(app, snap, (5.0, 0.0))  # where the estimate says the person is
    far = _expected_box(app, snap, (5.0, 2.5))   # a look-alike 2.5 m to the side
    assert near is not None and far is not None
    assert near[3] > 1.2 * app.verifier.model.size_wh[1]  # nearer than when learned: bigger
    img = grass(1600)
    draw_person(img, int(far[0]), int(far[1]), w=int(round(far[2])), h=int(round(far[3])))
    # alone, the look-alike is far from the prediction: not handed back
    assert app._redetect(img.copy(), 0.1, Box(*far), following=False) is None
    person = draw_person(img, int(near[0]), int(near[1]), w=int(round(near[2])), h=int(round(near[3])))
    found = app._redetect(img, 0.1, Box(5.0, 5.0, 10.0, 30.0), following=False)
    assert found is not None
    x, y, w, h = found[0]
    assert (w, h) == pytest.approx(near[2:])  # the predicted size, not the learned one
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4 and abs(y + h / 2 - (person.y + person.h / 2)) <= 8
    # following: a candidate that is the tracker's own box is no news; one beside it is
    assert app._redetect(img, 0.1, Box(*found[0]), following=True) is None
    beside = Box(person.x + 2.5 * person.w, person.y, person.w, person.h)
    again = app._redetect(img, 0.1, beside, following=True)
    assert again is not None and abs(again[0][0] - found[0][0]) <= 4
    # following without an estimate: nothing to look near, the tracker is left alone
    app.estimator.clear()
    assert app._redetect(img, 0.1, beside, following=True) is None


def test_search_over_several_sizes_takes_the_one_that_holds_the_person_and_not_their_surroundings():
    v = learned_verifier(VerifyParams(search_interval_frames=1))
    img = grass(1700)
    person = draw_person(img, 150, 80, w=20, h=56)
    # the prediction says half the size (the person is nearer than predicted)
    (x, y, w, h), verdict = v.search(img, size_wh=(10.0, 28.0), scales=(1.0, 2.0, 0.5, 4.0))
    assert (w, h) == (20.0, 56.0)
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4 and abs(y + h / 2 - (person.y + person.h / 2)) <= 8
    # at the predicted size alone, a box on part of the person is all it can offer
    (_, _, w1, h1), _ = v.search(img, size_wh=(10.0, 28.0))
    assert (w1, h1) == (10.0, 28.0)


def test_effective_pixels_of_the_epanechnikov_box_match_the_kish_formula():
    # (Σk)² / Σk² over a fine grid of pixel centres equals 3π/16 · w · h
    w, h = 40.0, 100.0
    u = (np.arange(w) + 0.5 - w / 2) / (w / 2)
    v = (np.arange(h) + 0.5 - h / 2) / (h / 2)
    k = np.clip(1.0 - u[None, :] ** 2 - v[:, None] ** 2, 0.0, None)
    kish = k.sum() ** 2 / (k ** 2).sum()
    assert effective_pixels(Box(0.0, 0.0, w, h)) == pytest.approx(kish, rel=0.01)
    assert effective_pixels(Box(0.0, 0.0, 0.0, 5.0)) == 0.0


def test_the_similarity_threshold_falls_for_boxes_smaller_than_the_learned_one():
    v = learned_verifier()
    p = v.params
    lw, lh = v.model.size_wh
    assert v.similarity_threshold(Box(0.0, 0.0, lw, lh)) == p.match_similarity
    assert v.similarity_threshold(Box(0.0, 0.0, 2 * lw, 2 * lh)) == p.match_similarity
    half = v.similarity_threshold(Box(0.0, 0.0, lw / 2, lh / 2))
    n, n0 = effective_pixels(Box(0, 0, lw / 2, lh / 2)), effective_pixels(Box(0, 0, lw, lh))
    assert half == pytest.approx(p.match_similarity - p.match_similarity_size_slope
                                 * (1 / math.sqrt(n) - 1 / math.sqrt(n0)))
    assert half < p.match_similarity
    # never below the mismatch level, and off with a zero slope
    assert v.similarity_threshold(Box(0.0, 0.0, 1.0, 1.0)) == p.mismatch_similarity
    flat = learned_verifier(VerifyParams(match_similarity_size_slope=0.0))
    assert flat.similarity_threshold(Box(0.0, 0.0, lw / 2, lh / 2)) == p.match_similarity


def test_near_equal_sizes_go_to_the_expected_one():
    # a box 1/1.2 the person's size has an interior as pure as the right box's; the ring
    # that touches the box and the size prior keep the expected size
    v = learned_verifier(VerifyParams(search_interval_frames=1))
    img = grass(1800)
    draw_person(img, 150, 80, w=20, h=58)
    (_, _, w, h), _ = v.search(img, size_wh=(20.0, 58.0), scales=(1.0, 1 / 1.2, 1.2, 1 / 1.44, 1.44))
    assert (w, h) == (20.0, 58.0)


def _app_with_identity(monkeypatch):
    """:func:`_app_looking_at` with the default re-acquisition radius (a look-alike 2 m away
    is still "near"), a still person at (5, 0) measured for 2 s."""
    app, snap = _app_looking_at(monkeypatch)
    app.config = replace(app.config, state=replace(app.config.state, reacquire_radius_m=5.0))
    for k in range(1, 21):
        app.estimator.update(np.array([5.0, 0.0]), np.eye(2) * 0.05, 0.1 * k)
    return app, snap


def _two_people(app, snap, seed, tracked_ne, other_ne):
    img = grass(seed)
    boxes = []
    for ne in (tracked_ne, other_ne):
        b = _expected_box(app, snap, ne)
        boxes.append(draw_person(img, int(b[0]), int(b[1]), w=int(round(b[2])), h=int(round(b[3]))))
    return img, boxes[0], boxes[1]


def test_identity_check_restarts_on_the_person_the_earlier_motion_predicts(monkeypatch):
    app, snap = _app_with_identity(monkeypatch)
    # apart (1.8 m; the following search reaches 3.5 box widths either side, 2 m at 5 m is its edge):
    # the estimate is kept, nothing happens
    img, tracked, _ = _two_people(app, snap, 1900, (5.0, 0.0), (5.0, 1.8))
    assert app._identity_check(img, 2.0, tracked) is None
    assert app._anchor is not None
    # the tracker has slid onto the look-alike (0.9 m off the kept estimate's prediction)
    # while the person is where the motion before the meeting says: after identity_frames
    # checks the person's box is handed back and the estimate goes back to the kept one
    found = None
    for k in range(app.config.verify.identity_frames):
        img, slid, person = _two_people(app, snap, 1901 + k, (5.0, 0.9), (5.0, 0.0))
        found = app._identity_check(img, 2.1 + 0.1 * k, slid)
        if k < app.config.verify.identity_frames - 1:
            assert found is None
    assert found is not None
    x, y, w, h = found[0]
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4
    assert "look-alike" in found[1].note
    assert app.estimator.t_s <= 1.5 + 1e-9  # rolled back to the kept estimate
    assert app._anchor is not None  # kept: the two are still near


def test_identity_check_catches_a_second_slide_while_the_look_alike_is_still_near(monkeypatch):
    # After a restart on the person the look-alike keeps walking beside them (0.9 m, nearer
    # than identity_apart_m, so no new estimate is kept); the restarted tracker slides to
    # them again and is caught again, judged by the estimate from before they met.
    app, snap = _app_with_identity(monkeypatch)
    vp = app.config.verify
    img, tracked, _ = _two_people(app, snap, 1960, (5.0, 0.0), (5.0, 1.8))
    assert app._identity_check(img, 2.0, tracked) is None
    t, found = 2.0, None
    for _ in range(2):  # slid, restarted; slid again, restarted again
        found = None
        for _k in range(vp.identity_frames):
            t += 0.1
            img, slid, person = _two_people(app, snap, 1961 + int(10 * t), (5.0, 0.9), (5.0, 0.0))
            found = app._identity_check(img, t, slid)
        assert found is not None and "look-alike" in found[1].note
        x, y, w, h = found[0]
        assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4
        for _k in range(5):  # the restarted tracker on the person, the look-alike 0.9 m beside
            t += 0.1
            img, tracked, _ = _two_people(app, snap, 1961 + int(10 * t), (5.0, 0.0), (5.0, 0.9))
            assert app._identity_check(img, t, tracked) is None


def test_identity_check_keeps_the_tracked_person_beside_a_look_alike(monkeypatch):
    app, snap = _app_with_identity(monkeypatch)
    img, tracked, _ = _two_people(app, snap, 2000, (5.0, 0.0), (5.0, 1.8))
    assert app._identity_check(img, 2.0, tracked) is None
    for k in range(10):  # a look-alike walking 0.9 m beside the person: no swap
        img, tracked, _ = _two_people(app, snap, 2001 + k, (5.0, 0.0), (5.0, 0.9))
        assert app._identity_check(img, 2.1 + 0.1 * k, tracked) is None
    # no anchor without having seen them apart first
    app2, snap2 = _app_with_identity(monkeypatch)
    for k in range(5):
        img, slid, _ = _two_people(app2, snap2, 2100 + k, (5.0, 0.9), (5.0, 0.0))
        assert app2._identity_check(img, 2.0 + 0.1 * k, slid) is None
    assert app2._anchor is None


def test_refit_grows_a_box_on_part_of_the_person_to_the_whole_person_and_only_then(monkeypatch):
    # The tracker restarted on the upper part of a person who was half behind an occluder:
    # once the whole person shows, the refit hands back their whole box; a box that already
    # holds them, or a person still half hidden, is no news.
    app, snap = _app_looking_at(monkeypatch)
    whole = _expected_box(app, snap, (5.0, 0.0))
    assert whole is not None
    img = grass(2200)
    person = draw_person(img, int(whole[0]), int(whole[1]), w=int(round(whole[2])), h=int(round(whole[3])))
    part = Box(person.x + 0.15 * person.w, person.y, 0.7 * person.w, 0.6 * person.h)  # head and top
    found = app._refit(img, 0.1, part)
    assert found is not None
    x, y, w, h = found[0]
    assert h >= 0.85 * person.h and abs(y + h - (person.y + person.h)) <= 0.12 * person.h  # feet in
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4
    assert "held part of the person" in found[1].note
    assert app._refit(img, 0.1, person) is None  # the whole person already: no news
    hidden = img.copy()
    cut = int(person.y + 0.6 * person.h)
    hidden[cut:int(person.y + person.h) + 3, int(person.x) - 6:int(person.x + person.w) + 6] = (150, 150, 150)
    assert app._refit(hidden, 0.1, part) is None  # the lower half behind a grey wall: nothing larger
    # someone nearer (taller in the picture, their head lower) walking in front of the person
    # whose upper part the tracker holds: not taken for the rest of them
    front = grass(2201)
    draw_person(front, int(whole[0]), int(whole[1]), w=int(round(whole[2])), h=int(round(whole[3])))
    fw, fh = int(round(1.3 * whole[2])), int(round(1.3 * whole[3]))
    draw_person(front, int(whole[0] + 0.5 * whole[2] - 0.5 * fw), int(whole[1] + 0.45 * whole[3]), w=fw, h=fh)
    got = app._refit(front, 0.1, part)
    assert got is None, got


def test_identity_check_does_not_restart_when_both_are_far_from_the_kept_prediction(monkeypatch):
    # the kept estimate says (5, 0); the tracked one stands 2.6 m from it, the other 1.9 m
    # (their fixes: about 2.4 and 1.7 m): the margin alone would favour the other — and
    # without identity_match_m it restarts there — but neither is where the earlier motion
    # predicts the person: the prediction is what is off, not the tracker
    app, snap = _app_with_identity(monkeypatch)
    img, tracked, _ = _two_people(app, snap, 1950, (5.0, 0.0), (5.0, 1.8))
    assert app._identity_check(img, 2.0, tracked) is None
    assert app._anchor is not None
    vp = app.config.verify
    assert 1.9 > vp.identity_match_m and 2.6 - 1.9 > vp.identity_margin_m
    for k in range(vp.identity_frames + 2):
        img, slid, _ = _two_people(app, snap, 1951 + k, (5.0, 2.6), (5.0, -1.9))
        assert app._identity_check(img, 2.1 + 0.1 * k, slid) is None
    assert app._identity_streak == 0


@pytest.mark.parametrize("interval", [1, 3])
def test_a_break_in_the_motion_restarts_on_the_person_where_the_earlier_motion_leads(monkeypatch, interval):
    # A look-alike passed between the camera and the person and took the tracker without
    # ever being seen apart from them: the tracked box's fix jumps 2.4 m from where the
    # estimate of half a second before predicts the person (a break), and the person is
    # there: after identity_frames checks that ran a search (one frame in
    # search_interval_frames) their box is handed back and the estimate goes back to the
    # one from before the break.
    app, snap = _app_with_identity(monkeypatch)
    app.config = replace(app.config, verify=replace(app.config.verify, search_interval_frames=interval))
    app.verifier.params = app.config.verify  # the search's own throttle
    vp = app.config.verify
    assert 2.4 > vp.identity_break_m
    found, calls = None, 0
    while found is None and calls < vp.identity_frames * interval + 1:
        img, slid, person = _two_people(app, snap, 2300 + calls, (5.0, 2.4), (5.0, 0.0))
        found = app._identity_check(img, 2.1 + 0.03 * calls, slid)
        calls += 1
        assert found is not None or app._break is not None
    assert found is not None
    assert calls >= vp.identity_frames + (interval - 1) * (vp.identity_frames - 1)  # no sooner
    x, y, w, h = found[0]
    assert abs(x + w / 2 - (person.x + person.w / 2)) <= 4
    assert "broke from the motion" in found[1].note
    assert app._break is None and app.estimator.t_s <= 1.5 + 1e-9  # rolled back


def test_no_break_or_anchor_is_taken_from_an_estimate_from_before_a_roll_back(monkeypatch):
    # The estimate was just rolled back a second (a restart on the person after the tracker
    # had slid to a look-alike): measurements since then are fresh, and "the estimate of half
    # a second before" is the one from before the gap, which predicts a person who may have
    # turned since. A look-alike found where it leads is no evidence (in `crossing` that
    # restarted the tracker straight back on the look-alike): no break is started. The same
    # jump half a second after a dense history is a break.
    app, snap = _app_with_identity(monkeypatch)
    vp = app.config.verify
    assert app.estimator.rollback(1.0)  # back to the estimate of 1.0 s
    for t in (2.1, 2.2):
        app.estimator.update(np.array([5.0, 0.0]), np.eye(2) * 0.05, t)
    img, jumped, _ = _two_people(app, snap, 2600, (5.0, 2.4), (5.0, 0.0))
    assert app._identity_check(img, 2.25, jumped) is None
    assert app._break is None
    # nor is it kept as the person's motion from before a meeting (the identity check's anchor)
    img, tracked, _ = _two_people(app, snap, 2601, (5.0, 0.0), (5.0, 1.8))
    assert app._identity_check(img, 2.25, tracked) is None
    assert app._anchor is None
    fresh, _ = _app_with_identity(monkeypatch)
    assert 2.0 - 1.5 + 0.1 <= 2.0 * vp.identity_anchor_lag_s
    fresh._identity_check(img, 2.1, jumped)
    assert fresh._break is not None


def test_a_break_in_the_motion_with_nobody_where_it_led_changes_nothing(monkeypatch):
    # The person really turned (the fix left the straight-line prediction) and nobody of their
    # colours is where the old motion leads: no restart; the kept estimate is let go after
    # identity_break_hold_s, and a fix back on the motion starts no break.
    app, snap = _app_with_identity(monkeypatch)
    vp = app.config.verify
    t = 2.1
    while t < 2.1 + vp.identity_break_hold_s - 0.05:
        img, turned, _ = _two_people(app, snap, 2400 + int(10 * t), (5.0, 2.4), (5.0, 6.0))
        assert app._identity_check(img, t, turned) is None
        assert app._break is not None and app._break_streak == 0
        t += 0.1
    img, back, _ = _two_people(app, snap, 2499, (5.0, 0.3), (5.0, 6.0))
    assert app._identity_check(img, 2.1 + vp.identity_break_hold_s + 0.1, back) is None
    assert app._break is None
    # identity_break_m 0: no break is looked for
    app2, snap2 = _app_with_identity(monkeypatch)
    app2.config = replace(app2.config, verify=replace(app2.config.verify, identity_break_m=0.0))
    img, slid, _ = _two_people(app2, snap2, 2500, (5.0, 2.4), (5.0, 0.0))
    assert app2._identity_check(img, 2.1, slid) is None and app2._break is None
