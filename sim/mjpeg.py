"""Serve rendered frames as an MJPEG stream over HTTP on 127.0.0.1, and read one back.

:class:`MjpegServer` runs the standard library's ``ThreadingHTTPServer`` in a thread:

=====================  ==========================================================================
``/stream.mjpg``       ``multipart/x-mixed-replace`` MJPEG: every published frame, as it comes
                       (a slow client gets the newest frame, never a queue); each part carries
                       ``Content-Type: image/jpeg``, ``Content-Length`` and the frame's
                       ``X-Timestamp`` (autopilot seconds) and ``X-Frame`` (index)
``/frame.jpg``         the newest frame as one JPEG (503 until the first frame)
``/meta.json``         what the publisher attached to the newest frame (the simulator's ground
                       truth of that frame; ``{}`` when nothing was attached)
``/``                  a short text page naming them
=====================  ==========================================================================

OpenCV reads the stream directly: ``cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg")``
(its FFmpeg backend's ``mpjpeg`` demuxer). :class:`MjpegReader` is a small pure-Python reader of
the same stream for where OpenCV's cannot be used (a build without FFmpeg) — it also returns
each frame's ``X-Timestamp``, which ``VideoCapture`` drops.

Only loopback addresses are served: the simulator never talks to the network.
"""

from __future__ import annotations

import http.client
import json
import logging
import threading
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

__all__ = ["BOUNDARY", "MjpegError", "MjpegReader", "MjpegServer", "encode_jpeg"]

_log = logging.getLogger(__name__)

#: The multipart boundary of the stream.
BOUNDARY = "kaotframe"


class MjpegError(RuntimeError):
    """The stream cannot be served or read (address not loopback, bad image, broken stream)."""


def _is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost") or host.startswith("127.")


def encode_jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    """uint8 H×W×3 BGR (or H×W gray) → JPEG bytes (cv2.imencode)."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise MjpegError(f"expected a uint8 H×W×3 BGR or H×W image, got {img.dtype} {img.shape}")
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise MjpegError("cv2.imencode could not encode the frame as JPEG")
    return buf.tobytes()


class _Latest:
    """The newest frame and a condition to wait for the next one."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.jpeg: bytes | None = None
        self.seq = 0
        self.t_s = 0.0
        self.frame = -1
        self.meta = b"{}"
        self.closed = False


class _Handler(BaseHTTPRequestHandler):
    server_version = "kaot-sim-mjpeg/1"
    protocol_version = "HTTP/1.0"

    def log_message(self, fmt, *args):  # route the server's access log to logging
        _log.debug("%s %s", self.address_string(), fmt % args)

    def do_GET(self):  # noqa: N802 (http.server's name)
        latest: _Latest = self.server.latest  # type: ignore[attr-defined]
        path = urllib.parse.urlsplit(self.path).path
        if path == "/stream.mjpg":
            self._stream(latest)
        elif path == "/frame.jpg":
            with latest.cond:
                jpeg, t, k = latest.jpeg, latest.t_s, latest.frame
            if jpeg is None:
                self.send_error(503, "no frame yet")
                return
            self.send_response(200)
            self.send_header("Content-Type", "image/jpeg")
            self.send_header("Content-Length", str(len(jpeg)))
            self.send_header("X-Timestamp", f"{t:.4f}")
            self.send_header("X-Frame", str(k))
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            self.wfile.write(jpeg)
        elif path == "/meta.json":
            with latest.cond:
                body = latest.meta
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            self.wfile.write(body)
        elif path == "/":
            body = (b"kaot-follow simulated camera\n/stream.mjpg  MJPEG stream\n"
                    b"/frame.jpg   newest frame\n/meta.json   its ground truth\n")
            self.send_response(200)
            self.send_header("Content-Type", "text/plain; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        else:
            self.send_error(404, "only /stream.mjpg, /frame.jpg and /meta.json are served")

    def _stream(self, latest: _Latest) -> None:
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        server = self.server
        seen = 0
        with latest.cond:
            server.clients += 1  # type: ignore[attr-defined]
        try:
            while True:
                with latest.cond:
                    latest.cond.wait_for(lambda s=seen: latest.closed or latest.seq > s, timeout=1.0)
                    if latest.closed:
                        return
                    if latest.seq <= seen or latest.jpeg is None:
                        continue
                    jpeg, t, k, seen = latest.jpeg, latest.t_s, latest.frame, latest.seq
                head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                        f"Content-Length: {len(jpeg)}\r\nX-Timestamp: {t:.4f}\r\n"
                        f"X-Frame: {k}\r\n\r\n").encode("ascii")
                self.wfile.write(head + jpeg + b"\r\n")
                self.wfile.flush()
                server.frames_sent += 1  # type: ignore[attr-defined]
        except (BrokenPipeError, ConnectionResetError, TimeoutError, OSError):
            return  # the client went away
        finally:
            with latest.cond:
                server.clients -= 1  # type: ignore[attr-defined]


class MjpegServer:
    """An MJPEG-over-HTTP server in a background thread (see the module notes).

    Parameters
    ----------
    host : str
        Loopback address to bind (default 127.0.0.1).
    port : int
        TCP port (0 = any free port; :attr:`port` tells which).
    jpeg_quality : int
        JPEG quality of :meth:`publish` (10..100, default 85).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, jpeg_quality: int = 85) -> None:
        if not _is_loopback(host):
            raise MjpegError(f"the simulated camera is served on 127.0.0.1 only, got {host!r}")
        if not 10 <= int(jpeg_quality) <= 100:
            raise MjpegError(f"jpeg_quality must be 10..100, got {jpeg_quality!r}")
        self.jpeg_quality = int(jpeg_quality)
        self._latest = _Latest()
        try:
            self._httpd = ThreadingHTTPServer((host, int(port)), _Handler)
        except OSError as exc:
            raise MjpegError(f"cannot serve HTTP on {host}:{port}: {exc.strerror}") from None
        self._httpd.daemon_threads = True
        self._httpd.latest = self._latest  # type: ignore[attr-defined]
        self._httpd.clients = 0  # type: ignore[attr-defined]
        self._httpd.frames_sent = 0  # type: ignore[attr-defined]
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="mjpeg-server", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        """The stream's URL, ``http://127.0.0.1:PORT/stream.mjpg``."""
        return f"http://{self._httpd.server_address[0]}:{self.port}/stream.mjpg"

    @property
    def clients(self) -> int:
        """Stream clients connected now."""
        return int(self._httpd.clients)  # type: ignore[attr-defined]

    @property
    def frames_sent(self) -> int:
        """Frames written to stream clients, all clients together."""
        return int(self._httpd.frames_sent)  # type: ignore[attr-defined]

    def publish(self, image: np.ndarray, t_s: float = 0.0, frame: int = -1,
                meta: dict | None = None) -> bytes:
        """Encode ``image`` and make it the newest frame; returns the JPEG bytes.

        ``meta`` (JSON-serialisable) is served at ``/meta.json`` with it.
        """
        jpeg = encode_jpeg(image, self.jpeg_quality)
        self.publish_jpeg(jpeg, t_s, frame, meta)
        return jpeg

    def publish_jpeg(self, jpeg: bytes, t_s: float = 0.0, frame: int = -1,
                     meta: dict | None = None) -> None:
        """Make already-encoded JPEG bytes the newest frame."""
        body = json.dumps(meta if meta is not None else {}, allow_nan=False).encode("utf-8")
        lat = self._latest
        with lat.cond:
            lat.meta = body
            lat.jpeg, lat.t_s, lat.frame = bytes(jpeg), float(t_s), int(frame)
            lat.seq += 1
            lat.cond.notify_all()

    def close(self) -> None:
        """Stop serving (stream clients see the connection close); idempotent."""
        with self._latest.cond:
            if self._latest.closed:
                return
            self._latest.closed = True
            self._latest.cond.notify_all()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> MjpegServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class MjpegReader:
    """Reads an MJPEG-over-HTTP stream (``multipart/x-mixed-replace``) frame by frame.

    ``read()`` has ``cv2.VideoCapture``'s shape: ``(True, image)`` or ``(False, None)`` at the
    end of the stream; :attr:`timestamp_s` and :attr:`frame_index` are the last part's
    ``X-Timestamp`` / ``X-Frame`` (None when the server sends none). Blocking I/O with a
    timeout; only loopback URLs.

    Parameters
    ----------
    url : str
        ``http://127.0.0.1:PORT/stream.mjpg``.
    timeout_s : float
        Socket timeout for connecting and for each read.
    """

    def __init__(self, url: str, timeout_s: float = 5.0) -> None:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "http" or not parts.hostname or not _is_loopback(parts.hostname):
            raise MjpegError(f"expected http://127.0.0.1:PORT/..., got {url!r}")
        self._conn = http.client.HTTPConnection(parts.hostname, parts.port or 80, timeout=timeout_s)
        try:
            self._conn.request("GET", parts.path or "/")
            self._resp = self._conn.getresponse()
        except OSError as exc:
            self._conn.close()
            raise MjpegError(f"cannot open {url}: {exc}") from None
        ctype = self._resp.getheader("Content-Type", "")
        if self._resp.status != 200 or "multipart/x-mixed-replace" not in ctype:
            self._conn.close()
            raise MjpegError(f"{url} answered {self._resp.status} {ctype!r}, not an MJPEG stream")
        self.timestamp_s: float | None = None
        self.frame_index: int | None = None
        self.frames = 0

    def _line(self) -> bytes:
        return self._resp.readline(65537)

    def read(self) -> tuple[bool, np.ndarray | None]:
        """The next frame as uint8 H×W×3 BGR."""
        try:
            line = self._line()
            while line in (b"\r\n", b"\n"):
                line = self._line()
            if not line:
                return False, None
            if not line.startswith(b"--"):
                raise MjpegError(f"expected a part boundary, got {line[:40]!r}")
            headers = {}
            while True:
                line = self._line()
                if not line:
                    return False, None
                if line in (b"\r\n", b"\n"):
                    break
                key, _, value = line.decode("latin-1").partition(":")
                headers[key.strip().lower()] = value.strip()
            length = int(headers.get("content-length", "-1"))
            if length <= 0:
                raise MjpegError("a part without Content-Length")
            data = self._resp.read(length)
            if len(data) < length:
                return False, None
        except (OSError, ValueError) as exc:
            raise MjpegError(f"broken MJPEG stream: {exc}") from None
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise MjpegError("a part that is not a decodable JPEG")
        ts = headers.get("x-timestamp")
        self.timestamp_s = float(ts) if ts is not None else None
        fi = headers.get("x-frame")
        self.frame_index = int(fi) if fi is not None else None
        self.frames += 1
        return True, image

    def release(self) -> None:
        self._conn.close()

    def __enter__(self) -> MjpegReader:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
