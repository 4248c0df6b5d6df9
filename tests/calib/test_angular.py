"""Angular resolution of a telescope camera (Ehrhart & Lienhart 2015, Section 4):
:func:`optivib.calib.calibrate_angular` and :func:`optivib.calib.york_fit`.

Synthetic tables follow the paper's procedure: telescope positions every 30" over +-5' about the
vertical axis (Hz series, V fixed) and the horizontal axis (V series, Hz fixed), 100 frames per
position, each frame with its own angle reading (noise 1" per sample, the MS50's specification) and
target image coordinates (noise 0.02 px).  Expected precision: a position mean has 0.1" in angle and
0.002 px (0.004") in the image, so the angle dominates; the slope's relative sigma is about
0.1" / sqrt(sum(offset**2)) = 0.1" / 832" = 1.2e-4, i.e. 2.4e-4 "/px on 1.963 "/px.
"""

from __future__ import annotations

import csv
import math
import types

import numpy as np
import pytest

from optivib import OptivibError
from optivib.calib import calibrate_angular, read_angular_table, resolution_test, york_fit

ARCSEC = math.pi / 648000.0  # rad
GON = math.pi / 200.0
UNIT_RAD = {"gon": GON, "deg": math.pi / 180.0, "arcsec": ARCSEC}


def synth(rng, a_hz=1.9627, a_v=1.9632, *, n_frames=100, step_arcsec=30.0, half_arcsec=300.0, noise_px=0.02,
          noise_angle_arcsec=1.0, v0_gon=100.0, hz0_gon=123.4567, sign_x=-1, sign_y=1, series=True,
          unit="gon", suffixed=True):
    """Frames of an Hz and a V rotation series as a dict of columns.

    Truth: x = 160 + sign_x * (Hz - Hz0) * sin(V) / a_hz,  y = 120 + sign_y * (V - V0) / a_v
    (a in rad/px); the readings add independent noise per frame.  Position ids hz00.., v00..;
    the two centre positions (hz10, v10) both sit at (Hz0, V0).
    """
    offs = np.arange(-half_arcsec, half_arcsec + 1e-9, step_arcsec) * ARCSEC
    v0, hz0 = v0_gon * GON, hz0_gon * GON
    cols = {k: [] for k in ("position", "hz", "v", "x_px", "y_px", "series")}
    for axis in ("hz", "v"):
        for k, o in enumerate(offs):
            hz_t = hz0 + (o if axis == "hz" else 0.0)
            v_t = v0 + (o if axis == "v" else 0.0)
            x_t = 160.0 + sign_x * (hz_t - hz0) * math.sin(v_t) / (a_hz * ARCSEC)
            y_t = 120.0 + sign_y * (v_t - v0) / (a_v * ARCSEC)
            cols["position"] += [f"{axis}{k:02d}"] * n_frames
            cols["series"] += [axis] * n_frames
            cols["hz"].append(hz_t + rng.normal(0.0, noise_angle_arcsec * ARCSEC, n_frames))
            cols["v"].append(v_t + rng.normal(0.0, noise_angle_arcsec * ARCSEC, n_frames))
            cols["x_px"].append(x_t + rng.normal(0.0, noise_px, n_frames))
            cols["y_px"].append(y_t + rng.normal(0.0, noise_px, n_frames))
    f = UNIT_RAD[unit]
    hz = np.concatenate(cols["hz"])
    hz = np.mod(hz, 2 * math.pi)  # as an instrument reads it: 0 <= Hz < 400 gon
    out = {"position": cols["position"],
           (f"hz_{unit}" if suffixed else "hz"): hz / f,
           (f"v_{unit}" if suffixed else "v"): np.concatenate(cols["v"]) / f,
           "x_px": np.concatenate(cols["x_px"]), "y_px": np.concatenate(cols["y_px"])}
    if series:
        out["series"] = cols["series"]
    return out


def write_csv(path, table, fmt="%.17g"):
    keys = list(table)
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(keys)
        for row in zip(*(table[k] for k in keys)):
            w.writerow([fmt % v if isinstance(v, (float, np.floating)) else v for v in row])
    return path


# -- accuracy against the truth ----------------------------------------------------------------

def test_paper_like_resolutions_recovered_within_3_sigma():
    cal = calibrate_angular(synth(np.random.default_rng(11)))
    for fit, truth in ((cal.hz, 1.9627), (cal.v, 1.9632)):
        # a correct estimate with an honest sigma misses by > 3 sigma in 0.3 % of cases (fixed seed)
        assert abs(fit.arcsec_per_px - truth) < 3 * fit.sigma_arcsec_per_px, (fit.axis, fit.arcsec_per_px)
        # sigma as predicted in the module docstring (2.4e-4 "/px); a-posteriori, so +-35 % covers
        # the chi2 scatter of 19 dof (sqrt(chi2/19) is within 0.65..1.35 with > 99 % probability)
        assert 0.65 * 2.4e-4 < fit.sigma_arcsec_per_px < 1.35 * 2.4e-4
        assert fit.n_positions == 21 and fit.n_frames_total == 2100 and fit.weights == "per_position"
        # residual RMS per position: the position means scatter by 0.1" * 0.51 px/" = 0.05 px about
        # the line (angle-dominated); the RMS of 21 such values lies within a factor 1.5 of it
        assert 0.05 / 1.5 < fit.residual_rms_px < 0.05 * 1.5
        assert fit.residual_rms_arcsec == pytest.approx(fit.residual_rms_px * fit.arcsec_per_px, rel=1e-12)
        # the target moves along the image axis: path angle within 4 sigma of 0 (its sigma is tiny)
        assert abs(fit.path_angle_rad) < 4 * fit.sigma_path_angle_rad
    # directions: x_px decreases with Hz (sign_x = -1), y_px increases with V
    assert (cal.hz.sign, cal.v.sign) == (-1, 1)
    assert cal.hz.direction == "x_px decreases with Hz"
    # the truth differs by 0.0005 "/px, about 1.5 sigma of the difference: not significant at 99 %
    # for this seed (and, as in the paper, square pixels) -> a combined value exists
    assert not cal.test.significant
    w = np.array([cal.hz.sigma_arcsec_per_px, cal.v.sigma_arcsec_per_px]) ** -2.0
    expected = (w[0] * cal.arcsec_per_px_hz + w[1] * cal.arcsec_per_px_v) / w.sum()
    assert cal.arcsec_per_px == pytest.approx(expected, rel=1e-14)  # inverse-variance mean, exactly
    assert cal.sigma_arcsec_per_px == pytest.approx(w.sum() ** -0.5, rel=1e-14)
    truth_c = (w[0] * 1.9627 + w[1] * 1.9632) / w.sum()
    # combined vs the same weighted mean of the truths: within 3 of its sigma
    assert abs(cal.arcsec_per_px - truth_c) < 3 * cal.sigma_arcsec_per_px


def test_sigma_is_honest_and_test_has_its_nominal_size_by_monte_carlo():
    rng = np.random.default_rng(2015)
    truth = 1.9630
    err, sig, p = [], [], []
    for _ in range(300):
        cal = calibrate_angular(synth(rng, truth, truth))
        for fit in (cal.hz, cal.v):
            err.append(fit.arcsec_per_px - truth)
            sig.append(fit.sigma_arcsec_per_px)
        p.append(cal.test.p_value)
    err, sig, p = np.array(err), np.array(sig), np.array(p)
    # E[sigma_post**2] = sigma_true**2 (chi2/dof is unbiased), so the ratio below -> 1; its sampling
    # sd from 600 errors is 1/sqrt(2*600) = 0.029: +-0.12 is 4 of those
    ratio = float(np.std(err) / np.sqrt(np.mean(sig ** 2)))
    assert abs(ratio - 1.0) < 0.12, ratio
    # no bias: the mean error is within 4 standard errors of 0 (2.4e-4 / sqrt(600) = 1e-5 "/px)
    assert abs(float(np.mean(err))) < 4 * float(np.std(err)) / math.sqrt(err.size)
    # under H0 the p-value is uniform: P(p < 0.01) = 1 % -> 3 of 300 expected; P(Binomial(300, 0.01) > 10)
    # = 3e-4.  At 80 % confidence 20 % +- 2.3 % (binomial sd) are significant: +-8 % is 3.5 sd.
    assert int(np.sum(p < 0.01)) <= 10
    assert abs(float(np.mean(p < 0.2)) - 0.2) < 0.08


def test_clearly_different_resolutions_are_significant():
    cal = calibrate_angular(synth(np.random.default_rng(3), 1.96, 2.00))
    # 0.04 "/px difference against a sigma of about 3.4e-4: t is about 100
    assert cal.test.significant and cal.test.p_value < 1e-12
    assert abs(cal.test.statistic) > 50
    assert cal.arcsec_per_px is None and cal.sigma_arcsec_per_px is None
    assert abs(cal.arcsec_per_px_hz - 1.96) < 3 * cal.sigma_arcsec_per_px_hz
    assert abs(cal.arcsec_per_px_v - 2.00) < 3 * cal.sigma_arcsec_per_px_v
    assert cal.to_dict()["square_pixels"] is False


def test_paper_numbers_are_not_significantly_different_at_99_percent():
    # Ehrhart & Lienhart: 1.9627 +- 0.0001 and 1.9632 +- 0.0002 "/px, "not significant on a 99 %
    # confidence level": t = 0.0005 / 0.000224 = 2.236 < 2.58 (normal) -- and < t_crit for any dof
    hz = types.SimpleNamespace(arcsec_per_px=1.9627, sigma_arcsec_per_px=0.0001, dof=19)
    v = types.SimpleNamespace(arcsec_per_px=1.9632, sigma_arcsec_per_px=0.0002, dof=19)
    t = resolution_test(hz, v, 0.99)
    assert t.statistic == pytest.approx(-0.0005 / math.hypot(1e-4, 2e-4), rel=1e-9)
    assert not t.significant and t.p_value > 0.01
    # Welch-Satterthwaite with equal dof 19: (1+4)**2 / (1 + 16) * 19 = 27.94
    assert t.dof == pytest.approx(25.0 / 17.0 * 19.0, rel=1e-12)
    # at 95 % it would be significant (t_crit(27.9) = 2.05 < 2.236)
    assert resolution_test(hz, v, 0.95).significant


# -- zenith correction, units, series inference -------------------------------------------------

def test_zenith_correction_at_v_70_gon():
    table = synth(np.random.default_rng(70), 1.9627, 1.9632, v0_gon=70.0)
    cal = calibrate_angular(table)
    sin_v = math.sin(70.0 * GON)  # 0.891: the target moves by dHz * 0.891
    # corrected: the true resolution, within 3 sigma
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz
    assert cal.hz.zenith_corrected and cal.hz.zenith_angle_rad == pytest.approx(70.0 * GON, abs=1e-6)
    raw = calibrate_angular(table, correct_zenith=False)
    # uncorrected: x_px vs Hz has slope sin(V) / a, i.e. a / sin(V) = 2.2028 "/px (12 % too large);
    # its sigma scales by 1/sin(V) too, so 3 sigma of the raw fit is the right tolerance
    assert abs(raw.arcsec_per_px_hz - 1.9627 / sin_v) < 3 * raw.sigma_arcsec_per_px_hz
    assert raw.test.significant  # 2.20 vs 1.96: the uncorrected Hz resolution is plainly wrong
    # the V series does not depend on the correction at all
    assert raw.arcsec_per_px_v == cal.arcsec_per_px_v


def test_face_two_flips_the_direction_not_the_resolution():
    # V = 300 gon (face II): sin V = -1, so a telescope turning right moves the target the other way
    cal = calibrate_angular(synth(np.random.default_rng(5), v0_gon=300.0, sign_x=+1))
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz
    # truth: x = 160 + (Hz - Hz0) * sin(V) / a with sin V = -1: x decreases with Hz
    assert cal.hz.sign == -1


@pytest.mark.parametrize("hz0_gon", [0.0, 399.99])
def test_hz_series_across_zero_gon(hz0_gon):
    # readings jump from 399.99... to 0.00... gon inside the series (and inside one position)
    table = synth(np.random.default_rng(9), hz0_gon=hz0_gon)
    hz = table["hz_gon"]
    assert hz.max() > 399.9 and hz.min() < 0.1
    cal = calibrate_angular(table)
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz  # as without the wrap


def test_units_gon_deg_arcsec_give_the_same_result(tmp_path):
    rng = np.random.default_rng(21)
    base = synth(rng, unit="gon")
    hz_rad, v_rad = base["hz_gon"] * GON, base["v_gon"] * GON
    results = []
    for unit in ("gon", "deg", "arcsec"):
        t = dict(base)
        del t["hz_gon"], t["v_gon"]
        t[f"hz_{unit}"], t[f"v_{unit}"] = hz_rad / UNIT_RAD[unit], v_rad / UNIT_RAD[unit]
        results.append(calibrate_angular(write_csv(tmp_path / f"{unit}.csv", t)))
        # bare column names with angle_unit=...
        t2 = {("hz" if k.startswith("hz_") else "v" if k.startswith("v_") else k): c for k, c in t.items()}
        results.append(calibrate_angular(write_csv(tmp_path / f"{unit}_bare.csv", t2), angle_unit=unit))
    ref = results[0]
    for r in results[1:]:
        # values written with 17 digits: unit conversions change the angles by ~1e-16 relative
        # (~1e-15 rad against 5e-6 rad of noise), so the results agree to far better than 1e-9
        assert r.arcsec_per_px_hz == pytest.approx(ref.arcsec_per_px_hz, rel=1e-9)
        assert r.arcsec_per_px_v == pytest.approx(ref.arcsec_per_px_v, rel=1e-9)
        assert r.sigma_arcsec_per_px_hz == pytest.approx(ref.sigma_arcsec_per_px_hz, rel=1e-6)
        assert r.test.p_value == pytest.approx(ref.test.p_value, rel=1e-6)
    assert {tuple(r.angle_units.values()) for r in results} == {("gon", "gon"), ("deg", "deg"),
                                                              ("arcsec", "arcsec")}
    # the unit matters: the same numbers read as deg give angle offsets 400/360 times too large,
    # so a V resolution 1.11 times too large (exactly, up to the noise-free rescaling: 1e-9)
    wrong = calibrate_angular(tmp_path / "gon_bare.csv", angle_unit="deg")
    assert wrong.arcsec_per_px_v == pytest.approx(ref.arcsec_per_px_v * 400 / 360, rel=1e-9)


def test_series_inferred_without_series_column():
    rng = np.random.default_rng(32)
    table = synth(rng, series=False)
    perm = rng.permutation(len(table["position"]))  # row order must not matter
    table = {k: np.asarray(c)[perm] for k, c in table.items()}
    cal = calibrate_angular(table)
    assert cal.series_source == "inferred"
    # the rule: hz series = positions sharing V, v series = positions sharing Hz; both centre
    # positions (hz10, v10) sit at (Hz0, V0) and so belong to both series: 21 + 1 each
    assert set(cal.hz.positions) == {f"hz{k:02d}" for k in range(21)} | {"v10"}
    assert set(cal.v.positions) == {f"v{k:02d}" for k in range(21)} | {"hz10"}
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz
    assert abs(cal.arcsec_per_px_v - 1.9632) < 3 * cal.sigma_arcsec_per_px_v


def test_valid_column_skips_rows_even_with_garbage(tmp_path):
    table = synth(np.random.default_rng(41))
    n = len(table["position"])
    cols = {k: [f"{v:.17g}" if isinstance(v, float) else v for v in np.asarray(c).tolist()] for k, c in table.items()}
    valid = ["1"] * n
    for i in range(0, n, 10):  # every 10th frame is invalid and unreadable
        valid[i] = "0"
        cols["x_px"][i] = "nan"
        cols["hz_gon"][i] = "lost"
    cols["valid"] = valid
    path = write_csv(tmp_path / "t.csv", cols)
    cal = calibrate_angular(path)
    assert cal.n_rows == n and cal.n_invalid == n // 10
    assert set(cal.hz.n_frames.tolist()) == {90}
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz


def test_single_frame_positions_use_the_documented_fallbacks():
    rng = np.random.default_rng(51)
    # one frame per position everywhere: no scatter known -> equal errors in px
    cal = calibrate_angular(synth(rng, n_frames=1))
    assert cal.hz.weights == "equal_px" and cal.v.weights == "equal_px"
    assert np.all(np.isnan(cal.hz.sigma_offset_rad))
    # a single frame has 1" angle noise: 10x the sigma of 100-frame means, still within 3 sigma
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz
    assert abs(cal.arcsec_per_px_v - 1.9632) < 3 * cal.sigma_arcsec_per_px_v
    assert 5 * 2.4e-4 < cal.sigma_arcsec_per_px_hz < 20 * 2.4e-4  # ~10x, a-posteriori scatter allowed
    # one position with a single frame among 100-frame positions: pooled scatter for it
    t = synth(rng)
    keep = np.ones(len(t["position"]), bool)
    keep[1:100] = False  # hz00 keeps only its first frame
    t = {k: np.asarray(c)[keep] for k, c in t.items()}
    cal = calibrate_angular(t)
    assert cal.hz.weights == "pooled" and cal.v.weights == "per_position"
    k = cal.hz.positions.index("hz00")
    # its standard errors are the pooled per-frame sd over sqrt(1): about 1" and 0.02 px
    assert cal.hz.sigma_offset_rad[k] / ARCSEC == pytest.approx(1.0, rel=0.1)  # pooled from 2000 frames
    assert cal.hz.sigma_coord_px[k] == pytest.approx(0.02, rel=0.1)
    assert abs(cal.arcsec_per_px_hz - 1.9627) < 3 * cal.sigma_arcsec_per_px_hz


# -- the regression against ODRPACK (odrpack: the maintained bindings; scipy.odr goes in SciPy 1.19) -------

def _odr(x, y, sx, sy):
    odrpack = pytest.importorskip("odrpack", reason="the ODRPACK oracle needs the odrpack package (pip install "
                                                    "'.[test]'); scipy.odr, deprecated in SciPy 1.17, is not used")
    b0 = np.polyfit(x, y, 1)
    return odrpack.odr_fit(lambda t, beta: beta[0] + beta[1] * t, np.asarray(x, float), np.asarray(y, float),
                           np.array([b0[1], b0[0]]), weight_x=1.0 / np.asarray(sx, float) ** 2,
                           weight_y=1.0 / np.asarray(sy, float) ** 2, sstol=1e-15, partol=1e-15, maxit=1000,
                           diff_scheme="central")


def test_regression_matches_odrpack_on_the_calibration_data():
    cal = calibrate_angular(synth(np.random.default_rng(61)))
    for fit in (cal.hz, cal.v):
        out = _odr(fit.offset_rad, fit.coord_px, fit.sigma_offset_rad, fit.sigma_coord_px)
        # same objective (sum of squared weighted corrections of both coordinates).  ODRPACK stops
        # when the sum of squares stops changing (sstol), which leaves its parameters good to about
        # sqrt(eps) ~ 1e-8 relative (observed 7e-9); York's fixed point has zero gradient.  1e-7 is
        # still 1000x below the slope's own sigma (1.2e-4 relative)
        assert fit.slope_px_per_rad == pytest.approx(out.beta[1], rel=1e-7)
        # intercept: ODR's parameter offset along the flat valley reaches ~1e-5 px; 1e-4 px is 1 % of
        # the intercept's sigma (0.01 px).  York's point is the better optimum of the two:
        assert fit.intercept_px == pytest.approx(out.beta[0], abs=1e-4)
        w = 1.0 / (fit.sigma_coord_px ** 2 + out.beta[1] ** 2 * fit.sigma_offset_rad ** 2)
        s_odr = float(np.sum(w * (fit.coord_px - out.beta[0] - out.beta[1] * fit.offset_rad) ** 2))
        assert fit.reduced_chi2 * fit.dof <= s_odr * (1 + 1e-13)
        # slope sigmas are the same linearised covariance: York's closed form vs ODRPACK's Jacobian
        # (observed agreement ~1e-7); a-priori = sqrt(cov_beta), a-posteriori = sd_beta
        assert fit.sigma_slope_apriori_px_per_rad == pytest.approx(math.sqrt(out.cov_beta[1, 1]), rel=1e-5)
        assert fit.sigma_slope_px_per_rad == pytest.approx(out.sd_beta[1], rel=1e-5)
        # the intercept sigma uses the mean of the adjusted abscissae (York): ~5e-5 from ODRPACK
        assert fit.sigma_intercept_px == pytest.approx(out.sd_beta[0], rel=1e-3)
        # ODR's sum of squares sits above York's minimum by its stopping tolerance (observed 5e-8)
        assert fit.reduced_chi2 == pytest.approx(out.res_var, rel=1e-6)


def test_york_fit_matches_odr_with_heteroscedastic_errors_and_is_unit_free():
    rng = np.random.default_rng(71)
    n = 15
    xt = np.linspace(-2.0, 3.0, n)
    sx, sy = rng.uniform(0.05, 0.3, n), rng.uniform(0.1, 0.6, n)  # errors comparable in both
    x, y = xt + rng.normal(0, sx), 1.5 - 0.8 * xt + rng.normal(0, sy)
    f = york_fit(x, y, sx, sy)
    out = _odr(x, y, sx, sy)
    # a strongly errors-in-both case (unlike the calibration): the same optimum, to ODRPACK's
    # stopping accuracy (~sqrt(eps) relative in the parameters, see above; observed 3e-9) ...
    assert f.slope == pytest.approx(out.beta[1], rel=1e-7)
    assert f.intercept == pytest.approx(out.beta[0], rel=1e-7)
    # ... and York's point is at least as good: its sum of squares is not larger (to round-off)
    w = 1.0 / (sy ** 2 + out.beta[1] ** 2 * sx ** 2)
    s_odr = float(np.sum(w * (y - out.beta[0] - out.beta[1] * x) ** 2))
    assert f.chi2 <= s_odr * (1 + 1e-13)
    # the minimum is flat, so both sums of squares agree to far better than the parameters
    assert f.chi2 == pytest.approx(out.sum_square, rel=1e-9)
    # same linearised covariance (observed agreement 1e-7; 1e-5 allows the parameter offset above)
    assert f.sigma_slope == pytest.approx(out.sd_beta[1], rel=1e-5)
    # adjusted points lie on the line
    np.testing.assert_allclose(f.y_adjusted, f.intercept + f.slope * f.x_adjusted, rtol=0, atol=1e-12)
    # changing the unit of x (x1000, e.g. rad -> mrad) with its sigma scales the slope exactly:
    # the weighted fit does not depend on units (an unweighted orthogonal fit would)
    g = york_fit(1000 * x, y, 1000 * sx, sy)
    assert g.slope * 1000 == pytest.approx(f.slope, rel=1e-12)
    assert g.sigma_slope * 1000 == pytest.approx(f.sigma_slope, rel=1e-10)


# -- errors ---------------------------------------------------------------------------------------

def _small_csv(tmp_path, rows, header="position,hz_gon,v_gon,x_px,y_px"):
    p = tmp_path / "t.csv"
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


def test_missing_column_names_file_and_column(tmp_path):
    p = _small_csv(tmp_path, ["a,100,100,1"], header="position,hz_gon,v_gon,x_px")
    with pytest.raises(OptivibError, match=r"t\.csv: missing column 'y_px'"):
        calibrate_angular(p)
    p = _small_csv(tmp_path, ["a,100,1,2"], header="position,v,x_px,y_px")
    with pytest.raises(OptivibError, match=r"missing column 'hz' \(or 'hz_gon', 'hz_deg', 'hz_arcsec'\)"):
        calibrate_angular(p)


def test_non_numeric_or_missing_angle_names_row_and_column(tmp_path):
    rows = [f"p{i},{100 + i * 1e-3},100,{i},2" for i in range(6)]
    rows[3] = "p3,abc,100,3,2"  # 4th data row = row 5 (header is row 1)
    with pytest.raises(OptivibError) as ei:
        calibrate_angular(_small_csv(tmp_path, rows))
    msg = str(ei.value)
    assert "t.csv: row 5, column 'hz_gon': got 'abc', expected a number" in msg and "\n" not in msg
    rows[3] = "p3,100,,3,2"
    with pytest.raises(OptivibError, match=r"row 5, column 'v_gon': missing value"):
        calibrate_angular(_small_csv(tmp_path, rows))
    rows[3] = "p3,100,100,inf,2"
    with pytest.raises(OptivibError, match=r"row 5, column 'x_px': got 'inf', expected a number"):
        calibrate_angular(_small_csv(tmp_path, rows))
    rows[3] = "p3,100,100"  # short row
    with pytest.raises(OptivibError, match=r"row 5, column 'x_px': missing value"):
        calibrate_angular(_small_csv(tmp_path, rows))


def test_too_few_positions_in_a_series(tmp_path):
    table = synth(np.random.default_rng(81), n_frames=3)
    keep = np.array([not (s == "v" and p not in ("v00", "v01")) for s, p in zip(table["series"],
                                                                                table["position"])])
    table = {k: np.asarray(c)[keep] for k, c in table.items()}
    with pytest.raises(OptivibError, match=r"the V series has 2 telescope position\(s\) \(v00, v01\): "
                                           r"expected at least 3"):
        calibrate_angular(table)


def test_bad_series_valid_and_inconsistent_series(tmp_path):
    h = "position,hz_gon,v_gon,x_px,y_px,series"
    with pytest.raises(OptivibError, match=r"row 3, column 'series': got 'x', expected 'hz' or 'v'"):
        calibrate_angular(_small_csv(tmp_path, ["a,1,100,1,1,hz", "a,1,100,1,1,x"], header=h))
    with pytest.raises(OptivibError, match=r"row 3, column 'series': 'v' but position 'a' is in series 'hz' "
                                           r"in row 2"):
        calibrate_angular(_small_csv(tmp_path, ["a,1,100,1,1,hz", "a,1,100,1,1,v"], header=h))
    with pytest.raises(OptivibError, match=r"row 2, column 'valid': got 'yes', expected 0 or 1"):
        calibrate_angular(_small_csv(tmp_path, ["a,1,100,1,1,yes"], header="position,hz_gon,v_gon,x_px,y_px,valid"))
    with pytest.raises(OptivibError, match=r"columns 'hz_gon', 'hz_deg' all give the Hz angle"):
        calibrate_angular(_small_csv(tmp_path, ["a,1,1,100,1,1"], header="position,hz_gon,hz_deg,v_gon,x_px,y_px"))
    with pytest.raises(OptivibError, match=r"confidence 1.5: expected a probability"):
        calibrate_angular(_small_csv(tmp_path, ["a,1,100,1,1"]), confidence=1.5)


def test_uninferable_position_is_an_error():
    t = synth(np.random.default_rng(91), n_frames=5, series=False)
    # one extra position off both series (differs in Hz and V)
    t = {k: list(c) for k, c in t.items()}
    t["position"] += ["odd"] * 5
    t["hz_gon"] += [123.4567 + 0.01] * 5
    t["v_gon"] += [100.0 + 0.01] * 5
    t["x_px"] += [0.0] * 5
    t["y_px"] += [0.0] * 5
    with pytest.raises(OptivibError, match=r"row 212: position 'odd' differs from the horizontal series in V "
                                           r"and from the vertical series in Hz.*add a 'series' column"):
        calibrate_angular(t)


def test_image_coordinate_not_following_the_angle_is_an_error():
    t = synth(np.random.default_rng(99), n_frames=10)
    t["x_px"] = 160.0 + np.random.default_rng(1).normal(0, 0.02, len(t["x_px"]))  # x never moves
    with pytest.raises(OptivibError, match=r"the Hz series: x_px does not follow Hz"):
        calibrate_angular(t)


def test_read_angular_table_reports_units_and_rows(tmp_path):
    p = _small_csv(tmp_path, ["a,100,90,1,2", "", "b,100,90,1,2"], header="Position,HZ_gon,v_deg,x_px,y_px")
    tab = read_angular_table(p)
    assert tab.angle_units == {"hz": "gon", "v": "deg"}
    assert tab.row.tolist() == [2, 4]  # the blank line 3 is skipped, numbering follows the file
    assert tab.hz_rad[0] == pytest.approx(math.pi / 2) and tab.v_rad[0] == pytest.approx(math.pi / 2)
