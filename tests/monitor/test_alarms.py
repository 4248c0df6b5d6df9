"""Alarm rules, the engine's hold/hysteresis semantics, and the sinks (real HTTP server, real command)."""

from __future__ import annotations

import http.server
import json
import logging
import math
import socket
import sys
import threading
import time

import numpy as np
import pytest

from optivib._errors import OptivibError
from optivib.monitor._alarms import (
    AlarmChange,
    AlarmEngine,
    CommandSink,
    CommandSinkSpec,
    LogSink,
    LogSinkSpec,
    LostRule,
    PeakShiftRule,
    ThresholdRule,
    WebhookSink,
    WebhookSinkSpec,
    dispatch,
    make_sinks,
    parse_alarms,
    parse_sinks,
    redact_url,
)

FS_HZ = 100.0
DT_S = 1.0 / FS_HZ


def _feed(engine, t_s, values, column="dy_mm", valid=None, target="marker"):
    changes = []
    for i, (t, v) in enumerate(zip(t_s, values)):
        ok = True if valid is None else bool(valid[i])
        changes += engine.update(target, float(t), 1.7e9 + float(t), {column: float(v)}, ok)
    return changes


def _rule(**kw):
    (rule,) = parse_alarms([{"name": "r", "target": "marker", **kw}], "test.yaml")
    return rule


# ---------------------------------------------------------------------------------------------------------------------
# threshold rules


def test_threshold_hold_and_hysteresis_on_a_sine():
    hold_s = 0.05
    engine = AlarmEngine([_rule(column="dy_mm", above=5.0, hold_s=hold_s, clear_below=4.0)])
    n_periods = 3
    t = np.arange(int(n_periods * FS_HZ)) * DT_S
    changes = _feed(engine, t, 6.0 * np.sin(2 * np.pi * t))

    assert [c.state for c in changes] == ["raised", "cleared"] * n_periods
    t_up = math.asin(5.0 / 6.0) / (2 * np.pi)                   # crossing of 5 on the rising flank
    t_down = (math.pi - math.asin(4.0 / 6.0)) / (2 * np.pi)     # crossing of 4 on the falling flank
    for k in range(n_periods):
        raised, cleared = changes[2 * k], changes[2 * k + 1]
        expected_raise = k + t_up + hold_s
        assert expected_raise - 1e-9 <= raised.t_s <= expected_raise + DT_S + 1e-9
        assert k + t_down - 1e-9 <= cleared.t_s <= k + t_down + DT_S + 1e-9
        assert raised.value > 5.0 and raised.threshold == 5.0
        assert cleared.value < 4.0 and cleared.threshold == 4.0
        assert raised.kind == "threshold" and raised.rule == "r" and raised.target == "marker"
        assert "r raised: marker dy_mm" in raised.message and "(held 0.05 s)" in raised.message
        assert raised.t_utc == pytest.approx(1.7e9 + raised.t_s)
    assert engine.active() == ()


def test_threshold_hold_longer_than_the_excursion_never_raises():
    # the sine stays above 5 for 0.186 s per period
    engine = AlarmEngine([_rule(column="dy_mm", above=5.0, hold_s=0.25, clear_below=4.0)])
    t = np.arange(300) * DT_S
    assert _feed(engine, t, 6.0 * np.sin(2 * np.pi * t)) == []


def test_hysteresis_one_alarm_for_a_signal_hovering_around_the_threshold():
    t = np.arange(200) * DT_S
    hovering = 5.0 + 0.8 * np.sin(2 * np.pi * 10.0 * t)   # 4.2 .. 5.8, crosses 5 forty times
    with_hysteresis = AlarmEngine([_rule(column="dy_mm", above=5.0, clear_below=4.0)])
    changes = _feed(with_hysteresis, t, hovering)
    assert [c.state for c in changes] == ["raised"]
    assert with_hysteresis.active() == ("r",)
    without = AlarmEngine([_rule(column="dy_mm", above=5.0)])   # clear_below defaults to above
    assert len(_feed(without, t, hovering)) > 20


def test_below_rule_mirrors_above():
    engine = AlarmEngine([_rule(column="dy_mm", below=-5.0, clear_above=-4.0, hold_s=0.05)])
    t = np.arange(200) * DT_S
    changes = _feed(engine, t, -6.0 * np.sin(2 * np.pi * t))
    assert [c.state for c in changes] == ["raised", "cleared"] * 2
    t_up = math.asin(5.0 / 6.0) / (2 * np.pi)
    assert t_up + 0.05 - 1e-9 <= changes[0].t_s <= t_up + 0.05 + DT_S + 1e-9
    assert changes[0].value < -5.0 and changes[0].threshold == -5.0 and "< -5" in changes[0].message
    assert changes[1].value > -4.0 and changes[1].threshold == -4.0 and "> -4" in changes[1].message


def test_nan_missing_or_invalid_samples_neither_raise_nor_clear_and_reset_a_hold():
    engine = AlarmEngine([_rule(column="dy_mm", above=5.0, hold_s=0.05, clear_below=4.0)])
    # 4 samples above (0.03 s), NaN, 4 samples above: the hold restarts, never reached
    values = [6.0] * 4 + [math.nan] + [6.0] * 4
    assert _feed(engine, np.arange(9) * DT_S, values) == []
    assert _feed(engine, [0.5], [0.0]) == []          # below: the pending hold ends
    # a missing column and an invalid sample reset it too
    t0 = 1.0
    for i in range(4):
        assert engine.update("marker", t0 + i * DT_S, 0.0, {"dy_mm": 6.0}, True) == []
    assert engine.update("marker", t0 + 4 * DT_S, 0.0, {"dx_mm": 6.0}, True) == []
    for i in range(5, 9):
        assert engine.update("marker", t0 + i * DT_S, 0.0, {"dy_mm": 6.0}, True) == []
    assert engine.update("marker", t0 + 9 * DT_S, 0.0, {"dy_mm": 6.0}, False) == []
    # now raise it (6 samples = 0.05 s held), then NaN / invalid / low values while invalid do not clear
    t1 = 2.0
    changes = _feed(engine, t1 + np.arange(6) * DT_S, [6.0] * 6)
    assert [c.state for c in changes] == ["raised"]
    t2 = t1 + 0.1 + np.arange(50) * DT_S
    assert _feed(engine, t2, np.full(50, math.nan)) == []
    assert _feed(engine, t2 + 1.0, np.zeros(50), valid=np.zeros(50, bool)) == []
    assert engine.active() == ("r",)
    assert [c.state for c in _feed(engine, [4.0], [0.0])] == ["cleared"]


def test_clear_hold_and_other_targets():
    engine = AlarmEngine([_rule(column="dy_mm", above=5.0, clear_hold_s=0.1)])
    assert [c.state for c in _feed(engine, [0.0], [6.0])] == ["raised"]
    assert _feed(engine, [0.0], [9.0], target="other") == []          # other target: no rules
    t = 0.01 + np.arange(10) * DT_S                                    # 0.09 s below: not yet
    assert _feed(engine, t, np.zeros(10)) == []
    changes = _feed(engine, [0.11], [0.0])
    assert [c.state for c in changes] == ["cleared"] and "(held 0.1 s)" in changes[0].message


# ---------------------------------------------------------------------------------------------------------------------
# lost rule


def test_lost_raises_after_invalid_for_s_since_the_last_valid_sample_and_clears_on_the_next_valid():
    engine = AlarmEngine([_rule(invalid_for_s=0.5)])
    t = np.arange(300) * DT_S
    valid = np.ones(t.size, bool)
    valid[50:60] = False        # 0.1 s gap: too short
    valid[101:200] = False      # last valid sample at t = 1.00
    changes = _feed(engine, t, np.zeros(t.size), valid=valid)
    assert [c.state for c in changes] == ["raised", "cleared"]
    raised, cleared = changes
    assert raised.t_s == pytest.approx(1.5) and raised.value == pytest.approx(0.5)
    assert raised.threshold == 0.5 and raised.kind == "lost"
    assert cleared.t_s == pytest.approx(2.0) and cleared.value == pytest.approx(1.0)
    # no valid sample at all: counted from the first sample fed
    engine = AlarmEngine([LostRule("lost", "marker", 0.2)])
    changes = _feed(engine, 10.0 + t[:30], np.zeros(30), valid=np.zeros(30, bool))
    assert len(changes) == 1 and changes[0].t_s == pytest.approx(10.2)


# ---------------------------------------------------------------------------------------------------------------------
# peak shift


def test_peak_shift_raises_beyond_the_percentage_clears_when_back_ignores_peaks_outside_the_band():
    engine = AlarmEngine([_rule(peak_near_hz=3.2, shift_pct_above=5, column="dy_mm")])

    def peaks(f_hz, column="dy_mm"):
        return engine.update_peaks("marker", 10.0, 1.7e9, f_hz, column)

    assert peaks([1.0, 3.25, 7.0]) == []                 # 1.6 %: fine
    assert peaks([2.0, 4.5]) == []                       # nothing within +-20 %: no change
    assert peaks([3.5], column="dy_px") == []            # another series: not this rule
    (raised,) = peaks([1.0, 3.5, 7.0])                   # 9.4 %
    assert raised.state == "raised" and raised.value == pytest.approx(3.5)
    assert raised.threshold == pytest.approx(3.36) and raised.kind == "peak_shift"
    assert peaks([3.45]) == []                           # still shifted: no second raise
    assert peaks([4.5, math.nan]) == []                  # out of band / NaN: ignored, stays raised
    assert engine.active() == ("r",)
    (cleared,) = peaks([2.0, 3.22, 4.5])
    assert cleared.state == "cleared" and cleared.value == pytest.approx(3.22)
    (down,) = peaks([2.9])                               # -9.4 %
    assert down.state == "raised" and down.threshold == pytest.approx(3.04)


def test_peak_shift_nearest_peak_in_band_counts_and_missing_is_alarm():
    engine = AlarmEngine([PeakShiftRule("mode", "marker", 3.2, 5.0, missing_is_alarm=True)])
    # 3.3 Hz is nearest to 3.2 (3.1 %), 3.7 Hz (15.6 %) is in band but farther
    assert engine.update_peaks("marker", 1.0, 0.0, [3.7, 3.3], "dy_px") == []
    (missing,) = engine.update_peaks("marker", 2.0, 0.0, [1.0], "dy_px")
    assert missing.state == "raised" and math.isnan(missing.value)
    assert engine.update_peaks("marker", 3.0, 0.0, [], "dy_px") == []
    (cleared,) = engine.update_peaks("marker", 4.0, 0.0, [3.2], "dy_px")
    assert cleared.state == "cleared"


# ---------------------------------------------------------------------------------------------------------------------
# parsing


def test_parse_the_documented_example():
    rules = parse_alarms([
        {"name": "tip-high", "target": "marker", "column": "dy_mm", "above": 5.0, "hold_s": 0.2, "clear_below": 4.0},
        {"name": "tip-low", "target": "marker", "column": "dy_mm", "below": -5.0, "clear_above": -4.0},
        {"name": "mode-shift", "target": "marker", "peak_near_hz": 3.2, "shift_pct_above": 5},
        {"name": "lost", "target": "marker", "invalid_for_s": 2},
    ], "monitor.yaml")
    assert rules == (
        ThresholdRule("tip-high", "marker", "dy_mm", "above", 5.0, 4.0, 0.2, 0.0),
        ThresholdRule("tip-low", "marker", "dy_mm", "below", -5.0, -4.0, 0.0, 0.0),
        PeakShiftRule("mode-shift", "marker", 3.2, 5.0, 20.0, "dy_px", False),
        LostRule("lost", "marker", 2.0),
    )
    assert parse_alarms(None, "monitor.yaml") == ()
    assert _rule(column="dy_mm", below=-1).clear_level == -1.0


_OK = {"name": "ok", "target": "marker", "invalid_for_s": 1}


@pytest.mark.parametrize("item, key", [
    ({"name": "a", "target": "m", "column": "dy_mm", "above": 5, "hold": 0.1}, "hold"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": 5, "below": -5}, "below"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": 5, "clear_below": 6}, "clear_below"),
    ({"name": "a", "target": "m", "column": "dy_mm", "below": -5, "clear_above": -6}, "clear_above"),
    ({"name": "a", "target": "m", "column": "dy_mm", "below": -5, "clear_below": -6}, "clear_below"),
    ({"name": "ok", "target": "m", "invalid_for_s": 2}, "name"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": True}, "above"),
    ({"name": "a", "target": "m", "invalid_for_s": False}, "invalid_for_s"),
    ({"name": "a", "column": "dy_mm", "above": 5}, "target"),
    ({"target": "m", "invalid_for_s": 2}, "name"),
    ({"name": "", "target": "m", "invalid_for_s": 2}, "name"),
    ({"name": "a", "target": "m", "above": 5}, "column"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": "5"}, "above"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": 5, "hold_s": -1}, "hold_s"),
    ({"name": "a", "target": "m", "column": "dy_mm", "above": 5, "invalid_for_s": 2}, "invalid_for_s"),
    ({"name": "a", "target": "m", "invalid_for_s": 2, "hold_s": 1}, "hold_s"),
    ({"name": "a", "target": "m"}, "above"),
    ({"name": "a", "target": "m", "peak_near_hz": 0, "shift_pct_above": 5}, "peak_near_hz"),
    ({"name": "a", "target": "m", "peak_near_hz": 3.2}, "shift_pct_above"),
    ({"name": "a", "target": "m", "peak_near_hz": 3.2, "shift_pct_above": 30}, "search_pct"),
    ({"name": "a", "target": "m", "peak_near_hz": 3.2, "shift_pct_above": 5, "missing_is_alarm": 1},
     "missing_is_alarm"),
    ("lost", "alarms[1]"),
])
def test_parse_errors_are_one_line_and_name_the_key_and_the_rule(item, key):
    with pytest.raises(OptivibError) as info:
        parse_alarms([_OK, item], "monitor.yaml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("monitor.yaml: alarms[1]")
    assert key in message
    if isinstance(item, dict) and item.get("name"):
        assert f"alarms[1] ({item['name']}):" in message


def test_parse_rejects_a_list_that_is_not_a_list():
    with pytest.raises(OptivibError, match=r"^monitor\.yaml: alarms: expected a list"):
        parse_alarms({"name": "a"}, "monitor.yaml")


def test_parse_sinks_and_make_sinks(monkeypatch):
    specs = parse_sinks([{"log": True}, {"log": False},
                         {"webhook": {"url": "http://127.0.0.1:9/hook", "token_env": "HOOK_TOKEN"}},
                         {"command": ["notify-send", "alarm"]},
                         {"webhook": "https://example.org/x"}], "monitor.yaml")
    assert specs == [LogSinkSpec(), WebhookSinkSpec("http://127.0.0.1:9/hook", "HOOK_TOKEN"),
                     CommandSinkSpec(("notify-send", "alarm")), WebhookSinkSpec("https://example.org/x")]
    assert parse_sinks(None, "monitor.yaml") == []
    for bad, key in [([{"email": "x"}], "email"),
                     ([{"webhook": {"url": "http://h/x", "token": "T"}}], "token"),
                     ([{"webhook": {"url": "ftp://h/x?key=secret"}}], "url"),
                     ([{"webhook": {"url": "http://h/x", "max_attempts": 0}}], "max_attempts"),
                     ([{"command": []}], "argv"),
                     ([{"log": "yes"}], "log")]:
        with pytest.raises(OptivibError) as info:
            parse_sinks(bad, "monitor.yaml")
        message = str(info.value)
        assert message.startswith("monitor.yaml: sinks[0]") and key in message and "\n" not in message
        assert "secret" not in message
    # the token is read when the sinks are built, not when the config is parsed
    monkeypatch.delenv("HOOK_TOKEN", raising=False)
    with pytest.raises(OptivibError, match="token_env 'HOOK_TOKEN'"):
        make_sinks(specs, logging.getLogger("test"))
    monkeypatch.setenv("HOOK_TOKEN", "t0ken")
    sinks = make_sinks(specs[:2], logging.getLogger("test"))
    try:
        assert [type(s) for s in sinks] == [LogSink, WebhookSink]
    finally:
        for s in sinks:
            s.close(timeout_s=1.0)


def test_redact_url():
    assert redact_url("rtsp://user:pw@host:554/stream?token=abc") == "rtsp://host:554/stream"
    assert redact_url("http://host/hook?key=1#x") == "http://host/hook"
    assert redact_url("http://host:80/") == "http://host:80/"
    assert redact_url("clip.mp4") == "clip.mp4"


# ---------------------------------------------------------------------------------------------------------------------
# sinks


def _change(rule="tip-high", state="raised", value=5.3):
    return AlarmChange(t_s=1.25, t_utc=1.7e9, target="marker", rule=rule, kind="threshold", state=state,
                       value=value, threshold=5.0, message=f"{rule} {state}: marker dy_mm {value:g} > 5")


def _wait_for(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def no_proxy(monkeypatch):
    for name in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def flaky_server():
    """A real HTTP server on 127.0.0.1 answering 503 to the first 2 POSTs, then 200; records each request."""
    requests = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802
            body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            requests.append((time.monotonic(), self.path, dict(self.headers), body))
            self.send_response(503 if len(requests) <= 2 else 200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", requests
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5.0)


def _dispatch_time_s(changes, sinks) -> float:
    """Run :func:`dispatch` in a thread; its duration, s (fails after 2 s instead of hanging if it blocks)."""
    elapsed = []

    def run():
        t0 = time.perf_counter()
        dispatch(changes, sinks)
        elapsed.append(time.perf_counter() - t0)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(2.0)
    assert elapsed, "dispatch blocked"
    return elapsed[0]


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_webhook_retries_with_backoff_and_delivers_once(flaky_server, monkeypatch, no_proxy):
    url, requests = flaky_server
    monkeypatch.setenv("HOOK_TOKEN", "s3cr3t-t0ken")
    sink = WebhookSink(url + "/hook?key=abc", token_env="HOOK_TOKEN", timeout_s=2.0, backoff_s=(0.05, 0.1),
                       max_attempts=4)
    try:
        dispatch([_change()], [sink])
        assert _wait_for(lambda: sink.sent == 1)
    finally:
        sink.close(timeout_s=5.0)
    assert (sink.sent, sink.failed, sink.dropped) == (1, 0, 0)
    assert len(requests) == 3                                # 503, 503, 200: accepted exactly once
    gaps = np.diff([r[0] for r in requests])
    assert 0.05 - 0.01 <= gaps[0] < 0.05 + 1.0
    assert 0.1 - 0.01 <= gaps[1] < 0.1 + 1.0
    t, path, headers, body = requests[-1]
    assert path == "/hook?key=abc"
    assert headers["Authorization"] == "Bearer s3cr3t-t0ken"
    assert headers["Content-Type"] == "application/json"
    payload = json.loads(body)
    assert payload == {"t_s": 1.25, "t_utc": 1.7e9, "target": "marker", "rule": "tip-high", "kind": "threshold",
                       "state": "raised", "value": 5.3, "threshold": 5.0,
                       "message": "tip-high raised: marker dy_mm 5.3 > 5", "source": "optivib"}


def test_webhook_nan_is_sent_as_null_and_userinfo_as_basic_auth(flaky_server, no_proxy):
    url, requests = flaky_server
    sink = WebhookSink(url.replace("http://", "http://ops:pw@") + "/h", backoff_s=(0.01,), max_attempts=3,
                       timeout_s=2.0)
    try:
        sink.send(_change(value=math.nan))
        assert _wait_for(lambda: sink.sent == 1)
    finally:
        sink.close(timeout_s=5.0)
    _, _, headers, body = requests[-1]
    assert json.loads(body)["value"] is None
    assert headers["Authorization"] == "Basic b3BzOnB3"       # base64("ops:pw")
    assert repr(sink) == f"WebhookSink('{url}/h')"


def test_webhook_down_counts_failed_never_blocks_and_never_logs_secrets(monkeypatch, caplog, no_proxy):
    caplog.set_level(logging.DEBUG)
    monkeypatch.setenv("HOOK_TOKEN", "s3cr3t-t0ken")
    url = f"http://ops:pa55word@127.0.0.1:{_closed_port()}/hook?key=query-secret"
    with pytest.raises(OptivibError) as info:     # user:password and a token: ambiguous
        WebhookSink(url, token_env="HOOK_TOKEN")
    assert "pa55word" not in str(info.value) and "query-secret" not in str(info.value)
    url = url.replace("ops:pa55word@", "")
    sink = WebhookSink(url, token_env="HOOK_TOKEN", timeout_s=1.0, backoff_s=(0.2, 0.4), max_attempts=3)
    try:
        # a sink that blocked would take the two changes' back-off, 2 x 0.6 s; a queue hand-off takes ~0.1 ms
        # (0.3 s: room for a loaded machine's thread scheduling)
        assert _dispatch_time_s([_change("a"), _change("a", "cleared")], [sink]) < 0.3
        assert _wait_for(lambda: sink.failed == 2)
    finally:
        sink.close(timeout_s=5.0)
    assert (sink.sent, sink.failed, sink.dropped) == (0, 2, 0)
    gave_up = [r for r in caplog.records if "gave up" in r.getMessage()]
    assert len(gave_up) == 2 and "after 3 attempts" in gave_up[0].getMessage()
    assert "127.0.0.1" in gave_up[0].getMessage()
    assert "s3cr3t-t0ken" not in caplog.text and "query-secret" not in caplog.text and "key=" not in caplog.text


def test_webhook_full_queue_drops_and_close_is_bounded(monkeypatch, caplog, no_proxy):
    caplog.set_level(logging.DEBUG)
    url = f"http://127.0.0.1:{_closed_port()}/hook"
    sink = WebhookSink(url, timeout_s=1.0, max_queue=2, backoff_s=(30.0,), max_attempts=5)
    assert _dispatch_time_s([_change(f"r{i}") for i in range(20)], [sink]) < 0.3  # blocking: >= 30 s
    assert sink.dropped >= 20 - 3                    # 1 in progress, 2 queued
    t0 = time.perf_counter()
    sink.close(timeout_s=0.3)                        # stuck in a 30 s back-off: gives up after 0.3 s
    assert time.perf_counter() - t0 < 1.5
    assert _wait_for(lambda: sink.sent + sink.failed + sink.dropped == 20)
    assert sink.sent == 0
    assert "close timed out" in caplog.text
    sink.send(_change())                            # after close: dropped, not raised
    assert sink.sent + sink.failed + sink.dropped == 21


def test_command_sink_runs_the_command_with_the_change_in_its_environment(tmp_path):
    out = tmp_path / "alarms.txt"
    script = ("import os, sys; open(sys.argv[1], 'a').write(' '.join(os.environ['OPTIVIB_ALARM_' + k] for k in "
              "('RULE', 'STATE', 'TARGET', 'VALUE', 'THRESHOLD', 'T_UTC')) + '\\n')")
    sink = CommandSink([sys.executable, "-c", script, str(out)], timeout_s=20.0)
    try:
        dispatch([_change("tip-high"), _change("tip-high", "cleared", 3.9), _change("lost")], [sink])
    finally:
        sink.close(timeout_s=30.0)
    assert (sink.sent, sink.failed, sink.dropped) == (3, 0, 0)
    lines = out.read_text().splitlines()
    assert lines == ["tip-high raised marker 5.3 5 1700000000.000000",
                     "tip-high cleared marker 3.9 5 1700000000.000000",
                     "lost raised marker 5.3 5 1700000000.000000"]


def test_command_sink_failures_are_counted_and_logged_not_raised(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    failing = CommandSink([sys.executable, "-c", "import sys; sys.exit('boom')"], timeout_s=20.0)
    missing = CommandSink([str(tmp_path / "no-such-program")], timeout_s=20.0)
    slow = CommandSink([sys.executable, "-c", "import time; time.sleep(30)"], timeout_s=0.5)
    sinks = [failing, missing, slow]
    try:
        dispatch([_change()], sinks)
    finally:
        for s in sinks:
            s.close(timeout_s=30.0)
    assert [(s.sent, s.failed) for s in sinks] == [(0, 1), (0, 1), (0, 1)]
    assert "exit status 1: boom" in caplog.text
    assert "cannot run" in caplog.text
    assert "killed after 0.5 s" in caplog.text


def test_log_sink_levels(caplog):
    caplog.set_level(logging.DEBUG, logger="alarms-test")
    dispatch([_change(), _change(state="cleared")], [LogSink(logging.getLogger("alarms-test"))])
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.WARNING, "alarm tip-high raised: marker dy_mm 5.3 > 5"),
        (logging.INFO, "alarm tip-high cleared: marker dy_mm 5.3 > 5"),
    ]


def test_dispatch_survives_a_broken_sink(caplog):
    class Broken:
        def send(self, change):
            raise RuntimeError("boom")

    got = []

    class Recorder:
        def send(self, change):
            got.append(change.rule)

    dispatch([_change("a"), _change("b")], [Broken(), Recorder()])
    assert got == ["a", "b"]
    assert "Broken failed on a raised" in caplog.text
