"""Run the fake autopilot in real time over UDP on 127.0.0.1, like a SITL autopilot.

Examples
--------
Send to a ground station / MAVSDK listening on 14540 (PX4 SITL's offboard port)::

    python -m sim.autopilot --personality px4 --udpout 127.0.0.1:14540

Listen on 14550 and answer whoever talks (``mavproxy.py --master udpout:127.0.0.1:14550``)::

    python -m sim.autopilot --personality ardupilot --udpin 127.0.0.1:14550

This runner is the only place where the lock-step autopilot is driven by a real clock
(``time.monotonic``); the library code never reads one.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

from sim.autopilot.core import AutopilotConfig, FakeAutopilot
from sim.autopilot.transport import UdpTransport
from sim.vehicle import MulticopterParams, WindParams

__all__ = ["main"]


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    if not (host == "localhost" or host.startswith("127.")):
        raise argparse.ArgumentTypeError(f"the simulator only talks to 127.0.0.1, got {host!r}")
    return host, int(port)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.autopilot", description=__doc__.splitlines()[0])
    p.add_argument("--personality", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--udpout", "--udp", type=_address, metavar="HOST:PORT", dest="udpout",
                   help="send to HOST:PORT (as PX4 SITL sends to 14540/14550)")
    p.add_argument("--udpin", type=_address, metavar="HOST:PORT",
                   help="listen on HOST:PORT and answer whoever sends")
    p.add_argument("--rate-hz", type=float, default=100.0, help="poll rate of the real-time loop")
    p.add_argument("--duration-s", type=float, default=math.inf, help="stop after this long")
    p.add_argument("--home", type=str, default=None, metavar="LAT,LON,AMSL",
                   help="home position (deg, deg, m)")
    p.add_argument("--no-gimbal", action="store_true", help="no gimbal (no gimbal manager)")
    p.add_argument("--rangefinder", action="store_true", help="report DISTANCE_SENSOR")
    p.add_argument("--gust-std-mps", type=float, default=0.0, help="horizontal wind gusts (m/s std)")
    p.add_argument("--wind-ned-mps", type=str, default="0,0,0", metavar="N,E,D", help="mean wind (m/s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the gusts")
    p.add_argument("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.udpout is None and args.udpin is None:
        args.udpout = ("127.0.0.1", 14540 if args.personality == "px4" else 14550)
    if not (math.isfinite(args.rate_hz) and 1.0 <= args.rate_hz <= 1000.0):
        print(f"--rate-hz must be in [1, 1000], got {args.rate_hz}", file=sys.stderr)
        return 2
    kwargs = {}
    if args.home:
        try:
            lat, lon, amsl = (float(v) for v in args.home.split(","))
        except ValueError:
            print(f"--home must be LAT,LON,AMSL, got {args.home!r}", file=sys.stderr)
            return 2
        kwargs.update(home_lat_deg=lat, home_lon_deg=lon, home_amsl_m=amsl)
    if args.no_gimbal:
        kwargs["gimbal"] = None
    try:
        mean = tuple(float(v) for v in args.wind_ned_mps.split(","))
        if args.gust_std_mps != 0 or any(mean):
            kwargs["vehicle"] = MulticopterParams(wind=WindParams(
                mean_ned_mps=mean, gust_std_mps=args.gust_std_mps, seed=args.seed))
    except ValueError as exc:
        print(f"bad wind: {exc}", file=sys.stderr)
        return 2
    try:
        config = AutopilotConfig(rangefinder=args.rangefinder, **kwargs)
        transport = UdpTransport(bind=args.udpin or ("127.0.0.1", 0), remote=args.udpout)
    except (ValueError, OSError) as exc:
        print(f"cannot start: {exc}", file=sys.stderr)
        return 1
    autopilot = FakeAutopilot(args.personality, transport=transport, config=config)
    host, port = transport.local_address
    target = f", sending to {args.udpout[0]}:{args.udpout[1]}" if args.udpout else ""
    print(f"fake {args.personality} autopilot on udp {host}:{port}{target}", flush=True)
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    try:
        while True:
            now = time.monotonic() - start
            if now >= args.duration_s:
                break
            autopilot.poll(now)
            time.sleep(max(0.0, period - (time.monotonic() - start - now)))
    except KeyboardInterrupt:
        pass
    finally:
        transport.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
