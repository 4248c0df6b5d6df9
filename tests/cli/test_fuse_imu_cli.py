"""``optivib fuse-imu`` end to end, through ``optivib.cli.main.main``."""

import csv
import json

import numpy as np
import pytest

from optivib.cli.main import main
from optivib.fusion import fuse_imu_vision

G_M_S2 = 9.80665
FS_IMU_HZ, FS_VIS_HZ, DURATION_S = 500.0, 60.0, 12.0
SIGMA_VIS_MM, SIGMA_ACC_M_S2, BIAS_M_S2 = 0.05, 0.02, 0.05
VIS_OFFSET_S = 0.0037
MODES = ((2.3, 0.8e-3, 0.3), (7.1, 0.5e-3, 1.2), (13.7, 0.3e-3, 2.0))
HEADER = "frame,t_s,target,x_px,y_px,dx_px,dy_px,sigma_px,valid,reason,dx_mm,dy_mm,sigma_mm"
COLUMNS = ["t_s", "disp_mm", "sigma_mm", "vel_m_s", "bias_m_s2", "sigma_vel_m_s", "sigma_bias_m_s2", "valid"]


def boom_tip(t):
    """Vertical boom-tip displacement (m) and acceleration (m/s^2): 80 mm minimum-jerk lift + three modes."""
    tau = np.clip((t - 3.0) / 4.0, 0.0, 1.0)
    p = 0.08 * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
    a = 0.08 * (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / 16.0
    for f, amp, ph in MODES:
        w = 2 * np.pi * f
        p, a = p + amp * np.sin(w * t + ph), a - w * w * amp * np.sin(w * t + ph)
    return p, a


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(7)
    t_imu = np.arange(int(DURATION_S * FS_IMU_HZ)) / FS_IMU_HZ
    p_imu, a_imu = boom_tip(t_imu)
    acc = a_imu + BIAS_M_S2 + 0.01 * t_imu / DURATION_S + rng.normal(0, SIGMA_ACC_M_S2, t_imu.size)
    t_vis = VIS_OFFSET_S + np.arange(int((DURATION_S - VIS_OFFSET_S) * FS_VIS_HZ)) / FS_VIS_HZ
    z_mm = 1e3 * boom_tip(t_vis)[0] + rng.normal(0, SIGMA_VIS_MM, t_vis.size)
    valid = np.ones(t_vis.size, bool)
    valid[[50, 51, 300, 444]] = False
    return dict(t_imu=t_imu, acc=acc, p_true=p_imu, t_vis=t_vis, z_mm=z_mm, valid=valid)


def write_imu(path, d, flip=False):
    """IMU table in g, gravity on az (as a real accelerometer at rest reads +1 g)."""
    s = -1.0 if flip else 1.0
    lines = ["t_s,ax,ay,az"] + [f"{t:.6f},0.0012,-0.0008,{s * (a + G_M_S2) / G_M_S2:.10f}"
                                 for t, a in zip(d["t_imu"], d["acc"])]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_targets(path, d, shift_s=0.0):
    """targets.csv as optivib track writes it: two targets, dropouts as valid=0 rows with NaN."""
    lines = [HEADER]
    for k, (t, z, ok) in enumerate(zip(d["t_vis"], d["z_mm"], d["valid"])):
        for name, scale in (("tip", 1.0), ("base", 0.1)):
            if ok:
                lines.append(f"{k},{t + shift_s:.9f},{name},320,240,0,0,0.02,1,ok,0.0,{scale * z:.6f},"
                             f"{SIGMA_VIS_MM}")
            else:
                lines.append(f"{k},{t + shift_s:.9f},{name},nan,nan,nan,nan,nan,0,lost,nan,nan,nan")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def files(data, tmp_path_factory):
    d = tmp_path_factory.mktemp("in")
    return dict(imu=write_imu(d / "imu.csv", data), targets=write_targets(d / "targets.csv", data),
                imu_flipped=write_imu(d / "imu_flipped.csv", data, flip=True),
                targets_late=write_targets(d / "targets_late.csv", data, shift_s=0.25))


def _args(files, out, *extra, imu="imu", targets="targets"):
    return ["fuse-imu", "--imu", str(files[imu]), "--axis", "az", "--accel-unit", "g", "--vision",
            str(files[targets]), "--column", "dy_mm", "--target", "tip", *extra, "-o", str(out)]


def _read(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.fixture(scope="module")
def run(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "fused.csv"
    rc = main(_args(files, out))
    assert rc == 0
    return out


def test_end_to_end(run, data):
    assert {p.name for p in run.parent.iterdir()} == {"fused.csv", "fused.json"}  # no temporary files left
    header, tab = _read(run)
    assert header == COLUMNS
    assert tab.shape == (data["t_imu"].size, len(COLUMNS))
    assert np.allclose(tab[:, 0], data["t_imu"], atol=1e-9)
    assert (tab[:, 7] == 1).all()
    # against the truth: the fused error is ~0.013 mm (library test); vision alone would be ~0.05 mm
    inside = (data["t_imu"] >= data["t_vis"][0]) & (data["t_imu"] <= data["t_vis"][-1])
    err_mm = tab[inside, 1] - 1e3 * data["p_true"][inside]
    assert np.sqrt(np.mean(err_mm ** 2)) < 0.025
    # gravity went into the static correction: bias = 1 g + 0.05 + drift
    assert np.median(tab[:, 4]) == pytest.approx(G_M_S2 + BIAS_M_S2 + 0.005, abs=0.005)

    rec = json.loads(run.with_suffix(".json").read_text())
    assert rec["command"] == "fuse-imu" and rec["columns"] == COLUMNS
    assert rec["imu"]["axis"] == "az" and rec["imu"]["source_unit"] == "g" and rec["imu"]["sign"] == 1
    assert rec["vision"]["target"] == "tip" and rec["vision"]["sigma_column"] == "sigma_mm"
    assert rec["vision"]["n_used"] == data["valid"].sum()
    assert rec["settings"]["smoother"] is True and rec["settings"]["initial_bias_source"].startswith("mean")
    assert rec["consistent"] is True and abs(rec["nis_mean"] - 1) < 0.15
    assert rec["versions"]["numpy"] == np.__version__


def test_numbers_match_the_library(run, data):
    """The CLI is a thin wrapper: same numbers as fuse_imu_vision on the same data, to the CSV's 10 digits."""
    _, tab = _read(run)
    acc = np.round((data["acc"] + G_M_S2) / G_M_S2, 10) * G_M_S2  # as written to and read from imu.csv
    t_vis = np.round(data["t_vis"], 9)
    v = data["valid"]
    res = fuse_imu_vision(np.round(data["t_imu"], 6), acc, t_vis[v], np.round(data["z_mm"][v], 6) * 1e-3,
                          np.full(v.sum(), SIGMA_VIS_MM * 1e-3), initial_bias_m_s2="mean")
    assert np.allclose(tab[:, 1], 1e3 * res.disp_m, rtol=1e-8, atol=1e-9)
    assert np.allclose(tab[:, 2], 1e3 * res.sigma_m, rtol=1e-8)
    assert np.allclose(tab[:, 3], res.vel_m_s, rtol=1e-8, atol=1e-12)
    assert np.allclose(tab[:, 4], res.bias_m_s2, rtol=1e-8)
    rec = json.loads(run.with_suffix(".json").read_text())
    assert rec["nis_mean"] == pytest.approx(res.nis_mean, rel=1e-9)


def test_offset_and_sign(run, files, tmp_path, capsys):
    """Vision clock 0.25 s late (--offset -0.25) and the IMU axis upside down (--sign -1): the same result."""
    out = tmp_path / "fused.csv"
    rc = main(_args(files, out, "--offset", "-0.25", "--sign", "-1", imu="imu_flipped", targets="targets_late"))
    assert rc == 0, capsys.readouterr().err
    _, ref = _read(run)
    _, tab = _read(out)
    # the shifted times differ from the reference by float rounding only (1e-16 s)
    assert np.allclose(tab[:, 1:5], ref[:, 1:5], rtol=1e-6, atol=1e-9)
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["vision"]["offset_s"] == -0.25 and rec["imu"]["sign"] == -1
    assert "consistent" in capsys.readouterr().out


def test_no_smoother_and_given_noise(run, files, tmp_path):
    out = tmp_path / "sub" / "filtered.csv"  # the folder is created
    rc = main(_args(files, out, "--no-smoother", "--accel-noise", "0.02", "--bias-walk", "0.002",
                    "--initial-bias", "9.86"))
    assert rc == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    st = rec["settings"]
    assert st["smoother"] is False
    assert st["accel_noise_source"] == st["bias_random_walk_source"] == "given"
    assert st["accel_noise_m_s2"] == 0.02 and st["bias_random_walk_m_s3"] == 0.002
    assert st["initial_bias_m_s2"] == 9.86
    _, tab = _read(out)
    _, ref = _read(run)
    # causal filter: larger sigma than the smoother almost everywhere (the smoother also sees later samples)
    assert np.median(tab[:, 2] / ref[:, 2]) > 1.3


def test_wrong_sign_is_flagged_not_fatal(files, tmp_path, capsys):
    out = tmp_path / "fused.csv"
    rc = main(_args(files, out, "--sign", "-1", "--bias-walk", "0.002"))
    assert rc == 0
    captured = capsys.readouterr()
    assert "NOT consistent" in captured.out
    assert json.loads(out.with_suffix(".json").read_text())["consistent"] is False


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib fuse-imu: error: ")
    return lines[0]


@pytest.mark.parametrize("change, match", [
    ({"--imu": "missing.csv"}, "missing.csv: file not found"),
    ({"--axis": "aq"}, "no column 'aq'"),
    ({"--vision": "missing.csv"}, "missing.csv: file not found"),
    ({"--column": "dy_px"}, "--column dy_px: expected a displacement column in mm or m"),
    ({"--column": "dz_mm"}, "no column 'dz_mm'; available: frame, t_s"),
    ({"--sigma-column": "sigma_q_mm"}, "--sigma-column sigma_q_mm: no such column"),
    ({"--target": "arm"}, "--target arm: not in"),
    ({"--target": None}, "holds targets tip, base; choose one with --target"),
    ({"--sign": "2"}, "--sign '2': expected +1 or -1"),
    ({"--accel-noise": "-1"}, "--accel-noise -1: expected a number > 0 in m/s^2"),
    ({"--bias-walk": "0"}, "--bias-walk 0: expected a number > 0"),
    ({"--initial-bias": "rest"}, "--initial-bias 'rest': expected a number in m/s^2 or 'mean'"),
    ({"--offset": "1000"}, "check the time offset"),
    ({"-o": "fused.json"}, "-o fused.json: expected a .csv file name"),
    ({"-o": "/dev/null/fused.csv"}, "cannot create output folder (/dev/null is not a folder)"),
])
def test_errors(files, tmp_path, capsys, monkeypatch, change, match):
    monkeypatch.chdir(tmp_path)
    opts = {"--imu": str(files["imu"]), "--axis": "az", "--accel-unit": "g", "--vision": str(files["targets"]),
            "--column": "dy_mm", "--target": "tip", "-o": "out/fused.csv"}
    opts.update(change)
    args = ["fuse-imu"] + [x for k, v in opts.items() if v is not None for x in (k, v)]
    rc = main(args)
    assert rc == 1
    line = _one_line_error(capsys.readouterr().err)
    assert match in line, line
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob("fused*"))  # nothing written


def test_vision_file_errors(files, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text(HEADER + "\n0,0.1,tip,0,0,0,0,0.02,1,ok,0,abc,0.05\n")
    rc = main(_args({"imu": files["imu"], "targets": bad}, tmp_path / "o.csv"))
    assert rc == 1
    assert "bad.csv line 2: column 'dy_mm' is 'abc', expected a number" in _one_line_error(capsys.readouterr().err)
    few = tmp_path / "few.csv"
    few.write_text(HEADER + "\n0,0.1,tip,0,0,0,0,0.02,1,ok,0,0.1,0.05\n1,0.2,tip,0,0,0,0,0.02,0,lost,0,0.1,0.05\n")
    rc = main(_args({"imu": files["imu"], "targets": few}, tmp_path / "o.csv"))
    assert rc == 1
    assert "1 valid samples of 'dy_mm' for target tip, at least 3" in _one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "o.csv").exists()


def test_help_lists_command(capsys):
    assert main(["--help"]) == 0
    assert "fuse-imu" in capsys.readouterr().out
    assert main(["fuse-imu", "--help"]) == 0
    assert "--bias-walk" in capsys.readouterr().out
