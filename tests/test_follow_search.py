"""The search sweep end to end: a person walking (the ``walk`` scenario) is painted over for
good (the ``target-leaves-view`` fault, full length, at low resolution). After the coast and
a hover facing the prediction until the estimate runs out, the vehicle searches: it keeps its position and height and turns
once all the way round at the sweep rate, within the yaw-rate limit; then the lost action."""

from __future__ import annotations

import math

import numpy as np
import pytest

from follow.config import FollowConfig
from follow.faults import FaultLockstepSim, fault_scenario
from follow.lockstep import SimOptions
from follow.state import hold_end_bound_s, search_duration_s

SMALL = dict(width_px=320, height_px=240, ground_size_m=80.0, ground_m_per_px=0.1)


@pytest.mark.slow
def test_the_vehicle_searches_by_turning_in_place_then_takes_the_lost_action():
    cfg = FollowConfig()
    sc = fault_scenario("target-leaves-view")
    sim = FaultLockstepSim(sc, SimOptions(scenario="walk", duration_s=sc.duration_s, **SMALL), cfg)
    try:
        result = sim.run()
    finally:
        sim.close()
    recs = result.records
    hold = next(r.t_s for r in recs if r.state == "hold")
    search = [r for r in recs if r.output == "search"]
    lost = next(r.t_s for r in recs if r.state == "lost")
    assert search, "no search"
    # when the estimate runs out, at the latest search_delay_s into the hold
    assert search[0].t_s - hold <= cfg.state.search_delay_s + 0.1
    assert not search[0].est_valid or search[0].t_s - hold == pytest.approx(cfg.state.search_delay_s, abs=0.1)
    # (the record's estimate is the one at the command time, command_latency_s ahead)
    ahead = cfg.estimator.command_latency_s + 0.1
    assert all(r.est_valid for r in recs if hold <= r.t_s < search[0].t_s - ahead)  # on the prediction till then
    assert search[-1].t_s - search[0].t_s == pytest.approx(search_duration_s(cfg.state), abs=0.1)
    assert lost - hold <= hold_end_bound_s(cfg.state) + 0.1
    assert all(r.state == "hold" for r in search)
    assert any("search sweep started" in r.reason for r in search)
    # position and height held: no horizontal command once braked, no drift
    braked = [r for r in search if r.t_s >= search[0].t_s + 2.0]
    assert max(math.hypot(*r.cmd_vel_ned_mps[:2]) for r in braked) < 1e-6
    p0 = np.array(braked[0].vehicle_pos_ned_m)
    assert max(float(np.hypot(*(np.array(r.vehicle_pos_ned_m)[:2] - p0[:2]))) for r in braked) < 1.0
    assert max(abs(r.height_agl_m - cfg.control.follow_height_m) for r in braked) < 0.5
    # turning at about the sweep rate, within the limit, and round every bearing
    rates = np.array([r.cmd_yaw_rate_rads for r in braked])
    assert np.all(np.abs(rates) <= cfg.limits.max_yaw_rate_rads + 1e-6)
    assert np.median(np.abs(rates)) == pytest.approx(cfg.state.search_yaw_rate_rads, rel=0.15)
    # every bearing was in the picture at some moment (within half the field of view of a heading)
    yaw = np.array([r.vehicle_yaw_rad for r in search])
    bearings = np.radians(np.arange(0.0, 360.0, 1.0))
    gap = np.abs((bearings[:, None] - yaw[None, :] + np.pi) % (2 * np.pi) - np.pi).min(axis=1)
    assert np.all(gap <= 0.5 * cfg.camera.hfov_rad)
    assert np.ptp(np.unwrap(yaw)) > np.radians(300.0)  # turned (nearly) all the way round


class _NoVehicle:
    telemetry = None
    follow_state = None


class _NoTracker:
    def init(self, frame, box):
        pass

    def update(self, frame):
        raise AssertionError("not used")


def _holding_app(steady: bool, last_seen_unsteady: bool = True):
    """A FollowApp in a hold whose sweep starts at 5 s, for a person last seen 8 m north of
    the vehicle, moving east, and predicted (after a 4 s coast at 2.5 m/s) 10 m further
    east; the vehicle state to steer with."""
    from dataclasses import replace

    from follow.app import FollowApp
    from follow.control import VehicleState
    from follow.state import MachineState, Mode

    cfg = FollowConfig()
    cfg = replace(cfg, state=replace(cfg.state, search_last_seen_unsteady=last_seen_unsteady))
    app = FollowApp(_NoVehicle(), _NoTracker(), cfg, (320, 240))
    app.estimator.reset(np.array([8.0, 0.0]), np.eye(2) * 0.05, 0.0)
    for k in range(1, 11):  # walking east at 2.5 m/s
        app.estimator.update(np.array([8.0, 0.25 * k]), np.eye(2) * 0.05, 0.1 * k)
    app._seen_bearings.extend((0.1 * k, math.atan2(0.25 * k, 8.0)) for k in range(1, 11))
    app._last_seen_ne = (8.0, 2.5)
    app._coast_steady = steady
    app.machine = MachineState(Mode.HOLD, 5.0, hold_since_s=5.0, search_since_s=5.0)
    return app, VehicleState((0.0, 0.0, -8.0), 0.0, 8.0, (0.0, 0.0), -0.7)


def _sweep_start(steady: bool, last_seen_unsteady: bool = True) -> float:
    """The sweep heading (deg) at its first tick (:func:`_holding_app`)."""
    app, vstate = _holding_app(steady, last_seen_unsteady)
    est = app.estimator.predicted(5.0)
    assert est.pos_ne_m[1] > 12.0  # the prediction ran on east
    return math.degrees(app._search_heading(5.0, vstate, est))


def test_after_an_unsteady_coast_the_sweep_is_centred_where_the_person_was_last_seen():
    # after a coast that followed the prediction east and found nobody, a person who had been
    # turning is looked for round the place they were last seen (bearing 17 deg), not round
    # the prediction (56 deg); after a steady coast the prediction stays the reference
    last_seen = math.degrees(math.atan2(2.5, 8.0))
    assert _sweep_start(steady=False) == pytest.approx(last_seen, abs=0.5)
    predicted = _sweep_start(steady=True)
    assert predicted > last_seen + 30.0
    assert _sweep_start(steady=False, last_seen_unsteady=False) == pytest.approx(predicted, abs=1e-9)


def test_a_sighting_during_the_sweep_stops_it_on_the_person_for_a_while():
    # 1 s into the sweep the person is seen (the estimator takes a fix) to the north-west:
    # for search_sighting_s the camera faces the prediction from that sighting, not the
    # sweep's heading; then the sweep goes on where its time has come to
    app, vstate = _holding_app(steady=True)
    hold_s = app.config.state.search_sighting_s
    sweep = [math.degrees(app._search_heading(t, vstate, app.estimator.predicted(t))) for t in (5.0, 6.0)]
    app.estimator.reset(np.array([6.0, -6.0]), np.eye(2) * 0.05, 6.0)
    for t in (6.0, 6.0 + hold_s - 0.1):
        heading = math.degrees(app._search_heading(t, vstate, app.estimator.predicted(t)))
        assert heading == pytest.approx(-45.0, abs=0.5)
    later = 6.0 + hold_s + 0.1
    resumed = math.degrees(app._search_heading(later, vstate, app.estimator.predicted(later)))
    assert abs(resumed + 45.0) > 20.0 and abs(sweep[1] + 45.0) > 20.0
