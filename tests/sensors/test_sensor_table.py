"""read_sensor_table: time-stamped sensor tables (CSV, Parquet) checked and converted to SI units."""

import logging
import math

import numpy as np
import pytest

from optivib import OptivibError
from optivib.sensors import STANDARD_GRAVITY_M_S2, SensorTable, read_sensor_table

G = STANDARD_GRAVITY_M_S2
FS_HZ = 500.0


def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(str(c) for c in r) for r in rows) + "\n")
    return path


def _imu_rows(n=50, fs_hz=FS_HZ):
    """ax, ay, az in g and gx, gy, gz in deg/s with known values (row i: az = 1 + 0.001 i g, gz = i deg/s)."""
    return [[f"{i / fs_hz:.6f}", "0.01", "-0.02", f"{1 + 0.001 * i:.4f}", "0.5", "-0.5", f"{float(i):.1f}"]
            for i in range(n)]


IMU_HEADER = ["t_s", "ax", "ay", "az", "gx", "gy", "gz"]


def _one_line(exc_info) -> str:
    msg = str(exc_info.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------- units


def test_imu_table_in_g_and_deg_s_is_converted_to_si(tmp_path):
    p = _write(tmp_path / "imu.csv", IMU_HEADER + ["temp"], [r + ["25.0"] for r in _imu_rows()])
    tab = read_sensor_table(p, kind="imu", accel_unit="g", gyro_unit="deg/s")
    assert isinstance(tab, SensorTable)
    # kind="imu" reads the recognised accelerometer and gyro columns only ('temp' has no known unit)
    assert tab.names == ("ax", "ay", "az", "gx", "gy", "gz")
    assert tab.units == {"ax": "m/s2", "ay": "m/s2", "az": "m/s2", "gx": "rad/s", "gy": "rad/s", "gz": "rad/s"}
    assert tab.source_units["az"] == "g" and tab.source_units["gz"] == "deg/s"
    i = np.arange(50)
    # written with 4 decimals of g: exact conversion by 9.80665 up to float rounding
    np.testing.assert_allclose(tab.column("az"), (1 + 0.001 * i) * G, rtol=1e-12)
    np.testing.assert_allclose(tab.column("gz"), np.radians(i), rtol=1e-12)
    np.testing.assert_allclose(tab.column("ax"), 0.01 * G, rtol=1e-12)
    # time stamps written with 1 us resolution at 500 Hz: fs from the median interval, exact to 1e-9
    assert tab.fs_hz == pytest.approx(FS_HZ, rel=1e-9)
    assert tab.jitter < 1e-6 and tab.gaps == ()
    assert tab.valid.all() and set(tab.reason) == {"ok"}
    np.testing.assert_allclose(tab.t_s, i / FS_HZ, atol=1e-12)


def test_encoder_table_angles_in_degrees_become_radians(tmp_path):
    rows = [[f"{i / 100:.2f}", f"{10 + i:.1f}", f"{-45.0:.1f}", f"{0.5 * i:.2f}"] for i in range(20)]
    p = _write(tmp_path / "enc.csv", ["t_s", "phi1", "phi2", "a1"], rows)
    tab = read_sensor_table(p, kind="encoder", angle_unit="deg")
    # every column of an encoder table is an angle - even 'a1', which an IMU table would read as acceleration
    assert tab.units == {"phi1": "rad", "phi2": "rad", "a1": "rad"}
    np.testing.assert_allclose(tab.column("phi1"), np.radians(10 + np.arange(20)), rtol=1e-12)
    np.testing.assert_allclose(tab.column("phi2"), np.radians(-45.0), rtol=1e-12)
    assert tab.fs_hz == pytest.approx(100.0, rel=1e-9)


def test_unit_suffix_and_units_override_and_generic_columns(tmp_path):
    rows = [[f"{i * 2}", "1.0", "2.0", "90", "1.5", "7"] for i in range(10)]
    p = _write(tmp_path / "mix.csv", ["t_ms", "az_m_s2", "ax_g", "yaw_deg", "boom", "count"], rows)
    tab = read_sensor_table(p, time_column="t_ms", units={"boom": "mm"})
    # t_ms is in milliseconds: 2 ms steps = 500 Hz
    np.testing.assert_allclose(tab.t_s, np.arange(10) * 2e-3, rtol=1e-12)
    assert tab.units == {"az_m_s2": "m/s2", "ax_g": "m/s2", "yaw_deg": "rad", "boom": "m", "count": ""}
    assert tab.column("az_m_s2")[0] == 1.0
    assert tab.column("ax_g")[0] == pytest.approx(2.0 * G, rel=1e-15)
    assert tab.column("yaw_deg")[0] == pytest.approx(math.pi / 2, rel=1e-15)
    assert tab.column("boom")[0] == pytest.approx(1.5e-3, rel=1e-15)
    assert tab.column("count")[0] == 7.0  # generic: read as given
    # channels= picks and orders columns; the others are not parsed
    tab2 = read_sensor_table(p, time_column="t_ms", channels=["yaw_deg", "az_m_s2"])
    assert tab2.names == ("yaw_deg", "az_m_s2")


def test_columns_not_read_may_hold_text(tmp_path):
    rows = [[f"{i / FS_HZ:.6f}", "0", "0", "1", "boom-A"] for i in range(10)]
    p = _write(tmp_path / "imu.csv", ["t_s", "ax", "ay", "az", "label"], rows)
    tab = read_sensor_table(p, channels=["az"], accel_unit="g")
    assert tab.names == ("az",) and tab.column("az")[0] == pytest.approx(G)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("case, expected", [
    ("no_time", "no time column 't_s'; available: time, ax, ay, az"),
    ("missing_channel", "no column 'aq'; available: t_s, ax, ay, az"),
    ("text_cell", "line 5: column 'ay' is 'abc', expected a number"),
    ("backwards", "line 7: t_s = 0.004 is earlier than the previous row (0.008); expected increasing"),
    ("duplicate", "line 4: duplicated time stamp t_s = 0.002 (same as the previous row)"),
    ("nan_time", "line 3: column 't_s' is ''; expected a time stamp"),
    ("too_few", "7 rows; at least 8 samples are needed"),
    ("ragged", "line 6: 3 fields, the header has 4"),
])
def test_validation_errors_name_file_row_and_column(tmp_path, case, expected):
    header = ["t_s", "ax", "ay", "az"]
    rows = [[f"{i / FS_HZ:.3f}", "0.0", "0.0", "9.8"] for i in range(12)]
    if case == "no_time":
        header = ["time", "ax", "ay", "az"]
    elif case == "text_cell":
        rows[3][2] = "abc"                  # data row 4 = file line 5
    elif case == "backwards":
        rows[5][0] = "0.004"                # line 7 goes back from 0.008 to 0.004
    elif case == "duplicate":
        rows[2][0] = rows[1][0]             # line 4 repeats line 3
    elif case == "nan_time":
        rows[1][0] = ""
    elif case == "too_few":
        rows = rows[:7]
    elif case == "ragged":
        rows[4] = rows[4][:3]
    p = _write(tmp_path / "imu.csv", header, rows)
    channels = ["aq"] if case == "missing_channel" else None
    with pytest.raises(OptivibError) as exc:
        read_sensor_table(p, channels=channels)
    msg = _one_line(exc)
    assert msg.startswith(str(p))          # names the file
    assert expected in msg


def test_other_input_errors(tmp_path):
    with pytest.raises(OptivibError, match="file not found"):
        read_sensor_table(tmp_path / "none.csv")
    p = _write(tmp_path / "imu.csv", ["t_s", "ax", "temp"], [[f"{i / FS_HZ}", "0", "20"] for i in range(10)])
    with pytest.raises(OptivibError, match=r"cannot tell the unit of column 'temp' in an IMU table.*units="):
        read_sensor_table(p, kind="imu", channels=["ax", "temp"])
    with pytest.raises(OptivibError, match=r"units\['temp'\] = 'furlong': expected one of"):
        read_sensor_table(p, units={"temp": "furlong"})
    with pytest.raises(OptivibError, match="units names column 'tmp', which is not in the file"):
        read_sensor_table(p, units={"tmp": "deg"})
    with pytest.raises(OptivibError, match="accel_unit 'ft/s2': expected m/s2 or g"):
        read_sensor_table(p, accel_unit="ft/s2")
    with pytest.raises(OptivibError, match="kind 'lidar': expected one of imu, encoder, generic"):
        read_sensor_table(p, kind="lidar")
    q = _write(tmp_path / "enc.csv", ["t_s", "phi"], [[f"{i}", "0"] for i in range(10)])
    with pytest.raises(OptivibError, match="no acceleration or angular-rate column"):
        read_sensor_table(q, kind="imu")


# --------------------------------------------------------------------------- flags


def test_nan_implausible_and_flagged_samples_are_marked(tmp_path, caplog):
    rows = _imu_rows(40)
    header = IMU_HEADER + ["valid"]
    rows = [r + ["1"] for r in rows]
    rows[3][3] = ""             # empty az -> nan
    rows[5][1] = "nan"          # NaN ax -> nan
    rows[8][3] = "60"           # az = 60 g > 50 g -> implausible
    rows[9][6] = "3000"         # gz = 3000 deg/s = 52.4 rad/s > 50 rad/s -> implausible
    rows[11][-1] = "0"          # the logger said so -> flagged
    rows[12][3] = "49"          # 49 g is below the limit: fine
    p = _write(tmp_path / "imu.csv", header, rows)
    with caplog.at_level(logging.WARNING, logger="optivib.sensors"):
        tab = read_sensor_table(p, kind="imu", accel_unit="g")
    expected = {3: "nan", 5: "nan", 8: "implausible", 9: "implausible", 11: "flagged"}
    for i in range(40):
        assert tab.reason[i] == expected.get(i, "ok"), i
        assert tab.valid[i] == (i not in expected), i
    assert "5 of 40 rows invalid (nan: 2, implausible: 2, flagged: 1)" in caplog.text
    # the values are kept (in SI) so a caller can look at them
    assert tab.column("az")[8] == pytest.approx(60 * G)
    assert np.isnan(tab.column("az")[3])


def test_plausibility_limits_are_options(tmp_path):
    rows = _imu_rows(20)
    rows[4][3] = "3"            # 3 g
    p = _write(tmp_path / "imu.csv", IMU_HEADER, rows)
    assert read_sensor_table(p, kind="imu", accel_unit="g").valid.all()
    tab = read_sensor_table(p, kind="imu", accel_unit="g", max_abs_accel_m_s2=2 * G)
    assert list(np.flatnonzero(~tab.valid)) == [4] and tab.reason[4] == "implausible"


def test_too_many_invalid_rows_is_an_error(tmp_path):
    rows = _imu_rows(20)
    for i in range(5):          # 5 of 20 = 25 % > 20 %
        rows[2 + i][3] = "nan"
    p = _write(tmp_path / "imu.csv", IMU_HEADER, rows)
    with pytest.raises(OptivibError) as exc:
        read_sensor_table(p, kind="imu")
    assert "5 of 20 rows (25.0 %) are invalid (nan: 5; first at line 4); at most 20 % are accepted" in _one_line(exc)
    assert read_sensor_table(p, kind="imu", max_invalid_fraction=0.3).valid.sum() == 15


def test_gaps_and_jitter_are_recorded_and_logged(tmp_path, caplog):
    t = np.arange(100) / FS_HZ
    t[60:] += 0.05              # a 52 ms gap (26 x the 2 ms interval) after sample 59
    rng = np.random.default_rng(3)
    t[:40] += rng.uniform(-0.3e-3, 0.3e-3, 40)   # jitter up to 0.6 ms between neighbours = 30 %
    rows = [[f"{ti:.7f}", "0", "0", "1"] for ti in t]
    p = _write(tmp_path / "imu.csv", ["t_s", "ax", "ay", "az"], rows)
    with caplog.at_level(logging.WARNING, logger="optivib.sensors"):
        tab = read_sensor_table(p, accel_unit="g")
    assert len(tab.gaps) == 1
    assert tab.gaps[0] == pytest.approx((t[59], t[60]), abs=1e-7)
    dt = np.diff(t)
    regular = np.delete(dt, 59)
    med = np.median(dt)
    # jitter over the intervals that are not gaps, relative to the median interval
    assert tab.jitter == pytest.approx(np.max(np.abs(regular - med)) / med, rel=1e-4)
    assert tab.jitter > 0.2
    assert tab.fs_hz == pytest.approx(1 / med, rel=1e-6)
    assert "1 gaps in the time stamps" in caplog.text
    assert "irregular sampling: time-stamp jitter" in caplog.text
    # a looser gap threshold: no gap (dt = 26 x median)
    assert read_sensor_table(p, accel_unit="g", max_gap_factor=30.0).gaps == ()


def test_column_and_select(tmp_path):
    p = _write(tmp_path / "imu.csv", IMU_HEADER, _imu_rows(50))
    tab = read_sensor_table(p, kind="imu", accel_unit="g")
    with pytest.raises(OptivibError) as exc:
        tab.column("acc_q")
    assert _one_line(exc) == f"{p}: no column 'acc_q'; available: t_s, ax, ay, az, gx, gy, gz"
    np.testing.assert_array_equal(tab.column("t_s"), tab.t_s)
    # dropping rows 20-29 leaves an 11-interval gap, which select() reports
    keep = np.ones(50, bool)
    keep[20:30] = False
    sub = tab.select(keep)
    assert len(sub) == 40 and sub.gaps == ((tab.t_s[19], tab.t_s[30]),)
    np.testing.assert_array_equal(sub.column("gz"), tab.column("gz")[keep])
    assert sub.fs_hz == pytest.approx(FS_HZ, rel=1e-9)
    window = tab.select((tab.t_s >= 0.02) & (tab.t_s < 0.04))
    assert len(window) == 10 and window.gaps == () and window.units == tab.units
    with pytest.raises(OptivibError, match="selection holds 1 rows"):
        tab.select(np.array([3]))


# --------------------------------------------------------------------------- Parquet


def test_parquet_round_trip(tmp_path):
    pa = pytest.importorskip("pyarrow", reason="pyarrow not installed (pip install 'optivib[parquet]')")
    import pyarrow.parquet as pq

    csv_path = _write(tmp_path / "imu.csv", IMU_HEADER, _imu_rows(64))
    from_csv = read_sensor_table(csv_path, kind="imu", accel_unit="g")
    # write what was read back to Parquet (in the file's units), read it again: identical table
    cols = {"t_s": from_csv.t_s}
    for name in from_csv.names:
        factor = G if from_csv.units[name] == "m/s2" else math.pi / 180
        cols[name] = from_csv.column(name) / factor
    pq.write_table(pa.table(cols), tmp_path / "imu.parquet")
    from_pq = read_sensor_table(tmp_path / "imu.parquet", kind="imu", accel_unit="g")
    assert from_pq.names == from_csv.names and from_pq.units == from_csv.units
    np.testing.assert_array_equal(from_pq.t_s, from_csv.t_s)
    for name in from_csv.names:
        # one multiplication and one division by the same factor: equal to a few ulp
        np.testing.assert_allclose(from_pq.column(name), from_csv.column(name), rtol=1e-15, atol=0)
    assert from_pq.fs_hz == from_csv.fs_hz and from_pq.valid.all()


def test_parquet_nulls_flagged_and_text_cells_rejected(tmp_path):
    pa = pytest.importorskip("pyarrow", reason="pyarrow not installed (pip install 'optivib[parquet]')")
    import pyarrow.parquet as pq

    n = 20
    az = [9.81] * n
    az[4] = None
    pq.write_table(pa.table({"t_s": np.arange(n) / FS_HZ, "az": az, "note": ["x"] * n}), tmp_path / "a.parquet")
    tab = read_sensor_table(tmp_path / "a.parquet", channels=["az"])
    assert list(np.flatnonzero(~tab.valid)) == [4] and tab.reason[4] == "nan"
    with pytest.raises(OptivibError, match=r"a\.parquet row 1: column 'note' is 'x' \(string\), expected a number"):
        read_sensor_table(tmp_path / "a.parquet", channels=["az", "note"])
    t = np.arange(n) / FS_HZ
    t[7] = t[6]
    pq.write_table(pa.table({"t_s": t, "az": [9.81] * n}), tmp_path / "b.parquet")
    with pytest.raises(OptivibError, match=r"b\.parquet row 8: duplicated time stamp"):
        read_sensor_table(tmp_path / "b.parquet")


def test_parquet_without_pyarrow_says_how_to_install(tmp_path, monkeypatch):
    import sys

    (tmp_path / "a.parquet").write_bytes(b"PAR1")
    monkeypatch.setitem(sys.modules, "pyarrow", None)          # import pyarrow -> ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(OptivibError, match=r"reading Parquet needs pyarrow \(pip install 'optivib\[parquet\]'\)"):
        read_sensor_table(tmp_path / "a.parquet")
