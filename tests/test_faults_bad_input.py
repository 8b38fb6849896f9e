"""Bad input everywhere a user can reach today: ``follow track`` values, configuration files,
connection strings, video sources that do not open, boxes outside the image, ground-station
tracking commands (with and without signing) — each a clear message or a counted rejection.
Hypothesis fuzzes the configuration loader (real keys, random values) and the ground-station
command path with signing on.

Problems found in code outside this suite are pinned by ``xfail(strict=True)`` tests that name
them (they start failing — and must be turned into normal tests — once fixed)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

import tracker
from follow import cli
from follow.config import _SECTIONS, ConfigError, FollowConfig, _file_key, load_config
from link.camera import StopTracking, TrackPoint, TrackRectangle
from link.errors import BadConnectionStringError, LinkConnectionError
from link.mavlink import signing_timestamp
from link.transport import open_transport, parse_connection_string
from link.vehicle import LinkConfig, SigningConfig
from tests.link_peer import ARDUPILOT, Rig
from tracker.base import BadBoxError, check_init_box

# ---------------------------------------------------------------------------------------------
# follow track
# ---------------------------------------------------------------------------------------------


@pytest.fixture()
def seqs(tmp_path):
    """One tiny OTB sequence, plus a video file that is not a video."""
    img = tmp_path / "seqs" / "s1" / "img"
    img.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(1, 5):
        cv2.imwrite(str(img / f"{k:04d}.jpg"), rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    (img.parent / "groundtruth_rect.txt").write_text("11,11,20,20\n" * 4)
    (tmp_path / "clip.mp4").write_bytes(b"not a video at all")
    (tmp_path / "clip.txt").write_text("1,1,10,10\n")
    return tmp_path


def _track(argv, capsys):
    rc = cli.main(["track", *argv])
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{root}/missing", "--tracker", "mil", "--out", "{root}/o"], "no such file or folder"),
        (["{root}/seqs", "--tracker", "mil", "--out", "{root}/o", "--jobs", "-1"], "--jobs must be 0 or more"),
        (["{root}/seqs", "--tracker", "nosuch", "--out", "{root}/o"], "unknown tracker 'nosuch'"),
        (["{root}/seqs", "--tracker", "mil", "--out", "{root}/clip.txt"], "exists and is not a folder"),
        (["{root}/seqs", "--tracker", "mil", "--out", "{root}/o", "--sequences", "zz"], "--sequences: unknown zz"),
        (["{root}/seqs", "--tracker", "mil", "--out", "{root}/o", "--video-fps", "0"], "--video-fps must be positive"),
        (["{root}/clip.mp4", "--tracker", "mil", "--out", "{root}/o"], "cannot open the video"),
        (["{root}/seqs", "--tracker", "mil", "--out", "{root}/o", "--param", "mil.nope=1"], "unknown parameter 'nope'"),
    ],
)
def test_follow_track_bad_values_exit_2_with_a_message_naming_the_problem(seqs, capsys, argv, message):
    rc, err = _track([a.format(root=seqs) for a in argv], capsys)
    assert rc == 2 and message in err and "Traceback" not in err


def test_follow_track_non_numeric_jobs_is_an_argparse_error(seqs, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["track", str(seqs / "seqs"), "--tracker", "mil", "--out", str(seqs / "o"), "--jobs", "abc"])
    assert exc.value.code == 2 and "invalid int value: 'abc'" in capsys.readouterr().err


def test_follow_track_boxes_outside_the_image_are_bad_input_with_the_line_named(seqs, capsys):
    (seqs / "seqs" / "s1" / "groundtruth_rect.txt").write_text("500,500,20,20\n" * 4)
    rc, err = _track([str(seqs / "seqs"), "--tracker", "mil", "--out", str(seqs / "o"), "--jobs", "0",
                      "--no-progress"], capsys)
    assert rc == 2 and "groundtruth_rect.txt:1" in err and "outside the 80×60 image" in err


@pytest.mark.parametrize("option, value", [("--video-fps", "nan"), ("--video-fps", "inf"), ("--video-fps", "-inf"),
                                           ("--video-fps", "1e9"), ("--jobs", "100000")])
def test_follow_track_non_finite_or_absurd_numbers_are_refused_up_front(seqs, capsys, option, value):
    """Was: --video-fps nan passed the '<= 0' check and ended in an OSError traceback after the
    evaluation, and --video-fps inf hung the video writer."""
    rc, err = _track([str(seqs / "seqs"), "--tracker", "mil", "--out", str(seqs / "o"), "--jobs", "0",
                      "--no-progress", "--video", "s1", f"{option}={value}"], capsys)
    assert rc == 2 and option in err and "Traceback" not in err
    assert not (seqs / "o").exists()  # refused before any work


# ---------------------------------------------------------------------------------------------
# configuration files
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, message",
    [
        ("[limits]\nmax_horizontal_speed_mps = 'fast'\n", "[limits] max_horizontal_speed_mps: expected a number"),
        ("[limits]\nmax_horizontal_speed_mps = 99.0\n", "outside the range"),
        ("[limits]\nmax_yaw_rate_rads = 30\n", "unknown key (did you mean 'max_yaw_rate_degs'?)"),
        ("[state]\nconfirm_frames = 2.5\n", "expected an integer"),
        ("[state]\nlost_action = 'crash'\n", "is not one of"),
        ("[cameras]\nhfov_deg = 60\n", "unknown section"),
        ("limits = 3\n", "[limits] must be a table"),
        ("[limits\n", "not valid TOML"),
        ("[control]\nfollow_height_m = 50.0\n", "outside [limits] min_height_m..max_height_m"),
    ],
)
def test_configuration_file_errors_name_file_section_and_key(tmp_path, text, message):
    path = tmp_path / "follow.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


def test_configuration_file_that_is_not_text_or_not_a_file(tmp_path):
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(tmp_path / "bin.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)  # a folder
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


_KEYS = [(section, _file_key(f.name, f.metadata["deg"]), f) for section, cls in _SECTIONS.items()
         for f in dataclasses.fields(cls)]
_values = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _toml(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return "{" + ", ".join(f'"{k.encode("unicode_escape").decode("ascii")}" = {v}' for k, v in value.items()) + "}"


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_KEYS), _values), max_size=6))
def test_fuzzed_values_of_real_keys_give_an_in_range_config_or_a_config_error(tmp_path_factory, items):
    lines: dict[str, list[str]] = {}
    for (section, key, _f), value in items:
        text = _toml(value)
        if text is not None and all(not ln.startswith(key + " ") for ln in lines.get(section, [])):
            lines.setdefault(section, []).append(f"{key} = {text}")
    doc = "".join(f"[{s}]\n" + "\n".join(ls) + "\n" for s, ls in lines.items())
    path = tmp_path_factory.mktemp("cfg") / "f.toml"
    path.write_text(doc, encoding="utf-8")
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        assert str(exc)
        return
    assert isinstance(cfg, FollowConfig)
    for section, _key, f in _KEYS:
        v = getattr(getattr(cfg, section), f.name)
        lo, hi = f.metadata["lo"], f.metadata["hi"]
        if lo is not None and isinstance(v, (int, float)) and not isinstance(v, bool):
            shown = math.degrees(v) if f.metadata["deg"] else v
            assert math.isfinite(shown) and lo - 1e-6 <= shown <= hi + 1e-6


@pytest.mark.parametrize("values", [{"setpoint_rate_hz": "fast"}, {"system_id": "1"}, {"system_id": True},
                                    {"camera": {"bogus": 1}}, {"camera": "yes"}, {"signing": {"key": "x"}},
                                    {"command_retries": 2.5}, {"request_streams": "yes"},
                                    {"link_timeout_s": math.nan}, {"stream_rates_hz": [[30, "fast"]]},
                                    {"stream_rates_hz": 5}, {"camera": {"resolution_px": [640]}},
                                    {"camera": {"min_rectangle_side_px": 0.0}}])
def test_link_settings_with_wrong_types_are_a_link_config_error_naming_the_key(values):
    """Was: a bare TypeError/AttributeError that did not name the key (or, for
    command_retries = 2.5, silently accepted)."""
    from link.errors import LinkConfigError
    from link.vehicle import VehicleProtocol

    key = next(iter(values))
    inner = next(iter(values[key])) if isinstance(values[key], dict) else ""
    with pytest.raises(LinkConfigError, match=f"{key}.*{inner}" if inner != "bogus" else "camera: unknown"):
        VehicleProtocol(LinkConfig.from_mapping(values)).update(0.0)


def test_link_settings_from_a_toml_table_with_camera_and_streams():
    cfg = LinkConfig.from_mapping({"camera": {"resolution_px": [640, 480]}, "stream_rates_hz": [[30, 10]],
                                   "command_retries": 2})
    assert cfg.camera.resolution_px == (640, 480) and cfg.stream_rates_hz == ((30, 10),)
    assert LinkConfig.from_mapping({"camera": False}).camera is None


def test_link_settings_unknown_keys_and_ranges_are_named():
    with pytest.raises(ValueError, match="unknown link setting"):
        LinkConfig.from_mapping({"setpoint_hz": 20})
    with pytest.raises(ValueError, match="setpoint_rate_hz"):
        LinkConfig.from_mapping({"setpoint_rate_hz": 500.0})


# ---------------------------------------------------------------------------------------------
# connection strings and video sources
# ---------------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.one_of(
    st.text(max_size=40),
    st.builds(lambda s, h, p: f"{s}:{h}:{p}", st.sampled_from(["udp", "udpin", "udpout", "tcp", "tcpin", "udpx", ""]),
              st.text(max_size=12), st.one_of(st.integers(-5, 70000).map(str), st.text(max_size=5))),
    st.builds(lambda d, b: f"/dev/{d}{b}", st.text(max_size=8), st.sampled_from(["", ",57600", ":921600", ",0", ",x"])),
))
def test_fuzzed_connection_strings_parse_or_name_the_problem(text):
    try:
        ep = parse_connection_string(text)
    except BadConnectionStringError as exc:
        assert repr(text.strip()) in str(exc) or repr(text) in str(exc) or "out of range" in str(exc) \
            or "needs the peer" in str(exc) or "baud" in str(exc)
        return
    if ep.kind == "serial":
        assert ep.device and ep.baud > 0
    else:
        assert 0 <= ep.port <= 65535 and ep.host


@pytest.mark.parametrize("conn", ["/nonexistent/ttyX", "/dev/null", "tcp:127.0.0.1:1", "udpin:999.0.0.1:14550"])
def test_connections_that_cannot_open_are_a_link_connection_error(conn):
    with pytest.raises(LinkConnectionError) as exc:
        open_transport(conn, connect_timeout_s=1.0)
    assert str(exc.value)


@pytest.mark.parametrize("conn", ["udpin:0.0.0.0:14550:5", "tcp:127.0.0.1:5760:1"])
def test_a_connection_string_with_two_ports_is_refused_when_parsed(conn):
    """Was: 'udpin:0.0.0.0:14550:5' parsed as host '0.0.0.0:14550' port 5 (greedy host
    pattern), the error came only at open."""
    with pytest.raises(BadConnectionStringError, match="contains ':'"):
        parse_connection_string(conn)


def test_video_source_that_does_not_open_is_a_sequence_error(seqs):
    from tracker.eval.otb import SequenceError, find_sequences

    with pytest.raises(SequenceError, match="cannot open the video"):
        find_sequences(seqs / "clip.mp4")


# ---------------------------------------------------------------------------------------------
# boxes outside the image
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("box", [(500, 500, 20, 20), (-50, -50, 20, 20), (10, 10, 0, 20), (10, 10, 1, 1),
                                 (math.nan, 10, 20, 20), (10, 10, math.inf, 20), ("a", 1, 2, 3), (1, 2, 3)])
def test_start_boxes_outside_the_image_or_degenerate_are_a_bad_box_error(box):
    frame = np.zeros((60, 80, 3), np.uint8)
    with pytest.raises(BadBoxError):
        check_init_box(box, frame.shape)
    with pytest.raises(BadBoxError):
        tracker.create("kaot").init(frame, box)


# ---------------------------------------------------------------------------------------------
# ground-station tracking commands, signing on
# ---------------------------------------------------------------------------------------------

KEY = bytes(range(7, 39))
UNIX = 1.8e9
RES = (1280, 720)


def _sender(kind: str, sysid: int = 255) -> mav.MAVLink:
    # The forgers use their own component id: with the genuine ground station's id a forged
    # packet would also block its genuine ones (the pymavlink replay bug pinned below).
    m = mav.MAVLink(None, sysid, 190 if kind in ("signed", "stale", "unsigned") else 191)
    if kind in ("signed", "wrong_key", "stale"):
        m.signing.secret_key = KEY if kind != "wrong_key" else bytes(32)
        m.signing.sign_outgoing = True
        # "stale": a timestamp a minute older than the link's (a replay)
        m.signing.timestamp = signing_timestamp(UNIX - (60.0 if kind == "stale" else 0.0))
    return m


_param = st.one_of(st.floats(-2.0, 2.0), st.sampled_from([0.0, 1.0, math.nan, math.inf, -math.inf, 1e30, 0.5]))


@st.composite
def _gcs_command(draw):
    cmd = draw(st.sampled_from([mav.MAV_CMD_CAMERA_TRACK_POINT, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE,
                                mav.MAV_CMD_CAMERA_STOP_TRACKING]))
    params = [draw(_param) for _ in range(7)]
    cam_idx = {mav.MAV_CMD_CAMERA_TRACK_POINT: 3, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE: 4,
               mav.MAV_CMD_CAMERA_STOP_TRACKING: 0}[cmd]
    params[cam_idx] = draw(st.sampled_from([0.0, 100.0, 2.0]))
    kind = draw(st.sampled_from(["signed", "signed", "unsigned", "wrong_key", "stale"]))
    target = draw(st.sampled_from([(1, 100), (1, 0), (2, 100)]))
    return cmd, params, kind, target


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_gcs_command(), min_size=1, max_size=8))
def test_fuzzed_ground_station_commands_with_signing_never_crash_and_only_valid_ones_reach_the_app(commands):
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False, system_id=1)
    rig = Rig(ARDUPILOT, config=config, sign_key=KEY).connect()
    senders = {k: _sender(k) for k in ("signed", "unsigned", "wrong_key", "stale")}
    rejected = 0
    for cmd, params, kind, (tsys, tcomp) in commands:
        msg = mav.MAVLink_command_long_message(tsys, tcomp, cmd, 0, *params)
        rig.vehicle.transport.inject(msg.pack(senders[kind]))
        rejected += kind != "signed"
        rig.run(0.01)
    stats = rig.vehicle.stats.parser
    assert stats.signature_rejected == rejected  # every unsigned, wrongly signed or stale one counted
    assert stats.bad_frames == 0
    handed = rig.vehicle.camera.take_requests()
    for r in handed:  # only protocol-valid requests reach the application ...
        if isinstance(r, TrackRectangle):
            x, y, w, h = r.box_px(RES)
            assert 0 <= r.top_left_x < r.bottom_right_x <= 1 and 0 <= r.top_left_y < r.bottom_right_y <= 1
            assert 0 <= x and 0 <= y and x + w <= RES[0] + 1e-6 and y + h <= RES[1] + 1e-6 and w > 0 and h > 0
        elif isinstance(r, TrackPoint):
            assert all(math.isfinite(v) and 0 <= v <= 1 for v in (r.x, r.y, r.radius))
        else:
            assert isinstance(r, StopTracking)
        assert r.requester == (255, 190)
    # ... and only from correctly signed commands addressed to us
    ok = [c for c in commands if c[2] == "signed" and c[3][0] == 1]
    assert len(handed) <= len(ok)


def test_a_forged_packet_cannot_block_the_genuine_ground_station():
    """Was: pymavlink 2.4.50 MAVLink.check_signature stores the stream timestamp BEFORE it
    verifies the signature, so one forged packet with the ground station's ids and a later
    timestamp made every genuine signed command a 'replay'; link.mavlink verifies first."""
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False, system_id=1)
    rig = Rig(ARDUPILOT, config=config, sign_key=KEY).connect()
    forger = mav.MAVLink(None, 255, 190)
    forger.signing.secret_key = bytes(32)
    forger.signing.sign_outgoing = True
    forger.signing.timestamp = signing_timestamp(UNIX + 3600.0)  # an hour ahead
    genuine = _sender("signed")
    point = mav.MAVLink_command_long_message(1, 100, mav.MAV_CMD_CAMERA_TRACK_POINT, 0,
                                             0.5, 0.5, 0.1, 0, 0, 0, 0)
    rig.vehicle.transport.inject(point.pack(forger))
    rig.run(0.05)
    rig.vehicle.transport.inject(point.pack(genuine))
    rig.run(0.05)
    assert rig.vehicle.stats.parser.signature_rejected == 1  # only the forgery
    assert len(rig.vehicle.camera.take_requests()) == 1
    # the replay protection still holds for genuine packets: the same bytes again are refused
    again = point.pack(genuine)
    rig.vehicle.transport.inject(again)
    rig.run(0.05)
    rig.vehicle.transport.inject(again)
    rig.run(0.05)
    assert rig.vehicle.stats.parser.signature_rejected == 2
    assert len(rig.vehicle.camera.take_requests()) == 1


def test_a_tiny_rectangle_is_a_bad_box_for_the_tracker():
    """What a 1e-4-wide rectangle would give the tracker: a BadBoxError at init, after the
    camera ACKed it — which is why the camera component now denies it (next test)."""
    r = TrackRectangle(0.5, 0.5, 0.5 + 1e-4, 0.6, 0.0, (255, 190))
    frame = np.zeros((RES[1], RES[0], 3), np.uint8)
    with pytest.raises(BadBoxError, match="too small"):
        check_init_box(r.box_px(RES), frame.shape)


@pytest.mark.parametrize("width, accepted", [(1e-4, False), (1.0 / RES[0], False), (2.0 / RES[0], True),
                                             (0.1, True)])
def test_rectangles_narrower_than_the_trackers_minimum_are_denied_and_counted(width, accepted):
    """Was: any rectangle inside the image was ACKed, however small, and then failed the
    tracker's 2-px minimum after the ground station had been told ACCEPTED."""
    from link.camera import CameraComponent, CameraConfig

    cam = CameraComponent(CameraConfig(resolution_px=RES), lambda now_s: 0)
    msg = mav.MAVLink_command_long_message(1, 100, mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0,
                                           0.5, 0.5, 0.5 + width, 0.6, 0, 0, 0)
    msg.pack(mav.MAVLink(None, 255, 190))  # sets the sender ids
    ack = cam.handle_command(msg, 0.0)[0]
    requests = cam.take_requests()
    if accepted:
        assert ack.result == mav.MAV_RESULT_ACCEPTED and len(requests) == 1
        check_init_box(requests[0].box_px(RES), (RES[1], RES[0], 3))  # the tracker takes it
        assert cam.rectangles_too_small == 0
    else:
        assert ack.result == mav.MAV_RESULT_DENIED and requests == []
        assert cam.rectangles_too_small == 1 and cam.commands_denied == 1



# ---------------------------------------------------------------------------------------------
# follow sim (with --fault) and follow replay command lines
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["sim", "--size", "10x10"], "--size must be WxH with 16..4096 px"),
        (["sim", "--size", "big"], "--size must be WxH"),
        (["sim", "--fps", "0"], "--fps must be in 1..120"),
        (["sim", "--fps", "nan"], "--fps must be in 1..120"),
        (["sim", "--duration", "-1"], "--duration must be >= 0 s"),
        (["sim", "--duration", "inf"], "--duration must be >= 0 s"),
        (["sim", "--scenario", "moon"], "unknown scenario 'moon'"),
        (["sim", "--tracker", "nope"], "tracker 'nope' cannot be used"),
        (["sim", "--config", "/nonexistent/follow.toml"], "/nonexistent/follow.toml"),
        (["sim", "--fault", "meteor-strike"], "unknown fault scenario 'meteor-strike'; known: packet-loss-20"),
        (["sim", "--short"], "--short needs --fault NAME"),
        (["sim", "--fault", "corrupt-frames", "--realtime"], "lock-step only"),
        (["sim", "--fault", "lookalike", "--scenario", "run"], "runs on the scenario 'crossing'"),
        (["sim", "--fault", "pilot-override", "--pilot-override", "3"], "do not combine"),
        (["sim", "--realtime", "--mavlink-port", "70000"], "ports must be in 0..65535"),
        (["replay", "some-run", "--time-offset", "nan"], "--time-offset must be a finite number"),
        (["replay", "some-run", "--frames", "a:b"], "--frames must be A:B with whole numbers"),
        (["replay", "/nonexistent/run"], "does not exist"),
    ],
)
def test_follow_sim_and_replay_bad_values_exit_2_naming_the_problem(capsys, argv, message):
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_follow_sim_lists_the_fault_scenarios_with_criteria(capsys):
    from follow.faults import fault_scenario_names

    assert cli.main(["sim", "--list-faults"]) == 0
    out = capsys.readouterr().out
    for name in fault_scenario_names():
        assert name in out
    assert "criterion safety" in out and "lock-step only" in out
    assert cli.main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert "crossing" in out and "packet-loss-20" in out
