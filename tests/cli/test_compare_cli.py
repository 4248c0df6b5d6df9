"""``optivib compare`` end to end, through ``optivib.cli.main.main``, on files written here.

Vision: a targets.csv as ``optivib track --extrinsics`` writes it (two targets, 60 Hz, invalid rows
with NaN values, dZ_mm and sigma_dZ_mm).  Reference: a 1000 Hz controller log
``t_s,X_mm,Y_mm,Z_mm,Z_rigid_mm,Z_vib_mm`` of the same motion on a clock 0.1234 s behind.
"""

import csv
import json

import numpy as np
import pytest

from optivib.cli.main import main

OFFSET_S = 0.1234
FS_VIS_HZ, FS_REF_HZ = 60.0, 1000.0
SIGMA_MM = 0.05
OUTPUTS = {"stats.json", "aligned.csv", "overlay.png", "difference.png"}
HEADER = ("frame,t_s,target,x_px,y_px,dx_px,dy_px,sigma_px,valid,reason,dx_mm,dy_mm,sigma_mm,"
          "dX_mm,dY_mm,dZ_mm,sigma_dX_mm,sigma_dY_mm,sigma_dZ_mm")


def rigid(T):
    return 30.0 * 0.5 * (1.0 - np.cos(np.pi * np.clip((T - 2.0) / 4.0, 0.0, 1.0)))


def vib(T):
    return 1.5 * np.sin(2 * np.pi * 2.1 * T + 0.4) + 0.4 * np.sin(2 * np.pi * 6.7 * T + 1.0)


def _write_vision(path, t_s, rng, *, invalid=()):
    lines = [HEADER]
    for name, scale in (("tcp", 1.0), ("boom", 0.5)):
        z = scale * (rigid(t_s) + vib(t_s)) + rng.normal(0.0, SIGMA_MM, t_s.size)
        z -= z[0]
        for i, t in enumerate(t_s):
            if name == "tcp" and i in invalid:
                lines.append(f"{i},{t:.6f},{name},nan,nan,nan,nan,nan,0,lost,nan,nan,nan,nan,nan,nan,nan,nan,nan")
            else:
                lines.append(f"{i},{t:.6f},{name},320.0,240.0,0.0,0.0,0.02,1,ok,0.0,0.0,0.01,"
                             f"0.0,0.0,{z[i]:.5f},0.01,0.01,{SIGMA_MM}")
    path.write_text("\n".join(lines) + "\n")


def _write_reference(path, t_ref, offset_s, rng):
    T = t_ref + offset_s
    zr, zv = 500.0 + rigid(T), vib(T)
    z = zr + zv + rng.normal(0.0, 0.005, t_ref.size)
    with open(path, "w") as f:
        f.write("t_s,X_mm,Y_mm,Z_mm,Z_rigid_mm,Z_vib_mm\n")
        for row in zip(t_ref, z, zr, zv):
            f.write(f"{row[0]:.4f},1000.0,0.0,{row[1]:.5f},{row[2]:.5f},{row[3]:.5f}\n")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("compare")
    rng = np.random.default_rng(77)
    t_vis = np.arange(0.5, 12.5, 1 / FS_VIS_HZ)  # 720 frames
    _write_vision(d / "targets.csv", t_vis, rng, invalid=(100, 101, 102, 400))
    _write_reference(d / "controller.csv", np.arange(0.0, 13.0, 1 / FS_REF_HZ), OFFSET_S, rng)
    # a reference 5.1234 s off (another clock's epoch): needs --offset 5 as a prior
    _write_reference(d / "far.csv", np.arange(-5.5, 8.0, 1 / FS_REF_HZ), 5.0 + OFFSET_S, rng)
    # a reference that never moves
    (d / "flat.csv").write_text("t_s,Z_mm\n" + "".join(f"{t:.3f},500.0\n" for t in np.arange(0, 13, 0.002)))
    return d


def _run(capsys, *args):
    rc = main(["compare", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib compare: error: ")
    return lines[0]


def _read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_end_to_end(files, tmp_path, capsys):
    out = tmp_path / "cmp"
    rc, stdout, err = _run(capsys, files / "targets.csv", files / "controller.csv", "--vision-column", "dZ_mm",
                           "--reference-column", "Z_mm", "--target", "tcp", "-o", out)
    assert rc == 0, err
    assert {p.name for p in out.iterdir()} == OUTPUTS  # and no temporary files left behind

    stats = json.loads((out / "stats.json").read_text())
    off = stats["offset"]
    assert off["source"] == "estimated" and off["method"] == "xcorr+lsq"
    # acceptance 1 ms; sigma (CRLB for 716 samples of 0.05 mm noise, ~35 mm/s rms speed) ~ 0.07 ms
    assert abs(off["offset_s"] - OFFSET_S) < 1e-3
    assert abs(off["offset_s"] - OFFSET_S) < 5 * off["sigma_offset_s"]
    assert off["sigma_drift"] is None and off["drift"] == 0.0
    s = stats["statistics"]
    assert s["n"] == 720 - 4  # the four invalid vision rows are not compared
    # after alignment the residual is the vision noise: sample std of 716 values within +-8 %
    assert s["std_mm"] == pytest.approx(SIGMA_MM, rel=0.08)
    assert s["mean_mm"] == pytest.approx(0.0, abs=1e-9)  # --remove mean (default)
    assert s["rms_mm"] <= s["std_mm"] * 1.001
    assert s["fraction_within_2sigma"] == pytest.approx(0.954, abs=0.03)  # sigma_dZ_mm found automatically
    assert s["correlation"] > 0.999
    assert stats["vision"]["sigma_column"] == "sigma_dZ_mm" and stats["vision"]["target"] == "tcp"
    assert stats["vision"]["n_rows"] == 720 and stats["vision"]["n_valid"] == 716
    assert stats["settings"]["remove"] == "mean" and stats["settings"]["max_offset_s"] == 1.0
    assert set(stats["versions"]) >= {"optivib", "numpy", "scipy"}
    # peaks side by side: the two tones (2.1 and 6.7 Hz), paired
    pk = {round(p["f_vision_hz"], 1): p for p in stats["peaks"] if p["f_vision_hz"] is not None}
    for f_hz, amp in ((2.1, 1.5), (6.7, 0.4)):
        assert pk[f_hz]["f_reference_hz"] == pytest.approx(f_hz, abs=0.02)
        assert pk[f_hz]["amplitude_vision_mm"] == pytest.approx(amp, rel=0.05)
        assert pk[f_hz]["amplitude_reference_mm"] == pytest.approx(amp, rel=0.05)

    header, a = _read_csv(out / "aligned.csv")
    assert header == ["t_s", "vision_mm", "reference_mm", "residual_mm", "sigma_vision_mm"]
    assert a.shape == (716, 5)
    np.testing.assert_allclose(a[:, 3], a[:, 1] - a[:, 2], atol=1e-8)
    assert np.all(a[:, 4] == SIGMA_MM)

    assert "offset_s" in stdout and "rms_mm" in stdout and "f_vision_hz" in stdout
    assert f"{off['offset_s']:.6f}" in stdout


def test_column_for_both_and_no_align(files, tmp_path, capsys):
    """--column for both files; --no-align --offset applies the given offset unchanged."""
    out = tmp_path / "fixed"
    vis = tmp_path / "vis_Z.csv"
    # same vision data with the column named as the reference's
    text = (files / "targets.csv").read_text().replace("dZ_mm", "Z_mm", 1)
    vis.write_text(text)
    rc, stdout, err = _run(capsys, vis, files / "controller.csv", "--column", "Z_mm", "--target", "tcp",
                           "--no-align", "--offset", OFFSET_S, "--remove", "first", "-o", out)
    assert rc == 0, err
    stats = json.loads((out / "stats.json").read_text())
    assert stats["offset"]["source"] == "given" and stats["offset"]["offset_s"] == OFFSET_S
    assert stats["offset"]["sigma_offset_s"] is None
    assert stats["vision"]["sigma_column"] is None  # sigma_dZ_mm does not belong to Z_mm
    _, a = _read_csv(out / "aligned.csv")
    assert a[0, 1] == 0.0 and a[0, 2] == 0.0  # --remove first
    # the exact offset: residual is noise, within 5 sigma everywhere up to the first sample's noise
    assert stats["statistics"]["std_mm"] == pytest.approx(SIGMA_MM, rel=0.08)

    # without any alignment 0.1234 s of motion remain: the residual is many times the noise
    out2 = tmp_path / "raw"
    rc, _, err = _run(capsys, vis, files / "controller.csv", "--column", "Z_mm", "--target", "tcp",
                      "--no-align", "-o", out2)
    assert rc == 0, err
    stats = json.loads((out2 / "stats.json").read_text())
    assert stats["offset"]["source"] == "none"
    assert stats["statistics"]["rms_mm"] > 10 * SIGMA_MM


def test_prior_offset_and_drift(files, tmp_path, capsys):
    """A reference 5.1234 s off: --offset 5 centres the search; --drift estimates a (zero) drift."""
    out = tmp_path / "far"
    rc, stdout, err = _run(capsys, files / "targets.csv", files / "far.csv", "--vision-column", "dZ_mm",
                           "--reference-column", "Z_mm", "--target", "tcp", "--offset", 5.0, "--max-offset", 0.5,
                           "--drift", "-o", out)
    assert rc == 0, err
    off = json.loads((out / "stats.json").read_text())["offset"]
    assert off["prior_offset_s"] == 5.0
    assert abs(off["offset_s"] - (5.0 + OFFSET_S)) < 1e-3
    assert off["method"].startswith("xcorr+lsq+segments(")
    assert abs(off["drift"]) < 4 * off["sigma_drift"]  # no drift in the data
    assert -5.5 < off["t_ref_s"] < 8.0  # on the reference's own clock
    assert "drift_ppm" in stdout


@pytest.mark.parametrize("args, message", [
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm"], "holds 2 targets (tcp, boom); choose one"),
    (["--column", "dZ_mm", "--target", "tcp"], "no column 'dZ_mm' (--column)"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "arm"], "no target 'arm'"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_m", "--target", "tcp"], "units differ"),
    (["--target", "tcp"], "--column: required"),
    (["--column", "Z_mm", "--no-align", "--drift"], "--drift: needs --align"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "--max-offset", "0"],
     "--max-offset 0: expected a positive time"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "--max-offset", "9"],
     "--max-offset 9: too large for the record"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "--band", "1", "45"],
     "--band (1.0, 45.0): expected frequencies below 30 Hz, the Nyquist frequency of the slower stream"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "--sigma-column", "s"],
     "no column 's' (--sigma-column)"),
    (["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "--band", "5", "2"],
     "expected LO < HI"),
])
def test_errors(files, tmp_path, capsys, args, message):
    out = tmp_path / "never"
    rc, _, err = _run(capsys, files / "targets.csv", files / "controller.csv", *args, "-o", out)
    assert rc == 1
    assert message in _one_line_error(err)
    assert not out.exists()  # nothing written on failure


def test_errors_from_the_data(files, tmp_path, capsys):
    out = tmp_path / "never"
    common = ["--vision-column", "dZ_mm", "--reference-column", "Z_mm", "--target", "tcp", "-o", out]
    rc, _, err = _run(capsys, files / "targets.csv", files / "flat.csv", *common)
    assert rc == 1 and f"{files / 'flat.csv'} Z_mm: flat signal" in _one_line_error(err)
    # 5.1 s off and no prior: the tones alone correlate by only ~0.34 at a wrong lag (< 0.5 needed)
    rc, _, err = _run(capsys, files / "targets.csv", files / "far.csv", *common)
    assert rc == 1 and "too little common motion" in _one_line_error(err)
    rc, _, err = _run(capsys, files / "targets.csv", files / "far.csv", *common[:-2], "--offset", 60, "-o", out)
    assert rc == 1 and "no overlap" in _one_line_error(err)
    rc, _, err = _run(capsys, files / "missing.csv", files / "controller.csv", *common)
    assert rc == 1 and "vision file not found" in _one_line_error(err)
    assert not out.exists()
