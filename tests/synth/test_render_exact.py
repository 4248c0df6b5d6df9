"""The renderer is exact: brute-force supersampling, conservation of the integral, blur by quadrature.

Oracles are independent of the renderer's closed form: the continuous scene
is evaluated point by point from the documented target geometry (board
centred on the centroid of its inner corners, top-left square dark, light
quiet zone), and the blur by numerical quadrature of the Gaussian.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from optivib.synth import CheckerboardTarget, Rectangle, Scene, pixel_profile

M = 64  # supersampling per pixel and axis


def _boxes(scene: Scene, k: int) -> list[tuple[float, float, float, float, str, float]]:
    """The scene at frame ``k`` as ``(x0, x1, y0, y1, kind, level)`` boxes, from the documented geometry.

    ``kind`` is ``"add"`` for background texture (``level`` is added) or
    ``"paint"`` for the marker (the box is painted with grey ``level``:
    first the light board with its quiet zone, then the dark squares).
    """
    t = np.array([k / scene.fps_hz])
    shake = scene.shake_xy_px(t)[0]
    out = [(r.x0 + shake[0], r.x1 + shake[0], r.y0 + shake[1], r.y1 + shake[1], "add", r.value)
           for r in scene.background_rects]
    for tg in scene.targets:
        d = np.asarray(tg.trajectory(t), float)[0] + shake
        cx, cy = tg.center_xy_px[0] + d[0], tg.center_xy_px[1] + d[1]
        nc, nr = tg.squares
        s = tg.square_px
        q = tg.quiet_zone_squares * s
        left, top = cx - nc * s / 2, cy - nr * s / 2
        out.append((left - q, left + nc * s + q, top - q, top + nr * s + q, "paint", tg.light))
        for r in range(nr):
            for c in range(nc):
                if (r + c) % 2 == 0:  # top-left square dark
                    out.append((left + c * s, left + (c + 1) * s, top + r * s, top + (r + 1) * s, "paint", tg.dark))
    return out


def _steps(scene: Scene, k: int) -> list[tuple[float, float, float, float, float]]:
    """The same boxes with the grey-level step across their edges (texture and marker do not overlap)."""
    out = []
    light = scene.targets[0].light
    for x0, x1, y0, y1, kind, level in _boxes(scene, k):
        if kind == "add":
            out.append((x0, x1, y0, y1, level))
        elif level == light:
            out.append((x0, x1, y0, y1, level - scene.background))
        else:
            out.append((x0, x1, y0, y1, level - light))
    return out


def _supersample(scene: Scene, k: int) -> np.ndarray:
    """Pixel means of the blur-free continuous scene sampled at M x M points per pixel."""
    h, w = scene.image_shape
    # sample points: pixel j covers [j - 1/2, j + 1/2]; midpoints of M sub-intervals
    xs = (np.arange(w * M) + 0.5) / M - 0.5
    ys = (np.arange(h * M) + 0.5) / M - 0.5
    f = np.full((h * M, w * M), float(scene.background))
    for x0, x1, y0, y1, kind, level in _boxes(scene, k):
        mask = ((ys >= y0) & (ys < y1))[:, None] & ((xs >= x0) & (xs < x1))[None, :]
        if kind == "paint":
            f[mask] = level
        else:
            f[mask] += level
    return f.reshape(h, M, w, M).mean(axis=(1, 3))


def _supersampling_bound(scene: Scene, k: int) -> np.ndarray:
    """Largest possible |supersampled - exact| per pixel, grey levels.

    Along one axis, M midpoints estimate the covered fraction of a pixel
    with an error of at most 1/(2M) for every interval end inside the pixel
    (the count of midpoints between an end and a pixel boundary is off by
    at most 1/2).  For a box covering ``fx * fy`` of a pixel the error is
    ``|fx fy - fx' fy'| <= |fx - fx'| fy + fx' |fy - fy'|``, at most the
    sum of the two axis errors where the box overlaps the pixel, times the
    grey-level step across the box's edge.
    """
    h, w = scene.image_shape
    jc, ic = np.arange(w), np.arange(h)
    bound = np.zeros((h, w))
    for x0, x1, y0, y1, step in _steps(scene, k):
        nx = ((x0 > jc - 0.5) & (x0 < jc + 0.5)).astype(float) + ((x1 > jc - 0.5) & (x1 < jc + 0.5))
        ny = ((y0 > ic - 0.5) & (y0 < ic + 0.5)).astype(float) + ((y1 > ic - 0.5) & (y1 < ic + 0.5))
        ox = (x1 > jc - 0.5) & (x0 < jc + 0.5)
        oy = (y1 > ic - 0.5) & (y0 < ic + 0.5)
        bound += abs(step) * (np.outer(oy, nx) + np.outer(ny, ox)) / (2 * M)
    return bound


def _scene(blur: float, traj=None, **kw) -> Scene:
    tg = CheckerboardTarget(center_xy_px=(17.23, 14.61), squares=(4, 3), square_px=4.37, dark=25.0, light=215.0,
                            quiet_zone_squares=0.8,
                            trajectory=traj or (lambda t: np.tile([0.311, -0.147], (len(t), 1))))
    return Scene(image_shape=(30, 36), targets=(tg,), n_frames=3, fps_hz=10.0, background=105.0,
                 background_rects=(Rectangle(x0=1.3, y0=6.9, x1=2.7, y1=27.2, value=40.0),),
                 blur_sigma_px=blur, noise_sigma=0.0,
                 bit_depth=0, **kw)


@pytest.mark.parametrize("k", [0, 2])
def test_blur_free_render_equals_64x64_supersampling(k):
    sc = _scene(0.0, camera_shake=lambda t: np.c_[0.07 * np.asarray(t) * 10, -0.05 * np.asarray(t) * 10])
    img = sc.render(k)
    ss = _supersample(sc, k)
    bound = _supersampling_bound(sc, k)
    err = np.abs(img - ss)
    # the bound is at most 2 * 190 / 128 ~ 3 grey levels at a corner pixel and 0 away from edges
    assert np.all(err <= bound + 1e-9), float(np.max(err - bound))
    # away from edges the two agree to rounding: the renderer has no supersampling or warping error
    assert np.all(err[bound == 0] < 1e-9)
    # and edges exist (the test is not vacuous): many pixels are partly covered
    assert np.count_nonzero(bound) > 100


def test_supersampling_oracle_detects_a_small_misplacement():
    # Guard that the oracle can fail: the same scene rendered 0.05 px off is caught.
    sc = _scene(0.0)
    off = _scene(0.0, traj=lambda t: np.tile([0.311 + 0.05, -0.147], (len(t), 1)))
    err = np.abs(off.render(0) - _supersample(sc, 0))
    assert np.any(err > _supersampling_bound(sc, 0) + 1e-9)


@pytest.mark.parametrize("blur", [0.0, 0.8])
def test_integral_is_conserved_under_subpixel_shift(blur):
    # Sum over pixels = integral of the scene (area averages tile the plane; a
    # blur kernel of unit mass moves no grey level out while the blurred target
    # stays 6 sigma inside the frame).  Exact up to float rounding.
    rng = np.random.default_rng(1)
    tg0 = CheckerboardTarget(center_xy_px=(32.0, 30.0), squares=(4, 4), square_px=6.3, dark=30, light=220)
    s, q = tg0.square_px, tg0.quiet_zone_squares * tg0.square_px
    bg = 110.0
    area_board = (4 * s + 2 * q) ** 2
    expected = bg * 64 * 64 + (220 - bg) * area_board + (30 - 220) * 8 * s * s
    for shift in rng.uniform(-0.5, 0.5, size=(6, 2)):
        tg = CheckerboardTarget(center_xy_px=(32.0, 30.0), squares=(4, 4), square_px=6.3, dark=30, light=220,
                                trajectory=lambda t, d=shift: np.tile(d, (len(t), 1)))
        sc = Scene((64, 64), (tg,), n_frames=1, background=bg, blur_sigma_px=blur, noise_sigma=0.0, bit_depth=0)
        img = sc.render(0)
        np.testing.assert_allclose(img.sum(), expected, rtol=1e-12, atol=0)
        np.testing.assert_allclose(img.mean(), expected / 64 ** 2, rtol=1e-12, atol=0)


def _profile_by_quadrature(j: int, a: float, b: float, s: float) -> float:
    """int_{j-1/2}^{j+1/2} int_a^b phi((x - u) / s) / s du dx, by nested adaptive quadrature."""
    c = 1.0 / (s * math.sqrt(2.0 * math.pi))  # the Gaussian density in plain floats (scipy.stats' pdf: 50x slower)
    val, _ = integrate.dblquad(lambda u, x: c * math.exp(-0.5 * ((x - u) / s) ** 2), j - 0.5, j + 0.5, a, b,
                               epsabs=1e-13, epsrel=1e-12)
    return val


@pytest.mark.parametrize("s", [0.35, 0.8, 2.0])
def test_blurred_pixel_profile_equals_numerical_convolution(s):
    a, b = 3.27, 9.61
    j = np.arange(-2, 15)
    got = pixel_profile(j, a, b, s)
    want = np.array([_profile_by_quadrature(int(jj), a, b, s) for jj in j])
    # dblquad converges to ~1e-12; the closed form is exact
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_blurred_scene_pixels_equal_numerical_convolution():
    # The blurred scene is the sharp one convolved with a separable Gaussian, so a
    # box contributes (level step) * (x quadrature) * (y quadrature); summed over
    # the boxes of the documented geometry, at pixels near edges and corners.
    s = 0.8
    sc = _scene(s)
    img = sc.render(1)
    below = _steps(sc, 1)
    for i, jx in [(5, 7), (6, 8), (14, 17), (9, 3), (20, 28), (2, 2)]:
        near = [b for b in below  # boxes farther than 8 sigma contribute < 1e-15
                if b[0] - 8 * s < jx + 0.5 and b[1] + 8 * s > jx - 0.5
                and b[2] - 8 * s < i + 0.5 and b[3] + 8 * s > i - 0.5]
        want = sc.background + sum(v * _profile_by_quadrature(jx, x0, x1, s) * _profile_by_quadrature(i, y0, y1, s)
                                   for x0, x1, y0, y1, v in near)
        assert abs(img[i, jx] - want) < 1e-8, (i, jx, img[i, jx], want)


def test_zero_blur_is_the_limit_of_small_blur():
    j = np.arange(-1, 6)
    np.testing.assert_allclose(pixel_profile(j, 0.3, 3.8, 1e-6), pixel_profile(j, 0.3, 3.8, 0.0), atol=1e-9)
    np.testing.assert_allclose(pixel_profile(j, 0.3, 3.8, 0.0), [0, 0.2, 1, 1, 1, 0.3, 0], atol=1e-12)


def test_target_plate_hides_the_background_texture():
    """Background rectangles under a target's plate are cut out exactly (occlusion, not transparency)."""
    rects = tuple(Rectangle(x, y, x + 9.5, y + 7.25, v) for x, y, v in
                  [(3.3, 4.1, 40.0), (30.2, 25.7, -35.0), (52.6, 48.9, 25.0), (70.0, 10.0, 30.0)])
    tg = CheckerboardTarget((50.4, 45.2), square_px=10.0, quiet_zone_squares=1.0,
                            trajectory=lambda t: np.tile([[0.37, -0.21]], (np.size(t), 1)))
    sc = Scene((100, 100), (tg,), n_frames=1, background=100.0, background_rects=rects, blur_sigma_px=0.0,
               noise_sigma=0.0, bit_depth=0)
    img = sc.render_clean(0)
    # inside the quiet zone (1 square wide around a 40 px board) the plate is uniformly light
    x0, x1 = 50.4 + 0.37 - 30.0, 50.4 + 0.37 - 20.0
    y0, y1 = 45.2 - 0.21 - 30.0, 45.2 - 0.21 + 30.0
    cols = np.arange(int(np.ceil(x0 + 0.5)), int(np.floor(x1 - 0.5)) + 1)
    rows = np.arange(int(np.ceil(y0 + 0.5)), int(np.floor(y1 - 0.5)) + 1)
    np.testing.assert_allclose(img[np.ix_(rows, cols)], tg.light, atol=1e-12)
    # and the texture outside the plate is untouched
    assert img[6, 6] == pytest.approx(140.0)
