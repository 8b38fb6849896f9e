"""The compiled FHOG kernel (numba); same numbers as the numpy oracle in ``fhog.py``.

Imported lazily by :mod:`tracker.features.fhog` so that numba's import and JIT cost are paid
only when the numba backend is used. One pass per pixel row: gradients, channel selection and
orientation of the row, a bilinear scatter along the row into a row histogram, then the row
histogram is added to the two cell rows it touches. Accumulation is float32, the
normalisation float64.

Orientation bins are computed from the integer gradients by comparisons against the bin
boundaries (:func:`orientation_bin`) instead of a 1 MB table lookup: the same bins as
:func:`~tracker.features.fhog.orientation_lut` for every possible gradient (a test checks all
1021² of them), without the cache misses. The normalisation runs cell-row by cell-row with the
orientation outermost, so that its loads and stores are contiguous; every output value is the
same float64 expression in the same order as before, so the numbers did not change.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tracker.features.fhog import (
    BORDER_GAIN,
    CLIP,
    N_ORIENT,
    TEXTURE_WEIGHT,
    _bilinear_tables,
    block_eps,
)

__all__ = ["fhog_into", "orientation_bin", "orientation_bins"]

# tan of the bin boundaries 10°, 30°, 50°, 70° (bin o is centred on 20°·o)
_TAN10 = float(np.tan(np.deg2rad(10.0)))
_TAN30 = float(np.tan(np.deg2rad(30.0)))
_TAN50 = float(np.tan(np.deg2rad(50.0)))
_TAN70 = float(np.tan(np.deg2rad(70.0)))


def fhog_into(arr: np.ndarray, cell: int, out: np.ndarray) -> None:
    """FHOG of a validated (n, H, W, C) uint8 C-contiguous batch into ``out`` (n, 31, hb, wb)."""
    n, h, w, _ = arr.shape
    hb, wb = h // cell, w // cell
    iy, wy0, wy1 = _bilinear_tables(hb * cell, cell)
    jx, wx0, wx1 = _bilinear_tables(wb * cell, cell)
    _kernel(
        arr,
        iy,
        (wy0 / (cell * cell)).astype(np.float32),
        (wy1 / (cell * cell)).astype(np.float32),
        jx,
        wx0.astype(np.float32),
        wx1.astype(np.float32),
        hb,
        wb,
        block_eps(cell),
        out,
    )


@njit(cache=True, nogil=True)
def _kernel(arr, iy, wy0, wy1, jx, wx0, wx1, hb, wb, eps, out):  # pragma: no cover - jitted
    n, h, w, nch = arr.shape
    hc = iy.shape[0]
    wc = jx.shape[0]
    # cell histograms (padded by one cell each side), flattened per cell row: [j·18 + o]
    row_len = (wb + 2) * N_ORIENT
    hist = np.zeros((hb + 2, row_len), dtype=np.float32)
    rowh = np.zeros(row_len, dtype=np.float32)
    mag = np.empty(wc, dtype=np.float32)
    orient = np.empty(wc, dtype=np.int32)
    # orientation-major copies of the border-compensated histograms, one cell row at a time
    r1 = np.empty((N_ORIENT, wb), dtype=np.float64)
    r2 = np.empty((9, wb), dtype=np.float64)
    energy = np.empty((hb, wb), dtype=np.float64)
    norm = np.empty((hb - 1, wb - 1), dtype=np.float64)
    nu = np.empty((4, wb), dtype=np.float64)
    tex = np.empty((4, wb), dtype=np.float64)
    for b in range(n):
        hist[:] = 0.0
        for r in range(hc):
            # rows used for the row gradient and the factor making it a doubled difference
            if r == 0:
                ra, rb, fr = 1, 0, 2
            elif r == h - 1:
                ra, rb, fr = h - 1, h - 2, 2
            else:
                ra, rb, fr = r + 1, r - 1, 1
            # column 0 and (if used) the last column have one-sided differences
            _pixel(arr, b, r, ra, rb, fr, 0, 1, 0, 2, nch, mag, orient)
            c_end = min(wc, w - 1)
            if nch == 3:
                for c in range(1, c_end):
                    _pixel3(arr, b, r, ra, rb, fr, c, mag, orient)
            else:
                for c in range(1, c_end):
                    _pixel(arr, b, r, ra, rb, fr, c, c + 1, c - 1, 1, nch, mag, orient)
            if wc == w:
                _pixel(arr, b, r, ra, rb, fr, w - 1, w - 1, w - 2, 2, nch, mag, orient)
            rowh[:] = 0.0
            for c in range(wc):
                t = jx[c] * N_ORIENT + orient[c]
                m = mag[c]
                rowh[t] += m * wx0[c]
                rowh[t + N_ORIENT] += m * wx1[c]
            i = iy[r]
            v0 = wy0[r]
            v1 = wy1[r]
            h0 = hist[i]
            h1 = hist[i + 1]
            for t in range(row_len):
                x = rowh[t]
                h0[t] += v0 * x
                h1[t] += v1 * x

        # cell energy of the border-compensated insensitive histogram, block normalisers
        for i in range(hb):
            gi = BORDER_GAIN if (i == 0 or i == hb - 1) else 1.0
            for j in range(wb):
                g = gi * (BORDER_GAIN if (j == 0 or j == wb - 1) else 1.0)
                e = 0.0
                for o in range(9):
                    s = g * hist[i + 1, (j + 1) * N_ORIENT + o] + g * hist[i + 1, (j + 1) * N_ORIENT + o + 9]
                    e += s * s
                energy[i, j] = e
        for i in range(hb - 1):
            for j in range(wb - 1):
                s = energy[i, j] + energy[i + 1, j] + energy[i, j + 1] + energy[i + 1, j + 1]
                norm[i, j] = 1.0 / np.sqrt(s + eps)
        for i in range(hb):
            gi = BORDER_GAIN if (i == 0 or i == hb - 1) else 1.0
            for j in range(wb):
                g = gi * (BORDER_GAIN if (j == 0 or j == wb - 1) else 1.0)
                for o in range(N_ORIENT):
                    r1[o, j] = g * hist[i + 1, (j + 1) * N_ORIENT + o]
            for o in range(9):
                for j in range(wb):
                    r2[o, j] = r1[o, j] + r1[o + 9, j]
            i_dn = min(i, hb - 2)
            i_up = max(i - 1, 0)
            # right-down, up-right, left-down, up-left
            for j in range(wb):
                j_rt = min(j, wb - 2)
                j_lt = max(j - 1, 0)
                nu[0, j] = norm[i_dn, j_rt]
                nu[1, j] = norm[i_up, j_rt]
                nu[2, j] = norm[i_dn, j_lt]
                nu[3, j] = norm[i_up, j_lt]
            tex[:] = 0.0
            for o in range(N_ORIENT):
                for j in range(wb):
                    v = r1[o, j]
                    t0 = _clip(v * nu[0, j])
                    t1 = _clip(v * nu[1, j])
                    t2 = _clip(v * nu[2, j])
                    t3 = _clip(v * nu[3, j])
                    tex[0, j] += t0
                    tex[1, j] += t1
                    tex[2, j] += t2
                    tex[3, j] += t3
                    out[b, o, i, j] = 0.5 * (t0 + t1 + t2 + t3)
            for q in range(4):
                for j in range(wb):
                    out[b, 27 + q, i, j] = TEXTURE_WEIGHT * tex[q, j]
            for o in range(9):
                for j in range(wb):
                    v = r2[o, j]
                    out[b, 18 + o, i, j] = 0.5 * (
                        _clip(v * nu[0, j])
                        + _clip(v * nu[1, j])
                        + _clip(v * nu[2, j])
                        + _clip(v * nu[3, j])
                    )


@njit(inline="always", nogil=True)
def _clip(x):  # pragma: no cover - jitted
    """min(x, CLIP) as Python's min evaluates it, written as a select so that it vectorises."""
    return CLIP if CLIP < x else x


@njit(inline="always", nogil=True)
def orientation_bin(a_r, a_c):  # pragma: no cover - jitted
    """Orientation bin ⌊18θ/2π + ½⌋ mod 18 of the doubled integer gradient (a_r, a_c).

    θ = atan2(a_r, a_c) mod 2π. In the first quadrant the bin counts the boundaries 10°, 30°,
    50°, 70° that θ has passed (|a_r| ≥ |a_c|·tan β); the other quadrants follow by symmetry.
    No gradient with integer components lies on one of those boundaries (their tangents are
    irrational) and the nearest ones are ≳ 10⁻⁶ rad away, far above float64 rounding, so this
    equals the float64 atan2 rule of :func:`~tracker.features.fhog.orientation_lut`; the
    exact boundary θ = 90°/270° (a_c = 0) gives bins 5/14 (rounded half up), zero gives 0.
    """
    # Written as selects (no branches) so that the pixel loop can vectorise. With a_c = 0
    # every boundary is passed (q = 4): the formulas below then give 5 and 14.
    x = float(abs(a_c))
    y = float(abs(a_r))
    q = np.int32(y >= x * _TAN10) + np.int32(y >= x * _TAN30)
    q += np.int32(y >= x * _TAN50) + np.int32(y >= x * _TAN70)
    upper = q if a_c > 0 else 9 - q
    lower = 9 + q if a_c < 0 else (18 - q if q > 0 else 0)
    o = upper if a_r >= 0 else lower
    return 0 if (a_r == 0 and a_c == 0) else o


@njit(inline="always", nogil=True)
def _pixel(arr, b, r, ra, rb, fr, c, ca, cb, fc, nch, mag, orient):  # pragma: no cover
    """Strongest channel's magnitude and orientation bin of pixel (r, c), any channel count.

    ``(ra, rb, fr)`` and ``(ca, cb, fc)``: the two rows/columns differenced and the factor that
    makes the difference a doubled gradient (2 for one-sided borders, 1 inside).
    """
    best = -1
    bar = 0
    bac = 0
    for ch in range(nch):
        a_c = fc * (np.int32(arr[b, r, ca, ch]) - np.int32(arr[b, r, cb, ch]))
        a_r = fr * (np.int32(arr[b, ra, c, ch]) - np.int32(arr[b, rb, c, ch]))
        m2 = a_c * a_c + a_r * a_r
        if m2 > best:  # a later channel wins only if strictly stronger
            best = m2
            bar = a_r
            bac = a_c
    mag[c] = np.float32(0.5) * np.sqrt(np.float32(best))
    orient[c] = orientation_bin(bar, bac)


@njit(inline="always", nogil=True)
def _pixel3(arr, b, r, ra, rb, fr, c, mag, orient):  # pragma: no cover
    """``_pixel`` for an interior column of a 3-channel patch, unrolled."""
    a_c0 = np.int32(arr[b, r, c + 1, 0]) - np.int32(arr[b, r, c - 1, 0])
    a_c1 = np.int32(arr[b, r, c + 1, 1]) - np.int32(arr[b, r, c - 1, 1])
    a_c2 = np.int32(arr[b, r, c + 1, 2]) - np.int32(arr[b, r, c - 1, 2])
    a_r0 = fr * (np.int32(arr[b, ra, c, 0]) - np.int32(arr[b, rb, c, 0]))
    a_r1 = fr * (np.int32(arr[b, ra, c, 1]) - np.int32(arr[b, rb, c, 1]))
    a_r2 = fr * (np.int32(arr[b, ra, c, 2]) - np.int32(arr[b, rb, c, 2]))
    m0 = a_c0 * a_c0 + a_r0 * a_r0
    m1 = a_c1 * a_c1 + a_r1 * a_r1
    m2 = a_c2 * a_c2 + a_r2 * a_r2
    best, bar, bac = m0, a_r0, a_c0
    if m1 > best:
        best, bar, bac = m1, a_r1, a_c1
    if m2 > best:
        best, bar, bac = m2, a_r2, a_c2
    mag[c] = np.float32(0.5) * np.sqrt(np.float32(best))
    orient[c] = orientation_bin(bar, bac)


@njit(cache=True, nogil=True)
def orientation_bins(a_r, a_c):  # pragma: no cover - jitted
    """:func:`orientation_bin` of each pair of two int arrays (for tests): (n,) int8."""
    out = np.empty(a_r.shape[0], dtype=np.int8)
    for k in range(a_r.shape[0]):
        out[k] = orientation_bin(a_r[k], a_c[k])
    return out
