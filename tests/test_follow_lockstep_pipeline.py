"""The pipelined lock-step loop (``SimOptions.pipeline``): frame k's tracker on a worker thread
while the simulator advances and renders frame k+1, frame k's decision one frame period after
its capture — deterministic, in a fixed order, and replayable exactly."""

from __future__ import annotations

import json
import math
import os
import sys
import threading

import pytest

from follow.app import FollowApp
from follow.config import FollowConfig
from follow.lockstep import LockstepSim, SimError, SimOptions
from tracker.base import Box
from tracker.process import ProcessTracker

SMALL = dict(scenario="walk", autopilot="px4", width_px=160, height_px=120, ground_size_m=80.0,
             ground_m_per_px=0.1, fps=15.0)


def _run(duration_s: float = 3.0, *, setup=None, **kw):
    sim = LockstepSim(SimOptions(duration_s=duration_s, **{**SMALL, **kw}), FollowConfig())
    if setup is not None:
        setup(sim)
    try:
        return sim, sim.run()
    finally:
        sim.close()


def _decisions(result) -> list[dict]:
    """Every record without its wall-clock timings (the only field that may differ)."""
    out = []
    for rec in result.records:
        d = rec.to_dict()
        d.pop("timings_ms", None)
        out.append(d)
    return out


def test_a_pipelined_run_decides_each_frame_one_period_after_its_capture_on_another_thread():
    threads: list[str] = []

    def spy(sim):
        track, track_ahead = sim.app.track, sim.app.track_ahead

        def on_thread(frame):
            threads.append(threading.current_thread().name)
            return track(frame)

        def ahead_on_thread(frame, tracking):
            threads.append(threading.current_thread().name)
            return track_ahead(frame, tracking)

        sim.app.track, sim.app.track_ahead = on_thread, ahead_on_thread

    switch_s = sys.getswitchinterval()
    _, piped = _run(pipeline=True, setup=spy)
    assert sys.getswitchinterval() == switch_s  # the loop's shorter interval is undone
    fps = SMALL["fps"]
    assert piped.options.pipeline is True
    frames = [r for r in piped.records if r.frame_time_s is not None]
    assert len(frames) == len(piped.records) == int(3.0 * fps)
    assert all(math.isclose(r.t_s - r.frame_time_s, 1.0 / fps, abs_tol=1e-9) for r in frames)
    assert [r.frame_index for r in frames] == list(range(len(frames)))
    assert len(threads) == len(frames)  # every frame tracked once, on the worker
    assert all(name.startswith("lockstep-track") for name in threads)
    assert piped.ahead_discarded == 0
    assert threading.current_thread().name not in threads
    assert "follow" in {r.state for r in piped.records}
    assert sum(r.cmd_vel_ned_mps is not None for r in piped.records) > 10
    # the tracker thread is gone once the run is over
    assert not any(t.name.startswith("lockstep-track") for t in threading.enumerate())

    _, serial = _run(pipeline=False)
    assert serial.options.pipeline is False
    assert all(r.t_s == r.frame_time_s for r in serial.records)
    # the same frames were captured at the same times: only the decision moved
    assert [t.t_s for t in serial.truth] == [t.t_s for t in piped.truth]
    assert [r.frame_time_s for r in serial.records] == [r.frame_time_s for r in piped.records]


def test_the_next_frame_is_rendered_before_the_previous_frames_decision_in_a_fixed_order():
    events: list[tuple[str, float]] = []

    def spy(sim):
        render, decide = sim.renderer.render, sim.app.decide

        def rendered(pose, t_s, *a, **kw):
            events.append(("render", round(float(t_s), 6)))
            return render(pose, t_s, *a, **kw)

        def decided(stage, frame_time_s, now_s):
            events.append(("decide", round(float(frame_time_s - sim.scenario_t0), 6)))
            return decide(stage, frame_time_s, now_s)

        sim.renderer.render, sim.app.decide = rendered, decided

    class Sim(LockstepSim):
        def preflight(self):
            super().preflight()
            self.scenario_t0 = self.now_s

    sim = Sim(SimOptions(duration_s=1.0, pipeline=True, **SMALL), FollowConfig())
    spy(sim)
    try:
        sim.run()
    finally:
        sim.close()
    n = int(SMALL["fps"])
    ts = [round(k / SMALL["fps"], 6) for k in range(n)]
    expected = [("render", ts[0])]
    for k in range(n):
        if k + 1 < n:
            expected.append(("render", ts[k + 1]))
        expected.append(("decide", ts[k]))
    assert events == expected


def test_the_same_pipelined_run_twice_gives_identical_records_truth_and_setpoints():
    _, a = _run(pipeline=True)
    _, b = _run(pipeline=True)
    assert _decisions(a) == _decisions(b)
    assert [t.to_dict() for t in a.truth] == [t.to_dict() for t in b.truth]
    assert a.setpoint_samples == b.setpoint_samples and len(a.setpoint_samples) > 10
    assert a.autopilot_mode_log == b.autopilot_mode_log


def _interfering(sim):
    """Decisions that change the tracker's task while the next frame is tracked ahead: a
    restart on a shifted box (as a re-detection does), an ENGAGE, a STOP, a new selection."""
    decide, calls, seen = sim.app.decide, [], []

    def decided(stage, frame_time_s, now_s):
        calls.append(1)
        rec = decide(stage, frame_time_s, now_s)
        n = len(calls)
        if stage.result is not None:
            seen.append(stage.result.box)
        if n == 12 and stage.result is not None:
            b = stage.result.box
            sim.app._restart_tracker(stage.frame, Box(b.x + 3.0, b.y + 2.0, b.w, b.h))
        elif n == 18:
            sim.app.engage()
        elif n == 24:
            sim.app.stop()
        elif n == 30:
            sim.app.select(seen[-1])  # where the person was when stopped
        return rec

    sim.app.decide = decided


def test_tracking_ahead_of_the_decision_gives_the_records_of_tracking_after_it(monkeypatch):
    _, ahead = _run(setup=_interfering, pipeline=True)
    monkeypatch.setattr(LockstepSim, "_track_ahead", False)
    _, after = _run(setup=_interfering, pipeline=True)
    assert _decisions(ahead) == _decisions(after)
    assert ahead.setpoint_samples == after.setpoint_samples
    assert after.ahead_discarded == 0
    # thrown away: after the restart, the STOP (pending), its decision (the tracker stopped)
    # and the selection; the ENGAGE kept its look-ahead
    assert ahead.ahead_discarded == 4
    states = [r.state for r in ahead.records]
    assert "idle" in states and states[-1] != "idle"  # stopped, then selected again


def test_a_pipelined_run_tracks_in_a_child_process_that_ends_with_the_runner():
    sim = LockstepSim(SimOptions(duration_s=1.0, pipeline=True, **SMALL), FollowConfig())
    try:
        proc = sim.app.tracker
        assert isinstance(proc, ProcessTracker) and proc.pid != os.getpid()
        sim.run()
    finally:
        sim.close()
    assert proc._proc.exitcode == 0
    serial = LockstepSim(SimOptions(duration_s=0.2, **SMALL), FollowConfig())
    try:
        assert not isinstance(serial.app.tracker, ProcessTracker)
    finally:
        serial.close()


def test_a_tracker_failure_on_the_worker_thread_is_raised_by_run_and_ends_the_thread():
    class TrackerBroke(RuntimeError):
        pass

    def breaking(sim):
        update, calls = sim.app.tracker.update, []

        def update_then_fail(frame):
            calls.append(1)
            if len(calls) == 5:
                raise TrackerBroke("tracker failed on its fifth update")
            return update(frame)

        sim.app.tracker.update = update_then_fail

    with pytest.raises(TrackerBroke, match="fifth update"):
        _run(pipeline=True, setup=breaking)
    assert not any(t.name.startswith("lockstep-track") for t in threading.enumerate())


def test_a_runner_whose_app_is_wrapped_runs_serially_and_its_result_says_so():
    class Wrapped:
        """Like the fault layer's front end: a step() of its own around the app."""

        def __init__(self, app):
            self.app = app
            self.steps = 0

        def __getattr__(self, name):
            return getattr(self.app, name)

        def step(self, frame, frame_time_s, now_s):
            self.steps += 1
            return self.app.step(frame, frame_time_s, now_s)

    def wrap(sim):
        sim.app = Wrapped(sim.app)

    sim, result = _run(1.0, pipeline=True, setup=wrap)
    assert isinstance(sim.app.app, FollowApp)
    assert sim.app.steps == len(result.records) == int(SMALL["fps"])
    assert result.options.pipeline is False
    assert all(r.t_s == r.frame_time_s for r in result.records)


def test_the_serial_loops_helper_threads_change_no_record_truth_or_setpoint():
    runs = {}
    for helpers in (False, True):
        sim = LockstepSim(SimOptions(duration_s=3.0, **SMALL), FollowConfig(), helper_threads=helpers)
        try:
            assert sim.helper_threads is helpers
            assert sim.renderer.params.overlap_ground is helpers
            assert sim.app.tracker.params.train_in_background is helpers
            runs[helpers] = sim.run()
        finally:
            sim.close()
    plain, helped = runs[False], runs[True]
    assert _decisions(plain) == _decisions(helped)
    assert [t.to_dict() for t in plain.truth] == [t.to_dict() for t in helped.truth]
    assert plain.setpoint_samples == helped.setpoint_samples
    assert "follow" in {r.state for r in helped.records}
    # a pipelined run never uses them: the tracker's thread has the second core
    piped = LockstepSim(SimOptions(duration_s=1.0, pipeline=True, **SMALL), FollowConfig(),
                        helper_threads=True)
    try:
        assert piped.helper_threads is False and piped.renderer.params.overlap_ground is False
    finally:
        piped.close()


def test_pipeline_must_be_a_boolean():
    with pytest.raises(SimError, match="pipeline must be true or false"):
        SimOptions(pipeline="yes")


@pytest.mark.slow
def test_a_pipelined_run_folder_says_so_and_replays_to_the_same_commands_exactly(tmp_path):

    from follow.replay import compare, compare_setpoints, flight_setpoints, load_run, replay
    from tests.test_follow_replay import _make_run

    folder = _make_run(tmp_path / "run", opts=SimOptions(duration_s=4.0, pipeline=True, **SMALL))
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["options"]["pipeline"] is True

    run = load_run(folder)
    replayed = replay(run)
    cmp = compare([t.flight for t in replayed.ticks], replayed.records)
    assert sum(r.cmd_vel_ned_mps is not None for r in replayed.records) > 20
    assert cmp.summary["identical"], cmp.summary["first_divergence"]
    assert all(c["max_abs"] == 0.0 and c["presence_differs"] == 0
               for c in cmp.summary["channels"].values())
    sp = compare_setpoints(flight_setpoints(run), replayed.vehicle.setpoints_sent())
    assert sp["flight"] > 20 and sp["paired"] == sp["replay"] == sp["flight"]
    assert all(v == 0.0 for v in sp["max_abs_diff"].values()), sp
