"""One autopilot on one connection: the sans-I/O link core and the ``Vehicle`` around it.

:class:`VehicleProtocol` is the whole protocol logic with no I/O: feed it the bytes that
arrived (:meth:`~VehicleProtocol.receive_data`), let it act on the clock
(:meth:`~VehicleProtocol.update`), take the bytes it wants sent
(:meth:`~VehicleProtocol.data_to_send`). :class:`Vehicle` adds a transport and a tlog and does
those three steps in :meth:`Vehicle.poll` — the interface the follow application drives
(ARCHITECTURE.md). Time is always an argument; nothing here sleeps or reads a clock.

What the link does, with the rules it follows (``mavlink-reference.md``):

Identity
    The companion uses the vehicle's system id (learned from the first autopilot heartbeat
    unless configured), component 191, HEARTBEAT type ONBOARD_CONTROLLER / autopilot INVALID at
    1 Hz (§5.3). Until the vehicle is known only that heartbeat goes out, from the provisional
    system id 1, so that an autopilot listening on ``udpin:``/``tcpin:`` learns our address. The camera-tracking component (:mod:`link.camera`) is component 100 on the same
    connection.
Flavour
    From the vehicle's HEARTBEAT: PX4 or ArduPilot; any other autopilot raises
    :class:`~link.modes.UnknownAutopilotError` from ``poll`` (§5.3, §7.1). Heartbeats of
    components that are not autopilots (autopilot INVALID, GCS, cameras…) are not vehicles.
Commands
    COMMAND_LONG with ACK matching, retries and typed refusals (:mod:`link.commands`); arming
    never forces (param2 is always 0, never 21196); PX4's takeoff altitude is AMSL, ArduPilot's
    is relative to home (§1.5, §2.5).
Setpoints
    SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, type_mask 1479 (velocity + yaw rate), at a
    fixed rate (default 20 Hz) from ``update``, whatever the application's frame rate; zero
    velocity and zero yaw rate when the application's last command is older than
    ``command_stale_s``. PX4: stream for ``px4_prestream_s`` (> 1 s) *before* requesting OFFBOARD
    (§1.1). ArduPilot: request GUIDED at once.
Pilot override
    While commanding, a mode change that the application did not ask for (the pilot's switch, a
    ground station, a failsafe), or a disarm, puts the link in :attr:`FollowState.RELEASED`:
    setpoints and gimbal commands stop at once, pending follow-mode commands are cancelled,
    gimbal control is handed back, and the link never requests the follow mode again by itself
    (§1.9, §9.4). Losing the vehicle (no message at all from its autopilot for
    ``link_timeout_s``; any valid message is proof of life) or its ATTITUDE stream releases the
    same way. Heartbeats are taken in the order they were *sent* (MAVLink sequence number): a
    delayed or reordered one older than the newest is ignored, never read as a mode change.
Telemetry
    :class:`~link.telemetry.Telemetry`, filled only from the vehicle's own system; messages from
    other systems are ignored (except commands addressed to our camera).
Signing
    With a :class:`SigningConfig`, every packet is signed and unsigned or wrongly signed
    packets are rejected and counted (:attr:`VehicleProtocol.stats`).
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from link.camera import CameraComponent, CameraConfig
from link.commands import CommandSender, PendingCommand
from link.errors import BadSetpointError, LinkConfigError, NotConnectedError, NotReadyError
from link.gimbal import GimbalController, GimbalControlState
from link.mavlink import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MavEncoder,
    MavParser,
    Message,
    ParserStats,
    dialect,
    heartbeat,
    load_signing_key,
    signing_timestamp,
    velocity_yaw_rate_setpoint,
)
from link.modes import (
    MAV_AUTOPILOT_INVALID,
    Autopilot,
    Mode,
    ModeRole,
    autopilot_from_heartbeat,
    mode_by_name,
    role_mode,
    set_mode_command_params,
)
from link.telemetry import Telemetry
from link.tlog import DIRECTION_RECEIVED, DIRECTION_SENT, TlogWriter
from link.transport import Transport, open_transport

__all__ = [
    "STATUSTEXT_CHUNK_BYTES",
    "FollowState",
    "LinkConfig",
    "LinkStats",
    "ReleaseReason",
    "SigningConfig",
    "StatusSeverity",
    "Vehicle",
    "VehicleProtocol",
    "VelocityNed",
    "statustext_chunks",
]

_log = logging.getLogger(__name__)

# HEARTBEAT types that are never a vehicle [pymavlink probably_vehicle_heartbeat; QGC]
_NOT_VEHICLE_TYPES = frozenset(
    {
        dialect.MAV_TYPE_GCS,
        dialect.MAV_TYPE_ONBOARD_CONTROLLER,
        dialect.MAV_TYPE_GIMBAL,
        dialect.MAV_TYPE_ADSB,
        dialect.MAV_TYPE_CAMERA,
    }
)

_GIMBAL_MESSAGES = frozenset(
    {
        dialect.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
        dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS,
        dialect.MAVLINK_MSG_ID_MOUNT_ORIENTATION,
        dialect.MAVLINK_MSG_ID_MOUNT_STATUS,
    }
)

_PROVISIONAL_SYSTEM_ID = 1

_COMMANDS = frozenset({dialect.MAVLINK_MSG_ID_COMMAND_LONG, dialect.MAVLINK_MSG_ID_COMMAND_INT})

#: Bytes of text in one STATUSTEXT (``char text[50]``, no terminator when full) [common.xml].
STATUSTEXT_CHUNK_BYTES = 50
#: A long text is at most this many chunks (``chunk_seq`` is a uint8 that counts from 0).
_STATUSTEXT_MAX_CHUNKS = 256
#: STATUSTEXT chunks sent per second at most (common.xml: "buffered … sent only at a limited
#: rate (e.g. 10 Hz)"); more wait in a queue of at most ``_STATUSTEXT_QUEUE`` chunks, and the
#: oldest whole messages are dropped (and counted) when it overflows.
_STATUSTEXT_RATE_HZ = 10.0
_STATUSTEXT_QUEUE = 64


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class VelocityNed:
    """A velocity in the local NED frame (m/s). Non-finite components raise BadSetpointError."""

    north_mps: float
    east_mps: float
    down_mps: float

    def __post_init__(self) -> None:
        values = (self.north_mps, self.east_mps, self.down_mps)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise BadSetpointError(f"velocity components must be finite numbers, got {values}")

    @classmethod
    def zero(cls) -> VelocityNed:
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing.

    Attributes
    ----------
    key : bytes
        The 32-byte secret (never printed: ``repr`` hides it).
    unix_time_s : float
        Wall-clock time (Unix s) at link start: the signing timestamp starts there and advances
        with the link clock. The CLI passes ``time.time()``; tests pass a constant.
    link_id : int
        Our signing link id (0..255).
    """

    key: bytes = field(repr=False)
    unix_time_s: float
    link_id: int = 0

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be 0..255, got {self.link_id}")

    @classmethod
    def from_file(cls, path: str | Path, unix_time_s: float, link_id: int = 0) -> SigningConfig:
        """Key from a file (raw 32 bytes, 64 hex digits, or a passphrase; see
        :func:`link.mavlink.load_signing_key`)."""
        return cls(load_signing_key(path), unix_time_s, link_id)


def _default_stream_rates() -> tuple[tuple[int, float], ...]:
    return (
        (dialect.MAVLINK_MSG_ID_ATTITUDE, 50.0),
        (dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0),
        (dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
        (dialect.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
        (dialect.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
        (dialect.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 20.0),
    )


@dataclass(frozen=True)
class LinkConfig:
    """Parameters of the link. All times in seconds of the injected clock.

    Attributes
    ----------
    system_id : int or None
        The vehicle's system id (1..255). None: adopt the first autopilot heartbeat's.
    component_id : int
        Our component id; 191 = MAV_COMP_ID_ONBOARD_COMPUTER [devguide id assignment].
    autopilot_component_id : int
        The autopilot's component id (1).
    setpoint_rate_hz : float
        Setpoint stream rate, 2..100 Hz. 20 Hz = MAVSDK's offboard rate; PX4 needs ≥ 2 Hz.
    command_stale_s : float
        An application command older than this is replaced by zero velocity and zero yaw rate
        (0.05..2 s; 0.5 s ≈ 15 frames at 30 fps).
    setpoint_on_command : bool
        Send a new application command at the next poll instead of at the stream's next slot
        (the stream re-phases to the command; gaps stay ≤ one period). Cuts up to one period
        (50 ms at 20 Hz) from the frame → setpoint latency; the rate then follows the commands,
        capped at twice ``setpoint_rate_hz`` (mind a slow telemetry radio). Default False:
        the fixed 20 Hz cadence.
    px4_prestream_s : float
        Setpoint streaming before OFFBOARD is requested on PX4; PX4 wants > 1 s (§1.1).
    mode_confirm_timeout_s : float
        After an accepted mode command, how long the heartbeat may take to show the mode.
    ack_timeout_s : float
        COMMAND_ACK wait per attempt (MAVSDK: 0.5 s).
    command_retries : int
        Resends after the first attempt (MAVSDK: 3).
    heartbeat_interval_s : float
        Our HEARTBEAT period (1 s).
    link_timeout_s : float
        No message at all from the vehicle's autopilot component for this long = link lost.
        The 3 s of MAVSDK's heartbeat timeout (``mavlink-reference.md`` §5.3), but any valid
        message from the autopilot (ATTITUDE, positions, ACKs as well as HEARTBEAT) proves the
        link alive: with heartbeats alone, three 1 Hz heartbeats lost in a row (at 20 % loss
        about once in two minutes) released a link that was working.
    sequence_window_s : float
        MAVLink sequence numbers (8 bit, per sender) of autopilot messages that arrive within
        this of each other are unwrapped into one count, so that a HEARTBEAT older than the
        newest one seen (delayed or reordered on the way) is recognised and not acted on.
        Assumes fewer than 128 messages sent per window (0.25 s: < 512 msg/s); after a longer
        silence the count restarts and the next heartbeat is taken as new. 0.01..1 s.
    telemetry_timeout_s : float
        While commanding, no ATTITUDE for this long (once it has been streaming) = stale state:
        stop commanding (§9.3: 0.5–1 s).
    max_horizontal_speed_mps, max_vertical_speed_mps, max_yaw_rate_rads : float
        Last-line caps on what is sent (the application saturates first, §9.1): horizontal
        speed is scaled down keeping its direction, vertical and yaw rate are clipped.
    gimbal_rate_hz, legacy_mount_rate_hz : float
        Maximum GIMBAL_MANAGER_SET_PITCHYAW / DO_MOUNT_CONTROL rates.
    gimbal_device_id : int
        Gimbal device id in gimbal commands (0 = all/primary).
    history_len : int
        Telemetry samples kept per kind.
    request_streams : bool
        Ask for ``stream_rates_hz`` with SET_MESSAGE_INTERVAL once the vehicle is known.
    stream_rates_hz : tuple of (message id, Hz)
        Telemetry rates to request.
    camera : CameraConfig or None
        The camera-tracking component; None disables it.
    signing : SigningConfig or None
        MAVLink 2 signing; None = unsigned.
    """

    system_id: int | None = None
    component_id: int = COMPANION_COMPONENT_ID
    autopilot_component_id: int = AUTOPILOT_COMPONENT_ID
    setpoint_rate_hz: float = 20.0
    command_stale_s: float = 0.5
    setpoint_on_command: bool = False
    px4_prestream_s: float = 1.2
    mode_confirm_timeout_s: float = 3.0
    ack_timeout_s: float = 0.5
    command_retries: int = 3
    heartbeat_interval_s: float = 1.0
    link_timeout_s: float = 3.0
    sequence_window_s: float = 0.25
    telemetry_timeout_s: float = 1.0
    max_horizontal_speed_mps: float = 10.0
    max_vertical_speed_mps: float = 3.0
    max_yaw_rate_rads: float = math.radians(120.0)
    gimbal_rate_hz: float = 20.0
    legacy_mount_rate_hz: float = 5.0
    gimbal_device_id: int = 0
    history_len: int = 200
    request_streams: bool = True
    stream_rates_hz: tuple[tuple[int, float], ...] = field(default_factory=_default_stream_rates)
    camera: CameraConfig | None = field(default_factory=CameraConfig)
    signing: SigningConfig | None = None

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, expected: str) -> None:
            if not ok:
                raise LinkConfigError(
                    f"LinkConfig.{name} must be {expected}, got {getattr(self, name)!r}"
                )

        def integer(name: str, lo: int, hi: int, optional: bool = False) -> None:
            v = getattr(self, name)
            ok = (optional and v is None) or (_is_int(v) and lo <= v <= hi)
            check(name, ok, ("None or " if optional else "") + f"an integer {lo}..{hi}")

        def number(name: str, ok_range: Callable[[float], bool], expected: str) -> None:
            v = getattr(self, name)
            check(name, _is_number(v) and math.isfinite(v) and ok_range(v), expected)

        integer("system_id", 1, 255, optional=True)
        integer("component_id", 1, 255)
        integer("autopilot_component_id", 1, 255)
        number("setpoint_rate_hz", lambda v: 2.0 <= v <= 100.0, "a number 2..100 Hz")
        number("command_stale_s", lambda v: 0.05 <= v <= 2.0, "a number 0.05..2 s")
        number("px4_prestream_s", lambda v: 1.0 < v <= 10.0, "a number > 1 s and ≤ 10 s")
        for name in (
            "mode_confirm_timeout_s",
            "ack_timeout_s",
            "heartbeat_interval_s",
            "link_timeout_s",
            "telemetry_timeout_s",
            "max_horizontal_speed_mps",
            "max_vertical_speed_mps",
            "max_yaw_rate_rads",
            "gimbal_rate_hz",
            "legacy_mount_rate_hz",
        ):
            number(name, lambda v: v > 0, "a finite number > 0")
        number("sequence_window_s", lambda v: 0.01 <= v <= 1.0, "a number 0.01..1 s")
        integer("command_retries", 0, 10)
        integer("history_len", 2, 1_000_000)
        integer("gimbal_device_id", 0, 255)
        check("request_streams", isinstance(self.request_streams, bool), "true or false")
        check("setpoint_on_command", isinstance(self.setpoint_on_command, bool), "true or false")
        rates = self.stream_rates_hz
        check("stream_rates_hz", isinstance(rates, tuple), "a tuple of (message id, Hz) pairs")
        for entry in rates:
            ok = isinstance(entry, tuple) and len(entry) == 2
            msg_id, rate = entry if ok else (None, None)
            if not (
                ok
                and _is_int(msg_id)
                and msg_id in dialect.mavlink_map
                and _is_number(rate)
                and math.isfinite(rate)
                and 0 <= rate <= 1000
            ):
                raise LinkConfigError(
                    f"LinkConfig.stream_rates_hz: bad entry {entry!r} (want (message id in the "
                    "dialect, 0..1000 Hz))"
                )
        check(
            "camera",
            self.camera is None or isinstance(self.camera, CameraConfig),
            "a CameraConfig or None",
        )
        check(
            "signing",
            self.signing is None or isinstance(self.signing, SigningConfig),
            "a SigningConfig or None",
        )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> LinkConfig:
        """Build from a TOML table (``[link]``).

        ``camera`` is a table of :class:`~link.camera.CameraConfig` settings, or ``false`` for
        no camera component; ``stream_rates_hz`` a list of ``[message id, Hz]`` pairs.
        ``signing`` cannot come from a table (it needs the key and the wall-clock time): build a
        :class:`SigningConfig` (e.g. :meth:`SigningConfig.from_file`) and pass it in code.

        Raises
        ------
        LinkConfigError
            (a ``ValueError``) An unknown key, a wrongly typed value or one outside its range;
            the message names the key.
        """
        if not isinstance(values, Mapping):
            raise LinkConfigError(f"link settings must be a table, got {values!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in set(values) - known)
        if unknown:
            raise LinkConfigError(
                f"unknown link setting(s): {', '.join(unknown)}; known: {sorted(known)}"
            )
        kwargs = dict(values)
        if "camera" in kwargs:
            camera = kwargs["camera"]
            if camera is False or camera is None:
                kwargs["camera"] = None
            elif not isinstance(camera, CameraConfig):
                kwargs["camera"] = CameraConfig.from_mapping(camera)
        if "signing" in kwargs and not (
            kwargs["signing"] is None or isinstance(kwargs["signing"], SigningConfig)
        ):
            raise LinkConfigError(
                "signing cannot be given as a settings table (it needs the 32-byte key and the "
                "wall-clock time); pass SigningConfig.from_file(KEY_FILE, time.time()) in code, "
                f"got {kwargs['signing']!r:.40}"
            )
        if "stream_rates_hz" in kwargs:
            rates = kwargs["stream_rates_hz"]
            if isinstance(rates, (list, tuple)) and all(
                isinstance(e, (list, tuple)) for e in rates
            ):
                kwargs["stream_rates_hz"] = tuple(tuple(e) for e in rates)
            else:
                raise LinkConfigError(
                    f"stream_rates_hz must be a list of [message id, Hz] pairs, got {rates!r}"
                )
        return cls(**kwargs)


class StatusSeverity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT (RFC 5424 levels; lower is more severe) [common.xml]."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def statustext_chunks(text: str) -> list[bytes]:
    """Split ``text`` into STATUSTEXT payloads of at most 50 bytes each.

    MAVLink ``char`` fields are ASCII (pymavlink, MAVProxy and others decode them so): a
    character outside ASCII becomes ``?``. A text that fills its last chunk exactly gets an
    empty final chunk, because a receiver takes a chunk with a NUL in it (a short one) as the
    last [common.xml chunk_seq]. A text of at most 50 bytes is one chunk (sent with ``id`` 0:
    nothing to reassemble).
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_CHUNK_BYTES:
        return [data]
    n = STATUSTEXT_CHUNK_BYTES
    chunks = [data[i:i + n] for i in range(0, len(data), n)]
    if len(chunks[-1]) == n:
        chunks.append(b"")
    return chunks


class FollowState(enum.Enum):
    """Whether the link is commanding the vehicle."""

    IDLE = "idle"  # not commanding (never engaged, or the application released)
    PRE_STREAM = "pre_stream"  # streaming setpoints before the mode request (PX4 rule)
    ENGAGING = "engaging"  # follow mode requested, waiting for the heartbeat to show it
    FOLLOWING = "following"  # in the follow mode, streaming
    RELEASED = "released"  # control was taken away (pilot, failsafe, link loss); not commanding


class ReleaseReason(enum.Enum):
    """Why the link is not (or no longer) commanding."""

    NONE = "none"
    APP = "app"  # the application called release()
    PILOT_OVERRIDE = "pilot_override"  # a mode change the application did not ask for
    DISARMED = "disarmed"  # the vehicle disarmed while we commanded it
    LINK_LOST = "link_lost"  # no heartbeat / no attitude from the vehicle
    ENGAGE_FAILED = "engage_failed"  # the follow-mode request was refused or not confirmed


_COMMANDING = (FollowState.PRE_STREAM, FollowState.ENGAGING, FollowState.FOLLOWING)


@dataclass
class LinkStats:
    """Counters of the link (since creation).

    Attributes
    ----------
    parser : ParserStats
        Bytes/frames rejected by the parser, signature rejections (per message id).
    packets_sent, setpoints_sent : int
    ignored_other_system : int
        Messages from systems other than the vehicle's (not commands to us).
    ignored_heartbeats : int
        Heartbeats that are not the vehicle's (ground stations, cameras, other autopilots).
    commands_to_companion : int
        Commands addressed to our component (all answered UNSUPPORTED).
    stale_heartbeats : int
        Vehicle heartbeats that arrived after a newer one (by sequence number: delayed,
        reordered or duplicated on the way); ignored for mode and arming decisions.
    statustexts_sent, statustexts_dropped : int
        STATUSTEXT messages (not chunks) sent, and dropped because the send queue was full.
    """

    parser: ParserStats
    packets_sent: int = 0
    setpoints_sent: int = 0
    ignored_other_system: int = 0
    ignored_heartbeats: int = 0
    commands_to_companion: int = 0
    stale_heartbeats: int = 0
    statustexts_sent: int = 0
    statustexts_dropped: int = 0

    @property
    def signature_rejected(self) -> int:
        return self.parser.signature_rejected


class _SequenceTracker:
    """Unwrapped MAVLink sequence numbers of one sender, to tell a late heartbeat from a new one.

    The 8-bit ``seq`` counts every message a component sends (one counter for all message
    types), modulo 256 [devguide serialization.md]. Between two messages that arrive less
    than ``window_s`` apart the step is taken as the signed difference in −128..127, so a
    message with a negative step is older than the newest one seen. After a silence longer
    than ``window_s`` (more than 128 messages may have gone by unseen, or the sender rebooted)
    the count restarts.
    """

    def __init__(self, window_s: float) -> None:
        self._window_s = window_s
        self._newest: int | None = None  # unwrapped position of the newest message seen
        self._last_rx_s = -math.inf
        self._last_heartbeat: int | None = None

    def observe(self, seq: int, now_s: float) -> int:
        """Record a message's ``seq`` arriving at ``now_s``; its unwrapped position."""
        if self._newest is None or now_s - self._last_rx_s > self._window_s:
            self._newest = int(seq)
            self._last_heartbeat = None
            position = self._newest
        else:
            step = (int(seq) - self._newest + 128) % 256 - 128
            position = self._newest + step
            self._newest = max(self._newest, position)
        self._last_rx_s = now_s
        return position

    def heartbeat_is_new(self, seq: int, now_s: float) -> bool:
        """Observe a heartbeat; False when it is not newer than the last heartbeat taken."""
        position = self.observe(seq, now_s)
        if self._last_heartbeat is not None and position <= self._last_heartbeat:
            return False
        self._last_heartbeat = position
        return True


class VehicleProtocol:
    """The sans-I/O link to one vehicle (see the module notes for the rules it follows).

    Parameters
    ----------
    config : LinkConfig
    """

    def __init__(self, config: LinkConfig | None = None) -> None:
        self.config = config if config is not None else LinkConfig()
        cfg = self.config
        self._parser = MavParser()
        self.stats = LinkStats(parser=self._parser.stats)
        self.telemetry = Telemetry(cfg.history_len)
        self._system_id: int | None = cfg.system_id
        self.autopilot: Autopilot | None = None
        self._encoder: MavEncoder | None = None
        self._camera_encoder: MavEncoder | None = None
        self._outgoing: list[bytes] = []
        self._packet_observer: Callable[[float, bytes, int], None] | None = None
        self._now_s = -math.inf
        self._t0_s: float | None = None
        self._sender = CommandSender(lambda: self._system_id or 0, cfg.component_id)
        self.gimbal = GimbalController(
            self._sender,
            self._gimbal_manager,
            cfg.gimbal_device_id,
            cfg.gimbal_rate_hz,
            cfg.legacy_mount_rate_hz,
            cfg.ack_timeout_s,
            cfg.command_retries,
        )
        self.camera: CameraComponent | None = (
            CameraComponent(cfg.camera, self._boot_ms) if cfg.camera is not None else None
        )
        if cfg.signing is not None:
            self._parser.enable_signing(cfg.signing.key, signing_timestamp(cfg.signing.unix_time_s))
        # follow state
        self.follow_state = FollowState.IDLE
        self.release_reason = ReleaseReason.NONE
        #: Mode changes the application did not ask for (pilot, ground station, failsafe),
        #: counted whether or not the link was commanding; the follow-mode change that the
        #: link's own engagement produces is not one of them.
        self.mode_changes_by_others = 0
        self.release_detail = ""
        self.engage_error: Exception | None = None
        self._follow_requested = False
        self._stream_start_s: float | None = None
        self._follow_command: PendingCommand | None = None
        self._follow_accepted_s: float | None = None
        self._next_setpoint_s = -math.inf
        self._command: tuple[VelocityNed, float, float] | None = None
        self._last_setpoint: tuple[float, float, float, float] | None = None
        self._last_setpoint_s = -math.inf
        self._app_modes: dict[int, float] = {}  # custom_mode -> time the request expires
        self._last_mode: Mode | None = None
        self._last_armed: bool | None = None
        self._next_heartbeat_s = -math.inf
        self._streams_requested = False
        self._autopilot_seq = _SequenceTracker(cfg.sequence_window_s)
        self._autopilot_rx_s: float | None = None  # newest valid message from the autopilot
        # STATUSTEXT: queued whole messages (severity, id, chunks), a token bucket of chunks
        self._statustexts: list[tuple[int, int, list[bytes]]] = []
        self._statustext_id = 0
        self._statustext_tokens = _STATUSTEXT_RATE_HZ
        self._statustext_t_s: float | None = None
        self._statustext_seq = 0  # chunk_seq of the next chunk of the message in front

    # ------------------------------------------------------------------------------------------
    # sans-I/O surface
    # ------------------------------------------------------------------------------------------
    def receive_data(self, data: bytes, now_s: float, datagram: bool = False) -> None:
        """Process bytes that arrived at ``now_s`` (a datagram, or any slice of a stream).

        Raises
        ------
        UnknownAutopilotError
            The vehicle's heartbeat names an autopilot other than PX4/ArduPilot.
        UnsupportedVehicleTypeError
            ArduPilot on a vehicle that is not a multicopter.
        """
        self._set_now(now_s)
        for msg in self._parser.feed(data, datagram=datagram):
            self._handle(msg, now_s)

    def update(self, now_s: float) -> None:
        """Act on the clock: heartbeats, setpoints, gimbal, camera status, command retries."""
        self._set_now(now_s)
        if self._t0_s is None:
            self._t0_s = now_s
        self._check_link(now_s)
        self._step_follow(now_s)
        self._ensure_encoders()
        self._advance_signing_clock(now_s)
        if now_s >= self._next_heartbeat_s:
            self._send(heartbeat(MAV_TYPE_ONBOARD_CONTROLLER), now_s)
            self._next_heartbeat_s = now_s + self.config.heartbeat_interval_s
        if self._system_id is None:
            return  # only the announcing heartbeat until the vehicle is known
        if self.follow_state in _COMMANDING:
            self._stream_setpoint(now_s)
        if self.follow_state is not FollowState.RELEASED:
            for msg in self.gimbal.due(now_s):
                self._send(msg, now_s)
        self._send_statustexts(now_s)
        for msg in self._sender.due(now_s):
            self._send(msg, now_s)
        if self.camera is not None:
            for msg in self.camera.due(now_s):
                self._send(msg, now_s, camera=True)

    def data_to_send(self) -> list[bytes]:
        """The packets produced since the last call, in order (each one whole MAVLink frame)."""
        out, self._outgoing = self._outgoing, []
        return out

    def set_packet_observer(self, observer: Callable[[float, bytes, int], None] | None) -> None:
        """Call ``observer(now_s, packet, direction)`` for every accepted incoming packet
        (direction 0) and every outgoing one (direction 3) — the tlog hook."""
        self._packet_observer = observer

    # ------------------------------------------------------------------------------------------
    # state
    # ------------------------------------------------------------------------------------------
    @property
    def system_id(self) -> int | None:
        """The vehicle's (and our) system id; None until known."""
        return self._system_id

    def connected(self, now_s: float) -> bool:
        """The vehicle is known (a heartbeat was seen) and some valid message from its
        autopilot component arrived within ``link_timeout_s``."""
        if self.telemetry.heartbeat is None or self._autopilot_rx_s is None:
            return False
        return now_s - self._autopilot_rx_s <= self.config.link_timeout_s

    @property
    def commanding(self) -> bool:
        """Whether setpoints are being streamed."""
        return self.follow_state in _COMMANDING

    @property
    def follow_mode(self) -> Mode:
        """The mode this vehicle follows in (OFFBOARD or GUIDED)."""
        return role_mode(self._require_autopilot(), ModeRole.FOLLOW)

    @property
    def last_setpoint(self) -> tuple[float, float, float, float] | None:
        """(vn, ve, vd m/s, yaw rate rad/s) of the last setpoint sent."""
        return self._last_setpoint

    # ------------------------------------------------------------------------------------------
    # the application's interface (ARCHITECTURE.md)
    # ------------------------------------------------------------------------------------------
    def command_velocity(self, cmd: VelocityNed, yaw_rate_rads: float, now_s: float) -> None:
        """The velocity (NED, m/s) and yaw rate (rad/s, + clockwise seen from above) wanted now.

        Sent by the setpoint stream while the link is commanding; ignored otherwise (in
        particular after a pilot override). A command older than ``command_stale_s`` is
        replaced by zeros.

        Raises
        ------
        BadSetpointError
            Non-finite yaw rate (the velocity type checks its own components).
        """
        if not isinstance(cmd, VelocityNed):
            raise BadSetpointError(f"cmd must be a VelocityNed, got {type(cmd).__name__}")
        if not (isinstance(yaw_rate_rads, (int, float)) and math.isfinite(yaw_rate_rads)):
            raise BadSetpointError(f"yaw rate must be a finite number, got {yaw_rate_rads!r}")
        self._command = (cmd, float(yaw_rate_rads), float(now_s))
        if self.config.setpoint_on_command and self.follow_state in _COMMANDING:
            # out at the next poll, but never closer than half a period to the previous one
            soonest = self._last_setpoint_s + 0.5 / self.config.setpoint_rate_hz
            self._next_setpoint_s = min(self._next_setpoint_s, max(float(now_s), soonest))

    def command_gimbal(self, pitch_rad: float, yaw_rad: float, now_s: float) -> None:
        """Point the gimbal: pitch (rad, negative looking down) and yaw (rad, relative to the
        vehicle heading, + right). Takes gimbal control on the first call (protocol v2, legacy
        fallback). Ignored after a pilot override until the application engages again.

        Raises
        ------
        BadSetpointError
            Non-finite angle or |pitch| > π/2.
        """
        for name, value in (("pitch", pitch_rad), ("yaw", yaw_rad)):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise BadSetpointError(f"gimbal {name} must be a finite number, got {value!r}")
        if abs(pitch_rad) > math.pi / 2 + 1e-9:
            raise BadSetpointError(f"gimbal pitch must be within ±π/2 rad, got {pitch_rad}")
        if self.follow_state is FollowState.RELEASED:
            return
        self._require_autopilot()
        yaw = (yaw_rad + math.pi) % (2 * math.pi) - math.pi
        self.gimbal.command(float(pitch_rad), yaw, max(now_s, self._now_s))

    def request_follow_mode(self) -> None:
        """Start commanding: stream setpoints, then (PX4: after ``px4_prestream_s``) request
        the follow mode. Progress in :attr:`follow_state`; a refusal lands in
        :attr:`engage_error` with :attr:`release_reason` ENGAGE_FAILED.

        This is the only way the link ever requests the follow mode; it is called by the
        application (an operator decision), never by the link itself.

        Raises
        ------
        NotConnectedError
            No vehicle heartbeat yet.
        """
        self._require_autopilot()
        if self.follow_state in _COMMANDING:
            return
        self.release_reason = ReleaseReason.NONE
        self.release_detail = ""
        self.engage_error = None
        self._stream_start_s = None
        self._follow_accepted_s = None
        self._next_setpoint_s = -math.inf
        self._last_armed = self.telemetry.armed
        if self.telemetry.mode == self.follow_mode:
            self.follow_state = FollowState.FOLLOWING
        else:
            self.follow_state = FollowState.PRE_STREAM
        _log.info("follow requested (%s): %s", self.follow_mode, self.follow_state.value)

    def release(self) -> None:
        """Stop commanding now (setpoints and gimbal); the autopilot's own behaviour takes over
        (PX4: offboard-loss action after COM_OF_LOSS_T; ArduPilot: brake after GUID_TIMEOUT).
        Sends no mode change: never fights the pilot."""
        self._stop_commanding(FollowState.IDLE, ReleaseReason.APP, "released by the application")

    def send_statustext(self, text: str, severity: int = StatusSeverity.INFO) -> None:
        """Tell the operator something: a STATUSTEXT from our component (the ground station
        shows it; QGroundControl and Mission Planner show companion texts too).

        A text longer than 50 characters (ASCII; others become ``?``) goes as chunks sharing one non-zero ``id``,
        ``chunk_seq`` counting from 0, the last one shorter than 50 bytes (MAVLink 2 rules);
        a shorter text is one message with ``id`` 0. Texts are queued and sent from
        :meth:`update` at most 10 chunks a second, once the vehicle's system id is known
        (also after a release: a text is no command). When the queue overflows the oldest
        texts are dropped and counted in ``stats.statustexts_dropped``.

        Raises
        ------
        ValueError
            ``text`` not a non-empty string, longer than 256 chunks (12 800 bytes), or a
            severity outside 0..7.
        """
        if not isinstance(text, str) or not text:
            raise ValueError(f"status text must be a non-empty string, got {text!r}")
        if isinstance(severity, bool) or not isinstance(severity, int) or not 0 <= severity <= 7:
            raise ValueError(f"status text severity must be 0..7 (MAV_SEVERITY), got {severity!r}")
        chunks = statustext_chunks(text.replace("\x00", " "))
        if len(chunks) > _STATUSTEXT_MAX_CHUNKS:
            raise ValueError(f"status text of {len(text.encode())} bytes needs more than "
                             f"{_STATUSTEXT_MAX_CHUNKS} chunks of {STATUSTEXT_CHUNK_BYTES}")
        msg_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 0xFFFF + 1  # 1..65535, 0 = single
            msg_id = self._statustext_id
        self._statustexts.append((int(severity), msg_id, chunks))
        while sum(len(c) for _, _, c in self._statustexts) > _STATUSTEXT_QUEUE and len(self._statustexts) > 1:
            self._statustexts.pop(0)
            self.stats.statustexts_dropped += 1
        _log.debug("status text queued (severity %d): %s", severity, text)

    # -- commands ------------------------------------------------------------------------------
    def arm(self) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1, param2 = 0 (never forced)."""
        return self._command_autopilot(dialect.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0))

    def disarm(self) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0, param2 = 0 (the autopilot refuses in flight)."""
        return self._command_autopilot(dialect.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0))

    def takeoff(self, alt_rel_m: float) -> PendingCommand:
        """MAV_CMD_NAV_TAKEOFF to ``alt_rel_m`` above home (0.5..500 m).

        PX4 wants param7 as an AMSL altitude: home AMSL (HOME_POSITION, else derived from
        GLOBAL_POSITION_INT as alt − relative_alt) + ``alt_rel_m``; PX4 switches to AUTO.TAKEOFF
        and then Hold. ArduPilot wants param7 relative to home and must be GUIDED, armed and
        landed (the caller sets GUIDED and arms first).

        Raises
        ------
        ValueError
            Altitude not finite or outside 0.5..500 m.
        NotReadyError
            PX4 without HOME_POSITION or GLOBAL_POSITION_INT yet (no AMSL reference).
        """
        if not (isinstance(alt_rel_m, (int, float)) and math.isfinite(alt_rel_m)):
            raise ValueError(f"takeoff altitude must be a finite number, got {alt_rel_m!r}")
        if not 0.5 <= alt_rel_m <= 500.0:
            raise ValueError(f"takeoff altitude must be 0.5..500 m above home, got {alt_rel_m}")
        autopilot = self._require_autopilot()
        nan = math.nan
        if autopilot is Autopilot.PX4:
            home_amsl_m = self._home_amsl_m()
            params = (0.0, 0.0, 0.0, nan, nan, nan, home_amsl_m + alt_rel_m)
            self._expect_mode(mode_by_name(autopilot, "AUTO.TAKEOFF"))
            self._expect_mode(mode_by_name(autopilot, "AUTO.LOITER"))
        else:
            params = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(alt_rel_m))
        return self._command_autopilot(dialect.MAV_CMD_NAV_TAKEOFF, params)

    def set_mode(self, name: str | Mode) -> PendingCommand:
        """MAV_CMD_DO_SET_MODE to a mode by name (``"AUTO.LOITER"``, ``"Hold"``, ``"LOITER"``).

        A mode the application asks for is never taken for a pilot override; while following,
        reaching it ends the following (state IDLE) without a release.
        """
        autopilot = self._require_autopilot()
        mode = name if isinstance(name, Mode) else mode_by_name(autopilot, name)
        if mode.autopilot is not autopilot:
            raise ValueError(
                f"{mode} is a {mode.autopilot.name} mode; the vehicle runs {autopilot.name}"
            )
        self._expect_mode(mode)
        return self._command_autopilot(dialect.MAV_CMD_DO_SET_MODE, set_mode_command_params(mode))

    def hold(self) -> PendingCommand:
        """Hover in place: PX4 Hold (AUTO.LOITER), ArduPilot LOITER."""
        return self.set_mode(role_mode(self._require_autopilot(), ModeRole.HOLD))

    def land(self) -> PendingCommand:
        """Land here: PX4 AUTO.LAND, ArduPilot LAND (a mode change, ACKed)."""
        return self.set_mode(role_mode(self._require_autopilot(), ModeRole.LAND))

    def rtl(self) -> PendingCommand:
        """Return to launch: PX4 AUTO.RTL, ArduPilot RTL (a mode change, ACKed)."""
        return self.set_mode(role_mode(self._require_autopilot(), ModeRole.RTL))

    def request_message_interval(self, msg_id: int, rate_hz: float) -> PendingCommand:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets the rate, 0 stops the message.

        Raises
        ------
        ValueError
            Unknown message id, or a rate that is negative, non-finite or above 1 kHz.
        """
        if int(msg_id) not in dialect.mavlink_map:
            raise ValueError(f"message id {msg_id} is not in the dialect")
        if not (
            isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and 0 <= rate_hz <= 1000
        ):
            raise ValueError(f"message rate must be 0..1000 Hz, got {rate_hz!r}")
        interval_us = -1.0 if rate_hz == 0 else 1e6 / rate_hz
        return self._command_autopilot(
            dialect.MAV_CMD_SET_MESSAGE_INTERVAL, (int(msg_id), interval_us, 0, 0, 0, 0, 0)
        )

    def request_message(self, msg_id: int) -> PendingCommand:
        """MAV_CMD_REQUEST_MESSAGE: ask for one instance of a message (e.g. HOME_POSITION)."""
        if int(msg_id) not in dialect.mavlink_map:
            raise ValueError(f"message id {msg_id} is not in the dialect")
        return self._command_autopilot(dialect.MAV_CMD_REQUEST_MESSAGE, (int(msg_id),))

    # ------------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------------
    def _set_now(self, now_s: float) -> None:
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        if now_s < self._now_s:
            _log.debug(
                "clock went backwards (%.6f < %.6f); keeping the later time", now_s, self._now_s
            )
            return
        self._now_s = now_s

    def _boot_ms(self, now_s: float) -> int:
        t0 = self._t0_s if self._t0_s is not None else now_s
        return int(max(0.0, now_s - t0) * 1000) & 0xFFFFFFFF

    def _require_autopilot(self) -> Autopilot:
        if self.autopilot is None:
            raise NotConnectedError("no autopilot heartbeat received yet; poll until connected")
        return self.autopilot

    def _gimbal_manager(self) -> tuple[int, int]:
        gm = self.telemetry.gimbal_manager
        comp = gm.component_id if gm is not None else self.config.autopilot_component_id
        return self._system_id or 0, comp

    def _home_amsl_m(self) -> float:
        home = self.telemetry.home
        if home is not None and math.isfinite(home.alt_amsl_m):
            return home.alt_amsl_m
        gp = self.telemetry.global_position
        if gp is not None:
            return gp.alt_amsl_m - gp.alt_rel_m
        raise NotReadyError(
            "PX4 takeoff needs an AMSL reference: no HOME_POSITION or GLOBAL_POSITION_INT "
            "received yet"
        )

    def _ensure_encoders(self) -> None:
        # Until the vehicle's system id is known, heartbeats go out from the provisional id 1
        # (MAVLink's default vehicle id): a peer listening with udpin:/tcpin: only learns our
        # address from a first packet. The encoders are rebuilt once the real id is latched.
        sysid = self._system_id if self._system_id is not None else _PROVISIONAL_SYSTEM_ID
        if self._encoder is not None and self._encoder.system_id == sysid:
            return
        cfg = self.config
        self._encoder = MavEncoder(sysid, cfg.component_id)
        self._camera_encoder = None
        if self.camera is not None:
            self._camera_encoder = MavEncoder(sysid, self.camera.component_id)
        if cfg.signing is not None:
            ts = signing_timestamp(cfg.signing.unix_time_s)
            self._encoder.enable_signing(cfg.signing.key, ts, cfg.signing.link_id)
            if self._camera_encoder is not None:
                self._camera_encoder.enable_signing(cfg.signing.key, ts, cfg.signing.link_id)

    def _advance_signing_clock(self, now_s: float) -> None:
        signing = self.config.signing
        if signing is None or self._t0_s is None:
            return
        ts = signing_timestamp(signing.unix_time_s + (now_s - self._t0_s))
        self._parser.advance_signing_clock(ts)
        for encoder in (self._encoder, self._camera_encoder):
            if encoder is not None:
                encoder.advance_signing_clock(ts)

    def _send(self, msg: Message, now_s: float, camera: bool = False) -> None:
        self._ensure_encoders()
        encoder = self._camera_encoder if camera else self._encoder
        if encoder is None:
            return
        raw = encoder.encode(msg)
        self._outgoing.append(raw)
        self.stats.packets_sent += 1
        if self._packet_observer is not None:
            self._packet_observer(now_s, raw, DIRECTION_SENT)

    def _send_statustexts(self, now_s: float) -> None:
        """Send queued STATUSTEXT chunks as the rate allows (a token bucket of 10 per second,
        burst 10); a message's chunks go in order, whole messages first in, first out."""
        last = self._statustext_t_s
        self._statustext_t_s = now_s
        if last is not None and now_s > last:
            self._statustext_tokens = min(_STATUSTEXT_RATE_HZ, self._statustext_tokens
                                          + (now_s - last) * _STATUSTEXT_RATE_HZ)
        while self._statustexts and self._statustext_tokens >= 1.0:
            severity, msg_id, chunks = self._statustexts[0]
            seq = self._statustext_seq if msg_id else 0
            self._send(dialect.MAVLink_statustext_message(severity=severity, text=chunks[0],
                                                          id=msg_id, chunk_seq=seq), now_s)
            self._statustext_tokens -= 1.0
            chunks.pop(0)
            if chunks:
                self._statustext_seq += 1
            else:
                self._statustexts.pop(0)
                self._statustext_seq = 0
                self.stats.statustexts_sent += 1

    def _command_autopilot(self, command: int, params: tuple[float, ...]) -> PendingCommand:
        self._require_autopilot()
        cfg = self.config
        return self._sender.submit(
            command,
            params,
            self._system_id or 0,
            cfg.autopilot_component_id,
            self._now_s if math.isfinite(self._now_s) else 0.0,
            cfg.ack_timeout_s,
            cfg.command_retries,
        )

    def _expect_mode(self, mode: Mode) -> None:
        # Accept the application's own mode changes for a while (ACK + heartbeat latency).
        horizon = self.config.mode_confirm_timeout_s + self.config.ack_timeout_s * (
            self.config.command_retries + 1
        )
        now = self._now_s if math.isfinite(self._now_s) else 0.0
        self._app_modes[mode.custom_mode] = now + horizon

    # -- receiving -----------------------------------------------------------------------------
    def _handle(self, msg: Message, now_s: float) -> None:
        src_sys = msg.get_srcSystem()
        mid = msg.get_msgId()
        if mid == dialect.MAVLINK_MSG_ID_HEARTBEAT:
            self._handle_heartbeat(msg, now_s)
            return
        if self._system_id is None:
            return
        if mid in _COMMANDS and msg.target_system == self._system_id:
            self._observe(msg, now_s)
            self._handle_command(msg, now_s)
            return
        if src_sys != self._system_id:
            self.stats.ignored_other_system += 1
            return
        self._observe(msg, now_s)
        if msg.get_srcComponent() == self.config.autopilot_component_id:
            self._autopilot_seq.observe(msg.get_seq(), now_s)
            self._autopilot_rx_s = now_s  # proof of life, whatever the message
        if mid == dialect.MAVLINK_MSG_ID_COMMAND_ACK:
            self._sender.handle_ack(msg, now_s)
            return
        if mid in _GIMBAL_MESSAGES:
            self.telemetry.record_gimbal_message(msg, now_s)
            return
        if msg.get_srcComponent() == self.config.autopilot_component_id:
            self.telemetry.record_autopilot_message(msg, now_s)

    def _observe(self, msg: Message, now_s: float) -> None:
        if self._packet_observer is not None:
            self._packet_observer(now_s, bytes(msg.get_msgbuf()), DIRECTION_RECEIVED)

    def _handle_heartbeat(self, msg: Message, now_s: float) -> None:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        is_vehicle = (
            src_comp == self.config.autopilot_component_id
            and msg.autopilot != MAV_AUTOPILOT_INVALID
            and msg.type not in _NOT_VEHICLE_TYPES
            and (self._system_id is None or src_sys == self._system_id)
        )
        if not is_vehicle:
            self.stats.ignored_heartbeats += 1
            if self._system_id is not None and src_sys == self._system_id:
                self._observe(msg, now_s)
            return
        self._observe(msg, now_s)
        if self.autopilot is None:
            autopilot = autopilot_from_heartbeat(msg.autopilot, msg.type)  # raises if unknown
            self.autopilot = autopilot
            if self._system_id is None:
                self._system_id = src_sys
                self._next_heartbeat_s = -math.inf  # announce ourselves with the real id
            _log.info("vehicle: system %d, %s, type %d", src_sys, autopilot.name, msg.type)
        elif msg.autopilot != self.autopilot.mav_autopilot:
            # The same system now claims another firmware: its mode numbers would be misread.
            _log.error(
                "vehicle %d heartbeat says autopilot %d, but it was %s; heartbeat ignored",
                src_sys,
                msg.autopilot,
                self.autopilot.name,
            )
            self.stats.ignored_heartbeats += 1
            return
        self._autopilot_rx_s = now_s
        if not self._autopilot_seq.heartbeat_is_new(msg.get_seq(), now_s):
            # Sent before a heartbeat we already acted on: its mode and arming state are old
            # news (taking them would read as a mode change nobody made).
            self.stats.stale_heartbeats += 1
            _log.debug("stale heartbeat (seq %d) from the vehicle ignored", msg.get_seq())
            return
        state = self.telemetry.record_heartbeat(msg, self.autopilot, now_s)
        previous, self._last_mode = self._last_mode, state.mode
        was_armed, self._last_armed = self._last_armed, state.armed
        if previous is not None and state.mode != previous:
            self._on_mode_change(previous, state.mode, now_s)
        if self.follow_state in _COMMANDING and was_armed is True and state.armed is False:
            self._stop_commanding(
                FollowState.RELEASED, ReleaseReason.DISARMED, "the vehicle disarmed"
            )

    def _on_mode_change(self, previous: Mode, new: Mode, now_s: float) -> None:
        _log.info("mode %s -> %s", previous, new)
        expires = self._app_modes.pop(new.custom_mode, None)
        app_asked = expires is not None and now_s <= expires
        ours = self.follow_state in _COMMANDING and new == self.follow_mode
        if not app_asked and not ours:
            self.mode_changes_by_others += 1
        if self.follow_state not in _COMMANDING:
            return
        if new == self.follow_mode:
            # Our request (or the operator, while we were getting ready) put it in the follow
            # mode: setpoints are already streaming, so following can start.
            self.follow_state = FollowState.FOLLOWING
            _log.info("following in %s", new)
            return
        if app_asked:
            # The application changed mode itself (hold, land, RTL…): following ends quietly.
            self._stop_commanding(FollowState.IDLE, ReleaseReason.APP, f"application set {new}")
            return
        self._stop_commanding(
            FollowState.RELEASED,
            ReleaseReason.PILOT_OVERRIDE,
            f"mode changed {previous} -> {new} without the application asking",
        )

    def _handle_command(self, msg: Message, now_s: float) -> None:
        if self.camera is not None and self.camera.handles(msg, self._system_id or 0):
            for reply in self.camera.handle_command(msg, now_s):
                self._send(reply, now_s, camera=True)
            return
        if msg.target_component == self.config.component_id:
            # The companion executes no MAVLink commands: answer fast and honestly.
            self.stats.commands_to_companion += 1
            self._send(
                dialect.MAVLink_command_ack_message(
                    command=msg.command,
                    result=dialect.MAV_RESULT_UNSUPPORTED,
                    progress=0,
                    result_param2=0,
                    target_system=msg.get_srcSystem(),
                    target_component=msg.get_srcComponent(),
                ),
                now_s,
            )

    # -- acting --------------------------------------------------------------------------------
    def _check_link(self, now_s: float) -> None:
        if self.follow_state not in _COMMANDING:
            return
        if not self.connected(now_s):
            last = self._autopilot_rx_s
            silent = f"{now_s - last:.2f} s" if last is not None else "ever"
            self._stop_commanding(
                FollowState.RELEASED,
                ReleaseReason.LINK_LOST,
                f"no message from the vehicle's autopilot (heartbeat or telemetry) for {silent}",
            )
            return
        att = self.telemetry.attitude
        if att is not None and now_s - att.t_s > self.config.telemetry_timeout_s:
            self._stop_commanding(
                FollowState.RELEASED,
                ReleaseReason.LINK_LOST,
                f"no ATTITUDE for {now_s - att.t_s:.2f} s",
            )

    def _step_follow(self, now_s: float) -> None:
        if (
            self.autopilot is not None
            and self.config.request_streams
            and not self._streams_requested
        ):
            self._streams_requested = True
            for msg_id, rate in self.config.stream_rates_hz:
                self.request_message_interval(msg_id, rate)
            self.request_message(dialect.MAVLINK_MSG_ID_HOME_POSITION)
        if self.follow_state is FollowState.PRE_STREAM:
            if self._stream_start_s is None:
                return  # the first setpoint goes out in this update; the clock starts there
            needed = self.config.px4_prestream_s if self.autopilot is Autopilot.PX4 else 0.0
            if now_s - self._stream_start_s >= needed:
                self._request_follow(now_s)
        elif self.follow_state is FollowState.ENGAGING:
            pc = self._follow_command
            if pc is not None and pc.done and not pc.ok:
                self._engage_failed(pc.error, f"{self.follow_mode} request failed: {pc.error}")
            elif pc is not None and pc.ok:
                if self._follow_accepted_s is None:
                    self._follow_accepted_s = now_s
                elif now_s - self._follow_accepted_s > self.config.mode_confirm_timeout_s:
                    err = NotReadyError(
                        f"{self.follow_mode} accepted but the heartbeat did not show it within "
                        f"{self.config.mode_confirm_timeout_s:g} s"
                    )
                    self._engage_failed(err, str(err))

    def _request_follow(self, now_s: float) -> None:
        mode = self.follow_mode
        self._follow_command = self._command_autopilot(
            dialect.MAV_CMD_DO_SET_MODE, set_mode_command_params(mode)
        )
        self._follow_accepted_s = None
        self.follow_state = FollowState.ENGAGING
        _log.info(
            "requesting %s after %.2f s of setpoints", mode, now_s - (self._stream_start_s or now_s)
        )

    def _engage_failed(self, error: Exception | None, detail: str) -> None:
        self.engage_error = error
        _log.warning("follow not engaged: %s", detail)
        self._stop_commanding(FollowState.IDLE, ReleaseReason.ENGAGE_FAILED, detail)

    def _stop_commanding(self, state: FollowState, reason: ReleaseReason, detail: str) -> None:
        was = self.follow_state
        if was in _COMMANDING:
            level = logging.WARNING if state is FollowState.RELEASED else logging.INFO
            _log.log(level, "stop commanding (%s): %s", reason.value, detail)
        now = self._now_s if math.isfinite(self._now_s) else 0.0
        if self._follow_command is not None and not self._follow_command.done:
            self._sender.cancel(self._follow_command, now, detail)
        self._follow_command = None
        if self.gimbal.state is not GimbalControlState.IDLE:
            self.gimbal.release(now)
        if was in _COMMANDING or state is FollowState.RELEASED:
            self.follow_state = state
            self.release_reason = reason
            self.release_detail = detail
        self._stream_start_s = None
        self._command = None

    def _stream_setpoint(self, now_s: float) -> None:
        if now_s < self._next_setpoint_s:
            return
        period = 1.0 / self.config.setpoint_rate_hz
        nxt = self._next_setpoint_s + period
        self._next_setpoint_s = nxt if nxt > now_s else now_s + period
        if self._stream_start_s is None:
            self._stream_start_s = now_s
        vn = ve = vd = yaw_rate = 0.0
        if self._command is not None:
            cmd, rate, t_cmd = self._command
            if now_s - t_cmd <= self.config.command_stale_s:
                vn, ve, vd, yaw_rate = self._limit(cmd, rate)
        self._last_setpoint = (vn, ve, vd, yaw_rate)
        self._last_setpoint_s = now_s
        self.stats.setpoints_sent += 1
        self._send(
            velocity_yaw_rate_setpoint(
                self._boot_ms(now_s),
                self._system_id or 0,
                self.config.autopilot_component_id,
                vn,
                ve,
                vd,
                yaw_rate,
            ),
            now_s,
        )

    def _limit(self, cmd: VelocityNed, yaw_rate: float) -> tuple[float, float, float, float]:
        cfg = self.config
        vn, ve = cmd.north_mps, cmd.east_mps
        speed = math.hypot(vn, ve)
        if speed > cfg.max_horizontal_speed_mps:
            scale = cfg.max_horizontal_speed_mps / speed
            vn, ve = vn * scale, ve * scale
        vd = max(-cfg.max_vertical_speed_mps, min(cfg.max_vertical_speed_mps, cmd.down_mps))
        rate = max(-cfg.max_yaw_rate_rads, min(cfg.max_yaw_rate_rads, yaw_rate))
        return vn, ve, vd, rate


class Vehicle(VehicleProtocol):
    """A :class:`VehicleProtocol` on a transport, with an optional tlog.

    Parameters
    ----------
    transport : Transport
        Where the bytes go (:func:`link.transport.open_transport`, or an in-memory pair).
    config : LinkConfig, optional
    tlog : TlogWriter, optional
        Receives every accepted incoming packet and every outgoing one.

    Examples
    --------
    >>> from link.transport import memory_pair
    >>> ours, theirs = memory_pair()
    >>> vehicle = Vehicle(ours)
    >>> vehicle.poll(0.0)              # nothing yet: waits for the autopilot's heartbeat
    >>> vehicle.autopilot is None
    True
    """

    def __init__(
        self,
        transport: Transport,
        config: LinkConfig | None = None,
        tlog: TlogWriter | None = None,
    ) -> None:
        super().__init__(config)
        self.transport = transport
        self.tlog = tlog
        if tlog is not None:
            self.set_packet_observer(tlog.write)

    @classmethod
    def connect(
        cls,
        connection: str,
        config: LinkConfig | None = None,
        baud: int | None = None,
        tlog_path: str | Path | None = None,
        unix_offset_s: float = 0.0,
    ) -> Vehicle:
        """Open ``connection`` (a pymavlink/MAVProxy connection string) and wrap it.

        ``unix_offset_s`` converts the link clock to Unix time in the tlog (in the field:
        ``time.time() - time.monotonic()``).
        """
        transport = open_transport(connection, baud)
        tlog = TlogWriter(tlog_path, unix_offset_s) if tlog_path is not None else None
        return cls(transport, config, tlog)

    def poll(self, now_s: float) -> None:
        """Read what arrived, act on the clock, send what is due. Never blocks."""
        datagram = self.transport.datagram
        for chunk in self.transport.receive():
            self.receive_data(chunk, now_s, datagram=datagram)
        self.update(now_s)
        for packet in self.data_to_send():
            self.transport.send(packet)

    def close(self) -> None:
        """Close the transport and the tlog."""
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()
