"""A recorded vehicle: the link's protocol fed from a telemetry log instead of a connection.

:class:`RecordedVehicle` is a :class:`link.vehicle.VehicleProtocol` — the same sans-I/O code the
live :class:`~link.vehicle.Vehicle` runs — whose incoming bytes are the autopilot → companion
packets of a recording, handed over at their recorded times. The application therefore sees the
same telemetry (attitude, position, gimbal, mode, armed state, command ACKs, ground-station
selections) at the same link-clock times as in flight. Whatever the protocol wants to send
(setpoints, gimbal commands, mode requests, heartbeats) is kept in :attr:`RecordedVehicle.sent`
and goes nowhere.

The replay is open loop: the recorded autopilot reacted to the commands of the flight, not to
the replay's. A replay that asks for the follow mode at another time still sees the mode changes
of the flight.

``assume_follow_mode`` is for foreign logs (a flight flown by hand, or by another tool): the
vehicle's mode as the log shows it counts as the follow mode, so that the application's follow
and control laws run; nothing else changes.
"""

from __future__ import annotations

import bisect
import logging
from collections.abc import Sequence
from dataclasses import dataclass

from link.mavlink import MavParser
from link.modes import Mode
from link.vehicle import LinkConfig, VehicleProtocol

__all__ = ["RecordedPacket", "RecordedVehicle", "SentPacket"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordedPacket:
    """One packet the companion received, at its link-clock time ``t_s`` (s)."""

    t_s: float
    packet: bytes


@dataclass(frozen=True)
class SentPacket:
    """One packet the replayed link would have sent at ``t_s`` (s), with its message type."""

    t_s: float
    packet: bytes
    msg_type: str


class RecordedVehicle(VehicleProtocol):
    """The vehicle interface the application drives, fed from recorded packets.

    Parameters
    ----------
    packets : sequence of RecordedPacket
        Autopilot (and ground station) → companion packets; sorted by time here (stable).
    config : LinkConfig, optional
        The link configuration (camera resolution, setpoint rate…) as in flight.
    assume_follow_mode : bool
        Treat the vehicle's logged mode as the follow mode (foreign logs; see module notes).
    """

    def __init__(self, packets: Sequence[RecordedPacket], config: LinkConfig | None = None, *,
                 assume_follow_mode: bool = False) -> None:
        super().__init__(config)
        self._packets = sorted(packets, key=lambda p: p.t_s)
        self._times = [p.t_s for p in self._packets]
        self._next = 0
        self.assume_follow_mode = bool(assume_follow_mode)
        self.sent: list[SentPacket] = []
        self.velocity_commands: list[tuple[float, float, float, float, float]] = []
        self.gimbal_commands: list[tuple[float, float, float]] = []
        self._decoder = MavParser()

    # -- feeding ------------------------------------------------------------------------------
    @property
    def packets_left(self) -> int:
        """Recorded packets not yet delivered."""
        return len(self._packets) - self._next

    @property
    def first_time_s(self) -> float | None:
        return self._times[0] if self._times else None

    @property
    def last_time_s(self) -> float | None:
        return self._times[-1] if self._times else None

    def skip_to(self, t_s: float) -> int:
        """Drop (undelivered) every packet before ``t_s``; returns how many were dropped."""
        i = bisect.bisect_left(self._times, t_s, lo=self._next)
        n, self._next = i - self._next, i
        return n

    def poll(self, now_s: float) -> None:
        """Deliver every recorded packet up to ``now_s``, each group of packets at its own
        recorded time followed by an ``update`` at that time (as the live link's ``poll`` did
        when they arrived), then ``update(now_s)``. What the link sends is recorded."""
        pk = self._packets
        while self._next < len(pk) and pk[self._next].t_s <= now_s:
            t = pk[self._next].t_s
            while self._next < len(pk) and pk[self._next].t_s == t:
                self.receive_data(pk[self._next].packet, t, datagram=True)
                self._next += 1
            self.update(t)
            self._collect(t)
        self.update(now_s)
        self._collect(now_s)

    def _collect(self, t_s: float) -> None:
        for raw in self.data_to_send():
            msgs = self._decoder.feed(raw, datagram=True)
            self.sent.append(SentPacket(t_s, raw, msgs[0].get_type() if msgs else "?"))

    # -- the application's interface ------------------------------------------------------------
    def command_velocity(self, cmd, yaw_rate_rads: float, now_s: float) -> None:
        super().command_velocity(cmd, yaw_rate_rads, now_s)
        self.velocity_commands.append((float(now_s), cmd.north_mps, cmd.east_mps, cmd.down_mps,
                                       float(yaw_rate_rads)))

    def command_gimbal(self, pitch_rad: float, yaw_rad: float, now_s: float) -> None:
        super().command_gimbal(pitch_rad, yaw_rad, now_s)
        self.gimbal_commands.append((float(now_s), float(pitch_rad), float(yaw_rad)))

    @property
    def follow_mode(self) -> Mode:
        if self.assume_follow_mode and self.telemetry.mode is not None:
            return self.telemetry.mode
        return super().follow_mode

    def close(self) -> None:
        """Nothing to close (the interface of :class:`link.vehicle.Vehicle`)."""

    def setpoints_sent(self) -> list[tuple[float, float, float, float, float]]:
        """(t, vn, ve, vd, yaw rate) of every SET_POSITION_TARGET_LOCAL_NED the replay sent."""
        return _setpoints(self.sent)


def _setpoints(sent) -> list[tuple[float, float, float, float, float]]:
    out = []
    parser = MavParser()
    for s in sent:
        if s.msg_type != "SET_POSITION_TARGET_LOCAL_NED":
            continue
        msgs = parser.feed(s.packet, datagram=True)
        if msgs:
            m = msgs[0]
            out.append((s.t_s, float(m.vx), float(m.vy), float(m.vz), float(m.yaw_rate)))
    return out
