"""``optivib kinematics`` end to end, through ``optivib.cli.main.main`` (bad input: one line
``optivib kinematics: error: ...``, exit status 1, no output file).

Ground truth of the positions: Yang et al. Eq. 9 (``concrete_pump_closed_form``); the numbers of
the D-H chain itself are tested in tests/kinematics/test_dh.py.  tcp.csv holds 12 significant
digits: |X| <= 15000 mm -> 1e-8 mm resolution, quaternion components 1e-12, so 1e-6 mm and 1e-10
are rounding bounds with margin.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml

from optivib.cli.main import main
from optivib.kinematics import concrete_pump_closed_form, load_model

HEADER = ["t_s", "X_mm", "Y_mm", "Z_mm", "qx", "qy", "qz", "qw", "within_limits", "violated"]
N = 40


def joint_samples_deg(n=N, seed=7):
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(-90, 90, n), rng.uniform(0, 88, n), rng.uniform(-180, 0, n),
                         rng.uniform(-60, 180, n)])
    q[5, 1] = 95.0                # phi1 beyond 88
    q[9] = [100.0, 45.0, 10.0, -70.0]  # phi0, phi2, phi3 beyond
    return q


def write_csv(path, header, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


@pytest.fixture
def encoders(tmp_path):
    q = joint_samples_deg()
    t = np.arange(N) * 0.01
    p = write_csv(tmp_path / "encoders.csv", ["t_s", "phi0", "phi1", "phi2", "phi3", "pressure_bar"],
                  [[f"{t[i]:.2f}", *(repr(float(v)) for v in q[i]), "180.5"] for i in range(N)])
    return p, t, q


def read_tcp(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib kinematics: error: "), lines[0]
    return lines[0]


def test_end_to_end_mm_and_quaternion(encoders, tmp_path, capsys):
    path, t, q_deg = encoders
    out = tmp_path / "tcp.csv"
    rc = main(["kinematics", str(path), "--model", "concrete-pump", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary files
    header, rows = read_tcp(out)
    assert header == HEADER
    assert len(rows) == N
    num = np.array([r[:8] for r in rows], dtype=float)
    np.testing.assert_allclose(num[:, 0], t, atol=1e-12)
    q_rad = np.deg2rad(q_deg)
    np.testing.assert_allclose(num[:, 1:4], concrete_pump_closed_form(q_rad) * 1e3, rtol=0, atol=1e-6)
    np.testing.assert_allclose(num[:, 4:8], load_model("concrete-pump").fk(q_rad).quaternion_xyzw, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(num[:, 4:8], axis=1), 1.0, atol=1e-10)
    within = [r[8] for r in rows]
    violated = [r[9] for r in rows]
    assert within[5] == "0" and violated[5] == "phi1"
    assert within[9] == "0" and violated[9] == "phi0;phi2;phi3"
    assert all(w == "1" and v == "" for i, (w, v) in enumerate(zip(within, violated)) if i not in (5, 9))
    # beyond the limits is flagged and warned about, not an error
    assert "2 of 40 samples have joint values beyond the limits" in captured.err
    assert "phi0: 1, phi1: 1, phi2: 1, phi3: 1" in captured.err
    assert f"{out}: 40 samples" in captured.out


def test_radians_joint_mapping_and_invalid_rows(tmp_path, capsys):
    q_deg = joint_samples_deg(seed=8)[:, [2, 0, 3, 1]]  # columns in another order, other names
    rows = [[f"{i * 0.02:.2f}", *(repr(float(v)) for v in np.deg2rad(q_deg[i])), "1"] for i in range(N)]
    rows[3][-1] = "0"          # flagged invalid in the file
    rows[4][2] = ""            # empty cell
    path = write_csv(tmp_path / "log.csv", ["t_s", "arm2", "slew", "arm3", "arm1", "valid"], rows)
    out = tmp_path / "tcp.csv"
    rc = main(["kinematics", str(path), "--model", "concrete-pump", "--angle-unit", "rad",
               "--joint", "phi0=slew", "--joint", "phi1=arm1", "--joint", "phi2=arm2", "--joint", "phi3=arm3",
               "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    _, rows_out = read_tcp(out)
    num = np.array([r[:8] for r in rows_out], dtype=float)
    q_rad = np.deg2rad(q_deg[:, [1, 3, 0, 2]])
    ok = np.ones(N, bool)
    ok[[3, 4]] = False
    np.testing.assert_allclose(num[ok, 1:4], concrete_pump_closed_form(q_rad[ok]) * 1e3, atol=1e-6)
    assert np.isnan(num[~ok, 1:]).all()


def test_crane_preset_and_yaml_model_with_prismatic_joint(tmp_path, capsys):
    crane = load_model("crane-6dof")
    rng = np.random.default_rng(9)
    q = rng.uniform(-0.5, 0.5, size=(12, 6))
    path = write_csv(tmp_path / "crane.csv", ["t_s", *crane.joint_names],
                     [[str(i), *(repr(float(v)) for v in q[i])] for i in range(12)])
    out = tmp_path / "crane_tcp.csv"
    assert main(["kinematics", str(path), "--model", "crane-6dof", "--angle-unit", "rad", "-o", str(out)]) == 0
    num = np.array([r[:8] for r in read_tcp(out)[1]], dtype=float)
    np.testing.assert_allclose(num[:, 1:4], crane.fk(q).position_m * 1e3, atol=1e-6)

    # a boom with a telescope: the prismatic column is a length (mm by default)
    model = {"name": "telescope", "convention": "standard", "units": {"length": "m", "angle": "deg"},
             "links": [{"name": "slew", "type": "revolute", "d": 1.0, "a": 0, "alpha": 90},
                       {"name": "ext", "type": "prismatic", "d": 0.5, "a": 0, "alpha": 0, "limits": [0, 2]}]}
    yml = tmp_path / "telescope.yaml"
    yml.write_text(yaml.safe_dump(model))
    slew = np.linspace(-60, 60, 10)
    ext_mm = np.linspace(0, 2500, 10)  # the last ones beyond 2 m
    path = write_csv(tmp_path / "tele.csv", ["t_s", "slew", "ext"],
                     [[str(i), repr(float(slew[i])), repr(float(ext_mm[i]))] for i in range(10)])
    out = tmp_path / "tele_tcp.csv"
    assert main(["kinematics", str(path), "--model", str(yml), "-o", str(out)]) == 0
    _, rows = read_tcp(out)
    num = np.array([r[:8] for r in rows], dtype=float)
    r_mm = 500.0 + ext_mm
    s = np.deg2rad(slew)
    np.testing.assert_allclose(num[:, 1:4], np.column_stack([r_mm * np.sin(s), -r_mm * np.cos(s),
                                                             np.full(10, 1000.0)]), atol=1e-6)
    assert [r[9] for r in rows] == [""] * 8 + ["ext", "ext"]


@pytest.mark.parametrize("case", ["missing columns", "non-numeric", "empty file", "header only",
                                  "unknown model", "bad joint option", "unknown joint", "output folder blocked",
                                  "bad model file", "length column for an angle"])
def test_errors_exit_1_one_line_no_output(case, encoders, tmp_path, capsys):
    path, _, q = encoders
    out = tmp_path / "tcp.csv"
    args = ["kinematics", str(path), "--model", "concrete-pump", "-o", str(out)]
    if case == "missing columns":
        path = write_csv(tmp_path / "short.csv", ["t_s", "phi0", "phi1"],
                         [[str(i), "0", "10"] for i in range(N)])
        args[1] = str(path)
        expect = ["no column 'phi2', 'phi3'", "missing: phi2, phi3", "--joint NAME=COLUMN"]
    elif case == "non-numeric":
        lines = path.read_text().splitlines()
        cells = lines[7].split(",")
        cells[3] = "abc"  # phi2 of file line 8 (the header is line 1)
        lines[7] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
        expect = ["line 8", "column 'phi2' is 'abc', expected a number"]
    elif case == "empty file":
        path.write_text("")
        expect = ["empty file"]
    elif case == "header only":
        path.write_text("t_s,phi0,phi1,phi2,phi3\n")
        expect = ["0 rows"]
    elif case == "unknown model":
        args[3] = "excavator"
        expect = ["model 'excavator': expected a preset (concrete-pump, crane-6dof) or a YAML model file"]
    elif case == "bad joint option":
        args += ["--joint", "phi1"]
        expect = ["--joint 'phi1': expected NAME=COLUMN"]
    elif case == "unknown joint":
        args += ["--joint", "phi9=x"]
        expect = ["the model has no joint 'phi9'; joints: phi0, phi1, phi2, phi3"]
    elif case == "output folder blocked":
        (tmp_path / "a_file").write_text("")
        out = tmp_path / "a_file" / "sub" / "tcp.csv"
        args[-1] = str(out)
        expect = [f"-o {out}: ", "cannot create output folder", "a_file is not a folder"]
    elif case == "bad model file":
        yml = tmp_path / "bad.yaml"
        yml.write_text("name: x\nconvention: standard\nunits: {length: mm, angle: deg}\n"
                       "links:\n  - {name: j, type: revolute, d: 1, a: 2}\n")
        args[3] = str(yml)
        expect = [f"{yml}: key 'links[0].alpha' missing"]
    elif case == "length column for an angle":
        text = path.read_text().replace("phi3", "phi3_mm", 1)
        path.write_text(text)
        args += ["--joint", "phi3=phi3_mm"]
        expect = ["column 'phi3_mm' is read as 'mm' but joint phi3 is revolute"]
    rc = main(args)
    captured = capsys.readouterr()
    assert rc == 1, captured
    line = one_line_error(captured.err)
    for e in expect:
        assert e in line, line
    assert not out.exists()


def test_help_lists_the_command(capsys):
    assert main(["--help"]) == 0
    assert "kinematics" in capsys.readouterr().out
    assert main(["kinematics", "--help"]) == 0
    assert "X_mm" in capsys.readouterr().out
