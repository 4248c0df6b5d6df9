"""``optivib reference`` end to end on encoder and IMU files of a synthetic boom, and its bad input."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from optivib.cli.main import main
from optivib.report._demo import DemoConfig, boom_motion
from optivib.report._demo_sensors import _write_sensor_csvs
from optivib.sensors import mount_rotation
from optivib.synth import sensor_recordings


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    c = DemoConfig()
    motion = boom_motion(c)
    rec = sensor_recordings(motion, 0.0, 8.0, mount=mount_rotation(c.imu_mount_rpy_deg), seed=2)
    out = tmp_path_factory.mktemp("sensors")
    return _write_sensor_csvs(out, rec, motion.chain.joint_names), motion, c


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_reference_csv_against_the_truth(files, tmp_path, capsys):
    """The paper's construction: its vibration part is the IMU's band-passed displacement."""
    f, motion, c = files
    out = tmp_path / "ref.csv"
    code, stdout, err = _run(["reference", "--encoders", str(f["encoders"]), "--imu", str(f["imu"]),
                              "--model", "concrete-pump", "--band", "1", "30", "--stationary", "0.1", "0.9",
                              "--mount-rpy-deg", "-90", "0", "0", "--method", "paper", "-o", str(out)], capsys)
    assert code == 0, err
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    z = np.array([float(r["Z_mm"]) for r in rows])
    z_rigid = np.array([float(r["Z_rigid_mm"]) for r in rows])
    z_vib = np.array([float(r["Z_vib_mm"]) for r in rows])
    np.testing.assert_allclose(z, z_rigid + z_vib, atol=2e-6)  # printed to 1e-6 mm
    true = motion.position_m(t)[:, 2] * 1000.0
    # encoder noise 0.002 deg per joint through the 13 m boom: ~0.5 mm per sample (see test_reference_tcp)
    assert np.sqrt(np.mean((z - true) ** 2)) < 1.0
    true_vib = motion.vibration(t)[:, 2] * 1000.0
    sel = (t > c.motion_stop_s + 0.5) & (t < 7.5)  # free vibration, away from the record's end
    assert np.sqrt(np.mean((z_vib[sel] - true_vib[sel]) ** 2)) < 0.1 * np.sqrt(np.mean(true_vib[sel] ** 2))
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["rotated"] is True and side["model"] == "concrete-pump" and side["samples"] == len(rows)
    assert side["method"] == "paper"


def _z_error_mm(path, motion):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t_s"]) for r in rows])
    z = np.array([float(r["Z_mm"]) for r in rows])
    sel = (t > 1.0) & (t < t[-1] - 1.0)  # a second from the ends: the filters' edges
    return float(np.sqrt(np.mean((z - motion.position_m(t)[:, 2] * 1000.0)[sel] ** 2)))


def test_complementary_is_the_default_and_removes_the_encoder_noise(files, tmp_path, capsys):
    """The default: the encoders' noise (0.5 mm per sample here) stays only below the crossover, so the
    total error falls well below the paper's, whose rigid part carries all of it."""
    f, motion, c = files
    args = ["reference", "--encoders", str(f["encoders"]), "--imu", str(f["imu"]), "--model", "concrete-pump",
            "--band", "1", "30", "--stationary", "0.1", "0.9", "--mount-rpy-deg", "-90", "0", "0"]
    code, stdout, err = _run(args + ["-o", str(tmp_path / "c.csv")], capsys)
    assert code == 0, err
    assert "complementary, crossover" in stdout
    side = json.loads((tmp_path / "c.json").read_text())
    assert side["method"] == "complementary" and len(side["crossover_hz"]) == 3
    assert _run(args + ["--method", "paper", "-o", str(tmp_path / "p.csv")], capsys)[0] == 0
    e_c, e_p = _z_error_mm(tmp_path / "c.csv", motion), _z_error_mm(tmp_path / "p.csv", motion)
    assert e_c < 0.5 * e_p, (e_c, e_p)
    code, _, err = _run(args + ["--no-rotation", "-o", str(tmp_path / "x.csv")], capsys)
    assert code == 1 and "--no-rotation" in err and "--method paper" in err


@pytest.mark.parametrize("args, message", [
    (["--band", "30", "1"], "--band 30 1: expected 0 < LO_HZ < HI_HZ"),
    (["--band", "1", "30", "--model", "nope"], "nope"),
    (["--band", "1", "30", "--axis", "gx"], "gx"),
])
def test_bad_input_one_line_error(files, tmp_path, capsys, args, message):
    f, _, _ = files
    base = ["reference", "--encoders", str(f["encoders"]), "--imu", str(f["imu"]), "--model", "concrete-pump"]
    out = tmp_path / "bad.csv"
    code, _, err = _run(base + args + ["-o", str(out)], capsys)
    assert code == 1 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_angles_from_radians_file_and_missing_joint(files, tmp_path, capsys):
    f, _, _ = files
    with open(f["encoders"], newline="") as fh:
        rows = list(csv.reader(fh))
    broken = tmp_path / "enc3.csv"
    with open(broken, "w", newline="") as fh:
        csv.writer(fh).writerows([r[:-1] for r in rows])  # phi3 missing
    code, _, err = _run(["reference", "--encoders", str(broken), "--imu", str(f["imu"]), "--model", "concrete-pump",
                         "--band", "1", "30", "-o", str(tmp_path / "r.csv")], capsys)
    assert code == 1 and "phi3" in err and len(err.strip().splitlines()) == 1
    assert math.isfinite(float(rows[1][1]))
