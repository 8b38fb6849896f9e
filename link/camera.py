"""The companion as a MAVLink camera component, for the camera protocol's tracking part.

A ground station operator picks the person to follow by clicking (TRACK_POINT) or dragging
(TRACK_RECTANGLE) on the video; the ground station sends the command to our camera component,
which hands it to the application and reports what the tracker does with
CAMERA_TRACKING_IMAGE_STATUS at the rate the ground station asked for.
[mavlink-reference.md §4; devguide services/camera.md "Camera Tracking"; QGC
VehicleCameraControl.cc]

What this component does (sans-I/O; the link feeds it commands and collects its output):

* HEARTBEAT at 1 Hz from component 100: type MAV_TYPE_CAMERA (30), autopilot INVALID (8).
* ``MAV_CMD_REQUEST_MESSAGE(259)`` and ``MAV_CMD_REQUEST_CAMERA_INFORMATION`` (521) → ACK
  ACCEPTED, then CAMERA_INFORMATION with flags HAS_TRACKING_POINT (512) |
  HAS_TRACKING_RECTANGLE (1024) — the flags QGC looks for to offer tracking.
* ``MAV_CMD_CAMERA_TRACK_POINT`` (2004: x, y, radius normalised 0..1) and
  ``MAV_CMD_CAMERA_TRACK_RECTANGLE`` (2005: top-left and bottom-right normalised 0..1, top-left
  strictly above-left of bottom-right) → validated; valid ones are ACCEPTED and queued for the
  application (:meth:`CameraComponent.take_requests`), invalid ones (NaN, out of 0..1, inverted
  rectangle, another camera's id) are DENIED and never handed on.
* ``MAV_CMD_CAMERA_STOP_TRACKING`` (2010) → ACCEPTED, queued.
* ``MAV_CMD_SET_MESSAGE_INTERVAL`` for CAMERA_TRACKING_IMAGE_STATUS (275): interval µs > 0 sets
  the rate (at most 50 Hz), 0 the default (2 Hz, what QGC asks), −1 stops it.
* Every other command addressed to the camera → UNSUPPORTED ("fast and honest", §4.7).

Every ACK is addressed to the sender (target_system/target_component = the requester).
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from link.errors import LinkConfigError
from link.mavlink import CAMERA_COMPONENT_ID, MAV_TYPE_CAMERA, Message, dialect, heartbeat

__all__ = [
    "CAMERA_CAP_FLAGS_TRACKING",
    "CameraComponent",
    "CameraConfig",
    "StopTracking",
    "TrackPoint",
    "TrackRectangle",
    "TrackingMode",
    "TrackingStatus",
    "TrackingStatusFlag",
]

_log = logging.getLogger(__name__)

CAMERA_CAP_FLAGS_TRACKING = (
    dialect.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | dialect.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
)

_ACCEPTED = dialect.MAV_RESULT_ACCEPTED
_DENIED = dialect.MAV_RESULT_DENIED
_UNSUPPORTED = dialect.MAV_RESULT_UNSUPPORTED

_CMD_TRACK_POINT = dialect.MAV_CMD_CAMERA_TRACK_POINT
_CMD_TRACK_RECTANGLE = dialect.MAV_CMD_CAMERA_TRACK_RECTANGLE
_CMD_STOP_TRACKING = dialect.MAV_CMD_CAMERA_STOP_TRACKING
_CMD_REQUEST_MESSAGE = dialect.MAV_CMD_REQUEST_MESSAGE
_CMD_REQUEST_CAMERA_INFORMATION = dialect.MAV_CMD_REQUEST_CAMERA_INFORMATION
_CMD_SET_MESSAGE_INTERVAL = dialect.MAV_CMD_SET_MESSAGE_INTERVAL
_MSG_CAMERA_INFORMATION = dialect.MAVLINK_MSG_ID_CAMERA_INFORMATION
_MSG_TRACKING_STATUS = dialect.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS

#: Commands that only a camera handles: answered by us even when sent to component 0.
CAMERA_ONLY_COMMANDS = frozenset(
    {_CMD_TRACK_POINT, _CMD_TRACK_RECTANGLE, _CMD_STOP_TRACKING, _CMD_REQUEST_CAMERA_INFORMATION}
)


@dataclass(frozen=True)
class CameraConfig:
    """Parameters of the camera component.

    Attributes
    ----------
    component_id : int
        MAVLink component id, 100–105 (MAV_COMP_ID_CAMERA..CAMERA6) [devguide camera.md].
    vendor_name, model_name : str
        Shown by ground stations (≤ 32 bytes each, UTF-8).
    resolution_px : tuple of int
        (width, height) of the image the tracker sees — the normalised coordinates the ground
        station sends refer to it.
    focal_length_mm, sensor_size_h_mm, sensor_size_v_mm : float
        Optical data for CAMERA_INFORMATION (NaN = unknown, as the message allows).
    default_status_interval_s : float
        Interval of CAMERA_TRACKING_IMAGE_STATUS when asked for the "default" (0) interval;
        0.5 s = 2 Hz, the rate QGC requests.
    min_status_interval_s : float
        Fastest status interval honoured (0.02 s = 50 Hz); faster requests are capped.
    heartbeat_interval_s : float
        HEARTBEAT period (1 s, devguide heartbeat.md).
    min_rectangle_side_px : float
        A MAV_CMD_CAMERA_TRACK_RECTANGLE whose width or height, in pixels of ``resolution_px``,
        is below this is denied (MAV_RESULT_DENIED, counted in
        :attr:`CameraComponent.rectangles_too_small`): a rectangle the tracker cannot start on
        must not be ACKed. 2 px = the trackers' minimum box side (``tracker.base.check_init_box``);
        0.5..1000 px.
    """

    component_id: int = CAMERA_COMPONENT_ID
    vendor_name: str = "kaot-follow"
    model_name: str = "companion tracker"
    resolution_px: tuple[int, int] = (1280, 720)
    focal_length_mm: float = math.nan
    sensor_size_h_mm: float = math.nan
    sensor_size_v_mm: float = math.nan
    default_status_interval_s: float = 0.5
    min_status_interval_s: float = 0.02
    heartbeat_interval_s: float = 1.0
    min_rectangle_side_px: float = 2.0

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise LinkConfigError(
                f"camera.{name} must be {expected}, got {getattr(self, name)!r}"
            )

        cid = self.component_id
        if not (_is_int(cid) and 100 <= cid <= 105):
            fail("component_id", "an integer 100..105")
        for name in ("vendor_name", "model_name"):
            if not isinstance(getattr(self, name), str):
                fail(name, "a string")
        res = self.resolution_px
        if not (
            isinstance(res, tuple) and len(res) == 2 and all(_is_int(v) and v > 0 for v in res)
        ):
            fail("resolution_px", "(width, height) in pixels, two positive integers")
        for name in ("focal_length_mm", "sensor_size_h_mm", "sensor_size_v_mm"):
            v = getattr(self, name)
            if not (_is_number(v) and (math.isnan(v) or (math.isfinite(v) and v > 0))):
                fail(name, "a positive number or NaN (unknown)")
        for name in ("default_status_interval_s", "min_status_interval_s", "heartbeat_interval_s"):
            v = getattr(self, name)
            if not (_is_number(v) and math.isfinite(v) and v > 0):
                fail(name, "a finite number > 0 s")
        v = self.min_rectangle_side_px
        if not (_is_number(v) and 0.5 <= v <= 1000.0):
            fail("min_rectangle_side_px", "0.5..1000 px")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CameraConfig:
        """Build from a TOML table (``[link.camera]``): unknown keys and wrong types are a
        :class:`~link.errors.LinkConfigError` naming the key (``resolution_px`` may be a list)."""
        if not isinstance(values, Mapping):
            raise LinkConfigError(
                f"camera must be a table of camera settings (or false: no camera component), "
                f"got {values!r}"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in set(values) - known)
        if unknown:
            raise LinkConfigError(
                f"camera: unknown setting(s) {', '.join(unknown)}; known: {sorted(known)}"
            )
        kwargs = dict(values)
        if isinstance(kwargs.get("resolution_px"), list):
            kwargs["resolution_px"] = tuple(kwargs["resolution_px"])
        return cls(**kwargs)


@dataclass(frozen=True)
class TrackPoint:
    """Operator asked to track the object at a point (normalised image coordinates).

    Attributes
    ----------
    x, y : float
        0..1, 0 = left/top edge.
    radius : float
        0..1 of the image width (0 = one pixel).
    t_s : float
        Link-clock receive time.
    requester : tuple of int
        (system id, component id) of the sender.
    """

    x: float
    y: float
    radius: float
    t_s: float
    requester: tuple[int, int]

    def center_px(self, resolution_px: tuple[int, int]) -> tuple[float, float]:
        """The point in pixels (0-based) of an image of (width, height)."""
        w, h = resolution_px
        return self.x * w, self.y * h


@dataclass(frozen=True)
class TrackRectangle:
    """Operator asked to track the object in a rectangle (normalised image coordinates).

    Attributes
    ----------
    top_left_x, top_left_y, bottom_right_x, bottom_right_y : float
        0..1, top-left strictly above and left of bottom-right.
    t_s : float
    requester : tuple of int
    """

    top_left_x: float
    top_left_y: float
    bottom_right_x: float
    bottom_right_y: float
    t_s: float
    requester: tuple[int, int]

    def box_px(self, resolution_px: tuple[int, int]) -> tuple[float, float, float, float]:
        """(x, y, w, h) in pixels, 0-based top-left, of an image of (width, height)."""
        w, h = resolution_px
        x0, y0 = self.top_left_x * w, self.top_left_y * h
        return x0, y0, self.bottom_right_x * w - x0, self.bottom_right_y * h - y0


@dataclass(frozen=True)
class StopTracking:
    """Operator asked to stop tracking."""

    t_s: float
    requester: tuple[int, int]


class TrackingStatusFlag(enum.IntFlag):
    """CAMERA_TRACKING_STATUS_FLAGS [common.xml]."""

    IDLE = 0
    ACTIVE = 1
    ERROR = 2
    MTI = 4
    COASTING = 8


class TrackingMode(enum.IntEnum):
    """CAMERA_TRACKING_MODE [common.xml]."""

    NONE = 0
    POINT = 1
    RECTANGLE = 2


@dataclass(frozen=True)
class TrackingStatus:
    """What the application reports about its tracking (CAMERA_TRACKING_IMAGE_STATUS content).

    Coordinates are normalised 0..1; NaN where unknown or not applicable.
    """

    flags: TrackingStatusFlag = TrackingStatusFlag.IDLE
    mode: TrackingMode = TrackingMode.NONE
    point_x: float = math.nan
    point_y: float = math.nan
    radius: float = math.nan
    rec_top_x: float = math.nan
    rec_top_y: float = math.nan
    rec_bottom_x: float = math.nan
    rec_bottom_y: float = math.nan

    @classmethod
    def idle(cls) -> TrackingStatus:
        return cls()

    @classmethod
    def rectangle(
        cls, top_x: float, top_y: float, bottom_x: float, bottom_y: float, coasting: bool = False
    ) -> TrackingStatus:
        """Tracking a rectangle; ``coasting`` while the target is hidden and predicted."""
        flags = TrackingStatusFlag.ACTIVE | (TrackingStatusFlag.COASTING if coasting else 0)
        return cls(
            flags=flags,
            mode=TrackingMode.RECTANGLE,
            rec_top_x=top_x,
            rec_top_y=top_y,
            rec_bottom_x=bottom_x,
            rec_bottom_y=bottom_y,
        )

    @classmethod
    def lost(cls) -> TrackingStatus:
        """Tracking failed (ERROR)."""
        return cls(flags=TrackingStatusFlag.ERROR, mode=TrackingMode.RECTANGLE)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _in_unit(*values: float) -> bool:
    return all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values)


def _text_bytes(text: str, size: int) -> list[int]:
    data = text.encode("utf-8")[:size]
    return list(data) + [0] * (size - len(data))


class CameraComponent:
    """The camera-tracking component (sans-I/O).

    Parameters
    ----------
    config : CameraConfig
    boot_time_ms : callable(now_s) -> int
        The component's "time since boot" for ``time_boot_ms`` fields.
    """

    def __init__(self, config: CameraConfig, boot_time_ms: Callable[[float], int]) -> None:
        self.config = config
        self._boot_time_ms = boot_time_ms
        self._requests: list[TrackPoint | TrackRectangle | StopTracking] = []
        self.status = TrackingStatus.idle()
        self.status_interval_s: float | None = None  # None = not streaming
        self._next_status_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self.commands_denied = 0  # every DENIED answer (bad parameters, other camera, too small)
        self.commands_unsupported = 0
        self.rectangles_too_small = 0  # TRACK_RECTANGLEs denied for min_rectangle_side_px

    @property
    def component_id(self) -> int:
        return self.config.component_id

    # -- application side ---------------------------------------------------------------------
    def take_requests(self) -> list[TrackPoint | TrackRectangle | StopTracking]:
        """The operator's tracking requests since the last call, oldest first."""
        out, self._requests = self._requests, []
        return out

    def set_status(self, status: TrackingStatus) -> None:
        """What the next CAMERA_TRACKING_IMAGE_STATUS reports."""
        self.status = status

    # -- link side ----------------------------------------------------------------------------
    def handles(self, msg: Message, system_id: int) -> bool:
        """Whether a COMMAND_LONG/COMMAND_INT is addressed to this camera."""
        if msg.target_system != system_id:
            return False
        if msg.target_component == self.component_id:
            return True
        return msg.target_component == 0 and msg.command in CAMERA_ONLY_COMMANDS

    def handle_command(self, msg: Message, now_s: float) -> list[Message]:
        """Answer one command addressed to the camera: its ACK, then any requested message."""
        params = _command_params(msg)
        requester = (msg.get_srcSystem(), msg.get_srcComponent())
        cmd = msg.command
        result, extra = _UNSUPPORTED, []
        if cmd == _CMD_TRACK_POINT:
            x, y, radius, cam_id = params[0], params[1], params[2], params[3]
            if _in_unit(x, y, radius) and self._is_our_camera_id(cam_id):
                self._requests.append(TrackPoint(x, y, radius, now_s, requester))
                result = _ACCEPTED
            else:
                result = _DENIED
        elif cmd == _CMD_TRACK_RECTANGLE:
            x1, y1, x2, y2, cam_id = params[:5]
            if _in_unit(x1, y1, x2, y2) and x1 < x2 and y1 < y2 and self._is_our_camera_id(cam_id):
                rect = TrackRectangle(x1, y1, x2, y2, now_s, requester)
                _x, _y, w_px, h_px = rect.box_px(self.config.resolution_px)
                least = self.config.min_rectangle_side_px
                if w_px < least - 1e-9 or h_px < least - 1e-9:
                    # ACKing it would promise tracking that the tracker then refuses.
                    self.rectangles_too_small += 1
                    _log.warning(
                        "camera: rectangle %.3g×%.3g px is below the %g px minimum side",
                        w_px,
                        h_px,
                        least,
                    )
                    result = _DENIED
                else:
                    self._requests.append(rect)
                    result = _ACCEPTED
            else:
                result = _DENIED
        elif cmd == _CMD_STOP_TRACKING:
            if self._is_our_camera_id(params[0]):
                self._requests.append(StopTracking(now_s, requester))
                result = _ACCEPTED
            else:
                result = _DENIED
        elif cmd == _CMD_REQUEST_CAMERA_INFORMATION:
            result, extra = _ACCEPTED, [self._camera_information(now_s)]
        elif cmd == _CMD_REQUEST_MESSAGE:
            if params[0] == _MSG_CAMERA_INFORMATION:
                result, extra = _ACCEPTED, [self._camera_information(now_s)]
            elif params[0] == _MSG_TRACKING_STATUS:
                result, extra = _ACCEPTED, [self._tracking_status()]
        elif cmd == _CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(params[0], params[1], now_s)
        if result == _DENIED:
            self.commands_denied += 1
            _log.warning("camera: denied %s with params %s from %s", cmd, params, requester)
        elif result == _UNSUPPORTED:
            self.commands_unsupported += 1
        ack = dialect.MAVLink_command_ack_message(
            command=cmd,
            result=result,
            progress=0,
            result_param2=0,
            target_system=requester[0],
            target_component=requester[1],
        )
        return [ack, *extra]

    def due(self, now_s: float) -> list[Message]:
        """Heartbeat and tracking status messages whose time has come."""
        out: list[Message] = []
        if now_s >= self._next_heartbeat_s:
            out.append(heartbeat(MAV_TYPE_CAMERA))
            self._next_heartbeat_s = now_s + self.config.heartbeat_interval_s
        if self.status_interval_s is not None and now_s >= self._next_status_s:
            out.append(self._tracking_status())
            # fixed-rate schedule that never bursts to catch up after a late poll
            nxt = self._next_status_s + self.status_interval_s
            self._next_status_s = nxt if nxt > now_s else now_s + self.status_interval_s
        return out

    # -- helpers ------------------------------------------------------------------------------
    def _is_our_camera_id(self, cam_id: float) -> bool:
        # Target camera id: 0 = all cameras / "this MAVLink camera"; 7..255 = a MAVLink camera
        # component id. 1..6 address cameras attached to an autopilot, never us.
        return cam_id == 0 or cam_id == self.component_id

    def _set_interval(self, msg_id: float, interval_us: float, now_s: float) -> int:
        if msg_id != _MSG_TRACKING_STATUS:
            return _UNSUPPORTED
        if not math.isfinite(interval_us) or interval_us < -1:
            return _DENIED
        if interval_us == -1:
            self.status_interval_s = None
        elif interval_us == 0:
            self.status_interval_s = self.config.default_status_interval_s
        else:
            self.status_interval_s = max(interval_us * 1e-6, self.config.min_status_interval_s)
        self._next_status_s = now_s
        return _ACCEPTED

    def _camera_information(self, now_s: float) -> Message:
        c = self.config
        return dialect.MAVLink_camera_information_message(
            time_boot_ms=self._boot_time_ms(now_s),
            vendor_name=_text_bytes(c.vendor_name, 32),
            model_name=_text_bytes(c.model_name, 32),
            firmware_version=0,
            focal_length=c.focal_length_mm,
            sensor_size_h=c.sensor_size_h_mm,
            sensor_size_v=c.sensor_size_v_mm,
            resolution_h=c.resolution_px[0],
            resolution_v=c.resolution_px[1],
            lens_id=0,
            flags=CAMERA_CAP_FLAGS_TRACKING,
            cam_definition_version=0,
            cam_definition_uri=b"",
            gimbal_device_id=0,
            camera_device_id=0,
        )

    def _tracking_status(self) -> Message:
        s = self.status
        target_data = dialect.CAMERA_TRACKING_TARGET_DATA_IN_STATUS if s.flags else 0
        return dialect.MAVLink_camera_tracking_image_status_message(
            tracking_status=int(s.flags),
            tracking_mode=int(s.mode),
            target_data=target_data,
            point_x=s.point_x,
            point_y=s.point_y,
            radius=s.radius,
            rec_top_x=s.rec_top_x,
            rec_top_y=s.rec_top_y,
            rec_bottom_x=s.rec_bottom_x,
            rec_bottom_y=s.rec_bottom_y,
            camera_device_id=0,
        )


def _command_params(msg: Message) -> tuple[float, ...]:
    """param1..param7 of a COMMAND_LONG, or of a COMMAND_INT (x, y as param5/6, z as 7)."""
    if msg.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_INT:
        return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
