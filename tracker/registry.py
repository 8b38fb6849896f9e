"""Name → tracker factory registry behind ``tracker.create``."""

from __future__ import annotations

from collections.abc import Callable

from tracker.base import Tracker, TrackerError

__all__ = ["register", "create", "available", "UnknownTrackerError"]

_FACTORIES: dict[str, Callable[..., Tracker]] = {}
_DESCRIPTIONS: dict[str, str] = {}


class UnknownTrackerError(TrackerError):
    """No tracker is registered under that name, or its package is missing."""


def register(name: str, factory: Callable[..., Tracker], description: str = "") -> None:
    """Register ``factory(**params) -> Tracker`` under ``name`` (lower case)."""
    key = name.lower()
    if key in _FACTORIES:
        raise ValueError(f"tracker {name!r} is already registered")
    _FACTORIES[key] = factory
    _DESCRIPTIONS[key] = description


def create(name: str, **params) -> Tracker:
    """Create a tracker by name, e.g. ``create("kaot")`` or ``create("bacf", gamma=0)``.

    Raises
    ------
    UnknownTrackerError
        If no tracker of that name exists (the message lists the known ones).
    """
    _load_builtin()
    key = name.lower()
    if key not in _FACTORIES:
        known = ", ".join(sorted(_FACTORIES)) or "none"
        raise UnknownTrackerError(f"unknown tracker {name!r}; known trackers: {known}")
    return _FACTORIES[key](**params)


def available() -> dict[str, str]:
    """Registered tracker names with a one-line description each."""
    _load_builtin()
    return dict(sorted(_DESCRIPTIONS.items()))


_loaded = False


def _load_builtin() -> None:
    """Import the modules that register the built-in trackers (once, lazily)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    import importlib

    for module in ("tracker.kaot", "tracker.opencv_trackers"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            # Only tolerate the module itself not existing yet; a missing dependency
            # inside it is a real error.
            if exc.name != module:
                raise
