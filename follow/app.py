"""The application loop: one :meth:`FollowApp.step` per camera frame.

Each tick wires the pieces in this order (ARCHITECTURE.md)::

    frame ─► tracker.update ─► box, confidence
    telemetry history at the frame's time (attitude, gimbal, position, height)
          ─► follow.geometry.locate_target ─► target fix (NED) and image errors
          ─► follow.estimator (gate / update / coast) ─► estimate at now + command latency
          ─► follow.state.transition ─► what to do, and why
          ─► follow.control (follow / coast / hover laws, limits last)
          ─► Vehicle.command_velocity / command_gimbal / request_follow_mode / release

and returns one :class:`~follow.status.StatusRecord` with everything it saw and decided.

The app never polls the vehicle, sleeps or reads a clock: the runner (lock-step simulation or
real time) calls :meth:`link.vehicle.Vehicle.poll` on its own schedule — at least twice the
setpoint rate — and :meth:`FollowApp.step` when a frame is ready, passing the frame's capture
time and the current time on the same clock as the link.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from statistics import NormalDist

import numpy as np

from follow.config import FollowConfig
from follow.control import (
    FollowCommand,
    FollowController,
    VehicleState,
    coast_prediction_unsure,
    coast_speed_scale,
    coast_steadiness,
    coast_stop_decel,
    search_yaw_offset,
)
from follow.estimator import TargetEstimator, measurement_covariance
from follow.geometry import (
    Attitude,
    CameraIntrinsics,
    GeometryError,
    TargetFix,
    box_from_normalised_point,
    box_from_normalised_rect,
    camera_to_ned,
    mount_from_params,
    wrap_angle,
)
from follow.state import (
    Actions,
    Inputs,
    MachineState,
    Mode,
    Output,
    UserCommand,
    link_inputs,
    tracking_status,
    transition,
)
from follow.status import StatusRecord
from follow.verify import AppearanceVerifier, is_following_mode, region_histograms

__all__ = ["APP_TRACKER_PARAMS", "STATUSTEXT_REPEAT_S", "AppError", "FollowApp", "TrackStage", "VehicleSnapshot",
           "app_tracker_params", "ground_size_disagreement", "ground_size_gate", "vehicle_snapshot"]

log = logging.getLogger(__name__)

#: Tracker parameters the follow application sets on top of a tracker's defaults, by registry
#: name. KAOT: freeze the model update (learning rate 0) when a frame's confidence falls below
#: 0.5 — the state machine's "tracked" threshold — and keep it frozen until a frame reaches 0.8;
#: while frozen the tracker reports a confidence re-based on 0.8 and also searches a ring of
#: windows (``update_resume_confidence``). An occluder (a tree crown over a walking person) is
#: then not learned, the app coasts/holds, and the unchanged filter finds the person again.
#: Measured (issue 6, docs/tracker_accuracy.md): closed-loop ``occlusion`` 68.6 % → 100 % in
#: image, ±2 m 19 % → 92 %; on the ten dev sequences it costs 0.878 / 0.575 → 0.831 / 0.550, so
#: it is the app's setting, not the tracker's default.
APP_TRACKER_PARAMS: dict[str, dict] = {
    "kaot": {"update_min_confidence": 0.5, "update_resume_confidence": 0.8},
}


def app_tracker_params(name: str, overrides: dict | None = None) -> dict:
    """The keyword parameters for ``tracker.create(name, **params)`` in the follow application:
    :data:`APP_TRACKER_PARAMS` for ``name`` (none for other trackers), then ``overrides``."""
    params = dict(APP_TRACKER_PARAMS.get(name, {}))
    params.update(overrides or {})
    return params


#: The same status text is sent to the ground station at most once in this many seconds.
STATUSTEXT_REPEAT_S = 5.0


class AppError(ValueError):
    """Input the application cannot use (bad frame, bad start box)."""


@dataclass(frozen=True)
class VehicleSnapshot:
    """The vehicle as the telemetry shows it at one time (NaN where unknown).

    Attributes
    ----------
    pos_ned_m : tuple of 3 float
        Local NED position (m).
    roll_rad, pitch_rad, yaw_rad : float
        Attitude (rad).
    height_agl_m : float
        Height above the ground (m): the autopilot's height above ground when it reports one,
        otherwise the height above home (flat ground assumed).
    gimbal_pitch_rad, gimbal_yaw_rad : float
        Gimbal pitch (relative to the horizon) and yaw relative to the vehicle heading (rad).
    vel_ned_mps : tuple of 3 float
        Local NED velocity (m/s) from LOCAL_POSITION_NED; NaN where unknown.
    """

    pos_ned_m: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    height_agl_m: float
    gimbal_pitch_rad: float
    gimbal_yaw_rad: float
    vel_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    def horizontal_pos_after(self, dt_s: float) -> tuple[float, float, float]:
        """Position predicted ``dt_s`` ahead at the current horizontal velocity (the vertical
        component and an unknown velocity are left as they are)."""
        vn, ve = self.vel_ned_mps[0], self.vel_ned_mps[1]
        pn, pe, pd = self.pos_ned_m
        if not (math.isfinite(vn) and math.isfinite(ve) and math.isfinite(dt_s)):
            return self.pos_ned_m
        return (pn + vn * dt_s, pe + ve * dt_s, pd)

    @property
    def attitude(self) -> Attitude:
        return Attitude(self.roll_rad, self.pitch_rad, self.yaw_rad)

    @property
    def complete(self) -> bool:
        return all(math.isfinite(v) for v in (*self.pos_ned_m, self.roll_rad, self.pitch_rad,
                                              self.yaw_rad, self.height_agl_m))


@dataclass(frozen=True)
class TrackStage:
    """The tracker's half of a tick (:meth:`FollowApp.track`), handed to :meth:`FollowApp.decide`.

    Attributes
    ----------
    frame : ndarray
    command : UserCommand
        The operator command taken for this frame.
    box_sel : Box or None
        The selected box when ``command`` is SELECT (the tracker was initialised on it).
    result : TrackResult or None
        The tracker's result (None: not tracking, or initialised on this frame).
    timings : dict
        ``track`` / ``track_init`` (ms).
    """

    frame: np.ndarray
    command: UserCommand
    box_sel: object | None
    result: object | None
    timings: dict


def _lerp_sample(history, t_s: float, max_gap_s: float):
    """(before, after, a) around ``t_s`` in a link ``History``; a in 0..1, or the nearest
    sample alone (a = 0) outside the covered span; None if nothing is within ``max_gap_s``."""
    before, after = history.bracket(t_s)
    if before is not None and after is not None and after.t_s > before.t_s:
        if after.t_s - before.t_s <= 2.0 * max_gap_s:
            return before, after, (t_s - before.t_s) / (after.t_s - before.t_s)
    near = history.nearest(t_s, max_gap_s)
    return (near, near, 0.0) if near is not None else None


def vehicle_snapshot(telemetry, t_s: float, max_gap_s: float = 0.25) -> VehicleSnapshot:
    """The vehicle's pose at ``t_s`` (link clock) from the telemetry history.

    Attitude is interpolated by :meth:`link.telemetry.Telemetry.attitude_at`; position and
    gimbal angles linearly between the two samples around ``t_s`` (angles along the short arc).
    """
    nan = math.nan
    att = telemetry.attitude_at(t_s, max_gap_s)
    roll, pitch, yaw = (att.roll_rad, att.pitch_rad, att.yaw_rad) if att is not None else (nan,) * 3
    pos = vel = (nan, nan, nan)
    s = _lerp_sample(telemetry.local_positions, t_s, max_gap_s)
    if s is not None:
        b, a_, w = s
        pos = tuple(float(getattr(b, k) + w * (getattr(a_, k) - getattr(b, k)))
                    for k in ("north_m", "east_m", "down_m"))
        vel = tuple(float(getattr(b, k) + w * (getattr(a_, k) - getattr(b, k)))
                    for k in ("vn_mps", "ve_mps", "vd_mps"))
    height = nan
    hs = _lerp_sample(telemetry.heights, t_s, max_gap_s)
    if hs is not None:
        b, a_, w = hs
        height = float(b.height_m + w * (a_.height_m - b.height_m))
    elif math.isfinite(pos[2]):
        home_down = telemetry.home.down_m if telemetry.home is not None else 0.0
        height = float(home_down - pos[2])
    g_pitch = g_yaw = nan
    gs = _lerp_sample(telemetry.gimbal_attitudes, t_s, max_gap_s)
    if gs is not None:
        b, a_, w = gs
        g_pitch = float(b.pitch_rad + w * (a_.pitch_rad - b.pitch_rad))
        g_yaw = float(b.yaw_rad + w * float(wrap_angle(a_.yaw_rad - b.yaw_rad)))
        if b.yaw_in_earth_frame:
            g_yaw = float(wrap_angle(g_yaw - yaw)) if math.isfinite(yaw) else nan
    return VehicleSnapshot(pos, roll, pitch, yaw, height, g_pitch, g_yaw, vel)


def ground_size_disagreement(fix: TargetFix) -> float:
    """How far apart the ground-intersection and the box-size ranges of one fix are, as a
    squared normalised difference along the line of sight (NaN unless both are valid):
    ``(u·y)² / uᵀ(P_g + P_s)u``, ``y`` the difference of the two positions, ``u`` the unit
    vector toward the size position. Large values mean the box is not a whole upright person
    at its feet's position. Compare it with :func:`ground_size_gate`.

    Only the ranges are compared: both positions lie on the box centre's azimuth
    (:func:`follow.geometry.locate_target` takes the head and the feet on the vertical through
    it), so across the line of sight they differ by rounding alone, and their across-sight
    spreads of a few centimetres would turn any residue into a large value."""
    g, z = fix.ground, fix.size
    if not (g.valid and z.valid):
        return math.nan
    zo = np.asarray(z.offset_ne_m, dtype=np.float64)
    n = float(np.hypot(zo[0], zo[1]))
    if not n > 0.0:
        return math.nan
    u = zo / n
    y = float(u @ (np.asarray(g.offset_ne_m, dtype=np.float64) - zo))
    var = float(u @ (np.asarray(g.cov_ne_m2) + np.asarray(z.cov_ne_m2)) @ u)
    if not var > 0.0:
        return math.nan
    return y * y / var


@functools.lru_cache(maxsize=8)
def ground_size_gate(gate_chi2: float) -> float:
    """The bound on :func:`ground_size_disagreement` (one degree of freedom) with the same
    tail probability as the estimator's two-dimensional gate ``gate_chi2``: a 2-dof χ² has
    ``P(> g) = exp(−g/2)``; the 1-dof bound is the square of the normal quantile leaving that
    probability in both tails (13.8, 99.9 % → 10.8)."""
    p = math.exp(-0.5 * gate_chi2)
    return NormalDist().inv_cdf(1.0 - 0.5 * p) ** 2


def coast_rollback_age(rollback_s: float, doubt_age_s: float, last_update_s: float,
                       follow_since_s: float, doubt_since_s: float = math.nan,
                       refit_s: float = math.nan) -> float:
    """How far back (s before the latest measurement) a coast that ends a FOLLOW starts from:
    ``rollback_s`` (the last frames before a loss are the least trustworthy), plus the time
    the verifier has doubted the box (``doubt_age_s``; NaN: no doubt), but not back past the
    start of that FOLLOW (``follow_since_s``): after a short re-acquisition — a person who
    turned, found again away from the old prediction — its first measurement stays.

    Unless that FOLLOW resumed after a *refit* (``refit_s``, the frame time of the latest
    restart of the tracker on the whole person around a box that held only part of them,
    within ``rollback_s`` before ``follow_since_s``) and the verifier began to doubt the box
    within ``rollback_s`` of the FOLLOW's start (``doubt_since_s``, the frame time of the
    first doubted frame): then the refit put the tracker on something else — seen in the
    pipelined loop in ``occlusion``: a person just going behind an occluder was refitted,
    the new box stayed on the occluder's edge and dragged the estimate's velocity from 1.2
    to 0.1 m/s along the line of sight — and the coast starts from before it, as though the
    refit had not happened. A re-acquisition after a colour re-detection that is doubted at
    once is kept as before: in ``long`` those were people who had turned. (``follow_since_s``
    is a link time, the other two frame times; they differ by the processing latency, well
    inside ``rollback_s``.)"""
    age = rollback_s + (doubt_age_s if math.isfinite(doubt_age_s) else 0.0)
    refitted = (math.isfinite(refit_s) and math.isfinite(follow_since_s)
                and follow_since_s - refit_s <= rollback_s)
    disowned = (refitted and math.isfinite(doubt_since_s)
                and doubt_since_s - follow_since_s < rollback_s)
    if math.isfinite(last_update_s) and math.isfinite(follow_since_s) and not disowned:
        age = min(age, last_update_s - follow_since_s)
    return age


def _tuple(v) -> tuple[float, ...] | None:
    if v is None:
        return None
    return tuple(float(x) for x in np.asarray(v, dtype=np.float64).reshape(-1))


def _finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


class FollowApp:
    """The follow-me application: tracker, geometry, estimator, state machine, control, link.

    Parameters
    ----------
    vehicle : link.vehicle.Vehicle
        The link to the autopilot (or anything with its interface: ``telemetry``,
        ``follow_state``, ``command_velocity``, ``command_gimbal``, ``request_follow_mode``,
        ``release``, ``hold``/``rtl``/``land``). The app never calls ``poll``.
    tracker : tracker.Tracker
        A fresh tracker (``tracker.create(name)``); it is (re)initialised on each selection.
    config : FollowConfig
    image_size : (width_px, height_px)
        Size of the frames that :meth:`step` will get.
    perf_clock : callable, optional
        Wall-clock for the stage timings in the status record only (default
        ``time.perf_counter``); it never influences a decision.
    """

    def __init__(self, vehicle, tracker, config: FollowConfig | None = None,
                 image_size: tuple[int, int] = (640, 480),
                 perf_clock: Callable[[], float] = time.perf_counter) -> None:
        self.vehicle = vehicle
        self.tracker = tracker
        self.config = config or FollowConfig()
        w, h = (int(image_size[0]), int(image_size[1]))
        self.image_size = (w, h)
        self.intrinsics = CameraIntrinsics.from_params(self.config.camera, w, h)
        self.estimator = TargetEstimator(self.config.estimator)
        self.controller = FollowController(self.config.control, self.config.limits, self.config.camera)
        self.machine = MachineState()
        self.frame_index = -1
        self._perf = perf_clock
        self._tracking = False
        self._pending: tuple[UserCommand, object | None] | None = None
        # Held while the tracker runs or restarts: a runner may run the tracker on frame k+1
        # on another thread while frame k is decided (:meth:`track_ahead`); ``decide``'s
        # restarts then wait for it, and count in ``tracker_restarts``.
        self.tracker_lock = threading.Lock()
        self.tracker_restarts = 0
        self._last_step_s = math.nan
        self._last_box = None
        self._last_conf = math.nan
        self._last_near = True
        self._last_frame_s = math.nan
        self._coast_unsure_since_s = math.nan  # COAST: when the prediction's std passed the limit
        self._coast_steady = False  # COAST: the target moved steadily before the loss
        self._vel_history: deque[tuple[float, float, float]] = deque()  # (t, vn, ve) while following
        self._search_ref_rad = math.nan  # SEARCH: the sweep's reference bearing (the prediction's)
        self._search_dir = 1.0  # SEARCH: +1 clockwise first (the side the target went), -1 not
        self._search_since_s = math.nan  # the sweep those two belong to (MachineState.search_since_s)
        self._seen_bearings: deque[tuple[float, float]] = deque(maxlen=64)  # (t, bearing) of good fixes
        self._last_seen_ne: tuple[float, float] | None = None  # the last fix the estimator took (NE m)
        self._search_fixed = False  # SEARCH: the reference stays put (the last-seen place's bearing)
        self.home_ne_m: tuple[float, float] | None = None
        self._last_texts: dict[str, float] = {}  # status text -> when it was last sent
        self._person_height_m = self.config.camera.person_height_m  # learned apparent height
        self._doubt_since_s = math.nan  # frame time since which the verifier doubts the box
        self._anchor = None  # identity: the estimate (t, x, P) from before a look-alike came near
        self._rival_last_s = math.nan  # identity: when a look-alike was last found
        self._identity_streak = 0  # identity: checks in a row that favoured the look-alike
        self._break = None  # identity: (when, the estimate (t, x, P) from before a break in the motion)
        self._break_streak = 0  # identity: checks in a row that found the person at the break's prediction
        self._refit_until_s = -math.inf  # frame time until which a partial box is looked for
        self._refit_s = math.nan  # frame time of the latest refit (a restart on the whole person)
        self._locate_memo = None  # (pose, camera params, {box: fix}): see _locate
        # A second opinion on the target's identity (colours), independent of the tracker.
        self.verifier = AppearanceVerifier(self.config.verify) if self.config.verify.enabled else None

    # -- operator input ----------------------------------------------------------------------
    def select(self, box) -> None:
        """Track (and, once confirmed, follow) the person in ``box`` on the next frame."""
        x, y, bw, bh = (float(box.x), float(box.y), float(box.w), float(box.h))
        if not all(math.isfinite(v) for v in (x, y, bw, bh)) or bw < 2 or bh < 2:
            raise AppError(f"start box must be finite and at least 2×2 px, got {(x, y, bw, bh)}")
        w, h = self.image_size
        if x + bw <= 0 or y + bh <= 0 or x >= w or y >= h:
            raise AppError(f"start box {(x, y, bw, bh)} lies outside the {w}×{h} image")
        self._pending = (UserCommand.SELECT, box)

    def engage(self) -> None:
        """Resume following the tracked target (after a pilot override, link loss or hand-over)."""
        self._pending = (UserCommand.ENGAGE, None)

    def stop(self) -> None:
        """Stop tracking and following."""
        self._pending = (UserCommand.STOP, None)

    @property
    def mode(self) -> Mode:
        return self.machine.mode

    def _collect_requests(self) -> None:
        """Ground-station selections (MAVLink camera protocol) become pending commands; they
        take effect on the next frame."""
        cam = getattr(self.vehicle, "camera", None)
        if cam is None:
            return
        from link.camera import StopTracking, TrackPoint, TrackRectangle

        w, h = self.image_size
        for req in cam.take_requests():
            try:
                if isinstance(req, TrackRectangle):
                    self.select(box_from_normalised_rect(req.top_left_x, req.top_left_y,
                                                         req.bottom_right_x, req.bottom_right_y, w, h))
                elif isinstance(req, TrackPoint):
                    self.select(box_from_normalised_point(req.x, req.y, req.radius, w, h))
                elif isinstance(req, StopTracking):
                    self.stop()
            except (GeometryError, AppError) as exc:
                log.warning("ground-station selection ignored: %s", exc)

    # -- one tick -----------------------------------------------------------------------------
    def step(self, frame: np.ndarray, frame_time_s: float, now_s: float) -> StatusRecord:
        """Process one frame captured at ``frame_time_s``; ``now_s`` is the time now (s, the
        link's clock, ≥ ``frame_time_s``). Returns the tick's status record.

        Equal to ``decide(track(frame), frame_time_s, now_s)``; a real-time runner calls the two
        halves itself so that the slow one (the tracker) runs without holding the link.
        """
        return self.decide(self.track(frame), frame_time_s, now_s)

    def track(self, frame: np.ndarray) -> TrackStage:
        """The tracker's half of a tick: (re)initialise on a pending selection, else update.
        Touches nothing but the tracker (no vehicle, no clock but the timing one)."""
        self._check_frame(frame)
        pending, self._pending = self._pending, None
        command, box_sel = pending if pending is not None else (UserCommand.NONE, None)
        with self.tracker_lock:
            return self._run_tracker(frame, command, box_sel, self._tracking)

    def track_ahead(self, frame: np.ndarray, tracking: bool) -> TrackStage:
        """:meth:`track` for a frame whose predecessor is still to be decided, on another
        thread while ``decide`` runs: no pending command (the caller makes sure of that), and
        ``tracking`` as :meth:`ahead_state` read it before the handover.

        Its result is :meth:`track`'s only if that decision changed nothing the tracker
        depends on — the caller compares :meth:`ahead_state` before and after and otherwise
        calls :meth:`track` again. That is exact because every such change starts the tracker
        afresh or stops it: a restart (``tracker.init``, which forgets everything before it)
        or a selection does, and a stop (or stop command) leaves it unused until the next
        selection. The one exception, a pending ENGAGE, tracks as no command does:
        :meth:`adopt_ahead` relabels the stage."""
        self._check_frame(frame)
        with self.tracker_lock:
            return self._run_tracker(frame, UserCommand.NONE, None, tracking)

    def ahead_state(self) -> tuple[bool, int, tuple[UserCommand, object | None] | None]:
        """What :meth:`track` on the next frame depends on besides the tracker's own state:
        whether it tracks, how often it was restarted, and the pending command."""
        return self._tracking, self.tracker_restarts, self._pending

    def adopt_ahead(self, stage: TrackStage, before) -> TrackStage | None:
        """``stage`` from :meth:`track_ahead` as :meth:`track` would have given it, with
        ``before`` the :meth:`ahead_state` at its handover; None when the decision in between
        changed what the tracker must do (call :meth:`track`)."""
        tracking, restarts, _ = before
        now_tracking, now_restarts, pending = self.ahead_state()
        if now_tracking != tracking or now_restarts != restarts:
            return None
        if pending is None:
            return stage
        if pending[0] is UserCommand.ENGAGE:
            self._pending = None  # consumed, as track would
            return replace(stage, command=UserCommand.ENGAGE, box_sel=None)
        return None

    def _check_frame(self, frame) -> None:
        w, h = self.image_size
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape[:2] != (h, w):
            shape = getattr(frame, "shape", None)
            raise AppError(f"frame must be uint8 {h}×{w}(×3), got {type(frame).__name__} {shape}")

    def _run_tracker(self, frame: np.ndarray, command: UserCommand, box_sel,
                     tracking: bool) -> TrackStage:
        timings: dict[str, float] = {}
        result = None
        t0 = self._perf()
        if command is UserCommand.SELECT:
            self.tracker.init(frame, box_sel)
            timings["track_init"] = 1000.0 * (self._perf() - t0)
            self._tracking = True
        elif tracking and command is not UserCommand.STOP:
            result = self.tracker.update(frame)
            timings["track"] = 1000.0 * (self._perf() - t0)
        return TrackStage(frame, command, box_sel, result, timings)

    def _restart_tracker(self, frame: np.ndarray, box) -> None:
        """``decide`` starts the tracker afresh on ``box`` (after waiting for a tracker that
        runs ahead on another thread, :meth:`track_ahead`)."""
        with self.tracker_lock:
            self.tracker.init(frame, box)
            self.tracker_restarts += 1

    def _link_inputs(self) -> dict[str, object]:
        """Mode changes by others and the link's own release, for the state machine.

        A stand-in vehicle without the link's counters (a replay, a test double) leaves the
        state machine's defaults, which turn those two checks off.
        """
        if not all(hasattr(self.vehicle, a) for a in
                   ("mode_changes_by_others", "release_reason", "commanding")):
            return {}
        return link_inputs(self.vehicle)

    def tick(self, now_s: float) -> StatusRecord:
        """A tick without a new frame (the camera stalled or processing is behind): the state
        machine sees the age of the latest frame — beyond ``frame_timeout_s`` the target counts
        as lost — and the control laws run on the prediction. Nothing is tracked or measured."""
        last = self._last_frame_s if math.isfinite(self._last_frame_s) else now_s
        return self.decide(None, last, now_s)

    def decide(self, stage: TrackStage | None, frame_time_s: float, now_s: float) -> StatusRecord:
        """The rest of a tick: geometry, estimator, state machine, control, link commands.
        ``stage`` None: a tick between frames (:meth:`tick`)."""
        t_start = self._perf()
        if not (math.isfinite(frame_time_s) and math.isfinite(now_s)):
            raise AppError(f"times must be finite, got frame {frame_time_s!r}, now {now_s!r}")
        new_frame = stage is not None
        if new_frame:
            timings = dict(stage.timings)
            frame, command, box_sel, result = stage.frame, stage.command, stage.box_sel, stage.result
            self.frame_index += 1
        else:
            timings, frame, command, box_sel, result = {}, None, UserCommand.NONE, None, None
        cfg = self.config
        tel = self.vehicle.telemetry
        self._collect_requests()
        conf = float(result.confidence) if result is not None else math.nan
        if not math.isfinite(conf):
            conf = math.nan
        if not new_frame:
            conf = self._last_conf  # the state machine judges the latest processed frame
        track_conf = conf  # the tracker's own figure, for the record
        verdict = None
        doubt_age_s = math.nan
        if new_frame and self.verifier is not None:
            t0 = self._perf()
            if command is UserCommand.SELECT:
                self.verifier.select(frame, box_sel)
                self._anchor, self._rival_last_s = None, math.nan  # a new person
                self._identity_streak = 0
                self._break, self._break_streak = None, 0
                self._refit_until_s = -math.inf
            elif result is not None and math.isfinite(conf):
                following = is_following_mode(self.machine.mode.value)
                verdict = self.verifier.check(frame, result.box, conf,
                                              conf >= cfg.state.confidence_threshold, following)
                if verdict.doubt <= 0:
                    self._doubt_since_s = math.nan
                elif not math.isfinite(self._doubt_since_s):
                    self._doubt_since_s = frame_time_s
                doubt_age_s = frame_time_s - self._doubt_since_s  # NaN: no doubt
                if not verdict.accepted:
                    conf = 0.0  # not the person: the frame counts as "tracker unsure"
                found = None
                refit = following and frame_time_s <= self._refit_until_s
                if verdict.redetect:
                    found = self._redetect(frame, frame_time_s, result.box, following=following)
                    if found is not None:
                        self._refit_until_s = frame_time_s + cfg.verify.refit_window_s
                elif (not following and verdict.accepted and cfg.verify.redetect
                      and not self._box_is_whole(result.box, frame_time_s)):
                    # Tracker and appearance agree the box is the person, but it cannot be
                    # placed as a whole upright person: its size went wrong (a person running
                    # in under the camera is seen more and more from above, shorter and
                    # wider, while the tracker's box keeps its shape and grows). Look for the
                    # whole person; the tracker restarts on a box of the right size.
                    found = self._redetect(frame, frame_time_s, result.box, following=False)
                elif following and verdict.accepted:
                    if refit:
                        found = self._refit(frame, frame_time_s, result.box)
                        if found is not None:
                            self._refit_until_s = -math.inf  # once: the whole person is in the box
                            self._refit_s = frame_time_s
                    if found is None and cfg.verify.identity_check:
                        found = self._identity_check(frame, frame_time_s, result.box)
                if found is not None:  # the person elsewhere: restart the tracker there
                    from tracker.base import Box

                    self._restart_tracker(frame, Box(*found[0]))
                    verdict = found[1]
                    conf = 0.0  # this frame's box was not the person's
            timings["verify"] = 1000.0 * (self._perf() - t0)

        # 2. geometry at the frame's time
        t0 = self._perf()
        snap = vehicle_snapshot(tel, frame_time_s)
        now_snap = vehicle_snapshot(tel, now_s)
        fix: TargetFix | None = None
        fix_error = ""
        fix_note = ""
        if result is not None and math.isfinite(conf) and snap.complete:
            try:
                fix = self._locate(result.box, self._camera_rotation(snap), snap)
            except GeometryError as exc:
                fix_error = str(exc)
        timings["geometry"] = 1000.0 * (self._perf() - t0)

        # 3. estimator consistency (the state machine needs it before the update)
        t0 = self._perf()
        healthy = math.isfinite(conf) and conf >= cfg.state.confidence_threshold
        r_meas = None
        near = True
        size_nis = math.nan
        if fix is not None and fix.valid:
            r_meas = measurement_covariance(fix.cov_ne_m2, fix.range_m, conf, cfg.estimator)
            near = self.estimator.is_consistent(fix.pos_ne_m, r_meas, frame_time_s,
                                                radius_m=cfg.state.reacquire_radius_m)
            size_nis = ground_size_disagreement(fix)
            if size_nis > ground_size_gate(cfg.estimator.gate_chi2):
                # The feet say one range, the box height another: the box is not a whole
                # upright person (a tracker that slid onto the ground or an occluder, or a
                # person half hidden). Not a measurement to follow.
                near = False
                fix_note = (f"ground and size ranges disagree ({fix.ground.range_m:.1f} m vs "
                            f"{fix.size.range_m:.1f} m): box not used")
        elif healthy:
            near = False  # seen, but cannot be placed on the ground: not a usable measurement
        if new_frame:
            self._last_conf, self._last_near, self._last_frame_s = conf, near, frame_time_s
        else:
            near = self._last_near
        frame_age = now_s - self._last_frame_s if math.isfinite(self._last_frame_s) else math.nan
        est_now = self.estimator.predicted(now_s)
        timings["estimate"] = 1000.0 * (self._perf() - t0)

        # 4. state machine
        att = tel.attitude
        tel_age = now_s - att.t_s if att is not None else math.inf
        follow_active = (getattr(self.vehicle, "follow_state", None) is not None
                         and self.vehicle.follow_state.value == "following"
                         and tel.mode is not None and self._in_follow_mode(tel.mode))
        airborne = self._airborne(tel, now_snap)
        inputs = Inputs(now_s=now_s, command=command, track_confidence=conf, near_prediction=near,
                        telemetry_age_s=tel_age, follow_mode_active=follow_active, airborne=airborne,
                        estimate_valid=est_now.valid or not self.estimator.initialised,
                        new_frame=new_frame, frame_age_s=frame_age,
                        **self._link_inputs())
        steady = False  # COAST is entered from FOLLOW only: the test below is this tick's
        if self.machine.mode is Mode.FOLLOW:
            # Whether the target moved steadily before the frames that may be losing it (the
            # coast starts from before them), or walked steadily since a late turn: either
            # way a longer coast, at full speed while the prediction is precise.
            t_end = now_s - cfg.estimator.coast_rollback_s
            c = cfg.control
            steady, recent = coast_steadiness(self._vel_history, t_end, c.coast_steady_window_s,
                                              c.coast_steady_mps, c.coast_recent_window_s,
                                              c.coast_recent_max_mps, c.coast_max_decel_mps2)
            steady = steady or recent
            inputs = replace(inputs, target_steady=steady)
        prev_mode = self.machine.mode
        prev_since = self.machine.since_s
        self.machine, act = transition(self.machine, inputs, cfg.state)

        # 5. side effects of the transition
        if act.stop_tracker:
            self._tracking = False
        if act.reset_estimator:
            self.estimator.clear()
        if act.reset_controller:
            self.controller.reset()
        if (act.start_tracker and command is not UserCommand.SELECT and self._last_box is not None
                and frame is not None):
            self._restart_tracker(frame, self._last_box)  # not reached today: SELECT is the only start
            self._tracking = True
        if command is UserCommand.SELECT:
            self._last_box = box_sel
            self._person_height_m = cfg.camera.person_height_m  # a new person
            self._seen_bearings.clear()
            self._last_seen_ne = None
        est_update = "none"
        nis = None
        t0 = self._perf()
        if (new_frame and fix is not None and fix.valid and healthy and r_meas is not None
                and not size_nis > ground_size_gate(cfg.estimator.gate_chi2)):
            upd = self.estimator.update(fix.pos_ne_m, r_meas, frame_time_s)
            est_update = upd.outcome
            nis = _finite_or_none(upd.nis)
            if upd.outcome == "accepted" and self.machine.mode is Mode.FOLLOW:
                self._calibrate_person_height(fix)
        if (self.machine.mode is Mode.COAST and prev_mode is Mode.FOLLOW
                and self.estimator.rollback(coast_rollback_age(
                    cfg.estimator.coast_rollback_s, doubt_age_s,
                    self.estimator.last_update_s, prev_since, self._doubt_since_s,
                    self._refit_s))):
            est_update = "rollback"  # coast from before the frames that lost the target
        if self.machine.mode is Mode.COAST and prev_mode is Mode.FOLLOW and not steady:
            # a person slowing hard as they were lost is predicted to stop, not to run on
            # (after steady motion the slowing in the last frames is an occluder's drag)
            decel = coast_stop_decel(self._vel_history, now_s, cfg.control.coast_stop_window_s,
                                     cfg.control.coast_stop_decel_mps2)
            if decel > 0.0 and self.estimator.initialised:
                self.estimator.brake(decel)
                log.info("coasting to a stop: the target was slowing at %.2f m/s^2", decel)
        if est_update in ("none", "rollback") and new_frame and self.estimator.initialised:
            self.estimator.predict_to(frame_time_s)
            est_update = "coast" if est_update == "none" else est_update
        timings["estimate"] += 1000.0 * (self._perf() - t0)
        self._record_velocity(now_s)
        if (new_frame and self.machine.mode is Mode.FOLLOW and est_update == "accepted"
                and fix is not None and math.isfinite(fix.bearing_ned_rad)):
            self._seen_bearings.append((frame_time_s, float(fix.bearing_ned_rad)))
        if est_update in ("init", "accepted", "reset_after_rejects") and fix is not None:
            self._last_seen_ne = (float(fix.pos_ne_m[0]), float(fix.pos_ne_m[1]))
        self._apply_link_actions(act)

        # 6. control
        t0 = self._perf()
        dt = now_s - self._last_step_s if math.isfinite(self._last_step_s) else math.nan
        self._last_step_s = now_s
        if self.home_ne_m is None and tel.home is not None:
            self.home_ne_m = (tel.home.north_m, tel.home.east_m)
        # Target and vehicle are both taken at the time the command takes effect: predicting
        # only the target by the latency would leave the vehicle v·latency too close at any
        # steady speed (and the relative-velocity part damps the distance loop).
        latency_s = cfg.estimator.command_latency_s
        vstate = VehicleState(now_snap.horizontal_pos_after(latency_s), now_snap.yaw_rad,
                              now_snap.height_agl_m, self.home_ne_m or (0.0, 0.0),
                              now_snap.gimbal_pitch_rad)
        cmd: FollowCommand | None = None
        est_cmd = self.estimator.predicted(now_s + latency_s)
        if act.output in (Output.FOLLOW, Output.COAST) and self.estimator.initialised and est_cmd.valid:
            seen = act.output is Output.FOLLOW and fix is not None and fix.valid
            scale = 1.0
            if act.output is Output.COAST:
                # A target that moved steadily before the loss (a person walking on behind a
                # wall) is coasted after at full speed while the prediction is precise, then
                # the speed decays; after an unsteady one (turning, slowing) it decays at once.
                if prev_mode is not Mode.COAST:
                    self._coast_unsure_since_s = math.nan
                    self._coast_steady = steady  # full speed while precise
                unsure = (not self._coast_steady
                          or coast_prediction_unsure(est_cmd.pos_std_m, cfg.control.coast_full_speed_std_m))
                if unsure and not math.isfinite(self._coast_unsure_since_s):
                    self._coast_unsure_since_s = now_s
                since = self._coast_unsure_since_s if math.isfinite(self._coast_unsure_since_s) else now_s
                scale = coast_speed_scale(now_s - since, cfg.control.coast_decay_s)
            cmd = self.controller.step(
                vstate, est_cmd.pos_ne_m, est_cmd.vel_ne_mps, dt,
                bearing_ned_rad=fix.bearing_ned_rad if seen else math.nan,
                elevation_ned_rad=fix.elevation_ned_rad if seen else math.nan,
                speed_scale=scale)
        elif act.output is Output.SEARCH:
            cmd = self.controller.search(vstate, self._search_heading(now_s, vstate, est_cmd), dt,
                                         distance_m=cfg.state.search_distance_m)
        elif (act.output is Output.HOVER and self.machine.mode is not Mode.ENGAGE
              and self.estimator.initialised and est_cmd.valid):
            # HOLD / REACQUIRE / LOST (hold): stay, but keep the camera on the prediction
            cmd = self.controller.step(vstate, est_cmd.pos_ne_m, est_cmd.vel_ne_mps, dt, hover=True)
        elif act.output is not Output.NONE:
            cmd = self.controller.hold(vstate, dt)
        if cmd is not None:
            self._send(cmd, now_s)
        timings["control"] = 1000.0 * (self._perf() - t0)
        self._report_tracking(result)
        timings["total"] = 1000.0 * (self._perf() - t_start) + (sum(stage.timings.values()) if stage else 0.0)

        reason = act.reason
        if verdict is not None and verdict.note:
            reason = f"{reason}; {verdict.note}"
        if fix_note:
            reason = f"{reason}; {fix_note}"
        if fix_error:
            reason = f"{reason}; geometry: {fix_error}"
        elif fix is not None and not fix.valid:
            reason = f"{reason}; no ground fix ({fix.ground.why or fix.size.why})"
        if self.machine.mode is not prev_mode:
            after = f" after {now_s - prev_since:.1f} s" if self.frame_index > 0 else ""
            log.info("%s -> %s%s: %s", prev_mode.value, self.machine.mode.value, after, act.reason)
        if act.statustext:
            log.info("%s", act.statustext)
            self._announce(act.statustext, act.severity, now_s)
        return StatusRecord(
            t_s=float(now_s),
            frame_index=self.frame_index if new_frame else None,
            frame_time_s=float(frame_time_s) if new_frame else None,
            box=_tuple((result.box.x, result.box.y, result.box.w, result.box.h)) if result is not None
            else (_tuple((box_sel.x, box_sel.y, box_sel.w, box_sel.h)) if act.start_tracker and box_sel else None),
            confidence=_finite_or_none(track_conf),
            score=_finite_or_none(float(result.score)) if result is not None else None,
            fix_valid=bool(fix is not None and fix.valid),
            fix_method=fix.method if fix is not None else "none",
            fix_pos_ne_m=_tuple(fix.pos_ne_m) if fix is not None and fix.valid else None,
            fix_range_m=_finite_or_none(fix.range_m) if fix is not None and fix.valid else None,
            bearing_err_rad=_finite_or_none(fix.bearing_err_rad) if fix is not None else None,
            elevation_err_rad=_finite_or_none(fix.elevation_err_rad) if fix is not None else None,
            est_valid=bool(est_cmd.valid),
            est_pos_ne_m=_tuple(est_cmd.pos_ne_m) if est_cmd.valid else None,
            est_vel_ne_mps=_tuple(est_cmd.vel_ne_mps) if est_cmd.valid else None,
            est_pos_std_m=est_cmd.pos_std_m if est_cmd.valid else None,
            est_update=est_update,
            est_nis=nis,
            est_rejected_total=self.estimator.rejected_total,
            vehicle_pos_ned_m=_tuple(now_snap.pos_ned_m) if all(map(math.isfinite, now_snap.pos_ned_m)) else None,
            vehicle_yaw_rad=_finite_or_none(now_snap.yaw_rad),
            height_agl_m=_finite_or_none(now_snap.height_agl_m),
            gimbal_pitch_rad=_finite_or_none(now_snap.gimbal_pitch_rad),
            vehicle_mode=tel.mode.name if tel.mode is not None else "",
            follow_mode_active=follow_active,
            airborne=airborne,
            telemetry_age_s=_finite_or_none(tel_age),
            state=self.machine.mode.value,
            reason=reason,
            output=act.output.value,
            request_follow_mode=act.request_follow_mode,
            release=act.release,
            request_mode=act.request_mode,
            statustext=act.statustext,
            cmd_vel_ned_mps=(cmd.vn_mps, cmd.ve_mps, cmd.vd_mps) if cmd is not None else None,
            cmd_yaw_rate_rads=cmd.yaw_rate_rads if cmd is not None else None,
            cmd_gimbal_pitch_rad=_finite_or_none(cmd.gimbal_pitch_rad) if cmd is not None else None,
            limited=tuple(cmd.limited) if cmd is not None else (),
            pid={k: {"p": t.p, "i": t.i, "d": t.d, "out": t.output} for k, t in cmd.terms.items()}
            if cmd is not None and act.output in (Output.FOLLOW, Output.COAST) else {},
            timings_ms={k: round(v, 3) for k, v in timings.items()},
        )

    # -- helpers ------------------------------------------------------------------------------
    def _record_velocity(self, now_s: float) -> None:
        """Keep the estimated velocity of the last few seconds of FOLLOW (for the coast's
        steadiness test); cleared whenever the machine is in another state."""
        hist = self._vel_history
        if self.machine.mode is not Mode.FOLLOW or not self.estimator.initialised:
            if self.machine.mode is not Mode.COAST:
                hist.clear()
            return
        est = self.estimator.predicted(now_s)
        if est.valid and np.all(np.isfinite(est.vel_ne_mps)):
            hist.append((now_s, float(est.vel_ne_mps[0]), float(est.vel_ne_mps[1])))
        c = self.config.control
        keep = max(c.coast_steady_window_s, c.coast_recent_window_s) + self.config.estimator.coast_rollback_s + 1.0
        while hist and hist[0][0] < now_s - keep:
            hist.popleft()

    def _search_heading(self, now_s: float, vstate: VehicleState, est) -> float:
        """The search sweep's heading now: :func:`follow.control.search_yaw_offset` around the
        predicted bearing (extrapolated past the estimate's horizon) — or, after a coast of a
        target that was not moving steadily (``search_last_seen_unsteady``), around the
        bearing of the place they were last seen — first toward the side the person was
        moving to across the picture when last seen (their measured bearings' last second;
        the prediction's when those hardly moved; clockwise when neither is known). For
        ``search_sighting_s`` after a fix the estimator took since the sweep began, the
        heading is the prediction's bearing instead (the sweep stops on the sighting)."""
        p = self.config.state
        pn, pe, _ = vstate.pos_ned_m
        since = self.machine.search_since_s
        new_sweep = since != self._search_since_s
        if new_sweep:
            self._search_since_s = since
            self._search_ref_rad = vstate.yaw_rad  # where the camera looks, until a prediction says more
            self._search_dir = 1.0
            # which way the person was moving across the view in the last second they were
            # seen (measured bearings); a bearing that hardly moved: the prediction's turning
            seen = self._seen_bearings
            moved = 0.0
            if seen:
                t_last = seen[-1][0]
                first = next(b for t, b in seen if t >= t_last - 1.0)
                moved = float(wrap_angle(seen[-1][1] - first))
            if abs(moved) >= math.radians(2.0):
                self._search_dir = 1.0 if moved > 0.0 else -1.0
            elif est.valid and math.isfinite(pn) and math.isfinite(pe):
                rel = np.asarray(est.pos_ne_m) - np.array([pn, pe])
                turning = float(rel[0] * est.vel_ne_mps[1] - rel[1] * est.vel_ne_mps[0])
                self._search_dir = -1.0 if turning < 0.0 else 1.0
            # After an unsteady coast the camera has just followed the prediction there and
            # not found them: look round the place they were last seen instead, and keep it.
            self._search_fixed = False
            if (p.search_last_seen_unsteady and not self._coast_steady
                    and self._last_seen_ne is not None and math.isfinite(pn) and math.isfinite(pe)):
                dn, de = self._last_seen_ne[0] - pn, self._last_seen_ne[1] - pe
                if math.hypot(dn, de) > 0.5:  # not (nearly) under the vehicle
                    self._search_ref_rad = math.atan2(de, dn)
                    self._search_fixed = True
        if (not self._search_fixed and self.estimator.initialised
                and math.isfinite(pn) and math.isfinite(pe)):
            # centred on the predicted bearing, extrapolated past the estimate's horizon too:
            # it only says where to look first (nothing is flown toward it), and a person
            # walking steadily behind a long wall is still there
            rel = np.asarray(est.pos_ne_m) - np.array([pn, pe])
            if np.all(np.isfinite(rel)):
                self._search_ref_rad = math.atan2(rel[1], rel[0])
        last = self.estimator.last_update_s
        if (self.estimator.initialised and math.isfinite(last) and last >= since
                and now_s - last <= p.search_sighting_s and est.valid
                and math.isfinite(pn) and math.isfinite(pe)):
            # seen since the sweep began (a re-acquisition that failed, a frame or two at the
            # edge of the picture): face the prediction from that sighting for a while
            rel = np.asarray(est.pos_ne_m) - np.array([pn, pe])
            if np.all(np.isfinite(rel)) and math.hypot(rel[0], rel[1]) > 0.5:
                return float(math.atan2(rel[1], rel[0]))
        off = search_yaw_offset(now_s - since, p.search_sweep_rad, p.search_yaw_rate_rads, self._search_dir)
        return float(wrap_angle(self._search_ref_rad + off))

    def _locate(self, box, r_ned_cam, snap: VehicleSnapshot) -> TargetFix:
        """:func:`follow.geometry.locate_target` for ``box`` seen from ``snap`` through
        ``r_ned_cam``. Within one pose (a frame) each box is located once: the identity
        check, the re-detection's candidates and the geometry stage ask for the same fixes
        (≈ 0.4 ms each), so they are kept until the pose, the camera parameters or the
        learned person height change."""
        from follow.geometry import locate_target

        params = self.config.camera
        pose = (np.asarray(r_ned_cam, dtype=np.float64).tobytes(), *snap.pos_ned_m[:2],
                snap.height_agl_m, self._person_height_m)
        memo = self._locate_memo
        if memo is None or memo[0] != pose or memo[1] is not params:
            memo = self._locate_memo = (pose, params, {})
        key = _box_key(box)
        fix = memo[2].get(key)
        if fix is None:
            if self._person_height_m != params.person_height_m:
                params = replace(params, person_height_m=self._person_height_m)
            fix = memo[2][key] = locate_target(box, self.intrinsics, r_ned_cam, snap.pos_ned_m[:2],
                                               snap.height_agl_m, params)
        return fix

    def _identity_check(self, frame: np.ndarray, frame_time_s: float, box):
        """Following: is a look-alike near the tracked person, and has the tracker gone to them?

        A second candidate of the person's colours near the prediction (:meth:`_redetect`
        with the tracker's own box excluded) means the identity may rest on motion alone.
        While the two are more than ``identity_apart_m`` apart (and the tracked one is no
        farther from the kept estimate's prediction than the other), an *anchor* is kept
        up to date: the estimate ``identity_anchor_lag_s`` before the latest measurement.
        Once they are nearer, it is frozen: carried forward at constant velocity, it says
        where the person who walked that way before they met should be. When the tracked
        box's fix is farther from that than the other's by ``identity_margin_m``, and the
        other's is within ``identity_match_m`` of it, in ``identity_frames`` checks in a row,
        the tracker has slid to the look-alike: the
        estimate goes back to the anchor and the other box is handed back (the caller
        restarts the tracker there and treats the frame as "tracker unsure"; the state
        machine then confirms the person as after any loss). The anchor outlives the restart
        (in `crossing` the restarted tracker slid to the look-alike again half a second
        later, still beside the person); it is forgotten when no second person has been
        found for ``identity_hold_s``, or replaced once the two are apart again.

        Colour cannot tell look-alikes apart; positions in one frame can (they share the
        drone's pose error, so they are compared in metres). The rule is only as good as the
        constant-velocity extrapolation: a person who turned just before the meeting is
        predicted between the two.

        Returns
        -------
        ((x, y, w, h), Verdict) or None
        """
        vp = self.config.verify
        broken = self._motion_break(frame_time_s, box)
        if broken is not None:
            return self._break_search(frame, frame_time_s, box, broken)
        rival = self._redetect(frame, frame_time_s, box, following=True, exclude=box)
        if rival is None:
            if not frame_time_s - self._rival_last_s <= vp.identity_hold_s:
                self._anchor = None
            return None
        self._rival_last_s = frame_time_s
        from tracker.base import Box

        fix_t, fix_r = self._fix_of(box, frame_time_s), self._fix_of(Box(*rival[0]), frame_time_s)
        if fix_t is None or fix_r is None:
            return None
        # Two people in one frame share the drone's pose errors: their fixes are compared in
        # metres, not by the fixes' covariances (which are mostly that common error).
        sep = float(np.hypot(*(np.asarray(fix_r.pos_ne_m, dtype=np.float64)
                               - np.asarray(fix_t.pos_ne_m, dtype=np.float64))))
        d_track = d_rival = math.nan
        if self._anchor is not None:
            pred = self.estimator.predicted_from(self._anchor, frame_time_s).pos_ne_m
            d_track = float(np.hypot(*(np.asarray(fix_t.pos_ne_m, dtype=np.float64) - pred)))
            d_rival = float(np.hypot(*(np.asarray(fix_r.pos_ne_m, dtype=np.float64) - pred)))
            log.debug("identity t=%.2f: from the kept estimate (%.2f s) the tracked %.2f m, the "
                      "other %.2f m", frame_time_s, self._anchor[0], d_track, d_rival)
            if d_track - d_rival > vp.identity_margin_m and d_rival <= vp.identity_match_m:
                self._identity_streak += 1
            else:
                self._identity_streak = 0
            if self._identity_streak >= vp.identity_frames:
                self._identity_streak = 0
                if self.estimator.initialised and self.estimator.t_s > self._anchor[0]:
                    self.estimator.rollback(self.estimator.t_s - self._anchor[0] - 1e-9)
                # the anchor is kept: while the look-alike is still near, the restarted
                # tracker can slide again, and only the motion from before they met tells
                return rival[0], replace(rival[1], note=(
                    f"the tracked box left the motion from before a look-alike came near "
                    f"({d_track:.1f} m vs {d_rival:.1f} m): restarted on the other"))
        if sep > vp.identity_apart_m and not d_rival < d_track:
            # far enough apart that the estimate is still the tracked person's alone
            self._anchor = self._estimate_before(frame_time_s)
        return None

    def _estimate_before(self, frame_time_s: float):
        """The estimate of ``identity_anchor_lag_s`` before the latest measurement
        (:meth:`TargetEstimator.past`) — None when that is more than twice the lag before
        ``frame_time_s``: the filter was rolled back since (a restart on someone else, a
        coast) or measured nothing for a while, and an estimate seconds old predicts a person
        who may have turned since somewhere else; a passer-by found there is no evidence
        (in `crossing` it sent the tracker straight back to the look-alike it had just been
        taken off)."""
        lag = self.config.verify.identity_anchor_lag_s
        past = self.estimator.past(lag)
        if past is None or frame_time_s - past[0] > 2.0 * lag:
            return None
        return past

    def _motion_break(self, frame_time_s: float, box):
        """The estimate from before a break in the tracked box's motion, while one is being
        looked into (None: no break). A break: the box's fix farther than
        ``identity_break_m`` from where the estimate of ``identity_anchor_lag_s`` before the
        latest measurement predicts the person (constant velocity). That estimate is kept
        for ``identity_break_hold_s``; a new break can start only after. Without a recent
        estimate (:meth:`_estimate_before`) there is no break."""
        vp = self.config.verify
        if self._break is not None:
            if frame_time_s - self._break[0] <= vp.identity_break_hold_s:
                return self._break[1]
            self._break, self._break_streak = None, 0
        if not vp.identity_break_m > 0.0:
            return None
        anchor = self._estimate_before(frame_time_s)
        fix = self._fix_of(box, frame_time_s) if anchor is not None else None
        if fix is None:
            return None
        pred = self.estimator.predicted_from(anchor, frame_time_s).pos_ne_m
        off = float(np.hypot(*(np.asarray(fix.pos_ne_m, dtype=np.float64) - pred)))
        if not off > vp.identity_break_m:
            return None
        log.debug("identity t=%.2f: the tracked fix left the motion of %.2f s by %.2f m",
                  frame_time_s, anchor[0], off)
        self._break, self._break_streak = (frame_time_s, anchor), 0
        return anchor

    def _break_search(self, frame: np.ndarray, frame_time_s: float, box, anchor):
        """After a break in the motion (:meth:`_motion_break`): look for a person of the
        target's colours where the estimate from before it predicts them, at the size a
        person has there, the tracked box excluded. When one is found within
        ``identity_match_m`` of that prediction, nearer to it than the tracked box's fix by
        ``identity_margin_m``, in ``identity_frames`` checks in a row that find someone (the
        search runs on one frame in ``search_interval_frames``), the tracker is on
        someone else (a look-alike who passed between the camera and the person, or a
        tracker that slid): the estimate goes back to the kept one and the other box is
        handed back. A person who really turned leaves nobody at the prediction — nothing
        happens.

        Returns
        -------
        ((x, y, w, h), Verdict) or None
        """
        from tracker.base import Box

        vp = self.config.verify
        pred = self.estimator.predicted_from(anchor, frame_time_s).pos_ne_m
        other = self._redetect(frame, frame_time_s, box, following=True, exclude=box,
                               around_ne=pred, within_m=vp.identity_match_m)
        if other is None:
            return None  # nobody found (or a frame the search skips): no news either way
        fix_t, fix_o = self._fix_of(box, frame_time_s), self._fix_of(Box(*other[0]), frame_time_s)
        if fix_t is None or fix_o is None:
            return None
        d_track = float(np.hypot(*(np.asarray(fix_t.pos_ne_m, dtype=np.float64) - pred)))
        d_other = float(np.hypot(*(np.asarray(fix_o.pos_ne_m, dtype=np.float64) - pred)))
        log.debug("identity t=%.2f: after a break, from the estimate of %.2f s the tracked %.2f m, "
                  "the other %.2f m", frame_time_s, anchor[0], d_track, d_other)
        if d_track - d_other > vp.identity_margin_m and d_other <= vp.identity_match_m:
            self._break_streak += 1
        else:
            self._break_streak = 0
        if self._break_streak < vp.identity_frames:
            return None
        self._break, self._break_streak = None, 0
        self._anchor, self._identity_streak = None, 0
        if self.estimator.initialised and self.estimator.t_s > anchor[0]:
            self.estimator.rollback(self.estimator.t_s - anchor[0] - 1e-9)
        return other[0], replace(other[1], note=(
            f"the tracked box broke from the motion before it; a person of the target's colours "
            f"is where that motion leads ({d_other:.1f} m vs {d_track:.1f} m): restarted there"))

    def _located(self, box, frame_time_s: float) -> TargetFix | None:
        """:meth:`_locate` for ``box`` at ``frame_time_s``'s pose (None: no complete pose, or
        a camera or box the geometry cannot place)."""
        snap = vehicle_snapshot(self.vehicle.telemetry, frame_time_s)
        if not snap.complete:
            return None
        try:
            return self._locate(box, self._camera_rotation(snap), snap)
        except GeometryError:
            return None

    def _fix_of(self, box, frame_time_s: float) -> TargetFix | None:
        """The fix of ``box`` at ``frame_time_s`` (None: no pose, or no valid whole-person fix)."""
        fix = self._located(box, frame_time_s)
        return fix if fix is not None and self._whole_person(fix) else None

    def _camera_rotation(self, snap: VehicleSnapshot) -> np.ndarray:
        """The camera-to-NED rotation at ``snap`` (its gimbal angles; an unknown gimbal yaw
        counts as 0). Raises :class:`GeometryError` for an impossible attitude or mount."""
        mount = mount_from_params(self.config.camera, snap.gimbal_pitch_rad,
                                  snap.gimbal_yaw_rad if math.isfinite(snap.gimbal_yaw_rad) else 0.0)
        return camera_to_ned(snap.attitude, mount)

    def _box_is_whole(self, box, frame_time_s: float) -> bool:
        """Whether the tracker's ``box`` in the frame of ``frame_time_s`` places a whole
        upright person (:meth:`_whole_person`); True when it cannot be judged (no complete
        pose, no camera rotation, a box the geometry cannot place)."""
        fix = self._located(box, frame_time_s)
        return fix is None or not fix.valid or self._whole_person(fix)

    def _whole_person(self, fix: TargetFix) -> bool:
        """Whether ``fix`` places a whole upright person: valid, and its ground and size ranges
        agree (:func:`ground_size_disagreement` within :func:`ground_size_gate`)."""
        gate = ground_size_gate(self.config.estimator.gate_chi2)
        return fix.valid and not ground_size_disagreement(fix) > gate

    def _redetect(self, frame: np.ndarray, frame_time_s: float, box, following: bool, exclude=None,
                  around_ne=None, within_m: float = math.nan):
        """Look for the person with :meth:`AppearanceVerifier.search`, sized and placed by the
        geometry.

        With a complete pose, a candidate is taken only where its box is a whole upright
        person (ground and size ranges agree, :func:`ground_size_disagreement`) and, with a
        valid prediction, where its fix passes the state machine's "near the prediction" test.
        A candidate whose feet are on the ground must also be as tall as a person of the
        learned height standing there (within ``search_size_tolerance``). The search box has
        the size a person of the learned height has at the predicted position (:func:`follow.geometry.person_box`: the range changes while the person is
        lost, their last box size would be wrong); searching (coast, hold, re-acquire, lost)
        it also tries ``search_scale_steps`` larger and smaller sizes, for a prediction that
        is off (the height test keeps a box on part of a person out). Following (the verifier
        doubts the tracker's box), only a window around the predicted box is searched, at the
        predicted size, and a candidate that overlaps ``box`` by half is no news (None).
        ``exclude`` (a box): candidates overlapping it by half are skipped, so that the best
        *other* candidate is found (:meth:`_identity_check`: a second person). ``around_ne``
        (a position, NE m): search there instead of at the estimate's prediction, and take
        only a candidate whose fix is within ``within_m`` of it (:meth:`_break_search`).

        Returns
        -------
        ((x, y, w, h), Verdict) or None
        """
        assert self.verifier is not None
        from follow.geometry import person_box

        cfg = self.config
        model = self.verifier.model
        snap = vehicle_snapshot(self.vehicle.telemetry, frame_time_s)
        est = self.estimator.predicted(frame_time_s) if self.estimator.initialised else None
        predicted = est is not None and est.valid
        centre = np.asarray(around_ne, dtype=np.float64) if around_ne is not None else (
            est.pos_ne_m if predicted else None)
        size = window = accept = r_ned_cam = None
        if snap.complete:
            try:
                r_ned_cam = self._camera_rotation(snap)
            except GeometryError:
                r_ned_cam = None
        if r_ned_cam is not None:
            if centre is not None and model.size_wh is not None and model.size_wh[1] > 0.0:
                expect = person_box(self.intrinsics, r_ned_cam, snap.pos_ned_m[:2], snap.height_agl_m,
                                    centre, self._person_height_m,
                                    model.size_wh[0] / model.size_wh[1], cfg.camera.feet_offset_m)
                if expect is not None and 4.0 <= expect[3] <= self.image_size[1]:
                    size = (expect[2], expect[3])
                    if following:
                        ex, ey, ew, eh = expect
                        window = (ex - 3.0 * ew, ey - 0.75 * eh, ex + 4.0 * ew, ey + 1.75 * eh)

            def accept(cand, r_ned_cam=r_ned_cam, snap=snap) -> bool:
                fix = self._person_fix(cand, r_ned_cam, snap)
                if fix is None:
                    return False
                if exclude is not None and _iou(cand, exclude) >= 0.5:
                    return False  # the tracker's own box: not a second person
                if around_ne is not None:
                    return bool(np.hypot(*(np.asarray(fix.pos_ne_m, dtype=np.float64) - centre))
                                <= within_m)
                if not predicted:
                    return True
                r = measurement_covariance(fix.cov_ne_m2, fix.range_m, 1.0, cfg.estimator)
                return self.estimator.is_consistent(fix.pos_ne_m, r, frame_time_s,
                                                    radius_m=cfg.state.reacquire_radius_m)
        if following and size is None:
            return None  # no prediction to look near: leave the tracker alone
        scales: tuple[float, ...] = (1.0,)
        if not following:
            vp = cfg.verify
            scales = (1.0, *(vp.search_scale_ratio ** (sign * k) for k in range(1, vp.search_scale_steps + 1)
                             for sign in (-1, 1)))
        found = self.verifier.search(frame, size_wh=size, window=window, accept=accept, scales=scales)
        if found is not None and following and _iou(found[0], box) >= 0.5:
            return None  # the tracker's own box: nothing better found
        return found

    def _person_fix(self, cand, r_ned_cam, snap: VehicleSnapshot) -> TargetFix | None:
        """The fix of the candidate box ``cand`` (x, y, w, h) if it is a whole upright person:
        ground and size ranges agree (:meth:`_whole_person`) and, where its feet are on the
        ground, it is as tall as a person of the learned height standing there (within
        ``search_size_tolerance``); None otherwise."""
        from follow.geometry import person_box
        from tracker.base import Box

        try:
            fix = self._locate(Box(*cand), r_ned_cam, snap)
        except GeometryError:
            return None
        if not self._whole_person(fix):
            return None
        if fix.ground.valid:
            cfg = self.config
            feet = person_box(self.intrinsics, r_ned_cam, snap.pos_ned_m[:2], snap.height_agl_m,
                              np.asarray(snap.pos_ned_m[:2]) + fix.ground.offset_ne_m,
                              self._person_height_m, 0.4, cfg.camera.feet_offset_m)
            tol = cfg.verify.search_size_tolerance
            if feet is None or not feet[3] / tol <= cand[3] <= feet[3] * tol:
                return None
        return fix

    def _refit(self, frame: np.ndarray, frame_time_s: float, box):
        """Following, soon after a restart on a re-detected box: the whole person, if the
        tracker holds only part of them.

        A box found half behind an occluder is the visible part (placed as a smaller person
        farther away, its ground and size ranges agree); the tracker keeps that size once
        the whole person shows, and the fix stays long. So a window around the tracker's box
        is searched at its size and ``search_scale_ratio^k`` times it (k ≤
        ``refit_scale_steps``). A candidate must keep the tracker box's top edge and middle
        (within 15 % of its height, 25 % of its width: it grows down over the legs, it does
        not jump to someone passing in front), what it adds below must score as the person
        (``match_score``: not the wall still hiding the legs), and it must be a whole upright
        person (:meth:`_person_fix`). The search's merit (inside minus the touching ring: the
        rest of the person in the ring of a partial box lowers it) with its size prior picks
        the size; only a box taller than the tracker's by ``√search_scale_ratio`` is news.

        Returns
        -------
        ((x, y, w, h), Verdict) or None
        """
        assert self.verifier is not None
        from tracker.base import Box

        vp = self.config.verify
        snap = vehicle_snapshot(self.vehicle.telemetry, frame_time_s)
        if not snap.complete:
            return None
        try:
            r_ned_cam = self._camera_rotation(snap)
        except GeometryError:
            return None
        bx, by, bw, bh = (float(v) for v in (box.x, box.y, box.w, box.h))
        grow = vp.search_scale_ratio ** vp.refit_scale_steps

        def accept(cand) -> bool:
            cx, cy, cw, ch = cand
            # the same head (top edge) and the same middle: the box grows down over the
            # legs, not onto someone else passing in front (a nearer person: another top)
            if not (abs(cy - by) <= 0.15 * bh and abs(cx + 0.5 * cw - (bx + 0.5 * bw)) <= 0.25 * bw):
                return False
            # what the larger box adds below the tracker's must be the person too (not the
            # wall that still hides their legs)
            below = cy + ch - (by + bh)
            if below >= 3.0:
                fg, _ = region_histograms(frame, Box(cx, by + bh, cw, below), vp, with_ring=False)
                if fg is None or not self.verifier.model.score(fg)[0] >= vp.match_score:
                    return False
            return self._person_fix(cand, r_ned_cam, snap) is not None

        margin_w = 0.5 * (grow - 1.0) * bw + 0.5 * bw
        window = (bx - margin_w, by - 0.5 * bh, bx + bw + margin_w, by + grow * bh + 0.5 * bh)
        scales = tuple(vp.search_scale_ratio ** k for k in range(vp.refit_scale_steps + 1))
        found = self.verifier.search(frame, size_wh=(bw, bh), window=window, accept=accept, scales=scales)
        if found is None or not found[0][3] > bh * math.sqrt(vp.search_scale_ratio):
            return None
        return found[0], replace(found[1], note=(
            f"the tracker's box {bw:.0f}x{bh:.0f} held part of the person: restarted on "
            f"{found[0][2]:.0f}x{found[0][3]:.0f}"))

    def _calibrate_person_height(self, fix: TargetFix) -> None:
        """Learn the person's apparent height from a fix the estimator accepted, where the
        ground intersection is at least as precise as the size range (larger eigenvalues of
        their covariances): the size range is proportional to the assumed height, so the height that makes
        it agree with the ground range is ``H · ρ_ground / ρ_size``. An exponential average
        over ``height_calibration_frames`` such frames, within ``height_calibration_max_frac``
        of the configured height (``GeometryParams``); restarted on each selection."""
        cam = self.config.camera
        n = cam.height_calibration_frames
        g, z = fix.ground, fix.size
        if n <= 0 or not (g.valid and z.valid) or not (z.range_m > 0.0):
            return
        var_g = float(np.max(np.linalg.eigvalsh(np.asarray(g.cov_ne_m2))))
        var_z = float(np.max(np.linalg.eigvalsh(np.asarray(z.cov_ne_m2))))
        if not var_g <= var_z:
            return
        observed = self._person_height_m * g.range_m / z.range_m
        h = self._person_height_m + (observed - self._person_height_m) / n
        lim = cam.height_calibration_max_frac * cam.person_height_m
        self._person_height_m = float(min(max(h, cam.person_height_m - lim, 0.3),
                                          cam.person_height_m + lim, 2.5))

    def _in_follow_mode(self, mode) -> bool:
        try:
            return mode == self.vehicle.follow_mode
        except Exception:  # noqa: BLE001 - the link raises NotConnectedError before a heartbeat
            return False

    @staticmethod
    def _airborne(tel, snap: VehicleSnapshot) -> bool:
        if not tel.armed:
            return False
        landed = tel.landed_state
        if landed is not None:
            return landed.name == "IN_AIR"
        return math.isfinite(snap.height_agl_m) and snap.height_agl_m > 0.5

    def _apply_link_actions(self, act: Actions) -> None:
        v = self.vehicle
        if act.release:
            v.release()
        if act.request_mode is not None:
            ask = {"loiter": "hold", "rtl": "rtl", "land": "land"}[act.request_mode]
            try:
                getattr(v, ask)()
            except Exception as exc:  # noqa: BLE001 - a refused or impossible request is logged, not fatal
                log.warning("could not request %s: %s", act.request_mode, exc)
        if act.request_follow_mode:
            v.request_follow_mode()

    def _announce(self, text: str, severity: int, now_s: float) -> None:
        """Tell the ground station (``Vehicle.send_statustext``) — the same text at most once
        per :data:`STATUSTEXT_REPEAT_S` (a target flickering between FOLLOW and COAST must not
        flood the operator's console). A vehicle without the method (a replay, a test double)
        and a link not connected yet are skipped."""
        send = getattr(self.vehicle, "send_statustext", None)
        if send is None:
            return
        last = self._last_texts.get(text)
        if last is not None and now_s - last < STATUSTEXT_REPEAT_S:
            return
        self._last_texts[text] = now_s
        try:
            send(text, int(severity))
        except Exception as exc:  # noqa: BLE001 - telling the operator must never stop the loop
            log.warning("status text not sent (%s): %s", exc, text)

    def _send(self, cmd: FollowCommand, now_s: float) -> None:
        from link.vehicle import VelocityNed

        self.vehicle.command_velocity(VelocityNed(cmd.vn_mps, cmd.ve_mps, cmd.vd_mps),
                                      cmd.yaw_rate_rads, now_s)
        if math.isfinite(cmd.gimbal_pitch_rad):
            self.vehicle.command_gimbal(cmd.gimbal_pitch_rad, cmd.gimbal_yaw_rad, now_s)

    def _report_tracking(self, result) -> None:
        cam = getattr(self.vehicle, "camera", None)
        if cam is None:
            return
        from link.camera import TrackingMode, TrackingStatus, TrackingStatusFlag

        status = tracking_status(self.machine.mode)
        flag = {"idle": TrackingStatusFlag.IDLE, "active": TrackingStatusFlag.ACTIVE,
                "coasting": TrackingStatusFlag.COASTING, "error": TrackingStatusFlag.ERROR}[status]
        if result is None or flag is TrackingStatusFlag.IDLE:
            cam.set_status(TrackingStatus(flags=flag))
            return
        w, h = self.image_size
        b = result.box
        cam.set_status(TrackingStatus(
            flags=flag, mode=TrackingMode.RECTANGLE,
            rec_top_x=min(max((b.x + 0.5) / w, 0.0), 1.0), rec_top_y=min(max((b.y + 0.5) / h, 0.0), 1.0),
            rec_bottom_x=min(max((b.x + b.w + 0.5) / w, 0.0), 1.0),
            rec_bottom_y=min(max((b.y + b.h + 0.5) / h, 0.0), 1.0)))


def _box_key(box) -> tuple[float, ...]:
    """``box`` (a Box or x, y, w, h) as a tuple of floats, a dictionary key."""
    try:
        return (float(box.x), float(box.y), float(box.w), float(box.h))
    except AttributeError:
        return tuple(float(c) for c in box)


def _iou(a, b) -> float:
    """Intersection over union of two boxes, ``(x, y, w, h)`` tuples or Box-likes."""
    ax, ay, aw, ah = (a.x, a.y, a.w, a.h) if hasattr(a, "w") else a
    bx, by, bw, bh = (b.x, b.y, b.w, b.h) if hasattr(b, "w") else b
    ix = max(0.0, min(ax + aw, bx + bw) - max(ax, bx))
    iy = max(0.0, min(ay + ah, by + bh) - max(ay, by))
    inter = ix * iy
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0.0 else 0.0
