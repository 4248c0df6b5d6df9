"""The synthetic 6-DOF crane scene: the sources are the truth seen through their frames, noise and dropouts."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from optivib.synth._crane import crane_pose_scene, path_duration_s, rectangle_laps


def test_path_is_the_papers_rectangle_laps():
    T = path_duration_s()
    t = np.arange(0.0, T, 0.01)
    p = rectangle_laps(t)
    np.testing.assert_allclose(p[0], [4.0, 0.0, 2.0])
    np.testing.assert_allclose(rectangle_laps(np.array([T]))[0], [4.0, 0.0, 2.0], atol=1e-12)  # back to the start
    assert set(np.round(np.unique(p[:, 0]), 9)) >= {4.0, 4.5}  # two depths: closer to the wall
    assert np.ptp(p[:, 1]) == 1.2 and np.isclose(np.ptp(p[:, 2]), 0.8)
    v = np.gradient(p, t, axis=0)
    assert np.all(np.linalg.norm(v, axis=1) < 1.2)  # quintic segments: smooth, bounded speed


def test_sources_are_the_truth_through_their_frames():
    sc = crane_pose_scene(slam_scale=0.4, seed=3)
    f = sc.frames
    truth = sc.truth
    slam, marker = sc.sources
    ok = slam.valid
    R_s = f["slam_R"]
    expect = f["slam_scale"] * truth.position_m[ok] @ R_s.T + f["slam_t"]
    err = slam.position_m[ok] - expect
    # white noise of the given sigma per axis (scaled with the map): std within 10 % over ~1500 samples
    np.testing.assert_allclose(err.std(axis=0), np.asarray(f["slam_sigma_m"]) * f["slam_scale"], rtol=0.1)
    rot_err = (Rotation.from_quat(slam.quat_xyzw[ok])
               * (Rotation.from_matrix(R_s) * Rotation.from_quat(truth.quat_xyzw[ok])).inv()).as_rotvec()
    np.testing.assert_allclose(rot_err.std(axis=0), f["slam_sigma_rad"], rtol=0.1)
    # the marker + lever arm is the TCP
    okm = marker.valid
    pm_world = (marker.position_m[okm] - f["marker_t"]) @ f["marker_R"]
    tcp = pm_world + Rotation.from_quat(truth.quat_xyzw[okm]).apply(f["lever_m"])
    assert np.sqrt(np.mean((tcp - truth.position_m[okm]) ** 2)) < 3 * max(f["marker_sigma_m"])
    # dropouts are where they were scripted
    t = marker.t_s
    assert not marker.valid[(t >= 8.0) & (t < 9.5)].any() and marker.valid[(t > 10) & (t < 20)].all()
    assert set(marker.reason[~marker.valid]) == {"dropout"}
