"""Thin byte transports for MAVLink and the connection strings that open them.

A transport moves bytes and nothing else: :meth:`Transport.receive` returns what has arrived
(never blocking), :meth:`Transport.send` writes one packet. All protocol logic lives in the
sans-I/O core (:mod:`link.vehicle`); the transports are small enough to read in one sitting.

Connection strings are spelled as pymavlink's ``mavlink_connection`` and MAVProxy's
``--master`` spell them:

=====================  =============================================================
``udpin:HOST:PORT``    listen on HOST:PORT; reply to whoever sent to us (PX4 SITL's
                       ``udpin:0.0.0.0:14540`` offboard port)
``udp:HOST:PORT``      the same as ``udpin:`` (pymavlink's legacy default is to listen)
``udpout:HOST:PORT``   send to HOST:PORT, receive its replies on our ephemeral port
``tcp:HOST:PORT``      connect to a TCP server (ArduPilot SITL ``tcp:127.0.0.1:5760``)
``tcpin:HOST:PORT``    listen for one TCP client (a new client replaces the old one)
``/dev/ttyUSB0``       serial device, baud from the ``baud`` argument (default 57600)
``/dev/ttyACM0:921600`` or ``/dev/ttyACM0,921600``  serial device with its baud rate
                       (any absolute path works, e.g. a socat pseudo-terminal)
=====================  =============================================================

Why not pymavlink's own socket classes: ``mavutil``'s ``mavudp``/``mavtcp`` print to stdout,
sleep between TCP connection retries and keep module-global state (``mavfile_global``, the
dialect chosen by environment variables at import time). These transports are non-blocking,
silent (they log through :mod:`logging`) and hold no global state, which is what a library
driven by ``poll(now_s)`` needs. Serial ports use the POSIX ``termios`` interface of the
standard library (no pyserial dependency).

The in-memory pair (:func:`memory_pair`) connects two sans-I/O endpoints in one process, for
tests and lock-step simulation.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import socket
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from link.errors import BadConnectionStringError, LinkConnectionError

__all__ = [
    "Endpoint",
    "MemoryTransport",
    "SerialTransport",
    "TcpClientTransport",
    "TcpServerTransport",
    "Transport",
    "UdpInTransport",
    "UdpOutTransport",
    "memory_pair",
    "open_transport",
    "parse_connection_string",
]

_log = logging.getLogger(__name__)

_UDP_MAX = 65535
_TCP_CHUNK = 65536
_DEFAULT_BAUD = 57600


class Transport(Protocol):
    """What the core needs from a transport.

    Attributes
    ----------
    datagram : bool
        True when each received chunk is one whole datagram (UDP, in-memory), so a MAVLink frame
        is never split across chunks; False for byte streams (TCP, serial).
    """

    datagram: bool

    def receive(self) -> list[bytes]:
        """Everything that has arrived since the last call (possibly nothing). Never blocks."""
        ...

    def send(self, data: bytes) -> None:
        """Send one packet (best effort; a transport never raises for a lost packet)."""
        ...

    def close(self) -> None:
        """Release the socket/device."""
        ...


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string.

    Attributes
    ----------
    kind : str
        ``"udpin"``, ``"udpout"``, ``"tcp"``, ``"tcpin"`` or ``"serial"``.
    host : str
        Host or address for network kinds ("" for serial).
    port : int
        Port for network kinds (0 = any free port, for ``udpin``/``tcpin``); 0 for serial.
    device : str
        Serial device path ("" for network kinds).
    baud : int
        Serial baud rate (0 for network kinds).
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


_NET_RE = re.compile(r"^(udpin|udpout|udp|tcpin|tcp):(.+):(\d+)$")
_SERIAL_RE = re.compile(r"^(?P<dev>(/|COM\d)[^,]*?)(?:[,:](?P<baud>\d+))?$")


def parse_connection_string(conn: str, baud: int | None = None) -> Endpoint:
    """Parse a pymavlink/MAVProxy connection string (see the module table).

    Parameters
    ----------
    conn : str
        The connection string.
    baud : int, optional
        Serial baud rate when the string does not carry one (default 57600).

    Raises
    ------
    BadConnectionStringError
        An unknown scheme, a missing/invalid port or baud, or an empty string. The message shows
        the accepted spellings.
    """
    text = str(conn).strip()
    match = _NET_RE.match(text)
    if match:
        scheme, host, port_text = match.groups()
        if ":" in host:
            # "udpin:0.0.0.0:14550:5" would otherwise read as host "0.0.0.0:14550", port 5
            # (the transports are IPv4: a host never contains a colon).
            raise BadConnectionStringError(
                f"host {host!r} contains ':' in {conn!r}; expected SCHEME:HOST:PORT with one port "
                "(an IPv4 address or a host name)"
            )
        port = int(port_text)
        if not 0 <= port <= 65535:
            raise BadConnectionStringError(f"port {port} out of range 0..65535 in {conn!r}")
        kind = "udpin" if scheme == "udp" else scheme
        if port == 0 and kind in ("udpout", "tcp"):
            raise BadConnectionStringError(f"{kind}: needs the peer's port, got 0 in {conn!r}")
        return Endpoint(kind=kind, host=host, port=port)
    match = _SERIAL_RE.match(text)
    if match:
        rate = int(match.group("baud")) if match.group("baud") else (baud or _DEFAULT_BAUD)
        if rate <= 0:
            raise BadConnectionStringError(f"baud rate must be positive, got {rate} in {conn!r}")
        return Endpoint(kind="serial", device=match.group("dev"), baud=rate)
    raise BadConnectionStringError(
        f"cannot parse connection string {conn!r}; expected one of udpin:HOST:PORT, "
        "udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, /dev/DEVICE[,BAUD]"
    )


def open_transport(conn: str, baud: int | None = None, connect_timeout_s: float = 5.0) -> Transport:
    """Open the transport a connection string names.

    Raises
    ------
    BadConnectionStringError
        See :func:`parse_connection_string`.
    LinkConnectionError
        The socket/device could not be opened.
    """
    ep = parse_connection_string(conn, baud)
    if ep.kind == "udpin":
        return UdpInTransport(ep.host, ep.port)
    if ep.kind == "udpout":
        return UdpOutTransport(ep.host, ep.port)
    if ep.kind == "tcp":
        return TcpClientTransport(ep.host, ep.port, connect_timeout_s)
    if ep.kind == "tcpin":
        return TcpServerTransport(ep.host, ep.port)
    return SerialTransport(ep.device, ep.baud)


# ---------------------------------------------------------------------------------------------
# UDP
# ---------------------------------------------------------------------------------------------


class UdpInTransport:
    """Listen on (host, port); send to every peer that has sent us something.

    Packets sent before any peer is known are dropped and counted in :attr:`dropped_sends`
    (pymavlink's ``udpin:`` behaves the same way).
    """

    datagram = True

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind((host, int(port)))
        except OSError as exc:
            self._sock.close()
            raise LinkConnectionError(f"cannot listen on UDP {host}:{port}: {exc}") from None
        self._sock.setblocking(False)
        self.peers: list[tuple[str, int]] = []
        self.dropped_sends = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (host, port) — useful with port 0."""
        return self._sock.getsockname()

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:  # e.g. ICMP port unreachable reported on Linux
                _log.debug("UDP receive error ignored: %s", exc)
                return out
            if addr not in self.peers:
                self.peers.append(addr)
                _log.info("UDP peer %s:%d", *addr)
            out.append(data)

    def send(self, data: bytes) -> None:
        if not self.peers:
            self.dropped_sends += 1
            return
        for addr in self.peers:
            try:
                self._sock.sendto(data, addr)
            except OSError as exc:
                _log.debug("UDP send to %s failed: %s", addr, exc)

    def close(self) -> None:
        self._sock.close()


class UdpOutTransport:
    """Send to (host, port) from an ephemeral local port; receive the peer's replies there."""

    datagram = True

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._addr = (socket.gethostbyname(host), int(port))
        except OSError as exc:
            self._sock.close()
            raise LinkConnectionError(f"cannot resolve UDP peer {host}: {exc}") from None
        self._sock.setblocking(False)

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, _addr = self._sock.recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:  # ECONNREFUSED after an ICMP unreachable: peer not up yet
                _log.debug("UDP receive error ignored: %s", exc)
                return out
            out.append(data)

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._addr)
        except OSError as exc:
            _log.debug("UDP send to %s failed: %s", self._addr, exc)

    def close(self) -> None:
        self._sock.close()


# ---------------------------------------------------------------------------------------------
# TCP
# ---------------------------------------------------------------------------------------------


def _recv_stream(sock: socket.socket) -> tuple[list[bytes], bool]:
    """(chunks, closed) from a non-blocking stream socket."""
    out = []
    while True:
        try:
            data = sock.recv(_TCP_CHUNK)
        except (BlockingIOError, InterruptedError):
            return out, False
        except OSError as exc:
            _log.warning("TCP connection lost: %s", exc)
            return out, True
        if not data:
            return out, True
        out.append(data)


def _send_stream(sock: socket.socket, data: bytes) -> bool:
    """Send all of ``data``; False if the connection is gone. A full buffer drops the packet."""
    try:
        sent = sock.send(data)
    except (BlockingIOError, InterruptedError):
        _log.debug("TCP send buffer full; packet dropped")
        return True
    except OSError as exc:
        _log.warning("TCP send failed: %s", exc)
        return False
    if sent < len(data):
        # A partial frame would desynchronise the peer's parser for one frame; finishing it
        # blocking for a few bytes is the lesser evil (the kernel buffer just had room).
        try:
            sock.setblocking(True)
            sock.sendall(data[sent:])
        except OSError as exc:
            _log.warning("TCP send failed: %s", exc)
            return False
        finally:
            sock.setblocking(False)
    return True


class TcpClientTransport:
    """Connect to a TCP server (e.g. ArduPilot SITL on 5760). The connect itself may block up
    to ``connect_timeout_s``; afterwards the socket is non-blocking.

    When the server closes the connection, :attr:`connected` becomes False and sends are
    dropped; the link's heartbeat timeout reports the loss. (No automatic reconnection: the
    caller decides, by opening a new transport.)
    """

    datagram = False

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0) -> None:
        try:
            self._sock = socket.create_connection((host, int(port)), timeout=connect_timeout_s)
        except OSError as exc:
            raise LinkConnectionError(f"cannot connect to TCP {host}:{port}: {exc}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(False)
        self.connected = True

    def receive(self) -> list[bytes]:
        if not self.connected:
            return []
        chunks, closed = _recv_stream(self._sock)
        if closed:
            self.connected = False
        return chunks

    def send(self, data: bytes) -> None:
        if self.connected and not _send_stream(self._sock, data):
            self.connected = False

    def close(self) -> None:
        self.connected = False
        self._sock.close()


class TcpServerTransport:
    """Listen on (host, port) for one TCP client; a new client replaces the current one."""

    datagram = False

    def __init__(self, host: str, port: int) -> None:
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listen.bind((host, int(port)))
            self._listen.listen(1)
        except OSError as exc:
            self._listen.close()
            raise LinkConnectionError(f"cannot listen on TCP {host}:{port}: {exc}") from None
        self._listen.setblocking(False)
        self._client: socket.socket | None = None

    @property
    def local_address(self) -> tuple[str, int]:
        return self._listen.getsockname()

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _accept(self) -> None:
        try:
            client, addr = self._listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            _log.debug("TCP accept failed: %s", exc)
            return
        if self._client is not None:
            self._client.close()
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client.setblocking(False)
        self._client = client
        _log.info("TCP client %s:%d", *addr)

    def receive(self) -> list[bytes]:
        self._accept()
        if self._client is None:
            return []
        chunks, closed = _recv_stream(self._client)
        if closed:
            self._client.close()
            self._client = None
        return chunks

    def send(self, data: bytes) -> None:
        if self._client is not None and not _send_stream(self._client, data):
            self._client.close()
            self._client = None

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        self._listen.close()


# ---------------------------------------------------------------------------------------------
# Serial (POSIX termios)
# ---------------------------------------------------------------------------------------------


class SerialTransport:
    """A serial device in raw 8N1 mode at ``baud``, non-blocking (POSIX only)."""

    datagram = False

    def __init__(self, device: str, baud: int) -> None:
        try:
            import termios
        except ImportError:  # pragma: no cover - Windows
            raise LinkConnectionError(
                "serial ports need a POSIX system (termios); on Windows use a UDP/TCP bridge"
            ) from None
        speed = getattr(termios, f"B{int(baud)}", None)
        if speed is None:
            raise LinkConnectionError(f"baud rate {baud} is not supported by this system")
        try:
            self._fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkConnectionError(f"cannot open serial device {device}: {exc}") from None
        try:
            attrs = termios.tcgetattr(self._fd)
            # raw mode: no echo, no line editing, no signals, no CR/LF translation, 8N1
            attrs[0] = 0  # iflag
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
            attrs[3] = 0  # lflag
            attrs[4] = speed  # ispeed
            attrs[5] = speed  # ospeed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(self._fd)
            raise LinkConnectionError(f"{device} is not a serial port: {exc}") from None
        self.device = device
        self.baud = int(baud)

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data = os.read(self._fd, 4096)
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EINTR):
                    return out
                _log.warning("serial read failed: %s", exc)
                return out
            if not data:
                return out
            out.append(data)

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                _log.debug("serial output full; %d bytes dropped", len(view))
                return
            except OSError as exc:
                _log.warning("serial write failed: %s", exc)
                return
            view = view[n:]

    def close(self) -> None:
        os.close(self._fd)


# ---------------------------------------------------------------------------------------------
# In memory
# ---------------------------------------------------------------------------------------------


class MemoryTransport:
    """One end of an in-memory link (see :func:`memory_pair`).

    Attributes
    ----------
    sent : int
        Packets sent from this end.
    drop_outgoing : bool
        When True, packets sent from this end are lost (to simulate a broken link).
    """

    datagram = True

    def __init__(self) -> None:
        self._inbox: deque[bytes] = deque()
        self._peer: MemoryTransport | None = None
        self.sent = 0
        self.drop_outgoing = False
        self.closed = False

    def receive(self) -> list[bytes]:
        out = list(self._inbox)
        self._inbox.clear()
        return out

    def send(self, data: bytes) -> None:
        self.sent += 1
        if self.drop_outgoing or self.closed or self._peer is None or self._peer.closed:
            return
        self._peer._inbox.append(bytes(data))

    def inject(self, data: bytes) -> None:
        """Make ``data`` arrive at this end as if the peer had sent it (raw bytes, any content)."""
        self._inbox.append(bytes(data))

    def close(self) -> None:
        self.closed = True


def memory_pair() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected in-memory transports: what one sends, the other receives."""
    a, b = MemoryTransport(), MemoryTransport()
    a._peer, b._peer = b, a
    return a, b
