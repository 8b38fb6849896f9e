"""Input validation shared by the feature extractors."""

from __future__ import annotations

import numpy as np

from tracker.base import BadFrameError

__all__ = ["FeatureInputError", "as_patch_batch", "check_cell"]


class FeatureInputError(BadFrameError):
    """A patch (or patch batch) or a feature option the extractors cannot use."""


def check_cell(cell: object) -> int:
    """Return ``cell`` as an int, or raise if it is not an even integer ≥ 2.

    Even cells are required because the FHOG border compensation (8/7) is exact only for
    even cell sizes (kaot-spec.md §3.3, step 6).
    """
    if isinstance(cell, bool) or not isinstance(cell, (int, np.integer)):
        raise FeatureInputError(f"cell must be an integer number of pixels, got {cell!r}")
    cell = int(cell)
    if cell < 2 or cell % 2:
        raise FeatureInputError(f"cell must be an even number of pixels ≥ 2, got {cell}")
    return cell


def as_patch_batch(patches: object, cell: int, *, batched: bool, min_cells: int = 1) -> np.ndarray:
    """Validate patches and return them as a C-contiguous uint8 (n, H, W, C) array, C ∈ {1, 3}.

    Parameters
    ----------
    patches : numpy.ndarray
        uint8. With ``batched=True``: (n, H, W) gray or (n, H, W, 3) BGR. With
        ``batched=False``: one patch, (H, W) or (H, W, 3).
    cell : int
        Cell side in pixels; the patch must hold at least ``min_cells`` cells a side.
    batched : bool
        Whether the first axis counts patches.
    min_cells : int
        Minimum number of whole cells along each side.

    Raises
    ------
    FeatureInputError
        Wrong type, dtype, rank, channel count, empty batch, or a patch too small.
    """
    if not isinstance(patches, np.ndarray):
        raise FeatureInputError(f"patches must be a numpy array, got {type(patches).__name__}")
    if patches.dtype != np.uint8:
        raise FeatureInputError(f"patches must be uint8 (values 0..255), got dtype {patches.dtype}")
    arr = patches if batched else patches[None]
    if arr.ndim == 3:
        arr = arr[..., None]
    what = "(n, H, W) or (n, H, W, 3)" if batched else "(H, W) or (H, W, 3)"
    if arr.ndim != 4 or arr.shape[3] not in (1, 3):
        hint = " (for one patch, pass patch[None])" if batched and patches.ndim in (2, 3) else ""
        raise FeatureInputError(f"patches must have shape {what}, got {patches.shape}{hint}")
    n, h, w = arr.shape[:3]
    if n == 0:
        raise FeatureInputError("patch batch is empty (n = 0)")
    if h < min_cells * cell or w < min_cells * cell:
        hint = ""
        if batched and patches.ndim == 3 and patches.shape[2] == 3:
            hint = "; a single H×W×3 patch must be passed as patch[None]"
        raise FeatureInputError(
            f"patches of {h}×{w} px are too small for {min_cells}×{min_cells} cells of "
            f"{cell} px (shape {patches.shape}){hint}"
        )
    return np.ascontiguousarray(arr)
