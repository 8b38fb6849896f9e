"""The fake autopilot's ArduPilot Copter personality: GUIDED take-off, frames, masks, timeout."""

from __future__ import annotations

import math

import numpy as np
import pytest
from autopilot_harness import Gcs, velocity_setpoint
from pymavlink.dialects.v20 import ardupilotmega as mav

FAILED = mav.MAV_RESULT_FAILED


@pytest.fixture
def gcs():
    return Gcs("ardupilot")


@pytest.fixture
def guided():
    g = Gcs("ardupilot")
    g.take_off(5.0)
    assert g.ap.mode.name == "GUIDED"
    return g


def takeoff(gcs, height):
    return gcs.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)


# ------------------------------------------------------------------ take-off rules


def test_takeoff_needs_armed(gcs):
    gcs.set_mode("GUIDED")
    assert takeoff(gcs, 5.0) == FAILED


def test_takeoff_needs_a_mode_with_user_takeoff(gcs):
    assert gcs.ap.mode.name == "STABILIZE"
    gcs.arm()
    assert takeoff(gcs, 5.0) == FAILED
    gcs.run(2.0)
    assert gcs.ap.vehicle.landed


@pytest.mark.parametrize("height", [0.0, -3.0, math.nan, math.inf])
def test_takeoff_to_a_height_not_above_the_vehicle_fails(gcs, height):
    gcs.set_mode("GUIDED")
    gcs.arm()
    assert takeoff(gcs, height) == FAILED


def test_takeoff_altitude_is_relative_and_the_vehicle_stays_guided(gcs):
    gcs.set_mode("GUIDED")
    gcs.arm()
    assert takeoff(gcs, 6.0) == mav.MAV_RESULT_ACCEPTED
    gcs.run(1.5)
    assert -gcs.ap.vehicle.velocity_ned_mps[2] == pytest.approx(2.5, abs=0.1)   # WPNAV_SPEED_UP
    gcs.run(6.0)
    assert gcs.ap.vehicle.height_m == pytest.approx(6.0, abs=0.1)
    assert gcs.ap.mode.name == "GUIDED"
    assert gcs.latest("GLOBAL_POSITION_INT").relative_alt == pytest.approx(6000, abs=100)


def test_takeoff_when_already_flying_fails(guided):
    assert takeoff(guided, 10.0) == FAILED


def test_arming_is_refused_in_modes_that_cannot_arm(gcs):
    gcs.ap.enter_mode(gcs.ap.personality.mode("LAND"), "test")
    assert gcs.arm() == FAILED
    assert any("not armable" in m.text for m in gcs.of_type("STATUSTEXT"))


def test_rtl_cannot_be_entered_on_the_ground(gcs):
    assert gcs.set_mode("RTL") == FAILED


def test_set_mode_message_as_pymavlink_set_mode_apm_sends_it(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5))
    gcs.run(0.1)
    assert gcs.ap.mode.name == "LOITER"
    assert gcs.of_type("COMMAND_ACK", since) == []
    assert gcs.latest("HEARTBEAT").custom_mode == 5


def test_unknown_mode_numbers_fail(gcs):
    assert gcs.result(mav.MAV_CMD_DO_SET_MODE, 1, 12) == FAILED          # 12 is not a Copter mode
    assert gcs.ap.mode.name == "STABILIZE"


# ------------------------------------------------------------------ setpoints


def test_velocity_setpoints_are_ignored_outside_guided(guided):
    guided.set_mode("LOITER")
    guided.stream(velocity_setpoint(3.0, 0, 0), 2.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05
    assert guided.ap.rejected_setpoints == 40


def test_velocity_and_yaw_rate_are_flown_in_guided(guided):
    guided.stream(velocity_setpoint(2.0, 1.0, -0.5, 0.2), 6.0)
    s = guided.ap.vehicle
    np.testing.assert_allclose(s.velocity_ned_mps, [2.0, 1.0, -0.5], atol=0.03)
    assert s.yaw_rate_rads == pytest.approx(0.2, abs=0.01)


def test_guided_velocity_times_out_after_three_seconds_and_brakes_to_a_hover(guided):
    guided.stream(velocity_setpoint(3.0, 0, 0), 4.0)
    stop = guided.t
    guided.run(2.9, dt=0.02)
    assert guided.ap.vehicle.velocity_ned_mps[0] == pytest.approx(3.0, abs=0.02)   # still flying
    guided.run(0.2, dt=0.02)
    assert guided.ap.vehicle.velocity_ned_mps[0] < 2.8                            # braking
    assert guided.t - stop < 3.15
    guided.run(8.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05
    assert guided.ap.mode.name == "GUIDED"                                         # no mode change


def test_the_guided_timeout_follows_guid_timeout(guided):
    guided.ap.set_param("GUID_TIMEOUT", 1.0)
    guided.stream(velocity_setpoint(3.0, 0, 0), 4.0)
    guided.run(1.3)
    assert guided.ap.vehicle.velocity_ned_mps[0] < 2.5


def test_position_targets_do_not_time_out(guided):
    mask = 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048
    guided.send(velocity_setpoint(0, 0, 0, mask=mask, x=20.0, y=0.0, z=-5.0))
    guided.run(20.0)
    np.testing.assert_allclose(guided.ap.vehicle.position_ned_m, [20.0, 0.0, -5.0], atol=0.05)


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_LOCAL_FRD, 99])
def test_unsupported_frames_make_the_vehicle_stop(guided, frame):
    guided.stream(velocity_setpoint(3.0, 0, 0), 3.0)
    guided.stream(velocity_setpoint(3.0, 0, 0, frame=frame), 5.0)   # brakes like a position hold
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05


def test_body_frames_rotate_velocity_by_the_heading_and_yaw_is_relative(guided):
    pos_yaw = 8 | 16 | 32 | 64 | 128 | 256 | 2048                     # position + yaw
    guided.stream(velocity_setpoint(0, 0, 0, mask=pos_yaw, frame=mav.MAV_FRAME_BODY_OFFSET_NED,
                                    yaw=math.pi / 2), 0.05)
    guided.run(5.0)
    assert guided.ap.vehicle.yaw_rad == pytest.approx(math.pi / 2, abs=0.01)      # relative +90°
    guided.stream(velocity_setpoint(2.0, 0, 0, frame=mav.MAV_FRAME_BODY_NED), 5.0)
    np.testing.assert_allclose(guided.ap.vehicle.velocity_ned_mps, [0.0, 2.0, 0.0], atol=0.03)


def test_local_offset_positions_are_relative_to_the_vehicle(guided):
    start = guided.ap.vehicle.position_ned_m.copy()
    mask = 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048
    guided.send(velocity_setpoint(0, 0, 0, mask=mask, frame=mav.MAV_FRAME_LOCAL_OFFSET_NED, x=5.0, y=-3.0, z=-1.0))
    guided.run(15.0)
    np.testing.assert_allclose(guided.ap.vehicle.position_ned_m, start + [5.0, -3.0, -1.0], atol=0.05)


def test_axis_groups_are_all_or_nothing_so_mixing_position_z_with_velocity_xy_stops(guided):
    guided.stream(velocity_setpoint(2.0, 0, 0), 3.0)
    mixed = 1 | 2 | 32 | 64 | 128 | 256 | 1024                        # z position + vx, vy
    guided.stream(velocity_setpoint(2.0, 0.0, 0.0, mask=mixed, z=-8.0), 5.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05
    assert guided.ap.vehicle.height_m == pytest.approx(5.0, abs=0.5)


def test_force_bit_makes_the_vehicle_stop(guided):
    guided.stream(velocity_setpoint(2.0, 0, 0), 3.0)
    guided.stream(velocity_setpoint(2.0, 0, 0, mask=1479 | 512), 5.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05


def test_without_yaw_or_yaw_rate_the_vehicle_turns_to_face_its_travel(guided):
    assert abs(guided.ap.vehicle.yaw_rad) < 1e-6
    guided.stream(velocity_setpoint(0.0, 3.0, 0.0, mask=3527), 8.0)   # velocity only
    assert guided.ap.vehicle.yaw_rad == pytest.approx(math.pi / 2, abs=0.02)


def test_with_a_zero_yaw_rate_the_heading_is_kept(guided):
    guided.stream(velocity_setpoint(0.0, 3.0, 0.0, 0.0), 8.0)          # 1479, yaw rate 0
    assert abs(guided.ap.vehicle.yaw_rad) < 1e-6


def test_setpoints_for_another_system_are_ignored(guided):
    guided.stream(velocity_setpoint(3.0, 0, 0, target=(7, 1)), 2.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05


def test_land_descends_fast_then_slowly_and_disarms(guided):
    guided.ap.set_param("LAND_ALT_LOW", 300)                           # 3 m
    guided.stream(velocity_setpoint(0, 0, -2.0), 4.0)
    assert guided.result(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    guided.run(2.0)
    assert guided.ap.vehicle.velocity_ned_mps[2] == pytest.approx(1.5, abs=0.05)   # WPNAV_SPEED_DN
    while guided.ap.vehicle.height_m > 2.0:
        guided.run(0.1)
    guided.run(1.0)
    assert guided.ap.vehicle.velocity_ned_mps[2] == pytest.approx(0.5, abs=0.05)   # LAND_SPEED
    guided.run(10.0)
    assert guided.ap.vehicle.landed and not guided.ap.armed


def test_request_data_stream_sets_the_rate_of_a_group_and_stops_it(gcs):
    gcs.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 40, 1))
    gcs.run(0.1)
    since = gcs.t
    gcs.run(2.0, dt=0.025)
    assert len(gcs.of_type("ATTITUDE", since)) == pytest.approx(80, abs=2)
    gcs.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_ALL, 0, 0))
    gcs.run(0.1)
    since = gcs.t
    gcs.run(2.0)
    assert gcs.of_type("ATTITUDE", since) == [] and gcs.of_type("GLOBAL_POSITION_INT", since) == []
    assert len(gcs.of_type("HEARTBEAT", since)) >= 1         # not a stream: always sent


def test_sticks_change_no_mode_on_ardupilot(guided):
    guided.ap.pilot.move_sticks()
    guided.run(0.5)
    assert guided.ap.mode.name == "GUIDED"
    assert guided.ap.pilot.log[-1][1] == "sticks"


def test_nan_in_ignored_fields_is_fine_but_nan_in_a_used_field_stops(guided):
    guided.stream(velocity_setpoint(2.0, 0, 0, x=math.nan, y=math.nan, z=math.nan, yaw=math.nan), 3.0)
    assert guided.ap.vehicle.velocity_ned_mps[0] == pytest.approx(2.0, abs=0.05)
    guided.stream(velocity_setpoint(math.nan, 0, 0), 5.0)
    assert np.linalg.norm(guided.ap.vehicle.velocity_ned_mps) < 0.05
