"""The pure core end to end (no simulator, no tracker, no MAVLink): a person walking on flat
ground, seen through the camera model as a noisy box, located, filtered, controlled and fed to a
first-order kinematic vehicle, with the state machine deciding what is sent. The person is
hidden twice: briefly (coast) and for 4 s (hold, then re-acquisition).

This is not the closed-loop acceptance test of issue 6 (that one runs the simulator and a real
tracker); it checks that the laws, signs and frames of the pieces fit together.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from follow.config import FollowConfig
from follow.control import FollowController, VehicleState
from follow.estimator import TargetEstimator, measurement_covariance
from follow.geometry import (
    Attitude,
    CameraIntrinsics,
    GimbalMount,
    camera_to_ned,
    locate_target,
    ray_to_pixel,
)
from follow.state import Inputs, MachineState, Mode, Output, UserCommand, transition
from tracker.base import Box

DT = 1.0 / 30.0


class KinematicVehicle:
    """First-order lags on velocity, yaw rate and gimbal pitch, like an autopilot's loops."""

    def __init__(self):
        self.pos = np.array([0.0, 0.0, -8.0])
        self.vel = np.zeros(3)
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.gimbal = math.radians(-30.0)
        self.cmd_vel = np.zeros(3)
        self.cmd_yaw_rate = 0.0
        self.cmd_gimbal = self.gimbal
        self.mode_active = False
        self.mode_request_at = math.nan

    def step(self, dt):
        a = 1.0 - math.exp(-dt / 0.4)
        self.vel += a * (self.cmd_vel - self.vel)
        self.pos += self.vel * dt
        self.yaw_rate += (1.0 - math.exp(-dt / 0.15)) * (self.cmd_yaw_rate - self.yaw_rate)
        self.yaw = (self.yaw + self.yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        self.gimbal += (1.0 - math.exp(-dt / 0.1)) * (self.cmd_gimbal - self.gimbal)


def person_position(t):
    """Walks north-east at 1.3 m/s, turns east after 15 s, stands still from 25 s."""
    start = np.array([12.0, 3.0])
    if t < 15.0:
        return start + np.array([1.2, 0.5]) * t
    p15 = start + np.array([1.2, 0.5]) * 15.0
    if t < 25.0:
        return p15 + np.array([0.0, 1.4]) * (t - 15.0)
    return p15 + np.array([0.0, 1.4]) * 10.0


OCCLUDED = ((18.0, 19.0), (28.0, 32.0))  # a short gap (coast) and a long one (hold, re-acquire)


def observe(intr, r_ned_cam, cam_ned, feet_ne, rng):
    feet = np.array([feet_ne[0], feet_ne[1], 0.0])
    head = feet - np.array([0.0, 0.0, 1.75])
    pix = []
    for p in (feet, head):
        v = r_ned_cam.T @ (p - cam_ned)
        if v[2] <= 0.1:
            return None
        pix.append(ray_to_pixel(intr, v))
    (uf, vf), (uh, vh) = pix
    h = (vf - vh) + rng.normal(0, 1.5)
    box = Box.from_center(0.5 * (uf + uh) + rng.normal(0, 1.5), 0.5 * (vf + vh) + rng.normal(0, 1.5), 0.4 * h, h)
    inside = 0 <= box.cx < intr.width_px and 0 <= box.cy < intr.height_px
    return box if inside else None


@pytest.mark.slow
def test_pure_core_keeps_a_walking_person_framed_at_the_set_distance():
    cfg = FollowConfig()
    rng = np.random.default_rng(7)
    intr = CameraIntrinsics.from_fov(640, 480, cfg.camera.hfov_rad)
    est = TargetEstimator(cfg.estimator)
    ctl = FollowController(cfg.control, cfg.limits, cfg.camera)
    veh = KinematicVehicle()
    machine = MachineState()
    t = 0.0
    dist_err, centre_err, seen, modes, limits_ok = [], [], [], [], True
    command = UserCommand.SELECT
    while t < 40.0:
        truth = person_position(t)
        r = camera_to_ned(Attitude(0.0, 0.0, veh.yaw), GimbalMount(veh.gimbal))
        box = observe(intr, r, veh.pos, truth, rng)
        occluded = any(a <= t < b for a, b in OCCLUDED)
        if occluded:
            box = None
        conf, near, fix = math.nan, True, None
        if box is not None:
            fix = locate_target(box, intr, r, veh.pos[:2], -veh.pos[2], cfg.camera)
            if fix.valid:
                conf = 0.9
                rm = measurement_covariance(fix.cov_ne_m2, fix.range_m, conf, cfg.estimator)
                near = est.is_consistent(fix.pos_ne_m, rm, t, radius_m=cfg.state.reacquire_radius_m)
        # the fake autopilot enters our mode 0.3 s after the request
        if not veh.mode_active and t - veh.mode_request_at >= 0.3:
            veh.mode_active = True
        machine, act = transition(machine, Inputs(t, command, conf, near, 0.02, veh.mode_active, True,
                                                  est.predicted(t).valid or not est.initialised), cfg.state)
        command = UserCommand.NONE
        modes.append(machine.mode)
        if act.reset_estimator:
            est.clear()
        if act.reset_controller:
            ctl.reset()
        if act.request_follow_mode:
            veh.mode_request_at = t
        if fix is not None and fix.valid:
            est.update(fix.pos_ne_m, measurement_covariance(fix.cov_ne_m2, fix.range_m, conf, cfg.estimator), t)
        state = VehicleState(tuple(veh.pos), veh.yaw, -veh.pos[2], (0.0, 0.0), veh.gimbal)
        if act.output in (Output.FOLLOW, Output.COAST) and est.initialised:
            e = est.predicted(t + cfg.estimator.command_latency_s)
            cmd = ctl.step(state, e.pos_ne_m, e.vel_ne_mps, DT,
                           bearing_ned_rad=fix.bearing_ned_rad if act.output is Output.FOLLOW and fix else math.nan,
                           elevation_ned_rad=fix.elevation_ned_rad if act.output is Output.FOLLOW and fix else math.nan)
        elif act.output is Output.HOVER:
            cmd = ctl.hold(state, DT)
        else:
            cmd = None
        if cmd is not None:
            veh.cmd_vel = np.array([cmd.vn_mps, cmd.ve_mps, cmd.vd_mps])
            veh.cmd_yaw_rate = cmd.yaw_rate_rads
            if math.isfinite(cmd.gimbal_pitch_rad):
                veh.cmd_gimbal = cmd.gimbal_pitch_rad
            lim = cfg.limits
            limits_ok &= cmd.horizontal_speed_mps <= lim.max_horizontal_speed_mps + 1e-9
            limits_ok &= abs(cmd.yaw_rate_rads) <= lim.max_yaw_rate_rads + 1e-9
        if machine.mode is Mode.FOLLOW and t > 8.0:
            dist_err.append(float(np.hypot(*(truth - veh.pos[:2]))) - cfg.control.follow_distance_m)
            seen.append(box is not None or occluded)
            if box is not None:
                centre_err.append(math.hypot(box.cx - intr.cx, box.cy - intr.cy))
        veh.step(DT)
        t += DT

    assert Mode.ENGAGE in modes and modes[-1] is Mode.FOLLOW
    # the short occlusion is coasted through, the long one held and re-acquired
    assert Mode.COAST in modes and Mode.HOLD in modes and Mode.REACQUIRE in modes
    assert Mode.LOST not in modes
    assert limits_ok
    assert np.mean(seen) == 1.0
    dist_err = np.abs(dist_err)
    assert np.mean(dist_err <= 2.0) >= 0.95, np.percentile(dist_err, [50, 95, 100])
    assert np.median(centre_err) <= 0.10 * intr.width_px, np.median(centre_err)


# ---------------------------------------------------------------------------------------------
# The run folder's writer thread (follow.recording.RunRecorder) and the tracker's warm-up before
# the frame loop: pure speed changes. The same lock-step run, recorded in the loop's thread
# without a warm-up and on the writer thread with one, gives the same commands, the same tlog
# and the same, complete, in-order files.

SMALL_SIM = dict(scenario="walk", autopilot="px4", duration_s=2.0, width_px=320, height_px=240,
                 ground_size_m=80.0, ground_m_per_px=0.1)


def _recorded_run(folder, threaded: bool, queue_ticks: int = 16, warm_up: bool = True):
    from follow.lockstep import LockstepSim, SimOptions
    from follow.recording import RunRecorder

    folder.mkdir()
    rec = RunRecorder(folder, 30.0, threaded=threaded, queue_ticks=queue_ticks)
    sim = LockstepSim(SimOptions(**SMALL_SIM), FollowConfig(), tlog_path=rec.tlog_path,
                      frame_sink=rec, warm_up=warm_up)
    try:
        result = sim.run()
    finally:
        rec.close()
        sim.close()
    return result


def _video_frames(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return frames


def _no_timings(r):
    d = r.to_dict()
    d.pop("timings_ms")  # wall-clock stage times: the only thing a speed change may change
    return d


@pytest.mark.slow
def test_recording_on_a_writer_thread_and_warming_up_change_no_command_and_lose_no_tick(tmp_path):
    from follow.status import read_status

    sync = _recorded_run(tmp_path / "sync", threaded=False, warm_up=False)
    # a one-tick queue: the loop waits for the writer on nearly every tick
    threaded = _recorded_run(tmp_path / "threaded", threaded=True, queue_ticks=1)

    assert [_no_timings(r) for r in sync.records] == [_no_timings(r) for r in threaded.records]
    commands = [r.cmd_vel_ned_mps for r in threaded.records if r.cmd_vel_ned_mps is not None]
    assert len(commands) > 10  # the run did command: the comparison above is not vacuous
    assert sync.setpoint_samples == threaded.setpoint_samples
    # every MAVLink packet, received and sent, with its time: byte for byte the same
    assert (tmp_path / "sync" / "flight.tlog").read_bytes() == \
        (tmp_path / "threaded" / "flight.tlog").read_bytes()
    for name in ("sync", "threaded"):
        folder = tmp_path / name
        log = read_status(folder / "status.jsonl")
        assert not log.torn_tail
        # complete and in order: the file holds exactly the run's records
        assert [_no_timings(r) for r in log.records] == [_no_timings(r) for r in threaded.records]
        truth = (folder / "truth.jsonl").read_text().splitlines()
        assert [json.loads(line) for line in truth] == [t.to_dict() for t in threaded.truth]
    raw_sync, raw_thr = _video_frames(tmp_path / "sync" / "raw.mp4"), _video_frames(tmp_path / "threaded" / "raw.mp4")
    assert len(raw_sync) == len(raw_thr) == len(threaded.records) == 60
    assert all(np.array_equal(a, b) for a, b in zip(raw_sync, raw_thr, strict=True))
    ann = _video_frames(tmp_path / "threaded" / "annotated.mp4")
    assert len(ann) == 60
    assert not np.array_equal(ann[30], raw_thr[30])  # the drawings are there

    # summary.json holds what `follow replay` reads, and the folder loads for a replay
    from follow.app import app_tracker_params
    from follow.recording import scenario_metrics, write_summary
    from follow.replay import load_run

    folder = tmp_path / "threaded"
    write_summary(folder, threaded, scenario_metrics(threaded.records, threaded.truth,
                                                     threaded.config, 320, 240))
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["tracker"] == summary["options"]["tracker"] == "kaot"
    assert summary["options"]["tracker_params"] == app_tracker_params("kaot")
    assert (summary["options"]["fps"], summary["options"]["width_px"],
            summary["options"]["height_px"]) == (30.0, 320, 240)
    run = load_run(folder)
    assert run.tracker == "kaot" and run.tracker_params == app_tracker_params("kaot")
    assert run.fps == 30.0 and run.video_path.name == "raw.mp4"
    assert run.clock_offset_s == pytest.approx(0.0, abs=1e-5)  # matched without being told


def _record(t_s: float, **kw):
    from follow.status import StatusRecord

    return StatusRecord(t_s=t_s, state="follow", **kw)


def _index_image(k: int) -> np.ndarray:
    img = np.zeros((48, 64, 3), np.uint8)
    for bit in range(6):
        if k >> bit & 1:
            img[8 * bit: 8 * bit + 8] = 255
    return img


def _read_index(img: np.ndarray) -> int:
    return sum(1 << bit for bit in range(6) if img[8 * bit + 2: 8 * bit + 6].mean() > 128)


def test_the_writer_thread_keeps_tick_order_and_frames_under_backpressure(tmp_path):
    from follow.recording import RunRecorder
    from follow.status import read_status

    rec = RunRecorder(tmp_path, 30.0, truth=False, queue_ticks=2)
    calls = []
    for k in range(40):
        img = _index_image(k)
        # every fifth tick has no frame (a camera stall): a status line, no video frame
        rec(None if k % 5 == 4 else img, _record(k / 30.0, box=(10.0, 10.0, 8.0, 16.0),
                                                 confidence=0.9))
        # a call handed over after tick k runs after tick k is written, before tick k + 1
        rec.call_soon(lambda k=k: calls.append((k, rec.ticks_written)))
    rec.flush()
    assert rec.ticks_written == 40 and rec.frames_written == 32
    assert calls == [(k, k + 1) for k in range(40)]
    rec.close()
    assert not (tmp_path / "truth.jsonl").exists()
    assert [r.t_s for r in read_status(tmp_path / "status.jsonl").records] == [k / 30.0 for k in range(40)]
    raw = _video_frames(tmp_path / "raw.mp4")
    assert len(raw) == 32
    # in order: each frame carries its tick's index in black/white bands (mp4v keeps those)
    assert [_read_index(f) for f in raw] == [k for k in range(40) if k % 5 != 4]


def test_a_writer_failure_is_raised_as_a_recording_error_naming_the_folder(tmp_path):
    from follow.recording import RecordingError, RunRecorder

    rec = RunRecorder(tmp_path, 30.0, video=False, truth=False)
    rec(None, _record(0.0))
    rec.flush()
    rec.status.close()  # the status log goes away under the writer (as a full disk would)
    rec(None, _record(0.1))
    with pytest.raises(RecordingError, match=str(tmp_path)):
        rec.flush()
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec(None, _record(0.2))
    with pytest.raises(ValueError, match="queue_ticks"):
        RunRecorder(tmp_path / "x", 30.0, queue_ticks=0)
