"""Grayscale feature channel, cell-averaged (kaot-spec.md §3.2)."""

from __future__ import annotations

import numpy as np

from tracker.features._checks import as_patch_batch, check_cell

__all__ = ["GRAY_WEIGHTS_BGR", "gray_cells", "cell_sums"]

GRAY_WEIGHTS_BGR = (0.114021, 0.587043, 0.298936)
"""Weights of B, G, R in the gray value (MATLAB ``rgb2gray`` on float input)."""


def cell_sums(arr: np.ndarray, cell: int) -> np.ndarray:
    """Per-channel sums over non-overlapping cell×cell blocks starting at pixel (0, 0).

    Parameters
    ----------
    arr : numpy.ndarray
        (n, H, W, C), any numeric dtype. Trailing rows/columns that do not fill a cell are
        ignored.
    cell : int

    Returns
    -------
    numpy.ndarray
        float64 (exact for uint8 input), shape (n, ⌊H/cell⌋, ⌊W/cell⌋, C).
    """
    n, h, w, c = arr.shape
    hb, wb = h // cell, w // cell
    # explicit adds over the cell offsets: 10× faster than ndarray.sum over strided axes
    acc_dtype = np.uint16 if arr.dtype == np.uint8 and cell <= 16 else np.float64
    rows = arr[:, : hb * cell, : wb * cell].reshape(n, hb, cell, wb * cell, c)
    acc = rows[:, :, 0].astype(acc_dtype)
    for k in range(1, cell):
        acc += rows[:, :, k]
    acc = acc.reshape(n, hb, wb, cell, c)
    total = acc[:, :, :, 0].astype(np.float64)
    for k in range(1, cell):
        total += acc[:, :, :, k]
    return total


def gray_cells(patches: np.ndarray, cell: int = 4, *, batched: bool = True) -> np.ndarray:
    """Cell mean of ``gray/255 − 0.5``.

    Parameters
    ----------
    patches : numpy.ndarray
        uint8. Batched: (n, H, W) gray or (n, H, W, 3) BGR; otherwise one (H, W) or (H, W, 3).
        For colour, ``gray = 0.298936·R + 0.587043·G + 0.114021·B`` in float (not rounded).
    cell : int
        Cell side in pixels (even, default 4).
    batched : bool
        Whether the first axis counts patches.

    Returns
    -------
    numpy.ndarray
        float32 in [−0.5, 0.5], shape (n, 1, ⌊H/cell⌋, ⌊W/cell⌋) (batched) or
        (1, ⌊H/cell⌋, ⌊W/cell⌋).
    """
    cell = check_cell(cell)
    arr = as_patch_batch(patches, cell, batched=batched)
    out = _gray_from_sums(cell_sums(arr, cell), cell)
    return out if batched else out[0]


def _gray_from_sums(sums: np.ndarray, cell: int) -> np.ndarray:
    """(n, hb, wb, C) cell sums → (n, 1, hb, wb) float32 gray channel."""
    if sums.shape[3] == 3:
        total = sums @ np.asarray(GRAY_WEIGHTS_BGR)
    else:
        total = sums[..., 0]
    return (total / (255.0 * cell * cell) - 0.5)[:, None].astype(np.float32)
