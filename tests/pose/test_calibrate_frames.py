"""Frame calibration (optivib.pose._calibrate): similarity fits, time-matched trajectories, ICP, lever arm.

Ground truth is synthetic.  The ICP scene follows Makinen et al. (Section IV-A, Fig. 5): three
rectangle laps in front of a test wall, a transfer closer to the wall, three smaller laps there, and
the return to the start; the SLAM map is a rotated, shifted (and for monocular SLAM scaled) copy
sampled at other instants, with noise and outliers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib import OptivibError
from optivib.pose import (FrameFit, LeverArm, Trajectory, align_trajectories, apply_lever_arm, fit_similarity,
                          icp, lever_arm)

SEED_ICP = 7
R_TRUE = Rotation.from_rotvec([0.3, -0.5, 1.1]).as_matrix()  # 68 deg about a skew axis
T_TRUE = np.array([1.2, -0.4, 2.5])


def rot_angle(Ra, Rb) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec()))


def cloud(rng, n=60):
    """A 3-D cloud with principal RMS extents of about 0.6, 0.4 and 0.25 m."""
    return rng.normal(size=(n, 3)) * [0.6, 0.4, 0.25] + [0.3, 0.1, -0.2]


# ----------------------------------------------------------------------------------------- fit_similarity


def test_exact_rigid_and_similarity_noise_free():
    rng = np.random.default_rng(1)
    src = cloud(rng)
    for scale, s in ((False, 1.0), (True, 0.37)):
        dst = s * src @ R_TRUE.T + T_TRUE
        fit = fit_similarity(src, dst, scale=scale)
        # noise-free: only rounding (~1e-16 relative) remains
        assert rot_angle(fit.R, R_TRUE) < 1e-10
        assert np.allclose(fit.t_m, T_TRUE, atol=1e-10)
        assert abs(fit.scale - s) < 1e-10
        assert fit.rms_m < 1e-10 and fit.max_m < 1e-10 and fit.n == len(src)
        assert np.allclose(fit.apply(src), dst, atol=1e-10)
        assert fit.method == ("similarity+scale" if scale else "rigid")
        inv = fit.inverse()
        assert np.allclose(inv.apply(dst), src, atol=1e-10)
        assert abs(inv.scale - 1.0 / s) < 1e-10


@pytest.mark.parametrize("scale,s", [(False, 1.0), (True, 0.37)])
def test_noisy_correspondences_within_noise_tolerance(scale, s):
    """n = 400 points, 2 mm noise per axis on dst.  The errors are a ~N(0, sigma) draw, so each
    component must lie within 4 of its reported sigmas (chance of failing ~1e-3 for the whole test);
    the reported sigmas themselves must match the textbook values: rotation ~ 2 mm / sqrt(n * r_perp^2)
    with r_perp ~ 0.5 m -> ~2e-4 rad, translation ~ 2 mm / sqrt(n) plus the lever of the rotation."""
    rng = np.random.default_rng(2)
    sig = 0.002
    src = cloud(rng, 400) / (s if scale else 1.0)  # a SLAM map at 1/0.37 of the real size
    dst = s * src @ R_TRUE.T + T_TRUE + rng.normal(scale=sig, size=src.shape)
    fit = fit_similarity(src, dst, scale=scale)
    dth = Rotation.from_matrix(fit.R @ R_TRUE.T).as_rotvec()
    assert np.all(np.abs(dth) < 4 * fit.sigma_rot_rad)
    assert np.all(np.abs(fit.t_m - T_TRUE) < 4 * fit.sigma_t_m)
    assert np.all(fit.sigma_rot_rad < 5e-4) and np.all(fit.sigma_rot_rad > 5e-5)
    if scale:
        assert abs(fit.scale - s) < 4 * fit.sigma_scale
        # relative scale sigma ~ sig / sqrt(n * sum of principal variances) = 0.002 / (20 * 0.76) ~ 1.3e-4
        assert 3e-5 < fit.sigma_scale / s < 5e-4
    else:
        assert fit.sigma_scale == 0.0
    # RMS of 3-D residual distances: sqrt(3) * sig, less the fitted degrees of freedom (negligible)
    assert abs(fit.rms_m - math.sqrt(3) * sig) < 0.1 * math.sqrt(3) * sig


def test_sigmas_match_monte_carlo():
    """The documented residual-based covariance against the spread of 300 repeated fits (n = 30 points,
    5 mm noise): the std of 300 draws is known to ~4 %, the a-posteriori sigma of n = 30 to ~8 %,
    so a 25 % band is ample."""
    rng = np.random.default_rng(3)
    src = cloud(rng, 30)
    est, sig_rep = [], []
    for _ in range(300):
        dst = 0.37 * src @ R_TRUE.T + T_TRUE + rng.normal(scale=0.005, size=src.shape)
        f = fit_similarity(src, dst, scale=True)
        est.append(np.r_[Rotation.from_matrix(f.R @ R_TRUE.T).as_rotvec(), f.t_m, f.scale])
        sig_rep.append(np.r_[f.sigma_rot_rad, f.sigma_t_m, f.sigma_scale])
    emp = np.std(np.array(est), axis=0)
    rep = np.sqrt(np.mean(np.array(sig_rep) ** 2, axis=0))
    assert np.all(np.abs(rep / emp - 1) < 0.25), (rep, emp)


def test_rotation_agrees_with_scipy_align_vectors_and_weights():
    rng = np.random.default_rng(4)
    src = cloud(rng, 50)
    dst = src @ R_TRUE.T + T_TRUE + rng.normal(scale=0.01, size=src.shape)
    w = rng.uniform(0.5, 3.0, size=50)
    fit = fit_similarity(src, dst, weights=w)
    mu_s, mu_d = w @ src / w.sum(), w @ dst / w.sum()
    ref, _ = Rotation.align_vectors(dst - mu_d, src - mu_s, weights=w)
    assert rot_angle(fit.R, ref.as_matrix()) < 1e-12
    # integer weights are the same as repeating the points
    wi = rng.integers(1, 4, size=50)
    f_w = fit_similarity(src, dst, weights=wi, scale=True)
    f_r = fit_similarity(np.repeat(src, wi, axis=0), np.repeat(dst, wi, axis=0), scale=True)
    assert rot_angle(f_w.R, f_r.R) < 1e-12 and np.allclose(f_w.t_m, f_r.t_m, atol=1e-12)
    assert abs(f_w.scale - f_r.scale) < 1e-12 and abs(f_w.rms_m - f_r.rms_m) < 1e-12
    # a zero weight drops the point (here: a gross outlier)
    dst2 = dst.copy()
    dst2[0] += 5.0
    w0 = np.ones(50)
    w0[0] = 0
    f0 = fit_similarity(src, dst2, weights=w0)
    f1 = fit_similarity(src[1:], dst[1:])
    assert rot_angle(f0.R, f1.R) < 1e-12 and f0.n == 49 and f0.residuals_m[0] > 4.0


def test_fit_similarity_bad_input():
    rng = np.random.default_rng(5)
    src = cloud(rng, 10)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(OptivibError, match="collinear"):
        fit_similarity(line, line @ R_TRUE.T)
    with pytest.raises(OptivibError, match="coincide"):
        fit_similarity(np.ones((5, 3)), np.ones((5, 3)))
    with pytest.raises(OptivibError, match="need at least 3"):
        fit_similarity(src[:2], src[:2])
    with pytest.raises(OptivibError, match="10 points but dst_xyz 9"):
        fit_similarity(src, src[:9])
    with pytest.raises(OptivibError, match="shape"):
        fit_similarity(src[:, :2], src[:, :2])
    bad = src.copy()
    bad[3, 1] = np.nan
    with pytest.raises(OptivibError, match="non-finite"):
        fit_similarity(bad, src)
    with pytest.raises(OptivibError, match="weights"):
        fit_similarity(src, src, weights=-np.ones(10))
    for fn in (lambda: fit_similarity(line, line), lambda: fit_similarity(src, src, weights=np.ones(3))):
        with pytest.raises(OptivibError) as e:
            fn()
        assert "\n" not in str(e.value)


# -------------------------------------------------------------------------------------- align_trajectories


def lissajous(t):
    """A smooth 3-D path (m) with accelerations <= ~0.5 m/s^2."""
    return np.column_stack([0.8 * np.sin(0.7 * t), 0.5 * np.sin(1.1 * t + 0.4), 0.3 * np.cos(0.5 * t)])


def traj_of(t, p, name, q=None):
    q = np.tile([0, 0, 0, 1.0], (len(t), 1)) if q is None else q
    return Trajectory.from_arrays(t, p, q, name=name)


def test_align_trajectories_by_time():
    """dst (reference) at 100 Hz over 0..30 s, src (SLAM at scale 1/0.37) at 41.7 Hz over 5..40 s.
    Linear interpolation error <= h^2/8 * |p''| = 1e-4 / 8 * 0.5 ~ 6e-6 m, far below the 1 mm noise;
    tolerances as in the correspondence test (4 reported sigmas)."""
    rng = np.random.default_rng(6)
    td = np.arange(0.0, 30.0, 0.01)
    ts = np.arange(5.0, 40.0, 0.024)
    s = 0.37
    src_p = (lissajous(ts) - T_TRUE) @ R_TRUE / s  # the inverse of dst = s R src + t
    src_p += rng.normal(scale=0.001 / s, size=src_p.shape)
    src = traj_of(ts, src_p, "slam")
    dst = traj_of(td, lissajous(td), "reference")
    fit = align_trajectories(src, dst, scale=True)
    inside = ts <= td[-1]
    assert fit.n == inside.sum()
    assert np.all(np.isnan(fit.residuals_m[~inside])) and np.all(np.isfinite(fit.residuals_m[inside]))
    dth = Rotation.from_matrix(fit.R @ R_TRUE.T).as_rotvec()
    assert np.all(np.abs(dth) < 4 * fit.sigma_rot_rad)
    assert np.all(np.abs(fit.t_m - T_TRUE) < 4 * fit.sigma_t_m)
    assert abs(fit.scale - s) < 4 * fit.sigma_scale
    assert fit.method == "trajectory-time+scale"
    mapped = fit.apply_trajectory(src, frame="world")
    assert mapped.frame == "world"
    assert np.allclose(mapped.position_m[inside], lissajous(ts[inside]), atol=0.005)
    # the mapped orientation is R * q (identity here)
    assert rot_angle(Rotation.from_quat(mapped.quat_xyzw[0]).as_matrix(), fit.R) < 1e-12


def test_align_trajectories_gaps_and_errors():
    k = np.arange(100)
    td = 0.1 * k
    dst_valid = (k < 30) | (k > 70)  # a 4.2 s gap of the reference, from 2.9 s to 7.1 s
    dst = Trajectory.from_arrays(td, lissajous(td), np.tile([0, 0, 0, 1.0], (td.size, 1)), valid=dst_valid)
    ts = 0.1 * k + 0.05  # the last one (9.95 s) is after dst's end (9.9 s)
    src = traj_of(ts, lissajous(ts) @ R_TRUE.T, "slam")
    full = align_trajectories(src, dst)
    gapped = align_trajectories(src, dst, max_dt_s=0.15)
    # inside the gap the linear interpolation is meaningless and max_dt_s drops those samples
    in_gap = (ts > 2.9) & (ts < 7.1)
    assert gapped.n == (~in_gap).sum() - 1 and full.n == len(ts) - 1
    assert np.all(np.isnan(gapped.residuals_m[in_gap]))
    assert gapped.rms_m < 0.01 < full.rms_m
    late = traj_of(ts + 20.0, src.position_m, "late")
    with pytest.raises(OptivibError, match="do not overlap in time"):
        align_trajectories(late, dst)
    with pytest.raises(OptivibError, match="need at least 3"):
        align_trajectories(traj_of(ts + 9.8, src.position_m, "edge"), dst)
    line_t = np.arange(0.0, 5.0, 0.1)
    line = traj_of(line_t, np.outer(line_t, [1.0, 0.0, 0.0]), "line")
    with pytest.raises(OptivibError, match="collinear"):
        align_trajectories(line, line)
    with pytest.raises(OptivibError, match="max_dt_s"):
        align_trajectories(src, dst, max_dt_s=-1)


# ---------------------------------------------------------------------------------------------------- ICP


def polyline(vertices, spacing):
    """Points every ``spacing`` m (arc length) along a polyline, starting at offset spacing/2."""
    v = np.asarray(vertices, float)
    seg = np.linalg.norm(np.diff(v, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    s = np.arange(spacing / 2, cum[-1], spacing)
    return np.column_stack([np.interp(s, cum, v[:, j]) for j in range(3)])


def paper_path():
    """Fig. 5 of the paper: 3 laps of a 1.0 x 0.6 m rectangle at y = 0 (in front of the wall), transfer
    0.4 m closer, 3 laps of a 0.7 x 0.45 m rectangle, return to the start (~17 m in total).  The second
    rectangle is off-centre: with both centred on one axis the laps alone are symmetric under a half
    turn about it and only the short transfer path tells the two fits apart (icp then reports the
    alignment as ambiguous, RMS 2.6 vs 2.8 mm)."""
    a = [[-0.5, 0, 0], [0.5, 0, 0], [0.5, 0, 0.6], [-0.5, 0, 0.6]]
    b = [[-0.25, 0.4, 0.15], [0.45, 0.4, 0.15], [0.45, 0.4, 0.6], [-0.25, 0.4, 0.6]]
    v = a * 3 + [a[0]] + b * 3 + [b[0], a[0]]
    return v


@pytest.fixture(scope="module")
def scene():
    v = paper_path()
    dst = polyline(v, 0.002)  # reference: ~8700 points, 2 mm apart
    base = polyline(v, 0.0123)  # the SLAM samples: ~1400 points at other positions along the path
    return dst, base


def slam_map(rng, base, s, noise=0.002, outliers=0.0):
    """Map coordinates x_map with dst = s R x_map + t, 2 mm noise (in world units) and a fraction of
    outliers replaced by points uniformly in a box 0.5 m larger than the scene."""
    world = base + rng.normal(scale=noise, size=base.shape)
    k = int(round(outliers * len(base)))
    if k:
        idx = rng.choice(len(base), k, replace=False)
        lo, hi = base.min(axis=0) - 0.5, base.max(axis=0) + 0.5
        world[idx] = rng.uniform(lo, hi, size=(k, 3))
    return (world - T_TRUE) @ R_TRUE / s


@pytest.mark.parametrize("scale,s", [(False, 1.0), (True, 0.37)])
def test_icp_recovers_transform_with_outliers(scene, scale, s):
    """1400 SLAM points with 2 mm noise, 10 % of them outliers; trim 0.85 (< the 90 % inlier fraction).
    Noise alone gives a rotation sigma ~ 2 mm / (sqrt(1300) * ~0.3 m lever) ~ 2e-4 rad per axis; the
    repeated-draw spread of this very set-up is 2.6e-4 rad and 0.6 mm (about twice the reported,
    optimistic ICP sigmas: outliers that fall near the path and the along-track sliding of the pairs
    on the 2 mm sampled reference add to the noise), so the norms of the errors have an RMS of ~4e-4 rad
    and ~0.9 mm; tolerances 1.5e-3 rad, 3 mm and 2e-3 relative scale are > 3.5x those."""
    dst, base = scene
    rng = np.random.default_rng(SEED_ICP)
    src = slam_map(rng, base, s, outliers=0.10)
    # rough start: the true map turned 15 deg about a skew axis through its centroid, shifted 0.15 m and
    # (scale fitted) 20 % too large
    c = base.mean(axis=0)
    Rp = Rotation.from_rotvec(np.deg2rad(15) * np.array([1, 1, -1]) / math.sqrt(3)).as_matrix()
    f = 1.2 if scale else 1.0
    d = np.array([0.1, -0.1, 0.05])
    rough = (Rp @ R_TRUE, c + f * Rp @ (T_TRUE - c) + d, f * s)
    for init in (rough, None):
        fit = icp(src, dst, scale=scale, init=init, trim=0.85)
        assert fit.converged and fit.reason == "ok"
        assert fit.method == ("icp-symmetric+scale" if scale else "icp")
        assert rot_angle(fit.R, R_TRUE) < 1.5e-3
        assert np.linalg.norm(fit.t_m - T_TRUE) < 0.003
        assert abs(fit.scale / s - 1) < 2e-3
        # the Table II number: RMS of the kept pairs' distances -- noise (sqrt(3) * 2 mm = 3.5 mm at most,
        # less the along-track part absorbed by the nearest-neighbour search) and the trimmed tail
        assert 0.001 < fit.rms_m < 0.0035
        assert fit.n == math.ceil(0.85 * len(src)) and fit.inliers.sum() == fit.n
        # nearly all inliers kept, most outliers rejected
        far = fit.residuals_m > 0.05
        assert 0.05 < far.mean() <= 0.10
        assert fit.n_iter >= 1


def test_icp_scale_needs_symmetric_pairs(scene):
    """A poor start (the map turned 15 deg about its own origin, 2.8 m away: the cloud lands ~0.7 m off,
    scale 20 % too large): one-way trimmed ICP with a free scale shrinks the map onto a short piece of
    the reference until the pairs are collinear and reports it as not converged; the default two-way
    pairing recovers the transform."""
    dst, base = scene
    src = slam_map(np.random.default_rng(13), base, 0.37)
    R0 = Rotation.from_rotvec(np.deg2rad(15) * np.array([1, 1, -1]) / math.sqrt(3)).as_matrix() @ R_TRUE
    rough = (R0, T_TRUE + [0.1, -0.15, 0.08], 0.37 * 1.2)
    one_way = icp(src, dst, scale=True, init=rough, symmetric=False, trim=0.85)
    assert not one_way.converged and one_way.scale < 0.1 * 0.37 and "collinear" in one_way.reason
    two_way = icp(src, dst, scale=True, init=rough, trim=0.85)
    assert two_way.converged
    assert abs(two_way.scale / 0.37 - 1) < 2e-3 and rot_angle(two_way.R, R_TRUE) < 1.5e-3


def test_icp_exact_without_noise(scene):
    """Noise-free and the source points a subset of the reference: ICP's fixed point is exact for the
    one-way pairing (every source point has an exact counterpart).  The two-way pairing is exact only
    when the destination points have exact counterparts too (the same points, shuffled); with a subset
    its reverse pairs are off by up to half the source spacing."""
    dst_full, _ = scene
    rng = np.random.default_rng(14)
    dst = dst_full[::4]  # 8 mm spacing keeps the four principal-axis starts fast
    for sub, symmetric in ((dst[::7], False), (dst[rng.permutation(len(dst))], None)):
        src = (sub - T_TRUE) @ R_TRUE / 0.37
        fit = icp(src, dst, scale=True, trim=1.0, symmetric=symmetric)
        assert fit.converged
        assert rot_angle(fit.R, R_TRUE) < 1e-10 and np.allclose(fit.t_m, T_TRUE, atol=1e-10)
        assert abs(fit.scale - 0.37) < 1e-10 and fit.rms_m < 1e-10


def test_icp_no_convergence_is_flagged(scene):
    dst, base = scene
    src = slam_map(np.random.default_rng(15), base, 1.0)
    R0 = Rotation.from_rotvec([0.0, 0.0, 0.25]).as_matrix() @ R_TRUE
    fit = icp(src, dst, init=(R0, T_TRUE), max_iter=2)
    assert not fit.converged and "did not converge in 2 iterations" in fit.reason and fit.n_iter == 2
    # max_distance_m excluding every pair: no usable alignment
    with pytest.raises(OptivibError, match="no usable alignment"):
        icp(src + 10.0, dst, init=(np.eye(3), np.zeros(3)), max_distance_m=0.01)


def test_icp_degenerate_clouds():
    rng = np.random.default_rng(8)
    line = np.outer(np.linspace(0, 2, 200), [1.0, 0.5, 0.2])
    with pytest.raises(OptivibError, match="collinear"):
        icp(line @ R_TRUE.T, line)
    # one rectangle, uniformly sampled, is symmetric under 180 deg about each of its axes: the
    # principal-axis starts find equally good, different rotations
    rect = polyline([[-0.5, 0, 0], [0.5, 0, 0], [0.5, 0, 0.6], [-0.5, 0, 0.6], [-0.5, 0, 0]], 0.002)
    src = (rect[::5] - T_TRUE) @ R_TRUE + rng.normal(scale=0.001, size=rect[::5].shape)
    with pytest.raises(OptivibError, match="ambiguous alignment") as e:
        icp(src, rect)
    assert "\n" not in str(e.value)
    # with a start near the truth the same cloud aligns
    fit = icp(src, rect, init=(R_TRUE, T_TRUE))
    assert fit.converged and rot_angle(fit.R, R_TRUE) < 2e-3
    with pytest.raises(OptivibError, match="trim"):
        icp(src, rect, trim=0.0)
    with pytest.raises(OptivibError, match="init"):
        icp(src, rect, init="identity")


def test_inverse_propagates_covariance():
    """The inverse's covariance against fitting the swapped roles on noise-free data with a simulated
    spread: the first-order propagation must match the Monte Carlo spread of inverted fits to 20 %."""
    rng = np.random.default_rng(9)
    src = cloud(rng, 40)
    inv_est, inv_sig = [], []
    for _ in range(200):
        dst = 0.37 * src @ R_TRUE.T + T_TRUE + rng.normal(scale=0.003, size=src.shape)
        f = fit_similarity(src, dst, scale=True).inverse()
        inv_est.append(np.r_[Rotation.from_matrix(f.R @ R_TRUE).as_rotvec(), f.t_m, f.scale])
        inv_sig.append(np.r_[f.sigma_rot_rad, f.sigma_t_m, f.sigma_scale])
    emp = np.std(np.array(inv_est), axis=0)
    rep = np.sqrt(np.mean(np.array(inv_sig) ** 2, axis=0))
    assert np.all(np.abs(rep / emp - 1) < 0.25), (rep, emp)


# ------------------------------------------------------------------------------------------------ lever arm


def marker_traj(rng, n, max_angle_rad, axis=None):
    t = np.arange(n) * 0.01
    p = lissajous(t * 3)
    if axis is None:
        rv = rng.uniform(-max_angle_rad, max_angle_rad, size=(n, 3))
    else:
        rv = np.outer(rng.uniform(-max_angle_rad, max_angle_rad, size=n), axis)
    q = (Rotation.from_rotvec(rv) * Rotation.from_rotvec([0.2, 0.1, -0.3])).as_quat()
    return Trajectory.from_arrays(t, p, q, name="marker")


L_TRUE = np.array([0.12, -0.05, 0.31])  # marker to TCP, marker frame, m


@pytest.mark.parametrize("offset", [False, True])
def test_lever_arm_recovered(offset):
    """500 poses within +-30 deg about all axes, 0.5 mm tool noise: sigma(l) ~ 0.5 mm / sqrt(500)
    = 0.02 mm without the offset, a few times more with it (l against c needs the rotation spread of
    ~0.3 rad); errors within 4 reported sigmas, sigmas between 1/2 and 10 x 0.02 mm."""
    rng = np.random.default_rng(10)
    tr = marker_traj(rng, 500, math.radians(30))
    c = np.array([0.01, -0.02, 0.005]) if offset else np.zeros(3)
    tool = tr.position_m + tr.rotation().apply(L_TRUE) + c + rng.normal(scale=0.0005, size=(500, 3))
    la = lever_arm(tr, tool, offset=offset)
    assert isinstance(la, LeverArm) and la.n == 500
    assert np.all(np.abs(la.l_m - L_TRUE) < 4 * la.sigma_l_m)
    assert np.all((la.sigma_l_m > 1e-5) & (la.sigma_l_m < 2e-4))
    assert np.all(np.abs(la.offset_m - c) <= 4 * la.sigma_offset_m + (0 if offset else 0.0))
    assert abs(la.rms_m - math.sqrt(3) * 0.0005) < 0.1 * math.sqrt(3) * 0.0005
    assert la.rotation_span_rad > 0.2
    tcp = apply_lever_arm(tr, la)
    assert np.allclose(tcp.position_m, tool, atol=0.003)
    assert np.array_equal(tcp.quat_xyzw, tr.quat_xyzw)


def test_lever_arm_exact_and_invalid_samples():
    rng = np.random.default_rng(11)
    tr = marker_traj(rng, 50, 0.5)
    tool = tr.position_m + tr.rotation().apply(L_TRUE)
    tool[3] = np.nan  # tool not measured
    valid = np.ones(50, bool)
    valid[7] = False
    tr2 = Trajectory.from_arrays(tr.t_s, tr.position_m, tr.quat_xyzw, valid=valid)
    la = lever_arm(tr2, tool, offset=True)
    assert la.n == 48 and np.isnan(la.residuals_m[3]) and np.isnan(la.residuals_m[7])
    assert np.allclose(la.l_m, L_TRUE, atol=1e-10) and np.allclose(la.offset_m, 0, atol=1e-10)
    tcp = apply_lever_arm(tr2, L_TRUE)
    assert np.isnan(tcp.position_m[7]).all() and not tcp.valid[7]
    ok = np.isfinite(tool[:, 0]) & valid
    assert np.allclose(tcp.position_m[ok], tool[ok], atol=1e-12)


def test_lever_arm_unobservable_rotation():
    rng = np.random.default_rng(12)
    tool_of = lambda tr: tr.position_m + tr.rotation().apply(L_TRUE)  # noqa: E731
    # rotation about one axis only: l along that axis looks like the offset c
    tr = marker_traj(rng, 200, 0.8, axis=[0.0, 0.0, 1.0])
    with pytest.raises(OptivibError, match="not separable from the offset") as e:
        lever_arm(tr, tool_of(tr), offset=True)
    assert "\n" not in str(e.value)
    # +-0.3 deg about all axes is below the 0.02 rad threshold
    tr = marker_traj(rng, 200, math.radians(0.3))
    with pytest.raises(OptivibError, match="not separable"):
        lever_arm(tr, tool_of(tr), offset=True)
    # without an unknown offset the lever arm needs no rotation at all
    la = lever_arm(tr, tool_of(tr))
    assert np.allclose(la.l_m, L_TRUE, atol=1e-10) and la.rotation_span_rad < 0.02
    with pytest.raises(OptivibError, match="samples but the trajectory"):
        lever_arm(tr, tool_of(tr)[:10])


def test_apply_lever_arm_covariance():
    """A pure attitude error dr moves the tool point by dr x (R l): its position variance grows by
    |R l|^2 sigma^2 perpendicular to R l."""
    tr0 = Trajectory.from_arrays([0.0, 1.0], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    cov = np.zeros((2, 6, 6))
    cov[:, 3:, 3:] = np.eye(3) * 1e-4
    tr = Trajectory(t_s=tr0.t_s, position_m=tr0.position_m, quat_xyzw=tr0.quat_xyzw, valid=tr0.valid,
                    reason=tr0.reason, cov=cov)
    out = apply_lever_arm(tr, [0.0, 0.0, 2.0])
    assert np.allclose(np.diag(out.cov[0])[:3], [4e-4, 4e-4, 0.0])
    assert isinstance(fit_similarity(np.eye(3) + 0.1, np.eye(3) + 0.1), FrameFit)
