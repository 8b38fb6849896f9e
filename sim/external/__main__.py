"""Camera and world for an external autopilot: ``python -m sim.external``.

Examples
--------
ArduPilot SITL (``sim_vehicle.py -v ArduCopter --console --map``; MAVProxy sends to 14550 and
14551)::

    python -m sim.external --autopilot udpin:127.0.0.1:14551 --scenario walk

PX4 SITL, through the relay so that a gimbal can be simulated from the application's commands::

    python -m sim.external --autopilot udpin:127.0.0.1:14540 --app-port 14560 --gimbal auto

The stream is at ``http://127.0.0.1:8554/stream.mjpg`` (``--http-port``); the run folder gets
``truth.jsonl`` while it runs and ``summary.json`` with the metrics at the end (Ctrl-C ends it).
This entry point and :mod:`sim.external.runner` are the only places that read the wall clock.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import pathlib
import sys

from link.errors import BadConnectionStringError, LinkConnectionError
from sim.external.camera import ExternalCameraParams
from sim.external.metrics import FlightLimits
from sim.external.observer import GIMBAL_MODES, ObserverConfig
from sim.external.runner import ExternalRun, ExternalRunConfig
from sim.mjpeg import MjpegError
from sim.scenarios import SCENARIOS, UnknownScenarioError
from sim.world import GroundParams

__all__ = ["main", "parser"]


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit():
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}")
    return int(w), int(h)


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NORTH,EAST in metres, got {text!r}") from None
    return a, b


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim.external",
        description="Render a scenario's camera view from an external autopilot's telemetry "
                    "(ArduPilot/PX4 SITL or the fake autopilot) and serve it as MJPEG over HTTP.",
        epilog="The follow application then runs against the same autopilot with "
               "--video http://127.0.0.1:PORT/stream.mjpg.")
    p.add_argument("--autopilot", default="udpin:127.0.0.1:14551", metavar="CONN",
                   help="MAVLink connection to the autopilot (udpin:/udpout:/tcp:HOST:PORT); "
                        "default udpin:127.0.0.1:14551 (ArduPilot SITL's second MAVProxy output)")
    p.add_argument("--app-port", type=int, default=None, metavar="PORT",
                   help="relay: the follow application connects to udpout:127.0.0.1:PORT and "
                        "its traffic is passed to the autopilot (needed to simulate a gimbal "
                        "from its commands when the autopilot has none)")
    p.add_argument("--http-port", type=int, default=8554, help="MJPEG server port (0 = any)")
    p.add_argument("--scenario", default="walk", help="scenario name (--list-scenarios)")
    p.add_argument("--seed", type=int, default=None, help="scenario seed (default: its own)")
    p.add_argument("--list-scenarios", action="store_true", help="list the scenarios and exit")
    p.add_argument("--ground-m-per-px", type=float, default=None, metavar="M",
                   help="ground texture resolution (default 0.05 m/px; coarser starts faster)")
    p.add_argument("--size", type=_size, default=(640, 480), metavar="WxH", help="image size")
    p.add_argument("--hfov-deg", type=float, default=80.0, help="horizontal field of view")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate in autopilot time")
    p.add_argument("--jpeg-quality", type=int, default=85)
    p.add_argument("--start-height-m", type=float, default=2.0,
                   help="people start walking when the vehicle reports at least this height "
                        "above home and has stopped climbing (0 = at once)")
    p.add_argument("--home-ne", type=_pair, default=None, metavar="N,E",
                   help="home's place in the scenario world (default: the vehicle's first "
                        "position is the scenario's start, behind the target)")
    p.add_argument("--no-align-heading", action="store_true",
                   help="keep the autopilot's north as the world's (default: turn the world so "
                        "the target is ahead of the vehicle's first heading)")
    p.add_argument("--gimbal", choices=GIMBAL_MODES, default="auto",
                   help="camera attitude: reported by the autopilot, simulated from the "
                        "application's commands (needs --app-port), auto (reported while it "
                        "arrives, else simulated), or fixed (hard-mounted camera)")
    p.add_argument("--gimbal-pitch-deg", type=float, default=None,
                   help="initial simulated pitch / fixed mount pitch (default: the scenario's "
                        "start pitch, looking at the target)")
    p.add_argument("--follow-distance-m", type=float, default=None,
                   help="set distance the distance metrics use (default: the scenario's, 8 m)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="stop after this much scenario time (default: the scenario's length)")
    p.add_argument("--max-wall-s", type=float, default=math.inf, help="stop after this long")
    p.add_argument("--connect-timeout-s", type=float, default=60.0)
    p.add_argument("--out", default="external-run", metavar="DIR",
                   help="run folder (a fresh DIR-2, DIR-3 … if DIR is not empty)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    return p


def _fresh(folder: str) -> pathlib.Path:
    base = pathlib.Path(folder)
    for i in range(1, 1000):
        p = base if i == 1 else base.with_name(f"{base.name}-{i}")
        if not p.exists() or (p.is_dir() and not any(p.iterdir())):
            return p
    raise SystemExit(f"no free run folder name next to {base}")


def _print_metrics(summary: dict) -> None:
    m = summary["metrics"]
    rows = [
        ("scenario", f"{summary['scenario']} (seed {summary['seed']})"),
        ("autopilot", f"{summary['autopilot_flavour']} on {summary['autopilot']}, "
                      f"speed-up {summary['autopilot_speedup']}"),
        ("frames", f"{m['frames']} scored, {summary['frames_rendered']} rendered, "
                   f"{summary['frames_skipped']} skipped"),
        ("scenario time", f"{m['sim_time_s']} s"),
        ("target in image", f"{m['in_image_pct']} % (occluded {m['occluded_pct']} %)"),
        ("distance within ±2 m", f"{m['distance_ok_pct']} % (median error "
                                 f"{m['distance_err_median_m']} m, p95 {m['distance_err_p95_m']} m)"),
        ("centring error", f"median {m['centre_err_median_pct']} % of the width"),
        ("flown limit violations", json.dumps(m["flight_limit_violations"])),
        ("render", f"median {summary['render_ms_median']} ms, p99 {summary['render_ms_p99']} ms"),
        ("stopped", str(summary["stop_reason"])),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.list_scenarios:
        for name, spec in SCENARIOS.items():
            print(f"{name:12s} {spec.description}")
        return 0
    try:
        w, h = args.size
        gimbal_pitch = (math.radians(args.gimbal_pitch_deg) if args.gimbal_pitch_deg is not None
                        else None)
        config = ExternalRunConfig(
            autopilot=args.autopilot, app_port=args.app_port, http_port=args.http_port,
            scenario=args.scenario, seed=args.seed, width_px=w, height_px=h,
            hfov_deg=args.hfov_deg, jpeg_quality=args.jpeg_quality,
            camera=ExternalCameraParams(fps=args.fps, start_height_m=args.start_height_m,
                                        home_ne_m=args.home_ne,
                                        align_heading=not args.no_align_heading),
            observer=ObserverConfig(gimbal_mode=args.gimbal), duration_s=args.duration_s,
            max_wall_s=args.max_wall_s, connect_timeout_s=args.connect_timeout_s,
            out_dir=str(_fresh(args.out)), limits=FlightLimits(),
            follow_distance_m=args.follow_distance_m, initial_gimbal_pitch_rad=gimbal_pitch,
            ground=(GroundParams(m_per_px=args.ground_m_per_px) if args.ground_m_per_px
                    else None))
        run = ExternalRun(config)
    except (UnknownScenarioError, ValueError, BadConnectionStringError, LinkConnectionError,
            MjpegError, OSError) as exc:
        print(f"python -m sim.external: {exc}", file=sys.stderr)
        return 2
    print(f"camera/world for {config.autopilot}: scenario {run.scenario.name}, "
          f"{w}x{h} at {args.fps:g} fps", flush=True)
    print(f"  stream   {run.stream_url}   (snapshot: {run.stream_url[:-len('stream.mjpg')]}frame.jpg)")
    if config.app_port is not None:
        print(f"  relay    the follow application connects to udpout:127.0.0.1:{config.app_port}")
    print(f"  truth    {config.out_dir}/truth.jsonl", flush=True)
    summary = run.run()
    print(f"run over ({summary['stop_reason']}); summary in {config.out_dir}/summary.json")
    _print_metrics(summary)
    return 0 if summary["stop_reason"] in ("scenario over", "interrupted", "max wall time",
                                           "stopped") else 1


if __name__ == "__main__":
    sys.exit(main())
