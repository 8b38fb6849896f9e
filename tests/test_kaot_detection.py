"""KAOT detection: Newton refinement, self response, feature-grid equivariance (§6, T5, T7, T13)."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.kaot.admm import admm_train, rfft2
from tracker.kaot.detection import (
    detect,
    integer_peaks,
    newton_refine,
    peak_to_sidelobe,
    responses,
)
from tracker.kaot.geometry import gaussian_label, hann_window, setup_geometry


def _periodic_gaussian(f: int, delta: tuple[float, float], sigma: float) -> np.ndarray:
    """R(τ) = Σ_wraps exp(−|τ − δ|²/(2σ²)) on an f×f torus, index 0 = zero shift."""
    t = np.arange(f, dtype=np.float64)
    out = np.zeros((f, f))
    for wr in (-1, 0, 1):
        for wc in (-1, 0, 1):
            dr = t[:, None] - delta[0] - wr * f
            dc = t[None, :] - delta[1] - wc * f
            out += np.exp(-(dr**2 + dc**2) / (2 * sigma**2))
    return out


@pytest.mark.parametrize("delta", [(2.3, -1.7), (-10.4, 7.9), (0.49, 0.51)])
@pytest.mark.parametrize("f", [32, 33])
def test_newton_finds_the_subcell_peak_of_a_smooth_response(delta, f):
    resp = _periodic_gaussian(f, delta, 1.5)[None]
    d_r, d_c, value = newton_refine(resp, 5)
    assert d_r[0] == pytest.approx(delta[0], abs=0.02)
    assert d_c[0] == pytest.approx(delta[1], abs=0.02)
    _, _, m0 = integer_peaks(resp)
    assert value[0] >= m0[0]


def test_newton_keeps_the_integer_peak_when_the_refinement_is_worse_or_not_finite():
    rng = np.random.default_rng(0)
    noisy = rng.standard_normal((3, 16, 16))
    noisy[1] = 0.0  # flat map: singular Hessian
    d_r, d_c, value = newton_refine(noisy, 5)
    a, b, m0 = integer_peaks(noisy)
    assert np.all(np.isfinite(d_r)) and np.all(np.isfinite(d_c)) and np.all(np.isfinite(value))
    assert np.all(value >= m0)
    assert d_r[1] == a[1] and d_c[1] == b[1]


@pytest.mark.parametrize("iterations", [1, 5, 50])
def test_compiled_newton_loop_gives_the_numpy_loop_results(iterations):
    pytest.importorskip("numba")
    rng = np.random.default_rng(3)
    maps = [_periodic_gaussian(50, tuple(rng.uniform(-20, 20, 2)), 1.5) for _ in range(4)]
    resp = np.stack(maps) + 0.05 * rng.standard_normal((4, 50, 50))
    resp = np.concatenate([resp, np.zeros((1, 50, 50))])  # flat map: singular Hessian
    resp = np.concatenate([resp, rng.standard_normal((1, 50, 50))])  # refinement rejected
    ref = newton_refine(resp, iterations, backend="numpy")
    got = newton_refine(resp, iterations, backend="numba")
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    a, b, _ = integer_peaks(resp)
    assert got[0][4] == a[4] and got[1][4] == b[4]


def test_compiled_response_spectra_equal_the_numpy_sum_to_float32_rounding():
    pytest.importorskip("numba")
    from tracker.kaot.detection import response_spectra

    rng = np.random.default_rng(5)
    g_f = rfft2(rng.standard_normal((31, 50, 50)).astype(np.float32))
    z_f = rfft2(rng.standard_normal((5, 31, 50, 50)).astype(np.float32))
    a = response_spectra(g_f, z_f, backend="numba")
    b = response_spectra(g_f, z_f, backend="numpy")
    assert a.dtype == b.dtype == np.complex64 and a.shape == b.shape == (5, 50, 26)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.abs(b).max())


def test_integer_peak_indices_become_signed_shifts():
    resp = np.zeros((1, 9, 10))
    resp[0, 8, 1] = 1.0
    a, b, m = integer_peaks(resp)
    assert (a[0], b[0], m[0]) == (-1.0, 1.0, 1.0)
    resp[0] = 0.0
    resp[0, 4, 5] = 1.0  # index F/2 of an even axis is +F/2 (signed FFT order)
    a, b, _ = integer_peaks(resp)
    assert (a[0], b[0]) == (4.0, 5.0)


def _smooth_features(rng, d, f):
    import cv2

    x = rng.standard_normal((d, f, f)).astype(np.float32)
    return np.stack([cv2.GaussianBlur(c, (0, 0), 1.5) for c in x])


def _trained_filter(x_win, geom):
    f = geom.grid
    y_f = rfft2(gaussian_label(f, geom.sigma_cells)).real.astype(np.float32)
    return admm_train(
        rfft2(x_win), y_f, f, geom.support_rows, geom.support_cols, 0.01, 0.0, None
    ).g_f


def test_a_filter_applied_to_its_own_training_sample_peaks_at_zero_shift():
    geom = setup_geometry((0.0, 0.0, 40, 80))
    rng = np.random.default_rng(1)
    x = _smooth_features(rng, 8, geom.grid) * hann_window(geom.grid).astype(np.float32)
    g_f = _trained_filter(x, geom)
    det = detect(g_f, rfft2(x)[None], geom.grid)
    assert det.scale_index == 0
    assert np.hypot(*det.shift_cells) < 0.05


@pytest.mark.parametrize("shift", [(2, -3), (-5, 4), (0, 7)])
def test_circularly_shifted_features_shift_the_refined_peak_by_exactly_that(shift):
    geom = setup_geometry((0.0, 0.0, 40, 80))
    rng = np.random.default_rng(2)
    x = _smooth_features(rng, 8, geom.grid) * hann_window(geom.grid).astype(np.float32)
    g_f = _trained_filter(x, geom)
    z = _smooth_features(rng, 8, geom.grid) * 0.3 + x
    base = detect(g_f, rfft2(z)[None], geom.grid).shift_cells
    moved = detect(g_f, rfft2(np.roll(z, shift, axis=(1, 2)))[None], geom.grid).shift_cells
    assert moved[0] - base[0] == pytest.approx(shift[0], abs=1e-3)
    assert moved[1] - base[1] == pytest.approx(shift[1], abs=1e-3)


def test_detection_chooses_the_scale_with_the_highest_peak():
    geom = setup_geometry((0.0, 0.0, 50, 50))
    rng = np.random.default_rng(3)
    x = _smooth_features(rng, 4, geom.grid) * hann_window(geom.grid).astype(np.float32)
    g_f = _trained_filter(x, geom)
    z = np.stack([x * s for s in (0.2, 0.5, 1.0, 0.5, 0.2)])
    det = detect(g_f, rfft2(z), geom.grid)
    assert det.scale_index == 2
    r = responses(g_f, rfft2(z), geom.grid)
    # the refined peak is at least the integer maximum and close to it
    assert float(r[2].max()) <= det.value <= 1.02 * float(r[2].max())


def test_peak_to_sidelobe_is_high_for_a_sharp_peak_and_low_for_noise():
    rng = np.random.default_rng(4)
    sharp = _periodic_gaussian(63, (0.0, 0.0), 1.0) + 0.01 * rng.standard_normal((63, 63))
    noise = rng.standard_normal((63, 63))
    assert peak_to_sidelobe(sharp) > 20.0
    assert peak_to_sidelobe(noise) < 5.0
    assert peak_to_sidelobe(np.zeros((63, 63))) == 0.0
