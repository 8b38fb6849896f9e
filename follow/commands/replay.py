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
command channel, state differences), config.toml, summary.json.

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
    parser.add_argument("--no-plots", action="store_true", help="do not write commands.png")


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
    from follow.commands.run import parse_box
    from follow.config import ConfigError
    from follow.recording import new_run_dir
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
        last = [0.0]

        def progress(done: int, total: int, r) -> None:
            now = time.monotonic()
            if now - last[0] >= 1.0 or done == total:
                last[0] = now
                print(f"\rfollow replay: {done}/{total} ticks ({100.0 * done / total:5.1f} %)  "
                      f"{r.state:<14}", end="" if done < total else "\n", file=sys.stderr, flush=True)

        result = replay(rec, opts, progress=progress)
    except (ReplayError, ConfigError) as exc:
        return _err(str(exc))
    if not result.records:
        print("follow replay: nothing was replayed", file=sys.stderr)
        return 1
    comparison = None if rec.foreign else compare([t.flight for t in result.ticks], result.records)
    try:
        if args.out:
            out = pathlib.Path(args.out)
        elif rec.folder is not None:
            out = new_run_dir(rec.folder, "replay")
        else:
            out = new_run_dir(pathlib.Path(args.video).parent, pathlib.Path(args.video).stem + "-replay")
        summary = write_outputs(out, rec, result, comparison, video=not args.no_video,
                                plots=not args.no_plots, options=opts)
    except (OSError, ReplayError) as exc:
        print(f"follow replay: cannot write the output: {exc}", file=sys.stderr)
        return 1
    print(format_summary(summary, out))
    print(f"follow replay: {summary['span_s']:.1f} s replayed in {summary['wall_s']:.1f} s "
          f"({summary['speed_factor']}x real time)", file=sys.stderr)
    return 0


def format_summary(s: dict, out) -> str:
    lines = [f"replay folder       {out}",
             f"tracker             {s['tracker']}",
             f"ticks / frames      {s['ticks']} / {s['frames']}  ({s['span_s']:.1f} s)",
             f"final state         {s['final_state']}"]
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
    return "\n".join(lines)
