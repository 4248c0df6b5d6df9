"""Confidence-weighted 6-DOF pose fusion with fallback (optivib.pose._fusion, _errors_table)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import (Trajectory, Weights, cov_trace_below, errors_markdown, fuse, pose_errors, resample,
                          rotation_error, weights_from_covariance, weights_from_reference)

DT = 0.02  # 50 Hz
N = 1000  # 20 s
# per-DOF white-noise sigmas (m, m, m, rad, rad, rad): A noisy in position, B noisy in orientation,
# different per DOF; the ratios stay <= 3 so that the fused sigma is >= 10 % below the better source
SIG_A = np.array([4e-3, 6e-3, 2e-3, *np.radians([0.3, 0.2, 0.5])])
SIG_B = np.array([2e-3, 2.5e-3, 3e-3, *np.radians([0.8, 0.6, 1.0])])
SIG_C = np.array([3e-3, 4e-3, 4e-3, *np.radians([0.5, 0.4, 0.7])])


def _truth(t, yaw0=0.3):
    p = np.stack([0.5 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t), 0.1 + 0.005 * t], axis=1)
    eul = np.stack([0.2 * np.sin(0.4 * t), 0.15 * np.cos(0.3 * t), yaw0 + 0.4 * np.sin(0.25 * t)], axis=1)
    return p, Rotation.from_euler("xyz", eul)


def _reference(t=None, yaw0=0.3):
    t = np.arange(N) * DT if t is None else t
    p, r = _truth(t, yaw0)
    return Trajectory.from_arrays(t, p, r.as_quat(), name="reference")


def _noisy(name, sig, seed, t=None, yaw0=0.3, valid=None):
    """The truth plus white noise; rotation noise applied in the frame (R = exp(n) R_true), the convention
    of Trajectory.cov, with the matching constant diagonal covariance."""
    t = np.arange(N) * DT if t is None else t
    rng = np.random.default_rng(seed)
    p, r = _truth(t, yaw0)
    noise = rng.normal(size=(t.size, 6)) * sig
    q = (Rotation.from_rotvec(noise[:, 3:]) * r).as_quat()
    cov = np.broadcast_to(np.diag(sig ** 2), (t.size, 6, 6))
    return Trajectory.from_arrays(t, p + noise[:, :3], q, name=name, cov=cov, valid=valid)


def _errors(traj, ref):
    """Per-DOF errors (m, rad) at traj's valid samples (same times as ref)."""
    v = traj.valid
    e = np.empty((v.sum(), 6))
    e[:, :3] = traj.position_m[v] - ref.position_m[v]
    e[:, 3:] = rotation_error(traj.quat_xyzw[v], ref.quat_xyzw[v])
    return e


# --------------------------------------------------------------------------- resample


def test_resample_linear_and_slerp_exact():
    t = np.array([0.0, 1.0, 3.0])
    q = Rotation.from_euler("z", [[0.0], [90.0], [90.0]], degrees=True).as_quat()
    tr = Trajectory.from_arrays(t, [[0, 0, 0], [1, 2, 0], [1, 2, 4]], q, name="s")
    r = resample(tr, [-0.5, 0.5, 1.0, 2.0, 3.5])
    assert list(r.reason) == ["outside", "ok", "ok", "ok", "outside"]
    np.testing.assert_allclose(r.position_m[1], [0.5, 1.0, 0.0])
    np.testing.assert_allclose(r.position_m[3], [1.0, 2.0, 2.0])
    # slerp half-way between 0 and 90 deg about z is 45 deg exactly
    np.testing.assert_allclose(Rotation.from_quat(r.quat_xyzw[1]).as_euler("xyz", degrees=True), [0, 0, 45],
                               atol=1e-12)


def test_resample_stale_and_dropout_reasons():
    t = np.array([0.0, 0.1, 0.2, 1.2, 1.3])  # a 1 s gap after 0.2 s
    tr = Trajectory.from_arrays(t, np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), name="s")
    new = np.array([0.1, 0.25, 0.5, 1.15, 1.3])
    r = resample(tr, new, max_age_s=0.06)
    assert list(r.reason) == ["ok", "ok", "stale", "ok", "ok"]
    r = resample(tr, new, max_gap_s=0.5)
    assert list(r.reason) == ["ok", "dropout", "dropout", "dropout", "ok"]
    r = resample(tr, new, max_age_s=0.06, max_gap_s=0.5)  # dropout takes precedence over stale
    assert list(r.reason) == ["ok", "dropout", "dropout", "dropout", "ok"]
    # invalid source samples are skipped: interpolation brackets valid ones only
    tr2 = Trajectory.from_arrays([0.0, 1.0, 2.0], [[0, 0, 0], [9, 9, 9], [2, 0, 0]], np.tile([0, 0, 0, 1.0], (3, 1)),
                                 valid=[True, False, True])
    np.testing.assert_allclose(resample(tr2, [1.0]).position_m[0], [1, 0, 0])


# --------------------------------------------------------------------------- weights


def test_weights_normalisation_eq4_corrected():
    w = Weights.from_variances(["a", "b"], [[1.0] * 6, [3.0] * 6])
    np.testing.assert_allclose(w.weights[:, 0], [0.75, 0.25])  # (1/1)/(1/1+1/3), (1/3)/(4/3)
    np.testing.assert_allclose(w.fused_variance, 0.75)  # 1/(1 + 1/3)
    np.testing.assert_allclose(w.weights.sum(axis=0), 1.0)
    with pytest.raises(OptivibError, match="finite and > 0"):
        Weights.from_variances(["a"], [[1, 1, 1, 0, 1, 1]])


def test_weights_from_covariance_and_reference_agree():
    ref = _reference()
    a, b = _noisy("A", SIG_A, 1), _noisy("B", SIG_B, 2)
    wc = weights_from_covariance([a, b])
    np.testing.assert_allclose(wc.variance, [SIG_A ** 2, SIG_B ** 2], rtol=1e-12)
    wr = weights_from_reference([a, b], ref, window=(0.0, 10.0))
    assert wr.n_samples.tolist() == [501, 501]
    # 501 samples: a sample variance has relative sd sqrt(2/500) = 6.3 %; 25 % is 4 sd
    np.testing.assert_allclose(wr.variance, wc.variance, rtol=0.25)
    # the weights are less sensitive still (both sources' errors partly cancel): 0.05 absolute
    np.testing.assert_allclose(wr.weights, wc.weights, atol=0.05)


def test_weights_errors():
    ref = _reference()
    a = _noisy("A", SIG_A, 1)
    with pytest.raises(OptivibError, match="overlap the reference"):
        weights_from_reference([a.shifted(100.0)], ref)
    with pytest.raises(OptivibError, match="no covariance"):
        weights_from_covariance([ref])
    with pytest.raises(OptivibError, match="unique"):
        weights_from_covariance([a, a])


# --------------------------------------------------------------------------- fusion (acceptance)


def test_two_source_fusion_beats_both_and_variance_is_predicted():
    ref = _reference()
    a, b = _noisy("A", SIG_A, 11), _noisy("B", SIG_B, 12)
    w = weights_from_reference([a, b], ref, window=(0.0, 10.0))
    f = fuse([a, b], weights=w)
    assert f.names == ("A", "B")
    assert set(f.state) == {"FUSED"} and f.transitions == [] and f.sources_used.all()
    e_f, e_a, e_b = _errors(f.traj, ref), _errors(a, ref), _errors(b, ref)
    rms = lambda e: np.sqrt(np.mean(e ** 2, axis=0))  # noqa: E731
    # acceptance 1: fused RMS <= the better source's, per DOF (expected ratio <= 0.95 for these sigmas;
    # sampling sd of an RMS over 1000 samples is 2.2 %)
    assert np.all(rms(e_f) <= np.minimum(rms(e_a), rms(e_b))), (rms(e_f), rms(e_a), rms(e_b))
    # acceptance 2: the predicted variance 1/sum(1/s^2) matches the measured error variance within 20 %
    # (1000 samples: relative sd of a sample variance sqrt(2/1000) = 4.5 %, plus ~6 % from the weights'
    # own estimate over 500 samples, which enters only at second order)
    measured = np.var(e_f, axis=0, ddof=1)
    np.testing.assert_allclose(f.variance[0], w.fused_variance)
    np.testing.assert_allclose(measured, f.variance[0], rtol=0.20)
    # and it is the theoretical value for the true sigmas within the same tolerance
    np.testing.assert_allclose(measured, 1 / (1 / SIG_A ** 2 + 1 / SIG_B ** 2), rtol=0.20)
    assert f.traj.cov is not None and np.allclose(np.diagonal(f.traj.cov[0]), f.variance[0])


def test_per_axis_orientation_weights_are_honoured():
    # two static orientations 1 deg apart about x and about z; weights 0.9/0.1 on rx and 0.2/0.8 on rz
    t = np.arange(3.0)
    qa = np.tile(Rotation.from_rotvec(np.radians([0, 0, 0])).as_quat(), (3, 1))
    qb = np.tile(Rotation.from_rotvec(np.radians([1.0, 0, 1.0])).as_quat(), (3, 1))
    a = Trajectory.from_arrays(t, np.zeros((3, 3)), qa, name="a")
    b = Trajectory.from_arrays(t, np.ones((3, 3)), qb, name="b")
    w = Weights.from_variances(["a", "b"], [[1, 1, 1, 1, 1, 4], [9, 9, 9, 9, 1, 1]])
    f = fuse([a, b], weights=w)
    rv = np.degrees(Rotation.from_quat(f.traj.quat_xyzw[0]).as_rotvec())
    # small angles: the per-axis weighted mean in the tangent space; second-order (BCH) terms are of
    # order (1 deg)^2 / 2 = 0.0087 deg, hence 0.01 deg
    np.testing.assert_allclose(rv, [0.1, 0.0, 0.8], atol=0.01)
    np.testing.assert_allclose(f.traj.position_m[0], 0.1)


def test_orientation_fusion_across_yaw_180():
    # yaw oscillates about 180 deg, so Euler yaw wraps between +180 and -180 all the time
    ref = _reference(yaw0=np.pi)
    a, b = _noisy("A", SIG_A, 21, yaw0=np.pi), _noisy("B", SIG_B, 22, yaw0=np.pi)
    yaw = ref.euler_deg()[:, 2]
    assert yaw.max() > 170 and yaw.min() < -170
    f = fuse([a, b], weights=weights_from_covariance([a, b]))
    err = np.degrees(np.linalg.norm(_errors(f.traj, ref)[:, 3:], axis=1))
    # fused rotation sigma per axis <= 0.45 deg; 5 sigma of the 3-axis norm is < 4 deg, while any
    # Euler averaging would give ~180 deg errors at the wrap
    assert err.max() < 4.0
    # and directly: +179 deg and -179 deg with equal weights fuse to 180 deg, not 0
    q = Rotation.from_euler("z", [[179.0], [-179.0]], degrees=True).as_quat()
    s1 = Trajectory.from_arrays([0.0], [[0, 0, 0]], q[:1], name="s1")
    s2 = Trajectory.from_arrays([0.0], [[0, 0, 0]], q[1:], name="s2")
    f = fuse([s1, s2], weights=Weights.from_variances(["s1", "s2"], np.ones((2, 6))))
    assert abs(abs(Rotation.from_quat(f.traj.quat_xyzw[0]).as_euler("xyz", degrees=True)[2]) - 180.0) < 1e-9


# --------------------------------------------------------------------------- fallback


def test_fallback_states_and_transition_log():
    t = np.arange(N) * DT
    ref = _reference()
    a_valid = ~(((t >= 2.0 - 1e-9) & (t < 3.0 - 1e-9)) | ((t >= 5.0 - 1e-9) & (t < 5.5 - 1e-9)))
    b_valid = ~((t >= 5.0 - 1e-9) & (t < 5.5 - 1e-9))
    a = _noisy("A", SIG_A, 31, valid=a_valid)
    b = _noisy("B", SIG_B, 32, valid=b_valid)
    w = weights_from_covariance([a, b])
    # max age 0.03 s (1.5 samples): a source is unavailable once its nearest valid sample is 2 samples away
    f = fuse([a, b], weights=w, max_age_s=0.03)
    s = f.state
    at = lambda x: int(round(x / DT))  # noqa: E731
    # A's last valid sample 1.98 s, next 3.00 s: samples 2.02 .. 2.96 s are more than 0.03 s from both
    assert s[at(2.00)] == "FUSED" and s[at(2.02)] == "B_ONLY" and s[at(2.96)] == "B_ONLY" and s[at(2.98)] == "FUSED"
    # both missing 5.00 .. 5.48 s: HALT from 5.02 to 5.46 s with NaN pose and variance
    assert s[at(5.02)] == "HALT" and s[at(5.46)] == "HALT" and s[at(5.00)] == "FUSED"
    halt = s == "HALT"
    assert halt.sum() == 23 and np.all(np.isnan(f.traj.position_m[halt])) and np.all(np.isnan(f.variance[halt]))
    assert not f.traj.valid[halt].any() and set(f.traj.reason[halt]) == {"halt"}
    # B_ONLY samples are B itself and carry B's variance
    bo = s == "B_ONLY"
    np.testing.assert_allclose(f.traj.position_m[bo], b.position_m[bo], atol=1e-15)
    np.testing.assert_allclose(f.variance[bo], np.broadcast_to(SIG_B ** 2, (bo.sum(), 6)))
    assert f.sources_used[bo].tolist() == [[False, True]] * bo.sum()
    expected = [(2.02, "FUSED", "B_ONLY"), (2.98, "B_ONLY", "FUSED"), (5.02, "FUSED", "HALT"),
                (5.48, "HALT", "FUSED")]
    assert [(round(x, 9), p, q) for x, p, q in f.transitions] == expected
    # the fallback keeps the errors bounded by B's own
    assert np.all(np.abs(_errors(f.traj, ref)[:, :3]) < 6 * np.maximum(SIG_A[:3], SIG_B[:3]))


def test_stale_timestamps_and_quality():
    t = np.arange(N) * DT
    a = _noisy("A", SIG_A, 41)
    # B's clock delivers only every 0.5 s between 10 and 12 s (stale data in between)
    keep = ~((t > 10.0 + 1e-9) & (t < 12.0 - 1e-9)) | (np.abs((t * 2) - np.round(t * 2)) < 1e-9)
    b = _noisy("B", SIG_B, 42).select(keep)
    f = fuse([a, b], weights=weights_from_covariance([a, b]), t_s=a.t_s, max_age_s=0.03)
    # B is available only within 0.03 s of one of its samples (i.e. at them and +-1 sample of 0.02 s)
    age = np.min(np.abs(t[:, None] - b.t_s[None, :]), axis=1)
    stale = age > 0.03
    assert stale.sum() == 4 * 22  # four 0.5 s gaps (10-12 s), 24 missing samples each, less the 2 neighbours
    assert np.all(f.state[stale] == "A_ONLY") and np.all(f.state[~stale] == "FUSED")
    assert resample(b, t, max_age_s=0.03).reason[stale].tolist() == ["stale"] * stale.sum()
    # without max_age the gap is interpolated: all FUSED
    assert set(fuse([a, b], weights=weights_from_covariance([a, b]), t_s=a.t_s).state) == {"FUSED"}
    # quality test on the covariance trace: B's rotation trace (0.8^2+0.6^2+1^2 deg^2) exceeds 1.5 deg^2
    g = fuse([a, b], weights=weights_from_covariance([a, b]),
             quality=cov_trace_below(max_rotation_rad2=np.radians(1.0) ** 2 * 1.5))
    assert set(g.state) == {"A_ONLY"}


def test_three_sources_subset_states():
    t = np.arange(N) * DT
    gap = lambda t0, t1: ~((t >= t0 - 1e-9) & (t < t1 - 1e-9))  # noqa: E731
    ref = _reference()
    a = _noisy("A", SIG_A, 51, valid=gap(4.0, 5.0))
    b = _noisy("B", SIG_B, 52, valid=gap(4.0, 5.0))
    c = _noisy("C", SIG_C, 53, valid=gap(2.0, 3.0))
    w = weights_from_covariance([a, b, c])
    f = fuse([a, b, c], weights=w, max_age_s=0.03)
    assert f.state[int(1.0 / DT)] == "FUSED" and f.state[int(2.5 / DT)] == "A+B" and f.state[int(4.5 / DT)] == "C_ONLY"
    np.testing.assert_allclose(f.variance[int(1.0 / DT)], 1 / (1 / SIG_A ** 2 + 1 / SIG_B ** 2 + 1 / SIG_C ** 2))
    np.testing.assert_allclose(f.variance[int(2.5 / DT)], 1 / (1 / SIG_A ** 2 + 1 / SIG_B ** 2))
    # the transition log, in order
    assert [(p, q) for _, p, q in f.transitions] == [("FUSED", "A+B"), ("A+B", "FUSED"), ("FUSED", "C_ONLY"),
                                                     ("C_ONLY", "FUSED")]
    full = f.state == "FUSED"
    measured = np.var(_errors(f.traj, ref)[full[f.traj.valid]], axis=0, ddof=1)
    np.testing.assert_allclose(measured, f.variance[full][0], rtol=0.2)


def test_fuse_errors():
    a = _noisy("A", SIG_A, 1)
    with pytest.raises(OptivibError, match="no weights for source"):
        fuse([a], weights=Weights.from_variances(["B"], np.ones((1, 6))))
    with pytest.raises(OptivibError, match="no sources"):
        fuse([], weights=Weights.from_variances(["B"], np.ones((1, 6))))
    f = fuse([a], weights=Weights.from_variances(["A"], np.ones((1, 6))))
    assert set(f.state) == {"A_ONLY"}


# --------------------------------------------------------------------------- error tables


def test_pose_errors_hand_computed():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ref = Trajectory.from_arrays(t, np.zeros((4, 3)), np.tile([0, 0, 0, 1.0], (4, 1)), name="ref")
    p = np.array([[1, -2, 3], [-1, 2, 0], [0, 0, 0], [0, 0, 0]]) * 1e-3
    rv = np.radians([[0, 0, 2.0], [-1.0, 0, 0], [0, 0, 0], [0, 0, 0]])
    est = Trajectory.from_arrays(t, p, Rotation.from_rotvec(rv).as_quat(), valid=[1, 1, 1, 0], name="est")
    e = pose_errors(est, ref)
    assert e.n == 3  # the invalid sample is not compared
    np.testing.assert_allclose(e.mean_abs, [2 / 3, 4 / 3, 1.0, 1 / 3, 0.0, 2 / 3], atol=1e-9)
    np.testing.assert_allclose(e.max_abs, [1, 2, 3, 1, 0, 2], atol=1e-9)
    np.testing.assert_allclose(e.mean, [0, 0, 1, -1 / 3, 0, 2 / 3], atol=1e-9)
    np.testing.assert_allclose(e.rms, np.sqrt([2 / 3, 8 / 3, 3, 1 / 3, 0, 4 / 3]), atol=1e-9)
    md = e.to_markdown()
    assert "| x_mm | 0.6667 | 1.0000 |" in md and "gamma_z_deg" in md
    both = errors_markdown([e, e])
    assert "Mean absolute errors" in both and "| est | est |" in both
    with pytest.raises(OptivibError, match="no valid sample overlaps the reference"):
        pose_errors(est.shifted(10.0), ref)


def test_pose_errors_expressed_in_reference_frame():
    # reference yawed 90 deg; estimate = exp(e) R_ref with e = 1 deg about the frame's x axis
    ref = Trajectory.from_arrays([0.0], [[0, 0, 0]], Rotation.from_euler("z", [[90]], degrees=True).as_quat(), name="r")
    q = (Rotation.from_rotvec(np.radians([[1.0, 0, 0]])) * Rotation.from_quat(ref.quat_xyzw)).as_quat()
    e = pose_errors(Trajectory.from_arrays([0.0], [[0, 0, 0]], q, name="e"), ref)
    np.testing.assert_allclose(e.mean[3:], [1.0, 0.0, 0.0], atol=1e-9)


def test_plots_smoke(tmp_path):
    from optivib.report._pose_plots import plot_pose_dof, plot_pose_trajectories

    t = np.arange(200) * DT
    ref = _reference(t)
    a = _noisy("A", SIG_A, 61, t=t, valid=~((t > 1.0) & (t < 1.5)))
    b = _noisy("B", SIG_B, 62, t=t, valid=~((t > 1.2) & (t < 1.4)))
    f = fuse([a, b], weights=weights_from_covariance([a, b]), max_age_s=0.03)
    fig = plot_pose_trajectories([a, b], ref, fused=f.traj, path=tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0 and fig.axes
    fig = plot_pose_dof(f, [a, b], ref, path=tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 0 and len(fig.axes) == 6


def test_equal_axis_weights_match_rotation_mean():
    # with the same weight on the three axes the tangent-space mean is the weighted Karcher mean; SciPy's
    # Rotation.mean (chordal L2) agrees with it to third order in the spread: about 8.7 deg = 0.15 rad per
    # rotation, (0.15 rad)^3 / 24 ~ 1.4e-4 rad = 0.008 deg bounds the difference (seen: 0.0012 deg)
    rng = np.random.default_rng(7)
    rots = Rotation.from_rotvec(rng.normal(scale=np.radians(5), size=(3, 3))) * Rotation.from_euler("z", [170],
                                                                                                    degrees=True)
    w_src = np.array([0.5, 0.3, 0.2])
    names = ["a", "b", "c"]
    srcs = [Trajectory.from_arrays([0.0], [[0, 0, 0]], rots[i].as_quat()[None], name=n) for i, n in enumerate(names)]
    f = fuse(srcs, weights=Weights.from_variances(names, np.repeat(1 / w_src[:, None], 6, axis=1)))
    ref = rots.mean(weights=w_src)
    assert np.degrees((Rotation.from_quat(f.traj.quat_xyzw[0]) * ref.inv()).magnitude()) < 0.01
