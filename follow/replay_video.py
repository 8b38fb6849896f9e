"""Video in and out of a replay on worker threads: frames decoded ahead, annotated and encoded behind.

OpenCV's ``VideoCapture.read`` / ``grab`` and ``VideoWriter.write`` (and its drawing calls)
release the GIL, so on a machine with two cores the decoder and the encoder run beside the
tracker instead of before and after it. Both hand-overs are bounded queues of a few frames
(``queue_frames``): memory stays flat however long the video is, and a slow encoder slows the
replay down instead of piling frames up.

Order and content do not depend on the threads: frames reach the replay in file order, and
reach the encoder in the order they were put, so the outputs are the same as with
``threaded=False`` (the same work on the calling thread; tested). The replay treats a decoded
frame as read-only after the tracker has seen it (the tracker does not write into its input).

Timings: ``busy_s`` is the time a worker spent in OpenCV (wall clock of that thread, measured
with :func:`time.perf_counter`), so it shows what decoding or encoding costs even when it
overlaps the tracker. It is not written into replay outputs (which must be byte-identical).
"""

from __future__ import annotations

import logging
import math
import pathlib
import queue
import threading
import time
from collections.abc import Iterable, Iterator

import numpy as np

from follow.status import StatusRecord

__all__ = ["AnnotatedVideoWriter", "FrameReader", "VideoIOError", "annotate_replay_frame"]

log = logging.getLogger(__name__)

_END = "end"
_ERROR = "error"
_FRAME = "frame"
_MAGENTA = (255, 0, 255)


class VideoIOError(ValueError):
    """A video that cannot be opened, decoded or written."""


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    """Put ``item``, waiting for room, unless ``stop`` is set first. True if it was put."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.05)
            return True
        except queue.Full:
            continue
    return False


class FrameReader:
    """Sequential reader of a video file: frame ``n`` on request, ``n`` never decreasing.

    Parameters
    ----------
    path : path-like
        The video file.
    wanted : iterable of int, optional
        The frame indices that will be asked for (others are skipped with ``grab``, which
        does not convert them to BGR); None: every frame. Asking for a frame not in
        ``wanted`` raises :class:`VideoIOError`.
    threaded : bool
        Decode on a worker thread, ``queue_frames`` frames ahead (default); False: decode on
        request in the calling thread (same frames).
    queue_frames : int
        Decoded frames held at most (memory: ``queue_frames × H × W × 3`` bytes).

    Attributes
    ----------
    count : int
        Frames the container announces (0 if it does not say; can be wrong for cut files).
    fps : float
        Frame rate the container announces (0.0 if it does not say).
    ended_at : int or None
        Frames the file really held, once its end was reached.
    busy_s : float
        Seconds spent decoding (worker thread time; see module notes).
    """

    def __init__(self, path, wanted: Iterable[int] | None = None, *, threaded: bool = True,
                 queue_frames: int = 6) -> None:
        import cv2

        self.path = pathlib.Path(path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise VideoIOError(f"OpenCV cannot open the video {self.path}")
        self.count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self._wanted = None if wanted is None else frozenset(int(n) for n in wanted)
        self._last_wanted = max(self._wanted) if self._wanted else (-1 if self._wanted is not None else None)
        self.ended_at: int | None = None
        self.busy_s = 0.0
        self._last_n = -1
        self._last: np.ndarray | None = None
        self._finished = False
        self._stop = threading.Event()
        self._released = False
        self._gen = self._decode()
        self._q: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.Queue(maxsize=max(1, int(queue_frames)))
            self._thread = threading.Thread(target=self._worker, name="replay-decoder", daemon=True)
            self._thread.start()

    # -- decoding (worker thread, or the caller's when not threaded) ------------------------------
    def _decode(self) -> Iterator[tuple[str, object, object]]:
        pos = 0
        cap = self._cap
        while not self._stop.is_set():
            if self._last_wanted is not None and pos > self._last_wanted:
                yield (_END, None, None)  # nothing more will be asked for; the end is unknown
                return
            need = self._wanted is None or pos in self._wanted
            t0 = time.perf_counter()
            if need:
                ok, img = cap.read()
            else:
                ok, img = cap.grab(), None
            self.busy_s += time.perf_counter() - t0
            if not ok:
                yield (_END, pos, None)
                return
            if need:
                yield (_FRAME, pos, img)
            pos += 1

    def _worker(self) -> None:
        assert self._q is not None
        try:
            for item in self._gen:
                if not _put(self._q, item, self._stop):
                    return
        except Exception as exc:  # handed to the caller, raised there
            _put(self._q, (_ERROR, None, exc), self._stop)

    def _next_item(self):
        if self._q is None:
            try:
                return next(self._gen)
            except StopIteration:
                return (_END, None, None)
            except Exception as exc:
                return (_ERROR, None, exc)
        return self._q.get()

    # -- the replay's side ------------------------------------------------------------------------
    def get(self, n: int) -> np.ndarray | None:
        """Frame ``n`` (BGR uint8, H×W×3), or None where the video ends before it.

        Raises
        ------
        VideoIOError
            ``n`` below the last frame asked for, not in ``wanted``, or the decoder failed.
        """
        n = int(n)
        if n < self._last_n:
            raise VideoIOError(f"frame {n} requested after frame {self._last_n}")
        if n == self._last_n:
            return self._last
        if self._wanted is not None and n not in self._wanted:
            raise VideoIOError(f"frame {n} was not among the frames asked for")
        while not self._finished:
            kind, idx, payload = self._next_item()
            if kind == _ERROR:
                self._finished = True
                raise VideoIOError(f"decoding {self.path} failed: {payload}")
            if kind == _END:
                self._finished = True
                if idx is not None:
                    self.ended_at = int(idx)
                break
            if idx == n:
                self._last_n, self._last = n, payload
                return payload
        return None

    def close(self) -> None:
        """Stop the decoder and release the file (idempotent)."""
        if self._released:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
            if self._thread.is_alive():  # pragma: no cover - a decoder stuck inside OpenCV
                log.warning("the video decoder of %s did not stop", self.path)
                return
        self._released = True
        self._cap.release()

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def annotate_replay_frame(img: np.ndarray, rec: StatusRecord, flight: StatusRecord | None,
                          threshold: float) -> np.ndarray:
    """A copy of ``img`` with the replay's box, state and commands drawn
    (:func:`follow.recording.annotate`) and the flight's box and state in magenta."""
    import cv2

    from follow.recording import annotate

    out = annotate(img, rec, None, threshold)
    if flight is not None and flight.box is not None:
        x, y, bw, bh = flight.box
        cv2.rectangle(out, (int(round(x)), int(round(y))), (int(round(x + bw)), int(round(y + bh))),
                      _MAGENTA, 1)
        cv2.putText(out, f"flight: {flight.state}", (4, out.shape[0] - 6),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, _MAGENTA, 1, cv2.LINE_AA)
    return out


class AnnotatedVideoWriter:
    """Annotates replayed frames and encodes them (mp4v) behind the replay.

    Parameters
    ----------
    path : path-like
        The mp4 file to write.
    fps : float
        Frame rate written into the file.
    size_wh : (int, int)
        Frame width and height (px).
    threshold : float
        Confidence at which the box is drawn green instead of orange.
    threaded : bool
        Annotate and encode on a worker thread (default); False: in :meth:`put`.
    queue_frames : int
        Frames waiting for the encoder at most; :meth:`put` blocks when it is full.
    scale : float
        Size of the written frames relative to ``size_wh`` (0.1–1]; drawn at full size, then
        shrunk (area interpolation). 0.5 costs about a third of the full-size encoding.

    Attributes
    ----------
    frames : int
        Frames put.
    busy_s : float
        Seconds spent annotating and encoding (worker thread time; see module notes).
    """

    def __init__(self, path, fps: float, size_wh: tuple[int, int], threshold: float, *,
                 threaded: bool = True, queue_frames: int = 6, scale: float = 1.0) -> None:
        import cv2

        self.path = pathlib.Path(path)
        self.threshold = float(threshold)
        if not (math.isfinite(scale) and 0.1 <= scale <= 1.0):
            raise VideoIOError(f"video scale must be in [0.1, 1], got {scale!r}")
        w, h = int(size_wh[0]), int(size_wh[1])
        self._out_wh = (w, h) if scale == 1.0 else (max(2, round(w * scale)), max(2, round(h * scale)))
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                       self._out_wh)
        if not self._writer.isOpened():
            raise VideoIOError(f"OpenCV cannot write mp4v video {self.path}")
        self.frames = 0
        self.busy_s = 0.0
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._closed = False
        self._q: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.Queue(maxsize=max(1, int(queue_frames)))
            self._thread = threading.Thread(target=self._worker, name="replay-encoder", daemon=True)
            self._thread.start()

    def _encode(self, img: np.ndarray, rec: StatusRecord, flight: StatusRecord | None) -> None:
        import cv2

        t0 = time.perf_counter()
        out = annotate_replay_frame(img, rec, flight, self.threshold)
        if out.shape[1] != self._out_wh[0] or out.shape[0] != self._out_wh[1]:
            out = cv2.resize(out, self._out_wh, interpolation=cv2.INTER_AREA)
        self._writer.write(out)
        self.busy_s += time.perf_counter() - t0

    def _worker(self) -> None:
        assert self._q is not None
        while True:
            item = self._q.get()
            if item is None:
                return
            if self._error is not None:
                continue  # drain: put() raises the error
            try:
                self._encode(*item)
            except Exception as exc:  # raised in the caller's thread
                self._error = exc

    def put(self, img: np.ndarray, rec: StatusRecord, flight: StatusRecord | None = None) -> None:
        """Queue one frame (not modified) with the replay's record and the flight's.

        Raises
        ------
        VideoIOError
            The writer failed on an earlier frame, or it is closed.
        """
        if self._closed:
            raise VideoIOError(f"{self.path}: the annotated video is already closed")
        if self._error is not None:
            raise VideoIOError(f"writing {self.path} failed: {self._error}")
        self.frames += 1
        if self._q is None:
            try:
                self._encode(img, rec, flight)
            except Exception as exc:
                self._error = exc
                raise VideoIOError(f"writing {self.path} failed: {exc}") from exc
            return
        self._q.put((img, rec, flight))

    def close(self) -> int:
        """Encode what is queued, finish the file; returns the frames written (idempotent).

        Raises
        ------
        VideoIOError
            The encoder failed.
        """
        if not self._closed:
            self._closed = True
            if self._thread is not None:
                assert self._q is not None
                self._q.put(None)
                self._thread.join()
            self._writer.release()
        if self._error is not None:
            raise VideoIOError(f"writing {self.path} failed: {self._error}")
        return self.frames

    def __enter__(self) -> AnnotatedVideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
