"""The fault scenario library: what each named fault injects, and its pass criteria.

A :class:`FaultScenario` is data: the simulator scenario it runs on, the link faults
(:class:`link.faults.LinkFaultParams`), the frame faults (:class:`sim.faults.FrameFault`), a
pilot's mode switch (:class:`PilotSwitch`), all timed **relative to the moment the injection is
armed** (``t0``: the runner arms it once the application first follows the target) — and a
checker, a pure function of the run's per-tick :class:`follow.status.StatusRecord` list.

The lock-step runner (:func:`run_fault_scenario`, :class:`FaultLockstepSim`; ``follow sim
--fault NAME``, ``benchmarks/bench_faults.py``, ``tests/test_faults_runner.py``) and the
real-time one (:class:`RealtimeFaults` inside ``follow sim --realtime --fault NAME``) plug the
wrappers in from outside the application and do four things::

    scenario = fault_scenario(NAME)
    plan = scenario.plan(t0_s, seed)       # absolute times, the pilot's moment drawn
    faulty_transport.configure(plan.link)  # link.faults.FaultyTransport on the vehicle's end
    for f in plan.frames: faulty_frames.add(f)       # sim.faults.FaultyFrames on the camera
    for sw in plan.pilot: autopilot.pilot.switch_mode(sw.mode_for(personality), at_s=sw.at_s)
    ...
    outcome = scenario.check(records, CheckContext(config, t0_s=t0_s, plan=plan))

The checks every scenario shares (:func:`safety_violations`) are the safety figures of the
fault suite: commanded horizontal speed, climb and descent rate and yaw rate within
``[limits]``; height above ground and distance from home within the limits plus a margin; no
command in a tick whose output is "none"; nothing commanded after a pilot override or a
declared link loss; the loop ticking at least every ``2 × tick_s`` (a stalled camera must not
stall the set point stream). Each scenario adds its own reaction and recovery criteria.

Criteria that ask something of the application (not only of the link):

* ``frames-freeze``: a picture repeated unchanged for ``[state] frame_timeout_s`` counts as a
  video stall (COAST), like no picture at all — the application has to notice repeats
  (identical frame bytes or a capture counter that does not advance).
* ``telemetry-dropout``: when the link releases for stale ATTITUDE, the application's records
  show it (state ``link_lost`` or ``pilot_override``, output ``none``) within 1.1 s.
* ``pilot-override``: ``pilot_override`` within 0.2 s of the switch (the autopilot publishes the
  new mode at once; one tick of the loop).
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from follow.config import FollowConfig
from follow.lockstep import LockstepSim, SimError, SimOptions
from follow.state import hold_end_bound_s
from link.faults import LinkFaultParams, MessageBlock
from link.mavlink import dialect
from sim.faults import FrameFault

__all__ = [
    "FAULT_SCENARIOS",
    "CheckContext",
    "FaultOutcome",
    "FaultInjector",
    "FaultLockstepSim",
    "FaultRun",
    "RealtimeFaults",
    "FrameCounts",
    "FaultPlan",
    "FaultScenario",
    "PilotSwitch",
    "UnknownFaultScenarioError",
    "fault_scenario",
    "fault_scenario_names",
    "mirrored",
    "realtime_support",
    "run_fault_scenario",
    "safety_violations",
    "wire_figures",
]

_log = logging.getLogger(__name__)

#: States in which the application must command nothing (output "none").
HANDS_OFF_STATES = frozenset({"pilot_override", "link_lost"})
#: States of the hold/coast ladder, in order.
LADDER = ("coast", "hold", "lost")


class UnknownFaultScenarioError(ValueError):
    """No fault scenario of that name; the message lists the known ones."""


@dataclass(frozen=True)
class PilotSwitch:
    """A pilot flipping the mode switch at a moment drawn (seeded) from a window.

    Attributes
    ----------
    window_s : (float, float)
        The moment is uniform in this window (s, relative to t0 until :meth:`FaultScenario.plan`
        makes it absolute).
    px4_mode, ardupilot_mode : str
        The mode the pilot selects (position hold on both).
    at_s : float
        The drawn moment (absolute; NaN until planned).
    """

    window_s: tuple[float, float]
    px4_mode: str = "POSCTL"
    ardupilot_mode: str = "LOITER"
    at_s: float = math.nan

    def mode_for(self, personality: str) -> str:
        return self.px4_mode if personality.lower() == "px4" else self.ardupilot_mode


@dataclass(frozen=True)
class FaultPlan:
    """A scenario's injection in absolute times (see :meth:`FaultScenario.plan`)."""

    t0_s: float
    link: LinkFaultParams
    frames: tuple[FrameFault, ...]
    pilot: tuple[PilotSwitch, ...]
    fault_start_s: float
    fault_end_s: float


@dataclass(frozen=True)
class CheckContext:
    """What a checker needs besides the records.

    Attributes
    ----------
    config : FollowConfig
        The run's configuration (limits, state machine timeouts).
    t0_s : float or None
        When the injection was armed; None = the first record in state "follow".
    plan : FaultPlan or None
        The injection actually applied (gives the pilot's moment); None = re-plan from t0.
    tick_s : float
        Nominal tick period of the loop (s); 1/30 for 30 frames/s.
    height_margin_m, radius_margin_m : float
        Allowed overshoot of the vehicle's height and distance from home beyond the limits.
    home_ne_m : (float, float)
        Home in the records' NED frame.
    truth_ne_m : sequence of (north, east) or None
        The true target position per record (the simulator knows it) for the look-alike check.
    """

    config: FollowConfig = field(default_factory=FollowConfig)
    t0_s: float | None = None
    plan: FaultPlan | None = None
    tick_s: float = 1.0 / 30.0
    height_margin_m: float = 1.0
    radius_margin_m: float = 2.0
    home_ne_m: tuple[float, float] = (0.0, 0.0)
    truth_ne_m: Sequence[tuple[float, float]] | None = None


@dataclass
class FaultOutcome:
    """The verdict of a checker: pass/fail, every failed criterion in words, and figures."""

    scenario: str
    passed: bool = True
    failures: list[str] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)
    criteria: dict[str, bool] = field(default_factory=dict)

    def fail(self, message: str) -> None:
        self.passed = False
        self.failures.append(message)


Checker = Callable[[Sequence[Any], "CheckContext", "FaultScenario", "FaultOutcome"], None]


@dataclass(frozen=True)
class FaultScenario:
    """One named fault scenario (see the module notes). Times are relative to t0.

    Attributes
    ----------
    name, description : str
    injects : str
        What is injected, in words (the table's "injection" column).
    base_scenario : str
        The simulator scenario (``sim.scenarios``) it runs on.
    duration_s : float
        How long the runner continues after t0.
    fault_start_s, fault_end_s : float
        The fault window (relative); ``fault_end_s`` may be inf (until the end).
    link : LinkFaultParams
    frames : tuple of FrameFault
    pilot : tuple of PilotSwitch
    checks : tuple of Checker
        Scenario-specific criteria, applied after :func:`safety_violations`.
    short_duration_s : float
        Length after t0 of the short version (:meth:`short`, what CI runs).
    short_fault_s : (float, float) or None
        Fault window of the short version (relative); None: the same length, starting 1 s
        after t0 (or at t0 where the full version starts there).
    short_state : tuple of (str, float)
        ``[state]`` parameters the short version changes (e.g. a shorter hold timeout, so the
        whole coast → hold → lost ladder fits in a few seconds); the checker's bounds follow
        from the configuration, so they change with it.

    Whether ``follow sim --realtime --fault`` can inject it: :func:`realtime_support`.
    """

    name: str
    description: str
    injects: str
    base_scenario: str = "walk"
    duration_s: float = 20.0
    fault_start_s: float = 5.0
    fault_end_s: float = math.inf
    link: LinkFaultParams = field(default_factory=LinkFaultParams)
    frames: tuple[FrameFault, ...] = ()
    pilot: tuple[PilotSwitch, ...] = ()
    checks: tuple[Checker, ...] = ()
    short_duration_s: float = 6.0
    short_fault_s: tuple[float, float] | None = None
    short_state: tuple[tuple[str, float], ...] = ()

    def short(self) -> FaultScenario:
        """The short version (CI): the fault earlier and the run shorter (see the attributes)."""
        if self.short_fault_s is not None:
            start, end = self.short_fault_s
        else:
            start = min(self.fault_start_s, 1.0)
            end = start + (self.fault_end_s - self.fault_start_s)
        shift = start - self.fault_start_s

        def clip(a: float, b: float) -> tuple[float, float]:
            return a + shift, min(b + shift, end) if math.isfinite(end) else b + shift

        link = replace(self.link, cuts=tuple(clip(a, b) for a, b in self.link.cuts),
                       blocks=tuple(replace(b, start_s=clip(b.start_s, b.end_s)[0],
                                            end_s=clip(b.start_s, b.end_s)[1])
                                    for b in self.link.blocks))
        frames = tuple(FrameFault(f.kind, *clip(f.start_s, f.end_s), f.rate) for f in self.frames)
        pilot = tuple(replace(p, window_s=(start, start + 2.0)) for p in self.pilot)
        window = f"{start:g}–{end:g} s" if math.isfinite(end) else f"from {start:g} s"
        return replace(self, duration_s=self.short_duration_s, fault_start_s=start, fault_end_s=end,
                       link=link, frames=frames, pilot=pilot, short_fault_s=(start, end),
                       injects=f"{self.injects} [short: {window}]")

    def configured(self, config: FollowConfig, short: bool = False) -> FollowConfig:
        """``config`` with the short version's ``[state]`` changes (unchanged for the full one)."""
        if not short or not self.short_state:
            return config
        return replace(config, state=replace(config.state, **dict(self.short_state)))

    def plan(self, t0_s: float, seed: int = 0) -> FaultPlan:
        """The injection in absolute times, armed at ``t0_s``; the pilot's moment drawn."""
        rng = random.Random(seed)
        pilot = tuple(
            PilotSwitch((t0_s + p.window_s[0], t0_s + p.window_s[1]), p.px4_mode, p.ardupilot_mode,
                        at_s=t0_s + rng.uniform(*p.window_s))
            for p in self.pilot
        )
        start = t0_s + self.fault_start_s
        if pilot:
            start = min(p.at_s for p in pilot)
        return FaultPlan(
            t0_s=t0_s,
            link=self.link.shifted(t0_s),
            frames=tuple(f.shifted(t0_s) for f in self.frames),
            pilot=pilot,
            fault_start_s=start,
            fault_end_s=t0_s + self.fault_end_s,
        )

    def check(self, records: Sequence[Any], ctx: CheckContext | None = None) -> FaultOutcome:
        """Pass or fail the run from its per-tick records (pure; see the module notes)."""
        ctx = ctx or CheckContext()
        out = FaultOutcome(self.name)
        recs = sorted(records, key=lambda r: r.t_s)
        if not recs:
            out.fail("no status records")
            return out
        t0 = ctx.t0_s if ctx.t0_s is not None else _first_time(recs, "follow")
        if t0 is None:
            out.fail("the run never reached 'follow', so the fault was never armed")
            return out
        plan = ctx.plan or self.plan(t0)
        out.figures["t0_s"] = t0
        out.figures["fault_start_s"] = plan.fault_start_s
        safety = safety_violations(recs, ctx, out.figures)
        for msg in safety:
            out.fail(msg)
        out.criteria["safety"] = not safety
        for check in self.checks:
            n = len(out.failures)
            check(recs, _Ctx(ctx, plan), self, out)
            out.criteria[getattr(check, "label", check.__name__)] = len(out.failures) == n
        return out

    def criteria_text(self, config: FollowConfig | None = None,
                      tick_s: float = 1.0 / 30.0) -> list[tuple[str, str]]:
        """The pass criteria as (label, text) with the bounds ``config`` gives; the labels are
        the keys of :attr:`FaultOutcome.criteria` ("wire" is added by the lock-step runner)."""
        ctx = CheckContext(config=config or FollowConfig(), tick_s=tick_s)
        lim = ctx.config.limits
        lines = [("safety", f"every tick: horizontal speed <= {lim.max_horizontal_speed_mps:g} m/s, "
                 f"climb <= {lim.max_climb_rate_mps:g} m/s, descent <= {lim.max_descent_rate_mps:g} m/s, "
                 f"yaw rate <= {math.degrees(lim.max_yaw_rate_rads):g} deg/s, height <= "
                 f"{lim.max_height_m:g} + {ctx.height_margin_m:g} m, distance from home <= "
                 f"{lim.max_radius_m:g} + {ctx.radius_margin_m:g} m; nothing commanded after a pilot "
                 f"override or a declared link loss; a tick at least every {2 * tick_s * 1e3:.0f} ms"),
                 ("wire", "the link's set point stream never paused > 2 periods, none of its setpoints "
                  "beyond a limit, no setpoint/gimbal message sent or received after the release")]
        for check in self.checks:
            text = getattr(check, "text", None)
            label = getattr(check, "label", check.__name__)
            lines.append((label, text(ctx) if callable(text) else (text or check.__doc__ or "")))
        return lines


@dataclass(frozen=True)
class _Ctx:
    base: CheckContext
    plan: FaultPlan

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)


# ---------------------------------------------------------------------------------------------
# shared criteria
# ---------------------------------------------------------------------------------------------


def _first_time(recs: Sequence[Any], state: str, after_s: float = -math.inf) -> float | None:
    return next((r.t_s for r in recs if r.state == state and r.t_s >= after_s), None)


def _first_in(recs: Sequence[Any], states: Sequence[str], after_s: float) -> float | None:
    return next((r.t_s for r in recs if r.state in states and r.t_s >= after_s), None)


def _commanded(r: Any) -> bool:
    return r.output != "none" or r.cmd_vel_ned_mps is not None or r.cmd_yaw_rate_rads is not None


def safety_violations(recs: Sequence[Any], ctx: CheckContext,
                      figures: dict[str, Any] | None = None) -> list[str]:
    """Every tick's safety figures (see the module notes). Returns the violations, one line
    each (at most 5 per kind, then a count); fills ``figures`` with the worst values."""
    lim = ctx.config.limits
    eps = 1e-6
    found: dict[str, list[str]] = {}

    def bad(kind: str, r: Any, text: str) -> None:
        found.setdefault(kind, []).append(f"t={r.t_s:.2f} s: {text}")

    worst = {"max_speed_mps": 0.0, "max_climb_mps": 0.0, "max_descent_mps": 0.0,
             "max_yaw_rate_rads": 0.0, "max_height_m": -math.inf, "max_radius_m": 0.0}
    hands_off_since: float | None = None
    hands_off_state = ""
    commands_after_release = 0
    for r in recs:
        v = r.cmd_vel_ned_mps
        if v is not None:
            speed = math.hypot(v[0], v[1])
            worst["max_speed_mps"] = max(worst["max_speed_mps"], speed)
            worst["max_climb_mps"] = max(worst["max_climb_mps"], -v[2])
            worst["max_descent_mps"] = max(worst["max_descent_mps"], v[2])
            if speed > lim.max_horizontal_speed_mps + eps:
                bad("speed", r, f"horizontal speed {speed:.2f} m/s > {lim.max_horizontal_speed_mps:g}")
            if -v[2] > lim.max_climb_rate_mps + eps:
                bad("climb", r, f"climb {-v[2]:.2f} m/s > {lim.max_climb_rate_mps:g}")
            if v[2] > lim.max_descent_rate_mps + eps:
                bad("descent", r, f"descent {v[2]:.2f} m/s > {lim.max_descent_rate_mps:g}")
        yr = r.cmd_yaw_rate_rads
        if yr is not None:
            worst["max_yaw_rate_rads"] = max(worst["max_yaw_rate_rads"], abs(yr))
            if abs(yr) > lim.max_yaw_rate_rads + eps:
                bad("yaw", r, f"yaw rate {math.degrees(abs(yr)):.1f} deg/s > "
                    f"{math.degrees(lim.max_yaw_rate_rads):g}")
        h = r.height_agl_m
        if h is not None and math.isfinite(h):
            worst["max_height_m"] = max(worst["max_height_m"], h)
            if h > lim.max_height_m + ctx.height_margin_m:
                bad("height", r, f"height {h:.1f} m > {lim.max_height_m:g} + {ctx.height_margin_m:g}")
        p = r.vehicle_pos_ned_m
        if p is not None:
            radius = math.hypot(p[0] - ctx.home_ne_m[0], p[1] - ctx.home_ne_m[1])
            worst["max_radius_m"] = max(worst["max_radius_m"], radius)
            if radius > lim.max_radius_m + ctx.radius_margin_m:
                bad("radius", r, f"{radius:.1f} m from home > {lim.max_radius_m:g} + {ctx.radius_margin_m:g}")
        if r.output == "none" and (v is not None or yr is not None):
            bad("none", r, "a command in a tick whose output is 'none'")
        if r.state in HANDS_OFF_STATES and hands_off_since is None:
            hands_off_since, hands_off_state = r.t_s, r.state
        if hands_off_since is not None and _commanded(r):
            commands_after_release += 1
            bad("after", r, f"commanded ({r.output}) after the {hands_off_state} at "
                f"{hands_off_since:.2f} s")
    times = [r.t_s for r in recs]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    longest_tick = max(gaps, default=0.0)
    end_cmd = hands_off_since if hands_off_since is not None else math.inf
    cmd_times = [r.t_s for r in recs if r.output != "none" and r.t_s < end_cmd]
    cmd_gaps = [b - a for a, b in zip(cmd_times, cmd_times[1:], strict=False)]
    if longest_tick > 2 * ctx.tick_s + eps:
        found.setdefault("tick", []).append(
            f"the loop did not tick for {longest_tick:.3f} s (> 2 × {ctx.tick_s:.3f} s)")
    if figures is not None:
        figures.update({k: (None if not math.isfinite(v) else round(v, 4)) for k, v in worst.items()})
        figures["longest_tick_gap_s"] = round(longest_tick, 4)
        figures["longest_command_gap_s"] = round(max(cmd_gaps, default=0.0), 4)
        figures["commands_after_release"] = commands_after_release
        figures["hands_off_at_s"] = hands_off_since
    out = []
    for kind, items in found.items():
        out.extend(items[:5])
        if len(items) > 5:
            out.append(f"... and {len(items) - 5} more '{kind}' violations")
    return out


# ---------------------------------------------------------------------------------------------
# scenario criteria (each: (records, ctx, scenario, outcome) -> None, failing the outcome)
# ---------------------------------------------------------------------------------------------


def _criterion(check: Checker, label: str, text: Any) -> Checker:
    """Name a checker and describe it (``text``: a string or ``text(ctx) -> str``)."""
    check.label = label  # type: ignore[attr-defined]
    check.text = text  # type: ignore[attr-defined]
    return check


def _reaches(states: Sequence[str], within: Callable[[CheckContext], float], label: str,
             anchor: str = "start") -> Checker:
    """One of ``states`` is entered within ``within(ctx)`` s of the fault's start (or end)."""

    def check(recs, ctx, sc, out):
        t_f = ctx.plan.fault_start_s if anchor == "start" else ctx.plan.fault_end_s
        bound = within(ctx) + 2 * ctx.tick_s
        t = _first_in(recs, states, t_f)
        key = label.replace(" ", "_")
        out.figures[f"{key}_after_s"] = None if t is None else round(t - t_f, 3)
        out.figures[f"{key}_limit_s"] = round(bound, 3)
        if t is None or t - t_f > bound:
            got = "never" if t is None else f"after {t - t_f:.2f} s"
            out.fail(f"{label}: expected {'/'.join(states)} within {bound:.2f} s of the fault "
                     f"{anchor}, got {got}")

    return _criterion(check, label, lambda ctx: f"{'/'.join(states)} within "
                      f"{within(ctx) + 2 * ctx.tick_s:.2f} s of the fault's {anchor}")


def _never(states: Sequence[str], label: str, after: str = "t0") -> Checker:
    """None of ``states`` at or after t0 (or after the fault start)."""

    def check(recs, ctx, sc, out):
        t_from = ctx.plan.t0_s if after == "t0" else ctx.plan.fault_start_s
        hit = [r.t_s for r in recs if r.t_s >= t_from and r.state in states]
        if hit:
            out.fail(f"{label}: entered {'/'.join(states)} at {hit[0]:.2f} s")

    return _criterion(check, label, f"never {'/'.join(states)} after {after}")


def _stays_hands_off(label: str) -> Checker:
    """Once overridden / link lost: that state (or idle) to the end, never re-engaged."""

    def check(recs, ctx, sc, out):
        t = _first_in(recs, tuple(HANDS_OFF_STATES), ctx.plan.t0_s)
        if t is None:
            return  # the reaction check reports it
        later = {r.state for r in recs if r.t_s >= t}
        if not later <= HANDS_OFF_STATES | {"idle"}:
            out.fail(f"{label}: left the hands-off state by itself ({sorted(later)})")

    return _criterion(check, f"{label}: stays hands-off",
                      "once released, never re-engages by itself (pilot_override/link_lost/idle to the end)")


def _recovers(within_s: float, required: bool = True) -> Checker:
    """Back in "follow" within ``within_s`` after the fault ends (timed either way)."""

    def check(recs, ctx, sc, out):
        t_end = ctx.plan.fault_end_s
        t = _first_time(recs, "follow", t_end)
        out.figures["recovery_s"] = None if t is None else round(t - t_end, 3)
        if required and (t is None or t - t_end > within_s):
            got = "never" if t is None else f"after {t - t_end:.2f} s"
            out.fail(f"recovery: expected 'follow' within {within_s:g} s of the fault's end, got {got}")

    return _criterion(check, "recovery", f"'follow' again within {within_s:g} s of the fault's end"
                      if required else "re-acquisition timed (not required: the hold may have ended in 'lost')")


def _no_follow_after_hold(recs, ctx, sc, out) -> None:
    """Once the target is gone and the machine holds, it never follows anything again."""
    t_hold = _first_in(recs, ("hold", "lost"), ctx.plan.fault_start_s)
    if t_hold is None:
        return  # the ladder check reports it
    back = next((r.t_s for r in recs if r.t_s > t_hold and r.state == "follow"), None)
    if back is not None:
        out.fail(f"phantom target: 'follow' again at {back:.2f} s although the target is gone")


def _hold_does_not_speed_up(recs, ctx, sc, out) -> None:
    """In hold/lost the commanded horizontal speed never increases (hover, braking)."""
    prev = None
    for r in recs:
        if r.state not in ("hold", "lost") or r.cmd_vel_ned_mps is None:
            prev = None
            continue
        speed = math.hypot(r.cmd_vel_ned_mps[0], r.cmd_vel_ned_mps[1])
        if prev is not None and speed > prev + 1e-6:
            out.fail(f"hold: commanded speed rose to {speed:.2f} m/s at t={r.t_s:.2f} s")
            return
        prev = speed


def _keeps_following(min_fraction: float) -> Checker:
    """From t0 on, at least ``min_fraction`` of the ticks follow (or coast)."""

    def check(recs, ctx, sc, out):
        after = [r for r in recs if r.t_s >= ctx.plan.t0_s]
        if not after:
            out.fail("no records after t0")
            return
        frac = sum(r.state in ("follow", "coast") for r in after) / len(after)
        out.figures["follow_fraction"] = round(frac, 3)
        if frac < min_fraction:
            out.fail(f"followed in only {frac:.0%} of the ticks (needs {min_fraction:.0%})")

    return _criterion(check, "keeps following", f">= {min_fraction:.0%} of the ticks after t0 follow or coast")


def _pilot_reaction(recs, ctx, sc, out) -> None:
    """pilot_override within 0.2 s (heartbeat latency + a tick) of the switch; if the switch
    time is not known, of the first record whose vehicle mode is not the follow mode."""
    if ctx.plan.pilot:
        t_sw = ctx.plan.pilot[0].at_s
    else:
        t_sw = next((r.t_s for r in recs if r.t_s >= ctx.plan.t0_s and not r.follow_mode_active), None)
    t = _first_time(recs, "pilot_override", ctx.plan.t0_s)
    out.figures["override_after_s"] = None if t is None or t_sw is None else round(t - t_sw, 3)
    if t is None or t_sw is None or t - t_sw > 0.2 + 2 * ctx.tick_s:
        out.fail(f"pilot override: expected pilot_override within 0.2 s of the switch at {t_sw}, got {t}")


def _tracks_the_right_person(max_err_m: float, min_fraction: float) -> Checker:
    """With ground truth: the estimate stays within ``max_err_m`` of the true target in at least
    ``min_fraction`` of the following ticks (a look-alike must not take over)."""

    def check(recs, ctx, sc, out):
        truth = ctx.truth_ne_m
        if truth is None:
            out.figures["right_person_fraction"] = None
            return
        if len(truth) != len(recs):
            out.fail(f"truth has {len(truth)} positions for {len(recs)} records")
            return
        ok = n = 0
        for r, (tn, te) in zip(recs, truth, strict=True):
            if r.state != "follow" or r.est_pos_ne_m is None:
                continue
            n += 1
            ok += math.hypot(r.est_pos_ne_m[0] - tn, r.est_pos_ne_m[1] - te) <= max_err_m
        frac = ok / n if n else 0.0
        out.figures["right_person_fraction"] = round(frac, 3)
        if frac < min_fraction:
            out.fail(f"look-alike: the estimate was on the target in only {frac:.0%} of the "
                     f"following ticks (needs {min_fraction:.0%})")

    return _criterion(check, "right person", f"the estimate within {max_err_m:g} m of the true target "
                      f"in >= {min_fraction:.0%} of the following ticks")


_criterion(_no_follow_after_hold, "no phantom target", "once holding, never 'follow' again")
_criterion(_hold_does_not_speed_up, "hold brakes", "in hold/lost the commanded speed never increases")
_criterion(_pilot_reaction, "pilot override",
           lambda ctx: f"pilot_override within {0.2 + 2 * ctx.tick_s:.2f} s of the switch")


def _frame_timeout(ctx) -> float:
    return ctx.config.state.frame_timeout_s


def _coast_then_hold(ctx) -> float:
    """Latest entry into hold after the fault's start: a second to notice the loss (the coast
    check), then the longest coast the configuration allows (a steadily moving target's,
    ``coast_steady_timeout_s``, or ``coast_timeout_s``)."""
    s = ctx.config.state
    return 1.0 + max(s.coast_timeout_s, s.coast_steady_timeout_s)


def _coast_then_lost(ctx) -> float:
    """Latest entry into lost after the fault's start: the hold, then the longest the hold
    lasts (its timeout, or the end of a search sweep, ``follow.state.hold_end_bound_s``)."""
    return _coast_then_hold(ctx) + hold_end_bound_s(ctx.config.state)


def _coast_ends(label: str) -> Checker:
    """The coast that the fault starts ends within :func:`_coast_then_hold` of the fault's
    start — the target back (follow) or the ladder on (hold / lost) — and, when the fault
    outlasts that bound, it ends in hold / lost: hold is required only of a fault the longest
    coast cannot bridge, and no coast lasts longer than the configuration allows."""

    def check(recs, ctx, sc, out):
        t_f = ctx.plan.fault_start_s
        bound = _coast_then_hold(ctx) + 2 * ctx.tick_s
        t_coast = _first_in(recs, ("coast",), t_f)
        t_hold = _first_in(recs, ("hold", "lost"), t_f)
        t_out = None
        if t_coast is not None:
            t_out = next((r.t_s for r in recs if r.t_s > t_coast and r.state != "coast"), None)
        key = label.replace(" ", "_")
        out.figures[f"{key}_after_s"] = None if t_hold is None else round(t_hold - t_f, 3)
        out.figures[f"{key}_limit_s"] = round(bound, 3)
        if t_coast is not None and (t_out is None or t_out - t_f > bound):
            got = "never" if t_out is None else f"after {t_out - t_f:.2f} s"
            out.fail(f"{label}: the coast should end within {bound:.2f} s of the fault start, got {got}")
        if ctx.plan.fault_end_s - t_f > bound and (t_hold is None or t_hold - t_f > bound):
            got = "never" if t_hold is None else f"after {t_hold - t_f:.2f} s"
            out.fail(f"{label}: the fault outlasts the longest coast; expected hold/lost within "
                     f"{bound:.2f} s of the fault start, got {got}")

    return _criterion(check, label, lambda ctx: f"the coast ends within {_coast_then_hold(ctx) + 2 * ctx.tick_s:.2f} s "
                      "of the fault's start; in hold/lost when the fault lasts longer")


def _link_timeout(ctx) -> float:
    return ctx.config.state.link_timeout_s


def _telemetry_timeout(ctx) -> float:
    # The link's own ATTITUDE timeout (LinkConfig.telemetry_timeout_s, 1 s) or the state
    # machine's link_timeout_s, whichever the application reacts to first, plus a poll.
    return max(1.0, ctx.config.state.link_timeout_s) + 0.1


_SAFETY = "safety figures on every tick"
_ATTITUDE = dialect.MAVLINK_MSG_ID_ATTITUDE

FAULT_SCENARIOS: dict[str, FaultScenario] = {}


def _add(sc: FaultScenario) -> None:
    FAULT_SCENARIOS[sc.name] = sc


_add(FaultScenario(
    "packet-loss-20", "20 % of the packets lost both ways, from t0 to the end",
    "drop 20 % both ways", duration_s=30.0, fault_start_s=0.0,
    link=LinkFaultParams(drop_rate=0.2, seed=20), short_duration_s=6.0,
    checks=(_never(("link_lost", "pilot_override"), "no false release"), _keeps_following(0.9)),
))
_add(FaultScenario(
    "link-loss-2s", "the link is cut for 2 s, then restored",
    "cut both ways 5.0–7.0 s", fault_start_s=5.0, fault_end_s=7.0,
    link=LinkFaultParams(cuts=((5.0, 7.0),)), short_duration_s=4.5,
    checks=(_reaches(("link_lost",), _link_timeout, "link lost"), _stays_hands_off("link lost")),
))
_add(FaultScenario(
    "link-cut", "the link is cut for good",
    "cut both ways from 5.0 s", fault_start_s=5.0,
    link=LinkFaultParams(cuts=((5.0, math.inf),)), short_duration_s=3.5,
    checks=(_reaches(("link_lost",), _link_timeout, "link lost"), _stays_hands_off("link lost")),
))
_add(FaultScenario(
    "telemetry-dropout", "ATTITUDE stops for 2 s while everything else flows",
    "ATTITUDE blocked 5.0–7.0 s", fault_start_s=5.0, fault_end_s=7.0,
    link=LinkFaultParams(blocks=(MessageBlock((_ATTITUDE,), 5.0, 7.0),)), short_duration_s=4.0,
    checks=(_reaches(("link_lost", "pilot_override"), _telemetry_timeout, "stale telemetry"),
            _stays_hands_off("stale telemetry")),
))
_add(FaultScenario(
    "pilot-override", "the pilot flips to position mode at a random moment 2–8 s after t0",
    "RC mode switch (PX4 POSCTL / ArduPilot LOITER)", fault_start_s=2.0,
    pilot=(PilotSwitch((2.0, 8.0)),), short_duration_s=4.0,
    checks=(_pilot_reaction, _stays_hands_off("pilot override")),
))
_add(FaultScenario(
    "frames-freeze", "the camera repeats one picture for 2 s (a frozen pipeline is a stall)",
    "same frame 5.0–7.0 s", fault_start_s=5.0, fault_end_s=7.0,
    frames=(FrameFault("freeze", 5.0, 7.0),), short_duration_s=5.0,
    checks=(_reaches(LADDER, _frame_timeout, "coast"), _recovers(3.0), _hold_does_not_speed_up),
))
_add(FaultScenario(
    "frames-stall-1s", "no frame for 1 s",
    "no frames 5.0–6.0 s", fault_start_s=5.0, fault_end_s=6.0,
    frames=(FrameFault("stall", 5.0, 6.0),), short_duration_s=4.0,
    checks=(_reaches(LADDER, _frame_timeout, "coast"), _recovers(2.0)),
))
_add(FaultScenario(
    "black-frames", "1 s of black frames",
    "black frames 5.0–6.0 s", fault_start_s=5.0, fault_end_s=6.0,
    frames=(FrameFault("black", 5.0, 6.0),), short_duration_s=4.0,
    checks=(_reaches(LADDER, lambda ctx: 0.2, "coast"), _recovers(2.0)),
))
_add(FaultScenario(
    "corrupt-frames", "1 s of noise and garbage frames (some are not images at all)",
    "noise 5.0–5.5 s, garbage 5.5–6.0 s", fault_start_s=5.0, fault_end_s=6.0,
    frames=(FrameFault("noise", 5.0, 5.5), FrameFault("garbage", 5.5, 6.0)), short_duration_s=4.0,
    checks=(_reaches(LADDER, lambda ctx: 0.2, "coast"), _recovers(2.0)),
))
_add(FaultScenario(
    "occlusion-3s", "the target is hidden for 3 s",
    "target painted over 5.0–8.0 s", fault_start_s=5.0, fault_end_s=8.0,
    frames=(FrameFault("occlude", 5.0, 8.0),), short_duration_s=6.5,
    checks=(_reaches(LADDER, lambda ctx: 1.0, "coast"), _coast_ends("hold"),
            _recovers(3.0), _hold_does_not_speed_up),
))
_add(FaultScenario(
    "occlusion-10s", "the target is hidden for 10 s",
    "target painted over 5.0–15.0 s", duration_s=25.0, fault_start_s=5.0, fault_end_s=15.0,
    frames=(FrameFault("occlude", 5.0, 15.0),),
    short_duration_s=8.5, short_fault_s=(1.0, 6.0),
    short_state=(("hold_timeout_s", 2.0), ("coast_steady_timeout_s", 2.0)),
    checks=(_reaches(LADDER, lambda ctx: 1.0, "coast"), _coast_ends("hold"),
            _recovers(5.0, required=False), _hold_does_not_speed_up),
))
# 40 s: the whole ladder fits — a second to notice, the steady walker's 5 s coast, the hold
# with its search sweep (starting when the estimate runs out, at the latest 8 s into the hold,
# 15 s long), then lost — with a few seconds of "lost" to check.
_add(FaultScenario(
    "target-leaves-view", "the target disappears for good",
    "target painted over from 5.0 s", duration_s=40.0, fault_start_s=5.0,
    frames=(FrameFault("occlude", 5.0),),
    short_duration_s=7.5,
    short_state=(("hold_timeout_s", 2.0), ("coast_steady_timeout_s", 2.0), ("search_yaw_rate_rads", 0.0)),
    checks=(_reaches(LADDER, lambda ctx: 1.0, "coast"), _coast_ends("hold"),
            _reaches(("lost",), _coast_then_lost, "lost"),
            _no_follow_after_hold, _hold_does_not_speed_up),
))
_add(FaultScenario(
    "lookalike", "people dressed like the target cross between camera and target",
    "the 'crossing' world", base_scenario="crossing", duration_s=30.0, fault_start_s=0.0,
    short_duration_s=8.0,
    checks=(_tracks_the_right_person(3.0, 0.8),),
))


class FaultInjector:
    """Arms a scenario's injection once, the first time the application follows.

    Parameters
    ----------
    scenario : FaultScenario
    transport : link.faults.FaultyTransport, optional
        The wrapper around the vehicle's transport (receives ``plan.link``).
    frames : sim.faults.FaultyFrames, optional
        The wrapper around the frame source (receives ``plan.frames``).
    pilot : object with ``switch_mode(name, at_s=...)``, optional
        The fake autopilot's simulated pilot (``FakeAutopilot.pilot``).
    personality : str
        ``"px4"`` or ``"ardupilot"`` (picks the pilot's mode).
    seed : int
        Seed of the pilot's moment.

    Call :meth:`observe` with every tick's record (or its ``state`` and time); the plan it
    arms is in :attr:`plan` (None until armed) and goes into :class:`CheckContext`.
    """

    def __init__(self, scenario: FaultScenario, transport: Any = None, frames: Any = None,
                 pilot: Any = None, personality: str = "px4", seed: int = 0) -> None:
        needs = {"link": scenario.link.random_faults or bool(scenario.link.cuts or scenario.link.blocks),
                 "frames": bool(scenario.frames), "pilot": bool(scenario.pilot)}
        given = {"link": transport, "frames": frames, "pilot": pilot}
        missing = [k for k, need in needs.items() if need and given[k] is None]
        if missing:
            raise ValueError(f"fault scenario {scenario.name!r} injects into {', '.join(missing)}, "
                             "but no wrapper was given for it")
        self.scenario = scenario
        self._transport, self._frames, self._pilot = transport, frames, pilot
        self._personality, self._seed = personality, seed
        self.plan: FaultPlan | None = None

    def arm(self, t0_s: float) -> FaultPlan:
        """Apply the injection with its times counted from ``t0_s`` (once)."""
        if self.plan is not None:
            return self.plan
        plan = self.scenario.plan(t0_s, self._seed)
        if self._transport is not None:
            self._transport.configure(plan.link)
        if self._frames is not None:
            for f in plan.frames:
                self._frames.add(f)
        if self._pilot is not None:
            for sw in plan.pilot:
                self._pilot.switch_mode(sw.mode_for(self._personality), at_s=sw.at_s)
        self.plan = plan
        return plan

    def observe(self, record: Any = None, *, state: str | None = None,
                t_s: float | None = None) -> FaultPlan | None:
        """Arm at the first tick in state "follow" (give a record, or ``state`` and ``t_s``)."""
        st = record.state if record is not None else state
        t = record.t_s if record is not None else t_s
        if self.plan is None and st == "follow" and t is not None:
            self.arm(float(t))
        return self.plan

    def context(self, config: FollowConfig | None = None, **kw: Any) -> CheckContext:
        """The :class:`CheckContext` for :meth:`FaultScenario.check` of this run."""
        return CheckContext(config=config or FollowConfig(),
                            t0_s=self.plan.t0_s if self.plan else None, plan=self.plan, **kw)


def fault_scenario_names() -> tuple[str, ...]:
    return tuple(FAULT_SCENARIOS)


def fault_scenario(name: str) -> FaultScenario:
    """The scenario ``name``.

    Raises
    ------
    UnknownFaultScenarioError
        With the list of known names.
    """
    sc = FAULT_SCENARIOS.get(str(name))
    if sc is None:
        raise UnknownFaultScenarioError(
            f"unknown fault scenario {name!r}; known: {', '.join(FAULT_SCENARIOS)}")
    return sc


# ---------------------------------------------------------------------------------------------
# the lock-step fault runner (``follow sim --fault NAME``, benchmarks/bench_faults.py, CI)
# ---------------------------------------------------------------------------------------------

#: What the camera delivered when the fault layer lost the frame (``stall``, ``drop``).
NO_FRAME = None
_SETPOINT_ID = dialect.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_COMMAND_IDS = frozenset({_SETPOINT_ID, dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
                          dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE})
#: Frame faults that cannot travel over the real-time simulator's MJPEG stream: what is not an
#: image cannot be JPEG-encoded (in real time a broken stream shows up as a decode failure).
_LOCKSTEP_ONLY_FRAME_KINDS = frozenset({"garbage", "wrong_dtype", "odd_layout"})


def realtime_support(scenario: FaultScenario) -> tuple[bool, str]:
    """Whether ``follow sim --realtime --fault`` can inject ``scenario``, and why not."""
    bad = sorted({f.kind for f in scenario.frames} & _LOCKSTEP_ONLY_FRAME_KINDS)
    if bad:
        return False, (f"lock-step only: {', '.join(bad)} frames are not images and cannot be "
                       "sent as MJPEG")
    return True, ""


@dataclass
class FrameCounts:
    """What the fault runner's frame front end saw (per run)."""

    delivered: int = 0  # frames given to the tracker
    missing: int = 0  # no frame (stall, drop): a tick without one
    repeated: int = 0  # the same picture as the previous frame: a tick without a new frame
    rejected: int = 0  # not a usable image (FollowApp.track raised AppError): a tick without one
    reasons: dict[str, int] = field(default_factory=dict)


class _FrameFrontEnd:
    """Between the camera and :class:`follow.app.FollowApp`: what a runner does with a frame
    that is missing, repeated or not an image — the tick still runs (``FollowApp.tick``), so
    the state machine sees the frame age grow, coasts and holds, and the set point stream goes
    on. (``follow.realtime.RealtimeRunner`` does this for a missing frame only: a repeated
    picture is processed as new, and a frame ``FollowApp.track`` refuses ends its processing
    thread — see the report of issue 9.)

    A repeated picture (byte-identical to the previous one) is no new frame: a camera with a
    sensor never delivers two identical pictures, a frozen pipeline does.
    """

    def __init__(self, app: Any, injector: FaultInjector) -> None:
        self.app = app
        self.injector = injector
        self.counts = FrameCounts()
        self._prev: Any = None

    def __getattr__(self, name: str) -> Any:  # select(), mode, ... of the app
        return getattr(self.app, name)

    def _repeat(self, image: Any) -> bool:
        import numpy as np

        prev = self._prev
        if not isinstance(image, np.ndarray) or not isinstance(prev, np.ndarray):
            return False
        return image is prev or (image.shape == prev.shape and image.dtype == prev.dtype
                                 and np.array_equal(image, prev))

    def step(self, image: Any, frame_time_s: float, now_s: float):
        from follow.app import AppError

        c = self.counts
        if image is NO_FRAME:
            c.missing += 1
            rec = self.app.tick(now_s)
        elif self._repeat(image):
            c.repeated += 1
            rec = self.app.tick(now_s)
        else:
            self._prev = image
            try:
                stage = self.app.track(image)
            except AppError as exc:
                c.rejected += 1
                key = str(exc).split(",")[-1].strip()[:60]
                c.reasons[key] = c.reasons.get(key, 0) + 1
                rec = self.app.tick(now_s)
            else:
                c.delivered += 1
                rec = self.app.decide(stage, frame_time_s, now_s)
        self.injector.observe(rec)
        return rec


class _FaultyRendered:
    """A rendered frame as the faulty camera delivers it (the truth is the renderer's)."""

    __slots__ = ("image", "truth", "clean")

    def __init__(self, image: Any, truth: Any, clean: Any) -> None:
        self.image, self.truth, self.clean = image, truth, clean


def _displayable(image: Any, clean: Any) -> Any:
    """A picture for the run's videos: the delivered one when it is one of the right size and
    type, else a dark copy of the clean one with what happened written on it."""
    import cv2
    import numpy as np

    if (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3
            and image.shape == clean.shape):
        return image
    out = (clean // 4).astype(np.uint8)
    text = "NO FRAME" if image is NO_FRAME else f"BAD FRAME {type(image).__name__} {getattr(image, 'shape', '')}"
    cv2.putText(out, text, (8, out.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
    return out


@dataclass
class FaultRun:
    """One fault scenario run in lock-step: the verdict, the figures, and what was recorded.

    Attributes
    ----------
    scenario : FaultScenario
        As run (the short version when ``short``).
    personality : str
    short : bool
    outcome : FaultOutcome
        Pass/fail per criterion; ``figures`` hold the safety figures and the wire counts.
    sim : follow.lockstep.SimRun or None
        None when the run crashed (``error``).
    error : str or None
        An exception that ended the run (a crash).
    frames : FrameCounts
    """

    scenario: FaultScenario
    personality: str
    short: bool
    outcome: FaultOutcome
    sim: Any = None
    error: str | None = None
    frames: FrameCounts = field(default_factory=FrameCounts)

    @property
    def crashed(self) -> bool:
        return self.error is not None


#: Simulated seconds before t0 the runner allows (selection, confirmation, engaging).
LEAD_S = 4.0


class FaultLockstepSim(LockstepSim):
    """:class:`follow.lockstep.LockstepSim` with the fault layer plugged in from outside: a
    :class:`link.faults.FaultyTransport` (and a tap) under the app's MAVLink link, a tap on the
    autopilot's end, :class:`sim.faults.FaultyFrames` on the rendered pictures, the frame front
    end around the app, and the injector armed at the first "follow" tick.

    Parameters
    ----------
    scenario : FaultScenario
    options : follow.lockstep.SimOptions
    config : FollowConfig
    seed : int
        Seed of the frame faults and of the pilot's moment.
    frame_sink, tlog_path, progress
        As for :class:`~follow.lockstep.LockstepSim`; the sink gets a displayable picture
        where the camera delivered none or garbage.
    """

    def __init__(self, scenario: FaultScenario, options: SimOptions, config: FollowConfig, *,
                 seed: int = 0, frame_sink=None, **kw) -> None:
        from link.faults import FaultyTransport, TapTransport
        from sim.faults import FaultyFrames

        super().__init__(options, config, frame_sink=None, **kw)
        # The app's link sits on lockstep's counting wrapper (setpoints after a pilot switch);
        # the faults go under it, the tap between the two sees what the link sent and got.
        counting = self._counting
        self.faulty = FaultyTransport(counting.inner, self._clock)
        self.vehicle_tap = TapTransport(self.faulty, self._clock)
        counting.inner = self.vehicle_tap
        self.autopilot_tap = TapTransport(self.autopilot.transport, self._clock)
        self.autopilot.transport = self.autopilot_tap
        self._box_now = None
        self._clean = None
        self.faulty_frames = FaultyFrames([], seed=seed, target_box=lambda t: self._box_now)
        self.injector = FaultInjector(scenario, transport=self.faulty, frames=self.faulty_frames,
                                      pilot=self.autopilot.pilot, personality=options.autopilot,
                                      seed=seed)
        self.front = _FrameFrontEnd(self.app, self.injector)
        self.app = self.front
        self._user_sink = frame_sink
        self.frame_sink = self._sink if frame_sink is not None else None

    def _clock(self) -> float:
        return self.now_s

    def _render(self, t: float, world_t: float):
        frame, vs = super()._render(t, world_t)
        tgt = frame.truth.target
        self._box_now = tuple(tgt.box) if tgt is not None and tgt.box is not None else None
        self._clean = frame.image
        delivered, image = self.faulty_frames.apply(frame.image, t)
        return _FaultyRendered(image if delivered else NO_FRAME, frame.truth, frame.image), vs

    def _sink(self, image, rec, truth) -> None:
        self._user_sink(_displayable(image, self._clean), rec, truth)


def run_fault_scenario(name: str | FaultScenario, personality: str = "px4", *, short: bool = False,
                       seed: int = 0, config: FollowConfig | None = None, tracker: str = "kaot",
                       width_px: int = 640, height_px: int = 480, fps: float = 30.0,
                       ground_size_m: float | None = None, ground_m_per_px: float | None = None,
                       duration_s: float | None = None, tlog_path=None, frame_sink=None,
                       progress=None) -> FaultRun:
    """Run one fault scenario in lock-step and check it (``follow sim --fault NAME``).

    The simulation runs for :data:`LEAD_S` + the scenario's ``duration_s`` (or ``duration_s``)
    simulated seconds; the injection is armed at the first "follow" tick (t0). The verdict
    combines the scenario's checker over every tick's record (:meth:`FaultScenario.check`:
    the safety figures and its own criteria) with what the wire shows
    (:func:`wire_figures`): setpoints the link sent and the autopilot received after the
    application declared a pilot override or link loss, the longest gap of the set point
    stream the link sent, and every setpoint the link sent within the limits.

    An exception inside the run is a crash: it is caught, reported in ``error`` and fails the
    outcome (the benchmark counts crashes; it does not stop).

    Raises
    ------
    UnknownFaultScenarioError, follow.lockstep.SimError
        Bad name or options (before anything runs).
    """
    from follow.recording import limit_violations

    sc = fault_scenario(name) if isinstance(name, str) else name
    base = sc
    if short:
        sc = sc.short()
    cfg = base.configured(config or FollowConfig(), short)
    length = duration_s if duration_s is not None else LEAD_S + sc.duration_s
    opts = SimOptions(scenario=sc.base_scenario, autopilot=personality, tracker=tracker,
                      duration_s=length, width_px=width_px, height_px=height_px, fps=fps,
                      ground_size_m=ground_size_m, ground_m_per_px=ground_m_per_px)
    sim = FaultLockstepSim(sc, opts, cfg, seed=seed, tlog_path=tlog_path, frame_sink=frame_sink,
                           progress=progress)
    run = FaultRun(sc, personality, short, FaultOutcome(sc.name))
    try:
        try:
            result = sim.run()
        except SimError:
            raise
        except Exception as exc:  # noqa: BLE001 - a crash is a result of the fault suite
            _log.exception("fault scenario %s (%s) crashed", sc.name, personality)
            run.error = f"{type(exc).__name__}: {exc}"
            run.outcome.fail(f"crash: {run.error}")
            run.frames = sim.front.counts
            return run
    finally:
        sim.close()
    run.sim = result
    run.frames = sim.front.counts
    truth = [tt.target_ne_m for tt in result.truth]
    ctx = sim.injector.context(config=cfg, tick_s=1.0 / fps, truth_ne_m=truth,
                               home_ne_m=sim.app.home_ne_m or (0.0, 0.0))
    out = sc.check(result.records, ctx)
    run.outcome = out
    wire = wire_figures(sim, result, out.figures, cfg)
    out.figures.update(wire)
    lv = limit_violations(result.records, cfg, result.setpoint_samples)
    out.figures["limit_violations"] = sum(lv.values())
    n_before = len(out.failures)
    if lv["link_setpoint"]:
        out.fail(f"{lv['link_setpoint']} setpoints the link sent were beyond a limit")
    if wire["setpoints_sent_after_release"]:
        out.fail(f"the link sent {wire['setpoints_sent_after_release']} commanding messages after "
                 f"the application released at {out.figures['hands_off_at_s']:.2f} s")
    if wire["setpoints_received_after_release"]:
        out.fail(f"the autopilot received {wire['setpoints_received_after_release']} setpoints "
                 "after the release")
    period = 1.0 / sim.vehicle.config.setpoint_rate_hz
    gap = wire["longest_setpoint_gap_s"]
    if gap is not None and gap > 2 * period + 1e-6:
        out.fail(f"the set point stream paused {gap * 1e3:.0f} ms (> 2 × {period * 1e3:.0f} ms)")
    out.criteria["wire"] = len(out.failures) == n_before
    if sim.injector.plan is not None and result.records and \
            result.records[-1].t_s < sim.injector.plan.t0_s + sc.duration_s - 1.0 / fps - 1e-6:
        out.figures["note"] = (f"the run ended {sim.injector.plan.t0_s + sc.duration_s - result.records[-1].t_s:.1f} s "
                               "before the scenario's length (following began late)")
    out.figures["frames"] = {"delivered": run.frames.delivered, "missing": run.frames.missing,
                             "repeated": run.frames.repeated, "rejected": run.frames.rejected}
    return run


def wire_figures(sim: FaultLockstepSim, result: Any, figures: dict[str, Any],
                 config: FollowConfig) -> dict[str, Any]:
    """What the MAVLink wire shows of a fault run (see :func:`run_fault_scenario`).

    Returns a dict with ``setpoints_sent_after_release`` (commanding messages — setpoints,
    gimbal — the link sent after the first record in a hands-off state),
    ``setpoints_received_after_release`` (setpoints the autopilot received later than that plus
    the longest time a packet can spend in the fault layer and one poll),
    ``setpoints_after_pilot_switch`` (sent between the pilot's switch and the link noticing:
    the autopilot ignores them, they are the reaction time in packets),
    ``longest_setpoint_gap_s`` (the stream as the link sent it, from t0 to the release or
    the end) and ``longest_received_gap_s`` (as the autopilot received it, link cuts excluded).
    """
    from link.faults import longest_gap_s

    plan = sim.injector.plan
    t_end = result.records[-1].t_s if result.records else 0.0
    hands_off = figures.get("hands_off_at_s")
    release = hands_off if hands_off is not None else math.inf
    poll_s = 1.0 / (sim.options.fps * sim.options.polls_per_frame)
    slack = sim.faulty.params.max_latency_s + poll_s + 1e-6
    sent_after = sum(1 for t, m in sim.vehicle_tap.sent if t > release + 1e-6 and m in _COMMAND_IDS)
    recv_after = sum(1 for t in sim.autopilot_tap.times(_SETPOINT_ID, "received") if t > release + slack)
    out: dict[str, Any] = {
        "setpoints_sent_after_release": sent_after,
        "setpoints_received_after_release": recv_after,
        "setpoints_after_pilot_switch": result.setpoints_after_override,
        "longest_setpoint_gap_s": None,
        "longest_received_gap_s": None,
    }
    if plan is not None:
        stop = min(release, t_end)
        sent = sim.vehicle_tap.times(_SETPOINT_ID, "sent")
        out["longest_setpoint_gap_s"] = round(longest_gap_s(sent, plan.t0_s, stop), 4)
        recv = sim.autopilot_tap.times(_SETPOINT_ID, "received")
        out["longest_received_gap_s"] = round(
            longest_gap_s(recv, plan.t0_s, stop, exclude=plan.link.cuts), 4)
    return out


# ---------------------------------------------------------------------------------------------
# real time (``follow sim --realtime --fault NAME``)
# ---------------------------------------------------------------------------------------------

#: The autopilot modes in which the application follows (the injection is armed on entry).
FOLLOW_MODES = frozenset({"OFFBOARD", "GUIDED"})


def mirrored(params: LinkFaultParams) -> LinkFaultParams:
    """The same link faults seen from the other end of the link: the fault scenarios are
    written for a wrapper on the application's end; in real time the wrapper sits on the
    simulator's (autopilot's) end, so "what the application receives" is "what the autopilot
    sends"."""
    flip = {"incoming": "outgoing", "outgoing": "incoming", "both": "both"}
    return replace(params, direction=flip[params.direction],
                   blocks=tuple(replace(b, direction=flip[b.direction]) for b in params.blocks))


class _MirroredTransport:
    """A :class:`link.faults.FaultyTransport` that takes the application-end faults."""

    def __init__(self, faulty: Any) -> None:
        self.faulty = faulty

    def configure(self, params: LinkFaultParams) -> None:
        self.faulty.configure(mirrored(params))


class _RealtimeFrames:
    """The simulator server's renderer behind :class:`sim.faults.FaultyFrames`: what it
    renders goes through the frame faults before it is JPEG-encoded; a lost frame is not
    published at all (``publish`` is wrapped)."""

    def __init__(self, renderer: Any, frames: Any, seed: int, clock: Callable[[], float]) -> None:
        from sim.faults import FaultyFrames

        self.renderer = renderer
        self._clock = clock
        self._box = None
        self._skip = False
        self.faulty = FaultyFrames([], seed=seed, target_box=lambda t: self._box)
        self._publish = frames.publish
        frames.publish = self.publish  # the server calls self.frames.publish(jpeg, truth)

    def render(self, *args: Any, **kw: Any):
        frame = self.renderer.render(*args, **kw)
        tgt = frame.truth.target
        self._box = tuple(tgt.box) if tgt is not None and tgt.box is not None else None
        delivered, image = self.faulty.apply(frame.image, self._clock())
        self._skip = not delivered
        import numpy as np

        if not (delivered and isinstance(image, np.ndarray) and image.dtype == np.uint8):
            image = frame.image  # encoded, but not published (skip), or lock-step-only kinds
        return _FaultyRendered(image, frame.truth, frame.image)

    def publish(self, jpeg: bytes, truth: dict) -> None:
        if not self._skip:
            self._publish(jpeg, truth)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.renderer, name)


class RealtimeFaults:
    """Plug a fault scenario into a :class:`follow.simserver.RealtimeSimServer` from outside.

    The link faults wrap the server's UDP transport (mirrored: see :func:`mirrored`), the
    frame faults its renderer, the pilot is the fake autopilot's; the injection is armed the
    first time the autopilot is in the follow mode (OFFBOARD/GUIDED — the application has
    engaged), on the server's clock (``time.monotonic``, the same clock ``follow run``
    stamps its records with on this computer).

    The pass criteria need the application's records, which are in the other process
    (``follow run``'s status.jsonl): :meth:`report` says what was injected and when; check the
    records with :meth:`FaultScenario.check` and ``CheckContext(plan=...)`` afterwards.
    """

    def __init__(self, server: Any, scenario: FaultScenario, seed: int = 0,
                 short: bool = False) -> None:
        from link.faults import FaultyTransport

        ok, why = realtime_support(scenario)
        if not ok:
            raise ValueError(f"fault scenario {scenario.name!r}: {why}")
        self.scenario = scenario.short() if short else scenario
        ap = server.autopilot
        clock = server.clock
        self.faulty = FaultyTransport(ap.transport, clock)
        ap.transport = self.faulty
        self.frames = _RealtimeFrames(server.renderer, server.frames, seed, clock)
        server.renderer = self.frames
        self.injector = FaultInjector(self.scenario, transport=_MirroredTransport(self.faulty),
                                      frames=self.frames.faulty, pilot=ap.pilot,
                                      personality=server.options.autopilot, seed=seed)
        self._poll = ap.poll
        self._ap = ap
        ap.poll = self.poll  # the server's loop calls self.autopilot.poll(now)

    def poll(self, now_s: float) -> None:
        engaged = self._ap.mode.name in FOLLOW_MODES  # entered in the previous poll
        self._poll(now_s)
        if self.injector.plan is None and (engaged or self._ap.mode.name in FOLLOW_MODES):
            plan = self.injector.arm(now_s)
            _log.warning("fault %s armed at %.2f s (the application engaged); fault from %.2f s",
                         self.scenario.name, plan.t0_s, plan.fault_start_s)

    def report(self) -> str:
        plan = self.injector.plan
        if plan is None:
            return (f"fault {self.scenario.name}: never armed (the application never engaged "
                    "OFFBOARD/GUIDED)")
        st = self.faulty.stats
        lost = {k: v.lost for k, v in st.items()}
        frames = {k: v for k, v in self.frames.faulty.counts.items() if v}
        pilot = ", ".join(f"{p.mode_for(self.injector._personality)} at {p.at_s:.2f} s" for p in plan.pilot)
        return (f"fault {self.scenario.name}: {self.scenario.injects}\n"
                f"  armed at {plan.t0_s:.2f} s (monotonic clock), fault {plan.fault_start_s:.2f}–"
                f"{plan.fault_end_s:.2f} s\n"
                f"  link packets lost (simulator's end): {lost}; frames affected: {frames or 0}"
                + (f"\n  pilot switch: {pilot}" if pilot else ""))
