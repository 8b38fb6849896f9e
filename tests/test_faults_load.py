"""The load benchmark's short version (``benchmarks/bench_load.py``): the real-time loop with
real threads and the real clock, the simulator's pictures at 30 frames/s, KAOT, the fake PX4
on an in-memory link, the status log and the tlog written as it goes — for a few seconds.

The 100 ms budget of the set point stream (2 × the 20 Hz period) is asserted when the
machine is not overloaded (load average below its CPU count): on a shared machine with a
load of several per core the OS scheduler alone leaves a thread unscheduled for longer, and
the benchmark, not this test, reports it with the load it ran under."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from follow.status import read_status
from link.tlog import TlogReader

_SPEC = importlib.util.spec_from_file_location(
    "bench_load", Path(__file__).resolve().parent.parent / "benchmarks" / "bench_load.py")
bench_load = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench_load)


@pytest.mark.slow
def test_the_realtime_loop_streams_setpoints_and_keeps_up_for_a_short_load_run(tmp_path):
    load_before = os.getloadavg()[0]
    r = bench_load.run_load(fps=30.0, duration_s=8.0, size=(640, 360), source="ring",
                            ring_frames=8, out_dir=str(tmp_path))
    load_after = os.getloadavg()[0]
    print(bench_load.format_result(r))
    assert r["error"] is None
    # the camera delivered its rate; every frame was either processed or dropped, never queued
    assert 0.9 * 30 * 8 <= r["frames_captured"] <= 1.1 * 30 * 8 + 2
    assert r["frames_processed"] + r["frames_dropped"] <= r["frames_captured"]
    assert r["frames_processed"] > 30
    # the app engaged and followed; the link streamed at 20 Hz and the latency was measured
    assert r["state_share_pct"].get("follow", 0.0) > 30.0, r["state_share_pct"]
    assert r["setpoints"] > 20 * 4
    assert 45.0 <= r["setpoint_gap_median_ms"] <= 55.0
    assert r["frame_to_setpoint"]["n"] > 10
    assert r["rss_peak_mib"] > 0 and r["rss_first_mib"] is not None
    # the records it wrote as it went parse
    assert len(read_status(tmp_path / "status.jsonl").records) == r["records_total"]
    assert r["frames_repeated"] == 0 and r["frames_rejected"] == 0
    assert sum(1 for _ in TlogReader(tmp_path / "flight.tlog")) > r["setpoints"]
    if max(load_before, load_after) < (os.cpu_count() or 1):
        assert r["pauses_over_2_periods"] == 0, r["setpoint_gap_max_ms"]
        assert r["setpoint_gap_max_ms"] <= 100.0
