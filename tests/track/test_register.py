"""Window registration (:func:`optivib.track._register.register_windows`) against an independent fit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.optimize import least_squares

from optivib.track._register import PhaseCache, WindowSet, register_windows
from optivib.track._spline import ORDER, spline_coefficients

H = W = 64
S = 21


def _texture(seed):
    rng = np.random.default_rng([seed, 77])
    return 128.0 + 40.0 * ndimage.gaussian_filter(rng.standard_normal((H, W)), 1.6) / 0.18


def _shifted(img, dx, dy):
    """``img`` moved by ``(dx, dy)`` px: exact for the band-limited texture (Fourier phase ramp)."""
    ky = np.fft.fftfreq(H)[:, None]
    kx = np.fft.fftfreq(W)[None, :]
    return np.real(np.fft.ifft2(np.fft.fft2(img) * np.exp(-2j * np.pi * (kx * dx + ky * dy))))


def _reference_fit(C, frame, ix, iy, p0):
    """The same model on the same frame pixels (window at ``ix, iy``), fitted by scipy's least squares on
    scipy's own spline evaluation."""
    jj, ii = np.meshgrid(np.arange(S), np.arange(S))
    data = frame[iy:iy + S, ix:ix + S].ravel()

    def resid(q):
        px, py, a, b = q
        return data - (a * ndimage.map_coordinates(C, [iy - py + ii, ix - px + jj], order=ORDER,
                                                   prefilter=False).ravel() + b)

    return least_squares(resid, [p0[0], p0[1], 1.0, 0.0], x_scale=[0.1, 0.1, 0.01, 1.0], xtol=1e-12).x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_translation_gain_offset_equal_an_independent_least_squares_fit(seed):
    T = _texture(seed)
    C = spline_coefficients(T, dtype=np.float64)
    rng = np.random.default_rng(seed)
    shifts = rng.uniform(-2.5, 2.5, (3, 2))
    x0 = np.array([12, 30, 24])
    y0 = np.array([14, 20, 33])
    ws = WindowSet(C, np.zeros(2), x0, y0, (S, S))
    cache = PhaseCache()
    for dx, dy in shifts:
        frame = 0.9 * _shifted(T, dx, dy) + 7.0 + rng.normal(0.0, 1.0, (H, W))
        start = np.array([dx, dy]) + rng.uniform(-0.4, 0.4, 2)
        rr = register_windows(frame, ws, start, cache=cache)
        assert rr.converged.all() and rr.inside.all()
        for k in range(3):
            ref = _reference_fit(C, frame, *rr.window_xy_px[k], start)
            sigma = np.sqrt(np.diag(rr.cov_px2[k]))
            # the Jacobian is taken at the phase cell's centre (<= 0.075 px from the solution): the
            # solution differs from the exact least-squares one by a small fraction of sigma
            assert np.all(np.abs(rr.p_xy_px[k] - ref[:2]) < 0.1 * sigma), (rr.p_xy_px[k], ref, sigma)
            assert abs(rr.gain[k] - ref[2]) < 1e-3 and abs(rr.offset[k] - ref[3]) < 0.2
            # and both find the true motion within the noise
            assert np.all(np.abs(rr.p_xy_px[k] - [dx, dy]) < 5 * sigma)
            # sigma from the residual: noise 1 grey level over the window's gradients
            assert 0.5 < rr.residual_sigma[k] < 1.5


def test_phase_cells_are_computed_once():
    T = _texture(4)
    ws = WindowSet(spline_coefficients(T), np.zeros(2), np.array([20]), np.array([20]), (S, S))
    cache = PhaseCache()
    cache.fill(ws)
    n = len(cache)
    assert n == 169  # 13 x 13 cells of 0.1 px cover the 0.6 px either side of the window's position
    rng = np.random.default_rng(5)
    for d in rng.uniform(-3, 3, (20, 2)):
        register_windows(_shifted(T, *d) + rng.normal(0, 1, (H, W)), ws, d + 0.2, cache=cache)
    assert len(cache) == n  # every later frame found its Jacobians there


@pytest.mark.parametrize("d", [(0.5, 0.0), (-1.5, 0.5), (0.4999, -2.5001)])
def test_a_shift_on_the_half_pixel_boundary_converges(d):
    """The window keeps its pixels while the estimate stays within 0.6 px of them: no switching between
    two pixel sets at every step (which used to end as not converged)."""
    T = _texture(6)
    ws = WindowSet(spline_coefficients(T), np.zeros(2), np.array([15, 28]), np.array([18, 26]), (S, S))
    rng = np.random.default_rng(7)
    for _ in range(10):
        rr = register_windows(_shifted(T, *d) + rng.normal(0, 1, (H, W)), ws, np.array(d) + rng.uniform(-0.3, 0.3, 2))
        assert rr.converged.all()
        assert np.all(np.abs(rr.p_xy_px - d) < 5 * np.sqrt(np.diagonal(rr.cov_px2, axis1=1, axis2=2)))
