"""``optivib calibrate-angular`` end to end, through ``optivib.cli.main.main`` (the console-script
entry point, which turns an OptivibError into one line ``optivib calibrate-angular: error: ...``
with exit status 1).  The numbers themselves are tested in tests/calib/test_angular.py; here the
YAML must hold exactly the library's result, and bad input must leave no file behind.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from optivib.calib import calibrate_angular
from optivib.cli.main import main

ARCSEC = math.pi / 648000.0
GON = math.pi / 200.0


def write_table(path: Path, a_hz=1.9627, a_v=1.9632, *, seed=1, n_frames=20, unit="gon", series=True,
                valid=False) -> Path:
    """CSV with an Hz and a V series (21 positions each, every 30" over +-5'), truth as in
    tests/calib/test_angular.py: x = 160 - dHz sin V / a_hz, y = 120 + dV / a_v, noise 1" / 0.02 px."""
    rng = np.random.default_rng(seed)
    f = {"gon": GON, "deg": math.pi / 180, "arcsec": ARCSEC}[unit]
    hz0, v0 = 123.4567 * GON, 100.0 * GON
    head = ["position", f"hz_{unit}", f"v_{unit}", "x_px", "y_px"] + (["series"] if series else []) + \
        (["valid"] if valid else [])
    lines = [",".join(head)]
    for axis in ("hz", "v"):
        for k, o in enumerate(np.arange(-300.0, 300.1, 30.0) * ARCSEC):
            dh, dv = (o, 0.0) if axis == "hz" else (0.0, o)
            for _ in range(n_frames):
                hz = hz0 + dh + rng.normal(0, ARCSEC)
                v = v0 + dv + rng.normal(0, ARCSEC)
                x = 160.0 - dh * math.sin(v0 + dv) / (a_hz * ARCSEC) + rng.normal(0, 0.02)
                y = 120.0 + dv / (a_v * ARCSEC) + rng.normal(0, 0.02)
                row = [f"{axis}{k:02d}", f"{hz / f:.12f}", f"{v / f:.12f}", f"{x:.5f}", f"{y:.5f}"]
                row += [axis] if series else []
                row += ["1"] if valid else []
                lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")
    return path


def run(capsys, *args) -> tuple[int, str, str]:
    rc = main(["calibrate-angular", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc: int, err: str, *fragments: str) -> None:
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("optivib calibrate-angular: error: "), err
    assert "Traceback" not in err
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture()
def out_dir(tmp_path) -> Path:
    d = tmp_path / "out"
    d.mkdir()
    return d


def test_end_to_end_yaml_png_and_summary(capsys, tmp_path, out_dir):
    table = write_table(tmp_path / "rotations.csv")
    rc, out, err = run(capsys, table, "-o", out_dir / "angular.yaml", "--plot", out_dir / "angular.png")
    assert rc == 0, err
    assert err == ""
    assert listing(out_dir) == ["angular.png", "angular.yaml"]  # no temporary files left
    assert (out_dir / "angular.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    doc = yaml.safe_load((out_dir / "angular.yaml").read_text())
    lib = calibrate_angular(table)
    # the YAML holds the library's numbers (safe_dump writes floats with repr: exact round trip)
    assert doc["arcsec_per_px_hz"] == lib.arcsec_per_px_hz
    assert doc["sigma_arcsec_per_px_hz"] == lib.sigma_arcsec_per_px_hz
    assert doc["arcsec_per_px_v"] == lib.arcsec_per_px_v
    assert doc["sigma_arcsec_per_px_v"] == lib.sigma_arcsec_per_px_v
    assert doc["arcsec_per_px"] == lib.arcsec_per_px and doc["sigma_arcsec_per_px"] == lib.sigma_arcsec_per_px
    # and the truth: 20 frames a position give sigma ~ 2.4e-4 * sqrt(100/20) = 5.4e-4 "/px; within 3 sigma
    assert abs(doc["arcsec_per_px_hz"] - 1.9627) < 3 * doc["sigma_arcsec_per_px_hz"]
    assert abs(doc["arcsec_per_px_v"] - 1.9632) < 3 * doc["sigma_arcsec_per_px_v"]
    t = doc["test"]
    assert t["significant"] is False and doc["square_pixels"] is True
    assert t["distribution"] == "student_t" and t["confidence"] == 0.99
    assert t["p_value"] == lib.test.p_value and t["statistic"] == lib.test.statistic and t["dof"] == lib.test.dof
    for axis, image_axis, sign in (("hz", "x_px", -1), ("v", "y_px", 1)):
        s = doc[axis]
        assert s["image_axis"] == image_axis and s["sign"] == sign
        assert s["n_positions"] == 21 and s["n_frames"] == 21 * 20
        assert s["residual_rms_px"] == getattr(lib, axis).residual_rms_px
        assert len(s["positions"]) == 21
        assert {"position", "n_frames", "offset_arcsec", "residual_px", "residual_arcsec"} <= set(s["positions"][0])
    assert doc["hz"]["zenith_corrected"] is True and doc["hz"]["zenith_angle_gon"] == pytest.approx(100.0, abs=1e-4)
    assert doc["settings"]["angle_units"] == {"hz": "gon", "v": "gon"}
    assert doc["settings"]["zenith_correction"] is True and doc["settings"]["series_source"] == "column"
    assert {"optivib", "numpy", "scipy"} <= set(doc["versions"])

    assert f"combined: {lib.arcsec_per_px:.5f} +/- {lib.sigma_arcsec_per_px:.5f}" in out
    assert f"--angular-resolution {lib.arcsec_per_px:.5f}" in out
    assert "not significant at 99 %" in out


def test_plot_is_optional_and_options_reach_the_library(capsys, tmp_path, out_dir):
    table = write_table(tmp_path / "t.csv", unit="deg", series=False)
    rc, out, err = run(capsys, table, "-o", out_dir / "a.yml", "--no-zenith-correction", "--confidence", "0.95")
    assert rc == 0, err
    assert listing(out_dir) == ["a.yml"]
    doc = yaml.safe_load((out_dir / "a.yml").read_text())
    lib = calibrate_angular(table, correct_zenith=False, confidence=0.95)
    assert doc["arcsec_per_px_hz"] == lib.arcsec_per_px_hz
    assert doc["test"]["confidence"] == 0.95 and doc["settings"]["zenith_correction"] is False
    assert doc["settings"]["angle_units"] == {"hz": "deg", "v": "deg"}
    assert doc["settings"]["series_source"] == "inferred"
    assert "no zenith correction" in out


def test_significant_difference_gives_no_combined_value(capsys, tmp_path, out_dir):
    table = write_table(tmp_path / "t.csv", 1.96, 2.00)
    rc, out, err = run(capsys, table, "-o", out_dir / "a.yaml")
    assert rc == 0, err
    doc = yaml.safe_load((out_dir / "a.yaml").read_text())
    # 0.04 "/px apart against sigma ~5e-4: t ~ 50
    assert doc["test"]["significant"] is True and doc["square_pixels"] is False
    assert doc["arcsec_per_px"] is None and doc["sigma_arcsec_per_px"] is None
    assert "pixels not square" in out


def test_help_says_what_track_takes(capsys):
    rc = main(["calibrate-angular", "--help"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "--angular-resolution" in out and "arcsec_per_px" in out
    assert main(["--help"]) == 0
    assert "calibrate-angular" in capsys.readouterr().out


# -- bad input: one line, exit 1, nothing written ----------------------------------------------

def test_missing_column(capsys, tmp_path, out_dir):
    p = tmp_path / "t.csv"
    p.write_text("position,hz_gon,v_gon,x_px\na,1,100,2\n")
    rc, out, err = run(capsys, p, "-o", out_dir / "a.yaml", "--plot", out_dir / "a.png")
    assert_one_line_error(rc, err, f"{p}: missing column 'y_px'")
    assert listing(out_dir) == [] and out == ""


def test_non_numeric_angle_names_row_and_column(capsys, tmp_path, out_dir):
    p = write_table(tmp_path / "t.csv", valid=True)
    lines = p.read_text().splitlines()
    f = lines[6].split(",")  # line 7 of the file = row 7
    f[2] = "1OO.0"  # V with letters O
    lines[6] = ",".join(f)
    f = lines[9].split(",")  # row 10 is invalid: its garbage is never read
    f[1], f[-1] = "lost", "0"
    lines[9] = ",".join(f)
    p.write_text("\n".join(lines) + "\n")
    rc, out, err = run(capsys, p, "-o", out_dir / "a.yaml", "--plot", out_dir / "a.png")
    assert_one_line_error(rc, err, f"{p}: row 7, column 'v_gon': got '1OO.0', expected a number")
    assert listing(out_dir) == []


def test_too_few_positions(capsys, tmp_path, out_dir):
    p = write_table(tmp_path / "t.csv", n_frames=2)
    lines = [ln for ln in p.read_text().splitlines() if not ln.startswith(("v02", "v1", "v03", "v04", "v05", "v06",
                                                                           "v07", "v08", "v09", "v2"))]
    p.write_text("\n".join(lines) + "\n")  # V series left with v00, v01
    rc, out, err = run(capsys, p, "-o", out_dir / "a.yaml", "--plot", out_dir / "a.png")
    assert_one_line_error(rc, err, "the V series has 2 telescope position(s) (v00, v01): expected at least 3")
    assert listing(out_dir) == []


def test_option_errors(capsys, tmp_path, out_dir):
    table = write_table(tmp_path / "t.csv", n_frames=2)
    rc, _, err = run(capsys, table, "-o", out_dir / "a.txt")
    assert_one_line_error(rc, err, "expected a .yaml or .yml file name")
    rc, _, err = run(capsys, table, "-o", out_dir / "a.yaml", "--confidence", "1.2")
    assert_one_line_error(rc, err, "--confidence 1.2: expected a probability between 0 and 1")
    rc, _, err = run(capsys, table, "-o", out_dir / "a.yaml", "--angle-unit", "deg")
    assert_one_line_error(rc, err, "column 'hz_gon' is in gon but --angle-unit deg was given")
    rc, _, err = run(capsys, table, "-o", out_dir / "a.yaml", "--plot", out_dir / "a.xyz")
    assert_one_line_error(rc, err, "unsupported figure format '.xyz'")
    rc, _, err = run(capsys, table, "-o", tmp_path / "t.csv" / "a.yaml")
    assert_one_line_error(rc, err, "cannot create output folder", "t.csv is not a folder")
    rc, _, err = run(capsys, table, "-o", tmp_path / "new" / "a.yaml")  # a missing folder is created
    assert rc == 0 and (tmp_path / "new" / "a.yaml").is_file(), err
    rc, _, err = run(capsys, tmp_path / "missing.csv", "-o", out_dir / "a.yaml")
    assert_one_line_error(rc, err, "missing.csv: file not found")
    assert listing(out_dir) == []
