"""Fault injection for MAVLink links: a transport wrapper that loses, delays, reorders,
duplicates and corrupts packets, cuts the link and blocks chosen messages for a while.

:class:`FaultyTransport` wraps any :class:`~link.transport.Transport` (the in-memory pair in
lock-step simulation, a UDP socket in real time) and has the same shape, so a
:class:`~link.vehicle.Vehicle` or the simulator's fake autopilot can sit on it unchanged.
Everything it decides is driven by

* a seeded random generator per direction (the same seed gives the same faults), and
* the injected clock ``clock() -> float`` (seconds): simulated time in lock-step,
  ``time.monotonic`` in real time. Nothing here sleeps or reads the wall clock itself.

Delayed packets are held inside the wrapper and handed on by the first ``send``/``receive``/
:meth:`FaultyTransport.pump` call at or after their delivery time (``Vehicle.poll`` calls both
every tick), so the resolution of a delay is the caller's polling period.

:class:`TapTransport` records what passes through a transport (decoded message ids and their
times, both directions) — the measurement side of a fault test: "when did the autopilot receive
each setpoint".

Faults apply to whole chunks. On a datagram transport (UDP, in-memory) a chunk is one MAVLink
packet, which is what a radio or a network loses; on a byte stream (TCP, serial) a dropped or
corrupted chunk is a burst of line noise and the parser resynchronises at the next start byte.
"""

from __future__ import annotations

import heapq
import logging
import math
import random
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

from link.mavlink import MavParser
from link.transport import Transport

__all__ = [
    "FaultCounters",
    "FaultyTransport",
    "LinkFaultParams",
    "MessageBlock",
    "TapTransport",
    "longest_gap_s",
    "packet_message_id",
]

_log = logging.getLogger(__name__)

OUTGOING = "outgoing"
INCOMING = "incoming"
_DIRECTIONS = (OUTGOING, INCOMING)


def packet_message_id(packet: bytes) -> int | None:
    """The message id in the header of a raw MAVLink 1/2 packet (None if it has no header).

    Read from the header only: no CRC check, so a corrupted packet may report a wrong id.
    """
    if len(packet) >= 10 and packet[0] == 0xFD:
        return packet[7] | (packet[8] << 8) | (packet[9] << 16)
    if len(packet) >= 6 and packet[0] == 0xFE:
        return packet[5]
    return None


@dataclass(frozen=True)
class MessageBlock:
    """Drop every packet of some message ids during a time window (a telemetry dropout).

    Attributes
    ----------
    message_ids : tuple of int
        MAVLink message ids to drop (e.g. ``(30,)`` = ATTITUDE).
    start_s, end_s : float
        Window on the injected clock (s), ``start_s <= t < end_s``; ``end_s`` may be inf.
    direction : str
        ``"incoming"`` (what the wrapped end receives; default), ``"outgoing"`` or ``"both"``.
    """

    message_ids: tuple[int, ...]
    start_s: float
    end_s: float
    direction: str = INCOMING

    def __post_init__(self) -> None:
        if not self.message_ids:
            raise ValueError("MessageBlock needs at least one message id")
        if not (math.isfinite(self.start_s) and self.end_s > self.start_s):
            raise ValueError(f"MessageBlock window must be finite start < end, got "
                             f"{self.start_s}..{self.end_s}")
        if self.direction not in (*_DIRECTIONS, "both"):
            raise ValueError(f"MessageBlock direction must be incoming, outgoing or both, got "
                             f"{self.direction!r}")

    def blocks(self, msg_id: int | None, now_s: float, direction: str) -> bool:
        return (
            msg_id in self.message_ids
            and self.start_s <= now_s < self.end_s
            and self.direction in (direction, "both")
        )

    def shifted(self, dt_s: float) -> MessageBlock:
        return replace(self, start_s=self.start_s + dt_s, end_s=self.end_s + dt_s)


def _rate(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"LinkFaultParams.{name} must be a probability 0..1, got {value!r}")


def _seconds(name: str, value: float, hi: float = 60.0) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= hi):
        raise ValueError(f"LinkFaultParams.{name} must be 0..{hi:g} s, got {value!r}")


@dataclass(frozen=True)
class LinkFaultParams:
    """What a :class:`FaultyTransport` does to the packets passing it. All default to "none".

    Rates are per packet and independent of each other (a packet can be delayed *and*
    duplicated). Times are seconds of the injected clock.

    Attributes
    ----------
    drop_rate : float
        Probability (0..1) that a packet is lost.
    duplicate_rate : float
        Probability that a delivered packet is delivered twice (the copy gets its own delay).
    corrupt_rate : float
        Probability that a delivered packet has 1–3 of its bytes changed (or, one time in
        ten, is cut short) — what a noisy radio does; the receiver's CRC check must catch it.
    reorder_rate : float
        Probability that a packet is held back an extra ``reorder_delay_s``, so that the
        packets sent after it overtake it.
    reorder_delay_s : float
        That extra delay (0..60 s; default 0.06 s ≈ one 20 Hz setpoint period and a bit).
    delay_s : float
        Fixed latency added to every packet (0..60 s).
    jitter_s : float
        Uniform random latency 0..``jitter_s`` added to every packet; a jitter larger than the
        packet spacing reorders packets by itself.
    cuts : tuple of (start_s, end_s)
        Link cuts: in ``start_s <= t < end_s`` nothing passes either way, including packets
        whose delivery time falls inside the window. ``end_s`` may be inf (never restored).
    blocks : tuple of MessageBlock
        Per-message dropouts (e.g. ATTITUDE stops for 2 s while everything else flows).
    direction : str
        Which way the random faults apply: ``"both"`` (default), ``"outgoing"`` (what the
        wrapped end sends) or ``"incoming"`` (what it receives). Cuts always apply both ways.
    seed : int
        Seed of the random generators (one per direction, derived from it).
    """

    drop_rate: float = 0.0
    duplicate_rate: float = 0.0
    corrupt_rate: float = 0.0
    reorder_rate: float = 0.0
    reorder_delay_s: float = 0.06
    delay_s: float = 0.0
    jitter_s: float = 0.0
    cuts: tuple[tuple[float, float], ...] = ()
    blocks: tuple[MessageBlock, ...] = ()
    direction: str = "both"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop_rate", "duplicate_rate", "corrupt_rate", "reorder_rate"):
            _rate(name, getattr(self, name))
        for name in ("reorder_delay_s", "delay_s", "jitter_s"):
            _seconds(name, getattr(self, name))
        for cut in self.cuts:
            if len(cut) != 2 or not math.isfinite(cut[0]) or not cut[1] > cut[0]:
                raise ValueError(f"LinkFaultParams.cuts: each cut is (start_s, end_s) with "
                                 f"a finite start before the end, got {cut!r}")
        for block in self.blocks:
            if not isinstance(block, MessageBlock):
                raise ValueError(f"LinkFaultParams.blocks: expected MessageBlock, got {block!r}")
        if self.direction not in (*_DIRECTIONS, "both"):
            raise ValueError(f"LinkFaultParams.direction must be both, outgoing or incoming, got "
                             f"{self.direction!r}")

    @property
    def random_faults(self) -> bool:
        return any((self.drop_rate, self.duplicate_rate, self.corrupt_rate, self.reorder_rate,
                    self.delay_s, self.jitter_s))

    @property
    def max_latency_s(self) -> float:
        """The longest time a packet can spend inside the wrapper."""
        return self.delay_s + self.jitter_s + (self.reorder_delay_s if self.reorder_rate else 0.0)

    def shifted(self, dt_s: float) -> LinkFaultParams:
        """The same faults with every scheduled time (cuts, blocks) moved by ``dt_s``."""
        return replace(
            self,
            cuts=tuple((a + dt_s, b + dt_s) for a, b in self.cuts),
            blocks=tuple(b.shifted(dt_s) for b in self.blocks),
        )

    def cut_at(self, now_s: float) -> bool:
        return any(a <= now_s < b for a, b in self.cuts)


@dataclass
class FaultCounters:
    """What one direction of a :class:`FaultyTransport` did (counts of chunks/packets)."""

    offered: int = 0  # packets handed to the wrapper
    delivered: int = 0  # packets handed on (copies included)
    dropped: int = 0  # lost to drop_rate
    cut: int = 0  # lost to a link cut
    blocked: int = 0  # lost to a MessageBlock
    duplicated: int = 0
    corrupted: int = 0
    reordered: int = 0
    delayed: int = 0  # handed on later than offered

    @property
    def lost(self) -> int:
        return self.dropped + self.cut + self.blocked


@dataclass(order=True)
class _Held:
    due_s: float
    seq: int
    data: bytes = field(compare=False)
    offered_s: float = field(compare=False, default=0.0)


class _Direction:
    def __init__(self, name: str, seed: int) -> None:
        self.name = name
        self.rng = random.Random(seed)
        self.held: list[_Held] = []
        self.counters = FaultCounters()


class FaultyTransport:
    """A transport that injects link faults (see :class:`LinkFaultParams`) into another one.

    Parameters
    ----------
    inner : Transport
        The real transport (``link.transport`` or ``sim.autopilot`` in-memory/UDP ends).
    clock : callable () -> float
        The injected clock (s). Lock-step: the simulation time; real time: ``time.monotonic``.
    params : LinkFaultParams, optional
        The faults (default none: a transparent wrapper). Change them at run time with
        :meth:`configure`.

    Attributes
    ----------
    stats : dict of str to FaultCounters
        ``stats["outgoing"]`` (what the wrapped end sent) and ``stats["incoming"]``.

    Examples
    --------
    >>> from link.transport import memory_pair
    >>> a, b = memory_pair()
    >>> t = 0.0
    >>> lossy = FaultyTransport(a, lambda: t, LinkFaultParams(drop_rate=1.0))
    >>> lossy.send(b"\\xfd\\x00")
    >>> b.receive(), lossy.stats["outgoing"].dropped
    ([], 1)
    """

    def __init__(self, inner: Transport, clock: Callable[[], float],
                 params: LinkFaultParams | None = None) -> None:
        self.inner = inner
        self.datagram = bool(getattr(inner, "datagram", True))
        self._clock = clock
        self._seq = 0
        self._manual_cut = False
        self.params = LinkFaultParams()
        self._dirs = {OUTGOING: _Direction(OUTGOING, 0), INCOMING: _Direction(INCOMING, 1)}
        self.configure(params or LinkFaultParams())

    # -- configuration --------------------------------------------------------------------------
    def configure(self, params: LinkFaultParams) -> None:
        """Use ``params`` from now on (the random generators are reseeded from its seed;
        packets already held keep their delivery times; the counters keep counting)."""
        if not isinstance(params, LinkFaultParams):
            raise TypeError(f"params must be LinkFaultParams, got {type(params).__name__}")
        self.params = params
        for k, d in enumerate(_DIRECTIONS):
            self._dirs[d].rng = random.Random(params.seed * 2 + k)

    def cut(self) -> None:
        """Cut the link now, until :meth:`restore` (on top of the scheduled cuts)."""
        self._manual_cut = True

    def restore(self) -> None:
        """Undo :meth:`cut` (scheduled cuts still apply in their windows)."""
        self._manual_cut = False

    def is_cut(self, now_s: float | None = None) -> bool:
        now = self._clock() if now_s is None else now_s
        return self._manual_cut or self.params.cut_at(now)

    @property
    def stats(self) -> dict[str, FaultCounters]:
        return {d: self._dirs[d].counters for d in _DIRECTIONS}

    @property
    def held(self) -> int:
        """Packets currently held back (delayed, reordered), both directions."""
        return sum(len(d.held) for d in self._dirs.values())

    # -- the Transport interface ----------------------------------------------------------------
    def send(self, data: bytes) -> None:
        now = self._clock()
        self._offer(self._dirs[OUTGOING], bytes(data), now)
        self._flush_outgoing(now)

    def receive(self) -> list[bytes]:
        now = self._clock()
        self._flush_outgoing(now)
        d = self._dirs[INCOMING]
        for chunk in self.inner.receive():
            self._offer(d, bytes(chunk), now)
        return self._take_due(d, now)

    def pump(self) -> None:
        """Hand on the outgoing packets whose time has come (``receive`` and ``send`` do this
        too; call it when neither is called for a while)."""
        self._flush_outgoing(self._clock())

    def close(self) -> None:
        for d in self._dirs.values():
            d.held.clear()
        self.inner.close()

    # -- internals ------------------------------------------------------------------------------
    def _applies(self, direction: str) -> bool:
        return self.params.direction in (direction, "both")

    def _offer(self, d: _Direction, data: bytes, now: float) -> None:
        c = d.counters
        c.offered += 1
        p = self.params
        if self.is_cut(now):
            c.cut += 1
            return
        msg_id = packet_message_id(data)
        if any(b.blocks(msg_id, now, d.name) for b in p.blocks):
            c.blocked += 1
            return
        if not self._applies(d.name) or not p.random_faults:
            self._hold(d, data, now, now)
            return
        rng = d.rng
        if p.drop_rate and rng.random() < p.drop_rate:
            c.dropped += 1
            return
        copies = 2 if p.duplicate_rate and rng.random() < p.duplicate_rate else 1
        if copies == 2:
            c.duplicated += 1
        for _ in range(copies):
            packet = data
            if p.corrupt_rate and rng.random() < p.corrupt_rate:
                packet = self._corrupt(rng, packet)
                c.corrupted += 1
            delay = p.delay_s + (rng.uniform(0.0, p.jitter_s) if p.jitter_s else 0.0)
            if p.reorder_rate and rng.random() < p.reorder_rate:
                delay += p.reorder_delay_s
                c.reordered += 1
            self._hold(d, packet, now + delay, now)

    @staticmethod
    def _corrupt(rng: random.Random, data: bytes) -> bytes:
        if not data:
            return data
        buf = bytearray(data)
        if len(buf) > 4 and rng.random() < 0.1:
            return bytes(buf[: rng.randrange(1, len(buf))])  # cut short
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(buf))
            buf[i] ^= rng.randrange(1, 256)
        return bytes(buf)

    def _hold(self, d: _Direction, data: bytes, due_s: float, offered_s: float) -> None:
        self._seq += 1
        heapq.heappush(d.held, _Held(due_s, self._seq, data, offered_s))

    def _take_due(self, d: _Direction, now: float) -> list[bytes]:
        out = []
        held = d.held
        while held and held[0].due_s <= now:
            item = heapq.heappop(held)
            if self.is_cut(now) or self.params.cut_at(item.due_s):
                d.counters.cut += 1
                continue
            d.counters.delivered += 1
            if item.due_s > item.offered_s:
                d.counters.delayed += 1
            out.append(item.data)
        return out

    def _flush_outgoing(self, now: float) -> None:
        for packet in self._take_due(self._dirs[OUTGOING], now):
            self.inner.send(packet)


class TapTransport:
    """Records the valid MAVLink messages passing a transport, with their times.

    Parameters
    ----------
    inner : Transport
    clock : callable () -> float
        The injected clock (s).

    Attributes
    ----------
    received, sent : list of (t_s, message id)
        Every message that decoded (CRC and length correct) in each direction, in order.
    sent_commands, received_commands : list of (t_s, MAV_CMD number, params tuple)
        Every COMMAND_LONG/COMMAND_INT in each direction (e.g. "was a mode change requested
        after the release").
    bad_received : int
        Received chunks in which nothing decoded (corrupted on the way).
    """

    def __init__(self, inner: Transport, clock: Callable[[], float]) -> None:
        self.inner = inner
        self.datagram = bool(getattr(inner, "datagram", True))
        self._clock = clock
        self._rx = MavParser()
        self._tx = MavParser()
        self.received: list[tuple[float, int]] = []
        self.sent: list[tuple[float, int]] = []
        self.sent_commands: list[tuple[float, int, tuple[float, ...]]] = []
        self.received_commands: list[tuple[float, int, tuple[float, ...]]] = []
        self.bad_received = 0

    def receive(self) -> list[bytes]:
        chunks = self.inner.receive()
        now = self._clock()
        for chunk in chunks:
            msgs = self._rx.feed(chunk, datagram=self.datagram)
            if not msgs:
                self.bad_received += 1
            _record(msgs, now, self.received, self.received_commands)
        return chunks

    def send(self, data: bytes) -> None:
        now = self._clock()
        _record(self._tx.feed(data, datagram=self.datagram), now, self.sent, self.sent_commands)
        self.inner.send(data)

    def close(self) -> None:
        self.inner.close()

    def times(self, msg_id: int, direction: str = "received") -> list[float]:
        """Times at which ``msg_id`` passed in ``direction`` (``"received"`` or ``"sent"``)."""
        log = self.received if direction == "received" else self.sent
        return [t for t, m in log if m == msg_id]


_COMMAND_IDS = (76, 75)  # COMMAND_LONG, COMMAND_INT


def _record(msgs: list, now: float, log: list, commands: list) -> None:
    for m in msgs:
        mid = m.get_msgId()
        log.append((now, mid))
        if mid in _COMMAND_IDS:
            commands.append((now, int(m.command), (m.param1, m.param2, m.param3, m.param4)))


def longest_gap_s(times: Iterable[float], start_s: float = -math.inf, end_s: float = math.inf,
                  exclude: Iterable[tuple[float, float]] = ()) -> float:
    """The longest interval without an event inside [start_s, end_s] (0 with < 2 events).

    The window edges count as events only when finite, so "nothing from 10 s to the end"
    is a gap. Intervals that overlap one of the ``exclude`` windows (link cuts) are skipped.
    """
    ts = sorted(t for t in times if start_s <= t <= end_s)
    if math.isfinite(start_s):
        ts.insert(0, start_s)
    if math.isfinite(end_s):
        ts.append(end_s)
    windows = list(exclude)
    best = 0.0
    for a, b in zip(ts, ts[1:], strict=False):
        if any(a < w1 and b > w0 for w0, w1 in windows):
            continue
        best = max(best, b - a)
    return best
