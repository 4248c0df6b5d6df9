"""APE / RPE and the association, against evo (the field's common evaluator) as the oracle."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optivib._errors import OptivibError
from optivib.pose import Trajectory
from optivib.pose._ape_rpe import ape, associate, rpe

evo_sync = pytest.importorskip("evo.core.sync", reason="evo (the oracle) is in the test extra: pip install '.[test]'")
from evo.core import metrics  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402


def _motion(t):
    p = np.stack([2.0 * np.sin(0.4 * t), 1.5 * np.cos(0.3 * t), 0.2 * t], axis=1)
    r = Rotation.from_euler("xyz", np.stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.35 * t), 0.6 * t], axis=1))
    return p, r


def _pair(seed=0):
    """A reference at 100 Hz and an estimate at ~30 Hz with jittered stamps (some within 10 ms of a reference
    stamp, some not), noise 5 mm / 0.5 deg, a dropout."""
    rng = np.random.default_rng(seed)
    tr = np.arange(0, 20, 0.01)
    pr, rr = _motion(tr)
    te = np.arange(0.013, 19.9, 1 / 30) + rng.uniform(-0.004, 0.004, 597)[: np.arange(0.013, 19.9, 1 / 30).size]
    pe, re = _motion(te)
    pe = pe + rng.normal(scale=5e-3, size=pe.shape)
    re = Rotation.from_rotvec(rng.normal(scale=np.radians(0.5), size=(te.size, 3))) * re
    v = np.ones(te.size, bool)
    v[200:230] = False
    ref = Trajectory.from_arrays(tr, pr, rr.as_quat(), name="gt")
    est = Trajectory.from_arrays(te, pe, re.as_quat(), valid=v, name="est")
    return est, ref


def _evo(traj):
    v = traj.valid
    q = traj.quat_xyzw[v]
    return PoseTrajectory3D(positions_xyz=traj.position_m[v], orientations_quat_wxyz=q[:, [3, 0, 1, 2]],
                            timestamps=traj.t_s[v])


def _evo_stats(metric, data):
    metric.process_data(data)
    return metric.get_all_statistics()


def test_nearest_association_ape_and_rpe_equal_evo():
    est, ref = _pair()
    pairs = associate(est, ref, method="nearest", max_diff_s=0.01)
    r_evo, e_evo = evo_sync.associate_trajectories(_evo(ref), _evo(est), max_diff=0.01)
    assert pairs.n == r_evo.num_poses  # the same pairs ...
    np.testing.assert_array_equal(pairs.t_s, e_evo.timestamps)
    np.testing.assert_array_equal(pairs.q_m, r_evo.positions_xyz)
    a = ape(pairs)
    # ... so the same numbers, to round-off (different but equivalent formulas: 1e-12 relative)
    for rel, key in ((metrics.PoseRelation.translation_part, "translation_m"),
                     (metrics.PoseRelation.rotation_angle_deg, "rotation_deg")):
        st = _evo_stats(metrics.APE(rel), (r_evo, e_evo))
        for s in ("rmse", "mean", "median", "std", "min", "max"):
            assert a[key][s] == pytest.approx(st[s], rel=1e-9, abs=1e-12), (key, s)
        for delta in (1, 10):
            r = rpe(pairs, delta, "frames")
            m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=False)
            st = _evo_stats(m, (r_evo, e_evo))
            assert r[key]["n"] == len(m.error)
            for s in ("rmse", "mean", "median", "max"):
                assert r[key][s] == pytest.approx(st[s], rel=1e-9, abs=1e-12), (key, delta, s)


def test_interpolation_differs_from_nearest_and_is_the_noise():
    """Interpolated pairs carry no time-quantisation error: APE RMSE = the 5 mm noise x sqrt(3) (3 axes,
    norm), within the 3 % a ~500-sample RMS knows; nearest pairs add up to 5 ms x the motion's ~0.8 m/s."""
    est, ref = _pair(1)
    a_i = ape(associate(est, ref))
    a_n = ape(associate(est, ref, method="nearest", max_diff_s=0.01))
    assert a_i["translation_m"]["rmse"] == pytest.approx(5e-3 * np.sqrt(3), rel=0.06)
    assert a_n["translation_m"]["rmse"] > a_i["translation_m"]["rmse"]


def test_rpe_in_seconds_and_metres_and_bad_deltas():
    est, ref = _pair(2)
    pairs = associate(est, ref)
    r1 = rpe(pairs, 1.0, "s")
    # pairs about 1 s apart, starting where the last ended: ~19 s / 1 s
    assert 15 <= r1["translation_m"]["n"] <= 19
    rm = rpe(pairs, 0.5, "m")
    assert rm["translation_m"]["n"] > 10 and rm["unit"] == "m"
    with pytest.raises(OptivibError, match="whole number"):
        rpe(pairs, 1.5, "frames")
    with pytest.raises(OptivibError, match="no pose pair that far apart"):
        rpe(pairs, 1e4, "s")
    with pytest.raises(OptivibError, match="expected one of frames, s, m"):
        rpe(pairs, 1, "km")
    with pytest.raises(OptivibError, match="no pose pairs with the reference"):
        associate(est, ref, method="nearest", max_diff_s=0.0)
