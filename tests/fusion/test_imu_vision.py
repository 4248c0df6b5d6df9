"""Vision + accelerometer fusion (:mod:`optivib.fusion`) against a synthetic boom tip with known motion."""

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from optivib import OptivibError
from optivib.fusion import FusedDisplacement, estimate_accel_noise, fuse_imu_vision, imu_only, vision_only

FS_IMU_HZ = 500.0
FS_VIS_HZ = 60.0
DURATION_S = 20.0
SIGMA_VIS_M = 5e-5      # 0.05 mm white vision noise
SIGMA_ACC_M_S2 = 0.02   # white noise of one 500 Hz sample: 1.3 mm/s^2/sqrt(Hz), a common MEMS grade
BIAS_M_S2 = 0.05        # constant part of the accelerometer bias
DRIFT_M_S2 = 0.02       # linear bias drift over the record (temperature)
VIS_OFFSET_S = 0.0037   # vision clock not on the IMU grid: every vision sample falls between IMU samples
#: vibration modes (f_hz, amplitude_m, phase_rad): 2-15 Hz, ~1 mm in all
MODES = ((2.3, 0.8e-3, 0.3), (7.1, 0.5e-3, 1.2), (13.7, 0.3e-3, 2.0))
#: rigid move: minimum-jerk profile of 100 mm from 4 s to 9 s
MOVE_START_S, MOVE_M, MOVE_S = 4.0, 0.1, 5.0


def boom_tip(t):
    """True displacement (m) and acceleration (m/s^2) of the boom tip at times ``t``."""
    tau = np.clip((t - MOVE_START_S) / MOVE_S, 0.0, 1.0)
    p = MOVE_M * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
    a = MOVE_M * (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / MOVE_S ** 2
    for f, amp, ph in MODES:
        w = 2 * np.pi * f
        p = p + amp * np.sin(w * t + ph)
        a = a - w * w * amp * np.sin(w * t + ph)
    return p, a


def make_scene(seed=1):
    rng = np.random.default_rng(seed)
    t_imu = np.arange(int(DURATION_S * FS_IMU_HZ)) / FS_IMU_HZ
    p_imu, a_imu = boom_tip(t_imu)
    bias = BIAS_M_S2 + DRIFT_M_S2 * t_imu / DURATION_S
    acc = a_imu + bias + rng.normal(0.0, SIGMA_ACC_M_S2, t_imu.size)
    t_vis = VIS_OFFSET_S + np.arange(int((DURATION_S - VIS_OFFSET_S) * FS_VIS_HZ)) / FS_VIS_HZ
    z = boom_tip(t_vis)[0] + rng.normal(0.0, SIGMA_VIS_M, t_vis.size)
    valid = np.ones(t_vis.size, bool)
    valid[rng.choice(np.arange(20, t_vis.size - 20), 8, replace=False)] = False  # a few tracker dropouts
    z[~valid] = np.nan
    return dict(t_imu=t_imu, acc=acc, p_true=p_imu, bias_true=bias, t_vis=t_vis, z=z,
                sigma=np.full(t_vis.size, SIGMA_VIS_M), valid=valid)


@pytest.fixture(scope="module")
def scene():
    return make_scene()


@pytest.fixture(scope="module")
def fused(scene):
    s = scene
    return fuse_imu_vision(s["t_imu"], s["acc"], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"])


@pytest.fixture(scope="module")
def filtered(scene, fused):
    s = scene
    return fuse_imu_vision(s["t_imu"], s["acc"], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"],
                           smoother=False, accel_noise_m_s2=fused.settings["accel_noise_m_s2"],
                           bias_random_walk_m_s3=fused.settings["bias_random_walk_m_s3"])


def _inside(scene, res):
    """IMU samples inside the vision span (where the vision-only baseline exists)."""
    t = scene["t_imu"]
    return res.valid & (t >= scene["t_vis"][0]) & (t <= scene["t_vis"][-1])


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def test_result_shape_and_fields(scene, fused):
    assert isinstance(fused, FusedDisplacement)
    n = scene["t_imu"].size
    for name in ("t_s", "disp_m", "sigma_m", "vel_m_s", "sigma_vel_m_s", "bias_m_s2", "sigma_bias_m_s2", "valid"):
        assert getattr(fused, name).shape == (n,), name
    assert np.array_equal(fused.t_s, scene["t_imu"])
    assert fused.valid.all() and np.isfinite(fused.disp_m).all() and (fused.sigma_m > 0).all()
    assert fused.innovation_m.shape == fused.nis.shape == scene["t_vis"].shape
    assert np.array_equal(fused.vis_used, scene["valid"])
    assert np.isnan(fused.nis[~scene["valid"]]).all() and np.isfinite(fused.nis[scene["valid"]]).all()
    st = fused.settings
    assert st["n_vision_used"] == scene["valid"].sum() and st["smoother"] is True
    # every vision sample is between IMU samples: one extra node each
    assert st["n_nodes"] == scene["t_imu"].size + scene["t_vis"].size
    with pytest.raises(Exception):
        fused.disp_m[0] = 1.0  # read-only


def test_fused_beats_vision_only_and_imu_only(scene, fused):
    """Acceptance: the fused RMS error is below both baselines'."""
    s = scene
    m = _inside(s, fused)
    err_fused = _rms((fused.disp_m - s["p_true"])[m])
    err_vision = _rms((vision_only(s["t_imu"], s["t_vis"], s["z"], valid=s["valid"]) - s["p_true"])[m])
    # IMU-only (optivib.sensors.integrate_displacement: Butterworth band-pass 1-40 Hz + frequency-domain
    # double integration); its processing band contains the 1.5-30 Hz band used for the fair comparison below
    imu = imu_only(s["t_imu"], s["acc"], (1.0, 40.0)).disp_m
    err_imu = _rms((imu - s["p_true"])[m])
    # vision-only: the cubic spline through 0.05 mm white noise, about 0.047 mm RMS; the fusion follows the
    # accelerometer above the ~2 Hz crossover where the camera noise dominates (reported sigma ~0.013 mm):
    # expect ~0.013 mm, i.e. a ratio ~0.27; 0.5 leaves room for other seeds
    assert err_fused < 0.5 * err_vision, (err_fused, err_vision)
    assert err_fused < 25e-6
    # IMU-only loses the 100 mm rigid move (below the band by design): ~80 mm RMS
    assert err_fused < 0.01 * err_imu, (err_fused, err_imu)
    # fair comparison in the vibration band, where the IMU-only baseline is meant to work: zero-phase
    # Butterworth 1.5-30 Hz band-pass of the error signals, 2 s trimmed at both ends (IMU-only taper, filter
    # edges).  Both rely on the same accelerometer there (~8 um of double-integrated noise from 1.5 Hz up);
    # the fusion gains near the lower band edge, where the camera helps: 7.6 vs 8.4 um for this seed, 10-25 %
    # better over seeds 0-3
    sos = butter(4, (1.5, 30.0), btype="bandpass", fs=FS_IMU_HZ, output="sos")
    trim = int(2 * FS_IMU_HZ)

    def band_rms(x):
        return _rms(sosfiltfilt(sos, x)[trim:-trim])

    b_fused = band_rms(fused.disp_m - s["p_true"])
    b_imu = band_rms(imu - s["p_true"])
    b_vision = band_rms(np.nan_to_num(vision_only(s["t_imu"], s["t_vis"], s["z"], valid=s["valid"])
                                      - s["p_true"]))
    assert b_fused < b_imu, (b_fused, b_imu)
    assert b_fused < 0.3 * b_vision, (b_fused, b_vision)


def test_smoother_beats_filter(scene, fused, filtered):
    m = _inside(scene, fused)
    e_s = _rms((fused.disp_m - scene["p_true"])[m])
    e_f = _rms((filtered.disp_m - scene["p_true"])[m])
    # the smoother uses the vision samples on both sides: about half the causal filter's error here
    assert e_s < 0.8 * e_f, (e_s, e_f)
    assert (fused.sigma_m[m] <= filtered.sigma_m[m] * (1 + 1e-9)).all()


@pytest.mark.parametrize("which", ["fused", "filtered"])
def test_sigma_is_honest(scene, which, request):
    res = request.getfixturevalue(which)
    m = _inside(scene, res)
    zs = ((res.disp_m - scene["p_true"]) / res.sigma_m)[m]
    # the errors are correlated over ~1/(2 x 2 Hz crossover): ~80 independent values in 20 s, so the std of
    # zs scatters by ~1/sqrt(2 * 80) = 8 % and its mean by ~0.11; bands of about 3.5 to 4 of those
    assert 0.75 < np.std(zs) < 1.3, np.std(zs)
    assert abs(np.mean(zs)) < 0.45, np.mean(zs)
    # and the same for the velocity (true velocity by central differences of the analytic displacement)
    t = scene["t_imu"]
    h = 1e-5
    v_true = (boom_tip(t + h)[0] - boom_tip(t - h)[0]) / (2 * h)
    zv = ((res.vel_m_s - v_true) / res.sigma_vel_m_s)[m]
    assert 0.7 < np.std(zv) < 1.4, np.std(zv)


def test_bias_recovered_within_sigma(scene, fused):
    m = _inside(scene, fused)
    zb = ((fused.bias_m_s2 - scene["bias_true"]) / fused.sigma_bias_m_s2)[m]
    # the bias error is correlated over seconds (few independent values): RMS of z below 2 and the value
    # in the middle of the record within 3 sigma; its sigma ~1 mm/s^2 against a bias of 50-70 mm/s^2
    assert _rms(zb) < 2.0, _rms(zb)
    k = int(0.5 * scene["t_imu"].size)
    assert abs(fused.bias_m_s2[k] - scene["bias_true"][k]) < 3 * fused.sigma_bias_m_s2[k]
    assert np.median(fused.sigma_bias_m_s2) < 3e-3


def test_nis_consistent(fused):
    # ~1180 innovations: the mean NIS of a consistent filter is 1 +- sqrt(2/1180) = 0.04
    assert fused.consistent, (fused.nis_mean, fused.nis_interval_95)
    assert abs(fused.nis_mean - 1.0) < 0.1
    lo, hi = fused.nis_interval_95
    assert 0.9 < lo < 1.0 < hi < 1.1
    assert fused.settings["nis_mean"] == fused.nis_mean


def test_default_noise_parameters(scene, fused):
    st = fused.settings
    # the spectrum's floor between 125 and 225 Hz is the white noise alone (the modes are below 15 Hz):
    # 10 000 samples, ~19 Welch segments x ~40 bins: a few per cent
    assert st["accel_noise_m_s2"] == pytest.approx(SIGMA_ACC_M_S2, rel=0.05)
    assert st["accel_noise_source"].startswith("estimated")
    assert st["bias_random_walk_source"].startswith("maximum likelihood")
    # a linear drift of 0.02 m/s^2 in 20 s looks like a random walk of roughly 0.02/sqrt(20) = 4.5e-3; the
    # likelihood is flat within a factor of a few
    assert 1e-4 < st["bias_random_walk_m_s3"] < 3e-2
    assert not st["bias_random_walk_grid"]["on_edge"]


def test_estimate_accel_noise():
    rng = np.random.default_rng(5)
    t = np.arange(30000) / 500.0
    a = 4.0 * np.sin(2 * np.pi * 6.0 * t) + 0.3 * np.sin(2 * np.pi * 0.2 * t) + rng.normal(0.0, 0.03, t.size)
    a[(t > 10) & (t < 10.5)] += 0.5 * np.sin(2 * np.pi * 160.0 * t[(t > 10) & (t < 10.5)])  # a short line
    assert estimate_accel_noise(t, a) == pytest.approx(0.03, rel=0.05)


def test_exact_discretisation_between_imu_samples():
    """Linear acceleration, noise-free sensors: the model is exact, so are the estimates.

    A zero-order hold of the acceleration would be off by ~dt/2 x velocity ~ 1e-5 m; vision samples
    between IMU samples are reached by predicting to their times, so their innovations vanish too.
    """
    t_imu = np.arange(2000) / 500.0
    j, a0, v0, p0, bias = 0.1, 0.3, 0.02, 0.01, 0.05

    def p(t):
        return p0 + v0 * t + a0 * t ** 2 / 2 + j * t ** 3 / 6

    acc = a0 + j * t_imu + bias
    t_vis = 0.0037 + np.arange(230) / 60.0
    res = fuse_imu_vision(t_imu, acc, t_vis, p(t_vis), 1e-6, accel_noise_m_s2=1e-9, bias_random_walk_m_s3=1e-9,
                          output="all")
    used = res.vis_used
    assert np.abs(res.innovation_m[used][5:]).max() < 1e-9
    assert np.abs(res.disp_m - p(res.t_s)).max() < 1e-9
    assert np.abs(res.bias_m_s2 - bias).max() < 1e-6
    assert res.t_s.size == t_imu.size + t_vis.size


def test_a_fast_vibration_is_integrated_to_fourth_order():
    """A 30 Hz, 1 mm vibration sampled at 500 Hz, noise-free accelerometer trusted over a noisy camera.

    The linear interpolant of the samples alone integrates to an amplitude low by (2 pi f dt)^2 / 12 = 1.2 %
    (12 um); with the curvature correction the residual is of fourth order, ~0.02 % (0.2 um) plus the
    camera's pull (sigma 1 mm over 120 samples): below 1 um, where 12 um would fail by far.
    """
    f, amp, fs = 30.0, 1e-3, 500.0
    t_imu = np.arange(2000) / fs
    w = 2 * np.pi * f
    acc = -w * w * amp * np.sin(w * t_imu)
    t_vis = 0.0037 + np.arange(230) / 60.0
    res = fuse_imu_vision(t_imu, acc, t_vis, amp * np.sin(w * t_vis), 1e-3, accel_noise_m_s2=1e-9,
                          bias_random_walk_m_s3=1e-9)
    m = (t_imu > 0.5) & (t_imu < 3.5)
    err = res.disp_m[m] - amp * np.sin(w * t_imu[m])
    assert np.abs(err).max() < 1e-6, np.abs(err).max()


def test_coincident_times_share_nodes():
    t_imu = np.arange(1000) / 500.0
    rng = np.random.default_rng(0)
    acc = rng.normal(0, 0.01, t_imu.size)
    t_vis = t_imu[::10].copy()  # 50 Hz, on the IMU grid
    res = fuse_imu_vision(t_imu, acc, t_vis, np.zeros(t_vis.size), 1e-4, accel_noise_m_s2=0.01,
                          bias_random_walk_m_s3=1e-3)
    assert res.settings["n_nodes"] == t_imu.size


def test_output_at_vision_times(scene, fused):
    s = scene
    res = fuse_imu_vision(s["t_imu"], s["acc"], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"],
                          output="vision", accel_noise_m_s2=fused.settings["accel_noise_m_s2"],
                          bias_random_walk_m_s3=fused.settings["bias_random_walk_m_s3"])
    assert np.array_equal(res.t_s, s["t_vis"]) and res.valid.all()
    # same estimate, other times: interpolating the IMU-time output agrees far below the sigma (the
    # displacement changes by < 0.05 mm per 2 ms step; linear interpolation error of a 13.7 Hz, 0.3 mm
    # mode over 2 ms: 0.3 mm x (2 pi 13.7 x 0.002)^2 / 8 = 1.1 um)
    interp = np.interp(s["t_vis"], fused.t_s, fused.disp_m)
    assert np.abs(res.disp_m - interp).max() < 3e-6
    assert res.disp_m[~s["valid"]] == pytest.approx(boom_tip(s["t_vis"][~s["valid"]])[0], abs=5 * 2e-5)


def test_gravity_removed_by_mean_initial_bias(scene, fused):
    s = scene
    kw = dict(vis_valid=s["valid"], accel_noise_m_s2=fused.settings["accel_noise_m_s2"],
              bias_random_walk_m_s3=fused.settings["bias_random_walk_m_s3"])
    ref = fuse_imu_vision(s["t_imu"], s["acc"], s["t_vis"], s["z"], s["sigma"], **kw)
    res = fuse_imu_vision(s["t_imu"], s["acc"] + 9.80665, s["t_vis"], s["z"], s["sigma"],
                          initial_bias_m_s2="mean", **kw)
    assert res.settings["initial_bias_m_s2"] == pytest.approx(9.80665 + BIAS_M_S2 + DRIFT_M_S2 / 2, abs=0.01)
    # linear model: only the (wide) prior of the residual bias differs -> practically the same estimate
    assert np.abs(res.disp_m - ref.disp_m).max() < 1e-6
    assert np.abs(res.bias_m_s2 - 9.80665 - ref.bias_m_s2).max() < 1e-4


def test_invalid_imu_samples_are_bridged(scene, fused):
    s = scene
    imu_valid = np.ones(s["t_imu"].size, bool)
    imu_valid[5000:5010] = False
    acc = s["acc"].copy()
    acc[6000] = np.nan
    res = fuse_imu_vision(s["t_imu"], acc, s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"], imu_valid=imu_valid,
                          accel_noise_m_s2=fused.settings["accel_noise_m_s2"],
                          bias_random_walk_m_s3=fused.settings["bias_random_walk_m_s3"])
    assert (~res.valid).sum() == 11 and not res.valid[5000:5010].any() and not res.valid[6000]
    assert np.isfinite(res.disp_m).all()
    assert res.settings["n_imu_invalid"] == 11
    m = _inside(s, fused)
    assert _rms((res.disp_m - s["p_true"])[m]) < 25e-6


def test_vision_outside_imu_span_is_not_used(scene):
    s = scene
    keep = s["t_imu"] >= 2.0
    res = fuse_imu_vision(s["t_imu"][keep], s["acc"][keep], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"],
                          accel_noise_m_s2=0.02, bias_random_walk_m_s3=2e-3)
    outside = s["valid"] & (s["t_vis"] < 2.0)
    assert res.settings["n_vision_outside_imu_span"] == outside.sum()
    assert not res.vis_used[s["t_vis"] < 2.0].any()


def test_vision_only_baseline():
    t = np.arange(0, 2, 1 / 60)
    z = np.sin(2 * np.pi * 1.0 * t)
    valid = np.ones(t.size, bool)
    valid[30] = False
    q = np.linspace(-0.1, 2.1, 500)
    out = vision_only(q, t, z, valid=valid)
    inside = (q >= t[0]) & (q <= t[-1])
    assert np.isnan(out[~inside]).all()
    # cubic spline of a 1 Hz sine at 60 Hz: error ~1e-5 relative, a little more near the ends
    assert np.abs(out[inside] - np.sin(2 * np.pi * q[inside])).max() < 1e-3
    with pytest.raises(OptivibError, match="method"):
        vision_only(q, t, z, method="quintic")


def _base(scene):
    s = scene
    return dict(t_imu_s=s["t_imu"][:2000], acc_m_s2=s["acc"][:2000], t_vis_s=s["t_vis"][:240],
                disp_m=s["z"][:240], sigma_m=s["sigma"][:240], vis_valid=s["valid"][:240],
                accel_noise_m_s2=0.02, bias_random_walk_m_s3=1e-3)


@pytest.mark.parametrize("change, match", [
    (dict(acc_m_s2=np.zeros(1999)), r"acc_m_s2: expected 2000 samples \(as t_imu_s\), got 1999"),
    (dict(disp_m=np.zeros(239)), r"disp_m: expected 240 samples \(as t_vis_s\)"),
    (dict(sigma_m=np.ones(3)), r"sigma_m: expected 240 samples"),
    (dict(vis_valid=np.ones(5, bool)), r"vis_valid: expected 240 flags"),
    (dict(t_imu_s=np.array([]), acc_m_s2=np.array([])), r"t_imu_s: expected at least one sample"),
    (dict(t_vis_s=np.array([]), disp_m=np.array([]), sigma_m=np.array([]), vis_valid=None),
     r"t_vis_s: expected at least one sample"),
    (dict(t_imu_s=np.zeros((2000, 2))), r"t_imu_s: expected a 1-D array"),
    (dict(t_vis_s=np.r_[0.1, 0.05, np.arange(2, 240) / 60.0]), r"t_vis_s: expected strictly increasing"),
    (dict(sigma_m=np.r_[0.0, np.full(239, 5e-5)]), r"sigma_m\[0\] = 0: expected a standard deviation > 0"),
    (dict(vis_valid=np.zeros(240, bool)), r"expected at least 3 valid vision samples inside the IMU time span"),
    (dict(t_vis_s=np.arange(240) / 60.0 + 100.0), r"check the time offset"),
    (dict(acc_m_s2=np.full(2000, np.nan)), r"acc_m_s2: expected at least 16 valid samples, got 0"),
    (dict(accel_noise_m_s2=-1.0), r"accel_noise_m_s2 -1.0: expected a number >= 0 in m/s\^2"),
    (dict(bias_random_walk_m_s3="x"), r"bias_random_walk_m_s3 'x': expected a number >= 0"),
    (dict(initial_bias_m_s2="median"), r"initial_bias_m_s2 'median': expected a number in m/s\^2 or 'mean'"),
    (dict(output="grid"), r"output 'grid': expected 'imu', 'vision' or 'all'"),
])
def test_bad_input(scene, change, match):
    kw = _base(scene)
    kw.update(change)
    with pytest.raises(OptivibError, match=match) as exc:
        fuse_imu_vision(**kw)
    assert "\n" not in str(exc.value)
