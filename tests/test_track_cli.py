"""`follow track` end to end on small generated sequences."""

from __future__ import annotations

import json

import cv2
import pytest

from follow.cli import main
from tracker.eval.synthetic import make_frames, write_otb_sequence, write_video

STILL = "still=eval_fakes:StillTracker"
SHIFT = "shift=eval_fakes:ShiftTracker"


@pytest.fixture()
def seq_root(tmp_path):
    root = tmp_path / "seqs"
    write_otb_sequence(root, "alpha", n_frames=10, seed=1)
    write_otb_sequence(root, "beta", n_frames=6, seed=2)
    return root


def test_help_explains_the_layouts_and_outputs(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["track", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for text in ("groundtruth_rect.txt", "data_seq/UAV123", "configSeqs.m", "--boxes", "1-based",
                 "results/TRACKER/SEQ.txt", "report.json", "--jobs"):
        assert text in out


def test_track_writes_table_report_plots_and_video(seq_root, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["track", str(seq_root), "--tracker", f"{STILL},{SHIFT}", "--param", "shift.dx=0.5",
                 "--out", str(out), "--jobs", "2", "--plots", "--video", "alpha", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "P@20 px / success AUC" in captured.out and "mean" in captured.out
    report = json.loads((out / "report.json").read_text())
    assert set(report["trackers"]) == {"still", "shift"}
    assert report["trackers"]["shift"]["spec"]["params"] == {"dx": 0.5}
    assert [p["status"] for p in report["pairs"]] == ["ok"] * 4
    assert (out / "summary.txt").read_text().strip() in captured.out
    for png in ("precision.png", "success.png", "sequences/alpha_success.png"):
        assert cv2.imread(str(out / "plots" / png)) is not None, png
    cap = cv2.VideoCapture(str(out / "videos" / "alpha.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 10
    cap.release()
    # Run again: nothing is rerun.
    assert main(["track", str(seq_root), "--tracker", f"{STILL},{SHIFT}", "--param", "shift.dx=0.5",
                 "--out", str(out), "--no-progress"]) == 0
    assert "4 pairs (4 reused" in capsys.readouterr().out


def test_track_reads_a_video_with_an_explicit_box_file(tmp_path, capsys):
    frames, gt = make_frames(7)
    video = write_video(tmp_path / "clip.mp4", frames)
    boxes = tmp_path / "clip_boxes.txt"
    boxes.write_text("\n".join(",".join(f"{v:g}" for v in r) for r in gt) + "\n")
    code = main(["track", str(video), "--boxes", str(boxes), "--zero-based", "--tracker", STILL,
                 "--out", str(tmp_path / "out"), "--jobs", "0", "--no-progress"])
    assert code == 0
    assert "clip" in capsys.readouterr().out


def test_a_failing_pair_is_reported_and_the_exit_status_is_one(seq_root, tmp_path, capsys):
    code = main(["track", str(seq_root), "--tracker", f"crash=eval_fakes:CrashingTracker,{STILL}",
                 "--out", str(tmp_path / "out"), "--jobs", "0", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1
    assert "FAILED crash on alpha: RuntimeError: tracker bug on update 3" in captured.err
    assert "still" in captured.out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{root}/nowhere", "--tracker", "mil", "--out", "{out}"], "no such file or folder"),
        (["{root}", "--tracker", "nope", "--out", "{out}"], "unknown tracker 'nope'"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--param", "mil"], "use LABEL.KEY=VALUE"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--param", "kaot.x=1"], "no tracker labelled 'kaot'"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--param", "mil.bogus=1"], "unknown parameter 'bogus'"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--video", "gamma"], "--video: unknown sequence gamma"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--sequences", "gamma"], "--sequences: unknown gamma"),
        (["{root}", "--tracker", "mil,mil", "--out", "{out}"], "a label appears twice"),
        (["{root}", "--tracker", "mil"], "--out DIR is required"),
        (["{root}", "--out", "{out}"], "--tracker is required"),
        (["--tracker", "mil", "--out", "{out}"], "no SEQ_DIR_OR_FILE"),
        (["{root}", "--tracker", "mil", "--out", "{out}", "--boxes", "b.txt"], "a box file can only be given for a video"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(seq_root, tmp_path, capsys, argv, message):
    argv = [a.format(root=seq_root, out=tmp_path / "out") for a in argv]
    assert main(["track", *argv]) == 2
    assert message in capsys.readouterr().err


def test_list_trackers_names_the_opencv_ones(capsys):
    assert main(["track", "--list-trackers"]) == 0
    out = capsys.readouterr().out
    assert "mil" in out and "csrt" in out
