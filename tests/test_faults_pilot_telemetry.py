"""Telemetry dropouts and a pilot who flips the mode switch at a random moment: the link's
override/release logic (``link.vehicle``) and the follow state machine (``follow.state``) react
within their timeouts, stop commanding and never take control back by themselves.

The state machine is driven here by a minimal stand-in for the application's tick (the same
inputs FollowApp derives from the link): telemetry age from the newest ATTITUDE, follow mode
active from the heartbeat's mode, airborne from armed + landed state, a healthy tracker."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from follow.config import StateParams
from follow.state import Inputs, MachineState, Mode, Output, UserCommand, link_inputs, transition
from link.faults import LinkFaultParams, MessageBlock
from link.telemetry import LandedState
from link.vehicle import FollowState, ReleaseReason, VelocityNed
from sim.faults import LinkRig

PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}
ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
COMMAND_LONG = mav.MAVLINK_MSG_ID_COMMAND_LONG
FRAME_S = 1.0 / 30.0


class MiniApp:
    """Calls ``follow.state.transition`` once per frame on the rig's link and applies its
    actions (request_follow_mode, release, hover/follow velocity)."""

    def __init__(self, rig: LinkRig, params: StateParams | None = None) -> None:
        self.rig = rig
        self.params = params or StateParams(confirm_frames=3)
        self.state = MachineState()
        self.pending = UserCommand.SELECT
        self.log: list[tuple[float, Mode, Output]] = []
        self._next = 0.0
        rig.hooks.append(self.tick)

    def inputs(self, now: float) -> Inputs:
        v = self.rig.vehicle
        tel = v.telemetry
        att = tel.attitude
        age = now - att.t_s if att is not None else math.nan
        active = v.autopilot is not None and tel.mode == v.follow_mode
        airborne = bool(tel.armed) and tel.landed_state is LandedState.IN_AIR
        cmd, self.pending = self.pending, UserCommand.NONE
        return Inputs(now_s=now, command=cmd, track_confidence=0.9, telemetry_age_s=age,
                      follow_mode_active=active, airborne=airborne, **link_inputs(v))

    def tick(self, rig: LinkRig) -> None:
        now = rig.t
        if now < self._next:
            return
        self._next = now + FRAME_S
        self.state, act = transition(self.state, self.inputs(now), self.params)
        v = rig.vehicle
        if act.release:
            v.release()
        if act.request_follow_mode:
            v.request_follow_mode()
        if act.output is Output.NONE:
            rig.velocity = None
        else:
            rig.velocity = VelocityNed(0.0, 0.0, 0.0) if act.output is Output.HOVER else VelocityNed(1.0, 0.0, 0.0)
        self.log.append((now, self.state.mode, act.output))

    def first(self, mode: Mode, after_s: float = -math.inf) -> float | None:
        return next((t for t, m, _ in self.log if m is mode and t >= after_s), None)


def _following(personality: str) -> tuple[LinkRig, MiniApp]:
    rig = LinkRig(personality)
    assert rig.take_off()
    app = MiniApp(rig)
    rig.run(8.0, until=lambda r: app.state.mode is Mode.FOLLOW)
    assert app.state.mode is Mode.FOLLOW, app.log[-3:]
    assert rig.vehicle.follow_state is FollowState.FOLLOWING
    return rig, app


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_attitude_dropout_stops_commanding_within_the_telemetry_timeouts(personality):
    rig, app = _following(personality)
    t_drop = rig.t + 0.5
    rig.inject(LinkFaultParams(blocks=(MessageBlock((ATTITUDE,), 0.5, 2.5),)))
    rig.run(8.0)
    v = rig.vehicle
    released = rig.first_event(FollowState.RELEASED)
    assert released is not None and released.reason is ReleaseReason.LINK_LOST
    assert "ATTITUDE" in released.detail
    last_att = max(t for t in rig.vehicle_tap.times(ATTITUDE) if t < t_drop)
    assert v.config.telemetry_timeout_s <= released.t_s - last_att <= v.config.telemetry_timeout_s + 2 * rig.dt_s
    t_lost = app.first(Mode.LINK_LOST)
    assert t_lost is not None
    assert t_lost - last_att <= app.params.link_timeout_s + FRAME_S + rig.dt_s
    # nothing commanding after either declared it, and no re-take when ATTITUDE comes back
    assert rig.commands_sent_after(released.t_s) == 0
    assert rig.mode_requests_sent_after(released.t_s) == 0
    assert all(out is Output.NONE for t, _, out in app.log if t >= t_lost)
    assert app.state.mode is Mode.LINK_LOST and v.follow_state is FollowState.RELEASED
    assert v.telemetry.attitude.t_s > t_drop + 2.0  # telemetry is back, control is not taken


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_pilot_switch_at_a_random_moment_while_the_link_commands_is_never_fought(personality, seed):
    """Pre-streaming, the mode request, following: wherever the switch lands (seeded, 0-3 s
    after the link starts streaming), the link and the state machine release and stay
    released."""
    rig = LinkRig(personality)
    assert rig.take_off()
    app = MiniApp(rig)
    pilot_mode = PILOT_MODE[personality]
    delay = random.Random(seed).uniform(0.0, 3.0)
    scheduled: list[float] = []

    def schedule(r: LinkRig) -> None:
        if not scheduled and r.vehicle.commanding:
            scheduled.append(r.t + delay)
            r.autopilot.pilot.switch_mode(pilot_mode, at_s=r.t + delay)

    rig.hooks.append(schedule)
    rig.run(12.0)
    assert scheduled
    at = scheduled[0]
    v = rig.vehicle
    assert rig.autopilot.mode.name == pilot_mode  # the pilot's mode stands at the end
    switched = [t for t, name, _r in rig.autopilot.mode_log if t >= at - 1e-9]
    assert switched and switched[0] == pytest.approx(at, abs=rig.dt_s + 1e-9)
    after = [name for t, name, _r in rig.autopilot.mode_log if t >= at - 1e-9]
    assert set(after) == {pilot_mode}, rig.autopilot.mode_log  # never taken back
    released = rig.first_event(FollowState.RELEASED)
    assert released is not None and released.reason is ReleaseReason.PILOT_OVERRIDE
    assert released.t_s - at <= 2 * rig.dt_s  # the autopilot's heartbeat goes out at once
    assert rig.commands_sent_after(released.t_s) == 0
    assert rig.mode_requests_sent_after(released.t_s) == 0
    assert not v.commanding and v.follow_state is FollowState.RELEASED
    # Following or still in ENGAGE, the machine sees the mode change (or the link's release)
    # on its next tick (it used to wait for its engage timeout in ENGAGE).
    t_override = app.first(Mode.PILOT_OVERRIDE)
    assert t_override is not None and t_override - at <= FRAME_S + 2 * rig.dt_s, app.log[-5:]
    assert all(out is Output.NONE for t, _m, out in app.log if t >= t_override)
    assert app.state.mode is Mode.PILOT_OVERRIDE


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_pilot_switch_while_confirming_cancels_the_engagement(personality):
    """Was: CONFIRM did not watch the vehicle's mode, so a pilot switch after the selection
    but before ENGAGE was followed ~60 ms later by a follow-mode request over the pilot."""
    rig = LinkRig(personality)
    assert rig.take_off()
    app = MiniApp(rig, StateParams(confirm_frames=10))
    rig.autopilot.pilot.switch_mode(PILOT_MODE[personality], at_s=rig.t + 0.1)  # mid-CONFIRM
    rig.run(3.0)
    assert app.first(Mode.CONFIRM) is not None
    assert rig.autopilot.mode.name == PILOT_MODE[personality]
    assert rig.mode_requests_sent_after(0.0) <= 1  # only take-off's own GUIDED, none after
    assert app.first(Mode.ENGAGE) is None and app.state.mode is Mode.PILOT_OVERRIDE
    assert not rig.vehicle.commanding and rig.velocity is None


def test_engage_learns_at_once_that_the_link_released():
    """The link gives up on its follow-mode request (never answered): ENGAGE goes to IDLE on
    the next tick instead of waiting for its engage timeout. (PX4: ArduPilot is already in
    GUIDED after the take-off, so there is no request to fail.)"""
    rig = LinkRig("px4")
    assert rig.take_off()
    # the mode request never reaches the autopilot: the link's command times out after retries
    rig.inject(LinkFaultParams(blocks=(MessageBlock((COMMAND_LONG,), 0.0, math.inf, "outgoing"),)))
    app = MiniApp(rig, StateParams(confirm_frames=3, engage_timeout_s=10.0))
    rig.run(8.0)
    v = rig.vehicle
    assert v.release_reason is ReleaseReason.ENGAGE_FAILED and not v.commanding
    t_engage, t_idle = app.first(Mode.ENGAGE), app.first(Mode.IDLE)
    assert t_engage is not None and t_idle is not None and t_idle > t_engage
    cfg = v.config
    assert t_idle - t_engage <= cfg.px4_prestream_s + cfg.ack_timeout_s * (cfg.command_retries + 1) + 0.2
    assert app.state.mode is Mode.IDLE and rig.velocity is None


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_link_counts_only_mode_changes_the_application_did_not_ask_for(personality):
    rig = LinkRig(personality)
    assert rig.take_off()  # its own GUIDED / AUTO.TAKEOFF -> AUTO.LOITER are not counted
    assert rig.vehicle.mode_changes_by_others == 0
    rig.autopilot.pilot.switch_mode(PILOT_MODE[personality], at_s=rig.t + 0.1)
    rig.run(1.0)
    assert rig.vehicle.mode_changes_by_others == 1
