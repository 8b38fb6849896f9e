"""Detection: response maps, integer peak, Newton refinement, scale choice (kaot-spec.md §6).

Responses are real (S, F, F) maps whose index (0, 0) is zero shift. Shifts and phases are
float64 (the phases ρu reach ~100 rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from tracker.kaot.admm import context_backend, irfft2
from tracker.kaot.geometry import signed_fft_index

__all__ = [
    "response_spectra",
    "responses",
    "integer_peaks",
    "newton_refine",
    "Detection",
    "detect",
    "peak_to_sidelobe",
]


_STEP_TOL = 1e-10


def response_spectra(g_f: np.ndarray, z_f: np.ndarray, backend: str = "auto") -> np.ndarray:
    """R̂_i(k) = Σ_d conj(ĝ_d(k)) ẑ_{i,d}(k) (§6.2; conjugate on the filter, pitfall 2).

    ``g_f`` is (D, F, Fh) and ``z_f`` (S, D, F, Fh); returns (S, F, Fh). With the numba
    backend (:func:`~tracker.kaot.admm.context_backend`) complex64 inputs go through one
    compiled pass (``tracker.kaot._admm_numba``), equal to float32 rounding.
    """
    if (
        g_f.dtype == np.complex64
        and z_f.dtype == np.complex64
        and context_backend(backend) == "numba"
    ):
        from tracker.kaot import _admm_numba

        s, d = z_f.shape[:2]
        out = np.empty((s,) + z_f.shape[2:], dtype=np.complex64)
        _admm_numba.response_spectra_k(
            np.ascontiguousarray(g_f).reshape(d, -1),
            np.ascontiguousarray(z_f).reshape(s, d, -1),
            out.reshape(s, -1),
        )
        return out
    return np.sum(np.conj(g_f)[None] * z_f, axis=1)


def responses(g_f: np.ndarray, z_f: np.ndarray, grid: int) -> np.ndarray:
    """Real response maps R_i(τ) = Σ_d Σ_n g_d(n) z_{i,d}(n+τ). (S, F, F) float32."""
    return irfft2(response_spectra(g_f, z_f), grid).astype(np.float32, copy=False)


def integer_peaks(resp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-map argmax as signed shifts (§6.4).

    Returns (ã, b̃, value), each (S,); ã, b̃ are float64 in [−⌊(F−1)/2⌋, ⌈(F−1)/2⌉].
    """
    s, f_r, f_c = resp.shape
    flat = resp.reshape(s, -1)
    idx = np.argmax(flat, axis=1)
    value = flat[np.arange(s), idx].astype(np.float64)
    a, b = np.divmod(idx, f_c)
    ha, hb = (f_r - 1) // 2, (f_c - 1) // 2
    a_s = ((a + ha) % f_r) - ha
    b_s = ((b + hb) % f_c) - hb
    return a_s.astype(np.float64), b_s.astype(np.float64), value


def _series_terms(spec: np.ndarray, u: np.ndarray, v: np.ndarray, rho: np.ndarray, kap: np.ndarray):
    """f, ∇f, H of f(u,v) = Re Σ R̂(ρ,κ) e^{i(ρu+κv)} / N for each map (§6.5). All (S,)."""
    n = spec.shape[1] * spec.shape[2]
    ea = np.exp(1j * rho[None, :] * u[:, None])  # (S, F)
    eb = np.exp(1j * kap[None, :] * v[:, None])  # (S, F)
    # spec @ [eb, κ eb, κ² eb]  → (S, F, 3)
    cols = np.stack([eb, kap[None, :] * eb, kap[None, :] ** 2 * eb], axis=2)
    sb = np.matmul(spec, cols)
    ra = np.stack([ea, rho[None, :] * ea, rho[None, :] ** 2 * ea], axis=1)  # (S, 3, F)
    m = np.matmul(ra, sb) / n  # (S, 3, 3): m[i, j] = Σ ρ^i κ^j R̂ e
    f = m[:, 0, 0].real
    fu = -m[:, 1, 0].imag
    fv = -m[:, 0, 1].imag
    fuu = -m[:, 2, 0].real
    fvv = -m[:, 0, 2].real
    fuv = -m[:, 1, 1].real
    return f, fu, fv, fuu, fvv, fuv


def newton_refine(
    resp: np.ndarray, iterations: int = 5, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-cell peak of each response map by Newton's method on its Fourier series (§6.5–6.6).

    Starts from the integer peak; no line search. If the Hessian is singular or a step is not
    finite the integer peak is kept (pitfall 20); if the refined value is below the integer
    peak value the integer peak is kept (acceptance rule, §6.6). Iterations stop early once
    every step is below 1e-10 rad (converged to rounding).

    Parameters
    ----------
    resp : ndarray, (S, F_r, F_c) real
    iterations : int
    backend : {"auto", "numba", "numpy"}
        The compiled loop (``tracker.kaot._newton_numba``) or this module's numpy loop; the
        same iteration, equal to float64 rounding. "auto" as :func:`~tracker.kaot.admm.context_backend`.

    Returns
    -------
    d_r, d_c : ndarray, (S,) float64
        Displacements in cells, wrapped to [−F/2, F/2).
    value : ndarray, (S,) float64
        Response value at the returned point.
    """
    s, f_r, f_c = resp.shape
    a0, b0, m0 = integer_peaks(resp)
    u0 = 2.0 * np.pi * a0 / f_r
    v0 = 2.0 * np.pi * b0 / f_c
    if iterations <= 0:
        return a0, b0, m0
    spec = scipy.fft.fft2(resp.astype(np.float64), axes=(-2, -1), workers=1)
    rho = signed_fft_index(f_r)
    kap = signed_fft_index(f_c)
    if context_backend(backend) == "numba":
        from tracker.kaot import _newton_numba

        u, v, ok, f_end = _newton_numba.newton_loop(
            np.ascontiguousarray(spec), u0, v0, rho, kap, int(iterations), _STEP_TOL
        )
    else:
        u, v, ok, f_end = _newton_numpy(spec, u0, v0, rho, kap, iterations)
    ok &= np.isfinite(f_end) & (f_end >= m0)
    u = np.where(ok, u, u0)
    v = np.where(ok, v, v0)
    value = np.where(ok, f_end, m0)
    d_r = _wrap(u) * f_r / (2.0 * np.pi)
    d_c = _wrap(v) * f_c / (2.0 * np.pi)
    return d_r, d_c, value


def _newton_numpy(spec, u0, v0, rho, kap, iterations):
    """The Newton loop of :func:`newton_refine` in numpy: (u, v, ok, f_end)."""
    s = spec.shape[0]
    u, v = u0.copy(), v0.copy()
    ok = np.ones(s, dtype=bool)
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            _, fu, fv, fuu, fvv, fuv = _series_terms(spec, u, v, rho, kap)
            det = fuu * fvv - fuv * fuv
            du = (fvv * fu - fuv * fv) / det
            dv = (fuu * fv - fuv * fu) / det
            bad = ~(np.isfinite(du) & np.isfinite(dv)) | (det == 0)
            ok &= ~bad
            u = np.where(ok, u - du, u0)
            v = np.where(ok, v - dv, v0)
            # Converged everywhere (steps below 1e-10 rad ≈ 1e-9 cells): further iterations
            # cannot change the result beyond rounding, so stop (matters for BACF's 50).
            if np.all(~ok | ((np.abs(du) < _STEP_TOL) & (np.abs(dv) < _STEP_TOL))):
                break
        f_end = _series_terms(spec, u, v, rho, kap)[0]
    return u, v, ok, f_end


def _wrap(t: np.ndarray) -> np.ndarray:
    return np.mod(t + np.pi, 2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class Detection:
    """Outcome of :func:`detect`.

    Attributes
    ----------
    scale_index : int
        i*, index of the chosen scale.
    shift_cells : (float, float)
        (d_r, d_c) displacement in cells at the chosen scale.
    value : float
        Refined peak value of the chosen response (the raw score).
    response : ndarray, (F, F) float32
        The chosen scale's response map (index (0,0) = zero shift).
    """

    scale_index: int
    shift_cells: tuple[float, float]
    value: float
    response: np.ndarray


def detect(g_f: np.ndarray, z_f: np.ndarray, grid: int, newton_iterations: int = 5) -> Detection:
    """Responses of all scales, refined peaks, and the best scale by raw peak (§6.2–6.8).

    ``g_f`` (D, F, Fh), ``z_f`` (S, D, F, Fh) windowed feature spectra of the S scales.
    """
    resp = responses(g_f, z_f, grid)
    d_r, d_c, value = newton_refine(resp, newton_iterations)
    finite = np.isfinite(value)
    if not finite.any():
        i = (resp.shape[0] - 1) // 2
        return Detection(i, (0.0, 0.0), float("nan"), resp[i])
    i = int(np.argmax(np.where(finite, value, -np.inf)))
    return Detection(i, (float(d_r[i]), float(d_c[i])), float(value[i]), resp[i])


def peak_to_sidelobe(resp: np.ndarray, exclude_cells: int = 5) -> float:
    """Peak-to-sidelobe ratio of one response map, (max − mean_side)/std_side.

    The sidelobe is the map without a (2e+1)² square around the (circular) integer peak.
    Returns 0 for a flat or non-finite map.
    """
    f_r, f_c = resp.shape
    flat_idx = int(np.argmax(resp))
    a, b = divmod(flat_idx, f_c)
    peak = float(resp[a, b])
    keep = np.ones(resp.shape, dtype=bool)
    rr = np.arange(a - exclude_cells, a + exclude_cells + 1) % f_r
    cc = np.arange(b - exclude_cells, b + exclude_cells + 1) % f_c
    keep[np.ix_(rr, cc)] = False
    side = resp[keep]
    if side.size < 2:
        return 0.0
    sd = float(np.std(side))
    if not np.isfinite(sd) or sd <= 0.0 or not np.isfinite(peak):
        return 0.0
    return (peak - float(np.mean(side))) / sd
