"""The KAOT tracker: a thin stateful class around the pure functions (kaot-spec.md §1, §10)."""

from __future__ import annotations

import concurrent.futures
import logging
import math
import weakref
from collections.abc import Callable, Sequence

import numpy as np

from tracker.base import (
    BadFrameError,
    Box,
    TrackerError,
    TrackResult,
    check_frame,
    check_init_box,
)
from tracker.kaot.admm import admm_train, rfft2
from tracker.kaot.detection import Detection, detect, peak_to_sidelobe
from tracker.kaot.geometry import (
    Geometry,
    context_centres,
    context_scores,
    gaussian_label,
    hann_window,
    is_context_frame,
    is_keyfilter_frame,
    round_half_up,
    scale_factors,
    scale_limits,
    setup_geometry,
)
from tracker.kaot.params import KaotParams
from tracker.kaot.sampling import extract_patches
from tracker.kaot.scale_filter import ScaleFilter
from tracker.kaot.search import predicted_centre, ring_offsets, smoothed_velocity

__all__ = ["KaotTracker", "FeatureFn", "NotInitialisedError", "FeatureError"]

log = logging.getLogger(__name__)

#: ``fn(patches, kinds, cell) -> (n, D, F, F) float32``; patches are (n, S, S, 3) uint8 BGR
#: or (n, S, S) uint8 gray. It must return a new array (the tracker windows it in place).
#: The default is :func:`tracker.features.extract`.
FeatureFn = Callable[[np.ndarray, Sequence[str], int], np.ndarray]


class NotInitialisedError(TrackerError):
    """``update`` was called before ``init``."""


class FeatureError(TrackerError):
    """The feature extractor returned something the tracker cannot use, or is missing."""


def _default_features() -> FeatureFn:
    try:
        from tracker.features import extract
    except ModuleNotFoundError as exc:  # pragma: no cover - depends on the checkout
        if exc.name not in ("tracker.features",):
            raise
        raise FeatureError(
            "tracker.features is not available; pass feature_fn= to KaotTracker"
        ) from exc
    return extract


def _is_gray(frame: np.ndarray) -> bool:
    """Colour decision of §2.2.12: one channel, or channels 0 and 1 identical."""
    return frame.ndim == 2 or bool(np.array_equal(frame[:, :, 0], frame[:, :, 1]))


class KaotTracker:
    """Keyfilter-Aware Object Tracker (Li et al., ICRA 2020) on hand-crafted features.

    Parameters
    ----------
    params : KaotParams, optional
        Defaults to :meth:`KaotParams.paper` (``kaot_hc``); :meth:`KaotParams.bacf` gives BACF.
    feature_fn : FeatureFn, optional
        Feature extractor; defaults to ``tracker.features.extract``.

    Notes
    -----
    ``update`` returns the box at ``base_sz·csf`` around the new position (§6.10), a
    confidence in 0..1 (logistic map of the chosen response's peak-to-sidelobe ratio) and the
    raw refined peak value as ``score``.
    """

    #: Reuse the detection sample for training when it is the same patch (exact; tests
    #: switch it off to check that).
    _reuse_detection_sample = True

    def __init__(self, params: KaotParams | None = None, feature_fn: FeatureFn | None = None):
        self.params = params if params is not None else KaotParams.paper()
        self._feature_fn = feature_fn
        self._initialised = False
        self._training: concurrent.futures.Future | None = None  # train_in_background's update
        self._searching: concurrent.futures.Future | None = None  # search_in_background's ring
        self._pools: dict[str, concurrent.futures.ThreadPoolExecutor] = {}  # helper threads by role

    # ------------------------------------------------------------------ public interface
    def init(self, frame: np.ndarray, box: Box | Sequence[float]) -> None:
        """Set up the geometry on ``frame`` around ``box`` and train on it (frame k = 1).

        Raises
        ------
        BadFrameError, BadBoxError
            For frames or boxes the tracker cannot use (see ``tracker.base``).
        """
        self._finish_training()
        self._finish_search()  # a ring search of the old target is dropped
        frame = check_frame(frame)
        b = check_init_box(box, frame.shape)
        p = self.params
        if self._feature_fn is None:
            self._feature_fn = _default_features()
        self._frame_shape = frame.shape[:2]
        self._colour_input = frame.ndim == 3
        self._gray = _is_gray(frame)
        kinds = tuple(k for k in p.features if not (self._gray and k == "cn"))
        if not kinds:
            raise FeatureError(
                f"features {p.features} leave no channel for a grayscale sequence (CN needs colour)"
            )
        self._kinds = kinds
        self._area = p.resize_interpolation == "auto"
        geom = setup_geometry(
            b.as_tuple(),
            cell=p.cell_px,
            search_area_scale=p.search_area_scale,
            min_area_px2=p.min_sample_area_px2,
            max_area_px2=p.max_sample_area_px2,
            output_sigma_factor=p.output_sigma_factor,
            size_rule=p.size_rule,
            filter_max_area_cells=p.filter_max_area_cells,
        )
        self._geom: Geometry = geom
        f = geom.grid
        self._window = hann_window(f).astype(np.float32)
        self._label_f = rfft2(gaussian_label(f, geom.sigma_cells)).real.astype(np.float32)
        self._scales = scale_factors(p.n_scales, p.scale_step)
        self._csf_min, self._csf_max = scale_limits(
            geom.window_px, geom.base_sz, self._frame_shape, p.scale_step
        )
        self._gamma = p.resolved_gamma(geom.n_cells)
        self._context_weights = context_scores(b.w, b.h, p.context_base_score)
        self._pos = np.array(geom.pos, dtype=np.float64)
        self._csf = float(geom.csf)
        self._k = 1
        self._last_psr = float("nan")
        self._model_f: np.ndarray | None = None
        self._g_f: np.ndarray | None = None
        self._keyfilter: np.ndarray | None = None
        self._context_store: dict[int, np.ndarray] = {}
        self._velocity = np.zeros(2)
        self._frozen = False  # learning suspended (update_min/resume_confidence hysteresis)
        self._scale_filter: ScaleFilter | None = None
        if p.scale_filter:
            self._scale_filter = ScaleFilter(
                self._feature_fn, kinds, p.scale_filter_scales, p.scale_filter_step,
                cell=geom.cell, learning_rate=p.scale_filter_learning_rate,
            )
        self._initialised = True
        img = self._prepare(frame)
        if p.train_in_background:
            # the first model too (a re-selection's ≈ 15-50 ms): the next update waits for it
            self._training = self._helper("train").submit(self._learn, img, None)
        else:
            self._learn(img, None)
        log.debug(
            "KAOT init: box %s, S=%d F=%d m=%s csf=%.4f gray=%s gamma=%.3g",
            b, geom.window_px, f, geom.support, self._csf, self._gray, self._gamma,
        )

    def update(self, frame: np.ndarray) -> TrackResult:
        """Detect the target in ``frame``, then train on it (§1).

        Raises
        ------
        NotInitialisedError
            Before :meth:`init`.
        BadFrameError
            If the frame is not an image or its size (or colour/gray kind) changed.
        """
        if not self._initialised:
            raise NotInitialisedError("call init(frame, box) before update(frame)")
        self._finish_training()
        found = self._finish_search()
        frame = check_frame(frame, self._frame_shape)
        img = self._prepare(frame)
        p, geom = self.params, self._geom
        self._k += 1
        if found is not None:
            # the ring search of the previous frame (search_in_background) found a peak:
            # this frame's search is centred there (a jump, not motion: nothing is learned)
            self._pos = found
        prev_pos = self._pos.copy()
        q = round_half_up(predicted_centre(self._pos, self._velocity, p.motion_prior_gain))
        q = q.astype(np.float64)
        sides = round_half_up(geom.window_px * self._csf * self._scales)
        centres = np.repeat(q[None], len(self._scales), axis=0)
        z_f = self._spectra(extract_patches(img, centres, sides, geom.window_px, self._area))
        det = detect(self._g_f, z_f, geom.grid, p.newton_iterations)
        psr = peak_to_sidelobe(det.response, p.psr_exclude_cells)
        sf = float(self._scales[det.scale_index])
        searching = self._frozen and p.update_resume_confidence > p.update_min_confidence
        if searching:
            # After a loss the target may come back anywhere near where it was last seen:
            # also look on the ring of windows, and accept only a peak that ends the freeze.
            need = p.confidence_psr_mid + p.confidence_psr_width * _logit(p.update_resume_confidence)
        else:
            need = p.redetect_psr
        if need > 0.0 and psr < need and (searching or p.redetect_psr > 0.0) and math.isfinite(det.value):
            side = int(sides[det.scale_index])
            if searching and p.search_in_background:
                # the ring is looked at on the helper thread; a find centres the next frame
                self._searching = self._helper("search").submit(
                    self._ring_find, img, q, side, det, psr, need, (geom.cell, self._csf, sf))
            else:
                q_new, det, psr = self._redetect(img, q, side, det, psr, need)
                if not np.array_equal(q_new, q):
                    z_f, q = None, q_new  # the detection samples are no longer at q
        shift = np.array(det.shift_cells, dtype=np.float64)
        if math.isfinite(det.value) and np.all(np.isfinite(shift)):
            self._pos = q + self._step(shift, (geom.cell, self._csf, sf))
            self._csf = min(max(self._csf * sf, self._csf_min), self._csf_max)
            if self._scale_filter is not None:
                rel = self._scale_filter.estimate(img, self._pos, self._target_side_px())
                self._csf = min(max(self._csf * rel, self._csf_min), self._csf_max)
            self._last_psr = psr
            confidence = _logistic((psr - p.confidence_psr_mid) / p.confidence_psr_width)
            frozen = self._learning_frozen(confidence)
            if frozen and p.update_resume_confidence > p.update_min_confidence:
                # Searching after a loss: a weak match on the background must not read as
                # tracked (measured: holding the box here instead cost 0.83 -> 0.76 on the
                # dev set, fast targets are lost, and was no better in the simulator).
                confidence = _lost_confidence(confidence, p.update_resume_confidence)
            # Learn the motion only from confident frames; otherwise let it fade (a lost
            # target's last motion must not carry the window away).
            moved = self._pos - prev_pos if confidence >= 0.5 else np.zeros(2)
            self._velocity = smoothed_velocity(self._velocity, moved, p.motion_smoothing)
        else:  # only with a faulty feature extractor (NaN/inf features): keep the state
            log.warning("KAOT: non-finite response on frame %d; position kept", self._k)
            self._last_psr = 0.0
            return TrackResult(self.box, 0.0, 0.0)
        # The training sample is the detection sample of the same (centre, side) when the
        # rounded position did not move: reuse its spectrum (identical patch, exact shortcut).
        reuse = None
        if self._reuse_detection_sample and z_f is not None and np.array_equal(
            round_half_up(self._pos), q.astype(np.int64)
        ):
            side = round_half_up(geom.window_px * self._csf)
            same = np.flatnonzero(sides == side)
            if same.size:
                reuse = z_f[same[0]]
        result = TrackResult(self.box, float(confidence), float(det.value))
        if frozen:
            # Unreliable frame (occlusion, loss): keep the model instead of learning the
            # occluder. With context_spread the schedule needs every frame's training.
            return result
        if p.train_in_background:
            # the box is final (training changes the model, not the position or the scale)
            self._training = self._helper("train").submit(self._learn, img, reuse)
        else:
            self._learn(img, reuse)
        return result

    def _learn(self, img: np.ndarray, reuse: np.ndarray | None) -> None:
        """The model update at the end of a tracked frame."""
        self._train(img, reuse)
        if self._scale_filter is not None:
            self._scale_filter.train(img, self._pos, self._target_side_px())

    def _step(self, shift_cells: np.ndarray, scale) -> np.ndarray:
        """The translation (px) of a peak ``shift_cells`` away; ``scale`` = (cell px, the
        window's scale factor, the chosen scale's), multiplied in this order."""
        cell, csf, sf = scale
        step = shift_cells * cell * csf * sf
        if self.params.integer_positions:  # BACF: whole-pixel translation, MATLAB rounding
            step = np.sign(step) * np.floor(np.abs(step) + 0.5)
        return step

    def _ring_find(self, img, q, side, det, psr, need, scale) -> np.ndarray | None:
        """``search_in_background``'s job: where the ring's peak puts the target (px), when
        :meth:`_redetect` would take it, else None. Runs while learning is frozen, so the
        filter it reads does not change meanwhile."""
        ring_q, found, _ = self._redetect(img, q, side, det, psr, need)
        if found is det:
            return None
        shift = np.array(found.shift_cells, dtype=np.float64)
        if not np.all(np.isfinite(shift)):
            return None
        return ring_q + self._step(shift, scale)

    def _finish_search(self) -> np.ndarray | None:
        """Wait for the ring search left to the helper thread (``search_in_background``):
        the position it found, or None; its error, if any, is raised here."""
        pending = self._searching
        if pending is None:
            return None
        self._searching = None
        return pending.result()

    def _finish_training(self) -> None:
        """Wait for a frame's model update left to the helper thread (``train_in_background``);
        its error, if any, is raised here."""
        pending = self._training
        if pending is not None:
            self._training = None
            pending.result()

    # ------------------------------------------------------------------ read-only state
    @property
    def box(self) -> Box:
        """Current estimate: ``base_sz·csf`` centred on ``pos`` (§6.10)."""
        h = self._geom.base_sz[0] * self._csf
        w = self._geom.base_sz[1] * self._csf
        if self.params.integer_positions:  # BACF's convention: pos − ⌊size/2⌋, floored size
            h, w = float(math.floor(h)), float(math.floor(w))
            return Box(
                float(self._pos[1]) - math.floor(w / 2.0), float(self._pos[0]) - math.floor(h / 2.0), w, h
            )
        return Box.from_center(float(self._pos[1]), float(self._pos[0]), w, h)

    @property
    def learning_frozen(self) -> bool:
        """True while the model update is suspended (``update_min_confidence`` with the
        ``update_resume_confidence`` hysteresis); the last frame was not learned."""
        return self._frozen

    @property
    def frame_index(self) -> int:
        """Frame counter k (1 on the init frame)."""
        return self._k

    @property
    def last_psr(self) -> float:
        """Peak-to-sidelobe ratio of the last chosen response (the confidence's input)."""
        return self._last_psr

    @property
    def geometry(self) -> Geometry:
        return self._geom

    @property
    def gamma(self) -> float:
        """The keyfilter weight γ in use (resolved from κ when ``kappa`` is set)."""
        return self._gamma

    @property
    def feature_kinds(self) -> tuple[str, ...]:
        """The feature kinds in use (CN dropped for grayscale sequences)."""
        return self._kinds

    @property
    def filter_spectrum(self) -> np.ndarray:
        """The detection filter ĝ, (D, F, F//2+1) complex64 (a copy)."""
        self._finish_training()
        return self._g_f.copy()

    def state_nbytes(self) -> int:
        """Bytes held by the per-sequence arrays (model, filter, keyfilter, label, window and
        context samples gathered ahead with ``context_spread``)."""
        self._finish_training()
        arrays = [self._model_f, self._g_f, self._keyfilter, self._window, self._label_f]
        arrays += list(self._context_store.values())
        return int(sum(a.nbytes for a in arrays if a is not None))

    # ------------------------------------------------------------------ internals
    def _target_side_px(self) -> float:
        """√(w·h) of the current box, image px (the scale filter's sample side)."""
        return math.sqrt(self._geom.base_sz[0] * self._geom.base_sz[1]) * self._csf

    def _learning_frozen(self, confidence: float) -> bool:
        """Whether this frame is not learned: confidence below ``update_min_confidence``
        freezes learning; it resumes on a frame reaching ``max(update_min_confidence,
        update_resume_confidence)`` (hysteresis)."""
        p = self.params
        if p.context_spread or p.update_min_confidence <= 0.0:
            return False
        if confidence < p.update_min_confidence:
            self._frozen = True
        elif confidence >= max(p.update_min_confidence, p.update_resume_confidence):
            self._frozen = False
        return self._frozen

    def _redetect(self, img, q, side, det, psr, need):
        """Run the filter on 8 windows around ``q`` at the chosen side (``tracker.kaot.search``).

        Returns the (centre, detection, PSR) to use: a ring window's when its refined peak
        beats the original's and its PSR reaches ``need`` (a confident detection
        where the centre window had none), else the original.
        """
        p, geom = self.params, self._geom
        ring = q[None] + ring_offsets(p.redetect_radius * side)
        ring = round_half_up(ring).astype(np.float64)
        z_f = self._spectra(extract_patches(img, ring, np.full(8, side), geom.window_px, self._area))
        alt = detect(self._g_f, z_f, geom.grid, p.newton_iterations)
        alt_psr = peak_to_sidelobe(alt.response, p.psr_exclude_cells)
        if math.isfinite(alt.value) and alt.value > det.value and alt_psr >= need:
            log.debug("KAOT frame %d: re-detected at %s (PSR %.2f -> %.2f)", self._k,
                      ring[alt.scale_index], psr, alt_psr)
            found = Detection(det.scale_index, alt.shift_cells, alt.value, alt.response)
            return ring[alt.scale_index], found, alt_psr
        return q, det, psr

    def _prepare(self, frame: np.ndarray) -> np.ndarray:
        """The image the features see: the frame, or its channel 0 for gray sequences."""
        if self._gray:
            return frame if frame.ndim == 2 else np.ascontiguousarray(frame[:, :, 0])
        if frame.ndim != 3:
            raise BadFrameError(
                "frame is gray (H×W) but the tracker was initialised on a colour frame; "
                "re-initialise the tracker"
            )
        return frame

    def _spectra(self, patches: np.ndarray) -> np.ndarray:
        """Windowed feature spectra of a patch stack: (n, D, F, F//2+1) complex64 (§3.5).

        With ``feature_threads`` 2 the stack's second half is computed on a helper thread
        meanwhile (each patch's features and each map's FFT do not depend on the others: the
        same numbers)."""
        n = patches.shape[0]
        if self.params.feature_threads < 2 or n < 2:
            return self._spectra_of(patches)
        half = (n + 1) // 2
        second = self._helper("features").submit(self._spectra_of, patches[half:])
        try:
            first = self._spectra_of(patches[:half])
        finally:
            rest = second.result()
        return np.concatenate((first, rest))

    def _helper(self, role: str) -> concurrent.futures.ThreadPoolExecutor:
        """The helper thread for ``role`` ("features": ``feature_threads``, "train":
        ``train_in_background``; separate, so that a training on its helper can still hand half
        of its samples to the other). Made on first use; it ends with the tracker."""
        pool = self._pools.get(role)
        if pool is None:
            pool = self._pools[role] = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix=f"kaot-{role}")
            weakref.finalize(self, pool.shutdown, wait=False)
        return pool

    def _spectra_of(self, patches: np.ndarray) -> np.ndarray:
        f = self._geom.grid
        feats = self._feature_fn(patches, self._kinds, self._geom.cell)
        if (
            not isinstance(feats, np.ndarray)
            or feats.ndim != 4
            or feats.shape[0] != patches.shape[0]
            or feats.shape[2:] != (f, f)
        ):
            shape = getattr(feats, "shape", None)
            raise FeatureError(
                f"feature extractor returned shape {shape}, expected ({patches.shape[0]}, D, {f}, {f})"
            )
        if feats.dtype == np.float32 and feats.flags.writeable:
            feats *= self._window  # FeatureFn returns a new array the tracker owns
        else:
            feats = feats.astype(np.float32) * self._window
        return rfft2(feats)

    def _train(self, img: np.ndarray, target_f: np.ndarray | None = None) -> None:
        """TRAIN(k) of §1: sample, model update, context, ADMM, keyfilter.

        ``target_f`` is the target sample's spectrum when it is already known (the detection
        sample taken at the same centre and side); otherwise it is extracted here.
        """
        p, geom = self.params, self._geom
        k = self._k
        q = round_half_up(self._pos).astype(np.float64)
        side = round_half_up(geom.window_px * self._csf)
        with_context = p.context and is_context_frame(k, p.context_period_frames)
        slots = self._context_slots(k, with_context)
        centres = [] if target_f is not None else [q[None]]
        if slots:
            target_sz = (geom.base_sz[0] * self._csf, geom.base_sz[1] * self._csf)
            all_centres = context_centres(self._pos, target_sz, p.context_offset_factor)
            centres.append(all_centres[slots])
        if centres:
            centres = np.concatenate(centres, axis=0)
            x_f = self._spectra(extract_patches(img, centres, side, geom.window_px, self._area))
        else:
            x_f = np.empty((0,) + target_f.shape, dtype=target_f.dtype)
        if target_f is None:
            target_f, new_context = x_f[0], x_f[1:]
        else:
            new_context = x_f
        context_f = None
        if with_context:
            fresh = dict(zip(slots, new_context, strict=True))
            context_f = np.stack([fresh[j] if j in fresh else self._context_store[j] for j in range(8)])
            self._context_store = {}
        else:
            for j, spec in zip(slots, new_context, strict=True):
                self._context_store[j] = spec.copy()
        if not (np.isfinite(target_f.sum()) and np.isfinite(new_context.sum())):
            if self._model_f is None:
                raise FeatureError("the feature extractor returned non-finite values on the first frame")
            log.warning("KAOT: non-finite features on frame %d; not trained on it", k)
            return
        if self._model_f is None:
            self._model_f = target_f.copy()
        else:
            eta = np.float32(p.learning_rate)
            self._model_f = (np.float32(1.0) - eta) * self._model_f + eta * target_f
        keyframe = is_keyfilter_frame(k, p.keyfilter_period_frames)
        result = admm_train(
            self._model_f,
            self._label_f,
            geom.grid,
            geom.support_rows,
            geom.support_cols,
            lam=p.admm_lambda,
            gamma=self._gamma,
            keyfilter_block=self._keyfilter,
            mu0=p.admm_mu0,
            beta=p.admm_beta,
            mu_max=p.admm_mu_max,
            iterations=p.admm_iterations,
            context_f=context_f,
            context_weights=self._context_weights if with_context else None,
            solver=p.context_solver,
            want_h=keyframe,
        )
        self._g_f = result.g_f
        if keyframe:
            self._keyfilter = result.h_block.copy()


    def _context_slots(self, k: int, with_context: bool) -> list[int]:
        """Which of the 8 context samples (§5.3) to extract on frame k.

        All 8 on a context frame, unless ``context_spread`` already gathered some of them on
        the frames before it; with ``context_spread``, frame K − 8 + j of the run up to the
        next context frame K extracts sample j.
        """
        p = self.params
        if not p.context:
            return []
        if with_context:
            if p.context_spread and k > 1:
                return [j for j in range(8) if j not in self._context_store]
            return list(range(8))
        if not p.context_spread:
            return []
        period = p.context_period_frames
        next_context = (k // period + 1) * period
        j = k - (next_context - 8)
        return [j] if 0 <= j < 8 else []


def _lost_confidence(c: float, resume: float) -> float:
    """The confidence reported while learning is frozen after a loss: the odds c/(1−c) of
    the calibrated map divided by the odds of ``resume``, so that a frame reaching ``resume``
    (which ends the freeze) reports 0.5.

    The PSR calibration was fitted on frames of running tracks; after a loss the prior odds
    that the best peak is the target are lower, and a weak match on the background (≈ 0.6
    in the simulated tree-avenue occlusion) must not count as tracked.
    """
    return _logistic(_logit(c) - _logit(resume))


def _logit(c: float) -> float:
    c = min(max(c, 1e-12), 1.0 - 1e-12)
    return math.log(c / (1.0 - c))


def _logistic(t: float) -> float:
    if t >= 0:
        return 1.0 / (1.0 + math.exp(-t))
    e = math.exp(t)
    return e / (1.0 + e)
