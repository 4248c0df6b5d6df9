"""Geometric moving average (paper Eq. 5): closed-form responses, SO(3) version, validity handling."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import GMA_ALPHA, Trajectory, gma, gma_rotation, gma_trajectory


def test_step_response_closed_form():
    a = GMA_ALPHA
    x = np.r_[0.0, np.ones(300)]  # S_0 = s_0 = 0, unit step from sample 1
    k = np.arange(x.size)
    # exact: S_k = 1 - (1 - a)^k; lfilter's recursion is the same arithmetic, so only rounding (~1e-15)
    np.testing.assert_allclose(gma(x, a), 1.0 - (1.0 - a) ** k, atol=1e-12, rtol=0)
    # S_0 = s_0 (not alpha * s_0): a constant signal passes unchanged
    np.testing.assert_allclose(gma(np.full((50, 3), 7.5)), 7.5, rtol=0, atol=1e-12)
    # alpha = 1: no filtering
    v = np.random.default_rng(0).normal(size=(20, 2, 3))
    np.testing.assert_allclose(gma(v, 1.0), v, atol=1e-15)


def test_ramp_lag_is_one_minus_alpha_over_alpha_samples():
    a = 0.1
    j = np.arange(400.0)
    y = gma(j, a)
    # steady state: a ramp of slope 1/sample trails by (1 - a)/a samples (9 for 0.1); transient 0.9^400 ~ 5e-19
    assert y[-1] == pytest.approx(j[-1] - (1 - a) / a, abs=1e-9)


def test_invalid_samples_hold_the_state():
    a = 0.2
    x = np.array([np.nan, 1.0, 2.0, 100.0, 3.0, np.nan, 4.0])
    valid = np.array([True, True, True, False, True, True, True])  # first is NaN -> also invalid
    y = gma(x, a, valid=valid)
    # by hand over the valid samples 1, 2, 3, 4 (S_0 = 1)
    s = [1.0]
    for v in (2.0, 3.0, 4.0):
        s.append((1 - a) * s[-1] + a * v)
    expect = [np.nan, s[0], s[1], s[1], s[2], s[2], s[3]]
    np.testing.assert_allclose(y, expect, atol=1e-15)


def test_alpha_checked():
    for bad in (0, -0.1, 1.5, "x"):
        with pytest.raises(OptivibError, match=r"alpha .*: expected a number in \(0, 1\]"):
            gma(np.ones(3), bad)
    with pytest.raises(OptivibError, match=r"rotations: expected quaternions \(n, 4\) scalar-last"):
        gma_rotation(np.ones((3, 3)))


def _yaw_ramp(n, rate_deg, yaw0_deg, tilt):
    yaw = yaw0_deg + rate_deg * np.arange(n)
    return yaw, Rotation.from_euler("z", yaw[:, None], degrees=True) * tilt


def test_rotation_crossing_yaw_180_is_smooth_and_lags_as_predicted():
    a = GMA_ALPHA
    n, w = 1200, 0.5  # deg/sample; crosses yaw +180 deg at sample 600
    tilt = Rotation.from_euler("YX", [10.0, 5.0], degrees=True)  # ZYX: yaw varies, pitch 10, roll 5 fixed
    yaw, R = _yaw_ramp(n, w, -120.0, tilt)
    q = gma_rotation(R.as_quat(), a)
    # Prediction: about the fixed (world z) axis the SO(3) filter is Eq. 5 on the angle, so the error of the
    # ramp obeys e_j = (1-a)(e_{j-1} + w), e_0 = 0  ->  e_j = L (1 - (1-a)^j),  L = w (1-a)/a = 24.5 deg
    # (a lag of (1-a)/a = 49 samples).  Exact up to rounding accumulated over 1200 compositions (~1e-13
    # each) -> 1e-9 rad.
    L = w * (1 - a) / a
    assert L / w == pytest.approx(49.0)
    e = L * (1 - (1 - a) ** np.arange(n))
    expected = Rotation.from_euler("z", (yaw - e)[:, None], degrees=True) * tilt
    err = (Rotation.from_quat(q).inv() * expected).magnitude()
    assert err.max() < 1e-9
    # smooth: consecutive outputs differ by at most the input rate (no jump where yaw wraps)
    step = np.degrees((Rotation.from_quat(q[:-1]).inv() * Rotation.from_quat(q[1:])).magnitude())
    assert step.max() <= w + 1e-9
    # quaternion signs are continuous too
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    # the filtered yaw (Euler ZYX) wraps through +-180 like the input, pitch/roll stay put
    eul = Rotation.from_quat(q).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(eul[:, 1:], [[10.0, 5.0]] * n, atol=1e-7)

    # Component-wise filtering of the Euler angles, for contrast: the yaw input jumps -360 deg at the wrap and
    # the filter slides the output through 0 deg instead -> errors of ~180 deg, a huge spurious motion.
    naive = Rotation.from_euler("ZYX", gma(R.as_euler("ZYX", degrees=True), a), degrees=True)
    err_naive = np.degrees((naive.inv() * expected).magnitude())
    assert err_naive[:600].max() < 1e-6   # fine before the wrap (same maths as above)
    assert err_naive.max() > 90.0         # broken after it
    naive_step = np.degrees((naive[:-1].inv() * naive[1:]).magnitude())
    assert naive_step.max() > 5 * w       # and it moves far faster than the input ever does


def test_rotation_small_angle_limit_equals_vector_gma():
    rng = np.random.default_rng(1)
    n = 600
    rv = 1e-3 * rng.normal(size=(n, 3)) + 1e-3  # small noisy rotations (~2e-3 rad)
    q = gma_rotation(Rotation.from_rotvec(rv), GMA_ALPHA)   # Rotation input accepted
    got = Rotation.from_quat(q).as_rotvec()
    ref = gma(rv, GMA_ALPHA)
    # SO(3) vs vector composition differ at second order (BCH term |S x s|/2 <= ~2e-6 rad for 2e-3 rad
    # angles, smaller here as S and s are nearly parallel: observed ~3e-10); the filtered signal is ~1.7e-3,
    # so agreement to 1e-6 (0.06 %) is the small-angle limit
    assert np.abs(got - ref).max() < 1e-6
    # and it gets better quadratically: 10x smaller angles -> ~100x smaller difference
    q2 = gma_rotation(Rotation.from_rotvec(rv / 10), GMA_ALPHA)
    d2 = np.abs(Rotation.from_quat(q2).as_rotvec() - ref / 10).max()
    assert d2 < np.abs(got - ref).max() / 50


def test_gma_trajectory_keeps_validity():
    n = 100
    t = np.arange(n) / 100.0
    rng = np.random.default_rng(2)
    p = np.cumsum(rng.normal(scale=1e-3, size=(n, 3)), axis=0)
    q = Rotation.from_rotvec(np.cumsum(rng.normal(scale=1e-2, size=(n, 3)), axis=0)).as_quat()
    v = np.ones(n, bool)
    v[[10, 11, 50]] = False
    tr = Trajectory.from_arrays(t, p, q, valid=v, name="marker")
    out = gma_trajectory(tr, alpha=0.05)
    np.testing.assert_array_equal(out.valid, tr.valid)
    assert list(out.reason) == list(tr.reason) and out.name == "marker"
    assert np.all(np.isnan(out.position_m[~v])) and out.meta["gma_alpha"] == 0.05
    # positions: the vector GMA over the valid samples only
    np.testing.assert_allclose(out.position_m[v], gma(p[v], 0.05), atol=1e-15)
    np.testing.assert_allclose(np.abs(np.sum(out.quat_xyzw[v] * gma_rotation(q[v], 0.05), axis=1)), 1.0,
                               atol=1e-12)


def _gma_rotation_reference(q, alpha, valid):
    """The textbook recursion with a scipy Rotation per sample: R_j = R_{j-1} exp(alpha log(R_{j-1}^T R_j))."""
    q = np.asarray(q, float)
    ok = np.asarray(valid, bool) & np.all(np.isfinite(q), axis=1)
    out = np.full(q.shape, np.nan)
    iv = np.flatnonzero(ok)
    S = Rotation.from_quat(q[iv[0]])
    qs = [S.as_quat()]
    for j in iv[1:]:
        S = S * Rotation.from_rotvec(alpha * (S.inv() * Rotation.from_quat(q[j])).as_rotvec())
        qj = S.as_quat()
        qs.append(-qj if np.dot(qj, qs[-1]) < 0 else qj)
    last = -1
    for i in range(q.shape[0]):
        if ok[i]:
            last += 1
        if last >= 0:
            out[i] = qs[last]
    return out


@pytest.mark.parametrize("alpha", [GMA_ALPHA, 0.3, 1.0])
def test_rotation_gma_equals_the_rotation_object_recursion(alpha):
    # random walk with large steps (up to ~170 deg), unnormalised input of random sign, dropouts and NaN
    rng = np.random.default_rng(7)
    n = 600
    steps = Rotation.from_rotvec(rng.normal(scale=0.9, size=(n, 3)))
    R = [Rotation.identity()]
    for s in steps[1:]:
        R.append(R[-1] * s)
    q = np.array([r.as_quat() for r in R]) * rng.uniform(0.5, 2.0, (n, 1)) * rng.choice([-1, 1], (n, 1))
    valid = rng.random(n) > 0.2
    valid[:3] = False
    q[rng.integers(0, n, 10)] = np.nan
    got = gma_rotation(q, alpha, valid=valid)
    ref = _gma_rotation_reference(q, alpha, valid)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
