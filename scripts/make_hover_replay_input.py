"""Turn an image sequence (OTB layout) into a `follow replay` input: an mp4 plus a synthetic tlog
of a hovering vehicle.

    python scripts/make_hover_replay_input.py /work/shared/data/seqs/uav10_person11 /tmp/hover
    python -m follow replay --video /tmp/hover/video.mp4 --telemetry /tmp/hover/flight.tlog \\
        --box "$(cat /tmp/hover/box.txt)"

The sequence folder holds ``img/*.jpg`` and ``groundtruth_rect.txt`` (1-based x,y,w,h per line).
The output folder gets ``video.mp4`` (mp4v, the sequence's frames), ``flight.tlog`` (PX4 heartbeat
1 Hz — armed, POSCTL —, ATTITUDE 50 Hz with a little seeded sway, LOCAL_POSITION_NED 30 Hz at
the hover height, EXTENDED_SYS_STATE 5 Hz in the air, one HOME_POSITION, all pymavlink-encoded,
received-direction records at Unix time from ``--start-unix``), ``box.txt`` (the first ground
truth box, 0-based, as ``x,y,w,h``) and ``groundtruth.txt`` (every box, 0-based).

No gimbal messages: the replay says so and uses the fixed camera pitch of its configuration.
The tlog starts ``--lead-s`` seconds before the first frame: replay with ``--time-offset`` equal
to it.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def read_groundtruth(path: pathlib.Path) -> list[tuple[float, float, float, float]]:
    boxes = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        vals = [float(v) for v in line.replace("\t", ",").replace(" ", ",").split(",") if v]
        x, y, w, h = vals[:4]
        boxes.append((x - 1.0, y - 1.0, w, h))
    return boxes


def write_video(images: list[pathlib.Path], out: pathlib.Path, fps: float) -> tuple[int, int, int]:
    import cv2

    first = cv2.imread(str(images[0]))
    if first is None:
        raise SystemExit(f"cannot read {images[0]}")
    h, w = first.shape[:2]
    vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        raise SystemExit(f"OpenCV cannot write {out}")
    n = 0
    for p in images:
        img = cv2.imread(str(p))
        if img is None or img.shape[:2] != (h, w):
            raise SystemExit(f"{p}: unreadable or not {w}x{h}")
        vw.write(img)
        n += 1
    vw.release()
    return n, w, h


def write_hover_tlog(path: pathlib.Path, duration_s: float, *, height_m: float = 10.0,
                     yaw_deg: float = 0.0, start_unix_s: float = 1.7e9, seed: int = 0) -> int:
    """A tlog of a PX4 multicopter hovering at ``height_m`` for ``duration_s``; returns records."""
    from pymavlink.dialects.v20 import common

    from link.tlog import DIRECTION_RECEIVED, TlogWriter

    rng = np.random.default_rng(seed)
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    events: list[tuple[float, object]] = []
    yaw = math.radians(yaw_deg)
    px4_posctl = (3 << 16)  # PX4 main mode POSCTL in custom_mode bits 16..23
    flags = common.MAV_MODE_FLAG_SAFETY_ARMED | common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for k in range(int(duration_s) + 1):
        events.append((float(k), common.MAVLink_heartbeat_message(
            common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_PX4, flags, px4_posctl, common.MAV_STATE_ACTIVE, 3)))
    events.append((0.01, common.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0)))
    phase = rng.uniform(0, 2 * math.pi, 3)
    for k in range(int(duration_s * 50) + 1):
        t = k / 50.0
        roll = 0.01 * math.sin(2 * math.pi * 0.3 * t + phase[0]) + 0.002 * rng.standard_normal()
        pitch = 0.01 * math.sin(2 * math.pi * 0.23 * t + phase[1]) + 0.002 * rng.standard_normal()
        y = yaw + 0.005 * math.sin(2 * math.pi * 0.1 * t + phase[2])
        events.append((t + 0.002, common.MAVLink_attitude_message(int(t * 1000), roll, pitch, y, 0.0, 0.0, 0.0)))
    for k in range(int(duration_s * 30) + 1):
        t = k / 30.0
        n_, e_ = 0.05 * math.sin(0.2 * t), 0.05 * math.cos(0.17 * t)
        events.append((t + 0.004, common.MAVLink_local_position_ned_message(
            int(t * 1000), n_, e_, -height_m + 0.03 * rng.standard_normal(), 0.0, 0.0, 0.0)))
    for k in range(int(duration_s * 5) + 1):
        events.append((k / 5.0 + 0.006, common.MAVLink_extended_sys_state_message(
            common.MAV_VTOL_STATE_MC, common.MAV_LANDED_STATE_IN_AIR)))
    events.sort(key=lambda e: e[0])
    with TlogWriter(path, unix_offset_s=start_unix_s) as w:
        for t, msg in events:
            w.write(t, msg.pack(mav), DIRECTION_RECEIVED)
        return w.records


def make_hover_input(seq: pathlib.Path, out: pathlib.Path, *, fps: float = 30.0, height_m: float = 10.0,
                     lead_s: float = 2.0, max_frames: int | None = None, start_unix_s: float = 1.7e9) -> dict:
    seq, out = pathlib.Path(seq), pathlib.Path(out)
    images = sorted((seq / "img").glob("*.jpg"))
    if not images:
        raise SystemExit(f"{seq}/img holds no .jpg frames")
    if max_frames:
        images = images[:max_frames]
    gt = read_groundtruth(seq / "groundtruth_rect.txt")[: len(images)]
    out.mkdir(parents=True, exist_ok=True)
    n, w, h = write_video(images, out / "video.mp4", fps)
    duration = lead_s + n / fps + 1.0
    records = write_hover_tlog(out / "flight.tlog", duration, height_m=height_m, start_unix_s=start_unix_s)
    x, y, bw, bh = gt[0]
    (out / "box.txt").write_text(f"{x:g},{y:g},{bw:g},{bh:g}\n")
    (out / "groundtruth.txt").write_text("".join(f"{a:g},{b:g},{c:g},{d:g}\n" for a, b, c, d in gt))
    return {"frames": n, "size": (w, h), "fps": fps, "tlog_records": records, "time_offset_s": lead_s,
            "box": gt[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seq", type=pathlib.Path, help="sequence folder (img/*.jpg, groundtruth_rect.txt)")
    ap.add_argument("out", type=pathlib.Path, help="output folder")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--height", type=float, default=10.0, help="hover height (m)")
    ap.add_argument("--lead-s", type=float, default=2.0, help="tlog seconds before the first frame")
    ap.add_argument("--max-frames", type=int, default=None)
    a = ap.parse_args(argv)
    info = make_hover_input(a.seq, a.out, fps=a.fps, height_m=a.height, lead_s=a.lead_s, max_frames=a.max_frames)
    print(f"{info['frames']} frames {info['size'][0]}x{info['size'][1]} @ {info['fps']:g} fps, "
          f"{info['tlog_records']} tlog records -> {a.out}\n"
          f"follow replay --video {a.out / 'video.mp4'} --telemetry {a.out / 'flight.tlog'} "
          f"--time-offset {info['time_offset_s']:g} --box {(a.out / 'box.txt').read_text().strip()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
