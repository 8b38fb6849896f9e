"""A gimbal simulated from the application's gimbal commands, for autopilots without a gimbal.

SITL autopilots often fly without a gimbal (PX4's default ``gz_x500``, ArduPilot without a
mount configured). Then nothing reports the camera's attitude, but the follow application still
commands one; the camera/world process sees those commands (it relays the application's
traffic, see :mod:`sim.external.runner`) and moves :mod:`sim.vehicle`'s gimbal model with them,
in the autopilot's time.

:func:`gimbal_command` is the pure decoding of one message; :class:`SimulatedGimbal` keeps the
state.
"""

from __future__ import annotations

import math

from link.mavlink import Message, dialect
from link.telemetry import quaternion_to_euler
from sim.external.pose import GimbalPose, wrap_pi
from sim.vehicle import GimbalCommand, GimbalParams, GimbalState, step_gimbal

__all__ = ["SimulatedGimbal", "gimbal_command"]

_EARTH_YAW = dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
_VEHICLE_YAW = dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME
_YAW_LOCK = dialect.GIMBAL_MANAGER_FLAGS_YAW_LOCK
_RETRACT = dialect.GIMBAL_MANAGER_FLAGS_RETRACT
_NEUTRAL = dialect.GIMBAL_MANAGER_FLAGS_NEUTRAL
_STEP_S = 0.02


def _earth_frame(flags: int) -> bool:
    flags = int(flags)
    if flags & _EARTH_YAW:
        return True
    if flags & _VEHICLE_YAW:
        return False
    return bool(flags & _YAW_LOCK)  # legacy rule [devguide gimbal_v2 FAQ]


def _num(v: float) -> float:
    v = float(v)
    return v if math.isfinite(v) else math.nan


def _deg(v: float) -> float:
    v = float(v)
    return math.radians(v) if math.isfinite(v) else math.nan


def _relative_yaw(yaw: float, flags: int, vehicle_yaw_rad: float) -> float:
    if not math.isfinite(yaw):
        return math.nan
    return wrap_pi(yaw - vehicle_yaw_rad) if _earth_frame(flags) else wrap_pi(yaw)


def gimbal_command(msg: Message, system_id: int, vehicle_yaw_rad: float) -> GimbalCommand | None:
    """The gimbal command carried by ``msg``, or None if it carries none for this vehicle.

    Understood: GIMBAL_MANAGER_SET_PITCHYAW (rad, rad/s), GIMBAL_MANAGER_SET_ATTITUDE
    (quaternion + rates), and as COMMAND_LONG/COMMAND_INT MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
    (deg, deg/s, flags in param5) and MAV_CMD_DO_MOUNT_CONTROL (param1 pitch, param3 yaw, deg;
    param7 mount mode: MAVLINK_TARGETING moves, RETRACT/NEUTRAL centre, others are ignored).
    Yaw in the earth frame (flag YAW_IN_EARTH_FRAME, or YAW_LOCK by the legacy rule) is made
    relative to ``vehicle_yaw_rad``. Messages addressed to another system give None; so do
    RETRACT/NEUTRAL flags on the v2 messages (centre: pitch 0, yaw 0).
    """
    target = getattr(msg, "target_system", None)
    if target is None or int(target) not in (0, int(system_id)):
        return None
    mid = msg.get_msgId()
    if mid == dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW:
        if int(msg.flags) & (_RETRACT | _NEUTRAL):
            return GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
        return GimbalCommand(pitch_rad=_num(msg.pitch),
                             yaw_rad=_relative_yaw(_num(msg.yaw), msg.flags, vehicle_yaw_rad),
                             pitch_rate_rads=_num(msg.pitch_rate), yaw_rate_rads=_num(msg.yaw_rate))
    if mid == dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE:
        if int(msg.flags) & (_RETRACT | _NEUTRAL):
            return GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
        pitch = yaw = math.nan
        q = tuple(float(v) for v in msg.q)
        if all(math.isfinite(v) for v in q):
            try:
                _, pitch, yaw = quaternion_to_euler(q)
            except ValueError:
                pitch = yaw = math.nan
        return GimbalCommand(pitch_rad=pitch,
                             yaw_rad=_relative_yaw(yaw, msg.flags, vehicle_yaw_rad),
                             pitch_rate_rads=_num(msg.angular_velocity_y),
                             yaw_rate_rads=_num(msg.angular_velocity_z))
    if mid in (dialect.MAVLINK_MSG_ID_COMMAND_LONG, dialect.MAVLINK_MSG_ID_COMMAND_INT):
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        if mid == dialect.MAVLINK_MSG_ID_COMMAND_LONG:
            p5, p7 = msg.param5, msg.param7
        else:
            p5, p7 = float(msg.x), msg.z
        if msg.command == dialect.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            flags = int(p5) if math.isfinite(p5) else 0
            if flags & (_RETRACT | _NEUTRAL):
                return GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
            return GimbalCommand(pitch_rad=_deg(p[0]),
                                 yaw_rad=_relative_yaw(_deg(p[1]), flags, vehicle_yaw_rad),
                                 pitch_rate_rads=_deg(p[2]), yaw_rate_rads=_deg(p[3]))
        if msg.command == dialect.MAV_CMD_DO_MOUNT_CONTROL:
            mode = int(p7) if math.isfinite(p7) else -1
            if mode in (dialect.MAV_MOUNT_MODE_RETRACT, dialect.MAV_MOUNT_MODE_NEUTRAL):
                return GimbalCommand(pitch_rad=0.0, yaw_rad=0.0)
            if mode == dialect.MAV_MOUNT_MODE_MAVLINK_TARGETING:
                return GimbalCommand(pitch_rad=_deg(p[0]), yaw_rad=_deg(p[2]))
    return None


class SimulatedGimbal:
    """:mod:`sim.vehicle`'s gimbal model driven by commands, in the autopilot's time.

    Parameters
    ----------
    params : GimbalParams
        Limits and rates of the simulated head (default: a pitch-only 3-axis gimbal).
    initial_pitch_rad : float
        Pitch before the first command (the scenario's start pitch looks at the target).
    """

    def __init__(self, params: GimbalParams | None = None, initial_pitch_rad: float = 0.0) -> None:
        self.params = params if params is not None else GimbalParams()
        p = min(max(float(initial_pitch_rad), self.params.pitch_min_rad), self.params.pitch_max_rad)
        self._state: GimbalState | None = None
        self._initial_pitch_rad = p
        self._command = GimbalCommand()
        self.commands = 0

    def _start(self, t_s: float) -> GimbalState:
        if self._state is None:
            self._state = GimbalState(t_s=t_s, pitch_rad=self._initial_pitch_rad)
        return self._state

    def advance(self, t_s: float) -> GimbalPose:
        """Step the model to autopilot time ``t_s`` (never backwards) and return its angles."""
        st = self._start(t_s)
        while st.t_s < t_s - 1e-9:
            st = step_gimbal(st, self._command, self.params, min(_STEP_S, t_s - st.t_s))
        self._state = st
        return GimbalPose(st.t_s, st.pitch_rad, st.yaw_rad, "simulated")

    def command(self, cmd: GimbalCommand, t_s: float) -> None:
        """Apply ``cmd`` from autopilot time ``t_s`` on (NaN fields: that axis holds)."""
        self.advance(t_s)
        self._command = cmd
        self.commands += 1
