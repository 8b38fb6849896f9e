"""Connection strings, real transports on 127.0.0.1 (UDP, TCP, a pseudo-terminal as serial
port), signing end to end, and tlog writing/reading (ours and pymavlink's reader)."""

from __future__ import annotations

import os
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from link.errors import BadConnectionStringError, LinkConnectionError, TlogFormatError
from link.mavlink import MavEncoder, heartbeat, signing_timestamp
from link.tlog import DIRECTION_RECEIVED, DIRECTION_SENT, TlogReader, TlogWriter
from link.transport import (
    Endpoint,
    SerialTransport,
    TcpClientTransport,
    TcpServerTransport,
    UdpInTransport,
    UdpOutTransport,
    open_transport,
    parse_connection_string,
)
from link.vehicle import FollowState, LinkConfig, SigningConfig, Vehicle, VelocityNed
from tests.link_peer import DT, OFFBOARD, PX4, Rig, ScriptedAutopilot

# ------------------------------------------------------------------------------------------------
# connection strings
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udpout:127.0.0.1:14550", Endpoint("udpout", "127.0.0.1", 14550)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
        ("/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
        ("/dev/ttyUSB0,921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
        ("/dev/serial/by-id/usb-CubePilot:115200", Endpoint("serial", device="/dev/serial/by-id/usb-CubePilot", baud=115200)),
        ("COM3", Endpoint("serial", device="COM3", baud=57600)),
    ],
)
def test_connection_strings_as_pymavlink_and_mavproxy_spell_them(text, expected):
    assert parse_connection_string(text) == expected


def test_serial_baud_argument_is_used_when_the_string_has_none():
    assert parse_connection_string("/dev/ttyS0", baud=115200).baud == 115200


@pytest.mark.parametrize(
    "text", ["", "udp:14550", "http://x:1", "udpin:host:99999", "udpout:127.0.0.1:0", "tcp::5760x"]
)
def test_bad_connection_strings_name_the_accepted_forms(text):
    with pytest.raises(BadConnectionStringError, match="udpin:HOST:PORT|port"):
        parse_connection_string(text)


def test_unopenable_transports_raise_link_connection_error(tmp_path):
    with pytest.raises(LinkConnectionError, match="cannot open serial"):
        open_transport(str(tmp_path / "dev" / "ttyNOPE"))
    busy = UdpInTransport("127.0.0.1", 0)
    try:
        with pytest.raises(LinkConnectionError, match="TCP"):
            TcpClientTransport("127.0.0.1", busy.local_address[1], connect_timeout_s=1.0)
    finally:
        busy.close()


# ------------------------------------------------------------------------------------------------
# real transports
# ------------------------------------------------------------------------------------------------


def _loop(vehicle, peer, duration_s, deadline_s=10.0, app=None):
    """Run vehicle and peer on simulated time, with a little real time for the sockets."""
    t, start = 0.0, time.monotonic()
    while t < duration_s:
        peer.poll(t)
        if peer.send_heartbeats:
            peer.attitude(int(t * 1000))
        vehicle.poll(t)
        if app is not None:
            app(vehicle, t)
        t = round(t + DT, 9)
        time.sleep(0.0005)
        assert time.monotonic() - start < deadline_s, "loopback test ran too long"


def _follow_app(vehicle, t):
    # engage once, as soon as the vehicle is known (an udpin: peer only hears us after our
    # first heartbeat, so its first heartbeat may come a second late)
    if vehicle.autopilot is not None and not getattr(vehicle, "_test_engaged", False):
        vehicle._test_engaged = True
        vehicle.request_follow_mode()
    if vehicle.commanding:
        vehicle.command_velocity(VelocityNed(1.0, 0.0, 0.0), 0.1, t)


@pytest.mark.parametrize("vehicle_side", ["udpout", "udpin"])
def test_follow_engages_over_udp_on_loopback(vehicle_side):
    if vehicle_side == "udpout":
        peer_t = UdpInTransport("127.0.0.1", 0)
        veh_t = open_transport(f"udpout:127.0.0.1:{peer_t.local_address[1]}")
    else:
        veh_t = open_transport("udpin:127.0.0.1:0")
        peer_t = UdpOutTransport("127.0.0.1", veh_t.local_address[1])
    try:
        vehicle = Vehicle(veh_t, LinkConfig(request_streams=False, camera=None))
        peer = ScriptedAutopilot(peer_t)
        _loop(vehicle, peer, 4.0, app=_follow_app)
        assert vehicle.autopilot is not None
        assert vehicle.follow_state is FollowState.FOLLOWING
        assert peer.custom_mode == OFFBOARD
        sps = peer.of_type("SET_POSITION_TARGET_LOCAL_NED")
        assert len(sps) >= 45 and sps[-1].vx == pytest.approx(1.0)
    finally:
        veh_t.close()
        peer_t.close()


def test_follow_engages_over_tcp_on_loopback():
    server = TcpServerTransport("127.0.0.1", 0)
    client = open_transport(f"tcp:127.0.0.1:{server.local_address[1]}")
    try:
        vehicle = Vehicle(client, LinkConfig(request_streams=False, camera=None))
        peer = ScriptedAutopilot(server)
        _loop(vehicle, peer, 4.0, app=_follow_app)
        assert vehicle.follow_state is FollowState.FOLLOWING
        assert len(peer.of_type("SET_POSITION_TARGET_LOCAL_NED")) >= 45
    finally:
        client.close()
        server.close()


def test_tcp_client_notices_the_server_closing():
    server = TcpServerTransport("127.0.0.1", 0)
    client = TcpClientTransport("127.0.0.1", server.local_address[1])
    for _ in range(50):
        server.receive()
        if server.connected:
            break
        time.sleep(0.01)
    server.close()
    for _ in range(50):
        client.receive()
        if not client.connected:
            break
        time.sleep(0.01)
    assert not client.connected
    client.send(b"x")  # must not raise
    client.close()


def test_serial_transport_on_a_pseudo_terminal():
    master, slave = os.openpty()
    try:
        port = SerialTransport(os.ttyname(slave), 115200)
        raw = MavEncoder(1, 1).encode(heartbeat(2, 12))
        os.write(master, raw)
        got = b""
        for _ in range(100):
            got += b"".join(port.receive())
            if len(got) >= len(raw):
                break
            time.sleep(0.005)
        assert got == raw
        port.send(b"\xfd\x00ping")
        time.sleep(0.01)
        assert os.read(master, 100) == b"\xfd\x00ping"
        port.close()
    finally:
        os.close(master)
        os.close(slave)


def test_udpin_drops_sends_until_a_peer_is_known():
    t = UdpInTransport("127.0.0.1", 0)
    t.send(b"lost")
    assert t.dropped_sends == 1
    t.close()


# ------------------------------------------------------------------------------------------------
# signing
# ------------------------------------------------------------------------------------------------

KEY = bytes(range(1, 33))
UNIX = 1.8e9


def test_signed_link_works_and_everything_we_send_is_signed():
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False)
    rig = Rig(config=config, sign_key=KEY)
    rig.peer.mav.signing.secret_key = KEY  # the peer checks our signatures too
    rig.connect().run(1.0)
    assert rig.vehicle.autopilot is not None
    assert rig.peer.received, "the peer accepted our signed packets"
    assert all(r.msg._signed for r in rig.peer.received)
    assert rig.vehicle.stats.signature_rejected == 0


def test_unsigned_and_wrongly_signed_commands_are_rejected_counted_and_not_acted_on():
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False)
    rig = Rig(config=config, sign_key=KEY).connect()
    unsigned = mav.MAVLink(None, 255, 190)
    wrong = mav.MAVLink(None, 255, 191)
    wrong.signing.secret_key = bytes(32)
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = signing_timestamp(UNIX)
    for sender in (unsigned, wrong):
        cmd = mav.MAVLink_command_long_message(1, 100, mav.MAV_CMD_CAMERA_TRACK_POINT, 0,
                                               0.5, 0.5, 0.1, 0, 0, 0, 0)
        rig.peer.send_raw(cmd.pack(sender))
    rig.run(0.1)
    assert rig.vehicle.camera.take_requests() == []
    assert not [r for r in rig.peer.received if r.msg.get_type() == "COMMAND_ACK"]
    stats = rig.vehicle.stats.parser
    assert stats.signature_rejected == 2
    assert stats.signature_rejected_by_id == {mav.MAVLINK_MSG_ID_COMMAND_LONG: 2}


def test_signing_timestamp_follows_the_link_clock():
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False)
    rig = Rig(config=config, sign_key=KEY).connect().run(100.0)
    last = rig.peer.received[-1]
    assert last.t_s > 99.0
    ts = int.from_bytes(bytes(last.msg.get_msgbuf()[-12:-6]), "little")
    # pymavlink alone would have advanced it by one tick per packet: ~100 packets = 1 ms
    assert ts / 1e5 + 1420070400 == pytest.approx(UNIX + last.t_s, abs=0.02)


def test_unsigned_autopilot_is_not_accepted_when_signing_is_on():
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False, camera=None)
    rig = Rig(config=config).run(1.0)  # the peer does not sign
    assert rig.vehicle.autopilot is None
    assert rig.vehicle.stats.signature_rejected >= 1


def test_signing_config_from_file_and_key_is_not_in_repr(tmp_path):
    path = tmp_path / "link.key"
    path.write_text(KEY.hex())
    cfg = SigningConfig.from_file(path, UNIX)
    assert cfg.key == KEY and KEY.hex() not in repr(cfg)
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short", UNIX)


# ------------------------------------------------------------------------------------------------
# tlog
# ------------------------------------------------------------------------------------------------


def _logged_rig(tmp_path):
    path = tmp_path / "flight.tlog"
    writer = TlogWriter(path, unix_offset_s=1.7e9)
    rig = Rig(config=LinkConfig(request_streams=False))
    rig.vehicle.tlog = writer
    rig.vehicle.set_packet_observer(writer.write)
    rig.connect()
    rig.app_command = (VelocityNed(0.5, 0.0, 0.0), 0.0)
    rig.vehicle.request_follow_mode()
    rig.run(2.0)
    return rig, path


def test_tlog_holds_both_directions_with_timestamps_and_direction_bits(tmp_path):
    rig, path = _logged_rig(tmp_path)
    records = list(TlogReader(path))
    assert len(records) == rig.vehicle.tlog.records
    sent = [r for r in records if r.direction == DIRECTION_SENT]
    received = [r for r in records if r.direction == DIRECTION_RECEIVED]
    assert {r.message.get_type() for r in sent} >= {"HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"}
    assert {r.message.get_type() for r in received} >= {"HEARTBEAT", "ATTITUDE", "COMMAND_ACK"}
    assert all(r.message.get_srcComponent() in (191, 100) for r in sent)
    assert all(r.message.get_srcSystem() == 1 and r.message.get_srcComponent() == 1 for r in received)
    times = [r.unix_time_s for r in records]
    assert times == sorted(times)
    assert 1.7e9 <= times[0] and times[-1] <= 1.7e9 + 3
    n_sp = sum(r.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for r in sent)
    assert n_sp == rig.vehicle.stats.setpoints_sent


def test_tlog_is_readable_by_pymavlink(tmp_path):
    from pymavlink import mavutil

    rig, path = _logged_rig(tmp_path)
    log = mavutil.mavlink_connection(str(path))
    types = []
    while (m := log.recv_match(blocking=False)) is not None:
        types.append((m.get_type(), m._link))
    assert ("SET_POSITION_TARGET_LOCAL_NED", 3) in types
    assert ("ATTITUDE", 0) in types
    assert len(types) == rig.vehicle.tlog.records


def test_tlog_cut_mid_record_by_a_killed_process_is_read_up_to_the_cut(tmp_path):
    rig, path = _logged_rig(tmp_path)
    full = path.read_bytes()
    total = rig.vehicle.tlog.records
    path.write_bytes(full[:-7])  # the process died while writing the last record
    reader = TlogReader(path)
    records = list(reader)
    assert len(records) == total - 1 and reader.truncated


def test_tlog_flushes_every_record(tmp_path):
    path = tmp_path / "live.tlog"
    writer = TlogWriter(path)
    raw = MavEncoder(1, 1).encode(heartbeat(2, 12))
    writer.write(1.0, raw)
    # read from another handle while the writer is still open, as after a kill -9
    data = path.read_bytes()
    assert data == struct.pack(">Q", 1_000_000) + raw
    writer.close()


def test_tlog_write_many_writes_the_bytes_of_one_write_per_record_and_flushes_them(tmp_path):
    enc = MavEncoder(1, 1)
    items = [(1.0, enc.encode(heartbeat(2, 12)), DIRECTION_RECEIVED),
             (1.0000017, bytearray(enc.encode(heartbeat(6, 8))), DIRECTION_SENT),
             (2.5, enc.encode(heartbeat(2, 12)), DIRECTION_RECEIVED)]
    one, many = TlogWriter(tmp_path / "one.tlog", 1.7e9), TlogWriter(tmp_path / "many.tlog", 1.7e9)
    for item in items:
        one.write(*item)
    many.write_many(items[:2])
    many.write_many([])
    many.write_many(iter(items[2:]))
    assert many.records == one.records == 3
    # flushed: readable from another handle while the writer is open
    assert (tmp_path / "many.tlog").read_bytes() == (tmp_path / "one.tlog").read_bytes()
    assert [r.direction for r in TlogReader(tmp_path / "many.tlog")] == [0, 3, 0]
    one.close()
    many.close()


def test_non_tlog_file_is_a_clear_error(tmp_path):
    path = tmp_path / "notes.tlog"
    path.write_bytes(b"this is not a telemetry log at all")
    with pytest.raises(TlogFormatError, match="not a tlog"):
        list(TlogReader(path))
    with pytest.raises(TlogFormatError, match="cannot read"):
        TlogReader(tmp_path / "missing.tlog")


def test_tlog_messages_filter(tmp_path):
    _rig, path = _logged_rig(tmp_path)
    kinds = {m.get_type() for _t, m in TlogReader(path).messages("HEARTBEAT")}
    assert kinds == {"HEARTBEAT"}


def test_px4_constants_used_in_these_tests_are_the_reference_values():
    assert OFFBOARD == 0x00060000 and PX4 == 12


def test_signed_packets_are_logged_whole_and_read_back_without_the_key(tmp_path):
    path = tmp_path / "signed.tlog"
    config = LinkConfig(signing=SigningConfig(KEY, UNIX), request_streams=False)
    rig = Rig(config=config, sign_key=KEY)
    writer = TlogWriter(path)
    rig.vehicle.set_packet_observer(writer.write)
    rig.connect().run(1.0)
    writer.close()
    records = list(TlogReader(path))
    assert records and all(r.message is not None for r in records)
    assert all(r.packet[2] & 1 for r in records)  # the signed flag: logged as on the wire
