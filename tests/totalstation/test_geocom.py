"""GeoCOM round trips through geocompy + pyserial against the simulator (loopback TCP and a pty)."""

from __future__ import annotations

import math
import socket
import time

import pytest

pytest.importorskip("geocompy", reason="the total-station link needs geocompy (pip install 'optivib[totalstation]')")
pytest.importorskip("serial", reason="the total-station link needs pyserial (pip install 'optivib[totalstation]')")

from optivib import OptivibError  # noqa: E402
from optivib.totalstation import (ARCSEC_RAD, GeoComSimulator, SimScenario, StationCommError,  # noqa: E402
                                  StationTimeoutError, connect)

SCENARIO = SimScenario(hz_rad=5.123456789012345, v_rad=1.4321, angle_noise_rad=0.5 * ARCSEC_RAD,
                       cross_tilt_rad=3.2e-5, length_tilt_rad=-1.7e-5, tilt_noise_rad=0.2 * ARCSEC_RAD,
                       slope_distance_m=123.4567, distance_noise_m=0.0005)


def _tol(prec: int) -> float:
    """Half a unit of the last printed decimal (plus rounding of the float itself)."""
    return 0.5 * 10.0 ** -prec + 1e-15


@pytest.fixture
def sim():
    with GeoComSimulator(SCENARIO, seed=3) as s:
        yield s


@pytest.fixture
def station(sim):
    with connect(sim.address, timeout_s=0.5) as st:
        yield st


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def _check_round_trip(sim, st):
    info = st.info
    assert (info.name, info.serial_number) == ("MS50", 1234567)
    assert info.firmware_version == "5.60.0" and info.geocom_version == "1.50.0" and info.double_precision == 15
    tol = _tol(15)
    for _ in range(5):
        r = st.read_angles()
        sent = sim.replies[-1]
        assert sent.rpc == 2003 and sent.rc == 0
        hz, v, acc, _, cross, length, acc_inc, _, face = sent.values
        assert r.valid and r.rc == 0 and r.rpc == "TMC_GetAngle1"
        assert abs(r.hz_rad - hz) <= tol and abs(r.v_rad - v) <= tol
        assert abs(r.cross_tilt_rad - cross) <= tol and abs(r.length_tilt_rad - length) <= tol
        assert abs(r.angle_accuracy_rad - ARCSEC_RAD) <= tol and abs(r.tilt_accuracy_rad - 0.5 * ARCSEC_RAD) <= tol
        assert r.face == 1 and face == 0
        # the scripted state, within the noise
        assert abs(r.hz_rad - SCENARIO.hz_rad) < 5 * ARCSEC_RAD and abs(r.v_rad - SCENARIO.v_rad) < 5 * ARCSEC_RAD
        assert abs(r.cross_tilt_rad - 3.2e-5) < 2 * ARCSEC_RAD
        assert tuple(r) == (r.hz_rad, r.v_rad, r.cross_tilt_rad, r.length_tilt_rad)
    d = st.measure_distance(wait_s=1.0)
    sent = sim.replies[-1]
    assert sent.rpc == 2108 and sim.replies[-2].rpc == 2008
    assert d.valid and abs(d.slope_distance_m - sent.values[2]) <= tol * 1000
    assert abs(float(d) - 123.4567) < 0.003
    assert d.t_s > r.t_s and d.utc > r.utc


def test_tcp_round_trip_equals_simulator_state(sim, station):
    assert sim.address.startswith("socket://127.0.0.1:")
    _check_round_trip(sim, station)
    assert 0 < station.ping() < 0.5
    assert "MS50" in repr(station)


def test_pty_round_trip_through_pyserial():
    try:
        sim = GeoComSimulator(SCENARIO, tcp=False, pty=True, seed=1).start()
    except OptivibError as exc:
        pytest.skip(f"no pseudo-terminal available here ({exc})")
    try:
        assert sim.address == sim.pty_path and sim.pty_path.startswith("/dev/")
        with connect(sim.pty_path, timeout_s=0.5, baudrate=115200) as st:
            _check_round_trip(sim, st)
        with connect(sim.pty_path, timeout_s=0.5) as st:  # the line survives a client leaving
            assert st.read_angles().valid
    finally:
        sim.stop()


def test_values_have_the_printed_double_precision():
    sc = SimScenario(hz_rad=1.23456789, v_rad=1.5, cross_tilt_rad=1.23456789e-5, double_precision=6)
    with GeoComSimulator(sc) as sim, connect(sim.address, timeout_s=0.5) as st:
        assert st.info.double_precision == 6
        r = st.read_angles()
        assert r.hz_rad == pytest.approx(1.234568, abs=1e-12)
        assert abs(r.hz_rad - 1.23456789) <= _tol(6)
        assert r.cross_tilt_rad == pytest.approx(0.000012, abs=1e-12)
        assert sim.replies[-1].line.startswith("%R1P,0,") and ",1.234568,1.500000," in sim.replies[-1].line


def test_instrument_error_codes_name_rpc_and_rc(sim, station):
    sim.inject("TMC_GetAngle1", "rc", rc=1284, count=1)
    with pytest.raises(OptivibError) as exc:
        station.read_angles()
    assert _one_line(exc) == f"{sim.address}: instrument returned RC 1284 (TMC_ACCURACY_GUARANTEE) to TMC_GetAngle1"
    # non-strict: a warning keeps the values, an error code gives NaN; neither raises
    sim.inject(2003, "rc", rc=1284, count=1)
    r = station.read_angles(strict=False)
    assert r.rc == 1284 and not r.valid and math.isfinite(r.hz_rad)
    sim.inject(2003, "rc", rc=1290, count=1)
    r = station.read_angles(strict=False)
    assert r.rc == 1290 and math.isnan(r.hz_rad) and math.isnan(r.cross_tilt_rad)
    assert station.read_angles().valid  # the fault is used up

    sim.inject("TMC_GetSimpleMea", "rc", rc=1292, count=2)
    with pytest.raises(OptivibError) as exc:
        station.measure_distance()
    assert _one_line(exc).endswith("RC 1292 (TMC_DIST_ERROR) to TMC_GetSimpleMea")
    d = station.measure_distance(strict=False)
    assert d.rc == 1292 and math.isnan(d.slope_distance_m) and d.rpc == "TMC_GetSimpleMea"
    sim.inject("TMC_DoMeasure", "rc", rc=1293, count=1)
    d = station.measure_distance(strict=False)
    assert d.rc == 1293 and d.rpc == "TMC_DoMeasure" and math.isnan(float(d))
    assert station.measure_distance().valid


def test_no_distance_measured_is_an_angle_only_warning(sim, station):
    # TMC_GetSimpleMea without a TMC_DoMeasure: TMC_ANGLE_OK, angles only
    rc, p = station._call(station.geocom.tmc.get_simple_measurement, 0, rpc="TMC_GetSimpleMea", strict=False)
    assert rc == 1285 and len(p) == 3


def test_slow_edm_within_the_wait_time(sim, station):
    sim.update(edm_time_s=0.7)  # longer than the 0.5 s reply timeout, shorter than the EDM wait
    t = time.monotonic()
    d = station.measure_distance(wait_s=1.0)
    assert d.valid and 0.6 < time.monotonic() - t < 1.2
    sim.update(edm_time_s=0.8)
    d = station.measure_distance(wait_s=0.2, strict=False)
    assert d.rc == 1293 and math.isnan(d.slope_distance_m)  # TMC_BUSY: not ready within the wait time


def test_silent_instrument_times_out(sim, station):
    sim.inject("TMC_GetAngle1", "silent", count=1)
    t = time.monotonic()
    with pytest.raises(StationTimeoutError) as exc:
        station.read_angles(strict=False)  # a timeout raises even when not strict
    dt = time.monotonic() - t
    assert 0.45 < dt < 0.5 + 0.4
    assert _one_line(exc) == f"{sim.address}: no reply to TMC_GetAngle1 within 0.5 s"
    assert station.read_angles().valid  # the line is still usable


def test_late_reply_is_skipped_and_the_line_resyncs(sim, station):
    sim.update(latency_s=0.7)
    with pytest.raises(StationTimeoutError):
        station.read_angles()
    sim.update(latency_s=0.0)
    time.sleep(0.4)  # the late reply arrives in the meantime
    r = station.read_angles()
    assert r.valid and station._link.stale_replies == 1


def test_silent_on_connect():
    with GeoComSimulator() as sim:
        sim.inject("COM_NullProc", "silent")
        t = time.monotonic()
        with pytest.raises(StationTimeoutError) as exc:
            connect(sim.address, timeout_s=0.3)
        assert time.monotonic() - t < 0.3 + 0.4
        assert _one_line(exc) == f"{sim.address}: no reply to COM_NullProc within 0.3 s"


def test_refused_connection_is_one_line():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    addr = f"socket://127.0.0.1:{port}"
    with pytest.raises(StationCommError) as exc:
        connect(addr, timeout_s=0.5)
    msg = _one_line(exc)
    assert msg.startswith(f"{addr}: cannot connect (") and "refused" in msg.lower()


def test_missing_device_and_bad_arguments():
    with pytest.raises(OptivibError) as exc:
        connect("/dev/optivib-no-such-tty", timeout_s=0.5)
    assert _one_line(exc).startswith("/dev/optivib-no-such-tty: cannot connect (")
    with pytest.raises(OptivibError, match="timeout_s"):
        connect("socket://127.0.0.1:1", timeout_s=0)
    with pytest.raises(OptivibError, match="address"):
        connect("  ")


def test_garbage_reply(sim, station):
    sim.inject("TMC_GetAngle1", "garbage", count=2)
    with pytest.raises(OptivibError) as exc:
        station.read_angles()
    assert _one_line(exc).startswith(f"{sim.address}: undecodable reply to TMC_GetAngle1")
    r = station.read_angles(strict=False)
    assert r.rc == 3074 and math.isnan(r.hz_rad)
    assert station.read_angles().valid


def test_dropped_connection(sim, station):
    sim.inject("TMC_GetAngle1", "drop", count=1)
    with pytest.raises(StationCommError) as exc:
        station.read_angles(strict=False)
    assert _one_line(exc).startswith(f"{sim.address}: connection lost during TMC_GetAngle1 (")
    station.close()
    assert station.closed
    with pytest.raises(OptivibError, match="closed"):
        station.read_angles()
    with connect(sim.address, timeout_s=0.5) as again:  # the simulator keeps listening
        assert again.read_angles().valid


def _raw(sim, *lines: bytes) -> list[str]:
    host, port = sim.address.removeprefix("socket://").split(":")
    with socket.create_connection((host, int(port)), timeout=1.0) as s:
        f = s.makefile("rb")
        out = []
        for line in lines:
            s.sendall(line)
            if line.strip():
                out.append(f.readline().decode("ascii"))
        return out


def test_wire_format_of_the_simulator(sim):
    from geocompy.communication import crc16_bytewise

    ang, no_trid, unknown, nullproc = _raw(sim, b"\n", b"%R1Q,2003,7:1\r\n", b"%R1Q,5004:\r\n",
                                           b"%R1Q,9999,8:\r\n", b"%R1Q,0,9:\r\n")
    assert ang.endswith("\r\n")
    head, values = ang.rstrip("\r\n").split(":")
    assert head == "%R1P,0,7" and len(values.split(",")) == 1 + 9 and values.startswith("0,")
    assert no_trid == '%R1P,0,0:0,"MS50"\r\n'
    assert unknown == "%R1P,3081,8:0\r\n"  # COM_PROC_UNAVAIL
    assert nullproc == "%R1P,0,9:0\r\n"
    # a request with a CRC-16 field gets one back, over the reply without that field
    req = "%R1Q,108,11:"
    (reply,) = _raw(sim, f"%R1Q,108,11,{crc16_bytewise(req)}:\r\n".encode())
    head, body = reply.rstrip("\r\n").split(":")
    com, trid, crc = head.removeprefix("%R1P,").split(",")
    assert (com, trid, body) == ("0", "11", "0,15")
    assert int(crc) == crc16_bytewise(f"%R1P,{com},{trid}:{body}")


def test_scripted_turn_and_tilt_seen_by_the_client():
    sc = SimScenario(hz_rad=0.1, turn_at_s=0.3, turn_hz_rad=30 * ARCSEC_RAD, tilt_at_s=0.25,
                     tilt_length_rad=4 * ARCSEC_RAD)
    with GeoComSimulator(sc) as sim, connect(sim.address, timeout_s=0.5) as st:
        before = st.read_angles()
        while sim.elapsed_s() < 0.35:
            time.sleep(0.01)
        after = st.read_angles()
    assert (after.hz_rad - before.hz_rad) / ARCSEC_RAD == pytest.approx(30, abs=1e-6)
    assert (after.length_tilt_rad - before.length_tilt_rad) / ARCSEC_RAD == pytest.approx(4, abs=1e-6)


def test_fault_arguments():
    sim = GeoComSimulator()
    with pytest.raises(OptivibError, match="fault kind"):
        sim.inject(2003, "explode")
    with pytest.raises(OptivibError, match="RPC 'TMC_Nope'"):
        sim.inject("TMC_Nope", "silent")
    with pytest.raises(OptivibError, match="not started"):
        _ = sim.address
