"""``optivib imu`` end to end, through ``optivib.cli.main.main``."""

import csv
import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib.cli.main import main

FS_HZ = 500.0
G = 9.80665
T_S = 24.0
TONES = [(3.1, 1.2e-3, 0.4), (8.7, 0.3e-3, -1.0)]   # (f_hz, amplitude_m, phase_rad) of the vertical vibration
REST_S = 6.0                                         # the sensor stands still for the first 6 s


def _vertical(t):
    """Vertical displacement and acceleration: at rest until REST_S, then the tones fade in over 2 s."""
    s = np.zeros_like(t)
    ds = np.zeros_like(t)
    dds = np.zeros_like(t)
    for f, amp, ph in TONES:
        w = 2 * np.pi * f
        s += amp * np.sin(w * t + ph)
        ds += amp * w * np.cos(w * t + ph)
        dds -= amp * w ** 2 * np.sin(w * t + ph)
    u = np.clip((t - REST_S) / 2.0, 0, 1)
    e = 6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3
    de = np.where((u > 0) & (u < 1), (30 * u ** 4 - 60 * u ** 3 + 30 * u ** 2) / 2.0, 0.0)
    dde = np.where((u > 0) & (u < 1), (120 * u ** 3 - 180 * u ** 2 + 60 * u) / 4.0, 0.0)
    return e * s, dde * s + 2 * de * ds + e * dds


@pytest.fixture
def imu_csv(tmp_path):
    """A vertical accelerometer (az, in g) plus two horizontal axes, 500 Hz, with one NaN dropout."""
    rng = np.random.default_rng(7)
    t = np.arange(int(T_S * FS_HZ)) / FS_HZ
    _, az = _vertical(t)
    acc_g = np.column_stack([0.002 + 0.001 * rng.standard_normal(t.size),
                             -0.001 + 0.001 * rng.standard_normal(t.size),
                             (G + 0.04 + az) / G + 0.001 * rng.standard_normal(t.size)])
    lines = ["t_s,ax,ay,az,temp_c"]
    for i, ti in enumerate(t):
        if i in (7000, 7001):
            lines.append(f"{ti:.6f},nan,nan,nan,25.0")
        else:
            lines.append(f"{ti:.6f},{acc_g[i, 0]:.7f},{acc_g[i, 1]:.7f},{acc_g[i, 2]:.7f},25.0")
    p = tmp_path / "imu.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _read(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _one_line_error(err: str) -> str:
    """The error line; logged warnings about the input (invalid rows, ...) may precede it."""
    lines = [line for line in err.strip().splitlines() if not line.startswith(("WARNING ", "INFO "))]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib imu: error: ")
    return lines[0]


def _fit(t, y, f_hz):
    w = 2 * np.pi * f_hz
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (s, c, _), *_ = np.linalg.lstsq(A, y, rcond=None)
    return math.hypot(s, c), math.atan2(c, s)


def test_end_to_end_single_axis_in_g(imu_csv, tmp_path, capsys):
    out = tmp_path / "out" / "vib.csv"                  # the folder is created
    rc = main(["imu", str(imu_csv), "--axis", "az", "--accel-unit", "g", "--band", "0.5", "40",
               "-o", str(out), "--plot", str(tmp_path / "out" / "vib.png")])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert sorted(p.name for p in out.parent.iterdir()) == ["vib.csv", "vib.json", "vib.png"]  # no temp files
    header, rows = _read(out)
    assert header == ["t_s", "acc_m_s2", "vel_m_s", "disp_mm", "valid", "reason"]
    t = np.array([float(r[0]) for r in rows])
    disp_mm = np.array([float(r[3]) for r in rows])
    valid = np.array([r[4] == "1" for r in rows])
    reason = np.array([r[5] for r in rows])
    assert t.size == int(T_S * FS_HZ)
    # the 2 s taper at each end and the 2-sample dropout are flagged, nothing else
    assert set(reason[~valid]) == {"edge", "interpolated"}
    assert np.count_nonzero(reason == "edge") == 2000 and list(np.flatnonzero(reason == "interpolated")) == [7000, 7001]
    d_true_mm = _vertical(t)[0] * 1e3
    fit = valid & (t > 9.0)                             # fully faded in
    for f, amp, ph in TONES:
        a_fit, p_fit = _fit(t[fit], disp_mm[fit], f)
        # 1 % / 2 deg acceptance as in the library tests.  Noise: 1 mg = 0.0098 m/s^2 white gives ~22 um
        # RMS displacement, mostly below 1.5 Hz; its projection on a 13 s tone fit is ~1 um, 0.1-0.3 %
        assert abs(a_fit / (amp * 1e3) - 1) <= 0.01, f
        assert abs((math.degrees(p_fit - ph) + 180) % 360 - 180) <= 2.0, f
    # sample by sample: noise (22 um RMS, < 0.1 mm peak) + the 1-2 % taper leakage of a 1.5 mm signal
    assert np.max(np.abs(disp_mm - d_true_mm)[valid]) < 0.15
    rec = json.loads((out.parent / "vib.json").read_text())
    assert rec["command"] == "imu" and rec["axes"] == ["az"] and rec["accel_unit"] == "g"
    assert rec["band_hz"] == [0.5, 40.0] and rec["order"] == 4 and rec["pad"] == "zero" and rec["taper_s"] == 2.0
    assert rec["fs_hz"] == pytest.approx(FS_HZ, rel=1e-9) and rec["n_interpolated"] == 2
    st = rec["static"]
    # detected: the first 6 s (1 s windows -> ends at 5.998 s); mean = g + 0.04 m/s^2 bias, within
    # 5 standard errors of a 3000-sample mean of 1 mg noise (5 * 0.0098 / sqrt(3000) = 9e-4 m/s^2)
    assert st["detected"] is True and st["t0_s"] == 0.0 and 5.0 <= st["t1_s"] <= 6.0
    assert st["mean_m_s2"] == pytest.approx(G + 0.04, abs=9e-4) and st["subtracted_m_s2"] == st["mean_m_s2"]
    assert st["noise_m_s2"] == pytest.approx(0.001 * G, rel=0.1)
    assert rec["frame"]["rotated"] is False and rec["versions"]["numpy"] == np.__version__
    assert "static: 0 to 5.998 s (detected)" in captured.out and "displacement (az, 0.5-40 Hz)" in captured.out
    assert (out.parent / "vib.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_given_stationary_interval_is_used(imu_csv, tmp_path, capsys):
    out = tmp_path / "vib.csv"
    rc = main(["imu", str(imu_csv), "--axis", "az", "--accel-unit", "g", "--band", "1", "30",
               "--stationary", "1", "5", "--order", "3", "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    st = json.loads((tmp_path / "vib.json").read_text())["static"]
    assert (st["t0_s"], st["t1_s"], st["detected"]) == (1.0, 5.0, False)
    assert json.loads((tmp_path / "vib.json").read_text())["taper_s"] == 1.0   # 1 / low edge


def test_rotation_into_the_world_frame_with_orientation_and_mount(tmp_path, capsys):
    """A boom pitching 25 +- 10 deg; the IMU mounted pitched -90 deg; only the world Z vibration is wanted."""
    rng = np.random.default_rng(3)
    t = np.arange(int(T_S * FS_HZ)) / FS_HZ
    dz, az = _vertical(t)
    ax = -(2 * np.pi * 2.3) ** 2 * 2e-3 * np.sin(2 * np.pi * 2.3 * t) * (t > REST_S)  # horizontal, 2 mm
    f_world = np.column_stack([ax, np.zeros_like(t), G + az])

    def pitch(tt):
        return 25.0 + 10.0 * np.sin(2 * np.pi * 0.04 * tt)

    R_wt = Rotation.from_euler("y", pitch(t)[:, None], degrees=True).as_matrix()
    R_m = Rotation.from_euler("xyz", [0.0, -90.0, 0.0], degrees=True).as_matrix()
    meas = np.einsum("nji,nj->ni", R_wt @ R_m, f_world) + 0.005 * rng.standard_normal((t.size, 3))
    imu = tmp_path / "imu.csv"
    imu.write_text("t_s,acc_x,acc_y,acc_z\n" + "\n".join(
        f"{ti:.6f},{m[0]:.6f},{m[1]:.6f},{m[2]:.6f}" for ti, m in zip(t, meas)) + "\n")
    t_q = np.arange(0, T_S + 1e-9, 0.01)                 # the kinematics at 100 Hz, covering the IMU record
    q = Rotation.from_euler("y", pitch(t_q)[:, None], degrees=True).as_quat()
    tcp = tmp_path / "tcp.csv"
    tcp.write_text("t_s,x_m,y_m,z_m,qx,qy,qz,qw\n" + "\n".join(
        f"{ti:.6f},0,0,0,{qq[0]:.9f},{qq[1]:.9f},{qq[2]:.9f},{qq[3]:.9f}" for ti, qq in zip(t_q, q)) + "\n")
    out = tmp_path / "vib.csv"
    rc = main(["imu", str(imu), "--axis", "acc_x", "--axis", "acc_y", "--axis", "acc_z", "--band", "0.5", "40",
               "--orientation", str(tcp), "--mount-rpy-deg", "0", "-90", "0", "--world-axis", "z", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    _, rows = _read(out)
    disp_mm = np.array([float(r[3]) for r in rows])
    valid = np.array([r[4] == "1" for r in rows])
    # world Z after rotation: the 2 mm horizontal vibration is gone; the error is the noise (0.005 m/s^2
    # -> ~11 um RMS) plus the 1-2 % taper leakage of 1.5 mm: < 0.06 mm.  Unrotated, the tilted sensor
    # axis would carry sin(25 deg) x 2 mm = 0.85 mm of the horizontal vibration.
    assert np.max(np.abs(disp_mm - dz * 1e3)[valid]) < 0.06
    rec = json.loads((tmp_path / "vib.json").read_text())
    assert rec["frame"] == {"rotated": True, "mount_rpy_deg": [0.0, -90.0, 0.0],
                            "mount_convention": "R = Rz(yaw) Ry(pitch) Rx(roll); v_carrier = R v_sensor",
                            "orientation": str(tcp), "world_axis": "Z"}
    # static init in the world frame: gravity on Z (sensor bias none here), within 5 standard errors
    assert rec["static"]["frame"] == "world" and rec["static"]["mean_m_s2"][2] == pytest.approx(G, abs=1e-3)


@pytest.mark.parametrize("args, expected", [
    (["--axis", "aq", "--band", "0.5", "40"], "no column 'aq'; available: t_s, ax, ay, az, temp_c"),
    (["--axis", "az", "--band", "0.5", "300"], "band 0.5 to 300 Hz: the high edge must lie below the Nyquist"),
    (["--axis", "az", "--band", "5", "2"], "--band 5 2: expected 0 < LO_HZ < HI_HZ"),
    (["--axis", "az", "--band", "0.5", "40", "--stationary", "10", "14"],
     "stationary interval 10 to 14 s is not stationary: its RMS deviation"),
    (["--axis", "ax", "--axis", "az", "--band", "0.5", "40"],
     "--axis given 2 times: without --orientation or --mount-rpy-deg give exactly one axis"),
    (["--axis", "az", "--band", "0.5", "40", "--mount-rpy-deg", "0", "0", "0"],
     "--axis given 1 times: rotating into the world frame needs the sensor's x, y and z axes"),
    (["--axis", "az", "--band", "0.5", "40", "--world-axis", "Z"],
     "--world-axis: only used with --orientation or --mount-rpy-deg"),
    (["--axis", "az", "--band", "0.5", "40", "--plot", "vib.xyz"], "unsupported figure format '.xyz'"),
    (["--axis", "az", "--band", "0.5", "40", "--order", "0"], "--order 0: expected an integer from 1 to 10"),
    (["--axis", "az", "--band", "0.5", "40", "--taper", "13"], "taper_s 13 s: the record (24 s) must be longer"),
])
def test_errors_exit_1_with_one_line_and_write_nothing(imu_csv, tmp_path, capsys, args, expected):
    out = tmp_path / "res" / "vib.csv"
    rc = main(["imu", str(imu_csv), "--accel-unit", "g", *args, "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1
    assert expected in line
    assert not (tmp_path / "res").exists()


def test_output_folder_that_cannot_be_created_fails_before_the_work(imu_csv, tmp_path, capsys, monkeypatch):
    import optivib.sensors as sensors

    monkeypatch.setattr(sensors, "read_sensor_table", lambda *a, **k: pytest.fail("read before the output check"))
    (tmp_path / "a_file").write_text("")
    for option in ("-o", "--plot"):
        paths = {"-o": tmp_path / "ok.csv", "--plot": tmp_path / "ok.png"}
        paths[option] = tmp_path / "a_file" / ("vib.csv" if option == "-o" else "vib.png")
        rc = main(["imu", str(imu_csv), "--axis", "az", "--band", "0.5", "40", "-o", str(paths["-o"]),
                   "--plot", str(paths["--plot"])])
        line = _one_line_error(capsys.readouterr().err)
        assert rc == 1 and line.startswith(f"optivib imu: error: {option} ") and "cannot create output folder" in line


def test_orientation_that_does_not_cover_the_record_is_an_error(imu_csv, tmp_path, capsys):
    tcp = tmp_path / "tcp.csv"
    tcp.write_text("t_s,qx,qy,qz,qw\n" + "\n".join(f"{0.5 * i:.1f},0,0,0,1" for i in range(20)) + "\n")  # to 9.5 s
    out = tmp_path / "vib.csv"
    rc = main(["imu", str(imu_csv), "--axis", "ax", "--axis", "ay", "--axis", "az", "--accel-unit", "g",
               "--band", "0.5", "40", "--orientation", str(tcp), "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1
    assert (f"--orientation {tcp}: orientation: times 0 to 23.998 s reach outside the orientation record "
            "(0 to 9.5 s)") in line
    assert not out.exists()


def test_missing_file_and_help(tmp_path, capsys):
    rc = main(["imu", str(tmp_path / "none.csv"), "--axis", "az", "--band", "1", "2", "-o", str(tmp_path / "v.csv")])
    assert rc == 1 and "none.csv: file not found" in _one_line_error(capsys.readouterr().err)
    assert main(["--help"]) == 0
    assert "imu" in capsys.readouterr().out
