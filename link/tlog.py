"""Telemetry logs (``.tlog``): writing every packet as it passes, and reading them back.

Format (MAVProxy's, read by pymavlink's ``mavutil.mavlink_connection("x.tlog")``, QGC, Mission
Planner): a sequence of records, each

    8-byte big-endian unsigned timestamp, microseconds since the Unix epoch
    + one raw MAVLink 1 or 2 packet, exactly as it went over the wire (signature included)

MAVProxy puts its link number in the two lowest bits of the timestamp, and 3 for packets it
sent itself; pymavlink reads them back as ``msg._link``. :class:`TlogWriter` does the same:
received packets carry 0, sent packets carry 3 (:data:`DIRECTION_SENT`), so a replay can tell
the directions apart. The cost is a timestamp resolution of 4 µs.

Every record is written with one ``write`` and flushed at once, so a process that is killed
leaves a log whose every complete record is readable; :class:`TlogReader` ignores a cut-off last
record.

The writer has no clock of its own: the caller passes ``now_s`` (the link's injected clock) and
the writer adds ``unix_offset_s`` — in the field ``time.time() - time.monotonic()`` taken once
at start — so that the log carries Unix time as other tools expect.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from link.errors import TlogFormatError
from link.mavlink import MavParser, Message, dialect

__all__ = [
    "DIRECTION_RECEIVED",
    "DIRECTION_SENT",
    "TlogReader",
    "TlogRecord",
    "TlogWriter",
    "packet_length",
]

_log = logging.getLogger(__name__)

DIRECTION_RECEIVED = 0
DIRECTION_SENT = 3
_STAMP = struct.Struct(">Q")


def packet_length(buf: bytes | bytearray | memoryview, offset: int = 0) -> int | None:
    """Length in bytes of the MAVLink packet starting at ``buf[offset]``.

    None when ``buf[offset]`` is not a start byte or the header is incomplete.
    """
    if len(buf) - offset < 3:
        return None
    magic = buf[offset]
    if magic == dialect.PROTOCOL_MARKER_V2:
        signed = buf[offset + 2] & dialect.MAVLINK_IFLAG_SIGNED
        return 12 + buf[offset + 1] + (13 if signed else 0)
    if magic == dialect.PROTOCOL_MARKER_V1:
        return 8 + buf[offset + 1]
    return None


class TlogWriter:
    """Appends records to a ``.tlog`` file, flushed after each one.

    Parameters
    ----------
    path : str or Path
        File to create (an existing file is replaced unless ``append``).
    unix_offset_s : float
        Added to the ``now_s`` of each record to give Unix time (see the module notes).
    append : bool
        Append to an existing log instead of replacing it.
    """

    def __init__(self, path: str | Path, unix_offset_s: float = 0.0, append: bool = False) -> None:
        self.path = Path(path)
        self.unix_offset_s = float(unix_offset_s)
        self._f = open(self.path, "ab" if append else "wb")  # noqa: SIM115 - closed in close()
        self.records = 0

    def _record(self, now_s: float, packet: bytes, direction: int) -> bytes:
        """One record's bytes: the stamp (direction in its two low bits), then the packet."""
        usec = max(0, int(round((now_s + self.unix_offset_s) * 1e6)))
        return _STAMP.pack((usec & ~3) | (int(direction) & 3)) + bytes(packet)

    def write(self, now_s: float, packet: bytes, direction: int = DIRECTION_RECEIVED) -> None:
        """Write one packet seen at ``now_s`` (s, the link's clock) in ``direction`` (0 or 3)."""
        self._f.write(self._record(now_s, packet, direction))
        self._f.flush()
        self.records += 1

    def write_many(self, items) -> None:
        """Write ``(now_s, packet, direction)`` records in order, as :meth:`write` would, with one
        write and one flush for them all (the same bytes; one system call instead of one per
        packet, which also lets other threads take the GIL once instead of once a packet)."""
        parts = [self._record(now_s, packet, direction) for now_s, packet, direction in items]
        if not parts:
            return
        self._f.write(b"".join(parts))
        self._f.flush()
        self.records += len(parts)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class TlogRecord:
    """One record of a tlog.

    Attributes
    ----------
    unix_time_s : float
        Record time (s since the Unix epoch, as written; 4 µs resolution).
    direction : int
        The two low timestamp bits: 0 received, 3 sent by the logging program (MAVProxy:
        link number 0–2 or 3 for its own packets).
    packet : bytes
        The raw MAVLink packet.
    message : Message or None
        The decoded message; None if the packet did not decode (bad CRC, unknown id).
    """

    unix_time_s: float
    direction: int
    packet: bytes
    message: Message | None


class TlogReader:
    """Reads a ``.tlog`` record by record (iterate it, or call :meth:`records`).

    The reader decodes each packet with the project dialect. Records whose packet is cut off
    (the writer was killed mid-record) end the iteration; a record whose packet does not start
    with a MAVLink start byte raises :class:`TlogFormatError` (the file is not a tlog).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._data = self.path.read_bytes()
        except OSError as exc:
            raise TlogFormatError(f"cannot read tlog {self.path}: {exc}") from None
        self.truncated = False

    def records(self) -> Iterator[TlogRecord]:
        data = self._data
        offset = 0
        parser = MavParser()
        while offset < len(data):
            if len(data) - offset < 8 + 3:
                self.truncated = True
                _log.warning("%s: last record cut off at byte %d", self.path, offset)
                return
            (usec,) = _STAMP.unpack_from(data, offset)
            length = packet_length(data, offset + 8)
            if length is None:
                raise TlogFormatError(
                    f"{self.path}: byte {offset + 8} is not a MAVLink start byte; "
                    "not a tlog (8-byte timestamp + packet records)"
                )
            end = offset + 8 + length
            if end > len(data):
                self.truncated = True
                _log.warning("%s: last record cut off at byte %d", self.path, offset)
                return
            packet = bytes(data[offset + 8 : end])
            msgs = parser.feed(packet, datagram=True)
            yield TlogRecord(
                unix_time_s=(usec & ~3) * 1e-6,
                direction=usec & 3,
                packet=packet,
                message=msgs[0] if msgs else None,
            )
            offset = end

    def __iter__(self) -> Iterator[TlogRecord]:
        return self.records()

    def messages(self, *types: str) -> Iterator[tuple[float, Message]]:
        """(unix_time_s, message) of every decodable record, optionally only of ``types``."""
        wanted = set(types)
        for rec in self.records():
            if rec.message is not None and (not wanted or rec.message.get_type() in wanted):
                yield rec.unix_time_s, rec.message
