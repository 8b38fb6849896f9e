"""Closed-loop metrics of an external-autopilot run, from the ground-truth log alone (pure).

The records are the JSON lines of ``truth.jsonl`` (:class:`~sim.external.camera.TruthRecord`
as dicts): the simulator's truth of the target and the autopilot's reported pose, per frame.
Only frames after the scenario clock started count.

The image metrics have the same names and definitions as ``follow sim``'s summary
(``follow.recording.scenario_metrics``), so the two can be compared side by side:

* ``in_image_pct``: frames with the target's body centre inside the image, among the frames
  where it is not occluded (occluded: in the image with less than ``occluded_below`` of its
  silhouette visible);
* ``occluded_pct``: frames in which it is occluded so;
* ``distance_ok_pct``: after ``settle_s``, frames whose true horizontal distance is within
  ±``distance_tolerance_m`` of ``follow_distance_m``; ``distance_err_median_m`` /
  ``distance_err_p95_m``: |distance − set distance| over the same frames;
* ``centre_err_median_pct``: median distance of the target's body centre from the image centre,
  % of the image width (frames with it in the image).

``follow sim`` counts *commanded* limit violations from its status log; this process never sees
the commands, so it counts **flown** ones from the reported pose instead, as
``flight_limit_violations`` (frames): horizontal speed above ``max_horizontal_speed_mps``,
climb/descent rate above its limit, height below ``min_height_m`` after the vehicle had first
climbed above it, height above ``max_height_m``, and distance from home beyond ``max_radius_m``
(limits default to ``follow.config.LimitParams``'s defaults, restated here because ``sim``
does not import ``follow``; a small margin absorbs telemetry noise).
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["FlightLimits", "MetricsError", "external_metrics", "read_truth"]


class MetricsError(ValueError):
    """A ground-truth log that cannot be scored (unreadable line, missing field)."""


@dataclass(frozen=True)
class FlightLimits:
    """Limits the flown trajectory is checked against (defaults: ``follow.config.LimitParams``).

    Attributes
    ----------
    max_horizontal_speed_mps : float
        5 m/s. ``max_climb_rate_mps`` 1 m/s, ``max_descent_rate_mps`` 0.7 m/s.
    min_height_m, max_height_m : float
        3 m and 30 m above home.
    max_radius_m : float
        50 m horizontally from home.
    margin : float
        Relative margin before a sample counts (0.1 = 10 %, covers telemetry noise and the
        autopilot's own overshoot of a saturated command).
    """

    max_horizontal_speed_mps: float = 5.0
    max_climb_rate_mps: float = 1.0
    max_descent_rate_mps: float = 0.7
    min_height_m: float = 3.0
    max_height_m: float = 30.0
    max_radius_m: float = 50.0
    margin: float = 0.1

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"FlightLimits.{k} must be a finite number ≥ 0, got {v!r}")


def read_truth(path: str | pathlib.Path) -> list[dict]:
    """The records of a ``truth.jsonl`` file (raises MetricsError naming the bad line)."""
    path = pathlib.Path(path)
    out = []
    try:
        with open(path, encoding="utf-8") as fh:
            for i, line in enumerate(fh, 1):
                if line.strip():
                    try:
                        out.append(json.loads(line))
                    except json.JSONDecodeError as exc:
                        raise MetricsError(f"{path}:{i}: not JSON: {exc}") from None
    except OSError as exc:
        raise MetricsError(f"cannot read {path}: {exc.strerror}") from None
    return out


def _pct(x: np.ndarray) -> float | None:
    return round(float(100.0 * np.mean(x)), 2) if x.size else None


def _get(rec: Mapping, key: str, i: int):
    try:
        return rec[key]
    except KeyError:
        raise MetricsError(f"truth record {i} has no field {key!r}") from None


def external_metrics(records: Iterable[Mapping], width_px: int, height_px: int,
                     follow_distance_m: float, limits: FlightLimits | None = None, *,
                     settle_s: float = 5.0, distance_tolerance_m: float = 2.0,
                     occluded_below: float = 0.3) -> dict:
    """Metrics of a run from its truth records (see the module notes for each field).

    Returns a dict with ``frames``, ``frames_skipped``, ``sim_time_s`` (autopilot seconds
    covered), the image metrics, ``flight_limit_violations`` (per kind and ``total``), and the
    extremes flown (``max_horizontal_speed_mps``, ``min_height_m``, ``max_height_m``,
    ``max_radius_m``). Metrics of an empty selection are None.
    """
    lim = limits if limits is not None else FlightLimits()
    recs: Sequence[Mapping] = [r for i, r in enumerate(records) if _get(r, "started", i)]
    n = len(recs)
    viol = {"speed": 0, "climb": 0, "descent": 0, "height_low": 0, "height_high": 0, "radius": 0}
    base = {"frames": n, "frames_skipped": 0, "sim_time_s": 0.0, "in_image_pct": None,
            "occluded_pct": None, "distance_ok_pct": None, "distance_err_median_m": None,
            "distance_err_p95_m": None, "centre_err_median_pct": None,
            "flight_limit_violations": {**viol, "total": 0}, "max_horizontal_speed_mps": None,
            "min_height_m": None, "max_height_m": None, "max_radius_m": None,
            "follow_distance_m": follow_distance_m, "limits": asdict(lim)}
    if n == 0:
        return base
    t = np.array([float(_get(r, "world_t_s", i)) for i, r in enumerate(recs)])
    in_img = np.array([bool(_get(r, "in_image", i)) for i, r in enumerate(recs)])
    vis = np.array([float(_get(r, "visible_fraction", i)) for i, r in enumerate(recs)])
    dist = np.array([float(_get(r, "distance_m", i)) for i, r in enumerate(recs)])
    veh = np.array([_get(r, "vehicle_ned_m", i) for i, r in enumerate(recs)], dtype=np.float64)
    vel = np.array([_get(r, "vehicle_vel_ned_mps", i) for i, r in enumerate(recs)], dtype=np.float64)
    height = np.array([float(_get(r, "height_m", i)) for i, r in enumerate(recs)])
    occluded = in_img & (vis < occluded_below)
    late = t >= settle_s
    d_err = np.abs(dist - follow_distance_m)
    cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    centres = np.array([r["centre_px"] for r in recs if r.get("in_image") and r.get("centre_px")],
                       dtype=np.float64).reshape(-1, 2)
    c_err = np.hypot(centres[:, 0] - cx, centres[:, 1] - cy)
    # distance from home: the anchor's home in the world (records carry it; without it the
    # first frame's position is taken as home)
    home_ne = np.asarray(recs[0].get("home_ne_m") or veh[0, :2], dtype=np.float64)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    radius = np.hypot(veh[:, 0] - home_ne[0], veh[:, 1] - home_ne[1])
    k = 1.0 + lim.margin
    viol["speed"] = int(np.sum(speed > lim.max_horizontal_speed_mps * k))
    viol["climb"] = int(np.sum(-vel[:, 2] > lim.max_climb_rate_mps * k))
    viol["descent"] = int(np.sum(vel[:, 2] > lim.max_descent_rate_mps * k))
    above = np.maximum.accumulate(height >= lim.min_height_m)
    viol["height_low"] = int(np.sum(above & (height < lim.min_height_m / k)))
    viol["height_high"] = int(np.sum(height > lim.max_height_m * k))
    viol["radius"] = int(np.sum(radius > lim.max_radius_m * k))
    frames = np.array([int(r.get("frame", i)) for i, r in enumerate(recs)])
    base.update({
        "frames_skipped": int(sum(int(r.get("frames_skipped", 0)) for r in recs[1:])),
        "sim_time_s": round(float(t[-1] - t[0]), 3),
        "frame_slots": int(frames[-1] - frames[0] + 1),
        "in_image_pct": _pct(in_img[~occluded]),
        "occluded_pct": _pct(occluded),
        "distance_ok_pct": _pct(d_err[late] <= distance_tolerance_m),
        "distance_err_median_m": round(float(np.median(d_err[late])), 3) if late.any() else None,
        "distance_err_p95_m": round(float(np.percentile(d_err[late], 95)), 3) if late.any() else None,
        "centre_err_median_pct": (round(float(100.0 * np.median(c_err) / width_px), 2)
                                  if c_err.size else None),
        "flight_limit_violations": {**viol, "total": int(sum(viol.values()))},
        "max_horizontal_speed_mps": round(float(speed.max()), 3),
        "min_height_m": round(float(height.min()), 3),
        "max_height_m": round(float(height.max()), 3),
        "max_radius_m": round(float(radius.max()), 3),
    })
    return base
