"""Ellipse fits: Halir-Flusser direct fit, exact point-ellipse distance, Gauss-Helmert adjustment.

Ground truth throughout: points generated on a known ellipse (plus Gaussian
noise of known sigma), and independent references - a dense textbook
Gauss-Helmert adjustment with complex-step derivatives, a geometric fit by
``scipy.optimize.least_squares``, scikit-image, OpenCV and brute force.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.optimize import least_squares, minimize_scalar

from optivib.detect import Ellipse, EllipseError, EllipseFit, ellipse_distance, fit_ellipse_direct, fit_ellipse_gh


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def on_ellipse(e: Ellipse, t) -> np.ndarray:
    """Points of ``e`` at the parameters ``t`` (independent of ``Ellipse.points``)."""
    t = np.asarray(t, float)
    (a, b), phi = e.semi_axes_px, e.angle_rad
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    return e.center_xy_px + np.column_stack([a * np.cos(t), b * np.sin(t)]) @ rot.T


def noisy_ellipse(rng, e: Ellipse, n: int, sigma_px: float, arc_rad: float = 2 * math.pi, start_rad=0.0):
    t = start_rad + np.sort(rng.uniform(0, arc_rad, n))
    return on_ellipse(e, t) + rng.normal(0.0, sigma_px, (n, 2))


def params(e: Ellipse) -> np.ndarray:
    return np.r_[e.center_xy_px, e.semi_axes_px, e.angle_rad]


def psi(xy, p):
    """Condition (1)-(2) of the paper; works on complex arguments (complex-step derivatives)."""
    x0, y0, a, b, phi = p
    dx, dy = xy[..., 0] - x0, xy[..., 1] - y0
    xp = np.cos(phi) * dx + np.sin(phi) * dy
    yp = -np.sin(phi) * dx + np.cos(phi) * dy
    return xp ** 2 / a ** 2 + yp ** 2 / b ** 2 - 1


def dense_gauss_helmert(pts, p0, n_iter, weights=None):
    """Textbook Gauss-Helmert (Niemeier; the paper's Section 3): the (n+5) x (n+5) system inverted per iteration.

    Observations l (2n), corrections v, conditions psi(l + v, p) = 0, linearised
    at (l + v, p):  B v + A dp + w = 0,  w = psi(l + v0, p0) + B (l - (l + v0)).
    [[B Q B^T, A], [A^T, 0]] [k; dp] = [-w; 0],  v = Q B^T k.
    Derivatives by complex step (exact to rounding, independent of the library's hand-derived ones).
    """
    pts = np.asarray(pts, float)
    n = len(pts)
    p = np.array(p0, float)
    wt = np.ones(n) if weights is None else np.asarray(weights, float)
    Q = np.diag(np.repeat(1.0 / wt, 2))               # cofactors of (x1, y1, x2, y2, ...)
    v = np.zeros((n, 2))
    h = 1e-30
    for _ in range(n_iter):
        e = pts + v
        B = np.zeros((n, 2 * n))
        for j in range(2):
            ec = e.astype(complex)
            ec[:, j] += 1j * h
            B[np.arange(n), 2 * np.arange(n) + j] = psi(ec, p).imag / h
        A = np.zeros((n, 5))
        for j in range(5):
            pc = p.astype(complex)
            pc[j] += 1j * h
            A[:, j] = psi(e, pc).imag / h
        w = psi(e, p) + B @ (pts - e).ravel()
        K = np.zeros((n + 5, n + 5))
        K[:n, :n] = B @ Q @ B.T
        K[:n, n:] = A
        K[n:, :n] = A.T
        Kinv = np.linalg.inv(K)
        sol = Kinv @ np.r_[-w, np.zeros(5)]
        k, dp = sol[:n], sol[n:]
        v = (Q @ B.T @ k).reshape(n, 2)
        p = p + dp
    vtpv = float((v.ravel() ** 2 / np.diag(Q)).sum())
    s0_2 = vtpv / (n - 5)
    return p, s0_2 * -Kinv[n:, n:], math.sqrt(s0_2), v


def geometric_fit(pts, start: Ellipse):
    """Orthogonal-distance fit: least_squares on ellipse_distance over (x0, y0, a, b, phi)."""
    def res(p):
        return ellipse_distance(pts, Ellipse(p[:2], np.abs(p[2:4]), p[4]))

    r = least_squares(res, params(start), method="lm", jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return Ellipse(r.x[:2], np.abs(r.x[2:4]), r.x[4]), r.x


def central_jacobian(fun, p, h):
    cols = []
    for j in range(len(p)):
        dp = np.zeros(len(p))
        dp[j] = h[j]
        cols.append((fun(p + dp) - fun(p - dp)) / (2 * h[j]))
    return np.column_stack(cols)


def circle_fit(pts):
    """3-parameter geometric circle fit (x0, y0, r) and its covariance s0^2 (J^T J)^-1, redundancy n - 3."""
    def res(p):
        return np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]) - p[2]

    c0 = pts.mean(axis=0)
    p0 = np.r_[c0, np.hypot(*(pts - c0).T).mean()]
    r = least_squares(res, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    d = res(r.x)
    u = (pts - r.x[:2]) / np.hypot(*(pts - r.x[:2]).T)[:, None]
    J = np.column_stack([-u, -np.ones(len(pts))])          # analytic d(res)/d(x0, y0, r)
    s0_2 = (d @ d) / (len(pts) - 3)
    return r.x, s0_2 * np.linalg.inv(J.T @ J), d


# ---------------------------------------------------------------------------
# Ellipse
# ---------------------------------------------------------------------------

def test_ellipse_conic_points_and_normalisation():
    e = Ellipse((120.5, 64.25), (31.0, 17.5), 2.2)
    pts = e.points(37)
    k = e.conic()
    # conic of the points: |A x^2 + ... + F| relative to the gradient (~ distance) vanishes to rounding
    val = k @ np.array([pts[:, 0] ** 2, pts[:, 0] * pts[:, 1], pts[:, 1] ** 2, pts[:, 0], pts[:, 1],
                        np.ones(len(pts))])
    grad = np.hypot(2 * k[0] * pts[:, 0] + k[1] * pts[:, 1] + k[3], k[1] * pts[:, 0] + 2 * k[2] * pts[:, 1] + k[4])
    # coordinates ~ 150 px, 12 terms: rounding of the conic ~ 1e-16 * 150^2 relative -> ~1e-11 px
    assert np.abs(val / grad).max() < 1e-9
    assert abs(np.linalg.norm(k) - 1) < 1e-15 and k[0] + k[2] > 0
    # points: t = 0 at the end of the a axis, uniform in t (independent formula)
    np.testing.assert_allclose(pts, on_ellipse(e, 2 * np.pi * np.arange(37) / 37), atol=1e-12)
    # round trip through the conic, with arbitrary scale and sign; rounding only (1e-12 px / rad)
    back = Ellipse.from_conic(-3.7 * k)
    np.testing.assert_allclose(params(back), params(e), atol=1e-10)
    # normalisation: a < b is swapped (angle + pi/2), angle wrapped to [0, pi)
    f = Ellipse((0.0, 0.0), (2.0, 5.0), -0.25)
    assert f.semi_axes_px.tolist() == [5.0, 2.0]
    assert f.angle_rad == pytest.approx(math.pi / 2 - 0.25, abs=1e-15)
    np.testing.assert_allclose(Ellipse((0, 0), (5.0, 2.0), f.angle_rad + 7 * math.pi).angle_rad, f.angle_rad,
                               atol=1e-14)
    # the same geometric ellipse: the same point set
    np.testing.assert_allclose(np.sort(ellipse_distance(f.points(50), Ellipse((0, 0), (2.0, 5.0), -0.25))), 0,
                               atol=1e-12)


def test_from_conic_rejects_non_ellipses():
    for k, what in [([1, 0, -1, 0, 0, -1], "hyperbola"), ([1, 0, 0, 0, -1, 0], "parabola"),
                    ([1, 0, 1, 0, 0, 1], "imaginary"), ([1, 0, 1, 0, 0, 0], "point"),
                    ([1, 2, 1, 0, 0, -1], "line pair"), ([0] * 6, "zero"), ([1, 0, 1, 0, 0, np.nan], "nan")]:
        with pytest.raises(EllipseError) as ei:
            Ellipse.from_conic(k)
        assert "\n" not in str(ei.value), what
    for bad in [((0, 0), (1.0, 0.0), 0.0), ((0, 0), (1.0, -1.0), 0.0), ((np.nan, 0), (2.0, 1.0), 0.0)]:
        with pytest.raises(EllipseError):
            Ellipse(*bad)


# ---------------------------------------------------------------------------
# distance
# ---------------------------------------------------------------------------

def brute_force_distance(p, e: Ellipse, n_samples=4000):
    """|distance| by dense sampling of the ellipse + bounded Brent refinement around the best sample."""
    t = np.linspace(0, 2 * np.pi, n_samples, endpoint=False)
    curve = on_ellipse(e, t)
    out = []
    for q in p:
        d2 = ((curve - q) ** 2).sum(axis=1)
        cands = []
        for i in np.argsort(d2)[:4]:            # a point near the centre has two symmetric minima
            # offset tau from the sample: Brent's tolerance is relative to |tau| (small), not to |t|
            f = lambda tau: float(((on_ellipse(e, [t[i] + tau])[0] - q) ** 2).sum())  # noqa: E731
            dt = 2 * np.pi / n_samples
            r = minimize_scalar(f, bounds=(-1.5 * dt, 1.5 * dt), method="bounded", options={"xatol": 1e-14})
            cands.append(min(r.fun, d2[i]))
        out.append(math.sqrt(min(cands)))
    return np.array(out)


@pytest.mark.parametrize("ellipse", [Ellipse((40.0, -12.0), (25.0, 9.0), 0.7), Ellipse((3.0, 5.0), (10.0, 9.99), 2.9),
                                     Ellipse((0.0, 0.0), (8.0, 8.0), 0.0), Ellipse((0.0, 0.0), (20.0, 1.0), 0.0)])
def test_distance_against_brute_force(ellipse):
    rng = np.random.default_rng(3)
    e = ellipse
    (a, b), c = e.semi_axes_px, e.center_xy_px
    frame = lambda uv: on_frame(e, uv)  # noqa: E731
    pts = [rng.uniform(-2.5 * a, 2.5 * a, (60, 2)) + c,             # inside and outside
           frame(rng.normal(0, 1e-6 * b, (6, 2))),                   # near the centre
           frame(np.array([[0.0, 0.0]])),                            # the centre
           frame(np.column_stack([rng.uniform(-2 * a, 2 * a, 8), np.zeros(8)])),   # on the major axis
           frame(np.column_stack([np.zeros(8), rng.uniform(-2 * b, 2 * b, 8)])),   # on the minor axis
           frame(np.array([[a, 0.0], [0.0, b], [-a, 0.0], [1e-9, b], [a, 1e-9]])),  # vertices
           on_ellipse(e, rng.uniform(0, 2 * np.pi, 10)) + rng.normal(0, 1e-7, (10, 2))]  # next to the curve
    pts = np.concatenate(pts)
    d = ellipse_distance(pts, e)
    ref = brute_force_distance(pts, e)
    # brute force: Brent locates the foot point's offset to ~1e-12 rad, and the squared distance is flat
    # there: |d| to ~1e-14 px (rounding of the curve points).  The library's root is exact to rounding
    # ~1e-15 * (|p| + a).  1e-9 px leaves a wide margin, also for the points 1e-7 px from the curve
    np.testing.assert_allclose(np.abs(d), ref, rtol=0, atol=1e-9)
    # sign: positive outside, from the conic (exact for points farther than rounding from the curve)
    k = e.conic()
    q = k @ np.array([pts[:, 0] ** 2, pts[:, 0] * pts[:, 1], pts[:, 1] ** 2, pts[:, 0], pts[:, 1], np.ones(len(pts))])
    far = ref > 1e-8
    assert (np.sign(d[far]) == np.sign(q[far])).all()


def on_frame(e: Ellipse, uv):
    """Image points of ellipse-frame coordinates (u along a, v along b)."""
    phi = e.angle_rad
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    return e.center_xy_px + np.asarray(uv, float) @ rot.T


# ---------------------------------------------------------------------------
# direct fit, noise-free references
# ---------------------------------------------------------------------------

def test_noise_free_fits_match_truth_skimage_and_opencv():
    import cv2
    from skimage.measure import EllipseModel

    rng = np.random.default_rng(5)
    for e in [Ellipse((123.4, 87.6), (37.3, 21.9), 2.3), Ellipse((412.2, 301.7), (15.2, 14.1), 0.4),
              Ellipse((60.0, 70.0), (30.0, 12.0), 0.0)]:
        pts = on_ellipse(e, np.sort(rng.uniform(0, 2 * np.pi, 40)))
        # direct fit: exact on points of an ellipse, to rounding of the centred/scaled algebra (~1e-13 px)
        d = fit_ellipse_direct(pts)
        np.testing.assert_allclose(params(d), params(e), atol=1e-9)
        # GH from there: already at the solution, residuals are rounding
        g = fit_ellipse_gh(pts)
        np.testing.assert_allclose(params(g.ellipse), params(e), atol=1e-9)
        assert g.converged and g.sigma0_px < 1e-9
        # scikit-image 0.26 (from_estimate: the non-deprecated API), double precision: 1e-6 px (spec);
        # it agrees to ~1e-12
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            m = EllipseModel.from_estimate(pts)
        assert m
        sk = Ellipse(m.center, m.axis_lengths, m.theta)     # normalises a >= b, angle in [0, pi)
        np.testing.assert_allclose(params(sk)[:4], params(e)[:4], atol=1e-6)
        assert abs(sk.angle_rad - e.angle_rad) < 1e-6
        np.testing.assert_allclose(params(sk), params(d), atol=1e-6)
        # OpenCV: float32 points in, float32 RotatedRect out (full axes, angle in degrees of the first axis
        # from +x towards +y).  With u = the float32 ulp at the largest coordinate (3e-5 px at 400 px), the
        # input points are off the ellipse by <= u/2 (averaged down by the fit) and the output is rounded
        # to u/2: 2u bounds both (observed <= 0.4u).  The angle: the input rounding turns the axes by
        # ~ u / (a - b), plus float32 degrees (~3e-7 rad).
        (cx, cy), (w, h), ang = cv2.fitEllipse(pts.astype(np.float32))
        cv = Ellipse((cx, cy), (w / 2, h / 2), math.radians(ang))
        ulp = float(np.spacing(np.float32(np.abs(pts).max())))
        np.testing.assert_allclose(params(cv)[:4], params(d)[:4], atol=2 * ulp)
        assert abs(cv.angle_rad - d.angle_rad) < 2 * ulp / (e.semi_axes_px[0] - e.semi_axes_px[1]) + 1e-6


def test_direct_fit_is_exact_far_from_the_origin_and_for_five_points():
    # centring and scaling: a small ellipse at 1e5 px (unscaled x^2 terms would be ~1e10) is still exact;
    # error ~ rounding of the coordinates themselves, 1e5 * 1e-16 -> 1e-11 px, amplified by the conditioning
    e = Ellipse((1.0e5 + 0.3, 2.5e4 - 0.7), (4.0, 2.5), 1.0)
    d = fit_ellipse_direct(on_ellipse(e, np.linspace(0, 6, 12)))
    np.testing.assert_allclose(params(d), params(e), atol=1e-6)
    # 5 points in general position: the unique conic through them
    e5 = Ellipse((10.0, 20.0), (7.0, 3.0), 0.3)
    d5 = fit_ellipse_direct(on_ellipse(e5, [0.1, 1.3, 2.0, 3.9, 5.1]))
    np.testing.assert_allclose(params(d5), params(e5), atol=1e-9)


# ---------------------------------------------------------------------------
# Gauss-Helmert adjustment
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("arc", [2 * math.pi, 2 * math.pi / 3])
def test_gh_equals_dense_textbook_gauss_helmert(arc):
    rng = np.random.default_rng(11)
    e = Ellipse((150.3, 90.8), (30.0, 18.0), 0.6)
    pts = noisy_ellipse(rng, e, 60, 0.3, arc_rad=arc)
    weights = rng.uniform(0.5, 2.0, len(pts))
    for w, tol in [(None, 0.01), (weights, 1e-8)]:
        fit = fit_ellipse_gh(pts, center_tol_px=tol, weights=w)
        start = fit_ellipse_direct(pts)
        p, cov, s0, v = dense_gauss_helmert(pts, params(start), fit.n_iter, weights=w)
        assert fit.n_iter >= (1 if tol == 0.01 else 3)
        assert p[2] > p[3] > 0 and 0 <= p[4] < math.pi        # no swap/wrap: compare raw parameters
        # identical arithmetic up to rounding: both solve the same normal equations (cond ~1e4-1e6 on the
        # arc) in double precision -> ~1e-12; 1e-9 (spec)
        np.testing.assert_allclose(params(fit.ellipse), p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fit.corrections_px, v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fit.cov, cov, rtol=1e-9, atol=1e-9 * np.abs(cov).max())
        assert fit.sigma0_px == pytest.approx(s0, rel=1e-9)


def test_gh_is_the_geometric_fit_at_convergence():
    rng = np.random.default_rng(7)
    for e, sigma in [(Ellipse((200.2, 100.9), (40.0, 25.0), 1.1), 0.4),
                     (Ellipse((50.7, 60.1), (20.0, 19.98), 0.3), 0.3)]:          # b / a = 0.999
        pts = noisy_ellipse(rng, e, 120, sigma)
        fit = fit_ellipse_gh(pts, center_tol_px=1e-9, max_iter=50)
        assert fit.converged
        geo, p_geo = geometric_fit(pts, fit_ellipse_direct(pts))
        # both minimise sum d^2 at the same minimum; least_squares with central differences and
        # tolerances 1e-15 locates it to ~1e-8 px (full contour, well-conditioned): 1e-6 px (spec)
        np.testing.assert_allclose(fit.ellipse.center_xy_px, geo.center_xy_px, atol=1e-6)
        np.testing.assert_allclose(fit.ellipse.semi_axes_px, geo.semi_axes_px, atol=1e-5)
        # the corrections are the orthogonal projection: |v| = |distance|, and x + v is on the ellipse
        dist = ellipse_distance(pts, fit.ellipse)
        np.testing.assert_allclose(np.hypot(*fit.corrections_px.T), np.abs(dist), atol=1e-8)
        assert np.abs(ellipse_distance(pts + fit.corrections_px, fit.ellipse)).max() < 1e-8
        # covariance = s0^2 (J^T J)^-1 of the geometric fit, J = d(distance)/d(p) by central differences at
        # the optimum (step 1e-5: truncation ~1e-10, rounding ~1e-11 relative); cofactors agree to ~1e-7
        def res(p):
            return ellipse_distance(pts, Ellipse(p[:2], p[2:4], p[4]))

        p_fit = np.r_[fit.ellipse.center_xy_px, fit.ellipse.semi_axes_px, fit.ellipse.angle_rad]
        J = central_jacobian(res, p_fit, np.full(5, 1e-5))
        s0_2 = (res(p_fit) ** 2).sum() / (len(pts) - 5)
        cov_geo = s0_2 * np.linalg.inv(J.T @ J)
        np.testing.assert_allclose(fit.center_cov_px2, cov_geo[:2, :2], rtol=1e-5, atol=1e-7 * cov_geo[0, 0])
        np.testing.assert_allclose(fit.semi_axes_sigma_px, np.sqrt(np.diag(cov_geo)[2:4]), rtol=1e-5)
        assert fit.sigma0_px ** 2 == pytest.approx(s0_2, rel=1e-9)


def test_gh_default_tolerance_is_close_to_convergence():
    # the paper's stop rule (centre moves < 0.01 px): the centre is within a small fraction of its sigma
    # of the fully converged fit (GH converges fast near the solution)
    rng = np.random.default_rng(2)
    e = Ellipse((80.4, 75.3), (22.0, 21.0), 0.9)
    for _ in range(5):
        pts = noisy_ellipse(rng, e, 100, 0.3)
        f1 = fit_ellipse_gh(pts)
        f2 = fit_ellipse_gh(pts, center_tol_px=1e-10, max_iter=50)
        assert f1.converged and f1.n_iter <= 4
        assert np.abs(f1.ellipse.center_xy_px - f2.ellipse.center_xy_px).max() < 0.1 * f2.center_sigma_px.min()


def test_sigma_honesty_monte_carlo():
    """Predicted centre sigma vs the scatter of the centre over 2000 noisy contours, ellipse and circle.

    The relative standard error of a standard deviation from N = 2000 samples is 1/sqrt(2N) = 1.6 %, so
    [0.9, 1.1] is a > 6-sigma band; the mean predicted sigma has a relative error of sd(s0)/s0/sqrt(N) =
    sqrt(1/(2(n-5)))/sqrt(N) < 0.2 %.
    """
    rng = np.random.default_rng(2024)
    sigma = 0.25
    n_trials, n_pts = 2000, 80
    for e in [Ellipse((64.3, 47.8), (24.0, 15.0), 0.8), Ellipse((64.3, 47.8), (20.0, 20.0), 0.0)]:
        err, pred, s0 = [], [], []
        t = np.linspace(0, 2 * np.pi, n_pts, endpoint=False)
        truth = on_ellipse(e, t)
        for _ in range(n_trials):
            fit = fit_ellipse_gh(truth + rng.normal(0, sigma, truth.shape))
            err.append(fit.ellipse.center_xy_px - e.center_xy_px)
            pred.append(fit.center_sigma_px)
            s0.append(fit.sigma0_px)
        err, pred, s0 = np.array(err), np.array(pred), np.array(s0)
        ratio = err.std(axis=0, ddof=1) / pred.mean(axis=0)
        assert ((ratio > 0.9) & (ratio < 1.1)).all(), ratio
        # unbiased centre: mean error within 4 standard errors
        assert (np.abs(err.mean(axis=0)) < 4 * err.std(axis=0) / math.sqrt(n_trials)).all()
        # sigma0 estimates the coordinate noise: E[s0^2] = sigma^2 up to the O(sigma/radius) curvature bias
        # (~1 %); the mean of 2000 s0^2 has a relative standard error of sqrt(2/75)/sqrt(2000) = 0.4 %
        assert np.mean(s0 ** 2) / sigma ** 2 == pytest.approx(1.0, abs=0.03)


def test_partial_arcs_converge():
    rng = np.random.default_rng(19)
    for arc_deg, e in [(120, Ellipse((300.5, 200.5), (45.0, 28.0), 0.5)), (120, Ellipse((30.0, 40.0), (25.0, 25.0), 0)),
                       (90, Ellipse((100.0, 100.0), (35.0, 30.0), 2.0))]:
        arc = math.radians(arc_deg)
        # noise-free: exact (rounding amplified by the poorer conditioning of an arc: 1e-7 px)
        clean = on_ellipse(e, np.linspace(0.3, 0.3 + arc, 50))
        f0 = fit_ellipse_gh(clean, center_tol_px=1e-9)
        assert f0.converged
        np.testing.assert_allclose(f0.ellipse.center_xy_px, e.center_xy_px, atol=1e-7)
        # noisy: converges, agrees with the geometric fit (the arc is flat in some directions: least_squares
        # itself only gets to ~1e-6 px there) and the error is covered by the predicted sigma
        for _ in range(3):
            pts = noisy_ellipse(rng, e, 80, 0.1, arc_rad=arc, start_rad=rng.uniform(0, 2 * np.pi))
            fit = fit_ellipse_gh(pts, center_tol_px=1e-9, max_iter=50)
            assert fit.converged and fit.n_iter < 30
            geo, _ = geometric_fit(pts, fit_ellipse_direct(pts))
            np.testing.assert_allclose(fit.ellipse.center_xy_px, geo.center_xy_px, atol=1e-4)
            # 5 sigma of a 2-D error: fails with probability < 1e-5 per fit
            z = np.abs(fit.ellipse.center_xy_px - e.center_xy_px) / fit.center_sigma_px
            assert (z < 5).all(), z


def test_exact_circle_rank_deficiency():
    # A circle: the angle is a null direction of the normal equations.  Points with 3-fold symmetry
    # (radial deviation 0.2 cos 3t at 90 equally spaced t) make the best-fit ellipse an exact circle (a
    # unique optimum invariant under 120 degree rotation), with non-zero residuals.
    n = 90
    t = 2 * np.pi * np.arange(n) / n
    c, r = np.array([71.3, 52.9]), 18.0
    rad = r + 0.2 * np.cos(3 * t)
    pts = c + rad[:, None] * np.column_stack([np.cos(t), np.sin(t)])
    fit = fit_ellipse_gh(pts, center_tol_px=1e-12, max_iter=50)
    assert fit.converged
    assert math.isnan(fit.angle_sigma_rad) and np.isnan(fit.cov[4]).all() and np.isnan(fit.cov[:, 4]).all()
    assert np.isfinite(fit.cov[:4, :4]).all()
    circ, cov_c, d = circle_fit(pts)
    # same curve (rounding): centre and radius to 1e-9 px
    np.testing.assert_allclose(fit.ellipse.center_xy_px, circ[:2], atol=1e-9)
    np.testing.assert_allclose(fit.ellipse.semi_axes_px, [circ[2], circ[2]], atol=1e-9)
    # same residuals; redundancy n - 4 (angle dropped) against n - 3 (circle): s0^2 (n - 4) = sum d^2
    assert fit.sigma0_px ** 2 * (n - 4) == pytest.approx(d @ d, rel=1e-9)
    # centre cofactors equal (centre decoupled from a, b, r by the symmetry): covariances in the ratio of the
    # redundancies, to rounding
    np.testing.assert_allclose(fit.center_cov_px2, cov_c[:2, :2] * (n - 3) / (n - 4), rtol=1e-9,
                               atol=1e-12 * cov_c[0, 0])
    # the circle fit's radius variance is that of (a + b) / 2 (a, b each pick up only half the points)
    var_mean_ab = 0.25 * (fit.cov[2, 2] + fit.cov[3, 3] + 2 * fit.cov[2, 3])
    assert var_mean_ab == pytest.approx(cov_c[2, 2] * (n - 3) / (n - 4), rel=1e-9)

    # noise-free exact circle: exact centre, finite (zero) covariance, angle undetermined
    f0 = fit_ellipse_gh(on_ellipse(Ellipse((10.5, 20.25), (7.0, 7.0), 0.0), t))
    np.testing.assert_allclose(f0.ellipse.center_xy_px, [10.5, 20.25], atol=1e-12)
    assert math.isnan(f0.angle_sigma_rad) and np.isfinite(f0.cov[:4, :4]).all()

    # noisy circle (the main use case): the angle is determined only by the noise; the centre and its
    # covariance agree with the 3-parameter circle fit (the ellipse has 2 extra shape parameters that are
    # nearly uncorrelated with the centre on a full contour: centre sigma within a few %)
    rng = np.random.default_rng(8)
    noisy = pts + rng.normal(0, 0.3, pts.shape)
    fn = fit_ellipse_gh(noisy, center_tol_px=1e-10, max_iter=50)
    cn, cov_n, _ = circle_fit(noisy)
    assert fn.converged and np.isfinite(fn.cov).all()
    assert np.abs(fn.ellipse.center_xy_px - cn[:2]).max() < 0.1 * fn.center_sigma_px.min()
    np.testing.assert_allclose(fn.center_sigma_px, np.sqrt(np.diag(cov_n)[:2]), rtol=0.05)


def test_weights():
    rng = np.random.default_rng(4)
    e = Ellipse((55.0, 45.0), (20.0, 14.0), 1.2)
    pts = noisy_ellipse(rng, e, 40, 0.2)
    base = fit_ellipse_gh(pts, center_tol_px=1e-10)
    # constant weights 4: same estimate, sigma0 (of unit weight) doubles, covariance unchanged
    w4 = fit_ellipse_gh(pts, center_tol_px=1e-10, weights=np.full(40, 4.0))
    np.testing.assert_allclose(params(w4.ellipse), params(base.ellipse), atol=1e-12)
    assert w4.sigma0_px == pytest.approx(2 * base.sigma0_px, rel=1e-12)
    np.testing.assert_allclose(w4.cov, base.cov, rtol=1e-9)
    # weight 2 on a point = that point observed twice (same normal equations)
    w = np.ones(40)
    w[:10] = 2.0
    fw = fit_ellipse_gh(pts, center_tol_px=1e-12, weights=w)
    fd = fit_ellipse_gh(np.concatenate([pts, pts[:10]]), center_tol_px=1e-12)
    np.testing.assert_allclose(params(fw.ellipse), params(fd.ellipse), atol=1e-10)
    for bad in [np.ones(39), -w, np.r_[w[:-1], np.nan]]:
        with pytest.raises(EllipseError):
            fit_ellipse_gh(pts, weights=bad)


def test_result_fields():
    rng = np.random.default_rng(6)
    pts = noisy_ellipse(rng, Ellipse((30.0, 30.0), (12.0, 8.0), 0.2), 50, 0.1)
    fit = fit_ellipse_gh(pts)
    assert isinstance(fit, EllipseFit) and fit.n_points == 50
    np.testing.assert_array_equal(fit.center_cov_px2, fit.cov[:2, :2])
    np.testing.assert_array_equal(fit.center_sigma_px, np.sqrt(np.diag(fit.cov)[:2]))
    np.testing.assert_array_equal(fit.semi_axes_sigma_px, np.sqrt(np.diag(fit.cov)[2:4]))
    assert fit.angle_sigma_rad == math.sqrt(fit.cov[4, 4])
    np.testing.assert_allclose(fit.cov, fit.cov.T, atol=0)
    assert (np.linalg.eigvalsh(fit.cov) > 0).all()
    # max_iter reached: a result flagged not converged (a zero tolerance is never met on noisy data)
    f1 = fit_ellipse_gh(pts, center_tol_px=0.0, max_iter=2)
    assert not f1.converged and f1.n_iter == 2


# ---------------------------------------------------------------------------
# degenerate input
# ---------------------------------------------------------------------------

def _degenerate_sets():
    tt = np.linspace(-1.3, 1.3, 15)
    branch = np.column_stack([np.cosh(tt), np.sinh(tt)]) * 10 + 50
    rng = np.random.default_rng(0)
    e = Ellipse((10.0, 10.0), (5.0, 3.0), 0.0)
    return {
        "4 points": e.points(4),
        "collinear": np.column_stack([np.arange(12.0), 2.0 * np.arange(12.0) + 1.0]),
        "coincident": np.full((8, 2), 3.0),
        "3 distinct points": np.repeat(e.points(3), 3, axis=0),
        "hyperbola, both branches": np.r_[branch, np.c_[100 - branch[:, 0], branch[:, 1]]],
        "hyperbola, one branch": branch,
        "noisy hyperbola": np.r_[branch, np.c_[100 - branch[:, 0], branch[:, 1]]] + rng.normal(0, 0.05, (30, 2)),
        "parabola": np.column_stack([np.linspace(-3, 3, 20), np.linspace(-3, 3, 20) ** 2]) * 5,
        "NaN point": np.r_[e.points(10), [[np.nan, 1.0]]],
        "inf point": np.r_[e.points(10), [[1.0, np.inf]]],
        "wrong shape": e.points(10).T,
    }


@pytest.mark.parametrize("name", list(_degenerate_sets()))
def test_degenerate_input_raises(name):
    pts = _degenerate_sets()[name]
    for fn in (fit_ellipse_direct, fit_ellipse_gh):
        with pytest.raises(EllipseError) as ei:
            fn(pts)
        msg = str(ei.value)
        assert msg and "\n" not in msg, msg
    assert issubclass(EllipseError, ValueError)


def test_gh_rejects_bad_arguments():
    pts = Ellipse((10.0, 10.0), (5.0, 3.0), 0.0).points(20)
    with pytest.raises(EllipseError):
        fit_ellipse_gh(pts, initial=(10, 10, 5, 3, 0))
    with pytest.raises(EllipseError):
        fit_ellipse_gh(pts, max_iter=0)
