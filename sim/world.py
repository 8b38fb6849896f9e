"""The static world and its light: a textured ground plane, occluders, lighting over time.

The ground is one pre-rendered texture image (grass with mowing stripes and clumps, dirt
paths, asphalt patches with painted lines, scattered stones), generated from a seed, plus a
mip pyramid so distant ground is sampled without aliasing. The renderer maps it into the
image with one homography per pyramid band.

Occluders (trees, posts, walls) are simple solids described in NED metres on z = 0.
Lighting is a function of time: an exposure gain ramp and cloud shadows drifting with the wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "GroundParams",
    "GroundTexture",
    "make_ground",
    "Tree",
    "Post",
    "Wall",
    "Occluder",
    "CloudShadows",
    "Lighting",
    "World",
    "WorldError",
]


class WorldError(ValueError):
    """A world description is inconsistent (sizes, colours, target id)."""


@dataclass(frozen=True)
class GroundParams:
    """Procedural ground texture.

    Attributes
    ----------
    size_m : float
        Side of the square textured area centred on the origin, metres (10..1000). Outside it
        the ground continues in the mean grass colour. Default 160 m.
    m_per_px : float
        Texture resolution, metres per texel (0.01..0.5). 0.05 m keeps a 10 m-distant view at
        640 px sharp; memory is 3·(size/m_per_px)² bytes (default ≈ 31 MB). Default 0.05.
    n_paths : int
        Dirt/gravel footpaths crossing the area (0..20). Default 3.
    n_asphalt : int
        Asphalt patches (car parks, courts) (0..50). Default 4.
    """

    size_m: float = 160.0
    m_per_px: float = 0.05
    n_paths: int = 3
    n_asphalt: int = 4

    def __post_init__(self) -> None:
        if not 10.0 <= self.size_m <= 1000.0:
            raise WorldError(f"ground size {self.size_m} m is outside 10..1000 m")
        if not 0.01 <= self.m_per_px <= 0.5:
            raise WorldError(f"ground resolution {self.m_per_px} m/px is outside 0.01..0.5")
        if self.size_m / self.m_per_px > 8192:
            raise WorldError(
                f"ground texture would be {self.size_m / self.m_per_px:.0f} px wide (max 8192): "
                "raise m_per_px or lower size_m"
            )


@dataclass(frozen=True)
class GroundTexture:
    """A square texture on the ground plane.

    Texel (col, row) of level 0 covers north ∈ ``origin_n − row·m_per_px`` … (rows go south)
    and east ∈ ``origin_e + col·m_per_px``: the image is a map with north up and east right.

    Attributes
    ----------
    levels : tuple of np.ndarray
        Mip pyramid, uint8 (h, w, 3) BGR; level k has texels of ``m_per_px · 2^k`` metres.
    m_per_px : float
    origin_ne_m : (float, float)
        NED north/east of the centre of texel (0, 0) of level 0.
    border_bgr : tuple of int
        Colour of the ground outside the texture.
    """

    levels: tuple[np.ndarray, ...]
    m_per_px: float
    origin_ne_m: tuple[float, float]
    border_bgr: tuple[int, int, int]

    def ground_to_texel(self, level: int = 0) -> np.ndarray:
        """Affine (3, 3) taking ground (north, east, 1) to texel (col, row, 1) of ``level``.

        Level k's texel centres sit at ``(i + 0.5)·2^k − 0.5`` level-0 texels (pyrDown's grid).
        """
        s = 2.0**level
        A = np.array(
            [
                [0.0, 1.0 / self.m_per_px, -self.origin_ne_m[1] / self.m_per_px],
                [-1.0 / self.m_per_px, 0.0, self.origin_ne_m[0] / self.m_per_px],
                [0.0, 0.0, 1.0],
            ]
        )
        L = np.array([[1.0 / s, 0.0, 0.5 / s - 0.5], [0.0, 1.0 / s, 0.5 / s - 0.5], [0, 0, 1.0]])
        return L @ A

    def sample(self, north_m: float, east_m: float) -> np.ndarray:
        """Level-0 texel colour (3,) nearest to a ground point (border colour outside)."""
        col, row, _ = self.ground_to_texel(0) @ np.array([north_m, east_m, 1.0])
        tex = self.levels[0]
        c, r = int(round(col)), int(round(row))
        if 0 <= r < tex.shape[0] and 0 <= c < tex.shape[1]:
            return tex[r, c].copy()
        return np.array(self.border_bgr, dtype=np.uint8)


def _octave_noise(rng: np.random.Generator, shape: tuple[int, int], cells: list[int]) -> np.ndarray:
    """Sum of smooth random fields (value noise), float32 in about −1..1."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    for n in cells:
        n = max(int(n), 2)
        small = rng.standard_normal((n, max(int(n * w / h), 2))).astype(np.float32)
        out += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.6
    return out / total


def make_ground(
    seed: int,
    params: GroundParams = GroundParams(),  # noqa: B008 (frozen)
    centre_ne_m: tuple[float, float] = (0.0, 0.0),
) -> GroundTexture:
    """Generate the ground texture for ``seed`` (deterministic; ≈ 1–2 s at the default size).

    The textured square of side ``params.size_m`` is centred on ``centre_ne_m`` (north, east
    metres), so a scenario can centre it on where its people walk.
    """
    rng = np.random.default_rng([seed, 0x6E0D])
    n = int(round(params.size_m / params.m_per_px))
    mpp = params.m_per_px
    # grass: green hue with large patches, mowing stripes, clumps and per-texel grain
    big = _octave_noise(rng, (n, n), [max(n // 400, 2), max(n // 120, 3), max(n // 40, 4)])
    fine = _octave_noise(rng, (n, n), [max(n // 8, 4)])
    stripe_w_px = max(6.0 / mpp, 4.0)
    stripe_angle = rng.uniform(0, math.pi)
    ax = np.arange(n, dtype=np.float32) * np.float32(math.pi / stripe_w_px)
    # luminance built in place: full-size float temporaries dominate the generator's memory
    lum = np.add.outer(ax * np.float32(math.sin(stripe_angle)),
                       ax * np.float32(math.cos(stripe_angle)))
    np.sin(lum, out=lum)
    np.sign(lum, out=lum)
    stripe = None
    lum *= 0.06
    lum += 1.0
    lum += 0.22 * big
    lum += 0.10 * fine
    grain = rng.standard_normal((n, n)).astype(np.float32)
    grain = cv2.GaussianBlur(grain, (0, 0), 0.8)
    grain *= 1.6
    lum += 0.07 * grain
    base = np.array([48.0, 118.0, 82.0], np.float32)  # BGR grass
    tex = np.empty((n, n, 3), np.float32)
    for ch, (extra, field_) in enumerate(((8.0, big), (-10.0, fine), (14.0, big))):
        np.multiply(lum, base[ch], out=tex[..., ch])
        tex[..., ch] += extra * field_
    del lum, stripe, big, fine

    def blend(mask_u8: np.ndarray, sigma_px: float, colour, grain_amp: float) -> None:
        """Blend ``colour`` where ``mask_u8`` > 0, edges softened by a Gaussian of sigma_px.

        Works inside the mask's bounding rectangle (plus the blur's reach) only: patches are
        small against the texture, and full-size float temporaries would dominate memory.
        """
        x, y, w, h = cv2.boundingRect(mask_u8)
        if w == 0 or h == 0:
            return
        m_px = int(math.ceil(3 * sigma_px)) + 1
        x0, y0 = max(x - m_px, 0), max(y - m_px, 0)
        x1, y1 = min(x + w + m_px, n), min(y + h + m_px, n)
        m = mask_u8[y0:y1, x0:x1].astype(np.float32) / 255.0
        if sigma_px > 0:
            m = cv2.GaussianBlur(m, (0, 0), sigma_px)
        m = m[..., None]
        col = np.asarray(colour, np.float32) * (1.0 + grain_amp * grain[y0:y1, x0:x1, None])
        roi = tex[y0:y1, x0:x1]
        roi[:] = roi * (1.0 - m) + col * m

    px = 1.0 / mpp
    # asphalt patches: rotated rectangles with painted lines
    for _ in range(params.n_asphalt):
        mask = np.zeros((n, n), np.uint8)
        c = rng.uniform(0.1 * n, 0.9 * n, 2)
        size = rng.uniform(8, 25, 2) * px
        ang = rng.uniform(0, 180)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(size[0]), float(size[1])), ang))
        cv2.fillPoly(mask, [np.round(box).astype(np.int32)], 255)
        grey = rng.uniform(70, 100)
        blend(mask, 0.15 * px, (grey, grey, grey + 4), 0.18)
        lines = np.zeros((n, n), np.uint8)
        u = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
        vdir = np.array([-u[1], u[0]])
        for k in np.arange(-size[0] / 2 + 2.5 * px, size[0] / 2, 2.5 * px):
            p0 = c + u * k - vdir * size[1] * 0.4
            p1 = c + u * k + vdir * size[1] * 0.0
            cv2.line(lines, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 255,
                     max(int(0.1 * px), 1))
        blend(cv2.bitwise_and(lines, mask), 0.3, (200, 205, 210), 0.05)
        del mask, lines
    # footpaths: smooth random curves of packed dirt / gravel
    for _ in range(params.n_paths):
        mask = np.zeros((n, n), np.uint8)
        p = rng.uniform(0, n, 2)
        heading = rng.uniform(-math.pi, math.pi)
        pts = []
        for _k in range(int(n / (2 * px)) + 2):
            pts.append(p.copy())
            heading += rng.normal(0, 0.12)
            p = p + 2 * px * np.array([math.cos(heading), math.sin(heading)])
        width = max(int(rng.uniform(1.5, 3.0) * px), 2)
        cv2.polylines(mask, [np.round(np.array(pts)).astype(np.int32)], False, 255, width)
        blend(mask, 0.2 * px, (95, 140, 165), 0.25)
        del mask
    # scattered stones / flowers / dark clumps (small, high contrast features)
    n_spots = int((params.size_m**2) * 0.25)
    spots = rng.uniform(0, n, (n_spots, 2)).astype(np.int32)
    radii = np.maximum((rng.uniform(0.03, 0.12, n_spots) * px).astype(np.int32), 1)
    kinds = rng.integers(0, 3, n_spots)
    palette = ((170, 175, 180), (40, 70, 45), (120, 200, 230))
    for (x, y), r, kd in zip(spots, radii, kinds, strict=True):
        cv2.circle(tex, (int(x), int(y)), int(r), palette[kd], -1)
    level0 = np.clip(tex, 0, 255).astype(np.uint8)
    levels = [level0]
    while min(levels[-1].shape[:2]) > 64 and len(levels) < 6:
        levels.append(cv2.pyrDown(levels[-1]))
    border = tuple(int(v) for v in level0.reshape(-1, 3).mean(axis=0))
    half = params.size_m / 2.0
    # texel (0, 0) is the north-west corner's centre
    origin = (centre_ne_m[0] + half - 0.5 * mpp, centre_ne_m[1] - half + 0.5 * mpp)
    return GroundTexture(tuple(levels), mpp, origin, border)


# -- occluders ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Tree:
    """A tree: a trunk cylinder and a crown of overlapping spheres.

    Attributes: ``ne_m`` base position (north, east, metres); ``trunk_radius_m`` (0.05..1);
    ``trunk_height_m`` height of the crown's bottom (0.5..10); ``crown_radius_m`` (0.5..6);
    ``crown_bgr`` leaf colour; ``seed`` for the crown's lumps.
    """

    ne_m: tuple[float, float]
    trunk_radius_m: float = 0.18
    trunk_height_m: float = 2.2
    crown_radius_m: float = 2.0
    crown_bgr: tuple[int, int, int] = (40, 100, 45)
    seed: int = 0

    def crown_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (k, 3) NED and radii (k,) of the crown's lumps (deterministic)."""
        rng = np.random.default_rng([self.seed, 0x7EE])
        r = self.crown_radius_m
        cz = -(self.trunk_height_m + 0.8 * r)
        centres = [(self.ne_m[0], self.ne_m[1], cz)]
        radii = [0.8 * r]
        for _ in range(4):
            a = rng.uniform(0, 2 * math.pi)
            d = rng.uniform(0.3, 0.55) * r
            centres.append((self.ne_m[0] + d * math.cos(a), self.ne_m[1] + d * math.sin(a),
                            cz + rng.uniform(-0.3, 0.3) * r))
            radii.append(rng.uniform(0.45, 0.6) * r)
        return np.array(centres), np.array(radii)


@dataclass(frozen=True)
class Post:
    """A vertical post or pole (lamp post, bollard): ``ne_m``, ``radius_m``, ``height_m``."""

    ne_m: tuple[float, float]
    radius_m: float = 0.08
    height_m: float = 3.0
    bgr: tuple[int, int, int] = (70, 70, 75)


@dataclass(frozen=True)
class Wall:
    """A straight wall from ``start_ne_m`` to ``end_ne_m``: height, thickness (metres), colour."""

    start_ne_m: tuple[float, float]
    end_ne_m: tuple[float, float]
    height_m: float = 2.0
    thickness_m: float = 0.3
    bgr: tuple[int, int, int] = (120, 130, 150)

    def pieces(self, piece_m: float = 1.0) -> np.ndarray:
        """Boxes (k, 8, 3) NED of ≤ ``piece_m``-long pieces (painter's sort needs small parts)."""
        a = np.array(self.start_ne_m, np.float64)
        b = np.array(self.end_ne_m, np.float64)
        length = float(np.hypot(*(b - a)))
        if length < 1e-6:
            raise WorldError("a wall needs two different end points")
        k = max(int(math.ceil(length / piece_m)), 1)
        u = (b - a) / length
        n = np.array([-u[1], u[0]]) * (self.thickness_m / 2)
        boxes = np.empty((k, 8, 3))
        for i in range(k):
            p0 = a + u * (length * i / k)
            p1 = a + u * (length * (i + 1) / k)
            j = 0
            for z in (0.0, -self.height_m):
                for p in (p0, p1):
                    for sgn in (-1.0, 1.0):
                        q = p + sgn * n
                        boxes[i, j] = (q[0], q[1], z)
                        j += 1
        return boxes


Occluder = Tree | Post | Wall


# -- lighting -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CloudShadows:
    """Soft cloud shadows drifting over the ground.

    Attributes
    ----------
    seed : int
    cover : float
        Fraction of the ground in shadow (0..1). Default 0.4.
    darkness : float
        Light lost in full shadow (0..0.9). Default 0.45.
    scale_m : float
        Typical cloud size, metres (5..500). Default 40.
    wind_ne_mps : (float, float)
        Drift velocity of the shadows, m/s. Default (2, 1).
    """

    seed: int = 0
    cover: float = 0.4
    darkness: float = 0.45
    scale_m: float = 40.0
    wind_ne_mps: tuple[float, float] = (2.0, 1.0)
    map_m_per_px: float = field(default=2.0, repr=False)
    map_size_px: int = field(default=256, repr=False)

    def gain_map(self) -> np.ndarray:
        """Periodic gain map (n, n) float32 in 1−darkness..1 covering map_size·map_m_per_px m."""
        rng = np.random.default_rng([self.seed, 0xC10D])
        n = self.map_size_px
        cells = max(int(n * self.map_m_per_px / self.scale_m), 2)
        field_ = np.zeros((n, n), np.float32)
        # periodic value noise: tile the random grid so the map wraps seamlessly
        for k, amp in ((cells, 1.0), (cells * 2, 0.5), (cells * 4, 0.25)):
            small = rng.standard_normal((k, k)).astype(np.float32)
            tiled = np.tile(small, (3, 3))
            big = cv2.resize(tiled, (3 * n, 3 * n), interpolation=cv2.INTER_CUBIC)
            field_ += amp * big[n : 2 * n, n : 2 * n]
        thr = np.quantile(field_, 1.0 - self.cover)
        soft = np.clip((field_ - thr) / (0.35 * field_.std() + 1e-6), 0.0, 1.0)
        return (1.0 - self.darkness * soft).astype(np.float32)


@dataclass(frozen=True)
class Lighting:
    """Light over time.

    Attributes
    ----------
    exposure_keys : tuple of (t_s, gain)
        Piecewise-linear exposure gain (1 = nominal; 0.3..2.5), held outside the keys.
    clouds : CloudShadows or None
    sun_azimuth_rad : float
        Direction the sun is in, from north towards east (shadows fall the other way).
    sun_elevation_rad : float
        Sun height above the horizon (0.15..π/2); sets shadow lengths.
    """

    exposure_keys: tuple[tuple[float, float], ...] = ((0.0, 1.0),)
    clouds: CloudShadows | None = None
    sun_azimuth_rad: float = math.radians(150.0)
    sun_elevation_rad: float = math.radians(50.0)

    def exposure_at(self, t_s: float) -> float:
        ts = [k[0] for k in self.exposure_keys]
        gs = [k[1] for k in self.exposure_keys]
        return float(np.interp(t_s, ts, gs))


@dataclass(frozen=True)
class World:
    """Everything the camera can see. ``people[0]`` is not special; ``target_id`` names the target."""

    ground: GroundTexture
    people: tuple = ()
    target_id: int = 1
    occluders: tuple = ()
    lighting: Lighting = Lighting()

    def __post_init__(self) -> None:
        for o in self.occluders:
            if not isinstance(o, (Tree, Post, Wall)):
                raise WorldError(f"occluders must be Tree, Post or Wall, got {type(o).__name__}")
        for p in self.people:
            if not (hasattr(p, "person_id") and hasattr(p, "state_at")):
                raise WorldError(f"people must be sim.people.Person, got {type(p).__name__}")
        ids = [p.person_id for p in self.people]
        if len(set(ids)) != len(ids) or any(not 1 <= i <= 250 for i in ids):
            raise WorldError(f"person ids must be unique and in 1..250, got {ids}")
        if self.people and self.target_id not in ids:
            raise WorldError(f"target id {self.target_id} is not one of the people's ids {ids}")

    @property
    def target(self):
        for p in self.people:
            if p.person_id == self.target_id:
                return p
        raise WorldError("this world has no target person")
