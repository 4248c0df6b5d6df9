"""Online pose fusion (:class:`optivib.pose.OnlineFusion`) against the offline :func:`optivib.pose.fuse`."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import OnlineFusion, Trajectory, Weights, fuse

SIG_A = np.array([4e-3, 6e-3, 2e-3, *np.radians([0.3, 0.2, 0.5])])
SIG_B = np.array([2e-3, 2.5e-3, 3e-3, *np.radians([0.8, 0.6, 1.0])])


def _source(name, t, sig, seed, valid):
    rng = np.random.default_rng(seed)
    p = np.stack([0.5 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t), 0.1 + 0.005 * t], axis=1)
    r = Rotation.from_euler("xyz", np.stack([0.2 * np.sin(0.4 * t), 0.15 * np.cos(0.3 * t),
                                             3.0 + 0.4 * np.sin(0.25 * t)], axis=1))  # yaw across +-pi
    n = rng.normal(size=(t.size, 6)) * sig
    return Trajectory.from_arrays(t, p + n[:, :3], (Rotation.from_rotvec(n[:, 3:]) * r).as_quat(), name=name,
                                  valid=valid)


def _sources():
    # SLAM at 20 Hz with a 3 s dropout and a late start; markers at 30 Hz (jittered clock) with invalid frames
    ta = np.arange(0.5, 20.0, 0.05)
    va = ~((ta > 6.0) & (ta < 9.0))
    rng = np.random.default_rng(1)
    tb = np.cumsum(np.full(600, 1 / 30) + rng.uniform(-0.003, 0.003, 600))
    vb = rng.uniform(size=tb.size) > 0.1
    vb[(tb > 12.0) & (tb < 12.5)] = False  # both briefly out, with the SLAM dropout not overlapping: ...
    va[(ta > 12.1) & (ta < 12.4)] = False  # ... HALT between 12.1 and 12.4 s
    return _source("slam", ta, SIG_A, 2, va), _source("marker", tb, SIG_B, 3, vb)


@pytest.mark.parametrize("lag_s", [0.0, 0.04])
def test_online_fusion_is_the_offline_result_within_max_age(lag_s):
    a, b = _sources()
    w = Weights.from_sigmas(["slam", "marker"], [SIG_A, SIG_B])
    max_age, max_gap = 0.15, 0.08
    offline = fuse([a, b], weights=w, max_age_s=max_age, max_gap_s=max_gap)
    # the samples as they arrive: the marker source lagging by lag_s (<= max_age - max_gap)
    arrivals = sorted([(t, "slam", k) for k, t in enumerate(a.t_s)] +
                      [(t + lag_s, "marker", k) for k, t in enumerate(b.t_s)])
    online = OnlineFusion(["slam", "marker"], w, max_age_s=max_age, max_gap_s=max_gap)
    parts, latency = [], []
    for clock, name, k in arrivals:
        src = a if name == "slam" else b
        out = online.add(name, src.t_s[k], src.position_m[k], src.quat_xyzw[k], bool(src.valid[k]))
        if out is not None:
            parts.append(out)
            latency.append(clock - out.t_s)
    parts.append(online.finish())
    t = np.concatenate([p.t_s for p in parts])
    np.testing.assert_array_equal(t, offline.t_s)
    np.testing.assert_array_equal(np.concatenate([p.state for p in parts]), offline.state)
    np.testing.assert_array_equal(np.concatenate([p.sources_used for p in parts]), offline.sources_used)
    np.testing.assert_allclose(np.concatenate([p.traj.position_m for p in parts]), offline.traj.position_m,
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.concatenate([p.traj.quat_xyzw for p in parts]), offline.traj.quat_xyzw,
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.concatenate([p.variance for p in parts]), offline.variance, rtol=1e-15)
    assert [tr for p in parts for tr in p.transitions] == offline.transitions
    # every state the fallback logic has was visited, HALT included
    assert {"FUSED", "SLAM_ONLY", "MARKER_ONLY", "HALT"} <= set(offline.state)
    # decided within max_age (+ the lag, + one sample interval of the slower source before the clock moves)
    lat = np.concatenate(latency)
    assert lat.max() <= max_age + lag_s + 0.05 + 1e-9


def test_online_fusion_keeps_bounded_memory():
    a, b = _sources()
    w = Weights.from_sigmas(["slam", "marker"], [SIG_A, SIG_B])
    online = OnlineFusion(["slam", "marker"], w, max_age_s=0.15)
    for k in range(a.n):
        online.add("slam", a.t_s[k], a.position_m[k], a.quat_xyzw[k], bool(a.valid[k]))
    # 390 samples fed; the buffer holds only what an undecided time can still need (~max_age + max_gap)
    assert len(online._buf["slam"].t) < 20


def test_online_fusion_bad_input():
    w = Weights.from_sigmas(["a", "b"], [SIG_A, SIG_B])
    with pytest.raises(OptivibError, match="max_gap_s 0.3: expected 0 <= max_gap_s <= max_age_s"):
        OnlineFusion(["a", "b"], w, max_age_s=0.2, max_gap_s=0.3)
    f = OnlineFusion(["a", "b"], w, max_age_s=0.2)
    f.add("a", 1.0, [0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(OptivibError, match="not after the previous one"):
        f.add("a", 0.5, [0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(OptivibError, match="unknown source 'c'"):
        f.add("c", 2.0, [0, 0, 0], [0, 0, 0, 1])
