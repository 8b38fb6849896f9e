"""MAVLink command protocol (COMMAND_LONG → COMMAND_ACK), sans-I/O.

A command is submitted as a :class:`PendingCommand` handle; :meth:`CommandSender.due` returns
what has to go on the wire now (first sends and retries), :meth:`CommandSender.handle_ack`
resolves a handle from an ACK. Nothing blocks: the application polls and then reads the handle
(``done``, ``ok``, ``error``, or :meth:`PendingCommand.result_or_raise`).

Protocol rules followed [devguide services/command.md; MAVSDK mavlink_command_sender.cpp]:

* An ACK belongs to a command when its ``command`` matches, it comes from the component the
  command was sent to (any component of that system if sent to component 0), and its
  ``target_system``/``target_component`` are ours or 0.
* No ACK within ``timeout_s`` → resend with ``confirmation`` incremented, up to ``retries``
  times; then the handle fails with :class:`~link.errors.CommandTimeout`.
* ``MAV_RESULT_IN_PROGRESS`` stops the resends and waits up to ``in_progress_timeout_s`` for the
  final ACK.
* At most one command of a kind per target is on the wire at a time (its ACK would be
  ambiguous): a second one waits, QUEUED, until the first is resolved, then goes out.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from link.errors import (
    CommandCancelled,
    CommandError,
    CommandTimeout,
    refusal_for_result,
)
from link.mavlink import Message, dialect

__all__ = ["CommandSender", "CommandState", "PendingCommand", "command_name"]

_log = logging.getLogger(__name__)

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5


def command_name(command: int) -> str:
    """``"MAV_CMD_…"`` name of a command number (``"MAV_CMD_<n>"`` if unknown)."""
    entry = dialect.enums["MAV_CMD"].get(int(command))
    return entry.name if entry is not None else f"MAV_CMD_{int(command)}"


class CommandState(enum.Enum):
    """Where a command is in its life."""

    QUEUED = "queued"  # submitted, not yet on the wire (goes out at the next poll)
    WAITING = "waiting"  # sent, waiting for the ACK
    IN_PROGRESS = "in_progress"  # ACKed IN_PROGRESS, waiting for the final ACK
    ACCEPTED = "accepted"
    REFUSED = "refused"
    TIMED_OUT = "timed_out"
    CANCELLED = "cancelled"  # withdrawn locally before it completed


_DONE = {
    CommandState.ACCEPTED,
    CommandState.REFUSED,
    CommandState.TIMED_OUT,
    CommandState.CANCELLED,
}


@dataclass
class PendingCommand:
    """Handle of one command. Read it after ``poll``; it is resolved by the link.

    Attributes
    ----------
    command : int
        MAV_CMD number.
    name : str
        MAV_CMD name.
    target_system, target_component : int
        Where it was sent.
    params : tuple of 7 float
        param1..param7.
    state : CommandState
    result : int or None
        The final MAV_RESULT (None until an ACK arrives).
    progress : int
        Last IN_PROGRESS percentage (0–100, 255 unknown).
    error : CommandError or None
        Why it did not succeed (a :class:`~link.errors.CommandRefused` subclass carrying the
        MAV_RESULT, :class:`~link.errors.CommandTimeout`, or
        :class:`~link.errors.CommandCancelled`).
    attempts : int
        How many times it went on the wire.
    submitted_s, done_s : float
        Link-clock times of submission and resolution (``done_s`` NaN until done).
    """

    command: int
    name: str
    target_system: int
    target_component: int
    params: tuple[float, float, float, float, float, float, float]
    timeout_s: float
    retries: int
    in_progress_timeout_s: float
    submitted_s: float
    state: CommandState = CommandState.QUEUED
    result: int | None = None
    result_param2: int = 0
    progress: int = 0
    error: CommandError | None = None
    attempts: int = 0
    done_s: float = math.nan
    deadline_s: float = math.inf

    @property
    def done(self) -> bool:
        """True once accepted, refused, timed out or cancelled."""
        return self.state in _DONE

    @property
    def ok(self) -> bool:
        """True once ACCEPTED."""
        return self.state is CommandState.ACCEPTED

    def result_or_raise(self) -> bool:
        """True if accepted, False while still pending; raises the error if it failed."""
        if self.error is not None:
            raise self.error
        return self.ok

    def __hash__(self) -> int:
        return id(self)

    def __eq__(self, other: object) -> bool:
        return self is other


class CommandSender:
    """Sends commands and matches their ACKs (one instance per local source component).

    Parameters
    ----------
    system_id, component_id : callables returning int
        Our own ids (read at use: the system id is adopted from the vehicle after start-up).
    """

    def __init__(self, system_id: Callable[[], int], component_id: int) -> None:
        self._system_id = system_id
        self._component_id = int(component_id)
        self._pending: list[PendingCommand] = []
        self._on_done: dict[int, list[Callable[[PendingCommand], None]]] = {}

    @property
    def pending(self) -> tuple[PendingCommand, ...]:
        return tuple(self._pending)

    def submit(
        self,
        command: int,
        params: tuple[float, ...],
        target_system: int,
        target_component: int,
        now_s: float,
        timeout_s: float,
        retries: int,
        in_progress_timeout_s: float = 10.0,
        on_done: Callable[[PendingCommand], None] | None = None,
    ) -> PendingCommand:
        """Queue a COMMAND_LONG; it is sent by the next :meth:`due` (after any earlier command of
        the same kind to the same target has been resolved).

        Raises
        ------
        ValueError
            More than 7 params.
        """
        if len(params) > 7:
            raise ValueError(f"a command has at most 7 params, got {len(params)}")
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        name = command_name(command)
        pc = PendingCommand(
            command=int(command),
            name=name,
            target_system=int(target_system),
            target_component=int(target_component),
            params=p,  # type: ignore[arg-type]
            timeout_s=float(timeout_s),
            retries=int(retries),
            in_progress_timeout_s=float(in_progress_timeout_s),
            submitted_s=float(now_s),
        )
        self._pending.append(pc)
        if on_done is not None:
            self._on_done[id(pc)] = [on_done]
        return pc

    def due(self, now_s: float) -> list[Message]:
        """COMMAND_LONG messages to send now; resolves commands whose time is up."""
        out: list[Message] = []
        busy: set[tuple[int, int, int]] = set()
        for pc in list(self._pending):
            key = (pc.command, pc.target_system, pc.target_component)
            if pc.state is CommandState.QUEUED and key in busy:
                continue  # an earlier command of this kind to this target is still on the wire
            busy.add(key)
            if pc.state is CommandState.QUEUED or (
                pc.state is CommandState.WAITING and now_s >= pc.deadline_s
            ):
                if pc.attempts > pc.retries:
                    self._finish(
                        pc,
                        CommandState.TIMED_OUT,
                        now_s,
                        CommandTimeout(pc.command, pc.name, pc.attempts, pc.timeout_s),
                    )
                    continue
                out.append(
                    dialect.MAVLink_command_long_message(
                        pc.target_system,
                        pc.target_component,
                        pc.command,
                        min(pc.attempts, 255),  # confirmation: 0 first, +1 per retry
                        *pc.params,
                    )
                )
                if pc.attempts:
                    _log.info("%s: no ACK, retry %d", pc.name, pc.attempts)
                pc.attempts += 1
                pc.state = CommandState.WAITING
                pc.deadline_s = now_s + pc.timeout_s
            elif pc.state is CommandState.IN_PROGRESS and now_s >= pc.deadline_s:
                self._finish(
                    pc,
                    CommandState.TIMED_OUT,
                    now_s,
                    CommandTimeout(pc.command, pc.name, pc.attempts, pc.in_progress_timeout_s),
                )
        return out

    def handle_ack(self, msg: Message, now_s: float) -> PendingCommand | None:
        """Resolve the command this COMMAND_ACK answers (None if it answers none of ours)."""
        if msg.target_system not in (0, self._system_id()) or msg.target_component not in (
            0,
            self._component_id,
        ):
            return None
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        for pc in self._pending:
            if pc.command != msg.command or pc.state is CommandState.QUEUED:
                continue
            if pc.target_system not in (0, src_sys):
                continue
            if pc.target_component not in (0, src_comp):
                continue
            if msg.result == MAV_RESULT_IN_PROGRESS:
                pc.state = CommandState.IN_PROGRESS
                pc.progress = int(msg.progress)
                pc.deadline_s = now_s + pc.in_progress_timeout_s
                return pc
            pc.result = int(msg.result)
            pc.result_param2 = int(msg.result_param2)
            if msg.result == MAV_RESULT_ACCEPTED:
                self._finish(pc, CommandState.ACCEPTED, now_s, None)
            else:
                err = refusal_for_result(pc.command, pc.name, msg.result, msg.result_param2)
                _log.warning("%s", err)
                self._finish(pc, CommandState.REFUSED, now_s, err)
            return pc
        return None

    def cancel(self, pc: PendingCommand, now_s: float, reason: str) -> None:
        """Withdraw a command that has not completed (its handle fails with CommandCancelled)."""
        if pc in self._pending:
            err = CommandCancelled(pc.command, pc.name, 6, 0, f"cancelled locally: {reason}")
            self._finish(pc, CommandState.CANCELLED, now_s, err)

    def _finish(
        self, pc: PendingCommand, state: CommandState, now_s: float, error: CommandError | None
    ) -> None:
        pc.state = state
        pc.error = error
        pc.done_s = now_s
        if pc in self._pending:
            self._pending.remove(pc)
        for callback in self._on_done.pop(id(pc), []):
            callback(pc)
