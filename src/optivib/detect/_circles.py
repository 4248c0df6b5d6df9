"""Circular targets: threshold -> border following -> direct ellipse fit -> sub-pixel edges -> Gauss-Helmert.

The detection follows Ehrhart & Lienhart (Section 3): the grey image is
thresholded (Otsu by default), the borders of the binary regions are
followed (OpenCV ``findContours``, Suzuki & Abe), a fast direct ellipse fit
(Halir & Flusser) gives start values and drops regions that are not
target-like (axis ratio ``b/a`` at most 0.2, size limits, a poor fit),
contour points farther than 2 px from that ellipse are removed, and the
Gauss-Helmert adjustment of the ellipse (paper eqs. 1-2) gives the centre,
semi-axes and rotation with their a-posteriori standard deviations.

Sub-pixel edges (default).  The paper adjusts the border pixels themselves
(1-px coordinates).  Their quantisation error is not random: it repeats
with the pixel grid, so it biases the centre by up to a few hundredths of a
pixel and is not covered by the adjustment's sigma.  With ``subpixel=True``
the observations are instead edge points measured from the grey values: the
pixels in a band around the ellipse are split into short sectors along the
contour (disjoint: every pixel belongs to one sector), and in each sector
the edge offset ``delta`` along the normal is the least-squares fit of an
edge-spread model ``I = I_in + (I_out - I_in) * Phi((d - delta) / s)`` to
the pixel values, ``d`` being the pixel's distance from the current ellipse
(exact for a circle, first order for an ellipse) and ``I_in``, ``I_out``,
``s`` common to the target (fitted first).  This is the maximum-likelihood
estimate of each sector's edge under Gaussian noise, so the adjustment of
these points comes close to the Cramér-Rao bound of the centre, and because
the sectors share no pixel the points' errors are independent, which keeps
the adjustment's sigma honest.  Each point is weighted by its Fisher
information (the sum of the squared model derivatives of its pixels).  The
model's approximations (a Gaussian edge spread for the pixel-integrated
blur, a straight edge per sector) bias every sector's offset alike on a
circle - they change the radius, not the centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._errors import OptivibError
from ._ellipse import Ellipse, EllipseError, EllipseFit, ellipse_distance, fit_ellipse_direct, fit_ellipse_gh

__all__ = ["CircleDetection", "find_circles", "fit_circle_target", "threshold_image", "THRESHOLD_METHODS"]

THRESHOLD_METHODS = ("otsu", "adaptive")

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class CircleDetection:
    """One circular target found in an image.

    Attributes
    ----------
    center_xy_px : (2,) ndarray
        Centre of the adjusted ellipse, px (image coordinates of the whole image).
    center_cov_px2 : (2, 2) ndarray
        Its a-posteriori covariance, px^2 (NaN when the adjustment failed).
    semi_axes_px : (2,) ndarray
        ``(a, b)``, ``a >= b``, px.
    angle_rad : float
        Angle of the major axis from +x towards +y (image y down), rad.
    fit : EllipseFit or None
        The Gauss-Helmert adjustment (None when not reached).
    edge_xy_px : (n, 2) ndarray
        The contour observations adjusted (sub-pixel edge points, or border pixels).
    subpixel : bool
        Whether ``edge_xy_px`` are sub-pixel edge points.
    valid : bool
    reason : str
        ``"ok"``; ``"touches_border"`` (the ellipse reaches the image or ROI
        border, so part of its edge is missing); ``"center_sigma"`` (the centre's
        sigma exceeds the quality threshold); ``"not_converged"``.
    contrast : float
        Grey level outside minus inside the disc (sub-pixel mode; NaN otherwise).
    edge_sigma_px : float
        Fitted edge-spread standard deviation (optics blur and pixel size), px (sub-pixel mode).
    """

    center_xy_px: np.ndarray
    center_cov_px2: np.ndarray
    semi_axes_px: np.ndarray
    angle_rad: float
    fit: EllipseFit | None
    edge_xy_px: np.ndarray
    subpixel: bool
    valid: bool
    reason: str
    contrast: float = float("nan")
    edge_sigma_px: float = float("nan")

    @property
    def center_sigma_px(self) -> float:
        """Standard deviation per coordinate of the centre, ``sqrt(trace(cov) / 2)``, px."""
        return float(np.sqrt(np.trace(self.center_cov_px2) / 2.0))

    @property
    def ellipse(self) -> Ellipse:
        return Ellipse(center_xy_px=self.center_xy_px, semi_axes_px=self.semi_axes_px, angle_rad=self.angle_rad)


def _as_grey(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        import cv2

        img = cv2.cvtColor(img if img.dtype == np.uint8 else img.astype(np.uint8), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise OptivibError(f"expected a grey image (height, width), got an array of shape {img.shape}")
    return img


def threshold_image(grey: np.ndarray, method="otsu", *, dark: bool = True, block_px: int | None = None,
                    offset: float = 5.0) -> np.ndarray:
    """Binary image (uint8 0/255) of the target pixels: dark ones for ``dark`` targets, else bright ones.

    Parameters
    ----------
    grey : (h, w) ndarray
        Grey image, any dtype.
    method : "otsu", "adaptive" or float
        Otsu's threshold of the image; a Gaussian-weighted local mean over
        ``block_px`` minus ``offset`` grey levels (OpenCV's adaptive threshold, on
        the 8-bit image); or a fixed level in the image's grey units.
    """
    import cv2

    from ._checkerboard import uint8_mapping

    if isinstance(method, str):
        u = uint8_mapping(grey)(grey)
        mode = cv2.THRESH_BINARY_INV if dark else cv2.THRESH_BINARY
        if method == "otsu":
            _, b = cv2.threshold(u, 0, 255, mode + cv2.THRESH_OTSU)
            return b
        if method == "adaptive":
            blk = int(block_px or 51) | 1
            blk = max(blk, 3)
            return cv2.adaptiveThreshold(u, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, mode, blk,
                                         offset if dark else -offset)
        raise OptivibError(f"threshold {method!r}: expected 'otsu', 'adaptive' or a grey level")
    level = float(method)
    if not np.isfinite(level):
        raise OptivibError(f"threshold {method!r}: expected a finite grey level")
    sel = grey < level if dark else grey > level
    return sel.astype(np.uint8) * 255


def _ramanujan_perimeter(a: float, b: float) -> float:
    h = ((a - b) / (a + b)) ** 2
    return float(np.pi * (a + b) * (1.0 + 3.0 * h / (10.0 + np.sqrt(4.0 - 3.0 * h))))


def _ellipse_coords(x, y, e: Ellipse):
    """Signed distance approximation ``d`` (exact for a circle) and parametric angle ``t`` of pixels."""
    c, s = np.cos(e.angle_rad), np.sin(e.angle_rad)
    a, b = float(e.semi_axes_px[0]), float(e.semi_axes_px[1])
    dx, dy = x - e.center_xy_px[0], y - e.center_xy_px[1]
    u = c * dx + s * dy
    v = -s * dx + c * dy
    sn = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    g = np.sqrt((u / a ** 2) ** 2 + (v / b ** 2) ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(g > 0, (sn - 1.0) * sn / g, -b)
    t = np.arctan2(v / b, u / a)
    return d, t


def _ellipse_point_normal(e: Ellipse, t: np.ndarray):
    c, s = np.cos(e.angle_rad), np.sin(e.angle_rad)
    a, b = float(e.semi_axes_px[0]), float(e.semi_axes_px[1])
    u, v = a * np.cos(t), b * np.sin(t)
    nu, nv = np.cos(t) / a, np.sin(t) / b  # gradient of u^2/a^2 + v^2/b^2 (halved)
    nn = np.hypot(nu, nv)
    nu, nv = nu / nn, nv / nn
    px = e.center_xy_px[0] + c * u - s * v
    py = e.center_xy_px[1] + s * u + c * v
    nx = c * nu - s * nv
    ny = s * nu + c * nv
    return np.stack([px, py], axis=1), np.stack([nx, ny], axis=1)


def _edge_model_fit(vals, d, p0, n_iter=6):
    """Gauss-Newton fit of ``I_in + (I_out - I_in) Phi((d - delta) / s)``; p = (I_in, I_out, s, delta)."""
    from scipy.special import ndtr  # here, not at import: scipy.special takes 0.2 s to import

    p = np.array(p0, dtype=float)
    for _ in range(n_iter):
        i_in, i_out, s, dl = p
        z = (d - dl) / s
        F = ndtr(z)
        phi = np.exp(-0.5 * z * z) * _INV_SQRT_2PI
        r = vals - (i_in + (i_out - i_in) * F)
        J = np.column_stack([1.0 - F, F, -(i_out - i_in) * phi * z / s, -(i_out - i_in) * phi / s])
        try:
            step = np.linalg.solve(J.T @ J, J.T @ r)
        except np.linalg.LinAlgError:
            return None
        step[2] = np.clip(step[2], -0.5 * p[2], 0.5 * p[2])
        step[3] = np.clip(step[3], -1.0, 1.0)
        p = p + step
        if abs(step[3]) < 1e-4 and abs(step[2]) < 1e-4:
            break
    if not (np.all(np.isfinite(p)) and p[2] > 0):
        return None
    return p


def _illumination_gradient(vals, d, x, y, band, b):
    """Plane gradient ``(gx, gy)`` (grey/px) of the illumination, from the pixels off the edge band.

    Disc interior (``d < -band``) and a ring of plate outside the band, each
    with its own level and a common gradient; one robust re-weighting drops
    pixels of anything else (a neighbouring mark).  Estimated from pixels the
    edge fit does not use, so it costs the edge points little precision.  None
    when either side has too few pixels (small discs: no interior).
    """
    inner = d < -(band + 0.5)
    outer = (d > band + 0.5) & (d < band + 0.5 + max(3.0, 0.5 * b))
    if inner.sum() < 12 or outer.sum() < 12:
        return None
    m = inner | outer
    A = np.column_stack([inner[m], outer[m], x[m], y[m]]).astype(float)
    v = vals[m]
    keep = np.ones(len(v), bool)
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(A[keep], v[keep], rcond=None)
        r = v - A @ coef
        mad = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        keep = np.abs(r) <= 4.0 * mad + 1e-9
        if keep.sum() < 24:
            return None
    return coef[2:]


def subpixel_edges(grey: np.ndarray, ellipse: Ellipse, *, spacing_px: float = 1.5, band_px: float | None = None,
                   gradient: bool = True):
    """Sub-pixel edge points of an elliptical target around ``ellipse`` (see the module docstring).

    With ``gradient`` a plane illumination gradient across the target is
    estimated from the pixels off the edge band and removed first (a
    gradient shifts the edges on opposite sides the same way and would
    bias the centre).

    Returns
    -------
    edge_xy_px : (k, 2) ndarray
        One edge point per sector, px.
    info_weight : (k,) ndarray
        Each point's Fisher information along the normal (sum of the squared
        model derivatives of its pixels), 1/px^2 per unit noise variance.
    params : (I_in, I_out, s)
        Common edge-spread model.
    None when the band holds no usable edge.
    """
    from scipy.special import ndtr

    h, w = grey.shape
    a, b = float(ellipse.semi_axes_px[0]), float(ellipse.semi_axes_px[1])
    cx, cy = float(ellipse.center_xy_px[0]), float(ellipse.center_xy_px[1])
    # first pass with a generous band; the band is then set from the fitted edge spread.  The crop also
    # holds a ring outside the band, for the illumination gradient
    reach = (band_px if band_px is not None else 4.0) + a + 1.0 + max(3.0, 0.5 * b)
    x0, x1 = max(int(np.floor(cx - reach)), 0), min(int(np.ceil(cx + reach)) + 1, w)
    y0, y1 = max(int(np.floor(cy - reach)), 0), min(int(np.ceil(cy + reach)) + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    xx = xx.ravel().astype(float)
    yy = yy.ravel().astype(float)
    vals = grey[y0:y1, x0:x1].ravel().astype(float)
    d, t = _ellipse_coords(xx, yy, ellipse)
    band = band_px if band_px is not None else min(4.0, max(2.5, 0.8 * b))
    sel = np.abs(d) <= band
    if sel.sum() < 20:
        return None
    # start levels from the pixels off the edge (for a small disc: its middle)
    inner = sel & (d < -min(1.5, 0.5 * b))
    outer = sel & (d > 1.5)
    if inner.sum() < 3 or outer.sum() < 3:
        return None
    p0 = (np.median(vals[inner]), np.median(vals[outer]), 0.8, 0.0)
    p = _edge_model_fit(vals[sel], d[sel], p0)
    if p is None or abs(p[1] - p[0]) <= 0:
        return None
    i_in, i_out, s, dl0 = p
    if band_px is None:
        # half-width of the band: the edge spread plus a pixel, and not past the disc's centre
        band = float(np.clip(3.0 * s + 1.5, 2.5, max(2.5, 0.8 * b)))
        sel = np.abs(d - dl0) <= band
    if gradient:
        g = _illumination_gradient(vals, d - dl0, xx - cx, yy - cy, band, b)
        if g is not None:
            vals = vals - (g[0] * (xx - cx) + g[1] * (yy - cy))
            p = _edge_model_fit(vals[sel], d[sel], p)
            if p is None:
                return None
            i_in, i_out, s, dl0 = p
    per = _ramanujan_perimeter(a, b)
    k = max(8, int(round(per / spacing_px)))
    sec = np.floor((t[sel] + np.pi) / (2 * np.pi) * k).astype(int) % k
    dv, vv, tv = d[sel], vals[sel], t[sel]
    delta = np.full(k, dl0)
    contrast = i_out - i_in
    for _ in range(4):
        z = (dv - delta[sec]) / s
        F = ndtr(z)
        J = -contrast * np.exp(-0.5 * z * z) * _INV_SQRT_2PI / s
        r = vv - (i_in + contrast * F)
        jj = np.bincount(sec, J * J, minlength=k)
        jr = np.bincount(sec, J * r, minlength=k)
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.where(jj > 0, jr / jj, 0.0)
        step = np.clip(step, -1.0, 1.0)
        delta = delta + step
        if np.max(np.abs(step)) < 1e-5:
            break
    z = (dv - delta[sec]) / s
    F = ndtr(z)
    J = -contrast * np.exp(-0.5 * z * z) * _INV_SQRT_2PI / s
    r = vv - (i_in + contrast * F)
    jj = np.bincount(sec, J * J, minlength=k)
    cnt = np.bincount(sec, minlength=k)
    rss = np.bincount(sec, r * r, minlength=k)
    # the sector's location along the contour: the information-weighted mean parametric angle
    # (circular mean, so the sector at +-pi is not split)
    cw = np.bincount(sec, J * J * np.cos(tv), minlength=k)
    sw = np.bincount(sec, J * J * np.sin(tv), minlength=k)
    tk = np.arctan2(sw, cw)
    ok = (cnt >= 4) & (jj > 0) & (np.abs(delta - dl0) < band)
    if ok.sum() >= 6:
        # a sector whose residual is far above the others' sees something else (a nearby edge, glare)
        rms = np.sqrt(rss / np.maximum(cnt - 1, 1))
        med = np.median(rms[ok])
        ok &= rms <= 3.0 * med + 1e-12
    if ok.sum() < 6:
        return None
    pts, nrm = _ellipse_point_normal(ellipse, tk[ok])
    edge = pts + delta[ok, None] * nrm
    return edge, jj[ok], (float(i_in), float(i_out), float(s))


def _invalid(ell: Ellipse, edge, subpixel, reason, fit=None, contrast=np.nan, s=np.nan) -> CircleDetection:
    cov = fit.center_cov_px2 if fit is not None else np.full((2, 2), np.nan)
    return CircleDetection(center_xy_px=np.asarray(ell.center_xy_px, float), center_cov_px2=cov,
                           semi_axes_px=np.asarray(ell.semi_axes_px, float), angle_rad=float(ell.angle_rad),
                           fit=fit, edge_xy_px=edge, subpixel=subpixel, valid=False, reason=reason,
                           contrast=float(contrast), edge_sigma_px=float(s))


def fit_circle_target(grey: np.ndarray, contour_xy_px: np.ndarray, start: Ellipse, *, subpixel: bool = True,
                      outlier_px: float = 2.0, max_center_sigma_px: float = 0.1,
                      bounds: tuple[float, float, float, float] | None = None, rounds: int = 2) -> CircleDetection:
    """Adjust one target from its border pixels and start ellipse (the steps after the direct fit).

    ``bounds`` ``(x0, y0, x1, y1)`` (px, inclusive pixel centres) is the part of the
    image searched; an ellipse that reaches past it is ``touches_border``.  ``rounds`` (1 or 2) of
    sub-pixel edges and adjustment: the second, from the first's ellipse, changes the centre by ~0.05-0.16 of
    its sigma (each edge point is found on the true edge whatever the start; the start sets only
    where along the contour), which is why a tracker, one frame after another, takes one for discs of
    10 px and more; with ``rounds=1`` a second round is run when the first adjustment did not converge.
    """
    h, w = grey.shape
    bx0, by0, bx1, by1 = bounds if bounds is not None else (0, 0, w - 1, h - 1)
    pts = np.asarray(contour_xy_px, float)
    dist = ellipse_distance(pts, start)
    pts = pts[np.abs(dist) <= outlier_px]
    ell = start
    fit = None
    contrast = s = np.nan
    # the target must lie inside the searched part with room for its edge profile
    margin = 1.0 if not subpixel else 3.0
    ext = _extent(start)
    if (ext[0] - margin < bx0 or ext[1] - margin < by0 or ext[2] + margin > bx1 or ext[3] + margin > by1):
        return _invalid(start, pts, subpixel, "touches_border")
    try:
        if len(pts) < 6:
            raise EllipseError("too few contour points")
        if not subpixel:
            fit = fit_ellipse_gh(pts, start)
            edge = pts
        else:
            edge = pts
            for k in range(2):
                res = subpixel_edges(grey, ell)
                if res is None:
                    raise EllipseError("no usable grey-value edge around the contour")
                edge, info, (i_in, i_out, s) = res
                fit = fit_ellipse_gh(edge, ell, weights=info / np.median(info))
                ell = fit.ellipse
                if k + 1 >= rounds and fit.converged:
                    break  # the rounds asked for are done
            contrast = i_out - i_in
    except EllipseError:
        return _invalid(ell, pts, subpixel, "not_converged", fit=None, contrast=contrast, s=s)
    ell = fit.ellipse
    reason = "ok"
    if not fit.converged:
        reason = "not_converged"
    elif not np.all(np.isfinite(fit.center_cov_px2)) or np.sqrt(np.trace(fit.center_cov_px2) / 2) > max_center_sigma_px:
        reason = "center_sigma"
    return CircleDetection(center_xy_px=np.asarray(ell.center_xy_px, float), center_cov_px2=fit.center_cov_px2,
                           semi_axes_px=np.asarray(ell.semi_axes_px, float), angle_rad=float(ell.angle_rad),
                           fit=fit, edge_xy_px=edge, subpixel=subpixel, valid=reason == "ok", reason=reason,
                           contrast=float(contrast), edge_sigma_px=float(s))


def _extent(e: Ellipse) -> tuple[float, float, float, float]:
    """Axis-aligned bounding box of an ellipse ``(x0, y0, x1, y1)``, px."""
    a, b = float(e.semi_axes_px[0]), float(e.semi_axes_px[1])
    c, s = np.cos(e.angle_rad), np.sin(e.angle_rad)
    hx = np.hypot(a * c, b * s)
    hy = np.hypot(a * s, b * c)
    cx, cy = float(e.center_xy_px[0]), float(e.center_xy_px[1])
    return cx - hx, cy - hy, cx + hx, cy + hy


def candidate_contours(binary: np.ndarray, *, min_diameter_px: float, max_diameter_px: float | None,
                       min_axis_ratio: float, max_fit_rms_px: float = 1.0):
    """Border following and the direct-fit gate: ``[(contour (n, 2), Ellipse, sides)]``.

    ``sides`` says which image borders ``(left, top, right, bottom)`` the region
    touches (its contour there is the border, not the target's edge, and is left out).
    """
    import cv2

    h, w = binary.shape
    # two-level hierarchy: outer borders of the target-coloured regions, and the borders of their holes;
    # a hole is a region of the other colour (a bright disc in a dark plate when dark targets are sought)
    contours, hier = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    out = []
    min_pts = max(8, int(np.pi * min_diameter_px * 0.5))
    for c, hr in zip(contours, hier[0] if hier is not None else []):
        if hr[3] >= 0:
            continue
        pts = c.reshape(-1, 2).astype(float)
        if len(pts) < min_pts:
            continue
        span = pts.max(axis=0) - pts.min(axis=0) + 1.0
        if max(span) < min_diameter_px or (max_diameter_px is not None and min(span) > max_diameter_px + 2):
            continue
        sides = (pts[:, 0] <= 0, pts[:, 1] <= 0, pts[:, 0] >= w - 1, pts[:, 1] >= h - 1)
        on_border = sides[0] | sides[1] | sides[2] | sides[3]
        inner = pts[~on_border]
        if len(inner) < min_pts:
            continue
        try:
            e = fit_ellipse_direct(inner)
        except EllipseError:
            continue
        a, b = float(e.semi_axes_px[0]), float(e.semi_axes_px[1])
        if not (np.isfinite(a) and np.isfinite(b)) or b / a <= min_axis_ratio:
            continue
        if 2 * b < min_diameter_px or (max_diameter_px is not None and 2 * a > max_diameter_px):
            continue
        dist = ellipse_distance(inner, e)
        good = np.abs(dist) <= 2.0
        # target-like: most border pixels lie on the ellipse, and they go all the way round it
        if good.mean() < 0.8 or np.sqrt(np.mean(dist[good] ** 2)) > max_fit_rms_px:
            continue
        if not on_border.any():
            per = _ramanujan_perimeter(a, b)
            if len(pts) < 0.5 * per:
                continue
        out.append((inner, e, tuple(bool(sd.any()) for sd in sides)))
    return out


def find_circles(image, *, roi=None, threshold="otsu", dark: bool = True, min_diameter_px: float = 6.0,
                 max_diameter_px: float | None = None, min_axis_ratio: float = 0.2, outlier_px: float = 2.0,
                 subpixel: bool = True, max_center_sigma_px: float = 0.1,
                 adaptive_block_px: int | None = None) -> list[CircleDetection]:
    """Find and adjust the circular (elliptical in the image) targets in an image.

    Parameters
    ----------
    image : (h, w) ndarray
        Grey image (uint8, uint16 or float; colour is converted).
    roi : (x, y, w, h), optional
        Search only here, px.
    threshold : "otsu", "adaptive" or float
        See :func:`threshold_image`.
    dark : bool, default True
        Dark targets on a light background (else bright on dark).
    min_diameter_px, max_diameter_px : float
        Size limits of the targets, px.
    min_axis_ratio : float, default 0.2
        Regions whose direct-fit axis ratio ``b/a`` is not above this are not targets (paper: 0.2).
    outlier_px : float, default 2.0
        Border pixels farther than this from the direct fit are removed.
    subpixel : bool, default True
        Adjust sub-pixel edge points (else the border pixels, as in the paper).
    max_center_sigma_px : float, default 0.1
        Quality gate: a detection whose centre sigma exceeds this is invalid (``reason="center_sigma"``).

    Returns
    -------
    list of CircleDetection
        In reading order (:func:`reading_order`); invalid ones included with their reason.
    """
    grey = _as_grey(image)
    h, w = grey.shape
    ox = oy = 0
    if roi is not None:
        x, y, rw, rh = roi
        ox, oy = max(int(np.floor(x)), 0), max(int(np.floor(y)), 0)
        x1, y1 = min(int(np.ceil(x + rw)), w), min(int(np.ceil(y + rh)), h)
        if x1 - ox < 5 or y1 - oy < 5:
            raise OptivibError(f"--roi {roi}: outside the {w}x{h} image or too small")
        crop = grey[oy:y1, ox:x1]
    else:
        crop = grey
    binary = threshold_image(crop, threshold, dark=dark, block_px=adaptive_block_px or
                             (int(3 * max_diameter_px) if max_diameter_px else None))
    found = []
    ch, cw = crop.shape
    for pts, e, on_border in candidate_contours(binary, min_diameter_px=min_diameter_px,
                                                max_diameter_px=max_diameter_px, min_axis_ratio=min_axis_ratio):
        if any(on_border):
            found.append(_invalid(e, pts, subpixel, "touches_border"))
            continue
        found.append(fit_circle_target(crop, pts, e, subpixel=subpixel, outlier_px=outlier_px,
                                       max_center_sigma_px=max_center_sigma_px,
                                       bounds=(0, 0, cw - 1, ch - 1)))
    if ox or oy:
        shift = np.array([ox, oy], float)
        found = [_shifted(d, shift) for d in found]
    return reading_order(_dedupe(found))


def reading_order(found: list[CircleDetection]) -> list[CircleDetection]:
    """Rows from top to bottom, left to right within a row; centres closer in y than the smaller radius share a row."""
    by_y = sorted(found, key=lambda d: float(d.center_xy_px[1]))
    rows: list[list[CircleDetection]] = []
    for d in by_y:
        if rows:
            last = rows[-1][-1]
            if abs(float(d.center_xy_px[1]) - float(last.center_xy_px[1])) < min(float(d.semi_axes_px[1]),
                                                                                 float(last.semi_axes_px[1])):
                rows[-1].append(d)
                continue
        rows.append([d])
    return [d for row in rows for d in sorted(row, key=lambda d: float(d.center_xy_px[0]))]


def _shifted(d: CircleDetection, shift: np.ndarray) -> CircleDetection:
    import dataclasses

    fit = d.fit
    if fit is not None:
        e = fit.ellipse
        fit = dataclasses.replace(fit, ellipse=dataclasses.replace(e, center_xy_px=e.center_xy_px + shift))
    return dataclasses.replace(d, center_xy_px=d.center_xy_px + shift, edge_xy_px=d.edge_xy_px + shift, fit=fit)


def _dedupe(found: list[CircleDetection]) -> list[CircleDetection]:
    """Drop a detection nested in a valid one with (nearly) the same centre: a ring's two borders."""
    keep: list[CircleDetection] = []
    for d in sorted(found, key=lambda d: (not d.valid, d.center_sigma_px if d.valid else 0.0)):
        if any(np.hypot(*(d.center_xy_px - k.center_xy_px)) < 0.5 * min(float(d.semi_axes_px[1]),
                                                                        float(k.semi_axes_px[1]))
               for k in keep):
            continue
        keep.append(d)
    return keep
