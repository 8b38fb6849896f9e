"""follow.estimator: filterpy's equations by hand, shapes, simulated truth, gating, coasting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise, Q_discrete_white_noise

from follow.config import EstimatorParams
from follow.estimator import (
    H_POS,
    EstimatorError,
    TargetEstimator,
    continuous_accel_q,
    cv_transition,
    measurement_covariance,
    white_accel_q,
)

R0 = np.diag([0.25, 0.25])


def converged(params=None, steps=60, dt=0.1, vel=(1.0, 0.5), seed=0):
    rng = np.random.default_rng(seed)
    est = TargetEstimator(params or EstimatorParams())
    for k in range(steps):
        t = k * dt
        truth = np.array(vel) * t
        est.update(truth + rng.normal(0, 0.5, 2), R0, t)
    return est, (steps - 1) * dt


def test_process_noise_matches_filterpy_white_noise_model():
    for dt in (0.01, 0.1, 0.7):
        expected = Q_discrete_white_noise(2, dt=dt, var=2.25, block_size=2, order_by_dim=False)
        assert np.allclose(white_accel_q(dt, 1.5), expected)


def test_continuous_process_noise_matches_filterpy_continuous_white_noise_model():
    for dt in (0.01, 0.1, 0.7):
        expected = Q_continuous_white_noise(2, dt=dt, spectral_density=3.0, block_size=2,
                                            order_by_dim=False)
        assert np.allclose(continuous_accel_q(dt, 3.0), expected)


def test_process_noise_per_second_does_not_depend_on_the_frame_rate():
    """Given the same span of time, when it is predicted in 1 step or in 30 (a camera at
    30 frames/s), then the velocity variance added is the same (the continuous model) — the
    filter does not trust a constant velocity more because frames come more often."""
    est = TargetEstimator(EstimatorParams(accel_std_mps2=2.0, accel_time_s=0.5))
    p = np.zeros((4, 4))
    f = cv_transition(1.0 / 30.0)
    for _ in range(30):
        p = f @ p @ f.T + est.process_noise(1.0 / 30.0)
    one = est.process_noise(1.0)
    assert np.allclose(p, one)
    assert p[2, 2] == pytest.approx(2.0**2 * 0.5 * 1.0)  # q·T, q = σ_a²·τ_a


def test_predict_and_update_follow_the_kalman_equations_by_hand():
    params = EstimatorParams(accel_std_mps2=0.8, accel_time_s=0.7, init_vel_std_mps=1.5)
    est = TargetEstimator(params)
    est.update([2.0, -1.0], R0, 0.0)
    x = np.array([[2.0], [-1.0], [0.0], [0.0]])
    p = np.diag([0.25, 0.25, 2.25, 2.25])
    assert np.allclose(est.kf.x, x) and np.allclose(est.kf.P, p)

    z = np.array([[2.3], [-0.8]])
    r = np.array([[0.3, 0.05], [0.05, 0.2]])
    result = est.update(z.ravel(), r, 0.2)
    f, q = cv_transition(0.2), continuous_accel_q(0.2, 0.8**2 * 0.7)
    x, p = f @ x, f @ p @ f.T + q
    y = z - H_POS @ x
    s = H_POS @ p @ H_POS.T + r
    k = p @ H_POS.T @ np.linalg.inv(s)
    x = x + k @ y
    ikh = np.eye(4) - k @ H_POS
    p = ikh @ p @ ikh.T + k @ r @ k.T
    assert result.outcome == "accepted"
    assert result.nis == pytest.approx((y.T @ np.linalg.inv(s) @ y).item())
    assert np.allclose(est.kf.x, x) and np.allclose(est.kf.P, p)
    assert est.kf.mahalanobis == pytest.approx(math.sqrt(result.nis))


@pytest.mark.parametrize("z", [[1.0, 2.0], np.array([1.0, 2.0]), np.array([[1.0, 2.0]]), np.array([[1.0], [2.0]])])
def test_state_stays_a_4_by_1_column_whatever_the_shape_of_z(z):
    est = TargetEstimator()
    est.update([0.0, 0.0], R0, 0.0)
    est.update(z, R0, 0.1)
    assert est.kf.x.shape == (4, 1)
    assert est.kf.P.shape == (4, 4)
    assert est.kf.y.shape == (2, 1)
    assert est.predicted(0.3).pos_ne_m.shape == (2,)


@pytest.mark.parametrize(
    "z, r, message",
    [
        ([1.0, 2.0, 3.0], R0, "2 numbers"),
        ([1.0, math.nan], R0, "finite"),
        ([1.0, 2.0], np.eye(3), "2×2"),
        ([1.0, 2.0], -np.eye(2), "positive definite"),
    ],
)
def test_bad_measurements_raise_estimator_error(z, r, message):
    est = TargetEstimator()
    with pytest.raises(EstimatorError, match=message):
        est.update(z, r, 0.0)


def test_filter_on_simulated_walk_converges_and_is_consistent():
    """Given a target moving with white acceleration exactly as modelled and noisy fixes, the
    error is smaller than the measurement noise and NEES/NIS average near their degrees of
    freedom (4 and 2)."""
    params = EstimatorParams(accel_std_mps2=0.7, accel_time_s=1.0, init_vel_std_mps=2.0)
    rng = np.random.default_rng(42)
    dt, steps, runs = 0.1, 150, 30
    r = np.array([[0.5, 0.1], [0.1, 0.3]])
    chol = np.linalg.cholesky(r)
    q = continuous_accel_q(dt, params.accel_std_mps2**2 * params.accel_time_s)
    q_chol = np.linalg.cholesky(q + 1e-15 * np.eye(4))
    nees, nis, pos_err = [], [], []
    for _ in range(runs):
        est = TargetEstimator(params)
        x = np.array([5.0, -3.0, 1.2, 0.4])
        for k in range(steps):
            if k:
                x = cv_transition(dt) @ x + q_chol @ rng.standard_normal(4)
            z = x[:2] + chol @ rng.standard_normal(2)
            res = est.update(z, r, k * dt)
            if k >= 30:
                e = x - est.kf.x[:, 0]
                nees.append(float(e @ np.linalg.solve(est.kf.P, e)))
                nis.append(res.nis)
                pos_err.append(np.hypot(e[0], e[1]))
    assert 3.6 < np.mean(nees) < 4.4, np.mean(nees)
    assert 1.8 < np.mean(nis) < 2.2, np.mean(nis)
    assert np.sqrt(np.mean(np.square(pos_err))) < 0.7 * math.sqrt(np.trace(r))
    assert est.rejected_total <= 3  # 99.9 % gate: a few legitimate rejections at most


def test_velocity_of_a_steady_walker_is_learned():
    # A steady walker's process noise (the default is sized for starts and stops, 2 m/s^2).
    est, t = converged(EstimatorParams(accel_std_mps2=0.3, accel_time_s=1.0), vel=(1.2, -0.6), steps=100)
    e = est.predicted(t)
    assert np.allclose(e.vel_ne_mps, [1.2, -0.6], atol=0.25)


def test_gate_rejects_a_jump_and_counts_it_without_moving_the_state():
    est, t = converged()
    x_before = est.kf.x.copy()
    res = est.update(est.kf.x[:2, 0] + [15.0, 0.0], R0, t + 0.1)
    assert res.outcome == "rejected" and not res.accepted
    assert res.nis > est.params.gate_chi2
    assert est.rejected_total == 1 and est.consecutive_rejects == 1
    assert np.allclose(est.kf.x[:2], (cv_transition(0.1) @ x_before)[:2])


def test_persistent_jumps_restart_the_filter_at_the_new_position():
    params = EstimatorParams(max_consecutive_rejects=3)
    est, t = converged(params)
    far = est.kf.x[:2, 0] + [30.0, 30.0]
    outcomes = [est.update(far, R0, t + 0.1 * (i + 1)).outcome for i in range(3)]
    assert outcomes == ["rejected", "rejected", "reset_after_rejects"]
    assert np.allclose(est.kf.x[:2, 0], far) and np.allclose(est.kf.x[2:], 0.0)
    assert est.consecutive_rejects == 0


def test_coasting_grows_the_covariance_and_moves_along_the_velocity():
    est, t = converged(vel=(1.0, 0.0), steps=80)
    traces, stds = [], []
    for k in range(1, 30):
        est.predict_to(t + 0.1 * k)
        traces.append(np.trace(est.kf.P))
        stds.append(est.predicted(est.t_s).pos_std_m)
    assert np.all(np.diff(traces) > 0) and np.all(np.diff(stds) > 0)
    # the truth after 2.9 s of coasting lies inside the filter's own 3-sigma bound
    assert abs(est.kf.x[0, 0] - 1.0 * (t + 2.9)) < 3.0 * stds[-1]
    assert stds[-1] > 3.0 * stds[0]


def test_prediction_to_the_effect_time_compensates_latency_and_leaves_the_filter_alone():
    est, t = converged(vel=(2.0, 0.0), steps=100)
    x_before, p_before = est.kf.x.copy(), est.kf.P.copy()
    now = est.predicted(t)
    later = est.predicted(t + est.params.command_latency_s)
    assert later.pos_ne_m[0] - now.pos_ne_m[0] == pytest.approx(now.vel_ne_mps[0] * est.params.command_latency_s)
    assert np.trace(later.cov) > np.trace(now.cov)
    assert np.array_equal(est.kf.x, x_before) and np.array_equal(est.kf.P, p_before)


def test_estimate_goes_invalid_after_the_prediction_horizon():
    est, t = converged(EstimatorParams(max_predict_s=2.0))
    assert est.predicted(t + 1.9).valid and not est.predicted(t + 2.1).valid
    assert not TargetEstimator().predicted(0.0).valid


def test_older_measurement_than_the_filter_time_is_dropped():
    est, t = converged()
    x_before = est.kf.x.copy()
    assert est.update([0.0, 0.0], R0, t - 1.0).outcome == "stale"
    assert np.array_equal(est.kf.x, x_before)


def test_measurement_noise_grows_with_range_and_with_low_confidence():
    p = EstimatorParams()
    c = np.diag([0.1, 0.1])
    near = measurement_covariance(c, 5.0, 0.9, p)
    far = measurement_covariance(c, 50.0, 0.9, p)
    unsure = measurement_covariance(c, 5.0, 0.3, p)
    assert far[0, 0] > near[0, 0] and unsure[0, 0] > near[0, 0]
    floor = measurement_covariance(c, 5.0, 0.0, p)
    assert floor[0, 0] == pytest.approx(0.1 / p.confidence_floor**2 + (0.3 + 0.03 * 5) ** 2)
    assert np.isfinite(measurement_covariance(c, math.nan, math.nan, p)).all()


def test_reacquisition_check_accepts_near_the_prediction_and_refuses_far_away():
    est, t = converged(vel=(1.0, 0.0))
    pred = est.predicted(t + 3.0).pos_ne_m
    assert est.is_consistent(pred + [1.0, 0.0], R0, t + 3.0)
    assert not est.is_consistent(pred + [40.0, 0.0], R0, t + 3.0)
    assert est.is_consistent(pred + [40.0, 0.0], R0, t + 3.0, radius_m=45.0)


def test_clear_forgets_the_target():
    est, _ = converged()
    est.clear()
    assert not est.initialised and est.update([1.0, 1.0], R0, 100.0).outcome == "init"


def test_rollback_undoes_the_measurements_of_the_last_moments_before_a_loss():
    """Given a walker east at 1.4 m/s whose last 0.3 s of fixes slid onto a post (standing
    still), when the estimator rolls back 0.4 s, then its velocity is the walker's again and
    predicting forward continues the walk; without enough history nothing is undone."""
    est = TargetEstimator(EstimatorParams())
    dt = 1.0 / 30.0
    t = 0.0
    for k in range(90):
        t = k * dt
        est.update([0.0, 1.4 * t], R0 * 0.04, t)
    post = 1.4 * t
    for k in range(1, 10):  # 0.3 s on the post
        est.update([0.0, post], R0 * 0.04, t + k * dt)
    dragged = est.predicted(t + 9 * dt).vel_ne_mps[1]
    assert dragged < 1.1
    assert est.rollback(0.4)
    assert est.t_s <= t + 9 * dt - 0.4 + 1e-9
    est.predict_to(t + 9 * dt)
    assert est.predicted(t + 9 * dt).vel_ne_mps[1] == pytest.approx(1.4, abs=0.15)
    assert est.predicted(t + 2.0).pos_ne_m[1] == pytest.approx(1.4 * (t + 2.0), abs=0.5)
    fresh = TargetEstimator(EstimatorParams())
    fresh.update([0.0, 0.0], R0, 0.0)
    fresh.update([0.0, 0.1], R0, 0.1)
    assert not fresh.rollback(0.4) and fresh.t_s == 0.1
    assert not fresh.rollback(0.0)


def test_a_braking_prediction_slows_the_target_to_a_stop_and_a_measurement_ends_it():
    """Braking at 2 m/s² from 2 m/s east: 0.5 s on, 1 m/s and 0.75 m on; from 1 s on,
    stopped 1 m on (v²/2a), however far ahead; the covariance grows as at constant velocity.
    The filter's own prediction (coasting) agrees; an accepted measurement ends it."""
    est = TargetEstimator(EstimatorParams())
    est.reset([0.0, 0.0], R0, 0.0)
    est.kf.x[2:, 0] = (0.0, 2.0)
    plain = est.predicted(0.5)
    est.brake(2.0)
    half = est.predicted(0.5)
    assert half.pos_ne_m == pytest.approx([0.0, 0.75]) and half.vel_ne_mps == pytest.approx([0.0, 1.0])
    assert np.allclose(half.cov, plain.cov)
    for t in (1.0, 3.0):
        stop = est.predicted(t)
        assert stop.pos_ne_m == pytest.approx([0.0, 1.0]) and stop.vel_ne_mps == pytest.approx([0.0, 0.0])
    for k in range(1, 16):  # coasting at 30 frames/s to 0.5 s
        est.predict_to(k / 30.0)
    assert est.kf.x[:, 0] == pytest.approx([0.0, 0.75, 0.0, 1.0])
    with pytest.raises(EstimatorError):
        est.brake(-1.0)
    assert est.update([0.0, 0.8], R0, 0.6).accepted
    assert est.brake_mps2 == 0.0
    est.brake(0.0)
    assert est.predicted(1.6).pos_ne_m[1] > est.predicted(0.6).pos_ne_m[1]  # constant velocity again
