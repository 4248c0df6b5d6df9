"""The whole 6-DOF pipeline on the synthetic crane scene: frames, lever arm, weights, fusion with fallback."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib.synth._crane import crane_pose_scene, run_crane_fusion


@pytest.fixture(scope="module")
def run():
    sc = crane_pose_scene(seed=0)
    return sc, run_crane_fusion(sc)


def test_frames_and_lever_arm_are_recovered(run):
    sc, r = run
    f = sc.frames
    # the SLAM map frame: world -> slam is (R_s, t_s); the fit maps slam -> world, so R_fit R_s = I
    ang = Rotation.from_matrix(r.time_fits["slam"].R @ f["slam_R"]).magnitude()
    assert np.degrees(ang) < 0.05  # 1470 points, 4-10 mm noise over a 1.2 x 0.8 x 0.5 m path: ~0.01 deg
    lev = r.lever
    err = lev.l_m - f["lever_m"]
    assert np.all(np.abs(err) < 5 * lev.sigma_l_m + 1e-4), (err, lev.sigma_l_m)
    # Table II: ICP residuals at the sources' noise level (RMS of 3-D noise: sqrt of the summed variances)
    assert r.icp_fits["slam"].rms_m < 2 * np.linalg.norm(f["slam_sigma_m"])
    assert r.icp_fits["marker"].rms_m < 0.08  # the marker's own points carry the lever arm's swing


def test_fusion_beats_both_sources_where_both_are_available(run):
    sc, r = run
    e = r.errors_both
    # acceptance: per DOF the fused RMS is at most the better source's (confidence weights from the
    # reference over the first 20 s; the sources' noise differs per DOF by 2-4x)
    assert np.all(e["fused"].rms <= np.minimum(e["slam"].rms, e["marker"].rms) * 1.02), \
        (e["fused"].rms, e["slam"].rms, e["marker"].rms)
    # and the fused variance predicts the measured one within 20 % (acceptance); ~1400 samples: ~4 % noise
    assert np.all(np.abs(r.variance_ratio - 1.0) < 0.2), r.variance_ratio


def test_fallback_states_follow_the_scripted_dropouts(run):
    sc, r = run
    t, state = r.fused.traj.t_s, r.fused.state
    # marker out 8-9.5 s and 21-22 s, SLAM out 20-23 s (module defaults): both out 21-22 s -> HALT
    assert set(state[(t > 8.1) & (t < 9.4)]) == {"SLAM_ONLY"}
    assert set(state[(t > 20.1) & (t < 20.9)]) == {"MARKER_ONLY"}
    assert set(state[(t > 21.1) & (t < 21.9)]) == {"HALT"}
    assert np.isnan(r.fused.traj.position_m[state == "HALT"]).all()
    assert set(state[(t > 23.1) & (t < 50)]) == {"FUSED"}
    assert [tr[1:] for tr in r.fused.transitions] == [("FUSED", "SLAM_ONLY"), ("SLAM_ONLY", "FUSED"),
                                                      ("FUSED", "MARKER_ONLY"), ("MARKER_ONLY", "HALT"),
                                                      ("HALT", "MARKER_ONLY"), ("MARKER_ONLY", "FUSED")]


def test_monocular_slam_scale_is_recovered():
    sc = crane_pose_scene(seed=1, slam_scale=0.37)
    r = run_crane_fusion(sc, slam_scale=True)
    fit = r.time_fits["slam"]
    # the fit maps slam -> world: its scale is 1 / 0.37 (to ~1e-3 relative with mm noise over metres)
    assert fit.scale == pytest.approx(1 / 0.37, rel=2e-3)
    assert np.all(r.errors_both["fused"].rms <= np.minimum(r.errors_both["slam"].rms,
                                                           r.errors_both["marker"].rms) * 1.02)
