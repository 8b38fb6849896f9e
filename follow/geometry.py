"""From a box in the image to the target's position on the ground, in NED.

Frames (ARCHITECTURE.md): camera optical frame (x right, y down, z forward); camera mount
frame FRD (x along the optical axis, y right, z down); vehicle body FRD; world NED. Rotations
are Z-Y-X Euler (yaw ψ, then pitch θ, then roll φ): ``R = Rz(ψ) · Ry(θ) · Rx(φ)`` maps vectors of
the rotated frame into the parent frame. Gimbal pitch is negative looking down.

Two estimates of the target's horizontal position are made from one box and fused where both
are valid (:func:`locate_target`):

* **ground**: the ray through the bottom centre of the box (the feet) meets flat ground at the
  vehicle's height above ground. Invalid when that ray is near or above the horizon.
* **size**: the horizontal distance at which an upright person of assumed height H spans the
  box's top and bottom rays, ``d = H / (tan δ_bottom − tan δ_top)`` (δ the rays' depressions
  below the horizon). Exact for a vertical person at any view angle, and independent of the
  height above ground.

Each estimate comes with a 2×2 covariance (along and across the line of sight); they are fused
by inverse-variance (information) weighting. The camera is assumed to sit at the vehicle's
position (lever arm neglected: centimetres against metres of range).
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from follow.config import ConfigError, GeometryParams, _toml_module

__all__ = [
    "GeometryError",
    "CameraIntrinsics",
    "Attitude",
    "GimbalMount",
    "FixedMount",
    "AngleHistory",
    "TimedHistory",
    "box_from_normalised_rect",
    "box_from_normalised_point",
    "TargetFix",
    "PositionEstimate",
    "wrap_angle",
    "rot_zyx",
    "OPTICAL_TO_MOUNT",
    "camera_to_ned",
    "mount_from_params",
    "pixel_to_ray",
    "ray_to_pixel",
    "bearing_elevation",
    "ground_intersection",
    "range_from_box_height",
    "image_errors",
    "fuse_estimates",
    "locate_target",
    "person_box",
    "interpolate_angles",
]


class GeometryError(ValueError):
    """Input the camera model cannot use (bad calibration, bad box, bad angles)."""


def wrap_angle(a):
    """Wrap an angle (rad, scalar or array) into [-π, π)."""
    if np.ndim(a) == 0:
        return (float(a) + math.pi) % (2.0 * math.pi) - math.pi
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def _toml_loads(text: str) -> dict:
    try:
        return _toml_module().loads(text)
    except ConfigError as exc:  # Python 3.10 without tomli
        raise GeometryError(str(exc)) from exc


# ---------------------------------------------------------------------------------------------
# Camera intrinsics


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with optional OpenCV (k1, k2, p1, p2, k3) distortion.

    Pixel coordinates are 0-based with pixel centres on integers (``Box`` convention): the
    image spans [-0.5, W-0.5] × [-0.5, H-0.5].

    Attributes
    ----------
    width_px, height_px : int
        Image size.
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels.
    dist : tuple of 5 float
        k1, k2, p1, p2, k3; all zero for an ideal pinhole.
    """

    width_px: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width_px < 2 or self.height_px < 2:
            raise GeometryError(f"image size {self.width_px}×{self.height_px} is too small")
        vals = (self.fx, self.fy, self.cx, self.cy, *self.dist)
        if len(self.dist) != 5 or not all(math.isfinite(v) for v in vals):
            raise GeometryError(f"intrinsics must be finite with 5 distortion terms: {self}")
        if self.fx <= 0 or self.fy <= 0:
            raise GeometryError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_rad: float) -> CameraIntrinsics:
        """Square-pixel pinhole camera from its horizontal field of view.

        ``fx = fy = (W/2) / tan(hfov/2)``, principal point at the image centre ``((W-1)/2, (H-1)/2)``.
        """
        if not 0.0 < hfov_rad < math.pi:
            raise GeometryError(f"horizontal field of view must be in (0, 180) deg, got "
                                f"{math.degrees(hfov_rad):g} deg")
        f = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        return cls(int(width_px), int(height_px), f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    @classmethod
    def from_file(cls, path: str | pathlib.Path, width_px: int, height_px: int) -> CameraIntrinsics:
        """Read ``fx, fy, cx, cy`` and optional ``k1, k2, p1, p2, k3`` from TOML or JSON.

        The file may hold ``width``/``height`` (the resolution it was calibrated at); if they
        differ from the frames' size the intrinsics are scaled to it.
        """
        p = pathlib.Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise GeometryError(f"cannot read calibration file {p}: {exc.strerror}") from exc
        try:
            if p.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                data = _toml_loads(text)
        except (ValueError, UnicodeDecodeError) as exc:
            raise GeometryError(f"{p}: cannot parse calibration: {exc}") from exc
        if not isinstance(data, dict):
            raise GeometryError(f"{p}: calibration must be a table of numbers")
        known = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "width", "height"}
        unknown = set(data) - known
        if unknown:
            raise GeometryError(f"{p}: unknown calibration keys {sorted(unknown)}")
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise GeometryError(f"{p}: calibration lacks {missing}")
        for k, v in data.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise GeometryError(f"{p}: {k} must be a number, got {v!r}")
        sx = width_px / data.get("width", width_px)
        sy = height_px / data.get("height", height_px)
        dist = tuple(float(data.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3"))
        # Scaling pixel coordinates about the pixel-centre origin: c' = (c + 0.5)·s − 0.5.
        return cls(
            int(width_px), int(height_px),
            float(data["fx"]) * sx, float(data["fy"]) * sy,
            (float(data["cx"]) + 0.5) * sx - 0.5, (float(data["cy"]) + 0.5) * sy - 0.5,
            dist,  # type: ignore[arg-type]
        )

    @classmethod
    def from_params(cls, params: GeometryParams, width_px: int, height_px: int) -> CameraIntrinsics:
        """The calibration file named in ``params`` if any, else a pinhole from ``hfov_rad``."""
        if params.calibration_file:
            return cls.from_file(params.calibration_file, width_px, height_px)
        return cls.from_fov(width_px, height_px, params.hfov_rad)

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)


def pixel_to_ray(intr: CameraIntrinsics, u, v) -> np.ndarray:
    """Unit ray in the camera optical frame through pixel (u, v).

    Parameters
    ----------
    intr : CameraIntrinsics
    u, v : float or array of shape (N,)
        Column and row in pixels.

    Returns
    -------
    ndarray, shape (3,) or (N, 3)
        Unit vectors (x right, y down, z forward). With distortion, the pixel is first
        undistorted with ``cv2.undistortPoints`` refined by Newton steps on the
        OpenCV distortion model..
    """
    uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
    vv = np.atleast_1d(np.asarray(v, dtype=np.float64))
    if uu.shape != vv.shape or uu.ndim != 1:
        raise GeometryError(f"u and v must be scalars or equal-length 1-D arrays, got "
                            f"{uu.shape} and {vv.shape}")
    if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(vv))):
        raise GeometryError("pixel coordinates must be finite")
    if intr.has_distortion:
        import cv2

        pts = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, intr.matrix, np.asarray(intr.dist, dtype=np.float64))
        # OpenCV's 5 fixed-point iterations leave ~0.1 px in the corners of a wide lens;
        # a few Newton steps on the forward model take it to ~1e-9 px.
        und = _refine_undistortion(intr, np.stack([uu, vv], axis=-1), und[:, 0, :])[:, None, :]
        xn, yn = und[:, 0, 0], und[:, 0, 1]
    else:
        xn = (uu - intr.cx) / intr.fx
        yn = (vv - intr.cy) / intr.fy
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    return rays[0] if np.isscalar(u) or np.ndim(u) == 0 else rays


def _distort_normalised(dist: tuple[float, ...], xy: np.ndarray) -> np.ndarray:
    """OpenCV's (k1, k2, p1, p2, k3) model on normalised coordinates, shape (N, 2) → (N, 2)."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _refine_undistortion(intr: CameraIntrinsics, pix: np.ndarray, xy0: np.ndarray) -> np.ndarray:
    """Newton iterations of ``distort(xy) = target`` from the start ``xy0`` (N, 2)."""
    target = np.stack([(pix[:, 0] - intr.cx) / intr.fx, (pix[:, 1] - intr.cy) / intr.fy], axis=-1)
    xy = np.array(xy0, dtype=np.float64)
    h = 1e-7
    for _ in range(8):
        f = _distort_normalised(intr.dist, xy) - target
        if np.max(np.abs(f)) < 1e-13:
            break
        jx = (_distort_normalised(intr.dist, xy + [h, 0.0]) - _distort_normalised(intr.dist, xy - [h, 0.0])) / (2 * h)
        jy = (_distort_normalised(intr.dist, xy + [0.0, h]) - _distort_normalised(intr.dist, xy - [0.0, h])) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / det
        dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / det
        xy[:, 0] -= dx
        xy[:, 1] -= dy
    return xy


def ray_to_pixel(intr: CameraIntrinsics, ray: np.ndarray) -> np.ndarray:
    """Project optical-frame rays (shape (3,) or (N, 3), z > 0) to pixels (shape (2,) or (N, 2))."""
    r = np.atleast_2d(np.asarray(ray, dtype=np.float64))
    if r.shape[-1] != 3:
        raise GeometryError(f"rays must have 3 components, got shape {np.shape(ray)}")
    if np.any(r[:, 2] <= 0):
        raise GeometryError("a ray at or behind the image plane has no pixel")
    if intr.has_distortion:
        import cv2

        pix, _ = cv2.projectPoints(r.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.matrix,
                                   np.asarray(intr.dist, dtype=np.float64))
        out = pix[:, 0, :]
    else:
        out = np.stack([intr.fx * r[:, 0] / r[:, 2] + intr.cx,
                        intr.fy * r[:, 1] / r[:, 2] + intr.cy], axis=-1)
    return out[0] if np.ndim(ray) == 1 else out


# ---------------------------------------------------------------------------------------------
# Rotations


@dataclass(frozen=True)
class Attitude:
    """Vehicle attitude, Z-Y-X Euler angles (rad): body FRD → NED is ``rot_zyx(roll, pitch, yaw)``."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class GimbalMount:
    """A gimbal's angles at the frame's time (rad).

    ``yaw_rad`` is relative to the vehicle's heading (positive right). With ``stabilised``
    (the usual case, gimbal protocol v2 pitch lock) pitch and roll are relative to the
    horizon; otherwise relative to the airframe.
    """

    pitch_rad: float
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    stabilised: bool = True


@dataclass(frozen=True)
class FixedMount:
    """A camera fixed to the airframe at these angles (rad) relative to body FRD."""

    pitch_rad: float
    yaw_rad: float = 0.0
    roll_rad: float = 0.0


def mount_from_params(params: GeometryParams, gimbal_pitch_rad: float = math.nan,
                      gimbal_yaw_rad: float = 0.0) -> GimbalMount | FixedMount:
    """The camera mount at a frame's time: the configured fixed mount, or the gimbal at the
    given angles (from telemetry; NaN pitch raises, a gimbal's angles must be known)."""
    if params.mount == "fixed":
        return FixedMount(params.fixed_pitch_rad, params.fixed_yaw_rad)
    if not (math.isfinite(gimbal_pitch_rad) and math.isfinite(gimbal_yaw_rad)):
        raise GeometryError("gimbal mount: the gimbal's pitch and yaw at the frame's time are unknown")
    return GimbalMount(gimbal_pitch_rad, gimbal_yaw_rad, stabilised=params.gimbal_stabilised)


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (3×3), child frame → parent frame."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


#: Camera optical frame (x right, y down, z forward) → camera mount FRD (x forward, y right, z down).
OPTICAL_TO_MOUNT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def camera_to_ned(attitude: Attitude, mount: GimbalMount | FixedMount) -> np.ndarray:
    """Rotation (3×3) from the camera optical frame to NED at the frame's time.

    * fixed mount or body-relative gimbal: ``R = R_nb(φ,θ,ψ) · R_bm(mount) · OPTICAL_TO_MOUNT``
    * stabilised gimbal: ``R = Rz(ψ + yaw_g) · Ry(pitch_g) · Rx(roll_g) · OPTICAL_TO_MOUNT`` —
      the vehicle's roll and pitch do not reach the camera.
    """
    angles = (attitude.roll_rad, attitude.pitch_rad, attitude.yaw_rad,
              mount.pitch_rad, mount.yaw_rad, mount.roll_rad)
    if not all(math.isfinite(a) for a in angles):
        raise GeometryError(f"attitude and mount angles must be finite: {attitude}, {mount}")
    if isinstance(mount, GimbalMount) and mount.stabilised:
        r_nm = rot_zyx(mount.roll_rad, mount.pitch_rad, attitude.yaw_rad + mount.yaw_rad)
    else:
        r_nb = rot_zyx(attitude.roll_rad, attitude.pitch_rad, attitude.yaw_rad)
        r_nm = r_nb @ rot_zyx(mount.roll_rad, mount.pitch_rad, mount.yaw_rad)
    return r_nm @ OPTICAL_TO_MOUNT


def bearing_elevation(ray_ned: np.ndarray) -> tuple[float, float]:
    """Azimuth (from north, positive east, rad) and elevation (positive up, rad) of a NED vector."""
    n, e, d = (float(c) for c in ray_ned)
    return math.atan2(e, n), math.atan2(-d, math.hypot(n, e))


# ---------------------------------------------------------------------------------------------
# The two position estimates and their fusion


@dataclass(frozen=True)
class PositionEstimate:
    """One horizontal position estimate relative to the vehicle.

    Attributes
    ----------
    valid : bool
    offset_ne_m : ndarray, shape (2,)
        Target minus vehicle, north and east (m).
    cov_ne_m2 : ndarray, shape (2, 2)
        Covariance of ``offset_ne_m`` (m²).
    range_m : float
        Horizontal distance (m).
    why : str
        Why it is invalid ("" when valid).
    """

    valid: bool
    offset_ne_m: np.ndarray
    cov_ne_m2: np.ndarray
    range_m: float
    why: str = ""


def _invalid(why: str) -> PositionEstimate:
    nan2 = np.full(2, np.nan)
    return PositionEstimate(False, nan2, np.full((2, 2), np.nan), math.nan, why)


def _los_covariance(azimuth: float, along_std: float, across_std: float) -> np.ndarray:
    """2×2 NE covariance with the given standard deviations along/across a horizontal bearing."""
    u = np.array([math.cos(azimuth), math.sin(azimuth)])
    w = np.array([-u[1], u[0]])
    return along_std**2 * np.outer(u, u) + across_std**2 * np.outer(w, w)


def ground_intersection(
    ray_ned: np.ndarray,
    height_agl_m: float,
    *,
    angle_std_rad: float,
    height_std_m: float,
    min_depression_rad: float,
    max_range_m: float,
) -> PositionEstimate:
    """Where a ray from the camera meets flat ground ``height_agl_m`` below it.

    The horizontal distance is ``d = h / tan δ`` with δ the ray's depression; its variance is
    ``(σ_h / tan δ)² + (h σ_δ / sin² δ)²`` along the line of sight and ``(ρ σ_θ)²`` across it
    (ρ the slant range).

    Parameters
    ----------
    ray_ned : ndarray, shape (3,)
        Direction of the ray in NED (any length).
    height_agl_m : float
        Camera height above the ground (m, > 0).
    angle_std_rad, height_std_m : float
        Standard deviations of the ray's angles and of the height.
    min_depression_rad : float
        Rays less steep than this (near or above the horizon) give an invalid estimate.
    max_range_m : float
        Farther intersections are invalid.
    """
    if not (math.isfinite(height_agl_m) and height_agl_m > 0.0):
        return _invalid(f"height above ground {height_agl_m!r} m is not positive")
    r = np.asarray(ray_ned, dtype=np.float64)
    r = r / np.linalg.norm(r)
    az, el = bearing_elevation(r)
    dep = -el
    if dep < min_depression_rad:
        return _invalid(f"ray {math.degrees(dep):.1f} deg below the horizon, needs "
                        f"{math.degrees(min_depression_rad):.1f}")
    d = height_agl_m / math.tan(dep)
    if d > max_range_m:
        return _invalid(f"ground range {d:.0f} m beyond {max_range_m:.0f} m")
    slant = height_agl_m / math.sin(dep)
    along = math.hypot(height_std_m / math.tan(dep), height_agl_m * angle_std_rad / math.sin(dep) ** 2)
    across = max(slant * angle_std_rad, 1e-6)
    offset = d * np.array([math.cos(az), math.sin(az)])
    return PositionEstimate(True, offset, _los_covariance(az, max(along, 1e-6), across), d)


def _beyond(est: PositionEstimate, extra_m: float) -> PositionEstimate:
    """``est`` moved ``extra_m`` farther along its own line of sight (covariance unchanged)."""
    d = est.range_m
    if not d > 0.0:
        return est
    return PositionEstimate(True, est.offset_ne_m * ((d + extra_m) / d), est.cov_ne_m2, d + extra_m)


def range_from_box_height(depression_top_rad: float, depression_bottom_rad: float,
                          person_height_m: float) -> float:
    """Horizontal distance (m) at which an upright person of height H spans the top and bottom
    rays of the box: ``d = H / (tan δ_bottom − tan δ_top)``, δ the depressions below the
    horizon (negative above it).

    Raises
    ------
    GeometryError
        If the bottom ray is not below the top ray, or a ray is vertical.
    """
    lim = math.radians(89.9)
    if not (abs(depression_top_rad) < lim and abs(depression_bottom_rad) < lim):
        raise GeometryError("a vertical ray cannot measure a person's height")
    span = math.tan(depression_bottom_rad) - math.tan(depression_top_rad)
    if not span > 0.0:
        raise GeometryError(f"the box's bottom ray must be below its top ray "
                            f"(depressions {depression_bottom_rad!r} ≤ {depression_top_rad!r})")
    return person_height_m / span


def fuse_estimates(estimates: Sequence[PositionEstimate]) -> PositionEstimate:
    """Inverse-variance fusion of the valid estimates: ``P = (Σ P_i⁻¹)⁻¹``, ``x = P Σ P_i⁻¹ x_i``."""
    valid = [e for e in estimates if e.valid]
    if not valid:
        return _invalid("; ".join(e.why for e in estimates) or "no estimate")
    if len(valid) == 1:
        return valid[0]
    info = np.zeros((2, 2))
    vec = np.zeros(2)
    for e in valid:
        inv = np.linalg.inv(e.cov_ne_m2)
        info += inv
        vec += inv @ e.offset_ne_m
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    x = cov @ vec
    return PositionEstimate(True, x, cov, float(np.hypot(x[0], x[1])))


@dataclass(frozen=True)
class TargetFix:
    """The target's horizontal position from one box, and the image errors of its centre.

    Attributes
    ----------
    valid : bool
        ``pos_ne_m``/``cov_ne_m2`` usable.
    pos_ne_m : ndarray, shape (2,)
        Target north, east in the world frame (m): vehicle position + fused offset.
    cov_ne_m2 : ndarray, shape (2, 2)
        Its covariance (m²).
    range_m : float
        Horizontal distance vehicle → target (m).
    method : str
        "fused", "ground", "size" or "none".
    ground, size : PositionEstimate
        The two estimates before fusion (offsets relative to the vehicle).
    bearing_err_rad : float
        Azimuth of the box centre minus azimuth of the optical axis (positive: target right).
    elevation_err_rad : float
        Elevation of the box centre minus elevation of the optical axis (positive: target above).
    bearing_ned_rad, elevation_ned_rad : float
        Absolute azimuth (from north) and elevation of the ray through the box centre.
    """

    valid: bool
    pos_ne_m: np.ndarray
    cov_ne_m2: np.ndarray
    range_m: float
    method: str
    ground: PositionEstimate
    size: PositionEstimate
    bearing_err_rad: float
    elevation_err_rad: float
    bearing_ned_rad: float
    elevation_ned_rad: float


def image_errors(intr: CameraIntrinsics, r_ned_cam: np.ndarray, u: float, v: float) -> tuple[float, float]:
    """Bearing and elevation errors (rad) of pixel (u, v) relative to the optical axis, in NED.

    Bearing error is wrapped to [-π, π). Both are zero at the principal point.
    """
    ray = r_ned_cam @ pixel_to_ray(intr, u, v)
    axis = r_ned_cam @ np.array([0.0, 0.0, 1.0])
    az_t, el_t = bearing_elevation(ray)
    az_a, el_a = bearing_elevation(axis)
    return float(wrap_angle(az_t - az_a)), el_t - el_a


def _on_vertical(r_ned_cam: np.ndarray, cam_ray: np.ndarray, azimuth_rad: float) -> np.ndarray:
    """The NED ray on ``cam_ray``'s image row (in normalised, undistorted coordinates) whose
    azimuth is ``azimuth_rad``; ``cam_ray`` itself (in NED) where the row runs along that
    azimuth (no crossing) or the crossing is behind the camera.

    Along a row ``y`` of the normalised image plane the NED direction is ``a + x·b``, with
    ``a = R·(0, y, 1)`` and ``b = R·(1, 0, 0)``: linear in ``x``, so the azimuth condition
    ``(a + x·b)_N·sin ψ − (a + x·b)_E·cos ψ = 0`` has one solution."""
    r = np.asarray(r_ned_cam, dtype=np.float64)
    fallback = r @ cam_ray
    if not cam_ray[2] > 1e-9:
        return fallback
    y = cam_ray[1] / cam_ray[2]
    a, b = r @ np.array([0.0, y, 1.0]), r[:, 0]
    s, c = math.sin(azimuth_rad), math.cos(azimuth_rad)
    den = b[0] * s - b[1] * c
    if abs(den) < 1e-9:
        return fallback
    d = a - ((a[0] * s - a[1] * c) / den) * b
    if not d[0] * c + d[1] * s > 0.0:  # pointing away from the azimuth
        return fallback
    return d / np.linalg.norm(d)


def locate_target(
    box,
    intr: CameraIntrinsics,
    r_ned_cam: np.ndarray,
    vehicle_ne_m: Sequence[float],
    height_agl_m: float,
    params: GeometryParams,
) -> TargetFix:
    """Position of the person in ``box`` on flat ground, fusing ground intersection and size.

    Parameters
    ----------
    box : Box-like
        ``x, y, w, h`` in pixels (0-based top-left, ``Box`` convention).
    intr : CameraIntrinsics
    r_ned_cam : ndarray, shape (3, 3)
        Optical frame → NED at the frame's time (:func:`camera_to_ned`).
    vehicle_ne_m : (2,)
        Vehicle north, east (m) at the frame's time.
    height_agl_m : float
        Camera height above the ground (m).
    params : GeometryParams

    Notes
    -----
    A box cut by the image's bottom edge has no feet (no ground estimate); one cut by the top or
    bottom edge has no true height (no size estimate).
    """
    try:
        x, y, w, h = (float(box.x), float(box.y), float(box.w), float(box.h))
    except AttributeError:
        x, y, w, h = (float(c) for c in box)
    if not all(math.isfinite(c) for c in (x, y, w, h)) or w <= 0 or h <= 0:
        raise GeometryError(f"box must be finite with positive size, got {(x, y, w, h)}")
    r_ned_cam = np.asarray(r_ned_cam, dtype=np.float64)
    if r_ned_cam.shape != (3, 3):
        raise GeometryError(f"camera rotation must be 3×3, got {r_ned_cam.shape}")
    veh = np.asarray(vehicle_ne_m, dtype=np.float64).reshape(-1)
    if veh.shape != (2,) or not np.all(np.isfinite(veh)):
        raise GeometryError(f"vehicle position must be 2 finite numbers (north, east), got {vehicle_ne_m!r}")

    u_c = x + (w - 1.0) / 2.0
    v_c = y + (h - 1.0) / 2.0
    top, bottom = y - 0.5, y + h - 0.5  # pixel edges (pixel centres on integers)
    cam_rays = pixel_to_ray(intr, np.array([u_c, u_c, u_c]), np.array([v_c, top, bottom]))
    rays = r_ned_cam @ cam_rays.T
    ray_c = rays[:, 0]
    az_c, el_c = bearing_elevation(ray_c)
    # The head and the feet: on the rows of the box's top and bottom edges, where those rows
    # cross the vertical through the box centre's ray (the person's axis). Off the image
    # centre, a camera looking down sees a standing person tilted, so the box's centre column
    # is beside the head at the top and beside the feet at the bottom (35° off the axis, 60°
    # down, 4.5 m away: the column's size range was 6.1 m; tests/test_follow_closed_loop.py).
    ray_top, ray_bot = (_on_vertical(r_ned_cam, cam_rays[i], az_c) for i in (1, 2))
    axis = r_ned_cam[:, 2]
    az_a, el_a = bearing_elevation(axis)
    f_mean = 0.5 * (intr.fx + intr.fy)
    angle_std = params.box_std_px / f_mean

    edge_margin = 1.0
    cut_bottom = bottom >= intr.height_px - 0.5 - edge_margin
    cut_top = top <= -0.5 + edge_margin

    if cut_bottom:
        ground = _invalid("box cut by the bottom edge of the image (no feet)")
    else:
        ground = ground_intersection(
            ray_bot, height_agl_m, angle_std_rad=angle_std, height_std_m=params.height_agl_std_m,
            min_depression_rad=params.min_depression_rad, max_range_m=params.max_range_m,
        )
        if ground.valid and params.feet_offset_m > 0.0:
            # the box's bottom edge is the near edge of the nearer foot, not the person's centre
            ground = _beyond(ground, params.feet_offset_m)

    if cut_top or cut_bottom:
        size = _invalid("box cut by the image edge (height not the person's)")
    elif h < params.min_box_height_px:
        size = _invalid(f"box {h:.1f} px tall, needs {params.min_box_height_px:g}")
    else:
        dep_top = -bearing_elevation(ray_top)[1]
        dep_bot = -bearing_elevation(ray_bot)[1]
        span = math.tan(dep_bot) - math.tan(dep_top)
        lim = math.radians(85.0)
        if abs(dep_top) > lim or abs(dep_bot) > lim or span <= 0.0:
            size = _invalid("camera looks too steeply for a height measurement")
        else:
            horiz = params.person_height_m / span
            if horiz > params.max_range_m:
                size = _invalid(f"size range {horiz:.0f} m beyond {params.max_range_m:.0f} m")
            else:
                # σ_d/d = hypot(σ_H/H, σ_span/span), σ_span from the two edges' angle errors
                span_std = angle_std * math.hypot(1.0 / math.cos(dep_top) ** 2, 1.0 / math.cos(dep_bot) ** 2)
                rel = math.hypot(params.person_height_std_frac, span_std / span)
                slant = horiz / max(math.cos(el_c), 1e-6)
                along = max(horiz * rel, 1e-6)
                across = max(slant * angle_std, 1e-6)
                offset = horiz * np.array([math.cos(az_c), math.sin(az_c)])
                size = PositionEstimate(True, offset, _los_covariance(az_c, along, across), horiz)

    fused = fuse_estimates([ground, size])
    if ground.valid and size.valid:
        method = "fused"
    elif ground.valid:
        method = "ground"
    elif size.valid:
        method = "size"
    else:
        method = "none"
    return TargetFix(
        valid=fused.valid,
        pos_ne_m=veh + fused.offset_ne_m,
        cov_ne_m2=fused.cov_ne_m2,
        range_m=fused.range_m,
        method=method,
        ground=ground,
        size=size,
        bearing_err_rad=float(wrap_angle(az_c - az_a)),
        elevation_err_rad=el_c - el_a,
        bearing_ned_rad=az_c,
        elevation_ned_rad=el_c,
    )


def person_box(
    intr: CameraIntrinsics,
    r_ned_cam: np.ndarray,
    vehicle_ne_m: Sequence[float],
    height_agl_m: float,
    target_ne_m: Sequence[float],
    person_height_m: float,
    aspect_w_over_h: float,
    feet_offset_m: float = 0.0,
) -> tuple[float, float, float, float] | None:
    """The box an upright person of ``person_height_m`` standing at ``target_ne_m`` has in the
    image: the inverse of :func:`locate_target` (same flat ground, camera at the vehicle).

    The feet (on the ground, ``feet_offset_m`` nearer the camera than ``target_ne_m``, as
    :class:`GeometryParams` ``feet_offset_m``) and the head (``person_height_m`` above them)
    are projected; the box spans them vertically and is ``aspect_w_over_h`` times its height
    wide, centred between the head's and the feet's columns (a person off the centre of a
    camera looking down is seen tilted).

    Returns
    -------
    (x, y, w, h) in pixels (0-based top-left, ``Box`` convention), or None when the person is
    behind the camera or an input is not finite. The box may lie partly or wholly outside the
    image.
    """
    vals = (*np.asarray(vehicle_ne_m, dtype=np.float64).reshape(-1)[:2],
            *np.asarray(target_ne_m, dtype=np.float64).reshape(-1)[:2],
            height_agl_m, person_height_m, aspect_w_over_h)
    if len(vals) != 7 or not all(math.isfinite(v) for v in vals) or person_height_m <= 0.0:
        return None
    vn, ve, tn, te = vals[:4]
    if feet_offset_m > 0.0:
        d = math.hypot(tn - vn, te - ve)
        k = max(d - float(feet_offset_m), 0.0) / d if d > 0.0 else 0.0
        tn, te = vn + (tn - vn) * k, ve + (te - ve) * k
    r = np.asarray(r_ned_cam, dtype=np.float64)
    # vectors from the camera to feet and head, NED, then into the optical frame
    rel = np.array([[tn - vn, te - ve, height_agl_m],
                    [tn - vn, te - ve, height_agl_m - person_height_m]])
    opt = rel @ r  # (Rᵀ · v)ᵀ for each row
    if np.any(opt[:, 2] <= 1e-6):
        return None
    try:
        (u_f, v_f), (u_h, v_h) = ray_to_pixel(intr, opt)
    except GeometryError:
        return None
    top, bottom = float(v_h), float(v_f)
    h = bottom - top
    if not h > 0.0:
        return None
    w = h * float(aspect_w_over_h)
    # locate_target's conventions: pixel edges at ±0.5, centre column u = x + (w - 1) / 2;
    # a person seen tilted (off the centre of a camera looking down) has the upright box
    # around them centred between the head's and the feet's columns
    u_mid = 0.5 * (float(u_f) + float(u_h))
    return (u_mid - (w - 1.0) / 2.0, top + 0.5, w, h)


# ---------------------------------------------------------------------------------------------
# Attitude at the frame's time


def interpolate_angles(times_s: np.ndarray, angles_rad: np.ndarray, t_s: float) -> np.ndarray:
    """Linearly interpolate timestamped angle samples at ``t_s``, across ±π wraps.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Strictly increasing sample times (s).
    angles_rad : ndarray, shape (N, K)
        K angles per sample (rad); each column is unwrapped before interpolation.
    t_s : float
        Query time; outside the samples the nearest end sample is returned (no extrapolation).

    Returns
    -------
    ndarray, shape (K,)
        Angles wrapped to [-π, π).
    """
    t = np.asarray(times_s, dtype=np.float64)
    a = np.asarray(angles_rad, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if t.ndim != 1 or a.shape[0] != t.shape[0] or t.size == 0:
        raise GeometryError(f"need N times and N×K angles, got {t.shape} and {a.shape}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise GeometryError("sample times must be strictly increasing")
    un = np.unwrap(a, axis=0)
    out = np.array([np.interp(t_s, t, un[:, k]) for k in range(un.shape[1])])
    return wrap_angle(out)


class TimedHistory:
    """A bounded history of timestamped samples of K values for look-up at a frame's time
    (attitude, gimbal angles, position, height). Independent of the link package: the caller
    appends what telemetry gives.

    Parameters
    ----------
    k : int
        Values per sample.
    wrap : bool or sequence of K bool
        Which values are angles (rad): unwrapped before interpolation, wrapped after.
    max_samples : int
        Oldest samples are dropped beyond this.
    """

    def __init__(self, k: int = 3, wrap: bool | Sequence[bool] = False, max_samples: int = 512) -> None:
        if k < 1 or max_samples < 2:
            raise GeometryError("need k >= 1 values and room for >= 2 samples")
        self._wrap = np.array([wrap] * k if isinstance(wrap, bool) else list(wrap), dtype=bool)
        if self._wrap.shape != (k,):
            raise GeometryError(f"wrap must be one bool or {k} bools")
        self._k = k
        self._max = max_samples
        self._t: list[float] = []
        self._v: list[tuple[float, ...]] = []

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest_s(self) -> float:
        """Time of the newest sample (NaN when empty)."""
        return self._t[-1] if self._t else math.nan

    def append(self, t_s: float, values: Sequence[float]) -> None:
        """Add a sample; one not newer than the last is ignored (telemetry repeats)."""
        vals = tuple(float(a) for a in values)
        if len(vals) != self._k or not all(math.isfinite(v) for v in vals) or not math.isfinite(t_s):
            raise GeometryError(f"need {self._k} finite values and a finite time, got {t_s}, {values}")
        if self._t and t_s <= self._t[-1]:
            return
        self._t.append(float(t_s))
        self._v.append(vals)
        if len(self._t) > self._max:
            del self._t[0], self._v[0]

    def at(self, t_s: float) -> tuple[np.ndarray, float]:
        """Values at ``t_s`` (shape (K,)) and the distance (s) from ``t_s`` to the covered time
        span (0 inside it; > 0 means an end sample was held — the caller decides if that is stale).
        """
        if not self._t:
            raise GeometryError("no samples yet")
        t = np.asarray(self._t)
        v = np.asarray(self._v)
        gap = max(t[0] - t_s, t_s - t[-1], 0.0)
        out = np.empty(self._k)
        if self._wrap.any():
            out[self._wrap] = interpolate_angles(t, v[:, self._wrap], t_s)
        for j in np.flatnonzero(~self._wrap):
            out[j] = np.interp(t_s, t, v[:, j])
        return out, float(gap)


class AngleHistory(TimedHistory):
    """A :class:`TimedHistory` whose values are all angles (e.g. roll, pitch, yaw)."""

    def __init__(self, k: int = 3, max_samples: int = 512) -> None:
        super().__init__(k, wrap=True, max_samples=max_samples)


# ---------------------------------------------------------------------------------------------
# Target selection from the ground station (MAVLink camera protocol, normalised coordinates)


def box_from_normalised_rect(x0: float, y0: float, x1: float, y1: float, width_px: int, height_px: int):
    """``MAV_CMD_CAMERA_TRACK_RECTANGLE``: top-left and bottom-right corners in 0..1 → ``Box``.

    Raises
    ------
    GeometryError
        Corners not finite, outside 0..1, or not top-left before bottom-right.
    """
    from tracker.base import Box  # lazily: importing the tracker package may be heavy

    vals = (x0, y0, x1, y1)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0 for v in vals):
        raise GeometryError(f"rectangle corners must be in 0..1, got {vals}")
    if not (x1 > x0 and y1 > y0):
        raise GeometryError(f"rectangle must go from top-left to bottom-right, got {vals}")
    # normalised 0 and 1 are the image's outer edges; pixel centres are on integers
    # Normalised 0 and 1 are the image's outer edges (pixel coordinates −0.5 and W−0.5); a
    # Box's x is the centre of its first pixel column, half a pixel inside its left edge.
    return Box(x0 * width_px, y0 * height_px, (x1 - x0) * width_px, (y1 - y0) * height_px)


def box_from_normalised_point(x: float, y: float, radius: float, width_px: int, height_px: int,
                              aspect_w_over_h: float = 0.4, min_height_px: float = 24.0):
    """``MAV_CMD_CAMERA_TRACK_POINT``: a point (0..1) and a radius (0..1 of the image width,
    0 = one pixel) → a person-shaped ``Box`` centred on the point.

    The box is ``2·radius·W`` tall (at least ``min_height_px``) and ``aspect_w_over_h`` as wide,
    clipped to the image.
    """
    from tracker.base import Box  # lazily: importing the tracker package may be heavy

    vals = (x, y, radius)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0 for v in vals):
        raise GeometryError(f"point and radius must be in 0..1, got {vals}")
    h = min(max(2.0 * radius * width_px, min_height_px), float(height_px))
    w = max(aspect_w_over_h * h, 2.0)
    cx, cy = x * width_px - 0.5, y * height_px - 0.5
    return Box.from_center(cx, cy, w, h).clipped(width_px, height_px)
