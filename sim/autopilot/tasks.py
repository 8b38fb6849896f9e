"""Flight tasks: what the fake autopilot's controllers do in each mode.

A task turns the vehicle's state into a :class:`~sim.vehicle.MulticopterCommand` each physics
step. The personalities map their modes to tasks (PX4 AUTO.LOITER and ArduPilot LOITER are both
a :class:`Hold`), so the mode logic lives in one place per autopilot and the flying in one
place for both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.vehicle import MulticopterCommand, MulticopterParams, MulticopterState

__all__ = ["Descent", "FlightTask", "Hold", "Idle", "Land", "ReturnToLaunch", "Setpoint", "SetpointTask", "Takeoff"]

_ARRIVED_M = 0.1


class FlightTask:
    """Base class. ``finished`` turns True when the task has done its job (take-off reached,
    landed); what happens next is the personality's decision."""

    name = "task"
    finished = False

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        raise NotImplementedError


class Idle(FlightTask):
    """Motors off (disarmed)."""

    name = "idle"

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        return MulticopterCommand.idle()


def braking_point(state: MulticopterState, params: MulticopterParams) -> np.ndarray:
    """Where a vehicle that brakes now comes to rest: a first-order velocity lag covers
    ``v * tau`` after the setpoint drops to zero. On the ground: where it stands."""
    if state.landed:
        return state.position_ned_m.copy()
    tau = np.array([params.tau_xy_s, params.tau_xy_s, params.tau_z_s])
    point = state.position_ned_m + state.velocity_ned_mps * tau
    point[2] = min(point[2], 0.0)
    return point


@dataclass
class Hold(FlightTask):
    """Hold a position and heading (PX4 Hold/Position with centred sticks, ArduPilot LOITER,
    BRAKE, GUIDED without a target)."""

    position_ned_m: np.ndarray
    yaw_rad: float
    name: str = "hold"

    @classmethod
    def here(cls, state: MulticopterState, params: MulticopterParams) -> Hold:
        return cls(braking_point(state, params), state.yaw_rad)

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        return MulticopterCommand.hold(self.position_ned_m, self.yaw_rad)


@dataclass
class Takeoff(FlightTask):
    """Climb vertically to ``height_m`` above ground at ``climb_mps``, then hold there."""

    north_m: float
    east_m: float
    height_m: float
    climb_mps: float
    yaw_rad: float
    name: str = "takeoff"
    finished: bool = False

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        if state.height_m >= self.height_m - _ARRIVED_M:
            self.finished = True
        if self.height_m <= 0.0:
            return MulticopterCommand.hold([self.north_m, self.east_m, 0.0], self.yaw_rad)
        return MulticopterCommand.takeoff(self.north_m, self.east_m, self.height_m, self.climb_mps,
                                          self.yaw_rad)


@dataclass(frozen=True)
class Descent:
    """How an autopilot lands: ``fast_mps`` down to ``slow_below_m`` above ground, then
    ``slow_mps`` to touch-down (PX4 MPC_Z_V_AUTO_DN / MPC_LAND_ALT2 / MPC_LAND_SPEED,
    ArduPilot WPNAV_SPEED_DN / LAND_ALT_LOW / LAND_SPEED)."""

    fast_mps: float
    slow_mps: float
    slow_below_m: float

    def rate_mps(self, height_m: float) -> float:
        return self.slow_mps if height_m <= self.slow_below_m else self.fast_mps


def _descend(north: float, east: float, descent: Descent, state: MulticopterState,
             yaw_rad: float) -> MulticopterCommand:
    return MulticopterCommand.land(north, east, descent.rate_mps(state.height_m), yaw_rad)


@dataclass
class Land(FlightTask):
    """Descend (fast, then slow near the ground) holding north/east until touch-down."""

    north_m: float
    east_m: float
    descent: Descent
    yaw_rad: float
    name: str = "land"
    finished: bool = False

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        if state.landed:
            self.finished = True
        return _descend(self.north_m, self.east_m, self.descent, state, self.yaw_rad)


@dataclass
class ReturnToLaunch(FlightTask):
    """Climb to the return height (if lower), fly home at the cruise speed, land."""

    home_ned_m: np.ndarray
    return_height_m: float
    cruise_mps: float
    descent: Descent
    yaw_rad: float
    name: str = "rtl"
    finished: bool = False
    phase: str = "climb"
    _height_m: float = field(default=math.nan, repr=False)

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        if math.isnan(self._height_m):
            self._height_m = max(self.return_height_m, state.height_m)
        north, east = float(self.home_ned_m[0]), float(self.home_ned_m[1])
        if self.phase == "climb":
            if state.height_m >= self._height_m - _ARRIVED_M:
                self.phase = "return"
            return MulticopterCommand.hold([state.position_ned_m[0], state.position_ned_m[1],
                                            -self._height_m], self.yaw_rad)
        if self.phase == "return":
            if math.hypot(state.position_ned_m[0] - north, state.position_ned_m[1] - east) < 0.5:
                self.phase = "land"
            return MulticopterCommand.hold([north, east, -self._height_m], self.yaw_rad,
                                           speed_limit_xy_mps=self.cruise_mps)
        if state.landed:
            self.finished = True
        return _descend(north, east, self.descent, state, self.yaw_rad)


@dataclass
class Setpoint:
    """A decoded external setpoint, ready to fly.

    Attributes
    ----------
    command : MulticopterCommand
        What to fly (position/velocity per axis, yaw or yaw rate).
    received_s : float
        When it arrived.
    velocity_like : bool
        Velocity or acceleration control (ArduPilot times these out, not positions).
    auto_yaw : bool
        Neither yaw nor yaw rate was given and the autopilot picks the heading itself
        (ArduPilot's default auto-yaw: face the direction of travel).
    """

    command: MulticopterCommand
    received_s: float
    velocity_like: bool
    auto_yaw: bool = False


_AUTO_YAW_MIN_SPEED_MPS = 1.0   # ArduPilot YAW_LOOK_AHEAD_MIN_SPEED (100 cm/s) (verify)
_AUTO_YAW_MIN_DIST_M = 2.0      # inferred: no heading change for nearby position targets


class SetpointTask(FlightTask):
    """Fly the latest external setpoint (PX4 OFFBOARD, ArduPilot GUIDED); hold otherwise.

    The personality decides which setpoints arrive here and what happens when they stop; this
    task only flies what it was given, or holds where the vehicle was when it had nothing.
    """

    name = "setpoint"

    def __init__(self, state: MulticopterState, params: MulticopterParams) -> None:
        self.setpoint: Setpoint | None = None
        self._params = params
        self._hold = Hold.here(state, params)

    def apply(self, setpoint: Setpoint) -> None:
        self.setpoint = setpoint

    def brake(self, state: MulticopterState) -> None:
        """Drop the setpoint and hold where braking ends (ArduPilot's guided timeout/stop).

        Already braking: keep the stopping point (re-aiming it at every rejected message
        would make the vehicle creep on instead of stopping)."""
        if self.setpoint is None:
            return
        self.setpoint = None
        self._hold = Hold.here(state, self._params)

    def command(self, state: MulticopterState, now_s: float) -> MulticopterCommand:
        sp = self.setpoint
        if sp is None:
            return self._hold.command(state, now_s)
        if not sp.auto_yaw:
            return sp.command
        cmd = sp.command
        yaw = math.nan
        v = cmd.velocity_ned_mps
        if np.isfinite(v[:2]).all() and math.hypot(v[0], v[1]) >= _AUTO_YAW_MIN_SPEED_MPS:
            yaw = math.atan2(v[1], v[0])
        elif np.isfinite(cmd.position_ned_m[:2]).all():
            d = cmd.position_ned_m[:2] - state.position_ned_m[:2]
            if math.hypot(d[0], d[1]) >= _AUTO_YAW_MIN_DIST_M:
                yaw = math.atan2(d[1], d[0])
        if math.isnan(yaw):
            yaw = state.yaw_rad if math.isnan(cmd.yaw_rad) else cmd.yaw_rad
            sp.command = MulticopterCommand(
                position_ned_m=cmd.position_ned_m, velocity_ned_mps=cmd.velocity_ned_mps, yaw_rad=yaw)
            return sp.command
        return MulticopterCommand(position_ned_m=cmd.position_ned_m,
                                  velocity_ned_mps=cmd.velocity_ned_mps, yaw_rad=yaw)
