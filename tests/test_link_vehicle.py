"""The link against a scripted autopilot over the in-memory transport: identity, flavour,
commands, setpoint streaming, the PX4 stream-first rule, pilot override, link loss."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from link.errors import (
    CommandFailed,
    CommandTemporarilyRejected,
    CommandTimeout,
    LinkConfigError,
    NotConnectedError,
    NotReadyError,
)
from link.mavlink import MavParser
from link.modes import Autopilot, UnknownAutopilotError
from link.transport import memory_pair
from link.vehicle import (
    STATUSTEXT_CHUNK_BYTES,
    FollowState,
    LinkConfig,
    ReleaseReason,
    StatusSeverity,
    Vehicle,
    VelocityNed,
    statustext_chunks,
)
from tests.link_peer import (
    AP_GUIDED,
    AP_LOITER,
    ARDUPILOT,
    DT,
    OFFBOARD,
    PX4,
    PX4_HOLD,
    PX4_POSCTL,
    Rig,
)

# ------------------------------------------------------------------------------------------------
# identity and flavour
# ------------------------------------------------------------------------------------------------


def test_only_an_announcing_heartbeat_is_sent_before_the_vehicle_is_known():
    ours, theirs = memory_pair()
    vehicle = Vehicle(ours, LinkConfig(camera=None))
    for i in range(250):
        vehicle.poll(i * 0.01)
    msgs = MavParser().feed_all(theirs.receive())
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
    assert all(m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER for m in msgs)
    with pytest.raises(NotConnectedError):
        vehicle.request_follow_mode()


def test_companion_uses_vehicle_sysid_component_191_and_onboard_controller_heartbeat():
    rig = Rig(system_id=42).connect().run(2.0)
    hbs = rig.peer.of_type("HEARTBEAT")
    assert hbs, "the companion sends heartbeats"
    assert all(h.get_srcSystem() == 42 and h.get_srcComponent() == 191 for h in hbs)
    assert all(h.type == mav.MAV_TYPE_ONBOARD_CONTROLLER for h in hbs)
    assert all(h.autopilot == mav.MAV_AUTOPILOT_INVALID for h in hbs)
    times = rig.peer.times_of("HEARTBEAT")
    assert 0.9 <= min(b - a for a, b in zip(times, times[1:], strict=False)) <= 1.1
    assert rig.vehicle.system_id == 42


@pytest.mark.parametrize("autopilot, expected", [(PX4, Autopilot.PX4), (ARDUPILOT, Autopilot.ARDUPILOT)])
def test_flavour_mode_and_armed_come_from_the_heartbeat(autopilot, expected):
    mode = OFFBOARD if autopilot == PX4 else AP_GUIDED
    rig = Rig(autopilot, custom_mode=mode, armed=True).connect()
    tel = rig.vehicle.telemetry
    assert rig.vehicle.autopilot is expected
    assert tel.mode.name == ("OFFBOARD" if autopilot == PX4 else "GUIDED")
    assert tel.armed is True
    assert rig.vehicle.connected(rig.t)


def test_unknown_autopilot_is_a_clear_error_from_poll():
    rig = Rig(autopilot=mav.MAV_AUTOPILOT_GENERIC)
    with pytest.raises(UnknownAutopilotError, match="autopilot = 0 \\(GENERIC\\)"):
        rig.run(0.1)


def test_ground_station_and_camera_heartbeats_are_not_taken_for_the_vehicle():
    rig = Rig()
    rig.peer.send_heartbeats = False
    gcs = mav.MAVLink(None, 255, 190)
    for mav_type, autopilot, comp in ((6, 8, 190), (30, 8, 100), (2, 8, 1)):
        rig.peer.send_raw(
            mav.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 4, 3).pack(
                mav.MAVLink(None, 255 if comp == 190 else 1, comp)
            )
        )
    del gcs
    rig.run(0.1)
    assert rig.vehicle.autopilot is None and rig.vehicle.system_id is None
    assert rig.vehicle.stats.ignored_heartbeats == 3


def test_configured_system_id_ignores_other_vehicles():
    rig = Rig(config=LinkConfig(system_id=7, request_streams=False, camera=None), system_id=1)
    rig.run(0.5)
    assert rig.vehicle.autopilot is None
    assert rig.vehicle.stats.ignored_heartbeats >= 1


def test_telemetry_from_another_system_is_ignored():
    rig = Rig().connect()
    other = mav.MAVLink(None, 9, 1)
    rig.peer.send_raw(mav.MAVLink_attitude_message(5, 1.0, 1.0, 1.0, 0, 0, 0).pack(other))
    before = rig.vehicle.telemetry.attitude
    rig.attitude = False
    rig.run(0.05)
    assert rig.vehicle.telemetry.attitude == before
    assert rig.vehicle.stats.ignored_other_system >= 1


# ------------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------------


def test_arm_never_forces_and_resolves_from_the_ack():
    rig = Rig().connect()
    pc = rig.vehicle.arm()
    assert not pc.done
    rig.run(0.1)
    assert pc.ok and pc.result_or_raise() is True
    (cmd,) = rig.peer.commands(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert (cmd.param1, cmd.param2) == (1.0, 0.0)
    assert cmd.target_system == 1 and cmd.target_component == 1
    assert rig.peer.armed


def test_refusal_is_a_typed_exception_carrying_mav_result():
    rig = Rig(results={mav.MAV_CMD_COMPONENT_ARM_DISARM: mav.MAV_RESULT_FAILED}).connect()
    pc = rig.vehicle.arm()
    rig.run(0.1)
    assert pc.done and not pc.ok
    with pytest.raises(CommandFailed) as exc:
        pc.result_or_raise()
    assert exc.value.result == 4 and exc.value.result_name == "FAILED"
    assert "MAV_CMD_COMPONENT_ARM_DISARM" in str(exc.value)


def test_unanswered_command_is_retried_with_rising_confirmation_then_times_out():
    rig = Rig(results={mav.MAV_CMD_COMPONENT_ARM_DISARM: None}).connect()
    pc = rig.vehicle.arm()
    rig.run(1.5)
    assert not pc.done
    rig.run(1.0)
    sent = rig.peer.commands(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [c.confirmation for c in sent] == [0, 1, 2, 3]
    times = [r.t_s for r in rig.peer.received if r.msg.get_type() == "COMMAND_LONG"]
    assert all(0.49 <= b - a <= 0.52 for a, b in zip(times, times[1:], strict=False))
    assert pc.done
    with pytest.raises(CommandTimeout, match="4 attempt"):
        pc.result_or_raise()


def test_in_progress_ack_stops_retries_until_the_final_ack():
    rig = Rig(results={mav.MAV_CMD_COMPONENT_ARM_DISARM: None}).connect()
    pc = rig.vehicle.arm()
    rig.run(0.05)
    rig.peer.mav.command_ack_send(400, mav.MAV_RESULT_IN_PROGRESS, 50, 0, 1, 191)
    rig.run(2.0)
    assert pc.state.value == "in_progress" and pc.progress == 50
    assert len(rig.peer.commands(400)) == 1
    rig.peer.mav.command_ack_send(400, mav.MAV_RESULT_ACCEPTED, 100, 0, 1, 191)
    rig.run(0.05)
    assert pc.ok


def test_ack_for_another_component_or_from_another_system_does_not_resolve():
    rig = Rig(results={mav.MAV_CMD_COMPONENT_ARM_DISARM: None}).connect()
    pc = rig.vehicle.arm()
    rig.run(0.05)
    rig.peer.mav.command_ack_send(400, 0, 0, 0, 1, 99)  # addressed to component 99
    other = mav.MAVLink(None, 5, 1)
    rig.peer.send_raw(mav.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191).pack(other))
    rig.run(0.05)
    assert not pc.done


def test_same_command_waits_for_the_first_to_resolve():
    rig = Rig(results={mav.MAV_CMD_SET_MESSAGE_INTERVAL: None}).connect()
    first = rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 50)
    second = rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    rig.run(0.3)
    assert [c.param1 for c in rig.peer.commands(511)] == [30.0]
    rig.peer.mav.command_ack_send(511, 0, 0, 0, 1, 191)
    rig.run(0.05)
    assert first.ok and not second.done
    assert [c.param1 for c in rig.peer.commands(511)] == [30.0, 32.0]


def test_message_interval_is_requested_in_microseconds_and_zero_rate_disables():
    rig = Rig().connect()
    a = rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 50)
    rig.run(0.05)
    b = rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 0)
    rig.run(0.05)
    assert a.ok and b.ok
    assert [(c.param1, c.param2) for c in rig.peer.commands(511)] == [(30, 20000), (30, -1)]
    with pytest.raises(ValueError, match="rate"):
        rig.vehicle.request_message_interval(30, -1)
    with pytest.raises(ValueError, match="not in the dialect"):
        rig.vehicle.request_message_interval(60000, 1)


def test_default_streams_are_requested_once_when_the_vehicle_appears():
    rig = Rig(config=LinkConfig(camera=None)).connect().run(1.0)
    ids = [c.param1 for c in rig.peer.commands(511)]
    assert ids == [30, 32, 33, 245, 242, 285]
    assert [c.param1 for c in rig.peer.commands(512)] == [242]


def test_px4_takeoff_altitude_is_amsl_from_home():
    rig = Rig().connect()
    with pytest.raises(NotReadyError, match="AMSL"):
        rig.vehicle.takeoff(3.0)
    rig.peer.home(488.0)
    rig.run(0.05)
    pc = rig.vehicle.takeoff(3.0)
    rig.run(0.1)
    assert pc.ok
    (cmd,) = rig.peer.commands(mav.MAV_CMD_NAV_TAKEOFF)
    assert cmd.param7 == pytest.approx(491.0)
    assert math.isnan(cmd.param4)  # yaw: keep


def test_ardupilot_takeoff_altitude_is_relative():
    rig = Rig(ARDUPILOT).connect()
    rig.vehicle.takeoff(3.0)
    rig.run(0.1)
    (cmd,) = rig.peer.commands(mav.MAV_CMD_NAV_TAKEOFF)
    assert cmd.param7 == pytest.approx(3.0)


@pytest.mark.parametrize("alt", [0.0, -3, 1e4, float("nan"), float("inf")])
def test_takeoff_refuses_absurd_altitudes(alt):
    rig = Rig(ARDUPILOT).connect()
    with pytest.raises(ValueError, match="altitude"):
        rig.vehicle.takeoff(alt)
    assert not rig.peer.commands(mav.MAV_CMD_NAV_TAKEOFF)


@pytest.mark.parametrize(
    "autopilot, method, params",
    [
        (PX4, "hold", (1, 4, 3)),
        (PX4, "land", (1, 4, 6)),
        (PX4, "rtl", (1, 4, 5)),
        (ARDUPILOT, "hold", (1, 5, 0)),
        (ARDUPILOT, "land", (1, 9, 0)),
        (ARDUPILOT, "rtl", (1, 6, 0)),
    ],
)
def test_hold_land_rtl_are_mode_changes_with_the_flavours_numbers(autopilot, method, params):
    rig = Rig(autopilot).connect()
    pc = getattr(rig.vehicle, method)()
    rig.run(0.1)
    assert pc.ok
    (cmd,) = rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)
    assert (cmd.param1, cmd.param2, cmd.param3) == params


def test_set_mode_by_name_rejects_other_flavours_modes():
    rig = Rig(PX4).connect()
    with pytest.raises(ValueError, match="no mode 'GUIDED'"):
        rig.vehicle.set_mode("GUIDED")


# ------------------------------------------------------------------------------------------------
# setpoint streaming
# ------------------------------------------------------------------------------------------------


def _engaged(autopilot=PX4, **kw):
    rig = Rig(autopilot, **kw).connect()
    rig.app_command = (VelocityNed(1.0, -0.5, 0.2), 0.3)
    rig.vehicle.request_follow_mode()
    rig.run(2.0)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    return rig


def test_setpoints_are_velocity_yaw_rate_local_ned_at_20_hz_whatever_the_frame_rate():
    for frame_period in (1 / 30, 1 / 7):
        rig = _engaged()
        rig.frame_period_s = frame_period
        start = rig.t
        rig.run(2.0)
        sps = rig.setpoints(since_s=start)
        assert 39 <= len(sps) <= 41
        gaps = [b.t_s - a.t_s for a, b in zip(sps, sps[1:], strict=False)]
        assert max(gaps) <= 0.05 + 1e-6 and min(gaps) >= 0.05 - DT - 1e-6
        m = sps[-1].msg
        assert m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED and m.type_mask == 1479
        assert (m.target_system, m.target_component) == (1, 1)
        assert (m.vx, m.vy, m.vz, m.yaw_rate) == pytest.approx((1.0, -0.5, 0.2, 0.3))


def test_setpoint_on_command_sends_each_command_at_the_next_poll_and_caps_the_rate():
    cfg = LinkConfig(request_streams=False, camera=None, setpoint_on_command=True)
    for frame_period, max_rate_hz in ((1 / 30, 30.5), (1 / 60, 40.5)):
        rig = _engaged(config=cfg)
        rig.frame_period_s = frame_period
        start = rig.t
        rig.run(2.0)
        sps = rig.setpoints(since_s=start)
        gaps = [b.t_s - a.t_s for a, b in zip(sps, sps[1:], strict=False)]
        # never slower than the fixed stream, never closer than half its period
        assert max(gaps) <= 0.05 + 1e-6
        assert min(gaps) >= 0.025 - 1e-6
        assert len(sps) <= max_rate_hz * 2.0 + 1
        assert len(sps) > 41  # more than the 20 Hz stream: the commands pace it
    # at 30 fps every command leaves at the poll after the one that gave it: from the frame
    # time, ≤ 1 poll until the rig gives the command + 1 poll until it is sent + 1 poll until
    # the peer reads it; the fixed 20 Hz stream makes some commands wait most of its period

    def waits(config):
        rig = _engaged(config=config)
        start = rig.t
        rig.run(1.0)
        times = [sp.t_s for sp in rig.setpoints(since_s=start)]
        out = []
        for k in range(27):
            t_frame = start + k / 30
            out.append(min(t for t in times if t >= t_frame - 1e-9) - t_frame)
        return out

    assert max(waits(cfg)) <= 3 * DT + 1e-6
    assert max(waits(LinkConfig(request_streams=False, camera=None))) > 3 * DT + 0.01


def test_setpoint_on_command_must_be_a_bool():
    with pytest.raises(LinkConfigError, match="setpoint_on_command"):
        LinkConfig(setpoint_on_command="yes")


def test_px4_streams_for_more_than_a_second_before_requesting_offboard():
    rig = Rig(PX4).connect()
    rig.vehicle.request_follow_mode()
    assert rig.vehicle.follow_state is FollowState.PRE_STREAM
    rig.run(3.0)
    (mode_cmd,) = rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)
    t_request = next(r.t_s for r in rig.peer.received if r.msg is mode_cmd)
    before = rig.setpoints()
    before = [s for s in before if s.t_s < t_request]
    assert t_request - before[0].t_s >= 1.2 - 1e-6
    assert len(before) >= 20
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    assert rig.peer.custom_mode == OFFBOARD


def test_ardupilot_requests_guided_at_once():
    rig = Rig(ARDUPILOT).connect()
    rig.vehicle.request_follow_mode()
    rig.run(0.2)
    (cmd,) = rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)
    assert cmd.param2 == AP_GUIDED
    assert rig.vehicle.follow_state is FollowState.FOLLOWING


def test_offboard_refusal_lands_in_engage_error_and_stops_streaming():
    rig = Rig(PX4, results={mav.MAV_CMD_DO_SET_MODE: mav.MAV_RESULT_TEMPORARILY_REJECTED})
    rig.connect()
    rig.vehicle.request_follow_mode()
    rig.run(2.0)
    assert rig.vehicle.follow_state is FollowState.IDLE
    assert rig.vehicle.release_reason is ReleaseReason.ENGAGE_FAILED
    assert isinstance(rig.vehicle.engage_error, CommandTemporarilyRejected)
    n = len(rig.setpoints())
    rig.run(1.0)
    assert len(rig.setpoints()) == n


def test_stale_application_command_becomes_zero_velocity_and_zero_yaw_rate():
    rig = _engaged()
    rig.app_command = None  # the tracker stalls: no more commands
    stall = rig.t
    rig.run(1.0)
    sps = rig.setpoints(since_s=stall)
    fresh = [s.msg for s in sps if s.t_s <= stall + 0.5 - DT]
    stale = [s.msg for s in sps if s.t_s > stall + 0.5 + 1 / 30]
    assert fresh and all(m.vx == pytest.approx(1.0) for m in fresh)
    assert stale and all((m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0) for m in stale)
    assert all(m.type_mask == 1479 for m in stale)  # still a valid setpoint: proof of life


def test_setpoints_are_capped_keeping_the_horizontal_direction():
    rig = _engaged()
    rig.app_command = (VelocityNed(30.0, 40.0, 9.0), 10.0)
    rig.run(0.2)
    m = rig.setpoints()[-1].msg
    assert math.hypot(m.vx, m.vy) == pytest.approx(10.0, rel=1e-6)
    assert m.vx / m.vy == pytest.approx(0.75, rel=1e-6)
    assert m.vz == pytest.approx(3.0) and m.yaw_rate == pytest.approx(math.radians(120), rel=1e-6)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1"])
def test_non_finite_velocity_commands_raise(bad):
    from link.errors import BadSetpointError

    rig = _engaged()
    with pytest.raises(BadSetpointError):
        rig.vehicle.command_velocity(VelocityNed(bad, 0, 0), 0.0, rig.t)
    with pytest.raises(BadSetpointError):
        rig.vehicle.command_velocity(VelocityNed(0, 0, 0), bad, rig.t)


def test_already_in_follow_mode_starts_following_at_once():
    rig = Rig(ARDUPILOT, custom_mode=AP_GUIDED).connect()
    rig.vehicle.request_follow_mode()
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    rig.run(0.5)
    assert not rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)
    assert len(rig.setpoints()) >= 9


# ------------------------------------------------------------------------------------------------
# pilot override, release, link loss
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot, pilot_mode", [(PX4, PX4_POSCTL), (ARDUPILOT, AP_LOITER)])
def test_pilot_mode_change_releases_at_once_and_follow_mode_is_never_re_requested(
    autopilot, pilot_mode
):
    rig = _engaged(autopilot)
    rig.vehicle.command_gimbal(-0.5, 0.0, rig.t)
    rig.run(0.2)
    rig.peer.custom_mode = pilot_mode  # the pilot flips the mode switch
    rig.peer.heartbeat()
    switch = rig.t
    rig.run(0.02)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    assert rig.vehicle.release_reason is ReleaseReason.PILOT_OVERRIDE
    # the application keeps calling command_velocity / command_gimbal: nothing goes out
    rig.run(30.0)
    for r in rig.peer.received:
        if r.t_s > switch + 0.011:
            assert r.msg.get_type() not in (
                "SET_POSITION_TARGET_LOCAL_NED",
                "GIMBAL_MANAGER_SET_PITCHYAW",
            ), r.msg.get_type()
    mode_cmds = rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)
    assert len(mode_cmds) == 1, "the follow mode was requested once, by the application"
    assert rig.peer.custom_mode == pilot_mode


def test_application_mode_change_while_following_is_not_an_override():
    rig = _engaged(PX4)
    rig.vehicle.hold()
    rig.run(0.5)
    assert rig.peer.custom_mode == PX4_HOLD
    assert rig.vehicle.follow_state is FollowState.IDLE
    assert rig.vehicle.release_reason is ReleaseReason.APP


def test_follow_can_be_engaged_again_only_by_the_application_after_an_override():
    rig = _engaged(ARDUPILOT)
    rig.peer.custom_mode = AP_LOITER
    rig.peer.heartbeat()
    rig.run(1.0)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    rig.vehicle.request_follow_mode()  # an explicit operator decision
    rig.run(0.5)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    assert len(rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)) == 2


def test_disarm_while_following_releases():
    rig = _engaged(ARDUPILOT, armed=True)
    rig.peer.armed = False
    rig.peer.heartbeat()
    rig.run(0.05)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    assert rig.vehicle.release_reason is ReleaseReason.DISARMED


def test_release_stops_setpoints_and_sends_no_mode_change():
    rig = _engaged(PX4)
    rig.vehicle.release()
    t = rig.t
    rig.run(2.0)
    assert not rig.setpoints(since_s=t)
    assert len(rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)) == 1
    assert rig.vehicle.follow_state is FollowState.IDLE
    assert rig.vehicle.release_reason is ReleaseReason.APP


def test_lost_heartbeat_stops_streaming():
    rig = _engaged(PX4)
    rig.peer.send_heartbeats = False
    lost = rig.t
    rig.run(4.0)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    assert rig.vehicle.release_reason is ReleaseReason.LINK_LOST
    last = rig.setpoints()[-1].t_s
    assert last - lost <= 3.1


def test_stale_attitude_stops_streaming_within_the_telemetry_timeout():
    rig = _engaged(PX4)
    rig.attitude = False
    stop = rig.t
    rig.run(2.0)
    assert rig.vehicle.release_reason is ReleaseReason.LINK_LOST
    assert rig.setpoints()[-1].t_s - stop <= 1.05


def test_pending_follow_request_is_cancelled_when_the_pilot_switches_during_engagement():
    rig = Rig(ARDUPILOT, results={mav.MAV_CMD_DO_SET_MODE: None}).connect()
    rig.vehicle.request_follow_mode()
    rig.run(0.1)
    assert rig.vehicle.follow_state is FollowState.ENGAGING
    rig.peer.custom_mode = AP_LOITER
    rig.peer.heartbeat()
    rig.run(3.0)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    assert len(rig.peer.commands(mav.MAV_CMD_DO_SET_MODE)) == 1, "no retry after the override"


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------


def test_config_from_a_toml_table_and_unknown_keys_are_named():
    cfg = LinkConfig.from_mapping(
        {"setpoint_rate_hz": 10, "camera": {"resolution_px": (640, 480)}, "system_id": 3}
    )
    assert cfg.setpoint_rate_hz == 10 and cfg.camera.resolution_px == (640, 480)
    with pytest.raises(ValueError, match="unknown link setting\\(s\\): setpoint_hz"):
        LinkConfig.from_mapping({"setpoint_hz": 10})


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("setpoint_rate_hz", 1.0, "2..100"),
        ("px4_prestream_s", 0.5, "> 1 s"),
        ("system_id", 0, "1..255"),
        ("ack_timeout_s", float("nan"), "> 0"),
        ("command_stale_s", 5.0, "0.05..2"),
    ],
)
def test_config_values_are_validated(field, value, match):
    with pytest.raises(ValueError, match=match):
        LinkConfig(**{field: value})


# ------------------------------------------------------------------------------------------------
# STATUSTEXT to the ground station
# ------------------------------------------------------------------------------------------------


def _texts(rig):
    return [r.msg for r in rig.peer.received if r.msg.get_type() == "STATUSTEXT"]


def _reassemble(msgs):
    """Texts as a ground station shows them: id 0 alone, else chunks by id in chunk_seq order
    until a chunk shorter than 50 bytes."""
    out, parts = [], {}
    for m in msgs:
        if m.id == 0:
            out.append(m.text)
            continue
        parts.setdefault(m.id, []).append((m.chunk_seq, m.text))
        if len(m.text) < STATUSTEXT_CHUNK_BYTES:
            out.append("".join(t for _, t in sorted(parts.pop(m.id))))
    return out


def test_short_status_text_is_one_message_with_id_0_from_the_companion():
    rig = Rig().connect()
    rig.vehicle.send_statustext("follow: target lost, holding", StatusSeverity.WARNING)
    rig.run(0.05)
    (m,) = _texts(rig)
    assert m.text == "follow: target lost, holding"
    assert m.severity == mav.MAV_SEVERITY_WARNING
    assert (m.id, m.chunk_seq) == (0, 0)
    assert m.get_srcComponent() == 191
    assert rig.vehicle.stats.statustexts_sent == 1


@pytest.mark.parametrize("length", [51, 100, 149, 150, 260])
def test_long_status_text_is_chunked_with_one_id_and_a_short_last_chunk(length):
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    rig = Rig().connect()
    rig.vehicle.send_statustext(text, StatusSeverity.NOTICE)
    rig.run(1.0)
    msgs = _texts(rig)
    assert len(msgs) == length // 50 + 1  # a text filling its last chunk gets an empty one
    assert {m.id for m in msgs} == {msgs[0].id} and msgs[0].id != 0
    assert [m.chunk_seq for m in msgs] == list(range(len(msgs)))
    assert all(len(m.text) == 50 for m in msgs[:-1]) and len(msgs[-1].text) < 50
    assert _reassemble(msgs) == [text]


def test_non_ascii_becomes_a_question_mark_and_successive_long_texts_get_new_ids():
    assert statustext_chunks("Höhe 8 m") == [b"H?he 8 m"]  # MAVLink char fields are ASCII
    text = "x" * 80
    rig = Rig().connect()
    rig.vehicle.send_statustext(text)
    rig.vehicle.send_statustext(text + "!")
    rig.run(1.0)
    msgs = _texts(rig)
    assert _reassemble(msgs) == [text, text + "!"]
    assert len({m.id for m in msgs}) == 2


def test_status_texts_are_rate_limited_queued_and_the_oldest_dropped_on_overflow():
    rig = Rig().connect()
    for i in range(80):
        rig.vehicle.send_statustext(f"text {i}")
    rig.run(0.05)
    assert len(_texts(rig)) <= 11  # a burst of 10 (+ one refilled within 50 ms)
    rig.run(8.0)
    got = [m.text for m in _texts(rig)]
    stats = rig.vehicle.stats
    assert stats.statustexts_dropped == 80 - 64  # the queue holds 64 chunks
    assert got == [f"text {i}" for i in range(16, 80)]  # in order, the oldest went
    times = [r.t_s for r in rig.peer.received if r.msg.get_type() == "STATUSTEXT"]
    assert (times[-1] - times[0]) >= (len(times) - 10) / 10.0 - 0.1  # ≤ 10 per second


def test_status_text_queued_before_the_vehicle_is_known_goes_out_once_it_is():
    ours, theirs = memory_pair()
    vehicle = Vehicle(ours, LinkConfig(camera=None))
    vehicle.send_statustext("follow: waiting for the vehicle")
    for i in range(50):
        vehicle.poll(i * 0.01)
    assert [m.get_type() for m in MavParser().feed_all(theirs.receive())] == ["HEARTBEAT"]
    rig = Rig().connect()
    rig.vehicle.send_statustext("follow: waiting for the vehicle")
    rig.run(0.05)
    assert [m.text for m in _texts(rig)] == ["follow: waiting for the vehicle"]


def test_status_text_still_goes_out_after_a_pilot_override():
    rig = _engaged(PX4)
    rig.peer.custom_mode = PX4_POSCTL
    rig.peer.heartbeat()
    rig.run(0.05)
    assert rig.vehicle.follow_state is FollowState.RELEASED
    rig.vehicle.send_statustext("follow: mode changed by pilot or GCS, released control",
                                StatusSeverity.WARNING)
    t = rig.t
    rig.run(0.5)
    assert _reassemble(_texts(rig)) == ["follow: mode changed by pilot or GCS, released control"]
    assert not rig.setpoints(since_s=t)


@pytest.mark.parametrize("text, severity, match", [
    ("", 6, "non-empty"), (None, 6, "non-empty"), ("x", 8, "0..7"), ("x", -1, "0..7"),
    ("x", True, "0..7"), ("x" * (256 * 50 + 1), 6, "chunks"),
])
def test_bad_status_texts_raise_value_error(text, severity, match):
    rig = Rig().connect()
    with pytest.raises(ValueError, match=match):
        rig.vehicle.send_statustext(text, severity)
