"""``optivib monitor`` on real network streams from real senders on 127.0.0.1: UDP and TCP MPEG-TS, RTSP
pushed to a listening monitor, HTTP MJPEG; outages, reconnections and resumed segments.

Every network test talks to 127.0.0.1 only, is bounded in time and stops by itself.
"""

from __future__ import annotations

import http.server
import socket
import sqlite3
import subprocess
import sys
import threading
import time

import cv2
import numpy as np

from optivib.cli.main import main
from optivib.monitor import MonitorOptions, load_monitor_config, run_monitor
from _helpers import FPS, _config, _free_port, _query, _samples, send_when_listening, sender_cmd


def test_udp_mpegts_stream_from_a_real_sender(data, scene, tmp_path):
    port = _free_port()
    store = tmp_path / "u.sqlite"
    result = {}

    def monitor():
        result["res"] = run_monitor(f"udp://127.0.0.1:{port}", store, _config(),
                                    MonitorOptions(idle_stop_s=1.5, open_timeout_s=10, window_s=2.0))

    th = threading.Thread(target=monitor, daemon=True)
    send_when_listening(str(data["npy"]), f"udp://127.0.0.1:{port}?pkt_size=1316", th.start)
    th.join(30)
    assert not th.is_alive()
    res = result["res"]
    assert res.status == "stopped" and "no frame for 1.5 s" in res.stop_reason
    s = _samples(store)
    # the receiver joins at the first key frame (every 10 frames); nothing after it is lost on loopback
    assert s.shape[0] >= 180 and np.all(np.diff(s[:, 0]) == 1)
    assert s[:, 5].mean() > 0.98
    # frames arrive in real time: t_s steps of 1/fps (arrival clock, within 30 ms of jitter)
    assert abs(np.median(np.diff(s[:, 6])) - 1 / FPS) < 0.003
    # against the truth, with the frame offset of the first decoded frame found by least squares
    truth = scene.target_xy_px(0)
    truth = truth - truth[0]
    n = s.shape[0]
    best = min(range(0, truth.shape[0] - n + 1), key=lambda k: np.nanmean((s[:, 1] - truth[k:k + n, 0]) ** 2))
    err = s[:, 1:3] - truth[best:best + s.shape[0]]
    err -= np.nanmean(err, axis=0)  # the datum: the stream's first frames are not the file's
    # H.264 at crf 16 on a 16 px board: compression error ~0.01-0.03 px (README), far below 0.1 px
    assert np.sqrt(np.nanmean(err ** 2)) < 0.1
    ev = [e[0] for e in _query(store, "SELECT kind FROM events")]
    assert "connect" in ev and "disconnect" in ev and ev[-1] == "stop"
    # the processing latency of every frame is stored, and its percentiles in runs (the <= 1 s goal is
    # measured by benchmarks/bench_monitor.py on a quiet machine, not here under the test suite's load)
    assert np.all(s[:, 8] >= 0) and np.all(np.isfinite(s[:, 8]))
    p = _query(store, "SELECT latency_p50_s, latency_p95_s, latency_max_s FROM runs")[0]
    assert 0 < p[0] <= p[1] <= p[2]


def test_a_refused_stream_is_retried_with_events_and_stops_when_idle(tmp_path):
    port = _free_port(socket.SOCK_STREAM)  # nothing listens there: connection refused
    store = tmp_path / "r.sqlite"
    t0 = time.monotonic()
    res = run_monitor(f"tcp://127.0.0.1:{port}", store, _config(), MonitorOptions(idle_stop_s=2.0, open_timeout_s=1))
    assert time.monotonic() - t0 < 15
    assert res.status == "stopped" and res.frames_stored == 0 and "no frame for 2 s" in res.stop_reason
    ev = _query(store, "SELECT kind, detail FROM events ORDER BY id")
    assert sum(k == "disconnect" for k, _ in ev) >= 2  # retried with back-off
    assert any("refused" in d.lower() for k, d in ev if k == "disconnect")


def test_a_camera_pushing_rtsp_to_a_listening_monitor(data, tmp_path, capsys):
    port = _free_port(socket.SOCK_STREAM)
    store = tmp_path / "rtsp.sqlite"
    sender = subprocess.Popen(sender_cmd(str(data["npy"]), f"rtsp://127.0.0.1:{port}/live"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        code = main(["-q", "monitor", f"rtsp://127.0.0.1:{port}/live", "--listen", "--board", "3x3", "--store",
                     str(store), "--idle-stop", "2"])
        assert sender.wait(30) == 0, sender.stderr.read()
    finally:
        if sender.poll() is None:
            sender.kill()
    assert code == 0, capsys.readouterr().err
    s = _samples(store)
    assert s.shape[0] >= 180 and np.all(np.diff(s[:, 0]) == 1) and s[:, 5].mean() > 0.98
    ev = [e[0] for e in _query(store, "SELECT kind FROM events")]
    assert "connect" in ev and ev[-1] == "stop"


def test_a_lost_alarm_is_raised_while_the_stream_is_down(data, tmp_path):
    port = _free_port()
    store = tmp_path / "lost.sqlite"
    result = {}
    mc = load_monitor_config(doc={"target": {"board": "3x3"},
                                  "alarms": [{"name": "lost", "target": "marker", "invalid_for_s": 1.0}]})

    def monitor():
        result["res"] = run_monitor(f"udp://127.0.0.1:{port}", store, mc.measure,
                                    MonitorOptions(idle_stop_s=3.0, open_timeout_s=10), alarms=mc.alarms)

    np.save(tmp_path / "short.npy", data["frames"][:100])
    th = threading.Thread(target=monitor, daemon=True)
    send_when_listening(str(tmp_path / "short.npy"), f"udp://127.0.0.1:{port}?pkt_size=1316", th.start)
    th.join(30)
    assert not th.is_alive() and result["res"].status == "stopped"
    rows = _query(store, "SELECT state, t_s, value FROM alarms WHERE rule = 'lost'")
    t_last = _query(store, "SELECT MAX(t_s) FROM samples")[0][0]
    # raised once, 1 s after the last frame the alarms saw (checked every 0.125 s), while no frame arrived; the
    # stream's last frames are held by the MPEG-TS demuxer until the stream ends, so they may come after the raise
    # (stored, but not un-raising the alarm): the last stored frame is up to 3 frames later than that one
    assert len(rows) == 1 and rows[0][0] == "raised"
    assert 1.0 <= rows[0][2] <= 1.0 + 0.3  # seconds without a valid sample when raised
    assert 1.0 - 3 / FPS <= rows[0][1] - t_last <= 1.0 + 0.3


def test_a_stream_killed_and_resumed_continues_as_a_new_segment_with_the_gap_recorded(data, tmp_path):
    port = _free_port()
    store = tmp_path / "seg.sqlite"
    np.save(tmp_path / "long.npy", np.concatenate([data["frames"]] * 3))  # 12 s at 50 frames/s
    cmd = [sys.executable, "-m", "optivib.cli.main", "-q", "monitor", f"udp://127.0.0.1:{port}", "--board", "3x3",
           "--store", str(store), "--idle-stop", "2"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(1.5)
    sender = subprocess.Popen(sender_cmd(str(tmp_path / "long.npy"), f"udp://127.0.0.1:{port}?pkt_size=1316"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        n = 0
        while time.monotonic() < deadline and n < 100:
            time.sleep(0.1)
            try:
                n = _query(store, "SELECT COUNT(*) FROM samples")[0][0] if store.exists() else 0
            except sqlite3.OperationalError:
                n = 0
        first.kill()
        first.wait(10)
        before = _samples(store)
        time.sleep(1.0)  # the camera goes on sending; these frames are lost: a gap
        r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
    finally:
        for p in (first, sender):
            if p.poll() is None:
                p.kill()
    after = _samples(store)
    assert before.shape[0] >= 100
    np.testing.assert_array_equal(after[:before.shape[0]], before)  # the committed rows untouched
    # numbering goes on after the last stored frame, once each; the second segment's time after the gap
    assert np.all(np.diff(after[:, 0]) == 1) and after.shape[0] > before.shape[0] + 100
    k = before.shape[0]
    assert after[k, 6] - after[k - 1, 6] > 1.0
    assert after[k:, 5].mean() > 0.98  # the same reference (the stored template): the marker found again
    ev = _query(store, "SELECT kind, detail FROM events ORDER BY id")
    kinds = [e[0] for e in ev]
    assert kinds.count("resume") == 1 and kinds.count("gap") == 1
    gap = next(d for kd, d in ev if kd == "gap")
    assert "new segment" in gap
    assert _query(store, "SELECT segments, status FROM runs") == [(2, "stopped")]


def test_a_stream_that_never_sends_a_decodable_frame_is_retried_and_stops_when_idle(tmp_path):
    port = _free_port()
    store = tmp_path / "junk.sqlite"
    stop = threading.Event()

    def junk():  # UDP datagrams of random bytes: nothing FFmpeg can demux
        rng = np.random.default_rng(0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(rng.integers(0, 256, 1316, dtype=np.uint8).tobytes(), ("127.0.0.1", port))
                time.sleep(0.002)

    th = threading.Thread(target=junk, daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        res = run_monitor(f"udp://127.0.0.1:{port}", store, _config(),
                          MonitorOptions(idle_stop_s=3.0, open_timeout_s=1.0))
    finally:
        stop.set()
        th.join(5)
    assert time.monotonic() - t0 < 20
    assert res.status == "stopped" and res.frames_stored == 0 and "no frame for 3 s" in res.stop_reason
    ev = _query(store, "SELECT kind, detail FROM events ORDER BY id")
    assert sum(k == "disconnect" for k, _ in ev) >= 1


def test_tcp_mpegts_from_a_camera_that_serves_its_stream(data, tmp_path):
    port = _free_port(socket.SOCK_STREAM)
    store = tmp_path / "tcp.sqlite"
    # the camera listens and streams to whoever connects (what many IP cameras do); the monitor connects,
    # retrying while the camera is not up yet
    sender = subprocess.Popen(sender_cmd(str(data["npy"]), f"tcp://127.0.0.1:{port}?listen=1"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        res = run_monitor(f"tcp://127.0.0.1:{port}", store, _config(),
                          MonitorOptions(idle_stop_s=2.0, open_timeout_s=5.0))
        assert sender.wait(30) == 0, sender.stderr.read()
    finally:
        if sender.poll() is None:
            sender.kill()
    assert res.status == "stopped"
    s = _samples(store)
    assert s.shape[0] == 200 and np.all(np.diff(s[:, 0]) == 1) and s[:, 5].mean() > 0.98  # TCP: nothing lost


class _Mjpeg(http.server.BaseHTTPRequestHandler):
    """A camera's web server: the MJPEG stream once (to the first client), then the camera is gone (503)."""

    frames: np.ndarray = None
    served = 0

    def do_GET(self):  # noqa: N802 - http.server's name
        type(self).served += 1
        if type(self).served > 1:
            self.send_error(503)
            return
        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.end_headers()
        try:
            for im in type(self).frames:
                ok, jpg = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 95])
                self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: " +
                                 str(len(jpg)).encode() + b"\r\n\r\n" + jpg.tobytes() + b"\r\n")
                time.sleep(1 / FPS)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def log_message(self, *args):
        pass


def test_http_mjpeg_from_a_camera_web_server(data, tmp_path):
    _Mjpeg.frames, _Mjpeg.served = data["frames"][:120], 0
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Mjpeg)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    store = tmp_path / "mjpeg.sqlite"
    try:
        res = run_monitor(f"http://127.0.0.1:{server.server_port}/video.mjpg", store, _config(),
                          MonitorOptions(idle_stop_s=1.5, open_timeout_s=5.0))
    finally:
        server.shutdown()
        server.server_close()
    assert res.status == "stopped"
    s = _samples(store)
    # every JPEG frame, once; the reconnections after the stream ended were refused (503) until idle
    assert s.shape[0] == 120 and np.array_equal(s[:, 0], np.arange(120)) and s[:, 5].mean() > 0.98
    assert _Mjpeg.served >= 2
    # JPEG at quality 95: within 0.05 px of the lossless file's track (same reference frames, other codec)
    np.testing.assert_allclose(s[:, 1], data["track"]["dx_px"][:120], atol=0.05)
