"""Typed errors of the link layer.

Every refusal of a command by the autopilot becomes a :class:`CommandRefused` subclass that
carries the ``MAV_RESULT`` it was answered with; timeouts, connection problems and calls that
cannot be honoured yet have their own types, so that the application can tell them apart.
"""

from __future__ import annotations

__all__ = [
    "BadConnectionStringError",
    "BadSetpointError",
    "CommandCancelled",
    "CommandDenied",
    "CommandError",
    "CommandFailed",
    "CommandRefused",
    "CommandTemporarilyRejected",
    "CommandTimeout",
    "CommandUnsupported",
    "LinkConfigError",
    "LinkConnectionError",
    "LinkError",
    "NotConnectedError",
    "NotReadyError",
    "TlogFormatError",
    "refusal_for_result",
]

# MAV_RESULT [common.xml]
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}


class LinkError(Exception):
    """Base class of every error raised by the link layer."""


class BadConnectionStringError(LinkError, ValueError):
    """A connection string that is not one of the spellings pymavlink/MAVProxy accept."""


class LinkConfigError(LinkError, ValueError):
    """A link or camera setting with the wrong type or outside its range; the message names the
    setting (``LinkConfig.setpoint_rate_hz``, ``camera.resolution_px``...)."""


class LinkConnectionError(LinkError, OSError):
    """The transport could not be opened (port in use, device missing, connection refused)."""


class NotConnectedError(LinkError):
    """No autopilot heartbeat has been seen yet (or the link has been lost)."""


class NotReadyError(LinkError):
    """The call needs telemetry that has not arrived yet (e.g. AMSL altitude for a PX4 takeoff)."""


class BadSetpointError(LinkError, ValueError):
    """A velocity/gimbal command with non-finite values."""


class TlogFormatError(LinkError, ValueError):
    """A file that is not a telemetry log (8-byte timestamp + MAVLink packet records)."""


class CommandError(LinkError):
    """A command did not succeed.

    Attributes
    ----------
    command : int
        The MAV_CMD number.
    command_name : str
        Its name (e.g. ``"MAV_CMD_COMPONENT_ARM_DISARM"``).
    """

    def __init__(self, command: int, command_name: str, message: str) -> None:
        self.command = int(command)
        self.command_name = command_name
        super().__init__(message)


class CommandTimeout(CommandError):
    """No COMMAND_ACK arrived after all retries."""

    def __init__(self, command: int, command_name: str, attempts: int, timeout_s: float) -> None:
        self.attempts = attempts
        super().__init__(
            command,
            command_name,
            f"{command_name} ({command}): no COMMAND_ACK after {attempts} attempt(s) "
            f"of {timeout_s:g} s each",
        )


class CommandRefused(CommandError):
    """The autopilot answered the command with a result other than ACCEPTED.

    Attributes
    ----------
    result : int
        The ``MAV_RESULT`` value.
    result_name : str
        Its name (``"DENIED"``, …).
    result_param2 : int
        The ACK's ``result_param2`` (autopilot-specific detail; 0 if none).
    """

    def __init__(
        self, command: int, command_name: str, result: int, result_param2: int = 0, note: str = ""
    ) -> None:
        self.result = int(result)
        self.result_name = MAV_RESULT_NAMES.get(self.result, f"UNKNOWN_{self.result}")
        self.result_param2 = int(result_param2)
        text = f"{command_name} ({command}) refused: MAV_RESULT_{self.result_name} ({self.result})"
        if note:
            text += f" — {note}"
        super().__init__(command, command_name, text)


class CommandTemporarilyRejected(CommandRefused):
    """MAV_RESULT_TEMPORARILY_REJECTED (1): valid but not now (e.g. OFFBOARD without a stream)."""


class CommandDenied(CommandRefused):
    """MAV_RESULT_DENIED (2): invalid parameters or state."""


class CommandUnsupported(CommandRefused):
    """MAV_RESULT_UNSUPPORTED (3): the component does not implement the command."""


class CommandFailed(CommandRefused):
    """MAV_RESULT_FAILED (4): executed but failed (e.g. pre-arm checks)."""


class CommandCancelled(CommandRefused):
    """MAV_RESULT_CANCELLED (6), or cancelled locally (pilot override, link released)."""


_BY_RESULT: dict[int, type[CommandRefused]] = {
    1: CommandTemporarilyRejected,
    2: CommandDenied,
    3: CommandUnsupported,
    4: CommandFailed,
    6: CommandCancelled,
}


def refusal_for_result(
    command: int, command_name: str, result: int, result_param2: int = 0, note: str = ""
) -> CommandRefused:
    """The exception for a refusing ``MAV_RESULT`` (a generic :class:`CommandRefused` for others)."""
    cls = _BY_RESULT.get(int(result), CommandRefused)
    return cls(command, command_name, result, result_param2, note)
