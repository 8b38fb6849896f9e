"""The evaluation runner: OTB one-pass protocol, files, resuming, crashes, processes, report."""

from __future__ import annotations

import io
import itertools
import json

import eval_fakes  # tests/eval_fakes.py; spawned workers import it too (same sys.path)
import numpy as np
import pytest

from tracker.eval import metrics
from tracker.eval.otb import SequenceError, load_folder, load_otb
from tracker.eval.runner import (
    ProgressBar,
    TrackerSpec,
    build_report,
    format_table,
    load_pair_result,
    run_evaluation,
    track_sequence,
)
from tracker.eval.synthetic import write_otb_sequence


class FakeClock:
    """Advances 1 ms per reading."""

    def __init__(self):
        self.t = itertools.count()

    def __call__(self) -> float:
        return next(self.t) * 1e-3


@pytest.fixture()
def seqs(tmp_path):
    root = tmp_path / "seqs"
    write_otb_sequence(root, "alpha", n_frames=12, seed=1)
    write_otb_sequence(root, "beta", n_frames=8, seed=2, velocity_px=(-3, 2))
    return load_folder(root)


STILL = TrackerSpec.of("eval_fakes:StillTracker", label="still")


def test_one_pass_protocol_scores_frame_one_with_ground_truth_and_times_each_step(seqs):
    seq = seqs[0]
    run = track_sequence(eval_fakes.StillTracker(), seq, clock=FakeClock())
    np.testing.assert_array_equal(run.boxes, np.repeat(seq.gt[:1], len(seq), axis=0))
    assert run.confidence[0] == 1.0 and np.all(run.confidence[1:] == 0.75)
    # Fake clock: each init/update is bracketed by two readings 1 ms apart.
    np.testing.assert_allclose(run.update_s, 1e-3)
    assert run.valid.all()


def test_invalid_outputs_are_replaced_by_the_previous_box(seqs):
    seq = seqs[0]
    run = track_sequence(eval_fakes.ShiftTracker(dx=1.0, bad_every=3), seq)
    assert list(np.flatnonzero(~run.valid)) == [3, 6, 9]
    np.testing.assert_array_equal(run.boxes[3], run.boxes[2])
    # Frames 1, 2 move by 1 px, frame 3 repeats frame 2, frame 4 moves on from the tracker's box.
    np.testing.assert_allclose(run.boxes[:5, 0] - seq.gt[0, 0], [0, 1, 2, 2, 3])


def test_absent_target_on_frame_one_cannot_start_the_pass(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "hidden", n_frames=3)
    lines = (seq_dir / "groundtruth_rect.txt").read_text().splitlines()
    (seq_dir / "groundtruth_rect.txt").write_text("\n".join(["NaN,NaN,NaN,NaN"] + lines[1:]) + "\n")
    with pytest.raises(SequenceError, match="frame 1 has no ground-truth box"):
        track_sequence(eval_fakes.StillTracker(), load_otb(seq_dir))


def test_results_are_written_in_the_otb_text_format_one_based(seqs, tmp_path):
    out = tmp_path / "out"
    (o,) = run_evaluation([STILL], seqs[:1], out, jobs=0)
    assert o.status == "ok"
    txt = (out / "results" / "still" / "alpha.txt").read_text().splitlines()
    gt_first = (seqs[0].gt_path.read_text().splitlines()[0]).split(",")
    assert [float(v) for v in txt[0].split(",")] == [float(v) for v in gt_first]
    assert len(txt) == 12
    csv = (out / "results" / "still" / "alpha_frames.csv").read_text().splitlines()
    assert csv[0] == "frame,x,y,w,h,confidence,score,update_ms,valid,decode_ms" and len(csv) == 13
    record = json.loads((out / "results" / "still" / "alpha.json").read_text())
    assert record["status"] == "ok" and record["frames"] == 12 and record["invalid_frames"] == 0
    assert set(record["timing"]) >= {"track_s", "decode_s", "bookkeeping_s", "update_median_ms"}


def test_finished_pairs_are_reused_unless_forced_or_changed(seqs, tmp_path):
    out = tmp_path / "out"
    first = run_evaluation([STILL], seqs, out, jobs=0)
    assert [o.status for o in first] == ["ok", "ok"]
    again = run_evaluation([STILL], seqs, out, jobs=0)
    assert [o.status for o in again] == ["reused", "reused"]
    np.testing.assert_allclose(again[0].record["boxes"], first[0].record["boxes"])
    forced = run_evaluation([STILL], seqs, out, jobs=0, force=True)
    assert [o.status for o in forced] == ["ok", "ok"]
    changed = TrackerSpec.of("eval_fakes:StillTracker", label="still", confidence=0.5)
    assert [o.status for o in run_evaluation([changed], seqs, out, jobs=0)] == ["ok", "ok"]
    # A half-written pair (json missing) is not finished.
    (out / "results" / "still" / "beta.json").unlink()
    assert load_pair_result(out, changed, seqs[1]) is None


def test_a_tracker_crash_is_an_error_of_that_pair_only(seqs, tmp_path):
    crash = TrackerSpec.of("eval_fakes:CrashingTracker", label="crash", after=5)
    out = tmp_path / "out"
    outcomes = run_evaluation([crash, STILL], seqs, out, jobs=0)
    assert [o.status for o in outcomes] == ["error", "error", "ok", "ok"]
    assert "RuntimeError: tracker bug on update 5" in outcomes[0].record["error"]
    # Errors are rerun next time (not "finished").
    assert [o.status for o in run_evaluation([crash], seqs, out, jobs=0)] == ["error", "error"]
    report = build_report(outcomes)
    assert report["trackers"]["crash"]["sequences"] == 0
    table = format_table(report)
    assert "error" in table and "still" in table


def test_parallel_workers_are_single_threaded_and_survive_a_dying_tracker(seqs, tmp_path):
    specs = [
        TrackerSpec.of("eval_fakes:ThreadEnvTracker", label="env"),
        TrackerSpec.of("eval_fakes:DyingTracker", label="dies"),
    ]
    stream = io.StringIO()
    bar = ProgressBar(0, 0, stream=stream)
    outcomes = run_evaluation(specs, seqs, tmp_path / "out", jobs=2, progress=bar)
    env = [o for o in outcomes if o.spec.label == "env"]
    dies = [o for o in outcomes if o.spec.label == "dies"]
    assert all(o.status == "ok" for o in env)
    for o in env:
        assert np.all(o.record["confidence"][1:] == 1.0)  # OPENBLAS_NUM_THREADS=1 in the worker
        assert np.all(o.record["score"][1:] == 1.0)  # cv2.getNumThreads() == 1
    assert all(o.status == "error" for o in dies)
    assert "worker process died (exit code 3)" in dies[0].record["error"]
    lines = stream.getvalue().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("[4/4] ")


def test_report_means_are_over_sequences_and_match_the_metrics(seqs, tmp_path):
    shift = TrackerSpec.of("eval_fakes:ShiftTracker", label="shift", dx=2.0)
    outcomes = run_evaluation([STILL, shift], seqs, tmp_path / "out", jobs=0, clock=FakeClock())
    report = build_report(outcomes, command="test")
    per_seq = []
    for seq in seqs:
        pred = np.repeat(seq.gt[:1], len(seq), axis=0)
        per_seq.append(metrics.summarize(pred, seq.gt))
    still = report["trackers"]["still"]
    assert still["precision20"] == pytest.approx(np.mean([s["precision20"] for s in per_seq]))
    assert still["auc"] == pytest.approx(np.mean([s["auc"] for s in per_seq]))
    assert still["complete"] and still["sequences"] == 2
    assert still["update_median_ms"] == pytest.approx(1.0)
    assert len(still["precision_curve"]) == 51 and len(still["success_curve"]) == 21
    table = format_table(report).splitlines()
    assert table[1].split() == ["sequence", "still", "shift"]
    assert table[-2].startswith("mean") and f"{still['precision20']:.3f} / {still['auc']:.3f}" in table[-2]
    assert table[-1].split()[-2:] == ["1.0", "1.0"]
    json.dumps(report)  # plain data


def test_duplicate_labels_are_refused(seqs, tmp_path):
    with pytest.raises(ValueError, match="duplicate tracker label 'still'"):
        run_evaluation([STILL, STILL], seqs, tmp_path, jobs=0)


def test_progress_bar_draws_one_line_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    clock = iter([0.0, 1.0, 2.0, 3.0, 4.0])
    bar = ProgressBar(100, 2, stream=stream, clock=lambda: next(clock))
    bar.update(50)
    text = stream.getvalue()
    assert text.startswith("\r[###############...............]  50.0%  50/100 frames")
    assert "eta 00:01" in text


def test_a_pair_does_not_depend_on_what_ran_before_in_the_same_process(seqs, tmp_path):
    # MIL samples from OpenCV's process-wide RNG; a long-lived worker must not carry its
    # state from one pair to the next.
    mil = TrackerSpec.of("mil")
    first = run_evaluation([mil], seqs[:1], tmp_path / "a", jobs=0)[0].record["boxes"]
    run_evaluation([mil], seqs[1:], tmp_path / "b", jobs=0)
    again = run_evaluation([mil], seqs[:1], tmp_path / "c", jobs=0)[0].record["boxes"]
    np.testing.assert_array_equal(first, again)
