"""The SITL demo end to end: ``scripts/sitl_demo.py`` starts the fake autopilot (standing in for an
external SITL), the camera/world process and ``follow run`` as three processes on 127.0.0.1, and
the loop must actually follow — judged from the camera process's ground truth, not from what the
application believes."""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from sim.people import WALK_MPS

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "sitl_demo.py"


def _truth(folder: pathlib.Path) -> list[dict]:
    lines = (folder / "camera" / "truth.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["started"]]


@pytest.mark.slow
@pytest.mark.parametrize("personality,speedup,app_clock", [
    ("px4", 1.0, "wall"),             # follow run exactly as a user runs it
    ("ardupilot", 2.0, "autopilot"),  # SITL at 2x, follow run's clock scaled to match
])
def test_follow_run_follows_the_walking_person_through_an_external_autopilot(
        personality, speedup, app_clock, tmp_path):
    duration_s = 10.0
    out = tmp_path / "demo"
    cmd = [sys.executable, str(SCRIPT), "--personality", personality, "--speedup", f"{speedup:g}",
           "--app-clock", app_clock,
           "--duration-s", f"{duration_s:g}", "--size", "320x240", "--ground-m-per-px", "0.1",
           "--startup-timeout-s", "40", "--out", str(out), "--json", str(tmp_path / "rows.json")]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=150)
    assert res.returncode == 0, res.stdout + res.stderr
    (row,) = json.loads((tmp_path / "rows.json").read_text())
    folder = pathlib.Path(row["folder"])

    # the three processes really ran against each other
    assert row["measured_speedup"] == pytest.approx(speedup, rel=0.03)
    assert row["camera"]["autopilot_flavour"] == personality.upper()
    assert row["camera"]["stop_reason"] == "scenario over"
    assert row["follow"]["kind"] == "follow run"
    # following most of the time (the last record may be a coast: the stream ends first)
    assert row["follow_state_share_pct"].get("follow", 0.0) >= 60.0
    assert row["follow"]["realtime"]["frames_processed"] > 20
    gimbal = row["camera"]["gimbal_sources"]
    assert list(gimbal) == ["GIMBAL_DEVICE_ATTITUDE_STATUS"]  # the autopilot's gimbal, reported
    assert row["app_clock"] == app_clock

    # the loop followed: target in view, at the set distance, within the limits …
    assert row["sim_time_s"] == pytest.approx(duration_s, abs=0.5)
    assert row["in_image_pct"] >= 90.0
    assert row["distance_ok_pct"] >= 90.0
    assert row["limit_violations"] == 0
    recs = _truth(folder)
    veh = np.array([r["vehicle_ned_m"][:2] for r in recs])
    tgt = np.array([r["target_ne_m"] for r in recs])
    # … and the vehicle moved with the person (a hovering vehicle loses it within seconds)
    walked = float(np.linalg.norm(tgt[-1] - tgt[0]))
    flown = float(np.linalg.norm(veh[-1] - veh[0]))
    assert walked > 0.8 * WALK_MPS * duration_s * 0.8  # the path turns a little
    assert flown > 0.6 * walked
    dist = np.array([r["distance_m"] for r in recs])
    assert abs(float(np.median(dist[len(dist) // 2:])) - 8.0) < 2.0

    # people walk at their own speed in the autopilot's time, whatever the speed-up
    t_ap = np.array([r["t_s"] for r in recs])
    t_world = np.array([r["world_t_s"] for r in recs])
    assert np.polyfit(t_ap, t_world, 1)[0] == pytest.approx(1.0, abs=0.01)
    step = np.linalg.norm(np.diff(tgt, axis=0), axis=1).sum()
    assert step / (t_world[-1] - t_world[0]) == pytest.approx(WALK_MPS, rel=0.05)
    assert math.isfinite(row["latency_median_ms"])


def test_demo_rejects_bad_options_before_starting_anything(tmp_path):
    for bad in (["--speedup", "0"], ["--duration-s", "-1"], ["--personality", "inav"]):
        res = subprocess.run([sys.executable, str(SCRIPT), *bad, "--out", str(tmp_path / "x")],
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert res.returncode == 2, bad
        assert not (tmp_path / "x").exists()
