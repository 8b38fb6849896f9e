"""One status record per tick, and the JSON-lines log they are written to.

A :class:`StatusRecord` holds everything a tick of the follow loop saw and decided: inputs
(frame, tracker result, telemetry), estimates (fix, filter), decisions (state, reason,
actions), commands, and timings. Logs, plots, replay and tests all read this one record.

The log is JSON lines: one record per line, UTF-8, no NaN (non-finite numbers are written as
``null``). The writer appends each line with a single ``os.write`` of the whole line on a file
opened ``O_APPEND`` — no user-space buffer holds half a record, so a killed process leaves at
most one torn line, the last. The reader skips a torn last line and says so; a damaged line
anywhere else is an error. A writer reopening a log first cuts a torn tail off.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import pathlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "SCHEMA_VERSION",
    "StatusLogError",
    "StatusRecord",
    "StatusWriter",
    "StatusLog",
    "read_status",
]

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1


class StatusLogError(ValueError):
    """A status log that cannot be read (damaged line other than a torn last one)."""


Vec = tuple[float, ...]


@dataclass(frozen=True)
class StatusRecord:
    """Everything one tick saw and decided. Units in the names; angles in radians; NED frame.

    Fields that did not apply this tick are ``None`` (e.g. no frame, no fix).
    """

    t_s: float  # the tick's time (injected clock)
    frame_index: int | None = None
    frame_time_s: float | None = None
    new_frame: bool = False  # a frame was processed this tick
    frame_age_s: float | None = None  # time since the latest processed frame
    # tracker
    box: Vec | None = None  # x, y, w, h (px, 0-based top-left)
    confidence: float | None = None
    score: float | None = None
    # geometry
    fix_valid: bool = False
    fix_method: str = "none"
    fix_pos_ne_m: Vec | None = None
    fix_range_m: float | None = None
    bearing_err_rad: float | None = None
    elevation_err_rad: float | None = None
    # estimator
    est_valid: bool = False
    est_pos_ne_m: Vec | None = None
    est_vel_ne_mps: Vec | None = None
    est_pos_std_m: float | None = None
    est_update: str = "none"  # init | accepted | rejected | reset_after_rejects | stale | none
    est_nis: float | None = None
    est_rejected_total: int = 0
    # vehicle
    vehicle_pos_ned_m: Vec | None = None
    vehicle_yaw_rad: float | None = None
    height_agl_m: float | None = None
    gimbal_pitch_rad: float | None = None
    vehicle_mode: str = ""
    follow_mode_active: bool = False
    airborne: bool = False
    telemetry_age_s: float | None = None
    # decisions
    state: str = "idle"
    reason: str = ""
    output: str = "none"
    request_follow_mode: bool = False
    release: bool = False
    request_mode: str | None = None
    statustext: str | None = None
    # commands sent
    cmd_vel_ned_mps: Vec | None = None
    cmd_yaw_rate_rads: float | None = None
    cmd_gimbal_pitch_rad: float | None = None
    limited: tuple[str, ...] = ()
    pid: dict[str, dict[str, float]] = field(default_factory=dict)
    # timings of the tick's stages (ms), e.g. {"track": 6.1, "estimate": 0.2, "total": 7.4}
    timings_ms: dict[str, float] = field(default_factory=dict)
    schema: int = SCHEMA_VERSION

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples → lists, non-finite floats → None, numpy scalars → Python)."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StatusRecord:
        """Inverse of :meth:`to_dict`. Keys this version does not know (a newer writer) are dropped."""
        if not isinstance(data, dict) or "t_s" not in data:
            raise StatusLogError(f"a status record must be an object with 't_s', got {data!r:.80}")
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for k, v in data.items():
            if k not in known:
                continue
            if isinstance(v, list):
                v = tuple(v)
            kwargs[k] = v
        return cls(**kwargs)


def _jsonable(v: Any) -> Any:
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if hasattr(v, "tolist"):  # numpy arrays and scalars
        return _jsonable(v.tolist())
    if hasattr(v, "value"):  # enums
        return _jsonable(v.value)
    raise TypeError(f"cannot write {type(v).__name__} to the status log")


class StatusWriter:
    """Appends status records to a JSON-lines file, one whole line per ``os.write``.

    Parameters
    ----------
    path : path-like
        The log file; created if missing, appended to otherwise (a torn tail is cut first).
    fsync : bool
        Also ``fsync`` after every line (survives power loss, costs a disk flush per tick).
    """

    def __init__(self, path: str | pathlib.Path, fsync: bool = False) -> None:
        self.path = pathlib.Path(path)
        self._fsync = fsync
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise StatusLogError(f"cannot open status log {self.path}: {exc.strerror}") from exc
        self._cut_torn_tail()
        self.lines_written = 0

    def _cut_torn_tail(self) -> None:
        size = os.fstat(self._fd).st_size
        if size == 0:
            return
        os.lseek(self._fd, size - 1, os.SEEK_SET)
        if os.read(self._fd, 1) == b"\n":
            return
        # Find the last newline and truncate after it.
        chunk = 65536
        pos = size
        keep = 0
        while pos > 0:
            start = max(0, pos - chunk)
            os.lseek(self._fd, start, os.SEEK_SET)
            data = os.read(self._fd, pos - start)
            nl = data.rfind(b"\n")
            if nl >= 0:
                keep = start + nl + 1
                break
            pos = start
        log.warning("status log %s ended in a torn line (%d bytes); cut it off before appending",
                    self.path, size - keep)
        os.ftruncate(self._fd, keep)

    def write(self, record: StatusRecord | dict[str, Any]) -> None:
        """Append one record as one line."""
        if self._fd < 0:
            raise StatusLogError(f"status log {self.path} is closed")
        data = record.to_dict() if isinstance(record, StatusRecord) else _jsonable(record)
        line = (json.dumps(data, allow_nan=False, separators=(",", ":"), ensure_ascii=False) + "\n").encode()
        view = memoryview(line)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        if self._fsync:
            os.fsync(self._fd)
        self.lines_written += 1

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> StatusWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class StatusLog:
    """What :func:`read_status` found: the records and whether a torn last line was skipped."""

    records: list[StatusRecord]
    torn_tail: bool
    torn_bytes: int = 0


def _iter_lines(path: pathlib.Path) -> Iterator[tuple[int, bytes, bool]]:
    with path.open("rb") as f:
        for number, raw in enumerate(f, start=1):
            yield number, raw, raw.endswith(b"\n")


def read_status(path: str | pathlib.Path) -> StatusLog:
    """Read a status log.

    A last line without its newline (a process killed while writing) is skipped with a
    warning and reported in ``torn_tail``; a damaged line elsewhere raises.

    Raises
    ------
    StatusLogError
        A line before the last is not a valid record, or the file cannot be read.
    """
    p = pathlib.Path(path)
    records: list[StatusRecord] = []
    torn, torn_bytes = False, 0
    try:
        for number, raw, complete in _iter_lines(p):
            if not complete:
                torn, torn_bytes = True, len(raw)
                log.warning("status log %s: skipped a torn last line %d (%d bytes)", p, number, len(raw))
                break
            text = raw.strip()
            if not text:
                continue
            try:
                records.append(StatusRecord.from_dict(json.loads(text)))
            except (ValueError, TypeError) as exc:
                raise StatusLogError(f"{p}: line {number} is not a status record: {exc}") from exc
    except OSError as exc:
        raise StatusLogError(f"cannot read status log {p}: {exc.strerror}") from exc
    return StatusLog(records, torn, torn_bytes)
