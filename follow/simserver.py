"""The simulator in real time, as a separate program the app talks to like a real vehicle.

``follow sim --realtime`` runs this: the fake autopilot on UDP 127.0.0.1 (as SITL would be)
and the camera as an MJPEG stream over HTTP on 127.0.0.1, both at wall-clock pace, so that
``follow run --video http://127.0.0.1:PORT/video.mjpg --mavlink udpout:127.0.0.1:PORT`` in
another process follows the simulated person end to end::

    physics + MAVLink   FakeAutopilot.poll at 100 Hz (UDP, learns the app's address from its
                        first packet)
    camera              render at `fps` from the simulated vehicle + gimbal pose, JPEG, and
                        hand the newest frame to every HTTP client (multipart/x-mixed-replace)

The simulated vehicle starts already airborne — hovering at the follow height behind the
target, armed (the simulator arms its own simulated vehicle, nothing else), in the position-
hold mode, gimbal at the target — as if a pilot had flown it there; the app then engages
OFFBOARD/GUIDED itself. ``/truth.json`` gives the target's current box (for ``--box``).
The scenario's clock starts when the application first engages (the autopilot in
OFFBOARD/GUIDED, as the fault scenarios are armed): until then the people stand where the
scenario starts them, so the box printed at the start is still the person's when ``follow run``
— started by hand, or seconds later by a script — selects it. Only 127.0.0.1 is ever bound.
"""

from __future__ import annotations

import http.server
import json
import logging
import math
import threading
from collections.abc import Callable

import numpy as np

from follow.config import FollowConfig
from follow.lockstep import SimOptions, build_scenario

__all__ = ["RealtimeSimServer"]

log = logging.getLogger(__name__)

_HOLD_MODE = {"px4": "AUTO.LOITER", "ardupilot": "LOITER"}
_FOLLOW_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}


class _Frames:
    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.jpeg: bytes | None = None
        self.index = -1
        self.truth: dict = {}
        self.closed = False

    def publish(self, jpeg: bytes, truth: dict) -> None:
        with self.cond:
            self.jpeg, self.truth = jpeg, truth
            self.index += 1
            self.cond.notify_all()


def _handler(frames: _Frames):
    class Handler(http.server.BaseHTTPRequestHandler):
        def log_message(self, fmt, *args):  # the access log goes to logging, not stderr
            log.debug("http: " + fmt, *args)

        def do_GET(self):  # noqa: N802 - the http.server API
            if self.path.startswith("/truth.json"):
                with frames.cond:
                    body = json.dumps(frames.truth).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
                return
            if not self.path.startswith("/video.mjpg"):
                self.send_error(404, "try /video.mjpg or /truth.json")
                return
            self.send_response(200)
            self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
            self.send_header("Cache-Control", "no-cache")
            self.end_headers()
            last = -1
            try:
                while True:
                    with frames.cond:
                        while frames.index == last and not frames.closed:
                            frames.cond.wait(1.0)
                        if frames.closed:
                            return
                        jpeg, last = frames.jpeg, frames.index
                    self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                     + str(len(jpeg)).encode() + b"\r\n\r\n" + jpeg + b"\r\n")
            except (BrokenPipeError, ConnectionResetError):
                return

    return Handler


class RealtimeSimServer:
    """A scenario flown in real time behind UDP MAVLink and an MJPEG camera stream.

    Parameters
    ----------
    options : SimOptions
        Scenario, personality, resolution, frame rate (duration: how long to serve).
    config : FollowConfig
        Follow height/distance (start pose) and the camera's field of view.
    mavlink_port, http_port : int
        Ports on 127.0.0.1 (0: any free one; see :attr:`mavlink_address`, :attr:`http_address`).
    clock, sleep : callable
        ``time.monotonic`` and ``time.sleep``.
    """

    def __init__(self, options: SimOptions, config: FollowConfig | None, mavlink_port: int,
                 http_port: int, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        from sim.autopilot import FakeAutopilot, UdpTransport
        from sim.camera import PinholeCamera
        from sim.render import Renderer, RenderParams
        from sim.vehicle import GimbalCommand, GimbalState, MulticopterState

        self.options, self.config = options, config or FollowConfig()
        self.clock, self.sleep = clock, sleep
        self.scenario = build_scenario(options)
        self.camera = PinholeCamera(options.width_px, options.height_px, self.config.camera.hfov_rad)
        self.renderer = Renderer(self.camera, self.scenario.world,
                                 RenderParams(noise_seed=self.scenario.seed))
        self.transport = UdpTransport(bind=("127.0.0.1", int(mavlink_port)))
        start = self.scenario.start
        height = self.config.control.follow_height_m
        pos = (start.position_ned_m[0], start.position_ned_m[1], -height)
        self.autopilot = FakeAutopilot(options.autopilot, transport=self.transport,
                                       initial_state=MulticopterState.hovering(pos, start.yaw_rad))
        ap = self.autopilot
        t0 = clock()
        ap.poll(t0)
        ap.set_armed(True, "simulator")
        ap.enter_mode(ap.personality.mode(_HOLD_MODE[options.autopilot]), "simulator start")
        pitch = -math.atan2(height - 1.0, self.scenario.follow_distance_m)
        if ap.gimbal_manager is not None:
            ap.gimbal_manager.target = GimbalCommand(pitch_rad=pitch)
            ap.gimbal_state = GimbalState(t_s=t0, pitch_rad=pitch)
        self.lock = threading.Lock()
        self.frames = _Frames()
        self.http = http.server.ThreadingHTTPServer(("127.0.0.1", int(http_port)), _handler(self.frames))
        self.http.daemon_threads = True
        self._stop = threading.Event()
        self._t_world0: float | None = None  # set when the application first engages

    @property
    def mavlink_address(self) -> tuple[str, int]:
        return self.transport.local_address

    @property
    def http_address(self) -> tuple[str, int]:
        return self.http.server_address[:2]

    def stop(self) -> None:
        self._stop.set()

    @property
    def world_started_s(self) -> float | None:
        """When (on :attr:`clock`) the scenario's clock started — the application's first
        engagement — or None while it has not."""
        return self._t_world0

    def world_time_s(self, now_s: float) -> float:
        """The scenario's time at ``now_s``: 0 until the application first engages, then the
        seconds since."""
        t0 = self._t_world0
        return 0.0 if t0 is None else max(now_s - t0, 0.0)

    def _note_engagement(self, now_s: float) -> None:
        """Start the scenario's clock the first time the autopilot is in its follow mode."""
        if self._t_world0 is None and self.autopilot.mode.name == _FOLLOW_MODE[self.options.autopilot]:
            self._t_world0 = now_s
            log.info("the application engaged: the scenario's clock starts")

    def _render_loop(self) -> None:
        import cv2

        from sim.camera import CameraMount, camera_pose

        period = 1.0 / self.options.fps
        next_t = self.clock()
        while not self._stop.is_set():
            with self.lock:
                vs, gs = self.autopilot.vehicle, self.autopilot.gimbal_state
            world_t = self.world_time_s(self.clock())
            pose = camera_pose(vs.position_ned_m, vs.roll_rad, vs.pitch_rad, vs.yaw_rad,
                               max(gs.pitch_rad if gs else 0.0, -math.pi / 2),
                               gs.yaw_rad if gs else 0.0, CameraMount.gimbal())
            frame = self.renderer.render(pose, world_t, np.zeros(3), vs.velocity_ned_mps)
            ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            tgt = frame.truth.target
            truth = {"t_s": world_t, "box": list(tgt.box) if tgt is not None and tgt.box else None,
                     "visible_fraction": tgt.visible_fraction if tgt is not None else 0.0}
            if ok:
                self.frames.publish(buf.tobytes(), truth)
            next_t += period
            wait = next_t - self.clock()
            if wait > 0:
                self.sleep(wait)
            else:
                next_t = self.clock()

    def serve(self, duration_s: float | None = None, on_ready: Callable[[dict], None] | None = None) -> None:
        """Serve until :meth:`stop` or ``duration_s``; ``on_ready(first_truth)`` once the first
        frame is out."""
        http_thread = threading.Thread(target=self.http.serve_forever, name="http", daemon=True)
        http_thread.start()
        render = threading.Thread(target=self._render_loop, name="render", daemon=True)
        render.start()
        t0 = self.clock()
        ready = False
        next_t = t0
        try:
            while not self._stop.is_set():
                now = self.clock()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                with self.lock:
                    self.autopilot.poll(now)
                    self._note_engagement(now)
                if not ready and self.frames.index >= 0:
                    ready = True
                    if on_ready is not None:
                        with self.frames.cond:
                            truth = dict(self.frames.truth)
                        on_ready(truth)
                next_t += 0.01
                wait = next_t - self.clock()
                if wait > 0:
                    self.sleep(wait)
                else:
                    next_t = self.clock()
        finally:
            self._stop.set()
            with self.frames.cond:
                self.frames.closed = True
                self.frames.cond.notify_all()
            render.join(timeout=2.0)
            self.http.shutdown()
            self.http.server_close()
            self.transport.close()
