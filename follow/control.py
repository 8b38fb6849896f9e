"""PID control laws of the follow loop and the hard limits on every command.

* :func:`pid_step` — one PID step as a pure function: derivative on measurement (no kick when
  the setpoint jumps), conditional integration with a clamped integral (anti-windup), angle
  wrapping of the error *and* of the measurement's change, output clamp and output-rate limit,
  ``dt`` checks (``dt ≤ 0`` or not finite: output held; ``dt`` longer than ``max_dt_s``: the
  derivative and the rate history restart). :class:`Pid` is a thin stateful wrapper.
* The follow laws (:class:`FollowController`): yaw rate from the bearing error; gimbal pitch
  rate that keeps the target vertically centred (with a fixed camera the distance set point is
  chosen so that the camera's axis meets the person instead); horizontal velocity from the
  distance error plus feed-forward of the target's estimated velocity; climb rate holding the
  configured height above ground.
* :func:`limit_command` — applied last, whatever produced the command: horizontal speed and
  acceleration, climb and descent rate, minimum and maximum height, radius from home (no
  outward velocity at or beyond it), yaw rate and yaw acceleration, gimbal pitch range and
  rate. Non-finite inputs become the safe value (zero velocity, gimbal held).

Signs: NED velocities (``vd_mps`` positive down: climb = −vd); yaw rate positive clockwise
seen from above; gimbal pitch relative to the horizon, negative looking down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from follow.config import ControlParams, GeometryParams, LimitParams

__all__ = [
    "ControlError",
    "PidGains",
    "PidState",
    "PidTerms",
    "pid_step",
    "Pid",
    "VehicleState",
    "FollowCommand",
    "limit_command",
    "FollowController",
    "wrap_pi",
    "coast_speed_scale",
    "coast_prediction_unsure",
    "steady_motion",
    "coast_steadiness",
    "speed_trend",
    "coast_stop_decel",
    "search_yaw_offset",
]

_INF = math.inf


class ControlError(ValueError):
    """Input the controller cannot act on (non-finite set point or measurement)."""


def wrap_pi(a: float) -> float:
    """Wrap an angle (rad) into [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


# ---------------------------------------------------------------------------------------------
# PID


@dataclass(frozen=True)
class PidGains:
    """Gains and limits of one PID loop.

    ``u = kp·e + ∫ ki·e dt − kd·dy/dt`` with ``e = r − y`` (wrapped when ``wrap``), the integral
    clamped to ``[i_min, i_max]`` (defaults: the output limits), the output clamped to
    ``[out_min, out_max]`` and its change limited to ``rate_limit`` per second.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    out_min: float = -_INF
    out_max: float = _INF
    i_min: float | None = None
    i_max: float | None = None
    rate_limit: float = _INF
    wrap: bool = False
    max_dt_s: float = 0.5

    def __post_init__(self) -> None:
        if not self.out_min <= self.out_max:
            raise ControlError(f"out_min {self.out_min} must not exceed out_max {self.out_max}")
        if self.rate_limit <= 0 or self.max_dt_s <= 0:
            raise ControlError("rate_limit and max_dt_s must be positive")
        for name in ("kp", "ki", "kd"):
            if not math.isfinite(getattr(self, name)):
                raise ControlError(f"{name} must be finite")

    @property
    def integral_limits(self) -> tuple[float, float]:
        lo = self.out_min if self.i_min is None else self.i_min
        hi = self.out_max if self.i_max is None else self.i_max
        return lo, hi


@dataclass(frozen=True)
class PidState:
    """Memory of a PID loop between steps."""

    integral: float = 0.0
    prev_measurement: float = math.nan
    prev_output: float = 0.0


@dataclass(frozen=True)
class PidTerms:
    """The terms of one step (for logging): ``output`` is after clamp and rate limit."""

    p: float
    i: float
    d: float
    output: float
    saturated: bool
    dt_s: float


def pid_step(gains: PidGains, state: PidState, setpoint: float, measurement: float, dt_s: float
             ) -> tuple[PidState, PidTerms]:
    """One PID step (pure). Returns the new state and the terms.

    Raises
    ------
    ControlError
        If the set point or the measurement is not finite.
    """
    if not (math.isfinite(setpoint) and math.isfinite(measurement)):
        raise ControlError(f"PID needs finite inputs, got setpoint={setpoint!r}, measurement={measurement!r}")
    error = setpoint - measurement
    if gains.wrap:
        error = wrap_pi(error)
    p = gains.kp * error
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        # No time has passed (or the clock is broken): hold the output, learn nothing.
        return state, PidTerms(p, state.integral, 0.0, state.prev_output, False, 0.0)
    stale = dt_s > gains.max_dt_s
    dt = min(dt_s, gains.max_dt_s)

    d = 0.0
    if not stale and math.isfinite(state.prev_measurement):
        change = measurement - state.prev_measurement
        if gains.wrap:
            change = wrap_pi(change)
        d = -gains.kd * change / dt

    i_lo, i_hi = gains.integral_limits
    integral = _clamp(state.integral + gains.ki * error * dt, i_lo, i_hi)
    unsat = p + integral + d
    # Conditional integration: while the output is saturated, do not integrate further into it.
    if (unsat > gains.out_max and integral > state.integral) or (
        unsat < gains.out_min and integral < state.integral
    ):
        integral = _clamp(state.integral, i_lo, i_hi)
        unsat = p + integral + d
    out = _clamp(unsat, gains.out_min, gains.out_max)
    if not stale and math.isfinite(gains.rate_limit):
        step = gains.rate_limit * dt
        out = _clamp(out, state.prev_output - step, state.prev_output + step)
        out = _clamp(out, gains.out_min, gains.out_max)
    new_state = PidState(integral, measurement, out)
    return new_state, PidTerms(p, integral, d, out, out != unsat, dt_s)


class Pid:
    """A PID loop: :func:`pid_step` with its state kept between calls."""

    def __init__(self, gains: PidGains) -> None:
        self.gains = gains
        self.state = PidState()
        self.terms = PidTerms(0.0, 0.0, 0.0, 0.0, False, 0.0)

    def step(self, setpoint: float, measurement: float, dt_s: float) -> float:
        self.state, self.terms = pid_step(self.gains, self.state, setpoint, measurement, dt_s)
        return self.terms.output

    def reset(self, output: float = 0.0) -> None:
        """Forget the integral and the history; the rate limit starts from ``output``."""
        self.state = PidState(prev_output=output)


# ---------------------------------------------------------------------------------------------
# Commands and limits


@dataclass(frozen=True)
class VehicleState:
    """What the controller needs to know about the vehicle (at the tick's time).

    Attributes
    ----------
    pos_ned_m : tuple of 3 float
        Position in the local NED frame (m).
    yaw_rad : float
        Heading (rad, from north, clockwise positive).
    height_agl_m : float
        Height above the ground (m); NaN if unknown (then nothing vertical is commanded).
    home_ne_m : tuple of 2 float
        Home (the centre of the radius limit), north and east (m).
    gimbal_pitch_rad : float
        Camera pitch relative to the horizon now (rad, negative down); NaN if unknown.
    """

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float
    height_agl_m: float
    home_ne_m: tuple[float, float] = (0.0, 0.0)
    gimbal_pitch_rad: float = math.nan


@dataclass(frozen=True)
class FollowCommand:
    """One tick's commands.

    Attributes
    ----------
    vn_mps, ve_mps, vd_mps : float
        Velocity set point in NED (m/s; ``vd`` positive down).
    yaw_rate_rads : float
        Yaw-rate set point (rad/s).
    gimbal_pitch_rad : float
        Gimbal pitch set point relative to the horizon (rad); NaN: none (fixed camera / hold).
    gimbal_yaw_rad : float
        Gimbal yaw relative to the vehicle heading (rad); the vehicle turns, the gimbal looks ahead.
    limited : tuple of str
        Names of the limits that changed the command this tick.
    terms : dict
        PID terms by loop name ("yaw", "distance", "height", "gimbal").
    """

    vn_mps: float = 0.0
    ve_mps: float = 0.0
    vd_mps: float = 0.0
    yaw_rate_rads: float = 0.0
    gimbal_pitch_rad: float = math.nan
    gimbal_yaw_rad: float = 0.0
    limited: tuple[str, ...] = ()
    terms: dict = field(default_factory=dict, compare=False)

    @property
    def horizontal_speed_mps(self) -> float:
        return math.hypot(self.vn_mps, self.ve_mps)


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


def limit_command(
    cmd: FollowCommand,
    vehicle: VehicleState,
    limits: LimitParams,
    prev: FollowCommand | None = None,
    dt_s: float = math.nan,
    brake_s: float = 2.0,
) -> FollowCommand:
    """Saturate a command by every hard limit (pure). Applied last, so its guarantees hold
    whatever the laws computed:

    * ``hypot(vn, ve) ≤ max_horizontal_speed_mps``; change per tick ≤ accel · dt (when ``prev``
      and a valid ``dt`` are given — the absolute limits below still win);
    * at or beyond ``max_radius_m`` from home: no outward velocity; inside, the outward speed is
      at most the remaining margin / ``brake_s``;
    * ``−vd ≤ max_climb_rate_mps``, ``vd ≤ max_descent_rate_mps``; no descent at or below
      ``min_height_m``, no climb at or above ``max_height_m`` (margin / ``brake_s`` near them);
      unknown height: no vertical velocity;
    * ``|yaw_rate| ≤ max_yaw_rate_rads`` (change ≤ yaw accel · dt);
    * gimbal pitch within ``[gimbal_min_pitch_rad, gimbal_max_pitch_rad]``, change ≤ rate · dt.
    """
    limited: list[str] = []
    rate_ok = prev is not None and math.isfinite(dt_s) and 0.0 < dt_s
    dt = dt_s if rate_ok else 0.0

    vn, ve = _finite_or(cmd.vn_mps, 0.0), _finite_or(cmd.ve_mps, 0.0)
    vd, yr = _finite_or(cmd.vd_mps, 0.0), _finite_or(cmd.yaw_rate_rads, 0.0)
    if (vn, ve, vd, yr) != (cmd.vn_mps, cmd.ve_mps, cmd.vd_mps, cmd.yaw_rate_rads):
        limited.append("non_finite")

    # horizontal acceleration (soft: the absolute limits after it win)
    if rate_ok:
        pvn, pve = _finite_or(prev.vn_mps, 0.0), _finite_or(prev.ve_mps, 0.0)
        dvn, dve = vn - pvn, ve - pve
        dv = math.hypot(dvn, dve)
        max_dv = limits.max_horizontal_accel_mps2 * dt
        if dv > max_dv:
            s = max_dv / dv
            vn, ve = pvn + dvn * s, pve + dve * s
            limited.append("accel")

    # horizontal speed
    speed = math.hypot(vn, ve)
    vmax = limits.max_horizontal_speed_mps
    if speed > vmax:
        s = vmax / speed if speed > 0 else 0.0
        vn, ve = vn * s, ve * s
        limited.append("speed")

    # radius from home
    pn, pe = vehicle.pos_ned_m[0], vehicle.pos_ned_m[1]
    hn, he = vehicle.home_ne_m
    if all(math.isfinite(v) for v in (pn, pe, hn, he)):
        rn, re = pn - hn, pe - he
        r = math.hypot(rn, re)
        if r > 1e-9:
            un, ue = rn / r, re / r
            outward = vn * un + ve * ue
            allowed = max(limits.max_radius_m - r, 0.0) / brake_s
            if outward > allowed:
                vn -= (outward - allowed) * un
                ve -= (outward - allowed) * ue
                limited.append("radius")
    else:
        if vn or ve:
            limited.append("no_position")
        vn = ve = 0.0

    # vertical
    h = vehicle.height_agl_m
    if not math.isfinite(h):
        if vd:
            limited.append("no_height")
        vd = 0.0
    else:
        max_up = min(limits.max_climb_rate_mps, max(limits.max_height_m - h, 0.0) / brake_s)
        max_down = min(limits.max_descent_rate_mps, max(h - limits.min_height_m, 0.0) / brake_s)
        new_vd = _clamp(vd, -max_up, max_down)
        if new_vd != vd:
            limited.append("vertical")
        vd = new_vd

    # yaw rate
    if rate_ok:
        pyr = _finite_or(prev.yaw_rate_rads, 0.0)
        step = limits.max_yaw_accel_rads2 * dt
        new_yr = _clamp(yr, pyr - step, pyr + step)
        if new_yr != yr:
            limited.append("yaw_accel")
        yr = new_yr
    ymax = limits.max_yaw_rate_rads
    if abs(yr) > ymax:
        yr = math.copysign(ymax, yr)
        limited.append("yaw_rate")

    # gimbal
    gp = cmd.gimbal_pitch_rad
    if math.isnan(gp):
        pass  # no gimbal command this tick
    else:
        if not math.isfinite(gp):
            gp = _finite_or(vehicle.gimbal_pitch_rad, 0.0)
            limited.append("non_finite")
        if rate_ok and math.isfinite(prev.gimbal_pitch_rad):
            step = limits.gimbal_max_rate_rads * dt
            new_gp = _clamp(gp, prev.gimbal_pitch_rad - step, prev.gimbal_pitch_rad + step)
            if new_gp != gp:
                limited.append("gimbal_rate")
            gp = new_gp
        new_gp = _clamp(gp, limits.gimbal_min_pitch_rad, limits.gimbal_max_pitch_rad)
        if new_gp != gp:
            limited.append("gimbal_range")
        gp = new_gp

    return replace(cmd, vn_mps=vn, ve_mps=ve, vd_mps=vd, yaw_rate_rads=yr, gimbal_pitch_rad=gp,
                   limited=tuple(dict.fromkeys(limited)))


def coast_speed_scale(coasting_for_s: float, decay_s: float) -> float:
    """Factor (0..1] on the horizontal speed after coasting for a while: ``exp(−t / τ)``.
    The application counts ``t`` from the moment the prediction became unsure
    (:func:`coast_prediction_unsure`), not from the start of the coast."""
    if not math.isfinite(coasting_for_s) or coasting_for_s <= 0.0:
        return 1.0
    return math.exp(-coasting_for_s / decay_s)


def search_yaw_offset(searching_for_s: float, sweep_rad: float, rate_rads: float,
                      direction: float) -> float:
    """The search sweep's heading relative to its reference bearing (rad) after
    ``searching_for_s``: ``sweep_rad`` toward ``direction`` (+1: clockwise, the side the target
    went), then back the other way through a whole turn and on to the reference — across it to
    ``−sweep_rad`` and on round to ``+sweep_rad`` and 0 — so that the sector around the
    reference is looked at first, every bearing once, and the camera ends on the reference
    (360° + 2·``sweep_rad`` at ``rate_rads``, :func:`follow.state.search_duration_s`).
    Wrapped to (−π, π]."""
    d = 1.0 if direction >= 0.0 else -1.0
    if not (math.isfinite(searching_for_s) and rate_rads > 0.0):
        return 0.0
    s = min(max(searching_for_s, 0.0) * rate_rads, 2.0 * math.pi + 2.0 * sweep_rad)
    off = s if s <= sweep_rad else 2.0 * sweep_rad - s
    return wrap_pi(d * off)


def steady_motion(velocities_ne_mps, tolerance_mps: float) -> bool:
    """Whether a target moved steadily: at least two velocity samples (north, east; m/s), all
    within ``tolerance_mps`` of their mean. Non-finite samples or too few: not steady."""
    v = np.asarray(list(velocities_ne_mps), dtype=np.float64).reshape(-1, 2)
    if len(v) < 2 or not np.all(np.isfinite(v)):
        return False
    spread = np.hypot(*(v - v.mean(axis=0)).T)
    return bool(np.max(spread) <= tolerance_mps)


def speed_trend(history, t_end_s: float, span_s: float) -> float:
    """The rate of change of the target's speed (m/s², negative: slowing) over the last
    ``span_s`` up to ``t_end_s``: the least-squares slope of the speeds of ``history``'s
    (t, v_north, v_east) samples. Fewer than two finite samples, or all at one time: 0."""
    rows = np.asarray([s for s in history if t_end_s - span_s <= s[0] <= t_end_s],
                      dtype=np.float64).reshape(-1, 3)
    rows = rows[np.all(np.isfinite(rows), axis=1)]
    if len(rows) < 2:
        return 0.0
    t = rows[:, 0] - rows[:, 0].mean()
    den = float(t @ t)
    if den <= 0.0:
        return 0.0
    return float(t @ np.hypot(rows[:, 1], rows[:, 2]) / den)


def coast_stop_decel(history, t_end_s: float, window_s: float, threshold_mps2: float) -> float:
    """The deceleration (m/s², > 0) at which to predict a target lost while slowing hard: the
    fall of its speed over the last ``window_s`` up to ``t_end_s`` (:func:`speed_trend` of
    ``history``'s (t, v_north, v_east) samples) when faster than ``threshold_mps2``; 0 when it
    is not, or with ``threshold_mps2`` 0 (off)."""
    if not threshold_mps2 > 0.0:
        return 0.0
    trend = speed_trend(history, t_end_s, window_s)
    return -trend if trend < -threshold_mps2 else 0.0


def coast_steadiness(history, t_end_s: float, window_s: float, tolerance_mps: float,
                     recent_s: float = 0.0, recent_max_mps: float = 0.0,
                     max_decel_mps2: float = 0.0) -> tuple[bool, bool]:
    """How steadily the target moved before a loss, from the estimated velocities
    ``history`` — (t, v_north, v_east) samples (s, m/s) — up to ``t_end_s``.

    Returns ``(steady, recent)``: *steady* — the samples of the last ``window_s`` are
    :func:`steady_motion` (the longer coast at full speed while the prediction is precise);
    *recent* — not steady, but the samples of the last ``recent_s`` are, and their mean speed
    is at most ``recent_max_mps`` (a walker who turned a corner just before the loss: the
    longer coast too, as for a steady one). ``recent_s`` 0: never *recent*.
    ``max_decel_mps2`` > 0: a target whose speed fell faster than this over the last
    ``recent_s`` (``window_s`` when that is 0; :func:`speed_trend`) is slowing down, about to
    stop, and is neither: their velocities may spread little over so short a time.
    """
    def since(span_s: float) -> list[tuple[float, float]]:
        return [(vn, ve) for t, vn, ve in history if t_end_s - span_s <= t <= t_end_s]

    trend_s = recent_s if recent_s > 0.0 else window_s
    if max_decel_mps2 > 0.0 and speed_trend(history, t_end_s, trend_s) < -max_decel_mps2:
        return False, False
    steady = steady_motion(since(window_s), tolerance_mps)
    if steady or recent_s <= 0.0:
        return steady, False
    last = since(recent_s)
    if not steady_motion(last, tolerance_mps):
        return False, False
    pace = float(np.hypot(*np.mean(np.asarray(last, dtype=np.float64), axis=0)))
    return False, bool(pace <= recent_max_mps)


def coast_prediction_unsure(pos_std_m: float, full_speed_std_m: float) -> bool:
    """Whether a coasting vehicle should start slowing down: the predicted position's standard
    deviation exceeds ``full_speed_std_m`` (an unknown or non-finite std counts as unsure)."""
    if not math.isfinite(pos_std_m):
        return True
    return pos_std_m > full_speed_std_m


# ---------------------------------------------------------------------------------------------
# The follow controller


class FollowController:
    """The follow laws around four PID loops, with :func:`limit_command` applied last.

    Parameters
    ----------
    control : ControlParams
    limits : LimitParams
    camera : GeometryParams
        Mount type, fixed-camera pitch and the person's height (for the aim point).
    """

    def __init__(self, control: ControlParams, limits: LimitParams, camera: GeometryParams) -> None:
        self.control, self.limits, self.camera = control, limits, camera
        c, lim = control, limits
        self.yaw = Pid(PidGains(c.yaw_kp, c.yaw_ki, c.yaw_kd, -lim.max_yaw_rate_rads,
                                lim.max_yaw_rate_rads, rate_limit=lim.max_yaw_accel_rads2,
                                wrap=True, max_dt_s=c.max_dt_s))
        self.distance = Pid(PidGains(c.distance_kp, c.distance_ki, c.distance_kd,
                                     -lim.max_horizontal_speed_mps, lim.max_horizontal_speed_mps,
                                     max_dt_s=c.max_dt_s))
        self.height = Pid(PidGains(c.height_kp, c.height_ki, 0.0, -lim.max_descent_rate_mps,
                                   lim.max_climb_rate_mps, max_dt_s=c.max_dt_s))
        self.gimbal = Pid(PidGains(c.gimbal_kp, c.gimbal_ki, 0.0, -lim.gimbal_max_rate_rads,
                                   lim.gimbal_max_rate_rads, max_dt_s=c.max_dt_s))
        self.prev: FollowCommand | None = None

    def reset(self) -> None:
        """Forget integrals and history (on engage and after a hold)."""
        for pid in (self.yaw, self.distance, self.height, self.gimbal):
            pid.reset()
        self.prev = None

    @property
    def fixed_camera(self) -> bool:
        return self.camera.mount == "fixed"

    def distance_setpoint_m(self, height_agl_m: float) -> float:
        """Horizontal distance to keep. With a fixed camera: where its axis (at level flight)
        meets the person's mid-height, so that distance keeps the target vertically centred."""
        d = self.control.follow_distance_m
        if not self.fixed_camera or not math.isfinite(height_agl_m):
            return d
        depression = -self.camera.fixed_pitch_rad
        if depression < math.radians(3.0):
            return d  # a camera looking at the horizon cannot set a distance
        aim = max(height_agl_m - 0.5 * self.camera.person_height_m, 0.0)
        return _clamp(aim / math.tan(depression), 1.0, 4.0 * d)

    def backoff_speed_limit_mps(self, too_close_m: float) -> float:
        """Largest speed away from the person (m/s) when ``too_close_m`` inside the set
        distance: the square-root law ``sqrt(2·a·e − (a/kp)²)`` (linear ``kp·e`` below
        ``e = a/kp²``) with ``a = brake_decel_mps2`` — the speed from which the vehicle stops
        exactly at the set distance (the shape of ArduPilot's position controller)."""
        c = self.control
        a, kp = c.brake_decel_mps2, c.distance_kp
        e = max(too_close_m, 0.0)
        if kp <= 0.0:
            return math.sqrt(2.0 * a * e)
        if e <= a / kp**2:
            return kp * e
        return math.sqrt(2.0 * a * e - (a / kp) ** 2)

    def behind_velocity(self, rel_ne_m, u_ne, target_vel_ne_mps, d_set_m: float) -> np.ndarray:
        """Sideways velocity (NE, m/s, across the line of sight ``u_ne``) toward the point
        ``d_set_m`` behind a moving person (against their velocity): ``behind_gain`` times
        the across-sight part of the way there, at most ``behind_max_mps``, faded in between
        ``behind_min_speed_mps`` and twice it, and only for a vehicle more than
        ``behind_deadband_rad`` round from behind (scaled by the part beyond it). From behind,
        a person who turns by less than 90° still moves away; from the side, a turn toward
        the vehicle closes in at their speed — faster than a 2.5 m/s² vehicle can back off.
        But dead behind, a person who starts or stops changes the distance at their full
        speed. Zero with ``behind_gain`` 0 (the default)."""
        c = self.control
        tv = np.asarray(target_vel_ne_mps, dtype=np.float64)
        speed = float(np.hypot(tv[0], tv[1]))
        lo = c.behind_min_speed_mps
        if not (c.behind_gain > 0.0 and speed > lo):
            return np.zeros(2)
        fade = min((speed - lo) / max(lo, 1e-6), 1.0)
        # how far round from behind the vehicle is: within behind_deadband_rad nothing moves it
        rel = np.asarray(rel_ne_m, dtype=np.float64)
        back = -tv / speed  # from the person toward the point behind them
        off = math.atan2(abs(float(back[0] * -rel[1] - back[1] * -rel[0])), float(back @ -rel))
        if not off > c.behind_deadband_rad:
            return np.zeros(2)
        fade *= (off - c.behind_deadband_rad) / off  # off > deadband ≥ 0 here
        # the way from the vehicle (−rel from the person) to the point behind the person
        way = rel + d_set_m * back
        u = np.asarray(u_ne, dtype=np.float64)
        across = way - float(way @ u) * u
        v = c.behind_gain * fade * across
        n = float(np.hypot(v[0], v[1]))
        if n > c.behind_max_mps:
            v *= c.behind_max_mps / n
        return v

    def approach_speed_limit_mps(self, dist_m: float, d_set_m: float, target_away_mps: float) -> float:
        """Largest speed toward the person (m/s) from which the vehicle can still stop
        ``brake_margin_m`` inside the set distance at ``brake_decel_mps2``, if the person
        (moving away at ``target_away_mps``) stops at the same rate:
        ``sqrt(2·a·max(d − (d_set − margin), 0) + max(v_t, 0)²)``."""
        c = self.control
        a = c.brake_decel_mps2
        room = max(dist_m - max(d_set_m - c.brake_margin_m, 1.0), 0.0)
        v_t = max(target_away_mps, 0.0) if math.isfinite(target_away_mps) else 0.0
        v = math.hypot(math.sqrt(2.0 * a * room), v_t)  # hypot: no overflow for huge v_t
        t_r = c.brake_reaction_s
        if t_r > 0.0 and v > v_t:
            # the vehicle only starts braking t_r after the command (its velocity loop and the
            # estimate's lag): the closing speed w = v − v_t also covers w·t_r of the room,
            # (v² − v_t²)/2a + (v − v_t)·t_r ≤ room  →  v = −a·t_r + √((a·t_r + v_t)² + 2·a·room)
            at = a * t_r
            v = max(-at + math.hypot(at + v_t, math.sqrt(2.0 * a * room)), v_t)
        return v

    def hold(self, vehicle: VehicleState, dt_s: float) -> FollowCommand:
        """Hover: zero velocity and yaw rate, gimbal where it is (through the limits)."""
        cmd = FollowCommand(gimbal_pitch_rad=math.nan)
        out = limit_command(cmd, vehicle, self.limits, self.prev, dt_s, self.control.fence_brake_s)
        self.prev = out
        return out

    def search(self, vehicle: VehicleState, heading_rad: float, dt_s: float,
               distance_m: float = math.nan) -> FollowCommand:
        """Hover and turn toward ``heading_rad`` (the search sweep's moving heading): no
        horizontal velocity, height held, the yaw loop on the heading (its rate limits apply),
        the camera tilted to where a person ``distance_m`` away would be (at least the set
        distance; NaN: the set distance). An unknown position or heading: hold."""
        pn, pe, _ = vehicle.pos_ned_m
        if not (math.isfinite(heading_rad) and math.isfinite(pn) and math.isfinite(pe)):
            return self.hold(vehicle, dt_s)
        d = self.distance_setpoint_m(vehicle.height_agl_m)
        if math.isfinite(distance_m):
            d = max(d, distance_m)
        aim = (pn + d * math.cos(heading_rad), pe + d * math.sin(heading_rad))
        return self.step(vehicle, aim, (0.0, 0.0), dt_s, bearing_ned_rad=heading_rad, hover=True)

    def step(
        self,
        vehicle: VehicleState,
        target_pos_ne_m,
        target_vel_ne_mps,
        dt_s: float,
        *,
        bearing_ned_rad: float = math.nan,
        elevation_ned_rad: float = math.nan,
        speed_scale: float = 1.0,
        hover: bool = False,
    ) -> FollowCommand:
        """Commands for one tick of following (FOLLOW) or coasting (COAST, ``speed_scale`` < 1).
        ``hover``: no horizontal velocity at all (HOLD, REACQUIRE) — the vehicle stays where it
        is, holds its height and keeps turning and tilting the camera toward the estimate, so
        that the person walking on behind an occluder is still in the picture when they
        reappear; the distance loop does not run (nothing winds up).

        Parameters
        ----------
        vehicle : VehicleState
        target_pos_ne_m, target_vel_ne_mps : (2,)
            The target's estimate at the time the command takes effect.
        dt_s : float
            Time since the previous step.
        bearing_ned_rad, elevation_ned_rad : float
            Azimuth and elevation of the box centre's ray in this frame (NaN when the target is
            not seen: the estimate is used instead — coasting turns toward the predicted bearing).
        speed_scale : float
            0..1 factor on the horizontal velocity (coasting slows down).
        """
        c = self.control
        tp = np.asarray(target_pos_ne_m, dtype=np.float64).reshape(2)
        tv = np.asarray(target_vel_ne_mps, dtype=np.float64).reshape(2)
        pn, pe, _ = vehicle.pos_ned_m
        if not (np.all(np.isfinite(tp)) and math.isfinite(pn) and math.isfinite(pe)
                and math.isfinite(vehicle.yaw_rad)):
            return self.hold(vehicle, dt_s)
        if not np.all(np.isfinite(tv)):
            tv = np.zeros(2)
        rel = tp - np.array([pn, pe])
        dist = float(np.hypot(rel[0], rel[1]))
        if not math.isfinite(dist):
            return self.hold(vehicle, dt_s)  # numbers too large to mean anything
        if dist > 0.05:
            u = rel / dist
        else:
            u = np.array([math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)])

        # yaw: face the target (the image bearing when seen, the predicted one otherwise)
        bearing = bearing_ned_rad if math.isfinite(bearing_ned_rad) else math.atan2(u[1], u[0])
        yaw_rate = self.yaw.step(bearing, vehicle.yaw_rad, dt_s)

        # distance along the line of sight + feed-forward of the target's velocity
        h = vehicle.height_agl_m
        d_set = self.distance_setpoint_m(h)
        if hover:
            v_h = np.zeros(2)
        else:
            v_los = self.distance.step(-d_set, -dist, dt_s)  # error = dist − d_set: positive → close in
            if v_los < 0.0:
                # backing away from a person who came too close: no faster than lets the vehicle
                # come to rest at the set distance (square-root shaping beyond the linear zone)
                v_los = -min(-v_los, self.backoff_speed_limit_mps(d_set - dist))
            ff = tv if c.lateral_feedforward else (tv @ u) * u
            v_h = u * v_los + c.feedforward_gain * ff + self.behind_velocity(rel, u, tv, d_set)
            # braking limit: never toward the person faster than it can stop before
            # d_set − margin should they stop (they need v_t²/2a themselves)
            v_max = self.approach_speed_limit_mps(dist, d_set, float(tv @ u))
            along = float(v_h @ u)
            if along > v_max:
                v_h = v_h - (along - v_max) * u
            v_h = v_h * _clamp(speed_scale, 0.0, 1.0)

        # height above ground
        if math.isfinite(h):
            h_set = _clamp(c.follow_height_m, self.limits.min_height_m, self.limits.max_height_m)
            climb = self.height.step(h_set, h, dt_s)
        else:
            climb = 0.0

        # gimbal: pitch rate toward the target's elevation, integrated onto the measured pitch
        gimbal = math.nan
        if not self.fixed_camera:
            aim_el = elevation_ned_rad
            if not math.isfinite(aim_el) and math.isfinite(h):
                aim_el = -math.atan2(h - 0.5 * self.camera.person_height_m, max(dist, 0.1))
            current = vehicle.gimbal_pitch_rad
            if not math.isfinite(current) and self.prev is not None:
                current = self.prev.gimbal_pitch_rad
            if math.isfinite(aim_el) and math.isfinite(current):
                rate = self.gimbal.step(aim_el, current, dt_s)
                step_s = min(dt_s, c.max_dt_s) if math.isfinite(dt_s) and dt_s > 0 else 0.0
                gimbal = current + rate * step_s
            elif math.isfinite(aim_el):
                gimbal = aim_el
        terms = {"yaw": self.yaw.terms, "distance": self.distance.terms,
                 "height": self.height.terms, "gimbal": self.gimbal.terms}
        raw = FollowCommand(float(v_h[0]), float(v_h[1]), -climb, yaw_rate, gimbal, 0.0, (), terms)
        out = limit_command(raw, vehicle, self.limits, self.prev, dt_s, c.fence_brake_s)
        self.prev = out
        return out
