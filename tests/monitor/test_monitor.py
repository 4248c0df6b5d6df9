"""``optivib monitor`` end to end with real parts: a replayed file, kill -9 and resume of a real process,
a folder a writer fills, alarms to a real HTTP server, Ctrl-C, bad input."""

from __future__ import annotations

import http.server
import json
import sqlite3
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from optivib import OptivibError
from optivib.cli.main import main
from optivib.monitor import MonitorOptions, Store, load_monitor_config, run_monitor
from _helpers import F_HZ, FPS, SCALE, _config, _query, _samples


def test_replayed_file_gives_the_numbers_of_optivib_track_and_the_true_frequencies(data, tmp_path, capsys):
    store = tmp_path / "s.sqlite"
    code = main(["monitor", str(data["video"]), "--board", "3x3", "--scale", str(SCALE), "--store", str(store),
                 "--spectrum-window", "2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "200 frames stored, 0 dropped" in out
    s, tr = _samples(store), data["track"]
    assert s.shape[0] == 200 and np.array_equal(s[:, 0], tr["frame"])
    # the same tracker on the same frames: equal to the 6 decimals targets.csv keeps
    for j, k in ((1, "dx_px"), (2, "dy_px"), (4, "dy_mm")):
        np.testing.assert_allclose(s[:, j], tr[k], atol=6e-7)
    np.testing.assert_allclose(s[:, 3], tr["sigma_px"], rtol=1e-5)
    # rolling peaks: 2 s windows (0.5 Hz bins), the interpolated tone within 0.02 Hz of the truth
    peaks = _query(store, 'SELECT "column", f_hz, amplitude FROM peaks WHERE rank = 0')
    assert len(peaks) >= 4
    for col, f_true, amp_mm in (("dx_mm", F_HZ[0], 0.8 * SCALE), ("dy_mm", F_HZ[1], 0.5 * SCALE)):
        f = np.array([p[1] for p in peaks if p[0] == col])
        a = np.array([p[2] for p in peaks if p[0] == col])
        assert f.size >= 2 and np.all(np.abs(f - f_true) < 0.02), (col, f)
        assert np.all(np.abs(a - amp_mm) < 0.05 * amp_mm), (col, a)
    run = _query(store, "SELECT status, stop_reason, frames, dropped_frames, latency_p50_s FROM runs")[0]
    assert run[:4] == ("stopped", "end of file", 200, 0) and run[4] is not None
    cfg = json.loads(_query(store, "SELECT config FROM runs")[0][0])
    assert cfg["target"]["board"] == [3, 3] and cfg["scale"]["mm_per_px"] == SCALE


def test_kill_9_then_resume_loses_nothing_and_stores_nothing_twice(data, tmp_path):
    store = tmp_path / "k.sqlite"
    cmd = [sys.executable, "-m", "optivib.cli.main", "-q", "monitor", str(data["video"]), "--board", "3x3",
           "--scale", str(SCALE), "--store", str(store)]
    proc = subprocess.Popen(cmd + ["--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        n = 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            if store.exists():
                try:
                    n = _query(store, "SELECT COUNT(*) FROM samples")[0][0]
                except sqlite3.OperationalError:
                    n = 0
            if n >= 60:
                break
        assert proc.poll() is None and n >= 60, "the monitor did not commit 60 frames in time"
        proc.kill()  # SIGKILL: no cleanup of any kind
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = _samples(store)
    assert _query(store, "SELECT status FROM runs") == [("running",)]
    # the same command without --resume refuses to start a second run over the unfinished one
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "--resume" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    after = _samples(store)
    tr = data["track"]
    # nothing lost, nothing twice: every frame once, the committed rows unchanged
    assert after.shape[0] == 200 and np.array_equal(after[:, 0], tr["frame"])
    np.testing.assert_array_equal(after[:before.shape[0]], before)
    # the resumed tracker started again on the stored reference frames: the same zero, and every frame
    # within the registration's convergence tolerance (2e-4 px) of the uninterrupted optivib track
    np.testing.assert_allclose(after[:, 1], tr["dx_px"], atol=2e-4)
    np.testing.assert_allclose(after[:, 2], tr["dy_px"], atol=2e-4)
    events = [e[0] for e in _query(store, "SELECT kind FROM events ORDER BY id")]
    assert events.count("start") == 1 and events.count("resume") == 1 and events[-1] == "stop"
    assert _query(store, "SELECT status, frames, segments FROM runs") == [("stopped", 200, 2)]


def test_folder_being_written_is_read_in_order_waiting_for_partial_files(data, tmp_path):
    folder = tmp_path / "cam"
    folder.mkdir()
    frames = data["frames"][:80]
    done = threading.Event()

    def camera():
        try:
            for i, im in enumerate(frames):
                ok, buf = cv2.imencode(".png", im)
                path = folder / f"img{i}.png"  # natural order: img9 before img10
                if i == 40:  # a file that takes a while to be written
                    b = buf.tobytes()
                    with open(path, "wb") as f:
                        f.write(b[: len(b) // 2])
                        f.flush()
                        time.sleep(0.6)
                        f.write(b[len(b) // 2:])
                else:
                    path.write_bytes(buf.tobytes())
                if i == 10:
                    (folder / "notes.txt").write_text("not an image")
                time.sleep(0.01)
        finally:
            done.set()

    th = threading.Thread(target=camera, daemon=True)
    th.start()
    store = tmp_path / "f.sqlite"
    res = run_monitor(str(folder), store, _config().updated({"input": {"fps_hz": FPS}}),
                      MonitorOptions(idle_stop_s=1.5, window_s=1.0))
    th.join(10)
    assert done.is_set() and res.status == "stopped"
    s = _samples(store)
    assert s.shape[0] == 80 and np.array_equal(s[:, 0], np.arange(80))
    # the same frames as the file: the numbers of optivib track on its first 80 frames
    tr = data["track"]
    # (the template is built from the same 30 first frames: equal to the registration tolerance)
    np.testing.assert_allclose(s[:, 1], tr["dx_px"][:80], atol=2e-4)
    np.testing.assert_allclose(s[:, 6], np.arange(80) / FPS)
    skipped = _query(store, "SELECT detail FROM events WHERE kind = 'skipped'")
    assert any("notes.txt" in d[0] and "not an image" in d[0] for d in skipped)


class _Hook(http.server.BaseHTTPRequestHandler):
    received: list = []

    def do_POST(self):  # noqa: N802 - http.server's name
        body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
        type(self).received.append((self.headers.get("Authorization"), json.loads(body)))
        self.send_response(200)
        self.end_headers()

    def log_message(self, *args):
        pass


def test_alarms_are_raised_and_cleared_once_per_excursion_and_reach_a_webhook(data, tmp_path, monkeypatch, caplog):
    _Hook.received = []
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Hook)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    token = "s3cret-token-123"
    monkeypatch.setenv("OPTIVIB_TEST_HOOK_TOKEN", token)
    try:
        cfg = tmp_path / "monitor.yaml"
        # dy is a 3.1 Hz sine of 0.5 px * 0.5 mm/px = 0.25 mm about the datum: above 60 % of its swing for a
        # part of each period, cleared below 20 %
        dy = data["track"]["dy_mm"]
        mid, half = (dy.max() + dy.min()) / 2, (dy.max() - dy.min()) / 2
        above, clear = mid + 0.6 * half, mid + 0.2 * half
        cfg.write_text(f"""
target: {{board: 3x3}}
scale: {{mm_per_px: {SCALE}}}
monitor: {{window_s: 2.0}}
alarms:
  - {{name: tip-high, target: marker, column: dy_mm, above: {above:.6f}, clear_below: {clear:.6f}}}
  - {{name: mode-shift, target: marker, column: dy_mm, peak_near_hz: 2.9, shift_pct_above: 5}}
sinks:
  - {{log: true}}
  - {{webhook: {{url: "http://127.0.0.1:{server.server_port}/hook?key=abc", token_env: OPTIVIB_TEST_HOOK_TOKEN}}}}
""")
        store = tmp_path / "a.sqlite"
        with caplog.at_level("INFO", logger="optivib"):
            code = main(["-q", "monitor", str(data["video"]), "--config", str(cfg), "--store", str(store)])
        assert code == 0
        rows = _query(store, "SELECT rule, state, t_s, value, threshold FROM alarms ORDER BY id")
        tip = [r for r in rows if r[0] == "tip-high"]
        # the analytic signal: dy crosses the level upwards once per period of 1/3.1 s
        t = np.array([r[2] for r in tip if r[1] == "raised"])
        assert len(t) >= 8 and np.allclose(np.diff(t), 1 / F_HZ[1], atol=0.03)
        states = [r[1] for r in tip]
        assert all(a != b for a, b in zip(states, states[1:]))  # raised, cleared, raised, ...: one per excursion
        assert all(r[3] > above for r in tip if r[1] == "raised")
        assert all(r[3] < clear for r in tip if r[1] == "cleared")
        # 3.1 Hz is 6.9 % above 2.9 Hz (inside the 20 % search band)
        assert ("mode-shift", "raised") in [(r[0], r[1]) for r in rows]
        deadline = time.monotonic() + 10
        while len(_Hook.received) < len(rows) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(_Hook.received) == len(rows)
        assert all(auth == f"Bearer {token}" for auth, _ in _Hook.received)
        assert [(b["rule"], b["state"]) for _, b in _Hook.received] == [(r[0], r[1]) for r in rows]
    finally:
        server.shutdown()
        server.server_close()
    # the secret reaches neither the store nor the log; the URL's query string neither
    blob = b"".join(p.read_bytes() for p in tmp_path.glob("a.sqlite*"))
    assert token.encode() not in blob and b"key=abc" not in blob
    assert token not in caplog.text and "key=abc" not in caplog.text


def _one_line(code, err, *needles):
    assert code == 1, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize("case", ["missing", "scheme", "not_a_store", "newer_schema", "store_parent_is_file",
                                  "config_typo", "alarm_typo", "grouped_features", "pixel_locking",
                                  "resume_nothing"])
def test_bad_input_is_one_line_before_anything_starts(case, data, tmp_path, capsys):
    store = tmp_path / "s.sqlite"
    args = ["monitor", str(data["video"]), "--board", "3x3", "--store", str(store)]
    needles = []
    if case == "missing":
        args[1] = str(tmp_path / "nope.mp4")
        needles = ["nope.mp4", "no such file"]
    elif case == "scheme":
        args[1] = "ftp://user:pw@127.0.0.1/x"
        needles = ["unsupported stream scheme 'ftp'"]
    elif case == "not_a_store":
        store.write_text("hello, not a database\n" * 100)
        needles = ["s.sqlite", "not an optivib store"]
    elif case == "newer_schema":
        Store(store).close()
        db = sqlite3.connect(store)
        db.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
        db.commit()
        db.close()
        needles = ["schema 99", "newer"]
    elif case == "store_parent_is_file":
        (tmp_path / "file").write_text("x")
        args[args.index(str(store))] = str(tmp_path / "file" / "s.sqlite")
        needles = ["cannot open the store"]
    elif case == "config_typo":
        (tmp_path / "m.yaml").write_text("monitor: {windw_s: 3}\n")
        args += ["--config", str(tmp_path / "m.yaml")]
        needles = ["m.yaml", "monitor.windw_s"]
    elif case == "alarm_typo":
        (tmp_path / "m.yaml").write_text("alarms:\n  - {name: a, target: marker, column: dy_px, abov: 3}\n")
        args += ["--config", str(tmp_path / "m.yaml")]
        needles = ["m.yaml", "alarms[0]", "abov"]
    elif case == "grouped_features":
        args = ["monitor", str(data["video"]), "--target", "features", "--store", str(store)]
        needles = ["--roi or --no-group"]
    elif case == "pixel_locking":
        args += ["--pixel-locking"]
        needles = ["--pixel-locking", "whole record", "uncorrected"]
    elif case == "resume_nothing":
        args += ["--resume"]
        needles = ["no run", "to resume"]
    code = main(args)
    _, err = capsys.readouterr()
    _one_line(code, err, *needles)
    assert "pw" not in err
    if case in ("missing", "scheme", "config_typo", "alarm_typo", "grouped_features", "pixel_locking"):
        assert not store.exists()  # checked before the store is created


def test_a_locked_store_is_a_one_line_error(tmp_path):
    store = tmp_path / "l.sqlite"
    Store(store).close()
    holder = sqlite3.connect(store, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # another writer holds the store
    try:
        with pytest.raises(OptivibError, match="locked by another process"):
            Store(store, timeout_s=0.3)
    finally:
        holder.execute("ROLLBACK")
        holder.close()


def test_monitor_yaml_sections_are_checked_together():
    mc = load_monitor_config(doc={"target": {"board": "3x3"}, "monitor": {"window_s": 30, "batch_s": 0.5},
                                  "alarms": [{"name": "lost", "target": "marker", "invalid_for_s": 2}]})
    assert mc.measure.target.board == (3, 3) and mc.options.window_s == 30 and len(mc.alarms) == 1
    with pytest.raises(OptivibError, match=r"monitor.batch_s 2: expected a time in \(0, 1\] s"):
        load_monitor_config(doc={"monitor": {"batch_s": 2}})
    with pytest.raises(OptivibError, match="unknown section 'alarm'"):
        load_monitor_config(doc={"alarm": []})


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_during_code_that_swallows_exceptions_still_stops_the_run(sig, data, tmp_path):
    """A signal that arrives while the loop runs code under an ``except Exception`` (here: the progress
    callback; in the field a sink, a tracker, a destructor) still stops the run: once, CI lost a SIGTERM
    that the handler raised as an exception into such code.  The replay is not real-time, so a lost signal
    lets the run end with the file instead."""
    script = f"""
import os, signal, sys, time
from optivib.config import MeasureConfig, ScaleConfig, TargetConfig
from optivib.monitor import MonitorOptions, run_monitor

sent = []
def on_batch(n):
    if not sent:
        sent.append(n)
        try:
            os.kill(os.getpid(), signal.{sig})
            time.sleep(0.5)  # the handler runs here
        except Exception:
            pass
cfg = MeasureConfig(target=TargetConfig(board=(3, 3)), scale=ScaleConfig(mm_per_px=0.5))
res = run_monitor(sys.argv[1], sys.argv[2], cfg, MonitorOptions(batch_s=0.05), on_batch=on_batch)
print(res.status, res.stop_reason, res.frames_stored)
"""
    r = subprocess.run([sys.executable, "-c", script, str(data["video"]), str(tmp_path / "s.sqlite")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    status, reason, stored = r.stdout.split()
    assert (status, reason) == ("stopped", "interrupted") and 0 < int(stored) < 200, r.stdout


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_stops_cleanly_with_the_last_batch_committed(sig, data, tmp_path):
    import signal as _signal

    store = tmp_path / "c.sqlite"
    # --fps 25: the 200 frames replayed at half their rate (8 s), time enough to stop it half-way under load
    proc = subprocess.Popen([sys.executable, "-m", "optivib.cli.main", "monitor", str(data["video"]), "--board", "3x3",
                             "--store", str(store), "--realtime", "--fps", "25"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        n = 0
        while time.monotonic() < deadline and proc.poll() is None and n < 50:
            time.sleep(0.1)
            try:
                n = _query(store, "SELECT COUNT(*) FROM samples")[0][0] if store.exists() else 0
            except sqlite3.OperationalError:
                n = 0
        assert n >= 50 and proc.poll() is None
        proc.send_signal(getattr(_signal, sig))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped (interrupted)" in out
    run = _query(store, "SELECT status, stop_reason, frames FROM runs")[0]
    s = _samples(store)
    assert run[:2] == ("stopped", "interrupted") and run[2] == s.shape[0] >= n
    assert np.array_equal(s[:, 0], np.arange(s.shape[0]))  # every frame tracked up to the stop is stored
    assert s.shape[0] < 200  # it did stop early
