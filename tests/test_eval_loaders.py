"""Sequence loaders: OTB, folders, UAV123 release, video + box file, and malformed input."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.eval.otb import (
    SequenceError,
    find_sequences,
    load_folder,
    load_otb,
    load_otb_targets,
    load_uav123,
    load_video,
    parse_uav_config,
    read_boxes,
)
from tracker.eval.synthetic import make_frames, write_otb_sequence, write_video


def _write_gt(path, lines):
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("sep", [",", "\t", " ", ", "])
def test_box_file_separators_are_all_read_and_shifted_to_zero_based(tmp_path, sep):
    f = _write_gt(tmp_path / "gt.txt", [sep.join(["11", "21", "30", "40"]), sep.join(["1.5", "2.5", "3", "4"])])
    np.testing.assert_allclose(read_boxes(f), [[10, 20, 30, 40], [0.5, 1.5, 3, 4]])
    np.testing.assert_allclose(read_boxes(f, one_based=False)[0], [11, 21, 30, 40])


def test_nan_and_all_zero_rows_mark_an_absent_target(tmp_path):
    f = _write_gt(tmp_path / "gt.txt", ["1,1,5,5", "NaN,NaN,NaN,NaN", "0,0,0,0", "nan,3,4,5", "2,2,5,5"])
    boxes = read_boxes(f)
    assert np.all(np.isnan(boxes[1:4]))
    np.testing.assert_allclose(boxes[[0, 4]], [[0, 0, 5, 5], [1, 1, 5, 5]])


@pytest.mark.parametrize(
    "lines, message",
    [
        (["1,2,3,4", "1,2,3"], r"gt.txt:2: expected 4 values"),
        (["1,2,3,4", "1,2,x,4"], r"gt.txt:2: not a number"),
        (["1,2,3,4", "", "1,2,3,4"], r"gt.txt:2: blank line inside"),
        (["1,2,-3,4"], r"gt.txt:1: box has a non-positive size"),
        (["1,2,inf,4"], r"gt.txt:1: infinite"),
        ([""], r"no boxes"),
    ],
)
def test_malformed_box_files_name_the_file_and_line(tmp_path, lines, message):
    f = _write_gt(tmp_path / "gt.txt", lines)
    with pytest.raises(SequenceError, match=message):
        read_boxes(f)


def test_trailing_blank_lines_are_allowed(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("1,2,3,4\n\n\n", encoding="utf-8")
    assert read_boxes(f).shape == (1, 4)


def test_otb_sequence_loads_lazily_with_zero_based_ground_truth(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "walk", n_frames=8, separator="\t")
    _, gt = make_frames(8)
    seq = load_otb(seq_dir)
    assert seq.name == "walk" and len(seq) == 8 and seq.image_size == (160, 120)
    np.testing.assert_allclose(seq.gt, gt)
    frames = seq.iter_frames()
    first = next(frames)
    assert first.shape == (120, 160, 3) and first.dtype == np.uint8
    assert sum(1 for _ in frames) == 7
    np.testing.assert_array_equal(seq.read_frame(0), first)


def test_frames_are_ordered_by_number_not_by_text(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "s", n_frames=11)
    for p in sorted((seq_dir / "img").iterdir()):
        p.rename(p.with_name(f"{int(p.stem)}.png"))  # 1.png ... 11.png, unpadded
    seq = load_otb(seq_dir)
    assert [p.stem for p in seq.frames] == [str(i) for i in range(1, 12)]


def test_frame_and_box_count_mismatch_names_sequence_and_line(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "short", n_frames=6)
    lines = (seq_dir / "groundtruth_rect.txt").read_text().splitlines()
    _write_gt(seq_dir / "groundtruth_rect.txt", lines[:4])
    with pytest.raises(SequenceError, match=r"short: 6 frames .* but 4 boxes .*line 5 onwards missing"):
        load_otb(seq_dir)
    _write_gt(seq_dir / "groundtruth_rect.txt", lines + lines[:1])
    with pytest.raises(SequenceError, match=r"7 boxes .*line 7 onwards has no frame"):
        load_otb(seq_dir)


def test_box_outside_the_image_names_the_line(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "out", n_frames=5)
    lines = (seq_dir / "groundtruth_rect.txt").read_text().splitlines()
    lines[3] = "500,20,10,10"  # the image is 160 wide
    _write_gt(seq_dir / "groundtruth_rect.txt", lines)
    with pytest.raises(SequenceError, match=r"out: .*groundtruth_rect.txt:4: box 500,20,10,10 lies entirely outside the 160×120 image"):
        load_otb(seq_dir)


def test_box_partly_outside_the_image_is_accepted(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "edge", n_frames=3)
    lines = (seq_dir / "groundtruth_rect.txt").read_text().splitlines()
    lines[1] = "150,-5,30,30"
    _write_gt(seq_dir / "groundtruth_rect.txt", lines)
    assert len(load_otb(seq_dir)) == 3


def test_unreadable_frame_is_found_when_read_and_named(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "broken", n_frames=5)
    (seq_dir / "img" / "0003.png").write_bytes(b"not an image")
    seq = load_otb(seq_dir)  # lazy: only frame 1 is decoded at load time
    frames = seq.iter_frames()
    next(frames), next(frames)
    with pytest.raises(SequenceError, match=r"broken: frame 3 \(.*0003.png\) cannot be read"):
        next(frames)
    (seq_dir / "img" / "0001.png").write_bytes(b"")
    with pytest.raises(SequenceError, match=r"broken: frame 1 .* cannot be read"):
        load_otb(seq_dir)


def test_a_frame_of_another_size_is_an_error(tmp_path):
    import cv2

    seq_dir = write_otb_sequence(tmp_path, "resized", n_frames=3)
    cv2.imwrite(str(seq_dir / "img" / "0002.png"), np.zeros((50, 60, 3), np.uint8))
    with pytest.raises(SequenceError, match=r"frame 2 .* is 60×50, the first frame is 160×120"):
        list(load_otb(seq_dir).iter_frames())


def test_missing_img_folder_or_ground_truth_is_explained(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SequenceError, match="no img/ folder"):
        load_otb(tmp_path / "empty")
    seq_dir = write_otb_sequence(tmp_path, "nogt", n_frames=2)
    (seq_dir / "groundtruth_rect.txt").unlink()
    with pytest.raises(SequenceError, match="box file not found"):
        load_otb(seq_dir)
    with pytest.raises(SequenceError, match="no groundtruth_rect.txt"):
        load_otb_targets(seq_dir)


def test_multi_target_sequence_gives_one_sequence_per_box_file(tmp_path):
    seq_dir = write_otb_sequence(tmp_path, "Jogging", n_frames=4)
    gt = seq_dir / "groundtruth_rect.txt"
    (seq_dir / "groundtruth_rect.1.txt").write_text(gt.read_text())
    (seq_dir / "groundtruth_rect.2.txt").write_text(gt.read_text())
    gt.unlink()
    assert [s.name for s in load_otb_targets(seq_dir)] == ["Jogging-1", "Jogging-2"]


def test_folder_of_sequences_and_dispatch(tmp_path):
    root = tmp_path / "seqs"
    for name in ("b", "a"):
        write_otb_sequence(root, name, n_frames=3)
    (root / "notes").mkdir()
    assert [s.name for s in load_folder(root)] == ["a", "b"]
    assert [s.name for s in find_sequences(root)] == ["a", "b"]
    assert [s.name for s in find_sequences(root / "a")] == ["a"]
    with pytest.raises(SequenceError, match="no sequences found"):
        find_sequences(root / "notes")
    with pytest.raises(SequenceError, match="no such file"):
        find_sequences(tmp_path / "nowhere")
    (tmp_path / "x.txt").write_text("1,2,3,4\n")
    with pytest.raises(SequenceError, match="not a video"):
        find_sequences(tmp_path / "x.txt")


# ---------------------------------------------------------------------------- UAV123

_CONFIG = r"""
% configSeqs.m of a UAV123-like release (MATLAB)
seqUAV123={struct('name','car1_1','path','D:\data\UAV123\data_seq\UAV123\car1\','startFrame',1,'endFrame',6,'nz',6,'ext','png','init_rect',[0,0,0,0]),...
struct('name','car1_2','path','D:\data\UAV123\data_seq\UAV123\car1\','startFrame',6,'endFrame',12,'nz',6,'ext','png','init_rect',[0,0,0,0])};
seqUAV20L={struct('name','car1','path','D:\data\UAV123\data_seq\UAV123\car1\','startFrame',1,'endFrame',12,'nz',6,'ext','png','init_rect',[0,0,0,0])};
"""


def _uav_release(tmp_path, with_config=True):
    import cv2

    root = tmp_path / "UAV123"
    frames, gt = make_frames(12)
    car = root / "data_seq" / "UAV123" / "car1"
    car.mkdir(parents=True)
    for i, img in enumerate(frames, start=1):
        cv2.imwrite(str(car / f"{i:06d}.png"), img)
    person = root / "data_seq" / "UAV123" / "person1"
    person.mkdir()
    for i, img in enumerate(frames[:4], start=1):
        cv2.imwrite(str(person / f"{i:06d}.png"), img)
    anno = root / "anno" / "UAV123"
    (anno / "att").mkdir(parents=True)
    one = gt + np.array([1, 1, 0, 0])
    rows = [",".join(f"{v:g}" for v in r) for r in one]
    _write_gt(anno / "car1_1.txt", rows[0:6])
    _write_gt(anno / "car1_2.txt", rows[5:12])
    _write_gt(anno / "person1.txt", rows[:4])
    (anno / "att" / "car1_1.txt").write_text("1,0,0\n")
    if with_config:
        (root / "configSeqs.m").write_text(_CONFIG, encoding="utf-8")
    return root, gt


def test_uav_config_is_parsed_per_cell_array():
    import pathlib
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = pathlib.Path(d) / "configSeqs.m"
        p.write_text(_CONFIG, encoding="utf-8")
        table = parse_uav_config(p)
    assert set(table) == {"seqUAV123", "seqUAV20L"}
    e = table["seqUAV123"]["car1_2"]
    assert (e.folder, e.start, e.end, e.digits, e.ext) == ("car1", 6, 12, 6, "png")


def test_uav123_release_uses_the_sub_sequence_frame_ranges(tmp_path):
    root, gt = _uav_release(tmp_path)
    seqs = {s.name: s for s in find_sequences(root)}
    assert sorted(seqs) == ["car1_1", "car1_2", "person1"]
    c2 = seqs["car1_2"]
    assert [p.name for p in c2.frames] == [f"{i:06d}.png" for i in range(6, 13)]
    np.testing.assert_allclose(c2.gt, gt[5:12])
    assert len(seqs["person1"]) == 4 and seqs["person1"].layout == "uav123"
    frame = next(c2.iter_frames())
    assert frame.shape == (120, 160, 3)


def test_uav123_sub_sequence_without_config_is_explained(tmp_path):
    root, _ = _uav_release(tmp_path, with_config=False)
    with pytest.raises(SequenceError, match=r"car1_1: a sub-sequence of .*car1; its frame range is in the release's configSeqs.m"):
        load_uav123(root)


def test_uav123_range_and_annotation_length_must_agree(tmp_path):
    root, _ = _uav_release(tmp_path)
    anno = root / "anno" / "UAV123" / "car1_2.txt"
    _write_gt(anno, anno.read_text().splitlines()[:5])
    with pytest.raises(SequenceError, match=r"car1_2: 7 frames in .*car1 frames 6..12 but 5 boxes"):
        load_uav123(root, subset="UAV123")


def test_uav123_missing_frame_files_are_named(tmp_path):
    root, _ = _uav_release(tmp_path)
    (root / "data_seq" / "UAV123" / "car1" / "000009.png").unlink()
    with pytest.raises(SequenceError, match=r"car1_2: 1 frame file\(s\) of 6..12 missing, first .*000009.png"):
        load_uav123(root)


# ---------------------------------------------------------------------------- video


def test_video_with_box_file_beside_it(tmp_path):
    frames, gt = make_frames(9)
    video = write_video(tmp_path / "clip.mp4", frames)
    _write_gt(tmp_path / "clip.txt", [",".join(f"{v:g}" for v in r + [1, 1, 0, 0]) for r in gt])
    (seq,) = find_sequences(video)
    assert seq.name == "clip" and seq.layout == "video" and len(seq) == 9
    np.testing.assert_allclose(seq.gt, gt)
    decoded = list(seq.iter_frames())
    assert len(decoded) == 9 and decoded[0].shape == (120, 160, 3)
    # mp4v is lossy; the frame is still the same picture.
    assert np.mean(np.abs(decoded[4].astype(float) - frames[4])) < 10


def test_video_with_explicit_zero_based_box_file_and_count_mismatch(tmp_path):
    frames, gt = make_frames(6)
    video = write_video(tmp_path / "clip.avi", frames)
    boxes = _write_gt(tmp_path / "boxes.csv", [",".join(f"{v:g}" for v in r) for r in gt])
    seq = load_video(video, boxes, one_based=False)
    np.testing.assert_allclose(seq.gt, gt)
    _write_gt(boxes, [",".join(f"{v:g}" for v in r) for r in gt[:5]])
    with pytest.raises(SequenceError, match=r"clip: 6 frames in .*clip.avi but 5 boxes"):
        load_video(video, boxes, one_based=False)
    with pytest.raises(SequenceError, match=r"no box file for the video .*clip.txt"):
        load_video(video)
    (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
    (tmp_path / "bad.txt").write_text("1,1,2,2\n")
    with pytest.raises(SequenceError, match="bad: OpenCV cannot open the video"):
        load_video(tmp_path / "bad.mp4")
