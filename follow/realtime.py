"""The real-time runner: capture, processing and the link on their own schedules.

Three loops, each in its own thread::

    capture     reads frames as the camera delivers them; keeps only the newest one — a frame
                that processing has not taken when the next arrives is dropped, never queued
    processing  takes the newest frame: FollowApp.track (the tracker, without the lock), then
                under the link lock FollowApp.decide (geometry … commands, about a millisecond)
                and at once Vehicle.poll, so that what the frame decided leaves without waiting
                for the link loop; then hands the tick to the recorder (a queue put)
    link        Vehicle.poll at ``poll_hz`` under the lock: telemetry in, the 20 Hz setpoint
                stream out — whatever the tracker is doing, so a slow frame never stalls it
                (the link sends zeros once the app's command is older than its stale limit)

The lock is held only for ``decide`` and the polls (no tracking, no recording under it), so
neither loop waits on the other for longer than a millisecond or so. No thread waits for a full
garbage collection over the set-up's heap either: it is frozen for the run (``gc_freeze``). A setpoint carries the
newest command; the link's stream sends one per setpoint period (20 Hz), so the wait from a
command to the setpoint that carries it is up to one period — unless the link sends a new
command at once (see :class:`RealtimeStats`).

The clock and the sleep are injected (``time.monotonic`` and ``time.sleep`` in the field); the
runner reads no other time. It measures what the architecture budgets: latency from frame
capture to the command handed to the link and to the first setpoint that carries it (median,
p99), frames dropped, and the longest gap of the setpoint stream.
"""

from __future__ import annotations

import gc
import heapq
import logging
import math
import sys
import threading
from array import array
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FrameSourceError", "LatestFrame", "RealtimeStats", "RealtimeRunner", "open_video", "same_picture",
           "train_in_background", "warm_up_tracker"]

log = logging.getLogger(__name__)


class FrameSourceError(OSError):
    """The video source cannot be opened or read."""


def train_in_background(trk, *, search: bool = True) -> bool:
    """Let a KAOT-family tracker (``kaot``, ``kaot_paper``, ``bacf``: parameters
    :class:`~tracker.kaot.params.KaotParams`) return each frame's box as soon as it has found
    the target and leave the frame's model update to a helper thread
    (``KaotParams.train_in_background``), and with ``search``, while it searches after a loss,
    also the ring of 8 windows around the last position (``KaotParams.search_in_background``).
    Call before the tracker's first ``init``.

    The real-time runner wants the box, not the model: the command leaves right after
    ``decide``, and the update (the ADMM, and on one frame in 16 the context samples and their
    9×9 solves — KAOT's p99) runs while the processing thread decides, sends and waits for the
    next frame. The next ``update`` or ``init`` waits for it first, so the boxes are the same
    numbers as with the update inline (``tests/test_kaot_tracker.py``). The frame must not be
    changed until the next call: the runner's frames are new arrays from the capture, and
    nothing draws on them (the annotated video draws on a copy). Measured with
    ``benchmarks/bench_realtime.py --setpoint-on-command`` on the 2-core development machine
    (session 10): frame → setpoint p99 32.6–36.4 ms → 17.0–17.2 ms at 640×480, 39.6 → 22.9 ms
    at 1280×720; on one core (``taskset -c 0``) 22.6 → 20.2 ms.

    The ring search is what a lost frame costs (≈ 20 ms against 4–7 ms for a tracked one):
    left to the helper, the coast and hold setpoints leave as fast as the follow ones, and a
    target found on the ring is re-found one frame later (the next frame's search is centred
    there). That changes the boxes, so a run records it in its tracker parameters (``follow
    replay`` then does the same).

    Returns whether the tracker now trains in the background (False: not such a tracker).
    """
    from dataclasses import replace

    from tracker.kaot.params import KaotParams

    params = getattr(trk, "params", None)
    if not isinstance(params, KaotParams):
        return False
    wanted = {"train_in_background": True} | ({"search_in_background": True} if search else {})
    if any(getattr(params, k) != v for k, v in wanted.items()):
        trk.params = replace(params, **wanted)
    return True


def warm_up_tracker(trk, frame: np.ndarray, box=None) -> bool:
    """Initialise and update ``trk`` once on ``frame`` before the run, so that its one-time
    costs — loading numba's compiled kernels, FFT set-up; ≈ 1.1 s for KAOT in a fresh process —
    are paid before the first real frame instead of on it (where they drop a second of frames
    in real time and stall the loop that holds the GIL). The application initialises the
    tracker again on its selection, which starts it afresh (``Tracker.init``), so nothing of
    the warm-up remains.

    Parameters
    ----------
    trk : tracker.Tracker
    frame : ndarray (H, W, 3) uint8
        A frame of the size the run will use (the first frame, or a synthetic one).
    box : Box, optional
        Where to initialise (default: a person-sized box at the image centre).

    Returns
    -------
    bool
        True if it ran; False if the tracker refused (logged; the run goes on without it).
    """
    from tracker.base import Box

    h, w = frame.shape[:2]
    if box is None:
        bw, bh = max(8.0, w / 16.0), max(16.0, h / 6.0)
        box = Box((w - bw) / 2.0, (h - bh) / 2.0, bw, bh)
    try:
        trk.init(frame, box)
        trk.update(frame)
    except Exception as exc:  # noqa: BLE001 - an optimisation only; the real init reports errors
        log.warning("tracker warm-up skipped: %s", exc)
        return False
    return True


def open_video(source: str):
    """``cv2.VideoCapture`` for a device number, a file, or an RTSP/HTTP URL; raises
    :class:`FrameSourceError` when it does not open or gives no first frame.

    Returns (capture, first frame, frames per second of a file or 0 for live sources).
    """
    import cv2

    target: int | str = int(source) if source.isdigit() else source
    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        raise FrameSourceError(f"cannot open video source {source!r}")
    ok, frame = cap.read()
    if not ok or frame is None:
        cap.release()
        raise FrameSourceError(f"video source {source!r} opened but gave no frame")
    is_file = not isinstance(target, int) and "://" not in source
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0) if is_file else 0.0
    return cap, frame, fps


class LatestFrame:
    """A capture thread that keeps only the newest frame.

    Parameters
    ----------
    read : callable
        ``read() -> (ok, frame)`` (``cv2.VideoCapture.read``); blocks until a frame is there.
    clock : callable
        Capture timestamps (the link's clock).
    sleep : callable
        Used only to pace a file source at ``pace_fps``.
    pace_fps : float
        > 0: deliver at most this many frames per second (a video file played as a camera).
    first : ndarray, optional
        A frame already read (delivered first).
    """

    def __init__(self, read: Callable, clock: Callable[[], float], sleep: Callable[[float], None],
                 pace_fps: float = 0.0, first: np.ndarray | None = None) -> None:
        self._read, self._clock, self._sleep = read, clock, sleep
        self._pace = pace_fps
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float, int] | None = None
        self.captured = 0
        self.dropped = 0
        self.ended = False
        self._stop = threading.Event()
        self._first = first
        self._thread = threading.Thread(target=self._loop, name="capture", daemon=True)

    def start(self) -> LatestFrame:
        self._thread.start()
        return self

    def _publish(self, frame: np.ndarray) -> None:
        with self._cond:
            if self._latest is not None:
                self.dropped += 1
            self._latest = (frame, self._clock(), self.captured)
            self.captured += 1
            self._cond.notify_all()

    def _loop(self) -> None:
        next_t = self._clock()
        try:
            if self._first is not None:
                self._publish(self._first)
                next_t += 1.0 / self._pace if self._pace > 0 else 0.0
            while not self._stop.is_set():
                if self._pace > 0:
                    wait = next_t - self._clock()
                    if wait > 0:
                        self._sleep(wait)
                    next_t = max(next_t + 1.0 / self._pace, self._clock() - 1.0)
                ok, frame = self._read()
                if not ok or frame is None:
                    break
                self._publish(frame)
        finally:
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def take(self, timeout_s: float) -> tuple[np.ndarray, float, int] | None:
        """The newest frame not taken yet, as (frame, capture time, index); waits up to
        ``timeout_s``; None on timeout or at the end of the source."""
        with self._cond:
            if self._latest is None and not self.ended:
                self._cond.wait(timeout_s)
            item, self._latest = self._latest, None
            return item

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    a = 1000.0 * np.asarray(values)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "n": int(a.size)}


def _keep_longest(heap: list[tuple[float, float]], gap_s: float, end_s: float, n: int) -> None:
    if len(heap) < n:
        heapq.heappush(heap, (gap_s, end_s))
    elif gap_s > heap[0][0]:
        heapq.heapreplace(heap, (gap_s, end_s))


def _longest(heap: list[tuple[float, float]]) -> list[dict[str, float]]:
    return [{"gap_ms": 1000.0 * g, "end_s": t} for g, t in sorted(heap, reverse=True)]


@dataclass
class RealtimeStats:
    """What a real-time run measured (times in the injected clock, seconds).

    The four series are ``array('d')``: 8 bytes a value, a quarter of a list of floats. The run
    keeps every value — at 30 frames/s and 100 polls/s about 170 a second (1.4 kB/s, 4.9 MB an
    hour), the poll gaps more than half of them.

    Attributes
    ----------
    frame_to_command_s : array of float
        Per processed frame with a command: capture → the command handed to the link
        (tracking, decide, and any wait for the lock).
    frame_to_setpoint_s : array of float
        Capture → the first setpoint sent after that command (adds the wait for the link's
        next setpoint slot: up to one setpoint period).
    setpoint_gaps_s, poll_gaps_s : array of float
        Time between consecutive setpoints sent, and between the link loop's polls.
    longest_setpoint_gaps, longest_poll_gaps : list of (gap s, end time s)
        The :attr:`LONGEST_KEPT` longest of each, with the clock time the gap ended (a
        min-heap, unordered; :meth:`summary` sorts them) — to line a pause up with what else
        the process was doing then.
    """

    LONGEST_KEPT = 10

    frames_captured: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    frames_repeated: int = 0
    frames_rejected: int = 0
    stall_ticks: int = 0
    frame_to_command_s: array = field(default_factory=lambda: array("d"))
    frame_to_setpoint_s: array = field(default_factory=lambda: array("d"))
    setpoint_gaps_s: array = field(default_factory=lambda: array("d"))
    poll_gaps_s: array = field(default_factory=lambda: array("d"))
    longest_setpoint_gaps: list[tuple[float, float]] = field(default_factory=list)
    longest_poll_gaps: list[tuple[float, float]] = field(default_factory=list)
    duration_s: float = 0.0
    error: str | None = None

    def summary(self) -> dict:
        gaps = self.setpoint_gaps_s
        return {
            "duration_s": round(self.duration_s, 3),
            "frames_captured": self.frames_captured,
            "frames_processed": self.frames_processed,
            "frames_dropped": self.frames_dropped,
            "frames_repeated": self.frames_repeated,
            "frames_rejected": self.frames_rejected,
            "stall_ticks": self.stall_ticks,
            "frame_to_command": _stats(self.frame_to_command_s),
            "frame_to_setpoint": _stats(self.frame_to_setpoint_s),
            "setpoint_gap_max_ms": 1000.0 * max(gaps) if gaps else None,
            "setpoints": len(gaps) + 1 if gaps else 0,
            "poll_gap_max_ms": 1000.0 * max(self.poll_gaps_s) if self.poll_gaps_s else None,
            "longest_setpoint_gaps": _longest(self.longest_setpoint_gaps),
            "longest_poll_gaps": _longest(self.longest_poll_gaps),
            "error": self.error,
        }


def same_picture(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Whether two frames are byte-identical (a frozen camera). A sparse look first, so two
    different frames — every live frame, thanks to sensor noise — cost a few microseconds."""
    if a is None or b is None or a.shape != b.shape or a.dtype != b.dtype:
        return False
    if not np.array_equal(a[::16, ::16], b[::16, ::16]):
        return False
    return bool(np.array_equal(a, b))


class RealtimeRunner:
    """Drive a :class:`~follow.app.FollowApp` and its vehicle in real time.

    Parameters
    ----------
    app : FollowApp
    vehicle : link.vehicle.Vehicle
        The app's vehicle (the runner polls it; the app only commands it).
    source : LatestFrame
        Not started yet; the runner starts and stops it.
    clock, sleep : callable
        ``time.monotonic`` and ``time.sleep`` in the field.
    poll_hz : float
        Link polls per second (≥ 2 × the setpoint rate).
    sink : callable, optional
        ``sink(frame, record)`` after each processed frame (the recorder), outside the lock.
    on_first_frame : callable, optional
        ``on_first_frame(frame)`` before the first frame is processed (e.g. ``app.select``).
    stall_tick_s : float
        Without a new frame for this long, :meth:`FollowApp.tick` runs (a camera stall still
        leads to COAST and HOLD); the sink then gets ``frame=None``.
    records_kept : int
        How many of the latest status records :attr:`records` keeps in memory (the recorder
        writes every one to status.jsonl; a long run must not grow without bound).
        :attr:`state_counts` and :attr:`records_total` count all of them.
    gc_freeze : bool
        Before the loops start, collect once and move every object alive then (the tracker, the
        simulator, the imported modules: ~157 000 objects in the load benchmark) to the garbage
        collector's permanent generation (``gc.freeze``) for the run; undone at the end.
        Unfrozen, Python's full (generation 2) collection traverses that whole heap while it
        holds the GIL: ≈ 100 ms of CPU (0.17–0.26 s of wall time at load 6–10 on 2 CPUs) in
        which no thread runs — the link loop's set point stream included: the > 100 ms pause
        of the load benchmark, a few seconds into the loop (the set-up's leftovers) and then
        every several minutes. Frozen, a full collection traverses only what the run itself
        keeps (the record window …): ≈ 4 ms of CPU. The collection before the loop costs the
        same ≈ 100 ms once, at start-up. Objects of the set-up that die during the run are
        still freed (reference counting); only reference cycles among them wait for the end of
        the run. Skipped when something else has frozen objects already.
    switch_interval_s : float or None
        ``sys.setswitchinterval`` for the run (restored after; a smaller one already set is
        kept); None (default) leaves the interpreter's (5 ms). A thread that wakes wanting the
        GIL (the link loop's poll) waits up to this long for one running Python code to hand
        it over. 1 ms instead of 5 made no measurable difference in the load benchmark (60
        frames/s, load ≈ 6–7 on 2 CPUs: longest set point gap 71.0 / 72.6 ms vs 68.9 / 66.5 ms,
        the tracker's CPU per frame the same within the noise): the pauses left are the OS's.

    Two kinds of frame are not tracked but answered with a tick, as a stall is: once the app
    is engaged (ENGAGE … REACQUIRE), a picture byte-identical to the previous one (a frozen
    camera repeats its last buffer; a live sensor's noise never does) — counted in
    ``frames_repeated`` — and one the app refuses
    (wrong size or type, :class:`~follow.app.AppError`) — counted in ``frames_rejected``.
    """

    def __init__(self, app, vehicle, source: LatestFrame, clock: Callable[[], float],
                 sleep: Callable[[float], None], poll_hz: float = 100.0, sink=None,
                 on_first_frame=None, stall_tick_s: float = 0.1, records_kept: int = 600,
                 gc_freeze: bool = True, switch_interval_s: float | None = None) -> None:
        if not (math.isfinite(poll_hz) and poll_hz >= 10.0):
            raise ValueError(f"poll_hz must be >= 10, got {poll_hz}")
        self.app, self.vehicle, self.source = app, vehicle, source
        self.clock, self.sleep = clock, sleep
        self.period_s = 1.0 / poll_hz
        self.sink = sink
        self.on_first_frame = on_first_frame
        self.stall_tick_s = float(stall_tick_s)
        self.lock = threading.Lock()
        self.stats = RealtimeStats()
        if isinstance(records_kept, bool) or not isinstance(records_kept, int) or records_kept < 1:
            raise ValueError(f"records_kept must be a positive integer, got {records_kept!r}")
        self.records: deque = deque(maxlen=records_kept)
        if switch_interval_s is not None and not (math.isfinite(switch_interval_s) and switch_interval_s > 0):
            raise ValueError(f"switch_interval_s must be > 0 or None, got {switch_interval_s!r}")
        self.gc_freeze = bool(gc_freeze)
        self.switch_interval_s = switch_interval_s
        #: objects frozen for the run (0: not frozen), set by :meth:`run`
        self.gc_frozen = 0
        self.state_counts: Counter = Counter()
        self.records_total = 0
        self._prev_frame: np.ndarray | None = None
        self._stop = threading.Event()
        self._pending_capture_s: float | None = None  # capture time of a command not yet sent
        self._last_setpoints = vehicle.stats.setpoints_sent
        self._last_sp_t: float | None = None

    def stop(self) -> None:
        """Ask the loops to end (safe from any thread or a signal handler)."""
        self._stop.set()

    def _poll_locked(self, now: float) -> None:
        """``Vehicle.poll`` (the caller holds the lock), counting the setpoints it sent: the gap
        since the previous one, and the latency from the capture of the frame whose command
        it is the first to carry."""
        st = self.stats
        self.vehicle.poll(now)
        n = self.vehicle.stats.setpoints_sent
        if n != self._last_setpoints:
            if self._last_sp_t is not None:
                gap = now - self._last_sp_t
                st.setpoint_gaps_s.append(gap)
                _keep_longest(st.longest_setpoint_gaps, gap, now, st.LONGEST_KEPT)
            self._last_sp_t = now
            self._last_setpoints = n
            if self._pending_capture_s is not None:
                st.frame_to_setpoint_s.append(now - self._pending_capture_s)
                self._pending_capture_s = None

    def _keep(self, frame, rec) -> None:
        self.records.append(rec)
        self.records_total += 1
        self.state_counts[rec.state] += 1
        if self.sink is not None:
            self.sink(frame, rec)

    def _vision_in_charge(self) -> bool:
        """Whether the app is engaged on what the camera shows (ENGAGE … REACQUIRE): only
        then is a frozen picture a hazard. Before (IDLE, CONFIRM) a static scene from a
        synthetic camera may repeat byte for byte and is tracked as usual."""
        from follow.state import Mode

        mode = getattr(self.app, "mode", None)
        return mode in (Mode.ENGAGE, Mode.FOLLOW, Mode.COAST, Mode.HOLD, Mode.REACQUIRE)

    def _tick_without_frame(self) -> None:
        with self.lock:
            rec = self.app.tick(self.clock())
        self._keep(None, rec)

    def _process(self) -> None:
        from follow.app import AppError

        st = self.stats
        first = True
        try:
            while not self._stop.is_set():
                item = self.source.take(self.stall_tick_s)
                if item is None:
                    if self.source.ended:
                        break
                    # no frame: tick anyway, so a stalled camera still coasts and holds
                    st.stall_ticks += 1
                    self._tick_without_frame()
                    continue
                frame, t_cap, _index = item
                if self._vision_in_charge() and same_picture(frame, self._prev_frame):
                    st.frames_repeated += 1  # a frozen camera: no new information
                    self._tick_without_frame()
                    continue
                self._prev_frame = frame
                if first and self.on_first_frame is not None:
                    self.on_first_frame(frame)
                first = False
                try:
                    stage = self.app.track(frame)  # the slow part, without the lock
                except AppError as exc:
                    st.frames_rejected += 1
                    if st.frames_rejected == 1 or st.frames_rejected % 100 == 0:
                        log.warning("frame refused (%d so far): %s", st.frames_rejected, exc)
                    self._tick_without_frame()
                    continue
                with self.lock:
                    rec = self.app.decide(stage, t_cap, self.clock())
                    t_cmd = self.clock()
                    if rec.cmd_vel_ned_mps is not None:
                        self._pending_capture_s = t_cap
                    # what this frame decided goes out now, not at the link loop's next poll
                    self._poll_locked(self.clock())
                st.frames_processed += 1
                if rec.cmd_vel_ned_mps is not None:
                    st.frame_to_command_s.append(t_cmd - t_cap)
                self._keep(frame, rec)
        except Exception as exc:  # noqa: BLE001 - reported, the link loop then stops cleanly
            log.exception("processing failed")
            st.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._stop.set()

    def run(self, duration_s: float | None = None) -> RealtimeStats:
        """Run until the source ends, :meth:`stop` is called, or ``duration_s`` has passed.
        On the way out the vehicle is released (the autopilot's own failsafe takes over)."""
        restore_switch = self._set_up_interpreter()
        try:
            return self._run_loops(duration_s)
        finally:
            self._restore_interpreter(restore_switch)

    def _run_loops(self, duration_s: float | None) -> RealtimeStats:
        st = self.stats
        t0 = self.clock()
        self.source.start()
        worker = threading.Thread(target=self._process, name="processing", daemon=True)
        worker.start()
        last_poll = None
        next_t = t0
        try:
            while not self._stop.is_set():
                now = self.clock()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                with self.lock:
                    self._poll_locked(now)
                if last_poll is not None:
                    st.poll_gaps_s.append(now - last_poll)
                    _keep_longest(st.longest_poll_gaps, now - last_poll, now, st.LONGEST_KEPT)
                last_poll = now
                next_t += self.period_s
                wait = next_t - self.clock()
                if wait > 0:
                    self.sleep(wait)
                else:
                    next_t = self.clock()
        finally:
            self._stop.set()
            worker.join(timeout=5.0)
            self.source.stop()
            with self.lock:
                if self.vehicle.commanding:
                    self.vehicle.release()
                self.vehicle.poll(self.clock())
            st.frames_captured = self.source.captured
            st.frames_dropped = self.source.dropped
            st.duration_s = self.clock() - t0
        return st

    def _set_up_interpreter(self) -> float | None:
        """Freeze the set-up's objects and shorten the switch interval (see the class notes);
        returns the switch interval to restore (None: unchanged)."""
        if self.gc_freeze and gc.get_freeze_count() == 0:
            gc.collect()  # the set-up's garbage, before the clock starts
            gc.freeze()
            self.gc_frozen = gc.get_freeze_count()
            log.debug("froze %d objects for the run", self.gc_frozen)
        previous = sys.getswitchinterval()
        if self.switch_interval_s is not None and self.switch_interval_s < previous:
            sys.setswitchinterval(self.switch_interval_s)
            return previous
        return None

    def _restore_interpreter(self, switch_s: float | None) -> None:
        if switch_s is not None:
            sys.setswitchinterval(switch_s)
        if self.gc_frozen:
            gc.unfreeze()  # back to the oldest generation: collected as usual from now on
