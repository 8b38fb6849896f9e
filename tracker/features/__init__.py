"""Hand-crafted features of the KAOT tracker: gray (1), FHOG (31) and colour names (10).

>>> import numpy as np
>>> from tracker.features import extract
>>> patches = np.zeros((5, 252, 252, 3), np.uint8)         # 5 BGR patches
>>> extract(patches).shape                                  # (n, D, S//4, S//4)
(5, 42, 63, 63)

All maps are channel-first float32, one value per cell×cell block (kaot-spec.md §3).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tracker.features._backend import active_backend, resolve_backend
from tracker.features._checks import FeatureInputError, as_patch_batch, check_cell
from tracker.features.colornames import CN_CHANNELS, cn_into
from tracker.features.fhog import FHOG_CHANNELS, _run
from tracker.features.gray import _gray_from_sums, cell_sums

__all__ = ["KINDS", "FeatureInputError", "extract", "channels", "default_kinds", "active_backend"]

KINDS: dict[str, int] = {"gray": 1, "fhog": FHOG_CHANNELS, "cn": CN_CHANNELS}
"""Feature kinds and their channel counts."""


def default_kinds(color: bool) -> tuple[str, ...]:
    """The KAOT feature stack: ``("gray", "fhog", "cn")`` for colour, ``("gray", "fhog")`` for gray."""
    return ("gray", "fhog", "cn") if color else ("gray", "fhog")


def _check_kinds(kinds: Sequence[str]) -> tuple[str, ...]:
    if isinstance(kinds, str):
        kinds = (kinds,)
    kinds = tuple(kinds)
    if not kinds:
        raise FeatureInputError("kinds is empty; choose from " + ", ".join(KINDS))
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise FeatureInputError(f"unknown feature kind(s) {unknown}; choose from {list(KINDS)}")
    if len(set(kinds)) != len(kinds):
        raise FeatureInputError(f"feature kinds repeat: {list(kinds)}")
    return kinds


def channels(kinds: Sequence[str], color: bool) -> int:
    """Number of channels D of :func:`extract` for these kinds.

    Parameters
    ----------
    kinds : sequence of {"gray", "fhog", "cn"}
    color : bool
        Whether the patches are colour (BGR). ``"cn"`` needs colour.

    Raises
    ------
    FeatureInputError
        Unknown or repeated kinds, or ``"cn"`` for gray patches.
    """
    kinds = _check_kinds(kinds)
    if "cn" in kinds and not color:
        raise FeatureInputError(
            "colour names ('cn') are not defined for gray patches; use kinds=('gray', 'fhog')"
        )
    return sum(KINDS[k] for k in kinds)


def extract(
    patches: np.ndarray,
    kinds: Sequence[str] = ("gray", "fhog", "cn"),
    cell: int = 4,
    backend: str = "auto",
) -> np.ndarray:
    """Feature maps of n equal-size patches, channels stacked in the order of ``kinds``.

    Parameters
    ----------
    patches : numpy.ndarray
        uint8, (n, H, W, 3) BGR or (n, H, W) gray; H, W ≥ 2·cell when ``"fhog"`` is asked for.
        A single patch must be passed with a leading axis (``patch[None]``).
    kinds : sequence of {"gray", "fhog", "cn"}
        Which features, in output order. Default: the KAOT colour stack (D = 42); gray patches
        need ``("gray", "fhog")`` (D = 32), see :func:`default_kinds`.
    cell : int
        Cell side in pixels (even, default 4).
    backend : {"auto", "numba", "numpy"}
        Backend of FHOG and colour names (:func:`active_backend` tells what ``"auto"`` uses).

    Returns
    -------
    numpy.ndarray
        float32, C-contiguous, shape (n, D, ⌊H/cell⌋, ⌊W/cell⌋). Gray channel in [−0.5, 0.5]
        (kaot-spec.md §3.2), FHOG channels in [0, 0.85] (§3.3), colour names in
        [−√(10/11), √(10/11)] (§3.4).

    Raises
    ------
    FeatureInputError
        Bad patches (type, dtype, shape, too small), bad ``cell``, unknown/repeated kinds,
        ``"cn"`` on gray patches, unknown backend.
    """
    kinds = _check_kinds(kinds)
    cell = check_cell(cell)
    backend = resolve_backend(backend)
    arr = as_patch_batch(patches, cell, batched=True, min_cells=2 if "fhog" in kinds else 1)
    n, h, w, c = arr.shape
    d = channels(kinds, color=(c == 3))
    out = np.empty((n, d, h // cell, w // cell), dtype=np.float32)
    k = 0
    for kind in kinds:
        view = out[:, k : k + KINDS[kind]]
        if kind == "gray":
            view[...] = _gray_from_sums(cell_sums(arr, cell), cell)
        elif kind == "fhog":
            _run(arr, cell, backend, view)
        else:
            cn_into(arr, cell, backend, view)
        k += KINDS[kind]
    return out
