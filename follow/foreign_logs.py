"""Foreign inputs for a replay: a video file plus an autopilot log from another tool.

Supported logs:

* ``.tlog`` (MAVProxy, QGroundControl, Mission Planner, ours): every packet not sent by the
  logging program itself (link bits ≠ 3) is handed to the recorded vehicle.
* ArduPilot DataFlash ``.bin`` (read here record by record, FMT-driven; a cut-off log gives its
  complete prefix): ATT becomes ATTITUDE,
  XKF1/NKF1 (core 0) LOCAL_POSITION_NED; a 1 Hz ArduPilot HEARTBEAT (armed) is made up.
* PX4 ``.ulg`` needs the optional package ``pyulog``; without it a clear error names it.

Clock: the replay's clock is the log's time minus its first record's time (s). Video frame k is
at ``time_offset_s + k / fps`` on that clock: ``time_offset_s`` is the log time at the video's
first frame: the user gives it (``--time-offset``), or :func:`estimate_time_offset` finds it
from a motion cue (the image's global angular rate cross-correlated with the gyro's).

Where the log lacks something the application needs, the replay says so and falls back:
no gimbal attitude → the configured fixed mount (``[camera] mount = "fixed"``, its
``fixed_pitch_deg``); no attitude → a level vehicle facing north; no position → hovering at the
configured follow height over the origin.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import pathlib

import numpy as np

from follow.replay import RecordedRun, ReplayError, Tick, read_tlog_packets
from follow.replay_vehicle import RecordedPacket

__all__ = ["ForeignLogError", "estimate_time_offset", "gyro_rates", "image_rates", "load_foreign",
           "read_telemetry_log"]

log = logging.getLogger(__name__)


class ForeignLogError(ReplayError):
    """A foreign log that cannot be read (format, missing optional package)."""


def _encoder(src_component: int = 1):
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=src_component)
    mav.robust_parsing = True
    return common, mav


def _types_in(packets: list[tuple[float, bytes]]) -> set[int]:
    ids = set()
    for _, p in packets:
        if len(p) > 9 and p[0] == 0xFD:
            ids.add(p[7] | p[8] << 8 | p[9] << 16)
        elif len(p) > 5 and p[0] == 0xFE:
            ids.add(p[5])
    return ids


#: DataFlash format characters → (struct code, scale applied to the stored value).
_DF_TYPES = {
    "a": ("32h", None), "b": ("b", 1.0), "B": ("B", 1.0), "h": ("h", 1.0), "H": ("H", 1.0),
    "i": ("i", 1.0), "I": ("I", 1.0), "f": ("f", 1.0), "d": ("d", 1.0), "n": ("4s", None),
    "N": ("16s", None), "Z": ("64s", None), "c": ("h", 0.01), "C": ("H", 0.01), "e": ("i", 0.01),
    "E": ("I", 0.01), "L": ("i", 1e-7), "M": ("B", 1.0), "q": ("q", 1.0), "Q": ("Q", 1.0),
}
_DF_HEAD = b"\xa3\x95"


def _dataflash_messages(data: bytes, path: pathlib.Path):
    """(name, {column: value}) of each complete DataFlash record; FMT records define the rest.
    A cut-off or unknown record ends the reading with a warning (the complete prefix is kept)."""
    import struct

    formats: dict[int, tuple[str, int, struct.Struct, list[str], list, list[str]]] = {
        128: ("FMT", 89, struct.Struct("<BB4s16s64s"), ["Type", "Length", "Name", "Format", "Columns"],
              [1.0, 1.0, None, None, None], ["B", "B", "4s", "16s", "64s"]),
    }
    off = 0
    while off + 3 <= len(data):
        if data[off:off + 2] != _DF_HEAD:
            nxt = data.find(_DF_HEAD, off + 1)
            if nxt < 0:
                break
            log.warning("%s: skipped %d bytes of garbage at byte %d", path, nxt - off, off)
            off = nxt
            continue
        kind = data[off + 2]
        fmt = formats.get(kind)
        if fmt is None:
            log.warning("%s: record type %d at byte %d has no FMT; stopped there", path, kind, off)
            return
        name, length, st, cols, scales, codes = fmt
        if off + length > len(data):
            log.warning("%s: last record cut off at byte %d", path, off)
            return
        vals = st.unpack_from(data, off + 3)
        off += length
        if kind == 128:
            t_id, t_len, t_name, t_fmt, t_cols = vals
            codes, sc = [], []
            fmt_s = t_fmt.rstrip(b"\0").decode("ascii", "replace")
            try:
                for ch in fmt_s:
                    code, scale = _DF_TYPES[ch]
                    codes.append(code)
                    sc.append(scale)
                s2 = struct.Struct("<" + "".join(codes))
            except (KeyError, struct.error):
                log.warning("%s: FMT of type %d has an unknown format %r; its records are skipped",
                            path, t_id, fmt_s)
                continue
            if s2.size + 3 != t_len:
                log.warning("%s: FMT of type %d: format %r is %d bytes, length says %d; skipped",
                            path, t_id, fmt_s, s2.size + 3, t_len)
                continue
            columns = t_cols.rstrip(b"\0").decode("ascii", "replace").split(",")
            formats[t_id] = (t_name.rstrip(b"\0").decode("ascii", "replace"), t_len, s2, columns, sc, codes)
            continue
        flat: list = []
        i = 0
        for code, scale in zip(codes, scales, strict=True):
            if code == "32h":
                flat.append(vals[i:i + 32])
                i += 32
                continue
            v = vals[i]
            i += 1
            flat.append(v.rstrip(b"\0").decode("ascii", "replace") if isinstance(v, bytes)
                        else (v * scale if scale != 1.0 else v))
        yield name, dict(zip(cols, flat, strict=False))


def read_dataflash(path: pathlib.Path) -> list[tuple[float, bytes]]:
    """MAVLink packets (log seconds, bytes) made from an ArduPilot DataFlash log (read here,
    record by record: a cut-off log gives its complete prefix)."""
    try:
        data = pathlib.Path(path).read_bytes()
    except OSError as exc:
        raise ForeignLogError(f"cannot read {path}: {exc.strerror}") from None
    if not data.startswith(_DF_HEAD):
        raise ForeignLogError(f"{path}: not a DataFlash log (no 0xA3 0x95 record header at the start)")
    common, mav = _encoder()
    out: list[tuple[float, bytes]] = []
    next_hb = -math.inf
    prev_att = None
    t0 = None
    for kind, m in _dataflash_messages(data, path):
        if "TimeUS" not in m:
            continue
        t_abs = float(m["TimeUS"]) * 1e-6
        if t0 is None:
            t0 = t_abs
        t = t_abs
        if t >= next_hb:
            hb = common.MAVLink_heartbeat_message(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  common.MAV_MODE_FLAG_SAFETY_ARMED | common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  4, common.MAV_STATE_ACTIVE, 3)
            out.append((t, hb.pack(mav)))
            next_hb = t + 1.0
        boot = int(t * 1000) & 0xFFFFFFFF
        if kind == "ATT":
            r, p, y = (math.radians(float(m["Roll"])), math.radians(float(m["Pitch"])), math.radians(float(m["Yaw"])))
            rates = (0.0, 0.0, 0.0)
            if prev_att is not None and t > prev_att[0]:
                dt = t - prev_att[0]
                dy = (y - prev_att[3] + math.pi) % (2 * math.pi) - math.pi
                rates = ((r - prev_att[1]) / dt, (p - prev_att[2]) / dt, dy / dt)
            prev_att = (t, r, p, y)
            y = (y + math.pi) % (2 * math.pi) - math.pi
            out.append((t, common.MAVLink_attitude_message(boot, r, p, y, *rates).pack(mav)))
        elif kind in ("XKF1", "NKF1") and int(m.get("C", 0)) == 0:
            out.append((t, common.MAVLink_local_position_ned_message(
                boot, float(m["PN"]), float(m["PE"]), float(m["PD"]), float(m["VN"]), float(m["VE"]),
                float(m["VD"])).pack(mav)))
    if not out:
        raise ForeignLogError(f"{path}: no timed records in the DataFlash log")
    return out


def read_ulog(path: pathlib.Path) -> list[tuple[float, bytes]]:
    """MAVLink packets made from a PX4 ULog (needs ``pyulog``)."""
    try:
        from pyulog import ULog  # type: ignore[import-not-found]
    except ImportError:
        raise ForeignLogError("reading PX4 .ulg logs needs the optional package 'pyulog' "
                              "(pip install pyulog); or convert the log to a tlog") from None
    try:
        ulog = ULog(str(path), ["vehicle_attitude", "vehicle_local_position"])
    except Exception as exc:  # noqa: BLE001
        raise ForeignLogError(f"{path}: not a readable ULog ({exc})") from None
    from follow.geometry import wrap_angle
    from link.telemetry import quaternion_to_euler

    common, mav = _encoder()
    out: list[tuple[float, bytes]] = []
    for d in ulog.data_list:
        ts = d.data["timestamp"] * 1e-6
        if d.name == "vehicle_attitude":
            for i, t in enumerate(ts):
                q = tuple(float(d.data[f"q[{k}]"][i]) for k in range(4))
                r, p, y = quaternion_to_euler(q)
                out.append((float(t), common.MAVLink_attitude_message(int(t * 1000) & 0xFFFFFFFF, r, p,
                                                                      float(wrap_angle(y)), 0, 0, 0).pack(mav)))
        elif d.name == "vehicle_local_position":
            for i, t in enumerate(ts):
                vals = [float(d.data[k][i]) for k in ("x", "y", "z", "vx", "vy", "vz")]
                out.append((float(t), common.MAVLink_local_position_ned_message(
                    int(t * 1000) & 0xFFFFFFFF, *vals).pack(mav)))
    t_hb = sorted(t for t, _ in out)
    if t_hb:
        t = t_hb[0]
        while t <= t_hb[-1]:
            hb = common.MAVLink_heartbeat_message(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4,
                                                  common.MAV_MODE_FLAG_SAFETY_ARMED | common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  (6 << 16), common.MAV_STATE_ACTIVE, 3)
            out.append((t, hb.pack(mav)))
            t += 1.0
    out.sort(key=lambda x: x[0])
    return out


def read_telemetry_log(path, notes: list[str]) -> list[tuple[float, bytes]]:
    """Packets (log seconds, bytes) of a ``.tlog``, ``.bin`` or ``.ulg``."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise ForeignLogError(f"telemetry log {p} does not exist")
    suffix = p.suffix.lower()
    if suffix == ".tlog":
        received, _ = read_tlog_packets(p, notes)
        return received
    if suffix == ".bin":
        return read_dataflash(p)
    if suffix == ".ulg":
        return read_ulog(p)
    raise ForeignLogError(f"{p}: unknown telemetry log type {suffix!r} (expected .tlog, .bin or .ulg)")


def _synthetic(packets, notes, config, t_end_s):
    """Fill what the log lacks (see module notes); returns extra packets."""
    common, mav = _encoder()
    have = _types_in(packets)
    t0 = packets[0][0] if packets else 0.0
    extra: list[tuple[float, bytes]] = []
    if common.MAVLINK_MSG_ID_HEARTBEAT not in have:
        notes.append("the log has no HEARTBEAT: assuming an armed PX4 multicopter")
        t = t0
        while t <= t_end_s:
            extra.append((t, common.MAVLink_heartbeat_message(
                common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4,
                common.MAV_MODE_FLAG_SAFETY_ARMED | common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                6 << 16, common.MAV_STATE_ACTIVE, 3).pack(mav)))
            t += 1.0
    if common.MAVLINK_MSG_ID_ATTITUDE not in have and common.MAVLINK_MSG_ID_ATTITUDE_QUATERNION not in have:
        notes.append("the log has no attitude: assuming a level vehicle facing north")
        t = t0
        while t <= t_end_s:
            extra.append((t, common.MAVLink_attitude_message(int((t - t0) * 1000), 0, 0, 0, 0, 0, 0).pack(mav)))
            t += 0.02
    if common.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in have:
        hgt = config.control.follow_height_m
        notes.append(f"the log has no local position: assuming a hover at {hgt:g} m over the origin")
        t = t0
        while t <= t_end_s:
            extra.append((t, common.MAVLink_local_position_ned_message(
                int((t - t0) * 1000), 0, 0, -hgt, 0, 0, 0).pack(mav)))
            t += 0.05
    return extra


def load_foreign(video, telemetry, *, time_offset_s: float | None = 0.0, fps: float | None = None,
                 config_text: str = "", tracker: str = "kaot") -> RecordedRun:
    """A :class:`~follow.replay.RecordedRun` from a video file and an autopilot log.

    Raises
    ------
    ForeignLogError, ReplayError
        Missing files, unreadable logs, no frame rate.
    """
    import cv2

    from follow.replay import merge_config

    notes: list[str] = []
    vpath = pathlib.Path(video)
    if not vpath.is_file():
        raise ReplayError(f"video {vpath} does not exist")
    cap = cv2.VideoCapture(str(vpath))
    if not cap.isOpened():
        raise ReplayError(f"OpenCV cannot open the video {vpath}")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    vfps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    cap.release()
    fps = float(fps) if fps else vfps
    if not (math.isfinite(fps) and fps > 0):
        raise ReplayError(f"the video {vpath} does not say its frame rate: give --fps")
    if n <= 0:
        raise ReplayError(f"the video {vpath} has no frames")
    raw = read_telemetry_log(telemetry, notes)
    if not raw:
        raise ForeignLogError(f"{telemetry}: no usable messages")
    base = min(t for t, _ in raw)
    packets = [(t - base, p) for t, p in raw]
    log_end = max(t for t, _ in packets)
    config = merge_config("", config_text, source="--config")
    if time_offset_s is None:
        time_offset_s, quality = estimate_time_offset(vpath, packets, config.camera.hfov_rad, fps)
        notes.append(f"time offset estimated from the motion cue: {time_offset_s:.3f} s "
                     f"(image/gyro rate correlation {quality:.2f}"
                     + (", weak: check it, or give --time-offset)" if quality < 0.5 else ")"))
    video_end = time_offset_s + (n - 1) / fps
    packets += _synthetic(packets, notes, config, max(log_end, video_end))
    from pymavlink.dialects.v20 import common

    have = _types_in(packets)
    if (common.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS not in have
            and 158 not in have and config.camera.mount == "gimbal"):
        notes.append("the log has no gimbal attitude: using a fixed camera at "
                     f"{math.degrees(config.camera.fixed_pitch_rad):g} deg pitch ([camera] fixed_pitch_deg)")
        config = dataclasses.replace(config, camera=dataclasses.replace(config.camera, mount="fixed"))
        from follow.config import default_config_toml

        config_text = default_config_toml(config)
    if video_end > log_end + 1.0:
        notes.append(f"the video ({n} frames to {video_end:.1f} s) runs past the log's end "
                     f"({log_end:.1f} s): telemetry goes stale there")
    if time_offset_s > log_end or video_end < 0:
        raise ReplayError(f"--time-offset {time_offset_s:g} s puts the video ({video_end - time_offset_s:.1f} s) "
                          f"outside the log (0..{log_end:.1f} s)")
    ticks = [Tick(time_offset_s + k / fps, k, time_offset_s + k / fps, None) for k in range(n)]
    pk = [RecordedPacket(t, p) for t, p in packets]
    return RecordedRun(None, ticks, pk, [], vpath, config_text, tracker, {}, base, notes,
                       foreign=True, fps=fps)


# ---------------------------------------------------------------------------------------------
# time offset from a motion cue


def image_rates(video, hfov_rad: float, fps: float | None = None, width_px: int = 160) -> tuple[np.ndarray, float]:
    """Angular rate of the image (rad/s) between consecutive frames, from the global shift
    (phase correlation of downscaled grey frames) × the angle per pixel × the frame rate.
    Returns (rates of length n − 1, fps)."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise ReplayError(f"OpenCV cannot open the video {video}")
    fps = float(fps or cap.get(cv2.CAP_PROP_FPS) or 0.0)
    if not fps > 0:
        raise ReplayError(f"the video {video} does not say its frame rate: give --fps")
    prev = None
    rates = []
    win = None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        h, w = img.shape[:2]
        scale = width_px / w
        g = cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (width_px, max(8, int(round(h * scale)))),
                       interpolation=cv2.INTER_AREA).astype(np.float64)
        if win is None:
            win = cv2.createHanningWindow((g.shape[1], g.shape[0]), cv2.CV_64F)
        if prev is not None:
            (dx, dy), _ = cv2.phaseCorrelate(prev, g, win)
            rates.append(math.hypot(dx, dy) * (hfov_rad / width_px) * fps)
        prev = g
    cap.release()
    return np.asarray(rates), fps


def gyro_rates(packets: list[tuple[float, bytes]]) -> tuple[np.ndarray, np.ndarray]:
    """(times, |(pitch rate, yaw rate)|) from the ATTITUDE packets (rad/s); the rates are
    differentiated from the angles where the log's rate fields are all zero."""
    from link.mavlink import MavParser

    parser = MavParser()
    t, rate, ang = [], [], []
    for ts, p in packets:
        if len(p) > 9 and p[0] == 0xFD and (p[7] | p[8] << 8 | p[9] << 16) == 30:
            msgs = parser.feed(p, datagram=True)
            if msgs:
                m = msgs[0]
                t.append(ts)
                rate.append(math.hypot(m.pitchspeed, m.yawspeed))
                ang.append((m.pitch, m.yaw))
    t_arr = np.asarray(t)
    r = np.asarray(rate)
    if t_arr.size > 2 and not np.any(r):
        a = np.asarray(ang)
        d = np.diff(a, axis=0)
        d[:, 1] = (d[:, 1] + np.pi) % (2 * np.pi) - np.pi
        dt = np.maximum(np.diff(t_arr), 1e-6)
        r = np.concatenate([[0.0], np.hypot(d[:, 0], d[:, 1]) / dt])
    return t_arr, r


def estimate_time_offset(video, packets: list[tuple[float, bytes]], hfov_rad: float,
                         fps: float | None = None, max_offset_s: float | None = None) -> tuple[float, float]:
    """The log time (s) of the video's first frame, from the motion cue: the lag that best
    correlates the image's angular rate with the gyro's (normalised cross-correlation, search
    step a quarter frame). Returns (offset_s, peak correlation 0..1).

    Needs the vehicle to turn or tilt noticeably at least once while the video runs; a hover
    gives no cue (low correlation: give --time-offset instead).

    Raises
    ------
    ReplayError
        No ATTITUDE in the log, or the video is longer than the log.
    """
    img, fps = image_rates(video, hfov_rad, fps)
    t, g = gyro_rates(packets)
    if t.size < 10:
        raise ReplayError("the log has too little ATTITUDE to estimate the time offset: give --time-offset")
    if img.size < 10:
        raise ReplayError("the video is too short to estimate the time offset: give --time-offset")
    mid = (np.arange(img.size) + 0.5) / fps  # between frame k and k + 1
    lo, hi = float(t[0]), float(t[-1] - mid[-1])
    if max_offset_s is not None:
        hi = min(hi, float(max_offset_s))
    if hi < lo:
        raise ReplayError(f"the video ({mid[-1]:.1f} s) is longer than the log's attitude "
                          f"({t[-1] - t[0]:.1f} s): give --time-offset")
    a = img - img.mean()
    na = np.linalg.norm(a)
    if na == 0:
        return lo, 0.0
    best, best_c = lo, -2.0
    for off in np.arange(lo, hi + 1e-9, 0.25 / fps):
        b = np.interp(mid + off, t, g)
        b = b - b.mean()
        nb = np.linalg.norm(b)
        c = float(a @ b / (na * nb)) if nb > 0 else -1.0
        if c > best_c:
            best, best_c = float(off), c
    return best, max(best_c, 0.0)
