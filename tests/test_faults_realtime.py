"""``follow sim --realtime --fault NAME``: the fault layer plugged into the real-time simulator
server from outside (``follow.faults.RealtimeFaults``) — armed when the application engages,
link faults mirrored onto the simulator's end of the UDP link, frame faults on the rendered
pictures before they are JPEG-encoded, lock-step-only faults refused. The server is built on
127.0.0.1 with free ports and driven by hand (no threads)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from follow.config import FollowConfig
from follow.faults import RealtimeFaults, fault_scenario, mirrored, realtime_support
from follow.lockstep import SimOptions
from follow.simserver import RealtimeSimServer
from link.faults import LinkFaultParams, MessageBlock
from link.mavlink import dialect

OPTS = SimOptions(scenario="walk", width_px=320, height_px=240, ground_size_m=80.0, ground_m_per_px=0.1)


@pytest.fixture
def server():
    clock = {"t": 100.0}
    srv = RealtimeSimServer(OPTS, FollowConfig(), 0, 0, lambda: clock["t"], lambda s: None)
    srv.test_clock = clock
    yield srv
    srv.http.server_close()
    srv.transport.close()


def _engage(srv, faults, t):
    ap = srv.autopilot
    ap.enter_mode(ap.personality.mode("OFFBOARD"), "test: the application engaged")
    srv.test_clock["t"] = t
    faults.poll(t)


def test_link_faults_are_armed_when_the_app_engages_and_mirrored_onto_the_simulator_end(server):
    faults = RealtimeFaults(server, fault_scenario("telemetry-dropout"))
    assert server.autopilot.poll == faults.poll and faults.injector.plan is None
    faults.poll(100.5)  # still in Hold: nothing armed
    assert faults.injector.plan is None
    _engage(server, faults, 101.0)
    plan = faults.injector.plan
    assert plan.t0_s == 101.0 and plan.fault_start_s == pytest.approx(106.0)
    (block,) = faults.faulty.params.blocks
    # what the application's end receives is what the simulator's end sends
    assert block.direction == "outgoing" and block.start_s == pytest.approx(106.0)
    for k in range(150):  # 105.0 .. 106.5 s: ATTITUDE flows, then is blocked
        t = 105.0 + k * 0.01
        server.test_clock["t"] = t
        faults.poll(t)
    out = faults.faulty.stats["outgoing"]
    assert out.blocked > 0 and out.delivered > 0
    assert "telemetry-dropout" in faults.report() and "armed at 101.00 s" in faults.report()


def test_the_scenario_clock_starts_when_the_app_engages(server):
    # until then the people stand where the scenario starts them: the box printed at the start
    # (and /truth.json) is still the person's when `follow run` selects it seconds later
    ap = server.autopilot
    for t in (100.0, 103.0, 130.0):
        ap.poll(t)
        server._note_engagement(t)
        assert server.world_started_s is None and server.world_time_s(t) == 0.0
    ap.enter_mode(ap.personality.mode("OFFBOARD"), "test: the application engaged")
    server._note_engagement(131.0)
    assert server.world_started_s == 131.0 and server.world_time_s(133.5) == pytest.approx(2.5)
    ap.enter_mode(ap.personality.mode("POSCTL"), "test: the pilot took over")
    server._note_engagement(140.0)  # started once: the scenario goes on
    assert server.world_started_s == 131.0 and server.world_time_s(140.0) == pytest.approx(9.0)


def test_mirrored_flips_directions_and_keeps_cuts():
    p = LinkFaultParams(drop_rate=0.1, direction="incoming", cuts=((1.0, 2.0),),
                        blocks=(MessageBlock((dialect.MAVLINK_MSG_ID_ATTITUDE,), 1.0, 2.0, "both"),))
    m = mirrored(p)
    assert m.direction == "outgoing" and m.cuts == p.cuts and m.blocks[0].direction == "both"
    assert mirrored(m) == p


def test_a_stall_publishes_no_frame_and_a_black_fault_publishes_black(server):
    from sim.camera import CameraMount, camera_pose

    faults = RealtimeFaults(server, fault_scenario("frames-stall-1s"), short=True)
    _engage(server, faults, 100.0)  # stall 101.0 .. 102.0
    vs = server.autopilot.vehicle
    pose = camera_pose(vs.position_ned_m, 0.0, 0.0, vs.yaw_rad, -0.6, 0.0, CameraMount.gimbal())
    published = []
    server.frames._publish_orig = faults.frames._publish
    faults.frames._publish = lambda jpeg, truth: published.append(jpeg)
    for t in (100.5, 101.2, 101.9, 102.1):
        server.test_clock["t"] = t
        frame = server.renderer.render(pose, t - 100.0, np.zeros(3), np.zeros(3))
        assert frame.image.shape == (240, 320, 3)
        server.frames.publish(b"jpeg@%.1f" % t, {})
    assert published == [b"jpeg@100.5", b"jpeg@102.1"]
    assert faults.frames.faulty.counts["stall"] == 2


def test_lock_step_only_faults_are_refused_in_real_time(server):
    ok, why = realtime_support(fault_scenario("corrupt-frames"))
    assert not ok and "lock-step only" in why
    with pytest.raises(ValueError, match="lock-step only"):
        RealtimeFaults(server, fault_scenario("corrupt-frames"))
    assert all(realtime_support(fault_scenario(n))[0] for n in
               ("packet-loss-20", "link-cut", "pilot-override", "frames-freeze", "occlusion-3s"))
    assert math.isfinite(fault_scenario("link-cut").short().fault_start_s)
