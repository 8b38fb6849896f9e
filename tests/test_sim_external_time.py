"""Time alignment with an external autopilot: time_boot_ms unwrapping, the clock fit, and the
scenario clock following the autopilot's time when it runs 2× and 5× faster than real time."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from sim.autopilot import FakeAutopilot, memory_pair
from sim.camera import PinholeCamera
from sim.external.camera import ExternalCamera, ExternalCameraParams
from sim.external.clock import BootTime, ClockFit, timesync_sample
from sim.external.observer import TelemetryObserver
from sim.people import WALK_MPS
from sim.render import RenderParams
from sim.scenarios import make_scenario
from sim.world import GroundParams

SMALL = GroundParams(size_m=60.0, m_per_px=0.2)
FAST_RENDER = RenderParams(noise_std_dn=0.0, shadows=False, antialias=False)


def test_boot_time_survives_the_32_bit_wrap_and_out_of_order_samples():
    b = BootTime()
    near = (1 << 32) - 500
    assert b.seconds(near) == pytest.approx(near / 1000.0)
    assert b.seconds(300) == pytest.approx(((1 << 32) + 300) / 1000.0)
    assert b.seconds((1 << 32) - 100) == pytest.approx(((1 << 32) - 100) / 1000.0)  # late sample
    assert b.seconds(200) == pytest.approx(((1 << 32) + 200) / 1000.0)  # slightly out of order
    assert b.reboots == 0


def test_boot_time_notices_a_reboot():
    b = BootTime(reboot_jump_s=10.0)
    b.seconds(600_000)
    assert b.seconds(1_000) == pytest.approx(1.0)
    assert b.reboots == 1 and b.latest_s == pytest.approx(1.0)


@pytest.mark.parametrize("speedup", [1.0, 2.0, 5.0])
def test_clock_fit_measures_the_speed_up_through_receive_jitter(speedup):
    rng = np.random.default_rng(7)
    fit = ClockFit(window_s=20.0)
    for local in np.arange(0.0, 10.0, 0.02):
        jitter = rng.uniform(0.0, 0.004)  # receive latency: messages are seen a little late
        fit.add(local + jitter, 100.0 + speedup * local)
    assert fit.rate == pytest.approx(speedup, rel=2e-3)
    assert fit.autopilot_time(10.0) == pytest.approx(100.0 + speedup * 10.0, abs=0.02 * speedup)


def test_timesync_reply_is_the_autopilot_time_half_way_through_the_round_trip():
    local, ap = timesync_sample(ts1_ns=int(5.0e9), tc1_ns=int(42.0e9), receive_local_s=5.2)
    assert (local, ap) == (pytest.approx(5.1), pytest.approx(42.0))


def _run_lockstep(speedup: float, local_s: float = 3.0):
    """The fake autopilot's clock at ``speedup`` × the observer's; returns records, observer."""
    obs_end, ap_end = memory_pair()
    ap = FakeAutopilot("px4", transport=ap_end)
    obs = TelemetryObserver()
    sc = make_scenario("walk", ground=SMALL)
    cam = ExternalCamera(sc, PinholeCamera.from_fov_deg(160, 120, 80.0), obs,
                         ExternalCameraParams(fps=10.0, start_height_m=0.0), FAST_RENDER)
    records = []
    for local in np.arange(0.0, local_s, 0.01):
        ap.poll(float(local) * speedup)
        for p in obs_end.receive():
            obs.receive(p, float(local))
        obs.update(float(local))
        for p in obs.data_to_send():
            obs_end.send(p)
        frame = cam.render_due(float(local))
        if frame is not None:
            records.append(frame.record)
    return records, obs, sc


def _walking_speed(records, clock: str) -> float:
    walking = [r for r in records if r.started and r.world_t_s > 1.5]  # up to speed
    assert len(walking) >= 5
    pts = np.array([r.target_ne_m for r in walking])
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    span = getattr(walking[-1], clock) - getattr(walking[0], clock)
    return length / span


@pytest.mark.parametrize("speedup", [2.0, 5.0])
def test_people_walk_at_their_speed_in_the_autopilots_time_when_it_runs_faster(speedup):
    records, obs, sc = _run_lockstep(speedup)
    assert obs.clock.rate == pytest.approx(speedup, rel=0.01)
    # the scenario clock advances with the autopilot's time, not the observer's
    assert all(r.started for r in records)  # start_height_m = 0: from the first pose on
    spans = [(b.world_t_s - a.world_t_s, b.t_s - a.t_s)
             for a, b in zip(records[:-1], records[1:], strict=True)]
    assert all(w == pytest.approx(t, abs=1e-3) for w, t in spans)
    assert _walking_speed(records, "t_s") == pytest.approx(WALK_MPS, rel=0.03)
    # seen on the observer's clock the person is `speedup` times faster, as it must be
    assert _walking_speed(records, "local_s") == pytest.approx(WALK_MPS * speedup, rel=0.05)
    # frames are 1/fps apart in autopilot time (10 fps), however fast the autopilot runs
    dt = np.diff([r.t_s for r in records])
    assert np.median(dt) == pytest.approx(0.1, abs=0.011)


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.slow
@pytest.mark.parametrize("speedup", [2.0, 5.0])
def test_standalone_fake_autopilot_with_speedup_is_followed_in_its_time(speedup):
    """``python -m sim.autopilot --speedup N`` in another process, the camera over real UDP."""
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    proc = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--personality", "ardupilot",
                             "--udpin", f"127.0.0.1:{port}", "--speedup", str(speedup),
                             "--duration-s", str(60 * speedup)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        from link.transport import UdpOutTransport

        tr = UdpOutTransport("127.0.0.1", port)
        obs = TelemetryObserver()
        sc = make_scenario("walk", ground=SMALL)
        cam = ExternalCamera(sc, PinholeCamera.from_fov_deg(160, 120, 80.0), obs,
                             ExternalCameraParams(fps=10.0, start_height_m=0.0), FAST_RENDER)
        records = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.5:
            now = time.monotonic()
            for p in tr.receive():
                obs.receive(p, now)
            obs.update(now)
            for p in obs.data_to_send():
                tr.send(p)
            f = cam.render_due(now)
            if f is not None:
                records.append(f.record)
            time.sleep(0.002)
        tr.close()
        assert proc.poll() is None, proc.stderr.read().decode()
        assert obs.clock.rate == pytest.approx(speedup, rel=0.05)
        assert _walking_speed(records, "t_s") == pytest.approx(WALK_MPS, rel=0.05)
        assert _walking_speed(records, "local_s") == pytest.approx(WALK_MPS * speedup, rel=0.1)
    finally:
        proc.terminate()
        proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()


def test_autopilot_runner_refuses_an_absurd_speedup():
    from sim.autopilot.__main__ import main

    assert main(["--speedup", "0", "--duration-s", "0"]) == 2
    assert main(["--speedup", "nan", "--duration-s", "0"]) == 2


def test_people_wait_until_the_take_off_has_ended():
    """The scenario clock starts at the start height only once the vehicle stops climbing."""
    from link.mavlink import MavEncoder, dialect

    obs = TelemetryObserver()
    enc = MavEncoder(1, 1)
    obs.receive(enc.encode(dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)), 0.0)
    obs.receive(enc.encode(dialect.MAVLink_home_position_message(
        473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0)), 0.0)
    sc = make_scenario("walk", ground=SMALL)
    cam = ExternalCamera(sc, PinholeCamera.from_fov_deg(160, 120, 80.0), obs,
                         ExternalCameraParams(fps=10.0, start_height_m=2.0), FAST_RENDER)
    started_at = None
    for k in range(80):  # climb at 1 m/s to 5 m, then hover
        t = 0.1 * k
        h, vd = (t, -1.0) if t < 5.0 else (5.0, 0.0)
        ms = int(round(t * 1000))
        obs.receive(enc.encode(dialect.MAVLink_local_position_ned_message(
            ms, 0.0, 0.0, -h, 0.0, 0.0, vd)), t)
        obs.receive(enc.encode(dialect.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)), t)
        f = cam.render_due(t)
        if f is not None and f.record.started and started_at is None:
            started_at = f.record.t_s
    assert started_at == pytest.approx(5.0, abs=0.11)  # not at 2 m (t = 2 s), mid-climb
    # attitude at exactly the frame rate (10 Hz, time_boot_ms rounded): a frame for every one
    assert cam.frames == 80 and cam.frames_skipped == 0
    assert cam.world_time(7.9) == pytest.approx(7.9 - started_at)
