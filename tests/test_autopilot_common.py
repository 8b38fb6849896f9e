"""Fake autopilot, both personalities: identity, protocols, telemetry, commands, gimbal, pilot."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from autopilot_harness import Gcs, velocity_setpoint
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import GIMBAL_DEVICE_ID, AutopilotConfig, FakeAutopilot, memory_pair
from sim.vehicle import GimbalParams

PERSONALITIES = ["px4", "ardupilot"]
AUTOPILOT_ID = {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}


@pytest.fixture(params=PERSONALITIES)
def gcs(request):
    return Gcs(request.param)


# ------------------------------------------------------------------ identity


def test_heartbeat_says_system_1_component_1_quadrotor_of_its_autopilot(gcs):
    gcs.run(2.0)
    beats = gcs.of_type("HEARTBEAT")
    assert 2 <= len(beats) <= 4                             # 1 Hz (+ mode/arming changes)
    hb = beats[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.autopilot == AUTOPILOT_ID[gcs.ap.personality.name]
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD                       # MAVLink 2 framing


def test_heartbeat_sets_the_armed_bit_and_active_state_when_armed(gcs):
    if gcs.ap.personality.name == "ardupilot":
        gcs.set_mode("GUIDED")
    assert gcs.arm() == mav.MAV_RESULT_ACCEPTED
    gcs.run(1.1)
    hb = gcs.latest("HEARTBEAT")
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_ACTIVE


def test_autopilot_version_comes_after_an_ack_for_request_message_and_the_legacy_command(gcs):
    for command, params in ((mav.MAV_CMD_REQUEST_MESSAGE, (148,)),
                            (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
        since = gcs.t
        assert gcs.result(command, *params) == mav.MAV_RESULT_ACCEPTED
        versions = gcs.of_type("AUTOPILOT_VERSION", since)
        assert len(versions) == 1
    v = versions[0]
    caps = v.capabilities
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert caps & 262144                                    # implements a gimbal manager
    bytewise = bool(caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    c_cast = bool(caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    assert (bytewise, c_cast) == ((True, False) if gcs.ap.personality.name == "px4" else (False, True))
    assert v.flight_sw_version & 0xFF == 255                # official release
    assert v.flight_sw_version >> 24 in (1, 4)


# ------------------------------------------------------------------ commands and ACKs


def test_every_command_gets_exactly_one_ack_addressed_to_its_sender(gcs):
    companion = mav.MAVLink(None, 1, 191)
    for source, ids in ((None, (255, 190)), (companion, (1, 191))):
        for command in (mav.MAV_CMD_REQUEST_MESSAGE, 31337, mav.MAV_CMD_NAV_LAND):
            acks = gcs.command(command, 242, source=source)
            assert len(acks) == 1
            assert (acks[0].target_system, acks[0].target_component) == ids
    assert gcs.ap.acks_sent == gcs.ap.commands_received == 6


def test_unknown_commands_are_answered_unsupported(gcs):
    assert gcs.result(31337) == mav.MAV_RESULT_UNSUPPORTED
    assert gcs.result(mav.MAV_CMD_DO_SET_ROI_NONE) == mav.MAV_RESULT_UNSUPPORTED


def test_commands_for_another_system_or_component_get_no_ack_and_do_nothing(gcs):
    if gcs.ap.personality.name == "ardupilot":
        gcs.set_mode("GUIDED")
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1)) == []
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 100)) == []
    assert not gcs.ap.armed
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(0, 0))[0].result == 0  # broadcast
    assert gcs.ap.armed


def test_command_int_is_handled_like_command_long(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                                             242, 0, 0, 0, 0, 0, 0.0))
    gcs.run(0.1)
    acks = gcs.of_type("COMMAND_ACK", since)
    assert [(a.command, a.result) for a in acks] == [(mav.MAV_CMD_REQUEST_MESSAGE, 0)]
    assert gcs.of_type("HOME_POSITION", since)


@pytest.mark.parametrize("param1", [2.0, -1.0, math.nan, 1.7, math.inf])
def test_arm_with_an_invalid_action_is_refused_and_nothing_happens(gcs, param1):
    assert gcs.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, param1) == mav.MAV_RESULT_UNSUPPORTED
    assert not gcs.ap.armed


def test_failing_prearm_checks_refuse_arming_with_the_autopilots_result(gcs):
    if gcs.ap.personality.name == "ardupilot":
        gcs.set_mode("GUIDED")
    gcs.ap.set_prearm_failure("PreArm: GPS not healthy")
    gcs.run(1.1)
    status = gcs.latest("SYS_STATUS")
    assert status.onboard_control_sensors_present & 0x10000000
    assert not status.onboard_control_sensors_health & 0x10000000
    expected = mav.MAV_RESULT_TEMPORARILY_REJECTED if gcs.ap.personality.name == "px4" else mav.MAV_RESULT_FAILED
    assert gcs.arm() == expected
    assert not gcs.ap.armed
    assert any("GPS not healthy" in m.text for m in gcs.of_type("STATUSTEXT"))
    gcs.ap.set_prearm_failure(None)
    assert gcs.arm() == mav.MAV_RESULT_ACCEPTED


def test_disarming_in_the_air_is_refused_without_force(gcs):
    gcs.take_off(5.0)
    expected = mav.MAV_RESULT_TEMPORARILY_REJECTED if gcs.ap.personality.name == "px4" else mav.MAV_RESULT_FAILED
    assert gcs.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == expected
    assert gcs.ap.armed


def test_armed_on_the_ground_without_take_off_disarms_itself_after_the_preflight_delay(gcs):
    if gcs.ap.personality.name == "ardupilot":
        gcs.set_mode("GUIDED")
    gcs.arm()
    gcs.run(9.5)
    assert gcs.ap.armed
    gcs.run(1.0)
    assert not gcs.ap.armed


def test_landing_touches_down_and_disarms(gcs):
    gcs.take_off(4.0)
    assert gcs.result(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    states = set()
    for _ in range(200):
        gcs.run(0.1)
        states.add(gcs.ap.landed_state())
        if not gcs.ap.armed:
            break
    assert not gcs.ap.armed and gcs.ap.vehicle.landed
    assert {mav.MAV_LANDED_STATE_LANDING, mav.MAV_LANDED_STATE_ON_GROUND} <= states


def test_return_to_launch_flies_home_and_lands(gcs):
    gcs.take_off(5.0)
    gcs.follow_mode()
    gcs.stream(velocity_setpoint(4.0, 3.0, 0.0), 5.0)
    assert np.hypot(*gcs.ap.vehicle.position_ned_m[:2]) > 10.0
    assert gcs.result(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    gcs.run(5.0)
    assert gcs.ap.vehicle.height_m > 6.0                    # climbs to the return height first
    gcs.run(85.0, dt=0.1)
    assert gcs.ap.vehicle.landed and not gcs.ap.armed
    assert np.hypot(*gcs.ap.vehicle.position_ned_m[:2]) < 0.6


def test_timesync_requests_are_answered_with_the_request_mirrored(gcs):
    gcs.send(mav.MAVLink_timesync_message(tc1=0, ts1=123456789))
    gcs.run(0.1)
    reply = gcs.latest("TIMESYNC")
    assert reply.ts1 == 123456789 and reply.tc1 > 0


# ------------------------------------------------------------------ parameters and missions


def test_param_request_list_sends_every_parameter_with_consistent_count_and_index(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_param_request_list_message(1, 1))
    gcs.run(0.1)
    values = gcs.of_type("PARAM_VALUE", since)
    n = len(gcs.ap.params)
    assert len(values) == n >= 10
    assert sorted(v.param_index for v in values) == list(range(n))
    assert {v.param_count for v in values} == {n}


def test_param_read_by_name_and_by_index(gcs):
    name = "MIS_TAKEOFF_ALT" if gcs.ap.personality.name == "px4" else "GUID_TIMEOUT"
    since = gcs.t
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    gcs.run(0.1)
    by_name = gcs.of_type("PARAM_VALUE", since)
    assert [v.param_id for v in by_name] == [name]
    since = gcs.t
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"", by_name[0].param_index))
    gcs.run(0.1)
    assert [v.param_id for v in gcs.of_type("PARAM_VALUE", since)] == [name]


def test_reading_an_unknown_parameter_gets_no_answer(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"", 9999))
    gcs.run(0.1)
    assert gcs.of_type("PARAM_VALUE", since) == []


def test_integer_parameters_travel_bytewise_on_px4_and_c_cast_on_ardupilot(gcs):
    name = "COM_OBL_RC_ACT" if gcs.ap.personality.name == "px4" else "DISARM_DELAY"
    wire = (struct.unpack("<f", struct.pack("<i", 5))[0] if gcs.ap.personality.name == "px4" else 5.0)
    ptype = mav.MAV_PARAM_TYPE_INT32 if gcs.ap.personality.name == "px4" else mav.MAV_PARAM_TYPE_INT8
    since = gcs.t
    gcs.send(mav.MAVLink_param_set_message(1, 1, name.encode(), wire, ptype))
    gcs.run(0.1)
    echo = gcs.of_type("PARAM_VALUE", since)
    assert len(echo) == 1 and echo[0].param_id == name
    assert echo[0].param_value == pytest.approx(wire) or (math.isnan(wire) and math.isnan(echo[0].param_value))
    assert gcs.ap.params.get(name) == 5


def test_mission_list_is_empty_for_every_mission_type(gcs):
    for mission_type in (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        since = gcs.t
        gcs.send(mav.MAVLink_mission_request_list_message(1, 1, mission_type))
        gcs.run(0.1)
        counts = gcs.of_type("MISSION_COUNT", since)
        assert [(c.count, c.mission_type, c.target_system, c.target_component) for c in counts] == [
            (0, mission_type, 255, 190)]


def test_mission_upload_is_refused_and_clear_all_is_acknowledged(gcs):
    since = gcs.t
    gcs.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    gcs.send(mav.MAVLink_mission_clear_all_message(1, 1, 0))
    gcs.run(0.1)
    acks = [a.type for a in gcs.of_type("MISSION_ACK", since)]
    assert acks == [mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_ACCEPTED]


# ------------------------------------------------------------------ telemetry


def test_home_position_on_request_and_global_position_from_home(gcs):
    since = gcs.t
    assert gcs.result(mav.MAV_CMD_REQUEST_MESSAGE, 242) == mav.MAV_RESULT_ACCEPTED
    home = gcs.of_type("HOME_POSITION", since)[0]
    cfg = gcs.ap.config
    assert home.latitude == round(cfg.home_lat_deg * 1e7) and home.longitude == round(cfg.home_lon_deg * 1e7)
    assert home.altitude == round(cfg.home_amsl_m * 1000)
    gcs.take_off(5.0)
    gcs.follow_mode()
    gcs.stream(velocity_setpoint(0.0, 2.0, 0.0), 6.0)        # fly east
    gpi = gcs.latest("GLOBAL_POSITION_INT")
    east_m = gcs.ap.vehicle.position_ned_m[1]
    assert east_m > 8.0
    lon_m = (gpi.lon - home.longitude) * 1e-7 * math.pi / 180 * 6378137 * math.cos(math.radians(cfg.home_lat_deg))
    assert lon_m == pytest.approx(east_m, abs=0.3)
    assert gpi.relative_alt == pytest.approx(5000, abs=200)
    assert gpi.alt == pytest.approx(home.altitude + 5000, abs=200)
    assert gpi.vy == pytest.approx(200, abs=5)
    assert gpi.hdg < 36000


def test_default_streams_arrive_at_their_rates(gcs):
    since = gcs.t
    gcs.run(4.0)
    def rate(name):
        return len(gcs.of_type(name, since)) / 4.0
    assert rate("ATTITUDE") == pytest.approx(20.0, abs=0.5)
    assert rate("LOCAL_POSITION_NED") == pytest.approx(10.0, abs=0.5)
    assert rate("GLOBAL_POSITION_INT") == pytest.approx(10.0, abs=0.5)
    assert rate("SYS_STATUS") == pytest.approx(1.0, abs=0.3)
    assert rate("GIMBAL_DEVICE_ATTITUDE_STATUS") == pytest.approx(10.0, abs=0.5)
    # EXTENDED_SYS_STATE and HOME_POSITION: PX4 streams them, ArduPilot only on request (§5.2).
    expected = 1.0 if gcs.ap.personality.name == "px4" else 0.0
    assert rate("EXTENDED_SYS_STATE") == pytest.approx(expected, abs=0.3)


def test_set_message_interval_changes_disables_and_restores_a_stream(gcs):
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000) == mav.MAV_RESULT_ACCEPTED  # 50 Hz
    since = gcs.t
    gcs.run(2.0, dt=0.01)
    assert len(gcs.of_type("ATTITUDE", since)) == pytest.approx(100, abs=2)
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == mav.MAV_RESULT_ACCEPTED
    since = gcs.t
    gcs.run(1.0)
    assert gcs.of_type("ATTITUDE", since) == []
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == mav.MAV_RESULT_ACCEPTED
    since = gcs.t
    gcs.run(2.0)
    assert len(gcs.of_type("ATTITUDE", since)) == pytest.approx(40, abs=2)
    # A stream that is off by default can be switched on.
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 200000) == mav.MAV_RESULT_ACCEPTED
    since = gcs.t
    gcs.run(2.0)
    assert len(gcs.of_type("EXTENDED_SYS_STATE", since)) == pytest.approx(10, abs=1)


def test_message_interval_for_a_message_it_cannot_send_is_refused(gcs):
    expected = mav.MAV_RESULT_DENIED if gcs.ap.personality.name == "px4" else mav.MAV_RESULT_FAILED
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000) == expected
    assert gcs.result(mav.MAV_CMD_REQUEST_MESSAGE, 395) == mav.MAV_RESULT_UNSUPPORTED


def test_rates_can_be_configured_at_start():
    gcs = Gcs("ardupilot", config=AutopilotConfig(stream_hz={30: 50.0, 245: 2.0}, rangefinder=True))
    since = gcs.t
    gcs.run(2.0, dt=0.02)
    assert len(gcs.of_type("ATTITUDE", since)) == pytest.approx(100, abs=2)
    assert len(gcs.of_type("EXTENDED_SYS_STATE", since)) == pytest.approx(4, abs=1)
    assert gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 132, 100000) == 0
    gcs.run(0.5)
    assert gcs.latest("DISTANCE_SENSOR").current_distance == 20       # on the ground: minimum


def test_attitude_and_local_position_match_the_vehicle(gcs):
    gcs.take_off(5.0)
    gcs.follow_mode()
    gcs.stream(velocity_setpoint(3.0, 0.0, 0.0, 0.2), 0.5)
    att, pos = gcs.latest("ATTITUDE"), gcs.latest("LOCAL_POSITION_NED")
    s = gcs.ap.vehicle
    assert att.pitch < -0.05                                  # accelerating north: nose down
    assert att.pitch == pytest.approx(s.pitch_rad, abs=0.05)
    assert pos.z == pytest.approx(s.position_ned_m[2], abs=0.1)
    assert pos.vx == pytest.approx(s.velocity_ned_mps[0], abs=0.3)


def test_extended_sys_state_reports_takeoff_in_air_and_on_ground():
    gcs = Gcs("px4")
    gcs.run(1.0)
    assert gcs.latest("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    gcs.arm()
    gcs.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    gcs.run(1.0)
    assert gcs.latest("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_TAKEOFF
    gcs.run(5.0)
    assert gcs.latest("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_IN_AIR


# ------------------------------------------------------------------ gimbal


def test_gimbal_manager_information_describes_the_gimbal(gcs):
    since = gcs.t
    assert gcs.result(mav.MAV_CMD_REQUEST_MESSAGE, 280) == mav.MAV_RESULT_ACCEPTED
    info = gcs.of_type("GIMBAL_MANAGER_INFORMATION", since)[0]
    assert info.gimbal_device_id == GIMBAL_DEVICE_ID
    assert info.cap_flags & mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
    assert info.pitch_min == pytest.approx(-math.pi / 2) and info.pitch_max == pytest.approx(math.radians(30))
    since = gcs.t
    assert gcs.result(mav.MAV_CMD_REQUEST_MESSAGE, 283) == mav.MAV_RESULT_ACCEPTED
    device = gcs.of_type("GIMBAL_DEVICE_INFORMATION", since)[0]
    assert device.gimbal_device_id == GIMBAL_DEVICE_ID
    assert device.cap_flags == info.cap_flags & 0xFFFF


def _pitch_from_q(q) -> float:
    w, x, y, z = q
    return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))


def test_configure_then_set_pitchyaw_moves_the_gimbal_and_the_status_shows_the_owner(gcs):
    companion = mav.MAVLink(None, 1, 191)
    assert gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1, 0, 0, 0,
                      source=companion) == mav.MAV_RESULT_ACCEPTED
    gcs.run(0.5)
    status = gcs.latest("GIMBAL_MANAGER_STATUS") if gcs.ap.personality.name == "px4" else None
    if status is not None:
        assert (status.primary_control_sysid, status.primary_control_compid) == (1, 191)
    set_pitch = mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, 0, 0, math.radians(-45), math.nan,
                                                                math.nan, math.nan)
    gcs.run(1.5, each=lambda t: gcs.send(set_pitch, companion))
    assert math.degrees(gcs.ap.gimbal_state.pitch_rad) == pytest.approx(-45.0, abs=0.1)
    att = gcs.latest("GIMBAL_DEVICE_ATTITUDE_STATUS")
    assert math.degrees(_pitch_from_q(att.q)) == pytest.approx(-45.0, abs=0.5)
    assert att.gimbal_device_id == GIMBAL_DEVICE_ID
    assert att.flags & mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    # Release: control goes back to nobody.
    assert gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1, 0, 0, 0,
                      source=companion) == mav.MAV_RESULT_ACCEPTED
    assert gcs.ap.gimbal_manager.primary.sysid == 0


def test_px4_ignores_gimbal_commands_from_a_component_without_control_ardupilot_does_not():
    for personality, moves in (("px4", False), ("ardupilot", True)):
        gcs = Gcs(personality)
        msg = mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, 0, 0, -0.5, math.nan, math.nan, math.nan)
        gcs.run(1.0, each=lambda t, m=msg, g=gcs: g.send(m))
        assert (abs(gcs.ap.gimbal_state.pitch_rad + 0.5) < 1e-3) is moves
        assert (gcs.ap.gimbal_manager.ignored_commands > 0) is not moves


def test_gimbal_pitch_rate_command_turns_until_the_limit(gcs):
    gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
    msg = mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, 0, 0, math.nan, math.nan, -1.0, math.nan)
    gcs.run(1.0, each=lambda t: gcs.send(msg))
    assert gcs.ap.gimbal_state.pitch_rad == pytest.approx(-1.0, abs=0.06)
    gcs.run(2.0, each=lambda t: gcs.send(msg))
    assert gcs.ap.gimbal_state.pitch_rad == pytest.approx(-math.pi / 2)


def test_gimbal_manager_pitchyaw_command_and_legacy_mount_control_point_the_camera(gcs):
    gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
    assert gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -30, math.nan, math.nan, math.nan, 0, 0, 0) == 0
    gcs.run(1.0)
    assert math.degrees(gcs.ap.gimbal_state.pitch_rad) == pytest.approx(-30.0, abs=0.1)
    assert gcs.result(mav.MAV_CMD_DO_MOUNT_CONTROL, -60, 0, 0, 0, 0, 0,
                      mav.MAV_MOUNT_MODE_MAVLINK_TARGETING) == mav.MAV_RESULT_ACCEPTED
    gcs.run(1.0)
    assert math.degrees(gcs.ap.gimbal_state.pitch_rad) == pytest.approx(-60.0, abs=0.1)
    assert gcs.result(mav.MAV_CMD_DO_MOUNT_CONTROL, 0, 0, 0, 0, 0, 0, mav.MAV_MOUNT_MODE_NEUTRAL) == 0
    gcs.run(1.0)
    assert gcs.ap.gimbal_state.pitch_rad == pytest.approx(0.0, abs=1e-3)


def test_earth_frame_gimbal_yaw_holds_its_bearing_while_the_vehicle_turns():
    gimbal = GimbalParams(has_yaw=True)
    gcs = Gcs("ardupilot", config=AutopilotConfig(gimbal=gimbal))
    gcs.take_off(5.0)
    lock = mav.GIMBAL_MANAGER_FLAGS_YAW_LOCK
    point = mav.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, lock, 0, -0.3, 0.5, math.nan, math.nan)
    turn = velocity_setpoint(0, 0, 0, 0.4)
    def each(t):
        gcs.send(point)
        gcs.send(turn)
    gcs.run(4.0, each=each)
    s, g = gcs.ap.vehicle, gcs.ap.gimbal_state
    assert abs(s.yaw_rad) > 0.5                               # the vehicle did turn
    assert math.remainder(s.yaw_rad + g.yaw_rad - 0.5, 2 * math.pi) == pytest.approx(0.0, abs=0.02)


def test_gimbal_manager_set_attitude_quaternion_points_the_camera():
    gcs = Gcs("px4", config=AutopilotConfig(gimbal=GimbalParams(has_yaw=True)))
    gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1)
    pitch, yaw = math.radians(-30.0), math.radians(20.0)
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    q = [cy * cp, -sy * sp, cy * sp, sy * cp]                   # ZYX with roll 0
    msg = mav.MAVLink_gimbal_manager_set_attitude_message(1, 1, 0, 0, q, math.nan, math.nan, math.nan)
    gcs.run(1.0, each=lambda t: gcs.send(msg))
    assert math.degrees(gcs.ap.gimbal_state.pitch_rad) == pytest.approx(-30.0, abs=0.1)
    assert math.degrees(gcs.ap.gimbal_state.yaw_rad) == pytest.approx(20.0, abs=0.1)


def test_no_gimbal_means_gimbal_commands_are_unsupported():
    gcs = Gcs("px4", config=AutopilotConfig(gimbal=None))
    assert gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1) == mav.MAV_RESULT_UNSUPPORTED
    assert gcs.result(mav.MAV_CMD_REQUEST_MESSAGE, 280) == mav.MAV_RESULT_UNSUPPORTED
    gcs.run(1.0)
    assert gcs.of_type("GIMBAL_DEVICE_ATTITUDE_STATUS") == []


# ------------------------------------------------------------------ simulated pilot


def test_the_pilot_can_take_over_at_any_moment_and_setpoints_are_no_longer_flown(gcs):
    gcs.take_off(5.0)
    gcs.follow_mode()
    takeover = "POSCTL" if gcs.ap.personality.name == "px4" else "LOITER"
    gcs.ap.pilot.switch_mode(takeover, at_s=gcs.t + 1.0)
    gcs.stream(velocity_setpoint(3.0, 0.0, 0.0), 1.2)
    assert gcs.ap.mode.name == takeover
    assert gcs.ap.pilot.log[-1][1:] == (takeover, mav.MAV_RESULT_ACCEPTED)
    assert gcs.ap.mode_log[-1][2] == "pilot"
    hb = gcs.latest("HEARTBEAT")
    assert hb.custom_mode == gcs.ap.mode.custom_mode
    gcs.stream(velocity_setpoint(3.0, 0.0, 0.0), 4.0)         # the app keeps streaming...
    assert np.linalg.norm(gcs.ap.vehicle.velocity_ned_mps) < 0.1   # ...and is ignored


# ------------------------------------------------------------------ robustness and determinism


def test_garbage_truncated_frames_bad_crcs_and_unknown_messages_never_crash(gcs):
    rng = np.random.default_rng(5)
    good = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    raw = good.pack(gcs.mav)
    bad_crc = bytearray(raw)
    bad_crc[-1] ^= 0xFF
    for blob in (rng.integers(0, 256, 2000, dtype=np.uint8).tobytes(), raw[:7], bytes(bad_crc),
                 b"\xfd" * 50, bytes([0xFD, 9, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00]) + bytes(11)):
        gcs.send_raw(blob)
    gcs.run(0.2)
    assert gcs.ap.commands_received == 0
    gcs.send_raw(raw)
    assert len(gcs.run(0.1)) > 0
    assert gcs.ap.commands_received == 1


def test_out_of_range_command_parameters_are_refused_not_acted_on(gcs):
    for params in ((math.inf, 0, 0), (1e9, 3e9, -5), (math.nan, math.nan, math.nan)):
        gcs.result(mav.MAV_CMD_DO_SET_MODE, *params)
    gcs.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.inf)
    gcs.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, math.inf)
    gcs.result(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, math.nan, 1e12, 0, 0, 0, 0, 99)
    gcs.run(2.0)
    assert gcs.ap.vehicle.landed and not gcs.ap.armed
    # PX4 reads a non-finite take-off altitude as "use MIS_TAKEOFF_ALT" and enters
    # AUTO.TAKEOFF (disarmed, so nothing moves); ArduPilot refuses it.
    allowed = {gcs.ap.personality.initial_mode, "AUTO.TAKEOFF"}
    assert gcs.ap.mode.name in allowed
    assert gcs.ap.acks_sent == gcs.ap.commands_received == 6


def test_the_same_inputs_give_the_same_bytes(gcs):
    name = gcs.ap.personality.name

    def session():
        a, b = memory_pair()
        ap = FakeAutopilot(name, transport=b)
        enc = mav.MAVLink(None, 255, 190)
        out = []
        for i in range(200):
            t = i * 0.05
            if i == 10:
                a.send(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc))
            ap.poll(t)
            out.extend(a.receive())
        return b"".join(out)

    assert session() == session()


def test_a_vehicle_that_starts_in_the_air_is_armed_and_holds(gcs):
    from sim.vehicle import MulticopterState

    g = Gcs(gcs.ap.personality.name, initial_state=MulticopterState.hovering([5.0, 0.0, -20.0]))
    assert g.ap.armed
    g.run(5.0)
    assert g.ap.vehicle.position_ned_m == pytest.approx([5.0, 0.0, -20.0], abs=1e-6)


def test_time_is_only_what_the_caller_passes():
    a, b = memory_pair()
    ap = FakeAutopilot("px4", transport=b)
    ap.poll(1000.0)
    ap.poll(1000.0)
    ap.poll(999.0)                        # going back in time changes nothing
    assert ap.vehicle.t_s == 1000.0
    ap.poll(1001.0)
    assert ap.vehicle.t_s == pytest.approx(1001.0)
    with pytest.raises(ValueError, match="now_s"):
        ap.poll(math.nan)
