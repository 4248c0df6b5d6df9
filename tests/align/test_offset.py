"""Clock offset / drift between streams of the same motion, and vision-vs-reference comparison.

Ground truth: a motion ``s(T)`` of physical time ``T`` (three tones plus a smooth
40 mm rigid move, like a manipulator's TCP) seen by a 60 Hz camera whose clock
is ``T`` (stream a) and by a reference at 1000 Hz (encoders) or 500 Hz (IMU) on a
clock ``t_b`` with ``t_b + offset + drift * (t_b - t_ref) = T`` (stream b), each
with white noise.
"""

import logging
import math

import numpy as np
import pytest

from optivib import OptivibError
from optivib.align import Comparison, TimeOffset, apply_offset, compare_series, estimate_offset

OFFSET_S = 0.1234
TONES = [(1.7, 2.0, 0.3), (4.3, 0.8, 1.1), (11.2, 0.3, 2.0)]  # (Hz, mm, rad)
SIGMA_VIS_MM = 0.05  # vision noise
SIGMA_REF_MM = 0.01  # reference noise


def motion(T):
    """Displacement in mm at physical time T (s): tones plus a cosine-ramp rigid move, 3-8 s."""
    T = np.asarray(T, dtype=float)
    x = sum(a * np.sin(2 * np.pi * f * T + p) for f, a, p in TONES)
    return x + 40.0 * 0.5 * (1.0 - np.cos(np.pi * np.clip((T - 3.0) / 5.0, 0.0, 1.0)))


def streams(rng, offset_s=OFFSET_S, *, drift=0.0, duration_s=20.0, fs_ref_hz=1000.0, t_ref_s=None,
            sigma_vis=SIGMA_VIS_MM, sigma_ref=SIGMA_REF_MM, fs_vis_hz=60.0):
    """Vision (a: 60 Hz, random phase, 1 s shorter at each end) and reference (b) streams."""
    t_b = np.arange(0.0, duration_s, 1.0 / fs_ref_hz)
    t_ref_s = duration_s / 2 if t_ref_s is None else t_ref_s
    x_b = motion(t_b + offset_s + drift * (t_b - t_ref_s)) + rng.normal(0.0, sigma_ref, t_b.size)
    t_a = np.arange(1.0, duration_s - 1.0, 1.0 / fs_vis_hz) + rng.uniform(0.0, 1.0 / fs_vis_hz)
    x_a = motion(t_a) + rng.normal(0.0, sigma_vis, t_a.size)
    return t_a, x_a, t_b, x_b


# --------------------------------------------------------------------------------------------------------------
# constant offset


@pytest.mark.parametrize("fs_ref_hz", [1000.0, 500.0])
@pytest.mark.parametrize("offset_s", [OFFSET_S, -0.0567])
def test_constant_offset_recovered(fs_ref_hz, offset_s):
    rng = np.random.default_rng(int(fs_ref_hz) + 7)
    t_a, x_a, t_b, x_b = streams(rng, offset_s, fs_ref_hz=fs_ref_hz)
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
    assert isinstance(off, TimeOffset)
    # acceptance: within 1 ms.  The Cramer-Rao bound, sigma_vis / (rms(ds/dt) sqrt(n)) for 1080
    # samples of 0.05 mm noise, is 0.06 ms, so 1 ms is a ~17 sigma margin; also check 5 sigma.
    assert abs(off.offset_s - offset_s) < 1e-3
    assert abs(off.offset_s - offset_s) < 5 * off.sigma_offset_s
    assert 3e-5 < off.sigma_offset_s < 1.2e-4  # the bound above, +-factor 2
    assert off.drift == 0.0 and math.isnan(off.sigma_drift)
    assert off.correlation > 0.99
    assert off.n_overlap > 1000  # nearly all 1080 vision samples
    assert off.method == "xcorr+lsq"
    # convention: b's times mapped onto a's clock reproduce the motion seen by a
    t_aligned = apply_offset(t_b, off)
    np.testing.assert_allclose(t_aligned - t_b, offset_s, atol=5 * off.sigma_offset_s)


def test_swapped_streams_give_minus_the_offset():
    """a = reference (1000 Hz), b = vision (60 Hz): the fit runs on b's samples and the sign flips."""
    rng = np.random.default_rng(11)
    t_a, x_a, t_b, x_b = streams(rng)
    off = estimate_offset(t_b, x_b, t_a, x_a, max_offset_s=1.0)
    assert abs(off.offset_s + OFFSET_S) < 1e-3
    assert abs(off.offset_s + OFFSET_S) < 5 * off.sigma_offset_s


def test_irregular_rounded_timestamps_gain_and_constant():
    """Camera stamps rounded to 1 ms (dt alternates 16/17 ms), a 3 % scale error and a datum shift."""
    rng = np.random.default_rng(12)
    t_a, x_a, t_b, x_b = streams(rng)
    t_a = np.round(t_a, 3)
    x_a = 0.97 * motion(t_a) + 12.5 + rng.normal(0.0, SIGMA_VIS_MM, t_a.size)
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
    assert abs(off.offset_s - OFFSET_S) < 1e-3
    assert abs(off.offset_s - OFFSET_S) < 5 * off.sigma_offset_s


def test_band_pass_rejects_a_slow_reference_drift():
    """An integrated-IMU-like reference: a quadratic drift of 30 mm over the record.

    The band-pass (0.5-20 Hz) keeps the tones, which fix the offset; the fit still reaches 1 ms.
    """
    rng = np.random.default_rng(13)
    t_a, x_a, t_b, x_b = streams(rng, fs_ref_hz=500.0)
    x_b = x_b + 30.0 * (t_b / t_b[-1]) ** 2
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, band_hz=(0.5, 20.0))
    assert abs(off.offset_s - OFFSET_S) < 1e-3
    assert abs(off.offset_s - OFFSET_S) < 5 * off.sigma_offset_s


def test_sigma_is_honest_monte_carlo():
    """std(error / sigma) over 2 x 100 independent records is 1 within its sampling scatter.

    For 200 Gaussian z-scores the sample std scatters by 1/sqrt(400) = 5 %, so [0.8, 1.25] is a
    4-sigma band; the mean of z scatters by 1/sqrt(200) = 0.07, so |mean| < 0.3 (4 sigma) rules
    out a bias comparable to sigma.  (Measured with 2 x 400 records: std(z) = 1.01.)
    """
    z = []
    for fs_ref_hz in (1000.0, 500.0):
        rng = np.random.default_rng(2024 + int(fs_ref_hz))
        for _ in range(100):
            t_a, x_a, t_b, x_b = streams(rng, fs_ref_hz=fs_ref_hz)
            off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
            z.append((off.offset_s - OFFSET_S) / off.sigma_offset_s)
    z = np.asarray(z)
    assert 0.8 < np.std(z) < 1.25, np.std(z)
    assert abs(np.mean(z)) < 0.3, np.mean(z)
    assert np.mean(np.abs(z) < 2) > 0.9  # about 95 % for an honest Gaussian sigma


# --------------------------------------------------------------------------------------------------------------
# linear drift


def test_drift_recovered():
    """60 s at 1000 Hz with a 50 ppm drift (3 ms over the record)."""
    rng = np.random.default_rng(21)
    drift = 50e-6
    t_a, x_a, t_b, x_b = streams(rng, drift=drift, duration_s=60.0, t_ref_s=30.0)
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, drift=True)
    assert off.method.startswith("xcorr+lsq+segments(")
    # drift within its sigma (3 sigma: a 1-sigma bar fails a third of the time by design), and
    # measured well enough to matter: sigma < 5 ppm (measured ~2 ppm) makes 50 ppm a >10 sigma drift
    assert abs(off.drift - drift) < 3 * off.sigma_drift
    assert off.sigma_drift < 5e-6
    # offset at t_ref (b's clock): truth is 0.1234 + 50 ppm * (t_ref - 30 s)
    truth = OFFSET_S + drift * (off.t_ref_s - 30.0)
    assert abs(off.offset_s - truth) < 1e-3
    assert abs(off.offset_s - truth) < 3 * off.sigma_offset_s
    # the mapped clock agrees with the truth over the whole record (sigma of the line at the ends)
    ends = np.array([t_b[0], t_b[-1]])
    true_t = ends + OFFSET_S + drift * (ends - 30.0)
    sigma_line = np.hypot(off.sigma_offset_s, off.sigma_drift * (ends - off.t_ref_s))
    assert np.all(np.abs(apply_offset(ends, off) - true_t) < 3 * sigma_line)
    # a constant-offset fit of the same record is off by up to 1.5 ms at the ends: the drift matters
    const = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
    assert np.max(np.abs(apply_offset(ends, const) - true_t)) > 1e-3


def test_large_drift_followed():
    """1000 ppm: a camera stamped at 60 Hz that runs at 59.94 Hz, 60 ms over the record.

    The segments are fitted from the centre outwards, each starting on the line through the
    previous ones, so none starts more than ~5 ms (one segment's drift) from its optimum.
    """
    rng = np.random.default_rng(22)
    drift = 1e-3
    t_a, x_a, t_b, x_b = streams(rng, drift=drift, duration_s=60.0, t_ref_s=30.0)
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, drift=True)
    assert off.method == "xcorr+lsq+segments(12)"  # every segment used
    assert abs(off.drift - drift) < 3 * off.sigma_drift
    assert off.sigma_drift < 2e-5
    assert abs(off.offset_s - (OFFSET_S + drift * (off.t_ref_s - 30.0))) < 1e-3


def test_drift_sigma_monte_carlo():
    """40 records of 60 s at 500 Hz: the drift's and the offset's sigmas are not optimistic.

    The segment fit inflates its covariance by the Birge ratio when that exceeds 1, which with
    10 degrees of freedom makes sigma conservative by ~10-20 % on average (measured std(z) of the
    drift 0.7-0.9).  With 40 records std(z) scatters by ~11 %, hence the band [0.5, 1.3].
    """
    rng = np.random.default_rng(31)
    drift = 50e-6
    zd, zo = [], []
    for _ in range(40):
        t_a, x_a, t_b, x_b = streams(rng, drift=drift, duration_s=60.0, fs_ref_hz=500.0, t_ref_s=30.0)
        off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, drift=True)
        zd.append((off.drift - drift) / off.sigma_drift)
        zo.append((off.offset_s - (OFFSET_S + drift * (off.t_ref_s - 30.0))) / off.sigma_offset_s)
    assert 0.5 < np.std(zd) < 1.3, np.std(zd)
    assert 0.5 < np.std(zo) < 1.3, np.std(zo)
    assert abs(np.mean(zd)) < 0.6  # 4 x 1/sqrt(40)


# --------------------------------------------------------------------------------------------------------------
# errors and warnings


def _ab(rng=None, **kw):
    return streams(np.random.default_rng(5) if rng is None else rng, **kw)


def test_error_no_overlap():
    t_a, x_a, t_b, x_b = _ab()
    with pytest.raises(OptivibError, match="no overlap"):
        estimate_offset(t_a + 100.0, x_a, t_b, x_b, max_offset_s=1.0)


def test_error_flat_signal():
    t_a, x_a, t_b, x_b = _ab()
    with pytest.raises(OptivibError, match="x_a: flat signal"):
        estimate_offset(t_a, np.full_like(x_a, 3.0), t_b, x_b, max_offset_s=1.0)
    with pytest.raises(OptivibError, match="x_b: flat signal"):
        estimate_offset(t_a, x_a, t_b, np.zeros_like(x_b), max_offset_s=1.0)


def test_error_too_little_common_motion():
    """Independent noise in both streams: no peak reaches the 0.5 correlation needed."""
    rng = np.random.default_rng(6)
    t_a, _, t_b, _ = _ab()
    with pytest.raises(OptivibError, match="too little common motion"):
        estimate_offset(t_a, rng.normal(size=t_a.size), t_b, rng.normal(size=t_b.size), max_offset_s=1.0)


def test_error_max_offset():
    t_a, x_a, t_b, x_b = _ab()
    with pytest.raises(OptivibError, match="max_offset_s 12: too large for the record"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=12.0)  # vision record: 18 s
    for bad in (0.0, -1.0, math.nan, "x"):
        with pytest.raises(OptivibError, match="max_offset_s"):
            estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=bad)


def test_error_peak_at_edge_of_search():
    """True offset 0.9 s, searched +-0.3 s: the correlation still rises at the edge."""
    t_a, x_a, t_b, x_b = _ab(offset_s=0.9)
    with pytest.raises(OptivibError, match="edge of the searched range"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=0.3)


def test_error_bad_inputs():
    t_a, x_a, t_b, x_b = _ab()
    with pytest.raises(OptivibError, match="equal length"):
        estimate_offset(t_a, x_a[:-1], t_b, x_b, max_offset_s=1.0)
    with pytest.raises(OptivibError, match="at least 32"):
        estimate_offset(t_a[:10], x_a[:10], t_b, x_b, max_offset_s=1.0)
    with pytest.raises(OptivibError, match="duplicate timestamps"):
        estimate_offset(np.r_[t_a, t_a[5]], np.r_[x_a, 0.0], t_b, x_b, max_offset_s=1.0)
    with pytest.raises(OptivibError, match="band_hz"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, band_hz=(1.0, 45.0))  # above 30 Hz
    with pytest.raises(OptivibError, match="band_hz"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, band_hz=(5.0, 2.0))
    with pytest.raises(OptivibError, match="fs_hz"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, fs_hz=-5)
    with pytest.raises(OptivibError, match="n_segments"):
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0, drift=True, n_segments=2)


def test_nonfinite_samples_are_dropped():
    t_a, x_a, t_b, x_b = _ab()
    x_a = x_a.copy()
    x_a[100:130] = np.nan  # a half-second dropout of the tracker
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
    assert abs(off.offset_s - OFFSET_S) < 1e-3
    assert off.n_overlap < t_a.size - 29


def test_periodic_motion_warns_ambiguous(caplog):
    """A pure tone correlates equally well one period away: the estimate is flagged."""
    t_b = np.arange(0.0, 20.0, 1e-3)
    t_a = np.arange(1.0, 19.0, 1 / 60)
    with caplog.at_level(logging.WARNING, logger="optivib.align"):
        estimate_offset(t_a, np.sin(2 * np.pi * 2.0 * t_a), t_b, np.sin(2 * np.pi * 2.0 * (t_b + 0.1)),
                        max_offset_s=1.0)
    assert any("ambiguous" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="optivib.align"):
        t_a, x_a, t_b, x_b = _ab()
        estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)  # the rigid move makes the peak unique
    assert not any("ambiguous" in r.getMessage() for r in caplog.records)


def test_apply_offset_and_time_offset():
    off = TimeOffset(offset_s=0.5, sigma_offset_s=1e-4, drift=1e-3, sigma_drift=1e-5, t_ref_s=10.0,
                     correlation=0.99, n_overlap=100, method="xcorr+lsq+segments(5)")
    np.testing.assert_allclose(apply_offset([10.0, 20.0], off), [10.5, 20.51])
    np.testing.assert_allclose(apply_offset([1.0, 2.0], 0.25), [1.25, 2.25])
    np.testing.assert_allclose(apply_offset([1.0, 2.0], None), [1.0, 2.0])
    with pytest.raises(OptivibError, match="offset"):
        apply_offset([1.0], "soon")
    with pytest.raises(Exception):
        off.offset_s = 1.0  # frozen
    d = off.to_dict()
    assert d["offset_s"] == 0.5 and d["n_overlap"] == 100
    assert TimeOffset(0.1, 0.01).to_dict()["sigma_drift"] is None  # NaN -> None (JSON)


# --------------------------------------------------------------------------------------------------------------
# compare_series


def test_compare_statistics_hand_computed():
    """Reference linear in t (so linear interpolation is exact); residual pattern known exactly.

    Vision at 10 Hz, t = 0.0 ... 1.9 s (20 samples); reference 2 t + 1 at 100 Hz; vision = reference
    + e with e alternating +0.15, -0.05 (mean 0.05, deviations +-0.1).
    """
    t_r = np.arange(0, 201) / 100.0  # 0 ... 2 s
    t_v = np.arange(20) / 10.0
    e = np.where(np.arange(20) % 2 == 0, 0.15, -0.05)
    c = compare_series(t_v, 2 * t_v + 1 + e, t_r, 2 * t_r + 1, remove="none", sigma_vis=0.07, unit="mm")
    assert isinstance(c, Comparison) and c.unit == "mm" and c.n == 20
    np.testing.assert_allclose(c.residual, e, atol=1e-12)
    np.testing.assert_allclose(c.reference, 2 * t_v + 1, atol=1e-12)
    assert c.mean == pytest.approx(0.05)
    assert c.rms == pytest.approx(math.sqrt((0.15**2 + 0.05**2) / 2))  # 0.1118
    assert c.std == pytest.approx(0.1 * math.sqrt(20 / 19))  # ddof = 1
    assert c.max_abs == pytest.approx(0.15)
    assert c.correlation == pytest.approx(np.corrcoef(2 * t_v + 1 + e, 2 * t_v + 1)[0, 1])
    assert c.fraction_within_2sigma == pytest.approx(0.5)  # |0.15| > 0.14 >= |-0.05|
    # lag-1 autocorrelation of the alternating residual is -1 -> clipped to 0: n_eff = n
    assert c.sigma_mean == pytest.approx(c.std / math.sqrt(20))
    assert c.removed_vision == 0.0 and c.removed_reference == 0.0

    m = compare_series(t_v, 2 * t_v + 1 + e, t_r, 2 * t_r + 1, remove="mean")
    np.testing.assert_allclose(m.residual, e - 0.05, atol=1e-12)
    assert m.mean == pytest.approx(0.0, abs=1e-12) and m.rms == pytest.approx(0.1)
    assert m.removed_reference == pytest.approx(np.mean(2 * t_v + 1))
    assert m.fraction_within_2sigma is None

    f = compare_series(t_v, 2 * t_v + 1 + e, t_r, 2 * t_r + 1, remove="first")
    np.testing.assert_allclose(f.residual, e - 0.15, atol=1e-12)
    assert f.vision[0] == 0.0 and f.reference[0] == 0.0


def test_compare_with_offset_and_peaks():
    """Aligned with the estimated offset the residual is the vision noise; tones side by side."""
    rng = np.random.default_rng(41)
    t_a, x_a, t_b, x_b = streams(rng)
    off = estimate_offset(t_a, x_a, t_b, x_b, max_offset_s=1.0)
    c = compare_series(t_a, x_a, t_b, x_b, offset=off, sigma_vis=SIGMA_VIS_MM, unit="mm")
    assert c.offset is off
    # residual = vision noise (0.05) + reference noise (0.01) + timing error (0.06 ms * 40 mm/s): std
    # sqrt(0.05^2 + 0.01^2) = 0.051 mm; the sample std of 1080 values is within +-5 %
    assert c.std == pytest.approx(math.hypot(SIGMA_VIS_MM, SIGMA_REF_MM), rel=0.08)
    assert c.fraction_within_2sigma == pytest.approx(0.95, abs=0.03)
    assert c.correlation > 0.9999
    # unaligned, 0.1234 s of 40 mm/s motion leave millimetres
    raw = compare_series(t_a, x_a, t_b, x_b)
    assert raw.rms > 10 * c.rms
    # the three tones, interpolated to < 1 % of a bin (1/18 Hz) and paired with the reference's
    got = sorted(zip(c.peak_f_vision_hz, c.peak_f_reference_hz))[:3]
    for (fv, fr), (f_true, _, _) in zip(got, sorted(TONES)):
        assert fv == pytest.approx(f_true, abs=0.01) and fr == pytest.approx(f_true, abs=0.01)
    amp = dict(zip(np.round(c.peak_f_vision_hz, 1), c.peak_amplitude_reference))
    assert amp[1.7] == pytest.approx(2.0, rel=0.02)
    # the dense reference for the overlay: every reference sample in the span, on the vision clock
    assert c.t_reference_s[0] >= c.t_s[0] and c.t_reference_s[-1] <= c.t_s[-1]
    assert c.t_reference_s.size > 15 * c.n


def test_compare_excludes_reference_gaps_and_errors():
    t_r = np.arange(0, 1001) / 100.0
    x_r = np.sin(t_r)
    keep = (t_r < 4.0) | (t_r > 5.0)  # a 1 s gap in the reference
    t_v = np.arange(0, 100) / 10.0
    c = compare_series(t_v, np.sin(t_v), t_r[keep], x_r[keep])
    assert c.n == 100 - 11  # t_v = 4.0 ... 5.0 fall between reference samples 3.99 and 5.01 s
    with pytest.raises(OptivibError, match="no overlap"):
        compare_series(t_v + 100, np.sin(t_v), t_r, x_r)
    with pytest.raises(OptivibError, match="remove"):
        compare_series(t_v, np.sin(t_v), t_r, x_r, remove="median")
    with pytest.raises(OptivibError, match="sigma_vis"):
        compare_series(t_v, np.sin(t_v), t_r, x_r, sigma_vis=np.ones(3))
    with pytest.raises(OptivibError, match="equal length"):
        compare_series(t_v, np.sin(t_v)[:-1], t_r, x_r)
