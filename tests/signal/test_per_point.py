"""Per-point spectra, common peaks and operating deflection shape against analytic ground truth."""

import math

import numpy as np
import pytest

from optivib._errors import OptivibError
from optivib.signal import load_series, operating_deflection_shape, per_point_spectra

FS_HZ = 60.0
N = 640  # 10.67 s: df = 0.09375 Hz, so 3.1 and 7.7 Hz fall between bins
F1, F2 = 3.1, 7.7
AMP = np.array([1.0, 0.8, 0.6, 0.5, 0.7, 0.9])  # px at F1
PHASE_DEG = np.array([20.0, 25.0, 15.0, 200.0, 205.0, 195.0])  # two groups in antiphase
AMP2 = np.array([0.3, 0.0, 0.3, 0.0, 0.3, 0.0])  # F2 on points 0, 2, 4 only
NOISE_PX = 0.02
HEADER = "frame,t_s,target,point,x_px,y_px,dx_px,dy_px,sigma_px,valid,reason"


def write_points_csv(path, *, trim_point5=False, seed=7, fs_hz=FS_HZ, t_scale=1.0):
    """Six points of target 'beam' as ``optivib track`` writes them; gaps in points 1 (and 5)."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / fs_hz
    lines = [HEADER]
    dy = (AMP[None, :] * np.cos(2 * np.pi * F1 * t[:, None] + np.radians(PHASE_DEG)[None, :])
          + AMP2[None, :] * np.cos(2 * np.pi * F2 * t[:, None] + 1.0)
          + rng.normal(0.0, NOISE_PX, (N, 6)))
    x0 = 100.0 + 60.0 * np.arange(6)
    y0 = 200.0 + 10.0 * np.arange(6)
    for k in range(N):
        for i in range(6):
            bad = (i == 1 and 300 <= k < 305) or (trim_point5 and i == 5 and k < 3)
            if bad:
                lines.append(f"{k},{t[k] * t_scale:.9g},beam,{i},nan,nan,nan,nan,nan,0,lost")
            else:
                lines.append(f"{k},{t[k] * t_scale:.9g},beam,{i},{x0[i]:.6f},{y0[i] + dy[k, i]:.6f},0.000000,"
                             f"{dy[k, i]:.6f},0.01,1,ok")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def points_csv(tmp_path):
    return write_points_csv(tmp_path / "points.csv")


def _wrap(d):
    return (np.asarray(d) + 180.0) % 360.0 - 180.0


def _check_ods(ods):
    df = FS_HZ / N
    assert abs(ods.f_hz - F1) < 0.1 * df
    np.testing.assert_allclose(ods.x_px, 100.0 + 60.0 * np.arange(6), atol=1e-9)
    # amplitude error: noise (sigma * sqrt(6/N) for Hann) plus a small frequency-offset loss
    sigma_q = NOISE_PX * math.sqrt(6.0 / N)
    # the noise estimate is right where there is no gap; the filled gap of point 1 raises its floor
    np.testing.assert_allclose(ods.sigma_amplitude[[0, 2, 3, 4, 5]], sigma_q, rtol=0.5)
    assert ods.sigma_amplitude[1] > sigma_q
    assert np.all(np.abs(ods.amplitude - AMP) < 5 * ods.sigma_amplitude + 2e-3), ods.amplitude
    ref = ods.reference
    assert ref == 0  # the largest amplitude
    true_rel = _wrap(PHASE_DEG - PHASE_DEG[ref])
    err = _wrap(ods.phase_deg - true_rel)
    tol = 5 * ods.sigma_phase_deg + 0.2
    assert np.all(np.abs(err) < tol), (err, tol)
    assert np.all(ods.sigma_phase_deg < 1.0)
    # the antiphase groups are ~180 deg apart
    assert np.all(np.abs(_wrap(ods.phase_deg[3:] - 180.0)) < 10.0)


def test_common_peaks_and_ods_on_one_grid(points_csv):
    pps = per_point_spectra(points_csv, column="dy_px")
    assert len(pps) == 6 and pps.method == "mean" and pps.unit == "px"
    assert [p.point for p in pps.points] == [str(i) for i in range(6)]
    assert pps.points[1].series.n_interpolated == 5
    df = FS_HZ / N
    f = np.sort(pps.common_f_hz[:2])
    assert abs(f[0] - F1) < 0.1 * df and abs(f[1] - F2) < 0.1 * df, pps.common_f_hz
    assert len(pps.common_f_hz) == 2, pps.common_f_hz  # nothing else stands out of the noise
    assert pps.common_f_hz[0] == pytest.approx(F1, abs=0.1 * df)  # strongest first
    np.testing.assert_array_equal(pps.common_n_points, [6, 3])
    # each point's own strongest peak is F1
    for p, a in zip(pps.points, AMP):
        assert abs(p.peaks.f_hz[0] - F1) < 0.1 * df
        assert p.peaks.amplitude[0] == pytest.approx(a, rel=0.02)
    _check_ods(operating_deflection_shape(pps))


def test_series_match_load_series_gap_filling(points_csv, tmp_path):
    """Point 1 is prepared exactly as load_series prepares a one-point file."""
    lines = points_csv.read_text().splitlines()
    one = tmp_path / "one.csv"
    one.write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if ln.split(",")[3] == "1"]) + "\n")
    s = load_series(one, column="dy_px", target="beam")
    p = per_point_spectra(points_csv, target="beam").points[1].series
    np.testing.assert_array_equal(p.values, s.values)
    np.testing.assert_array_equal(p.valid, s.valid)
    assert p.fs_hz == s.fs_hz


def test_vote_when_grids_differ(tmp_path):
    pps = per_point_spectra(write_points_csv(tmp_path / "points.csv", trim_point5=True))
    assert pps.method == "vote"
    assert len(pps.points[5].series) == N - 3
    df = FS_HZ / N
    f = np.sort(pps.common_f_hz)
    assert len(f) == 2 and abs(f[0] - F1) < 0.2 * df and abs(f[1] - F2) < 0.2 * df, pps.common_f_hz
    _check_ods(operating_deflection_shape(pps, F1))  # phases share absolute time despite the trim


def test_explicit_frequency_reference_and_fs_override(tmp_path):
    # timestamps written 20x too slow (a nominal container rate): fs_hz override restores them
    p = write_points_csv(tmp_path / "points.csv", t_scale=20.0)
    pps = per_point_spectra(p, fs_hz=FS_HZ)
    assert pps.fs_hz == pytest.approx(FS_HZ)
    ods = operating_deflection_shape(pps, F2, reference=2)
    assert ods.reference == 2 and ods.phase_deg[2] == 0.0
    np.testing.assert_allclose(ods.amplitude[[0, 2, 4]], 0.3, atol=0.01)
    assert np.all(ods.amplitude[[1, 3, 5]] < 0.01)
    assert np.all(np.abs(ods.phase_deg[[0, 4]]) < 3.0)  # same phase at F2


@pytest.mark.parametrize("kwargs, match", [
    (dict(column="dz_px"), r"no column 'dz_px'; available: frame, t_s"),
    (dict(target="nope"), r"no target 'nope'; targets in the file: beam"),
])
def test_bad_input(points_csv, kwargs, match):
    with pytest.raises(OptivibError, match=match):
        per_point_spectra(points_csv, **kwargs)


def test_target_with_no_valid_point(points_csv):
    text = points_csv.read_text().splitlines()
    extra = [f"{k},{k / FS_HZ:.9g},dead,0,nan,nan,nan,nan,nan,0,lost" for k in range(N)]
    points_csv.write_text("\n".join(text + extra) + "\n")
    with pytest.raises(OptivibError, match=r"target 'dead' point '0': only 0 valid samples in 'dy_px'") as exc:
        per_point_spectra(points_csv, target="dead")
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("f_hz", [30.0, 45.0, 0.0, -1.0, float("nan")])
def test_frequency_out_of_range(points_csv, f_hz):
    pps = per_point_spectra(points_csv)
    with pytest.raises(OptivibError, match=r"expected a frequency between 0 and 30 Hz \(fs/2\)"):
        operating_deflection_shape(pps, f_hz)
