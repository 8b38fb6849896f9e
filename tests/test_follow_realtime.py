"""The real-time runner: a slow tracker makes frames drop (never queue) and never stalls the
setpoint stream; a pilot override stops all commanding. Real threads and the real clock, the
fake autopilot on an in-memory link (no network)."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest

from follow.app import FollowApp
from follow.config import FollowConfig
from follow.realtime import LatestFrame, RealtimeRunner
from link.transport import memory_pair
from link.vehicle import LinkConfig, Vehicle
from sim.autopilot import FakeAutopilot
from sim.vehicle import GimbalCommand, GimbalState, MulticopterState
from tracker.base import Box, TrackResult

W, H = 320, 240


class SlowTracker:
    """Reports a person-sized box at the image centre, confidently, after ``delay_s``."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.updates = 0

    def init(self, frame, box) -> None:
        self.box = box

    def update(self, frame) -> TrackResult:
        time.sleep(self.delay_s)  # stands for a slow frame; releases the GIL like numba/FFT do
        self.updates += 1
        return TrackResult(self.box, 0.95, 1.0)


class PolledTogether:
    """The app's Vehicle, with the fake autopilot polled in the same call (one process)."""

    def __init__(self, vehicle: Vehicle, ap: FakeAutopilot) -> None:
        self._v, self.ap = vehicle, ap

    def poll(self, now_s: float) -> None:
        self.ap.poll(now_s)
        self._v.poll(now_s)

    def __getattr__(self, name):
        return getattr(self._v, name)


def _setup(delay_s: float, stall_after_s: float | None = None):
    ours, theirs = memory_pair()
    pos = (0.0, 0.0, -8.0)
    ap = FakeAutopilot("px4", transport=theirs, initial_state=MulticopterState.hovering(pos))
    t0 = time.monotonic()
    ap.poll(t0)
    ap.set_armed(True, "test")
    ap.enter_mode(ap.personality.mode("AUTO.LOITER"), "test")
    pitch = -math.atan2(7.0, 8.0)
    ap.gimbal_manager.target = GimbalCommand(pitch_rad=pitch)
    ap.gimbal_state = GimbalState(t_s=t0, pitch_rad=pitch)
    vehicle = PolledTogether(Vehicle(ours, LinkConfig(camera=None)), ap)
    trk = SlowTracker(delay_s)
    app = FollowApp(vehicle, trk, FollowConfig(), (W, H))
    frame = np.full((H, W, 3), 90, np.uint8)
    period = 1.0 / 30.0
    count = [0]

    start = time.monotonic()
    stop = threading.Event()

    def read():
        time.sleep(period)
        if stall_after_s is not None and time.monotonic() - start > stall_after_s:
            stop.wait(30.0)  # the camera stalls: read blocks, as a dead stream's read does
            return False, None
        # a live camera: no two pictures are byte-identical (sensor noise); a frozen one repeats
        count[0] += 1
        live = frame.copy()
        live[0, 0, 0] = count[0] % 256
        live[0, 0, 1] = count[0] // 256 % 256
        return True, live if not getattr(runner, "frozen", False) else frame

    source = LatestFrame(read, time.monotonic, time.sleep)
    runner = RealtimeRunner(app, vehicle, source, time.monotonic, time.sleep,
                            on_first_frame=lambda f: app.select(Box(150, 90, 20, 50)))
    runner.camera_stop = stop
    runner.frozen = False
    return runner, ap, trk


@pytest.mark.slow
def test_slow_frames_are_dropped_and_the_setpoint_stream_never_waits_for_them():
    # Every frame takes 300 ms, six setpoint periods. If the stream waited for the tracker,
    # gaps of >= 300 ms would appear; it must keep its own 20 Hz cadence instead.
    # (This checks the design with real threads and the real clock. The timing *budget* —
    # never a gap over 2 periods — depends on the OS scheduler of a loaded machine and is
    # measured by benchmarks/bench_faults.py and the real-time runner's printed figures,
    # not asserted here.)
    delay_s = 0.3
    runner, ap, trk = _setup(delay_s=delay_s)
    stats = runner.run(duration_s=6.0)
    assert stats.error is None
    assert stats.frames_dropped > 0.5 * stats.frames_captured
    assert stats.frames_processed <= trk.updates + 1
    states = [r.state for r in runner.records]
    assert "engage" in states, states[-5:]
    gaps = np.asarray(stats.setpoint_gaps_s)
    assert len(gaps) > 20
    assert gaps.max() < delay_s, gaps.max()
    assert 0.045 <= float(np.median(gaps)) <= 0.055, float(np.median(gaps))
    s = stats.summary()
    assert s["frame_to_command"]["median_ms"] >= 1000 * delay_s  # the delay is in the latency
    assert s["frame_to_setpoint"]["n"] > 0


@pytest.mark.slow
def test_a_pilot_override_in_real_time_stops_all_commanding():
    runner, ap, _ = _setup(delay_s=0.0)
    box: dict = {}

    def override_when_following():
        end = time.monotonic() + 8.0
        while time.monotonic() < end:
            if ap.mode.name == "OFFBOARD":
                time.sleep(0.5)
                ap.pilot.switch_mode("POSCTL")
                box["at"] = time.monotonic()
                return
            time.sleep(0.02)

    t = threading.Thread(target=override_when_following)
    t.start()
    stats = runner.run(duration_s=7.0)
    t.join()
    assert stats.error is None
    assert "at" in box, "never reached OFFBOARD"
    after = [r for r in runner.records if r.t_s > box["at"] + 0.2]
    assert after and all(r.cmd_vel_ned_mps is None for r in after)
    assert runner.records[-1].state == "pilot_override"
    assert ap.mode.name == "POSCTL"


@pytest.mark.slow
def test_a_stalled_camera_still_leads_to_coast_and_hold():
    runner, ap, _ = _setup(delay_s=0.0, stall_after_s=3.5)
    try:
        stats = runner.run(duration_s=7.5)
    finally:
        runner.camera_stop.set()
    assert stats.error is None
    states = [r.state for r in runner.records]
    assert "follow" in states, states[-5:]
    i = states.index("follow")
    later = states[i:]
    assert "coast" in later and later[-1] == "hold", later[-5:]
    assert stats.stall_ticks > 20
    # holding is still commanding (zero velocity), never a release of the vehicle
    assert runner.records[-1].cmd_vel_ned_mps == (0.0, 0.0, 0.0)
    assert not any(r.release for r in runner.records)


@pytest.mark.parametrize(("argv", "message"), [
    (["run"], "--video SOURCE and --mavlink URL are both required"),
    (["run", "--video", "x.mp4", "--mavlink", "udpin:127.0.0.1:1", "--box", "1,2,3"],
     "--box must be x,y,w,h"),
    (["run", "--video", "/nonexistent/clip.mp4", "--mavlink", "udpin:127.0.0.1:1"],
     "cannot open video source"),
])
def test_follow_run_bad_input_exits_2_with_a_clear_message(argv, message, capsys):
    from follow.cli import main

    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_follow_run_refuses_a_bad_connection_string_and_a_box_outside_the_video(tmp_path, capsys):
    import cv2

    from follow.cli import main

    clip = tmp_path / "clip.mp4"
    out = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for _ in range(5):
        out.write(np.full((48, 64, 3), 100, np.uint8))
    out.release()
    assert main(["run", "--video", str(clip), "--mavlink", "bogus:thing", "--out",
                 str(tmp_path / "r1")]) == 2
    assert "cannot open MAVLink connection 'bogus:thing'" in capsys.readouterr().err
    assert main(["run", "--video", str(clip), "--mavlink", "udpin:127.0.0.1:0", "--box",
                 "100,10,10,20", "--out", str(tmp_path / "r2")]) == 2
    assert "lies outside the 64x48 video" in capsys.readouterr().err


def _moving_box_clip(path, n_frames: int = 36, w: int = 320, h: int = 240):
    """A textured background with a dark person-sized box walking 3 px a frame to the right."""
    import cv2

    rng = np.random.default_rng(7)
    bg = cv2.GaussianBlur(rng.integers(60, 200, (h, w, 3), dtype=np.uint8), (5, 5), 0)
    frames = []
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    for k in range(n_frames):
        img = bg.copy()
        x = 100 + 3 * k
        img[90:150, x:x + 24] = (40, 50, 160)
        img[90:104, x + 6:x + 18] = (120, 150, 200)  # a head
        out.write(img)
        frames.append(img)
    out.release()
    return (100, 90, 24, 60)


@pytest.mark.slow
def test_follow_run_records_a_replayable_run_folder(tmp_path, capsys):
    """`follow run` over UDP on 127.0.0.1 against the fake autopilot with a video file: the run
    folder holds the raw video (every processed frame, in order), the annotated one, the status
    log, the tlog and a summary with what `follow replay` reads — and `load_run` accepts it."""
    import cv2

    from follow.app import app_tracker_params
    from follow.cli import main
    from follow.replay import load_run
    from follow.status import read_status
    from sim.autopilot import UdpTransport

    clip = tmp_path / "clip.mp4"
    box = _moving_box_clip(clip)
    transport = UdpTransport(bind=("127.0.0.1", 0))
    ap = FakeAutopilot("px4", transport=transport,
                       initial_state=MulticopterState.hovering((0.0, 0.0, -8.0)))
    stop = threading.Event()

    def fly():
        while not stop.is_set():
            ap.poll(time.monotonic())
            time.sleep(0.01)

    flying = threading.Thread(target=fly, daemon=True)
    flying.start()
    out = tmp_path / "run"
    try:
        rc = main(["run", "--video", str(clip), "--mavlink",
                   f"udpout:127.0.0.1:{transport.local_address[1]}",
                   "--box", ",".join(str(v) for v in box), "--out", str(out), "--duration", "10"])
    finally:
        stop.set()
        flying.join(timeout=2.0)
        transport.close()
    text = capsys.readouterr()
    assert rc == 0, text.err
    for name in ("status.jsonl", "flight.tlog", "raw.mp4", "annotated.mp4", "summary.json",
                 "config.toml"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tracker"] == "kaot"
    assert summary["options"]["tracker"] == "kaot"
    # the ring search while lost is left to KAOT's helper too: a find is taken a frame later,
    # so the run records it for `follow replay`
    assert summary["options"]["tracker_params"] == {**app_tracker_params("kaot"),
                                                   "search_in_background": True}
    assert summary["options"]["train_in_background"] is True  # KAOT's update after the command
    assert summary["options"]["fps"] == pytest.approx(30.0)
    assert (summary["options"]["width_px"], summary["options"]["height_px"]) == (320, 240)
    assert abs(summary["unix_offset_s"] - (time.time() - time.monotonic())) < 1.0
    assert set(summary["files"]) >= {"raw.mp4", "annotated.mp4", "status.jsonl", "flight.tlog"}
    records = read_status(out / "status.jsonl").records
    indices = [r.frame_index for r in records if r.frame_index is not None]
    assert indices == list(range(len(indices))) and len(indices) >= 10
    assert summary["realtime"]["frames_processed"] == len(indices)

    def frames(path):
        cap = cv2.VideoCapture(str(path))
        got = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            got.append(img.astype(np.int16))
        cap.release()
        return got

    src, raw, ann = frames(clip), frames(out / "raw.mp4"), frames(out / "annotated.mp4")
    assert len(raw) == len(ann) == len(indices)
    # raw frame j is a source frame (mp4v re-encoding aside), the source index increasing
    # with j: the frames the tracker processed, in order, nothing drawn on them
    match = []
    for img in raw:
        err = [float(np.mean(np.abs(img - s))) for s in src]
        match.append(int(np.argmin(err)))
        assert min(err) < 4.0, min(err)
    assert match == sorted(set(match)), match
    assert float(np.mean(np.abs(ann[0] - raw[0]))) > 1.0  # the annotated one has drawings
    run = load_run(out)
    assert run.tracker == "kaot" and run.tracker_params == {**app_tracker_params("kaot"),
                                                            "search_in_background": True}
    assert run.fps == pytest.approx(30.0)
    assert run.video_path.name == "raw.mp4"
    assert not any("clock offset" in n or "does not name its tracker" in n for n in run.notes), run.notes


@pytest.mark.slow
def test_what_a_frame_decided_is_polled_out_by_the_processing_thread_at_once():
    runner, ap, trk = _setup(delay_s=0.0)
    vehicle = runner.vehicle
    polls: list[tuple[str, float]] = []
    inner = vehicle.poll

    def poll(now_s):
        polls.append((threading.current_thread().name, now_s))
        inner(now_s)

    vehicle.poll = poll
    decided: list[float] = []
    decide = runner.app.decide

    def timed_decide(*a, **kw):
        rec = decide(*a, **kw)
        decided.append(time.monotonic())
        return rec

    runner.app.decide = timed_decide
    stats = runner.run(duration_s=3.0)
    assert stats.error is None and stats.frames_processed > 30
    by_processing = [t for name, t in polls if name == "processing"]
    # one poll per processed frame, from the processing thread, right after its decide
    assert len(by_processing) == stats.frames_processed == len(decided)
    assert all(0.0 <= p - d < 0.05 for p, d in zip(by_processing, decided, strict=True))
    # the link loop still polls on its own schedule (the 100 Hz loop, 3 s)
    assert sum(1 for name, _ in polls if name != "processing") > 150
    # the setpoint carrying a frame's command never leaves before the command exists
    s = stats.summary()
    assert s["frame_to_setpoint"]["median_ms"] >= s["frame_to_command"]["median_ms"] - 1.0


def test_same_picture_tells_a_frozen_camera_from_a_live_one():
    from follow.realtime import same_picture

    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert same_picture(a, a.copy())
    b = a.copy()
    b[47, 63, 2] ^= 1  # one bit, away from the sparse look's grid
    assert not same_picture(a, b)
    assert not same_picture(a, None) and not same_picture(None, a)
    assert not same_picture(a, a[:, :32])


@pytest.mark.slow
def test_a_frozen_camera_counts_as_no_new_frame_and_leads_to_coast():
    # The camera keeps delivering at 30 fps, but the same picture: the runner must not track
    # it as news — ticks run instead, the frame ages, and the app leaves FOLLOW.
    runner, ap, trk = _setup(delay_s=0.0)
    done = threading.Event()

    def freeze_later():
        time.sleep(2.5)
        runner.frozen = True
        done.set()

    threading.Thread(target=freeze_later, daemon=True).start()
    stats = runner.run(duration_s=5.0)
    assert done.is_set()
    assert stats.error is None
    assert stats.frames_repeated > 30
    states = [r.state for r in runner.records]
    assert "follow" in states
    assert states[-1] in ("coast", "hold", "lost"), states[-5:]
    assert runner.records_total == len(runner.records) == sum(runner.state_counts.values())


@pytest.mark.slow
def test_a_refused_frame_is_counted_and_the_loop_goes_on():
    # A frame of the wrong size (a camera that changed mode) is refused by the app; the
    # processing thread must count it and carry on, not end the run.
    runner, ap, trk = _setup(delay_s=0.0)
    read = runner.source._read if hasattr(runner.source, "_read") else None
    assert read is not None
    n = [0]

    def sometimes_odd():
        ok, img = read()
        n[0] += 1
        if ok and n[0] % 10 == 5:
            return True, np.zeros((H // 2, W // 2, 3), np.uint8)
        return ok, img

    runner.source._read = sometimes_odd
    stats = runner.run(duration_s=3.0)
    assert stats.error is None
    assert stats.frames_rejected >= 3
    assert stats.frames_processed > 30
    assert "follow" in [r.state for r in runner.records]


def test_the_runner_keeps_a_bounded_number_of_records():
    runner, ap, trk = _setup(delay_s=0.0)
    small = RealtimeRunner(runner.app, runner.vehicle, runner.source, time.monotonic,
                           time.sleep, records_kept=5)
    for k in range(12):
        small._keep(None, type("R", (), {"state": "follow" if k % 2 else "coast"})())
    assert len(small.records) == 5 and small.records_total == 12
    assert small.state_counts == {"follow": 6, "coast": 6}
    with pytest.raises(ValueError, match="records_kept"):
        RealtimeRunner(runner.app, runner.vehicle, runner.source, time.monotonic, time.sleep,
                       records_kept=0)


@pytest.mark.slow
def test_the_runner_freezes_the_set_up_heap_for_the_run_and_restores_the_interpreter_after():
    # A full (generation 2) collection over the whole heap held the GIL for 0.1–0.3 s and paused
    # the set point stream (bench_load.py). During the run the set-up's objects are frozen, so a
    # collection traverses only what the run allocated; afterwards everything is as it was.
    import gc
    import sys

    runner, _ap, _ = _setup(delay_s=0.0)
    runner.switch_interval_s = 0.002
    switch_before = sys.getswitchinterval()
    assert gc.get_freeze_count() == 0
    seen: dict = {}

    def sink(frame, rec) -> None:
        if "objects" not in seen and rec.state == "follow":
            seen["frozen"] = gc.get_freeze_count()
            seen["objects"] = len(gc.get_objects())  # what a full collection would traverse now
            seen["switch"] = sys.getswitchinterval()

    runner.sink = sink
    tracked_before = len(gc.get_objects())
    stats = runner.run(duration_s=3.0)
    assert stats.error is None
    assert "objects" in seen, "the app never followed"
    # (frozen objects that die during the run are freed: the count only goes down)
    assert runner.gc_frozen >= seen["frozen"] >= 0.9 * tracked_before
    assert seen["objects"] < 0.1 * tracked_before, (seen["objects"], tracked_before)
    assert seen["switch"] == pytest.approx(0.002)
    assert gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == switch_before
    # the longest gaps are kept with their times, longest first
    longest = stats.summary()["longest_setpoint_gaps"]
    assert 1 <= len(longest) <= stats.LONGEST_KEPT
    assert [g["gap_ms"] for g in longest] == sorted((g["gap_ms"] for g in longest), reverse=True)
    assert longest[0]["gap_ms"] == pytest.approx(stats.summary()["setpoint_gap_max_ms"])

    # not frozen when asked not to, nor when something else froze objects already (left alone)
    for freeze_first in (False, True):
        runner, _ap, _ = _setup(delay_s=0.0)
        runner.gc_freeze = freeze_first
        if freeze_first:
            gc.freeze()
        frozen_before = gc.get_freeze_count()
        try:
            stats = runner.run(duration_s=0.5)
            assert stats.error is None
            assert runner.gc_frozen == 0
            # the other's frozen objects stay frozen (minus any that died): not unfrozen by us
            assert (gc.get_freeze_count() > 0) == freeze_first
            assert gc.get_freeze_count() <= frozen_before
        finally:
            gc.unfreeze()


def test_follow_run_bounds_the_frames_waiting_for_the_writer_by_bytes():
    from follow.commands.run import RECORDER_QUEUE_BYTES, recorder_queue_ticks

    assert recorder_queue_ticks(640, 480) == 32  # small frames: the recorder's usual lag
    ticks = recorder_queue_ticks(1280, 720)
    assert ticks * 1280 * 720 * 3 <= RECORDER_QUEUE_BYTES < (ticks + 1) * 1280 * 720 * 3
    assert recorder_queue_ticks(7680, 4320) == 4  # never fewer than 4


def test_train_in_background_is_turned_on_for_kaot_family_trackers_only():
    """`follow run` leaves KAOT's model update (the same boxes, tested in test_kaot_tracker)
    and its ring search while lost (test_kaot_search) to helper threads; a tracker without
    KaotParams is left as it is."""
    import tracker
    from follow.app import app_tracker_params
    from follow.realtime import train_in_background

    both = {"train_in_background": True, "search_in_background": True}
    for name in ("kaot", "bacf"):
        trk = tracker.create(name, **app_tracker_params(name))
        before = trk.params
        assert not (before.train_in_background or before.search_in_background)
        assert train_in_background(trk) is True
        # nothing else changed
        assert trk.params == type(before)(**{**before.__dict__, **both})
        assert train_in_background(trk) is True  # already on: stays on
        assert trk.params == type(before)(**{**before.__dict__, **both})
        trk = tracker.create(name, **app_tracker_params(name))
        assert train_in_background(trk, search=False) is True
        assert trk.params == type(before)(**{**before.__dict__, "train_in_background": True})

    class Plain:
        params = {"train_in_background": False}

    plain = Plain()
    assert train_in_background(plain) is False
    assert plain.params == {"train_in_background": False}
