"""IMU vibration: static initialisation, band-pass + frequency-domain double integration, rotation to world.

Ground truth is analytic: displacement d(t) with its exact second derivative as the acceleration,
sampled at 500 Hz like the paper's IMU (Yang et al., Section 5).
"""

import logging
import math

import numpy as np
import pytest
from scipy.signal import butter, sosfreqz
from scipy.spatial.transform import Rotation

from optivib import OptivibError
from optivib.sensors import (ImuVibration, StaticInit, integrate_displacement, integrate_time_domain,
                             mount_rotation, orientation_from_quaternions, rotate_to_world, static_interval)

FS_HZ = 500.0
G = 9.80665
BAND = (0.5, 40.0)


def _tones(t, tones):
    """Displacement, velocity, acceleration of a sum of (f_hz, amplitude_m, phase_rad) sinusoids."""
    d = np.zeros_like(t)
    v = np.zeros_like(t)
    a = np.zeros_like(t)
    for f, amp, ph in tones:
        w = 2 * np.pi * f
        d += amp * np.sin(w * t + ph)
        v += amp * w * np.cos(w * t + ph)
        a -= amp * w ** 2 * np.sin(w * t + ph)
    return d, v, a


def _onset(t, t0, t1):
    """Quintic smooth step 0 -> 1 over [t0, t1] and its first two derivatives."""
    u = np.clip((t - t0) / (t1 - t0), 0, 1)
    s = 6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3
    ds = (30 * u ** 4 - 60 * u ** 3 + 30 * u ** 2) / (t1 - t0)
    dds = (120 * u ** 3 - 180 * u ** 2 + 60 * u) / (t1 - t0) ** 2
    inside = (u > 0) & (u < 1)
    return s, np.where(inside, ds, 0.0), np.where(inside, dds, 0.0)


def _tones_after(t, tones, t0, t1):
    """Tones that fade in smoothly over [t0, t1] (at rest before): d = e s, a = e'' s + 2 e' s' + e s''."""
    s, v, a = _tones(t, tones)
    e, de, dde = _onset(t, t0, t1)
    return e * s, de * s + e * v, dde * s + 2 * de * v + e * a


def _fit(t, y, f_hz):
    """Least-squares amplitude and phase of a sinusoid of known frequency (plus offset) in y(t)."""
    w = 2 * np.pi * f_hz
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (s, c, _), *_ = np.linalg.lstsq(A, y, rcond=None)
    return math.hypot(s, c), math.atan2(c, s)


def _wrap_deg(x):
    return (math.degrees(x) + 180.0) % 360.0 - 180.0


def _noise_rms_m(sigma_m_s2, fs_hz, band, order=4):
    """RMS displacement of white acceleration noise after the band-pass (|H|^2, filtfilt) and 1/(2 pi f)^2."""
    sos = butter(order, band, btype="bandpass", fs=fs_hz, output="sos")
    f = np.linspace(band[0], band[1], 200_001)
    _, h = sosfreqz(sos, worN=f, fs=fs_hz)
    psd = 2 * sigma_m_s2 ** 2 / fs_hz                      # one-sided PSD of white noise, (m/s^2)^2/Hz
    return math.sqrt(np.trapezoid(psd * np.abs(h) ** 4 / (2 * np.pi * f) ** 4, f))


# --------------------------------------------------------------------------- acceptance: in-band tones


@pytest.mark.parametrize("f_hz", [1.5, 3.0, 7.3, 12.0, 20.0])
def test_in_band_sinusoid_amplitude_within_1_percent_and_phase_within_2_degrees(f_hz):
    t = np.arange(int(30 * FS_HZ)) / FS_HZ                 # 30 s at 500 Hz
    amp, ph = 1.5e-3, 0.8
    d, v, a = _tones(t, [(f_hz, amp, ph)])
    vib = integrate_displacement(t, G + 0.03 + a, BAND)    # gravity + a bias ride on the vibration
    assert isinstance(vib, ImuVibration) and vib.method == "frequency" and vib.fs_hz == pytest.approx(FS_HZ)
    ok = vib.valid
    # the tapered ends (1 / 0.5 Hz = 2 s each) are flagged and nothing else
    assert vib.taper_s == 2.0 and np.count_nonzero(~ok) == 2 * 1000 and set(vib.reason[~ok]) == {"edge"}
    a_fit, p_fit = _fit(t[ok], vib.disp_m[ok], f_hz)
    # acceptance: 1 % / 2 deg.  Expected: the Butterworth loss 1 - |H|^2 is at most 0.25 % for 1.5-20 Hz
    # (0.007 % at 1.5 Hz, 0.25 % at 20 Hz), the taper leaks < 0.3 % of the amplitude outside the tapered
    # ends and the filter is zero-phase - so 1 % and 2 deg hold with a margin of 4x or more.
    assert abs(a_fit / amp - 1) <= 0.01
    assert abs(_wrap_deg(p_fit - ph)) <= 2.0
    # and the filter loss is what passband_gain() says, to 0.3 % (the leakage left)
    assert a_fit / amp == pytest.approx(vib.passband_gain(f_hz), abs=3e-3)
    # sample by sample: the taper's leakage decays away from the ends (measured: 1.7 % of the amplitude
    # at 1.5 Hz = 3 x the low edge just outside the taper, 0.3 % from 3 Hz on); one more 1 / low
    # inside, what is left is the filter loss plus < 0.4 %
    err = np.abs(vib.disp_m - d)
    assert np.max(err[ok]) <= 0.02 * amp
    inner = (t >= 2 * vib.taper_s) & (t <= t[-1] - 2 * vib.taper_s)
    assert np.max(err[inner]) <= (1 - vib.passband_gain(f_hz) + 0.004) * amp
    # velocity (Eq. 7): amplitude 2 pi f A, 90 deg ahead, same tolerance reasoning
    v_fit, vp_fit = _fit(t[ok], vib.vel_m_s[ok], f_hz)
    assert abs(v_fit / (2 * np.pi * f_hz * amp) - 1) <= 0.01
    assert abs(_wrap_deg(vp_fit - (ph + np.pi / 2))) <= 2.0


def test_several_tones_at_once_with_noise():
    rng = np.random.default_rng(11)
    t = np.arange(int(60 * FS_HZ)) / FS_HZ
    tones = [(2.1, 2.0e-3, 0.1), (5.7, 0.6e-3, 2.0), (13.3, 0.15e-3, -1.0)]
    d, _, a = _tones(t, tones)
    sigma = 0.01                                           # 10 mm/s^2 white noise (a good MEMS IMU)
    vib = integrate_displacement(t, G + a + sigma * rng.standard_normal(t.size), BAND)
    ok = vib.valid
    noise_m = _noise_rms_m(sigma, FS_HZ, BAND)             # 22 um RMS displacement noise
    for f, amp, ph in tones:
        a_fit, p_fit = _fit(t[ok], vib.disp_m[ok], f)
        # noise in a least-squares amplitude: ~ noise_m * sqrt(2 / N_eff); the displacement noise is
        # concentrated near 0.5-1 Hz, far from the tones, so its leakage into the fit is far below
        # noise_m.  Bound: the 1 % acceptance plus 2 noise_m (a deliberately loose noise allowance).
        assert abs(a_fit - amp) <= 0.01 * amp + 2 * noise_m, f
        assert abs(_wrap_deg(p_fit - ph)) <= 2.0 + math.degrees(2 * noise_m / amp), f
    # total error: noise dominated; its RMS matches the prediction to 15 % (60 s of a ~1 Hz-wide noise
    # process: ~100 independent cycles -> ~7 % scatter of an RMS estimate, times 2)
    err = (vib.disp_m - d)[ok]
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(noise_m, rel=0.15)


def test_multi_axis_input_integrates_each_axis_like_a_single_one():
    t = np.arange(int(12 * FS_HZ)) / FS_HZ
    cols = [_tones(t, [(f, 1e-3, 0.3)])[2] + g for f, g in ((3.0, 0.0), (6.0, 0.1), (9.0, G))]
    acc = np.column_stack(cols)
    vib3 = integrate_displacement(t, acc, BAND)
    assert vib3.disp_m.shape == (t.size, 3) and vib3.static_mean_m_s2.shape == (3,)
    for k in range(3):
        vib1 = integrate_displacement(t, acc[:, k], BAND)
        # the same arithmetic per column (the 2-D FFT may vectorise differently): equal to 1e-10 of the 1 mm
        np.testing.assert_allclose(vib3.disp_m[:, k], vib1.disp_m, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------- drift: 10 minutes


def test_ten_minutes_with_bias_drift_and_noise_frequency_domain_does_not_drift_time_domain_does():
    rng = np.random.default_rng(2024)
    T = 600.0
    t = np.arange(int(T * FS_HZ)) / FS_HZ
    tones = [(1.7, 2.0e-3, 0.3), (4.3, 0.8e-3, 1.1), (11.9, 0.2e-3, 2.0)]
    d, _, a = _tones_after(t, tones, 20.0, 25.0)           # at rest for 20 s (static init), then vibrating
    sigma, bias, bias_drift = 0.02, 0.05, 0.03             # m/s^2; the bias drifts by 0.03 over 10 min
    meas = G + bias + bias_drift * t / T + a + sigma * rng.standard_normal(t.size)
    static = static_interval(t, meas)
    assert static.detected and static.t0_s == 0.0 and 18.0 <= static.t1_s <= 20.0
    fd = integrate_displacement(t, meas, BAND, static=static)
    td = integrate_time_domain(t, meas, BAND, static=static)
    ok = fd.valid
    e_fd = fd.disp_m - d
    e_td = td.disp_m - d
    noise_m = _noise_rms_m(sigma, FS_HZ, BAND)             # 44 um: the floor of any band-limited estimate
    # Bound (frequency domain): the error is the band-passed, doubly integrated noise, the same at the
    # start and at the end: RMS in the second and in the last minute within 25 % of noise_m (~60 cycles
    # of a ~1 Hz-wide process each: ~10 % scatter of an RMS, times 2.5), max |error| below 6 noise_m
    # (a Gaussian process with ~1000 independent values over 10 min stays within ~4 sigma).
    for t0, t1 in ((30.0, 90.0), (538.0, 598.0)):
        sel = ok & (t >= t0) & (t < t1)
        assert np.sqrt(np.mean(e_fd[sel] ** 2)) == pytest.approx(noise_m, rel=0.25), (t0, t1)
    max_fd = np.max(np.abs(e_fd[ok]))
    assert max_fd < 6 * noise_m                            # < 0.27 mm everywhere, vibration of 2.8 mm peak
    # Time domain, same band-pass and static removal: the integration constants are wrong.  The
    # velocity starts from 0, but the band-passed record does not integrate to 0 at the start (the
    # filter starts up on a noisy first sample: here a -4.3 mm/s offset), so the displacement error is a
    # ramp: 0.27 m after 1 min, 2.6 m after 10 min with this seed.  Bounds with a wide margin: > 100x
    # the frequency-domain error, and growing (a ramp gives 10x from the first to the last minute,
    # a bounded noise ~1x; asserted > 5x).
    last = t >= 540.0
    first = (t >= 2.0) & (t < 62.0)
    drift_td = np.max(np.abs(e_td[last]))
    assert drift_td > 100 * max_fd
    assert drift_td > 5 * np.max(np.abs(e_td[first]))
    assert np.max(np.abs(e_fd[ok & last])) < 1.5 * np.max(np.abs(e_fd[ok & first])) + noise_m


# --------------------------------------------------------------------------- static initialisation


def _three_axis_record(rng, *, rest=(0.0, 10.0), T=30.0, sigma=0.02, bias=(0.03, -0.02, 0.05)):
    """3-axis specific force at rest during ``rest`` and vibrating (x 3 Hz, z 5 Hz) elsewhere."""
    t = np.arange(int(T * FS_HZ)) / FS_HZ
    moving = (t < rest[0]) | (t > rest[1])
    acc = np.tile(np.array([bias[0], bias[1], G + bias[2]]), (t.size, 1))
    acc[:, 0] += np.where(moving, _tones(t, [(3.0, 2e-3, 0.0)])[2], 0.0)
    acc[:, 2] += np.where(moving, _tones(t, [(5.0, 1e-3, 0.0)])[2], 0.0)
    return t, acc + sigma * rng.standard_normal(acc.shape)


def test_static_init_recovers_gravity_plus_bias():
    rng = np.random.default_rng(5)
    bias = np.array([0.03, -0.02, 0.05])
    t, acc = _three_axis_record(rng, bias=tuple(bias))
    s = static_interval(t, acc, interval_s=(1.0, 9.0))
    assert isinstance(s, StaticInit) and not s.detected
    assert (s.t0_s, s.t1_s, s.n_samples) == (1.0, 9.0, 4001)
    truth = bias + [0.0, 0.0, G]
    # standard error of a 4001-sample mean of 0.02 m/s^2 noise: 3.2e-4; 5 sigma
    np.testing.assert_allclose(s.mean_m_s2, truth, atol=5 * 0.02 / math.sqrt(4001))
    np.testing.assert_allclose(s.sigma_mean_m_s2, 0.02 / math.sqrt(4001), rtol=0.1)
    np.testing.assert_allclose(s.std_m_s2, 0.02, rtol=0.05)  # 4001 samples: std known to ~1 %
    assert s.noise_m_s2 == pytest.approx(0.02, rel=0.1)       # quietest 1 s window: ~3 % scatter, low-biased
    assert s.std_ratio < 1.2


def test_stationary_interval_is_detected_automatically():
    rng = np.random.default_rng(6)
    t, acc = _three_axis_record(rng, rest=(12.0, 21.0), T=35.0)  # vibrating, still from 12 to 21 s, vibrating
    s = static_interval(t, acc)
    assert s.detected
    # 1 s windows: the detected stretch is the whole windows inside the still part (12-21 s), at most one
    # window short at either end (window boundaries fall on whole seconds here)
    assert 12.0 <= s.t0_s <= 13.0 and 20.0 <= s.t1_s <= 21.0
    np.testing.assert_allclose(s.mean_m_s2, [0.03, -0.02, G + 0.05], atol=5 * 0.02 / math.sqrt(s.n_samples))
    # single axis, the other calling convention: a float back
    s1 = static_interval(t, acc[:, 2])
    assert isinstance(s1.mean_m_s2, float) and s1.mean_m_s2 == pytest.approx(G + 0.05, abs=2e-3)


def test_longest_still_stretch_wins():
    rng = np.random.default_rng(7)
    t = np.arange(int(40 * FS_HZ)) / FS_HZ
    still = ((t >= 3) & (t < 7)) | ((t >= 20) & (t < 32))     # 4 s and 12 s at rest
    a = np.where(still, 0.0, _tones(t, [(4.0, 1e-3, 0.0)])[2])
    s = static_interval(t, G + a + 0.01 * rng.standard_normal(t.size))
    assert 20.0 <= s.t0_s <= 21.0 and 30.9 <= s.t1_s <= 32.0


def test_given_interval_that_moves_is_rejected():
    rng = np.random.default_rng(8)
    t, acc = _three_axis_record(rng)
    with pytest.raises(OptivibError) as exc:
        static_interval(t, acc, interval_s=(15.0, 20.0))
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("stationary interval 15 to 20 s is not stationary: its RMS deviation")
    assert "times the sensor noise" in msg and "(at most 1.5 expected)" in msg


def test_given_interval_with_a_trend_is_rejected():
    rng = np.random.default_rng(9)
    t = np.arange(int(20 * FS_HZ)) / FS_HZ
    # slow tilt from 10 s: +0.08 m/s^2 over 10 s (0.5 deg), so little that over 12-18 s the deviation
    # (sqrt(0.02^2 + 0.048^2 / 12) = 0.024 m/s^2, 1.3 x the noise) passes; the trend (0.048) does not
    tilt = np.where(t > 10, 0.08 * (t - 10) / 10, 0.0)
    az = G + tilt + 0.02 * rng.standard_normal(t.size)
    with pytest.raises(OptivibError, match=r"stationary interval 12 to 18 s is not stationary: the acceleration "
                                           r"trends by 0\.0\d+ m/s2 over it, \d\.\d times the sensor noise"):
        static_interval(t, az, interval_s=(12.0, 18.0))
    ok = static_interval(t, az, interval_s=(1.0, 9.0))
    assert ok.mean_m_s2 == pytest.approx(G, abs=5 * 0.02 / math.sqrt(ok.n_samples))
    # detection stops soon after the tilt starts: once the trend of the merged stretch exceeds the noise
    # (the tilt reaches 0.02 m/s^2 = 1 sigma after 2.5 s; the fitted line lags): by 14 s, not at 20
    s = static_interval(t, az)
    assert s.t0_s == 0.0 and 10.0 <= s.t1_s <= 14.0


def test_static_interval_input_errors():
    t = np.arange(4000) / FS_HZ
    az = np.full(t.size, G)
    with pytest.raises(OptivibError, match="lies outside the record"):
        static_interval(t, az, interval_s=(20.0, 30.0))
    with pytest.raises(OptivibError, match="holds 0 valid samples"):
        static_interval(t, az, interval_s=(1.0001, 1.0011))
    with pytest.raises(OptivibError, match="shorter than window_s = 10 s"):
        static_interval(t, az, window_s=10.0)
    with pytest.raises(OptivibError, match=r"acc: 3 samples but t_s has 4000"):
        static_interval(t, az[:3])


# --------------------------------------------------------------------------- input checks and flags


def test_band_and_option_errors_are_one_line():
    t = np.arange(5000) / FS_HZ
    a = np.sin(2 * np.pi * 5 * t)
    cases = [
        (dict(band_hz=(0.5, 260.0)), "band 0.5 to 260 Hz: the high edge must lie below the Nyquist frequency 250 Hz"),
        (dict(band_hz=(5.0, 5.0)), "band 5 to 5 Hz: expected 0 < low < high"),
        (dict(band_hz=(-1.0, 5.0)), "band -1 to 5 Hz: expected 0 < low < high"),
        (dict(band_hz=(1.0, 5.0), order=0), "order 0: expected an integer from 1 to 10"),
        (dict(band_hz=(1.0, 5.0), pad="wrap"), "pad 'wrap': expected 'zero' or 'reflect'"),
        (dict(band_hz=(1.0, 5.0), taper_s=5.0), "taper_s 5 s: the record (10 s) must be longer than twice the taper"),
        (dict(band_hz=(1.0, 5.0), static=[1.0, 2.0]), "static mean [1.0, 2.0]: expected a finite value per axis (1)"),
    ]
    for kwargs, expected in cases:
        band = kwargs.pop("band_hz")
        with pytest.raises(OptivibError) as exc:
            integrate_displacement(t, a, band, **kwargs)
        assert "\n" not in str(exc.value) and expected in str(exc.value), kwargs


def test_gap_and_irregular_sampling_errors_and_small_jitter_is_resampled(caplog):
    rng = np.random.default_rng(12)
    n = int(20 * FS_HZ)
    t = np.arange(n) / FS_HZ
    gap = t.copy()
    gap[5000:] += 0.5
    with pytest.raises(OptivibError, match=r"gap of 0\.502 s in the time stamps at t = 9\.998 s.*separately"):
        integrate_displacement(gap, np.zeros(n), BAND)
    wild = t + rng.uniform(-0.8e-3, 0.8e-3, n)                 # up to 80 % of the 2 ms interval
    with pytest.raises(OptivibError, match=r"irregular sampling \(time-stamp jitter \d+\.\d % .*at most 20 %"):
        integrate_displacement(wild, np.zeros(n), BAND)
    # 3 % jitter (real timestamps of a real clock): resampled onto a uniform grid, accuracy kept
    tj = t + rng.uniform(-0.03e-3, 0.03e-3, n)
    d, _, a = _tones(tj, [(6.0, 1e-3, 0.2)])
    with caplog.at_level(logging.WARNING, logger="optivib.sensors"):
        vib = integrate_displacement(tj, G + a, BAND)
    assert vib.resampled and "resampled onto a uniform" in caplog.text
    assert np.allclose(np.diff(vib.t_s), np.diff(vib.t_s)[0])
    truth = _tones(vib.t_s, [(6.0, 1e-3, 0.2)])[0]
    # cubic-spline resampling of a 6 Hz tone at 500 Hz loses < 1e-6 of it; the 1.2 % budget as above
    assert np.max(np.abs(vib.disp_m - truth)[vib.valid]) <= 0.012e-3


def test_invalid_samples_are_filled_flagged_and_do_not_spoil_the_rest():
    t = np.arange(int(20 * FS_HZ)) / FS_HZ
    d, _, a = _tones(t, [(4.0, 1e-3, 0.0)])
    acc = G + a
    acc[3000:3005] = np.nan                                    # 10 ms dropout
    valid = np.ones(t.size, bool)
    valid[6000] = False                                        # a sample flagged by the reader
    vib = integrate_displacement(t, acc, BAND, valid=valid)
    assert vib.n_interpolated == 6
    assert list(np.flatnonzero(vib.reason == "interpolated")) == [3000, 3001, 3002, 3003, 3004, 6000]
    assert not vib.valid[3000:3005].any() and not vib.valid[6000]
    # a 10 ms linear fill in a 4 Hz tone removes a sliver of curvature: < 0.1 % of the amplitude
    assert np.max(np.abs(vib.disp_m - d)[vib.valid]) <= 0.012e-3
    acc[:3000] = np.nan
    with pytest.raises(OptivibError, match=r"3005 of 10000 samples \(30\.1 %\) are invalid"):
        integrate_displacement(t, acc, BAND)


def test_reflect_padding_is_available_but_worse_than_zero():
    t = np.arange(int(20 * FS_HZ)) / FS_HZ
    d, _, a = _tones(t, [(8.9, 1e-3, 0.7)])
    zero = integrate_displacement(t, G + a, BAND)
    refl = integrate_displacement(t, G + a, BAND, pad="reflect")
    inner = (t > 4.0) & (t < 16.0)
    e_zero = np.max(np.abs(zero.disp_m - d)[inner])
    e_refl = np.max(np.abs(refl.disp_m - d)[inner])
    # the docstring's numbers: ~0.03 % vs ~30-60 % of the amplitude 4 s inside the record
    assert e_zero < 1e-3 * 1e-3 and e_refl > 100 * e_zero


# --------------------------------------------------------------------------- orientation


def test_mount_rotation_convention():
    # R = Rz(yaw) Ry(pitch) Rx(roll); columns are the sensor axes in the carrier frame
    R = mount_rotation((10.0, 20.0, 30.0))
    r, p, y = np.radians([10.0, 20.0, 30.0])
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-15)
    # pitch +90: the sensor x axis points down (-Z), z axis along +X
    Rp = mount_rotation((0, 90, 0))
    np.testing.assert_allclose(Rp @ [1, 0, 0], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(Rp @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    with pytest.raises(OptivibError, match="expected three finite angles"):
        mount_rotation((1.0, 2.0))


def test_rotate_to_world_constant_and_per_sample():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((5, 3))
    R = mount_rotation((5.0, -40.0, 100.0))
    np.testing.assert_allclose(rotate_to_world(a, R), (R @ a.T).T, atol=1e-14)
    Rs = Rotation.random(5, random_state=2).as_matrix()
    np.testing.assert_allclose(rotate_to_world(a, Rs), np.stack([Rs[i] @ a[i] for i in range(5)]), atol=1e-14)
    with pytest.raises(OptivibError, match=r"R_world_sensor: expected shape \(3, 3\) or \(5, 3, 3\)"):
        rotate_to_world(a, Rs[:4])
    with pytest.raises(OptivibError, match=r"acc_xyz_m_s2: expected shape \(n, 3\)"):
        rotate_to_world(a[:, :2], R)


def test_orientation_from_quaternions_slerp_and_errors():
    t = np.array([0.0, 1.0, 2.0])
    rots = Rotation.from_euler("z", [[0.0], [60.0], [180.0]], degrees=True)
    R = orientation_from_quaternions([0.25, 1.0, 1.5], t, rots.as_quat())
    yaw = np.degrees(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    # slerp: constant rate between samples: 15 deg at 0.25 s, 60 at 1 s, 120 at 1.5 s
    np.testing.assert_allclose(yaw, [15.0, 60.0, 120.0], atol=1e-9)
    q = rots.as_quat()
    q[1] *= -1                                                 # -q is the same rotation
    np.testing.assert_allclose(orientation_from_quaternions([1.0], t, q)[0], rots[1].as_matrix(), atol=1e-12)
    with pytest.raises(OptivibError, match=r"times -0\.1 to 1 s reach outside the orientation record \(0 to 2 s\)"):
        orientation_from_quaternions([-0.1, 1.0], t, rots.as_quat())
    bad = rots.as_quat()
    bad[2] *= 1.1
    with pytest.raises(OptivibError, match=r"quaternion 2 \(t = 2 s\) has norm 1\.1; expected a unit quaternion"):
        orientation_from_quaternions([0.5], t, bad)


def _rotating_imu(t, *, mount_rpy=(4.0, -90.0, 10.0), sigma=0.0, rng=None):
    """Specific force measured by an IMU on a slowly pitching and yawing boom, the world vibrating.

    World vibration: X 3 mm at 2.3 Hz, Y 1 mm at 3.1 Hz, Z 1 mm at 6.1 Hz + 0.4 mm at 13.7 Hz.  The TCP
    pitches by 30 +- 15 deg (0.05 Hz) and yaws by +-20 deg (0.03 Hz); the IMU is mounted on it at
    ``mount_rpy``.  Returns (R_world_tcp at t, mount R, measured (n, 3), world z truth).
    """
    dx, _, ax = _tones(t, [(2.3, 3e-3, 0.0)])
    _, _, ay = _tones(t, [(3.1, 1e-3, 1.0)])
    dz, _, az = _tones(t, [(6.1, 1e-3, 0.4), (13.7, 0.4e-3, 2.0)])
    pitch = 30.0 + 15.0 * np.sin(2 * np.pi * 0.05 * t)
    yaw = 20.0 * np.sin(2 * np.pi * 0.03 * t)
    R_wt = Rotation.from_euler("ZY", np.column_stack([yaw, pitch]), degrees=True)
    R_m = mount_rotation(mount_rpy)
    f_world = np.column_stack([ax, ay, G + az])                # accelerometers measure a - g_vector = a + g up
    R_ws = R_wt.as_matrix() @ R_m
    meas = np.einsum("nji,nj->ni", R_ws, f_world)              # sensor frame: R_ws^T f_world
    if sigma:
        meas = meas + sigma * rng.standard_normal(meas.shape)
    return R_wt, R_m, meas, dz


def test_rotation_to_world_recovers_the_vertical_vibration():
    t = np.arange(int(40 * FS_HZ)) / FS_HZ
    R_wt, R_m, meas, dz = _rotating_imu(t)
    # the kinematics gives the TCP orientation at 100 Hz; slerp to the 500 Hz IMU samples
    t_q = np.arange(int(40 * 100) + 1) / 100.0
    q = Rotation.from_euler("ZY", np.column_stack([20.0 * np.sin(2 * np.pi * 0.03 * t_q),
                                                   30.0 + 15.0 * np.sin(2 * np.pi * 0.05 * t_q)]),
                            degrees=True).as_quat()
    R = orientation_from_quaternions(t, t_q, q) @ R_m
    world = rotate_to_world(meas, R)
    # slerp between 10 ms samples of a 0.05 Hz motion: rotation error ~1e-7 rad -> ~1e-6 m/s^2 of gravity
    np.testing.assert_allclose(world[:, 2], G + _tones(t, [(6.1, 1e-3, 0.4), (13.7, 0.4e-3, 2.0)])[2], atol=1e-5)
    vib = integrate_displacement(t, world[:, 2], BAND)
    ok = vib.valid
    for f, amp, ph in ((6.1, 1e-3, 0.4), (13.7, 0.4e-3, 2.0)):
        a_fit, p_fit = _fit(t[ok], vib.disp_m[ok], f)
        # same 1 % / 2 deg acceptance as for a fixed sensor: the rotation adds < 1e-5 m/s^2 (above)
        assert abs(a_fit / amp - 1) <= 0.01 and abs(_wrap_deg(p_fit - ph)) <= 2.0, f
    assert np.max(np.abs(vib.disp_m - dz)[ok]) <= 0.012 * 1.4e-3
    # without the rotation the sensor axis that is "most vertical" mixes in the 3 mm horizontal X
    # vibration and follows the changing attitude: far outside the tolerance
    k = int(np.argmax(np.abs(np.mean(meas, axis=0))))
    up = np.sign(np.mean(meas[:, k]))                          # the axis may point down
    raw = integrate_displacement(t, up * meas[:, k], BAND)
    assert np.max(np.abs(raw.disp_m - dz)[raw.valid]) > 1e-3   # measured 3.0 mm; the vertical peak is 1.4 mm
