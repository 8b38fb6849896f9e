"""Run trackers on sequences with the OTB one-pass protocol, in parallel, resumably.

Protocol (OTB one-pass evaluation, as UAV123 and DTB70 use it)
----------------------------------------------------------------
* The tracker is initialised on frame 1 with the ground-truth box; frame 1 counts in the
  scores with that box.
* Every later frame is one ``update``; an invalid output (not a ``TrackResult``, a box
  that is not finite or has a non-positive side) is replaced by the previous box and
  counted in ``invalid_frames``.
* An exception from the tracker ends that tracker/sequence pair with an error; the other
  pairs go on.
* Every pair starts from the random-generator state of a fresh process (the C library's
  ``rand()`` and OpenCV's ``theRNG()``, which MIL uses, are reseeded), so a score does not
  depend on which pairs ran before it in the same worker.

Processes
---------
The pairs run on ``jobs`` long-lived spawned worker processes, one pair at a time each,
with a fresh tracker per pair. A worker's BLAS/OpenMP/numba pools are limited to one
thread (``OPENBLAS_NUM_THREADS=1`` etc. in its environment before numpy loads) and
``cv2.setNumThreads(1)``, so that one process is one core and timings are those of a
single-threaded tracker. A worker that dies (e.g. a segmentation fault inside a C++
tracker) is recorded as an error of the pair it was running and replaced.
``jobs=0`` runs everything in the calling process (for debugging and tests).

Files written under ``out_dir/results/LABEL/``
-----------------------------------------------
``SEQ.txt``
    One box per line, ``x,y,w,h`` comma separated, **1-based** like the ground-truth files
    (OTB results-text convention: a results file can be scored against
    ``groundtruth_rect.txt`` directly by other toolkits).
``SEQ_frames.csv``
    Per frame: ``frame`` (1-based), the same box, ``confidence``, ``score``, ``update_ms``
    (the ``init`` time on frame 1), ``valid`` (0 where the output was replaced),
    ``decode_ms`` (reading and decoding the frame).
``SEQ.json``
    Status (``ok``/``error`` with the message and traceback), the tracker spec, a
    fingerprint of the sequence, and the timings (tracker, frame decoding, bookkeeping).
    Written last: a pair with an ``ok`` json whose spec and fingerprint match is finished
    and is not rerun unless ``force``.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import logging
import math
import multiprocessing
import os
import pathlib
import platform
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field

import numpy as np

from tracker.eval import metrics
from tracker.eval.otb import Sequence, SequenceError

__all__ = [
    "THREAD_ENV",
    "TrackerSpec",
    "PairOutcome",
    "make_tracker",
    "track_sequence",
    "run_evaluation",
    "load_pair_result",
    "build_report",
    "format_table",
    "ProgressBar",
]

_log = logging.getLogger(__name__)

#: Environment that keeps numpy's BLAS, OpenMP and numba to one thread in a worker.
THREAD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}

_PROGRESS_EVERY_S = 0.25  # seconds between progress reports from a pass


@dataclass(frozen=True)
class TrackerSpec:
    """Which tracker to run and what to call it.

    Attributes
    ----------
    label : str
        Names the results folder, the table column and the plot legend.
    name : str
        A registry name (``"kaot"``, ``"csrt"``, ...) or ``"package.module:factory"`` for a
        tracker outside the registry.
    params : tuple of (key, value)
        Keyword arguments of the factory (a tuple so that the spec is hashable).
    """

    label: str
    name: str
    params: tuple[tuple[str, object], ...] = ()

    @classmethod
    def of(cls, name: str, label: str | None = None, **params) -> TrackerSpec:
        return cls(label or name, name, tuple(sorted(params.items())))

    def as_dict(self) -> dict:
        return {"label": self.label, "name": self.name, "params": dict(self.params)}


def make_tracker(spec: TrackerSpec):
    """Create the tracker a spec names (registry name or ``module:factory``)."""
    params = dict(spec.params)
    if ":" in spec.name:
        module_name, _, attr = spec.name.partition(":")
        try:
            factory = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            from tracker.registry import UnknownTrackerError

            raise UnknownTrackerError(f"cannot load tracker factory {spec.name!r}: {exc}") from exc
        return factory(**params)
    import tracker

    return tracker.create(spec.name, **params)


def sequence_fingerprint(seq: Sequence) -> dict:
    """What identifies a sequence's content for resuming: frame count, source, gt hash."""
    gt = np.ascontiguousarray(seq.gt, dtype=np.float64)
    return {
        "frames": len(seq),
        "source": str(seq.source),
        "gt_sha1": hashlib.sha1(gt.tobytes()).hexdigest(),
    }


# ---------------------------------------------------------------------------- one pair


@dataclass
class TrackRun:
    """What one tracker did on one sequence (boxes 0-based, times in seconds)."""

    boxes: np.ndarray  # (n, 4)
    confidence: np.ndarray  # (n,)
    score: np.ndarray  # (n,)
    update_s: np.ndarray  # (n,) frame 1: init time
    valid: np.ndarray  # (n,) bool
    decode_s: np.ndarray  # (n,) time to read and decode each frame
    loop_s: float = 0.0  # the whole pass (decode + track + bookkeeping)


def _valid_box(result) -> tuple[tuple[float, float, float, float] | None, float, float]:
    """(box, confidence, score) from a tracker's output, box None when it is unusable."""
    try:
        b = result.box
        box = (float(b.x), float(b.y), float(b.w), float(b.h)) if hasattr(b, "x") else tuple(
            float(v) for v in b
        )
        conf = float(result.confidence)
        score = float(getattr(result, "score", math.nan))
    except (AttributeError, TypeError, ValueError):
        return None, math.nan, math.nan
    if len(box) != 4 or not all(math.isfinite(v) for v in box) or box[2] <= 0 or box[3] <= 0:
        return None, conf, score
    return box, conf, score


def track_sequence(
    trk,
    seq: Sequence,
    clock: Callable[[], float] = time.perf_counter,
    on_progress: Callable[[int], None] | None = None,
) -> TrackRun:
    """Run one initialised-on-frame-1 pass of ``trk`` over ``seq`` (OTB one-pass protocol).

    Parameters
    ----------
    trk : Tracker
        A fresh tracker.
    seq : Sequence
        The sequence; ``seq.gt[0]`` must be present.
    clock : callable
        Seconds (monotonic); timings of ``init``/``update`` and frame decoding use it.
    on_progress : callable, optional
        Called with the number of frames done, at most every 0.25 s and after the last frame.

    Raises
    ------
    SequenceError
        If the first frame has no ground truth or a frame cannot be read.
    Exception
        Whatever the tracker raises.
    """
    from tracker.base import Box

    n = len(seq)
    if not np.all(np.isfinite(seq.gt[0])):
        raise SequenceError(f"{seq.name}: frame 1 has no ground-truth box to initialise the tracker")
    boxes = np.empty((n, 4))
    conf = np.full(n, np.nan)
    score = np.full(n, np.nan)
    update_s = np.zeros(n)
    valid = np.ones(n, dtype=bool)
    decode_s = np.zeros(n)
    t_loop = t_reported = clock()
    frames = seq.iter_frames()
    for i in range(n):
        t0 = clock()
        frame = next(frames)
        t1 = clock()
        decode_s[i] = t1 - t0
        if i == 0:
            init_box = Box(*(float(v) for v in seq.gt[0]))
            trk.init(frame, init_box)
            update_s[0] = clock() - t1
            boxes[0] = seq.gt[0]
            conf[0] = score[0] = 1.0
        else:
            result = trk.update(frame)
            update_s[i] = clock() - t1
            box, conf[i], score[i] = _valid_box(result)
            if box is None:
                boxes[i] = boxes[i - 1]
                valid[i] = False
            else:
                boxes[i] = box
        if on_progress is not None:
            now = clock()
            if now - t_reported >= _PROGRESS_EVERY_S or i + 1 == n:
                t_reported = now
                on_progress(i + 1)
    frames.close()
    return TrackRun(boxes, conf, score, update_s, valid, decode_s, clock() - t_loop)


def _pair_paths(out_dir: pathlib.Path, label: str, seq_name: str) -> dict[str, pathlib.Path]:
    d = out_dir / "results" / label
    return {
        "dir": d,
        "boxes": d / f"{seq_name}.txt",
        "frames": d / f"{seq_name}_frames.csv",
        "json": d / f"{seq_name}.json",
    }


def _write_atomic(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _write_run(paths: dict[str, pathlib.Path], run: TrackRun) -> None:
    one = run.boxes + np.array([1.0, 1.0, 0.0, 0.0])
    _write_atomic(paths["boxes"], "".join(f"{x:.2f},{y:.2f},{w:.2f},{h:.2f}\n" for x, y, w, h in one))
    rows = ["frame,x,y,w,h,confidence,score,update_ms,valid,decode_ms"]
    columns = zip(one, run.confidence, run.score, run.update_s, run.valid, run.decode_s, strict=True)
    for i, (b, c, s, t, v, d) in enumerate(columns):
        rows.append(
            f"{i + 1},{b[0]:.2f},{b[1]:.2f},{b[2]:.2f},{b[3]:.2f},{c:.4f},{s:.4f},{t * 1e3:.3f},{int(v)},"
            f"{d * 1e3:.3f}"
        )
    _write_atomic(paths["frames"], "\n".join(rows) + "\n")


def _reset_global_rngs() -> None:
    """Put the process-wide random generators OpenCV's trackers use back to their start-up state.

    MIL draws its Haar features from the C library's ``rand()`` and its samples from
    ``cv::theRNG()``; in a long-lived worker both would otherwise carry on from the pairs
    that ran before, and the scores would depend on the scheduling. ``srand(1)`` is the
    C standard's initial state and ``setRNGSeed(0)`` OpenCV's (it maps 0 to its default
    state), so every pair sees what a fresh process sees.
    """
    import cv2

    cv2.setRNGSeed(0)
    libc = _libc()
    if libc is not None:
        libc.srand(1)


_LIBC: list = []


def _libc():
    """The C library of this process (for ``srand``), or None where ctypes cannot find it."""
    if not _LIBC:
        import ctypes
        import ctypes.util

        try:
            handle = ctypes.CDLL(None) if sys.platform != "win32" else ctypes.CDLL(ctypes.util.find_library("c"))
            handle.srand.argtypes = [ctypes.c_uint]
            _LIBC.append(handle)
        except (OSError, AttributeError, TypeError):
            _log.debug("no C library handle; rand() is not reseeded between pairs")
            _LIBC.append(None)
    return _LIBC[0]


def _peak_rss_mb() -> float:
    """Peak resident memory of this process, MiB (NaN where the OS does not say)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on Windows
        return math.nan
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != "darwin" else rss / 2**20


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__}
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        out["opencv"] = cv2.__version__
    return out


def run_pair(
    spec: TrackerSpec,
    seq: Sequence,
    out_dir: pathlib.Path,
    clock: Callable[[], float] = time.perf_counter,
    on_progress: Callable[[int], None] | None = None,
) -> dict:
    """Run one pair, write its files, and return the content of its json (never raises
    for a tracker or sequence failure: that is recorded with ``status: "error"``)."""
    paths = _pair_paths(pathlib.Path(out_dir), spec.label, seq.name)
    paths["dir"].mkdir(parents=True, exist_ok=True)
    record: dict = {
        "tracker": spec.as_dict(),
        "sequence": seq.name,
        "fingerprint": sequence_fingerprint(seq),
        "versions": _versions(),
    }
    try:
        _reset_global_rngs()
        t0 = clock()
        trk = make_tracker(spec)
        create_s = clock() - t0
        run = track_sequence(trk, seq, clock=clock, on_progress=on_progress)
        t1 = clock()
        _write_run(paths, run)
        write_s = clock() - t1
    except Exception as exc:  # noqa: BLE001 - any tracker failure is this pair's error
        record.update(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
        _log.warning("%s on %s failed: %s", spec.label, seq.name, record["error"])
    else:
        track_s = float(np.sum(run.update_s))
        decode_s = float(np.sum(run.decode_s))
        bookkeeping_s = max(run.loop_s - decode_s - track_s, 0.0) + write_s
        upd = run.update_s[1:] if len(run.update_s) > 1 else run.update_s
        record.update(
            status="ok",
            frames=len(seq),
            invalid_frames=int(np.count_nonzero(~run.valid)),
            lost_frames=int(np.count_nonzero(run.confidence[1:] < 0.5)),
            timing={
                "create_s": create_s,
                "init_s": float(run.update_s[0]),
                "track_s": track_s,
                "decode_s": decode_s,
                "bookkeeping_s": bookkeeping_s,
                "write_s": write_s,
                "update_median_ms": float(np.median(upd) * 1e3),
                "update_p99_ms": float(np.percentile(upd, 99) * 1e3),
                "fps": float(len(upd) / max(np.sum(upd), 1e-12)),
                "peak_rss_mb": _peak_rss_mb(),
            },
        )
    _write_atomic(paths["json"], json.dumps(record, indent=2, allow_nan=True) + "\n")
    return record


def load_pair_result(out_dir: pathlib.Path, spec: TrackerSpec, seq: Sequence) -> dict | None:
    """The finished result of a pair (its json, plus ``boxes`` etc. read back), or None.

    Finished means: an ``ok`` json whose tracker spec and sequence fingerprint match and
    whose box file has one line per frame. An error json is returned as is (status
    ``error``).
    """
    paths = _pair_paths(pathlib.Path(out_dir), spec.label, seq.name)
    try:
        record = json.loads(paths["json"].read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if record.get("tracker") != spec.as_dict() or record.get("fingerprint") != sequence_fingerprint(seq):
        return None
    if record.get("status") != "ok":
        return record
    try:
        table = np.loadtxt(paths["frames"], delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError):
        return None
    if table.shape != (len(seq), 10):
        return None
    record["boxes"] = table[:, 1:5] - np.array([1.0, 1.0, 0.0, 0.0])
    record["confidence"] = table[:, 5]
    record["score"] = table[:, 6]
    record["update_ms"] = table[:, 7]
    return record


# ---------------------------------------------------------------------------- parallel


class ProgressBar:
    """A one-line progress bar on a terminal; one line per finished pair otherwise.

    Parameters
    ----------
    total_frames : int
        Frames to process in all pairs.
    total_pairs : int
        Number of pairs.
    stream : file, optional
        Where to draw (default ``sys.stderr``); ``None`` disables all output.
    clock : callable
        Seconds, for the rate and the remaining-time estimate.
    """

    def __init__(self, total_frames: int, total_pairs: int, stream=sys.stderr, clock=time.monotonic):
        self.total_frames = max(total_frames, 1)
        self.total_pairs = total_pairs
        self.stream = stream
        self.clock = clock
        self.t0 = clock()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.frames = 0
        self.pairs = 0
        self._last_draw = -1.0

    def update(self, frames_done: int, force: bool = False) -> None:
        self.frames = frames_done
        now = self.clock()
        if self.tty and (force or now - self._last_draw >= 0.2):
            self._last_draw = now
            self.stream.write("\r" + self._line(now))
            self.stream.flush()

    def pair_done(self, message: str) -> None:
        self.pairs += 1
        if self.stream is None:
            return
        prefix = "\r\x1b[K" if self.tty else ""
        self.stream.write(f"{prefix}[{self.pairs}/{self.total_pairs}] {message}\n")
        if self.tty:
            self.stream.write(self._line(self.clock()))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r" + self._line(self.clock()) + "\n")
            self.stream.flush()

    def _line(self, now: float) -> str:
        frac = min(self.frames / self.total_frames, 1.0)
        width = 30
        filled = int(round(frac * width))
        elapsed = now - self.t0
        rate = self.frames / elapsed if elapsed > 0 else 0.0
        eta = (self.total_frames - self.frames) / rate if rate > 0 else math.nan
        eta_text = "--:--" if not math.isfinite(eta) else f"{int(eta) // 60:02d}:{int(eta) % 60:02d}"
        return (
            f"[{'#' * filled}{'.' * (width - filled)}] {100 * frac:5.1f}%  "
            f"{self.frames}/{self.total_frames} frames  {rate:6.1f} fps  "
            f"pairs {self.pairs}/{self.total_pairs}  eta {eta_text}"
        )


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    """Set environment variables for the processes started inside the block."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_loop(conn, progress, clock) -> None:
    """A worker process: run the pairs sent on ``conn`` until it sends ``None``.

    Spawned with THREAD_ENV in its environment, so numpy's BLAS starts single-threaded.
    Progress (frames done in the current pair) goes to the shared integer ``progress``;
    after each pair (its files written) the worker sends ``"done"``.
    """
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover - cv2 is a dependency
        pass

    def report(k: int) -> None:
        progress.value = k

    while True:
        task = conn.recv()
        if task is None:
            return
        spec, seq, out_dir = task
        run_pair(spec, seq, out_dir, clock=clock, on_progress=report)
        conn.send("done")


@dataclass
class PairOutcome:
    spec: TrackerSpec
    sequence: Sequence
    status: str  # "ok", "error", "reused"
    record: dict = field(default_factory=dict)
    wall_s: float = math.nan


def _describe(outcome: PairOutcome) -> str:
    r = outcome.record
    head = f"{outcome.spec.label} on {outcome.sequence.name}"
    if r.get("status") != "ok":
        return f"{head}: ERROR {r.get('error', 'no result')}"
    t = r.get("timing", {})
    return f"{head}: {r.get('frames')} frames, {t.get('update_median_ms', math.nan):.1f} ms/frame"


def run_evaluation(
    specs: SequenceABC[TrackerSpec],
    sequences: SequenceABC[Sequence],
    out_dir: str | pathlib.Path,
    jobs: int = 1,
    force: bool = False,
    progress: ProgressBar | None = None,
    clock: Callable[[], float] = time.perf_counter,
    wall_clock: Callable[[], float] = time.monotonic,
) -> list[PairOutcome]:
    """Run every tracker on every sequence (finished pairs reused unless ``force``).

    Parameters
    ----------
    specs, sequences
        What to run (labels and sequence names must be unique).
    out_dir : path
        Results go to ``out_dir/results/LABEL/``.
    jobs : int
        Worker processes at once (one pair each); 0 runs in this process.
    force : bool
        Rerun pairs that are already finished.
    progress : ProgressBar, optional
        Shown while running.
    clock : callable
        Timer of the tracker steps (passed to the workers; must be picklable).
    wall_clock : callable
        Timer of the scheduler (pair wall times, polling).

    Returns
    -------
    list of PairOutcome, in ``specs`` × ``sequences`` order.
    """
    out_dir = pathlib.Path(out_dir)
    _check_unique([s.label for s in specs], "tracker label")
    _check_unique([s.name for s in sequences], "sequence name")
    outcomes: dict[tuple[int, int], PairOutcome] = {}
    todo: list[tuple[int, int]] = []
    for ti, spec in enumerate(specs):
        for si, seq in enumerate(sequences):
            done = None if force else load_pair_result(out_dir, spec, seq)
            if done is not None and done.get("status") == "ok":
                outcomes[(ti, si)] = PairOutcome(spec, seq, "reused", done)
            else:
                todo.append((ti, si))
    # Longest first: the last pair to start is short, so workers finish together.
    todo.sort(key=lambda k: -len(sequences[k[1]]))
    frames_total = sum(len(sequences[si]) for _, si in todo)
    if progress is not None:
        progress.total_frames = max(frames_total, 1)
        progress.total_pairs = len(todo)

    def finish(key: tuple[int, int], t_start: float) -> None:
        spec, seq = specs[key[0]], sequences[key[1]]
        record = load_pair_result(out_dir, spec, seq)
        if record is None:
            record = {"status": "error", "error": "no result written"}
        outcomes[key] = PairOutcome(spec, seq, record.get("status", "error"), record, wall_clock() - t_start)
        if progress is not None:
            progress.pair_done(_describe(outcomes[key]))

    if jobs <= 0:
        base = 0
        for key in todo:
            t_start = wall_clock()
            seq = sequences[key[1]]
            cb = None if progress is None else (lambda k, b=base: progress.update(b + k))
            run_pair(specs[key[0]], seq, out_dir, clock=clock, on_progress=cb)
            base += len(seq)
            finish(key, t_start)
    else:
        _run_processes(specs, sequences, todo, out_dir, jobs, clock, wall_clock, progress, finish)
    if progress is not None:
        progress.close()
    return [outcomes[(ti, si)] for ti in range(len(specs)) for si in range(len(sequences))]


class _Worker:
    """A spawned worker process, the pipe to it and its progress counter."""

    def __init__(self, ctx, clock, number: int) -> None:
        self.conn, child = ctx.Pipe()
        self.progress = ctx.RawValue("q", 0)
        self.proc = ctx.Process(
            target=_worker_loop, args=(child, self.progress, clock), name=f"track-worker-{number}", daemon=True
        )
        with _environment(THREAD_ENV):
            self.proc.start()
        child.close()
        self.key: tuple[int, int] | None = None
        self.t_start = math.nan

    def send(self, key, task, now: float) -> None:
        self.key, self.t_start = key, now
        self.progress.value = 0
        self.conn.send(task)

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.send(None)
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)
        self.conn.close()


def _run_processes(specs, sequences, todo, out_dir, jobs, clock, wall_clock, progress, finish) -> None:
    """Run ``todo`` on ``jobs`` long-lived worker processes; a dead worker is replaced."""
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("spawn")
    pending = list(todo)
    workers: list[_Worker] = []
    finished_frames = 0
    started = 0

    def assign(w: _Worker) -> None:
        if pending:
            key = pending.pop(0)
            w.send(key, (specs[key[0]], sequences[key[1]], out_dir), wall_clock())

    try:
        for _ in range(min(jobs, len(todo))):
            started += 1
            workers.append(_Worker(ctx, clock, started))
            assign(workers[-1])
        while any(w.key is not None for w in workers):
            busy = [w for w in workers if w.key is not None]
            wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=0.2)
            for i, w in enumerate(workers):
                if w.key is None:
                    continue
                key = w.key
                done = False
                try:
                    done = w.conn.poll() and w.conn.recv() == "done"
                except (EOFError, OSError):
                    done = False
                if done:
                    w.key = None
                elif w.proc.is_alive():
                    continue
                else:
                    # Died in the middle of a pair: that pair is an error; a new worker goes on.
                    w.proc.join()
                    _record_dead_worker(out_dir, specs[key[0]], sequences[key[1]], w.proc.exitcode)
                    w.conn.close()
                    w.key = None
                    if pending:
                        started += 1
                        workers[i] = _Worker(ctx, clock, started)
                finished_frames += len(sequences[key[1]])
                finish(key, w.t_start)
                assign(workers[i])
            if progress is not None:
                progress.update(finished_frames + sum(w.progress.value for w in workers if w.key is not None))
    finally:
        for w in workers:
            w.stop()


def _record_dead_worker(out_dir, spec: TrackerSpec, seq: Sequence, exitcode: int | None) -> None:
    """Write an error json for a pair whose process died without writing its result."""
    paths = _pair_paths(pathlib.Path(out_dir), spec.label, seq.name)
    if load_pair_result(out_dir, spec, seq) is not None:
        return
    paths["dir"].mkdir(parents=True, exist_ok=True)
    how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else f"exit code {exitcode}"
    record = {
        "tracker": spec.as_dict(),
        "sequence": seq.name,
        "fingerprint": sequence_fingerprint(seq),
        "status": "error",
        "error": f"worker process died ({how}) without writing a result",
    }
    _write_atomic(paths["json"], json.dumps(record, indent=2) + "\n")


def _check_unique(names: Iterable[str], what: str) -> None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise ValueError(f"duplicate {what} {n!r}")
        seen.add(n)


# ---------------------------------------------------------------------------- report


def build_report(outcomes: SequenceABC[PairOutcome], command: str = "") -> dict:
    """Scores, curves and timings of every pair, and per-tracker means over sequences.

    A tracker's mean is over the sequences it finished; ``complete`` says whether that is
    all of them. The mean curves are the mean of the per-sequence curves (as the OTB and
    UAV123 toolkits average their plots).
    """
    trackers: dict[str, dict] = {}
    pairs = []
    for o in outcomes:
        entry = {
            "tracker": o.spec.label,
            "sequence": o.sequence.name,
            "status": "ok" if o.record.get("status") == "ok" else "error",
            "reused": o.status == "reused",
        }
        t = trackers.setdefault(
            o.spec.label, {"spec": o.spec.as_dict(), "prec": [], "succ": [], "rows": [], "upd": []}
        )
        if entry["status"] == "ok":
            pred, gt = o.record["boxes"], o.sequence.gt
            s = metrics.summarize(pred, gt)
            err, ov = metrics.center_errors(pred, gt), metrics.ious(pred, gt)
            pc, sc = metrics.precision_curve(err), metrics.success_curve(ov)
            entry.update(s)
            entry["precision_curve"] = pc.tolist()
            entry["success_curve"] = sc.tolist()
            entry["timing"] = dict(o.record.get("timing", {}))
            # Wall time of the pair as the scheduler saw it (process start-up, imports and
            # writing included); NaN for a reused pair.
            entry["timing"]["wall_s"] = o.wall_s if o.status != "reused" else math.nan
            entry["invalid_frames"] = o.record.get("invalid_frames", 0)
            entry["lost_frames"] = o.record.get("lost_frames", 0)
            entry["versions"] = o.record.get("versions", {})
            if s["scored_frames"]:
                t["prec"].append(pc)
                t["succ"].append(sc)
                t["rows"].append(s)
            t["upd"].append(o.record["update_ms"][1:])
        else:
            entry["error"] = o.record.get("error", "no result")
        pairs.append(entry)
    summary = {}
    n_seq = len({o.sequence.name for o in outcomes})
    for label, t in trackers.items():
        upd = np.concatenate(t["upd"]) if t["upd"] else np.array([])
        timings = [p["timing"] for p in pairs if p["tracker"] == label and p["status"] == "ok"]
        track_s = sum(x.get("track_s", 0.0) for x in timings)
        summary[label] = {
            "spec": t["spec"],
            "sequences": len(t["rows"]),
            "complete": len(t["rows"]) == n_seq,
            "precision20": _mean([r["precision20"] for r in t["rows"]]),
            "auc": _mean([r["auc"] for r in t["rows"]]),
            "norm_precision": _mean([r["norm_precision"] for r in t["rows"]]),
            "precision_curve": np.mean(t["prec"], axis=0).tolist() if t["prec"] else [],
            "success_curve": np.mean(t["succ"], axis=0).tolist() if t["succ"] else [],
            "update_median_ms": float(np.median(upd)) if upd.size else math.nan,
            "update_p99_ms": float(np.percentile(upd, 99)) if upd.size else math.nan,
            "track_s": track_s,
            "decode_s": sum(x.get("decode_s", 0.0) for x in timings),
            "bookkeeping_s": sum(x.get("bookkeeping_s", 0.0) for x in timings),
        }
        s = summary[label]
        s["bookkeeping_pct_of_tracking"] = 100 * s["bookkeeping_s"] / track_s if track_s else math.nan
        s["decode_pct_of_tracking"] = 100 * s["decode_s"] / track_s if track_s else math.nan
        # Process start-up (spawn, imports, tracker creation): the pair's wall time minus
        # what the worker measured inside its loop; only pairs run now have a wall time.
        fresh = [x for x in timings if math.isfinite(x.get("wall_s", math.nan))]
        fresh_track = sum(x.get("track_s", 0.0) for x in fresh)
        startup = sum(
            x["wall_s"] - x.get("track_s", 0.0) - x.get("decode_s", 0.0) - x.get("bookkeeping_s", 0.0)
            for x in fresh
        )
        s["startup_s"] = startup
        s["startup_pct_of_tracking"] = 100 * startup / fresh_track if fresh_track else math.nan
        # A worker runs several pairs, so this is the peak of the processes that ran this
        # tracker, not the tracker's own footprint.
        s["peak_rss_mb"] = max((x.get("peak_rss_mb", math.nan) for x in timings), default=math.nan)
    return {
        "protocol": "OTB one-pass (init on frame 1 with ground truth; frame 1 scored; invalid "
        "outputs replaced by the previous box; NaN ground-truth frames left out)",
        "thresholds": {
            "precision_px": metrics.PRECISION_THRESHOLDS_PX.tolist(),
            "success_iou": metrics.SUCCESS_THRESHOLDS.tolist(),
        },
        "command": command,
        "sequences": [
            {"name": s.name, "frames": len(s), "layout": s.layout, "source": str(s.source)}
            for s in dict((o.sequence.name, o.sequence) for o in outcomes).values()
        ],
        "trackers": summary,
        "pairs": pairs,
    }


def _mean(values: list[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def format_table(report: dict) -> str:
    """The summary table: one row per sequence, ``P@20 / AUC`` per tracker, then means."""
    labels = list(report["trackers"])
    seqs = [s["name"] for s in report["sequences"]]
    cell: dict[tuple[str, str], str] = {}
    for p in report["pairs"]:
        if p["status"] == "ok":
            cell[(p["sequence"], p["tracker"])] = f"{p['precision20']:.2f} / {p['auc']:.2f}"
        else:
            cell[(p["sequence"], p["tracker"])] = "error"
    name_w = max([len("median ms/frame")] + [len(s) for s in seqs])
    col_w = [max(len(lbl), 13) for lbl in labels]
    lines = [
        "P@20 px / success AUC (OTB one-pass)",
        f"{'sequence':<{name_w}}  " + "  ".join(f"{lbl:>{w}}" for lbl, w in zip(labels, col_w, strict=True)),
    ]
    for s in seqs:
        lines.append(
            f"{s:<{name_w}}  " + "  ".join(f"{cell.get((s, lbl), '-'):>{w}}" for lbl, w in zip(labels, col_w, strict=True))
        )
    means, times = [], []
    for lbl in labels:
        t = report["trackers"][lbl]
        mark = "" if t["complete"] else "*"
        means.append(f"{t['precision20']:.3f} / {t['auc']:.3f}{mark}")
        times.append(f"{t['update_median_ms']:.1f}")
    lines.append(f"{'mean':<{name_w}}  " + "  ".join(f"{m:>{w}}" for m, w in zip(means, col_w, strict=True)))
    lines.append(f"{'median ms/frame':<{name_w}}  " + "  ".join(f"{m:>{w}}" for m, w in zip(times, col_w, strict=True)))
    if any(not report["trackers"][lbl]["complete"] for lbl in labels):
        lines.append("* mean over the sequences this tracker finished (see errors in report.json)")
    return "\n".join(lines)
