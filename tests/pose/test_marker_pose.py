"""Marker pose per frame (optivib.pose.marker_poses) on synthetic perspective renderings of known poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

from optivib._errors import OptivibError
from optivib.calib import CameraModel
from optivib.pose import left_jacobian_so3, marker_dictionary, marker_poses, render_planar_marker

K = np.array([[800.0, 0, 319.5], [0, 800, 239.5], [0, 0, 1]])
CAM = CameraModel(K, np.zeros(5), (480, 640))
SHAPE = (480, 640)


def aruco_texture(marker_id=7, dictionary=cv2.aruco.DICT_4X4_50, px=600):
    """Marker image with a one-module white quiet zone; returns (texture, metres per texture px per metre of side)."""
    m = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(dictionary), marker_id, px)
    pad = px // 6
    return np.pad(m, pad, constant_values=255).astype(np.float32), 1.0 / px


def checker_texture(board=(6, 5), q=60):
    """(cols+1) x (rows+1) squares of q px with a one-square white margin; inner-corner grid centred."""
    cols, rows = board
    sq = (np.add.outer(np.arange(rows + 1), np.arange(cols + 1)) % 2 == 0)
    img = np.where(sq, 0, 255).astype(np.float32)
    img = np.kron(img, np.ones((q, q), np.float32))
    return np.pad(img, q, constant_values=255), q


def render(tex, pix_m, R, t, rng, noise, ss=6):
    img = render_planar_marker(tex * 0.8 + 20, pix_m, R, t, CAM, SHAPE, supersample=ss)
    return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)


def rot_err_deg(q_est, R_true):
    ok = np.all(np.isfinite(q_est), axis=1)
    out = np.full(len(q_est), np.nan)
    out[ok] = np.degrees((Rot.from_quat(q_est[ok]) * Rot.from_matrix(R_true[ok]).inv()).magnitude())
    return out


def checker_sequence(n, seed, noise=2.0, board=(6, 5), square_m=0.02):
    rng = np.random.default_rng(seed)
    tex, q = checker_texture(board)
    cols, rows = board
    o = np.array([-(cols - 1) / 2 * square_m, -(rows - 1) / 2 * square_m, 0.0])
    frames, Rs, ts = [], [], []
    for k in range(n):
        rv = np.array([0.35, -0.25, 0.1]) + 0.02 * np.sin(0.7 * k + np.arange(3))
        t_c = np.array([0.01, -0.005, 0.6]) + 0.003 * np.sin(0.5 * k + np.arange(3))
        R = Rot.from_rotvec(rv).as_matrix()
        frames.append(render(tex, square_m / q, R, t_c, rng, noise))
        Rs.append(R)
        ts.append(R @ o + t_c)  # origin of the board frame = first inner corner
    return np.array(frames), np.array(Rs), np.array(ts)


def aruco_sequence(n, seed, size_m, rv0, t0, noise, amp_rad=0.0, amp_m=0.0, ss=6):
    rng = np.random.default_rng(seed)
    tex, frac = aruco_texture()
    frames, Rs, ts = [], [], []
    for k in range(n):
        R = Rot.from_rotvec(np.asarray(rv0) + amp_rad * np.sin(0.3 * k + np.arange(3))).as_matrix()
        t = np.asarray(t0) + amp_m * np.sin(0.2 * k + np.arange(3))
        frames.append(render(tex, size_m * frac, R, t, rng, noise, ss))
        Rs.append(R)
        ts.append(t)
    return np.array(frames), np.array(Rs), np.array(ts)


def _align_checker(traj, Rs, ts, board, square_m):
    """OpenCV may report the corners from the opposite end (180 deg about z): map the truth accordingly."""
    cols, rows = board
    far = np.array([(cols - 1) * square_m, (rows - 1) * square_m, 0.0])
    Rz = np.diag([-1.0, -1.0, 1.0])
    Rs2, ts2 = Rs.copy(), ts.copy()
    for k in np.flatnonzero(traj.valid):
        alt_t = Rs[k] @ far + ts[k]
        if np.linalg.norm(traj.position_m[k] - alt_t) < np.linalg.norm(traj.position_m[k] - ts[k]):
            Rs2[k], ts2[k] = Rs[k] @ Rz, alt_t
    return Rs2, ts2


def _dr(q_est, R_true):
    """Small rotation dr (frame-applied) from truth to estimate: R_est = exp(dr) R_true."""
    return (Rot.from_quat(q_est) * Rot.from_matrix(R_true).inv()).as_rotvec()


def test_left_jacobian_matches_finite_difference():
    rv = np.array([0.4, -0.9, 0.3])
    d = 1e-6
    R0 = Rot.from_rotvec(rv)
    J = np.column_stack([(Rot.from_rotvec(rv + d * e) * R0.inv()).as_rotvec() / d for e in np.eye(3)])
    assert np.allclose(J, left_jacobian_so3(rv), atol=1e-5)


def test_checkerboard_pose_accuracy_and_covariance_honesty():
    board, sq = (6, 5), 0.02
    frames, Rs, ts = checker_sequence(50, seed=3, board=board, square_m=sq)
    traj = marker_poses(frames, CAM, marker="checkerboard", board=board, square_mm=sq * 1e3, fps_hz=100.0)
    assert traj.frame == "camera" and traj.name == "marker"
    assert traj.valid.all(), set(traj.reason)
    assert np.allclose(traj.t_s, np.arange(50) / 100.0)
    Rs, ts = _align_checker(traj, Rs, ts, board, sq)
    e = np.hstack([traj.position_m - ts, _dr(traj.quat_xyzw, Rs)])
    sig = np.sqrt(np.diagonal(traj.cov, axis1=1, axis2=2))
    z = e / sig
    # translation within a few mm at 0.6 m, rotation within ~0.5 deg
    assert np.max(np.abs(e[:, :3])) < 5e-3
    assert np.degrees(np.max(np.linalg.norm(e[:, 3:], axis=1))) < 0.5
    chi2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(traj.cov), e)
    print("checker: sigma_px", traj.meta["corner_sigma_px"], "mean chi2 (6 dof)", chi2.mean(),
          "rms z", np.sqrt(np.mean(z ** 2, axis=0)))
    assert np.all(np.abs(z) < 6)
    # measured 5.9 (seed 3); the chi2_6 mean of 50 frames scatters by ~0.5, the rendering adds a little bias
    assert 3.5 < chi2.mean() < 10


def test_aruco_flip_resolved_by_temporal_consistency():
    # small (about 27 px), nearly fronto-parallel marker: the two IPPE solutions fit the noisy corners
    # about equally well, so the per-frame lowest-error choice jumps between them
    frames, Rs, ts = aruco_sequence(60, seed=1, size_m=0.04, rv0=[np.radians(15), 0, 0], t0=[0.02, 0.01, 1.2],
                                    noise=3.0, amp_rad=0.003, amp_m=0.001)
    traj = marker_poses(frames, CAM, marker="aruco", marker_mm=40)
    assert traj.meta["marker_id"] == 7
    err = rot_err_deg(traj.quat_xyzw, Rs)
    alt = rot_err_deg(traj.meta["alt_quat_xyzw"], Rs)
    ok = traj.valid
    assert ok.sum() >= 55
    # the two solutions are well apart (~2x the viewing angle), so 'wrong' is unmistakable
    assert np.nanmin(alt[ok]) > 15
    # the per-frame lowest-reprojection-error choice is wrong in some frames (a flip) ...
    hi = traj.meta["chose_higher_error"]
    lowest = np.where(hi, alt, err)
    print("flip: frames where the lowest-error solution is wrong:", int(np.sum(lowest[ok] > 15)),
          "max err of the chosen", np.nanmax(err[ok]))
    assert np.sum(lowest[ok] > 15) >= 3
    # ... the temporal-consistency choice never is
    assert np.all(err[ok] < 12)
    assert traj.meta["decisive"].sum() <= 3


def test_frames_without_marker_are_not_found():
    frames, Rs, ts = aruco_sequence(6, seed=2, size_m=0.1, rv0=[0.5, 0.2, 0], t0=[0, 0, 0.8], noise=2.0)
    frames[2] = 128
    frames[4, :, :] = np.random.default_rng(0).integers(0, 255, SHAPE)
    traj = marker_poses(frames, CAM, marker="aruco", marker_mm=100, marker_id=7)
    assert traj.reason.tolist() == ["ok", "ok", "not_found", "ok", "not_found", "ok"]
    assert np.all(np.isnan(traj.position_m[~traj.valid])) and np.all(np.isnan(traj.cov[~traj.valid]))
    # a large, clearly tilted marker: accurate and unambiguous
    err = rot_err_deg(traj.quat_xyzw, Rs)
    assert np.nanmax(err) < 1.5
    assert np.nanmax(np.linalg.norm(traj.position_m - ts, axis=1)) < 0.01
    # another id is never found
    none = marker_poses(frames, CAM, marker="aruco", marker_mm=100, marker_id=3)
    assert not none.valid.any() and set(none.reason) == {"not_found"}


def test_apriltag_and_dictionary_names():
    assert marker_dictionary("apriltag_36h11") is not None
    with pytest.raises(OptivibError, match="unknown marker dictionary"):
        marker_dictionary("DICT_NOPE")
    rng = np.random.default_rng(5)
    tex, frac = aruco_texture(marker_id=11, dictionary=cv2.aruco.DICT_APRILTAG_36h11, px=800)
    R = Rot.from_rotvec([0.4, -0.3, 0.2]).as_matrix()
    t = np.array([0.02, 0.0, 0.7])
    frames = np.array([render(tex, 0.08 * frac, R, t, rng, 2.0) for _ in range(3)])
    traj = marker_poses(frames, CAM, marker="apriltag", marker_mm=80)
    assert traj.valid.all() and traj.meta["marker_id"] == 11
    assert np.nanmax(rot_err_deg(traj.quat_xyzw, np.array([R] * 3))) < 2.0


def test_charuco_board():
    import cv2 as _cv

    dic = _cv.aruco.getPredefinedDictionary(_cv.aruco.DICT_4X4_50)
    board = _cv.aruco.CharucoBoard((5, 4), 0.03, 0.022, dic)
    img = board.generateImage((1000, 800), marginSize=0).astype(np.float32)  # 200 px per square
    tex = np.pad(img, 200, constant_values=255)
    # board frame origin = outer corner of square (0, 0) = texture centre - (2.5, 2) squares
    o = np.array([-2.5 * 0.03, -2.0 * 0.03, 0.0])
    R = Rot.from_rotvec([0.3, 0.35, 0.05]).as_matrix()
    t_c = np.array([0.0, 0.01, 0.55])
    rng = np.random.default_rng(9)
    frames = np.array([render(tex, 0.03 / 200, R, t_c, rng, 2.0)])
    traj = marker_poses(frames, CAM, marker="charuco", board=(5, 4), square_mm=30, marker_mm=22)
    assert traj.valid.all(), traj.reason
    assert rot_err_deg(traj.quat_xyzw, np.array([R]))[0] < 1.0
    assert np.linalg.norm(traj.position_m[0] - (R @ o + t_c)) < 3e-3


@pytest.mark.parametrize("kw, msg", [
    (dict(marker="qr"), "--marker"),
    (dict(marker="checkerboard", square_mm=20), "--board"),
    (dict(marker="checkerboard", board=(6, 5)), "--square"),
    (dict(marker="aruco"), "--marker-size"),
    (dict(marker="aruco", marker_mm=-1), "--marker-size"),
    (dict(marker="aruco", marker_mm=40, dictionary="DICT_FOO"), "unknown marker dictionary"),
])
def test_bad_arguments(kw, msg):
    with pytest.raises(OptivibError, match=msg) as exc:
        marker_poses(np.zeros((1, 20, 20), np.uint8), CAM, **kw)
    assert "\n" not in str(exc.value)
