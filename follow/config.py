"""Parameters of the follow application: one frozen dataclass per component, one TOML file.

Every field carries its documentation in ``dataclasses.field(metadata=...)``: unit, valid
range, where the default comes from, and a one-line description. The loader, the checks and
the printed default configuration (:func:`default_config_toml`) all read that metadata, so a
field cannot be added without saying what it is.

Angles are radians inside the code; the file spells them in degrees (keys ending ``_deg`` or
``_degs`` / ``_degs2``) and the loader converts them. A field ``hfov_rad`` is written
``hfov_deg`` in the file.

File layout (sections = components)::

    [camera]      GeometryParams     pixel → ray → NED, ground intersection, size range
    [estimator]   EstimatorParams    Kalman filter of the target's horizontal motion
    [control]     ControlParams      set distance/height, PID gains, feed-forward
    [limits]      LimitParams        hard limits on every output
    [state]       StateParams        follow state machine thresholds and timeouts
    [verify]      VerifyParams       colour check that the tracked box is still the person

Unknown sections or keys, wrong types, values out of range and inconsistent combinations are a
:class:`ConfigError` that names the section and key.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ConfigError",
    "GeometryParams",
    "EstimatorParams",
    "ControlParams",
    "LimitParams",
    "StateParams",
    "VerifyParams",
    "FollowConfig",
    "load_config",
    "loads_config",
    "config_from_dict",
    "default_config_toml",
]


class ConfigError(ValueError):
    """The configuration cannot be used; the message names the section and key."""


def _param(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    source: str = "our choice",
    choices: tuple[str, ...] | None = None,
    deg: bool = False,
) -> Any:
    """A documented dataclass field. ``deg=True``: the default is given in degrees (file
    unit) and stored in radians; ``lo``/``hi`` are in the file's unit too."""
    value = math.radians(default) if deg else default
    meta = {
        "doc": doc,
        "unit": unit,
        "lo": lo,
        "hi": hi,
        "source": source,
        "choices": choices,
        "deg": deg,
    }
    return field(default=value, metadata=meta)


def _file_key(name: str, deg: bool) -> str:
    if not deg:
        return name
    for internal, external in (("_rads2", "_degs2"), ("_rads", "_degs"), ("_rad", "_deg")):
        if name.endswith(internal):
            return name[: -len(internal)] + external
    raise AssertionError(f"degree field {name!r} must end in _rad, _rads or _rads2")


class _Validated:
    """Mixin: type and range checks of every field from its metadata, at construction."""

    _section = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            _check_field(self._section, f, getattr(self, f.name))
        self._check_consistency()

    def _check_consistency(self) -> None:  # pragma: no cover - overridden where needed
        pass

    def _fail(self, key: str, message: str) -> None:
        raise ConfigError(f"[{self._section}] {key}: {message}")


def _check_field(section: str, f: dataclasses.Field, value: Any) -> None:
    meta = f.metadata
    key = _file_key(f.name, meta["deg"])
    where = f"[{section}] {key}"
    default = f.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        if meta["choices"] and value not in meta["choices"]:
            allowed = ", ".join(repr(c) for c in meta["choices"])
            raise ConfigError(f"{where}: {value!r} is not one of {allowed}")
        return
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        shown = value
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        shown = math.degrees(value) if meta["deg"] else value
    lo, hi = meta["lo"], meta["hi"]
    # A tiny slack so that a value given in degrees survives the round trip through radians.
    eps = 1e-9 * max(1.0, abs(shown))
    if (lo is not None and shown < lo - eps) or (hi is not None and shown > hi + eps):
        unit = f" {meta['unit']}" if meta["unit"] else ""
        raise ConfigError(f"{where}: {shown:g}{unit} is outside the range [{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class GeometryParams(_Validated):
    """Camera model and target-position geometry (``follow.geometry``)."""

    _section = "camera"

    hfov_rad: float = _param(
        70.0, "horizontal field of view of the camera (used when no calibration file is given)",
        unit="deg", lo=5.0, hi=170.0, deg=True,
        source="typical small gimbal camera (60-90 deg); set it to your camera's value",
    )
    calibration_file: str = _param(
        "", "TOML or JSON file with fx, fy, cx, cy [px] and k1, k2, p1, p2, k3 (OpenCV model); "
        "empty: pinhole from hfov", unit="path",
    )
    mount: str = _param(
        "gimbal", "how the camera is mounted: 'gimbal' (angles from telemetry) or 'fixed'",
        choices=("gimbal", "fixed"),
    )
    gimbal_stabilised: bool = _param(
        True, "gimbal pitch/roll are relative to the horizon (a stabilised gimbal, gimbal "
        "protocol v2 pitch lock); false: relative to the airframe",
        source="MAVLink gimbal protocol v2 (GIMBAL_MANAGER_FLAGS_PITCH_LOCK)",
    )
    fixed_pitch_rad: float = _param(
        -20.0, "pitch of a fixed camera relative to the airframe (negative: looking down)",
        unit="deg", lo=-90.0, hi=30.0, deg=True,
    )
    fixed_yaw_rad: float = _param(
        0.0, "yaw of a fixed camera relative to the airframe (positive: right)",
        unit="deg", lo=-180.0, hi=180.0, deg=True,
    )
    person_height_m: float = _param(
        1.75, "assumed height of the followed person (range from the box height)",
        unit="m", lo=0.3, hi=2.5, source="adult stature, typical value",
    )
    person_height_std_frac: float = _param(
        0.12, "relative standard deviation of that assumption (stature, posture, box fit)",
        unit="1", lo=0.0, hi=1.0, source="stature s.d. ~4 % plus box fit; our estimate",
    )
    height_calibration_frames: int = _param(
        90, "learn the person's apparent height (what the size range assumes) from frames "
        "whose ground intersection is at least as precise as the size range: an exponential average over about this many "
        "such frames; 0: always use person_height_m", unit="frames", lo=0, hi=100000,
        source="a box is taller than an upright line of the person's height (body depth, feet, "
        "stride seen from above; stature varies 1.5-1.95 m): in the simulator the size range "
        "was 15-18 % short at 8 m and pulled the fused range 0.3-0.4 m short",
    )
    height_calibration_max_frac: float = _param(
        0.35, "the learned apparent height stays within this fraction of person_height_m",
        unit="1", lo=0.0, hi=1.0,
    )
    box_std_px: float = _param(
        2.0, "standard deviation of the tracker's box edges and centre",
        unit="px", lo=0.0, hi=100.0, source="our estimate for correlation-filter trackers",
    )
    height_agl_std_m: float = _param(
        0.5, "standard deviation of the height above ground (barometer, flat-ground assumption)",
        unit="m", lo=0.0, hi=20.0,
    )
    min_depression_rad: float = _param(
        4.0, "the ground intersection is used only when the feet ray points at least this far "
        "below the horizon", unit="deg", lo=0.5, hi=45.0, deg=True,
    )
    feet_offset_m: float = _param(
        0.3, "how far the person's centre lies beyond the ground point under the box's bottom "
        "edge: that edge is the near edge of the nearer foot, so the ground intersection is "
        "moved this far along the line of sight", unit="m", lo=0.0, hi=2.0,
        source="measured in the simulator: without it the fused fix fell 0.33-0.35 m short "
        "along the line of sight (median, 'walk' and 'zigzag', 450 and 1480 frames); a walking "
        "person's nearer foot is up to half a stride (about 0.35 m) ahead of their centre, a "
        "standing one's toes about 0.1 m",
    )
    min_box_height_px: float = _param(
        8.0, "the range from the box height is used only for boxes at least this tall",
        unit="px", lo=1.0, hi=1000.0,
    )
    max_range_m: float = _param(
        150.0, "estimates farther than this are discarded", unit="m", lo=1.0, hi=2000.0,
    )


@dataclass(frozen=True)
class EstimatorParams(_Validated):
    """Constant-velocity Kalman filter of the target (``follow.estimator``)."""

    _section = "estimator"

    accel_std_mps2: float = _param(
        2.0, "typical acceleration of the person when starting, stopping or turning "
        "(standard deviation per axis); with accel_time_s it sets the filter's process noise "
        "q = accel_std^2 * accel_time_s", unit="m/s^2", lo=0.01, hi=20.0,
        source="a walker or runner starting or stopping: 1.5-3 m/s^2 (simulator 2 m/s^2)",
    )
    accel_time_s: float = _param(
        0.5, "how long such an acceleration typically lasts: the velocity changes by about "
        "accel_std * accel_time_s in accel_time_s (continuous white-acceleration model, the "
        "same whatever the frame rate)", unit="s", lo=0.01, hi=10.0,
        source="tuned in the simulator (closed loop 'stop-and-go', 'run', 'occlusion'); a start "
        "from standing to a jog lasts 1-2.5 s",
    )
    init_vel_std_mps: float = _param(
        2.0, "standard deviation of the velocity at a (re)start of the filter",
        unit="m/s", lo=0.01, hi=50.0, source="a person's walking-to-running speed",
    )
    meas_floor_std_m: float = _param(
        0.3, "standard deviation added to every position measurement",
        unit="m", lo=0.0, hi=50.0,
    )
    meas_range_std_frac: float = _param(
        0.03, "further standard deviation per metre of range (attitude/timing errors)",
        unit="1", lo=0.0, hi=1.0,
    )
    confidence_floor: float = _param(
        0.2, "the measurement covariance is divided by max(confidence, this)^2",
        unit="1", lo=0.01, hi=1.0,
    )
    gate_chi2: float = _param(
        13.8, "Mahalanobis gate on the squared normalised innovation (2 degrees of freedom)",
        unit="1", lo=1.0, hi=1000.0, source="chi-square 2 dof, 99.9 %",
    )
    max_consecutive_rejects: int = _param(
        8, "after this many gated measurements in a row the filter restarts at the measurement",
        unit="frames", lo=1, hi=1000,
    )
    command_latency_s: float = _param(
        0.6, "time from the frame to the setpoint taking effect: the target estimate and the "
        "vehicle position (at its velocity) are both predicted this far ahead; the relative "
        "velocity times this is the distance loop's damping", unit="s", lo=0.0, hi=2.0,
        source="tuned in the simulator: PX4 velocity loop tau 0.56 s (MPC_XY_VEL_P_ACC 1.8) "
        "plus a frame; with distance_kp 2.5 it gives damping ratio (1 + kp*L)/(2*sqrt(kp*tau)) "
        "~ 1.0; measure on your vehicle",
    )
    max_predict_s: float = _param(
        10.0, "the estimate is invalid after this long without an accepted measurement",
        unit="s", lo=0.1, hi=120.0,
    )
    coast_rollback_s: float = _param(
        0.4, "when the target is lost, coasting starts from the estimate as it was this long "
        "before: the last frames before a loss are the least trustworthy (an occluder is "
        "already entering the box and drags position and velocity); 0: from the latest",
        unit="s", lo=0.0, hi=3.0,
        source="tuned in the simulator ('occlusion': the box slid onto a post for about 0.3 s "
        "before the tracker's confidence fell, turning the velocity 80 deg off)",
    )


@dataclass(frozen=True)
class ControlParams(_Validated):
    """Follow set points, PID gains and feed-forward (``follow.control``)."""

    _section = "control"

    follow_distance_m: float = _param(
        8.0, "horizontal distance to keep from the person", unit="m", lo=1.0, hi=100.0,
        source="PX4 FLW_TGT_DST default 8 m",
    )
    follow_height_m: float = _param(
        8.0, "height above ground to hold while following", unit="m", lo=1.0, hi=120.0,
        source="PX4 FLW_TGT_HT default 8 m",
    )
    yaw_kp: float = _param(1.5, "yaw-rate gain on the bearing error", unit="1/s", lo=0.0, hi=20.0)
    yaw_ki: float = _param(0.05, "integral gain of the yaw loop", unit="1/s^2", lo=0.0, hi=20.0)
    yaw_kd: float = _param(0.05, "derivative gain of the yaw loop (on the heading)", unit="1", lo=0.0, hi=5.0)
    distance_kp: float = _param(
        2.5, "speed toward the person per metre of distance error", unit="1/s", lo=0.0, hi=10.0,
        source="tuned in the simulator ('run' 30 s within +-2 m 67 % -> 97 %, 'stop-and-go' "
        "76 % -> 97 %, PX4 and ArduPilot): a person accelerating at a against the estimate's "
        "velocity lag T leaves about a*T/kp behind; 0.6 let starts fall > 2 m behind, 2.0 "
        "still 93 % with ArduPilot's 2.5 m/s^2. Damping ratio ~1.05 with command_latency_s "
        "0.6 and the 0.56 s velocity loop",
    )
    distance_ki: float = _param(0.02, "integral gain of the distance loop", unit="1/s^2", lo=0.0, hi=5.0)
    distance_kd: float = _param(0.0, "derivative gain of the distance loop", unit="1", lo=0.0, hi=5.0)
    height_kp: float = _param(0.8, "climb rate per metre of height error", unit="1/s", lo=0.0, hi=10.0)
    height_ki: float = _param(0.05, "integral gain of the height loop", unit="1/s^2", lo=0.0, hi=5.0)
    gimbal_kp: float = _param(
        3.0, "gimbal pitch rate per radian of vertical image error", unit="1/s", lo=0.0, hi=50.0,
    )
    gimbal_ki: float = _param(0.0, "integral gain of the gimbal loop", unit="1/s^2", lo=0.0, hi=50.0)
    feedforward_gain: float = _param(
        1.0, "fraction of the estimated target velocity fed forward", unit="1", lo=0.0, hi=1.5,
    )
    lateral_feedforward: bool = _param(
        True, "feed forward the full target velocity (the vehicle translates sideways with the "
        "person); false: only the component along the line of sight (turning does the rest)",
    )
    behind_gain: float = _param(
        0.0, "sideways speed per metre toward the point follow_distance_m behind a moving "
        "person (against their velocity), across the line of sight; 0 (off): the vehicle keeps "
        "the distance from wherever it is", unit="1/s", lo=0.0, hi=5.0,
        source="measured in the simulator (kaot, ArduPilot, full length, +-2 m): 0.3 took run "
        "92.6 -> 98.7 % and zigzag 94.4 -> 100 % (a person turning toward a vehicle beside "
        "them closes in at their speed; from behind they still move away) but stop-and-go "
        "98.3 -> 92.2 % (dead behind, a person who starts or stops changes the distance at "
        "their full speed; 35-50 deg off, at 0.6-0.8 of it); PX4 run 97.6 -> 99.0, zigzag "
        "96.7 -> 100, stop-and-go 99.6 -> 97.0 %. Off until that trade is settled",
    )
    behind_max_mps: float = _param(
        2.0, "the sideways speed toward the point behind the person is at most this",
        unit="m/s", lo=0.0, hi=10.0,
    )
    behind_deadband_rad: float = _param(
        0.0, "the sideways term acts only while the vehicle is more than this round from the "
        "point behind the person (seen from the person), scaled by the part beyond it",
        unit="deg", lo=0.0, hi=180.0, deg=True,
        source="measured with behind_gain 0.3 (ArduPilot, +-2 m): 45 deg kept stop-and-go at "
        "98.3 % but run fell to 89.0 %, zigzag 98.9 %; 25 deg: run 93.0, stop-and-go 97.0 %",
    )
    behind_min_speed_mps: float = _param(
        0.7, "a person slower than this has no 'behind' (their direction is noise); the "
        "sideways term fades in up to twice this speed", unit="m/s", lo=0.05, hi=10.0,
    )
    coast_decay_s: float = _param(
        3.0, "time constant with which horizontal speed decays while coasting: the vehicle "
        "goes on along the predicted track, slowing down, rather than stopping hard (at the "
        "2 s coast timeout it still has half its speed; HOLD then brakes within "
        "max_horizontal_accel_mps2)", unit="s", lo=0.05, hi=30.0,
        source="mavlink-reference 9.2 (decay forward velocity); 1 s stopped within the coast "
        "and the person walked 3 m out of the set distance before being seen again",
    )
    coast_full_speed_std_m: float = _param(
        4.0, "while coasting, the vehicle keeps the full follow speed along the prediction as "
        "long as the predicted position's standard deviation stays below this; from the moment "
        "it exceeds it, the speed decays with coast_decay_s", unit="m", lo=0.0, hi=100.0,
        source="measured in the simulator ('occlusion', first 40 s): a person walking on "
        "behind a wall is still predicted within about 1 m after 9 s while the filter's std "
        "reaches 4 m after about 1.7 s of coasting; 0 decays from the start of the coast",
    )
    coast_steady_mps: float = _param(
        0.5, "the target counts as moving steadily when every estimated velocity over "
        "coast_steady_window_s before the loss (before the coast's roll-back) is within this "
        "of their mean: only then does coasting keep the full speed (coast_full_speed_std_m); "
        "otherwise the speed decays from the start of the coast", unit="m/s", lo=0.0, hi=10.0,
        source="our choice: a walker's estimate varies by < 0.2 m/s; a runner slowing or "
        "turning before a loss ('long' at 85 s) by > 2 m/s",
    )
    coast_steady_window_s: float = _param(
        1.0, "how much of the estimated motion before a loss the steadiness test looks at",
        unit="s", lo=0.1, hi=10.0,
    )
    coast_recent_window_s: float = _param(
        0.4, "a target that was not steady over coast_steady_window_s but was over this last "
        "part of it, at no more than coast_recent_max_mps (a walker who turned a corner just "
        "before going behind it), is coasted as a steady one: for "
        "state.coast_steady_timeout_s, at full speed while the prediction is precise; 0: off",
        unit="s", lo=0.0, hi=10.0,
        source="measured ('occlusion', full length, kaot). Session 10, at the unsteady coast's "
        "decaying speed: +-2 m 90.8 -> 95.2 % (PX4), 88.9 -> 93.6 % (ArduPilot). Session 12 "
        "(people round corners), at full speed as now: 93.7 -> 97.3 %, 93.9 -> 95.8 %; 'long' "
        "seeds 1-3 against the decaying speed: PX4 97.1 / 100 / 65.7 % in image (was 97.6 / "
        "97.7 / 65.7), ArduPilot 97.8 / 100 / 75.8 % (was 99.4 / 100 / 75.6) - no better, no "
        "worse over the seeds",
    )
    coast_recent_max_mps: float = _param(
        2.0, "the pace up to which coast_recent_window_s applies (a walker: 5 s of coast at "
        "2 m/s is 10 m of prediction; a runner who turns may stop or turn again)",
        unit="m/s", lo=0.0, hi=20.0,
        source="our choice: walking 1-1.6 m/s; the runner of 'long' at 91 s ran 4.2 m/s, "
        "slowed to 1.4 m/s behind an occluder and was predicted 10.5 m away after 2 s",
    )
    coast_max_decel_mps2: float = _param(
        1.5, "a target whose estimated speed fell faster than this over coast_recent_window_s "
        "before the loss (the least-squares slope of the speeds) is slowing down, about to "
        "stop: it counts as neither steady nor recently steady (the short coast, its speed "
        "decaying at once), however little its velocities spread; 0: off",
        unit="m/s^2", lo=0.0, hi=50.0,
        source="measured ('long', seed 3, ArduPilot, 261 s): a person slowing from 2.8 to "
        "0.3 m/s as they stopped behind an occluder (-2.3 m/s^2 over those 0.4 s) passed the "
        "0.4 s steadiness test, was coasted 5 s at full speed on a prediction running on at "
        "1.8 m/s and lost for 81 s. Over the coasts of 'long' seeds 1-3 and 'occlusion' "
        "(640x480), people slowing hard read -1.7 to -2.3 m/s^2, the other coasts judged "
        "steady -1.2 to +2.5; a steady walker's estimate at 320x240 -1.2",
    )
    coast_stop_decel_mps2: float = _param(
        1.5, "a target that did not move steadily before a loss (the coast's steadiness test) "
        "and whose estimated speed fell faster than this over the last coast_stop_window_s "
        "before it (up to the loss: the frames the coast's roll-back leaves out included) is "
        "predicted to stop: while coasting and holding, the estimate slows to a stop at the "
        "rate it was slowing instead of running on at its last speed; 0: off",
        unit="m/s^2", lo=0.0, hi=50.0,
        source="measured (session 17, the closed-loop table with kaot, 1.5 against off): "
        "only 'long' moved, +-2 m serial PX4 98.4 -> 98.9 %, ArduPilot 96.2 -> 97.9 %, "
        "pipelined PX4 96.7 -> 99.3 %, ArduPilot 94.7 -> 98.5 %; without the steadiness "
        "condition it acted in pipelined 'occlusion'/ArduPilot on a walker whose box the "
        "occluder's edge had dragged (96.6 -> 89.7 %, session 16)",
    )
    coast_stop_window_s: float = _param(
        0.8, "the span of estimated velocities before a loss that coast_stop_decel_mps2 "
        "judges (the least-squares slope of their speeds)", unit="s", lo=0.1, hi=10.0,
        source="our choice: twice estimator.coast_rollback_s, so that a person still "
        "slowing in the last frames before the loss counts",
    )
    brake_decel_mps2: float = _param(
        2.0, "deceleration the vehicle is assumed to manage: its speed toward the person is "
        "limited so that it can brake to a stop before brake_margin_m inside the set "
        "distance if the person stops (credited with stopping at the same rate), and its "
        "speed away from a person who came too close so that it stops at the set distance "
        "(square-root law beyond the linear zone, as ArduPilot's position controller)",
        unit="m/s^2", lo=0.1, hi=20.0,
        source="below the slower autopilot's horizontal acceleration (ArduPilot 2.5 m/s^2 in the "
        "simulator, PX4 MPC_ACC_HOR 3 m/s^2) and within max_horizontal_accel_mps2; without it "
        "ArduPilot overshot a runner stopping by 4.5 m ('stop-and-go') and backed off from a "
        "runner turning back so fast that it overshot again ('run' 94.0 -> 96.8 %)",
    )
    brake_reaction_s: float = _param(
        0.6, "time the braking limit allows before the vehicle starts to brake (its velocity "
        "loop and the estimate's lag): the closing speed beyond the person's also uses up "
        "closing speed x this of the room; 0: brake at once", unit="s", lo=0.0, hi=5.0,
        source="the simulated velocity loop's time constant (0.56 s, PX4 MPC_XY_VEL_P_ACC "
        "1.8). Measured, ArduPilot full length: 'zigzag' 90.8 -> 93.4 % within +-2 m, 'run' "
        "95.5 -> 96.7 %, 'stop-and-go' 96.3 -> 96.8 %; 0.4 s and 1.0 s: 'zigzag' 92.3 / 92.1 %",
    )
    brake_margin_m: float = _param(
        1.5, "how far inside the set distance the braking limit lets the vehicle come at most",
        unit="m", lo=0.0, hi=100.0, source="inside the +-2 m band the distance is held to, with "
        "0.5 m for the estimate's error; a runner at 5 m/s is still followed at full speed at "
        "the set distance (-2*0.6 + sqrt((2*0.6 + 5)^2 + 2*2*1.5) = 5.5 m/s). Measured with "
        "feet_offset_m 0.3, full length, +-2 m: ArduPilot 'zigzag' 91.9 -> 94.4 %, "
        "'stop-and-go' 97.0 -> 98.3 %; 3 m (before) let the turn back of a jogger bring the "
        "vehicle 3.9 m inside",
    )
    fence_brake_s: float = _param(
        2.0, "near the radius and height limits, the outward speed is at most the remaining "
        "margin divided by this", unit="s", lo=0.1, hi=30.0,
    )
    max_dt_s: float = _param(
        0.5, "a longer step than this resets the derivative and rate history of the PIDs",
        unit="s", lo=0.01, hi=10.0,
    )


@dataclass(frozen=True)
class LimitParams(_Validated):
    """Hard limits applied to every command, last (``follow.control.limit_command``)."""

    _section = "limits"

    max_horizontal_speed_mps: float = _param(
        8.0, "largest horizontal speed commanded", unit="m/s", lo=0.0, hi=20.0,
        source="above a running person (5 m/s) so that a gap can be closed while they run, "
        "with margin; well below PX4 MPC_XY_VEL_MAX 12 m/s. mavlink-reference 9.1 suggests "
        "3-5 m/s outdoors: lower it where no runner is followed",
    )
    max_horizontal_accel_mps2: float = _param(
        5.0, "largest change of the horizontal velocity command per second",
        unit="m/s^2", lo=0.1, hi=20.0,
        source="PX4 MPC_ACC_HOR_MAX default 5 m/s^2 (the vehicle cannot follow faster "
        "changes anyway); 3 cut the catch-up after a person's start",
    )
    max_climb_rate_mps: float = _param(
        1.0, "largest climb rate commanded", unit="m/s", lo=0.0, hi=10.0,
        source="mavlink-reference 9.1 (vertical <= 1 m/s)",
    )
    max_descent_rate_mps: float = _param(
        0.7, "largest descent rate commanded", unit="m/s", lo=0.0, hi=10.0,
        source="below ArduPilot WPNAV_SPEED_DN 1.5 m/s",
    )
    max_yaw_rate_rads: float = _param(
        45.0, "largest yaw rate commanded", unit="deg/s", lo=1.0, hi=360.0, deg=True,
        source="PX4 MPC_YAWRAUTO_MAX 45 deg/s",
    )
    max_yaw_accel_rads2: float = _param(
        120.0, "largest change of the yaw-rate command per second",
        unit="deg/s^2", lo=1.0, hi=3600.0, deg=True,
    )
    min_height_m: float = _param(
        3.0, "no descent commanded at or below this height above ground",
        unit="m", lo=0.5, hi=500.0, source="mavlink-reference 9.1 (floor 3-5 m AGL)",
    )
    max_height_m: float = _param(
        30.0, "no climb commanded at or above this height above ground",
        unit="m", lo=1.0, hi=500.0, source="well below the 120 m regulatory ceiling",
    )
    max_radius_m: float = _param(
        100.0, "no outward horizontal velocity at or beyond this distance from home",
        unit="m", lo=1.0, hi=10000.0,
        source="our choice, below ArduPilot FENCE_RADIUS default 300 m; 50 m stopped the "
        "vehicle at the fence in the simulator's 'run' loop (about 70 m across)",
    )
    gimbal_min_pitch_rad: float = _param(
        -90.0, "lowest gimbal pitch commanded", unit="deg", lo=-180.0, hi=0.0, deg=True,
    )
    gimbal_max_pitch_rad: float = _param(
        20.0, "highest gimbal pitch commanded", unit="deg", lo=-90.0, hi=90.0, deg=True,
    )
    gimbal_max_rate_rads: float = _param(
        60.0, "largest gimbal pitch rate commanded", unit="deg/s", lo=1.0, hi=720.0, deg=True,
    )

    def _check_consistency(self) -> None:
        if self.min_height_m >= self.max_height_m:
            self._fail("min_height_m", f"{self.min_height_m:g} m must be below max_height_m "
                       f"({self.max_height_m:g} m)")
        if self.gimbal_min_pitch_rad >= self.gimbal_max_pitch_rad:
            self._fail("gimbal_min_pitch_deg", "must be below gimbal_max_pitch_deg")


@dataclass(frozen=True)
class StateParams(_Validated):
    """Thresholds and timeouts of the follow state machine (``follow.state``)."""

    _section = "state"

    confidence_threshold: float = _param(
        0.5, "a tracker result at or above this confidence counts as tracked",
        unit="1", lo=0.0, hi=1.0, source="tracker confidence is calibrated to one threshold",
    )
    confirm_frames: int = _param(
        10, "healthy frames in a row before engaging", unit="frames", lo=1, hi=1000,
        source="DJI/Skydio confirm before moving (mavlink-reference 8.1)",
    )
    reacquire_frames: int = _param(
        3, "healthy frames in a row, near the prediction, to resume after a hold",
        unit="frames", lo=1, hi=1000,
    )
    frame_timeout_s: float = _param(
        0.5, "no processed frame for this long counts as losing the target (video stall)",
        unit="s", lo=0.05, hi=10.0, source="mavlink-reference 9.3: video pipeline stall = target loss",
    )
    reacquire_radius_m: float = _param(
        5.0, "a measurement this close to the predicted position counts as the same target even "
        "outside the Mahalanobis gate (re-acquisition after a long hold)", unit="m", lo=0.0, hi=100.0,
    )
    engage_stream_s: float = _param(
        0.0, "hover set points streamed by the application before it asks the link for the "
        "follow mode; 0: ask at once — the link's request_follow_mode applies PX4's stream-first "
        "rule itself (ARCHITECTURE.md); set about 1.2 for a link that does not", unit="s",
        lo=0.0, hi=10.0, source="PX4 needs > 1 s of >= 2 Hz stream (mavlink-reference 1.1)",
    )
    engage_timeout_s: float = _param(
        5.0, "give up engaging when the mode is not confirmed this long after the request "
        "(covers the link's pre-stream and the autopilot's answer)",
        unit="s", lo=0.5, hi=60.0,
    )
    coast_timeout_s: float = _param(
        2.0, "coasting on the prediction this long, then hold", unit="s", lo=0.0, hi=30.0,
        source="mavlink-reference 9.2 (coast <= 1-2 s)",
    )
    coast_steady_timeout_s: float = _param(
        5.0, "coast this long instead when the target moved steadily before the loss "
        "(control.coast_steady_mps over control.coast_steady_window_s): a person walking on "
        "behind a tree or a wall is where the prediction says for several seconds, and the "
        "vehicle keeps pace with them; after an unsteady target (turning, slowing, starting) "
        "coast_timeout_s applies", unit="s", lo=0.0, hi=30.0,
        source="mavlink-reference 8.1 (coast ~3-5 s; Skydio predictive re-acquisition ~5 s "
        "behind buildings/vegetation) for the steady case, 9.2 (<= 1-2 s) for the rest; "
        "measured ('occlusion', first 40 s, +-2 m): 2 s -> 5 s gave PX4 95.2 %, ArduPilot 92.7 %",
    )
    hold_timeout_s: float = _param(
        10.0, "holding (hovering) this long after the loss, then the lost action; a search "
        "sweep under way is finished first (the lost action then follows at its end)",
        unit="s", lo=0.0, hi=600.0, source="mavlink-reference 9.2 (5-10 s; Skydio ~5 s)",
    )
    search: bool = _param(
        True, "search while holding: the vehicle keeps its position and height and turns (yaw "
        "only) to sweep the camera round — search_sweep_deg toward the side the person was "
        "moving to when last seen, back across as far on the other side, on round the rest of a "
        "full turn and back — once, at search_yaw_rate_degs, centred on the prediction's bearing; "
        "a person seen near the prediction is re-acquired as in HOLD. The status log shows "
        "output 'search' and the reason; false: hover facing the prediction for the whole hold",
        source="mavlink-reference 9.2 step 2 (hover while re-detecting in a widened window; "
        "slow yaw toward the last-seen side); DJI ActiveTrack FINDING_TRACKED_TARGET",
    )
    search_delay_s: float = _param(
        8.0, "the sweep starts when the estimate runs out (estimator.max_predict_s without a "
        "measurement), at the latest this long into the hold: until then the camera stays on "
        "the prediction, where a person walking on behind an occluder reappears", unit="s",
        lo=0.0, hi=600.0,
        source="measured in the simulator ('occlusion', ArduPilot): a sweep 2 s into the hold "
        "turned the camera away from a person predicted within 1 m behind the wall and lost "
        "them (+-2 m 89.6 -> 51.4 %); the estimate runs out about 8 s into a hold after a 2 s coast",
    )
    search_delay_unsteady_s: float = _param(
        1.0, "the same, for a hold that follows a coast of a target that was not moving "
        "steadily (turning, slowing, starting: the coast of coast_timeout_s): the prediction "
        "says least where they are — a person who turned back while hidden is beside or "
        "behind the vehicle, not ahead — so the sweep starts this long into the hold", unit="s",
        lo=0.0, hi=600.0,
        source="measured in the simulator ('long', PX4, 265 s): a runner who turned back behind "
        "an occluder walked out of the side of the picture 0.7 s into the hold while the camera "
        "followed the prediction the other way; the sweep 8 s in found them 16 s after the hold "
        "began (in image 95.4 %)",
    )
    search_last_seen_unsteady: bool = _param(
        True, "after a coast of a target that was not moving steadily, centre the sweep on "
        "where the person was last seen instead of on the prediction: the coast has just "
        "turned the camera along the prediction without finding them, and a person who "
        "turned, stopped or went back while hidden is nearer the place they were last seen",
        source="measured in the simulator ('long', ArduPilot, 265 s): a walker who stopped "
        "and turned back behind an occluder; the sweep centred on a prediction running away "
        "at 2.8 m/s turned the camera 95 deg past them first",
    )
    search_sighting_s: float = _param(
        3.0, "a sighting during the sweep (a fix the estimator took: a re-acquisition begun, "
        "perhaps failed) stops the sweep for this long: the camera faces the prediction from "
        "it, then the sweep goes on where its time has come to (0: the sweep never stops)",
        unit="s", lo=0.0, hi=60.0,
        source="measured in the simulator ('long', ArduPilot): a person re-detected at the "
        "edge of the picture, coming out from behind an occluder, was carried out of it by the "
        "sweep turning on at 30 deg/s before three frames had confirmed them, and was not "
        "seen again",
    )
    search_distance_m: float = _param(
        12.0, "the sweep tilts the camera to a person this far away (at least "
        "control.follow_distance_m): a person lost seconds ago may have walked on, and a "
        "picture aimed at the set distance shows no one standing beyond it by much",
        unit="m", lo=0.0, hi=200.0,
        source="geometry: 8 m up with a 55 deg vertical field of view (70 deg across at 4:3), "
        "aimed at 12 m the picture holds a standing person from 5 m out to the horizon, aimed "
        "at 8 m only to about 25 m; measured in the simulator ('long', seed 3, ArduPilot): "
        "the sweep passed the person 35 m away above the top of the picture",
    )
    search_sweep_rad: float = _param(
        45.0, "how far the first swings of the sweep turn to either side of the predicted "
        "bearing (the picture covers another half field of view beyond)", unit="deg",
        lo=0.0, hi=180.0, deg=True,
    )
    search_yaw_rate_rads: float = _param(
        30.0, "yaw rate of the sweep: a whole sweep lasts (360 + 2 * search_sweep_deg) / rate, "
        "15 s by default (0: no search)", unit="deg/s", lo=0.0, hi=360.0, deg=True,
        source="below limits.max_yaw_rate_degs (45, PX4 MPC_YAWRAUTO_MAX): slow enough that a "
        "person crosses a 70 deg picture in > 2 s (60 frames at 30 fps)",
    )
    lost_action: str = _param(
        "hold", "after the hold timeout: 'hold' (keep hovering, re-acquisition possible), "
        "'loiter' (autopilot Hold/LOITER mode), 'rtl' or 'land'; the last three hand control "
        "back to the autopilot", choices=("hold", "loiter", "rtl", "land"),
    )
    stop_action: str = _param(
        "loiter", "mode requested when the user or ground station stops tracking while "
        "following: 'loiter' or 'none' (just stop commanding: the autopilot's offboard-loss "
        "failsafe acts)", choices=("loiter", "none"),
    )
    link_timeout_s: float = _param(
        1.0, "telemetry older than this means the link is lost: stop commanding",
        unit="s", lo=0.1, hi=30.0, source="mavlink-reference 9.3 (0.5-1 s)",
    )


@dataclass(frozen=True)
class VerifyParams(_Validated):
    """Appearance verification of the tracked person (``follow.verify``)."""

    _section = "verify"

    enabled: bool = _param(
        True, "check every tracked box against a colour model of the selected person: a "
        "recovery from coast or a re-acquisition needs the colours to match, and a box whose "
        "colours stay unlike the person's while following counts as 'tracker unsure'",
    )
    hue_bins: int = _param(12, "hue bins of the colour histogram (saturated pixels)",
                           unit="bins", lo=2, hi=64)
    saturation_bins: int = _param(3, "saturation bins of the colour histogram (saturated pixels)",
                                  unit="bins", lo=1, hi=16)
    value_bins: int = _param(6, "brightness bins for the pixels without a reliable hue",
                             unit="bins", lo=1, hi=32)
    min_saturation: float = _param(
        0.2, "pixels less saturated than this (or darker than min_value) have no reliable hue "
        "and go to the brightness bins", unit="1", lo=0.0, hi=1.0,
        source="Perez et al. 2002 colour-based probabilistic tracking (0.1 / 0.2)",
    )
    min_value: float = _param(0.15, "pixels darker than this go to the brightness bins",
                              unit="1", lo=0.0, hi=1.0)
    ring_frac: float = _param(
        0.6, "the surroundings are a ring this many box widths/heights wide around the box",
        unit="1", lo=0.1, hi=3.0,
    )
    ring_gap_frac: float = _param(
        0.1, "gap between the box and the ring (a box a little off the person keeps the "
        "person out of the surroundings)", unit="1", lo=0.0, hi=1.0,
    )
    learn_rate: float = _param(
        0.03, "weight of a new frame in the colour models (exponential average over about "
        "1/learn_rate confident frames; a plain average until then)", unit="1", lo=0.0, hi=1.0,
    )
    learn_min_confidence: float = _param(
        0.8, "the models learn only from frames at least this confident, while confirming or "
        "following", unit="1", lo=0.0, hi=1.0,
        source="the confidence at which the app's KAOT resumes learning (APP_TRACKER_PARAMS)",
    )
    learn_min_score: float = _param(
        0.6, "and only while the box still matches the model this well (an occluder sliding "
        "into the box is not learned)", unit="1", lo=-1.0, hi=2.0,
    )
    ready_frames: int = _param(
        5, "the check judges only after the models have learned from this many frames",
        unit="frames", lo=1, hi=1000,
    )
    min_contrast: float = _param(
        0.2, "the check judges only while the person's colours differ from the surroundings' "
        "by this much (mean person probability of the person minus that of the surroundings); "
        "a person dressed like the ground is left to the tracker", unit="1", lo=0.0, hi=1.0,
    )
    match_score: float = _param(
        0.5, "a box matches when its score (0: like the surroundings, 1: like the person) is at "
        "least this", unit="1", lo=-1.0, hi=2.0,
        source="measured in the simulator at 640x480 (target-leaves-view): the followed person "
        "0.96-1.00, the painted-over grass the tracker settled on -0.01..0.05, a passer-by in a "
        "blue shirt 0.51-0.76 (rejected by match_similarity)",
    )
    match_frames: int = _param(
        3, "tracked and matching frames in a row before a recovery from coast or a "
        "re-acquisition is accepted", unit="frames", lo=1, hi=1000,
    )
    mismatch_score: float = _param(
        0.25, "while following, a score below this is a mismatch", unit="1", lo=-1.0, hi=2.0,
        source="half way between grass (about 0) and a person half hidden by a tree crown "
        "(about 0.4 on generated frames)",
    )
    match_similarity: float = _param(
        0.8, "and when the mix of its person-like colours is at least this alike the "
        "person's (Bhattacharyya coefficient, 1: the same): a passer-by in a shirt of the "
        "person's trouser colour has the colours but not the mix", unit="1", lo=0.0, hi=1.0,
        source="measured in the simulator: the person after an occlusion 0.88-0.98, the "
        "blue-shirted passer-by 0.18-0.19",
    )
    match_similarity_size_slope: float = _param(
        1.0, "a box smaller than the one the models were learned at matches with a colour mix "
        "this many times (1/sqrt(n) - 1/sqrt(n0)) below match_similarity (n, n0: effective "
        "pixels of the kernel-weighted box and of the learned box; never below "
        "mismatch_similarity): the right person's colour mix falls as their box shrinks; 0: "
        "the same threshold at every size", unit="1", lo=0.0, hi=10.0,
        source="benchmarks/bench_similarity_size.py: the walk target from 8 to 40 m, box 50 "
        "-> 17 px high, boxes 1 px off; the 5 % quantile's drop below its 8 m value divided by "
        "(1/sqrt(n) - 1/sqrt(n0)) is 0.6-1.2",
    )
    mismatch_similarity: float = _param(
        0.5, "while following, a colour mix less alike than this is a mismatch too",
        unit="1", lo=0.0, hi=1.0,
    )
    mismatch_frames: int = _param(
        5, "mismatching frames in a row after which a followed box counts as 'tracker unsure'",
        unit="frames", lo=1, hi=1000,
    )
    redetect: bool = _param(
        True, "while coasting, holding or re-acquiring with the tracker on something unlike the "
        "person, or on the person for match_frames frames while the tracker is unsure of them "
        "(its model gone stale), or following a box in doubt, look for the person's colours "
        "in the frame and restart the tracker there (the state machine still needs that box "
        "near the prediction for several frames)",
    )
    doubt_frames: int = _param(
        8, "while following, a box that has not passed the match rule (match_score and "
        "match_similarity) for this many frames in a row is in doubt: the application looks "
        "for the person near the predicted position and restarts the tracker there if it finds "
        "them (0: never)", unit="frames", lo=0, hi=1000,
        source="measured in the simulator ('occlusion'): the tracker slid from the person onto "
        "a post the colour of their trousers (score 0.5-0.65, colour mix 0.66-0.68 for seconds, "
        "the person 0.9-1.0 / 0.95-0.99)",
    )
    doubt_reject_frames: int = _param(
        30, "while following, a box in doubt for this many frames in a row counts as 'tracker "
        "unsure' (coast; the estimate goes back to before the doubt began); 0: never",
        unit="frames", lo=0, hi=10000,
    )
    identity_check: bool = _param(
        True, "while following, look for a second person of the target's colours near the "
        "tracked one (a look-alike); while there is one, keep the estimate from a moment the "
        "two were apart and, when the tracked fix is farther from that estimate's prediction than "
        "the other's (identity_margin_m, identity_frames), restart the tracker on the other "
        "(colour cannot tell look-alikes apart; the motion before they met can)",
    )
    refit_window_s: float = _param(
        8.0, "after the tracker was restarted on a re-detected box (which may hold only the part "
        "of the person an occluder left visible), this long: while following, look for a "
        "larger box of the person's colours with the tracker box's top edge and middle "
        "(refit_scale_steps), and restart the tracker on it once the whole person shows; 0: never",
        unit="s", lo=0.0, hi=60.0,
        source="measured in the simulator ('occlusion', PX4): re-detected 40 % visible beside "
        "the wall, the tracker kept the 15x40 box of their upper part while the whole person "
        "was 24x64, and the fused range ran 1.5-5 m long",
    )
    refit_scale_steps: int = _param(
        3, "the refit tries boxes search_scale_ratio^k times the tracker's, k = 0 … this",
        unit="1", lo=1, hi=6,
    )
    identity_anchor_lag_s: float = _param(
        0.5, "the kept estimate is the one this long before the latest frame in which the "
        "two were apart (the frames just before they meet already pull the estimate)",
        unit="s", lo=0.0, hi=5.0,
    )
    identity_apart_m: float = _param(
        1.2, "while the second person's fix is farther than this from the tracked one's (and "
        "the tracked one is no farther from the kept estimate's prediction than the other), "
        "the kept estimate follows along, lagged by identity_anchor_lag_s; nearer, it is frozen "
        "(the tracker may be pulled to the other from then on)", unit="m", lo=0.2, hi=20.0,
    )
    identity_margin_m: float = _param(
        0.5, "the tracked box has gone to the look-alike when its fix is this much farther "
        "from the kept estimate's prediction than the other's ...", unit="m", lo=0.0, hi=20.0,
    )
    identity_match_m: float = _param(
        1.5, "... and only when the other's fix is this close to where the kept estimate "
        "predicts the person (both far from it: the prediction is what is wrong, not the tracker)",
        unit="m", lo=0.0, hi=100.0,
        source="measured in the simulator ('crossing', PX4, bacf): a restart at 4.3 m vs 2.4 m "
        "went to the wrong person; the right restarts of kaot and bacf there had the other at "
        "0.2-1.1 m",
    )
    identity_frames: int = _param(
        3, "... in this many checks in a row (one every search_interval_frames frames)",
        unit="1", lo=1, hi=1000,
    )
    identity_hold_s: float = _param(
        4.0, "the kept estimate is forgotten when no second person has been found for this "
        "long (two people overlapping in the image are one candidate)", unit="s", lo=0.1, hi=30.0,
    )
    identity_break_m: float = _param(
        2.0, "a break in the motion: the tracked box's fix this far from where the estimate of "
        "identity_anchor_lag_s before predicts the person; that estimate is then kept for "
        "identity_break_hold_s and the check looks for the person where it predicts them "
        "(a look-alike passing between the camera and the person takes the tracker without "
        "ever being seen apart from them); 0: off", unit="m", lo=0.0, hi=100.0,
        source="fix noise at 8 m: 0.3-0.8 m; measured in 'long' (ArduPilot, 153 s): a "
        "look-alike 4 m in front took the tracker, the fix left the motion by 2-3 m in 0.5 s",
    )
    identity_break_hold_s: float = _param(
        1.5, "how long after a break in the motion the estimate from before it is searched "
        "from (a constant-velocity prediction is good for about that long)",
        unit="s", lo=0.1, hi=10.0,
    )
    search_scale_steps: int = _param(
        4, "while coasting, holding or re-acquiring, re-detection also tries boxes "
        "search_scale_ratio^±k times the expected size, k = 1 … this (the person lost for "
        "seconds is nearer or farther than predicted); 0: the expected size only",
        unit="1", lo=0, hi=6,
    )
    search_scale_ratio: float = _param(
        1.2, "ratio between the box sizes re-detection tries (a box that does not fit the "
        "person has a lower colour mix: some size must be within about 10 % of the person's)",
        unit="1", lo=1.05, hi=4.0,
        source="measured in the simulator ('occlusion', PX4, after the wall): the right person "
        "found in a box 1.2x their size scored a colour mix of 0.76-0.79, below "
        "match_similarity, and the 1.5 ladder's next size (0.67x) 0.72-0.74; never accepted "
        "for 10 s. With 1.2 (0.48 ... 2.07x, 9 sizes) a box within 10 % is among them",
    )
    search_size_prior: float = _param(
        0.1, "among re-detected candidates, the merit (score inside minus score of the ring "
        "that touches the box) of a box k times the expected size is lowered by this times "
        "|ln k|: the kernel-weighted inside of a box a little smaller than the person is "
        "hardly different from the right box's, so near-ties go to the expected size",
        unit="1", lo=0.0, hi=10.0,
        source="generated frames (tests): the right box 1.008, the box 1/1.2 of it 1.010",
    )
    search_size_tolerance: float = _param(
        1.35, "a re-detected box is taken only if its height is within this factor of the "
        "height a person of the learned height has with their feet at its bottom edge (a box "
        "on the person's shirt alone, or on the person and the grass around them, is not)",
        unit="1", lo=1.0, hi=10.0,
    )
    search_peaks: int = _param(
        5, "re-detection scores this many separate most person-like places of the frame",
        unit="1", lo=1, hi=100,
    )
    search_interval_frames: int = _param(
        3, "re-detection runs on one frame in this many while it is called for (its cost, "
        "about 10 ms at 640x480, is then spread)", unit="frames", lo=1, hi=1000,
    )
    max_pixels: int = _param(
        20000, "box and ring are subsampled to about this many pixels, the whole frame of a "
        "re-detection to 4 times as many (a bound on the cost)", unit="px", lo=100, hi=10000000,
    )

    def _check_consistency(self) -> None:
        if self.mismatch_score > self.match_score:
            self._fail("mismatch_score", f"{self.mismatch_score:g} must not exceed match_score "
                       f"({self.match_score:g})")
        if self.doubt_reject_frames and self.doubt_frames > self.doubt_reject_frames:
            self._fail("doubt_frames", f"{self.doubt_frames} must not exceed doubt_reject_frames "
                       f"({self.doubt_reject_frames})")
        if self.mismatch_similarity > self.match_similarity:
            self._fail("mismatch_similarity", f"{self.mismatch_similarity:g} must not exceed "
                       f"match_similarity ({self.match_similarity:g})")


_SECTIONS: dict[str, type] = {
    "camera": GeometryParams,
    "estimator": EstimatorParams,
    "control": ControlParams,
    "limits": LimitParams,
    "state": StateParams,
    "verify": VerifyParams,
}


@dataclass(frozen=True)
class FollowConfig:
    """The whole configuration of the follow application, one component per section."""

    camera: GeometryParams = field(default_factory=GeometryParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    control: ControlParams = field(default_factory=ControlParams)
    limits: LimitParams = field(default_factory=LimitParams)
    state: StateParams = field(default_factory=StateParams)
    verify: VerifyParams = field(default_factory=VerifyParams)

    def __post_init__(self) -> None:
        c, lim = self.control, self.limits
        if not lim.min_height_m <= c.follow_height_m <= lim.max_height_m:
            raise ConfigError(
                f"[control] follow_height_m: {c.follow_height_m:g} m is outside "
                f"[limits] min_height_m..max_height_m ({lim.min_height_m:g}..{lim.max_height_m:g} m)"
            )


def _toml_module():
    try:
        import tomllib  # Python >= 3.11
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10 only
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError as exc:
            raise ConfigError(
                "reading a TOML configuration on Python 3.10 needs the 'tomli' package "
                "(pip install tomli), or use Python 3.11 or newer"
            ) from exc
    return tomllib


def _section_from_dict(cls: type, section: str, table: Any) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] must be a table, got {table!r}")
    by_key = {_file_key(f.name, f.metadata["deg"]): f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if not isinstance(key, str):
            raise ConfigError(f"[{section}] {key!r}: keys must be strings")
        f = by_key.get(key)
        if f is None:
            hint = ""
            stem = key.rsplit("_", 1)[0]
            close = [k for k in by_key if k.rsplit("_", 1)[0] == stem]
            if close:
                hint = f" (did you mean {close[0]!r}?)"
            raise ConfigError(f"[{section}] {key}: unknown key{hint}; known keys: "
                              + ", ".join(sorted(by_key)))
        if f.metadata["deg"] and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"[{section}] {key}: must be finite, got {value!r}")
            value = math.radians(value)
        elif isinstance(f.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def config_from_dict(data: Any) -> FollowConfig:
    """Build a :class:`FollowConfig` from a parsed TOML document (a dict of tables).

    Raises
    ------
    ConfigError
        Unknown section or key, wrong type, value out of range, inconsistent values.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"the configuration must be a table of sections, got {type(data).__name__}")
    parts: dict[str, Any] = {}
    for section, table in data.items():
        cls = _SECTIONS.get(section) if isinstance(section, str) else None
        if cls is None:
            raise ConfigError(f"[{section}]: unknown section; known sections: "
                              + ", ".join(_SECTIONS))
        parts[section] = _section_from_dict(cls, section, table)
    return FollowConfig(**parts)


def loads_config(text: str, source: str = "<string>") -> FollowConfig:
    """Parse a TOML configuration given as text (``source`` names it in error messages)."""
    tomllib = _toml_module()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path: str | pathlib.Path | None) -> FollowConfig:
    """Load a TOML configuration file; ``None`` gives the defaults.

    Keys that are absent keep their defaults, so a file needs only what it changes.
    """
    if path is None:
        return FollowConfig()
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read configuration file {p}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text ({exc.reason})") from exc
    return loads_config(text, source=str(p))


def _toml_value(value: Any, deg: bool) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if deg:
        value = round(math.degrees(value), 9)
    return repr(value)


def default_config_toml(config: FollowConfig | None = None) -> str:
    """The configuration as a commented TOML document (defaults when ``config`` is None).

    Loading the text back gives the same configuration.
    """
    config = config or FollowConfig()
    lines = ["# kaot-follow configuration. Angles in degrees; every key is optional.", ""]
    for section, cls in _SECTIONS.items():
        lines.append(f"# {cls.__doc__.strip().splitlines()[0]}")
        lines.append(f"[{section}]")
        part = getattr(config, section)
        for f in dataclasses.fields(cls):
            meta = f.metadata
            key = _file_key(f.name, meta["deg"])
            desc = meta["doc"]
            details = []
            if meta["unit"]:
                details.append(meta["unit"])
            if meta["lo"] is not None:
                details.append(f"{meta['lo']:g}..{meta['hi']:g}")
            if meta["choices"]:
                details.append("one of " + ", ".join(meta["choices"]))
            details.append(f"source: {meta['source']}")
            lines.append(f"# {desc} ({'; '.join(details)})")
            lines.append(f"{key} = {_toml_value(getattr(part, f.name), meta['deg'])}")
        lines.append("")
    return "\n".join(lines)
