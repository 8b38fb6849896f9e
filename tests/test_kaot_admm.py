"""KAOT/BACF filter learning against known answers (kaot-spec.md §4, §12 T1–T4, T6, T9)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.fft

from tracker.kaot.admm import (
    admm_train,
    g_step_sherman_morrison,
    g_step_woodbury,
    h_step,
    irfft2,
    rfft2,
)
from tracker.kaot.detection import responses
from tracker.kaot.geometry import gaussian_label


def _problem(grid=10, d=3, support=(4, 3), p=3, seed=0):
    rng = np.random.default_rng(seed)
    xs = rng.standard_normal((p + 1, d, grid, grid))
    r0 = grid // 2 - support[0] // 2
    c0 = grid // 2 - support[1] // 2
    rows, cols = slice(r0, r0 + support[0]), slice(c0, c0 + support[1])
    y = gaussian_label(grid, 0.9)
    htil = rng.standard_normal((d, support[0], support[1]))
    return xs, y, rows, cols, htil


def _dense_minimiser(xs, weights, y, rows, cols, lam, gamma, htil):
    """argmin E(h) of §4.1 by a dense normal-equation solve over the support variables."""
    p1, d, f, _ = xs.shape
    sup = [(r, c) for r in range(rows.start, rows.stop) for c in range(cols.start, cols.stop)]
    taus = [(a, b) for a in range(f) for b in range(f)]
    n_var = d * len(sup)
    lhs = (lam + gamma) * np.eye(n_var)
    rhs = gamma * htil.reshape(-1)
    for p in range(p1):
        a = np.zeros((len(taus), n_var))
        for t, (ta, tb) in enumerate(taus):
            for dd in range(d):
                for j, (r, c) in enumerate(sup):
                    # r_p(τ) = Σ_n' x_p(n' − τ) h(n')
                    a[t, dd * len(sup) + j] = xs[p, dd, (r - ta) % f, (c - tb) % f]
        lhs += weights[p] * a.T @ a
        if p == 0:
            rhs = rhs + a.T @ y.reshape(-1)
    return np.linalg.solve(lhs, rhs).reshape(d, rows.stop - rows.start, cols.stop - cols.start)


def _run_admm(xs, weights, y, rows, cols, lam, gamma, htil, **kw):
    f = xs.shape[-1]
    spectra = rfft2(xs.astype(np.float32))
    ctx = spectra[1:] if xs.shape[0] > 1 else None
    return admm_train(
        spectra[0],
        rfft2(y).real.astype(np.float32),
        f,
        rows,
        cols,
        lam=lam,
        gamma=gamma,
        keyfilter_block=None if htil is None else htil.astype(np.float32),
        context_f=ctx,
        context_weights=None if ctx is None else weights[1:],
        **kw,
    )


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("grid", [10, 9])
def test_admm_with_fixed_penalty_converges_to_the_dense_least_squares_minimiser(grid, backend):
    xs, y, rows, cols, htil = _problem(grid=grid)
    weights = np.array([1.0, 0.28, 0.2, 0.1])
    want = _dense_minimiser(xs, weights, y, rows, cols, 0.01, 5.0, htil)
    got = _run_admm(
        xs, weights, y, rows, cols, 0.01, 5.0, htil, beta=1.0, iterations=300, backend=backend
    ).h_block
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < 1e-5  # complex64 arithmetic


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_admm_without_context_or_keyfilter_solves_the_bacf_objective(backend):
    xs, y, rows, cols, _ = _problem(p=0, seed=1)
    weights = np.array([1.0])
    want = _dense_minimiser(xs, weights, y, rows, cols, 0.01, 0.0, np.zeros((3, 4, 3)))
    got = _run_admm(
        xs, weights, y, rows, cols, 0.01, 0.0, None, beta=1.0, iterations=300, backend=backend
    ).h_block
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < 1e-5


def test_two_iteration_schedule_does_not_converge_as_the_spec_expects():
    xs, y, rows, cols, htil = _problem(seed=2)
    weights = np.array([1.0, 0.28, 0.2, 0.1])
    want = _dense_minimiser(xs, weights, y, rows, cols, 0.01, 5.0, htil)
    got = _run_admm(xs, weights, y, rows, cols, 0.01, 5.0, htil).h_block
    assert np.linalg.norm(got - want) / np.linalg.norm(want) > 0.05


def test_woodbury_g_step_equals_a_dense_per_frequency_solve():
    rng = np.random.default_rng(3)
    p1, d, f = 9, 6, 8
    xs_f = rfft2(rng.standard_normal((p1, d, f, f)))
    q_f = rfft2(rng.standard_normal((d, f, f)))
    c = np.concatenate([[1.0], rng.uniform(0.05, 0.3, p1 - 1)])
    n_mu = f * f * 1.0
    got = g_step_woodbury(xs_f, c, q_f, n_mu)
    xs128, q128 = xs_f.astype(np.complex128), q_f.astype(np.complex128)
    for i in range(f):
        for j in range(f // 2 + 1):
            x = xs128[:, :, i, j].T  # (D, P+1)
            a = (x * c[None]) @ x.conj().T + n_mu * np.eye(d)
            want = np.linalg.solve(a, q128[:, i, j])
            assert np.allclose(got[:, i, j], want, rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_woodbury_with_only_the_model_equals_sherman_morrison():
    rng = np.random.default_rng(4)
    x_f = rfft2(rng.standard_normal((5, 12, 12)).astype(np.float32))
    q_f = rfft2(rng.standard_normal((5, 12, 12)).astype(np.float32))
    sm = g_step_sherman_morrison(x_f, q_f, 144.0)
    wb = g_step_woodbury(x_f[None], np.array([1.0]), q_f, 144.0)
    assert np.allclose(sm, wb, rtol=1e-5, atol=1e-5 * np.abs(sm).max())


def test_first_iteration_is_ridge_regression_with_ridge_n():
    xs, y, rows, cols, _ = _problem(p=0, seed=5)
    f = xs.shape[-1]
    x_f = rfft2(xs[0])
    y_f = rfft2(y).real
    want = x_f * y_f / (np.sum(np.abs(x_f) ** 2, axis=0) + f * f)
    got = _run_admm(xs, np.array([1.0]), y, rows, cols, 0.01, 0.0, None, iterations=1).g_f
    assert np.allclose(got, want, rtol=1e-4, atol=1e-6 * np.abs(want).max())


def _full_spectrum_admm(x0, ctx, weights, y, rows, cols, lam, gamma, htil, iters=2, beta=20.0):
    """Reference ADMM on full complex128 spectra (fft2/ifft2), per §4.3–4.5."""
    f = x0.shape[-1]
    n = f * f
    fft = lambda a: scipy.fft.fft2(a, axes=(-2, -1))  # noqa: E731
    ifft = lambda a: scipy.fft.ifft2(a, axes=(-2, -1))  # noqa: E731
    xs = fft(np.concatenate([x0[None], ctx], axis=0))
    c = np.concatenate([[1.0], weights])
    yf = fft(y)
    mask = np.zeros((f, f))
    mask[rows, cols] = 1.0
    htil_full = np.zeros_like(x0)
    htil_full[:, rows, cols] = htil
    mu, zeta, hh = 1.0, np.zeros_like(xs[0]), np.zeros_like(xs[0])
    for _ in range(iters):
        q = yf[None] * xs[0] - n * zeta + n * mu * hh
        g = np.empty_like(q)
        for i in range(f):
            for j in range(f):
                x = xs[:, :, i, j].T
                a = (x * c[None]) @ x.conj().T + n * mu * np.eye(x.shape[0])
                g[:, i, j] = np.linalg.solve(a, q[:, i, j])
        h = mask * (n * ifft(mu * g + zeta) + gamma * htil_full) / (n * mu + lam + gamma)
        imag_ratio = np.abs(h.imag).max() / np.abs(h.real).max()
        h = h.real
        hh = fft(h)
        zeta = zeta + mu * (g - hh)
        mu = min(beta * mu, 1e4)
    return g, h, imag_ratio


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("grid", [11, 12])
def test_half_spectrum_pipeline_equals_the_full_spectrum_one(grid, backend):
    rng = np.random.default_rng(6)
    d, p = 4, 8
    x0 = rng.standard_normal((d, grid, grid))
    ctx = rng.standard_normal((p, d, grid, grid))
    weights = rng.uniform(0.1, 0.28, p)
    rows, cols = slice(4, 8), slice(3, 9)
    htil = rng.standard_normal((d, 4, 6))
    y = gaussian_label(grid, 1.0)
    g_full, h_full, imag_ratio = _full_spectrum_admm(x0, ctx, weights, y, rows, cols, 0.01, 30.0, htil)
    res = admm_train(
        rfft2(x0.astype(np.float32)),
        rfft2(y).real.astype(np.float32),
        grid,
        rows,
        cols,
        lam=0.01,
        gamma=30.0,
        keyfilter_block=htil.astype(np.float32),
        context_f=rfft2(ctx.astype(np.float32)),
        context_weights=weights,
        backend=backend,
    )
    half = g_full[..., : grid // 2 + 1]
    assert np.linalg.norm(res.g_f - half) / np.linalg.norm(half) < 1e-5
    want_h = h_full[:, rows, cols]
    assert np.linalg.norm(res.h_block - want_h) / np.linalg.norm(want_h) < 1e-5
    assert imag_ratio < 1e-6
    z = rng.standard_normal((3, d, grid, grid))
    r_half = responses(res.g_f, rfft2(z.astype(np.float32)), grid)
    r_full = np.real(scipy.fft.ifft2(np.sum(np.conj(g_full)[None] * scipy.fft.fft2(z), axis=1)))
    assert np.abs(r_half - r_full).max() < 1e-5 * np.abs(r_full).max()


def test_keyfilter_weight_with_zero_keyfilter_equals_a_larger_ridge():
    xs, y, rows, cols, _ = _problem(p=0, seed=7)
    zero = np.zeros((3, 4, 3))
    a = _run_admm(xs, np.array([1.0]), y, rows, cols, 0.01, 40.0, zero)
    b = _run_admm(xs, np.array([1.0]), y, rows, cols, 40.01, 0.0, None)
    assert np.allclose(a.g_f, b.g_f, rtol=1e-6, atol=1e-7 * np.abs(b.g_f).max())
    assert np.allclose(a.h_block, b.h_block, rtol=1e-6, atol=1e-7 * np.abs(b.h_block).max())


def test_keyfilter_pulls_the_filter_toward_it_in_proportion_to_gamma():
    xs, y, rows, cols, htil = _problem(p=0, seed=8)
    base = _run_admm(xs, np.array([1.0]), y, rows, cols, 0.01, 0.0, htil).h_block
    small = _run_admm(xs, np.array([1.0]), y, rows, cols, 0.01, 1.0, htil).h_block
    big = _run_admm(xs, np.array([1.0]), y, rows, cols, 0.01, 1000.0, htil).h_block
    d_small = np.linalg.norm(small - htil)
    d_big = np.linalg.norm(big - htil)
    assert d_big < d_small < np.linalg.norm(base - htil) + 1e-9


def test_responses_are_invariant_to_an_orthogonal_change_of_channel_basis():
    rng = np.random.default_rng(9)
    d, f, p = 6, 12, 8
    x0 = rng.standard_normal((d, f, f))
    ctx = rng.standard_normal((p, d, f, f))
    htil = rng.standard_normal((d, 4, 4))
    z = rng.standard_normal((5, d, f, f))
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    rot = lambda a: np.einsum("ed,...dij->...eij", q, a)  # noqa: E731
    y_f = rfft2(gaussian_label(f, 1.0)).real.astype(np.float32)
    rows = cols = slice(4, 8)
    weights = rng.uniform(0.1, 0.28, p)

    def resp(x0, ctx, htil, z):
        r = admm_train(
            rfft2(x0.astype(np.float32)), y_f, f, rows, cols, 0.01, 25.0, htil.astype(np.float32),
            context_f=rfft2(ctx.astype(np.float32)), context_weights=weights,
        )
        return responses(r.g_f, rfft2(z.astype(np.float32)), f)

    a = resp(x0, ctx, htil, z)
    b = resp(rot(x0), rot(ctx), rot(htil), rot(z))
    c = resp(x0[::-1], ctx[:, ::-1], htil[::-1], z[:, ::-1])
    assert np.abs(a - b).max() < 1e-5 * np.abs(a).max()
    assert np.abs(a - c).max() < 1e-5 * np.abs(a).max()


def test_h_step_is_zero_off_the_support_and_real():
    rng = np.random.default_rng(10)
    g_f = rfft2(rng.standard_normal((2, 8, 8)).astype(np.float32))
    block = h_step(g_f, None, 1.0, 8, slice(2, 5), slice(3, 6), 0.01, 0.0, None)
    assert block.shape == (2, 3, 3) and block.dtype == np.float32
    full = 64 * irfft2(g_f, 8) / (64 + 0.01)
    assert np.allclose(block, full[:, 2:5, 3:6], rtol=1e-5)


def test_batched_hpd_solver_matches_lapack():
    from tracker.kaot.admm import solve_hpd_batched

    rng = np.random.default_rng(11)
    n, k = 9, 50
    a = rng.standard_normal((k, n, n)) + 1j * rng.standard_normal((k, n, n))
    system = a @ np.conj(a.transpose(0, 2, 1)) + 0.5 * np.eye(n)  # HPD
    rhs = rng.standard_normal((k, n)) + 1j * rng.standard_normal((k, n))
    want = np.linalg.solve(system, rhs[:, :, None])[:, :, 0]
    got = solve_hpd_batched(np.ascontiguousarray(system.transpose(1, 2, 0)), rhs.T.copy()).T
    assert np.abs(got - want).max() < 1e-10 * np.abs(want).max()


def test_matlab_rank1_surrogate_is_exact_only_without_context():
    from tracker.kaot.admm import g_step_rank1

    rng = np.random.default_rng(12)
    xs_f = rfft2(rng.standard_normal((3, 4, 8, 8)).astype(np.float32))
    q_f = rfft2(rng.standard_normal((4, 8, 8)).astype(np.float32))
    c = np.array([1.0, 0.28, 0.14])
    sm = g_step_sherman_morrison(xs_f[0], q_f, 64.0)
    assert np.allclose(g_step_rank1(xs_f[:1], c[:1], q_f, 64.0), sm, rtol=1e-5, atol=1e-6)
    exact = g_step_woodbury(xs_f, c, q_f, 64.0)
    rank1 = g_step_rank1(xs_f, c, q_f, 64.0)
    assert np.linalg.norm(rank1 - exact) > 1e-3 * np.linalg.norm(exact)


def test_compiled_and_numpy_context_solvers_agree_on_a_tracker_sized_problem():
    rng = np.random.default_rng(13)
    d, f, p = 42, 63, 8
    x_f = rfft2(rng.standard_normal((p + 1, d, f, f)).astype(np.float32))
    y_f = rfft2(gaussian_label(f, 0.8173)).real.astype(np.float32)
    htil = rng.standard_normal((d, 19, 9)).astype(np.float32) * 0.01
    kw = dict(context_f=x_f[1:], context_weights=np.full(p, 0.2), keyfilter_block=htil)
    a = admm_train(x_f[0], y_f, f, slice(22, 41), slice(27, 36), 0.01, 20.0, backend="numba", **kw)
    b = admm_train(x_f[0], y_f, f, slice(22, 41), slice(27, 36), 0.01, 20.0, backend="numpy", **kw)
    assert np.linalg.norm(a.g_f - b.g_f) / np.linalg.norm(b.g_f) < 1e-5
    assert np.linalg.norm(a.h_block - b.h_block) / np.linalg.norm(b.h_block) < 1e-5


@pytest.mark.parametrize("iterations", [1, 2, 3])
@pytest.mark.parametrize("want_h", [False, True])
def test_compiled_and_numpy_paths_without_context_agree_on_a_tracker_sized_problem(iterations, want_h):
    pytest.importorskip("numba")
    rng = np.random.default_rng(14)
    d, f = 31, 50
    x_f = rfft2(rng.standard_normal((d, f, f)).astype(np.float32))
    y_f = rfft2(gaussian_label(f, 0.9)).real.astype(np.float32)
    htil = rng.standard_normal((d, 14, 26)).astype(np.float32) * 0.01
    kw = dict(keyfilter_block=htil, beta=10.0, iterations=iterations, want_h=want_h)
    rows, cols = slice(18, 32), slice(12, 38)
    a = admm_train(x_f, y_f, f, rows, cols, 0.01, 20.0, backend="numba", **kw)
    b = admm_train(x_f, y_f, f, rows, cols, 0.01, 20.0, backend="numpy", **kw)
    assert a.g_f.dtype == b.g_f.dtype == np.complex64 and a.g_f.shape == b.g_f.shape
    assert np.linalg.norm(a.g_f - b.g_f) / np.linalg.norm(b.g_f) < 1e-6
    if want_h:
        assert np.linalg.norm(a.h_block - b.h_block) / np.linalg.norm(b.h_block) < 1e-6
    else:
        assert a.h_block is None and b.h_block is None
