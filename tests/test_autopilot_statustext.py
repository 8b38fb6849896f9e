"""The fake autopilot receives the companion's STATUSTEXT (what a ground station would show):
single texts, long texts reassembled from their chunks, lost chunks marked, both personalities."""

from __future__ import annotations

import logging

import pytest

from link.mavlink import MavEncoder, dialect
from link.transport import memory_pair
from link.vehicle import LinkConfig, StatusSeverity, Vehicle
from sim.autopilot import FakeAutopilot

DT = 0.01


def _session(personality):
    ours, theirs = memory_pair()
    vehicle = Vehicle(ours, LinkConfig(camera=None))
    ap = FakeAutopilot(personality, transport=theirs)
    t = 0.0

    def run(duration_s):
        nonlocal t
        end = t + duration_s
        while t < end - 1e-9:
            ap.poll(t)
            vehicle.poll(t)
            t = round(t + DT, 9)
        ap.poll(t)

    run(0.5)  # heartbeats both ways: the link knows the vehicle
    return vehicle, ap, run


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_companion_texts_arrive_at_the_fake_autopilot_and_are_logged(personality, caplog):
    vehicle, ap, run = _session(personality)
    with caplog.at_level(logging.INFO, logger="sim.autopilot.core"):
        vehicle.send_statustext("follow: target lost, holding", StatusSeverity.WARNING)
        long = "follow: target lost, switching to RTL after 10 s of hold at 8 m above ground"
        vehicle.send_statustext(long, StatusSeverity.WARNING)
        vehicle.send_statustext("follow: target re-acquired")
        run(1.0)
    got = [(r.severity, r.text, r.complete, r.component_id) for r in ap.received_statustexts]
    assert got == [(4, "follow: target lost, holding", True, 191),
                   (4, long, True, 191),
                   (6, "follow: target re-acquired", True, 191)]
    assert "follow: target re-acquired" in caplog.text
    assert ap.internal_errors == 0


def _text(enc, text, msg_id, seq, severity=6):
    return enc.encode(dialect.MAVLink_statustext_message(severity=severity, text=text.encode(),
                                                         id=msg_id, chunk_seq=seq))


def test_a_missing_chunk_is_marked_and_a_never_finished_text_is_given_up():
    ap = FakeAutopilot("px4")
    enc = MavEncoder(1, 191)
    a, b, c = "A" * 50, "B" * 50, "C" * 10
    ap.receive(_text(enc, a, 7, 0), 0.0)
    ap.receive(_text(enc, c, 7, 2), 0.1)  # chunk 1 lost on the way
    (r,) = ap.received_statustexts
    assert r.text == a + "…" + c and not r.complete
    ap.receive(_text(enc, b, 9, 0), 0.2)  # its last chunk never comes
    ap.receive(_text(enc, "later", 0, 0), 3.0)
    texts = [(x.text, x.complete) for x in ap.received_statustexts]
    assert texts == [(a + "…" + c, False), (b + "…", False), ("later", True)]
    assert ap.internal_errors == 0
