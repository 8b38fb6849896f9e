"""KAOT, the Keyfilter-Aware Object Tracker (Li et al., ICRA 2020), and BACF as its preset.

Registered names (``tracker.create``):

* ``"kaot"`` — :meth:`KaotParams.paper` (the spec's ``kaot_hc``: gray+FHOG+CN, γ = 20,
  8 context samples every 16 frames);
* ``"bacf"`` — :meth:`KaotParams.bacf` (γ = 0, no context; the same code).

Keyword arguments of ``tracker.create`` override fields of the preset, e.g.
``tracker.create("kaot", kappa=0.05)``; an unknown key raises ``UnknownParamError``.
"""

from __future__ import annotations

from tracker.kaot.params import BadParamError, KaotParams, UnknownParamError
from tracker.kaot.tracker import FeatureError, KaotTracker, NotInitialisedError
from tracker.registry import register

__all__ = [
    "KaotParams",
    "KaotTracker",
    "BadParamError",
    "UnknownParamError",
    "FeatureError",
    "NotInitialisedError",
    "create_kaot",
    "create_bacf",
]


def create_kaot(feature_fn=None, **overrides) -> KaotTracker:
    """A KAOT tracker: the ``kaot_hc`` preset with ``overrides`` applied."""
    return KaotTracker(KaotParams.paper().with_overrides(**overrides), feature_fn=feature_fn)


def create_bacf(feature_fn=None, **overrides) -> KaotTracker:
    """BACF on KAOT's features and sizes (γ = 0, no context) with ``overrides`` applied."""
    return KaotTracker(KaotParams.bacf().with_overrides(**overrides), feature_fn=feature_fn)


register("kaot", create_kaot, "KAOT keyfilter-aware correlation filter (gray+FHOG+CN, context)")
register("bacf", create_bacf, "BACF background-aware correlation filter (KAOT code, γ=0, no context)")
