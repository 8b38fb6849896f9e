"""Kinematic multicopter and gimbal: step responses, limits, ground contact, wind."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.vehicle import (
    G_MPS2,
    Gimbal,
    GimbalCommand,
    GimbalParams,
    GimbalState,
    Multicopter,
    MulticopterCommand,
    MulticopterParams,
    MulticopterState,
    VehicleModelError,
    WindParams,
    camera_rotation_ned,
    euler_to_rotation,
    step,
    step_gimbal,
    tilt_rad,
    wind_ned_mps,
)

DT = 0.01
HOVER = MulticopterState.hovering([0.0, 0.0, -20.0])


def run(state, command, params, seconds, dt=DT):
    states = [state]
    for _ in range(int(round(seconds / dt))):
        state = step(state, command, params, dt)
        states.append(state)
    return states


# --------------------------------------------------------------- step responses


def test_horizontal_velocity_reaches_63_percent_of_a_small_step_after_one_time_constant():
    params = MulticopterParams()
    states = run(HOVER, MulticopterCommand.velocity([0.5, 0.0, 0.0]), params, params.tau_xy_s)
    # Exact discretisation of a first-order lag: v(tau) = 0.5 (1 - 1/e).
    assert states[-1].velocity_ned_mps[0] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=0.02)
    assert states[-1].velocity_ned_mps[1] == 0.0


def test_vertical_velocity_reaches_63_percent_of_a_small_step_after_one_time_constant():
    params = MulticopterParams()
    states = run(HOVER, MulticopterCommand.velocity([0.0, 0.0, 0.4]), params, params.tau_z_s)
    assert states[-1].velocity_ned_mps[2] == pytest.approx(0.4 * (1 - math.exp(-1)), rel=0.02)


def test_step_response_does_not_depend_much_on_the_step_size():
    params = MulticopterParams()
    cmd = MulticopterCommand.velocity([1.0, -0.5, 0.3], yaw_rate_rads=0.2)
    fine = run(HOVER, cmd, params, 2.0, dt=0.005)[-1]
    coarse = run(HOVER, cmd, params, 2.0, dt=0.05)[-1]
    np.testing.assert_allclose(fine.velocity_ned_mps, coarse.velocity_ned_mps, atol=0.02)
    np.testing.assert_allclose(fine.position_ned_m, coarse.position_ned_m, atol=0.05)
    assert fine.yaw_rad == pytest.approx(coarse.yaw_rad, abs=0.01)


def test_velocity_settles_on_the_setpoint():
    states = run(HOVER, MulticopterCommand.velocity([3.0, 4.0, -1.0]), MulticopterParams(), 10.0)
    np.testing.assert_allclose(states[-1].velocity_ned_mps, [3.0, 4.0, -1.0], atol=1e-3)


# --------------------------------------------------------------- limits


def test_horizontal_speed_never_exceeds_its_limit():
    params = MulticopterParams(max_speed_xy_mps=6.0)
    states = run(HOVER, MulticopterCommand.velocity([30.0, 30.0, 0.0]), params, 10.0)
    speeds = [math.hypot(*s.velocity_ned_mps[:2]) for s in states]
    assert max(speeds) <= 6.0 + 1e-9
    assert speeds[-1] == pytest.approx(6.0, abs=1e-3)


def test_climb_and_descent_rates_never_exceed_their_limits():
    params = MulticopterParams(max_speed_up_mps=2.0, max_speed_down_mps=1.0)
    up = run(HOVER, MulticopterCommand.velocity([0.0, 0.0, -9.0]), params, 5.0)
    down = run(HOVER, MulticopterCommand.velocity([0.0, 0.0, 9.0]), params, 5.0)
    assert min(s.velocity_ned_mps[2] for s in up) >= -2.0 - 1e-9
    assert up[-1].velocity_ned_mps[2] == pytest.approx(-2.0, abs=1e-3)
    assert max(s.velocity_ned_mps[2] for s in down) <= 1.0 + 1e-9
    assert down[-1].velocity_ned_mps[2] == pytest.approx(1.0, abs=1e-3)


def test_horizontal_acceleration_is_clipped_and_the_limit_is_reached():
    params = MulticopterParams(max_accel_xy_mps2=2.0)
    states = run(HOVER, MulticopterCommand.velocity([10.0, 0.0, 0.0]), params, 3.0)
    accels = [math.hypot(*s.accel_ned_mps2[:2]) for s in states]
    assert max(accels) <= 2.0 + 1e-9
    assert max(accels) == pytest.approx(2.0, rel=1e-6)
    # Accel-limited phase: v grows linearly at the limit.
    assert states[100].velocity_ned_mps[0] == pytest.approx(2.0, rel=0.01)


def test_tilt_never_exceeds_its_limit_and_reaches_it_on_a_hard_manoeuvre():
    params = MulticopterParams(max_tilt_rad=math.radians(15.0), max_accel_xy_mps2=15.0)
    states = run(HOVER, MulticopterCommand.velocity([12.0, -12.0, 0.0]), params, 6.0)
    tilts = [tilt_rad(s.roll_rad, s.pitch_rad) for s in states]
    assert max(tilts) <= math.radians(15.0) + 1e-6
    assert max(tilts) >= math.radians(14.5)


def test_yaw_rate_follows_its_setpoint_with_lag_and_is_clipped():
    params = MulticopterParams()
    small = run(HOVER, MulticopterCommand.velocity([0, 0, 0], yaw_rate_rads=0.3), params, params.tau_yaw_s)
    assert small[-1].yaw_rate_rads == pytest.approx(0.3 * (1 - math.exp(-1)), rel=0.02)
    big = run(HOVER, MulticopterCommand.velocity([0, 0, 0], yaw_rate_rads=5.0), params, 2.0)
    assert max(s.yaw_rate_rads for s in big) <= params.max_yaw_rate_rads + 1e-12
    assert big[-1].yaw_rate_rads == pytest.approx(params.max_yaw_rate_rads, rel=1e-4)
    assert all(-math.pi <= s.yaw_rad < math.pi for s in big)


def test_heading_command_turns_the_short_way_across_the_wrap():
    start = dataclasses.replace(HOVER, yaw_rad=math.radians(170.0))
    states = run(start, MulticopterCommand.hold([0, 0, -20], yaw_rad=math.radians(-170.0)),
                 MulticopterParams(), 5.0)
    assert states[5].yaw_rate_rads > 0.0          # clockwise through 180°
    assert math.degrees(states[-1].yaw_rad) == pytest.approx(-170.0, abs=0.1)


# --------------------------------------------------------------- attitude from acceleration


def test_accelerating_north_pitches_nose_down_and_east_rolls_right():
    params = MulticopterParams()
    north = run(HOVER, MulticopterCommand.velocity([3.0, 0.0, 0.0]), params, 0.3)[-1]
    east = run(HOVER, MulticopterCommand.velocity([0.0, 3.0, 0.0]), params, 0.3)[-1]
    assert north.pitch_rad < -math.radians(5) and abs(north.roll_rad) < 1e-9
    assert east.roll_rad > math.radians(5) and abs(east.pitch_rad) < 1e-9


def test_tilt_matches_the_acceleration_it_produces():
    # Facing east, accelerating east: thrust tilts forward by atan(a/g).
    params = MulticopterParams(drag_per_s=0.0, tau_attitude_s=0.01)
    start = dataclasses.replace(HOVER, yaw_rad=math.pi / 2)
    s = run(start, MulticopterCommand.velocity([0.0, 20.0, 0.0]), params, 0.5)[-1]
    a_east = s.accel_ned_mps2[1]
    assert a_east == pytest.approx(params.max_accel_xy_mps2, rel=1e-6)
    assert s.pitch_rad == pytest.approx(-math.atan(a_east / G_MPS2), abs=1e-4)
    assert s.roll_rad == pytest.approx(0.0, abs=1e-9)


def test_steady_forward_flight_leans_into_the_drag():
    params = MulticopterParams()
    s = run(HOVER, MulticopterCommand.velocity([5.0, 0.0, 0.0]), params, 15.0)[-1]
    assert s.pitch_rad == pytest.approx(-math.atan(params.drag_per_s * 5.0 / G_MPS2), abs=1e-4)


def test_hovering_in_a_steady_wind_leans_into_it_and_holds_position():
    wind = WindParams(mean_ned_mps=(0.0, -4.0, 0.0))           # air moving west
    params = MulticopterParams(wind=wind)
    s = run(HOVER, MulticopterCommand.hold([0.0, 0.0, -20.0]), params, 10.0)[-1]
    np.testing.assert_allclose(s.position_ned_m, [0.0, 0.0, -20.0], atol=1e-6)
    # To hold against a westward drag the thrust leans east: roll right (positive).
    assert s.roll_rad == pytest.approx(math.atan(params.drag_per_s * 4.0 / G_MPS2), abs=1e-4)


# --------------------------------------------------------------- ground


def test_a_full_speed_descent_lands_without_going_below_the_ground():
    params = MulticopterParams()
    start = MulticopterState.hovering([0.0, 0.0, -5.0])
    states = run(start, MulticopterCommand.velocity([0.0, 0.0, 10.0]), params, 8.0)
    assert max(s.position_ned_m[2] for s in states) <= 0.0
    assert states[-1].landed
    np.testing.assert_array_equal(states[-1].velocity_ned_mps, 0.0)
    assert states[-1].roll_rad == 0.0 and states[-1].pitch_rad == 0.0


def test_motors_off_in_the_air_falls_to_the_ground_and_stops_there():
    start = MulticopterState.hovering([0.0, 0.0, -10.0])
    states = run(start, MulticopterCommand.idle(), MulticopterParams(), 3.0)
    assert max(s.position_ned_m[2] for s in states) <= 0.0
    assert max(s.velocity_ned_mps[2] for s in states) > 5.0       # it really fell
    assert states[-1].landed and states[-1].position_ned_m[2] == 0.0


def test_a_landed_vehicle_stays_put_until_told_to_climb():
    params = MulticopterParams()
    ground = MulticopterState.on_ground(3.0, 4.0, yaw_rad=1.0)
    states = run(ground, MulticopterCommand.velocity([2.0, 0.0, 0.0], yaw_rate_rads=0.5), params, 2.0)
    assert all(s.landed for s in states)
    np.testing.assert_array_equal(states[-1].position_ned_m, [3.0, 4.0, 0.0])
    assert states[-1].yaw_rad == 1.0
    climbing = run(states[-1], MulticopterCommand.velocity([0.0, 0.0, -1.0]), params, 1.0)[-1]
    assert not climbing.landed and climbing.height_m > 0.3


def test_take_off_to_a_height_then_land_where_it_hovered():
    params = MulticopterParams()
    ground = MulticopterState.on_ground()
    up = run(ground, MulticopterCommand.takeoff(0.0, 0.0, 10.0, climb_mps=1.5), params, 15.0)
    assert max(-s.velocity_ned_mps[2] for s in up) <= 1.5 + 1e-9
    assert max(-s.velocity_ned_mps[2] for s in up) == pytest.approx(1.5, abs=0.01)
    assert up[-1].height_m == pytest.approx(10.0, abs=0.01)
    down = run(up[-1], MulticopterCommand.land(0.0, 0.0, descent_mps=0.7), params, 16.0)
    assert max(s.velocity_ned_mps[2] for s in down) <= 0.7 + 1e-9
    assert down[-1].landed and np.allclose(down[-1].position_ned_m, 0.0, atol=1e-6)


def test_position_hold_converges_on_a_target_without_overshooting_the_speed_limit():
    params = MulticopterParams()
    cmd = MulticopterCommand.hold([30.0, -40.0, -10.0], speed_limit_xy_mps=5.0)
    states = run(HOVER, cmd, params, 40.0)
    assert max(math.hypot(*s.velocity_ned_mps[:2]) for s in states) <= 5.0 + 1e-9
    np.testing.assert_allclose(states[-1].position_ned_m, [30.0, -40.0, -10.0], atol=0.01)


# --------------------------------------------------------------- wind


def test_gusts_are_deterministic_for_a_seed_and_differ_between_seeds():
    a = MulticopterParams(wind=WindParams(gust_std_mps=1.5, seed=7))
    b = MulticopterParams(wind=WindParams(gust_std_mps=1.5, seed=8))
    cmd = MulticopterCommand.hold([0.0, 0.0, -20.0])
    run_a1 = run(HOVER, cmd, a, 5.0)[-1]
    run_a2 = run(HOVER, cmd, a, 5.0)[-1]
    run_b = run(HOVER, cmd, b, 5.0)[-1]
    np.testing.assert_array_equal(run_a1.position_ned_m, run_a2.position_ned_m)
    assert run_a1.roll_rad == run_a2.roll_rad
    assert not np.allclose(run_a1.position_ned_m, run_b.position_ned_m, atol=1e-3)


def test_gust_statistics_match_the_requested_standard_deviation():
    wind = WindParams(gust_std_mps=2.0, gust_vertical_std_mps=0.5, gust_period_s=2.0, seed=3)
    t = np.arange(0.0, 4000.0, 0.25)
    w = np.array([wind_ned_mps(wind, ti) for ti in t])
    std = w.std(axis=0)
    np.testing.assert_allclose(std, [2.0, 2.0, 0.5], rtol=0.15)
    np.testing.assert_allclose(w.mean(axis=0), 0.0, atol=0.15)


def test_gusts_push_a_hovering_vehicle_about_but_position_hold_keeps_it_near():
    params = MulticopterParams(wind=WindParams(gust_std_mps=2.0, seed=1))
    states = run(HOVER, MulticopterCommand.hold([0.0, 0.0, -20.0]), params, 60.0, dt=0.02)
    offsets = np.array([s.position_ned_m - HOVER.position_ned_m for s in states])
    drift = np.linalg.norm(offsets[:, :2], axis=1)
    assert drift.max() > 0.05           # the gusts do move it
    assert drift.max() < 2.0            # and the controller holds it
    assert max(tilt_rad(s.roll_rad, s.pitch_rad) for s in states) > math.radians(1.0)


# --------------------------------------------------------------- bad input


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf, 2.0])
def test_bad_time_steps_are_rejected_with_a_clear_error(dt):
    with pytest.raises(VehicleModelError, match="dt_s"):
        step(HOVER, MulticopterCommand.velocity([0, 0, 0]), MulticopterParams(), dt)
    with pytest.raises(VehicleModelError, match="dt_s"):
        step_gimbal(GimbalState(), GimbalCommand(), GimbalParams(), dt)


def test_bad_commands_and_parameters_name_the_problem():
    with pytest.raises(VehicleModelError, match="velocity_ned_mps must have shape"):
        MulticopterCommand.velocity([1.0, 2.0])
    with pytest.raises(VehicleModelError, match="finite or NaN"):
        MulticopterCommand.velocity([math.inf, 0.0, 0.0])
    with pytest.raises(VehicleModelError, match="yaw_rate_rads"):
        MulticopterCommand.velocity([0.0, 0.0, 0.0], yaw_rate_rads=math.inf)
    with pytest.raises(VehicleModelError, match="tau_xy_s must be > 0"):
        MulticopterParams(tau_xy_s=0.0)
    with pytest.raises(VehicleModelError, match="max_accel_down_mps2"):
        MulticopterParams(max_accel_down_mps2=12.0)
    with pytest.raises(VehicleModelError, match="gust_std_mps must be >= 0"):
        WindParams(gust_std_mps=-1.0)
    with pytest.raises(VehicleModelError, match="take-off height"):
        MulticopterCommand.takeoff(0.0, 0.0, -1.0, 1.0)
    with pytest.raises(VehicleModelError, match="descent rate"):
        MulticopterCommand.land(0.0, 0.0, 0.0)
    with pytest.raises(VehicleModelError, match="above ground"):
        MulticopterState.hovering([0.0, 0.0, 1.0])
    with pytest.raises(VehicleModelError, match="pitch limits"):
        GimbalParams(pitch_min_rad=0.5, pitch_max_rad=0.1)


def test_the_class_wrapper_steps_the_same_as_the_pure_function():
    vehicle = Multicopter(state=HOVER)
    cmd = MulticopterCommand.velocity([1.0, 0.0, 0.0], 0.1)
    pure = HOVER
    for _ in range(50):
        vehicle.step(cmd, DT)
        pure = step(pure, cmd, MulticopterParams(), DT)
    np.testing.assert_array_equal(vehicle.state.position_ned_m, pure.position_ned_m)
    assert vehicle.state.t_s == pytest.approx(0.5)


# --------------------------------------------------------------- gimbal


def run_gimbal(params, command, seconds, state=None, dt=DT):
    state = state if state is not None else GimbalState.initial(params)
    states = [state]
    for _ in range(int(round(seconds / dt))):
        state = step_gimbal(state, command, params, dt)
        states.append(state)
    return states


def test_gimbal_pitch_moves_no_faster_than_its_rate_limit_and_settles_on_target():
    params = GimbalParams(pitch_rate_max_rads=math.radians(30.0))
    states = run_gimbal(params, GimbalCommand(pitch_rad=math.radians(-60.0)), 3.0)
    rates = [abs(s.pitch_rate_rads) for s in states]
    assert max(rates) <= math.radians(30.0) + 1e-9
    assert max(rates) == pytest.approx(math.radians(30.0), rel=1e-6)
    assert math.degrees(states[-1].pitch_rad) == pytest.approx(-60.0, abs=0.01)


def test_gimbal_pitch_small_step_is_a_first_order_lag():
    params = GimbalParams()
    states = run_gimbal(params, GimbalCommand(pitch_rad=-0.05), params.tau_s, dt=0.001)
    assert states[-1].pitch_rad == pytest.approx(-0.05 * (1 - math.exp(-1)), rel=0.01)


def test_gimbal_angles_stay_inside_their_limits():
    params = GimbalParams(pitch_min_rad=math.radians(-80), pitch_max_rad=math.radians(10),
                          has_yaw=True, yaw_min_rad=-1.0, yaw_max_rad=1.0)
    down = run_gimbal(params, GimbalCommand(pitch_rad=-3.0, yaw_rate_rads=5.0), 4.0)
    up = run_gimbal(params, GimbalCommand(pitch_rate_rads=1.0, yaw_rad=-3.0), 4.0)
    assert math.degrees(min(s.pitch_rad for s in down)) >= -80.0 - 1e-9
    assert math.degrees(down[-1].pitch_rad) == pytest.approx(-80.0)
    assert max(s.yaw_rad for s in down) == pytest.approx(1.0)
    assert math.degrees(max(s.pitch_rad for s in up)) == pytest.approx(10.0)
    assert min(s.yaw_rad for s in up) == pytest.approx(-1.0)


def test_gimbal_angle_with_rate_goes_there_at_that_rate():
    params = GimbalParams()
    states = run_gimbal(params, GimbalCommand(pitch_rad=-1.0, pitch_rate_rads=0.2), 1.0)
    assert states[-1].pitch_rad == pytest.approx(-0.2, abs=1e-9)


def test_gimbal_without_yaw_axis_keeps_yaw_zero_and_a_fixed_mount_never_moves():
    no_yaw = run_gimbal(GimbalParams(), GimbalCommand(yaw_rad=1.0, yaw_rate_rads=1.0), 1.0)
    assert all(s.yaw_rad == 0.0 for s in no_yaw)
    fixed = GimbalParams.fixed_mount(math.radians(-20.0))
    states = run_gimbal(fixed, GimbalCommand(pitch_rad=0.5, yaw_rad=1.0), 1.0)
    assert all(s.pitch_rad == pytest.approx(math.radians(-20.0)) and s.yaw_rad == 0.0 for s in states)
    gimbal = Gimbal(fixed)
    assert gimbal.step(GimbalCommand(pitch_rad=0.3), DT).pitch_rad == pytest.approx(math.radians(-20.0))


def test_camera_looks_straight_down_at_gimbal_pitch_minus_90_whatever_the_vehicle_tilt():
    vehicle = dataclasses.replace(HOVER, roll_rad=0.2, pitch_rad=-0.3, yaw_rad=1.0)
    gimbal = GimbalState(pitch_rad=-math.pi / 2)
    axis = camera_rotation_ned(vehicle, gimbal, GimbalParams()) @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(axis, [0.0, 0.0, 1.0], atol=1e-12)


def test_fixed_camera_tilts_with_the_vehicle():
    vehicle = dataclasses.replace(HOVER, pitch_rad=math.radians(-10.0))
    fixed = GimbalParams.fixed_mount(math.radians(-20.0))
    gimbal = GimbalState.initial(fixed)
    axis = camera_rotation_ned(vehicle, gimbal, fixed) @ np.array([1.0, 0.0, 0.0])
    # Nose down 10° plus mount 20° down: optical axis 30° below the horizon, heading north.
    assert math.degrees(math.atan2(axis[2], axis[0])) == pytest.approx(30.0)
    assert axis[1] == pytest.approx(0.0, abs=1e-12)


def test_euler_rotation_is_orthonormal_and_maps_body_forward_to_the_heading():
    r = euler_to_rotation(0.1, -0.2, 2.0)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    flat = euler_to_rotation(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(flat @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)  # faces east


def test_params_load_from_a_config_table_in_degrees_and_unknown_keys_are_named():
    params = MulticopterParams.from_mapping({"max_tilt_deg": 30, "max_yaw_rate_degs": 60,
                                             "tau_xy_s": 0.4, "wind": {"gust_std_mps": 1.0, "seed": 3}})
    assert params.max_tilt_rad == pytest.approx(math.radians(30))
    assert params.max_yaw_rate_rads == pytest.approx(math.radians(60))
    assert params.wind == WindParams(gust_std_mps=1.0, seed=3)
    gimbal = GimbalParams.from_mapping({"pitch_min_deg": -80, "has_yaw": True})
    assert gimbal.pitch_min_rad == pytest.approx(math.radians(-80)) and gimbal.has_yaw
    with pytest.raises(VehicleModelError, match="unknown MulticopterParams key.*max_tilt_degrees"):
        MulticopterParams.from_mapping({"max_tilt_degrees": 30})
    with pytest.raises(VehicleModelError, match="unknown WindParams key.*gusts"):
        MulticopterParams.from_mapping({"wind": {"gusts": 1.0}})
    with pytest.raises(VehicleModelError, match="tau_xy_s must be a number"):
        MulticopterParams.from_mapping({"tau_xy_s": "fast"})
    with pytest.raises(VehicleModelError, match="pitch_min_rad must be a number"):
        GimbalParams(pitch_min_rad="low")
    with pytest.raises(VehicleModelError, match="has_yaw must be true or false"):
        GimbalParams.from_mapping({"has_yaw": "yes"})
    with pytest.raises(VehicleModelError, match="given twice"):
        GimbalParams.from_mapping({"pitch_min_deg": -80, "pitch_min_rad": -1.0})
