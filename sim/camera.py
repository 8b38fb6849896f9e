"""Pinhole camera model and the camera pose of a multicopter's camera.

Frames (ARCHITECTURE.md, "Conventions"):

* world: NED, metres, z down; flat ground is the plane z = 0;
* body: FRD (x forward, y right, z down), attitude as ZYX Euler angles (yaw, pitch, roll)
  so that ``R_world_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)``;
* gimbal: FRD axes of the camera head, ``R_base_gimbal = Rz(gimbal_yaw) @ Ry(gimbal_pitch)``;
  gimbal pitch is negative looking down (MAVLink), gimbal yaw is relative to the body;
* camera optical frame: x right, y down, z forward (along the optical axis).

The optical frame relates to the gimbal's FRD frame by a fixed permutation::

    R_gimbal_optical = [[0, 0, 1],     # optical z (forward) = FRD x
                        [1, 0, 0],     # optical x (right)   = FRD y
                        [0, 1, 0]]     # optical y (down)    = FRD z

Everything here is a pure function of its inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CameraConfigError",
    "CameraMount",
    "CameraPose",
    "PinholeCamera",
    "R_GIMBAL_OPTICAL",
    "camera_pose",
    "pose_from_states",
    "euler_zyx_to_matrix",
]

#: Columns are the optical axes (x right, y down, z forward) written in gimbal FRD axes.
R_GIMBAL_OPTICAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class CameraConfigError(ValueError):
    """A camera parameter (resolution, field of view, mount, pose) is unusable."""


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rotation matrix ``R_world_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (3, 3).

    Positive pitch raises the nose (FRD x turns towards −z, up); positive yaw turns the nose
    from north towards east; positive roll lowers the right side.
    """
    return _rz(yaw_rad) @ _ry(pitch_rad) @ _rx(roll_rad)


@dataclass(frozen=True)
class CameraMount:
    """How the camera is attached to the vehicle.

    Attributes
    ----------
    pitch_rad : float
        Fixed tilt of the mount about the body's y axis, radians, negative looking down
        (range −π/2..π/2). For a fixed camera (no gimbal) this is the camera's whole pitch and
        the gimbal angles passed to :func:`camera_pose` should be zero. Default 0.
    stabilised : bool
        True for a 3-axis stabilised gimbal: the camera's roll is zero and its pitch is
        ``pitch_rad + gimbal_pitch`` w.r.t. the horizon, its yaw the vehicle yaw plus the
        gimbal yaw — the vehicle's roll and pitch do not reach the image. False for a
        hard mount or an unstabilised gimbal: the camera tilts with the body (what a fixed
        camera on a multicopter that accelerates sees). Default True.
    offset_body_m : tuple of float
        Position of the camera's optical centre in the body frame FRD, metres (lever arm).
        Default (0, 0, 0).
    """

    pitch_rad: float = 0.0
    stabilised: bool = True
    offset_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not math.isfinite(self.pitch_rad) or abs(self.pitch_rad) > math.pi / 2 + 1e-9:
            raise CameraConfigError(
                f"mount pitch {self.pitch_rad!r} rad is outside −π/2..π/2 (or not finite)"
            )
        if len(self.offset_body_m) != 3 or not all(math.isfinite(v) for v in self.offset_body_m):
            raise CameraConfigError(f"mount offset {self.offset_body_m!r} is not 3 finite metres")

    @classmethod
    def gimbal(cls) -> CameraMount:
        """A 3-axis stabilised gimbal at the body origin (the default)."""
        return cls(pitch_rad=0.0, stabilised=True)

    @classmethod
    def fixed(cls, pitch_rad: float) -> CameraMount:
        """A hard-mounted camera tilted by ``pitch_rad`` (negative looking down)."""
        return cls(pitch_rad=pitch_rad, stabilised=False)


@dataclass(frozen=True)
class CameraPose:
    """Where the camera is and where it looks.

    Attributes
    ----------
    R_world_cam : np.ndarray, shape (3, 3)
        Rotation taking camera-optical coordinates to NED: ``p_world = R @ p_cam + t``.
    position_ned_m : np.ndarray, shape (3,)
        Optical centre in NED, metres.
    """

    R_world_cam: np.ndarray
    position_ned_m: np.ndarray

    def world_to_cam(self, points_ned_m: np.ndarray) -> np.ndarray:
        """NED points (N, 3) → camera optical coordinates (N, 3): ``R.T @ (p − t)``."""
        p = np.asarray(points_ned_m, dtype=np.float64)
        return (p - self.position_ned_m) @ self.R_world_cam

    def cam_to_world(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Camera optical coordinates (N, 3) → NED points (N, 3)."""
        p = np.asarray(points_cam_m, dtype=np.float64)
        return p @ self.R_world_cam.T + self.position_ned_m

    @property
    def optical_axis_ned(self) -> np.ndarray:
        """Unit vector (3,) along the optical axis, in NED."""
        return self.R_world_cam[:, 2].copy()


def camera_pose(
    position_ned_m,
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    gimbal_pitch_rad: float,
    gimbal_yaw_rad: float = 0.0,
    mount: CameraMount = CameraMount(),  # noqa: B008 (frozen, immutable default)
) -> CameraPose:
    """Camera pose from the vehicle state and the gimbal angles.

    Parameters
    ----------
    position_ned_m : array-like, shape (3,)
        Vehicle position in NED, metres (height above flat ground = −z).
    roll_rad, pitch_rad, yaw_rad : float
        Vehicle attitude, body FRD w.r.t. NED, ZYX Euler angles, radians.
    gimbal_pitch_rad : float
        Gimbal pitch, radians, negative looking down; −π/2 looks straight down.
    gimbal_yaw_rad : float
        Gimbal yaw relative to the body, radians, positive to the right.
    mount : CameraMount
        Mount tilt, stabilisation and lever arm.

    Returns
    -------
    CameraPose
        ``R_world_cam`` = R_base · Rz(gimbal_yaw) · Ry(mount_pitch + gimbal_pitch) · R_GIMBAL_OPTICAL,
        where R_base is ``Rz(yaw)`` for a stabilised mount and ``R_world_body`` otherwise.
    """
    pos = np.asarray(position_ned_m, dtype=np.float64).reshape(-1)
    angles = (roll_rad, pitch_rad, yaw_rad, gimbal_pitch_rad, gimbal_yaw_rad)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise CameraConfigError(f"position_ned_m must be 3 finite metres, got {position_ned_m!r}")
    if not all(math.isfinite(a) for a in angles):
        raise CameraConfigError(f"attitude/gimbal angles must be finite, got {angles!r}")
    R_world_body = euler_zyx_to_matrix(roll_rad, pitch_rad, yaw_rad)
    R_base = _rz(yaw_rad) if mount.stabilised else R_world_body
    R = R_base @ _rz(gimbal_yaw_rad) @ _ry(mount.pitch_rad + gimbal_pitch_rad) @ R_GIMBAL_OPTICAL
    t = pos + R_world_body @ np.asarray(mount.offset_body_m, dtype=np.float64)
    return CameraPose(R_world_cam=R, position_ned_m=t)


def pose_from_states(vehicle, gimbal=None, mount: CameraMount | None = None) -> CameraPose:
    """:func:`camera_pose` from state objects (duck-typed, so ``sim.vehicle`` need not be imported).

    ``vehicle`` needs ``position_ned_m``, ``roll_rad``, ``pitch_rad``, ``yaw_rad``; ``gimbal``
    (optional: None for a fixed mount) needs ``pitch_rad`` (negative down) and ``yaw_rad``
    (relative to the body). The default mount is a stabilised gimbal with a gimbal, and a
    level hard mount without one.
    """
    for name in ("position_ned_m", "roll_rad", "pitch_rad", "yaw_rad"):
        if not hasattr(vehicle, name):
            raise CameraConfigError(f"vehicle state has no {name!r} attribute")
    if gimbal is not None and not (hasattr(gimbal, "pitch_rad") and hasattr(gimbal, "yaw_rad")):
        raise CameraConfigError("gimbal state needs pitch_rad and yaw_rad attributes")
    if mount is None:
        mount = CameraMount.gimbal() if gimbal is not None else CameraMount.fixed(0.0)
    g_pitch = float(gimbal.pitch_rad) if gimbal is not None else 0.0
    g_yaw = float(gimbal.yaw_rad) if gimbal is not None else 0.0
    return camera_pose(vehicle.position_ned_m, float(vehicle.roll_rad), float(vehicle.pitch_rad),
                       float(vehicle.yaw_rad), g_pitch, g_yaw, mount)


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal pinhole camera with square pixels and the principal point at the centre.

    Attributes
    ----------
    width_px, height_px : int
        Image size, pixels (16..8192 each).
    hfov_rad : float
        Horizontal field of view, radians (5°..170°). Typical drone cameras: 70°–90°.
    K : np.ndarray, shape (3, 3)
        Derived intrinsics: ``fx = fy = (W/2) / tan(hfov/2)``, ``cx = (W − 1)/2``,
        ``cy = (H − 1)/2`` (pixel centres on integers, as in the project's ``Box``).
    """

    width_px: int
    height_px: int
    hfov_rad: float
    K: np.ndarray = field(init=False, repr=False, compare=False)
    _K_inv: np.ndarray = field(init=False, repr=False, compare=False)  # inv(K), for horizon_line

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= v <= 8192:
                raise CameraConfigError(f"{name} must be an integer in 16..8192, got {v!r}")
        try:
            hfov = float(self.hfov_rad)
        except (TypeError, ValueError):
            raise CameraConfigError(f"hfov_rad must be a number, got {self.hfov_rad!r}") from None
        if not math.isfinite(hfov) or not math.radians(5) <= hfov <= math.radians(170):
            raise CameraConfigError(
                f"horizontal field of view {math.degrees(hfov) if math.isfinite(hfov) else hfov!r}° "
                "is outside 5°..170° (did you pass degrees where radians are expected?)"
            )
        f = (self.width_px / 2.0) / math.tan(hfov / 2.0)
        K = np.array(
            [[f, 0.0, (self.width_px - 1) / 2.0], [0.0, f, (self.height_px - 1) / 2.0], [0, 0, 1.0]]
        )
        object.__setattr__(self, "K", K)
        # once, not per frame (the same np.linalg.inv of the same matrix: the same numbers)
        object.__setattr__(self, "_K_inv", np.linalg.inv(K))

    @classmethod
    def from_fov_deg(cls, width_px: int, height_px: int, hfov_deg: float) -> PinholeCamera:
        """Build from a horizontal field of view in degrees (the configuration unit)."""
        return cls(width_px, height_px, math.radians(hfov_deg))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, OpenCV's order."""
        return (self.width_px, self.height_px)

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan((self.height_px / 2.0) / self.focal_px)

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Camera-optical points (N, 3) → pixels (N, 2) as (u = column, v = row).

        ``u = fx·x/z + cx``, ``v = fy·y/z + cy``. Points with z ≤ 0 (behind the camera) give NaN.
        """
        p = np.asarray(points_cam_m, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0.0, 1.0 / z, np.nan)
        f = self.K[0, 0]
        uv = np.empty((p.shape[0], 2))
        uv[:, 0] = f * p[:, 0] * inv + self.K[0, 2]
        uv[:, 1] = f * p[:, 1] * inv + self.K[1, 2]
        return uv

    def unproject(self, uv_px: np.ndarray, depth_m: np.ndarray | float = 1.0) -> np.ndarray:
        """Pixels (N, 2) and depths along the optical axis (N,) → camera-optical points (N, 3)."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (uv.shape[0],))
        f = self.K[0, 0]
        out = np.empty((uv.shape[0], 3))
        out[:, 0] = (uv[:, 0] - self.K[0, 2]) / f * z
        out[:, 1] = (uv[:, 1] - self.K[1, 2]) / f * z
        out[:, 2] = z
        return out

    def project_world(self, pose: CameraPose, points_ned_m: np.ndarray) -> np.ndarray:
        """NED points (N, 3) → pixels (N, 2); NaN behind the camera."""
        return self.project(pose.world_to_cam(points_ned_m))

    def ground_homography(self, pose: CameraPose) -> np.ndarray:
        """Homography (3, 3) taking ground points (north, east, 1) on z = 0 to pixels (u, v, 1).

        For p = (n, e, 0): ``p_cam = Rᵀ(p − t)``, so ``[u v 1]ᵀ ∝ K Rᵀ [e_n e_e −t] [n e 1]ᵀ``.
        Valid only for pixels whose ray points below the horizon (see ``horizon_line``).
        """
        Rt = pose.R_world_cam.T
        M = np.column_stack((Rt[:, 0], Rt[:, 1], -Rt @ pose.position_ned_m))
        return self.K @ M

    def horizon_line(self, pose: CameraPose) -> np.ndarray:
        """Line (a, b, c): pixels with ``a·u + b·v + c > 0`` have rays that point down (+z NED).

        The ray of pixel (u, v) in NED is ``R K⁻¹ [u v 1]ᵀ``; its z component is linear in (u, v).
        """
        return pose.R_world_cam[2, :] @ self._K_inv
