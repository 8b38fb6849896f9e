"""Pictures of an evaluation: OTB-style precision/success plots and annotated videos.

matplotlib is used with its Agg backend (no display needed) and imported only when a plot
is drawn. Videos are written with OpenCV's mp4v codec (.mp4); the opencv wheels have no
H.264 encoder (performance-notes.md, "OpenCV 5.1").
"""

from __future__ import annotations

import pathlib
from collections.abc import Mapping

import cv2
import numpy as np

from tracker.eval import metrics
from tracker.eval.otb import Sequence

__all__ = ["plot_precision", "plot_success", "plot_report", "write_annotated_video", "TRACK_COLORS_BGR"]

#: Box colours of the trackers in videos (BGR); ground truth is drawn in green.
TRACK_COLORS_BGR = [
    (0, 0, 255), (255, 128, 0), (0, 215, 255), (255, 0, 255), (255, 255, 0),
    (0, 128, 255), (180, 105, 255), (128, 128, 128), (255, 255, 255), (0, 0, 128),
]
_GT_BGR = (0, 220, 0)


def _figure():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.6), dpi=120)
    return plt, fig, ax


def _plot_curves(
    curves: Mapping[str, tuple[np.ndarray, float]],
    x: np.ndarray,
    out_path: pathlib.Path,
    title: str,
    xlabel: str,
    ylabel: str,
    legend_loc: str,
) -> pathlib.Path:
    plt, fig, ax = _figure()
    try:
        order = sorted(curves, key=lambda k: -np.nan_to_num(curves[k][1], nan=-1.0))
        styles = ["-", "--", ":", "-."]
        for i, label in enumerate(order):
            curve, score = curves[label]
            style = styles[i % 2 + 2 * ((i // 10) % 2)]
            # Broken lines on top, so that a tracker whose curve equals another's stays visible.
            ax.plot(x, curve, style, linewidth=2, zorder=3 if style != "-" else 2,
                    label=f"{label} [{score:.3f}]")
        ax.set_xlim(float(x[0]), float(x[-1]))
        ax.set_ylim(0.0, 1.0)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc=legend_loc, fontsize=9)
        fig.tight_layout()
        out_path = pathlib.Path(out_path)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_path)
    finally:
        plt.close(fig)
    return out_path


def plot_precision(
    curves: Mapping[str, tuple[np.ndarray, float]], out_path: pathlib.Path, title: str = "Precision plots of OPE"
) -> pathlib.Path:
    """Precision plot: ``{label: (curve over 0..50 px, precision@20)}`` → PNG."""
    return _plot_curves(
        curves, metrics.PRECISION_THRESHOLDS_PX, out_path, title,
        "Location error threshold (px)", "Precision", "best",
    )


def plot_success(
    curves: Mapping[str, tuple[np.ndarray, float]], out_path: pathlib.Path, title: str = "Success plots of OPE"
) -> pathlib.Path:
    """Success plot: ``{label: (curve over IoU 0..1, AUC)}`` → PNG."""
    return _plot_curves(
        curves, metrics.SUCCESS_THRESHOLDS, out_path, title,
        "Overlap threshold", "Success rate", "best",
    )


def plot_report(report: dict, out_dir: pathlib.Path, per_sequence: bool = True) -> list[pathlib.Path]:
    """The overall precision and success plots of a report (and one pair per sequence).

    Legends carry precision@20 px and success AUC, as in the OTB papers.
    """
    out_dir = pathlib.Path(out_dir)
    written = []
    prec = {k: (np.array(v["precision_curve"]), v["precision20"]) for k, v in report["trackers"].items() if v["precision_curve"]}
    succ = {k: (np.array(v["success_curve"]), v["auc"]) for k, v in report["trackers"].items() if v["success_curve"]}
    n = len(report["sequences"])
    if prec:
        written.append(plot_precision(prec, out_dir / "precision.png", f"Precision plots of OPE ({n} sequences)"))
        written.append(plot_success(succ, out_dir / "success.png", f"Success plots of OPE ({n} sequences)"))
    if per_sequence:
        for s in report["sequences"]:
            pairs = [p for p in report["pairs"] if p["sequence"] == s["name"] and p["status"] == "ok"]
            if not pairs:
                continue
            name = s["name"]
            written.append(plot_precision(
                {p["tracker"]: (np.array(p["precision_curve"]), p["precision20"]) for p in pairs},
                out_dir / "sequences" / f"{name}_precision.png", f"Precision of OPE — {name}",
            ))
            written.append(plot_success(
                {p["tracker"]: (np.array(p["success_curve"]), p["auc"]) for p in pairs},
                out_dir / "sequences" / f"{name}_success.png", f"Success of OPE — {name}",
            ))
    return written


def _rect(img: np.ndarray, box: np.ndarray, color, thickness: int) -> None:
    if not np.all(np.isfinite(box)):
        return
    x, y, w, h = box
    p0 = (int(round(x)), int(round(y)))
    p1 = (int(round(x + w - 1)), int(round(y + h - 1)))
    cv2.rectangle(img, p0, p1, color, thickness, cv2.LINE_AA)


def _legend(img: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]], scale: float) -> None:
    """Text lines in their colours on a darkened panel in the top-left corner."""
    font, thick = cv2.FONT_HERSHEY_SIMPLEX, 1 if scale < 0.6 else 2
    sizes = [cv2.getTextSize(t, font, scale, thick)[0] for t, _ in lines]
    step = int(max(h for _, h in sizes) * 1.8)
    width = max(w for w, _ in sizes) + 16
    height = step * len(lines) + step // 3
    panel = img[:height, :width]
    panel[:] = (panel * 0.35).astype(np.uint8)
    for k, (text, color) in enumerate(lines):
        cv2.putText(img, text, (8, step * (k + 1)), font, scale, color, thick, cv2.LINE_AA)


def write_annotated_video(
    seq: Sequence,
    tracks: Mapping[str, tuple[np.ndarray, np.ndarray]],
    out_path: pathlib.Path,
    fps: float = 10.0,
) -> pathlib.Path:
    """An mp4 of ``seq`` with the ground truth and each tracker's box drawn on it.

    Parameters
    ----------
    seq : Sequence
        Frames (read lazily) and ground truth (green).
    tracks : mapping label → (boxes (n, 4) 0-based, confidence (n,))
        One coloured box per tracker; the legend shows each label and its confidence in
        the current frame.
    out_path : path
        The .mp4 to write (mp4v codec).
    fps : float
        Frame rate written into the file.

    Raises
    ------
    OSError
        If OpenCV cannot open a writer for ``out_path``.
    """
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    width, height = seq.image_size or seq.read_frame(0).shape[1::-1]
    writer = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write {out_path} with the mp4v codec")
    scale = max(0.4, min(width, height) / 720.0 * 0.7)
    thick = 2 if width >= 640 else 1
    labels = list(tracks)
    try:
        for i, frame in enumerate(seq.iter_frames()):
            img = frame.copy()
            _rect(img, seq.gt[i], _GT_BGR, thick)
            for k, label in enumerate(labels):
                _rect(img, tracks[label][0][i], TRACK_COLORS_BGR[k % len(TRACK_COLORS_BGR)], thick)
            gt_text = "ground truth" if np.all(np.isfinite(seq.gt[i])) else "ground truth: target absent"
            legend = [(f"{seq.name}  frame {i + 1}/{len(seq)}", (255, 255, 255)), (gt_text, _GT_BGR)]
            legend += [
                (f"{label}  conf {tracks[label][1][i]:.2f}", TRACK_COLORS_BGR[k % len(TRACK_COLORS_BGR)])
                for k, label in enumerate(labels)
            ]
            _legend(img, legend, scale)
            writer.write(img)
    finally:
        writer.release()
    return out_path
