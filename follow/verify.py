"""Appearance verification: is the tracked box still the selected person?

A correlation-filter tracker scores how well a box matches *its own filter*; after the person
has gone (painted over, walked behind a wall, left the picture) the filter can settle on a
patch of grass near the prediction and report it with high confidence. Follow-me tools keep a
second, independent opinion on the target's identity: a compact colour model of the person
against their surroundings, learned only while the track is trustworthy. This module is that
model and the decision built on it; :class:`follow.app.FollowApp` consults it each frame.

Colour model
------------
Pixels are binned in HSV (Pérez et al. 2002, "Color-based probabilistic tracking"): a pixel
with a reliable hue (saturation ≥ ``min_saturation`` and value ≥ ``min_value``) goes to one of
``hue_bins × saturation_bins`` bins, any other to one of ``value_bins`` brightness bins. Hue is
shifted by half a bin so that red (hue 0 = 180) falls inside one bin. Hue and saturation do not
change when the exposure scales all channels, so the chromatic bins survive lighting changes.

Two normalised histograms are learned (exponential averages of per-frame histograms):

* ``F`` — the box interior, each pixel weighted by an Epanechnikov kernel
  ``1 - (dx/(w/2))² - (dy/(h/2))²`` so that the person in the middle counts more than the ground
  in the corners (Comaniciu, Ramesh & Meer 2003);
* ``B`` — a ring around the box (``ring_gap_frac`` … ``ring_gap_frac + ring_frac`` box sizes out).

From them, the probability that a pixel of colour bin ``k`` belongs to the person (equal
priors; Possegger, Mauthner & Bischof 2015, "In defense of color-based model-free tracking"):

    P_k = F_k / (F_k + B_k)            (0 where neither has seen the colour)

Score
-----
For a candidate box with kernel-weighted interior histogram ``Q``, the mean person probability
of its pixels is ``s(Q) = Σ_k Q_k P_k``. The score puts it on the scale of the models::

    score = (s(Q) - s(B)) / (s(F) - s(B))

0: the box looks like the person's surroundings, 1: like the person when learned. The contrast
``s(F) - s(B)`` says how well the colours separate the two; below ``min_contrast`` the check
abstains (a person dressed like the ground is left to the tracker).

The score alone says "has the person's colours, not the ground's"; someone in a blue shirt
scores high against a person in a red top and blue jeans. The *similarity* compares how the
person-like colours are distributed: the Bhattacharyya coefficient of the person-weighted
histograms ``q'_k ∝ Q_k P_k`` and ``f'_k ∝ F_k P_k``::

    similarity = Σ_k sqrt(q'_k f'_k)        (1: the same mix of colours, 0: none in common)

Decision (:class:`AppearanceVerifier`)
--------------------------------------
* *following* (CONFIRM, ENGAGE, FOLLOW): the box is accepted unless its score has stayed below
  ``mismatch_score`` for ``mismatch_frames`` frames in a row; confident (≥
  ``learn_min_confidence``), matching (≥ ``learn_min_score``) frames update the models.
  A milder sign is *doubt*: the box has not passed the match rule (``match_score`` and
  ``match_similarity``) for ``doubt_frames`` frames in a row — a tracker that slid onto a post
  the colour of the person's trousers scores 0.5–0.65 with a colour mix of 0.66–0.68 for
  seconds, never low enough for a mismatch. In doubt the application looks for the person
  near the predicted position (``redetect``); after ``doubt_reject_frames`` the box counts as
  "tracker unsure" (the application coasts, its estimate rolled back to before the doubt).
* *searching* (COAST, HOLD, REACQUIRE, LOST): a box is accepted only once it has been tracked
  (tracker confidence at the state machine's threshold) *and* matching (≥ ``match_score``)
  for ``match_frames`` frames in a row; nothing is learned.

The similarity a box must reach falls with its size (:meth:`AppearanceVerifier.similarity_threshold`):
a box smaller than the one the models were learned at has fewer pixels, more of them on the
silhouette's edge, and a pixel of misalignment matters more, so the right person's coefficient
drops (measured: ``benchmarks/bench_similarity_size.py``) by about
``match_similarity_size_slope · (1/√n − 1/√n₀)`` with ``n``, ``n₀`` the effective pixels of
the box and the learned box (:func:`effective_pixels`).

Re-detection (:meth:`AppearanceVerifier.search`)
-------------------------------------------------
While searching, a tracker that sits on the wrong thing (the tree the person walked behind)
never finds the person again by itself. A person-probability map of the frame (or of a
window of it) — ``P`` recomputed against the mean of the ring model and the frame's own
histogram ``G``, ``F_k / (F_k + (B_k + G_k)/2)``, so that a colour the ring never showed but
the frame is full of (a path, a roof) does not light up — is averaged over windows of the
box size the caller gives (a box filter; the application projects a person of the learned
height at the predicted position, :func:`follow.geometry.person_box` — the person's last box
size is wrong once the range has changed), for each of the ``scales`` asked for; its
``search_peaks`` highest separate peaks per scale are scored against the model. Among those
that pass the match rule (score and similarity) and the caller's ``accept`` test (the
application's: a whole upright person of the learned height, near the prediction), the one
with the best score inside minus score of its ring (a box too small leaves the person in the
ring, one too large takes grass inside; this ring touches the box, and near-ties go to the
expected size, ``search_size_prior``) is handed back so that the application can restart
the tracker on it. The state machine's checks (near the prediction, several good frames)
still decide whether it is taken as the target.

While following, the application also uses the search to notice a second person of the
target's colours near it (a look-alike, which colour cannot tell apart) and decides between
the two by their motion (:meth:`follow.app.FollowApp._identity_check`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from follow.config import VerifyParams

__all__ = [
    "FOLLOWING_MODES",
    "AppearanceModel",
    "AppearanceVerifier",
    "Verdict",
    "appearance_score",
    "colour_bins",
    "colour_similarity",
    "effective_pixels",
    "is_following_mode",
    "region_histograms",
]

#: The follow states (``follow.state.Mode`` values) in which the check runs its *following*
#: rule (learning, reject only on a sustained mismatch); every other state *searches*.
FOLLOWING_MODES = frozenset({"confirm", "engage", "follow"})


def is_following_mode(mode_value: str) -> bool:
    """Whether the state ``mode_value`` (a ``follow.state.Mode`` value) is a following one."""
    return mode_value in FOLLOWING_MODES


def _n_bins(p: VerifyParams) -> int:
    return p.hue_bins * p.saturation_bins + p.value_bins


def colour_bins(bgr: np.ndarray, params: VerifyParams) -> np.ndarray:
    """The colour bin of every pixel.

    Parameters
    ----------
    bgr : ndarray, uint8, (..., 3)
        Pixels in OpenCV's BGR order.
    params : VerifyParams

    Returns
    -------
    ndarray, int64, shape ``bgr.shape[:-1]``
        ``h · saturation_bins + s`` (0 ≤ h < hue_bins) for pixels with a reliable hue,
        ``hue_bins · saturation_bins + v`` (0 ≤ v < value_bins) for the others.
    """
    # one row of pixels: OpenCV converts it in one go (a column of single-pixel rows costs
    # ten times as much); the bins are looked up in tables of every (hue, saturation) and
    # value, made once per parameter set from the integer formulas (:func:`_bin_tables`):
    # the same bins, ≈ 3× faster
    px = np.ascontiguousarray(bgr, dtype=np.uint8).reshape(1, -1, 3)
    hsv = cv2.cvtColor(px, cv2.COLOR_BGR2HSV).reshape(-1, 3)  # hue 0..179, sat/val 0..255
    hs_bin, v_bin, v_ok = _bin_tables(params.hue_bins, params.saturation_bins, params.value_bins,
                                      params.min_saturation, params.min_value)
    hs = hs_bin.take((hsv[:, 0].astype(np.intp) << 8) | hsv[:, 1])  # -1: saturation too low
    val = hsv[:, 2]
    out = np.where(v_ok[val] & (hs >= 0), hs, v_bin[val])
    return out.reshape(bgr.shape[:-1])


@functools.lru_cache(maxsize=16)
def _bin_tables(nh: int, ns: int, nv: int, min_saturation: float,
                min_value: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`colour_bins`' tables: the chromatic bin of every (hue, saturation) pair at
    ``hue · 256 + saturation`` (−1 below the minimum saturation), the grey bin of every value,
    and whether a value is bright enough for a hue."""
    s_min = int(round(min_saturation * 255.0))
    v_min = int(round(min_value * 255.0))
    hue = np.arange(256, dtype=np.int64)[:, None]
    sat = np.arange(256, dtype=np.int64)[None, :]
    # Half a bin of hue shift centres a bin on red (hue 0 = 180).
    h_bin = ((2 * hue * nh + 180) // 360) % nh
    s_bin = np.minimum((sat - s_min).clip(0) * ns // max(256 - s_min, 1), ns - 1)
    hs_bin = np.where(sat >= s_min, h_bin * ns + s_bin, -1).ravel()
    val = np.arange(256, dtype=np.int64)
    v_bin = nh * ns + np.minimum(val * nv // 256, nv - 1)
    for t in (hs_bin, v_bin):
        t.flags.writeable = False
    v_ok = val >= v_min
    v_ok.flags.writeable = False
    return hs_bin, v_bin, v_ok


def _clip_span(lo: float, hi: float, size: int) -> tuple[int, int]:
    return max(int(math.floor(lo)), 0), min(int(math.ceil(hi)), size)


def region_histograms(frame: np.ndarray, box, params: VerifyParams,
                      with_ring: bool = True) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Kernel-weighted interior histogram and ring histogram of ``box`` in ``frame``.

    Parameters
    ----------
    frame : ndarray, uint8, (H, W, 3) BGR
    box : Box-like with ``x, y, w, h`` (px, 0-based)
    params : VerifyParams
    with_ring : bool
        Also compute the ring (surroundings) histogram.

    Returns
    -------
    (interior, ring) : ndarray (n_bins,) float64 summing to 1, or None
        None where the part inside the image has fewer than 16 pixels (or weight 0).
    """
    rows, cols = frame.shape[:2]
    x, y, w, h = float(box.x), float(box.y), float(box.w), float(box.h)
    n = _n_bins(params)
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w < 1.0 or h < 1.0:
        return None, None
    out_w = params.ring_gap_frac + params.ring_frac
    x0, x1 = _clip_span(x - out_w * w, x + w + out_w * w, cols)
    y0, y1 = _clip_span(y - out_w * h, y + h + out_w * h, rows)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None, None
    # Subsample big regions to about max_pixels (the same stride on both axes).
    area = (x1 - x0) * (y1 - y0)
    step = max(1, int(math.ceil(math.sqrt(area / params.max_pixels))))
    cx, cy = x + 0.5 * w, y + 0.5 * h
    # pixel centres of the subsampled grid, normalised to the box's half sizes
    u = (np.arange(x0, x1, step, dtype=np.float64) + 0.5 - cx) / (0.5 * w)
    v = (np.arange(y0, y1, step, dtype=np.float64) + 0.5 - cy) / (0.5 * h)
    au, av = np.abs(u), np.abs(v)
    inside_u, inside_v = au <= 1.0, av <= 1.0
    enough = int(np.count_nonzero(inside_u)) * int(np.count_nonzero(inside_v)) >= 16
    if not with_ring:
        # Only the interior is wanted: its kernel is 0 outside |u|, |v| ≤ 1, so the bins of
        # the grid's rows and columns there (a contiguous block — u and v are monotonic) are
        # all it needs. The same grid (origin and step of the whole region), and weights of 0
        # only left out of the sums: the same numbers from about a sixth of the pixels (the
        # default ring and gap make the whole region 2.4² times the box).
        if not enough:
            return None, None
        iu, iv = np.flatnonzero(inside_u), np.flatnonzero(inside_v)
        u, v = u[iu[0]:iu[-1] + 1], v[iv[0]:iv[-1] + 1]
        x0, y0 = x0 + int(iu[0]) * step, y0 + int(iv[0]) * step
        x1, y1 = x0 + (len(u) - 1) * step + 1, y0 + (len(v) - 1) * step + 1
    roi = frame[y0:y1:step, x0:x1:step]
    bins = colour_bins(roi, params).ravel()
    # the grid's values by broadcasting a row against a column (no meshgrid copies; the same
    # numbers: u² + v² is computed per pixel as before)
    r2 = np.add(u * u, (v * v)[:, None]).ravel()
    k_in = np.clip(1.0 - r2, 0.0, None)
    interior = None
    if enough and k_in.sum() > 0.0:
        hist = np.bincount(bins, weights=k_in, minlength=n)
        interior = hist / hist.sum()
    ring = None
    if with_ring:
        lim_in = 1.0 + 2.0 * params.ring_gap_frac  # in half sizes
        lim_out = 1.0 + 2.0 * out_w
        in_ring = (((au <= lim_out) & (av <= lim_out)[:, None])
                   & ~((au <= lim_in) & (av <= lim_in)[:, None])).ravel()
        if int(np.count_nonzero(in_ring)) >= 16:
            hist = np.bincount(bins[in_ring], minlength=n).astype(np.float64)
            ring = hist / hist.sum()
    return interior, ring


def effective_pixels(box) -> float:
    """The effective number of pixels of a box's kernel-weighted histogram.

    A histogram of ``N`` pixels with weights ``k_i`` scatters like one of
    ``(Σ k_i)² / Σ k_i²`` equally weighted pixels (Kish's effective sample size). For the
    Epanechnikov kernel over the ellipse inscribed in a ``w × h`` box that is
    ``(3π/16) · w · h`` (the integrals ``π/2 · ab`` and ``π/3 · ab`` with half sizes ``a, b``),
    ≈ 0.59 of the box's pixels.

    Parameters
    ----------
    box : Box-like with ``w, h`` (px)

    Returns
    -------
    float
        0 for a degenerate box.
    """
    w, h = float(box.w), float(box.h)
    if not (math.isfinite(w) and math.isfinite(h) and w > 0.0 and h > 0.0):
        return 0.0
    return 3.0 * math.pi / 16.0 * w * h


def _person_probability(fg: np.ndarray, bg: np.ndarray) -> np.ndarray:
    """P_k = F_k / (F_k + B_k), 0 where both are 0."""
    tot = fg + bg
    return np.divide(fg, tot, out=np.zeros_like(fg), where=tot > 0.0)


def colour_similarity(fg: np.ndarray, bg: np.ndarray, candidate: np.ndarray) -> float:
    """Bhattacharyya coefficient of the person-weighted histograms of candidate and model.

    Parameters
    ----------
    fg, bg, candidate : ndarray (n_bins,), normalised histograms

    Returns
    -------
    float
        ``Σ_k sqrt(q'_k f'_k)`` with ``q' ∝ Q·P``, ``f' ∝ F·P`` (each normalised to sum 1),
        ``P_k = F_k / (F_k + B_k)``; 0..1, NaN when either has no person-like colour.
    """
    p = _person_probability(fg, bg)
    q, f = candidate * p, fg * p
    sq, sf = float(q.sum()), float(f.sum())
    if not (sq > 0.0 and sf > 0.0):
        return math.nan
    return float(np.sqrt((q / sq) * (f / sf)).sum())


def appearance_score(fg: np.ndarray, bg: np.ndarray, candidate: np.ndarray) -> tuple[float, float]:
    """Score of a candidate's interior histogram against the person and surroundings models.

    Parameters
    ----------
    fg, bg, candidate : ndarray (n_bins,), normalised histograms

    Returns
    -------
    (score, contrast) : float
        ``score = (s(Q) - s(B)) / (s(F) - s(B))`` with ``s(X) = Σ_k X_k P_k`` and
        ``P_k = F_k / (F_k + B_k)``; ``contrast = s(F) - s(B)`` (0..1). The score is NaN
        when the contrast is 0.
    """
    p = _person_probability(fg, bg)
    s_f, s_b, s_q = float(fg @ p), float(bg @ p), float(candidate @ p)
    contrast = s_f - s_b
    if not contrast > 0.0:
        return math.nan, max(contrast, 0.0)
    return (s_q - s_b) / contrast, contrast


def person_map(frame: np.ndarray, fg: np.ndarray, bg: np.ndarray, params: VerifyParams,
               step: int = 1) -> np.ndarray:
    """The person probability of every pixel's colour against ring and frame.

    Parameters
    ----------
    frame : ndarray, uint8, (H, W, 3) BGR
    fg, bg : ndarray (n_bins,)
        The models.
    step : int
        Subsampling stride (rows and columns).

    Returns
    -------
    ndarray, float32, (ceil(H/step), ceil(W/step))
        ``F_k / (F_k + (B_k + G_k)/2)`` at each pixel's bin k, G the frame's histogram.
    """
    bins = colour_bins(frame[::step, ::step], params)
    g = np.bincount(bins.ravel(), minlength=fg.shape[0]).astype(np.float64)
    g /= max(g.sum(), 1.0)
    p = _person_probability(fg, 0.5 * (bg + g)).astype(np.float32)
    return p[bins]


class AppearanceModel:
    """The learned colour models of one person: ``fg`` (box interior) and ``bg`` (ring).

    A frame's histograms are averaged in with weight ``1/n`` for the first ``1/learn_rate``
    frames (a plain mean), then with ``learn_rate`` (an exponential average).
    """

    def __init__(self, params: VerifyParams) -> None:
        self.params = params
        self.fg: np.ndarray | None = None
        self.bg: np.ndarray | None = None
        self.frames = 0
        self.size_wh: tuple[float, float] | None = None  # the person's box size when last learned

    def learn(self, fg: np.ndarray, bg: np.ndarray, size_wh: tuple[float, float] | None = None) -> None:
        self.frames += 1
        if size_wh is not None:
            self.size_wh = (float(size_wh[0]), float(size_wh[1]))
        rate = max(1.0 / self.frames, self.params.learn_rate)
        if self.fg is None or self.bg is None:
            self.fg, self.bg = fg.copy(), bg.copy()
            return
        self.fg = (1.0 - rate) * self.fg + rate * fg
        self.bg = (1.0 - rate) * self.bg + rate * bg

    @property
    def contrast(self) -> float:
        """``s(F) - s(B)``: how well the learned colours separate person and surroundings
        (0 before any learning)."""
        if self.fg is None or self.bg is None:
            return 0.0
        return appearance_score(self.fg, self.bg, self.fg)[1]

    def score(self, candidate: np.ndarray) -> tuple[float, float]:
        """(score, contrast) of a candidate interior histogram (NaN, 0 before any learning)."""
        if self.fg is None or self.bg is None:
            return math.nan, 0.0
        return appearance_score(self.fg, self.bg, candidate)

    def similarity(self, candidate: np.ndarray) -> float:
        """:func:`colour_similarity` of a candidate interior histogram (NaN before learning)."""
        if self.fg is None or self.bg is None:
            return math.nan
        return colour_similarity(self.fg, self.bg, candidate)


@dataclass(frozen=True)
class Verdict:
    """The appearance check of one frame.

    Attributes
    ----------
    accepted : bool
        The box may be used as the target (False: treat the frame as "tracker unsure").
    score : float
        0: like the surroundings, 1: like the person (NaN: not scored).
    contrast : float
        How well the learned colours separate person and surroundings (0..1).
    similarity : float
        How alike the mix of person-like colours is (0..1, NaN: not scored).
    judged : bool
        The check had a usable model (False: it abstained and accepted).
    streak : int
        Frames in a row that were tracked and matched (searching) or that mismatched
        (following).
    learned : bool
        This frame updated the models.
    redetect : bool
        Worth looking for the person elsewhere (:meth:`AppearanceVerifier.search`): searching,
        and the tracker's box itself is unlike the person, or like them for ``match_frames``
        frames in a row while the tracker is unsure of it (a stale model: the search finds
        them there and the tracker restarts on a fresh one); or following, and the box has
        not matched for ``doubt_frames`` frames in a row.
    doubt : int
        Following: frames in a row whose box was scored and did not pass the match rule
        (score ≥ ``match_score`` and similarity ≥ ``match_similarity``) — milder than a
        mismatch (a post the colour of the person's trousers, a person half hidden).
    note : str
        Why, for the status record (empty when the box was accepted without comment).
    """

    accepted: bool
    score: float = math.nan
    contrast: float = 0.0
    similarity: float = math.nan
    judged: bool = False
    streak: int = 0
    learned: bool = False
    note: str = ""
    redetect: bool = False
    doubt: int = 0


class AppearanceVerifier:
    """Per-frame appearance check of the tracked box (see the module docstring).

    Parameters
    ----------
    params : VerifyParams
    """

    def __init__(self, params: VerifyParams | None = None) -> None:
        self.params = params or VerifyParams()
        self.model = AppearanceModel(self.params)
        self._match_streak = 0
        self._like_streak = 0  # searching: frames in a row the box passed the match rule, tracked or not
        self._mismatch_streak = 0
        self._doubt_streak = 0
        self._searches = 0

    def reset(self) -> None:
        """Forget the person (a new selection)."""
        self.model = AppearanceModel(self.params)
        self._match_streak = self._like_streak = self._mismatch_streak = self._doubt_streak = 0
        self._searches = 0

    @property
    def ready(self) -> bool:
        return self.model.frames >= self.params.ready_frames

    def similarity_threshold(self, box) -> float:
        """The colour mix a box of ``box``'s size must reach to match: ``match_similarity``
        at the size the models were learned at, lower for a smaller box.

        The right person's similarity falls as their box shrinks (fewer pixels, a larger share
        of them on the silhouette's edge, a pixel of misalignment matters more): measured
        (``benchmarks/bench_similarity_size.py``), the 5 % quantile falls below its value at
        the learning size by about ``k · (1/√n − 1/√n₀)``, ``n`` and ``n₀`` the effective
        pixels (:func:`effective_pixels`) of the box and of the learned box, ``k`` =
        ``match_similarity_size_slope``. The threshold falls by the same amount, never below
        ``mismatch_similarity``; a box as large as the learned one or larger keeps
        ``match_similarity``.
        """
        p = self.params
        size = self.model.size_wh
        if not p.match_similarity_size_slope or size is None:
            return p.match_similarity
        n = effective_pixels(box)
        n0 = effective_pixels(_Box(0.0, 0.0, size[0], size[1]))
        if not (n > 0.0 and n0 > 0.0):
            return p.match_similarity
        drop = p.match_similarity_size_slope * max(0.0, 1.0 / math.sqrt(n) - 1.0 / math.sqrt(n0))
        return max(p.match_similarity - drop, p.mismatch_similarity)

    def select(self, frame: np.ndarray, box) -> None:
        """A new person selected in ``box``: forget the old one, learn from the selection."""
        self.reset()
        fg, bg = region_histograms(frame, box, self.params)
        if fg is not None and bg is not None:
            self.model.learn(fg, bg, (box.w, box.h))

    def check(self, frame: np.ndarray, box, confidence: float, tracked: bool,
              following: bool) -> Verdict:
        """Judge one frame's tracked box.

        Parameters
        ----------
        frame : ndarray, uint8, (H, W, 3) BGR
        box : Box-like
            The tracker's box in ``frame``.
        confidence : float
            The tracker's confidence (learning needs ``learn_min_confidence``).
        tracked : bool
            The confidence reaches the state machine's threshold.
        following : bool
            True while confirming or following (mismatch rule, learning); False while
            coasting, holding or re-acquiring (match rule, no learning).
        """
        p = self.params
        fg, bg = region_histograms(frame, box, p)
        score, contrast = self.model.score(fg) if fg is not None else (math.nan, self.model.contrast)
        sim = self.model.similarity(fg) if fg is not None else math.nan
        # The model can judge (enough frames, colours that separate); a box it cannot score
        # (outside the picture) is then no evidence either way.
        judged = self.ready and contrast >= p.min_contrast
        scored = judged and math.isfinite(score)
        # no person-like colour at all is as unlike the person as it gets
        sim_v = sim if math.isfinite(sim) else 0.0
        sim_min = self.similarity_threshold(box)
        if following:
            self._match_streak = self._like_streak = 0
            if scored and (score < p.mismatch_score or sim_v < p.mismatch_similarity):
                self._mismatch_streak += 1
            elif scored:
                self._mismatch_streak = 0
            if scored and not (score >= p.match_score and sim_v >= sim_min):
                self._doubt_streak += 1
            elif scored:
                self._doubt_streak = 0
            learned = False
            if (fg is not None and bg is not None and confidence >= p.learn_min_confidence
                    and (not scored or (score >= p.learn_min_score and sim_v >= p.match_similarity))):
                self.model.learn(fg, bg, (box.w, box.h))
                learned = True
            doubt = self._doubt_streak
            accepted = self._mismatch_streak < p.mismatch_frames
            note = ""
            if not accepted:
                note = (f"appearance unlike the person for {self._mismatch_streak} frames "
                        f"(score {score:.2f}, similarity {sim_v:.2f})")
            elif p.doubt_reject_frames and doubt >= p.doubt_reject_frames:
                accepted = False
                note = (f"appearance not the person's for {doubt} frames "
                        f"(score {score:.2f}, similarity {sim_v:.2f})")
            redetect = p.redetect and p.doubt_frames > 0 and doubt >= p.doubt_frames
            return Verdict(accepted, score, contrast, sim, judged, self._mismatch_streak, learned, note,
                           redetect=redetect, doubt=doubt)
        self._mismatch_streak = 0
        self._doubt_streak = 0
        if not judged:
            # No usable model: the check abstains, the tracker decides alone.
            self._match_streak = self._match_streak + 1 if tracked else 0
            return Verdict(True, score, contrast, sim, False, self._match_streak)
        like = scored and score >= p.match_score and sim_v >= sim_min
        self._like_streak = self._like_streak + 1 if like else 0
        matching = tracked and like
        self._match_streak = self._match_streak + 1 if matching else 0
        accepted = self._match_streak >= p.match_frames
        # The tracker's own box is the person's, frame after frame, but the tracker is unsure
        # of it (its model went stale: the person turned, or came out from behind something
        # larger or nearer than they went in): worth looking again, which restarts it there.
        stale = like and not tracked and self._like_streak >= p.match_frames
        note = ""
        if not accepted:
            if stale:
                note = (f"appearance matches but the tracker is unsure ({self._like_streak} "
                        f"frames, score {score:.2f})")
            elif not tracked:
                note = f"appearance {score:.2f}"
            elif not scored:
                note = "appearance not measurable (box outside the picture)"
            elif score < p.match_score:
                note = f"appearance {score:.2f} < {p.match_score:g}: not the person"
            elif sim_v < sim_min:
                note = (f"colour mix {sim_v:.2f} < {sim_min:.2f}: not the person "
                        f"(appearance {score:.2f})")
            else:
                note = f"appearance matches ({self._match_streak}/{p.match_frames} frames)"
        return Verdict(accepted, score, contrast, sim, True, self._match_streak, False, note,
                       redetect=p.redetect and (not like or stale))

    def search(self, frame: np.ndarray, size_wh: tuple[float, float] | None = None,
               window: tuple[float, float, float, float] | None = None,
               accept: Callable[[tuple[float, float, float, float]], bool] | None = None,
               scales: Sequence[float] = (1.0,),
               ) -> tuple[tuple[float, float, float, float], Verdict] | None:
        """The most person-like window of the person's size in ``frame``, if it passes the
        match rule (score ≥ ``match_score``, similarity ≥ :meth:`similarity_threshold`).

        Parameters
        ----------
        frame : ndarray, uint8, (H, W, 3) BGR
        size_wh : (w, h), optional
            The size a box of the person has now (the application projects the predicted
            position: :func:`follow.geometry.person_box`); default the person's box size when
            the models last learned (wrong once the range has changed).
        window : (x0, y0, x1, y1), optional
            Search only this part of the frame (px; clipped to the image); default the whole
            frame. A window around the predicted box is a fraction of the cost.
        accept : callable, optional
            ``accept((x, y, w, h)) -> bool``: a candidate that passes the match rule is handed
            back only if this accepts it too (the application's "near the prediction" test);
            among the accepted candidates the one with the best score inside minus score of
            its ring (touching the box), less ``search_size_prior · |ln scale|``, wins.
        scales : sequence of float
            Also try boxes of these multiples of the size (the range may be off: a person
            lost for seconds is nearer or farther than predicted); the person-probability map
            is computed once, the peaks and scores per scale.

        Returns
        -------
        ((x, y, w, h), Verdict) or None
            None without a usable model, on a frame skipped by ``search_interval_frames``, or
            when no window matches. The verdict is not counted toward the match streak (the
            tracker restarted there must confirm it).
        """
        p = self.params
        m = self.model
        self._searches += 1
        if (self._searches - 1) % p.search_interval_frames:
            return None  # the cost is bounded: one search every search_interval_frames calls
        if not (self.ready and m.contrast >= p.min_contrast) or m.size_wh is None:
            return None
        assert m.fg is not None and m.bg is not None
        rows, cols = frame.shape[:2]
        w, h = size_wh if size_wh is not None else m.size_wh
        w, h = float(w), float(h)
        if not (math.isfinite(w) and math.isfinite(h) and 2.0 <= w <= cols and 2.0 <= h <= rows):
            return None
        if window is None:
            x0, y0, x1, y1 = 0, 0, cols, rows
        else:
            if not all(math.isfinite(float(c)) for c in window):
                return None
            x0, x1 = _clip_span(float(window[0]), float(window[2]), cols)
            y0, y1 = _clip_span(float(window[1]), float(window[3]), rows)
            if x1 - x0 < w or y1 - y0 < h:
                return None  # the window is (mostly) outside the picture
        step = max(1, int(math.ceil(math.sqrt((y1 - y0) * (x1 - x0) / (4.0 * p.max_pixels)))))
        pmap = person_map(frame[y0:y1, x0:x1], m.fg, m.bg, p, step)
        p_touch = dataclasses.replace(p, ring_gap_frac=0.0)
        best = None
        base_w, base_h = w, h
        for scale in scales:
            w, h = base_w * float(scale), base_h * float(scale)
            if not (2.0 <= w <= cols and 2.0 <= h <= rows and h <= y1 - y0 and w <= x1 - x0):
                continue
            # the middle of the box (where the person is; the kernel weights it the same way)
            kw = max(1, int(round(0.6 * w / step)))
            kh = max(1, int(round(0.8 * h / step)))
            sim_min = self.similarity_threshold(_Box(0.0, 0.0, w, h))  # the size's, for every peak
            mean = cv2.boxFilter(pmap, -1, (kw, kh), normalize=True, borderType=cv2.BORDER_CONSTANT)
            for _ in range(p.search_peaks):
                iy, ix = np.unravel_index(int(np.argmax(mean)), mean.shape)
                if not mean[iy, ix] > 0.0:
                    break
                mean[max(iy - kh, 0):iy + kh + 1, max(ix - kw, 0):ix + kw + 1] = -1.0  # next peak elsewhere
                cx, cy = x0 + (ix + 0.5) * step, y0 + (iy + 0.5) * step
                box = _Box(float(cx - 0.5 * w), float(cy - 0.5 * h), w, h)
                fg, _ = region_histograms(frame, box, p, with_ring=False)
                if fg is None:
                    continue
                score, contrast = m.score(fg)
                sim = m.similarity(fg)
                if not (score >= p.match_score and sim >= sim_min):
                    continue
                # the person inside, not around: a box too small leaves the person in the
                # ring, one too large takes grass inside. This ring touches the box (no
                # ring_gap_frac): with the gap, a box up to 1 + 2·ring_gap_frac times smaller
                # than the person has none of them in its ring and wins on its purer inside
                ring = region_histograms(frame, box, p_touch)[1]
                ring_score = m.score(ring)[0] if ring is not None else math.nan
                merit = score - (ring_score if math.isfinite(ring_score) else 0.0)
                # a prior on the size: the kernel-weighted inside barely changes for a box a
                # little smaller than the person, so near-ties go to the expected size
                merit -= p.search_size_prior * abs(math.log(float(scale)))
                if best is not None and merit <= best[4]:
                    continue
                if accept is not None and not accept((box.x, box.y, box.w, box.h)):
                    continue
                best = (box, score, contrast, sim, merit)
        if best is None:
            return None
        box, score, contrast, sim, _ = best
        return (box.x, box.y, box.w, box.h), Verdict(False, score, contrast, sim, True, 0, False,
                                                     f"re-detected by colour (appearance {score:.2f}, "
                                                     f"colour mix {sim:.2f})")


@dataclass(frozen=True)
class _Box:
    x: float
    y: float
    w: float
    h: float
