"""Byte transports for the fake autopilot: an in-memory pair and UDP on 127.0.0.1.

They have the same shape as the link's transports (``link.transport.Transport``): a
``datagram`` flag, ``receive() -> list[bytes]`` that never blocks, ``send(bytes)`` and
``close()``. Any object of that shape works with :class:`sim.autopilot.FakeAutopilot`, so the
link's own in-memory pair or UDP sockets can face it directly.
"""

from __future__ import annotations

import errno
import logging
import socket
from collections import deque

__all__ = ["MemoryTransport", "UdpTransport", "memory_pair"]

_log = logging.getLogger(__name__)
_UDP_MAX = 65535


class MemoryTransport:
    """One end of an in-memory, lossless, ordered datagram pipe (see :func:`memory_pair`)."""

    datagram = True

    def __init__(self) -> None:
        self._inbox: deque[bytes] = deque()
        self._peer: MemoryTransport | None = None
        self.closed = False
        self.sent_packets = 0

    def receive(self) -> list[bytes]:
        out = list(self._inbox)
        self._inbox.clear()
        return out

    def send(self, data: bytes) -> None:
        if self.closed or self._peer is None or self._peer.closed:
            return
        self._peer._inbox.append(bytes(data))
        self.sent_packets += 1

    def close(self) -> None:
        self.closed = True


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected ends: what one sends, the other receives."""
    a, b = MemoryTransport(), MemoryTransport()
    a._peer, b._peer = b, a
    return a, b


class UdpTransport:
    """UDP socket as a SITL autopilot uses one.

    Parameters
    ----------
    bind : (host, port), optional
        Local address to listen on (default ``("127.0.0.1", 0)``: an ephemeral port).
    remote : (host, port), optional
        Where to send before anyone has spoken to us (PX4 SITL sends to 14540/14550 this
        way). Every address that sends us a datagram is added to the peers and receives
        what we send from then on.

    Only loopback addresses are accepted: the simulator never talks to the network.
    """

    datagram = True

    def __init__(self, bind: tuple[str, int] | None = None,
                 remote: tuple[str, int] | None = None) -> None:
        bind = bind if bind is not None else ("127.0.0.1", 0)
        for addr in (bind, remote):
            if addr is not None and not _is_loopback(addr[0]):
                raise ValueError(f"the simulator only uses 127.0.0.1, got {addr[0]!r}")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._sock.bind(bind)
        self.peers: list[tuple[str, int]] = [tuple(remote)] if remote is not None else []  # type: ignore[list-item]

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def receive(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_UDP_MAX)
            except BlockingIOError:
                break
            except OSError as exc:  # ICMP port unreachable from an earlier send, etc.
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                _log.debug("udp receive failed: %s", exc)
                break
            if addr not in self.peers:
                self.peers.append(addr)
            out.append(data)
        return out

    def send(self, data: bytes) -> None:
        for peer in self.peers:
            try:
                self._sock.sendto(data, peer)
            except OSError as exc:  # nobody listening yet: a datagram is best effort
                _log.debug("udp send to %s failed: %s", peer, exc)

    def close(self) -> None:
        self._sock.close()


def _is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost") or host.startswith("127.")
