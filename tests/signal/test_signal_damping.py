"""estimate_damping: natural frequency and damping ratio of a free decay.

Oracles: analytic damped sinusoids ``A exp(-zeta 2 pi f t) cos(2 pi f sqrt(1 - zeta**2) t + phi)``
in white noise, and the exact response of a single-degree-of-freedom oscillator to a forcing
that stops (scipy.signal.lsim), whose free decay has the oscillator's f_n and zeta by construction.
Tolerances are stated next to each assert; random draws use fixed seeds.
"""

import dataclasses
import logging
import math

import numpy as np
import pytest
from scipy.signal import lsim

from optivib import OptivibError
from optivib.signal import Damping, estimate_damping

FS_HZ = 60.0
F_HZ = 1.8
#: record length per damping ratio: the decay falls to about the noise in it (5 % noise) or is
#: truncated (zeta 0.005: the amplitude falls only to 4 % in 60 s)
DURATION_S = {0.005: 60.0, 0.02: 30.0, 0.05: 15.0}
T0_S = 2.0  # quiet lead-in before the impulse, as in a measurement


def _decay(t_s, f_hz, zeta, amplitude=1.0, t0_s=T0_S, phase=0.3):
    wn = 2 * np.pi * f_hz
    tau = t_s - t0_s
    x = amplitude * np.exp(-zeta * wn * tau) * np.cos(wn * np.sqrt(1 - zeta**2) * tau + phase)
    return np.where(tau >= 0, x, 0.0)


def _record(zeta, sigma, seed, duration_s=None, f_hz=F_HZ):
    t_s = np.arange(int(round((duration_s or DURATION_S[zeta]) * FS_HZ))) / FS_HZ
    rng = np.random.default_rng(seed)
    return t_s, _decay(t_s, f_hz, zeta) + rng.normal(0.0, sigma, t_s.size)


def _sdof(t_s, f_hz, zeta, force):
    """Displacement of x'' + 2 zeta wn x' + wn**2 x = wn**2 force(t), from rest."""
    wn = 2 * np.pi * f_hz
    _, x, _ = lsim(([wn**2], [1.0, 2 * zeta * wn, wn**2]), force, t_s)
    return x


@pytest.mark.parametrize("zeta", [0.005, 0.02, 0.05])
@pytest.mark.parametrize("sigma", [0.01, 0.05])
def test_single_mode_within_three_sigma(zeta, sigma):
    t_s, x = _record(zeta, sigma, seed=int(1000 * zeta + 100 * sigma))
    d = estimate_damping(t_s, x, f_hz=1.79, unit="mm")  # a rough starting frequency is refined
    assert isinstance(d, Damping) and d.unit == "mm"
    assert d.fit_signal == "raw"  # one mode in white noise: the maximum-likelihood fit to the raw record
    # one draw each: a 3-sigma bound fails with probability 0.27 % (the sigmas are checked for
    # honesty by Monte Carlo below); and they are informative: at most 10 % of zeta, 0.2 % of f
    assert abs(d.zeta - zeta) <= 3 * d.sigma_zeta
    assert d.sigma_zeta <= 0.1 * zeta
    assert abs(d.f_hz - F_HZ) <= 3 * d.sigma_f_hz and d.sigma_f_hz <= 2e-3 * F_HZ
    # the amplitude at the window start (unit 1 at the impulse); its sigma from the covariance
    a_true = math.exp(-zeta * 2 * np.pi * F_HZ * (d.t_start_s - T0_S))
    assert abs(d.amplitude - a_true) <= 3 * d.sigma_amplitude
    # the window starts after the impulse: the band-passed envelope peaks up to 1.2/B after it
    # (measured), then the raw-fit margin 1.5/B or, if later, the envelope's 10 % drop
    # (ln(1/0.9) / (zeta 2 pi f) = 1.9 s at zeta 0.005), which noise on the envelope moves by a
    # few tenths of a second (0.2 s worst in 360 draws); and the decay spans many cycles
    drop_s = math.log(1 / 0.9) / (zeta * 2 * np.pi * F_HZ)
    assert T0_S < d.t_start_s <= T0_S + 1.3 / d.bandwidth_hz + max(1.5 / d.bandwidth_hz, drop_s) + 0.5
    assert d.n_cycles >= 6
    assert d.consistent, d.notes
    # the cross-checks agree within their own uncertainties (3 sigma) with the truth, and the
    # half-power one after removing the truncation bias it reports
    assert abs(d.zeta_log_decrement - zeta) <= 3 * math.hypot(d.sigma_zeta_log_decrement, d.sigma_zeta)
    assert abs(d.zeta_half_power - d.bias_zeta_half_power - zeta) <= 3 * math.hypot(
        d.sigma_zeta_half_power, d.sigma_zeta)
    # the residual is the noise: its rms scatters by 1/sqrt(2 n) relative for n samples; 4 of those
    n = (d.t_stop_s - d.t_start_s) * FS_HZ
    assert d.rms_residual == pytest.approx(sigma, rel=4 / np.sqrt(2 * n))


@pytest.mark.parametrize(("zeta", "fit_signal"),
                         [(0.005, "auto"), (0.02, "auto"), (0.05, "auto"), (0.02, "bandpassed")])
def test_sigmas_are_honest_monte_carlo(zeta, fit_signal):
    # 40 records, alternately 1 % and 5 % noise: the normalised errors (estimate - truth) / sigma
    # should have unit spread.  With 40 draws the sample std scatters by 1/sqrt(80) = 11 %, so the
    # required band [0.7, 1.4] is -2.7 to +3.6 of its own sigmas; the mean of unit-variance errors
    # scatters by 1/sqrt(40) = 0.16, so |mean| <= 0.5 allows 3 of its sigmas.  Measured for zeta
    # over 3 x 4 such runs with other seeds: 0.89-1.30.
    z_zeta, z_f, z_ld = [], [], []
    for k in range(40):
        t_s, x = _record(zeta, 0.01 if k % 2 else 0.05, seed=7919 * k + int(1e4 * zeta))
        d = estimate_damping(t_s, x, f_hz=F_HZ, fit_signal=fit_signal)
        z_zeta.append((d.zeta - zeta) / d.sigma_zeta)
        z_f.append((d.f_hz - F_HZ) / d.sigma_f_hz)
        z_ld.append((d.zeta_log_decrement - zeta) / d.sigma_zeta_log_decrement)
    # the log decrement too (its sigma from the covariance of neighbouring peaks; measured 0.8-1.1
    # over 3 x 4 such runs)
    for z in (z_zeta, z_f, z_ld):
        assert 0.7 <= np.std(z) <= 1.4
        assert abs(np.mean(z)) <= 0.5


def test_two_well_separated_modes_each_recovered():
    t_s = np.arange(int(40 * FS_HZ)) / FS_HZ
    rng = np.random.default_rng(11)
    modes = [(1.8, 0.01, 1.0), (5.3, 0.03, 0.6)]
    x = sum(_decay(t_s, f, z, a, phase=ph) for (f, z, a), ph in zip(modes, (0.3, 1.1)))
    x = x + rng.normal(0.0, 0.02, t_s.size)
    for f, z, a in modes:
        d = estimate_damping(t_s, x, f_hz=f)
        # the other mode is present: the band-passed signal is fitted (its sigma scaled for the
        # coloured noise) and the band excludes the other mode
        assert d.fit_signal == "bandpassed"
        assert d.f_low_hz < f < d.f_high_hz and not d.f_low_hz < 7.1 - f < d.f_high_hz
        # one draw per mode: 3 sigma (0.27 % each); the sigmas are informative: < 15 % of zeta (the
        # 5.3 Hz mode decays within 4 s and its band, narrowed against the 20 x stronger spectral peak
        # at 1.8 Hz, settles in 1.5 s: sigma 8-13 % of zeta over 30 draws)
        assert abs(d.zeta - z) <= 3 * d.sigma_zeta and d.sigma_zeta < 0.15 * z
        assert abs(d.f_hz - f) <= 3 * d.sigma_f_hz
        assert abs(d.zeta_log_decrement - z) <= 3 * math.hypot(d.sigma_zeta_log_decrement, d.sigma_zeta)
        assert d.consistent, d.notes


def test_second_mode_close_by_needs_the_band_pass():
    # what the band-pass is there for: a raw fit of one damped sinusoid to a record holding a
    # second, stronger mode 0.5 Hz away leaves that mode in its residual, which then is not noise
    t_s = np.arange(int(40 * FS_HZ)) / FS_HZ
    x = _decay(t_s, 1.8, 0.01, 0.5) + _decay(t_s, 2.3, 0.01, 1.0, phase=1.0)
    x = x + np.random.default_rng(3).normal(0.0, 0.005, t_s.size)
    d_bp = estimate_damping(t_s, x, f_hz=1.8)
    d_raw = estimate_damping(t_s, x, f_hz=1.8, fit_signal="raw")
    assert d_bp.fit_signal == "bandpassed"
    assert abs(d_bp.zeta - 0.01) <= 3 * d_bp.sigma_zeta and abs(d_bp.f_hz - 1.8) <= 3 * d_bp.sigma_f_hz
    # the raw residual holds the 2.3 Hz mode (over 10 x the noise) and the raw sigma is inflated
    # accordingly: the band-passed estimate is more precise (measured 3.8 x, despite its shorter
    # window: the narrow band between the modes settles slowly)
    assert d_raw.rms_residual > 10 * 0.005
    assert d_bp.sigma_zeta < d_raw.sigma_zeta / 3


@pytest.mark.parametrize(("zeta", "t_off_s"), [(0.02, 30.0), (0.01, 12.0)])
def test_forced_response_then_free_decay_auto_window(zeta, t_off_s):
    # forcing at resonance from 1 s to t_off_s: for zeta 0.02 (time constant 4.4 s) the response
    # reaches a steady-state plateau, for 0.01 (8.8 s) it is still building up; then a free decay
    t_s = np.arange(int(60 * FS_HZ)) / FS_HZ
    wd = 2 * np.pi * F_HZ * np.sqrt(1 - zeta**2)
    force = np.where((t_s >= 1.0) & (t_s < t_off_s), np.cos(wd * t_s), 0.0)
    x = _sdof(t_s, F_HZ, zeta, force)
    x = x / np.max(np.abs(x)) + np.random.default_rng(5).normal(0.0, 0.01, t_s.size)
    d = estimate_damping(t_s, x, f_hz=F_HZ)
    # the window starts after the release (not on the plateau, whose envelope maximum may lie
    # anywhere on it) and within 1.5/B (raw-fit margin) plus the 10 % drop of the envelope
    # (0.1/(zeta 2 pi f) = 0.9 s for zeta 0.01) of it
    assert t_off_s < d.t_start_s <= t_off_s + 1.5 / d.bandwidth_hz + 1.0
    assert abs(d.zeta - zeta) <= 3 * d.sigma_zeta and d.sigma_zeta < 0.02 * zeta
    assert abs(d.f_hz - F_HZ) <= 3 * d.sigma_f_hz
    assert d.consistent, d.notes


@pytest.mark.parametrize("zeta", [0.005, 0.02, 0.05])
def test_three_methods_agree_on_clean_data(zeta):
    # noise 1e-5 of the amplitude and a record long enough for the decay to reach it (sigma T >= 9):
    # the half-power truncation bias is below 0.2 % from sigma T = 6 on (measured)
    duration_s = T0_S + 12.0 / (zeta * 2 * np.pi * F_HZ)
    t_s, x = _record(zeta, 1e-5, seed=1, duration_s=duration_s)
    d = estimate_damping(t_s, x, f_hz=F_HZ)
    assert d.consistent, d.notes
    # the raw fit is exact but for the noise: 1e-4 relative
    assert d.zeta == pytest.approx(zeta, rel=1e-4)
    assert d.f_hz == pytest.approx(F_HZ, rel=1e-6)
    # the band-passed estimates keep a bias of up to 0.2 % of zeta from filter transients (measured)
    assert d.zeta_log_decrement == pytest.approx(zeta, rel=3e-3)
    # half-power: rel 1e-2 covers the remaining truncation bias (< 0.2 %) and the 200-point grid
    assert d.zeta_half_power == pytest.approx(zeta, rel=1e-2)
    assert abs(d.bias_zeta_half_power) <= 2e-3 * zeta + 1e-6


def test_half_power_bias_when_the_record_truncates_the_decay():
    # the record ends when the decay has fallen by sigma T = 2 nepers (to 14 %): the half-power
    # bandwidth reads about 57 % high (measured, documented); the reported bias explains it
    zeta = 0.02
    sigma_decay = zeta * 2 * np.pi * F_HZ
    t_s, x = _record(zeta, 1e-4, seed=2, duration_s=T0_S + 2.0 / sigma_decay + 0.5)
    d = estimate_damping(t_s, x, f_hz=F_HZ)
    trunc = sigma_decay * (d.t_stop_s - d.t_start_s)
    assert 1.5 < trunc < 2.0  # the window lost some of the record to the start margin and filter settling
    assert d.zeta_half_power > 1.4 * zeta  # biased high by 57 % at 2 nepers, 90 % at 1.5
    assert d.zeta == pytest.approx(zeta, rel=1e-3)  # the fit is not biased by truncation
    # data and noise-free model give the same half-power width: within 1 % of zeta
    assert d.zeta_half_power - d.bias_zeta_half_power == pytest.approx(zeta, rel=1e-2)
    assert any("half-power biased" in n for n in d.notes)


def test_short_window_warns_and_is_not_consistent(caplog):
    t_s, x = _record(0.02, 0.01, seed=4)
    with caplog.at_level(logging.WARNING, logger="optivib"):
        d = estimate_damping(t_s, x, f_hz=F_HZ, t_start_s=5.0, t_stop_s=6.4)
    # 1.4 s at 1.8 Hz: 2.5 cycles, fewer than 3
    assert d.n_cycles == pytest.approx(1.4 * F_HZ * np.sqrt(1 - 0.02**2), abs=0.05)
    assert not d.consistent
    assert any("cycles in the window" in r.getMessage() for r in caplog.records)
    # the given start is used as is by the raw fit
    assert d.t_start_s == pytest.approx(5.0, abs=1 / FS_HZ)


def test_window_on_a_forced_plateau_makes_the_methods_disagree(caplog):
    # a given start 8 s before the release puts part of the steady forced response in the window:
    # no single decay fits, and the three methods say so (fit 0.008, log decrement 0.001,
    # half-power 0.016 for a true 0.02: measured)
    zeta, t_off_s = 0.02, 30.0
    t_s = np.arange(int(60 * FS_HZ)) / FS_HZ
    force = np.where((t_s >= 1.0) & (t_s < t_off_s), np.cos(2 * np.pi * F_HZ * np.sqrt(1 - zeta**2) * t_s), 0.0)
    x = _sdof(t_s, F_HZ, zeta, force)
    x = x / np.max(np.abs(x)) + np.random.default_rng(0).normal(0.0, 0.01, t_s.size)
    with caplog.at_level(logging.WARNING, logger="optivib"):
        d = estimate_damping(t_s, x, f_hz=F_HZ, t_start_s=22.0)
    assert not d.consistent
    assert abs(d.zeta - zeta) > 10 * d.sigma_zeta
    assert any("cross-checks fail" in r.getMessage() for r in caplog.records)


def test_model_reproduces_the_decay():
    zeta = 0.02
    t_s, x = _record(zeta, 0.01, seed=9)
    d = estimate_damping(t_s, x, f_hz=F_HZ)
    win = (t_s >= d.t_start_s) & (t_s <= d.t_stop_s)
    clean = _decay(t_s[win], F_HZ, zeta)
    # the fitted curve deviates from the truth by the parameter errors only: for 5 parameters from
    # n samples of noise 0.01 its rms error is about 0.01 sqrt(5/n) (the expected value); 3 x that
    n = int(np.count_nonzero(win))
    assert np.sqrt(np.mean((d.model(t_s[win]) - clean) ** 2)) <= 3 * 0.01 * np.sqrt(5 / n)
    np.testing.assert_allclose(d.envelope(d.t_start_s), d.amplitude, rtol=1e-12)
    assert d.f_d_hz == pytest.approx(d.f_hz * np.sqrt(1 - d.zeta**2), rel=1e-12)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.zeta = 0.0
    with pytest.raises(ValueError):
        d.peak_t_s[0] = 0.0


def test_pixel_series_gives_the_same_damping_as_millimetres():
    # the estimate is scale-free: raw pixel coordinates (10 px/mm plus an offset) need no calibration
    t_s, x = _record(0.02, 0.01, seed=12)
    d_mm = estimate_damping(t_s, x, f_hz=F_HZ, unit="mm")
    d_px = estimate_damping(t_s, 240.0 + 10.0 * x, f_hz=F_HZ, unit="px")
    assert d_px.zeta == pytest.approx(d_mm.zeta, rel=1e-6)
    assert d_px.sigma_zeta == pytest.approx(d_mm.sigma_zeta, rel=1e-4)
    assert d_px.amplitude == pytest.approx(10.0 * d_mm.amplitude, rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"f_hz": 0.0}, r"f_hz 0.0: expected a frequency between 0 and 30 Hz"),
        ({"f_hz": 30.0}, r"f_hz 30.0: expected a frequency between 0 and 30 Hz"),
        ({"f_hz": 45.0}, r"fs/2"),
        ({"f_hz": F_HZ, "t_start_s": 8.0, "t_stop_s": 6.0}, r"t_start_s \(8\) must be before t_stop_s \(6\)"),
        ({"f_hz": F_HZ, "t_start_s": 99.0}, r"t_start_s 99.0: expected a time inside the record"),
        ({"f_hz": F_HZ, "t_start_s": 5.0, "t_stop_s": 5.5}, r"decay too short"),
        ({"f_hz": F_HZ, "t_start_s": 29.5}, r"too close to the end of the record"),
        ({"f_hz": F_HZ, "bandwidth_hz": 4.0}, r"bandwidth_hz 4: the band .* must lie inside \(0, 30\) Hz"),
        ({"f_hz": F_HZ, "bandwidth_hz": -1.0}, r"bandwidth_hz -1.0: expected a positive band-pass width"),
        ({"f_hz": F_HZ, "fit_signal": "both"}, r"fit_signal 'both': expected"),
    ],
)
def test_bad_arguments(kwargs, match):
    t_s, x = _record(0.02, 0.01, seed=0)
    with pytest.raises(OptivibError, match=match) as info:
        estimate_damping(t_s, x, **kwargs)
    assert "\n" not in str(info.value)


def test_no_decay_found():
    t_s = np.arange(int(30 * FS_HZ)) / FS_HZ
    rng = np.random.default_rng(0)
    # a steady tone: its envelope has no decay
    steady = np.cos(2 * np.pi * F_HZ * t_s) + rng.normal(0.0, 0.01, t_s.size)
    with pytest.raises(OptivibError, match="no decay found at 1.8 Hz"):
        estimate_damping(t_s, steady, f_hz=F_HZ)
    with pytest.raises(OptivibError, match="no decay found at 1.8 Hz: the amplitude does not decrease"):
        estimate_damping(t_s, steady, f_hz=F_HZ, t_start_s=5.0)
    # noise only: nothing stands above it
    with pytest.raises(OptivibError, match="no decay found at 1.8 Hz"):
        estimate_damping(t_s, rng.normal(0.0, 0.01, t_s.size), f_hz=F_HZ)


def test_bad_series():
    t_s, x = _record(0.02, 0.01, seed=0)
    with pytest.raises(OptivibError, match="same length"):
        estimate_damping(t_s, x[:-1], f_hz=F_HZ)
    with pytest.raises(OptivibError, match="non-finite"):
        estimate_damping(t_s, np.where(t_s > 3, x, np.nan), f_hz=F_HZ)
    jitter = t_s + np.random.default_rng(0).uniform(0, 0.3 / FS_HZ, t_s.size)
    with pytest.raises(OptivibError, match="uniformly spaced"):
        estimate_damping(jitter, x, f_hz=F_HZ)
    with pytest.raises(OptivibError, match="at least 32 samples"):
        estimate_damping(t_s[:20], x[:20], f_hz=F_HZ)
