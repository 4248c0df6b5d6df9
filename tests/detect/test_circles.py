"""Circular target detection: accuracy against the Cramér-Rao bound, honest sigma, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from optivib.detect import find_circles
from optivib.evaluate import crlb_translation
from optivib.synth import CircleTarget, Rectangle, Scene

LIGHT, DARK = 200.0, 50.0


def _scene(center, diameter=20.0, noise=2.0, size=(82, 82), blur=0.8, seed=0, bit_depth=8, dark=DARK,
           light=LIGHT, background=None, extra=(), background_rects=()):
    tg = CircleTarget(center_xy_px=tuple(center), diameter_px=diameter, dark=dark, light=light,
                      plate_px=2.5 * diameter)
    return Scene(size, (tg, *extra), n_frames=1, background=light if background is None else background,
                 blur_sigma_px=blur, noise_sigma=noise, bit_depth=bit_depth, seed=seed,
                 background_rects=tuple(background_rects))


def _errors(n, *, subpixel, diameter=20.0, noise=2.0, seed=0):
    rng = np.random.default_rng(seed)
    err, sig = [], []
    for k in range(n):
        c = np.array([40.0, 41.0]) + rng.uniform(-0.5, 0.5, 2)
        dets = [d for d in find_circles(_scene(c, diameter, noise, seed=k).render(0), subpixel=subpixel,
                                        max_center_sigma_px=np.inf) if d.valid]
        assert len(dets) == 1
        err.append(dets[0].center_xy_px - c)
        sig.append(np.sqrt(np.diag(dets[0].center_cov_px2)))
    return np.array(err), np.array(sig)


@pytest.fixture(scope="module")
def subpixel_run():
    return _errors(150, subpixel=True)


def test_centre_reaches_the_cramer_rao_bound(subpixel_run):
    err, _ = subpixel_run
    crlb = crlb_translation(_scene((40.2, 41.3)))  # includes the 8-bit quantisation variance 1/12
    rms = np.sqrt(np.mean(err ** 2))
    # acceptance: <= 1.2 x CRLB.  300 pooled x/y errors estimate the RMS to ~ 1/sqrt(600) = 4 % (1 sigma),
    # so an estimator at 1.1 x the bound passes with margin and one at 1.3 x fails
    assert rms <= 1.2 * np.sqrt(np.mean(crlb ** 2)), (rms, crlb)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * rms / np.sqrt(len(err)))  # no bias beyond 4 standard errors


def test_sigma_is_honest(subpixel_run):
    err, sig = subpixel_run
    ratio = np.std(err / sig, axis=0)
    # acceptance band 0.8-1.25; the std of 150 normal ratios is known to ~ 1/sqrt(300) = 6 %
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


def test_subpixel_edges_beat_border_pixels(subpixel_run):
    err_s, _ = subpixel_run
    err_p, sig_p = _errors(60, subpixel=False)
    rms_s, rms_p = np.sqrt(np.mean(err_s ** 2)), np.sqrt(np.mean(err_p ** 2))
    # border pixels (the paper's 1-px contour) quantise the edge to the grid: for a 20 px disc the centre
    # error is several hundredths of a pixel (measured ~0.06 px here) against ~0.004 px with sub-pixel edges
    assert rms_p > 5 * rms_s, (rms_p, rms_s)
    assert rms_p < 0.15  # and still a usable (sub-pixel) centre
    # over random sub-pixel positions the grid error looks random and the adjustment's sigma covers it
    # (measured std(error/sigma) ~ 1.06); for a static target it is a constant that averaging keeps
    assert 0.7 < np.std(err_p / sig_p) < 1.4


def test_several_targets_roi_polarity_and_16_bit():
    extra = (CircleTarget(center_xy_px=(140.3, 60.6), diameter_px=14.0, dark=DARK, light=LIGHT, plate_px=35.0),)
    sc = _scene((50.7, 60.2), 24.0, size=(120, 190), extra=extra, seed=3)
    img = sc.render(0)
    dets = [d for d in find_circles(img) if d.valid]
    assert len(dets) == 2
    got = sorted((tuple(d.center_xy_px) for d in dets))
    np.testing.assert_allclose(got, [(50.7, 60.2), (140.3, 60.6)], atol=0.03)  # >= 7 sigma at ~0.004 px
    np.testing.assert_allclose(sorted(2 * d.semi_axes_px[0] for d in dets), [14.0, 24.0], atol=0.3)
    only = find_circles(img, roi=(110, 30, 60, 60))
    assert len(only) == 1 and abs(only[0].center_xy_px[0] - 140.3) < 0.03
    # bright disc on a dark plate
    sc = _scene((40.4, 39.6), dark=220.0, light=40.0, seed=4)
    dets = [d for d in find_circles(sc.render(0), dark=False) if d.valid]
    assert len(dets) == 1 and np.allclose(dets[0].center_xy_px, (40.4, 39.6), atol=0.03)
    assert not [d for d in find_circles(sc.render(0), dark=True) if d.valid
                and np.allclose(d.center_xy_px, (40.4, 39.6), atol=1.0)]
    # 16-bit frames
    sc = _scene((41.1, 40.3), dark=DARK * 256, light=LIGHT * 256, noise=2.0 * 256, bit_depth=16, seed=5)
    dets = [d for d in find_circles(sc.render(0)) if d.valid]
    assert len(dets) == 1 and np.allclose(dets[0].center_xy_px, (41.1, 40.3), atol=0.03)


@pytest.mark.parametrize("method", ["otsu", "adaptive", 125.0])
def test_threshold_methods_find_the_same_centre(method):
    sc = _scene((40.35, 40.8), seed=7)
    dets = [d for d in find_circles(sc.render(0), threshold=method) if d.valid]
    assert len(dets) == 1
    # the threshold only seeds the sub-pixel edges: the centre does not depend on it beyond the noise
    assert np.allclose(dets[0].center_xy_px, (40.35, 40.8), atol=0.02)


def test_illumination_gradient_across_the_target():
    sc = _scene((40.4, 40.6), 24.0, seed=8)
    img = sc.render(0).astype(float)
    ramp = np.linspace(-30, 30, img.shape[1])[None, :]  # 60 grey levels across the image
    img = np.clip(img + ramp, 0, 255).astype(np.uint8)
    dets = [d for d in find_circles(img) if d.valid]
    # a linear gradient is antisymmetric about the centre: the edges on both sides shift by opposite
    # amounts in grey level but by equal and opposite amounts in position only to first order; allow
    # 0.05 px (a 24 px disc, gradient 0.3 grey/px against a contrast of 150)
    assert len(dets) == 1 and np.allclose(dets[0].center_xy_px, (40.4, 40.6), atol=0.05)


def test_non_targets_are_rejected():
    # a bar (axis ratio 0.1), a square, a blob below the minimum size: none is a target
    rects = (Rectangle(10, 10, 70, 16, -150.0), Rectangle(20, 40, 50, 70, -150.0), Rectangle(80, 80, 83, 83, -150.0))
    sc = Scene((100, 100), (), n_frames=1, background=LIGHT, background_rects=rects, blur_sigma_px=0.8,
               noise_sigma=2.0, seed=1)
    assert [d for d in find_circles(sc.render(0)) if d.valid] == []
    # a uniform image: nothing at all
    assert find_circles(np.full((50, 50), 128, np.uint8)) == []


def test_target_touching_the_border_is_invalid_with_reason():
    sc = _scene((9.0, 40.0), 24.0, seed=2)  # disc reaches x = -3
    dets = find_circles(sc.render(0))
    assert dets and not any(d.valid for d in dets)
    assert {d.reason for d in dets} == {"touches_border"}


def test_quality_gate_marks_uncertain_centres_invalid():
    sc = _scene((40.3, 40.2), 12.0, noise=8.0, seed=9)  # centre sigma ~ 0.02 px
    dets = find_circles(sc.render(0), max_center_sigma_px=0.01)
    assert dets and all(not d.valid and d.reason == "center_sigma" for d in dets)
    assert all(d.center_sigma_px > 0.01 for d in dets)


def test_bad_arguments_give_one_line_errors():
    from optivib import OptivibError

    with pytest.raises(OptivibError, match="threshold 'median'"):
        find_circles(np.zeros((40, 40), np.uint8), threshold="median")
    with pytest.raises(OptivibError, match="roi"):
        find_circles(np.zeros((40, 40), np.uint8), roi=(100, 100, 10, 10))
    with pytest.raises(OptivibError, match="grey image"):
        find_circles(np.zeros((4, 40, 40), np.uint8))
