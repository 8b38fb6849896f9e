"""Parameters of the KAOT tracker and its presets (kaot-spec.md §2.1, §7.2, §7.3).

One frozen dataclass holds every knob. Values derived at run time (the grid size, the
keyfilter weight γ resolved from its share κ, the context weights) live in the tracker's
state, never in the parameters.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["KaotParams", "UnknownParamError", "BadParamError"]

FEATURE_KINDS = ("gray", "fhog", "cn")


class BadParamError(ValueError):
    """A parameter value is outside its documented range."""


class UnknownParamError(BadParamError):
    """An override names a field that ``KaotParams`` does not have."""


@dataclass(frozen=True)
class KaotParams:
    """Every parameter of the KAOT tracker (hand-crafted feature configuration).

    Defaults are the spec's ``kaot_hc`` preset (kaot-spec.md §7.2), i.e. the authors' MATLAB
    run ([M], ``run_KAOT.m``) with the CNN block removed (:meth:`paper`, registered as
    ``kaot_paper``). The registered default ``kaot`` is :meth:`measured`, which changes the
    fields marked "*kaot*" below, each chosen by measurement (mean precision at 20 px /
    success AUC over the ten development sequences, docs/tracker_accuracy.md). Each field
    says its unit, range and source.

    Attributes
    ----------
    features : tuple of str
        Feature kinds stacked per cell, from ``("gray", "fhog", "cn")``. "cn" is dropped
        automatically for grayscale sequences (§3.5). Default gray+FHOG+CN, D = 42 (§3.5, [M]).
        *kaot*: FHOG only (D = 31). On the BACF geometry, adding gray+CN cost 0.874 → 0.742
        precision and 0.569 → 0.454 AUC, gray alone 0.873 → 0.811 / 0.560 → 0.517 (two
        sequences lost; CN did win dtb70_Surfing06, 0.53 → 0.98).
    cell_px : int
        Cell size of every feature, pixels; even, 2..8 (the FHOG border compensation is exact
        only for even cells, §3.3.6). Default 4 ([M]).
    search_area_scale : float
        Side of the square search window relative to √(target area); 1.5..8. Default 4.5 ([M]).
        *kaot*: 5.0 ([B]); 4.5 instead cost 0.878 → 0.740 precision, 0.575 → 0.467 AUC.
    min_sample_area_px2, max_sample_area_px2 : float
        Bounds on the area of the *resampled* search window, px²; the current scale factor csf
        is chosen so the window falls between them (§2.2.3). Defaults 200², 250² ([M]).
    size_rule : str
        How the window size and scale factor follow from the box: "kaot" (§2.2) or
        "bacf_iccv17" (the original BACF rule: area cap in cells, cell-size reduction for
        small boxes, floored box; §7.2). Default "kaot". *kaot*: "bacf_iccv17" (50² cells,
        cell 2 for small targets): 0.878 / 0.575 against 0.863 / 0.568 with the 200²..250² px
        resampling.
    filter_max_area_cells : float
        Cap on the window area in cells for ``size_rule="bacf_iccv17"``; 100..10⁵. Default
        50² ([B]).
    integer_positions : bool
        BACF's integer bookkeeping (§7.2): the translation is rounded to whole pixels and the
        box is reported as pos − ⌊size/2⌋ with a floored size. Default False (KAOT, D16).
    output_sigma_factor : float
        Gaussian label σ relative to √(support area in cells); 0.01..0.5. Default 1/16 ([M]).
    learning_rate : float
        Model update rate η of x̄̂ ← (1−η)x̄̂ + ηx̂ (§4.6); 0..1. Default 0.013 ([M]; the TMM
        variant uses 0.006).
    admm_iterations : int
        ADMM iterations per frame (§4.5); ≥ 1. Default 2 ([M]); part of the tracker's definition.
    admm_mu0, admm_beta, admm_mu_max : float
        Penalty schedule μ₀ and μ ← min(βμ, μ_max) (§4.5). Defaults 1, 20, 10000 ([M], D13).
        *kaot*: β = 10 ([B]); with β = 20 and 5 Newton iterations: 0.874 / 0.557 against
        0.878 / 0.575.
    admm_lambda : float
        Ridge weight λ on the spatial filter (§4.1); ≥ 0. Default 0.01 (BACF; D3).
    gamma : float
        Keyfilter weight γ in the paper's h-step normalisation (§4.4, D2); ≥ 0. Default 20
        (paper's 10 times the code's factor 2). Ignored when ``kappa`` is set.
    kappa : float or None
        Keyfilter *share* in ADMM iteration 1, κ = γ/(N+γ) (§4.7, §7.3), 0 ≤ κ < 1. When set,
        γ = κN/(1−κ) is resolved at init from the grid size N. Default None (use ``gamma``).
    keyfilter_period_frames : int
        The keyfilter is replaced after training on frame 1 and every frame k with
        k mod period = 0 (§5.1, D4); ≥ 1. Default 8 ([M] keystep c).
    context : bool
        Learn context samples (§5.3) on frame 1 and every ``context_period_frames`` frames.
        Default True (KAOT); False for BACF.
    context_period_frames : int
        Context frames are k = 1 and k mod period = 0 (§5.1); ≥ 1. Default 16 = c·Period ([M]).
    context_spread : bool
        Extract the 8 context samples one per frame on the 8 frames before each context frame
        (each around that frame's position) instead of all on the context frame; flattens the
        latency spike (§8.3 option, our deviation: the samples are up to 8 frames old). Frame 1
        always samples all 8. Default False (measured on ``kaot``: 0.881 / 0.569 → 0.823 /
        0.528, uavdt_S0601 is lost; the context frame's extra cost is ≈ 13 ms CPU at 1280×720).
    context_base_score : float
        Constant s of the context weights S_p = s·min(w,h)/|OO_p| (§5.4, [P] eq. 10); ≥ 0.
        Default 0.28 ([M]).
    context_offset_factor : float
        Context centres are pos ± factor·(h_t, w_t) (§5.3, D6); > 0. Default 1.0 (this spec;
        [M]'s later frames effectively use 0.5).
    context_solver : str
        "exact" (Woodbury 9×9 solve per frequency, §4.3, D1) or "matlab_rank1" ([M]'s rank-1
        surrogate, §4.9). Default "exact".
    resize_interpolation : str
        How samples are resampled to the S×S window (§3.1.3): "auto" (INTER_LINEAR when
        enlarging, INTER_AREA when shrinking, as [M]'s MEX resize; pitfall 10) or "linear"
        (INTER_LINEAR always; ≈6× cheaper for the slight shrinking of the scale search, our
        speed option). Default "auto". *kaot*: "linear" — ≈3 ms less per 1280×720 frame (the
        six samples of a frame shrink ≈1.4×, where INTER_AREA costs ≈0.45 ms each), dev set
        0.881 / 0.569 against 0.874 / 0.569 with "auto".
    feature_threads : int
        Threads that compute a stack of samples' features and spectra (1 or 2): with 2, the
        second half of the stack (detection's scales, the context samples) goes to a helper
        thread (the features are per patch and the FFTs per map, so the numbers are the
        same; FHOG's kernel and scipy.fft release the GIL). Default 1. Less wall time only
        when a second core is free.
    train_in_background : bool
        ``update`` returns once the target is found and leaves the frame's model update
        (TRAIN(k): sample, ADMM, keyfilter) to a helper thread, as ``init`` does with the first
        model (a re-selection's 15–50 ms, measured in ``follow run``); the next ``update``, ``init``
        or read of the filter waits for it first, so every detection sees the same filter
        and the numbers are the same. The frame must not be changed until the next call.
        Default False. Less wall time when the caller has other work to do in between (the
        lock-step simulator: decide, physics, render) and a second core is free.
    search_in_background : bool
        While searching after a loss (learning frozen by ``update_resume_confidence``, the
        ring of 8 windows searched): ``update`` returns the centre window's (lost) result at
        once and leaves the ring to a helper thread; a peak found there becomes the centre of
        the next frame's search, so the target is re-found one frame later than with the
        ring inline (a ring peak is only taken when the next frame confirms it). The ring is
        the cost of a lost frame (≈ 3× a tracked one); a real-time caller wants the
        setpoint of a lost frame as fast as that of a tracked one. The frame must not be
        changed until the next call. Default False (the numbers differ from the inline
        search's: the ring's find waits for the next frame).
    n_scales : int
        Number of scales searched in detection (§6.1); odd, 1..15. Default 5 ([M]).
    scale_step : float
        Ratio between neighbouring scales; 1..1.2. Default 1.01 ([M]).
    newton_iterations : int
        Newton iterations of the sub-cell peak refinement (§6.5); 0..100. Default 5 ([M];
        BACF uses 50). *kaot*: 50 (measured together with β, see ``admm_beta``).
    confidence_psr_mid, confidence_psr_width : float
        Logistic map of the peak-to-sidelobe ratio of the chosen response to the 0..1
        confidence, c = 1/(1+exp(−(PSR − mid)/width)); mid any real, width > 0. Defaults 6.3
        and 1.5: a logistic regression of "the box overlaps the ground truth" (IoU > 0) on PSR
        over 1419 frames of the ten dev sequences (scripts/dev_eval.py ``--calibrate``); at
        c = 0.5 it flagged 94 % of overlapping frames as tracked and 74 % of the others as
        lost.
    psr_exclude_cells : int
        Half side of the square around the peak excluded from the sidelobe statistics, cells;
        ≥ 1. Default 5 (our choice; about the label's main lobe plus margin).
    motion_prior_gain : float
        Our addition (``tracker.kaot.search``): the search window is centred on
        pos + gain·v, v the smoothed per-frame displacement, px; 0..1.5. Default 0 (off, as
        the paper; measured: gain 1 cost 0.878 → 0.818 precision on the dev sequences).
    motion_smoothing : float
        Weight a of the newest displacement in v ← (1−a)v + a·step; 0 < a ≤ 1. Default 0.5.
        On frames with confidence < 0.5 the step counts as zero, so v fades while lost.
    redetect_psr : float
        Our addition: when the chosen response's PSR is below this, the filter is also run
        on 8 windows on a ring around the search centre (``tracker.kaot.search``) and the
        best is taken if it has a higher peak and its PSR reaches the threshold; 0 switches
        it off; 0..50. Measured: 7 with ``scale_step=1.02`` gave the best dev figures
        (0.874 / 0.608) but jumped to another person in a simulated occlusion, so it is off.
        Default 0 (off, as the paper).
    redetect_radius : float
        Ring radius relative to the search window side in image px; 0.1..2. Default 0.5.
    update_min_confidence : float
        Our addition (a sample-weighting scheme in its simplest form): frames whose
        confidence is below this are not learned (model, filter, keyfilter and scale filter
        are kept), so an occluder or the background after a loss does not enter the model;
        0..1, 0 = learn every frame (the paper). Not applied with ``context_spread``.
        Default 0 (measured: 0.3 and 0.5 were no better than 0).
    update_resume_confidence : float
        Our addition, hysteresis for ``update_min_confidence``: once a frame falls below
        ``update_min_confidence`` learning stays frozen (learning rate 0: model, filter,
        keyfilter and scale filter kept) until a frame's confidence reaches this value, so
        the weakly matching frames of an occlusion (confidence between the two thresholds)
        cannot pull the filter onto the occluder one small step at a time; 0..1, 0 = no
        hysteresis (resume as soon as a frame reaches ``update_min_confidence``); values
        below ``update_min_confidence`` act as it. While frozen the reported confidence is
        re-based on this threshold: its odds c/(1−c) are divided by the odds of this value, so
        a frame at this value reports 0.5 (a loss lowers the prior that the best peak is the
        target; a weak background match must not read as tracked), and the 8 ring windows
        of ``redetect_psr`` are searched too, accepting only a peak that reaches this value.
        Default 0. The follow application uses 0.5 / 0.8 (measured: the closed-loop occlusion
        scenario is fixed, dev set 0.878 / 0.575 → 0.831 / 0.550; 0.3 / 0.8 costs only
        0.869 / 0.572 but never triggers in that scenario; ``docs/tracker_accuracy.md``).
    scale_filter : bool
        Our addition: estimate the scale with a separate 1-D scale filter
        (``tracker.kaot.scale_filter``, the DSST idea) after the translation step, on top of
        the ``n_scales`` search. Default False (as the paper; measured: 0.878 → 0.844 precision).
    scale_filter_scales : int
        Scales of the scale filter's pyramid; odd, 3..65. Default 17.
    scale_filter_step : float
        Ratio between neighbouring pyramid scales; 1.001..1.2. Default 1.02 (DSST).
    scale_filter_learning_rate : float
        Update rate of the scale filter; 0..1. Default 0.025 (DSST).
    """

    features: tuple[str, ...] = ("gray", "fhog", "cn")
    cell_px: int = 4
    search_area_scale: float = 4.5
    min_sample_area_px2: float = 200.0**2
    max_sample_area_px2: float = 250.0**2
    size_rule: str = "kaot"
    filter_max_area_cells: float = 2500.0
    integer_positions: bool = False
    output_sigma_factor: float = 1.0 / 16.0
    learning_rate: float = 0.013
    admm_iterations: int = 2
    admm_mu0: float = 1.0
    admm_beta: float = 20.0
    admm_mu_max: float = 10000.0
    admm_lambda: float = 0.01
    gamma: float = 20.0
    kappa: float | None = None
    keyfilter_period_frames: int = 8
    context: bool = True
    context_period_frames: int = 16
    context_spread: bool = False
    context_base_score: float = 0.28
    context_offset_factor: float = 1.0
    context_solver: str = "exact"
    resize_interpolation: str = "auto"
    feature_threads: int = 1
    train_in_background: bool = False
    search_in_background: bool = False
    n_scales: int = 5
    scale_step: float = 1.01
    newton_iterations: int = 5
    confidence_psr_mid: float = 6.3
    confidence_psr_width: float = 1.5
    psr_exclude_cells: int = 5
    motion_prior_gain: float = 0.0
    motion_smoothing: float = 0.5
    redetect_psr: float = 0.0
    redetect_radius: float = 0.5
    update_min_confidence: float = 0.0
    update_resume_confidence: float = 0.0
    scale_filter: bool = False
    scale_filter_scales: int = 17
    scale_filter_step: float = 1.02
    scale_filter_learning_rate: float = 0.025

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", tuple(self.features))
        if not self.features:
            raise BadParamError("features must name at least one kind")
        for kind in self.features:
            if kind not in FEATURE_KINDS:
                raise BadParamError(f"unknown feature kind {kind!r}; known: {FEATURE_KINDS}")
        if len(set(self.features)) != len(self.features):
            raise BadParamError(f"features lists a kind twice: {self.features}")
        _check_int(self, "cell_px", 2, 8)
        if self.cell_px % 2:
            raise BadParamError(f"cell_px must be even, got {self.cell_px}")
        _check_range(self, "search_area_scale", 1.5, 8.0)
        _check_range(self, "min_sample_area_px2", 16.0**2, 1000.0**2)
        _check_range(self, "max_sample_area_px2", self.min_sample_area_px2, 1000.0**2)
        if self.size_rule not in ("kaot", "bacf_iccv17"):
            raise BadParamError(f"size_rule must be 'kaot' or 'bacf_iccv17', got {self.size_rule!r}")
        _check_range(self, "filter_max_area_cells", 100.0, 1e5)
        if not isinstance(self.integer_positions, bool):
            raise BadParamError(f"integer_positions must be True or False, got {self.integer_positions!r}")
        _check_range(self, "output_sigma_factor", 0.01, 0.5)
        _check_range(self, "learning_rate", 0.0, 1.0)
        _check_int(self, "admm_iterations", 1, 1000)
        _check_range(self, "admm_mu0", 1e-6, 1e6)
        _check_range(self, "admm_beta", 1.0, 1e3)
        _check_range(self, "admm_mu_max", self.admm_mu0, 1e9)
        _check_range(self, "admm_lambda", 0.0, 1e6)
        _check_range(self, "gamma", 0.0, 1e9)
        if self.kappa is not None:
            k = float(self.kappa)
            if not (0.0 <= k < 1.0):
                raise BadParamError(f"kappa must lie in [0, 1), got {self.kappa!r}")
        _check_int(self, "keyfilter_period_frames", 1, 10**6)
        _check_int(self, "context_period_frames", 1, 10**6)
        if not isinstance(self.context_spread, bool):
            raise BadParamError(f"context_spread must be True or False, got {self.context_spread!r}")
        if not isinstance(self.context, bool):
            raise BadParamError(f"context must be True or False, got {self.context!r}")
        _check_range(self, "context_base_score", 0.0, 10.0)
        _check_range(self, "context_offset_factor", 1e-3, 10.0)
        if self.context_solver not in ("exact", "matlab_rank1"):
            raise BadParamError(
                f"context_solver must be 'exact' or 'matlab_rank1', got {self.context_solver!r}"
            )
        if self.resize_interpolation not in ("auto", "linear"):
            raise BadParamError(
                f"resize_interpolation must be 'auto' or 'linear', got {self.resize_interpolation!r}"
            )
        _check_int(self, "feature_threads", 1, 2)
        if not isinstance(self.train_in_background, bool):
            raise BadParamError(f"train_in_background must be True or False, got {self.train_in_background!r}")
        if not isinstance(self.search_in_background, bool):
            raise BadParamError(f"search_in_background must be True or False, got {self.search_in_background!r}")
        _check_int(self, "n_scales", 1, 15)
        if self.n_scales % 2 == 0:
            raise BadParamError(f"n_scales must be odd (centred on 1), got {self.n_scales}")
        _check_range(self, "scale_step", 1.0, 1.2)
        _check_int(self, "newton_iterations", 0, 100)
        _check_range(self, "confidence_psr_mid", -100.0, 100.0)
        _check_range(self, "confidence_psr_width", 1e-3, 100.0)
        _check_int(self, "psr_exclude_cells", 1, 50)
        _check_range(self, "motion_prior_gain", 0.0, 1.5)
        _check_range(self, "motion_smoothing", 1e-3, 1.0)
        _check_range(self, "redetect_psr", 0.0, 50.0)
        _check_range(self, "redetect_radius", 0.1, 2.0)
        _check_range(self, "update_min_confidence", 0.0, 1.0)
        _check_range(self, "update_resume_confidence", 0.0, 1.0)
        if not isinstance(self.scale_filter, bool):
            raise BadParamError(f"scale_filter must be True or False, got {self.scale_filter!r}")
        _check_int(self, "scale_filter_scales", 3, 65)
        if self.scale_filter_scales % 2 == 0:
            raise BadParamError(f"scale_filter_scales must be odd, got {self.scale_filter_scales}")
        _check_range(self, "scale_filter_step", 1.001, 1.2)
        _check_range(self, "scale_filter_learning_rate", 0.0, 1.0)

    # ----------------------------------------------------------------------------- presets
    @classmethod
    def paper(cls) -> KaotParams:
        """``kaot_hc``: KAOT as run by the authors, hand-crafted features only (§7.2)."""
        return cls()

    @classmethod
    def measured(cls) -> KaotParams:
        """``kaot``, the default: KAOT with the settings chosen by measurement.

        Every value that differs from :meth:`paper` was chosen on the ten development
        sequences (precision at 20 px / success AUC, OTB protocol, ``scripts/dev_eval.py``)
        and checked on simulator sequences it was never tuned on; the figures are in
        ``docs/tracker_accuracy.md`` and in each field's documentation above.
        """
        return cls(**_MEASURED)

    @classmethod
    def bacf(cls) -> KaotParams:
        """``bacf_in_kaot``: γ = 0 and no context, on KAOT's features and sizes (§7.2).

        It runs the same code as :meth:`paper`; with γ = 0 and context off the keyfilter and
        context terms are inert, so this is BACF's objective ([P] eq. 1).
        """
        return cls(gamma=0.0, kappa=None, context=False)

    @classmethod
    def bacf_iccv17(cls) -> KaotParams:
        """``bacf_iccv17``: the original BACF configuration (§7.2, [B]'s demo parameters).

        FHOG only, square window of 5× the target side with its area capped at 50² cells,
        β = 10, 50 Newton iterations, integer positions; γ = 0 and no context. Deviation: the
        cell-size reduction for small boxes is restricted to even cells (FHOG), see
        ``size_rule``.
        """
        return cls(
            features=("fhog",),
            search_area_scale=5.0,
            size_rule="bacf_iccv17",
            integer_positions=True,
            admm_beta=10.0,
            newton_iterations=50,
            gamma=0.0,
            kappa=None,
            context=False,
        )

    # ----------------------------------------------------------------------------- helpers
    def with_overrides(self, **overrides) -> KaotParams:
        """A copy with ``overrides`` applied.

        Raises
        ------
        UnknownParamError
            If an override names no field (the message names it and lists the fields).
        BadParamError
            If a value is out of range, or both ``gamma`` and ``kappa`` are given.
        """
        names = {f.name for f in dataclasses.fields(self)}
        for key in overrides:
            if key not in names:
                raise UnknownParamError(
                    f"unknown KAOT parameter {key!r}; known parameters: {', '.join(sorted(names))}"
                )
        if "gamma" in overrides and overrides.get("kappa") is not None:
            raise BadParamError("give the keyfilter weight as gamma or as kappa, not both")
        if "gamma" in overrides:
            overrides.setdefault("kappa", None)
        return dataclasses.replace(self, **overrides)

    def resolved_gamma(self, n_cells: int) -> float:
        """The keyfilter weight γ used for a grid of ``n_cells`` = N cells.

        γ = κN/(1−κ) when ``kappa`` is set (§7.3), else ``gamma``.
        """
        if self.kappa is None:
            return float(self.gamma)
        k = float(self.kappa)
        return k * float(n_cells) / (1.0 - k)


#: The fields of :meth:`KaotParams.measured` that differ from the paper (see the docstrings).
_MEASURED: dict = {
    "features": ("fhog",),
    "search_area_scale": 5.0,
    "size_rule": "bacf_iccv17",
    "admm_beta": 10.0,
    "newton_iterations": 50,
    "resize_interpolation": "linear",
}


def _check_range(p: KaotParams, name: str, lo: float, hi: float) -> None:
    v = getattr(p, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadParamError(f"{name} must be a finite number, got {v!r}")
    if not (lo <= v <= hi):
        raise BadParamError(f"{name} must lie in [{lo:g}, {hi:g}], got {v!r}")


def _check_int(p: KaotParams, name: str, lo: int, hi: int) -> None:
    v = getattr(p, name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise BadParamError(f"{name} must be an integer, got {v!r}")
    if not (lo <= v <= hi):
        raise BadParamError(f"{name} must lie in [{lo}, {hi}], got {v!r}")
