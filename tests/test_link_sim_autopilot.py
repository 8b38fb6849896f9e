"""The link against the simulator's fake autopilot (``sim.autopilot``) in both personalities,
over the in-memory transport and over UDP on 127.0.0.1: a whole session as the follow
application will run it — connect, arm, take off, engage, fly a velocity, point the gimbal, be
overridden by the pilot."""

from __future__ import annotations

import time

import pytest

from link.modes import Autopilot
from link.telemetry import LandedState
from link.transport import UdpOutTransport, memory_pair
from link.vehicle import FollowState, LinkConfig, ReleaseReason, Vehicle, VelocityNed
from sim.autopilot import FakeAutopilot, UdpTransport

DT = 0.01


class Session:
    def __init__(self, personality, vehicle_transport=None, ap_transport=None, realtime=False):
        if vehicle_transport is None:
            vehicle_transport, ap_transport = memory_pair()
        self.vehicle = Vehicle(vehicle_transport, LinkConfig())
        self.ap = FakeAutopilot(personality, transport=ap_transport)
        self.t = 0.0
        self.realtime = realtime
        self.velocity = None
        self.gimbal = None

    def run(self, duration_s):
        end = self.t + duration_s
        while self.t < end - 1e-9:
            self.ap.poll(self.t)
            self.vehicle.poll(self.t)
            if self.velocity is not None:
                self.vehicle.command_velocity(self.velocity, 0.0, self.t)
            if self.gimbal is not None:
                self.vehicle.command_gimbal(*self.gimbal, self.t)
            self.t = round(self.t + DT, 9)
            if self.realtime:
                time.sleep(0.0003)  # let the loopback sockets deliver
        return self

    def take_off(self, alt_m=3.0):
        v = self.vehicle
        if v.autopilot is Autopilot.ARDUPILOT:
            mode = v.set_mode("GUIDED")
            self.run(0.3)
            assert mode.ok, mode.error
        arm = v.arm()
        self.run(0.3)
        assert arm.ok, arm.error
        takeoff = v.takeoff(alt_m)
        self.run(8.0)
        assert takeoff.ok, takeoff.error
        return self


@pytest.fixture(params=["px4", "ardupilot"])
def session(request):
    return Session(request.param).run(1.0)


def test_connects_and_reads_the_fake_autopilots_telemetry(session):
    v = session.vehicle
    tel = v.telemetry
    assert v.autopilot is (Autopilot.PX4 if session.ap.personality.name == "px4" else Autopilot.ARDUPILOT)
    assert tel.mode.name == session.ap.mode.name
    assert tel.armed is False
    assert tel.attitude is not None and tel.local_position is not None
    assert tel.global_position.lat_deg == pytest.approx(47.397742, abs=1e-5)
    assert tel.home.alt_amsl_m == pytest.approx(488.0)
    assert tel.landed_state is LandedState.ON_GROUND
    assert v.stats.parser.bad_frames == 0 and v.stats.parser.unknown == 0


def test_takes_off_to_the_requested_height_above_home(session):
    session.take_off(3.0)
    lp = session.vehicle.telemetry.local_position
    assert -lp.down_m == pytest.approx(3.0, abs=0.3)
    assert session.vehicle.telemetry.landed_state is LandedState.IN_AIR


def test_engages_follow_mode_and_flies_the_commanded_velocity(session):
    session.take_off()
    session.velocity = VelocityNed(1.0, 0.5, 0.0)
    session.vehicle.request_follow_mode()
    session.run(4.0)
    v = session.vehicle
    assert v.follow_state is FollowState.FOLLOWING, v.engage_error
    assert v.engage_error is None
    assert session.ap.mode.name in ("OFFBOARD", "GUIDED")
    lp = v.telemetry.local_position
    assert (lp.vn_mps, lp.ve_mps) == pytest.approx((1.0, 0.5), abs=0.1)
    assert session.ap.rejected_setpoints == 0


def test_stale_commands_bring_the_vehicle_to_a_hover(session):
    session.take_off()
    session.velocity = VelocityNed(2.0, 0.0, 0.0)
    session.vehicle.request_follow_mode()
    session.run(4.0)
    session.velocity = None  # the application stops commanding (a stalled tracker)
    session.run(3.0)
    lp = session.vehicle.telemetry.local_position
    assert abs(lp.vn_mps) < 0.1 and abs(lp.ve_mps) < 0.1
    assert session.vehicle.follow_state is FollowState.FOLLOWING  # still in control, hovering


def test_points_the_gimbal_and_reads_its_attitude_back(session):
    session.take_off()
    session.gimbal = (-0.6, 0.0)
    session.run(3.0)
    g = session.vehicle.telemetry.gimbal_attitude
    assert g is not None and g.pitch_rad == pytest.approx(-0.6, abs=0.02)
    assert session.vehicle.gimbal.state.value == "v2"


@pytest.mark.parametrize("personality, pilot_mode", [("px4", "POSCTL"), ("ardupilot", "LOITER")])
def test_pilot_takeover_releases_and_the_link_never_takes_the_mode_back(personality, pilot_mode):
    s = Session(personality).run(1.0).take_off()
    s.velocity = VelocityNed(1.0, 0.0, 0.0)
    s.gimbal = (-0.4, 0.0)
    s.vehicle.request_follow_mode()
    s.run(4.0)
    assert s.vehicle.follow_state is FollowState.FOLLOWING
    modes_before = len(s.ap.mode_log)
    s.ap.pilot.switch_mode(pilot_mode)
    s.run(10.0)  # the application keeps commanding all along
    v = s.vehicle
    assert v.follow_state is FollowState.RELEASED
    assert v.release_reason is ReleaseReason.PILOT_OVERRIDE
    assert s.ap.mode.name == pilot_mode
    assert [m for _t, m, _r in s.ap.mode_log[modes_before:]] == [pilot_mode]
    assert v.last_setpoint is not None
    sent_after = v.stats.setpoints_sent
    s.run(2.0)
    assert v.stats.setpoints_sent == sent_after


def test_application_hold_ends_following_without_a_release():
    s = Session("px4").run(1.0).take_off()
    s.velocity = VelocityNed(1.0, 0.0, 0.0)
    s.vehicle.request_follow_mode()
    s.run(3.0)
    hold = s.vehicle.hold()
    s.run(1.0)
    assert hold.ok
    assert s.ap.mode.name == "AUTO.LOITER"
    assert s.vehicle.follow_state is FollowState.IDLE
    assert s.vehicle.release_reason is ReleaseReason.APP


def test_autopilot_silence_releases_with_link_lost():
    s = Session("ardupilot").run(1.0).take_off()
    s.vehicle.request_follow_mode()
    s.run(1.0)
    assert s.vehicle.follow_state is FollowState.FOLLOWING
    for _ in range(200):  # the autopilot stops talking; only the vehicle side runs
        s.vehicle.poll(s.t)
        s.t = round(s.t + DT, 9)
    assert s.vehicle.follow_state is FollowState.RELEASED
    assert s.vehicle.release_reason is ReleaseReason.LINK_LOST


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_whole_session_over_udp_on_loopback(personality):
    ap_t = UdpTransport(bind=("127.0.0.1", 0))
    veh_t = UdpOutTransport("127.0.0.1", ap_t.local_address[1])
    try:
        s = Session(personality, veh_t, ap_t, realtime=True)
        deadline = time.monotonic() + 20
        s.run(1.5)
        assert s.vehicle.autopilot is not None
        s.take_off()
        s.velocity = VelocityNed(0.0, 1.0, 0.0)
        s.vehicle.request_follow_mode()
        s.run(4.0)
        assert s.vehicle.follow_state is FollowState.FOLLOWING
        assert s.vehicle.telemetry.local_position.ve_mps == pytest.approx(1.0, abs=0.15)
        assert time.monotonic() < deadline
    finally:
        veh_t.close()
        ap_t.close()
