"""Records survive: a process writing a tlog (``link.tlog``) and a status log
(``follow.status``) is killed with SIGKILL at random moments; both logs still parse up to that
moment — with the project's readers and with pymavlink's — and a writer reopening the status
log continues it cleanly."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.status import StatusRecord, StatusWriter, read_status
from link.tlog import TlogReader

CHILD = Path(__file__).with_name("faults_kill_child.py")


def _pymavlink_modes(path: Path) -> list[int]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    modes = []
    try:
        while (m := log.recv_match(blocking=False)) is not None:
            if m.get_type() == "HEARTBEAT":
                modes.append(m.custom_mode)
            elif m.get_type() == "BAD_DATA":
                raise AssertionError(f"pymavlink found bad data in the tlog: {m}")
    finally:
        log.close()
    return modes


def _check_logs(tlog: Path, status: Path) -> tuple[int, int]:
    reader = TlogReader(tlog)
    ours = [r.message.custom_mode for r in reader]
    assert ours == list(range(len(ours)))  # every complete record, in order, nothing garbled
    assert _pymavlink_modes(tlog) == ours
    log = read_status(status)
    frames = [r.frame_index for r in log.records]
    assert frames == list(range(len(frames)))
    # record k goes to the tlog first, then to the status log
    assert len(frames) <= len(ours) <= len(frames) + 1
    return len(ours), len(frames)


@pytest.mark.parametrize("seed", range(3))
def test_logs_parse_up_to_the_moment_of_a_sigkill(tmp_path, seed):
    tlog, status = tmp_path / "run.tlog", tmp_path / "status.jsonl"
    proc = subprocess.Popen([sys.executable, str(CHILD), str(tlog), str(status)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read()
        time.sleep(random.Random(seed).uniform(0.05, 0.4))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    n_tlog, n_status = _check_logs(tlog, status)
    assert n_status > 10
    # a new writer continues the killed run's status log without a damaged line in between
    with StatusWriter(status) as w:
        w.write(StatusRecord(t_s=1e6, frame_index=n_status))
    assert [r.frame_index for r in read_status(status).records] == list(range(n_status + 1))


def _write_logs(tmp_path: Path, n: int) -> tuple[bytes, bytes]:
    from link.mavlink import MavEncoder, dialect, heartbeat
    from link.tlog import TlogWriter

    enc = MavEncoder(1, 191)
    with TlogWriter(tmp_path / "a.tlog", 1.7e9) as tl, StatusWriter(tmp_path / "a.jsonl") as sw:
        for k in range(n):
            tl.write(k * 0.01, enc.encode(heartbeat(dialect.MAV_TYPE_ONBOARD_CONTROLLER, custom_mode=k)))
            sw.write(StatusRecord(t_s=k * 0.01, frame_index=k, reason="é" * (k % 7)))
    return (tmp_path / "a.tlog").read_bytes(), (tmp_path / "a.jsonl").read_bytes()


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_logs_cut_at_any_byte_read_as_their_complete_prefix(tmp_path_factory, cut_tlog, cut_status):
    tmp = tmp_path_factory.mktemp("cut")
    tlog_bytes, status_bytes = _write_logs(tmp, 30)
    tlog, status = tmp / "cut.tlog", tmp / "cut.jsonl"
    tlog.write_bytes(tlog_bytes[: int(cut_tlog * len(tlog_bytes))])
    status.write_bytes(status_bytes[: int(cut_status * len(status_bytes))])
    ours = [r.message.custom_mode for r in TlogReader(tlog)]
    assert ours == list(range(len(ours)))
    if ours:  # see the pymavlink test below for a log whose first record is torn
        assert _pymavlink_modes(tlog) == ours
    frames = [r.frame_index for r in read_status(status).records]
    assert frames == list(range(len(frames)))


@pytest.mark.xfail(strict=True, raises=AttributeError,
                   reason="pymavlink 2.4.50 mavmmaplog.init_arrays: a torn FIRST record of a message "
                   "type makes recv_msg return None and add_message(None) raises (upstream bug)")
def test_pymavlink_reads_a_tlog_whose_only_record_is_torn(tmp_path):
    tlog_bytes, _ = _write_logs(tmp_path, 2)
    path = tmp_path / "torn.tlog"
    path.write_bytes(tlog_bytes[:20])  # timestamp + part of the first packet
    assert list(TlogReader(path)) == []  # ours: nothing complete, no error
    assert _pymavlink_modes(path) == []


def test_project_code_reads_tlogs_with_link_tlog_never_with_pymavlinks_readers():
    """pymavlink's tlog readers fail on a torn first record (the xfail above); the project's
    code (replay included, once it exists) must read logs with ``link.tlog.TlogReader``, which
    reads any cut-off log as its complete prefix. This walks every module outside the tests."""
    import ast

    root = Path(__file__).resolve().parent.parent
    banned = {"pymavlink.mavutil", "pymavlink.mavmmaplog", "pymavlink.DFReader"}
    offenders = []
    for package in ("follow", "link", "sim", "tracker", "scripts", "benchmarks"):
        for path in sorted((root / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                offenders += [f"{path.relative_to(root)}:{node.lineno} {n}" for n in names if n in banned]
    assert offenders == []
