"""Synthetic recordings with exact anti-aliasing and known ground truth.

Every pixel value is the **area average** of the continuous scene over the
pixel's square (pixel ``(row i, column j)`` covers ``x in [j - 1/2, j + 1/2]``,
``y in [i - 1/2, i + 1/2]``), optionally after a Gaussian blur of the
continuous scene (optics / defocus).  Scenes are built from axis-aligned
rectangles of constant intensity, for which both operations have a closed
form: with the Gaussian CDF ``Phi`` and pdf ``phi`` and
``G(v) = v * Phi(v / s) + s * phi(v / s)`` (the integral of ``Phi(u / s)``),
the blurred, pixel-integrated profile of the interval ``[a, b]`` at pixel
``j`` is ``G(j + 1/2 - a) - G(j - 1/2 - a) - G(j + 1/2 - b) + G(j - 1/2 - b)``,
and a rectangle is the outer product of its x and y profiles.  (For ``s = 0``,
``G(v) = max(v, 0)`` and the profile is the exact overlap length.)  No
supersampling, nearest-pixel or bilinear warp is involved, so sub-pixel
motion is rendered exactly - the property the tracker tests rely on.

Circular targets (:class:`CircleTarget`, a disc on a square plate) add a
disc, which is not a sum of rectangles (:func:`render_disc`; a target adds
such content through its ``add_to`` method, see :class:`Scene`).  Without
blur a pixel's value is the exact area of the disc inside the pixel square:
the signed area between the disc centre and a point ``(x, y)`` has a closed
form through the antiderivative ``S(u) = (u sqrt(R^2 - u^2) + R^2 arcsin(u / R)) / 2``
of the circle, and a pixel's area is inclusion-exclusion of four of them.
With blur ``s > 0`` the blurred disc of radius ``R`` at distance ``rho`` from
its centre is ``f(rho) = P(|Z| <= R)``, ``Z ~ N((rho, 0), s^2 I)``: the CDF of
the noncentral chi-square with 2 degrees of freedom at ``R^2 / s^2`` with
noncentrality ``rho^2 / s^2`` (Boost's, through ``scipy.special.chndtr`` or
``scipy.stats.ncx2``), with ``f'(rho) = -(R / s^2) exp(-(R - rho)^2 / (2 s^2)) ive(1, R rho / s^2)``.

* ``f`` and ``f'`` are tabulated once per ``(R, s)`` at steps ``s / 200`` and
  interpolated by cubic Hermite polynomials (error
  ``<= (s / 200)^4 max|f''''| / 384``, ~1e-12);
* the pixel average is the tensor Gauss-Legendre quadrature of ``f`` over
  the pixel square with ``n = ceil(3.5 + 1.6 / s)`` nodes per axis (below
  ``s = 0.3`` the pixel is split into ``k x k`` squares, ``k = ceil(0.3 / s)``,
  each with the rule of ``k s``): ~1e-11 of the contrast at ``s = 0.3``,
  ~1e-12 and less from ``s = 0.8``;
* only the pixels that meet the annulus ``|rho - R| < 8.6 s`` are
  integrated: outside it ``f`` differs from 0 or 1 by less than
  ``exp(-8.6^2 / 2) < 1e-16`` (the Rayleigh tail of ``|Z - (rho, 0)|``), so
  the other pixels are set to exactly 0 or 1.

The disc is thus exact to ~1e-11 of its contrast at any sub-pixel position,
and smooth in the position (finite differences of it are meaningful).  Note
that even an exact image of a sharp disc has an intensity centroid off the
centre, by ~1e-4 px for a 30 px disc and up to ~1e-2 px for small ones
(aliasing of the pixel grid, a property of the camera, not of the
renderer); a blur of ``s >= 0.8`` px makes that < ~1e-8 px.

Noise (Gaussian, grey levels), quantisation to 8/16 bit, illumination
change (gain and offset over time) and global camera shake (a translation
of the whole scene) are applied per frame from a seeded generator, so frame
``k`` is reproducible on its own.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np
from scipy.special import ive

from .._errors import OptivibError
from .._profile import pixel_profile

__all__ = [
    "CheckerboardTarget",
    "CircleTarget",
    "Rectangle",
    "Scene",
    "pixel_profile",
    "render_disc",
    "render_rectangles",
    "sinusoid",
    "stationary",
]

Trajectory = Callable[[np.ndarray], np.ndarray]
"""A function ``t_s (n,) -> dxy_px (n, 2)``: displacement from the reference position."""


@dataclass(frozen=True)
class Rectangle:
    """Axis-aligned rectangle ``[x0, x1] x [y0, y1]`` (px) that adds ``value`` grey levels."""

    x0: float
    y0: float
    x1: float
    y1: float
    value: float


def render_rectangles(image_shape: tuple[int, int], rects: Sequence[Rectangle], *, offset_xy_px=(0.0, 0.0),
                      blur_sigma_px: float = 0.0, out: np.ndarray | None = None) -> np.ndarray:
    """Add exactly anti-aliased rectangles, shifted by ``offset_xy_px``, to a float64 image.

    The edge profiles of all rectangles are evaluated in one call per axis (each over the widest
    rectangle's window; the extra samples are not used), then added one rectangle at a time, in order.
    """
    h, w = image_shape
    img = np.zeros((h, w)) if out is None else out
    if not len(rects):
        return img
    ox, oy = float(offset_xy_px[0]), float(offset_xy_px[1])
    reach = 1.0 + 6.0 * float(blur_sigma_px)
    e = np.array([(r.x0, r.x1, r.y0, r.y1) for r in rects], float)
    xa, xb, ya, yb = e[:, 0] + ox, e[:, 1] + ox, e[:, 2] + oy, e[:, 3] + oy
    j0 = np.maximum(np.floor(xa - reach).astype(np.int64), 0)
    j1 = np.minimum(np.ceil(xb + reach).astype(np.int64) + 1, w)
    i0 = np.maximum(np.floor(ya - reach).astype(np.int64), 0)
    i1 = np.minimum(np.ceil(yb + reach).astype(np.int64) + 1, h)
    keep = np.flatnonzero((j0 < j1) & (i0 < i1))
    if not keep.size:
        return img
    nx, ny = int((j1 - j0)[keep].max()), int((i1 - i0)[keep].max())
    px = pixel_profile((j0[keep, None] + np.arange(nx)).astype(float), xa[keep, None], xb[keep, None],
                       blur_sigma_px)
    py = pixel_profile((i0[keep, None] + np.arange(ny)).astype(float), ya[keep, None], yb[keep, None],
                       blur_sigma_px)
    for n, k in enumerate(keep.tolist()):
        r0, r1, c0, c1 = int(i0[k]), int(i1[k]), int(j0[k]), int(j1[k])
        img[r0:r1, c0:c1] += rects[k].value * np.outer(py[n, :r1 - r0], px[n, :c1 - c0])
    return img


# ---------------------------------------------------------------------------------------------------------------
# discs

#: half-width of the annulus around the circle that is integrated, in blur sigmas: beyond it the blurred disc
#: is 0 or 1 to < exp(-8.6**2 / 2) = 9e-17 (Rayleigh tail of the distance of a 2-D Gaussian from its mean)
_DISC_TAIL_SIGMAS = 8.6
#: table step of the blurred-disc profile, in blur sigmas (cubic Hermite error <= (1/200)**4 * 3 / 384 < 1e-11)
_DISC_TABLE_STEP_SIGMAS = 1.0 / 200.0
#: points of the quadrature per chunk (bounds the temporaries to a few tens of MB for any disc)
_DISC_CHUNK_POINTS = 1 << 19


@functools.lru_cache(maxsize=1)
def _ncx2_cdf_2dof() -> Callable[[float, np.ndarray], np.ndarray]:
    """``(x, nc) -> P(chi'^2_2(nc) <= x)`` accurate to ~1e-15 (Boost's noncentral chi-square).

    ``scipy.special.chndtr`` is Boost's from scipy 1.16; before, it was CDFLIB's series (~1e-7, and a
    plateau at ``1 - 7e-5`` for large noncentrality, scipy gh-8712), while ``scipy.stats.ncx2`` has used
    Boost since scipy 1.9 but costs ~1 s to import.  Probe the plateau to choose.
    """
    from scipy.special import chndtr

    if 1.0 - float(chndtr(1500.0, 2.0, 1000.0)) < 1e-12:
        return lambda x, nc: chndtr(x, 2.0, nc)
    from scipy.stats import ncx2

    return lambda x, nc: ncx2.cdf(x, 2.0, nc)


@functools.lru_cache(maxsize=32)
def _disc_table(radius_px: float, blur_sigma_px: float) -> tuple[float, float, tuple[np.ndarray, ...]]:
    """Cubic Hermite table of the blurred disc ``f(rho)`` on ``[r0, R + 8.6 s + 1.5]``.

    Returns ``(r0, 1 / step, (c0, c1, c2, c3))``: on interval ``i``,
    ``f(r0 + (i + u) step) = c0[i] + c1[i] u + c2[i] u^2 + c3[i] u^3``, ``u in [0, 1]``.
    """
    R, s = float(radius_px), float(blur_sigma_px)
    m = _DISC_TAIL_SIGMAS * s
    r0 = max(0.0, R - m - 1.5)  # quadrature nodes of the band pixels lie within sqrt(2) of [R - m, R + m]
    step = s * _DISC_TABLE_STEP_SIGMAS
    n = int(math.ceil((R + m + 1.5 - r0) / step)) + 1
    rho = r0 + step * np.arange(n)
    f = _ncx2_cdf_2dof()((R / s) ** 2, (rho / s) ** 2)
    df = -(R / s ** 2) * np.exp(-0.5 * ((R - rho) / s) ** 2) * ive(1, R * rho / s ** 2)
    d0, d1, jump = step * df[:-1], step * df[1:], np.diff(f)
    coef = tuple(np.ascontiguousarray(c) for c in (f[:-1], d0, 3.0 * jump - 2.0 * d0 - d1, d0 + d1 - 2.0 * jump))
    for c in coef:
        c.flags.writeable = False
    return r0, 1.0 / step, coef


@functools.lru_cache(maxsize=32)
def _pixel_rule(blur_sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """1-D composite Gauss-Legendre rule on ``[-1/2, 1/2]`` for the blurred disc: ``(nodes, weights)``.

    The pixel is split into ``k = ceil(0.3 / s)`` parts per axis (so each part is at most ``s / 0.3``
    wide), each with ``ceil(3.5 + 1.6 / (k s))`` nodes: the tensor rule then integrates the blurred
    disc over a pixel to ~1e-11 (1e-12 .. 1e-15 for s >= 0.5).
    """
    s = float(blur_sigma_px)
    k = max(1, int(math.ceil(0.3 / s - 1e-9)))
    n = int(math.ceil(3.5 + 1.6 / (k * s)))
    x, w = np.polynomial.legendre.leggauss(n)
    nodes = ((np.arange(k)[:, None] + 0.5 * (x[None, :] + 1.0)) / k - 0.5).ravel()
    weights = np.tile(w / (2.0 * k), k)
    nodes.flags.writeable = False
    weights.flags.writeable = False
    return nodes, weights


def _disc_quadrant_area(x: np.ndarray, y: np.ndarray, R: float) -> np.ndarray:
    """Signed area of the disc ``u^2 + v^2 <= R^2`` inside the box between ``(0, 0)`` and ``(x, y)``.

    ``A(x, y) = int_0^x int_0^y [disc] dv du``; the disc is symmetric, so
    ``A(x, y) = sign(x) sign(y) A(|x|, |y|)`` and the area of a box is
    ``A(x1, y1) - A(x0, y1) - A(x1, y0) + A(x0, y0)``.
    """
    a = np.minimum(np.abs(x), R)
    b = np.minimum(np.abs(y), R)
    R2 = R * R
    xc = np.sqrt(np.maximum(R2 - b * b, 0.0))  # where the circle crosses v = b

    def S(u):  # int_0^u sqrt(R^2 - t^2) dt
        return 0.5 * (u * np.sqrt(np.maximum(R2 - u * u, 0.0)) + R2 * np.arcsin(np.minimum(u / R, 1.0)))

    area = np.where(a * a + b * b <= R2, a * b, xc * b + S(np.maximum(a, xc)) - S(xc))
    return np.sign(x) * np.sign(y) * area


def _disc_band_values(jj: np.ndarray, ii: np.ndarray, cx: float, cy: float, R: float, s: float) -> np.ndarray:
    """Covered fraction of the pixels ``(ii, jj)`` (after blur) by the disc of radius ``R`` at ``(cx, cy)``."""
    if s <= 0:
        xl, xr = jj - 0.5 - cx, jj + 0.5 - cx
        yt, yb = ii - 0.5 - cy, ii + 0.5 - cy
        A = _disc_quadrant_area
        cov = (A(xr, yb, R) - A(xl, yb, R)) - (A(xr, yt, R) - A(xl, yt, R))
        return np.clip(cov, 0.0, 1.0)
    nodes, weights = _pixel_rule(s)
    r0, inv_step, (c0, c1, c2, c3) = _disc_table(R, s)
    last = c0.size - 1
    m = nodes.size
    out = np.empty(jj.size)
    chunk = max(1, _DISC_CHUNK_POINTS // (m * m))
    for a in range(0, jj.size, chunk):
        dx = (jj[a:a + chunk, None] - cx) + nodes  # (p, m) node coordinates relative to the centre
        dy = (ii[a:a + chunk, None] - cy) + nodes
        t = np.sqrt(dy[:, :, None] ** 2 + dx[:, None, :] ** 2)  # rho at the (p, m, m) nodes
        t -= r0
        t *= inv_step
        i = t.astype(np.intp)  # t >= 0 (nodes of band pixels lie above r0)
        np.clip(i, 0, last, out=i)
        t -= i
        f = c3[i]
        f *= t
        f += c2[i]
        f *= t
        f += c1[i]
        f *= t
        f += c0[i]
        out[a:a + chunk] = (f @ weights) @ weights
    return out


def render_disc(image_shape: tuple[int, int], center_xy_px, diameter_px: float, value: float, *,
                blur_sigma_px: float = 0.0, out: np.ndarray | None = None) -> np.ndarray:
    """Add an exactly anti-aliased (and blurred) disc of ``value`` grey levels to a float64 image.

    Parameters
    ----------
    image_shape : (int, int)
        ``(height, width)``, px.
    center_xy_px : (float, float)
        Centre of the disc, px.
    diameter_px : float
        Diameter, px (> 0).
    value : float
        Grey levels added where the disc covers a pixel completely.
    blur_sigma_px : float
        Standard deviation of the Gaussian blur, px (0: none).
    out : ndarray, optional
        Image to add to (modified in place); default a new zero image.

    Returns
    -------
    (height, width) ndarray
        ``out`` plus ``value`` times the covered fraction of every pixel.

    Notes
    -----
    See the module docstring: exact area for ``blur_sigma_px == 0``, else
    the pixel average of the blurred disc to ~1e-11 of ``value``.

    Examples
    --------
    >>> img = render_disc((12, 12), (5.3, 6.1), 7.0, 1.0)
    >>> bool(abs(img.sum() - np.pi * 3.5 ** 2) < 1e-12), float(img[6, 5]), float(img[0, 0])
    (True, 1.0, 0.0)
    """
    h, w = image_shape
    img = np.zeros((h, w)) if out is None else out
    R, s = 0.5 * float(diameter_px), float(blur_sigma_px)
    if not (math.isfinite(R) and R > 0):
        raise OptivibError(f"diameter_px {diameter_px!r}: expected a positive number of px")
    if not (math.isfinite(s) and s >= 0):
        raise OptivibError(f"blur_sigma_px {blur_sigma_px!r}: expected a standard deviation >= 0 px")
    cx, cy = float(center_xy_px[0]), float(center_xy_px[1])
    m = _DISC_TAIL_SIGMAS * s
    reach = R + m + 1.0
    j0, j1 = max(int(np.floor(cx - reach)), 0), min(int(np.ceil(cx + reach)) + 1, w)
    i0, i1 = max(int(np.floor(cy - reach)), 0), min(int(np.ceil(cy + reach)) + 1, h)
    if j0 >= j1 or i0 >= i1:
        return img
    dx = np.abs(np.arange(j0, j1) - cx)
    dy = np.abs(np.arange(i0, i1) - cy)
    # nearest and farthest point of each pixel square from the centre
    near2 = np.maximum(dy - 0.5, 0.0)[:, None] ** 2 + np.maximum(dx - 0.5, 0.0)[None, :] ** 2
    far2 = (dy + 0.5)[:, None] ** 2 + (dx + 0.5)[None, :] ** 2
    inside = far2 <= (R - m) ** 2 if R > m else np.zeros(far2.shape, bool)
    band = ~inside & (near2 < (R + m) ** 2)
    block = inside.astype(float)
    bi, bj = np.nonzero(band)
    if bi.size:
        block[bi, bj] = _disc_band_values((bj + j0).astype(float), (bi + i0).astype(float), cx, cy, R, s)
    img[i0:i1, j0:j1] += float(value) * block
    return img


def stationary(t_s: np.ndarray) -> np.ndarray:
    """The trajectory of a target that does not move."""
    return np.zeros((np.size(t_s), 2))


def sinusoid(amplitude_px=(0.3, 0.2), f_hz=(2.0, 3.1), phase_rad=(0.0, 0.5)) -> Trajectory:
    """A 2-D sinusoidal trajectory ``A * sin(2 pi f t + phase)`` per axis (x, y)."""
    A = np.broadcast_to(np.asarray(amplitude_px, float), (2,))
    f = np.broadcast_to(np.asarray(f_hz, float), (2,))
    ph = np.broadcast_to(np.asarray(phase_rad, float), (2,))

    def traj(t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, float)[:, None]
        return A * np.sin(2 * np.pi * f * t + ph)

    return traj


@dataclass(frozen=True)
class CheckerboardTarget:
    """A printed checkerboard marker: ``squares`` dark/light squares on a light quiet zone.

    The target's position is the centroid of its inner corners (for a board
    of ``cols x rows`` squares there are ``(cols-1) x (rows-1)`` inner
    corners, reported in OpenCV's row-major order).  The top-left square is
    dark.

    Attributes
    ----------
    center_xy_px : (float, float)
        Reference position of the target (centroid of the inner corners), px.
    squares : (int, int)
        Number of squares ``(cols, rows)``.
    square_px : float
        Side of one square in the image, px.
    dark, light : float
        Grey levels of the dark squares and of the light squares / quiet zone.
    quiet_zone_squares : float
        Width of the light border around the board, in squares.
    trajectory : callable
        ``t_s -> dxy_px (n, 2)``, displacement from ``center_xy_px``.
    """

    center_xy_px: tuple[float, float]
    squares: tuple[int, int] = (4, 4)
    square_px: float = 20.0
    dark: float = 30.0
    light: float = 220.0
    quiet_zone_squares: float = 1.0
    trajectory: Trajectory = stationary
    name: str = "marker"

    @property
    def board_size(self) -> tuple[int, int]:
        """Inner corners ``(cols, rows)``, as ``--board`` takes them."""
        return (self.squares[0] - 1, self.squares[1] - 1)

    def inner_corners_px(self) -> np.ndarray:
        """Inner corners at the reference position, ``(n, 2)`` px, OpenCV order."""
        cols, rows = self.board_size
        s = self.square_px
        c, r = np.meshgrid(np.arange(cols), np.arange(rows))
        xy = np.stack([c.ravel() * s, r.ravel() * s], axis=1)
        return xy - xy.mean(axis=0) + np.asarray(self.center_xy_px, float)

    def rectangles(self, background: float) -> list[Rectangle]:
        """The marker as rectangles, relative to a scene ``background`` level."""
        nc, nr = self.squares
        s = self.square_px
        x0 = self.center_xy_px[0] - nc * s / 2.0
        y0 = self.center_xy_px[1] - nr * s / 2.0
        q = self.quiet_zone_squares * s
        rects = [Rectangle(x0 - q, y0 - q, x0 + nc * s + q, y0 + nr * s + q, self.light - background)]
        for r in range(nr):
            for c in range(nc):
                if (r + c) % 2 == 0:
                    rects.append(Rectangle(x0 + c * s, y0 + r * s, x0 + (c + 1) * s, y0 + (r + 1) * s,
                                           self.dark - self.light))
        return rects


@dataclass(frozen=True)
class CircleTarget:
    """A printed circular marker: a dark disc centred on a light square plate.

    The target's position is the centre of the disc.  Its image is exact
    (see :func:`render_disc`) at any sub-pixel position, with or without blur.

    Attributes
    ----------
    center_xy_px : (float, float)
        Reference position of the disc centre, px.
    diameter_px : float
        Diameter of the disc in the image, px.
    dark : float
        Grey level of the disc (``dark > light`` gives a bright disc).
    light : float
        Grey level of the plate.
    plate_px : float or None
        Side of the square plate centred on the disc, px, at least
        ``diameter_px``; default (None) twice the diameter.
    trajectory : callable
        ``t_s -> dxy_px (n, 2)``, displacement from ``center_xy_px``.
    name : str
        Target name (the ``target`` column of ground-truth files).

    Examples
    --------
    >>> tg = CircleTarget((40.2, 30.7), diameter_px=12.0)
    >>> tg.plate_side_px, tg.inner_corners_px().tolist()
    (24.0, [[40.2, 30.7]])
    """

    center_xy_px: tuple[float, float]
    diameter_px: float = 20.0
    dark: float = 30.0
    light: float = 220.0
    plate_px: float | None = None
    trajectory: Trajectory = stationary
    name: str = "circle"

    def __post_init__(self):
        d = float(self.diameter_px)
        if not (math.isfinite(d) and d > 0):
            raise OptivibError(f"diameter_px {self.diameter_px!r}: expected a positive number of px")
        if self.plate_px is not None:
            p = float(self.plate_px)
            if not (math.isfinite(p) and p >= d):
                raise OptivibError(f"plate_px {self.plate_px!r}: expected a plate side >= diameter_px ({d:g}) px")

    @property
    def radius_px(self) -> float:
        """Radius of the disc, px."""
        return 0.5 * float(self.diameter_px)

    @property
    def plate_side_px(self) -> float:
        """Side of the square light plate, px (``plate_px``, default ``2 * diameter_px``)."""
        return 2.0 * float(self.diameter_px) if self.plate_px is None else float(self.plate_px)

    def inner_corners_px(self) -> np.ndarray:
        """The target's one point, the disc centre at the reference position, ``(1, 2)`` px."""
        return np.asarray(self.center_xy_px, float).reshape(1, 2)

    def rectangles(self, background: float) -> list[Rectangle]:
        """The plate as a rectangle relative to a scene ``background`` level (the disc is :meth:`add_to`'s)."""
        cx, cy = float(self.center_xy_px[0]), float(self.center_xy_px[1])
        q = 0.5 * self.plate_side_px
        return [Rectangle(cx - q, cy - q, cx + q, cy + q, self.light - background)]

    def add_to(self, img: np.ndarray, offset_xy_px, blur_sigma_px: float) -> np.ndarray:
        """Add the disc (``dark - light`` over the plate), shifted by ``offset_xy_px``, to ``img`` in place."""
        c = (float(self.center_xy_px[0]) + float(offset_xy_px[0]),
             float(self.center_xy_px[1]) + float(offset_xy_px[1]))
        return render_disc(img.shape, c, self.diameter_px, self.dark - self.light, blur_sigma_px=blur_sigma_px,
                           out=img)


@dataclass(frozen=True)
class Scene:
    """A synthetic recording: targets on a background, seen by a camera.

    Attributes
    ----------
    image_shape : (int, int)
        ``(height, width)``, px.
    targets : tuple of CheckerboardTarget or CircleTarget
        A target provides ``rectangles(background)`` (the first one is its
        plate, which hides the background texture), ``inner_corners_px()``
        and ``center_xy_px``, ``trajectory``, ``name``; content that is not
        a rectangle (a :class:`CircleTarget`'s disc) is added by its method
        ``add_to(img, offset_xy_px, blur_sigma_px)``, if it has one.
    n_frames : int
    fps_hz : float
    background : float
        Grey level of the background.
    background_rects : tuple of Rectangle
        Static background texture (moves only with camera shake); the
        targets' plates (board + quiet zone) hide it.  Targets must not
        overlap each other.
    blur_sigma_px : float
        Gaussian blur of the continuous scene, px.
    noise_sigma : float
        Standard deviation of additive Gaussian noise, grey levels.
    camera_shake : callable or None
        Global translation ``t_s -> (n, 2)`` px of the whole scene.
    illumination : callable or None
        ``t_s -> (gain (n,), offset (n,))`` applied as ``gain * I + offset``.
    bit_depth : int
        8 or 16 (quantised, clipped); 0 keeps float64 without quantisation.
    seed : int
        Seed of the noise; frame ``k`` uses ``(seed, k)``.
    """

    image_shape: tuple[int, int]
    targets: tuple[CheckerboardTarget | CircleTarget, ...]
    n_frames: int
    fps_hz: float = 60.0
    background: float = 110.0
    background_rects: tuple[Rectangle, ...] = ()
    blur_sigma_px: float = 0.7
    noise_sigma: float = 2.0
    camera_shake: Trajectory | None = None
    illumination: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    bit_depth: int = 8
    seed: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def t_s(self) -> np.ndarray:
        """Frame times, s."""
        return np.arange(self.n_frames) / self.fps_hz

    def shake_xy_px(self, t_s: np.ndarray) -> np.ndarray:
        t_s = np.atleast_1d(np.asarray(t_s, float))
        return np.zeros((t_s.size, 2)) if self.camera_shake is None else np.asarray(self.camera_shake(t_s), float)

    def target_xy_px(self, target: int = 0, t_s: np.ndarray | None = None) -> np.ndarray:
        """True target position (centroid of inner corners, centre of a disc) per frame, ``(n, 2)`` px."""
        t = self.t_s if t_s is None else np.atleast_1d(np.asarray(t_s, float))
        tg = self.targets[target]
        return np.asarray(tg.center_xy_px, float) + np.asarray(tg.trajectory(t), float) + self.shake_xy_px(t)

    def points_xy_px(self, target: int = 0, t_s: np.ndarray | None = None) -> np.ndarray:
        """True inner-corner positions (a disc: its centre) per frame, ``(n, n_points, 2)`` px."""
        t = self.t_s if t_s is None else np.atleast_1d(np.asarray(t_s, float))
        tg = self.targets[target]
        d = np.asarray(tg.trajectory(t), float) + self.shake_xy_px(t)
        return tg.inner_corners_px()[None, :, :] + d[:, None, :]

    def render_clean(self, k: int) -> np.ndarray:
        """Frame ``k`` without noise or quantisation (float64, before illumination change)."""
        t = np.array([k / self.fps_hz])
        shake = self.shake_xy_px(t)[0]
        img = np.full(self.image_shape, float(self.background))
        # the background texture, less the parts each target's plate covers: a rectangle minus its
        # intersection with the plate is again a sum of rectangles, so occlusion stays exact
        bg = [Rectangle(r.x0 + shake[0], r.y0 + shake[1], r.x1 + shake[0], r.y1 + shake[1], r.value)
              for r in self.background_rects]
        placed = []
        for tg in self.targets:
            d = np.asarray(tg.trajectory(t), float)[0] + shake
            rects = tg.rectangles(self.background)
            plate = rects[0]
            px0, py0, px1, py1 = plate.x0 + d[0], plate.y0 + d[1], plate.x1 + d[0], plate.y1 + d[1]
            for r in list(bg):
                ix0, iy0, ix1, iy1 = max(r.x0, px0), max(r.y0, py0), min(r.x1, px1), min(r.y1, py1)
                if ix0 < ix1 and iy0 < iy1:
                    bg.append(Rectangle(ix0, iy0, ix1, iy1, -r.value))
            placed.append((tg, rects, d))
        render_rectangles(self.image_shape, bg, blur_sigma_px=self.blur_sigma_px, out=img)
        for tg, rects, d in placed:
            render_rectangles(self.image_shape, rects, offset_xy_px=d, blur_sigma_px=self.blur_sigma_px, out=img)
            add_to = getattr(tg, "add_to", None)  # non-rectangle content (a disc); checkerboards have none
            if add_to is not None:
                add_to(img, d, self.blur_sigma_px)
        return img

    def render(self, k: int) -> np.ndarray:
        """Frame ``k`` as the camera records it (illumination, noise, quantisation)."""
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k} outside 0..{self.n_frames - 1}")
        img = self.render_clean(k)
        if self.illumination is not None:
            gain, offset = self.illumination(np.array([k / self.fps_hz]))
            img = np.asarray(gain).ravel()[0] * img + np.asarray(offset).ravel()[0]
        if self.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, k])
            img = img + rng.normal(0.0, self.noise_sigma, img.shape)
        if self.bit_depth == 8:
            return np.clip(np.rint(img), 0, 255).astype(np.uint8)
        if self.bit_depth == 16:
            return np.clip(np.rint(img), 0, 65535).astype(np.uint16)
        return img

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator:
        """Yield :class:`optivib.io.Frame` objects, as a video reader does."""
        from ..io import Frame

        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        for k in range(start, stop):
            yield Frame(index=k, t_s=k / self.fps_hz, image=self.render(k))
