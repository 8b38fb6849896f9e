"""Load: the real-time loop (``follow.realtime.RealtimeRunner``) for minutes at 30 or 60 frames/s
of 1280×720 simulator input — does the set point stream ever pause, does memory stay flat?

What runs is what ``follow run`` runs, in one process: the capture thread (``LatestFrame``,
paced at ``--fps`` like a camera), the processing thread (``FollowApp.track`` + ``decide``:
KAOT, geometry, estimator, state machine, control), the link loop (``Vehicle.poll`` at
100 Hz: telemetry in, the 20 Hz set point stream out), the status log and the tlog written as
it goes (``follow.status.StatusWriter``, ``link.tlog.TlogWriter``). The autopilot is the fake
PX4 (``sim.autopilot``) on an in-memory link, polled in the link loop's call (its physics at
100 Hz); it starts airborne in Hold, as ``follow sim --realtime`` does, and the app engages
OFFBOARD itself.

The camera (``--source``):

ring (default)
    The simulator's frames of the walk scenario, pre-rendered from the start pose
    (``--ring`` frames, played forwards and backwards), so the camera delivers exactly
    ``--fps`` whatever the computer does — rendering 1280×720 live costs about 16 ms a frame
    here, the whole period at 60 frames/s. The picture does not follow the vehicle's motion
    (open loop), so the simulated vehicle is tethered at the start pose (its motion undone
    after every physics step; the autopilot still takes and checks every setpoint) and the
    telemetry matches the pictures; the tracker, the app and the link do all their work. The ring's memory
    (``--ring`` × 2.7 MB) is in the RSS and is printed. Each frame delivered is a copy with its
    count in the top-left pixel, as a live sensor's noise makes every picture differ (the ring
    played back and forth repeated a picture whenever the one at a turning point was dropped,
    and the runner counted it as a frozen camera's).
live
    Rendered on the fly from the simulated vehicle's pose (closed loop) — as fast as the
    renderer allows, at most ``--fps``; the delivered rate is printed.

Figures: the longest gap between setpoints (budget: 2 × the 20 Hz period = 100 ms) and how
many gaps exceeded it (a pause), the longest gaps between the link loop's polls, frames
captured / processed / dropped, frame → command and frame → setpoint latency (median, p99),
peak RSS and its growth (mean RSS of the first minute vs the last minute; for runs under 3
minutes the first vs the last third; and the least-squares trend after the first window, MiB
per minute), the machine's load average at the start and the end. To find what a pause was:

* every cyclic garbage collection timed (``gc.callbacks``): per generation the count, mean,
  longest and total pause; a full one holds the GIL for as long as it traverses the heap;
* a watchdog thread that sleeps 10 ms again and again and records how late it wakes — how long
  no thread of the process could run (the GIL held, or the OS not scheduling it);
* the five longest set point gaps with their time in the run, the collections that overlapped
  each and the watchdog's lateness then; the five longest poll gaps with their times;
* the CPU seconds of each thread during the run (MainThread is the link loop).

Options for comparisons: ``--no-gc-freeze`` (the runner before issue 9: the set-up's heap not
frozen), ``--switch-interval-ms``, ``--gc-collect-every S`` (a full collection forced on the
processing thread every S seconds: the rare natural one made frequent, for short runs),
``--recorder`` (follow run's writer thread: status log, raw and annotated mp4).

Usage::

    python benchmarks/bench_load.py [--fps 30] [--minutes 10] [--size 1280x720]
                                    [--source ring|live] [--ring 24] [--json out.json]
                                    [--no-gc-freeze] [--switch-interval-ms MS]
                                    [--gc-collect-every S] [--recorder]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import resource
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

SETPOINT_PERIOD_S = 0.05  # LinkConfig.setpoint_rate_hz = 20


def rss_mib() -> float:
    """Resident set size now (MiB), from /proc/self/statm."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def loadavg() -> str:
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return "n/a"


class _PolledTogether:
    """The app's Vehicle with the fake autopilot stepped in the same poll (one process).

    With ``pin`` (``(pos_ned_m, yaw_rad, gimbal_pitch_rad)``) the simulated vehicle and gimbal
    are put back there after every step — a tethered vehicle whose telemetry matches the
    pre-rendered ring of pictures (the autopilot still takes, checks and acknowledges every
    setpoint; only its motion is undone)."""

    def __init__(self, vehicle, autopilot, pin=None) -> None:
        self._v, self.autopilot, self._pin = vehicle, autopilot, pin

    def poll(self, now_s: float) -> None:
        ap = self.autopilot
        ap.poll(now_s)
        if self._pin is not None:
            from sim.vehicle import GimbalState, MulticopterState

            pos, yaw, pitch = self._pin
            ap.vehicle = replace(MulticopterState.hovering(pos, yaw), t_s=ap.vehicle.t_s)
            if ap.gimbal_state is not None:
                ap.gimbal_state = GimbalState(t_s=ap.gimbal_state.t_s, pitch_rad=pitch)
        self._v.poll(now_s)

    def __getattr__(self, name):
        return getattr(self._v, name)


class _RssMonitor(threading.Thread):
    def __init__(self, clock, period_s: float = 1.0) -> None:
        super().__init__(name="rss", daemon=True)
        self.samples: list[tuple[float, float]] = []
        self.thread_cpu_s: dict[str, float] = {}  # the latest sample of each thread's CPU time
        self.thread_cpu0_s: dict[str, float] = {}  # the first sample (a thread started later: 0)
        self._clock, self._period = clock, period_s
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            self.samples.append((self._clock(), rss_mib()))
            cpu = _thread_cpu_s()
            if not self.thread_cpu0_s:
                self.thread_cpu0_s = dict(cpu)
            self.thread_cpu_s.update(cpu)
            self._halt.wait(self._period)

    def halt(self) -> None:
        self._halt.set()
        self.join(timeout=2.0)


class _GcTimer:
    """Times every cyclic garbage collection (``gc.callbacks``): per generation the count, the
    total and the longest pause; every collection of 5 ms or more and every full (generation 2)
    one with the monotonic time it ended (the first :attr:`KEEP`), to line them up with the
    longest set point gaps."""

    KEEP = 5_000

    def __init__(self, clock) -> None:
        self._clock = clock
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self.max_s = [0.0, 0.0, 0.0]
        self.events: list[tuple[float, float, int, int]] = []  # (end, duration, gen, collected)
        self.max_cpu_s = [0.0, 0.0, 0.0]
        self._start = self._start_cpu = 0.0
        self.since_s: float | None = None  # counted from here (the first frame) on
        self.before: list[tuple[float, int, float]] = []  # (ms, generation, CPU ms) of those before

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start, self._start_cpu = time.perf_counter(), time.thread_time()
            return
        dur = time.perf_counter() - self._start
        cpu = time.thread_time() - self._start_cpu  # the collection's own CPU time: load-independent
        g = info["generation"]
        if self.since_s is None:  # before the loop (the runner's own collection before it freezes)
            self.before.append((round(1e3 * dur, 1), g, round(1e3 * cpu, 1)))
            return
        if cpu > self.max_cpu_s[g]:
            self.max_cpu_s[g] = cpu
        self.count[g] += 1
        self.total_s[g] += dur
        if dur > self.max_s[g]:
            self.max_s[g] = dur
        if (dur >= 5e-3 or g == 2) and len(self.events) < self.KEEP:
            self.events.append((self._clock(), dur, g, info["collected"]))

    def __enter__(self) -> _GcTimer:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *exc) -> None:
        gc.callbacks.remove(self)

    def summary(self, duration_s: float) -> dict:
        return {f"gen{g}": {"count": self.count[g], "per_min": round(60.0 * self.count[g] / duration_s, 1)
                            if duration_s else None,
                            "total_ms": round(1e3 * self.total_s[g], 1), "max_ms": round(1e3 * self.max_s[g], 2),
                            "max_cpu_ms": round(1e3 * self.max_cpu_s[g], 2),
                            "mean_ms": round(1e3 * self.total_s[g] / self.count[g], 3) if self.count[g] else None}
                for g in range(3)}


class _Watchdog(threading.Thread):
    """A thread that sleeps ``period_s`` again and again and records how late it woke: its own
    scheduling lateness, i.e. how long no thread of ours could run Python code (the GIL held by
    one call, a collection) or the process was not scheduled (the OS)."""

    KEEP = 5_000

    def __init__(self, clock, period_s: float = 0.01) -> None:
        super().__init__(name="watchdog", daemon=True)
        self._clock, self._period = clock, period_s
        self._halt = threading.Event()
        self.wakeups = 0
        self.late: list[tuple[float, float]] = []  # (woke at, lateness) >= 20 ms, the first KEEP
        self.hist = [0] * 1001  # lateness in whole milliseconds (the last bin: 1 s or more)
        self.max_s = 0.0
        self.since_s: float | None = None  # counted from here (the first frame) on

    def run(self) -> None:
        while not self._halt.is_set():
            t = self._clock()
            time.sleep(self._period)
            now = self._clock()
            late = now - t - self._period
            if self.since_s is None or t < self.since_s:
                continue
            self.wakeups += 1
            self.hist[min(max(int(late * 1e3), 0), 1000)] += 1
            self.max_s = max(self.max_s, late)
            if late >= 0.02 and len(self.late) < self.KEEP:
                self.late.append((now, late))

    def halt(self) -> None:
        self._halt.set()
        self.join(timeout=2.0)

    def summary(self) -> dict:
        cum = np.cumsum(self.hist)
        n = int(cum[-1])

        def quantile(q: float) -> int | None:  # the bin (whole ms) holding the q-quantile
            return int(np.searchsorted(cum, q * n)) if n else None

        return {"period_ms": 1e3 * self._period, "wakeups": self.wakeups,
                "median_ms": quantile(0.5), "p99_ms": quantile(0.99),
                "max_ms": round(1e3 * self.max_s, 1), "over_20_ms": int(sum(self.hist[21:])),
                "over_50_ms": int(sum(self.hist[51:]))}


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of each live thread of this process, by thread name."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for t in threading.enumerate():
        try:
            with open(f"/proc/self/task/{t.native_id}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[t.name] = (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError, TypeError):
            continue
    return out


def _around(events, t0: float, t1: float, margin_s: float = 0.01):
    """The (end, duration, …) events that overlap [t0, t1]."""
    return [e for e in events if e[0] >= t0 - margin_s and e[0] - e[1] <= t1 + margin_s]


def run_load(fps: float = 30.0, duration_s: float = 600.0, size: tuple[int, int] = (1280, 720),
             source: str = "ring", ring_frames: int = 24, tracker: str = "kaot",
             out_dir: str | None = None, clock=time.monotonic, sleep=time.sleep,
             gc_freeze: bool = True, switch_interval_ms: float | None = None,
             gc_collect_every_s: float = 0.0, recorder: bool = False) -> dict:
    """Run the real-time loop for ``duration_s`` and return the figures (see the module notes).

    ``gc_freeze`` and ``switch_interval_ms`` go to the runner (``RealtimeRunner(gc_freeze=…,
    switch_interval_s=…)``; None: the runner's default); ``gc_freeze=False``
    is the runner as it was before issue 9. ``gc_collect_every_s``
    > 0: a full collection (``gc.collect()``) on the processing thread that often — the rare
    natural one made frequent, to see what it costs the set point stream in a short run.
    ``recorder``: the records go through ``follow run``'s writer thread
    (``follow.recording.RunRecorder``: status.jsonl, raw.mp4 and annotated.mp4 encoded as it
    goes) instead of a status line written on the processing thread."""
    import cv2

    import tracker as tracker_pkg
    from follow.app import FollowApp, app_tracker_params
    from follow.config import FollowConfig
    from follow.lockstep import SimOptions, build_scenario
    from follow.realtime import LatestFrame, RealtimeRunner, warm_up_tracker
    from follow.status import StatusWriter
    from link.camera import CameraConfig
    from link.tlog import TlogWriter
    from link.transport import memory_pair
    from link.vehicle import LinkConfig, Vehicle
    from sim.autopilot import FakeAutopilot
    from sim.camera import CameraMount, PinholeCamera, camera_pose
    from sim.render import Renderer, RenderParams
    from sim.vehicle import GimbalCommand, GimbalState, MulticopterState
    from tracker.base import Box

    cv2.setNumThreads(1)  # as follow run does
    w, h = size
    config = FollowConfig()
    t_setup = time.perf_counter()
    scenario = build_scenario(SimOptions(scenario="walk", width_px=w, height_px=h, fps=fps))
    camera = PinholeCamera(w, h, config.camera.hfov_rad)
    renderer = Renderer(camera, scenario.world, RenderParams(noise_seed=scenario.seed))
    height = config.control.follow_height_m
    start = scenario.start
    pos = (start.position_ned_m[0], start.position_ned_m[1], -height)
    pitch = -math.atan2(height - 1.0, scenario.follow_distance_m)

    ours, theirs = memory_pair()
    ap = FakeAutopilot("px4", transport=theirs, initial_state=MulticopterState.hovering(pos, start.yaw_rad))
    t0 = clock()
    ap.poll(t0)
    ap.set_armed(True, "load benchmark")
    ap.enter_mode(ap.personality.mode("AUTO.LOITER"), "load benchmark")
    ap.gimbal_manager.target = GimbalCommand(pitch_rad=pitch)
    ap.gimbal_state = GimbalState(t_s=t0, pitch_rad=pitch)

    folder = Path(out_dir or tempfile.mkdtemp(prefix="bench_load_"))
    folder.mkdir(parents=True, exist_ok=True)
    tlog = TlogWriter(folder / "flight.tlog", unix_offset_s=time.time() - time.monotonic())
    vehicle = Vehicle(ours, LinkConfig(camera=CameraConfig(resolution_px=(w, h))), tlog)
    polled = _PolledTogether(vehicle, ap, pin=(pos, start.yaw_rad, pitch) if source == "ring" else None)
    trk = tracker_pkg.create(tracker, **app_tracker_params(tracker))
    app = FollowApp(polled, trk, config, (w, h))
    if recorder:
        from follow.recording import RunRecorder

        rec_writer = RunRecorder(folder, fps, video=True, threshold=config.state.confidence_threshold,
                                 truth=False)
        write_record = rec_writer
    else:
        status = StatusWriter(folder / "status.jsonl")

        def write_record(frame, rec) -> None:
            status.write(rec)

    def render_at(world_t: float, vs=None):
        if vs is None:
            p, roll, pit, yaw, vel = np.asarray(pos, float), 0.0, 0.0, start.yaw_rad, np.zeros(3)
            gp, gy = pitch, 0.0
        else:
            p, roll, pit, yaw, vel = vs.position_ned_m, vs.roll_rad, vs.pitch_rad, vs.yaw_rad, vs.velocity_ned_mps
            gs = ap.gimbal_state
            gp, gy = (gs.pitch_rad, gs.yaw_rad) if gs is not None else (pitch, 0.0)
        pose = camera_pose(p, roll, pit, yaw, max(gp, -math.pi / 2), gy, CameraMount.gimbal())
        return renderer.render(pose, world_t, np.zeros(3), vel)

    first = render_at(0.0)
    box0 = first.truth.target.box
    ring: list[np.ndarray] = []
    if source == "ring":
        ring = [first.image] + [render_at(k / fps).image for k in range(1, ring_frames)]
    elif source != "live":
        raise ValueError(f"source must be 'ring' or 'live', got {source!r}")
    ring_mib = sum(f.nbytes for f in ring) / 2**20
    state = {"k": 0, "t0": None}

    def read():
        k = state["k"]
        state["k"] = k + 1
        if ring:
            n = len(ring)
            i = k % (2 * n - 2) if n > 1 else 0
            # a fresh buffer per frame, as a camera's read gives, stamped with its count in the
            # top-left pixel: a live sensor never repeats a picture byte for byte, and the runner
            # takes one that does for a frozen camera (frames_repeated) — the ring played back
            # and forth would, whenever the frame at a turning point is dropped
            out = ring[i if i < n else 2 * n - 2 - i].copy()
            out[0, 0, 0], out[0, 0, 1] = k % 256, k // 256 % 256
            return True, out
        if state["t0"] is None:
            state["t0"] = clock()
        return True, render_at(clock() - state["t0"], ap.vehicle).image

    next_collect = [None]

    def sink(frame, rec) -> None:
        write_record(frame, rec)
        if gc_collect_every_s > 0:
            now = clock()
            if next_collect[0] is None:
                next_collect[0] = now + gc_collect_every_s
            elif now >= next_collect[0]:
                next_collect[0] = now + gc_collect_every_s
                gc.collect()

    source_obj = LatestFrame(read, clock, sleep, pace_fps=fps)
    extra = {} if switch_interval_ms is None else {"switch_interval_s": switch_interval_ms / 1e3}
    instruments: list = []

    def on_first_frame(frame) -> None:
        app.select(Box(*box0))
        now = clock()
        for ins in instruments:  # the pauses, the collections, from the loop's first frame on
            ins.since_s = now

    runner = RealtimeRunner(app, polled, source_obj, clock, sleep, sink=sink,
                            on_first_frame=on_first_frame, gc_freeze=gc_freeze, **extra)
    warm_up_tracker(trk, first.image, Box(*box0))  # as follow run does, before the camera runs
    setup_s = time.perf_counter() - t_setup
    peak_setup = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss_setup = rss_mib()
    gc_objects_setup = len(gc.get_objects())
    switch_before = sys.getswitchinterval()
    load_start = loadavg()
    monitor = _RssMonitor(clock)
    watchdog = _Watchdog(clock)
    monitor.start()
    watchdog.start()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        with _GcTimer(clock) as gct:
            instruments[:] = [gct, watchdog]
            t_run0 = clock()
            stats = runner.run(duration_s)
    finally:
        watchdog.halt()
        monitor.halt()
        if recorder:
            rec_writer.close()
        else:
            status.close()
        vehicle.close()
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    load_end = loadavg()
    gc_objects_end = len(gc.get_objects())
    switch_ms = 1e3 * min(switch_before, runner.switch_interval_s or switch_before)
    s = stats.summary()
    # the longest set point gaps against the collections and the watchdog's lateness then
    worst = []
    for g in s["longest_setpoint_gaps"][:5]:
        t1 = g["end_s"]
        t0 = t1 - g["gap_ms"] / 1e3
        gcs = _around(gct.events, t0, t1)
        late = _around(watchdog.late, t0, t1)
        worst.append({"t_s": round(t1 - t_run0, 2), "gap_ms": round(g["gap_ms"], 1),
                      "gc": [f"gen{e[2]} {1e3 * e[1]:.1f} ms" for e in gcs],
                      "watchdog_late_ms": round(1e3 * max((e[1] for e in late), default=0.0), 1)})
    gaps = np.asarray(stats.setpoint_gaps_s)
    samples = monitor.samples
    span = samples[-1][0] - samples[0][0] if len(samples) > 1 else 0.0
    win = 60.0 if span >= 180.0 else span / 3.0
    first_rss = [r for t, r in samples if t - samples[0][0] <= win]
    last_rss = [r for t, r in samples if samples[-1][0] - t <= win]
    # the trend after the first window (the runner's record window fills in its first 20 s at
    # 30 frames/s): least-squares slope of the 1 s samples, MiB per minute
    later = [(t, r) for t, r in samples if t - samples[0][0] > win]
    slope = (float(np.polyfit([t for t, _ in later], [r for _, r in later], 1)[0]) * 60.0
             if len(later) >= 10 else None)
    total = runner.records_total
    share = {st: round(100.0 * n / total, 1) for st, n in runner.state_counts.items()} if total else {}
    # the stream "paused": a gap over 2 periods while the app was commanding
    return {
        "fps": fps, "size": f"{w}x{h}", "source": source, "ring_frames": len(ring),
        "ring_mib": round(ring_mib, 1), "duration_s": round(stats.duration_s, 1),
        "setup_s": round(setup_s, 1), "error": stats.error,
        "frames_captured": stats.frames_captured, "frames_processed": stats.frames_processed,
        "frames_dropped": stats.frames_dropped, "stall_ticks": stats.stall_ticks,
        "input_fps": round(stats.frames_captured / stats.duration_s, 2) if stats.duration_s else None,
        "processed_fps": round(stats.frames_processed / stats.duration_s, 2) if stats.duration_s else None,
        "setpoints": s["setpoints"],
        "setpoint_gap_max_ms": s["setpoint_gap_max_ms"],
        "setpoint_gap_p99_ms": float(np.percentile(gaps, 99) * 1e3) if gaps.size else None,
        "setpoint_gap_median_ms": float(np.median(gaps) * 1e3) if gaps.size else None,
        "pauses_over_2_periods": int(np.sum(gaps > 2 * SETPOINT_PERIOD_S + 1e-9)),
        "poll_gap_max_ms": s["poll_gap_max_ms"],
        "frame_to_command": s["frame_to_command"], "frame_to_setpoint": s["frame_to_setpoint"],
        "rss_peak_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "rss_peak_setup_mib": round(peak_setup, 1),
        "rss_after_setup_mib": round(rss_setup, 1),
        "rss_loop_max_mib": round(max((r for _t, r in samples), default=float("nan")), 1),
        "rss_first_mib": round(float(np.mean(first_rss)), 1) if first_rss else None,
        "rss_last_mib": round(float(np.mean(last_rss)), 1) if last_rss else None,
        "rss_window_s": round(win, 1),
        "rss_slope_mib_per_min": None if slope is None else round(slope, 3),
        "records_in_memory": len(runner.records),
        "records_total": runner.records_total,
        "frames_repeated": stats.frames_repeated, "frames_rejected": stats.frames_rejected,
        "state_share_pct": share,
        "cpu_s": round((cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime), 1),
        "load_start": load_start, "load_end": load_end,
        "gc": gct.summary(stats.duration_s), "gc_before_loop_ms": gct.before,
"gc_threshold": list(gc.get_threshold()),
        "gc_objects_setup": gc_objects_setup, "gc_objects_end": gc_objects_end,
        "gc_collect_every_s": gc_collect_every_s, "gc_frozen": runner.gc_frozen, "switch_interval_ms": round(switch_ms, 3),
        "watchdog": watchdog.summary(),
        # CPU seconds of each thread during the run (MainThread: the link loop)
        "thread_cpu_s": {k: round(v - monitor.thread_cpu0_s.get(k, 0.0), 1)
                         for k, v in sorted(monitor.thread_cpu_s.items())},
        "longest_setpoint_gaps": worst,
        "longest_poll_gaps": [{"t_s": round(g["end_s"] - t_run0, 2), "gap_ms": round(g["gap_ms"], 1)}
                              for g in s["longest_poll_gaps"][:5]],
        "recorder": recorder, "folder": str(folder),
    }


def _ms(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def format_result(r: dict) -> str:
    growth = (None if r["rss_first_mib"] is None or r["rss_last_mib"] is None
              else r["rss_last_mib"] - r["rss_first_mib"])
    f2c, f2s = r["frame_to_command"], r["frame_to_setpoint"]
    rows = [
        ("input", f"{r['size']} @ {r['fps']:g} fps, source {r['source']}"
                  + (f" ({r['ring_frames']} frames, {r['ring_mib']} MiB)" if r["ring_frames"] else "")
                  + ("; follow run's writer thread (status log + raw and annotated mp4)" if r["recorder"]
                     else "; status log written on the processing thread")),
        ("duration", f"{r['duration_s']} s (set-up {r['setup_s']} s), CPU {r['cpu_s']} s"),
        ("frames", f"{r['frames_captured']} captured ({r['input_fps']} /s), {r['frames_processed']} "
                   f"processed ({r['processed_fps']} /s), {r['frames_dropped']} dropped, "
                   f"{r['stall_ticks']} stall ticks, {r['frames_repeated']} repeated, "
                   f"{r['frames_rejected']} refused"),
        ("setpoint stream", f"{r['setpoints']} setpoints; gap median {_ms(r['setpoint_gap_median_ms'])} "
                            f"ms, p99 {_ms(r['setpoint_gap_p99_ms'])} ms, longest "
                            f"{_ms(r['setpoint_gap_max_ms'])} ms (budget 100); gaps > 100 ms: "
                            f"{r['pauses_over_2_periods']}; longest poll gap {_ms(r['poll_gap_max_ms'])} ms"),
        ("frame → command", f"median {_ms(f2c['median_ms'])} ms, p99 {_ms(f2c['p99_ms'])} ms"),
        ("frame → setpoint", f"median {_ms(f2s['median_ms'])} ms, p99 {_ms(f2s['p99_ms'])} ms "
                             f"(n {f2s['n']})"),
        ("memory", f"peak RSS {r['rss_peak_mib']} MiB (set-up alone {r['rss_peak_setup_mib']}: the "
                   f"simulator's ground texture); RSS after set-up {r['rss_after_setup_mib']} MiB, "
                   f"largest in the loop {r['rss_loop_max_mib']} MiB (1 s samples); mean RSS first {r['rss_window_s']:g} s "
                   f"{r['rss_first_mib']} MiB, last {r['rss_window_s']:g} s {r['rss_last_mib']} MiB "
                   f"(growth {_ms(growth)} MiB; trend after the first {r['rss_window_s']:g} s "
                   f"{'n/a' if r['rss_slope_mib_per_min'] is None else format(r['rss_slope_mib_per_min'], '+.3f')}"
                   f" MiB/min); {r['records_in_memory']} of {r['records_total']} status "
                   "records kept in memory by the runner (all of them in status.jsonl)"),
        ("states", ", ".join(f"{k} {v} %" for k, v in r["state_share_pct"].items())),
        ("longest setpoint gaps", "; ".join(
            f"{g['gap_ms']} ms at {g['t_s']} s (collections then: {', '.join(g['gc']) or 'none'}; "
            f"watchdog {g['watchdog_late_ms'] or '< 20'} ms late)" for g in r["longest_setpoint_gaps"]) or "n/a"),
        ("longest poll gaps", ", ".join(f"{g['gap_ms']} ms at {g['t_s']} s" for g in r["longest_poll_gaps"])
         or "n/a"),
        ("garbage collections", "; ".join(
            f"{k}: {v['count']} ({v['per_min']}/min), mean {v['mean_ms']} ms, longest {v['max_ms']} ms "
            f"(CPU {v['max_cpu_ms']} ms), "
            f"total {v['total_ms']} ms" for k, v in r["gc"].items())
            + f"; thresholds {tuple(r['gc_threshold'])}, {r['gc_objects_setup']} tracked objects after "
              f"set-up, {r['gc_objects_end']} at the end, {r['gc_frozen']} frozen for the run; "
              f"switch interval {r['switch_interval_ms']:g} ms"
              + (f"; a forced full collection every {r['gc_collect_every_s']:g} s" if r["gc_collect_every_s"] else "")
              + "; before the loop: " + (", ".join(f"gen{g} {ms} ms (CPU {cpu} ms)" for ms, g, cpu in r["gc_before_loop_ms"])
                                       or "none")),
        ("watchdog", f"woke every {r['watchdog']['period_ms']:g} ms: lateness median "
                     f"{r['watchdog']['median_ms']} ms, p99 {r['watchdog']['p99_ms']} ms, longest "
                     f"{r['watchdog']['max_ms']} ms; > 20 ms {r['watchdog']['over_20_ms']}×, "
                     f"> 50 ms {r['watchdog']['over_50_ms']}×"),
        ("CPU per thread", ", ".join(f"{k} {v} s" for k, v in r["thread_cpu_s"].items())),
        ("load average", f"{r['load_start']} at the start, {r['load_end']} at the end "
                         f"({os.cpu_count()} CPUs)"),
    ]
    if r["error"]:
        rows.append(("error", r["error"]))
    return "\n".join(f"| {k} | {v} |" for k, v in [("figure", "value"), ("---", "---"), *rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--source", default="ring", choices=("ring", "live"))
    ap.add_argument("--ring", type=int, default=24, help="ring frames (default 24)")
    ap.add_argument("--tracker", default="kaot")
    ap.add_argument("--out", default=None, help="folder for status.jsonl and flight.tlog (default: a temp dir)")
    ap.add_argument("--json", default=None, metavar="FILE")
    ap.add_argument("--no-gc-freeze", action="store_true",
                    help="do not freeze the set-up's objects for the run (the runner before issue 9)")
    ap.add_argument("--switch-interval-ms", type=float, default=None,
                    help="sys.setswitchinterval for the run (default: Python's, 5 ms)")
    ap.add_argument("--gc-collect-every", type=float, default=0.0, metavar="S",
                    help="force a full garbage collection on the processing thread every S seconds "
                         "(a stress test of the rare natural one; default 0: never)")
    ap.add_argument("--recorder", action="store_true",
                    help="write through follow run's writer thread (status log, raw and annotated "
                         "mp4) instead of the status log alone on the processing thread")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    r = run_load(args.fps, args.minutes * 60.0, (w, h), args.source, args.ring, args.tracker, args.out,
                 gc_freeze=not args.no_gc_freeze, switch_interval_ms=args.switch_interval_ms,
                 gc_collect_every_s=args.gc_collect_every, recorder=args.recorder)
    print(format_result(r))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1), encoding="utf-8")
    ok = r["error"] is None and r["pauses_over_2_periods"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
