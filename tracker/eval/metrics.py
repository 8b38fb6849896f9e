"""OTB one-pass-evaluation metrics as pure functions.

Boxes are arrays of shape (n, 4) holding ``x, y, w, h`` in 0-based pixels (the
convention of ``tracker.Box``). Ground-truth rows with a NaN mark frames where the
target is absent; they are left out of every score, as the UAV123 toolkit does. A
predicted row with a NaN (the tracker reported nothing) scores as lost: infinite centre
error and zero overlap.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "PRECISION_THRESHOLDS_PX",
    "SUCCESS_THRESHOLDS",
    "center_errors",
    "normalized_center_errors",
    "ious",
    "precision_curve",
    "success_curve",
    "precision_at",
    "success_auc",
    "normalized_precision",
    "summarize",
    "roc_auc",
]

#: Centre-error thresholds of the precision plot: 0, 1, ..., 50 px.
PRECISION_THRESHOLDS_PX = np.arange(0, 51, dtype=np.float64)
#: Overlap thresholds of the success plot: 0, 0.05, ..., 1 (21 steps).
SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)


def _as_boxes(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name} must have shape (n, 4), got {arr.shape}")
    return arr


def _pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate shapes; return (pred, gt, valid) with ``valid`` the frames with ground truth."""
    p, g = _as_boxes(pred, "pred"), _as_boxes(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"pred has {len(p)} boxes but gt has {len(g)}")
    valid = np.all(np.isfinite(g), axis=1)
    return p, g, valid


def center_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Euclidean distance between box centres, px, for frames with ground truth.

    Returns an array of length ``count(valid gt)``; ``inf`` where the prediction is missing.
    """
    p, g, valid = _pair(pred, gt)
    p, g = p[valid], g[valid]
    pc = p[:, :2] + (p[:, 2:] - 1.0) / 2.0
    gc = g[:, :2] + (g[:, 2:] - 1.0) / 2.0
    err = np.sqrt(np.sum((pc - gc) ** 2, axis=1))
    err[~np.all(np.isfinite(p), axis=1)] = np.inf
    return err


def normalized_center_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Centre error with each axis divided by the ground-truth size (TrackingNet's measure)."""
    p, g, valid = _pair(pred, gt)
    p, g = p[valid], g[valid]
    pc = p[:, :2] + (p[:, 2:] - 1.0) / 2.0
    gc = g[:, :2] + (g[:, 2:] - 1.0) / 2.0
    size = np.maximum(g[:, 2:], 1e-12)
    err = np.sqrt(np.sum(((pc - gc) / size) ** 2, axis=1))
    err[~np.all(np.isfinite(p), axis=1)] = np.inf
    return err


def ious(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Intersection over union per frame with ground truth; 0 where the prediction is missing."""
    p, g, valid = _pair(pred, gt)
    p, g = p[valid], g[valid]
    x0 = np.maximum(p[:, 0], g[:, 0])
    y0 = np.maximum(p[:, 1], g[:, 1])
    x1 = np.minimum(p[:, 0] + p[:, 2], g[:, 0] + g[:, 2])
    y1 = np.minimum(p[:, 1] + p[:, 3], g[:, 1] + g[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = np.clip(p[:, 2], 0, None) * np.clip(p[:, 3], 0, None) + g[:, 2] * g[:, 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    out[~np.all(np.isfinite(p), axis=1)] = 0.0
    return out


def precision_curve(errors_px: np.ndarray, thresholds: np.ndarray = PRECISION_THRESHOLDS_PX) -> np.ndarray:
    """Fraction of frames whose centre error is ≤ each threshold (the OTB precision plot)."""
    e = np.asarray(errors_px, dtype=np.float64)
    if e.size == 0:
        return np.full(len(thresholds), np.nan)
    return np.mean(e[None, :] <= np.asarray(thresholds)[:, None], axis=1)


def success_curve(overlaps: np.ndarray, thresholds: np.ndarray = SUCCESS_THRESHOLDS) -> np.ndarray:
    """Fraction of frames whose IoU is > each threshold (the OTB success plot).

    OTB counts a frame as a success when its overlap is strictly greater than the
    threshold, so the curve at threshold 0 is the fraction of frames with any overlap.
    """
    o = np.asarray(overlaps, dtype=np.float64)
    if o.size == 0:
        return np.full(len(thresholds), np.nan)
    return np.mean(o[None, :] > np.asarray(thresholds)[:, None], axis=1)


def precision_at(errors_px: np.ndarray, threshold_px: float = 20.0) -> float:
    """Precision at one threshold (20 px is the OTB/UAV123 headline number)."""
    e = np.asarray(errors_px, dtype=np.float64)
    return float(np.mean(e <= threshold_px)) if e.size else float("nan")


def success_auc(overlaps: np.ndarray) -> float:
    """Area under the success curve: its mean over the 21 thresholds 0, 0.05, ..., 1."""
    return float(np.mean(success_curve(overlaps)))


def normalized_precision(norm_errors: np.ndarray) -> float:
    """Area under the normalised-precision curve (thresholds 0..0.5 in 51 steps)."""
    e = np.asarray(norm_errors, dtype=np.float64)
    if e.size == 0:
        return float("nan")
    thresholds = np.linspace(0.0, 0.5, 51)
    return float(np.mean(np.mean(e[None, :] <= thresholds[:, None], axis=1)))


def summarize(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Precision@20 px, success AUC, normalised precision and frame counts for one sequence."""
    err = center_errors(pred, gt)
    ov = ious(pred, gt)
    return {
        "precision20": precision_at(err, 20.0),
        "auc": success_auc(ov),
        "norm_precision": normalized_precision(normalized_center_errors(pred, gt)),
        "mean_iou": float(np.mean(ov)) if ov.size else float("nan"),
        "frames": int(len(np.asarray(gt))),
        "scored_frames": int(err.size),
    }


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for telling ``positive`` frames from the rest.

    The probability that a random positive frame scores higher than a random negative one,
    ties counting one half (the Mann–Whitney U statistic divided by n_pos·n_neg). For a
    tracker's confidence, ``positive`` is "tracked" (e.g. centre error ≤ 20 px): 1.0 means a
    threshold separates tracked from lost frames perfectly, 0.5 means the confidence says
    nothing. NaN when either class is empty.
    """
    s = np.asarray(scores, dtype=np.float64).ravel()
    y = np.asarray(positive, dtype=bool).ravel()
    if s.shape != y.shape:
        raise ValueError(f"scores has {s.size} values but positive has {y.size}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite")
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    # Average ranks (1-based) so that ties count one half.
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(s.size, dtype=np.float64)
    sorted_s = s[order]
    i = 0
    while i < s.size:
        j = i
        while j + 1 < s.size and sorted_s[j + 1] == sorted_s[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))
