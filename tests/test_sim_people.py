"""People's motion as a pure function of time, and the articulated figure (sim.people)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.people import (
    JOG_MPS,
    RUN_MPS,
    WALK_MPS,
    Appearance,
    Leg,
    MotionState,
    PathError,
    Stop,
    WalkPath,
    figure_parts,
    random_walk,
    stride_m,
)


def _samples(path: WalkPath, dt=0.05):
    ts = np.arange(0.0, path.duration_s + 1.0, dt)
    return ts, [path.state_at(float(t)) for t in ts]


def test_legs_reach_their_speed_and_never_exceed_it():
    path = WalkPath((0, 0), [Leg((30, 0), WALK_MPS), Leg((30, 60), JOG_MPS),
                             Leg((30, 160), RUN_MPS)])
    ts, states = _samples(path)
    v = np.array([s.speed_mps for s in states])
    east = np.array([s.position_ned_m[1] for s in states])
    north = np.array([s.position_ned_m[0] for s in states])
    assert v.max() <= RUN_MPS + 1e-9
    assert np.max(v[(north < 25) & (east < 1)]) == pytest.approx(WALK_MPS, rel=1e-3)
    assert np.max(v[(east > 10) & (east < 50)]) == pytest.approx(JOG_MPS, rel=1e-3)
    assert np.max(v[east > 70]) == pytest.approx(RUN_MPS, rel=1e-3)
    # speed changes stay physical: ≤ 2 m/s² over 0.2 s windows, plus the planner's final
    # 0.02-s step onto a stop point (≤ 0.2 m/s)
    v4 = v[::4]
    assert np.max(np.abs(np.diff(v4))) / 0.2 <= 2.0 + 0.2 / 0.2 + 1e-6


def test_a_slower_leg_is_reached_by_slowing_down_at_the_same_rate():
    # a runner who walks the next leg slows down to walking pace before it starts (≤ 2 m/s²,
    # as when speeding up), not from 5 to 1.4 m/s between two frames
    path = WalkPath((0, 0), [Leg((60, 0), RUN_MPS), Leg((120, 0), WALK_MPS),
                             Leg((150, 0), JOG_MPS), Leg((180, 0), WALK_MPS)])
    ts, states = _samples(path, 0.02)
    v = np.array([s.speed_mps for s in states])
    north = np.array([s.position_ned_m[0] for s in states])
    assert np.max(np.abs(np.diff(v[::10]))) / 0.2 <= 2.0 + 0.2 / 0.2 + 1e-6  # as above
    assert np.max(v[(north > 60.0 + 1e-3) & (north < 120)]) <= WALK_MPS + 0.02  # one step
    assert np.max(v[(north > 61) & (north < 120)]) == pytest.approx(WALK_MPS, abs=1e-3)
    assert np.max(v[(north > 45) & (north < 50)]) == pytest.approx(RUN_MPS, rel=1e-3)  # ran first
    assert np.max(v[(north > 149) & (north < 150)]) < JOG_MPS - 0.5  # slowing before the walk


def test_measured_displacement_matches_the_reported_speed():
    path = WalkPath((0, 0), [Leg((20, 0), WALK_MPS), Leg((20, 40), RUN_MPS)])
    for t in (5.0, 9.0, 14.0):
        a, b = path.state_at(t - 0.05), path.state_at(t + 0.05)
        speed = np.hypot(*(b.position_ned_m - a.position_ned_m)[:2]) / 0.1
        assert speed == pytest.approx(path.state_at(t).speed_mps, rel=0.05)


def test_a_stop_holds_position_with_zero_speed_for_its_duration():
    path = WalkPath((0, 0), [Leg((10, 0), WALK_MPS), Stop(3.0), Leg((10, 10), WALK_MPS)])
    ts, states = _samples(path, 0.02)
    still = [s for s in states if s.speed_mps == 0.0 and 0 < s.distance_m < path.length_m]
    dur = len(still) * 0.02
    assert dur == pytest.approx(3.0, abs=0.1)
    assert all(np.allclose(s.position_ned_m, [10, 0, 0], atol=1e-6) for s in still)
    # heading is kept while standing
    assert all(abs(s.heading_rad) < 1e-9 for s in still)


def test_sharp_turns_slow_the_person_down():
    path = WalkPath((0, 0), [Leg((10, 0), JOG_MPS), Leg((10, 10), JOG_MPS)])  # 90° turn
    ts, states = _samples(path, 0.02)
    turning = [s.speed_mps for s in states
               if math.radians(3) < s.heading_rad < math.radians(87) and s.position_ned_m[0] > 5.0]
    assert turning, "the corner is rounded: the heading passes through the angles between"
    # the cap (60 %) holds along the arc within one planner step (0.02 s at ≤ 2 m/s²)
    assert max(turning) <= 0.6 * JOG_MPS + 0.06
    assert min(turning) >= 0.6 * JOG_MPS - 0.06


def test_corners_are_rounded_so_the_velocity_never_jumps():
    """Given a seeded random walk of walking, jogging and running legs (turns up to 100°,
    stops), when it is sampled every planner step, then the velocity changes at no more than
    the person's limits: 2 m/s² along the path and 4 m/s² across it (a corner is an arc, not a
    jump of direction); a reversal slows the person almost to a stop."""
    path = random_walk(7, duration_s=120.0, speeds_mps=(WALK_MPS, JOG_MPS, RUN_MPS))
    dt = 0.02
    ts, states = _samples(path, dt)
    vel = np.array([s.velocity_ned_mps[:2] for s in states])
    speed = np.array([s.speed_mps for s in states])
    dv = np.diff(vel, axis=0) / dt
    u = vel[:-1] / np.maximum(speed[:-1], 1e-9)[:, None]
    along = np.einsum("ij,ij->i", dv, u)
    across = dv[:, 0] * u[:, 1] - dv[:, 1] * u[:, 0]
    moving = speed[:-1] > 0.2
    # along: the planner's 2 m/s², but for its first step from standing (to 0.05 m/s in one
    # 0.02 s step: 2.5 m/s²) and its square-root braking's steps (≤ 2.1)
    assert np.abs(along[moving]).max() <= 2.6
    assert np.abs(across[moving]).max() <= 4.0 * 1.02  # (a jump of direction: > 100 m/s²)
    assert speed.max() > 0.9 * RUN_MPS  # it ran
    heading = np.unwrap([s.heading_rad for s in states])
    assert np.abs(np.diff(heading)[moving]).max() < math.radians(10.0)
    back = WalkPath((0, 0), [Leg((10, 0), RUN_MPS), Leg((0, 0.2), RUN_MPS)])  # a near-reversal
    _, states = _samples(back, dt)
    assert min(s.speed_mps for s in states if 0.5 < s.distance_m < back.length_m - 0.5) < 0.5


def test_state_is_a_pure_function_of_time():
    path = random_walk(4, duration_s=40.0)
    ts = np.random.default_rng(0).uniform(0, 40, 30)
    first = [path.state_at(float(t)).position_ned_m for t in ts]
    again = [path.state_at(float(t)).position_ned_m for t in ts[::-1]][::-1]
    np.testing.assert_array_equal(first, again)


def test_people_stay_on_the_ground_and_move_continuously_with_heading_along_velocity():
    path = random_walk(11, duration_s=60.0)
    ts, states = _samples(path)
    pos = np.array([s.position_ned_m for s in states])
    assert np.all(pos[:, 2] == 0.0)
    steps = np.hypot(*np.diff(pos[:, :2], axis=0).T)
    assert steps.max() <= 0.05 * max(s.speed_mps for s in states) + 1e-6 + 0.05 * 0.1
    for s in states:
        if s.speed_mps > 0.2:
            direction = s.velocity_ned_mps[:2] / s.speed_mps
            heading = np.array([math.cos(s.heading_rad), math.sin(s.heading_rad)])
            assert direction @ heading > 0.0


def test_gait_phase_advances_one_stride_per_stride_length_and_stops_when_standing():
    path = WalkPath((0, 0), [Leg((30, 0), WALK_MPS), Stop(2.0)])
    a, b = path.state_at(8.0), path.state_at(12.0)  # cruising
    strides = (b.distance_m - a.distance_m) / float(stride_m(WALK_MPS))
    assert b.gait_phase - a.gait_phase == pytest.approx(strides, rel=1e-3)
    end = path.duration_s
    assert path.state_at(end - 0.5).gait_phase == path.state_at(end).gait_phase


def test_random_walks_are_seeded_and_stay_near_their_area():
    a, b, c = random_walk(3, duration_s=120.0), random_walk(3, duration_s=120.0), random_walk(
        4, duration_s=120.0)
    assert a.duration_s >= 120.0
    ts = np.arange(0, 120, 1.0)
    pa = np.array([a.state_at(t).position_ned_m for t in ts])
    pb = np.array([b.state_at(t).position_ned_m for t in ts])
    pc = np.array([c.state_at(t).position_ned_m for t in ts])
    np.testing.assert_array_equal(pa, pb)
    assert not np.allclose(pa, pc)
    assert np.hypot(pa[:, 0], pa[:, 1]).max() <= 40.0 + 15.0  # area radius + one leg


def test_figure_stands_on_the_ground_at_full_height_and_swings_its_legs_when_walking():
    standing = MotionState(np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0, 0.0)
    limbs, widths, _, torso, head_c, head_r = figure_parts(standing, 1.75)
    top = -(head_c[2] - head_r)
    assert top == pytest.approx(1.75, abs=0.06)
    # feet (segments 9 cm thick) on the ground: their centre line 0..5 cm up
    assert 0.0 <= -limbs[:2, :, 2].max() <= 0.05
    walking = MotionState(np.zeros(3), np.array([1.4, 0, 0]), 0.0, 1.4, 0.25, 10.0)
    limbs_w = figure_parts(walking, 1.75)[0]
    knee_l, knee_r = limbs_w[4, 1], limbs_w[5, 1]  # thigh ends
    assert knee_l[0] - knee_r[0] > 0.2  # one knee forward, the other back


def test_bad_paths_and_appearances_raise_path_errors():
    with pytest.raises(PathError, match="at least one"):
        WalkPath((0, 0), [])
    with pytest.raises(PathError, match="speed"):
        WalkPath((0, 0), [Leg((5, 0), -1.0)])
    with pytest.raises(PathError, match="finite"):
        WalkPath((0, 0), [Leg((float("nan"), 0), 1.0)])
    with pytest.raises(PathError, match="Leg or Stop"):
        WalkPath((0, 0), [(5, 0)])
    with pytest.raises(PathError, match="height"):
        Appearance(height_m=3.0)
