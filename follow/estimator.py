"""Kalman filter of the target's horizontal motion in NED (constant-velocity model, filterpy).

State ``x = [n, e, v_n, v_e]ᵀ`` (m, m, m/s, m/s), shape (4, 1); measurement ``z = [n, e]ᵀ``,
shape (2, 1) — always a column (filterpy 2.0.0 silently mis-broadcasts a 1-D ``z``; see
performance-notes.md).

Model, for a step of ``dt`` seconds (continuous white acceleration of spectral density
``q = σ_a² · τ_a`` per axis: a person accelerates at about σ_a for about τ_a — a start from
standing, a stop — so the velocity changes by about σ_a·τ_a in τ_a)::

    F = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]
    Q = q · [[dt³/3, dt²/2], [dt²/2, dt]]   per axis (positions first, then velocities)
    H = [[1, 0, 0, 0], [0, 1, 0, 0]]

The continuous model's covariance over a time T does not depend on how often the filter is
stepped (Bar-Shalom, Li & Kirubarajan 2001, §6.2.2): 30 steps of 1/30 s add the same velocity
variance (q·T) as one step of 1 s. The piecewise-constant model (``white_accel_q``, Q ∝ σ²dt²
in velocity) that this filter used before adds 30× less per second at 30 frames/s than at
1 Hz, so at the camera's rate it trusted a constant velocity far too much and lagged a person
starting to walk or run by about a second (closed loop ``stop-and-go``: 2.5–3 m behind the set
distance at each start).

Measurement noise: the geometry's covariance of the fix, divided by the squared tracker
confidence (floored), plus an isotropic ``(σ_floor + k·range)²``: it grows with range and with
low confidence. An innovation whose squared Mahalanobis distance ``yᵀ S⁻¹ y`` exceeds the gate
is rejected and counted; after too many rejections in a row the filter restarts at the
measurement (the target moved, or the filter diverged).

The filter runs on measurement times (frame times); :meth:`TargetEstimator.predicted` gives the
estimate at any later time — the time a setpoint takes effect — without changing the filter.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter  # ≈1 s import (scipy.stats): once, here, not at CLI start

from follow.config import EstimatorParams

__all__ = [
    "EstimatorError",
    "TargetEstimate",
    "UpdateResult",
    "TargetEstimator",
    "cv_transition",
    "white_accel_q",
    "continuous_accel_q",
    "measurement_covariance",
    "H_POS",
]

log = logging.getLogger(__name__)

#: Measurement matrix: the filter observes position only.
H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


class EstimatorError(ValueError):
    """A measurement or time the estimator cannot use (wrong shape, not finite)."""


def cv_transition(dt: float) -> np.ndarray:
    """State transition F (4×4) of the constant-velocity model over ``dt`` seconds."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    return f


def _per_axis_q(q_pp: float, q_pv: float, q_vv: float) -> np.ndarray:
    """The 4×4 Q of state [n, e, v_n, v_e] with the same 2×2 block [[pp, pv], [pv, vv]] on
    each horizontal axis (no coupling between the axes)."""
    q = np.zeros((4, 4))
    for i in (0, 1):
        q[i, i] = q_pp
        q[i, i + 2] = q[i + 2, i] = q_pv
        q[i + 2, i + 2] = q_vv
    return q


def white_accel_q(dt: float, accel_std_mps2: float) -> np.ndarray:
    """Process noise Q (4×4) of piecewise-constant white acceleration, state [n, e, v_n, v_e].

    Equals ``filterpy.common.Q_discrete_white_noise(2, dt, σ², block_size=2,
    order_by_dim=False)``.
    """
    var = accel_std_mps2**2
    q_pp, q_pv, q_vv = var * dt**4 / 4.0, var * dt**3 / 2.0, var * dt**2
    return _per_axis_q(q_pp, q_pv, q_vv)


def continuous_accel_q(dt: float, psd_m2ps3: float) -> np.ndarray:
    """Process noise Q (4×4) of continuous white acceleration of spectral density ``q``
    (m²/s³) over ``dt`` seconds, state [n, e, v_n, v_e]: per axis ``q·[[dt³/3, dt²/2],
    [dt²/2, dt]]``.

    Equals ``filterpy.common.Q_continuous_white_noise(2, dt, q, block_size=2,
    order_by_dim=False)``.
    """
    q_pp, q_pv, q_vv = psd_m2ps3 * dt**3 / 3.0, psd_m2ps3 * dt**2 / 2.0, psd_m2ps3 * dt
    return _per_axis_q(q_pp, q_pv, q_vv)


def measurement_covariance(
    cov_ne_m2: np.ndarray, range_m: float, confidence: float, params: EstimatorParams
) -> np.ndarray:
    """Measurement noise R (2×2, m²) for one fix.

    ``R = C / max(c, c_min)² + (σ_floor + k·ρ)² I`` with C the geometry's covariance, c the
    tracker confidence, ρ the horizontal range.
    """
    c = max(float(confidence), params.confidence_floor) if math.isfinite(confidence) else params.confidence_floor
    rng = float(range_m) if math.isfinite(range_m) else 0.0
    iso = (params.meas_floor_std_m + params.meas_range_std_frac * max(rng, 0.0)) ** 2
    r = np.asarray(cov_ne_m2, dtype=np.float64) / c**2 + iso * np.eye(2)
    return 0.5 * (r + r.T)


@dataclass(frozen=True)
class TargetEstimate:
    """The target's estimated horizontal state at ``t_s``.

    Attributes
    ----------
    t_s : float
        Time of the estimate (s).
    pos_ne_m : ndarray, shape (2,)
    vel_ne_mps : ndarray, shape (2,)
    cov : ndarray, shape (4, 4)
        Covariance of [n, e, v_n, v_e].
    age_s : float
        Time since the last accepted measurement (s).
    valid : bool
        Initialised and ``age_s`` within the configured prediction horizon.
    """

    t_s: float
    pos_ne_m: np.ndarray
    vel_ne_mps: np.ndarray
    cov: np.ndarray
    age_s: float
    valid: bool

    @property
    def pos_std_m(self) -> float:
        """Root of the larger eigenvalue of the position covariance (m)."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov[:2, :2]).max(), 0.0)))


@dataclass(frozen=True)
class UpdateResult:
    """What :meth:`TargetEstimator.update` did with one measurement.

    ``nis`` is the squared Mahalanobis distance ``yᵀ S⁻¹ y`` of the innovation (NaN when the
    filter (re)started on this measurement); ``outcome`` is one of "init", "accepted",
    "rejected", "reset_after_rejects", "stale".
    """

    outcome: str
    nis: float

    @property
    def accepted(self) -> bool:
        return self.outcome in ("init", "accepted", "reset_after_rejects")


def _column(z, name: str) -> np.ndarray:
    arr = np.asarray(z, dtype=np.float64)
    if arr.size != 2:
        raise EstimatorError(f"{name} must hold 2 numbers (north, east), got shape {arr.shape}")
    arr = arr.reshape(2, 1)
    if not np.all(np.isfinite(arr)):
        raise EstimatorError(f"{name} must be finite, got {arr.ravel()}")
    return arr


def _cov2(r, name: str) -> np.ndarray:
    arr = np.asarray(r, dtype=np.float64)
    if arr.shape != (2, 2) or not np.all(np.isfinite(arr)):
        raise EstimatorError(f"{name} must be a finite 2×2 matrix, got shape {arr.shape}")
    if not _clearly_positive_definite(arr) and np.linalg.eigvalsh(0.5 * (arr + arr.T)).min() <= 0:
        raise EstimatorError(f"{name} must be positive definite")
    return arr


def _clearly_positive_definite(arr: np.ndarray) -> bool:
    """A sufficient test that the symmetric part [[a, b], [b, d]] of a finite 2×2 matrix is
    positive definite, far from the boundary: a > 0 and ad − b² > 10⁻⁶ (a + d)².

    Then the smaller eigenvalue is at least (ad − b²)/(a + d) > 10⁻⁶ (a + d), some 10¹⁰ times the
    rounding error of ``eigvalsh``, so ``eigvalsh`` finds it positive too: :func:`_cov2` accepts
    exactly the same matrices, and only the rare near-singular one (or an overflow, which makes
    the test False) costs the eigenvalue solve (≈ 8 µs, three times a frame in the follow loop).
    """
    (a, b), (c, d) = arr.tolist()
    b = 0.5 * (b + c)
    s = a + d
    return a > 0.0 and a * d - b * b > 1e-6 * (s * s)  # s * s: inf, not an OverflowError


class TargetEstimator:
    """Constant-velocity Kalman filter of the target with gating, coasting and restarts.

    Parameters
    ----------
    params : EstimatorParams

    Attributes
    ----------
    kf : filterpy.kalman.KalmanFilter
        The filter (dim_x=4, dim_z=2); ``kf.x`` has shape (4, 1).
    rejected_total : int
        Measurements rejected by the gate since construction.
    consecutive_rejects : int
        Rejections since the last accepted measurement.
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        self.kf = KalmanFilter(dim_x=4, dim_z=2)
        self.kf.H = H_POS.copy()
        self.initialised = False
        self.t_s = math.nan
        self.last_update_s = math.nan
        self.rejected_total = 0
        self.consecutive_rejects = 0
        self.resets = 0
        # (t, x, P, last_update_s) after each accepted measurement, for :meth:`rollback`
        self._history: deque[tuple[float, np.ndarray, np.ndarray, float]] = deque(maxlen=256)
        self.brake_mps2 = 0.0  # > 0: predictions slow the target to a stop (:meth:`brake`)

    @property
    def accel_psd_m2ps3(self) -> float:
        """Spectral density of the target's acceleration, ``q = σ_a² · τ_a`` (m²/s³)."""
        return self.params.accel_std_mps2**2 * self.params.accel_time_s

    def process_noise(self, dt: float) -> np.ndarray:
        """Q (4×4) for a step of ``dt`` seconds (:func:`continuous_accel_q`)."""
        return continuous_accel_q(dt, self.accel_psd_m2ps3)

    # -- state changes ---------------------------------------------------------------------

    def reset(self, z_ne_m, r_ne_m2, t_s: float) -> None:
        """(Re)start the filter at a measured position with velocity zero (uncertain)."""
        z = _column(z_ne_m, "z_ne_m")
        r = _cov2(r_ne_m2, "r_ne_m2")
        if not math.isfinite(t_s):
            raise EstimatorError(f"time must be finite, got {t_s!r}")
        self.brake_mps2 = 0.0
        self.kf.x = np.vstack([z, np.zeros((2, 1))])
        p = np.zeros((4, 4))
        p[:2, :2] = r
        p[2, 2] = p[3, 3] = self.params.init_vel_std_mps**2
        self.kf.P = p
        self.t_s = float(t_s)
        self.last_update_s = float(t_s)
        self.initialised = True
        self.consecutive_rejects = 0
        self.resets += 1
        self._history.clear()
        self._remember()

    def _remember(self) -> None:
        self._history.append((self.t_s, self.kf.x.copy(), self.kf.P.copy(), self.last_update_s))

    def rollback(self, age_s: float) -> bool:
        """Go back to the estimate as it was after the last measurement at least ``age_s``
        before the latest one (forgetting the measurements since; the filter's time goes back
        with it — predict forward again). Used when the target is lost: the frames just before
        a loss are the least trustworthy. Returns whether anything was undone (False: no
        measurement that old since the last (re)start, or ``age_s`` ≤ 0)."""
        if not self.initialised or not (age_s > 0.0) or not self._history:
            return False
        newest = self._history[-1][0]
        while self._history and self._history[-1][0] > newest - age_s:
            if len(self._history) == 1:
                return False  # nothing older than the window: keep what there is
            self._history.pop()
        t, x, p, last = self._history[-1]
        self.kf.x, self.kf.P = x.copy(), p.copy()
        self.t_s, self.last_update_s = t, last
        return True

    def brake(self, decel_mps2: float) -> None:
        """From now on predict the target slowing to a stop along its estimated heading at
        ``decel_mps2`` (0: constant velocity again), until the next accepted measurement or
        restart. For a person who was slowing hard when they were lost."""
        if not (math.isfinite(decel_mps2) and decel_mps2 >= 0.0):
            raise EstimatorError(f"deceleration must be finite and >= 0, got {decel_mps2!r}")
        self.brake_mps2 = float(decel_mps2)

    def _propagate(self, x: np.ndarray, p: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """State ``x`` (4, 1) and covariance ``p`` carried ``dt`` ahead at constant velocity
        with the filter's process noise (new arrays; the filter unchanged). While braking
        (:meth:`brake`) the mean slows along its heading to a stop instead; the covariance
        grows as at constant velocity (no less uncertain for the assumption)."""
        f = cv_transition(dt)
        xn, pn = f @ x, f @ p @ f.T + self.process_noise(dt)
        a = self.brake_mps2
        if a > 0.0 and dt > 0.0:
            v = x[2:, 0]
            speed = float(np.hypot(v[0], v[1]))
            if speed > 1e-9:
                heading = v / speed
                after = max(speed - a * dt, 0.0)
                xn = x.copy()
                xn[:2, 0] = x[:2, 0] + heading * ((speed * speed - after * after) / (2.0 * a))
                xn[2:, 0] = heading * after
        return xn, pn

    def past(self, age_s: float) -> tuple[float, np.ndarray, np.ndarray] | None:
        """The estimate ``(t, x (4, 1), P (4, 4))`` as it was after the last measurement at
        least ``age_s`` before the latest one (copies; None when not initialised or no
        measurement that old since the last (re)start). :meth:`predicted_from` carries it to
        another time; :meth:`rollback` with ``age`` = latest − t goes back to it."""
        if not self.initialised or not self._history:
            return None
        newest = self._history[-1][0]
        for t, x, p, _ in reversed(self._history):
            if t <= newest - age_s:
                return t, x.copy(), p.copy()
        return None

    def predicted_from(self, state: tuple[float, np.ndarray, np.ndarray], t_s: float) -> TargetEstimate:
        """A state from :meth:`past` predicted to ``t_s`` (constant velocity, the filter's
        process noise); ``age_s`` is the time since that state, ``valid`` always True."""
        t0, x0, p0 = state
        dt = max(t_s - t0, 0.0)
        x, p = self._propagate(x0, p0, dt)
        return TargetEstimate(float(t_s), x[:2, 0].copy(), x[2:, 0].copy(), p, float(dt), True)

    def clear(self) -> None:
        """Forget the target (a new target is being selected)."""
        self.initialised = False
        self.t_s = self.last_update_s = math.nan
        self.consecutive_rejects = 0

    def predict_to(self, t_s: float) -> None:
        """Advance the filter to ``t_s`` by prediction only (coasting). Earlier times are ignored."""
        if not self.initialised:
            return
        if not math.isfinite(t_s):
            raise EstimatorError(f"time must be finite, got {t_s!r}")
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        if self.brake_mps2 > 0.0:
            self.kf.x, self.kf.P = self._propagate(self.kf.x, self.kf.P, dt)
        else:
            self.kf.predict(F=cv_transition(dt), Q=self.process_noise(dt))
        self.t_s = float(t_s)

    def innovation(self, z_ne_m, r_ne_m2) -> tuple[np.ndarray, np.ndarray, float]:
        """Innovation y (2, 1), its covariance S (2, 2) and ``nis = yᵀ S⁻¹ y`` at the filter's time."""
        z = _column(z_ne_m, "z_ne_m")
        r = _cov2(r_ne_m2, "r_ne_m2")
        y = z - H_POS @ self.kf.x
        s = H_POS @ self.kf.P @ H_POS.T + r
        nis = float((y.T @ np.linalg.solve(s, y)).item())
        return y, s, nis

    def update(self, z_ne_m, r_ne_m2, t_s: float) -> UpdateResult:
        """Predict to the measurement time ``t_s`` and fuse the measurement unless it is gated.

        Parameters
        ----------
        z_ne_m : array-like of 2
            Measured north, east (m); passed to filterpy as a (2, 1) column.
        r_ne_m2 : (2, 2)
            Its noise covariance (see :func:`measurement_covariance`).
        t_s : float
            Time the measurement refers to (the frame's time).
        """
        z = _column(z_ne_m, "z_ne_m")
        r = _cov2(r_ne_m2, "r_ne_m2")
        if not math.isfinite(t_s):
            raise EstimatorError(f"time must be finite, got {t_s!r}")
        if not self.initialised:
            self.reset(z, r, t_s)
            return UpdateResult("init", math.nan)
        if t_s < self.t_s:
            # An older frame than what the filter has already used: fusing it would need a
            # retrodiction; dropping it is honest and rare (frames are processed in order).
            return UpdateResult("stale", math.nan)
        self.predict_to(t_s)
        _, _, nis = self.innovation(z, r)
        if nis > self.params.gate_chi2:
            self.rejected_total += 1
            self.consecutive_rejects += 1
            if self.consecutive_rejects >= self.params.max_consecutive_rejects:
                log.info("estimator: %d measurements gated in a row, restarting at the measurement",
                         self.consecutive_rejects)
                self.reset(z, r, t_s)
                return UpdateResult("reset_after_rejects", nis)
            return UpdateResult("rejected", nis)
        self.brake_mps2 = 0.0  # measured again: its own velocity from here
        self.kf.update(z, R=r)
        self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        self.last_update_s = float(t_s)
        self.consecutive_rejects = 0
        self._remember()
        return UpdateResult("accepted", nis)

    # -- read-outs -------------------------------------------------------------------------

    def predicted(self, t_s: float) -> TargetEstimate:
        """The estimate at ``t_s`` (≥ the filter's time: latency compensation), filter unchanged."""
        if not self.initialised:
            nan2 = np.full(2, np.nan)
            return TargetEstimate(t_s, nan2, nan2, np.full((4, 4), np.nan), math.inf, False)
        x, p = self._propagate(self.kf.x, self.kf.P, max(t_s - self.t_s, 0.0))
        age = t_s - self.last_update_s
        return TargetEstimate(
            float(t_s), x[:2, 0].copy(), x[2:, 0].copy(), p, float(age),
            bool(age <= self.params.max_predict_s),
        )

    def is_consistent(self, z_ne_m, r_ne_m2, t_s: float, radius_m: float = 0.0) -> bool:
        """Whether a measurement at ``t_s`` agrees with the prediction: inside the gate or within
        ``radius_m`` of the predicted position (used to accept a re-acquisition)."""
        if not self.initialised:
            return True
        est = self.predicted(t_s)
        z = _column(z_ne_m, "z_ne_m")
        r = _cov2(r_ne_m2, "r_ne_m2")
        y = z[:, 0] - est.pos_ne_m
        if float(np.hypot(y[0], y[1])) <= radius_m:
            return True
        s = est.cov[:2, :2] + r
        return float(y @ np.linalg.solve(s, y)) <= self.params.gate_chi2
