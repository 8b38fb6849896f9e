"""Telemetry cache (units, history, time alignment), gimbal v2 / legacy fallback, and the camera
tracking component, against the scripted autopilot over the in-memory transport."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from link.camera import CameraConfig, StopTracking, TrackingStatus, TrackPoint, TrackRectangle
from link.errors import BadSetpointError
from link.gimbal import GimbalControlState
from link.telemetry import LandedState, quaternion_to_euler
from link.vehicle import LinkConfig
from tests.link_peer import ARDUPILOT, PX4, Rig

# ------------------------------------------------------------------------------------------------
# telemetry
# ------------------------------------------------------------------------------------------------


def test_telemetry_is_converted_to_si_units_and_timestamped():
    rig = Rig(attitude=False).connect()
    p = rig.peer.mav
    p.attitude_send(1000, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03)
    p.local_position_ned_send(1000, 1.0, 2.0, -10.0, 0.5, -0.5, 0.1)
    p.global_position_int_send(1000, 473977420, 85455940, 498000, 10000, 150, -250, 30, 9000)
    p.altitude_send(0, 0, 498.0, -10, 10.0, float("nan"), 9.5)
    p.extended_sys_state_send(0, mav.MAV_LANDED_STATE_IN_AIR)
    p.home_position_send(473977000, 85455000, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    rig.run(0.02)
    tel = rig.vehicle.telemetry
    assert tel.attitude.yaw_rad == pytest.approx(3.0) and tel.attitude.t_s == pytest.approx(0.2)
    assert tel.attitude.time_boot_ms == 1000
    lp = tel.local_position
    assert (lp.north_m, lp.east_m, lp.down_m, lp.vd_mps) == pytest.approx((1, 2, -10, 0.1))
    gp = tel.global_position
    assert gp.lat_deg == pytest.approx(47.397742) and gp.alt_amsl_m == pytest.approx(498.0)
    assert gp.alt_rel_m == pytest.approx(10.0) and gp.ve_mps == pytest.approx(-2.5)
    assert gp.heading_rad == pytest.approx(math.pi / 2)
    assert tel.height_above_ground.height_m == pytest.approx(9.5)
    assert tel.height_above_ground.source == "ALTITUDE.bottom_clearance"
    assert tel.landed_state is LandedState.IN_AIR
    assert tel.home.alt_amsl_m == pytest.approx(488.0)


def test_height_from_a_downward_rangefinder_and_not_from_other_orientations():
    rig = Rig(attitude=False).connect()
    p = rig.peer.mav
    p.distance_sensor_send(0, 20, 4000, 735, 0, 0, mav.MAV_SENSOR_ROTATION_NONE, 0)
    rig.run(0.02)
    assert rig.vehicle.telemetry.height_above_ground is None
    p.distance_sensor_send(0, 20, 4000, 735, 0, 0, mav.MAV_SENSOR_ROTATION_PITCH_270, 0)
    p.distance_sensor_send(0, 20, 4000, 9000, 0, 0, mav.MAV_SENSOR_ROTATION_PITCH_270, 0)
    rig.run(0.02)
    h = rig.vehicle.telemetry.height_above_ground
    assert h.height_m == pytest.approx(7.35) and h.source == "DISTANCE_SENSOR"


def test_non_finite_telemetry_is_not_recorded():
    rig = Rig(attitude=False).connect()
    rig.peer.mav.attitude_send(1, float("nan"), 0, 0, 0, 0, 0)
    rig.peer.mav.global_position_int_send(0, 2_000_000_000, 0, 0, 0, 0, 0, 0, 65535)
    rig.run(0.02)
    assert rig.vehicle.telemetry.attitude is None
    assert rig.vehicle.telemetry.global_position is None


def test_attitude_history_interpolates_yaw_across_the_wrap():
    rig = Rig(attitude=False).connect()
    rig.peer.attitude(1000, yaw=math.pi - 0.1)
    rig.run(0.1)
    rig.peer.attitude(1100, yaw=-math.pi + 0.1)
    rig.run(0.1)
    tel = rig.vehicle.telemetry
    t0, t1 = (a.t_s for a in tel.attitudes)
    mid = tel.attitude_at((t0 + t1) / 2)
    assert abs(abs(mid.yaw_rad) - math.pi) < 1e-9  # through ±π, not through 0
    assert mid.time_boot_ms == 1050
    assert tel.attitude_at(t0 - 1.0) is None  # outside the history, beyond max_gap_s
    assert tel.attitudes.nearest(t1 + 0.01).time_boot_ms == 1100


def test_history_keeps_only_the_last_n_samples():
    rig = Rig(attitude=False, config=LinkConfig(request_streams=False, camera=None, history_len=5))
    rig.connect()
    for i in range(12):
        rig.peer.attitude(i)
        rig.run(0.01)
    assert [a.time_boot_ms for a in rig.vehicle.telemetry.attitudes] == [7, 8, 9, 10, 11]


def test_status_texts_are_kept():
    rig = Rig().connect()
    rig.peer.mav.statustext_send(4, b"Preflight Fail: GPS")
    rig.run(0.02)
    assert rig.vehicle.telemetry.status_texts.latest.text == "Preflight Fail: GPS"


# ------------------------------------------------------------------------------------------------
# gimbal
# ------------------------------------------------------------------------------------------------


def test_gimbal_v2_takes_control_once_streams_pitchyaw_and_releases_once():
    rig = Rig().connect()
    for _ in range(20):
        rig.vehicle.command_gimbal(-0.6, 0.2, rig.t)
        rig.run(0.05)
    cfg = rig.peer.commands(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)
    assert len(cfg) == 1
    assert (cfg[0].param1, cfg[0].param2, cfg[0].param3, cfg[0].param4) == (-2, -2, -1, -1)
    assert rig.vehicle.gimbal.state is GimbalControlState.V2
    streams = rig.peer.of_type("GIMBAL_MANAGER_SET_PITCHYAW")
    assert len(streams) >= 15
    m = streams[-1]
    assert (m.pitch, m.yaw) == pytest.approx((-0.6, 0.2))
    assert math.isnan(m.pitch_rate) and math.isnan(m.yaw_rate)
    assert m.flags == mav.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
    rig.vehicle.release()
    rig.run(1.0)
    cfg = rig.peer.commands(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)
    assert len(cfg) == 2 and (cfg[1].param1, cfg[1].param2) == (-3, -3)
    assert len(rig.peer.of_type("GIMBAL_MANAGER_SET_PITCHYAW")) == len(streams)


def test_gimbal_commands_go_to_the_manager_that_reports_status():
    rig = Rig().connect()
    gm = mav.MAVLink(None, 1, 154)
    rig.peer.send_raw(mav.MAVLink_gimbal_manager_status_message(0, 0, 0, 0, 0, 0, 0).pack(gm))
    rig.run(0.02)
    rig.vehicle.command_gimbal(-0.3, 0.0, rig.t)
    rig.run(0.05)
    (cmd,) = [c for r in rig.peer.received if (c := r.msg).get_type() == "COMMAND_LONG"]
    assert cmd.target_component == 154


@pytest.mark.parametrize("result", [mav.MAV_RESULT_UNSUPPORTED, None])
def test_gimbal_falls_back_to_the_legacy_mount_command(result):
    rig = Rig(results={mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: result}).connect()
    for _ in range(60):
        rig.vehicle.command_gimbal(math.radians(-30), math.radians(10), rig.t)
        rig.run(0.05)
    assert rig.vehicle.gimbal.state is GimbalControlState.LEGACY
    mounts = rig.peer.commands(mav.MAV_CMD_DO_MOUNT_CONTROL)
    assert mounts
    assert (mounts[-1].param1, mounts[-1].param3) == pytest.approx((-30, 10))
    assert mounts[-1].param7 == mav.MAV_MOUNT_MODE_MAVLINK_TARGETING
    assert not rig.peer.of_type("GIMBAL_MANAGER_SET_PITCHYAW")
    times = [r.t_s for r in rig.peer.received if r.msg.get_type() == "COMMAND_LONG"
             and r.msg.command == mav.MAV_CMD_DO_MOUNT_CONTROL]
    assert min(b - a for a, b in zip(times, times[1:], strict=False)) >= 0.2 - 1e-6


def test_gimbal_denied_by_the_manager_is_left_alone():
    rig = Rig(results={mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: mav.MAV_RESULT_DENIED}).connect()
    rig.vehicle.command_gimbal(-0.5, 0.0, rig.t)
    rig.run(1.0)
    assert rig.vehicle.gimbal.state is GimbalControlState.REFUSED
    assert rig.vehicle.gimbal.error.result_name == "DENIED"
    assert not rig.peer.of_type("GIMBAL_MANAGER_SET_PITCHYAW")
    assert not rig.peer.commands(mav.MAV_CMD_DO_MOUNT_CONTROL)


@pytest.mark.parametrize("pitch, yaw", [(float("nan"), 0), (0, float("inf")), (-2.0, 0)])
def test_bad_gimbal_angles_raise(pitch, yaw):
    rig = Rig().connect()
    with pytest.raises(BadSetpointError):
        rig.vehicle.command_gimbal(pitch, yaw, rig.t)


def test_gimbal_attitude_is_read_back_from_the_device_quaternion():
    rig = Rig().connect()
    pitch = -0.7
    q = [math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]
    gd = mav.MAVLink(None, 1, 154)
    msg = mav.MAVLink_gimbal_device_attitude_status_message(
        0, 0, 0, mav.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, q, 0, 0, 0, 0
    )
    rig.peer.send_raw(msg.pack(gd))
    rig.run(0.02)
    g = rig.vehicle.telemetry.gimbal_attitude
    assert g.pitch_rad == pytest.approx(pitch) and g.roll_rad == pytest.approx(0, abs=1e-9)
    assert not g.yaw_in_earth_frame and g.component_id == 154
    assert g.source == "GIMBAL_DEVICE_ATTITUDE_STATUS"


def test_gimbal_attitude_from_ardupilots_legacy_mount_status():
    rig = Rig(ARDUPILOT).connect()
    rig.peer.mav.mount_status_send(0, 0, -4500, 0, 1500)
    rig.run(0.02)
    g = rig.vehicle.telemetry.gimbal_attitude
    assert (g.pitch_rad, g.yaw_rad) == pytest.approx((math.radians(-45), math.radians(15)))
    assert g.source == "MOUNT_STATUS"


def test_quaternion_to_euler_round_trip():
    roll, pitch, yaw = 0.1, -0.4, 2.5
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    assert quaternion_to_euler(q) == pytest.approx((roll, pitch, yaw))
    with pytest.raises(ValueError):
        quaternion_to_euler((0, 0, 0, 0))


# ------------------------------------------------------------------------------------------------
# camera tracking component
# ------------------------------------------------------------------------------------------------


class Gcs:
    """A ground station (sysid 255, compid 190) on the autopilot side of the link."""

    def __init__(self, rig):
        self.rig = rig
        self.mav = mav.MAVLink(None, 255, 190)

    def command(self, command, *params, target_component=100):
        p = list(params) + [0.0] * (7 - len(params))
        msg = mav.MAVLink_command_long_message(1, target_component, command, 0, *p)
        self.rig.peer.send_raw(msg.pack(self.mav))
        self.rig.run(0.02)
        acks = [r.msg for r in self.rig.peer.received if r.msg.get_type() == "COMMAND_ACK"]
        return acks[-1]


def _camera_rig(autopilot=PX4):
    return Rig(autopilot, config=LinkConfig(request_streams=False)).connect()


def test_camera_component_heartbeats_as_a_mavlink_camera():
    rig = _camera_rig().run(2.0)
    cams = [h for h in rig.peer.of_type("HEARTBEAT") if h.get_srcComponent() == 100]
    assert len(cams) >= 2
    assert all(h.type == mav.MAV_TYPE_CAMERA and h.autopilot == mav.MAV_AUTOPILOT_INVALID for h in cams)
    assert all(h.get_srcSystem() == 1 for h in cams)


def test_camera_information_advertises_point_and_rectangle_tracking():
    rig = _camera_rig()
    gcs = Gcs(rig)
    ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert ack.get_srcComponent() == 100
    (info,) = rig.peer.of_type("CAMERA_INFORMATION")
    assert info.flags & 512 and info.flags & 1024
    assert (info.resolution_h, info.resolution_v) == (1280, 720)
    ack = gcs.command(mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert len(rig.peer.of_type("CAMERA_INFORMATION")) == 2


def test_track_rectangle_and_point_are_handed_to_the_application():
    rig = _camera_rig()
    gcs = Gcs(rig)
    assert gcs.command(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.4, 0.3, 0.5, 0.6).result == 0
    assert gcs.command(mav.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.5, 0.05).result == 0
    assert gcs.command(mav.MAV_CMD_CAMERA_STOP_TRACKING).result == 0
    reqs = rig.vehicle.camera.take_requests()
    assert [type(r) for r in reqs] == [TrackRectangle, TrackPoint, StopTracking]
    rect = reqs[0]
    assert rect.requester == (255, 190)
    assert rect.box_px((1280, 720)) == pytest.approx((512.0, 216.0, 128.0, 216.0))
    assert reqs[1].center_px((1280, 720)) == (640.0, 360.0)
    assert rig.vehicle.camera.take_requests() == []


@pytest.mark.parametrize(
    "command, params",
    [
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (0.6, 0.3, 0.5, 0.6)),  # inverted
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (0.1, 0.1, 1.5, 0.6)),  # outside 0..1
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (float("nan"), 0.1, 0.5, 0.6)),
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (0.1, 0.1, 0.5, 0.6, 3)),  # autopilot camera 3
        (mav.MAV_CMD_CAMERA_TRACK_POINT, (-0.1, 0.5, 0.1)),
        (mav.MAV_CMD_CAMERA_TRACK_POINT, (0.5, 0.5, 2.0)),
        (mav.MAV_CMD_CAMERA_TRACK_POINT, (0.5, float("inf"), 0.1)),
    ],
)
def test_out_of_range_tracking_commands_are_denied_and_not_handed_on(command, params):
    rig = _camera_rig()
    ack = Gcs(rig).command(command, *params)
    assert ack.result == mav.MAV_RESULT_DENIED
    assert rig.vehicle.camera.take_requests() == []


def test_unknown_camera_commands_are_unsupported():
    rig = _camera_rig()
    ack = Gcs(rig).command(mav.MAV_CMD_IMAGE_START_CAPTURE, 0, 1, 1)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and ack.command == mav.MAV_CMD_IMAGE_START_CAPTURE


def test_commands_to_the_companion_component_are_unsupported():
    rig = _camera_rig()
    ack = Gcs(rig).command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=191)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and ack.get_srcComponent() == 191
    assert rig.vehicle.stats.commands_to_companion == 1


def test_tracking_status_streams_at_the_requested_interval_and_stops():
    rig = _camera_rig()
    gcs = Gcs(rig)
    rig.vehicle.camera.set_status(TrackingStatus.rectangle(0.4, 0.3, 0.5, 0.6, coasting=True))
    ack = gcs.command(
        mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, 500000
    )
    assert ack.result == 0
    start = rig.t
    rig.run(3.0)
    times = [t for t in rig.peer.times_of("CAMERA_TRACKING_IMAGE_STATUS") if t > start]
    assert len(times) in (6, 7)
    assert all(0.49 <= b - a <= 0.52 for a, b in zip(times, times[1:], strict=False))
    st = rig.peer.of_type("CAMERA_TRACKING_IMAGE_STATUS")[-1]
    assert st.tracking_status == 1 | 8 and st.tracking_mode == 2
    assert (st.rec_top_x, st.rec_bottom_y) == pytest.approx((0.4, 0.6))
    assert math.isnan(st.point_x)
    gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, -1)
    n = len(rig.peer.of_type("CAMERA_TRACKING_IMAGE_STATUS"))
    rig.run(2.0)
    assert len(rig.peer.of_type("CAMERA_TRACKING_IMAGE_STATUS")) == n


def test_tracking_status_interval_zero_is_the_2_hz_default_and_fast_requests_are_capped():
    rig = _camera_rig()
    gcs = Gcs(rig)
    gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 275, 0)
    assert rig.vehicle.camera.status_interval_s == 0.5
    gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 275, 10)
    assert rig.vehicle.camera.status_interval_s == 0.02
    ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 275, -7)
    assert ack.result == mav.MAV_RESULT_DENIED


def test_camera_config_is_validated():
    with pytest.raises(ValueError, match="100..105"):
        CameraConfig(component_id=191)
    with pytest.raises(ValueError, match="resolution"):
        CameraConfig(resolution_px=(0, 720))


def test_tracking_commands_also_arrive_as_command_int():
    rig = _camera_rig()
    gcs = mav.MAVLink(None, 255, 190)
    msg = mav.MAVLink_command_int_message(
        1, 100, 0, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, 0, 0.1, 0.2, 0.3, 0.4, 0, 0, 0
    )
    rig.peer.send_raw(msg.pack(gcs))
    rig.run(0.02)
    (req,) = rig.vehicle.camera.take_requests()
    assert (req.top_left_x, req.bottom_right_y) == pytest.approx((0.1, 0.4))
