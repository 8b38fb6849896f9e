"""Mode names ↔ numbers for PX4 and ArduPilot Copter, heartbeat mode encoding, flavour errors."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from link.modes import (
    Autopilot,
    BaseModeFlag,
    CopterMode,
    ModeRole,
    UnknownAutopilotError,
    UnknownModeError,
    UnsupportedVehicleTypeError,
    autopilot_from_heartbeat,
    decode_heartbeat_mode,
    decode_set_mode_command,
    decode_set_mode_message,
    encode_heartbeat_mode,
    mode_by_name,
    mode_from_custom_mode,
    mode_names,
    px4_custom_mode,
    px4_main_sub,
    role_mode,
    set_mode_command_params,
)

# The reference's table (mavlink-reference.md §1.2): name → custom_mode decimal.
PX4_REFERENCE = {
    "MANUAL": 65536,
    "ALTCTL": 131072,
    "POSCTL": 196608,
    "ORBIT": 16973824,
    "AUTO.TAKEOFF": 33816576,
    "AUTO.LOITER": 50593792,
    "AUTO.MISSION": 67371008,
    "AUTO.RTL": 84148224,
    "AUTO.LAND": 100925440,
    "AUTO.FOLLOW_TARGET": 134479872,
    "AUTO.PRECLAND": 151257088,
    "ACRO": 327680,
    "OFFBOARD": 393216,
    "STABILIZED": 458752,
}


@pytest.mark.parametrize("name, value", sorted(PX4_REFERENCE.items()))
def test_px4_mode_numbers_match_the_reference_table(name, value):
    assert mode_by_name(Autopilot.PX4, name).custom_mode == value
    assert mode_from_custom_mode(Autopilot.PX4, value).name == name


def test_px4_mode_numbers_agree_with_pymavlinks_set_mode_table():
    # pymavlink's px4_map: name -> (base_mode, main, sub); its LOITER is PX4's AUTO.LOITER, etc.
    ours = {"LOITER": "AUTO.LOITER", "MISSION": "AUTO.MISSION", "RTL": "AUTO.RTL",
            "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF", "FOLLOWME": "AUTO.FOLLOW_TARGET"}
    for name, (_base, main, sub) in mavutil.px4_map.items():
        if name == "RTGS":  # removed from PX4 in 2020
            continue
        mode = mode_by_name(Autopilot.PX4, ours.get(name, name))
        assert px4_main_sub(mode.custom_mode) == (main, sub), name


def test_copter_mode_numbers_agree_with_pymavlinks_table():
    for number, name in mavutil.mode_mapping_acm.items():
        if name in ("POSITION", "OF_LOITER"):  # obsolete numbers 8 and 10
            with pytest.raises(UnknownModeError):
                mode_by_name(Autopilot.ARDUPILOT, name)
            continue
        assert mode_by_name(Autopilot.ARDUPILOT, name).custom_mode == number


def test_px4_custom_mode_packs_main_in_byte2_and_sub_in_byte3():
    assert px4_custom_mode(4, 3) == 0x03040000
    assert px4_main_sub(0x03040000) == (4, 3)
    with pytest.raises(ValueError, match="0..255"):
        px4_custom_mode(256, 0)


def test_names_are_case_insensitive_and_accept_qgc_aliases():
    assert mode_by_name(Autopilot.PX4, "Hold").name == "AUTO.LOITER"
    assert mode_by_name(Autopilot.PX4, "return").name == "AUTO.RTL"
    assert mode_by_name(Autopilot.ARDUPILOT, "guided").custom_mode == CopterMode.GUIDED


def test_unknown_mode_name_lists_the_known_ones():
    with pytest.raises(UnknownModeError, match="PX4 has no mode 'GUIDED'.*OFFBOARD"):
        mode_by_name(Autopilot.PX4, "GUIDED")


def test_unknown_custom_mode_decodes_without_raising():
    mode = mode_from_custom_mode(Autopilot.ARDUPILOT, 99)
    assert not mode.known and "0x63" in mode.name
    assert mode_from_custom_mode(Autopilot.PX4, 0x7F7F0000).known is False


@pytest.mark.parametrize("autopilot", list(Autopilot))
def test_every_mode_round_trips_through_the_heartbeat(autopilot):
    for name in mode_names(autopilot):
        mode = mode_by_name(autopilot, name)
        for armed in (False, True):
            base, custom = encode_heartbeat_mode(mode, armed)
            assert base & BaseModeFlag.CUSTOM_MODE_ENABLED
            assert decode_heartbeat_mode(autopilot, base, custom) == (mode, armed)


@pytest.mark.parametrize("autopilot", list(Autopilot))
def test_every_mode_round_trips_through_do_set_mode_and_set_mode(autopilot):
    for name in mode_names(autopilot):
        mode = mode_by_name(autopilot, name)
        p1, p2, p3 = set_mode_command_params(mode)
        assert not int(p1) & BaseModeFlag.SAFETY_ARMED  # a mode request is never an arm request
        assert decode_set_mode_command(autopilot, p1, p2, p3) == mode
        assert decode_set_mode_message(autopilot, 1, mode.custom_mode) == mode


def test_px4_do_set_mode_params_are_custom_flag_main_sub():
    assert set_mode_command_params(mode_by_name(Autopilot.PX4, "AUTO.RTL")) == (1.0, 4.0, 5.0)
    assert set_mode_command_params(mode_by_name(Autopilot.ARDUPILOT, "GUIDED")) == (1.0, 4.0, 0.0)


@pytest.mark.parametrize(
    "params",
    [(0, 4, 0), (1, 4.5, 0), (1, float("nan"), 0), (1, 99, 0), (1, float("inf"), 0)],
)
def test_bad_do_set_mode_params_are_refused(params):
    with pytest.raises(UnknownModeError):
        decode_set_mode_command(Autopilot.ARDUPILOT, *params)


def test_set_mode_message_without_custom_flag_is_refused():
    with pytest.raises(UnknownModeError, match="CUSTOM_MODE_ENABLED"):
        decode_set_mode_message(Autopilot.PX4, 0, 0x00060000)


def test_heartbeat_without_custom_mode_flag_decodes_as_unknown():
    mode, armed = decode_heartbeat_mode(Autopilot.PX4, 128, 0x00060000)
    assert armed and not mode.known


def test_roles_map_to_offboard_and_guided():
    assert role_mode(Autopilot.PX4, ModeRole.FOLLOW).custom_mode == 0x00060000
    assert role_mode(Autopilot.ARDUPILOT, ModeRole.FOLLOW).custom_mode == 4
    assert role_mode(Autopilot.PX4, ModeRole.HOLD).custom_mode == 0x03040000
    assert role_mode(Autopilot.ARDUPILOT, ModeRole.HOLD).name == "LOITER"
    assert role_mode(Autopilot.PX4, ModeRole.LAND).custom_mode == 0x06040000
    assert role_mode(Autopilot.ARDUPILOT, ModeRole.RTL).custom_mode == 6


def test_flavour_from_heartbeat():
    assert autopilot_from_heartbeat(12) is Autopilot.PX4
    assert autopilot_from_heartbeat(3, mav_type=2) is Autopilot.ARDUPILOT


@pytest.mark.parametrize("value, name", [(0, "GENERIC"), (8, "INVALID"), (200, "not a MAV")])
def test_unknown_autopilot_is_a_clear_error(value, name):
    with pytest.raises(UnknownAutopilotError, match=f"autopilot = {value} \\({name}") as exc:
        autopilot_from_heartbeat(value)
    assert exc.value.mav_autopilot == value


def test_ardupilot_plane_is_refused_because_its_mode_numbers_differ():
    with pytest.raises(UnsupportedVehicleTypeError, match="type = 1"):
        autopilot_from_heartbeat(3, mav_type=1)  # MAV_TYPE_FIXED_WING
