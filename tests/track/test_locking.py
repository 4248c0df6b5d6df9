"""Pixel locking measured from the record (optivib.track._locking) and accuracy across camera image models.

The image models are those of optivib.synth._optics, a renderer independent of optivib.synth's: the scene's
exact cell means on a fine grid, optics there, the pixel aperture, then the camera's processing.
"""

import dataclasses
import functools
import logging

import numpy as np
import pytest

from optivib.evaluate._psf import FPS_HZ, MOTIONS, _scene, crlb_px, psf_case
from optivib.synth._optics import IMAGE_MODELS, BoardScene, ImageModel, clean_frames, model_jacobian
from optivib.track import Reason, Tracks
from optivib.track._locking import (a_priori_locking_px, correct_pixel_locking, edge_phase_coherence,
                                    registration_disagreement)

MODELS = {m.name: m for m in IMAGE_MODELS}
N = 240


@functools.lru_cache(maxsize=2)  # the cases that share frames run one after the other
def _clean(tracker: str, model: str, motion: str, board_pitch_px: float) -> np.ndarray:
    scene, shape = _scene(tracker, 0, board_pitch_px)
    frames = clean_frames(scene, MODELS[model], shape, MOTIONS[motion](N, FPS_HZ))
    frames.flags.writeable = False  # shared by the cases of this module
    return frames


def _case(tracker: str, model: str, motion: str, noise: float, *, board_pitch_px: float = 20.0, **kw):
    """:func:`psf_case` of ``N`` frames (seed 0), the noise-free frames rendered once per tracker, model, motion
    and board in this module (most of a case's time: 11 of 15 s for points on Bayer)."""
    return psf_case(tracker, MODELS[model], motion, noise, n_frames=N, board_pitch_px=board_pitch_px,
                    clean=_clean(tracker, model, motion, board_pitch_px), **kw)
RATIO_GOAL = 1.5                 # issue 13: RMS <= 1.5 x the image model's CRLB at noise 2
HONESTY = (0.8, 1.25)            # std(error / sigma)


def _tracks(dxy, sigma, ref=(50.3, 40.7)):
    n = len(dxy)
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = sigma ** 2
    return Tracks(target="t", frame=np.arange(n), t_s=np.arange(n) / 60.0, point_ref_xy_px=np.array([ref]),
                  point_dxy_px=dxy[:, None, :].copy(), point_sigma_px=np.full((n, 1), sigma),
                  point_valid=np.ones((n, 1), bool), point_reason=np.zeros((n, 1), np.int8),
                  target_ref_xy_px=np.array(ref), target_dxy_px=dxy.copy(), target_cov_px2=cov,
                  target_valid=np.ones(n, bool), target_reason=np.full(n, int(Reason.OK), np.int8))


def _bias(u):
    """A pixel-locking function: period 1 px plus a period-2 px part (Bayer), 6 mpx peak."""
    return 0.004 * np.sin(2 * np.pi * u) + 0.001 * np.cos(4 * np.pi * u) + 0.0015 * np.sin(np.pi * u + 0.4)


def test_locking_removed_from_a_record_that_visits_every_phase():
    rng = np.random.default_rng(1)
    t = np.arange(600) / 60.0
    true = np.stack([2.4 * np.sin(2 * np.pi * 0.7 * t), 1.8 * np.sin(2 * np.pi * 1.1 * t + 1.0)], axis=1)
    ref = np.array([50.3, 40.7])
    sigma = 0.001
    meas = true + (_bias(ref + true) - _bias(ref)) + sigma * rng.standard_normal(true.shape)
    out = correct_pixel_locking(_tracks(meas, sigma, tuple(ref)))
    info = out.settings["pixel_locking"]
    assert all(a["observable"] and a["applied"] for a in info["axes"])
    e_before = (meas - true) - (meas - true).mean(axis=0)
    e_after = (out.target_dxy_px - true) - (out.target_dxy_px - true).mean(axis=0)
    # bias RMS ~3 mpx, noise 1 mpx: after, the noise plus the fitted function's own error (10 coefficients
    # from 600 samples: ~sqrt(20/600) sigma), so within 15 % of sigma
    assert np.all(e_before.std(axis=0) > 2.5 * sigma)
    assert np.all(e_after.std(axis=0) < 1.15 * sigma)
    # amplitude recovered: the peak of the function above, 1 % of the grid
    u = np.linspace(0, 2, 401)
    assert info["axes"][0]["amplitude_px"] == pytest.approx(0.5 * np.ptp(_bias(u)), rel=0.1)
    # sigma honest afterwards, and the systematic term recorded
    sig = np.sqrt(out.target_cov_px2[:, 0, 0])
    assert 0.8 < (e_after[:, 0] / sig).std() < 1.25
    assert 0 < out.settings["systematic_px"][0] < 0.5 * sigma
    # the point series is corrected with its own function (here the same)
    np.testing.assert_allclose(out.point_dxy_px[:, 0], out.target_dxy_px, atol=2e-4)


def test_a_phase_function_of_both_axes_is_removed():
    """A round feature on a colour lattice: its x error depends on its y phase too (period 2 px in both).
    The terms of the x phase alone leave most of it; the cross-axis terms (chosen by AICc) remove it."""
    rng = np.random.default_rng(5)
    t = np.arange(600) / 60.0
    true = np.stack([2.6 * np.sin(2 * np.pi * 0.7 * t), 2.3 * np.sin(2 * np.pi * 1.1 * t + 1.0)], axis=1)
    ref = np.array([50.3, 40.7])

    def bias(p):  # 5 mpx peak, a product of the two phases
        return 0.005 * np.stack([np.sin(np.pi * p[:, 0]) * np.cos(np.pi * p[:, 1]),
                                 np.cos(np.pi * p[:, 0]) * np.sin(np.pi * p[:, 1])], axis=1)

    sigma = 0.001
    meas = true + bias(ref + true) - bias(ref[None])[0] + sigma * rng.standard_normal(true.shape)
    out = correct_pixel_locking(_tracks(meas, sigma, tuple(ref)))
    axes = out.settings["pixel_locking"]["axes"]
    assert all(a["applied"] and a["cross_axis"] for a in axes), axes
    e_before = (meas - true) - (meas - true).mean(axis=0)
    e_after = (out.target_dxy_px - true) - (out.target_dxy_px - true).mean(axis=0)
    # bias RMS ~2.5 mpx over noise 1 mpx; afterwards the noise plus the fit's own error (24 terms from 600
    # samples: ~sqrt(48/600) sigma), so within 20 % of sigma
    assert np.all(e_before.std(axis=0) > 2.0 * sigma)
    assert np.all(e_after.std(axis=0) < 1.2 * sigma), e_after.std(axis=0)
    sig = np.sqrt(out.target_cov_px2[:, 1, 1])
    assert 0.8 < (e_after[:, 1] / sig).std() < 1.25


def test_no_locking_nothing_removed_and_sigma_kept():
    rng = np.random.default_rng(2)
    t = np.arange(600) / 60.0
    true = np.stack([2.4 * np.sin(2 * np.pi * 0.7 * t), 1.8 * np.sin(2 * np.pi * 1.1 * t + 1.0)], axis=1)
    meas = true + 0.001 * rng.standard_normal(true.shape)
    out = correct_pixel_locking(_tracks(meas, 0.001))
    assert not any(a["applied"] for a in out.settings["pixel_locking"]["axes"])
    np.testing.assert_array_equal(out.target_dxy_px, meas)
    np.testing.assert_array_equal(out.target_cov_px2, _tracks(meas, 0.001).target_cov_px2)


def test_noise_correlated_over_frames_is_not_taken_for_pixel_locking():
    """A lossy codec's error persists over frames.  Twenty records of the benchmark's motion with AR(1) noise
    (lag-1 correlation 0.7, no locking at all): the F test alone, at p < 1e-3 on the model the AICc chose from
    ~25, removed a "phase function" from 4 of the 40 axes (measured); with the test's level divided by the
    models compared and the coefficients' variance from the residual's autocorrelation, none.  At the
    nominal 1e-3 the chance of any false removal among 40 axes is 4 %."""
    from scipy.signal import lfilter

    from optivib.synth._optics import large_motion

    applied, inflation = 0, []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        true = large_motion(240, 60.0)
        e = lfilter([1.0], [1.0, -0.7], rng.standard_normal((340, 2)), axis=0)[100:] * np.sqrt(1 - 0.7 ** 2)
        out = correct_pixel_locking(_tracks(true + 0.002 * e, 0.002))
        axes = out.settings["pixel_locking"]["axes"]
        applied += sum(bool(a.get("applied")) for a in axes)
        inflation += [a["correlation_inflation"] for a in axes]
    assert applied == 0
    # the variance factor of correlated noise along the fitted function exceeds 1 (measured median 1.36)
    assert np.median(inflation) > 1.2


def test_small_motion_is_not_observable_and_said_so(caplog):
    t = np.arange(600) / 60.0
    meas = np.stack([0.15 * np.sin(2 * np.pi * 2 * t), 0.1 * np.sin(2 * np.pi * 3 * t)], axis=1)
    tr = _tracks(meas, 0.001)
    with caplog.at_level(logging.WARNING):
        out = correct_pixel_locking(tr, edge_sigma_px=0.35)
    info = out.settings["pixel_locking"]
    assert [a["observable"] for a in info["axes"]] == [False, False]
    amp = a_priori_locking_px(0.35)
    assert amp == pytest.approx(np.exp(-2 * np.pi ** 2 * 0.35 ** 2) / np.pi)
    assert "estimated bias added to sigma" in info["warning"] and "edge blur 0.35 px" in info["warning"]
    assert f"up to {amp:.2g} px" in caplog.text
    np.testing.assert_array_equal(out.target_dxy_px, meas)  # nothing removed
    # sigma contains the bound of the bias relative to the reference: sqrt(2) A |sin(pi d)|
    extra = out.target_cov_px2[:, 0, 0] - tr.target_cov_px2[:, 0, 0]
    np.testing.assert_allclose(extra, 2 * amp ** 2 * np.sin(np.pi * np.abs(meas[:, 0])) ** 2, rtol=1e-9, atol=1e-18)
    assert out.settings["systematic_px"][0] == pytest.approx(np.sqrt(extra.mean()))
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        out = correct_pixel_locking(tr, edge_sigma_px=0.8)
    assert caplog.text == ""  # a blurred target moving a little: nothing to warn about
    # the bound is still in sigma, where it is negligible (1e-6 px): no threshold on the edge blur decides
    amp = a_priori_locking_px(0.8)
    extra = out.target_cov_px2[:, 0, 0] - tr.target_cov_px2[:, 0, 0]
    # atol: the cancellation of subtracting two variances of 1e-6 px^2
    np.testing.assert_allclose(extra, 2 * amp ** 2 * np.sin(np.pi * np.abs(meas[:, 0])) ** 2, rtol=0, atol=1e-20)
    assert out.settings["systematic_px"][0] == pytest.approx(np.sqrt(extra.mean())) and amp < 2e-6


def test_registration_disagreement_is_the_slope_of_the_difference():
    """Two registrations of one small motion, one with a scale error of 3 % and an offset: the slope of their
    difference is that scale error, within its standard error, and the standard error is that of the
    difference's white noise (sqrt(2) mpx) over the motion's spread, within 15 % (the Newey-West sum over 10
    lags of white noise: ~1/sqrt(600) relative per lag, so within a few % of the white value)."""
    rng = np.random.default_rng(2)
    t = np.arange(600) / 60.0
    u = np.stack([0.15 * np.sin(2 * np.pi * 2 * t), 0.1 * np.sin(2 * np.pi * 3 * t)], axis=1)
    a = _tracks(u + 0.001 * rng.standard_normal(u.shape), 0.001)
    b = _tracks(1.03 * u + 0.002 + 0.001 * rng.standard_normal(u.shape), 0.001)
    d = registration_disagreement(a, b)
    se = np.sqrt(2) * 0.001 / (u.std(axis=0) * np.sqrt(600))
    np.testing.assert_allclose(d[:, 1], se, rtol=0.15)
    assert np.all(np.abs(d[:, 0] - 0.03) < 3 * d[:, 1]), d
    few = dataclasses.replace(b, target_valid=np.arange(600) < 50)  # valid in both on 50 frames: too few
    assert np.all(np.isnan(registration_disagreement(a, few)))


def test_small_motion_disagreement_beyond_the_bound_is_put_into_sigma(caplog):
    """Edges at one phase that look blurred (0.8 px: the a-priori bound is 1e-6 px) moving 0.15 px, and two
    registrations that disagree by 2 % of the motion: that is beyond what band-limited optics allow, so sigma
    holds it as a scale error, |g d| relative to the reference (at most g / pi, a sinusoidal phase function's
    largest difference), and the warning names it.  Within the bound's slack (sharp edges, whose bound allows
    it), insignificant, or on edges that spread over the phases, it is not used."""
    t = np.arange(600) / 60.0
    meas = np.stack([0.15 * np.sin(2 * np.pi * 2 * t), 0.1 * np.sin(2 * np.pi * 3 * t)], axis=1)
    tr = _tracks(meas, 0.001)
    dis = np.array([[0.02, 0.001], [0.0005, 0.001]])  # x: 20 standard errors; y: insignificant
    with caplog.at_level(logging.WARNING):
        out = correct_pixel_locking(tr, edge_sigma_px=0.8, phase_coherence=[1.0, 1.0], disagreement=dis)
    axes = out.settings["pixel_locking"]["axes"]
    extra = out.target_cov_px2[:, 0, 0] - tr.target_cov_px2[:, 0, 0]
    # atol: the cancellation of subtracting two variances of 1e-6 px^2
    np.testing.assert_allclose(extra, np.minimum(0.02 * np.abs(meas[:, 0]), 0.02 / np.pi) ** 2, rtol=1e-9,
                               atol=1e-18)
    assert axes[0]["disagreement_per_px"] == 0.02 and "disagree by 2 %" in axes[0]["bound_from"]
    assert out.settings["systematic_px"][0] == pytest.approx(np.sqrt(extra.mean()))
    assert "x: 2 % of the displacement" in out.settings["pixel_locking"]["warning"]
    assert "disagree that much" in caplog.text and "turn the target a few degrees" in caplog.text
    # y: insignificant, the negligible bound only (and no word of it)
    amp = a_priori_locking_px(0.8)
    extra_y = out.target_cov_px2[:, 1, 1] - tr.target_cov_px2[:, 1, 1]
    np.testing.assert_allclose(extra_y, 2 * amp ** 2 * np.sin(np.pi * np.abs(meas[:, 1])) ** 2, rtol=0, atol=1e-20)
    assert "y:" not in out.settings["pixel_locking"]["warning"].split(";")[0]
    assert "along y" in out.settings["pixel_locking"]["warning"]  # ...but its edges at one phase are named
    # sharp edges (0.35 px): the bound's slope 2 pi A = 1.6 %, x 20 = 32 % allows 2 %; the bound is used
    sharp = correct_pixel_locking(tr, edge_sigma_px=0.35, phase_coherence=[1.0, 1.0], disagreement=dis)
    ref = correct_pixel_locking(tr, edge_sigma_px=0.35, phase_coherence=[1.0, 1.0])
    np.testing.assert_array_equal(sharp.target_cov_px2, ref.target_cov_px2)
    # edges spread over the phases: the filtered registration's locking averages out far more than the
    # unfiltered one's, so their disagreement says nothing of the record reported
    spread = correct_pixel_locking(tr, edge_sigma_px=0.8, phase_coherence=[0.2, 0.2], disagreement=dis)
    assert np.all(spread.target_cov_px2[:, 0, 0] - tr.target_cov_px2[:, 0, 0] < 1e-12)


def test_motion_the_time_spline_cannot_follow_is_left_alone():
    """A vibration of 16 frames per cycle spanning ~1.6 px: the harmonics of position would take up the
    spline's misfit of the motion itself (a 15 % 'correction' of the amplitude); nothing is removed."""
    rng = np.random.default_rng(4)
    t = np.arange(400) / 50.0
    true = np.stack([0.8 * np.sin(2 * np.pi * 3.1 * t), 1.9 * np.sin(2 * np.pi * 4.3 * t + 0.4)], axis=1)
    meas = true + (_bias(50.3 + true) - _bias(50.3)) + 0.001 * rng.standard_normal(true.shape)
    out = correct_pixel_locking(_tracks(meas, 0.001, (50.3, 40.7)))
    axes = out.settings["pixel_locking"]["axes"]
    assert not any(a.get("applied") for a in axes)
    assert all("not resolved" in a.get("not_applied", "") or "densest" in a.get("not_applied", "")
               or not a["observable"] for a in axes), axes
    np.testing.assert_array_equal(out.target_dxy_px, meas)


def test_sharp_edge_on_the_pixel_grid_is_reported_with_its_bias_in_sigma(caplog):
    """The issue's bad input: an unblurred board with its edges on the pixel grid.  Moving by 0.15 px the
    bias cannot be measured: a warning with the estimated bias, and sigma containing it.  Moving by
    several pixels the record measures it: removed, sigma honest.  (Its RMS stays ~1.9 x this sharp image's
    bound, which the tracker's anti-aliasing filter gives up: at that it is locking-free.)"""
    from optivib.evaluate._psf import MOTIONS, _track
    from optivib.synth._optics import render_model

    scene, model = BoardScene((64.0, 64.0)), ImageModel("area")
    for motion in ("small", "large"):
        off = MOTIONS[motion](N, 60.0)
        frames = render_model(scene, model, (128, 128), off, noise_sigma=2.0, seed=0)
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            tr = _track("checkerboard", frames, True)[0]
        e = tr.target_dxy_px - (off - off[0])
        e -= e.mean(axis=0)
        sig = np.sqrt(np.stack([tr.target_cov_px2[:, 0, 0], tr.target_cov_px2[:, 1, 1]], axis=1))
        h = (e / sig).std(axis=0)
        if motion == "small":
            assert "edge blur 0.29 px" in tr.settings["pixel_locking"]["warning"] and "up to" in caplog.text
            assert np.all(h <= HONESTY[1]), h  # a bound: sigma contains the bias (measured 0.28 / 0.51)
        else:
            assert all(a["applied"] for a in tr.settings["pixel_locking"]["axes"])
            assert np.all((h >= HONESTY[0]) & (h <= HONESTY[1])), h
            raw = _track("checkerboard", frames, False)[0].target_dxy_px - (off - off[0])
            # the locking was most of the error: measured 3.3 -> 1.3 mpx
            assert np.all(e.std(axis=0) < 0.5 * raw.std(axis=0)), (e.std(axis=0), raw.std(axis=0))


def test_edge_phase_coherence_is_the_weighted_phasor_of_the_edges():
    """Vertical steps at chosen sub-pixel phases (a smooth edge: the parabola's bias is alike for all)."""
    from scipy.special import erf

    x = np.arange(120.0)

    def edges(*pos):
        row = sum(erf((x - p) / (np.sqrt(2) * 0.9)) * (-1) ** k for k, p in enumerate(pos))
        return np.tile(100 * row, (40, 1))

    c = edge_phase_coherence(edges(20.0, 50.0, 80.0, 100.0))  # one phase
    assert c[0] == pytest.approx(1.0, abs=1e-6) and np.isnan(c[1])  # no horizontal edge: NaN
    assert edge_phase_coherence(edges(20.0, 50.5))[0] == pytest.approx(0.0, abs=0.02)
    assert edge_phase_coherence(edges(20.0, 50.25))[0] == pytest.approx(np.sqrt(0.5), abs=0.03)
    # a rendered board: every edge at one phase when the square is a whole number of pixels, spread
    # when it is 20.4 px (the board's own 5 edges per axis then sit 0.4 px apart in phase)
    from optivib.synth._optics import render_model

    for pitch, lo, hi in ((20.0, 0.9, 1.0), (20.4, 0.0, 0.35)):
        img = render_model(BoardScene((64.37, 63.71), square_px=pitch), MODELS["gauss0.7"], (128, 128),
                           np.zeros((1, 2)), noise_sigma=2.0)[0]
        c = edge_phase_coherence(img[16:112, 16:112])
        assert np.all((c >= lo) & (c <= hi)), (pitch, c)
    # over a period of 2 px (a colour lattice's): steps 1 px apart are opposite, 2 px apart alike
    assert edge_phase_coherence(edges(20.0, 51.0), period_px=2.0)[0] == pytest.approx(0.0, abs=0.02)
    assert edge_phase_coherence(edges(20.0, 52.0, 80.0), period_px=2.0)[0] == pytest.approx(1.0, abs=1e-6)
    assert edge_phase_coherence(edges(20.0, 50.5), period_px=2.0)[0] == pytest.approx(np.sqrt(0.5), abs=0.03)


def test_edges_at_one_phase_of_a_colour_lattice_take_the_disagreement_into_sigma(caplog):
    """Bayer on squares of 20.2 px: the edges spread over the phases of 1 px (coherence 0.15 / 0.06) but
    sit near one of the lattice's 2 px (0.65, equal weights: |sum_k exp(i pi 20.2 k)| / 5), so its locking
    does not average out: the 0.15 px motion was 2.7 / 3.4 x its bound with std(e/sigma) 2.20 / 2.71 and
    no warning.  The two registrations' disagreement (3.6 % of the motion) now enters sigma and the
    warning names it: std(e/sigma) measured 0.91 / 1.71 (y still too small: the reported registration's
    scale error is 4.2 % there; the issue's goal is not met)."""
    with caplog.at_level(logging.WARNING, logger="optivib.track._locking"):
        case = _case("checkerboard", "bayer+gauss0.5", "small", 2.0, board_pitch_px=20.2)
    assert "% of the displacement" in caplog.text and "disagree" in caplog.text, caplog.text
    assert np.all(case.honesty < 2.0), case  # was 2.20 / 2.71
    assert case.honesty[0] <= HONESTY[1], case


def test_small_motion_bound_scaled_by_the_edges_phase_spread(caplog):
    """A small motion cannot reveal pixel locking.  On a board whose edges spread over the pixel it mostly
    averages out, and the a-priori bound is scaled by the edges' phase coherence: sigma honest where the
    unscaled bound made it twice too large (fill factor 50 %: honesty 0.56 / 0.63 before).  On a board with
    every edge at one phase the locking of a camera that filtered after sampling is neither averaged out nor
    observable, and the tracker says so; the registrations with and without the anti-aliasing filter disagree
    there (x / y by 3.5 / 1.7 % of the motion, the reported one's scale error 2.8 / 0.4 %), and sigma holds
    that: std(e/sigma) 2.16 / 0.88 before, measured 1.04 / 0.61 (a bound: too large on y)."""
    case = _case("checkerboard", "fill50+gauss0.5", "small", 2.0, board_pitch_px=20.4)
    assert np.all(case.ratio <= RATIO_GOAL), case  # measured 1.34 / 1.35
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case  # measured 0.91 / 0.94
    with caplog.at_level(logging.WARNING):
        case = _case("checkerboard", "area+discrete0.7", "small", 2.0)
    assert "sit at one sub-pixel phase" in caplog.text and "turn the target a few degrees" in caplog.text
    assert "disagree that much" in caplog.text
    assert HONESTY[0] <= case.honesty[0] <= HONESTY[1] and case.honesty[1] <= HONESTY[1], case
    # band-limited optics: the two agree to 0.1 % and sigma is as it was (measured 0.99 / 0.95; 1.00 / 0.95)
    with caplog.at_level(logging.WARNING):
        caplog.clear()
        case = _case("checkerboard", "gauss0.7", "small", 2.0)
    assert "disagree" not in caplog.text
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_sharp_optics_whose_unfiltered_registration_locks_keep_their_sigma():
    """Physical optics (fill factor 100 %, blur 0.5 px) on the whole-pixel board at another sub-pixel position
    than the benchmark's: there the unfiltered registration locks by 3.3 % of a small motion, the filtered one
    reported by 0.2-0.4 %, and the two disagree by 3.3 / 3.4 %.  That is within what such sharp edges allow
    (20 x the a-priori slope, 0.38 % here), so sigma is not raised by it: std(e/sigma) measured 0.99 / 0.97
    (0.48 / 0.57 when the allowance was 5 x, set from the benchmark's position alone)."""
    case = psf_case("checkerboard", MODELS["fill100+gauss0.5"], "small", 2.0, n_frames=N,
                    board_center_xy_px=(64.005, 64.053))
    assert np.all(np.abs(case.disagreement_per_px) > 0.025), case  # the case this test is about
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


@pytest.mark.parametrize("motion", ["large", "small"])
def test_sigma_lowered_to_the_record_where_the_locking_averages_out(motion):
    """A discrete kernel after sampling on a board of 20.4 px: the edges' locking averages out, but each
    frame's residual still holds the template's misfit at other phases, and sigma from it was 1.3-1.7 x the
    error (honesty 0.60 large, 0.77 small).  Where the record shows no locking (every phase visited) or the
    edges' phases spread, sigma follows the record's scatter down as well: measured 0.92 / 1.01, 0.93 / 0.99."""
    case = _case("checkerboard", "area+discrete0.7", motion, 2.0, board_pitch_px=20.4)
    assert np.all(case.ratio <= RATIO_GOAL), case  # measured 1.07 / 1.18, 1.12 / 1.12
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_renderer_is_exact_against_a_finer_grid():
    """The fine grid's only approximation (the optics sampled per cell) moves the board by < 3e-4 px."""
    scene = BoardScene((64.3, 63.8))
    for name in ("gauss0.7", "fill25+gauss0.5", "area+discrete0.7"):
        m = MODELS[name]
        for off in ((0.0, 0.0), (0.13, 0.31)):
            I, gx, gy = model_jacobian(scene, m, (128, 128), off, oversample=64)
            J = np.stack([gx.ravel(), gy.ravel(), I.ravel(), np.ones(I.size)], axis=1)
            d = clean_frames(scene, m, (128, 128), [off])[0] - I
            shift = np.linalg.lstsq(J, d.ravel(), rcond=None)[0][:2]
            assert np.all(np.abs(shift) < 3e-4), (name, off, shift)


def test_crlb_of_a_gaussian_edge_model_matches_the_project_renderer():
    """Two independent renderers of the same board (Gaussian optics, whole pixel) give the same bound."""
    from optivib.evaluate import crlb_translation
    from optivib.synth import CheckerboardTarget, Scene, stationary

    scene = BoardScene((64.3, 63.8))
    b = crlb_px(*model_jacobian(scene, MODELS["gauss0.7"], (128, 128), (0, 0)), 2.0)
    ref = Scene(image_shape=(128, 128), targets=(CheckerboardTarget(center_xy_px=(64.3, 63.8), squares=(4, 4),
                                                                     square_px=20.0, dark=40.0, light=210.0,
                                                                     trajectory=stationary),),
                n_frames=1, fps_hz=60.0, background=210.0, blur_sigma_px=0.7, noise_sigma=2.0, bit_depth=8)
    np.testing.assert_allclose(b, crlb_translation(ref, noise_sigma=2.0), rtol=0.01)


# -- the reduced family: the checkerboard on image models that defeat a parametric anti-aliasing filter ----
# (240 frames: the RMS is known to ~1/sqrt(2*240) = 5 %; the goals leave >= 3 such margins on this seed's
# measured 1.1-1.35 x CRLB and 0.9-1.06 honesty)

@pytest.mark.parametrize("name", ["gauss0.7", "area+discrete0.7", "fill50+gauss0.5", "bayer+gauss0.5"])
def test_checkerboard_accuracy_across_image_models(name):
    case = _case("checkerboard", name, "large", 2.0)
    assert case.valid_fraction == 1.0
    goal = 1.1 if name == "gauss0.7" else RATIO_GOAL  # no loss on today's case: <= 1.1 x CRLB
    assert np.all(case.ratio <= goal), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


@pytest.mark.parametrize("tracker,noise", [("points", 2.0), ("points", 1.0), ("circle", 2.0)])
def test_points_and_circle_on_a_colour_lattice(tracker, noise):
    """The other two trackers on Bayer + demosaicing, the model that needed the most (benchmark, before the
    correction: points 2.6 x CRLB with honesty 1.4, circle 1.95 x).  Points need the cross-axis phase
    function, the needless reference updates undone (1.65 x with the updates kept) and, at noise 1, the
    features tracker's 0.6 px pre-filter (without it the lattice's misfit, large against that noise, chained
    reference updates: 7.5 x); measured, x / y, 0.98 / 1.03 and 0.90 / 0.92 (points, noise 2), 1.02 / 1.03 and
    0.88 / 0.83 (points, noise 1; seed 1: 1.08 / 1.14 and 0.86 / 0.87), 1.23 / 1.22 and 0.97 / 1.00 (circle)."""
    case = _case(tracker, "bayer+gauss0.5", "large", noise)
    assert case.valid_fraction == 1.0
    assert np.all(case.ratio <= RATIO_GOAL), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_uncorrected_discrete_kernel_is_biased():
    """The problem the correction solves is real in this test's scene (so the test above can fail)."""
    before = _case("checkerboard", "area+discrete0.7", "large", 2.0, correct_locking=False)
    assert np.all(before.ratio > 3.0) and np.all(before.honesty > 2.0)


def test_image_model_band_limited_flag():
    assert MODELS["gauss0.7"].band_limited and MODELS["defocus1.5"].band_limited
    assert not MODELS["fill50+gauss0.5"].band_limited
    assert not dataclasses.replace(ImageModel("x"), blur_sigma_xy_px=(0.5, 1.0)).band_limited


def test_colour_video_is_tracked_on_its_luma_as_accurately(tmp_path):
    """A coloured board in a YUV 4:2:0 file (chroma subsampled, luma in limited range) is read as its Y plane
    and tracked as accurately as the grey recording: RMS within the goal of the image model's bound."""
    import av

    from optivib.evaluate._psf import MOTIONS, _scene
    from optivib.io import open_video
    from optivib.synth._optics import render_model
    from optivib.track import track_checkerboard

    model = MODELS["gauss0.7"]
    scene, shape = _scene("checkerboard", 0)
    off = MOTIONS["large"](N, 60.0)
    grey = render_model(scene, model, shape, off, noise_sigma=2.0, seed=3).astype(float)
    # squares blue-grey, plate warm white: each channel an affine function of the grey image
    rgb = np.clip(np.rint(np.stack([grey, 0.8 * grey + 20, 0.5 * grey + 60], axis=-1)), 0, 255).astype(np.uint8)
    path = tmp_path / "colour.mp4"
    with av.open(str(path), "w") as c:
        st = c.add_stream("libx264", rate=60)
        st.width, st.height, st.pix_fmt, st.options = shape[1], shape[0], "yuv420p", {"qp": "0"}
        for k, im in enumerate(rgb):
            f = av.VideoFrame.from_ndarray(im, format="rgb24").reformat(format="yuv420p")
            f.pts = k
            for p in st.encode(f):
                c.mux(p)
        for p in st.encode():
            c.mux(p)
    with open_video(path) as src:
        tr = track_checkerboard(src, (3, 3))
    truth = off - off[0]
    e = tr.target_dxy_px - truth
    e -= e.mean(axis=0)
    # luma = 0.299 R + 0.587 G + 0.114 B scaled to 16-235 is 0.709 x the grey image (+ const): contrast and
    # noise scale together, and the extra roundings (RGB, then Y: variance ~2/12 in luma levels) add
    # (2/12) / 0.709^2 to the grey image's noise variance; crlb_px adds the grey frames' own 1/12
    s_eff = np.sqrt(2.0 ** 2 + (2.0 / 12.0) / 0.709 ** 2)
    bound = np.sqrt(np.mean([crlb_px(*model_jacobian(scene, model, shape, off[k]), s_eff) ** 2
                             for k in (0, 80, 160, 239)], axis=0))
    assert tr.target_valid.all()
    assert np.all(e.std(axis=0) <= RATIO_GOAL * bound), (e.std(axis=0), bound)
    sig = np.sqrt(np.stack([tr.target_cov_px2[:, 0, 0], tr.target_cov_px2[:, 1, 1]], axis=1))
    h = (e / sig).std(axis=0)
    assert np.all((h >= HONESTY[0]) & (h <= HONESTY[1])), h


def test_circle_sigma_follows_the_record_on_anisotropic_optics():
    """The ellipse fit's sigma, inflated by an isotropic edge model on anisotropic optics (the same misfit in
    every frame: std(e/sigma) 0.66 before), is lowered to the record's scatter about a smooth motion."""
    case = _case("circle", "aniso0.5x1.1", "large", 2.0)
    assert np.all(case.ratio <= RATIO_GOAL), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_h264_sigma_raised_to_the_record_scatter():
    """H.264 at crf 18: the per-frame sigma knows nothing of the codec (std(e/sigma) 10.7 without the
    record's check); the scatter about a smooth motion raises it (measured 1.17; within 1.5 here, 240
    frames estimate a std to ~5 %)."""
    before = _case("checkerboard", "h264crf18+gauss0.7", "large", 2.0, correct_locking=False)
    after = _case("checkerboard", "h264crf18+gauss0.7", "large", 2.0)
    assert np.all(before.honesty > 5.0)
    assert np.all(after.honesty < 1.5) and np.all(after.honesty > HONESTY[0]), after


def test_the_bound_reads_the_edges_on_the_warm_up_average_not_on_noisy_frame_0():
    """Frame 0's edge fit follows the strongest gradients, which noise steepens: a 25 % fill factor's edges
    (total blur 0.505 px) read 0.36 px at noise 4, and the a-priori bound grows sevenfold.  Measured again on
    the warm-up frames moved back by whole pixels and averaged, they read the noise-free value."""
    from optivib.io import Frame
    from optivib.synth._optics import render_model, small_motion
    from optivib.track import CheckerboardTracker

    scene, model = BoardScene((64.37, 63.71)), ImageModel("fill25", blur_sigma_xy_px=(0.5, 0.5), fill_factor=0.25)
    off = small_motion(30, 60.0)
    got = []
    for noise, seed in ((0.0, 0), (4.0, 0), (4.0, 1), (4.0, 2)):
        frames = render_model(scene, model, (128, 128), off, noise_sigma=noise, seed=seed)
        t = CheckerboardTracker((3, 3))
        t.start([Frame(index=k, t_s=k / 60.0, image=f) for k, f in enumerate(frames)])
        got.append((t.tr.edge_sigma_px, t.tr.prefilter_edge_sigma_px))
    clean = got[0][0]
    assert abs(clean - 0.505) < 0.01, clean  # the 30 frames' spread within 0.15 px of the grid: + < 0.01 px
    for avg, first in got[1:]:
        # noise 4 on the average of ~30 frames: about 0.7 grey levels, the fit's scatter ~0.01 px (measured
        # 0.499 mean of three seeds); frame 0 alone reads 0.36 (0.05 px scatter)
        assert abs(avg - clean) < 0.03 and first < avg, (avg, first, clean)
