"""The vehicle's and the camera's pose from an external autopilot's telemetry (pure functions).

The telemetry samples are :mod:`link.telemetry`'s (SI units, decoded at the edge) with one
difference in how the observer stores them: their ``t_s`` is the **autopilot's** time in seconds
since its boot (from the messages' ``time_boot_ms``), not a receive time.

Frames
------
* autopilot local frame: the NED frame of LOCAL_POSITION_NED (origin = the autopilot's EKF
  origin, which need not be home);
* home frame: NED with its origin on the ground at home (HOME_POSITION, or the first position
  fix when the autopilot never reports a home); height above the (flat) ground = −down;
* world frame: the scenario's NED frame. A planar rigid transform :class:`WorldAnchor` maps the
  home frame into it: ``p_world = Rz(yaw_offset) · p_home + (north, east, 0)``.

Global positions are converted to the home frame with the local flat-earth (equirectangular)
approximation on a sphere of radius 6 378 137 m — good to millimetres within a few hundred
metres of home, which is where a follow flight happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from link.telemetry import Attitude, GimbalAttitude, GlobalPosition, Home, LocalPosition

__all__ = [
    "EARTH_RADIUS_M",
    "GimbalPose",
    "Origin",
    "PoseError",
    "VehiclePose",
    "WorldAnchor",
    "gimbal_pose",
    "global_to_home_ned",
    "origin_from_first_fix",
    "origin_from_home",
    "vehicle_pose",
    "wrap_pi",
]

#: Radius of the sphere of the flat-earth conversion (WGS84 equatorial radius), metres.
EARTH_RADIUS_M = 6378137.0


class PoseError(ValueError):
    """Telemetry that cannot give a pose (non-finite values, a latitude outside ±90°...)."""


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Origin:
    """Where the home frame is.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Geodetic home, degrees (WGS84).
    alt_amsl_m : float
        Ground altitude at home above mean sea level, metres.
    local_ned_m : tuple of 3 float or None
        Home in the autopilot's local frame (HOME_POSITION x, y, z), metres; None when unknown
        (then the local frame's origin is taken as home).
    source : str
        ``"HOME_POSITION"`` or ``"first fix"``.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    local_ned_m: tuple[float, float, float] | None
    source: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and abs(self.lat_deg) <= 90.0):
            raise PoseError(f"home latitude {self.lat_deg!r}° is not within ±90°")
        if not (math.isfinite(self.lon_deg) and abs(self.lon_deg) <= 180.0):
            raise PoseError(f"home longitude {self.lon_deg!r}° is not within ±180°")
        if not math.isfinite(self.alt_amsl_m):
            raise PoseError(f"home altitude {self.alt_amsl_m!r} m is not finite")


def origin_from_home(home: Home) -> Origin:
    """The origin a HOME_POSITION sample gives."""
    return Origin(home.lat_deg, home.lon_deg, home.alt_amsl_m,
                  (home.north_m, home.east_m, home.down_m), "HOME_POSITION")


def origin_from_first_fix(fix: GlobalPosition, local: LocalPosition | None = None) -> Origin:
    """The origin when no home is reported: the ground under the first fix.

    The ground altitude is ``alt_amsl − alt_rel`` (the autopilot's own height above its home).
    With a local position taken at the same moment, the local frame's point on the ground below
    the vehicle is where home is in the local frame.
    """
    ground = fix.alt_amsl_m - fix.alt_rel_m
    local_home = None
    if local is not None:
        local_home = (local.north_m, local.east_m, local.down_m + fix.alt_rel_m)
    return Origin(fix.lat_deg, fix.lon_deg, ground, local_home, "first fix")


def global_to_home_ned(lat_deg: float, lon_deg: float, alt_amsl_m: float,
                       origin: Origin) -> np.ndarray:
    """Geodetic position → home-frame NED (3,), metres (flat earth around the origin).

    ``north = R·(lat − lat0)``, ``east = R·cos(lat0)·(lon − lon0)`` (radians, longitude
    difference wrapped to ±180°), ``down = −(alt − alt0)``.
    """
    if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_amsl_m)):
        raise PoseError(f"position ({lat_deg!r}, {lon_deg!r}, {alt_amsl_m!r}) is not finite")
    dlat = math.radians(lat_deg - origin.lat_deg)
    dlon = math.radians((lon_deg - origin.lon_deg + 180.0) % 360.0 - 180.0)
    north = EARTH_RADIUS_M * dlat
    east = EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg)) * dlon
    return np.array([north, east, -(alt_amsl_m - origin.alt_amsl_m)])


@dataclass(frozen=True)
class VehiclePose:
    """The vehicle at one autopilot time, in the home frame.

    Attributes
    ----------
    t_s : float
        Autopilot time, seconds since its boot.
    position_ned_m, velocity_ned_mps : np.ndarray (3,)
        Home-frame NED position (height above ground = −z) and velocity.
    roll_rad, pitch_rad, yaw_rad : float
        Body FRD attitude w.r.t. NED, ZYX Euler angles.
    position_source : str
        ``"LOCAL_POSITION_NED"`` or ``"GLOBAL_POSITION_INT"``.
    """

    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    position_source: str

    @property
    def height_m(self) -> float:
        return -float(self.position_ned_m[2])


def vehicle_pose(attitude: Attitude, local: LocalPosition | None, global_: GlobalPosition | None,
                 origin: Origin | None, max_age_s: float = 0.5) -> VehiclePose | None:
    """The vehicle's pose at the attitude sample's time.

    The position is the local position extrapolated with its velocity to ``attitude.t_s``
    (``p + v·Δt``) when the sample is at most ``max_age_s`` from it; else the global position,
    likewise; else None (no usable position). Sample times are autopilot seconds.

    Parameters
    ----------
    attitude : Attitude
        From ATTITUDE or ATTITUDE_QUATERNION.
    local, global_ : LocalPosition, GlobalPosition or None
        The latest samples of each.
    origin : Origin or None
        Needed for the global position (None: only the local one can be used, and the local
        frame's origin is taken as home).
    max_age_s : float
        Largest |Δt| between the attitude and a position sample, seconds.
    """
    t = float(attitude.t_s)
    if local is not None and abs(t - local.t_s) <= max_age_s:
        v = np.array([local.vn_mps, local.ve_mps, local.vd_mps])
        p = np.array([local.north_m, local.east_m, local.down_m]) + v * (t - local.t_s)
        if origin is not None and origin.local_ned_m is not None:
            p = p - np.asarray(origin.local_ned_m)
        source = "LOCAL_POSITION_NED"
    elif global_ is not None and origin is not None and abs(t - global_.t_s) <= max_age_s:
        v = np.array([global_.vn_mps, global_.ve_mps, global_.vd_mps])
        p = global_to_home_ned(global_.lat_deg, global_.lon_deg, global_.alt_amsl_m, origin)
        # the autopilot's own height above home is exact where the AMSL altitudes of the fix
        # and of home come from different sources (barometer vs GPS)
        p[2] = -global_.alt_rel_m
        p = p + v * (t - global_.t_s)
        source = "GLOBAL_POSITION_INT"
    else:
        return None
    angles = (attitude.roll_rad, attitude.pitch_rad, attitude.yaw_rad)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and all(map(math.isfinite, angles))):
        raise PoseError(f"non-finite pose at t = {t:.3f} s: position {p}, attitude {angles}")
    return VehiclePose(t, p, v, angles[0], angles[1], wrap_pi(angles[2]), source)


@dataclass(frozen=True)
class GimbalPose:
    """The camera head's angles: pitch w.r.t. the horizon (negative looking down), yaw w.r.t.
    the vehicle's heading (positive right), radians; ``source`` names where they came from
    (a MAVLink message name, ``"simulated"`` or ``"fixed"``)."""

    t_s: float
    pitch_rad: float
    yaw_rad: float
    source: str


def gimbal_pose(att: GimbalAttitude, vehicle_yaw_rad: float) -> GimbalPose:
    """Reported gimbal attitude → (pitch, yaw relative to the vehicle).

    Yaw reported in the earth frame (GIMBAL_DEVICE_ATTITUDE_STATUS with YAW_IN_EARTH_FRAME or,
    by the legacy rule, YAW_LOCK) is made relative: ``wrap(yaw − vehicle_yaw)``. Roll is
    dropped: the rendered camera is a stabilised 2-axis head (its roll is levelled).
    """
    if not (math.isfinite(att.pitch_rad) and math.isfinite(att.yaw_rad)):
        raise PoseError(f"non-finite gimbal attitude {att!r}")
    yaw = wrap_pi(att.yaw_rad - vehicle_yaw_rad) if att.yaw_in_earth_frame else wrap_pi(att.yaw_rad)
    return GimbalPose(att.t_s, float(att.pitch_rad), yaw, att.source)


@dataclass(frozen=True)
class WorldAnchor:
    """Places the home frame in the scenario's world: ``p_world = Rz(yaw_offset_rad) · p_home +
    (north_m, east_m, 0)``; headings gain ``yaw_offset_rad``."""

    north_m: float = 0.0
    east_m: float = 0.0
    yaw_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.north_m, self.east_m, self.yaw_offset_rad)):
            raise PoseError(f"world anchor must be finite, got {self!r}")

    @classmethod
    def facing(cls, home_in_world_ne_m, world_heading_rad: float,
               vehicle_yaw_rad: float) -> WorldAnchor:
        """Home at ``home_in_world_ne_m``, turned so that the vehicle's current heading
        ``vehicle_yaw_rad`` (home frame) becomes ``world_heading_rad`` in the world."""
        n, e = (float(v) for v in home_in_world_ne_m)
        return cls(n, e, wrap_pi(world_heading_rad - vehicle_yaw_rad))

    def _rot(self) -> np.ndarray:
        c, s = math.cos(self.yaw_offset_rad), math.sin(self.yaw_offset_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_world(self, p_home_ned_m) -> np.ndarray:
        """Home-frame NED point(s) (3,) or (N, 3) → world NED."""
        p = np.asarray(p_home_ned_m, dtype=np.float64)
        return p @ self._rot().T + np.array([self.north_m, self.east_m, 0.0])

    def vector_to_world(self, v_home_ned) -> np.ndarray:
        """A home-frame vector (velocity) → world axes."""
        return np.asarray(v_home_ned, dtype=np.float64) @ self._rot().T

    def to_home(self, p_world_ned_m) -> np.ndarray:
        """World NED point(s) → home frame (inverse of :meth:`to_world`)."""
        p = np.asarray(p_world_ned_m, dtype=np.float64) - np.array([self.north_m, self.east_m, 0.0])
        return p @ self._rot()

    def yaw_to_world(self, yaw_rad: float) -> float:
        return wrap_pi(yaw_rad + self.yaw_offset_rad)

    def pose_to_world(self, pose: VehiclePose) -> VehiclePose:
        """The same pose in world coordinates."""
        return VehiclePose(pose.t_s, self.to_world(pose.position_ned_m),
                           self.vector_to_world(pose.velocity_ned_mps), pose.roll_rad,
                           pose.pitch_rad, self.yaw_to_world(pose.yaw_rad), pose.position_source)
