"""Real-time latency of the follow loop: frame capture → command → setpoint, with KAOT.

    python benchmarks/bench_realtime.py                        # 640x480, 30 fps, 20 s
    python benchmarks/bench_realtime.py --size 1280x720
    python benchmarks/bench_realtime.py --setpoint-on-command  # as follow run sends them
    python benchmarks/bench_realtime.py --context-spread       # KAOT's spread context frames
    python benchmarks/bench_realtime.py --train-inline         # KAOT's model update before the command

What runs is `follow run`'s real-time runner (``follow.realtime.RealtimeRunner``: capture,
processing and link threads, the real clock, the writer-thread recorder of the run folder) with
the app's tracker, against the fake PX4 hovering armed in position hold, on an in-memory link
polled with the app's vehicle (the autopilot is another computer in the field; here it costs a
few per cent of a core). The camera is a clip of the simulated ``walk`` scenario rendered first
in lock-step (the drone following, so the person stays in view) and played forward and back at
``--fps`` from memory, so that no rendering or decoding competes with the app.

Prints, per processed frame: capture → command handed to the link (``frame_to_command``) and
capture → the first setpoint sent after it (``frame_to_setpoint``, adds the wait for the link's
next 20 Hz slot), median, p99, max; frames captured/processed/dropped; the longest setpoint gap;
the tracker's own time (median, p99) from the status records; the load average; peak RSS.

The tracker is set up as `follow run` sets it up: KAOT's model update runs on its helper thread
after the box is returned (``follow.realtime.train_in_background``), so the tracker figures are
the detection's; ``--train-inline`` keeps the update inside ``update`` (before the command).

``--setpoint-on-command`` turns on ``LinkConfig.setpoint_on_command`` (what `follow run` uses):
a new velocity command re-phases the setpoint stream so that the next poll — the one the
processing thread makes right after ``decide`` — sends it at once, instead of at the next slot.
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


def _clip(size: tuple[int, int], fps: float, seconds: float):
    """Frames of the walk scenario with the drone following (lock-step), and the start box."""
    from follow.config import FollowConfig
    from follow.lockstep import LockstepSim, SimOptions

    frames = []
    sim = LockstepSim(SimOptions(scenario="walk", duration_s=seconds, width_px=size[0],
                                 height_px=size[1], fps=fps), FollowConfig(),
                      frame_sink=lambda img, rec, truth: frames.append(img))
    try:
        run = sim.run()
    finally:
        sim.close()
    box = next(r.box for r in run.records if r.box is not None)
    return frames, box


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of real time")
    ap.add_argument("--clip", type=float, default=4.0, help="seconds of rendered clip (played back and forth)")
    ap.add_argument("--tracker", default="kaot")
    ap.add_argument("--context-spread", action="store_true", help="KAOT context_spread=True")
    ap.add_argument("--train-inline", action="store_true",
                    help="KAOT's model update (and its ring search while lost) before the "
                         "command, not on its helper threads (follow run leaves both to them: "
                         "follow.realtime.train_in_background)")
    ap.add_argument("--setpoint-on-command", action="store_true",
                    help="emulate the proposed link hook: a new command is sent at once")
    ap.add_argument("--no-record", action="store_true", help="no run folder (status log, videos)")
    args = ap.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)
    import tracker as tracker_pkg
    from follow.app import FollowApp, app_tracker_params
    from follow.config import FollowConfig
    from follow.realtime import LatestFrame, RealtimeRunner, train_in_background, warm_up_tracker
    from follow.recording import RunRecorder
    from link.camera import CameraConfig
    from link.transport import memory_pair
    from link.vehicle import LinkConfig, Vehicle
    from sim.autopilot import FakeAutopilot
    from sim.vehicle import GimbalCommand, GimbalState, MulticopterState
    from tracker.base import Box

    w, h = (int(v) for v in args.size.lower().split("x"))
    t0 = time.perf_counter()
    frames, box = _clip((w, h), args.fps, args.clip)
    clip_s = time.perf_counter() - t0
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))  # forth and back

    class PolledTogether:
        """The app's vehicle with the fake autopilot polled in the same call."""

        def __init__(self, vehicle, autopilot) -> None:
            self._v, self.ap = vehicle, autopilot

        def poll(self, now_s: float) -> None:
            self.ap.poll(now_s)
            self._v.poll(now_s)

        def __getattr__(self, name):
            return getattr(self._v, name)

    ours, theirs = memory_pair()
    config = FollowConfig()
    height = config.control.follow_height_m
    autopilot = FakeAutopilot("px4", transport=theirs,
                              initial_state=MulticopterState.hovering((0.0, 0.0, -height)))
    now = time.monotonic()
    autopilot.poll(now)
    autopilot.set_armed(True, "bench")
    autopilot.enter_mode(autopilot.personality.mode("AUTO.LOITER"), "bench")
    pitch = -math.atan2(height - 1.0, config.control.follow_distance_m)
    autopilot.gimbal_manager.target = GimbalCommand(pitch_rad=pitch)
    autopilot.gimbal_state = GimbalState(t_s=now, pitch_rad=pitch)
    link_cfg = LinkConfig(camera=CameraConfig(resolution_px=(w, h)),
                          setpoint_on_command=bool(args.setpoint_on_command))
    vehicle = PolledTogether(Vehicle(ours, link_cfg), autopilot)
    overrides = {"context_spread": True} if args.context_spread else {}
    trk = tracker_pkg.create(args.tracker, **app_tracker_params(args.tracker, overrides))
    background = False if args.train_inline else train_in_background(trk)
    warm_up_tracker(trk, frames[0], Box(*box))
    app = FollowApp(vehicle, trk, config, (w, h))
    track_cpu_ms: list[float] = []
    track = app.track

    def timed_track(frame):  # the processing thread's CPU time in the tracker (load-robust)
        c0 = time.thread_time()
        try:
            return track(frame)
        finally:
            track_cpu_ms.append(1000.0 * (time.thread_time() - c0))

    app.track = timed_track

    state = {"i": 0}

    def read():
        img = frames[order[state["i"] % len(order)]]
        state["i"] += 1
        return True, img

    tmp = tempfile.TemporaryDirectory()
    recorder = None if args.no_record else RunRecorder(tmp.name, args.fps, truth=False,
                                                       threshold=config.state.confidence_threshold)
    source = LatestFrame(read, time.monotonic, time.sleep, pace_fps=args.fps)
    runner = RealtimeRunner(app, vehicle, source, time.monotonic, time.sleep,
                            sink=recorder, on_first_frame=lambda f: app.select(Box(*box)))
    load0 = os.getloadavg()[0]
    stats = runner.run(args.duration)
    if recorder is not None:
        recorder.close()
    load1 = os.getloadavg()[0]
    tmp.cleanup()
    s = stats.summary()
    states = [r.state for r in runner.records]
    track_wall = np.array([r.timings_ms["track"] for r in runner.records if "track" in r.timings_ms])

    def row(name, d):
        if not d["n"]:
            return f"  {name:18s} (none)"
        return (f"  {name:18s} median {d['median_ms']:6.1f} ms   p99 {d['p99_ms']:6.1f} ms   "
                f"max {d['max_ms']:6.1f} ms   (n={d['n']})")

    print(f"real-time {args.tracker}{' context_spread' if args.context_spread else ''} {w}x{h} @ "
          f"{args.fps:g} fps, {stats.duration_s:.1f} s; link: "
          f"{'setpoint on command' if args.setpoint_on_command else 'setpoints at the 20 Hz slots'}; "
          f"recording {'off' if args.no_record else 'on (writer thread)'}; model update "
          f"{'in the background' if background else 'inline'}; clip of {len(frames)} frames "
          f"rendered in {clip_s:.1f} s")
    print(f"  frames             {stats.frames_captured} captured, {stats.frames_processed} processed, "
          f"{stats.frames_dropped} dropped")
    print(row("frame -> command", s["frame_to_command"]))
    print(row("frame -> setpoint", s["frame_to_setpoint"]))
    if track_wall.size:
        print(f"  tracker (wall)     median {np.median(track_wall):6.1f} ms   p99 "
              f"{np.percentile(track_wall, 99):6.1f} ms   max {track_wall.max():6.1f} ms")
    cpu = np.array(track_cpu_ms[1:])
    if cpu.size:
        print(f"  tracker (CPU)      median {np.median(cpu):6.1f} ms   p99 "
              f"{np.percentile(cpu, 99):6.1f} ms   max {cpu.max():6.1f} ms   (its thread's CPU time: "
              "what the latency tends to on an idle machine"
              + ("; the model update's is on its helper thread)" if background else ")"))
    gap = s["setpoint_gap_max_ms"]
    print(f"  setpoint gap max   {'-' if gap is None else f'{gap:.1f} ms'} ({s['setpoints']} setpoints); "
          f"link poll gap max {s['poll_gap_max_ms']:.1f} ms")
    shares = {k: round(100.0 * states.count(k) / len(states), 1) for k in dict.fromkeys(states)}
    print(f"  states             {shares}")
    print(f"load average {load0:.2f} at start, {load1:.2f} at end (uptime); "
          f"{os.cpu_count()} CPUs")
    clip_mb = sum(f.nbytes for f in frames) / 2**20
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.1f} MB "
          f"(of which the clip held in memory: {clip_mb:.0f} MB)")
    if stats.error:
        print(f"error: {stats.error}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
