"""Circular targets are rendered exactly: pixel values against quadrature and geometry, mass, centroid, Scene use.

The oracles are independent of the renderer's tables and quadrature rule:

* ``dblquad`` of the blurred-disc intensity ``P(|Z| <= R)``, ``Z ~ N((rho, 0), s^2 I)``
  (``scipy.special.chndtr``) over the pixel square;
* the same pixel value computed in the other order of integration, which
  needs neither the noncentral chi-square nor a 2-D rule: the pixel-box
  blurred kernel ``K(u, v) = [Phi((x1 - u)/s) - Phi((x0 - u)/s)] [Phi((y1 - v)/s) - Phi((y0 - v)/s)]``
  integrated over the disc, the ``v`` integral in closed form, the ``u``
  integral by adaptive quadrature;
* for no blur, circle geometry (inscribed / circumscribed circles, a
  quarter disc) and 1-D quadrature of the chord length.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from scipy import integrate
from scipy.special import chndtr, ndtr

from optivib.evaluate import crlb_translation
from optivib.synth import CircleTarget, Rectangle, Scene, render_disc, sinusoid, write_ground_truth


def _blurred_disc(rho2: float, R: float, s: float) -> float:
    """P(|Z| <= R), Z ~ N(mu, s^2 I), |mu|^2 = rho2: the blurred disc at squared distance rho2 from its centre."""
    return float(chndtr((R / s) ** 2, 2.0, rho2 / s ** 2))


def _pixel_dblquad(i: int, j: int, cx: float, cy: float, R: float, s: float) -> float:
    val, _ = integrate.dblquad(lambda y, x: _blurred_disc((x - cx) ** 2 + (y - cy) ** 2, R, s),
                               j - 0.5, j + 0.5, i - 0.5, i + 0.5, epsabs=1e-13, epsrel=1e-12)
    return val


def _G(z, s):
    """Antiderivative of Phi(z / s) in z."""
    return z * ndtr(z / s) + s * np.exp(-0.5 * (z / s) ** 2) / math.sqrt(2 * math.pi)


def _pixel_swapped(i: int, j: int, cx: float, cy: float, R: float, s: float) -> float:
    """int over the disc of the pixel-box-blurred kernel (u = R sin t removes the sqrt end points)."""
    x0, x1, y0, y1 = j - 0.5 - cx, j + 0.5 - cx, i - 0.5 - cy, i + 0.5 - cy

    def integrand(t):
        u, w = R * math.sin(t), R * math.cos(t)  # disc column at u: v in [-w, w]
        a = ndtr((x1 - u) / s) - ndtr((x0 - u) / s)
        # int_{-w}^{w} Phi((y1 - v)/s) - Phi((y0 - v)/s) dv, via G
        b = (_G(y1 + w, s) - _G(y1 - w, s)) - (_G(y0 + w, s) - _G(y0 - w, s))
        return a * b * w

    # the kernel is negligible (< 1e-17) beyond 9 s of the pixel's columns
    lo, hi = max(-R, x0 - 9 * s), min(R, x1 + 9 * s)
    if lo >= hi:
        return 0.0
    t_lo, t_hi = math.asin(lo / R), math.asin(hi / R)
    pts = np.linspace(t_lo, t_hi, 9)
    return sum(integrate.quad(integrand, a, b, epsabs=1e-15, epsrel=1e-13, limit=200)[0]
               for a, b in zip(pts[:-1], pts[1:]))


CX, CY, R = 15.37, 14.81, 6.4
#: (row, col) of pixels: on the circle (edge, at several angles), inside, outside, far in, far out
PIXELS = [(15, 21), (15, 22), (9, 15), (10, 19), (19, 11), (15, 15), (13, 17), (15, 24), (5, 25), (1, 1)]


@pytest.mark.parametrize("s", [0.5, 1.5])
def test_blurred_pixels_equal_dblquad_of_the_blurred_disc(s):
    img = render_disc((32, 32), (CX, CY), 2 * R, 1.0, blur_sigma_px=s)
    for i, j in PIXELS:
        want = _pixel_dblquad(i, j, CX, CY, R, s)
        # dblquad converges to ~1e-12 and the renderer is good to ~1e-11 (table + Gauss-Legendre);
        # 1e-7 of the contrast is the required accuracy, 4 orders above both
        assert abs(img[i, j] - want) < 1e-7, (i, j, img[i, j], want)
    # not vacuous: the pixels span partial coverage, not only 0 and 1
    vals = img[tuple(np.array(PIXELS).T)]
    assert np.sum((vals > 0.01) & (vals < 0.99)) >= 4


@pytest.mark.parametrize("s", [0.3, 0.5, 1.5])
def test_blurred_pixels_equal_the_swapped_order_integral(s):
    # independent of chndtr: only the Gaussian CDF and a 1-D adaptive quadrature
    img = render_disc((32, 32), (CX, CY), 2 * R, 1.0, blur_sigma_px=s)
    for i, j in PIXELS:
        want = _pixel_swapped(i, j, CX, CY, R, s)
        # quad to ~1e-14 on smooth pieces; renderer ~1e-11 (s = 0.3 is its least accurate blur): 1e-9 is a
        # 100-fold margin and still 100x stricter than the required 1e-7
        assert abs(img[i, j] - want) < 1e-9, (i, j, img[i, j], want)


def test_oracles_detect_a_small_misplacement():
    # guard that the comparison can fail: a disc 1e-4 px off changes edge pixels by ~1e-4 * |gradient|
    img = render_disc((32, 32), (CX + 1e-4, CY), 2 * R, 1.0, blur_sigma_px=0.5)
    assert abs(img[15, 22] - _pixel_swapped(15, 22, CX, CY, R, 0.5)) > 1e-6


# --------------------------------------------------------------------------------------------------- no blur

def test_unblurred_disc_inscribed_and_circumscribed_in_a_pixel():
    # inscribed circle of pixel (4, 6): value pi/4, neighbours untouched
    img = render_disc((9, 12), (6.0, 4.0), 1.0, 1.0)
    assert abs(img[4, 6] - math.pi / 4) < 1e-15  # closed form, one rounding step
    assert np.count_nonzero(img) == 1
    # circumscribed circle (R = sqrt(2)/2): the pixel is full, each edge neighbour holds a quarter of the rest,
    # the diagonal neighbours touch the circle in a point only
    img = render_disc((9, 12), (6.0, 4.0), math.sqrt(2.0), 1.0)
    assert img[4, 6] == 1.0  # exactly: whole pixel inside (set without computation or via areas summing to 1)
    seg = (math.pi / 2 - 1) / 4
    for i, j in [(3, 6), (5, 6), (4, 5), (4, 7)]:
        assert abs(img[i, j] - seg) < 1e-14, (i, j)  # a few roundings of O(1) terms
    assert img[3, 5] == img[5, 7] == 0.0
    assert abs(img.sum() - math.pi / 2) < 1e-14


def test_unblurred_disc_centred_on_a_pixel_corner_gives_quarter_discs():
    # R = 1 about the corner (10.5, 10.5): each of the four pixels holds a quarter disc of radius 1 (pi/4)
    img = render_disc((21, 21), (10.5, 10.5), 2.0, 1.0)
    for i, j in [(10, 10), (10, 11), (11, 10), (11, 11)]:
        assert abs(img[i, j] - math.pi / 4) < 1e-14
    assert np.count_nonzero(img) == 4


def _chord_area(i: int, j: int, cx: float, cy: float, R: float) -> float:
    """Area of the disc in pixel (i, j) as the integral over x of the covered length of the pixel column."""
    y0, y1 = i - 0.5 - cy, i + 0.5 - cy

    def length(x):
        w = math.sqrt(max(R * R - (x - cx) ** 2, 0.0))
        return max(0.0, min(y1, w) - max(y0, -w))

    # break points: the kinks of the integrand (where the circle crosses the pixel's rows, and x = cx +- R)
    br = [j - 0.5, j + 0.5]
    for y in (y0, y1):
        if abs(y) < R:
            br += [cx - math.sqrt(R * R - y * y), cx + math.sqrt(R * R - y * y)]
    br += [cx - R, cx + R, cx]
    br = sorted(b for b in set(br) if j - 0.5 <= b <= j + 0.5)
    return sum(integrate.quad(length, a, b, epsabs=1e-15, epsrel=1e-13)[0] for a, b in zip(br[:-1], br[1:]))


@pytest.mark.parametrize("center, diameter", [((50.37, 40.81), 23.6), ((12.5, 8.04), 7.0), ((20.0, 20.0), 3.1)])
def test_unblurred_pixels_equal_the_chord_integral_and_area_is_pi_r2(center, diameter):
    cx, cy = center
    r = diameter / 2
    img = render_disc((80, 90), center, diameter, 1.0)
    # the total is the disc area: inclusion-exclusion of quadrant areas of size ~R^2 loses ~1e-14 R^2 per pixel
    assert abs(img.sum() - math.pi * r * r) < 1e-9
    ii, jj = np.mgrid[0:80, 0:90]
    near = np.hypot(np.maximum(np.abs(jj - cx) - 0.5, 0), np.maximum(np.abs(ii - cy) - 0.5, 0))
    far = np.hypot(np.abs(jj - cx) + 0.5, np.abs(ii - cy) + 0.5)
    assert np.all(img[far <= r] == 1.0) and np.all(img[near >= r] == 0.0)  # exactly, by construction
    band = np.argwhere((near < r) & (far > r))
    assert len(band) > 8
    for i, j in band:
        # 1-D quadrature of a piecewise smooth function split at its kinks: ~1e-15; the closed form ~1e-13
        assert abs(img[i, j] - _chord_area(i, j, cx, cy, r)) < 1e-11, (i, j)


def test_small_blur_tends_to_the_unblurred_disc():
    # the s > 0 path (sub-divided pixels below s = 0.3) meets the exact-area path as s -> 0
    a = render_disc((30, 30), (14.3, 15.6), 13.0, 1.0)
    b = render_disc((30, 30), (14.3, 15.6), 13.0, 1.0, blur_sigma_px=0.01)
    # blur moves ink across a pixel's boundary only where the circle runs within a few s of it: per unit
    # length of circle at most int_0^inf (1 - Phi(n / s)) dn = s / sqrt(2 pi), and a pixel holds <= 1.5 px
    # of circle, so |a - b| <= 1.5 * 0.01 / 2.5 = 0.006
    assert np.max(np.abs(a - b)) < 0.006
    assert abs(a.sum() - b.sum()) < 1e-8  # both hold the whole disc area (to ~1e-11 per band pixel)


# ---------------------------------------------------------------------------------------- mass and centroid

def _centroid(w: np.ndarray) -> np.ndarray:
    ii, jj = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    return np.array([np.sum(w * jj), np.sum(w * ii)]) / np.sum(w)


@pytest.mark.parametrize("center", [(50.37, 40.81), (49.5, 41.0), (50.0, 40.26)])
def test_ink_and_centroid_are_exact_for_subpixel_centres(center):
    d, s, dark, light = 30.0, 0.8, 30.0, 220.0
    sc = Scene((90, 100), (CircleTarget(center, diameter_px=d, dark=dark, light=light),), n_frames=1,
               background=light, blur_sigma_px=s, noise_sigma=0.0, bit_depth=0)
    img = sc.render(0)
    ink = light - img
    r = d / 2
    # blur preserves mass (the disc and 8.6 s of blur lie inside the frame); per-pixel error ~1e-11 of 190
    # over ~1200 band pixels is < 1e-8 grey levels out of 1.3e5
    np.testing.assert_allclose(ink.sum(), math.pi * r * r * (light - dark), rtol=1e-10, atol=0)
    # The centroid of the pixel-integrated image differs from the true one by aliasing only: the sawtooth
    # x - round(x) weighted by the image, <= sum_k |F(k)| / (pi k M), with the blurred disc's Fourier
    # transform |F(1)| / M = |2 J1(2 pi R) / (2 pi R)| exp(-2 pi^2 s^2) <= 1.7e-3 * 3.3e-6: ~2e-9 px here
    # (for s = 0 it would be ~5e-4 px - exact rendering, but not a bias-free centroid).
    np.testing.assert_allclose(_centroid(ink), center, rtol=0, atol=1e-6)
    np.testing.assert_allclose(sc.target_xy_px()[0], center, rtol=0, atol=0)


def test_bright_disc_and_zero_blur_mass():
    # dark > light: a bright disc; no blur: the exact area
    tg = CircleTarget((30.21, 28.93), diameter_px=17.3, dark=240.0, light=40.0)
    sc = Scene((60, 60), (tg,), n_frames=1, background=40.0, blur_sigma_px=0.0, noise_sigma=0.0, bit_depth=0)
    img = sc.render(0)
    assert img.max() == 240.0 and img.min() == 40.0
    np.testing.assert_allclose((img - 40.0).sum(), math.pi * 8.65 ** 2 * 200.0, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------------------------------- in a Scene

def _moving_scene(**kw) -> tuple[Scene, np.ndarray]:
    c = (40.37, 35.81)
    traj = sinusoid((0.37, 0.23), (2.0, 3.1), (0.0, 0.5))
    tg = CircleTarget(c, diameter_px=24.0, dark=40.0, light=210.0, trajectory=traj, name="disc1")
    base = dict(n_frames=8, fps_hz=20.0, background=210.0, blur_sigma_px=0.9, noise_sigma=0.0, bit_depth=0)
    base.update(kw)
    sc = Scene((72, 80), (tg,), **base)
    t = np.arange(8) / 20.0
    # the documented trajectory, evaluated here: A sin(2 pi f t + phase) per axis
    truth = np.array(c) + np.c_[0.37 * np.sin(2 * np.pi * 2.0 * t), 0.23 * np.sin(2 * np.pi * 3.1 * t + 0.5)]
    return sc, truth


def test_moving_circle_target_position_and_rendered_centroids():
    sc, truth = _moving_scene()
    np.testing.assert_allclose(sc.target_xy_px(), truth, rtol=0, atol=1e-12)  # same formula, float rounding
    np.testing.assert_allclose(sc.points_xy_px()[:, 0, :], truth, rtol=0, atol=1e-12)
    assert sc.points_xy_px().shape == (8, 1, 2)
    for k in range(sc.n_frames):
        # aliasing bound of the centroid as above, with s = 0.9 and R = 12: < 1e-9 px
        np.testing.assert_allclose(_centroid(210.0 - sc.render(k)), truth[k], rtol=0, atol=1e-6)


def test_moving_circle_target_with_camera_shake():
    shake = lambda t: np.c_[0.11 * np.asarray(t), -0.07 * np.ones(np.size(t))]  # noqa: E731
    sc, truth = _moving_scene(camera_shake=shake)
    t = sc.t_s
    want = truth + np.c_[0.11 * t, -0.07 * np.ones(8)]
    np.testing.assert_allclose(sc.target_xy_px(), want, rtol=0, atol=1e-12)
    for k in (0, 5):
        np.testing.assert_allclose(_centroid(210.0 - sc.render(k)), want[k], rtol=0, atol=1e-6)


def test_noise_and_quantisation_as_for_checkerboards():
    sc, _ = _moving_scene(noise_sigma=2.0, bit_depth=8, seed=7,
                          illumination=lambda t: (np.full(np.size(t), 0.9), np.full(np.size(t), 5.0)))
    resid = []
    for k in (0, 3):
        img = sc.render(k)
        assert img.dtype == np.uint8
        clean = 0.9 * sc.render_clean(k) + 5.0
        # the documented pipeline: gain/offset, Gaussian noise from default_rng([seed, k]), round, clip
        want = np.clip(np.rint(clean + np.random.default_rng([7, k]).normal(0.0, 2.0, clean.shape)), 0, 255)
        np.testing.assert_array_equal(img, want.astype(np.uint8))
        resid.append(img - clean)
    # residual variance = noise + quantisation (1/12): 11520 samples estimate the std to ~0.7 %
    np.testing.assert_allclose(np.std(resid), math.sqrt(4.0 + 1.0 / 12.0), rtol=0.03)
    np.testing.assert_array_equal(sc.render(3), sc.render(3))  # frame k on its own is reproducible


def test_plate_hides_the_background_texture_and_has_the_light_level():
    tex = (Rectangle(-5.0, -5.0, 100.0, 100.0, 40.0),)  # texture over the whole frame
    tg = CircleTarget((40.3, 35.6), diameter_px=20.0, dark=30.0, light=220.0, plate_px=30.0)
    sc = Scene((72, 80), (tg,), n_frames=1, background=100.0, background_rects=tex, blur_sigma_px=0.0,
               noise_sigma=0.0, bit_depth=0)
    img = sc.render(0)
    # exact levels (sums of O(100) values, 1e-12): texture outside the plate, plate, disc
    assert abs(img[5, 5] - 140.0) < 1e-12
    assert abs(img[35, 53] - 220.0) < 1e-12  # 12.7 px right of the centre: on the plate (half side 15), off the disc
    assert abs(img[35, 40] - 30.0) < 1e-12
    # plate area (30 x 30 at 220 instead of 140) and disc area (pi 10^2 at 30 instead of 220)
    want = 140.0 * 72 * 80 + 80.0 * 900.0 - 190.0 * math.pi * 100.0
    np.testing.assert_allclose(img.sum(), want, rtol=1e-13, atol=0)


def test_write_ground_truth_for_a_circle_target(tmp_path):
    sc, truth = _moving_scene()
    p = write_ground_truth(sc, tmp_path / "truth.csv", mm_per_px=0.5)
    rows = list(csv.DictReader(p.open()))
    assert len(rows) == 8 and {r["target"] for r in rows} == {"disc1"}
    xy = np.array([[float(r["x_px"]), float(r["y_px"])] for r in rows])
    dxy = np.array([[float(r["dx_px"]), float(r["dy_px"])] for r in rows])
    np.testing.assert_allclose(xy, truth, rtol=0, atol=1e-12)  # written with repr: reads back exactly
    np.testing.assert_allclose(dxy, truth - truth[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose([float(r["dy_mm"]) for r in rows], 0.5 * (truth[:, 1] - truth[0, 1]), atol=1e-12)


def test_circle_target_validation():
    from optivib import OptivibError

    with pytest.raises(OptivibError, match="diameter_px"):
        CircleTarget((1.0, 1.0), diameter_px=0.0)
    with pytest.raises(OptivibError, match="plate_px"):
        CircleTarget((1.0, 1.0), diameter_px=10.0, plate_px=8.0)


# ------------------------------------------------------------------------------------------------------ CRLB

def _gl(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return x / 2, w / 2


def test_crlb_of_a_disc_equals_fisher_information_from_the_analytic_gradient():
    cx, cy, d, s, dark, light, sigma = 20.37, 19.71, 16.0, 0.8, 30.0, 220.0, 2.0
    r = d / 2
    sc = Scene((40, 40), (CircleTarget((cx, cy), diameter_px=d, dark=dark, light=light),), n_frames=1,
               background=light, blur_sigma_px=s, noise_sigma=sigma, bit_depth=0)
    got = crlb_translation(sc)

    # Independent model: value = light + c * int_pixel f, with f(x, y) = P(|Z| <= R) (chndtr); the derivative
    # in the centre x0 is -c * int over the pixel of df/dx = -c * int_{y0}^{y1} [f(x1, y) - f(x0, y)] dy
    # (fundamental theorem), a 1-D integral along the pixel's right and left edges; 24-node Gauss-Legendre
    # is exact to ~1e-16 for s = 0.8 on unit intervals.
    c = dark - light
    x, w = _gl(24)
    ii, jj = np.mgrid[0:40, 0:40]
    ii, jj = ii.ravel().astype(float), jj.ravel().astype(float)

    def f(px, py):
        return chndtr((r / s) ** 2, 2.0, ((px - cx) ** 2 + (py - cy) ** 2) / s ** 2)

    ys = ii[:, None] + x  # (n, 24) nodes along a vertical edge
    xs = jj[:, None] + x
    Ix = -c * ((f(jj[:, None] + 0.5, ys) - f(jj[:, None] - 0.5, ys)) @ w)
    Iy = -c * ((f(xs, ii[:, None] + 0.5) - f(xs, ii[:, None] - 0.5)) @ w)
    I = light + c * np.einsum("pab,a,b->p", f(xs[:, None, :], ys[:, :, None]), w, w)
    J = np.stack([Ix, Iy, I, np.ones_like(I)], axis=1)
    want = []
    for a in range(2):
        others = np.delete(J, a, axis=1)
        res = J[:, a] - others @ np.linalg.lstsq(others, J[:, a], rcond=None)[0]
        want.append(sigma / math.sqrt(res @ res))
    # crlb_translation differentiates the renderer by central differences with a 1e-3 px half-step:
    # relative truncation ~h^2 / (6 s_eff^2) ~ 2e-7 (s_eff^2 = s^2 + 1/12); the renderer's error (~1e-11 of
    # the contrast, 2e-9 grey levels) moves the differences by < 2e-9 / h = 2e-6 grey levels/px against
    # gradients of ~100 (2e-8 relative).  1e-5 is a 50x margin; the required agreement is 1 %.
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=0)
    # magnitude check against the straight-edge approximation sigma * sqrt(2 sqrt(pi) s_eff / (pi R c^2))
    # (a Gaussian edge profile of width s_eff along the circle, x-information weighted by cos^2): it
    # neglects the curvature (s/R)^2 ~ 1 % and the pixel box's non-Gaussian shape; 2 % holds
    approx = sigma * math.sqrt(2 * math.sqrt(math.pi) * math.sqrt(s * s + 1 / 12) / (math.pi * r * c * c))
    np.testing.assert_allclose(got, approx, rtol=0.02)
