"""The project's skeleton: packages import, the CLI answers, the layering holds."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

import tracker
from follow.cli import main
from tracker.base import BadBoxError, BadFrameError, Box, check_frame, check_init_box

ROOT = pathlib.Path(__file__).resolve().parents[1]

# package → the project packages it may import (ARCHITECTURE.md, "The four packages").
ALLOWED = {
    "tracker": set(),
    "link": set(),
    "sim": {"link"},
    "follow": {"tracker", "link", "sim"},
}


def _imported_project_packages(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found.update(n.split(".")[0] for n in names if n.split(".")[0] in ALLOWED)
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_packages_import_only_what_the_architecture_allows(package):
    for path in (ROOT / package).rglob("*.py"):
        illegal = _imported_project_packages(path) - ALLOWED[package] - {package}
        assert not illegal, f"{path.relative_to(ROOT)} imports {sorted(illegal)}"


def test_cli_without_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "sim" in capsys.readouterr().out


def test_cli_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for command in ("sim", "run", "replay", "track"):
        assert command in out


def test_unknown_tracker_names_the_known_ones():
    with pytest.raises(tracker.UnknownTrackerError, match="unknown tracker 'nope'"):
        tracker.create("nope")


def test_box_centre_round_trip_and_iou():
    b = Box(10.0, 20.0, 40.0, 80.0)
    assert (b.cx, b.cy) == (29.5, 59.5)
    assert Box.from_center(b.cx, b.cy, b.w, b.h) == b
    assert b.iou(b) == pytest.approx(1.0)
    assert b.iou(Box(50.0, 20.0, 40.0, 80.0)) == 0.0
    assert Box(0, 0, 10, 10).iou(Box(5, 0, 10, 10)) == pytest.approx(50 / 150)


def test_check_frame_normalises_channels_and_rejects_bad_frames():
    assert check_frame(np.zeros((4, 5, 4), np.uint8)).shape == (4, 5, 3)
    assert check_frame(np.zeros((4, 5, 1), np.uint8)).shape == (4, 5)
    with pytest.raises(BadFrameError, match="uint8"):
        check_frame(np.zeros((4, 5, 3), np.float32))
    with pytest.raises(BadFrameError, match="shape"):
        check_frame(np.zeros((4, 5, 2), np.uint8))
    with pytest.raises(BadFrameError, match="empty"):
        check_frame(np.zeros((0, 5, 3), np.uint8))
    with pytest.raises(BadFrameError, match="size changed"):
        check_frame(np.zeros((4, 5, 3), np.uint8), expected_shape=(5, 5))


@pytest.mark.parametrize(
    "box, message",
    [
        ((1, 2, 0, 10), "too small"),
        ((1, 2, float("nan"), 10), "non-finite"),
        ((200, 2, 10, 10), "outside"),
        ((-50, -50, 10, 10), "outside"),
        ("abc", r"\(x, y, w, h\)"),
    ],
)
def test_check_init_box_rejects_unusable_boxes(box, message):
    with pytest.raises(BadBoxError, match=message):
        check_init_box(box, (100, 100, 3))


def test_check_init_box_accepts_a_box_partly_outside():
    assert check_init_box((-5, -5, 20, 20), (100, 100)) == Box(-5, -5, 20, 20)
