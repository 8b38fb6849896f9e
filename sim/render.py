"""The camera renderer: what a drone's camera sees of a :class:`~sim.world.World`, with truth.

One frame, in order:

1. **Ground** by homography: the pre-rendered ground texture is warped into the image with one
   ``warpPerspective`` per band of rows, each band sampling the mip level whose texels match
   its pixel footprint (no shimmering far away). Only pixels whose ray points below the
   horizon see the ground: the image rectangle is clipped against the horizon half-plane
   ``a·u + b·v + c > ε`` (see :meth:`PinholeCamera.horizon_line`); the rest is sky, so rays that
   would hit the ground *behind* the camera (the homography's mirror image) are never used.
2. **Shadows** of people and trees on the ground (ellipses away from the sun). Trees do not
   move and neither does the sun, so tree shadows that lie on the ground texture are baked
   into the renderer's copy of it once (at texel resolution, mips rebuilt); people's shadows
   (and the few tree shadows beyond the texture) are drawn per frame, weakened where they fall
   into a baked shadow so no ground is darkened twice.
3. **Solids** — body parts, tree trunks and crown lumps, posts, wall pieces — as projected
   volumes (thick segments, convex hulls of boxes, discs for spheres), sorted far-to-near by the
   distance of each part's centre (painter's algorithm; parts are small, so the order is right
   wherever parts do not interpenetrate). Parts with a point closer than ``z_near_m`` in front of
   the camera are not drawn. The same primitives are drawn into an id buffer (person id, 255 for
   occluders), which gives each person's visible fraction.
4. **Light and sensor**: cloud-shadow gain and exposure gain, motion blur from the camera's
   angular rate (box kernel of the blur's horizontal and vertical extents), sensor noise from a
   precomputed pool shifted per frame, optional JPEG round trip.

The renderer holds precomputed, read-only data (texture, noise pool, occluder geometry) and
one scratch id buffer (so one renderer serves one thread); a frame is a pure function of
(pose, time, angular rate): the same inputs give the same pixels, in any order.
"""

from __future__ import annotations

import concurrent.futures
import math
import weakref
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from sim.camera import CameraPose, PinholeCamera
from sim.people import figure_parts
from sim.world import Post, Tree, Wall, World

__all__ = [
    "RenderError",
    "PixelBox",
    "PersonTruth",
    "FrameTruth",
    "RenderedFrame",
    "RenderParams",
    "Renderer",
    "angular_rate_between",
]

_UNIT_CIRCLES: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # n → (cos θ_i, sin θ_i)
_OCCLUDER_ID = 255
_COSMETIC_ID = 0  # drawn in the image only (details inside another part)
_SHIFT = 4  # sub-pixel bits for OpenCV drawing
_ONE = 1 << _SHIFT


class RenderError(ValueError):
    """A render parameter or input (time, angular rate) is unusable; the message names it."""


class PixelBox(NamedTuple):
    """Axis-aligned box, pixels, 0-based top-left corner (the project's ``Box(x, y, w, h)``)."""

    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True)
class PersonTruth:
    """Ground truth of one person in one frame.

    Attributes
    ----------
    person_id : int
    box : PixelBox or None
        Bounding box of the figure's silhouette — its projected 3-D body parts rasterised
        alone, on a canvas that extends beyond the image — clipped to the image (whole pixels).
        None when no part of the figure is in the image (or it is behind the camera).
    visible_fraction : float
        Share of the silhouette that is seen, 0..1: silhouette pixels inside the image and not
        covered by anything nearer (id buffer) / all silhouette pixels, so both occlusion and
        leaving the frame lower it.
    position_ned_m, velocity_ned_mps : np.ndarray (3,)
        The person's feet position and velocity, world NED.
    position_cam_m : np.ndarray (3,)
        Centre of the body (hips) in the camera's optical frame (x right, y down, z forward).
    """

    person_id: int
    box: PixelBox | None
    visible_fraction: float
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    position_cam_m: np.ndarray


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one frame.

    Attributes
    ----------
    t_s : float
    target : PersonTruth or None
    distractors : tuple of PersonTruth
    rel_position_ned_m : np.ndarray (3,) or None
        Target feet minus camera position, NED metres.
    rel_velocity_ned_mps : np.ndarray (3,) or None
        Target velocity minus the camera's velocity (the velocity passed to ``render``).
    pose : CameraPose
    """

    t_s: float
    target: PersonTruth | None
    distractors: tuple[PersonTruth, ...]
    rel_position_ned_m: np.ndarray | None
    rel_velocity_ned_mps: np.ndarray | None
    pose: CameraPose


@dataclass(frozen=True)
class RenderedFrame:
    """An image (uint8 H×W×3 BGR) and its truth."""

    image: np.ndarray
    truth: FrameTruth


@dataclass(frozen=True)
class RenderParams:
    """Renderer settings.

    Attributes
    ----------
    noise_std_dn : float
        Sensor noise standard deviation, digital numbers (0..30). Default 2.5 (a small
        CMOS camera in daylight).
    noise_seed : int
        Seed of the noise pool.
    exposure_time_s : float
        Shutter time for motion blur, seconds (0..0.05). Blur length = focal · |ω| · t.
        Default 1/120 s (outdoor video, ≈ 1/4 of a 30 fps frame).
    max_blur_px : int
        Cap on the blur kernel, pixels (1..101). Default 31.
    jpeg_quality : int or None
        Round-trip every frame through JPEG at this quality (10..100), None = off (default).
    z_near_m : float
        Near plane, metres in front of the camera (0.01..5). Default 0.2.
    shadows : bool
        Draw people's and trees' shadows. Default True.
    antialias : bool
        Anti-aliased edges for people and occluders (LINE_AA). Default True.
    sky_bgr, haze_bgr : tuple of int
        Sky colour above the horizon, haze colour at the horizon.
    overlap_ground : bool
        Draw the ground (OpenCV's perspective warps, which release the GIL) on a helper thread
        while this thread projects the scene's primitives (Python): the same image, less wall
        time when a second core is free. Default False (everything on the calling thread).
    """

    noise_std_dn: float = 2.5
    noise_seed: int = 0
    exposure_time_s: float = 1.0 / 120.0
    max_blur_px: int = 31
    jpeg_quality: int | None = None
    z_near_m: float = 0.2
    shadows: bool = True
    antialias: bool = True
    sky_bgr: tuple[int, int, int] = (225, 190, 150)
    haze_bgr: tuple[int, int, int] = (215, 205, 195)
    overlap_ground: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.noise_std_dn <= 30.0:
            raise RenderError(f"noise_std_dn {self.noise_std_dn} is outside 0..30")
        if not 0.0 <= self.exposure_time_s <= 0.05:
            raise RenderError(f"exposure_time_s {self.exposure_time_s} is outside 0..0.05 s")
        if not 1 <= self.max_blur_px <= 101:
            raise RenderError(f"max_blur_px {self.max_blur_px} is outside 1..101")
        if self.jpeg_quality is not None and not 10 <= self.jpeg_quality <= 100:
            raise RenderError(f"jpeg_quality {self.jpeg_quality} is outside 10..100 (or None)")
        if not 0.01 <= self.z_near_m <= 5.0:
            raise RenderError(f"z_near_m {self.z_near_m} is outside 0.01..5 m")


#: Rays at least this far (≈ 0.06°) below the horizon line see the ground.
_GROUND_EPS = 1e-3


def angular_rate_between(pose_a: CameraPose, pose_b: CameraPose, dt_s: float) -> np.ndarray:
    """Mean angular rate (3,) rad/s in the camera optical frame taking ``pose_a`` to ``pose_b``.

    ``ω = log(R_aᵀ R_b) / dt`` (rotation vector of the relative rotation, camera axes).
    """
    if not dt_s > 0:
        raise RenderError(f"dt_s must be > 0, got {dt_s!r}")
    R_rel = pose_a.R_world_cam.T @ pose_b.R_world_cam
    rvec, _ = cv2.Rodrigues(R_rel)
    return rvec.reshape(3) / dt_s


class _Prim:
    """One drawable: kind 0 = thick segment, 1 = convex polygon, 2 = disc.

    Integer points (OpenCV's ``shift`` fixed point), the pixel thickness/radius and the extent
    (x0, y0, x1, y1) are computed once here, so drawing the same primitive into the image, the
    id buffer and a person's own mask costs no more numpy work.
    """

    __slots__ = ("depth", "kind", "ipts", "isize", "bgr", "oid", "ext")

    def __init__(self, depth, kind, pts, size, bgr, oid):
        self.depth = depth
        self.kind = kind
        self.bgr = bgr
        self.oid = oid
        if kind != 1 and isinstance(pts, np.ndarray):
            pts = pts.tolist()
        if kind == 0:
            (ua, va), (ub, vb) = pts
            t = max(int(round(size)), 1)
            r = t / 2.0
            self.ipts = ((int(round(ua * _ONE)), int(round(va * _ONE))),
                         (int(round(ub * _ONE)), int(round(vb * _ONE))))
            self.isize = t
            self.ext = (min(ua, ub) - r, min(va, vb) - r, max(ua, ub) + r, max(va, vb) + r)
        elif kind == 1:
            self.ipts = np.round(pts * _ONE).astype(np.int32)
            self.isize = 0
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            self.ext = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        else:
            (u, v) = pts[0] if isinstance(pts[0], (list, tuple)) else pts
            r = max(float(size), 1.0 / _ONE)
            self.ipts = (int(round(u * _ONE)), int(round(v * _ONE)))
            self.isize = max(int(round(r * _ONE)), 1)
            self.ext = (u - r, v - r, u + r, v + r)


def _make_prim(depth, kind, ipts, isize, ext, bgr, oid) -> _Prim:
    """A :class:`_Prim` from fields already computed (by :func:`_segments` / :func:`_discs`)."""
    p = object.__new__(_Prim)
    p.depth, p.kind, p.ipts, p.isize, p.ext, p.bgr, p.oid = depth, kind, ipts, isize, ext, bgr, oid
    return p


def _segments(uv_a: np.ndarray, uv_b: np.ndarray, size_px: np.ndarray):
    """Fixed-point end points, pixel thickness and extent of thick segments, all at once.

    ``uv_a``, ``uv_b`` (n, 2) end points, ``size_px`` (n,) thickness. Returns Python lists
    (ipts, isize, ext) with the values :class:`_Prim` computes one by one.
    """
    with np.errstate(invalid="ignore"):  # rows behind the camera (NaN) are never drawn
        t = np.maximum(np.round(size_px), 1.0)
        r = t / 2.0
        ia = np.round(uv_a * _ONE).astype(np.int64).tolist()
        ib = np.round(uv_b * _ONE).astype(np.int64).tolist()
        isize = t.astype(np.int64).tolist()
    lo = np.minimum(uv_a, uv_b) - r[:, None]
    hi = np.maximum(uv_a, uv_b) + r[:, None]
    ext = np.column_stack((lo, hi)).tolist()
    ipts = [((a[0], a[1]), (b[0], b[1])) for a, b in zip(ia, ib, strict=True)]
    return ipts, isize, [tuple(e) for e in ext]


def _discs(uv: np.ndarray, radius_px: np.ndarray):
    """Fixed-point centres, radii and extents of discs (n, 2), (n,), as :class:`_Prim` does."""
    r = np.maximum(radius_px, 1.0 / _ONE)
    with np.errstate(invalid="ignore"):  # rows behind the camera (NaN) are never drawn
        ic = np.round(uv * _ONE).astype(np.int64).tolist()
        ir = np.maximum(np.round(r * _ONE), 1.0).astype(np.int64).tolist()
    ext = np.column_stack((uv - r[:, None], uv + r[:, None])).tolist()
    return [(c[0], c[1]) for c in ic], ir, [tuple(e) for e in ext]


def _draw(img, prim: _Prim, colour, line_type, offset=(0, 0)) -> None:
    """Draw ``prim``; ``offset`` (whole pixels) is subtracted, for drawing into a crop."""
    ox, oy = offset[0] * _ONE, offset[1] * _ONE
    if prim.kind == 0:
        (a0, a1), (b0, b1) = prim.ipts
        cv2.line(img, (a0 - ox, a1 - oy), (b0 - ox, b1 - oy), colour, prim.isize, line_type,
                 _SHIFT)
    elif prim.kind == 1:
        pts = prim.ipts if (ox, oy) == (0, 0) else prim.ipts - np.array([ox, oy], np.int32)
        cv2.fillConvexPoly(img, pts, colour, line_type, _SHIFT)
    else:
        u, v = prim.ipts
        cv2.circle(img, (u - ox, v - oy), prim.isize, colour, -1, line_type, _SHIFT)


def _shade(bgr, k: float) -> tuple[int, int, int]:
    return (int(min(bgr[0] * k, 255)), int(min(bgr[1] * k, 255)), int(min(bgr[2] * k, 255)))


class Renderer:
    """Renders a world seen by a camera.

    Parameters
    ----------
    camera : PinholeCamera
    world : World
    params : RenderParams
    """

    def __init__(self, camera: PinholeCamera, world: World, params: RenderParams = RenderParams()):  # noqa: B008
        if not isinstance(camera, PinholeCamera):
            raise TypeError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.camera = camera
        self.world = world
        self.params = params
        W, H = camera.size
        self._pad = 32
        rng = np.random.default_rng([params.noise_seed, 0x401])
        noise = rng.normal(0.0, params.noise_std_dn, (H + self._pad, W + self._pad, 3))
        noise = np.clip(np.round(noise), -127, 127)
        self._noise_pos = np.maximum(noise, 0).astype(np.uint8)
        self._noise_neg = np.maximum(-noise, 0).astype(np.uint8)
        self._tex_affines = [world.ground.ground_to_texel(k) for k in range(len(world.ground.levels))]
        # occluder geometry, precomputed once
        self._trees = [o for o in world.occluders if isinstance(o, Tree)]
        self._posts = [o for o in world.occluders if isinstance(o, Post)]
        self._walls = [o for o in world.occluders if isinstance(o, Wall)]
        n_t = len(self._trees)
        self._tree_pts = np.zeros((n_t, 7, 3))
        self._tree_radii = np.zeros((n_t, 5))
        self._tree_colours = []
        for i, t in enumerate(self._trees):
            centres, radii = t.crown_spheres()
            base = np.array([t.ne_m[0], t.ne_m[1], 0.0])
            self._tree_pts[i, 0] = base
            self._tree_pts[i, 1] = base + np.array([0.0, 0.0, -t.trunk_height_m - 0.5])
            self._tree_pts[i, 2:] = centres[:5]
            self._tree_radii[i] = radii[:5]
            self._tree_colours.append([_shade(t.crown_bgr, 0.8 + 0.1 * ((j * 7 + t.seed) % 4))
                                       for j in range(5)])
        self._tree_light = [[_shade(c, 1.18) for c in cs] for cs in self._tree_colours]
        self._trunk_radii = np.array([t.trunk_radius_m for t in self._trees], float)
        self._crown_radii = np.array([t.crown_radius_m for t in self._trees], float)
        self._sun_img_dir = (0.25, 0.97)  # highlights sit towards the top of each lump
        tops = np.array([t.trunk_height_m + 2 * t.crown_radius_m for t in self._trees])
        self._tree_mid = self._tree_pts[:, 0] - np.outer(tops / 2, [0, 0, 1.0]) if n_t else None
        self._tree_bound = (tops / 2 + np.array([t.crown_radius_m for t in self._trees])
                            if n_t else None)
        self._post_pts = [np.array([[p.ne_m[0], p.ne_m[1], 0.0], [p.ne_m[0], p.ne_m[1], -p.height_m]])
                          for p in self._posts]
        self._post_mid = (np.array([pp.mean(axis=0) for pp in self._post_pts])
                          if self._posts else None)
        self._post_bound = np.array([p.height_m / 2 for p in self._posts]) if self._posts else None
        self._post_stack = (np.array(self._post_pts) if self._posts else None)
        self._post_radii = np.array([p.radius_m for p in self._posts], float)
        self._wall_pieces = [w.pieces() for w in self._walls]
        self._wall_mids = [b.mean(axis=1) for b in self._wall_pieces]
        lights = world.lighting
        self._cloud_map = lights.clouds.gain_map() if lights.clouds is not None else None
        s_c = 8
        ws, hs = (W + s_c - 1) // s_c, (H + s_c - 1) // s_c
        # the distance fade of cloud shadows is smooth: computed on a grid of every 4th pixel
        # of the 1/8-scale map and interpolated bilinearly (two small matrix products)
        xs = np.linspace(0.0, ws - 1.0, (ws + 2) // 4 + 1)
        ys = np.linspace(0.0, hs - 1.0, (hs + 2) // 4 + 1)
        gy, gx = np.meshgrid(ys, xs, indexing="ij")
        self._cloud_grid = np.column_stack((gx.ravel(), gy.ravel(), np.ones(gx.size)))
        self._cloud_fade_shape = (len(ys), len(xs))
        self._cloud_ix = _hat_matrix(np.arange(ws, dtype=np.float64), xs)  # (ws, nx)
        self._cloud_iy = _hat_matrix(np.arange(hs, dtype=np.float64), ys)  # (hs, ny)
        el = float(np.clip(lights.sun_elevation_rad, 0.15, math.pi / 2))
        away = lights.sun_azimuth_rad + math.pi
        self._shadow_dir = np.array([math.cos(away), math.sin(away)]) / math.tan(el)
        self._id_buf = np.zeros((H, W), np.uint8)
        self._hinv_memo: tuple[np.ndarray, np.ndarray] | None = None  # see _ground_inverse
        # backpack box corners relative to the shoulders (height, right, forward) for a 1.75 m
        # person (scaled by height), in the order (dz, a, b) of a nested loop dz → a → b
        g = np.array([(dz, a, b) for dz in (-0.18, 0.18) for a in (-0.15, 0.15)
                      for b in (-0.27, -0.11)])
        self._bp_dz, self._bp_a, self._bp_b = g[:, 0], g[:, 1], g[:, 2]
        # the ground beyond the texture: its mean colour, a little hazy (it is far away)
        self._far_bgr = tuple(int(0.7 * g + 0.3 * h) for g, h in zip(world.ground.border_bgr,
                                                                     params.haze_bgr, strict=True))
        # static shadows of tree crowns (the sun does not move within a scenario)
        self._tree_shadows = []
        for t in self._trees:
            h_c = t.trunk_height_m + 0.8 * t.crown_radius_m
            L = h_c * self._shadow_dir
            self._tree_shadows.append(self._ground_ellipse(
                np.array(t.ne_m) + L, t.crown_radius_m * (1.0 + 0.3 * np.hypot(*self._shadow_dir)),
                t.crown_radius_m, math.atan2(L[1], L[0])))
        # ... are baked into the renderer's copy of the ground texture once (those that lie
        # wholly on it); the rest, and people's shadows, are drawn every frame
        self._levels = world.ground.levels
        self._baked_mask = None
        self._dynamic_shadow = np.ones(len(self._trees), bool)
        if params.shadows and self._trees:
            self._levels, self._dynamic_shadow = self._bake_tree_shadows()
        # frustum side planes in camera coordinates (unit inward normals): a bounding sphere
        # whose centre is more than its radius outside any of them cannot show
        fx, (cx, cy) = camera.focal_px, (camera.K[0, 2], camera.K[1, 2])
        planes = np.array([[1.0, 0.0, cx / fx], [-1.0, 0.0, (W - cx) / fx],
                           [0.0, 1.0, cy / fx], [0.0, -1.0, (H - cy) / fx]])
        self._frustum = planes / np.linalg.norm(planes, axis=1, keepdims=True)

    def _bake_tree_shadows(self):
        """Tree shadows darkened into a copy of the ground texture (level 0, mips rebuilt).

        Same look as drawing them per frame (40 % darker, anti-aliased edges), drawn at texel
        resolution. Returns (levels, dynamic) — ``dynamic[i]`` for trees whose shadow leaves the
        texture and is still drawn per frame.
        """
        ground = self.world.ground
        tex = ground.levels[0].copy()
        h, w = tex.shape[:2]
        A = ground.ground_to_texel(0)
        mask = np.zeros((h, w), np.uint8)
        dynamic = np.ones(len(self._trees), bool)
        for i, poly in enumerate(self._tree_shadows):
            q = poly[:, :2] @ A[:2, :2].T + A[:2, 2]
            if q.min() < 2 or q[:, 0].max() > w - 3 or q[:, 1].max() > h - 3:
                continue
            cv2.fillConvexPoly(mask, np.round(q * _ONE).astype(np.int32), 255, cv2.LINE_AA, _SHIFT)
            dynamic[i] = False
        if dynamic.all():
            return ground.levels, dynamic
        self._baked_mask = mask  # level-0 texels, 255 = in a baked shadow
        loss = cv2.multiply(tex, cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR), scale=0.4 / 255.0)
        cv2.subtract(tex, loss, dst=tex)
        levels = [tex]
        while len(levels) < len(ground.levels):
            levels.append(cv2.pyrDown(levels[-1]))
        return tuple(levels), dynamic

    def _lit_fraction(self, poly: np.ndarray) -> float:
        """Share of a ground polygon (k, 3) NED not already in a baked tree shadow, 0..1.

        Sampled at its vertices and centre: a person's shadow inside a tree's shadow does not
        darken the ground a second time.
        """
        if self._baked_mask is None:
            return 1.0
        A = self._tex_affines[0]
        pts = np.vstack((poly[:, :2], poly[:, :2].mean(axis=0)))
        q = np.round(pts @ A[:2, :2].T + A[:2, 2]).astype(np.int64)
        h, w = self._baked_mask.shape
        inside = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
        cover = np.zeros(len(q))
        cover[inside] = self._baked_mask[q[inside, 1], q[inside, 0]] / 255.0
        return float(1.0 - cover.mean())

    def _in_frustum(self, pose: CameraPose, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Which bounding spheres (centres (n, 3) NED, radii (n,)) may reach the image.

        Exact for spheres (conservative at the frustum's corners): the centre is within one
        radius (plus two pixels' width for anti-aliased edges) of the inside of every side
        plane and not wholly behind the camera.
        """
        c = pose.world_to_cam(centres)
        slack = radii + 2.0 * np.maximum(c[:, 2], 0.0) / self.camera.focal_px
        return (c[:, 2] >= -radii) & np.all(c @ self._frustum.T >= -slack[:, None], axis=1)

    def _in_view_many(self, pose: CameraPose, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Which bounding spheres (centres (n, 3) NED, radii (n,)) may appear in the image."""
        cam = self.camera
        W, H = cam.size
        f = cam.focal_px
        c = pose.world_to_cam(centres)
        z = c[:, 2]
        zs = np.maximum(z, 0.1)
        rpx = f * radii / zs + 0.15 * (W + H)
        u = f * c[:, 0] / zs + cam.K[0, 2]
        v = f * c[:, 1] / zs + cam.K[1, 2]
        inside = (u >= -rpx) & (u <= W + rpx) & (v >= -rpx) & (v <= H + rpx)
        return (z >= -radii) & ((z <= 0.1) | inside)

    # ------------------------------------------------------------------------------------------
    def render(
        self,
        pose: CameraPose,
        t_s: float,
        angular_rate_cam_rads=(0.0, 0.0, 0.0),
        camera_velocity_ned_mps=None,
    ) -> RenderedFrame:
        """Render the frame at time ``t_s`` from ``pose``.

        Parameters
        ----------
        pose : CameraPose
        t_s : float
            Simulation time, seconds: people's positions and the light are taken at this time.
        angular_rate_cam_rads : array-like (3,)
            Camera angular rate in its optical frame (x right, y down, z forward), rad/s, for
            motion blur (see :func:`angular_rate_between`).
        camera_velocity_ned_mps : array-like (3,) or None
            Camera velocity for the relative-velocity truth (None = at rest).
        """
        if not math.isfinite(t_s):
            raise RenderError(f"t_s must be finite, got {t_s!r}")
        omega = np.asarray(angular_rate_cam_rads, dtype=np.float64).reshape(-1)
        if omega.shape != (3,) or not np.all(np.isfinite(omega)):
            raise RenderError(f"angular_rate_cam_rads must be 3 finite rad/s, got {angular_rate_cam_rads!r}")
        cam = self.camera
        W, H = cam.size
        img = np.empty((H, W, 3), np.uint8)
        Hg = cam.ground_homography(pose)
        if self.params.overlap_ground:
            # The ground's warps touch only ``img``, the primitives only read the world: the
            # warps (planned here, in Python) run on the helper thread meanwhile, then the sky
            # is drawn over them here — the same drawing order on the image.
            plan = self._ground_plan(pose, Hg)
            warping = self._ground_pool().submit(self._warp_ground, img, plan)
            try:
                prims, person_prims, shadows, states = self._collect(pose, t_s)
            finally:
                warping.result()
            sky_poly = self._finish_ground(img, plan)
        else:
            sky_poly = self._draw_ground(img, pose, Hg)
            prims, person_prims, shadows, states = self._collect(pose, t_s)
        if self.params.shadows:
            self._draw_shadows(img, shadows, Hg)
        truths = self._draw_solids(img, prims, person_prims, states, pose)
        self._light_and_sensor(img, Hg, pose.position_ned_m[:2], t_s, omega, sky_poly)
        if self.params.jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(self.params.jpeg_quality)])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        target = truths.get(self.world.target_id)
        distractors = tuple(v for k, v in truths.items() if k != self.world.target_id)
        if target is not None:
            rel_p = target.position_ned_m - pose.position_ned_m
            cv_ = np.zeros(3) if camera_velocity_ned_mps is None else np.asarray(
                camera_velocity_ned_mps, dtype=np.float64).reshape(3)
            rel_v = target.velocity_ned_mps - cv_
        else:
            rel_p = rel_v = None
        return RenderedFrame(img, FrameTruth(float(t_s), target, distractors, rel_p, rel_v, pose))

    def _ground_pool(self) -> concurrent.futures.ThreadPoolExecutor:
        """The helper thread of ``overlap_ground`` (made on first use; it ends with the
        renderer)."""
        pool = self.__dict__.get("_pool")
        if pool is None:
            pool = self._pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="render-ground")
            weakref.finalize(self, pool.shutdown, wait=False)
        return pool

    # -- ground ---------------------------------------------------------------------------------
    def _draw_ground(self, img: np.ndarray, pose: CameraPose, Hg: np.ndarray):
        plan = self._ground_plan(pose, Hg)
        self._warp_ground(img, plan)
        return self._finish_ground(img, plan)

    def _ground_plan(self, pose: CameraPose, Hg: np.ndarray):
        """What :meth:`_draw_ground` draws: (horizon line, image corners, their sides of it,
        warps (level, matrix, first row, end row) or None for an all-sky image)."""
        cam = self.camera
        W, H = cam.size
        line = cam.horizon_line(pose)
        corners = np.array([[0.0, 0.0], [W - 1.0, 0.0], [W - 1.0, H - 1.0], [0.0, H - 1.0]])
        side = corners @ line[:2] + line[2]
        if np.all(side <= _GROUND_EPS):
            return line, corners, side, None
        try:
            Hinv = self._ground_inverse(Hg)
        except np.linalg.LinAlgError:
            return line, corners, side, None
        warps = [(level, self._tex_affines[level] @ Hinv
                  @ np.array([[1.0, 0, 0], [0, 1.0, r0], [0, 0, 1.0]]), r0, r1)
                 for r0, r1, level in self._bands(Hinv, line, _GROUND_EPS)]
        return line, corners, side, warps

    def _ground_inverse(self, Hg: np.ndarray) -> np.ndarray:
        """``np.linalg.inv(Hg)``, computed once for the frame's homography (the ground plan and
        the cloud shadows both need it; the same function of the same matrix, so the same
        numbers). Raises ``LinAlgError`` for a singular one, as ``inv`` does."""
        memo = self._hinv_memo
        if memo is not None and memo[0] is Hg:  # the memo holds Hg: its id cannot be reused
            return memo[1]
        Hinv = np.linalg.inv(Hg)
        self._hinv_memo = (Hg, Hinv)
        return Hinv

    def _warp_ground(self, img: np.ndarray, plan) -> None:
        """The ground texture into the image (OpenCV only: it may run on another thread)."""
        warps = plan[3]
        if warps is None:
            img[:] = self.params.sky_bgr
            return
        W = self.camera.size[0]
        for level, M, r0, r1 in warps:
            cv2.warpPerspective(
                self._levels[level], M, (W, r1 - r0), dst=img[r0:r1],
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT, borderValue=self._far_bgr,
            )

    def _finish_ground(self, img: np.ndarray, plan):
        """The sky and the haze over the warped ground; returns the sky polygon (None: none)."""
        line, corners, side, warps = plan
        if warps is None:
            return corners
        eps = _GROUND_EPS
        W, H = self.camera.size
        if np.all(side > eps):
            return None
        # sky: the image rectangle clipped to the half-plane a·u + b·v + c ≤ eps
        sky = _clip_polygon(corners, -line, -eps)
        if len(sky) >= 3:
            pts = np.round(sky * _ONE).astype(np.int32)
            cv2.fillPoly(img, [pts], self.params.sky_bgr, cv2.LINE_8, _SHIFT)
            # haze where the far ground meets the sky
            a, b, c = line
            n = math.hypot(a, b)
            if n > 0:
                d = np.array([-b, a]) / n
                p0 = -line[:2] * (c - eps) / (n * n)
                q0, q1 = p0 - d * 4 * (W + H), p0 + d * 4 * (W + H)
                ok, r0, r1 = cv2.clipLine((0, 0, W, H), tuple(int(v) for v in q0),
                                          tuple(int(v) for v in q1))
                if ok:
                    cv2.line(img, r0, r1, self.params.haze_bgr, max(H // 120, 2), cv2.LINE_AA)
            return sky
        return None

    def _bands(self, Hinv: np.ndarray, line: np.ndarray, eps: float):
        """Row bands (r0, r1, mip level) of the image that see ground.

        The level at each of 9 sample rows comes from the ground footprint of one pixel at the
        image's centre column: ``floor(log2(footprint / texel / 1.5)) + 1`` (a texel of the
        chosen level is at most 1.5 pixel footprints); a band takes the finer of its two rows.
        Plain floats: 27 points, where numpy's per-call cost would dominate.
        """
        cam = self.camera
        W, H = cam.size
        n_levels = len(self.world.ground.levels)
        mpp = self.world.ground.m_per_px
        rows = np.linspace(0, H, 9).round().astype(int).tolist()
        cx = (W - 1) / 2.0
        (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = Hinv.tolist()
        la, lb, lc = (float(v) for v in line)

        def ground(u, v):
            w = h20 * u + h21 * v + h22
            if w == 0.0:
                return None
            return ((h00 * u + h01 * v + h02) / w, (h10 * u + h11 * v + h12) / w)

        levels = []
        for r in rows:
            v = float(min(r, H - 1))
            lvl = n_levels - 1
            pix = ((cx, v), (cx + 1.0, v), (cx, v + 1.0))
            if all(la * u + lb * vv + lc > eps for u, vv in pix):
                g0, g1, g2 = (ground(u, vv) for u, vv in pix)
                if g0 is not None and g1 is not None and g2 is not None:
                    fp = max(math.hypot(g1[0] - g0[0], g1[1] - g0[1]),
                             math.hypot(g2[0] - g0[0], g2[1] - g0[1]))
                    ratio = max(fp / mpp, 1e-9) / 1.5
                    if math.isfinite(ratio):
                        lvl = min(max(math.floor(math.log2(ratio)) + 1, 0), n_levels - 1)
            levels.append(lvl)
        bands = []
        for i in range(len(rows) - 1):
            r0, r1 = rows[i], rows[i + 1]
            if r1 <= r0:
                continue
            # skip bands that are wholly sky
            if all(la * u + lb * vv + lc <= eps
                   for u, vv in ((0.0, r0), (W - 1.0, r0), (0.0, r1 - 1.0), (W - 1.0, r1 - 1.0))):
                continue
            lvl = min(levels[i], levels[i + 1])
            if bands and bands[-1][2] == lvl and bands[-1][1] == r0:
                bands[-1] = (bands[-1][0], r1, lvl)
            else:
                bands.append((r0, r1, lvl))
        return bands

    # -- scene primitives -----------------------------------------------------------------------
    def _collect(self, pose: CameraPose, t_s: float):
        cam = self.camera
        W, H = cam.size
        f = cam.focal_px
        z_near = self.params.z_near_m
        prims: list[_Prim] = []
        person_prims: dict[int, list[_Prim]] = {}
        shadows: list[np.ndarray] = []
        states = {}
        cam_pos = pose.position_ned_m
        margin = 0.15 * (W + H)

        def in_view(centre_cam: np.ndarray, radius_m: float) -> bool:
            z = centre_cam[2]
            if z < -radius_m:
                return False
            if z <= 0.1:
                return True
            rpx = f * radius_m / z + margin
            u = f * centre_cam[0] / z + cam.K[0, 2]
            v = f * centre_cam[1] / z + cam.K[1, 2]
            return -rpx <= u <= W + rpx and -rpx <= v <= H + rpx

        # people ---------------------------------------------------------------------------
        for person in self.world.people:
            st = person.state_at(t_s)
            states[person.person_id] = st
            app = person.appearance
            hgt = app.height_m
            centre = st.position_ned_m + np.array([0.0, 0.0, -hgt / 2])
            if not in_view(pose.world_to_cam(centre[None])[0], hgt):
                person_prims[person.person_id] = []
                continue
            limbs, widths, slots, torso, head_c, head_r = figure_parts(st, hgt)
            c_h, s_h = math.cos(st.heading_rad), math.sin(st.heading_rad)
            colours = (app.shirt_bgr, app.trousers_bgr, app.skin_bgr, app.hair_bgr, app.shoes_bgr)
            # one projection for all the person's points; face and hair centres are
            # head_c ± fwd·(k·r) ∓ up·(k'·r) (fwd = (cos, sin, 0), up = (0, 0, −1)), in floats
            h0, h1, h2 = head_c.tolist()
            fr, ur = 0.45 * head_r, 0.15 * head_r
            br, tr = 0.25 * head_r, 0.2 * head_r
            head = np.array([[h0, h1, h2],
                             [h0 + c_h * fr - 0.0, h1 + s_h * fr - 0.0, h2 + 0.0 + ur],
                             [h0 - c_h * br + 0.0, h1 - s_h * br + 0.0, h2 - 0.0 - tr]])
            pts = [limbs.reshape(-1, 3), torso, head]
            if app.backpack_bgr is not None:
                fwd = np.array([c_h, s_h, 0.0])
                up = np.array([0.0, 0.0, -1.0])
                right = np.array([-fwd[1], fwd[0], 0.0])
                sh = (torso[4:8].mean(axis=0) * 0.65 + torso[0:4].mean(axis=0) * 0.35)
                pts.append(sh + up * (self._bp_dz[:, None] * hgt / 1.75)
                           + right * self._bp_a[:, None] * hgt / 1.75
                           + fwd * self._bp_b[:, None] * hgt / 1.75)
            allp = np.vstack(pts)
            pc = pose.world_to_cam(allp)
            uv = cam.project(pc)
            dist = np.linalg.norm(allp - cam_pos, axis=1)
            pid = person.person_id
            mine: list[_Prim] = []
            torso_dist = float(dist[20:28].mean())
            za, zb = pc[0:20:2, 2], pc[1:20:2, 2]
            zmid = 0.5 * (za + zb)
            dl = 0.5 * (dist[0:20:2] + dist[1:20:2])
            ipts, isize, ext = _segments(uv[0:20:2], uv[1:20:2], f * widths / zmid)
            ok = ((za >= z_near) & (zb >= z_near)).tolist()
            far = (dl > torso_dist + 0.03).tolist()
            dl = dl.tolist()
            for i in range(10):
                if ok[i]:
                    mine.append(_make_prim(dl[i], 0, ipts[i], isize[i], ext[i],
                                           _shade(colours[slots[i]], 0.8 if far[i] else 1.0),
                                           pid))
            zl = pc[:, 2].tolist()
            if min(zl[20:28]) >= z_near:
                tuv = uv[20:28]
                hull = cv2.convexHull(tuv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
                mine.append(_Prim(torso_dist, 1, hull, 0.0, colours[0], pid))
            hi = 28
            if min(zl[hi : hi + 3]) >= z_near + head_r:
                r_px = f * head_r / pc[hi, 2]
                mine.append(_Prim(float(dist[hi + 2]), 2, uv[hi + 2 : hi + 3], r_px,
                                  colours[3], pid))
                mine.append(_Prim(float(dist[hi + 1]), 2, uv[hi + 1 : hi + 2], 0.8 * r_px,
                                  colours[2], pid))
            if app.backpack_bgr is not None and min(zl[hi + 3 :]) >= z_near:
                buv = uv[hi + 3 :]
                hull = cv2.convexHull(buv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
                mine.append(_Prim(float(dist[hi + 3 :].mean()), 1, hull, 0.0, app.backpack_bgr, pid))
            person_prims[pid] = mine
            prims.extend(mine)
            # shadow: an ellipse on the ground from the feet away from the sun
            L = hgt * self._shadow_dir
            poly = self._ground_ellipse(st.position_ned_m[:2] + 0.5 * L,
                                        max(np.hypot(*L) / 2, 0.25), 0.25 * hgt / 1.75,
                                        math.atan2(L[1], L[0]))
            shadows.append((poly, self._lit_fraction(poly)))
        # trees: culled and projected all at once -------------------------------------------
        if self._trees:
            # trees whose shadow is drawn per frame may cast it into view from outside it
            vis = self._in_frustum(pose, self._tree_mid, self._tree_bound)
            if self._dynamic_shadow.any():
                near = self._in_view_many(pose, self._tree_mid, self._tree_bound)
                for ti in np.flatnonzero(near & ~vis & self._dynamic_shadow).tolist():
                    if self._dynamic_shadow[ti]:
                        shadows.append((self._tree_shadows[ti], 1.0))
            idx = np.flatnonzero(vis)
            if len(idx):
                P = self._tree_pts[idx]  # (k, 7, 3): base, trunk top, 5 crown lumps
                pc = pose.world_to_cam(P.reshape(-1, 3)).reshape(P.shape)
                uv = cam.project(pc.reshape(-1, 3)).reshape(len(idx), 7, 2)
                dist = np.linalg.norm(P - cam_pos, axis=2)
                z = pc[..., 2]
                # trunks
                trunk_ok = ((z[:, 0] >= z_near) & (z[:, 1] >= z_near)).tolist()
                t_ipts, t_size, t_ext = _segments(
                    uv[:, 0], uv[:, 1], f * 2 * self._trunk_radii[idx] / (0.5 * (z[:, 0] + z[:, 1])))
                t_depth = (0.5 * (dist[:, 0] + dist[:, 1])).tolist()
                # crown lumps; level of detail: far trees (main lump < 10 px) get one disc, not five
                radii = self._tree_radii[idx].copy()
                zc = z[:, 2:]
                with np.errstate(divide="ignore", invalid="ignore"):
                    big = (zc[:, 0] > 0) & (f * radii[:, 0] / zc[:, 0] > 10)
                radii[:, 0] = np.where(big, radii[:, 0], self._crown_radii[idx])
                use = np.zeros(radii.shape, bool)
                use[:, 0] = True
                use[big, 1:] = True
                use &= zc >= z_near + radii
                with np.errstate(divide="ignore", invalid="ignore"):
                    r_px = f * radii / zc
                cuv = uv[:, 2:].reshape(-1, 2)
                rp = r_px.reshape(-1)
                l_ipts, l_size, l_ext = _discs(cuv, rp)
                hl = cuv - (0.3 * rp)[:, None] * self._sun_img_dir
                h_ipts, h_size, h_ext = _discs(hl, 0.6 * rp)
                lit = (r_px > 18).reshape(-1).tolist()
                use_l = use.tolist()
                dl = dist[:, 2:].reshape(-1).tolist()
                for j, ti in enumerate(idx.tolist()):
                    if trunk_ok[j]:
                        prims.append(_make_prim(t_depth[j], 0, t_ipts[j], t_size[j], t_ext[j],
                                                (40, 60, 85), _OCCLUDER_ID))
                    for m in range(5):
                        if not use_l[j][m]:
                            continue
                        q = 5 * j + m
                        prims.append(_make_prim(dl[q], 2, l_ipts[q], l_size[q], l_ext[q],
                                                self._tree_colours[ti][m], _OCCLUDER_ID))
                        if lit[q]:  # sunlit top of the lump: a lighter, smaller disc
                            # inside its lump: cosmetic only, not drawn into the id buffer
                            prims.append(_make_prim(dl[q] - 1e-3, 2, h_ipts[q], h_size[q],
                                                    h_ext[q], self._tree_light[ti][m],
                                                    _COSMETIC_ID))
                    if self._dynamic_shadow[ti]:
                        shadows.append((self._tree_shadows[ti], 1.0))
        # posts -----------------------------------------------------------------------------
        if self._posts:
            vis = np.flatnonzero(self._in_view_many(pose, self._post_mid, self._post_bound))
            if len(vis):
                P = self._post_stack[vis]  # (k, 2, 3): foot, top
                pc = pose.world_to_cam(P.reshape(-1, 3)).reshape(P.shape)
                ok = ((pc[:, 0, 2] >= z_near) & (pc[:, 1, 2] >= z_near)).tolist()
                uv = cam.project(pc.reshape(-1, 3)).reshape(len(vis), 2, 2)
                depth = np.linalg.norm(P - cam_pos, axis=2).mean(axis=1).tolist()
                ipts, isize, ext = _segments(
                    uv[:, 0], uv[:, 1],
                    f * 2 * self._post_radii[vis] / (0.5 * (pc[:, 0, 2] + pc[:, 1, 2])))
                for j, pi in enumerate(vis.tolist()):
                    if ok[j]:
                        prims.append(_make_prim(depth[j], 0, ipts[j], isize[j], ext[j],
                                                self._posts[pi].bgr, _OCCLUDER_ID))
        # walls: small box pieces, each as its silhouette plus its lit top face -------------
        for wall, boxes, mids in zip(self._walls, self._wall_pieces, self._wall_mids, strict=True):
            pc_all = pose.world_to_cam(boxes.reshape(-1, 3)).reshape(boxes.shape)
            uv_all = cam.project(pc_all.reshape(-1, 3)).reshape(boxes.shape[0], 8, 2)
            with np.errstate(invalid="ignore"):
                show = (np.all(pc_all[:, :, 2] >= z_near, axis=1)
                        & (uv_all[:, :, 0].max(axis=1) >= 0) & (uv_all[:, :, 0].min(axis=1) <= W)
                        & (uv_all[:, :, 1].max(axis=1) >= 0) & (uv_all[:, :, 1].min(axis=1) <= H))
            if not show.any():
                continue
            dist_all = np.linalg.norm(mids - cam_pos, axis=1).tolist()
            for i in np.flatnonzero(show).tolist():
                uv = uv_all[i]
                k = 0.92 + 0.08 * ((i * 5) % 3) / 2
                hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
                prims.append(_Prim(dist_all[i], 1, hull, 0.0, _shade(wall.bgr, 0.8 * k),
                                   _OCCLUDER_ID))
                top = uv[4:8][[0, 1, 3, 2]]
                prims.append(_Prim(dist_all[i] - 1e-3, 1, top, 0.0,
                                   _shade(wall.bgr, 1.15 * k), _OCCLUDER_ID))
        return prims, person_prims, shadows, states

    def _ground_ellipse(self, centre_ne, a_m, b_m, angle_rad, n=14):
        """Ellipse on the ground: (n, 3) NED points, semi-axes ``a_m``, ``b_m``, rotated."""
        if n not in _UNIT_CIRCLES:
            th = np.linspace(0, 2 * math.pi, n, endpoint=False)
            _UNIT_CIRCLES[n] = (np.cos(th), np.sin(th))
        cos_t, sin_t = _UNIT_CIRCLES[n]
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        x = a_m * cos_t
        y = b_m * sin_t
        pts = np.zeros((n, 3))
        pts[:, 0] = centre_ne[0] + c * x - s * y
        pts[:, 1] = centre_ne[1] + s * x + c * y
        return pts

    def _draw_shadows(self, img: np.ndarray, shadows, Hg: np.ndarray) -> None:
        """Darken the ground under the shadow polygons by 40 % (soft, anti-aliased edges).

        ``shadows`` holds (polygon (k, 3) NED on the ground, strength 0..1): the strength scales
        the darkening (a person's shadow falling in a baked tree shadow has strength ≈ 0).

        Shadows whose boxes overlap go into one mask first, so overlapping shadows do not darken
        twice; each cluster is processed in its own region of the image.
        """
        if not shadows:
            return
        W, H = self.camera.size
        strength = [s for _, s in shadows]
        shadows = [p for p, _ in shadows]
        n = len(shadows[0])
        g = np.vstack(shadows)
        g[:, 2] = 1.0
        # shadows lie on the ground: the ground homography projects them exactly (z = 0)
        q = (g @ Hg.T).reshape(len(shadows), n, 3)
        ok = np.all(q[:, :, 2] > self.params.z_near_m, axis=1)  # q_z is the depth
        if not np.any(ok):
            return
        uv = q[ok, :, :2] / q[ok, :, 2:3]
        idx = np.flatnonzero(ok).tolist()  # uv row → shadow
        # one region per cluster of overlapping shadow boxes: only pixels near a shadow are
        # touched, and a pixel under two shadows is still darkened once (one mask per cluster)
        lo = np.maximum(np.floor(uv.min(axis=1)) - 2, 0)  # 2 px for the anti-aliased edge
        hi = np.minimum(np.ceil(uv.max(axis=1)) + 3, (W, H))
        rects = np.column_stack((lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]))  # x0, x1, y0, y1
        keep = (rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])
        for members, (x0, x1, y0, y1) in _clusters(rects[keep], np.flatnonzero(keep)):
            roi = img[y0:y1, x0:x1]
            mask = np.zeros(roi.shape[:2], np.uint8)
            # one convex fill per shadow: a single fillPoly of several polygons would use the
            # even-odd rule and leave a lit hole where two shadows overlap
            for i in members:
                value = int(round(255 * strength[idx[i]]))
                if value > 0:
                    cv2.fillConvexPoly(mask, np.round((uv[i] - (x0, y0)) * _ONE).astype(np.int32),
                                       value, cv2.LINE_AA, _SHIFT)
            loss = cv2.multiply(roi, cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR), scale=0.4 / 255.0)
            cv2.subtract(roi, loss, dst=roi)

    def _draw_solids(self, img, prims, person_prims, states, pose):
        cam = self.camera
        W, H = cam.size
        aa = cv2.LINE_AA if self.params.antialias else cv2.LINE_8
        # geometric boxes (unclipped) of each person from their primitives
        boxes = {}
        for pid, mine in person_prims.items():
            if not mine:
                boxes[pid] = None
                continue
            ext = np.array([p.ext for p in mine])
            boxes[pid] = (ext[:, 0].min(), ext[:, 1].min(), ext[:, 2].max(), ext[:, 3].max())
        clipped = {}
        for pid, b in boxes.items():
            if b is None:
                clipped[pid] = None
                continue
            x0, y0 = max(b[0], 0.0), max(b[1], 0.0)
            x1, y1 = min(b[2], float(W)), min(b[3], float(H))
            clipped[pid] = (x0, y0, x1, y1) if (x1 > x0 and y1 > y0) else None
        live = [c for c in clipped.values() if c is not None]
        idb = self._id_buf
        idb.fill(0)
        prims.sort(key=lambda p: -p.depth)
        line, poly, circle = cv2.line, cv2.fillConvexPoly, cv2.circle
        x_hi, y_hi = W + 1.0, H + 1.0
        for p in prims:
            e = p.ext
            if e[2] < -1.0 or e[0] > x_hi or e[3] < -1.0 or e[1] > y_hi:
                continue  # wholly outside the image (anti-aliased edge included): no pixel
            kind, oid = p.kind, p.oid
            if oid == _OCCLUDER_ID:
                # into the id buffer only where it may hide a person (a plain loop: no
                # generator per primitive)
                ids = False
                for c in live:
                    if e[0] < c[2] and e[2] > c[0] and e[1] < c[3] and e[3] > c[1]:
                        ids = True
                        break
            else:
                ids = oid != _COSMETIC_ID
            # (the primitive drawn inline: this loop runs for every part of every frame)
            if kind == 0:
                a, b = p.ipts
                line(img, a, b, p.bgr, p.isize, aa, _SHIFT)
                if ids:
                    line(idb, a, b, oid, p.isize, cv2.LINE_8, _SHIFT)
            elif kind == 1:
                poly(img, p.ipts, p.bgr, aa, _SHIFT)
                if ids:
                    poly(idb, p.ipts, oid, cv2.LINE_8, _SHIFT)
            else:
                circle(img, p.ipts, p.isize, p.bgr, -1, aa, _SHIFT)
                if ids:
                    circle(idb, p.ipts, p.isize, oid, -1, cv2.LINE_8, _SHIFT)
        truths = {}
        for person in self.world.people:
            pid = person.person_id
            st = states[pid]
            hips = st.position_ned_m + np.array([0.0, 0.0, -0.5 * person.appearance.height_m])
            pcam = pose.world_to_cam(hips[None])[0]
            c = clipped.get(pid)
            if c is None:
                truths[pid] = PersonTruth(pid, None, 0.0, st.position_ned_m, st.velocity_ned_mps, pcam)
                continue
            # the person's own silhouette, rasterised alone on a canvas around its unclipped
            # projected extent (which may reach beyond the image), limited to ±1 image size
            b = boxes[pid]
            cx0 = max(int(math.floor(b[0])) - 1, -W)
            cy0 = max(int(math.floor(b[1])) - 1, -H)
            cx1 = min(int(math.ceil(b[2])) + 2, 2 * W)
            cy1 = min(int(math.ceil(b[3])) + 2, 2 * H)
            alone = np.zeros((cy1 - cy0, cx1 - cx0), np.uint8)
            for p in person_prims[pid]:
                _draw(alone, p, 1, cv2.LINE_8, offset=(cx0, cy0))
            n_total = int(np.count_nonzero(alone))
            # the part inside the image
            ix0, iy0 = max(cx0, 0), max(cy0, 0)
            ix1, iy1 = min(cx1, W), min(cy1, H)
            inside = alone[iy0 - cy0 : iy1 - cy0, ix0 - cx0 : ix1 - cx0]
            if n_total == 0 or inside.size == 0 or not inside.any():
                truths[pid] = PersonTruth(pid, None, 0.0, st.position_ned_m, st.velocity_ned_mps,
                                          pcam)
                continue
            bx, by, bw, bh = cv2.boundingRect(inside)
            n_vis = int(np.count_nonzero(idb[iy0:iy1, ix0:ix1] == pid))
            vis = min(n_vis / n_total, 1.0)
            box = PixelBox(float(ix0 + bx), float(iy0 + by), float(bw), float(bh))
            truths[pid] = PersonTruth(pid, box, float(vis), st.position_ned_m,
                                      st.velocity_ned_mps, pcam)
        return truths

    # -- light and sensor -----------------------------------------------------------------------
    def _light_and_sensor(self, img, Hg, cam_ne, t_s, omega, sky_poly) -> None:
        cam = self.camera
        W, H = cam.size
        lights = self.world.lighting
        gain = lights.exposure_at(t_s)
        if self._cloud_map is not None:
            cl = lights.clouds
            s = 8
            w_s, h_s = (W + s - 1) // s, (H + s - 1) // s
            off_n = cl.wind_ne_mps[0] * t_s
            off_e = cl.wind_ne_mps[1] * t_s
            A = np.array([[0.0, 1.0 / cl.map_m_per_px, -off_e / cl.map_m_per_px],
                          [-1.0 / cl.map_m_per_px, 0.0, off_n / cl.map_m_per_px],
                          [0.0, 0.0, 1.0]])
            S = np.array([[s, 0, (s - 1) / 2.0], [0, s, (s - 1) / 2.0], [0, 0, 1.0]])
            Hinv = self._ground_inverse(Hg)
            M = A @ Hinv @ S
            small = cv2.warpPerspective(self._cloud_map, M, (w_s, h_s),
                                        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_WRAP)
            # fade the shadows out with distance: far away the map is minified into streaks
            # (and a hazy distance washes contrast out anyway)
            g = self._cloud_grid @ (Hinv @ S).T
            with np.errstate(divide="ignore", invalid="ignore"):
                gn, ge = g[:, 0] / g[:, 2], g[:, 1] / g[:, 2]
                d = np.hypot(gn - cam_ne[0], ge - cam_ne[1])
            w = np.where(g[:, 2] > 0, np.clip((120.0 - d) / 60.0, 0.0, 1.0), 0.0)
            w = self._cloud_iy @ w.reshape(self._cloud_fade_shape) @ self._cloud_ix.T
            small = 1.0 - (1.0 - small) * w.astype(np.float32)
            small = np.clip(small * (128.0 * gain), 0, 255).astype(np.uint8)
            if sky_poly is not None and len(sky_poly) >= 3:
                pts = np.round((sky_poly / s) * _ONE).astype(np.int32)
                cv2.fillPoly(small, [pts], int(min(128 * gain, 255)), cv2.LINE_8, _SHIFT)
            full = cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
            full3 = cv2.cvtColor(full, cv2.COLOR_GRAY2BGR)
            cv2.multiply(img, full3, dst=img, scale=1.0 / 128.0)
        elif abs(gain - 1.0) > 1e-4:
            lut = np.clip(np.arange(256) * gain, 0, 255).astype(np.uint8)
            cv2.LUT(img, lut, dst=img)
        # motion blur from the angular rate: image velocity ≈ f·(ω_y, −ω_x) (+ roll about centre)
        f = cam.focal_px
        t_exp = self.params.exposure_time_s
        roll_px = abs(omega[2]) * 0.5 * math.hypot(W, H) / 2
        bx = abs(f * omega[1] * t_exp) + roll_px * t_exp
        by = abs(f * omega[0] * t_exp) + roll_px * t_exp
        kx = int(min(round(bx), self.params.max_blur_px))
        ky = int(min(round(by), self.params.max_blur_px))
        if kx >= 2 or ky >= 2:
            cv2.blur(img, (max(kx, 1), max(ky, 1)), dst=img)
        if self.params.noise_std_dn > 0:
            # the pool's offset for this frame: a hash of (seed, time in µs) — deterministic,
            # and a few hundred times cheaper than seeding a generator per frame
            h = _mix64(self.params.noise_seed * 0x9E3779B97F4A7C15 + (int(round(t_s * 1e6))
                                                                      & 0xFFFFFFFFFFFF))
            dx, dy = h % self._pad, (h >> 32) % self._pad
            cv2.add(img, self._noise_pos[dy : dy + H, dx : dx + W], dst=img)
            cv2.subtract(img, self._noise_neg[dy : dy + H, dx : dx + W], dst=img)


def _clip_polygon(poly: np.ndarray, line: np.ndarray, thr: float) -> np.ndarray:
    """Sutherland–Hodgman: the part of convex polygon (k, 2) with ``a·u + b·v + c ≥ thr``."""
    out = []
    n = len(poly)
    vals = poly @ line[:2] + line[2] - thr
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        vp, vq = vals[i], vals[(i + 1) % n]
        if vp >= 0:
            out.append(p)
        if (vp >= 0) != (vq >= 0):
            t = vp / (vp - vq)
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 2))


def _clusters(rects: np.ndarray, ids: np.ndarray):
    """Group rectangles (n, 4) as (x0, x1, y0, y1) into clusters of overlapping ones.

    Returns a list of (member ids, (x0, x1, y0, y1) integer bounding rectangle of the cluster);
    rectangles of different clusters do not overlap.
    """
    groups = [([int(i)], [float(v) for v in r]) for i, r in zip(ids, rects, strict=True)]
    merged = True
    while merged and len(groups) > 1:
        merged = False
        out: list = []
        for m, r in groups:
            for g in out:
                q = g[1]
                if r[0] < q[1] and q[0] < r[1] and r[2] < q[3] and q[2] < r[3]:
                    g[0].extend(m)
                    q[0], q[1] = min(q[0], r[0]), max(q[1], r[1])
                    q[2], q[3] = min(q[2], r[2]), max(q[3], r[3])
                    merged = True
                    break
            else:
                out.append((m, r))
        groups = out
    return [(sorted(m), tuple(int(v) for v in r)) for m, r in groups]


def _mix64(x: int) -> int:
    """SplitMix64's finaliser: a 64-bit integer hash with every input bit spread."""
    x &= 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


def _hat_matrix(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights (len(x), len(knots)): row i interpolates at ``x[i]``."""
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2)
    t = (x - knots[j]) / (knots[j + 1] - knots[j])
    m = np.zeros((len(x), len(knots)))
    m[np.arange(len(x)), j] = 1.0 - t
    m[np.arange(len(x)), j + 1] = t
    return m
