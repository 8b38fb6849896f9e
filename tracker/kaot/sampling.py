"""Square patch sampling with replicate padding and the auto resize rule (§3.1, §8.3)."""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["patch_indices", "extract_patch", "extract_patches"]

# Above this ratio of source to output side, the visible part is resized first and padded at
# output scale (§8.3): the exact path would build an L×L canvas that is mostly padding.
_CROP_FIRST_RATIO = 2.0


def patch_indices(centre: float, side: int) -> tuple[int, int]:
    """First and one-past-last source index of a patch of ``side`` px around ``centre``.

    §3.1 step 1: ``r_j = ⌊q⌋ − ⌊L/2⌋ + 1 + j`` for j = 0 … L−1 (MATLAB's
    ``floor(pos) + (1:L) − floor(L/2)`` in 0-based form); the caller clamps to the image.
    """
    start = int(math.floor(centre)) - side // 2 + 1
    return start, start + side


def _resize(patch: np.ndarray, out_side: int, area_when_shrinking: bool = True,
            dst: np.ndarray | None = None) -> np.ndarray:
    """Resize a square patch to ``out_side`` with INTER_LINEAR up, INTER_AREA down (§3.1.3).

    With ``area_when_shrinking=False`` INTER_LINEAR is used both ways (speed option). ``dst``:
    an (out_side, out_side[, C]) uint8 C-contiguous array to resize into (returned).
    """
    side = patch.shape[0]
    if side == out_side:
        if dst is not None:
            dst[...] = patch
            return dst
        return patch
    shrink = out_side < side and area_when_shrinking
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    if dst is None:
        return cv2.resize(patch, (out_side, out_side), interpolation=interp)
    got = cv2.resize(patch, (out_side, out_side), dst=dst, interpolation=interp)
    if got.ctypes.data != dst.ctypes.data:  # OpenCV allocated its own: copy it over
        dst[...] = got.reshape(dst.shape)
    return dst


def extract_patch(
    image: np.ndarray,
    centre: tuple[float, float],
    side: int,
    out_side: int,
    area_when_shrinking: bool = True,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """One square sample: ``side``×``side`` source px around ``centre``, resized to ``out_side``.

    Parameters
    ----------
    image : ndarray, (rows, cols) or (rows, cols, C) uint8
    centre : (row, col)
        Sample centre; floored as in §3.1 (callers pass round⁺(pos)).
    side : int
        Source side L, px (L < 1 becomes 2).
    out_side : int
        Output side S, px.
    area_when_shrinking : bool
        INTER_AREA when shrinking (the spec's rule); False uses INTER_LINEAR always.
    out : ndarray, optional
        A C-contiguous (S, S[, C]) uint8 array that receives the sample (and is returned);
        the values are the same.

    Returns
    -------
    ndarray, (S, S) or (S, S, C) uint8
        Out-of-image indices are clamped to the border (replicate padding, §3.1.2, pitfall 9).
    """
    if side < 1:
        side = 2
    rows, cols = image.shape[:2]
    r_start, r_stop = patch_indices(centre[0], side)
    c_start, c_stop = patch_indices(centre[1], side)
    # Visible part of the patch.
    vr0, vr1 = max(r_start, 0), min(r_stop, rows)
    vc0, vc1 = max(c_start, 0), min(c_stop, cols)
    inside = r_start >= 0 and c_start >= 0 and r_stop <= rows and c_stop <= cols
    if inside:
        if out is not None:  # straight into the caller's array (no intermediate copy)
            return _resize(image[r_start:r_stop, c_start:c_stop], out_side, area_when_shrinking, out)
        return np.ascontiguousarray(_resize(image[r_start:r_stop, c_start:c_stop], out_side, area_when_shrinking))
    if vr0 >= vr1 or vc0 >= vc1 or side <= _CROP_FIRST_RATIO * out_side:
        # Exact replicate padding: the source indices clamped to the image (§3.1.2).
        if vr0 < vr1 and vc0 < vc1:
            padded = cv2.copyMakeBorder(
                image[vr0:vr1, vc0:vc1],
                vr0 - r_start,
                r_stop - vr1,
                vc0 - c_start,
                c_stop - vc1,
                cv2.BORDER_REPLICATE,
            )
        else:
            # The patch misses the image: clamping gives the nearest border pixels.
            r_idx = np.clip(np.arange(r_start, r_stop), 0, rows - 1)
            c_idx = np.clip(np.arange(c_start, c_stop), 0, cols - 1)
            padded = image[np.ix_(r_idx, c_idx)]
        return _into(out, _resize(padded, out_side, area_when_shrinking))
    # Large patch mostly outside the image (§8.3): replicate-pad the visible part by a small
    # margin (a few output pixels' worth), resize that, and replicate-pad at output scale. The
    # outermost resized rows then hold the resized edge row, as in the exact path; the result
    # equals the exact path up to sub-pixel alignment at the visible part's border.
    scale = out_side / side
    margin = int(math.ceil(3.0 / scale))
    er0, er1 = max(vr0 - margin, r_start), min(vr1 + margin, r_stop)
    ec0, ec1 = max(vc0 - margin, c_start), min(vc1 + margin, c_stop)
    o_r0 = int(round((er0 - r_start) * scale))
    o_r1 = max(int(round((er1 - r_start) * scale)), o_r0 + 1)
    o_c0 = int(round((ec0 - c_start) * scale))
    o_c1 = max(int(round((ec1 - c_start) * scale)), o_c0 + 1)
    o_r1, o_c1 = min(o_r1, out_side), min(o_c1, out_side)
    o_r0, o_c0 = min(o_r0, o_r1 - 1), min(o_c0, o_c1 - 1)
    crop = cv2.copyMakeBorder(
        image[vr0:vr1, vc0:vc1], vr0 - er0, er1 - vr1, vc0 - ec0, ec1 - vc1, cv2.BORDER_REPLICATE
    )
    vh, vw = o_r1 - o_r0, o_c1 - o_c0
    shrink = vh < crop.shape[0] or vw < crop.shape[1]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    small = cv2.resize(crop, (vw, vh), interpolation=interp)
    if small.ndim == 2 and image.ndim == 3:
        small = small[:, :, None]
    sample = cv2.copyMakeBorder(
        small, o_r0, out_side - o_r1, o_c0, out_side - o_c1, cv2.BORDER_REPLICATE
    )
    if sample.ndim == 2 and image.ndim == 3:
        sample = sample[:, :, None]
    return _into(out, sample)


def _into(out: np.ndarray | None, sample: np.ndarray) -> np.ndarray:
    """``sample`` copied into ``out`` (returned), or ``sample`` C-contiguous without one."""
    if out is None:
        return np.ascontiguousarray(sample)
    out[...] = sample
    return out


def extract_patches(
    image: np.ndarray,
    centres: np.ndarray,
    sides: np.ndarray,
    out_side: int,
    area_when_shrinking: bool = True,
) -> np.ndarray:
    """Stack of samples, one per (centre, side) pair. (n, S, S[, C]) uint8.

    ``centres`` is (n, 2) (row, col); ``sides`` is (n,) int.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    sides = np.broadcast_to(np.asarray(sides, dtype=np.int64), (centres.shape[0],))
    shape = (centres.shape[0], out_side, out_side) + image.shape[2:]
    out = np.empty(shape, dtype=np.uint8)
    for i in range(centres.shape[0]):
        dst = out[i]
        extract_patch(
            image, (centres[i, 0], centres[i, 1]), int(sides[i]), out_side, area_when_shrinking, dst
        )
    return out
