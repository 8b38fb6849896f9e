"""Filter learning of KAOT/BACF by ADMM on half spectra (kaot-spec.md §4).

Layout: spectra are channel-first half spectra ``(..., D, F, F//2+1)`` complex64 (the rfft2
of real F×F maps over the last two axes); spatial filters are ``(D, F, F)`` float32. Every
operand is the DFT of a real signal, so the half spectrum represents each per-frequency
problem exactly (the problem at −k is the conjugate of the one at +k).

The objective (§4.1) is

    E(h) = ½‖y − r_0(h)‖² + ½ Σ_p S_p ‖r_p(h)‖² + (λ/2)‖h‖² + (γ/2)‖h − h̃‖²,  h = 0 off Ω,

with ``r_p(h)`` the circular correlation of sample ``x_p`` with ``h``. x_0 is the model,
x_1..x_P the context samples and h̃ the keyfilter.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np
import scipy.fft

__all__ = [
    "context_backend",
    "rfft2",
    "irfft2",
    "AdmmResult",
    "energy",
    "g_step_sherman_morrison",
    "context_gram",
    "solve_hpd_batched",
    "g_step_woodbury",
    "g_step_rank1",
    "irfft2_block",
    "rfft2_block",
    "h_step",
    "admm_train",
]


@functools.lru_cache(maxsize=1)
def _numba_importable() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency; fallback path
        return False
    return True


def context_backend(backend: str = "auto") -> str:
    """"numba" or "numpy" for the context g-step.

    "auto" is numba unless it cannot be imported or ``KAOT_NO_NUMBA`` is set (not "0").
    """
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "auto":
        if os.environ.get("KAOT_NO_NUMBA", "") not in ("", "0") or not _numba_importable():
            return "numpy"
        return "numba"
    return backend


def rfft2(x: np.ndarray) -> np.ndarray:
    """Unnormalised half-spectrum DFT over the last two axes (scipy.fft, one thread)."""
    return scipy.fft.rfft2(x, axes=(-2, -1), workers=1)


def irfft2(x_f: np.ndarray, grid: int) -> np.ndarray:
    """Inverse of :func:`rfft2` for an F×F grid (``s`` always passed, pitfall 3)."""
    return scipy.fft.irfft2(x_f, s=(grid, grid), axes=(-2, -1), workers=1)


@dataclass(frozen=True)
class AdmmResult:
    """Output of :func:`admm_train`.

    Attributes
    ----------
    g_f : ndarray, (D, F, Fh) complex64
        ĝ of the last iteration: the detection filter (§4.5, D10). Not exactly support-limited.
    h_block : ndarray, (D, m_r, m_c) float32 or None
        The spatial filter h of the last iteration on its support Ω (zero elsewhere, D11);
        None when it was not asked for.
    """

    g_f: np.ndarray
    h_block: np.ndarray | None


def energy(x_f: np.ndarray) -> np.ndarray:
    """‖x̂(k)‖² = Σ_d |x̂_d(k)|² per frequency. (D, F, Fh) → (F, Fh) float."""
    return np.sum(x_f.real * x_f.real + x_f.imag * x_f.imag, axis=0)


def g_step_sherman_morrison(
    x_f: np.ndarray, q_f: np.ndarray, n_mu: float, xx: np.ndarray | None = None
) -> np.ndarray:
    """g-step without context (§4.3): ĝ = (q − x̂ (x̂^H q)/(‖x̂‖² + Nμ)) / (Nμ).

    Parameters
    ----------
    x_f, q_f : ndarray, (D, F, Fh) complex
        Model spectrum x̂_0 and right-hand side q.
    n_mu : float
        N·μ.
    xx : ndarray, (F, Fh), optional
        :func:`energy` of ``x_f``, to reuse across iterations.
    """
    xq = np.sum(np.conj(x_f) * q_f, axis=0)
    if xx is None:
        xx = energy(x_f)
    coef = xq / (xx + np.float32(n_mu))
    return (q_f - x_f * coef[None]) * np.float32(1.0 / n_mu)


def context_gram(samples_f: np.ndarray) -> np.ndarray:
    """Per-frequency Gram matrices X^H X of the stacked samples (§4.3).

    ``samples_f`` is (P+1, D, F, Fh); returns (P+1, P+1, K) complex128 with K = F·Fh (the
    frequency axis last, so every step below works on contiguous length-K vectors). It does
    not depend on μ. Computed pair by pair ((P+1)(P+2)/2 channel reductions, Hermitian).
    """
    p1, d = samples_f.shape[:2]
    xs = samples_f.reshape(p1, d, -1)
    conj = np.conj(xs)
    gram = np.empty((p1, p1, xs.shape[2]), dtype=np.complex128)
    for a in range(p1):
        for b in range(a, p1):
            v = np.sum(conj[a] * xs[b], axis=0)
            gram[a, b] = v
            if b != a:
                gram[b, a] = np.conj(v)
    return gram


def solve_hpd_batched(system: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve a batch of Hermitian positive-definite systems by Gaussian elimination.

    No pivoting is needed for HPD matrices (here they are also strongly diagonally dominant:
    the diagonal carries Nμ/c_p ≥ N). Vectorised over the batch, which is the last axis:
    n elimination steps on length-K vectors instead of K LAPACK calls.

    Parameters
    ----------
    system : ndarray, (n, n, K)
    rhs : ndarray, (n, K)

    Returns
    -------
    ndarray, (n, K), same dtype as ``system``.
    """
    n = system.shape[0]
    m = np.concatenate([system, rhs[:, None, :].astype(system.dtype)], axis=1)  # (n, n+1, K)
    for j in range(n - 1):
        factor = m[j + 1 :, j] / m[j, j]  # (n−j−1, K)
        m[j + 1 :, j:] -= factor[:, None, :] * m[j, None, j:]
    x = np.empty(rhs.shape, dtype=system.dtype)
    for j in range(n - 1, -1, -1):
        acc = m[j, n]
        if j < n - 1:
            acc = acc - np.sum(m[j, j + 1 : n] * x[j + 1 :], axis=0)
        x[j] = acc / m[j, j]
    return x


def g_step_woodbury(
    samples_f: np.ndarray,
    weights: np.ndarray,
    q_f: np.ndarray,
    n_mu: float,
    gram: np.ndarray | None = None,
) -> np.ndarray:
    """Exact g-step with context by Woodbury (§4.3, D1).

    Solves (Σ_p c_p x̂_p x̂_p^H + Nμ I) ĝ = q at every frequency via
    z = (Nμ C⁻¹ + X^H X)⁻¹ X^H q and ĝ = (q − X z)/(Nμ), a (P+1)×(P+1) solve per frequency
    (complex128; the systems are small).

    Parameters
    ----------
    samples_f : ndarray, (P+1, D, F, Fh) complex
        [x̂_0, x̂_1, …, x̂_P]; x̂_0 is the model.
    weights : ndarray, (P+1,)
        c = [1, S_1, …, S_P], all > 0.
    q_f : ndarray, (D, F, Fh) complex
    n_mu : float
    gram : ndarray, optional
        :func:`context_gram` of ``samples_f``, to reuse across iterations.
    """
    p1, d = samples_f.shape[:2]
    if gram is None:
        gram = context_gram(samples_f)
    xs = samples_f.reshape(p1, d, -1)  # (P+1, D, K)
    qs = q_f.reshape(d, -1)  # (D, K)
    rhs = np.stack([np.sum(np.conj(xs[a]) * qs, axis=0) for a in range(p1)])  # (P+1, K)
    system = gram.copy()
    diag = n_mu / np.asarray(weights, dtype=np.float64)
    for a in range(p1):
        system[a, a] += diag[a]
    z = solve_hpd_batched(system, rhs).astype(np.complex64)  # (P+1, K)
    xz = xs[0] * z[0]
    for a in range(1, p1):
        xz += xs[a] * z[a]
    g = (qs - xz) * np.float32(1.0 / n_mu)
    return g.reshape(q_f.shape)


def g_step_rank1(
    samples_f: np.ndarray, weights: np.ndarray, q_f: np.ndarray, n_mu: float
) -> np.ndarray:
    """[M]'s rank-1 surrogate of the context g-step (§4.9; compatibility only, not exact).

    u = Σ_p c_p x̂_p, s = Σ_p c_p ‖x̂_p‖², ĝ = (q − u (u^H q)/(s + Nμ))/(Nμ).
    """
    w = np.asarray(weights, dtype=np.float32).reshape(-1, 1, 1, 1)
    u = np.sum(w * samples_f, axis=0)
    s = np.sum(w[:, :, :, :] * (samples_f.real**2 + samples_f.imag**2), axis=(0, 1))
    uq = np.sum(np.conj(u) * q_f, axis=0)
    return (q_f - u * (uq / (s + n_mu))[None]) * np.float32(1.0 / n_mu)


def irfft2_block(a_f: np.ndarray, grid: int, rows: slice, cols: slice) -> np.ndarray:
    """``irfft2(a_f)[..., rows, cols]`` without computing the rows outside ``rows``.

    irfft2 is a complex inverse along the rows axis followed by a real inverse along the last
    axis; the second stage is run only for the rows that are kept.
    """
    t = scipy.fft.ifft(a_f, axis=-2, workers=1)[..., rows, :]
    return scipy.fft.irfft(t, n=grid, axis=-1, workers=1)[..., cols]


def rfft2_block(block: np.ndarray, grid: int, rows: slice, cols: slice) -> np.ndarray:
    """``rfft2`` of an F×F map that is zero outside ``rows``×``cols`` and equals ``block`` there.

    The real transform along the last axis is run only for the non-zero rows.
    """
    lead = block.shape[:-2]
    strip = np.zeros(lead + (block.shape[-2], grid), dtype=block.dtype)
    strip[..., cols] = block
    r = scipy.fft.rfft(strip, axis=-1, workers=1)
    full = np.zeros(lead + (grid, grid // 2 + 1), dtype=r.dtype)
    full[..., rows, :] = r
    return scipy.fft.fft(full, axis=-2, workers=1)


def h_step(
    g_f: np.ndarray,
    zeta_f: np.ndarray | None,
    mu: float,
    grid: int,
    rows: slice,
    cols: slice,
    lam: float,
    gamma: float,
    keyfilter_block: np.ndarray | None,
) -> np.ndarray:
    """Spatial h-step (§4.4), restricted to the support Ω.

    h = Ω ⊙ (N·IDFT(μĝ + ζ̂) + γh̃) / (Nμ + λ + γ); [P] eq. (6) rescaled.

    Returns
    -------
    ndarray, (D, m_r, m_c) float32
        h on its support (the filter is zero elsewhere).
    """
    n = grid * grid
    if zeta_f is None:
        a_f = g_f if mu == 1.0 else g_f * np.float32(mu)
    else:
        a_f = g_f * np.float32(mu) + zeta_f
    num = irfft2_block(a_f, grid, rows, cols) * np.float32(n)
    if keyfilter_block is not None and gamma != 0.0:
        num = num + np.float32(gamma) * keyfilter_block
    return (num * np.float32(1.0 / (n * mu + lam + gamma))).astype(np.float32, copy=False)


def admm_train(
    model_f: np.ndarray,
    label_f: np.ndarray,
    grid: int,
    rows: slice,
    cols: slice,
    lam: float,
    gamma: float,
    keyfilter_block: np.ndarray | None,
    mu0: float = 1.0,
    beta: float = 20.0,
    mu_max: float = 10000.0,
    iterations: int = 2,
    context_f: np.ndarray | None = None,
    context_weights: np.ndarray | None = None,
    solver: str = "exact",
    want_h: bool = True,
    backend: str = "auto",
) -> AdmmResult:
    """Learn the filter by ADMM (§4.2–4.5), with ĝ = ĥ = ζ̂ = 0 and μ = μ₀ at the start.

    Each iteration runs g-step → h-step → dual update ζ̂ ← ζ̂ + μ(ĝ − ĥ) → μ ← min(βμ, μ_max).
    The last iteration's h-step is computed only if ``want_h`` (it is stored as keyfilter,
    it does not affect ĝ), and its dual update is skipped (unused): both are exact shortcuts.

    Parameters
    ----------
    model_f : ndarray, (D, F, Fh) complex64
        Model spectrum x̄̂ (windowed features).
    label_f : ndarray, (F, Fh) float32
        ŷ, real because y is even (pitfall 12).
    grid : int
        F.
    rows, cols : slice
        The support Ω.
    lam, gamma : float
        λ and γ (§4.1); γ = 0 makes the keyfilter inert.
    keyfilter_block : ndarray, (D, m_r, m_c) float32 or None
        h̃ on Ω; None means h̃ = 0.
    mu0, beta, mu_max, iterations
        Penalty schedule and iteration count.
    context_f : ndarray, (P, D, F, Fh) complex64, optional
        Context spectra; None or P = 0 uses the Sherman–Morrison g-step.
    context_weights : ndarray, (P,)
        S_p.
    solver : {"exact", "matlab_rank1"}
    want_h : bool
        Return the last iteration's h on Ω.
    backend : {"auto", "numba", "numpy"}
        Implementation of the exact context g-step and, without context, of the element-wise
        steps (:func:`context_backend`); same numbers up to float rounding.
    """
    n = grid * grid
    use_context = context_f is not None and context_f.shape[0] > 0
    if not use_context and context_backend(backend) == "numba":
        return _admm_train_compiled(
            model_f, label_f, grid, rows, cols, lam, gamma, keyfilter_block, mu0, beta, mu_max,
            iterations, want_h,
        )
    yx = model_f * label_f[None].astype(np.float32)
    xx = None if use_context else energy(model_f)
    compiled = False
    if use_context:
        samples = np.concatenate([model_f[None], context_f], axis=0).astype(np.complex64, copy=False)
        weights = np.concatenate([[1.0], np.asarray(context_weights, dtype=np.float64)])
        compiled = solver == "exact" and context_backend(backend) == "numba"
        if compiled:
            from tracker.kaot import _woodbury_numba

            flat = samples.reshape(samples.shape[0], samples.shape[1], -1)
            xr, xi = np.ascontiguousarray(flat.real), np.ascontiguousarray(flat.imag)
            gram = _woodbury_numba.gram_k(xr, xi)
        else:
            gram = context_gram(samples) if solver == "exact" else None
    mu = float(mu0)
    zeta_f = None
    hat_h = None
    h_block = None
    for it in range(iterations):
        last = it == iterations - 1
        n_mu = n * mu
        if zeta_f is None:
            q_f = yx
        else:
            q_f = yx - zeta_f * np.float32(n) + hat_h * np.float32(n_mu)
        if not use_context and zeta_f is None:
            # ζ̂ = ĥ = 0: Sherman–Morrison with q = ŷx̂ reduces to ridge, ŷx̂/(‖x̂‖² + Nμ) (T3).
            g_f = yx * (np.float32(1.0) / (xx + np.float32(n_mu)))[None]
        elif not use_context:
            g_f = g_step_sherman_morrison(model_f, q_f, n_mu, xx)
        elif solver == "exact" and compiled:
            qk = q_f.reshape(q_f.shape[0], -1)
            outr = np.empty(qk.shape, dtype=np.float32)
            outi = np.empty(qk.shape, dtype=np.float32)
            _woodbury_numba.woodbury_k(
                xr,
                xi,
                gram,
                n_mu / weights,
                np.ascontiguousarray(qk.real, dtype=np.float32),
                np.ascontiguousarray(qk.imag, dtype=np.float32),
                1.0 / n_mu,
                outr,
                outi,
            )
            g_f = np.empty(q_f.shape, dtype=np.complex64)
            g_f.real = outr.reshape(q_f.shape)
            g_f.imag = outi.reshape(q_f.shape)
        elif solver == "exact":
            g_f = g_step_woodbury(samples, weights, q_f, n_mu, gram)
        else:
            g_f = g_step_rank1(samples, weights, q_f, n_mu)
        if last and not want_h:
            break
        h_block = h_step(g_f, zeta_f, mu, grid, rows, cols, lam, gamma, keyfilter_block)
        if last:
            break
        hat_h = rfft2_block(h_block, grid, rows, cols)
        diff = g_f - hat_h
        zeta_f = diff * np.float32(mu) if zeta_f is None else zeta_f + diff * np.float32(mu)
        mu = min(beta * mu, mu_max)
    g_f = g_f.astype(np.complex64, copy=False)
    return AdmmResult(g_f=g_f, h_block=h_block if want_h else None)


def _admm_train_compiled(
    model_f, label_f, grid, rows, cols, lam, gamma, keyfilter_block, mu0, beta, mu_max,
    iterations, want_h,
) -> AdmmResult:
    """:func:`admm_train` without context, the element-wise steps compiled
    (``tracker.kaot._admm_numba``): the same iteration, equal to float32 rounding."""
    from tracker.kaot import _admm_numba

    shape = model_f.shape
    d = shape[0]
    x = np.ascontiguousarray(model_f, dtype=np.complex64).reshape(d, -1)
    y = np.ascontiguousarray(label_f, dtype=np.float32).reshape(-1)
    kk = x.shape[1]
    n = grid * grid
    mu = float(mu0)
    yx = np.empty((d, kk), dtype=np.complex64)
    xx = np.empty(kk, dtype=np.float32)
    g = np.empty((d, kk), dtype=np.complex64)
    _admm_numba.ridge_start(x, y, np.float32(n * mu), yx, xx, g)
    zeta = None
    h_block = None
    hat_h = None  # ĥ of the previous iteration (set before every use)
    scratch_q = scratch_xq = None
    for it in range(iterations):
        last = it == iterations - 1
        if it > 0:
            new_mu = min(beta * mu, mu_max)
            if zeta is None:
                zeta = np.empty((d, kk), dtype=np.complex64)
                scratch_q = np.empty((d, kk), dtype=np.complex64)
                scratch_xq = np.empty(kk, dtype=np.complex64)
            g_new = np.empty((d, kk), dtype=np.complex64)
            _admm_numba.sm_iteration(
                x, yx, xx, g, hat_h.reshape(d, -1), zeta, it == 1, np.float32(mu), np.float32(n),
                np.float32(n * new_mu), scratch_q, scratch_xq, g_new,
            )
            g, mu = g_new, new_mu
        if last and not want_h:
            break
        zeta_f = None if zeta is None else zeta.reshape(shape)
        h_block = h_step(g.reshape(shape), zeta_f, mu, grid, rows, cols, lam, gamma, keyfilter_block)
        if last:
            break
        hat_h = np.ascontiguousarray(rfft2_block(h_block, grid, rows, cols), dtype=np.complex64)
    return AdmmResult(g_f=g.reshape(shape), h_block=h_block if want_h else None)
