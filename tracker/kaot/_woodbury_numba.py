"""Compiled per-frequency Woodbury g-step for context frames (numba); numpy oracle in admm.py.

Same algorithm as :func:`tracker.kaot.admm.g_step_woodbury`: the (P+1)×(P+1) Gram matrix per
frequency (cached across the ADMM iterations), the right-hand side X^H q, an elimination
without pivoting (the systems are Hermitian positive definite) and ĝ = (q − X z)/(Nμ). Loops
run with the frequency index innermost so that every access is contiguous, and nothing is
allocated per step. Real and imaginary parts are kept apart (float64 accumulation), which lets
the compiler vectorise (kaot-spec.md §4.3, §8.3).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["gram_k", "woodbury_k"]


@njit(cache=True, nogil=True)
def gram_k(xr, xi):  # pragma: no cover - jitted
    """Gram matrices from real/imag parts (P+1, D, K) float32 → (2, P+1, P+1, K) float64."""
    p1, d, kk = xr.shape
    out = np.zeros((2, p1, p1, kk), dtype=np.float64)
    for a in range(p1):
        for b in range(a, p1):
            for j in range(d):
                for k in range(kk):
                    ar, ai = xr[a, j, k], xi[a, j, k]
                    br, bi = xr[b, j, k], xi[b, j, k]
                    # conj(x_a) x_b
                    out[0, a, b, k] += ar * br + ai * bi
                    out[1, a, b, k] += ar * bi - ai * br
            if b != a:
                for k in range(kk):
                    out[0, b, a, k] = out[0, a, b, k]
                    out[1, b, a, k] = -out[1, a, b, k]
    return out


@njit(cache=True, nogil=True)
def woodbury_k(xr, xi, gram, diag, qr, qi, inv_n_mu, outr, outi):  # pragma: no cover - jitted
    """ĝ = (q − X z)/(Nμ) with (gram + diag) z = X^H q at every frequency.

    xr, xi (P+1, D, K) float32; gram (2, P+1, P+1, K) float64; diag (P+1,) = Nμ/c_p;
    qr, qi (D, K) float32; outr, outi (D, K) float32.
    """
    p1, d, kk = xr.shape
    mr = np.empty((p1, p1 + 1, kk), dtype=np.float64)
    mi = np.empty((p1, p1 + 1, kk), dtype=np.float64)
    for a in range(p1):
        for b in range(p1):
            for k in range(kk):
                mr[a, b, k] = gram[0, a, b, k]
                mi[a, b, k] = gram[1, a, b, k]
        for k in range(kk):
            mr[a, a, k] += diag[a]
            mr[a, p1, k] = 0.0
            mi[a, p1, k] = 0.0
        for j in range(d):
            for k in range(kk):
                ar, ai = xr[a, j, k], xi[a, j, k]
                br, bi = qr[j, k], qi[j, k]
                mr[a, p1, k] += ar * br + ai * bi
                mi[a, p1, k] += ar * bi - ai * br
    # forward elimination, no pivoting (HPD)
    fr = np.empty(kk, dtype=np.float64)
    fi = np.empty(kk, dtype=np.float64)
    for c in range(p1 - 1):
        for r in range(c + 1, p1):
            for k in range(kk):
                pr, pi = mr[c, c, k], mi[c, c, k]
                den = pr * pr + pi * pi
                nr, ni = mr[r, c, k], mi[r, c, k]
                fr[k] = (nr * pr + ni * pi) / den
                fi[k] = (ni * pr - nr * pi) / den
            for cc in range(c, p1 + 1):
                for k in range(kk):
                    ur, ui = mr[c, cc, k], mi[c, cc, k]
                    mr[r, cc, k] -= fr[k] * ur - fi[k] * ui
                    mi[r, cc, k] -= fr[k] * ui + fi[k] * ur
    # back substitution; z overwrites column p1
    for r in range(p1 - 1, -1, -1):
        for cc in range(r + 1, p1):
            for k in range(kk):
                ar, ai = mr[r, cc, k], mi[r, cc, k]
                zr, zi = mr[cc, p1, k], mi[cc, p1, k]
                mr[r, p1, k] -= ar * zr - ai * zi
                mi[r, p1, k] -= ar * zi + ai * zr
        for k in range(kk):
            pr, pi = mr[r, r, k], mi[r, r, k]
            den = pr * pr + pi * pi
            nr, ni = mr[r, p1, k], mi[r, p1, k]
            mr[r, p1, k] = (nr * pr + ni * pi) / den
            mi[r, p1, k] = (ni * pr - nr * pi) / den
    for j in range(d):
        for k in range(kk):
            outr[j, k] = qr[j, k]
            outi[j, k] = qi[j, k]
        for a in range(p1):
            for k in range(kk):
                zr, zi = mr[a, p1, k], mi[a, p1, k]
                ar, ai = xr[a, j, k], xi[a, j, k]
                outr[j, k] -= ar * zr - ai * zi
                outi[j, k] -= ar * zi + ai * zr
        for k in range(kk):
            outr[j, k] *= inv_n_mu
            outi[j, k] *= inv_n_mu
