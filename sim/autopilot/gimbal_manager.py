"""Gimbal manager (gimbal protocol v2) in the autopilot, for one gimbal it drives itself.

The gimbal is a non-MAVLink gimbal attached to the autopilot, so its ``gimbal_device_id`` is 1
(devguide gimbal_v2: ids 1–6 are autopilot-attached gimbals, 0 means all). Control etiquette
[mavlink-reference.md §3.3]: a client takes primary control with
``MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE`` (−2 = "me", −3 = "release if I have it", −1 =
unchanged, 0 = nobody), then streams ``GIMBAL_MANAGER_SET_PITCHYAW``; set-attitude messages from
components not in control are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from link.mavlink import dialect
from sim.vehicle import (
    GimbalCommand,
    GimbalParams,
    GimbalState,
    MulticopterState,
    camera_rotation_ned,
)

__all__ = ["GIMBAL_DEVICE_ID", "GimbalManager"]

#: The device id of the autopilot's own (non-MAVLink) gimbal.
GIMBAL_DEVICE_ID = 1

_YAW_LOCK = dialect.GIMBAL_MANAGER_FLAGS_YAW_LOCK
_YAW_IN_EARTH = dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
_YAW_IN_VEHICLE = dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
_RETRACT = dialect.GIMBAL_MANAGER_FLAGS_RETRACT
_NEUTRAL = dialect.GIMBAL_MANAGER_FLAGS_NEUTRAL


@dataclass
class _Owner:
    sysid: int = 0
    compid: int = 0

    def is_(self, sysid: int, compid: int) -> bool:
        return self.sysid == sysid and self.compid == compid and sysid != 0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class GimbalManager:
    """Who controls the gimbal and what it was last told.

    Parameters
    ----------
    params : GimbalParams
        The gimbal it manages (limits are reported in GIMBAL_MANAGER_INFORMATION).
    requires_control : bool
        Whether commands from a component that has not taken control are ignored (the
        devguide's rule). ArduPilot's mount library accepts the commands from anyone.
    """

    def __init__(self, params: GimbalParams, requires_control: bool = True) -> None:
        self.params = params
        self.requires_control = requires_control
        self.primary = _Owner()
        self.secondary = _Owner()
        self.target = GimbalCommand()
        self.ignored_commands = 0
        self._yaw_earth: float | None = None   # yaw target in the earth frame (YAW_LOCK)

    # ------------------------------------------------------------------ control

    def _device_ok(self, device_id: float) -> bool:
        return int(device_id) in (0, GIMBAL_DEVICE_ID)

    def configure(self, sysid: int, compid: int, p1: float, p2: float, p3: float, p4: float,
                  device_id: float) -> int:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE from (sysid, compid); returns a MAV_RESULT."""
        values = (p1, p2, p3, p4, device_id)
        if not all(math.isfinite(v) for v in values) or not self._device_ok(device_id):
            return dialect.MAV_RESULT_DENIED
        for owner, (s, c) in ((self.primary, (p1, p2)), (self.secondary, (p3, p4))):
            s, c = int(s), int(c)
            if s == -1 and c == -1:
                continue
            if s == -2 or c == -2:
                owner.sysid, owner.compid = sysid, compid
            elif s == -3 or c == -3:
                if owner.is_(sysid, compid):
                    owner.sysid, owner.compid = 0, 0
            elif 0 <= s <= 255 and 0 <= c <= 255:
                owner.sysid, owner.compid = s, c
            else:
                return dialect.MAV_RESULT_DENIED
        return dialect.MAV_RESULT_ACCEPTED

    def in_control(self, sysid: int, compid: int) -> bool:
        if not self.requires_control:
            return True
        return self.primary.is_(sysid, compid) or self.secondary.is_(sysid, compid)

    def set_pitchyaw(self, sysid: int, compid: int, flags: int, device_id: int, pitch_rad: float,
                     yaw_rad: float, pitch_rate_rads: float, yaw_rate_rads: float) -> bool:
        """GIMBAL_MANAGER_SET_PITCHYAW (or the command form, already in radians).

        Returns whether it was accepted. NaN fields are "not given".
        """
        if not self._device_ok(device_id) or not self.in_control(sysid, compid):
            self.ignored_commands += 1
            return False
        values = (pitch_rad, yaw_rad, pitch_rate_rads, yaw_rate_rads)
        if any(math.isinf(v) for v in values):
            self.ignored_commands += 1
            return False
        if flags & (_RETRACT | _NEUTRAL):
            self.target = GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
            self._yaw_earth = None
            return True
        earth = bool(flags & _YAW_IN_EARTH) or (bool(flags & _YAW_LOCK) and not flags & _YAW_IN_VEHICLE)
        self._yaw_earth = yaw_rad if earth and math.isfinite(yaw_rad) else None
        self.target = GimbalCommand(pitch_rad=pitch_rad, yaw_rad=math.nan if earth else yaw_rad,
                                    pitch_rate_rads=pitch_rate_rads, yaw_rate_rads=yaw_rate_rads)
        return True

    def mount_control(self, pitch_deg: float, yaw_deg: float, mount_mode: float) -> int:
        """Legacy MAV_CMD_DO_MOUNT_CONTROL: angles apply in MAVLINK_TARGETING (2); RETRACT (0)
        and NEUTRAL (1) centre the gimbal; other modes are accepted without moving it."""
        if not math.isfinite(mount_mode):
            return dialect.MAV_RESULT_DENIED
        mode = int(mount_mode)
        if mode in (dialect.MAV_MOUNT_MODE_RETRACT, dialect.MAV_MOUNT_MODE_NEUTRAL):
            self.target = GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
        elif mode == dialect.MAV_MOUNT_MODE_MAVLINK_TARGETING:
            pitch = math.radians(pitch_deg) if math.isfinite(pitch_deg) else math.nan
            yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else math.nan
            self.target = GimbalCommand(pitch_rad=pitch, yaw_rad=yaw)
        elif not 0 <= mode <= 7:
            return dialect.MAV_RESULT_DENIED
        self._yaw_earth = None
        return dialect.MAV_RESULT_ACCEPTED

    def command_for(self, vehicle: MulticopterState) -> GimbalCommand:
        """This step's gimbal command (an earth-frame yaw target follows the vehicle's turns)."""
        if self._yaw_earth is None:
            return self.target
        t = self.target
        return GimbalCommand(pitch_rad=t.pitch_rad, yaw_rad=_wrap(self._yaw_earth - vehicle.yaw_rad),
                             pitch_rate_rads=t.pitch_rate_rads, yaw_rate_rads=t.yaw_rate_rads)

    # ------------------------------------------------------------------ messages

    def _cap_flags(self) -> int:
        # The low 16 bits of GIMBAL_MANAGER_CAP_FLAGS are GIMBAL_DEVICE_CAP_FLAGS.
        caps = dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
        caps |= dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_RETRACT | dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_NEUTRAL
        if self.params.has_yaw:
            caps |= (dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS | dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
                     | dialect.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK)
        return caps

    def _yaw_limits(self) -> tuple[float, float]:
        return (self.params.yaw_min_rad, self.params.yaw_max_rad) if self.params.has_yaw else (0.0, 0.0)

    def information(self, time_boot_ms: int) -> dialect.MAVLink_gimbal_manager_information_message:
        p = self.params
        yaw_lim = self._yaw_limits()
        return dialect.MAVLink_gimbal_manager_information_message(
            time_boot_ms=time_boot_ms, cap_flags=self._cap_flags(), gimbal_device_id=GIMBAL_DEVICE_ID,
            roll_min=0.0, roll_max=0.0, pitch_min=p.pitch_min_rad, pitch_max=p.pitch_max_rad,
            yaw_min=yaw_lim[0], yaw_max=yaw_lim[1])

    def device_information(self, time_boot_ms: int) -> dialect.MAVLink_gimbal_device_information_message:
        """GIMBAL_DEVICE_INFORMATION, which the manager answers for a gimbal it drives itself
        (PX4 streams it for its non-MAVLink gimbals; MAVSDK's gimbal plugin asks for it)."""
        p = self.params
        yaw_lim = self._yaw_limits()
        return dialect.MAVLink_gimbal_device_information_message(
            time_boot_ms=time_boot_ms, vendor_name=b"kaot-follow", model_name=b"sim gimbal",
            custom_name=b"", firmware_version=0, hardware_version=0, uid=0,
            cap_flags=self._cap_flags() & 0xFFFF, custom_cap_flags=0, roll_min=0.0, roll_max=0.0,
            pitch_min=p.pitch_min_rad, pitch_max=p.pitch_max_rad, yaw_min=yaw_lim[0],
            yaw_max=yaw_lim[1], gimbal_device_id=GIMBAL_DEVICE_ID)

    def status(self, time_boot_ms: int) -> dialect.MAVLink_gimbal_manager_status_message:
        flags = _YAW_LOCK if self._yaw_earth is not None else 0
        return dialect.MAVLink_gimbal_manager_status_message(
            time_boot_ms=time_boot_ms, flags=flags | dialect.GIMBAL_MANAGER_FLAGS_ROLL_LOCK
            | dialect.GIMBAL_MANAGER_FLAGS_PITCH_LOCK, gimbal_device_id=GIMBAL_DEVICE_ID,
            primary_control_sysid=self.primary.sysid, primary_control_compid=self.primary.compid,
            secondary_control_sysid=self.secondary.sysid, secondary_control_compid=self.secondary.compid)

    def device_attitude(self, time_boot_ms: int, vehicle: MulticopterState,
                        gimbal: GimbalState) -> dialect.MAVLink_gimbal_device_attitude_status_message:
        """GIMBAL_DEVICE_ATTITUDE_STATUS: the camera's attitude, roll/pitch w.r.t. the horizon,
        yaw w.r.t. the vehicle (flag YAW_IN_VEHICLE_FRAME), as a quaternion (w, x, y, z)."""
        r = camera_rotation_ned(vehicle, gimbal, self.params)
        cy, sy = math.cos(-vehicle.yaw_rad), math.sin(-vehicle.yaw_rad)
        # Remove the vehicle's heading: yaw of the result is relative to the vehicle.
        r = [[cy * r[0][j] - sy * r[1][j] for j in range(3)],
             [sy * r[0][j] + cy * r[1][j] for j in range(3)],
             [r[2][j] for j in range(3)]]
        q = _quaternion_from_rotation(r)
        flags = (dialect.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | dialect.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                 | dialect.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
        return dialect.MAVLink_gimbal_device_attitude_status_message(
            target_system=0, target_component=0, time_boot_ms=time_boot_ms, flags=flags, q=q,
            angular_velocity_x=0.0, angular_velocity_y=gimbal.pitch_rate_rads,
            angular_velocity_z=gimbal.yaw_rate_rads, failure_flags=0,
            delta_yaw=math.nan, delta_yaw_velocity=math.nan, gimbal_device_id=GIMBAL_DEVICE_ID)


def _quaternion_from_rotation(r: list[list[float]]) -> list[float]:
    """(w, x, y, z) of a proper rotation matrix (Shepperd's method)."""
    trace = r[0][0] + r[1][1] + r[2][2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        return [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    if r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        return [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    if r[1][1] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2])
        return [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    s = 2.0 * math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1])
    return [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
