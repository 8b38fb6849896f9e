"""Telemetry cache: the vehicle's latest state with timestamps, and a short history.

Every sample carries ``t_s``, the link's clock (the ``now_s`` of the ``poll`` that received it),
and where the message has one, the autopilot's ``time_boot_ms``. The history (a ring buffer per
kind, :class:`History`) lets the application look up the state at the time a camera frame was
captured: :meth:`History.nearest` for any kind, :meth:`Telemetry.attitude_at` with linear
interpolation (yaw wrapped) for the attitude, which matters most for pixel → bearing.

Units and frames are converted here, at the edge (ARCHITECTURE.md): radians, metres, m/s, NED;
``GLOBAL_POSITION_INT``'s degE7/mm/cm·s⁻¹/cdeg become degrees/m/m·s⁻¹/rad; the legacy mount
messages' degrees and centidegrees become radians. Gimbal pitch is negative looking down.
"""

from __future__ import annotations

import bisect
import enum
import math
import operator
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from link.mavlink import Message, dialect
from link.modes import Autopilot, Mode, decode_heartbeat_mode

__all__ = [
    "Attitude",
    "GimbalAttitude",
    "GimbalManagerStatus",
    "GlobalPosition",
    "HeartbeatState",
    "HeightAboveGround",
    "History",
    "Home",
    "LandedState",
    "LandedStateSample",
    "LocalPosition",
    "StatusText",
    "Telemetry",
    "quaternion_to_euler",
]


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE [common.xml]."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class HeartbeatState:
    """The vehicle's last HEARTBEAT, decoded.

    Attributes
    ----------
    t_s : float
        Receive time (link clock, s).
    autopilot : Autopilot
    mode : Mode
        Decoded from ``custom_mode``.
    armed : bool
        ``base_mode & SAFETY_ARMED``.
    system_status : int
        MAV_STATE (3 standby, 4 active, 5 critical, 6 emergency).
    mav_type : int
        MAV_TYPE (2 quadrotor, …).
    """

    t_s: float
    autopilot: Autopilot
    mode: Mode
    armed: bool
    system_status: int
    mav_type: int


@dataclass(frozen=True)
class Attitude:
    """ATTITUDE (30): body FRD w.r.t. local NED, Euler ZYX angles (rad) and body rates (rad/s)."""

    t_s: float
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rads: float
    pitchspeed_rads: float
    yawspeed_rads: float


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED (32): position (m) and velocity (m/s) in the local NED frame."""

    t_s: float
    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT (33), in SI units.

    Attributes
    ----------
    lat_deg, lon_deg : float
        WGS84 degrees.
    alt_amsl_m : float
        Altitude above mean sea level (m).
    alt_rel_m : float
        Altitude above home (m).
    vn_mps, ve_mps, vd_mps : float
        Ground velocity NED (m/s).
    heading_rad : float or None
        Vehicle heading 0..2π (None when the autopilot reports it unknown, 65535).
    """

    t_s: float
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    heading_rad: float | None


@dataclass(frozen=True)
class HeightAboveGround:
    """Height above the ground under the vehicle (m), with where it came from.

    ``source`` is ``"ALTITUDE.bottom_clearance"``, ``"ALTITUDE.altitude_terrain"`` (PX4),
    ``"DISTANCE_SENSOR"`` (a downward range finder) or ``"RANGEFINDER"`` (ArduPilot dialect).
    Altitude above *home* is not height above ground; it is in :class:`GlobalPosition`.
    """

    t_s: float
    height_m: float
    source: str


@dataclass(frozen=True)
class LandedStateSample:
    """EXTENDED_SYS_STATE (245) landed state."""

    t_s: float
    state: LandedState


@dataclass(frozen=True)
class Home:
    """HOME_POSITION (242): geodetic (deg, m AMSL) and local NED (m) home."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True)
class GimbalAttitude:
    """The gimbal's attitude as reported by the gimbal device (or the legacy mount messages).

    Attributes
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        Euler ZYX angles; pitch negative looking down.
    yaw_in_earth_frame : bool
        True when ``yaw_rad`` is relative to north; False when relative to the vehicle heading.
    source : str
        ``"GIMBAL_DEVICE_ATTITUDE_STATUS"``, ``"MOUNT_ORIENTATION"`` or ``"MOUNT_STATUS"``.
    component_id : int
        The MAVLink component that reported it.
    """

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_in_earth_frame: bool
    source: str
    component_id: int


@dataclass(frozen=True)
class GimbalManagerStatus:
    """GIMBAL_MANAGER_STATUS (281): who controls the gimbal (0/0 = nobody)."""

    t_s: float
    component_id: int
    gimbal_device_id: int
    primary_sysid: int
    primary_compid: int
    secondary_sysid: int
    secondary_compid: int


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT (253): an autopilot message for the operator (severity: 0 emergency … 7 debug)."""

    t_s: float
    severity: int
    text: str


T = TypeVar("T")


_sample_time = operator.attrgetter("t_s")


class History(Generic[T]):
    """Ring buffer of the last ``maxlen`` samples of one kind, ordered by ``t_s``."""

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            raise ValueError(f"history length must be ≥ 1, got {maxlen}")
        self._items: deque[T] = deque(maxlen=int(maxlen))

    def append(self, sample: T) -> None:
        self._items.append(sample)

    @property
    def latest(self) -> T | None:
        return self._items[-1] if self._items else None

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(self._items)

    def bracket(self, t_s: float) -> tuple[T | None, T | None]:
        """(last sample at or before ``t_s``, first sample after it); either may be None."""
        # the binary search reads the samples' times in place: the same probes, and so the
        # same index, as a search over a list of all the times, without building that list
        # (the app asks ≈ 16 times a frame; follow.app.vehicle_snapshot: 45 → 10 µs CPU)
        items = self._items
        i = bisect.bisect_right(items, t_s, key=_sample_time)
        before = items[i - 1] if i > 0 else None
        after = items[i] if i < len(items) else None
        return before, after

    def nearest(self, t_s: float, max_gap_s: float = math.inf) -> T | None:
        """The sample closest in time to ``t_s`` (None if none within ``max_gap_s``)."""
        before, after = self.bracket(t_s)
        best = min(
            (s for s in (before, after) if s is not None),
            key=lambda s: abs(s.t_s - t_s),  # type: ignore[attr-defined]
            default=None,
        )
        if best is None or abs(best.t_s - t_s) > max_gap_s:  # type: ignore[attr-defined]
            return None
        return best


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX convention, from a unit quaternion (w, x, y, z).

    roll = atan2(2(wx + yz), 1 − 2(x² + y²)); pitch = asin(2(wy − zx));
    yaw = atan2(2(wz + xy), 1 − 2(y² + z²)).
    """
    w, x, y, z = (float(v) for v in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"not a rotation quaternion: {q}")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


_GIMBAL_DEVICE_FLAGS_YAW_LOCK = 16
_GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME = 32
_GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME = 64
_MAV_SENSOR_ROTATION_PITCH_270 = 25  # a range finder looking down


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Telemetry:
    """The vehicle's state as last reported, with a short history per kind.

    The link fills it from messages of the vehicle's system (autopilot component, and gimbal
    components for the gimbal kinds); the application reads it. Each property is the latest
    sample or None if none has arrived.

    Parameters
    ----------
    history_len : int
        Samples kept per kind (default 200: 4 s of ATTITUDE at 50 Hz).
    """

    def __init__(self, history_len: int = 200) -> None:
        self.heartbeats: History[HeartbeatState] = History(16)
        self.attitudes: History[Attitude] = History(history_len)
        self.local_positions: History[LocalPosition] = History(history_len)
        self.global_positions: History[GlobalPosition] = History(history_len)
        self.heights: History[HeightAboveGround] = History(history_len)
        self.landed_states: History[LandedStateSample] = History(16)
        self.gimbal_attitudes: History[GimbalAttitude] = History(history_len)
        self.status_texts: History[StatusText] = History(32)
        self.home: Home | None = None
        self.gimbal_manager: GimbalManagerStatus | None = None
        self.messages_used = 0

    # -- latest values ------------------------------------------------------------------------
    @property
    def heartbeat(self) -> HeartbeatState | None:
        return self.heartbeats.latest

    @property
    def autopilot(self) -> Autopilot | None:
        hb = self.heartbeats.latest
        return hb.autopilot if hb else None

    @property
    def mode(self) -> Mode | None:
        hb = self.heartbeats.latest
        return hb.mode if hb else None

    @property
    def armed(self) -> bool | None:
        hb = self.heartbeats.latest
        return hb.armed if hb else None

    @property
    def attitude(self) -> Attitude | None:
        return self.attitudes.latest

    @property
    def local_position(self) -> LocalPosition | None:
        return self.local_positions.latest

    @property
    def global_position(self) -> GlobalPosition | None:
        return self.global_positions.latest

    @property
    def height_above_ground(self) -> HeightAboveGround | None:
        return self.heights.latest

    @property
    def landed_state(self) -> LandedState | None:
        s = self.landed_states.latest
        return s.state if s else None

    @property
    def gimbal_attitude(self) -> GimbalAttitude | None:
        return self.gimbal_attitudes.latest

    def attitude_at(self, t_s: float, max_gap_s: float = 0.2) -> Attitude | None:
        """Attitude at time ``t_s`` (link clock), linearly interpolated between the two samples
        around it (yaw along the shorter arc). Outside the history, the nearest sample within
        ``max_gap_s``; None if there is none.
        """
        before, after = self.attitudes.bracket(t_s)
        if before is None or after is None:
            return self.attitudes.nearest(t_s, max_gap_s)
        span = after.t_s - before.t_s
        if span <= 0.0 or after.t_s - before.t_s > 2 * max_gap_s:
            return self.attitudes.nearest(t_s, max_gap_s)
        a = (t_s - before.t_s) / span

        def lerp(u: float, v: float) -> float:
            return u + a * (v - u)

        return Attitude(
            t_s=t_s,
            time_boot_ms=int(round(lerp(before.time_boot_ms, after.time_boot_ms))),
            roll_rad=lerp(before.roll_rad, after.roll_rad),
            pitch_rad=lerp(before.pitch_rad, after.pitch_rad),
            yaw_rad=_wrap_pi(before.yaw_rad + a * _wrap_pi(after.yaw_rad - before.yaw_rad)),
            rollspeed_rads=lerp(before.rollspeed_rads, after.rollspeed_rads),
            pitchspeed_rads=lerp(before.pitchspeed_rads, after.pitchspeed_rads),
            yawspeed_rads=lerp(before.yawspeed_rads, after.yawspeed_rads),
        )

    def age_s(self, kind: str, now_s: float) -> float:
        """Seconds since the latest sample of ``kind`` (an attribute name such as
        ``"attitude"``); infinity if none has arrived."""
        sample = getattr(self, kind)
        return math.inf if sample is None else now_s - sample.t_s

    # -- updates (called by the link) ---------------------------------------------------------
    def record_heartbeat(self, msg: Message, autopilot: Autopilot, now_s: float) -> HeartbeatState:
        mode, armed = decode_heartbeat_mode(autopilot, msg.base_mode, msg.custom_mode)
        state = HeartbeatState(now_s, autopilot, mode, armed, msg.system_status, msg.type)
        self.heartbeats.append(state)
        self.messages_used += 1
        return state

    def record_autopilot_message(self, msg: Message, now_s: float) -> bool:
        """Update from a message of the vehicle's autopilot component. True if it was used.

        Messages with non-finite or out-of-range values are not recorded (a broken sample
        must not reach the estimator).
        """
        used = self._record_autopilot(msg, now_s)
        if used:
            self.messages_used += 1
        return used

    def _record_autopilot(self, msg: Message, now_s: float) -> bool:
        mid = msg.get_msgId()
        if mid == dialect.MAVLINK_MSG_ID_ATTITUDE:
            vals = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            if not _finite(*vals):
                return False
            self.attitudes.append(Attitude(now_s, msg.time_boot_ms, *vals))
            return True
        if mid == dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if not _finite(*vals):
                return False
            self.local_positions.append(LocalPosition(now_s, msg.time_boot_ms, *vals))
            return True
        if mid == dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not (abs(msg.lat) <= 900_000_000 and abs(msg.lon) <= 1_800_000_000):
                return False
            heading = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
            self.global_positions.append(
                GlobalPosition(
                    now_s,
                    msg.time_boot_ms,
                    msg.lat * 1e-7,
                    msg.lon * 1e-7,
                    msg.alt * 1e-3,
                    msg.relative_alt * 1e-3,
                    msg.vx * 1e-2,
                    msg.vy * 1e-2,
                    msg.vz * 1e-2,
                    heading,
                )
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_ALTITUDE:
            if math.isfinite(msg.bottom_clearance) and msg.bottom_clearance >= 0.0:
                self.heights.append(
                    HeightAboveGround(now_s, msg.bottom_clearance, "ALTITUDE.bottom_clearance")
                )
                return True
            if math.isfinite(msg.altitude_terrain) and msg.altitude_terrain >= 0.0:
                self.heights.append(
                    HeightAboveGround(now_s, msg.altitude_terrain, "ALTITUDE.altitude_terrain")
                )
                return True
            return False
        if mid == dialect.MAVLINK_MSG_ID_DISTANCE_SENSOR:
            if msg.orientation != _MAV_SENSOR_ROTATION_PITCH_270:
                return False
            if not msg.min_distance <= msg.current_distance <= msg.max_distance:
                return False  # out of the sensor's range: no reading
            self.heights.append(
                HeightAboveGround(now_s, msg.current_distance * 1e-2, "DISTANCE_SENSOR")
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_RANGEFINDER:
            if not (math.isfinite(msg.distance) and msg.distance >= 0.0):
                return False
            self.heights.append(HeightAboveGround(now_s, msg.distance, "RANGEFINDER"))
            return True
        if mid == dialect.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            try:
                state = LandedState(msg.landed_state)
            except ValueError:
                return False
            self.landed_states.append(LandedStateSample(now_s, state))
            return True
        if mid == dialect.MAVLINK_MSG_ID_HOME_POSITION:
            vals = (msg.x, msg.y, msg.z)
            if not _finite(*vals) or abs(msg.latitude) > 900_000_000:
                return False
            self.home = Home(
                now_s, msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3, *vals
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_STATUSTEXT:
            text = msg.text
            if isinstance(text, bytes):
                text = text.decode("utf-8", "replace")
            self.status_texts.append(StatusText(now_s, msg.severity, str(text).rstrip("\x00")))
            return True
        return self._record_gimbal(msg, now_s)

    def record_gimbal_message(self, msg: Message, now_s: float) -> bool:
        """Update from a gimbal-related message of any component of the vehicle's system."""
        used = self._record_gimbal(msg, now_s)
        if used:
            self.messages_used += 1
        return used

    def _record_gimbal(self, msg: Message, now_s: float) -> bool:
        mid = msg.get_msgId()
        comp = msg.get_srcComponent()
        if mid == dialect.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS:
            try:
                roll, pitch, yaw = quaternion_to_euler(tuple(msg.q))
            except ValueError:
                return False
            flags = msg.flags
            if flags & _GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
                earth = True
            elif flags & _GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
                earth = False
            else:  # legacy rule [devguide gimbal_v2 FAQ]
                earth = bool(flags & _GIMBAL_DEVICE_FLAGS_YAW_LOCK)
            self.gimbal_attitudes.append(
                GimbalAttitude(
                    now_s, roll, pitch, yaw, earth, "GIMBAL_DEVICE_ATTITUDE_STATUS", comp
                )
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_MOUNT_ORIENTATION:
            vals = (msg.roll, msg.pitch, msg.yaw)
            if not _finite(*vals):
                return False
            r, p, y = (math.radians(v) for v in vals)
            self.gimbal_attitudes.append(
                GimbalAttitude(now_s, r, p, _wrap_pi(y), False, "MOUNT_ORIENTATION", comp)
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_MOUNT_STATUS:
            # ArduPilot dialect: pointing_a = pitch, pointing_b = roll, pointing_c = yaw (cdeg)
            p, r, y = (
                math.radians(v / 100.0) for v in (msg.pointing_a, msg.pointing_b, msg.pointing_c)
            )
            self.gimbal_attitudes.append(
                GimbalAttitude(now_s, r, p, _wrap_pi(y), False, "MOUNT_STATUS", comp)
            )
            return True
        if mid == dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS:
            self.gimbal_manager = GimbalManagerStatus(
                now_s,
                comp,
                msg.gimbal_device_id,
                msg.primary_control_sysid,
                msg.primary_control_compid,
                msg.secondary_control_sysid,
                msg.secondary_control_compid,
            )
            return True
        return False
