"""A ground-station-like test client for the fake autopilot, written with pymavlink only.

It encodes and decodes with pymavlink's MAVLink 2 dialect directly (not the link's codec), so
the autopilot is checked against an independent implementation of the wire format.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import AutopilotConfig, FakeAutopilot, memory_pair

VELOCITY_YAW_RATE_MASK = 1479


def velocity_setpoint(vn: float, ve: float, vd: float, yaw_rate: float = 0.0, *,
                      frame: int = mav.MAV_FRAME_LOCAL_NED, mask: int = VELOCITY_YAW_RATE_MASK,
                      target: tuple[int, int] = (1, 1), **fields: float):
    values = dict(x=0.0, y=0.0, z=0.0, vx=vn, vy=ve, vz=vd, afx=0.0, afy=0.0, afz=0.0, yaw=0.0,
                  yaw_rate=yaw_rate)
    values.update(fields)
    return mav.MAVLink_set_position_target_local_ned_message(
        time_boot_ms=0, target_system=target[0], target_component=target[1],
        coordinate_frame=frame, type_mask=mask, **values)


class Gcs:
    """Drives a FakeAutopilot in lock-step over an in-memory pair and records what it says."""

    def __init__(self, personality: str = "px4", *, sysid: int = 255, compid: int = 190,
                 config: AutopilotConfig | None = None, initial_state=None) -> None:
        self.link, ap_end = memory_pair()
        self.ap = FakeAutopilot(personality, transport=ap_end, config=config, initial_state=initial_state)
        self.mav = mav.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        self.t = 0.0
        self.received: list = []
        self.ap.poll(self.t)
        self._collect()

    # ------------------------------------------------------------------ wire

    def send(self, msg, source: mav.MAVLink | None = None) -> None:
        self.link.send(msg.pack(source or self.mav))

    def send_raw(self, data: bytes) -> None:
        self.link.send(data)

    def _collect(self) -> list:
        new = []
        for chunk in self.link.receive():
            for m in self.mav.parse_buffer(chunk) or []:
                new.append(m)
        for m in new:
            m._sim_time = self.t
        self.received.extend(new)
        return new

    # ------------------------------------------------------------------ time

    def run(self, seconds: float, dt: float = 0.05,
            each: Callable[[float], None] | None = None) -> list:
        """Advance ``seconds`` in polls of ``dt``; ``each(t)`` runs before every poll."""
        new = []
        for _ in range(int(round(seconds / dt))):
            self.t = round(self.t + dt, 9)
            if each is not None:
                each(self.t)
            self.ap.poll(self.t)
            new.extend(self._collect())
        return new

    def stream(self, setpoint, seconds: float, rate_hz: float = 20.0) -> list:
        """Send ``setpoint`` at ``rate_hz`` for ``seconds``."""
        return self.run(seconds, dt=1.0 / rate_hz, each=lambda t: self.send(setpoint))

    # ------------------------------------------------------------------ helpers

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 1),
                source: mav.MAVLink | None = None) -> list:
        """Send COMMAND_LONG, run 0.1 s, return the COMMAND_ACKs that answered it."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(target[0], target[1], command, 0, *p), source)
        new = self.run(0.1)
        return [m for m in new if m.get_type() == "COMMAND_ACK" and m.command == command]

    def result(self, command: int, *params: float, **kw) -> int:
        acks = self.command(command, *params, **kw)
        assert len(acks) == 1, f"expected exactly one ACK, got {acks}"
        return acks[0].result

    def of_type(self, name: str, since: float = -1.0) -> list:
        return [m for m in self.received if m.get_type() == name and m._sim_time > since]

    def latest(self, name: str):
        found = self.of_type(name)
        assert found, f"no {name} received"
        return found[-1]

    def set_mode(self, name: str) -> int:
        from link.modes import mode_by_name, set_mode_command_params

        mode = mode_by_name(self.ap.personality.autopilot, name)
        return self.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_command_params(mode))

    def arm(self) -> int:
        return self.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def take_off(self, height_m: float) -> None:
        """Arm and climb to ``height_m`` by the personality's own rules."""
        if self.ap.personality.name == "px4":
            assert self.arm() == mav.MAV_RESULT_ACCEPTED
            amsl = self.ap.home_amsl_m + height_m
            assert self.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, amsl) == 0
        else:
            assert self.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
            assert self.arm() == mav.MAV_RESULT_ACCEPTED
            assert self.result(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height_m) == 0
        self.run(height_m / 1.0 + 4.0)
        assert abs(self.ap.vehicle.height_m - height_m) < 0.15, self.ap.vehicle.height_m

    def follow_mode(self) -> None:
        """Enter PX4 OFFBOARD (stream first) or ArduPilot GUIDED."""
        if self.ap.personality.name == "px4":
            self.stream(velocity_setpoint(0, 0, 0), 1.0)
            assert self.set_mode("OFFBOARD") == mav.MAV_RESULT_ACCEPTED
        else:
            assert self.set_mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
