"""Closed-loop tests: the whole follow application (renderer, KAOT, geometry, estimator,
control, state machine, MAVLink link) against the simulator's fake autopilot, lock-step and
seeded, short and at low resolution. The full-length figures per scenario are the job of
``benchmarks/bench_closed_loop.py``."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from follow.app import AppError, FollowApp
from follow.config import FollowConfig, loads_config
from follow.lockstep import LockstepSim, SimError, SimOptions
from follow.recording import limit_violations, scenario_metrics
from follow.status import read_status
from link.tlog import TlogReader

SMALL = dict(width_px=320, height_px=240, ground_size_m=80.0, ground_m_per_px=0.1)


def _run(autopilot: str, duration_s: float, tlog_path=None, **kw):
    opts = SimOptions(scenario="walk", autopilot=autopilot, duration_s=duration_s, **SMALL, **kw)
    sim = LockstepSim(opts, FollowConfig(), tlog_path=tlog_path)
    try:
        result = sim.run()
    finally:
        sim.close()
    metrics = scenario_metrics(result.records, result.truth, result.config, opts.width_px,
                               opts.height_px, setpoints=result.setpoint_samples,
                               override_at_s=result.override_at_s,
                               setpoints_after_override=result.setpoints_after_override,
                               gimbal_after_override=result.gimbal_msgs_after_override)
    return sim, result, metrics


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def walk_run(request):
    return _run(request.param, 8.0)


@pytest.mark.slow
def test_the_walking_target_stays_in_view_and_is_followed_at_the_set_distance(walk_run):
    sim, result, m = walk_run
    states = [r.state for r in result.records]
    assert states[0] == "confirm" and "engage" in states
    assert states[-1] == "follow"
    assert sim.autopilot.mode.name in ("OFFBOARD", "GUIDED")
    assert m["in_image_pct"] >= 99.0
    # following starts within ~3 s; by the last 2 s the distance has settled near 8 m
    assert m["first_follow_s"] < 3.5
    last = [tr.distance_m for tr in result.truth[-60:]]
    assert np.all(np.abs(np.array(last) - 8.0) <= 2.0), last[::10]
    assert m["centre_err_median_pct"] <= 10.0


@pytest.mark.slow
def test_no_command_or_setpoint_exceeds_a_limit(walk_run):
    _, result, m = walk_run
    assert m["limit_violations"]["total"] == 0, m["limit_violations"]
    sent = [r for r in result.records if r.cmd_vel_ned_mps is not None]
    assert len(sent) > 100
    assert len(result.setpoint_samples) > 100  # the link streamed; all checked above
    # tighter limits are honoured too: the check is not vacuous
    tight = loads_config("[limits]\nmax_horizontal_speed_mps = 0.5\n")
    assert limit_violations(result.records, tight)["speed"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_after_a_pilot_override_nothing_is_commanded(autopilot, tmp_path):
    tlog = tmp_path / "flight.tlog"
    sim, result, m = _run(autopilot, 6.0, tlog_path=tlog, pilot_override_at_s=4.0)
    assert result.override_at_s is not None
    assert m["override_at_s"] == pytest.approx(4.0, abs=0.05)
    states = [r.state for r in result.records]
    assert "follow" in states and states[-1] == "pilot_override"
    c = m["commands_after_override"]
    assert c == {"setpoints_sent": 0, "gimbal_or_command_packets": 0, "ticks_with_command": 0}
    # the autopilot stays in the pilot's mode: control is never taken back
    assert sim.autopilot.mode.name == {"px4": "POSCTL", "ardupilot": "LOITER"}[autopilot]
    # independently, from the tlog: nothing but heartbeats (and status) went out after it
    after = [rec.message.get_type() for rec in TlogReader(tlog)
             if rec.direction == 3 and rec.message is not None
             and rec.unix_time_s > result.override_at_s + 0.02]
    assert after, "the tlog has records after the override"
    commanding = {"SET_POSITION_TARGET_LOCAL_NED", "GIMBAL_MANAGER_SET_PITCHYAW",
                  "GIMBAL_MANAGER_SET_ATTITUDE", "COMMAND_LONG", "COMMAND_INT", "SET_MODE"}
    assert not commanding & set(after), sorted(set(after))
    # and before it, setpoints did go out (the check above is not vacuous)
    before = [rec.message.get_type() for rec in TlogReader(tlog)
              if rec.direction == 3 and rec.message is not None
              and rec.unix_time_s < result.override_at_s]
    assert "SET_POSITION_TARGET_LOCAL_NED" in before
    # the operator was told, through the autopilot (as a ground station would see it)
    texts = [st.text for st in sim.autopilot.received_statustexts]
    assert "follow: following target" in texts
    assert any(t.startswith("follow:") and "released" in t for t in texts), texts
    assert all(st.component_id == 191 for st in sim.autopilot.received_statustexts)


@pytest.mark.slow
def test_the_lockstep_run_is_deterministic():
    _, a, _ = _run("px4", 2.0)
    _, b, _ = _run("px4", 2.0)

    def strip(r):
        d = r.to_dict()
        d.pop("timings_ms")
        return d

    assert [strip(r) for r in a.records] == [strip(r) for r in b.records]
    assert [t.to_dict() for t in a.truth] == [t.to_dict() for t in b.truth]


@pytest.mark.slow
def test_follow_sim_writes_a_run_folder_whose_files_parse(tmp_path, capsys):
    from follow.cli import main

    out = tmp_path / "run"
    rc = main(["sim", "--duration", "3", "--size", "320x240", "--out", str(out), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "target in image" in text and "limit violations" in text
    for name in ("status.jsonl", "truth.jsonl", "flight.tlog", "raw.mp4", "annotated.mp4",
                 "summary.json", "config.toml", "topdown.png", "timeseries.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    m = summary["metrics"]
    assert m["frames"] == 90
    assert summary["speed"]["speed_factor"] > 0
    log = read_status(out / "status.jsonl")
    assert len(log.records) == 90 and not log.torn_tail
    assert len((out / "truth.jsonl").read_text().splitlines()) == 90
    types = {rec.message.get_type() for rec in TlogReader(out / "flight.tlog") if rec.message}
    assert {"HEARTBEAT", "ATTITUDE", "SET_POSITION_TARGET_LOCAL_NED"} <= types
    for video in ("raw.mp4", "annotated.mp4"):
        cap = cv2.VideoCapture(str(out / video))
        ok, frame = cap.read()
        assert ok and frame.shape == (240, 320, 3)
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 90
        cap.release()
    for png in ("topdown.png", "timeseries.png"):
        assert cv2.imread(str(out / png)) is not None
    # the saved configuration loads back to the one used
    assert loads_config((out / "config.toml").read_text()) == FollowConfig()


@pytest.mark.parametrize(("argv", "message"), [
    (["sim", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["sim", "--tracker", "nope"], "tracker 'nope' cannot be used"),
    (["sim", "--size", "12x9"], "--size must be WxH"),
    (["sim", "--duration", "-1"], "--duration must be >= 0"),
    (["sim", "--realtime", "--mavlink-port", "70000"], "ports must be in 0..65535"),
])
def test_follow_sim_bad_input_exits_2_with_a_clear_message(argv, message, capsys, tmp_path):
    from follow.cli import main

    assert main([*argv, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("extra", [["--out", "x"], ["--pipeline"], ["--pilot-override", "5"]])
def test_follow_sim_realtime_refuses_the_lock_step_options_by_name(extra, capsys, tmp_path):
    from follow.cli import main

    # refused before any port is opened (a port in use would fail differently)
    argv = [str(tmp_path / a) if a == "x" else a for a in extra]
    assert main(["sim", "--realtime", *argv]) == 2
    err = capsys.readouterr().err
    assert extra[0].split("/")[0] in err and "not used with --realtime" in err
    assert not (tmp_path / "x").exists()


def test_follow_sim_rejects_a_configuration_with_an_unknown_key(tmp_path, capsys):
    from follow.cli import main

    cfg = tmp_path / "bad.toml"
    cfg.write_text("[control]\nfollow_distanse_m = 5\n")
    assert main(["sim", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "follow_distanse_m" in err and "unknown key" in err


def test_follow_sim_lists_scenarios_and_prints_a_loadable_configuration(capsys):
    from follow.cli import main

    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert "walk" in out and "occlusion" in out
    assert main(["sim", "--print-config"]) == 0
    assert loads_config(capsys.readouterr().out) == FollowConfig()


class _NoVehicle:
    """The smallest vehicle stand-in: no telemetry yet, nothing commanded."""

    def __init__(self):
        from link.telemetry import Telemetry

        self.telemetry = Telemetry()
        self.follow_state = None
        self.calls = []

    def command_velocity(self, *a):
        self.calls.append(("velocity", a))

    def command_gimbal(self, *a):
        self.calls.append(("gimbal", a))

    def release(self):
        self.calls.append(("release",))

    def request_follow_mode(self):
        self.calls.append(("follow",))


def test_app_refuses_bad_frames_and_boxes_with_typed_errors():
    import tracker

    app = FollowApp(_NoVehicle(), tracker.create("kaot"), FollowConfig(), (64, 48))
    with pytest.raises(AppError, match="frame must be uint8 48×64"):
        app.step(np.zeros((48, 64, 3), np.float32), 0.0, 0.0)
    with pytest.raises(AppError, match="frame must be uint8"):
        app.step(np.zeros((40, 64, 3), np.uint8), 0.0, 0.0)
    with pytest.raises(AppError, match="times must be finite"):
        app.step(np.zeros((48, 64, 3), np.uint8), math.nan, 0.0)
    with pytest.raises(AppError, match="outside the 64×48 image"):
        app.select(tracker.Box(100, 10, 10, 20))
    with pytest.raises(AppError, match="at least 2×2"):
        app.select(tracker.Box(10, 10, 1, 20))


def test_app_without_telemetry_tracks_but_commands_nothing():
    import tracker

    vehicle = _NoVehicle()
    app = FollowApp(vehicle, tracker.create("kaot"), FollowConfig(), (160, 120))
    rng = np.random.default_rng(3)
    frame = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    frame[40:80, 70:86] = (40, 40, 190)
    app.select(tracker.Box(70, 40, 16, 40))
    states = [app.step(frame, k / 30, k / 30).state for k in range(15)]
    assert states[0] == "confirm"
    # confirmed, but no telemetry: never airborne, never engaged, nothing sent
    assert set(states) == {"confirm"}
    assert vehicle.calls == []


def test_sim_options_refuse_bad_values_by_name():
    with pytest.raises(SimError, match="autopilot must be"):
        SimOptions(autopilot="inav")
    with pytest.raises(SimError, match="duration"):
        SimOptions(duration_s=0.0)
    with pytest.raises(SimError, match="fps"):
        SimOptions(fps=500)


def _person_box(intr, r, cam, feet_ne, height_m=1.75):
    """The upright box around a person of ``height_m`` standing at ``feet_ne`` (the head's and
    the feet's pixels, the box as wide as 0.4 of its height, centred between them)."""
    from follow.geometry import ray_to_pixel

    feet = np.array([feet_ne[0], feet_ne[1], 0.0])
    head = feet + np.array([0.0, 0.0, -height_m])
    (uf, vf), (uh, vh) = (ray_to_pixel(intr, r.T @ (q - cam)) for q in (feet, head))
    h = vf - vh
    return 0.5 * (uf + uh) - 0.2 * h, vh, 0.4 * h, h


def _camera_looking_down(pitch_deg: float):
    """The default camera 8 m up at the origin, looking north and ``pitch_deg`` down:
    (camera params, intrinsics, camera → NED rotation, camera position NED)."""
    from follow.geometry import Attitude, CameraIntrinsics, GimbalMount, camera_to_ned

    p = FollowConfig().camera
    intr = CameraIntrinsics.from_fov(640, 480, p.hfov_rad)
    r = camera_to_ned(Attitude(0.0, 0.0, 0.0), GimbalMount(math.radians(-pitch_deg)))
    return p, intr, r, np.array([0.0, 0.0, -8.0])


def test_a_box_too_tall_for_its_feet_position_is_flagged_as_inconsistent():
    from follow.app import ground_size_disagreement, ground_size_gate
    from follow.geometry import locate_target

    gate = ground_size_gate(FollowConfig().estimator.gate_chi2)
    assert gate == pytest.approx(10.81, abs=0.01)  # 1 dof, the 2-dof gate's tail (0.1 %)
    p, intr, r, cam = _camera_looking_down(30.0)
    x, y, w, h = _person_box(intr, r, cam, (12.0, 0.0))
    whole = locate_target((x, y, w, h), intr, r, (0.0, 0.0), 8.0, p)
    assert ground_size_disagreement(whole) < 1.0
    # the same feet, a box twice as tall (the tracker grew onto a trunk or a post): flagged
    tall = locate_target((x, y - h, w, 2 * h), intr, r, (0.0, 0.0), 8.0, p)
    assert ground_size_disagreement(tall) > gate
    # a box too short is NOT caught: a far size range is too uncertain to contradict the feet
    # (this is a weak check, documented as such; see the issue 6 report)
    short = locate_target((x, y + 2 * h / 3, w, h / 3), intr, r, (0.0, 0.0), 8.0, p)
    assert ground_size_disagreement(short) < gate


def test_a_whole_person_near_the_edge_of_a_steep_view_is_placed_and_consistent():
    """Given a camera looking 60° down from 8 m and a person 4.5 m away, 35° off its axis
    (near the left edge of the picture, seen tilted: the upright box's centre column is
    beside the head at the top and beside the feet at the bottom), when the box is located,
    then the size range is the person's distance (the head and feet are taken on the
    person's vertical, not on the column: the column gave 6.1 m) and the ground and size
    ranges agree; a box twice as tall on the same feet is still flagged."""
    from follow.app import ground_size_disagreement, ground_size_gate
    from follow.geometry import locate_target

    gate = ground_size_gate(FollowConfig().estimator.gate_chi2)
    p, intr, r, cam = _camera_looking_down(60.0)
    az = math.radians(-35.0)
    feet = (4.5 * math.cos(az), 4.5 * math.sin(az))
    box = _person_box(intr, r, cam, feet)
    assert box[0] < 200  # well left of the centre column (320)
    fix = locate_target(box, intr, r, (0.0, 0.0), 8.0, p)
    assert fix.size.range_m == pytest.approx(4.5, rel=0.03)
    # the ground range is the box's bottom edge plus the feet offset (the near foot's edge)
    assert fix.ground.range_m == pytest.approx(4.5 + p.feet_offset_m, rel=0.03)
    assert math.atan2(fix.pos_ne_m[1], fix.pos_ne_m[0]) == pytest.approx(az, abs=math.radians(0.5))
    assert ground_size_disagreement(fix) < 1.0
    x, y, w, h = box
    tall = locate_target((x, y - h, w, 2 * h), intr, r, (0.0, 0.0), 8.0, p)
    assert ground_size_disagreement(tall) > gate


def _fix(ground_range, size_range, ground_std=0.5, size_std=0.9):
    from follow.geometry import PositionEstimate, TargetFix

    g = PositionEstimate(True, np.array([ground_range, 0.0]), np.diag([ground_std**2, 0.01]), ground_range)
    z = PositionEstimate(True, np.array([size_range, 0.0]), np.diag([size_std**2, 0.01]), size_range)
    return TargetFix(True, np.array([ground_range, 0.0]), np.eye(2), ground_range, "fused", g, z,
                     0.0, 0.0, 0.0, 0.0)


def test_the_persons_apparent_height_is_learned_from_precise_ground_fixes_and_bounded():
    """Given fixes whose size range is 15 % short of the (more precise) ground range, when the
    app calibrates on them, then the apparent height converges to 1.15 × 1.75 m; imprecise
    ground fixes teach nothing; the height never leaves ±35 %; a new selection restarts it."""
    import tracker

    app = FollowApp(_NoVehicle(), tracker.create("kaot"), FollowConfig(), (160, 120))
    h0 = app.config.camera.person_height_m
    for _ in range(600):
        app._calibrate_person_height(_fix(8.0, 8.0 * app._person_height_m / (1.15 * h0)))
    assert app._person_height_m == pytest.approx(1.15 * h0, rel=0.01)
    before = app._person_height_m
    app._calibrate_person_height(_fix(8.0, 4.0, ground_std=2.0, size_std=0.5))  # ground worse
    assert app._person_height_m == before
    for _ in range(2000):
        app._calibrate_person_height(_fix(8.0, 8.0 * app._person_height_m / (2.0 * h0)))
    assert app._person_height_m == pytest.approx((1 + app.config.camera.height_calibration_max_frac) * h0)
    frame = np.zeros((120, 160, 3), np.uint8)
    app.select(tracker.Box(70, 40, 16, 40))
    app.step(frame, 0.0, 0.0)
    assert app._person_height_m == h0


def test_the_same_status_text_is_sent_at_most_once_per_repeat_interval():
    from follow.app import STATUSTEXT_REPEAT_S

    class _Texts(_NoVehicle):
        def __init__(self):
            super().__init__()
            self.texts = []

        def send_statustext(self, text, severity):
            self.texts.append((text, severity))

    import tracker

    v = _Texts()
    app = FollowApp(v, tracker.create("kaot"), FollowConfig(), (160, 120))
    for t in (0.0, 1.0, STATUSTEXT_REPEAT_S - 0.1, STATUSTEXT_REPEAT_S + 0.1):
        app._announce("follow: target unsure, coasting", 5, t)
    app._announce("follow: target lost, holding", 4, 1.5)
    assert v.texts == [("follow: target unsure, coasting", 5), ("follow: target unsure, coasting", 5),
                       ("follow: target lost, holding", 4)]
