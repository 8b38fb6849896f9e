"""`follow replay` — offline replay of a recorded flight."""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

DESCRIPTION = """\
Replay a recorded flight offline: tracker, estimator, controller and state machine run again on
the recorded frames, at the recorded frame times, with the recorded telemetry standing in for
the vehicle; nothing is sent anywhere.

  follow replay runs/20261214-walk                       # same settings: same commands?
  follow replay runs/20261214-walk --tracker bacf        # what would another tracker have done?
  follow replay runs/20261214-walk --config gains.toml --frames 100:400
  follow replay --video flight.mp4 --telemetry flight.tlog --time-offset 12.4 --box 300,200,40,90

A run folder needs status.jsonl, flight.tlog and the camera video (raw.avi / raw.mkv / raw.mp4).
--config merges its keys over the run's config.toml. A foreign video plus autopilot log (.tlog;
ArduPilot .bin; PX4 .ulg with pyulog) needs --box; --time-offset is the log time (s after its
first record) of the video's first frame, or "auto" (estimated from the image's motion vs
the gyro: needs a turn or tilt while the video runs).

Writes to RUN_DIR/replay (or --out): status.jsonl, annotated.mp4 (magenta: the flight's box),
commands.png, comparison.csv and comparison.json (first divergence, largest difference per
command channel, state differences), config.toml, summary.json. The video is decoded ahead and
annotated.mp4 encoded behind the replay on worker threads; --no-video skips it (what-if sweeps:
the encoder is the largest cost after the tracker at 1280x720). Progress goes to stderr (one
line rewritten on a terminal, a line every 5 s in a log); the summary, with the speed against
real time and the time per frame of each stage, to stdout.

exit status: 0 replayed (differences are not an error), 1 the replay failed, 2 bad input.
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", nargs="?", default=None, metavar="RUN_DIR", help="recorded run folder")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (default RUN_DIR/replay)")
    parser.add_argument("--tracker", default=None, help="tracker registry name (default: the run's)")
    parser.add_argument("--config", default=None, metavar="FILE", help="TOML merged over the run's configuration")
    parser.add_argument("--box", default=None, metavar="x,y,w,h", help="start box (px) on the first replayed frame")
    parser.add_argument("--frames", default=None, metavar="A:B", help="frame range (A included, B not)")
    parser.add_argument("--video", default=None, metavar="FILE", help="camera video (default: the run's raw video)")
    parser.add_argument("--telemetry", default=None, metavar="LOG", help="foreign autopilot log (.tlog/.bin/.ulg)")
    parser.add_argument("--time-offset", default="0", metavar="S|auto",
                        help="foreign logs: log time (s) at the video's first frame (default 0); "
                        "auto: estimated from the image motion vs the gyro")
    parser.add_argument("--fps", type=float, default=None, help="foreign video frame rate (default: the file's)")
    parser.add_argument("--no-video", action="store_true", help="do not write annotated.mp4")
    parser.add_argument("--video-scale", type=float, default=1.0, metavar="F",
                        help="annotated.mp4 at F times the camera's size, 0.1-1 (default 1; 0.5 encodes ~3x faster)")
    parser.add_argument("--no-plots", action="store_true", help="do not write commands.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def _err(msg: str) -> int:
    print(f"follow replay: {msg}", file=sys.stderr)
    return 2


def parse_frames(text: str) -> tuple[int | None, int | None]:
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"--frames must be A:B (either may be empty), got {text!r}")
    try:
        a = int(parts[0]) if parts[0].strip() else None
        b = int(parts[1]) if parts[1].strip() else None
    except ValueError:
        raise ValueError(f"--frames must be A:B with whole numbers, got {text!r}") from None
    if (a is not None and a < 0) or (b is not None and b < 0) or (a is not None and b is not None and b <= a):
        raise ValueError(f"--frames {text}: need 0 <= A < B")
    return a, b


def run(args: argparse.Namespace) -> int:
    t_start = time.monotonic()
    from follow.commands.run import parse_box
    from follow.config import ConfigError
    from follow.recording import RecordingError, new_run_dir
    from follow.replay import ReplayError, ReplayOptions, compare, load_run, replay, write_outputs

    override = None
    if args.config is not None:
        try:
            override = pathlib.Path(args.config).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            return _err(f"cannot read --config {args.config}: {exc}")
    box = frames = None
    try:
        if args.box is not None:
            b = parse_box(args.box)
            box = (b.x, b.y, b.w, b.h)
        if args.frames is not None:
            frames = parse_frames(args.frames)
    except ValueError as exc:
        return _err(str(exc))
    if args.time_offset.strip().lower() == "auto":
        offset = None
    else:
        try:
            offset = float(args.time_offset)
        except ValueError:
            return _err(f"--time-offset must be seconds or 'auto', got {args.time_offset!r}")
        if not math.isfinite(offset):
            return _err("--time-offset must be a finite number of seconds")
    if not (math.isfinite(args.video_scale) and 0.1 <= args.video_scale <= 1.0):
        return _err(f"--video-scale must be in [0.1, 1], got {args.video_scale:g}")
    try:
        if args.telemetry is not None:
            from follow.foreign_logs import load_foreign

            if args.video is None:
                return _err("--telemetry needs --video FILE")
            if box is None:
                return _err("a foreign video needs --box x,y,w,h (the person on the first frame)")
            rec = load_foreign(args.video, args.telemetry, time_offset_s=offset, fps=args.fps,
                               config_text=override or "", tracker=args.tracker or "kaot")
        elif args.run_dir is None:
            return _err("give RUN_DIR, or --video FILE --telemetry LOG (see follow replay --help)")
        else:
            rec = load_run(args.run_dir, args.video)
        opts = ReplayOptions(tracker=args.tracker, config_toml=override, box=box, frames=frames)
        for note in rec.notes:
            print(f"follow replay: note: {note}", file=sys.stderr)
        if args.out:
            out = pathlib.Path(args.out)
        elif rec.folder is not None:
            out = new_run_dir(rec.folder, "replay")
        else:
            out = new_run_dir(pathlib.Path(args.video).parent, pathlib.Path(args.video).stem + "-replay")
        out.mkdir(parents=True, exist_ok=True)
        reporter = Progress(sys.stderr, span_s=_span_of(rec, opts), enabled=not args.no_progress)
        result = replay(rec, opts, progress=reporter, video_scale=args.video_scale,
                        annotated_video=None if args.no_video else out / "annotated.mp4")
        reporter.finish()
    except (ReplayError, ConfigError, RecordingError) as exc:
        return _err(str(exc))
    except OSError as exc:
        return _err(f"cannot create the output folder: {exc}")
    if not result.records:
        print("follow replay: nothing was replayed", file=sys.stderr)
        return 1
    comparison = None if rec.foreign else compare([t.flight for t in result.ticks], result.records)
    try:
        summary = write_outputs(out, rec, result, comparison, video=not args.no_video,
                                plots=not args.no_plots, options=opts)
    except (OSError, ReplayError) as exc:
        print(f"follow replay: cannot write the output: {exc}", file=sys.stderr)
        return 1
    for note in result.notes[len(rec.notes):]:
        print(f"follow replay: note: {note}", file=sys.stderr)
    total_s = time.monotonic() - t_start
    print(format_summary(summary, out, total_s, result))
    return 0


def _span_of(rec, opts) -> float:
    """Recorded seconds the replay will cover (for the progress line)."""
    ticks = rec.ticks
    if opts.frames is not None:
        a, b = opts.frames
        ticks = [t for t in ticks if t.frame_index is not None
                 and (a is None or t.frame_index >= a) and (b is None or t.frame_index < b)]
    return ticks[-1].t_s - ticks[0].t_s if len(ticks) > 1 else 0.0


class Progress:
    """Progress of a replay on ``stream``: one line rewritten in place on a terminal, a new
    line every ``every_s`` seconds otherwise (log files). Shows ticks and recorded seconds
    done, the speed against real time so far, the time left and the replay's state."""

    def __init__(self, stream, span_s: float, *, enabled: bool = True, every_s: float | None = None,
                 clock=time.monotonic) -> None:
        self.stream = stream
        self.span_s = float(span_s)
        self.enabled = enabled
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 5.0)
        self.clock = clock
        self._t0 = None
        self._last = -math.inf
        self._t_first = None
        self._open_line = False

    def __call__(self, done: int, total: int, rec) -> None:
        now = self.clock()
        if self._t0 is None:
            self._t0, self._t_first = now, rec.t_s
        if not self.enabled or (now - self._last < self.every_s and done < total):
            return
        self._last = now
        elapsed = now - self._t0
        rec_s = rec.t_s - self._t_first
        speed = rec_s / elapsed if elapsed > 0 and rec_s > 0 else None
        left = (self.span_s - rec_s) / speed if speed else None
        text = (f"follow replay: {done}/{total} ticks ({100.0 * done / max(total, 1):5.1f} %)  "
                f"{rec_s:6.1f}/{self.span_s:.1f} s  "
                + (f"{speed:4.2f}x real time  " if speed else "")
                + (f"{left:4.0f} s left  " if left is not None and done < total else "")
                + f"{rec.state}")
        if self.tty:
            print("\r" + text.ljust(100), end="", file=self.stream, flush=True)
            self._open_line = True
        else:
            print(text, file=self.stream, flush=True)

    def finish(self) -> None:
        if self._open_line:
            print(file=self.stream, flush=True)
            self._open_line = False


def format_summary(s: dict, out, total_s: float | None = None, result=None) -> str:
    """The end-of-replay summary: what was replayed, how it compares with the flight, how fast."""
    lines = [f"replay folder       {out}",
             f"tracker             {s['tracker']}",
             f"ticks / frames      {s['ticks']} / {s['frames']}  ({s['span_s']:.1f} s recorded)",
             f"final state         {s['final_state']}  ("
             + ", ".join(f"{k} {v:g} %" for k, v in s.get("state_share_pct", {}).items()) + ")"]
    if s.get("stopped_early"):
        lines.append(f"stopped early       {s['stopped_early']}")
    c = s.get("comparison")
    if c:
        if c["identical"]:
            lines.append(f"vs flight           identical (every command within {c['tolerance']:g})")
        else:
            fd = c["first_divergence"]
            if fd:
                lines.append(f"first divergence    t={fd['t_s']:.3f} s (tick {fd['tick']}): {fd['stage']}")
            for ch, d in c["channels"].items():
                if d["max_abs"] or d["presence_differs"]:
                    lines.append(f"  {ch:<18}max |diff| {d['max_abs']:.4g} at {d['at_s']} s, "
                                 f"{d['ticks_differ']} ticks differ, {d['presence_differs']} with/without command")
            lines.append(f"  state             {c['state_mismatch_ticks']} ticks differ; final "
                         f"{c['flight_final_state']} (flight) / {c['replay_final_state']} (replay)")
    elif s.get("source") is None:
        lines.append("vs flight           nothing to compare (foreign log: no flight decisions)")
    if s.get("notes"):
        lines.append(f"notes               {len(s['notes'])} (above, and in summary.json)")
    speed = s.get("speed_factor")
    line = (f"speed               {s['span_s']:.1f} s replayed in {s['wall_s']:.1f} s: "
            f"{speed if speed is not None else 'inf'}x real time")
    if total_s is not None and total_s > 0:
        line += f"; {total_s:.1f} s in all with loading and outputs ({s['span_s'] / total_s:.2f}x)"
    lines.append(line)
    ms = s.get("timing", {}).get("ms_per_frame", {})
    if ms:
        track = ms.get("app.track", 0.0) + ms.get("app.track_init", 0.0)
        rest = ms.get("app.total", 0.0) - track
        parts = [f"tracker {track:.1f}", f"rest of the application {rest:.1f}",
                 f"telemetry {ms.get('poll', 0.0):.1f}", f"waiting for frames {ms.get('frame_wait', 0.0):.1f}"]
        if "annotated.mp4" in s.get("files", []):
            parts.append(f"for the video encoder {ms.get('video_wait', 0.0) + ms.get('video_close', 0.0):.1f}")
        lines.append("ms per frame        " + ", ".join(parts))
    if result is not None and result.worker_busy_s:
        busy = result.stage_ms_per_frame()
        lines.append(f"worker threads      decoding {busy.get('worker.decode', 0.0):.1f} ms/frame, annotating "
                     f"and encoding {busy.get('worker.annotate_encode', 0.0):.1f} ms/frame (beside the tracker)")
    out_s = s.get("timing", {}).get("outputs_s", {})
    if out_s:
        lines.append("outputs             " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in out_s.items() if v >= 0.005)
                     + f"; files: {' '.join(s.get('files', []))}")
    return "\n".join(lines)
