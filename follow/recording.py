"""The run folder: status log, tlog, raw and annotated video, truth, metrics, plots.

A simulated run writes::

    RUN/status.jsonl      one StatusRecord per tick (follow.status; JSON lines)
    RUN/truth.jsonl       the simulator's truth per frame (target, vehicle, box, visibility)
    RUN/flight.tlog       every MAVLink packet the app received and sent (link.tlog)
    RUN/raw.mp4           the camera frames as the tracker saw them (mp4v)
    RUN/annotated.mp4     the same with box, confidence, state and commands drawn (mp4v)
    RUN/summary.json      options, configuration, metrics (see :func:`scenario_metrics`)
    RUN/config.toml       the configuration the run used (loadable with --config)
    RUN/topdown.png       paths of drone and person, seen from above
    RUN/timeseries.png    distance, image error and commands over time

Metrics are computed from the status records and the truth only (:func:`scenario_metrics`), so
the same numbers come out of a folder read back later.
"""

from __future__ import annotations

import json
import logging
import math
import pathlib
import queue
import threading
from collections.abc import Sequence

import numpy as np

from follow.config import FollowConfig, default_config_toml
from follow.status import StatusRecord, StatusWriter

__all__ = [
    "RecordingError",
    "RunRecorder",
    "annotate",
    "scenario_metrics",
    "limit_violations",
    "write_plots",
    "write_summary",
    "new_run_dir",
    "OCCLUDED_BELOW",
    "json_safe",
]

log = logging.getLogger(__name__)

#: A target in the image with less than this share of its silhouette visible counts as occluded.
OCCLUDED_BELOW = 0.3


class RecordingError(OSError):
    """The run folder cannot be created or written."""


def new_run_dir(parent: str | pathlib.Path, stem: str) -> pathlib.Path:
    """A new, empty folder ``parent/stem`` (``stem-2``, ``stem-3`` … if taken)."""
    parent = pathlib.Path(parent)
    for i in range(1, 10000):
        p = parent / (stem if i == 1 else f"{stem}-{i}")
        try:
            p.mkdir(parents=True, exist_ok=False)
            return p
        except FileExistsError:
            continue
        except OSError as exc:
            raise RecordingError(f"cannot create run folder {p}: {exc.strerror}") from exc
    raise RecordingError(f"no free run folder name under {parent}")


# ---------------------------------------------------------------------------------------------
# drawing

_GREEN, _ORANGE, _WHITE, _RED = (60, 200, 60), (0, 160, 255), (235, 235, 235), (40, 40, 230)


def annotate(image: np.ndarray, rec: StatusRecord, truth=None, threshold: float = 0.5) -> np.ndarray:
    """A copy of ``image`` with the tracker box, confidence, state and commands drawn.

    Green box: confidence at or above ``threshold``; orange: below. A thin white box is the
    simulator's truth when given.
    """
    import cv2

    img = image.copy()
    h, w = img.shape[:2]
    if truth is not None and truth.box is not None:
        x, y, bw, bh = truth.box
        cv2.rectangle(img, (int(x), int(y)), (int(x + bw), int(y + bh)), _WHITE, 1)
    if rec.box is not None:
        x, y, bw, bh = rec.box
        ok = rec.confidence is not None and rec.confidence >= threshold
        colour = _GREEN if ok else _ORANGE
        cv2.rectangle(img, (int(round(x)), int(round(y))), (int(round(x + bw)), int(round(y + bh))),
                      colour, 2)
        conf = "-" if rec.confidence is None else f"{rec.confidence:.2f}"
        cv2.putText(img, conf, (int(x), max(int(y) - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    colour, 1, cv2.LINE_AA)
    cv2.drawMarker(img, (w // 2, h // 2), _WHITE, cv2.MARKER_CROSS, 12, 1)
    t_show = truth.world_t_s if truth is not None else rec.t_s
    lines = [f"t {t_show:6.2f} s  {rec.state.upper()}  {rec.vehicle_mode}"]
    if rec.cmd_vel_ned_mps is not None:
        vn, ve, vd = rec.cmd_vel_ned_mps
        lines.append(f"v N{vn:+.1f} E{ve:+.1f} D{vd:+.1f} m/s  yaw {math.degrees(rec.cmd_yaw_rate_rads or 0):+.0f} deg/s")
    else:
        lines.append("no command")
    if rec.cmd_gimbal_pitch_rad is not None:
        lines.append(f"gimbal {math.degrees(rec.cmd_gimbal_pitch_rad):+.0f} deg")
    if rec.fix_range_m is not None:
        lines.append(f"range {rec.fix_range_m:.1f} m ({rec.fix_method})")
    if truth is not None:
        lines.append(f"true dist {truth.distance_m:.1f} m")
    scale = 0.42 if w <= 400 else 0.5
    step = int(16 * scale / 0.42)
    cv2.rectangle(img, (0, 0), (int(w * 0.62), 6 + step * len(lines)), (0, 0, 0), -1)
    for i, text in enumerate(lines):
        colour = _RED if i == 0 and rec.state in ("hold", "lost", "pilot_override", "link_lost") else _WHITE
        cv2.putText(img, text, (4, step * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1,
                    cv2.LINE_AA)
    return img


# ---------------------------------------------------------------------------------------------
# recorder


class RunRecorder:
    """Writes a run folder while the run goes (status log, truth, videos).

    Every tick goes, in order, to a writer thread through a bounded queue: the loop hands the
    tick over (a queue put) and goes on, while the thread writes the status line, the truth
    line, the raw frame and the annotated frame (OpenCV's drawing and video encoding release
    the GIL, so on two cores this runs beside the tracker). Nothing is dropped: when the queue
    is full (the disk or the encoder is slower than the loop) the loop waits for room. One
    thread writes everything, so every file is in tick order.

    A writer error (disk full, a closed file) is raised as :class:`RecordingError` from the
    next call, from :meth:`flush`, or logged by :meth:`close`. A process killed without
    :meth:`close` loses the ticks still queued (at most ``queue_ticks``) besides the torn last
    line that :mod:`follow.status` allows for; ``threaded=False`` writes each tick before the
    call returns instead. The lock-step runner also has its tlog written here
    (:meth:`call_soon`), in order with the ticks.

    Parameters
    ----------
    folder : path
        An existing folder (see :func:`new_run_dir`).
    fps : float
        Frame rate of the videos (frames per second).
    video : bool
        Write raw.mp4 and annotated.mp4.
    threshold : float
        Confidence threshold (box colour in the annotated video).
    truth : bool
        Write truth.jsonl (the simulator's truth; False for a run without one).
    threaded : bool
        Write on a writer thread (True) or in the caller's thread.
    queue_ticks : int
        Items the writer thread may lag behind — ticks and :meth:`call_soon` calls (1..1024;
        a tick holds a reference to its frame: 32 ticks of 1280×720 are 88 MB).
    """

    def __init__(self, folder, fps: float, video: bool = True, threshold: float = 0.5, *,
                 truth: bool = True, threaded: bool = True, queue_ticks: int = 32) -> None:
        if not (isinstance(queue_ticks, int) and 1 <= queue_ticks <= 1024):
            raise ValueError(f"queue_ticks must be an int in 1..1024, got {queue_ticks!r}")
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        self.folder = pathlib.Path(folder)
        self.fps = float(fps)
        self.threshold = threshold
        try:
            self.status = StatusWriter(self.folder / "status.jsonl")
        except OSError as exc:
            raise RecordingError(f"cannot write {self.folder / 'status.jsonl'}: {exc}") from exc
        self._truth = None
        if truth:
            try:
                self._truth = open(self.folder / "truth.jsonl", "w", encoding="utf-8")  # noqa: SIM115
            except OSError as exc:
                self.status.close()
                raise RecordingError(f"cannot write {self.folder / 'truth.jsonl'}: {exc.strerror}") from exc
        self._video = video
        self._raw = self._ann = None
        self.ticks_written = 0
        self.frames_written = 0
        self._error: BaseException | None = None
        self._reported = False
        self._closed = False
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=queue_ticks)
            self._thread = threading.Thread(target=self._writer, name="recorder", daemon=True)
            self._thread.start()

    @property
    def tlog_path(self) -> pathlib.Path:
        return self.folder / "flight.tlog"

    @property
    def files(self) -> list[str]:
        """The names of the files this recorder writes."""
        out = ["status.jsonl"] + (["truth.jsonl"] if self._truth is not None else [])
        return out + (["raw.mp4", "annotated.mp4"] if self._video else [])

    def _open_videos(self, size: tuple[int, int]) -> None:
        import cv2

        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        self._raw = cv2.VideoWriter(str(self.folder / "raw.mp4"), fourcc, self.fps, size)
        self._ann = cv2.VideoWriter(str(self.folder / "annotated.mp4"), fourcc, self.fps, size)
        if not (self._raw.isOpened() and self._ann.isOpened()):
            raise RecordingError(f"OpenCV cannot write mp4v video in {self.folder}")

    def _write(self, image: np.ndarray | None, rec: StatusRecord, truth) -> None:
        self.status.write(rec)
        if truth is not None and self._truth is not None:
            self._truth.write(json.dumps(truth.to_dict(), allow_nan=False) + "\n")
        if self._video and image is not None:
            if self._raw is None:
                self._open_videos((image.shape[1], image.shape[0]))
            self._raw.write(image)
            self._ann.write(annotate(image, rec, truth, self.threshold))
            self.frames_written += 1
        self.ticks_written += 1

    def _writer(self) -> None:
        q = self._queue
        while True:
            item = q.get()
            try:
                if item is None:
                    return
                if self._error is None:
                    try:
                        if callable(item):
                            item()
                        else:
                            self._write(*item)
                    except BaseException as exc:  # noqa: BLE001 - handed to the loop's thread
                        log.error("recording failed: %s", exc)
                        self._error = exc
                # after an error the queue is still drained, so the loop never waits forever
            finally:
                q.task_done()

    def _raise_error(self) -> None:
        exc = self._error
        if exc is not None:
            self._reported = True
            if isinstance(exc, RecordingError):
                raise exc
            raise RecordingError(f"recording in {self.folder} failed: {type(exc).__name__}: {exc}") from exc

    def __call__(self, image: np.ndarray | None, rec: StatusRecord, truth=None) -> None:
        """One tick: the record, the truth, the raw and the annotated frame (``image`` None: a
        tick without a frame, status only). The image must not be changed afterwards."""
        if self._closed:
            raise RecordingError(f"the recorder of {self.folder} is closed")
        if self._queue is None:
            try:
                self._write(image, rec, truth)
            except RecordingError:
                raise
            except (OSError, ValueError) as exc:
                raise RecordingError(f"recording in {self.folder} failed: {exc}") from exc
            return
        self._raise_error()
        self._queue.put((image, rec, truth))

    def call_soon(self, fn) -> None:
        """Run ``fn()`` on the writer thread after the ticks handed over before it (in the
        caller's thread without one) — other files of the run written in the same order, off
        the loop's thread (the lock-step runner's tlog). Its exceptions count as writer errors."""
        if self._closed:
            raise RecordingError(f"the recorder of {self.folder} is closed")
        if self._queue is None:
            try:
                fn()
            except (OSError, ValueError) as exc:
                raise RecordingError(f"recording in {self.folder} failed: {exc}") from exc
            return
        self._raise_error()
        self._queue.put(fn)

    def flush(self) -> None:
        """Wait until every tick handed over is written; raise the writer's error if any."""
        if self._queue is not None and not self._closed:
            self._queue.join()
        self._raise_error()

    def close(self) -> None:
        """Write what is queued, then close the files. A writer error not raised before is
        logged (call :meth:`flush` first to get it as an exception)."""
        if self._closed:
            return
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        self._closed = True
        self.status.close()
        if self._truth is not None:
            self._truth.close()
        for v in (self._raw, self._ann):
            if v is not None:
                v.release()
        if self._error is not None and not self._reported:
            log.error("the run folder %s is incomplete: %s", self.folder, self._error)


# ---------------------------------------------------------------------------------------------
# metrics


def limit_violations(records: Sequence[StatusRecord], config: FollowConfig,
                     setpoints: Sequence[Sequence[float]] = (), eps: float = 1e-6) -> dict[str, int]:
    """Count commands beyond the configured limits: every record's command, and every setpoint
    the link sent (``(t, vn, ve, vd, yaw_rate)`` samples)."""
    lim = config.limits
    out = {"speed": 0, "climb": 0, "descent": 0, "yaw_rate": 0, "gimbal": 0, "link_setpoint": 0}

    def check(vn, ve, vd, yr) -> list[str]:
        bad = []
        if math.hypot(vn, ve) > lim.max_horizontal_speed_mps + eps:
            bad.append("speed")
        if -vd > lim.max_climb_rate_mps + eps:
            bad.append("climb")
        if vd > lim.max_descent_rate_mps + eps:
            bad.append("descent")
        if abs(yr) > lim.max_yaw_rate_rads + eps:
            bad.append("yaw_rate")
        return bad

    for r in records:
        if r.cmd_vel_ned_mps is not None:
            for k in check(*r.cmd_vel_ned_mps, r.cmd_yaw_rate_rads or 0.0):
                out[k] += 1
        g = r.cmd_gimbal_pitch_rad
        if g is not None and not (lim.gimbal_min_pitch_rad - eps <= g <= lim.gimbal_max_pitch_rad + eps):
            out["gimbal"] += 1
    for s in setpoints:
        if check(*s[1:5]):
            out["link_setpoint"] += 1
    out["total"] = sum(out.values())
    return out


def _pct(x: np.ndarray) -> float | None:
    return float(100.0 * np.mean(x)) if x.size else None


def scenario_metrics(records: Sequence[StatusRecord], truth: Sequence, config: FollowConfig,
                     width_px: int, height_px: int, *, setpoints=(), override_at_s: float | None = None,
                     setpoints_after_override: int = 0, gimbal_after_override: int = 0,
                     settle_s: float = 5.0) -> dict:
    """The issue's closed-loop metrics of one run.

    * ``in_image_pct``: frames with the target's body centre inside the image, among frames
      where it is not occluded (occluded: in the image with < 30 % of its silhouette visible).
    * ``distance_ok_pct``: after the first ``settle_s`` seconds, frames whose true horizontal
      distance is within ±2 m of the set distance.
    * ``centre_err_median_pct``: median distance of the target's centre from the image centre,
      % of the image width (frames with the target in the image).
    * ``limit_violations``: :func:`limit_violations`.
    * ``reacquisitions``: re-acquisitions after a hold (status text), ``coast_recoveries``:
      COAST → FOLLOW.
    * ``commands_after_override``: setpoints and gimbal commands the link sent after the
      pilot's switch, and ticks that still produced a command.
    """
    n = len(truth)
    if n == 0 or len(records) != n:
        raise ValueError(f"need one truth per record, got {len(records)} records, {n} truths")
    t0 = truth[0].t_s
    t = np.array([tr.t_s - t0 for tr in truth])
    in_img = np.array([tr.in_image for tr in truth])
    vis = np.array([tr.visible_fraction for tr in truth])
    occluded = in_img & (vis < OCCLUDED_BELOW)
    dist = np.array([tr.distance_m for tr in truth])
    d_err = np.abs(dist - config.control.follow_distance_m)
    late = t >= settle_s
    cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    centres = np.array([tr.centre_px for tr in truth if tr.in_image and tr.centre_px is not None])
    centre_err = (np.hypot(centres[:, 0] - cx, centres[:, 1] - cy) if centres.size
                  else np.zeros(0))
    states = [r.state for r in records]
    trans = list(zip(states[:-1], states[1:], strict=True))
    after = []
    if override_at_s is not None:
        after = [r for r in records if r.t_s > override_at_s and r.cmd_vel_ned_mps is not None]
    lv = limit_violations(records, config, setpoints)
    total_ms = np.array([r.timings_ms.get("total", math.nan) for r in records])
    track_ms = np.array([r.timings_ms["track"] for r in records if "track" in r.timings_ms])
    shares = {s: round(100.0 * states.count(s) / n, 2) for s in dict.fromkeys(states)}
    first_follow = next((tr.t_s - t0 for tr, r in zip(truth, records, strict=True)
                         if r.state == "follow"), None)
    return {
        "frames": n,
        "sim_time_s": round(float(t[-1] + (t[1] - t[0] if n > 1 else 0.0)), 3),
        "in_image_pct": _pct(in_img[~occluded]),
        "occluded_pct": _pct(occluded),
        "distance_ok_pct": _pct(d_err[late] <= 2.0),
        "distance_err_median_m": float(np.median(d_err[late])) if late.any() else None,
        "distance_err_p95_m": float(np.percentile(d_err[late], 95)) if late.any() else None,
        "centre_err_median_pct": (float(100.0 * np.median(centre_err) / width_px)
                                  if centre_err.size else None),
        "limit_violations": lv,
        "reacquisitions": sum(1 for r in records if r.statustext == "follow: target re-acquired"),
        "coast_recoveries": sum(1 for a, b in trans if a == "coast" and b == "follow"),
        "override_at_s": None if override_at_s is None else round(override_at_s - t0, 3),
        "commands_after_override": {
            "setpoints_sent": int(setpoints_after_override),
            "gimbal_or_command_packets": int(gimbal_after_override),
            "ticks_with_command": len(after),
        },
        "first_follow_s": first_follow,
        "final_state": states[-1],
        "state_share_pct": shares,
        "tick_ms_median": float(np.nanmedian(total_ms)) if total_ms.size else None,
        "tick_ms_p99": float(np.nanpercentile(total_ms, 99)) if total_ms.size else None,
        "track_ms_median": float(np.median(track_ms)) if track_ms.size else None,
    }


# ---------------------------------------------------------------------------------------------
# plots


def write_plots(folder, records: Sequence[StatusRecord], truth: Sequence, config: FollowConfig,
                title: str = "") -> list[pathlib.Path]:
    """``topdown.png`` (paths from above) and ``timeseries.png`` (distance, image error,
    commands over time) with matplotlib's Agg backend. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    folder = pathlib.Path(folder)
    t0 = truth[0].t_s
    t = np.array([tr.t_s - t0 for tr in truth])
    tgt = np.array([tr.target_ne_m for tr in truth])
    veh = np.array([tr.vehicle_ned_m for tr in truth])
    states = [r.state for r in records]

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    ax.plot(tgt[:, 1], tgt[:, 0], "-", color="tab:red", lw=2, label="person (truth)")
    ax.plot(veh[:, 1], veh[:, 0], "-", color="tab:blue", lw=1.5, label="drone")
    est = np.array([r.est_pos_ne_m for r in records if r.est_pos_ne_m is not None])
    if est.size:
        ax.plot(est[:, 1], est[:, 0], ".", color="tab:orange", ms=1.5, label="person (estimate)")
    for s, colour in (("coast", "gold"), ("hold", "black"), ("pilot_override", "magenta")):
        idx = [i for i, st in enumerate(states) if st == s]
        if idx:
            ax.plot(veh[idx, 1], veh[idx, 0], "o", ms=3, color=colour, label=f"drone in {s.upper()}")
    # every 5 s: a line of sight drone → person
    for i in range(0, len(t), max(1, int(round(5.0 / max(t[1] - t[0], 1e-6)))) if len(t) > 1 else 1):
        ax.plot([veh[i, 1], tgt[i, 1]], [veh[i, 0], tgt[i, 0]], "-", color="0.6", lw=0.7)
        ax.annotate(f"{t[i]:.0f}s", (tgt[i, 1], tgt[i, 0]), fontsize=7, color="tab:red")
    ax.plot(tgt[0, 1], tgt[0, 0], "o", color="tab:red")
    ax.plot(veh[0, 1], veh[0, 0], "s", color="tab:blue")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"top-down {title}".strip())
    top = folder / "topdown.png"
    fig.tight_layout()
    fig.savefig(top)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(9, 9), dpi=100, sharex=True)
    dist = np.array([tr.distance_m for tr in truth])
    d_set = config.control.follow_distance_m
    axes[0].plot(t, dist, label="true distance")
    axes[0].plot(t, [r.fix_range_m if r.fix_range_m is not None else np.nan for r in records], ".",
                 ms=1.5, label="measured range")
    axes[0].axhspan(d_set - 2, d_set + 2, color="tab:green", alpha=0.15, label="set ±2 m")
    axes[0].set_ylabel("distance (m)")
    axes[0].legend(fontsize=7, loc="upper right")
    ex = [r.bearing_err_rad for r in records]
    ey = [r.elevation_err_rad for r in records]
    axes[1].plot(t, [math.degrees(v) if v is not None else np.nan for v in ex], label="bearing error")
    axes[1].plot(t, [math.degrees(v) if v is not None else np.nan for v in ey], label="elevation error")
    axes[1].set_ylabel("image error (deg)")
    axes[1].legend(fontsize=7, loc="upper right")
    cmd = np.array([r.cmd_vel_ned_mps if r.cmd_vel_ned_mps is not None else (np.nan,) * 3 for r in records])
    axes[2].plot(t, np.hypot(cmd[:, 0], cmd[:, 1]), label="horizontal speed cmd (m/s)")
    axes[2].plot(t, -cmd[:, 2], label="climb cmd (m/s)")
    axes[2].plot(t, [math.degrees(r.cmd_yaw_rate_rads) / 10 if r.cmd_yaw_rate_rads is not None
                     else np.nan for r in records], label="yaw rate cmd (10 deg/s)")
    axes[2].axhline(config.limits.max_horizontal_speed_mps, color="tab:red", lw=0.8, ls="--")
    axes[2].set_ylabel("commands")
    axes[2].legend(fontsize=7, loc="upper right")
    names = ["idle", "confirm", "engage", "follow", "coast", "hold", "reacquire", "lost",
             "pilot_override", "link_lost"]
    axes[3].plot(t, [names.index(s) if s in names else -1 for s in states], drawstyle="steps-post")
    axes[3].set_yticks(range(len(names)), names, fontsize=7)
    axes[3].plot(t, [c if c is not None else np.nan for c in (r.confidence for r in records)],
                 color="tab:gray", lw=0.8)
    axes[3].set_ylabel("state / confidence")
    axes[3].set_xlabel("time (s)")
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    ts = folder / "timeseries.png"
    fig.savefig(ts)
    plt.close(fig)
    return [top, ts]


def write_summary(folder, run, metrics: dict) -> pathlib.Path:
    """``summary.json`` and ``config.toml`` of a :class:`SimRun`.

    summary.json holds what ``follow replay`` reads — ``tracker`` and ``options`` (``tracker``,
    ``tracker_params`` as the app used them, ``fps``, ``width_px``, ``height_px``) — and the
    speed, autopilot modes and metrics.
    """
    import dataclasses

    from follow.app import app_tracker_params

    folder = pathlib.Path(folder)
    opts = dataclasses.asdict(run.options)
    # the tracker's parameters as the app created it (its own settings and the run's
    # overrides), so that `follow replay` (which reads options.tracker and
    # options.tracker_params) builds the same tracker; applying them again is a no-op
    opts["tracker_params"] = app_tracker_params(run.options.tracker, run.options.tracker_params)
    data = {
        "kind": "follow sim",
        "tracker": run.options.tracker,
        "options": opts,
        # No "unix_offset_s": the lock-step tlog is stamped in the link clock itself (offset
        # 0), and `follow replay` matches the tlog to the status log exactly without it
        # (it is only indispensable for `follow run`, whose tlog is in Unix time).
        "speed": {
            "sim_time_s": run.sim_time_s,
            "wall_time_s": round(run.wall_time_s, 3),
            "speed_factor": round(run.speed_factor, 3),
            "setup_wall_s": round(run.setup_wall_s, 3),
        },
        "metrics": json_safe(metrics),
        "autopilot_modes": [[round(t - run.t0_s, 3), m, why] for t, m, why in run.autopilot_mode_log],
        "files": ["status.jsonl", "truth.jsonl", "flight.tlog", "raw.mp4", "annotated.mp4",
                  "config.toml", "topdown.png", "timeseries.png"],
    }
    path = folder / "summary.json"
    try:
        path.write_text(json.dumps(data, indent=2, allow_nan=False, default=_json_default) + "\n",
                        encoding="utf-8")
        (folder / "config.toml").write_text(default_config_toml(run.config), encoding="utf-8")
    except OSError as exc:
        raise RecordingError(f"cannot write {path}: {exc.strerror}") from exc
    return path


def json_safe(v):
    """``v`` with non-finite floats as None, dicts/lists/tuples cleaned recursively (strict JSON)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v


def _json_default(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "tolist"):
        return v.tolist()
    return str(v)
