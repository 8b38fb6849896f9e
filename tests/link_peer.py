"""A scripted fake autopilot for the link tests, built directly on pymavlink's own MAVLink object
(not on ``link.mavlink``), so the link is checked against an independent encoder/parser.

It is deliberately simple and fully controllable: the test decides what each command is answered
with (or that it is not answered), and sends telemetry explicitly. The realistic fake autopilot
with vehicle dynamics is E2's ``sim.autopilot``; tests against it live in
``test_link_sim_autopilot.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from link.transport import memory_pair
from link.vehicle import LinkConfig, Vehicle

PX4, ARDUPILOT = 12, 3
OFFBOARD = 6 << 16
PX4_POSCTL = 3 << 16
PX4_HOLD = (4 << 16) | (3 << 24)
AP_GUIDED, AP_LOITER, AP_STABILIZE = 4, 5, 0


class _Sink:
    """pymavlink writes each packet here; it goes straight onto the transport."""

    def __init__(self, transport) -> None:
        self.transport = transport

    def write(self, buf: bytes) -> None:
        self.transport.send(bytes(buf))


@dataclass
class Received:
    t_s: float
    msg: object


@dataclass
class ScriptedAutopilot:
    """A fake autopilot on one end of a transport.

    Attributes
    ----------
    autopilot : int
        MAV_AUTOPILOT in its heartbeat (12 PX4, 3 ArduPilot, anything else for error tests).
    custom_mode : int
        Current mode number as in the heartbeat.
    results : dict
        MAV_CMD → MAV_RESULT to answer with (default ACCEPTED); a value of None means "never
        answer" (for timeout tests).
    px4_offboard_rule : bool
        Refuse OFFBOARD (TEMPORARILY_REJECTED) unless setpoints arrived for > 1 s at ≥ 2 Hz.
    """

    transport: object
    autopilot: int = PX4
    system_id: int = 1
    component_id: int = 1
    mav_type: int = 2
    custom_mode: int = PX4_POSCTL
    armed: bool = False
    results: dict = field(default_factory=dict)
    px4_offboard_rule: bool = True
    heartbeat_interval_s: float = 1.0
    sign_key: bytes | None = None
    received: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self._sink = _Sink(self.transport)
        self.mav = mav.MAVLink(self._sink, self.system_id, self.component_id)
        self.mav.robust_parsing = True
        if self.sign_key is not None:
            self.mav.signing.secret_key = self.sign_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((1.8e9 - 1420070400) * 1e5)
        self._next_hb = -math.inf
        self._setpoint_times: list[float] = []
        self.send_heartbeats = True

    # -- helpers for tests -------------------------------------------------------------------
    def of_type(self, name: str) -> list:
        return [r.msg for r in self.received if r.msg.get_type() == name]

    def times_of(self, name: str) -> list[float]:
        return [r.t_s for r in self.received if r.msg.get_type() == name]

    def commands(self, command: int | None = None) -> list:
        cmds = self.of_type("COMMAND_LONG")
        return [c for c in cmds if command is None or c.command == command]

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_raw(self, data: bytes) -> None:
        self.transport.send(data)

    def heartbeat(self) -> None:
        base = 1 | (128 if self.armed else 0)
        self.mav.heartbeat_send(self.mav_type, self.autopilot, base, self.custom_mode, 4, 3)

    # -- the loop ----------------------------------------------------------------------------
    def poll(self, now_s: float) -> None:
        for chunk in self.transport.receive():
            msgs = self.mav.parse_buffer(chunk) or []
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    continue
                self.received.append(Received(now_s, m))
                self._react(m, now_s)
        if self.send_heartbeats and now_s >= self._next_hb:
            self.heartbeat()
            self._next_hb = now_s + self.heartbeat_interval_s

    def _react(self, m, now_s: float) -> None:
        t = m.get_type()
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_times.append(now_s)
        elif t == "COMMAND_LONG" and m.target_system == self.system_id and m.target_component in (
            0,
            self.component_id,
        ):
            self._command(m, now_s)

    def _streaming(self, now_s: float) -> bool:
        recent = [t for t in self._setpoint_times if now_s - t <= 1.5]
        if not recent or now_s - recent[-1] > 0.5:
            return False
        return now_s - recent[0] > 1.0 and len(recent) >= 3

    def _command(self, m, now_s: float) -> None:
        result = self.results.get(m.command, mav.MAV_RESULT_ACCEPTED)
        if result is None:
            return
        if m.command == mav.MAV_CMD_DO_SET_MODE and result == mav.MAV_RESULT_ACCEPTED:
            if self.autopilot == PX4:
                new = (int(m.param2) << 16) | (int(m.param3) << 24)
                if new == OFFBOARD and self.px4_offboard_rule and not self._streaming(now_s):
                    result = mav.MAV_RESULT_TEMPORARILY_REJECTED
                else:
                    self.custom_mode = new
            else:
                self.custom_mode = int(m.param2)
            if result == mav.MAV_RESULT_ACCEPTED:
                self.heartbeat()  # real autopilots publish the new mode promptly
        if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and result == mav.MAV_RESULT_ACCEPTED:
            self.armed = m.param1 == 1
        self.mav.command_ack_send(
            m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
        )

    # -- telemetry helpers -------------------------------------------------------------------
    def attitude(self, t_ms: int, roll=0.0, pitch=0.0, yaw=0.0) -> None:
        self.mav.attitude_send(t_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)

    def home(self, alt_amsl_m: float) -> None:
        self.mav.home_position_send(
            473977420, 85455940, int(alt_amsl_m * 1000), 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0
        )


DT = 0.01


class Rig:
    """A Vehicle and a scripted autopilot on an in-memory pair, stepped in lock-step."""

    def __init__(self, autopilot=PX4, config=None, attitude=True, **peer_kw):
        ours, theirs = memory_pair()
        self.vehicle = Vehicle(ours, config or LinkConfig(request_streams=False, camera=None))
        mode = peer_kw.pop("custom_mode", PX4_POSCTL if autopilot == PX4 else AP_STABILIZE)
        self.peer = ScriptedAutopilot(theirs, autopilot=autopilot, custom_mode=mode, **peer_kw)
        self.t = 0.0
        self.attitude = attitude
        self.app_command = None  # (VelocityNed, yaw rate) sent every frame when set
        self.frame_period_s = 1 / 30

    def run(self, duration_s, poll_period_s=DT):
        end = self.t + duration_s
        next_frame = self.t
        while self.t < end - 1e-9:
            self.peer.poll(self.t)
            if self.attitude and self.peer.send_heartbeats:
                self.peer.attitude(int(self.t * 1000))
            self.vehicle.poll(self.t)
            if self.app_command is not None and self.t >= next_frame:
                self.vehicle.command_velocity(*self.app_command, self.t)
                next_frame += self.frame_period_s
            self.t = round(self.t + poll_period_s, 9)
        self.peer.poll(self.t)  # deliver what the vehicle sent last
        return self

    def connect(self):
        return self.run(0.2)

    def setpoints(self, since_s=-math.inf):
        return [
            r for r in self.peer.received
            if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and r.t_s >= since_s
        ]


