"""The fake autopilot over UDP on 127.0.0.1, driven by pymavlink's own mavutil helpers."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import FakeAutopilot, UdpTransport


@pytest.fixture
def mavutil(monkeypatch):
    monkeypatch.setenv("MAVLINK20", "1")
    from pymavlink import mavutil as mu

    return mu


class LockStepUdp:
    """A FakeAutopilot on a UDP socket and a mavutil connection to it, both in this process;
    the test advances simulated time itself (no sleeping, no wall clock in the autopilot)."""

    def __init__(self, mavutil, personality: str) -> None:
        self.transport = UdpTransport()
        self.ap = FakeAutopilot(personality, transport=self.transport)
        port = self.transport.local_address[1]
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="ardupilotmega")
        self.t = 0.0

    def advance(self, seconds: float, dt: float = 0.05) -> list:
        got = []
        for _ in range(int(round(seconds / dt))):
            self.t += dt
            self.ap.poll(self.t)
            deadline = time.monotonic() + 0.002
            while time.monotonic() < deadline:          # let loopback deliver; nothing sleeps
                m = self.conn.recv_match(blocking=False)
                if m is not None:
                    got.append(m)
        return got

    def connect(self) -> None:
        # udpout: the autopilot learns our address from our first datagram.
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        for _ in range(40):
            got = self.advance(0.05)
            if any(m.get_type() == "HEARTBEAT" for m in got):
                return
        raise AssertionError("no heartbeat over UDP")

    def ack(self, command: int) -> int:
        for _ in range(40):
            for m in self.advance(0.05):
                if m.get_type() == "COMMAND_ACK" and m.command == command:
                    return m.result
        raise AssertionError(f"no ACK for {command}")

    def close(self) -> None:
        self.conn.close()
        self.transport.close()


@pytest.fixture(params=["px4", "ardupilot"])
def udp(request, mavutil):
    link = LockStepUdp(mavutil, request.param)
    yield link
    link.close()


def test_mavutil_sees_the_vehicle_and_decodes_its_mode(udp, mavutil):
    udp.connect()
    assert udp.conn.target_system == 1                 # mavutil locked onto our vehicle
    hb = udp.conn.messages["HEARTBEAT"]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    expected = "LOITER" if udp.ap.personality.name == "px4" else "STABILIZE"
    assert udp.conn.flightmode == expected
    mapping = udp.conn.mode_mapping()
    assert mapping is not None
    assert ("OFFBOARD" if udp.ap.personality.name == "px4" else "GUIDED") in mapping
    assert udp.conn.messages["HEARTBEAT"].autopilot == udp.ap.personality.autopilot.mav_autopilot


def test_mavutil_set_mode_and_arm_helpers_work(udp, mavutil):
    udp.connect()
    target = "POSCTL" if udp.ap.personality.name == "px4" else "GUIDED"
    udp.conn.set_mode(target)
    assert udp.ack(mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    udp.advance(1.1)
    assert udp.conn.flightmode == target
    udp.conn.arducopter_arm()
    assert udp.ack(mav.MAV_CMD_COMPONENT_ARM_DISARM) == mav.MAV_RESULT_ACCEPTED
    udp.advance(1.1)
    assert udp.conn.motors_armed()


def test_mavutil_mode_mapping_numbers_match_the_heartbeat(udp, mavutil):
    udp.connect()
    if udp.ap.personality.name == "px4":
        base, main, sub = mavutil.px4_map["OFFBOARD"]
        assert (main << 16) | (sub << 24) == 393216
        udp.conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 1479, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        udp.conn.set_mode("OFFBOARD")
        assert udp.ack(mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    else:
        udp.conn.set_mode("LOITER")
        assert udp.ack(mav.MAV_CMD_DO_SET_MODE) == mav.MAV_RESULT_ACCEPTED
    udp.advance(1.1)
    hb = udp.conn.messages["HEARTBEAT"]
    assert mavutil.mode_string_v10(hb) == ("OFFBOARD" if udp.ap.personality.name == "px4" else "LOITER")


def test_telemetry_and_param_protocol_over_udp(udp, mavutil):
    udp.connect()
    udp.conn.param_fetch_all()
    got = udp.advance(1.0)
    types = {m.get_type() for m in got}
    assert {"ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "PARAM_VALUE"} <= types
    assert len(udp.conn.params) == len(udp.ap.params)


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_standalone_runner_talks_to_another_process(personality):
    port = _free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    proc = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--personality", personality,
                             "--udpout", f"127.0.0.1:{port}", "--duration-s", "8"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        parser = mav.MAVLink(None, 255, 190)
        parser.robust_parsing = True
        seen: dict[str, object] = {}
        peer = None
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and "COMMAND_ACK" not in seen:
            try:
                data, peer = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                seen[m.get_type()] = m
            if "HEARTBEAT" in seen and peer is not None and "sent" not in seen:
                req = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148,
                                                       0, 0, 0, 0, 0, 0)
                sock.sendto(req.pack(parser), peer)
                seen["sent"] = True
        assert seen["HEARTBEAT"].autopilot == (12 if personality == "px4" else 3)
        assert seen["COMMAND_ACK"].result == mav.MAV_RESULT_ACCEPTED
        assert (seen["COMMAND_ACK"].target_system, seen["COMMAND_ACK"].target_component) == (255, 190)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=5)
        sock.close()
    assert b"Traceback" not in stderr, stderr.decode(errors="replace")
    assert proc.returncode in (0, -15)


def test_the_runner_refuses_addresses_off_the_loopback():
    from sim.autopilot.__main__ import main

    with pytest.raises(SystemExit):
        main(["--udpout", "10.0.0.1:14550"])
    assert main(["--rate-hz", "0", "--duration-s", "0"]) == 2
    assert main(["--home", "47.3,nope,400", "--duration-s", "0"]) == 2
    assert main(["--wind-ned-mps", "1,2", "--duration-s", "0"]) == 2
    assert main(["--gust-std-mps", "-1", "--duration-s", "0"]) == 2
    port = _free_udp_port()                 # never the well-known ports: others may listen there
    assert main(["--home", "47.3,8.5,400", "--udpout", f"127.0.0.1:{port}", "--duration-s", "0.05"]) == 0
