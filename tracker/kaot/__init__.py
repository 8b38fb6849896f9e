"""KAOT, the Keyfilter-Aware Object Tracker (Li et al., ICRA 2020), and BACF as its preset.

Registered names (``tracker.create``):

* ``"kaot"`` — :meth:`KaotParams.measured`, the default: KAOT with the settings chosen by
  measurement on the development sequences (docs/tracker_accuracy.md);
* ``"kaot_paper"`` — :meth:`KaotParams.paper` (the spec's ``kaot_hc``: gray+FHOG+CN, γ = 20,
  8 context samples every 16 frames);
* ``"bacf"`` — :meth:`KaotParams.bacf` (γ = 0, no context; the same code);
* ``"bacf_iccv17"`` — :meth:`KaotParams.bacf_iccv17` (the original BACF configuration).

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
    "create_kaot_paper",
    "create_bacf",
    "create_bacf_iccv17",
]


def create_kaot(feature_fn=None, **overrides) -> KaotTracker:
    """The default KAOT tracker (:meth:`KaotParams.measured`) with ``overrides`` applied."""
    return KaotTracker(KaotParams.measured().with_overrides(**overrides), feature_fn=feature_fn)


def create_kaot_paper(feature_fn=None, **overrides) -> KaotTracker:
    """KAOT as published: the ``kaot_hc`` preset with ``overrides`` applied."""
    return KaotTracker(KaotParams.paper().with_overrides(**overrides), feature_fn=feature_fn)


def create_bacf(feature_fn=None, **overrides) -> KaotTracker:
    """BACF on KAOT's features and sizes (γ = 0, no context) with ``overrides`` applied."""
    return KaotTracker(KaotParams.bacf().with_overrides(**overrides), feature_fn=feature_fn)


def create_bacf_iccv17(feature_fn=None, **overrides) -> KaotTracker:
    """The original BACF configuration (FHOG, ×5 window, 50² cells, β = 10) with ``overrides``."""
    return KaotTracker(KaotParams.bacf_iccv17().with_overrides(**overrides), feature_fn=feature_fn)


register("kaot", create_kaot, "KAOT keyfilter-aware correlation filter, settings chosen by measurement")
register("kaot_paper", create_kaot_paper, "KAOT as published (kaot_hc: gray+FHOG+CN, γ=20, context)")
register("bacf", create_bacf, "BACF background-aware correlation filter (KAOT code, γ=0, no context)")
register("bacf_iccv17", create_bacf_iccv17, "BACF as in the ICCV 2017 paper (FHOG only, 50² cells)")
