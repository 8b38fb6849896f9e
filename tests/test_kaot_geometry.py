"""KAOT set-up geometry, label, window, schedules and patch sampling (kaot-spec.md §2, §3.1, §5)."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.kaot.geometry import (
    context_centres,
    context_scores,
    gaussian_label,
    hann_window,
    is_context_frame,
    is_keyfilter_frame,
    round_half_up,
    scale_factors,
    scale_limits,
    setup_geometry,
    signed_fft_index,
    support_mask,
)
from tracker.kaot.sampling import extract_patch, patch_indices

# §2.2 worked examples: (w, h) → csf, base (h, w), S, F, m, Ω rows, Ω cols, σ, S_vert/horz/diag.
WORKED = [
    ((40, 80), 1.01823, (78.57, 39.28), 252, 63, (19, 9), (22, 40), (27, 35), 0.8173, (0.140, 0.280, 0.125)),
    ((80, 40), 1.01823, (39.28, 78.57), 252, 63, (9, 19), (27, 35), (22, 40), 0.8173, (0.280, 0.140, 0.125)),
    ((50, 50), 1.0, (50.0, 50.0), 224, 56, (12, 12), (22, 33), (22, 33), 0.75, (0.28, 0.28, 0.198)),
    ((20, 20), 0.45, (44.44, 44.44), 200, 50, (11, 11), (20, 30), (20, 30), 0.6875, (0.28, 0.28, 0.198)),
    ((400, 300), 6.2354, (48.11, 64.15), 252, 63, (12, 16), (25, 36), (23, 38), 0.866, (0.28, 0.21, 0.168)),
]


@pytest.mark.parametrize("row", WORKED, ids=lambda r: f"{r[0][0]}x{r[0][1]}")
def test_geometry_reproduces_the_worked_example_table(row):
    (w, h), csf, base, s, f, m, rows, cols, sigma, scores = row
    g = setup_geometry((10.0, 20.0, w, h))
    assert g.csf == pytest.approx(csf, abs=1e-4)
    assert g.base_sz == pytest.approx(base, abs=5e-3)
    assert g.window_px == s and g.grid == f and g.n_cells == f * f
    assert g.support == m
    assert (g.support_rows.start, g.support_rows.stop - 1) == rows
    assert (g.support_cols.start, g.support_cols.stop - 1) == cols
    assert g.sigma_cells == pytest.approx(sigma, abs=1e-4)
    got = context_scores(w, h)
    assert got[[0, 2, 4]] == pytest.approx(scores, abs=1e-3)
    assert np.all(got[:2] == got[0]) and np.all(got[2:4] == got[2]) and np.all(got[4:] == got[4])


def test_source_patch_sides_of_the_five_scales_match_the_spec():
    g = setup_geometry((0.0, 0.0, 40, 80))
    sides = round_half_up(g.window_px * g.csf * scale_factors(5, 1.01))
    assert sides.tolist() == [252, 254, 257, 259, 262]


def test_initial_position_is_the_zero_based_box_centre():
    g = setup_geometry((10.0, 20.0, 40, 80))
    assert g.pos == (20.0 + 79 / 2, 10.0 + 39 / 2)


def test_round_half_up_rounds_exact_halves_up_unlike_numpy():
    assert round_half_up(62.5) == 63 and int(np.round(62.5)) == 62
    assert round_half_up(2.5) == 3 and round_half_up(2.4999) == 2
    assert round_half_up(-2.5) == -2 and round_half_up(-2.6) == -3
    assert round_half_up(np.array([0.5, 1.5, 2.5])).tolist() == [1, 2, 3]


def test_signed_fft_index_orders_frequencies_like_numpy_and_keeps_plus_nyquist():
    assert signed_fft_index(5).tolist() == [0, 1, 2, -2, -1]
    assert signed_fft_index(6).tolist() == [0, 1, 2, 3, -2, -1]
    for n in (1, 2, 7, 8, 63):
        idx = signed_fft_index(n)
        assert np.all(np.mod(idx, n) == np.arange(n))


@pytest.mark.parametrize("grid", [50, 56, 63])
def test_label_peaks_at_origin_is_even_and_has_a_real_spectrum(grid):
    y = gaussian_label(grid, 0.8173)
    assert y[0, 0] == 1.0 and y.max() == 1.0
    rev = np.roll(y[::-1, ::-1], 1, axis=(0, 1))  # y(−i mod F, −j mod F)
    assert np.array_equal(y, rev)
    yf = np.fft.fft2(y)
    assert np.max(np.abs(yf.imag)) < 1e-6 * np.max(np.abs(yf))


def test_hann_window_is_symmetric_and_zero_on_the_border():
    w = hann_window(63)
    assert w.shape == (63, 63)
    assert np.all(w[0] == 0) and np.all(w[:, -1] == 0)
    assert w[31, 31] == pytest.approx(1.0)
    assert np.allclose(w, w[::-1, ::-1])


def test_schedule_replaces_keyfilters_every_8_and_learns_context_every_16_frames():
    key = [k for k in range(1, 41) if is_keyfilter_frame(k, 8)]
    ctx = [k for k in range(1, 41) if is_context_frame(k, 16)]
    assert key == [1, 8, 16, 24, 32, 40]
    assert ctx == [1, 16, 32]


def test_context_centres_tile_the_three_by_three_neighbourhood():
    c = context_centres((100.0, 200.0), (80.0, 40.0))
    expected = {(20, 200), (180, 200), (100, 160), (100, 240), (20, 160), (20, 240), (180, 160), (180, 240)}
    assert {tuple(v) for v in c.tolist()} == expected
    assert c.tolist()[0] == [20, 200] and c.tolist()[2] == [100, 160]
    # half-pixel centres are rounded up (round⁺, pitfall 8)
    assert context_centres((10.5, 10.5), (3.0, 3.0)).tolist()[0] == [8, 11]


def test_scale_limits_let_the_window_shrink_to_5_px_and_the_target_grow_to_the_image():
    g = setup_geometry((0.0, 0.0, 40, 80))
    lo, hi = scale_limits(g.window_px, g.base_sz, (480, 640), 1.01)
    assert lo * g.window_px == pytest.approx(5.0, rel=0.011) and lo * g.window_px <= 5.0 * 1.01
    assert hi * g.base_sz[0] <= 480.0 and hi * 1.01 * g.base_sz[0] > 480.0


@pytest.mark.parametrize("w,h", [(2, 200), (400, 3), (3, 3), (1000, 2)])
def test_degenerate_boxes_give_a_non_empty_support_inside_the_grid(w, h):
    g = setup_geometry((0.0, 0.0, w, h))
    m_r, m_c = g.support
    assert 1 <= m_r <= g.grid and 1 <= m_c <= g.grid
    mask = support_mask(g)
    assert mask.sum() == m_r * m_c
    assert g.sigma_cells > 0


# ---------------------------------------------------------------------------- sampling


def test_patch_indices_follow_matlab_floor_plus_one_convention():
    # MATLAB floor(pos) + (1:L) − floor(L/2) with pos 1-based 11 → 0-based centre 10.
    start, stop = patch_indices(10.0, 6)
    assert (start, stop) == (8, 14)
    assert start + 6 // 2 - 1 == 10  # ⌊q⌋ lands at index ⌊L/2⌋ − 1


def test_patch_inside_image_equals_the_slice_when_sizes_match():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    p = extract_patch(img, (30.0, 40.0), 20, 20)
    assert np.array_equal(p, img[21:41, 31:51])


@pytest.mark.parametrize("channels", [None, 3])
def test_patches_written_into_a_stack_equal_the_patches_made_alone(channels):
    from tracker.kaot.sampling import extract_patches

    rng = np.random.default_rng(2)
    shape = (90, 120) if channels is None else (90, 120, channels)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    # inside (resized up, down, not at all), across a border, far outside, mostly outside
    centres = np.array([[45.0, 60.0], [45.0, 60.0], [45.0, 60.0], [5.0, 118.0], [-80.0, 300.0],
                        [20.0, 10.0]])
    sides = np.array([30, 64, 40, 50, 20, 200])
    for area in (True, False):
        stack = extract_patches(img, centres, sides, 40, area)
        for i in range(len(sides)):
            alone = extract_patch(img, tuple(centres[i]), int(sides[i]), 40, area)
            np.testing.assert_array_equal(stack[i], alone)
            into = np.zeros_like(alone)
            got = extract_patch(img, tuple(centres[i]), int(sides[i]), 40, area, out=into)
            assert got is into
            np.testing.assert_array_equal(into, alone)


def test_patch_outside_the_image_is_replicate_padded_by_index_clamping():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (40, 50), dtype=np.uint8)
    p = extract_patch(img, (2.0, 47.0), 16, 16)
    r = np.clip(np.arange(2 - 8 + 1, 2 - 8 + 1 + 16), 0, 39)
    c = np.clip(np.arange(47 - 8 + 1, 47 - 8 + 1 + 16), 0, 49)
    assert np.array_equal(p, img[np.ix_(r, c)])
    # entirely outside: the nearest corner pixel everywhere near it
    q = extract_patch(img, (-100.0, -100.0), 10, 10)
    assert np.all(q == img[0, 0])


def test_resize_rule_uses_linear_when_enlarging_and_area_when_shrinking():
    import cv2

    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (200, 200, 3), dtype=np.uint8)
    up = extract_patch(img, (100.0, 100.0), 50, 100)
    down = extract_patch(img, (100.0, 100.0), 150, 100)
    src_up = img[76:126, 76:126]
    src_down = img[26:176, 26:176]
    assert np.array_equal(up, cv2.resize(src_up, (100, 100), interpolation=cv2.INTER_LINEAR))
    assert np.array_equal(down, cv2.resize(src_down, (100, 100), interpolation=cv2.INTER_AREA))


def test_large_patch_mostly_outside_is_close_to_the_exact_replicate_padding():
    import cv2

    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (300, 400, 3), dtype=np.uint8), (0, 0), 3)
    side, out = 1500, 250
    fast = extract_patch(img, (10.0, 390.0), side, out).astype(np.float64)
    r = np.clip(np.arange(10 - side // 2 + 1, 10 - side // 2 + 1 + side), 0, 299)
    c = np.clip(np.arange(390 - side // 2 + 1, 390 - side // 2 + 1 + side), 0, 399)
    exact = cv2.resize(img[np.ix_(r, c)], (out, out), interpolation=cv2.INTER_AREA).astype(np.float64)
    assert fast.shape == exact.shape
    # equal up to the interpolation at the visible part's border
    assert np.median(np.abs(fast - exact)) <= 0.5
    assert np.mean(np.abs(fast - exact)) < 1.5


def test_linear_resize_option_uses_linear_interpolation_when_shrinking():
    import cv2

    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (200, 200, 3), dtype=np.uint8)
    down = extract_patch(img, (100.0, 100.0), 150, 100, area_when_shrinking=False)
    want = cv2.resize(img[26:176, 26:176], (100, 100), interpolation=cv2.INTER_LINEAR)
    assert np.array_equal(down, want)


def test_bacf_size_rule_caps_the_window_at_50_by_50_cells():
    g = setup_geometry((10.0, 20.0, 40, 80), search_area_scale=5.0, size_rule="bacf_iccv17")
    assert g.cell == 4 and g.grid == 50 and g.window_px == 200
    assert g.csf == pytest.approx(2**0.5)
    assert g.support == (14, 7)
    assert g.pos == (20.0 + 40, 10.0 + 20)  # ⌊y + ⌊h/2⌋⌋, ⌊x + ⌊w/2⌋⌋


def test_bacf_size_rule_reduces_the_cell_for_small_boxes_to_an_even_size():
    g = setup_geometry((0.0, 0.0, 16, 22), search_area_scale=5.0, size_rule="bacf_iccv17")
    # ⌈√(8800/(0.5625·2500))⌉ = 3 → 2 (even cells only), 2200 cells < 2500 → csf = 1
    assert g.cell == 2 and g.csf == 1.0
    assert g.window_px == 94 and g.grid == 47
    big = setup_geometry((0.0, 0.0, 17, 50), search_area_scale=5.0, size_rule="bacf_iccv17")
    assert big.cell == 4 and big.csf == 1.0 and big.grid == 36
