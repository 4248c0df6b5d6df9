"""``optivib serve`` for real: the JSON API of a running server on a store ``optivib monitor`` wrote, live updates
while a monitor writes, the token, bad input, and the dashboard rendered by a headless browser (chromium).

Every server listens on 127.0.0.1 only, every wait is bounded, and every server is stopped by its fixture or
test.  ``OPTIVIB_SCREENSHOT_OUT=PATH`` keeps a copy of the dashboard's screenshot.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from browser import console_messages, needs_chromium, run_chromium
from optivib.cli.main import main
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video

FPS = 50.0
F_HZ = (2.0, 3.1)
TOKEN = "t0ken-for-the-serve-tests-0123456789"
TOKEN_ENV = "OPTIVIB_TEST_SERVE_TOKEN"
SAMPLE_SQL = ("SELECT frame, t_s, t_utc, dx_px, dy_px, sigma_px, dx_mm, dy_mm, sigma_mm, valid, reason FROM samples "
              "WHERE run_id = ? AND target = ? ORDER BY t_s, frame")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("serve")
    board = CheckerboardTarget((160.3, 120.2), square_px=16.0, trajectory=sinusoid((0.8, 0.5), F_HZ))
    scene = Scene((240, 320), (board,), n_frames=200, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)
    video = Path(write_video(scene, d / "clip.mkv", codec="ffv1", pix_fmt="gray"))
    config = d / "monitor.yaml"
    # dy_mm swings between about -0.37 and +0.13 mm: the level 0.05 is crossed upwards once per 3.1 Hz period
    config.write_text("alarms:\n  - {name: tip-high, target: marker, column: dy_mm, above: 0.05, clear_below: 0.0}\n")
    store = d / "store.sqlite"
    assert main(["-q", "monitor", str(video), "--board", "3x3", "--scale", "0.5", "--store", str(store),
                 "--config", str(config), "--spectrum-window", "2"]) == 0
    return {"dir": d, "video": video, "config": config, "store": store}


def _query(store, sql, params=()):
    db = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        return db.execute(sql, params).fetchall()
    finally:
        db.close()


_OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # 127.0.0.1 directly, whatever the env says


def _get(url, headers=None):
    """``(status, JSON or text, raw body)`` of a GET."""
    try:
        with _OPENER.open(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            status, body, kind = r.status, r.read(), r.headers.get("content-type", "")
    except urllib.error.HTTPError as exc:
        status, body, kind = exc.code, exc.read(), exc.headers.get("content-type", "")
    return status, (json.loads(body) if "json" in kind else body.decode()), body


class _Served:
    """``optivib serve STORE --port 0`` in a subprocess: its URL (from its first line), its output, a clean stop."""

    def __init__(self, store, *args, env=None):
        self.proc = subprocess.Popen([sys.executable, "-m", "optivib.cli.main", "serve", str(store), "--port", "0",
                                      *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.out, self.err = [], []
        lines = queue.Queue()
        self.readers = [threading.Thread(target=self._read, args=(self.proc.stdout, self.out, lines), daemon=True),
                        threading.Thread(target=self._read, args=(self.proc.stderr, self.err, None), daemon=True)]
        for t in self.readers:
            t.start()
        self.url = None
        try:
            line = lines.get(timeout=30)
        except queue.Empty:
            line = ""
        m = re.fullmatch(r"serving (http://127\.0\.0\.1:\d+/)\n", line)
        if m is None:
            self.stop()
            raise AssertionError(f"optivib serve did not start: {self.output()}")
        self.url = m.group(1)

    @staticmethod
    def _read(pipe, into, lines):
        for line in pipe:
            into.append(line)
            if lines is not None:
                lines.put(line)

    def output(self) -> str:
        return "".join(self.out) + "".join(self.err)

    def stop(self, sig=signal.SIGINT) -> int:
        """Ctrl-C (or ``sig``), then the exit status (killed after 15 s)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for t in self.readers:
            t.join(timeout=5)
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


@pytest.fixture(scope="module")
def server(data):
    with _Served(data["store"]) as s:
        yield s


@pytest.fixture(scope="module")
def browser_server(data):
    with _Served(data["store"], "--token-env", TOKEN_ENV, env={**os.environ, TOKEN_ENV: TOKEN}) as s:
        yield s


# -- the API ------------------------------------------------------------------------------------------------------

def test_api_answers_what_the_store_holds(server, data):
    store, url = data["store"], server.url
    status, runs, _ = _get(url + "api/runs")
    assert status == 200 and runs["latest"] == 1 and runs["store"] == "store.sqlite"
    assert [(r["run_id"], r["status"], r["frames"]) for r in runs["runs"]] == [(1, "stopped", 200)]

    status, targets, _ = _get(url + "api/targets")
    rows = _query(store, SAMPLE_SQL, (1, "marker"))
    assert status == 200 and targets["run_id"] == 1 and [t["target"] for t in targets["targets"]] == ["marker"]
    t = targets["targets"][0]
    assert (t["n"], t["n_valid"], t["first_t_s"], t["last_t_s"]) == (len(rows), sum(r[9] for r in rows),
                                                                     rows[0][1], rows[-1][1])
    last_valid = [r for r in rows if r[9] == 1][-1]
    assert t["unit"] == "mm" and t["last_valid"]["dy_mm"] == last_valid[7] and t["last"]["frame"] == rows[-1][0]

    # samples: paged with since/next_since, the rows of the store exactly, once each, in time order
    got, since, pages = [], None, 0
    while True:
        q = {"target": "marker", "limit": 64, **({} if since is None else {"since": since})}
        status, page, _ = _get(url + "api/samples?" + urllib.parse.urlencode(q))
        assert status == 200 and len(page["rows"]) <= 64 and page["columns"][:3] == ["frame", "t_s", "t_utc"]
        got += page["rows"]
        since, pages = page["next_since"], pages + 1
        if not page["more"]:
            break
    assert pages == 4 and [tuple(r) for r in got] == rows
    status, page, _ = _get(url + "api/samples?target=marker")  # the default limit: all 200 at once
    assert status == 200 and len(page["rows"]) == 200 and not page["more"]
    status, page, _ = _get(url + f"api/samples?run=1&target=marker&since={rows[150][1]}")
    assert [tuple(r) for r in page["rows"]] == rows[151:] and all(r[1] > rows[150][1] for r in page["rows"])

    status, peaks, _ = _get(url + "api/peaks?target=marker")
    stored = _query(store, 'SELECT "column", t_end_s, rank, f_hz FROM peaks WHERE run_id = 1 AND target = ? '
                           'ORDER BY "column", t_end_s, rank', ("marker",))
    assert status == 200 and set(peaks["series"]) == {r[0] for r in stored} == {"dx_mm", "dy_mm"}
    for column, f_true in zip(("dx_mm", "dy_mm"), F_HZ):
        s = peaks["series"][column]
        windows = [r for r in stored if r[0] == column and r[2] == 0]
        assert s["trend"]["t_end_s"] == [r[1] for r in windows] and len(windows) >= 2
        assert s["trend"]["f_hz"] == [r[3] for r in windows]
        assert s["latest"]["t_end_s"] == windows[-1][1] and s["unit"] == "mm"
        assert abs(s["latest"]["peaks"][0]["f_hz"] - f_true) < 0.05

    status, alarms, _ = _get(url + "api/alarms")
    stored = _query(store, "SELECT id, rule, state, t_s, value FROM alarms WHERE run_id = 1 ORDER BY id")
    assert status == 200 and len(stored) >= 8
    assert [(a["id"], a["rule"], a["state"], a["t_s"], a["value"]) for a in alarms["alarms"]] == stored
    assert [(c["rule"], c["state"], c["id"]) for c in alarms["current"]] == [stored[-1][1:3] + (stored[-1][0],)]
    status, newer, _ = _get(url + f"api/alarms?after={stored[-4][0]}")
    assert [a["id"] for a in newer["alarms"]] == [r[0] for r in stored[-3:]]
    status, newest, _ = _get(url + "api/alarms?limit=2")
    assert [a["id"] for a in newest["alarms"]] == [r[0] for r in stored[-2:]]

    status, events, _ = _get(url + "api/events?run=1")
    stored = _query(store, "SELECT id, kind, frame, detail FROM events WHERE run_id = 1 ORDER BY id")
    assert status == 200 and [(e["id"], e["kind"], e["frame"], e["detail"]) for e in events["events"]] == stored
    assert stored[0][1] == "start" and stored[-1][1] == "stop"


def test_the_page_is_self_contained(server):
    status, page, raw = _get(server.url)
    assert status == 200 and "<title>optivib dashboard</title>" in page and "uPlot" in page
    # no reference to anything outside the page (the inlined scripts aside), and a policy that forbids it
    markup = re.sub(r"<(script|style)>.*?</\1>", "", page, flags=re.S)
    assert re.findall(r"""(?:src|href)\s*=\s*(?!["']?data:)""", markup) == []
    with _OPENER.open(server.url, timeout=10) as r:
        csp = r.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "connect-src 'self'" in csp and "unsafe" not in csp


@pytest.mark.parametrize("path, status, needle", [
    ("api/samples?target=marker&since=abc", 400, "since"),
    ("api/samples?target=marker&since=nan", 400, "since"),
    ("api/samples?target=marker&limit=0", 400, "limit"),
    ("api/samples?target=marker&limit=-5", 400, "limit"),
    ("api/samples?target=marker&limit=1e9", 400, "limit"),
    ("api/samples?run=abc&target=marker", 400, "run"),
    ("api/peaks?run=0&target=marker", 400, "run"),
    ("api/samples", 400, "target"),
    ("api/peaks?run=1", 400, "target"),
    ("api/samples?target=marker&colour=red", 400, "colour"),
    ("api/samples?target=marker&since=1&since=2", 400, "since"),
    ("api/alarms?after=x", 400, "after"),
    ("api/events?limit=99999999", 400, "limit"),
    ("api/targets?run=999", 404, "run 999"),
    ("api/samples?run=999&target=marker", 404, "run 999"),
    ("api/alarms?run=99999999999999999999", 400, "run"),
    ("api/nothing", 404, "/api/runs"),
])
def test_bad_parameters_are_refused_naming_the_parameter(server, path, status, needle):
    code, body, _ = _get(server.url + path)
    assert code == status and set(body) == {"error"} and needle in body["error"], body


@pytest.mark.parametrize("target", ["marker' OR '1'='1", "marker'; DROP TABLE samples; --",
                                    "x' UNION SELECT run_id, source, kind FROM runs --", '" OR 1=1 --', "marker%"])
def test_sql_in_a_target_name_is_only_a_name(server, data, target):
    q = urllib.parse.urlencode({"target": target})
    status, body, _ = _get(server.url + f"api/samples?{q}")
    assert status == 200 and body["target"] == target and body["rows"] == [] and not body["more"], body
    status, body, _ = _get(server.url + f"api/peaks?{q}")
    assert status == 200 and body["target"] == target and body["series"] == {}, body
    assert _query(data["store"], "SELECT COUNT(*) FROM samples")[0][0] == 200


# -- live ---------------------------------------------------------------------------------------------------------

def test_new_rows_arrive_while_the_monitor_writes_and_the_writer_is_never_held_up(data, tmp_path):
    store = tmp_path / "live.sqlite"
    start = time.monotonic()
    monitor = subprocess.Popen([sys.executable, "-m", "optivib.cli.main", "-q", "monitor", str(data["video"]),
                                "--board", "3x3", "--scale", "0.5", "--store", str(store), "--config",
                                str(data["config"]), "--spectrum-window", "2", "--realtime", "--fps", "25"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and monitor.poll() is None:  # the store exists once the run began
            try:
                if _query(store, "SELECT COUNT(*) FROM runs")[0][0]:
                    break
            except sqlite3.Error:
                pass
            time.sleep(0.05)
        with _Served(store) as served:
            got, since, increments, while_running = [], None, 0, 0
            while time.monotonic() < deadline:
                running = monitor.poll() is None
                q = {"target": "marker", **({} if since is None else {"since": since})}
                status, page, _ = _get(served.url + "api/samples?" + urllib.parse.urlencode(q))
                assert status == 200, page
                if page["rows"]:
                    got += page["rows"]
                    since, increments, while_running = page["next_since"], increments + 1, while_running + running
                elif not running:
                    break
                time.sleep(0.2)
            status, alarms, _ = _get(served.url + "api/alarms")
        out, err = monitor.communicate(timeout=30)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait()
    elapsed = time.monotonic() - start
    assert monitor.returncode == 0, err
    rows = _query(store, SAMPLE_SQL, (1, "marker"))
    assert len(rows) == 200 and [tuple(r) for r in got] == rows  # every row once, in order, across the increments
    assert while_running >= 5, (increments, while_running)
    assert len(alarms["alarms"]) == _query(store, "SELECT COUNT(*) FROM alarms")[0][0] > 0
    # 200 frames delivered at 25 frames/s take 8 s (long enough for the server's start on a loaded machine to
    # leave several polls while the monitor writes); a writer held up by the reader would wait for its lock (up
    # to the store's 10 s timeout, then fail): no commit waited that long
    run = _query(store, "SELECT status, stop_reason, latency_max_s FROM runs")[0]
    assert run[:2] == ("stopped", "end of file") and run[2] < 5.0, run
    assert elapsed < 25, elapsed


# -- the token and bad input --------------------------------------------------------------------------------------

def test_a_token_guards_every_request_and_never_shows(data):
    with _Served(data["store"], "--token-env", TOKEN_ENV, env={**os.environ, TOKEN_ENV: TOKEN}) as served:
        for path in ("", "api/runs", "api/samples?target=marker", "api/nothing"):
            sep = "&" if "?" in path else "?"
            refused = [_get(served.url + path),
                       _get(served.url + path, {"Authorization": "Bearer wrong-" + TOKEN}),
                       _get(served.url + path, {"Authorization": "Bearer " + TOKEN[:-1]}),
                       _get(served.url + path, {"Authorization": "Basic " + TOKEN}),
                       _get(served.url + path + sep + "token=" + TOKEN + "x")]
            assert [r[0] for r in refused] == [401] * 5, (path, refused)
            allowed = [_get(served.url + path, {"Authorization": "Bearer " + TOKEN}),
                       _get(served.url + path + sep + "token=" + urllib.parse.quote(TOKEN))]
            assert [r[0] for r in allowed] == [404 if path == "api/nothing" else 200] * 2, (path, allowed)
            assert all(TOKEN.encode() not in r[2] for r in refused + allowed)
        code = served.stop()
    assert code == 0 and served.out[-1] == "stopped\n", served.output()
    assert TOKEN not in served.output() and "Traceback" not in served.output()


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_or_sigterm_stops_cleanly(sig, data):
    with _Served(data["store"]) as served:
        assert _get(served.url + "api/runs")[0] == 200
        start = time.monotonic()
        code = served.stop(getattr(signal, sig))
    assert code == 0 and "".join(served.out).splitlines()[-1] == "stopped" and served.err == [], served.output()
    assert time.monotonic() - start < 5


@pytest.mark.parametrize("case", ["host_without_token", "unset_token_env", "short_token", "missing", "not_a_store",
                                  "port_in_use"])
def test_bad_input_is_one_line_before_anything_listens(case, data, tmp_path, monkeypatch, capsys):
    import optivib.serve._server as server_module

    def must_not_serve(self, sockets=None):
        raise AssertionError("the server started")

    monkeypatch.setattr(server_module._Server, "run", must_not_serve)
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    args, needle = ["serve", str(data["store"])], None
    busy = socket.socket()
    try:
        if case == "host_without_token":
            args, needle = args + ["--host", "0.0.0.0"], "--token-env"
        elif case == "unset_token_env":
            args, needle = args + ["--token-env", TOKEN_ENV], TOKEN_ENV
        elif case == "short_token":
            monkeypatch.setenv(TOKEN_ENV, "short")
            args, needle = args + ["--token-env", TOKEN_ENV], "at least 16"
        elif case == "missing":
            args, needle = ["serve", str(tmp_path / "nope.sqlite")], "no such store"
        elif case == "not_a_store":
            (tmp_path / "notes.sqlite").write_text("not a database\n" * 100)
            args, needle = ["serve", str(tmp_path / "notes.sqlite")], "not an optivib store"
        else:
            busy.bind(("127.0.0.1", 0))
            busy.listen(1)
            args, needle = args + ["--port", str(busy.getsockname()[1])], "cannot listen"
        code = main(args)
    finally:
        busy.close()
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and lines[0].startswith("optivib serve: error: ") and needle in lines[0], err
    assert "serving" not in out


# -- the dashboard in a browser -----------------------------------------------------------------------------------

@needs_chromium
def test_the_dashboard_renders_the_store_in_a_browser(browser_server, data, tmp_path):
    proc = run_chromium(browser_server.url + "?token=" + TOKEN, tmp_path, "--dump-dom")
    dom = proc.stdout
    assert console_messages(proc.stderr, browser_server.url.rstrip("/")) == []
    # the polls ran (with the token in their header: the API refuses them otherwise), without an error
    updates = re.search(r'<body data-updates="(\d+)"', dom)
    assert updates and int(updates.group(1)) >= 2 and 'class="status error"' not in dom
    card = dom[dom.index('data-target="marker"'):dom.index('<section id="alarms"')]
    assert "<h2>marker</h2>" in card and "200 samples stored, 200 valid" in card
    assert card.count('class="uplot') == 2 and card.count("<canvas") == 2  # displacement and frequency trend
    assert re.search(r"<td>dy_mm</td><td class=\"num\">0</td><td class=\"num\">3\.\d+</td>", card)
    alarms = dom[dom.index('<section id="alarms"'):dom.index('<section id="events"')]
    stored = _query(data["store"], "SELECT state FROM alarms")
    assert alarms.count('<tr class="raised">') == stored.count(("raised",)) > 0
    assert alarms.count('<tr class="cleared">') == stored.count(("cleared",)) > 0
    assert alarms.count("<td>tip-high</td>") == len(stored) and 'class="badge raised"' in alarms
    events = dom[dom.index('<section id="events"'):]
    assert all(f"<td>{k}</td>" in events for k in ("start", "tracking", "stop"))
    assert "<dd>stopped (end of file)</dd>" in dom
    assert TOKEN not in dom and TOKEN not in browser_server.output()


@needs_chromium
def test_the_dashboard_screenshot_shows_the_plots(browser_server, tmp_path):
    png = tmp_path / "dashboard.png"
    proc = run_chromium(browser_server.url + "?token=" + TOKEN, tmp_path, "--window-size=1280,900", "--hide-scrollbars",
                     f"--screenshot={png}")
    assert console_messages(proc.stderr, browser_server.url.rstrip("/")) == []
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (900, 1280, 3)
    assert np.unique(img.reshape(-1, 3), axis=0).shape[0] > 200 and img.std() > 20
    # the dx and dy traces are drawn: many pixels of their colours (BGR)
    for bgr in ((180, 119, 31), (40, 39, 214)):
        assert np.all(np.abs(img.astype(int) - bgr) < 40, axis=2).sum() > 1000, bgr
    if os.environ.get("OPTIVIB_SCREENSHOT_OUT"):
        shutil.copyfile(png, os.environ["OPTIVIB_SCREENSHOT_OUT"])
