"""The fault scenarios end to end (short versions, what CI runs): the whole follow application
in lock-step against the simulator and its fake autopilot, each fault injected by the real
wrappers (``link.faults.FaultyTransport`` under the app's link, ``sim.faults.FaultyFrames``
on the rendered pictures, the fake autopilot's pilot), armed at the first "follow" tick, and
checked on every tick's record and on the wire (``follow.faults.run_fault_scenario``).

Each scenario runs with one personality here (alternating, PX4 and ArduPilot both covered;
the pilot override and the link cut with both); ``benchmarks/bench_faults.py --app`` runs
the full versions with both."""

from __future__ import annotations

import pytest

from follow.faults import fault_scenario, fault_scenario_names, run_fault_scenario

SMALL = dict(width_px=320, height_px=240, ground_size_m=80.0, ground_m_per_px=0.1)
NAMES = fault_scenario_names()
CASES = [(name, ("px4", "ardupilot")[k % 2]) for k, name in enumerate(NAMES)]
CASES += [("pilot-override", "ardupilot" if dict(CASES)["pilot-override"] == "px4" else "px4"),
          ("link-cut", "ardupilot" if dict(CASES)["link-cut"] == "px4" else "px4")]
#: Known failures of the application (not of the fault layer): scenario -> the criteria that may
#: fail in it, each with the measured reason. Empty today: the occlusion and target-leaves-view
#: failures of issue 9 (the tracker's confidence climbing back on grass near the prediction,
#: taken for the target) are gone since the appearance check (follow.verify) needs the
#: person's colours for a recovery and re-detects the person by colour after an occlusion.
#: Everything else (safety on every tick, the wire, the other criteria) must pass anyway; a run
#: that meets all criteria passes outright.
KNOWN: dict[str, set[str]] = {}


@pytest.mark.slow
@pytest.mark.parametrize("name, personality", CASES)
def test_fault_scenario_short_version_passes_its_criteria(name, personality):
    run = run_fault_scenario(name, personality, short=True, **SMALL)
    out = run.outcome
    assert run.error is None, run.error
    failed = {k for k, ok in out.criteria.items() if not ok}
    if failed and failed <= KNOWN.get(name, set()):
        pytest.xfail(f"known application weakness: {out.failures}")
    assert out.passed, (out.failures, out.figures)
    f = out.figures
    # the safety figures were measured on every tick, and the wire agrees with the records
    assert f["commands_after_release"] == 0
    assert f["setpoints_sent_after_release"] == 0 and f["setpoints_received_after_release"] == 0
    assert f["longest_setpoint_gap_s"] is not None and f["longest_setpoint_gap_s"] <= 0.1
    assert set(out.criteria) >= {"safety", "wire"} and all(out.criteria.values())
    sc = fault_scenario(name)
    assert len(out.criteria) == 2 + len(sc.checks)


@pytest.mark.slow
def test_a_fault_run_fails_when_the_application_misbehaves():
    """The same runner with a limit the application's own commands exceed (a 0.5 m/s speed
    limit in the checker's configuration, 8 m/s in the app's) fails on the safety figures —
    the end-to-end check is not vacuous."""
    from follow.config import FollowConfig, LimitParams
    from follow.faults import FaultLockstepSim, fault_scenario
    from follow.lockstep import SimOptions

    sc = fault_scenario("black-frames").short()
    opts = SimOptions(scenario="walk", duration_s=6.0, **SMALL)
    sim = FaultLockstepSim(sc, opts, FollowConfig())
    try:
        result = sim.run()
    finally:
        sim.close()
    strict = FollowConfig(limits=LimitParams(max_horizontal_speed_mps=0.5))
    out = sc.check(result.records, sim.injector.context(config=strict))
    assert not out.passed and not out.criteria["safety"]
    assert any("horizontal speed" in m for m in out.failures)
    assert sc.check(result.records, sim.injector.context(config=FollowConfig())).passed


@pytest.mark.slow
def test_follow_sim_fault_prints_its_criteria_and_exits_1_when_one_fails(tmp_path, capsys):
    """``follow sim --fault``: a run folder and summary like any ``follow sim``, the criteria
    with their outcome at the end, exit 0 when all pass — and 1 when one fails (here: a
    configuration that counts any confidence as tracked, so black frames are "tracked" and
    the application never coasts)."""
    import json

    from follow import cli
    from follow.status import read_status

    base = ["sim", "--fault", "black-frames", "--short", "--size", "320x240", "--no-video",
            "--no-progress"]
    assert cli.main([*base, "--out", str(tmp_path / "ok")]) == 0
    out = capsys.readouterr().out
    assert "PASS  coast:" in out and "PASS  safety:" in out and out.rstrip().endswith("PASS")
    summary = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert summary["metrics"]["fault"]["passed"] is True
    assert summary["metrics"]["fault"]["criteria"] == {"safety": True, "coast": True, "recovery": True,
                                                       "wire": True}
    assert read_status(tmp_path / "ok" / "status.jsonl").records
    bad = tmp_path / "blind.toml"
    bad.write_text("[state]\nconfidence_threshold = 0.0\n")
    assert cli.main([*base, "--config", str(bad), "--out", str(tmp_path / "blind")]) == 1
    out = capsys.readouterr().out
    assert "FAIL  coast:" in out and out.rstrip().endswith("FAIL")
