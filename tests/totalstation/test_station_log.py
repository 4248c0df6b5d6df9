"""record_station / load_station_log / stability control, and ``optivib station`` against the simulator."""

from __future__ import annotations

import csv
import json
import socket
import threading
import time

import numpy as np
import pytest

from optivib import OptivibError
from optivib.totalstation import (ARCSEC_RAD, STATION_COLUMNS, GeoComSimulator, SimScenario, StationLog,
                                  load_station_log, sidecar_path)

RATE = 20.0
PERIOD = 1.0 / RATE

needs_link = pytest.mark.skipif(
    not all(__import__("importlib").util.find_spec(m) for m in ("geocompy", "serial")),
    reason="recording needs geocompy and pyserial (pip install 'optivib[totalstation]')")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _video_offset(sim_t0_s, log) -> float:
    """time_offset_s that puts video t = 0 at simulator time 0 (the scenario's time axis)."""
    return sim_t0_s - log.meta["host_monotonic_start_s"]


# ---------------------------------------------------------------------------------------------- recording
@needs_link
def test_record_rates_turn_tilt_and_distance(tmp_path):
    from optivib.totalstation import connect, record_station

    # the tilt at a 4 Hz compensator update; both events late enough on the simulator's clock that a
    # handshake slowed by a loaded machine (0.54 s seen on 2 busy cores) still starts the log before them
    turn_at, tilt_at = 0.87, 1.0
    sc = SimScenario(hz_rad=6.2831, v_rad=1.52, angle_noise_rad=0.3 * ARCSEC_RAD, turn_at_s=turn_at,
                     turn_hz_rad=20 * ARCSEC_RAD, tilt_noise_rad=0.1 * ARCSEC_RAD, tilt_at_s=tilt_at,
                     tilt_cross_rad=6 * ARCSEC_RAD, slope_distance_m=87.5, distance_noise_m=0.001)
    calls = []
    with GeoComSimulator(sc, seed=5) as sim, connect(sim.address, timeout_s=0.5) as st:
        out = tmp_path / "station.csv"
        summary = record_station(st, out, duration_s=1.2, distance_every_s=0.5,
                                 progress=lambda n, total: calls.append((n, total)))
        sim_t0 = sim.t0_monotonic_s
    assert summary.complete and summary.stopped_by == "duration" and summary.error is None
    rows = _rows(out)
    assert tuple(rows[0]) == STATION_COLUMNS
    ang = [r for r in rows if r["rpc"] == "TMC_GetAngle1"]
    dist = [r for r in rows if r["rpc"] == "TMC_GetSimpleMea"]
    assert abs(len(ang) - 1.2 * RATE) <= 2 and summary.angle_samples == len(ang)
    t = np.array([float(r["t_s"]) for r in ang])
    assert np.median(np.diff(t)) == pytest.approx(PERIOD, abs=0.005)
    assert t[0] >= 0 and t[-1] < 1.2
    assert len(dist) == 3 and float(dist[0]["t_s"]) < PERIOD  # at the start, then every 0.5 s
    assert all(r["cross_tilt_rad"] == "nan" and r["valid"] == "1" for r in dist)
    assert all(r["slope_distance_m"] == "nan" and r["valid"] == "1" and r["rc"] == "0" for r in ang)
    assert calls[-1] == (len(ang), 24) and len(calls) == len(ang)
    assert not list(tmp_path.glob(".*part"))

    meta = json.loads(sidecar_path(out).read_text())
    assert meta["instrument"]["name"] == "MS50" and meta["instrument"]["serial_number"] == 1234567
    assert meta["complete"] is True and meta["utc_start"].endswith("+00:00") and meta["angle_rate_hz"] == RATE

    log = load_station_log(out)
    assert log.complete is True and log.n_rows == len(rows) and log.n_distances == 3
    assert log.angle_rate_hz == pytest.approx(RATE, rel=0.1)
    assert log.distance_m == pytest.approx(87.5, abs=0.005)
    assert 0 < log.sigma_distance_m < 0.005
    assert log.utc[0] < log.utc[-1]

    # video frames at 100 Hz on the simulator's time axis
    tv = np.arange(0.0, 1.2, 0.01)
    stab = log.stability(tv, time_offset_s=_video_offset(sim_t0, log))
    # The recording starts after the connection's handshake, later on the simulator's clock the more
    # loaded the machine: every frame inside the log's span is covered (no gap), none outside it.
    ts = log.t_s[log.angle_mask]
    inside = (stab.log_t_s >= ts[0]) & (stab.log_t_s <= ts[-1])
    assert np.array_equal(stab.covered, inside) and ts[-1] - ts[0] > 1.2 - 3 * PERIOD
    assert stab.t_s[stab.covered][0] < 0.75  # started before the turn and the tilt checked below
    assert abs(stab.first_turned_s - turn_at) <= PERIOD
    assert not stab.turned[tv < turn_at - PERIOD].any()
    late = (tv > turn_at + PERIOD) & stab.covered
    assert late.any() and stab.turned[late].all()
    assert np.nanmax(stab.dhz_rad) / ARCSEC_RAD == pytest.approx(20, abs=2)
    assert abs(stab.first_tilted_s - tilt_at) <= PERIOD
    assert stab.tilted[(tv > tilt_at + PERIOD) & stab.covered].all()
    assert not stab.tilted[tv < tilt_at - PERIOD].any()
    assert not stab.stable[tv > tilt_at + PERIOD].any() and stab.stable[(tv < 0.75) & stab.covered].all()
    # Hz of 6.2831 rad plus 20": across 2 pi, unwrapped
    assert np.nanmax(np.abs(stab.dhz_rad)) < 30 * ARCSEC_RAD


@needs_link
def test_failed_rpcs_mark_rows_invalid_and_recording_goes_on(tmp_path):
    from optivib.totalstation import record_station

    with GeoComSimulator() as sim:
        sim.inject("TMC_GetAngle1", "rc", rc=1290, after=3, count=2)
        sim.inject("TMC_GetAngle1", "garbage", after=8, count=1)
        sim.inject("TMC_GetSimpleMea", "rc", rc=1292)
        out = tmp_path / "s.csv"
        summary = record_station(sim.address, out, duration_s=0.6, timeout_s=0.5)  # connects itself
    assert summary.complete and summary.invalid_rows == 4 and summary.distances == 0
    rows = _rows(out)
    bad = [(r["rpc"], r["rc"], r["valid"], r["hz_rad"]) for r in rows if r["valid"] == "0"]
    assert bad == [("TMC_GetSimpleMea", "1292", "0", bad[0][3]), ("TMC_GetAngle1", "1290", "0", "nan"),
                   ("TMC_GetAngle1", "1290", "0", "nan"), ("TMC_GetAngle1", "3074", "0", "nan")]
    log = load_station_log(out)
    assert log.n_distances == 0
    with pytest.raises(OptivibError, match="no valid slope distance"):
        _ = log.distance_m
    assert np.count_nonzero(log.angle_mask) == summary.angle_samples - 3


@needs_link
@pytest.mark.parametrize("kind", ["silent", "drop"])
def test_silent_or_lost_instrument_keeps_the_rows_marked_incomplete(tmp_path, kind):
    from optivib.totalstation import StationCommError, connect, record_station

    with GeoComSimulator() as sim, connect(sim.address, timeout_s=0.3) as st:
        sim.inject("TMC_GetAngle1", kind, after=6)
        out = tmp_path / "station.csv"
        t = time.monotonic()
        with pytest.raises(StationCommError) as exc:
            record_station(st, out, duration_s=5.0)
        assert time.monotonic() - t < 6 * PERIOD + 0.3 + 0.5
    msg = str(exc.value)
    assert "\n" not in msg and "TMC_GetAngle1" in msg and "incomplete" in msg and str(out) in msg
    rows = _rows(out)
    assert len([r for r in rows if r["rpc"] == "TMC_GetAngle1"]) == 6
    meta = json.loads(sidecar_path(out).read_text())
    assert meta["complete"] is False and meta["stopped_by"] == "error" and "TMC_GetAngle1" in meta["error"]
    assert load_station_log(out).complete is False


@needs_link
def test_stop_event_and_argument_checks(tmp_path):
    from optivib.totalstation import connect, record_station

    with GeoComSimulator() as sim, connect(sim.address, timeout_s=0.5) as st:
        stop = threading.Event()
        threading.Timer(0.3, stop.set).start()
        s = record_station(st, tmp_path / "a.csv", stop_event=stop, distance_at_start=False, angle_rate_hz=50)
        assert s.stopped_by == "stop_event" and 10 <= s.angle_samples <= 20 and s.distances == 0
        with pytest.raises(OptivibError, match="duration_s or stop_event"):
            record_station(st, tmp_path / "b.csv")
        with pytest.raises(OptivibError, match="angle_rate_hz"):
            record_station(st, tmp_path / "b.csv", duration_s=1, angle_rate_hz=0)
        with pytest.raises(OptivibError, match="cannot write"):
            record_station(st, tmp_path / "no" / "b.csv", duration_s=0.1)
    assert not (tmp_path / "b.csv").exists()


# ---------------------------------------------------------------------------------------------- reading
def _write_log(path, rows, header=STATION_COLUMNS):
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
    return path


def _angle_row(t, hz=1.0, v=1.5, cross=0.0, length=0.0, d="nan", rc=0):
    return [f"{t:.6f}", f"2024-05-01T10:00:{t:09.6f}+00:00", hz, v, cross, length, d, rc, int(rc == 0),
            "TMC_GetAngle1"]


def test_load_synthetic_log_and_stability_semantics(tmp_path):
    t = np.arange(0, 2.0, 0.05)
    hz = np.where(t >= 1.0, 1.0 + 10 * ARCSEC_RAD, 1.0)
    rows = [_angle_row(tk, hz=hk) for tk, hk in zip(t, hz)]
    rows.insert(0, _angle_row(0.0, d=100.0, cross="nan", length="nan"))
    rows[10] = _angle_row(t[9], rc=1290, hz="nan")  # an invalid sample: ignored
    path = _write_log(tmp_path / "station.csv", rows)
    log = load_station_log(path)
    assert isinstance(log, StationLog) and log.complete is None and log.meta == {}
    assert log.distance_m == 100.0
    assert log.sigma_distance_m == pytest.approx(0.002 + 2e-6 * 100.0)  # one distance: the spec
    st = log.stability([-0.5, 0.5, 0.99, 1.0, 1.5, 1.95, 3.0])
    assert st.covered.tolist() == [False, True, True, True, True, True, False]
    assert st.turned.tolist() == [False, False, True, True, True, True, False]
    assert np.isnan(st.dhz_rad[0]) and st.dhz_rad[4] / ARCSEC_RAD == pytest.approx(10)
    # the video starts 0.6 s into the log
    st = log.stability([0.0, 0.5], time_offset_s=0.6)
    assert st.log_t_s.tolist() == pytest.approx([0.6, 1.1]) and st.turned.tolist() == [False, True]
    # a higher threshold: no turn
    assert not log.stability([1.5], turn_threshold_arcsec=15).turned.any()
    # a gap longer than max_gap_s is not covered
    assert not log.stability([0.47], max_gap_s=0.05).covered.any()
    assert log.stability([0.47]).covered.all()
    with pytest.raises(OptivibError, match="turn_threshold_arcsec"):
        log.stability([0.0], turn_threshold_arcsec=-1)
    with pytest.raises(OptivibError, match="t_s"):
        log.stability([np.nan])


@pytest.mark.parametrize("content, expected", [
    ("", "empty file"),
    (",".join(STATION_COLUMNS) + "\n", "no data rows"),
    ("t_s,utc,hz_rad\n0,2024-05-01T10:00:00+00:00,1\n",
     "missing columns v_rad, cross_tilt_rad, length_tilt_rad, slope_distance_m, rc, valid"),
    (",".join(STATION_COLUMNS) + "\n0.0,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,0,1,TMC_GetAngle1\n"
     "0.05,2024-05-01T10:00:00.05+00:00,abc,1.5,0,0,nan,0,1,TMC_GetAngle1\n",
     "row 2 (line 3), column hz_rad: expected a number (or nan), got 'abc'"),
    (",".join(STATION_COLUMNS) + "\nx,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,0,1,TMC_GetAngle1\n",
     "row 1 (line 2), column t_s: expected a time in s, got 'x'"),
    (",".join(STATION_COLUMNS) + "\n1,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,0,1,a\n"
     "0.5,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,0,1,a\n", "row 2 (line 3), column t_s: 0.5 is earlier"),
    (",".join(STATION_COLUMNS) + "\n0,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,0,yes,a\n",
     "row 1 (line 2), column valid: expected 0 or 1, got 'yes'"),
    (",".join(STATION_COLUMNS) + "\n0,2024-05-01T10:00:00+00:00,1,1.5,0,0,nan,1.5,1,a\n",
     "row 1 (line 2), column rc: expected an integer"),
    (",".join(STATION_COLUMNS) + "\n0,yesterday,1,1.5,0,0,nan,0,1,a\n",
     "row 1 (line 2), column utc: expected an ISO 8601 time, got 'yesterday'"),
    (",".join(STATION_COLUMNS) + "\n0,2024-05-01T10:00:00+00:00,1,1.5\n", "row 1 (line 2): 4 fields, expected 10"),
])
def test_bad_files_are_one_line_errors(tmp_path, content, expected):
    path = tmp_path / "station.csv"
    path.write_text(content)
    with pytest.raises(OptivibError) as exc:
        load_station_log(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ") and expected in msg


def test_missing_file_broken_sidecar_and_no_angles(tmp_path):
    with pytest.raises(OptivibError, match="no such file"):
        load_station_log(tmp_path / "nope.csv")
    path = _write_log(tmp_path / "station.csv", [_angle_row(0.0, d=50.0, cross="nan", length="nan")])
    log = load_station_log(path)
    with pytest.raises(OptivibError, match="no valid angle samples"):
        log.stability([0.0])
    (tmp_path / "station.json").write_text("{not json")
    with pytest.raises(OptivibError, match=r"station\.json: broken sidecar of station\.csv"):
        load_station_log(path)


# ---------------------------------------------------------------------------------------------- CLI
def _run(args, capsys):
    from optivib.cli.main import main

    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@needs_link
def test_cli_record_against_the_simulator(tmp_path, capsys):
    out = tmp_path / "station.csv"
    with GeoComSimulator(SimScenario(slope_distance_m=33.3)) as sim:
        code, stdout, err = _run(["-q", "station", "record", sim.address, "--duration", "0.5", "--rate", "10",
                                  "-o", str(out)], capsys)
    assert code == 0, err
    assert "angle samples" in stdout and "33.3000 m" in stdout and "MS50 #1234567" in stdout
    log = load_station_log(out)
    assert abs(np.count_nonzero(log.angle_mask) - 5) <= 1 and log.meta["angle_rate_hz"] == 10


@needs_link
def test_cli_record_errors_exit_1_with_one_line(tmp_path, capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    out = tmp_path / "station.csv"
    code, _, err = _run(["station", "record", f"socket://127.0.0.1:{port}", "--duration", "1", "-o", str(out)],
                        capsys)
    assert code == 1 and err.count("\n") == 1
    assert err.startswith(f"optivib station: error: socket://127.0.0.1:{port}: cannot connect")
    assert not out.exists()

    code, _, err = _run(["station", "record", "socket://127.0.0.1:1", "--rate", "-5", "-o", str(out)], capsys)
    assert code == 1 and err.strip() == "optivib station: error: --rate -5.0: expected a positive rate in Hz"

    with GeoComSimulator() as sim:
        sim.inject("TMC_GetAngle1", "silent", after=3)
        code, _, err = _run(["-q", "station", "record", sim.address, "--duration", "3", "--timeout", "0.3",
                             "-o", str(out)], capsys)
    assert code == 1 and err.count("\n") == 1
    assert "no reply to TMC_GetAngle1 within 0.3 s" in err and "incomplete" in err
    assert load_station_log(out).complete is False


def test_cli_simulate_prints_its_address(capsys):
    code, stdout, err = _run(["station", "simulate", "--duration", "0.2", "--turn-at", "1", "--fail",
                              "TMC_GetSimpleMea:rc:1292"], capsys)
    assert code == 0, err
    assert "serving socket://127.0.0.1:" in stdout and "simulator stopped" in stdout
    code, _, err = _run(["station", "simulate", "--fail", "TMC_GetAngle1:boom"], capsys)
    assert code == 1 and "--fail 'TMC_GetAngle1:boom': expected" in err


def test_station_command_is_listed(capsys):
    code, stdout, _ = _run(["--help"], capsys)
    assert code == 0 and "station" in stdout
    code, stdout, _ = _run(["station", "--help"], capsys)
    assert code == 0 and "record" in stdout and "simulate" in stdout
