"""Synthetic tracking sequences: a scenario seen from a scripted chase camera.

Until the follow controller flies the simulated vehicle, :class:`ChaseCamera` stands in for
it: it follows the target's *true* position with first-order lags and a smooth seeded wobble
(so the target drifts in the frame as it would under a real controller), and always aims the
stabilised gimbal at the target's torso. :func:`iter_frames` renders the scenario frame by
frame; :func:`write_otb_sequence` writes it in the OTB layout::

    NAME/img/00001.jpg …            frames
    NAME/groundtruth_rect.txt       1-based x,y,w,h per frame; "NaN,NaN,NaN,NaN" when the
                                    target is fully hidden or out of the image
    NAME/sim_truth.csv              per frame: time, visible fraction, box, relative position
                                    and velocity of the target w.r.t. the camera (NED)
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from sim.camera import CameraMount, CameraPose, PinholeCamera, camera_pose
from sim.render import RenderedFrame, Renderer, RenderParams, angular_rate_between
from sim.scenarios import Scenario

__all__ = ["ChaseParams", "ChaseCamera", "iter_frames", "write_otb_sequence", "SequenceWriteError"]


class SequenceWriteError(OSError):
    """The output folder cannot be written (exists and is not empty, or I/O failed)."""


@dataclass(frozen=True)
class ChaseParams:
    """The scripted chase camera.

    Attributes
    ----------
    follow_distance_m, height_m : float
        Desired horizontal distance behind the target and height above ground (m).
    position_lag_s : float
        Time constant of the camera's position following its desired point (s, > 0).
    heading_lag_s : float
        Time constant of the smoothed target direction that sets "behind" (s, > 0).
    aim_lag_s : float
        Time constant of the camera's yaw and pitch towards the target (s, > 0).
    aim_wobble_deg : float
        Amplitude of a smooth seeded aiming wobble, degrees (0..10).
    position_wobble_m : float
        Amplitude of a smooth seeded position wobble, metres (0..3).
    aim_height_m : float
        Height on the target the camera aims at (m).
    seed : int
    """

    follow_distance_m: float = 8.0
    height_m: float = 6.0
    position_lag_s: float = 1.0
    heading_lag_s: float = 1.5
    aim_lag_s: float = 0.3
    aim_wobble_deg: float = 1.5
    position_wobble_m: float = 0.4
    aim_height_m: float = 1.0
    seed: int = 0


def _wobble(t: float, seed: int, channel: int) -> float:
    """Smooth pseudo-random signal in about −1..1: three seeded sinusoids (0.05–0.6 Hz)."""
    rng = np.random.default_rng([seed, channel, 0x3B])
    freqs = rng.uniform(0.05, 0.6, 3)
    phases = rng.uniform(0, 2 * math.pi, 3)
    amps = np.array([0.6, 0.3, 0.2])
    return float(np.sum(amps * np.sin(2 * math.pi * freqs * t + phases)))


class ChaseCamera:
    """A camera that chases the scenario's target (deterministic, stepped at a fixed rate)."""

    def __init__(self, scenario: Scenario, params: ChaseParams = ChaseParams()):  # noqa: B008
        self.scenario = scenario
        self.params = params
        start = scenario.start
        self._pos = np.array(start.position_ned_m, dtype=np.float64)
        self._yaw = float(start.yaw_rad)
        self._pitch = float(start.gimbal_pitch_rad)
        self._dir = np.array([math.cos(start.yaw_rad), math.sin(start.yaw_rad)])
        self._vel = np.zeros(3)
        self._t = 0.0

    def step(self, t_s: float) -> tuple[CameraPose, np.ndarray]:
        """Advance to ``t_s`` (≥ the previous time) and return (pose, camera velocity NED)."""
        p = self.params
        dt = t_s - self._t
        if dt < 0:
            raise ValueError(f"time went backwards: {t_s} < {self._t}")
        self._t = t_s
        target = self.scenario.world.target.state_at(t_s)
        if dt > 0:
            if target.speed_mps > 0.3:
                v = target.velocity_ned_mps[:2] / target.speed_mps
                a = 1.0 - math.exp(-dt / p.heading_lag_s)
                d = self._dir + a * (v - self._dir)
                self._dir = d / max(np.hypot(*d), 1e-9)
            wob = p.position_wobble_m * np.array([_wobble(t_s, p.seed, k) for k in range(3)])
            desired = np.array([
                target.position_ned_m[0] - p.follow_distance_m * self._dir[0] + wob[0],
                target.position_ned_m[1] - p.follow_distance_m * self._dir[1] + wob[1],
                -p.height_m + 0.5 * wob[2],
            ])
            a = 1.0 - math.exp(-dt / p.position_lag_s)
            new = self._pos + a * (desired - self._pos)
            self._vel = (new - self._pos) / dt
            self._pos = new
        rel = target.position_ned_m - self._pos
        rel[2] -= p.aim_height_m  # aim at aim_height_m above the feet (z down)
        yaw_d = math.atan2(rel[1], rel[0]) + math.radians(p.aim_wobble_deg) * _wobble(t_s, p.seed, 7)
        pitch_d = -math.atan2(rel[2], math.hypot(rel[0], rel[1]))
        pitch_d += math.radians(p.aim_wobble_deg) * _wobble(t_s, p.seed, 8)
        if dt > 0:
            a = 1.0 - math.exp(-dt / p.aim_lag_s)
            err = (yaw_d - self._yaw + math.pi) % (2 * math.pi) - math.pi
            self._yaw += a * err
            self._pitch += a * (pitch_d - self._pitch)
        pose = camera_pose(self._pos, 0.0, 0.0, self._yaw, max(self._pitch, -math.pi / 2), 0.0,
                           CameraMount.gimbal())
        return pose, self._vel.copy()


def iter_frames(
    scenario: Scenario,
    camera: PinholeCamera,
    fps: float = 30.0,
    duration_s: float | None = None,
    render_params: RenderParams | None = None,
    chase: ChaseParams | None = None,
) -> Iterator[RenderedFrame]:
    """Render ``scenario`` from a :class:`ChaseCamera` at ``fps`` frames per second.

    Frame k is at t = k / fps, for t < ``duration_s`` (default: the scenario's duration).
    """
    if not (math.isfinite(fps) and 0.5 <= fps <= 240):
        raise ValueError(f"fps must be in 0.5..240, got {fps!r}")
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    renderer = Renderer(camera, scenario.world, render_params or RenderParams())
    cam = ChaseCamera(scenario, chase or ChaseParams(seed=scenario.seed))
    n = int(math.floor(duration * fps + 1e-9))
    prev = None
    for k in range(n):
        t = k / fps
        pose, vel = cam.step(t)
        rate = np.zeros(3) if prev is None else angular_rate_between(prev, pose, 1.0 / fps)
        prev = pose
        yield renderer.render(pose, t, rate, vel)


def write_otb_sequence(
    scenario: Scenario,
    out_dir,
    name: str | None = None,
    camera: PinholeCamera | None = None,
    fps: float = 30.0,
    duration_s: float | None = None,
    render_params: RenderParams | None = None,
    jpeg_quality: int = 92,
    chase: ChaseParams | None = None,
) -> pathlib.Path:
    """Write ``scenario`` as an OTB-layout sequence under ``out_dir/name`` and return its path.

    Ground-truth rows are the target's visible box (1-based x, y, w, h); a row is NaN when the
    target's visible fraction is 0 (fully occluded) or its box is empty (out of the image).

    Raises
    ------
    SequenceWriteError
        ``out_dir/name/img`` already holds files, or a frame could not be written.
    """
    camera = camera or PinholeCamera.from_fov_deg(640, 480, 80.0)
    name = name or scenario.name
    seq = pathlib.Path(out_dir) / name
    img_dir = seq / "img"
    if img_dir.is_dir() and any(img_dir.iterdir()):
        raise SequenceWriteError(f"{img_dir} already holds files; remove it or pick another name")
    img_dir.mkdir(parents=True, exist_ok=True)
    gt_lines, truth_lines = [], ["frame,t_s,visible_fraction,x,y,w,h,rel_n_m,rel_e_m,rel_d_m,"
                                 "rel_vn_mps,rel_ve_mps,rel_vd_mps,n_distractors_in_view"]
    for k, fr in enumerate(iter_frames(scenario, camera, fps, duration_s, render_params, chase),
                           start=1):
        path = img_dir / f"{k:05d}.jpg"
        if not cv2.imwrite(str(path), fr.image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]):
            raise SequenceWriteError(f"could not write {path}")
        tgt = fr.truth.target
        if tgt is None or tgt.box is None or tgt.visible_fraction <= 0.0:
            gt_lines.append("NaN,NaN,NaN,NaN")
            box = (math.nan,) * 4
        else:
            b = tgt.box
            gt_lines.append(f"{b.x + 1:.2f},{b.y + 1:.2f},{b.w:.2f},{b.h:.2f}")
            box = (b.x, b.y, b.w, b.h)
        rp = fr.truth.rel_position_ned_m
        rv = fr.truth.rel_velocity_ned_mps
        n_d = sum(1 for d in fr.truth.distractors if d.box is not None and d.visible_fraction > 0)
        vis = tgt.visible_fraction if tgt is not None else 0.0
        truth_lines.append(
            f"{k},{fr.truth.t_s:.4f},{vis:.4f},"
            + ",".join(f"{v:.2f}" for v in box) + ","
            + ",".join(f"{v:.3f}" for v in (*rp, *rv)) + f",{n_d}"
        )
    (seq / "groundtruth_rect.txt").write_text("\n".join(gt_lines) + "\n", encoding="utf-8")
    (seq / "sim_truth.csv").write_text("\n".join(truth_lines) + "\n", encoding="utf-8")
    return seq
