"""Choice between the numba kernels and the numpy implementations (same numbers)."""

from __future__ import annotations

import functools
import os

from tracker.features._checks import FeatureInputError

__all__ = ["BACKENDS", "numba_available", "active_backend", "resolve_backend"]

BACKENDS = ("auto", "numba", "numpy")


@functools.lru_cache(maxsize=1)
def numba_available() -> bool:
    """True when ``numba`` can be imported (the answer is cached for the process)."""
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency; this is the fallback path
        return False
    return True


def active_backend() -> str:
    """The backend ``backend="auto"`` resolves to now: ``"numba"`` or ``"numpy"``.

    ``"numpy"`` when the environment variable ``KAOT_NO_NUMBA`` is set to a non-empty value
    other than ``"0"``, or when numba cannot be imported.
    """
    if os.environ.get("KAOT_NO_NUMBA", "") not in ("", "0"):
        return "numpy"
    return "numba" if numba_available() else "numpy"


def resolve_backend(backend: str) -> str:
    """``"numba"`` or ``"numpy"`` for a requested backend; raises on unknown names."""
    if backend not in BACKENDS:
        raise FeatureInputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return active_backend()
    if backend == "numba" and not numba_available():
        raise FeatureInputError("backend 'numba' requested but numba cannot be imported")
    return backend
