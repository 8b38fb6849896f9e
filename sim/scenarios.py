"""Named, seeded scenarios: a world, a duration and where the drone should start.

``SCENARIOS`` maps each name to a one-line description and a builder; :func:`make_scenario`
builds one (the same name and seed always give the same world and motion)::

    from sim.scenarios import SCENARIOS, make_scenario
    for name, spec in SCENARIOS.items():
        print(name, "-", spec.description)
    sc = make_scenario("occlusion", seed=3)

Every scenario's target starts at the origin heading north (yaw 0) unless stated; the start
pose puts the vehicle ``follow_distance_m`` behind the target, ``follow_height_m`` up, with the
gimbal pitched down at the target's torso.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from sim.people import (
    JOG_MPS,
    RUN_MPS,
    WALK_MPS,
    Appearance,
    Leg,
    Person,
    Stop,
    WalkPath,
    random_walk,
)
from sim.world import (
    CloudShadows,
    GroundParams,
    Lighting,
    Post,
    Tree,
    Wall,
    World,
    make_ground,
)

__all__ = [
    "SCENARIOS",
    "Scenario",
    "ScenarioSpec",
    "StartPose",
    "UnknownScenarioError",
    "make_scenario",
    "scenario_names",
    "TARGET_APPEARANCE",
]


class UnknownScenarioError(ValueError):
    """The scenario name is not in the registry; the message lists the known names."""


#: What the target wears in every scenario: red top, dark blue jeans.
TARGET_APPEARANCE = Appearance(
    shirt_bgr=(40, 40, 190), trousers_bgr=(95, 55, 35), skin_bgr=(120, 150, 200),
    hair_bgr=(30, 35, 45), shoes_bgr=(235, 235, 235), height_m=1.75,
)
# "dressed like the target": the same colours within a few digital numbers, another build
_LOOKALIKE = Appearance(
    shirt_bgr=(45, 42, 182), trousers_bgr=(100, 60, 40), skin_bgr=(110, 140, 190),
    hair_bgr=(25, 30, 40), shoes_bgr=(220, 220, 225), height_m=1.72,
)
_OTHERS = (
    Appearance((170, 120, 40), (60, 60, 60), (100, 130, 180), (40, 50, 70), (40, 40, 40), 1.80),
    Appearance((60, 170, 220), (40, 40, 40), (140, 170, 215), (50, 80, 120), (90, 90, 90), 1.65),
    Appearance((230, 230, 230), (130, 130, 120), (90, 110, 150), (20, 20, 20), (30, 30, 30), 1.85),
    Appearance((80, 140, 60), (150, 120, 90), (120, 150, 200), (60, 60, 60), (50, 50, 50), 1.70,
               backpack_bgr=(40, 40, 40)),
)


@dataclass(frozen=True)
class StartPose:
    """Suggested vehicle start: NED position (m), yaw (rad), gimbal pitch (rad, < 0 down)."""

    position_ned_m: tuple[float, float, float]
    yaw_rad: float
    gimbal_pitch_rad: float


@dataclass(frozen=True)
class Scenario:
    """A built scenario.

    Attributes
    ----------
    name, description : str
    seed : int
    duration_s : float
        How long the scenario lasts (the target's path ends no earlier).
    world : World
    start : StartPose
    follow_distance_m, follow_height_m : float
        The follow geometry the start pose assumes (horizontal distance behind, height).
    """

    name: str
    description: str
    seed: int
    duration_s: float
    world: World
    start: StartPose
    follow_distance_m: float = 8.0
    follow_height_m: float = 6.0


@dataclass(frozen=True)
class ScenarioSpec:
    """A registry entry: one-line description, builder ``build(seed, ground_params)``, seed."""

    description: str
    build: Callable[[int, GroundParams], Scenario]
    default_seed: int = 1


def _start_behind(path: WalkPath, distance_m=8.0, height_m=6.0, aim_height_m=1.0) -> StartPose:
    st = path.state_at(0.0)
    h = st.heading_rad
    p = st.position_ned_m
    pos = (float(p[0] - distance_m * math.cos(h)), float(p[1] - distance_m * math.sin(h)),
           -float(height_m))
    pitch = -math.atan2(height_m - aim_height_m, distance_m)
    return StartPose(pos, float(h), pitch)


def _trees_around(rng: np.random.Generator, n: int, radius_m: float, keep_clear) -> list[Tree]:
    """Trees scattered in a disc around the middle of ``keep_clear`` (the target's path), none
    within 3 m of its points."""
    trees = []
    clear = np.asarray(keep_clear, dtype=np.float64).reshape(-1, 2)
    centre = 0.5 * (clear.min(axis=0) + clear.max(axis=0)) if len(clear) else np.zeros(2)
    while len(trees) < n:
        d = rng.uniform(-radius_m, radius_m, 2)
        if np.hypot(*d) > radius_m:
            continue
        p = centre + d
        if len(clear) and np.min(np.hypot(*(clear - p).T)) < 3.0:
            continue
        trees.append(_tree(rng, p))
    return trees


def _tree(rng, p) -> Tree:
    g = int(rng.integers(80, 125))
    return Tree((float(p[0]), float(p[1])), trunk_radius_m=float(rng.uniform(0.12, 0.25)),
                trunk_height_m=float(rng.uniform(1.8, 2.8)),
                crown_radius_m=float(rng.uniform(1.4, 2.4)),
                crown_bgr=(int(rng.integers(30, 55)), g, int(rng.integers(30, 60))),
                seed=int(rng.integers(0, 2**31)))


def _polyline_points(path: WalkPath, step_s: float = 1.0) -> np.ndarray:
    """Where the path's person is every ``step_s`` seconds, (k, 2) north/east metres."""
    pts = [path.state_at(t).position_ned_m[:2] for t in np.arange(0, path.duration_s, step_s)]
    return np.array(pts).reshape(-1, 2)


def _time_at_north(path: WalkPath, north_m: float) -> float:
    """First time (0.1 s resolution) at which the path reaches ``north_m``."""
    for t in np.arange(0.0, path.duration_s, 0.1):
        if path.state_at(float(t)).position_ned_m[0] >= north_m:
            return float(t)
    return path.duration_s


def _world(seed, ground_params, people, occluders=(), lighting=None) -> World:
    """The world, its ground texture centred on the middle of the target's path."""
    target = next(p for p in people if p.person_id == 1)
    pts = _polyline_points(target.path)
    centre = (0.5 * (pts.min(axis=0) + pts.max(axis=0))).tolist() if len(pts) else [0.0, 0.0]
    ground = make_ground(seed, ground_params, (float(centre[0]), float(centre[1])))
    return World(ground, tuple(people), 1, tuple(occluders), lighting or Lighting())


def _finish(name, seed, world, duration_s) -> Scenario:
    target = world.target
    return Scenario(name, SCENARIOS[name].description, seed, float(duration_s), world,
                    _start_behind(target.path))


# -- builders -------------------------------------------------------------------------------------
def _walk(seed: int, gp: GroundParams) -> Scenario:
    rng = np.random.default_rng([seed, 1])
    pts = [(0.0, 0.0)]
    heading = 0.0
    for _ in range(8):
        heading += rng.uniform(-0.5, 0.5)
        d = rng.uniform(8, 14)
        pts.append((pts[-1][0] + d * math.cos(heading), pts[-1][1] + d * math.sin(heading)))
    path = WalkPath(pts[0], [Leg(p, WALK_MPS) for p in pts[1:]])
    others = [Person(2 + i, _OTHERS[i], random_walk(seed * 10 + i, start_ne_m=tuple(
        rng.uniform(-25, 25, 2)), duration_s=path.duration_s, area_radius_m=30.0))
        for i in range(2)]
    trees = _trees_around(rng, 14, 45.0, _polyline_points(path))
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), *others], trees)
    return _finish("walk", seed, world, path.duration_s)


def _run(seed: int, gp: GroundParams) -> Scenario:
    rng = np.random.default_rng([seed, 2])
    segs, p, heading = [], (0.0, 0.0), 0.0
    speeds = [JOG_MPS, RUN_MPS, RUN_MPS, JOG_MPS, RUN_MPS, RUN_MPS, JOG_MPS, RUN_MPS]
    for v in speeds:  # a loop (≈ 35 m radius) that stays on the textured ground
        heading += rng.uniform(0.5, 0.9)
        d = rng.uniform(18, 30)
        p = (p[0] + d * math.cos(heading), p[1] + d * math.sin(heading))
        segs.append(Leg(p, v))
    path = WalkPath((0.0, 0.0), segs)
    pts = _polyline_points(path)
    trees = _trees_around(rng, 20, 70.0, pts)
    other = Person(2, _OTHERS[0], random_walk(seed * 10 + 1, start_ne_m=tuple(pts[len(pts) // 2]
                                                                           + 6.0),
                                              duration_s=path.duration_s, area_radius_m=15.0))
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), other], trees)
    return _finish("run", seed, world, path.duration_s)


def _zigzag(seed: int, gp: GroundParams) -> Scenario:
    rng = np.random.default_rng([seed, 3])
    segs, p, heading = [], (0.0, 0.0), 0.0
    for i in range(12):
        d = rng.uniform(5, 9)
        p = (p[0] + d * math.cos(heading), p[1] + d * math.sin(heading))
        segs.append(Leg(p, WALK_MPS if i % 3 else JOG_MPS))
        heading += (1 if i % 2 == 0 else -1) * rng.uniform(math.radians(70), math.radians(120))
    path = WalkPath((0.0, 0.0), segs)
    trees = _trees_around(rng, 12, 40.0, _polyline_points(path))
    other = Person(2, _OTHERS[1], random_walk(seed * 10 + 2, start_ne_m=(10.0, -10.0),
                                              duration_s=path.duration_s, area_radius_m=20.0))
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), other], trees)
    return _finish("zigzag", seed, world, path.duration_s)


def _stop_and_go(seed: int, gp: GroundParams) -> Scenario:
    rng = np.random.default_rng([seed, 4])
    segs, p, heading = [], (0.0, 0.0), 0.0
    for i in range(8):
        heading += rng.uniform(-0.7, 0.7)
        d = rng.uniform(8, 16)
        p = (p[0] + d * math.cos(heading), p[1] + d * math.sin(heading))
        segs.append(Leg(p, (WALK_MPS, JOG_MPS, RUN_MPS, WALK_MPS)[i % 4]))
        segs.append(Stop(float(rng.uniform(2.0, 5.0))))
    path = WalkPath((0.0, 0.0), segs)
    trees = _trees_around(rng, 14, 50.0, _polyline_points(path))
    others = [Person(2, _OTHERS[2], random_walk(seed * 10 + 3, start_ne_m=(15.0, 8.0),
                                                duration_s=path.duration_s, area_radius_m=25.0))]
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), *others], trees)
    return _finish("stop-and-go", seed, world, path.duration_s)


def _occlusion(seed: int, gp: GroundParams) -> Scenario:
    """North along an avenue of trees (crowns over the path), east behind a wall, past posts."""
    rng = np.random.default_rng([seed, 5])
    path = WalkPath((0.0, 0.0), [Leg((40.0, 0.0), WALK_MPS), Leg((40.0, 30.0), WALK_MPS),
                                 Leg((60.0, 36.0), WALK_MPS)])
    occ: list = []
    # avenue: trees 2–3 m either side, every ~9 m, crowns (tops ≤ 5.3 m) reaching over the path
    for k, n in enumerate(np.arange(7.0, 36.0, 9.0)):
        side = 1.0 if k % 2 == 0 else -1.0
        t = _tree(rng, (n, side * float(rng.uniform(1.2, 1.8))))
        occ.append(replace(t, crown_radius_m=float(rng.uniform(1.8, 2.1)),
                           trunk_height_m=float(rng.uniform(1.5, 1.8))))
    # a wall on the inside of the right turn: the lagging camera sees the target behind it
    occ.append(Wall((39.2, 1.5), (39.2, 13.0), height_m=2.6, thickness_m=0.3))
    # then two trees close beside the eastward leg and a row of posts
    for e in (19.0, 26.0):
        t = _tree(rng, (40.0 - 2.2 * (1 if e < 20 else -1), e))
        occ.append(replace(t, crown_radius_m=2.0, trunk_height_m=1.6))
    for e in (14.5, 16.0, 17.5):
        occ.append(Post((39.3, e), radius_m=0.15, height_m=2.5))
    occ.extend(_trees_around(rng, 10, 60.0, _polyline_points(path)))
    others = [Person(2, _OTHERS[3], random_walk(seed * 10 + 4, start_ne_m=(20.0, 15.0),
                                                duration_s=path.duration_s, area_radius_m=15.0))]
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), *others], occ)
    return _finish("occlusion", seed, world, path.duration_s)


def _passing_at(start_ne, segments, via_ne, at_time_s: float) -> WalkPath:
    """A path through ``segments`` whose person is nearest to ``via_ne`` at ``at_time_s``.

    The path is planned once from ``start_ne``, the moment it comes closest to ``via_ne`` is
    found (0.02 s steps), and the person's start time is shifted so that moment is
    ``at_time_s`` — so a look-alike meets the target where and when it is meant to, whatever
    its speed ramps and turns.
    """
    probe = WalkPath(start_ne, segments)
    ts = np.arange(0.0, probe.duration_s, 0.02)
    via = np.asarray(via_ne, dtype=np.float64)
    gaps = [float(np.hypot(*(probe.state_at(float(t)).position_ned_m[:2] - via))) for t in ts]
    return WalkPath(start_ne, segments, start_time_s=at_time_s - float(ts[int(np.argmin(gaps))]))


def _offset(p, heading_rad: float, ahead_m: float, right_m: float) -> tuple[float, float]:
    """The point ``ahead_m`` forward and ``right_m`` to the right of ``p`` for ``heading_rad``."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return (float(p[0] + ahead_m * c - right_m * s), float(p[1] + ahead_m * s + right_m * c))


def _crossing(seed: int, gp: GroundParams) -> Scenario:
    """Look-alikes cross the target's path on the camera's side, partly hiding it, and leave.

    Four meetings, each planned relative to where the target really is at that moment (the
    chase camera is behind the target, so a person on the camera's side of the target is drawn
    over it), from brief to long (a tracker that survives one may fail the next):

    1. t ≈ 8 s, a walker crosses the target's track 1 m behind it, right to left, slanting
       towards the camera, and walks on (about 0.6 m from the target at the closest).
    2. t ≈ 16 s, a jogger (3 m/s) comes up from behind-left, crosses the track 1 m behind the
       target at 25°, passes it about 1 m to its right and runs off to the right.
    3. From t ≈ 24 s a companion who joined from behind-right walks 0.8 m to the target's right
       for ~7 s, then cuts across 1.3 m behind it to the left and walks away at 80° to its track.
    4. t ≈ 38 s, a brisk walker (1.8 m/s) overtakes from behind-left, crossing the track 0.8 m
       behind the target at 15°: for about three seconds the two are within 1.2 m and overlap
       in the image, the overtaker in front; it then bears off 50° to the right.
    """
    rng = np.random.default_rng([seed, 6])
    path = WalkPath((0.0, 0.0), [Leg((30.0, 0.0), WALK_MPS), Leg((45.0, 12.0), WALK_MPS),
                                 Leg((60.0, 12.0), WALK_MPS)])

    def at(t):
        st = path.state_at(t)
        return st.position_ned_m[:2], st.heading_rad

    # 1: a walker crosses the track 1 m behind the target, right to left at a steep angle
    t1 = 8.0
    p, h = at(t1)
    via = _offset(p, h, -1.0, 0.0)
    h1 = h - math.radians(110.0)
    cross = _passing_at(_offset(via, h1, -12.0, 0.0),
                        [Leg(via, WALK_MPS), Leg(_offset(via, h1, 14.0, 0.0), WALK_MPS)],
                        via, t1)
    # 2: a jogger comes up from behind-left, crosses the track 1 m behind the target at 25°,
    # passes it about 1 m to its right and runs off to the right
    t2 = 16.0
    p, h = at(t2)
    via = _offset(p, h, -1.0, 0.0)
    h2 = h + math.radians(25.0)
    bend = _offset(via, h2, 8.0, 0.0)
    over = _passing_at(_offset(via, h2, -25.0, 0.0),
                       [Leg(via, JOG_MPS), Leg(bend, JOG_MPS),
                        Leg(_offset(bend, h2 + math.radians(50.0), 30.0, 0.0), JOG_MPS)],
                       via, t2)
    # 3: the companion joins from the right, walks 0.8 m beside the target, cuts behind it
    t_join, t3 = 24.0, 31.5
    p, h_join = at(t_join)
    join = _offset(p, h_join, 0.0, 0.8)
    beside = [Leg(_offset(*at(t), 0.0, 0.8), WALK_MPS) for t in (26.0, 28.0, 30.0)]
    p, h = at(t3)
    cut = _offset(p, h, -1.3, -0.4)
    companion = _passing_at(_offset(join, h_join + math.radians(135.0), 6.0, 0.0),
                            [Leg(join, WALK_MPS), *beside, Leg(cut, WALK_MPS),
                             Leg(_offset(cut, h - math.radians(80.0), 25.0, 0.0), WALK_MPS)],
                            join, t_join)
    # 4: a brisk walker (1.8 m/s) overtakes from behind-left, crossing the track 0.8 m behind
    # the target at 15°: the two overlap in the image for seconds; it then bears off right
    t4 = 38.0
    p, h = at(t4)
    via = _offset(p, h, -0.8, 0.0)
    h4 = h + math.radians(15.0)
    bend = _offset(via, h4, 6.0, 0.0)
    brisk = _passing_at(_offset(via, h4, -14.0, 0.0),
                        [Leg(via, 1.8), Leg(bend, 1.8),
                         Leg(_offset(bend, h4 + math.radians(50.0), 25.0, 0.0), 1.8)],
                        via, t4)
    people = [Person(1, TARGET_APPEARANCE, path, "target"),
              Person(2, _LOOKALIKE, cross, "crosser"),
              Person(3, replace(_LOOKALIKE, height_m=1.78, shirt_bgr=(38, 45, 195)), over,
                     "jogger"),
              Person(4, replace(_LOOKALIKE, height_m=1.70), companion, "companion"),
              Person(5, replace(_LOOKALIKE, height_m=1.74, trousers_bgr=(90, 52, 38)), brisk,
                     "overtaker")]
    trees = _trees_around(rng, 12, 50.0, _polyline_points(path))
    world = _world(seed, gp, people, trees)
    return _finish("crossing", seed, world, path.duration_s)


def _lighting(seed: int, gp: GroundParams) -> Scenario:
    sc = _walk(seed, gp)
    d = sc.duration_s
    light = Lighting(
        exposure_keys=((0.0, 1.0), (0.2 * d, 1.0), (0.3 * d, 0.45), (0.45 * d, 0.45),
                       (0.55 * d, 1.5), (0.7 * d, 1.5), (0.8 * d, 1.0)),
        clouds=CloudShadows(seed=seed, cover=0.45, darkness=0.5, scale_m=30.0,
                            wind_ne_mps=(3.0, 1.5)),
        sun_azimuth_rad=math.radians(200.0), sun_elevation_rad=math.radians(35.0),
    )
    world = replace(sc.world, lighting=light)
    return replace(sc, name="lighting", description=SCENARIOS["lighting"].description, world=world)


def _long(seed: int, gp: GroundParams) -> Scenario:
    rng = np.random.default_rng([seed, 8])
    duration = 300.0
    path = random_walk(seed, start_ne_m=(0.0, 0.0), duration_s=duration, area_radius_m=55.0,
                       speeds_mps=(WALK_MPS, WALK_MPS, WALK_MPS, JOG_MPS, RUN_MPS),
                       stop_probability=0.2)
    others = [Person(2 + i, (_OTHERS + (_LOOKALIKE,))[i % 5],
                     random_walk(seed * 10 + 20 + i, start_ne_m=tuple(rng.uniform(-25, 25, 2)),
                                 duration_s=duration, area_radius_m=35.0))
              for i in range(5)]
    occ = _trees_around(rng, 40, 70.0, np.zeros((0, 2)))
    occ.append(Wall((-20.0, -30.0), (-20.0, -5.0), height_m=2.2))
    occ.extend(Post((float(n), 25.0), height_m=4.0) for n in range(-40, 41, 10))
    light = Lighting(exposure_keys=((0.0, 1.0), (120.0, 0.8), (200.0, 1.25), (300.0, 1.0)),
                     clouds=CloudShadows(seed=seed + 1, cover=0.3, darkness=0.35))
    world = _world(seed, gp, [Person(1, TARGET_APPEARANCE, path, "target"), *others], occ, light)
    return _finish("long", seed, world, max(duration, path.duration_s))


#: The scenario registry, name → spec (one-line description and builder).
SCENARIOS: dict[str, ScenarioSpec] = {
    "walk": ScenarioSpec("the target walks (1.4 m/s) a gently curving path across a park; two "
                         "other people stroll far off", _walk),
    "run": ScenarioSpec("the target jogs (3 m/s) and runs (5 m/s) a loop of long legs",
                        _run),
    "zigzag": ScenarioSpec("sharp 70–120° turns every 5–9 m, walking and jogging", _zigzag),
    "stop-and-go": ScenarioSpec("walk, jog or run a leg, stand still 2–5 s, repeat", _stop_and_go),
    "occlusion": ScenarioSpec("the target walks under an avenue of trees, then behind a wall and "
                              "posts", _occlusion),
    "crossing": ScenarioSpec("four people dressed like the target pass just behind it on the "
                             "camera's side (a walker, a jogger, a companion who walked beside it, "
                             "a brisk overtaker), partly hiding it, and walk away", _crossing),
    "lighting": ScenarioSpec("the walk scenario with exposure ramps (0.45×–1.5×) and drifting "
                             "cloud shadows", _lighting),
    "long": ScenarioSpec("five minutes of seeded random walking with stops, jogging and runs, "
                         "five other people, trees, a wall, posts, clouds", _long),
}


def scenario_names() -> tuple[str, ...]:
    """The registered scenario names, in registry order."""
    return tuple(SCENARIOS)


def make_scenario(name: str, seed: int | None = None,
                  ground: GroundParams | None = None) -> Scenario:
    """Build scenario ``name`` with ``seed`` (default: the scenario's own).

    Parameters
    ----------
    name : str
        One of :func:`scenario_names`.
    seed : int, optional
    ground : GroundParams, optional
        Ground texture size/resolution (smaller ones build faster, e.g. in tests).

    Raises
    ------
    UnknownScenarioError
        ``name`` is not registered (the message lists the known names).
    """
    spec = SCENARIOS.get(name)
    if spec is None:
        raise UnknownScenarioError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}"
        )
    if seed is None:
        seed = spec.default_seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"scenario seed must be a non-negative integer, got {seed!r}")
    return spec.build(int(seed), ground or GroundParams())


if __name__ == "__main__":  # python -m sim.scenarios: list the scenarios
    for _name, _spec in SCENARIOS.items():
        print(f"{_name:12s} {_spec.description}")
