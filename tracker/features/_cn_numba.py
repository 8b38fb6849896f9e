"""Compiled colour-name cell averaging (numba); same numbers as ``colornames._cn_numpy``.

Imported lazily by :mod:`tracker.features.colornames`. Each pixel's table row is added to its
cell's accumulator directly, without materialising the (n, H, W, 10) per-pixel array.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["cn_into"]


def cn_into(arr: np.ndarray, table: np.ndarray, cell: int, out: np.ndarray) -> None:
    """Cell means of the table rows of a validated (n, H, W, 3) uint8 BGR batch into ``out``.

    ``out`` is float32 (n, 10, ⌊H/cell⌋, ⌊W/cell⌋) and may be a view.
    """
    _kernel(arr, table, cell, out)


@njit(cache=True, nogil=True)
def _kernel(arr, table, cell, out):  # pragma: no cover - jitted
    n = arr.shape[0]
    nk = table.shape[1]
    hb = out.shape[2]
    wb = out.shape[3]
    acc = np.zeros((wb, nk), dtype=np.float32)
    scale = np.float32(1.0 / (cell * cell))
    for b in range(n):
        for i in range(hb):
            acc[:] = 0.0
            for r in range(i * cell, (i + 1) * cell):
                for j in range(wb):
                    for c in range(j * cell, (j + 1) * cell):
                        idx = (
                            (np.int32(arr[b, r, c, 2]) >> 3)
                            + 32 * (np.int32(arr[b, r, c, 1]) >> 3)
                            + 1024 * (np.int32(arr[b, r, c, 0]) >> 3)
                        )
                        for k in range(nk):
                            acc[j, k] += table[idx, k]
            for k in range(nk):
                for j in range(wb):
                    out[b, k, i, j] = acc[j, k] * scale
