"""Gimbal control: gimbal protocol v2 with the legacy mount command as a fallback (sans-I/O).

Protocol v2 [devguide services/gimbal_v2.md; mavlink-reference.md §3]:

1. Take control once with ``MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE`` (1001): param1/param2 = −2/−2
   ("primary control: me"), param3/param4 = −1/−1 (secondary unchanged), param7 = gimbal device
   id (0 = all). Sent to the gimbal manager (the autopilot unless a GIMBAL_MANAGER_STATUS came
   from another component).
2. Stream ``GIMBAL_MANAGER_SET_PITCHYAW`` (287, no ACK): pitch/yaw in rad (pitch + up, so
   negative looks down; yaw + right, relative to the vehicle: flag YAW_IN_VEHICLE_FRAME),
   rates NaN (angle control), at most ``rate_hz``.
3. Release once with CONFIGURE −3/−3 ("release if I am in control").

Fallback: if the CONFIGURE command is UNSUPPORTED or never answered (no gimbal manager — PX4
with MNT_MODE_IN ≠ 4, ArduPilot < 4.3), commands go out as the deprecated
``MAV_CMD_DO_MOUNT_CONTROL`` (205: param1 pitch deg, param3 yaw deg, param7 mode
MAVLINK_TARGETING), which the older mount drivers understand, at ``legacy_rate_hz`` and without
waiting for their ACKs. Any other refusal (DENIED: someone else holds the gimbal) leaves the
gimbal alone and is reported in :attr:`GimbalController.error`.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable

from link.commands import CommandSender, CommandState, PendingCommand
from link.errors import CommandError
from link.mavlink import Message, dialect

__all__ = ["GimbalController", "GimbalControlState"]

_log = logging.getLogger(__name__)

_CONFIGURE = dialect.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
_MOUNT_CONTROL = dialect.MAV_CMD_DO_MOUNT_CONTROL
_YAW_IN_VEHICLE_FRAME = dialect.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME


class GimbalControlState(enum.Enum):
    """Who drives the gimbal from our side."""

    IDLE = "idle"  # not commanding
    TAKING = "taking"  # CONFIGURE sent, waiting for the ACK
    V2 = "v2"  # in primary control, streaming SET_PITCHYAW
    LEGACY = "legacy"  # no gimbal manager: DO_MOUNT_CONTROL commands
    REFUSED = "refused"  # the manager refused control (see error)


class GimbalController:
    """Takes, drives and releases the gimbal.

    Parameters
    ----------
    sender : CommandSender
        The link's command sender (for CONFIGURE, which is ACKed).
    target : callable() -> (system id, component id)
        Where the gimbal manager is.
    device_id : int
        ``gimbal_device_id`` (0 = all/primary).
    rate_hz, legacy_rate_hz : float
        Maximum SET_PITCHYAW / DO_MOUNT_CONTROL rates.
    ack_timeout_s, retries : float, int
        For the CONFIGURE command.
    """

    def __init__(
        self,
        sender: CommandSender,
        target: Callable[[], tuple[int, int]],
        device_id: int = 0,
        rate_hz: float = 20.0,
        legacy_rate_hz: float = 5.0,
        ack_timeout_s: float = 0.5,
        retries: int = 3,
    ) -> None:
        self._sender = sender
        self._target = target
        self.device_id = int(device_id)
        self._period_s = 1.0 / rate_hz
        self._legacy_period_s = 1.0 / legacy_rate_hz
        self._ack_timeout_s = ack_timeout_s
        self._retries = retries
        self.state = GimbalControlState.IDLE
        self.error: CommandError | None = None
        self._desired: tuple[float, float] | None = None
        self._desired_new = False
        self._next_send_s = -math.inf
        self._configure: PendingCommand | None = None
        self.sent = 0

    @property
    def commanding(self) -> bool:
        return self.state in (
            GimbalControlState.TAKING,
            GimbalControlState.V2,
            GimbalControlState.LEGACY,
        )

    def command(self, pitch_rad: float, yaw_rad: float, now_s: float) -> None:
        """Point the gimbal (angles in rad, yaw relative to the vehicle heading)."""
        self._desired = (pitch_rad, yaw_rad)
        self._desired_new = True
        if self.state is GimbalControlState.IDLE:
            self._take(now_s)

    def _take(self, now_s: float) -> None:
        sysid, compid = self._target()
        self.state = GimbalControlState.TAKING
        self.error = None
        self._configure = self._sender.submit(
            _CONFIGURE,
            (-2, -2, -1, -1, 0, 0, self.device_id),
            sysid,
            compid,
            now_s,
            self._ack_timeout_s,
            self._retries,
            on_done=self._on_configure,
        )

    def _on_configure(self, pc: PendingCommand) -> None:
        if self.state is not GimbalControlState.TAKING or pc is not self._configure:
            return
        self._configure = None
        if pc.ok:
            self.state = GimbalControlState.V2
            _log.info("gimbal: primary control taken (protocol v2)")
        elif pc.state is CommandState.TIMED_OUT or pc.result == dialect.MAV_RESULT_UNSUPPORTED:
            self.state = GimbalControlState.LEGACY
            _log.info("gimbal: no gimbal manager (%s); using DO_MOUNT_CONTROL", pc.state.value)
        elif pc.state is CommandState.CANCELLED:
            self.state = GimbalControlState.IDLE
        else:
            self.state = GimbalControlState.REFUSED
            self.error = pc.error
            _log.warning("gimbal: control refused: %s", pc.error)

    def release(self, now_s: float) -> None:
        """Stop commanding; give primary control back if we held it (CONFIGURE −3/−3, once)."""
        if self._configure is not None:
            self._sender.cancel(self._configure, now_s, "gimbal released")
            self._configure = None
        if self.state is GimbalControlState.V2:
            sysid, compid = self._target()
            self._sender.submit(
                _CONFIGURE,
                (-3, -3, -1, -1, 0, 0, self.device_id),
                sysid,
                compid,
                now_s,
                self._ack_timeout_s,
                self._retries,
            )
        self.state = GimbalControlState.IDLE
        self._desired = None
        self._desired_new = False

    def due(self, now_s: float) -> list[Message]:
        """The gimbal message to send now, if any (latest wanted angles, rate-limited)."""
        if self._desired is None or now_s < self._next_send_s:
            return []
        pitch, yaw = self._desired
        sysid, compid = self._target()
        if self.state is GimbalControlState.V2:
            self._next_send_s = now_s + self._period_s
            self.sent += 1
            return [
                dialect.MAVLink_gimbal_manager_set_pitchyaw_message(
                    target_system=sysid,
                    target_component=compid,
                    flags=_YAW_IN_VEHICLE_FRAME,
                    gimbal_device_id=self.device_id,
                    pitch=pitch,
                    yaw=yaw,
                    pitch_rate=math.nan,
                    yaw_rate=math.nan,
                )
            ]
        if self.state is GimbalControlState.LEGACY and self._desired_new:
            # A mount angle command is a target, not a stream: send it when it changes.
            self._desired_new = False
            self._next_send_s = now_s + self._legacy_period_s
            self.sent += 1
            return [
                dialect.MAVLink_command_long_message(
                    sysid,
                    compid,
                    _MOUNT_CONTROL,
                    0,
                    math.degrees(pitch),
                    0.0,
                    math.degrees(yaw),
                    0.0,
                    0.0,
                    0.0,
                    float(dialect.MAV_MOUNT_MODE_MAVLINK_TARGETING),
                )
            ]
        return []
