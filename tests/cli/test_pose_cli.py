"""``optivib pose`` end to end on rendered frames written by the test (npy stack and PNG folder)."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

from optivib.calib import CameraModel
from optivib.cli.main import main
from optivib.pose import render_planar_marker

K = np.array([[800.0, 0, 319.5], [0, 800, 239.5], [0, 0, 1]])
CAM = CameraModel(K, np.zeros(5), (480, 640))


def _aruco_frames(n, marker_id=7, size_m=0.1, seed=0):
    m = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), marker_id, 600)
    tex = np.pad(m, 100, constant_values=255).astype(np.float32) * 0.8 + 20
    rng = np.random.default_rng(seed)
    out, ts = [], []
    for k in range(n):
        R = Rot.from_rotvec([0.5, 0.2 + 0.01 * k, 0]).as_matrix()
        t = np.array([0.0, 0.0, 0.8 + 0.002 * k])
        img = render_planar_marker(tex, size_m / 600, R, t, CAM, (480, 640), supersample=4)
        out.append(np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8))
        ts.append(t)
    return np.array(out), np.array(ts)


@pytest.fixture()
def setup(tmp_path):
    cam = tmp_path / "camera.yaml"
    CAM.to_yaml(cam)
    frames, ts = _aruco_frames(5)
    frames[3] = 128  # no marker
    np.save(tmp_path / "stack.npy", frames)
    return tmp_path, cam, frames, ts


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_pose_npy_end_to_end(setup, capsys):
    tmp, cam, frames, ts = setup
    out = tmp / "pose.csv"
    rc = main(["-q", "pose", str(tmp / "stack.npy"), "--camera", str(cam), "--marker", "aruco",
               "--marker-size", "100", "--fps", "50", "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    rows = _read(out)
    assert list(rows[0])[:10] == ["t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "valid", "reason"]
    assert "sigma_rz_rad" in rows[0] and "cov_x_rx_m_rad" in rows[0] and "cov_rz_rz_rad2" in rows[0]
    assert [r["reason"] for r in rows] == ["ok", "ok", "ok", "not_found", "ok"]
    assert rows[3]["x_m"] == "" and rows[3]["valid"] == "0"
    assert float(rows[1]["t_s"]) == pytest.approx(0.02)
    for k in (0, 1, 2, 4):
        p = np.array([float(rows[k][c]) for c in ("x_m", "y_m", "z_m")])
        assert np.linalg.norm(p - ts[k]) < 0.01
        assert 0 < float(rows[k]["sigma_z_m"]) < 0.01
        assert float(rows[k]["cov_z_z_m2"]) == pytest.approx(float(rows[k]["sigma_z_m"]) ** 2, rel=1e-4)


def test_pose_png_folder(setup):
    tmp, cam, frames, ts = setup
    d = tmp / "frames"
    d.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(d / f"f{k}.png"), f)
    out = tmp / "p.csv"
    assert main(["-q", "pose", str(d), "--camera", str(cam), "--marker", "aruco", "--marker-size", "100",
                 "--id", "7", "-o", str(out)]) == 0
    assert [r["valid"] for r in _read(out)] == ["1", "1", "1", "0", "1"]


@pytest.mark.parametrize("args, msg", [
    (["--camera", "MISSING", "--marker", "aruco", "--marker-size", "100"], "--camera"),
    (["--marker", "aruco", "--marker-size", "100", "--dictionary", "DICT_NOPE"], "unknown marker dictionary"),
    (["--marker", "aruco", "--marker-size", "100", "--id", "9"], "never found"),
    (["--marker", "checkerboard", "--board", "6x5"], "--square"),
])
def test_pose_bad_input(setup, capsys, args, msg):
    tmp, cam, _, _ = setup
    if "--camera" not in args:
        args = ["--camera", str(cam), *args]
    out = tmp / "bad.csv"
    rc = main(["-qq", "pose", str(tmp / "stack.npy"), *args, "-o", str(out)])  # errors only (-q: warnings too)
    err = capsys.readouterr().err.strip()
    assert rc == 1, err
    assert err.startswith("optivib pose: error:") and msg in err and "\n" not in err
    assert not out.exists()
