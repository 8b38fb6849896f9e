"""The MJPEG stream (cv2.VideoCapture and the fallback reader) and the truth-log metrics."""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from sim.external.metrics import FlightLimits, MetricsError, external_metrics, read_truth
from sim.mjpeg import MjpegError, MjpegReader, MjpegServer, encode_jpeg


def _frame(k: int, w: int = 320, h: int = 240) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : (k * 10) % w] = (0, 0, 255)  # a red band whose width encodes the frame number
    return img


class _Publisher:
    def __init__(self, server: MjpegServer, fps: float = 50.0) -> None:
        self.server, self.period, self.k = server, 1.0 / fps, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.k += 1
            self.server.publish(_frame(self.k), t_s=self.k / 50.0, frame=self.k)
            time.sleep(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@pytest.fixture
def server():
    srv = MjpegServer("127.0.0.1", 0)
    pub = _Publisher(srv)
    yield srv
    pub.stop()
    srv.close()


def test_opencv_videocapture_opens_and_reads_the_stream(server):
    cap = cv2.VideoCapture(server.url)
    try:
        assert cap.isOpened(), f"cv2.VideoCapture cannot open {server.url}"
        bands = []
        for _ in range(5):
            ok, img = cap.read()
            assert ok and img.shape == (240, 320, 3) and img.dtype == np.uint8
            bands.append(int(np.count_nonzero(img[120, :, 2] > 128)))
        assert len(set(bands)) > 1  # successive frames, not the same one again
    finally:
        cap.release()


def test_fallback_reader_gets_frames_with_their_autopilot_timestamps(server):
    with MjpegReader(server.url) as r:
        got = [r.read() for _ in range(3)]
        assert all(ok and img.shape == (240, 320, 3) for ok, img in got)
        assert r.timestamp_s == pytest.approx(r.frame_index / 50.0, abs=1e-3)


def test_snapshot_and_unknown_paths(server):
    time.sleep(0.05)
    with urllib.request.urlopen(server.url.replace("stream.mjpg", "frame.jpg"), timeout=5) as resp:
        assert resp.headers["Content-Type"] == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(resp.read(), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (240, 320, 3)
        assert float(resp.headers["X-Timestamp"]) > 0
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(server.url.replace("stream.mjpg", "nothing"), timeout=5)
    assert e.value.code == 404


def test_meta_of_the_newest_frame_is_served_as_json():
    with MjpegServer("127.0.0.1", 0) as srv:
        url = f"http://127.0.0.1:{srv.port}/meta.json"
        with urllib.request.urlopen(url, timeout=5) as resp:
            assert json.loads(resp.read()) == {}
        srv.publish(_frame(3), 1.5, 3, {"frame": 3, "box": [1.0, 2.0, 3.0, 4.0]})
        with urllib.request.urlopen(url, timeout=5) as resp:
            assert json.loads(resp.read()) == {"frame": 3, "box": [1.0, 2.0, 3.0, 4.0]}


def test_snapshot_before_the_first_frame_is_503_and_close_ends_streams():
    with MjpegServer("127.0.0.1", 0) as srv:
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/frame.jpg", timeout=5)
        assert e.value.code == 503
        reader = MjpegReader(srv.url)
        srv.publish(_frame(1))
        assert reader.read()[0]
    assert reader.read() == (False, None)  # the server closed the stream
    reader.release()


def test_only_loopback_and_only_images():
    with pytest.raises(MjpegError):
        MjpegServer("0.0.0.0", 0)
    with pytest.raises(MjpegError):
        MjpegReader("http://192.168.1.2:8554/stream.mjpg")
    with pytest.raises(MjpegError):
        encode_jpeg(np.zeros((10, 10, 3), np.float32))


# -- metrics ---------------------------------------------------------------------------------

def _rec(i, started=True, dist=8.0, in_image=True, vis=1.0, centre=(159.5, 119.5), v=(0, 0, 0),
         h=6.0, pos=(0.0, 0.0)):
    return {"frame": i, "t_s": 10 + i * 0.1, "world_t_s": max(0.0, (i - 10) * 0.1),
            "started": started,
            "distance_m": dist, "in_image": in_image, "visible_fraction": vis,
            "centre_px": list(centre) if in_image else None, "vehicle_ned_m": [pos[0], pos[1], -h],
            "vehicle_vel_ned_mps": list(v), "height_m": h, "frames_skipped": 0,
            "home_ne_m": [0.0, 0.0]}


def test_metrics_from_a_known_truth_log():
    recs = [_rec(i, started=False, dist=20.0) for i in range(10)]  # before the start: ignored
    recs += [_rec(10 + i, dist=12.0) for i in range(50)]  # first 5 s: settling, not scored
    recs += [_rec(60 + i, dist=9.0) for i in range(30)]  # within ±2 m
    recs += [_rec(90 + i, dist=11.0, centre=(239.5, 119.5)) for i in range(10)]  # 3 m off
    recs += [_rec(100 + i, in_image=False, vis=0.0) for i in range(5)]
    recs += [_rec(105 + i, vis=0.1) for i in range(5)]  # in the image but occluded
    recs += [_rec(110, v=(6.0, 0.0, 0.0)), _rec(111, h=2.0), _rec(112, pos=(60.0, 0.0))]
    m = external_metrics(recs, 320, 240, follow_distance_m=8.0)
    assert m["frames"] == 103
    assert m["occluded_pct"] == pytest.approx(100 * 5 / 103, abs=0.01)
    assert m["in_image_pct"] == pytest.approx(100 * 93 / 98, abs=0.01)
    # after 5 s of scenario time (records 60…112 count): 30 + 5 + 5 + 3 of 53 within ±2 m
    assert m["distance_ok_pct"] == pytest.approx(100 * 43 / 53, abs=0.01)
    assert m["distance_err_median_m"] == pytest.approx(1.0)
    assert m["centre_err_median_pct"] == 0.0  # 10 of 98 centres 80 px (25 %) off: median 0
    v = m["flight_limit_violations"]
    assert (v["speed"], v["height_low"], v["radius"], v["total"]) == (1, 1, 1, 3)
    assert m["max_radius_m"] == pytest.approx(60.0)


def test_metrics_of_a_run_that_never_started_are_empty():
    m = external_metrics([_rec(0, started=False)], 320, 240, 8.0, FlightLimits())
    assert m["frames"] == 0 and m["in_image_pct"] is None


def test_a_broken_truth_log_names_the_line(tmp_path):
    p = tmp_path / "truth.jsonl"
    p.write_text(json.dumps(_rec(0)) + "\n{broken\n")
    with pytest.raises(MetricsError, match="truth.jsonl:2"):
        read_truth(p)
    with pytest.raises(MetricsError, match="has no field"):
        external_metrics([{"started": True, "world_t_s": 0.0}], 320, 240, 8.0)
