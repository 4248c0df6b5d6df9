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


# -- pixel selection ----------------------------------------------------------------------------------

def _board(square_px, n_squares=4, margin_px=12, blur_px=0.8):
    """A blurred ``n_squares`` x ``n_squares`` checkerboard (grey 60 / 180) with a flat ``margin_px`` border
    of grey 180, as a template with its spline coefficients (4 px of spline support around the window)."""
    side = n_squares * square_px + 2 * margin_px + 8
    u = np.arange(side) - 4 - margin_px + 0.5
    inside = (u >= 0) & (u < n_squares * square_px)
    q = np.floor(u / square_px).astype(int)
    dark = (inside[:, None] & inside[None, :]) & ((q[:, None] + q[None, :]) % 2 == 0)
    T = ndimage.gaussian_filter(np.where(dark, 60.0, 180.0), blur_px)
    return T, spline_coefficients(T, dtype=np.float64), side - 8


def _crb_trace(V, Vx, Vy, idx=None):
    J = np.stack([Vx.ravel(), Vy.ravel(), V.ravel(), np.ones(V.size)])
    J = J if idx is None else J[:, idx]
    return np.trace(np.linalg.inv(J @ J.T)[:2, :2])


@pytest.mark.parametrize("square_px", [16, 24, 40])
def test_pixel_selection_keeps_the_cramer_rao_bound_on_a_checkerboard(square_px):
    from optivib.track._register import SELECT_MAX_CRB_RATIO, select_pixels
    from optivib.track._spline import sample_windows

    _, C, n = _board(square_px)
    V, Vx, Vy = (a[0] for a in sample_windows(C, np.array([4.0]), np.array([4.0]), (n, n)))
    idx = select_pixels(V, Vx, Vy)
    assert idx is not None
    # flat squares and margins carry no information: well under half the window is used ...
    assert idx.size < 0.5 * n * n
    # ... and the translation's bound (recomputed here) is within 1 % of the whole window's, also
    # half a pixel off the grid where the selection was made
    assert _crb_trace(V, Vx, Vy, idx) <= SELECT_MAX_CRB_RATIO * _crb_trace(V, Vx, Vy)
    V, Vx, Vy = (a[0] for a in sample_windows(C, np.array([4.5]), np.array([3.5]), (n, n)))
    assert _crb_trace(V, Vx, Vy, idx) <= 1.02 * _crb_trace(V, Vx, Vy)


def test_pixel_selection_cost_grows_with_edge_length_not_area():
    from optivib.track._register import select_pixels
    from optivib.track._spline import sample_windows

    counts = {}
    for sq in (20, 40):
        _, C, n = _board(sq, margin_px=sq // 2)
        V, Vx, Vy = (a[0] for a in sample_windows(C, np.array([4.0]), np.array([4.0]), (n, n)))
        counts[sq] = select_pixels(V, Vx, Vy).size
    # twice the square size: four times the area, about twice the edge length (the blurred edges'
    # width is fixed); 2.5 leaves room for the corners' extra pixels
    assert counts[40] <= 2.5 * counts[20], counts


def test_a_texture_informative_everywhere_keeps_its_whole_window():
    from optivib.track._register import select_pixels
    from optivib.track._spline import sample_windows

    C = spline_coefficients(_texture(3), dtype=np.float64)
    V, Vx, Vy = (a[0] for a in sample_windows(C, np.array([20.0]), np.array([20.0]), (S, S)))
    assert select_pixels(V, Vx, Vy) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_registration_on_selected_pixels_equals_a_least_squares_fit_on_them(seed):
    T, C, n = _board(24, margin_px=10)
    H_, W_ = T.shape
    ky = np.fft.fftfreq(H_)[:, None]
    kx = np.fft.fftfreq(W_)[None, :]
    ws = WindowSet(C, np.zeros(2), np.array([4]), np.array([4]), (n - 8, n - 8))  # 4 px inside the border
    cache = PhaseCache()
    idx = cache.selection(ws)[0]
    assert idx is not None
    h, w = ws.shape
    ii, jj = np.divmod(idx, w)
    rng = np.random.default_rng(seed)
    for dx, dy in rng.uniform(-2.0, 2.0, (3, 2)):
        # the board moved by an exact sub-pixel shift (band-limited enough after the blur), noise 2 grey levels
        moved = np.real(np.fft.ifft2(np.fft.fft2(T) * np.exp(-2j * np.pi * (kx * dx + ky * dy))))
        frame = 1.1 * moved - 5.0 + rng.normal(0.0, 2.0, T.shape)
        start = np.array([dx, dy]) + rng.uniform(-0.3, 0.3, 2)
        rr = register_windows(frame, ws, start, cache=cache, tol_px=1e-7, max_iter=50)
        assert rr.converged[0] and rr.inside[0]
        fx, fy = rr.window_xy_px[0]
        data = frame[fy + ii, fx + jj]

        def resid(q):
            px, py, a, b = q
            return data - (a * ndimage.map_coordinates(C, [fy - py + ii, fx - px + jj], order=ORDER,
                                                       prefilter=False) + b)

        ref = least_squares(resid, [start[0], start[1], 1.0, 0.0], x_scale=[0.1, 0.1, 0.01, 1.0], xtol=1e-12).x
        sigma = np.sqrt(np.diag(rr.cov_px2[0]))
        # the Jacobian is the phase cell's (<= 0.075 px from the solution): the solution differs from the
        # exact least-squares one by about the relative change of the gradient over that distance, here
        # ~0.075 px / the 0.8 px edge blur ~ 0.1 sigma (0.14 sigma measured, the same on the whole window)
        assert np.all(np.abs(rr.p_xy_px[0] - ref[:2]) < 0.25 * sigma), (rr.p_xy_px[0], ref, sigma)
        assert abs(rr.gain[0] - ref[2]) < 1e-3 and abs(rr.offset[0] - ref[3]) < 0.2
        # the residual and the covariance are those of the selected pixels: sigma from 2 grey levels
        assert 1.6 < rr.residual_sigma[0] < 2.4
        assert np.all(np.abs(rr.p_xy_px[0] - [dx, dy]) < 5 * sigma)
