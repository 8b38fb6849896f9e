"""Offline replay of a recorded flight: tracker, estimator, controller and state machine again.

A run folder (:mod:`follow.recording`) holds the camera frames (``raw.*``), every MAVLink packet
(``flight.tlog``) and one status record per tick (``status.jsonl``). :func:`replay` re-runs the
application on them tick by tick: each recorded tick becomes one :meth:`FollowApp.step` (a tick
with a frame, at its recorded frame time and time) or :meth:`FollowApp.tick`, and a
:class:`~follow.replay_vehicle.RecordedVehicle` hands the application the recorded telemetry at
the recorded times. :func:`compare` then sets the replay's decisions against the flight's, tick
by tick.

Exactness. With the same frames, configuration and tracker the replay computes the same
commands as the flight. Two inputs can be lossy: the video (``raw.mp4`` is mp4v; a lossless
``raw.avi``/``raw.mkv`` is preferred when present) and the tlog's timestamps (4 µs resolution).
The second is undone where the status log names the exact time (tick times, frame times and the
ATTITUDE receive times ``t_s − telemetry_age_s``): a tlog time within its quantisation window of
such a time is replaced by it (:func:`snap_times`).

Foreign logs (a video and an autopilot log from another tool) are replayed through the same loop
with ticks made from the video's frame times; see :mod:`follow.foreign_logs`.

Speed. The replaying thread runs only the application and the recorded vehicle; the video is
decoded ahead and the annotated video drawn and encoded behind on worker threads
(:mod:`follow.replay_video`, bounded queues, no frame kept), with the same outputs as on one
thread (``threaded=False``). :attr:`ReplayResult.timing` and
:meth:`ReplayResult.stage_ms_per_frame` say where the time went.

Damaged input is replayed as far as it goes, each problem said in ``notes``: see
:func:`load_run` (status lines that do not parse or do not fit, a torn tail, a cut tlog, an
unreadable video among several) and :func:`replay` (a video that ends early).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import pathlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from follow.config import ConfigError, FollowConfig, config_from_dict, default_config_toml
from follow.recording import json_safe
from follow.replay_vehicle import RecordedPacket, RecordedVehicle, _setpoints
from follow.replay_video import AnnotatedVideoWriter, FrameReader, VideoIOError
from follow.status import SCHEMA_VERSION, StatusLogError, StatusRecord, StatusWriter

__all__ = [
    "Comparison",
    "RecordedRun",
    "ReplayError",
    "ReplayOptions",
    "ReplayResult",
    "Tick",
    "compare",
    "compare_setpoints",
    "load_run",
    "merge_config",
    "read_status_lenient",
    "record_problem",
    "replay",
    "snap_times",
    "video_problem",
    "write_annotated_video",
    "write_outputs",
]

log = logging.getLogger(__name__)

#: Video files looked for in a run folder, best first (lossless before mp4v).
VIDEO_NAMES = ("raw.avi", "raw.mkv", "raw.mp4")
#: Command differences at or below this count as equal (float noise).
EXACT_TOL = 1e-9
_TLOG_QUANTUM_S = 4e-6


class ReplayError(ValueError):
    """Input that cannot be replayed (missing or unreadable files, bad options)."""


@dataclass(frozen=True)
class Tick:
    """One tick to replay: a frame (``frame_index`` not None) or a tick between frames.

    ``flight`` is the status record of the same tick in flight (None for foreign logs).
    """

    t_s: float
    frame_index: int | None
    frame_time_s: float | None
    flight: StatusRecord | None = None


@dataclass
class RecordedRun:
    """Everything a replay needs, read from a run folder (or built from foreign logs).

    Attributes
    ----------
    folder : Path or None
    ticks : list of Tick
    packets : list of RecordedPacket
        Received packets, link clock.
    flight_sent : list
        (t_s, packet) the link sent in flight (tlog direction 3), link clock.
    video_path : Path
    config_text : str
        The run's configuration as TOML ("" = defaults).
    tracker : str
    tracker_params : dict
    clock_offset_s : float
        tlog time − link-clock time (s).
    notes : list of str
        What was wrong or assumed in the input (shown to the user, kept in the summary).
    foreign : bool
        Not a run folder of ours (no flight decisions to compare against).
    """

    folder: pathlib.Path | None
    ticks: list[Tick]
    packets: list[RecordedPacket]
    flight_sent: list[tuple[float, bytes]]
    video_path: pathlib.Path
    config_text: str = ""
    tracker: str = "kaot"
    tracker_params: dict = field(default_factory=dict)
    clock_offset_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    foreign: bool = False
    fps: float | None = None


@dataclass(frozen=True)
class ReplayOptions:
    """What-if overrides.

    Attributes
    ----------
    tracker : str or None
        Tracker registry name (None: the run's).
    config_toml : str or None
        TOML merged over the run's configuration (only the keys it names change).
    box : (x, y, w, h) or None
        Start box (px) on the first replayed frame; the flight's selections are then ignored.
    frames : (start, stop) or None
        Frame range, Python slice style (either may be None).
    """

    tracker: str | None = None
    config_toml: str | None = None
    box: tuple[float, float, float, float] | None = None
    frames: tuple[int | None, int | None] | None = None


@dataclass
class ReplayResult:
    """What a replay produced (in memory; no frames are kept).

    Attributes
    ----------
    ticks, records : list
        The replayed ticks and the replay's status record of each.
    wall_s : float
        Seconds the replay loop took (``perf_clock``), decoding and — with an annotated
        video — encoding included.
    span_s : float
        Recorded seconds replayed.
    annotated_video : Path or None
        The annotated video written while replaying (``frames_written`` frames).
    timing : dict
        Seconds per part of the replay on the replaying thread (``perf_clock``): set-up
        (tracker, application, first frame), loop, telemetry (``poll_s``), the application's
        step (``step_s``), waiting for the decoder (``frame_wait_s``), for room in the
        encoder's queue (``video_wait_s``) and for its last frames (``video_close_s``),
        progress reporting.
    worker_busy_s : dict
        Seconds the decoder and encoder threads spent in OpenCV (``time.perf_counter``,
        not ``perf_clock``: shown, never written to the outputs).
    """

    ticks: list[Tick]
    records: list[StatusRecord]
    config: FollowConfig
    tracker: str
    wall_s: float
    span_s: float
    notes: list[str]
    vehicle: RecordedVehicle
    stopped_early: str | None = None
    annotated_video: pathlib.Path | None = None
    frames_written: int = 0
    timing: dict = field(default_factory=dict)
    worker_busy_s: dict = field(default_factory=dict)
    perf_clock: Callable[[], float] = time.perf_counter
    threaded: bool = True

    @property
    def speed_factor(self) -> float:
        """Recorded seconds replayed per wall-clock second of the replay loop."""
        return self.span_s / self.wall_s if self.wall_s > 0 else math.inf

    def stage_ms_per_frame(self) -> dict[str, float]:
        """Mean milliseconds per replayed frame of each stage: the replaying thread's parts
        (``timing``), the application's own stages (the records' ``timings_ms``: tracker,
        geometry, estimate, control) and the worker threads' busy time."""
        n = max(1, sum(1 for t in self.ticks if t.frame_index is not None))
        out: dict[str, float] = {}
        for k in ("poll_s", "step_s", "frame_wait_s", "video_wait_s", "video_close_s", "progress_s"):
            if k in self.timing:
                out[k[:-2]] = 1000.0 * self.timing[k] / n
        app: dict[str, float] = {}
        for r in self.records:
            for k, v in (r.timings_ms or {}).items():
                if v is not None and math.isfinite(v):
                    app[k] = app.get(k, 0.0) + float(v)
        for k, v in app.items():
            out[f"app.{k}"] = v / n
        for k, v in self.worker_busy_s.items():
            out[f"worker.{k[:-2]}"] = 1000.0 * v / n
        return out


# ---------------------------------------------------------------------------------------------
# reading a run folder


def merge_config(base_toml: str, override_toml: str | None, source: str = "--config") -> FollowConfig:
    """The run's configuration with the sections/keys of ``override_toml`` replaced."""
    from follow.config import _toml_module

    tomllib = _toml_module()
    try:
        base = tomllib.loads(base_toml) if base_toml else {}
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"the run's config.toml is not valid TOML: {exc}") from exc
    if override_toml:
        try:
            over = tomllib.loads(override_toml)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
        for section, table in over.items():
            if isinstance(table, dict) and isinstance(base.get(section), dict):
                base[section] = {**base[section], **table}
            else:
                base[section] = table
    return config_from_dict(base)


def read_tlog_packets(path: pathlib.Path, notes: list[str]):
    """(received, sent) packets of a tlog as ([(unix_s, bytes)], [(unix_s, bytes)]); what is
    readable before a cut-off or damaged record, with a note."""
    from link.errors import TlogFormatError
    from link.tlog import DIRECTION_SENT, TlogReader

    try:
        reader = TlogReader(path)
    except TlogFormatError as exc:
        raise ReplayError(str(exc)) from None
    received, sent = [], []
    try:
        for rec in reader:
            (sent if rec.direction == DIRECTION_SENT else received).append((rec.unix_time_s, rec.packet))
    except TlogFormatError as exc:
        if not received and not sent:
            raise ReplayError(str(exc)) from None
        notes.append(f"tlog damaged: {exc}; using the {len(received) + len(sent)} records before it")
    if reader.truncated:
        notes.append(f"tlog {path.name} ends in a cut-off record (the recorder was killed?); "
                     f"using the {len(received) + len(sent)} complete records")
    if not received:
        raise ReplayError(f"{path}: no packets from the vehicle in the tlog; nothing to replay")
    return received, sent


def snap_times(times: Sequence[float], exact: Sequence[float],
               slack_s: float = 0.0) -> tuple[list[float], int]:
    """Replace each tlog time by the nearest exact time from ``exact`` in its quantisation
    window ``[t − 0.5 µs, t + 4.5 µs)`` (the writer rounds to 1 µs, then clears the two low
    bits), widened by ``slack_s`` on both sides (an estimated clock offset); times without one
    stay. Returns (times, how many were snapped)."""
    ex = np.unique(np.asarray([e for e in exact if e is not None and math.isfinite(e)], dtype=np.float64))
    out = list(times)
    if ex.size == 0:
        return out, 0
    t = np.asarray(times, dtype=np.float64)
    lo_edge = t - 0.5e-6 - slack_s
    hi_edge = t + _TLOG_QUANTUM_S + 0.5e-6 + slack_s
    j0 = np.searchsorted(ex, lo_edge, side="left")
    n = 0
    for i in range(len(out)):
        best = None
        j = j0[i]
        centre = t[i] + 0.5 * _TLOG_QUANTUM_S
        while j < ex.size and ex[j] < hi_edge[i]:
            if best is None or abs(ex[j] - centre) < abs(best - centre):
                best = float(ex[j])
            j += 1
        if best is not None:
            out[i] = best
            n += 1
    return out, n


def _lockstep_poll_times(records: Sequence[StatusRecord], opts: dict) -> list[float]:
    """The link-clock times of a lock-step run's polls between frames (``follow.lockstep``:
    ``frame_time + j / (fps × polls_per_frame)``, j = 1 … polls_per_frame), computed as the
    runner computes them; none if the summary's options are not a lock-step run's. A
    pipelined run's decision interpolates the telemetry between such polls, so their exact
    times matter for an exact replay."""
    fps, ppf = opts.get("fps"), opts.get("polls_per_frame")
    if not (isinstance(fps, (int, float)) and isinstance(ppf, int) and fps > 0 and 1 <= ppf <= 100):
        return []
    dt = 1.0 / (fps * ppf)
    bases = sorted({r.frame_time_s for r in records if r.frame_time_s is not None
                    and math.isfinite(r.frame_time_s)})
    return [b + j * dt for b in bases for j in range(1, ppf + 1)]


def _attitude_times(records: Sequence[StatusRecord]) -> list[float]:
    return [r.t_s - r.telemetry_age_s for r in records
            if r.telemetry_age_s is not None and math.isfinite(r.telemetry_age_s)]


def estimate_clock_offset(records: Sequence[StatusRecord], tlog_attitude: Sequence[tuple[float, float]]) -> float | None:
    """tlog time − link-clock time, found by matching the status log's ATTITUDE receive times
    (``t_s − telemetry_age_s``) with the tlog's ATTITUDE records ``(time, yaw)``. Where a
    regular stream matches at several offsets, the one whose yaw agrees with the records'
    ``vehicle_yaw_rad`` wins. None if no offset matches."""
    recs = [r for r in records if r.telemetry_age_s is not None and math.isfinite(r.telemetry_age_s)]
    if not recs or not tlog_attitude:
        return None
    order = np.argsort([t for t, _ in tlog_attitude], kind="stable")
    tl = np.asarray([tlog_attitude[i][0] for i in order])
    yaw_tl = np.asarray([tlog_attitude[i][1] for i in order])
    sample = recs[: min(len(recs), 40)]
    a = np.asarray([r.t_s - r.telemetry_age_s for r in sample])
    yaw_rec = np.asarray([r.vehicle_yaw_rad if r.vehicle_yaw_rad is not None else np.nan for r in sample])

    def score(offset: float) -> tuple[int, float]:
        x = a + offset
        j = np.clip(np.searchsorted(tl, x), 1, max(tl.size - 1, 1))
        if tl.size > 1:
            use_prev = np.abs(tl[j - 1] - x) < np.abs(tl[j] - x)
            j = np.where(use_prev, j - 1, j)
        else:
            j = np.zeros_like(j)
        d = np.abs(tl[j] - x)
        hit = d <= 8e-6
        dy = np.abs((yaw_tl[j] - yaw_rec + np.pi) % (2 * np.pi) - np.pi)
        dy = dy[hit & np.isfinite(dy)]
        return int(hit.sum()), float(dy.mean()) if dy.size else math.inf

    need = max(1, int(0.8 * a.size))
    best, best_key = None, None
    for c in [0.0, *(tl - a[0])]:
        hits, yaw_err = score(float(c))
        if hits < need:
            continue
        key = (-hits, yaw_err)
        if best_key is None or key < best_key:
            best, best_key = float(c), key
    return best


def find_video(folder: pathlib.Path) -> pathlib.Path | None:
    for name in VIDEO_NAMES:
        p = folder / name
        if p.is_file():
            return p
    return None


def video_problem(path: pathlib.Path) -> str | None:
    """Why OpenCV cannot open ``path`` as a video (None if it can), in words a user can act on."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if cap.isOpened():
            return None
    finally:
        cap.release()
    try:
        size = path.stat().st_size
    except OSError as exc:
        return f"cannot read the video {path}: {exc.strerror}"
    if size == 0:
        return f"the video {path} is empty (0 bytes)"
    if path.suffix.lower() in (".mp4", ".mov", ".m4v"):
        with path.open("rb") as f:
            head = f.read(64)
            f.seek(0)
            has_moov = b"moov" in f.read() if size < 512 * 1024 * 1024 else True
        if b"ftyp" in head and not has_moov:
            return (f"the video {path} ({size} bytes) has no index (moov atom): an mp4 whose recording "
                    "was cut off (the recorder was killed) cannot be read; remux what is left with a "
                    "repair tool, or record raw.mkv/raw.avi, which survive a cut")
    return f"OpenCV cannot open the video {path} ({size} bytes): not a video, or a codec it lacks"


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _opt_real(v) -> bool:
    return v is None or _is_real(v)


def _opt_vec(v, lengths: tuple[int, ...]) -> bool:
    return v is None or (isinstance(v, tuple) and len(v) in lengths and all(_is_real(x) for x in v))


def record_problem(r: StatusRecord) -> str | None:
    """What in a status record the replay cannot use (wrong type or shape), or None."""
    if not _is_real(r.t_s):
        return f"t_s {r.t_s!r} is not a number"
    if r.frame_index is not None and (not isinstance(r.frame_index, int) or isinstance(r.frame_index, bool)
                                      or r.frame_index < 0):
        return f"frame_index {r.frame_index!r} is not a frame number"
    checks = {"frame_time_s": _opt_real(r.frame_time_s), "telemetry_age_s": _opt_real(r.telemetry_age_s),
              "vehicle_yaw_rad": _opt_real(r.vehicle_yaw_rad), "confidence": _opt_real(r.confidence),
              "score": _opt_real(r.score), "cmd_yaw_rate_rads": _opt_real(r.cmd_yaw_rate_rads),
              "cmd_gimbal_pitch_rad": _opt_real(r.cmd_gimbal_pitch_rad),
              "box": _opt_vec(r.box, (4,)), "cmd_vel_ned_mps": _opt_vec(r.cmd_vel_ned_mps, (3,)),
              "fix_pos_ne_m": _opt_vec(r.fix_pos_ne_m, (2, 3)), "est_pos_ne_m": _opt_vec(r.est_pos_ne_m, (2, 3)),
              "state": isinstance(r.state, str), "reason": isinstance(r.reason, str),
              "timings_ms": isinstance(r.timings_ms, dict)}
    bad = [k for k, ok in checks.items() if not ok]
    if bad:
        return ", ".join(f"{k} {getattr(r, k)!r:.40}" for k in bad) + " not of this version's type"
    return None


def read_status_lenient(path: pathlib.Path, notes: list[str]) -> list[StatusRecord]:
    """The status records of ``path`` that the replay can use; damaged lines, records of
    another shape and a torn last line are skipped and said in ``notes``.

    Raises
    ------
    ReplayError
        The file cannot be read.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReplayError(f"cannot read {path}: {exc.strerror}") from None
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last newline: b"" or a torn line
    if tail.strip():
        notes.append(f"status log ends in a torn line ({len(tail)} bytes, skipped)")
    records: list[StatusRecord] = []
    bad: list[str] = []
    for number, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text:
            continue
        try:
            rec = StatusRecord.from_dict(json.loads(text))
        except (ValueError, TypeError, StatusLogError) as exc:
            bad.append(f"line {number} is not a status record ({str(exc)[:80]})")
            continue
        problem = record_problem(rec)
        if problem is not None:
            bad.append(f"line {number}: {problem}")
            continue
        records.append(rec)
    if bad:
        notes.append(f"status log: {len(bad)} line(s) skipped, the first: {bad[0]}")
    back = next((i for i in range(1, len(records)) if records[i].t_s < records[i - 1].t_s), None)
    if back is not None:
        notes.append(f"status log: time goes back after record {back} ({records[back - 1].t_s:.3f} s → "
                     f"{records[back].t_s:.3f} s; two runs in one file?): replaying the first {back} records")
        records = records[:back]
    return records


def load_run(folder, video=None) -> RecordedRun:
    """Read a run folder: status log, tlog, video, configuration, tracker.

    Raises
    ------
    ReplayError
        The folder, its status log, tlog or video is missing or unusable.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ReplayError(f"run folder {folder} does not exist")
    notes: list[str] = []
    status_path = folder / "status.jsonl"
    if not status_path.is_file():
        raise ReplayError(f"{folder} has no status.jsonl: not a run folder (for a video plus an "
                          "autopilot log use --video and --telemetry)")
    records = read_status_lenient(status_path, notes)
    if not records:
        raise ReplayError(f"{status_path} holds no usable status record"
                          + (f" ({notes[-1]})" if notes else ""))
    versions = sorted({r.schema for r in records})
    if versions != [SCHEMA_VERSION]:
        notes.append(f"status log schema version {versions} (this version writes {SCHEMA_VERSION}); "
                     "fields this version does not know are ignored, missing ones take defaults")
    tlog_path = folder / "flight.tlog"
    if not tlog_path.is_file():
        raise ReplayError(f"{folder} has no flight.tlog: the replay needs the recorded telemetry")
    received, sent = read_tlog_packets(tlog_path, notes)
    if video is not None:
        vpath = pathlib.Path(video)
        if not vpath.is_file():
            raise ReplayError(f"--video {vpath} does not exist")
        problem = video_problem(vpath)
        if problem:
            raise ReplayError(problem)
    else:
        candidates = [folder / n for n in VIDEO_NAMES if (folder / n).is_file()]
        if not candidates:
            raise ReplayError(f"no camera video in {folder} (looked for {', '.join(VIDEO_NAMES)}; "
                              "annotated.mp4 has drawings on it and cannot be tracked); give --video")
        vpath = None
        problems = []
        for c in candidates:
            problem = video_problem(c)
            if problem is None:
                vpath = c
                break
            problems.append(problem)
        if vpath is None:
            raise ReplayError("; ".join(problems))
        for problem in problems:
            notes.append(f"{problem}; using {vpath.name} instead")
    if vpath.suffix == ".mp4":
        notes.append(f"video {vpath.name} is lossy (mp4v): the tracker sees slightly different "
                     "pixels than in flight, so boxes and commands can differ a little")

    summary: dict = {}
    if (folder / "summary.json").is_file():
        try:
            summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            notes.append(f"summary.json unreadable ({exc}); tracker and clock offset assumed")
    opts = summary.get("options", {}) if isinstance(summary.get("options"), dict) else {}
    tracker = opts.get("tracker") or summary.get("tracker")
    if not tracker:
        tracker = "kaot"
        notes.append("the run does not name its tracker; replaying with kaot")
    tracker_params = opts.get("tracker_params") or {}
    config_text = ""
    if (folder / "config.toml").is_file():
        config_text = (folder / "config.toml").read_text(encoding="utf-8")
    else:
        notes.append("no config.toml in the run folder: replaying with the default configuration")

    # the tlog's clock vs the link clock
    offset = summary.get("unix_offset_s")
    slack = 0.0
    if offset is None:
        slack = 5e-6  # an offset matched on 4 µs tlog times is itself good to 4 µs
        from link.mavlink import MavParser

        parser = MavParser()
        att = []
        for t, pkt in received:
            if len(pkt) > 9 and ((pkt[0] == 0xFD and (pkt[7] | pkt[8] << 8 | pkt[9] << 16) == 30)
                                 or (pkt[0] == 0xFE and pkt[5] == 30)):
                msgs = parser.feed(pkt, datagram=True)
                if msgs:
                    att.append((t, float(msgs[0].yaw)))
        offset = estimate_clock_offset(records, att)
        no_age = not _attitude_times(records)
        if offset is None and received[0][0] <= records[0].t_s and received[-1][0] >= records[-1].t_s - 1.0:
            offset = 0.0  # the tlog's times span the status log's: the same clock, as `follow sim` writes
            notes.append(("the status log has no telemetry receive times (telemetry_age_s, another version?)"
                          if no_age else "the status log's telemetry times do not match the tlog's")
                         + "; the tlog's times span the status log's, so both are taken as the link clock")
        if offset is None:
            offset = received[0][0] - records[0].t_s
            notes.append("cannot match the status log's telemetry times to the tlog; clock offset "
                         f"guessed from the first records ({offset:.3f} s): commands will differ")
    offset = float(offset)
    exact = ([r.t_s for r in records] + [r.frame_time_s for r in records] + _attitude_times(records)
             + _lockstep_poll_times(records, opts))
    times, n_snapped = snap_times([t - offset for t, _ in received], exact, slack)
    packets = [RecordedPacket(t, p) for t, (_, p) in zip(times, received, strict=True)]
    log.info("tlog: %d received packets (%d times exact from the status log), %d sent",
             len(packets), n_snapped, len(sent))
    ticks = [Tick(r.t_s, r.frame_index, r.frame_time_s, r) for r in records]
    return RecordedRun(folder, ticks, packets, [(t - offset, p) for t, p in sent], vpath,
                       config_text, tracker, dict(tracker_params), offset, notes,
                       fps=opts.get("fps"))


# ---------------------------------------------------------------------------------------------
# the replay loop


def _select_ticks(ticks: list[Tick], frames) -> list[Tick]:
    if frames is None:
        return ticks
    a, b = frames
    idx = [i for i, t in enumerate(ticks) if t.frame_index is not None
           and (a is None or t.frame_index >= a) and (b is None or t.frame_index < b)]
    if not idx:
        raise ReplayError(f"--frames {a}:{b} selects no frame of the run "
                          f"({sum(t.frame_index is not None for t in ticks)} frames)")
    return ticks[idx[0]: idx[-1] + 1]


def _is_selection(rec: StatusRecord | None) -> bool:
    return (rec is not None and rec.frame_index is not None and rec.box is not None
            and rec.score is None)


def replay(run: RecordedRun, options: ReplayOptions | None = None, *,
           progress: Callable[[int, int, StatusRecord], None] | None = None,
           perf_clock: Callable[[], float] = time.perf_counter,
           annotated_video: str | pathlib.Path | None = None,
           video_scale: float = 1.0,
           threaded: bool = True) -> ReplayResult:
    """Re-run the application on a recorded run.

    The video is decoded one step ahead on a worker thread and, with ``annotated_video``,
    the annotated frames are drawn and encoded behind the replay on another
    (:mod:`follow.replay_video`); no frame is kept beyond a few in the queues.

    Parameters
    ----------
    run : RecordedRun
    options : ReplayOptions
    progress : callable, optional
        ``progress(done_ticks, total_ticks, record)`` after every tick.
    perf_clock : callable
        Wall clock for the stage timings and the speed factor only (inject a fake one for
        byte-identical outputs). Called on this thread only.
    annotated_video : path, optional
        Write the annotated video (mp4v) here while replaying; None: none (see
        :func:`write_outputs`, which makes it afterwards with a second decoding pass).
    video_scale : float
        Size of the annotated video's frames relative to the camera's, (0.1–1].
    threaded : bool
        Decode and encode on worker threads (default); False: all on this thread (the same
        outputs, slower on more than one core).

    Raises
    ------
    ReplayError, ConfigError
        Bad options (unknown tracker, bad box or range, bad configuration), a video that
        cannot be read or written.
    """
    import cv2

    import tracker as tracker_pkg
    from follow.app import AppError, FollowApp
    from link.camera import CameraConfig
    from link.vehicle import LinkConfig
    from tracker.base import Box

    cv2.setNumThreads(1)
    t_setup0 = perf_clock()
    opts = options or ReplayOptions()
    notes = list(run.notes)
    config = merge_config(run.config_text, opts.config_toml)
    ticks = _select_ticks(run.ticks, opts.frames)
    wanted = sorted({t.frame_index for t in ticks if t.frame_index is not None})
    if not wanted:
        raise ReplayError("the replayed range holds no video frame")
    timing = {"setup_s": 0.0, "loop_s": 0.0, "poll_s": 0.0, "step_s": 0.0, "frame_wait_s": 0.0,
              "video_wait_s": 0.0, "video_close_s": 0.0, "progress_s": 0.0}
    try:
        frames = FrameReader(run.video_path, wanted, threaded=threaded)
    except VideoIOError as exc:
        raise ReplayError(str(exc)) from None
    writer: AnnotatedVideoWriter | None = None
    try:
        first = frames.get(wanted[0])
        if first is None:
            raise ReplayError(f"the video {run.video_path} has no readable frame"
                              + (f" at or after frame {wanted[0]}" if wanted[0] else ""))
        h, w = first.shape[:2]
        if frames.count and frames.count < wanted[-1] + 1:
            notes.append(f"the video has {frames.count} frames but the log names "
                         f"{len(wanted)} from frame {wanted[0]} to {wanted[-1]}: "
                         "the replay stops where the video ends")
        name = opts.tracker or run.tracker
        params = run.tracker_params if opts.tracker is None or opts.tracker == run.tracker else {}
        try:
            trk = tracker_pkg.create(name, **params)
        except tracker_pkg.TrackerError as exc:
            raise ReplayError(f"tracker {name!r} cannot be used: {exc}") from None
        vehicle = RecordedVehicle(run.packets, LinkConfig(camera=CameraConfig(resolution_px=(w, h))),
                                  assume_follow_mode=run.foreign)
        app = FollowApp(vehicle, trk, config, (w, h), perf_clock=perf_clock)
        box = opts.box
        if box is not None:
            bx, by, bw, bh = box
            if bx + bw <= 0 or by + bh <= 0 or bx >= w or by >= h or bw < 2 or bh < 2:
                raise ReplayError(f"--box {box} lies outside the {w}x{h} video or is under 2x2 px")
        elif not any(_is_selection(t.flight) for t in ticks):
            first_frame = next((t for t in ticks if t.frame_index is not None), None)
            if first_frame is not None and first_frame.flight is not None and first_frame.flight.box:
                box = first_frame.flight.box
                notes.append(f"no selection in the replayed range: the tracker starts on the flight's "
                             f"box at frame {first_frame.frame_index} {tuple(round(v, 1) for v in box)}")
            else:
                raise ReplayError("nothing selects the target in the replayed range: give --box x,y,w,h")
        if annotated_video is not None:
            try:
                writer = AnnotatedVideoWriter(annotated_video, run.fps or _fps_of(ticks), (w, h),
                                              config.state.confidence_threshold, threaded=threaded,
                                              scale=video_scale)
            except VideoIOError as exc:
                raise ReplayError(str(exc)) from None
        records: list[StatusRecord] = []
        kept: list[Tick] = []
        selected_once = False
        stopped = None
        wall0 = perf_clock()
        timing["setup_s"] = wall0 - t_setup0
        for i, tk in enumerate(ticks):
            c0 = perf_clock()
            vehicle.poll(tk.t_s)
            c1 = perf_clock()
            timing["poll_s"] += c1 - c0
            if tk.frame_index is not None:
                try:
                    img = frames.get(tk.frame_index)
                except VideoIOError as exc:
                    stopped = f"{exc}; the rest is not replayed"
                    break
                c2 = perf_clock()
                timing["frame_wait_s"] += c2 - c1
                if img is None:
                    at = frames.ended_at if frames.ended_at is not None else tk.frame_index
                    stopped = (f"the video ended at frame {at} (the log goes on to frame "
                               f"{wanted[-1]}); the rest is not replayed")
                    break
                if img.shape[:2] != (h, w):
                    stopped = f"frame {tk.frame_index} is {img.shape[1]}x{img.shape[0]}, not {w}x{h}"
                    break
                if box is not None and not selected_once:
                    app.select(Box(*box))
                    selected_once = True
                elif opts.box is None and _is_selection(tk.flight):
                    app.select(Box(*tk.flight.box))
                    selected_once = True
                try:
                    rec = app.step(img, float(tk.frame_time_s if tk.frame_time_s is not None else tk.t_s),
                                   tk.t_s)
                except AppError as exc:
                    stopped = f"the application refused frame {tk.frame_index}: {exc}"
                    break
                c3 = perf_clock()
                timing["step_s"] += c3 - c2
            else:
                img = None
                rec = app.tick(tk.t_s)
                c3 = perf_clock()
                timing["step_s"] += c3 - c1
            vehicle.poll(tk.t_s)
            c4 = perf_clock()
            timing["poll_s"] += c4 - c3
            records.append(rec)
            kept.append(tk)
            if writer is not None and img is not None:
                try:
                    writer.put(img, rec, tk.flight)
                except VideoIOError as exc:
                    raise ReplayError(str(exc)) from None
            c5 = perf_clock()
            timing["video_wait_s"] += c5 - c4
            if progress is not None:
                progress(i + 1, len(ticks), rec)
                timing["progress_s"] += perf_clock() - c5
        c6 = perf_clock()
        if writer is not None:
            try:
                writer.close()
            except VideoIOError as exc:
                raise ReplayError(str(exc)) from None
        wall = perf_clock() - wall0
        timing["video_close_s"] = wall0 + wall - c6
        timing["loop_s"] = wall
    finally:
        frames.close()
        if writer is not None:
            try:
                writer.close()
            except VideoIOError:
                pass  # already reported, or the replay failed for another reason
    if stopped:
        notes.append(stopped)
        log.warning("%s", stopped)
    span = 0.0
    if len(kept) > 1:
        span = kept[-1].t_s - kept[0].t_s
        fts = [t.frame_time_s for t in kept if t.frame_time_s is not None]
        if len(fts) > 1:
            span += (fts[-1] - fts[0]) / (len(fts) - 1)
    busy = {"decode_s": frames.busy_s, "annotate_encode_s": writer.busy_s if writer is not None else 0.0}
    return ReplayResult(kept, records, config, name, wall, span, notes, vehicle, stopped,
                        annotated_video=pathlib.Path(annotated_video) if writer is not None else None,
                        frames_written=writer.frames if writer is not None else 0,
                        timing=timing, worker_busy_s=busy, perf_clock=perf_clock, threaded=threaded)


# ---------------------------------------------------------------------------------------------
# comparison

CHANNELS = ("vn_mps", "ve_mps", "vd_mps", "yaw_rate_rads", "gimbal_pitch_rad")


def _channels(r: StatusRecord) -> dict[str, float | None]:
    v = r.cmd_vel_ned_mps
    return {
        "vn_mps": v[0] if v is not None else None,
        "ve_mps": v[1] if v is not None else None,
        "vd_mps": v[2] if v is not None else None,
        "yaw_rate_rads": r.cmd_yaw_rate_rads,
        "gimbal_pitch_rad": r.cmd_gimbal_pitch_rad,
    }


def _vec_diff(a, b) -> float | None:
    """Largest absolute difference of two equal-length tuples (a box in px, a position in m);
    inf if only one is there, None if neither is."""
    if a is None and b is None:
        return None
    if a is None or b is None:
        return math.inf
    return float(max(abs(x - y) for x, y in zip(a, b, strict=True)))


@dataclass
class Comparison:
    """Flight vs replay, tick by tick (:func:`compare`)."""

    rows: list[dict]
    summary: dict


def compare(flight: Sequence[StatusRecord], replayed: Sequence[StatusRecord], tol: float = EXACT_TOL) -> Comparison:
    """Per-tick differences and where and why they start.

    ``summary``: ``identical`` (every command channel within ``tol``, same states and presence
    of commands), ``first_divergence`` (time, tick, the channels that differ and the first stage
    in pipeline order — tracker box, target fix, estimate, state, command — that differs, with
    both reasons), per channel the largest difference and its time, state mismatches.
    """
    n = min(len(flight), len(replayed))
    rows: list[dict] = []
    t0 = flight[0].t_s if n else 0.0
    max_diff = {c: {"max_abs": 0.0, "at_s": None, "ticks_differ": 0, "presence_differs": 0}
                for c in CHANNELS}
    state_mismatch = 0
    segments: list[dict] = []
    first = None
    for i in range(n):
        f, r = flight[i], replayed[i]
        cf, cr = _channels(f), _channels(r)
        row = {"t_s": round(f.t_s - t0, 6), "frame_index": f.frame_index,
               "flight_state": f.state, "replay_state": r.state}
        differs = []
        for c in CHANNELS:
            a, b = cf[c], cr[c]
            row[f"flight_{c}"], row[f"replay_{c}"] = a, b
            if a is None and b is None:
                row[f"diff_{c}"] = None
                continue
            if a is None or b is None:
                max_diff[c]["presence_differs"] += 1
                row[f"diff_{c}"] = None
                differs.append(c)
                continue
            d = float(b - a)
            row[f"diff_{c}"] = d
            if abs(d) > tol:
                max_diff[c]["ticks_differ"] += 1
                differs.append(c)
            if abs(d) > max_diff[c]["max_abs"]:
                max_diff[c]["max_abs"], max_diff[c]["at_s"] = abs(d), round(f.t_s - t0, 6)
        bd = _vec_diff(f.box, r.box)
        row["box_diff_px"] = bd
        row["flight_confidence"], row["replay_confidence"] = f.confidence, r.confidence
        if f.state != r.state:
            state_mismatch += 1
            differs.append("state")
            if segments and segments[-1]["to_tick"] == i - 1 and segments[-1]["flight"] == f.state \
                    and segments[-1]["replay"] == r.state:
                segments[-1]["to_tick"] = i
                segments[-1]["to_s"] = round(f.t_s - t0, 6)
            else:
                segments.append({"from_tick": i, "to_tick": i, "from_s": round(f.t_s - t0, 6),
                                 "to_s": round(f.t_s - t0, 6), "flight": f.state, "replay": r.state})
        if bd is not None and bd > tol:
            differs.append("box")
        row["differs"] = " ".join(differs)
        rows.append(row)
        if first is None and differs:
            first = {"tick": i, "t_s": round(f.t_s - t0, 6), "frame_index": f.frame_index,
                     "differs": differs, "stage": _first_stage(f, r, tol),
                     "flight_state": f.state, "replay_state": r.state,
                     "flight_reason": f.reason, "replay_reason": r.reason}
    identical = first is None and len(flight) == len(replayed)
    summary = {
        "ticks_compared": n,
        "ticks_flight": len(flight),
        "ticks_replay": len(replayed),
        "tolerance": tol,
        "identical": identical,
        "first_divergence": first,
        "channels": max_diff,
        "state_mismatch_ticks": state_mismatch,
        "state_mismatch_segments": segments[:50],
        "flight_final_state": flight[n - 1].state if n else None,
        "replay_final_state": replayed[n - 1].state if n else None,
    }
    return Comparison(rows, summary)


def _first_stage(f: StatusRecord, r: StatusRecord, tol: float) -> str:
    bd = _vec_diff(f.box, r.box)
    if bd is not None and bd > tol:
        return f"tracker: the box differs by up to {bd:.3g} px"
    if f.confidence is not None and r.confidence is not None and abs(f.confidence - r.confidence) > tol:
        return f"tracker: confidence {f.confidence:.3f} in flight, {r.confidence:.3f} replayed"
    fd = _vec_diff(f.fix_pos_ne_m, r.fix_pos_ne_m)
    if fd is not None and fd > tol:
        return f"geometry: the target fix differs by up to {fd:.3g} m (telemetry or configuration)"
    ed = _vec_diff(f.est_pos_ne_m, r.est_pos_ne_m)
    if ed is not None and ed > tol:
        return f"estimator: the estimate differs by up to {ed:.3g} m"
    if f.state != r.state:
        return f"state machine: {f.state} in flight ({f.reason}), {r.state} replayed ({r.reason})"
    return "control: same estimate and state, different command (gains or limits)"


# ---------------------------------------------------------------------------------------------
# outputs


def write_annotated_video(path, run: RecordedRun, result: ReplayResult, *, threaded: bool = True) -> int:
    """Write the annotated video of a finished replay (decoding its frames again); returns the
    frames written. :func:`replay` with ``annotated_video`` does the same while replaying,
    without the second decoding pass."""
    pairs = [(tk, rec) for tk, rec in zip(result.ticks, result.records, strict=True) if tk.frame_index is not None]
    if not pairs:
        return 0
    try:
        reader = FrameReader(run.video_path, [tk.frame_index for tk, _ in pairs], threaded=threaded)
    except VideoIOError as exc:
        raise ReplayError(str(exc)) from None
    writer = None
    try:
        for tk, rec in pairs:
            img = reader.get(tk.frame_index)
            if img is None:
                raise ReplayError(f"the video {run.video_path} ended before frame {tk.frame_index}")
            if writer is None:
                writer = AnnotatedVideoWriter(path, run.fps or _fps_of(result.ticks), (img.shape[1], img.shape[0]),
                                              result.config.state.confidence_threshold, threaded=threaded)
            writer.put(img, rec, tk.flight)
        return writer.close() if writer is not None else 0
    except VideoIOError as exc:
        raise ReplayError(str(exc)) from None
    finally:
        reader.close()
        if writer is not None:
            try:
                writer.close()
            except VideoIOError:
                pass


def write_outputs(folder, run: RecordedRun, result: ReplayResult, comparison: Comparison | None, *,
                  video: bool = True, plots: bool = True, options: ReplayOptions | None = None) -> dict:
    """Write the replay folder: ``status.jsonl``, ``annotated.mp4``, ``comparison.csv``,
    ``comparison.json``, ``commands.png``, ``config.toml`` and ``summary.json``. Returns the
    summary.

    The annotated video is the one :func:`replay` wrote into ``folder`` while replaying
    (``annotated_video=folder / "annotated.mp4"``) or, if it did not, is made here from a
    second pass over the video.
    """
    clock = result.perf_clock
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out_timing: dict[str, float] = {}
    c0 = clock()
    with StatusWriter(folder / "status.jsonl") as sw:
        for rec in result.records:
            sw.write(rec)
    files = ["status.jsonl"]
    c1 = clock()
    out_timing["status_s"] = c1 - c0
    target = folder / "annotated.mp4"
    if video:
        streamed = (result.annotated_video is not None and result.annotated_video.exists()
                    and result.annotated_video.resolve() == target.resolve())
        if streamed or write_annotated_video(target, run, result, threaded=result.threaded):
            files.append("annotated.mp4")
    c2 = clock()
    out_timing["video_s"] = c2 - c1
    if comparison is not None:
        _write_csv(folder / "comparison.csv", comparison.rows)
        (folder / "comparison.json").write_text(json.dumps(json_safe(comparison.summary), indent=2) + "\n",
                                                encoding="utf-8")
        files += ["comparison.csv", "comparison.json"]
    c3 = clock()
    out_timing["comparison_s"] = c3 - c2
    if plots and result.records:
        files.append(write_command_plot(folder / "commands.png", result, run).name)
    c4 = clock()
    out_timing["plot_s"] = c4 - c3
    (folder / "config.toml").write_text(default_config_toml(result.config), encoding="utf-8")
    files.append("config.toml")
    opts = options or ReplayOptions()
    stages = {k: round(v, 3) for k, v in result.stage_ms_per_frame().items() if not k.startswith("worker.")}
    summary = {
        "kind": "follow replay",
        "source": str(run.folder) if run.folder is not None else None,
        "video": str(run.video_path),
        "tracker": result.tracker,
        "options": json_safe(dataclasses.asdict(opts)),
        "clock_offset_s": run.clock_offset_s,
        "ticks": len(result.records),
        "frames": sum(1 for t in result.ticks if t.frame_index is not None),
        "span_s": round(result.span_s, 6),
        "wall_s": round(result.wall_s, 3),
        "speed_factor": round(result.speed_factor, 3) if math.isfinite(result.speed_factor) else None,
        "timing": {
            "setup_s": round(result.timing.get("setup_s", 0.0), 3),
            "loop_s": round(result.wall_s, 3),
            "outputs_s": {k: round(v, 3) for k, v in out_timing.items()},
            "ms_per_frame": stages,
        },
        "notes": result.notes,
        "stopped_early": result.stopped_early,
        "final_state": result.records[-1].state if result.records else None,
        "state_share_pct": _shares([r.state for r in result.records]),
        "comparison": json_safe(comparison.summary) if comparison is not None else None,
        "link_setpoints": json_safe(compare_setpoints(flight_setpoints(run), result.vehicle.setpoints_sent())),
        "files": files + ["summary.json"],
    }
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _shares(states: list[str]) -> dict[str, float]:
    return {s: round(100.0 * states.count(s) / len(states), 2) for s in dict.fromkeys(states)} if states else {}


def _fps_of(ticks: Sequence[Tick]) -> float:
    ft = [t.frame_time_s for t in ticks if t.frame_time_s is not None]
    if len(ft) > 1 and ft[-1] > ft[0]:
        return float((len(ft) - 1) / (ft[-1] - ft[0]))
    return 30.0


def _write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else (repr(v) if isinstance(v, float) else v))
                        for k, v in row.items()})


def write_command_plot(path, result: ReplayResult, run: RecordedRun) -> pathlib.Path:
    """Commanded in flight vs replayed, over time: velocities, yaw rate, gimbal pitch, state
    and confidence (matplotlib Agg)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = pathlib.Path(path)
    t0 = result.ticks[0].t_s
    t = np.array([tk.t_s - t0 for tk in result.ticks])
    flights = [tk.flight for tk in result.ticks]
    have_flight = any(f is not None for f in flights)

    def series(recs, key, scale=1.0):
        out = []
        for r in recs:
            v = None if r is None else _channels(r)[key]
            out.append(np.nan if v is None else v * scale)
        return np.array(out)

    fig = Figure(figsize=(9, 10), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(5, 1, sharex=True)
    panels = [("vn_mps", "north (m/s)", 1.0), ("ve_mps", "east (m/s)", 1.0), ("vd_mps", "down (m/s)", 1.0),
              ("yaw_rate_rads", "yaw rate (deg/s)", 180.0 / math.pi)]
    for ax, (key, label, scale) in zip(axes[:4], panels, strict=True):
        if have_flight:
            ax.plot(t, series(flights, key, scale), "-", color="tab:blue", lw=1.2, label="flight")
        ax.plot(t, series(result.records, key, scale), "--", color="tab:orange", lw=1.2, label="replay")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    names = ["idle", "confirm", "engage", "follow", "coast", "hold", "reacquire", "lost",
             "pilot_override", "link_lost"]
    ax = axes[4]
    if have_flight:
        ax.plot(t, [names.index(f.state) if f is not None and f.state in names else np.nan for f in flights],
                drawstyle="steps-post", color="tab:blue", label="flight state")
    ax.plot(t, [names.index(r.state) if r.state in names else np.nan for r in result.records],
            drawstyle="steps-post", color="tab:orange", ls="--", label="replay state")
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"commands: flight vs replay ({result.tracker})")
    # fixed margins: tight_layout would lay the figure out with an extra full draw (~40 % of the plot's time)
    fig.subplots_adjust(left=0.13, right=0.98, bottom=0.05, top=0.95, hspace=0.12)
    fig.savefig(path)
    return path


def compare_setpoints(flight, replayed, max_gap_s: float = 0.025) -> dict:
    """The setpoint streams the link sent (flight: tlog; replay: the recorded vehicle), each
    replayed setpoint paired with the flight's nearest in time (within ``max_gap_s``).

    The streams run at the link's rate on their own phase (the replay polls at the recorded
    packet times, not on the flight's poll grid), so a setpoint can carry the command of the
    tick before: differences here are at most one command update, unlike the per-tick
    comparison of the application's commands."""
    out = {"flight": len(flight), "replay": len(replayed), "paired": 0,
           "max_abs_diff": {"vn_mps": 0.0, "ve_mps": 0.0, "vd_mps": 0.0, "yaw_rate_rads": 0.0}}
    if not flight or not replayed:
        return out
    ft = np.asarray([s[0] for s in flight])
    fv = np.asarray([s[1:] for s in flight])
    keys = list(out["max_abs_diff"])
    for s in replayed:
        j = int(np.clip(np.searchsorted(ft, s[0]), 1, len(ft) - 1)) if len(ft) > 1 else 0
        if len(ft) > 1 and abs(ft[j - 1] - s[0]) < abs(ft[j] - s[0]):
            j -= 1
        if abs(ft[j] - s[0]) > max_gap_s:
            continue
        out["paired"] += 1
        for k, name in enumerate(keys):
            out["max_abs_diff"][name] = max(out["max_abs_diff"][name], float(abs(s[1 + k] - fv[j, k])))
    return out


def flight_setpoints(run: RecordedRun):
    """(t, vn, ve, vd, yaw rate) of the setpoints the link sent in flight."""
    from follow.replay_vehicle import SentPacket

    return _setpoints([SentPacket(t, p, "SET_POSITION_TARGET_LOCAL_NED") for t, p in run.flight_sent
                       if len(p) > 9 and p[0] == 0xFD and (p[7] | p[8] << 8 | p[9] << 16) == 84])
