"""A tracker in a child process (``tracker.process.ProcessTracker``) gives the numbers of the
same tracker in-process and its errors as themselves; and ``init`` starts every tracker
afresh, which the pipelined lock-step loop's tracking ahead relies on."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
from kaot_synth import moving_blob_sequence

import tracker
from tracker.base import BadBoxError, BadFrameError, Box
from tracker.kaot import UnknownParamError
from tracker.process import ProcessTracker, TrackerProcessError
from tracker.registry import UnknownTrackerError


def _usable_trackers() -> list:
    names = []
    for name in tracker.available():
        try:
            tracker.create(name)
        except Exception:  # noqa: BLE001 - a tracker this OpenCV build lacks
            continue
        if name == "mil":
            names.append(pytest.param(name, marks=pytest.mark.skip(
                reason="OpenCV's MIL seeds its sampler from the clock: two new MIL trackers "
                       "on the same frames already differ")))
        else:
            names.append(name)
    return names


def _boxes(results):
    return [(r.box.as_tuple(), r.confidence, r.score) for r in results]


@pytest.mark.parametrize("name", _usable_trackers())
def test_init_starts_every_tracker_afresh(name):
    frames, gt = moving_blob_sequence(16, size=(120, 160), box=(30.0, 40.0, 24.0, 32.0),
                                      velocity_px=(1.5, 1.0), seed=3)
    used = tracker.create(name)
    used.init(frames[0], Box(*gt[0]))
    for f in frames[1:6]:
        used.update(f)
    fresh = tracker.create(name)
    for t in (used, fresh):
        t.init(frames[6], Box(*gt[6]))
    assert _boxes([used.update(f) for f in frames[7:]]) == _boxes([fresh.update(f) for f in frames[7:]])


def test_a_tracker_in_a_child_process_gives_the_in_process_numbers():
    frames, gt = moving_blob_sequence(20, seed=5, velocity_px=(2.0, 1.0))
    local = tracker.create("kaot")
    with ProcessTracker("kaot") as remote:
        assert remote.pid not in (None, os.getpid())
        assert "KAOT" in remote.description
        out = {}
        for key, t in (("local", local), ("remote", remote)):
            t.init(frames[0], Box(*gt[0]))
            res = [t.update(f) for f in frames[1:10]]
            t.init(frames[10], Box(*gt[10]))  # a restart, as the app's re-detection does
            res += [t.update(f) for f in frames[11:]]
            out[key] = _boxes(res)
    assert out["remote"] == out["local"]
    assert remote._proc.exitcode == 0


def test_parameters_go_to_the_child_and_its_errors_come_back_as_themselves():
    frames, gt = moving_blob_sequence(3)
    with pytest.raises(UnknownTrackerError, match="nope"):
        ProcessTracker("nope")
    with pytest.raises(UnknownParamError, match="learnig_rate"):
        ProcessTracker("kaot", learnig_rate=0.01)
    with ProcessTracker("kaot", n_scales=3) as t:
        with pytest.raises(BadBoxError, match="outside"):
            t.init(frames[0], Box(-100.0, -100.0, 5.0, 5.0))
        with pytest.raises(BadFrameError):
            t.init(np.zeros((10, 10, 3), dtype=np.float32), Box(1.0, 1.0, 4.0, 4.0))
        t.init(frames[0], Box(*gt[0]))  # still serving after the errors
        assert np.isfinite(t.update(frames[1]).confidence)


def test_a_child_that_died_or_was_closed_is_reported_not_waited_for():
    frames, gt = moving_blob_sequence(3)
    t = ProcessTracker("kaot")
    t.init(frames[0], Box(*gt[0]))
    os.kill(t.pid, signal.SIGKILL)
    t._proc.join(10.0)
    with pytest.raises(TrackerProcessError, match=r"exit code -9"):
        t.update(frames[1])
    t.close()
    t.close()  # twice is fine
    with pytest.raises(TrackerProcessError, match="closed"):
        t.update(frames[1])
