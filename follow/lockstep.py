"""The lock-step runner: the follow application against the built-in simulator.

One clock (simulated seconds) drives everything, in a fixed order, so a run is deterministic
and as fast as the computer allows::

    for each frame k (t_k = t0 + k / fps):
        for each of `polls_per_frame` sub-steps up to t_k:
            FakeAutopilot.poll(t)      # physics, telemetry out, setpoints in (in-memory link)
            Vehicle.poll(t)            # the app's MAVLink link: telemetry in, setpoints out
        render the camera from the simulated vehicle + gimbal pose at t_k
        FollowApp.step(frame, t_k, t_k)
        Vehicle.poll(t_k)              # the tick's command leaves at once

That is the serial order (``SimOptions.pipeline`` False): zero latency from capture to
command, which no real system has. The pipelined order (``pipeline`` True) takes the decision
on frame k one frame period later, at t_{k+1} — the latency a real loop has (10–30 ms) — and
uses that period to overlap the tracker with the simulator on the second core::

    for each frame k:
        advance physics t_{k-1} → t_k     │  tracker process: frame k-1
        render frame k, its truth          │
        wait for the tracker (frame k-1)
        frame k → tracker (ahead of the decision below)
        FollowApp.decide(stage k-1, t_{k-1}, t_k) │  tracker process: frame k
        Vehicle.poll(t_k)                  # the command of frame k-1 leaves at t_k
        record frame k-1, progress

The physics from t_{k-1} to t_k depends only on the commands up to frame k-2, so it can run
before frame k-1's decision. Frame k is tracked before frame k-1 is decided
(:meth:`FollowApp.track_ahead`); where that decision changes what the tracker must do (a
restart on a re-detected person, a stop, a command) the look-ahead is thrown away and frame k
tracked again after it (:meth:`FollowApp.adopt_ahead`; exact, because ``Tracker.init`` starts
afresh). Every state change happens in the order of the serial description above with the
decision moved, so a pipelined run is as deterministic as a serial one. The tracker runs in a
child process (:class:`tracker.process.ProcessTracker`, fed by a worker thread that waits on
it): on a thread of this interpreter it would wait for the GIL dozens of times a frame while
the loop runs Python.

Before the first frame the runner plays the part of the operator on the field — and only
here, in the simulator, does anything arm a vehicle: it arms and takes off its own simulated
vehicle through the link (PX4: arm + takeoff; ArduPilot: GUIDED + arm + takeoff) to the
configured follow height at the scenario's start point, and points the gimbal at the target.
The people stand still until the vehicle is up; scenario time starts at the first frame.

Target selection is automatic: the simulator's ground-truth box of the target on the first
frame where it is well visible.
"""

from __future__ import annotations

import concurrent.futures
import functools
import gc
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from follow.app import FollowApp, app_tracker_params
from follow.config import FollowConfig
from follow.realtime import warm_up_tracker
from follow.status import StatusRecord

__all__ = [
    "SimError",
    "SimOptions",
    "TickTruth",
    "SimRun",
    "LockstepSim",
    "PILOT_OVERRIDE_MODE",
    "PIPELINE_DEFAULT",
]

log = logging.getLogger(__name__)

#: :attr:`SimOptions.pipeline` unless told otherwise (``follow sim --pipeline/--no-pipeline``).
PIPELINE_DEFAULT = False

#: The interpreter's thread switch interval (s) during a pipelined frame loop (restored after;
#: a smaller one already set is kept). With Python's 5 ms a thread that wants the GIL back
#: from the other waits up to 5 ms each time — measured with bench_lockstep.py under load ≈ 6:
#: pipelined / serial 0.88× at 5 ms, 1.35× at 1 ms (serial itself unchanged).
PIPELINE_SWITCH_INTERVAL_S = 0.001

#: The mode a simulated pilot flips to for an override test (position-hold stick mode).
PILOT_OVERRIDE_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}


class SimError(RuntimeError):
    """The simulation could not be set up (take-off refused, target never visible, …)."""


@dataclass(frozen=True)
class SimOptions:
    """What to simulate.

    Attributes
    ----------
    scenario : str
        A name from ``sim.scenarios.scenario_names()``.
    seed : int or None
        Scenario seed (None: the scenario's own).
    autopilot : str
        "px4" or "ardupilot" (the fake autopilot's personality).
    tracker : str
        Registry name for ``tracker.create``.
    duration_s : float or None
        Simulated seconds of following (None: the scenario's whole duration).
    width_px, height_px : int
        Camera resolution.
    fps : float
        Camera frame rate (frames per simulated second).
    polls_per_frame : int
        Link/autopilot polls per frame (3 at 30 fps = 90 Hz ≥ 2 × the 20 Hz setpoint rate).
    ground_size_m, ground_m_per_px : float or None
        Ground texture size and resolution (None: the simulator's defaults; smaller is faster to
        build, for tests).
    noise_std_dn : float or None
        Camera noise (None: the renderer's default).
    pilot_override_at_s : float or None
        Scenario time at which the simulated pilot flips the mode switch (None: never).
    preflight_timeout_s : float
        Simulated seconds allowed for arming, take-off and pointing the gimbal.
    tracker_params : dict
        Tracker parameters on top of the application's (:func:`follow.app.app_tracker_params`).
    pipeline : bool
        Pipelined lock-step (module docstring): the decision on frame k is taken and sent one
        frame period after its capture, while the tracker runs in a child process beside the
        simulator. False: serial, the decision at the frame's own time (zero latency). A runner
        whose app is not a plain :class:`~follow.app.FollowApp` (the fault layer's front end)
        runs serially; :attr:`SimRun.options` says which mode ran.
    """

    scenario: str = "walk"
    seed: int | None = None
    autopilot: str = "px4"
    tracker: str = "kaot"
    duration_s: float | None = 30.0
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0
    polls_per_frame: int = 3
    ground_size_m: float | None = None
    ground_m_per_px: float | None = None
    noise_std_dn: float | None = None
    pilot_override_at_s: float | None = None
    preflight_timeout_s: float = 40.0
    tracker_params: dict = field(default_factory=dict)
    pipeline: bool = PIPELINE_DEFAULT

    def __post_init__(self) -> None:
        if self.autopilot not in PILOT_OVERRIDE_MODE:
            raise SimError(f"autopilot must be 'px4' or 'ardupilot', got {self.autopilot!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise SimError(f"duration must be a positive number of seconds, got {self.duration_s!r}")
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 120.0):
            raise SimError(f"fps must be in 1..120, got {self.fps!r}")
        if not 16 <= self.width_px <= 4096 or not 16 <= self.height_px <= 4096:
            raise SimError(f"resolution {self.width_px}×{self.height_px} is outside 16..4096 px")
        if self.polls_per_frame < 1:
            raise SimError("polls_per_frame must be >= 1")
        if not isinstance(self.pipeline, bool):
            raise SimError(f"pipeline must be true or false, got {self.pipeline!r}")


@dataclass(frozen=True)
class TickTruth:
    """The simulator's truth at one frame (what the metrics are computed from).

    Attributes
    ----------
    t_s, world_t_s : float
        Link-clock time of the frame and scenario time.
    target_ne_m : (2,)
        Target's feet, north/east (m).
    vehicle_ned_m : (3,)
        The simulated vehicle's position (m).
    distance_m : float
        Horizontal distance vehicle → target (m).
    box : (x, y, w, h) or None
        Target's visible-silhouette box (px), None when not in the image.
    visible_fraction : float
        0..1 (occlusion and leaving the image both lower it).
    in_image : bool
        The target's body centre projects inside the image (in front of the camera).
    centre_px : (u, v) or None
        Projection of the body centre.
    """

    t_s: float
    world_t_s: float
    target_ne_m: tuple[float, float]
    vehicle_ned_m: tuple[float, float, float]
    distance_m: float
    box: tuple[float, float, float, float] | None
    visible_fraction: float
    in_image: bool
    centre_px: tuple[float, float] | None

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class SimRun:
    """What a run produced (in memory; :mod:`follow.recording` writes it to a folder)."""

    options: SimOptions
    config: FollowConfig
    records: list[StatusRecord]
    truth: list[TickTruth]
    sim_time_s: float
    wall_time_s: float
    setup_wall_s: float
    override_at_s: float | None = None  # link-clock time of the pilot's switch
    setpoints_after_override: int = 0
    gimbal_msgs_after_override: int = 0
    setpoint_samples: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    autopilot_mode_log: list = field(default_factory=list)
    t0_s: float = 0.0
    tracker_wait_s: float = 0.0  # pipelined: wall seconds the loop waited for the tracker thread
    ahead_discarded: int = 0  # pipelined: frames tracked again after their decision's predecessor

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second of the frame loop."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


class _FrameTlog:
    """The app's tlog, written a frame at a time.

    The link hands every packet to :meth:`write` (the vehicle's packet observer), which only
    keeps it; at the end of each frame the runner takes the frame's packets (:meth:`take`) and
    has :meth:`write_records` write them — on the recorder's writer thread when there is one.
    The :class:`~link.tlog.TlogWriter` flushes each record, a system call that lets another
    thread take the GIL: done in the loop beside the writer thread, that cost more than the
    link itself (4.6 → 0.23 ms a frame, measured under load). The file's content is the same,
    record for record.
    """

    def __init__(self, writer) -> None:
        self.writer = writer
        self._pending: list[tuple[float, bytes, int]] = []

    @property
    def records(self) -> int:
        return self.writer.records + len(self._pending)

    def write(self, now_s: float, packet: bytes, direction: int = 0) -> None:
        self._pending.append((now_s, bytes(packet), direction))

    def take(self) -> list[tuple[float, bytes, int]]:
        out, self._pending = self._pending, []
        return out

    def write_records(self, items) -> None:
        self.writer.write_many(items)

    def close(self) -> None:
        self.write_records(self.take())
        self.writer.close()


class _CountingTransport:
    """Wraps the app's transport: counts setpoint and gimbal packets sent after a time."""

    def __init__(self, inner, clock: Callable[[], float]) -> None:
        self.inner = inner
        self.datagram = getattr(inner, "datagram", True)
        self._clock = clock
        self.after_s = math.inf
        self.setpoints_after = 0
        self.gimbal_after = 0

    def receive(self):
        return self.inner.receive()

    def send(self, data: bytes) -> None:
        if self._clock() >= self.after_s and len(data) > 9 and data[0] == 0xFD:
            msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
            if msg_id == 84:  # SET_POSITION_TARGET_LOCAL_NED
                self.setpoints_after += 1
            elif msg_id in (287, 282, 76):  # GIMBAL_MANAGER_SET_PITCHYAW / _SET_ATTITUDE / COMMAND_LONG
                self.gimbal_after += 1
        self.inner.send(data)

    def close(self) -> None:
        self.inner.close()


def spare_core() -> bool:
    """Whether this machine has a CPU core to spare for helper threads: at least two cores
    and a one-minute load average below ``cores − 0.5`` (1.5 on two cores: the loop itself,
    and an earlier run in the same process, fit under it; other work that keeps both cores
    busy does not)."""
    import os

    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # not on every platform
        return False
    return cores >= 2 and load < cores - 0.5


def build_scenario(options: SimOptions):
    """The simulator scenario that ``options`` name, with its ground overrides applied
    (shared by the lock-step runner and the real-time simulator server)."""
    from sim.scenarios import make_scenario
    from sim.world import GroundParams

    gp = GroundParams()
    if options.ground_size_m is not None:
        gp = replace(gp, size_m=float(options.ground_size_m))
    if options.ground_m_per_px is not None:
        gp = replace(gp, m_per_px=float(options.ground_m_per_px))
    return make_scenario(options.scenario, options.seed, gp)


def _freeze_heap() -> bool:
    """Collect once and move every object alive now (the scenario, the renderer's textures'
    owners, the tracker, the imported modules: ≈ 160 000 objects) to the collector's permanent
    generation (``gc.freeze``) for the frame loop; True when it did (False when something else
    froze objects already: the caller then leaves them as they are).

    Unfrozen, each full (generation 2) collection in the loop traverses that whole heap with the
    GIL held: ≈ 95 ms of CPU once every few hundred frames, 0.35 ms a frame on average over a
    10 s walk (measured with ``gc.callbacks``); frozen, 0.01 ms. The same idea and numbers as
    :class:`follow.realtime.RealtimeRunner`'s ``gc_freeze``. Collection never changes a result
    (the run holds no reference cycles whose finalisers matter), so the frames, boxes and
    commands are the same.
    """
    if gc.get_freeze_count():
        return False
    gc.collect()
    gc.freeze()
    return True


class LockstepSim:
    """Set up a scenario, a fake autopilot, the renderer and the app; :meth:`run` it.

    Parameters
    ----------
    options : SimOptions
    config : FollowConfig, optional
    tlog_path : path, optional
        Write the app's MAVLink traffic there (a frame's packets at the end of the frame; on
        the frame sink's writer thread if it has a ``call_soon``, as the recorder has).
    frame_sink : callable, optional
        ``frame_sink(image, record, truth)`` after every tick (the recorder). It must not change
        the image. If it has a ``flush()`` (a :class:`~follow.recording.RunRecorder` with its
        writer thread), that is called at the end of the frame loop, inside the timed part.
    progress : callable, optional
        ``progress(done_s, total_s, record)`` after every frame.
    perf_clock : callable
        Wall clock for speed measurement only (never for a decision).
    warm_up : bool
        Run the tracker once on a throw-away frame during set-up
        (:func:`follow.realtime.warm_up_tracker`): the same frames and commands, the one-time
        start-up cost counted in ``setup_wall_s`` instead of the frame loop.
    helper_threads : bool or None
        Serial loop only: let the renderer warp the ground on a helper thread while it
        projects the scene (``RenderParams.overlap_ground``), and KAOT compute half of a
        sample stack's features on another (``KaotParams.feature_threads`` 2) and learn each
        frame's model on a third while the loop decides, steps the physics and renders the
        next frame (``KaotParams.train_in_background``; unless the options set them). The same
        frames, boxes and commands; less wall time per frame when the second core has room (it
        also runs the recorder's writer thread). Pipelined runs never use them (the tracker's
        thread has the second core). None: only when the machine has a core to spare
        (:func:`spare_core`). Default False: measured on the 2-core development machine at
        load ≈ 1.7, they made the loop slower (2.35× → 1.76× real time; the helpers used
        ≈ 7 ms CPU a frame more for ≈ 4 ms of work moved — GIL hand-overs between Python on
        both sides), so they stay an experiment. :attr:`helper_threads` says what was chosen.
    """

    #: Pipelined: track frame k+1 while frame k is decided (tests switch it off to check that it
    #: changes nothing).
    _track_ahead = True

    def __init__(self, options: SimOptions, config: FollowConfig | None = None, *,
                 tlog_path=None, frame_sink=None, progress=None,
                 perf_clock: Callable[[], float] = time.perf_counter, warm_up: bool = True,
                 helper_threads: bool | None = False) -> None:
        import tracker as tracker_pkg
        from link.camera import CameraConfig
        from link.tlog import TlogWriter
        from link.transport import memory_pair as link_pair
        from link.vehicle import LinkConfig, Vehicle
        from sim.autopilot import AutopilotConfig, FakeAutopilot
        from sim.camera import PinholeCamera
        from sim.render import Renderer, RenderParams
        from sim.vehicle import MulticopterState
        from tracker.kaot import KaotParams

        self.options = options
        self.config = config or FollowConfig()
        self._perf = perf_clock
        self._tracker_process = None  # pipelined: the tracker's child process (ProcessTracker)
        t_setup = perf_clock()
        self.scenario = build_scenario(options)
        self.duration_s = float(options.duration_s if options.duration_s is not None
                                else self.scenario.duration_s)
        cam = self.config.camera
        self.camera = PinholeCamera(options.width_px, options.height_px, cam.hfov_rad)
        if helper_threads is None:
            helper_threads = spare_core()
        helpers = self.helper_threads = bool(helper_threads) and not options.pipeline
        rp = RenderParams(noise_seed=self.scenario.seed, overlap_ground=helpers)
        if options.noise_std_dn is not None:
            rp = replace(rp, noise_std_dn=float(options.noise_std_dn))
        self.renderer = Renderer(self.camera, self.scenario.world, rp)

        self.now_s = 0.0
        app_end, ap_end = link_pair()
        self._counting = _CountingTransport(app_end, lambda: self.now_s)
        start = self.scenario.start
        initial = MulticopterState.on_ground(start.position_ned_m[0], start.position_ned_m[1],
                                             start.yaw_rad)
        # home where the vehicle starts, so the radius limit is centred on the take-off point
        self.autopilot = FakeAutopilot(options.autopilot, transport=ap_end, config=AutopilotConfig(),
                                       initial_state=initial)
        tlog = _FrameTlog(TlogWriter(tlog_path)) if tlog_path is not None else None
        self._tlog = tlog
        self.vehicle = Vehicle(self._counting, LinkConfig(
            camera=CameraConfig(resolution_px=(options.width_px, options.height_px))), tlog)
        try:
            params = app_tracker_params(options.tracker, options.tracker_params)
            if options.pipeline:
                # its own process: beside the loop's Python the tracker waits for the GIL
                # dozens of times a frame (tracker.process)
                from tracker.process import ProcessTracker

                trk = self._tracker_process = ProcessTracker(options.tracker, **params)
            else:
                trk = tracker_pkg.create(options.tracker, **params)
            if helpers and isinstance(getattr(trk, "params", None), KaotParams):
                # before init; the same numbers (tracker.kaot.params)
                extra = {k: v for k, v in (("feature_threads", 2), ("train_in_background", True))
                         if k not in params}
                trk.params = replace(trk.params, **extra)
        except Exception:
            if tlog is not None:
                tlog.close()
            if self._tracker_process is not None:
                self._tracker_process.close()
            raise
        if warm_up:
            # one-time costs of a fresh process (numba's kernels, FFT set-up) in the set-up,
            # not in frame 0 of the timed loop; the selection re-initialises the tracker
            rng = np.random.default_rng(0)
            warm_up_tracker(trk, rng.integers(0, 256, (options.height_px, options.width_px, 3),
                                              dtype=np.uint8))
        self.app = FollowApp(self.vehicle, trk, self.config, (options.width_px, options.height_px),
                             perf_clock=perf_clock)
        self.frame_sink = frame_sink
        self.progress = progress
        self.setup_wall_s = perf_clock() - t_setup
        self._prev_pose = None
        self._poll_dt = 1.0 / (options.fps * options.polls_per_frame)
        self._setpoints: list[tuple[float, float, float, float, float]] = []

    # -- clock ---------------------------------------------------------------------------------
    def _poll(self, t: float) -> None:
        self.now_s = t
        self.autopilot.poll(t)
        self.vehicle.poll(t)
        sp = self.vehicle.last_setpoint
        if self.vehicle.commanding and sp is not None:
            self._setpoints.append((t, *sp))

    def _advance(self, seconds: float) -> None:
        n = max(1, int(round(seconds / self._poll_dt)))
        base = self.now_s
        for i in range(1, n + 1):
            self._poll(base + i * self._poll_dt)

    def _wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = self.now_s + timeout_s
        while not done():
            if self.now_s >= end:
                raise SimError(f"simulator set-up: {what} did not happen within {timeout_s:g} s "
                               f"(autopilot mode {self.autopilot.mode.name}, "
                               f"status: {self.autopilot.statustexts[-3:]})")
            self._advance(0.05)

    # -- set-up: the simulated operator arms and takes off ------------------------------------
    def preflight(self) -> None:
        """Arm, take off to the follow height and point the gimbal at the target (simulated
        vehicle only)."""
        v = self.vehicle
        self._advance(0.5)
        self._wait(lambda: v.autopilot is not None and v.telemetry.home is not None
                   and v.telemetry.local_position is not None, 10.0, "telemetry from the autopilot")
        height = self.config.control.follow_height_m
        if self.options.autopilot == "ardupilot":
            pc = v.set_mode("GUIDED")
            self._wait(lambda: pc.done, 5.0, "GUIDED")
            if not pc.ok:
                raise SimError(f"the fake ArduPilot refused GUIDED: {pc.error}")
        pc = v.arm()
        self._wait(lambda: pc.done, 5.0, "arming")
        if not pc.ok:
            raise SimError(f"the fake autopilot refused to arm: {pc.error}")
        pc = v.takeoff(height)
        self._wait(lambda: pc.done, 5.0, "take-off acknowledgement")
        if not pc.ok:
            raise SimError(f"the fake autopilot refused the take-off: {pc.error}")
        start = self.scenario.start
        pitch = -math.atan2(height - 1.0, self.scenario.follow_distance_m)
        pitch = max(pitch, start.gimbal_pitch_rad - 0.5)

        def up() -> bool:
            v.command_gimbal(pitch, 0.0, self.now_s)
            g = self.autopilot.gimbal_state
            return (abs(self.autopilot.vehicle.height_m - height) < 0.3
                    and abs(self.autopilot.vehicle.velocity_ned_mps[2]) < 0.2
                    and (g is None or abs(g.pitch_rad - pitch) < 0.02))

        self._wait(up, self.options.preflight_timeout_s, f"take-off to {height:g} m")
        self._advance(0.5)
        if self._tlog is not None:
            self._tlog.write_records(self._tlog.take())

    # -- the frame loop ------------------------------------------------------------------------
    def _render(self, t: float, world_t: float):
        from sim.camera import CameraMount, camera_pose
        from sim.render import angular_rate_between

        vs = self.autopilot.vehicle
        gs = self.autopilot.gimbal_state
        gp, gy = (gs.pitch_rad, gs.yaw_rad) if gs is not None else (0.0, 0.0)
        pose = camera_pose(vs.position_ned_m, vs.roll_rad, vs.pitch_rad, vs.yaw_rad,
                           max(gp, -math.pi / 2), gy, CameraMount.gimbal())
        dt = 1.0 / self.options.fps
        omega = (np.zeros(3) if self._prev_pose is None
                 else angular_rate_between(self._prev_pose, pose, dt))
        self._prev_pose = pose
        return self.renderer.render(pose, world_t, omega, vs.velocity_ned_mps), vs

    def _truth(self, frame, vs, t: float, world_t: float) -> TickTruth:
        tgt = frame.truth.target
        # the renderer's truth holds the target's state at world_t already (the same pure
        # function of time: the same numbers); ask the path again only without it
        feet = (tgt.position_ned_m if tgt is not None
                else self.scenario.world.target.state_at(world_t).position_ned_m)
        tne = (float(feet[0]), float(feet[1]))
        vpos = tuple(float(x) for x in vs.position_ned_m)
        dist = math.hypot(tne[0] - vpos[0], tne[1] - vpos[1])
        box, vis, inside, centre = None, 0.0, False, None
        if tgt is not None:
            vis = float(tgt.visible_fraction)
            if tgt.box is not None:
                box = tuple(float(c) for c in tgt.box)
            pc = np.asarray(tgt.position_cam_m, dtype=np.float64)
            if pc[2] > 0.1:
                uv = self.camera.project(pc[None, :])[0]
                centre = (float(uv[0]), float(uv[1]))
                inside = bool(-0.5 <= uv[0] <= self.camera.width_px - 0.5
                              and -0.5 <= uv[1] <= self.camera.height_px - 0.5)
        return TickTruth(t, world_t, tne, vpos, dist, box, vis, inside, centre)

    def run(self) -> SimRun:
        """Pre-flight, then the frame loop for ``duration_s`` simulated seconds (serial or
        pipelined, :attr:`SimOptions.pipeline`)."""
        opts = self.options
        self.preflight()
        t0 = self.now_s
        if opts.pilot_override_at_s is not None:
            self.autopilot.pilot.switch_mode(PILOT_OVERRIDE_MODE[opts.autopilot],
                                             at_s=t0 + float(opts.pilot_override_at_s))
        n_frames = int(math.floor(self.duration_s * opts.fps + 1e-9))
        pipelined = bool(opts.pipeline) and isinstance(self.app, FollowApp)
        if opts.pipeline and not pipelined:
            log.info("pipelined lock-step needs a plain FollowApp (this runner's app is a %s): "
                     "running serially", type(self.app).__name__)
        self._records: list[StatusRecord] = []
        self._truths: list[TickTruth] = []
        self._selected = False
        self._override_at: float | None = None
        self._tracker_wait_s = 0.0
        self._ahead_discarded = 0
        frozen = _freeze_heap()
        try:
            wall0 = self._perf()
            if pipelined:
                self._run_pipelined(t0, n_frames)
            else:
                self._run_serial(t0, n_frames)
            flush = getattr(self.frame_sink, "flush", None)
            if flush is not None:
                flush()  # a recorder's writer thread: its backlog counts in the wall time
            wall = self._perf() - wall0
        finally:
            if frozen:
                gc.unfreeze()  # back to the oldest generation: collected as usual from now on
        if not self._selected:
            log.warning("the target was never visible enough to be selected")
        ran = opts if opts.pipeline == pipelined else replace(opts, pipeline=pipelined)
        return SimRun(ran, self.config, self._records, self._truths, n_frames / opts.fps, wall,
                      self.setup_wall_s, self._override_at, self._counting.setpoints_after,
                      self._counting.gimbal_after, self._setpoints,
                      list(self.autopilot.mode_log), t0, self._tracker_wait_s,
                      self._ahead_discarded)

    def _run_serial(self, t0: float, n_frames: int) -> None:
        """Frame k: physics to t_k, render, track + decide at t_k, the command leaves at t_k."""
        switch_s = sys.getswitchinterval()
        if self.helper_threads:  # as pipelined: a thread waiting for the GIL waits ≤ 1 ms
            sys.setswitchinterval(min(switch_s, PIPELINE_SWITCH_INTERVAL_S))
        try:
            for k in range(n_frames):
                t = self._to_frame(t0, k)
                frame, truth = self._capture(t, k)
                self._select_if_due(truth)
                rec = self.app.step(frame.image, t, t)
                self.vehicle.poll(t)
                self._finish_tick(rec, frame.image, truth, k, n_frames)
        finally:
            sys.setswitchinterval(switch_s)

    def _run_pipelined(self, t0: float, n_frames: int) -> None:
        """Frame k's tracker (a worker thread, waiting on the tracker's process) while the main
        thread decides frame k−1, advances the physics to t_{k+1} and renders frame k+1; frame
        k's decision at t_{k+1} (one frame of latency). One frame period more is simulated
        than captured, for the last frame's decision.

        Frame k is handed over *before* frame k−1's decision (:meth:`FollowApp.track_ahead`).
        The result is that of frame k tracked after the decision: where the decision changed
        what the tracker must do (a restart, a stop, a command), the look-ahead is thrown away
        and frame k tracked again (:meth:`FollowApp.adopt_ahead`); a selection due on frame k
        waits for the decision, as in the serial order."""
        app = self.app
        # frame k in the tracker: (future, ahead_state at the handover or None, frame time,
        # image, truth); the state is set for a look-ahead, adopted when frame k is decided
        pending = None
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_s, PIPELINE_SWITCH_INTERVAL_S))
        with concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                   thread_name_prefix="lockstep-track") as pool:
            try:
                for k in range(n_frames + 1):
                    t = self._to_frame(t0, k)
                    captured = self._capture(t, k) if k < n_frames else None
                    done = None
                    ahead = None
                    if pending is not None:
                        future, before, t_frame, image, truth = pending
                        pending = None
                        w0 = self._perf()
                        stage = future.result()
                        self._tracker_wait_s += self._perf() - w0
                        if before is not None:
                            stage = app.adopt_ahead(stage, before)
                            if stage is None:  # the last decision changed the tracker's task
                                self._ahead_discarded += 1
                                stage = pool.submit(app.track, image).result()
                        if captured is not None and self._may_track_ahead(captured[1]):
                            before = app.ahead_state()
                            ahead = pool.submit(app.track_ahead, captured[0].image, before[0]), before
                        rec = app.decide(stage, t_frame, t)
                        self.vehicle.poll(t)
                        done = (rec, image, truth)
                    if captured is not None:
                        frame, truth = captured
                        if ahead is None:
                            self._select_if_due(truth)  # after the previous decision, as in serial
                            ahead = pool.submit(app.track, frame.image), None
                        pending = (*ahead, t, frame.image, truth)
                    if done is not None:  # recording overlaps with the next frame's tracker
                        self._finish_tick(*done, k - 1, n_frames)
            finally:
                if pending is not None:
                    pending[0].cancel()
                sys.setswitchinterval(switch_s)

    def _may_track_ahead(self, truth: TickTruth) -> bool:
        """Whether frame k+1 (its ``truth``) may be tracked before frame k's decision: no
        command is pending and no automatic selection is due on it (both wait for the
        decision, which may change them)."""
        return (self._track_ahead and not self._selection_due(truth)
                and self.app.ahead_state()[2] is None)

    def _to_frame(self, t0: float, k: int) -> float:
        """Advance the link and the physics from frame k−1's time to frame k's; returns t_k."""
        opts = self.options
        t = t0 + k / opts.fps
        if k > 0:
            base = t0 + (k - 1) / opts.fps
            for j in range(1, opts.polls_per_frame + 1):
                self._poll(base + j * self._poll_dt)
            self.now_s = t
        return t

    def _capture(self, t: float, k: int):
        """Frame k rendered at link time ``t`` and the simulator's truth at it."""
        world_t = k / self.options.fps
        frame, vs = self._render(t, world_t)
        return frame, self._truth(frame, vs, t, world_t)

    def _selection_due(self, truth: TickTruth) -> bool:
        return not self._selected and truth.box is not None and truth.visible_fraction >= 0.6

    def _select_if_due(self, truth: TickTruth) -> None:
        """The automatic selection: the truth box on the first frame where the target is
        well visible (the app initialises its tracker on it with that frame)."""
        from tracker.base import Box

        if self._selection_due(truth):
            self.app.select(Box(*truth.box))
            self._selected = True

    def _finish_tick(self, rec: StatusRecord, image, truth: TickTruth, k: int, n_frames: int) -> None:
        """After frame k's command left: the pilot-override bookkeeping, the record, the frame
        sink, the tlog, the progress callback."""
        if self._override_at is None and self._pilot_switched():
            self._override_at = self._pilot_switched()
            self._counting.after_s = self._override_at
        self._records.append(rec)
        self._truths.append(truth)
        if self.frame_sink is not None:
            self.frame_sink(image, rec, truth)
        self._write_tlog()
        if self.progress is not None:
            fps = self.options.fps
            self.progress((k + 1) / fps, n_frames / fps, rec)

    def _write_tlog(self) -> None:
        """This frame's packets to the tlog: on the recorder's writer thread if the frame sink
        has one (``call_soon``), else here."""
        if self._tlog is None:
            return
        items = self._tlog.take()
        if not items:
            return
        call_soon = getattr(self.frame_sink, "call_soon", None)
        if call_soon is not None:
            call_soon(functools.partial(self._tlog.write_records, items))
        else:
            self._tlog.write_records(items)

    def _pilot_switched(self) -> float | None:
        for t, _mode, reason in self.autopilot.mode_log:
            if reason == "pilot":
                return float(t)
        return None

    def close(self) -> None:
        """Close the link and the tlog (after the frame sink's queued tlog records, if any)."""
        flush = getattr(self.frame_sink, "flush", None)
        if flush is not None:
            try:
                flush()
            except Exception as exc:  # noqa: BLE001 - reported by the run already; closing goes on
                log.warning("the recorder could not finish before the link closed: %s", exc)
        self.vehicle.close()
        if self._tracker_process is not None:
            self._tracker_process.close()
