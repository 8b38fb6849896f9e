"""Child process for test_faults_records: writes numbered tlog and status-log records as fast as
it can until it is killed. Record k is written to the tlog first, then to the status log.

Usage: python tests/faults_kill_child.py TLOG STATUS
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from follow.status import StatusRecord, StatusWriter  # noqa: E402
from link.mavlink import MavEncoder, dialect, heartbeat  # noqa: E402
from link.tlog import DIRECTION_SENT, TlogWriter  # noqa: E402


def main(tlog_path: str, status_path: str) -> None:
    enc = MavEncoder(1, 191)
    tlog = TlogWriter(tlog_path, unix_offset_s=1.7e9)
    status = StatusWriter(status_path)
    pid = {f"loop{i}": {"p": 0.1 * i, "i": 0.01, "d": -0.2, "out": 1.5} for i in range(40)}
    print("ready", flush=True)
    k = 0
    while True:
        t = k * 0.01
        hb = heartbeat(dialect.MAV_TYPE_ONBOARD_CONTROLLER, custom_mode=k & 0xFFFFFFFF)
        tlog.write(t, enc.encode(hb), DIRECTION_SENT)
        status.write(StatusRecord(t_s=t, frame_index=k, state="follow", reason="x" * (k % 300),
                                  pid=pid, timings_ms={"total": 1.0}))
        k += 1


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
