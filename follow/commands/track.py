"""`follow track` — evaluate trackers on tracking sequences (OTB one-pass evaluation)."""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

DESCRIPTION = """\
Run visual trackers on sequences with ground truth and score them with the OTB one-pass
evaluation (as UAV123 and DTB70 do): initialise on frame 1 with the ground-truth box, one
update per later frame, precision at 20 px and success AUC per sequence and on average.

Inputs (each SEQ_DIR_OR_FILE is one of):
  OTB sequence     NAME/img/0001.jpg ... + NAME/groundtruth_rect.txt: one x,y,w,h line per
                   frame (comma, tab or space separated), 1-based, NaN,NaN,NaN,NaN where
                   the target is absent (left out of the scores). groundtruth_rect.1.txt,
                   .2.txt, ... give one sequence per target (NAME-1, NAME-2).
  folder           a folder of OTB sequences (every sub-folder with an img/).
  UAV123 release   ROOT/data_seq/UAV123/NAME/000001.jpg ... + ROOT/anno/UAV123/NAME.txt
                   (also UAV123_10fps, UAV20L); sub-sequences such as car1_2 take their
                   frame range from the release's configSeqs.m in ROOT or ROOT/anno.
  video file       clip.mp4 (or .avi, .mkv, ...) with its boxes in clip.txt beside it or
                   in --boxes FILE; 1-based unless --zero-based.

Writes into --out DIR:
  results/TRACKER/SEQ.txt         boxes, one x,y,w,h per line, 1-based (OTB results text)
  results/TRACKER/SEQ_frames.csv  per frame: box, confidence, score, update_ms, valid,
                                  decode_ms
  results/TRACKER/SEQ.json        status (or the error), timings, versions
  report.json                     every score, curve and timing; summary.txt: the table
  plots/precision.png, success.png (--plots; plus plots/sequences/ per sequence)
  videos/SEQ.mp4                  (--video SEQ) ground truth and every tracker's box

Trackers: --list-trackers shows them. OpenCV's csrt and kcf need opencv-contrib-python-headless
installed instead of opencv-python-headless (never both); their confidence is 1 or 0
(OpenCV's success flag) and on failure they keep the previous box.

Finished tracker/sequence pairs are reused when the command is run again (same tracker
options, same sequence); --force reruns them. --jobs single-threaded worker processes
run the pairs (one at a time each, a fresh tracker per pair; a worker that crashes fails
only its pair).

Exit status: 0 every pair ran, 1 some pair failed (listed; the rest is scored),
2 bad input (unknown tracker, unreadable sequence, bad option).

Example:
  follow track ../shared/data/seqs --tracker kaot,bacf,csrt,kcf --out eval-out --jobs 2 \\
      --plots --video uav10_person11
  follow track seqs --tracker kcf,kcf_nogiveup=kcf --param kcf_nogiveup.give_up=false --out o
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="*", metavar="SEQ_DIR_OR_FILE", help="sequences to run on")
    parser.add_argument(
        "--tracker",
        metavar="LIST",
        help="comma-separated trackers: NAME or LABEL=NAME (e.g. kaot,bacf,csrt); 'all' = every "
        "available one; NAME may also be package.module:factory",
    )
    parser.add_argument("--out", metavar="DIR", type=pathlib.Path, help="output folder")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="tracker processes at once (default 1; 0 = in this process)")
    parser.add_argument("--param", action="append", default=[], metavar="LABEL.KEY=VALUE",
                        help="tracker option, e.g. kcf.give_up=false (repeatable)")
    parser.add_argument("--sequences", metavar="LIST", help="only these sequence names (comma-separated)")
    parser.add_argument("--boxes", type=pathlib.Path, metavar="FILE",
                        help="box file of a video input (default VIDEO.txt beside it)")
    parser.add_argument("--zero-based", action="store_true", help="the videos' box files are 0-based")
    parser.add_argument("--plots", action="store_true", help="write precision and success plots")
    parser.add_argument("--video", action="append", default=[], metavar="NAME",
                        help="write an annotated mp4 of these sequences (comma-separated or repeated; 'all')")
    parser.add_argument("--video-fps", type=float, default=10.0, metavar="FPS", help="frame rate of --video files (default 10)")
    parser.add_argument("--force", action="store_true", help="rerun pairs that are already finished")
    parser.add_argument("--no-progress", action="store_true", help="no progress output on stderr")
    parser.add_argument("--list-trackers", action="store_true", help="list the trackers and exit")


class _BadInput(Exception):
    pass


def _parse_value(text: str):
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _specs(tracker_arg: str, params: list[str]):
    from tracker.eval.runner import TrackerSpec, make_tracker
    from tracker.registry import available

    items = [t.strip() for t in tracker_arg.split(",") if t.strip()]
    if not items:
        raise _BadInput("--tracker: no tracker named")
    if items == ["all"]:
        items = []
        for name in available():
            try:
                make_tracker(TrackerSpec(name, name))
            except Exception:  # noqa: BLE001 - not installed here: leave it out of 'all'
                continue
            items.append(name)
    pairs = []
    for item in items:
        label, _, name = item.partition("=") if "=" in item else (item, "", item)
        if not label or not name:
            raise _BadInput(f"--tracker: bad item {item!r} (use NAME or LABEL=NAME)")
        pairs.append((label, name))
    labels = [lbl for lbl, _ in pairs]
    options: dict[str, dict] = {lbl: {} for lbl in labels}
    for p in params:
        key, eq, value = p.partition("=")
        label, dot, opt = key.partition(".")
        if not eq or not dot or not opt:
            raise _BadInput(f"--param {p!r}: use LABEL.KEY=VALUE, e.g. kcf.give_up=false")
        if label not in options:
            raise _BadInput(f"--param {p!r}: no tracker labelled {label!r} (labels: {', '.join(labels)})")
        options[label][opt] = _parse_value(value)
    specs = [TrackerSpec.of(name, label=label, **options[label]) for label, name in pairs]
    if len(set(labels)) != len(labels):
        raise _BadInput("--tracker: a label appears twice (use LABEL=NAME to run one tracker twice)")
    for spec in specs:
        try:
            make_tracker(spec)
        except Exception as exc:  # noqa: BLE001 - any failure to build is bad input here
            raise _BadInput(f"tracker {spec.label!r}: {exc}") from exc
    return specs


def _sequences(args):
    from tracker.eval.otb import SequenceError, find_sequences

    if args.boxes is not None and len(args.inputs) != 1:
        raise _BadInput("--boxes needs exactly one video input")
    seqs = []
    try:
        for path in args.inputs:
            seqs.extend(find_sequences(path, boxes=args.boxes, one_based=not args.zero_based))
    except SequenceError as exc:
        raise _BadInput(str(exc)) from exc
    names = [s.name for s in seqs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _BadInput(f"sequence name(s) given twice: {', '.join(dup)}")
    if args.sequences:
        wanted = [n.strip() for n in args.sequences.split(",") if n.strip()]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            raise _BadInput(f"--sequences: unknown {', '.join(unknown)} (found: {', '.join(names)})")
        seqs = [s for s in seqs if s.name in wanted]
    return seqs


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


_MAX_JOBS = 256
_MAX_VIDEO_FPS = 1000.0


def _check_numbers(args: argparse.Namespace) -> None:
    """The numeric options, checked before any work starts (NaN and inf pass a plain ``<= 0``
    test: ``--video-fps nan`` used to fail in the video writer after the whole evaluation and
    ``--video-fps inf`` hung it)."""
    if args.jobs < 0:
        raise _BadInput("--jobs must be 0 or more")
    if args.jobs > _MAX_JOBS:
        raise _BadInput(f"--jobs must be at most {_MAX_JOBS}, got {args.jobs}")
    fps = args.video_fps
    if not math.isfinite(fps):
        raise _BadInput(f"--video-fps must be a finite number of frames per second, got {fps}")
    if fps <= 0:
        raise _BadInput(f"--video-fps must be positive, got {fps:g}")
    if fps > _MAX_VIDEO_FPS:
        raise _BadInput(f"--video-fps must be at most {_MAX_VIDEO_FPS:g}, got {fps:g}")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except _BadInput as exc:
        print(f"follow track: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if args.list_trackers:
        from tracker.registry import available

        for name, text in available().items():
            print(f"{name:10s} {text}")
        return 0
    if not args.inputs:
        raise _BadInput("no SEQ_DIR_OR_FILE given (see follow track --help)")
    if not args.tracker:
        raise _BadInput("--tracker is required (e.g. --tracker kaot,csrt; --list-trackers lists them)")
    if args.out is None:
        raise _BadInput("--out DIR is required")
    _check_numbers(args)
    specs = _specs(args.tracker, args.param)
    seqs = _sequences(args)
    video_names = [n.strip() for v in args.video for n in v.split(",") if n.strip()]
    if video_names == ["all"]:
        video_names = [s.name for s in seqs]
    unknown = [n for n in video_names if n not in {s.name for s in seqs}]
    if unknown:
        raise _BadInput(f"--video: unknown sequence {', '.join(unknown)}")
    if args.out.exists() and not args.out.is_dir():
        raise _BadInput(f"--out {args.out}: exists and is not a folder")

    from tracker.eval.runner import ProgressBar, build_report, format_table, run_evaluation

    args.out.mkdir(parents=True, exist_ok=True)
    bar = ProgressBar(sum(len(s) for s in seqs) * len(specs), len(specs) * len(seqs),
                      stream=None if args.no_progress else sys.stderr)
    outcomes = run_evaluation(specs, seqs, args.out, jobs=args.jobs, force=args.force, progress=bar)
    options = {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in vars(args).items()
               if not k.startswith("_")}
    report = build_report(outcomes, command="follow track " + json.dumps(options))
    report["options"] = options
    written = [args.out / "report.json", args.out / "summary.txt"]
    table = format_table(report)
    (args.out / "report.json").write_text(json.dumps(_json_safe(report), indent=1) + "\n", encoding="utf-8")
    (args.out / "summary.txt").write_text(table + "\n", encoding="utf-8")
    print(table)
    for label, t in report["trackers"].items():
        startup = t["startup_pct_of_tracking"]
        print(f"{label}: overhead in % of tracking time: evaluation bookkeeping "
              f"{t['bookkeeping_pct_of_tracking']:.2f}, frame decoding {t['decode_pct_of_tracking']:.1f}"
              + (f", process start-up {startup:.1f}" if math.isfinite(startup) else ""))
    rss = [t["peak_rss_mb"] for t in report["trackers"].values() if math.isfinite(t["peak_rss_mb"])]
    if rss:
        print(f"peak resident memory of a worker process: {max(rss):.0f} MiB")
    if args.plots:
        from tracker.eval.plots import plot_report

        written += plot_report(report, args.out / "plots")
    if video_names:
        from tracker.eval.plots import write_annotated_video

        for seq in seqs:
            if seq.name not in video_names:
                continue
            tracks = {o.spec.label: (o.record["boxes"], o.record["confidence"]) for o in outcomes
                      if o.sequence.name == seq.name and o.record.get("status") == "ok"}
            written.append(write_annotated_video(seq, tracks, args.out / "videos" / f"{seq.name}.mp4",
                                                 fps=args.video_fps))
    failed = [p for p in report["pairs"] if p["status"] != "ok"]
    for p in failed:
        print(f"FAILED {p['tracker']} on {p['sequence']}: {p['error']}", file=sys.stderr)
    reused = sum(1 for o in outcomes if o.status == "reused")
    print(f"{len(outcomes)} pairs ({reused} reused from {args.out}/results, {len(failed)} failed); wrote "
          + ", ".join(str(p) for p in written[:4]) + (f" and {len(written) - 4} more" if len(written) > 4 else ""))
    return 1 if failed else 0
