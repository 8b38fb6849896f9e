"""`follow sim` — the whole follow loop against the built-in simulator."""

from __future__ import annotations

import argparse
import datetime
import math
import pathlib
import sys
import time

DESCRIPTION = """\
Run the whole follow loop — renderer, tracker, geometry, Kalman estimate, PID control,
state machine, MAVLink — against the built-in simulator and its fake PX4/ArduPilot autopilot,
in lock-step (deterministic, as fast as the computer allows).

The simulated vehicle is armed and taken off by the simulator (never a real one), the target is
selected automatically from the simulator's ground truth, and the run is written to a new
folder under runs/ (see README "Running the follow loop"):

  status.jsonl  truth.jsonl  flight.tlog  raw.mp4  annotated.mp4
  summary.json  config.toml  topdown.png  timeseries.png

examples:
  follow sim                                  # walk, PX4, kaot, 20 s
  follow sim --scenario occlusion --autopilot ardupilot --duration 60
  follow sim --list                           # scenarios
  follow sim --print-config > my.toml         # every parameter, documented
  follow sim --config my.toml --pilot-override 12
  follow sim --list-faults                    # the fault scenarios and their criteria
  follow sim --fault link-loss-2s --autopilot ardupilot   # one fault scenario, checked
  follow sim --fault occlusion-3s --short     # its short version (what CI runs)

With --fault NAME the run is the fault scenario NAME (on its own simulator scenario): the
fault is armed when the application first follows, the run lasts the scenario's length, and
the end of the output lists every pass criterion with its outcome (exit status 1 when one
fails). --seed then seeds the injection (pilot's moment, frame faults); --duration, when
given, is the whole simulated length (default: 4 s to engage + the scenario's length).

exit status: 0 ok, 1 the run failed (or a fault criterion failed), 2 bad input.
"""

DEFAULT_DURATION_S = 20.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="walk", help="scenario name (default walk; --list)")
    parser.add_argument("--seed", type=int, default=None, help="scenario seed (default: its own)")
    parser.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"),
                        help="personality of the fake autopilot (default px4)")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                        help=f"simulated seconds of following (default {DEFAULT_DURATION_S:g}; "
                             "0 = the scenario's whole length)")
    parser.add_argument("--tracker", default="kaot", help="tracker registry name (default kaot)")
    parser.add_argument("--config", default=None, metavar="FILE", help="TOML configuration")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="run folder to create (default: a new folder under runs/)")
    parser.add_argument("--size", default="640x480", metavar="WxH", help="camera resolution")
    parser.add_argument("--fps", type=float, default=30.0, help="camera frame rate (default 30)")
    parser.add_argument("--pilot-override", type=float, default=None, metavar="S",
                        help="the simulated pilot flips the mode switch at this scenario time")
    parser.add_argument("--no-video", action="store_true", help="do not write raw/annotated video")
    parser.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=None,
                        help="lock-step: track frame k in a child process while the simulator "
                             "decides frame k-1 and renders frame k+1, each command one frame "
                             "after its capture (faster on two cores; default: serial, "
                             "follow.lockstep.PIPELINE_DEFAULT)")
    parser.add_argument("--realtime", action="store_true",
                        help="serve the simulator in real time for `follow run` in another "
                             "process: MAVLink on UDP 127.0.0.1:--mavlink-port, camera as MJPEG "
                             "on http://127.0.0.1:--http-port/video.mjpg (for --duration s; "
                             "0 = until Ctrl-C)")
    parser.add_argument("--mavlink-port", type=int, default=14600, metavar="PORT",
                        help="--realtime: UDP port of the fake autopilot (default 14600)")
    parser.add_argument("--http-port", type=int, default=8090, metavar="PORT",
                        help="--realtime: HTTP port of the MJPEG camera stream (default 8090)")
    parser.add_argument("--list", action="store_true",
                        help="list the scenarios and the fault scenarios and exit")
    parser.add_argument("--fault", default=None, metavar="NAME",
                        help="run the fault scenario NAME and check its pass criteria (--list-faults)")
    parser.add_argument("--list-faults", action="store_true",
                        help="list the fault scenarios with what they inject and their criteria")
    parser.add_argument("--short", action="store_true",
                        help="--fault: the short version (fault 1 s after following begins, "
                             "shorter run; what CI runs)")
    parser.add_argument("--print-config", action="store_true",
                        help="print the (default or --config) configuration as TOML and exit")
    parser.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def _err(msg: str) -> int:
    print(f"follow sim: {msg}", file=sys.stderr)
    return 2


def _parse_size(text: str) -> tuple[int, int] | None:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        return None
    return (w, h) if 16 <= w <= 4096 and 16 <= h <= 4096 else None


def run(args: argparse.Namespace) -> int:
    from follow.config import ConfigError, default_config_toml, load_config

    if args.list or args.list_faults:
        if args.list:
            from sim.scenarios import SCENARIOS

            print("scenarios (--scenario):")
            for name, spec in SCENARIOS.items():
                print(f"  {name:12s} {spec.description}")
            print()
        print(_list_faults(verbose=args.list_faults))
        return 0
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        return _err(str(exc))
    if args.print_config:
        sys.stdout.write(default_config_toml(config))
        return 0

    import tracker as tracker_pkg
    from sim.scenarios import SCENARIOS

    fault = None
    if args.fault is not None:
        from follow.faults import UnknownFaultScenarioError, fault_scenario, realtime_support

        try:
            fault = fault_scenario(args.fault)
        except UnknownFaultScenarioError as exc:
            return _err(str(exc))
        if args.scenario != "walk" and args.scenario != fault.base_scenario:
            return _err(f"--fault {fault.name} runs on the scenario {fault.base_scenario!r}; "
                        f"drop --scenario {args.scenario}")
        args.scenario = fault.base_scenario
        if args.realtime:
            ok, why = realtime_support(fault)
            if not ok:
                return _err(f"--fault {fault.name} cannot run with --realtime: {why}")
        if args.pilot_override is not None:
            return _err("--pilot-override and --fault do not combine (use --fault pilot-override)")
    elif args.short:
        return _err("--short needs --fault NAME")
    if args.scenario not in SCENARIOS:
        return _err(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
    try:
        tracker_pkg.create(args.tracker)  # fails fast, with the registry's message
    except tracker_pkg.TrackerError as exc:
        return _err(f"tracker {args.tracker!r} cannot be used: {exc}")
    if not (math.isfinite(args.duration) and args.duration >= 0):
        return _err(f"--duration must be >= 0 s, got {args.duration}")
    size = _parse_size(args.size)
    if size is None:
        return _err(f"--size must be WxH with 16..4096 px each, got {args.size!r}")
    if not (math.isfinite(args.fps) and 1 <= args.fps <= 120):
        return _err(f"--fps must be in 1..120, got {args.fps}")

    import cv2

    from follow.lockstep import LockstepSim, SimError, SimOptions

    cv2.setNumThreads(1)  # performance-notes.md: OpenCV's threads only fight the tracker's
    from follow.recording import (
        RecordingError,
        RunRecorder,
        new_run_dir,
        scenario_metrics,
        write_plots,
        write_summary,
    )

    try:
        opts = SimOptions(scenario=args.scenario, seed=args.seed, autopilot=args.autopilot,
                          tracker=args.tracker, duration_s=args.duration or None,
                          width_px=size[0], height_px=size[1], fps=args.fps,
                          pilot_override_at_s=args.pilot_override,
                          **({} if args.pipeline is None else {"pipeline": args.pipeline}))
    except SimError as exc:
        return _err(str(exc))
    if args.realtime:
        return _serve_realtime(args, opts, config, fault)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        if args.out is not None:
            folder = pathlib.Path(args.out)
            if folder.exists() and any(folder.iterdir()):
                return _err(f"--out {folder} exists and is not empty; pick a new folder")
            folder.mkdir(parents=True, exist_ok=True)
        else:
            folder = new_run_dir("runs", f"{stamp}-{args.scenario}-{args.autopilot}-{args.tracker}")
    except (OSError, RecordingError) as exc:
        return _err(f"cannot create the run folder: {exc}")

    show = not args.no_progress
    state = {"last": 0.0}
    # On a terminal the progress line is redrawn in place; in a log file (CI, a pipe) it is
    # a plain line every few seconds instead of hundreds of carriage returns.
    interactive = sys.stderr.isatty()
    interval_s = 0.25 if interactive else 5.0

    def progress(done_s: float, total_s: float, rec) -> None:
        now = time.monotonic()
        if not show or (now - state["last"] < interval_s and done_s < total_s):
            return
        state["last"] = now
        conf = "-" if rec.confidence is None else f"{rec.confidence:.2f}"
        line = (f"  {done_s:6.1f}/{total_s:.0f} s  {rec.state:14s} conf {conf:4s}  "
                f"{'cmd' if rec.cmd_vel_ned_mps else '   '}")
        if interactive:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        else:
            print(line.rstrip(), file=sys.stderr, flush=True)

    print(f"follow sim: scenario {args.scenario}, {args.autopilot}, tracker {args.tracker}, "
          f"{size[0]}x{size[1]} @ {args.fps:g} fps -> {folder}", file=sys.stderr)
    if fault is not None:
        config = fault.configured(config, args.short)
    recorder = RunRecorder(folder, args.fps, video=not args.no_video,
                           threshold=config.state.confidence_threshold)
    if fault is not None:
        return _run_fault(args, fault, config, size, folder, recorder, progress, show)
    sim = None
    try:
        sim = LockstepSim(opts, config, tlog_path=recorder.tlog_path, frame_sink=recorder,
                          progress=progress)
        result = sim.run()
    except (SimError, RecordingError) as exc:
        print(file=sys.stderr)
        print(f"follow sim: the run failed: {exc}", file=sys.stderr)
        return 1
    finally:
        recorder.close()
        if sim is not None:
            sim.close()
    if show:
        print(file=sys.stderr)
    metrics = scenario_metrics(
        result.records, result.truth, config, size[0], size[1], setpoints=result.setpoint_samples,
        override_at_s=result.override_at_s, setpoints_after_override=result.setpoints_after_override,
        gimbal_after_override=result.gimbal_msgs_after_override)
    write_summary(folder, result, metrics)
    write_plots(folder, result.records, result.truth, config,
                title=f"{args.scenario} / {args.autopilot} / {args.tracker}")
    print(format_summary(metrics, result, folder))
    return 0


def _list_faults(verbose: bool) -> str:
    from follow.faults import FAULT_SCENARIOS, realtime_support

    lines = ["fault scenarios (--fault NAME; * = lock-step only):"]
    for name, sc in FAULT_SCENARIOS.items():
        ok, why = realtime_support(sc)
        lines.append(f"  {name:19s}{' ' if ok else '*'} {sc.description}")
        if verbose:
            lines.append(f"      injects   {sc.injects} (times after following begins; "
                         f"run {sc.duration_s:g} s, short {sc.short_duration_s:g} s)")
            for label, text in sc.criteria_text():
                lines.append(f"      criterion {label}: {text}")
            if not ok:
                lines.append(f"      realtime  {why}")
    return "\n".join(lines)


def _run_fault(args, fault, config, size, folder, recorder, progress, show) -> int:
    from follow.faults import run_fault_scenario
    from follow.lockstep import SimError
    from follow.recording import (
        RecordingError,
        json_safe,
        scenario_metrics,
        write_plots,
        write_summary,
    )

    sc = fault.short() if args.short else fault
    try:
        try:
            run = run_fault_scenario(fault, args.autopilot, short=args.short, seed=args.seed or 0,
                                     config=config, tracker=args.tracker, width_px=size[0],
                                     height_px=size[1], fps=args.fps,
                                     duration_s=(args.duration if args.duration != DEFAULT_DURATION_S
                                                 and args.duration > 0 else None),
                                     tlog_path=recorder.tlog_path, frame_sink=recorder,
                                     progress=progress)
        finally:
            recorder.close()
    except (SimError, RecordingError) as exc:
        print(file=sys.stderr)
        print(f"follow sim: the run failed: {exc}", file=sys.stderr)
        return 1
    if show:
        print(file=sys.stderr)
    out = run.outcome
    if run.sim is not None:
        result = run.sim
        metrics = scenario_metrics(
            result.records, result.truth, config, size[0], size[1],
            setpoints=result.setpoint_samples, override_at_s=result.override_at_s,
            setpoints_after_override=result.setpoints_after_override,
            gimbal_after_override=result.gimbal_msgs_after_override)
        metrics["fault"] = {"name": sc.name, "short": args.short, "injects": sc.injects,
                            "passed": out.passed, "criteria": out.criteria,
                            "failures": out.failures, "figures": json_safe(out.figures)}
        write_summary(folder, result, metrics)
        write_plots(folder, result.records, result.truth, config,
                    title=f"fault {sc.name} / {args.autopilot} / {args.tracker}")
        print(format_summary(metrics, result, folder))
    else:
        print(f"run folder       {folder}")
    print(format_fault(run, config, 1.0 / args.fps))
    return 0 if out.passed else 1


def format_fault(run, config, tick_s: float) -> str:
    """The fault scenario's criteria and their outcome, as the user reads them."""
    sc, out, f = run.scenario, run.outcome, run.outcome.figures
    lines = [f"fault            {sc.name}{' (short)' if run.short else ''}: {sc.description}",
             f"injected         {sc.injects}; armed at t0 = {_f(f.get('t0_s'), '{:.2f}')} s "
             f"(fault from {_f(f.get('fault_start_s'), '{:.2f}')} s)"]
    for key, text in sc.criteria_text(config, tick_s):
        ok = out.criteria.get(key)
        mark = "PASS" if ok else ("FAIL" if ok is not None else "n/a ")
        lines.append(f"  {mark}  {key}: {text}")
    lim = config.limits
    lines.append(f"figures          max speed {_f(f.get('max_speed_mps'), '{:.2f}')}/"
                 f"{lim.max_horizontal_speed_mps:g} m/s, climb {_f(f.get('max_climb_mps'), '{:.2f}')}/"
                 f"{lim.max_climb_rate_mps:g}, descent {_f(f.get('max_descent_mps'), '{:.2f}')}/"
                 f"{lim.max_descent_rate_mps:g}, yaw {_f(_deg(f.get('max_yaw_rate_rads')))}/"
                 f"{math.degrees(lim.max_yaw_rate_rads):g} deg/s, height {_f(f.get('max_height_m'))}/"
                 f"{lim.max_height_m:g} m, from home {_f(f.get('max_radius_m'))}/{lim.max_radius_m:g} m")
    lines.append(f"                 setpoints after release: sent {f.get('setpoints_sent_after_release')}, "
                 f"received {f.get('setpoints_received_after_release')}; longest setpoint gap "
                 f"{_f(_ms(f.get('longest_setpoint_gap_s')), '{:.0f}')} ms; re-acquisition "
                 f"{_f(f.get('recovery_s'), '{:.2f}')} s; frames {f.get('frames')}")
    ladder = [f"{k[:-8]} {f[k]:.2f}/{f.get(k[:-8] + '_limit_s', 0):.2f} s" for k in f
              if k.endswith("_after_s") and k != "override_after_s" and f[k] is not None]
    if f.get("override_after_s") is not None:
        ladder.append(f"pilot override noticed {f['override_after_s']:.2f} s after the switch")
    if ladder:
        lines.append("                 reaction after the fault: " + ", ".join(ladder))
    if run.error:
        lines.append(f"crash            {run.error}")
    for msg in out.failures:
        lines.append(f"  failed: {msg}")
    lines.append(f"outcome          {'PASS' if out.passed else 'FAIL'}")
    return "\n".join(lines)


def _deg(v):
    return None if v is None else math.degrees(v)


def _ms(v):
    return None if v is None else 1e3 * v


def _serve_realtime(args, opts, config, fault=None) -> int:
    import signal

    from follow.simserver import RealtimeSimServer

    if not (0 <= args.mavlink_port <= 65535 and 0 <= args.http_port <= 65535):
        return _err("ports must be in 0..65535")
    # options of the lock-step runner that the server would otherwise ignore without a word
    unused = [flag for flag, given in (("--out", args.out is not None),
                                       ("--pipeline/--no-pipeline", args.pipeline is not None),
                                       ("--pilot-override", args.pilot_override is not None))
              if given]
    if unused:
        return _err(f"{', '.join(unused)}: not used with --realtime (the server writes no run "
                    "folder and has no simulated pilot; the run folder is follow run's --out)")
    try:
        server = RealtimeSimServer(opts, config, args.mavlink_port, args.http_port,
                                   time.monotonic, time.sleep)
    except OSError as exc:
        return _err(f"cannot open the ports on 127.0.0.1: {exc}")
    faults = None
    if fault is not None:
        from follow.faults import RealtimeFaults

        faults = RealtimeFaults(server, fault, seed=args.seed or 0, short=args.short)
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    host, mport = server.mavlink_address
    _, hport = server.http_address

    def ready(truth: dict) -> None:
        box = truth.get("box")
        sel = "" if not box else " --box " + ",".join(f"{v:.0f}" for v in box)
        print(f"follow sim --realtime: {args.scenario}, {args.autopilot}, airborne and holding.\n"
              f"  MAVLink  udp 127.0.0.1:{mport}\n"
              f"  camera   http://127.0.0.1:{hport}/video.mjpg   (truth: /truth.json)\n"
              f"  the scenario starts when the app engages; follow it with:\n"
              f"  follow run --video http://127.0.0.1:{hport}/video.mjpg "
              f"--mavlink udpout:127.0.0.1:{mport}{sel}", flush=True)
        if faults is not None:
            sc = faults.scenario
            print(f"  fault    {sc.name}: {sc.injects} — armed when the app engages "
                  f"({'OFFBOARD' if args.autopilot == 'px4' else 'GUIDED'}); its pass criteria "
                  "are checked on the app's records (lock-step: follow sim --fault)", flush=True)

    server.serve(args.duration or None, on_ready=ready)
    if faults is not None:
        print(faults.report(), flush=True)
    print("follow sim --realtime: stopped", file=sys.stderr)
    return 0


def _f(v, fmt: str = "{:.1f}") -> str:
    return "n/a" if v is None else fmt.format(v)


def format_summary(m: dict, run, folder) -> str:
    """The end-of-run summary as the user reads it."""
    lv = m["limit_violations"]
    lines = [
        f"run folder       {folder}",
        f"simulated        {m['sim_time_s']:.1f} s in {run.wall_time_s:.1f} s wall "
        f"({run.speed_factor:.2f}x real time; set-up {run.setup_wall_s:.1f} s)",
        f"following from   {_f(m['first_follow_s'])} s; final state {m['final_state']}",
        f"target in image  {_f(m['in_image_pct'])} % of non-occluded time "
        f"(occluded {_f(m['occluded_pct'])} %)",
        f"distance ±2 m    {_f(m['distance_ok_pct'])} % of the time after 5 s "
        f"(median error {_f(m['distance_err_median_m'], '{:.2f}')} m)",
        f"centre error     {_f(m['centre_err_median_pct'])} % of the image width (median)",
        f"limit violations {lv['total']}",
        f"re-acquisitions  {m['reacquisitions']} (coast recoveries {m['coast_recoveries']})",
        f"tick             {_f(m['tick_ms_median'])} ms median, {_f(m['tick_ms_p99'])} ms p99 "
        f"(tracker {_f(m['track_ms_median'])} ms)",
    ]
    if m["override_at_s"] is not None:
        c = m["commands_after_override"]
        lines.append(f"pilot override   at {m['override_at_s']:.1f} s; afterwards "
                     f"{c['setpoints_sent']} setpoints, {c['gimbal_or_command_packets']} gimbal/"
                     f"command packets, {c['ticks_with_command']} commanding ticks")
    return "\n".join(lines)
