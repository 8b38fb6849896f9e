"""The camera and the world of an external vehicle: render the scenario from its reported pose.

:class:`ExternalCamera` takes the :class:`~sim.external.observer.TelemetryObserver`'s latest
pose and renders the scenario's world and people from it (:mod:`sim.render`) at the camera's
frame rate **in the autopilot's time**, with one :class:`TruthRecord` per frame.

* Frame k is due at autopilot time ``t0 + k / fps`` (t0 = the first pose); it is rendered from
  the first attitude sample at or after that time (up to a quarter period early counts) and
  stamped with that sample's time. When the
  renderer cannot keep up (a SITL running several times faster than real time), the frames in
  between are skipped, not delayed: the next frame rendered is the one due now and its record
  says how many were skipped.
* The world is placed once, at the first pose (:class:`~sim.external.pose.WorldAnchor`): the
  vehicle's position then at the scenario's start position (by default 8 m behind the target)
  and, with ``align_heading``, turned so that the vehicle's heading at that moment is the
  scenario's start heading (the target is then straight ahead whatever way the SITL vehicle was
  spawned, and wherever it flies when the camera joins).
* The scenario's clock starts when the vehicle first reports ``start_height_m`` above home
  and no longer climbs (the take-off has ended; 0: at the first pose); until then people stand
  where they start. Scenario time is autopilot
  time since that moment, so people walk at their speed in the vehicle's time, whatever the
  SITL's speed-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.camera import CameraMount, CameraPose, PinholeCamera, camera_pose
from sim.external.observer import TelemetryObserver
from sim.external.pose import VehiclePose, WorldAnchor, wrap_pi
from sim.render import RenderedFrame, Renderer, RenderParams, angular_rate_between
from sim.scenarios import Scenario

__all__ = ["ExternalCamera", "ExternalCameraParams", "ExternalFrame", "TruthRecord"]


@dataclass(frozen=True)
class ExternalCameraParams:
    """How the external vehicle's camera and world behave.

    Attributes
    ----------
    fps : float
        Frame rate in autopilot time, frames/s (1..120). Default 30.
    start_height_m : float
        The scenario clock starts when the reported height above home is at least this and the
        vehicle has stopped climbing (vertical speed within ``start_max_climb_mps``) — metres,
        0..100; 0 = at the first pose. Default 2 m: people wait for the take-off to end.
    start_max_climb_mps : float
        The "stopped climbing" threshold, m/s (0.05..5). Default 0.3.
    home_ne_m : tuple of 2 float or None
        Where home is in the scenario's world (north, east metres); None = place the world so
        that the vehicle's first reported position is the scenario's start position
        (``follow_distance_m`` behind the target) — home itself when the camera starts before
        the take-off, the vehicle wherever it is when the camera joins a flight.
    align_heading : bool
        Turn the world so that the vehicle's first reported heading is the scenario's start
        heading (default True); False keeps the autopilot's north as the world's north.
    """

    fps: float = 30.0
    start_height_m: float = 2.0
    start_max_climb_mps: float = 0.3
    home_ne_m: tuple[float, float] | None = None
    align_heading: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 120.0):
            raise ValueError(f"fps must be in 1..120, got {self.fps!r}")
        if not (math.isfinite(self.start_height_m) and 0.0 <= self.start_height_m <= 100.0):
            raise ValueError(f"start_height_m must be in 0..100 m, got {self.start_height_m!r}")
        if not (math.isfinite(self.start_max_climb_mps) and 0.05 <= self.start_max_climb_mps <= 5.0):
            raise ValueError(f"start_max_climb_mps must be in 0.05..5 m/s, got "
                             f"{self.start_max_climb_mps!r}")
        if self.home_ne_m is not None and (len(self.home_ne_m) != 2 or not all(
                math.isfinite(v) for v in self.home_ne_m)):
            raise ValueError(f"home_ne_m must be 2 finite metres, got {self.home_ne_m!r}")


def _tuple(a, nd: int = 4):
    return None if a is None else [round(float(v), nd) for v in np.asarray(a).reshape(-1)]


@dataclass(frozen=True)
class TruthRecord:
    """The simulator's truth for one frame (one JSON line of ``truth.jsonl``).

    Attributes
    ----------
    frame : int
        Frame index: the frame slot ``round((t_s − t0)·fps)`` (gaps = skipped frames).
    t_s : float
        Autopilot time of the frame, seconds since the autopilot's boot.
    world_t_s : float
        Scenario time (0 until the scenario clock starts).
    started : bool
        Whether the scenario clock runs.
    local_s : float
        The camera process's clock when the frame was rendered (for latency checks).
    target_ne_m : (2,)
        The target's feet, world north/east, metres.
    vehicle_ned_m, vehicle_vel_ned_mps : (3,)
        The autopilot's reported position/velocity, world frame.
    vehicle_yaw_rad : float
        Reported heading, world frame.
    height_m : float
        Reported height above home.
    gimbal_pitch_rad, gimbal_yaw_rad : float
        The camera head's angles used (pitch w.r.t. horizon, yaw w.r.t. the body).
    gimbal_source, position_source : str
        Where those came from (message name, ``"simulated"``, ``"fixed"``).
    distance_m : float
        Horizontal distance vehicle → target's feet (m).
    box : (x, y, w, h) or None
        The target's silhouette box, pixels, 0-based; None when not in the image.
    visible_fraction : float
        0..1: share of the silhouette seen (occlusion and the image border lower it).
    in_image : bool
        The target's body centre (hips) projects inside the image, in front of the camera.
    centre_px : (u, v) or None
        That projection (pixels), when in front of the camera.
    rel_position_ned_m : (3,)
        Target's feet minus the camera's position, world NED metres (the true relative position).
    frames_skipped : int
        Frame slots skipped just before this frame (the renderer fell behind).
    home_ne_m : (2,)
        Where home is in the world (the anchor), metres.
    """

    frame: int
    t_s: float
    world_t_s: float
    started: bool
    local_s: float
    target_ne_m: tuple
    vehicle_ned_m: tuple
    vehicle_vel_ned_mps: tuple
    vehicle_yaw_rad: float
    height_m: float
    gimbal_pitch_rad: float
    gimbal_yaw_rad: float
    gimbal_source: str
    position_source: str
    distance_m: float
    box: tuple | None
    visible_fraction: float
    in_image: bool
    centre_px: tuple | None
    rel_position_ned_m: tuple
    frames_skipped: int
    home_ne_m: tuple

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class ExternalFrame:
    """A rendered frame: the image (uint8 H×W×3 BGR), the renderer's full truth and the record."""

    image: np.ndarray
    rendered: RenderedFrame
    record: TruthRecord
    pose: VehiclePose  # world frame


class ExternalCamera:
    """Renders the scenario from the observer's latest pose (see the module notes).

    Parameters
    ----------
    scenario : Scenario
    camera : PinholeCamera
    observer : TelemetryObserver
    params : ExternalCameraParams
    render_params : RenderParams
    """

    def __init__(self, scenario: Scenario, camera: PinholeCamera, observer: TelemetryObserver,
                 params: ExternalCameraParams | None = None,
                 render_params: RenderParams | None = None) -> None:
        self.scenario = scenario
        self.camera = camera
        self.observer = observer
        self.params = params if params is not None else ExternalCameraParams()
        self.renderer = Renderer(camera, scenario.world, render_params or RenderParams())
        fixed = observer.config.gimbal_mode == "fixed"
        self.mount = (CameraMount.fixed(observer.config.initial_gimbal_pitch_rad) if fixed
                      else CameraMount.gimbal())
        self.anchor: WorldAnchor | None = None
        self.start_t_s: float | None = None
        self.frames = 0
        self.frames_skipped = 0
        self._t0: float | None = None
        self._last_slot = -1
        self._prev: tuple[float, CameraPose] | None = None

    @property
    def started(self) -> bool:
        return self.start_t_s is not None

    def world_time(self, t_s: float) -> float:
        """Scenario time at autopilot time ``t_s`` (0 before the start)."""
        return 0.0 if self.start_t_s is None else max(0.0, t_s - self.start_t_s)

    def _place_world(self, pose: VehiclePose) -> WorldAnchor:
        """The anchor: the vehicle's first position at the scenario's start (or home at
        ``home_ne_m``), turned so that its first heading is the start heading."""
        rot = (wrap_pi(self.scenario.start.yaw_rad - pose.yaw_rad) if self.params.align_heading
               else 0.0)
        turned = WorldAnchor(0.0, 0.0, rot)
        if self.params.home_ne_m is not None:
            return WorldAnchor(float(self.params.home_ne_m[0]), float(self.params.home_ne_m[1]),
                               rot)
        start = np.asarray(self.scenario.start.position_ned_m[:2], dtype=np.float64)
        offset = start - turned.to_world(pose.position_ned_m)[:2]
        return WorldAnchor(float(offset[0]), float(offset[1]), rot)

    def _start_condition(self, pose: VehiclePose) -> bool:
        p = self.params
        if p.start_height_m <= 0.0:
            return True
        return (pose.height_m >= p.start_height_m
                and abs(float(pose.velocity_ned_mps[2])) <= p.start_max_climb_mps)

    def render_due(self, now_s: float) -> ExternalFrame | None:
        """Render the frame that is due, if one is (None: no pose yet or not time yet).

        ``now_s`` is the caller's clock, only recorded (``local_s``).
        """
        pose_home = self.observer.latest_pose()
        if pose_home is None:
            return None
        t = pose_home.t_s
        if self._t0 is None:
            self._t0 = t
            self.anchor = self._place_world(pose_home)
        # a sample up to a quarter period early counts for its slot: time_boot_ms is rounded
        # to 1 ms, and an attitude stream at exactly the frame rate must give every frame
        slot = int(math.floor((t - self._t0) * self.params.fps + 0.25))
        if slot <= self._last_slot:
            return None
        skipped = max(0, slot - self._last_slot - 1) if self._last_slot >= 0 else 0
        self._last_slot = slot
        self.frames_skipped += skipped
        if self.start_t_s is None and self._start_condition(pose_home):
            self.start_t_s = t
        assert self.anchor is not None
        pose = self.anchor.pose_to_world(pose_home)
        gimbal = self.observer.gimbal_at(t, pose_home.yaw_rad)
        cam = camera_pose(pose.position_ned_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad,
                          gimbal.pitch_rad, gimbal.yaw_rad, self.mount)
        omega = np.zeros(3)
        if self._prev is not None and t - self._prev[0] > 1e-3:
            omega = angular_rate_between(self._prev[1], cam, t - self._prev[0])
        self._prev = (t, cam)
        world_t = self.world_time(t)
        rendered = self.renderer.render(cam, world_t, omega, pose.velocity_ned_mps)
        self.frames += 1
        record = self._record(slot, t, world_t, now_s, pose, gimbal, rendered, skipped)
        return ExternalFrame(rendered.image, rendered, record, pose)

    def _record(self, slot, t, world_t, now_s, pose, gimbal, rendered, skipped) -> TruthRecord:
        tr = rendered.truth
        target = self.scenario.world.target
        st = target.state_at(world_t)
        feet = np.asarray(st.position_ned_m, dtype=np.float64)
        W, H = self.camera.size
        box = None
        vis = 0.0
        centre = None
        in_image = False
        if tr.target is not None:
            vis = float(tr.target.visible_fraction)
            if tr.target.box is not None:
                box = tuple(float(v) for v in tr.target.box)
            pc = np.asarray(tr.target.position_cam_m, dtype=np.float64)
            if pc[2] > 0:
                uv = self.camera.project(pc[None])[0]
                centre = (float(uv[0]), float(uv[1]))
                in_image = bool(0.0 <= uv[0] <= W - 1 and 0.0 <= uv[1] <= H - 1)
        rel = feet - tr.pose.position_ned_m
        d = float(math.hypot(feet[0] - pose.position_ned_m[0], feet[1] - pose.position_ned_m[1]))
        return TruthRecord(
            frame=slot, t_s=round(t, 4), world_t_s=round(world_t, 4), started=self.started,
            local_s=round(float(now_s), 4), target_ne_m=_tuple(feet[:2]),
            vehicle_ned_m=_tuple(pose.position_ned_m), vehicle_vel_ned_mps=_tuple(pose.velocity_ned_mps),
            vehicle_yaw_rad=round(pose.yaw_rad, 5), height_m=round(pose.height_m, 4),
            gimbal_pitch_rad=round(gimbal.pitch_rad, 5), gimbal_yaw_rad=round(gimbal.yaw_rad, 5),
            gimbal_source=gimbal.source, position_source=pose.position_source,
            distance_m=round(d, 4), box=_tuple(box, 2) if box else None,
            visible_fraction=round(vis, 4), in_image=in_image,
            centre_px=_tuple(centre, 2) if centre else None, rel_position_ned_m=_tuple(rel),
            frames_skipped=skipped,
            home_ne_m=_tuple(self.anchor.to_world(np.zeros(3))[:2]))
