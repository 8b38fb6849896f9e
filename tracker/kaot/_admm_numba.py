"""Compiled element-wise steps of the ADMM without context, and the detection response (numba).

Same formulas as the numpy code in ``admm.py`` / ``detection.py`` (kaot-spec.md §4.3, §4.5,
§6.2), each done in one or two passes over the (D, K) spectra instead of one numpy temporary
per operation. Arithmetic is complex64/float32 as there; numpy's SIMD loops may fuse
multiply-adds, so results agree to float32 rounding, not bit for bit (tests compare the paths).
Spectra are passed flattened: (D, K) with K = F·(F//2+1), C-contiguous.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["ridge_start", "sm_iteration", "response_spectra_k"]


@njit(cache=True, nogil=True)
def ridge_start(x, y, n_mu, yx, xx, g):  # pragma: no cover - jitted
    """First ADMM iteration without context (ζ̂ = ĥ = 0, T3).

    yx = ŷ·x̂, xx = Σ_d |x̂_d|², ĝ = yx / (xx + Nμ). ``x`` (D, K) complex64, ``y`` (K,) float32;
    ``yx``, ``g`` (D, K) complex64 and ``xx`` (K,) float32 are written.
    """
    d_n, kk = x.shape
    for k in range(kk):
        xx[k] = 0.0
    for d in range(d_n):
        for k in range(kk):
            v = x[d, k]
            xx[k] += v.real * v.real + v.imag * v.imag
    for k in range(kk):
        inv = np.float32(1.0) / (xx[k] + n_mu)
        for d in range(d_n):
            v = x[d, k] * y[k]
            yx[d, k] = v
            g[d, k] = v * inv


@njit(cache=True, nogil=True)
def sm_iteration(x, yx, xx, g_prev, hat_h, zeta, first, mu_prev, n, n_mu, q, xq, g):  # pragma: no cover
    """Dual update then the Sherman–Morrison g-step (§4.3, §4.5).

    ζ̂ ← ζ̂ + μ_prev(ĝ_prev − ĥ) (ζ̂ = μ_prev(ĝ_prev − ĥ) when ``first``), written in place;
    q = yx − Nζ̂ + Nμ·ĥ; ĝ = (q − x̂ (x̂^H q)/(xx + Nμ)) / (Nμ). ``q`` (D, K) and ``xq`` (K,)
    are scratch; ``g`` (D, K) is written.
    """
    d_n, kk = x.shape
    for k in range(kk):
        xq[k] = 0.0
    for d in range(d_n):
        for k in range(kk):
            diff = (g_prev[d, k] - hat_h[d, k]) * mu_prev
            z = diff if first else zeta[d, k] + diff
            zeta[d, k] = z
            qv = yx[d, k] - z * n + hat_h[d, k] * n_mu
            q[d, k] = qv
            xq[k] += np.conj(x[d, k]) * qv
    inv = np.float32(1.0) / n_mu
    for k in range(kk):
        coef = xq[k] / (xx[k] + n_mu)
        for d in range(d_n):
            g[d, k] = (q[d, k] - x[d, k] * coef) * inv


@njit(cache=True, nogil=True)
def response_spectra_k(g, z, out):  # pragma: no cover - jitted
    """R̂_s = Σ_d conj(ĝ_d) ẑ_{s,d}: ``g`` (D, K), ``z`` (S, D, K) → ``out`` (S, K) complex64."""
    s_n, d_n, kk = z.shape
    for s in range(s_n):
        for k in range(kk):
            out[s, k] = np.conj(g[0, k]) * z[s, 0, k]
        for d in range(1, d_n):
            for k in range(kk):
                out[s, k] += np.conj(g[d, k]) * z[s, d, k]
