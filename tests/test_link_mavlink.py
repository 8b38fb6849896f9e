"""The shared MAVLink vocabulary: dialect, masks, codec robustness, signing keys."""

from __future__ import annotations

import hashlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link.mavlink import (
    CRC_CHECKED,
    FRAME_LOCAL_NED,
    TYPE_MASK_VELOCITY_YAW_RATE,
    MavEncoder,
    MavParser,
    SigningKeyError,
    TypeMask,
    dialect,
    heartbeat,
    load_signing_key,
    signing_timestamp,
    velocity_yaw_rate_setpoint,
)

KEY = bytes(range(32))
NOW_10US = signing_timestamp(1_800_000_000.0)


def _command_long(command=400, p1=1.0):
    return dialect.MAVLink_command_long_message(1, 1, command, 0, p1, 0, 0, 0, 0, 0, 0)


def test_dialect_is_mavlink2_and_a_superset_of_common():
    from pymavlink.dialects.v20 import common

    assert dialect.WIRE_PROTOCOL_VERSION == "2.0"
    assert set(common.mavlink_map) <= set(dialect.mavlink_map)
    assert dialect.MAVLINK_MSG_ID_MOUNT_STATUS in dialect.mavlink_map  # ArduPilot legacy mount
    assert CRC_CHECKED


def test_velocity_yaw_rate_mask_ignores_position_accel_and_yaw_only():
    mask = TYPE_MASK_VELOCITY_YAW_RATE
    assert mask == 1479 == 0x5C7
    assert TypeMask.position_ignored(mask) and TypeMask.acceleration_ignored(mask)
    assert not TypeMask.velocity_ignored(mask)
    assert mask & TypeMask.YAW_IGNORE and not mask & TypeMask.YAW_RATE_IGNORE
    assert not mask & TypeMask.FORCE_SET


def test_setpoint_round_trips_with_frame_and_mask():
    msg = velocity_yaw_rate_setpoint(1234, 1, 1, 1.5, -2.0, 0.25, 0.1)
    raw = MavEncoder(1, 191).encode(msg)
    (back,) = MavParser().feed(raw)
    assert back.coordinate_frame == FRAME_LOCAL_NED and back.type_mask == 1479
    assert (back.vx, back.vy, back.vz) == pytest.approx((1.5, -2.0, 0.25))
    assert back.yaw_rate == pytest.approx(0.1)
    assert back.get_srcSystem() == 1 and back.get_srcComponent() == 191


def test_setpoint_refuses_non_finite_values():
    with pytest.raises(ValueError, match="finite"):
        velocity_yaw_rate_setpoint(0, 1, 1, float("nan"), 0, 0, 0)


def test_encoder_sequence_numbers_advance_per_source():
    enc = MavEncoder(1, 191)
    seqs = [MavParser().feed(enc.encode(heartbeat(18)))[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_encoder_rejects_invalid_ids():
    with pytest.raises(ValueError, match="1..255"):
        MavEncoder(0, 191)


def test_parser_reassembles_a_stream_split_at_every_byte():
    enc = MavEncoder(1, 1)
    raw = b"".join(enc.encode(heartbeat(2, 12)) for _ in range(3))
    parser = MavParser()
    got = [m for i in range(len(raw)) for m in parser.feed(raw[i : i + 1])]
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3


def test_parser_drops_bad_crc_truncation_and_garbage_and_keeps_good_frames():
    enc = MavEncoder(1, 1)
    good = enc.encode(heartbeat(2, 12))
    bad_crc = bytearray(enc.encode(_command_long()))
    bad_crc[-1] ^= 0xFF
    truncated = enc.encode(_command_long())[:-3]
    stream = b"\x00\x13garbage" + bytes(bad_crc) + truncated + good
    parser = MavParser()
    got = parser.feed(stream)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert parser.stats.bad_frames >= 2 and parser.stats.messages == 1
    assert parser.stats.skipped_bytes >= len(b"\x00\x13garbage")


def test_datagram_mode_drops_a_cut_frame_instead_of_waiting_for_the_next_datagram():
    enc = MavEncoder(1, 1)
    parser = MavParser()
    assert parser.feed(enc.encode(_command_long())[:-5], datagram=True) == []
    got = parser.feed(enc.encode(heartbeat(2, 12)), datagram=True)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert parser.stats.bad_frames == 1


def test_parser_drops_unknown_message_ids():
    # A well-formed frame of message id 0xABCDE which no dialect defines.
    frame = bytearray(b"\xfd\x01\x00\x00\x00\x01\x01\xde\xbc\x0a\x00\x00\x00")
    parser = MavParser()
    assert parser.feed(bytes(frame)) == []
    assert parser.stats.unknown == 1


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_parser_survives_any_bytes_and_still_decodes_what_follows(chunks):
    parser = MavParser()
    for chunk in chunks:
        parser.feed(chunk)
    # Whatever came before, a clean frame after enough padding is decoded (the parser resyncs).
    good = MavEncoder(1, 1).encode(heartbeat(2, 12))
    # 300 bytes of padding exceed the longest frame (280) that a junk header could announce.
    got = parser.feed(b"\x00" * 300 + good * 2)
    assert any(m.get_type() == "HEARTBEAT" for m in got)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=64), st.integers(0, 60))
def test_parser_survives_corrupted_real_frames(noise, position):
    raw = bytearray(MavEncoder(1, 1).encode(_command_long()))
    raw[position % len(raw) : position % len(raw) + len(noise)] = noise
    MavParser().feed(bytes(raw))  # must not raise


def test_signed_frames_pass_and_unsigned_or_wrongly_signed_are_rejected_and_counted():
    parser = MavParser()
    parser.enable_signing(KEY, NOW_10US)
    signed = MavEncoder(1, 1)
    signed.enable_signing(KEY, NOW_10US)
    wrong = MavEncoder(1, 2)
    wrong.enable_signing(bytes(32), NOW_10US)
    assert [m.get_type() for m in parser.feed(signed.encode(_command_long()))] == ["COMMAND_LONG"]
    assert parser.feed(MavEncoder(1, 3).encode(_command_long())) == []
    assert parser.feed(wrong.encode(_command_long())) == []
    assert parser.stats.signature_rejected == 2
    assert parser.stats.signature_rejected_by_id == {dialect.MAVLINK_MSG_ID_COMMAND_LONG: 2}


def test_radio_status_may_pass_unsigned_like_ardupilot():
    parser = MavParser()
    parser.enable_signing(KEY, NOW_10US)
    radio = dialect.MAVLink_radio_status_message(200, 190, 90, 40, 30, 0, 0)
    assert [m.get_type() for m in parser.feed(MavEncoder(1, 68).encode(radio))] == ["RADIO_STATUS"]


def test_replayed_signed_frame_is_rejected():
    parser = MavParser()
    parser.enable_signing(KEY, NOW_10US)
    enc = MavEncoder(1, 1)
    enc.enable_signing(KEY, NOW_10US)
    raw = enc.encode(_command_long())
    assert len(parser.feed(raw)) == 1
    assert parser.feed(raw) == []  # same timestamp again: replay
    assert parser.stats.signature_rejected == 1


def test_stale_new_stream_is_rejected():
    parser = MavParser()
    parser.enable_signing(KEY, NOW_10US)
    enc = MavEncoder(1, 1)
    enc.enable_signing(KEY, NOW_10US - 2 * 60 * 100_000)  # two minutes old
    assert parser.feed(enc.encode(_command_long())) == []


def test_signing_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse\n")
    assert load_signing_key(raw) == KEY
    assert load_signing_key(hexed) == KEY
    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse").digest()


def test_signing_key_errors_name_the_file(tmp_path):
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
    empty = tmp_path / "empty.key"
    empty.write_text("  \n")
    with pytest.raises(SigningKeyError, match="empty"):
        load_signing_key(empty)
    with pytest.raises(SigningKeyError, match="32 bytes"):
        MavParser().enable_signing(b"short", 0)


def test_signing_timestamp_counts_10us_since_2015():
    assert signing_timestamp(1420070400.0) == 0
    assert signing_timestamp(1420070401.0) == 100_000
