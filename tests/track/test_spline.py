"""The tracker's separable B-spline sampler against scipy.ndimage and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from optivib.track._spline import ORDER, bspline_weights, sample_windows, spline_coefficients


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    return ndimage.gaussian_filter(rng.random((40, 50)) * 200.0, 1.0)


@pytest.mark.parametrize("x0,y0", [(3.3, 4.25), (5.0, 6.9), (2.5, 3.0)])
def test_values_match_map_coordinates(image, x0, y0):
    C = spline_coefficients(image, dtype=np.float64)
    V = sample_windows(C, np.array([x0]), np.array([y0]), (20, 25), derivatives=False)[0]
    yy, xx = np.mgrid[0:20, 0:25]
    ref = ndimage.map_coordinates(image, [yy + y0, xx + x0], order=ORDER, mode="mirror")
    np.testing.assert_allclose(V, ref, atol=1e-10)  # same interpolant: equal to rounding


def test_batch_equals_single_and_derivatives_are_exact(image):
    C = spline_coefficients(image, dtype=np.float64)
    xs, ys = np.array([3.3, 7.75]), np.array([4.25, 2.6])
    V, Vx, Vy = sample_windows(C, xs, ys, (15, 12))
    h = 1e-5
    for k in range(2):
        one = sample_windows(C, xs[k:k + 1], ys[k:k + 1], (15, 12))
        for a, b in zip(one, (V, Vx, Vy)):
            np.testing.assert_allclose(a[0], b[k], atol=1e-10)
        dx = (sample_windows(C, xs[k:k + 1] + h, ys[k:k + 1], (15, 12), False)
              - sample_windows(C, xs[k:k + 1] - h, ys[k:k + 1], (15, 12), False))[0] / (2 * h)
        dy = (sample_windows(C, xs[k:k + 1], ys[k:k + 1] + h, (15, 12), False)
              - sample_windows(C, xs[k:k + 1], ys[k:k + 1] - h, (15, 12), False))[0] / (2 * h)
        # central differences of a smooth polynomial piece: error ~ h^2 * f''' ~ 1e-8
        np.testing.assert_allclose(Vx[k], dx, atol=1e-5)
        np.testing.assert_allclose(Vy[k], dy, atol=1e-5)


@pytest.mark.parametrize("order", [3, 5])
def test_weights_partition_of_unity(order):
    t = np.linspace(0, 0.999, 17)
    w, dw = bspline_weights(t, order)
    np.testing.assert_allclose(w.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(dw.sum(axis=-1), 0.0, atol=1e-12)
    # the weights reproduce linear functions: sum_m w_m * m = t (centred B-splines)
    lo = (order - 1) // 2
    np.testing.assert_allclose((w * np.arange(-lo, order + 1 - lo)).sum(axis=-1), t, atol=1e-12)


def test_support_outside_is_refused(image):
    C = spline_coefficients(image)
    with pytest.raises(IndexError):
        sample_windows(C, np.array([0.5]), np.array([5.0]), (10, 10))


@pytest.mark.parametrize("order", [3, 5, 7])
def test_weights_equal_the_truncated_power_form(order):
    """The polynomial evaluation equals the B-spline's definition, term by term."""
    from math import comb, factorial

    t = np.linspace(0, 0.999, 29)
    lo = (order - 1) // 2
    x = t[:, None] - np.arange(-lo, order + 1 - lo)
    w = np.zeros(x.shape)
    dw = np.zeros(x.shape)
    for j in range(order + 2):
        z = np.maximum(x + (order + 1) / 2.0 - j, 0.0)
        w += (-1) ** j * comb(order + 1, j) * z ** order / factorial(order)
        dw += (-1) ** j * comb(order + 1, j) * z ** (order - 1) / factorial(order - 1)
    w_new, dw_new = bspline_weights(t, order)
    # both forms cancel large terms: rounding ~ 1e-16 * (n+1)^n / n! ~ 3e-13 at order 7, a difference of
    # method would be ~1e-3
    np.testing.assert_allclose(w_new, w, atol=1e-12)
    np.testing.assert_allclose(dw_new, dw, atol=1e-12)
