"""follow.status: records round-trip, whole lines survive a killed writer, torn tails."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from follow.status import StatusLogError, StatusRecord, StatusWriter, read_status

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def record(i: int) -> StatusRecord:
    return StatusRecord(
        t_s=i * 0.05, frame_index=i, frame_time_s=i * 0.05 - 0.01, box=(10.0, 20.0, 30.0, 80.0),
        confidence=0.8, fix_valid=True, fix_method="fused", fix_pos_ne_m=(5.0, 1.0),
        est_pos_ne_m=(np.float64(5.1), 1.1), est_nis=math.nan, state="follow",
        cmd_vel_ned_mps=(1.0, 0.0, -0.1), limited=("speed",),
        pid={"yaw": {"p": 0.1, "i": 0.0, "d": -0.01}}, timings_ms={"track": 6.5},
    )


def test_record_round_trips_through_json_with_nan_as_null(tmp_path):
    path = tmp_path / "status.jsonl"
    with StatusWriter(path) as w:
        for i in range(5):
            w.write(record(i))
    text = path.read_text()
    assert text.count("\n") == 5 and "NaN" not in text
    log = read_status(path)
    assert not log.torn_tail and len(log.records) == 5
    r = log.records[3]
    assert r.frame_index == 3 and r.box == (10.0, 20.0, 30.0, 80.0) and r.est_nis is None
    assert r.limited == ("speed",) and r.pid["yaw"]["d"] == -0.01
    assert json.loads(text.splitlines()[0])["schema"] == 1


def test_reader_skips_a_torn_last_line_and_says_so(tmp_path, caplog):
    path = tmp_path / "status.jsonl"
    with StatusWriter(path) as w:
        w.write(record(0))
        w.write(record(1))
    with path.open("ab") as f:
        f.write(b'{"t_s": 0.1, "frame_ind')
    log = read_status(path)
    assert log.torn_tail and log.torn_bytes > 0 and len(log.records) == 2
    assert "torn" in caplog.text


def test_damaged_line_in_the_middle_is_an_error_naming_the_line(tmp_path):
    path = tmp_path / "status.jsonl"
    path.write_text(json.dumps(record(0).to_dict()) + "\n{broken\n" + json.dumps(record(1).to_dict()) + "\n")
    with pytest.raises(StatusLogError, match="line 2"):
        read_status(path)


def test_reopening_a_log_cuts_the_torn_tail_before_appending(tmp_path):
    path = tmp_path / "status.jsonl"
    with StatusWriter(path) as w:
        w.write(record(0))
    with path.open("ab") as f:
        f.write(b'{"t_s": 9')
    with StatusWriter(path) as w:
        w.write(record(1))
    log = read_status(path)
    assert not log.torn_tail and [r.frame_index for r in log.records] == [0, 1]


def test_unknown_keys_from_a_newer_writer_are_ignored():
    d = record(0).to_dict()
    d["future_field"] = 3
    assert StatusRecord.from_dict(d).frame_index == 0
    with pytest.raises(StatusLogError):
        StatusRecord.from_dict({"frame_index": 1})


def test_pid_terms_enums_and_numpy_values_are_written_as_plain_json(tmp_path):
    from follow.control import PidTerms
    from follow.state import Mode

    rec = StatusRecord(t_s=1.0, pid={"yaw": PidTerms(0.1, 0.0, -0.2, -0.1, False, 0.05)},
                       state=Mode.FOLLOW, est_pos_ne_m=np.array([1.0, 2.0]), confidence=np.float32(0.5))
    path = tmp_path / "s.jsonl"
    with StatusWriter(path) as w:
        w.write(rec)
    back = read_status(path).records[0]
    assert back.pid["yaw"]["d"] == -0.2 and back.state == "follow"
    assert back.est_pos_ne_m == (1.0, 2.0) and back.confidence == 0.5


def test_unwritable_log_path_is_a_status_log_error(tmp_path):
    with pytest.raises(StatusLogError, match="cannot open"):
        StatusWriter(tmp_path / "no" / "such" / "dir" / "s.jsonl")


def test_writer_refuses_after_close(tmp_path):
    w = StatusWriter(tmp_path / "s.jsonl")
    w.close()
    with pytest.raises(StatusLogError, match="closed"):
        w.write(record(0))


WRITER = """
import sys
sys.path.insert(0, {root!r})
from follow.status import StatusRecord, StatusWriter
w = StatusWriter({path!r})
i = 0
pad = "x" * 3000  # long lines make a torn write more likely if lines were not written whole
print("ready", flush=True)
while True:
    w.write(StatusRecord(t_s=i * 0.01, frame_index=i, reason=pad))
    i += 1
"""


@pytest.mark.slow
def test_a_killed_writer_leaves_a_log_the_reader_can_read(tmp_path):
    """Given a process writing records as fast as it can, when it is killed with SIGKILL, then
    every complete line is a valid record, the indices have no gap, and at most the last line
    is torn."""
    path = tmp_path / "status.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(root=ROOT, path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    log = read_status(path)
    indices = [r.frame_index for r in log.records]
    assert len(indices) > 10
    assert indices == list(range(len(indices)))
