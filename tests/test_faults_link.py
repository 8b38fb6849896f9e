"""The fault-injecting MAVLink transport (``link.faults``) on its own, and the link
(``link.vehicle.Vehicle``) against the fake autopilot (``sim.autopilot``, both personalities)
through it: loss, reordering, duplication, corruption, jitter, link cuts."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from link.faults import (
    FaultyTransport,
    LinkFaultParams,
    MessageBlock,
    TapTransport,
    longest_gap_s,
    packet_message_id,
)
from link.mavlink import MavParser
from link.transport import UdpInTransport, UdpOutTransport, memory_pair
from link.vehicle import FollowState, LinkConfig, ReleaseReason, Vehicle
from sim.autopilot import FakeAutopilot, UdpTransport
from sim.faults import LinkRig

PERIOD_S = 1.0 / 20.0  # the link's default setpoint rate
PERSONALITIES = ["px4", "ardupilot"]
OFFBOARD_LOSS_S = {"px4": 1.0, "ardupilot": 3.0}  # COM_OF_LOSS_T, GUID_TIMEOUT defaults


def _packet(seq: int = 0) -> bytes:
    m = mav.MAVLink(None, 1, 1)
    m.seq = seq % 256
    return mav.MAVLink_heartbeat_message(2, 12, 0, seq, 4, 3).pack(m)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ---------------------------------------------------------------------------------------------
# the wrapper alone
# ---------------------------------------------------------------------------------------------


def _send_many(params: LinkFaultParams, n: int = 2000, step_s: float = 0.01):
    a, b = memory_pair()
    clock = Clock()
    ft = FaultyTransport(a, clock, params)
    got = []
    for k in range(n):
        ft.send(_packet(k))
        got.extend(b.receive())
        clock.t += step_s
    clock.t += 100.0
    ft.pump()
    got.extend(b.receive())
    return ft, got


def test_no_faults_is_a_transparent_wrapper():
    ft, got = _send_many(LinkFaultParams(), n=100)
    assert got == [_packet(k) for k in range(100)]
    assert ft.stats["outgoing"].delivered == 100 and ft.stats["outgoing"].lost == 0


def test_loss_rate_is_what_was_asked_and_the_seed_repeats_it():
    ft, got = _send_many(LinkFaultParams(drop_rate=0.2, seed=7))
    ft2, got2 = _send_many(LinkFaultParams(drop_rate=0.2, seed=7))
    _, got3 = _send_many(LinkFaultParams(drop_rate=0.2, seed=8))
    assert got == got2 and got != got3
    # binomial(2000, 0.2): mean 400, sd ≈ 18; ±4 sd
    assert 328 <= ft.stats["outgoing"].dropped <= 472
    assert len(got) == 2000 - ft.stats["outgoing"].dropped


def test_delayed_packets_wait_for_the_clock_and_never_for_a_sleep():
    a, b = memory_pair()
    clock = Clock()
    ft = FaultyTransport(a, clock, LinkFaultParams(delay_s=0.25))
    ft.send(_packet(1))
    assert b.receive() == [] and ft.held == 1
    clock.t = 0.2499
    ft.pump()
    assert b.receive() == []
    clock.t = 0.25
    ft.pump()
    assert b.receive() == [_packet(1)]
    assert ft.stats["outgoing"].delayed == 1


def test_reordering_and_jitter_change_the_order_but_lose_nothing():
    ft, got = _send_many(LinkFaultParams(reorder_rate=0.2, jitter_s=0.015, seed=3), n=500)
    assert sorted(got) == sorted(_packet(k) for k in range(500))
    order = [int(mav.MAVLink(None).decode(bytearray(p)).custom_mode) for p in got]
    overtaken = sum(1 for x, y in zip(order, order[1:], strict=False) if y < x)
    assert overtaken > 50
    assert ft.stats["outgoing"].reordered > 50


def test_duplicates_arrive_twice():
    ft, got = _send_many(LinkFaultParams(duplicate_rate=0.2, seed=1), n=500)
    assert len(got) == 500 + ft.stats["outgoing"].duplicated
    assert 60 <= ft.stats["outgoing"].duplicated <= 140


def test_corrupted_packets_are_caught_by_the_parser_and_counted():
    ft, got = _send_many(LinkFaultParams(corrupt_rate=0.2, seed=2), n=1000)
    parser = MavParser()
    decoded = [m for p in got for m in parser.feed(p, datagram=True)]
    corrupted = ft.stats["outgoing"].corrupted
    assert 130 <= corrupted <= 270
    assert len(decoded) == 1000 - corrupted  # not one corrupted packet decodes
    assert parser.stats.bad_frames + (parser.stats.skipped_bytes > 0) > 0
    assert all(m.get_type() == "HEARTBEAT" for m in decoded)


def test_scheduled_cut_drops_both_ways_including_packets_in_flight():
    a, b = memory_pair()
    clock = Clock()
    ft = FaultyTransport(a, clock, LinkFaultParams(delay_s=0.05, cuts=((1.0, 2.0),)))
    clock.t = 0.98
    ft.send(_packet(1))  # due at 1.03: inside the cut, lost in flight
    clock.t = 1.5
    ft.send(_packet(2))
    b.send(_packet(3))
    assert ft.receive() == [] and b.receive() == []
    assert ft.is_cut()
    clock.t = 2.0
    ft.send(_packet(4))
    b.send(_packet(5))
    assert ft.receive() == []  # seen at 2.0, due at 2.05
    clock.t = 2.06
    assert ft.receive() == [_packet(5)]
    assert b.receive() == [_packet(4)]
    assert ft.stats["outgoing"].cut == 2 and ft.stats["incoming"].cut == 1


def test_manual_cut_and_restore():
    a, b = memory_pair()
    ft = FaultyTransport(a, Clock())
    ft.cut()
    ft.send(_packet(1))
    assert b.receive() == []
    ft.restore()
    ft.send(_packet(2))
    assert b.receive() == [_packet(2)]


def test_a_message_block_drops_only_that_message_in_its_window():
    a, b = memory_pair()
    clock = Clock()
    block = MessageBlock((0,), 1.0, 2.0)  # HEARTBEAT
    ft = FaultyTransport(a, clock, LinkFaultParams(blocks=(block,)))
    att = mav.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0).pack(mav.MAVLink(None, 1, 1))
    clock.t = 1.5
    b.send(_packet(1))
    b.send(att)
    assert ft.receive() == [att]
    clock.t = 2.0
    b.send(_packet(2))
    assert ft.receive() == [_packet(2)]
    assert ft.stats["incoming"].blocked == 1
    assert packet_message_id(att) == 30


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(drop_rate=1.5), "drop_rate"),
        (dict(corrupt_rate=-0.1), "corrupt_rate"),
        (dict(delay_s=math.nan), "delay_s"),
        (dict(jitter_s=1e9), "jitter_s"),
        (dict(cuts=((2.0, 1.0),)), "cuts"),
        (dict(direction="sideways"), "direction"),
        (dict(blocks=("ATTITUDE",)), "blocks"),
    ],
)
def test_bad_fault_parameters_are_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LinkFaultParams(**kwargs)


def test_longest_gap_counts_silence_up_to_the_window_end_and_skips_cuts():
    assert longest_gap_s([0.0, 0.05, 0.1], 0.0, 1.0) == pytest.approx(0.9)
    assert longest_gap_s([0.0, 0.05, 0.1, 2.0, 2.05], 0.0, 2.05, exclude=[(0.2, 1.9)]) == pytest.approx(0.05)


# ---------------------------------------------------------------------------------------------
# the link against the fake autopilot through the faults
# ---------------------------------------------------------------------------------------------

FAULTS = {
    "loss-20": LinkFaultParams(drop_rate=0.2, seed=11),
    "reorder-20": LinkFaultParams(reorder_rate=0.2, seed=12),
    "duplicate-20": LinkFaultParams(duplicate_rate=0.2, seed=13),
    "corrupt-20": LinkFaultParams(corrupt_rate=0.2, seed=14),
    "jitter-30ms": LinkFaultParams(delay_s=0.02, jitter_s=0.03, seed=15),
}
LOSSY = {"loss-20", "corrupt-20"}


def _engaged_rig(personality: str, faults: LinkFaultParams | None = None) -> LinkRig:
    rig = LinkRig(personality)
    if faults is not None:
        rig.inject(faults)  # faults from the very start: take-off and engage go through them
    assert rig.take_off(), "did not take off"
    assert rig.engage(), rig.vehicle.engage_error
    return rig


HEARTBEAT_ID = mav.MAVLINK_MSG_ID_HEARTBEAT


def _heartbeat_gap_s(rig: LinkRig, start_s: float, end_s: float) -> float:
    return longest_gap_s(rig.vehicle_tap.times(HEARTBEAT_ID), start_s, end_s)


@pytest.mark.parametrize("fault", list(FAULTS))
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_link_keeps_following_through_packet_faults(personality, fault):
    params = FAULTS[fault]
    rig = _engaged_rig(personality, params)
    t0 = rig.t
    handles = [rig.vehicle.request_message_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 50.0)]
    rig.run(10.0)
    for _ in range(5):  # one command at a time, like the application would
        handles.append(rig.command(lambda: rig.vehicle.request_message_interval(
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0), tries=1))
    t1 = rig.t
    v = rig.vehicle
    # every command ended: accepted, or timed out after its retries — never left hanging
    assert all(h.done for h in handles)
    assert sum(h.ok for h in handles) >= (4 if fault in LOSSY else 6)
    released = rig.first_event(FollowState.RELEASED)
    if released is None:
        assert v.follow_state is FollowState.FOLLOWING
        assert rig.autopilot.mode.name in ("OFFBOARD", "GUIDED")
        end = t1
    else:
        # Only an honest loss: no vehicle heartbeat really arrived for link_timeout_s (at
        # 20 % loss, three 1 Hz heartbeats in a row are lost about once in 125 s).
        assert fault in LOSSY, (released, v.release_detail)
        assert released.reason is ReleaseReason.LINK_LOST
        assert _heartbeat_gap_s(rig, t0, released.t_s) >= v.config.link_timeout_s
        assert rig.commands_sent_after(released.t_s) == 0
        assert rig.mode_requests_sent_after(released.t_s) == 0
        end = released.t_s
    # what the link sends never pauses longer than two periods
    assert rig.longest_sent_gap_s(t0, end) <= 2 * PERIOD_S + 1e-9
    received_gap = rig.longest_received_gap_s(t0, end)
    if fault in LOSSY:  # lost packets are gaps; they stay far below the autopilot's failsafe
        assert received_gap < OFFBOARD_LOSS_S[personality] / 2
    else:  # late packets are gaps as long as their extra latency
        assert received_gap <= 2 * PERIOD_S + params.max_latency_s + 1e-9
    if fault == "corrupt-20":
        assert rig.faulty.stats["incoming"].corrupted > 100
        assert v.stats.parser.bad_frames >= 0.8 * rig.faulty.stats["incoming"].corrupted
        assert rig.autopilot.parser_stats.bad_frames >= 0.8 * rig.faulty.stats["outgoing"].corrupted
    assert rig.autopilot.rejected_setpoints == 0


@pytest.mark.parametrize("personality", PERSONALITIES)
def test_a_short_cut_is_ridden_through(personality):
    rig = _engaged_rig(personality)
    t_cut = rig.t + 1.0
    rig.inject(LinkFaultParams(cuts=((1.0, 1.3),)))
    rig.run(5.0)
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    assert rig.longest_sent_gap_s(t_cut - 1.0, rig.t) <= 2 * PERIOD_S + 1e-9
    gap = rig.longest_received_gap_s(t_cut - 1.0, rig.t, exclude=[(t_cut, t_cut + 0.3)])
    assert gap <= 2 * PERIOD_S + 1e-9


@pytest.mark.parametrize("telemetry_timeout_s, detail", [(1.0, "ATTITUDE"), (10.0, "heartbeat")])
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_a_long_cut_declares_the_vehicle_lost_and_restore_does_not_retake_control(
        personality, telemetry_timeout_s, detail):
    cfg = LinkConfig(telemetry_timeout_s=telemetry_timeout_s)
    rig = LinkRig(personality, link_config=cfg)
    assert rig.take_off() and rig.engage()
    t_cut = rig.t + 0.5
    rig.inject(LinkFaultParams(cuts=((0.5, 5.5),)))  # 5 s > link_timeout_s (3 s)
    rig.run(15.0)
    lost = rig.first_event(FollowState.RELEASED)
    assert lost is not None and lost.reason is ReleaseReason.LINK_LOST
    assert detail in lost.detail
    # declared exactly when the timeout ran out after the last message that got through
    # (the link timeout counts from the last message of any kind: all are proof of life)
    if detail == "heartbeat":
        last = max(t for t, _mid in rig.vehicle_tap.received if t < t_cut)
    else:
        last = max(t for t in rig.vehicle_tap.times(mav.MAVLINK_MSG_ID_ATTITUDE) if t < t_cut)
    timeout = cfg.link_timeout_s if detail == "heartbeat" else telemetry_timeout_s
    assert timeout <= lost.t_s - last <= timeout + 2 * rig.dt_s
    # nothing commanding after the declaration, and no mode request to take control back
    assert rig.commands_sent_after(lost.t_s) == 0
    assert rig.mode_requests_sent_after(lost.t_s) == 0
    assert rig.vehicle.follow_state is FollowState.RELEASED
    assert rig.vehicle.connected(rig.t)  # the link is back ...
    assert not rig.vehicle.commanding  # ... and it stays hands-off
    assert not [t for t in rig.setpoints_received() if t > lost.t_s]


def test_real_time_udp_link_through_loss_and_jitter():
    """Real time: wall clock (time.monotonic) and UDP on 127.0.0.1, 20 % loss + jitter on the
    vehicle's side; the link connects and its commands are answered or time out cleanly."""
    ap_sock = UdpTransport(bind=("127.0.0.1", 0))
    raw = UdpOutTransport("127.0.0.1", ap_sock.local_address[1])
    faulty = FaultyTransport(raw, time.monotonic,
                             LinkFaultParams(drop_rate=0.2, jitter_s=0.01, seed=5))
    vehicle = Vehicle(faulty, LinkConfig(request_streams=False, camera=None))
    ap = FakeAutopilot("px4", transport=ap_sock)
    handles = []
    try:
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            now = time.monotonic()
            ap.poll(now)
            vehicle.poll(now)
            if vehicle.autopilot is not None and len(handles) < 3 and (
                    not handles or handles[-1].done):
                handles.append(vehicle.request_message_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 10))
            time.sleep(0.002)  # the test's own pacing (the library never sleeps)
    finally:
        faulty.close()
        ap_sock.close()
    assert vehicle.autopilot is not None
    assert handles and all(h.done for h in handles[:-1])
    assert any(h.ok for h in handles)
    assert faulty.stats["incoming"].dropped > 0 and faulty.stats["outgoing"].dropped >= 0


def test_tap_records_what_passes_in_both_directions():
    a, b = memory_pair()
    clock = Clock()
    tap = TapTransport(a, clock)
    clock.t = 0.5
    tap.send(_packet(1))
    b.send(_packet(2))
    b.send(b"\xfd\x09garbage")
    assert len(tap.receive()) == 2
    assert tap.sent == [(0.5, 0)] and tap.received == [(0.5, 0)] and tap.bad_received == 1


def test_wrapper_works_on_a_udp_listening_transport():
    """``udpin:`` learns its peer from the first datagram; the wrapper does not get in the way."""
    server = UdpInTransport("127.0.0.1", 0)
    clock = Clock()
    ft = FaultyTransport(server, clock, LinkFaultParams(duplicate_rate=1.0))
    client = UdpOutTransport("127.0.0.1", server.local_address[1])
    try:
        client.send(_packet(1))
        deadline = time.monotonic() + 2.0
        got = []
        while not got and time.monotonic() < deadline:
            got = ft.receive()
        assert got == [_packet(1), _packet(1)]
        ft.send(_packet(2))
        deadline = time.monotonic() + 2.0
        back = []
        while len(back) < 2 and time.monotonic() < deadline:
            back += client.receive()
        assert back == [_packet(2), _packet(2)]
    finally:
        ft.close()
        client.close()


@pytest.mark.parametrize("personality", PERSONALITIES)
def test_late_stale_heartbeats_are_not_taken_for_a_pilot_override(personality):
    """Was: link.vehicle acted on heartbeats in arrival order: a HEARTBEAT sent before the
    engage and delivered 300 ms late read as 'OFFBOARD -> AUTO.LOITER without the application
    asking' and released with PILOT_OVERRIDE. The sequence number tells it is old."""
    rig = LinkRig(personality)
    rig.inject(LinkFaultParams(reorder_rate=0.5, reorder_delay_s=0.3, direction="incoming", seed=11))
    assert rig.take_off() and rig.engage()
    rig.run(10.0)
    assert rig.first_event(FollowState.RELEASED) is None, rig.vehicle.release_detail
    if personality == "px4":  # (seed 11 on PX4 is the reproducer: late heartbeats were overtaken)
        assert rig.vehicle.stats.stale_heartbeats > 0  # ... and they were ignored
    assert rig.vehicle.follow_state is FollowState.FOLLOWING


def test_heavy_loss_with_heartbeats_missing_for_longer_than_the_timeout_is_not_a_lost_link():
    """Was: liveness counted heartbeats only, so at 20 % loss three or more 1 Hz heartbeats
    lost in a row (about every 160 s) released a working link as LINK_LOST. Every message from
    the autopilot is proof of life now; the timeout itself is unchanged (3 s)."""
    rig = LinkRig("px4")
    rig.inject(LinkFaultParams(drop_rate=0.2, seed=10))
    assert rig.take_off() and rig.engage()
    t0 = rig.t
    rig.run(100.0)
    # the heartbeats alone had a gap beyond the link timeout (the old rule would have released)
    assert _heartbeat_gap_s(rig, t0, rig.t) > rig.vehicle.config.link_timeout_s
    assert rig.first_event(FollowState.RELEASED) is None, rig.vehicle.release_detail
    assert rig.vehicle.follow_state is FollowState.FOLLOWING


@pytest.mark.parametrize("personality", PERSONALITIES)
def test_a_real_pilot_switch_is_still_seen_through_late_heartbeats(personality):
    rig = LinkRig(personality)
    rig.inject(LinkFaultParams(reorder_rate=0.5, reorder_delay_s=0.3, direction="incoming", seed=11))
    assert rig.take_off() and rig.engage()
    at = rig.t + 1.0
    pilot_mode = {"px4": "POSCTL", "ardupilot": "LOITER"}[personality]
    rig.autopilot.pilot.switch_mode(pilot_mode, at_s=at)
    rig.run(4.0)
    released = rig.first_event(FollowState.RELEASED)
    assert released is not None and released.reason is ReleaseReason.PILOT_OVERRIDE
    assert released.t_s - at <= 0.3 + 2 * rig.dt_s  # at worst its heartbeat was one of the late ones
    assert rig.commands_sent_after(released.t_s) == 0
