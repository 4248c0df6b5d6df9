"""Separable B-spline sampling of image windows at a sub-pixel shift, with exact derivatives.

A template ``T`` is represented by its B-spline coefficients ``C`` of odd
degree ``n`` (``scipy.ndimage.spline_filter``, mirror boundary), so that
``T(x, y) = sum_kl C[l, k] beta_n(x - k) beta_n(y - l)`` interpolates the
pixel values.  Sampling a rectangular window at one common sub-pixel shift is
then a separable ``n + 1``-tap filter along each axis, and the spline's exact
partial derivatives use the derivative weights ``beta_n'`` on one axis.  This
is far cheaper than ``scipy.ndimage.map_coordinates`` for the small windows
of the tracker, and it is vectorised over a batch of windows with different
shifts.

The tracker uses the quintic spline (``ORDER = 5``): on a sharp checkerboard
low-passed by the tracker's anti-aliasing filter its sub-pixel phase error is
about five times smaller than the cubic's (0.06 vs 0.30 millipixel RMS over
all phases), for 1.5 times the taps.  ``tests/track/test_spline.py`` checks
values against ``scipy.ndimage.map_coordinates`` and derivatives against
finite differences.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache
from math import comb, factorial

import numpy as np
from scipy import ndimage

__all__ = ["ORDER", "SUPPORT_LO", "SUPPORT_HI", "spline_coefficients", "bspline_weights", "sample_windows", "blocks"]

#: degree of the B-spline interpolant (odd)
ORDER = 5
#: coefficients used below / above ``floor(u)`` when sampling at ``u``
SUPPORT_LO = (ORDER - 1) // 2
SUPPORT_HI = (ORDER + 1) // 2


def spline_coefficients(image: np.ndarray, dtype=np.float32, order: int = ORDER) -> np.ndarray:
    """B-spline coefficients of ``image`` (computed in float64, mirror boundary).

    ``image`` is ``(h, w)``, or a stack ``(n, h, w)`` of patches that each get
    their own spline (two filter passes for the whole stack).  Returned as
    float32 by default: sampling then runs at twice the speed, and its
    rounding (about 1e-5 grey levels on 8-bit images) is far below any image
    noise.
    """
    a = np.asarray(image, dtype=np.float64)
    for axis in (a.ndim - 2, a.ndim - 1):
        a = ndimage.spline_filter1d(a, order=order, axis=axis, mode="mirror")
    return a.astype(dtype)


@lru_cache(maxsize=None)
def _weight_polynomials(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients ``M, dM`` with ``weights = [1, t, .., t^n] @ M`` (and ``dM`` for ``d/du``), exact.

    On ``0 <= t < 1`` each tap's weight is one polynomial piece of the
    truncated-power form of the centred B-spline,
    ``beta_n(x) = 1/n! sum_j (-1)^j C(n+1, j) (x + (n+1)/2 - j)_+^n``,
    expanded binomially in rational arithmetic.
    """
    n = int(order)
    lo = (n - 1) // 2
    half = Fraction(n + 1, 2)
    M = [[Fraction(0)] * (n + 1) for _ in range(n + 1)]   # M[k][m]: coefficient of t^k in tap m
    dM = [[Fraction(0)] * (n + 1) for _ in range(n + 1)]
    for m in range(n + 1):
        off = m - lo  # knot offset of tap m: x = t - off
        for j in range(n + 2):
            c0 = -off + half - j  # z = t + c0 on the interval, positive there iff c0 >= 0
            if c0 < 0:
                continue
            c = Fraction((-1) ** j * comb(n + 1, j))
            for k in range(n + 1):
                M[k][m] += c * comb(n, k) * c0 ** (n - k) / factorial(n)
            for k in range(n):
                dM[k][m] += c * comb(n - 1, k) * c0 ** (n - 1 - k) / factorial(n - 1)
    return np.array(M, dtype=np.float64), np.array(dM, dtype=np.float64)


def bspline_weights(t: np.ndarray, order: int = ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Weights of ``C[k - lo] .. C[k + hi]`` at ``u = k + t`` (``0 <= t < 1``), and of ``d/du``.

    The weights are polynomials in ``t`` (:func:`_weight_polynomials`),
    evaluated as one small matrix product.  Returns two arrays of shape
    ``t.shape + (order + 1,)``.

    >>> w, dw = bspline_weights(np.array([0.25]), 3)
    >>> round(float(w.sum()), 12), round(float(dw.sum()), 12)
    (1.0, 0.0)
    """
    M, dM = _weight_polynomials(int(order))
    t = np.asarray(t, dtype=np.float64)
    powers = np.vander(t.ravel(), M.shape[0], increasing=True).reshape(t.shape + (M.shape[0],))
    return powers @ M, powers @ dM


def _pass(a: np.ndarray, wk: np.ndarray, axis: int, n_out: int) -> np.ndarray:
    """``out[.., j, ..] = sum_m wk[m] * a[.., j + m, ..]`` along ``axis`` (C loop of scipy.ndimage)."""
    # correlate1d centres a kernel of length L at L // 2: out[i] = sum_k w[k] a[i + k - L // 2 - origin];
    # origin = -(L // 2) + (L - 1) // 2 ... simpler: take the full output and slice it
    L = wk.size
    full = ndimage.correlate1d(a, wk, axis=axis, mode="constant", origin=0)
    sl = [slice(None)] * a.ndim
    sl[axis] = slice(L // 2, L // 2 + n_out)
    return full[tuple(sl)]


def blocks(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Read-only view ``(H - h + 1, W - w + 1, h, w)`` of every ``shape`` block of the 2-D array ``a``:
    ``blocks(a, s)[y, x]`` is ``a[y:y + h, x:x + w]`` (gathering many blocks is then one indexing)."""
    H, W = a.shape
    h, w = shape
    return np.lib.stride_tricks.as_strided(a, (H - h + 1, W - w + 1, h, w), a.strides * 2, writeable=False)


@lru_cache(maxsize=64)
def _band_index(n_out: int, taps: int) -> tuple[np.ndarray, np.ndarray]:
    j = np.tile(np.arange(n_out), taps)
    return j + np.repeat(np.arange(taps), n_out), j


def _banded(wk: np.ndarray, n_out: int) -> np.ndarray:
    """``(n, n_out + taps - 1, n_out)`` matrices ``B`` with ``B[k, j + m, j] = wk[k, m]``: ``a @ B`` is the pass
    ``out[.., j] = sum_m wk[m] * a[.., j + m]``."""
    n, taps = wk.shape
    r, c = _band_index(n_out, taps)
    B = np.zeros((n, n_out + taps - 1, n_out), wk.dtype)
    B[:, r, c] = np.repeat(wk, n_out, axis=1)
    return B


def _sample_one(C, kx, ky, wx, dwx, wy, dwy, shape, derivatives):
    h, w = shape
    block = C[ky - SUPPORT_LO:ky + h + SUPPORT_HI, kx - SUPPORT_LO:kx + w + SUPPORT_HI]
    ax = _pass(block, wx, 1, w)
    V = _pass(ax, wy, 0, h)[None]
    if not derivatives:
        return V
    Vy = _pass(ax, dwy, 0, h)[None]
    Vx = _pass(_pass(block, dwx, 1, w), wy, 0, h)[None]
    return V, Vx, Vy


def sample_windows(C: np.ndarray, x0: np.ndarray, y0: np.ndarray, shape: tuple[int, int],
                   derivatives: bool = True, batch_invariant: bool = False):
    """Sample the spline at ``(x0[n] + j, y0[n] + i)`` for ``i < shape[0]``, ``j < shape[1]``.

    Parameters
    ----------
    C : (H, W) ndarray
        Spline coefficients (of degree :data:`ORDER`).
    x0, y0 : (n,) ndarray
        Real-valued position of each window's top-left sample, in the
        coefficient array's pixel coordinates (x = column, y = row).  Every
        sample and its spline support must lie inside ``C``.
    shape : (int, int)
        ``(h, w)`` of each window.
    derivatives : bool
        Also return ``dT/dx`` and ``dT/dy``.
    batch_invariant : bool
        A window's values are the same bits whichever windows are sampled with it and however many
        threads the BLAS library runs: the sums run in one fixed order (a compiled loop,
        :func:`optivib.track._gn.sample_batch`, not the matrix products, which take another order
        for a single window and split the work among threads).  What a cache of the template's
        Jacobians needs, so that its entries do not depend on when, with what, or on which machine's
        thread settings they were computed.

    Returns
    -------
    V : (n, h, w) ndarray
        Values.
    Vx, Vy : (n, h, w) ndarrays
        Partial derivatives (only if ``derivatives``).
    """
    x0 = np.atleast_1d(np.asarray(x0, dtype=np.float64))
    y0 = np.atleast_1d(np.asarray(y0, dtype=np.float64))
    h, w = shape
    kx = np.floor(x0).astype(np.int64)
    ky = np.floor(y0).astype(np.int64)
    wx, dwx = (w_.astype(C.dtype) for w_ in bspline_weights(x0 - kx))  # (n, taps)
    wy, dwy = (w_.astype(C.dtype) for w_ in bspline_weights(y0 - ky))
    if (kx.min() - SUPPORT_LO < 0 or ky.min() - SUPPORT_LO < 0 or kx.max() + w + SUPPORT_HI > C.shape[1]
            or ky.max() + h + SUPPORT_HI > C.shape[0]):
        raise IndexError("window support outside the coefficient array")
    n = x0.size
    if n == 1 and not batch_invariant:
        return _sample_one(C, int(kx[0]), int(ky[0]), wx[0], dwx[0], wy[0], dwy[0], shape, derivatives)
    if batch_invariant:
        from ._gn import sample_batch

        V, Vx, Vy = (np.empty((n, h, w), C.dtype) for _ in range(3))
        sample_batch(C, kx, ky, SUPPORT_LO, wx.astype(np.float64), dwx.astype(np.float64), wy.astype(np.float64),
                     dwy.astype(np.float64), h, w, V, Vx, Vy)
        return (V, Vx, Vy) if derivatives else V
    ext = ORDER  # extra rows / columns of support
    block = blocks(C, (h + ext, w + ext))[ky - SUPPORT_LO, kx - SUPPORT_LO]  # (n, h+ext, w+ext)
    # the separable filter passes as products with banded matrices, batched over the windows
    bx = _banded(wx, w)
    ax = block @ bx                              # (n, h+ext, w)
    by = _banded(wy, h).transpose(0, 2, 1)       # (n, h, h+ext)
    V = by @ ax
    if derivatives:
        Vx = by @ (block @ _banded(dwx, w))
        Vy = _banded(dwy, h).transpose(0, 2, 1) @ ax
    if derivatives:
        return V, Vx, Vy
    return V
