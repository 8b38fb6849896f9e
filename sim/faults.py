"""Faults of the simulated world: a frame source that misbehaves, and a lock-step rig that
runs the link (``link.vehicle.Vehicle``) against the fake autopilot through a faulty link.

Frame faults
    :class:`FaultyFrames` wraps any iterator of ``(frame, time_s)`` and, inside each
    :class:`FrameFault`'s time window, freezes the picture, drops frames, stalls, delivers
    black, noise, garbage, odd-sized or wrongly typed frames, or hides the target (occlusion)
    — what a camera, a capture card or a video decoder does on a bad day. Seeded; driven by
    the frames' own times.
Link rig
    :class:`LinkRig` connects a :class:`~link.vehicle.Vehicle` and a
    :class:`~sim.autopilot.FakeAutopilot` (PX4 or ArduPilot personality) over an in-memory pair
    with a :class:`~link.faults.FaultyTransport` on the vehicle's end and
    :class:`~link.faults.TapTransport` on both, steps them in lock-step and records what the
    link decided and when (state changes, what was sent after a release). Tests and
    ``benchmarks/bench_faults.py`` use it; the follow application's runner can use the same
    wrappers on its own transports.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from link.faults import FaultyTransport, LinkFaultParams, TapTransport, longest_gap_s
from link.mavlink import dialect
from link.modes import Autopilot
from link.transport import memory_pair
from link.vehicle import FollowState, LinkConfig, ReleaseReason, Vehicle, VelocityNed
from sim.autopilot import FakeAutopilot

__all__ = [
    "FRAME_FAULT_KINDS",
    "FaultyFrames",
    "FrameFault",
    "LinkRig",
    "RigEvent",
    "occlude_box",
]

_log = logging.getLogger(__name__)

#: Every kind of frame fault, with what it does inside its window.
FRAME_FAULT_KINDS: dict[str, str] = {
    "freeze": "the last good picture again and again, with new times (a frozen camera)",
    "drop": "frames lost at random (probability `rate`)",
    "stall": "no frame at all (the source delivers nothing in the window)",
    "black": "all-black frames of the right size",
    "noise": "uniform random noise of the right size and type",
    "garbage": "things that are not images: empty, 1-D, 4-D arrays, a list, bytes, None",
    "odd_size": "frames of another size (cropped to odd sizes, halved, 1×1)",
    "wrong_dtype": "the picture as float32, float64 with NaN, uint16, int8, bool",
    "odd_layout": "the right size in an unusual memory layout or colour kind: mirrored view "
                  "(negative strides), Fortran order, read-only, gray H×W, BGRA H×W×4",
    "occlude": "the target's box (from `target_box(t)`) painted over with background from beside "
               "it, from a different place in every frame",
}


@dataclass(frozen=True)
class FrameFault:
    """One frame fault in a time window of the frames' own clock.

    Attributes
    ----------
    kind : str
        One of :data:`FRAME_FAULT_KINDS`.
    start_s, end_s : float
        Window ``start_s <= t < end_s`` (s); ``end_s`` may be inf.
    rate : float
        Probability (0..1) that a frame inside the window is affected (default 1: every one).
    """

    kind: str
    start_s: float
    end_s: float = math.inf
    rate: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in FRAME_FAULT_KINDS:
            raise ValueError(f"unknown frame fault {self.kind!r}; known: {', '.join(FRAME_FAULT_KINDS)}")
        if not (math.isfinite(self.start_s) and self.end_s > self.start_s):
            raise ValueError(f"frame fault window must be a finite start before the end, got "
                             f"{self.start_s}..{self.end_s}")
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"frame fault rate must be 0..1, got {self.rate}")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def shifted(self, dt_s: float) -> FrameFault:
        return FrameFault(self.kind, self.start_s + dt_s, self.end_s + dt_s, self.rate)


def occlude_box(frame: np.ndarray, box: tuple[float, float, float, float] | Any,
                pad_frac: float = 0.25, rng: random.Random | None = None) -> np.ndarray:
    """A copy of ``frame`` with ``box`` (x, y, w, h px, padded by ``pad_frac``) painted over with
    a same-sized patch of the image beside it — an occluder that looks like the background
    rather than a tell-tale black rectangle.

    With ``rng`` the patch comes from a random side and distance (1–2 box sizes) in every frame,
    so that the painted area never shows a steady texture that moves with the target (a tracker
    would happily lock on to that and report the "occluder" with high confidence). Without it,
    the patch to the left (else right, else flat grey) is used.
    """
    out = frame.copy()
    rows, cols = frame.shape[:2]
    x, y, w, h = (float(v) for v in (box.as_tuple() if hasattr(box, "as_tuple") else box))
    px, py = w * pad_frac, h * pad_frac
    x0, y0 = max(int(math.floor(x - px)), 0), max(int(math.floor(y - py)), 0)
    x1, y1 = min(int(math.ceil(x + w + px)), cols), min(int(math.ceil(y + h + py)), rows)
    if x1 <= x0 or y1 <= y0:
        return out
    bw, bh = x1 - x0, y1 - y0
    offsets = [(-bw, 0), (bw, 0), (0, -bh), (0, bh)]
    if rng is not None:
        rng.shuffle(offsets)
        scale = rng.uniform(1.0, 2.0)
        offsets = [(int(dx * scale), int(dy * scale)) for dx, dy in offsets] + offsets
    for dx, dy in offsets:
        sx, sy = x0 + dx, y0 + dy
        if 0 <= sx and sx + bw <= cols and 0 <= sy and sy + bh <= rows:
            out[y0:y1, x0:x1] = frame[sy:sy + bh, sx:sx + bw]
            return out
    out[y0:y1, x0:x1] = 128
    return out


class FaultyFrames:
    """Wraps an iterator of ``(frame, time_s)`` and injects :class:`FrameFault` s.

    Parameters
    ----------
    source : iterable of (ndarray, float)
        Frames (uint8 H×W×3 BGR or H×W) with their capture times (s). Items may carry more
        fields after the time (e.g. ground-truth boxes); they are passed through unchanged.
    faults : iterable of FrameFault
        The faults; where windows overlap, the first listed fault that fires wins.
    seed : int
        Seed of the random choices (which frames a ``rate`` < 1 hits, noise, garbage kind).
    target_box : callable (time_s) -> (x, y, w, h) or None, optional
        Where the target is at a time — needed by ``occlude``.

    Attributes
    ----------
    counts : dict of str to int
        Frames affected per fault kind (dropped and stalled frames included).
    delivered : int
        Items yielded.
    """

    def __init__(self, source: Iterable[tuple[Any, ...]], faults: Iterable[FrameFault] = (),
                 seed: int = 0,
                 target_box: Callable[[float], Any] | None = None) -> None:
        self._source = source
        self.faults = list(faults)
        for f in self.faults:
            if not isinstance(f, FrameFault):
                raise TypeError(f"faults must be FrameFault, got {f!r}")
        if any(f.kind == "occlude" for f in self.faults) and target_box is None:
            raise ValueError("an 'occlude' frame fault needs target_box(t) -> box")
        self._rng = random.Random(seed)
        self._np_rng = np.random.default_rng(seed)
        self._target_box = target_box
        self._last_good: np.ndarray | None = None
        self.counts: dict[str, int] = {k: 0 for k in FRAME_FAULT_KINDS}
        self.delivered = 0

    def add(self, fault: FrameFault) -> None:
        """Schedule one more fault (e.g. once the runner knows when following began)."""
        if not isinstance(fault, FrameFault):
            raise TypeError(f"expected FrameFault, got {fault!r}")
        if fault.kind == "occlude" and self._target_box is None:
            raise ValueError("an 'occlude' frame fault needs target_box(t) -> box")
        self.faults.append(fault)

    def __iter__(self) -> Iterator[tuple[Any, ...]]:
        for item in self._source:
            t_s = float(item[1])
            delivered, out = self.apply(item[0], t_s)
            if delivered:
                yield (out, t_s, *item[2:])

    def apply(self, frame: Any, t_s: float) -> tuple[bool, Any]:
        """One frame through the faults, for a runner that pulls frames one at a time.

        Returns
        -------
        delivered : bool
            False when the frame is lost (``drop``, ``stall``).
        frame : object
            What the camera delivers instead (the frame itself when no fault fires).
        """
        fault = self._firing(float(t_s))
        if fault is None:
            if isinstance(frame, np.ndarray):
                self._last_good = frame
            self.delivered += 1
            return True, frame
        self.counts[fault.kind] += 1
        if fault.kind in ("drop", "stall"):
            return False, None
        self.delivered += 1
        return True, self._apply(fault.kind, frame, float(t_s))

    def _firing(self, t_s: float) -> FrameFault | None:
        for f in self.faults:
            if f.active(t_s) and (f.rate >= 1.0 or self._rng.random() < f.rate):
                return f
        return None

    def _apply(self, kind: str, frame: Any, t_s: float) -> Any:
        if not isinstance(frame, np.ndarray):
            return frame
        if kind == "freeze":
            if self._last_good is None:
                self._last_good = frame
            return self._last_good
        if kind == "black":
            return np.zeros_like(frame)
        if kind == "noise":
            return self._np_rng.integers(0, 256, frame.shape, dtype=np.uint8)
        if kind == "garbage":
            options: list[Any] = [
                np.zeros((0, 0, 3), np.uint8),
                frame.reshape(-1)[:1000].copy(),
                frame[None, ...].copy(),
                frame[:2, :2].tolist(),
                bytes(frame.reshape(-1)[:64]),
                None,
            ]
            return options[self._rng.randrange(len(options))]
        if kind == "odd_size":
            rows, cols = frame.shape[:2]
            options = [
                frame[: max(rows - 1, 1), : max(cols - 3, 1)],
                frame[::2, ::2],
                frame[:1, :1],
                np.ascontiguousarray(np.swapaxes(frame, 0, 1)),
            ]
            return options[self._rng.randrange(len(options))]
        if kind == "wrong_dtype":
            f64 = frame.astype(np.float64)
            f64.flat[0] = np.nan
            options = [frame.astype(np.float32), f64, frame.astype(np.uint16) * 257,
                       frame.astype(np.int8), frame > 127]
            return options[self._rng.randrange(len(options))]
        if kind == "odd_layout":
            ro = frame.copy()
            ro.flags.writeable = False
            options = [frame[:, ::-1], np.asfortranarray(frame), ro]
            if frame.ndim == 3:
                options += [np.ascontiguousarray(frame[:, :, 1]),
                            np.concatenate([frame, np.full(frame.shape[:2] + (1,), 255, np.uint8)], axis=2)]
            return options[self._rng.randrange(len(options))]
        if kind == "occlude":
            box = self._target_box(t_s) if self._target_box is not None else None
            return frame if box is None else occlude_box(frame, box, rng=self._rng)
        raise AssertionError(kind)  # pragma: no cover - kinds are validated


# ---------------------------------------------------------------------------------------------
# The link rig
# ---------------------------------------------------------------------------------------------

_SETPOINT = dialect.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_COMMANDING = (FollowState.PRE_STREAM, FollowState.ENGAGING, FollowState.FOLLOWING)
#: Messages that command the vehicle (what must never be sent after a release).
COMMAND_MESSAGE_IDS = frozenset({
    _SETPOINT,
    dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW,
    dialect.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE,
})


@dataclass(frozen=True)
class RigEvent:
    """A change of the link's follow state seen by the rig."""

    t_s: float
    state: FollowState
    reason: ReleaseReason
    detail: str


@dataclass
class LinkRig:
    """A Vehicle and a FakeAutopilot in lock-step over a faulty in-memory link.

    Parameters
    ----------
    personality : str
        ``"px4"`` or ``"ardupilot"``.
    faults : LinkFaultParams
        Faults from the start (use :meth:`inject` to start them later).
    link_config : LinkConfig, optional
    dt_s : float
        Poll period of both ends (s).
    frame_period_s : float
        How often the "application" calls ``command_velocity`` (s).

    Attributes
    ----------
    vehicle, autopilot, faulty : the parts; ``vehicle_tap`` sees what the link sends (before
        the faults) and receives (after them); ``autopilot_tap`` what the autopilot receives.
    events : list of RigEvent
    errors : list of (t_s, exception)
        Exceptions raised by either end (only with ``catch=True`` in :meth:`run`).
    """

    personality: str = "px4"
    faults: LinkFaultParams = field(default_factory=LinkFaultParams)
    link_config: LinkConfig | None = None
    dt_s: float = 0.01
    frame_period_s: float = 1.0 / 30.0

    def __post_init__(self) -> None:
        self.t = 0.0
        v_end, ap_end = memory_pair()
        self.faulty = FaultyTransport(v_end, self.clock, self.faults)
        self.vehicle_tap = TapTransport(self.faulty, self.clock)
        self.vehicle = Vehicle(self.vehicle_tap, self.link_config or LinkConfig())
        self.autopilot_tap = TapTransport(ap_end, self.clock)
        self.autopilot = FakeAutopilot(self.personality, transport=self.autopilot_tap)
        self.velocity: VelocityNed | None = None
        self.yaw_rate_rads = 0.0
        self.events: list[RigEvent] = []
        self.errors: list[tuple[float, BaseException]] = []
        self._next_frame_s = 0.0
        self._last_state = self.vehicle.follow_state
        self.hooks: list[Callable[[LinkRig], None]] = []

    def clock(self) -> float:
        return self.t

    # -- driving --------------------------------------------------------------------------------
    def step(self, catch: bool = False) -> None:
        """One lock-step tick: autopilot, vehicle, application command, hooks; then t += dt."""
        try:
            self.autopilot.poll(self.t)
            self.vehicle.poll(self.t)
            if self.velocity is not None and self.t >= self._next_frame_s:
                self.vehicle.command_velocity(self.velocity, self.yaw_rate_rads, self.t)
                self._next_frame_s += self.frame_period_s
            for hook in self.hooks:
                hook(self)
        except Exception as exc:
            if not catch:
                raise
            self.errors.append((self.t, exc))
            _log.exception("rig: exception at t=%.3f", self.t)
        state = self.vehicle.follow_state
        if state is not self._last_state:
            self.events.append(RigEvent(self.t, state, self.vehicle.release_reason,
                                        self.vehicle.release_detail))
            self._last_state = state
        self.t = round(self.t + self.dt_s, 9)

    def run(self, duration_s: float, catch: bool = False,
            until: Callable[[LinkRig], bool] | None = None) -> LinkRig:
        """Step for ``duration_s`` (or until ``until(rig)`` is true)."""
        end = self.t + duration_s
        while self.t < end - 1e-9:
            self.step(catch)
            if until is not None and until(self):
                break
        return self

    def inject(self, faults: LinkFaultParams, relative: bool = True) -> None:
        """Start ``faults`` now; with ``relative`` their cut/block times count from now."""
        self.faulty.configure(faults.shifted(self.t) if relative else faults)

    # -- a session ------------------------------------------------------------------------------
    def command(self, submit: Callable[[], Any], timeout_s: float = 10.0, tries: int = 3) -> Any:
        """Submit a command and run until it is done; resubmit (as an application would)
        after a timeout, up to ``tries`` times. Returns the last handle."""
        pc = None
        for _ in range(tries):
            pc = submit()
            self.run(timeout_s, until=lambda r, pc=pc: pc.done)
            if pc.ok or (pc.done and pc.state.value == "refused"):
                return pc
        return pc

    def take_off(self, alt_m: float = 5.0, timeout_s: float = 15.0) -> bool:
        """Connect, arm and climb to ``alt_m`` (ArduPilot: GUIDED first). True when airborne."""
        self.run(1.0, until=lambda r: r.vehicle.autopilot is not None)
        self.run(0.5)
        v = self.vehicle
        if v.autopilot is None:
            return False
        if v.autopilot is Autopilot.ARDUPILOT:
            self.command(lambda: v.set_mode("GUIDED"))
        self.command(v.arm)
        self.command(lambda: v.takeoff(alt_m))
        self.run(timeout_s, until=lambda r: r.autopilot.vehicle.height_m > alt_m - 0.3)
        # PX4 leaves AUTO.TAKEOFF for Hold once there; engage only after that settles.
        self.run(timeout_s, until=lambda r: r.vehicle.telemetry.mode is not None
                 and r.vehicle.telemetry.mode.name != "AUTO.TAKEOFF")
        self.run(0.5)
        return self.autopilot.vehicle.height_m > alt_m - 0.5

    def engage(self, velocity: VelocityNed | None = None, timeout_s: float = 8.0) -> bool:
        """Command ``velocity`` every frame and request the follow mode. True when following."""
        self.velocity = velocity if velocity is not None else VelocityNed(0.5, 0.0, 0.0)
        self.vehicle.request_follow_mode()
        self.run(timeout_s, until=lambda r: r.vehicle.follow_state is FollowState.FOLLOWING
                 or not r.vehicle.commanding)
        return self.vehicle.follow_state is FollowState.FOLLOWING

    # -- what happened --------------------------------------------------------------------------
    def first_event(self, state: FollowState, after_s: float = -math.inf) -> RigEvent | None:
        return next((e for e in self.events if e.state is state and e.t_s >= after_s), None)

    def setpoints_sent(self) -> list[float]:
        """Times at which the link handed a setpoint to its transport."""
        return self.vehicle_tap.times(_SETPOINT, "sent")

    def setpoints_received(self) -> list[float]:
        """Times at which the autopilot received a valid setpoint."""
        return self.autopilot_tap.times(_SETPOINT, "received")

    def commands_sent_after(self, t_s: float) -> int:
        """Commanding messages (setpoints, gimbal) the link sent after ``t_s``."""
        return sum(1 for t, m in self.vehicle_tap.sent if t > t_s and m in COMMAND_MESSAGE_IDS)

    def mode_requests_sent_after(self, t_s: float) -> int:
        """MAV_CMD_DO_SET_MODE commands the link sent after ``t_s`` (a re-take of control)."""
        return sum(1 for t, cmd, _p in self.vehicle_tap.sent_commands
                   if t > t_s and cmd == dialect.MAV_CMD_DO_SET_MODE)

    def longest_sent_gap_s(self, start_s: float, end_s: float) -> float:
        return longest_gap_s(self.setpoints_sent(), start_s, end_s)

    def longest_received_gap_s(self, start_s: float, end_s: float,
                               exclude: Iterable[tuple[float, float]] = ()) -> float:
        return longest_gap_s(self.setpoints_received(), start_s, end_s, exclude)
