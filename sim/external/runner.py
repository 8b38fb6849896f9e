"""The camera/world process for an external autopilot: connections, stream, run folder.

One :class:`ExternalRun` owns

* the MAVLink connection to the autopilot (a connection string as pymavlink/MAVProxy spell it,
  opened by :func:`link.transport.open_transport`) and the :class:`TelemetryObserver` on it;
* optionally a relay port for the follow application (``app_port``): the application connects
  to ``udpout:127.0.0.1:APP_PORT`` instead of to the autopilot, every packet is passed through
  unchanged both ways, and the gimbal commands in it drive the simulated gimbal when the
  autopilot reports no gimbal attitude (without the relay those commands are never seen);
* the :class:`ExternalCamera` and the :class:`~sim.mjpeg.MjpegServer` that serves its frames;
* the run folder: ``truth.jsonl`` (one :class:`TruthRecord` per frame, written as it goes) and,
  at the end, ``summary.json`` (options, what the autopilot did, the metrics of
  :func:`~sim.external.metrics.external_metrics`).

:meth:`ExternalRun.step` does one pass with the time it is given; :meth:`ExternalRun.run` is the
real-time loop (its clock and sleep are injected; the defaults are ``time.monotonic`` and
``time.sleep`` — this module is, with ``python -m sim.external``, the only place that reads the
wall clock).
"""

from __future__ import annotations

import json
import logging
import math
import pathlib
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from link.mavlink import MavParser, dialect
from link.transport import UdpInTransport, open_transport, parse_connection_string
from sim.camera import PinholeCamera
from sim.external.camera import ExternalCamera, ExternalCameraParams, ExternalFrame
from sim.external.metrics import FlightLimits, external_metrics
from sim.external.observer import ObserverConfig, TelemetryObserver
from sim.mjpeg import MjpegServer
from sim.render import RenderParams
from sim.scenarios import make_scenario
from sim.world import GroundParams

__all__ = ["ExternalRun", "ExternalRunConfig", "RunStopped"]

_log = logging.getLogger(__name__)


class RunStopped(RuntimeError):
    """The run cannot go on (no autopilot within the connect timeout, link lost)."""


@dataclass(frozen=True)
class ExternalRunConfig:
    """Everything a camera/world run needs (the CLI fills it from its flags).

    Attributes
    ----------
    autopilot : str
        Connection string of the autopilot (``udpin:127.0.0.1:14551``, ``tcp:127.0.0.1:5762``,
        ``udpout:127.0.0.1:14550`` …).
    app_port : int or None
        UDP port on 127.0.0.1 where the follow application may connect through us (relay).
    http_port : int
        Port of the MJPEG server on 127.0.0.1 (0 = any free one).
    scenario, seed : str, int or None
        The scenario (``sim.scenarios``) and its seed (None = the scenario's own).
    width_px, height_px, hfov_deg : int, int, float
        The camera.
    jpeg_quality : int
        Quality of the streamed JPEGs (10..100).
    camera : ExternalCameraParams
    observer : ObserverConfig
    render : RenderParams
    ground : GroundParams or None
        Ground texture (None = the default; smaller ones build faster).
    duration_s : float or None
        Stop after this much scenario time (None = the scenario's duration).
    max_wall_s : float
        Stop after this long on the caller's clock whatever happens.
    connect_timeout_s : float
        Give up when no autopilot heartbeat arrives within this long.
    link_timeout_s : float
        Stop when the autopilot's heartbeat has been missing this long (after connecting).
    out_dir : str or None
        The run folder (created); None = write nothing.
    limits : FlightLimits
        For the flown-limit metrics.
    follow_distance_m : float or None
        Set distance for the distance metrics (None = the scenario's).
    initial_gimbal_pitch_rad : float or None
        The simulated gimbal's pitch before the first command, or a fixed camera's mount pitch
        (None = the scenario's start pitch, which looks at the target from the start pose).
    """

    autopilot: str = "udpin:127.0.0.1:14551"
    app_port: int | None = None
    http_port: int = 8554
    scenario: str = "walk"
    seed: int | None = None
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 80.0
    jpeg_quality: int = 85
    camera: ExternalCameraParams = field(default_factory=ExternalCameraParams)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    render: RenderParams = field(default_factory=RenderParams)
    ground: GroundParams | None = None
    duration_s: float | None = None
    max_wall_s: float = math.inf
    connect_timeout_s: float = 60.0
    link_timeout_s: float = 10.0
    out_dir: str | None = None
    limits: FlightLimits = field(default_factory=FlightLimits)
    follow_distance_m: float | None = None
    initial_gimbal_pitch_rad: float | None = None


class _Relay:
    """Passes the application's packets to the autopilot and the autopilot's back."""

    def __init__(self, port: int) -> None:
        self.app = UdpInTransport("127.0.0.1", port)
        self.to_app = 0
        self.from_app = 0

    def forward_to_app(self, packets: list[bytes]) -> None:
        if not self.app.peers:
            return
        for p in packets:
            self.app.send(p)
            self.to_app += 1


class ExternalRun:
    """The camera/world process (see the module notes).

    Parameters
    ----------
    config : ExternalRunConfig
    autopilot_transport : object, optional
        An already open transport to the autopilot (tests); default: ``open_transport``.
    """

    def __init__(self, config: ExternalRunConfig, autopilot_transport=None) -> None:
        self.config = config
        if autopilot_transport is None:
            parse_connection_string(config.autopilot)  # a typo fails before the slow part
        self.scenario = make_scenario(config.scenario, config.seed, config.ground)
        pitch = (config.initial_gimbal_pitch_rad if config.initial_gimbal_pitch_rad is not None
                 else self.scenario.start.gimbal_pitch_rad)
        obs_cfg = replace(config.observer, initial_gimbal_pitch_rad=float(pitch))
        self.observer = TelemetryObserver(obs_cfg)
        self.camera_model = PinholeCamera.from_fov_deg(config.width_px, config.height_px,
                                                       config.hfov_deg)
        self.camera = ExternalCamera(self.scenario, self.camera_model, self.observer,
                                     config.camera, config.render)
        self.transport = (autopilot_transport if autopilot_transport is not None
                          else open_transport(config.autopilot))
        self._datagram = bool(getattr(self.transport, "datagram", True))
        self._framer = None if self._datagram else MavParser()
        self.relay: _Relay | None = None
        self.server: MjpegServer | None = None
        try:
            self.relay = _Relay(config.app_port) if config.app_port is not None else None
            self.server = MjpegServer("127.0.0.1", config.http_port, config.jpeg_quality)
        except Exception:
            if self.relay is not None:
                self.relay.app.close()
            self.transport.close()
            raise
        self.folder = pathlib.Path(config.out_dir) if config.out_dir else None
        self._truth_fh = None
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._truth_fh = open(self.folder / "truth.jsonl", "w", encoding="utf-8")  # noqa: SIM115
        self.records: list[dict] = []
        self.render_ms: list[float] = []
        self.last_frame: ExternalFrame | None = None
        self._start_s: float | None = None
        self._connected_s: float | None = None
        self.stop_reason: str | None = None
        self._closed = False
        self.duration_s = (config.duration_s if config.duration_s is not None
                           else self.scenario.duration_s)

    # ------------------------------------------------------------------------------------------
    @property
    def stream_url(self) -> str:
        assert self.server is not None
        return self.server.url

    def step(self, now_s: float, perf: Callable[[], float] = time.perf_counter) -> ExternalFrame | None:
        """One pass: receive (and relay), answer, render and publish the frame due."""
        if self._start_s is None:
            self._start_s = now_s
        obs = self.observer
        for chunk in self.transport.receive():
            obs.receive(chunk, now_s, datagram=self._datagram)
            if self.relay is not None:
                if self._framer is None:
                    self.relay.forward_to_app([chunk])
                else:  # a byte stream: hand the application whole frames
                    self.relay.forward_to_app([m.get_msgbuf() for m in self._framer.feed(chunk)])
        if self.relay is not None:
            for chunk in self.relay.app.receive():
                self.relay.from_app += 1
                obs.observe_application(chunk, now_s)
                self.transport.send(chunk)
        obs.update(now_s)
        for packet in obs.data_to_send():
            self.transport.send(packet)
        if self._connected_s is None and obs.heartbeat is not None:
            self._connected_s = now_s
        t0 = perf()
        frame = self.camera.render_due(now_s)
        if frame is None:
            return None
        assert self.server is not None
        rec = frame.record.to_dict()
        self.server.publish(frame.image, frame.record.t_s, frame.record.frame, rec)
        self.render_ms.append(1000.0 * (perf() - t0))
        self.records.append(rec)
        if self._truth_fh is not None:
            self._truth_fh.write(json.dumps(rec, allow_nan=False) + "\n")
        self.last_frame = frame
        return frame

    def should_stop(self, now_s: float) -> str | None:
        """Why the run should end now (None: go on)."""
        cfg = self.config
        start = self._start_s if self._start_s is not None else now_s
        if now_s - start >= cfg.max_wall_s:
            return "max wall time"
        if self._connected_s is None:
            if now_s - start >= cfg.connect_timeout_s:
                return "no autopilot"
            return None
        if self.observer.link_age_s(now_s) > cfg.link_timeout_s:
            return "link lost"
        lf = self.last_frame
        if lf is not None and self.camera.started and lf.record.world_t_s >= self.duration_s:
            return "scenario over"
        return None

    def run(self, clock: Callable[[], float] = time.monotonic,
            sleep: Callable[[float], None] = time.sleep,
            stop: Callable[[], bool] = lambda: False) -> dict:
        """The real-time loop until :meth:`should_stop` or ``stop()``; returns the summary."""
        try:
            while True:
                now = clock()
                frame = self.step(now)
                reason = "stopped" if stop() else self.should_stop(now)
                if reason is not None:
                    self.stop_reason = reason
                    break
                if frame is None:
                    sleep(0.002)
        except KeyboardInterrupt:
            self.stop_reason = "interrupted"
        return self.finish(clock())

    # ------------------------------------------------------------------------------------------
    def summary(self, now_s: float) -> dict:
        cfg = self.config
        obs = self.observer
        rate = obs.clock.rate
        ms = np.array(self.render_ms) if self.render_ms else np.zeros(0)
        follow_d = (cfg.follow_distance_m if cfg.follow_distance_m is not None
                    else self.scenario.follow_distance_m)
        metrics = external_metrics(self.records, cfg.width_px, cfg.height_px, follow_d, cfg.limits)
        anchor = self.camera.anchor
        return {
            "kind": "external-autopilot camera/world run",
            "scenario": self.scenario.name, "seed": self.scenario.seed,
            "autopilot": cfg.autopilot,
            "autopilot_flavour": obs.autopilot.name if obs.autopilot else None,
            "system_id": obs.system_id, "observer_component_id": obs.config.component_id,
            "app_relay_port": cfg.app_port,
            "stream_url": self.server.url if self.server else None,
            "camera": {"width_px": cfg.width_px, "height_px": cfg.height_px,
                       "hfov_deg": cfg.hfov_deg, "fps": cfg.camera.fps},
            "gimbal_mode": obs.config.gimbal_mode,
            "gimbal_sources": dict(Counter(r["gimbal_source"] for r in self.records)),
            "position_sources": dict(Counter(r["position_source"] for r in self.records)),
            "origin": asdict(obs.origin) if obs.origin is not None else None,
            "world_anchor": asdict(anchor) if anchor is not None else None,
            "scenario_start_autopilot_s": self.camera.start_t_s,
            "autopilot_speedup": round(rate, 4) if rate is not None else None,
            "autopilot_reboots": obs.boot.reboots,
            "rate_requests": {_msg_name(k): _result_name(v) for k, v in obs.rate_requests.items()},
            "gimbal_commands_seen": obs.stats.gimbal_commands_seen,
            "timesync_replies": obs.stats.timesync_replies,
            "frames_rendered": self.camera.frames,
            "frames_skipped": self.camera.frames_skipped,
            "render_ms_median": round(float(np.median(ms)), 2) if ms.size else None,
            "render_ms_p99": round(float(np.percentile(ms, 99)), 2) if ms.size else None,
            "wall_s": round(now_s - self._start_s, 3) if self._start_s is not None else 0.0,
            "stop_reason": self.stop_reason,
            "metrics": metrics,
        }

    def finish(self, now_s: float) -> dict:
        """Close everything and write ``summary.json``; returns the summary."""
        summary = self.summary(now_s)
        if self.folder is not None:
            with open(self.folder / "summary.json", "w", encoding="utf-8") as fh:
                json.dump(summary, fh, indent=2, allow_nan=False, default=_json_default)
                fh.write("\n")
        self.close()
        return summary

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._truth_fh is not None:
            self._truth_fh.close()
        if self.server is not None:
            self.server.close()
        if self.relay is not None:
            self.relay.app.close()
        try:
            self.transport.close()
        except OSError:
            pass


def _msg_name(msg_id: int) -> str:
    cls = dialect.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else str(msg_id)


def _result_name(result: int | None) -> str:
    if result is None:
        return "no answer"
    entry = dialect.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
