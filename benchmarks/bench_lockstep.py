"""Where a lock-step tick goes: the whole `follow sim` loop with a per-stage breakdown.

    python benchmarks/bench_lockstep.py                      # walk, px4, kaot, 640x480, 10 s,
                                                             # serial then pipelined
    python benchmarks/bench_lockstep.py --modes pipelined --duration 20 --size 1280x720 --no-video
    python benchmarks/bench_lockstep.py --repeat 2            # serial, pipelined, serial, pipelined

It runs what ``follow sim`` runs (scenario, fake autopilot, renderer, app, tlog, run folder with
status log, truth, raw and annotated video) in a temporary folder and times each stage of every
frame with ``time.perf_counter`` wrapped around the objects' methods (the code under test is not
changed). Prints per stage the median, p99 and mean ms per frame and the share of the frame loop,
the speed factor (simulated s per wall s of the frame loop, as ``follow sim`` reports it), the
load average, and the peak resident memory. With both modes (``--modes serial,pipelined``, the
default) the runs go back to back in one process (``--repeat``: alternating) and a last line
compares them: on a shared machine only such ratios mean something.

Serial (``SimOptions.pipeline`` False): every stage on the loop thread, the command at the
frame's own time. Pipelined: ``track`` runs on a worker thread while the loop thread advances
the physics and renders the next frame; ``wait`` is the loop thread waiting for it (what the
overlap did not hide), and track's figures are the worker's own (wall and that thread's CPU).

``--helper-threads on`` (or ``auto``: when the machine has a core to spare) gives the serial loop
the runner's experimental helper threads (the ground warp, half of each feature stack, the
tracker's model update; the header says when they ran): the stage figures are then the loop
thread's, the helpers' CPU is in "other threads' CPU", and ``track`` is the detection only.

Stages:

  autopilot   FakeAutopilot.poll (physics, telemetry out, setpoints in)   × polls per frame
  link        Vehicle.poll (parse telemetry, send setpoints; tlog)        × polls per frame + 1
  render      Renderer.render (camera image of the simulated world)
  truth       the simulator's truth per frame (projection of the target)
  track       FollowApp.track (the tracker); pipelined: FollowApp.track_ahead or track on the
              worker thread, which hands the frame to the tracker's child process and waits
              (wall; the child's own CPU on a line of its own)
  decide      FollowApp.decide (geometry, estimate, state machine, control, link commands)
  record      the recorder (status line, truth line, raw + annotated video) as the loop sees it
              (with the writer thread: the hand-over, plus any wait for a full queue)
  wait        pipelined: the loop thread waiting for the tracker thread
  close       closing the recorder after the loop (the writer thread finishing its queue)
  other       the rest of the frame loop (progress, bookkeeping)
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


class _Timer:
    """Wall time (perf_counter) and this thread's CPU time (thread_time) per stage and frame."""

    def __init__(self) -> None:
        self.frame: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.rows: list[dict[str, float]] = []
        self.cpu_rows: list[dict[str, float]] = []

    def wrap(self, name: str, fn):
        perf, cpu = time.perf_counter, time.thread_time

        def timed(*a, **kw):
            t0, c0 = perf(), cpu()
            try:
                return fn(*a, **kw)
            finally:
                self.frame[name] = self.frame.get(name, 0.0) + 1000.0 * (perf() - t0)
                self.cpu[name] = self.cpu.get(name, 0.0) + 1000.0 * (cpu() - c0)

        return timed

    def end_frame(self, wall_ms: float, cpu_ms: float) -> None:
        for row, total, into in ((dict(self.frame), wall_ms, self.rows),
                                 (dict(self.cpu), cpu_ms, self.cpu_rows)):
            row["other"] = total - sum(row.values())
            row["frame"] = total
            into.append(row)
        self.frame, self.cpu = {}, {}


class _WorkerTimer:
    """Per-call wall and CPU (the calling thread's) of a function that runs on another thread."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def wrap(self, fn):
        perf, cpu = time.perf_counter, time.thread_time

        def timed(*a, **kw):
            t0, c0 = perf(), cpu()
            try:
                return fn(*a, **kw)
            finally:
                self.wall.append(1000.0 * (perf() - t0))
                self.cpu.append(1000.0 * (cpu() - c0))

        return timed


def _process_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; NaN elsewhere)."""
    if pid is None:
        return math.nan
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _process_peak_mb(pid: int | None) -> float:
    """Peak resident memory of process ``pid`` so far, MB (Linux /proc VmHWM; NaN elsewhere)."""
    if pid is None:
        return math.nan
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return math.nan


def measure(args, pipeline: bool) -> dict:
    """One run of the lock-step loop; prints its per-stage table, returns its figures."""
    from follow.config import FollowConfig
    from follow.lockstep import LockstepSim, SimOptions
    from follow.recording import RunRecorder

    w, h = (int(v) for v in args.size.lower().split("x"))
    opts = SimOptions(scenario=args.scenario, autopilot=args.autopilot, tracker=args.tracker,
                      duration_s=args.duration, width_px=w, height_px=h, fps=args.fps,
                      pipeline=pipeline)
    config = FollowConfig()
    tmp = tempfile.TemporaryDirectory() if args.keep is None else None
    folder = Path(args.keep) / ("pipelined" if pipeline else "serial") if args.keep else Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    timer = _Timer()
    worker = _WorkerTimer()
    recorder = RunRecorder(folder, args.fps, video=not args.no_video,
                           threshold=config.state.confidence_threshold, threaded=not args.sync_recorder)
    state = {"t": None, "c": None}

    def progress(done_s, total_s, rec) -> None:
        now, cpu = time.perf_counter(), time.thread_time()
        if state["t"] is not None:
            timer.end_frame(1000.0 * (now - state["t"]), 1000.0 * (cpu - state["c"]))
        else:
            timer.frame, timer.cpu = {}, {}
            state["cpu0"] = (time.process_time(), cpu)
        state["t"], state["c"] = now, cpu

    sim = LockstepSim(opts, config, tlog_path=recorder.tlog_path,
                      frame_sink=timer.wrap("record", recorder), progress=progress,
                      helper_threads={"auto": None, "on": True, "off": False}[args.helper_threads])
    sim.autopilot.poll = timer.wrap("autopilot", sim.autopilot.poll)
    sim.vehicle.poll = timer.wrap("link", sim.vehicle.poll)
    sim.renderer.render = timer.wrap("render", sim.renderer.render)
    sim._truth = timer.wrap("truth", sim._truth)
    if pipeline:  # the worker tracks each frame ahead of its predecessor's decision, or again
        sim.app.track = worker.wrap(sim.app.track)
        sim.app.track_ahead = worker.wrap(sim.app.track_ahead)
    else:
        sim.app.track = timer.wrap("track", sim.app.track)
    sim.app.decide = timer.wrap("decide", sim.app.decide)
    load0 = os.getloadavg()[0]
    child = getattr(sim.app.tracker, "pid", None)  # pipelined: the tracker's own process
    child_cpu0 = _process_cpu_s(child)
    run = sim.run()
    child_cpu = _process_cpu_s(child) - child_cpu0
    child_peak_mb = _process_peak_mb(child)
    proc1, main1 = time.process_time(), time.thread_time()
    t0 = time.perf_counter()
    recorder.close()
    close_ms = 1000.0 * (time.perf_counter() - t0)
    sim.close()
    load1 = os.getloadavg()[0]
    assert run.options.pipeline == pipeline, "the runner fell back to the serial loop"
    # frame 0 (the tracker's initialisation, a first JIT) is not a steady-state frame: the rows
    # start at the end of frame 0
    rows = timer.rows
    n = len(rows)
    names = ["autopilot", "link", "render", "truth", "track", "decide", "record", "other", "frame"]
    if pipeline:
        # the wait for the tracker thread happens in the loop outside any wrapped call: it is
        # part of "other"; the run's total of it is spread evenly for the table's mean
        names.insert(names.index("other"), "wait")
        wait_ms = 1000.0 * run.tracker_wait_s / max(len(run.records), 1)
    frame_mean = float(np.mean([r["frame"] for r in rows]))
    mode = ("pipelined (tracker on a worker thread ahead of the previous frame's decision, "
            f"decision one frame later; {run.ahead_discarded} frames tracked again)") if pipeline else "serial"
    print(f"lock-step {mode}: {args.scenario}/{args.autopilot}/{args.tracker} {w}x{h} @ {args.fps:g} fps, "
          f"{run.sim_time_s:g} s simulated, video {'off' if args.no_video else 'on'}, recorder "
          f"{'in the loop' if args.sync_recorder else 'on its writer thread'}"
          f"{', helper threads (ground warp, half the features, model update)' if sim.helper_threads else ''}; "
          f"{n} frames (the first, with the tracker's initialisation, left out), ms per frame:")
    print(f"  {'stage':10s} {'median':>8s} {'p99':>8s} {'mean':>8s} {'share':>7s} {'cpu mean':>9s}"
          "   (wall ms; cpu: the loop thread's CPU ms, less sensitive to other load)")
    track_worker = None
    for name in names:
        if name == "track" and pipeline:
            xs, cs = np.array(worker.wall[1:]), np.array(worker.cpu[1:])  # [0]: initialisation
            track_worker = (float(xs.mean()), float(cs.mean()))
            print(f"  {'track':10s} {np.median(xs):8.2f} {np.percentile(xs, 99):8.2f} {xs.mean():8.2f} "
                  f"{'(worker)':>7s} {cs.mean():9.2f}   (the tracker thread's wall and CPU)")
            if math.isfinite(child_cpu):
                print(f"  {'':10s} {'':8s} {'':8s} {'':8s} {'':7s} {1000.0 * child_cpu / max(n + 1, 1):9.2f}"
                      f"   (CPU of the tracker's child process, pid {child})")
            continue
        if name == "wait":
            print(f"  {'wait':10s} {'':8s} {'':8s} {wait_ms:8.2f} {100.0 * wait_ms / frame_mean:6.1f}% "
                  f"{'':9s}   (in 'other': the loop waiting for the tracker)")
            continue
        xs = np.array([r.get(name, 0.0) for r in rows])
        cs = np.array([r.get(name, 0.0) for r in timer.cpu_rows])
        share = 100.0 * xs.mean() / frame_mean if name != "frame" else 100.0
        print(f"  {name:10s} {np.median(xs):8.2f} {np.percentile(xs, 99):8.2f} {xs.mean():8.2f} "
              f"{share:6.1f}% {cs.mean():9.2f}")
    proc0, main0 = state["cpu0"]
    others = ((proc1 - proc0) - (main1 - main0)) * 1000.0 / max(n, 1)
    print(f"  other threads' CPU ({'the tracker thread, ' if pipeline else ''}the recorder's writer "
          f"thread, OpenCV/numba workers): {others:.2f} ms per frame")
    print(f"  close      {close_ms:8.1f} ms once (recorder flush after the loop)")
    wall = run.wall_time_s + close_ms / 1000.0
    print(f"speed factor {run.speed_factor:.2f}x real time (frame loop, as follow sim reports); "
          f"{run.sim_time_s / wall:.2f}x with the recorder's close")
    print(f"load average {load0:.2f} at start, {load1:.2f} at end (uptime)", flush=True)
    if tmp is not None:
        tmp.cleanup()
    return {"mode": "pipelined" if pipeline else "serial", "speed": run.speed_factor,
            "speed_with_close": run.sim_time_s / wall, "frame_ms": frame_mean,
            "load": (load0, load1), "track_worker": track_worker, "child_peak_mb": child_peak_mb}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="walk")
    ap.add_argument("--autopilot", default="px4")
    ap.add_argument("--tracker", default="kaot")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--modes", default="serial,pipelined",
                    help="comma-separated: serial, pipelined (default both, back to back)")
    ap.add_argument("--repeat", type=int, default=1, help="run the modes this many times, alternating")
    ap.add_argument("--no-video", action="store_true")
    ap.add_argument("--sync-recorder", action="store_true",
                    help="write the run folder in the loop's thread (the recorder before its writer thread)")
    ap.add_argument("--helper-threads", choices=("auto", "on", "off"), default="off",
                    help="serial: the runner's helper threads (ground warp, half the features, the "
                         "model update; off by default, as in follow sim); auto: when the load leaves "
                         "a core free (follow.lockstep.spare_core)")
    ap.add_argument("--switch-interval-ms", type=float, default=None,
                    help="sys.setswitchinterval for the run (Python's default: 5 ms)")
    ap.add_argument("--keep", default=None, metavar="DIR", help="write the run folders under here")
    args = ap.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("serial", "pipelined")]
    if bad or not modes:
        ap.error(f"--modes: serial and/or pipelined, got {args.modes!r}")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if args.switch_interval_ms is not None:
        sys.setswitchinterval(args.switch_interval_ms / 1000.0)
    import cv2

    cv2.setNumThreads(1)
    results = []
    for _ in range(max(1, args.repeat)):
        for m in modes:
            results.append(measure(args, m == "pipelined"))
            print()
    by = {m: [r for r in results if r["mode"] == m] for m in modes}
    for m, rs in by.items():
        sp = [r["speed"] for r in rs]
        print(f"{m:9s}: speed factor {' '.join(f'{x:.2f}x' for x in sp)} (median {np.median(sp):.2f}x), "
              f"frame loop {np.median([r['frame_ms'] for r in rs]):.2f} ms per frame, load "
              + ", ".join(f"{a:.1f}->{b:.1f}" for a, b in (r["load"] for r in rs)))
    if len(by) == 2:
        ratio = np.median([r["speed"] for r in by["pipelined"]]) / np.median([r["speed"] for r in by["serial"]])
        print(f"pipelined / serial speed: {ratio:.2f}x (medians; back to back in one process)")
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_mb = max((r["child_peak_mb"] for r in results if math.isfinite(r["child_peak_mb"])),
                   default=math.nan)
    print(f"peak RSS: {rss_kb / 1024:.1f} MB"
          + (f"; the tracker's child process (pipelined) {child_mb:.1f} MB" if math.isfinite(child_mb) else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
