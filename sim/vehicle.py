"""Kinematic multicopter and camera gimbal, as an autopilot's controllers make them move.

The multicopter is not a rigid-body simulation. It is what a velocity-controlled
multicopter looks like from outside: the autopilot's velocity loop makes the velocity
follow its setpoint like a first-order lag, within acceleration, speed and tilt limits;
the attitude is whatever tilt the thrust must have to produce that acceleration against
gravity and air drag, so the camera tilts when the vehicle accelerates, brakes or leans
into the wind. A position-hold law (proportional, like PX4's ``MPC_XY_P``/``MPC_Z_P``)
on top gives hover, loiter, take-off, landing and return-to-launch; the fake autopilot in
``sim.autopilot`` composes those from :class:`MulticopterCommand`.

Frames and conventions (ARCHITECTURE.md): world NED in metres with the ground at
``z = 0`` (so height above ground is ``-z``), body FRD, attitude as ZYX Euler angles
(yaw, then pitch, then roll) of the body w.r.t. NED, radians, seconds.

Model, per step of length ``dt`` (all vectors NED):

* velocity setpoint ``v_sp`` per axis = feed-forward velocity (0 where not given)
  ``+ K_p (p_sp - p)`` where a position target is given; clipped to the horizontal
  speed (norm) and climb/descent limits;
* reference velocity ``v_ref`` follows ``v_sp`` as a first-order lag with time constant
  ``tau`` (exact discretisation ``v_sp + (v_ref - v_sp) exp(-dt/tau)``); the implied
  acceleration is clipped to the acceleration limits and to the tilt cone;
* gusts: the wind ``w(t)`` (mean + seeded sum of sinusoids, a function of time only) pushes
  the vehicle through linear drag ``c_d`` while the velocity loop pulls back with rate
  ``1/tau``: ``dd/dt = c_d (w_gust - d) - d / tau``; the actual velocity is
  ``v = v_ref + d``. The mean wind is rejected (the loop's integrator) and only shows as
  tilt;
* specific thrust ``f = a - g e_z + c_d (v - w)``; the body z axis (down) points along
  ``-f``, which with the yaw gives roll and pitch; roll/pitch then follow that tilt with
  the attitude time constant;
* yaw rate follows its setpoint (or a P law on the yaw error) as a first-order lag,
  clipped to the yaw-rate limit;
* the ground (z = 0) is never penetrated: touching it while descending (or within
  ``ground_contact_m`` of it while not climbing) lands the vehicle, which then sits level
  and still until it is told to climb with the motors on.

Default parameters are PX4 multicopter defaults where PX4 has one (named in each field);
the model's own constants (drag, attitude lag) are our estimates, marked as such.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = [
    "G_MPS2",
    "VehicleModelError",
    "WindParams",
    "MulticopterParams",
    "MulticopterState",
    "MulticopterCommand",
    "Multicopter",
    "step",
    "wind_ned_mps",
    "GimbalParams",
    "GimbalState",
    "GimbalCommand",
    "Gimbal",
    "step_gimbal",
    "euler_to_rotation",
    "camera_rotation_ned",
    "tilt_rad",
]

#: Standard gravity (m/s²).
G_MPS2 = 9.80665

_TWO_PI = 2.0 * math.pi
_MAX_DT_S = 1.0
_GUST_COMPONENTS = 12


class VehicleModelError(ValueError):
    """Bad parameters, command, state or time step given to the vehicle or gimbal model."""


def _wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


def _check_dt(dt_s: float) -> float:
    dt_s = float(dt_s)
    if not (math.isfinite(dt_s) and 0.0 < dt_s <= _MAX_DT_S):
        raise VehicleModelError(f"time step dt_s must be in (0, {_MAX_DT_S}] s, got {dt_s!r}")
    return dt_s


def _vec3(value: Any, name: str, *, allow_nan: bool) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise VehicleModelError(f"{name} must be 3 numbers, got {value!r}") from exc
    if arr.shape != (3,):
        raise VehicleModelError(f"{name} must have shape (3,), got shape {arr.shape}")
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        what = "finite or NaN" if allow_nan else "finite"
        raise VehicleModelError(f"{name} must be {what}, got {arr.tolist()}")
    return arr


def _check_fields(obj: Any, positive: tuple[str, ...], non_negative: tuple[str, ...]) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if kind in ("float", "int") and (isinstance(value, bool) or not isinstance(value, float | int)):
            raise VehicleModelError(f"{type(obj).__name__}.{f.name} must be a number, got {value!r}")
        if kind == "int" and not isinstance(value, int):
            raise VehicleModelError(f"{type(obj).__name__}.{f.name} must be an integer, got {value!r}")
        if kind == "bool" and not isinstance(value, bool):
            raise VehicleModelError(f"{type(obj).__name__}.{f.name} must be true or false, got {value!r}")
        if isinstance(value, float | int) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise VehicleModelError(f"{type(obj).__name__}.{f.name} must be finite, got {value!r}")
    for name in positive:
        if not getattr(obj, name) > 0.0:
            raise VehicleModelError(
                f"{type(obj).__name__}.{name} must be > 0, got {getattr(obj, name)!r}"
            )
    for name in non_negative:
        if not getattr(obj, name) >= 0.0:
            raise VehicleModelError(
                f"{type(obj).__name__}.{name} must be >= 0, got {getattr(obj, name)!r}"
            )


def _from_mapping(cls: Any, values: Any, nested: dict[str, Any] | None = None) -> Any:
    """Build a params dataclass from a mapping (e.g. a TOML table).

    Keys are the field names; a field in radians may instead be given in degrees with the
    ``_deg``/``_degs`` suffix (``max_tilt_deg = 35``), as configuration files are written in
    degrees. Unknown keys are an error that names them.
    """
    if not hasattr(values, "items"):
        raise VehicleModelError(f"{cls.__name__} needs a table of values, got {values!r}")
    names = {f.name for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    unknown = []
    for key, value in values.items():
        if key in names:
            target, convert = key, None
        elif key.endswith("_deg") and key[:-4] + "_rad" in names:
            target, convert = key[:-4] + "_rad", math.radians
        elif key.endswith("_degs") and key[:-5] + "_rads" in names:
            target, convert = key[:-5] + "_rads", math.radians
        else:
            unknown.append(key)
            continue
        if target in kwargs:
            raise VehicleModelError(f"{cls.__name__}: {target} given twice ({key})")
        if nested and target in nested and value is not None:
            value = nested[target].from_mapping(value)
        elif convert is not None:
            value = convert(float(value))
        kwargs[target] = value
    if unknown:
        raise VehicleModelError(
            f"unknown {cls.__name__} key(s): {', '.join(sorted(unknown))}; known: {', '.join(sorted(names))}")
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise VehicleModelError(f"{cls.__name__}: {exc}") from None


# --------------------------------------------------------------------------- wind


@dataclass(frozen=True)
class WindParams:
    """Wind: a steady mean plus seeded, smooth gusts.

    The gust is a sum of sinusoids with seeded random frequencies and phases, so the
    wind is a pure function of time: the same seed gives the same wind whatever the
    simulation step.
    """

    #: Mean wind velocity (m/s, NED: the direction the air moves *to*). Default calm.
    mean_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Standard deviation of the horizontal gust velocity per axis (m/s, 0..10).
    #: 0 = no gusts. Our choice; ~1 m/s is a breezy day.
    gust_std_mps: float = 0.0
    #: Standard deviation of the vertical gust velocity (m/s, 0..5).
    gust_vertical_std_mps: float = 0.0
    #: Typical gust period (s, > 0): component frequencies are spread log-uniformly over
    #: 0.1/period .. 2/period.
    gust_period_s: float = 4.0
    #: Seed of the gust's frequencies and phases.
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean_ned_mps", tuple(float(v) for v in self.mean_ned_mps))
        if len(self.mean_ned_mps) != 3 or not all(math.isfinite(v) for v in self.mean_ned_mps):
            raise VehicleModelError(f"WindParams.mean_ned_mps must be 3 finite numbers, got {self.mean_ned_mps!r}")
        _check_fields(self, ("gust_period_s",), ("gust_std_mps", "gust_vertical_std_mps"))

    @classmethod
    def from_mapping(cls, values: Any) -> WindParams:
        """From a configuration table; unknown keys raise :class:`VehicleModelError`."""
        return _from_mapping(cls, values)

    @property
    def has_gusts(self) -> bool:
        return self.gust_std_mps > 0.0 or self.gust_vertical_std_mps > 0.0


@functools.lru_cache(maxsize=64)
def _gust_table(seed: int, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular frequencies (rad/s) and phases (rad), each (3, N), for one seed."""
    rng = np.random.default_rng(seed)
    freq_hz = np.exp(rng.uniform(math.log(0.1 / period_s), math.log(2.0 / period_s), (3, _GUST_COMPONENTS)))
    phase = rng.uniform(0.0, _TWO_PI, (3, _GUST_COMPONENTS))
    return _TWO_PI * freq_hz, phase


def _gust_ned_mps(wind: WindParams, t_s: float) -> np.ndarray:
    if not wind.has_gusts:
        return np.zeros(3)
    omega, phase = _gust_table(wind.seed, wind.gust_period_s)
    # Each sinusoid of amplitude A has variance A²/2; N of them give std A sqrt(N/2).
    unit = np.sin(omega * t_s + phase).sum(axis=1) * math.sqrt(2.0 / _GUST_COMPONENTS)
    std = np.array([wind.gust_std_mps, wind.gust_std_mps, wind.gust_vertical_std_mps])
    return unit * std


def wind_ned_mps(wind: WindParams | None, t_s: float) -> np.ndarray:
    """Wind velocity at time ``t_s``: mean + gust, shape (3,), m/s NED."""
    if wind is None:
        return np.zeros(3)
    return np.asarray(wind.mean_ned_mps) + _gust_ned_mps(wind, t_s)


# --------------------------------------------------------------------------- multicopter


@dataclass(frozen=True)
class MulticopterParams:
    """Limits and time constants of the kinematic multicopter (one frozen set per vehicle)."""

    #: Horizontal velocity time constant (s, 0.05..5). PX4 ``MPC_XY_VEL_P_ACC`` = 1.8
    #: (m/s² per m/s) gives a first-order velocity loop with tau = 1/1.8 ≈ 0.56 s.
    tau_xy_s: float = 1.0 / 1.8
    #: Vertical velocity time constant (s, 0.05..5). PX4 ``MPC_Z_VEL_P_ACC`` = 4.0 → 0.25 s.
    tau_z_s: float = 1.0 / 4.0
    #: Maximum horizontal speed (m/s, 0..20). PX4 ``MPC_XY_VEL_MAX`` = 12.
    max_speed_xy_mps: float = 12.0
    #: Maximum climb rate (m/s, 0.5..8). PX4 ``MPC_Z_VEL_MAX_UP`` = 3.
    max_speed_up_mps: float = 3.0
    #: Maximum descent rate (m/s, 0.5..4). PX4 ``MPC_Z_VEL_MAX_DN`` = 1.5.
    max_speed_down_mps: float = 1.5
    #: Maximum horizontal acceleration (m/s², 0.5..15). PX4 ``MPC_ACC_HOR_MAX`` = 5.
    max_accel_xy_mps2: float = 5.0
    #: Maximum upward acceleration (m/s², 0.5..15). PX4 ``MPC_ACC_UP_MAX`` = 4.
    max_accel_up_mps2: float = 4.0
    #: Maximum downward acceleration (m/s², 0.5..9). PX4 ``MPC_ACC_DOWN_MAX`` = 3.
    max_accel_down_mps2: float = 3.0
    #: Maximum tilt of the thrust axis from vertical (rad, 0.1..1.4). PX4
    #: ``MPC_TILTMAX_AIR`` = 45°.
    max_tilt_rad: float = math.radians(45.0)
    #: Roll/pitch time constant: how fast the attitude reaches the tilt the acceleration
    #: needs (s, 0.01..1). Our estimate for a 0.5–2 kg quadrotor's attitude loop.
    tau_attitude_s: float = 0.08
    #: Yaw-rate time constant (s, 0.01..2). Our estimate.
    tau_yaw_s: float = 0.15
    #: Maximum yaw rate (rad/s, 0.1..10). PX4 ``MPC_YAWRAUTO_MAX`` = 45°/s.
    max_yaw_rate_rads: float = math.radians(45.0)
    #: Yaw-angle gain when a heading is commanded (1/s, 0.1..10). PX4 ``MC_YAW_P`` = 2.8.
    yaw_p_per_s: float = 2.8
    #: Horizontal position gain (1/s, 0..2). PX4 ``MPC_XY_P`` = 0.95.
    pos_p_xy_per_s: float = 0.95
    #: Vertical position gain (1/s, 0..1.5). PX4 ``MPC_Z_P`` = 1.0.
    pos_p_z_per_s: float = 1.0
    #: Linear drag per unit mass (1/s, 0..2): a 5 m/s airspeed needs a tilt of
    #: atan(5 c_d / g) ≈ 7° at 0.25. Our estimate for a small quadrotor.
    drag_per_s: float = 0.25
    #: Height below which a vehicle that is not climbing counts as touching down (m,
    #: 0..0.5). Our choice (a land detector's threshold).
    ground_contact_m: float = 0.02
    #: Wind acting on the vehicle; None = calm air.
    wind: WindParams | None = None

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=(
                "tau_xy_s", "tau_z_s", "max_speed_xy_mps", "max_speed_up_mps",
                "max_speed_down_mps", "max_accel_xy_mps2", "max_accel_up_mps2",
                "max_accel_down_mps2", "max_tilt_rad", "tau_attitude_s", "tau_yaw_s",
                "max_yaw_rate_rads", "yaw_p_per_s",
            ),
            non_negative=("pos_p_xy_per_s", "pos_p_z_per_s", "drag_per_s", "ground_contact_m"),
        )
        if not self.max_tilt_rad < math.radians(85.0):
            raise VehicleModelError(f"MulticopterParams.max_tilt_rad must be < 85°, got {self.max_tilt_rad!r}")
        if self.max_accel_down_mps2 >= G_MPS2:
            raise VehicleModelError(
                f"MulticopterParams.max_accel_down_mps2 must be below g ({G_MPS2} m/s²), "
                f"got {self.max_accel_down_mps2!r}"
            )
        if self.wind is not None and not isinstance(self.wind, WindParams):
            raise VehicleModelError(f"MulticopterParams.wind must be WindParams or None, got {self.wind!r}")

    @classmethod
    def from_mapping(cls, values: Any) -> MulticopterParams:
        """From a configuration table (``wind`` as a nested table; ``*_deg`` accepted for
        angles); unknown keys raise :class:`VehicleModelError` naming them."""
        return _from_mapping(cls, values, nested={"wind": WindParams})


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields, not states
class MulticopterState:
    """The vehicle at one instant. Arrays are float64 and must not be modified in place.

    Attributes
    ----------
    t_s : float
        Simulation time (s).
    position_ned_m : ndarray, shape (3,)
        Position (m, NED); the ground is at z = 0, z < 0 above it.
    velocity_ned_mps : ndarray, shape (3,)
        Velocity over ground (m/s, NED).
    accel_ned_mps2 : ndarray, shape (3,)
        Acceleration over the last step (m/s², NED).
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles of body FRD w.r.t. NED (rad); yaw in [-pi, pi).
    roll_rate_rads, pitch_rate_rads, yaw_rate_rads : float
        Time derivatives of the Euler angles (rad/s).
    landed : bool
        On the ground and not climbing.
    motors_on : bool
        Whether the last command had the motors running.
    gust_offset_ned_mps : ndarray, shape (3,)
        Part of the velocity that gusts pushed in and the controller has not yet removed
        (m/s, NED); ``velocity_ned_mps`` includes it.
    """

    t_s: float = 0.0
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    roll_rate_rads: float = 0.0
    pitch_rate_rads: float = 0.0
    yaw_rate_rads: float = 0.0
    landed: bool = True
    motors_on: bool = False
    gust_offset_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def on_ground(cls, north_m: float = 0.0, east_m: float = 0.0, yaw_rad: float = 0.0,
                  t_s: float = 0.0) -> MulticopterState:
        """A vehicle standing still on the ground, motors off."""
        return cls(t_s=float(t_s), position_ned_m=np.array([north_m, east_m, 0.0], dtype=np.float64),
                   yaw_rad=_wrap_pi(float(yaw_rad)))

    @classmethod
    def hovering(cls, position_ned_m: Any, yaw_rad: float = 0.0, t_s: float = 0.0) -> MulticopterState:
        """A vehicle hovering still at ``position_ned_m`` (which must be above ground)."""
        pos = _vec3(position_ned_m, "position_ned_m", allow_nan=False)
        if pos[2] >= 0.0:
            raise VehicleModelError(f"a hovering vehicle must be above ground (z < 0), got z = {pos[2]}")
        return cls(t_s=float(t_s), position_ned_m=pos, yaw_rad=_wrap_pi(float(yaw_rad)),
                   landed=False, motors_on=True)

    @property
    def height_m(self) -> float:
        """Height above the ground (m)."""
        return -float(self.position_ned_m[2])


@dataclass(frozen=True, eq=False)  # holds arrays
class MulticopterCommand:
    """What the autopilot's controllers are asked to do during one step.

    Per axis: a finite ``position_ned_m`` component is held by the position gain, a finite
    ``velocity_ned_mps`` component is a velocity setpoint (feed-forward if the position is
    also given); NaN in both means "stop on that axis" (zero velocity). Yaw: a finite
    ``yaw_rad`` is a heading to turn to; else a finite ``yaw_rate_rads`` is a rate; else
    the heading is held. The ``speed_limit_*`` fields lower the vehicle's limits for this
    command (NaN = the vehicle's own), as an autopilot does for take-off, landing or RTL.
    ``motors_on=False`` cuts thrust: a landed vehicle stays put, a flying one falls.
    """

    position_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    velocity_ned_mps: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rad: float = math.nan
    yaw_rate_rads: float = math.nan
    speed_limit_xy_mps: float = math.nan
    speed_limit_up_mps: float = math.nan
    speed_limit_down_mps: float = math.nan
    motors_on: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ned_m", _vec3(self.position_ned_m, "position_ned_m", allow_nan=True))
        object.__setattr__(self, "velocity_ned_mps", _vec3(self.velocity_ned_mps, "velocity_ned_mps", allow_nan=True))
        for name in ("yaw_rad", "yaw_rate_rads", "speed_limit_xy_mps", "speed_limit_up_mps",
                     "speed_limit_down_mps"):
            value = float(getattr(self, name))
            if math.isinf(value):
                raise VehicleModelError(f"MulticopterCommand.{name} must be finite or NaN, got {value!r}")
            if name.startswith("speed_limit") and value < 0.0:
                raise VehicleModelError(f"MulticopterCommand.{name} must be >= 0, got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def velocity(cls, velocity_ned_mps: Any, yaw_rate_rads: float = 0.0) -> MulticopterCommand:
        """Fly at ``velocity_ned_mps`` (m/s, NED) turning at ``yaw_rate_rads``."""
        return cls(velocity_ned_mps=velocity_ned_mps, yaw_rate_rads=yaw_rate_rads)

    @classmethod
    def hold(cls, position_ned_m: Any, yaw_rad: float = math.nan, *,
             speed_limit_xy_mps: float = math.nan, speed_limit_up_mps: float = math.nan,
             speed_limit_down_mps: float = math.nan) -> MulticopterCommand:
        """Go to and hold ``position_ned_m`` (NaN components: stop on that axis)."""
        return cls(position_ned_m=position_ned_m, yaw_rad=yaw_rad,
                   speed_limit_xy_mps=speed_limit_xy_mps, speed_limit_up_mps=speed_limit_up_mps,
                   speed_limit_down_mps=speed_limit_down_mps)

    @classmethod
    def takeoff(cls, north_m: float, east_m: float, height_m: float, climb_mps: float,
                yaw_rad: float = math.nan) -> MulticopterCommand:
        """Climb vertically to ``height_m`` above ground at most at ``climb_mps``, then hold."""
        if not (math.isfinite(height_m) and height_m > 0.0):
            raise VehicleModelError(f"take-off height must be > 0 m, got {height_m!r}")
        return cls.hold([north_m, east_m, -height_m], yaw_rad, speed_limit_up_mps=climb_mps)

    @classmethod
    def land(cls, north_m: float, east_m: float, descent_mps: float,
             yaw_rad: float = math.nan) -> MulticopterCommand:
        """Descend at ``descent_mps`` holding north/east until touch-down."""
        if not (math.isfinite(descent_mps) and descent_mps > 0.0):
            raise VehicleModelError(f"descent rate must be > 0 m/s, got {descent_mps!r}")
        return cls(position_ned_m=[north_m, east_m, math.nan],
                   velocity_ned_mps=[math.nan, math.nan, descent_mps], yaw_rad=yaw_rad)

    @classmethod
    def idle(cls) -> MulticopterCommand:
        """Motors off."""
        return cls(motors_on=False)


def _limit(value: float, vehicle_max: float) -> float:
    return vehicle_max if math.isnan(value) else min(value, vehicle_max)


def _velocity_setpoint(state: MulticopterState, cmd: MulticopterCommand,
                       params: MulticopterParams) -> list[float]:
    """Velocity setpoint (m/s, NED) as 3 floats: feed-forward + position gain, then the
    horizontal-speed and climb/descent limits."""
    v_sp = [0.0 if math.isnan(v) else v for v in cmd.velocity_ned_mps.tolist()]
    target = cmd.position_ned_m.tolist()
    here = state.position_ned_m.tolist()
    gains = (params.pos_p_xy_per_s, params.pos_p_xy_per_s, params.pos_p_z_per_s)
    for i in range(3):
        err = target[i] - here[i]
        if not math.isnan(err):
            v_sp[i] += gains[i] * err
    limit_xy = _limit(cmd.speed_limit_xy_mps, params.max_speed_xy_mps)
    speed_xy = math.hypot(v_sp[0], v_sp[1])
    if speed_xy > limit_xy:
        k = limit_xy / speed_xy
        v_sp[0] *= k
        v_sp[1] *= k
    v_sp[2] = min(max(v_sp[2], -_limit(cmd.speed_limit_up_mps, params.max_speed_up_mps)),
                  _limit(cmd.speed_limit_down_mps, params.max_speed_down_mps))
    return v_sp


def _tilt_from_thrust(f, yaw_rad: float, max_tilt_rad: float) -> tuple[float, float]:
    """Roll and pitch (rad) whose body z axis points along ``-f`` (3 numbers) at heading
    ``yaw_rad``, with the thrust axis clipped to the tilt cone (as the attitude setpoint is)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fx = c * f[0] + s * f[1]      # forward component in the heading frame
    fy = -s * f[0] + c * f[1]     # right component
    f_xy_max = max(-f[2], 0.0) * math.tan(max_tilt_rad)
    f_xy = math.hypot(fx, fy)
    if f_xy > f_xy_max:
        fx, fy = fx * f_xy_max / f_xy, fy * f_xy_max / f_xy
    norm = math.sqrt(fx * fx + fy * fy + f[2] * f[2])
    if norm < 1e-9:
        return 0.0, 0.0
    roll = math.asin(max(-1.0, min(1.0, fy / norm)))
    pitch = math.atan2(-fx, -f[2])
    return roll, pitch


def tilt_rad(roll_rad: float, pitch_rad: float) -> float:
    """Angle between the body z axis and the vertical (rad) for ZYX roll and pitch."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad))))


def _wind3(wind: WindParams | None, t_s: float) -> list[float]:
    """:func:`wind_ned_mps` as 3 floats (0.0 in calm air)."""
    if wind is None:
        return [0.0, 0.0, 0.0]
    return wind_ned_mps(wind, t_s).tolist()


def step(state: MulticopterState, command: MulticopterCommand, params: MulticopterParams,
         dt_s: float) -> MulticopterState:
    """Advance the multicopter by ``dt_s`` seconds under ``command`` (pure function).

    Parameters
    ----------
    state : MulticopterState
        The vehicle now.
    command : MulticopterCommand
        What the controllers do during the step.
    params : MulticopterParams
        Limits and time constants.
    dt_s : float
        Step length (s), in (0, 1].

    Returns
    -------
    MulticopterState
        The vehicle at ``state.t_s + dt_s``. See the module docstring for the equations.

    Notes
    -----
    The 3-vectors are worked on as Python floats, component by component: numpy's per-call
    cost dominated on arrays of 3 (≈ 6 steps a frame in the lock-step simulator). Every
    component is the same IEEE double expression in the same order as the array code it
    replaced (element-wise +, −, ×, ÷; the gusts' sums and exponentials still in numpy), so
    the states are bit for bit the same; ``tests/test_sim_vehicle_floats.py`` keeps the array
    version as the oracle.
    """
    dt = _check_dt(dt_s)
    t_new = state.t_s + dt
    g = G_MPS2
    wind_now = _wind3(params.wind, state.t_s)

    v_old = state.velocity_ned_mps.tolist()
    d_old = state.gust_offset_ned_mps.tolist()
    v_ref_old = [v_old[i] - d_old[i] for i in range(3)]
    drag_k = params.drag_per_s

    if not command.motors_on:
        if state.landed:
            return _landed(state, state, t_new, dt, motors_on=False)
        # Free fall with drag; nothing is controlled.
        accel = [(0.0 - drag_k * (v_old[0] - wind_now[0])),
                 (0.0 - drag_k * (v_old[1] - wind_now[1])),
                 (g - drag_k * (v_old[2] - wind_now[2]))]
        return _integrate(state, t_new, dt, accel, [v_old[i] + accel[i] * dt for i in range(3)],
                          [0.0, 0.0, 0.0], state.roll_rad, state.pitch_rad, state.yaw_rate_rads,
                          params, motors_on=False)

    v_sp = _velocity_setpoint(state, command, params)
    if state.landed and v_sp[2] >= 0.0:
        # Motors idle on the ground: nothing moves until a climb is commanded.
        return _landed(state, state, t_new, dt, motors_on=True)

    # First-order lag of the reference velocity (exact for the unconstrained case).
    e_xy = math.exp(-dt / params.tau_xy_s)
    decay = (e_xy, e_xy, math.exp(-dt / params.tau_z_s))
    a = [((v_sp[i] + (v_ref_old[i] - v_sp[i]) * decay[i]) - v_ref_old[i]) / dt for i in range(3)]
    a_xy = math.hypot(a[0], a[1])
    if a_xy > params.max_accel_xy_mps2:
        k = params.max_accel_xy_mps2 / a_xy
        a[0] *= k
        a[1] *= k
    a[2] = min(max(a[2], -params.max_accel_up_mps2), params.max_accel_down_mps2)
    # Tilt cone: the horizontal specific thrust may be at most tan(max_tilt) times the
    # vertical one; keep the drag part and give up acceleration first.
    drag = [drag_k * (v_old[i] - wind_now[i]) for i in range(3)]
    f = [(a[0] - 0.0) + drag[0], (a[1] - 0.0) + drag[1], (a[2] - g) + drag[2]]
    f_xy = math.hypot(f[0], f[1])
    f_xy_max = max(-f[2], 0.0) * math.tan(params.max_tilt_rad)
    if f_xy > f_xy_max:
        k = f_xy_max / f_xy
        for i in (0, 1):
            f[i] *= k
            a[i] = f[i] - drag[i]
    v_ref_new = [v_ref_old[i] + a[i] * dt for i in range(3)]

    # Gust offset: pushed by drag on the gust, pulled back by the velocity loop.
    if params.wind is not None and params.wind.has_gusts:
        gust = _gust_ned_mps(params.wind, state.t_s)
        rate = params.drag_per_s + 1.0 / np.array([params.tau_xy_s, params.tau_xy_s, params.tau_z_s])
        target = params.drag_per_s * gust / rate
        d_new = (target + (np.array(d_old) - target) * np.exp(-rate * dt)).tolist()
    else:
        d_new = [0.0, 0.0, 0.0]
    v_new = [v_ref_new[i] + d_new[i] for i in range(3)]
    accel = [(v_new[i] - v_old[i]) / dt for i in range(3)]

    wind_new = _wind3(params.wind, t_new)
    gz = (0.0, 0.0, g)
    f_thrust = [(accel[i] - gz[i]) + drag_k * (v_new[i] - wind_new[i]) for i in range(3)]
    roll_target, pitch_target = _tilt_from_thrust(f_thrust, state.yaw_rad, params.max_tilt_rad)
    k_att = 1.0 - math.exp(-dt / params.tau_attitude_s)
    roll = state.roll_rad + (roll_target - state.roll_rad) * k_att
    pitch = state.pitch_rad + (pitch_target - state.pitch_rad) * k_att

    if math.isfinite(command.yaw_rad):
        rate_sp = params.yaw_p_per_s * _wrap_pi(command.yaw_rad - state.yaw_rad)
    elif math.isfinite(command.yaw_rate_rads):
        rate_sp = command.yaw_rate_rads
    else:
        rate_sp = 0.0
    rate_sp = min(max(rate_sp, -params.max_yaw_rate_rads), params.max_yaw_rate_rads)
    yaw_rate = rate_sp + (state.yaw_rate_rads - rate_sp) * math.exp(-dt / params.tau_yaw_s)

    new = _integrate(state, t_new, dt, accel, v_new, d_new, roll, pitch, yaw_rate, params,
                     motors_on=True)
    # Touch-down: at the ground while descending, or hovering within the contact height
    # without being asked to climb.
    if new.position_ned_m[2] >= -params.ground_contact_m and v_new[2] >= 0.0 and v_sp[2] >= 0.0:
        return _landed(new, state, t_new, dt, motors_on=True)
    return new


def _integrate(state: MulticopterState, t_new: float, dt: float, accel: list[float],
               v_new: list[float], d_new: list[float], roll: float, pitch: float,
               yaw_rate: float, params: MulticopterParams, *, motors_on: bool) -> MulticopterState:
    p_old = state.position_ned_m.tolist()
    v_old = state.velocity_ned_mps.tolist()
    pos = [p_old[i] + 0.5 * (v_old[i] + v_new[i]) * dt for i in range(3)]
    if pos[2] >= 0.0:
        # The ground stops the vehicle: no penetration, no bounce.
        pos[2] = 0.0
        v_new = [v_new[0], v_new[1], min(v_new[2], 0.0)]
    yaw = _wrap_pi(state.yaw_rad + 0.5 * (state.yaw_rate_rads + yaw_rate) * dt)
    airborne = pos[2] < 0.0 or v_new[2] < 0.0
    new = MulticopterState(
        t_s=t_new, position_ned_m=np.array(pos), velocity_ned_mps=np.array(v_new),
        accel_ned_mps2=np.array(accel),
        roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
        roll_rate_rads=(roll - state.roll_rad) / dt, pitch_rate_rads=(pitch - state.pitch_rad) / dt,
        yaw_rate_rads=yaw_rate, landed=False, motors_on=motors_on,
        gust_offset_ned_mps=np.array(d_new),
    )
    if not airborne:
        return _landed(new, state, t_new, dt, motors_on=motors_on)
    return new


def _landed(where: MulticopterState, previous: MulticopterState, t_new: float, dt: float, *,
            motors_on: bool) -> MulticopterState:
    """The vehicle at rest on the ground at ``where``'s north/east and heading;
    ``previous`` is the state one step (``dt``) earlier, for the rates."""
    pos = where.position_ned_m.copy()
    pos[2] = 0.0
    return MulticopterState(
        t_s=t_new, position_ned_m=pos, velocity_ned_mps=np.zeros(3),
        accel_ned_mps2=-previous.velocity_ned_mps / dt,
        roll_rad=0.0, pitch_rad=0.0, yaw_rad=where.yaw_rad,
        roll_rate_rads=-previous.roll_rad / dt, pitch_rate_rads=-previous.pitch_rad / dt,
        yaw_rate_rads=0.0, landed=True, motors_on=motors_on, gust_offset_ned_mps=np.zeros(3),
    )


class Multicopter:
    """Thin stateful wrapper around :func:`step`.

    Parameters
    ----------
    params : MulticopterParams, optional
        Defaults to PX4-like defaults.
    state : MulticopterState, optional
        Defaults to standing on the ground at the origin, facing north.
    """

    def __init__(self, params: MulticopterParams | None = None,
                 state: MulticopterState | None = None) -> None:
        self.params = params if params is not None else MulticopterParams()
        self.state = state if state is not None else MulticopterState.on_ground()

    def step(self, command: MulticopterCommand, dt_s: float) -> MulticopterState:
        """Advance by ``dt_s`` under ``command``; returns (and keeps) the new state."""
        self.state = step(self.state, command, self.params, dt_s)
        return self.state


# --------------------------------------------------------------------------- gimbal


@dataclass(frozen=True)
class GimbalParams:
    """A camera gimbal (pitch, optional yaw) with angle and rate limits, or a fixed mount.

    A stabilised gimbal holds its pitch w.r.t. the horizon and levels roll, as gimbal
    protocol v2 reports it; a fixed mount (``fixed=True``) keeps the camera at
    ``fixed_pitch_rad`` w.r.t. the body, so it tilts with the vehicle.
    """

    #: Lowest pitch (rad, -pi/2..0; negative looks down). Typical 3-axis gimbal: -90°.
    pitch_min_rad: float = -math.pi / 2.0
    #: Highest pitch (rad, 0..pi/2). Typical: +30°.
    pitch_max_rad: float = math.radians(30.0)
    #: Maximum pitch rate (rad/s, > 0). Typical consumer gimbal: 90°/s.
    pitch_rate_max_rads: float = math.radians(90.0)
    #: Whether the gimbal has a yaw axis (else yaw is always 0 w.r.t. the body).
    has_yaw: bool = False
    #: Yaw limits relative to the body (rad, -pi..pi).
    yaw_min_rad: float = -math.pi
    yaw_max_rad: float = math.pi
    #: Maximum yaw rate (rad/s, > 0). Typical: 120°/s.
    yaw_rate_max_rads: float = math.radians(120.0)
    #: Angle-tracking time constant (s, > 0). Our estimate.
    tau_s: float = 0.05
    #: Fixed mount: the camera is bolted to the body at ``fixed_pitch_rad``.
    fixed: bool = False
    #: Mount pitch of a fixed camera w.r.t. the body (rad, -pi/2..pi/2).
    fixed_pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_fields(self, ("pitch_rate_max_rads", "yaw_rate_max_rads", "tau_s"), ())
        if not -math.pi / 2.0 - 1e-12 <= self.pitch_min_rad <= self.pitch_max_rad <= math.pi / 2.0 + 1e-12:
            raise VehicleModelError(
                f"GimbalParams pitch limits must satisfy -pi/2 <= min <= max <= pi/2, "
                f"got [{self.pitch_min_rad}, {self.pitch_max_rad}]"
            )
        if not -math.pi - 1e-12 <= self.yaw_min_rad <= self.yaw_max_rad <= math.pi + 1e-12:
            raise VehicleModelError(
                f"GimbalParams yaw limits must satisfy -pi <= min <= max <= pi, "
                f"got [{self.yaw_min_rad}, {self.yaw_max_rad}]"
            )
        if abs(self.fixed_pitch_rad) > math.pi / 2.0:
            raise VehicleModelError(f"GimbalParams.fixed_pitch_rad must be within ±pi/2, got {self.fixed_pitch_rad}")

    @classmethod
    def from_mapping(cls, values: Any) -> GimbalParams:
        """From a configuration table (``*_deg`` accepted for angles); unknown keys raise."""
        return _from_mapping(cls, values)

    @classmethod
    def fixed_mount(cls, pitch_rad: float) -> GimbalParams:
        """A camera bolted to the body at ``pitch_rad`` (negative looks down)."""
        return cls(fixed=True, fixed_pitch_rad=pitch_rad, pitch_min_rad=pitch_rad,
                   pitch_max_rad=pitch_rad)

    @property
    def stabilized(self) -> bool:
        return not self.fixed


@dataclass(frozen=True)
class GimbalState:
    """Gimbal angles: ``pitch_rad`` (negative looking down; w.r.t. the horizon when
    stabilised, w.r.t. the body for a fixed mount) and ``yaw_rad`` (w.r.t. the body),
    with their rates (rad/s)."""

    t_s: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    pitch_rate_rads: float = 0.0
    yaw_rate_rads: float = 0.0

    @classmethod
    def initial(cls, params: GimbalParams, t_s: float = 0.0) -> GimbalState:
        """At rest, level (or at the mount angle), inside the limits."""
        pitch = params.fixed_pitch_rad if params.fixed else min(max(0.0, params.pitch_min_rad), params.pitch_max_rad)
        return cls(t_s=t_s, pitch_rad=pitch)


@dataclass(frozen=True)
class GimbalCommand:
    """Targets for the gimbal, NaN = not given. Angle and rate together: go to the angle at
    most at that rate; rate alone: turn at that rate; nothing: hold."""

    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    pitch_rate_rads: float = math.nan
    yaw_rate_rads: float = math.nan

    def __post_init__(self) -> None:
        for f in fields(self):
            value = float(getattr(self, f.name))
            if math.isinf(value):
                raise VehicleModelError(f"GimbalCommand.{f.name} must be finite or NaN, got {value!r}")
            object.__setattr__(self, f.name, value)


def _axis(angle: float, target: float, rate_cmd: float, lo: float, hi: float,
          rate_max: float, tau_s: float, dt: float) -> float:
    if math.isfinite(target):
        target = min(max(target, lo), hi)
        move = (target - angle) * (1.0 - math.exp(-dt / tau_s))
        cap = rate_max if not math.isfinite(rate_cmd) else min(rate_max, abs(rate_cmd))
    elif math.isfinite(rate_cmd):
        move = rate_cmd * dt
        cap = rate_max
    else:
        return angle
    move = min(max(move, -cap * dt), cap * dt)
    return min(max(angle + move, lo), hi)


def step_gimbal(state: GimbalState, command: GimbalCommand, params: GimbalParams,
                dt_s: float) -> GimbalState:
    """Advance the gimbal by ``dt_s`` (pure function).

    Each axis moves toward its target angle as a first-order lag of time constant
    ``tau_s``, or at the commanded rate, never faster than its rate limit and never past
    its angle limits. A fixed mount never moves.
    """
    dt = _check_dt(dt_s)
    if params.fixed:
        return GimbalState(t_s=state.t_s + dt, pitch_rad=params.fixed_pitch_rad, yaw_rad=0.0)
    pitch = _axis(state.pitch_rad, command.pitch_rad, command.pitch_rate_rads,
                  params.pitch_min_rad, params.pitch_max_rad, params.pitch_rate_max_rads,
                  params.tau_s, dt)
    if params.has_yaw:
        yaw = _axis(state.yaw_rad, command.yaw_rad, command.yaw_rate_rads,
                    params.yaw_min_rad, params.yaw_max_rad, params.yaw_rate_max_rads,
                    params.tau_s, dt)
    else:
        yaw = 0.0
    return GimbalState(t_s=state.t_s + dt, pitch_rad=pitch, yaw_rad=yaw,
                       pitch_rate_rads=(pitch - state.pitch_rad) / dt,
                       yaw_rate_rads=(yaw - state.yaw_rad) / dt)


class Gimbal:
    """Thin stateful wrapper around :func:`step_gimbal`."""

    def __init__(self, params: GimbalParams | None = None, state: GimbalState | None = None) -> None:
        self.params = params if params is not None else GimbalParams()
        self.state = state if state is not None else GimbalState.initial(self.params)

    def step(self, command: GimbalCommand, dt_s: float) -> GimbalState:
        self.state = step_gimbal(self.state, command, self.params, dt_s)
        return self.state


# --------------------------------------------------------------------------- rotations


def euler_to_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ZYX Euler angles: maps body-frame vectors to NED,
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def camera_rotation_ned(vehicle: MulticopterState, gimbal: GimbalState,
                        params: GimbalParams) -> np.ndarray:
    """Rotation (3, 3) from the camera mount frame to NED.

    The mount frame is FRD-like: x along the optical axis, y to the image's right, z to
    the image's bottom (the camera optical frame is this frame's (y, z, x)). A stabilised
    gimbal levels roll and holds pitch w.r.t. the horizon: ``R = Rz(yaw_v + yaw_g)
    Ry(pitch_g)``. A fixed mount turns with the body: ``R = R_body Rz(yaw_g) Ry(pitch_g)``.
    """
    if params.stabilized:
        return euler_to_rotation(0.0, gimbal.pitch_rad, vehicle.yaw_rad + gimbal.yaw_rad)
    body = euler_to_rotation(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad)
    return body @ euler_to_rotation(0.0, gimbal.pitch_rad, gimbal.yaw_rad)
