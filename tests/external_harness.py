"""Helpers for the external-autopilot tests: a fake autopilot running over UDP in a thread with
its clock at N× real time, and a stand-in for ``follow run`` that commands it through
``link.vehicle.Vehicle`` (the library part of what ``follow run`` will do)."""

from __future__ import annotations

import math
import threading
import time

from link.vehicle import FollowState, LinkConfig, Vehicle, VelocityNed
from sim.autopilot import AutopilotConfig, FakeAutopilot, UdpTransport


class ThreadedAutopilot:
    """FakeAutopilot on 127.0.0.1 UDP, polled every 5 ms with ``now = speedup × wall``."""

    def __init__(self, personality: str = "px4", speedup: float = 1.0, gimbal: bool = True) -> None:
        cfg = AutopilotConfig() if gimbal else AutopilotConfig(gimbal=None)
        self.transport = UdpTransport(bind=("127.0.0.1", 0))
        self.autopilot = FakeAutopilot(personality, transport=self.transport, config=cfg)
        self.speedup = speedup
        self.port = self.transport.local_address[1]
        self._stop = threading.Event()
        self.lock = threading.Lock()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, name="fake-autopilot", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                self.autopilot.poll((time.monotonic() - self._t0) * self.speedup)
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.transport.close()


class StandIn:
    """What ``follow run`` does with the link, minus the vision: connect, arm, take off, engage
    the follow mode, stream velocity (and gimbal) commands."""

    def __init__(self, conn: str) -> None:
        self.vehicle = Vehicle.connect(conn, LinkConfig())

    def poll_until(self, cond, timeout_s: float, command=None) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            now = time.monotonic()
            if command is not None:
                command(now)
            self.vehicle.poll(now)
            if cond():
                return True
            time.sleep(0.005)
        return False

    def height_m(self) -> float:
        lp = self.vehicle.telemetry.local_position
        return -lp.down_m if lp is not None else 0.0

    def take_off(self, height_m: float, timeout_s: float = 20.0) -> None:
        v = self.vehicle
        assert self.poll_until(lambda: v.connected(time.monotonic()), 5.0), "no heartbeat"
        if v.autopilot.name == "ARDUPILOT":
            pc = v.set_mode("GUIDED")
            assert self.poll_until(lambda: pc.done, 5.0) and pc.ok, pc.error
        pc = v.arm()
        assert self.poll_until(lambda: pc.done, 5.0) and pc.ok, pc.error
        pc = v.takeoff(height_m)
        assert self.poll_until(lambda: pc.done, 5.0) and pc.ok, pc.error
        assert self.poll_until(lambda: self.height_m() > 0.9 * height_m, timeout_s), \
            f"take-off reached only {self.height_m():.1f} m"
        # PX4 switches to LOITER on its own when the take-off ends; engage after that
        self.poll_until(lambda: "TAKEOFF" not in str(v.telemetry.mode), 5.0)

    def engage(self, timeout_s: float = 10.0) -> None:
        v = self.vehicle
        v.request_follow_mode()
        ok = self.poll_until(lambda: v.follow_state is FollowState.FOLLOWING, timeout_s,
                             command=lambda now: v.command_velocity(VelocityNed.zero(), 0.0, now))
        assert ok, f"follow mode not engaged: {v.follow_state} {v.release_detail} {v.engage_error}"

    def fly(self, velocity: VelocityNed, yaw_rate_rads: float, seconds: float,
            gimbal_pitch_rad: float | None = None) -> None:
        v = self.vehicle

        def command(now: float) -> None:
            v.command_velocity(velocity, yaw_rate_rads, now)
            if gimbal_pitch_rad is not None:
                v.command_gimbal(gimbal_pitch_rad, 0.0, now)

        self.poll_until(lambda: False, seconds, command=command)

    def close(self) -> None:
        self.vehicle.close()


def heading_velocity(yaw_rad: float, speed_mps: float) -> VelocityNed:
    return VelocityNed(speed_mps * math.cos(yaw_rad), speed_mps * math.sin(yaw_rad), 0.0)
