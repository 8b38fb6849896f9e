"""Scenario registry and validity; synthetic OTB sequences from the chase camera."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from sim.camera import PinholeCamera
from sim.people import JOG_MPS, RUN_MPS, WALK_MPS, Person, Stop, WalkPath
from sim.render import RenderParams
from sim.scenarios import (
    SCENARIOS,
    TARGET_APPEARANCE,
    Scenario,
    StartPose,
    UnknownScenarioError,
    make_scenario,
    scenario_names,
)
from sim.sequence import SequenceWriteError, iter_frames, write_otb_sequence
from sim.world import GroundParams, Wall, World, make_ground
from tracker.eval.otb import load_otb

SMALL = GroundParams(size_m=40.0, m_per_px=0.25)  # fast to build; looks do not matter here
CAM = PinholeCamera.from_fov_deg(160, 120, 80.0)
REQUIRED = ("walk", "run", "zigzag", "stop-and-go", "occlusion", "crossing", "lighting", "long")


def test_registry_lists_the_required_scenarios_with_one_line_descriptions():
    assert set(REQUIRED) <= set(scenario_names())
    for name, spec in SCENARIOS.items():
        assert spec.description and "\n" not in spec.description, name


def test_unknown_scenario_names_the_known_ones():
    with pytest.raises(UnknownScenarioError, match="unknown scenario 'nope'.*walk.*crossing"):
        make_scenario("nope")
    with pytest.raises(ValueError, match="seed"):
        make_scenario("walk", seed=-1)


@pytest.mark.parametrize("name", REQUIRED)
def test_every_scenario_is_valid_for_its_whole_length(name):
    sc = make_scenario(name, ground=SMALL)
    assert sc.name == name and sc.duration_s >= (240.0 if name == "long" else 30.0)
    target = sc.world.target
    ts = np.arange(0.0, sc.duration_s + 1e-9, 0.1)
    max_leg = max(v for *_, v in target.path.leg_speeds)
    for person in sc.world.people:
        pos = np.array([person.state_at(t).position_ned_m for t in ts])
        speed = np.array([person.state_at(t).speed_mps for t in ts])
        assert np.all(pos[:, 2] == 0.0), "people stay on the ground"
        assert np.all(np.isfinite(pos))
        assert speed.max() <= max(v for *_, v in person.path.leg_speeds) + 1e-9
        step = np.hypot(*np.diff(pos[:, :2], axis=0).T) / 0.1
        assert step.max() <= RUN_MPS + 0.1
    assert target.path.duration_s <= sc.duration_s + 1e-9 or name == "long"
    assert max_leg in (WALK_MPS, JOG_MPS, RUN_MPS)
    # the start pose is behind the target, 8 m back and 6 m up, looking down at it
    st = target.state_at(0.0)
    start = np.array(sc.start.position_ned_m)
    back = st.position_ned_m[:2] - start[:2]
    assert np.hypot(*back) == pytest.approx(8.0) and -start[2] == pytest.approx(6.0)
    heading = np.array([math.cos(st.heading_rad), math.sin(st.heading_rad)])
    assert back @ heading == pytest.approx(8.0)
    assert sc.start.gimbal_pitch_rad < 0
    # the chase camera renders the whole length (one frame every 2 s) and sees the target
    frames = list(iter_frames(sc, CAM, fps=0.5, duration_s=sc.duration_s))
    assert len(frames) == int(math.floor(sc.duration_s * 0.5 + 1e-9))
    assert all(fr.image.shape == (120, 160, 3) for fr in frames)
    in_view = np.mean([fr.truth.target.box is not None for fr in frames])
    assert in_view > 0.9


def test_scenario_speeds_are_the_ones_named():
    run = make_scenario("run", ground=SMALL).world.target
    speeds = [run.state_at(t).speed_mps for t in np.arange(0, run.path.duration_s, 0.1)]
    assert max(speeds) == pytest.approx(RUN_MPS, rel=1e-3)
    walk = make_scenario("walk", ground=SMALL).world.target
    assert max(walk.state_at(t).speed_mps for t in np.arange(0, 40, 0.1)) == pytest.approx(WALK_MPS)
    sg = make_scenario("stop-and-go", ground=SMALL).world.target
    still = sum(sg.state_at(t).speed_mps == 0.0 for t in np.arange(1, sg.path.duration_s - 1, 0.1))
    assert still * 0.1 > 16.0  # eight stops of 2–5 s


def test_crossing_has_lookalikes_that_come_close_to_the_target():
    sc = make_scenario("crossing", ground=SMALL)
    target = sc.world.target
    lookalikes = [p for p in sc.world.people if p.person_id != sc.world.target_id
                  and np.abs(np.subtract(p.appearance.shirt_bgr, TARGET_APPEARANCE.shirt_bgr)).max()
                  < 20]
    assert len(lookalikes) >= 2
    for p in lookalikes:
        gap = min(np.hypot(*(p.state_at(t).position_ned_m - target.state_at(t).position_ned_m)[:2])
                  for t in np.arange(0, sc.duration_s, 0.1))
        assert gap < 2.5, p.name


def test_crossing_lookalikes_pass_in_front_of_the_target_in_the_image_and_walk_away():
    """Seen from the chase camera, look-alikes overlap the target's box at separate moments,
    drawn in front of it (its visible fraction drops), and end far from it."""
    sc = make_scenario("crossing", ground=SMALL)
    frames = list(iter_frames(sc, CAM, fps=5.0, duration_s=45.0))

    def overlap(a, b):
        w = min(a.x + a.w, b.x + b.w) - max(a.x, b.x)
        h = min(a.y + a.h, b.y + b.h) - max(a.y, b.y)
        return max(w, 0.0) * max(h, 0.0) / (a.w * a.h)

    meetings = {}  # look-alike id → times it covers ≥ 20 % of the target's box
    hidden = []
    for fr in frames:
        t = fr.truth.target
        for d in fr.truth.distractors:
            if t.box is not None and d.box is not None and overlap(t.box, d.box) >= 0.2:
                meetings.setdefault(d.person_id, []).append(fr.truth.t_s)
        hidden.append(t.visible_fraction)
    assert len(meetings) >= 3, meetings  # three different people cross the target in the image
    starts = sorted(ts[0] for ts in meetings.values())
    assert np.all(np.diff(starts) > 4.0), starts  # at separate moments
    assert min(hidden) < 0.6  # partly hidden by someone in front
    assert np.mean(np.array(hidden) < 0.5) < 0.1  # but not a disappearance act
    target = sc.world.target
    for person in sc.world.people[1:]:  # everyone walks on and away in the end
        gap = person.state_at(sc.duration_s).position_ned_m - target.state_at(sc.duration_s).position_ned_m
        assert np.hypot(*gap[:2]) > 5.0, person.name


def test_same_seed_same_world_and_another_seed_differs():
    a, b = make_scenario("zigzag", seed=3, ground=SMALL), make_scenario("zigzag", seed=3,
                                                                        ground=SMALL)
    c = make_scenario("zigzag", seed=4, ground=SMALL)
    pa = a.world.target.state_at(20.0).position_ned_m
    np.testing.assert_array_equal(pa, b.world.target.state_at(20.0).position_ned_m)
    assert not np.allclose(pa, c.world.target.state_at(20.0).position_ned_m)
    np.testing.assert_array_equal(a.world.ground.levels[0], b.world.ground.levels[0])


def test_same_scenario_and_seed_give_identical_frames():
    def digests():
        sc = make_scenario("crossing", seed=2, ground=SMALL)
        return [hashlib.sha256(fr.image.tobytes()).hexdigest()
                for fr in iter_frames(sc, CAM, fps=5.0, duration_s=3.0)]
    first, second = digests(), digests()
    assert first == second and len(set(first)) == len(first) == 15


def test_chase_camera_keeps_the_walking_target_in_view():
    sc = make_scenario("walk", ground=SMALL)
    frames = list(iter_frames(sc, CAM, fps=2.0, duration_s=sc.duration_s))
    in_view = [fr.truth.target.box is not None for fr in frames]
    assert np.mean(in_view) > 0.98
    dist = [np.linalg.norm(fr.truth.rel_position_ned_m) for fr in frames[4:]]
    assert 7.0 < np.median(dist) < 13.0


@pytest.mark.slow
def test_occlusion_scenario_hides_the_target_for_a_while_and_walk_does_not():
    def visible(name):
        sc = make_scenario(name, ground=SMALL)
        return np.array([fr.truth.target.visible_fraction
                         for fr in iter_frames(sc, CAM, fps=4.0, duration_s=sc.duration_s)])
    occ, walk = visible("occlusion"), visible("walk")
    assert np.mean(occ < 0.5) > 0.05 and np.mean(occ == 0.0) > 0.02
    assert np.mean(walk < 0.5) < 0.01


def _hidden_scenario() -> Scenario:
    """A target standing behind a 12-m wall, seen from behind the wall."""
    path = WalkPath((0.0, 0.0), [Stop(10.0)])
    world = World(make_ground(1, SMALL), (Person(1, TARGET_APPEARANCE, path),), 1,
                  (Wall((-1.0, -10.0), (-1.0, 10.0), height_m=12.0),))
    return Scenario("hidden", "hidden", 1, 10.0, world, StartPose((-8.0, 0.0, -6.0), 0.0, -0.55))


def test_otb_sequence_round_trips_through_the_loader(tmp_path):
    sc = make_scenario("walk", ground=SMALL)
    seq = write_otb_sequence(sc, tmp_path, camera=CAM, fps=5.0, duration_s=2.0,
                             render_params=RenderParams(noise_seed=1))
    loaded = load_otb(seq)
    assert len(loaded) == 10 and loaded.frames[0].name == "00001.jpg"
    truth = [fr.truth.target.box for fr in iter_frames(sc, CAM, fps=5.0, duration_s=2.0)]
    np.testing.assert_allclose(loaded.gt, np.array(truth, dtype=float), atol=0.006)
    lines = (seq / "sim_truth.csv").read_text().splitlines()
    assert lines[0].startswith("frame,t_s,visible_fraction") and len(lines) == 11
    with pytest.raises(SequenceWriteError, match="already holds files"):
        write_otb_sequence(sc, tmp_path, camera=CAM, fps=5.0, duration_s=1.0)


def test_fully_hidden_target_writes_nan_rows(tmp_path):
    seq = write_otb_sequence(_hidden_scenario(), tmp_path, camera=CAM, fps=2.0, duration_s=2.0)
    rows = (seq / "groundtruth_rect.txt").read_text().splitlines()
    assert rows == ["NaN,NaN,NaN,NaN"] * 4
    assert np.all(np.isnan(load_otb(seq).gt))


def test_sequence_script_writes_sequences_and_rejects_bad_names(tmp_path, capsys):
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "make_sim_sequences.py"
    spec = importlib.util.spec_from_file_location("make_sim_sequences", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(tmp_path), "--scenarios", "nope"]) == 2
    assert "known scenarios" in capsys.readouterr().err
    assert mod.main([str(tmp_path), "--scenarios", "walk", "--size", "10x10"]) == 2
    assert "width_px" in capsys.readouterr().err
    out = tmp_path / "seqs"
    assert mod.main([str(out), "--scenarios", "zigzag", "--duration-s", "0.4", "--fps", "5",
                     "--size", "160x120"]) == 0
    assert len(load_otb(out / "sim-zigzag")) == 2
