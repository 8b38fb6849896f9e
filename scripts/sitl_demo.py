"""The closed loop with an external autopilot, end to end: three processes on 127.0.0.1.

    python scripts/sitl_demo.py                                    # px4 + ardupilot at 1x, 40 s
    python scripts/sitl_demo.py --personality px4 --speedup 1 2 5 --duration-s 30
    python scripts/sitl_demo.py --out runs/sitl-demo --json table.json

For each personality and speed-up it starts, as separate processes,

1. the project's fake autopilot standing in for an external SITL
   (``python -m sim.autopilot --personality P --udpin 127.0.0.1:AP --speedup N``, with its
   gimbal, whose attitude both the camera and the application read from the telemetry);
2. the camera and the world (``python -m sim.external --autopilot udpout:127.0.0.1:AP
   --app-port APP …``): renders the ``walk`` scenario from the autopilot's telemetry and serves
   it as MJPEG on http://127.0.0.1:HTTP/stream.mjpg;
3. ``follow run --video http://127.0.0.1:HTTP/stream.mjpg --mavlink udpout:127.0.0.1:APP
   --box …`` (through the camera's relay), the start box taken from ``/meta.json``.

``follow run`` never arms or takes off, so this script plays the pilot, on its own MAVLink link
to the autopilot (component 190, a ground station): GUIDED (ArduPilot), arm, take off to
``--takeoff-m`` (4 m). The people wait (the camera's ``--start-height-m``, 6 m) until the
application, once engaged, has climbed the vehicle to its follow height (8 m) and stopped
climbing; then the target walks and the scenario clock runs for ``--duration-s`` of autopilot
time. The pilot stays connected (heartbeats) and never commands anything after the take-off.

Every wait is bounded; only the processes started here are stopped (SIGINT, then SIGKILL by
their pid). Each run's folder holds ``camera/`` (truth.jsonl, summary.json with the metrics),
``follow/`` (status.jsonl, flight.tlog, summary.json with the latency) and the three logs; one
table is printed at the end. Exit status 0 when every run finished, 1 otherwise.

``--app-clock autopilot`` also runs ``follow run`` with its clock scaled by the speed-up
(``scripts/follow_run_scaled.py``): ``follow run`` itself keeps the wall clock, which at N×
makes it N times slower in the vehicle's time.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import signal
import socket
import subprocess
import sys
import time
import urllib.request

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from link.vehicle import LinkConfig, Vehicle  # noqa: E402

__all__ = ["DemoError", "run_one", "main", "format_table"]

PILOT_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER: a ground station, not the application's 191


class DemoError(RuntimeError):
    """A step of the demo did not happen within its time limit (the message says which)."""


def _free_port(kind: int) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class _Procs:
    """The processes this script started, stopped by their pid and nothing else."""

    def __init__(self) -> None:
        self.items: list[tuple[str, subprocess.Popen, object]] = []

    def start(self, name: str, argv: list[str], log_path: pathlib.Path) -> subprocess.Popen:
        log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        self.items.append((name, proc, log))
        return proc

    def stop(self, proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        return proc.returncode

    def stop_all(self) -> None:
        for _name, proc, log in reversed(self.items):
            self.stop(proc)
            log.close()


def _get_json(url: str, timeout_s: float = 2.0) -> dict | None:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            return json.loads(resp.read())
    except (OSError, ValueError):
        return None


class Pilot:
    """The harness's pilot: a ground-station link straight to the autopilot that arms and takes
    off, as a person with a transmitter or QGroundControl would, then only keeps the link up."""

    def __init__(self, conn: str) -> None:
        self.vehicle = Vehicle.connect(conn, LinkConfig(component_id=PILOT_COMPONENT_ID))

    def poll(self) -> None:
        self.vehicle.poll(time.monotonic())

    def _until(self, cond, timeout_s: float, what: str, procs=()) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if cond():
                return
            for name, p in procs:
                if p.poll() is not None:
                    raise DemoError(f"{name} exited (status {p.returncode}) while waiting for {what}")
            time.sleep(0.01)
        raise DemoError(f"timed out after {timeout_s:g} s waiting for {what}")

    def height_m(self) -> float:
        lp = self.vehicle.telemetry.local_position
        return -lp.down_m if lp is not None else 0.0

    def take_off(self, height_m: float, timeout_s: float, procs=()) -> None:
        v = self.vehicle
        self._until(lambda: v.connected(time.monotonic()) and v.telemetry.attitude is not None,
                    timeout_s, "the autopilot's heartbeat", procs)
        if v.autopilot.name == "ARDUPILOT":  # ArduCopter takes off in GUIDED
            self._command(v.set_mode("GUIDED"), "GUIDED", timeout_s, procs)
        self._command(v.arm(), "arm", timeout_s, procs)
        self._command(v.takeoff(height_m), "take-off", timeout_s, procs)
        self._until(lambda: self.height_m() > 0.9 * height_m, timeout_s,
                    f"the take-off to {height_m:g} m", procs)
        # PX4 switches from TAKEOFF to LOITER on its own when the take-off ends: let that happen
        # before the application starts (a mode change it did not ask for reads as the pilot's)
        self._until(lambda: "TAKEOFF" not in str(v.telemetry.mode), timeout_s,
                    "the end of the take-off mode", procs)

    def _command(self, pending, what: str, timeout_s: float, procs) -> None:
        self._until(lambda: pending.done, timeout_s, f"the {what} command's answer", procs)
        if not pending.ok:
            raise DemoError(f"the autopilot refused {what}: {pending.error}")

    def close(self) -> None:
        self.vehicle.close()


def run_one(personality: str, speedup: float, duration_s: float, out: pathlib.Path, *,
            scenario: str = "walk", size: str = "640x480", fps: float = 30.0,
            takeoff_m: float = 4.0, start_height_m: float = 6.0, tracker: str = "kaot",
            ground_m_per_px: float | None = None, startup_timeout_s: float = 60.0,
            gimbal: bool = True, app_clock: str = "wall") -> dict:
    """One closed-loop run; returns its table row (and the two summaries under ``camera`` and
    ``follow``). Raises :class:`DemoError` when a step does not happen in time.

    ``app_clock``: "wall" runs ``follow run`` as it is (its clock is the wall clock);
    "autopilot" runs it through ``scripts/follow_run_scaled.py`` with its clock at ``speedup``×
    wall time, i.e. in step with the autopilot's."""
    if app_clock not in ("wall", "autopilot"):
        raise ValueError(f"app_clock must be 'wall' or 'autopilot', got {app_clock!r}")
    out.mkdir(parents=True, exist_ok=False)
    py = sys.executable
    ap_port, app_port = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_DGRAM)
    http_port = _free_port(socket.SOCK_STREAM)
    wall_run_s = duration_s / speedup
    procs = _Procs()
    pilot = None
    t_start = time.monotonic()
    try:
        ap = procs.start("autopilot", [py, "-m", "sim.autopilot", "--personality", personality,
                                       "--udpin", f"127.0.0.1:{ap_port}", "--speedup", f"{speedup:g}"]
                         + ([] if gimbal else ["--no-gimbal"]), out / "autopilot.log")
        cam_argv = [py, "-m", "sim.external", "--autopilot", f"udpout:127.0.0.1:{ap_port}",
                    "--app-port", str(app_port), "--http-port", str(http_port),
                    "--scenario", scenario, "--size", size, "--fps", f"{fps:g}",
                    "--start-height-m", f"{start_height_m:g}", "--duration-s", f"{duration_s:g}",
                    "--max-wall-s", f"{wall_run_s + 3 * startup_timeout_s:g}",
                    "--out", str(out / "camera")]
        if ground_m_per_px:
            cam_argv += ["--ground-m-per-px", f"{ground_m_per_px:g}"]
        cam = procs.start("camera", cam_argv, out / "camera.log")
        base = f"http://127.0.0.1:{http_port}"
        pilot = Pilot(f"udpout:127.0.0.1:{ap_port}")
        pilot.take_off(takeoff_m, startup_timeout_s, [("autopilot", ap), ("camera", cam)])
        # the camera builds its scenario for a few seconds: wait for a frame with the target
        end = time.monotonic() + startup_timeout_s
        meta = None
        while time.monotonic() < end:
            pilot.poll()
            if cam.poll() is not None:
                raise DemoError(f"the camera process exited (status {cam.returncode}); "
                                f"see {out / 'camera.log'}")
            meta = _get_json(base + "/meta.json", 0.5)
            if meta and meta.get("in_image") and meta.get("box") and meta.get("height_m", 0) > 0.8 * takeoff_m:
                break
            meta = None
            time.sleep(0.1)
        if meta is None:
            raise DemoError(f"no camera frame with the target within {startup_timeout_s:g} s")
        box = ",".join(f"{v:.1f}" for v in meta["box"])
        scale = speedup if app_clock == "autopilot" else 1.0
        head = ([py, str(ROOT / "scripts" / "follow_run_scaled.py"), f"{speedup:g}"]
                if app_clock == "autopilot" else [py, "-m", "follow", "run"])
        fr = procs.start("follow run", head + [
            "--video", base + "/stream.mjpg", "--mavlink", f"udpout:127.0.0.1:{app_port}",
            "--box", box, "--tracker", tracker, "--no-video", "--out", str(out / "follow"),
            "--duration", f"{scale * (wall_run_s + 2 * startup_timeout_s):g}"], out / "follow.log")
        # the application engages and climbs to its follow height; then the people walk
        end = time.monotonic() + startup_timeout_s
        while True:
            pilot.poll()
            meta = _get_json(base + "/meta.json", 0.5) or {}
            if meta.get("started") or cam.poll() is not None:
                break
            if fr.poll() is not None:
                raise DemoError(f"follow run exited (status {fr.returncode}) before the scenario "
                                f"started; see {out / 'follow.log'}")
            if time.monotonic() > end:
                raise DemoError(f"the scenario did not start within {startup_timeout_s:g} s of "
                                f"follow run's start (the vehicle never passed {start_height_m:g} m "
                                f"and levelled off); see the reasons in {out / 'follow' / 'status.jsonl'}")
            time.sleep(0.1)
        # the loop runs: the camera ends after duration_s of scenario time (or its wall limit)
        end = time.monotonic() + wall_run_s + 3 * startup_timeout_s
        while cam.poll() is None and time.monotonic() < end:
            pilot.poll()
            if fr.poll() is not None and fr.returncode != 0:
                raise DemoError(f"follow run exited with status {fr.returncode}; "
                                f"see {out / 'follow.log'}")
            time.sleep(0.02)
        if cam.poll() is None:
            raise DemoError("the camera process did not finish in time")
        # the stream has ended, so follow run ends too (its source is over)
        try:
            fr.wait(30.0)
        except subprocess.TimeoutExpired:
            procs.stop(fr)
    finally:
        if pilot is not None:
            pilot.close()
        procs.stop_all()
    cam_summary = json.loads((out / "camera" / "summary.json").read_text())
    fs_path = out / "follow" / "summary.json"
    follow_summary = json.loads(fs_path.read_text()) if fs_path.exists() else {}
    m = cam_summary["metrics"]
    rt = follow_summary.get("realtime", {})
    f2s = rt.get("frame_to_setpoint", {})
    return {
        "personality": personality, "speedup": speedup, "app_clock": app_clock,
        "measured_speedup": cam_summary.get("autopilot_speedup"),
        "sim_time_s": m.get("sim_time_s"), "frames": m.get("frames"),
        "frames_skipped": cam_summary.get("frames_skipped"),
        "in_image_pct": m.get("in_image_pct"), "distance_ok_pct": m.get("distance_ok_pct"),
        "distance_err_median_m": m.get("distance_err_median_m"),
        "centre_err_median_pct": m.get("centre_err_median_pct"),
        "limit_violations": sum(m.get("flight_limit_violations", {}).values()),
        "flight_limit_violations": m.get("flight_limit_violations"),
        "latency_median_ms": f2s.get("median_ms"), "latency_p99_ms": f2s.get("p99_ms"),
        "follow_final_state": rt.get("final_state"),
        "follow_state_share_pct": rt.get("state_share_pct"),
        "gimbal_source": cam_summary.get("gimbal_source", cam_summary.get("gimbal_sources")),
        "wall_s": round(time.monotonic() - t_start, 1), "folder": str(out),
        "camera": cam_summary, "follow": follow_summary,
    }


def _fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, spec)


def format_table(rows: list[dict]) -> str:
    head = ("| personality | speed-up (measured) | follow run clock | scenario s | in image % | distance ±2 m % "
            "| distance err median m | centre err median % | limit violations "
            "| frame→setpoint median ms |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['personality']} | {r['speedup']:g}× ({_fmt(r['measured_speedup'], '.2f')}) "
            f"| {r['app_clock']} "
            f"| {_fmt(r['sim_time_s'], '.1f')} | {_fmt(r['in_image_pct'], '.1f')} "
            f"| {_fmt(r['distance_ok_pct'], '.1f')} | {_fmt(r['distance_err_median_m'], '.2f')} "
            f"| {_fmt(r['centre_err_median_pct'], '.1f')} | {r['limit_violations']} "
            f"| {_fmt(r['latency_median_ms'], '.1f')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scripts/sitl_demo.py", description=__doc__.splitlines()[0])
    p.add_argument("--personality", nargs="+", choices=("px4", "ardupilot"),
                   default=["px4", "ardupilot"])
    p.add_argument("--speedup", nargs="+", type=float, default=[1.0],
                   help="autopilot clock speed-ups to run (e.g. 1 2 5)")
    p.add_argument("--duration-s", type=float, default=40.0,
                   help="scenario time per run (autopilot seconds)")
    p.add_argument("--scenario", default="walk")
    p.add_argument("--size", default="640x480", help="camera image WxH")
    p.add_argument("--fps", type=float, default=30.0, help="camera frame rate (autopilot time)")
    p.add_argument("--tracker", default="kaot")
    p.add_argument("--ground-m-per-px", type=float, default=None,
                   help="ground texture resolution (coarser starts faster)")
    p.add_argument("--startup-timeout-s", type=float, default=60.0,
                   help="bound on each start-up step (heartbeat, take-off, first frame)")
    p.add_argument("--out", default=None, help="folder for the runs (default runs/<stamp>-sitl-demo)")
    p.add_argument("--app-clock", nargs="+", choices=("wall", "autopilot"), default=["wall"],
                   help="follow run's clock: wall (as it is) and/or autopilot (scaled by the "
                        "speed-up through scripts/follow_run_scaled.py); at 1x both are the same")
    p.add_argument("--no-gimbal", action="store_true",
                   help="autopilot without a gimbal: the camera simulates it from the "
                        "application's commands (the application then gets no gimbal attitude)")
    p.add_argument("--json", default=None,
                   help="also write the rows (with both summaries) to this JSON file")
    args = p.parse_args(argv)
    for s in args.speedup:
        if not (math.isfinite(s) and 0.1 <= s <= 50):
            p.error(f"--speedup must be in [0.1, 50], got {s:g}")
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        p.error(f"--duration-s must be > 0, got {args.duration_s:g}")
    out = pathlib.Path(args.out) if args.out else ROOT / "runs" / (
        time.strftime("%Y%m%d-%H%M%S") + "-sitl-demo")
    rows, failed = [], []
    for personality in args.personality:
        for s in args.speedup:
            for clock in dict.fromkeys(["wall"] if s == 1 else args.app_clock):
                folder = out / f"{personality}-x{s:g}-{clock}"
                print(f"sitl_demo: {personality} at {s:g}x, follow run clock {clock}, "
                      f"{args.duration_s:g} s -> {folder}", file=sys.stderr, flush=True)
                try:
                    rows.append(run_one(personality, s, args.duration_s, folder,
                                        scenario=args.scenario, size=args.size, fps=args.fps,
                                        tracker=args.tracker, ground_m_per_px=args.ground_m_per_px,
                                        startup_timeout_s=args.startup_timeout_s,
                                        gimbal=not args.no_gimbal, app_clock=clock))
                except (DemoError, OSError, ValueError, KeyError) as exc:
                    print(f"sitl_demo: {personality} at {s:g}x ({clock}) failed: {exc}",
                          file=sys.stderr)
                    failed.append((personality, s, str(exc)))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    print(format_table(rows))
    for personality, s, why in failed:
        print(f"FAILED {personality} {s:g}x: {why}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
