"""Colour-name features (10 channels, colour patches only; kaot-spec.md §3.4).

The project's own 11-colour-name table (``tracker/data/cn_table.npy``, built by
``scripts/make_cn_table.py`` from the public-domain XKCD colour survey; provenance in
``tracker/data/README.md``). It is *not* the van de Weijer et al. ``w2c``/``CNnorm`` table.

Table layout: 32768 rows, one per 32×32×32 RGB bin, row index
``(R >> 3) + 32·(G >> 3) + 1024·(B >> 3)`` (computed on int32). A row holds the bin's
probabilities ``p`` of the 11 names :data:`COLOR_NAMES`, centred (``p − 1/11``) and written in
the orthonormal basis :func:`cn_basis` of the 10-d subspace orthogonal to (1, …, 1):
``row = (p − 1/11) @ cn_basis()``, hence ``p = row @ cn_basis().T + 1/11`` and
``‖row‖ ≤ √(10/11)``. The tracker is invariant to the choice of basis (kaot-spec.md §4.8).
"""

from __future__ import annotations

import functools
import pathlib

import numpy as np

from tracker.features._backend import resolve_backend
from tracker.features._checks import FeatureInputError, as_patch_batch, check_cell
from tracker.features.gray import cell_sums

__all__ = [
    "COLOR_NAMES",
    "CN_CHANNELS",
    "cn_basis",
    "cn_table",
    "cn_index",
    "cn_cells",
    "name_probabilities",
    "TABLE_PATH",
]

COLOR_NAMES = (
    "black", "blue", "brown", "grey", "green", "orange",
    "pink", "purple", "red", "white", "yellow",
)  # fmt: skip
"""The 11 basic colour terms, in the order of the probability vector."""

CN_CHANNELS = 10
"""Number of colour-name feature channels."""

TABLE_PATH = pathlib.Path(__file__).resolve().parents[1] / "data" / "cn_table.npy"
"""Where the package's table lives."""

_N_BINS = 32 * 32 * 32


@functools.lru_cache(maxsize=1)
def cn_basis() -> np.ndarray:
    """Orthonormal basis of the subspace of R¹¹ orthogonal to (1, …, 1).

    The Helmert basis: column k (k = 0…9) is ``(1, …, 1, −(k+1), 0, …, 0)/√((k+1)(k+2))`` with
    k + 1 ones.

    Returns
    -------
    numpy.ndarray
        float64, shape (11, 10), orthonormal columns, each summing to 0; read-only.
    """
    basis = np.zeros((11, 10))
    for k in range(10):
        basis[: k + 1, k] = 1.0
        basis[k + 1, k] = -(k + 1.0)
        basis[:, k] /= np.sqrt((k + 1.0) * (k + 2.0))
    basis.flags.writeable = False
    return basis


@functools.lru_cache(maxsize=1)
def cn_table() -> np.ndarray:
    """The shipped colour-name table.

    Returns
    -------
    numpy.ndarray
        float32, shape (32768, 10), C-contiguous, read-only.

    Raises
    ------
    FileNotFoundError
        If the package data file is missing (regenerate it with ``scripts/make_cn_table.py``).
    """
    if not TABLE_PATH.is_file():
        raise FileNotFoundError(
            f"colour-name table {TABLE_PATH} is missing; run scripts/make_cn_table.py"
        )
    table = np.load(TABLE_PATH, allow_pickle=False)
    if table.shape != (_N_BINS, CN_CHANNELS) or table.dtype != np.float32:
        raise ValueError(
            f"colour-name table {TABLE_PATH} has shape {table.shape} / dtype {table.dtype}, "
            f"expected ({_N_BINS}, {CN_CHANNELS}) float32"
        )
    table = np.ascontiguousarray(table)
    table.flags.writeable = False
    return table


def cn_index(bgr: np.ndarray) -> np.ndarray:
    """Table row of each pixel: ``(R >> 3) + 32·(G >> 3) + 1024·(B >> 3)``.

    Parameters
    ----------
    bgr : numpy.ndarray
        uint8, shape (..., 3), **BGR** channel order (OpenCV frames).

    Returns
    -------
    numpy.ndarray
        int32, shape (...), values in [0, 32767].
    """
    if not isinstance(bgr, np.ndarray) or bgr.dtype != np.uint8:
        raise FeatureInputError(
            f"cn_index needs a uint8 array, got {getattr(bgr, 'dtype', type(bgr).__name__)}"
        )
    if bgr.ndim < 1 or bgr.shape[-1] != 3:
        raise FeatureInputError(f"cn_index needs BGR pixels of shape (..., 3), got {bgr.shape}")
    q = (bgr >> 3).astype(np.int32)
    return q[..., 2] + 32 * q[..., 1] + 1024 * q[..., 0]


def name_probabilities(bgr: np.ndarray) -> np.ndarray:
    """Probabilities of the 11 colour names (:data:`COLOR_NAMES`) for BGR pixels.

    Parameters
    ----------
    bgr : numpy.ndarray
        uint8, shape (..., 3), BGR.

    Returns
    -------
    numpy.ndarray
        float64, shape (..., 11); each vector sums to 1.
    """
    rows = cn_table()[cn_index(bgr)].astype(np.float64)
    return rows @ cn_basis().T + 1.0 / 11.0


def cn_cells(
    patches: np.ndarray, cell: int = 4, *, batched: bool = True, backend: str = "auto"
) -> np.ndarray:
    """Cell mean of the colour-name table rows of the pixels.

    Parameters
    ----------
    patches : numpy.ndarray
        uint8 BGR, (n, H, W, 3) (batched) or (H, W, 3). Gray patches are refused: colour
        names are meaningless for them (kaot-spec.md §3.4, [M] ``useForGray = false``).
    cell : int
        Cell side in pixels (even, default 4).
    batched : bool
        Whether the first axis counts patches.
    backend : {"auto", "numba", "numpy"}

    Returns
    -------
    numpy.ndarray
        float32, shape (n, 10, ⌊H/cell⌋, ⌊W/cell⌋) (batched) or (10, ⌊H/cell⌋, ⌊W/cell⌋).
    """
    cell = check_cell(cell)
    backend = resolve_backend(backend)
    arr = as_patch_batch(patches, cell, batched=batched)
    n, h, w, c = arr.shape
    if c != 3:
        raise FeatureInputError("colour names need BGR patches (…, 3); got gray patches")
    out = np.empty((n, CN_CHANNELS, h // cell, w // cell), dtype=np.float32)
    cn_into(arr, cell, backend, out)
    return out if batched else out[0]


def cn_into(arr: np.ndarray, cell: int, backend: str, out: np.ndarray) -> None:
    """Colour names of a validated (n, H, W, 3) batch into ``out`` (n, 10, hb, wb), a view."""
    if backend == "numba":
        from tracker.features import _cn_numba

        _cn_numba.cn_into(arr, cn_table(), cell, out)
    else:
        out[...] = _cn_numpy(arr, cell)


def _cn_numpy(arr: np.ndarray, cell: int) -> np.ndarray:
    """(n, H, W, 3) uint8 → (n, 10, hb, wb) float32 cell means."""
    n, h, w, _ = arr.shape
    hb, wb = h // cell, w // cell
    idx = cn_index(arr[:, : hb * cell, : wb * cell])
    rows = cn_table()[idx]  # (n, Hc, Wc, 10) float32
    sums = cell_sums(rows, cell)
    return (sums / float(cell * cell)).transpose(0, 3, 1, 2).astype(np.float32)
