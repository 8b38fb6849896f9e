"""End to end over 127.0.0.1: the fake autopilot (clock at 2× real time) in a thread over UDP,
the camera/world run in another, and a stand-in for ``follow run`` commanding the vehicle
through ``link.vehicle.Vehicle``: the rendered view moves as the vehicle is commanded."""

from __future__ import annotations

import json
import math
import socket
import threading
import time
import urllib.request

import cv2
import numpy as np
import pytest
from external_harness import StandIn, ThreadedAutopilot, heading_velocity

from sim.external.__main__ import main as external_main
from sim.external.camera import ExternalCameraParams
from sim.external.runner import ExternalRun, ExternalRunConfig
from sim.render import RenderParams
from sim.world import GroundParams

SPEEDUP = 2.0


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _latest(run: ExternalRun) -> dict:
    deadline = time.monotonic() + 5.0
    while not run.records and time.monotonic() < deadline:
        time.sleep(0.01)
    return run.records[-1]


@pytest.mark.slow
@pytest.mark.parametrize("personality,gimbal", [("px4", True), ("ardupilot", False)])
def test_commanded_vehicle_moves_the_rendered_view(personality, gimbal, tmp_path):
    ap = ThreadedAutopilot(personality, SPEEDUP, gimbal=gimbal)
    app_port = _free_udp_port()
    cfg = ExternalRunConfig(
        autopilot=f"udpout:127.0.0.1:{ap.port}", app_port=app_port, http_port=0,
        width_px=320, height_px=240, ground=GroundParams(size_m=80.0, m_per_px=0.1),
        render=RenderParams(noise_std_dn=1.0),
        # people stand still (the clock starts only at 100 m): the view changes only because
        # the vehicle and the camera move
        camera=ExternalCameraParams(fps=15.0, start_height_m=100.0),
        out_dir=str(tmp_path / "run"), max_wall_s=60.0)
    run = ExternalRun(cfg)
    stop = threading.Event()
    summary: dict = {}
    th = threading.Thread(target=lambda: summary.update(run.run(stop=stop.is_set)), daemon=True)
    th.start()
    client = StandIn(f"udpout:127.0.0.1:{app_port}")  # through the camera process's relay
    try:
        client.take_off(5.0)
        client.engage()
        # point the camera down at the target; the gimbal is the autopilot's or simulated
        client.fly(heading_velocity(0.0, 0.0), 0.0, 1.5 / SPEEDUP, gimbal_pitch_rad=-0.6)
        before = _latest(run)
        assert before["gimbal_pitch_rad"] == pytest.approx(-0.6, abs=0.03)
        assert before["gimbal_source"] == ("GIMBAL_DEVICE_ATTITUDE_STATUS" if gimbal else "simulated")
        assert before["in_image"] and before["distance_m"] == pytest.approx(8.0, abs=0.3)

        # 1) fly towards the target for 3 s of autopilot time at 1.5 m/s
        yaw = client.vehicle.telemetry.attitude.yaw_rad
        client.fly(heading_velocity(yaw, 1.5), 0.0, 3.0 / SPEEDUP, gimbal_pitch_rad=-0.6)
        near = _latest(run)
        flown = math.dist(before["vehicle_ned_m"][:2], near["vehicle_ned_m"][:2])
        assert 2.5 < flown < 4.6
        assert near["distance_m"] == pytest.approx(before["distance_m"] - flown, abs=0.3)
        assert near["box"][3] > 1.2 * before["box"][3]  # the person looks bigger
        # the stream serves what was rendered, at the camera's size
        cap = cv2.VideoCapture(run.stream_url)
        ok, img = cap.read()
        cap.release()
        assert ok and img.shape == (240, 320, 3)
        # and the truth of the newest frame beside it (a client can take its start box there)
        meta_url = run.stream_url.replace("stream.mjpg", "meta.json")
        with urllib.request.urlopen(meta_url, timeout=5) as resp:
            meta = json.loads(resp.read())
        assert meta["frame"] >= near["frame"] and len(meta["box"]) == 4

        # 2) turn right: the target slides to the left of the image
        client.fly(heading_velocity(0.0, 0.0), 0.35, 1.5 / SPEEDUP, gimbal_pitch_rad=-0.6)
        turned = _latest(run)
        assert turned["vehicle_yaw_rad"] > near["vehicle_yaw_rad"] + 0.2
        assert turned["centre_px"][0] < near["centre_px"][0] - 40
        # the pose in the truth is the autopilot's own state, moved into the world frame
        with ap.lock:
            truth_home = ap.autopilot.vehicle.position_ned_m.copy()
        pos_home = run.camera.anchor.to_home(np.array(_latest(run)["vehicle_ned_m"]))
        np.testing.assert_allclose(pos_home, truth_home, atol=0.15)
    finally:
        stop.set()
        th.join(10.0)
        client.close()
        ap.close()
    assert summary["autopilot_speedup"] == pytest.approx(SPEEDUP, rel=0.02)
    assert summary["autopilot_flavour"] == personality.upper()
    assert summary["gimbal_commands_seen"] > 0
    folder = tmp_path / "run"
    on_disk = json.loads((folder / "summary.json").read_text())
    lines = (folder / "truth.jsonl").read_text().splitlines()
    assert on_disk["frames_rendered"] == len(lines) == len(run.records) > 30
    assert on_disk["metrics"]["frames"] == 0  # the scenario clock never started (see above)


def test_cli_reports_a_missing_autopilot_and_bad_options(tmp_path, capsys):
    assert external_main(["--scenario", "nowhere", "--out", str(tmp_path / "a")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert external_main(["--autopilot", "bogus:1", "--out", str(tmp_path / "b")]) == 2
    assert "connection string" in capsys.readouterr().err
    port = _free_udp_port()
    rc = external_main(["--autopilot", f"udpout:127.0.0.1:{port}", "--http-port", "0",
                        "--size", "160x120", "--connect-timeout-s", "0.5",
                        "--ground-m-per-px", "0.5",
                        "--out", str(tmp_path / "c")])
    assert rc == 1
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["stop_reason"] == "no autopilot" and summary["frames_rendered"] == 0


def test_relay_hands_whole_frames_to_the_application_from_a_tcp_autopilot(tmp_path):
    """ArduPilot SITL's SERIAL ports are TCP byte streams: the relay must cut them into whole
    MAVLink frames before sending them to the application as datagrams."""
    from link.transport import TcpServerTransport
    from link.vehicle import LinkConfig, Vehicle
    from sim.autopilot import FakeAutopilot

    server = TcpServerTransport("127.0.0.1", 0)
    ap = FakeAutopilot("ardupilot", transport=server)
    app_port = _free_udp_port()
    cfg = ExternalRunConfig(autopilot=f"tcp:127.0.0.1:{server.local_address[1]}",
                            app_port=app_port, http_port=0, width_px=160, height_px=120,
                            ground=GroundParams(size_m=40.0, m_per_px=0.25),
                            render=RenderParams(noise_std_dn=0.0), max_wall_s=30.0)
    run = ExternalRun(cfg)
    app = Vehicle.connect(f"udpout:127.0.0.1:{app_port}", LinkConfig())
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 4.0:
            now = time.monotonic() - t0
            ap.poll(now)
            run.step(now)
            app.poll(now)
            if app.connected(now) and app.telemetry.attitude is not None and run.records:
                break
            time.sleep(0.005)
        assert app.connected(now) and app.telemetry.attitude is not None
        assert app.stats.parser.bad_frames == 0  # no frame cut by a datagram boundary
        assert run.relay.to_app > 0 and run.relay.from_app > 0
        assert run.records and run.observer.autopilot.name == "ARDUPILOT"
    finally:
        app.close()
        run.close()
        server.close()
