"""Autopilot flavours and flight modes: names ↔ numbers for PX4 and ArduPilot Copter.

This module is the one place where the project turns mode *names* into the numbers that travel
in ``HEARTBEAT.custom_mode``, ``MAV_CMD_DO_SET_MODE`` and ``SET_MODE``, and back. The link uses it
to read the vehicle's mode and to request modes; the simulator's fake autopilot uses it to
publish its mode and to understand mode requests. Both sides therefore agree by construction,
and the tests check the numbers against pymavlink's own tables and the reference.

Encodings (``mavlink-reference.md`` §1.2, §1.3, §2.1):

* **PX4**: ``custom_mode`` is a union; bits 16–23 hold the *main* mode and bits 24–31 the *sub*
  mode, bits 0–15 are reserved (0)::

      custom_mode = (main << 16) | (sub << 24)        # OFFBOARD = 6 << 16 = 0x00060000

  ``MAV_CMD_DO_SET_MODE`` carries ``param1 = base_mode`` (CUSTOM_MODE_ENABLED set),
  ``param2 = main``, ``param3 = sub``. ``SET_MODE`` carries the whole ``custom_mode`` value.
  [PX4 src: px4_custom_mode.h; pymavlink mavutil.py interpret_px4_mode / set_mode_px4]
* **ArduPilot Copter**: ``custom_mode`` is the mode number itself (GUIDED = 4);
  ``MAV_CMD_DO_SET_MODE`` carries ``param1 = base_mode`` (CUSTOM_MODE_ENABLED), ``param2 = number``.
  [apm.xml COPTER_MODE; pymavlink mode_mapping_acm / set_mode_apm]
* ``base_mode``: bit 0 ``CUSTOM_MODE_ENABLED`` must be set for custom_mode to mean anything, bit 7
  ``SAFETY_ARMED`` is the armed flag. Modes are decoded from ``custom_mode`` only — PX4 ≥ 1.12 does
  not keep the other base_mode bits meaningful (pymavlink issue #793).

Mode *roles* (what the follow application needs, whatever the flavour) are given by
:func:`role_mode`: ``FOLLOW`` is the mode in which the companion streams velocity setpoints (PX4
OFFBOARD, ArduPilot GUIDED); ``HOLD`` (PX4 AUTO.LOITER "Hold", ArduPilot LOITER), ``RTL``,
``LAND``, ``TAKEOFF`` (PX4 AUTO.TAKEOFF; ArduPilot takes off *in* GUIDED, so its takeoff role is
GUIDED).

Examples
--------
>>> from link.modes import Autopilot, mode_by_name, encode_heartbeat_mode, decode_heartbeat_mode
>>> m = mode_by_name(Autopilot.PX4, "OFFBOARD")
>>> hex(m.custom_mode)
'0x60000'
>>> encode_heartbeat_mode(m, armed=True)
(129, 393216)
>>> decode_heartbeat_mode(Autopilot.PX4, 129, 393216)
(Mode(autopilot=<Autopilot.PX4: 12>, name='OFFBOARD', custom_mode=393216), True)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_INVALID",
    "MAV_AUTOPILOT_PX4",
    "Autopilot",
    "BaseModeFlag",
    "CopterMode",
    "Mode",
    "ModeRole",
    "Px4AutoSubMode",
    "Px4MainMode",
    "Px4PosctlSubMode",
    "UnknownAutopilotError",
    "UnknownModeError",
    "UnsupportedVehicleTypeError",
    "autopilot_from_heartbeat",
    "decode_heartbeat_mode",
    "decode_set_mode_command",
    "decode_set_mode_message",
    "encode_heartbeat_mode",
    "mode_by_name",
    "mode_from_custom_mode",
    "mode_names",
    "px4_custom_mode",
    "px4_main_sub",
    "role_mode",
    "set_mode_command_params",
]

# MAV_AUTOPILOT values [minimal.xml]
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12

_MAV_AUTOPILOT_NAMES = {
    0: "GENERIC",
    1: "RESERVED",
    2: "SLUGS",
    3: "ARDUPILOTMEGA",
    4: "OPENPILOT",
    5: "GENERIC_WAYPOINTS_ONLY",
    6: "GENERIC_WAYPOINTS_AND_SIMPLE_NAVIGATION_ONLY",
    7: "GENERIC_MISSION_FULL",
    8: "INVALID",
    9: "PPZ",
    10: "UDB",
    11: "FP",
    12: "PX4",
    13: "SMACCMPILOT",
    14: "AUTOQUAD",
    15: "ARMAZILA",
    16: "AEROB",
    17: "ASLUAV",
    18: "SMARTAP",
    19: "AIRRAILS",
    20: "REFLEX",
}

# MAV_TYPE values of multicopters (and helicopters, which fly the Copter firmware) [minimal.xml]:
# QUADROTOR 2, COAXIAL 3, HELICOPTER 4, HEXAROTOR 13, OCTOROTOR 14, TRICOPTER 15, DODECAROTOR 29,
# DECAROTOR 35. MAV_TYPE_GENERIC 0 is accepted as "unknown airframe" (some SITL setups send it).
_COPTER_MAV_TYPES = frozenset({0, 2, 3, 4, 13, 14, 15, 29, 35})


class UnknownAutopilotError(ValueError):
    """The heartbeat names an autopilot firmware that this project does not know how to fly.

    Attributes
    ----------
    mav_autopilot : int
        The ``HEARTBEAT.autopilot`` value (MAV_AUTOPILOT) that was seen.
    """

    def __init__(self, mav_autopilot: int) -> None:
        self.mav_autopilot = int(mav_autopilot)
        name = _MAV_AUTOPILOT_NAMES.get(self.mav_autopilot, "not a MAV_AUTOPILOT value")
        super().__init__(
            f"unknown autopilot: HEARTBEAT.autopilot = {self.mav_autopilot} ({name}); "
            f"only PX4 ({MAV_AUTOPILOT_PX4}) and ArduPilot ({MAV_AUTOPILOT_ARDUPILOTMEGA}) "
            "are supported"
        )


class UnsupportedVehicleTypeError(ValueError):
    """The vehicle is an ArduPilot firmware other than Copter (Plane, Rover, Sub…).

    ArduPilot's mode numbers depend on the vehicle firmware; only Copter's table is built in.

    Attributes
    ----------
    mav_type : int
        The ``HEARTBEAT.type`` value (MAV_TYPE) that was seen.
    """

    def __init__(self, mav_type: int) -> None:
        self.mav_type = int(mav_type)
        super().__init__(
            f"unsupported vehicle type: HEARTBEAT.type = {self.mav_type}; only multicopters "
            "(ArduCopter mode numbers) are supported"
        )


class UnknownModeError(ValueError):
    """A mode name (or number) that the given autopilot flavour does not have."""


class Autopilot(enum.Enum):
    """The autopilot flavours the project flies. The value is the ``MAV_AUTOPILOT`` number."""

    PX4 = MAV_AUTOPILOT_PX4
    ARDUPILOT = MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def mav_autopilot(self) -> int:
        """``HEARTBEAT.autopilot`` value of this flavour."""
        return self.value


def autopilot_from_heartbeat(mav_autopilot: int, mav_type: int | None = None) -> Autopilot:
    """The flavour named by a vehicle's heartbeat.

    Parameters
    ----------
    mav_autopilot : int
        ``HEARTBEAT.autopilot`` (MAV_AUTOPILOT): 12 PX4, 3 ArduPilot.
    mav_type : int, optional
        ``HEARTBEAT.type`` (MAV_TYPE). When given with an ArduPilot heartbeat, a non-copter type
        raises, because ArduPilot's mode numbers differ per vehicle firmware.

    Raises
    ------
    UnknownAutopilotError
        Anything but PX4 or ArduPilot (including ``MAV_AUTOPILOT_INVALID``, which components
        such as cameras and ground stations send — they are not autopilots).
    UnsupportedVehicleTypeError
        ArduPilot on a vehicle type that is not a multicopter.
    """
    try:
        autopilot = Autopilot(int(mav_autopilot))
    except ValueError:
        raise UnknownAutopilotError(mav_autopilot) from None
    if (
        autopilot is Autopilot.ARDUPILOT
        and mav_type is not None
        and int(mav_type) not in _COPTER_MAV_TYPES
    ):
        raise UnsupportedVehicleTypeError(mav_type)
    return autopilot


class BaseModeFlag(enum.IntFlag):
    """``HEARTBEAT.base_mode`` bits (MAV_MODE_FLAG) [minimal.xml]."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class Px4MainMode(enum.IntEnum):
    """PX4 main modes (byte 2 of custom_mode) [PX4 src: px4_custom_mode.h]."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    SIMPLE = 9
    TERMINATION = 10


class Px4AutoSubMode(enum.IntEnum):
    """PX4 sub modes of the AUTO main mode (byte 3 of custom_mode) [PX4 src: px4_custom_mode.h]."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class Px4PosctlSubMode(enum.IntEnum):
    """PX4 sub modes of the POSCTL main mode [PX4 src: px4_custom_mode.h]."""

    POSCTL = 0
    ORBIT = 1
    SLOW = 2


class CopterMode(enum.IntEnum):
    """ArduPilot Copter mode numbers (custom_mode) [apm.xml COPTER_MODE; pymavlink mode_mapping_acm]."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28
    RATE_ACRO = 29  # in pymavlink's table, not yet in the apm.xml snapshot


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` from main and sub mode: ``(main << 16) | (sub << 24)``.

    Raises
    ------
    ValueError
        ``main`` or ``sub`` outside 0..255.
    """
    main, sub = int(main), int(sub)
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode must be 0..255, got main={main} sub={sub}")
    return (main << 16) | (sub << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``: ``((cm >> 16) & 0xFF, (cm >> 24) & 0xFF)``."""
    custom_mode = int(custom_mode)
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# Canonical PX4 mode names are PX4's own ("AUTO.LOITER"), as pymavlink's px4_map and MAVROS use.
_PX4_MODES: dict[str, int] = {
    "MANUAL": px4_custom_mode(Px4MainMode.MANUAL),
    "ALTCTL": px4_custom_mode(Px4MainMode.ALTCTL),
    "POSCTL": px4_custom_mode(Px4MainMode.POSCTL),
    "ORBIT": px4_custom_mode(Px4MainMode.POSCTL, Px4PosctlSubMode.ORBIT),
    "POSCTL.SLOW": px4_custom_mode(Px4MainMode.POSCTL, Px4PosctlSubMode.SLOW),
    "AUTO.READY": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.READY),
    "AUTO.TAKEOFF": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    "AUTO.LOITER": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    "AUTO.MISSION": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    "AUTO.RTL": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    "AUTO.LAND": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    "AUTO.FOLLOW_TARGET": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.FOLLOW_TARGET),
    "AUTO.PRECLAND": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.PRECLAND),
    "AUTO.VTOL_TAKEOFF": px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.VTOL_TAKEOFF),
    "ACRO": px4_custom_mode(Px4MainMode.ACRO),
    "OFFBOARD": px4_custom_mode(Px4MainMode.OFFBOARD),
    "STABILIZED": px4_custom_mode(Px4MainMode.STABILIZED),
    "RATTITUDE": px4_custom_mode(Px4MainMode.RATTITUDE),
    "TERMINATION": px4_custom_mode(Px4MainMode.TERMINATION),
}
# QGC's display names and short forms people type; they resolve to the canonical names above.
_PX4_ALIASES: dict[str, str] = {
    "HOLD": "AUTO.LOITER",
    "LOITER": "AUTO.LOITER",
    "RTL": "AUTO.RTL",
    "RETURN": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "TAKEOFF": "AUTO.TAKEOFF",
    "MISSION": "AUTO.MISSION",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
    "FOLLOWME": "AUTO.FOLLOW_TARGET",
    "PRECLAND": "AUTO.PRECLAND",
    "POSITION": "POSCTL",
    "ALTITUDE": "ALTCTL",
    "STABILIZE": "STABILIZED",
}

_COPTER_MODES: dict[str, int] = {m.name: int(m) for m in CopterMode}
_COPTER_ALIASES: dict[str, str] = {"HOLD": "LOITER", "RETURN": "RTL"}


@dataclass(frozen=True)
class Mode:
    """One flight mode of one autopilot flavour.

    Attributes
    ----------
    autopilot : Autopilot
        The flavour the number belongs to.
    name : str
        Canonical name (PX4: ``"OFFBOARD"``, ``"AUTO.LOITER"``; ArduPilot: ``"GUIDED"``). A number
        that is not in the table decodes to ``"UNKNOWN(0x…)"`` (see :attr:`known`).
    custom_mode : int
        The value in ``HEARTBEAT.custom_mode`` / ``SET_MODE.custom_mode`` (uint32).
    """

    autopilot: Autopilot
    name: str
    custom_mode: int

    @property
    def known(self) -> bool:
        """False for a number that is not in this flavour's table."""
        return not self.name.startswith("UNKNOWN(")

    def __str__(self) -> str:
        return self.name


def _table(autopilot: Autopilot) -> tuple[dict[str, int], dict[str, str]]:
    if autopilot is Autopilot.PX4:
        return _PX4_MODES, _PX4_ALIASES
    if autopilot is Autopilot.ARDUPILOT:
        return _COPTER_MODES, _COPTER_ALIASES
    raise TypeError(f"expected an Autopilot, got {autopilot!r}")


def mode_names(autopilot: Autopilot) -> tuple[str, ...]:
    """Canonical mode names of a flavour (aliases not included)."""
    return tuple(_table(autopilot)[0])


def mode_by_name(autopilot: Autopilot, name: str) -> Mode:
    """Look a mode up by name (case-insensitive; PX4 also accepts QGC names like ``"Hold"``).

    Raises
    ------
    UnknownModeError
        The flavour has no mode of that name; the message lists the known names.
    """
    table, aliases = _table(autopilot)
    key = str(name).strip().upper().replace(" ", "_")
    key = aliases.get(key, key)
    if key not in table:
        raise UnknownModeError(f"{autopilot.name} has no mode {name!r}; known: {', '.join(table)}")
    return Mode(autopilot, key, table[key])


def mode_from_custom_mode(autopilot: Autopilot, custom_mode: int) -> Mode:
    """The mode a ``custom_mode`` value means. Never raises for a number: unknown → UNKNOWN(…).

    PX4's reserved low 16 bits are ignored when matching (they are 0 on the wire).
    """
    table, _ = _table(autopilot)
    custom_mode = int(custom_mode) & 0xFFFFFFFF
    key = custom_mode & 0xFFFF0000 if autopilot is Autopilot.PX4 else custom_mode
    for mode_name, value in table.items():
        if value == key:
            return Mode(autopilot, mode_name, value)
    return Mode(autopilot, f"UNKNOWN({custom_mode:#x})", custom_mode)


class ModeRole(enum.Enum):
    """What a mode is used for, independent of the flavour."""

    FOLLOW = "follow"  # the companion streams velocity setpoints: PX4 OFFBOARD, ArduPilot GUIDED
    HOLD = "hold"  # hover in place: PX4 AUTO.LOITER ("Hold"), ArduPilot LOITER
    RTL = "rtl"
    LAND = "land"
    TAKEOFF = "takeoff"  # PX4 AUTO.TAKEOFF; ArduPilot takes off in GUIDED


_ROLES: dict[Autopilot, dict[ModeRole, str]] = {
    Autopilot.PX4: {
        ModeRole.FOLLOW: "OFFBOARD",
        ModeRole.HOLD: "AUTO.LOITER",
        ModeRole.RTL: "AUTO.RTL",
        ModeRole.LAND: "AUTO.LAND",
        ModeRole.TAKEOFF: "AUTO.TAKEOFF",
    },
    Autopilot.ARDUPILOT: {
        ModeRole.FOLLOW: "GUIDED",
        ModeRole.HOLD: "LOITER",
        ModeRole.RTL: "RTL",
        ModeRole.LAND: "LAND",
        ModeRole.TAKEOFF: "GUIDED",
    },
}


def role_mode(autopilot: Autopilot, role: ModeRole) -> Mode:
    """The mode that plays ``role`` on ``autopilot`` (e.g. FOLLOW → OFFBOARD on PX4)."""
    return mode_by_name(autopilot, _ROLES[autopilot][role])


def encode_heartbeat_mode(mode: Mode, armed: bool) -> tuple[int, int]:
    """``(base_mode, custom_mode)`` for a vehicle's HEARTBEAT in ``mode``.

    ``base_mode = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if armed)``. Real PX4 also sets the
    STABILIZE/GUIDED/AUTO bits per mode; readers must not rely on them (see the module notes),
    so this minimal form is what the reference's fake-autopilot checklist asks for (§7.1).
    """
    base_mode = BaseModeFlag.CUSTOM_MODE_ENABLED
    if armed:
        base_mode |= BaseModeFlag.SAFETY_ARMED
    return int(base_mode), int(mode.custom_mode)


def decode_heartbeat_mode(
    autopilot: Autopilot, base_mode: int, custom_mode: int
) -> tuple[Mode, bool]:
    """``(mode, armed)`` from a vehicle's HEARTBEAT.

    The mode comes from ``custom_mode`` only; armed is ``base_mode & SAFETY_ARMED``. If the
    heartbeat does not set CUSTOM_MODE_ENABLED, the mode decodes as UNKNOWN (no custom mode).
    """
    armed = bool(int(base_mode) & BaseModeFlag.SAFETY_ARMED)
    if not int(base_mode) & BaseModeFlag.CUSTOM_MODE_ENABLED:
        return Mode(autopilot, f"UNKNOWN(base_mode={int(base_mode):#x})", int(custom_mode)), armed
    return mode_from_custom_mode(autopilot, custom_mode), armed


def set_mode_command_params(mode: Mode) -> tuple[float, float, float]:
    """``(param1, param2, param3)`` of ``MAV_CMD_DO_SET_MODE`` (176) requesting ``mode``.

    PX4: ``(CUSTOM_MODE_ENABLED, main, sub)``; ArduPilot: ``(CUSTOM_MODE_ENABLED, number, 0)``.
    The armed bit is not sent: a mode request must never be read as an arming request.
    """
    flag = float(BaseModeFlag.CUSTOM_MODE_ENABLED)
    if mode.autopilot is Autopilot.PX4:
        main, sub = px4_main_sub(mode.custom_mode)
        return flag, float(main), float(sub)
    return flag, float(mode.custom_mode), 0.0


def decode_set_mode_command(
    autopilot: Autopilot, param1: float, param2: float, param3: float
) -> Mode:
    """The mode a received ``MAV_CMD_DO_SET_MODE`` asks for (the fake autopilot's side).

    Raises
    ------
    UnknownModeError
        CUSTOM_MODE_ENABLED not set in param1, non-integral or out-of-range params, or a number
        that is not a mode of this flavour. (The autopilot answers such requests with
        MAV_RESULT_DENIED/UNSUPPORTED rather than acting on them.)
    """
    values = (param1, param2, param3)
    if any(v != v or v in (float("inf"), float("-inf")) or v != int(v) for v in values):
        raise UnknownModeError(f"DO_SET_MODE params must be integers, got {values}")
    p1, p2, p3 = (int(v) for v in values)
    if not p1 & BaseModeFlag.CUSTOM_MODE_ENABLED:
        raise UnknownModeError(f"DO_SET_MODE param1={p1} lacks CUSTOM_MODE_ENABLED")
    if autopilot is Autopilot.PX4:
        if not (0 <= p2 <= 255 and 0 <= p3 <= 255):
            raise UnknownModeError(f"PX4 main/sub out of range: {p2}/{p3}")
        custom_mode = px4_custom_mode(p2, p3)
    else:
        custom_mode = p2
    mode = mode_from_custom_mode(autopilot, custom_mode)
    if not mode.known:
        raise UnknownModeError(f"{autopilot.name} has no mode {mode.name}")
    return mode


def decode_set_mode_message(autopilot: Autopilot, base_mode: int, custom_mode: int) -> Mode:
    """The mode a received ``SET_MODE`` message (id 11) asks for.

    Raises
    ------
    UnknownModeError
        CUSTOM_MODE_ENABLED not set or an unknown number.
    """
    if not int(base_mode) & BaseModeFlag.CUSTOM_MODE_ENABLED:
        raise UnknownModeError(f"SET_MODE base_mode={int(base_mode)} lacks CUSTOM_MODE_ENABLED")
    mode = mode_from_custom_mode(autopilot, custom_mode)
    if not mode.known:
        raise UnknownModeError(f"{autopilot.name} has no mode {mode.name}")
    return mode
