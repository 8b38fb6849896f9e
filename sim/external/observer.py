"""A MAVLink observer of an external autopilot (sans-I/O): its pose, gimbal and clock.

The camera/world process is not the application: it never commands the vehicle. It joins the
vehicle's system as a camera component, asks for the telemetry it needs, and reads:

* the vehicle's pose (ATTITUDE or ATTITUDE_QUATERNION; LOCAL_POSITION_NED, or
  GLOBAL_POSITION_INT converted to the home frame; HOME_POSITION) — :mod:`sim.external.pose`;
* the gimbal's attitude (GIMBAL_DEVICE_ATTITUDE_STATUS, MOUNT_ORIENTATION, MOUNT_STATUS) or,
  when the autopilot reports none, the gimbal commands the application sends (seen through
  :meth:`TelemetryObserver.observe_application`), fed to :class:`~sim.external.gimbal.SimulatedGimbal`;
* the autopilot's clock (message ``time_boot_ms``, SYSTEM_TIME, TIMESYNC) —
  :mod:`sim.external.clock`.

Identity
--------
The vehicle's system id (adopted from the first autopilot heartbeat), component
**101 = MAV_COMP_ID_CAMERA2**, HEARTBEAT type CAMERA / autopilot INVALID at 1 Hz. Why 101: this
process *is* a (simulated) camera, so a camera id is the honest one, and heartbeats of type
CAMERA are never taken for a vehicle (pymavlink, QGC, MAVSDK, our link); 100 (CAMERA) is the
follow application's own camera-tracking component on the same system, 191 the application, 154
(GIMBAL) a real gimbal device that a SITL may run, 1 the autopilot — 101 collides with none.

Rates are requested with MAV_CMD_SET_MESSAGE_INTERVAL, each resent until it is ACKed (or
refused: logged once). On PX4 and ArduPilot the rate is per link, shared with whatever else is
on it, so the rates asked for are never below the follow application's own requests
(``link.vehicle.LinkConfig.stream_rates_hz``): asking less would slow the application's
telemetry down.

Time: every sample is stored with the **autopilot's** time (s since its boot); ``now_s`` (the
caller's clock) is used only for the request timers and for the clock fit.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from link.mavlink import (
    AUTOPILOT_COMPONENT_ID,
    MAV_TYPE_CAMERA,
    MavEncoder,
    MavParser,
    Message,
    dialect,
    heartbeat,
)
from link.modes import (
    MAV_AUTOPILOT_INVALID,
    Autopilot,
    UnknownAutopilotError,
    autopilot_from_heartbeat,
)
from link.telemetry import Attitude, HeartbeatState, Telemetry, quaternion_to_euler
from sim.external.clock import BootTime, ClockFit, timesync_sample
from sim.external.gimbal import SimulatedGimbal, gimbal_command
from sim.external.pose import (
    GimbalPose,
    Origin,
    VehiclePose,
    gimbal_pose,
    origin_from_first_fix,
    origin_from_home,
    vehicle_pose,
)
from sim.vehicle import GimbalParams

__all__ = [
    "OBSERVER_COMPONENT_ID",
    "GIMBAL_MODES",
    "ObserverConfig",
    "ObserverStats",
    "TelemetryObserver",
]

_log = logging.getLogger(__name__)

#: MAV_COMP_ID_CAMERA2 (see the module notes for why).
OBSERVER_COMPONENT_ID = 101

#: How the camera's attitude is obtained (see :class:`ObserverConfig`).
GIMBAL_MODES = ("auto", "reported", "simulated", "fixed")

_NOT_VEHICLE = frozenset({dialect.MAV_TYPE_GCS, dialect.MAV_TYPE_ONBOARD_CONTROLLER,
                          dialect.MAV_TYPE_GIMBAL, dialect.MAV_TYPE_ADSB, dialect.MAV_TYPE_CAMERA})
_GIMBAL_IDS = frozenset({dialect.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
                         dialect.MAVLINK_MSG_ID_MOUNT_ORIENTATION,
                         dialect.MAVLINK_MSG_ID_MOUNT_STATUS,
                         dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS})


def _default_rates() -> tuple[tuple[int, float], ...]:
    d = dialect
    return ((d.MAVLINK_MSG_ID_ATTITUDE, 50.0), (d.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0),
            (d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0), (d.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
            (d.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 30.0),
            (d.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0))


@dataclass(frozen=True)
class ObserverConfig:
    """Parameters of the observer.

    Attributes
    ----------
    system_id : int or None
        The vehicle's system id (1..255); None = adopt the first autopilot heartbeat's.
    component_id : int
        Our component id (default 101, MAV_COMP_ID_CAMERA2; see the module notes).
    autopilot_component_id : int
        The autopilot's component id (1).
    stream_rates_hz : tuple of (message id, Hz)
        Rates requested with SET_MESSAGE_INTERVAL (autopilot time). Defaults: ATTITUDE 50,
        LOCAL_POSITION_NED 30, GLOBAL_POSITION_INT 10, HOME_POSITION 0.5,
        GIMBAL_DEVICE_ATTITUDE_STATUS 30, SYSTEM_TIME 1 — none below the application's.
    request_retry_s : float
        Resend an unanswered rate request after this long (caller's clock, 0.2..30 s).
    request_attempts : int
        Give up on a rate request after this many sends (1..20).
    heartbeat_interval_s, timesync_interval_s : float
        Our HEARTBEAT and TIMESYNC request periods (caller's clock; 0 = no TIMESYNC).
    home_wait_s : float
        After the first position, how long (autopilot s) to wait for HOME_POSITION before the
        first fix becomes the origin (0..60 s).
    position_max_age_s : float
        Largest gap (autopilot s) between the attitude and the position it is paired with.
    gimbal_mode : str
        ``"auto"`` (reported attitude while it arrives, else the simulated gimbal),
        ``"reported"`` (only the reported attitude; the initial pitch while none arrives),
        ``"simulated"`` (always simulated from the application's commands), ``"fixed"`` (a
        hard-mounted camera at ``initial_gimbal_pitch_rad``: no gimbal at all).
    gimbal_timeout_s : float
        A reported gimbal attitude older than this (autopilot s) no longer counts (auto mode).
    initial_gimbal_pitch_rad : float
        Simulated gimbal's pitch before the first command; a fixed camera's mount pitch.
    simulated_gimbal : GimbalParams
        Limits and rates of the simulated gimbal.
    history_len : int
        Telemetry samples kept per kind.
    """

    system_id: int | None = None
    component_id: int = OBSERVER_COMPONENT_ID
    autopilot_component_id: int = AUTOPILOT_COMPONENT_ID
    stream_rates_hz: tuple[tuple[int, float], ...] = _default_rates()
    request_retry_s: float = 1.0
    request_attempts: int = 5
    heartbeat_interval_s: float = 1.0
    timesync_interval_s: float = 1.0
    home_wait_s: float = 3.0
    position_max_age_s: float = 0.5
    gimbal_mode: str = "auto"
    gimbal_timeout_s: float = 1.0
    initial_gimbal_pitch_rad: float = -0.5
    simulated_gimbal: GimbalParams = GimbalParams()
    history_len: int = 400

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(f"ObserverConfig.{name} must be {expected}, got "
                              f"{getattr(self, name)!r}")

        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise bad("system_id", "None or 1..255")
        for name in ("component_id", "autopilot_component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise bad(name, "1..255")
        if not 0.2 <= self.request_retry_s <= 30.0:
            raise bad("request_retry_s", "0.2..30 s")
        if not 1 <= self.request_attempts <= 20:
            raise bad("request_attempts", "1..20")
        if not self.heartbeat_interval_s > 0 or not self.timesync_interval_s >= 0:
            raise bad("heartbeat_interval_s", "> 0 (timesync_interval_s ≥ 0)")
        if not 0.0 <= self.home_wait_s <= 60.0:
            raise bad("home_wait_s", "0..60 s")
        if not 0.01 <= self.position_max_age_s <= 5.0:
            raise bad("position_max_age_s", "0.01..5 s")
        if self.gimbal_mode not in GIMBAL_MODES:
            raise bad("gimbal_mode", f"one of {', '.join(GIMBAL_MODES)}")
        if not 0.05 <= self.gimbal_timeout_s <= 10.0:
            raise bad("gimbal_timeout_s", "0.05..10 s")
        if not (math.isfinite(self.initial_gimbal_pitch_rad)
                and abs(self.initial_gimbal_pitch_rad) <= math.pi / 2):
            raise bad("initial_gimbal_pitch_rad", "within ±π/2 rad")
        for msg_id, hz in self.stream_rates_hz:
            if msg_id not in dialect.mavlink_map or not (math.isfinite(hz) and hz > 0):
                raise ValueError(f"ObserverConfig.stream_rates_hz: bad entry ({msg_id}, {hz})")


@dataclass
class ObserverStats:
    """Counters (since creation)."""

    messages: int = 0
    from_other_systems: int = 0
    application_messages: int = 0
    gimbal_commands_seen: int = 0
    timesync_replies: int = 0
    time_went_back: int = 0


class _Request:
    __slots__ = ("msg_id", "hz", "sent", "next_s", "result")

    def __init__(self, msg_id: int, hz: float) -> None:
        self.msg_id, self.hz = msg_id, hz
        self.sent, self.next_s, self.result = 0, -math.inf, None


class TelemetryObserver:
    """Sans-I/O observer: feed it the autopilot's bytes, call :meth:`update`, send what
    :meth:`data_to_send` returns to the autopilot.

    Attributes
    ----------
    telemetry : link.telemetry.Telemetry
        Samples stamped with autopilot time (s since boot).
    clock : ClockFit
        Autopilot time vs. the caller's clock (``clock.rate`` = the measured speed-up).
    boot : BootTime
    autopilot : Autopilot or None
        The vehicle's flavour (PX4 / ArduPilot), from its heartbeat.
    origin : Origin or None
        The home frame's origin once decided (None with :attr:`origin_decided` = the local
        frame is used as it is).
    """

    def __init__(self, config: ObserverConfig | None = None) -> None:
        self.config = config if config is not None else ObserverConfig()
        cfg = self.config
        self._parser = MavParser()
        self._app_parser = MavParser()
        self._encoder: MavEncoder | None = None
        self._out: list[bytes] = []
        self.telemetry = Telemetry(cfg.history_len)
        self.boot = BootTime()
        self.clock = ClockFit()
        self.stats = ObserverStats()
        self.system_id: int | None = cfg.system_id
        self.autopilot: Autopilot | None = None
        self.origin: Origin | None = None
        self.origin_decided = False
        self._first_position_t: float | None = None
        self._first_fix = None
        self._requests = [_Request(mid, hz) for mid, hz in cfg.stream_rates_hz]
        self._home_requested = False
        self._next_heartbeat_s = -math.inf
        self._next_timesync_s = -math.inf
        self._timesync_sent: dict[int, float] = {}
        self.gimbal = SimulatedGimbal(cfg.simulated_gimbal, cfg.initial_gimbal_pitch_rad)
        self._last_heartbeat_local_s: float | None = None

    # ---------------------------------------------------------------- sans-I/O surface
    def receive(self, data: bytes, now_s: float, datagram: bool = True) -> None:
        """Bytes from the autopilot's link, arrived at ``now_s`` (caller's clock)."""
        for msg in self._parser.feed(data, datagram=datagram):
            self._handle(msg, now_s)

    def observe_application(self, data: bytes, now_s: float, datagram: bool = True) -> None:
        """Bytes the follow application sent towards the autopilot (relayed through us):
        gimbal commands for this vehicle drive the simulated gimbal."""
        for msg in self._app_parser.feed(data, datagram=datagram):
            self.stats.application_messages += 1
            if self.system_id is None:
                continue
            att = self.telemetry.attitude
            yaw = att.yaw_rad if att is not None else 0.0
            cmd = gimbal_command(msg, self.system_id, yaw)
            if cmd is None:
                continue
            self.stats.gimbal_commands_seen += 1
            t_ap = self.autopilot_time(now_s)
            if t_ap is not None:
                self.gimbal.command(cmd, t_ap)

    def update(self, now_s: float) -> None:
        """Heartbeat, rate requests (resent until ACKed), TIMESYNC — as they fall due."""
        cfg = self.config
        if now_s >= self._next_heartbeat_s:
            self._send(heartbeat(MAV_TYPE_CAMERA))
            self._next_heartbeat_s = now_s + cfg.heartbeat_interval_s
        if self.system_id is None or self.autopilot is None:
            return
        for req in self._requests:
            if req.result is not None or req.sent >= cfg.request_attempts or now_s < req.next_s:
                continue
            self._send(dialect.MAVLink_command_long_message(
                self.system_id, cfg.autopilot_component_id, dialect.MAV_CMD_SET_MESSAGE_INTERVAL,
                0, float(req.msg_id), 1e6 / req.hz, 0.0, 0.0, 0.0, 0.0, 0.0))
            req.sent += 1
            req.next_s = now_s + cfg.request_retry_s
            if req.sent == cfg.request_attempts:
                _log.warning("no answer to the rate request for message %d after %d tries",
                             req.msg_id, req.sent)
        if not self._home_requested:  # ArduPilot streams no HOME_POSITION by default
            self._send(dialect.MAVLink_command_long_message(
                self.system_id, cfg.autopilot_component_id, dialect.MAV_CMD_REQUEST_MESSAGE, 0,
                float(dialect.MAVLINK_MSG_ID_HOME_POSITION), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            self._home_requested = True
        if cfg.timesync_interval_s > 0 and now_s >= self._next_timesync_s:
            ts1 = int(round(now_s * 1e9))
            self._timesync_sent[ts1] = now_s
            if len(self._timesync_sent) > 16:
                self._timesync_sent.pop(next(iter(self._timesync_sent)))
            self._send(dialect.MAVLink_timesync_message(tc1=0, ts1=ts1))
            self._next_timesync_s = now_s + cfg.timesync_interval_s

    def data_to_send(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    # ---------------------------------------------------------------- state
    @property
    def rate_requests(self) -> dict[int, int | None]:
        """Message id → MAV_RESULT of its rate request (None: no answer yet)."""
        return {r.msg_id: r.result for r in self._requests}

    @property
    def heartbeat(self) -> HeartbeatState | None:
        return self.telemetry.heartbeat

    def link_age_s(self, now_s: float) -> float:
        """Seconds (caller's clock) since the vehicle's last heartbeat; inf if none."""
        return math.inf if self._last_heartbeat_local_s is None else now_s - self._last_heartbeat_local_s

    def autopilot_time(self, now_s: float) -> float | None:
        """The autopilot's time now: the clock fit's prediction, never behind the latest
        message time (None before any timed message)."""
        latest = self.boot.latest_s
        predicted = self.clock.autopilot_time(now_s)
        if latest is None:
            return predicted
        return latest if predicted is None else max(latest, predicted)

    def latest_pose(self) -> VehiclePose | None:
        """The home-frame pose at the latest attitude sample (None until a position and the
        origin are known)."""
        att = self.telemetry.attitude
        if att is None or not self.origin_decided:
            return None
        return vehicle_pose(att, self.telemetry.local_position, self.telemetry.global_position,
                            self.origin, self.config.position_max_age_s)

    def gimbal_at(self, t_s: float, vehicle_yaw_rad: float) -> GimbalPose:
        """The gimbal's angles at autopilot time ``t_s`` (see ``gimbal_mode``)."""
        cfg = self.config
        if cfg.gimbal_mode == "fixed":
            return GimbalPose(t_s, 0.0, 0.0, "fixed")
        reported = self.telemetry.gimbal_attitude
        fresh = reported is not None and abs(t_s - reported.t_s) <= cfg.gimbal_timeout_s
        if cfg.gimbal_mode in ("auto", "reported") and fresh:
            return gimbal_pose(reported, vehicle_yaw_rad)
        if cfg.gimbal_mode == "reported":
            return GimbalPose(t_s, cfg.initial_gimbal_pitch_rad, 0.0, "none reported")
        return self.gimbal.advance(t_s)

    # ---------------------------------------------------------------- handling
    def _send(self, msg: Message) -> None:
        sysid = self.system_id or 1
        if self._encoder is None or self._encoder.system_id != sysid:
            self._encoder = MavEncoder(sysid, self.config.component_id)
        self._out.append(self._encoder.encode(msg))

    def _handle(self, msg: Message, now_s: float) -> None:
        mid = msg.get_msgId()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mid == dialect.MAVLINK_MSG_ID_HEARTBEAT:
            self._heartbeat(msg, now_s)
            return
        if self.system_id is None or src_sys != self.system_id:
            self.stats.from_other_systems += 1
            return
        self.stats.messages += 1
        cfg = self.config
        if src_comp != cfg.autopilot_component_id:
            if mid in _GIMBAL_IDS:  # a MAVLink gimbal device: its clock is not the autopilot's
                t = self.boot.latest_s
                if t is not None:
                    self.telemetry.record_gimbal_message(msg, t)
            return
        t_ap = self._message_time(msg, now_s)
        if mid == dialect.MAVLINK_MSG_ID_COMMAND_ACK:
            self._ack(msg)
            return
        if mid == dialect.MAVLINK_MSG_ID_TIMESYNC:
            self._timesync(msg, now_s)
            return
        if mid == dialect.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            try:
                roll, pitch, yaw = quaternion_to_euler((msg.q1, msg.q2, msg.q3, msg.q4))
            except ValueError:
                return
            self.telemetry.attitudes.append(Attitude(t_ap, msg.time_boot_ms, roll, pitch, yaw,
                                                     msg.rollspeed, msg.pitchspeed, msg.yawspeed))
            return
        if mid == dialect.MAVLINK_MSG_ID_ATTITUDE:
            latest = self.telemetry.attitude
            if latest is not None and t_ap < latest.t_s:
                self.stats.time_went_back += 1
                return  # out of order: the history must stay sorted
        self.telemetry.record_autopilot_message(msg, t_ap)
        self._decide_origin(t_ap)

    def _message_time(self, msg: Message, now_s: float) -> float:
        tb = getattr(msg, "time_boot_ms", None)
        if tb is None:  # HOME_POSITION, MOUNT_STATUS...: the latest autopilot time
            return self.boot.latest_s if self.boot.latest_s is not None else 0.0
        reboots = self.boot.reboots
        t = self.boot.seconds(tb)
        if self.boot.reboots != reboots:
            _log.warning("the autopilot's time went back by more than 10 s: it rebooted; "
                         "telemetry history and the clock fit are reset")
            self.telemetry = Telemetry(self.config.history_len)
            self.clock.reset()
        self.clock.add(now_s, t)
        return t

    def _heartbeat(self, msg: Message, now_s: float) -> None:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if (src_comp != self.config.autopilot_component_id or msg.autopilot == MAV_AUTOPILOT_INVALID
                or msg.type in _NOT_VEHICLE
                or (self.system_id is not None and src_sys != self.system_id)):
            return
        if self.autopilot is None:
            try:
                self.autopilot = autopilot_from_heartbeat(msg.autopilot, msg.type)
            except (UnknownAutopilotError, ValueError) as exc:
                _log.error("not a PX4/ArduPilot multicopter: %s", exc)
                return
            if self.system_id is None:
                self.system_id = src_sys
                self._next_heartbeat_s = -math.inf
            _log.info("vehicle: system %d, %s", src_sys, self.autopilot.name)
        if msg.autopilot != self.autopilot.mav_autopilot:
            return
        t = self.boot.latest_s if self.boot.latest_s is not None else 0.0
        self.telemetry.record_heartbeat(msg, self.autopilot, t)
        self._last_heartbeat_local_s = now_s

    def _ack(self, msg: Message) -> None:
        if msg.target_component not in (0, self.config.component_id):
            return  # the application's
        if msg.command != dialect.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        # the ACK does not say which message id: resolve the oldest unanswered sent request
        for req in self._requests:
            if req.result is None and req.sent > 0:
                req.result = int(msg.result)
                if req.result != dialect.MAV_RESULT_ACCEPTED:
                    _log.info("the autopilot refused a rate for message %d (MAV_RESULT %d)",
                              req.msg_id, req.result)
                break

    def _timesync(self, msg: Message, now_s: float) -> None:
        if msg.tc1 == 0:
            return  # someone's request, not our reply
        sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is None:
            return
        local, ap = timesync_sample(msg.ts1, msg.tc1, now_s)
        self.stats.timesync_replies += 1
        self.clock.add(local, ap)

    def _decide_origin(self, t_ap: float) -> None:
        if self.origin_decided:
            return
        tel = self.telemetry
        if tel.home is not None:
            self.origin = origin_from_home(tel.home)
            self.origin_decided = True
            _log.info("home frame: HOME_POSITION %.7f, %.7f, %.1f m", self.origin.lat_deg,
                      self.origin.lon_deg, self.origin.alt_amsl_m)
            return
        fix, local = tel.global_position, tel.local_position
        if fix is None and local is None:
            return
        if self._first_position_t is None:
            self._first_position_t = t_ap
        if self._first_fix is None and fix is not None:
            self._first_fix = (fix, local)
        if t_ap - self._first_position_t < self.config.home_wait_s:
            return
        if self._first_fix is not None:
            self.origin = origin_from_first_fix(*self._first_fix)
            _log.warning("no HOME_POSITION within %.1f s: the ground under the first fix is home",
                         self.config.home_wait_s)
        else:
            _log.warning("no home and no global position: the local frame's origin is home")
        self.origin_decided = True
