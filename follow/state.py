"""The follow state machine: an explicit enum and a pure transition function.

``transition(state, inputs, params) -> (state, actions)`` decides, once per tick, what the
application does; it reads nothing but its arguments and changes nothing, so every path can be
tested exhaustively and replayed from a log.

::

    IDLE ──select──► CONFIRM ──N healthy frames, airborne, link ok──► ENGAGE
    ENGAGE: stream hover set points, after engage_stream_s (default 0: the link pre-streams)
            request OFFBOARD/GUIDED once; mode confirmed ──► FOLLOW;
            not confirmed within engage_timeout_s ──► IDLE
    FOLLOW ──unsure / not seen / inconsistent──► COAST (follow the prediction, slow down)
    COAST ──good frame──► FOLLOW;  coast_timeout_s (coast_steady_timeout_s after a steadily
          moving target) or estimate invalid ──► HOLD (hover)
    HOLD ──good frame near the prediction──► REACQUIRE ──reacquire_frames──► FOLLOW
    HOLD: hover, camera on the prediction; when the estimate runs out (at the latest
          search_delay_s after the hold began — search_delay_unsteady_s after the coast of a
          target that was not moving steadily) a yaw-only search sweep starts (Output.SEARCH,
          position and height held) and runs its configured length once (search_duration_s)
    HOLD / REACQUIRE ──hold_timeout_s since the hold began, and no search sweep unfinished──►
          LOST (the lost action)
    LOST, action 'hold': keep hovering, re-acquisition still possible
    LOST, action 'loiter' | 'rtl' | 'land': that mode is requested, control released
    any commanding state ──the vehicle left our mode, landed or disarmed──► PILOT_OVERRIDE
    any commanding state ──telemetry older than link_timeout_s──► LINK_LOST
    CONFIRM / ENGAGE ──a mode change nobody here asked for (pilot, GCS, failsafe)──► PILOT_OVERRIDE
    any commanding state ──the link released control itself──► PILOT_OVERRIDE / LINK_LOST
            (ENGAGE, the link's follow-mode request failed ──► IDLE)
    PILOT_OVERRIDE / LINK_LOST / LOST (handed over): nothing is commanded until the user
            selects a target or engages again — never on the machine's own initiative
    any state ──stop (user or ground station STOP_TRACKING)──► IDLE

Safe defaults: an unknown confidence is "not tracked"; unknown telemetry age is "link lost";
no processed frame for ``frame_timeout_s`` is "not tracked" (video stall); the follow mode is
requested only on entering or in ENGAGE, and only once per engagement, and never after the
pilot (or anyone else) changed the vehicle's mode since the target was selected.

The link's side of the inputs (``external_mode_changes``, ``link_release_reason``) comes from
:func:`link_inputs`; they must describe the link *after* the previous tick's actions were
applied (call ``transition``, apply its actions to the vehicle, poll, repeat).

Call it on every tick of the application (per processed frame, and on a timer when frames
stall, so that a dead camera still leads to COAST and HOLD); ``new_frame`` tells the two apart.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from follow.config import StateParams
from link.vehicle import ReleaseReason, StatusSeverity, VehicleProtocol

__all__ = [
    "Mode",
    "UserCommand",
    "Output",
    "Inputs",
    "MachineState",
    "Actions",
    "transition",
    "link_inputs",
    "is_commanding",
    "tracking_status",
    "search_duration_s",
    "hold_end_bound_s",
]


class Mode(enum.Enum):
    """States of the follow state machine."""

    IDLE = "idle"
    CONFIRM = "confirm"
    ENGAGE = "engage"
    FOLLOW = "follow"
    COAST = "coast"
    HOLD = "hold"
    REACQUIRE = "reacquire"
    LOST = "lost"
    PILOT_OVERRIDE = "pilot_override"
    LINK_LOST = "link_lost"


class UserCommand(enum.Enum):
    """An explicit request from the user or the ground station this tick."""

    NONE = "none"
    SELECT = "select"  # a new target: box on the command line, GCS rectangle/point, automatic
    ENGAGE = "engage"  # resume following the target still tracked (after override / link loss / lost)
    STOP = "stop"  # stop tracking and following (GCS CAMERA_STOP_TRACKING or the user)


class Output(enum.Enum):
    """What the application sends to the vehicle this tick."""

    NONE = "none"  # nothing: not our vehicle to command
    HOVER = "hover"  # zero velocity and yaw rate (streamed: it is also the proof of life)
    FOLLOW = "follow"  # the follow laws on the measured target
    COAST = "coast"  # the follow laws on the prediction, slowing down
    SEARCH = "search"  # hover (position and height held) and sweep the camera by yawing


@dataclass(frozen=True)
class Inputs:
    """What the machine knows at one tick.

    Attributes
    ----------
    now_s : float
        The tick's time (s, injected clock).
    command : UserCommand
    track_confidence : float
        The tracker's confidence for the latest processed frame (0..1); NaN when there is no
        result (no target, tracker stopped).
    near_prediction : bool
        That measurement agrees with the estimator's prediction (gate or re-acquisition radius).
    new_frame : bool
        A frame was processed since the previous tick (only new frames count toward CONFIRM
        and REACQUIRE; ticks between frames keep the counts).
    frame_age_s : float
        Time since the latest processed frame (s); beyond ``frame_timeout_s`` the target
        counts as lost (video stall). NaN: no frame yet.
    telemetry_age_s : float
        Age of the newest vehicle telemetry (s); NaN or inf when none.
    follow_mode_active : bool
        The vehicle reports our mode (PX4 OFFBOARD / ArduPilot GUIDED).
    airborne : bool
        Armed and in the air.
    estimate_valid : bool
        The estimator can still predict the target (within its horizon).
    external_mode_changes : int
        How many mode changes the vehicle made that the application did not ask for (the
        pilot's switch, a ground station, a failsafe) — ``Vehicle.mode_changes_by_others``, a
        count that only grows. One more than when the target was selected cancels CONFIRM and
        ENGAGE (PILOT_OVERRIDE): the follow mode is not requested over the pilot's choice.
        -1: not known (no check; only for callers without a link).
    target_steady : bool
        The target moved steadily before the loss, or walked steadily since a turn just before
        it, and was not slowing hard (``follow.control.coast_steadiness``): the coast may last
        ``coast_steady_timeout_s`` instead of ``coast_timeout_s``. Read when COAST is entered.
    link_release_reason : str
        Why the link stopped commanding by itself: ``"pilot_override"``, ``"disarmed"``,
        ``"link_lost"``, ``"engage_failed"`` (``Vehicle.release_reason.value``), or ``""``
        while it commands or when the application released it. Acted on at once in ENGAGE
        (after the follow-mode request) and in every state that owns the vehicle.
    """

    now_s: float
    command: UserCommand = UserCommand.NONE
    track_confidence: float = math.nan
    near_prediction: bool = True
    telemetry_age_s: float = math.nan
    follow_mode_active: bool = False
    airborne: bool = False
    estimate_valid: bool = True
    new_frame: bool = True
    frame_age_s: float = 0.0
    external_mode_changes: int = -1
    link_release_reason: str = ""
    target_steady: bool = False


def link_inputs(vehicle: VehicleProtocol) -> dict[str, object]:
    """The link's part of :class:`Inputs` from a :class:`link.vehicle.VehicleProtocol`:
    ``Inputs(..., **link_inputs(vehicle))``."""
    reason = vehicle.release_reason
    released = not vehicle.commanding and reason not in (ReleaseReason.NONE, ReleaseReason.APP)
    return {
        "external_mode_changes": int(vehicle.mode_changes_by_others),
        "link_release_reason": reason.value if released else "",
    }


@dataclass(frozen=True)
class MachineState:
    """The machine's memory between ticks (all times in s of the injected clock)."""

    mode: Mode = Mode.IDLE
    since_s: float = 0.0  # when ``mode`` was entered
    healthy_frames: int = 0  # good frames in a row (CONFIRM, REACQUIRE)
    needed_frames: int = 0  # how many of them are needed to leave CONFIRM / REACQUIRE
    stream_since_s: float = math.nan  # ENGAGE: set points streamed since
    requested_s: float = math.nan  # ENGAGE: follow mode requested at (NaN: not yet)
    hold_since_s: float = math.nan  # when the current hold began (HOLD, REACQUIRE, LOST)
    mode_changes_at_select: int = -1  # Inputs.external_mode_changes when CONFIRM began
    coast_timeout_s: float = math.nan  # COAST: this coast's timeout (NaN: params.coast_timeout_s)
    search_since_s: float = math.nan  # when the search sweep of the current hold began
    coast_steady: bool = False  # COAST: the target moved steadily before the loss
    search_delay_s: float = math.nan  # HOLD / REACQUIRE: this hold's sweep delay (NaN: params')


@dataclass(frozen=True)
class Actions:
    """What the application must do this tick (a transition's side effects, as data)."""

    output: Output = Output.NONE
    request_follow_mode: bool = False  # Vehicle.request_follow_mode()
    release: bool = False  # Vehicle.release(): stop commanding
    request_mode: str | None = None  # "loiter" | "rtl" | "land": ask the autopilot for it
    statustext: str | None = None  # tell the ground station (STATUSTEXT)
    severity: int = StatusSeverity.INFO  # of that text (MAV_SEVERITY)
    start_tracker: bool = False  # (re)initialise the tracker on the selected box
    stop_tracker: bool = False
    reset_estimator: bool = False
    reset_controller: bool = False
    reason: str = ""  # why this tick did what it did (for the status log)


_ENGAGED = {Mode.FOLLOW, Mode.COAST, Mode.HOLD, Mode.REACQUIRE}


def _owns_vehicle(state: MachineState, params: StateParams) -> bool:
    """In our mode and commanding (ENGAGE excluded: the mode is not confirmed yet)."""
    return state.mode in _ENGAGED or (state.mode is Mode.LOST and params.lost_action == "hold")


def is_commanding(mode: Mode, params: StateParams) -> bool:
    """Whether set points are streamed in ``mode``."""
    return mode in _ENGAGED or mode is Mode.ENGAGE or (mode is Mode.LOST and params.lost_action == "hold")


def search_duration_s(params: StateParams) -> float:
    """Length of the search sweep (s): ``search_sweep_deg`` toward the side where the target
    went, back across to as far on the other side, then on round the rest of the full turn and
    back to the reference — (360° + 2·sweep) at ``search_yaw_rate``
    (``follow.control.search_yaw_offset``); 0 when the search is off."""
    if not params.search or params.search_yaw_rate_rads <= 0.0:
        return 0.0
    return (2.0 * math.pi + 2.0 * params.search_sweep_rad) / params.search_yaw_rate_rads


def hold_end_bound_s(params: StateParams) -> float:
    """The longest a hold lasts before the lost action (s from the start of the hold): the hold
    timeout, or the end of a search sweep that starts at the latest ``search_delay_s`` (or
    ``search_delay_unsteady_s``) into the hold, whichever is later."""
    sweep = search_duration_s(params)
    delay = max(params.search_delay_s, params.search_delay_unsteady_s)
    return max(params.hold_timeout_s, delay + sweep) if sweep > 0.0 else params.hold_timeout_s


def tracking_status(mode: Mode) -> str:
    """CAMERA_TRACKING_IMAGE_STATUS meaning of a mode: "idle", "active", "coasting" or "error"."""
    if mode is Mode.IDLE:
        return "idle"
    if mode is Mode.COAST:
        return "coasting"
    if mode in (Mode.HOLD, Mode.LOST):
        return "error"
    return "active"


def _enter(state: MachineState, mode: Mode, now: float, **changes) -> MachineState:
    return replace(state, mode=mode, since_s=now, **changes)


def _fresh(mode: Mode, now: float, **fields) -> MachineState:
    return MachineState(mode=mode, since_s=now, **fields)


def transition(state: MachineState, inp: Inputs, params: StateParams) -> tuple[MachineState, Actions]:
    """One tick of the follow state machine (pure)."""
    now = inp.now_s
    mode = state.mode
    conf = inp.track_confidence
    fresh = math.isfinite(inp.frame_age_s) and inp.frame_age_s <= params.frame_timeout_s
    healthy = fresh and math.isfinite(conf) and conf >= params.confidence_threshold
    good = healthy and inp.near_prediction
    age = inp.telemetry_age_s
    link_ok = math.isfinite(age) and age <= params.link_timeout_s
    owns = _owns_vehicle(state, params)
    # ENGAGE counts as owning once the vehicle is in our mode (a stop must not leave it
    # in OFFBOARD without set points).
    in_control = owns or (mode is Mode.ENGAGE and inp.follow_mode_active)
    handed_over = mode is Mode.LOST and params.lost_action != "hold"

    # 1. explicit user / ground-station commands come first
    if inp.command is UserCommand.STOP:
        if in_control or mode is Mode.ENGAGE:
            want = "loiter" if params.stop_action == "loiter" and in_control else None
            return _fresh(Mode.IDLE, now), Actions(
                release=True, request_mode=want, stop_tracker=True,
                statustext="follow: stopped by request", reason="stop requested while following")
        return _fresh(Mode.IDLE, now), Actions(stop_tracker=True, reason="stop requested")

    if inp.command is UserCommand.SELECT:
        if owns and inp.follow_mode_active and link_ok and inp.airborne:
            # A new target while flying in our mode: hover while confirming it.
            return _fresh(Mode.REACQUIRE, now, needed_frames=params.confirm_frames, hold_since_s=now), Actions(
                output=Output.HOVER, start_tracker=True, reset_estimator=True, reset_controller=True,
                reason="new target selected while engaged: hover and confirm")
        release = in_control or mode is Mode.ENGAGE
        return _fresh(Mode.CONFIRM, now, needed_frames=params.confirm_frames,
                      mode_changes_at_select=inp.external_mode_changes), Actions(
            release=release, start_tracker=True, reset_estimator=True, reset_controller=True,
            reason="target selected")

    if inp.command is UserCommand.ENGAGE and (
        mode in (Mode.PILOT_OVERRIDE, Mode.LINK_LOST) or handed_over
    ):
        return _fresh(Mode.CONFIRM, now, needed_frames=params.confirm_frames,
                      mode_changes_at_select=inp.external_mode_changes), Actions(
            reset_estimator=True, reset_controller=True, reason="engage requested by the user")

    # 2. the pilot (or anyone else) changing the mode before we own the vehicle: never
    #    request the follow mode over that choice
    if mode in (Mode.CONFIRM, Mode.ENGAGE):
        seen, base = inp.external_mode_changes, state.mode_changes_at_select
        if base < 0 <= seen:  # the count became known after the selection: start from it
            state = replace(state, mode_changes_at_select=seen)
        elif 0 <= base < seen:
            return _fresh(Mode.PILOT_OVERRIDE, now), Actions(
                release=mode is Mode.ENGAGE,
                statustext="follow: mode changed by pilot or GCS, not engaging", severity=StatusSeverity.WARNING,
                reason=f"vehicle mode changed by someone else during {mode.value}: engagement cancelled")

    # 3. the link released control by itself (its reason is fresh once it was asked to command)
    link_reason = inp.link_release_reason
    asked = mode is Mode.ENGAGE and math.isfinite(state.requested_s) and now > state.requested_s
    if link_reason and (owns or asked):
        if link_reason == "link_lost":
            return _fresh(Mode.LINK_LOST, now), Actions(
                release=True, statustext="follow: link lost, stopped commanding", severity=StatusSeverity.WARNING,
                reason="the link declared the vehicle lost")
        if link_reason == "engage_failed" and mode is Mode.ENGAGE:
            return _fresh(Mode.IDLE, now), Actions(
                release=True, stop_tracker=True,
                statustext="follow: autopilot did not enter OFFBOARD/GUIDED, not following",
                severity=StatusSeverity.ERROR,
                reason="the link's follow-mode request failed")
        return _fresh(Mode.PILOT_OVERRIDE, now), Actions(
            release=True, statustext="follow: control taken over, released", severity=StatusSeverity.WARNING,
            reason=f"the link released control ({link_reason})")

    # 4. losing the link or the vehicle stops all commanding at once
    if in_control or mode is Mode.ENGAGE:
        if not link_ok:
            return _fresh(Mode.LINK_LOST, now), Actions(
                release=True, statustext="follow: telemetry lost, stopped commanding", severity=StatusSeverity.WARNING,
                reason=f"telemetry age {age:.2f} s > {params.link_timeout_s:g} s")
        if not inp.airborne:
            return _fresh(Mode.PILOT_OVERRIDE, now), Actions(
                release=True, statustext="follow: vehicle landed or disarmed, stopped", severity=StatusSeverity.WARNING,
                reason="vehicle not airborne")
    if owns and not inp.follow_mode_active:
        return _fresh(Mode.PILOT_OVERRIDE, now), Actions(
            release=True, statustext="follow: mode changed by pilot or GCS, released control",
            severity=StatusSeverity.WARNING,
            reason="vehicle left the follow mode")

    # 5. the states
    if mode is Mode.IDLE:
        return state, Actions(reason="idle")

    if mode is Mode.CONFIRM:
        if not inp.new_frame and fresh:
            n = state.healthy_frames  # between frames: nothing new to count
        else:
            n = state.healthy_frames + 1 if healthy else 0
        needed = state.needed_frames or params.confirm_frames
        if n >= needed:
            if not inp.airborne:
                return replace(state, healthy_frames=n), Actions(reason="confirmed; waiting for the vehicle to be airborne")
            if not link_ok:
                return replace(state, healthy_frames=n), Actions(reason="confirmed; waiting for telemetry")
            if params.engage_stream_s <= 0.0:
                # The link streams first itself (Vehicle.request_follow_mode): ask at once.
                return _fresh(Mode.ENGAGE, now, stream_since_s=now, requested_s=now,
                              mode_changes_at_select=state.mode_changes_at_select), Actions(
                    output=Output.HOVER, request_follow_mode=True, reset_controller=True,
                    reason=f"tracker healthy for {n} frames: requesting the follow mode")
            return _fresh(Mode.ENGAGE, now, stream_since_s=now,
                          mode_changes_at_select=state.mode_changes_at_select), Actions(
                output=Output.HOVER, reset_controller=True, reason=f"tracker healthy for {n} frames: engaging")
        return replace(state, healthy_frames=n), Actions(reason=f"confirming ({n}/{needed})")

    if mode is Mode.ENGAGE:
        if inp.follow_mode_active:
            return _fresh(Mode.FOLLOW, now), Actions(
                output=Output.FOLLOW if good else Output.HOVER, reset_controller=True,
                statustext="follow: following target", reason="follow mode confirmed")
        if math.isnan(state.requested_s):
            if now - state.stream_since_s >= params.engage_stream_s:
                return replace(state, requested_s=now), Actions(
                    output=Output.HOVER, request_follow_mode=True,
                    reason="set points streamed: requesting the follow mode")
            return state, Actions(output=Output.HOVER, reason="streaming before the mode request")
        if now - state.requested_s >= params.engage_timeout_s:
            return _fresh(Mode.IDLE, now), Actions(
                release=True, stop_tracker=True,
                statustext="follow: autopilot did not enter OFFBOARD/GUIDED, not following",
                severity=StatusSeverity.ERROR,
                reason="engage timed out")
        return state, Actions(output=Output.HOVER, reason="waiting for the follow mode")

    if mode is Mode.FOLLOW:
        if good:
            return state, Actions(output=Output.FOLLOW, reason="following")
        why = ("not near the prediction" if healthy else
               f"no frame for {inp.frame_age_s:.2f} s" if not fresh else "tracker unsure or no result")
        timeout = params.coast_steady_timeout_s if inp.target_steady else params.coast_timeout_s
        return _fresh(Mode.COAST, now, coast_timeout_s=timeout, coast_steady=inp.target_steady), Actions(
            output=Output.COAST, statustext="follow: target unsure, coasting",
            severity=StatusSeverity.NOTICE,
            reason=f"coasting: {why} (up to {timeout:g} s{', steady target' if inp.target_steady else ''})")

    if mode is Mode.COAST:
        if good:
            return _fresh(Mode.FOLLOW, now), Actions(output=Output.FOLLOW, reason="target back")
        timeout = state.coast_timeout_s if math.isfinite(state.coast_timeout_s) else params.coast_timeout_s
        if now - state.since_s >= timeout or not inp.estimate_valid:
            delay = params.search_delay_s if state.coast_steady else params.search_delay_unsteady_s
            return _fresh(Mode.HOLD, now, hold_since_s=now, search_delay_s=delay), Actions(
                output=Output.HOVER, reset_controller=True, statustext="follow: target lost, holding",
                severity=StatusSeverity.WARNING,
                reason="coast timed out" if inp.estimate_valid else "estimate invalid")
        return state, Actions(output=Output.COAST, reason="coasting")

    if mode in (Mode.HOLD, Mode.REACQUIRE) or (mode is Mode.LOST and not handed_over):
        hold_since = state.hold_since_s if math.isfinite(state.hold_since_s) else state.since_s
        search_since = state.search_since_s
        delay = state.search_delay_s if math.isfinite(state.search_delay_s) else params.search_delay_s
        sweep_s = search_duration_s(params)
        started = (mode is Mode.HOLD and sweep_s > 0.0 and not math.isfinite(search_since)
                   and (now - hold_since >= delay or not inp.estimate_valid))
        if started:
            # The prediction no longer tells where to look (or the hold has waited long
            # enough): sweep. While the prediction is valid the camera stays on it — a person
            # walking on behind a wall reappears there — for search_delay_s, or for
            # search_delay_unsteady_s after a coast of a target that was not moving steadily
            # (a prediction that says little). The sweep is anchored to the hold (at the
            # latest the delay into it), so a late tick cannot extend it.
            search_since = min(now, hold_since + delay)
            state = replace(state, search_since_s=search_since)
        searching = math.isfinite(search_since) and now - search_since < sweep_s
        if mode is not Mode.LOST and now - hold_since >= params.hold_timeout_s and not searching:
            return _lost(now, hold_since, params)
        hover = Output.SEARCH if searching and mode is not Mode.REACQUIRE else Output.HOVER
        if mode is Mode.REACQUIRE:
            if not inp.new_frame and fresh:
                return state, Actions(output=Output.HOVER, reason="re-acquiring (between frames)")
            if not good:
                return _fresh(Mode.HOLD, now, hold_since_s=hold_since, search_since_s=search_since,
                              search_delay_s=state.search_delay_s), Actions(
                    output=Output.SEARCH if searching else Output.HOVER,
                    reason="re-acquisition failed: " + ("searching" if searching else "holding"))
            n = state.healthy_frames + 1
            if n >= (state.needed_frames or params.reacquire_frames):
                return _fresh(Mode.FOLLOW, now), Actions(
                    output=Output.FOLLOW, reset_estimator=True, reset_controller=True,
                    statustext="follow: target re-acquired", reason=f"re-acquired after {n} frames")
            return replace(state, healthy_frames=n), Actions(output=Output.HOVER, reason="re-acquiring")
        if good and inp.new_frame:
            if params.reacquire_frames <= 1:
                return _fresh(Mode.FOLLOW, now), Actions(
                    output=Output.FOLLOW, reset_estimator=True, reset_controller=True,
                    statustext="follow: target re-acquired", reason="re-acquired")
            # From LOST (action 'hold') the hold timeout has already run out: a failed
            # re-acquisition starts a new hold window rather than re-entering LOST at once
            # (with the search sweep, if one is unfinished, going on where it was).
            since = now if mode is Mode.LOST else hold_since
            return _fresh(Mode.REACQUIRE, now, healthy_frames=1, needed_frames=params.reacquire_frames,
                          hold_since_s=since, search_since_s=search_since,
                          search_delay_s=state.search_delay_s), Actions(
                output=Output.HOVER, reason="target seen near the prediction")
        if mode is Mode.HOLD:
            if started and searching:
                return state, Actions(output=hover, statustext="follow: target lost, searching",
                                      severity=StatusSeverity.NOTICE,
                                      reason="holding: search sweep started" if inp.estimate_valid
                                      else "holding: estimate invalid, search sweep started")
            why = ("holding: searching (yaw sweep)" if searching else
                   "holding: search sweep done" if math.isfinite(search_since) else "holding")
            return state, Actions(output=hover, reason=why)
        return state, Actions(output=Output.HOVER, reason="lost: holding")

    # LOST after a hand-over, PILOT_OVERRIDE, LINK_LOST: wait for the user; command nothing.
    return state, Actions(reason=f"{mode.value}: waiting for the user")


def _lost(now: float, hold_since: float, params: StateParams) -> tuple[MachineState, Actions]:
    action = params.lost_action
    state = _fresh(Mode.LOST, now, hold_since_s=hold_since)  # (a finished search is not resumed)
    if action == "hold":
        return state, Actions(output=Output.HOVER, statustext="follow: target lost, holding position",
                              severity=StatusSeverity.WARNING,
                              reason="hold timed out: holding")
    return state, Actions(release=True, request_mode=action, stop_tracker=False,
                          statustext=f"follow: target lost, switching to {action.upper()}", severity=StatusSeverity.WARNING,
                          reason=f"hold timed out: {action}")
