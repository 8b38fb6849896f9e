"""A separate 1-D scale filter (the DSST idea: Danelljan et al., BMVC 2014), our own code.

The translation filter of KAOT searches only 5 scales 1 % apart (kaot-spec.md §6.1), so the
box can follow a zoom of at most 2 % per frame and drifts when the target's size changes
fast. This module learns a second, one-dimensional correlation filter over a pyramid of
target-sized samples: each of the ``n`` scales gives one flattened feature vector, the filter
correlates along the scale axis, and the peak of its response is the relative scale change.

Model (per feature dimension j, DFT along the scale axis s):

    A_j(ω) ← (1−η) A_j(ω) + η · Y(ω) · conj(X_j(ω))
    B(ω)   ← (1−η) B(ω)   + η · Σ_j |X_j(ω)|²
    response(s) = IDFT_s[ Σ_j A_j(ω) Z_j(ω) / (B(ω) + λ) ]

with Y the DFT of a Gaussian label over the scale exponents. Samples are square
(side √(w·h)·scale in image px) resampled to ``model_side_px`` and windowed along s with a
Hann window, as in the published method.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from tracker.kaot.sampling import extract_patches

__all__ = ["ScaleFilter"]


class ScaleFilter:
    """One-dimensional scale correlation filter over ``n_scales`` target-sized samples.

    Parameters
    ----------
    feature_fn : callable
        ``fn(patches, kinds, cell) -> (n, D, F, F)``, as the tracker's (kaot-spec.md §3.5).
    kinds : sequence of str
        Feature kinds passed to ``feature_fn``.
    n_scales : int
        Number of scales in the pyramid; odd, ≥ 3. DSST uses 33 (17 in its fast variant).
    step : float
        Ratio between neighbouring scales, > 1. DSST: 1.02.
    model_side_px : int
        Side of the resampled square sample, px; a multiple of ``cell``.
    cell : int
        Feature cell, px.
    learning_rate : float
        η of the numerator/denominator update, 0..1. DSST: 0.025.
    lam : float
        Regulariser λ > 0 of the denominator. DSST: 0.01.
    sigma_factor : float
        Label σ = sigma_factor·√n_scales, in scale steps. DSST: 1/4.
    """

    def __init__(
        self,
        feature_fn: Callable[[np.ndarray, Sequence[str], int], np.ndarray],
        kinds: Sequence[str],
        n_scales: int = 17,
        step: float = 1.02,
        model_side_px: int = 32,
        cell: int = 4,
        learning_rate: float = 0.025,
        lam: float = 0.01,
        sigma_factor: float = 0.25,
    ):
        if n_scales < 3 or n_scales % 2 == 0:
            raise ValueError(f"n_scales must be odd and ≥ 3, got {n_scales}")
        if not step > 1.0:
            raise ValueError(f"step must be > 1, got {step}")
        if model_side_px % cell or model_side_px < 2 * cell:
            raise ValueError(f"model_side_px must be a multiple of cell ≥ 2·cell, got {model_side_px}")
        self._fn = feature_fn
        self._kinds = tuple(kinds)
        self._cell = int(cell)
        self._side = int(model_side_px)
        self._eta = float(learning_rate)
        self._lam = float(lam)
        e = np.arange(n_scales, dtype=np.float64) - (n_scales - 1) // 2
        self.factors = step ** (-e)  # index 0 is the largest sample (as DSST orders them)
        sigma = sigma_factor * math.sqrt(n_scales)
        label = np.exp(-0.5 * e**2 / sigma**2)
        # Centre the label's peak on index 0 (zero shift) so the response peak index is the shift.
        self._label_f = np.fft.fft(np.roll(label, -((n_scales - 1) // 2)))
        self._window = np.hanning(n_scales + 2)[1:-1] if n_scales > 1 else np.ones(1)
        self._num: np.ndarray | None = None
        self._den: np.ndarray | None = None

    @property
    def n_scales(self) -> int:
        return len(self.factors)

    def _sample_f(self, img: np.ndarray, pos: np.ndarray, target_side_px: float) -> np.ndarray:
        """DFT along scales of the windowed, flattened pyramid: (n, D·F²) complex128."""
        n = self.n_scales
        sides = np.maximum(2, np.floor(target_side_px * self.factors + 0.5)).astype(np.int64)
        centres = np.repeat(np.floor(np.asarray(pos, dtype=np.float64) + 0.5)[None], n, axis=0)
        patches = extract_patches(img, centres, sides, self._side, True)
        feats = np.asarray(self._fn(patches, self._kinds, self._cell), dtype=np.float64)
        x = feats.reshape(n, -1) * self._window[:, None]
        return np.fft.fft(x, axis=0)

    def train(self, img: np.ndarray, pos: np.ndarray, target_side_px: float) -> None:
        """Update the model with the pyramid around ``pos`` (row, col) at side √(w·h)."""
        x_f = self._sample_f(img, pos, target_side_px)
        num = self._label_f[:, None] * np.conj(x_f)
        den = np.sum((x_f * np.conj(x_f)).real, axis=1)
        if self._num is None:
            self._num, self._den = num, den
        else:
            self._num = (1.0 - self._eta) * self._num + self._eta * num
            self._den = (1.0 - self._eta) * self._den + self._eta * den

    def estimate(self, img: np.ndarray, pos: np.ndarray, target_side_px: float) -> float:
        """Relative scale change (new side / old side) of the target around ``pos``.

        Raises
        ------
        RuntimeError
            Before the first :meth:`train`.
        """
        if self._num is None:
            raise RuntimeError("ScaleFilter.estimate before train")
        z_f = self._sample_f(img, pos, target_side_px)
        resp = np.fft.ifft(np.sum(self._num * z_f, axis=1) / (self._den + self._lam)).real
        if not np.all(np.isfinite(resp)):
            return 1.0
        i = int(np.argmax(resp))
        # resp peaks at shift i of the label: the sample at index c + i matches the model.
        n = self.n_scales
        shift = i if i <= (n - 1) // 2 else i - n
        c = (n - 1) // 2
        return float(self.factors[c + shift]) if 0 <= c + shift < n else 1.0
