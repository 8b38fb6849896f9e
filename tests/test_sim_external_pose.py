"""Pose extraction from an external autopilot's telemetry: pure functions, both personalities'
message sets (hand-built and from the fake autopilot), the world anchor, the simulated gimbal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from link.mavlink import MavEncoder, dialect
from link.telemetry import Attitude, GimbalAttitude, GlobalPosition, Home, LocalPosition
from sim.autopilot import AutopilotConfig, FakeAutopilot, memory_pair
from sim.external.gimbal import SimulatedGimbal, gimbal_command
from sim.external.observer import ObserverConfig, TelemetryObserver
from sim.external.pose import (
    EARTH_RADIUS_M,
    Origin,
    PoseError,
    WorldAnchor,
    gimbal_pose,
    global_to_home_ned,
    origin_from_first_fix,
    origin_from_home,
    vehicle_pose,
)
from sim.vehicle import GimbalCommand, GimbalParams

HOME = Origin(47.397742, 8.545594, 488.0, (1.0, -2.0, -0.5), "HOME_POSITION")


def att(t, yaw=0.3, roll=0.02, pitch=-0.05):
    return Attitude(t, int(t * 1000), roll, pitch, yaw, 0.0, 0.0, 0.0)


def test_global_position_converts_to_metres_from_home():
    dlat = math.degrees(30.0 / EARTH_RADIUS_M)
    dlon = math.degrees(-12.0 / (EARTH_RADIUS_M * math.cos(math.radians(HOME.lat_deg))))
    p = global_to_home_ned(HOME.lat_deg + dlat, HOME.lon_deg + dlon, 498.0, HOME)
    np.testing.assert_allclose(p, [30.0, -12.0, -10.0], atol=1e-6)


def test_longitude_difference_wraps_at_the_antimeridian():
    o = Origin(0.0, 179.9999, 0.0, None, "first fix")
    p = global_to_home_ned(0.0, -179.9999, 0.0, o)
    assert p[1] == pytest.approx(EARTH_RADIUS_M * math.radians(0.0002), rel=1e-6)


def test_local_position_is_taken_relative_to_home_and_extrapolated_to_the_attitude_time():
    local = LocalPosition(10.0, 10000, 11.0, 3.0, -6.5, 2.0, 0.0, -0.5)
    pose = vehicle_pose(att(10.1), local, None, HOME)
    # (11, 3, −6.5) + 0.1 s × (2, 0, −0.5) − home (1, −2, −0.5)
    np.testing.assert_allclose(pose.position_ned_m, [10.2, 5.0, -6.05], atol=1e-9)
    assert pose.height_m == pytest.approx(6.05)
    assert pose.position_source == "LOCAL_POSITION_NED"
    assert pose.yaw_rad == pytest.approx(0.3)


def test_global_position_is_used_when_the_local_one_is_stale_with_the_relative_altitude():
    stale = LocalPosition(5.0, 5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    dlat = math.degrees(20.0 / EARTH_RADIUS_M)
    fix = GlobalPosition(10.0, 10000, HOME.lat_deg + dlat, HOME.lon_deg, 495.5, 7.0,
                         0.0, 1.0, 0.0, None)
    pose = vehicle_pose(att(10.0), stale, fix, HOME)
    assert pose.position_source == "GLOBAL_POSITION_INT"
    np.testing.assert_allclose(pose.position_ned_m, [20.0, 0.0, -7.0], atol=1e-6)


def test_no_pose_without_a_recent_position():
    stale = LocalPosition(5.0, 5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert vehicle_pose(att(10.0), stale, None, HOME) is None
    assert vehicle_pose(att(10.0), None, None, None) is None


def test_non_finite_telemetry_is_a_typed_error():
    local = LocalPosition(10.0, 10000, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(PoseError):
        vehicle_pose(att(10.0), local, None, HOME)
    with pytest.raises(PoseError):
        Origin(91.0, 0.0, 0.0, None, "first fix")


def test_first_fix_origin_is_the_ground_under_the_vehicle():
    fix = GlobalPosition(3.0, 3000, 47.0, 8.0, 510.0, 4.0, 0.0, 0.0, 0.0, None)
    local = LocalPosition(3.0, 3000, 2.0, 1.0, -4.0, 0.0, 0.0, 0.0)
    o = origin_from_first_fix(fix, local)
    assert (o.alt_amsl_m, o.local_ned_m, o.source) == (506.0, (2.0, 1.0, 0.0), "first fix")
    home = Home(1.0, 47.0, 8.0, 488.0, 1.0, 2.0, 3.0)
    assert origin_from_home(home).local_ned_m == (1.0, 2.0, 3.0)


def test_earth_frame_gimbal_yaw_becomes_relative_to_the_vehicle():
    g = GimbalAttitude(1.0, 0.0, -0.7, 1.2, True, "GIMBAL_DEVICE_ATTITUDE_STATUS", 154)
    p = gimbal_pose(g, vehicle_yaw_rad=1.0)
    assert (p.pitch_rad, p.yaw_rad) == (pytest.approx(-0.7), pytest.approx(0.2))
    g2 = GimbalAttitude(1.0, 0.0, -0.7, 0.4, False, "MOUNT_ORIENTATION", 1)
    assert gimbal_pose(g2, 1.0).yaw_rad == pytest.approx(0.4)


def test_world_anchor_puts_the_vehicle_heading_on_the_scenario_heading():
    a = WorldAnchor.facing((-8.0, 0.0), world_heading_rad=0.5, vehicle_yaw_rad=2.0)
    assert a.yaw_to_world(2.0) == pytest.approx(0.5)
    np.testing.assert_allclose(a.to_world([0.0, 0.0, -6.0]), [-8.0, 0.0, -6.0])
    # 10 m along the vehicle's heading in the home frame is 10 m along 0.5 rad in the world
    p_home = np.array([10 * math.cos(2.0), 10 * math.sin(2.0), -3.0])
    np.testing.assert_allclose(a.to_world(p_home), [-8 + 10 * math.cos(0.5), 10 * math.sin(0.5), -3.0])
    np.testing.assert_allclose(a.to_home(a.to_world(p_home)), p_home, atol=1e-12)


# -- message sets ---------------------------------------------------------------------------

def _observer_with(messages, gimbal_mode="auto"):
    obs = TelemetryObserver(ObserverConfig(home_wait_s=1.0, gimbal_mode=gimbal_mode))
    enc = MavEncoder(1, 1)
    hb = dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_QUADROTOR, messages[0], 0, 0, 4, 3)
    obs.receive(enc.encode(hb), 0.0)
    for i, m in enumerate(messages[1:]):
        src = enc if not isinstance(m, tuple) else MavEncoder(1, m[0])
        obs.receive(src.encode(m[1] if isinstance(m, tuple) else m), 0.01 * i)
    return obs


def _q(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def test_px4_message_set_attitude_quaternion_local_position_home_and_gimbal_device():
    d = dialect
    msgs = [d.MAV_AUTOPILOT_PX4,
            d.MAVLink_home_position_message(473977420, 85455940, 488000, 2.0, 1.0, 0.3,
                                            [1, 0, 0, 0], 0, 0, 0, 0),
            d.MAVLink_local_position_ned_message(5000, 12.0, -3.0, -7.7, 1.0, 0.0, 0.0),
            d.MAVLink_attitude_quaternion_message(5000, *_q(0.05, -0.1, 1.5), 0.0, 0.0, 0.0),
            (154, d.MAVLink_gimbal_device_attitude_status_message(
                0, 0, 4999, d.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, _q(0.0, -0.6, 1.7),
                0.0, 0.0, 0.0, 0))]
    obs = _observer_with(msgs)
    pose = obs.latest_pose()
    assert obs.origin.source == "HOME_POSITION"
    np.testing.assert_allclose(pose.position_ned_m, [10.0, -4.0, -8.0], atol=1e-6)
    assert (pose.roll_rad, pose.pitch_rad, pose.yaw_rad) == pytest.approx((0.05, -0.1, 1.5))
    g = obs.gimbal_at(pose.t_s, pose.yaw_rad)
    assert (g.pitch_rad, g.yaw_rad, g.source) == (pytest.approx(-0.6), pytest.approx(0.2),
                                                  "GIMBAL_DEVICE_ATTITUDE_STATUS")


def test_ardupilot_message_set_attitude_global_position_first_fix_and_mount_status():
    d = dialect
    lat = int(round((47.0 + math.degrees(15.0 / EARTH_RADIUS_M)) * 1e7))
    msgs = [d.MAV_AUTOPILOT_ARDUPILOTMEGA,
            d.MAVLink_global_position_int_message(1000, 470000000, 80000000, 500000, 0, 0, 0, 0, 0),
            d.MAVLink_attitude_message(1000, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0),
            d.MAVLink_global_position_int_message(2500, lat, 80000000, 506000, 6000, 0, 0, 0, 0),
            d.MAVLink_mount_status_message(1, 1, -3000, 0, 500, 0),
            d.MAVLink_attitude_message(2500, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0)]
    obs = _observer_with(msgs)
    assert obs.origin.source == "first fix" and obs.origin.alt_amsl_m == pytest.approx(500.0)
    pose = obs.latest_pose()
    np.testing.assert_allclose(pose.position_ned_m, [15.0, 0.0, -6.0], atol=0.01)
    assert pose.position_source == "GLOBAL_POSITION_INT"
    g = obs.gimbal_at(pose.t_s, pose.yaw_rad)
    assert (g.pitch_rad, g.yaw_rad, g.source) == (pytest.approx(math.radians(-30)),
                                                  pytest.approx(math.radians(5)), "MOUNT_STATUS")


class _Hub:
    """The fake autopilot's transport when two in-memory clients share it."""

    datagram = True

    def __init__(self, *ends):
        self.ends = ends

    def receive(self):
        return [p for e in self.ends for p in e.receive()]

    def send(self, data):
        for e in self.ends:
            e.send(data)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_pose_from_the_fake_autopilot_matches_its_vehicle_state(personality):
    from link.vehicle import LinkConfig, VehicleProtocol

    obs_end, ap_end1 = memory_pair()
    app_end, ap_end2 = memory_pair()
    ap = FakeAutopilot(personality, transport=_Hub(ap_end1, ap_end2), config=AutopilotConfig())
    obs = TelemetryObserver()
    app = VehicleProtocol(LinkConfig())
    t = 0.0

    def tick(n=1):
        nonlocal t
        for _ in range(n):
            t += 0.01
            ap.poll(t)
            for p in obs_end.receive():
                obs.receive(p, t)
            for p in app_end.receive():
                app.receive_data(p, t, datagram=True)
            obs.update(t)
            app.update(t)
            for p in obs.data_to_send():
                obs_end.send(p)
            for p in app.data_to_send():
                app_end.send(p)

    tick(100)
    if personality == "ardupilot":
        app.set_mode("GUIDED")
        tick(20)
    app.arm()
    tick(20)
    app.takeoff(6.0)
    tick(800)  # 8 s: climbing to / holding 6 m
    app.command_gimbal(-0.5, 0.0, t)
    tick(200)
    pose = obs.latest_pose()
    assert pose is not None and obs.origin is not None
    truth = ap.vehicle
    np.testing.assert_allclose(pose.position_ned_m, truth.position_ned_m, atol=0.05)
    assert pose.height_m == pytest.approx(truth.height_m, abs=0.05) and pose.height_m > 5.0
    assert pose.yaw_rad == pytest.approx(truth.yaw_rad, abs=1e-3)
    g = obs.gimbal_at(pose.t_s, pose.yaw_rad)
    assert g.source == "GIMBAL_DEVICE_ATTITUDE_STATUS"
    assert g.pitch_rad == pytest.approx(ap.gimbal_state.pitch_rad, abs=0.01)
    assert g.pitch_rad == pytest.approx(-0.5, abs=0.02)
    # every rate request was answered (accepted, or refused where the fake has no such stream)
    assert all(r is not None for r in obs.rate_requests.values())
    assert obs.clock.rate == pytest.approx(1.0, abs=1e-3)


# -- simulated gimbal --------------------------------------------------------------------------

def test_gimbal_commands_of_every_kind_are_decoded():
    d = dialect
    v2 = d.MAVLink_gimbal_manager_set_pitchyaw_message(1, 1, d.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME,
                                                       0, -0.4, 1.3, math.nan, math.nan)
    c = gimbal_command(v2, 1, vehicle_yaw_rad=1.0)
    assert (c.pitch_rad, c.yaw_rad) == (pytest.approx(-0.4), pytest.approx(0.3))
    pitchyaw = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0,
                                              -20.0, 5.0, math.nan, math.nan, 0.0, 0.0, 0.0)
    c = gimbal_command(pitchyaw, 1, 0.0)
    assert (c.pitch_rad, c.yaw_rad) == (pytest.approx(math.radians(-20)), pytest.approx(math.radians(5)))
    mount = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_DO_MOUNT_CONTROL, 0, -35.0, 0.0, 0.0,
                                           0.0, 0.0, 0.0, float(d.MAV_MOUNT_MODE_MAVLINK_TARGETING))
    assert gimbal_command(mount, 1, 0.0).pitch_rad == pytest.approx(math.radians(-35))
    other_system = d.MAVLink_gimbal_manager_set_pitchyaw_message(2, 1, 0, 0, -0.4, 0.0, 0.0, 0.0)
    assert gimbal_command(other_system, 1, 0.0) is None
    arm = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert gimbal_command(arm, 1, 0.0) is None


def test_simulated_gimbal_moves_within_its_rate_limit_in_autopilot_time():
    g = SimulatedGimbal(GimbalParams(pitch_rate_max_rads=math.radians(90)), initial_pitch_rad=0.0)
    g.advance(10.0)
    g.command(GimbalCommand(pitch_rad=-math.pi / 2), 10.0)
    assert g.advance(10.5).pitch_rad == pytest.approx(-math.pi / 4, abs=1e-6)  # 90°/s × 0.5 s
    assert g.advance(12.0).pitch_rad == pytest.approx(-math.pi / 2, abs=1e-3)


def test_without_a_reported_gimbal_the_applications_commands_drive_the_camera():
    obs = _observer_with([dialect.MAV_AUTOPILOT_PX4,
                          dialect.MAVLink_attitude_message(1000, 0, 0, 0, 0, 0, 0)])
    cmd = MavEncoder(1, 191).encode(dialect.MAVLink_gimbal_manager_set_pitchyaw_message(
        1, 1, dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME, 0, -0.3, 0.0, math.nan, math.nan))
    obs.observe_application(cmd, 0.1)
    g = obs.gimbal_at(3.0, 0.0)
    assert (g.source, g.pitch_rad) == ("simulated", pytest.approx(-0.3, abs=1e-3))
    assert obs.stats.gimbal_commands_seen == 1
    fixed = _observer_with([dialect.MAV_AUTOPILOT_PX4], gimbal_mode="fixed")
    assert fixed.gimbal_at(1.0, 0.0).source == "fixed"


def test_world_is_placed_with_the_vehicle_at_the_scenario_start_facing_its_heading():
    from sim.camera import PinholeCamera
    from sim.external.camera import ExternalCamera, ExternalCameraParams
    from sim.scenarios import make_scenario
    from sim.world import GroundParams

    d = dialect
    # a vehicle already flying 30 m north-east of home, heading 2 rad, when the camera joins
    obs = _observer_with([d.MAV_AUTOPILOT_PX4,
                          d.MAVLink_home_position_message(473977420, 85455940, 488000, 0.0, 0.0,
                                                          0.0, [1, 0, 0, 0], 0, 0, 0, 0),
                          d.MAVLink_local_position_ned_message(5000, 20.0, 22.0, -6.0, 0, 0, 0),
                          d.MAVLink_attitude_message(5000, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0)])
    sc = make_scenario("walk", ground=GroundParams(size_m=40.0, m_per_px=0.25))
    cam = ExternalCamera(sc, PinholeCamera.from_fov_deg(160, 120, 80.0), obs,
                         ExternalCameraParams(start_height_m=0.0))
    rec = cam.render_due(0.0).record
    np.testing.assert_allclose(rec.vehicle_ned_m[:2], sc.start.position_ned_m[:2], atol=1e-3)
    assert rec.vehicle_yaw_rad == pytest.approx(sc.start.yaw_rad, abs=1e-4)
    assert rec.distance_m == pytest.approx(sc.follow_distance_m, abs=1e-3)
    home = np.asarray(rec.home_ne_m)
    assert np.hypot(*(home - np.asarray(rec.vehicle_ned_m[:2]))) == pytest.approx(math.hypot(20, 22), abs=1e-3)
