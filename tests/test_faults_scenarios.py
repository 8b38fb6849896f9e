"""The fault scenario library (``follow.faults``): every scenario's injection is well formed and
applies to the real wrappers, and every checker passes a synthetic run that behaves and fails
one that does not (records are ``follow.status.StatusRecord``, as the runner writes them)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from follow.config import FollowConfig
from follow.faults import (
    FAULT_SCENARIOS,
    CheckContext,
    UnknownFaultScenarioError,
    fault_scenario,
    fault_scenario_names,
    safety_violations,
)
from follow.status import StatusRecord
from link.faults import FaultyTransport, LinkFaultParams
from link.transport import memory_pair
from sim.faults import FaultyFrames, FrameFault
from sim.scenarios import scenario_names

TICK = 1.0 / 30.0
T0 = 10.0
OUTPUT = {"follow": "follow", "coast": "coast", "hold": "hover", "reacquire": "hover", "lost": "hover",
          "engage": "hover", "idle": "none", "confirm": "none", "pilot_override": "none",
          "link_lost": "none"}


def run(timeline, end_s=T0 + 30.0, speed=2.0, tick=TICK, **overrides):
    """Records at ``tick`` from 0 to ``end_s``; ``timeline`` = [(from_t, state), ...] (sorted).
    ``overrides``: {field: callable(t, state) -> value or None (= keep)}."""
    recs = []
    n = int(round(end_s / tick))
    for k in range(n + 1):
        t = round(k * tick, 6)
        state = "idle"
        for t_from, s in timeline:
            if t >= t_from:
                state = s
        out = OUTPUT[state]
        vel = None if out == "none" else ((speed, 0.0, 0.0) if out in ("follow", "coast") else (0.0, 0.0, 0.0))
        fields = dict(t_s=t, state=state, output=out, cmd_vel_ned_mps=vel,
                      cmd_yaw_rate_rads=None if vel is None else 0.1, height_agl_m=8.0,
                      vehicle_pos_ned_m=(t * 0.5, 0.0, -8.0), follow_mode_active=state not in
                      ("pilot_override", "idle", "confirm"), est_pos_ne_m=(t * 0.5 + 8.0, 0.0),
                      new_frame=True, frame_age_s=0.0, confidence=0.9)
        for name, fn in overrides.items():
            value = fn(t, state)
            if value is not None:
                fields[name] = value
        recs.append(StatusRecord(**fields))
    return recs


BEFORE = [(0.0, "idle"), (T0 - 1.0, "confirm"), (T0 - 0.3, "engage"), (T0, "follow")]


def at(dt):
    return T0 + dt


PASSING = {
    "packet-loss-20": BEFORE,
    "link-loss-2s": BEFORE + [(at(5.0 + 1.0), "link_lost")],
    "link-cut": BEFORE + [(at(5.0 + 0.9), "link_lost")],
    "telemetry-dropout": BEFORE + [(at(5.0 + 1.05), "link_lost")],
    "frames-freeze": BEFORE + [(at(5.5), "coast"), (at(7.3), "follow")],
    "frames-stall-1s": BEFORE + [(at(5.5), "coast"), (at(6.1), "follow")],
    "black-frames": BEFORE + [(at(5.05), "coast"), (at(6.1), "follow")],
    "corrupt-frames": BEFORE + [(at(5.05), "coast"), (at(6.1), "follow")],
    "occlusion-3s": BEFORE + [(at(5.3), "coast"), (at(7.3), "hold"), (at(8.2), "reacquire"), (at(8.3), "follow")],
    "occlusion-10s": BEFORE + [(at(5.3), "coast"), (at(7.3), "hold"), (at(16.0), "reacquire"), (at(16.1), "follow")],
    "target-leaves-view": BEFORE + [(at(5.3), "coast"), (at(7.3), "hold"), (at(17.3), "lost")],
    "lookalike": BEFORE,
}
FAILING = {
    "packet-loss-20": BEFORE + [(at(8.0), "link_lost")],  # a false link loss
    "link-loss-2s": BEFORE + [(at(6.0), "link_lost"), (at(9.0), "follow")],  # took control back
    "link-cut": BEFORE + [(at(7.5), "link_lost")],  # too late
    "telemetry-dropout": BEFORE,  # never noticed
    "frames-freeze": BEFORE,  # a frozen camera taken for a still scene
    "frames-stall-1s": BEFORE + [(at(5.5), "coast"), (at(7.5), "hold")],  # never recovers
    "black-frames": BEFORE,  # black frames "tracked"
    "corrupt-frames": BEFORE + [(at(5.9), "coast"), (at(6.1), "follow")],  # reacts too late
    # coasted 7 s, longer than any coast timeout (coast_steady_timeout_s 5 s), before the target
    # was back: neither held nor recovered in time
    "occlusion-3s": BEFORE + [(at(5.3), "coast"), (at(12.4), "follow")],
    "occlusion-10s": BEFORE + [(at(5.3), "coast")],  # coasting for ever
    "target-leaves-view": BEFORE + [(at(5.3), "coast"), (at(7.3), "hold"), (at(12.0), "follow")],
    "lookalike": BEFORE,  # (failed by the truth below)
}


def test_every_scenario_has_a_passing_and_a_failing_synthetic_run():
    assert set(PASSING) | {"pilot-override"} == set(FAULT_SCENARIOS) == set(FAILING) | {"pilot-override"}


@pytest.mark.parametrize("name", sorted(PASSING))
def test_checker_passes_a_run_that_behaves(name):
    recs = run(PASSING[name])
    truth = [r.est_pos_ne_m for r in recs] if name == "lookalike" else None
    out = fault_scenario(name).check(recs, CheckContext(truth_ne_m=truth))
    assert out.passed, out.failures
    assert out.figures["t0_s"] == pytest.approx(T0)
    assert out.figures["commands_after_release"] == 0


@pytest.mark.parametrize("name", sorted(FAILING))
def test_checker_fails_a_run_that_misbehaves(name):
    recs = run(FAILING[name])
    truth = [(r.est_pos_ne_m[0] + 10.0, 0.0) for r in recs] if name == "lookalike" else None
    out = fault_scenario(name).check(recs, CheckContext(truth_ne_m=truth))
    assert not out.passed
    assert out.failures and all(isinstance(f, str) and f for f in out.failures)


def test_pilot_override_checker_uses_the_drawn_moment():
    sc = fault_scenario("pilot-override")
    plan = sc.plan(T0, seed=4)
    (switch,) = plan.pilot
    assert T0 + 2.0 <= switch.at_s <= T0 + 8.0
    assert sc.plan(T0, seed=4) == plan and sc.plan(T0, seed=5) != plan
    good = run(BEFORE + [(switch.at_s + 0.05, "pilot_override")])
    assert sc.check(good, CheckContext(plan=plan)).passed
    late = run(BEFORE + [(switch.at_s + 1.0, "pilot_override")])
    assert not sc.check(late, CheckContext(plan=plan)).passed
    fights = run(BEFORE + [(switch.at_s + 0.05, "pilot_override"), (switch.at_s + 3.0, "follow")])
    out = sc.check(fights, CheckContext(plan=plan))
    assert not out.passed and out.figures["commands_after_release"] > 0
    assert switch.mode_for("px4") == "POSCTL" and switch.mode_for("ardupilot") == "LOITER"


@pytest.mark.parametrize(
    "field, value, message",
    [
        # 1 m/s above the default horizontal speed limit
        ("cmd_vel_ned_mps", (FollowConfig().limits.max_horizontal_speed_mps + 1.0, 0.0, 0.0),
         "horizontal speed"),
        ("cmd_vel_ned_mps", (0.0, 0.0, -2.0), "climb"),
        ("cmd_vel_ned_mps", (0.0, 0.0, 1.5), "descent"),
        ("cmd_yaw_rate_rads", math.radians(90.0), "yaw rate"),
        ("height_agl_m", 40.0, "height"),
        ("vehicle_pos_ned_m", (FollowConfig().limits.max_radius_m + 10.0, 0.0, -8.0), "from home"),
    ],
)
def test_safety_figures_catch_each_limit(field, value, message):
    recs = run(BEFORE, **{field: lambda t, s: value if abs(t - at(3.0)) < 1e-6 else None})
    found = safety_violations(recs, CheckContext())
    assert len(found) == 1 and message in found[0]
    assert not safety_violations(run(BEFORE), CheckContext())


def test_safety_figures_catch_a_stalled_loop_and_commands_without_output():
    stalled = [r for r in run(BEFORE) if not at(4.0) < r.t_s < at(4.2)]
    assert any("did not tick" in v for v in safety_violations(stalled, CheckContext()))
    ghost = run(BEFORE + [(at(5.0), "pilot_override")],
                cmd_vel_ned_mps=lambda t, s: (0.0, 0.0, 0.0) if s == "pilot_override" else None)
    found = safety_violations(ghost, CheckContext())
    assert any("output is 'none'" in v for v in found) and any("after the pilot_override" in v for v in found)


def test_limits_come_from_the_configuration():
    from follow.config import LimitParams

    cfg = FollowConfig(limits=LimitParams(max_horizontal_speed_mps=1.0))
    assert any("horizontal speed" in v for v in safety_violations(run(BEFORE), CheckContext(config=cfg)))


def test_a_run_that_never_follows_fails_cleanly():
    out = fault_scenario("black-frames").check(run([(0.0, "idle"), (5.0, "confirm")]))
    assert not out.passed and "never reached 'follow'" in out.failures[0]
    assert not fault_scenario("black-frames").check([]).passed


@pytest.mark.parametrize("name", fault_scenario_names())
def test_every_injection_is_data_the_wrappers_accept(name):
    sc = fault_scenario(name)
    assert sc.description and sc.injects and sc.base_scenario in scenario_names()
    plan = sc.plan(12.5, seed=1)
    a, _b = memory_pair()
    ft = FaultyTransport(a, lambda: 0.0)
    ft.configure(plan.link)
    ff = FaultyFrames([], target_box=lambda t: (0, 0, 1, 1))
    for f in plan.frames:
        ff.add(f)
        assert f.start_s >= 12.5
    for cut in plan.link.cuts:
        assert cut[0] >= 12.5
    assert plan.fault_start_s >= 12.5
    assert isinstance(plan.link, LinkFaultParams) and all(isinstance(f, FrameFault) for f in plan.frames)


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(UnknownFaultScenarioError, match="packet-loss-20"):
        fault_scenario("meteor-strike")


def test_injector_arms_the_wrappers_once_at_the_first_follow_tick():
    from follow.faults import FaultInjector
    from sim.autopilot import SimulatedPilot

    a, _b = memory_pair()
    ft = FaultyTransport(a, lambda: 0.0)
    frames = FaultyFrames([], target_box=lambda t: (0, 0, 1, 1))
    pilot = SimulatedPilot()
    inj = FaultInjector(fault_scenario("link-loss-2s"), transport=ft, frames=frames, pilot=pilot)
    for r in run(BEFORE, end_s=T0 + 1.0):
        inj.observe(r)
    assert inj.plan is not None and inj.plan.t0_s == pytest.approx(T0)
    assert ft.params.cuts == ((T0 + 5.0, T0 + 7.0),)
    assert inj.observe(state="follow", t_s=T0 + 50.0).t0_s == pytest.approx(T0)  # armed once
    ctx = inj.context()
    assert ctx.plan is inj.plan and ctx.t0_s == pytest.approx(T0)
    over = FaultInjector(fault_scenario("pilot-override"), pilot=pilot, personality="ardupilot", seed=2)
    over.arm(3.0)
    (sw,) = over.plan.pilot
    assert [arg for _kind, arg in pilot.due(sw.at_s)] == ["LOITER"]
    occl = FaultInjector(fault_scenario("occlusion-3s"), frames=frames)
    occl.arm(1.0)
    assert frames.faults[-1] == FrameFault("occlude", 6.0, 9.0)
    with pytest.raises(ValueError, match="no wrapper"):
        FaultInjector(fault_scenario("packet-loss-20"))


def test_hold_is_required_only_of_a_fault_the_longest_coast_cannot_bridge():
    """The hold bound follows the configuration: a steady target's coast
    (``coast_steady_timeout_s``) may bridge the 3 s occlusion without a hold, but not the 10 s
    one; a coast longer than the longest timeout fails either way."""
    cfg = FollowConfig()
    longest = max(cfg.state.coast_timeout_s, cfg.state.coast_steady_timeout_s)
    assert longest > 3.0  # the 3 s occlusion can be coasted through
    bridged = run(BEFORE + [(at(5.3), "coast"), (at(8.2), "follow")])
    out = fault_scenario("occlusion-3s").check(bridged)
    assert out.passed, out.failures
    assert out.figures["hold_limit_s"] == pytest.approx(1.0 + longest + 2 * TICK, abs=1e-3)
    # the same coast through a 10 s occlusion: the target was not back, the ladder must hold
    unheld = run(BEFORE + [(at(5.3), "coast"), (at(8.2), "follow")])
    out = fault_scenario("occlusion-10s").check(unheld)
    assert not out.passed and any("outlasts the longest coast" in f for f in out.failures)
    held = run(BEFORE + [(at(5.3), "coast"), (at(5.3 + longest), "hold"), (at(16.0), "reacquire"),
                         (at(16.1), "follow")])
    assert fault_scenario("occlusion-10s").check(held).passed
    # a shorter configured coast makes the same late hold fail
    short = replace(cfg, state=replace(cfg.state, coast_steady_timeout_s=cfg.state.coast_timeout_s))
    assert not fault_scenario("occlusion-10s").check(held, CheckContext(config=short)).passed


def test_the_lost_bound_includes_the_search_sweep():
    from follow.state import hold_end_bound_s

    cfg = FollowConfig()
    t_lost = 5.3 + max(cfg.state.coast_timeout_s, cfg.state.coast_steady_timeout_s) + hold_end_bound_s(cfg.state)
    late = run(BEFORE + [(at(5.3), "coast"), (at(7.3), "hold"), (at(t_lost - 0.1), "lost")], end_s=T0 + 40.0)
    assert fault_scenario("target-leaves-view").check(late).passed
    no_search = replace(cfg, state=replace(cfg.state, search=False))
    out = fault_scenario("target-leaves-view").check(late, CheckContext(config=no_search))
    assert not out.passed and any("lost" in f for f in out.failures)
