"""MAVSDK, an independent MAVLink implementation, flies the fake autopilot (both personalities).

MAVSDK-Python 4.x (PyPI ``mavsdk``) is a ctypes wrapper around the bundled C++ library
(``mavsdk/lib/libcmavsdk.so``), no server process. It is an optional test dependency: the test is
skipped where it is not installed. The fake autopilot runs in real time in a child process
(``python -m sim.autopilot``), as a SITL would, on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import math
import pathlib
import socket
import subprocess
import sys
import time

import pytest

mavsdk = pytest.importorskip(
    "mavsdk", reason="MAVSDK-Python (PyPI 'mavsdk', the test extra) is not installed")
mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio", reason="mavsdk without its asyncio API (needs 4.x)")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.gimbal import GimbalAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.gimbal import ControlMode, GimbalMode, SendMode  # noqa: E402
from mavsdk.plugins.offboard import VelocityBodyYawspeed, VelocityNedYaw  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
HOME_LAT, HOME_LON, HOME_AMSL = 47.397742, 8.545594, 488.0

pytestmark = pytest.mark.slow


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


async def _until(predicate, timeout_s: float, what: str, period_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = await predicate()
        if last:
            return last
        await asyncio.sleep(period_s)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")


@pytest.fixture(params=["px4", "ardupilot"])
def sitl(request):
    port = _free_udp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.autopilot", "--personality", request.param,
         "--udpout", f"127.0.0.1:{port}", "--duration-s", "120"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    yield port
    proc.terminate()
    try:
        _, stderr = proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, stderr = proc.communicate()
    assert b"Traceback" not in stderr, stderr.decode(errors="replace")


def test_mavsdk_reads_telemetry_arms_takes_off_and_flies_offboard_velocity(sitl):
    # MAVSDK's own autopilot-specific paths: on PX4 it writes MIS_TAKEOFF_ALT and sends
    # NAV_TAKEOFF with NaN, "Offboard" is OFFBOARD; on ArduPilot it switches to GUIDED and sends
    # the relative height in param7, "Offboard" is GUIDED.
    asyncio.run(_fly(sitl))


async def _fly(port: int) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        # Telemetry: MAVSDK's health (SYS_STATUS, HOME_POSITION), position, state.
        async def healthy():
            h = await telemetry.health()
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable and h

        await _until(healthy, 10.0, "a healthy, armable vehicle")
        pos = await _until(lambda: _finite_position(telemetry), 5.0, "a position")
        assert pos.latitude_deg == pytest.approx(HOME_LAT, abs=1e-6)
        assert pos.longitude_deg == pytest.approx(HOME_LON, abs=1e-6)
        assert pos.absolute_altitude_m == pytest.approx(HOME_AMSL, abs=0.1)
        assert not await telemetry.armed()
        assert not await telemetry.in_air()

        # Arm and take off.
        await action.set_takeoff_altitude(4.0)
        assert await action.get_takeoff_altitude() == pytest.approx(4.0)
        await action.arm()
        await _until(telemetry.armed, 3.0, "armed")
        await action.takeoff()

        async def up():
            p = await telemetry.position()
            return p.relative_altitude_m > 3.8 and p

        await _until(up, 12.0, "4 m above home")
        assert await telemetry.in_air()

        # Offboard: a setpoint first (MAVSDK streams it at 20 Hz), then start.
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        await offboard.start()
        assert await offboard.is_active()

        async def flying_north():
            v = await telemetry.velocity_ned()
            return abs(v.north_m_s - 2.0) < 0.1 and abs(v.east_m_s) < 0.1 and v

        await _until(flying_north, 6.0, "2 m/s north")
        mode = await telemetry.flight_mode()
        assert mode.name == "OFFBOARD"

        # Body-frame velocity with a yaw rate (BODY_NED, type mask 1479).
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 20.0))
        yaw0 = (await telemetry.attitude_euler()).yaw_deg
        await asyncio.sleep(2.0)
        yaw1 = (await telemetry.attitude_euler()).yaw_deg
        turned = (yaw1 - yaw0 + 180.0) % 360.0 - 180.0
        assert 25.0 < turned < 45.0, turned                      # ~20°/s for 2 s, with lag

        await offboard.stop()
        await action.land()

        async def down_and_disarmed():
            return not await telemetry.armed() and not await telemetry.in_air()

        await _until(down_and_disarmed, 20.0, "landed and disarmed")


def test_mavsdk_gimbal_plugin_finds_controls_and_reads_the_gimbal(sitl):
    asyncio.run(_gimbal(sitl))


async def _gimbal(port: int) -> None:
    # MAVSDK's gimbal plugin (protocol v2): REQUEST_MESSAGE GIMBAL_MANAGER_INFORMATION and
    # GIMBAL_DEVICE_INFORMATION, CONFIGURE to take control, DO_GIMBAL_MANAGER_PITCHYAW,
    # GIMBAL_DEVICE_ATTITUDE_STATUS read back, CONFIGURE -3 to release.
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        gimbal = GimbalAsync(system)

        async def listed():
            return (await gimbal.gimbal_list()).gimbals

        gimbals = await _until(listed, 8.0, "a gimbal in MAVSDK's list")
        gimbal_id = gimbals[0].gimbal_id
        await gimbal.take_control(gimbal_id, ControlMode.PRIMARY)
        await gimbal.set_angles(gimbal_id, 0.0, -40.0, 0.0, GimbalMode.YAW_FOLLOW, SendMode.ONCE)

        async def pointed():
            a = await gimbal.get_attitude(gimbal_id)
            return abs(a.euler_angle_forward.pitch_deg + 40.0) < 0.5 and a

        await _until(pointed, 4.0, "the gimbal at -40° pitch")
        await gimbal.release_control(gimbal_id)


async def _finite_position(telemetry):
    p = await telemetry.position()
    return math.isfinite(p.latitude_deg) and p
