"""The project's one MAVLink vocabulary: an explicit MAVLink 2 dialect, ids, masks and a codec.

Both the link (the companion side) and the simulator's fake autopilot import their messages,
enums and framing from here, so that both speak exactly the same dialect and wire version.

Dialect choice
--------------
``pymavlink.dialects.v20.ardupilotmega`` (exported as :data:`dialect`), imported directly:

* It is a **superset of common.xml** (it includes common, standard and minimal), so every PX4
  message we use is in it — SET_POSITION_TARGET_LOCAL_NED, the gimbal-v2 manager messages,
  CAMERA_INFORMATION, CAMERA_TRACKING_IMAGE_STATUS, COMMAND_ACK, …
* ArduPilot sends dialect messages that ``common`` does not define (MOUNT_STATUS 158 for older
  gimbals, AHRS2, EKF_STATUS_REPORT, …). With ``common`` those would arrive as ``UNKNOWN_<id>``
  and the legacy mount read-back would be impossible.
* Importing the ``v20`` module directly fixes the wire version to MAVLink 2 (needed for signing
  and for message ids > 255) **without** the process-global ``MAVLINK20`` environment variable
  that ``pymavlink.mavutil`` reads at import time (``performance-notes.md``: without it mavutil
  speaks MAVLink 1). Nothing here imports ``mavutil``. MAVLink 1 frames are still *decoded*.

One caveat of pymavlink itself: if ``MAV_IGNORE_CRC`` is set in the environment when the dialect
is imported, CRCs are not checked. The link never sets it; :data:`CRC_CHECKED` says whether the
running process does check them (the bad-input tests assert it).

Codec
-----
:class:`MavParser` turns bytes into messages (robust: random bytes, truncated frames, bad CRCs
and bad signatures become counted rejections, never exceptions); :class:`MavEncoder` turns
messages into bytes for one source (system id, component id), with its own sequence counter and,
when enabled, MAVLink 2 signing. A companion computer that is also a MAVLink camera uses one
parser and two encoders (component 191 and component 100) on one connection.

Examples
--------
>>> enc = MavEncoder(system_id=1, component_id=COMPANION_COMPONENT_ID)
>>> raw = enc.encode(heartbeat(MAV_TYPE_ONBOARD_CONTROLLER))
>>> [m.get_type() for m in MavParser().feed(raw)]
['HEARTBEAT']
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as dialect

__all__ = [
    "AUTOPILOT_COMPONENT_ID",
    "CAMERA_COMPONENT_ID",
    "COMPANION_COMPONENT_ID",
    "CRC_CHECKED",
    "FORCE_ARM_MAGIC",
    "FRAME_BODY_NED",
    "FRAME_LOCAL_NED",
    "GIMBAL_COMPONENT_ID",
    "MAV_TYPE_CAMERA",
    "MAV_TYPE_GCS",
    "MAV_TYPE_GIMBAL",
    "MAV_TYPE_ONBOARD_CONTROLLER",
    "MAV_TYPE_QUADROTOR",
    "SIGNING_EPOCH_UNIX_S",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "Message",
    "MavEncoder",
    "MavParser",
    "ParserStats",
    "SigningKeyError",
    "TypeMask",
    "dialect",
    "heartbeat",
    "load_signing_key",
    "signing_timestamp",
    "velocity_yaw_rate_setpoint",
]

_log = logging.getLogger(__name__)

#: A decoded pymavlink message object (``dialect.MAVLink_message`` subclass).
Message = dialect.MAVLink_message

CRC_CHECKED: bool = not dialect.MAVLINK_IGNORE_CRC

# Component ids [minimal.xml MAV_COMPONENT; devguide mavlink_id_assignment.md]
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
CAMERA_COMPONENT_ID = 100  # MAV_COMP_ID_CAMERA (the camera-tracking component)
GIMBAL_COMPONENT_ID = 154  # MAV_COMP_ID_GIMBAL
COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

# MAV_TYPE values used in heartbeats [minimal.xml]
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GIMBAL = 26
MAV_TYPE_CAMERA = 30

# MAV_FRAME values accepted for SET_POSITION_TARGET_LOCAL_NED by both PX4 and ArduPilot Copter
# (PX4 accepts only 1 and 8; ArduPilot 1, 7, 8, 9) [mavlink-reference.md §1.7, §2.2].
FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8

#: MAV_CMD_COMPONENT_ARM_DISARM param2 value that forces arming/disarming. The link never sends
#: it; the fake autopilot can recognise (and refuse) it.
FORCE_ARM_MAGIC = 21196

#: Start of the MAVLink 2 signing clock: 2015-01-01T00:00:00Z as Unix seconds [devguide signing].
SIGNING_EPOCH_UNIX_S = 1420070400


class TypeMask(enum.IntFlag):
    """POSITION_TARGET_TYPEMASK bits of SET_POSITION_TARGET_* — a set bit means *ignore*.

    [common.xml POSITION_TARGET_TYPEMASK]
    """

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048

    @classmethod
    def position_ignored(cls, mask: int) -> bool:
        """All of x, y, z ignored."""
        bits = cls.X_IGNORE | cls.Y_IGNORE | cls.Z_IGNORE
        return int(mask) & bits == bits

    @classmethod
    def velocity_ignored(cls, mask: int) -> bool:
        """All of vx, vy, vz ignored."""
        bits = cls.VX_IGNORE | cls.VY_IGNORE | cls.VZ_IGNORE
        return int(mask) & bits == bits

    @classmethod
    def acceleration_ignored(cls, mask: int) -> bool:
        """All of afx, afy, afz ignored."""
        bits = cls.AX_IGNORE | cls.AY_IGNORE | cls.AZ_IGNORE
        return int(mask) & bits == bits


#: Velocity (vx, vy, vz) + yaw rate, everything else ignored: X|Y|Z|AX|AY|AZ|YAW = 1479
#: (0x5C7). The mask both PX4 and ArduPilot Copter document for velocity control with a yaw
#: rate [AP wiki copter-commands-in-guided-mode; MAVSDK offboard_impl.cpp]. The yaw rate must
#: always be present: ArduPilot resets to its default auto-yaw when both yaw fields are ignored.
TYPE_MASK_VELOCITY_YAW_RATE = int(
    TypeMask.X_IGNORE
    | TypeMask.Y_IGNORE
    | TypeMask.Z_IGNORE
    | TypeMask.AX_IGNORE
    | TypeMask.AY_IGNORE
    | TypeMask.AZ_IGNORE
    | TypeMask.YAW_IGNORE
)
assert TYPE_MASK_VELOCITY_YAW_RATE == 1479


def heartbeat(
    mav_type: int,
    autopilot: int = dialect.MAV_AUTOPILOT_INVALID,
    base_mode: int = 0,
    custom_mode: int = 0,
    system_status: int = dialect.MAV_STATE_ACTIVE,
) -> Message:
    """A HEARTBEAT message (``mavlink_version`` 3 as the libraries send it).

    Components that are not autopilots (companion, camera) send ``autopilot =
    MAV_AUTOPILOT_INVALID`` (8), their real ``type`` and base/custom mode 0 [devguide heartbeat].
    """
    return dialect.MAVLink_heartbeat_message(
        type=int(mav_type),
        autopilot=int(autopilot),
        base_mode=int(base_mode),
        custom_mode=int(custom_mode),
        system_status=int(system_status),
        mavlink_version=3,
    )


def velocity_yaw_rate_setpoint(
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    vn_mps: float,
    ve_mps: float,
    vd_mps: float,
    yaw_rate_rads: float,
) -> Message:
    """SET_POSITION_TARGET_LOCAL_NED with velocity (NED, m/s) + yaw rate (rad/s, + clockwise).

    Frame ``MAV_FRAME_LOCAL_NED`` (1), type_mask :data:`TYPE_MASK_VELOCITY_YAW_RATE` (1479);
    ignored fields are sent as 0. Raises ``ValueError`` for a non-finite value (the autopilots
    would drop or "stop" on it, which is never what the caller meant).
    """
    values = (vn_mps, ve_mps, vd_mps, yaw_rate_rads)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"setpoint values must be finite, got {values}")
    return dialect.MAVLink_set_position_target_local_ned_message(
        time_boot_ms=int(time_boot_ms) & 0xFFFFFFFF,
        target_system=int(target_system),
        target_component=int(target_component),
        coordinate_frame=FRAME_LOCAL_NED,
        type_mask=TYPE_MASK_VELOCITY_YAW_RATE,
        x=0.0,
        y=0.0,
        z=0.0,
        vx=float(vn_mps),
        vy=float(ve_mps),
        vz=float(vd_mps),
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=0.0,
        yaw_rate=float(yaw_rate_rads),
    )


# --------------------------------------------------------------------------------------------
# Signing
# --------------------------------------------------------------------------------------------


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (missing, empty, unreadable)."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 secret key stored in ``path``.

    Accepted file contents (checked in this order):

    * exactly 32 bytes → the raw key;
    * 64 hexadecimal characters (surrounding whitespace ignored) → the key in hex;
    * any other non-empty text → ``SHA-256(passphrase)`` of the stripped text, which is how
      MAVProxy's ``signing setup PASSPHRASE`` and the ArduPilot wiki derive a key.

    Raises
    ------
    SigningKeyError
        The file does not exist, cannot be read, or is empty.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key file {path}: {exc}") from None
    if len(data) == 32:
        return data
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"signing key file {path} holds {len(data)} binary bytes; a raw key is exactly 32"
        ) from None
    if not text:
        raise SigningKeyError(f"signing key file {path} is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink 2 signing timestamp: 10 µs ticks since 2015-01-01 UTC for a Unix time (s)."""
    return max(0, int((float(unix_time_s) - SIGNING_EPOCH_UNIX_S) * 100_000))


# MAVLink messages ArduPilot accepts unsigned on any channel (radio modems cannot sign)
# [AP src GCS_Signing.cpp]; the link does the same and nothing else.
_UNSIGNED_ALLOWED_IDS = frozenset(
    {dialect.MAVLINK_MSG_ID_RADIO_STATUS, dialect.MAVLINK_MSG_ID_RADIO}
)


class _NullFile:
    """pymavlink's MAVLink object wants a file; the codec returns bytes instead."""

    def write(self, buf: bytes) -> None:  # pragma: no cover - never called
        raise RuntimeError("MavEncoder returns bytes; it never writes")


def _enable_signing(
    mav: dialect.MAVLink,
    key: bytes,
    timestamp_10us: int,
    link_id: int,
    sign_outgoing: bool,
    allow_unsigned: Callable[[int], bool] | None,
) -> None:
    if len(key) != 32:
        raise SigningKeyError(f"a MAVLink 2 signing key has 32 bytes, got {len(key)}")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"signing link id must be 0..255, got {link_id}")
    mav.signing.secret_key = bytes(key)
    mav.signing.timestamp = int(timestamp_10us)
    mav.signing.link_id = int(link_id)
    mav.signing.sign_outgoing = bool(sign_outgoing)
    policy = allow_unsigned or (lambda msg_id: msg_id in _UNSIGNED_ALLOWED_IDS)
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: bool(policy(msg_id))


class MavEncoder:
    """Encodes messages for one MAVLink source (system id, component id).

    Each encoder keeps its own packet sequence number (as MAVLink wants per component).

    Parameters
    ----------
    system_id : int
        Source system id, 1..255.
    component_id : int
        Source component id, 1..255 (191 companion, 100 camera, 1 autopilot).
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        if not (1 <= int(system_id) <= 255 and 1 <= int(component_id) <= 255):
            raise ValueError(f"system/component id must be 1..255, got {system_id}/{component_id}")
        self._mav = dialect.MAVLink(_NullFile(), int(system_id), int(component_id))

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @property
    def component_id(self) -> int:
        return self._mav.srcComponent

    @property
    def signing(self) -> bool:
        """Whether outgoing packets are signed."""
        return bool(self._mav.signing.sign_outgoing)

    def enable_signing(self, key: bytes, timestamp_10us: int, link_id: int = 0) -> None:
        """Sign every packet from now on (MAVLink 2 signing, SHA-256, 32-byte key).

        ``timestamp_10us`` is the starting signing time (:func:`signing_timestamp`); pymavlink
        advances it by one tick per packet, so it never goes backwards.
        """
        _enable_signing(self._mav, key, timestamp_10us, link_id, True, None)

    def advance_signing_clock(self, timestamp_10us: int) -> None:
        """Move the signing timestamp forward to ``timestamp_10us`` (never backwards).

        pymavlink only adds one tick per packet; without this the timestamp would fall behind
        real time during a long session and a peer that restarts would reject the stream as
        more than a minute old.
        """
        self._mav.signing.timestamp = max(self._mav.signing.timestamp, int(timestamp_10us))

    def encode(self, msg: Message) -> bytes:
        """The wire bytes of ``msg`` from this source; advances the sequence number."""
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._mav.total_packets_sent += 1
        return buf


@dataclass
class ParserStats:
    """Counters of what a :class:`MavParser` saw. All counts since creation.

    Attributes
    ----------
    messages : int
        Messages decoded and accepted.
    skipped_bytes : int
        Bytes discarded while looking for a frame start (noise, or the first byte of a frame
        that failed its CRC, after which the parser re-scans from the next byte).
    bad_frames : int
        Frames whose CRC, length or header was wrong (or that a datagram cut short).
    unknown : int
        Well-framed messages whose id is not in the dialect (dropped).
    signature_rejected : int
        Frames rejected because signing is on and they were unsigned or wrongly signed (or
        replayed).
    signature_rejected_by_id : dict[int, int]
        The same, per message id (e.g. how many COMMAND_LONG were rejected).
    """

    messages: int = 0
    skipped_bytes: int = 0
    bad_frames: int = 0
    unknown: int = 0
    signature_rejected: int = 0
    signature_rejected_by_id: dict[int, int] = field(default_factory=dict)


_V1, _V2 = dialect.PROTOCOL_MARKER_V1, dialect.PROTOCOL_MARKER_V2
_SIGNED = dialect.MAVLINK_IFLAG_SIGNED


class _VerifyFirstMAVLink(dialect.MAVLink):
    """pymavlink's MAVLink object with the signature check done in the safe order.

    pymavlink 2.4.50 ``MAVLink.check_signature`` stores a stream's timestamp *before* it
    checks the signature, so one forged packet that copies a ground station's (link id,
    system, component) with a timestamp far ahead makes every genuine packet of that stream a
    "replay" until the genuine clock catches up (a denial of service). Here the signature is
    verified first; only an authentic packet moves the stream's timestamp (and our own
    signing time) forward. The rules are otherwise those of the devguide's message_signing.md:
    per (link id, system, component) timestamps must increase; a new stream may be at most
    one minute (6,000,000 ticks of 10 µs) behind our time.
    """

    _NEW_STREAM_SLACK_10US = 6000 * 1000

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803 - pymavlink's names
        signing = self.signing
        key = signing.secret_key
        if key is None:
            return False
        # trailer: link id (1 B), timestamp (6 B little-endian), signature (6 B)
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        expected = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False  # forged or corrupted: it must not touch any stream's state
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # a replay (or a duplicate) of this stream
        elif timestamp + self._NEW_STREAM_SLACK_10US < signing.timestamp:
            return False  # a new stream that starts more than a minute in the past
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


class MavParser:
    """Incremental, robust MAVLink 1/2 parser for a byte stream or for datagrams.

    Framing is done here (pymavlink only decodes a complete frame): find a start byte, read the
    length from the header, wait for the whole frame, decode it. A frame that fails to decode
    (bad CRC, bad length, bad header) costs only its start byte — the parser re-scans from the
    next byte, as the MAVLink C library does, so a truncated frame never swallows the good
    frame that follows it. :meth:`feed` never raises for any input; everything rejected is
    counted in :attr:`stats`.

    With signing enabled (:meth:`enable_signing`), unsigned, wrongly signed and replayed frames
    are rejected and counted unless the allow-unsigned policy lets that message id through
    (default: RADIO_STATUS and RADIO only, as ArduPilot does). The signature is verified before
    any replay state is updated, so a forged frame cannot block a genuine stream
    (:class:`_VerifyFirstMAVLink`).
    """

    def __init__(self) -> None:
        self._mav = _VerifyFirstMAVLink(_NullFile(), 0, 0)
        self._buf = bytearray()
        self.stats = ParserStats()

    @property
    def signing(self) -> bool:
        """Whether incoming packets must be signed."""
        return self._mav.signing.secret_key is not None

    def enable_signing(
        self,
        key: bytes,
        timestamp_10us: int,
        allow_unsigned: Callable[[int], bool] | None = None,
    ) -> None:
        """Require signed packets from now on.

        Parameters
        ----------
        key : bytes
            The 32-byte secret.
        timestamp_10us : int
            Local signing time (:func:`signing_timestamp`); a *new* stream whose timestamp is
            more than one minute older than this is rejected (replay protection).
        allow_unsigned : callable(msg_id) -> bool, optional
            Which message ids may pass unsigned (default RADIO_STATUS/RADIO).
        """
        _enable_signing(self._mav, key, timestamp_10us, 0, False, allow_unsigned)

    def advance_signing_clock(self, timestamp_10us: int) -> None:
        """Move the local signing time forward (the reference for "a new stream more than one
        minute old"); never backwards."""
        self._mav.signing.timestamp = max(self._mav.signing.timestamp, int(timestamp_10us))

    def feed(self, data: bytes | bytearray | memoryview, datagram: bool = False) -> list[Message]:
        """Parse ``data`` (any length, any content) and return the complete messages in it.

        Parameters
        ----------
        data : bytes
            The next bytes of the stream, or one whole datagram.
        datagram : bool
            True when ``data`` is one UDP datagram: MAVLink never splits a frame across
            datagrams, so an incomplete frame at its end is discarded instead of waiting for
            bytes that belong to the next datagram.
        """
        buf = self._buf
        buf += data
        out: list[Message] = []
        i, n = 0, len(buf)
        stats = self.stats
        while i < n:
            b = buf[i]
            if b != _V2 and b != _V1:
                j2, j1 = buf.find(_V2, i), buf.find(_V1, i)
                j = min(j for j in (j2, j1, n) if j >= 0)
                stats.skipped_bytes += j - i
                i = j
                continue
            if n - i < 3:
                break
            if b == _V2:
                flags = buf[i + 2]
                if flags & ~_SIGNED:
                    stats.bad_frames += 1
                    stats.skipped_bytes += 1
                    i += 1
                    continue
                length = 12 + buf[i + 1] + (13 if flags & _SIGNED else 0)
            else:
                length = 8 + buf[i + 1]
            if n - i < length:
                break
            frame = buf[i : i + length]
            try:
                msg = self._mav.decode(frame)
            except dialect.MAVError as exc:
                if "signature" in str(exc):
                    # The CRC was right (it is checked first), so the framing is right: drop
                    # the whole frame and count it.
                    stats.signature_rejected += 1
                    msg_id = _frame_msg_id(bytes(frame))
                    if msg_id is not None:
                        by_id = stats.signature_rejected_by_id
                        by_id[msg_id] = by_id.get(msg_id, 0) + 1
                    i += length
                else:
                    stats.bad_frames += 1
                    stats.skipped_bytes += 1
                    i += 1
                continue
            except Exception as exc:  # noqa: BLE001 - the parser must survive any input
                _log.debug("undecodable frame skipped: %s", exc)
                stats.bad_frames += 1
                stats.skipped_bytes += 1
                i += 1
                continue
            i += length
            if msg.get_msgId() == dialect.MAVLINK_MSG_ID_UNKNOWN:
                stats.unknown += 1
                continue
            stats.messages += 1
            out.append(msg)
        if datagram and i < n:
            stats.bad_frames += 1
            stats.skipped_bytes += n - i
            i = n
        del buf[:i]
        return out

    def feed_all(self, chunks: Iterable[bytes]) -> list[Message]:
        """:meth:`feed` every chunk in turn; all messages in order."""
        out: list[Message] = []
        for chunk in chunks:
            out.extend(self.feed(chunk))
        return out


def _frame_msg_id(frame: bytes) -> int | None:
    """Message id from the header of a raw MAVLink 1/2 frame (None if too short)."""
    if len(frame) >= 10 and frame[0] == _V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == _V1:
        return frame[5]
    return None
