"""``optivib fuse`` end to end, through ``optivib.cli.main.main``, on generic pose CSVs written here."""

import csv
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib.cli.main import main

DT = 0.02
N = 600  # 12 s at 50 Hz
SIG_A = np.array([4e-3, 6e-3, 2e-3, *np.radians([0.3, 0.2, 0.5])])  # A: noisy in position
SIG_B = np.array([2e-3, 2.5e-3, 3e-3, *np.radians([0.8, 0.6, 1.0])])  # B: noisy in orientation
OUTPUTS = {"fused.csv", "errors.md", "errors.json", "transitions.csv", "trajectories.png", "dof.png"}


def _truth(t):
    p = np.stack([0.5 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t), 0.1 + 0.01 * t], axis=1)
    r = Rotation.from_euler("xyz", np.stack([0.2 * np.sin(0.4 * t), 0.15 * np.cos(0.3 * t),
                                             0.3 + 0.4 * np.sin(0.25 * t)], axis=1))
    return p, r


def _write(path, t, p, q, keep=None):
    """Generic pose CSV ``t_s,x_m,y_m,z_m,qx,qy,qz,qw`` (rows outside ``keep`` omitted: a dropout)."""
    keep = np.ones(t.size, bool) if keep is None else keep
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"])
        for k in np.flatnonzero(keep):
            w.writerow([f"{t[k]:.6f}", *(f"{v:.9f}" for v in p[k]), *(f"{v:.12f}" for v in q[k])])
    return path


def _scene(tmp_path, *, frame_R=None, frame_t=None, t_offset_b=0.0):
    """Reference and two noisy sources (A missing 2-3 s); optionally sources expressed in another frame
    ``x_src = R^T (x_ref - t)``."""
    t = np.arange(N) * DT
    p, r = _truth(t)
    ref = _write(tmp_path / "ref.csv", t, p, r.as_quat())
    paths = []
    for name, sig, seed, keep in (("A", SIG_A, 1, ~((t >= 2.0 - 1e-9) & (t < 3.0 - 1e-9))), ("B", SIG_B, 2, None)):
        n = np.random.default_rng(seed).normal(size=(N, 6)) * sig
        ps, rs = p + n[:, :3], Rotation.from_rotvec(n[:, 3:]) * r
        if frame_R is not None:
            Rf = Rotation.from_matrix(frame_R)
            ps, rs = (ps - frame_t) @ frame_R, Rf.inv() * rs
        tt = t + (t_offset_b if name == "B" else 0.0)
        paths.append(_write(tmp_path / f"{name}.csv", tt, ps, rs.as_quat(), keep))
    return paths, ref


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib fuse: error: ")
    return lines[0]


def test_end_to_end(tmp_path, capsys):
    (a, b), ref = _scene(tmp_path)
    out = tmp_path / "out"
    rc = main(["fuse", str(a), str(b), "--reference", str(ref), "--calibration-window", "0", "12",
               "--max-age", "0.03", "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert {p.name for p in out.iterdir()} == OUTPUTS  # and no temporary files left behind
    with open(out / "fused.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "state", "sigma_x_m", "sigma_y_m",
                             "sigma_z_m", "sigma_rx_rad", "sigma_ry_rad", "sigma_rz_rad", "used_A", "used_B"]
    assert len(rows) == N
    states = [r["state"] for r in rows]
    # A's rows 2.00-2.98 s are missing (50 union samples): with --max-age 0.03 (and so --max-gap 0.03) the
    # fallback covers all of them; none is interpolated across the gap
    assert states.count("B_ONLY") == 50 and set(states) == {"FUSED", "B_ONLY"}
    with open(out / "transitions.csv", newline="") as f:
        tr = list(csv.reader(f))
    assert tr == [["t_s", "from_state", "to_state"], ["2.000000000", "FUSED", "B_ONLY"],
                  ["3.000000000", "B_ONLY", "FUSED"]]
    rec = json.loads((out / "errors.json").read_text())
    assert [e["name"] for e in rec["errors"]] == ["A", "B", "fused"]
    rms = {e["name"]: np.array(list(e["rms"].values())) for e in rec["errors"]}
    # on the FUSED rows the fused pose beats both sources per DOF (the table's "fused" column also holds
    # the B_ONLY rows, 8 % of the record, where the orientation error is B's: that can exceed A's)
    fz = np.array([s == "FUSED" for s in states])
    t = np.array([float(r["t_s"]) for r in rows])[fz]
    p, r = _truth(t)
    pos = np.array([[float(r_[c]) for c in ("x_m", "y_m", "z_m")] for r_, k in zip(rows, fz) if k])
    quat = np.array([[float(r_[c]) for c in ("qx", "qy", "qz", "qw")] for r_, k in zip(rows, fz) if k])
    e = np.hstack([(pos - p) * 1e3, np.degrees((Rotation.from_quat(quat) * r.inv()).as_rotvec())])
    rms_fused = np.sqrt(np.mean(e ** 2, axis=0))
    assert np.all(rms_fused <= np.minimum(rms["A"], rms["B"])), (rms_fused, rms)
    # the sigma columns predict it (within 20 %: 552 samples, sd of an RMS ~3 %)
    sig = np.array([[float(r_[c]) for c in ("sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_rx_rad", "sigma_ry_rad",
                                            "sigma_rz_rad")] for r_, k in zip(rows, fz) if k])[0]
    np.testing.assert_allclose(rms_fused, np.concatenate([sig[:3] * 1e3, np.degrees(sig[3:])]), rtol=0.2)
    # B's x weight from the reference ~ (1/2^2)/(1/2^2 + 1/4^2) = 0.8 (552 + 600 samples: +-0.03)
    assert abs(rec["weights"]["weights"]["B"]["x"] - 0.8) < 0.05
    md = (out / "errors.md").read_text()
    assert "Mean absolute errors" in md and "| W_i |" in md
    assert "Maximum absolute errors" in cap.out


def test_default_max_age_detects_the_dropout(tmp_path, capsys):
    # default --max-age: 1.5 x the median sample interval (0.02 s) = 0.03 s, the value used above
    (a, b), ref = _scene(tmp_path)
    out = tmp_path / "out"
    assert main(["fuse", str(a), str(b), "--reference", str(ref), "-o", str(out)]) == 0, capsys.readouterr().err
    rec = json.loads((out / "errors.json").read_text())
    assert rec["max_age_s"] == pytest.approx(0.03)
    # 48 union samples where A has none, plus the 2 of B's times right at the gap's edges: A's bracketing
    # samples there span the gap, and interpolating would blend in A's pose from its far side (the default
    # --max-gap, = --max-age, makes them dropouts)
    assert rec["state_fraction"] == pytest.approx({"FUSED": 550 / 600, "B_ONLY": 50 / 600})
    # --max-age inf interpolates across the gap: never a fallback
    assert main(["fuse", str(a), str(b), "--reference", str(ref), "--max-age", "inf", "-o", str(out)]) == 0
    assert json.loads((out / "errors.json").read_text())["state_fraction"] == {"FUSED": 1.0}


def test_align_frames(tmp_path, capsys):
    R = Rotation.from_euler("xyz", [10, -20, 70], degrees=True).as_matrix()
    (a, b), ref = _scene(tmp_path, frame_R=R, frame_t=np.array([1.0, -2.0, 0.5]))
    out = tmp_path / "out"
    rc = main(["fuse", str(a), str(b), "--reference", str(ref), "--align-frames", "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    rec = json.loads((out / "errors.json").read_text())
    assert set(rec["alignment"]) == {"A", "B"}
    fused = [e for e in rec["errors"] if e["name"] == "fused"][0]
    # after alignment the errors are the noise again. Expected fused RMS (92 % FUSED rows, 8 % B_ONLY rows
    # in A's dropout): position <= sqrt(0.92 * 1.9^2 + 0.08 * 2.5^2) = 2.0 mm, orientation (rz)
    # sqrt(0.92 * 0.45^2 + 0.08 * 1.0^2) = 0.52 deg; bounds with margin for noise and the fit: 3 mm, 0.7 deg
    assert max(list(fused["rms"].values())[:3]) < 3.0
    assert max(list(fused["rms"].values())[3:]) < 0.7
    # without alignment the frames disagree by metres
    out2 = tmp_path / "out2"
    assert main(["fuse", str(a), str(b), "--reference", str(ref), "-o", str(out2)]) == 0
    rec2 = json.loads((out2 / "errors.json").read_text())
    assert list(rec2["errors"][0]["mean_abs"].values())[0] > 100.0


def test_sources_never_overlapping_reference(tmp_path, capsys):
    (a, b), ref = _scene(tmp_path, t_offset_b=1000.0)
    out = tmp_path / "out"
    rc = main(["fuse", str(a), str(b), "--reference", str(ref), "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1
    assert "source B" in line and "never overlaps the reference" in line
    assert not out.exists()


@pytest.mark.parametrize("args, match", [
    (["--weights", "covariance"], "has no covariance"),
    (["--calibration-window", "5", "1"], "expected finite T0 < T1"),
    (["--calibration-window", "100", "200"], "in the calibration window"),
    (["--max-age", "-1"], "--max-age -1: expected a time >= 0"),
    (["--scale"], "--scale: only used with --align-frames"),
    (["--format", "tum"], "ref.csv"),
])
def test_error_exits(tmp_path, capsys, args, match):
    (a, b), ref = _scene(tmp_path)
    out = tmp_path / "out"
    rc = main(["fuse", str(a), str(b), "--reference", str(ref), *args, "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and match in line, line
    assert not out.exists()


def test_missing_file(tmp_path, capsys):
    (a, b), ref = _scene(tmp_path)
    rc = main(["fuse", str(a), str(tmp_path / "nope.csv"), "--reference", str(ref), "-o", str(tmp_path / "o")])
    _one_line_error(capsys.readouterr().err)
    assert rc == 1


def _write_kitti(path, p, r):
    M = np.concatenate([r.as_matrix(), p[:, :, None]], axis=2).reshape(len(p), 12)
    path.write_text("".join(" ".join(f"{v:.9e}" for v in row) + "\n" for row in M))
    return path


def test_kitti_files_without_times_pair_by_index(tmp_path, capsys):
    """KITTI's own evaluation pairs poses by index: two files of the same length and no times.txt are fused
    and compared pose by pose, and the output says so; files of different lengths are a one-line error."""
    t = np.arange(N) * DT
    p, r = _truth(t)
    d = tmp_path / "kitti"
    d.mkdir()
    ref = _write_kitti(d / "gt.txt", p, r)
    n = np.random.default_rng(3).normal(size=(N, 6)) * np.r_[[2e-3] * 3, [np.radians(0.2)] * 3]
    est = _write_kitti(d / "est.txt", p + n[:, :3], Rotation.from_rotvec(n[:, 3:]) * r)
    out = tmp_path / "out"
    assert main(["fuse", str(est), "--reference", str(ref), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "paired by index, t = pose number" in err and f"{N} poses each" in err
    rec = json.loads((out / "errors.json").read_text())
    e = [x for x in rec["errors"] if x["name"] == "est"][0]
    # pose-by-pose: the error is the added noise, 2 mm per axis (x1000: mm); 600 samples know it to 3 %
    for v in list(e["rms"].values())[:3]:
        assert v == pytest.approx(2.0, rel=0.12)
    _write_kitti(d / "short.txt", p[:-5], r[:-5])
    rc = main(["fuse", str(d / "short.txt"), "--reference", str(ref), "-o", str(tmp_path / "o2")])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and "pair by index" in line and f"({N - 5} poses)" in line and "times.txt" in line


def test_ape_rpe_in_the_outputs_and_bad_deltas(tmp_path, capsys):
    (a, b), ref = _scene(tmp_path)
    out = tmp_path / "out"
    assert main(["fuse", str(a), str(b), "--reference", str(ref), "--association", "nearest", "--max-diff",
                 "0.005", "--rpe-delta", "10frames", "-o", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "APE and RPE" in stdout and "nearest, max diff 0.005 s" in stdout
    ev = {e["name"]: e for e in json.loads((out / "errors.json").read_text())["evaluation"]}
    assert set(ev) == {"A", "B", "fused"}
    # same time base: every valid pose of A pairs exactly (600 minus its 50-sample dropout)
    assert ev["A"]["pairs"] == N - 50 and ev["A"]["rpe"]["unit"] == "frames"
    # APE translation of B: the norm of its 3-axis noise (2, 2.5, 3 mm): sqrt(sum) = 4.4 mm, within 10 %
    assert ev["B"]["ape"]["translation_m"]["rmse"] == pytest.approx(np.sqrt(np.sum(SIG_B[:3] ** 2)), rel=0.1)
    assert "APE and RPE" in (out / "errors.md").read_text()
    for bad in ("10", "0frames", "1 km", "-1s"):
        rc = main(["fuse", str(a), "--reference", str(ref), "--rpe-delta", bad, "-o", str(tmp_path / "o2")])
        line = _one_line_error(capsys.readouterr().err)
        assert rc == 1 and "--rpe-delta" in line and "frames, s or m" in line
