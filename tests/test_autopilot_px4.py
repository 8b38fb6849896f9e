"""The fake autopilot's PX4 personality: take-off AMSL, OFFBOARD rules, frames and masks."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from autopilot_harness import Gcs, velocity_setpoint
from pymavlink.dialects.v20 import ardupilotmega as mav

NAN = math.nan
OFFBOARD = 6 << 16


@pytest.fixture
def gcs():
    return Gcs("px4")


@pytest.fixture
def flying():
    g = Gcs("px4")
    g.take_off(5.0)
    return g


def takeoff(gcs, param7):
    return gcs.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, param7)


# ------------------------------------------------------------------ take-off


def test_takeoff_altitude_is_amsl_and_ends_in_hold(gcs):
    assert gcs.arm() == mav.MAV_RESULT_ACCEPTED
    assert takeoff(gcs, gcs.ap.home_amsl_m + 7.0) == mav.MAV_RESULT_ACCEPTED
    assert gcs.ap.mode.name == "AUTO.TAKEOFF"
    gcs.run(1.0)
    climb = -gcs.ap.vehicle.velocity_ned_mps[2]
    assert climb == pytest.approx(1.5, abs=0.1)               # MPC_TKO_SPEED
    gcs.run(8.0)
    assert gcs.ap.mode.name == "AUTO.LOITER"
    assert gcs.ap.vehicle.height_m == pytest.approx(7.0, abs=0.1)
    assert gcs.latest("HEARTBEAT").custom_mode == (4 << 16) | (3 << 24)


def test_a_relative_takeoff_altitude_is_below_home_and_the_vehicle_stays_down(gcs):
    # The classic bug: param7 = 5 means 5 m AMSL, far below a home at 488 m.
    gcs.arm()
    assert takeoff(gcs, 5.0) == mav.MAV_RESULT_ACCEPTED
    gcs.run(3.0)
    assert gcs.ap.vehicle.landed
    assert any("Already higher than takeoff altitude" in m.text for m in gcs.of_type("STATUSTEXT"))
    gcs.run(8.0)
    assert not gcs.ap.armed                                   # COM_DISARM_PRFLT


def test_takeoff_without_altitude_uses_mis_takeoff_alt_which_a_client_may_set(gcs):
    since = gcs.t
    wire = 4.0                                                # a float parameter: no encoding trick
    gcs.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", wire, mav.MAV_PARAM_TYPE_REAL32))
    gcs.run(0.1)
    assert gcs.of_type("PARAM_VALUE", since)[0].param_value == 4.0
    gcs.arm()
    takeoff(gcs, NAN)
    gcs.run(8.0)
    assert gcs.ap.vehicle.height_m == pytest.approx(4.0, abs=0.1)


def test_takeoff_accepted_while_disarmed_waits_for_arming(gcs):
    assert takeoff(gcs, gcs.ap.home_amsl_m + 3.0) == mav.MAV_RESULT_ACCEPTED
    gcs.run(2.0)
    assert gcs.ap.vehicle.landed and gcs.ap.mode.name == "AUTO.TAKEOFF"
    gcs.arm()
    gcs.run(5.0)
    assert gcs.ap.vehicle.height_m == pytest.approx(3.0, abs=0.1)


# ------------------------------------------------------------------ OFFBOARD entry


def test_offboard_is_temporarily_rejected_without_a_setpoint_stream(flying):
    assert flying.set_mode("OFFBOARD") == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert flying.ap.mode.name == "AUTO.LOITER"
    assert any("Offboard" in m.text for m in flying.of_type("STATUSTEXT"))


def test_offboard_is_accepted_after_streaming_and_a_stale_stream_does_not_count(flying):
    flying.stream(velocity_setpoint(0, 0, 0), 1.0)
    flying.run(0.6)                                           # stream stopped 0.6 s ago: < 2 Hz
    assert flying.set_mode("OFFBOARD") == mav.MAV_RESULT_TEMPORARILY_REJECTED
    flying.stream(velocity_setpoint(0, 0, 0), 0.3, rate_hz=10)
    assert flying.set_mode("OFFBOARD") == mav.MAV_RESULT_ACCEPTED
    assert flying.latest("HEARTBEAT").custom_mode == OFFBOARD


def test_setpoints_in_other_modes_are_proof_of_life_but_are_not_flown(flying):
    flying.stream(velocity_setpoint(3.0, 0.0, 0.0), 2.0)
    assert np.linalg.norm(flying.ap.vehicle.velocity_ned_mps) < 0.05
    assert flying.ap.last_valid_setpoint_s == pytest.approx(flying.t)


def test_set_mode_message_without_ack_also_switches(flying):
    flying.stream(velocity_setpoint(0, 0, 0), 0.5)
    since = flying.t
    flying.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD))
    flying.stream(velocity_setpoint(0, 0, 0), 0.2)
    assert flying.ap.mode.name == "OFFBOARD"
    assert flying.of_type("COMMAND_ACK", since) == []


def test_arming_in_offboard_needs_the_stream(gcs):
    gcs.stream(velocity_setpoint(0, 0, 0), 0.5)
    assert gcs.set_mode("OFFBOARD") == mav.MAV_RESULT_ACCEPTED
    gcs.run(1.2)                                              # stream stopped
    assert gcs.arm() == mav.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.stream(velocity_setpoint(0, 0, -1.0), 0.5)
    assert gcs.arm() == mav.MAV_RESULT_ACCEPTED
    gcs.stream(velocity_setpoint(0, 0, -1.0), 2.0)
    assert gcs.ap.vehicle.height_m > 1.0                      # took off in OFFBOARD


# ------------------------------------------------------------------ OFFBOARD loss


def _lost_after(flying, action=None):
    if action is not None:
        flying.ap.set_param("COM_OBL_RC_ACT", action)
    flying.follow_mode()
    flying.stream(velocity_setpoint(2.0, 0.0, 0.0, 0.1), 2.0)
    stop = flying.t
    while flying.ap.mode.name == "OFFBOARD" and flying.t < stop + 5:
        flying.run(0.01, dt=0.01)
    return flying.t - stop


def test_offboard_is_left_about_one_second_after_setpoints_stop_for_position_mode(flying):
    lost_after = _lost_after(flying)
    assert 1.0 <= lost_after <= 1.06                          # COM_OF_LOSS_T = 1 s
    assert flying.ap.mode.name == "POSCTL"                     # COM_OBL_RC_ACT = 0
    flying.run(4.0)
    assert np.linalg.norm(flying.ap.vehicle.velocity_ned_mps) < 0.05   # and it holds
    assert any("offboard" in m.text.lower() for m in flying.of_type("STATUSTEXT"))


def test_offboard_loss_action_hold_when_configured(flying):
    _lost_after(flying, action=5)
    assert flying.ap.mode.name == "AUTO.LOITER"


def test_offboard_loss_action_land_when_configured(flying):
    _lost_after(flying, action=4)
    assert flying.ap.mode.name == "AUTO.LAND"


def test_velocity_and_yaw_rate_setpoint_is_flown_in_offboard(flying):
    flying.follow_mode()
    flying.stream(velocity_setpoint(2.0, -1.0, -0.5, 0.3), 6.0)
    s = flying.ap.vehicle
    np.testing.assert_allclose(s.velocity_ned_mps, [2.0, -1.0, -0.5], atol=0.02)
    assert s.yaw_rate_rads == pytest.approx(0.3, abs=0.01)


# ------------------------------------------------------------------ frames and masks


def test_body_ned_velocity_is_rotated_by_the_heading(flying):
    flying.follow_mode()
    flying.stream(velocity_setpoint(0, 0, 0, yaw=math.pi / 2, mask=2503), 4.0)    # velocity + yaw
    assert flying.ap.vehicle.yaw_rad == pytest.approx(math.pi / 2, abs=0.01)    # now facing east
    flying.stream(velocity_setpoint(2.0, 0, 0, frame=mav.MAV_FRAME_BODY_NED), 5.0)
    np.testing.assert_allclose(flying.ap.vehicle.velocity_ned_mps, [0.0, 2.0, 0.0], atol=0.03)


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_OFFSET_NED,
                                   mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_GLOBAL])
def test_unsupported_frames_are_dropped_and_give_no_proof_of_life(flying, frame):
    flying.stream(velocity_setpoint(1.0, 0, 0, frame=frame), 1.0)
    assert flying.ap.rejected_setpoints == 20
    assert flying.set_mode("OFFBOARD") == mav.MAV_RESULT_TEMPORARILY_REJECTED


def test_a_stream_in_a_dropped_frame_triggers_the_offboard_failsafe(flying):
    flying.follow_mode()
    flying.stream(velocity_setpoint(1.0, 0, 0, frame=mav.MAV_FRAME_LOCAL_OFFSET_NED), 1.5)
    assert flying.ap.mode.name == "POSCTL"


@pytest.mark.parametrize("mask", [0b000111111111, 0b010111111111, 4095])
def test_setpoints_without_any_valid_field_are_dropped(flying, mask):
    # position, velocity and acceleration all ignored (only yaw / yaw rate / nothing left)
    flying.stream(velocity_setpoint(1.0, 0, 0, mask=mask), 0.5)
    assert flying.ap.rejected_setpoints == 10


def test_force_acceleration_setpoints_are_dropped(flying):
    force = 0b110000111111 & ~(64 | 128 | 256) | 512          # accelerations as forces
    flying.stream(velocity_setpoint(0, 0, 0, mask=force, afx=1.0), 0.5)
    assert flying.ap.rejected_setpoints == 10


def test_axes_mix_freely_position_z_with_velocity_xy(flying):
    # x, y ignored; z as a position; vx, vy as velocities; vz ignored; yaw ignored; yaw rate used.
    mask = 1 | 2 | 32 | 64 | 128 | 256 | 1024
    flying.follow_mode()
    flying.stream(velocity_setpoint(1.5, 0.0, 0.0, mask=mask, z=-8.0), 8.0)
    s = flying.ap.vehicle
    assert s.height_m == pytest.approx(8.0, abs=0.05)
    assert s.velocity_ned_mps[0] == pytest.approx(1.5, abs=0.02)


def test_position_setpoint_goes_there(flying):
    flying.follow_mode()
    mask = 8 | 16 | 32 | 64 | 128 | 256 | 2048                # position + yaw
    flying.stream(velocity_setpoint(0, 0, 0, mask=mask, x=10.0, y=5.0, z=-6.0, yaw=1.0), 15.0)
    np.testing.assert_allclose(flying.ap.vehicle.position_ned_m, [10.0, 5.0, -6.0], atol=0.05)
    assert flying.ap.vehicle.yaw_rad == pytest.approx(1.0, abs=0.01)


def test_acceleration_only_setpoint_accelerates(flying):
    flying.follow_mode()
    mask = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048
    flying.stream(velocity_setpoint(0, 0, 0, mask=mask, afx=1.0, afy=0.0, afz=0.0), 2.0)
    assert flying.ap.vehicle.velocity_ned_mps[0] == pytest.approx(2.0, rel=0.15)


def test_setpoints_for_another_vehicle_are_not_proof_of_life(flying):
    flying.stream(velocity_setpoint(0, 0, 0, target=(2, 1)), 1.0)
    assert flying.ap.last_valid_setpoint_s is None
    assert flying.set_mode("OFFBOARD") == mav.MAV_RESULT_TEMPORARILY_REJECTED


def test_non_finite_setpoint_values_are_dropped(flying):
    flying.follow_mode()
    flying.stream(velocity_setpoint(math.inf, 0, 0), 0.5)
    assert flying.ap.rejected_setpoints == 10
    assert np.isfinite(flying.ap.vehicle.position_ned_m).all()


# ------------------------------------------------------------------ modes and parameters


def test_modes_the_simulator_cannot_fly_are_refused(flying):
    assert flying.set_mode("AUTO.MISSION") == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert flying.result(mav.MAV_CMD_DO_SET_MODE, 1, 4, 77) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert flying.ap.mode.name == "AUTO.LOITER"


def test_int32_parameters_read_back_bytewise(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1))
    gcs.run(0.1)
    values = {v.param_id: v for v in gcs.of_type("PARAM_VALUE", since)}
    sysid = values["MAV_SYS_ID"]
    assert sysid.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1


def test_stick_override_leaves_offboard_only_when_com_rc_override_allows_it(flying):
    flying.follow_mode()
    sp = velocity_setpoint(1.0, 0, 0)
    flying.ap.pilot.move_sticks()
    flying.stream(sp, 0.5)
    assert flying.ap.mode.name == "OFFBOARD"                  # default COM_RC_OVERRIDE = 1
    flying.ap.set_param("COM_RC_OVERRIDE", 3)
    flying.ap.pilot.move_sticks()
    flying.stream(sp, 0.5)
    assert flying.ap.mode.name == "POSCTL"
    assert flying.ap.mode_log[-1][2] == "pilot sticks"


def test_stick_override_leaves_auto_modes_by_default(flying):
    assert flying.result(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    flying.ap.pilot.move_sticks(at_s=flying.t + 0.5)
    flying.run(1.0)
    assert flying.ap.mode.name == "POSCTL"
