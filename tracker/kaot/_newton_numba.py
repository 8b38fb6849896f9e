"""Compiled Newton refinement of the response peaks (numba); numpy oracle in detection.py.

Same iteration as :func:`tracker.kaot.detection.newton_refine` (kaot-spec.md §6.5–6.6): all
maps step together, a map whose Hessian is singular or whose step is not finite falls back to
its integer peak, and the loop ends once every remaining step is below the tolerance. The
Fourier series and its derivatives are evaluated as ``e_ρ(u)ᵀ · R̂ · e_κ(v)`` with the
row sums taken first, in float64/complex128. The numpy version spends most of its time in
Python overhead of ~20 small array operations per iteration; this one runs the loop compiled.
Results agree with the numpy path to float64 rounding (summation order differs).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["newton_loop"]


@njit(cache=True, nogil=True, error_model="numpy")
def _terms(spec, s, u, v, rho, kap, ea, eb, want_derivatives):  # pragma: no cover - jitted
    """f, f_u, f_v, f_uu, f_vv, f_uv of map ``s`` at (u, v); ``ea``/``eb`` are scratch."""
    f_r, f_c = spec.shape[1], spec.shape[2]
    for a in range(f_r):
        ea[a] = np.exp(1j * rho[a] * u)
    for b in range(f_c):
        eb[b] = np.exp(1j * kap[b] * v)
    m00 = 0j
    m10 = 0j
    m20 = 0j
    m01 = 0j
    m11 = 0j
    m02 = 0j
    for a in range(f_r):
        t0 = 0j
        t1 = 0j
        t2 = 0j
        for b in range(f_c):
            x = spec[s, a, b] * eb[b]
            t0 += x
            if want_derivatives:
                kx = kap[b] * x
                t1 += kx
                t2 += kap[b] * kx
        e = ea[a]
        m00 += e * t0
        if want_derivatives:
            r = rho[a]
            m10 += r * e * t0
            m20 += r * r * e * t0
            m01 += e * t1
            m11 += r * e * t1
            m02 += e * t2
    n = f_r * f_c
    return (
        m00.real / n,
        -m10.imag / n,
        -m01.imag / n,
        -m20.real / n,
        -m02.real / n,
        -m11.real / n,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def newton_loop(spec, u0, v0, rho, kap, iterations, tol):  # pragma: no cover - jitted
    """Newton iterations on every map of ``spec`` (S, F_r, F_c) complex128 from (u0, v0).

    Returns (u, v, ok, f_end): the final phases, whether each map kept a finite, regular
    iteration, and the series value at (u, v).
    """
    s_n = spec.shape[0]
    ea = np.empty(spec.shape[1], dtype=np.complex128)
    eb = np.empty(spec.shape[2], dtype=np.complex128)
    u = u0.copy()
    v = v0.copy()
    ok = np.ones(s_n, dtype=np.bool_)
    for _ in range(iterations):
        done = True
        for s in range(s_n):
            _, fu, fv, fuu, fvv, fuv = _terms(spec, s, u[s], v[s], rho, kap, ea, eb, True)
            det = fuu * fvv - fuv * fuv
            du = (fvv * fu - fuv * fv) / det
            dv = (fuu * fv - fuv * fu) / det
            if not (np.isfinite(du) and np.isfinite(dv)) or det == 0.0:
                ok[s] = False
            if ok[s]:
                u[s] = u[s] - du
                v[s] = v[s] - dv
                if not (abs(du) < tol and abs(dv) < tol):
                    done = False
            else:
                u[s] = u0[s]
                v[s] = v0[s]
        if done:
            break
    f_end = np.empty(s_n, dtype=np.float64)
    for s in range(s_n):
        f_end[s] = _terms(spec, s, u[s], v[s], rho, kap, ea, eb, False)[0]
    return u, v, ok, f_end
