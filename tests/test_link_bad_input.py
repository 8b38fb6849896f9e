"""Bad input at the link: random bytes, truncated packets, bad CRCs, unknown messages, other
system ids, out-of-range parameters — never a crash, never acted on. Includes a hypothesis fuzz
of the whole receive path of the vehicle (parser → dispatch → camera/commands/telemetry)."""

from __future__ import annotations

import math
import random

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from link.camera import StopTracking, TrackPoint, TrackRectangle
from link.vehicle import FollowState, LinkConfig, VelocityNed
from tests.link_peer import AP_GUIDED, ARDUPILOT, Rig

GCS = mav.MAVLink(None, 255, 190)


def _engaged_ardupilot():
    rig = Rig(ARDUPILOT, config=LinkConfig(request_streams=False)).connect()
    rig.app_command = (VelocityNed(1.0, 0.0, 0.0), 0.0)
    rig.vehicle.request_follow_mode()
    rig.run(0.5)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    return rig


def _inject(rig, data: bytes):
    """Bytes that arrive at the vehicle as if from the autopilot side."""
    rig.vehicle.transport.inject(data)


def _track_rect(x1=0.4, y1=0.3, x2=0.5, y2=0.6):
    return mav.MAVLink_command_long_message(
        1, 100, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, x1, y1, x2, y2, 0, 0, 0
    ).pack(GCS)


def test_random_bytes_between_frames_do_not_disturb_a_following_link():
    rig = _engaged_ardupilot()
    rng = random.Random(7)
    before = len(rig.setpoints())
    for _ in range(200):
        _inject(rig, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        rig.run(0.01)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    assert len(rig.setpoints()) - before >= 39
    assert rig.vehicle.stats.parser.skipped_bytes > 0


def test_bad_crc_and_truncated_commands_are_not_acted_on():
    rig = _engaged_ardupilot()
    bad_crc = bytearray(_track_rect())
    bad_crc[-2] ^= 0x55
    _inject(rig, bytes(bad_crc))
    _inject(rig, _track_rect()[:-4])
    rig.run(0.05)
    assert rig.vehicle.camera.take_requests() == []
    assert rig.vehicle.stats.parser.bad_frames >= 2
    _inject(rig, _track_rect())  # the same command intact is handled
    rig.run(0.05)
    assert len(rig.vehicle.camera.take_requests()) == 1


def test_unknown_message_ids_are_dropped_and_counted():
    rig = _engaged_ardupilot()
    frame = bytes([0xFD, 2, 0, 0, 9, 1, 1, 0xEE, 0xEE, 0x0E, 0xAB, 0xCD, 0x12, 0x34])
    _inject(rig, frame)
    rig.run(0.02)
    assert rig.vehicle.stats.parser.unknown == 1
    assert rig.vehicle.follow_state is FollowState.FOLLOWING


def test_another_systems_mode_change_is_not_a_pilot_override():
    rig = _engaged_ardupilot()
    other = mav.MAVLink(None, 2, 1)
    _inject(rig, mav.MAVLink_heartbeat_message(2, 3, 1, 5, 4, 3).pack(other))  # LOITER on sysid 2
    _inject(rig, mav.MAVLink_heartbeat_message(6, 8, 1, 5, 4, 3).pack(GCS))  # a GCS heartbeat
    rig.run(0.5)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    assert rig.vehicle.telemetry.mode.custom_mode == AP_GUIDED


def test_a_heartbeat_from_another_component_of_the_vehicle_is_not_the_autopilot():
    rig = _engaged_ardupilot()
    gimbal = mav.MAVLink(None, 1, 154)
    _inject(rig, mav.MAVLink_heartbeat_message(26, 8, 0, 0, 4, 3).pack(gimbal))
    rig.run(0.2)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING


def test_v1_frames_decode_and_are_handled():
    rig = _engaged_ardupilot()
    v1 = mav.MAVLink_command_long_message(
        1, 100, mav.MAV_CMD_CAMERA_STOP_TRACKING, 0, 0, 0, 0, 0, 0, 0, 0
    ).pack(GCS, force_mavlink1=True)
    _inject(rig, v1)
    rig.run(0.02)
    assert isinstance(rig.vehicle.camera.take_requests()[0], StopTracking)


# ------------------------------------------------------------------------------------------------
# fuzz
# ------------------------------------------------------------------------------------------------

_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 0.5, 1.0, -1.0, 2.0, float("nan")]),
)
_commands = st.sampled_from(
    [
        mav.MAV_CMD_CAMERA_TRACK_POINT,
        mav.MAV_CMD_CAMERA_TRACK_RECTANGLE,
        mav.MAV_CMD_CAMERA_STOP_TRACKING,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
        mav.MAV_CMD_REQUEST_MESSAGE,
        mav.MAV_CMD_DO_SET_MODE,
        mav.MAV_CMD_COMPONENT_ARM_DISARM,
        mav.MAV_CMD_NAV_TAKEOFF,
        12345,
    ]
)


@st.composite
def _packet(draw):
    kind = draw(st.sampled_from(["command", "heartbeat", "ack", "attitude", "bytes", "cut"]))
    sysid = draw(st.sampled_from([1, 1, 2, 255]))
    compid = draw(st.sampled_from([1, 100, 154, 190, 191]))
    sender = mav.MAVLink(None, sysid, compid)
    if kind == "bytes":
        return draw(st.binary(min_size=1, max_size=200))
    if kind == "command":
        command = draw(_commands)
        params = [draw(_floats) for _ in range(7)]
        # the target-camera parameter is mostly a plausible id, so the range checks are reached
        camera_param = {mav.MAV_CMD_CAMERA_TRACK_POINT: 3, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE: 4,
                        mav.MAV_CMD_CAMERA_STOP_TRACKING: 0}.get(command)
        if camera_param is not None:
            params[camera_param] = draw(st.sampled_from([0.0, 0.0, 100.0, 3.0, float("nan")]))
        msg = mav.MAVLink_command_long_message(
            draw(st.sampled_from([1, 1, 1, 0, 2])),
            draw(st.sampled_from([100, 100, 0, 1, 191])),
            command,
            draw(st.integers(0, 255)),
            *params,
        )
    elif kind == "heartbeat":
        msg = mav.MAVLink_heartbeat_message(
            draw(st.sampled_from([2, 6, 18, 30])),
            draw(st.sampled_from([3, 8, 12, 0])),
            draw(st.integers(0, 255)),
            draw(st.integers(0, 2**32 - 1)),
            draw(st.integers(0, 8)),
            3,
        )
    elif kind == "ack":
        msg = mav.MAVLink_command_ack_message(
            draw(_commands), draw(st.integers(0, 9)), 0, 0, draw(st.sampled_from([0, 1])), 191
        )
    else:
        msg = mav.MAVLink_attitude_message(0, draw(_floats), draw(_floats), draw(_floats), 0, 0, 0)
    raw = msg.pack(sender)
    if kind == "cut":
        return raw[: draw(st.integers(1, len(raw) - 1))]
    return raw


def _request_is_valid(req) -> bool:
    if isinstance(req, TrackPoint):
        return all(0.0 <= v <= 1.0 and math.isfinite(v) for v in (req.x, req.y, req.radius))
    if isinstance(req, TrackRectangle):
        vals = (req.top_left_x, req.top_left_y, req.bottom_right_x, req.bottom_right_y)
        return (
            all(0.0 <= v <= 1.0 and math.isfinite(v) for v in vals)
            and req.top_left_x < req.bottom_right_x
            and req.top_left_y < req.bottom_right_y
        )
    return isinstance(req, StopTracking)


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(st.lists(_packet(), min_size=1, max_size=25))
def test_fuzzed_receive_path_never_crashes_and_never_acts_on_invalid_input(packets):
    rig = Rig(ARDUPILOT, config=LinkConfig(request_streams=False, system_id=1)).connect()
    before_setpoints = len(rig.setpoints())
    for raw in packets:
        _inject(rig, raw)
        rig.run(0.01)
    vehicle = rig.vehicle
    # nothing in there asked the link to fly: it never engaged by itself
    assert vehicle.follow_state is FollowState.IDLE
    assert len(rig.setpoints()) == before_setpoints
    # every tracking request handed to the application is within the protocol's ranges
    assert all(_request_is_valid(r) for r in vehicle.camera.take_requests())
    # every ACK the link produced answers a command and is addressed to its sender
    for ack in rig.peer.of_type("COMMAND_ACK"):
        if ack.get_srcSystem() == 1 and ack.get_srcComponent() in (100, 191):
            assert ack.target_system != 0


@st.composite
def _tracking_command(draw):
    command = draw(
        st.sampled_from([mav.MAV_CMD_CAMERA_TRACK_POINT, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE])
    )
    params = [draw(_floats) for _ in range(7)]
    params[3 if command == mav.MAV_CMD_CAMERA_TRACK_POINT else 4] = draw(
        st.sampled_from([0.0, 100.0, 3.0, float("nan")])
    )
    return command, params


def _params_valid(command, p, resolution_px, min_side_px) -> bool:
    unit = [v for v in (p[:3] if command == mav.MAV_CMD_CAMERA_TRACK_POINT else p[:4])]
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in unit):
        return False
    cam = p[3] if command == mav.MAV_CMD_CAMERA_TRACK_POINT else p[4]
    if cam not in (0.0, 100.0):
        return False
    if command == mav.MAV_CMD_CAMERA_TRACK_POINT:
        return True
    if not (p[0] < p[2] and p[1] < p[3]):
        return False
    # a rectangle narrower or lower than the minimum side (in pixels) is denied, not tracked
    w, h = resolution_px
    return p[2] * w - p[0] * w >= min_side_px - 1e-9 and p[3] * h - p[1] * h >= min_side_px - 1e-9


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_tracking_command(), min_size=1, max_size=10))
# found by a CI run: a rectangle 1.4e-45 wide is valid by the protocol's ranges but too small
@example([(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, [0.0, 0.0, 1.401298464324817e-45, 0.5, 0.0, 0.0, 0.0])])
def test_fuzzed_tracking_commands_are_accepted_exactly_when_valid(commands):
    rig = Rig(ARDUPILOT, config=LinkConfig(request_streams=False, system_id=1)).connect()
    expected = []
    for command, params in commands:
        # params travel as float32: compare with what the camera actually receives
        params = [float(mav.struct.unpack("<f", mav.struct.pack("<f", v))[0]) for v in params]
        msg = mav.MAVLink_command_long_message(1, 100, command, 0, *params)
        _inject(rig, msg.pack(GCS))
        rig.run(0.01)
        ack = rig.peer.of_type("COMMAND_ACK")[-1]
        cam_cfg = rig.vehicle.camera.config
        valid = _params_valid(command, params, cam_cfg.resolution_px, cam_cfg.min_rectangle_side_px)
        assert ack.result == (mav.MAV_RESULT_ACCEPTED if valid else mav.MAV_RESULT_DENIED)
        expected.append(valid)
    handed = rig.vehicle.camera.take_requests()
    assert len(handed) == sum(expected)
    assert all(_request_is_valid(r) for r in handed)
