"""The fake autopilot under bad input (fuzzed) and with MAVLink 2 signing."""

from __future__ import annotations

import math

import numpy as np
from autopilot_harness import Gcs, velocity_setpoint
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import FakeAutopilot

COMMANDS = [mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
            mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE,
            mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
            mav.MAV_CMD_DO_MOUNT_CONTROL, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 65535]
floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
SENDER = mav.MAVLink(None, 255, 190)


def _command(draw_cmd, params, target):
    return mav.MAVLink_command_long_message(target[0], target[1], draw_cmd, 0, *params).pack(SENDER)


packets = st.one_of(
    st.binary(max_size=300),
    st.builds(_command, st.sampled_from(COMMANDS), st.lists(floats, min_size=7, max_size=7),
              st.sampled_from([(1, 1), (0, 0), (2, 1), (1, 100)])),
    st.builds(lambda frame, mask, vals: velocity_setpoint(*vals[:4], frame=frame, mask=mask).pack(SENDER),
              st.integers(0, 255), st.integers(0, 65535), st.lists(floats, min_size=4, max_size=4)),
    st.builds(lambda p, y, pr, yr, f: mav.MAVLink_gimbal_manager_set_pitchyaw_message(
        1, 1, f, 0, p, y, pr, yr).pack(SENDER), floats, floats, floats, floats, st.integers(0, 2**32 - 1)),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["px4", "ardupilot"]), st.lists(packets, max_size=25), st.integers(0, 2))
def test_any_input_never_crashes_and_every_command_for_us_is_answered_once(personality, blobs, cut):
    ap = FakeAutopilot(personality)
    t = 0.0
    for blob in blobs:
        t += 0.05
        data = blob[: max(1, len(blob) - cut)] if cut and blob else blob
        ap.receive(data, t)
        ap.step(t)
    ap.step(t + 1.0)
    assert ap.acks_sent == ap.commands_received
    assert ap.internal_errors == 0
    s = ap.vehicle
    assert np.isfinite(s.position_ned_m).all() and np.isfinite(s.velocity_ned_mps).all()
    assert s.position_ned_m[2] <= 0.0
    assert all(math.isfinite(v) for v in (s.roll_rad, s.pitch_rad, s.yaw_rad, ap.gimbal_state.pitch_rad))


def test_with_signing_unsigned_and_wrongly_signed_commands_are_rejected_and_counted():
    key = bytes(range(32))
    gcs = Gcs("px4")
    gcs.ap.enable_signing(key, timestamp_10us=10**12)
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == []          # unsigned
    wrong = mav.MAVLink(None, 255, 190)
    wrong.signing.secret_key = bytes(32 * [7])
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = 10**12 + 10
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, source=wrong) == []
    assert not gcs.ap.armed
    assert gcs.ap.parser_stats.signature_rejected == 2
    assert gcs.ap.parser_stats.signature_rejected_by_id[mav.MAVLINK_MSG_ID_COMMAND_LONG] == 2
    right = mav.MAVLink(None, 255, 190)
    right.signing.secret_key = key
    right.signing.sign_outgoing = True
    right.signing.timestamp = 10**12 + 20
    acks = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, source=right)
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] and gcs.ap.armed
    # What the autopilot sends is signed too.
    assert all(m.get_msgbuf()[2] & mav.MAVLINK_IFLAG_SIGNED for m in gcs.received[-5:])
