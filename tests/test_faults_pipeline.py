"""The frame fault scenarios end to end without the application loop: a real tracker
(KAOT) on a generated sequence behind ``sim.faults.FaultyFrames``, the real state machine
(``follow.state.transition``) ticking at 30 Hz whether frames come or not, the injection armed by
``follow.faults.FaultInjector`` at the first "follow" tick, and the scenario's own checker on
the ``StatusRecord`` list — the same pieces the follow application's runner will plug in.

The loop here is a stand-in for FollowApp's tick (no geometry, estimator or link: the vehicle
enters the follow mode on request and flies what is commanded); it shows that the criteria can
be met and how a runner meets the freeze criterion (a repeated picture is no new frame)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tracker
from follow.app import app_tracker_params
from follow.config import FollowConfig, StateParams
from follow.faults import FaultInjector, fault_scenario
from follow.state import Inputs, MachineState, Output, UserCommand, transition
from follow.status import StatusRecord
from sim.faults import FaultyFrames
from tests.kaot_synth import moving_blob_sequence
from tracker.base import TrackerError

FPS = 10.0
TICK = 1.0 / 30.0
N_FRAMES = 125
CONFIG = FollowConfig(state=StateParams(confirm_frames=3))
VELOCITY = {"follow": (1.0, 0.0, 0.0), "coast": (0.5, 0.0, 0.0), "hover": (0.0, 0.0, 0.0)}


@pytest.fixture(scope="module")
def sequence():
    return moving_blob_sequence(n_frames=N_FRAMES, size=(160, 200), box=(50.0, 50.0, 30.0, 44.0),
                                velocity_px=(0.5, 0.2), seed=4)


def run_loop(sequence, name: str) -> tuple[list[StatusRecord], FaultInjector]:
    frames, boxes = sequence
    src = [(frames[k], k / FPS) for k in range(N_FRAMES)]
    ff = FaultyFrames(src, seed=1, target_box=lambda t: boxes[min(round(t * FPS), N_FRAMES - 1)])
    injector = FaultInjector(fault_scenario(name), frames=ff)
    frames_in = iter(ff)
    pending = next(frames_in, None)
    # The tracker as the follow application creates it: with the app's KAOT options the model
    # is frozen while the target is hidden (it would otherwise learn the painted-over patch,
    # climb back to confidence 0.99 and never let the machine reach HOLD; issue 6).
    trk = tracker.create("kaot", **app_tracker_params("kaot"))
    state, command = MachineState(), UserCommand.SELECT
    in_mode = False
    last_frame_s, last_bytes, conf = math.nan, None, math.nan
    records = []
    for k in range(int((N_FRAMES / FPS) / TICK)):
        t = k * TICK
        new_frame = False
        while pending is not None and pending[1] <= t + 1e-9:
            frame, t_frame = pending
            pending = next(frames_in, None)
            if isinstance(frame, np.ndarray) and last_bytes is not None and frame.tobytes() == last_bytes:
                continue  # the same picture again: not a new frame (frozen camera)
            last_bytes = frame.tobytes() if isinstance(frame, np.ndarray) else None
            new_frame, last_frame_s = True, t_frame
            try:
                if command is UserCommand.SELECT:
                    trk.init(frame, tuple(boxes[0]))
                    conf = 1.0
                else:
                    conf = trk.update(frame).confidence
            except TrackerError:
                conf = math.nan  # a frame the tracker cannot read: no result
        inp = Inputs(now_s=t, command=command, track_confidence=conf, telemetry_age_s=0.02,
                     follow_mode_active=in_mode, airborne=True, new_frame=new_frame,
                     frame_age_s=t - last_frame_s if math.isfinite(last_frame_s) else math.nan)
        command = UserCommand.NONE
        state, act = transition(state, inp, CONFIG.state)
        if act.request_follow_mode:
            in_mode = True  # the vehicle enters OFFBOARD/GUIDED at once
        if act.release:
            in_mode = False
        vel = VELOCITY.get(act.output.value)
        rec = StatusRecord(t_s=t, state=state.mode.value, output=act.output.value, reason=act.reason,
                           cmd_vel_ned_mps=vel, cmd_yaw_rate_rads=None if vel is None else 0.0,
                           new_frame=new_frame, frame_age_s=inp.frame_age_s,
                           confidence=None if math.isnan(conf) else conf, height_agl_m=8.0,
                           vehicle_pos_ned_m=(0.0, 0.0, -8.0), follow_mode_active=in_mode)
        records.append(rec)
        injector.observe(rec)
        assert act.output is not Output.NONE or vel is None
    return records, injector


@pytest.mark.parametrize("name", ["frames-stall-1s", "black-frames", "corrupt-frames", "frames-freeze",
                                  "occlusion-3s"])
def test_frame_fault_scenario_passes_with_the_real_tracker_and_state_machine(sequence, name):
    records, injector = run_loop(sequence, name)
    assert injector.plan is not None, "never reached follow"
    outcome = fault_scenario(name).check(records, injector.context(config=CONFIG, tick_s=TICK))
    assert outcome.passed, (outcome.failures, outcome.figures)
    assert outcome.figures["longest_tick_gap_s"] <= TICK + 1e-6
