"""`follow run` — follow a person with a real vehicle (or SITL, or `follow sim --realtime`)."""

from __future__ import annotations

import argparse
import datetime
import json
import math
import pathlib
import signal
import sys
import time

DESCRIPTION = """\
Follow a person with a vehicle: a video source and a MAVLink connection.

  follow run --video 0 --mavlink udpin:0.0.0.0:14540 --box 600,320,40,80
  follow run --video rtsp://192.168.1.10:8554/cam --mavlink /dev/ttyACM0,921600
  follow run --video http://127.0.0.1:8090/video.mjpg --mavlink udpout:127.0.0.1:14600 \\
             --box 310,210,24,70                    # against `follow sim --realtime`

--video: a device number, a file (played at its frame rate), or an RTSP/HTTP URL.
--mavlink: a connection string as pymavlink/MAVProxy spell them (udpin:, udpout:, tcp:, serial).
--box x,y,w,h (pixels, 0-based) selects the person on the first frame; without it the app waits
for a selection from the ground station (MAVLink camera protocol: track point/rectangle).

follow run never arms or takes off: fly the vehicle up yourself; it engages (PX4 OFFBOARD /
ArduPilot GUIDED) only once the target is confirmed and the vehicle is airborne, and it stops
commanding at once when the pilot changes the mode. Ctrl-C releases the vehicle.

It writes status.jsonl, flight.tlog, raw.mp4 (the processed frames, as the tracker saw them),
annotated.mp4, config.toml and summary.json (tracker, clock offset, frame rate and size for
`follow replay`; frames dropped; frame-to-setpoint latency) to a new folder under runs/ (or --out).

exit status: 0 ok, 1 the run failed, 2 bad input.
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--video", required=False, metavar="SOURCE", help="device, file or URL")
    parser.add_argument("--mavlink", required=False, metavar="URL", help="MAVLink connection string")
    parser.add_argument("--box", default=None, metavar="x,y,w,h", help="start box in pixels")
    parser.add_argument("--config", default=None, metavar="FILE", help="TOML configuration")
    parser.add_argument("--tracker", default="kaot", help="tracker registry name (default kaot)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until the video ends or Ctrl-C)")
    parser.add_argument("--out", default=None, metavar="DIR", help="run folder to create")
    parser.add_argument("--fixed-setpoint-rate", action="store_true",
                        help="stream setpoints at a fixed 20 Hz instead of sending each frame's "
                             "command at once (at most 40 Hz; for slow telemetry radios)")
    parser.add_argument("--no-video", action="store_true",
                        help="do not record raw and annotated video (the run then cannot be replayed)")


#: Frames the run folder's writer thread may have waiting, in bytes (follow run at 1280×720
#: must stay within the 400 MB resident budget: 32 waiting ticks of 1280×720 were 88 MB).
RECORDER_QUEUE_BYTES = 32_000_000


def recorder_queue_ticks(width_px: int, height_px: int) -> int:
    """How many ticks the writer thread may lag: RECORDER_QUEUE_BYTES of BGR frames, 4..32."""
    return max(4, min(32, RECORDER_QUEUE_BYTES // max(1, 3 * int(width_px) * int(height_px))))


def _err(msg: str) -> int:
    print(f"follow run: {msg}", file=sys.stderr)
    return 2


def parse_box(text: str):
    from tracker.base import Box

    try:
        x, y, w, h = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--box must be x,y,w,h (4 numbers), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w < 2 or h < 2:
        raise ValueError(f"--box must be finite with w, h >= 2 px, got {text!r}")
    return Box(x, y, w, h)


def run(args: argparse.Namespace) -> int:
    from follow.config import ConfigError, load_config

    if not args.video or not args.mavlink:
        return _err("--video SOURCE and --mavlink URL are both required (see follow run --help)")
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        return _err(str(exc))
    box = None
    if args.box is not None:
        try:
            box = parse_box(args.box)
        except ValueError as exc:
            return _err(str(exc))
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        return _err(f"--duration must be > 0 s, got {args.duration}")

    import cv2

    import tracker as tracker_pkg
    from follow.app import AppError, FollowApp

    cv2.setNumThreads(1)  # performance-notes.md: OpenCV's threads only fight the tracker's
    from follow.app import app_tracker_params
    from follow.config import default_config_toml
    from follow.realtime import (
        FrameSourceError,
        LatestFrame,
        RealtimeRunner,
        open_video,
        train_in_background,
        warm_up_tracker,
    )
    from follow.recording import RecordingError, RunRecorder, json_safe, new_run_dir
    from link.camera import CameraConfig
    from link.errors import LinkError
    from link.vehicle import LinkConfig, Vehicle

    tracker_params = app_tracker_params(args.tracker)
    try:
        trk = tracker_pkg.create(args.tracker, **tracker_params)
    except tracker_pkg.TrackerError as exc:
        return _err(f"tracker {args.tracker!r} cannot be used: {exc}")
    # KAOT's model update after the command instead of before it (the same boxes): the frame →
    # setpoint latency is the detection's, and the 1-in-16 context frame no longer sets its p99;
    # while lost, its ring search too (a find is taken one frame later: recorded for replay)
    background_training = train_in_background(trk)
    if background_training and trk.params.search_in_background:
        tracker_params = {**tracker_params, "search_in_background": True}
    try:
        cap, first, fps = open_video(args.video)
    except FrameSourceError as exc:
        return _err(str(exc))
    h, w = first.shape[:2]
    if box is not None and (box.x + box.w <= 0 or box.y + box.h <= 0 or box.x >= w or box.y >= h):
        cap.release()
        return _err(f"--box {args.box} lies outside the {w}x{h} video")
    try:
        folder = (pathlib.Path(args.out) if args.out else
                  new_run_dir("runs", datetime.datetime.now().strftime("%Y%m%d-%H%M%S") + "-run"))
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, RecordingError) as exc:
        cap.release()
        return _err(f"cannot create the run folder: {exc}")
    # each frame's command leaves as soon as it is decided (the stream re-phases to it, ≤ 2×
    # the 20 Hz rate); --fixed-setpoint-rate keeps the plain 20 Hz cadence (a slow radio link)
    link_cfg = LinkConfig(camera=CameraConfig(resolution_px=(w, h)),
                          setpoint_on_command=not args.fixed_setpoint_rate)
    # the tlog stamps packets in Unix time; the status log in the link clock (monotonic):
    # summary.json keeps the offset, so that a replay matches the two exactly
    unix_offset_s = time.time() - time.monotonic()
    try:
        vehicle = Vehicle.connect(args.mavlink, link_cfg, tlog_path=folder / "flight.tlog",
                                  unix_offset_s=unix_offset_s)
    except (LinkError, OSError, ValueError) as exc:
        cap.release()
        return _err(f"cannot open MAVLink connection {args.mavlink!r}: {exc}")
    app = FollowApp(vehicle, trk, config, (w, h))
    video_fps = fps or 30.0  # a live source's rate is not known up front: the videos say 30
    try:
        # the writer thread takes the status line and both videos off the processing thread
        # ... with at most RECORDER_QUEUE_BYTES of frames waiting for it (32 ticks at 640×480,
        # 11 at 1280×720): a writer that falls behind holds the processing thread up (frames
        # are then dropped, never queued) instead of the resident memory growing by 88 MB
        recorder = RunRecorder(folder, video_fps, video=not args.no_video,
                               threshold=config.state.confidence_threshold, truth=False,
                               queue_ticks=recorder_queue_ticks(w, h))
    except (RecordingError, OSError) as exc:
        cap.release()
        vehicle.close()
        return _err(f"cannot write the run folder: {exc}")

    def sink(frame, rec) -> None:
        recorder(frame, rec)  # every processed frame goes to raw.mp4, in order (frame_index)

    def first_frame(frame) -> None:
        if box is not None:
            app.select(box)

    # the tracker's one-time start-up (≈ 1 s for KAOT) before the camera runs, not on frame 0
    warm_up_tracker(trk, first, box)
    # A file's first frame is its frame 0 (the --box refers to it); a live source's first frame
    # is as old as the start-up by now, so a live run starts on the next, fresh one.
    source = LatestFrame(cap.read, time.monotonic, time.sleep, pace_fps=fps,
                         first=first if fps > 0 else None)
    runner = RealtimeRunner(app, vehicle, source, time.monotonic, time.sleep, sink=sink,
                            on_first_frame=first_frame)
    signal.signal(signal.SIGINT, lambda *_: runner.stop())
    signal.signal(signal.SIGTERM, lambda *_: runner.stop())
    print(f"follow run: {args.video} ({w}x{h}{f' @ {fps:g} fps' if fps else ''}) + {args.mavlink} "
          f"-> {folder}" + ("" if box else "; waiting for a ground-station selection"),
          file=sys.stderr)
    record_error = None
    try:
        stats = runner.run(args.duration)
        recorder.flush()
    except RecordingError as exc:
        record_error = exc
        stats = runner.stats
    except (AppError, LinkError) as exc:
        print(f"follow run: the run failed: {exc}", file=sys.stderr)
        return 1
    finally:
        recorder.close()
        cap.release()
        vehicle.close()
    summary = stats.summary()
    counts, total = runner.state_counts, runner.records_total
    summary["final_state"] = runner.records[-1].state if runner.records else None
    summary["state_share_pct"] = {s: round(100.0 * n / total, 2) for s, n in counts.items()}
    data = {
        "kind": "follow run",
        "video": args.video,
        "mavlink": args.mavlink,
        # what `follow replay` reads: the tracker and its parameters as the app created it,
        # the frame rate and size of raw.mp4, and the tlog's clock offset
        "tracker": args.tracker,
        "options": {"tracker": args.tracker, "tracker_params": tracker_params, "fps": video_fps,
                    "source_fps": fps or None, "width_px": w, "height_px": h,
                    "box": None if box is None else list(box.as_tuple()),
                    "duration_s": args.duration, "train_in_background": background_training},
        "unix_offset_s": unix_offset_s,
        "realtime": summary,
        "files": recorder.files + ["flight.tlog", "config.toml", "summary.json"],
    }
    try:
        (folder / "config.toml").write_text(default_config_toml(config), encoding="utf-8")
        (folder / "summary.json").write_text(json.dumps(json_safe(data), indent=2, allow_nan=False)
                                             + "\n", encoding="utf-8")
    except OSError as exc:
        print(f"follow run: cannot write summary.json in {folder}: {exc}", file=sys.stderr)
        return 1
    f2c, f2s = summary["frame_to_command"], summary["frame_to_setpoint"]

    def ms(v):
        return "n/a" if v is None else f"{v:.1f} ms"

    print(f"run folder          {folder}\n"
          f"frames              {stats.frames_captured} captured, {stats.frames_processed} processed, "
          f"{stats.frames_dropped} dropped in {stats.duration_s:.1f} s\n"
          f"frame -> command    median {ms(f2c['median_ms'])}, p99 {ms(f2c['p99_ms'])}\n"
          f"frame -> setpoint   median {ms(f2s['median_ms'])}, p99 {ms(f2s['p99_ms'])}\n"
          f"setpoint stream     longest gap {ms(summary['setpoint_gap_max_ms'])}\n"
          f"final state         {summary['final_state']}")
    if stats.error:
        print(f"follow run: processing failed: {stats.error}", file=sys.stderr)
        return 1
    if record_error is not None:
        print(f"follow run: the run folder is incomplete: {record_error}", file=sys.stderr)
        return 1
    return 0
