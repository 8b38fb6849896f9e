"""Tracking sequences on disk: the OTB layout, folders of them, UAV123, a video + box file.

Layouts read
------------
OTB (one sequence)
    ``NAME/img/*.jpg`` (or .png/.bmp, any zero-padded numbering) + ``NAME/groundtruth_rect.txt``:
    one ``x,y,w,h`` line per frame (comma, tab or space separated), **1-based** (the MATLAB
    toolkit's convention), a ``NaN`` row where the target is absent. Sequences with several
    targets (``groundtruth_rect.1.txt``, ``.2.txt``, ...) give ``NAME-1``, ``NAME-2``, ...
Folder of sequences
    A directory whose sub-directories are OTB sequences.
UAV123 release
    ``ROOT/data_seq/SET/FOLDER/000001.jpg ...`` + ``ROOT/anno/SET/NAME.txt`` for SET in
    UAV123, UAV123_10fps, UAV20L (UAV20L reads its frames from ``data_seq/UAV123``). A
    sub-sequence such as ``car1_2`` uses frames ``startFrame..endFrame`` of folder ``car1``
    as given by the release's ``configSeqs.m`` (looked for in ROOT and ROOT/anno); without
    that file only whole-folder sequences can be read.
Video file + box file
    ``clip.mp4`` (anything OpenCV reads) with one box line per frame in ``clip.txt`` beside
    it or in a file given explicitly; 1-based unless told otherwise.

This module is the one place that converts the files' 1-based boxes to the project's
0-based ``Box`` convention. Frames are decoded lazily, one at a time.
"""

from __future__ import annotations

import logging
import math
import pathlib
import re
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "Sequence",
    "SequenceError",
    "read_boxes",
    "load_otb",
    "load_otb_targets",
    "load_folder",
    "load_uav123",
    "load_video",
    "parse_uav_config",
    "find_sequences",
]

_log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg")
UAV_SETS = ("UAV123", "UAV123_10fps", "UAV20L")


class SequenceError(ValueError):
    """A sequence on disk cannot be read; the message names the sequence and line."""


@dataclass(frozen=True, eq=False)
class Sequence:
    """A tracking sequence: lazily read frames and 0-based ground truth.

    Attributes
    ----------
    name : str
        Unique name (used for result file names).
    frames : tuple of pathlib.Path
        One image file per frame; empty for a video sequence.
    gt : numpy.ndarray, shape (n, 4), float64
        ``x, y, w, h`` per frame, 0-based pixels; a NaN row where the target is absent.
    video : pathlib.Path or None
        The video file, for a video sequence.
    image_size : tuple (width, height)
        Size of the first frame, px (every frame must have it).
    gt_path : pathlib.Path or None
        The box file, for messages.
    layout : str
        ``"otb"``, ``"uav123"`` or ``"video"``.
    """

    name: str
    frames: tuple[pathlib.Path, ...]
    gt: np.ndarray
    video: pathlib.Path | None = None
    image_size: tuple[int, int] | None = None
    gt_path: pathlib.Path | None = None
    layout: str = "otb"

    def __len__(self) -> int:
        return len(self.gt)

    @property
    def source(self) -> pathlib.Path:
        """The video file or the folder holding the frames."""
        if self.video is not None:
            return self.video
        return self.frames[0].parent if self.frames else pathlib.Path(".")

    def read_frame(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based) as uint8 H×W×3 BGR.

        Raises
        ------
        SequenceError
            If the frame cannot be decoded or has another size than the first frame.
        """
        if not 0 <= index < len(self):
            raise IndexError(f"{self.name}: frame {index + 1} of {len(self)}")
        if self.video is None:
            return self._checked(cv2.imread(str(self.frames[index]), cv2.IMREAD_COLOR), index)
        cap = _open_video(self.video, self.name)
        try:
            if index:
                cap.set(cv2.CAP_PROP_POS_FRAMES, index)
            ok, img = cap.read()
            return self._checked(img if ok else None, index)
        finally:
            cap.release()

    def iter_frames(self) -> Iterator[np.ndarray]:
        """Yield every frame in order, decoding one at a time (uint8 H×W×3 BGR)."""
        if self.video is None:
            for i, path in enumerate(self.frames):
                yield self._checked(cv2.imread(str(path), cv2.IMREAD_COLOR), i)
            return
        cap = _open_video(self.video, self.name)
        try:
            for i in range(len(self)):
                ok, img = cap.read()
                yield self._checked(img if ok else None, i)
        finally:
            cap.release()

    def _checked(self, img: np.ndarray | None, index: int) -> np.ndarray:
        where = self.frames[index] if self.video is None else f"{self.video} frame {index + 1}"
        if img is None:
            raise SequenceError(f"{self.name}: frame {index + 1} ({where}) cannot be read as an image")
        if self.image_size is not None and (img.shape[1], img.shape[0]) != self.image_size:
            raise SequenceError(
                f"{self.name}: frame {index + 1} ({where}) is {img.shape[1]}×{img.shape[0]}, "
                f"the first frame is {self.image_size[0]}×{self.image_size[1]}"
            )
        return img


# ---------------------------------------------------------------------------- box files


def read_boxes(path: pathlib.Path, one_based: bool = True) -> np.ndarray:
    """Read a box file as (n, 4) float64 ``x, y, w, h``.

    Values are separated by commas, tabs or spaces; line ``i`` is frame ``i``. A row with
    a ``NaN`` (or all zeros, the VOT/GOT-10k way of saying "absent") marks an absent
    target and becomes a NaN row. With ``one_based`` the boxes are shifted to 0-based
    pixel coordinates. Blank lines are allowed only at the end.

    Raises
    ------
    SequenceError
        Naming the file and line of a row without 4 numbers, a blank line inside the
        file, or a box of non-positive size.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: box file not found")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceError(f"{path}: cannot read the box file: {exc}") from exc
    while lines and not lines[-1].strip():
        lines.pop()
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            raise SequenceError(
                f"{path}:{lineno}: blank line inside the box file (line i must be frame i)"
            )
        fields = [f for f in re.split(r"[,\s]+", text) if f]
        if len(fields) != 4:
            raise SequenceError(f"{path}:{lineno}: expected 4 values x,y,w,h, got {len(fields)}: {text!r}")
        try:
            values = [float(f) for f in fields]
        except ValueError as exc:
            raise SequenceError(f"{path}:{lineno}: not a number in {text!r}") from exc
        if any(math.isinf(v) for v in values):
            raise SequenceError(f"{path}:{lineno}: infinite value in {text!r}")
        if any(math.isnan(v) for v in values) or values == [0.0, 0.0, 0.0, 0.0]:
            values = [math.nan] * 4
        elif values[2] <= 0 or values[3] <= 0:
            raise SequenceError(f"{path}:{lineno}: box has a non-positive size: {text!r}")
        rows.append(values)
    if not rows:
        raise SequenceError(f"{path}: no boxes")
    boxes = np.array(rows, dtype=np.float64)
    if one_based:
        boxes[:, :2] -= 1.0
    return boxes


def _check_boxes_in_image(
    name: str, gt: np.ndarray, gt_path: pathlib.Path, size: tuple[int, int], one_based: bool
) -> None:
    """Every present box must overlap the image (boxes partly outside are normal)."""
    width, height = size
    x, y, w, h = gt.T
    with np.errstate(invalid="ignore"):
        outside = (x + w <= 0) | (y + h <= 0) | (x >= width) | (y >= height)
    bad = np.flatnonzero(outside & np.all(np.isfinite(gt), axis=1))
    if bad.size:
        i = int(bad[0])
        shown = gt[i] + (np.array([1.0, 1.0, 0.0, 0.0]) if one_based else 0.0)
        raise SequenceError(
            f"{name}: {gt_path}:{i + 1}: box {','.join(f'{v:g}' for v in shown)} lies entirely "
            f"outside the {width}×{height} image ({bad.size} such line(s))"
        )


def _image_size(name: str, path: pathlib.Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SequenceError(f"{name}: frame 1 ({path}) cannot be read as an image")
    return (img.shape[1], img.shape[0])


def _natural_key(path: pathlib.Path) -> tuple:
    parts = re.split(r"(\d+)", path.stem)
    return tuple(int(p) if p.isdigit() else p for p in parts), path.suffix


def _count_mismatch(name: str, n_frames: int, where: str, n_boxes: int, gt_path) -> SequenceError:
    if n_boxes < n_frames:
        detail = f"line {n_boxes + 1} onwards missing"
    else:
        detail = f"line {n_frames + 1} onwards has no frame"
    return SequenceError(
        f"{name}: {n_frames} frames in {where} but {n_boxes} boxes in {gt_path} ({detail})"
    )


# ---------------------------------------------------------------------------- OTB


def load_otb(
    seq_dir: str | pathlib.Path, gt_file: str = "groundtruth_rect.txt", name: str | None = None
) -> Sequence:
    """Load one sequence in the OTB layout (``img/`` + ``groundtruth_rect.txt``).

    Raises
    ------
    SequenceError
        Missing folder or file, malformed box file, frame/box count mismatch, an
        unreadable first frame, or a box entirely outside the image.
    """
    seq_dir = pathlib.Path(seq_dir)
    name = name or seq_dir.name
    img_dir = seq_dir / "img"
    if not img_dir.is_dir():
        raise SequenceError(f"{seq_dir}: no img/ folder (expected the OTB layout NAME/img/*.jpg)")
    frames = tuple(
        sorted((p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    )
    if not frames:
        raise SequenceError(f"{seq_dir}: img/ holds no images ({', '.join(IMAGE_SUFFIXES)})")
    gt_path = seq_dir / gt_file
    gt = read_boxes(gt_path)
    if len(gt) != len(frames):
        raise _count_mismatch(name, len(frames), f"{img_dir}", len(gt), gt_path)
    size = _image_size(name, frames[0])
    _check_boxes_in_image(name, gt, gt_path, size, one_based=True)
    return Sequence(name, frames, gt, image_size=size, gt_path=gt_path, layout="otb")


def load_otb_targets(seq_dir: str | pathlib.Path) -> list[Sequence]:
    """An OTB sequence folder as one ``Sequence`` per target.

    ``groundtruth_rect.txt`` gives one; ``groundtruth_rect.1.txt``, ``.2.txt``, ...
    (OTB's Jogging, Skating2, Human4) give ``NAME-1``, ``NAME-2``, ...
    """
    seq_dir = pathlib.Path(seq_dir)
    if (seq_dir / "groundtruth_rect.txt").is_file():
        return [load_otb(seq_dir)]
    multi = sorted(seq_dir.glob("groundtruth_rect.*.txt"), key=_natural_key)
    if not multi:
        raise SequenceError(f"{seq_dir}: no groundtruth_rect.txt (expected the OTB layout)")
    out = []
    for gt_path in multi:
        k = gt_path.name[len("groundtruth_rect.") : -len(".txt")]
        out.append(load_otb(seq_dir, gt_path.name, name=f"{seq_dir.name}-{k}"))
    return out


def load_folder(root: str | pathlib.Path) -> list[Sequence]:
    """Every OTB sequence directly under ``root`` (sub-folders with an ``img/``), by name."""
    root = pathlib.Path(root)
    dirs = sorted((d for d in root.iterdir() if (d / "img").is_dir()), key=lambda d: d.name)
    if not dirs:
        raise SequenceError(f"{root}: no OTB sequences (sub-folders NAME/img/) found")
    out: list[Sequence] = []
    for d in dirs:
        out.extend(load_otb_targets(d))
    return out


# ---------------------------------------------------------------------------- UAV123


@dataclass(frozen=True)
class _UavEntry:
    name: str
    folder: str
    start: int
    end: int
    digits: int
    ext: str


_STRUCT = re.compile(r"struct\s*\((.*?)\)", re.S)
_FIELD = re.compile(r"'(\w+)'\s*,\s*('([^']*)'|\[[^\]]*\]|[-+\d.eE]+)")


def parse_uav_config(path: str | pathlib.Path) -> dict[str, dict[str, _UavEntry]]:
    """Parse the UAV123 release's ``configSeqs.m``.

    Returns ``{variable: {sequence name: entry}}``, e.g. ``{"seqUAV123": {"car1_2":
    entry(folder="car1", start=251, end=543, digits=6, ext="jpg")}}`` — each MATLAB
    cell array ``seqX = {struct('name', ..., 'path', ..., 'startFrame', ..., 'endFrame',
    ..., 'nz', ..., 'ext', ...), ...}`` becomes one inner dict; frames are 1-based, both
    ends included.
    """
    path = pathlib.Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    text = re.sub(r"%[^\n]*", "", text)  # MATLAB comments
    out: dict[str, dict[str, _UavEntry]] = {}
    for block in re.finditer(r"(\w+)\s*=\s*\{(.*?)\}\s*;", text, re.S):
        entries: dict[str, _UavEntry] = {}
        for struct in _STRUCT.finditer(block.group(2)):
            f = {m.group(1): (m.group(3) if m.group(3) is not None else m.group(2))
                 for m in _FIELD.finditer(struct.group(1))}
            try:
                folder = [p for p in re.split(r"[\\/]", f.get("path", f["name"])) if p][-1]
                entries[f["name"]] = _UavEntry(
                    f["name"], folder, int(f["startFrame"]), int(f["endFrame"]),
                    int(f.get("nz", 6)), f.get("ext", "jpg"),
                )
            except (KeyError, ValueError, IndexError) as exc:
                raise SequenceError(
                    f"{path}: cannot read the entry {struct.group(0)[:80]!r}: {exc}"
                ) from exc
        if entries:
            out[block.group(1)] = entries
    if not out:
        raise SequenceError(f"{path}: no struct('name', ..., 'startFrame', ...) entries found")
    return out


def _find_uav_config(root: pathlib.Path) -> pathlib.Path | None:
    for where in (root, root / "anno"):
        for p in sorted(where.glob("configSeqs*.m")):
            return p
    return None


def load_uav123(
    root: str | pathlib.Path, subset: str | None = None, config: str | pathlib.Path | None = None
) -> list[Sequence]:
    """The sequences of a UAV123-release folder (``data_seq/`` + ``anno/``).

    Parameters
    ----------
    root : path
        The release's top folder.
    subset : str, optional
        One of the sets under ``anno/`` (UAV123, UAV123_10fps, UAV20L); default every
        set present (names then get a ``SET-`` prefix when there are several).
    config : path, optional
        ``configSeqs.m`` with the sub-sequence frame ranges; default: found in ROOT or
        ROOT/anno.
    """
    root = pathlib.Path(root)
    anno_root, data_root = root / "anno", root / "data_seq"
    if not anno_root.is_dir() or not data_root.is_dir():
        raise SequenceError(f"{root}: not a UAV123 release (expected data_seq/ and anno/ folders)")
    sets = [subset] if subset else sorted(d.name for d in anno_root.iterdir() if d.is_dir())
    if not sets:
        raise SequenceError(f"{anno_root}: no annotation sets (e.g. anno/UAV123/)")
    config_path = pathlib.Path(config) if config else _find_uav_config(root)
    table = parse_uav_config(config_path) if config_path else {}
    out: list[Sequence] = []
    for set_name in sets:
        set_anno = anno_root / set_name
        if not set_anno.is_dir():
            raise SequenceError(f"{root}: no annotation set {set_name!r} under anno/")
        set_data = data_root / set_name
        if not set_data.is_dir() and set_name == "UAV20L":
            set_data = data_root / "UAV123"  # UAV20L is the full-length UAV123 folders
        if not set_data.is_dir():
            raise SequenceError(f"{root}: no frame folder data_seq/{set_name}/ for anno/{set_name}/")
        entries = _entries_for_set(table, set_name)
        prefix = f"{set_name}-" if len(sets) > 1 else ""
        anno_files = sorted((p for p in set_anno.glob("*.txt") if p.is_file()), key=_natural_key)
        if not anno_files:
            raise SequenceError(f"{set_anno}: no NAME.txt annotation files")
        for gt_path in anno_files:
            out.append(_load_uav_sequence(gt_path, set_data, entries, prefix + gt_path.stem, config_path))
    return out


def _entries_for_set(table: dict[str, dict[str, _UavEntry]], set_name: str) -> dict[str, _UavEntry]:
    """The config block for ``set_name`` (``seqUAV123`` for UAV123, ...), else all blocks merged."""
    want = "seq" + set_name.lower()
    for var, entries in table.items():
        if var.lower() == want:
            return entries
    merged: dict[str, _UavEntry] = {}
    for entries in table.values():
        merged.update(entries)
    return merged


def _load_uav_sequence(
    gt_path: pathlib.Path,
    set_data: pathlib.Path,
    entries: dict[str, _UavEntry],
    name: str,
    config_path: pathlib.Path | None,
) -> Sequence:
    stem = gt_path.stem
    entry = entries.get(stem)
    if entry is not None:
        folder = set_data / entry.folder
        if not folder.is_dir():
            raise SequenceError(f"{name}: frame folder {folder} (from {config_path}) not found")
        frames = tuple(
            folder / f"{i:0{entry.digits}d}.{entry.ext}" for i in range(entry.start, entry.end + 1)
        )
        missing = [p for p in frames if not p.is_file()]
        if missing:
            raise SequenceError(
                f"{name}: {len(missing)} frame file(s) of {entry.start}..{entry.end} missing, "
                f"first {missing[0]}"
            )
        where = f"{folder} frames {entry.start}..{entry.end}"
    else:
        folder = set_data / stem
        if not folder.is_dir():
            base = re.match(r"(.+)_\d+$", stem)
            if base and (set_data / base.group(1)).is_dir():
                raise SequenceError(
                    f"{name}: a sub-sequence of {set_data / base.group(1)}; its frame range is in "
                    "the release's configSeqs.m, which was not found (put it in the release "
                    "folder or pass it explicitly)"
                )
            raise SequenceError(f"{name}: no frame folder {folder} for {gt_path}")
        frames = tuple(
            sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
        )
        where = str(folder)
    gt = read_boxes(gt_path)
    if len(gt) != len(frames):
        raise _count_mismatch(name, len(frames), where, len(gt), gt_path)
    size = _image_size(name, frames[0])
    _check_boxes_in_image(name, gt, gt_path, size, one_based=True)
    return Sequence(name, frames, gt, image_size=size, gt_path=gt_path, layout="uav123")


# ---------------------------------------------------------------------------- video


def _open_video(path: pathlib.Path, name: str) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        cap.release()
        raise SequenceError(f"{name}: OpenCV cannot open the video {path}")
    return cap


def load_video(
    path: str | pathlib.Path,
    boxes: str | pathlib.Path | None = None,
    one_based: bool = True,
    name: str | None = None,
) -> Sequence:
    """A video file with one box line per frame.

    Parameters
    ----------
    path : path
        The video (any container/codec OpenCV's FFmpeg backend reads).
    boxes : path, optional
        The box file; default ``VIDEO.txt`` beside the video (``clip.mp4`` → ``clip.txt``).
    one_based : bool
        Whether the box file is 1-based (OTB convention, default) or 0-based.
    """
    path = pathlib.Path(path)
    name = name or path.stem
    if not path.is_file():
        raise SequenceError(f"{name}: video file {path} not found")
    gt_path = pathlib.Path(boxes) if boxes else path.with_suffix(".txt")
    if not gt_path.is_file():
        raise SequenceError(
            f"{name}: no box file for the video {path} (looked for {gt_path}; give one with --boxes)"
        )
    gt = read_boxes(gt_path, one_based=one_based)
    cap = _open_video(path, name)
    try:
        n_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, first = cap.read()
    finally:
        cap.release()
    if not ok or first is None:
        raise SequenceError(f"{name}: frame 1 of {path} cannot be decoded")
    # The container's frame count can be missing (0) for some streams; then the count is
    # checked while reading (a short video raises naming the first missing frame).
    if n_frames > 0 and n_frames != len(gt):
        raise _count_mismatch(name, n_frames, str(path), len(gt), gt_path)
    size = (first.shape[1], first.shape[0])
    _check_boxes_in_image(name, gt, gt_path, size, one_based=one_based)
    return Sequence(name, (), gt, video=path, image_size=size, gt_path=gt_path, layout="video")


# ---------------------------------------------------------------------------- dispatch


def find_sequences(
    path: str | pathlib.Path, boxes: str | pathlib.Path | None = None, one_based: bool = True
) -> list[Sequence]:
    """Every sequence at ``path``, whichever layout it is in (see the module docstring).

    Raises
    ------
    SequenceError
        If ``path`` is in none of the layouts, or a sequence in it is malformed.
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise SequenceError(f"{path}: no such file or folder")
    if boxes is not None and not path.is_file():
        raise SequenceError(f"{path}: a box file can only be given for a video file")
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return [load_video(path, boxes, one_based=one_based)]
        raise SequenceError(
            f"{path}: not a video ({', '.join(VIDEO_SUFFIXES)}) — give a video file, an OTB "
            "sequence folder, a folder of them, or a UAV123 release folder"
        )
    if (path / "img").is_dir():
        return load_otb_targets(path)
    if (path / "data_seq").is_dir() and (path / "anno").is_dir():
        return load_uav123(path)
    if any((d / "img").is_dir() for d in path.iterdir() if d.is_dir()):
        return load_folder(path)
    raise SequenceError(
        f"{path}: no sequences found (expected NAME/img/ + groundtruth_rect.txt, a folder of "
        "such sequences, or a UAV123 release with data_seq/ and anno/)"
    )
