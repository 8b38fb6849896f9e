"""The fake autopilot: a MAVLink 2 endpoint that flies the simulator's multicopter.

Sans-I/O and lock-step: :meth:`FakeAutopilot.receive` takes bytes that arrived at ``now_s``,
:meth:`FakeAutopilot.step` advances the vehicle to ``now_s`` and emits the telemetry that is
due, :meth:`FakeAutopilot.take_outgoing` hands over the bytes to send. :meth:`poll` does all
three through a transport (``receive() -> list[bytes]``, ``send(bytes)``). Time is only ever
the ``now_s`` the caller passes; nothing here sleeps or reads a clock.

The rules in which PX4 and ArduPilot differ live in a :class:`~sim.autopilot.personality.
Personality`; this module is what both share: identity, telemetry streams and
SET_MESSAGE_INTERVAL, COMMAND_ACK (exactly one per command, addressed to the sender), the
parameter and mission protocols, the gimbal manager, auto-disarm, and the simulated pilot.
STATUSTEXT from other components (the companion's follow application) is received, long texts
reassembled from their chunks (MAVLink 2: one ``id``, ``chunk_seq`` from 0, the last chunk
shorter than 50 bytes), logged and kept in :attr:`FakeAutopilot.received_statustexts` — what a
ground station would show.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from link.mavlink import (
    FORCE_ARM_MAGIC,
    MAV_TYPE_QUADROTOR,
    MavEncoder,
    MavParser,
    Message,
    dialect,
    heartbeat,
)
from link.modes import (
    Mode,
    ModeRole,
    UnknownModeError,
    decode_set_mode_command,
    decode_set_mode_message,
    encode_heartbeat_mode,
    role_mode,
)
from sim.autopilot.gimbal_manager import GimbalManager
from sim.autopilot.params import ParamStore, UnknownParamError
from sim.autopilot.personality import Personality, personality_by_name
from sim.autopilot.tasks import FlightTask, Idle, Land, ReturnToLaunch, Takeoff
from sim.vehicle import (
    GimbalParams,
    GimbalState,
    MulticopterParams,
    MulticopterState,
    step,
    step_gimbal,
)

__all__ = ["AutopilotConfig", "FakeAutopilot", "ReceivedStatusText", "SimulatedPilot"]

_log = logging.getLogger(__name__)

_EARTH_RADIUS_M = 6378137.0
R = dialect

# SYS_STATUS sensor bits [common.xml MAV_SYS_STATUS_SENSOR]
_SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 2097152)   # gyro accel mag baro gps
#                                       angular-rate attitude yaw-pos AHRS
_PREARM_CHECK = 268435456


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything about the simulated vehicle that is not a personality rule."""

    #: MAVLink system id (1..255). [devguide: id assignment; PX4 MAV_SYS_ID default 1]
    system_id: int = 1
    #: MAVLink component id of the autopilot (MAV_COMP_ID_AUTOPILOT1).
    component_id: int = 1
    #: Home (take-off point) latitude/longitude (deg) and altitude above mean sea level (m).
    #: Default: PX4 SITL's default home in Zurich.
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_amsl_m: float = 488.0
    #: Physics step (s, 0.001..0.1): the vehicle is advanced in steps of at most this.
    physics_dt_s: float = 0.01
    #: Stream rates overriding the personality's defaults: message id → Hz (0 = off).
    stream_hz: Mapping[int, float] = field(default_factory=dict)
    #: The multicopter's limits (the personality lowers some to its own parameters).
    vehicle: MulticopterParams = field(default_factory=MulticopterParams)
    #: The camera gimbal; None = no gimbal (no gimbal manager either).
    gimbal: GimbalParams | None = field(default_factory=GimbalParams)
    #: A downward rangefinder reported as DISTANCE_SENSOR (range 0.2–40 m).
    rangefinder: bool = False
    #: Battery voltage reported in SYS_STATUS (V).
    battery_voltage_v: float = 16.2

    def __post_init__(self) -> None:
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ValueError(f"system/component id must be 1..255, got {self.system_id}/{self.component_id}")
        if not 0.001 <= self.physics_dt_s <= 0.1:
            raise ValueError(f"physics_dt_s must be in [0.001, 0.1] s, got {self.physics_dt_s}")
        if not (-90 <= self.home_lat_deg <= 90 and -180 <= self.home_lon_deg <= 180):
            raise ValueError(f"bad home position {self.home_lat_deg}, {self.home_lon_deg}")
        for msg_id, hz in self.stream_hz.items():
            if not (math.isfinite(hz) and hz >= 0):
                raise ValueError(f"stream rate of message {msg_id} must be >= 0 Hz, got {hz}")


class SimulatedPilot:
    """A pilot with an RC transmitter who can take over at any moment.

    ``switch_mode("POSCTL")`` flips the mode switch at the autopilot's next step; ``at_s=``
    schedules it. The switch goes through the same mode rules as a MAVLink request (an RC switch
    cannot enter OFFBOARD without a setpoint stream either). ``move_sticks()`` deflects the
    sticks: PX4 then leaves auto modes / OFFBOARD for Position mode where ``COM_RC_OVERRIDE``
    allows it (bit 0 auto modes, default on; bit 1 offboard, default off); ArduPilot changes no
    mode for sticks. :attr:`log` records (time, mode or "sticks", MAV_RESULT or None).
    """

    def __init__(self) -> None:
        self._pending: list[tuple[float, str, str]] = []
        self.log: list[tuple[float, str, int | None]] = []

    def switch_mode(self, name: str, at_s: float = -math.inf) -> None:
        self._schedule(at_s, "mode", name)

    def move_sticks(self, at_s: float = -math.inf) -> None:
        self._schedule(at_s, "sticks", "")

    def _schedule(self, at_s: float, kind: str, arg: str) -> None:
        self._pending.append((float(at_s), kind, arg))
        self._pending.sort(key=lambda p: p[0])

    def due(self, now_s: float) -> list[tuple[str, str]]:
        out = [(kind, arg) for t, kind, arg in self._pending if t <= now_s]
        self._pending = [p for p in self._pending if p[0] > now_s]
        return out


class _Stream:
    __slots__ = ("interval_s", "next_s", "default_s")

    def __init__(self, default_s: float) -> None:
        self.default_s = default_s
        self.interval_s = default_s
        self.next_s = 0.0


@dataclass(frozen=True)
class ReceivedStatusText:
    """A STATUSTEXT received from another component (reassembled when it came in chunks).

    Attributes
    ----------
    t_s : float
        Time its last chunk arrived (s, the autopilot's clock).
    system_id, component_id : int
        Its sender.
    severity : int
        MAV_SEVERITY (0 emergency … 7 debug).
    text : str
    complete : bool
        False when chunks were missing (the text has what arrived, "…" where the gap was).
    """

    t_s: float
    system_id: int
    component_id: int
    severity: int
    text: str
    complete: bool = True


#: Chunks of one long STATUSTEXT must arrive within this of each other, or the partial text
#: is given up as incomplete.
_STATUSTEXT_CHUNK_TIMEOUT_S = 2.0


class FakeAutopilot:
    """A PX4- or ArduPilot-like autopilot on a MAVLink 2 link, flying the kinematic vehicle.

    Parameters
    ----------
    personality : Personality or str
        ``"px4"``, ``"ardupilot"`` or a :class:`Personality` instance.
    transport : object, optional
        Anything with ``receive() -> list[bytes]`` and ``send(bytes)`` (used by :meth:`poll`).
    config : AutopilotConfig, optional
        Identity, home, rates, vehicle and gimbal.
    initial_state : MulticopterState, optional
        Default: on the ground at home, facing north. A state in the air starts armed and
        holding position in the personality's initial mode (for tests that begin in flight).

    Attributes worth reading in tests: ``mode``, ``armed``, ``vehicle`` (MulticopterState),
    ``gimbal_state``, ``params``, ``pilot``, ``acks_sent``, ``commands_received``,
    ``rejected_setpoints``, ``statustexts``.
    """

    def __init__(self, personality: Personality | str = "px4", transport: object | None = None,
                 config: AutopilotConfig | None = None,
                 initial_state: MulticopterState | None = None) -> None:
        self.personality = personality_by_name(personality) if isinstance(personality, str) else personality
        self.config = config if config is not None else AutopilotConfig()
        self.transport = transport
        cfg = self.config
        self.params = ParamStore(self.personality.param_specs(), self.personality.param_encoding)
        self.vehicle_params = self.personality.vehicle_params(cfg.vehicle, self)
        self.vehicle = initial_state if initial_state is not None else MulticopterState.on_ground()
        self.gimbal_params = cfg.gimbal
        self.gimbal_state = GimbalState.initial(cfg.gimbal) if cfg.gimbal is not None else None
        self.gimbal_manager = (GimbalManager(cfg.gimbal, self.personality.gimbal_requires_control)
                               if cfg.gimbal is not None else None)
        self.pilot = SimulatedPilot()
        self._parser = MavParser()
        self._encoder = MavEncoder(cfg.system_id, cfg.component_id)
        self._out: list[bytes] = []

        self.now_s: float | None = None
        self.boot_s: float | None = None
        self.armed = False
        self.mode: Mode = self.personality.mode(self.personality.initial_mode)
        self.task: FlightTask = Idle()
        self.takeoff_height_m = self.params.get("MIS_TAKEOFF_ALT") if "MIS_TAKEOFF_ALT" in self.params else 2.5
        self.last_valid_setpoint_s: float | None = None
        self.prearm_failure: str | None = None
        self.has_flown = False
        self._landed_since_s: float | None = None

        self.acks_sent = 0
        self.commands_received = 0
        self.rejected_setpoints = 0
        self.ignored_messages = 0
        self.internal_errors = 0
        self.statustexts: list[tuple[int, str]] = []
        self.received_statustexts: list[ReceivedStatusText] = []
        # (sysid, compid, id) -> (t of last chunk, severity, next chunk_seq, parts, complete)
        self._partial_texts: dict[tuple[int, int, int], tuple[float, int, int, list[str], bool]] = {}
        self.mode_log: list[tuple[float, str, str]] = []

        defaults = self.personality.default_stream_hz()
        defaults.update(cfg.stream_hz)
        self._builders: dict[int, Callable[[], Message | None]] = self._make_builders()
        self._streams: dict[int, _Stream] = {
            msg_id: _Stream(1.0 / hz if hz > 0 else 0.0)
            for msg_id, hz in defaults.items() if msg_id in self._builders
        }
        self.task = self.personality.task_for_mode(self, self.mode)
        if not self.vehicle.landed:
            self.armed = self.has_flown = True

    # ================================================================== driving

    @property
    def home_amsl_m(self) -> float:
        return self.config.home_amsl_m

    @property
    def time_boot_ms(self) -> int:
        if self.now_s is None or self.boot_s is None:
            return 0
        return int(round((self.now_s - self.boot_s) * 1000.0)) & 0xFFFFFFFF

    def _advance_clock(self, now_s: float) -> float:
        now_s = float(now_s)
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s!r}")
        if self.now_s is None:
            self.now_s = self.boot_s = now_s
            self.vehicle = _with_time(self.vehicle, now_s)
            if self.gimbal_state is not None:
                self.gimbal_state = GimbalState(t_s=now_s, pitch_rad=self.gimbal_state.pitch_rad,
                                                yaw_rad=self.gimbal_state.yaw_rad)
            for stream in self._streams.values():
                stream.next_s = now_s
        elif now_s > self.now_s:
            self.now_s = now_s
        return self.now_s

    def receive(self, data: bytes, now_s: float, datagram: bool = True) -> None:
        """Handle the bytes that arrived at ``now_s`` (any content; bad bytes are counted)."""
        self._advance_clock(now_s)
        for msg in self._parser.feed(data, datagram=datagram):
            self._dispatch(msg)

    def step(self, now_s: float) -> None:
        """Advance the simulation to ``now_s`` and queue the telemetry that is due."""
        now = self._advance_clock(now_s)
        dt_max = self.config.physics_dt_s
        while self.vehicle.t_s < now - 1e-9:
            dt = min(dt_max, now - self.vehicle.t_s)
            self._physics_step(self.vehicle.t_s + dt, dt)
        self._emit_streams(now)

    def take_outgoing(self) -> list[bytes]:
        """The packets queued since the last call, in order."""
        out, self._out = self._out, []
        return out

    def poll(self, now_s: float) -> None:
        """Receive from the transport, step to ``now_s``, send what is queued."""
        if self.transport is None:
            raise RuntimeError("FakeAutopilot.poll needs a transport; use receive/step/take_outgoing")
        datagram = bool(getattr(self.transport, "datagram", True))
        for chunk in self.transport.receive():
            self.receive(chunk, now_s, datagram=datagram)
        self.step(now_s)
        for packet in self.take_outgoing():
            self.transport.send(packet)

    @property
    def parser_stats(self):
        """Counters of the MAVLink parser (bad frames, unknown messages, signature rejections)."""
        return self._parser.stats

    def enable_signing(self, key: bytes, timestamp_10us: int) -> None:
        """Sign everything sent and reject unsigned/wrongly signed input (MAVLink 2 signing)."""
        self._parser.enable_signing(key, timestamp_10us)
        self._encoder.enable_signing(key, timestamp_10us)

    # ================================================================== state changes

    def enter_mode(self, mode: Mode, reason: str) -> None:
        """Switch mode (no checks: the personality has made them) and start its task."""
        if mode.name != self.mode.name:
            self.mode_log.append((self.now_s or 0.0, mode.name, reason))
            _log.info("mode %s -> %s (%s)", self.mode.name, mode.name, reason)
        self.mode = mode
        self.task = self.personality.task_for_mode(self, mode)
        self._send(self._heartbeat())

    def set_armed(self, armed: bool, reason: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self.statustext(R.MAV_SEVERITY_INFO, f"{'Armed' if armed else 'Disarmed'} by {reason}")
        self.has_flown = False
        self._landed_since_s = None
        if armed:
            # A fresh task from the current state (e.g. a take-off that was waiting).
            if not isinstance(self.task, Takeoff):
                self.task = self.personality.task_for_mode(self, self.mode)
        self._send(self._heartbeat())

    def statustext(self, severity: int, text: str) -> None:
        self.statustexts.append((severity, text))
        self._send(dialect.MAVLink_statustext_message(severity=severity, text=text[:50].encode("ascii", "replace"),
                                                      id=0, chunk_seq=0))

    def set_prearm_failure(self, reason: str | None) -> None:
        """Make pre-arm checks fail with ``reason`` (None: pass) — for refusal tests."""
        self.prearm_failure = reason

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter directly (as a parameter file would) and apply it."""
        self.params.set(name, value)
        self.vehicle_params = self.personality.vehicle_params(self.config.vehicle, self)

    # ================================================================== physics

    def _physics_step(self, t_new: float, dt: float) -> None:
        assert self.now_s is not None
        for kind, arg in self.pilot.due(t_new):
            if kind == "mode":
                self._pilot_switch(arg, t_new)
            else:
                self.personality.on_pilot_sticks(self)
                self.pilot.log.append((t_new, "sticks", None))
        self.personality.on_step(self, t_new)
        command = self.task.command(self.vehicle, t_new) if self.armed else Idle().command(self.vehicle, t_new)
        self.vehicle = step(self.vehicle, command, self.vehicle_params, dt)
        if self.gimbal_state is not None and self.gimbal_manager is not None and self.gimbal_params is not None:
            self.gimbal_state = step_gimbal(self.gimbal_state, self.gimbal_manager.command_for(self.vehicle),
                                            self.gimbal_params, dt)
        self._auto_disarm(t_new)

    def _auto_disarm(self, now_s: float) -> None:
        if not self.armed:
            return
        if not self.vehicle.landed:
            self.has_flown = True
            self._landed_since_s = None
            return
        if isinstance(self.task, Takeoff) and not self.task.finished \
                and self.task.height_m > self.vehicle.height_m + 0.05:
            self._landed_since_s = None            # about to climb
            return
        if self._landed_since_s is None:
            self._landed_since_s = now_s
        delay = (self.personality.land_disarm_delay_s(self) if self.has_flown
                 else self.personality.preflight_disarm_delay_s(self))
        if now_s - self._landed_since_s >= delay:
            self.set_armed(False, "auto disarm" if self.has_flown else "auto preflight disarming")

    def _pilot_switch(self, name: str, now_s: float) -> None:
        try:
            mode = self.personality.mode(name)
        except UnknownModeError as exc:
            _log.warning("simulated pilot: %s", exc)
            self.pilot.log.append((now_s, name, R.MAV_RESULT_DENIED))
            return
        result = self.personality.request_mode(self, mode, source="pilot")
        self.pilot.log.append((now_s, mode.name, result))

    # ================================================================== dispatch

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.config.system_id):
            return False
        return target_component is None or target_component in (0, self.config.component_id)

    def _dispatch(self, msg: Message) -> None:
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            self.ignored_messages += 1
            return
        try:
            handler(self, msg)
        except Exception:  # noqa: BLE001 - one bad message must not take the autopilot down
            # A bug, not bad input (bad input is refused by the handlers): counted and logged
            # so that tests see it (the fuzz test asserts it stays 0).
            self.internal_errors += 1
            _log.exception("handling %s failed", msg.get_type())

    def _on_command_long(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, params)

    def _on_command_int(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(msg, msg.command, params)

    def _on_set_mode(self, msg: Message) -> None:
        # SET_MODE (11) has no ACK; QGC and pymavlink's set_mode_apm use it.
        if msg.target_system != self.config.system_id:
            self.ignored_messages += 1
            return
        try:
            mode = decode_set_mode_message(self.personality.autopilot, msg.base_mode, msg.custom_mode)
        except UnknownModeError as exc:
            self.statustext(R.MAV_SEVERITY_WARNING, f"Unknown mode: {exc}"[:50])
            return
        self.personality.request_mode(self, mode)

    def _on_setpoint(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        assert self.now_s is not None
        self.personality.on_setpoint(self, msg, self.now_s)

    def _on_gimbal_pitchyaw(self, msg: Message) -> None:
        if self.gimbal_manager is None or not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        self.gimbal_manager.set_pitchyaw(msg.get_srcSystem(), msg.get_srcComponent(), msg.flags,
                                         msg.gimbal_device_id, msg.pitch, msg.yaw, msg.pitch_rate,
                                         msg.yaw_rate)

    def _on_gimbal_set_attitude(self, msg: Message) -> None:
        # GIMBAL_MANAGER_SET_ATTITUDE: a quaternion (w, x, y, z; NaN = rates only) whose yaw
        # is in the vehicle or the earth frame per the flags, plus angular rates.
        if self.gimbal_manager is None or not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        w, x, y, z = (float(v) for v in msg.q)
        if all(math.isfinite(v) for v in (w, x, y, z)) and abs(w * w + x * x + y * y + z * z - 1.0) < 0.05:
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        else:
            pitch = yaw = math.nan
        self.gimbal_manager.set_pitchyaw(msg.get_srcSystem(), msg.get_srcComponent(), msg.flags,
                                         msg.gimbal_device_id, pitch, yaw, msg.angular_velocity_y,
                                         msg.angular_velocity_z)

    def _on_param_request_list(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        for name in self.params.names():
            self._send(self.params.value_message(name))

    def _on_param_request_read(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        try:
            name = msg.param_id if msg.param_index < 0 else self.params.name_at(msg.param_index)
            self._send(self.params.value_message(name))
        except UnknownParamError:
            self.ignored_messages += 1             # real autopilots stay silent

    def _on_param_set(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id
        if name not in self.params:
            self.ignored_messages += 1
            return
        try:
            self.set_param(name, self.params.decode(name, msg.param_value))
        except ValueError:
            self.ignored_messages += 1
        self._send(self.params.value_message(name))   # the echo is the acknowledgement

    def _on_mission_request_list(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        self._send(dialect.MAVLink_mission_count_message(
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(), count=0,
            mission_type=msg.mission_type))

    def _on_mission_count(self, msg: Message) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        result = R.MAV_MISSION_ACCEPTED if msg.count == 0 else R.MAV_MISSION_UNSUPPORTED
        self._mission_ack(msg, result)

    def _on_mission_clear_all(self, msg: Message) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._mission_ack(msg, R.MAV_MISSION_ACCEPTED)

    def _mission_ack(self, msg: Message, result: int) -> None:
        self._send(dialect.MAVLink_mission_ack_message(
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(), type=result,
            mission_type=msg.mission_type))

    def _on_timesync(self, msg: Message) -> None:
        if msg.tc1 != 0:
            return                                  # a reply to someone else's request
        assert self.now_s is not None
        self._send(dialect.MAVLink_timesync_message(tc1=int((self.now_s - (self.boot_s or 0.0)) * 1e9),
                                                    ts1=msg.ts1))

    def _on_heartbeat(self, msg: Message) -> None:
        pass                                        # peers need no bookkeeping here

    def _on_statustext(self, msg: Message) -> None:
        now = self.now_s or 0.0
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
        text = text.split("\x00", 1)[0]
        severity = int(msg.severity)
        msg_id, seq = int(getattr(msg, "id", 0) or 0), int(getattr(msg, "chunk_seq", 0) or 0)
        for key, (t_last, sev, _n, parts, _ok) in list(self._partial_texts.items()):
            if now - t_last > _STATUSTEXT_CHUNK_TIMEOUT_S:  # its last chunk never came
                del self._partial_texts[key]
                self._show_statustext(ReceivedStatusText(t_last, key[0], key[1], sev,
                                                         "".join(parts) + "…", False))
        if msg_id == 0:
            self._show_statustext(ReceivedStatusText(now, sysid, compid, severity, text))
            return
        key = (sysid, compid, msg_id)
        _t, sev, expected, parts, complete = self._partial_texts.pop(key, (now, severity, 0, [], True))
        if seq != expected:
            complete = False
            parts.append("…")
        parts.append(text)
        if len(text) < 50:                             # a short chunk is the last one
            self._show_statustext(ReceivedStatusText(now, sysid, compid, sev, "".join(parts), complete))
        else:
            self._partial_texts[key] = (now, sev, seq + 1, parts, complete)

    def _show_statustext(self, st: ReceivedStatusText) -> None:
        self.received_statustexts.append(st)
        level = logging.WARNING if st.severity <= R.MAV_SEVERITY_WARNING else logging.INFO
        _log.log(level, "STATUSTEXT from %d/%d (severity %d): %s", st.system_id, st.component_id,
                 st.severity, st.text)

    def _on_request_data_stream(self, msg: Message) -> None:
        # Legacy rate request (no ACK). Stream ALL (0) sets every group.
        groups = self.personality.data_stream_groups()
        if not groups or not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        wanted = groups.values() if msg.req_stream_id == R.MAV_DATA_STREAM_ALL else \
            [groups.get(msg.req_stream_id, ())]
        on = msg.start_stop and msg.req_message_rate > 0
        for ids in wanted:
            for msg_id in ids:
                if msg_id in self._builders:
                    self._set_interval(msg_id, 1e6 / msg.req_message_rate if on else -1)

    _handlers: dict[int, Callable[[FakeAutopilot, Message], None]] = {
        R.MAVLINK_MSG_ID_HEARTBEAT: _on_heartbeat,
        R.MAVLINK_MSG_ID_STATUSTEXT: _on_statustext,
        R.MAVLINK_MSG_ID_COMMAND_LONG: _on_command_long,
        R.MAVLINK_MSG_ID_COMMAND_INT: _on_command_int,
        R.MAVLINK_MSG_ID_SET_MODE: _on_set_mode,
        R.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_setpoint,
        R.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW: _on_gimbal_pitchyaw,
        R.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE: _on_gimbal_set_attitude,
        R.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        R.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        R.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
        R.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _on_mission_request_list,
        R.MAVLINK_MSG_ID_MISSION_COUNT: _on_mission_count,
        R.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: _on_mission_clear_all,
        R.MAVLINK_MSG_ID_TIMESYNC: _on_timesync,
        R.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _on_request_data_stream,
    }

    # ================================================================== commands

    def _command(self, msg: Message, command: int, p: tuple[float, ...]) -> None:
        """Run one command and send exactly one COMMAND_ACK to its sender."""
        self.commands_received += 1
        followups: list[Message] = []
        try:
            result = self._run_command(command, p, msg, followups)
        except Exception:  # noqa: BLE001 - a command must be answered whatever happens
            _log.exception("command %s failed", command)
            result = R.MAV_RESULT_FAILED
            followups = []
        self.acks_sent += 1
        _log.debug("command %d %s from %d/%d -> result %d", command, p, msg.get_srcSystem(),
                   msg.get_srcComponent(), result)
        self._send(dialect.MAVLink_command_ack_message(
            command=command, result=result, progress=0, result_param2=0,
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()))
        for m in followups:
            self._send(m)

    def _run_command(self, command: int, p: tuple[float, ...], msg: Message,
                     followups: list[Message]) -> int:
        pers = self.personality
        if command == R.MAV_CMD_COMPONENT_ARM_DISARM:
            action = _lround(p[0])
            if action not in (0, 1):
                return R.MAV_RESULT_UNSUPPORTED     # PX4: "Unsupported ARM_DISARM param"
            force = _lround(p[1]) == FORCE_ARM_MAGIC
            return pers.arm(self, force) if action == 1 else pers.disarm(self, force)
        if command == R.MAV_CMD_NAV_TAKEOFF:
            return pers.takeoff(self, p[6])
        if command == R.MAV_CMD_NAV_LAND:
            return pers.request_mode(self, role_mode(pers.autopilot, ModeRole.LAND))
        if command == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return pers.request_mode(self, role_mode(pers.autopilot, ModeRole.RTL))
        if command == R.MAV_CMD_DO_SET_MODE:
            try:
                mode = decode_set_mode_command(pers.autopilot, p[0], p[1], p[2])
            except UnknownModeError as exc:
                self.statustext(R.MAV_SEVERITY_WARNING, str(exc)[:50])
                return pers.refusal
            return pers.request_mode(self, mode)
        if command == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        if command == R.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]) or int(p[0]) not in self._builders:
                return R.MAV_RESULT_DENIED
            stream = self._streams.get(int(p[0]))
            interval = -1 if stream is None or stream.interval_s <= 0 else int(round(stream.interval_s * 1e6))
            followups.append(dialect.MAVLink_message_interval_message(message_id=int(p[0]), interval_us=interval))
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_REQUEST_MESSAGE:
            built = self._one_shot(p[0])
            if built is None:
                return R.MAV_RESULT_UNSUPPORTED
            followups.append(built)
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            followups.append(self._autopilot_version())
            return R.MAV_RESULT_ACCEPTED
        if command == R.MAV_CMD_GET_HOME_POSITION:
            followups.append(self._home_position())
            return R.MAV_RESULT_ACCEPTED
        gm = self.gimbal_manager
        if gm is not None:
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            if command == R.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
                return gm.configure(*sender, p[0], p[1], p[2], p[3], p[6])
            if command == R.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                def rad(v: float) -> float:
                    return math.radians(v) if math.isfinite(v) else math.nan
                flags = int(p[4]) if math.isfinite(p[4]) else 0
                device = p[6] if math.isfinite(p[6]) else 0
                ok = gm.set_pitchyaw(*sender, flags, int(device), rad(p[0]), rad(p[1]), rad(p[2]), rad(p[3]))
                return R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED
            if command == R.MAV_CMD_DO_MOUNT_CONTROL:
                return gm.mount_control(p[0], p[2], p[6])
            if command == R.MAV_CMD_DO_MOUNT_CONFIGURE:
                return R.MAV_RESULT_ACCEPTED
        return R.MAV_RESULT_UNSUPPORTED

    def _set_interval(self, msg_id_f: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return R.MAV_RESULT_DENIED
        msg_id = int(msg_id_f)
        if msg_id not in self._builders:
            return self.personality.unknown_interval_result
        stream = self._streams.setdefault(msg_id, _Stream(0.0))
        if interval_us < 0:
            stream.interval_s = 0.0
        elif interval_us == 0:
            stream.interval_s = stream.default_s
        else:
            stream.interval_s = interval_us * 1e-6
        stream.next_s = self.now_s or 0.0
        return R.MAV_RESULT_ACCEPTED

    def stream_interval_s(self, msg_id: int) -> float:
        """Current interval of a stream (0 = off)."""
        stream = self._streams.get(msg_id)
        return 0.0 if stream is None else stream.interval_s

    def _one_shot(self, msg_id_f: float) -> Message | None:
        if not math.isfinite(msg_id_f):
            return None
        msg_id = int(msg_id_f)
        if msg_id == R.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msg_id == R.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION and self.gimbal_manager is not None:
            return self.gimbal_manager.information(self.time_boot_ms)
        if msg_id == R.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION and self.gimbal_manager is not None:
            return self.gimbal_manager.device_information(self.time_boot_ms)
        builder = self._builders.get(msg_id)
        return builder() if builder is not None else None

    # ================================================================== telemetry

    def _send(self, msg: Message) -> None:
        self._out.append(self._encoder.encode(msg))

    def _emit_streams(self, now_s: float) -> None:
        for msg_id, stream in self._streams.items():
            if stream.interval_s <= 0 or now_s < stream.next_s:
                continue
            built = self._builders[msg_id]()
            if built is not None:
                self._send(built)
            stream.next_s += stream.interval_s
            if stream.next_s <= now_s:              # far behind (a big time jump): resync
                stream.next_s = now_s + stream.interval_s

    def _make_builders(self) -> dict[int, Callable[[], Message | None]]:
        b: dict[int, Callable[[], Message | None]] = {
            R.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            R.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            R.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            R.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            R.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            R.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            R.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            R.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            R.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            R.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            R.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        if self.config.rangefinder:
            b[R.MAVLINK_MSG_ID_DISTANCE_SENSOR] = self._distance_sensor
        if self.config.gimbal is not None:
            b[R.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS] = self._gimbal_manager_status
            b[R.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS] = self._gimbal_attitude
        return b

    def _heartbeat(self) -> Message:
        base_mode, custom_mode = encode_heartbeat_mode(self.mode, self.armed)
        status = R.MAV_STATE_ACTIVE if self.armed else R.MAV_STATE_STANDBY
        return heartbeat(MAV_TYPE_QUADROTOR, self.personality.autopilot.mav_autopilot, base_mode,
                         custom_mode, status)

    def _sys_status(self) -> Message:
        health = _SENSORS | (_PREARM_CHECK if self.prearm_failure is None else 0)
        return dialect.MAVLink_sys_status_message(
            onboard_control_sensors_present=_SENSORS | _PREARM_CHECK,
            onboard_control_sensors_enabled=_SENSORS | _PREARM_CHECK,
            onboard_control_sensors_health=health, load=200,
            voltage_battery=int(self.config.battery_voltage_v * 1000), current_battery=-1,
            battery_remaining=100 if not self.armed else 90, drop_rate_comm=0, errors_comm=0,
            errors_count1=0, errors_count2=0, errors_count3=0, errors_count4=0)

    def _lat_lon_e7(self) -> tuple[int, int]:
        lat0 = self.config.home_lat_deg
        north, east = float(self.vehicle.position_ned_m[0]), float(self.vehicle.position_ned_m[1])
        lat = lat0 + math.degrees(north / _EARTH_RADIUS_M)
        lon = self.config.home_lon_deg + math.degrees(east / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def _heading_deg(self) -> float:
        return math.degrees(self.vehicle.yaw_rad) % 360.0

    def _gps_raw(self) -> Message:
        lat, lon = self._lat_lon_e7()
        v = self.vehicle.velocity_ned_mps
        speed = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100)) if speed > 0.2 else 65535
        return dialect.MAVLink_gps_raw_int_message(
            time_usec=int(self.time_boot_ms * 1000), fix_type=3, lat=lat, lon=lon,
            alt=int(round((self.home_amsl_m + self.vehicle.height_m) * 1000)), eph=80, epv=120,
            vel=int(round(speed * 100)), cog=cog % 36000 if cog != 65535 else cog, satellites_visible=12)

    def _attitude(self) -> Message:
        s = self.vehicle
        return dialect.MAVLink_attitude_message(
            time_boot_ms=self.time_boot_ms, roll=s.roll_rad, pitch=s.pitch_rad, yaw=s.yaw_rad,
            rollspeed=s.roll_rate_rads, pitchspeed=s.pitch_rate_rads, yawspeed=s.yaw_rate_rads)

    def _local_position(self) -> Message:
        p, v = self.vehicle.position_ned_m, self.vehicle.velocity_ned_mps
        return dialect.MAVLink_local_position_ned_message(
            time_boot_ms=self.time_boot_ms, x=p[0], y=p[1], z=p[2], vx=v[0], vy=v[1], vz=v[2])

    def _global_position(self) -> Message:
        lat, lon = self._lat_lon_e7()
        v = self.vehicle.velocity_ned_mps
        h = self.vehicle.height_m

        def cms(x: float) -> int:
            return int(max(-32768, min(32767, round(x * 100))))

        return dialect.MAVLink_global_position_int_message(
            time_boot_ms=self.time_boot_ms, lat=lat, lon=lon,
            alt=int(round((self.home_amsl_m + h) * 1000)), relative_alt=int(round(h * 1000)),
            vx=cms(v[0]), vy=cms(v[1]), vz=cms(v[2]), hdg=int(round(self._heading_deg() * 100)) % 36000)

    def _vfr_hud(self) -> Message:
        v = self.vehicle.velocity_ned_mps
        speed = math.hypot(v[0], v[1])
        return dialect.MAVLink_vfr_hud_message(
            airspeed=speed, groundspeed=speed, heading=int(self._heading_deg()) % 360,
            throttle=50 if self.armed and not self.vehicle.landed else 0,
            alt=self.home_amsl_m + self.vehicle.height_m, climb=-v[2])

    def _altitude(self) -> Message:
        h = self.vehicle.height_m
        amsl = self.home_amsl_m + h
        return dialect.MAVLink_altitude_message(
            time_usec=int(self.time_boot_ms * 1000), altitude_monotonic=amsl, altitude_amsl=amsl,
            altitude_local=h, altitude_relative=h, altitude_terrain=math.nan, bottom_clearance=h)

    def _distance_sensor(self) -> Message:
        s = self.vehicle
        tilt_cos = max(math.cos(s.roll_rad) * math.cos(s.pitch_rad), 0.2)
        distance_cm = min(max(s.height_m / tilt_cos * 100.0, 20.0), 4000.0)
        return dialect.MAVLink_distance_sensor_message(
            time_boot_ms=self.time_boot_ms, min_distance=20, max_distance=4000,
            current_distance=int(round(distance_cm)), type=R.MAV_DISTANCE_SENSOR_LASER, id=0,
            orientation=R.MAV_SENSOR_ROTATION_PITCH_270, covariance=255)

    def _home_position(self) -> Message:
        lat0 = int(round(self.config.home_lat_deg * 1e7))
        lon0 = int(round(self.config.home_lon_deg * 1e7))
        return dialect.MAVLink_home_position_message(
            latitude=lat0, longitude=lon0, altitude=int(round(self.home_amsl_m * 1000)), x=0.0, y=0.0,
            z=0.0, q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
            time_usec=int(self.time_boot_ms * 1000))

    def landed_state(self) -> int:
        """MAV_LANDED_STATE as EXTENDED_SYS_STATE reports it."""
        if self.vehicle.landed:
            return R.MAV_LANDED_STATE_ON_GROUND
        task = self.task
        if isinstance(task, Takeoff) and not task.finished:
            return R.MAV_LANDED_STATE_TAKEOFF
        if isinstance(task, Land) or (isinstance(task, ReturnToLaunch) and task.phase == "land"):
            return R.MAV_LANDED_STATE_LANDING
        return R.MAV_LANDED_STATE_IN_AIR

    def _extended_sys_state(self) -> Message:
        return dialect.MAVLink_extended_sys_state_message(
            vtol_state=R.MAV_VTOL_STATE_UNDEFINED, landed_state=self.landed_state())

    def _autopilot_version(self) -> Message:
        pers = self.personality
        custom = list(pers.flight_custom_version[:8].ljust(8, b"\x00"))
        return dialect.MAVLink_autopilot_version_message(
            capabilities=pers.capabilities(self.gimbal_manager is not None),
            flight_sw_version=pers.flight_sw_version, middleware_sw_version=0, os_sw_version=0,
            board_version=0, flight_custom_version=custom, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=0, uid2=[0] * 18)

    def _gimbal_manager_status(self) -> Message | None:
        return self.gimbal_manager.status(self.time_boot_ms) if self.gimbal_manager is not None else None

    def _gimbal_attitude(self) -> Message | None:
        if self.gimbal_manager is None or self.gimbal_state is None:
            return None
        return self.gimbal_manager.device_attitude(self.time_boot_ms, self.vehicle, self.gimbal_state)


def _lround(value: float) -> int | None:
    """C ``lroundf``: nearest integer, halves away from zero; None if not finite."""
    if not math.isfinite(value):
        return None
    return int(math.floor(abs(value) + 0.5)) * (1 if value >= 0 else -1)


def _with_time(state: MulticopterState, t_s: float) -> MulticopterState:
    import dataclasses

    return dataclasses.replace(state, t_s=t_s, position_ned_m=np.array(state.position_ned_m, dtype=float))
