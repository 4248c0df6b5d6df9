"""Ellipse fitting to the contour points of circular targets.

Three pieces, after Ehrhart & Lienhart (IATS deformation monitoring, Section 3):

* :func:`fit_ellipse_direct`: the non-iterative, ellipse-specific algebraic fit
  of Halir & Flusser (1998), the numerically stable form of Fitzgibbon's
  direct least squares, on centred and scaled coordinates.  Start values.
* :func:`fit_ellipse_gh`: the rigorous least-squares adjustment in the
  Gauss-Helmert model with one condition per contour point (eq. 1-2 of the
  paper), giving the parameters and their a-posteriori covariance.  At
  convergence it is the geometric (orthogonal-distance) fit.  The normal
  equations are reduced to 5x5 (``B Q B^T`` is diagonal), so an iteration
  is O(n); the rotation of a circle, undetermined, is handled by dropping
  that null direction.
* :func:`ellipse_distance`: exact signed orthogonal distance of points to an
  ellipse (Eberly's formulation, vectorised safeguarded Newton on the
  secular equation).

Conventions: ``x`` = column, ``y`` = row (down); the angle of the major axis
is measured from ``+x`` towards ``+y`` (clockwise on the screen), in
``[0, pi)``.  A point of the ellipse is
``center + a cos(t) (cos phi, sin phi) + b sin(t) (-sin phi, cos phi)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

__all__ = ["Ellipse", "EllipseError", "EllipseFit", "ellipse_distance", "fit_ellipse_direct", "fit_ellipse_gh"]

# Eigenvalues of the (scaled) 5x5 normal matrix below this fraction of the largest are dropped
# as null directions.  Only the rotation angle of a circle is expected there: in units where
# the angle is measured as arc length on the ellipse, its eigenvalue is ~ ((a - b) / a)^2 times
# the others', so the angle counts as undetermined when (a - b) / a < ~1e-6 - a difference
# far below anything contour points can resolve, and 4 orders of magnitude above rounding.
_RCOND_NORMAL = 1e-12
# A non-elliptic conic that fits the points this much better (ratio of the algebraic sums of
# squares, i.e. 10x in RMS) than the best ellipse means the points do not lie on an ellipse.
_NON_ELLIPSE_RATIO = 100.0
# Point sets whose second moments have an eigenvalue ratio below this (RMS thickness / RMS length
# below 1e-6) are collinear.
_RCOND_COLLINEAR = 1e-12


class EllipseError(ValueError):
    """Degenerate input of an ellipse fit.

    Fewer than 5 points (or fewer than 5 distinct ones in general position),
    non-finite points, collinear points (RMS thickness / length < 1e-6),
    points that a hyperbola, parabola or line pair fits far better, a conic
    that is not a real ellipse, or an adjustment that diverged (non-finite
    parameters or singular normal equations).  Reaching ``max_iter`` is not an
    error (``EllipseFit.converged`` is False).  The message is one line.
    """


def _as_points(points_xy, min_points: int = 5) -> np.ndarray:
    p = np.asarray(points_xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise EllipseError(f"points_xy: expected an (n, 2) array of (x, y), got shape {p.shape}")
    if p.shape[0] < min_points:
        raise EllipseError(f"points_xy: an ellipse needs at least {min_points} points, got {p.shape[0]}")
    if not np.isfinite(p).all():
        raise EllipseError(f"points_xy: {int((~np.isfinite(p).all(axis=1)).sum())} of {p.shape[0]} points "
                           "are NaN or infinite")
    return p


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Ellipse:
    """An ellipse in pixel coordinates.

    The constructor normalises: the semi-axes are ordered ``a >= b`` (swapping
    them turns the angle by ``pi/2``) and the angle is wrapped to ``[0, pi)``.

    Attributes
    ----------
    center_xy_px : (2,) ndarray
        Centre ``(x0, y0)``, px.
    semi_axes_px : (2,) ndarray
        Semi-axes ``(a, b)``, ``a >= b > 0``, px.
    angle_rad : float
        Angle of the ``a`` axis from ``+x`` towards ``+y`` (image ``y`` points
        down), in ``[0, pi)``.  Arbitrary (but valid) for a circle.

    Examples
    --------
    >>> e = Ellipse((10.0, 5.0), (2.0, 3.0), 0.0)
    >>> e.semi_axes_px.tolist(), round(e.angle_rad, 6)
    ([3.0, 2.0], 1.570796)
    >>> np.round(e.points(4), 6).tolist()
    [[10.0, 8.0], [8.0, 5.0], [10.0, 2.0], [12.0, 5.0]]
    """

    center_xy_px: np.ndarray
    semi_axes_px: np.ndarray
    angle_rad: float

    def __post_init__(self):
        c = np.asarray(self.center_xy_px, dtype=float).reshape(-1)
        ab = np.asarray(self.semi_axes_px, dtype=float).reshape(-1)
        phi = float(self.angle_rad)
        if c.shape != (2,) or ab.shape != (2,):
            raise EllipseError(f"Ellipse: expected center_xy_px and semi_axes_px of 2 values, got {c.shape}, "
                               f"{ab.shape}")
        if not (np.isfinite(c).all() and np.isfinite(ab).all() and math.isfinite(phi) and (ab > 0).all()):
            raise EllipseError(f"Ellipse: expected a finite centre, semi-axes > 0 and angle, got "
                               f"center {c.tolist()}, semi-axes {ab.tolist()}, angle {phi}")
        if ab[0] < ab[1]:
            ab = ab[::-1]
            phi += math.pi / 2
        phi = math.fmod(phi, math.pi)
        if phi < 0:
            phi += math.pi
        if phi >= math.pi:  # fmod of a tiny negative + pi can round up to pi
            phi = 0.0
        object.__setattr__(self, "center_xy_px", _readonly(c))
        object.__setattr__(self, "semi_axes_px", _readonly(ab))
        object.__setattr__(self, "angle_rad", phi)

    @classmethod
    def _make(cls, x0: float, y0: float, a: float, b: float, phi: float) -> "Ellipse":
        """Construct without validation from values known to be finite with ``a, b > 0`` (fast path)."""
        if a < b:
            a, b, phi = b, a, phi + 0.5 * math.pi
        phi = math.fmod(phi, math.pi)
        if phi < 0:
            phi += math.pi
        if phi >= math.pi:
            phi = 0.0
        self = object.__new__(cls)
        c = np.array([x0, y0])
        ab = np.array([a, b])
        c.flags.writeable = False
        ab.flags.writeable = False
        object.__setattr__(self, "center_xy_px", c)
        object.__setattr__(self, "semi_axes_px", ab)
        object.__setattr__(self, "angle_rad", float(phi))
        return self

    def conic(self) -> np.ndarray:
        """Coefficients ``(A, B, C, D, E, F)`` of ``A x^2 + B x y + C y^2 + D x + E y + F = 0``.

        Normalised to unit Euclidean norm with ``A + C > 0`` (then the
        left-hand side is negative inside the ellipse).

        Examples
        --------
        >>> c = Ellipse((0.0, 0.0), (2.0, 1.0), 0.0).conic()
        >>> np.round(c / c[0], 12).tolist()     # x^2/4 + y^2 - 1 = 0, times 4
        [1.0, 0.0, 4.0, 0.0, 0.0, -4.0]
        """
        (x0, y0), (a, b), phi = self.center_xy_px, self.semi_axes_px, self.angle_rad
        c, s = math.cos(phi), math.sin(phi)
        ia2, ib2 = 1.0 / (a * a), 1.0 / (b * b)
        A = c * c * ia2 + s * s * ib2
        B = 2.0 * c * s * (b - a) * (b + a) * ia2 * ib2
        C = s * s * ia2 + c * c * ib2
        D = -2.0 * A * x0 - B * y0
        E = -B * x0 - 2.0 * C * y0
        F = A * x0 * x0 + B * x0 * y0 + C * y0 * y0 - 1.0
        k = np.array([A, B, C, D, E, F])
        return k / np.linalg.norm(k)

    def points(self, n: int) -> np.ndarray:
        """``(n, 2)`` points on the ellipse at the parameters ``t = 2 pi k / n``, ``k = 0 .. n-1``.

        ``t = 0`` is the end of the ``a`` axis in direction ``angle_rad``;
        ``t`` increases from ``+x`` towards ``+y``.
        """
        t = np.arange(int(n)) * (2.0 * math.pi / int(n))
        (a, b), phi = self.semi_axes_px, self.angle_rad
        c, s = math.cos(phi), math.sin(phi)
        u, w = a * np.cos(t), b * np.sin(t)
        return np.column_stack([self.center_xy_px[0] + c * u - s * w, self.center_xy_px[1] + s * u + c * w])

    @classmethod
    def from_conic(cls, coeffs) -> "Ellipse":
        """The ellipse of the conic ``A x^2 + B x y + C y^2 + D x + E y + F = 0`` (any scale).

        Raises
        ------
        EllipseError
            If the conic is not a real ellipse (hyperbola, parabola, line pair,
            point or imaginary ellipse) or the coefficients are not 6 finite numbers.
        """
        k = np.asarray(coeffs, dtype=float).reshape(-1)
        if k.shape != (6,) or not np.isfinite(k).all():
            raise EllipseError(f"conic: expected 6 finite coefficients A..F, got {k.tolist()}")
        return cls._make(*_conic_to_params(k.tolist()))


def _conic_to_params(k) -> tuple[float, float, float, float, float]:
    """``(x0, y0, a, b, phi)`` of the conic ``k = [A, B, C, D, E, F]``; EllipseError if not a real ellipse."""
    scale = max(abs(v) for v in k)
    if scale == 0:
        raise EllipseError("conic: all coefficients are zero")
    A, B, C, D, E, F = (v / scale for v in k)
    if A + C < 0:
        A, B, C, D, E, F = -A, -B, -C, -D, -E, -F
    disc = 4.0 * A * C - B * B
    quad = A * A + B * B + C * C
    if not disc > 1e-14 * quad:
        raise EllipseError(f"conic: not an ellipse (4AC - B^2 = {disc:.3g} relative, not > 0: hyperbola, "
                          "parabola or line pair)")
    x0 = (B * E - 2.0 * C * D) / disc
    y0 = (B * D - 2.0 * A * E) / disc
    f0 = F + 0.5 * (D * x0 + E * y0)        # value of the quadratic form at the centre
    # eigenvalues of [[A, B/2], [B/2, C]]: both > 0 (disc > 0, A + C > 0); product disc / 4
    lam_big = 0.5 * (A + C) + math.hypot(0.5 * (A - C), 0.5 * B)
    lam_small = 0.25 * disc / lam_big
    if not (f0 < 0 and lam_small > 0):
        raise EllipseError(f"conic: not a real ellipse (imaginary or a single point, F' = {f0:.3g})")
    a, b = math.sqrt(-f0 / lam_small), math.sqrt(-f0 / lam_big)
    # direction of the larger eigenvalue of [[A, B/2], [B/2, C]] is the b axis
    phi = 0.5 * math.atan2(B, A - C) + 0.5 * math.pi
    return x0, y0, a, b, phi


@dataclass(frozen=True)
class EllipseFit:
    """Result of :func:`fit_ellipse_gh`.

    Attributes
    ----------
    ellipse : Ellipse
        The adjusted ellipse.
    cov : (5, 5) ndarray
        A-posteriori covariance of ``(x0, y0, a, b, phi)`` (px^2, px rad,
        rad^2): ``sigma0^2 N^-1`` with the reduced normal matrix ``N`` of the
        last iteration.  When the angle is undetermined (a circle, ``a == b``
        to ~1e-6 relative) the angle is left out of the normal equations (a
        4-parameter adjustment) and its row and column are NaN.
    sigma0_px : float
        A-posteriori standard deviation of unit weight,
        ``sqrt(v^T P v / (n - u))`` with ``u = 5`` parameters (``u = 4`` when
        the angle is undetermined).  With unit weights it estimates the
        standard deviation of one contour coordinate, px.
    n_points : int
    n_iter : int
        Number of Gauss-Helmert iterations.
    converged : bool
        False if ``max_iter`` was reached before the centre moved by less than
        ``center_tol_px``.
    corrections_px : (n, 2) ndarray
        Corrections ``v``: ``points_xy + v`` lies on the ellipse (to first
        order in the last step); at convergence ``v`` is the orthogonal
        projection onto the ellipse.
    """

    ellipse: Ellipse
    cov: np.ndarray
    sigma0_px: float
    n_points: int
    n_iter: int
    converged: bool
    corrections_px: np.ndarray

    @property
    def center_cov_px2(self) -> np.ndarray:
        """(2, 2) covariance of the centre, px^2."""
        return self.cov[:2, :2].copy()

    @property
    def center_sigma_px(self) -> np.ndarray:
        """(2,) standard deviations of ``x0``, ``y0``, px."""
        return np.sqrt(np.diag(self.cov)[:2])

    @property
    def semi_axes_sigma_px(self) -> np.ndarray:
        """(2,) standard deviations of ``a``, ``b``, px."""
        return np.sqrt(np.diag(self.cov)[2:4])

    @property
    def angle_sigma_rad(self) -> float:
        """Standard deviation of the angle, rad; NaN when the angle is undetermined (circle)."""
        return float(np.sqrt(self.cov[4, 4]))


# ---------------------------------------------------------------------------
# direct fit
# ---------------------------------------------------------------------------

def fit_ellipse_direct(points_xy) -> Ellipse:
    """Direct least-squares ellipse fit (Halir & Flusser 1998).

    Minimises the algebraic distance ``sum (A x^2 + B x y + C y^2 + D x + E y + F)^2``
    subject to the ellipse constraint ``4 A C - B^2 = 1`` by the reduced 3x3
    eigenproblem of Halir & Flusser.  The coordinates are centred on their mean
    and scaled to unit RMS first, which makes the scatter matrix well
    conditioned for any image position and size.  Exact on points of an ellipse.

    Parameters
    ----------
    points_xy : (n, 2) array_like
        Contour points ``(x, y)``, px, ``n >= 5``.

    Returns
    -------
    Ellipse

    Raises
    ------
    EllipseError
        Fewer than 5 points (5 distinct, in general position), non-finite
        points, collinear points, points that a hyperbola, parabola or line
        pair fits more than 10x better (RMS algebraic distance), or no real
        ellipse.

    Examples
    --------
    >>> e = fit_ellipse_direct(Ellipse((40.0, 30.0), (12.0, 7.0), 0.5).points(20))
    >>> np.round(e.center_xy_px, 9).tolist(), np.round(e.semi_axes_px, 9).tolist(), round(e.angle_rad, 9)
    ([40.0, 30.0], [12.0, 7.0], 0.5)
    """
    return Ellipse._make(*_direct_params(_as_points(points_xy)))


def _direct_params(p: np.ndarray) -> tuple[float, float, float, float, float]:
    """Halir & Flusser on validated ``(n, 2)`` points: ``(x0, y0, a, b, phi)``."""
    n = p.shape[0]
    x, y = p[:, 0], p[:, 1]
    mean_x, mean_y = float(x.sum()) / n, float(y.sum()) / n
    x = x - mean_x
    y = y - mean_y
    sxx, sxy, syy = float(x @ x), float(x @ y), float(y @ y)
    # second moments: eigenvalues of [[sxx, sxy], [sxy, syy]]
    lam_big = 0.5 * (sxx + syy) + math.hypot(0.5 * (sxx - syy), sxy)
    lam_small = (sxx * syy - sxy * sxy) / lam_big if lam_big > 0 else 0.0
    if not lam_small > _RCOND_COLLINEAR * lam_big:
        raise EllipseError(f"points_xy: the {n} points are collinear or coincide (thickness/length "
                           f"{math.sqrt(max(lam_small, 0.0) / lam_big) if lam_big > 0 else 0.0:.2g})")
    s = math.sqrt(0.5 * (sxx + syy) / n)          # RMS per coordinate
    x = x * (1.0 / s)
    y = y * (1.0 / s)
    D = np.empty((6, n))                            # design matrix [x^2, xy, y^2 | x, y, 1]^T
    np.multiply(x, x, out=D[0])
    np.multiply(x, y, out=D[1])
    np.multiply(y, y, out=D[2])
    D[3] = x
    D[4] = y
    D[5] = 1.0
    S = D @ D.T
    S1, S2, S3 = S[:3, :3], S[:3, 3:], S[3:, 3:]
    # (small dense systems go to LAPACK directly: numpy.linalg's per-call overhead is 5x the work here)
    _, _, T, info = lapack.dgesv(S3, -S2.T)        # S3 is regular: the points are not collinear
    if info != 0:
        raise EllipseError(f"points_xy: the {n} points are collinear (singular scatter matrix)")
    Sr = S1 + S2 @ T                                # reduced scatter matrix (symmetric, PSD)
    Sr = 0.5 * (Sr + Sr.T)
    # Sr has rank 2 on exact points of one conic, lower with fewer than 5 distinct points in general
    # position (a family of conics through them): test the sum of its principal 2x2 minors
    tr = Sr[0, 0] + Sr[1, 1] + Sr[2, 2]
    e2 = (Sr[0, 0] * Sr[1, 1] - Sr[0, 1] ** 2 + Sr[0, 0] * Sr[2, 2] - Sr[0, 2] ** 2
          + Sr[1, 1] * Sr[2, 2] - Sr[1, 2] ** 2)
    if not e2 > 1e-14 * tr * tr:
        raise EllipseError(f"points_xy: the {n} points do not determine a conic (fewer than 5 distinct points "
                           "in general position)")
    # C1^-1 Sr with the constraint matrix C1 = [[0, 0, 2], [0, -1, 0], [2, 0, 0]] (a^T C1 a = 4AC - B^2)
    M = np.array([0.5 * Sr[2], -Sr[1], 0.5 * Sr[0]])
    wr, wi, _, vec, info = lapack.dgeev(M, compute_vl=0)
    if info != 0:
        raise EllipseError("points_xy: the ellipse eigenproblem did not converge")
    norm2 = (vec * vec).sum(axis=0)
    # (real eigenvalues when Sr is positive definite; a complex pair's columns are not eigenvectors)
    cond = np.where(wi == 0, (4.0 * vec[0] * vec[2] - vec[1] * vec[1]) / norm2, -np.inf)
    j = int(np.argmax(cond))
    if not cond[j] > 0:
        raise EllipseError("points_xy: no ellipse fits the points")
    # The other two eigenvectors are the best hyperbolas (stationary points of the algebraic
    # residual for 4AC - B^2 = -1).  When one of them fits far better than the ellipse, the points
    # lie on a hyperbola or parabola (or a line pair): the ellipse is meaningless.
    res = (vec * (Sr @ vec)).sum(axis=0) / norm2
    res_ell = res[j]
    res_other = min(float(res[i]) for i in range(3) if i != j and wi[i] == 0) if (wi == 0).sum() > 1 else np.inf
    if res_ell > _NON_ELLIPSE_RATIO * max(res_other, 0.0) and res_ell > 1e-24 * float(np.trace(Sr)):
        ratio = math.sqrt(res_ell / res_other) if res_other > 0 else math.inf
        ratio_text = f"{ratio:.3g}x" if ratio < 1e6 else "more than 1e6x"
        raise EllipseError(f"points_xy: the points lie on a hyperbola, parabola or line pair, not an ellipse "
                           f"(that conic fits them {ratio_text} better than the best ellipse, algebraic RMS)")
    a1 = vec[:, j]
    x0, y0, a, b, phi = _conic_to_params(np.concatenate([a1, T @ a1]).tolist())
    return x0 * s + mean_x, y0 * s + mean_y, a * s, b * s, phi


# ---------------------------------------------------------------------------
# orthogonal distance
# ---------------------------------------------------------------------------

def ellipse_distance(points_xy, ellipse: Ellipse) -> np.ndarray:
    """Signed orthogonal (Euclidean) distance of points to an ellipse, px, positive outside.

    Exact: the distance to the closest point of the ellipse, found by Eberly's
    method (Distance from a Point to an Ellipse, 2013), vectorised.  In the
    ellipse's frame and first quadrant the closest point of a point ``(y0, y1)``
    is ``(a^2 y0 / (t + a^2), b^2 y1 / (t + b^2))`` with the unique root
    ``t > -b^2`` of a secular equation, solved by safeguarded Newton steps on
    a concave, nearly linear form of it (monotone, quadratic convergence).
    The points on the axes and at the centre (where the root degenerates) are
    handled in closed form.

    Parameters
    ----------
    points_xy : (n, 2) array_like
        Points, px (NaN rows give NaN).
    ellipse : Ellipse

    Returns
    -------
    (n,) ndarray

    Examples
    --------
    >>> e = Ellipse((0.0, 0.0), (2.0, 1.0), 0.0)
    >>> ellipse_distance([[3.0, 0.0], [0.0, 0.0], [0.0, 0.5]], e).tolist()
    [1.0, -1.0, -0.5]
    """
    p = np.asarray(points_xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise EllipseError(f"points_xy: expected an (n, 2) array of (x, y), got shape {p.shape}")
    (a, b), phi = ellipse.semi_axes_px, ellipse.angle_rad
    a, b = float(a), float(b)
    c, s = math.cos(phi), math.sin(phi)
    dx, dy = p[:, 0] - ellipse.center_xy_px[0], p[:, 1] - ellipse.center_xy_px[1]
    y0 = np.abs(c * dx + s * dy)
    y1 = np.abs(c * dy - s * dx)
    z0, z1 = y0 / a, y1 / b
    g = z0 * z0 + z1 * z1 - 1.0
    dist = np.full(p.shape[0], np.nan)

    # on the minor axis (y0 == 0, y1 > 0): the closest point is the end of the b axis
    m = (y0 == 0) & (y1 > 0)
    dist[m] = np.abs(y1[m] - b)
    # on the major axis, including the centre
    m = y1 == 0
    if m.any():
        yy = y0[m]
        numer, denom = a * yy, (a - b) * (a + b)
        inner = numer < denom
        out = np.abs(yy - a)
        xde = np.where(inner, numer / np.where(inner, denom, 1.0), 0.0)
        x0 = a * xde
        x1 = b * np.sqrt(np.maximum(1.0 - xde * xde, 0.0))
        out = np.where(inner, np.hypot(x0 - yy, x1), out)
        dist[m] = out
    # general position.  With t the Lagrange parameter scaled by b^2 and u = t + 1 > 0 (the distance from
    # the pole, kept as the variable so that it has full relative precision next to the pole), the
    # closest point is (r0 y0 / (u + c), y1 / u), r0 = (a/b)^2, c = r0 - 1, and u is the root of
    # q(u) = (r0 z0 / (u + c))^2 + (z1 / u)^2 = 1.  h(u) = q^-1/2 - 1 is increasing and concave (the
    # trust-region secular function), nearly linear both near the pole and far away: a Newton step from
    # anywhere lands left of the root, and from there Newton converges monotonically (quadratically at
    # the end).  Start at u = 1 (the point on the ellipse), right for contour points.  The first step
    # from the right may overshoot past the left end lo of the bracket (h(lo) <= 0): clamp it there.
    m = (y0 > 0) & (y1 > 0) & (g != 0)
    if m.any():
        gz, zz0, zz1, yy0, yy1 = g[m], z0[m], z1[m], y0[m], y1[m]
        cc = (a - b) * (a + b) / (b * b)
        n0 = (a / b) ** 2 * zz0
        lo = np.where(gz > 0, 1.0, zz1)                   # h(lo) <= 0 (h(1) >= 0 inside)
        u = np.ones_like(lo)
        for _ in range(100):
            r_a, r_b = n0 / (u + cc), zz1 / u
            q = r_a * r_a + r_b * r_b
            iq = 1.0 / np.sqrt(q)
            dh = iq * iq * iq * (r_a * r_a / (u + cc) + r_b * r_b / u)
            un = np.maximum(u - (iq - 1.0) / dh, lo)
            done = np.abs(un - u) <= 1e-15 * u
            u = un
            if done.all():
                break
        s_ = u - 1.0                                      # closest point minus the point, no cancellation
        dist[m] = np.hypot(yy0 * s_ / (u + cc), yy1 * s_ / u)
    dist[g == 0] = 0.0
    return np.where(g > 0, dist, -dist)


# ---------------------------------------------------------------------------
# Gauss-Helmert adjustment
# ---------------------------------------------------------------------------

def _eig_normal(N: np.ndarray):
    """Eigen-decomposition of the 5x5 normal matrix (the angle already scaled to arc length, px).

    Returns ``(lam, U, phi_free)`` with ``N^+ = U diag(1/lam) U^T``: null directions dropped.  Only the
    angle of a circle is expected as a null direction; any other raises :class:`EllipseError`.
    """
    lam, U, info = lapack.dsyevd(N)        # numpy.linalg.eigh costs 3x more for a 5x5 (call overhead)
    if info != 0 or not lam[-1] > 0:
        raise EllipseError("ellipse adjustment: the normal equations are not positive definite")
    if lam[0] > _RCOND_NORMAL * lam[-1]:
        return lam, U, True
    keep = lam > _RCOND_NORMAL * lam[-1]
    drop = ~keep
    if drop.sum() > 1 or U[4, drop][0] ** 2 < 0.5:
        raise EllipseError("ellipse adjustment: singular normal equations (arc too short, degenerate points or "
                           "diverging from poor start values)")
    return lam[keep], U[:, keep], False


def fit_ellipse_gh(points_xy, initial: Ellipse | None = None, *, center_tol_px: float = 0.01,
                   max_iter: int = 20, weights=None) -> EllipseFit:
    """Least-squares ellipse adjustment in the Gauss-Helmert model (eq. 1-2 of Ehrhart & Lienhart).

    Each contour point ``(x_i, y_i)`` is an observation with corrections
    ``v_i`` and gives one condition ``psi(x_i + v_i, y_i + v_i; p) = 0`` with

        psi = x'^2 / a^2 + y'^2 / b^2 - 1,
        (x', y') = R(phi) (x + v_x - x0, y + v_y - y0),  R = [[cos, sin], [-sin, cos]],

    and unknowns ``p = (x0, y0, a, b, phi)``; ``sum w_i |v_i|^2`` is minimised.
    Every iteration linearises at the current parameters *and* the current
    corrected observations ``x + v`` (the rigorous Gauss-Helmert linearisation,
    misclosure ``w = psi(x + v) - B v``), so that the fixed point is the
    geometric (orthogonal-distance) fit, not an approximation of it.

    Each condition involves only its own two observations, so ``B Q B^T`` is
    diagonal and the normal equations reduce to a 5x5 system
    ``N = A^T (B Q B^T)^-1 A``: an iteration costs O(n) vectorised operations.
    The 5x5 system is solved by eigen-decomposition (angle scaled to arc
    length): for a circle (``a == b`` to ~1e-6 relative) the angle is a null
    direction; it is dropped - the angle is kept at its current value - so the
    centre, the semi-axes and their covariances stay finite and correct, the
    angle's variance is reported as NaN and the redundancy is ``n - 4``.

    Parameters
    ----------
    points_xy : (n, 2) array_like
        Contour points, px, ``n >= 5`` (``n >= 6`` for a redundancy of 1).
    initial : Ellipse, optional
        Start values; default :func:`fit_ellipse_direct`.
    center_tol_px : float
        Stop when, in one iteration, the centre moves by less than this (the
        paper's rule, px) and the semi-axes and ``(a - b) * dphi`` change by
        less than it too.  The first iteration never stops the adjustment: it
        is linearised at the raw observations (``v = 0``), which is only the
        gradient-weighted algebraic fit, so at least 2 iterations are made
        (typically exactly 2 from the direct fit, as in the paper).
    max_iter : int
        Maximum number of iterations (>= 1); reaching it gives ``converged=False``.
    weights : (n,) array_like, optional
        Relative weights of the points (inverse variances of their
        coordinates, the same for x and y); default 1.  ``sigma0_px`` is then
        the standard deviation of unit weight.

    Returns
    -------
    EllipseFit

    Raises
    ------
    EllipseError
        Degenerate points (see :func:`fit_ellipse_direct`), invalid weights,
        singular normal equations or a diverging adjustment.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> pts = Ellipse((50.0, 40.0), (20.0, 12.0), 0.3).points(100) + rng.normal(0, 0.1, (100, 2))
    >>> fit = fit_ellipse_gh(pts)
    >>> fit.converged, bool(np.abs(fit.ellipse.center_xy_px - (50, 40)).max() < 4 * fit.center_sigma_px.max())
    (True, True)
    """
    p = _as_points(points_xy)
    n = p.shape[0]
    if not (int(max_iter) == max_iter and max_iter >= 1):
        raise EllipseError(f"max_iter {max_iter!r}: expected an integer >= 1")
    if not (math.isfinite(center_tol_px) and center_tol_px >= 0):
        raise EllipseError(f"center_tol_px {center_tol_px!r}: expected a finite number >= 0")
    if initial is None:
        x0, y0, a, b, phi = _direct_params(p)
    elif isinstance(initial, Ellipse):
        (x0, y0), (a, b), phi = initial.center_xy_px.tolist(), initial.semi_axes_px.tolist(), initial.angle_rad
    else:
        raise EllipseError(f"initial: expected an Ellipse, got {type(initial).__name__}")
    if weights is None:
        wt = None
    else:
        wt = np.asarray(weights, dtype=float).reshape(-1)
        if wt.shape != (n,) or not (np.isfinite(wt).all() and (wt > 0).all()):
            raise EllipseError(f"weights: expected {n} finite weights > 0")
    L = np.ascontiguousarray(p.T)            # (2, n) observations
    X = L.copy()                             # corrected observations x + v
    V = np.zeros((2, n))                     # corrections v
    A = np.empty((5, n))                     # condition derivatives w.r.t. (x0, y0, a, b, phi)
    P = np.empty((2, n))
    converged = False
    it = 0
    for it in range(1, int(max_iter) + 1):
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, s], [-s, c]])
        Xp = R @ (X - np.array([[x0], [y0]]))          # corrected observations in the ellipse frame
        ia2, ib2 = 1.0 / (a * a), 1.0 / (b * b)
        G = Xp * np.array([[2.0 * ia2], [2.0 * ib2]])   # d psi / d (x', y')
        B = R.T @ G                                    # d psi / d (x, y)
        bb = np.einsum("ij,ij->j", B, B)
        np.multiply(Xp, G, out=P)                      # (2 x'^2 / a^2, 2 y'^2 / b^2)
        # misclosure w = psi(x + v) + B ((x) - (x + v))
        w = 0.5 * (P[0] + P[1]) - 1.0 - np.einsum("ij,ij->j", B, V)
        np.negative(B, out=A[:2])
        np.multiply(P, np.array([[-1.0 / a], [-1.0 / b]]), out=A[2:4])
        # the angle column scaled to arc length (unknown r phi, r = (a + b) / 2): all 5 unknowns in px for
        # the rank decision, and a better conditioned N
        r = 0.5 * (abs(a) + abs(b))
        np.multiply(Xp[0], Xp[1], out=A[4])
        A[4] *= 2.0 * (b - a) * (b + a) * ia2 * ib2 / r
        pw = 1.0 / bb if wt is None else wt / bb      # (B Q B^T)^-1, diagonal
        Ap = A * pw
        try:
            lam, U, phi_free = _eig_normal(Ap @ A.T)
        except EllipseError as ex:
            raise EllipseError(f"{ex} in iteration {it}") from None
        dp = U @ ((U.T @ (Ap @ w)) / -lam)            # minimum-norm solution of N dp = -A^T P w
        # v = Q B^T k with k = -(B Q B^T)^-1 (A dp + w): the weight cancels per point
        np.multiply(B, -(dp @ A + w) / bb, out=V)
        np.add(L, V, out=X)
        x0 += dp[0]
        y0 += dp[1]
        a += dp[2]
        b += dp[3]
        dphi = dp[4] / r
        phi += dphi
        if not (math.isfinite(x0) and math.isfinite(y0) and math.isfinite(a) and math.isfinite(b)
                and math.isfinite(phi) and a != 0 and b != 0):
            raise EllipseError(f"ellipse adjustment diverged in iteration {it}")
        # Stop rule: the paper's, the centre moves < tol, and the shape has settled too (else a contour
        # whose start centre is already exact, e.g. a symmetric one, would stop with the start's biased
        # semi-axes).  Never in the first iteration: it is linearised at the raw observations (v = 0),
        # which is the gradient-weighted algebraic fit, not the geometric one - the start values of a
        # direct fit are nearly a fixed point of it.  Only iterations linearised at x + v count.
        if (it >= 2 and math.hypot(dp[0], dp[1]) < center_tol_px and abs(dp[2]) < center_tol_px
                and abs(dp[3]) < center_tol_px and abs((a - b) * dphi) < center_tol_px):
            converged = True
            break
    vv = V[0] * V[0] + V[1] * V[1]
    vtpv = float(vv.sum() if wt is None else wt @ vv)
    dof = n - (5 if phi_free else 4)
    sigma0 = math.sqrt(vtpv / dof) if dof > 0 else math.nan
    U[4] /= r                                       # back from r phi to phi
    cov = (U * (sigma0 * sigma0 / lam)) @ U.T       # sigma0^2 N^-1 of the last iteration
    cov = 0.5 * (cov + cov.T)
    if not phi_free:
        cov[4, :] = np.nan
        cov[:, 4] = np.nan
    # normal form: a, b > 0 (psi depends on a^2, b^2), a >= b (else swap, angle + pi/2)
    if a < 0 or b < 0:
        sign = np.array([1.0, 1.0, math.copysign(1.0, a), math.copysign(1.0, b), 1.0])
        cov = cov * sign * sign[:, None]
        a, b = abs(a), abs(b)
    if a < b:
        perm = [0, 1, 3, 2, 4]
        cov = cov[np.ix_(perm, perm)]
    ellipse = Ellipse._make(x0, y0, a, b, phi)
    cov.flags.writeable = False
    v = V.T.copy()
    v.flags.writeable = False
    return EllipseFit(ellipse=ellipse, cov=cov, sigma0_px=sigma0, n_points=n, n_iter=it, converged=converged,
                      corrections_px=v)
