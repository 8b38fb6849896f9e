"""People on the ground: how they move (paths as pure functions of time) and how they look.

Motion is planned once, when a path is built, into a table of arc length, speed and gait phase
sampled every ``_DT_S``; :meth:`WalkPath.state_at` then interpolates that table, so the state
at time t is a pure function of t (no stepping, no hidden state).

The figure is articulated: head, torso, upper and lower arms and legs, feet, with a walking or
running gait whose phase advances with the distance walked (one stride per ``stride_m(v)``
metres), so feet do not slide over the ground.

World frame NED, metres; people stand on the flat ground z = 0 and their height goes to −z.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "WALK_MPS",
    "JOG_MPS",
    "RUN_MPS",
    "Appearance",
    "Leg",
    "Stop",
    "MotionState",
    "WalkPath",
    "Person",
    "PathError",
    "random_walk",
    "stride_m",
    "figure_parts",
    "PART_NAMES",
]

#: Typical speeds, m/s: walking (Bohannon 1997: 1.3–1.5 m/s), jogging, running.
WALK_MPS = 1.4
JOG_MPS = 3.0
RUN_MPS = 5.0

_DT_S = 0.02  # motion table step
_ACCEL_MPS2 = 2.0  # speed change limit of a person starting/stopping (≈ 0.2 g)
_TURN_SPEED_FRACTION = 0.6  # speed kept through a turn sharper than 60°
# Centripetal acceleration of a person rounding a corner (≈ 0.4 g): a runner at 5 m/s on a 6 m
# curve, well below maximal sprinting effort on tight curves (Chang & Kram 2007, J. Exp. Biol.
# 210:971). Without it a corner turned the velocity at once (up to 3 m/s between two frames).
_TURN_ACCEL_MPS2 = 4.0


class PathError(ValueError):
    """A path is empty, has non-finite points or speeds outside 0..12 m/s."""


@dataclass(frozen=True)
class Appearance:
    """Clothing and body of a person (colours BGR uint8 triples).

    Attributes
    ----------
    shirt_bgr, trousers_bgr, skin_bgr, hair_bgr, shoes_bgr : tuple of int
        Colours of the torso and arms, legs, face/hands, hair, feet.
    height_m : float
        Standing height, metres (1.2..2.1; adult mean ≈ 1.7).
    backpack_bgr : tuple of int or None
        A backpack on the torso's back, or None.
    """

    shirt_bgr: tuple[int, int, int] = (40, 40, 200)
    trousers_bgr: tuple[int, int, int] = (90, 60, 40)
    skin_bgr: tuple[int, int, int] = (120, 150, 200)
    hair_bgr: tuple[int, int, int] = (30, 35, 45)
    shoes_bgr: tuple[int, int, int] = (30, 30, 30)
    height_m: float = 1.75
    backpack_bgr: tuple[int, int, int] | None = None

    def __post_init__(self) -> None:
        if not 1.2 <= self.height_m <= 2.1:
            raise PathError(f"person height {self.height_m} m is outside 1.2..2.1 m")


@dataclass(frozen=True)
class Leg:
    """Walk in a straight line to ``to_ne_m`` (north, east metres) at ``speed_mps``."""

    to_ne_m: tuple[float, float]
    speed_mps: float = WALK_MPS


@dataclass(frozen=True)
class Stop:
    """Stand still for ``duration_s`` seconds."""

    duration_s: float


@dataclass(frozen=True)
class MotionState:
    """A person's state at one instant.

    Attributes
    ----------
    position_ned_m : np.ndarray (3,)
        Feet position (z = 0 on the ground).
    velocity_ned_mps : np.ndarray (3,)
        Velocity (z = 0).
    heading_rad : float
        Direction the person faces, from north towards east.
    speed_mps : float
    gait_phase : float
        Strides completed (fractional part = phase within the stride).
    distance_m : float
        Distance walked since the start.
    """

    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    heading_rad: float
    speed_mps: float
    gait_phase: float
    distance_m: float


def stride_m(speed_mps: float | np.ndarray) -> float | np.ndarray:
    """Stride length (two steps), metres, as a function of speed.

    Walking at 1.4 m/s takes ≈ 0.9 strides/s (1.8 steps/s) → 1.5 m; running at 5 m/s ≈ 1.45
    strides/s → 3.4 m. Linear in between, with a floor for shuffling.
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    return np.clip(0.8 + 0.52 * v, 0.9, 4.0)


def _xy(v) -> tuple[float, float]:
    return float(v[0]), float(v[1])


def _corner(d_in, d_out, v_in: float, v_out: float, room_in_m: float, room_out_m: float):
    """The rounding of a corner between legs of directions ``d_in`` and ``d_out`` (unit): its
    tangent length (how far before and after the waypoint the arc begins and ends), radius,
    turn angle and the speed cap along it (a radius of 0: a sharp corner, passed at that cap);
    None for a corner too slight to matter.

    The arc is taken at the speed a person keeps through the turn (the slower leg's; 60 % of it
    through a turn sharper than 60°) with ``_TURN_ACCEL_MPS2`` toward the centre, r = v²/a. A
    turn sharper than 90° cuts the corner by no more than that radius (it is taken on a
    tighter arc, more slowly: a near-reversal is nearly a stop), and no arc takes more than
    ``room_in_m`` / ``room_out_m`` of its legs (half of each, so arcs never overlap).
    """
    turn = math.acos(float(np.clip(d_in @ d_out, -1.0, 1.0)))
    if turn < 1e-3:
        return None
    v = min(v_in, v_out) * (_TURN_SPEED_FRACTION if turn > math.radians(60) else 1.0)
    r_nominal = v * v / _TURN_ACCEL_MPS2
    half = math.tan(0.5 * turn) if turn < math.pi - 1e-6 else math.inf
    tangent = min(r_nominal * half, r_nominal, room_in_m, room_out_m)
    radius = tangent / half
    if radius < 1e-3:  # a reversal: stop and turn on the spot
        return 0.0, 0.0, turn, 0.0
    return tangent, radius, turn, min(v, math.sqrt(_TURN_ACCEL_MPS2 * radius))


class WalkPath:
    """A person's motion from a start point through legs and stops, planned at construction.

    Parameters
    ----------
    start_ne_m : (float, float)
        Start point, north and east metres.
    segments : sequence of Leg or Stop
    start_heading_rad : float or None
        Heading before the first leg (default: the first leg's direction).
    start_time_s : float
        Time at which the person sets off (stands still before).

    Speed changes are limited to ±2 m/s²; corners are rounded into arcs taken at 4 m/s²
    toward their centre (:func:`_corner`), the person slowing to 60 % of the leg speed through
    turns sharper than 60° (and more on a tight arc), and to zero before stops and at the end,
    so every velocity is physically reachable: neither speed nor direction jumps. After the
    last segment the person stands still. A path through a waypoint with a stop keeps its
    corner there (the person turns on the spot).
    """

    def __init__(
        self,
        start_ne_m,
        segments,
        start_heading_rad: float | None = None,
        start_time_s: float = 0.0,
    ) -> None:
        start = np.asarray(start_ne_m, dtype=np.float64).reshape(-1)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            raise PathError(f"start point must be 2 finite metres, got {start_ne_m!r}")
        if not segments:
            raise PathError("a path needs at least one Leg or Stop")
        # 1. the polyline: waypoints, each leg's speed, the stops at each waypoint
        pts = [start]
        speeds: list[float] = []  # speeds[i]: the leg pts[i] -> pts[i + 1]
        stop_at: dict[int, list[float]] = {}  # waypoint index -> stop durations there
        for seg in segments:
            if isinstance(seg, Stop):
                if not (math.isfinite(seg.duration_s) and seg.duration_s >= 0):
                    raise PathError(f"stop duration {seg.duration_s!r} s is not ≥ 0")
                stop_at.setdefault(len(pts) - 1, []).append(float(seg.duration_s))
                continue
            if not isinstance(seg, Leg):
                raise PathError(f"path segments must be Leg or Stop, got {type(seg).__name__}")
            to = np.asarray(seg.to_ne_m, dtype=np.float64).reshape(-1)
            if to.shape != (2,) or not np.all(np.isfinite(to)):
                raise PathError(f"waypoint must be 2 finite metres, got {seg.to_ne_m!r}")
            if not (math.isfinite(seg.speed_mps) and 0.1 <= seg.speed_mps <= 12.0):
                raise PathError(f"leg speed {seg.speed_mps!r} m/s is outside 0.1..12 m/s")
            if float(np.hypot(*(to - pts[-1]))) < 1e-6:
                continue
            pts.append(to)
            speeds.append(float(seg.speed_mps))
        # 2. the corners, rounded: the path is lines and arcs (:func:`_corner`)
        n_legs = len(speeds)
        lengths = [float(np.hypot(*(pts[i + 1] - pts[i]))) for i in range(n_legs)]
        dirs = [(pts[i + 1] - pts[i]) / lengths[i] for i in range(n_legs)]
        corners = [None] * (n_legs + 1)  # per waypoint: (tangent length, radius, turn, speed cap)
        for j in range(1, n_legs):
            if j not in stop_at:  # a stop is a standstill: the person turns on the spot
                corners[j] = _corner(dirs[j - 1], dirs[j], speeds[j - 1], speeds[j],
                                     0.5 * lengths[j - 1], 0.5 * lengths[j])
        # ("line", p0, u, length) / ("arc", centre, r, phi0, sign, length), points as float pairs
        prims: list[tuple] = []
        limits: list[tuple[float, float]] = []  # (arc length, speed cap)
        leg_speed: list[tuple[float, float, float]] = []  # (s0, s1, speed)
        stops: list[tuple[float, float]] = []  # (arc length, duration)
        arcs: list[tuple[float, float, float]] = []  # (s0, s1, speed cap along it)
        s = 0.0
        leg_start = turn_start_s = 0.0
        for d in stop_at.get(0, []):
            stops.append((0.0, d))
            limits.append((0.0, 0.0))
        for i in range(n_legs):
            cin, cout = corners[i], corners[i + 1]
            a = pts[i] + (cin[0] if cin else 0.0) * dirs[i]
            b = pts[i + 1] - (cout[0] if cout else 0.0) * dirs[i]
            sharp = cout is not None and cout[1] <= 0.0
            straight = float(np.hypot(*(b - a)))
            if straight > 1e-9:
                prims.append(("line", _xy(a), _xy(dirs[i]), straight))
            if i > 0 and speeds[i] < speeds[i - 1]:
                # a slower leg: the person slows down to it before it starts (before the turn
                # into it), at the same rate as they speed up
                limits.append((turn_start_s, speeds[i]))
            s += straight
            turn_start_s = s
            if cout is None or sharp:
                leg_speed.append((leg_start, s, speeds[i]))
                leg_start = s
                if i + 1 in stop_at or i + 1 == n_legs:
                    for d in stop_at.get(i + 1, []):
                        stops.append((s, d))
                    limits.append((s, 0.0))
                elif sharp:
                    limits.append((s, cout[3]))
                continue
            tangent, radius, turn, cap = cout
            sign = 1.0 if dirs[i][0] * dirs[i + 1][1] - dirs[i][1] * dirs[i + 1][0] > 0.0 else -1.0
            centre = b + sign * radius * np.array([-dirs[i][1], dirs[i][0]])
            phi0 = math.atan2(b[1] - centre[1], b[0] - centre[0])
            arc = radius * turn
            prims.append(("arc", _xy(centre), radius, phi0, sign, arc))
            # reached a step before the arc begins (a planner step covers ≤ 0.1 m at up to
            # 5 m/s), held along it
            limits.append((max(s - 0.1, 0.0), cap))
            arcs.append((max(s - 0.1, 0.0), s + arc, cap))
            s += arc
            leg_speed.append((leg_start, s, speeds[i]))
            leg_start = s
        if not prims:  # no leg at all: a standing person
            prims.append(("line", _xy(start), (1.0, 0.0), 0.0))
        if not limits or limits[-1] != (s, 0.0):
            limits.append((s, 0.0))
        self._pts = np.array(pts)
        self._prims = prims
        self._prim_s = np.concatenate(([0.0], np.cumsum([q[-1] for q in prims])))
        self.length_m = float(s)
        self.start_time_s = float(start_time_s)
        if start_heading_rad is None:
            if len(self._pts) > 1:
                d0 = self._pts[1] - self._pts[0]
                start_heading_rad = math.atan2(d0[1], d0[0])
            else:
                start_heading_rad = 0.0
        self._start_heading = float(start_heading_rad)
        self.leg_speeds = tuple(leg_speed)
        self._plan(leg_speed, limits, stops, arcs)

    # -- planning -------------------------------------------------------------------------------
    def _plan(self, leg_speed, limits, stops, arcs=()) -> None:
        """Integrate arc length s(t) under speed targets, the speed caps ahead (points), the
        caps along arcs ((s0, s1, cap), in order) and stops."""
        a = _ACCEL_MPS2
        limits = sorted(limits)
        zero_points = sorted({sl for sl, cap in limits if cap == 0.0})
        stop_list = sorted(stops)
        ts, ss, vs = [0.0], [0.0], [0.0]
        s, v, t = 0.0, 0.0, 0.0
        si = li = gi = zi = ai = 0
        guard = 0
        while True:
            guard += 1
            if guard > 2_000_000:
                raise PathError("path planning did not finish (path longer than ~11 h?)")
            if si < len(stop_list) and abs(s - stop_list[si][0]) < 1e-6:
                t_end = t + stop_list[si][1]
                while t < t_end - 1e-12:
                    t = min(t + _DT_S, t_end)
                    ts.append(t)
                    ss.append(s)
                    vs.append(0.0)
                si += 1
                continue
            if s >= self.length_m - 1e-9:
                break
            while gi < len(leg_speed) - 1 and s >= leg_speed[gi][1] - 1e-9:
                gi += 1
            target = leg_speed[gi][2]
            while li < len(limits) and limits[li][0] <= s + 1e-9:
                li += 1
            allowed = target
            for s_lim, cap in limits[li:]:
                dist = max(s_lim - s, 0.0)
                allowed = min(allowed, math.sqrt(cap * cap + 2.0 * a * dist))
                if 2.0 * a * dist > target * target:
                    break
            while ai < len(arcs) and arcs[ai][1] <= s + 1e-9:
                ai += 1
            if ai < len(arcs) and arcs[ai][0] <= s + 1e-9:
                allowed = min(allowed, arcs[ai][2])
            v_new = max(min(allowed, v + a * _DT_S), 0.05)
            s_new = s + 0.5 * (v + v_new) * _DT_S
            while zi < len(zero_points) and zero_points[zi] <= s + 1e-9:
                zi += 1
            if zi < len(zero_points) and s_new >= zero_points[zi] - 1e-6:
                s_new, v_new = zero_points[zi], 0.0
            s, v = s_new, v_new
            t += _DT_S
            ts.append(t)
            ss.append(s)
            vs.append(v)
        self._t = np.array(ts)
        self._s = np.array(ss)
        self._v = np.array(vs)
        ds = np.diff(self._s, prepend=0.0)
        self._phase = np.cumsum(ds / stride_m(self._v))
        self.duration_s = float(self._t[-1])

    # -- queries --------------------------------------------------------------------------------
    def _tables(self):
        """The plan as Python lists (built on first use): scalar look-ups without numpy calls."""
        tab = self.__dict__.get("_lists")
        if tab is None:
            tab = (self._t.tolist(), self._s.tolist(), self._v.tolist(), self._phase.tolist(),
                   self._prims, self._prim_s.tolist())
            self._lists = tab
        return tab

    @staticmethod
    def _interp(x: float, xs: list, ys: list) -> float:
        """``np.interp(x, xs, ys)`` for one ``x`` inside ``[xs[0], xs[-1]]``, same arithmetic."""
        j = bisect.bisect_right(xs, x) - 1
        if j >= len(xs) - 1:
            return ys[-1]
        if j < 0:
            return ys[0]
        if xs[j] == x:
            return ys[j]
        slope = (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j])
        return slope * (x - xs[j]) + ys[j]

    def _point_at(self, s: float) -> tuple[tuple[float, float], tuple[float, float]]:
        """Point at arc length ``s`` and the unit direction of travel there (north, east)."""
        prims, prim_s = self._tables()[4:6]
        i = min(max(bisect.bisect_right(prim_s, s) - 1, 0), len(prims) - 1)
        q = prims[i]
        u = min(max(s - prim_s[i], 0.0), q[-1])
        if q[0] == "line":
            (n0, e0), (un, ue) = q[1], q[2]
            if q[-1] <= 0.0:
                return (n0, e0), (math.cos(self._start_heading), math.sin(self._start_heading))
            return (n0 + un * u, e0 + ue * u), (un, ue)
        _, (cn, ce), r, phi0, sign, _ = q
        phi = phi0 + sign * u / r
        c, sn = math.cos(phi), math.sin(phi)
        return (cn + r * c, ce + r * sn), (-sign * sn, sign * c)

    def state_at(self, t_s: float) -> MotionState:
        """The person's state at time ``t_s`` (seconds, same clock as the scenario)."""
        ts, ss, vs, phases = self._tables()[:4]
        tau = min(max(float(t_s) - self.start_time_s, 0.0), self.duration_s)
        s = self._interp(tau, ts, ss)
        v = self._interp(tau, ts, vs)
        phase = self._interp(tau, ts, phases)
        p, u = self._point_at(s)
        if s <= 1e-9 and len(self._pts) > 1:
            heading = self._start_heading
        else:
            # direction of the segment just walked (keeps the heading through stops)
            _, u = self._point_at(max(s - 1e-6, 0.0))
            heading = math.atan2(u[1], u[0])
        moving = self.start_time_s <= t_s
        return MotionState(
            position_ned_m=np.array([p[0], p[1], 0.0]),
            velocity_ned_mps=np.array([u[0] * v, u[1] * v, 0.0]) if moving else np.zeros(3),
            heading_rad=heading,
            speed_mps=v if moving else 0.0,
            gait_phase=phase,
            distance_m=s,
        )


def random_walk(
    seed: int,
    start_ne_m=(0.0, 0.0),
    duration_s: float = 60.0,
    area_radius_m: float = 40.0,
    speeds_mps=(WALK_MPS, WALK_MPS, JOG_MPS),
    stop_probability: float = 0.15,
    leg_length_m=(4.0, 15.0),
    max_turn_rad: float = math.radians(100),
) -> WalkPath:
    """A seeded random walk that lasts at least ``duration_s`` and stays within a disc.

    Each leg turns by a uniform angle in ±``max_turn_rad``, walks a uniform length at a speed
    drawn from ``speeds_mps``; with ``stop_probability`` a 1–4 s stop follows. Legs that would
    leave the disc of ``area_radius_m`` around the start turn back towards its centre.
    """
    rng = np.random.default_rng(seed)
    centre = np.asarray(start_ne_m, dtype=np.float64)
    p = centre.copy()
    heading = rng.uniform(-math.pi, math.pi)
    segments: list = []
    t = 0.0
    while True:
        while t < duration_s:
            heading += rng.uniform(-max_turn_rad, max_turn_rad)
            length = rng.uniform(*leg_length_m)
            nxt = p + length * np.array([math.cos(heading), math.sin(heading)])
            if np.hypot(*(nxt - centre)) > area_radius_m:
                back = centre - p
                heading = math.atan2(back[1], back[0]) + rng.uniform(-0.5, 0.5)
                nxt = p + length * np.array([math.cos(heading), math.sin(heading)])
            speed = float(rng.choice(np.asarray(speeds_mps)))
            segments.append(Leg((float(nxt[0]), float(nxt[1])), speed))
            t += length / speed
            p = nxt
            if rng.random() < stop_probability:
                d = float(rng.uniform(1.0, 4.0))
                segments.append(Stop(d))
                t += d
        path = WalkPath(centre, segments)
        if path.duration_s >= duration_s:
            return path
        t = path.duration_s  # turns and speed ramps took longer than planned: add legs


@dataclass(frozen=True)
class Person:
    """One person in the world: an id (> 0), an appearance and a path."""

    person_id: int
    appearance: Appearance
    path: WalkPath
    name: str = ""

    def state_at(self, t_s: float) -> MotionState:
        return self.path.state_at(t_s)


#: Part names in the order :func:`figure_parts` returns them.
PART_NAMES = (
    "foot_l", "foot_r", "shin_l", "shin_r", "thigh_l", "thigh_r",
    "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r",
)
# colour slot of each limb: 0 shirt, 1 trousers, 2 skin, 3 hair, 4 shoes
_LIMB_COLOUR = (4, 4, 1, 1, 1, 1, 0, 0, 2, 2)  # short sleeves: forearms show skin
_LIMB_WIDTH = (0.09, 0.09, 0.12, 0.12, 0.16, 0.16, 0.10, 0.10, 0.085, 0.085)


def figure_parts(state: MotionState, height_m: float):
    """3-D geometry of the articulated figure in NED.

    Returns
    -------
    limbs : np.ndarray (10, 2, 3)
        Segment end points of the limbs named in :data:`PART_NAMES`.
    limb_width_m : np.ndarray (10,)
    limb_colour_slot : tuple of int (10,)
    torso : np.ndarray (8, 3)
        Corners of the torso box (hips to shoulders, 0.38 m × 0.22 m scaled).
    head_centre : np.ndarray (3,)
    head_radius_m : float

    Gait: thigh swing amplitude grows with speed (0.37 rad walking, 0.75 rad running); knees
    bend in the swing phase; arms swing against the legs and bend more when running; the torso
    leans forward with speed.
    """
    # plain-float 3-vectors (these are a few dozen tiny vectors: numpy calls would cost more
    # than the arithmetic); the operations and their order are those of the vector equations
    def add(p, q):
        return (p[0] + q[0], p[1] + q[1], p[2] + q[2])

    def sub(p, q):
        return (p[0] - q[0], p[1] - q[1], p[2] - q[2])

    def mul(p, x):
        return (p[0] * x, p[1] * x, p[2] * x)

    k = height_m / 1.75
    v = state.speed_mps
    run = min(max((v - 2.0) / 3.0, 0.0), 1.0)
    amp = min(0.12 + 0.18 * v, 0.75) * min(1.0, v / 0.3)
    w = 2.0 * math.pi * state.gait_phase
    sw = math.sin(w)
    c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
    fwd = (c, s, 0.0)
    right = (-s, c, 0.0)
    up = (0.0, 0.0, -1.0)
    neg_up = (-0.0, -0.0, 1.0)
    base = tuple(float(x) for x in state.position_ned_m)
    bounce = (0.015 + 0.04 * run) * abs(math.cos(w)) * min(1.0, v / 0.3)
    hip_h = (0.92 - 0.05 * run) * k + bounce
    lean = 0.04 * v
    thigh_len, shin_len = 0.44 * k, 0.46 * k
    torso_len = 0.52 * k
    hip_c = add(base, mul(up, hip_h))
    spine = add(mul(up, math.cos(lean)), mul(fwd, math.sin(lean)))
    neg_spine = (-spine[0], -spine[1], -spine[2])
    shoulder_c = add(hip_c, mul(spine, torso_len))
    limbs = [None] * 10
    for side, sign in ((0, 1.0), (1, -1.0)):  # left (−right), right
        lat = mul(mul(right, 0.1 * k), -1.0 if side == 0 else 1.0)
        th = sign * amp * sw
        knee_bend = (0.15 + 0.9 * run) * max(0.0, math.sin(w * sign + math.pi / 2 + 0.6))
        hip = add(hip_c, lat)
        down_th = add(mul(neg_up, math.cos(th)), mul(fwd, math.sin(th)))
        knee = add(hip, mul(down_th, thigh_len))
        sh_a = th - knee_bend * (0.6 + 0.8 * amp)
        down_sh = add(mul(neg_up, math.cos(sh_a)), mul(fwd, math.sin(sh_a)))
        ankle = add(knee, mul(down_sh, shin_len))
        foot_tip = sub(add(ankle, mul(mul(fwd, 0.16), k)), mul(up, 0.0))
        limbs[0 + side] = (ankle, foot_tip)
        limbs[2 + side] = (knee, ankle)
        limbs[4 + side] = (hip, knee)
        # arms swing against the leg of the same side
        lat_s = mul(mul(right, 0.21 * k), -1.0 if side == 0 else 1.0)
        shoulder = sub(add(shoulder_c, lat_s), mul(mul(spine, 0.03), k))
        ua = -sign * amp * 0.9 * sw
        down_ua = add(mul(neg_spine, math.cos(ua)), mul(fwd, math.sin(ua)))
        elbow = add(shoulder, mul(mul(down_ua, 0.30), k))
        fa = ua + 0.25 + 1.1 * run
        down_fa = add(mul(neg_spine, math.cos(fa)), mul(fwd, math.sin(fa)))
        wrist = add(elbow, mul(mul(down_fa, 0.27), k))
        limbs[6 + side] = (shoulder, elbow)
        limbs[8 + side] = (elbow, wrist)
    hw, hd = 0.19 * k, 0.11 * k
    corners = []
    for end in (hip_c, shoulder_c):
        for a in (-1.0, 1.0):
            for b in (-1.0, 1.0):
                corners.append(add(add(end, mul(right, a * hw)), mul(fwd, b * hd)))
    torso = np.array([x for pt in corners for x in pt]).reshape(8, 3)
    head_r = 0.115 * k
    head_c = np.array(add(shoulder_c, mul(spine, 0.07 * k + head_r)))
    limbs = np.array([x for pair in limbs for pt in pair for x in pt]).reshape(10, 2, 3)
    return limbs, np.array(_LIMB_WIDTH) * k, _LIMB_COLOUR, torso, head_c, head_r
