"""Felzenszwalb HOG (31 channels) as computed by Dollár's ``gradientMex`` (kaot-spec.md §3.3).

Two backends give the same numbers:

* ``"numba"``: a compiled kernel (``tracker.features._fhog_numba``), ≈1 ms for a 252×252×3
  patch;
* ``"numpy"``: a vectorised implementation, the fallback where numba cannot be imported and
  the test oracle.

``backend="auto"`` (the default) picks numba when it can be imported, unless the environment
variable ``KAOT_NO_NUMBA=1`` is set; :func:`active_backend` says which one that is.

The algorithm, for an H×W patch with C ∈ {1, 3} channels, read as float in [0, 255]:

1. per-channel central differences, one-sided (not halved) at the first and last row/column;
2. at each pixel the channel with the largest ``g_r² + g_c²`` (the first one on ties);
3. magnitude ``M = √(g_r² + g_c²)``, orientation ``θ = atan2(g_r, g_c) mod 2π`` (rows down);
4. 18 hard orientation bins ``o = ⌊18θ/2π + ½⌋ mod 18``;
5. bilinear spatial binning into ``hb × wb = ⌊H/cell⌋ × ⌊W/cell⌋`` cells, cell j centred at
   pixel ``cell·j + (cell − 1)/2``, weight ``M/cell² · (1−|u−j|)(1−|v−i|)``;
6. border cells × 8/7 (they receive 7/8 of an interior cell's weight);
7. contrast-insensitive histogram ``R2(o) = R1(o) + R1(o+9)``, o < 9;
8. 2×2-block normalisers ``1/√(ΣE + ε)``, ``E = Σ_o R2²``, ``ε = 10⁻⁴/(4·cell⁴)``, padded by
   edge replication; each cell uses the blocks right-down, up-right, left-down, up-left;
9. output channels (each value clipped at 0.2 after normalisation, ``t_b(v) = min(v·ν_b, 0.2)``):
   0–17 ``½Σ_b t_b(R1(o))``, 18–26 ``½Σ_b t_b(R2(o))``, 27–30 ``0.2357·Σ_o t_b(R1(o))``
   for the four normalisers b in the order above.

Orientation ties: the gradients are half-integers, so ``(2g_r, 2g_c)`` are integers in
[−510, 510] and the bin of every possible gradient is tabulated once (:func:`orientation_lut`).
The only exact bin-boundary case, a purely vertical gradient (θ = 90° or 270°), is rounded half
up as the formula says (bins 5 and 14). Both backends read the same table, so they agree on
every bin. The reference C++ takes θ from a 10⁴-entry acos table instead, so at isolated
pixels whose orientation lies within ≈10⁻⁴ rad of a bin boundary it may choose the other bin
(kaot-spec.md §3.3 measured 0.03 % of values differing on one natural patch).
"""

from __future__ import annotations

import functools
import logging

import numpy as np

from tracker.features._backend import active_backend, numba_available, resolve_backend
from tracker.features._checks import FeatureInputError, as_patch_batch, check_cell

__all__ = [
    "FHOG_CHANNELS",
    "fhog",
    "fhog_batch",
    "active_backend",
    "numba_available",
    "orientation_lut",
]

log = logging.getLogger(__name__)

FHOG_CHANNELS = 31
"""Number of FHOG output channels (18 sensitive + 9 insensitive + 4 texture)."""

N_ORIENT = 18
CLIP = 0.2
TEXTURE_WEIGHT = 0.2357  # ≈ 1/√18, the value of the reference implementation
BORDER_GAIN = 8.0 / 7.0
_GRAD_MAX = 510  # |2·g| ≤ 2·255
_LUT_SIDE = 2 * _GRAD_MAX + 1

# --------------------------------------------------------------------------------------------
# tables shared by both backends


@functools.lru_cache(maxsize=1)
def orientation_lut() -> np.ndarray:
    """Orientation bin of every possible gradient, indexed by doubled gradients.

    Returns
    -------
    numpy.ndarray
        int8, shape (1021·1021,), read-only. Entry ``(a_r + 510)·1021 + (a_c + 510)`` is the bin
        ``⌊18θ/2π + ½⌋ mod 18`` of ``θ = atan2(a_r, a_c) mod 2π``, where ``a = 2g`` are the
        doubled row/column gradients (integers in [−510, 510]). ``θ`` is computed in float64;
        the exact boundary θ = 90°/270° (``a_c = 0``) is rounded half up (bins 5/14); the zero
        gradient gets bin 0 (its magnitude is 0, so the bin does not matter).
    """
    a = np.arange(-_GRAD_MAX, _GRAD_MAX + 1, dtype=np.float64)
    ar, ac = np.meshgrid(a, a, indexing="ij")
    theta = np.mod(np.arctan2(ar, ac), 2.0 * np.pi)
    bins = np.floor(theta * (N_ORIENT / (2.0 * np.pi)) + 0.5).astype(np.int64) % N_ORIENT
    bins[(ac == 0) & (ar > 0)] = 5
    bins[(ac == 0) & (ar < 0)] = 14
    bins[(ac == 0) & (ar == 0)] = 0
    lut = bins.astype(np.int8).ravel()
    lut.flags.writeable = False
    return lut


@functools.lru_cache(maxsize=16)
def _bilinear_tables(n_px: int, cell: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell index (on a grid padded by one cell each side) and weights of each pixel.

    Pixel ``x`` has cell coordinate ``u = (x + ½)/cell − ½``; it adds ``1 − (u − ⌊u⌋)`` to cell
    ``⌊u⌋`` and ``u − ⌊u⌋`` to cell ``⌊u⌋ + 1``. Returned indices are ``⌊u⌋ + 1`` so that the
    cells −1 and n_cells (dropped) have slots 0 and n_cells + 1.
    """
    u = (np.arange(n_px, dtype=np.float64) + 0.5) / cell - 0.5
    j0 = np.floor(u)
    w1 = u - j0
    idx = (j0 + 1).astype(np.int64)
    for arr in (idx, w1):
        arr.flags.writeable = False
    w0 = 1.0 - w1
    w0.flags.writeable = False
    return idx, w0, w1


def block_eps(cell: int) -> float:
    """ε of the block normaliser, ``10⁻⁴/(4·cell⁴)`` (for input in [0, 255])."""
    return 1e-4 / (4.0 * float(cell) ** 4)


# --------------------------------------------------------------------------------------------
# public entry points


def fhog(patch: np.ndarray, cell: int = 4, backend: str = "auto") -> np.ndarray:
    """FHOG of one patch.

    Parameters
    ----------
    patch : numpy.ndarray
        uint8, (H, W) gray or (H, W, 3) colour (channel order does not matter except on
        exact magnitude ties). H, W ≥ 2·cell.
    cell : int
        Cell side in pixels (even, default 4).
    backend : {"auto", "numba", "numpy"}

    Returns
    -------
    numpy.ndarray
        float32, channel-first, shape (31, ⌊H/cell⌋, ⌊W/cell⌋).
    """
    cell = check_cell(cell)
    arr = as_patch_batch(patch, cell, batched=False, min_cells=2)
    return _run(arr, cell, resolve_backend(backend), None)[0]


def fhog_batch(
    patches: np.ndarray, cell: int = 4, backend: str = "auto", out: np.ndarray | None = None
) -> np.ndarray:
    """FHOG of n patches of equal size.

    Parameters
    ----------
    patches : numpy.ndarray
        uint8, (n, H, W) gray or (n, H, W, 3) colour; H, W ≥ 2·cell.
    cell : int
        Cell side in pixels (even, default 4).
    backend : {"auto", "numba", "numpy"}
    out : numpy.ndarray, optional
        float32 array of shape (n, 31, ⌊H/cell⌋, ⌊W/cell⌋) to write into (it may be a view,
        e.g. a channel slice of a larger feature stack).

    Returns
    -------
    numpy.ndarray
        float32, shape (n, 31, ⌊H/cell⌋, ⌊W/cell⌋); ``out`` when given.
    """
    cell = check_cell(cell)
    arr = as_patch_batch(patches, cell, batched=True, min_cells=2)
    return _run(arr, cell, resolve_backend(backend), out)


def _run(arr: np.ndarray, cell: int, backend: str, out: np.ndarray | None) -> np.ndarray:
    n, h, w, _ = arr.shape
    shape = (n, FHOG_CHANNELS, h // cell, w // cell)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif not isinstance(out, np.ndarray) or out.dtype != np.float32 or out.shape != shape:
        got = (getattr(out, "dtype", None), getattr(out, "shape", None))
        raise FeatureInputError(f"out must be a float32 array of shape {shape}, got {got}")
    if backend == "numba":
        from tracker.features import _fhog_numba

        _fhog_numba.fhog_into(arr, cell, out)
    else:
        # one patch at a time: the per-pixel temporaries of a whole batch fall out of cache
        # (measured 15 ms/patch batched against 9 ms/patch looped, n = 5, S = 252)
        for k in range(n):
            out[k] = _fhog_numpy(arr[k : k + 1], cell)[0]
    return out


# --------------------------------------------------------------------------------------------
# numpy backend (the oracle): float64 throughout, one bincount for the spatial binning


def _doubled_gradients(img: np.ndarray, axis: int) -> np.ndarray:
    """``2·g`` along ``axis`` as int32: central differences inside, doubled one-sided at the ends."""
    g = np.empty(img.shape, dtype=np.int32)
    n = img.shape[axis]

    def sl(a: int | slice) -> tuple:
        idx = [slice(None)] * img.ndim
        idx[axis] = a
        return tuple(idx)

    g[sl(slice(1, n - 1))] = img[sl(slice(2, n))] - img[sl(slice(0, n - 2))]
    g[sl(0)] = 2 * (img[sl(1)] - img[sl(0)])
    g[sl(n - 1)] = 2 * (img[sl(n - 1)] - img[sl(n - 2)])
    return g


def _fhog_numpy(arr: np.ndarray, cell: int) -> np.ndarray:
    """Vectorised FHOG of a (n, H, W, C) uint8 batch → (n, 31, hb, wb) float64."""
    n, h, w, _ = arr.shape
    hb, wb = h // cell, w // cell
    img = arr.astype(np.int32)
    a_c = _doubled_gradients(img, axis=2)[:, : hb * cell, : wb * cell]
    a_r = _doubled_gradients(img, axis=1)[:, : hb * cell, : wb * cell]
    mag2 = a_c * a_c + a_r * a_r
    best = np.argmax(mag2, axis=3)[..., None]  # first channel on ties
    a_c = np.take_along_axis(a_c, best, axis=3)[..., 0]
    a_r = np.take_along_axis(a_r, best, axis=3)[..., 0]
    mag2 = np.take_along_axis(mag2, best, axis=3)[..., 0]
    # float32 sqrt of an exact integer is correctly rounded, as in the numba kernel
    mag = 0.5 * np.sqrt(mag2.astype(np.float32)).astype(np.float64)
    orient = orientation_lut()[(a_r + _GRAD_MAX) * _LUT_SIDE + (a_c + _GRAD_MAX)].astype(np.int64)

    # bilinear spatial binning on a grid padded by one cell on each side
    iy, wy0, wy1 = _bilinear_tables(hb * cell, cell)
    jx, wx0, wx1 = _bilinear_tables(wb * cell, cell)
    hp, wp = hb + 2, wb + 2
    base = np.arange(n, dtype=np.int64)[:, None, None] * (hp * wp)
    index, weight = [], []
    for di, wy in ((0, wy0), (1, wy1)):
        for dj, wx in ((0, wx0), (1, wx1)):
            cells = base + (iy[None, :, None] + di) * wp + (jx[None, None, :] + dj)
            index.append((cells * N_ORIENT + orient).ravel())
            weight.append((mag * (wy[None, :, None] * wx[None, None, :])).ravel())
    hist = np.bincount(
        np.concatenate(index), weights=np.concatenate(weight), minlength=n * hp * wp * N_ORIENT
    ).reshape(n, hp, wp, N_ORIENT)
    r1 = hist[:, 1:-1, 1:-1, :] / float(cell * cell)

    r1[:, 0] *= BORDER_GAIN
    r1[:, -1] *= BORDER_GAIN
    r1[:, :, 0] *= BORDER_GAIN
    r1[:, :, -1] *= BORDER_GAIN
    r2 = r1[..., :9] + r1[..., 9:]

    energy = np.sum(r2 * r2, axis=3)
    block = energy[:, :-1, :-1] + energy[:, 1:, :-1] + energy[:, :-1, 1:] + energy[:, 1:, 1:]
    norm = 1.0 / np.sqrt(block + block_eps(cell))
    norm = np.pad(norm, ((0, 0), (1, 1), (1, 1)), mode="edge")
    # right-down, up-right, left-down, up-left blocks of each cell
    normalisers = (norm[:, 1:, 1:], norm[:, :-1, 1:], norm[:, 1:, :-1], norm[:, :-1, :-1])

    out = np.zeros((n, hb, wb, FHOG_CHANNELS), dtype=np.float64)
    for b, nu in enumerate(normalisers):
        t1 = np.minimum(r1 * nu[..., None], CLIP)
        out[..., :18] += 0.5 * t1
        out[..., 18:27] += 0.5 * np.minimum(r2 * nu[..., None], CLIP)
        out[..., 27 + b] = TEXTURE_WEIGHT * np.sum(t1, axis=3)
    return out.transpose(0, 3, 1, 2)
