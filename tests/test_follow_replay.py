"""`follow replay`: a recorded run (made here with the lock-step simulator) replayed offline —
exact reproduction, determinism, what-if overrides, bad inputs, foreign logs."""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import pathlib
import shutil
import struct

import cv2
import numpy as np
import pytest

from follow.cli import main as follow_main
from follow.config import ConfigError, FollowConfig
from follow.foreign_logs import ForeignLogError, load_foreign
from follow.lockstep import LockstepSim, SimOptions
from follow.recording import RunRecorder, scenario_metrics, write_summary
from follow.replay import (
    ReplayError,
    ReplayOptions,
    compare,
    compare_setpoints,
    flight_setpoints,
    load_run,
    replay,
    snap_times,
    write_outputs,
)
from follow.replay_vehicle import RecordedPacket, RecordedVehicle
from follow.status import read_status

ROOT = pathlib.Path(__file__).resolve().parents[1]
FPS = 15.0


def _make_run(folder: pathlib.Path, duration_s: float = 4.0, opts: SimOptions | None = None) -> pathlib.Path:
    """A short simulated run folder, with the raw frames also kept losslessly (raw.avi, FFV1).
    ``opts`` replaces the default small walk run's options."""
    folder.mkdir(parents=True, exist_ok=True)
    if opts is None:
        opts = SimOptions(scenario="walk", autopilot="px4", duration_s=duration_s, width_px=160,
                          height_px=120, ground_size_m=80.0, ground_m_per_px=0.1, fps=FPS)
    recorder = RunRecorder(folder, opts.fps, video=True)
    frames: list[np.ndarray] = []

    def sink(img, rec, truth):
        recorder(img, rec, truth)
        frames.append(img.copy())

    sim = LockstepSim(opts, FollowConfig(), tlog_path=recorder.tlog_path, frame_sink=sink)
    try:
        result = sim.run()
    finally:
        sim.close()
        recorder.close()
    write_summary(folder, result, scenario_metrics(result.records, result.truth, result.config,
                                                   opts.width_px, opts.height_px))
    w = cv2.VideoWriter(str(folder / "raw.avi"), cv2.VideoWriter_fourcc(*"FFV1"), opts.fps,
                        (opts.width_px, opts.height_px))
    assert w.isOpened()
    for img in frames:
        w.write(img)
    w.release()
    return folder


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> pathlib.Path:
    return _make_run(tmp_path_factory.mktemp("run") / "walk")


def _copy(run_dir: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    dst = tmp_path / "run"
    shutil.copytree(run_dir, dst)
    return dst


def _fake_clock():
    c = itertools.count()
    return lambda: next(c) * 1e-3


def _flight(result):
    return [t.flight for t in result.ticks]


# ---------------------------------------------------------------------------------------------
# the recorded vehicle


def test_the_recorded_vehicle_delivers_packets_at_their_times_and_sends_nothing_anywhere():
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = common.MAVLink_heartbeat_message(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4,
                                          common.MAV_MODE_FLAG_SAFETY_ARMED, 3 << 16, 4, 3).pack(mav)
    att = [common.MAVLink_attitude_message(k * 20, 0.01 * k, 0, 0, 0, 0, 0).pack(mav) for k in range(5)]
    pk = [RecordedPacket(0.0, hb)] + [RecordedPacket(0.1 + 0.02 * k, a) for k, a in enumerate(att)]
    v = RecordedVehicle(pk)
    v.poll(0.13)
    assert v.autopilot is not None and v.telemetry.attitude.t_s == pytest.approx(0.12)
    assert v.telemetry.attitude.roll_rad == pytest.approx(0.01, abs=1e-6)
    assert v.packets_left == 3
    v.poll(1.0)
    assert v.packets_left == 0 and [a.t_s for a in v.telemetry.attitudes][-1] == pytest.approx(0.18)
    assert any(s.msg_type == "HEARTBEAT" for s in v.sent)  # the companion's own, kept here


def test_tlog_times_are_snapped_back_to_the_exact_times_the_status_log_names():
    exact = [10.0 + k / 15.0 for k in range(5)]
    quantised = [(int(round(t * 1e6)) & ~3) * 1e-6 for t in exact] + [11.5]
    times, n = snap_times(quantised, exact)
    assert n == 5 and times[:5] == exact and times[5] == 11.5


# ---------------------------------------------------------------------------------------------
# replay of a simulated run


@pytest.mark.slow
def test_a_replay_with_the_same_settings_reproduces_the_flight_commands_exactly(run_dir):
    run = load_run(run_dir)
    assert run.video_path.name == "raw.avi" and run.clock_offset_s == 0.0
    result = replay(run)
    cmp = compare(_flight(result), result.records)
    states = {r.state for r in result.records}
    assert "follow" in states
    assert sum(r.cmd_vel_ned_mps is not None for r in result.records) > 20
    assert cmp.summary["identical"], cmp.summary["first_divergence"]
    assert all(c["max_abs"] == 0.0 and c["presence_differs"] == 0 for c in cmp.summary["channels"].values())
    assert result.speed_factor > 0
    # the setpoint stream the replayed link would have sent matches the flight's tlog too
    sp = compare_setpoints(flight_setpoints(run), result.vehicle.setpoints_sent())
    assert sp["flight"] > 20 and sp["paired"] == sp["replay"] == sp["flight"]
    assert all(v == 0.0 for v in sp["max_abs_diff"].values()), sp


@pytest.mark.slow
def test_the_same_inputs_give_byte_identical_outputs(run_dir, tmp_path):
    run = load_run(run_dir)
    outs = []
    for k in range(2):
        res = replay(run, ReplayOptions(tracker="bacf"), perf_clock=_fake_clock())
        out = tmp_path / f"out{k}"
        write_outputs(out, run, res, compare(_flight(res), res.records), video=True, plots=False)
        outs.append(out)
    for name in ("status.jsonl", "comparison.csv", "comparison.json", "config.toml", "summary.json"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    caps = [cv2.VideoCapture(str(o / "annotated.mp4")) for o in outs]
    n = 0
    while True:
        (ok0, a), (ok1, b) = caps[0].read(), caps[1].read()
        assert ok0 == ok1
        if not ok0:
            break
        assert np.array_equal(a, b)
        n += 1
    assert n == len(res.records)


@pytest.mark.slow
def test_another_tracker_shows_where_and_why_the_commands_differ(run_dir, tmp_path):
    run = load_run(run_dir)
    res = replay(run, ReplayOptions(tracker="bacf"))
    cmp = compare(_flight(res), res.records)
    s = cmp.summary
    assert not s["identical"]
    assert s["first_divergence"]["stage"].startswith("tracker")
    assert max(c["max_abs"] for c in s["channels"].values()) > 1e-6
    summary = write_outputs(tmp_path / "o", run, res, cmp)
    for name in ("status.jsonl", "annotated.mp4", "commands.png", "comparison.csv", "comparison.json"):
        assert (tmp_path / "o" / name).stat().st_size > 0, name
    assert summary["tracker"] == "bacf" and summary["comparison"]["identical"] is False


@pytest.mark.slow
def test_a_changed_gain_shows_up_as_a_control_difference_with_the_same_boxes(run_dir):
    run = load_run(run_dir)
    res = replay(run, ReplayOptions(config_toml="[control]\nyaw_kp = 3.0\n"))
    assert res.config.control.yaw_kp == 3.0
    assert res.config.control.follow_distance_m == FollowConfig().control.follow_distance_m
    s = compare(_flight(res), res.records).summary
    assert s["first_divergence"]["stage"].startswith("control")
    assert s["channels"]["yaw_rate_rads"]["max_abs"] > 1e-4


@pytest.mark.slow
def test_a_frame_range_starts_the_tracker_on_the_flights_box(run_dir):
    run = load_run(run_dir)
    res = replay(run, ReplayOptions(frames=(20, 40)))
    assert [t.frame_index for t in res.ticks] == list(range(20, 40))
    assert any("flight's box at frame 20" in n for n in res.notes)


@pytest.mark.slow
def test_the_command_line_replays_a_run_folder_and_reports_the_speed(run_dir, tmp_path, capsys):
    out = tmp_path / "cli"
    assert follow_main(["replay", str(run_dir), "--out", str(out), "--frames", "0:30", "--no-video"]) == 0
    captured = capsys.readouterr()
    assert "identical" in captured.out and "x real time" in captured.out
    assert "30/30 ticks (100.0 %)" in captured.err  # the progress line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 30 and summary["speed_factor"] > 0
    assert "annotated.mp4" not in summary["files"] and not (out / "annotated.mp4").exists()
    assert summary["timing"]["ms_per_frame"]["app.track"] > 0
    assert len(read_status(out / "status.jsonl").records) == 30


# ---------------------------------------------------------------------------------------------
# bad or truncated inputs


@pytest.mark.slow
def test_a_tlog_cut_mid_packet_is_said_and_the_rest_replayed(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    data = (d / "flight.tlog").read_bytes()
    (d / "flight.tlog").write_bytes(data[: int(len(data) * 0.8) + 5])
    run = load_run(d)
    assert any("cut-off record" in n for n in run.notes)
    res = replay(run, ReplayOptions(frames=(0, 10)))
    assert len(res.records) == 10


@pytest.mark.slow
def test_a_video_shorter_than_the_log_replays_the_frames_it_has(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    cap = cv2.VideoCapture(str(run_dir / "raw.avi"))
    w = cv2.VideoWriter(str(d / "raw.avi"), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (160, 120))
    for _ in range(12):
        w.write(cap.read()[1])
    w.release()
    res = replay(load_run(d))
    assert len(res.records) == 12
    assert res.stopped_early and "video ended" in res.stopped_early
    assert any("video has 12 frames" in n for n in res.notes)


@pytest.mark.slow
def test_a_status_log_from_another_version_is_said_and_replayed(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    lines = (d / "status.jsonl").read_text().splitlines()
    out = []
    for line in lines[:10]:
        rec = json.loads(line)
        rec["schema"] = 99
        rec["a_field_from_the_future"] = 1
        out.append(json.dumps(rec))
    (d / "status.jsonl").write_text("\n".join(out) + "\n" + '{"t_s": 99.0, "fram')  # torn tail
    run = load_run(d)
    assert any("schema version [99]" in n for n in run.notes)
    assert any("torn line" in n for n in run.notes)
    assert len(replay(run).records) == 10


def test_missing_or_unusable_inputs_give_clear_errors(tmp_path, capsys):
    with pytest.raises(ReplayError, match="does not exist"):
        load_run(tmp_path / "nope")
    d = tmp_path / "r"
    d.mkdir()
    with pytest.raises(ReplayError, match="no status.jsonl"):
        load_run(d)
    (d / "status.jsonl").write_text('not json\n{"t_s": "x"}\n')
    with pytest.raises(ReplayError, match="no usable status record.*line 1 is not a status record"):
        load_run(d)
    (d / "status.jsonl").write_text('{"t_s": 1.0, "frame_index": 0, "frame_time_s": 1.0}\n')
    with pytest.raises(ReplayError, match="no flight.tlog"):
        load_run(d)
    (d / "flight.tlog").write_bytes(b"this is not a tlog at all, just text")
    with pytest.raises(ReplayError, match="not a tlog"):
        load_run(d)
    assert follow_main(["replay", str(d)]) == 2
    assert "not a tlog" in capsys.readouterr().err
    assert follow_main(["replay"]) == 2
    assert follow_main(["replay", str(d), "--frames", "5:2"]) == 2
    assert "A < B" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_without_its_video_names_what_it_looked_for(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    (d / "raw.avi").unlink()
    (d / "raw.mp4").unlink()
    with pytest.raises(ReplayError, match="raw.avi, raw.mkv, raw.mp4"):
        load_run(d)


# ---------------------------------------------------------------------------------------------
# foreign logs and the hover demo


def _hover_script():
    spec = importlib.util.spec_from_file_location("make_hover", ROOT / "scripts" / "make_hover_replay_input.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _small_sequence(folder: pathlib.Path, n: int = 30) -> pathlib.Path:
    """An OTB-layout sequence: a dark person-shaped block walking over seeded texture."""
    rng = np.random.default_rng(3)
    bg = cv2.GaussianBlur(rng.integers(60, 200, (120, 160, 3), dtype=np.uint8), (5, 5), 0)
    (folder / "img").mkdir(parents=True)
    gt = []
    for k in range(n):
        img = bg.copy()
        x, y = 40 + k, 40 + k // 3
        img[y:y + 30, x:x + 12] = (30, 30, 160)
        img[y:y + 8, x + 2:x + 10] = (120, 160, 220)
        cv2.imwrite(str(folder / "img" / f"{k + 1:04d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        gt.append(f"{x + 1},{y + 1},12,30")
    (folder / "groundtruth_rect.txt").write_text("\n".join(gt) + "\n")
    return folder


def test_the_hover_demo_input_replays_end_to_end(tmp_path, capsys):
    seq = _small_sequence(tmp_path / "seq")
    info = _hover_script().make_hover_input(seq, tmp_path / "hover", fps=15.0, lead_s=1.0)
    assert info["frames"] == 30 and (tmp_path / "hover" / "flight.tlog").stat().st_size > 1000
    box = (tmp_path / "hover" / "box.txt").read_text().strip()
    assert box == "40,40,12,30"
    out = tmp_path / "out"
    rc = follow_main(["replay", "--video", str(tmp_path / "hover" / "video.mp4"), "--telemetry",
                      str(tmp_path / "hover" / "flight.tlog"), "--time-offset", "1.0", "--box", box,
                      "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "no gimbal attitude" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 30 and summary["comparison"] is None
    recs = read_status(out / "status.jsonl").records
    assert recs[0].state == "confirm" and recs[-1].airborne
    assert all(r.height_agl_m == pytest.approx(10.0, abs=0.2) for r in recs)
    assert sum(r.fix_valid for r in recs) >= 20  # the fixed-mount fallback places the target
    # the tracker followed the walking block
    last = recs[-1].box
    assert last is not None and abs(last[0] - (40 + 29)) < 4


def test_foreign_logs_say_what_is_missing_and_which_package_a_ulog_needs(tmp_path):
    seq = _small_sequence(tmp_path / "seq", n=5)
    _hover_script().make_hover_input(seq, tmp_path / "h", fps=15.0)
    with pytest.raises(ForeignLogError, match="unknown telemetry log type"):
        load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "h" / "box.txt")
    ulg = tmp_path / "x.ulg"
    ulg.write_bytes(b"ULog\x01\x12\x35")
    try:
        import pyulog  # noqa: F401
    except ImportError:
        with pytest.raises(ForeignLogError, match="pyulog"):
            load_foreign(tmp_path / "h" / "video.mp4", ulg)
    with pytest.raises(ReplayError, match="outside the log"):
        load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "h" / "flight.tlog", time_offset_s=500.0)


def _dataflash(path: pathlib.Path, seconds: float = 3.0) -> None:
    """A minimal ArduPilot DataFlash log: FMT records, then ATT at 25 Hz and XKF1 at 10 Hz."""
    def fmt(type_id, length, name, form, labels):
        return (b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", type_id, length, name.encode(),
                                               form.encode(), labels.encode()))

    out = [fmt(128, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
           fmt(200, 3 + 8 + 12, "ATT", "Qfff", "TimeUS,Roll,Pitch,Yaw"),
           fmt(201, 3 + 8 + 1 + 24, "XKF1", "QBffffff", "TimeUS,C,VN,VE,VD,PN,PE,PD")]
    for k in range(int(seconds * 25)):
        t = 1_000_000 + k * 40_000
        out.append(b"\xa3\x95" + bytes([200]) + struct.pack("<Qfff", t, 1.0, -2.0, 90.0))
        if k % 2 == 0:
            out.append(b"\xa3\x95" + bytes([201]) + struct.pack("<QBffffff", t, 0, 0, 0, 0, 1.0, 2.0, -8.0))
    path.write_bytes(b"".join(out))


def test_a_dataflash_log_becomes_telemetry(tmp_path):
    seq = _small_sequence(tmp_path / "seq", n=5)
    _hover_script().make_hover_input(seq, tmp_path / "h", fps=15.0)
    _dataflash(tmp_path / "f.bin")
    run = load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "f.bin", time_offset_s=1.5)
    res = replay(run, ReplayOptions(box=(40, 40, 12, 30)))
    tel = res.vehicle.telemetry
    assert tel.autopilot is not None and tel.autopilot.name == "ARDUPILOT"
    assert tel.attitude.yaw_rad == pytest.approx(np.pi / 2, abs=1e-5)
    assert tel.attitude.roll_rad == pytest.approx(np.radians(1.0), abs=1e-6)
    assert tel.local_position.down_m == pytest.approx(-8.0)
    assert res.records[-1].height_agl_m == pytest.approx(8.0)
    assert any("no gimbal attitude" in n for n in run.notes)


def test_the_time_offset_is_found_from_the_image_motion_and_the_gyro(tmp_path):
    """A camera panning with the vehicle's yaw: the video starts 2.3 s into the log."""
    from pymavlink.dialects.v20 import common

    from follow.foreign_logs import estimate_time_offset
    from link.tlog import TlogWriter

    rng = np.random.default_rng(5)
    fps, hfov, width = 15.0, np.radians(60.0), 160
    log_s, start_s, video_s = 10.0, 2.3, 5.0
    # a smooth random yaw rate (rad/s) over the log, at 50 Hz
    t = np.arange(0.0, log_s, 0.02)
    knots = rng.uniform(-0.6, 0.6, int(log_s) + 2)
    rate = np.interp(t, np.arange(knots.size), knots)
    yaw = np.cumsum(rate) * 0.02
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(tmp_path / "f.tlog", unix_offset_s=1.7e9) as w:
        for ti, yi, ri in zip(t, yaw, rate, strict=True):
            w.write(ti, common.MAVLink_attitude_message(int(ti * 1000), 0, 0, yi, 0, 0, ri).pack(mav))
    pano = cv2.GaussianBlur(rng.integers(0, 255, (120, 4000, 3), dtype=np.uint8), (3, 3), 0)
    vw = cv2.VideoWriter(str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"FFV1"), fps, (width, 120))
    px_per_rad = width / hfov
    for k in range(int(video_s * fps)):
        x = int(round(1500 + np.interp(start_s + k / fps, t, yaw) * px_per_rad))
        vw.write(np.ascontiguousarray(pano[:, x:x + width]))
    vw.release()
    from follow.replay import read_tlog_packets

    raw, _ = read_tlog_packets(tmp_path / "f.tlog", [])
    packets = [(ts - raw[0][0], p) for ts, p in raw]
    off, quality = estimate_time_offset(tmp_path / "v.avi", packets, hfov, fps)
    assert off == pytest.approx(start_s, abs=1.0 / fps)
    assert quality > 0.8
    # and through load_foreign (time_offset_s=None), with the estimate in the notes
    run = load_foreign(tmp_path / "v.avi", tmp_path / "f.tlog", time_offset_s=None)
    assert run.ticks[0].t_s == pytest.approx(start_s, abs=1.0 / fps)
    assert any("estimated from the motion cue" in n for n in run.notes)


@pytest.mark.slow
def test_a_tlog_in_unix_time_is_matched_to_the_link_clock_and_still_reproduces(run_dir, tmp_path):
    """`follow run` writes the tlog in Unix time and the status log in monotonic time."""
    from link.tlog import TlogReader, TlogWriter

    d = _copy(run_dir, tmp_path)
    recs = list(TlogReader(run_dir / "flight.tlog"))
    with TlogWriter(d / "flight.tlog", unix_offset_s=1_765_000_000.123457) as w:
        for r in recs:
            w.write(r.unix_time_s, r.packet, r.direction)
    run = load_run(d)
    assert run.clock_offset_s == pytest.approx(1_765_000_000.123457, abs=1e-5)
    res = replay(run, ReplayOptions(frames=(0, 30)))
    s = compare(_flight(res), res.records).summary
    assert s["identical"], s["first_divergence"]


def test_a_foreign_replay_takes_the_fixed_camera_pitch_from_the_given_configuration(tmp_path):
    seq = _small_sequence(tmp_path / "seq", n=5)
    _hover_script().make_hover_input(seq, tmp_path / "h", fps=15.0, lead_s=1.0)
    run = load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "h" / "flight.tlog", time_offset_s=1.0,
                       config_text="[camera]\nfixed_pitch_deg = -35.0\n")
    assert any("-35 deg pitch" in n for n in run.notes)
    res = replay(run, ReplayOptions(box=(40, 40, 12, 30)))
    assert res.config.camera.mount == "fixed"
    assert res.config.camera.fixed_pitch_rad == pytest.approx(np.radians(-35.0))
    with pytest.raises(ConfigError, match="--config: not valid TOML"):
        load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "h" / "flight.tlog", config_text="[camera")


@pytest.mark.slow
def test_a_lossy_mp4_video_is_said_and_differs_only_a_little(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    (d / "raw.avi").unlink()
    run = load_run(d)
    assert run.video_path.name == "raw.mp4" and any("lossy" in n for n in run.notes)
    res = replay(run)
    s = compare(_flight(res), res.records).summary
    assert s["first_divergence"]["stage"].startswith("tracker")
    assert s["state_mismatch_ticks"] == 0
    # The lossy frames move the tracker's box a little; how much that moves the commands
    # depends on the controller's gains, so the check is on the box itself: a lost target
    # would be tens of pixels off.
    shifts = [math.hypot((a.box[0] + a.box[2] / 2) - (b.box[0] + b.box[2] / 2),
                         (a.box[1] + a.box[3] / 2) - (b.box[1] + b.box[3] / 2))
              for a, b in zip(_flight(res), res.records, strict=True)
              if a.box is not None and b.box is not None]
    assert shifts and max(shifts) < 3.0, max(shifts)


def _ulog(path: pathlib.Path, seconds: float = 3.0) -> None:
    """A minimal PX4 ULog (format version 1): vehicle_attitude at 50 Hz (yaw 90°) and
    vehicle_local_position at 25 Hz (1, 2, -7 m)."""
    out = [b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)]

    def msg(kind: str, payload: bytes) -> None:
        out.append(struct.pack("<HB", len(payload), ord(kind)) + payload)

    msg("B", bytes(40))  # flag bits: no compatible/incompatible flags, no appended data
    msg("F", b"vehicle_attitude:uint64_t timestamp;float[4] q;")
    msg("F", b"vehicle_local_position:uint64_t timestamp;float x;float y;float z;float vx;float vy;float vz;")
    msg("A", struct.pack("<BH", 0, 0) + b"vehicle_attitude")
    msg("A", struct.pack("<BH", 0, 1) + b"vehicle_local_position")
    q = (np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4))
    for k in range(int(seconds * 50)):
        t = 1_000_000 + k * 20_000
        msg("D", struct.pack("<HQ4f", 0, t, *q))
        if k % 2 == 0:
            msg("D", struct.pack("<HQ6f", 1, t, 1.0, 2.0, -7.0, 0.0, 0.0, 0.0))
    path.write_bytes(b"".join(out))


def test_a_px4_ulog_becomes_telemetry_when_pyulog_is_installed(tmp_path):
    pytest.importorskip("pyulog")
    seq = _small_sequence(tmp_path / "seq", n=5)
    _hover_script().make_hover_input(seq, tmp_path / "h", fps=15.0)
    _ulog(tmp_path / "f.ulg")
    run = load_foreign(tmp_path / "h" / "video.mp4", tmp_path / "f.ulg", time_offset_s=1.5)
    res = replay(run, ReplayOptions(box=(40, 40, 12, 30)))
    tel = res.vehicle.telemetry
    assert tel.autopilot is not None and tel.autopilot.name == "PX4"
    assert tel.attitude.yaw_rad == pytest.approx(np.pi / 2, abs=1e-5)
    assert tel.local_position.down_m == pytest.approx(-7.0)
    assert res.records[-1].height_agl_m == pytest.approx(7.0)


def test_a_dataflash_log_cut_mid_record_gives_its_complete_prefix(tmp_path):
    from follow.foreign_logs import read_dataflash

    _dataflash(tmp_path / "f.bin", seconds=2.0)
    full = read_dataflash(tmp_path / "f.bin")
    data = (tmp_path / "f.bin").read_bytes()
    (tmp_path / "cut.bin").write_bytes(data[: len(data) - 7])
    cut = read_dataflash(tmp_path / "cut.bin")
    assert 0 < len(full) - len(cut) <= 2 and cut == full[: len(cut)]
    (tmp_path / "bad.bin").write_bytes(b"not a dataflash log")
    with pytest.raises(ForeignLogError, match="not a DataFlash log"):
        read_dataflash(tmp_path / "bad.bin")


# ---------------------------------------------------------------------------------------------
# worker threads, streaming outputs, progress


@pytest.mark.slow
def test_threaded_and_single_threaded_replays_give_the_same_outputs(run_dir, tmp_path):
    """Decoding ahead and encoding behind on worker threads changes no output, and the video
    streamed during the replay is the one made afterwards from a second pass."""
    run = load_run(run_dir)
    outs = []
    for threaded in (True, False):
        out = tmp_path / f"t{int(threaded)}"
        out.mkdir()
        res = replay(run, ReplayOptions(tracker="bacf"), perf_clock=_fake_clock(), threaded=threaded,
                     annotated_video=out / "annotated.mp4")
        assert res.annotated_video == out / "annotated.mp4" and res.frames_written == len(res.records)
        write_outputs(out, run, res, compare(_flight(res), res.records), video=True, plots=False)
        outs.append(out)
    later = tmp_path / "later"
    write_outputs(later, run, res, compare(_flight(res), res.records), video=True, plots=False)
    outs.append(later)
    for name in ("status.jsonl", "comparison.csv", "comparison.json", "config.toml"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    s0, s1 = (json.loads((o / "summary.json").read_text()) for o in outs[:2])
    assert s0 == s1
    videos = [_frames_of(o / "annotated.mp4") for o in outs]
    assert len(videos[0]) == len(res.records)
    for v in videos[1:]:
        assert len(v) == len(videos[0]) and all(np.array_equal(a, b) for a, b in zip(v, videos[0], strict=True))


def _frames_of(path: pathlib.Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        out.append(img)
    cap.release()
    return out


def test_the_frame_reader_skips_unwanted_frames_and_says_where_the_video_ends(tmp_path):
    from follow.replay_video import FrameReader, VideoIOError

    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (32, 24))
    for k in range(8):
        w.write(np.full((24, 32, 3), 20 * k, np.uint8))
    w.release()
    for threaded in (True, False):
        with FrameReader(path, [1, 3, 9], threaded=threaded, queue_frames=1) as r:
            assert r.count == 8
            assert r.get(1)[0, 0, 0] == 20 and r.get(1)[0, 0, 0] == 20  # the same frame twice
            assert r.get(3)[0, 0, 0] == 60
            with pytest.raises(VideoIOError, match="not among the frames asked for"):
                r.get(4)
            assert r.get(9) is None and r.ended_at == 8
            with pytest.raises(VideoIOError, match="requested after frame"):
                r.get(2)
    with FrameReader(path, threaded=True, queue_frames=2) as r:  # closed while the decoder waits
        assert r.get(0) is not None
    with pytest.raises(VideoIOError, match="cannot open"):
        FrameReader(tmp_path / "missing.avi")


def test_the_annotated_video_writer_refuses_frames_after_close(tmp_path):
    from follow.replay_video import AnnotatedVideoWriter, VideoIOError
    from follow.status import StatusRecord

    rec = StatusRecord(t_s=1.0, frame_index=0, box=(4.0, 4.0, 8.0, 8.0), confidence=0.9, state="follow")
    wr = AnnotatedVideoWriter(tmp_path / "a.mp4", 10.0, (32, 24), 0.5)
    for _ in range(3):
        wr.put(np.zeros((24, 32, 3), np.uint8), rec, rec)
    assert wr.close() == 3 and wr.close() == 3
    with pytest.raises(VideoIOError, match="already closed"):
        wr.put(np.zeros((24, 32, 3), np.uint8), rec)
    assert len(_frames_of(tmp_path / "a.mp4")) == 3
    with pytest.raises(VideoIOError, match="cannot write"):
        AnnotatedVideoWriter(tmp_path / "no" / "such" / "dir" / "a.mp4", 10.0, (32, 24), 0.5)
    with AnnotatedVideoWriter(tmp_path / "half.mp4", 10.0, (64, 48), 0.5, scale=0.5) as half:
        half.put(np.zeros((48, 64, 3), np.uint8), rec)
    assert _frames_of(tmp_path / "half.mp4")[0].shape == (24, 32, 3)
    with pytest.raises(VideoIOError, match="scale"):
        AnnotatedVideoWriter(tmp_path / "x.mp4", 10.0, (64, 48), 0.5, scale=2.0)
    assert follow_main(["replay", str(tmp_path), "--video-scale", "0"]) == 2


def test_progress_goes_to_a_log_file_as_lines_with_speed_and_time_left():
    import io

    from follow.commands.replay import Progress
    from follow.status import StatusRecord

    now = [100.0]
    buf = io.StringIO()
    p = Progress(buf, span_s=20.0, clock=lambda: now[0])
    assert not p.tty and p.every_s == 5.0
    for k in range(201):  # 20 s recorded at 0.1 s per tick, replayed at 2x real time
        now[0] = 100.0 + 0.05 * k
        p(k + 1, 201, StatusRecord(t_s=50.0 + 0.1 * k, state="follow"))
    p.finish()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in buf.getvalue()  # first tick, after 5 s, the last
    assert "1/201 ticks" in lines[0]
    assert "10.0/20.0 s" in lines[1] and "2.00x real time" in lines[1] and "5 s left" in lines[1]
    assert lines[2].startswith("follow replay: 201/201 ticks (100.0 %)") and "left" not in lines[2]


# ---------------------------------------------------------------------------------------------
# more bad inputs


@pytest.mark.slow
def test_status_records_of_the_wrong_type_are_skipped_and_said(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    lines = (d / "status.jsonl").read_text().splitlines()[:20]
    bad = json.loads(lines[5])
    bad["box"] = "abc"
    lines[5] = json.dumps(bad)
    lines[7] = lines[7][: len(lines[7]) // 2]  # a damaged line in the middle
    (d / "status.jsonl").write_text("\n".join(lines) + "\n")
    run = load_run(d)
    note = next(n for n in run.notes if "line(s) skipped" in n)
    assert "2 line(s)" in note and "line 6: box 'abc'" in note
    assert len(replay(run).records) == 18


@pytest.mark.slow
def test_a_status_log_without_telemetry_times_is_taken_in_the_tlogs_clock(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    out = []
    for line in (d / "status.jsonl").read_text().splitlines()[:30]:
        rec = json.loads(line)
        rec.pop("telemetry_age_s")
        out.append(json.dumps(rec))
    (d / "status.jsonl").write_text("\n".join(out) + "\n")
    run = load_run(d)
    assert run.clock_offset_s == 0.0
    assert any("no telemetry receive times" in n for n in run.notes)
    res = replay(run)
    s = compare(_flight(res), res.records).summary
    assert s["state_mismatch_ticks"] == 0
    assert max(c["max_abs"] for c in s["channels"].values()) < 1e-3


@pytest.mark.slow
def test_two_runs_in_one_status_log_replay_the_first(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    lines = (d / "status.jsonl").read_text().splitlines()
    (d / "status.jsonl").write_text("\n".join(lines[:12] + lines[:5]) + "\n")
    run = load_run(d)
    assert any("time goes back after record 12" in n for n in run.notes)
    assert len(run.ticks) == 12


@pytest.mark.slow
def test_a_cut_off_mp4_is_named_and_another_recorded_video_used(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    data = (d / "raw.mp4").read_bytes()
    (d / "raw.mp4").write_bytes(data[: len(data) // 2])  # the recorder killed: no moov index
    (d / "raw.avi").unlink()
    with pytest.raises(ReplayError, match="no index .moov atom.*cut off"):
        load_run(d)
    (d / "raw.avi").write_bytes(b"not a video")
    shutil.copy(run_dir / "raw.avi", d / "raw.mkv")  # FFV1 in an .mkv name: OpenCV reads it by content
    run = load_run(d)
    assert run.video_path.name == "raw.mkv"
    assert any("raw.avi (11 bytes): not a video" in n and "using raw.mkv instead" in n for n in run.notes)
    assert follow_main(["replay", str(d), "--video", str(d / "raw.mp4")]) == 2
