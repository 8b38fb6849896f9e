"""The coast policy end to end: a person walking steadily (the ``walk`` scenario) is painted
over for 3 s (the ``occlusion-3s`` fault, short version, at low resolution). While the
prediction is precise the vehicle goes on at the person's speed; once it is not, the speed
decays; the steady target's longer coast (``coast_steady_timeout_s``) bridges the 3 s without
a hold. With the steadiness test made impossible (``coast_steady_mps`` 0) the same run slows
from the first coasting tick and the ladder enters HOLD at ``coast_timeout_s`` — the check is
not vacuous."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from follow.config import FollowConfig
from follow.faults import FaultLockstepSim, FaultScenario, FrameFault, fault_scenario
from follow.lockstep import SimOptions

SMALL = dict(width_px=320, height_px=240, ground_size_m=80.0, ground_m_per_px=0.1)


def _coast_ticks(config: FollowConfig):
    sc = fault_scenario("occlusion-3s").short()
    sim = FaultLockstepSim(sc, SimOptions(scenario="walk", duration_s=sc.duration_s, **SMALL), config)
    try:
        recs = sim.run().records
    finally:
        sim.close()
    # the coast the fault causes: the first unbroken run of COAST ticks (a refit of the box
    # after the re-acquisition may cost a few more frames of coast later)
    first = next((i for i, r in enumerate(recs) if r.state == "coast"), len(recs))
    end = next((i for i in range(first, len(recs)) if recs[i].state != "coast"), len(recs))
    coast = [r for r in recs[first:end] if r.cmd_vel_ned_mps is not None]
    hold = next((r.t_s for r in recs if r.state == "hold"), None)
    return coast, hold


def _speed(r) -> float:
    return math.hypot(r.cmd_vel_ned_mps[0], r.cmd_vel_ned_mps[1])


@pytest.mark.slow
def test_coasting_after_a_steady_walker_keeps_the_speed_while_the_prediction_is_precise():
    cfg = FollowConfig()
    coast, hold = _coast_ticks(cfg)
    assert coast and hold is None  # coasted through: the person was back before the steady timeout
    assert cfg.state.coast_timeout_s + 0.3 < coast[-1].t_s - coast[0].t_s < cfg.state.coast_steady_timeout_s
    limit = cfg.control.coast_full_speed_std_m
    precise = [r for r in coast if r.est_pos_std_m <= limit]
    unsure = [r for r in coast if r.est_pos_std_m > limit]
    assert len(precise) >= 15 and unsure  # about 1.5 s at full speed, then the decay
    walk = 1.4  # the scenario's walking speed (m/s)
    assert min(_speed(r) for r in precise[5:]) >= 0.8 * walk
    assert _speed(coast[-1]) < _speed(unsure[0]) - 0.05  # slowing once the prediction is unsure

    never_steady = replace(cfg, control=replace(cfg.control, coast_steady_mps=0.0))
    coast0, hold0 = _coast_ticks(never_steady)
    assert hold0 is not None
    assert hold0 - coast0[0].t_s == pytest.approx(cfg.state.coast_timeout_s, abs=0.1)  # the ladder
    n = min(len(coast0), len(precise))
    assert n >= 15
    # the old policy: the speed decays with coast_decay_s from the start of the coast
    assert _speed(coast0[n - 1]) < _speed(precise[n - 1]) - 0.1


def test_a_coast_after_a_short_follow_keeps_that_follows_first_measurement():
    import numpy as np

    from follow.app import coast_rollback_age
    from follow.estimator import TargetEstimator

    # the usual case: a long FOLLOW, the rollback and the verifier's doubt add up
    assert coast_rollback_age(0.4, math.nan, 30.0, 10.0) == pytest.approx(0.4)
    assert coast_rollback_age(0.4, 0.5, 30.0, 10.0) == pytest.approx(0.9)
    # a FOLLOW of 0.1 s (re-acquired after a coast): not back past its start
    assert coast_rollback_age(0.4, 0.5, 30.1, 30.0) == pytest.approx(0.1)
    assert coast_rollback_age(0.4, math.nan, 30.0, 30.0) == 0.0  # nothing to undo
    assert coast_rollback_age(0.4, math.nan, math.nan, 30.0) == pytest.approx(0.4)

    # on the filter: a person walking north, lost at 1.0 s and found again at 1.5 s 3 m to
    # the east (they turned); the FOLLOW lasts 4 frames, then the tracker is unsure again
    cfg = FollowConfig().estimator
    est = TargetEstimator(cfg)
    r = np.eye(2) * 0.04
    for k in range(31):
        est.update(np.array([1.4 * k / 30.0, 0.0]), r, k / 30.0)
    before = est.predicted(1.5).pos_ne_m
    found = [1.5 + k / 30.0 for k in range(4)]
    after_first = None
    for t in found:
        assert est.update(np.array([1.7, 3.0 + 1.4 * (t - 1.5)]), np.eye(2) * 4.0, t).outcome == "accepted"
        if after_first is None:
            after_first = est.predicted(t).pos_ne_m.copy()
    assert after_first[1] > before[1] + 0.1  # the first measurement moved the estimate east
    assert est.rollback(coast_rollback_age(cfg.coast_rollback_s, math.nan, est.last_update_s, found[0]))
    assert est.t_s == pytest.approx(found[0])  # the re-acquisition's first measurement stays
    assert est.predicted(found[0]).pos_ne_m == pytest.approx(after_first)
    # the plain rollback would have gone back to before the loss
    est2 = TargetEstimator(cfg)
    for k in range(31):
        est2.update(np.array([1.4 * k / 30.0, 0.0]), r, k / 30.0)
    for t in found:
        est2.update(np.array([1.7, 3.0 + 1.4 * (t - 1.5)]), np.eye(2) * 4.0, t)
    assert est2.rollback(cfg.coast_rollback_s) and est2.t_s <= 1.0 + 1e-9


def test_a_coast_after_a_refit_doubted_from_its_start_goes_back_past_the_re_acquisition():
    """A refit (the tracker restarted on the whole person around a partial box) whose
    re-acquisition the verifier doubts from its first frames put the tracker on something
    else (seen pipelined in 'occlusion': a person going behind an occluder was refitted, the
    new box stayed on the occluder's edge and dragged the velocity from 1.2 to 0.1 m/s along
    the line of sight): the coast starts from before it. Without a refit the re-acquisition's
    first measurement stays, doubted or not (in 'long': people who had turned)."""
    import numpy as np

    from follow.app import coast_rollback_age
    from follow.estimator import TargetEstimator

    # FOLLOW from 30.0 s, latest measurement 30.2 s, doubted for 0.1 s (since 30.1 s)
    assert coast_rollback_age(0.4, 0.1, 30.2, 30.0) == pytest.approx(0.2)  # capped, as before
    assert coast_rollback_age(0.4, 0.1, 30.2, 30.0, 30.1) == pytest.approx(0.2)  # no refit
    assert coast_rollback_age(0.4, 0.1, 30.2, 30.0, 30.1, 29.9) == pytest.approx(0.5)
    assert coast_rollback_age(0.4, 0.1, 30.2, 30.0, 30.1, 29.0) == pytest.approx(0.2)  # an old refit
    assert coast_rollback_age(0.4, 0.1, 30.2, 30.0, math.nan, 29.9) == pytest.approx(0.2)  # no doubt
    # a long FOLLOW: the cap does not bind either way
    assert coast_rollback_age(0.4, 0.1, 32.0, 30.0, 31.9, 29.9) == pytest.approx(0.5)

    # on the filter: a person walking north at 1.4 m/s, lost at 1.0 s (a coast from before
    # the loss), the tracker refitted at 1.1 s, its box "found" at 1.2 s on a still edge
    # 0.3 m behind, doubted from 1.27 s
    cfg = FollowConfig().estimator
    est = TargetEstimator(cfg)
    r = np.eye(2) * 0.04
    for k in range(31):
        est.update(np.array([1.4 * k / 30.0, 0.0]), r, k / 30.0)
    assert est.rollback(cfg.coast_rollback_s)  # the first coast
    walking = est.predicted(est.t_s).vel_ne_mps.copy()
    assert walking[0] == pytest.approx(1.4, abs=0.15)
    found = [1.2 + k / 30.0 for k in range(6)]
    for t in found:
        est.update(np.array([1.1, 0.0]), np.eye(2) * 0.09, t)
    assert est.predicted(found[-1]).vel_ne_mps[0] < 0.8  # dragged toward the still edge
    doubt_since = found[2]
    kept = coast_rollback_age(cfg.coast_rollback_s, found[-1] - doubt_since, est.last_update_s,
                              found[0], doubt_since)  # no refit: the first measurement stays
    assert kept == pytest.approx(found[-1] - found[0])
    age = coast_rollback_age(cfg.coast_rollback_s, found[-1] - doubt_since, est.last_update_s,
                             found[0], doubt_since, refit_s=found[0] - 0.1)
    assert est.rollback(age)
    assert est.t_s < found[0]  # back to before the re-acquisition
    assert est.predicted(est.t_s).vel_ne_mps == pytest.approx(walking)


class _HiddenAt(FaultLockstepSim):
    """The target painted over from ``hide_s`` to ``show_s`` of scenario time (the fault
    layer's frame faults run on the link clock, which starts ahead of the scenario's)."""

    hide_s = show_s = 0.0
    _armed = False

    def _render(self, t, world_t):
        if not self._armed:
            self._armed = True
            self.faulty_frames.add(FrameFault("occlude", t - world_t + self.hide_s, t - world_t + self.show_s))
        return super()._render(t, world_t)


def _hidden_as_they_stop(config: FollowConfig):
    # 'stop-and-go': the person jogs at 2.75 m/s, slows at 2 m/s^2 from 21.0 s and stands
    # still from 22.3 s; they are hidden from 22.1 s (still in the last steps) to 24.1 s
    hide_s, show_s = 22.1, 24.1
    sim = _HiddenAt(FaultScenario("hidden-as-they-stop", "", "", base_scenario="stop-and-go"),
                    SimOptions(scenario="stop-and-go", duration_s=show_s + 1.0, **SMALL), config)
    sim.hide_s, sim.show_s = hide_s, show_s
    try:
        run = sim.run()
    finally:
        sim.close()
    person = sim.scenario.world.target
    assert 0.2 < person.state_at(hide_s).speed_mps < 1.0 and person.state_at(22.4).speed_mps == 0.0
    ticks = list(zip(run.records, run.truth, strict=True))
    coast = [(r, tr) for r, tr in ticks if hide_s <= tr.world_t_s <= show_s and r.state == "coast"]
    after = [r for r, tr in ticks if show_s <= tr.world_t_s]
    return coast, after


@pytest.mark.slow
def test_a_person_hidden_as_they_stop_is_coasted_to_a_stop_not_flown_over():
    cfg = FollowConfig()
    assert cfg.control.coast_stop_decel_mps2 > 0.0  # on by default
    coast, after = _hidden_as_they_stop(cfg)
    assert len(coast) >= 30  # coasted (not held) for at least 1 s of the 2 s
    est_speed = [math.hypot(*r.est_vel_ne_mps) for r, _ in coast]
    assert max(est_speed[3:]) < 0.3  # predicted to stand, not to jog on
    assert min(tr.distance_m for _, tr in coast) > cfg.control.follow_distance_m - 2.0  # inside the band
    assert any(r.state == "follow" for r in after)  # found again where they stopped

    # off, the same run: the estimate jogs on, the vehicle closes on the person standing
    # still and has lost the band before the coast ends
    off = replace(cfg, control=replace(cfg.control, coast_stop_decel_mps2=0.0))
    coast0, _ = _hidden_as_they_stop(off)
    assert coast0 and min(math.hypot(*r.est_vel_ne_mps) for r, _ in coast0) > 1.5
    assert min(tr.distance_m for _, tr in coast0) < cfg.control.follow_distance_m - 3.0
