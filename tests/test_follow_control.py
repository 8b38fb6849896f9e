"""follow.control: PID invariants, the hard limits (property tests), the follow laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from follow.config import ControlParams, GeometryParams, LimitParams
from follow.control import (
    ControlError,
    FollowCommand,
    FollowController,
    Pid,
    PidGains,
    PidState,
    VehicleState,
    coast_prediction_unsure,
    coast_speed_scale,
    coast_steadiness,
    coast_stop_decel,
    limit_command,
    pid_step,
    search_yaw_offset,
    speed_trend,
    steady_motion,
    wrap_pi,
)

LIM = LimitParams()
EPS = 1e-9
anyfloat = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(-1e6, 1e6, allow_nan=False)


def level(pos=(0.0, 0.0, -8.0), yaw=0.0, h=8.0, gimbal=-0.5235987755982988):  # -30°
    return VehicleState(pos, yaw, h, (0.0, 0.0), gimbal)


# ---------------------------------------------------------------------------------------------
# PID


def test_pid_terms_add_up_to_the_output():
    g = PidGains(2.0, 0.5, 0.1)
    s = PidState()
    s, t = pid_step(g, s, 1.0, 0.0, 0.1)
    assert (t.p, t.i, t.d) == pytest.approx((2.0, 0.05, 0.0))  # no derivative on the first step
    s, t = pid_step(g, s, 1.0, 0.2, 0.1)
    assert t.d == pytest.approx(-0.1 * 0.2 / 0.1)
    assert t.output == pytest.approx(t.p + t.i + t.d)


def test_error_wraps_at_plus_minus_pi():
    g = PidGains(1.0, wrap=True)
    _, t = pid_step(g, PidState(), math.radians(179), math.radians(-179), 0.1)
    assert math.degrees(t.p) == pytest.approx(-2.0)


def test_derivative_wraps_when_the_measurement_crosses_pi():
    g = PidGains(0.0, kd=1.0, wrap=True)
    s = PidState(prev_measurement=math.radians(179))
    _, t = pid_step(g, s, 0.0, math.radians(-179), 0.1)
    assert math.degrees(t.d) == pytest.approx(-2.0 / 0.1)  # moved +2°, not −358°


def test_setpoint_step_gives_no_derivative_kick():
    g = PidGains(1.0, kd=5.0)
    s, _ = pid_step(g, PidState(), 0.0, 3.0, 0.05)
    s, t = pid_step(g, s, 100.0, 3.0, 0.05)
    assert t.d == 0.0 and t.output == pytest.approx(97.0)


def test_integral_stays_bounded_while_saturated_and_unwinds_at_once():
    g = PidGains(1.0, ki=1.0, out_min=-1.0, out_max=1.0, i_min=-0.5, i_max=0.5)
    s = PidState()
    for _ in range(1000):
        s, t = pid_step(g, s, 10.0, 0.0, 0.1)
        assert abs(s.integral) <= 0.5 + EPS and t.output <= 1.0
    # error reverses: the output leaves saturation on the first step (no wound-up integral)
    s, t = pid_step(g, s, -1.0, 0.0, 0.1)
    assert t.output < 0.0


def test_conditional_integration_freezes_the_integral_in_saturation():
    g = PidGains(5.0, ki=1.0, out_min=-1.0, out_max=1.0, i_min=-10, i_max=10)
    s = PidState()
    for _ in range(100):
        s, _ = pid_step(g, s, 1.0, 0.0, 0.1)
    assert s.integral == 0.0  # p alone saturates: integrating further would only wind up


def test_rate_limit_bounds_output_change_per_second():
    g = PidGains(100.0, out_min=-10, out_max=10, rate_limit=2.0)
    s = PidState()
    outs = []
    for _ in range(10):
        s, t = pid_step(g, s, 1.0, 0.0, 0.1)
        outs.append(t.output)
    assert np.allclose(np.diff([0.0] + outs), 0.2)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_non_positive_or_broken_dt_holds_the_output(dt):
    g = PidGains(1.0, ki=1.0, kd=1.0)
    s, t0 = pid_step(g, PidState(), 1.0, 0.0, 0.1)
    s2, t = pid_step(g, s, 5.0, -3.0, dt)
    assert s2 == s and t.output == t0.output


def test_huge_dt_restarts_derivative_and_caps_integration():
    g = PidGains(0.0, ki=1.0, kd=10.0, rate_limit=1.0, max_dt_s=0.5)
    s = PidState(prev_measurement=0.0)
    s, t = pid_step(g, s, 1.0, 50.0, 100.0)
    assert t.d == 0.0
    assert t.i == pytest.approx(-49.0 * 0.5)  # integrated over max_dt, not 100 s


def test_non_finite_inputs_raise_control_error():
    with pytest.raises(ControlError):
        pid_step(PidGains(1.0), PidState(), math.nan, 0.0, 0.1)
    with pytest.raises(ControlError):
        PidGains(1.0, out_min=2.0, out_max=1.0)


@given(
    st.lists(st.tuples(finite, finite, st.floats(-1.0, 2.0)), min_size=1, max_size=40),
    st.floats(0, 10), st.floats(0, 10), st.floats(0, 10), st.floats(0.01, 100), st.floats(0.01, 50),
    st.booleans(),
)
@settings(max_examples=150, deadline=None, derandomize=True)
def test_pid_output_never_leaves_its_limits(steps, kp, ki, kd, out_max, rate, wrap):
    g = PidGains(kp, ki, kd, -out_max, out_max, rate_limit=rate, wrap=wrap)
    pid = Pid(g)
    prev = 0.0
    for sp, meas, dt in steps:
        out = pid.step(sp, meas, dt)
        assert -out_max - EPS <= out <= out_max + EPS
        lo, hi = g.integral_limits
        assert lo - EPS <= pid.state.integral <= hi + EPS
        if math.isfinite(dt) and 0 < dt <= g.max_dt_s:
            assert abs(out - prev) <= rate * dt + 1e-6
        prev = out


def test_wrap_pi():
    assert wrap_pi(math.pi) == pytest.approx(-math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


# ---------------------------------------------------------------------------------------------
# Hard limits


def _check_limits(out: FollowCommand, vehicle: VehicleState, prev, lim=LIM, dt=math.nan):
    assert all(math.isfinite(v) for v in (out.vn_mps, out.ve_mps, out.vd_mps, out.yaw_rate_rads))
    assert out.horizontal_speed_mps <= lim.max_horizontal_speed_mps + 1e-9
    assert -out.vd_mps <= lim.max_climb_rate_mps + 1e-9
    assert out.vd_mps <= lim.max_descent_rate_mps + 1e-9
    assert abs(out.yaw_rate_rads) <= lim.max_yaw_rate_rads + 1e-9
    if not math.isnan(out.gimbal_pitch_rad):
        assert lim.gimbal_min_pitch_rad - 1e-9 <= out.gimbal_pitch_rad <= lim.gimbal_max_pitch_rad + 1e-9
    h = vehicle.height_agl_m
    if not math.isfinite(h):
        assert out.vd_mps == 0.0
    else:
        if h <= lim.min_height_m:
            assert out.vd_mps <= 0.0
        if h >= lim.max_height_m:
            assert out.vd_mps >= 0.0
    pn, pe, _ = vehicle.pos_ned_m
    if math.isfinite(pn) and math.isfinite(pe):
        r = math.hypot(pn - vehicle.home_ne_m[0], pe - vehicle.home_ne_m[1])
        if r >= lim.max_radius_m and r > 0:
            outward = (out.vn_mps * (pn - vehicle.home_ne_m[0]) + out.ve_mps * (pe - vehicle.home_ne_m[1])) / r
            assert outward <= 1e-9
    else:
        assert out.vn_mps == 0.0 and out.ve_mps == 0.0


vehicle_states = st.builds(
    VehicleState,
    st.tuples(st.one_of(st.floats(-200, 200), anyfloat), st.floats(-200, 200), st.floats(-100, 0)),
    st.floats(-4, 4),
    st.one_of(st.floats(-5, 200), anyfloat),
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    st.one_of(st.floats(-3, 3), anyfloat),
)
commands = st.builds(FollowCommand, anyfloat, anyfloat, anyfloat, anyfloat, anyfloat)


@given(commands, vehicle_states, st.one_of(st.none(), commands), st.one_of(anyfloat, st.floats(0.001, 1.0)))
@settings(max_examples=400, deadline=None, derandomize=True)
def test_no_limited_command_ever_exceeds_a_limit(cmd, vehicle, prev, dt):
    """Property: whatever the raw command, vehicle state, history and dt, the output obeys every
    hard limit (speed, climb, descent, yaw rate, gimbal range, height floor/ceiling, radius)."""
    if prev is not None:
        prev = limit_command(prev, vehicle, LIM)
    out = limit_command(cmd, vehicle, LIM, prev, dt)
    _check_limits(out, vehicle, prev)


@given(st.floats(0.0, 20.0), st.floats(1.0, 100.0), st.floats(0.0, 360.0), st.floats(0.5, 10.0))
@settings(max_examples=100, deadline=None, derandomize=True)
def test_limits_hold_for_any_configured_limit_values(vmax, radius, yaw_deg, climb):
    lim = LimitParams(max_horizontal_speed_mps=vmax, max_radius_m=radius,
                      max_yaw_rate_rads=math.radians(max(yaw_deg, 1.0)), max_climb_rate_mps=climb)
    v = VehicleState((radius, 0.0, -10.0), 0.0, 10.0)
    out = limit_command(FollowCommand(50.0, 50.0, -50.0, 50.0), v, lim)
    _check_limits(out, v, None, lim)


def test_at_the_radius_outward_velocity_is_removed_but_tangential_kept():
    lim = LimitParams(max_radius_m=50.0)
    v = VehicleState((50.0, 0.0, -10.0), 0.0, 10.0)  # exactly on the 50 m radius, north of home
    out = limit_command(FollowCommand(3.0, 2.0, 0.0, 0.0), v, lim)
    assert out.vn_mps == pytest.approx(0.0) and out.ve_mps == pytest.approx(2.0)
    assert "radius" in out.limited
    inward = limit_command(FollowCommand(-3.0, 0.0, 0.0, 0.0), v, lim)
    assert inward.vn_mps == -3.0


def test_near_the_height_floor_descent_slows_and_stops():
    out = limit_command(FollowCommand(vd_mps=0.7), VehicleState((0, 0, -3.5), 0, 3.5), LIM, brake_s=2.0)
    assert out.vd_mps == pytest.approx(0.25)
    out = limit_command(FollowCommand(vd_mps=0.7), VehicleState((0, 0, -2.0), 0, 2.0), LIM)
    assert out.vd_mps == 0.0


def test_acceleration_limit_ramps_the_velocity():
    v = level()
    prev = FollowCommand(0.0, 0.0)
    out = limit_command(FollowCommand(5.0, 0.0), v, LIM, prev, 0.1)
    assert out.vn_mps == pytest.approx(LIM.max_horizontal_accel_mps2 * 0.1)


def test_non_finite_command_becomes_zero_velocity():
    out = limit_command(FollowCommand(math.nan, math.inf, math.nan, math.nan), level(), LIM)
    assert (out.vn_mps, out.ve_mps, out.vd_mps, out.yaw_rate_rads) == (0.0, 0.0, 0.0, 0.0)
    assert "non_finite" in out.limited


# ---------------------------------------------------------------------------------------------
# Follow laws


def controller(**control):
    return FollowController(ControlParams(**control), LIM, GeometryParams())


def test_target_to_the_right_turns_right_and_target_far_closes_in():
    c = controller()
    v = level(yaw=0.0)
    cmd = c.step(v, (20.0, 5.0), (0.0, 0.0), 0.05)
    assert cmd.yaw_rate_rads > 0
    assert cmd.vn_mps > 0  # 20 m away, 8 m set: approach
    c2 = controller()
    too_close = c2.step(v, (3.0, 0.0), (0.0, 0.0), 0.05)
    assert too_close.vn_mps < 0


def test_feedforward_matches_a_target_at_the_set_distance():
    c = controller(distance_ki=0.0)
    v = level()
    cmd = None
    for _ in range(200):  # let the acceleration limit settle
        cmd = c.step(v, (8.0, 0.0), (1.5, 0.0), 0.05)
    assert cmd.vn_mps == pytest.approx(1.5, abs=1e-6)


def test_lateral_feedforward_can_be_turned_off():
    c = controller(distance_ki=0.0, lateral_feedforward=False)
    for _ in range(200):
        cmd = c.step(level(), (8.0, 0.0), (0.0, 1.0), 0.05)
    assert cmd.ve_mps == pytest.approx(0.0, abs=1e-9)
    c = controller(distance_ki=0.0)
    for _ in range(200):
        cmd = c.step(level(), (8.0, 0.0), (0.0, 1.0), 0.05)
    assert cmd.ve_mps == pytest.approx(1.0, abs=1e-6)


def test_height_hold_climbs_when_low():
    c = controller()
    cmd = c.step(level(h=5.0), (8.0, 0.0), (0.0, 0.0), 0.05)
    assert cmd.vd_mps < 0


def test_gimbal_pitches_down_when_the_target_is_below_the_image_centre():
    c = controller()
    v = level(gimbal=math.radians(-20))
    cmd = c.step(v, (8.0, 0.0), (0.0, 0.0), 0.05, elevation_ned_rad=math.radians(-40))
    assert cmd.gimbal_pitch_rad < math.radians(-20)


def test_fixed_camera_has_no_gimbal_command_and_derives_the_distance():
    cam = GeometryParams(mount="fixed", fixed_pitch_rad=math.radians(-45))
    c = FollowController(ControlParams(), LIM, cam)
    assert c.distance_setpoint_m(8.0) == pytest.approx(8.0 - 0.875)
    cmd = c.step(level(), (8.0, 0.0), (0.0, 0.0), 0.05)
    assert math.isnan(cmd.gimbal_pitch_rad)


def test_coasting_scales_the_horizontal_speed_down():
    full = controller().step(level(), (20.0, 0.0), (0.0, 0.0), 0.05)
    slow = controller().step(level(), (20.0, 0.0), (0.0, 0.0), 0.05, speed_scale=0.25)
    assert full.vn_mps > 0 and slow.vn_mps == pytest.approx(0.25 * full.vn_mps)


def test_hover_stays_put_but_keeps_the_camera_on_the_predicted_target():
    """Given a hold with the person predicted ahead-right and below the camera's aim, when the
    controller hovers, then it commands no horizontal velocity (braking within the
    acceleration limit from the previous command), turns right and tilts the gimbal down, and
    its distance loop does not run (nothing to wind up)."""
    c = controller()
    v = level(yaw=0.0, gimbal=math.radians(-10))
    moving = c.step(v, (20.0, 0.0), (1.5, 0.0), 0.05)
    assert moving.vn_mps > 0
    integral = c.distance.state.integral
    cmds = [c.step(v, (15.0, 6.0), (1.5, 0.0), 0.05, hover=True) for _ in range(100)]
    first = cmds[0]
    assert math.hypot(first.vn_mps - moving.vn_mps, first.ve_mps - moving.ve_mps) <= (
        LIM.max_horizontal_accel_mps2 * 0.05 + 1e-9)  # brakes, within the limit
    assert cmds[-1].vn_mps == pytest.approx(0.0, abs=1e-9) and cmds[-1].ve_mps == pytest.approx(0.0, abs=1e-9)
    assert all(cmd.yaw_rate_rads > 0 for cmd in cmds[5:])
    assert cmds[-1].gimbal_pitch_rad < math.radians(-10)
    assert c.distance.state.integral == integral


def test_approach_speed_lets_the_vehicle_stop_short_of_the_person_should_they_stop():
    """Given a person far ahead, when the distance loop asks for full speed, then the speed
    toward them is at most what brakes (at brake_decel) to a stop brake_margin inside the set
    distance, credited with the person's own stopping distance; a runner at the set distance
    is still matched."""
    for t_r in (0.0, 0.6):
        c = controller(distance_ki=0.0, brake_reaction_s=t_r)
        cp = c.control
        a = cp.brake_decel_mps2
        for dist, v_t in [(10.0, 0.0), (12.0, 4.5), (8.5, 1.0), (6.0, 0.0)]:
            cmd = None
            for _ in range(300):
                cmd = c.step(level(), (dist, 0.0), (v_t, 0.0), 0.05)
            room = max(dist - (cp.follow_distance_m - cp.brake_margin_m), 0.0)
            # stopping distance beyond the person's own, with t_r of reaction at the closing speed
            limit = -a * t_r + math.sqrt((a * t_r + v_t) ** 2 + 2 * a * room)
            assert cmd.vn_mps <= limit + 1e-9
            assert c.approach_speed_limit_mps(dist, cp.follow_distance_m, v_t) == pytest.approx(limit)
            assert (limit**2 - v_t**2) / (2 * a) + (limit - v_t) * t_r == pytest.approx(room, abs=1e-9)
        run = controller(distance_ki=0.0, brake_reaction_s=t_r)
        for _ in range(300):
            cmd = run.step(level(), (8.0, 0.0), (5.0, 0.0), 0.05)
        assert cmd.vn_mps == pytest.approx(5.0, abs=1e-6)  # not limited while matching a runner


@given(st.floats(0.0, 200.0), st.floats(1.0, 100.0), st.floats(-20.0, 20.0), st.floats(0.1, 20.0),
       st.floats(0.0, 4.5), st.floats(0.0, 100.0))
@settings(max_examples=300, deadline=None, derandomize=True)
def test_approach_limit_never_below_the_persons_speed_and_stops_within_the_room(
        dist, d_set, v_t, decel, t_r, margin):
    """Invariants of the braking limit for any configuration: it is never below the person's
    speed away (a runner is always matched), its stopping distance beyond the person's — with
    the reaction time at the closing speed — never exceeds the room, it grows with the room
    and shrinks with the reaction time."""
    c = controller(brake_decel_mps2=decel, brake_reaction_s=t_r, brake_margin_m=margin)
    v = c.approach_speed_limit_mps(dist, d_set, v_t)
    vt = max(v_t, 0.0)
    room = max(dist - max(d_set - margin, 1.0), 0.0)
    assert math.isfinite(v) and v >= vt - 1e-12
    assert (v**2 - vt**2) / (2 * decel) + (v - vt) * t_r <= room * (1 + 1e-9) + 1e-9
    assert c.approach_speed_limit_mps(dist + 1.0, d_set, v_t) >= v - 1e-9
    slower = controller(brake_decel_mps2=decel, brake_reaction_s=t_r + 0.5, brake_margin_m=margin)
    assert slower.approach_speed_limit_mps(dist, d_set, v_t) <= v + 1e-9


def test_backing_away_from_a_person_too_close_follows_the_square_root_law():
    """Given the person far inside the set distance, when the distance loop asks to back off
    at full speed, then the speed away is at most sqrt(2·a·e − (a/kp)²) (stops at the set
    distance at brake_decel), linear kp·e close to the set distance, and continuous between."""
    c = controller(distance_ki=0.0)
    cp = c.control
    a, kp = cp.brake_decel_mps2, cp.distance_kp
    for dist in (7.9, 6.0, 4.0, 2.0):
        cmd = None
        for _ in range(300):
            cmd = c.step(level(), (dist, 0.0), (0.0, 0.0), 0.05)
        e = cp.follow_distance_m - dist
        limit = kp * e if e <= a / kp**2 else math.sqrt(2 * a * e - (a / kp) ** 2)
        assert -cmd.vn_mps == pytest.approx(min(kp * e, limit), rel=1e-6)
    e0 = a / kp**2
    assert c.backoff_speed_limit_mps(e0 * (1 - 1e-9)) == pytest.approx(c.backoff_speed_limit_mps(e0 * (1 + 1e-9)))
    assert c.backoff_speed_limit_mps(-1.0) == 0.0


def test_coast_speed_scale_decays_from_one():
    assert coast_speed_scale(0.0, 1.0) == 1.0 and coast_speed_scale(math.nan, 1.0) == 1.0
    assert coast_speed_scale(1.0, 1.0) == pytest.approx(math.exp(-1.0))
    assert coast_speed_scale(2.0, 1.0) < coast_speed_scale(1.0, 1.0)


def test_coast_keeps_full_speed_only_while_the_prediction_is_precise():
    assert not coast_prediction_unsure(1.0, 4.0) and not coast_prediction_unsure(4.0, 4.0)
    assert coast_prediction_unsure(4.01, 4.0)
    assert coast_prediction_unsure(math.nan, 4.0) and coast_prediction_unsure(math.inf, 4.0)
    assert coast_prediction_unsure(0.5, 0.0)  # 0: decay from the start of the coast


def test_steady_motion_needs_every_velocity_near_the_mean():
    walk = [(1.4 + 0.05 * math.sin(k), 0.02 * k / 30) for k in range(30)]
    assert steady_motion(walk, 0.5)
    slowing = [(4.4 - 0.06 * k, -2.0) for k in range(30)]  # a runner slowing 4.4 -> 2.6 m/s in 1 s
    assert not steady_motion(slowing, 0.5)
    turning = [(1.4 * math.cos(k / 20), 1.4 * math.sin(k / 20)) for k in range(30)]  # 85° in 1 s
    assert not steady_motion(turning, 0.5)
    assert not steady_motion([], 0.5) and not steady_motion([(1.0, 0.0)], 0.5)
    assert not steady_motion([(1.0, 0.0), (math.nan, 0.0)], 0.5)


def _history(vel_at, t0=10.0, t1=12.0, fps=30.0):
    n = int(round((t1 - t0) * fps)) + 1
    return [(t0 + k / fps, *vel_at(t0 + k / fps)) for k in range(n)]


def test_coast_steadiness_lets_a_walker_who_just_turned_coast_long_but_not_a_runner():
    """(steady, recent) before a loss at t = 12 s: steady over the 1 s window; or steady only
    over the last 0.4 s and at walking pace — a person who turned a corner just before going
    behind it."""
    args = dict(window_s=1.0, tolerance_mps=0.5, recent_s=0.4, recent_max_mps=2.0)

    def turned(speed, at_s):  # north, then east from at_s on (a 90° corner)
        return lambda t: (speed, 0.0) if t < at_s else (0.0, speed)

    walk = _history(lambda t: (1.4, 0.05 * math.sin(7 * t)))
    assert coast_steadiness(walk, 12.0, **args) == (True, False)
    corner = _history(turned(1.4, 11.4))  # turned 0.6 s before the end
    assert coast_steadiness(corner, 12.0, **args) == (False, True)
    run = _history(turned(4.2, 11.4))
    assert coast_steadiness(run, 12.0, **args) == (False, False)  # too fast for "recent"
    late = _history(turned(1.4, 11.8))  # turned inside the last 0.4 s: nothing steady
    assert coast_steadiness(late, 12.0, **args) == (False, False)
    # off, or a walker still turning: nothing
    assert coast_steadiness(corner, 12.0, **{**args, "recent_s": 0.0}) == (False, False)
    curving = _history(lambda t: (1.4 * math.cos(2 * t), 1.4 * math.sin(2 * t)))  # 115°/s
    assert coast_steadiness(curving, 12.0, **args) == (False, False)
    # only samples up to t_end count (the coast starts from before the frames losing the person)
    assert coast_steadiness(corner, 11.3, **args) == (True, False)
    assert coast_steadiness([], 12.0, **args) == (False, False)
    assert coast_steadiness([(11.9, 1.0, 0.0)], 12.0, **args) == (False, False)


def test_coast_steadiness_does_not_call_a_person_who_is_slowing_to_a_stop_steady():
    """A person braking at 2 m/s² (2.8 m/s down to 1.2 m/s at the loss, about to stand still
    behind the occluder) spreads their velocities by only ±0.4 m/s over the last 0.4 s and
    passed the *recent* test; their speed falling over those 0.4 s now rules both tests out.
    A walker who turned a corner at an even pace is still *recent*; a steady walker, one easing
    off at 0.5 m/s² and one whose estimated speed wobbles by ±0.35 m/s (−1.2 m/s² over the
    last 0.4 s, as a walker's estimate at 320×240 does) are still steady."""
    args = dict(window_s=1.0, tolerance_mps=0.5, recent_s=0.4, recent_max_mps=2.0)
    braking = _history(lambda t: (max(0.0, 2.8 - 2.0 * max(0.0, t - 11.2)), 0.0))
    assert coast_steadiness(braking, 12.0, **args) == (False, True)  # the old verdict
    assert coast_steadiness(braking, 12.0, **args, max_decel_mps2=1.5) == (False, False)
    assert speed_trend(braking, 12.0, 0.4) == pytest.approx(-2.0)
    corner = _history(lambda t: (1.4, 0.0) if t < 11.4 else (0.0, 1.4))
    assert coast_steadiness(corner, 12.0, **args, max_decel_mps2=1.5) == (False, True)
    walk = _history(lambda t: (1.4, 0.05 * math.sin(7 * t)))
    assert coast_steadiness(walk, 12.0, **args, max_decel_mps2=1.5) == (True, False)
    gentle = _history(lambda t: (1.6 - 0.5 * (t - 10.0), 0.0))  # easing off at 0.5 m/s²
    assert coast_steadiness(gentle, 12.0, **args, max_decel_mps2=1.5) == (True, False)
    # the estimate's speed of a walker wobbling ±0.35 m/s, falling most steeply 0.1 s before the end
    wobble = _history(lambda t: (1.4 + 0.35 * math.sin(4.0 * (t - 12.0) + math.pi + 0.4), 0.0))
    assert -1.5 < speed_trend(wobble, 12.0, 0.4) < -1.1
    assert coast_steadiness(wobble, 12.0, **args, max_decel_mps2=1.5) == (True, False)
    assert speed_trend([], 12.0, 0.4) == 0.0
    assert speed_trend([(11.9, 1.0, 0.0), (11.9, 2.0, 0.0)], 12.0, 0.4) == 0.0


@given(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=2, max_size=40),
       st.floats(0.0, 5.0), st.floats(-10, 10), st.floats(-10, 10))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_steady_motion_is_invariant_to_a_common_velocity(vels, tol, dn, de):
    """Steadiness is about the change of the motion, not its speed: adding the same velocity
    to every sample changes nothing (up to rounding at the tolerance), and a larger tolerance
    never makes a steady target unsteady."""
    base = steady_motion(vels, tol)
    v = np.asarray(vels)
    spread = float(np.max(np.hypot(*(v - v.mean(axis=0)).T)))
    assume(abs(spread - tol) > 1e-6)
    assert steady_motion([(a + dn, b + de) for a, b in vels], tol) == base
    if base:
        assert steady_motion(vels, tol + 1.0)


def test_unknown_target_gives_a_hover():
    c = controller()
    cmd = c.step(level(), (math.nan, 0.0), (0.0, 0.0), 0.05)
    assert (cmd.vn_mps, cmd.ve_mps, cmd.vd_mps, cmd.yaw_rate_rads) == (0.0, 0.0, 0.0, 0.0)


@given(
    vehicle_states,
    st.tuples(anyfloat, anyfloat), st.tuples(anyfloat, anyfloat),
    st.lists(st.floats(-0.1, 1.0), min_size=1, max_size=10),
    anyfloat, anyfloat, st.floats(-1, 2),
)
@settings(max_examples=150, deadline=None, derandomize=True)
def test_follow_controller_output_always_within_limits(vehicle, tpos, tvel, dts, bearing, elev, scale):
    assume(math.isfinite(vehicle.yaw_rad))
    c = controller()
    for dt in dts:
        out = c.step(vehicle, tpos, tvel, dt, bearing_ned_rad=bearing, elevation_ned_rad=elev,
                     speed_scale=scale)
        _check_limits(out, vehicle, None)
        assert set(out.terms) == {"yaw", "distance", "height", "gimbal"} or out.terms == {}


# ---------------------------------------------------------------------------------------------
# search sweep


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_the_search_sweep_looks_near_the_reference_first_then_everywhere_once(direction):
    """Given a 45° sweep at 30°/s, the heading swings 45° toward the given side, back across to
    45° on the other, then on round the rest of the turn and back to the reference, where it
    ends; it moves at the sweep rate and is continuous (no jumps but the ±180° wrap)."""
    sweep, rate = math.radians(45.0), math.radians(30.0)
    total = (2 * math.pi + 2 * sweep) / rate
    ts = np.arange(0.0, total + 1.0, 0.01)
    offs = np.array([search_yaw_offset(t, sweep, rate, direction) for t in ts])
    assert offs[0] == 0.0
    assert search_yaw_offset(sweep / rate, sweep, rate, direction) == pytest.approx(direction * sweep)
    assert search_yaw_offset(3 * sweep / rate, sweep, rate, direction) == pytest.approx(-direction * sweep)
    assert search_yaw_offset(total - sweep / rate, sweep, rate, direction) == pytest.approx(direction * sweep)
    assert search_yaw_offset(total, sweep, rate, direction) == pytest.approx(0.0, abs=1e-12)
    assert search_yaw_offset(total + 50.0, sweep, rate, direction) == pytest.approx(0.0, abs=1e-12)  # it ends
    steps = np.array([wrap_pi(b - a) for a, b in zip(offs[:-1], offs[1:], strict=True)])
    assert np.all(np.abs(steps) <= rate * 0.01 + 1e-9)  # at the sweep rate, no jumps
    # first toward the given side
    assert np.sign(search_yaw_offset(0.5, sweep, rate, direction)) == direction
    # every bearing is looked at (within a degree)
    seen = np.degrees(offs) % 360.0
    assert np.all(np.histogram(seen, bins=360, range=(0.0, 360.0))[0] > 0)
    # the sector around the reference comes first: ±45° within the first three swing lengths
    early = np.degrees(offs[ts <= 3 * sweep / rate + 1e-9])
    assert early.min() == pytest.approx(-45.0, abs=0.5) and early.max() == pytest.approx(45.0, abs=0.5)


def test_the_search_sweep_with_no_rate_or_time_stays_at_the_reference():
    assert search_yaw_offset(5.0, 1.0, 0.0, 1.0) == 0.0
    assert search_yaw_offset(math.nan, 1.0, 0.5, 1.0) == 0.0
    assert search_yaw_offset(-3.0, 1.0, 0.5, -1.0) == 0.0


def test_search_hovers_holds_height_and_turns_toward_the_sweep_heading():
    """Given a vehicle moving and a little low, when it searches toward a heading to its left,
    then it brakes to a hover within the acceleration limit, climbs back toward the follow
    height, turns left within the yaw-rate limit, and tilts the camera to where a person at the
    set distance would be."""
    c = controller()
    v = level(yaw=0.0, h=7.0, gimbal=math.radians(-5))
    moving = c.step(v, (20.0, 0.0), (1.5, 0.0), 0.05)
    cmds = [c.search(v, math.radians(-90.0), 0.05) for _ in range(100)]
    first = cmds[0]
    assert math.hypot(first.vn_mps - moving.vn_mps, first.ve_mps - moving.ve_mps) <= (
        LIM.max_horizontal_accel_mps2 * 0.05 + 1e-9)
    assert cmds[-1].vn_mps == pytest.approx(0.0, abs=1e-9) and cmds[-1].ve_mps == pytest.approx(0.0, abs=1e-9)
    assert all(cmd.vd_mps < 0 for cmd in cmds[5:])  # climbing back to the follow height
    assert all(-LIM.max_yaw_rate_rads - 1e-9 <= cmd.yaw_rate_rads < 0 for cmd in cmds[5:])
    assert cmds[-1].gimbal_pitch_rad < math.radians(-5)  # tilting down toward the set distance
    # an unknown heading or position: a plain hold
    assert controller().search(v, math.nan, 0.05).yaw_rate_rads == pytest.approx(0.0, abs=1e-9)
    lost = VehicleState((math.nan, 0.0, -8.0), 0.0, 8.0)
    assert controller().search(lost, 0.3, 0.05).yaw_rate_rads == pytest.approx(0.0, abs=1e-9)


def test_search_tilts_the_camera_to_the_search_distance_never_nearer_than_the_set_distance():
    # 8 m up, the camera 30 deg down (aimed at a person about 12 m away): a search at 12 m
    # hardly moves it, one at the set distance (8 m) tilts it further down; a search distance
    # under the set distance is the set distance
    v = level(yaw=0.0, h=8.0, gimbal=math.radians(-30.0))

    def tilt(distance_m):
        return controller().search(v, 0.0, 0.05, distance_m=distance_m).gimbal_pitch_rad

    at_set = tilt(math.nan)
    assert at_set < math.radians(-31.0) < tilt(12.0) < math.radians(-29.0)
    assert tilt(4.0) == pytest.approx(at_set, abs=1e-12)


def test_behind_term_moves_the_vehicle_across_the_line_of_sight_toward_the_point_behind_the_person():
    # the person 8 m east of the vehicle walks north: the point behind them is 8 m south of
    # them, so the vehicle is sent south (across its line of sight, which points east)
    c = controller(behind_gain=0.2, behind_max_mps=2.0, behind_min_speed_mps=0.5, behind_deadband_rad=0.0)
    v = c.behind_velocity(np.array([0.0, 8.0]), np.array([0.0, 1.0]), np.array([2.0, 0.0]), 8.0)
    assert v == pytest.approx([-0.2 * 8.0, 0.0])
    # capped at behind_max_mps, still across the line of sight
    c = controller(behind_gain=1.0, behind_max_mps=2.0, behind_min_speed_mps=0.5, behind_deadband_rad=0.0)
    v = c.behind_velocity(np.array([0.0, 8.0]), np.array([0.0, 1.0]), np.array([2.0, 0.0]), 8.0)
    assert v == pytest.approx([-2.0, 0.0])
    # already behind (the person walks straight away): nothing
    assert c.behind_velocity(np.array([8.0, 0.0]), np.array([1.0, 0.0]), np.array([1.5, 0.0]), 8.0) \
        == pytest.approx([0.0, 0.0], abs=1e-12)
    # a standing or slow person has no "behind"; between the minimum and twice it, faded in
    assert c.behind_velocity(np.array([0.0, 8.0]), np.array([0.0, 1.0]), np.array([0.4, 0.0]), 8.0) \
        == pytest.approx([0.0, 0.0])
    c = controller(behind_gain=0.1, behind_max_mps=5.0, behind_min_speed_mps=0.5, behind_deadband_rad=0.0)
    half = c.behind_velocity(np.array([0.0, 8.0]), np.array([0.0, 1.0]), np.array([0.75, 0.0]), 8.0)
    assert half == pytest.approx([-0.5 * 0.1 * 8.0, 0.0])
    # the dead band: 90° round from behind with a 45° band, half the term; 30° round, none
    c = controller(behind_gain=0.1, behind_max_mps=5.0, behind_min_speed_mps=0.5,
                   behind_deadband_rad=math.radians(45.0))
    v = c.behind_velocity(np.array([0.0, 8.0]), np.array([0.0, 1.0]), np.array([2.0, 0.0]), 8.0)
    assert v == pytest.approx([-0.5 * 0.1 * 8.0, 0.0])
    rel = 8.0 * np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    assert c.behind_velocity(rel, rel / 8.0, np.array([2.0, 0.0]), 8.0) == pytest.approx([0.0, 0.0])
    # off (gain 0): the step's command is the plain distance-keeping one
    off, on = controller(distance_ki=0.0), controller(distance_ki=0.0, behind_gain=0.3)
    for _ in range(200):
        a = off.step(level(), (0.0, 8.0), (1.5, 0.0), 0.05)
        b = on.step(level(), (0.0, 8.0), (1.5, 0.0), 0.05)
    assert a.vn_mps == pytest.approx(1.5, abs=1e-6)  # feed-forward only
    assert b.vn_mps < a.vn_mps - 0.5  # slower north than the person: falling in behind


def test_coast_stop_decel_is_the_rate_a_person_was_slowing_at_when_lost():
    """A runner slowing from 3.4 m/s at 2 m/s² up to the loss at t = 12 s reads about 2 m/s²
    over the last 0.8 s (the frames the roll-back leaves out included); a steady walker, one
    slowing gently, a runner who speeds up, or the rule off (threshold 0): 0."""
    slowing = _history(lambda t: (max(3.4 - 2.0 * max(t - 11.2, 0.0), 0.0), 0.0))
    assert coast_stop_decel(slowing, 12.0, 0.8, 1.5) == pytest.approx(2.0, abs=0.05)
    assert coast_stop_decel(slowing, 12.0, 0.8, 0.0) == 0.0
    gently = _history(lambda t: (3.4 - 1.0 * max(t - 11.2, 0.0), 0.0))
    assert coast_stop_decel(gently, 12.0, 0.8, 1.5) == 0.0
    walk = _history(lambda t: (1.4, 0.05 * math.sin(7 * t)))
    assert coast_stop_decel(walk, 12.0, 0.8, 1.5) == 0.0
    speeding = _history(lambda t: (1.0 + 2.0 * max(t - 11.2, 0.0), 0.0))
    assert coast_stop_decel(speeding, 12.0, 0.8, 1.5) == 0.0
    # only samples up to t_end, and an empty history: 0
    assert coast_stop_decel(slowing, 11.2, 0.8, 1.5) == 0.0
    assert coast_stop_decel([], 12.0, 0.8, 1.5) == 0.0
