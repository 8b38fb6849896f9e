"""The compiled FHOG kernel (numba); same numbers as the numpy oracle in ``fhog.py``.

Imported lazily by :mod:`tracker.features.fhog` so that numba's import and JIT cost are paid
only when the numba backend is used. One pass per pixel row: gradients, channel selection and
orientation of the row, a bilinear scatter along the row into a row histogram, then the row
histogram is added to the two cell rows it touches. Accumulation is float32, the
normalisation float64.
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
    orientation_lut,
)

__all__ = ["fhog_into"]

_GRAD_MAX = 510
_LUT_SIDE = 1021


def fhog_into(arr: np.ndarray, cell: int, out: np.ndarray) -> None:
    """FHOG of a validated (n, H, W, C) uint8 C-contiguous batch into ``out`` (n, 31, hb, wb)."""
    n, h, w, _ = arr.shape
    hb, wb = h // cell, w // cell
    iy, wy0, wy1 = _bilinear_tables(hb * cell, cell)
    jx, wx0, wx1 = _bilinear_tables(wb * cell, cell)
    _kernel(
        arr,
        orientation_lut(),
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
def _kernel(arr, lut, iy, wy0, wy1, jx, wx0, wx1, hb, wb, eps, out):  # pragma: no cover - jitted
    n, h, w, nch = arr.shape
    hc = iy.shape[0]
    wc = jx.shape[0]
    hist = np.zeros((hb + 2, wb + 2, N_ORIENT), dtype=np.float32)
    rowh = np.zeros((wb + 2, N_ORIENT), dtype=np.float32)
    mag = np.empty(wc, dtype=np.float32)
    orient = np.empty(wc, dtype=np.int64)
    r1 = np.empty((hb, wb, N_ORIENT), dtype=np.float64)
    r2 = np.empty((hb, wb, 9), dtype=np.float64)
    energy = np.empty((hb, wb), dtype=np.float64)
    norm = np.empty((hb - 1, wb - 1), dtype=np.float64)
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
            _pixel(arr, b, r, ra, rb, fr, 0, 1, 0, 2, nch, lut, mag, orient)
            c_end = min(wc, w - 1)
            if nch == 3:
                for c in range(1, c_end):
                    _pixel3(arr, b, r, ra, rb, fr, c, lut, mag, orient)
            else:
                for c in range(1, c_end):
                    _pixel(arr, b, r, ra, rb, fr, c, c + 1, c - 1, 1, nch, lut, mag, orient)
            if wc == w:
                _pixel(arr, b, r, ra, rb, fr, w - 1, w - 1, w - 2, 2, nch, lut, mag, orient)
            rowh[:] = 0.0
            for c in range(wc):
                o = orient[c]
                m = mag[c]
                j = jx[c]
                rowh[j, o] += m * wx0[c]
                rowh[j + 1, o] += m * wx1[c]
            i = iy[r]
            v0 = wy0[r]
            v1 = wy1[r]
            for j in range(wb + 2):
                for o in range(N_ORIENT):
                    x = rowh[j, o]
                    hist[i, j, o] += v0 * x
                    hist[i + 1, j, o] += v1 * x

        # border compensation, insensitive histogram, cell energy
        for i in range(hb):
            gi = BORDER_GAIN if (i == 0 or i == hb - 1) else 1.0
            for j in range(wb):
                g = gi * (BORDER_GAIN if (j == 0 or j == wb - 1) else 1.0)
                for o in range(N_ORIENT):
                    r1[i, j, o] = g * hist[i + 1, j + 1, o]
                e = 0.0
                for o in range(9):
                    s = r1[i, j, o] + r1[i, j, o + 9]
                    r2[i, j, o] = s
                    e += s * s
                energy[i, j] = e
        for i in range(hb - 1):
            for j in range(wb - 1):
                s = energy[i, j] + energy[i + 1, j] + energy[i, j + 1] + energy[i + 1, j + 1]
                norm[i, j] = 1.0 / np.sqrt(s + eps)
        for i in range(hb):
            i_dn = min(i, hb - 2)
            i_up = max(i - 1, 0)
            for j in range(wb):
                j_rt = min(j, wb - 2)
                j_lt = max(j - 1, 0)
                # right-down, up-right, left-down, up-left
                nu0 = norm[i_dn, j_rt]
                nu1 = norm[i_up, j_rt]
                nu2 = norm[i_dn, j_lt]
                nu3 = norm[i_up, j_lt]
                tex0 = 0.0
                tex1 = 0.0
                tex2 = 0.0
                tex3 = 0.0
                for o in range(N_ORIENT):
                    v = r1[i, j, o]
                    t0 = min(v * nu0, CLIP)
                    t1 = min(v * nu1, CLIP)
                    t2 = min(v * nu2, CLIP)
                    t3 = min(v * nu3, CLIP)
                    tex0 += t0
                    tex1 += t1
                    tex2 += t2
                    tex3 += t3
                    out[b, o, i, j] = 0.5 * (t0 + t1 + t2 + t3)
                out[b, 27, i, j] = TEXTURE_WEIGHT * tex0
                out[b, 28, i, j] = TEXTURE_WEIGHT * tex1
                out[b, 29, i, j] = TEXTURE_WEIGHT * tex2
                out[b, 30, i, j] = TEXTURE_WEIGHT * tex3
                for o in range(9):
                    v = r2[i, j, o]
                    out[b, 18 + o, i, j] = 0.5 * (
                        min(v * nu0, CLIP)
                        + min(v * nu1, CLIP)
                        + min(v * nu2, CLIP)
                        + min(v * nu3, CLIP)
                    )


@njit(inline="always", nogil=True)
def _pixel(arr, b, r, ra, rb, fr, c, ca, cb, fc, nch, lut, mag, orient):  # pragma: no cover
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
    orient[c] = lut[(bar + _GRAD_MAX) * _LUT_SIDE + (bac + _GRAD_MAX)]


@njit(inline="always", nogil=True)
def _pixel3(arr, b, r, ra, rb, fr, c, lut, mag, orient):  # pragma: no cover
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
    orient[c] = lut[(bar + _GRAD_MAX) * _LUT_SIDE + (bac + _GRAD_MAX)]
