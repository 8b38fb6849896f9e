"""Any registered tracker in a child process of its own: :class:`ProcessTracker`.

The pipelined lock-step loop (:mod:`follow.lockstep`) runs the tracker on one frame while
the main thread renders the next and decides the last. In one interpreter the two share the
GIL, and the tracker takes it back dozens of times a frame — after each compiled kernel, FFT
and OpenCV call — each time waiting for the other thread to let go of it. Measured on this
project's 2-core machine: KAOT's update beside a thread that runs Python took 49 ms instead
of 6.8 ms (switch interval 1 ms), and the overlapped loop gained 1.1–1.3× over the serial one
where the stages promise 1.7×. In a process of its own the tracker has its own interpreter.

The proxy is a :class:`~tracker.base.Tracker`: ``init`` and ``update`` send the frame
through a pipe (≈ 0.3 ms a round trip for 640×480×3) and wait for the answer, without the
GIL. The child computes exactly what the tracker computes in-process (same code, same
inputs, one call at a time, in order), so a run's numbers do not depend on where it ran.
Errors the tracker raises (:class:`~tracker.base.TrackerError` and the rest) come back as
themselves; a child that died or does not answer raises :class:`TrackerProcessError`.

The child is started with the ``spawn`` method (safe beside threads); like every
``multiprocessing`` program, a script that creates one must guard its entry point with
``if __name__ == "__main__":``.
"""

from __future__ import annotations

import logging
import multiprocessing
import pickle
import threading
from typing import Any

import numpy as np

from tracker.base import Box, TrackerError, TrackResult, check_frame

__all__ = ["ProcessTracker", "TrackerProcessError"]

log = logging.getLogger(__name__)

#: Seconds to wait for the child to start (imports, the tracker's construction).
START_TIMEOUT_S = 60.0
#: Seconds to wait for one ``init`` / ``update`` (a first call loads compiled kernels).
CALL_TIMEOUT_S = 60.0


class TrackerProcessError(RuntimeError):
    """The tracker's child process failed to start, died, or stopped answering."""


class ProcessTracker:
    """``tracker.create(name, **params)`` in a child process, behind the Tracker interface.

    Parameters
    ----------
    name : str
        Registry name (``tracker.available()``).
    **params
        Keyword arguments for ``tracker.create`` (picklable).

    Raises
    ------
    UnknownTrackerError, TypeError, ...
        Whatever ``tracker.create`` raises in the child, as itself.
    TrackerProcessError
        The child did not start within :data:`START_TIMEOUT_S`.

    Use :meth:`close` (or ``with``) to end the child; it also ends when this process does.
    """

    def __init__(self, name: str, **params: Any) -> None:
        self.name = name
        self._lock = threading.Lock()  # one call at a time, whichever thread makes it
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_end = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_serve, args=(child_end, name, params), daemon=True,
                                 name=f"tracker-{name}")
        self._proc.start()
        child_end.close()
        self._closed = False
        try:
            self.description = self._answer(START_TIMEOUT_S, "start")
        except BaseException:
            self.close()
            raise

    # -- the Tracker interface -----------------------------------------------------------------
    def init(self, frame: np.ndarray, box: Box) -> None:
        """Start tracking the object inside ``box`` of ``frame`` (in the child)."""
        self._call("init", check_frame(frame), box)

    def update(self, frame: np.ndarray) -> TrackResult:
        """Locate the object in the next frame (in the child)."""
        return self._call("update", check_frame(frame), None)

    # -- life cycle ------------------------------------------------------------------------------
    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def close(self) -> None:
        """End the child (asked first, then terminated if it does not go within 5 s; a call
        still in flight on another thread is waited for up to 5 s)."""
        if self._closed:
            return
        self._closed = True
        idle = self._lock.acquire(timeout=5.0)
        try:
            if idle:
                self._conn.send(("close", None, None))
        except (OSError, ValueError):
            pass  # already gone
        finally:
            if idle:
                self._lock.release()
        self._proc.join(5.0 if idle else 0.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        self._conn.close()

    def __enter__(self) -> ProcessTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the pipe --------------------------------------------------------------------------------
    def _call(self, op: str, frame: np.ndarray, box):
        frame = np.ascontiguousarray(frame)
        with self._lock:
            if self._closed:
                raise TrackerProcessError(f"tracker process {self.name!r} is closed")
            try:
                self._conn.send((op, frame.shape, box))
                self._conn.send_bytes(memoryview(frame).cast("B"))
            except (OSError, ValueError) as exc:
                raise TrackerProcessError(self._gone(f"could not send it a frame ({exc})")) from exc
            return self._answer(CALL_TIMEOUT_S, op)

    def _answer(self, timeout_s: float, what: str):
        try:
            ready = self._conn.poll(timeout_s)
        except (OSError, ValueError) as exc:
            raise TrackerProcessError(self._gone(f"the pipe failed during {what} ({exc})")) from exc
        if not ready:
            raise TrackerProcessError(f"tracker process {self.name!r} did not answer {what} "
                                      f"within {timeout_s:g} s")
        try:
            status, value = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise TrackerProcessError(self._gone(f"it ended during {what}")) from exc
        if status == "error":
            raise value
        return value

    def _gone(self, what: str) -> str:
        self._proc.join(0.5)
        code = self._proc.exitcode
        return (f"tracker process {self.name!r} (pid {self._proc.pid}): {what}"
                + (f"; exit code {code}" if code is not None else ""))


def _serve(conn, name: str, params: dict) -> None:  # pragma: no cover - runs in the child
    """The child: create the tracker, then answer init / update requests until told to close
    or the parent goes away. Ctrl-C in a terminal reaches the whole process group: the child
    ignores it and lets the parent end it (close, or the pipe's end when the parent exits)."""
    import signal

    import tracker

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    try:
        trk = tracker.create(name, **params)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", _sendable(exc)))
        return
    conn.send(("ok", tracker.available().get(name.lower(), name)))
    while True:
        try:
            op, shape, box = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if op == "close":
            return
        try:
            frame = np.empty(shape, dtype=np.uint8)  # a new array a call, as in-process
            conn.recv_bytes_into(memoryview(frame).cast("B"))
        except Exception:  # noqa: BLE001 - the parent is gone, or the pipe is out of step
            return
        try:
            value = trk.init(frame, box) if op == "init" else trk.update(frame)
            reply = ("ok", value)
        except Exception as exc:  # noqa: BLE001 - the parent raises it
            reply = ("error", _sendable(exc))
        conn.send(reply)


def _sendable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a TrackerError (a TrackerProcessError for what is
    not a tracker error) with its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        kind = TrackerError if isinstance(exc, TrackerError) else TrackerProcessError
        return kind(f"{type(exc).__name__}: {exc}")
