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


# ---------------------------------------------------------------------------------------------
# a real `follow sim` killed mid-run
# ---------------------------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parent.parent
#: The child: a real fault run (20 % packet loss: the tlog and the status log both busy),
#: small and short so that it starts in a few seconds.
FOLLOW_SIM = [sys.executable, "-m", "follow", "sim", "--fault", "packet-loss-20", "--short",
              "--size", "320x240", "--no-progress"]


def _kill_follow_sims(folders: list[Path], early: list[bool], rng: random.Random) -> list[dict]:
    """Start one ``follow sim`` per folder (all at once); SIGKILL each at its own random moment
    — while it starts (``early``: 0.3–2 s after the start, before the first status record as a
    rule) or 0–2.5 s after its first status record. Returns, per child, whether it was still
    running when killed and its exit status."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([*FOLLOW_SIM, "--out", str(f)], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for f in folders]
    start = time.monotonic()
    kill_at: list[float | None] = [start + rng.uniform(0.3, 2.0) if e else None for e in early]
    delays = [rng.uniform(0.0, 2.5) for _ in folders]
    out: list[dict | None] = [None] * len(folders)
    try:
        while any(o is None for o in out):
            now = time.monotonic()
            assert now - start < 120.0, "follow sim wrote no status record in 120 s"
            for k, (proc, folder) in enumerate(zip(procs, folders, strict=True)):
                if out[k] is not None:
                    continue
                status = folder / "status.jsonl"
                if kill_at[k] is None and status.is_file() and status.stat().st_size > 0:
                    kill_at[k] = now + delays[k]
                if kill_at[k] is not None and now >= kill_at[k]:
                    alive = proc.poll() is None
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=10)
                    out[k] = {"alive_at_kill": alive, "returncode": proc.returncode}
                elif proc.poll() is not None:
                    raise AssertionError(f"follow sim ended by itself: {proc.stderr.read().decode()}")
            time.sleep(0.01)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
            proc.stderr.close()
    return out


def _read_folder(folder: Path) -> dict:
    """Parse what a killed run left; raises when a log does not parse."""
    out = {"status_records": 0, "torn_status": False, "tlog_records": 0}
    status, tlog = folder / "status.jsonl", folder / "flight.tlog"
    if status.is_file():
        log = read_status(status)
        out["status_records"], out["torn_status"] = len(log.records), log.torn_tail
        times = [r.t_s for r in log.records]
        assert times == sorted(times)
    if tlog.is_file():
        recs = list(TlogReader(tlog))
        assert all(r.message is not None for r in recs)  # every complete record decodes
        times = [r.unix_time_s for r in recs]
        out["tlog_records"] = len(times)
        assert times == sorted(times)
        if times:
            _pymavlink_count(tlog)
    truth = folder / "truth.jsonl"
    if truth.is_file():  # the recorder's other JSON-lines file: a torn last line at most
        lines = truth.read_bytes().split(b"\n")
        import json

        for line in lines[:-1]:
            json.loads(line)
    return out


def _pymavlink_count(path: Path) -> int:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    n = 0
    try:
        while (m := log.recv_match(blocking=False)) is not None:
            assert m.get_type() != "BAD_DATA", m
            n += 1
    finally:
        log.close()
    return n


@pytest.mark.slow
def test_a_follow_sim_killed_at_random_moments_leaves_logs_that_parse(tmp_path, caplog):
    """SIGKILL a real ``follow sim`` at seeded random moments (one while it starts, three in
    the frame loop): the tlog, the status log and the truth log parse up to the kill (the
    status reader skips a torn last line and says so), and ``follow replay`` on the folder
    either replays it or refuses with a message that names what is missing (exit 2) — never a
    traceback."""
    from follow.cli import main

    rng = random.Random(9)
    early = [True, False, False, False]
    folders = [tmp_path / f"kill{k}" for k in range(len(early))]
    kills = _kill_follow_sims(folders, early, rng)
    report = []
    for k, (folder, killed) in enumerate(zip(folders, kills, strict=True)):
        caplog.clear()
        parsed = _read_folder(folder)  # raises if a log does not parse: an unreadable log
        if parsed["torn_status"]:
            assert any("torn last line" in r.getMessage() for r in caplog.records)
        code = main(["replay", str(folder), "--no-video", "--no-plots", "--out", str(tmp_path / f"r{k}")])
        report.append((killed, parsed, code))
        assert killed["returncode"] == -signal.SIGKILL or not killed["alive_at_kill"]
        assert code in (0, 2)
    for killed, parsed, code in report:  # shown with pytest -s (the figures of issue 9)
        print(f"kill: alive={killed['alive_at_kill']} status={parsed['status_records']} records "
              f"(torn tail {parsed['torn_status']}) tlog={parsed['tlog_records']} records; "
              f"follow replay exit {code}")
    loop_kills = [p for _k, p, _c in report[1:]]
    assert all(p["status_records"] > 0 and p["tlog_records"] > 0 for p in loop_kills), report
