"""The multicopter step on Python floats gives the same states, bit for bit, as the array code
it replaced (kept here as the oracle: the 3-vectors as numpy arrays, as before)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.vehicle import (
    G_MPS2,
    MulticopterCommand,
    MulticopterParams,
    MulticopterState,
    WindParams,
    _check_dt,
    _gust_ned_mps,
    _limit,
    _wrap_pi,
    step,
    wind_ned_mps,
)

# ------------------------------------------------------------------ the array oracle


def _velocity_setpoint_ref(state, cmd, params):
    v_sp = np.where(np.isnan(cmd.velocity_ned_mps), 0.0, cmd.velocity_ned_mps)
    err = cmd.position_ned_m - state.position_ned_m
    held = ~np.isnan(err)
    if held.any():
        gains = np.array([params.pos_p_xy_per_s, params.pos_p_xy_per_s, params.pos_p_z_per_s])
        v_sp[held] += gains[held] * err[held]
    limit_xy = _limit(cmd.speed_limit_xy_mps, params.max_speed_xy_mps)
    speed_xy = math.hypot(v_sp[0], v_sp[1])
    if speed_xy > limit_xy:
        v_sp[:2] *= limit_xy / speed_xy
    v_sp[2] = min(max(v_sp[2], -_limit(cmd.speed_limit_up_mps, params.max_speed_up_mps)),
                  _limit(cmd.speed_limit_down_mps, params.max_speed_down_mps))
    return v_sp


def _tilt_ref(f, yaw_rad, max_tilt_rad):
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fx = c * f[0] + s * f[1]
    fy = -s * f[0] + c * f[1]
    f_xy_max = max(-f[2], 0.0) * math.tan(max_tilt_rad)
    f_xy = math.hypot(fx, fy)
    if f_xy > f_xy_max:
        fx, fy = fx * f_xy_max / f_xy, fy * f_xy_max / f_xy
    norm = math.sqrt(fx * fx + fy * fy + f[2] * f[2])
    if norm < 1e-9:
        return 0.0, 0.0
    return math.asin(max(-1.0, min(1.0, fy / norm))), math.atan2(-fx, -f[2])


def _landed_ref(where, previous, t_new, dt, *, motors_on):
    pos = where.position_ned_m.copy()
    pos[2] = 0.0
    return MulticopterState(
        t_s=t_new, position_ned_m=pos, velocity_ned_mps=np.zeros(3),
        accel_ned_mps2=-previous.velocity_ned_mps / dt, roll_rad=0.0, pitch_rad=0.0,
        yaw_rad=where.yaw_rad, roll_rate_rads=-previous.roll_rad / dt,
        pitch_rate_rads=-previous.pitch_rad / dt, yaw_rate_rads=0.0, landed=True,
        motors_on=motors_on, gust_offset_ned_mps=np.zeros(3))


def _integrate_ref(state, t_new, dt, accel, v_new, d_new, roll, pitch, yaw_rate, params, *,
                   motors_on):
    pos = state.position_ned_m + 0.5 * (state.velocity_ned_mps + v_new) * dt
    if pos[2] >= 0.0:
        pos[2] = 0.0
        v_new = v_new.copy()
        v_new[2] = min(v_new[2], 0.0)
    yaw = _wrap_pi(state.yaw_rad + 0.5 * (state.yaw_rate_rads + yaw_rate) * dt)
    airborne = pos[2] < 0.0 or v_new[2] < 0.0
    new = MulticopterState(
        t_s=t_new, position_ned_m=pos, velocity_ned_mps=v_new, accel_ned_mps2=accel,
        roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
        roll_rate_rads=(roll - state.roll_rad) / dt, pitch_rate_rads=(pitch - state.pitch_rad) / dt,
        yaw_rate_rads=yaw_rate, landed=False, motors_on=motors_on, gust_offset_ned_mps=d_new)
    if not airborne:
        return _landed_ref(new, state, t_new, dt, motors_on=motors_on)
    return new


def step_ref(state, command, params, dt_s):
    dt = _check_dt(dt_s)
    t_new = state.t_s + dt
    g_vec = np.array([0.0, 0.0, G_MPS2])
    wind_now = wind_ned_mps(params.wind, state.t_s)
    v_old = state.velocity_ned_mps
    d_old = state.gust_offset_ned_mps
    v_ref_old = v_old - d_old
    if not command.motors_on:
        if state.landed:
            return _landed_ref(state, state, t_new, dt, motors_on=False)
        accel = g_vec - params.drag_per_s * (v_old - wind_now)
        return _integrate_ref(state, t_new, dt, accel, v_old + accel * dt, np.zeros(3),
                              state.roll_rad, state.pitch_rad, state.yaw_rate_rads, params,
                              motors_on=False)
    v_sp = _velocity_setpoint_ref(state, command, params)
    if state.landed and v_sp[2] >= 0.0:
        return _landed_ref(state, state, t_new, dt, motors_on=True)
    decay = np.array([math.exp(-dt / params.tau_xy_s)] * 2 + [math.exp(-dt / params.tau_z_s)])
    v_ref_lag = v_sp + (v_ref_old - v_sp) * decay
    a = (v_ref_lag - v_ref_old) / dt
    a_xy = math.hypot(a[0], a[1])
    if a_xy > params.max_accel_xy_mps2:
        a[:2] *= params.max_accel_xy_mps2 / a_xy
    a[2] = min(max(a[2], -params.max_accel_up_mps2), params.max_accel_down_mps2)
    drag = params.drag_per_s * (v_old - wind_now)
    f = a - g_vec + drag
    f_xy = math.hypot(f[0], f[1])
    f_xy_max = max(-f[2], 0.0) * math.tan(params.max_tilt_rad)
    if f_xy > f_xy_max:
        f[:2] *= f_xy_max / f_xy
        a[:2] = f[:2] - drag[:2]
    v_ref_new = v_ref_old + a * dt
    if params.wind is not None and params.wind.has_gusts:
        gust = _gust_ned_mps(params.wind, state.t_s)
        rate = params.drag_per_s + 1.0 / np.array([params.tau_xy_s, params.tau_xy_s, params.tau_z_s])
        target = params.drag_per_s * gust / rate
        d_new = target + (d_old - target) * np.exp(-rate * dt)
    else:
        d_new = np.zeros(3)
    v_new = v_ref_new + d_new
    accel = (v_new - v_old) / dt
    f_thrust = accel - g_vec + params.drag_per_s * (v_new - wind_ned_mps(params.wind, t_new))
    roll_target, pitch_target = _tilt_ref(f_thrust, state.yaw_rad, params.max_tilt_rad)
    k_att = 1.0 - math.exp(-dt / params.tau_attitude_s)
    roll = state.roll_rad + (roll_target - state.roll_rad) * k_att
    pitch = state.pitch_rad + (pitch_target - state.pitch_rad) * k_att
    if math.isfinite(command.yaw_rad):
        rate_sp = params.yaw_p_per_s * _wrap_pi(command.yaw_rad - state.yaw_rad)
    elif math.isfinite(command.yaw_rate_rads):
        rate_sp = command.yaw_rate_rads
    else:
        rate_sp = 0.0
    rate_sp = min(max(rate_sp, -params.max_yaw_rate_rads), params.max_yaw_rate_rads)
    yaw_rate = rate_sp + (state.yaw_rate_rads - rate_sp) * math.exp(-dt / params.tau_yaw_s)
    new = _integrate_ref(state, t_new, dt, accel, v_new, d_new, roll, pitch, yaw_rate, params,
                         motors_on=True)
    if new.position_ned_m[2] >= -params.ground_contact_m and v_new[2] >= 0.0 and v_sp[2] >= 0.0:
        return _landed_ref(new, state, t_new, dt, motors_on=True)
    return new


# ------------------------------------------------------------------ comparison


def _bits(state: MulticopterState) -> tuple:
    """Every field, floats by their bit patterns (so 0.0 ≠ −0.0 and NaN == NaN)."""
    out = []
    for v in (state.t_s, state.position_ned_m, state.velocity_ned_mps, state.accel_ned_mps2,
              state.roll_rad, state.pitch_rad, state.yaw_rad, state.roll_rate_rads,
              state.pitch_rate_rads, state.yaw_rate_rads, state.gust_offset_ned_mps):
        out.append(np.asarray(v, dtype=np.float64).tobytes())
    return (*out, state.landed, state.motors_on)


finite = st.floats(-30.0, 30.0, allow_nan=False)
maybe = st.one_of(st.just(math.nan), finite)
vec = st.tuples(finite, finite, finite)


@st.composite
def _commands(draw):
    kind = draw(st.sampled_from(["velocity", "hold", "mixed", "idle"]))
    if kind == "idle":
        return MulticopterCommand.idle()
    limits = {k: draw(st.one_of(st.just(math.nan), st.floats(0.0, 15.0)))
              for k in ("speed_limit_xy_mps", "speed_limit_up_mps", "speed_limit_down_mps")}
    if kind == "velocity":
        return MulticopterCommand(velocity_ned_mps=draw(vec), yaw_rate_rads=draw(maybe), **limits)
    if kind == "hold":
        return MulticopterCommand(position_ned_m=draw(vec), yaw_rad=draw(maybe), **limits)
    return MulticopterCommand(position_ned_m=draw(st.tuples(maybe, maybe, maybe)),
                              velocity_ned_mps=draw(st.tuples(maybe, maybe, maybe)),
                              yaw_rad=draw(maybe), yaw_rate_rads=draw(maybe), **limits)


@st.composite
def _states(draw):
    z = draw(st.one_of(st.just(0.0), st.floats(-60.0, 0.0)))
    landed = z == 0.0 and draw(st.booleans())
    return MulticopterState(
        t_s=draw(st.floats(0.0, 100.0)), position_ned_m=np.array([draw(finite), draw(finite), z]),
        velocity_ned_mps=np.array(draw(vec)), accel_ned_mps2=np.array(draw(vec)),
        roll_rad=draw(st.floats(-0.6, 0.6)), pitch_rad=draw(st.floats(-0.6, 0.6)),
        yaw_rad=draw(st.floats(-math.pi, math.pi)), yaw_rate_rads=draw(st.floats(-2.0, 2.0)),
        landed=landed, motors_on=draw(st.booleans()),
        gust_offset_ned_mps=np.array(draw(st.tuples(*[st.floats(-2.0, 2.0)] * 3))))


_GUSTY = MulticopterParams(wind=WindParams(mean_ned_mps=(2.0, -1.0, 0.0), gust_std_mps=1.5,
                                           gust_vertical_std_mps=0.5, seed=3))
_BREEZE = MulticopterParams(wind=WindParams(mean_ned_mps=(3.0, 1.0, 0.2)))
_PARAMS = st.sampled_from([MulticopterParams(), _GUSTY, _BREEZE])


@settings(max_examples=400, deadline=None)
@given(state=_states(), command=_commands(), params=_PARAMS,
       dt=st.sampled_from([1.0 / 180.0, 0.004, 0.01, 0.05]))
def test_float_step_is_bitwise_the_array_step(state, command, params, dt):
    assert _bits(step(state, command, params, dt)) == _bits(step_ref(state, command, params, dt))


def test_float_step_matches_over_a_flight():
    # given a take-off, a fast transit into the tilt and acceleration limits, a gusty hover and
    # a landing; when both versions fly it 180 Hz step by step; then every state is the same
    rng = np.random.default_rng(5)
    for params in (MulticopterParams(), _GUSTY):
        a = b = MulticopterState.on_ground(1.0, -2.0, 0.3)
        plan = ([MulticopterCommand.takeoff(1.0, -2.0, 10.0, 2.0)] * 900
                + [MulticopterCommand.velocity(rng.uniform(-12, 12, 3), 0.8) for _ in range(600)]
                + [MulticopterCommand.hold([5.0, 5.0, -8.0], 1.0)] * 600
                + [MulticopterCommand.land(5.0, 5.0, 1.0)] * 2400 + [MulticopterCommand.idle()] * 10)
        for cmd in plan:
            a, b = step(a, cmd, params, 1.0 / 180.0), step_ref(b, cmd, params, 1.0 / 180.0)
            assert _bits(a) == _bits(b)
        assert a.landed
