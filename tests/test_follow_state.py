"""follow.state: every (state, event) pair has a defined outcome; safety invariants hold."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.config import StateParams
from follow.state import (
    Actions,
    Inputs,
    MachineState,
    Mode,
    Output,
    UserCommand,
    hold_end_bound_s,
    is_commanding,
    search_duration_s,
    tracking_status,
    transition,
)
from link.vehicle import StatusSeverity

P = StateParams()  # confirm 10, reacquire 3, stream 0 s, engage timeout 5 s, coast 2 s (steady 5 s),
#                    hold 10 s, search sweep when the estimate runs out, at the latest 8 s
#                    into the hold, for 15 s
P_RTL = replace(P, lost_action="rtl")
NOW = 100.0

# Representative states (at NOW) -------------------------------------------------------------
STATES = {
    "IDLE": (MachineState(Mode.IDLE, 90.0), P),
    "CONFIRM": (MachineState(Mode.CONFIRM, 99.0, healthy_frames=P.confirm_frames - 1,
                             needed_frames=P.confirm_frames), P),
    "ENGAGE": (MachineState(Mode.ENGAGE, 97.5, stream_since_s=97.5, requested_s=99.0), P),
    "FOLLOW": (MachineState(Mode.FOLLOW, 50.0), P),
    "COAST": (MachineState(Mode.COAST, 99.5), P),
    "HOLD": (MachineState(Mode.HOLD, 95.0, hold_since_s=95.0), P),
    "HOLD_SEARCH": (MachineState(Mode.HOLD, 88.0, hold_since_s=88.0, search_since_s=90.0), P),
    "HOLD_SEARCHED": (MachineState(Mode.HOLD, 70.0, hold_since_s=70.0, search_since_s=72.0),
                      replace(P, hold_timeout_s=40.0)),
    "REACQUIRE": (MachineState(Mode.REACQUIRE, 99.9, healthy_frames=P.reacquire_frames - 1,
                               needed_frames=P.reacquire_frames, hold_since_s=95.0), P),
    "LOST_HOLD": (MachineState(Mode.LOST, 90.0, hold_since_s=80.0), P),
    "LOST_RTL": (MachineState(Mode.LOST, 90.0, hold_since_s=80.0), P_RTL),
    "PILOT_OVERRIDE": (MachineState(Mode.PILOT_OVERRIDE, 90.0), P),
    "LINK_LOST": (MachineState(Mode.LINK_LOST, 90.0), P),
}
# states in which the vehicle normally reports our mode
IN_OUR_MODE = {"FOLLOW", "COAST", "HOLD", "HOLD_SEARCH", "HOLD_SEARCHED", "REACQUIRE", "LOST_HOLD"}


def event_inputs(state_name: str, event: str) -> Inputs:
    base = Inputs(NOW, UserCommand.NONE, 0.9, True, 0.05, state_name in IN_OUR_MODE, True, True)
    return {
        "good": base,
        "unsure": replace(base, track_confidence=0.1),
        "no_result": replace(base, track_confidence=math.nan),
        "far": replace(base, near_prediction=False),
        "select": replace(base, command=UserCommand.SELECT),
        "engage": replace(base, command=UserCommand.ENGAGE),
        "stop": replace(base, command=UserCommand.STOP),
        "link_lost": replace(base, telemetry_age_s=5.0),
        "mode_lost": replace(base, follow_mode_active=False),
        "mode_active": replace(base, follow_mode_active=True),
        "landed": replace(base, airborne=False),
        "timeout": replace(base, now_s=NOW + 1000.0, track_confidence=0.1),
        "stalled": replace(base, new_frame=False, frame_age_s=2.0),
    }[event]


EVENTS = ["good", "unsure", "no_result", "far", "select", "engage", "stop", "link_lost",
          "mode_lost", "mode_active", "landed", "timeout", "stalled"]

# Expected next mode for every (state, event) ------------------------------------------------
# (every event but "unsure", "no_result", "far" and "timeout" comes with a good frame, so an
# "engage" where there is nothing to re-engage is a no-op and the good frame decides)
C, E, F, CO, H, R, L, I, PO, LL = ("CONFIRM", "ENGAGE", "FOLLOW", "COAST", "HOLD", "REACQUIRE",
                                   "LOST", "IDLE", "PILOT_OVERRIDE", "LINK_LOST")
TABLE = {
    #                 good unsure none far select engage stop link_lost mode_lost mode_active landed timeout stalled
    "IDLE":           [I,   I,     I,   I,  C,     I,     I,   I,        I,        I,          I,     I,      I],
    "CONFIRM":        [E,   C,     C,   E,  C,     E,     I,   C,        E,        E,          C,     C,      C],
    "ENGAGE":         [E,   E,     E,   E,  C,     E,     I,   LL,       E,        F,          PO,    I,      E],
    "FOLLOW":         [F,   CO,    CO,  CO, R,     F,     I,   LL,       PO,       F,          PO,    CO,     CO],
    "COAST":          [F,   CO,    CO,  CO, R,     F,     I,   LL,       PO,       F,          PO,    H,      CO],
    "HOLD":           [R,   H,     H,   H,  R,     R,     I,   LL,       PO,       R,          PO,    L,      H],
    "HOLD_SEARCH":    [R,   H,     H,   H,  R,     R,     I,   LL,       PO,       R,          PO,    L,      H],
    "HOLD_SEARCHED":  [R,   H,     H,   H,  R,     R,     I,   LL,       PO,       R,          PO,    L,      H],
    "REACQUIRE":      [F,   H,     H,   H,  R,     F,     I,   LL,       PO,       F,          PO,    L,      H],
    "LOST_HOLD":      [R,   L,     L,   L,  R,     R,     I,   LL,       PO,       R,          PO,    L,      L],
    "LOST_RTL":       [L,   L,     L,   L,  C,     C,     I,   L,        L,        L,          L,     L,      L],
    "PILOT_OVERRIDE": [PO,  PO,    PO,  PO, C,     C,     I,   PO,       PO,       PO,         PO,    PO,     PO],
    "LINK_LOST":      [LL,  LL,    LL,  LL, C,     C,     I,   LL,       LL,       LL,         LL,    LL,     LL],
}
CASES = [(s, e, TABLE[s][i]) for s in TABLE for i, e in enumerate(EVENTS)]


def test_the_table_covers_every_state_and_event():
    assert {m.name for m in Mode} <= {n.split("_HOLD")[0].split("_RTL")[0] for n in TABLE} | {"LOST"}
    assert all(len(row) == len(EVENTS) for row in TABLE.values())
    assert len(CASES) == len(STATES) * len(EVENTS)


@pytest.mark.parametrize("state_name, event, expected", CASES)
def test_every_state_event_pair_has_the_defined_outcome(state_name, event, expected):
    state, params = STATES[state_name]
    new, actions = transition(state, event_inputs(state_name, event), params)
    assert new.mode.name == expected, actions.reason
    assert isinstance(actions, Actions) and actions.reason
    # output agrees with the new state (transition ticks included)
    if not is_commanding(new.mode, params):
        assert actions.output is Output.NONE
    if actions.release:
        assert actions.output is Output.NONE
    if actions.request_follow_mode:
        assert new.mode is Mode.ENGAGE and state.mode in (Mode.CONFIRM, Mode.ENGAGE)
    if new.mode is Mode.FOLLOW and state.mode is not Mode.ENGAGE:
        assert actions.output is Output.FOLLOW


def test_ticks_between_frames_neither_count_nor_break_confirmation():
    s = MachineState(Mode.CONFIRM, 0.0, healthy_frames=4, needed_frames=10)
    s, _ = transition(s, Inputs(1.0, track_confidence=0.9, new_frame=False, frame_age_s=0.02), P)
    assert s.healthy_frames == 4
    s, _ = transition(s, Inputs(1.0, track_confidence=0.9, new_frame=True, frame_age_s=0.0), P)
    assert s.healthy_frames == 5
    follow = MachineState(Mode.FOLLOW, 0.0)
    live = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True)
    s, a = transition(follow, Inputs(1.0, track_confidence=0.9, new_frame=False, frame_age_s=0.03, **live), P)
    assert s.mode is Mode.FOLLOW and a.output is Output.FOLLOW
    s, a = transition(follow, Inputs(1.0, track_confidence=0.9, new_frame=False, frame_age_s=0.8, **live), P)
    assert s.mode is Mode.COAST and "no frame" in a.reason


def test_confirm_needs_n_consecutive_healthy_frames():
    s = transition(MachineState(), Inputs(0.0, UserCommand.SELECT), P)[0]
    assert s.mode is Mode.CONFIRM
    live = dict(telemetry_age_s=0.1, airborne=True)
    for k in range(P.confirm_frames - 1):
        s, a = transition(s, Inputs(0.1 * k + 0.1, track_confidence=0.9, **live), P)
        assert s.mode is Mode.CONFIRM and a.output is Output.NONE
    s, _ = transition(s, Inputs(2.0, track_confidence=0.2, **live), P)  # one bad frame resets
    assert s.healthy_frames == 0
    for k in range(P.confirm_frames):
        s, a = transition(s, Inputs(3.0 + 0.1 * k, track_confidence=0.9, **live), P)
    assert s.mode is Mode.ENGAGE and a.output is Output.HOVER
    assert a.request_follow_mode  # engage_stream_s = 0: the link pre-streams, ask at once


def test_confirmed_target_waits_for_an_airborne_vehicle_and_never_arms():
    s = MachineState(Mode.CONFIRM, 0.0, healthy_frames=50, needed_frames=10)
    s, a = transition(s, Inputs(1.0, track_confidence=0.9, telemetry_age_s=0.1, airborne=False), P)
    assert s.mode is Mode.CONFIRM and "airborne" in a.reason and a.output is Output.NONE


def test_engage_streams_first_then_requests_the_mode_once():
    params = replace(P, engage_stream_s=1.2)  # for a link that does not pre-stream itself
    s = MachineState(Mode.ENGAGE, 10.0, stream_since_s=10.0)
    requests = 0
    t = 10.0
    while t < 14.0:
        s, a = transition(s, Inputs(t, track_confidence=0.9, telemetry_age_s=0.1, airborne=True), params)
        assert a.output is Output.HOVER
        if a.request_follow_mode:
            requests += 1
            assert t - 10.0 >= params.engage_stream_s
        t += 0.05
    assert requests == 1 and s.mode is Mode.ENGAGE


@pytest.mark.parametrize("steady", [False, True])
def test_coast_then_hold_then_lost_action_with_timings(steady):
    """Given a target lost for good, when the machine runs on, then it coasts (2 s; 5 s after a
    target that moved steadily), holds, sweeps — search_delay_unsteady_s into the hold after
    an unsteady target, search_delay_s after a steady one — and takes the lost action when
    the sweep ends (it outlasts the hold timeout)."""
    s = MachineState(Mode.FOLLOW, 0.0)
    live = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True, target_steady=steady)
    seen = {}
    t = 10.0
    while t < 45.0:
        s, a = transition(s, Inputs(t, track_confidence=0.0, **live), P_RTL)
        seen.setdefault(s.mode, (t, a))
        if a.output is Output.SEARCH:
            seen.setdefault("search", (t, a))
        if s.mode is Mode.LOST:
            break
        t = round(t + 0.05, 10)
    coast = P.coast_steady_timeout_s if steady else P.coast_timeout_s
    delay = P.search_delay_s if steady else P.search_delay_unsteady_s
    assert delay < P.hold_timeout_s
    assert seen[Mode.COAST][0] == 10.0
    assert seen[Mode.HOLD][0] == pytest.approx(10.0 + coast)
    assert "holding" in seen[Mode.HOLD][1].statustext
    assert seen["search"][0] == pytest.approx(10.0 + coast + delay, abs=0.051)
    t_lost, a_lost = seen[Mode.LOST]
    # the search sweep outlasts the hold timeout: the lost action follows at its end
    assert delay + search_duration_s(P) > P.hold_timeout_s
    assert t_lost == pytest.approx(10.0 + coast + delay + search_duration_s(P), abs=0.051)
    assert hold_end_bound_s(P) == pytest.approx(P.search_delay_s + search_duration_s(P))
    assert t_lost - seen[Mode.HOLD][0] <= hold_end_bound_s(P) + 0.051
    assert a_lost.request_mode == "rtl" and a_lost.release and a_lost.output is Output.NONE
    # without the search: the hold timeout
    s, t = MachineState(Mode.HOLD, 0.0, hold_since_s=0.0), 0.0
    while s.mode is Mode.HOLD:
        t = round(t + 0.05, 10)
        s, a = transition(s, Inputs(t, track_confidence=0.0, **live), replace(P_RTL, search=False))
        assert a.output in (Output.HOVER, Output.NONE)
    assert s.mode is Mode.LOST and t == pytest.approx(P.hold_timeout_s)


def test_reacquisition_resets_the_estimator_and_counts_the_hold_from_its_start():
    s = MachineState(Mode.HOLD, 0.0, hold_since_s=0.0)
    live = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True)
    # flapping (one good, one bad frame) never extends the hold past its timeout
    t = 0.0
    while s.mode is not Mode.LOST:
        conf = 0.9 if int(t * 20) % 2 == 0 else 0.1
        s, _ = transition(s, Inputs(t, track_confidence=conf, **live), P)
        t = round(t + 0.05, 10)
        assert t < hold_end_bound_s(P) + 0.2
    s = MachineState(Mode.HOLD, 0.0, hold_since_s=0.0)
    for k in range(P.reacquire_frames):
        s, a = transition(s, Inputs(1.0 + 0.05 * k, track_confidence=0.9, **live), P)
    assert s.mode is Mode.FOLLOW and a.reset_estimator and a.output is Output.FOLLOW


def test_target_found_again_long_after_the_lost_action_hold_is_followed_again():
    s = MachineState(Mode.LOST, 50.0, hold_since_s=38.0)
    live = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True)
    for k in range(P.reacquire_frames):
        s, a = transition(s, Inputs(100.0 + 0.05 * k, track_confidence=0.9, **live), P)
    assert s.mode is Mode.FOLLOW and a.reset_estimator


def test_stop_while_following_hands_the_vehicle_to_loiter():
    s, a = transition(MachineState(Mode.FOLLOW), Inputs(1.0, UserCommand.STOP, 0.9, True, 0.1, True, True), P)
    assert s.mode is Mode.IDLE and a.release and a.request_mode == "loiter" and a.stop_tracker
    s, a = transition(MachineState(Mode.FOLLOW), Inputs(1.0, UserCommand.STOP, 0.9, True, 0.1, True, True),
                      replace(P, stop_action="none"))
    assert a.request_mode is None and a.release


def test_tracking_status_for_the_ground_station():
    assert tracking_status(Mode.IDLE) == "idle"
    assert tracking_status(Mode.COAST) == "coasting"
    assert tracking_status(Mode.HOLD) == "error"
    assert tracking_status(Mode.FOLLOW) == "active"


# Invariants over random input sequences -----------------------------------------------------

inputs_strategy = st.builds(
    lambda dt, cmd, conf, near, age, active, air, est, new, frame_age: (
        dt, Inputs(0.0, cmd, conf, near, age, active, air, est, new, frame_age)),
    st.floats(0.0, 3.0),
    st.sampled_from(list(UserCommand)),
    st.one_of(st.just(math.nan), st.floats(0.0, 1.0)),
    st.booleans(),
    st.one_of(st.just(math.nan), st.just(math.inf), st.floats(0.0, 3.0)),
    st.booleans(), st.booleans(), st.booleans(), st.booleans(),
    st.one_of(st.just(math.nan), st.floats(0.0, 2.0)),
)
params_strategy = st.sampled_from([P, P_RTL, replace(P, lost_action="land"), replace(P, lost_action="loiter"),
                                   replace(P, reacquire_frames=1, confirm_frames=1),
                                   replace(P, engage_stream_s=1.2, confirm_frames=2)])


starts = st.sampled_from([replace(state, since_s=0.0) for state, _ in STATES.values()])


def run_sequence(params, steps, start):
    s, t = start, 0.0
    for dt, inp in steps:
        t += dt
        before = s
        s, a = transition(s, replace(inp, now_s=t), params)
        yield before, replace(inp, now_s=t), s, a


@given(params_strategy, st.lists(inputs_strategy, max_size=60), starts)
@settings(max_examples=300, deadline=None, derandomize=True)
def test_never_retakes_control_after_override_or_link_loss(params, steps, start):
    """After PILOT_OVERRIDE or LINK_LOST nothing is commanded and no mode is requested until the
    user explicitly selects a target or engages again."""
    blocked = start.mode in (Mode.PILOT_OVERRIDE, Mode.LINK_LOST)
    for _before, inp, after, a in run_sequence(params, steps, start):
        if inp.command in (UserCommand.SELECT, UserCommand.ENGAGE, UserCommand.STOP):
            blocked = False
        if blocked:
            assert not a.request_follow_mode
            assert a.output is Output.NONE
            assert a.request_mode is None
        if after.mode in (Mode.PILOT_OVERRIDE, Mode.LINK_LOST):
            blocked = True


@given(params_strategy, st.lists(inputs_strategy, max_size=60), starts)
@settings(max_examples=300, deadline=None, derandomize=True)
def test_safety_invariants_on_any_input_sequence(params, steps, start):
    engagements = 1 if start.mode is Mode.ENGAGE else 0
    requests = 0 if math.isnan(start.requested_s) else 1
    for before, inp, after, a in run_sequence(params, steps, start):
        link_ok = math.isfinite(inp.telemetry_age_s) and inp.telemetry_age_s <= params.link_timeout_s
        if a.output is not Output.NONE:
            assert link_ok  # never command on stale telemetry
            assert inp.airborne
        if a.release:
            assert a.output is Output.NONE
        if after.mode is Mode.ENGAGE and before.mode is not Mode.ENGAGE:
            engagements += 1
        if a.request_follow_mode:
            requests += 1
            assert after.mode is Mode.ENGAGE and before.mode in (Mode.CONFIRM, Mode.ENGAGE)
        assert requests <= engagements  # at most one request per engagement
        if not is_commanding(after.mode, params):
            assert a.output is Output.NONE


@given(st.floats(0.01, 0.5), st.floats(0.0, 0.49))
@settings(max_examples=50, deadline=None, derandomize=True)
def test_holds_within_the_coast_timeout_once_the_target_is_lost(tick, conf):
    """From FOLLOW, with the target lost (tracker unsure) and nothing else happening, the output
    is HOVER no later than one tick after the coast timeout."""
    s = MachineState(Mode.FOLLOW, 0.0)
    t = 0.0
    while t < P.coast_timeout_s + P.hold_timeout_s:
        t += tick
        s, a = transition(s, Inputs(t, track_confidence=conf, telemetry_age_s=0.1,
                                    follow_mode_active=True, airborne=True), P)
        if t >= P.coast_timeout_s + tick:
            assert a.output in (Output.HOVER, Output.SEARCH), (t, s.mode)  # both hold position
        else:
            assert a.output in (Output.COAST, Output.HOVER)


@given(st.floats(0.0, 40.0), st.sampled_from(["hold", "rtl"]), st.floats(0.02, 0.2))
@settings(max_examples=80, deadline=None, derandomize=True)
def test_target_back_after_any_loss_is_followed_again_unless_handed_over(loss_s, action, tick):
    """Given FOLLOW, when the target is lost for loss_s and then seen steadily for 1 s, then the
    machine follows again — unless the loss outlasted coast + hold and the lost action handed the
    vehicle to the autopilot."""
    params = replace(P, lost_action=action)
    live = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True)
    s, t = MachineState(Mode.FOLLOW, 0.0), 0.0
    while t < loss_s:
        t += tick
        s, _ = transition(s, Inputs(t, track_confidence=0.0, **live), params)
    handed_over = s.mode is Mode.LOST and action == "rtl"
    end = t + 1.0
    while t < end:
        t += tick
        s, a = transition(s, Inputs(t, track_confidence=0.9, **{**live, "follow_mode_active": not handed_over}),
                          params)
    if handed_over:
        assert s.mode is Mode.LOST and a.output is Output.NONE
        # (an unsteady target: the sweep starts search_delay_unsteady_s into the hold)
        hold = max(P.hold_timeout_s, P.search_delay_unsteady_s + search_duration_s(P))
        assert hold <= hold_end_bound_s(P)
        assert loss_s >= P.coast_timeout_s + hold - tick
    else:
        assert s.mode is Mode.FOLLOW and a.output is Output.FOLLOW


# The link's inputs: mode changes by others, the link's own release ---------------------------

LIVE = {"telemetry_age_s": 0.05, "airborne": True, "track_confidence": 0.9}


def _confirming(changes: int = 2) -> MachineState:
    s, _ = transition(MachineState(), Inputs(0.0, UserCommand.SELECT, external_mode_changes=changes, **LIVE), P)
    assert s.mode is Mode.CONFIRM and s.mode_changes_at_select == changes
    return s


def test_a_mode_change_by_someone_else_while_confirming_cancels_and_never_requests_the_follow_mode():
    s = _confirming()
    s, a = transition(s, Inputs(0.1, external_mode_changes=2, **LIVE), P)
    assert s.mode is Mode.CONFIRM
    s, a = transition(s, Inputs(0.2, external_mode_changes=3, **LIVE), P)  # the pilot's switch
    assert s.mode is Mode.PILOT_OVERRIDE and not a.request_follow_mode and a.output is Output.NONE
    assert "mode changed" in a.reason and a.statustext
    for k in range(40):  # healthy frames go on: nothing is requested until the user engages
        s, a = transition(s, Inputs(0.3 + 0.05 * k, external_mode_changes=3, **LIVE), P)
        assert s.mode is Mode.PILOT_OVERRIDE and not a.request_follow_mode
    s, a = transition(s, Inputs(3.0, UserCommand.ENGAGE, external_mode_changes=3, **LIVE), P)
    assert s.mode is Mode.CONFIRM and s.mode_changes_at_select == 3  # counted from the new start


def test_a_mode_change_by_someone_else_in_engage_releases():
    s = MachineState(Mode.ENGAGE, 1.0, stream_since_s=1.0, requested_s=1.0, mode_changes_at_select=0)
    s, a = transition(s, Inputs(1.1, external_mode_changes=1, **LIVE), P)
    assert s.mode is Mode.PILOT_OVERRIDE and a.release and not a.request_follow_mode


def test_an_unknown_count_is_not_checked_and_a_late_known_one_becomes_the_reference():
    s = _confirming(changes=-1)
    s, _ = transition(s, Inputs(0.1, **LIVE), P)
    assert s.mode is Mode.CONFIRM
    s, _ = transition(s, Inputs(0.2, external_mode_changes=5, **LIVE), P)
    assert s.mode is Mode.CONFIRM and s.mode_changes_at_select == 5
    s, _ = transition(s, Inputs(0.3, external_mode_changes=6, **LIVE), P)
    assert s.mode is Mode.PILOT_OVERRIDE


@pytest.mark.parametrize("reason, expected", [("link_lost", Mode.LINK_LOST), ("pilot_override", Mode.PILOT_OVERRIDE),
                                              ("disarmed", Mode.PILOT_OVERRIDE), ("engage_failed", Mode.IDLE)])
def test_engage_reacts_at_once_when_the_link_released(reason, expected):
    s = MachineState(Mode.ENGAGE, 1.0, stream_since_s=1.0, requested_s=1.0)
    s, a = transition(s, Inputs(1.05, link_release_reason=reason, **LIVE), P)
    assert s.mode is expected and a.release and a.output is Output.NONE and not a.request_follow_mode


def test_a_release_reason_left_from_before_the_request_is_not_acted_on():
    """With engage_stream_s > 0 the request comes later: the link's reason until then is from
    an earlier engagement; and on the request's own tick the link has not been asked yet."""
    params = replace(P, engage_stream_s=1.0)
    s = MachineState(Mode.ENGAGE, 1.0, stream_since_s=1.0)
    s, a = transition(s, Inputs(1.5, link_release_reason="pilot_override", **LIVE), params)
    assert s.mode is Mode.ENGAGE and a.output is Output.HOVER
    s, a = transition(s, Inputs(2.0, link_release_reason="pilot_override", **LIVE), params)
    assert s.mode is Mode.ENGAGE and a.request_follow_mode


@pytest.mark.parametrize("reason, expected", [("link_lost", Mode.LINK_LOST), ("pilot_override", Mode.PILOT_OVERRIDE)])
def test_following_reacts_at_once_when_the_link_released(reason, expected):
    s, a = transition(MachineState(Mode.FOLLOW, 1.0),
                      Inputs(2.0, follow_mode_active=True, link_release_reason=reason, **LIVE), P)
    assert s.mode is expected and a.release and a.output is Output.NONE


def test_the_reference_count_carries_from_confirm_into_engage():
    s = _confirming(changes=4)
    for k in range(P.confirm_frames):
        s, a = transition(s, Inputs(0.1 + 0.05 * k, external_mode_changes=4, **LIVE), P)
    assert s.mode is Mode.ENGAGE and s.mode_changes_at_select == 4
    s, a = transition(s, Inputs(1.0, external_mode_changes=5, **LIVE), P)
    assert s.mode is Mode.PILOT_OVERRIDE



# The link's side of the inputs, for every state --------------------------------------------
# "others_changed_mode": a mode change nobody here asked for since the selection (the count
# one above the reference); "released_<reason>": the link stopped commanding by itself.
LINK_EVENTS = ["others_changed_mode", "released_pilot_override", "released_link_lost",
               "released_engage_failed"]
GOOD = {s: TABLE[s][EVENTS.index("good")] for s in TABLE}
LINK_TABLE = {
    #                 others_changed_mode released_pilot_override released_link_lost released_engage_failed
    "IDLE":           [GOOD["IDLE"],       GOOD["IDLE"],       GOOD["IDLE"],       GOOD["IDLE"]],
    "CONFIRM":        [PO,                 GOOD["CONFIRM"],    GOOD["CONFIRM"],    GOOD["CONFIRM"]],
    "ENGAGE":         [PO,                 PO,                 LL,                 I],
    "FOLLOW":         [F,                  PO,                 LL,                 PO],
    "COAST":          [GOOD["COAST"],      PO,                 LL,                 PO],
    "HOLD":           [GOOD["HOLD"],       PO,                 LL,                 PO],
    "HOLD_SEARCH":    [GOOD["HOLD_SEARCH"], PO,                LL,                 PO],
    "HOLD_SEARCHED":  [GOOD["HOLD_SEARCHED"], PO,              LL,                 PO],
    "REACQUIRE":      [GOOD["REACQUIRE"],  PO,                 LL,                 PO],
    "LOST_HOLD":      [GOOD["LOST_HOLD"],  PO,                 LL,                 PO],
    "LOST_RTL":       [L,                  L,                  L,                  L],
    "PILOT_OVERRIDE": [PO,                 PO,                 PO,                 PO],
    "LINK_LOST":      [LL,                 LL,                 LL,                 LL],
}
LINK_CASES = [(s, e, LINK_TABLE[s][i]) for s in LINK_TABLE for i, e in enumerate(LINK_EVENTS)]


def link_event(state_name: str, event: str) -> tuple[MachineState, Inputs]:
    state, _ = STATES[state_name]
    state = replace(state, mode_changes_at_select=0)
    inp = replace(event_inputs(state_name, "good"), external_mode_changes=0)
    if event == "others_changed_mode":
        return state, replace(inp, external_mode_changes=1)
    return state, replace(inp, link_release_reason=event.removeprefix("released_"))


def test_the_link_table_covers_every_state():
    assert set(LINK_TABLE) == set(TABLE) and all(len(r) == len(LINK_EVENTS) for r in LINK_TABLE.values())


@pytest.mark.parametrize("state_name, event, expected", LINK_CASES)
def test_every_state_reacts_to_the_link_as_defined(state_name, event, expected):
    state, inp = link_event(state_name, event)
    params = STATES[state_name][1]
    new, actions = transition(state, inp, params)
    assert new.mode.name == expected, actions.reason
    if new.mode in (Mode.PILOT_OVERRIDE, Mode.LINK_LOST) and state.mode is not new.mode:
        assert actions.output is Output.NONE and not actions.request_follow_mode
        assert actions.statustext and actions.severity == StatusSeverity.WARNING
        assert actions.release or state.mode is Mode.CONFIRM  # nothing to release before ENGAGE


# Status texts to the ground station: what, and how severe ------------------------------------
IN_MODE = dict(telemetry_age_s=0.1, airborne=True, follow_mode_active=True)


@pytest.mark.parametrize("state, inputs, mode, text, severity", [
    (MachineState(Mode.FOLLOW, 0.0), Inputs(1.0, track_confidence=0.1, **IN_MODE),
     Mode.COAST, "coasting", StatusSeverity.NOTICE),
    (MachineState(Mode.COAST, 0.0), Inputs(P.coast_timeout_s, track_confidence=0.1, **IN_MODE),
     Mode.HOLD, "target lost, holding", StatusSeverity.WARNING),
    (MachineState(Mode.HOLD, 0.0, hold_since_s=0.0),
     Inputs(P.search_delay_s, track_confidence=0.1, **IN_MODE),
     Mode.HOLD, "target lost, searching", StatusSeverity.NOTICE),
    (MachineState(Mode.HOLD, 0.0, hold_since_s=0.0, search_since_s=P.search_delay_s),
     Inputs(hold_end_bound_s(P) + 0.01, track_confidence=0.1, **IN_MODE),
     Mode.LOST, "target lost, holding position", StatusSeverity.WARNING),
    (MachineState(Mode.HOLD, 0.0, hold_since_s=0.0),  # a late tick: the sweep's time is over
     Inputs(hold_end_bound_s(P) + 0.01, track_confidence=0.1, **IN_MODE),
     Mode.LOST, "target lost, holding position", StatusSeverity.WARNING),
    (MachineState(Mode.REACQUIRE, 1.0, healthy_frames=P.reacquire_frames - 1,
                  needed_frames=P.reacquire_frames, hold_since_s=0.0),
     Inputs(1.2, track_confidence=0.9, **IN_MODE), Mode.FOLLOW, "re-acquired", StatusSeverity.INFO),
    (MachineState(Mode.ENGAGE, 0.0, stream_since_s=0.0, requested_s=0.0),
     Inputs(P.engage_timeout_s, track_confidence=0.9, telemetry_age_s=0.1, airborne=True),
     Mode.IDLE, "did not enter OFFBOARD/GUIDED", StatusSeverity.ERROR),
    (MachineState(Mode.ENGAGE, 0.0, stream_since_s=0.0, requested_s=0.0),
     Inputs(0.5, track_confidence=0.9, **IN_MODE), Mode.FOLLOW, "following target", StatusSeverity.INFO),
    (MachineState(Mode.FOLLOW, 0.0), Inputs(1.0, track_confidence=0.9, telemetry_age_s=0.1,
                                            airborne=True, follow_mode_active=False),
     Mode.PILOT_OVERRIDE, "mode changed by pilot or GCS", StatusSeverity.WARNING),
])
def test_transitions_tell_the_ground_station_with_a_severity(state, inputs, mode, text, severity):
    new, a = transition(state, inputs, P)
    assert new.mode is mode, a.reason
    assert a.statustext and text in a.statustext and a.severity == severity


def test_staying_in_a_state_sends_no_status_text():
    for state, inp in [(MachineState(Mode.FOLLOW, 0.0), Inputs(1.0, track_confidence=0.9, **IN_MODE)),
                       (MachineState(Mode.COAST, 0.0), Inputs(0.5, track_confidence=0.1, **IN_MODE)),
                       (MachineState(Mode.HOLD, 0.0, hold_since_s=0.0),
                        Inputs(1.0, track_confidence=0.1, **IN_MODE))]:
        new, a = transition(state, inp, P)
        assert new.mode is state.mode and a.statustext is None


@pytest.mark.parametrize("action", ["loiter", "rtl", "land"])
def test_every_handing_over_lost_action_requests_its_mode_and_releases(action):
    params = replace(P, lost_action=action)
    s = MachineState(Mode.HOLD, 0.0, hold_since_s=0.0)
    s, a = transition(s, Inputs(hold_end_bound_s(P) + 0.01, track_confidence=0.1, **IN_MODE), params)
    assert s.mode is Mode.LOST and a.request_mode == action and a.release
    assert a.output is Output.NONE and action.upper() in a.statustext
    # handed over: a good frame later is not followed on the machine's own initiative
    s, a = transition(s, Inputs(hold_end_bound_s(P) + 5.0, track_confidence=0.9, **IN_MODE), params)
    assert s.mode is Mode.LOST and a.output is Output.NONE and not a.request_follow_mode


# Coast length and the search sweep -----------------------------------------------------------


@pytest.mark.parametrize("steady, timeout", [(False, P.coast_timeout_s), (True, P.coast_steady_timeout_s)])
def test_the_coast_lasts_longer_after_a_steadily_moving_target(steady, timeout):
    s = MachineState(Mode.FOLLOW, 0.0)
    s, a = transition(s, Inputs(10.0, track_confidence=0.1, target_steady=steady, **IN_MODE), P)
    assert s.mode is Mode.COAST and s.coast_timeout_s == timeout and f"up to {timeout:g} s" in a.reason
    t = 10.0
    while s.mode is Mode.COAST:
        t = round(t + 0.05, 10)
        # steadiness is judged once, when the coast begins
        s, _ = transition(s, Inputs(t, track_confidence=0.1, target_steady=not steady, **IN_MODE), P)
    assert s.mode is Mode.HOLD and t == pytest.approx(10.0 + timeout)


def _hold_run(params, estimate_valid=lambda t: True, conf=lambda t: 0.0, until=60.0, tick=0.05):
    s, t, out = MachineState(Mode.HOLD, 0.0, hold_since_s=0.0), 0.0, []
    while t < until and s.mode is not Mode.LOST:
        t = round(t + tick, 10)
        s, a = transition(s, Inputs(t, track_confidence=conf(t), estimate_valid=estimate_valid(t), **IN_MODE),
                          params)
        out.append((t, s, a))
    return out


def test_the_search_sweep_starts_after_the_delay_runs_once_then_the_lost_action():
    run = _hold_run(P)
    search = [t for t, s, a in run if a.output is Output.SEARCH]
    assert search[0] == pytest.approx(P.search_delay_s)
    assert search[-1] == pytest.approx(P.search_delay_s + search_duration_s(P), abs=0.051)
    assert all(a.output is Output.HOVER for t, s, a in run if t < P.search_delay_s - 1e-9)
    assert [a.statustext for t, s, a in run if a.statustext] == ["follow: target lost, searching",
                                                                 "follow: target lost, holding position"]
    assert all(s.mode is Mode.HOLD for t, s, a in run[:-1]) and run[-1][1].mode is Mode.LOST
    assert run[-1][0] == pytest.approx(hold_end_bound_s(P), abs=0.051)
    assert all("search" in a.reason for t, s, a in run if a.output is Output.SEARCH)
    # a hold timeout longer than the sweep: hover facing the prediction after it, then lost
    long_hold = replace(P, hold_timeout_s=30.0)
    run = _hold_run(long_hold)
    after = [a for t, s, a in run if t > P.search_delay_s + search_duration_s(P) + 0.06 and s.mode is Mode.HOLD]
    assert after and all(a.output is Output.HOVER and a.reason == "holding: search sweep done" for a in after)
    assert run[-1][0] == pytest.approx(30.0)


def test_an_invalid_estimate_starts_the_sweep_at_once_and_no_search_when_switched_off():
    run = _hold_run(P, estimate_valid=lambda t: t < 0.5)
    first = next(t for t, s, a in run if a.output is Output.SEARCH)
    assert first == pytest.approx(0.5)
    assert run[-1][1].mode is Mode.LOST and run[-1][0] == pytest.approx(max(P.hold_timeout_s, 0.5 + search_duration_s(P)),
                                                                         abs=0.051)
    for off in (replace(P, search=False), replace(P, search_yaw_rate_rads=0.0)):
        run = _hold_run(off, estimate_valid=lambda t: t < 0.5)
        assert all(a.output is Output.HOVER for t, s, a in run[:-1])
        assert run[-1][0] == pytest.approx(P.hold_timeout_s)
    # a delay beyond the hold timeout: the lost action comes first
    run = _hold_run(replace(P, search_delay_s=P.hold_timeout_s + 1.0))
    assert not any(a.output is Output.SEARCH for t, s, a in run) and run[-1][0] == pytest.approx(P.hold_timeout_s)


def test_a_candidate_during_the_sweep_stops_it_and_a_failed_one_resumes_it_where_it_was():
    # healthy frames near the prediction 3.0 and 3.05 s into the sweep (fewer than
    # reacquire_frames), none after
    assert P.reacquire_frames > 2
    t1 = round(P.search_delay_s + 3.0, 2)
    run = _hold_run(P, conf=lambda t: 0.9 if t1 - 1e-9 <= t <= t1 + 0.05 + 1e-9 else 0.0)
    at = {round(t, 2): (s, a) for t, s, a in run}
    assert at[round(t1 - 0.05, 2)][1].output is Output.SEARCH
    assert at[t1][0].mode is Mode.REACQUIRE and at[t1][1].output is Output.HOVER  # stop and look
    after = round(t1 + 0.1, 2)
    assert at[after][0].mode is Mode.HOLD and at[after][1].output is Output.SEARCH  # go on sweeping
    assert at[after][0].search_since_s == pytest.approx(P.search_delay_s)  # the same sweep
    assert run[-1][1].mode is Mode.LOST and run[-1][0] == pytest.approx(hold_end_bound_s(P), abs=0.051)
    # a candidate confirmed during the sweep is followed
    run = _hold_run(P, conf=lambda t: 0.9 if t >= t1 - 1e-9 else 0.0, until=t1 + 1.0)
    back = next((t, a) for t, s, a in run if s.mode is Mode.FOLLOW)
    assert back[0] == pytest.approx(t1 + 0.05 * (P.reacquire_frames - 1)) and back[1].reset_estimator


@given(st.floats(0.01, 0.5), st.floats(0.0, 20.0), st.floats(0.0, 30.0), st.booleans())
@settings(max_examples=60, deadline=None, derandomize=True)
def test_any_hold_ends_in_the_lost_action_within_its_bound(tick, delay, hold, invalid):
    """Whatever the tick, delay and timeout: with the target gone, LOST comes no later than one
    tick after hold_end_bound_s, and the sweep never outlasts its configured length."""
    params = replace(P, search_delay_s=delay, hold_timeout_s=hold)
    run = _hold_run(params, estimate_valid=lambda t: not invalid, until=100.0, tick=tick)
    assert run[-1][1].mode is Mode.LOST
    assert run[-1][0] <= hold_end_bound_s(params) + tick + 1e-9
    search = [t for t, s, a in run if a.output is Output.SEARCH]
    if search:
        assert search[-1] - search[0] <= search_duration_s(params) + 1e-9
